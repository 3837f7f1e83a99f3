//! `suture recordings inspect`: what is in a file.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use serde::Serialize;

use crate::error::Result;
use crate::reader::{
    AttachmentRec, ChannelInfo, MessageRef, MetadataRec, ReadOptions, ReadReport, Visitor,
    read_file,
};
use crate::schema::{PrimitiveEventKind, topics};
use crate::value::Value;

/// Per-topic statistics.
#[derive(Debug, Clone, Serialize)]
pub struct TopicStats {
    /// Topic.
    pub topic: String,
    /// Schema name (message type).
    #[serde(rename = "type")]
    pub type_name: String,
    /// Message encoding.
    pub encoding: String,
    /// Message count.
    pub count: u64,
    /// Mean rate over the topic's own span, Hz (0 for fewer than two messages).
    pub rate_hz: f64,
    /// Messages that could not be decoded.
    pub skipped: u64,
    /// Why, when the whole channel is undecodable.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub skip_reason: Option<String>,
    #[serde(skip)]
    first_ns: u64,
    #[serde(skip)]
    last_ns: u64,
}

/// A completed primitive segment (a start and a matching end on `/suture/primitive`).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Segment {
    /// Primitive name.
    pub primitive: String,
    /// Arm (`primary`/`secondary`, or whatever a foreign file says).
    pub arm: String,
    /// Stitch index.
    pub stitch: i64,
    /// Start, seconds from the first message of the file.
    pub start_s: f64,
    /// End, seconds from the first message of the file.
    pub end_s: f64,
    /// Start, ns since the epoch.
    #[serde(skip)]
    pub start_ns: u64,
    /// End, ns since the epoch.
    #[serde(skip)]
    pub end_ns: u64,
    /// Condition JSON text from the start event.
    #[serde(skip)]
    pub condition_json: String,
}

/// Pairs start/end events into segments, dropping aborted ones.
#[derive(Debug, Default)]
pub(crate) struct SegmentTracker {
    open: BTreeMap<String, Segment>,
    /// Completed segments, in end order.
    pub done: Vec<Segment>,
    /// Aborted (or restarted before their end) segments.
    pub aborted: u64,
}

impl SegmentTracker {
    /// Feeds one decoded `PrimitiveEvent`.
    pub fn event(&mut self, v: &Value, log_time: u64) {
        let SegmentEvent {
            arm,
            primitive,
            kind,
            stitch,
            condition_json,
            t_ns: stamp,
        } = SegmentEvent::decode(v, log_time);
        match kind {
            Some(PrimitiveEventKind::Start) => {
                let seg = Segment {
                    primitive,
                    arm: arm.clone(),
                    stitch,
                    start_s: 0.0,
                    end_s: 0.0,
                    start_ns: stamp,
                    end_ns: stamp,
                    condition_json,
                };
                if self.open.insert(arm, seg).is_some() {
                    self.aborted += 1;
                }
            }
            Some(PrimitiveEventKind::End) => {
                if let Some(mut seg) = self.open.remove(&arm) {
                    if seg.primitive == primitive {
                        seg.end_ns = stamp;
                        self.done.push(seg);
                    } else {
                        self.aborted += 1;
                    }
                }
            }
            Some(PrimitiveEventKind::Abort) if self.open.remove(&arm).is_some() => {
                self.aborted += 1
            }
            Some(PrimitiveEventKind::Abort) | None => {}
        }
    }

    /// Segments still open at the end of the file count as aborted.
    pub fn finish(&mut self) {
        self.aborted += self.open.len() as u64;
        self.open.clear();
    }
}

/// A decoded `/suture/primitive` message (any field missing: empty, -1 or `None`).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct SegmentEvent {
    pub arm: String,
    pub primitive: String,
    pub kind: Option<PrimitiveEventKind>,
    pub stitch: i64,
    pub condition_json: String,
    /// The message's stamp, else its log time (ns).
    pub t_ns: u64,
}

impl SegmentEvent {
    /// Reads the fields of a decoded `suture_msgs/msg/PrimitiveEvent`.
    pub(crate) fn decode(v: &Value, log_time: u64) -> Self {
        let text = |name: &str| {
            v.field(name)
                .and_then(Value::as_str)
                .unwrap_or("")
                .to_string()
        };
        Self {
            arm: text("arm"),
            primitive: text("primitive"),
            kind: v
                .field("event")
                .and_then(Value::as_i64)
                .and_then(|k| u8::try_from(k).ok())
                .and_then(PrimitiveEventKind::from_u8),
            stitch: v
                .field("stitch_index")
                .and_then(Value::as_i64)
                .unwrap_or(-1),
            condition_json: text("condition_json"),
            t_ns: stamp_ns(v.field("stamp")).unwrap_or(log_time),
        }
    }
}

/// `builtin_interfaces/Time` -> ns.
pub(crate) fn stamp_ns(v: Option<&Value>) -> Option<u64> {
    let v = v?;
    let sec = v.field("sec").and_then(Value::as_i64)?;
    let nsec = v.field("nanosec").and_then(Value::as_i64)?;
    u64::try_from(sec)
        .ok()?
        .checked_mul(1_000_000_000)?
        .checked_add(u64::try_from(nsec).ok()?)
}

/// Everything `inspect` reports about one file.
#[derive(Debug, Clone, Serialize)]
pub struct Inspection {
    /// Topics, sorted by name.
    pub topics: Vec<TopicStats>,
    /// From first to last message, seconds.
    pub duration_s: f64,
    /// Completed primitive segments.
    pub segments: Vec<Segment>,
    /// Aborted / unterminated segments.
    pub aborted_segments: u64,
    /// Messages skipped (undecodable channel or payload).
    pub skipped: u64,
    /// Metadata records.
    pub metadata: Vec<MetadataJson>,
    /// Attachments (name, media type, size).
    pub attachments: Vec<AttachmentJson>,
    /// How the read went.
    pub read: ReadReport,
    /// First message time, ns.
    pub start_ns: Option<u64>,
}

/// A metadata record in the inspection.
#[derive(Debug, Clone, Serialize)]
pub struct MetadataJson {
    /// Name.
    pub name: String,
    /// Key/values.
    pub metadata: BTreeMap<String, String>,
}

/// An attachment in the inspection.
#[derive(Debug, Clone, Serialize)]
pub struct AttachmentJson {
    /// Name.
    pub name: String,
    /// Media type.
    pub media_type: String,
    /// Bytes.
    pub size: usize,
}

#[derive(Default)]
struct InspectVisitor {
    topics: BTreeMap<u16, TopicStats>,
    channels: BTreeMap<u16, Arc<ChannelInfo>>,
    segments: SegmentTracker,
    skipped: u64,
    metadata: Vec<MetadataJson>,
    attachments: Vec<AttachmentJson>,
    first: Option<u64>,
    last: Option<u64>,
}

impl Visitor for InspectVisitor {
    fn channel(&mut self, ch: &Arc<ChannelInfo>) {
        self.channels.insert(ch.id, ch.clone());
        self.topics.insert(
            ch.id,
            TopicStats {
                topic: ch.topic.clone(),
                type_name: ch.schema_name.clone(),
                encoding: ch.message_encoding.clone(),
                count: 0,
                rate_hz: 0.0,
                skipped: 0,
                skip_reason: match &ch.decoder {
                    crate::reader::Decoder::Undecodable(r) => Some(r.clone()),
                    _ => None,
                },
                first_ns: u64::MAX,
                last_ns: 0,
            },
        );
    }

    fn message(&mut self, m: &MessageRef<'_>) -> Result<()> {
        self.first = Some(self.first.map_or(m.log_time, |f| f.min(m.log_time)));
        self.last = Some(self.last.map_or(m.log_time, |l| l.max(m.log_time)));
        let decoded = m.channel.decode(m.data);
        if let Some(t) = self.topics.get_mut(&m.channel.id) {
            t.count += 1;
            t.first_ns = t.first_ns.min(m.log_time);
            t.last_ns = t.last_ns.max(m.log_time);
            if decoded.is_err() {
                t.skipped += 1;
            }
        }
        match decoded {
            Ok(v) if m.channel.topic == topics::PRIMITIVE => self.segments.event(&v, m.log_time),
            Ok(_) => {}
            Err(_) => self.skipped += 1,
        }
        Ok(())
    }

    fn attachment(&mut self, a: &AttachmentRec) {
        self.attachments.push(AttachmentJson {
            name: a.name.clone(),
            media_type: a.media_type.clone(),
            size: a.data.len(),
        });
    }

    fn metadata(&mut self, m: &MetadataRec) {
        self.metadata.push(MetadataJson {
            name: m.name.clone(),
            metadata: m.metadata.clone(),
        });
    }
}

/// Reads `path` and summarises it. Damaged files are inspected as far as they read.
///
/// # Errors
/// As [`read_file`].
pub fn inspect(path: &Path) -> Result<Inspection> {
    let mut v = InspectVisitor::default();
    let read = read_file(path, &ReadOptions::default(), &mut v)?;
    v.segments.finish();
    let start = v.first.unwrap_or(0);
    let mut topics: Vec<TopicStats> = v
        .topics
        .into_values()
        .map(|mut t| {
            if t.count > 1 && t.last_ns > t.first_ns {
                t.rate_hz = (t.count - 1) as f64 / ((t.last_ns - t.first_ns) as f64 * 1e-9);
            }
            t
        })
        .collect();
    topics.sort_by(|a, b| a.topic.cmp(&b.topic));
    let mut segments = v.segments.done;
    for s in &mut segments {
        s.start_s = s.start_ns.saturating_sub(start) as f64 * 1e-9;
        s.end_s = s.end_ns.saturating_sub(start) as f64 * 1e-9;
    }
    Ok(Inspection {
        topics,
        duration_s: match (v.first, v.last) {
            (Some(f), Some(l)) => (l - f) as f64 * 1e-9,
            _ => 0.0,
        },
        segments,
        aborted_segments: v.segments.aborted,
        skipped: v.skipped,
        metadata: v.metadata,
        attachments: v.attachments,
        read,
        start_ns: v.first,
    })
}
