//! TorchScript models through tch (feature `torch`) and CNMP training.
//!
//! [`TorchScriptModel`] runs any module meeting the contract
//! `forward(c: f32[B, C], t: f32[B, T, 1]) -> f32[B, T, D] | f32[B, T, 2D]` on the CPU.
//!
//! [`train_cnmp`] trains a conditional neural movement primitive (Seker et al., RSS 2019): an
//! encoder maps observations `(c, t_obs, q_obs, m)` to latents that are averaged, and a decoder
//! maps `(latent, t)` to a mean and a standard deviation, trained by Gaussian negative
//! log-likelihood with Adam. Every observation set holds the condition-only observation
//! `(c, 0, 0, m = 0)`; half of the batches add 1-3 joint observations `(c, t_i, q_i, m = 1)`
//! from the same demonstration. The exported TorchScript `forward(c, t)` encodes the
//! condition-only observation, which is what the contract feeds. Time enters as
//! `[t, sin(k pi t), cos(k pi t)]`, k = 1..4. Training is deterministic for a given `--seed` (one
//! libtorch thread, our own sampler).

use std::path::Path;

use tch::nn::{self, Module, OptimizerConfig};
use tch::{CModule, Device, Kind, Tensor};

use crate::model::{Workspace, check_args, denormalize, next_model_id};
use crate::synth::SplitMix;
use crate::{Backend, Dataset, Error, Manifest, OutputKind, Result, TrajectoryModel};

/// A TorchScript model on the CPU.
#[derive(Debug)]
pub struct TorchScriptModel {
    manifest: Manifest,
    module: CModule,
    path: std::path::PathBuf,
    id: u64,
}

impl TorchScriptModel {
    /// Loads `dir/<manifest.file>` with libtorch.
    ///
    /// # Errors
    /// [`Error::Model`] when libtorch cannot load it, [`Error::Manifest`] for another backend.
    pub fn load(dir: &Path, manifest: Manifest) -> Result<Self> {
        manifest.validate()?;
        if manifest.backend != Backend::Torchscript {
            return Err(Error::Manifest("backend is not torchscript".into()));
        }
        let path = dir.join(&manifest.file);
        let mut module = CModule::load_on_device(&path, Device::Cpu).map_err(|e| Error::Model {
            path: path.clone(),
            reason: format!("libtorch could not load it: {e}"),
        })?;
        module.f_set_eval().map_err(|e| Error::Model {
            path: path.clone(),
            reason: format!("libtorch: {e}"),
        })?;
        Ok(TorchScriptModel {
            manifest,
            module,
            path,
            id: next_model_id(),
        })
    }

    /// Runs `forward` on raw normalised inputs: `c` is `B x C`, `t` is `B x T` (row-major);
    /// returns the output `B x T x K` flattened, and K.
    ///
    /// # Errors
    /// [`Error::Model`] for a forward failure or an output shape other than `[B, T, D|2D]`.
    pub fn forward_raw(&self, c: &[f32], t: &[f32], batch: usize) -> Result<(Vec<f32>, usize)> {
        let cn = self.manifest.conditions();
        let steps = t.len() / batch.max(1);
        let ct = Tensor::f_from_slice(c)?.f_view([batch as i64, cn as i64])?;
        let tt = Tensor::f_from_slice(t)?.f_view([batch as i64, steps as i64, 1])?;
        let out = self.run(&ct, &tt, batch, steps)?;
        let k = out.size().last().copied().unwrap_or(0) as usize;
        let mut buf = vec![0f32; batch * steps * k];
        out.f_copy_data(&mut buf, batch * steps * k)?;
        Ok((buf, k))
    }

    fn run(&self, c: &Tensor, t: &Tensor, batch: usize, steps: usize) -> Result<Tensor> {
        let out = tch::no_grad(|| self.module.forward_ts(&[c, t])).map_err(|e| Error::Model {
            path: self.path.clone(),
            reason: format!("forward(c, t) failed: {e}"),
        })?;
        let d = self.manifest.dof;
        let k = match self.manifest.output {
            OutputKind::Mean => d,
            OutputKind::MeanLogstd => 2 * d,
        };
        let size = out.size();
        if size != [batch as i64, steps as i64, k as i64] {
            return Err(Error::Model {
                path: self.path.clone(),
                reason: format!(
                    "forward returned shape {size:?}, the manifest ({:?}, dof {d}) needs [{batch}, {steps}, {k}]",
                    self.manifest.output
                ),
            });
        }
        let out = out.f_to_kind(Kind::Float)?.f_contiguous()?;
        Ok(out)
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
        self.manifest.normalize_condition(condition, &mut ws.c);
        ws.f32_buf.clear();
        ws.f32_buf.extend(ws.c.iter().map(|&x| x as f32));
        let ct = Tensor::f_from_slice(&ws.f32_buf)?.f_view([1, cn as i64])?;
        ws.f32_buf.clear();
        ws.f32_buf.extend(t.iter().map(|&x| x as f32));
        let tt = Tensor::f_from_slice(&ws.f32_buf)?.f_view([1, steps as i64, 1])?;
        let out = self.run(&ct, &tt, 1, steps)?;
        let k = out.size()[2] as usize;
        ws.f32_buf.resize(steps * k, 0.0);
        out.f_copy_data(&mut ws.f32_buf, steps * k)?;
        for (row, o) in q.chunks_exact_mut(d).zip(ws.f32_buf.chunks_exact(k)) {
            for (x, y) in row.iter_mut().zip(o) {
                *x = f64::from(*y);
            }
        }
        let std = match std {
            Some(s) => {
                if k == 2 * d {
                    for (row, o) in s.chunks_exact_mut(d).zip(ws.f32_buf.chunks_exact(k)) {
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

/// CNMP training options.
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

/// Progress of CNMP training, reported every few iterations.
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

/// Trains a CNMP on `data`, writes `model.pt` (TorchScript) and `model.json` into `dir`, and
/// returns the manifest. `progress` is called every 100 iterations.
///
/// # Errors
/// [`Error::Dataset`] for too few demonstrations, [`Error::Torch`], [`Error::Io`].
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
    let threads = tch::get_num_threads();
    tch::set_num_threads(1);
    let result = train_inner(data, config, dir, &manifest, &mut progress);
    tch::set_num_threads(threads);
    result?;
    manifest.save(&dir.join("model.json"))?;
    Ok(manifest)
}

fn train_inner(
    data: &Dataset,
    config: &CnmpConfig,
    dir: &Path,
    manifest: &Manifest,
    progress: &mut dyn FnMut(&Progress),
) -> Result<()> {
    tch::manual_seed(config.seed as i64);
    let mut rng = SplitMix::new(config.seed ^ 0x5EED_C0DE);
    let (c_dim, d) = (data.conditions() as i64, data.dof as i64);
    let norm = &manifest.normalization;
    // Flatten every frame: t [N], q [N, D] normalised; conditions [E, C] normalised.
    let mut t_all = Vec::new();
    let mut q_all = Vec::new();
    let mut c_all = Vec::new();
    let mut spans = Vec::new();
    for demo in &data.demos {
        spans.push((t_all.len(), demo.len()));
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
    let frames = t_all.len() as i64;
    let t_all = Tensor::f_from_slice(&t_all)?.f_view([frames, 1])?;
    let q_all = Tensor::f_from_slice(&q_all)?.f_view([frames, d])?;
    let c_all = Tensor::f_from_slice(&c_all)?.f_view([data.demos.len() as i64, c_dim])?;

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

fn export(net: &Cnmp, c_dim: i64, dir: &Path) -> Result<()> {
    let _guard = tch::no_grad_guard();
    let c0 = Tensor::zeros([2, c_dim], (Kind::Float, Device::Cpu));
    let t0 = Tensor::linspace(0.0, 1.0, 10, (Kind::Float, Device::Cpu)).view([2, 5, 1]);
    let mut closure = |inputs: &[Tensor]| vec![net.forward(&inputs[0], &inputs[1])];
    let module = CModule::create_by_tracing("SutureCnmp", "forward", &[c0, t0], &mut closure)?;
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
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
        return Err(Error::Model {
            path,
            reason: format!("traced module differs from the network by {diff} on new shapes"),
        });
    }
    Ok(())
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
        // A module returning [B, T, 1] for a 10-DOF manifest.
        let c0 = Tensor::zeros([1, 4], (Kind::Float, Device::Cpu));
        let t0 = Tensor::zeros([1, 3, 1], (Kind::Float, Device::Cpu));
        let mut f = |x: &[Tensor]| vec![&x[1] * 2.0];
        let m = CModule::create_by_tracing("Bad", "forward", &[c0, t0], &mut f).unwrap();
        let dir = tmp.path().join("bad");
        std::fs::create_dir_all(&dir).unwrap();
        m.save(dir.join("model.pt")).unwrap();
        crate::train::manifest_for(
            &data,
            Backend::Torchscript,
            OutputKind::Mean,
            "model.pt",
            "t",
        )
        .save(&dir.join("model.json"))
        .unwrap();
        let e = crate::load_validated(&dir, None).unwrap_err().to_string();
        assert!(e.contains("forward returned shape [1, 64, 1]"), "{e}");
        // Garbage file.
        std::fs::write(dir.join("model.pt"), b"nope").unwrap();
        let e = crate::load_validated(&dir, None).unwrap_err().to_string();
        assert!(e.contains("libtorch could not load it"), "{e}");
    }
}
