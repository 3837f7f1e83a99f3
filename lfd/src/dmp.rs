//! Goal-conditioned discrete DMP, native Rust.
//!
//! Per joint, in normalised time `s` in [0, 1] (tau = 1) and the manifest's normalised units,
//! the formulation of Pastor et al. (ICRA 2009), which does not blow up when goal ~ start:
//!
//! ```text
//! z' = K (g - y) - D z - K (g - y0) x + K f(x),   y' = z,   x = exp(-alpha_x s)
//! f(x) = sum_i psi_i(x) w_i x / sum_i psi_i(x),   psi_i = exp(-h_i (x - c_i)^2)
//! ```
//!
//! with `D = 2 sqrt(K)` (critical damping). The start `y0`, the goal `g` and the forcing weights
//! `w` are affine in the normalised condition: each demonstration gets its own least-squares
//! forcing fit, then start, goal and weights are regressed on `[c; 1]` over the demonstrations
//! (with a single shared shape the DMP could only move its end points). Integration is RK4 with steps of at most
//! `max_step` between the requested times; the canonical phase is evaluated in closed form.

use std::path::Path;

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::model::{Workspace, check_args, denormalize, next_model_id, read_params, write_params};
use crate::{Dataset, Error, Manifest, Result, TrajectoryModel};

/// DMP fitting options.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DmpConfig {
    /// Number of forcing basis functions.
    pub n_basis: usize,
    /// Spring constant K (per unit normalised time squared).
    pub k: f64,
    /// Canonical decay alpha_x.
    pub alpha_x: f64,
    /// Ridge factor of the forcing fit.
    pub ridge: f64,
    /// Largest RK4 step in normalised time.
    pub max_step: f64,
}

impl Default for DmpConfig {
    fn default() -> Self {
        DmpConfig {
            n_basis: 30,
            k: 400.0,
            alpha_x: 8.0,
            ridge: 1e-8,
            max_step: 1e-3,
        }
    }
}

/// The DMP parameter file (`model.dmp.json`), normalised units.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DmpParams {
    /// Spring constant K.
    pub k: f64,
    /// Damping D.
    pub damping: f64,
    /// Canonical decay alpha_x.
    pub alpha_x: f64,
    /// Basis centres in phase x (length N).
    pub centers: Vec<f64>,
    /// Basis widths h (length N).
    pub widths: Vec<f64>,
    /// `(dof * N) x (C + 1)` row-major: forcing weight `d * N + n` = row · `[c; 1]`.
    pub weight_map: Vec<f64>,
    /// `dof x (C + 1)` row-major: start `y0_d` = row · `[c; 1]`.
    pub start_map: Vec<f64>,
    /// `dof x (C + 1)` row-major: goal `g_d` = row · `[c; 1]`.
    pub goal_map: Vec<f64>,
    /// Largest RK4 step in normalised time.
    pub max_step: f64,
}

/// A goal-conditioned DMP ready to generate.
#[derive(Debug, Clone)]
pub struct Dmp {
    manifest: Manifest,
    params: DmpParams,
    id: u64,
}

impl DmpParams {
    /// Centres equally spaced in time (`c_i = exp(-alpha_x i / (N - 1))`) and widths from the
    /// spacing, with zero weights and maps.
    pub fn basis(
        n_basis: usize,
        k: f64,
        alpha_x: f64,
        max_step: f64,
        dof: usize,
        c: usize,
    ) -> Self {
        let centers: Vec<f64> = (0..n_basis)
            .map(|i| (-alpha_x * i as f64 / (n_basis.saturating_sub(1).max(1)) as f64).exp())
            .collect();
        let widths = (0..n_basis)
            .map(|i| {
                let j = if i + 1 < n_basis {
                    i + 1
                } else {
                    i.saturating_sub(1)
                };
                let gap = (centers[i] - centers[j]).abs().max(1e-6);
                1.0 / (0.55 * gap).powi(2)
            })
            .collect();
        DmpParams {
            k,
            damping: 2.0 * k.sqrt(),
            alpha_x,
            centers,
            widths,
            weight_map: vec![0.0; dof * n_basis * (c + 1)],
            start_map: vec![0.0; dof * (c + 1)],
            goal_map: vec![0.0; dof * (c + 1)],
            max_step,
        }
    }

    /// Forcing features at phase `x` into `out` (length N): `psi_i x / sum psi`.
    fn features(&self, x: f64, out: &mut [f64]) {
        let mut sum = 0.0;
        for ((o, c), h) in out.iter_mut().zip(&self.centers).zip(&self.widths) {
            *o = (-h * (x - c) * (x - c)).exp();
            sum += *o;
        }
        let s = x / sum.max(1e-300);
        for o in out.iter_mut() {
            *o *= s;
        }
    }
}

impl Dmp {
    /// Builds a DMP from a manifest and parameters, checking sizes.
    ///
    /// # Errors
    /// [`Error::Manifest`], [`Error::Model`] when sizes disagree or values are not finite.
    pub fn new(manifest: Manifest, params: DmpParams) -> Result<Self> {
        manifest.validate()?;
        if manifest.backend != crate::Backend::Dmp {
            return Err(Error::Manifest("backend is not dmp".into()));
        }
        let (d, n, c) = (manifest.dof, params.centers.len(), manifest.conditions());
        let bad = |reason: String| Error::Model {
            path: manifest.file.clone().into(),
            reason,
        };
        for (what, len, expected) in [
            ("widths", params.widths.len(), n),
            ("weight_map", params.weight_map.len(), d * n * (c + 1)),
            ("start_map", params.start_map.len(), d * (c + 1)),
            ("goal_map", params.goal_map.len(), d * (c + 1)),
        ] {
            if len != expected {
                return Err(bad(format!("{what} has {len} values, expected {expected}")));
            }
        }
        if n == 0
            || params.max_step <= 0.0
            || params.max_step > 0.1
            || params.k <= 0.0
            || params
                .centers
                .iter()
                .chain(&params.widths)
                .chain(&params.weight_map)
                .chain(&params.start_map)
                .chain(&params.goal_map)
                .chain([
                    &params.k,
                    &params.damping,
                    &params.alpha_x,
                    &params.max_step,
                ])
                .any(|x| !x.is_finite())
        {
            return Err(bad(
                "n_basis 0, max_step outside (0, 0.1], K <= 0 or a non-finite value".into(),
            ));
        }
        Ok(Dmp {
            manifest,
            params,
            id: next_model_id(),
        })
    }

    /// Loads the parameter file named by `manifest.file` from `dir`.
    ///
    /// # Errors
    /// [`Error::Io`], [`Error::Model`].
    pub fn load(dir: &Path, manifest: Manifest) -> Result<Self> {
        let params: DmpParams = read_params(dir, &manifest)?;
        Self::new(manifest, params)
    }

    /// Writes `model.json` and the parameter file into `dir`.
    ///
    /// # Errors
    /// [`Error::Io`].
    pub fn save(&self, dir: &Path) -> Result<()> {
        write_params(dir, &self.manifest, &self.params)
    }

    /// The parameters.
    pub fn params(&self) -> &DmpParams {
        &self.params
    }

    /// Fits a goal-conditioned DMP to `data` (manifest backend `dmp`).
    ///
    /// # Errors
    /// [`Error::Dataset`] with fewer than 2 demonstrations, [`Error::Fit`].
    pub fn fit(data: &Dataset, manifest: Manifest, config: &DmpConfig) -> Result<Self> {
        let (dof, c, nb) = (data.dof, data.conditions(), config.n_basis);
        let e = data.demos.len();
        if e < 2 {
            return Err(Error::Dataset(format!(
                "DMP needs >= 2 demonstrations, got {e}"
            )));
        }
        let mut params = DmpParams::basis(nb, config.k, config.alpha_x, config.max_step, dof, c);
        let norm = &manifest.normalization;
        let (k, damp, ax) = (params.k, params.damping, params.alpha_x);
        let mut x = DMatrix::<f64>::zeros(e, c + 1);
        // Per demonstration: start, goal, forcing weights (d * nb + n), side by side.
        let mut wall = DMatrix::<f64>::zeros(e, dof * (2 + nb));
        let mut f = vec![0.0; nb];
        for (k_demo, demo) in data.demos.iter().enumerate() {
            let n = demo.len();
            if n < 3 {
                return Err(Error::Dataset(format!(
                    "episode {} has < 3 frames",
                    demo.episode
                )));
            }
            let y = |i: usize, d: usize| (demo.q[i * dof + d] - norm.q_mean[d]) / norm.q_std[d];
            let mut feat = DMatrix::<f64>::zeros(n, nb);
            let mut target = DMatrix::<f64>::zeros(n, dof);
            for i in 0..n {
                let xs = (-ax * demo.t[i]).exp();
                params.features(xs, &mut f);
                for (j, v) in f.iter().enumerate() {
                    feat[(i, j)] = *v;
                }
                // Derivatives of the parabola through three neighbouring frames.
                let a = i.saturating_sub(1).min(n - 3);
                let (m, b) = (a + 1, a + 2);
                let (h1, h2) = (demo.t[m] - demo.t[a], demo.t[b] - demo.t[m]);
                for d in 0..dof {
                    let (ya, ym, yb) = (y(a, d), y(m, d), y(b, d));
                    let (vel, acc) = if h1 > 0.0 && h2 > 0.0 {
                        let acc = 2.0 * ((yb - ym) / h2 - (ym - ya) / h1) / (h1 + h2);
                        let vel_m = (yb - ya) / (h1 + h2) + acc * (h1 - h2) / 2.0;
                        (vel_m + acc * (demo.t[i] - demo.t[m]), acc)
                    } else {
                        (0.0, 0.0)
                    };
                    let (g, y0) = (y(n - 1, d), y(0, d));
                    target[(i, d)] = (acc + damp * vel) / k - (g - y(i, d)) + (g - y0) * xs;
                }
            }
            let a = feat.transpose() * &feat + DMatrix::identity(nb, nb) * config.ridge;
            let w = a
                .cholesky()
                .ok_or_else(|| {
                    Error::Fit(format!("episode {}: forcing fit singular", demo.episode))
                })?
                .solve(&(feat.transpose() * &target)); // nb x dof
            for d in 0..dof {
                wall[(k_demo, d)] = y(0, d);
                wall[(k_demo, dof + d)] = y(n - 1, d);
                for j in 0..nb {
                    wall[(k_demo, 2 * dof + d * nb + j)] = w[(j, d)];
                }
            }
            for j in 0..c {
                x[(k_demo, j)] =
                    (demo.condition[j] - norm.condition_mean[j]) / norm.condition_std[j];
            }
            x[(k_demo, c)] = 1.0;
        }
        let xtx = x.transpose() * &x + DMatrix::identity(c + 1, c + 1) * 1e-9;
        let b = xtx
            .cholesky()
            .ok_or_else(|| Error::Fit("condition regression singular".into()))?
            .solve(&(x.transpose() * &wall)); // (c + 1) x dof * (2 + nb)
        for j in 0..=c {
            for d in 0..dof {
                params.start_map[d * (c + 1) + j] = b[(j, d)];
                params.goal_map[d * (c + 1) + j] = b[(j, dof + d)];
            }
            for r in 0..dof * nb {
                params.weight_map[r * (c + 1) + j] = b[(j, 2 * dof + r)];
            }
        }
        Self::new(manifest, params)
    }
}

impl TrajectoryModel for Dmp {
    fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    fn workspace(&self) -> Workspace {
        let mut ws = Workspace::new(self.id);
        let (d, c, n) = (
            self.manifest.dof,
            self.manifest.conditions(),
            self.params.centers.len(),
        );
        ws.c = vec![0.0; c + 1];
        // y, z, y0, g, f0, fm, f1, then the weights (d * n)
        ws.a = vec![0.0; 7 * d + d * n];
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
        let p = &self.params;
        let (dof, c, nb) = (
            self.manifest.dof,
            self.manifest.conditions(),
            p.centers.len(),
        );
        self.manifest.normalize_condition(condition, &mut ws.c[..c]);
        ws.c[c] = 1.0;
        let (state, rest) = ws.a.split_at_mut(2 * dof);
        let (y, z) = state.split_at_mut(dof);
        let (ends, forces) = rest.split_at_mut(2 * dof);
        let (y0, g) = ends.split_at_mut(dof);
        let (f0, rest) = forces.split_at_mut(dof);
        let (fm, rest) = rest.split_at_mut(dof);
        let (f1, weights) = rest.split_at_mut(dof);
        let feat = &mut ws.b[..nb];
        let affine = |map: &[f64], d: usize, cv: &[f64]| -> f64 {
            map[d * (c + 1)..(d + 1) * (c + 1)]
                .iter()
                .zip(cv)
                .map(|(a, b)| a * b)
                .sum()
        };
        for d in 0..dof {
            y0[d] = affine(&p.start_map, d, &ws.c);
            g[d] = affine(&p.goal_map, d, &ws.c);
            y[d] = y0[d];
            z[d] = 0.0;
        }
        for (r, w) in weights.iter_mut().enumerate() {
            *w = affine(&p.weight_map, r, &ws.c);
        }
        let weights = &*weights;
        let forcing = |s: f64, feat: &mut [f64], out: &mut [f64]| {
            p.features((-p.alpha_x * s).exp(), feat);
            for (d, o) in out.iter_mut().enumerate() {
                *o = weights[d * nb..(d + 1) * nb]
                    .iter()
                    .zip(feat.iter())
                    .map(|(w, f)| w * f)
                    .sum();
            }
        };
        let (k, damp) = (p.k, p.damping);
        let mut s = 0.0;
        forcing(s, feat, f0);
        for (i, &target) in t.iter().enumerate() {
            let steps = ((target - s) / p.max_step).ceil() as usize;
            let h = if steps > 0 {
                (target - s) / steps as f64
            } else {
                0.0
            };
            for _ in 0..steps {
                let (x0, xm, x1) = (
                    (-p.alpha_x * s).exp(),
                    (-p.alpha_x * (s + 0.5 * h)).exp(),
                    (-p.alpha_x * (s + h)).exp(),
                );
                forcing(s + 0.5 * h, feat, fm);
                forcing(s + h, feat, f1);
                for d in 0..dof {
                    let (gd, dg) = (g[d], g[d] - y0[d]);
                    let acc = |yy: f64, zz: f64, f: f64, x: f64| {
                        k * (gd - yy) - damp * zz - k * dg * x + k * f
                    };
                    let (yd, zd) = (y[d], z[d]);
                    let k1y = zd;
                    let k1z = acc(yd, zd, f0[d], x0);
                    let k2y = zd + 0.5 * h * k1z;
                    let k2z = acc(yd + 0.5 * h * k1y, zd + 0.5 * h * k1z, fm[d], xm);
                    let k3y = zd + 0.5 * h * k2z;
                    let k3z = acc(yd + 0.5 * h * k2y, zd + 0.5 * h * k2z, fm[d], xm);
                    let k4y = zd + h * k3z;
                    let k4z = acc(yd + h * k3y, zd + h * k3z, f1[d], x1);
                    y[d] = yd + h / 6.0 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y);
                    z[d] = zd + h / 6.0 * (k1z + 2.0 * k2z + 2.0 * k3z + k4z);
                }
                f0.copy_from_slice(f1);
                s += h;
            }
            s = target;
            q[i * dof..(i + 1) * dof].copy_from_slice(y);
        }
        let mut std = std;
        if let Some(s) = std.as_deref_mut() {
            s.fill(0.0);
        }
        denormalize(&self.manifest, q, std);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{linear_dataset, manifest_for_test};

    fn zero_force_model(k: f64, alpha_x: f64, y0: f64, g: f64) -> Dmp {
        let data = linear_dataset(4, 0.3, 3, 10);
        let mut manifest = manifest_for_test(&data, crate::Backend::Dmp);
        manifest.dof = 1;
        manifest.joint_names.truncate(1);
        manifest.normalization = crate::Normalization::identity(manifest.conditions(), 1);
        let c = manifest.conditions();
        let mut p = DmpParams::basis(10, k, alpha_x, 1e-3, 1, c);
        p.start_map[c] = y0;
        p.goal_map[c] = g;
        Dmp::new(manifest, p).unwrap()
    }

    /// With zero forcing, `e = y - g` solves `e'' + 2w e' + w^2 e = -K (g - y0) exp(-a s)`,
    /// `e(0) = y0 - g`, `e'(0) = 0`, whose closed form is
    /// `A exp(-a s) + (C1 + C2 s) exp(-w s)` with `A = -K dg / (a - w)^2`, `C1 = -dg - A`,
    /// `C2 = a A + w C1`.
    #[test]
    fn zero_forcing_matches_closed_form() {
        let (k, a, y0, g) = (400.0, 8.0, 0.3, -0.5);
        let model = zero_force_model(k, a, y0, g);
        let w: f64 = k.sqrt();
        let dg = g - y0;
        let amp = -k * dg / (a - w).powi(2);
        let c1 = -dg - amp;
        let c2 = a * amp + w * c1;
        let traj = model.generate(&[0.0, 0.0], 101).unwrap();
        for (s, q) in traj.t.iter().zip(&traj.q) {
            let e = amp * (-a * s).exp() + (c1 + c2 * s) * (-w * s).exp();
            assert!((q - (g + e)).abs() < 1e-9, "s={s}: {q} vs {}", g + e);
        }
    }

    #[test]
    fn start_equals_goal_stays_put() {
        let model = zero_force_model(400.0, 8.0, 0.25, 0.25);
        let traj = model.generate(&[0.0, 0.0], 50).unwrap();
        assert!(traj.q.iter().all(|q| (q - 0.25).abs() < 1e-12));
    }

    /// A rest-to-rest family affine in the condition is reproduced closely, also for a
    /// condition between the demonstrations; start and goal are exact.
    #[test]
    fn fit_reproduces_affine_rest_to_rest_family() {
        let data = crate::testutil::rest_to_rest_dataset(8, 400);
        let model = Dmp::fit(
            &data,
            manifest_for_test(&data, crate::Backend::Dmp),
            &DmpConfig::default(),
        )
        .unwrap();
        let truth = crate::testutil::rest_to_rest_dataset(9, 400);
        // Episode 8 is not in the training set: a new condition.
        for demo in [&data.demos[2], &truth.demos[8]] {
            let mut q = vec![0.0; demo.q.len()];
            let mut ws = model.workspace();
            model
                .generate_into(&demo.condition, &demo.t, &mut ws, &mut q, None)
                .unwrap();
            let rmse = (q
                .iter()
                .zip(&demo.q)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>()
                / q.len() as f64)
                .sqrt();
            assert!(rmse < 1e-3, "rmse {rmse}");
            let last = demo.len() - 1;
            for d in 0..3 {
                assert!((q[d] - demo.q[d]).abs() < 1e-9, "start {d}");
                assert!(
                    (q[last * 3 + d] - demo.q[last * 3 + d]).abs() < 1e-3,
                    "goal {d}"
                );
            }
        }
    }
}
