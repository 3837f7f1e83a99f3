//! Reading a LeRobot dataset from disk (v2.0, v2.1, v3.0): its metadata, then its frames one
//! episode at a time (only the current episode is held).

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use arrow_array::cast::AsArray;
use arrow_array::types::{
    Float32Type, Float64Type, Int8Type, Int16Type, Int32Type, Int64Type, UInt8Type, UInt16Type,
    UInt32Type, UInt64Type,
};
use arrow_array::{Array, ArrayRef};
use arrow_schema::DataType;
use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use serde_json::Value as J;

use super::{CHUNK_SIZE, format_path};
use crate::error::{Error, Result, io_err};

/// One feature of `meta/info.json`.
#[derive(Debug, Clone, PartialEq)]
pub struct Feature {
    /// Name (`observation.state`).
    pub name: String,
    /// `float32`, `int64`, `image`, `video`, `string`, ...
    pub dtype: String,
    /// Shape (`[7]`; images `[h, w, c]`).
    pub shape: Vec<usize>,
    /// Element names (empty when the dataset gives none).
    pub names: Vec<String>,
}

impl Feature {
    /// Values per frame for a numeric vector feature (the product of the shape).
    pub fn width(&self) -> usize {
        self.shape.iter().product::<usize>().max(1)
    }

    /// Whether its values live in the Parquet data (not video, image or string).
    pub fn is_numeric(&self) -> bool {
        !matches!(self.dtype.as_str(), "video" | "image" | "string")
    }
}

/// One episode of the episode metadata.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetEpisode {
    /// `episode_index`.
    pub index: u64,
    /// `tasks`.
    pub tasks: Vec<String>,
    /// `length` (frames).
    pub length: u64,
    /// `arm`, where suture wrote the dataset.
    pub arm: Option<String>,
    /// `stitch_index`, where suture wrote the dataset.
    pub stitch_index: Option<i64>,
}

/// The frames of one episode, as read from the data files.
#[derive(Debug, Clone, Default)]
pub struct EpisodeFrames {
    /// `episode_index`.
    pub episode_index: u64,
    /// `frame_index` of each frame.
    pub frame_index: Vec<i64>,
    /// `timestamp` of each frame, s.
    pub timestamp: Vec<f64>,
    /// `task_index` of each frame.
    pub task_index: Vec<i64>,
    /// The requested numeric features: `values[k]` is row-major `frames x width`.
    pub values: Vec<Vec<f64>>,
    /// The requested label column's values, as text (integers without a decimal point).
    pub labels: Vec<String>,
}

impl EpisodeFrames {
    /// Frames.
    pub fn len(&self) -> usize {
        self.frame_index.len()
    }

    /// Whether it has no frames.
    pub fn is_empty(&self) -> bool {
        self.frame_index.is_empty()
    }
}

/// A LeRobot dataset on disk.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// The dataset folder.
    pub root: PathBuf,
    /// `codebase_version` (`v2.0`, `v2.1` or `v3.0`).
    pub version: String,
    /// Frames per second.
    pub fps: f64,
    /// `robot_type`, if given.
    pub robot_type: Option<String>,
    /// Every feature, in `info.json` order.
    pub features: Vec<Feature>,
    /// Task strings by `task_index`.
    pub tasks: BTreeMap<i64, String>,
    /// Episodes in `episode_index` order.
    pub episodes: Vec<DatasetEpisode>,
    data_files: Vec<PathBuf>,
}

fn bad(path: &Path, reason: impl Into<String>) -> Error {
    Error::BadDataset {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

fn read_json(path: &Path) -> Result<J> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    serde_json::from_str(&text).map_err(|e| bad(path, format!("not valid JSON: {e}")))
}

fn read_jsonl(path: &Path) -> Result<Vec<J>> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l).map_err(|e| bad(path, format!("line {}: {e}", i + 1)))
        })
        .collect()
}

fn names_of(v: &J) -> Vec<String> {
    let strings = |items: &Vec<J>| -> Option<Vec<String>> {
        items
            .iter()
            .map(|x| x.as_str().map(str::to_owned))
            .collect()
    };
    match v {
        J::Array(items) => strings(items).unwrap_or_default(),
        // Older datasets: {"motors": [...]} (one axis named).
        J::Object(map) if map.len() == 1 => map
            .values()
            .next()
            .and_then(|x| x.as_array())
            .and_then(strings)
            .unwrap_or_default(),
        _ => Vec::new(),
    }
}

fn parquet_files(dir: &Path) -> Vec<PathBuf> {
    let pattern = format!(
        "{}/*/*.parquet",
        glob::Pattern::escape(&dir.to_string_lossy())
    );
    let mut v: Vec<PathBuf> = glob::glob(&pattern)
        .map(|g| g.filter_map(std::result::Result::ok).collect())
        .unwrap_or_default();
    v.sort();
    v
}

fn open_parquet(path: &Path) -> Result<ParquetRecordBatchReaderBuilder<File>> {
    let f = File::open(path).map_err(io_err(path))?;
    ParquetRecordBatchReaderBuilder::try_new(f).map_err(|source| Error::Parquet {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads the named top-level columns (missing ones are None) of a whole Parquet file.
fn read_columns(path: &Path, names: &[&str]) -> Result<Vec<Vec<Option<ArrayRef>>>> {
    let b = open_parquet(path)?;
    let schema = b.schema().clone();
    let roots: Vec<usize> = names
        .iter()
        .filter_map(|n| schema.index_of(n).ok())
        .collect();
    let mask = ProjectionMask::roots(b.parquet_schema(), roots);
    let reader = b
        .with_projection(mask)
        .build()
        .map_err(|source| Error::Parquet {
            path: path.to_path_buf(),
            source,
        })?;
    let mut out = Vec::new();
    for batch in reader {
        let batch = batch.map_err(|e| bad(path, e.to_string()))?;
        out.push(
            names
                .iter()
                .map(|n| batch.column_by_name(n).cloned())
                .collect(),
        );
    }
    Ok(out)
}

/// Numeric values of a primitive array as f64 (nulls NaN); None for other types.
fn numbers(a: &dyn Array) -> Option<Vec<f64>> {
    macro_rules! prim {
        ($t:ty) => {{
            let p = a.as_primitive::<$t>();
            Some(
                (0..p.len())
                    .map(|i| {
                        if p.is_null(i) {
                            f64::NAN
                        } else {
                            p.value(i) as f64
                        }
                    })
                    .collect(),
            )
        }};
    }
    match a.data_type() {
        DataType::Float32 => {
            let p = a.as_primitive::<Float32Type>();
            Some(
                (0..p.len())
                    .map(|i| {
                        if p.is_null(i) {
                            f64::NAN
                        } else {
                            f64::from(p.value(i))
                        }
                    })
                    .collect(),
            )
        }
        DataType::Float64 => prim!(Float64Type),
        DataType::Int8 => prim!(Int8Type),
        DataType::Int16 => prim!(Int16Type),
        DataType::Int32 => prim!(Int32Type),
        DataType::Int64 => prim!(Int64Type),
        DataType::UInt8 => prim!(UInt8Type),
        DataType::UInt16 => prim!(UInt16Type),
        DataType::UInt32 => prim!(UInt32Type),
        DataType::UInt64 => prim!(UInt64Type),
        DataType::Boolean => {
            let b = a.as_boolean();
            Some(
                (0..b.len())
                    .map(|i| {
                        if b.is_null(i) {
                            f64::NAN
                        } else if b.value(i) {
                            1.0
                        } else {
                            0.0
                        }
                    })
                    .collect(),
            )
        }
        _ => None,
    }
}

/// Appends the rows of a numeric column (scalar, fixed-size list or list) as `width` values
/// each.
fn append_values(
    col: &dyn Array,
    width: usize,
    out: &mut Vec<f64>,
    path: &Path,
    name: &str,
) -> Result<()> {
    let wrong = |why: String| bad(path, format!("column {name}: {why}"));
    if let Some(v) = numbers(col) {
        if width != 1 {
            return Err(wrong(format!(
                "one value per frame, but info.json gives shape {width}"
            )));
        }
        out.extend(v);
        return Ok(());
    }
    let rows = col.len();
    let as_usize = |x: i64| usize::try_from(x).unwrap_or(0);
    // Offsets into the child values: row r is values[offsets[r]..offsets[r] + len(r)].
    let (values, offsets, lens): (ArrayRef, Vec<usize>, Vec<usize>) = match col.data_type() {
        DataType::FixedSizeList(_, n) => {
            let l = col.as_fixed_size_list();
            let n = usize::try_from(*n).unwrap_or(0);
            (
                l.values().clone(),
                (0..rows).map(|i| l.value_offset_at(i)).collect(),
                vec![n; rows],
            )
        }
        DataType::List(_) => {
            let l = col.as_list::<i32>();
            let o = l.value_offsets();
            (
                l.values().clone(),
                (0..rows).map(|i| as_usize(i64::from(o[i]))).collect(),
                (0..rows)
                    .map(|i| as_usize(i64::from(o[i + 1] - o[i])))
                    .collect(),
            )
        }
        DataType::LargeList(_) => {
            let l = col.as_list::<i64>();
            let o = l.value_offsets();
            (
                l.values().clone(),
                (0..rows).map(|i| as_usize(o[i])).collect(),
                (0..rows).map(|i| as_usize(o[i + 1] - o[i])).collect(),
            )
        }
        other => return Err(wrong(format!("type {other} is not numeric"))),
    };
    let flat = numbers(values.as_ref()).ok_or_else(|| {
        wrong(format!(
            "elements of type {} are not numeric",
            values.data_type()
        ))
    })?;
    for r in 0..rows {
        let (a, b) = (offsets[r], offsets[r] + lens[r]);
        if col.is_null(r) {
            out.extend(std::iter::repeat_n(f64::NAN, width));
            continue;
        }
        if b - a != width || b > flat.len() {
            return Err(wrong(format!(
                "frame {r} has {} values, info.json gives {width}",
                b.saturating_sub(a)
            )));
        }
        out.extend_from_slice(&flat[a..b]);
    }
    Ok(())
}

/// A column's values as text (strings as they are, numbers as `3` or `0.5`).
fn texts(col: &dyn Array) -> Option<Vec<String>> {
    match col.data_type() {
        DataType::Utf8 => Some(
            col.as_string::<i32>()
                .iter()
                .map(|s| s.unwrap_or_default().to_owned())
                .collect(),
        ),
        DataType::LargeUtf8 => Some(
            col.as_string::<i64>()
                .iter()
                .map(|s| s.unwrap_or_default().to_owned())
                .collect(),
        ),
        DataType::Utf8View => Some(
            col.as_string_view()
                .iter()
                .map(|s| s.unwrap_or_default().to_owned())
                .collect(),
        ),
        _ => numbers(col).map(|v| v.into_iter().map(|x| format!("{x}")).collect()),
    }
}

fn string_list(col: &dyn Array, row: usize) -> Vec<String> {
    let items: Option<ArrayRef> = match col.data_type() {
        DataType::List(_) => Some(col.as_list::<i32>().value(row)),
        DataType::LargeList(_) => Some(col.as_list::<i64>().value(row)),
        _ => None,
    };
    items.as_deref().and_then(texts).unwrap_or_else(|| {
        texts(col)
            .and_then(|t| t.get(row).cloned())
            .into_iter()
            .collect()
    })
}

impl Dataset {
    /// Reads the metadata of the dataset at `root`.
    ///
    /// # Errors
    /// [`Error::Io`] for a missing `meta/info.json`, [`Error::LerobotVersion`] for a codebase
    /// version other than v2.0, v2.1 or v3.0, [`Error::BadDataset`] for metadata that does not
    /// have LeRobot's layout, [`Error::Parquet`] for unreadable Parquet.
    pub fn open(root: &Path) -> Result<Dataset> {
        let info_path = root.join("meta/info.json");
        let info = read_json(&info_path)?;
        let version = info["codebase_version"]
            .as_str()
            .ok_or_else(|| bad(&info_path, "no codebase_version"))?
            .to_owned();
        if !matches!(version.as_str(), "v2.0" | "v2.1" | "v3.0") {
            return Err(Error::LerobotVersion {
                version,
                path: Some(info_path),
            });
        }
        let fps = info["fps"]
            .as_f64()
            .filter(|f| *f > 0.0 && f.is_finite())
            .ok_or_else(|| bad(&info_path, "fps is missing or not a positive number"))?;
        let feats = info["features"]
            .as_object()
            .ok_or_else(|| bad(&info_path, "no features object"))?;
        let mut features = Vec::new();
        for (name, f) in feats {
            let shape: Vec<usize> = f["shape"]
                .as_array()
                .map(|s| {
                    s.iter()
                        .filter_map(|x| x.as_u64().map(|v| v as usize))
                        .collect()
                })
                .unwrap_or_default();
            features.push(Feature {
                name: name.clone(),
                dtype: f["dtype"].as_str().unwrap_or_default().to_owned(),
                shape,
                names: names_of(&f["names"]),
            });
        }
        let robot_type = info["robot_type"].as_str().map(str::to_owned);
        let chunks_size = info["chunks_size"].as_u64().unwrap_or(CHUNK_SIZE).max(1);
        let mut ds = Dataset {
            root: root.to_path_buf(),
            version: version.clone(),
            fps,
            robot_type,
            features,
            tasks: BTreeMap::new(),
            episodes: Vec::new(),
            data_files: Vec::new(),
        };
        if version == "v3.0" {
            ds.read_v30_meta()?;
        } else {
            ds.read_v2_meta(&info, chunks_size)?;
        }
        ds.episodes.sort_by_key(|e| e.index);
        Ok(ds)
    }

    fn read_v30_meta(&mut self) -> Result<()> {
        let tasks_path = self.root.join("meta/tasks.parquet");
        let b = open_parquet(&tasks_path)?;
        let schema = b.schema().clone();
        let text_col = schema
            .fields()
            .iter()
            .find(|f| f.name() != "task_index" && texts_type(f.data_type()))
            .map(|f| f.name().clone())
            .ok_or_else(|| bad(&tasks_path, "no task string column"))?;
        for cols in read_columns(&tasks_path, &["task_index", &text_col])? {
            let (Some(idx), Some(text)) = (&cols[0], &cols[1]) else {
                return Err(bad(&tasks_path, "no task_index column"));
            };
            let idx = numbers(idx.as_ref()).ok_or_else(|| bad(&tasks_path, "task_index"))?;
            let text = texts(text.as_ref()).unwrap_or_default();
            for (i, t) in idx.into_iter().zip(text) {
                self.tasks.insert(i as i64, t);
            }
        }
        let ep_dir = self.root.join("meta/episodes");
        let files = parquet_files(&ep_dir);
        if files.is_empty() {
            return Err(bad(
                &ep_dir,
                "no episode metadata (meta/episodes/chunk-*/file-*.parquet)",
            ));
        }
        let wanted = [
            "episode_index",
            "tasks",
            "length",
            "arm",
            "stitch_index",
            "data/chunk_index",
            "data/file_index",
        ];
        let mut data: Vec<(u64, u64)> = Vec::new();
        for f in &files {
            for cols in read_columns(f, &wanted)? {
                let need = |k: usize| {
                    cols[k]
                        .clone()
                        .ok_or_else(|| bad(f, format!("no {} column", wanted[k])))
                };
                let idx = numbers(need(0)?.as_ref()).ok_or_else(|| bad(f, "episode_index"))?;
                let len = numbers(need(2)?.as_ref()).ok_or_else(|| bad(f, "length"))?;
                let tasks = need(1)?;
                let arm = cols[3].as_deref().and_then(texts);
                let stitch = cols[4].as_deref().and_then(numbers);
                let chunk = cols[5].as_deref().and_then(numbers);
                let file = cols[6].as_deref().and_then(numbers);
                for r in 0..idx.len() {
                    self.episodes.push(DatasetEpisode {
                        index: idx[r] as u64,
                        tasks: string_list(tasks.as_ref(), r),
                        length: len[r] as u64,
                        arm: arm.as_ref().map(|a| a[r].clone()).filter(|a| !a.is_empty()),
                        stitch_index: stitch.as_ref().map(|s| s[r] as i64),
                    });
                    if let (Some(c), Some(fi)) = (&chunk, &file) {
                        let key = (c[r] as u64, fi[r] as u64);
                        if !data.contains(&key) {
                            data.push(key);
                        }
                    }
                }
            }
        }
        let template = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
        self.data_files = if data.is_empty() {
            parquet_files(&self.root.join("data"))
        } else {
            data.sort_unstable();
            data.iter()
                .map(|&(c, f)| {
                    self.root.join(format_path(
                        template,
                        &[("chunk_index", c), ("file_index", f)],
                    ))
                })
                .collect()
        };
        Ok(())
    }

    fn read_v2_meta(&mut self, info: &J, chunks_size: u64) -> Result<()> {
        let tasks_path = self.root.join("meta/tasks.jsonl");
        for t in read_jsonl(&tasks_path)? {
            let (Some(i), Some(s)) = (t["task_index"].as_i64(), t["task"].as_str()) else {
                return Err(bad(&tasks_path, "a line without task_index and task"));
            };
            self.tasks.insert(i, s.to_owned());
        }
        let eps_path = self.root.join("meta/episodes.jsonl");
        for e in read_jsonl(&eps_path)? {
            let index = e["episode_index"]
                .as_u64()
                .ok_or_else(|| bad(&eps_path, "a line without episode_index"))?;
            self.episodes.push(DatasetEpisode {
                index,
                tasks: e["tasks"]
                    .as_array()
                    .map(|t| {
                        t.iter()
                            .filter_map(|x| x.as_str().map(str::to_owned))
                            .collect()
                    })
                    .unwrap_or_default(),
                length: e["length"].as_u64().unwrap_or(0),
                arm: e["arm"].as_str().map(str::to_owned),
                stitch_index: e["stitch_index"].as_i64(),
            });
        }
        let template = info["data_path"]
            .as_str()
            .unwrap_or(super::V21_DATA_PATH)
            .to_owned();
        let mut eps: Vec<u64> = self.episodes.iter().map(|e| e.index).collect();
        eps.sort_unstable();
        self.data_files = eps
            .iter()
            .map(|&i| {
                self.root.join(format_path(
                    &template,
                    &[("episode_chunk", i / chunks_size), ("episode_index", i)],
                ))
            })
            .collect();
        Ok(())
    }

    /// The feature called `name`.
    ///
    /// # Errors
    /// [`Error::MissingFeature`] listing the features there are.
    pub fn feature(&self, name: &str) -> Result<&Feature> {
        self.features
            .iter()
            .find(|f| f.name == name)
            .ok_or_else(|| Error::MissingFeature {
                path: self.root.clone(),
                feature: name.to_owned(),
                available: self.features.iter().map(|f| f.name.clone()).collect(),
            })
    }

    /// The Parquet data files, in order.
    pub fn data_files(&self) -> &[PathBuf] {
        &self.data_files
    }

    /// Calls `visit` with each episode's frames, in file order: the numeric features `numeric`
    /// (in that order) and, if given, the column `label` as text.
    ///
    /// # Errors
    /// [`Error::MissingFeature`] for a feature not in `info.json` or not in the data files,
    /// [`Error::BadDataset`] for values that do not fit their declared shape, [`Error::Parquet`],
    /// or what `visit` returns.
    pub fn read_episodes(
        &self,
        numeric: &[&str],
        label: Option<&str>,
        visit: &mut dyn FnMut(EpisodeFrames) -> Result<()>,
    ) -> Result<()> {
        let mut widths = Vec::new();
        for n in numeric {
            let f = self.feature(n)?;
            if !f.is_numeric() {
                return Err(bad(
                    &self.root,
                    format!("feature {n} is {} (not numeric)", f.dtype),
                ));
            }
            widths.push(f.width());
        }
        let mut names: Vec<&str> = vec!["episode_index", "frame_index", "timestamp", "task_index"];
        names.extend_from_slice(numeric);
        if let Some(l) = label {
            names.push(l);
        }
        let mut cur: Option<EpisodeFrames> = None;
        for path in &self.data_files {
            if !path.exists() {
                return Err(bad(path, "data file named by the metadata is missing"));
            }
            for cols in read_columns(path, &names)? {
                for (k, c) in cols.iter().enumerate() {
                    if c.is_none() && (k != 3 || self.version == "v3.0") {
                        return Err(Error::MissingFeature {
                            path: path.clone(),
                            feature: names[k].to_owned(),
                            available: self.features.iter().map(|f| f.name.clone()).collect(),
                        });
                    }
                }
                let col = |k: usize| cols[k].as_deref();
                let ep = col(0).and_then(numbers).unwrap_or_default();
                let fi = col(1).and_then(numbers).unwrap_or_default();
                let ts = col(2).and_then(numbers).unwrap_or_default();
                let ti = col(3)
                    .and_then(numbers)
                    .unwrap_or_else(|| vec![0.0; ep.len()]);
                let mut vals: Vec<Vec<f64>> = Vec::with_capacity(numeric.len());
                for (k, (n, w)) in numeric.iter().zip(&widths).enumerate() {
                    let mut v = Vec::new();
                    if let Some(c) = col(4 + k) {
                        append_values(c, *w, &mut v, path, n)?;
                    }
                    vals.push(v);
                }
                let labels = match label {
                    Some(l) => col(names.len() - 1).and_then(texts).ok_or_else(|| {
                        bad(path, format!("column {l} is neither text nor numeric"))
                    })?,
                    None => Vec::new(),
                };
                for r in 0..ep.len() {
                    let e = ep[r] as u64;
                    if cur.as_ref().is_some_and(|c| c.episode_index != e)
                        && let Some(done) = cur.take()
                    {
                        visit(done)?;
                    }
                    let c = cur.get_or_insert_with(|| EpisodeFrames {
                        episode_index: e,
                        values: vec![Vec::new(); numeric.len()],
                        ..EpisodeFrames::default()
                    });
                    c.frame_index.push(fi[r] as i64);
                    c.timestamp.push(ts[r]);
                    c.task_index.push(ti[r] as i64);
                    for (k, w) in widths.iter().enumerate() {
                        c.values[k].extend_from_slice(&vals[k][r * w..(r + 1) * w]);
                    }
                    if let Some(t) = labels.get(r) {
                        c.labels.push(t.clone());
                    }
                }
            }
        }
        if let Some(done) = cur.take() {
            visit(done)?;
        }
        Ok(())
    }
}

fn texts_type(t: &DataType) -> bool {
    matches!(t, DataType::Utf8 | DataType::LargeUtf8 | DataType::Utf8View)
}
