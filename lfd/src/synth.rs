//! Synthetic demonstrations in the export's Parquet layout, for tests, benchmarks and examples
//! until real recordings exist.
//!
//! `insert` demonstrations of the 10-DOF `panda-wrist`: the condition is the insertion and exit
//! points on the tissue plane (`insertion_x`, `insertion_y`, `exit_x`, `exit_y`, metres, base
//! frame). Each joint follows a minimum-jerk move from a start to an end configuration, plus a
//! mid-course bump; start, end and bump depend smoothly (affinely plus a small sine) on the
//! condition, and each demonstration adds a small smooth per-episode deviation (the
//! "demonstrator's" variability). Tip and flange poses come from forward kinematics, so the
//! file has every column of the real export.

use std::path::Path;
use std::sync::Arc;

use arrow_array::{ArrayRef, Float64Array, Int64Array, RecordBatch, StringArray};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use suture_kinematics::Robot;

use crate::{Error, Result};

/// Condition fields of the synthetic `insert` primitive.
pub const INSERT_CONDITION: [&str; 4] = ["insertion_x", "insertion_y", "exit_x", "exit_y"];

/// Ranges (min, max) of the synthetic condition fields, metres.
pub const INSERT_RANGES: [(f64, f64); 4] =
    [(0.40, 0.50), (-0.04, 0.04), (0.40, 0.50), (0.01, 0.05)];

/// A synthetic episode: condition and joint trajectory on a uniform grid.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthEpisode {
    /// Condition vector (see [`INSERT_CONDITION`]).
    pub condition: Vec<f64>,
    /// Normalised times.
    pub t: Vec<f64>,
    /// Joint angles, `T x 10` row-major.
    pub q: Vec<f64>,
}

/// splitmix64: a small deterministic generator (no rand dependency for fixtures).
#[derive(Debug, Clone)]
pub struct SplitMix(u64);

impl SplitMix {
    /// A generator from `seed`.
    pub fn new(seed: u64) -> Self {
        SplitMix(seed)
    }

    /// Next value uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn min_jerk(s: f64) -> f64 {
    s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
}

/// The noise-free joint trajectory for condition `c` at normalised time `s` into `q` (10).
pub fn insert_truth(c: &[f64], s: f64, q: &mut [f64]) {
    let home = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785, 0.0, 0.0, 0.0];
    // Condition relative to the centre of its range, scaled to about [-1, 1].
    let mut u = [0.0; 4];
    for (i, (lo, hi)) in INSERT_RANGES.iter().enumerate() {
        u[i] = (c[i] - 0.5 * (lo + hi)) / (0.5 * (hi - lo));
    }
    let mj = min_jerk(s);
    let bump = (std::f64::consts::PI * s).sin().powi(2);
    for (j, qj) in q.iter_mut().enumerate().take(10) {
        let jf = j as f64;
        let a = 0.08 * ((jf * 1.3).sin() * u[0] + (jf * 0.7).cos() * u[1]);
        let start = home[j] + a + 0.03 * (jf * 0.5).sin() * u[0] * u[1];
        let end = home[j]
            + 0.25 * (jf * 0.9 + 0.4).sin()
            + 0.10 * ((jf * 0.6).cos() * u[2] + (jf * 1.1).sin() * u[3])
            + 0.02 * (2.0 * u[2]).sin();
        let b = 0.12 * (jf * 0.8).cos() + 0.05 * (u[0] - u[3]) * (jf * 0.3).sin();
        *qj = start + (end - start) * mj + b * bump;
    }
}

/// `episodes` synthetic insert demonstrations with `frames` frames each; conditions uniform in
/// [`INSERT_RANGES`], deviations of about `noise_rad` (smooth, vanishing at both ends).
pub fn insert_episodes(
    episodes: usize,
    frames: usize,
    seed: u64,
    noise_rad: f64,
) -> Vec<SynthEpisode> {
    let mut rng = SplitMix::new(seed);
    (0..episodes)
        .map(|_| {
            let condition: Vec<f64> = INSERT_RANGES
                .iter()
                .map(|(lo, hi)| lo + (hi - lo) * rng.uniform())
                .collect();
            let amp: Vec<f64> = (0..10)
                .map(|_| noise_rad * (2.0 * rng.uniform() - 1.0))
                .collect();
            let t = crate::uniform_times(frames);
            let mut q = vec![0.0; frames * 10];
            for (i, &s) in t.iter().enumerate() {
                let row = &mut q[i * 10..(i + 1) * 10];
                insert_truth(&condition, s, row);
                let wiggle =
                    (2.0 * std::f64::consts::PI * s).sin() * (std::f64::consts::PI * s).sin();
                for (r, a) in row.iter_mut().zip(&amp) {
                    *r += a * wiggle;
                }
            }
            SynthEpisode { condition, t, q }
        })
        .collect()
}

/// Writes `episodes` as the export's Parquet layout (primitive `insert`, arm `primary`,
/// duration `duration_s`) to `path`, with poses from `robot` (must be 10-DOF `panda-wrist`;
/// the flange uses its first 7 joints through the built-in `panda`).
///
/// # Errors
/// [`Error::Io`], [`Error::Parquet`], [`Error::Arrow`], [`Error::Kinematics`].
pub fn write_export(path: &Path, episodes: &[SynthEpisode], duration_s: f64) -> Result<()> {
    write(path, episodes, duration_s, false)
}

/// Like [`write_export`], plus what task-space training reads besides the tip pose: the bite
/// (`cond_bite_m`, insertion to exit distance) and the stitch frame of each episode
/// (`cond_frame_*`, [`crate::task::FRAME_FIELDS`]: origin at the insertion point at
/// [`TISSUE_Z_M`], x toward the exit, z up), as the server writes them into a recording.
///
/// # Errors
/// As [`write_export`].
pub fn write_task_export(path: &Path, episodes: &[SynthEpisode], duration_s: f64) -> Result<()> {
    write(path, episodes, duration_s, true)
}

/// Height of the synthetic tissue plane in the base frame (m): where the stitch frame of
/// [`write_task_export`] lies.
pub const TISSUE_Z_M: f64 = 0.05;

/// The bite and the stitch frame (`world_from_frame` as `x y z qx qy qz qw`) of an `insert`
/// condition ([`INSERT_CONDITION`]): see [`write_task_export`].
pub fn stitch_frame(condition: &[f64; 4]) -> (f64, [f64; 7]) {
    let [ix, iy, ex, ey] = *condition;
    let (dx, dy) = (ex - ix, ey - iy);
    let bite = dx.hypot(dy);
    // Rotation about z by the direction of the exit: x toward it, z the tissue normal.
    let half = 0.5 * dy.atan2(dx);
    (bite, [ix, iy, TISSUE_Z_M, 0.0, 0.0, half.sin(), half.cos()])
}

fn write(path: &Path, episodes: &[SynthEpisode], duration_s: f64, task: bool) -> Result<()> {
    let robot = Robot::builtin("panda-wrist")?;
    // Episodes made by hand are checked here, not trusted: a short condition or joint rows of
    // another size would otherwise write a file with misaligned columns.
    for (e, ep) in episodes.iter().enumerate() {
        if ep.condition.len() != INSERT_CONDITION.len() || ep.q.len() != ep.t.len() * robot.dof() {
            return Err(Error::Dataset(format!(
                "synthetic episode {e}: {} condition values and {} joint values for {} times \
                 (want {} and {} per time)",
                ep.condition.len(),
                ep.q.len(),
                ep.t.len(),
                INSERT_CONDITION.len(),
                robot.dof()
            )));
        }
    }
    let arm = Robot::builtin("panda")?;
    let mut ws = robot.workspace();
    let mut ws_arm = arm.workspace();
    let dof = robot.dof();
    let mut cols: Vec<(String, Vec<f64>)> = Vec::new();
    let mut push = |name: String| {
        cols.push((name, Vec::new()));
    };
    for p in ["q", "dq", "tau"] {
        for j in 0..dof {
            push(format!("{p}_{j}"));
        }
    }
    for p in ["flange", "tip"] {
        for s in ["x", "y", "z", "qx", "qy", "qz", "qw"] {
            push(format!("{p}_{s}"));
        }
    }
    for p in ["wrench_estimated", "wrench_sensor"] {
        for j in 0..6 {
            push(format!("{p}_{j}"));
        }
    }
    push("jaw".into());
    for c in INSERT_CONDITION {
        push(format!("cond_{c}"));
    }
    if task {
        push("cond_bite_m".into());
        for f in crate::task::FRAME_FIELDS {
            push(format!("cond_{f}"));
        }
    }
    let (mut ep_col, mut frame_col, mut stitch_col) = (Vec::new(), Vec::new(), Vec::new());
    let (mut ts_col, mut tn_col) = (Vec::new(), Vec::new());
    let mut t0 = 0.0;
    for (e, ep) in episodes.iter().enumerate() {
        let n = ep.t.len();
        for i in 0..n {
            let q = &ep.q[i * dof..(i + 1) * dof];
            let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
            let dt = (ep.t[b] - ep.t[a]) * duration_s;
            let mut k = 0;
            let mut put = |v: f64| {
                cols[k].1.push(v);
                k += 1;
            };
            for &v in q {
                put(v);
            }
            for j in 0..dof {
                put(if dt > 0.0 {
                    (ep.q[b * dof + j] - ep.q[a * dof + j]) / dt
                } else {
                    0.0
                });
            }
            for _ in 0..dof {
                put(0.0);
            }
            let flange = *arm.forward(&q[..arm.dof()], &mut ws_arm)?;
            let tip = *robot.forward(q, &mut ws)?;
            for tf in [flange, tip] {
                for v in tf.translation.iter() {
                    put(*v);
                }
                for v in tf.quaternion_xyzw() {
                    put(v);
                }
            }
            for _ in 0..12 {
                put(0.0);
            }
            put(0.0);
            for &c in &ep.condition {
                put(c);
            }
            if task {
                let condition = <&[f64; 4]>::try_from(ep.condition.as_slice())
                    .map_err(|_| Error::Dataset("a synthetic condition of 4 values".into()))?;
                let (bite, frame) = stitch_frame(condition);
                put(bite);
                for v in frame {
                    put(v);
                }
            }
            ep_col.push(e as i64);
            frame_col.push(i as i64);
            stitch_col.push((e % 10) as i64);
            ts_col.push(t0 + ep.t[i] * duration_s);
            tn_col.push(ep.t[i]);
        }
        t0 += duration_s + 1.0;
    }
    let rows = ep_col.len();
    let mut fields = vec![
        Field::new("episode_index", DataType::Int64, false),
        Field::new("frame_index", DataType::Int64, false),
        Field::new("timestamp", DataType::Float64, false),
        Field::new("t_norm", DataType::Float64, false),
        Field::new("primitive", DataType::Utf8, false),
        Field::new("arm", DataType::Utf8, false),
        Field::new("stitch_index", DataType::Int64, false),
    ];
    let mut arrays: Vec<ArrayRef> = vec![
        Arc::new(Int64Array::from(ep_col)),
        Arc::new(Int64Array::from(frame_col)),
        Arc::new(Float64Array::from(ts_col)),
        Arc::new(Float64Array::from(tn_col)),
        Arc::new(StringArray::from(vec!["insert"; rows])),
        Arc::new(StringArray::from(vec!["primary"; rows])),
        Arc::new(Int64Array::from(stitch_col)),
    ];
    for (name, v) in cols {
        fields.push(Field::new(name, DataType::Float64, false));
        arrays.push(Arc::new(Float64Array::from(v)));
    }
    let schema = Arc::new(Schema::new(fields));
    let batch = RecordBatch::try_new(schema.clone(), arrays)?;
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    }
    let file = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    let props = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .build();
    let mut w = ArrowWriter::try_new(file, schema, Some(props))?;
    w.write(&batch)?;
    w.close()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn export_round_trips_through_the_dataset_reader() {
        let dir = tempfile::tempdir().unwrap();
        let eps = insert_episodes(3, 25, 7, 0.005);
        let path = dir.path().join("insert.parquet");
        write_export(&path, &eps, 4.0).unwrap();
        let data = crate::Dataset::load(dir.path(), "insert", "primary").unwrap();
        assert_eq!(data.dof, 10);
        assert_eq!(data.demos.len(), 3);
        let names: Vec<&str> = data.condition.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, INSERT_CONDITION);
        assert!(data.condition.iter().all(|c| c.unit == "m"));
        for (d, e) in data.demos.iter().zip(&eps) {
            assert_eq!(d.q, e.q);
            assert_eq!(d.t, e.t);
            assert_eq!(d.condition, e.condition);
            assert!((d.duration_s - 4.0).abs() < 1e-12);
            assert_eq!(d.tip.as_ref().map(Vec::len), Some(25 * 3));
        }
        assert_eq!(data.sha256.len(), 64);
        assert!(crate::Dataset::load(dir.path(), "insert", "secondary").is_err());
        assert!(crate::Dataset::load(dir.path(), "knot", "primary").is_err());
    }

    /// A hand-made episode of the wrong shape is refused with the reason, and no file is left.
    #[test]
    fn malformed_episodes_are_refused_before_anything_is_written() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("insert.parquet");
        let mut eps = insert_episodes(2, 10, 3, 0.0);
        eps[1].condition.pop();
        let err = write_task_export(&path, &eps, 4.0).unwrap_err().to_string();
        assert!(
            err.contains("episode 1") && err.contains("3 condition values"),
            "{err}"
        );
        let mut eps = insert_episodes(1, 10, 3, 0.0);
        eps[0].q.truncate(95);
        assert!(write_export(&path, &eps, 4.0).is_err());
        assert!(!path.exists());
    }

    #[test]
    fn synthetic_trajectories_respect_panda_wrist_limits() {
        let robot = Robot::builtin("panda-wrist").unwrap();
        for ep in insert_episodes(20, 50, 3, 0.01) {
            for row in ep.q.chunks_exact(10) {
                robot.check_limits(row).unwrap();
            }
        }
    }
}
