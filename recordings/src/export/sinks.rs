//! Output writers: Parquet, CSV, NPZ; LeRobot's lives in [`crate::lerobot`].

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::{ArrayRef, Float64Array, Int64Array, RecordBatch, StringArray};
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use parquet::arrow::ArrowWriter;

use crate::error::{arrow_err, pq_err};
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::WriterProperties;

use super::episode::Rows;
use super::{Episode, ExportOptions, Format, Layout, Resample};
use crate::error::{Error, Result, io_err};
use crate::lerobot::LerobotSink;

struct ParquetFile {
    path: PathBuf,
    writer: ArrowWriter<BufWriter<File>>,
    schema: SchemaRef,
    layout: Layout,
    cond: Vec<String>,
    frames: i64,
}

struct CsvFile {
    path: PathBuf,
    out: BufWriter<File>,
    layout: Layout,
    cond: Vec<String>,
}

pub(crate) struct Sink {
    format: Format,
    out_dir: PathBuf,
    resample: Resample,
    parquet: BTreeMap<String, ParquetFile>,
    csv: BTreeMap<String, CsvFile>,
    lerobot: Option<LerobotSink>,
    outputs: Vec<PathBuf>,
}

fn safe_name(s: &str) -> String {
    let n: String = s
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    if n.is_empty() { "unnamed".into() } else { n }
}

fn props() -> WriterProperties {
    WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(1).unwrap_or_default()))
        // Float columns hardly repeat: dictionary pages cost time and then fall back anyway.
        .set_dictionary_enabled(false)
        // Row groups of 16 Ki rows keep what each open file (one per primitive) buffers near
        // 10 MB, so peak memory stays bounded however large the input is.
        .set_max_row_group_row_count(Some(16_384))
        .build()
}

fn flat_schema(layout: &Layout, cond: &[String]) -> SchemaRef {
    let mut fields = vec![
        Field::new("episode_index", DataType::Int64, false),
        Field::new("frame_index", DataType::Int64, false),
        Field::new("timestamp", DataType::Float64, false),
        Field::new("t_norm", DataType::Float64, false),
        Field::new("primitive", DataType::Utf8, false),
        Field::new("arm", DataType::Utf8, false),
        Field::new("stitch_index", DataType::Int64, false),
    ];
    for n in layout.names() {
        fields.push(Field::new(n, DataType::Float64, true));
    }
    for c in cond {
        fields.push(Field::new(format!("cond_{c}"), DataType::Float64, true));
    }
    Arc::new(Schema::new(fields))
}

fn flat_batch(
    ep: &Episode,
    schema: &SchemaRef,
    cond: &[String],
    path: &Path,
) -> Result<RecordBatch> {
    let t = ep.len();
    let w = ep.layout.width();
    let mut cols: Vec<ArrayRef> = vec![
        Arc::new(Int64Array::from(vec![ep.index as i64; t])),
        Arc::new(Int64Array::from_iter_values(0..t as i64)),
        Arc::new(Float64Array::from(ep.timestamp.clone())),
        Arc::new(Float64Array::from(ep.t_norm.clone())),
        Arc::new(StringArray::from(vec![ep.primitive.as_str(); t])),
        Arc::new(StringArray::from(vec![ep.arm.as_str(); t])),
        Arc::new(Int64Array::from(vec![ep.stitch; t])),
    ];
    for j in 0..w {
        cols.push(Arc::new(Float64Array::from_iter_values(
            (0..t).map(|i| ep.data[i * w + j]),
        )));
    }
    for c in cond {
        let v = ep
            .condition
            .iter()
            .find(|(n, _)| n == c)
            .map(|(_, v)| *v)
            .unwrap_or(f64::NAN);
        cols.push(Arc::new(Float64Array::from(vec![v; t])));
    }
    RecordBatch::try_new(schema.clone(), cols).map_err(arrow_err(path))
}

impl Sink {
    pub fn new(opts: &ExportOptions) -> Result<Sink> {
        Ok(Sink {
            format: opts.format,
            out_dir: opts.out_dir.clone(),
            resample: opts.resample,
            parquet: BTreeMap::new(),
            csv: BTreeMap::new(),
            lerobot: match opts.format {
                Format::Lerobot(lo) => Some(LerobotSink::new(lo, &opts.out_dir, opts.resample)?),
                _ => None,
            },
            outputs: Vec::new(),
        })
    }

    /// The resampling an episode gets: the options', except that LeRobot needs one fixed,
    /// whole frame rate for the whole dataset.
    pub fn resample_for(&mut self, rows: &Rows) -> Resample {
        match &mut self.lerobot {
            Some(lr) => lr.resample_for(rows),
            None => self.resample,
        }
    }

    /// The recording's robot model (LeRobot's `robot_type`).
    pub fn note_robot_model(&mut self, model: &str) {
        if let Some(lr) = &mut self.lerobot {
            lr.note_robot_model(model);
        }
    }

    fn check_layout(have: &Layout, ep: &Episode, out: &Path, source: &Path) -> Result<()> {
        if *have != ep.layout {
            return Err(Error::BadArgument {
                what: "joint count",
                value: source.display().to_string(),
                reason: format!(
                    "episode {} has {} joints but {} already has {}",
                    ep.index,
                    ep.layout.n,
                    out.display(),
                    have.n
                ),
            });
        }
        Ok(())
    }

    pub fn write(&mut self, ep: &Episode, source: &Path) -> Result<()> {
        match self.format {
            Format::Parquet => self.write_parquet(ep, source),
            Format::Csv => self.write_csv(ep, source),
            Format::Npz => self.write_npz(ep),
            Format::Lerobot(_) => match &mut self.lerobot {
                Some(lr) => lr.write(ep, source),
                None => Ok(()),
            },
        }
    }

    fn write_parquet(&mut self, ep: &Episode, source: &Path) -> Result<()> {
        if !self.parquet.contains_key(&ep.primitive) {
            let path = self
                .out_dir
                .join(format!("{}.parquet", safe_name(&ep.primitive)));
            let cond: Vec<String> = ep.condition.iter().map(|(n, _)| n.clone()).collect();
            let schema = flat_schema(&ep.layout, &cond);
            let file = File::create(&path).map_err(io_err(&path))?;
            let writer = ArrowWriter::try_new(BufWriter::new(file), schema.clone(), Some(props()))
                .map_err(pq_err(&path))?;
            self.parquet.insert(
                ep.primitive.clone(),
                ParquetFile {
                    path,
                    writer,
                    schema,
                    layout: ep.layout.clone(),
                    cond,
                    frames: 0,
                },
            );
        }
        let Some(pf) = self.parquet.get_mut(&ep.primitive) else {
            return Ok(());
        };
        Self::check_layout(&pf.layout, ep, &pf.path, source)?;
        let batch = flat_batch(ep, &pf.schema, &pf.cond, &pf.path)?;
        pf.writer.write(&batch).map_err(pq_err(&pf.path))?;
        pf.frames += ep.len() as i64;
        Ok(())
    }

    fn write_csv(&mut self, ep: &Episode, source: &Path) -> Result<()> {
        if !self.csv.contains_key(&ep.primitive) {
            let path = self
                .out_dir
                .join(format!("{}.csv", safe_name(&ep.primitive)));
            let mut out = BufWriter::new(File::create(&path).map_err(io_err(&path))?);
            let cond: Vec<String> = ep.condition.iter().map(|(n, _)| n.clone()).collect();
            let schema = flat_schema(&ep.layout, &cond);
            let header: Vec<&str> = schema.fields().iter().map(|f| f.name().as_str()).collect();
            writeln!(out, "{}", header.join(",")).map_err(io_err(&path))?;
            self.csv.insert(
                ep.primitive.clone(),
                CsvFile {
                    path,
                    out,
                    layout: ep.layout.clone(),
                    cond,
                },
            );
        }
        let Some(cf) = self.csv.get_mut(&ep.primitive) else {
            return Ok(());
        };
        Self::check_layout(&cf.layout, ep, &cf.path, source)?;
        let quote = |s: &str| {
            if s.contains([',', '"', '\n']) {
                format!("\"{}\"", s.replace('"', "\"\""))
            } else {
                s.to_string()
            }
        };
        let (p, a) = (quote(&ep.primitive), quote(&ep.arm));
        let cond: Vec<f64> = cf
            .cond
            .iter()
            .map(|c| {
                ep.condition
                    .iter()
                    .find(|(n, _)| n == c)
                    .map(|(_, v)| *v)
                    .unwrap_or(f64::NAN)
            })
            .collect();
        let mut line = String::new();
        for i in 0..ep.len() {
            use std::fmt::Write as _;
            line.clear();
            // Writing into a String cannot fail (here and below).
            let _ = write!(
                line,
                "{},{},{},{},{p},{a},{}",
                ep.index, i, ep.timestamp[i], ep.t_norm[i], ep.stitch
            );
            for v in ep.row(i).iter().chain(cond.iter()) {
                let _ = write!(line, ",{v}");
            }
            line.push('\n');
            cf.out
                .write_all(line.as_bytes())
                .map_err(io_err(&cf.path))?;
        }
        Ok(())
    }

    fn write_npz(&mut self, ep: &Episode) -> Result<()> {
        let dir = self.out_dir.join(safe_name(&ep.primitive));
        std::fs::create_dir_all(&dir).map_err(io_err(&dir))?;
        let path = dir.join(format!("episode_{:06}.npz", ep.index));
        let t = ep.len();
        let w = ep.layout.width();
        let n = ep.layout.n;
        let cols = |start: usize, width: usize| -> Vec<f64> {
            let mut v = Vec::with_capacity(t * width);
            for i in 0..t {
                v.extend_from_slice(&ep.data[i * w + start..i * w + start + width]);
            }
            v
        };
        let mut z = npz::NpzWriter::new();
        z.f64("timestamp", &[t], &ep.timestamp);
        z.f64("t_norm", &[t], &ep.t_norm);
        z.i64("frame_index", &[t], &(0..t as i64).collect::<Vec<_>>());
        z.f64("q", &[t, n], &cols(0, n));
        z.f64("dq", &[t, n], &cols(n, n));
        z.f64("tau", &[t, n], &cols(2 * n, n));
        z.f64("flange", &[t, 7], &cols(ep.layout.flange(), 7));
        z.f64("tip", &[t, 7], &cols(ep.layout.tip(), 7));
        z.f64(
            "wrench_estimated",
            &[t, 6],
            &cols(ep.layout.wrench_estimated(), 6),
        );
        z.f64(
            "wrench_sensor",
            &[t, 6],
            &cols(ep.layout.wrench_sensor(), 6),
        );
        z.f64("jaw", &[t], &cols(ep.layout.jaw(), 1));
        z.i64("episode_index", &[], &[ep.index as i64]);
        z.i64("stitch_index", &[], &[ep.stitch]);
        z.str("primitive", &ep.primitive);
        z.str("arm", &ep.arm);
        for (name, v) in &ep.condition {
            z.f64(&format!("cond_{name}"), &[], &[*v]);
        }
        let bytes = z.finish();
        std::fs::write(&path, bytes).map_err(io_err(&path))?;
        self.outputs.push(path);
        Ok(())
    }

    pub fn finish(mut self) -> Result<Vec<PathBuf>> {
        for (_, pf) in std::mem::take(&mut self.parquet) {
            pf.writer.close().map_err(pq_err(&pf.path))?;
            self.outputs.push(pf.path);
        }
        for (_, mut cf) in std::mem::take(&mut self.csv) {
            cf.out.flush().map_err(io_err(&cf.path))?;
            self.outputs.push(cf.path);
        }
        if let Some(lr) = self.lerobot.take() {
            self.outputs.extend(lr.finish()?);
        }
        Ok(self.outputs)
    }
}

/// A minimal NPZ (zip of `.npy`, stored) writer.
mod npz {
    /// Builds an `.npz` in memory (one episode is small).
    pub struct NpzWriter {
        out: Vec<u8>,
        central: Vec<u8>,
        count: u16,
    }

    impl NpzWriter {
        pub fn new() -> Self {
            NpzWriter {
                out: Vec::new(),
                central: Vec::new(),
                count: 0,
            }
        }

        fn npy(descr: &str, shape: &[usize], body: &[u8]) -> Vec<u8> {
            let shape_s = match shape {
                [] => "()".to_string(),
                [a] => format!("({a},)"),
                s => format!(
                    "({})",
                    s.iter()
                        .map(|x| x.to_string())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            };
            let mut header =
                format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_s}, }}");
            // Magic (6) + version (2) + len (2) + header + '\n' padded to a multiple of 64.
            let total = 10 + header.len() + 1;
            header.push_str(&" ".repeat((64 - total % 64) % 64));
            header.push('\n');
            let mut v = Vec::with_capacity(10 + header.len() + body.len());
            v.extend_from_slice(b"\x93NUMPY\x01\x00");
            v.extend_from_slice(&(header.len() as u16).to_le_bytes());
            v.extend_from_slice(header.as_bytes());
            v.extend_from_slice(body);
            v
        }

        pub fn f64(&mut self, name: &str, shape: &[usize], data: &[f64]) {
            let body: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
            self.add(name, &Self::npy("<f8", shape, &body));
        }

        pub fn i64(&mut self, name: &str, shape: &[usize], data: &[i64]) {
            let body: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
            self.add(name, &Self::npy("<i8", shape, &body));
        }

        pub fn str(&mut self, name: &str, s: &str) {
            let chars: Vec<char> = s.chars().collect();
            let body: Vec<u8> = chars
                .iter()
                .flat_map(|c| (*c as u32).to_le_bytes())
                .collect();
            self.add(
                name,
                &Self::npy(
                    &format!("<U{}", chars.len().max(1)),
                    &[],
                    if body.is_empty() {
                        &[0, 0, 0, 0]
                    } else {
                        &body
                    },
                ),
            );
        }

        fn add(&mut self, name: &str, data: &[u8]) {
            let fname = format!("{name}.npy");
            let crc = crc32fast::hash(data);
            let offset = self.out.len() as u32;
            let size = data.len() as u32;
            // Local file header, stored (method 0).
            let mut h = Vec::new();
            h.extend_from_slice(&0x0403_4b50u32.to_le_bytes());
            h.extend_from_slice(&20u16.to_le_bytes()); // version needed
            h.extend_from_slice(&0u16.to_le_bytes()); // flags
            h.extend_from_slice(&0u16.to_le_bytes()); // method: stored
            h.extend_from_slice(&0u16.to_le_bytes()); // time
            h.extend_from_slice(&0x21u16.to_le_bytes()); // date (1980-01-01)
            h.extend_from_slice(&crc.to_le_bytes());
            h.extend_from_slice(&size.to_le_bytes());
            h.extend_from_slice(&size.to_le_bytes());
            h.extend_from_slice(&(fname.len() as u16).to_le_bytes());
            h.extend_from_slice(&0u16.to_le_bytes());
            h.extend_from_slice(fname.as_bytes());
            self.out.extend_from_slice(&h);
            self.out.extend_from_slice(data);
            // Central directory entry.
            let c = &mut self.central;
            c.extend_from_slice(&0x0201_4b50u32.to_le_bytes());
            c.extend_from_slice(&20u16.to_le_bytes()); // made by
            c.extend_from_slice(&20u16.to_le_bytes()); // needed
            c.extend_from_slice(&0u16.to_le_bytes());
            c.extend_from_slice(&0u16.to_le_bytes());
            c.extend_from_slice(&0u16.to_le_bytes());
            c.extend_from_slice(&0x21u16.to_le_bytes());
            c.extend_from_slice(&crc.to_le_bytes());
            c.extend_from_slice(&size.to_le_bytes());
            c.extend_from_slice(&size.to_le_bytes());
            c.extend_from_slice(&(fname.len() as u16).to_le_bytes());
            c.extend_from_slice(&0u16.to_le_bytes()); // extra
            c.extend_from_slice(&0u16.to_le_bytes()); // comment
            c.extend_from_slice(&0u16.to_le_bytes()); // disk
            c.extend_from_slice(&0u16.to_le_bytes()); // internal attrs
            c.extend_from_slice(&0u32.to_le_bytes()); // external attrs
            c.extend_from_slice(&offset.to_le_bytes());
            c.extend_from_slice(fname.as_bytes());
            self.count += 1;
        }

        pub fn finish(mut self) -> Vec<u8> {
            let cd_offset = self.out.len() as u32;
            let cd_size = self.central.len() as u32;
            self.out.extend_from_slice(&self.central);
            self.out.extend_from_slice(&0x0605_4b50u32.to_le_bytes());
            self.out.extend_from_slice(&0u16.to_le_bytes());
            self.out.extend_from_slice(&0u16.to_le_bytes());
            self.out.extend_from_slice(&self.count.to_le_bytes());
            self.out.extend_from_slice(&self.count.to_le_bytes());
            self.out.extend_from_slice(&cd_size.to_le_bytes());
            self.out.extend_from_slice(&cd_offset.to_le_bytes());
            self.out.extend_from_slice(&0u16.to_le_bytes());
            self.out
        }
    }
}
