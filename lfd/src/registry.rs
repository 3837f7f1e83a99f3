//! The model registry: `models/<primitive>/<arm>/` folders, validated on load, hot-reloaded.
//!
//! Each folder holds `model.json` and the model file it names. Loading validates the manifest
//! schema, that the folder names match the manifest's primitive and arm, and runs a canary
//! forward pass (the condition at its training mean, [`CANARY_STEPS`] uniform times): the output
//! must have the manifest's shape, be finite, and stay within the joint limits given to the
//! registry. A bad model becomes a per-model error ([`ModelStatus::error`], and
//! [`Registry::get`] returns [`Error::Unavailable`]) while the other models keep working.
//! [`Registry::refresh`] reloads folders whose files changed (modification time or size), picks
//! up new folders and drops removed ones; [`Registry::watch`] calls it periodically on a named
//! thread.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, RwLock, Weak};
use std::time::{Duration, SystemTime};

use crate::{Backend, Dmp, Error, Manifest, ProMp, Result, TrajectoryModel};

/// Time steps of the canary forward pass.
pub const CANARY_STEPS: usize = 64;

/// Joint position limits the canary trajectory must respect (radians).
#[derive(Debug, Clone, PartialEq)]
pub struct Limits {
    /// Lower limit per joint.
    pub lower: Vec<f64>,
    /// Upper limit per joint.
    pub upper: Vec<f64>,
}

impl Limits {
    /// The position limits of a kinematic model.
    pub fn of_robot(robot: &suture_kinematics::Robot) -> Self {
        Limits {
            lower: robot.limits().iter().map(|l| l.lower).collect(),
            upper: robot.limits().iter().map(|l| l.upper).collect(),
        }
    }
}

/// Loads the model in `dir` (`model.json` + its file), without the canary check.
///
/// # Errors
/// Manifest errors, [`Error::Model`], [`Error::TorchNotCompiled`] for a TorchScript model in a
/// build without the `torch` feature, libtorch errors.
pub fn load_model(dir: &Path) -> Result<Arc<dyn TrajectoryModel>> {
    let manifest = Manifest::load(&dir.join("model.json"))?;
    let file = dir.join(&manifest.file);
    if !file.is_file() {
        return Err(Error::Model {
            path: file,
            reason: "model file not found".into(),
        });
    }
    Ok(match manifest.backend {
        Backend::Promp => Arc::new(ProMp::load(dir, manifest)?),
        Backend::Dmp => Arc::new(Dmp::load(dir, manifest)?),
        #[cfg(feature = "torch")]
        Backend::Torchscript => Arc::new(crate::torch::TorchScriptModel::load(dir, manifest)?),
        #[cfg(not(feature = "torch"))]
        Backend::Torchscript => return Err(Error::TorchNotCompiled { path: file }),
    })
}

/// Loads `dir` and runs the canary check against `limits` (skipped when `None` or when the
/// limits have another number of joints than the model).
///
/// # Errors
/// As [`load_model`] and [`canary`].
pub fn load_validated(dir: &Path, limits: Option<&Limits>) -> Result<Arc<dyn TrajectoryModel>> {
    let model = load_model(dir)?;
    canary(model.as_ref(), limits)?;
    Ok(model)
}

/// The canary forward pass: the condition at its training mean, [`CANARY_STEPS`] uniform
/// times; checks shape (done by the backend), finite output, non-negative std and limits.
///
/// # Errors
/// [`Error::NonFinite`], [`Error::OutsideLimits`] or the backend's error.
pub fn canary(model: &dyn TrajectoryModel, limits: Option<&Limits>) -> Result<()> {
    let m = model.manifest();
    let traj = model.generate(&m.normalization.condition_mean, CANARY_STEPS)?;
    if let Some(i) = traj.q.iter().position(|x| !x.is_finite()) {
        return Err(Error::NonFinite {
            what: "q",
            index: i,
        });
    }
    if let Some(std) = &traj.std
        && let Some(i) = std.iter().position(|x| !x.is_finite() || *x < 0.0)
    {
        return Err(Error::NonFinite {
            what: "std",
            index: i,
        });
    }
    // A task-space model's channels are a tip pose, not joints: each row must name a pose
    // (the joint limits are checked after the IK, at run time).
    if m.space == crate::Space::Task {
        for row in traj.q.chunks_exact(m.dof) {
            crate::task::features_to_pose(row)?;
        }
        return Ok(());
    }
    if let Some(l) = limits
        && l.lower.len() == m.dof
    {
        const TOL: f64 = 1e-6;
        for row in traj.q.chunks_exact(m.dof) {
            for (joint, ((&value, &lower), &upper)) in
                row.iter().zip(&l.lower).zip(&l.upper).enumerate()
            {
                if value < lower - TOL || value > upper + TOL {
                    return Err(Error::OutsideLimits {
                        joint,
                        value,
                        lower,
                        upper,
                    });
                }
            }
        }
    }
    Ok(())
}

/// One registry entry as reported by [`Registry::status`].
#[derive(Debug, Clone, PartialEq)]
pub struct ModelStatus {
    /// Primitive (folder name).
    pub primitive: String,
    /// Arm (folder name).
    pub arm: String,
    /// The folder.
    pub dir: PathBuf,
    /// Backend, when the manifest could be read.
    pub backend: Option<Backend>,
    /// Why the model is unavailable, if it is.
    pub error: Option<String>,
}

/// What a [`Registry::refresh`] changed.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RefreshReport {
    /// `(primitive, arm)` loaded successfully (new or changed).
    pub loaded: Vec<(String, String)>,
    /// `(primitive, arm, error)` that failed to load.
    pub failed: Vec<(String, String, String)>,
    /// `(primitive, arm)` whose folder disappeared.
    pub removed: Vec<(String, String)>,
}

type Stamp = Vec<(PathBuf, Option<SystemTime>, u64)>;

#[derive(Debug)]
struct Entry {
    dir: PathBuf,
    stamp: Stamp,
    backend: Option<Backend>,
    model: std::result::Result<Arc<dyn TrajectoryModel>, String>,
}

/// Models by `(primitive, arm)` under one root folder. Shared behind an `Arc`; reads take a
/// short read lock and hand out `Arc<dyn TrajectoryModel>`.
#[derive(Debug)]
pub struct Registry {
    root: PathBuf,
    limits: Option<Limits>,
    entries: RwLock<BTreeMap<(String, String), Entry>>,
}

fn stamp_of(dir: &Path) -> Stamp {
    let mut files = vec![dir.join("model.json")];
    if let Ok(text) = std::fs::read_to_string(&files[0])
        && let Ok(v) = serde_json::from_str::<serde_json::Value>(&text)
        && let Some(f) = v.get("file").and_then(|f| f.as_str())
    {
        files.push(dir.join(f));
    }
    files
        .into_iter()
        .map(|p| {
            let meta = std::fs::metadata(&p).ok();
            let mtime = meta.as_ref().and_then(|m| m.modified().ok());
            let len = meta.map_or(0, |m| m.len());
            (p, mtime, len)
        })
        .collect()
}

impl Registry {
    /// Opens `root` and loads every `<primitive>/<arm>/model.json` under it. A missing root is
    /// an empty registry (models may appear later).
    pub fn open(root: impl Into<PathBuf>, limits: Option<Limits>) -> Self {
        let reg = Registry {
            root: root.into(),
            limits,
            entries: RwLock::new(BTreeMap::new()),
        };
        reg.refresh();
        reg
    }

    /// The root folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    fn scan(&self) -> Vec<(String, String, PathBuf)> {
        let mut found = Vec::new();
        let Ok(prims) = std::fs::read_dir(&self.root) else {
            return found;
        };
        for p in prims.flatten() {
            let Ok(arms) = std::fs::read_dir(p.path()) else {
                continue;
            };
            for a in arms.flatten() {
                let dir = a.path();
                if dir.join("model.json").is_file() {
                    found.push((
                        p.file_name().to_string_lossy().into_owned(),
                        a.file_name().to_string_lossy().into_owned(),
                        dir,
                    ));
                }
            }
        }
        found.sort();
        found
    }

    fn load_entry(&self, primitive: &str, arm: &str, dir: &Path) -> Entry {
        let stamp = stamp_of(dir);
        let backend = Manifest::load(&dir.join("model.json"))
            .ok()
            .map(|m| m.backend);
        let model = load_validated(dir, self.limits.as_ref())
            .and_then(|m| {
                let man = m.manifest();
                if man.primitive != primitive || man.arm != arm {
                    Err(Error::Manifest(format!(
                        "manifest says {}/{} but the folder is {primitive}/{arm}",
                        man.primitive, man.arm
                    )))
                } else {
                    Ok(m)
                }
            })
            .map_err(|e| e.to_string());
        Entry {
            dir: dir.to_owned(),
            stamp,
            backend,
            model,
        }
    }

    /// Rescans the root: loads new folders, reloads changed ones, drops removed ones. A model
    /// that fails to reload replaces the old one with its error (the registry never serves a
    /// model whose files no longer validate).
    pub fn refresh(&self) -> RefreshReport {
        let mut report = RefreshReport::default();
        let found = self.scan();
        // Decide what to (re)load under a read lock, load without any lock, then swap in.
        let todo: Vec<(String, String, PathBuf)> = {
            let entries = self.entries.read().unwrap_or_else(|e| e.into_inner());
            found
                .iter()
                .filter(|(p, a, dir)| {
                    entries
                        .get(&(p.clone(), a.clone()))
                        .is_none_or(|e| e.stamp != stamp_of(dir))
                })
                .cloned()
                .collect()
        };
        let loaded: Vec<((String, String), Entry)> = todo
            .into_iter()
            .map(|(p, a, dir)| {
                let e = self.load_entry(&p, &a, &dir);
                ((p, a), e)
            })
            .collect();
        let mut entries = self.entries.write().unwrap_or_else(|e| e.into_inner());
        let keep: std::collections::BTreeSet<(String, String)> =
            found.into_iter().map(|(p, a, _)| (p, a)).collect();
        entries.retain(|k, _| {
            let keep_it = keep.contains(k);
            if !keep_it {
                report.removed.push(k.clone());
            }
            keep_it
        });
        for (key, entry) in loaded {
            match &entry.model {
                Ok(_) => report.loaded.push(key.clone()),
                Err(e) => report
                    .failed
                    .push((key.0.clone(), key.1.clone(), e.clone())),
            }
            entries.insert(key, entry);
        }
        report
    }

    /// The model for `primitive` and `arm`.
    ///
    /// # Errors
    /// [`Error::Unavailable`] when there is none or it failed to load (with the reason).
    pub fn get(&self, primitive: &str, arm: &str) -> Result<Arc<dyn TrajectoryModel>> {
        let entries = self.entries.read().unwrap_or_else(|e| e.into_inner());
        match entries.get(&(primitive.to_owned(), arm.to_owned())) {
            Some(Entry { model: Ok(m), .. }) => Ok(m.clone()),
            Some(Entry { model: Err(e), .. }) => Err(Error::Unavailable {
                primitive: primitive.to_owned(),
                arm: arm.to_owned(),
                reason: e.clone(),
            }),
            None => Err(Error::Unavailable {
                primitive: primitive.to_owned(),
                arm: arm.to_owned(),
                reason: format!("no model folder under {}", self.root.display()),
            }),
        }
    }

    /// Every entry with its state.
    pub fn status(&self) -> Vec<ModelStatus> {
        let entries = self.entries.read().unwrap_or_else(|e| e.into_inner());
        entries
            .iter()
            .map(|((p, a), e)| ModelStatus {
                primitive: p.clone(),
                arm: a.clone(),
                dir: e.dir.clone(),
                backend: e.backend,
                error: e.model.as_ref().err().cloned(),
            })
            .collect()
    }

    /// Starts a thread (`lfd-registry-watch`) that calls [`Registry::refresh`] every `period`
    /// until the last `Arc` to the registry is dropped; `on_change` sees every non-empty report.
    ///
    /// # Errors
    /// [`Error::Io`] when the thread cannot be spawned.
    pub fn watch(
        registry: &Arc<Registry>,
        period: Duration,
        mut on_change: impl FnMut(&RefreshReport) + Send + 'static,
    ) -> Result<std::thread::JoinHandle<()>> {
        let weak: Weak<Registry> = Arc::downgrade(registry);
        std::thread::Builder::new()
            .name("lfd-registry-watch".into())
            .spawn(move || {
                loop {
                    std::thread::sleep(period);
                    let Some(reg) = weak.upgrade() else { break };
                    let r = reg.refresh();
                    if r != RefreshReport::default() {
                        on_change(&r);
                    }
                }
            })
            .map_err(|e| Error::io(&registry.root, e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{fit_promp_to_dir, linear_dataset};

    fn write(dir: &Path, name: &str, text: &str) {
        std::fs::write(dir.join(name), text).unwrap();
    }

    #[test]
    fn one_bad_model_does_not_stop_the_others_and_reload_picks_up_fixes() {
        let root = tempfile::tempdir().unwrap();
        let data = linear_dataset(6, 0.2, 6, 30);
        let good = root.path().join("insert/primary");
        fit_promp_to_dir(&data, "insert", "primary", &good);
        // A malformed manifest.
        let bad = root.path().join("grasp/primary");
        std::fs::create_dir_all(&bad).unwrap();
        write(&bad, "model.json", "{\"format\": \"suture-lfd/1\"");
        // A valid manifest in the wrong folder.
        let moved = root.path().join("knot/secondary");
        fit_promp_to_dir(&data, "insert", "primary", &moved);
        // A TorchScript model whose file is garbage.
        let ts = root.path().join("pull/secondary");
        fit_promp_to_dir(&data, "pull", "secondary", &ts);
        let mut man = Manifest::load(&ts.join("model.json")).unwrap();
        man.backend = Backend::Torchscript;
        man.file = "model.pt".into();
        man.save(&ts.join("model.json")).unwrap();
        write(&ts, "model.pt", "not a zip");

        let reg = Registry::open(root.path(), None);
        let st = reg.status();
        assert_eq!(st.len(), 4, "{st:?}");
        assert!(reg.get("insert", "primary").is_ok());
        let e = reg.get("grasp", "primary").unwrap_err().to_string();
        assert!(e.contains("malformed manifest"), "{e}");
        let e = reg.get("knot", "secondary").unwrap_err().to_string();
        assert!(e.contains("folder is knot/secondary"), "{e}");
        let e = reg.get("pull", "secondary").unwrap_err().to_string();
        #[cfg(not(feature = "torch"))]
        assert!(e.contains("TorchScript support was not compiled in"), "{e}");
        #[cfg(feature = "torch")]
        assert!(e.contains("libtorch"), "{e}");
        assert!(reg.get("handover", "primary").is_err());

        // Fix the bad one: a refresh reloads just it.
        fit_promp_to_dir(&data, "grasp", "primary", &bad);
        let r = reg.refresh();
        assert_eq!(r.loaded, vec![("grasp".to_owned(), "primary".to_owned())]);
        assert!(reg.get("grasp", "primary").is_ok());
        // Nothing changed: nothing reloads.
        assert_eq!(reg.refresh(), RefreshReport::default());
        // Remove one.
        std::fs::remove_dir_all(&moved).unwrap();
        let r = reg.refresh();
        assert_eq!(r.removed, vec![("knot".to_owned(), "secondary".to_owned())]);
    }

    #[test]
    fn canary_enforces_limits() {
        let root = tempfile::tempdir().unwrap();
        let data = linear_dataset(6, 0.2, 6, 30);
        let dir = root.path().join("insert/primary");
        fit_promp_to_dir(&data, "insert", "primary", &dir);
        let wide = Limits {
            lower: vec![-10.0; data.dof],
            upper: vec![10.0; data.dof],
        };
        assert!(load_validated(&dir, Some(&wide)).is_ok());
        let tight = Limits {
            lower: vec![-1e-3; data.dof],
            upper: vec![1e-3; data.dof],
        };
        let e = load_validated(&dir, Some(&tight)).unwrap_err();
        assert!(matches!(e, Error::OutsideLimits { .. }), "{e}");
        let reg = Registry::open(root.path(), Some(tight));
        assert!(
            reg.get("insert", "primary")
                .unwrap_err()
                .to_string()
                .contains("outside its limits")
        );
    }

    /// A task-space model is not held to joint limits of the same length (its channels are a
    /// pose), but every row of its canary must name a rotation.
    #[test]
    fn the_canary_of_a_task_space_model_checks_poses_not_joint_limits() {
        let root = tempfile::tempdir().unwrap();
        let task = |rot: [f64; 6]| {
            let mut d = linear_dataset(6, 0.2, 6, 30);
            for demo in &mut d.demos {
                let pos: Vec<f64> = demo.q.chunks_exact(3).flat_map(|r| r.to_vec()).collect();
                demo.q = pos
                    .chunks_exact(3)
                    .flat_map(|p| {
                        [p[0] * 0.01, p[1] * 0.01, p[2] * 0.01]
                            .into_iter()
                            .chain(rot)
                    })
                    .collect();
            }
            d.dof = crate::task::TASK_DOF;
            d.joint_names = crate::task::TASK_CHANNELS.map(str::to_owned).to_vec();
            d.space = crate::Space::Task;
            d.frame = Some("stitch".into());
            d
        };
        let tight = Limits {
            lower: vec![-1e-3; crate::task::TASK_DOF],
            upper: vec![1e-3; crate::task::TASK_DOF],
        };
        let good = root.path().join("good/insert/primary");
        fit_promp_to_dir(
            &task([1.0, 0.0, 0.0, 0.0, 1.0, 0.0]),
            "insert",
            "primary",
            &good,
        );
        load_validated(&good, Some(&tight)).unwrap();
        let bad = root.path().join("bad/insert/primary");
        fit_promp_to_dir(&task([0.0; 6]), "insert", "primary", &bad);
        let e = load_validated(&bad, Some(&tight)).unwrap_err();
        assert!(matches!(e, Error::NonFinite { .. }), "{e}");
    }

    #[test]
    fn watcher_reloads_in_the_background() {
        let root = tempfile::tempdir().unwrap();
        let reg = Arc::new(Registry::open(root.path(), None));
        assert!(reg.status().is_empty());
        let (tx, rx) = std::sync::mpsc::channel();
        let handle = Registry::watch(&reg, Duration::from_millis(20), move |r| {
            // The receiver lives to the end of the test; a send after it is harmless.
            let _ = tx.send(r.clone());
        })
        .unwrap();
        let data = linear_dataset(6, 0.2, 6, 30);
        fit_promp_to_dir(
            &data,
            "insert",
            "primary",
            &root.path().join("insert/primary"),
        );
        // The first report may catch a half-written folder; the next change fixes it.
        let deadline = std::time::Instant::now() + Duration::from_secs(10);
        while rx
            .recv_timeout(Duration::from_secs(10))
            .unwrap()
            .loaded
            .is_empty()
        {
            assert!(std::time::Instant::now() < deadline);
        }
        assert!(reg.get("insert", "primary").is_ok());
        drop(reg);
        handle.join().unwrap();
    }
}
