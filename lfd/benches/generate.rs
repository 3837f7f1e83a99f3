//! Generation time of a 4 s trajectory at 1 kHz (4000 x 10) per backend, and (feature `torch`,
//! `SUTURE_TORCH_PYTHON` set) the same `.pt` run from Python torch for comparison.
//!
//! Targets (issue 5): TorchScript CNMP <= 2 ms, ProMP <= 0.2 ms, Rust not slower than Python.

#![allow(clippy::unwrap_used, clippy::expect_used)] // bench setup: a failure should stop the run

use std::hint::black_box;

use criterion::Criterion;
use suture_lfd::{Dataset, Method, TrajectoryModel, synth, train};

fn setup() -> (tempfile::TempDir, Dataset) {
    let dir = tempfile::tempdir().expect("tempdir");
    let eps = synth::insert_episodes(40, 200, 1, 0.002);
    synth::write_export(&dir.path().join("insert.parquet"), &eps, 4.0).expect("export");
    let data = Dataset::load(dir.path(), "insert", "primary").expect("dataset");
    (dir, data)
}

fn bench_model(c: &mut Criterion, name: &str, model: &dyn TrajectoryModel, cond: &[f64]) {
    let dof = model.manifest().dof;
    let t = suture_lfd::uniform_times(4000);
    let mut ws = model.workspace();
    let mut q = vec![0.0; 4000 * dof];
    model
        .generate_into(cond, &t, &mut ws, &mut q, None)
        .expect("generate");
    c.bench_function(&format!("generate_4000x{dof}/{name}"), |b| {
        b.iter(|| {
            model
                .generate_into(black_box(cond), black_box(&t), &mut ws, &mut q, None)
                .expect("generate");
            black_box(&q);
        })
    });
}

fn main() {
    let mut c = Criterion::default().configure_from_args();
    let (tmp, data) = setup();
    let cond = data.demos[0].condition.clone();
    for method in [Method::Promp, Method::Dmp] {
        let dir = tmp.path().join(method.as_str()).join("insert/primary");
        train::train_native(&data, method, &dir).expect("fit");
        let model = suture_lfd::load_model(&dir).expect("load");
        bench_model(&mut c, method.as_str(), model.as_ref(), &cond);
        if method == Method::Promp {
            // Cold basis: a new time grid every call (worst case).
            let dof = model.manifest().dof;
            let grids = [suture_lfd::uniform_times(4000), {
                let mut t = suture_lfd::uniform_times(4000);
                t[1] *= 0.5;
                t
            }];
            let mut ws = model.workspace();
            let mut q = vec![0.0; 4000 * dof];
            let mut i = 0;
            c.bench_function("generate_4000x10/promp_cold_basis", |b| {
                b.iter(|| {
                    i ^= 1;
                    model
                        .generate_into(&cond, &grids[i], &mut ws, &mut q, None)
                        .expect("generate");
                    black_box(&q);
                })
            });
        }
    }
    #[cfg(feature = "torch")]
    torch_benches(&mut c, &tmp, &data, &cond);
    c.final_summary();
}

#[cfg(feature = "torch")]
fn torch_benches(c: &mut Criterion, tmp: &tempfile::TempDir, data: &Dataset, cond: &[f64]) {
    use std::time::Instant;
    // Timing does not depend on training quality: a short run gives the full architecture.
    let dir = tmp.path().join("cnmp/insert/primary");
    let config = suture_lfd::torch::CnmpConfig {
        iterations: 20,
        ..Default::default()
    };
    suture_lfd::torch::train_cnmp(data, &config, &dir, |_| {}).expect("train");
    let model = suture_lfd::load_model(&dir).expect("load");
    let threads = suture_lfd::torch::num_threads().expect("plugin");
    suture_lfd::torch::set_num_threads(1).expect("plugin");
    bench_model(c, "torchscript_cnmp_1thread", model.as_ref(), cond);
    suture_lfd::torch::set_num_threads(threads).expect("plugin");
    bench_model(
        c,
        &format!("torchscript_cnmp_{threads}threads"),
        model.as_ref(),
        cond,
    );

    // Same .pt from Python, same thread count, vs a plain Rust median measured the same way.
    let Some(py) = std::env::var_os("SUTURE_TORCH_PYTHON") else {
        eprintln!("SUTURE_TORCH_PYTHON not set: skipping the Python comparison");
        return;
    };
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("python/train_cnmp.py");
    for n in [1, threads] {
        suture_lfd::torch::set_num_threads(n).expect("plugin");
        let t = suture_lfd::uniform_times(4000);
        let mut ws = model.workspace();
        let mut q = vec![0.0; 4000 * model.manifest().dof];
        let mut times = Vec::new();
        for i in 0..55 {
            let s = Instant::now();
            model
                .generate_into(cond, &t, &mut ws, &mut q, None)
                .expect("generate");
            if i >= 5 {
                times.push(s.elapsed().as_secs_f64() * 1e3);
            }
        }
        times.sort_by(f64::total_cmp);
        let out = std::process::Command::new(&py)
            .arg(&script)
            .args(["bench", "--model"])
            .arg(&dir)
            .args([
                "--steps",
                "4000",
                "--repeat",
                "50",
                "--threads",
                &n.to_string(),
            ])
            .output()
            .expect("python");
        println!(
            "same .pt, 4000 steps, {n} thread(s): rust tch median {:.3} ms (full generate_into); python torch {}",
            times[times.len() / 2],
            String::from_utf8_lossy(&out.stdout).trim()
        );
    }
    suture_lfd::torch::set_num_threads(threads).expect("plugin");
}
