//! Training data: the Parquet export of `suture-recordings`, grouped into demonstrations.
//!
//! The export has one file per primitive with flat columns: `episode_index`, `frame_index`,
//! `timestamp`, `t_norm`, `primitive`, `arm`, `stitch_index`, `q_0..q_{n-1}`, `dq_*`, `tau_*`,
//! `flange_*`, `tip_x tip_y tip_z tip_q*`, `wrench_*`, `jaw`, then the condition fields as
//! `cond_<name>`. This module reads the columns it needs (`episode_index`, `frame_index`,
//! `t_norm`, `primitive`, `arm`, `q_*`, `tip_x/y/z` when present, `cond_*`) and ignores the rest.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::{Array, ArrayRef, RecordBatch, cast::AsArray, types};
use arrow_schema::DataType;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use sha2::{Digest, Sha256};

use crate::{ConditionField, Error, Normalization, Result};

/// One demonstration of one primitive by one arm.
#[derive(Debug, Clone, PartialEq)]
pub struct Demo {
    /// Episode index in the export.
    pub episode: i64,
    /// Normalised times, non-decreasing in [0, 1] (length T).
    pub t: Vec<f64>,
    /// Joint angles, `T x dof` row-major, radians.
    pub q: Vec<f64>,
    /// Tool-tip positions in the recording's frame (the cell's world), `T x 3` row-major,
    /// metres (if exported).
    pub tip: Option<Vec<f64>>,
    /// Tool-tip orientations in the same frame, `T x 4` row-major quaternions `x y z w` (if
    /// exported).
    pub tip_rot: Option<Vec<f64>>,
    /// `world_from_frame` of the segment's task frame, `[x y z qx qy qz qw]`, from the
    /// `cond_frame_*` fields (recordings since task frames; not a model input).
    pub frame: Option<[f64; 7]>,
    /// The condition vector (length C), in the units of [`Dataset::condition`].
    pub condition: Vec<f64>,
    /// Duration of the demonstration, seconds (from `timestamp`, 0 if absent).
    pub duration_s: f64,
}

impl Demo {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// True when the demonstration has no frames.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
}

/// The demonstrations of one primitive and arm.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    /// Primitive name.
    pub primitive: String,
    /// Arm name.
    pub arm: String,
    /// Number of channels per frame: joints, or 9 in task space.
    pub dof: usize,
    /// Channel names (`q_0`.. unless the export names them otherwise; the task channels in
    /// task space).
    pub joint_names: Vec<String>,
    /// Joint space as read; task space after [`Dataset::to_task_space`].
    pub space: crate::Space,
    /// The task frame (task space only).
    pub frame: Option<String>,
    /// Condition fields (names from `cond_<name>` columns, units from [`unit_for`]).
    pub condition: Vec<ConditionField>,
    /// Demonstrations, by episode index.
    pub demos: Vec<Demo>,
    /// SHA-256 (hex) of the Parquet file's bytes.
    pub sha256: String,
    /// The file read.
    pub source: PathBuf,
}

/// The unit of a condition field, from its name: `*_x/_y/_z` and `*_m` are metres, `q*` and
/// `*_rad` radians, `*_s` seconds, anything else dimensionless (`1`).
pub fn unit_for(name: &str) -> &'static str {
    let ends = |s: &str| name.ends_with(s);
    if ends("_x") || ends("_y") || ends("_z") || ends("_m") {
        "m"
    } else if ends("_rad") || name.starts_with('q') {
        "rad"
    } else if ends("_s") {
        "s"
    } else {
        "1"
    }
}

impl Dataset {
    /// Finds the export file for `primitive` in `dir` (`<primitive>.parquet`, else any
    /// `*.parquet` holding that primitive) and reads the demonstrations of `arm`.
    ///
    /// # Errors
    /// [`Error::Io`], [`Error::Parquet`], [`Error::Dataset`] when no file or no episode matches
    /// or a needed column is missing.
    pub fn load(dir: &Path, primitive: &str, arm: &str) -> Result<Self> {
        let direct = dir.join(format!("{primitive}.parquet"));
        if direct.is_file() {
            return Self::read_file(&direct, primitive, arm);
        }
        if dir.is_file() {
            return Self::read_file(dir, primitive, arm);
        }
        let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|e| Error::io(dir, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "parquet"))
            .collect();
        files.sort();
        for f in &files {
            match Self::read_file(f, primitive, arm) {
                Ok(d) => return Ok(d),
                Err(Error::Dataset(_)) => continue,
                Err(e) => return Err(e),
            }
        }
        Err(Error::Dataset(format!(
            "no Parquet file in {} holds primitive {primitive:?} for arm {arm:?} ({} files looked at)",
            dir.display(),
            files.len()
        )))
    }

    /// Reads one Parquet file, keeping the rows of `primitive` and `arm`.
    ///
    /// # Errors
    /// As [`Dataset::load`].
    pub fn read_file(path: &Path, primitive: &str, arm: &str) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        let sha256 = hex(&Sha256::digest(&bytes));
        drop(bytes);
        let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let reader = ParquetRecordBatchReaderBuilder::try_new(file)?.build()?;
        let mut builders: BTreeMap<i64, Vec<Row>> = BTreeMap::new();
        let mut layout: Option<Layout> = None;
        for batch in reader {
            let batch = batch?;
            let lay = match &layout {
                Some(l) => l.clone(),
                None => {
                    let l = Layout::from_batch(&batch)?;
                    layout = Some(l.clone());
                    l
                }
            };
            collect_rows(&batch, &lay, primitive, arm, &mut builders)?;
        }
        let layout =
            layout.ok_or_else(|| Error::Dataset(format!("{} is empty", path.display())))?;
        if builders.is_empty() {
            return Err(Error::Dataset(format!(
                "{} has no rows for primitive {primitive:?} and arm {arm:?}",
                path.display()
            )));
        }
        let dof = layout.q.len();
        let mut demos = Vec::with_capacity(builders.len());
        for (episode, mut rows) in builders {
            rows.sort_by_key(|r| r.frame);
            let n = rows.len();
            let mut demo = Demo {
                episode,
                t: Vec::with_capacity(n),
                q: Vec::with_capacity(n * dof),
                tip: layout.tip.is_some().then(|| Vec::with_capacity(n * 3)),
                tip_rot: layout.tip_rot.is_some().then(|| Vec::with_capacity(n * 4)),
                frame: rows[0].task_frame,
                condition: rows[0].condition.clone(),
                duration_s: rows[n - 1].timestamp - rows[0].timestamp,
            };
            for r in &rows {
                demo.t.push(r.t);
                demo.q.extend_from_slice(&r.q);
                if let Some(tip) = &mut demo.tip {
                    tip.extend_from_slice(&r.tip);
                }
                if let Some(rot) = &mut demo.tip_rot {
                    rot.extend_from_slice(&r.tip_rot);
                }
            }
            if let Some(bad) = demo.t.windows(2).position(|w| w[1] < w[0]) {
                return Err(Error::Dataset(format!(
                    "episode {episode}: t_norm decreases at frame {}",
                    bad + 1
                )));
            }
            if demo.q.iter().chain(&demo.condition).any(|x| !x.is_finite()) {
                return Err(Error::Dataset(format!(
                    "episode {episode}: non-finite joint or condition value"
                )));
            }
            demos.push(demo);
        }
        Ok(Dataset {
            primitive: primitive.to_owned(),
            arm: arm.to_owned(),
            dof,
            joint_names: (0..dof).map(|i| format!("q_{i}")).collect(),
            space: crate::Space::Joint,
            frame: None,
            condition: layout
                .cond_names
                .iter()
                .map(|n| ConditionField {
                    name: n.clone(),
                    unit: unit_for(n).to_owned(),
                })
                .collect(),
            demos,
            sha256,
            source: path.to_owned(),
        })
    }

    /// Number of condition fields C.
    pub fn conditions(&self) -> usize {
        self.condition.len()
    }

    /// Mean demonstration duration, seconds (4 s when the export has no usable timestamps).
    pub fn mean_duration_s(&self) -> f64 {
        let d: f64 =
            self.demos.iter().map(|d| d.duration_s).sum::<f64>() / self.demos.len().max(1) as f64;
        if d.is_finite() && d > 0.0 { d } else { 4.0 }
    }

    /// The range of each condition field over the demonstrations (`None` without any).
    pub fn training_range(&self) -> Option<crate::TrainingRange> {
        let c = self.conditions();
        let mut lo = vec![f64::INFINITY; c];
        let mut hi = vec![f64::NEG_INFINITY; c];
        for d in &self.demos {
            for ((l, h), x) in lo.iter_mut().zip(hi.iter_mut()).zip(&d.condition) {
                *l = l.min(*x);
                *h = h.max(*x);
            }
        }
        (!self.demos.is_empty() && lo.iter().chain(&hi).all(|v| v.is_finite())).then_some(
            crate::TrainingRange {
                condition_min: lo,
                condition_max: hi,
            },
        )
    }

    /// Normalisation statistics: per-field condition mean/std over demonstrations, per-joint q
    /// mean/std over all frames. Standard deviations below 1e-6 (constant fields) become 1.
    pub fn normalization(&self) -> Normalization {
        let c = self.conditions();
        let mut cm = vec![0.0; c];
        let mut cs = vec![0.0; c];
        let e = self.demos.len().max(1) as f64;
        for d in &self.demos {
            for (m, x) in cm.iter_mut().zip(&d.condition) {
                *m += x / e;
            }
        }
        for d in &self.demos {
            for ((s, x), m) in cs.iter_mut().zip(&d.condition).zip(&cm) {
                *s += (x - m).powi(2) / e;
            }
        }
        let mut qm = vec![0.0; self.dof];
        let mut qs = vec![0.0; self.dof];
        let frames: usize = self.demos.iter().map(Demo::len).sum();
        let f = frames.max(1) as f64;
        for d in &self.demos {
            for row in d.q.chunks_exact(self.dof) {
                for (m, x) in qm.iter_mut().zip(row) {
                    *m += x / f;
                }
            }
        }
        for d in &self.demos {
            for row in d.q.chunks_exact(self.dof) {
                for ((s, x), m) in qs.iter_mut().zip(row).zip(&qm) {
                    *s += (x - m).powi(2) / f;
                }
            }
        }
        let fix = |v: Vec<f64>| {
            v.into_iter()
                .map(|x| {
                    let s = x.sqrt();
                    if s > 1e-6 { s } else { 1.0 }
                })
                .collect()
        };
        Normalization {
            condition_mean: cm,
            condition_std: fix(cs),
            q_mean: qm,
            q_std: fix(qs),
        }
    }
}

/// Lower-case hex of `bytes`.
pub(crate) fn hex(bytes: &[u8]) -> String {
    use std::fmt::Write;
    bytes.iter().fold(String::new(), |mut s, b| {
        // Writing into a String cannot fail.
        let _ = write!(s, "{b:02x}");
        s
    })
}

#[derive(Debug, Clone)]
struct Layout {
    episode: usize,
    frame: usize,
    t: usize,
    timestamp: Option<usize>,
    primitive: Option<usize>,
    arm: Option<usize>,
    q: Vec<usize>,
    tip: Option<[usize; 3]>,
    tip_rot: Option<[usize; 4]>,
    /// `cond_frame_*` columns in [`crate::task::FRAME_FIELDS`] order (all or none).
    task_frame: Option<[usize; 7]>,
    cond: Vec<usize>,
    cond_names: Vec<String>,
}

impl Layout {
    fn from_batch(batch: &RecordBatch) -> Result<Self> {
        let schema = batch.schema();
        let find = |name: &str| schema.index_of(name).ok();
        let need = |name: &str| {
            find(name).ok_or_else(|| Error::Dataset(format!("missing column {name:?}")))
        };
        let mut q = Vec::new();
        while let Some(i) = find(&format!("q_{}", q.len())) {
            q.push(i);
        }
        if q.is_empty() {
            return Err(Error::Dataset("no joint columns q_0..".into()));
        }
        let tip = match (find("tip_x"), find("tip_y"), find("tip_z")) {
            (Some(x), Some(y), Some(z)) => Some([x, y, z]),
            _ => None,
        };
        let tip_rot = match (
            find("tip_qx"),
            find("tip_qy"),
            find("tip_qz"),
            find("tip_qw"),
        ) {
            (Some(x), Some(y), Some(z), Some(w)) => Some([x, y, z, w]),
            _ => None,
        };
        let mut frame = [0usize; 7];
        let mut frame_found = 0;
        for (slot, name) in frame.iter_mut().zip(crate::task::FRAME_FIELDS) {
            if let Some(i) = find(&format!("cond_{name}")) {
                *slot = i;
                frame_found += 1;
            }
        }
        let task_frame = (frame_found == 7).then_some(frame);
        let mut cond = Vec::new();
        let mut cond_names = Vec::new();
        for (i, f) in schema.fields().iter().enumerate() {
            if let Some(n) = f.name().strip_prefix("cond_") {
                // The task frame is where the motion is expressed, not what it depends on.
                if n.starts_with("frame_") {
                    continue;
                }
                cond.push(i);
                cond_names.push(n.to_owned());
            }
        }
        Ok(Layout {
            episode: need("episode_index")?,
            frame: need("frame_index")?,
            t: need("t_norm")?,
            timestamp: find("timestamp"),
            primitive: find("primitive"),
            arm: find("arm"),
            q,
            tip,
            tip_rot,
            task_frame,
            cond,
            cond_names,
        })
    }
}

#[derive(Debug)]
struct Row {
    frame: i64,
    t: f64,
    timestamp: f64,
    q: Vec<f64>,
    tip: [f64; 3],
    tip_rot: [f64; 4],
    task_frame: Option<[f64; 7]>,
    condition: Vec<f64>,
}

fn collect_rows(
    batch: &RecordBatch,
    lay: &Layout,
    primitive: &str,
    arm: &str,
    out: &mut BTreeMap<i64, Vec<Row>>,
) -> Result<()> {
    let col = |i: usize| batch.column(i);
    let episode = numbers(col(lay.episode), "episode_index")?;
    let frame = numbers(col(lay.frame), "frame_index")?;
    let t = numbers(col(lay.t), "t_norm")?;
    let timestamp = match lay.timestamp {
        Some(i) => numbers(col(i), "timestamp")?,
        None => vec![0.0; batch.num_rows()],
    };
    let prim = lay
        .primitive
        .map(|i| strings(col(i), "primitive"))
        .transpose()?;
    let arms = lay.arm.map(|i| strings(col(i), "arm")).transpose()?;
    let q: Vec<Vec<f64>> = lay
        .q
        .iter()
        .map(|&i| numbers(col(i), "q_*"))
        .collect::<Result<_>>()?;
    let tip: Option<Vec<Vec<f64>>> = lay
        .tip
        .map(|ix| ix.iter().map(|&i| numbers(col(i), "tip_*")).collect())
        .transpose()?;
    let tip_rot: Option<Vec<Vec<f64>>> = lay
        .tip_rot
        .map(|ix| ix.iter().map(|&i| numbers(col(i), "tip_q*")).collect())
        .transpose()?;
    let task_frame: Option<Vec<Vec<f64>>> = lay
        .task_frame
        .map(|ix| {
            ix.iter()
                .map(|&i| numbers(col(i), "cond_frame_*"))
                .collect()
        })
        .transpose()?;
    let cond: Vec<Vec<f64>> = lay
        .cond
        .iter()
        .map(|&i| numbers(col(i), "cond_*"))
        .collect::<Result<_>>()?;
    for r in 0..batch.num_rows() {
        if prim.as_ref().is_some_and(|p| p[r] != primitive)
            || arms.as_ref().is_some_and(|a| a[r] != arm)
        {
            continue;
        }
        out.entry(episode[r] as i64).or_default().push(Row {
            frame: frame[r] as i64,
            t: t[r],
            timestamp: timestamp[r],
            q: q.iter().map(|c| c[r]).collect(),
            tip: tip
                .as_ref()
                .map_or([0.0; 3], |c| [c[0][r], c[1][r], c[2][r]]),
            tip_rot: tip_rot
                .as_ref()
                .map_or([0.0; 4], |c| [c[0][r], c[1][r], c[2][r], c[3][r]]),
            task_frame: task_frame
                .as_ref()
                .map(|c| std::array::from_fn(|k| c[k][r])),
            condition: cond.iter().map(|c| c[r]).collect(),
        });
    }
    Ok(())
}

/// A numeric column as f64 (nulls are NaN).
fn numbers(a: &ArrayRef, name: &str) -> Result<Vec<f64>> {
    macro_rules! prim {
        ($t:ty) => {{
            let p = a.as_primitive::<$t>();
            (0..p.len())
                .map(|i| {
                    if p.is_null(i) {
                        f64::NAN
                    } else {
                        p.value(i) as f64
                    }
                })
                .collect()
        }};
    }
    Ok(match a.data_type() {
        DataType::Float64 => prim!(types::Float64Type),
        DataType::Float32 => prim!(types::Float32Type),
        DataType::Int64 => prim!(types::Int64Type),
        DataType::Int32 => prim!(types::Int32Type),
        DataType::Int16 => prim!(types::Int16Type),
        DataType::Int8 => prim!(types::Int8Type),
        DataType::UInt64 => prim!(types::UInt64Type),
        DataType::UInt32 => prim!(types::UInt32Type),
        DataType::UInt16 => prim!(types::UInt16Type),
        DataType::UInt8 => prim!(types::UInt8Type),
        other => {
            return Err(Error::Dataset(format!(
                "column {name}: expected a number, found {other}"
            )));
        }
    })
}

/// A string column (plain, large, view or dictionary-encoded).
fn strings(a: &ArrayRef, name: &str) -> Result<Vec<String>> {
    let get = |a: &dyn Array| -> Option<Vec<String>> {
        let any = a.as_any();
        if let Some(s) = any.downcast_ref::<arrow_array::StringArray>() {
            return Some(s.iter().map(|v| v.unwrap_or("").to_owned()).collect());
        }
        if let Some(s) = any.downcast_ref::<arrow_array::LargeStringArray>() {
            return Some(s.iter().map(|v| v.unwrap_or("").to_owned()).collect());
        }
        if let Some(s) = any.downcast_ref::<arrow_array::StringViewArray>() {
            return Some(s.iter().map(|v| v.unwrap_or("").to_owned()).collect());
        }
        None
    };
    if let Some(v) = get(a.as_ref()) {
        return Ok(v);
    }
    if let DataType::Dictionary(_, _) = a.data_type()
        && let Some(d) = a.as_any_dictionary_opt()
    {
        let values: Arc<dyn Array> = d.values().clone();
        if let Some(vals) = get(values.as_ref()) {
            let keys = d.normalized_keys();
            return Ok(keys
                .into_iter()
                .map(|k| vals.get(k).cloned().unwrap_or_default())
                .collect());
        }
    }
    Err(Error::Dataset(format!(
        "column {name}: expected strings, found {}",
        a.data_type()
    )))
}
