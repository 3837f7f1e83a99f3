//! The exports: [`suture_torch_api`] and the functions of its table.
//!
//! Every export catches panics (tch's infallible tensor calls panic on a libtorch error) and
//! turns them into [`Status::Error`], so no unwinding crosses the C boundary.

use std::ffi::c_void;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;

use suture_lfd::synth::SplitMix;
use suture_lfd::torch_abi::{
    ABI_VERSION, Api, CnmpConfig, ErrorBuf, ForwardArgs, MAX_DIMS, Progress, ProgressFn, Shape,
    Status, TrainData,
};
use tch::nn::{self, Module, OptimizerConfig};
use tch::{CModule, Device, Kind, Tensor};

/// Held while a CNMP trains (see [`train_cnmp`]).
static TRAINING: std::sync::Mutex<()> = std::sync::Mutex::new(());

static API: Api = Api {
    abi_version: ABI_VERSION,
    load,
    free,
    forward,
    train_cnmp,
    num_threads,
    set_num_threads,
};

/// The plugin's entry point ([`suture_lfd::torch_abi::ENTRY_SYMBOL`]): the function table, valid
/// for as long as the library stays loaded.
#[unsafe(no_mangle)]
pub extern "C" fn suture_torch_api() -> *const Api {
    &API
}

/// Writes `msg` into the caller's buffer, cut at a character boundary.
///
/// # Safety
/// `err` is null or points to an [`ErrorBuf`] whose `ptr` has `cap` writable bytes.
unsafe fn report(err: *mut ErrorBuf, msg: &str) -> Status {
    // SAFETY: the caller's contract (see above); a null buffer just drops the message.
    if let Some(err) = unsafe { err.as_mut() } {
        let mut n = msg.len().min(err.cap);
        while !msg.is_char_boundary(n) {
            n -= 1;
        }
        if n > 0 && !err.ptr.is_null() {
            // SAFETY: `ptr` has `cap >= n` writable bytes, and `msg` does not overlap them.
            unsafe { std::ptr::copy_nonoverlapping(msg.as_ptr(), err.ptr, n) };
        }
        err.len = n;
    }
    Status::Error
}

/// Runs `f`, reporting its error or panic into `err`.
///
/// # Safety
/// As [`report`].
unsafe fn guarded(err: *mut ErrorBuf, f: impl FnOnce() -> Result<Status, Failure>) -> Status {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(status)) => status,
        // SAFETY: forwarded contract.
        Ok(Err(failure)) => unsafe { report(err, &failure.to_string()) },
        Err(panic) => {
            let msg = panic
                .downcast_ref::<String>()
                .map(String::as_str)
                .or_else(|| panic.downcast_ref::<&str>().copied())
                .unwrap_or("panic without a message");
            // SAFETY: forwarded contract.
            unsafe { report(err, &format!("libtorch: {msg}")) }
        }
    }
}

/// # Safety
/// `path` has `path_len` readable bytes; `module` is writable; `err` as [`report`].
unsafe extern "C" fn load(
    path: *const u8,
    path_len: usize,
    module: *mut *mut c_void,
    err: *mut ErrorBuf,
) -> Status {
    // SAFETY: the table's contract.
    unsafe {
        guarded(err, || {
            let bytes = std::slice::from_raw_parts(path, path_len);
            let path = std::str::from_utf8(bytes).map_err(|_| Failure::NotUtf8("path"))?;
            let mut m =
                CModule::load_on_device(Path::new(path), Device::Cpu).map_err(Failure::Load)?;
            m.f_set_eval()?;
            *module = Box::into_raw(Box::new(m)).cast();
            Ok(Status::Ok)
        })
    }
}

/// # Safety
/// `module` came from [`load`] and is freed once.
unsafe extern "C" fn free(module: *mut c_void) {
    if !module.is_null() {
        // SAFETY: `module` is a `Box<CModule>` from `load`, not freed before.
        drop(unsafe { Box::from_raw(module.cast::<CModule>()) });
    }
}

/// # Safety
/// `module` from [`load`]; `args`' pointers have the lengths its sizes give; `shape_out`
/// writable; `err` as [`report`].
unsafe extern "C" fn forward(
    module: *mut c_void,
    args: *const ForwardArgs,
    shape_out: *mut Shape,
    err: *mut ErrorBuf,
) -> Status {
    // SAFETY: the table's contract.
    unsafe {
        guarded(err, || {
            let m = &*module.cast::<CModule>();
            let a = &*args;
            let c = std::slice::from_raw_parts(a.c, a.batch * a.conditions);
            let t = std::slice::from_raw_parts(a.t, a.batch * a.steps);
            let out = std::slice::from_raw_parts_mut(a.out, a.batch * a.steps * a.k);
            let (b, cn, st) = (a.batch as i64, a.conditions as i64, a.steps as i64);
            let ct = Tensor::f_from_slice(c)?.f_view([b, cn])?;
            let tt = Tensor::f_from_slice(t)?.f_view([b, st, 1])?;
            let y = tch::no_grad(|| m.forward_ts(&[ct, tt])).map_err(Failure::Forward)?;
            let size = y.size();
            if size != [b, st, a.k as i64] {
                let s = &mut *shape_out;
                s.ndim = size.len();
                for (d, x) in s.dims.iter_mut().zip(size.iter().take(MAX_DIMS)) {
                    *d = *x;
                }
                return Ok(Status::BadShape);
            }
            let y = y.f_to_kind(Kind::Float)?.f_contiguous()?;
            y.f_copy_data(out, out.len())?;
            Ok(Status::Ok)
        })
    }
}

unsafe extern "C" fn num_threads() -> i32 {
    tch::get_num_threads()
}

unsafe extern "C" fn set_num_threads(n: i32) {
    tch::set_num_threads(n);
}

/// # Safety
/// `config` and `data` readable, `data`'s pointers with the lengths its sizes give; `progress`
/// callable with `ctx`; `err` as [`report`].
unsafe extern "C" fn train_cnmp(
    config: *const CnmpConfig,
    data: *const TrainData,
    progress: ProgressFn,
    ctx: *mut c_void,
    err: *mut ErrorBuf,
) -> Status {
    // SAFETY: the table's contract.
    unsafe {
        guarded(err, || {
            let config = &*config;
            let d = &*data;
            let dir = std::str::from_utf8(std::slice::from_raw_parts(d.dir, d.dir_len))
                .map_err(|_| Failure::NotUtf8("folder"))?;
            let data = Data {
                t: std::slice::from_raw_parts(d.t, d.frames),
                q: std::slice::from_raw_parts(d.q, d.frames * d.dof),
                c: std::slice::from_raw_parts(d.c, d.demos * d.conditions),
                spans: std::slice::from_raw_parts(d.spans, 2 * d.demos),
                dof: d.dof,
                conditions: d.conditions,
            };
            let mut report = |p: &Progress| progress(ctx, p);
            // libtorch's seed and thread count are process-wide: one training at a time, or
            // two concurrent ones would draw from each other's generator.
            let _one = TRAINING
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner);
            let threads = tch::get_num_threads();
            tch::set_num_threads(1);
            let result = train_inner(&data, config, Path::new(dir), &mut report);
            tch::set_num_threads(threads);
            result.map(|()| Status::Ok)
        })
    }
}

/// Training data as slices (see [`TrainData`]).
struct Data<'a> {
    t: &'a [f32],
    q: &'a [f32],
    c: &'a [f32],
    spans: &'a [usize],
    dof: usize,
    conditions: usize,
}

/// What a call can fail with; its text is what the caller receives.
#[derive(Debug)]
enum Failure {
    /// Any other libtorch error.
    Torch(tch::TchError),
    /// The module file did not load.
    Load(tch::TchError),
    /// `forward(c, t)` raised.
    Forward(tch::TchError),
    /// A path argument is not UTF-8.
    NotUtf8(&'static str),
    /// Writing the model failed.
    Io(std::path::PathBuf, std::io::Error),
    /// The traced module does not reproduce the network.
    Diverged(std::path::PathBuf, f64),
    /// Training data without demonstrations.
    NoSpans,
}

impl std::fmt::Display for Failure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Failure::Torch(e) => write!(f, "libtorch: {e}"),
            Failure::Load(e) => write!(f, "libtorch could not load it: {e}"),
            Failure::Forward(e) => write!(f, "forward(c, t) failed: {e}"),
            Failure::NotUtf8(what) => write!(f, "the {what} is not UTF-8"),
            Failure::Io(p, e) => write!(f, "{}: {e}", p.display()),
            Failure::Diverged(p, diff) => write!(
                f,
                "invalid model {}: traced module differs from the network by {diff} on new shapes",
                p.display()
            ),
            Failure::NoSpans => write!(f, "no demonstrations"),
        }
    }
}

impl From<tch::TchError> for Failure {
    fn from(e: tch::TchError) -> Self {
        Failure::Torch(e)
    }
}

const FREQS: i64 = 4;

fn time_features(t: &Tensor) -> Tensor {
    // t: [..., 1] -> [..., 1 + 2 FREQS]
    let k = Tensor::arange_start(1, FREQS + 1, (Kind::Float, Device::Cpu)) * std::f64::consts::PI;
    let a = t * k;
    Tensor::cat(&[t.shallow_clone(), a.sin(), a.cos()], -1)
}

#[derive(Debug)]
struct Cnmp {
    enc_c: nn::Linear,
    enc_obs: nn::Linear,
    enc: nn::Sequential,
    dec_r: nn::Linear,
    dec_t: nn::Linear,
    dec: nn::Sequential,
    dof: i64,
}

impl Cnmp {
    fn new(p: &nn::Path, c: i64, d: i64, h: i64, hd: i64) -> Self {
        let nobias = nn::LinearConfig {
            bias: false,
            ..Default::default()
        };
        let tf = 1 + 2 * FREQS;
        Cnmp {
            enc_c: nn::linear(p / "enc_c", c, h, Default::default()),
            enc_obs: nn::linear(p / "enc_obs", tf + d + 1, h, nobias),
            enc: nn::seq()
                .add_fn(|x| x.relu())
                .add(nn::linear(p / "enc1", h, h, Default::default()))
                .add_fn(|x| x.relu())
                .add(nn::linear(p / "enc2", h, h, Default::default())),
            dec_r: nn::linear(p / "dec_r", h, hd, Default::default()),
            dec_t: nn::linear(p / "dec_t", tf, hd, nobias),
            dec: nn::seq()
                .add_fn(|x| x.relu())
                .add(nn::linear(p / "dec1", hd, hd, Default::default()))
                .add_fn(|x| x.relu())
                .add(nn::linear(p / "dec2", hd, hd, Default::default()))
                .add_fn(|x| x.relu())
                .add(nn::linear(p / "dec3", hd, 2 * d, Default::default())),
            dof: d,
        }
    }

    /// Latent from the condition-only observation: `c` [B, C] -> [B, H].
    fn latent_condition(&self, c: &Tensor) -> Tensor {
        self.enc.forward(&self.enc_c.forward(c))
    }

    /// Latent from the condition plus joint observations `obs` [B, K, tf + D + 1].
    fn latent_observed(&self, c: &Tensor, obs: &Tensor) -> Tensor {
        let hc = self.enc_c.forward(c).unsqueeze(1); // [B, 1, H]
        let ho = &hc + self.enc_obs.forward(obs); // [B, K, H]
        let all = Tensor::cat(&[hc, ho], 1);
        self.enc.forward(&all).mean_dim(1, false, Kind::Float)
    }

    /// Decoder: latent [B, H], t [B, T, 1] -> [B, T, 2D] (mean, log-std).
    fn decode(&self, r: &Tensor, t: &Tensor) -> Tensor {
        let h = self.dec_r.forward(r).unsqueeze(1) + self.dec_t.forward(&time_features(t));
        let out = self.dec.forward(&h);
        let mean = out.narrow(-1, 0, self.dof);
        let raw = out.narrow(-1, self.dof, self.dof);
        let std = raw.softplus() + 1e-4;
        Tensor::cat(&[mean, std.log()], -1)
    }

    /// The contract's forward.
    fn forward(&self, c: &Tensor, t: &Tensor) -> Tensor {
        self.decode(&self.latent_condition(c), t)
    }
}

fn train_inner(
    data: &Data<'_>,
    config: &CnmpConfig,
    dir: &Path,
    progress: &mut dyn FnMut(&Progress),
) -> Result<(), Failure> {
    tch::manual_seed(config.seed as i64);
    let mut rng = SplitMix::new(config.seed ^ 0x5EED_C0DE);
    let (c_dim, d) = (data.conditions as i64, data.dof as i64);
    let spans: Vec<(usize, usize)> = data.spans.chunks_exact(2).map(|s| (s[0], s[1])).collect();
    if spans.is_empty() {
        return Err(Failure::NoSpans);
    }
    let frames = data.t.len() as i64;
    let t_all = Tensor::f_from_slice(data.t)?.f_view([frames, 1])?;
    let q_all = Tensor::f_from_slice(data.q)?.f_view([frames, d])?;
    let c_all = Tensor::f_from_slice(data.c)?.f_view([spans.len() as i64, c_dim])?;

    let mut vs = nn::VarStore::new(Device::Cpu);
    let net = Cnmp::new(&vs.root(), c_dim, d, config.hidden, config.decoder_hidden);
    let mut opt = nn::AdamW {
        wd: config.weight_decay,
        ..Default::default()
    }
    .build(&vs, config.lr)?;
    let (b, nt) = (config.batch, config.targets);
    let (mut acc_loss, mut acc_mae, mut acc_n) = (0.0, 0.0, 0usize);
    for it in 0..config.iterations {
        let frac = it as f64 / config.iterations.max(1) as f64;
        opt.set_lr(config.lr * (0.1 + 0.9 * 0.5 * (1.0 + (std::f64::consts::PI * frac).cos())));
        // Sample episodes, target frames and (maybe) observation frames.
        let n_obs = if rng.uniform() < 0.5 {
            0
        } else {
            1 + (rng.uniform() * 3.0) as usize
        };
        let mut eps = Vec::with_capacity(b);
        let mut tgt = Vec::with_capacity(b * nt);
        let mut obs = Vec::with_capacity(b * n_obs);
        for _ in 0..b {
            let e = ((rng.uniform() * spans.len() as f64) as usize).min(spans.len() - 1);
            let (start, len) = spans[e];
            eps.push(e as i64);
            for _ in 0..nt {
                tgt.push((start + ((rng.uniform() * len as f64) as usize).min(len - 1)) as i64);
            }
            for _ in 0..n_obs {
                obs.push((start + ((rng.uniform() * len as f64) as usize).min(len - 1)) as i64);
            }
        }
        let mut c = c_all.index_select(0, &Tensor::from_slice(&eps));
        if config.condition_noise > 0.0 {
            // Box-Muller from our own sampler keeps training deterministic under the seed.
            let noise: Vec<f32> = (0..b * c_dim as usize)
                .map(|_| {
                    let (u1, u2) = (rng.uniform().max(1e-12), rng.uniform());
                    ((-2.0 * u1.ln()).sqrt()
                        * (2.0 * std::f64::consts::PI * u2).cos()
                        * config.condition_noise) as f32
                })
                .collect();
            c += Tensor::from_slice(&noise).view([b as i64, c_dim]);
        }
        let tgt = Tensor::from_slice(&tgt);
        let t_t = t_all.index_select(0, &tgt).view([b as i64, nt as i64, 1]);
        let q_t = q_all.index_select(0, &tgt).view([b as i64, nt as i64, d]);
        let r = if n_obs == 0 {
            net.latent_condition(&c)
        } else {
            let oi = Tensor::from_slice(&obs);
            let t_o = t_all.index_select(0, &oi).view([b as i64, n_obs as i64, 1]);
            let q_o = q_all.index_select(0, &oi).view([b as i64, n_obs as i64, d]);
            let m = Tensor::ones([b as i64, n_obs as i64, 1], (Kind::Float, Device::Cpu));
            let o = Tensor::cat(&[time_features(&t_o), q_o, m], -1);
            net.latent_observed(&c, &o)
        };
        let out = net.decode(&r, &t_t);
        let mean = out.narrow(-1, 0, d);
        let logstd = out.narrow(-1, d, d);
        let z = (&q_t - &mean) * (-&logstd).exp();
        let nll = (&z * &z * 0.5 + &logstd).mean(Kind::Float);
        opt.backward_step_clip_norm(&nll, 10.0);
        acc_loss += nll.double_value(&[]);
        acc_mae += (&q_t - &mean).abs().mean(Kind::Float).double_value(&[]);
        acc_n += 1;
        if (it + 1) % 100 == 0 || it + 1 == config.iterations {
            progress(&Progress {
                iteration: it + 1,
                iterations: config.iterations,
                loss: acc_loss / acc_n as f64,
                mae: acc_mae / acc_n as f64,
            });
            (acc_loss, acc_mae, acc_n) = (0.0, 0.0, 0);
        }
    }
    // Tracing records parameters as constants, which must not require grad.
    vs.freeze();
    export(&net, c_dim, dir)
}

fn export(net: &Cnmp, c_dim: i64, dir: &Path) -> Result<(), Failure> {
    let _guard = tch::no_grad_guard();
    let c0 = Tensor::zeros([2, c_dim], (Kind::Float, Device::Cpu));
    let t0 = Tensor::linspace(0.0, 1.0, 10, (Kind::Float, Device::Cpu)).view([2, 5, 1]);
    let mut closure = |inputs: &[Tensor]| vec![net.forward(&inputs[0], &inputs[1])];
    let module = CModule::create_by_tracing("SutureCnmp", "forward", &[c0, t0], &mut closure)?;
    std::fs::create_dir_all(dir).map_err(|e| Failure::Io(dir.to_owned(), e))?;
    let path = dir.join("model.pt");
    module.save(&path)?;
    // The traced graph must not have baked in the tracing shapes: check another B and T.
    let c1 = Tensor::randn([3, c_dim], (Kind::Float, Device::Cpu));
    let t1 = Tensor::rand([3, 17, 1], (Kind::Float, Device::Cpu));
    let direct = net.forward(&c1, &t1);
    let loaded = CModule::load(&path)?;
    let traced = loaded.forward_ts(&[&c1, &t1])?;
    let diff = (direct - traced).abs().max().double_value(&[]);
    if diff.is_nan() || diff > 1e-5 {
        return Err(Failure::Diverged(path, diff));
    }
    Ok(())
}
