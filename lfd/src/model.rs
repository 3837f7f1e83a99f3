//! The [`TrajectoryModel`] trait, its [`Workspace`] and the [`Trajectory`] it produces.

use std::fmt;
use std::sync::atomic::{AtomicU64, Ordering};

use std::path::Path;

use crate::{Error, Manifest, Result};

static NEXT_MODEL_ID: AtomicU64 = AtomicU64::new(1);

/// A fresh id for a model instance (ties workspaces to models).
pub(crate) fn next_model_id() -> u64 {
    NEXT_MODEL_ID.fetch_add(1, Ordering::Relaxed)
}

/// Scratch buffers for one model, made by [`TrajectoryModel::workspace`] and owned by one thread.
///
/// Native backends (ProMP, DMP) do not allocate during [`TrajectoryModel::generate_into`] once
/// the workspace has seen the largest number of time steps it will be asked for (the basis cache
/// grows to that size on first use). TorchScript allocates tensors inside libtorch regardless.
#[derive(Debug, Clone, Default)]
pub struct Workspace {
    pub(crate) model_id: u64,
    /// Normalised condition (length C) and, after it, a constant 1 for affine regressions.
    pub(crate) c: Vec<f64>,
    /// Per-model scratch (weights, states...).
    pub(crate) a: Vec<f64>,
    /// Per-model scratch.
    pub(crate) b: Vec<f64>,
    /// Times the basis cache was computed for.
    pub(crate) grid: Vec<f64>,
    /// Basis cache, `grid.len() x n_basis`, row-major.
    pub(crate) basis: Vec<f64>,
    /// f32 staging for tensor backends.
    #[cfg_attr(not(feature = "torch"), allow(dead_code))]
    pub(crate) f32_buf: Vec<f32>,
}

impl Workspace {
    pub(crate) fn new(model_id: u64) -> Self {
        Workspace {
            model_id,
            ..Default::default()
        }
    }

    pub(crate) fn check(&self, model_id: u64) -> Result<()> {
        if self.model_id == model_id {
            Ok(())
        } else {
            Err(Error::WorkspaceMismatch { what: "model id" })
        }
    }
}

/// A generated trajectory in physical units.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// Normalised times in [0, 1] (length T).
    pub t: Vec<f64>,
    /// Joint angles, `T x dof` row-major, radians.
    pub q: Vec<f64>,
    /// Per-joint standard deviation, `T x dof` row-major, radians (probabilistic models only).
    pub std: Option<Vec<f64>>,
    /// Number of joints.
    pub dof: usize,
}

impl Trajectory {
    /// Row `i` (the joints at time `t[i]`).
    pub fn row(&self, i: usize) -> &[f64] {
        &self.q[i * self.dof..(i + 1) * self.dof]
    }

    /// Number of time steps T.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// True when there are no time steps.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
}

/// `steps` uniformly spaced normalised times from 0 to 1 inclusive (a single step is t = 0).
pub fn uniform_times(steps: usize) -> Vec<f64> {
    let mut t = vec![0.0; steps];
    fill_uniform_times(&mut t);
    t
}

/// Fills `t` with uniformly spaced normalised times from 0 to 1 inclusive.
pub fn fill_uniform_times(t: &mut [f64]) {
    let n = t.len();
    let denom = n.saturating_sub(1).max(1) as f64;
    for (i, ti) in t.iter_mut().enumerate() {
        *ti = i as f64 / denom;
    }
}

/// A learned motion primitive: condition vector + normalised times -> joint trajectory.
///
/// Inputs and outputs are in physical units (the manifest's condition units, radians); each
/// backend normalises with the manifest's statistics internally.
pub trait TrajectoryModel: Send + Sync + fmt::Debug {
    /// The model's manifest.
    fn manifest(&self) -> &Manifest;

    /// A workspace sized for this model.
    fn workspace(&self) -> Workspace;

    /// Generates the trajectory for `condition` (length C) at normalised times `t` (in [0, 1],
    /// non-decreasing) into `q` (`T x dof`, row-major, radians) and, when given, `std`
    /// (`T x dof`; filled with 0 for models without a variance).
    ///
    /// # Errors
    /// [`Error::WrongLength`], [`Error::BadTime`], [`Error::WorkspaceMismatch`], or a backend
    /// error (libtorch).
    fn generate_into(
        &self,
        condition: &[f64],
        t: &[f64],
        ws: &mut Workspace,
        q: &mut [f64],
        std: Option<&mut [f64]>,
    ) -> Result<()>;

    /// Whether the model produces a standard deviation.
    fn has_std(&self) -> bool {
        self.manifest().output == crate::OutputKind::MeanLogstd
    }

    /// Convenience: allocates a workspace and buffers and generates `steps` uniform times.
    ///
    /// # Errors
    /// As [`TrajectoryModel::generate_into`].
    fn generate(&self, condition: &[f64], steps: usize) -> Result<Trajectory> {
        let dof = self.manifest().dof;
        let t = uniform_times(steps);
        let mut ws = self.workspace();
        let mut q = vec![0.0; steps * dof];
        let mut std = self.has_std().then(|| vec![0.0; steps * dof]);
        self.generate_into(condition, &t, &mut ws, &mut q, std.as_deref_mut())?;
        Ok(Trajectory { t, q, std, dof })
    }
}

/// Validates the common arguments of `generate_into`.
pub(crate) fn check_args(
    manifest: &Manifest,
    condition: &[f64],
    t: &[f64],
    q: &[f64],
    std: Option<&[f64]>,
) -> Result<()> {
    let c = manifest.conditions();
    if condition.len() != c {
        return Err(Error::WrongLength {
            what: "condition",
            expected: c,
            actual: condition.len(),
        });
    }
    let n = t.len() * manifest.dof;
    if q.len() != n {
        return Err(Error::WrongLength {
            what: "q output (T x dof)",
            expected: n,
            actual: q.len(),
        });
    }
    if let Some(s) = std
        && s.len() != n
    {
        return Err(Error::WrongLength {
            what: "std output (T x dof)",
            expected: n,
            actual: s.len(),
        });
    }
    if let Some(i) = condition.iter().position(|x| !x.is_finite()) {
        return Err(Error::NonFinite {
            what: "condition",
            index: i,
        });
    }
    let mut prev = 0.0;
    for (index, &value) in t.iter().enumerate() {
        if !(0.0..=1.0).contains(&value) || value < prev {
            return Err(Error::BadTime { index, value });
        }
        prev = value;
    }
    Ok(())
}

/// Undoes the q normalisation in place: `q = q_norm * q_std + q_mean` (row-major `T x dof`),
/// and `std = std_norm * q_std`.
pub(crate) fn denormalize(manifest: &Manifest, q: &mut [f64], std: Option<&mut [f64]>) {
    let n = &manifest.normalization;
    let dof = manifest.dof;
    for row in q.chunks_exact_mut(dof) {
        for ((x, m), s) in row.iter_mut().zip(&n.q_mean).zip(&n.q_std) {
            *x = *x * s + m;
        }
    }
    if let Some(std) = std {
        for row in std.chunks_exact_mut(dof) {
            for (x, s) in row.iter_mut().zip(&n.q_std) {
                *x *= s;
            }
        }
    }
}

/// Reads the native backends' parameter file, `dir/manifest.file` (JSON).
///
/// # Errors
/// [`Error::Io`], [`Error::Model`] for JSON that does not parse as `T`.
pub(crate) fn read_params<T: serde::de::DeserializeOwned>(
    dir: &Path,
    manifest: &Manifest,
) -> Result<T> {
    let path = dir.join(&manifest.file);
    let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
    serde_json::from_str(&text).map_err(|e| Error::Model {
        path: path.clone(),
        reason: e.to_string(),
    })
}

/// Writes `params` to `dir/manifest.file` and the manifest to `dir/model.json` (creating `dir`).
///
/// # Errors
/// [`Error::Io`], [`Error::Model`] when `params` cannot be serialised.
pub(crate) fn write_params<T: serde::Serialize>(
    dir: &Path,
    manifest: &Manifest,
    params: &T,
) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let path = dir.join(&manifest.file);
    let text = serde_json::to_string(params).map_err(|e| Error::Model {
        path: path.clone(),
        reason: e.to_string(),
    })?;
    std::fs::write(&path, text).map_err(|e| Error::io(&path, e))?;
    manifest.save(&dir.join("model.json"))
}
