//! The product's main loop at small scale (issue 8), every part real: `suture demo generate`
//! records synthetic teleoperated sessions (MCAP), `suture export` turns them into Parquet,
//! `suture train --method cnmp` learns a model per primitive and arm (libtorch), `suture serve`
//! loads them and runs a plan in the simulated cell over HTTP: every motion runs on its learned
//! model or, refused before it moves with the reason, on the plan, and every one succeeds in the
//! sim's own world checks; the run's recording must export again.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

use crate::util::{Server, run, suture_bin};

/// Sessions of demonstrations, stitches per session and per run, CNMP iterations: small enough
/// for `make test`, large enough that the models run a plan.
const SESSIONS: usize = 10;
const STITCHES: usize = 3;
const ITERATIONS: usize = 3000;

const PAIRS: [(&str, &str); 9] = suture_tests::PRIMITIVE_ARMS;

/// Trains the CNMPs two at a time (the machine of `make test` has two cores).
fn train_all(export: &Path, models: &Path) {
    let iterations = ITERATIONS.to_string();
    for chunk in PAIRS.chunks(2) {
        let children: Vec<(&str, &str, Child)> = chunk
            .iter()
            .map(|(p, a)| {
                let child = Command::new(suture_bin())
                    .args(["train", "--method", "cnmp", "--primitive", p, "--arm", a])
                    .args(["--iterations", &iterations, "--data"])
                    .arg(export)
                    .arg("--out")
                    .arg(models)
                    .stdout(Stdio::piped())
                    .stderr(Stdio::piped())
                    .spawn()
                    .unwrap();
                (*p, *a, child)
            })
            .collect();
        for (p, a, child) in children {
            let out = child.wait_with_output().unwrap();
            assert!(
                out.status.success(),
                "training {p}/{a}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
    }
}

/// Checks every primitive-arm motion of a run's `executing` events: on its learned model (with
/// a mean w, not refused), or on the plan with the reason the model's motion was refused; with
/// `approach_on_model`, the approach and grasp of every stitch, which the models learn well, ran
/// on the models with the model leading (mean w above the w = 0.05 of a plan-led blend).
/// Returns how many motions ran on a model.
fn motions_on_model(executing: &[Value], approach_on_model: bool) -> usize {
    let primitives: Vec<&Value> = executing
        .iter()
        .filter(|e| e["activity"]["activity"] == "primitive")
        .collect();
    assert_eq!(primitives.len(), 7 * STITCHES, "{executing:#?}");
    let mut on_model = 0;
    for e in &primitives {
        let kind = e["activity"]["kind"].as_str().unwrap();
        let refused: Vec<&str> = e["refused_models"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r.as_str().unwrap())
            .collect();
        for (i, arm) in ["primary", "secondary"].iter().enumerate() {
            if !PAIRS.contains(&(kind, arm)) {
                continue;
            }
            let name = format!("{kind}/{arm}: ");
            if e["sources"][i] == "model" {
                on_model += 1;
                assert!(e["mean_w"][i].as_f64().is_some(), "{e}");
                assert!(!refused.iter().any(|r| r.starts_with(&name)), "{e}");
            } else {
                assert!(
                    refused.iter().any(|r| r.starts_with(&name)),
                    "{kind}/{arm} ran on the plan without a reason: {e}"
                );
            }
        }
        if approach_on_model && (kind == "approach" || kind == "grasp") {
            assert_eq!(e["sources"][0], "model", "{kind} fell back: {e}");
        }
        if approach_on_model && kind == "approach" {
            let w = e["mean_w"][0].as_f64().unwrap();
            assert!(w > 0.1, "{e}");
        }
    }
    on_model
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[cfg_attr(
    not(feature = "torch"),
    ignore = "CNMP training needs libtorch: build with --features suture-tests/torch (make test does)"
)]
async fn demonstrations_train_models_that_run_a_whole_plan() {
    let tmp = std::env::temp_dir().join(format!("suture-e2e-learned-{}", std::process::id()));
    suture_tests::remove_scratch(&tmp);
    std::fs::create_dir_all(&tmp).unwrap();
    let (demos, export, models) = (tmp.join("demos"), tmp.join("export"), tmp.join("models"));
    let t0 = Instant::now();

    // 1. Demonstrations: every file a complete MCAP with every primitive of every stitch.
    let sessions = SESSIONS.to_string();
    let stitches = STITCHES.to_string();
    let out = run(&[
        "demo",
        "generate",
        "--count",
        &sessions,
        "--seed",
        "17",
        "--stitches",
        &stitches,
        // The default plan's neighbourhood: this test runs the default plan (sim-eval measures
        // models trained on the plan page's whole distribution).
        "--plans",
        "default",
        "--json",
        "--out",
        demos.to_str().unwrap(),
    ]);
    let reports: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(reports.as_array().unwrap().len(), SESSIONS, "{reports}");
    let mut files: Vec<String> = std::fs::read_dir(&demos)
        .unwrap()
        .map(|e| e.unwrap().path().to_string_lossy().into_owned())
        .filter(|p| p.ends_with(".mcap"))
        .collect();
    files.sort();
    assert_eq!(files.len(), SESSIONS, "{files:?}");

    // 2. Export to Parquet.
    let mut args = vec!["export"];
    args.extend(files.iter().map(String::as_str));
    args.extend([
        "--out",
        export.to_str().unwrap(),
        "--format",
        "parquet",
        "--quiet",
    ]);
    run(&args);

    // 3. A CNMP per primitive and arm; each validates itself before it is written.
    train_all(&export, &models);
    let t_trained = t0.elapsed();

    // 4. A server with those models runs the first STITCHES stitches of the default plan.
    let data = tmp.join("data");
    let srv = Server::start(&data, &models, 50.0);
    let listed = srv.get("/models").await;
    let available: Vec<String> = listed["models"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|m| m["available"] == true)
        .map(|m| {
            format!(
                "{}/{}",
                m["primitive"].as_str().unwrap(),
                m["arm"].as_str().unwrap()
            )
        })
        .collect();
    for (p, a) in PAIRS {
        assert!(
            available.contains(&format!("{p}/{a}")),
            "{p}/{a} not loaded: {listed}"
        );
    }
    let mut plan = srv.get("/plan").await;
    plan["stitches"] = json!(plan["stitches"].as_array().unwrap()[..STITCHES]);
    let (s, v) = srv.call(reqwest::Method::PUT, "/plan", Some(&plan)).await;
    assert_eq!(s, 200, "{v}");
    let (executing, finished) = srv.go_and_watch(Duration::from_secs(600)).await;
    let task = srv.get("/task").await;
    let finished = finished.unwrap_or_else(|| panic!("the run never finished: {task}"));
    assert_eq!(finished["outcome"], "completed", "{finished}\n{task}");
    assert_eq!(task["phase"], "done", "{task}");
    assert_eq!(task["completed_stitches"], STITCHES, "{task}");

    // 5. Every motion ran on its learned model, or on the plan with the reason the model's
    // motion was refused before it moved (the blend rolled out must meet the plan's key poses,
    // follow its path in the tissue and end on it); the approach and grasp of every stitch,
    // which the models learn well, ran on the models, the model leading (mean w above the
    // w = 0.05 of a plan-led blend).
    let on_model = motions_on_model(&executing, true);
    eprintln!(
        "{on_model} of {} primitive-arm motions ran on the learned models",
        9 * STITCHES
    );
    // The sim's world checks passed for each stitch: entry and exit within 2 mm of the plan
    // (the supervisor faults otherwise), and the results say so.
    let results = task["stitch_results"].as_array().unwrap();
    assert_eq!(results.len(), STITCHES, "{task}");
    for (i, r) in results.iter().enumerate() {
        for key in ["entry_error_m", "exit_error_m"] {
            let e = r[key].as_f64().unwrap_or(f64::NAN);
            assert!(e <= 2e-3, "stitch {i} {key} {e}: {r}");
        }
    }

    // 6. The run's recording is complete and exports again, every primitive of every stitch.
    let runs = srv.get("/runs").await;
    let rec = runs["runs"][0]["recording_id"]
        .as_i64()
        .expect("a recording");
    let until = Instant::now() + Duration::from_secs(30);
    let r = loop {
        let r = srv.get(&format!("/recordings/{rec}")).await;
        if r["status"] != "recording" || Instant::now() > until {
            break r;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert_eq!(r["status"], "complete", "{r}");
    let (s, ex) = srv
        .call(
            reqwest::Method::POST,
            &format!("/recordings/{rec}/export"),
            Some(&json!({"format": "parquet"})),
        )
        .await;
    assert_eq!(s, 200, "{ex}");
    let episodes = ex["episodes"].as_array().unwrap();
    for (p, a) in PAIRS {
        let n = episodes
            .iter()
            .filter(|e| e["primitive"] == p && e["arm"] == a)
            .count();
        assert_eq!(n, STITCHES, "{p}/{a} episodes in {ex}");
    }
    eprintln!(
        "demonstrations + export + training {:.0} s, whole loop {:.0} s",
        t_trained.as_secs_f64(),
        t0.elapsed().as_secs_f64()
    );
    drop(srv);

    // 7. The same models on a cell of two dVRK PSMs, another robot (6 joints, the insertion
    // prismatic) than the panda-wrist the demonstrations were made on: their task-space motions
    // are retargeted onto the PSMs by IK and checked like any other. Every stitch completes,
    // each motion on its model or on the plan with the reason.
    let out = run(&["plan", "default", "--robot", "dvrk-psm"]);
    let mut psm: Value = serde_json::from_slice(&out.stdout).unwrap();
    psm["stitches"] = json!(psm["stitches"].as_array().unwrap()[..STITCHES]);
    let file = tmp.join("psm.json");
    std::fs::write(&file, psm.to_string()).unwrap();
    let srv = Server::start_on(&tmp.join("data-psm"), &models, 50.0, Some(&file));
    let (executing, finished) = srv.go_and_watch(Duration::from_secs(600)).await;
    let task = srv.get("/task").await;
    let finished = finished.unwrap_or_else(|| panic!("the PSM run never finished: {task}"));
    assert_eq!(finished["outcome"], "completed", "{finished}\n{task}");
    assert_eq!(task["completed_stitches"], STITCHES, "{task}");
    let on_psm = motions_on_model(&executing, false);
    eprintln!(
        "two PSMs: {on_psm} of {} primitive-arm motions ran on the panda-wrist demonstrations' models",
        9 * STITCHES
    );
    assert!(on_psm * 2 >= 9 * STITCHES, "{on_psm} on the models");
    drop(srv);
    suture_tests::remove_scratch(&tmp);
}
