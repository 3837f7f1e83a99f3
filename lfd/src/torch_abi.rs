//! The C ABI between this crate and the TorchScript plugin (`suture-torch`, `lfd/torch/`).
//!
//! libtorch is 0.1 GB of shared libraries whose loading and static initialisers cost every
//! process that links them about half a second and 100 MB, so no binary links it: the plugin, a
//! `cdylib` that links tch, is opened with `dlopen` the first time a TorchScript model is loaded
//! or a CNMP trained ([`crate::torch`], feature `torch`). This module is the only contract
//! between the two sides, compiled into both: plain `#[repr(C)]` data, function pointers and a
//! version number, no Rust types across the boundary. Errors come back as UTF-8 text written into
//! a caller-owned [`ErrorBuf`]; the plugin owns model handles (`*mut c_void`, freed through
//! [`Api::free`]) and never frees anything the caller allocated.
//!
//! Changing any item here is a new [`ABI_VERSION`]: the loader refuses a plugin of another
//! version instead of calling through a table of another layout.

use std::ffi::c_void;

/// The version of [`Api`]'s layout and semantics that this build speaks.
pub const ABI_VERSION: u32 = 1;

/// The plugin's one exported symbol: `extern "C" fn() -> *const Api` (NUL-terminated).
pub const ENTRY_SYMBOL: &[u8] = b"suture_torch_api\0";

/// The file name stem of the plugin (`lib` + stem + `.so` on Linux).
pub const PLUGIN_STEM: &str = "suture_torch";

/// The entry point's type.
pub type EntryFn = unsafe extern "C" fn() -> *const Api;

/// A call's outcome.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// Done; outputs are written.
    Ok = 0,
    /// Failed; the message is in the [`ErrorBuf`].
    Error = 1,
    /// `forward` ran but returned another shape than requested; the shape is in `shape_out`.
    BadShape = 2,
}

/// Caller-owned UTF-8 buffer the plugin writes an error message into (truncated to `cap`,
/// on a character boundary; `len` is the bytes written).
#[repr(C)]
#[derive(Debug)]
pub struct ErrorBuf {
    /// Start of `cap` writable bytes.
    pub ptr: *mut u8,
    /// Capacity in bytes.
    pub cap: usize,
    /// Bytes written.
    pub len: usize,
}

/// Most dimensions `forward` reports for an output of the wrong shape.
pub const MAX_DIMS: usize = 8;

/// An output shape: `ndim` sizes in `dims` (more than [`MAX_DIMS`] are cut).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Shape {
    /// Number of dimensions.
    pub ndim: usize,
    /// Sizes.
    pub dims: [i64; MAX_DIMS],
}

impl Shape {
    /// The sizes that are set.
    pub fn dims(&self) -> &[i64] {
        &self.dims[..self.ndim.min(MAX_DIMS)]
    }
}

/// One call of the module's `forward(c, t)`: `c` is `batch x conditions` and `t` is
/// `batch x steps` (both row-major, normalised); the output must be `[batch, steps, k]` and is
/// written into `out` (`batch * steps * k` floats).
#[repr(C)]
#[derive(Debug)]
pub struct ForwardArgs {
    /// Conditions, `batch * conditions` floats.
    pub c: *const f32,
    /// Times, `batch * steps` floats.
    pub t: *const f32,
    /// Batch size B.
    pub batch: usize,
    /// Condition width C.
    pub conditions: usize,
    /// Time steps T.
    pub steps: usize,
    /// Output width K the caller expects (D or 2D).
    pub k: usize,
    /// Output, `batch * steps * k` floats.
    pub out: *mut f32,
}

/// CNMP training options (`suture_lfd::torch::CnmpConfig`; plain data, so the same struct
/// crosses the boundary).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CnmpConfig {
    /// Hidden width of the encoder (and of the latent).
    pub hidden: i64,
    /// Hidden width of the decoder (runs once per time step: it sets the generation time).
    pub decoder_hidden: i64,
    /// Adam iterations.
    pub iterations: usize,
    /// Demonstrations per batch.
    pub batch: usize,
    /// Target times per demonstration per batch.
    pub targets: usize,
    /// Learning rate (decayed by 10x over training, cosine).
    pub lr: f64,
    /// Seed of parameter initialisation and sampling.
    pub seed: u64,
    /// Standard deviation of Gaussian noise added to the normalised condition of every training
    /// sample: a smoothness prior over the condition, so a few dozen demonstrations generalise
    /// to conditions between them instead of being memorised (0 turns it off).
    pub condition_noise: f64,
    /// Decoupled weight decay of AdamW.
    pub weight_decay: f64,
}

impl Default for CnmpConfig {
    fn default() -> Self {
        CnmpConfig {
            hidden: 128,
            decoder_hidden: 64,
            iterations: 6000,
            batch: 16,
            targets: 64,
            lr: 2e-3,
            seed: 0,
            condition_noise: 0.0,
            weight_decay: 1e-4,
        }
    }
}

/// Normalised training data, flattened: `frames` time stamps `t`, `frames x dof` joints `q`,
/// `demos x conditions` conditions `c`, and per demonstration its `(first frame, frames)` in
/// `spans` (`2 * demos` values).
#[repr(C)]
#[derive(Debug)]
pub struct TrainData {
    /// Times, `frames` floats.
    pub t: *const f32,
    /// Joints, `frames * dof` floats.
    pub q: *const f32,
    /// Conditions, `demos * conditions` floats.
    pub c: *const f32,
    /// `(start, len)` per demonstration, `2 * demos` values.
    pub spans: *const usize,
    /// Total frames.
    pub frames: usize,
    /// Joints per frame.
    pub dof: usize,
    /// Demonstrations.
    pub demos: usize,
    /// Condition width.
    pub conditions: usize,
    /// Output folder (UTF-8, not NUL-terminated): `model.pt` is written there.
    pub dir: *const u8,
    /// Its length in bytes.
    pub dir_len: usize,
}

/// Progress of CNMP training, reported every 100 iterations and at the end
/// (`suture_lfd::torch::Progress`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// Iteration reached.
    pub iteration: usize,
    /// Total iterations.
    pub iterations: usize,
    /// Mean NLL over the last reporting window.
    pub loss: f64,
    /// Mean absolute error of the mean, normalised units, same window.
    pub mae: f64,
}

/// Progress callback: `ctx` is the caller's, passed through unchanged.
pub type ProgressFn = unsafe extern "C" fn(ctx: *mut c_void, progress: *const Progress);

/// The plugin's function table (returned by [`ENTRY_SYMBOL`], static for the process).
#[repr(C)]
#[derive(Debug)]
pub struct Api {
    /// Must equal [`ABI_VERSION`].
    pub abi_version: u32,
    /// Loads the TorchScript file at the UTF-8 path (`path_len` bytes) on the CPU in eval mode;
    /// on success writes the handle into `module`.
    pub load: unsafe extern "C" fn(
        path: *const u8,
        path_len: usize,
        module: *mut *mut c_void,
        err: *mut ErrorBuf,
    ) -> Status,
    /// Frees a handle from `load` (exactly once).
    pub free: unsafe extern "C" fn(module: *mut c_void),
    /// Runs `forward` without gradients; `BadShape` writes the output's shape to `shape_out`.
    /// Safe to call from several threads on one handle.
    pub forward: unsafe extern "C" fn(
        module: *mut c_void,
        args: *const ForwardArgs,
        shape_out: *mut Shape,
        err: *mut ErrorBuf,
    ) -> Status,
    /// Trains a CNMP on one libtorch thread and writes `model.pt` into the data's folder.
    pub train_cnmp: unsafe extern "C" fn(
        config: *const CnmpConfig,
        data: *const TrainData,
        progress: ProgressFn,
        ctx: *mut c_void,
        err: *mut ErrorBuf,
    ) -> Status,
    /// libtorch's intra-op thread count.
    pub num_threads: unsafe extern "C" fn() -> i32,
    /// Sets libtorch's intra-op thread count.
    pub set_num_threads: unsafe extern "C" fn(n: i32),
}
