//! Learned trajectory models for suturing primitives, the (32)-(33) kinematic feedback blend,
//! the model registry, and training and evaluation.
//!
//! A [`TrajectoryModel`] maps a condition vector (task parameters such as the insertion and exit
//! points, see [`synth::INSERT_CONDITION`]) and normalised times `t` in [0, 1] to a joint
//! trajectory, optionally with a per-joint standard deviation. Each model ships as a folder with
//! a [`Manifest`] (`model.json`, format [`FORMAT`]) beside its file. Backends:
//!
//! - `torchscript` (cargo feature `torch`): a TorchScript module with
//!   `forward(c: f32[B, C], t: f32[B, T, 1]) -> f32[B, T, D]` or `[B, T, 2D]` (mean then log-std),
//!   in normalised units; trained in Python (`lfd/python/train_cnmp.py`) or by `suture train
//!   --method cnmp` (a CNMP in tch). libtorch is linked only by the `suture-torch` plugin,
//!   opened on the first TorchScript load ([`torch_abi`]). Without the feature, loading one
//!   fails with [`Error::TorchNotCompiled`].
//! - [`ProMp`]: contextual ProMP, native.
//! - [`Dmp`]: goal-conditioned DMP, native.
//!
//! [`Registry`] loads `models/<primitive>/<arm>/` folders, validates each (schema, canary pass,
//! limits) and reloads them when they change. [`blend`] implements (32)-(33) and the two-
//! reference grasp logic. [`Dataset`] reads the Parquet export of `suture-recordings`;
//! [`eval::evaluate`] scores a model on held-out demonstrations.
//!
//! Not here: the control loop (the server follows precomputed trajectories), I/O beyond model
//! folders and export files, and HTTP.
//!
//! ```
//! use suture_lfd::{Dataset, Method, TrajectoryModel, synth, train};
//!
//! let dir = tempfile::tempdir()?;
//! let episodes = synth::insert_episodes(12, 40, 1, 0.002);
//! synth::write_export(&dir.path().join("insert.parquet"), &episodes, 4.0)?;
//! let data = Dataset::load(dir.path(), "insert", "primary")?;
//! let model_dir = train::model_dir(&dir.path().join("models"), &data);
//! train::train_native(&data, Method::Promp, &model_dir)?;
//! let model = suture_lfd::load_validated(&model_dir, None)?;
//! let traj = model.generate(&[0.45, 0.0, 0.45, 0.03], 100)?;
//! assert_eq!(traj.q.len(), 100 * 10);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![deny(missing_docs)]

pub mod blend;
mod dataset;
mod dmp;
mod error;
pub mod eval;
mod manifest;
mod model;
mod promp;
mod registry;
pub mod retarget;
pub mod synth;
pub mod task;
#[cfg(test)]
mod testutil;
#[cfg(feature = "torch")]
pub mod torch;
pub mod torch_abi;
pub mod train;

pub use dataset::{Dataset, Demo, unit_for};
pub use dmp::{Dmp, DmpConfig, DmpParams};
pub use error::{Error, Result};
pub use manifest::{
    Backend, ConditionField, FORMAT, FORMAT_V1, Manifest, Normalization, OutputKind, Provenance,
    Space, TrainingRange, now_rfc3339,
};
pub use model::{Trajectory, TrajectoryModel, Workspace, fill_uniform_times, uniform_times};
pub use promp::{ProMp, ProMpConfig, ProMpParams};
pub use registry::{
    CANARY_STEPS, Limits, ModelStatus, RefreshReport, Registry, canary, load_model, load_validated,
};
pub use train::Method;
