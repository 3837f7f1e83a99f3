//! Reading any MCAP file: indexed when a summary with chunk indexes exists, linear otherwise
//! (and for damaged files, where it reads as far as it can and says how far it got).

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufReader, Cursor, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::records::Record;
use mcap::sans_io::{
    IndexedReadEvent, IndexedReader, IndexedReaderOptions, LinearReadEvent, LinearReader,
    LinearReaderOptions, SummaryReadEvent, SummaryReader, SummaryReaderOptions,
};

use crate::cdr::MsgSchema;
use crate::error::{Error, Result, io_err};
use crate::value::Value;

/// How a channel's messages are decoded.
#[derive(Debug, Clone)]
pub enum Decoder {
    /// CDR with a parsed `ros2msg` schema.
    Cdr(Arc<MsgSchema>),
    /// JSON text (any or no `jsonschema`).
    Json,
    /// Cannot be decoded; messages are skipped and counted. The text says why.
    Undecodable(String),
}

/// A channel and what we know about decoding it.
#[derive(Debug, Clone)]
pub struct ChannelInfo {
    /// Channel id in the file.
    pub id: u16,
    /// Topic.
    pub topic: String,
    /// Message encoding (`cdr`, `json`, ...).
    pub message_encoding: String,
    /// Channel metadata.
    pub metadata: BTreeMap<String, String>,
    /// Schema id (0 = none).
    pub schema_id: u16,
    /// Schema name (`sensor_msgs/msg/JointState`), empty without a schema.
    pub schema_name: String,
    /// Schema encoding (`ros2msg`, `jsonschema`, ...).
    pub schema_encoding: String,
    /// Raw schema data.
    pub schema_data: Vec<u8>,
    /// The decoder.
    pub decoder: Decoder,
}

impl ChannelInfo {
    fn new(ch: &mcap::records::Channel, schema: Option<&SchemaRec>) -> ChannelInfo {
        let (schema_name, schema_encoding, schema_data) = match schema {
            Some(s) => (s.name.clone(), s.encoding.clone(), s.data.clone()),
            None => (String::new(), String::new(), Vec::new()),
        };
        let decoder = match ch.message_encoding.as_str() {
            "cdr" => match schema {
                None if ch.schema_id != 0 => {
                    Decoder::Undecodable(format!("schema id {} is not defined", ch.schema_id))
                }
                None => Decoder::Undecodable("cdr channel without a schema".into()),
                Some(s) if s.encoding == "ros2msg" => match std::str::from_utf8(&s.data) {
                    Ok(text) => match MsgSchema::parse(&s.name, text) {
                        Ok(p) => Decoder::Cdr(Arc::new(p)),
                        Err(e) => Decoder::Undecodable(e.to_string()),
                    },
                    Err(_) => Decoder::Undecodable("schema text is not UTF-8".into()),
                },
                Some(s) => Decoder::Undecodable(format!(
                    "schema encoding '{}' is not supported (only ros2msg)",
                    s.encoding
                )),
            },
            "json" => Decoder::Json,
            other => Decoder::Undecodable(format!(
                "message encoding '{other}' is not supported (cdr or json)"
            )),
        };
        ChannelInfo {
            id: ch.id,
            topic: ch.topic.clone(),
            message_encoding: ch.message_encoding.clone(),
            metadata: ch.metadata.clone(),
            schema_id: ch.schema_id,
            schema_name,
            schema_encoding,
            schema_data,
            decoder,
        }
    }

    /// A placeholder for messages whose channel record is missing (skipped, counted).
    fn undefined(id: u16) -> ChannelInfo {
        ChannelInfo {
            id,
            topic: format!("<undefined channel {id}>"),
            message_encoding: String::new(),
            metadata: BTreeMap::new(),
            schema_id: 0,
            schema_name: String::new(),
            schema_encoding: String::new(),
            schema_data: Vec::new(),
            decoder: Decoder::Undecodable(format!("channel {id} is not defined in the file")),
        }
    }

    /// Decodes one message of this channel.
    ///
    /// # Errors
    /// [`Error::Cdr`] / [`Error::Json`] for a bad payload, [`Error::BadArgument`] for an
    /// undecodable channel.
    pub fn decode(&self, data: &[u8]) -> Result<Value> {
        match &self.decoder {
            Decoder::Cdr(s) => s.decode(data),
            Decoder::Json => serde_json::from_slice::<serde_json::Value>(data)
                .map(|j| Value::from_json(&j))
                .map_err(|source| Error::Json {
                    topic: self.topic.clone(),
                    source,
                }),
            Decoder::Undecodable(reason) => Err(Error::BadArgument {
                what: "channel",
                value: self.topic.clone(),
                reason: reason.clone(),
            }),
        }
    }

    /// Decodes only the named top-level fields (CDR skips the rest without allocating; JSON
    /// decodes everything).
    ///
    /// # Errors
    /// As [`ChannelInfo::decode`].
    pub fn decode_fields(&self, data: &[u8], keep: &[&str]) -> Result<Value> {
        match &self.decoder {
            Decoder::Cdr(s) => s.decode_fields(data, keep),
            _ => self.decode(data),
        }
    }

    /// Whether the channel can be decoded at all.
    pub fn decodable(&self) -> bool {
        !matches!(self.decoder, Decoder::Undecodable(_))
    }
}

#[derive(Debug, Clone)]
struct SchemaRec {
    name: String,
    encoding: String,
    data: Vec<u8>,
}

/// One message as read from the file.
#[derive(Debug)]
pub struct MessageRef<'a> {
    /// Its channel.
    pub channel: &'a Arc<ChannelInfo>,
    /// MCAP sequence number.
    pub sequence: u32,
    /// Log time, ns.
    pub log_time: u64,
    /// Publish time, ns.
    pub publish_time: u64,
    /// The encoded payload.
    pub data: &'a [u8],
}

/// An attachment.
#[derive(Debug, Clone, PartialEq)]
pub struct AttachmentRec {
    /// Name.
    pub name: String,
    /// Media type.
    pub media_type: String,
    /// Log time, ns.
    pub log_time: u64,
    /// Create time, ns.
    pub create_time: u64,
    /// Bytes.
    pub data: Vec<u8>,
}

/// A metadata record.
#[derive(Debug, Clone, PartialEq)]
pub struct MetadataRec {
    /// Name.
    pub name: String,
    /// Key/value pairs.
    pub metadata: BTreeMap<String, String>,
}

/// What a reader calls back with. Returning an error stops the read and returns it.
pub trait Visitor {
    /// A message (file order when linear, log-time order when indexed).
    ///
    /// # Errors
    /// Whatever the visitor wants to stop with.
    fn message(&mut self, msg: &MessageRef<'_>) -> Result<()> {
        let _ = msg;
        Ok(())
    }
    /// A channel, the first time it is seen.
    fn channel(&mut self, ch: &Arc<ChannelInfo>) {
        let _ = ch;
    }
    /// An attachment.
    fn attachment(&mut self, a: &AttachmentRec) {
        let _ = a;
    }
    /// A metadata record.
    fn metadata(&mut self, m: &MetadataRec) {
        let _ = m;
    }
}

/// How the file was read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ReadMode {
    /// Through the summary's chunk indexes, in log-time order.
    Indexed,
    /// Record by record from the start.
    Linear,
}

/// What a read did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ReadReport {
    /// The file.
    pub path: PathBuf,
    /// Indexed or linear.
    pub mode: ReadMode,
    /// Messages delivered.
    pub messages: u64,
    /// File size, bytes.
    pub file_size: u64,
    /// Bytes consumed from the file when reading stopped (the file size for a whole read).
    pub bytes_read: u64,
    /// False when the file ended early or was damaged; `error` says how.
    pub complete: bool,
    /// Why the read stopped early.
    pub error: Option<String>,
    /// Last message log time delivered, ns.
    pub last_log_time: Option<u64>,
    /// The file's `profile` header field.
    pub profile: String,
    /// The file's `library` header field.
    pub library: String,
}

impl ReadReport {
    /// The report of a linear read of `path` (`file_size` bytes) that has not started yet.
    pub(crate) fn start(path: &Path, file_size: u64) -> Self {
        Self {
            path: path.to_path_buf(),
            mode: ReadMode::Linear,
            messages: 0,
            file_size,
            bytes_read: 0,
            complete: true,
            error: None,
            last_log_time: None,
            profile: String::new(),
            library: String::new(),
        }
    }
}

/// Reading options.
#[derive(Debug, Clone)]
pub struct ReadOptions {
    /// Use the summary's indexes when present (default true). False forces linear reading.
    pub use_index: bool,
    /// Largest record accepted, bytes (guards against hostile lengths).
    pub record_length_limit: usize,
}

impl Default for ReadOptions {
    fn default() -> Self {
        ReadOptions {
            use_index: true,
            record_length_limit: 1 << 30,
        }
    }
}

/// Reads the file at `path`, calling `visitor` for channels, messages, attachments and metadata.
///
/// A damaged or truncated file is not an error: the read stops where the damage starts and the
/// report says how far it got (`complete == false`).
///
/// # Errors
/// [`Error::Io`] if the file cannot be opened, [`Error::NotMcap`] if it does not start with the
/// MCAP magic, or the visitor's own error.
pub fn read_file(path: &Path, opts: &ReadOptions, visitor: &mut dyn Visitor) -> Result<ReadReport> {
    let file = File::open(path).map_err(io_err(path))?;
    let size = file.metadata().map_err(io_err(path))?.len();
    read_from(
        BufReader::with_capacity(1 << 16, file),
        size,
        path,
        opts,
        visitor,
    )
}

/// Reads an in-memory MCAP (as [`read_file`]; used by tests and the fuzz target).
///
/// # Errors
/// As [`read_file`].
pub fn read_bytes(
    data: &[u8],
    opts: &ReadOptions,
    visitor: &mut dyn Visitor,
) -> Result<ReadReport> {
    read_from(
        Cursor::new(data),
        data.len() as u64,
        Path::new("<memory>"),
        opts,
        visitor,
    )
}

fn read_from<R: Read + Seek>(
    mut src: R,
    size: u64,
    path: &Path,
    opts: &ReadOptions,
    visitor: &mut dyn Visitor,
) -> Result<ReadReport> {
    let mut magic = [0u8; 8];
    let ok = src.read_exact(&mut magic).is_ok() && magic == *mcap::MAGIC;
    if !ok {
        return Err(Error::NotMcap {
            path: path.to_path_buf(),
        });
    }
    let limit = opts.record_length_limit.min(
        usize::try_from(size)
            .unwrap_or(usize::MAX)
            .saturating_add(1024),
    );
    let mut report = ReadReport::start(path, size);
    if opts.use_index
        && let Some(summary) = read_summary(&mut src, size, limit)
        && !summary.chunk_indexes.is_empty()
    {
        report.mode = ReadMode::Indexed;
        read_header(&mut src, &mut report);
        let indexed = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            read_indexed(
                &mut src,
                &summary,
                opts.record_length_limit,
                visitor,
                &mut report,
            )
        }))
        .unwrap_or_else(|p| {
            Err(IndexedFail::Mcap(format!(
                "malformed index made the MCAP parser fail ({})",
                panic_text(&*p)
            )))
        });
        match indexed {
            Ok(()) => {
                report.bytes_read = size;
                return Ok(report);
            }
            Err(IndexedFail::Visitor(e)) => return Err(e),
            Err(IndexedFail::Early(_why)) => {
                // A broken index: fall back to reading the file linearly.
                report.mode = ReadMode::Linear;
            }
            Err(IndexedFail::Mcap(e)) => {
                report.complete = false;
                report.error = Some(e);
                return Ok(report);
            }
        }
    }
    src.seek(SeekFrom::Start(0)).map_err(io_err(path))?;
    read_linear(&mut src, limit, visitor, &mut report)?;
    Ok(report)
}

fn read_header<R: Read + Seek>(src: &mut R, report: &mut ReadReport) {
    // The header record follows the magic: opcode, u64 length, then two strings.
    let mut buf = [0u8; 9];
    if src.seek(SeekFrom::Start(8)).is_err() || src.read_exact(&mut buf).is_err() || buf[0] != 0x01
    {
        return;
    }
    let len = u64::from_le_bytes([
        buf[1], buf[2], buf[3], buf[4], buf[5], buf[6], buf[7], buf[8],
    ]);
    if len > 1 << 20 {
        return;
    }
    let mut body = vec![0u8; len as usize];
    if src.read_exact(&mut body).is_ok()
        && let Ok(Record::Header(h)) = mcap::parse_record(0x01, &body)
    {
        report.profile = h.profile;
        report.library = h.library;
    }
}

fn read_summary<R: Read + Seek>(src: &mut R, size: u64, limit: usize) -> Option<mcap::Summary> {
    let mut reader = SummaryReader::new_with_options(
        SummaryReaderOptions::default()
            .with_file_size(size)
            .with_record_length_limit(limit),
    );
    while let Some(event) = reader.next_event() {
        match event.ok()? {
            SummaryReadEvent::ReadRequest(n) => {
                let got = src.read(reader.insert(n)).ok()?;
                reader.notify_read(got);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let pos = src.seek(to).ok()?;
                reader.notify_seeked(pos);
            }
        }
    }
    reader.finish()
}

enum IndexedFail {
    Visitor(Error),
    /// Failed before anything reached the visitor: fall back to linear reading.
    Early(#[allow(dead_code)] String),
    Mcap(String),
}

fn read_indexed<R: Read + Seek>(
    src: &mut R,
    summary: &mcap::Summary,
    limit: usize,
    visitor: &mut dyn Visitor,
    report: &mut ReadReport,
) -> std::result::Result<(), IndexedFail> {
    let early = |e: &dyn std::fmt::Display| IndexedFail::Early(e.to_string());
    let mcap_fail = |e: &dyn std::fmt::Display| IndexedFail::Mcap(e.to_string());
    // Without the channels repeated in the summary (or message indexes naming them), the
    // chunks cannot be decoded out of order: read linearly instead.
    let known = |id: &u16| summary.channels.contains_key(id);
    if summary.channels.is_empty()
        || !summary
            .chunk_indexes
            .iter()
            .all(|c| c.message_index_offsets.keys().all(known))
    {
        return Err(IndexedFail::Early(
            "summary does not list every channel".into(),
        ));
    }
    let mut reader = IndexedReader::new_with_options(
        summary,
        IndexedReaderOptions::new().with_record_length_limit(limit),
    )
    .map_err(|e| early(&e))?;
    // Metadata and attachments through their indexes, before anything reaches the visitor.
    let mut buf = Vec::new();
    let mut metadata = Vec::new();
    for idx in &summary.metadata_indexes {
        if let Some(Record::Metadata(m)) =
            read_record_at(src, idx.offset, idx.length, limit, &mut buf).map_err(|e| early(&e))?
        {
            metadata.push(MetadataRec {
                name: m.name,
                metadata: m.metadata,
            });
        }
    }
    let mut attachments = Vec::new();
    for idx in &summary.attachment_indexes {
        if let Some(Record::Attachment { header, data, .. }) =
            read_record_at(src, idx.offset, idx.length, limit, &mut buf).map_err(|e| early(&e))?
        {
            attachments.push(AttachmentRec {
                name: header.name,
                media_type: header.media_type,
                log_time: header.log_time,
                create_time: header.create_time,
                data: data.into_owned(),
            });
        }
    }
    let mut channels: HashMap<u16, Arc<ChannelInfo>> = HashMap::new();
    let mut ids: Vec<&u16> = summary.channels.keys().collect();
    ids.sort();
    for id in ids {
        let ch = &summary.channels[id];
        let schema = ch.schema.as_ref().map(|s| SchemaRec {
            name: s.name.clone(),
            encoding: s.encoding.clone(),
            data: s.data.to_vec(),
        });
        let rec = mcap::records::Channel {
            id: ch.id,
            schema_id: ch.schema.as_ref().map(|s| s.id).unwrap_or(0),
            topic: ch.topic.clone(),
            message_encoding: ch.message_encoding.clone(),
            metadata: ch.metadata.clone(),
        };
        let info = Arc::new(ChannelInfo::new(&rec, schema.as_ref()));
        visitor.channel(&info);
        channels.insert(*id, info);
    }
    for m in &metadata {
        visitor.metadata(m);
    }
    for a in &attachments {
        visitor.attachment(a);
    }
    let mut chunk = Vec::new();
    while let Some(event) = reader.next_event() {
        match event.map_err(|e| mcap_fail(&e))? {
            IndexedReadEvent::ReadChunkRequest { offset, length } => {
                src.seek(SeekFrom::Start(offset))
                    .map_err(|e| mcap_fail(&e))?;
                chunk.resize(length, 0);
                src.read_exact(&mut chunk).map_err(|e| mcap_fail(&e))?;
                reader
                    .insert_chunk_record_data(offset, &chunk)
                    .map_err(|e| mcap_fail(&e))?;
            }
            IndexedReadEvent::Message { header, data } => {
                let channel = channels.entry(header.channel_id).or_insert_with(|| {
                    let info = Arc::new(ChannelInfo::undefined(header.channel_id));
                    visitor.channel(&info);
                    info
                });
                let msg = MessageRef {
                    channel,
                    sequence: header.sequence,
                    log_time: header.log_time,
                    publish_time: header.publish_time,
                    data,
                };
                visitor.message(&msg).map_err(IndexedFail::Visitor)?;
                report.messages += 1;
                report.last_log_time = Some(header.log_time);
            }
        }
    }
    Ok(())
}

fn read_record_at<'b, R: Read + Seek>(
    src: &mut R,
    offset: u64,
    length: u64,
    limit: usize,
    buf: &'b mut Vec<u8>,
) -> std::result::Result<Option<Record<'b>>, String> {
    if length < 9 || length > limit as u64 {
        return Err(format!("index points to a record of length {length}"));
    }
    src.seek(SeekFrom::Start(offset))
        .map_err(|e| e.to_string())?;
    buf.resize(length as usize, 0);
    src.read_exact(buf).map_err(|e| e.to_string())?;
    let op = buf[0];
    mcap::parse_record(op, &buf[9..])
        .map(Some)
        .map_err(|e| e.to_string())
}

fn read_linear<R: Read>(
    src: &mut R,
    limit: usize,
    visitor: &mut dyn Visitor,
    report: &mut ReadReport,
) -> Result<()> {
    let opts = LinearReaderOptions::default()
        .with_validate_chunk_crcs(true)
        .with_record_length_limit(limit);
    read_linear_with(src, opts, visitor, report)
}

/// Text of a caught panic payload.
fn panic_text(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| (*s).to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_default()
}

/// Linear read, with a guard: mcap 0.26's sans-io reader can hit an arithmetic overflow on
/// some malformed uncompressed chunks (found by our fuzz target). A panic inside the read is
/// reported as damage at the offset reached, never propagated.
pub(crate) fn read_linear_with<R: Read>(
    src: &mut R,
    opts: LinearReaderOptions,
    visitor: &mut dyn Visitor,
    report: &mut ReadReport,
) -> Result<()> {
    let out = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        read_linear_inner(src, opts, visitor, report)
    }));
    match out {
        Ok(r) => r,
        Err(p) => {
            report.complete = false;
            report.error = Some(format!(
                "malformed data made the MCAP parser fail ({})",
                panic_text(&*p)
            ));
            Ok(())
        }
    }
}

fn read_linear_inner<R: Read>(
    src: &mut R,
    opts: LinearReaderOptions,
    visitor: &mut dyn Visitor,
    report: &mut ReadReport,
) -> Result<()> {
    let mut reader = LinearReader::new_with_options(opts);
    let mut schemas: HashMap<u16, SchemaRec> = HashMap::new();
    let mut channels: HashMap<u16, Arc<ChannelInfo>> = HashMap::new();
    let mut consumed: u64 = 0;
    let mut at_eof = false;
    while let Some(event) = reader.next_event() {
        let event = match event {
            Ok(e) => e,
            Err(e) => {
                report.complete = false;
                report.error = Some(if at_eof {
                    format!("file ends early ({e})")
                } else {
                    e.to_string()
                });
                break;
            }
        };
        match event {
            LinearReadEvent::ReadRequest(n) => {
                if at_eof {
                    report.complete = false;
                    report.error = Some("file ends early (truncated recording, no footer)".into());
                    break;
                }
                let got = match src.read(reader.insert(n)) {
                    Ok(g) => g,
                    Err(e) => {
                        report.complete = false;
                        report.error = Some(format!("I/O error: {e}"));
                        break;
                    }
                };
                if got == 0 {
                    at_eof = true;
                }
                consumed += got as u64;
                reader.notify_read(got);
            }
            LinearReadEvent::Record { data, opcode } => {
                let record = match mcap::parse_record(opcode, data) {
                    Ok(r) => r,
                    Err(e) => {
                        report.complete = false;
                        report.error = Some(format!("bad record (opcode 0x{opcode:02x}): {e}"));
                        break;
                    }
                };
                match record {
                    Record::Header(h) => {
                        report.profile = h.profile;
                        report.library = h.library;
                    }
                    Record::Schema { header, data } => {
                        schemas.entry(header.id).or_insert(SchemaRec {
                            name: header.name,
                            encoding: header.encoding,
                            data: data.into_owned(),
                        });
                    }
                    Record::Channel(ch) => {
                        if let std::collections::hash_map::Entry::Vacant(slot) =
                            channels.entry(ch.id)
                        {
                            let info = Arc::new(ChannelInfo::new(&ch, schemas.get(&ch.schema_id)));
                            visitor.channel(&info);
                            slot.insert(info);
                        }
                    }
                    Record::Message { header, data } => {
                        let channel = channels.entry(header.channel_id).or_insert_with(|| {
                            let info = Arc::new(ChannelInfo::undefined(header.channel_id));
                            visitor.channel(&info);
                            info
                        });
                        let msg = MessageRef {
                            channel,
                            sequence: header.sequence,
                            log_time: header.log_time,
                            publish_time: header.publish_time,
                            data: &data,
                        };
                        visitor.message(&msg)?;
                        report.messages += 1;
                        report.last_log_time = Some(header.log_time);
                    }
                    Record::Attachment { header, data, .. } => visitor.attachment(&AttachmentRec {
                        name: header.name,
                        media_type: header.media_type,
                        log_time: header.log_time,
                        create_time: header.create_time,
                        data: data.into_owned(),
                    }),
                    Record::Metadata(m) => visitor.metadata(&MetadataRec {
                        name: m.name,
                        metadata: m.metadata,
                    }),
                    _ => {}
                }
            }
        }
    }
    report.bytes_read = consumed;
    Ok(())
}

/// A collected message: (channel, sequence, log_time, publish_time, data).
pub type CollectedMessage = (Arc<ChannelInfo>, u32, u64, u64, Vec<u8>);

/// A visitor that collects everything into memory (small files, tests).
#[derive(Debug, Default)]
pub struct Collect {
    /// Channels in the order seen.
    pub channels: Vec<Arc<ChannelInfo>>,
    /// Messages: (channel, sequence, log_time, publish_time, data).
    pub messages: Vec<CollectedMessage>,
    /// Attachments.
    pub attachments: Vec<AttachmentRec>,
    /// Metadata.
    pub metadata: Vec<MetadataRec>,
}

impl Visitor for Collect {
    fn message(&mut self, m: &MessageRef<'_>) -> Result<()> {
        self.messages.push((
            m.channel.clone(),
            m.sequence,
            m.log_time,
            m.publish_time,
            m.data.to_vec(),
        ));
        Ok(())
    }
    fn channel(&mut self, ch: &Arc<ChannelInfo>) {
        self.channels.push(ch.clone());
    }
    fn attachment(&mut self, a: &AttachmentRec) {
        self.attachments.push(a.clone());
    }
    fn metadata(&mut self, m: &MetadataRec) {
        self.metadata.push(m.clone());
    }
}
