//! TorchScript interoperability with Python (feature `torch`; `make test` runs it with the
//! cached full-torch venv in `SUTURE_TORCH_PYTHON`).
//!
//! 1. Python (`lfd/python/train_cnmp.py`, torch 2.13.0) trains a small CNMP on a synthetic
//!    export written by Rust; the Rust registry loads it and generates trajectories that match
//!    Python's own forward pass on the same inputs to 1e-5.
//! 2. Rust (tch) trains a small CNMP; Python loads the `.pt` and reproduces Rust's output.

use std::path::{Path, PathBuf};
use std::process::Command;

use suture_lfd::{Registry, synth};

fn python() -> Option<PathBuf> {
    match std::env::var_os("SUTURE_TORCH_PYTHON") {
        Some(p) => {
            let p = PathBuf::from(p);
            assert!(
                p.exists(),
                "SUTURE_TORCH_PYTHON={} does not exist (run make setup-torch-venv)",
                p.display()
            );
            Some(p)
        }
        None => {
            eprintln!(
                "SUTURE_TORCH_PYTHON is not set: skipping the Python interop test (make test sets it)"
            );
            None
        }
    }
}

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("python/train_cnmp.py")
}

fn run(cmd: &mut Command) -> String {
    let out = cmd.output().expect("spawn python");
    assert!(
        out.status.success(),
        "{cmd:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn rows(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .flat_map(|r| r.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()))
        .collect()
}

fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[test]
fn python_trained_model_runs_in_rust_and_rust_trained_model_runs_in_python() {
    let Some(py) = python() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("export");
    let eps = synth::insert_episodes(12, 60, 11, 0.002);
    synth::write_export(&data.join("insert.parquet"), &eps, 4.0).unwrap();

    // 1. Python trains, Rust generates.
    let models = tmp.path().join("models");
    let reference = tmp.path().join("ref.json");
    run(Command::new(&py)
        .arg(script())
        .args(["train", "--data"])
        .arg(&data)
        .args([
            "--primitive",
            "insert",
            "--arm",
            "primary",
            "--iterations",
            "150",
            "--out",
        ])
        .arg(&models)
        .arg("--reference")
        .arg(&reference));
    let reg = Registry::open(&models, None);
    let model = reg
        .get("insert", "primary")
        .expect("registry loads the Python model");
    let refj: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&reference).unwrap()).unwrap();
    let t: Vec<f64> = refj["t"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let dof = model.manifest().dof;
    let mut ws = model.workspace();
    let mut worst = 0.0f64;
    for case in refj["cases"].as_array().unwrap() {
        let c: Vec<f64> = case["condition"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        let mut q = vec![0.0; t.len() * dof];
        let mut std = vec![0.0; t.len() * dof];
        model
            .generate_into(&c, &t, &mut ws, &mut q, Some(&mut std))
            .unwrap();
        worst = worst.max(max_diff(&q, &rows(&case["q"])));
        worst = worst.max(max_diff(&std, &rows(&case["std"])));
    }
    eprintln!("python-trained model: max |rust - python| = {worst:e}");
    assert!(worst <= 1e-5, "{worst}");

    // 2. Rust trains (tch), Python generates.
    let rust_models = tmp.path().join("rust-models");
    let dataset = suture_lfd::Dataset::load(&data, "insert", "primary").unwrap();
    let dir = rust_models.join("insert/primary");
    let config = suture_lfd::torch::CnmpConfig {
        iterations: 100,
        ..Default::default()
    };
    suture_lfd::torch::train_cnmp(&dataset, &config, &dir, |_| {}).unwrap();
    let model = suture_lfd::load_validated(&dir, None).unwrap();
    let cond = "0.43,0.01,0.47,0.02";
    let c: Vec<f64> = cond.split(',').map(|v| v.parse().unwrap()).collect();
    let traj = model.generate(&c, 40).unwrap();
    let out = run(Command::new(&py)
        .arg(script())
        .args(["generate", "--model"])
        .arg(&dir)
        .args(["--condition", cond, "--steps", "40"]));
    let pyj: serde_json::Value = serde_json::from_str(&out).unwrap();
    let d_q = max_diff(&traj.q, &rows(&pyj["q"]));
    let d_s = max_diff(traj.std.as_ref().unwrap(), &rows(&pyj["std"]));
    eprintln!("rust-trained model: max |rust - python| q {d_q:e}, std {d_s:e}");
    assert!(d_q <= 1e-5 && d_s <= 1e-5);
}
