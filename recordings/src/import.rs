//! `suture import lerobot`: a LeRobot dataset (v2.0, v2.1 or v3.0) into suture recordings, one
//! MCAP file per LeRobot episode, with primitive segment events, so that `suture export` and
//! `suture train` use it like any demonstration.
//!
//! - **Segments**: runs of equal `task_index` within an episode (default), the whole episode,
//!   or runs of equal values of any per-frame column (`segment_by`). Each run's task string (or
//!   column value) is mapped to a primitive through the map's `[primitives]` table, or used as
//!   the primitive's name; a value mapped to `""` makes no segment.
//! - **Joints**: each of the robot model's joints takes the element of `observation.state` with
//!   its name, or what the map's `[joints]` table gives (`"feature[i]"`, `"feature:name"`, a
//!   constant, or `{ source = "...", scale = k, offset = c }`). Every value must lie within the
//!   joint's limits. With `tip` mapped, no `[joints]` and the joints not all found by name, the
//!   recording holds tip trajectories only (joint positions NaN), for task-space models.
//! - **Other fields** (all optional): `jaw` (default: the state element named `jaw`), `dq`,
//!   `tau`, `tip`, `flange`, `wrench`, `wrench_estimated`, `condition` (defaults: the features
//!   suture's own export writes, [`crate::lerobot::features`]). Fields without a source are NaN.
//!
//! The map file (TOML):
//!
//! ```toml
//! arm = "primary"                 # which arm the data becomes (default: the episode's `arm`, else primary)
//! segment_by = "task"             # task | episode | a per-frame column
//! [primitives]
//! "insert the needle" = "insert"
//! [joints]
//! panda_joint1 = "observation.state[0]"
//! panda_joint2 = { source = "observation.state:psm_joint_2", scale = 1.0, offset = 0.0 }
//! wrist_roll = 0.0
//! [fields]
//! jaw = "observation.state:jaw"
//! tip = "observation.state[7:14]"
//! ```

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Serialize;

use crate::error::{Error, Result, io_err};
use crate::lerobot::{Dataset, EpisodeFrames, features};
use crate::schema::{Arm, Frame, Pose, PrimitiveEvent, PrimitiveEventKind};
use crate::writer::{Recorder, RecorderOptions, RecordingInfo};

/// Recording clock of imported episodes: each starts at this time (2030-03-17), so the same
/// dataset always imports to the same messages.
pub const IMPORT_EPOCH_NS: u64 = 1_900_000_000_000_000_000;
/// A timestamp within this of `frame_index / fps` is taken as exactly that (LeRobot's own
/// `tolerance_s`; float32 timestamps drift by microseconds over long episodes).
const TIMESTAMP_TOLERANCE_S: f64 = 1e-4;
/// Joint values may pass a limit by this much (float32 storage of a value at the limit).
const LIMIT_SLACK: f64 = 1e-6;

/// A joint of the robot model the data is imported for.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotJoint {
    /// Name (as in the URDF).
    pub name: String,
    /// Lower position limit, rad.
    pub lower: f64,
    /// Upper position limit, rad.
    pub upper: f64,
}

/// Which element(s) of a feature a source takes.
#[derive(Debug, Clone, PartialEq)]
pub enum Select {
    /// The whole vector.
    All,
    /// One element by index.
    Index(usize),
    /// Elements `a..b`.
    Range(usize, usize),
    /// One element by its name in the feature's `names`.
    Name(String),
}

/// Where one suture field comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum Source {
    /// A constant.
    Const(f64),
    /// Elements of a feature, then `value * scale + offset`.
    Take {
        /// Feature name.
        feature: String,
        /// Which elements.
        select: Select,
        /// Multiplier.
        scale: f64,
        /// Added after scaling.
        offset: f64,
    },
}

impl Source {
    /// Parses `feature`, `feature[i]`, `feature[a:b]` or `feature:name`.
    ///
    /// # Errors
    /// [`Error::BadArgument`].
    pub fn parse(s: &str) -> Result<Source> {
        let bad = |reason: &str| Error::BadArgument {
            what: "map source",
            value: s.to_owned(),
            reason: reason.to_owned(),
        };
        let s = s.trim();
        if s.is_empty() {
            return Err(bad("empty"));
        }
        let (feature, select) = if let Some(open) = s.find('[') {
            let inner = s[open + 1..]
                .strip_suffix(']')
                .ok_or_else(|| bad("expected feature[i] or feature[a:b]"))?;
            let num = |x: &str| x.trim().parse::<usize>().map_err(|_| bad("not an index"));
            let select = match inner.split_once(':') {
                Some((a, b)) => {
                    let (a, b) = (num(a)?, num(b)?);
                    if b <= a {
                        return Err(bad("a range needs a < b"));
                    }
                    Select::Range(a, b)
                }
                None => Select::Index(num(inner)?),
            };
            (&s[..open], select)
        } else if let Some((f, name)) = s.split_once(':') {
            (f, Select::Name(name.to_owned()))
        } else {
            (s, Select::All)
        };
        Ok(Source::Take {
            feature: feature.trim().to_owned(),
            select,
            scale: 1.0,
            offset: 0.0,
        })
    }

    fn from_toml(v: &toml::Value, origin: &str, key: &str) -> Result<Source> {
        let bad = |reason: String| Error::BadArgument {
            what: "map file",
            value: origin.to_owned(),
            reason: format!("{key}: {reason}"),
        };
        match v {
            toml::Value::String(s) => Source::parse(s),
            toml::Value::Float(x) => Ok(Source::Const(*x)),
            toml::Value::Integer(i) => Ok(Source::Const(*i as f64)),
            toml::Value::Table(t) => {
                let src = t
                    .get("source")
                    .and_then(toml::Value::as_str)
                    .ok_or_else(|| bad("a table needs source = \"feature[...]\"".into()))?;
                let num = |k: &str, default: f64| -> Result<f64> {
                    match t.get(k) {
                        None => Ok(default),
                        Some(toml::Value::Float(x)) => Ok(*x),
                        Some(toml::Value::Integer(i)) => Ok(*i as f64),
                        Some(_) => Err(bad(format!("{k} must be a number"))),
                    }
                };
                for k in t.keys() {
                    if !matches!(k.as_str(), "source" | "scale" | "offset") {
                        return Err(bad(format!("unknown key {k} (source, scale, offset)")));
                    }
                }
                match Source::parse(src)? {
                    Source::Take {
                        feature, select, ..
                    } => Ok(Source::Take {
                        feature,
                        select,
                        scale: num("scale", 1.0)?,
                        offset: num("offset", 0.0)?,
                    }),
                    c @ Source::Const(_) => Ok(c),
                }
            }
            _ => Err(bad(
                "expected \"feature[...]\", a number or { source, scale, offset }".into(),
            )),
        }
    }
}

/// How segments are found.
#[derive(Debug, Clone, Default, PartialEq)]
pub enum SegmentBy {
    /// Runs of equal `task_index` (the default).
    #[default]
    Task,
    /// One segment per episode (its first task).
    Episode,
    /// Runs of equal values of this per-frame column.
    Column(String),
}

/// A field besides the joint positions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Field {
    /// Jaw angle (1).
    Jaw,
    /// Joint velocities (n, robot joint order).
    Dq,
    /// Joint torques (n).
    Tau,
    /// Tip pose (7: x y z qx qy qz qw).
    Tip,
    /// Flange pose (7).
    Flange,
    /// Sensor wrench (6).
    Wrench,
    /// Estimated wrench (6).
    WrenchEstimated,
    /// Condition fields (any width; names from the feature).
    Condition,
}

impl Field {
    fn parse(s: &str) -> Option<Field> {
        Some(match s {
            "jaw" => Field::Jaw,
            "dq" => Field::Dq,
            "tau" => Field::Tau,
            "tip" => Field::Tip,
            "flange" => Field::Flange,
            "wrench" => Field::Wrench,
            "wrench_estimated" => Field::WrenchEstimated,
            "condition" => Field::Condition,
            _ => return None,
        })
    }

    /// Default feature (what suture's export writes).
    fn default_feature(self) -> Option<&'static str> {
        Some(match self {
            Field::Jaw => return None,
            Field::Dq => features::VELOCITY,
            Field::Tau => features::EFFORT,
            Field::Tip => features::TIP_POSE,
            Field::Flange => features::FLANGE_POSE,
            Field::Wrench => features::WRENCH,
            Field::WrenchEstimated => features::WRENCH_ESTIMATED,
            Field::Condition => features::CONDITION,
        })
    }
}

/// The map file: arm, segmentation, primitive names, joint and field sources.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ImportMap {
    /// The arm the data becomes (default: each episode's `arm` column, else primary).
    pub arm: Option<Arm>,
    /// How segments are found.
    pub segment_by: SegmentBy,
    /// Task string (or column value) -> primitive name (`""`: no segment).
    pub primitives: BTreeMap<String, String>,
    /// Robot joint name -> source.
    pub joints: BTreeMap<String, Source>,
    /// Other fields.
    pub fields: BTreeMap<Field, Source>,
}

impl ImportMap {
    /// Parses a TOML map file (see the module docs).
    ///
    /// # Errors
    /// [`Error::BadArgument`] naming the key at fault.
    pub fn parse_toml(text: &str, origin: &str) -> Result<ImportMap> {
        let bad = |reason: String| Error::BadArgument {
            what: "map file",
            value: origin.to_owned(),
            reason,
        };
        let table: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| bad(e.to_string()))?;
        let mut map = ImportMap::default();
        for (k, v) in &table {
            match (k.as_str(), v) {
                ("arm", toml::Value::String(a)) => {
                    map.arm =
                        Some(Arm::parse(a).ok_or_else(|| {
                            bad(format!("arm '{a}' is not primary or secondary"))
                        })?);
                }
                ("segment_by", toml::Value::String(s)) => {
                    map.segment_by = match s.as_str() {
                        "task" => SegmentBy::Task,
                        "episode" => SegmentBy::Episode,
                        c => SegmentBy::Column(c.to_owned()),
                    };
                }
                ("primitives", toml::Value::Table(t)) => {
                    for (task, p) in t {
                        let p = p
                            .as_str()
                            .ok_or_else(|| bad(format!("primitives.{task:?} must be a string")))?;
                        map.primitives.insert(task.clone(), p.to_owned());
                    }
                }
                ("joints", toml::Value::Table(t)) => {
                    for (j, s) in t {
                        map.joints.insert(
                            j.clone(),
                            Source::from_toml(s, origin, &format!("joints.{j}"))?,
                        );
                    }
                }
                ("fields", toml::Value::Table(t)) => {
                    for (f, s) in t {
                        let field = Field::parse(f).ok_or_else(|| {
                            bad(format!(
                                "fields.{f}: not one of jaw, dq, tau, tip, flange, wrench, wrench_estimated, condition"
                            ))
                        })?;
                        map.fields
                            .insert(field, Source::from_toml(s, origin, &format!("fields.{f}"))?);
                    }
                }
                (k, _) => {
                    return Err(bad(format!(
                        "unknown or mistyped key {k} (arm, segment_by, [primitives], [joints], [fields])"
                    )));
                }
            }
        }
        Ok(map)
    }
}

/// Everything an import needs.
#[derive(Debug, Clone)]
pub struct ImportOptions {
    /// The LeRobot dataset folder.
    pub dataset: PathBuf,
    /// Output folder for the recordings (created).
    pub out_dir: PathBuf,
    /// The map (default: by name).
    pub map: ImportMap,
    /// Robot model name, written into each recording (`panda-wrist`).
    pub robot_model: String,
    /// The robot model's joints, in order, with limits.
    pub joints: Vec<RobotJoint>,
    /// The robot's URDF, attached to each recording.
    pub urdf: Option<String>,
    /// Written into each recording.
    pub software_version: String,
}

/// One segment written.
#[derive(Debug, Clone, Serialize)]
pub struct ImportedSegment {
    /// Primitive name.
    pub primitive: String,
    /// The task string or column value it came from.
    pub label: String,
    /// First frame.
    pub start_frame: usize,
    /// One past the last frame.
    pub end_frame: usize,
}

/// One recording written.
#[derive(Debug, Clone, Serialize)]
pub struct ImportedEpisode {
    /// LeRobot `episode_index`.
    pub episode_index: u64,
    /// The MCAP file.
    pub file: PathBuf,
    /// Frames.
    pub frames: usize,
    /// Arm.
    pub arm: String,
    /// Segments (primitive events).
    pub segments: Vec<ImportedSegment>,
}

/// What an import did.
#[derive(Debug, Clone, Serialize)]
pub struct ImportReport {
    /// The dataset's `codebase_version`.
    pub codebase_version: String,
    /// Its frame rate.
    pub fps: f64,
    /// Recordings written.
    pub episodes: Vec<ImportedEpisode>,
    /// Frames written.
    pub frames: u64,
    /// Where each suture field came from (`q`, `jaw`, `tip`, ...), as text.
    pub sources: BTreeMap<String, String>,
    /// Features of the dataset nothing was taken from.
    pub unused_features: Vec<String>,
    /// Whether joint positions are NaN (tip trajectories only).
    pub tip_only: bool,
}

/// A resolved scalar source: a constant or element `elem` of requested feature `col`.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Pick {
    Const(f64),
    Elem {
        col: usize,
        elem: usize,
        scale: f64,
        offset: f64,
    },
}

impl Pick {
    fn get(self, cols: &[Vec<f64>], widths: &[usize], row: usize) -> f64 {
        match self {
            Pick::Const(c) => c,
            Pick::Elem {
                col,
                elem,
                scale,
                offset,
            } => cols[col][row * widths[col] + elem] * scale + offset,
        }
    }
}

/// The resolved plan: which features to read and where every value comes from.
struct Plan {
    numeric: Vec<String>,
    widths: Vec<usize>,
    q: Vec<Pick>,
    fields: BTreeMap<Field, Vec<Pick>>,
    cond_names: Vec<String>,
    sources: BTreeMap<String, String>,
}

impl Plan {
    fn col(&mut self, ds: &Dataset, feature: &str) -> Result<usize> {
        if let Some(i) = self.numeric.iter().position(|f| f == feature) {
            return Ok(i);
        }
        let f = ds.feature(feature)?;
        if !f.is_numeric() {
            return Err(Error::JointMap {
                joint: feature.to_owned(),
                reason: format!("feature {feature} is {} and has no numbers", f.dtype),
            });
        }
        self.numeric.push(feature.to_owned());
        self.widths.push(f.width());
        Ok(self.numeric.len() - 1)
    }

    /// The picks of `src`, which must give `want` values (None: any number).
    fn resolve(
        &mut self,
        ds: &Dataset,
        src: &Source,
        want: Option<usize>,
        what: &str,
    ) -> Result<Vec<Pick>> {
        let (feature, select, scale, offset) = match src {
            Source::Const(c) => return Ok(vec![Pick::Const(*c); want.unwrap_or(1)]),
            Source::Take {
                feature,
                select,
                scale,
                offset,
            } => (feature, select, *scale, *offset),
        };
        let col = self.col(ds, feature)?;
        let width = self.widths[col];
        let f = ds.feature(feature)?;
        let err = |reason: String| Error::JointMap {
            joint: what.to_owned(),
            reason,
        };
        let elems: Vec<usize> = match select {
            Select::All => (0..width).collect(),
            Select::Index(i) if *i < width => vec![*i],
            Select::Range(a, b) if *b <= width => (*a..*b).collect(),
            Select::Index(_) | Select::Range(..) => {
                return Err(err(format!(
                    "{feature} has {width} values, so {} is out of range",
                    describe(src)
                )));
            }
            Select::Name(n) => match f.names.iter().position(|x| x == n) {
                Some(i) => vec![i],
                None => {
                    return Err(err(format!(
                        "{feature} has no element named '{n}' (its names: {})",
                        if f.names.is_empty() {
                            "none given".to_owned()
                        } else {
                            f.names.join(", ")
                        }
                    )));
                }
            },
        };
        if let Some(w) = want
            && elems.len() != w
        {
            return Err(err(format!(
                "{} gives {} values, {what} needs {w}",
                describe(src),
                elems.len()
            )));
        }
        self.sources.insert(what.to_owned(), describe(src));
        Ok(elems
            .into_iter()
            .map(|elem| Pick::Elem {
                col,
                elem,
                scale,
                offset,
            })
            .collect())
    }
}

fn describe(src: &Source) -> String {
    match src {
        Source::Const(c) => format!("{c}"),
        Source::Take {
            feature,
            select,
            scale,
            offset,
        } => {
            let mut s = match select {
                Select::All => feature.clone(),
                Select::Index(i) => format!("{feature}[{i}]"),
                Select::Range(a, b) => format!("{feature}[{a}:{b}]"),
                Select::Name(n) => format!("{feature}:{n}"),
            };
            if *scale != 1.0 || *offset != 0.0 {
                s.push_str(&format!(" * {scale} + {offset}"));
            }
            s
        }
    }
}

fn resolve_plan(ds: &Dataset, opts: &ImportOptions) -> Result<(Plan, bool)> {
    let map = &opts.map;
    let robot_names: Vec<&str> = opts.joints.iter().map(|j| j.name.as_str()).collect();
    let no_joint = |name: &str| Error::JointMap {
        joint: name.to_owned(),
        reason: format!(
            "the robot model '{}' has no joint of that name (its joints: {})",
            opts.robot_model,
            robot_names.join(", ")
        ),
    };
    for j in map.joints.keys() {
        if !robot_names.contains(&j.as_str()) {
            return Err(no_joint(j));
        }
    }
    let mut plan = Plan {
        numeric: Vec::new(),
        widths: Vec::new(),
        q: Vec::new(),
        fields: BTreeMap::new(),
        cond_names: Vec::new(),
        sources: BTreeMap::new(),
    };
    let state = ds.features.iter().find(|f| f.name == features::STATE);
    let state_names: Vec<String> = state.map(|f| f.names.clone()).unwrap_or_default();
    let tip_mapped = map.fields.contains_key(&Field::Tip);
    let mut unresolved = Vec::new();
    let mut q_by_state_name = Vec::new();
    for j in &opts.joints {
        let src = match map.joints.get(&j.name) {
            Some(s) => Some(s.clone()),
            None if state_names.contains(&j.name) => Some(Source::Take {
                feature: features::STATE.to_owned(),
                select: Select::Name(j.name.clone()),
                scale: 1.0,
                offset: 0.0,
            }),
            None => None,
        };
        match src {
            Some(s) => {
                let p = plan.resolve(ds, &s, Some(1), &j.name)?;
                plan.q.push(p[0]);
                q_by_state_name.push(j.name.clone());
            }
            None => unresolved.push(j.name.clone()),
        }
    }
    // Tip trajectories of another robot: the map gives the tip and no joints, and the robot's
    // joints are not all in the state (some shared names, such as an instrument's, do not count).
    let tip_only = !unresolved.is_empty() && tip_mapped && map.joints.is_empty();
    if tip_only {
        plan.q = vec![Pick::Const(f64::NAN); opts.joints.len()];
        plan.sources
            .insert("q".into(), "none (tip trajectories only)".into());
    } else if !unresolved.is_empty() {
        let state_desc = match state {
            None => format!("the dataset has no {}", features::STATE),
            Some(f) if f.names.is_empty() => {
                format!("{} has {} unnamed values", features::STATE, f.width())
            }
            Some(f) => format!("{}'s names are {}", features::STATE, f.names.join(", ")),
        };
        return Err(Error::JointMap {
            joint: unresolved.join(", "),
            reason: format!(
                "no source for these joints of the robot model '{}' ({state_desc}); map them in the map file's [joints] table (\"feature[i]\", \"feature:name\" or a constant), or map only fields.tip for tip trajectories",
                opts.robot_model
            ),
        });
    }
    let n = opts.joints.len();
    for field in [
        Field::Jaw,
        Field::Dq,
        Field::Tau,
        Field::Tip,
        Field::Flange,
        Field::Wrench,
        Field::WrenchEstimated,
        Field::Condition,
    ] {
        let want = match field {
            Field::Jaw => Some(1),
            Field::Dq | Field::Tau => Some(n),
            Field::Tip | Field::Flange => Some(7),
            Field::Wrench | Field::WrenchEstimated => Some(6),
            Field::Condition => None,
        };
        let label = serde_json::to_value(field)
            .ok()
            .and_then(|v| v.as_str().map(str::to_owned))
            .unwrap_or_default();
        let picks = if let Some(src) = map.fields.get(&field) {
            plan.resolve(ds, src, want, &label)?
        } else if field == Field::Jaw {
            if state_names.iter().any(|n| n == "jaw") {
                plan.resolve(ds, &Source::parse("observation.state:jaw")?, want, &label)?
            } else {
                continue;
            }
        } else if let Some(feature) = field.default_feature()
            && let Some(f) = ds.features.iter().find(|f| f.name == feature)
        {
            if matches!(field, Field::Dq | Field::Tau) {
                // By joint name, as q; skipped unless every joint is there.
                if tip_only || !opts.joints.iter().all(|j| f.names.contains(&j.name)) {
                    continue;
                }
                let mut v = Vec::new();
                for j in &opts.joints {
                    let src = Source::Take {
                        feature: feature.to_owned(),
                        select: Select::Name(j.name.clone()),
                        scale: 1.0,
                        offset: 0.0,
                    };
                    v.extend(plan.resolve(ds, &src, Some(1), &label)?);
                }
                plan.sources
                    .insert(label.clone(), format!("{feature} (by joint name)"));
                v
            } else if want.is_none_or(|w| w == f.width()) {
                plan.resolve(ds, &Source::parse(feature)?, want, &label)?
            } else {
                continue;
            }
        } else {
            continue;
        };
        if field == Field::Condition {
            let f = match map.fields.get(&field) {
                Some(Source::Take { feature, .. }) => ds.feature(feature)?,
                _ => ds.feature(features::CONDITION)?,
            };
            plan.cond_names = (0..picks.len())
                .map(|i| {
                    let elem = match picks[i] {
                        Pick::Elem { elem, .. } => elem,
                        Pick::Const(_) => i,
                    };
                    f.names
                        .get(elem)
                        .cloned()
                        .unwrap_or_else(|| format!("c{elem}"))
                })
                .collect();
        }
        plan.fields.insert(field, picks);
    }
    if !tip_only {
        plan.sources.insert(
            "q".into(),
            if q_by_state_name.len() == n && map.joints.is_empty() {
                format!("{} (by joint name)", features::STATE)
            } else {
                "the map's [joints]".into()
            },
        );
    }
    Ok((plan, tip_only))
}

/// Imports a LeRobot dataset as recordings.
///
/// # Errors
/// [`Error::LerobotVersion`] for an unsupported codebase version, [`Error::MissingFeature`] for
/// a feature the map names that the dataset lacks, [`Error::JointMap`] when the joints cannot
/// all be found or a value leaves the robot's joint limits, [`Error::BadDataset`] /
/// [`Error::Parquet`] for a dataset that does not read, [`Error::Io`] / [`Error::McapWrite`]
/// writing.
pub fn import_lerobot(
    opts: &ImportOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<ImportReport> {
    let ds = Dataset::open(&opts.dataset)?;
    let (mut plan, tip_only) = resolve_plan(&ds, opts)?;
    let label_col = match &opts.map.segment_by {
        SegmentBy::Column(c) => {
            ds.feature(c)?;
            Some(c.clone())
        }
        _ => None,
    };
    let numeric: Vec<&str> = plan.numeric.iter().map(String::as_str).collect();
    let used: Vec<String> = plan.numeric.clone();
    std::fs::create_dir_all(&opts.out_dir).map_err(io_err(&opts.out_dir))?;
    let mut report = ImportReport {
        codebase_version: ds.version.clone(),
        fps: ds.fps,
        episodes: Vec::new(),
        frames: 0,
        sources: std::mem::take(&mut plan.sources),
        unused_features: ds
            .features
            .iter()
            .filter(|f| {
                !used.contains(&f.name)
                    && !crate::lerobot::DEFAULT_FEATURES.contains(&f.name.as_str())
                    && label_col.as_deref() != Some(f.name.as_str())
            })
            .map(|f| f.name.clone())
            .collect(),
        tip_only,
    };
    let total = ds.episodes.len();
    let mut written = 0usize;
    ds.read_episodes(&numeric, label_col.as_deref(), &mut |frames| {
        let ep = write_episode(&ds, opts, &plan, &frames)?;
        report.frames += ep.frames as u64;
        report.episodes.push(ep);
        written += 1;
        progress(written, total);
        Ok(())
    })?;
    Ok(report)
}

/// Labels per frame and the runs they make: (label, start, end).
fn segments(
    ds: &Dataset,
    opts: &ImportOptions,
    ep: &EpisodeFrames,
) -> Result<Vec<(String, usize, usize)>> {
    let task_of = |ti: i64| -> Result<String> {
        ds.tasks.get(&ti).cloned().ok_or_else(|| Error::BadDataset {
            path: ds.root.clone(),
            reason: format!(
                "episode {} has task_index {ti}, which the task table does not hold",
                ep.episode_index
            ),
        })
    };
    let labels: Vec<String> = match &opts.map.segment_by {
        SegmentBy::Task => ep
            .task_index
            .iter()
            .map(|&t| task_of(t))
            .collect::<Result<_>>()?,
        SegmentBy::Episode => {
            let meta = ds.episodes.iter().find(|e| e.index == ep.episode_index);
            let first = match meta.and_then(|m| m.tasks.first()) {
                Some(t) => t.clone(),
                None => task_of(ep.task_index.first().copied().unwrap_or(0))?,
            };
            vec![first; ep.len()]
        }
        SegmentBy::Column(_) => ep.labels.clone(),
    };
    let mut runs: Vec<(String, usize, usize)> = Vec::new();
    for (i, l) in labels.into_iter().enumerate() {
        match runs.last_mut() {
            Some((last, _, end)) if *last == l => *end = i + 1,
            _ => runs.push((l, i, i + 1)),
        }
    }
    Ok(runs)
}

fn write_episode(
    ds: &Dataset,
    opts: &ImportOptions,
    plan: &Plan,
    ep: &EpisodeFrames,
) -> Result<ImportedEpisode> {
    let meta = ds.episodes.iter().find(|e| e.index == ep.episode_index);
    let arm = opts
        .map
        .arm
        .or_else(|| meta.and_then(|m| m.arm.as_deref()).and_then(Arm::parse))
        .unwrap_or(Arm::Primary);
    let stitch = meta
        .and_then(|m| m.stitch_index)
        .and_then(|s| i32::try_from(s).ok())
        .unwrap_or(-1);
    let t = ep.len();
    let times: Vec<u64> = (0..t)
        .map(|i| {
            let nominal = ep.frame_index[i] as f64 / ds.fps;
            let ts = ep.timestamp[i];
            let s = if (ts - nominal).abs() <= TIMESTAMP_TOLERANCE_S || !ts.is_finite() {
                nominal
            } else {
                ts
            };
            IMPORT_EPOCH_NS.saturating_add((s.max(0.0) * 1e9).round() as u64)
        })
        .collect();
    let dt_ns = (1e9 / ds.fps).round() as u64;
    // Check the joint limits first: nothing is written for an episode that does not fit.
    let cols = &ep.values;
    let widths = &plan.widths;
    for (j, (joint, pick)) in opts.joints.iter().zip(&plan.q).enumerate() {
        if matches!(pick, Pick::Const(c) if c.is_nan()) {
            continue;
        }
        for i in 0..t {
            let v = pick.get(cols, widths, i);
            if !(v >= joint.lower - LIMIT_SLACK && v <= joint.upper + LIMIT_SLACK) {
                return Err(Error::JointMap {
                    joint: joint.name.clone(),
                    reason: format!(
                        "value {v} (episode {}, frame {i}; joint {j} of the robot model '{}') is outside its limits [{}, {}]: check the map (index, scale, offset) or the robot model",
                        ep.episode_index, opts.robot_model, joint.lower, joint.upper
                    ),
                });
            }
        }
    }
    let runs = segments(ds, opts, ep)?;
    let path = opts
        .out_dir
        .join(format!("episode_{:06}.mcap", ep.episode_index));
    let mut rec = Recorder::create(&path, RecorderOptions::default())?;
    let mut extra = BTreeMap::new();
    extra.insert("imported_from".into(), opts.dataset.display().to_string());
    extra.insert("lerobot_codebase_version".into(), ds.version.clone());
    extra.insert("lerobot_episode_index".into(), ep.episode_index.to_string());
    extra.insert("lerobot_fps".into(), ds.fps.to_string());
    if let Some(rt) = &ds.robot_type {
        extra.insert("lerobot_robot_type".into(), rt.clone());
    }
    let info = RecordingInfo {
        robot_model: opts.robot_model.clone(),
        ik_mode: "imported".into(),
        gains: BTreeMap::new(),
        software_version: opts.software_version.clone(),
        plan_json: None,
        urdf: opts.urdf.clone(),
        // Imported episodes carry no /tf, so no cell description to go with it.
        robot_description: None,
        extra,
    };
    let t0 = times.first().copied().unwrap_or(IMPORT_EPOCH_NS);
    rec.write_info(&info, t0)?;
    let n = opts.joints.len();
    let names: Vec<String> = opts.joints.iter().map(|j| j.name.clone()).collect();
    let field = |f: Field, i: usize, k: usize| -> f64 {
        plan.fields
            .get(&f)
            .and_then(|p| p.get(k))
            .map_or(f64::NAN, |p| p.get(cols, widths, i))
    };
    let mut segs = Vec::new();
    let event = |t_ns: u64, primitive: &str, kind, condition_json: String| PrimitiveEvent {
        t_ns,
        primitive: primitive.to_owned(),
        arm,
        kind,
        stitch_index: stitch,
        condition_json,
    };
    let primitive_of = |label: &str| -> String {
        opts.map
            .primitives
            .get(label)
            .cloned()
            .unwrap_or_else(|| label.to_owned())
    };
    let (mut q, mut dq, mut tau) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    let mut run = 0usize;
    for (i, &t_ns) in times.iter().enumerate() {
        // End the previous segment and start the next at this frame's time.
        if run < runs.len() && runs[run].1 == i {
            if run > 0 {
                let p = primitive_of(&runs[run - 1].0);
                if !p.is_empty() {
                    rec.write_primitive_event(&event(
                        t_ns,
                        &p,
                        PrimitiveEventKind::End,
                        String::new(),
                    ))?;
                }
            }
            let (label, start, end) = &runs[run];
            let p = primitive_of(label);
            if !p.is_empty() {
                let mut cond = serde_json::Map::new();
                for (k, name) in plan.cond_names.iter().enumerate() {
                    let v = field(Field::Condition, i, k);
                    if let Some(num) = serde_json::Number::from_f64(v) {
                        cond.insert(name.clone(), serde_json::Value::Number(num));
                    }
                }
                rec.write_primitive_event(&event(
                    t_ns,
                    &p,
                    PrimitiveEventKind::Start,
                    serde_json::Value::Object(cond).to_string(),
                ))?;
                segs.push(ImportedSegment {
                    primitive: p,
                    label: label.clone(),
                    start_frame: *start,
                    end_frame: *end,
                });
            }
            run += 1;
        }
        for j in 0..n {
            q[j] = plan.q[j].get(cols, widths, i);
            dq[j] = field(Field::Dq, i, j);
            tau[j] = field(Field::Tau, i, j);
        }
        let pose = |f: Field| Pose {
            position: [field(f, i, 0), field(f, i, 1), field(f, i, 2)],
            orientation: [
                field(f, i, 3),
                field(f, i, 4),
                field(f, i, 5),
                field(f, i, 6),
            ],
        };
        let wrench = |f: Field| std::array::from_fn(|k| field(f, i, k));
        rec.write_frame(&Frame {
            arm,
            t_ns,
            joint_names: &names,
            q: &q,
            dq: &dq,
            tau: &tau,
            flange: pose(Field::Flange),
            tip: pose(Field::Tip),
            wrench_estimated: wrench(Field::WrenchEstimated),
            wrench_sensor: wrench(Field::Wrench),
            jaw: field(Field::Jaw, i, 0),
            tool_motors: &[],
        })?;
    }
    if let Some((label, _, _)) = runs.last() {
        let p = primitive_of(label);
        if !p.is_empty() {
            let end = times
                .last()
                .copied()
                .unwrap_or(t0)
                .saturating_add(dt_ns.max(1));
            rec.write_primitive_event(&event(end, &p, PrimitiveEventKind::End, String::new()))?;
        }
    }
    rec.finish()?;
    Ok(ImportedEpisode {
        episode_index: ep.episode_index,
        file: path,
        frames: t,
        arm: arm.as_str().to_owned(),
        segments: segs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sources_parse() {
        let take = |f: &str, select| Source::Take {
            feature: f.into(),
            select,
            scale: 1.0,
            offset: 0.0,
        };
        assert_eq!(
            Source::parse("observation.state[3]").unwrap(),
            take("observation.state", Select::Index(3))
        );
        assert_eq!(
            Source::parse("observation.state[7:14]").unwrap(),
            take("observation.state", Select::Range(7, 14))
        );
        assert_eq!(
            Source::parse("observation.state:jaw").unwrap(),
            take("observation.state", Select::Name("jaw".into()))
        );
        assert_eq!(
            Source::parse("observation.tip_pose").unwrap(),
            take("observation.tip_pose", Select::All)
        );
        assert!(Source::parse("a[3").is_err());
        assert!(Source::parse("a[4:2]").is_err());
    }

    #[test]
    fn map_files_parse_and_reject_unknown_keys() {
        let m = ImportMap::parse_toml(
            r#"
arm = "secondary"
segment_by = "annotation.phase"
[primitives]
"1" = "insert"
[joints]
j1 = { source = "observation.state[0]", scale = 2.0, offset = 0.5 }
j2 = 0.25
[fields]
tip = "observation.state[2:9]"
"#,
            "m.toml",
        )
        .unwrap();
        assert_eq!(m.arm, Some(Arm::Secondary));
        assert_eq!(m.segment_by, SegmentBy::Column("annotation.phase".into()));
        assert_eq!(m.primitives["1"], "insert");
        assert_eq!(m.joints["j2"], Source::Const(0.25));
        assert!(
            matches!(m.joints["j1"], Source::Take { scale, offset, .. } if scale == 2.0 && offset == 0.5)
        );
        assert!(m.fields.contains_key(&Field::Tip));
        let e = ImportMap::parse_toml("[fields]\nspeed = \"x\"", "m.toml").unwrap_err();
        assert!(e.to_string().contains("fields.speed"), "{e}");
        let e = ImportMap::parse_toml("joint = 1", "m.toml").unwrap_err();
        assert!(
            e.to_string().contains("unknown or mistyped key joint"),
            "{e}"
        );
    }
}
