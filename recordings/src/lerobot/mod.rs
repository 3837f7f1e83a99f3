//! LeRobot datasets, both codebase versions suture handles: v3.0 (what lerobot 0.4 and the
//! standalone `lerobot-dataset` read and write) and v2.1 (for tools that still need it, and
//! what much of the Hub, e.g. Open-H-Embodiment, holds).
//!
//! - **v3.0**: `data/chunk-000/file-000.parquet` holding many episodes (a new file once one
//!   passes `data_files_size_in_mb`), `meta/episodes/chunk-000/file-000.parquet` (one row per
//!   episode: `episode_index`, `tasks`, `length`, `data/chunk_index`, `data/file_index`,
//!   `dataset_from_index`, `dataset_to_index`, `stats/<feature>/<stat>`,
//!   `meta/episodes/chunk_index`, `meta/episodes/file_index`), `meta/tasks.parquet` (pandas
//!   frame: index = task string, column `task_index`), `meta/stats.json`, `meta/info.json`.
//! - **v2.1**: `data/chunk-000/episode_000000.parquet` per episode (1000 per chunk),
//!   `meta/info.json`, `meta/episodes.jsonl`, `meta/tasks.jsonl`, `meta/episodes_stats.jsonl`.
//!
//! The writer is the `lerobot` export sink ([`crate::export`]); [`Dataset`] reads either version
//! (v2.0 too, whose data files are v2.1's) for [`crate::import`].

mod read;
mod stats;
mod write;

use serde::Serialize;

use crate::error::{Error, Result};

pub use read::{Dataset, DatasetEpisode, EpisodeFrames, Feature};
pub use stats::{FeatureStats, QUANTILE_KEYS, QUANTILES};
pub(crate) use write::LerobotSink;

/// A LeRobot codebase version suture writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub enum Version {
    /// `v2.1`: one Parquet file per episode, JSON-lines metadata.
    #[serde(rename = "v2.1")]
    V21,
    /// `v3.0`: chunked Parquet files of many episodes, Parquet metadata (the default).
    #[default]
    #[serde(rename = "v3.0")]
    V30,
}

impl Version {
    /// Parses `2.1`, `v2.1`, `3.0` or `v3.0`.
    ///
    /// # Errors
    /// [`Error::LerobotVersion`] for anything else.
    pub fn parse(s: &str) -> Result<Version> {
        match s.trim().trim_start_matches('v') {
            "2.1" => Ok(Version::V21),
            "3.0" => Ok(Version::V30),
            _ => Err(Error::LerobotVersion {
                version: s.to_owned(),
                path: None,
            }),
        }
    }

    /// `v2.1` / `v3.0`, as `codebase_version` in `meta/info.json`.
    pub fn as_str(self) -> &'static str {
        match self {
            Version::V21 => "v2.1",
            Version::V30 => "v3.0",
        }
    }
}

/// What the `action` feature holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ActionSpace {
    /// The next frame's joint positions and jaw (the default).
    #[default]
    Joint,
    /// The next frame's tip pose (x y z qx qy qz qw, in the frame the recording holds it: the
    /// arm's base) and jaw. The task frame of `[lfd-anywhere]` replaces the base frame when it
    /// lands.
    Tip,
}

impl ActionSpace {
    /// Parses `joint` or `tip`.
    ///
    /// # Errors
    /// [`Error::BadArgument`] for anything else.
    pub fn parse(s: &str) -> Result<ActionSpace> {
        match s {
            "joint" => Ok(ActionSpace::Joint),
            "tip" => Ok(ActionSpace::Tip),
            _ => Err(Error::BadArgument {
                what: "--action",
                value: s.to_owned(),
                reason: "expected joint or tip".into(),
            }),
        }
    }
}

/// How the `lerobot` export writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct LerobotOptions {
    /// Codebase version.
    pub version: Version,
    /// What `action` holds.
    pub action: ActionSpace,
    /// v3.0: start a new data file once one reaches this many MB (LeRobot's
    /// `data_files_size_in_mb`, default 100). Episodes never straddle two files.
    pub data_file_size_mb: u64,
}

impl Default for LerobotOptions {
    fn default() -> Self {
        LerobotOptions {
            version: Version::V30,
            action: ActionSpace::Joint,
            data_file_size_mb: DEFAULT_DATA_FILE_SIZE_MB,
        }
    }
}

/// LeRobot's `DEFAULT_DATA_FILE_SIZE_IN_MB`.
pub const DEFAULT_DATA_FILE_SIZE_MB: u64 = 100;
/// LeRobot's `DEFAULT_VIDEO_FILE_SIZE_IN_MB` (written into `info.json`; suture writes no video).
const DEFAULT_VIDEO_FILE_SIZE_MB: u64 = 200;
/// LeRobot's `DEFAULT_CHUNK_SIZE`: files (v3.0) or episodes (v2.1) per chunk folder.
pub const CHUNK_SIZE: u64 = 1000;
/// `data_path` of v3.0.
pub const V30_DATA_PATH: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
/// `data_path` of v2.1.
pub const V21_DATA_PATH: &str =
    "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet";

/// The per-frame columns every LeRobot dataset has besides its own features, in LeRobot's order.
pub const DEFAULT_FEATURES: [&str; 5] = [
    "timestamp",
    "frame_index",
    "episode_index",
    "index",
    "task_index",
];

/// Feature names the export writes (and the import looks for by default).
pub mod features {
    /// Joint positions and, when recorded, the jaw (`names`: the joint names, then `jaw`).
    pub const STATE: &str = "observation.state";
    /// The next frame's state (or tip pose and jaw with `--action tip`).
    pub const ACTION: &str = "action";
    /// Joint velocities.
    pub const VELOCITY: &str = "observation.velocity";
    /// Joint torques.
    pub const EFFORT: &str = "observation.effort";
    /// Tool-tip pose `x y z qx qy qz qw` (m, unit quaternion), the arm's base frame.
    pub const TIP_POSE: &str = "observation.tip_pose";
    /// Flange pose, same layout.
    pub const FLANGE_POSE: &str = "observation.flange_pose";
    /// Measured (F/T sensor) tip wrench `fx fy fz tx ty tz` (N, N m).
    pub const WRENCH: &str = "observation.wrench";
    /// Estimated tip wrench, same layout.
    pub const WRENCH_ESTIMATED: &str = "observation.wrench_estimated";
    /// The segment's numeric condition fields (`names`: the field names), constant per episode.
    pub const CONDITION: &str = "observation.condition";
}

/// Element names of a pose feature.
pub const POSE_NAMES: [&str; 7] = ["x", "y", "z", "qx", "qy", "qz", "qw"];
/// Element names of a wrench feature.
pub const WRENCH_NAMES: [&str; 6] = ["fx", "fy", "fz", "tx", "ty", "tz"];

/// Expands `chunk-{chunk_index:03d}/file-{file_index:03d}`-style templates (the only format
/// specs LeRobot uses are `:03d` and `:06d`).
pub(crate) fn format_path(template: &str, values: &[(&str, u64)]) -> String {
    let mut out = String::with_capacity(template.len() + 8);
    let mut rest = template;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let Some(close) = rest[open..].find('}') else {
            out.push_str(&rest[open..]);
            return out;
        };
        let spec = &rest[open + 1..open + close];
        let (name, fmt) = spec.split_once(':').unwrap_or((spec, ""));
        match values.iter().find(|(n, _)| *n == name) {
            Some((_, v)) => {
                let width: usize = fmt
                    .trim_start_matches('0')
                    .trim_end_matches('d')
                    .parse()
                    .unwrap_or(0);
                out.push_str(&format!("{v:0width$}"));
            }
            None => out.push_str(&rest[open..open + close + 1]),
        }
        rest = &rest[open + close + 1..];
    }
    out.push_str(rest);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn versions_parse_with_or_without_v() {
        assert_eq!(Version::parse("3.0").unwrap(), Version::V30);
        assert_eq!(Version::parse("v2.1").unwrap(), Version::V21);
        let e = Version::parse("2.0").unwrap_err();
        assert!(e.to_string().contains("'2.0'"), "{e}");
    }

    #[test]
    fn paths_format_like_python() {
        assert_eq!(
            format_path(V30_DATA_PATH, &[("chunk_index", 1), ("file_index", 23)]),
            "data/chunk-001/file-023.parquet"
        );
        assert_eq!(
            format_path(V21_DATA_PATH, &[("episode_chunk", 0), ("episode_index", 7)]),
            "data/chunk-000/episode_000007.parquet"
        );
    }
}
