//! The `lerobot` export sink: episodes in, a LeRobot v3.0 or v2.1 dataset out.
//!
//! Features (the same for both versions; a group is written when the first episode has any
//! finite value in it, `observation.state` always):
//!
//! | feature | shape | from |
//! |---|---|---|
//! | `observation.state` | n (+1) | q, then the jaw when recorded; names: joint names, `jaw` |
//! | `action` | n (+1) | the next frame's state (the last frame repeats itself); `--action tip`: the next tip pose and jaw (8) |
//! | `observation.velocity`, `observation.effort` | n | dq, tau |
//! | `observation.tip_pose`, `observation.flange_pose` | 7 | x y z qx qy qz qw |
//! | `observation.wrench`, `observation.wrench_estimated` | 6 | sensor and estimated wrench |
//! | `observation.condition` | C | the segment's numeric condition fields (constant per episode) |
//!
//! then LeRobot's `timestamp` (float32), `frame_index`, `episode_index`, `index`, `task_index`.
//! One task per primitive (the task string is the primitive's name). `arm` and `stitch_index`
//! are extra per-episode columns of the episode metadata.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::builder::{Float64Builder, Int64Builder, ListBuilder, StringBuilder};
use arrow_array::{
    ArrayRef, FixedSizeListArray, Float32Array, Int64Array, LargeStringArray, RecordBatch,
    StringArray,
};
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use serde_json::{Value as J, json};

use super::stats::{FeatureStats, QUANTILE_KEYS};
use super::{
    ActionSpace, CHUNK_SIZE, DEFAULT_VIDEO_FILE_SIZE_MB, LerobotOptions, POSE_NAMES, V21_DATA_PATH,
    V30_DATA_PATH, Version, WRENCH_NAMES, features, format_path,
};
use crate::error::{Error, Result, arrow_err, io_err, pq_err};
use crate::export::{Episode, Layout, Resample, Rows};

/// The frame rate used when no episode tells one (the recorder's 100 Hz).
const FALLBACK_FPS: u32 = 100;

/// A group of columns that becomes one float32 feature.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Group {
    State,
    Action,
    Velocity,
    Effort,
    Tip,
    Flange,
    Wrench,
    WrenchEstimated,
    Condition,
}

impl Group {
    fn feature(self) -> &'static str {
        match self {
            Group::State => features::STATE,
            Group::Action => features::ACTION,
            Group::Velocity => features::VELOCITY,
            Group::Effort => features::EFFORT,
            Group::Tip => features::TIP_POSE,
            Group::Flange => features::FLANGE_POSE,
            Group::Wrench => features::WRENCH,
            Group::WrenchEstimated => features::WRENCH_ESTIMATED,
            Group::Condition => features::CONDITION,
        }
    }
}

/// The dataset's shape, fixed by its first episode.
struct Shape {
    layout: Layout,
    joint_names: Vec<String>,
    jaw: bool,
    action: ActionSpace,
    cond_names: Vec<String>,
    /// Groups written, in column order, with their element names.
    groups: Vec<(Group, Vec<String>)>,
    arrow: SchemaRef,
    /// LeRobot's `features` dict, in column order.
    features: Vec<(String, J)>,
}

impl Shape {
    fn from_first(ep: &Episode, action: ActionSpace, source: &Path) -> Result<Shape> {
        let l = &ep.layout;
        let n = l.n;
        let t = ep.len();
        let any_finite = |start: usize, width: usize| {
            (0..t).any(|i| {
                ep.row(i)[start..start + width]
                    .iter()
                    .any(|v| v.is_finite())
            })
        };
        let joint_names: Vec<String> = if ep.joint_names.len() == n {
            ep.joint_names.clone()
        } else {
            (0..n).map(|i| format!("q_{i}")).collect()
        };
        let jaw = any_finite(l.jaw(), 1);
        let tip = any_finite(l.tip(), 7);
        if action == ActionSpace::Tip && !tip {
            return Err(Error::BadArgument {
                what: "--action",
                value: "tip".into(),
                reason: format!(
                    "the first episode ({} in {}) has no tip pose",
                    ep.primitive,
                    source.display()
                ),
            });
        }
        let mut state_names = joint_names.clone();
        if jaw {
            state_names.push("jaw".into());
        }
        let names = |v: &[&str]| v.iter().map(|s| (*s).to_owned()).collect::<Vec<_>>();
        let cond_names: Vec<String> = ep.condition.iter().map(|(k, _)| k.clone()).collect();
        let mut groups = vec![(Group::State, state_names.clone())];
        groups.push((
            Group::Action,
            match action {
                ActionSpace::Joint => state_names,
                ActionSpace::Tip => {
                    let mut v = names(&POSE_NAMES);
                    if jaw {
                        v.push("jaw".into());
                    }
                    v
                }
            },
        ));
        for (g, start, width, nm) in [
            (Group::Velocity, n, n, joint_names.clone()),
            (Group::Effort, 2 * n, n, joint_names.clone()),
            (Group::Tip, l.tip(), 7, names(&POSE_NAMES)),
            (Group::Flange, l.flange(), 7, names(&POSE_NAMES)),
            (Group::Wrench, l.wrench_sensor(), 6, names(&WRENCH_NAMES)),
            (
                Group::WrenchEstimated,
                l.wrench_estimated(),
                6,
                names(&WRENCH_NAMES),
            ),
        ] {
            if width > 0 && any_finite(start, width) {
                groups.push((g, nm));
            }
        }
        if !cond_names.is_empty() {
            groups.push((Group::Condition, cond_names.clone()));
        }
        let element = Arc::new(Field::new("element", DataType::Float32, true));
        let mut fields = Vec::new();
        let mut feats = Vec::new();
        for (g, nm) in &groups {
            fields.push(Field::new(
                g.feature(),
                DataType::FixedSizeList(element.clone(), nm.len() as i32),
                true,
            ));
            feats.push((
                g.feature().to_owned(),
                json!({"dtype": "float32", "shape": [nm.len()], "names": nm}),
            ));
        }
        fields.push(Field::new("timestamp", DataType::Float32, true));
        feats.push((
            "timestamp".into(),
            json!({"dtype": "float32", "shape": [1], "names": null}),
        ));
        for name in ["frame_index", "episode_index", "index", "task_index"] {
            fields.push(Field::new(name, DataType::Int64, true));
            feats.push((
                name.into(),
                json!({"dtype": "int64", "shape": [1], "names": null}),
            ));
        }
        Ok(Shape {
            layout: l.clone(),
            joint_names,
            jaw,
            action,
            cond_names,
            groups,
            arrow: Arc::new(Schema::new(fields)),
            features: feats,
        })
    }

    /// The float32 values of one group for every frame, row-major.
    fn values(&self, g: Group, ep: &Episode, cond: &[f64]) -> Vec<f32> {
        let l = &self.layout;
        let n = l.n;
        let t = ep.len();
        let mut out = Vec::new();
        let span = |out: &mut Vec<f32>, row: &[f64], start: usize, width: usize| {
            out.extend(row[start..start + width].iter().map(|&v| v as f32));
        };
        for i in 0..t {
            let row = ep.row(i);
            let next = ep.row((i + 1).min(t - 1));
            match g {
                Group::State | Group::Action => {
                    let src = if g == Group::State { row } else { next };
                    if g == Group::Action && self.action == ActionSpace::Tip {
                        span(&mut out, src, l.tip(), 7);
                    } else {
                        span(&mut out, src, 0, n);
                    }
                    if self.jaw {
                        span(&mut out, src, l.jaw(), 1);
                    }
                }
                Group::Velocity => span(&mut out, row, n, n),
                Group::Effort => span(&mut out, row, 2 * n, n),
                Group::Tip => span(&mut out, row, l.tip(), 7),
                Group::Flange => span(&mut out, row, l.flange(), 7),
                Group::Wrench => span(&mut out, row, l.wrench_sensor(), 6),
                Group::WrenchEstimated => span(&mut out, row, l.wrench_estimated(), 6),
                Group::Condition => out.extend(cond.iter().map(|&v| v as f32)),
            }
        }
        out
    }

    /// LeRobot's `features` as a JSON object (insertion order kept where serde_json keeps it).
    fn features_json(&self) -> J {
        J::Object(self.features.iter().cloned().collect())
    }

    /// The `huggingface` schema metadata `datasets` writes beside the Parquet schema.
    fn hf_metadata(&self, version: Version) -> String {
        let list_type = match version {
            Version::V30 => "List",
            Version::V21 => "Sequence",
        };
        let mut f = serde_json::Map::new();
        for (g, nm) in &self.groups {
            f.insert(
                g.feature().to_owned(),
                json!({"feature": {"dtype": "float32", "_type": "Value"}, "length": nm.len(), "_type": list_type}),
            );
        }
        f.insert(
            "timestamp".into(),
            json!({"dtype": "float32", "_type": "Value"}),
        );
        for name in ["frame_index", "episode_index", "index", "task_index"] {
            f.insert(name.into(), json!({"dtype": "int64", "_type": "Value"}));
        }
        json!({"info": {"features": f}}).to_string()
    }
}

/// What is kept per written episode (small: stats are a few numbers per dimension).
struct EpisodeMeta {
    index: u64,
    task: String,
    length: u64,
    from: u64,
    chunk: u64,
    file: u64,
    arm: String,
    stitch: i64,
    /// One per feature, in [`Shape::features`] order.
    stats: Vec<FeatureStats>,
}

struct DataFile {
    path: PathBuf,
    writer: ArrowWriter<BufWriter<File>>,
    frames: u64,
}

/// Writes a LeRobot dataset episode by episode (v3.0: into chunked data files, v2.1: one file
/// per episode) and its metadata at [`LerobotSink::finish`].
pub(crate) struct LerobotSink {
    opts: LerobotOptions,
    out_dir: PathBuf,
    requested: Resample,
    fps: Option<u32>,
    robot_type: Option<String>,
    shape: Option<Shape>,
    tasks: Vec<String>,
    episodes: Vec<EpisodeMeta>,
    total_frames: u64,
    data: Option<DataFile>,
    /// (chunk, file) of the v3.0 data file being written or next to open.
    data_file: (u64, u64),
    outputs: Vec<PathBuf>,
    scratch: Vec<u32>,
}

impl std::fmt::Debug for LerobotSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LerobotSink")
            .field("out_dir", &self.out_dir)
            .field("episodes", &self.episodes.len())
            .finish()
    }
}

/// Snappy, like LeRobot's own writer (`pq.ParquetWriter(..., compression="snappy")`).
fn props() -> WriterProperties {
    WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .set_dictionary_enabled(false)
        .build()
}

fn write_parquet(path: &Path, batch: &RecordBatch) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    }
    let file = File::create(path).map_err(io_err(path))?;
    let mut w = ArrowWriter::try_new(BufWriter::new(file), batch.schema(), Some(props()))
        .map_err(pq_err(path))?;
    w.write(batch).map_err(pq_err(path))?;
    w.close().map_err(pq_err(path))?;
    Ok(())
}

impl LerobotSink {
    /// # Errors
    /// [`Error::BadArgument`] for a resampling LeRobot cannot hold (`--length`, a rate that is
    /// not a whole number of Hz).
    pub(crate) fn new(opts: LerobotOptions, out_dir: &Path, resample: Resample) -> Result<Self> {
        let fps = match resample {
            Resample::Length { n } => {
                return Err(Error::BadArgument {
                    what: "--length",
                    value: n.to_string(),
                    reason: "a LeRobot dataset has one frame rate: give --rate HZ or neither"
                        .into(),
                });
            }
            Resample::Rate { hz } if hz.fract() != 0.0 || !(1.0..=1e6).contains(&hz) => {
                return Err(Error::BadArgument {
                    what: "--rate",
                    value: hz.to_string(),
                    reason: "LeRobot's fps is a whole number of frames per second".into(),
                });
            }
            Resample::Rate { hz } => Some(hz as u32),
            Resample::None => None,
        };
        if opts.data_file_size_mb == 0 {
            return Err(Error::BadArgument {
                what: "data file size",
                value: "0".into(),
                reason: "must be at least 1 MB".into(),
            });
        }
        Ok(LerobotSink {
            opts,
            out_dir: out_dir.to_path_buf(),
            requested: resample,
            fps,
            robot_type: None,
            shape: None,
            tasks: Vec::new(),
            episodes: Vec::new(),
            total_frames: 0,
            data: None,
            data_file: (0, 0),
            outputs: Vec::new(),
            scratch: Vec::new(),
        })
    }

    /// `--rate` as given; without it, the first episode's median frame rate (rounded to whole
    /// Hz) for every episode.
    pub(crate) fn resample_for(&mut self, rows: &Rows) -> Resample {
        if self.fps.is_none()
            && let Some(dt) = rows.median_dt_s()
            && dt > 0.0
        {
            self.fps = Some(((1.0 / dt).round() as u32).max(1));
        }
        match self.requested {
            Resample::Length { .. } => self.requested,
            _ => Resample::Rate {
                hz: f64::from(self.fps.unwrap_or(FALLBACK_FPS)),
            },
        }
    }

    pub(crate) fn note_robot_model(&mut self, model: &str) {
        if self.robot_type.is_none() && !model.is_empty() {
            self.robot_type = Some(model.to_owned());
        }
    }

    /// Writes one episode.
    ///
    /// # Errors
    /// [`Error::BadArgument`] when it does not fit the dataset's first episode (joint count,
    /// joint names, condition fields), [`Error::Parquet`] / [`Error::Io`] writing.
    pub(crate) fn write(&mut self, ep: &Episode, source: &Path) -> Result<()> {
        if ep.is_empty() {
            return Ok(());
        }
        if self.shape.is_none() {
            self.shape = Some(Shape::from_first(ep, self.opts.action, source)?);
        }
        let Some(shape) = self.shape.as_ref() else {
            return Ok(());
        };
        let mismatch = |reason: String| Error::BadArgument {
            what: "episode",
            value: format!("{} ({}) in {}", ep.primitive, ep.arm, source.display()),
            reason,
        };
        if ep.layout != shape.layout {
            return Err(mismatch(format!(
                "it has {} joints but the dataset's first episode has {}",
                ep.layout.n, shape.layout.n
            )));
        }
        if ep.joint_names.len() == shape.layout.n && ep.joint_names != shape.joint_names {
            return Err(mismatch(format!(
                "its joints {:?} differ from the dataset's {:?}",
                ep.joint_names, shape.joint_names
            )));
        }
        let cond: Vec<f64> = shape
            .cond_names
            .iter()
            .map(|c| ep.condition.iter().find(|(n, _)| n == c).map(|(_, v)| *v))
            .collect::<Option<Vec<f64>>>()
            .filter(|_| ep.condition.len() == shape.cond_names.len())
            .ok_or_else(|| {
                let have: Vec<&str> = ep.condition.iter().map(|(n, _)| n.as_str()).collect();
                mismatch(format!(
                    "its condition fields {have:?} differ from the dataset's {:?} (export one primitive at a time with --primitive)",
                    shape.cond_names
                ))
            })?;
        let task_index = match self.tasks.iter().position(|t| *t == ep.primitive) {
            Some(i) => i,
            None => {
                self.tasks.push(ep.primitive.clone());
                self.tasks.len() - 1
            }
        } as i64;
        let t = ep.len();
        let from = self.total_frames;
        let element = Arc::new(Field::new("element", DataType::Float32, true));
        let mut cols: Vec<ArrayRef> = Vec::with_capacity(shape.groups.len() + 5);
        let mut stats = Vec::with_capacity(shape.features.len());
        let mut as_f64 = Vec::new();
        let out_for_errors = self.out_dir.clone();
        for (g, names) in &shape.groups {
            let values = shape.values(*g, ep, &cond);
            as_f64.clear();
            as_f64.extend(values.iter().map(|&v| f64::from(v)));
            stats.push(FeatureStats::compute(
                &as_f64,
                names.len(),
                &mut self.scratch,
            ));
            let arr = FixedSizeListArray::try_new(
                element.clone(),
                names.len() as i32,
                Arc::new(Float32Array::from(values)),
                None,
            )
            .map_err(arrow_err(&out_for_errors))?;
            cols.push(Arc::new(arr));
        }
        // LeRobot computes the timestamp's stats from the float64 `frame_index / fps` it holds
        // before casting, and the indices' from int64.
        stats.push(FeatureStats::compute(&ep.timestamp, 1, &mut self.scratch));
        cols.push(Arc::new(Float32Array::from_iter_values(
            ep.timestamp.iter().map(|&v| v as f32),
        )));
        let ints: [Vec<i64>; 4] = [
            (0..t as i64).collect(),
            vec![ep.index as i64; t],
            (from as i64..(from + t as u64) as i64).collect(),
            vec![task_index; t],
        ];
        for v in ints {
            as_f64.clear();
            as_f64.extend(v.iter().map(|&x| x as f64));
            stats.push(FeatureStats::compute(&as_f64, 1, &mut self.scratch));
            cols.push(Arc::new(Int64Array::from(v)));
        }
        let schema = shape.arrow.clone();
        let hf = shape.hf_metadata(self.opts.version);
        let mut md = std::collections::HashMap::new();
        md.insert("huggingface".to_owned(), hf);
        let schema = Arc::new(schema.as_ref().clone().with_metadata(md));
        let batch =
            RecordBatch::try_new(schema.clone(), cols).map_err(arrow_err(&out_for_errors))?;
        let (chunk, file) = match self.opts.version {
            Version::V21 => {
                let chunk = ep.index / CHUNK_SIZE;
                let path = self.out_dir.join(format_path(
                    V21_DATA_PATH,
                    &[("episode_chunk", chunk), ("episode_index", ep.index)],
                ));
                write_parquet(&path, &batch)?;
                self.outputs.push(path);
                (chunk, 0)
            }
            Version::V30 => self.append_v30(&batch, schema)?,
        };
        self.total_frames += t as u64;
        self.episodes.push(EpisodeMeta {
            index: ep.index,
            task: ep.primitive.clone(),
            length: t as u64,
            from,
            chunk,
            file,
            arm: ep.arm.clone(),
            stitch: ep.stitch,
            stats,
        });
        Ok(())
    }

    /// Appends one episode to the current v3.0 data file, first moving to the next file when
    /// this one would pass the size limit (LeRobot's rule: current size plus the episode at the
    /// file's average bytes per frame).
    fn append_v30(&mut self, batch: &RecordBatch, schema: SchemaRef) -> Result<(u64, u64)> {
        let limit = self.opts.data_file_size_mb as f64 * 1024.0 * 1024.0;
        if let Some(d) = &self.data {
            let size = (d.writer.bytes_written() + d.writer.in_progress_size()) as f64;
            let per_frame = size / d.frames.max(1) as f64;
            if size + per_frame * batch.num_rows() as f64 >= limit {
                self.close_data()?;
                let (c, f) = self.data_file;
                self.data_file = if f + 1 == CHUNK_SIZE {
                    (c + 1, 0)
                } else {
                    (c, f + 1)
                };
            }
        }
        if self.data.is_none() {
            let (c, f) = self.data_file;
            let path = self.out_dir.join(format_path(
                V30_DATA_PATH,
                &[("chunk_index", c), ("file_index", f)],
            ));
            if let Some(dir) = path.parent() {
                std::fs::create_dir_all(dir).map_err(io_err(dir))?;
            }
            let out = File::create(&path).map_err(io_err(&path))?;
            let writer = ArrowWriter::try_new(BufWriter::new(out), schema, Some(props()))
                .map_err(pq_err(&path))?;
            self.data = Some(DataFile {
                path,
                writer,
                frames: 0,
            });
        }
        if let Some(d) = &mut self.data {
            d.writer.write(batch).map_err(pq_err(&d.path))?;
            // One row group per episode, as LeRobot's `write_table` per episode gives.
            d.writer.flush().map_err(pq_err(&d.path))?;
            d.frames += batch.num_rows() as u64;
        }
        Ok(self.data_file)
    }

    fn close_data(&mut self) -> Result<()> {
        if let Some(d) = self.data.take() {
            d.writer.close().map_err(pq_err(&d.path))?;
            self.outputs.push(d.path);
        }
        Ok(())
    }

    /// Closes the data and writes the metadata; returns every file written.
    ///
    /// # Errors
    /// [`Error::Parquet`] / [`Error::Io`].
    pub(crate) fn finish(mut self) -> Result<Vec<PathBuf>> {
        self.close_data()?;
        let meta = self.out_dir.join("meta");
        std::fs::create_dir_all(&meta).map_err(io_err(&meta))?;
        let names: Vec<(String, bool)> = match &self.shape {
            Some(s) => s
                .features
                .iter()
                .map(|(n, f)| (n.clone(), f["dtype"] == "int64"))
                .collect(),
            None => Vec::new(),
        };
        let mut totals = serde_json::Map::new();
        for (i, (name, int)) in names.iter().enumerate() {
            if let Some(s) = FeatureStats::aggregate(self.episodes.iter().map(|e| &e.stats[i])) {
                totals.insert(name.clone(), s.to_json(*int));
            }
        }
        let write = |name: &str, text: String| -> Result<PathBuf> {
            let p = meta.join(name);
            std::fs::write(&p, text).map_err(io_err(&p))?;
            Ok(p)
        };
        let features = self
            .shape
            .as_ref()
            .map(Shape::features_json)
            .unwrap_or(json!({}));
        let fps = self.fps.unwrap_or(FALLBACK_FPS);
        let n_eps = self.episodes.len();
        let mut outs = Vec::new();
        match self.opts.version {
            Version::V30 => {
                let info = json!({
                    "codebase_version": Version::V30.as_str(),
                    "robot_type": self.robot_type,
                    "total_episodes": n_eps,
                    "total_frames": self.total_frames,
                    "total_tasks": self.tasks.len(),
                    "chunks_size": CHUNK_SIZE,
                    "data_files_size_in_mb": self.opts.data_file_size_mb,
                    "video_files_size_in_mb": DEFAULT_VIDEO_FILE_SIZE_MB,
                    "fps": fps,
                    "splits": {"train": format!("0:{n_eps}")},
                    "data_path": V30_DATA_PATH,
                    "video_path": null,
                    "features": features,
                });
                outs.push(write("info.json", pretty(&info))?);
                outs.push(write("stats.json", pretty(&J::Object(totals)))?);
                let p = meta.join("tasks.parquet");
                write_parquet(&p, &self.tasks_batch(&p)?)?;
                outs.push(p);
                let p = meta.join("episodes/chunk-000/file-000.parquet");
                write_parquet(&p, &self.episodes_batch(&names, &p)?)?;
                outs.push(p);
            }
            Version::V21 => {
                let chunks = (n_eps as u64).div_ceil(CHUNK_SIZE).max(1);
                let info = json!({
                    "codebase_version": Version::V21.as_str(),
                    "robot_type": self.robot_type,
                    "total_episodes": n_eps,
                    "total_frames": self.total_frames,
                    "total_tasks": self.tasks.len(),
                    "total_videos": 0,
                    "total_chunks": chunks,
                    "chunks_size": CHUNK_SIZE,
                    "fps": fps,
                    "splits": {"train": format!("0:{n_eps}")},
                    "data_path": V21_DATA_PATH,
                    "video_path": null,
                    "features": features,
                });
                outs.push(write("info.json", pretty(&info))?);
                let lines = |items: Vec<J>| items.iter().map(|v| format!("{v}\n")).collect();
                outs.push(write(
                    "episodes.jsonl",
                    lines(
                        self.episodes
                            .iter()
                            .map(|e| {
                                json!({"episode_index": e.index, "tasks": [e.task], "length": e.length,
                                       "arm": e.arm, "stitch_index": e.stitch})
                            })
                            .collect(),
                    ),
                )?);
                outs.push(write(
                    "tasks.jsonl",
                    lines(
                        self.tasks
                            .iter()
                            .enumerate()
                            .map(|(i, t)| json!({"task_index": i, "task": t}))
                            .collect(),
                    ),
                )?);
                outs.push(write(
                    "episodes_stats.jsonl",
                    lines(
                        self.episodes
                            .iter()
                            .map(|e| {
                                let s: serde_json::Map<String, J> = names
                                    .iter()
                                    .zip(&e.stats)
                                    .map(|((n, int), s)| (n.clone(), s.to_json(*int)))
                                    .collect();
                                json!({"episode_index": e.index, "stats": s})
                            })
                            .collect(),
                    ),
                )?);
                // Not part of v2.1 (which aggregates episodes_stats.jsonl on load), but the
                // file older v2.x readers and GR00T's loader look for.
                outs.push(write("stats.json", pretty(&J::Object(totals)))?);
            }
        }
        self.outputs.extend(outs);
        Ok(self.outputs)
    }

    /// `meta/tasks.parquet` as pandas writes `DataFrame({"task_index": ...}, index=tasks)`.
    fn tasks_batch(&self, path: &Path) -> Result<RecordBatch> {
        let pandas = json!({
            "index_columns": ["__index_level_0__"],
            "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode",
                                "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
            "columns": [
                {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                 "numpy_type": "int64", "metadata": null},
                {"name": null, "field_name": "__index_level_0__", "pandas_type": "unicode",
                 "numpy_type": "object", "metadata": null}
            ],
            "attributes": {},
            "creator": {"library": "suture-recordings", "version": env!("CARGO_PKG_VERSION")},
            "pandas_version": "2.2.0"
        });
        let mut md = std::collections::HashMap::new();
        md.insert("pandas".to_owned(), pandas.to_string());
        let schema = Schema::new(vec![
            Field::new("task_index", DataType::Int64, true),
            Field::new("__index_level_0__", DataType::LargeUtf8, true),
        ])
        .with_metadata(md);
        RecordBatch::try_new(
            Arc::new(schema),
            vec![
                Arc::new(Int64Array::from_iter_values(0..self.tasks.len() as i64)),
                Arc::new(LargeStringArray::from_iter_values(self.tasks.iter())),
            ],
        )
        .map_err(arrow_err(path))
    }

    /// `meta/episodes/chunk-000/file-000.parquet`, LeRobot's columns in LeRobot's order, then
    /// `arm` and `stitch_index`.
    fn episodes_batch(&self, names: &[(String, bool)], path: &Path) -> Result<RecordBatch> {
        let eps = &self.episodes;
        let mut fields = Vec::new();
        let mut cols: Vec<ArrayRef> = Vec::new();
        let int_col = |f: &dyn Fn(&EpisodeMeta) -> i64| -> ArrayRef {
            Arc::new(Int64Array::from_iter_values(eps.iter().map(f)))
        };
        let mut push = |name: &str, col: ArrayRef| {
            fields.push(Field::new(name, col.data_type().clone(), true));
            cols.push(col);
        };
        push("episode_index", int_col(&|e| e.index as i64));
        let mut tasks = ListBuilder::new(StringBuilder::new()).with_field(Field::new(
            "element",
            DataType::Utf8,
            true,
        ));
        for e in eps {
            tasks.values().append_value(&e.task);
            tasks.append(true);
        }
        push("tasks", Arc::new(tasks.finish()));
        push("length", int_col(&|e| e.length as i64));
        push("data/chunk_index", int_col(&|e| e.chunk as i64));
        push("data/file_index", int_col(&|e| e.file as i64));
        push("dataset_from_index", int_col(&|e| e.from as i64));
        push("dataset_to_index", int_col(&|e| (e.from + e.length) as i64));
        for (i, (name, int)) in names.iter().enumerate() {
            let floats = |pick: &dyn Fn(&FeatureStats) -> &Vec<f64>| -> ArrayRef {
                let mut b = ListBuilder::new(Float64Builder::new()).with_field(Field::new(
                    "element",
                    DataType::Float64,
                    true,
                ));
                for e in eps {
                    for &v in pick(&e.stats[i]) {
                        b.values().append_value(v);
                    }
                    b.append(true);
                }
                Arc::new(b.finish())
            };
            let ints = |pick: &dyn Fn(&FeatureStats) -> Vec<i64>| -> ArrayRef {
                let mut b = ListBuilder::new(Int64Builder::new()).with_field(Field::new(
                    "element",
                    DataType::Int64,
                    true,
                ));
                for e in eps {
                    for v in pick(&e.stats[i]) {
                        b.values().append_value(v);
                    }
                    b.append(true);
                }
                Arc::new(b.finish())
            };
            let as_ints = |v: &Vec<f64>| v.iter().map(|&x| x as i64).collect::<Vec<i64>>();
            let key = |k: &str| format!("stats/{name}/{k}");
            if *int {
                push(&key("min"), ints(&|s| as_ints(&s.min)));
                push(&key("max"), ints(&|s| as_ints(&s.max)));
            } else {
                push(&key("min"), floats(&|s| &s.min));
                push(&key("max"), floats(&|s| &s.max));
            }
            push(&key("mean"), floats(&|s| &s.mean));
            push(&key("std"), floats(&|s| &s.std));
            push(&key("count"), ints(&|s| vec![s.count as i64]));
            for (qi, qk) in QUANTILE_KEYS.iter().enumerate() {
                push(&key(qk), floats(&|s| &s.quantiles[qi]));
            }
        }
        push("meta/episodes/chunk_index", int_col(&|_| 0));
        push("meta/episodes/file_index", int_col(&|_| 0));
        push(
            "arm",
            Arc::new(StringArray::from_iter_values(eps.iter().map(|e| &e.arm))),
        );
        push("stitch_index", int_col(&|e| e.stitch));
        RecordBatch::try_new(Arc::new(Schema::new(fields)), cols).map_err(arrow_err(path))
    }
}

fn pretty(v: &J) -> String {
    serde_json::to_string_pretty(v).unwrap_or_default()
}
