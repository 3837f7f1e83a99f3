//! Training entry points: a manifest for a dataset, and fitting by method into
//! `<out>/<primitive>/<arm>/`.

use std::path::{Path, PathBuf};

use crate::{
    Backend, Dataset, Dmp, DmpConfig, Error, FORMAT, Manifest, OutputKind, ProMp, ProMpConfig,
    Provenance, Result,
};

/// Training methods of `suture train`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// Conditional neural movement primitive, trained with tch and saved as TorchScript.
    Cnmp,
    /// Contextual ProMP (native).
    Promp,
    /// Goal-conditioned DMP (native).
    Dmp,
}

impl std::str::FromStr for Method {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "cnmp" => Ok(Method::Cnmp),
            "promp" => Ok(Method::Promp),
            "dmp" => Ok(Method::Dmp),
            other => Err(Error::Manifest(format!(
                "unknown method {other:?} (cnmp, promp or dmp)"
            ))),
        }
    }
}

impl Method {
    /// The method's name.
    pub fn as_str(self) -> &'static str {
        match self {
            Method::Cnmp => "cnmp",
            Method::Promp => "promp",
            Method::Dmp => "dmp",
        }
    }
}

/// A manifest describing `data` for a model of `backend` with output kind `output` stored in
/// `file`, normalised with the dataset's statistics.
pub fn manifest_for(
    data: &Dataset,
    backend: Backend,
    output: OutputKind,
    file: &str,
    trainer: &str,
) -> Manifest {
    Manifest {
        format: FORMAT.into(),
        primitive: data.primitive.clone(),
        arm: data.arm.clone(),
        backend,
        file: file.into(),
        dof: data.dof,
        joint_names: data.joint_names.clone(),
        space: data.space,
        frame: data.frame.clone(),
        condition: data.condition.clone(),
        duration_s: data.mean_duration_s(),
        output,
        normalization: data.normalization(),
        provenance: Provenance {
            trainer: format!("suture-lfd {} {trainer}", env!("CARGO_PKG_VERSION")),
            dataset_sha256: data.sha256.clone(),
            episodes: data.demos.len(),
            created: crate::manifest::now_rfc3339(),
        },
        training_range: data.training_range(),
    }
}

/// The model folder for `data` under `out`: `<out>/<primitive>/<arm>`.
pub fn model_dir(out: &Path, data: &Dataset) -> PathBuf {
    out.join(&data.primitive).join(&data.arm)
}

/// Fits a native model (ProMP or DMP, default options) to `data` and saves it to `dir`.
///
/// # Errors
/// Fit and I/O errors; [`Error::Manifest`] for `Method::Cnmp` (use `torch::train_cnmp`).
pub fn train_native(data: &Dataset, method: Method, dir: &Path) -> Result<Manifest> {
    match method {
        Method::Promp => {
            let m = manifest_for(
                data,
                Backend::Promp,
                OutputKind::MeanLogstd,
                "model.promp.json",
                "promp",
            );
            let model = ProMp::fit(data, m, &ProMpConfig::default())?;
            model.save(dir)?;
            Ok(crate::TrajectoryModel::manifest(&model).clone())
        }
        Method::Dmp => {
            let m = manifest_for(
                data,
                Backend::Dmp,
                OutputKind::Mean,
                "model.dmp.json",
                "dmp",
            );
            let model = Dmp::fit(data, m, &DmpConfig::default())?;
            model.save(dir)?;
            Ok(crate::TrajectoryModel::manifest(&model).clone())
        }
        Method::Cnmp => Err(Error::Manifest(
            "cnmp is trained by the torch backend (build with --features torch)".into(),
        )),
    }
}
