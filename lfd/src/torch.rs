//! TorchScript models and CNMP training (feature `torch`), through the `suture-torch` plugin.
//!
//! [`TorchScriptModel`] runs any module meeting the contract
//! `forward(c: f32[B, C], t: f32[B, T, 1]) -> f32[B, T, D] | f32[B, T, 2D]` on the CPU;
//! [`train_cnmp`] trains a conditional neural movement primitive (Seker et al., RSS 2019; the
//! network is described in the plugin's crate docs, `lfd/torch/src/lib.rs`) and exports it as
//! TorchScript.
//!
//! No binary links libtorch: its libraries cost every process that links them about half a
//! second and 100 MB at start-up, paid by `suture --version` as much as by a server with models.
//! The first call here opens the plugin, a shared library that links tch, with `dlopen` and
//! keeps it for the process; everything crosses the versioned C table of [`crate::torch_abi`].
//! The plugin is found at `$SUTURE_TORCH_PLUGIN` if set, else beside the running executable (or
//! in `deps/` below it, or one folder up: where `cargo test` builds it and runs its test
//! binaries); `make build`, `cargo build -p suture-torch --features suture-torch/torch` and a
//! `cargo test --workspace` with that feature build it there.
// The plugin is opened and called through raw pointers (the C table's contract in
// `crate::torch_abi`); this module and the plugin are the only FFI in the workspace.
#![allow(unsafe_code)]

use std::ffi::c_void;
use std::path::{Path, PathBuf};
use std::ptr::NonNull;
use std::sync::OnceLock;

use crate::model::{Workspace, check_args, denormalize, next_model_id};
use crate::torch_abi::{self as abi, Api, ErrorBuf, Shape, Status};
use crate::{Backend, Dataset, Error, Manifest, OutputKind, Result, TrajectoryModel};

/// Why the TorchScript plugin could not be opened.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum PluginError {
    /// No plugin file at any of the places looked at.
    #[error(
        "no TorchScript plugin at {} (build it with `make build`, or \
         `cargo build -p suture-torch --features suture-torch/torch`, or set SUTURE_TORCH_PLUGIN)",
        .searched.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
    )]
    NotFound {
        /// The paths tried, in order.
        searched: Vec<PathBuf>,
    },
    /// `dlopen` failed (libtorch missing, wrong architecture...).
    #[error("{path}: cannot open it: {reason}")]
    Open {
        /// The plugin file.
        path: PathBuf,
        /// The loader's message.
        reason: String,
    },
    /// The file has no entry point: it was built without its `torch` feature.
    #[error("{path}: no entry point; it was built without `--features suture-torch/torch`")]
    NoEntry {
        /// The plugin file.
        path: PathBuf,
    },
    /// The plugin speaks another version of the C table.
    #[error("{path}: ABI version {found}, this build needs {expected}; rebuild both together")]
    Version {
        /// The plugin file.
        path: PathBuf,
        /// Its version.
        found: u32,
        /// [`abi::ABI_VERSION`].
        expected: u32,
    },
}

/// The opened plugin: the library (kept loaded for the process) and its static table.
#[derive(Debug)]
struct Plugin {
    _lib: libloading::Library,
    api: &'static Api,
}

/// The one plugin per process: `dlopen` is process-wide, so this is the one piece of global
/// state in the crate, set once on first use and never changed.
static PLUGIN: OnceLock<std::result::Result<Plugin, PluginError>> = OnceLock::new();

fn plugin() -> Result<&'static Api> {
    match PLUGIN.get_or_init(open_plugin) {
        Ok(p) => Ok(p.api),
        Err(e) => Err(Error::TorchPlugin(e.clone())),
    }
}

/// Where the plugin may be: `$SUTURE_TORCH_PLUGIN` alone when set, else beside the executable,
/// in its `deps/` folder (where `cargo test` builds it) and one folder up (test binaries run
/// from `deps/`).
fn candidates() -> Vec<PathBuf> {
    if let Some(p) = std::env::var_os("SUTURE_TORCH_PLUGIN") {
        return vec![PathBuf::from(p)];
    }
    let file = format!(
        "{}{}{}",
        std::env::consts::DLL_PREFIX,
        abi::PLUGIN_STEM,
        std::env::consts::DLL_SUFFIX
    );
    // No executable path (very unusual): the loader's own search path still applies.
    let Some(dir) = std::env::current_exe()
        .ok()
        .and_then(|exe| exe.parent().map(Path::to_path_buf))
    else {
        return vec![PathBuf::from(file)];
    };
    let mut paths = vec![dir.join(&file), dir.join("deps").join(&file)];
    if let Some(up) = dir.parent() {
        paths.push(up.join(&file));
    }
    paths
}

/// The newest of the candidates that exist (`cargo build` and `cargo test` each refresh one of
/// them, so the older may be stale).
fn newest(paths: &[PathBuf]) -> Option<PathBuf> {
    paths
        .iter()
        .filter_map(|p| {
            let modified = std::fs::metadata(p).ok()?.modified().ok()?;
            p.is_file().then(|| (modified, p.clone()))
        })
        .max_by_key(|(modified, _)| *modified)
        .map(|(_, p)| p)
}

fn open_plugin() -> std::result::Result<Plugin, PluginError> {
    let searched = candidates();
    let Some(path) = newest(&searched) else {
        return Err(PluginError::NotFound { searched });
    };
    // SAFETY: opening runs the plugin's initialisers, which are libtorch's and tch's own; the
    // file is the one this workspace builds (its ABI version is checked before any call).
    let lib = unsafe { libloading::Library::new(&path) }.map_err(|e| PluginError::Open {
        path: path.clone(),
        reason: e.to_string(),
    })?;
    // SAFETY: the symbol has type `EntryFn` by the ABI's contract.
    let entry = unsafe { lib.get::<abi::EntryFn>(abi::ENTRY_SYMBOL) }
        .map_err(|_| PluginError::NoEntry { path: path.clone() })?;
    // SAFETY: the entry point takes nothing and returns a pointer to a static table.
    let api = unsafe { entry() };
    // SAFETY: the table is static in the plugin, which stays loaded as long as `lib` (kept in
    // `PLUGIN` for the process); `abi_version` is the first field in every version.
    let Some(api) = (unsafe { api.as_ref() }) else {
        return Err(PluginError::NoEntry { path });
    };
    if api.abi_version != abi::ABI_VERSION {
        return Err(PluginError::Version {
            path,
            found: api.abi_version,
            expected: abi::ABI_VERSION,
        });
    }
    Ok(Plugin { _lib: lib, api })
}

/// A caller-owned error message buffer for one plugin call.
struct Message {
    buf: Vec<u8>,
    raw: ErrorBuf,
}

impl Message {
    fn new() -> Self {
        let mut buf = vec![0u8; 4096];
        let raw = ErrorBuf {
            ptr: buf.as_mut_ptr(),
            cap: buf.len(),
            len: 0,
        };
        Message { buf, raw }
    }

    fn text(&self) -> String {
        let n = self.raw.len.min(self.buf.len());
        String::from_utf8_lossy(&self.buf[..n]).into_owned()
    }
}

/// libtorch's intra-op thread count.
///
/// # Errors
/// [`Error::TorchPlugin`] when the plugin cannot be opened.
pub fn num_threads() -> Result<i32> {
    let api = plugin()?;
    // SAFETY: no arguments.
    Ok(unsafe { (api.num_threads)() })
}

/// Sets libtorch's intra-op thread count (for every model of the process).
///
/// # Errors
/// [`Error::TorchPlugin`] when the plugin cannot be opened.
pub fn set_num_threads(n: i32) -> Result<()> {
    let api = plugin()?;
    // SAFETY: no pointers.
    unsafe { (api.set_num_threads)(n) };
    Ok(())
}

/// A loaded module, owned; freed through the plugin.
#[derive(Debug)]
struct Module {
    api: &'static Api,
    handle: NonNull<c_void>,
}

// SAFETY: the handle is a libtorch `CModule`, which is Send and Sync (tch asserts both), and the
// ABI promises `forward` may run on one handle from several threads.
unsafe impl Send for Module {}
// SAFETY: as above.
unsafe impl Sync for Module {}

impl Drop for Module {
    fn drop(&mut self) {
        // SAFETY: the handle came from `load` and is freed only here.
        unsafe { (self.api.free)(self.handle.as_ptr()) }
    }
}

/// A TorchScript model on the CPU.
#[derive(Debug)]
pub struct TorchScriptModel {
    manifest: Manifest,
    module: Module,
    path: PathBuf,
    id: u64,
}

impl TorchScriptModel {
    /// Loads `dir/<manifest.file>` with libtorch (opening the plugin on first use).
    ///
    /// # Errors
    /// [`Error::Model`] when libtorch cannot load it, [`Error::Manifest`] for another backend,
    /// [`Error::TorchPlugin`] when the plugin cannot be opened.
    pub fn load(dir: &Path, manifest: Manifest) -> Result<Self> {
        manifest.validate()?;
        if manifest.backend != Backend::Torchscript {
            return Err(Error::Manifest("backend is not torchscript".into()));
        }
        let path = dir.join(&manifest.file);
        let api = plugin()?;
        let text = path.to_str().ok_or_else(|| Error::Model {
            path: path.clone(),
            reason: "the path is not UTF-8".into(),
        })?;
        let mut msg = Message::new();
        let mut handle = std::ptr::null_mut();
        // SAFETY: `text` has `len` bytes; `handle` and `msg.raw` are writable for the call.
        let status = unsafe { (api.load)(text.as_ptr(), text.len(), &mut handle, &mut msg.raw) };
        let handle = match (status, NonNull::new(handle)) {
            (Status::Ok, Some(h)) => h,
            _ => {
                return Err(Error::Model {
                    path,
                    reason: msg.text(),
                });
            }
        };
        Ok(TorchScriptModel {
            manifest,
            module: Module { api, handle },
            path,
            id: next_model_id(),
        })
    }

    fn width(&self) -> usize {
        match self.manifest.output {
            OutputKind::Mean => self.manifest.dof,
            OutputKind::MeanLogstd => 2 * self.manifest.dof,
        }
    }

    /// Runs `forward` on `c` (`batch x C`) and `t` (`batch x steps`) into `out`
    /// (`batch x steps x K`), checking the output's shape.
    fn run(&self, c: &[f32], t: &[f32], batch: usize, out: &mut [f32]) -> Result<()> {
        let cn = self.manifest.conditions();
        let steps = t.len() / batch.max(1);
        let k = self.width();
        if c.len() != batch * cn {
            return Err(Error::WrongLength {
                what: "condition batch",
                expected: batch * cn,
                actual: c.len(),
            });
        }
        if out.len() != batch * steps * k || t.len() != batch * steps {
            return Err(Error::WrongLength {
                what: "forward output",
                expected: batch * steps * k,
                actual: out.len(),
            });
        }
        let args = abi::ForwardArgs {
            c: c.as_ptr(),
            t: t.as_ptr(),
            batch,
            conditions: cn,
            steps,
            k,
            out: out.as_mut_ptr(),
        };
        let mut shape = Shape::default();
        let mut msg = Message::new();
        // SAFETY: the pointers in `args` have the lengths checked above; `shape` and `msg.raw`
        // are writable; the handle is live while `self` is.
        let status = unsafe {
            (self.module.api.forward)(self.module.handle.as_ptr(), &args, &mut shape, &mut msg.raw)
        };
        match status {
            Status::Ok => Ok(()),
            Status::BadShape => Err(Error::Model {
                path: self.path.clone(),
                reason: format!(
                    "forward returned shape {:?}, the manifest ({:?}, dof {}) needs [{batch}, {steps}, {k}]",
                    shape.dims(),
                    self.manifest.output,
                    self.manifest.dof,
                ),
            }),
            Status::Error => Err(Error::Model {
                path: self.path.clone(),
                reason: msg.text(),
            }),
        }
    }

    /// Runs `forward` on raw normalised inputs: `c` is `B x C`, `t` is `B x T` (row-major);
    /// returns the output `B x T x K` flattened, and K.
    ///
    /// # Errors
    /// [`Error::Model`] for a forward failure or an output shape other than `[B, T, D|2D]`.
    pub fn forward_raw(&self, c: &[f32], t: &[f32], batch: usize) -> Result<(Vec<f32>, usize)> {
        let k = self.width();
        let mut out = vec![0f32; t.len() * k];
        self.run(c, t, batch, &mut out)?;
        Ok((out, k))
    }
}

impl TrajectoryModel for TorchScriptModel {
    fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    fn workspace(&self) -> Workspace {
        let mut ws = Workspace::new(self.id);
        ws.c = vec![0.0; self.manifest.conditions()];
        ws
    }

    fn generate_into(
        &self,
        condition: &[f64],
        t: &[f64],
        ws: &mut Workspace,
        q: &mut [f64],
        std: Option<&mut [f64]>,
    ) -> Result<()> {
        check_args(&self.manifest, condition, t, q, std.as_deref())?;
        ws.check(self.id)?;
        let cn = self.manifest.conditions();
        let d = self.manifest.dof;
        let steps = t.len();
        let k = self.width();
        self.manifest.normalize_condition(condition, &mut ws.c);
        // One f32 buffer: the condition, then the times, then the output.
        ws.f32_buf.clear();
        ws.f32_buf.extend(ws.c.iter().map(|&x| x as f32));
        ws.f32_buf.extend(t.iter().map(|&x| x as f32));
        ws.f32_buf.resize(cn + steps + steps * k, 0.0);
        let (input, out) = ws.f32_buf.split_at_mut(cn + steps);
        let (c32, t32) = input.split_at(cn);
        self.run(c32, t32, 1, out)?;
        for (row, o) in q.chunks_exact_mut(d).zip(out.chunks_exact(k)) {
            for (x, y) in row.iter_mut().zip(o) {
                *x = f64::from(*y);
            }
        }
        let std = match std {
            Some(s) => {
                if k == 2 * d {
                    for (row, o) in s.chunks_exact_mut(d).zip(out.chunks_exact(k)) {
                        for (x, y) in row.iter_mut().zip(&o[d..]) {
                            *x = f64::from(*y).exp();
                        }
                    }
                } else {
                    s.fill(0.0);
                }
                Some(s)
            }
            None => None,
        };
        denormalize(&self.manifest, q, std);
        Ok(())
    }
}

pub use crate::torch_abi::{CnmpConfig, Progress};

/// Trains a CNMP on `data`, writes `model.pt` (TorchScript) and `model.json` into `dir`, and
/// returns the manifest. `progress` is called every 100 iterations.
///
/// # Errors
/// [`Error::Dataset`] for too few demonstrations, [`Error::Torch`], [`Error::TorchPlugin`],
/// [`Error::Io`].
pub fn train_cnmp(
    data: &Dataset,
    config: &CnmpConfig,
    dir: &Path,
    mut progress: impl FnMut(&Progress),
) -> Result<Manifest> {
    if data.demos.len() < 2 {
        return Err(Error::Dataset(format!(
            "CNMP needs >= 2 demonstrations, got {}",
            data.demos.len()
        )));
    }
    let manifest = crate::train::manifest_for(
        data,
        Backend::Torchscript,
        OutputKind::MeanLogstd,
        "model.pt",
        "cnmp",
    );
    let api = plugin()?;
    // Flatten every frame: t [N], q [N, D] normalised; conditions [E, C] normalised.
    let norm = &manifest.normalization;
    let mut t_all = Vec::new();
    let mut q_all = Vec::new();
    let mut c_all = Vec::new();
    let mut spans = Vec::new();
    for demo in &data.demos {
        spans.extend([t_all.len(), demo.len()]);
        t_all.extend(demo.t.iter().map(|&x| x as f32));
        for row in demo.q.chunks_exact(data.dof) {
            q_all.extend(
                row.iter()
                    .zip(norm.q_mean.iter().zip(&norm.q_std))
                    .map(|(x, (m, s))| ((x - m) / s) as f32),
            );
        }
        c_all.extend(
            demo.condition
                .iter()
                .zip(norm.condition_mean.iter().zip(&norm.condition_std))
                .map(|(x, (m, s))| ((x - m) / s) as f32),
        );
    }
    let dir_text = dir.to_str().ok_or_else(|| Error::Model {
        path: dir.to_owned(),
        reason: "the path is not UTF-8".into(),
    })?;
    let conditions = data.conditions();
    if q_all.len() != t_all.len() * data.dof || c_all.len() != data.demos.len() * conditions {
        return Err(Error::Dataset(
            "demonstrations disagree with the dataset's sizes".into(),
        ));
    }
    let raw = abi::TrainData {
        t: t_all.as_ptr(),
        q: q_all.as_ptr(),
        c: c_all.as_ptr(),
        spans: spans.as_ptr(),
        frames: t_all.len(),
        dof: data.dof,
        demos: data.demos.len(),
        conditions,
        dir: dir_text.as_ptr(),
        dir_len: dir_text.len(),
    };
    let mut callback: &mut dyn FnMut(&Progress) = &mut progress;
    let mut msg = Message::new();
    // SAFETY: every pointer in `raw` has the length its sizes give (checked above) and outlives
    // the call; `ctx` points to `callback`, alive for the call and only used by `on_progress`.
    let status = unsafe {
        (api.train_cnmp)(
            config,
            &raw,
            on_progress,
            (&mut callback as *mut &mut dyn FnMut(&Progress)).cast(),
            &mut msg.raw,
        )
    };
    if status != Status::Ok {
        return Err(Error::Torch {
            message: msg.text(),
        });
    }
    manifest.save(&dir.join("model.json"))?;
    Ok(manifest)
}

/// The progress trampoline: `ctx` is `train_cnmp`'s `&mut &mut dyn FnMut`.
unsafe extern "C" fn on_progress(ctx: *mut c_void, progress: *const Progress) {
    // SAFETY: `train_cnmp` passes a live `&mut &mut dyn FnMut(&Progress)` as `ctx` and a valid
    // progress pointer; the plugin calls this on the calling thread, during the call.
    unsafe {
        let f = &mut *ctx.cast::<&mut dyn FnMut(&Progress)>();
        if let Some(p) = progress.as_ref() {
            f(p);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth;

    fn data() -> (tempfile::TempDir, Dataset) {
        let dir = tempfile::tempdir().unwrap();
        let eps = synth::insert_episodes(8, 40, 2, 0.002);
        synth::write_export(&dir.path().join("insert.parquet"), &eps, 4.0).unwrap();
        let d = Dataset::load(dir.path(), "insert", "primary").unwrap();
        (dir, d)
    }

    #[test]
    fn cnmp_training_is_deterministic_and_exports_a_valid_model() {
        let (tmp, data) = data();
        let config = CnmpConfig {
            iterations: 60,
            hidden: 32,
            decoder_hidden: 32,
            seed: 7,
            ..Default::default()
        };
        let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
        let mut last = None;
        train_cnmp(&data, &config, &a, |p| last = Some(*p)).unwrap();
        train_cnmp(&data, &config, &b, |_| {}).unwrap();
        assert_eq!(last.map(|p| p.iteration), Some(60));
        let ma = crate::load_validated(&a, None).unwrap();
        let mb = crate::load_validated(&b, None).unwrap();
        let c = &data.demos[0].condition;
        let (ta, tb) = (ma.generate(c, 33).unwrap(), mb.generate(c, 33).unwrap());
        assert_eq!(ta.q, tb.q, "same seed, same model");
        assert!(ta.std.as_ref().unwrap().iter().all(|s| *s > 0.0));
        let manifest = Manifest::load(&a.join("model.json")).unwrap();
        assert_eq!(manifest.backend, Backend::Torchscript);
        assert_eq!(manifest.output, OutputKind::MeanLogstd);
        assert_eq!(manifest.provenance.dataset_sha256, data.sha256);
        // Another seed gives another model.
        let cfg2 = CnmpConfig { seed: 8, ..config };
        let c2 = tmp.path().join("c");
        train_cnmp(&data, &cfg2, &c2, |_| {}).unwrap();
        let tc = crate::load_validated(&c2, None)
            .unwrap()
            .generate(c, 33)
            .unwrap();
        assert_ne!(ta.q, tc.q);
    }

    #[test]
    fn wrong_output_shape_is_a_clear_error() {
        let (tmp, data) = data();
        // A CNMP returns [B, T, 2D]; a manifest saying `mean` needs [B, T, D].
        let dir = tmp.path().join("bad");
        let config = CnmpConfig {
            iterations: 2,
            hidden: 8,
            decoder_hidden: 8,
            ..Default::default()
        };
        let mut manifest = train_cnmp(&data, &config, &dir, |_| {}).unwrap();
        manifest.output = OutputKind::Mean;
        manifest.save(&dir.join("model.json")).unwrap();
        let e = crate::load_validated(&dir, None).unwrap_err().to_string();
        assert!(e.contains("forward returned shape [1, 64, 20]"), "{e}");
        // Garbage file.
        std::fs::write(dir.join("model.pt"), b"nope").unwrap();
        let e = crate::load_validated(&dir, None).unwrap_err().to_string();
        assert!(e.contains("libtorch could not load it"), "{e}");
    }

    #[test]
    fn a_missing_plugin_names_where_it_looked() {
        let e = PluginError::NotFound {
            searched: vec![PathBuf::from("/a/libsuture_torch.so")],
        };
        let text = e.to_string();
        assert!(text.contains("/a/libsuture_torch.so"), "{text}");
        assert!(text.contains("make build"), "{text}");
        // The crate's error names the plugin and carries the reason as its source, once.
        let err = Error::TorchPlugin(e);
        assert_eq!(err.to_string(), "TorchScript plugin");
        let source = std::error::Error::source(&err).map(ToString::to_string);
        assert_eq!(source.as_deref(), Some(text.as_str()));
    }
}
