//! Contextual ProMP (Paraschos et al., NeurIPS 2013), native Rust.
//!
//! Each joint is `q_d(t) = phi(t)^T w_d` with `N` normalised Gaussian basis functions over the
//! normalised time (centres `n / (N - 1)`, width `width`). Per demonstration the weights are a
//! ridge fit; the weights are then regressed affinely on the normalised condition,
//! `w = M [c; 1]`, and the residual covariance `Sigma_d` (per joint, `N x N`) plus the basis-fit
//! noise give the standard deviation `sqrt(phi^T Sigma_d phi + sigma_d^2)`. Everything is in the
//! manifest's normalised units.

use std::path::Path;

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::model::{Workspace, check_args, denormalize, next_model_id, read_params, write_params};
use crate::{Dataset, Error, Manifest, Result, TrajectoryModel};

/// ProMP fitting options.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProMpConfig {
    /// Number of basis functions per joint.
    pub n_basis: usize,
    /// Gaussian width in normalised time (default: the centre spacing).
    pub width: Option<f64>,
    /// Ridge factor of the per-demonstration basis fit.
    pub ridge: f64,
    /// Ridge factor of the condition regression.
    pub ridge_condition: f64,
}

impl Default for ProMpConfig {
    fn default() -> Self {
        ProMpConfig {
            n_basis: 20,
            width: None,
            ridge: 1e-8,
            ridge_condition: 1e-6,
        }
    }
}

/// The ProMP parameter file (`model.promp.json`), normalised units.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProMpParams {
    /// Basis functions per joint, N.
    pub n_basis: usize,
    /// Gaussian width (normalised time).
    pub width: f64,
    /// `(dof * N) x (C + 1)` row-major: weight `d * N + n` = row · `[c; 1]`.
    pub weight_map: Vec<f64>,
    /// `dof` blocks of `N x N` row-major: residual covariance of each joint's weights.
    pub weight_cov: Vec<f64>,
    /// Per-joint observation noise variance.
    pub noise_var: Vec<f64>,
}

/// A contextual ProMP ready to generate.
#[derive(Debug, Clone)]
pub struct ProMp {
    manifest: Manifest,
    params: ProMpParams,
    id: u64,
}

/// Normalised Gaussian basis at time `t` into `out` (length N).
pub(crate) fn promp_basis(t: f64, width: f64, out: &mut [f64]) {
    let n = out.len();
    let spacing = 1.0 / (n.saturating_sub(1).max(1)) as f64;
    let inv = 1.0 / (2.0 * width * width);
    let mut sum = 0.0;
    for (i, o) in out.iter_mut().enumerate() {
        let d = t - i as f64 * spacing;
        *o = (-d * d * inv).exp();
        sum += *o;
    }
    let s = 1.0 / sum;
    for o in out.iter_mut() {
        *o *= s;
    }
}

impl ProMp {
    /// Builds a ProMP from a manifest and parameters, checking their sizes agree.
    ///
    /// # Errors
    /// [`Error::Manifest`] when the backend or output kind is wrong, [`Error::Model`] (with the
    /// path `<params>`) when the sizes disagree.
    pub fn new(manifest: Manifest, params: ProMpParams) -> Result<Self> {
        manifest.validate()?;
        if manifest.backend != crate::Backend::Promp {
            return Err(Error::Manifest("backend is not promp".into()));
        }
        let (d, n, c) = (manifest.dof, params.n_basis, manifest.conditions());
        let bad = |reason: String| Error::Model {
            path: manifest.file.clone().into(),
            reason,
        };
        if n < 2 {
            return Err(bad(format!("n_basis {n} < 2")));
        }
        if !(params.width.is_finite() && params.width > 0.0) {
            return Err(bad(format!("width {} must be > 0", params.width)));
        }
        for (what, len, expected) in [
            ("weight_map", params.weight_map.len(), d * n * (c + 1)),
            ("weight_cov", params.weight_cov.len(), d * n * n),
            ("noise_var", params.noise_var.len(), d),
        ] {
            if len != expected {
                return Err(bad(format!("{what} has {len} values, expected {expected}")));
            }
        }
        if params
            .weight_map
            .iter()
            .chain(&params.weight_cov)
            .chain(&params.noise_var)
            .any(|x| !x.is_finite())
        {
            return Err(bad("non-finite parameter".into()));
        }
        Ok(ProMp {
            manifest,
            params,
            id: next_model_id(),
        })
    }

    /// Loads the parameter file named by `manifest.file` from `dir`.
    ///
    /// # Errors
    /// [`Error::Io`], [`Error::Model`] (bad JSON or sizes).
    pub fn load(dir: &Path, manifest: Manifest) -> Result<Self> {
        let params: ProMpParams = read_params(dir, &manifest)?;
        Self::new(manifest, params)
    }

    /// Writes `model.json` and the parameter file into `dir` (created if needed).
    ///
    /// # Errors
    /// [`Error::Io`].
    pub fn save(&self, dir: &Path) -> Result<()> {
        write_params(dir, &self.manifest, &self.params)
    }

    /// The parameters.
    pub fn params(&self) -> &ProMpParams {
        &self.params
    }

    /// Fits a contextual ProMP to `data`. `manifest` supplies names, normalisation and
    /// provenance (see [`crate::train::manifest_for`]); its backend must be `promp`.
    ///
    /// # Errors
    /// [`Error::Dataset`] with fewer than 2 demonstrations, [`Error::Fit`] when a solve fails.
    pub fn fit(data: &Dataset, manifest: Manifest, config: &ProMpConfig) -> Result<Self> {
        let (dof, nb, c) = (data.dof, config.n_basis, data.conditions());
        let e = data.demos.len();
        if e < 2 {
            return Err(Error::Dataset(format!(
                "ProMP needs >= 2 demonstrations, got {e}"
            )));
        }
        let width = config
            .width
            .unwrap_or(1.0 / (nb.saturating_sub(1).max(1)) as f64);
        let norm = &manifest.normalization;
        let mut wall = DMatrix::<f64>::zeros(e, dof * nb);
        let mut x = DMatrix::<f64>::zeros(e, c + 1);
        let mut noise = vec![0.0; dof];
        let mut frames = 0usize;
        let mut phi_row = vec![0.0; nb];
        for (k, demo) in data.demos.iter().enumerate() {
            let t_len = demo.len();
            let mut phi = DMatrix::<f64>::zeros(t_len, nb);
            for (i, &t) in demo.t.iter().enumerate() {
                promp_basis(t, width, &mut phi_row);
                for (n, v) in phi_row.iter().enumerate() {
                    phi[(i, n)] = *v;
                }
            }
            let y = DMatrix::<f64>::from_fn(t_len, dof, |i, d| {
                (demo.q[i * dof + d] - norm.q_mean[d]) / norm.q_std[d]
            });
            let a = phi.transpose() * &phi + DMatrix::identity(nb, nb) * config.ridge;
            let chol = a.cholesky().ok_or_else(|| {
                Error::Fit(format!("episode {}: basis fit singular", demo.episode))
            })?;
            let w = chol.solve(&(phi.transpose() * &y)); // nb x dof
            let resid = &y - &phi * &w;
            for d in 0..dof {
                for n in 0..nb {
                    wall[(k, d * nb + n)] = w[(n, d)];
                }
                noise[d] += resid.column(d).norm_squared();
            }
            frames += t_len;
            for (j, (v, (m, s))) in demo
                .condition
                .iter()
                .zip(norm.condition_mean.iter().zip(&norm.condition_std))
                .enumerate()
            {
                x[(k, j)] = (v - m) / s;
            }
            x[(k, c)] = 1.0;
        }
        let xtx = x.transpose() * &x + DMatrix::identity(c + 1, c + 1) * config.ridge_condition;
        let chol = xtx
            .cholesky()
            .ok_or_else(|| Error::Fit("condition regression singular".into()))?;
        let b = chol.solve(&(x.transpose() * &wall)); // (c+1) x dof*nb
        let resid = &wall - &x * &b;
        let dofree = (e as f64 - (c + 1) as f64).max(1.0);
        let mut weight_cov = vec![0.0; dof * nb * nb];
        for d in 0..dof {
            let r = resid.columns(d * nb, nb);
            let cov = r.transpose() * r / dofree;
            for i in 0..nb {
                for j in 0..nb {
                    weight_cov[d * nb * nb + i * nb + j] =
                        cov[(i, j)] + if i == j { 1e-10 } else { 0.0 };
                }
            }
        }
        let mut weight_map = vec![0.0; dof * nb * (c + 1)];
        for row in 0..dof * nb {
            for j in 0..=c {
                weight_map[row * (c + 1) + j] = b[(j, row)];
            }
        }
        let noise_var = noise.iter().map(|s| s / frames.max(1) as f64).collect();
        Self::new(
            manifest,
            ProMpParams {
                n_basis: nb,
                width,
                weight_map,
                weight_cov,
                noise_var,
            },
        )
    }
}

impl TrajectoryModel for ProMp {
    fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    fn workspace(&self) -> Workspace {
        let mut ws = Workspace::new(self.id);
        let (d, n, c) = (
            self.manifest.dof,
            self.params.n_basis,
            self.manifest.conditions(),
        );
        ws.c = vec![0.0; c + 1];
        ws.a = vec![0.0; n * d];
        ws.b = vec![0.0; n];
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
        let (dof, nb, c) = (
            self.manifest.dof,
            self.params.n_basis,
            self.manifest.conditions(),
        );
        // Normalised condition with a trailing 1.
        self.manifest.normalize_condition(condition, &mut ws.c[..c]);
        ws.c[c] = 1.0;
        // Weights, stored basis-major (n * dof + d) so the time loop is an axpy over joints.
        for d in 0..dof {
            for n in 0..nb {
                let row =
                    &self.params.weight_map[(d * nb + n) * (c + 1)..(d * nb + n + 1) * (c + 1)];
                ws.a[n * dof + d] = row.iter().zip(&ws.c).map(|(a, b)| a * b).sum();
            }
        }
        // Basis cache: recomputed only when the time grid changes.
        if ws.grid.as_slice() != t {
            ws.grid.clear();
            ws.grid.extend_from_slice(t);
            ws.basis.resize(t.len() * nb, 0.0);
            for (i, &ti) in t.iter().enumerate() {
                promp_basis(ti, self.params.width, &mut ws.basis[i * nb..(i + 1) * nb]);
            }
        }
        // q (T x D) = basis (T x K) * a (K x D), row-major. The common joint counts get a kernel
        // with the row in registers (D known at compile time), the rest the generic loop.
        match dof {
            10 => basis_times_weights::<10>(&ws.basis, &ws.a, nb, q),
            7 => basis_times_weights::<7>(&ws.basis, &ws.a, nb, q),
            9 => basis_times_weights::<9>(&ws.basis, &ws.a, nb, q),
            _ => {
                for (row, phi) in q.chunks_exact_mut(dof).zip(ws.basis.chunks_exact(nb)) {
                    row.fill(0.0);
                    for (p, w) in phi.iter().zip(ws.a.chunks_exact(dof)) {
                        for (r, wv) in row.iter_mut().zip(w) {
                            *r += p * wv;
                        }
                    }
                }
            }
        }
        let std = match std {
            Some(s) => {
                for (srow, phi) in s.chunks_exact_mut(dof).zip(ws.basis.chunks_exact(nb)) {
                    for (d, sv) in srow.iter_mut().enumerate() {
                        let cov = &self.params.weight_cov[d * nb * nb..(d + 1) * nb * nb];
                        let mut v = self.params.noise_var[d];
                        for (i, pi) in phi.iter().enumerate() {
                            let crow = &cov[i * nb..(i + 1) * nb];
                            v += pi * crow.iter().zip(phi).map(|(a, b)| a * b).sum::<f64>();
                        }
                        *sv = v.max(0.0).sqrt();
                    }
                }
                Some(s)
            }
            None => None,
        };
        denormalize(&self.manifest, q, std);
        Ok(())
    }
}

/// `q = basis * a` for `D` joints: `basis` is `T x nb`, `a` is `nb x D`, `q` is `T x D`, all
/// row-major. Each output row is accumulated in a `[f64; D]` the compiler keeps in registers.
fn basis_times_weights<const D: usize>(basis: &[f64], a: &[f64], nb: usize, q: &mut [f64]) {
    for (row, phi) in q.chunks_exact_mut(D).zip(basis.chunks_exact(nb)) {
        let mut acc = [0.0f64; D];
        for (p, w) in phi.iter().zip(a.chunks_exact(D)) {
            for (r, wv) in acc.iter_mut().zip(w) {
                *r += p * wv;
            }
        }
        row.copy_from_slice(&acc);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::uniform_times;
    use crate::testutil::{linear_dataset, manifest_for_test};

    #[test]
    fn basis_is_a_partition_of_unity_peaking_at_centres() {
        let mut phi = vec![0.0; 5];
        for t in [0.0, 0.13, 0.5, 0.99, 1.0] {
            promp_basis(t, 0.25, &mut phi);
            assert!((phi.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        }
        promp_basis(0.5, 0.25, &mut phi);
        let argmax = phi
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .unwrap()
            .0;
        assert_eq!(argmax, 2);
        // Hand value: centres 0, .25, .5, .75, 1, width .25, t = .5 -> exp(-d^2/(2*.0625)).
        let raw: Vec<f64> = (0..5)
            .map(|i| (-(0.5 - 0.25 * i as f64).powi(2) / 0.125).exp())
            .collect();
        let s: f64 = raw.iter().sum();
        for (p, r) in phi.iter().zip(&raw) {
            assert!((p - r / s).abs() < 1e-15);
        }
    }

    /// Analytic case: trajectories that are exactly in the basis span and affine in the
    /// condition are reproduced exactly, also for conditions between the demonstrations.
    #[test]
    fn reproduces_affine_family_in_basis_span() {
        let nb = 6;
        let width = 0.2;
        let data = linear_dataset(nb, width, 8, 50);
        let manifest = manifest_for_test(&data, crate::Backend::Promp);
        let model = ProMp::fit(
            &data,
            manifest,
            &ProMpConfig {
                n_basis: nb,
                width: Some(width),
                ridge: 1e-12,
                ridge_condition: 1e-12,
            },
        )
        .unwrap();
        let c = [0.37, -0.21];
        let traj = model.generate(&c, 33).unwrap();
        let truth = crate::testutil::linear_truth(nb, width, &c, &traj.t, data.dof);
        for (a, b) in traj.q.iter().zip(&truth) {
            assert!((a - b).abs() < 1e-6, "{a} vs {b}");
        }
        // Residual covariance is ~0, so std is ~0.
        let std = traj.std.unwrap();
        assert!(std.iter().all(|s| *s < 1e-4), "{:?}", &std[..4]);
    }

    #[test]
    fn workspace_is_tied_to_model_and_lengths_checked() {
        let data = linear_dataset(6, 0.2, 4, 20);
        let m1 = ProMp::fit(
            &data,
            manifest_for_test(&data, crate::Backend::Promp),
            &ProMpConfig::default(),
        )
        .unwrap();
        let m2 = m1.clone();
        let m3 = ProMp::new(m1.manifest.clone(), m1.params.clone()).unwrap();
        let t = uniform_times(10);
        let mut q = vec![0.0; 10 * data.dof];
        let mut ws = m1.workspace();
        m2.generate_into(&[0.0, 0.0], &t, &mut ws, &mut q, None)
            .unwrap();
        assert!(matches!(
            m3.generate_into(&[0.0, 0.0], &t, &mut ws, &mut q, None),
            Err(Error::WorkspaceMismatch { .. })
        ));
        assert!(matches!(
            m1.generate_into(&[0.0], &t, &mut ws, &mut q, None),
            Err(Error::WrongLength {
                what: "condition",
                ..
            })
        ));
        assert!(matches!(
            m1.generate_into(
                &[0.0, 0.0],
                &[0.0, 0.5, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9],
                &mut ws,
                &mut q,
                None
            ),
            Err(Error::BadTime { index: 2, .. })
        ));
    }

    #[test]
    fn save_load_round_trip() {
        let data = linear_dataset(6, 0.2, 4, 20);
        let m = ProMp::fit(
            &data,
            manifest_for_test(&data, crate::Backend::Promp),
            &ProMpConfig::default(),
        )
        .unwrap();
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("insert/primary");
        m.save(&dir).unwrap();
        let manifest = Manifest::load(&dir.join("model.json")).unwrap();
        let back = ProMp::load(&dir, manifest).unwrap();
        assert_eq!(back.params, m.params);
        let a = m.generate(&[0.1, 0.2], 17).unwrap();
        let b = back.generate(&[0.1, 0.2], 17).unwrap();
        assert_eq!(a, b);
    }
}
