//! `model.json`: the manifest beside every model file (format `suture-lfd/2`; `suture-lfd/1`
//! folders, which are all joint-space, keep loading).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// The manifest format version this crate writes (and reads).
pub const FORMAT: &str = "suture-lfd/2";

/// The first format, still read: every `suture-lfd/1` model is joint-space (no `space` field).
pub const FORMAT_V1: &str = "suture-lfd/1";

/// What a model's output channels are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Space {
    /// One channel per joint of the robot (radians); `joint_names` names them.
    #[default]
    Joint,
    /// The instrument tip pose in the manifest's task `frame`: position (m) and the first two
    /// columns of the rotation matrix ([`crate::task::TASK_CHANNELS`], 9 channels). The server
    /// maps it to joints with the arm's IK at run time, so the model carries over to other
    /// stitches, base poses and robots.
    Task,
}

impl Space {
    /// The name used in manifests and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Space::Joint => "joint",
            Space::Task => "task",
        }
    }
}

/// Which code runs the model file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// A TorchScript module (`model.pt`) run through libtorch.
    Torchscript,
    /// A contextual ProMP (native; parameters in a JSON file).
    Promp,
    /// A goal-conditioned DMP (native; parameters in a JSON file).
    Dmp,
}

impl Backend {
    /// The name used in manifests and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Backend::Torchscript => "torchscript",
            Backend::Promp => "promp",
            Backend::Dmp => "dmp",
        }
    }
}

/// What the model's output holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputKind {
    /// `D` values per time: the mean joint angles.
    Mean,
    /// `2D` values per time: the mean, then the log standard deviation.
    MeanLogstd,
}

/// One entry of the condition vector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConditionField {
    /// Field name, e.g. `insertion_x` (the export's column is `cond_<name>`).
    pub name: String,
    /// Unit, e.g. `m` or `rad`.
    pub unit: String,
}

/// Normalisation statistics: the model sees `(c - condition_mean) / condition_std` and returns
/// `(q - q_mean) / q_std`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normalization {
    /// Mean of each condition field (length C).
    pub condition_mean: Vec<f64>,
    /// Standard deviation of each condition field (length C, all > 0).
    pub condition_std: Vec<f64>,
    /// Mean of each joint (length dof), radians.
    pub q_mean: Vec<f64>,
    /// Standard deviation of each joint (length dof, all > 0), radians.
    pub q_std: Vec<f64>,
}

impl Normalization {
    /// The identity normalisation (means 0, standard deviations 1).
    pub fn identity(conditions: usize, dof: usize) -> Self {
        Normalization {
            condition_mean: vec![0.0; conditions],
            condition_std: vec![1.0; conditions],
            q_mean: vec![0.0; dof],
            q_std: vec![1.0; dof],
        }
    }
}

/// Where the model came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// The program that trained it, e.g. `suture-lfd 0.1.0 cnmp` or `train_cnmp.py`.
    pub trainer: String,
    /// SHA-256 (hex) of the training data file.
    pub dataset_sha256: String,
    /// Number of demonstrations used.
    pub episodes: usize,
    /// Creation time, RFC 3339 (UTC).
    pub created: String,
}

/// The `model.json` manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Always [`FORMAT`].
    pub format: String,
    /// Motion primitive, e.g. `insert`.
    pub primitive: String,
    /// Arm, `primary` or `secondary`.
    pub arm: String,
    /// Backend that runs `file`.
    pub backend: Backend,
    /// Model file, relative to the manifest's folder (no path separators).
    pub file: String,
    /// Number of output channels: joints (`space: joint`) or 9 (`space: task`).
    pub dof: usize,
    /// Channel names (length dof): the joints, or [`crate::task::TASK_CHANNELS`].
    pub joint_names: Vec<String>,
    /// Joint or task space (absent in `suture-lfd/1`: joint).
    #[serde(default)]
    pub space: Space,
    /// The task frame of a task-space model: `stitch` or `needle`
    /// ([`crate::task::TASK_FRAMES`]); absent for joint-space models.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame: Option<String>,
    /// Condition fields, in vector order.
    pub condition: Vec<ConditionField>,
    /// Duration of the trajectory at t = 1, seconds.
    pub duration_s: f64,
    /// Output kind.
    pub output: OutputKind,
    /// Normalisation statistics.
    pub normalization: Normalization,
    /// Training provenance.
    pub provenance: Provenance,
    /// The range of each condition field over the training demonstrations (optional; a model
    /// without one is trusted everywhere). The server runs a primitive whose condition lies
    /// outside it (by more than [`TrainingRange::MARGIN`] of its width) on the plan, and says
    /// `outside_training_range`: a model says nothing useful where it has seen nothing.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub training_range: Option<TrainingRange>,
}

/// The smallest and largest value of each condition field over the training data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingRange {
    /// Per field, the smallest value seen (length C, physical units).
    pub condition_min: Vec<f64>,
    /// Per field, the largest value seen (length C, physical units).
    pub condition_max: Vec<f64>,
}

impl TrainingRange {
    /// How far past its range a field may lie, as a share of the range's width (plus an absolute
    /// 1e-6 so a field that never varied still takes its one value): a model interpolates, it
    /// does not extrapolate.
    pub const MARGIN: f64 = 0.05;

    /// The fields of `c` outside the range, as `(index, value, min, max)`.
    pub fn outside(&self, c: &[f64]) -> Vec<(usize, f64, f64, f64)> {
        c.iter()
            .zip(self.condition_min.iter().zip(&self.condition_max))
            .enumerate()
            .filter_map(|(i, (&v, (&lo, &hi)))| {
                let m = Self::MARGIN * (hi - lo) + 1e-6;
                (!(v >= lo - m && v <= hi + m)).then_some((i, v, lo, hi))
            })
            .collect()
    }
}

impl Manifest {
    /// Reads and validates `path` (a `model.json`).
    ///
    /// # Errors
    /// [`Error::Io`], [`Error::ManifestJson`] (schema), [`Error::Manifest`] (consistency).
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let manifest: Manifest =
            serde_json::from_str(&text).map_err(|source| Error::ManifestJson {
                path: path.to_owned(),
                source,
            })?;
        manifest.validate()?;
        Ok(manifest)
    }

    /// Writes the manifest as pretty JSON.
    ///
    /// # Errors
    /// [`Error::Io`].
    pub fn save(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self).map_err(|source| Error::ManifestJson {
            path: path.to_owned(),
            source,
        })?;
        std::fs::write(path, text + "\n").map_err(|e| Error::io(path, e))
    }

    /// Number of condition fields C.
    pub fn conditions(&self) -> usize {
        self.condition.len()
    }

    /// Checks everything the schema cannot: format version, lengths, positive stds, finite
    /// numbers, a plain file name.
    ///
    /// # Errors
    /// [`Error::Manifest`] naming the first problem.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Manifest(m));
        if self.format != FORMAT && self.format != FORMAT_V1 {
            return bad(format!(
                "format is {:?}, this build reads {FORMAT:?} and {FORMAT_V1:?}",
                self.format
            ));
        }
        match (self.space, &self.frame) {
            (Space::Joint, None) => {}
            (Space::Joint, Some(f)) => {
                return bad(format!(
                    "a joint-space model has no task frame (frame {f:?})"
                ));
            }
            (Space::Task, _) if self.format == FORMAT_V1 => {
                return bad(format!("space \"task\" needs format {FORMAT:?}"));
            }
            (Space::Task, None) => return bad("a task-space model needs its frame".into()),
            (Space::Task, Some(f)) => {
                if !crate::task::TASK_FRAMES.contains(&f.as_str()) {
                    return bad(format!(
                        "frame {f:?} is not one of {:?}",
                        crate::task::TASK_FRAMES
                    ));
                }
                if self.joint_names != crate::task::TASK_CHANNELS {
                    return bad(format!(
                        "a task-space model's channels are {:?}, not {:?}",
                        crate::task::TASK_CHANNELS,
                        self.joint_names
                    ));
                }
            }
        }
        if self.dof == 0 {
            return bad("dof is 0".into());
        }
        if self.primitive.is_empty() || self.arm.is_empty() {
            return bad("primitive and arm must be non-empty".into());
        }
        if self.file.is_empty()
            || self.file.contains('/')
            || self.file.contains('\\')
            || self.file == ".."
        {
            return bad(format!(
                "file {:?} must be a plain file name beside model.json",
                self.file
            ));
        }
        if self.joint_names.len() != self.dof {
            return bad(format!(
                "{} joint_names for dof {}",
                self.joint_names.len(),
                self.dof
            ));
        }
        if !(self.duration_s.is_finite() && self.duration_s > 0.0) {
            return bad(format!("duration_s {} must be > 0", self.duration_s));
        }
        let n = &self.normalization;
        let c = self.conditions();
        for (name, v, len, std) in [
            ("condition_mean", &n.condition_mean, c, false),
            ("condition_std", &n.condition_std, c, true),
            ("q_mean", &n.q_mean, self.dof, false),
            ("q_std", &n.q_std, self.dof, true),
        ] {
            if v.len() != len {
                return bad(format!(
                    "normalization.{name} has {} values, expected {len}",
                    v.len()
                ));
            }
            if let Some((i, x)) = v
                .iter()
                .enumerate()
                .find(|(_, x)| !x.is_finite() || (std && **x <= 0.0))
            {
                return bad(format!(
                    "normalization.{name}[{i}] = {x} (must be finite{})",
                    if std { " and > 0" } else { "" }
                ));
            }
        }
        if let Some(r) = &self.training_range {
            if r.condition_min.len() != c || r.condition_max.len() != c {
                return bad(format!(
                    "training_range has {} / {} values, expected {c}",
                    r.condition_min.len(),
                    r.condition_max.len()
                ));
            }
            if let Some(i) = (0..c).find(|&i| {
                let (lo, hi) = (r.condition_min[i], r.condition_max[i]);
                !(lo.is_finite() && hi.is_finite() && lo <= hi)
            }) {
                return bad(format!(
                    "training_range of condition {i} is [{}, {}] (must be finite, min <= max)",
                    r.condition_min[i], r.condition_max[i]
                ));
            }
        }
        Ok(())
    }

    /// Normalises a physical condition into `out` (both length C).
    pub(crate) fn normalize_condition(&self, c: &[f64], out: &mut [f64]) {
        let n = &self.normalization;
        for (((o, x), m), s) in out
            .iter_mut()
            .zip(c)
            .zip(&n.condition_mean)
            .zip(&n.condition_std)
        {
            *o = (x - m) / s;
        }
    }
}

/// Current UTC time as RFC 3339 (seconds), without a date crate.
pub fn now_rfc3339() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    // Civil from days (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = if m <= 2 { y + 1 } else { y };
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        (rem / 60) % 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn sample() -> Manifest {
        Manifest {
            format: FORMAT.into(),
            primitive: "insert".into(),
            arm: "primary".into(),
            backend: Backend::Promp,
            file: "model.json.promp".into(),
            dof: 2,
            joint_names: vec!["j0".into(), "j1".into()],
            space: Space::Joint,
            frame: None,
            condition: vec![ConditionField {
                name: "insertion_x".into(),
                unit: "m".into(),
            }],
            duration_s: 4.0,
            output: OutputKind::Mean,
            normalization: Normalization::identity(1, 2),
            provenance: Provenance {
                trainer: "test".into(),
                dataset_sha256: "00".into(),
                episodes: 1,
                created: now_rfc3339(),
            },
            training_range: None,
        }
    }

    #[test]
    fn contract_example_parses() {
        let text = r#"{"format": "suture-lfd/1", "primitive": "insert", "arm": "primary",
            "backend": "torchscript", "file": "model.pt", "dof": 2, "joint_names": ["a", "b"],
            "condition": [{"name": "insertion_x", "unit": "m"}], "duration_s": 4.0,
            "output": "mean_logstd",
            "normalization": {"condition_mean": [0.1], "condition_std": [0.2],
                              "q_mean": [0, 0], "q_std": [1, 1]},
            "provenance": {"trainer": "x", "dataset_sha256": "ab", "episodes": 40,
                           "created": "2026-01-01T00:00:00Z"}}"#;
        let m: Manifest = serde_json::from_str(text).unwrap();
        m.validate().unwrap();
        // A suture-lfd/1 folder is a joint-space model.
        assert_eq!((m.space, m.frame.as_deref()), (Space::Joint, None));
        assert_eq!(m.backend, Backend::Torchscript);
        assert_eq!(m.output, OutputKind::MeanLogstd);
        // Round trip.
        let back: Manifest = serde_json::from_str(&serde_json::to_string(&m).unwrap()).unwrap();
        assert_eq!(back, m);
    }

    #[test]
    fn validation_names_the_problem() {
        let check = |f: &dyn Fn(&mut Manifest), needle: &str| {
            let mut m = sample();
            f(&mut m);
            let err = m.validate().unwrap_err().to_string();
            assert!(err.contains(needle), "{err:?} lacks {needle:?}");
        };
        check(&|m| m.format = "suture-lfd/3".into(), "format");
        check(&|m| m.frame = Some("stitch".into()), "no task frame");
        check(
            &|m| {
                m.space = Space::Task;
                m.frame = Some("stitch".into());
            },
            "channels are",
        );
        check(
            &|m| {
                m.space = Space::Task;
                m.dof = 9;
                m.joint_names = crate::task::TASK_CHANNELS.map(str::to_owned).to_vec();
                m.normalization.q_mean = vec![0.0; 9];
                m.normalization.q_std = vec![1.0; 9];
                m.frame = Some("elbow".into());
            },
            "frame \"elbow\" is not one of",
        );
        check(
            &|m| {
                m.format = FORMAT_V1.into();
                m.space = Space::Task;
                m.frame = Some("stitch".into());
            },
            "needs format",
        );
        check(
            &|m| m.joint_names.pop().map(drop).unwrap_or(()),
            "joint_names",
        );
        check(&|m| m.normalization.q_std[1] = 0.0, "q_std[1]");
        check(
            &|m| m.normalization.condition_mean.push(1.0),
            "condition_mean",
        );
        check(&|m| m.file = "../x.pt".into(), "plain file name");
        check(&|m| m.duration_s = -1.0, "duration_s");
        check(
            &|m| {
                m.training_range = Some(TrainingRange {
                    condition_min: vec![0.5],
                    condition_max: vec![0.4],
                })
            },
            "training_range of condition 0",
        );
        check(
            &|m| {
                m.training_range = Some(TrainingRange {
                    condition_min: vec![],
                    condition_max: vec![0.4],
                })
            },
            "training_range has 0 / 1",
        );
    }

    /// A value inside the range, or past it by less than the margin, is inside; one past the
    /// margin is outside (a 10 cm range has a 5 mm margin).
    #[test]
    fn the_training_range_has_a_small_margin() {
        let r = TrainingRange {
            condition_min: vec![0.40, 2.0],
            condition_max: vec![0.50, 2.0],
        };
        assert!(r.outside(&[0.45, 2.0]).is_empty());
        assert!(r.outside(&[0.504, 2.0]).is_empty());
        assert!(r.outside(&[0.396, 2.0]).is_empty());
        assert_eq!(r.outside(&[0.506, 2.0]).len(), 1);
        assert_eq!(r.outside(&[0.45, 2.01]), vec![(1, 2.01, 2.0, 2.0)]);
        assert_eq!(r.outside(&[f64::NAN, 2.0]).len(), 1);
        // Old manifests (no range) still parse; the range round-trips.
        let mut m = sample();
        let v = serde_json::to_value(&m).unwrap();
        assert!(v.get("training_range").is_none());
        m.training_range = Some(r);
        let back: Manifest = serde_json::from_str(&serde_json::to_string(&m).unwrap()).unwrap();
        assert_eq!(back, m);
    }

    #[test]
    fn unknown_fields_and_backends_are_rejected() {
        let mut v = serde_json::to_value(sample()).unwrap();
        v["backend"] = "onnx".into();
        assert!(serde_json::from_value::<Manifest>(v).is_err());
        let mut v = serde_json::to_value(sample()).unwrap();
        v["extra"] = 1.into();
        assert!(serde_json::from_value::<Manifest>(v).is_err());
    }

    #[test]
    fn rfc3339_shape() {
        let s = now_rfc3339();
        assert_eq!(s.len(), 20, "{s}");
        assert!(s.starts_with("20") && s.ends_with('Z'));
    }
}
