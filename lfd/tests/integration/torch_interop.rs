//! TorchScript interoperability with Python (feature `torch`; `make test` runs it with the
//! cached full-torch venv in `SUTURE_TORCH_PYTHON`).
//!
//! 1. Python (`lfd/python/train_cnmp.py`, torch 2.13.0) trains a small CNMP on a synthetic
//!    export written by Rust; the Rust registry loads it and generates trajectories that match
//!    Python's own forward pass on the same inputs to 1e-5.
//! 2. Rust (tch) trains a small CNMP; Python loads the `.pt` and reproduces Rust's output.
//! 3. Python trains a task-space CNMP (its default, like `suture train`): the tip poses it
//!    learned, computed by numpy from the export's tip and frame columns, match the Rust
//!    reader's `to_task_space` to 1e-12, and the Rust registry loads the `suture-lfd/2` model
//!    and matches Python's forward pass.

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

/// `train_cnmp.py train` of a small insert CNMP on `data` into `models` (plus `extra`
/// arguments), and its `--reference` outputs.
fn python_train(py: &Path, data: &Path, models: &Path, extra: &[&str]) -> serde_json::Value {
    let reference = models.with_extension("ref.json");
    run(Command::new(py)
        .arg(script())
        .args(["train", "--data"])
        .arg(data)
        .args(["--primitive", "insert", "--arm", "primary"])
        .args(["--iterations", "150"])
        .args(extra)
        .arg("--out")
        .arg(models)
        .arg("--reference")
        .arg(&reference));
    serde_json::from_str(&std::fs::read_to_string(&reference).unwrap()).unwrap()
}

/// Rust's generation against Python's reference outputs (`--reference`): the largest difference
/// of mean and std over the reference's cases.
fn worst_against_reference(
    model: &dyn suture_lfd::TrajectoryModel,
    refj: &serde_json::Value,
) -> f64 {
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
    worst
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
    let refj = python_train(&py, &data, &models, &["--space", "joint"]);
    let reg = Registry::open(&models, None);
    let model = reg
        .get("insert", "primary")
        .expect("registry loads the Python model");
    let worst = worst_against_reference(model.as_ref(), &refj);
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

#[test]
fn python_trains_task_space_models_by_default_that_rust_reads_the_same_way() {
    let Some(py) = python() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("export");
    let eps = synth::insert_episodes(12, 60, 13, 0.002);
    synth::write_task_export(&data.join("insert.parquet"), &eps, 4.0).unwrap();
    let models = tmp.path().join("models");
    let refj = python_train(&py, &data, &models, &[]);

    // What Python learned from (numpy from tip_* and cond_frame_*) is what the Rust reader
    // makes of the same file (nalgebra), pose for pose.
    let task = suture_lfd::Dataset::load(&data, "insert", "primary")
        .unwrap()
        .to_task_space("stitch")
        .unwrap();
    let first = &refj["training_first"];
    let py_q = rows(&first["q"]);
    assert_eq!(py_q.len(), task.demos[0].q.len());
    let d = max_diff(&py_q, &task.demos[0].q);
    eprintln!("task-space features: max |rust - python| = {d:e}");
    assert!(d <= 1e-12, "{d}");
    let cond: Vec<f64> = first["condition"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert_eq!(cond, task.demos[0].condition);
    // The condition is the bite alone (where the stitch lies is the frame's business).
    assert!(
        (cond[0] - synth::stitch_frame(eps[0].condition.as_slice().try_into().unwrap()).0).abs()
            < 1e-15
    );

    // The model is a suture-lfd/2 task-space model in the stitch frame, and the Rust registry
    // generates what Python's forward pass gives.
    let reg = Registry::open(&models, None);
    let model = reg
        .get("insert", "primary")
        .expect("registry loads the Python task-space model");
    let m = model.manifest();
    assert_eq!(m.format, "suture-lfd/2");
    assert_eq!(m.space, suture_lfd::Space::Task);
    assert_eq!(m.frame.as_deref(), Some("stitch"));
    assert_eq!(m.joint_names, suture_lfd::task::TASK_CHANNELS);
    let names: Vec<&str> = m.condition.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, suture_lfd::task::TASK_CONDITION);
    let worst = worst_against_reference(model.as_ref(), &refj);
    eprintln!("python-trained task-space model: max |rust - python| = {worst:e}");
    assert!(worst <= 1e-5, "{worst}");

    // An export without the frame is refused with the reason, not trained in joint space.
    let plain = tmp.path().join("plain");
    synth::write_export(&plain.join("insert.parquet"), &eps, 4.0).unwrap();
    let out = Command::new(&py)
        .arg(script())
        .args(["train", "--data"])
        .arg(&plain)
        .args(["--primitive", "insert", "--iterations", "10", "--out"])
        .arg(tmp.path().join("none"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("task-space training needs"), "{err}");
}
