//! The crate's one error type.

use std::path::PathBuf;

/// Everything that can go wrong reading, writing or exporting a recording.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An I/O error on a named file.
    #[error("{path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The MCAP layer rejected the file (bad magic, truncated record, bad CRC, ...).
    #[error("{path}: MCAP error at byte offset {offset}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// How far into the file the reader got (bytes) when the error happened.
        offset: u64,
        /// The underlying error.
        source: mcap::McapError,
    },
    /// A damaged or truncated input (reading stopped early).
    #[error(
        "{path}: damaged at byte offset {offset}: {reason} (`suture recordings recover` rewrites what is readable)"
    )]
    Damaged {
        /// The file.
        path: PathBuf,
        /// How far the reader got, bytes.
        offset: u64,
        /// Why it stopped.
        reason: String,
    },
    /// An MCAP error while writing (no file position to report).
    #[error("MCAP write error")]
    McapWrite(#[from] mcap::McapError),
    /// A `ros2msg` schema text could not be parsed.
    #[error("schema {schema}: line {line}: {reason}")]
    Schema {
        /// Schema name.
        schema: String,
        /// 1-based line in the schema text.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// A CDR payload does not match its schema.
    #[error("CDR decode of {schema} failed at byte {offset}: {reason}")]
    Cdr {
        /// Schema name.
        schema: String,
        /// Byte offset inside the payload.
        offset: usize,
        /// What is wrong.
        reason: &'static str,
    },
    /// A JSON-encoded message is not valid JSON.
    #[error("JSON message on {topic}")]
    Json {
        /// Topic.
        topic: String,
        /// Parse error.
        source: serde_json::Error,
    },
    /// A file contains no MCAP data we can read at all.
    #[error("{path}: not an MCAP file (bad magic)")]
    NotMcap {
        /// The file.
        path: PathBuf,
    },
    /// A bad command-line style argument (mapping, segment, filter, glob).
    #[error("invalid {what} '{value}': {reason}")]
    BadArgument {
        /// Which argument.
        what: &'static str,
        /// The value given.
        value: String,
        /// Why it is rejected.
        reason: String,
    },
    /// Writing an export output failed.
    #[error("writing {path}: {reason}")]
    Output {
        /// The output file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// Parquet/Arrow failed.
    #[error("parquet {path}")]
    Parquet {
        /// The output file.
        path: PathBuf,
        /// The underlying error.
        source: parquet::errors::ParquetError,
    },
    /// The recorder was used after an earlier write failed or after `finish`.
    #[error("recorder is closed: {reason}")]
    RecorderClosed {
        /// Why.
        reason: &'static str,
    },
    /// A frame has the wrong number of joint values.
    #[error("frame field {what}: expected {expected} values, got {actual}")]
    WrongLength {
        /// Which field.
        what: &'static str,
        /// Expected count.
        expected: usize,
        /// Actual count.
        actual: usize,
    },
    /// A LeRobot codebase version this crate does not read or write.
    #[error(
        "LeRobot codebase version '{version}'{} is not supported: suture writes v2.1 and v3.0 and reads v2.0, v2.1 and v3.0",
        .path.as_ref().map(|p| format!(" (in {})", p.display())).unwrap_or_default()
    )]
    LerobotVersion {
        /// The version found or asked for.
        version: String,
        /// The dataset's `meta/info.json`, when read from one.
        path: Option<PathBuf>,
    },
    /// A LeRobot dataset whose files do not have the documented layout.
    #[error("LeRobot dataset {path}: {reason}")]
    BadDataset {
        /// The file or folder at fault.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A feature the import needs (or the map names) is not in the dataset.
    #[error("LeRobot dataset {path} has no feature '{feature}' (it has: {})", .available.join(", "))]
    MissingFeature {
        /// The dataset folder.
        path: PathBuf,
        /// The feature asked for.
        feature: String,
        /// The features it has.
        available: Vec<String>,
    },
    /// The joint map does not fit the robot model or the dataset.
    #[error("joint map: {joint}: {reason}")]
    JointMap {
        /// The robot joint (or map entry) at fault.
        joint: String,
        /// Why.
        reason: String,
    },
}

/// The crate's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

pub(crate) fn io_err(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Error {
    let path = path.into();
    move |source| Error::Io { path, source }
}

/// Maps a Parquet writer error on `path` to [`Error::Parquet`] (for `map_err`).
pub(crate) fn pq_err(
    path: &std::path::Path,
) -> impl FnOnce(parquet::errors::ParquetError) -> Error + '_ {
    move |source| Error::Parquet {
        path: path.to_path_buf(),
        source,
    }
}

/// Maps an Arrow error while writing `path` to [`Error::Output`] (for `map_err`).
pub(crate) fn arrow_err(
    path: &std::path::Path,
) -> impl FnOnce(arrow_schema::ArrowError) -> Error + '_ {
    move |e| Error::Output {
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}
