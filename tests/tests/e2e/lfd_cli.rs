//! `suture lfd synth|generate`, `suture train` and `suture eval` through the real binary.
//! The reference is the synthetic expert's noise-free trajectory (`synth::insert_truth`) at
//! conditions the model never saw, and the robot's joint limits from the kinematics crate.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] fns

use suture_tests::{numbers, ok, rows, suture, tempdir};

use std::path::Path;
use std::process::Output;

use serde_json::Value;
use suture_kinematics::Robot;
use suture_lfd::synth::{INSERT_RANGES, SplitMix, insert_truth};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Generates at `c` through the CLI; returns (t, q rows).
fn generate(model: &Path, c: &[f64], steps: usize) -> (Vec<f64>, Vec<Vec<f64>>, Value) {
    let cond: Vec<String> = c.iter().map(|v| format!("{v}")).collect();
    let out = ok(&suture(&[
        "lfd",
        "generate",
        "--model",
        s(model),
        "--condition",
        &cond.join(","),
        "--steps",
        &steps.to_string(),
        "--json",
    ]));
    let v: Value = serde_json::from_str(&out).unwrap();
    let t = numbers(&v["t"]);
    let q = rows(&v["q"]);
    (t, q, v)
}

/// Trains `method` on synthetic demonstrations and checks held-out conditions against the
/// expert; returns the worst joint RMSE over the held-out conditions.
fn train_and_check(method: &str, extra: &[&str]) -> f64 {
    let dir = tempdir(method);
    let data = dir.join("data");
    ok(&suture(&[
        "lfd",
        "synth",
        "--out",
        s(&data),
        "--episodes",
        "30",
        "--frames",
        "100",
        "--seed",
        "7",
    ]));
    assert!(data.join("insert.parquet").exists());
    let models = dir.join("models");
    let mut args = vec![
        "train",
        "--data",
        s(&data),
        "--primitive",
        "insert",
        "--arm",
        "primary",
        "--method",
        method,
        // The synthetic export has joints only (no tip poses or task frames).
        "--space",
        "joint",
        "--out",
        s(&models),
    ];
    args.extend_from_slice(extra);
    ok(&suture(&args));
    let model = models.join("insert/primary");
    let manifest: Value =
        serde_json::from_str(&std::fs::read_to_string(model.join("model.json")).unwrap()).unwrap();
    assert_eq!(manifest["format"], "suture-lfd/2");
    assert_eq!(manifest["space"], "joint");
    assert_eq!(manifest["primitive"], "insert");
    assert_eq!(manifest["dof"], 10);

    let robot = Robot::builtin("panda-wrist").unwrap();
    let limits = robot.limits();
    let mut rng = SplitMix::new(12345); // not the training seed
    let steps = 50;
    let mut worst = 0.0f64;
    for _ in 0..5 {
        // Inside the training range, away from its edges.
        let c: Vec<f64> = INSERT_RANGES
            .iter()
            .map(|(lo, hi)| lo + (hi - lo) * (0.15 + 0.7 * rng.uniform()))
            .collect();
        let (t, q, v) = generate(&model, &c, steps);
        assert_eq!(t.len(), steps);
        assert_eq!(q.len(), steps);
        assert!(t[0].abs() < 1e-12 && (t[steps - 1] - 1.0).abs() < 1e-12);
        assert!(v["std"].is_null() || v["std"].as_array().unwrap().len() == steps);
        let mut se = 0.0;
        let mut truth = [0.0; 10];
        for (ti, row) in t.iter().zip(&q) {
            assert_eq!(row.len(), 10);
            insert_truth(&c, *ti, &mut truth);
            for (j, (&a, &b)) in row.iter().zip(&truth).enumerate() {
                assert!(a.is_finite());
                assert!(
                    a >= limits[j].lower && a <= limits[j].upper,
                    "joint {j} = {a} outside {:?}",
                    limits[j]
                );
                se += (a - b) * (a - b);
            }
        }
        worst = worst.max((se / (steps * 10) as f64).sqrt());
    }

    // eval over a held-out export prints one row per model with the metrics.
    let held = dir.join("held");
    ok(&suture(&[
        "lfd",
        "synth",
        "--out",
        s(&held),
        "--episodes",
        "6",
        "--seed",
        "99",
    ]));
    let rows: Value = serde_json::from_str(&ok(&suture(&[
        "eval",
        "--models",
        s(&models),
        "--data",
        s(&held),
        "--json",
    ])))
    .unwrap();
    let row = &rows[0];
    for k in [
        "joint_rmse_rad",
        "tip_rmse_mm",
        "endpoint_tip_mm",
        "generation_ms",
    ] {
        assert!(row[k].as_f64().is_some_and(f64::is_finite), "{k}: {row}");
    }
    worst
}

#[test]
fn promp_trained_by_the_cli_reproduces_unseen_conditions() {
    let rmse = train_and_check("promp", &[]);
    eprintln!("promp held-out joint RMSE vs expert: {rmse:.5} rad");
    // The expert is nonlinear in the condition (products, sin(2u)) and ProMP's weights are
    // affine in it: a few hundredths of a radian is the expected residual, a wrong model is
    // off by tenths.
    assert!(rmse < 0.03, "{rmse}");
}

#[test]
fn dmp_trained_by_the_cli_reproduces_unseen_conditions() {
    let rmse = train_and_check("dmp", &[]);
    eprintln!("dmp held-out joint RMSE vs expert: {rmse:.5} rad");
    assert!(rmse < 0.05, "{rmse}");
}

#[cfg(feature = "torch")]
#[test]
fn cnmp_trained_by_the_cli_reproduces_unseen_conditions() {
    let rmse = train_and_check("cnmp", &["--iterations", "1500", "--seed", "3"]);
    eprintln!("cnmp held-out joint RMSE vs expert: {rmse:.5} rad");
    assert!(rmse < 0.05, "{rmse}");
}

#[cfg(not(feature = "torch"))]
#[test]
fn cnmp_without_torch_says_it_was_not_compiled_in() {
    let dir = tempdir("notorch");
    let data = dir.join("data");
    ok(&suture(&[
        "lfd",
        "synth",
        "--out",
        s(&data),
        "--episodes",
        "4",
    ]));
    let r = train_insert(&data, &dir.join("m"), "cnmp", &["--space", "joint"]);
    assert!(!r.status.success());
    let err = String::from_utf8_lossy(&r.stderr).to_lowercase();
    assert!(err.contains("torch"), "{err}");
}

/// `suture train --primitive insert --method METHOD --data DATA --out OUT` plus `extra`.
fn train_insert(data: &Path, out: &Path, method: &str, extra: &[&str]) -> Output {
    let mut args = vec![
        "train",
        "--data",
        s(data),
        "--primitive",
        "insert",
        "--method",
        method,
    ];
    args.extend_from_slice(extra);
    args.extend(["--out", s(out)]);
    suture(&args)
}

#[test]
fn malformed_models_and_conditions_exit_2_with_a_reason() {
    let dir = tempdir("bad");
    let data = dir.join("data");
    ok(&suture(&[
        "lfd",
        "synth",
        "--out",
        s(&data),
        "--episodes",
        "8",
    ]));
    let models = dir.join("models");
    // Task space (the default) needs tip poses and task frames, which this export lacks: a
    // clear error, no model.
    let r = train_insert(&data, &models, "promp", &[]);
    assert!(!r.status.success());
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("task-space"), "{err}");
    assert!(!models.join("insert/primary/model.json").exists());
    ok(&train_insert(
        &data,
        &models,
        "promp",
        &["--space", "joint"],
    ));
    let model = models.join("insert/primary");
    // Wrong number of condition values: names the fields it needs.
    let r = suture(&[
        "lfd",
        "generate",
        "--model",
        s(&model),
        "--condition",
        "0.45,0.0",
        "--json",
    ]);
    assert_eq!(r.status.code(), Some(2));
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("insertion_x"), "{err}");
    // NaN in the condition.
    let r = suture(&[
        "lfd",
        "generate",
        "--model",
        s(&model),
        "--condition",
        "0.45,NaN,0.45,0.03",
    ]);
    assert_eq!(r.status.code(), Some(2));
    // A manifest that is not JSON, and one with a wrong format tag.
    let manifest = model.join("model.json");
    let good = std::fs::read_to_string(&manifest).unwrap();
    std::fs::write(&manifest, "{ not json").unwrap();
    let r = suture(&["lfd", "generate", "--model", s(&model), "--json"]);
    assert_eq!(r.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&r.stderr).contains("model.json"));
    std::fs::write(&manifest, good.replace("suture-lfd/2", "suture-lfd/9")).unwrap();
    let r = suture(&["lfd", "generate", "--model", s(&model), "--json"]);
    assert_eq!(r.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&r.stderr).contains("format"),
        "{}",
        String::from_utf8_lossy(&r.stderr)
    );
    // A missing folder.
    let r = suture(&["lfd", "generate", "--model", s(&dir.join("none"))]);
    assert_eq!(r.status.code(), Some(2));
}
