//! The crate's one error type.

use std::path::PathBuf;

/// Everything that can go wrong in `suture-lfd`.
///
/// Variants used on the generation path (`WrongLength`, `WorkspaceMismatch`, `NonFinite`) carry
/// only `&'static str` and numbers, so building them does not allocate.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// `model.json` is not valid JSON or does not match the `suture-lfd/1` schema.
    #[error("{path}: malformed manifest: {source}")]
    ManifestJson {
        /// The manifest file.
        path: PathBuf,
        /// The JSON error.
        source: serde_json::Error,
    },
    /// The manifest parsed but is inconsistent (wrong format version, lengths that disagree...).
    #[error("invalid manifest: {0}")]
    Manifest(String),
    /// The model file is malformed (unreadable parameters, wrong shapes...).
    #[error("invalid model {path}: {reason}")]
    Model {
        /// The model file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A TorchScript model was met but this build has no libtorch.
    #[error(
        "{path}: TorchScript support was not compiled in; rebuild with `--features torch` \
         (make build / make test do, installing libtorch)"
    )]
    TorchNotCompiled {
        /// The `.pt` file.
        path: PathBuf,
    },
    /// The TorchScript plugin (`suture-torch`, which links libtorch) could not be opened.
    #[cfg(feature = "torch")]
    #[error("TorchScript plugin")]
    TorchPlugin(#[from] crate::torch::PluginError),
    /// libtorch reported an error while training (the plugin's message).
    #[cfg(feature = "torch")]
    #[error("CNMP training: {message}")]
    Torch {
        /// What libtorch or the trainer said.
        message: String,
    },
    /// A slice argument has the wrong length.
    #[error("{what}: expected length {expected}, got {actual}")]
    WrongLength {
        /// Which argument.
        what: &'static str,
        /// Expected length.
        expected: usize,
        /// Actual length.
        actual: usize,
    },
    /// The workspace was made for a different model (other sizes).
    #[error("workspace does not fit this model ({what})")]
    WorkspaceMismatch {
        /// Which buffer does not fit.
        what: &'static str,
    },
    /// Times must lie in [0, 1] and be non-decreasing.
    #[error("normalised time {index} is {value}: times must be in [0, 1] and non-decreasing")]
    BadTime {
        /// Index of the offending time.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// A model produced NaN or infinity.
    #[error("{what} is not finite at element {index}")]
    NonFinite {
        /// Which output.
        what: &'static str,
        /// Flat index of the first bad element.
        index: usize,
    },
    /// The canary trajectory leaves the joint limits.
    #[error("joint {joint} reaches {value:.4} rad, outside its limits [{lower:.4}, {upper:.4}]")]
    OutsideLimits {
        /// Joint index.
        joint: usize,
        /// The offending value.
        value: f64,
        /// Lower limit.
        lower: f64,
        /// Upper limit.
        upper: f64,
    },
    /// The training data is unusable (missing columns, too few episodes...).
    #[error("dataset: {0}")]
    Dataset(String),
    /// The Parquet reader or writer failed.
    #[error("parquet: {0}")]
    Parquet(#[from] parquet::errors::ParquetError),
    /// Arrow (column decoding) failed.
    #[error("arrow: {0}")]
    Arrow(#[from] arrow_schema::ArrowError),
    /// The registry has no usable model for this primitive and arm.
    #[error("no usable model for {primitive}/{arm}: {reason}")]
    Unavailable {
        /// Primitive.
        primitive: String,
        /// Arm.
        arm: String,
        /// Why (missing folder, or the load error).
        reason: String,
    },
    /// The kinematics crate failed (forward kinematics in evaluation or synthesis).
    #[error(transparent)]
    Kinematics(#[from] suture_kinematics::Error),
    /// A task-space motion could not be mapped to joints: the IK left the joint limits, the
    /// velocity limits on the slowest allowed clock, or lost the path.
    #[error("retarget failed at {t_s:.3} s (sample {sample}): {source}")]
    Retarget {
        /// Sample of the trajectory.
        sample: usize,
        /// Its time (s).
        t_s: f64,
        /// The IK's error.
        source: suture_kinematics::Error,
    },
    /// A fit did not succeed (singular normal equations...).
    #[error("fit failed: {0}")]
    Fit(String),
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}
