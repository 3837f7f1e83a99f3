//! Training-data export (`suture export`): recordings (or any ROS 2 bag with a topic mapping)
//! to Parquet, NPZ, CSV or LeRobot (v3.0 or v2.1, [`crate::lerobot`]), one episode per primitive
//! segment.
//!
//! Streaming: files are read one at a time in log-time order; only the rows of the episodes
//! currently open are held in memory, and each episode is written out as soon as it ends.
//! See `recordings/README.md` for the exact column schema.

mod episode;
mod sinks;

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::Serialize;
use sha2::Digest;

use crate::error::{Error, Result, io_err};
use crate::inspect::SegmentEvent;
use crate::lerobot::LerobotOptions;
use crate::reader::{ChannelInfo, MessageRef, MetadataRec, ReadOptions, Visitor, read_file};
use crate::schema::{PrimitiveEventKind, topics};
use crate::value::Value;

pub(crate) use episode::Rows;
pub use episode::{Episode, Layout};

/// Output format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// One Parquet file per primitive (flat columns).
    Parquet,
    /// One `.npz` per episode (arrays per episode), in a folder per primitive.
    Npz,
    /// One CSV file per primitive (same columns as Parquet).
    Csv,
    /// A LeRobot dataset (v3.0 by default, or v2.1; see [`crate::lerobot`]).
    Lerobot(LerobotOptions),
}

impl Format {
    /// Parses `parquet|npz|csv|lerobot` (`lerobot` with the default [`LerobotOptions`]: v3.0).
    pub fn parse(s: &str) -> Option<Format> {
        Some(match s {
            "parquet" => Format::Parquet,
            "npz" => Format::Npz,
            "csv" => Format::Csv,
            "lerobot" => Format::Lerobot(LerobotOptions::default()),
            _ => return None,
        })
    }

    /// `parquet`, `npz`, `csv` or `lerobot`.
    pub fn name(&self) -> &'static str {
        match self {
            Format::Parquet => "parquet",
            Format::Npz => "npz",
            Format::Csv => "csv",
            Format::Lerobot(_) => "lerobot",
        }
    }
}

/// Resampling.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "lowercase", tag = "mode")]
pub enum Resample {
    /// Keep the recorded frames.
    None,
    /// A fixed rate in Hz (linear interpolation; quaternions normalised).
    Rate {
        /// Hz.
        hz: f64,
    },
    /// Exactly `n` frames evenly spaced in normalised time (`t_norm = i / (n-1)`).
    Length {
        /// Frames per episode.
        n: usize,
    },
}

/// What a mapped name reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Target {
    /// Joint positions.
    Q,
    /// Joint velocities.
    Dq,
    /// Joint torques.
    Tau,
    /// Flange pose.
    Flange,
    /// Tip pose.
    Tip,
    /// Estimated wrench.
    WrenchEstimated,
    /// Sensor wrench.
    WrenchSensor,
    /// Jaw angle.
    Jaw,
}

impl Target {
    /// Parses a mapping name.
    pub fn parse(s: &str) -> Option<Target> {
        Some(match s {
            "q" => Target::Q,
            "dq" => Target::Dq,
            "tau" => Target::Tau,
            "flange" => Target::Flange,
            "tip" => Target::Tip,
            "wrench_estimated" => Target::WrenchEstimated,
            "wrench_sensor" => Target::WrenchSensor,
            "jaw" => Target::Jaw,
            _ => return None,
        })
    }
}

/// `NAME=/topic.field.path`: which topic and field feed an output column group.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Mapping {
    /// Which columns.
    pub target: Target,
    /// Topic.
    pub topic: String,
    /// Dotted field path inside the message (may be empty: the whole message).
    pub field: String,
}

impl Mapping {
    /// Parses `q=/joint_states.position` (ROS topic names contain no `.`).
    ///
    /// # Errors
    /// [`Error::BadArgument`].
    pub fn parse(s: &str) -> Result<Mapping> {
        let bad = |reason: &str| Error::BadArgument {
            what: "--map",
            value: s.to_string(),
            reason: reason.to_string(),
        };
        let (name, rhs) = s
            .split_once('=')
            .ok_or_else(|| bad("expected NAME=/topic.field"))?;
        let target = Target::parse(name.trim()).ok_or_else(|| {
            bad("NAME must be one of q, dq, tau, tip, flange, wrench_estimated, wrench_sensor, jaw")
        })?;
        let rhs = rhs.trim();
        if !rhs.starts_with('/') {
            return Err(bad("the topic must start with '/'"));
        }
        let (topic, field) = rhs.split_once('.').unwrap_or((rhs, ""));
        Ok(Mapping {
            target,
            topic: topic.to_string(),
            field: field.to_string(),
        })
    }

    /// Parses a TOML mapping file: `q = "/joint_states.position"` lines (a `[map]` table also works).
    ///
    /// # Errors
    /// [`Error::BadArgument`].
    pub fn parse_toml(text: &str, origin: &str) -> Result<Vec<Mapping>> {
        let bad = |reason: String| Error::BadArgument {
            what: "mapping file",
            value: origin.to_string(),
            reason,
        };
        let table: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| bad(e.to_string()))?;
        let table = match table.get("map") {
            Some(toml::Value::Table(t)) => t.clone(),
            _ => table,
        };
        let mut out = Vec::new();
        for (k, v) in &table {
            let v = v
                .as_str()
                .ok_or_else(|| bad(format!("{k} must be a string")))?;
            out.push(Mapping::parse(&format!("{k}={v}"))?);
        }
        Ok(out)
    }
}

/// `P:T0..T1`: a manual segment (seconds from the first message of each file).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SegmentSpec {
    /// Primitive name to give it.
    pub primitive: String,
    /// Start, s.
    pub t0: f64,
    /// End, s.
    pub t1: f64,
}

impl SegmentSpec {
    /// Parses `approach:1.5..3.0`.
    ///
    /// # Errors
    /// [`Error::BadArgument`].
    pub fn parse(s: &str) -> Result<SegmentSpec> {
        let bad = |reason: &str| Error::BadArgument {
            what: "--segment",
            value: s.to_string(),
            reason: reason.to_string(),
        };
        let (p, range) = s
            .rsplit_once(':')
            .ok_or_else(|| bad("expected PRIMITIVE:T0..T1"))?;
        let (a, b) = range
            .split_once("..")
            .ok_or_else(|| bad("expected T0..T1 (seconds)"))?;
        let t0: f64 = a.trim().parse().map_err(|_| bad("T0 is not a number"))?;
        let t1: f64 = b.trim().parse().map_err(|_| bad("T1 is not a number"))?;
        if p.is_empty()
            || t1.partial_cmp(&t0) != Some(std::cmp::Ordering::Greater)
            || !t0.is_finite()
            || !t1.is_finite()
        {
            return Err(bad("need a primitive name and T0 < T1"));
        }
        Ok(SegmentSpec {
            primitive: p.to_string(),
            t0,
            t1,
        })
    }
}

/// Everything an export needs.
#[derive(Debug, Clone)]
pub struct ExportOptions {
    /// Input files (see [`expand_inputs`]).
    pub inputs: Vec<PathBuf>,
    /// Output folder (created).
    pub out_dir: PathBuf,
    /// Format.
    pub format: Format,
    /// Resampling.
    pub resample: Resample,
    /// Keep only this primitive.
    pub primitive: Option<String>,
    /// Keep only this arm (with `--map`: the arm label given to the mapped data).
    pub arm: Option<String>,
    /// Keep only this stitch index.
    pub stitch: Option<i64>,
    /// Keep only episodes starting in this range (s from the first message of the file).
    pub time_range: Option<(f64, f64)>,
    /// Topic mapping (replaces the suture topics).
    pub maps: Vec<Mapping>,
    /// Manual segments (replace `/suture/primitive` events).
    pub segments: Vec<SegmentSpec>,
    /// Written into the manifest.
    pub software_version: String,
}

/// What happened, also written as `manifest.json`.
#[derive(Debug, Clone, Serialize)]
pub struct ExportReport {
    /// Episodes written.
    pub episodes: Vec<EpisodeRecord>,
    /// Segments dropped because they were aborted or never ended.
    pub dropped_aborted: u64,
    /// Episodes dropped by the filters.
    pub filtered_out: u64,
    /// Messages on relevant topics that could not be decoded.
    pub skipped_messages: u64,
    /// Frames written.
    pub frames: u64,
    /// Input bytes.
    pub input_bytes: u64,
    /// Output files.
    pub outputs: Vec<PathBuf>,
}

/// One episode in the manifest.
#[derive(Debug, Clone, Serialize)]
pub struct EpisodeRecord {
    /// Global episode index.
    pub episode_index: u64,
    /// Source file.
    pub source: PathBuf,
    /// Primitive.
    pub primitive: String,
    /// Arm.
    pub arm: String,
    /// Stitch index.
    pub stitch_index: i64,
    /// Start, ns since the epoch.
    pub start_ns: u64,
    /// End, ns since the epoch.
    pub end_ns: u64,
    /// Frames recorded in the range.
    pub source_frames: usize,
    /// Frames written.
    pub frames: usize,
}

/// Progress callback payload.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    /// Bytes of input done (all files).
    pub done: u64,
    /// Bytes of input in total.
    pub total: u64,
}

/// Expands files, directories (recursively, `*.mcap`) and globs into a sorted file list.
///
/// # Errors
/// [`Error::BadArgument`] for a bad glob or an input matching nothing.
pub fn expand_inputs(inputs: &[String]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for inp in inputs {
        let p = Path::new(inp);
        if p.is_dir() {
            let pattern = format!(
                "{}/**/*.mcap",
                glob::Pattern::escape(inp.trim_end_matches('/'))
            );
            let mut found: Vec<PathBuf> = glob::glob(&pattern)
                .map_err(|e| Error::BadArgument {
                    what: "input",
                    value: inp.clone(),
                    reason: e.to_string(),
                })?
                .filter_map(std::result::Result::ok)
                .collect();
            found.sort();
            if found.is_empty() {
                return Err(Error::BadArgument {
                    what: "input",
                    value: inp.clone(),
                    reason: "directory has no .mcap files".into(),
                });
            }
            out.extend(found);
        } else if p.exists() {
            out.push(p.to_path_buf());
        } else if inp.contains(['*', '?', '[']) {
            let mut found: Vec<PathBuf> = glob::glob(inp)
                .map_err(|e| Error::BadArgument {
                    what: "input glob",
                    value: inp.clone(),
                    reason: e.to_string(),
                })?
                .filter_map(std::result::Result::ok)
                .filter(|p| p.is_file())
                .collect();
            found.sort();
            if found.is_empty() {
                return Err(Error::BadArgument {
                    what: "input glob",
                    value: inp.clone(),
                    reason: "matches no file".into(),
                });
            }
            out.extend(found);
        } else {
            return Err(Error::Io {
                path: p.to_path_buf(),
                source: std::io::Error::new(
                    std::io::ErrorKind::NotFound,
                    "no such file or directory",
                ),
            });
        }
    }
    Ok(out)
}

/// How one arm's fields are fed: topic -> [(target, field path)].
#[derive(Debug, Clone)]
struct ArmSpec {
    label: String,
    feeds: Vec<Mapping>,
}

fn default_arm_spec(arm: &str) -> ArmSpec {
    let m = |target, suffix: &str, field: &str| Mapping {
        target,
        topic: format!("/{arm}/{suffix}"),
        field: field.into(),
    };
    ArmSpec {
        label: arm.to_string(),
        feeds: vec![
            m(Target::Q, "joint_states", "position"),
            m(Target::Dq, "joint_states", "velocity"),
            m(Target::Tau, "joint_states", "effort"),
            m(Target::Flange, "flange_pose", "pose"),
            m(Target::Tip, "tip_pose", "pose"),
            m(Target::WrenchEstimated, "wrench_estimated", "wrench"),
            m(Target::WrenchSensor, "wrench_sensor", "wrench"),
            m(Target::Jaw, "jaw", "position"),
        ],
    }
}

/// Runs an export.
///
/// # Errors
/// [`Error::Io`] / [`Error::NotMcap`] naming the input, [`Error::Mcap`] with the file and
/// offset for a damaged input (recover it first), [`Error::Output`] / [`Error::Parquet`] for
/// the outputs, [`Error::BadArgument`] for inconsistent inputs.
pub fn export(opts: &ExportOptions, progress: &mut dyn FnMut(Progress)) -> Result<ExportReport> {
    std::fs::create_dir_all(&opts.out_dir).map_err(io_err(&opts.out_dir))?;
    let arms: Vec<ArmSpec> = if opts.maps.is_empty() {
        ["primary", "secondary"]
            .iter()
            .map(|a| default_arm_spec(a))
            .collect()
    } else {
        if !opts.maps.iter().any(|m| m.target == Target::Q) {
            return Err(Error::BadArgument {
                what: "--map",
                value: String::new(),
                reason: "a mapping needs q=/topic.field (q drives the frame clock)".into(),
            });
        }
        vec![ArmSpec {
            label: opts.arm.clone().unwrap_or_else(|| "primary".into()),
            feeds: opts.maps.clone(),
        }]
    };
    let total: u64 = opts
        .inputs
        .iter()
        .map(|p| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0))
        .sum();
    let mut sink = sinks::Sink::new(opts)?;
    let mut report = ExportReport {
        episodes: Vec::new(),
        dropped_aborted: 0,
        filtered_out: 0,
        skipped_messages: 0,
        frames: 0,
        input_bytes: total,
        outputs: Vec::new(),
    };
    let mut sources = Vec::new();
    let mut done = 0u64;
    for path in &opts.inputs {
        let mut v = ExportVisitor::new(opts, &arms, path, &mut sink, &mut report);
        let read = read_file(path, &ReadOptions::default(), &mut v)?;
        v.finish()?;
        if !read.complete {
            return Err(Error::Damaged {
                path: path.clone(),
                offset: read.bytes_read,
                reason: read.error.clone().unwrap_or_default(),
            });
        }
        done += read.file_size;
        progress(Progress { done, total });
        sources.push(serde_json::json!({
            "path": path,
            "sha256": sha256_file(path)?,
            "size": read.file_size,
            "messages": read.messages,
            "read_mode": read.mode,
            "profile": read.profile,
        }));
    }
    report.outputs = sink.finish()?;
    let manifest = serde_json::json!({
        "created_by": "suture export",
        "software_version": opts.software_version,
        "format": opts.format.name(),
        "lerobot": match opts.format { Format::Lerobot(l) => serde_json::to_value(l).unwrap_or_default(), _ => serde_json::Value::Null },
        "resampling": opts.resample,
        "filters": {"primitive": opts.primitive, "arm": opts.arm, "stitch": opts.stitch, "time_range_s": opts.time_range},
        "mapping": if opts.maps.is_empty() { serde_json::to_value(arms.iter().map(|a| (a.label.clone(), a.feeds.clone())).collect::<BTreeMap<_, _>>()).unwrap_or_default() } else { serde_json::to_value(&opts.maps).unwrap_or_default() },
        "segments": opts.segments,
        "sources": sources,
        "episodes": report.episodes,
        "dropped_aborted": report.dropped_aborted,
        "filtered_out": report.filtered_out,
        "skipped_messages": report.skipped_messages,
        "frames": report.frames,
        "outputs": report.outputs,
    });
    let mpath = opts.out_dir.join("manifest.json");
    let text = serde_json::to_string_pretty(&manifest).unwrap_or_default();
    std::fs::write(&mpath, text).map_err(io_err(&mpath))?;
    Ok(report)
}

fn sha256_file(path: &Path) -> Result<String> {
    let mut f = File::open(path).map_err(io_err(path))?;
    let mut h = sha2::Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf).map_err(io_err(path))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(format!("{:x}", h.finalize()))
}

/// An episode being collected.
struct Open {
    primitive: String,
    stitch: i64,
    condition: String,
    start_ns: u64,
    /// Exclusive end for manual segments (events close explicitly).
    end_ns: Option<u64>,
    rows: episode::Rows,
}

struct ArmState {
    spec: ArmSpec,
    latest: episode::Latest,
    pending: Option<u64>,
    open: Vec<Open>,
}

struct ExportVisitor<'a> {
    opts: &'a ExportOptions,
    path: &'a Path,
    sink: &'a mut sinks::Sink,
    report: &'a mut ExportReport,
    arms: Vec<ArmState>,
    /// channel id -> [(arm index, target, field)], or the primitive-event channel.
    routes: HashMap<u16, Route>,
    first_ns: Option<u64>,
    /// No events and no --segment: the whole file becomes one `unknown` episode per arm.
    whole_file: Option<bool>,
    saw_primitive_channel: bool,
    error: Option<Error>,
}

enum Route {
    Primitive,
    /// Feeds and, when every feed names a field, the top-level fields to decode.
    Feeds(Vec<(usize, Target, String)>, Option<Vec<String>>),
}

/// The `name` array beside a joint-position field (`position` -> `name`,
/// `a.position` -> `a.name`), where joint states keep their joint names.
fn names_field(field: &str) -> Option<String> {
    match field.rsplit_once('.') {
        Some((parent, "position")) => Some(format!("{parent}.name")),
        None if field == "position" => Some("name".to_owned()),
        _ => None,
    }
}

impl<'a> ExportVisitor<'a> {
    fn new(
        opts: &'a ExportOptions,
        arms: &[ArmSpec],
        path: &'a Path,
        sink: &'a mut sinks::Sink,
        report: &'a mut ExportReport,
    ) -> Self {
        ExportVisitor {
            opts,
            path,
            sink,
            report,
            arms: arms
                .iter()
                .map(|s| ArmState {
                    spec: s.clone(),
                    latest: episode::Latest::default(),
                    pending: None,
                    open: Vec::new(),
                })
                .collect(),
            routes: HashMap::new(),
            first_ns: None,
            whole_file: None,
            saw_primitive_channel: false,
            error: None,
        }
    }

    /// Finalises every pending row older than `t` (all its messages have been seen).
    fn settle(&mut self, t: u64) {
        for arm in &mut self.arms {
            if let Some(tp) = arm.pending
                && t > tp
            {
                push_row(arm, tp);
                arm.pending = None;
            }
        }
    }

    fn on_first_message(&mut self, t: u64) {
        self.first_ns = Some(t);
        let whole = self.opts.segments.is_empty() && !self.saw_primitive_channel;
        self.whole_file = Some(whole);
        let secs = |s: f64| t.saturating_add((s * 1e9).max(0.0) as u64);
        for arm in &mut self.arms {
            if whole {
                arm.open.push(Open {
                    primitive: "unknown".into(),
                    stitch: -1,
                    condition: String::new(),
                    start_ns: t,
                    end_ns: None,
                    rows: episode::Rows::default(),
                });
            }
            for s in &self.opts.segments {
                arm.open.push(Open {
                    primitive: s.primitive.clone(),
                    stitch: -1,
                    condition: String::new(),
                    start_ns: secs(s.t0),
                    end_ns: Some(secs(s.t1)),
                    rows: episode::Rows::default(),
                });
            }
        }
    }

    fn event(&mut self, v: &Value, log_time: u64) -> Result<()> {
        if !self.opts.segments.is_empty() {
            return Ok(()); // manual segments replace the events
        }
        let SegmentEvent {
            arm: arm_name,
            primitive,
            kind,
            stitch,
            condition_json,
            t_ns: t,
        } = SegmentEvent::decode(v, log_time);
        let Some(ai) = self.arms.iter().position(|a| a.spec.label == arm_name) else {
            return Ok(());
        };
        let arm = &mut self.arms[ai];
        match kind {
            Some(PrimitiveEventKind::Start) => {
                self.report.dropped_aborted += arm.open.len() as u64;
                arm.open.clear();
                arm.open.push(Open {
                    primitive,
                    stitch,
                    condition: condition_json,
                    start_ns: t,
                    end_ns: None,
                    rows: episode::Rows::default(),
                });
            }
            Some(PrimitiveEventKind::End) => {
                if let Some(tp) = arm.pending
                    && tp < t
                {
                    push_row(arm, tp);
                    arm.pending = None;
                }
                let open = std::mem::take(&mut arm.open);
                for o in open {
                    if o.primitive == primitive {
                        self.close(ai, o, t)?;
                    } else {
                        self.report.dropped_aborted += 1;
                    }
                }
            }
            Some(PrimitiveEventKind::Abort) => {
                self.report.dropped_aborted += arm.open.len() as u64;
                arm.open.clear();
            }
            None => {}
        }
        Ok(())
    }

    fn close(&mut self, ai: usize, o: Open, end_ns: u64) -> Result<()> {
        let arm_label = self.arms[ai].spec.label.clone();
        let opts = self.opts;
        let keep = opts.primitive.as_ref().is_none_or(|p| *p == o.primitive)
            && opts
                .arm
                .as_ref()
                .is_none_or(|a| *a == arm_label || !opts.maps.is_empty())
            && opts.stitch.is_none_or(|s| s == o.stitch)
            && opts.time_range.is_none_or(|(a, b)| {
                let s = o.start_ns.saturating_sub(self.first_ns.unwrap_or(0)) as f64 * 1e-9;
                s >= a && s <= b
            });
        if !keep {
            self.report.filtered_out += 1;
            return Ok(());
        }
        if o.rows.is_empty() {
            self.report.dropped_aborted += 1;
            return Ok(());
        }
        let index = self.report.episodes.len() as u64;
        let source_frames = o.rows.len();
        let resample = self.sink.resample_for(&o.rows);
        let ep = Episode::build(
            index,
            o.primitive.clone(),
            arm_label.clone(),
            o.stitch,
            &o.condition,
            o.start_ns,
            o.rows,
            resample,
        )?;
        let frames = ep.len();
        self.sink.write(&ep, self.path)?;
        self.report.frames += frames as u64;
        self.report.episodes.push(EpisodeRecord {
            episode_index: index,
            source: self.path.to_path_buf(),
            primitive: o.primitive,
            arm: arm_label,
            stitch_index: o.stitch,
            start_ns: o.start_ns,
            end_ns,
            source_frames,
            frames,
        });
        Ok(())
    }

    fn finish(mut self) -> Result<()> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        self.settle(u64::MAX);
        for ai in 0..self.arms.len() {
            let open = std::mem::take(&mut self.arms[ai].open);
            for o in open {
                if o.end_ns.is_some() || self.whole_file == Some(true) {
                    let end = o
                        .end_ns
                        .unwrap_or_else(|| o.rows.last_t().unwrap_or(o.start_ns));
                    self.close(ai, o, end)?;
                } else {
                    self.report.dropped_aborted += 1;
                }
            }
        }
        Ok(())
    }
}

fn push_row(arm: &mut ArmState, tp: u64) {
    for o in &mut arm.open {
        if tp >= o.start_ns && o.end_ns.is_none_or(|e| tp < e) {
            o.rows.push(tp, &arm.latest);
        }
    }
}

impl Visitor for ExportVisitor<'_> {
    fn metadata(&mut self, m: &MetadataRec) {
        if m.name == "suture"
            && let Some(model) = m.metadata.get("robot_model")
        {
            self.sink.note_robot_model(model);
        }
    }

    fn channel(&mut self, ch: &Arc<ChannelInfo>) {
        if ch.topic == topics::PRIMITIVE {
            self.saw_primitive_channel = true;
            self.routes.insert(ch.id, Route::Primitive);
            return;
        }
        let mut feeds = Vec::new();
        for (ai, arm) in self.arms.iter().enumerate() {
            for m in &arm.spec.feeds {
                if m.topic == ch.topic {
                    feeds.push((ai, m.target, m.field.clone()));
                }
            }
        }
        if !feeds.is_empty() {
            let mut top: Vec<String> = Vec::new();
            let mut all = false;
            for (_, _, field) in &feeds {
                match field.split('.').next() {
                    Some(f) if !f.is_empty() => top.push(f.to_string()),
                    _ => all = true,
                }
            }
            self.routes
                .insert(ch.id, Route::Feeds(feeds, (!all).then_some(top)));
        }
    }

    fn message(&mut self, m: &MessageRef<'_>) -> Result<()> {
        if self.first_ns.is_none() {
            self.on_first_message(m.log_time);
        }
        let is_primitive = match self.routes.get(&m.channel.id) {
            None => return Ok(()),
            Some(Route::Primitive) => true,
            Some(Route::Feeds(..)) => false,
        };
        let decoded = match self.routes.get(&m.channel.id) {
            Some(Route::Feeds(feeds, Some(top))) => {
                let mut keep: Vec<&str> = top.iter().map(String::as_str).collect();
                // Until an arm has its joint names, also decode the `name` beside its q.
                let need_names = feeds.iter().any(|(ai, t, f)| {
                    *t == Target::Q
                        && self.arms[*ai].latest.names.is_empty()
                        && names_field(f).is_some()
                });
                if need_names {
                    keep.push("name");
                }
                m.channel.decode_fields(m.data, &keep)
            }
            _ => m.channel.decode(m.data),
        };
        let Ok(value) = decoded else {
            self.report.skipped_messages += 1;
            return Ok(());
        };
        self.settle(m.log_time);
        if is_primitive {
            return self.event(&value, m.log_time);
        }
        let Some(Route::Feeds(feeds, _)) = self.routes.get(&m.channel.id) else {
            return Ok(());
        };
        for (ai, target, field) in feeds {
            let arm = &mut self.arms[*ai];
            let Some(v) = value.path(field) else { continue };
            if !arm.latest.set(*target, v) {
                continue;
            }
            if *target == Target::Q {
                arm.pending = Some(m.log_time);
                if arm.latest.names.is_empty()
                    && let Some(names) = names_field(field).and_then(|p| value.path(&p))
                {
                    arm.latest.set_names(names);
                }
            }
        }
        Ok(())
    }
}
