//! Shared test helpers.

use std::path::{Path, PathBuf};

use crate::promp::promp_basis;
use crate::{Backend, ConditionField, Dataset, Demo, Manifest, OutputKind};

/// Coefficient of the affine family used by [`linear_dataset`].
fn coef(d: usize, n: usize, j: usize) -> f64 {
    ((d * 7 + n * 3 + j * 5) as f64 * 0.37).sin() * 0.5
}

/// The exact trajectory of [`linear_dataset`] for condition `c` at times `t` (`T x dof`).
pub(crate) fn linear_truth(nb: usize, width: f64, c: &[f64], t: &[f64], dof: usize) -> Vec<f64> {
    let mut phi = vec![0.0; nb];
    let mut q = Vec::with_capacity(t.len() * dof);
    for &ti in t {
        promp_basis(ti, width, &mut phi);
        for d in 0..dof {
            let mut v = 0.0;
            for (n, p) in phi.iter().enumerate() {
                let w = coef(d, n, 0) + coef(d, n, 1) * c[0] + coef(d, n, 2) * c[1];
                v += p * w;
            }
            q.push(v);
        }
    }
    q
}

/// `episodes` 3-joint demonstrations exactly in the span of `nb` ProMP basis functions with
/// weights affine in a 2-D condition.
pub(crate) fn linear_dataset(nb: usize, width: f64, episodes: usize, frames: usize) -> Dataset {
    let dof = 3;
    let demos = (0..episodes)
        .map(|e| {
            let c = vec![(e as f64 * 0.77).sin(), (e as f64 * 1.31).cos()];
            let t = crate::uniform_times(frames);
            let q = linear_truth(nb, width, &c, &t, dof);
            Demo {
                episode: e as i64,
                t,
                q,
                tip: None,
                tip_rot: None,
                frame: None,
                condition: c,
                duration_s: 4.0,
            }
        })
        .collect();
    Dataset {
        primitive: "insert".into(),
        arm: "primary".into(),
        dof,
        joint_names: vec!["a".into(), "b".into(), "c".into()],
        space: crate::Space::Joint,
        frame: None,
        condition: vec![
            ConditionField {
                name: "insertion_x".into(),
                unit: "m".into(),
            },
            ConditionField {
                name: "insertion_y".into(),
                unit: "m".into(),
            },
        ],
        demos,
        sha256: "0".repeat(64),
        source: PathBuf::from("synthetic"),
    }
}

pub(crate) fn manifest_for_test(data: &Dataset, backend: Backend) -> Manifest {
    let (output, file) = match backend {
        Backend::Promp => (OutputKind::MeanLogstd, "model.promp.json"),
        Backend::Dmp => (OutputKind::Mean, "model.dmp.json"),
        Backend::Torchscript => (OutputKind::Mean, "model.pt"),
    };
    crate::train::manifest_for(data, backend, output, file, "test")
}

/// Fits a ProMP to `data` relabelled as `primitive`/`arm` and saves it in `dir`.
pub(crate) fn fit_promp_to_dir(data: &Dataset, primitive: &str, arm: &str, dir: &Path) {
    let mut d = data.clone();
    d.primitive = primitive.into();
    d.arm = arm.into();
    crate::train::train_native(&d, crate::Method::Promp, dir).unwrap();
}

/// `episodes` 3-joint rest-to-rest demonstrations (minimum-jerk move plus a mid-course bump)
/// whose start, goal and bump are affine in a 2-D condition: a DMP with affine maps represents
/// the family exactly (up to discretisation).
pub(crate) fn rest_to_rest_dataset(episodes: usize, frames: usize) -> Dataset {
    let mut d = linear_dataset(4, 0.3, episodes, frames);
    for demo in &mut d.demos {
        let c = demo.condition.clone();
        for (i, &s) in demo.t.iter().enumerate() {
            let mj = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s);
            let bump = (std::f64::consts::PI * s).sin().powi(2);
            for j in 0..3 {
                let jf = j as f64;
                let start = 0.1 * jf + 0.2 * c[0] - 0.1 * c[1];
                let goal = -0.3 + 0.25 * c[1] + 0.05 * jf * c[0];
                let b = 0.15 * (jf - 1.0) + 0.1 * c[0];
                demo.q[i * 3 + j] = start + (goal - start) * mj + b * bump;
            }
        }
    }
    d
}
