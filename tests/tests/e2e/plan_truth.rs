//! [plan-truth]: a plan that validates is a plan the cell runs. Plans drawn at random the way a
//! user draws them (`suture plan random`) that validate complete in the simulated cell with
//! entry and exit within the world's tolerance; a plan whose cell (bases, tissue height)
//! differs from the running cell's rebuilds the cell and runs; such a plan is refused with 409
//! while a run is active; a plan whose motions cannot be planned is invalid, naming the
//! stitch and the primitive.

use std::path::Path;
use std::time::{Duration, Instant};

use serde_json::{Value, json};

use crate::util::{Server, run, suture_bin};

/// The world's insertion/exit tolerance (the supervisor's `ENTRY_TOLERANCE_M`).
const TOLERANCE_M: f64 = 2e-3;

/// PUTs `plan`, presses Go and waits for the run to end; returns the final task.
async fn run_plan(srv: &Server, plan: &Value, what: &str) -> Value {
    let (s, v) = srv.call(reqwest::Method::PUT, "/plan", Some(plan)).await;
    assert_eq!(s, 200, "{what}: PUT /plan: {v}");
    let (s, v) = srv.call(reqwest::Method::POST, "/plan/go", None).await;
    assert_eq!(s, 202, "{what}: go: {v}");
    let until = Instant::now() + Duration::from_secs(600);
    loop {
        let task = srv.get("/task").await;
        let done = task["phase"] == "done";
        if done || task["meta_state"] == "fault" || Instant::now() > until {
            return task;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

fn assert_completed(task: &Value, stitches: usize, what: &str) {
    assert_eq!(task["meta_state"], "enabled", "{what}: {task}");
    assert_eq!(task["phase"], "done", "{what}: {task}");
    assert_eq!(task["completed_stitches"], stitches, "{what}: {task}");
    assert_eq!(task["total_stitches"], stitches, "{what}: {task}");
    let results = task["stitch_results"].as_array().unwrap();
    assert_eq!(results.len(), stitches, "{what}: {task}");
    for (i, r) in results.iter().enumerate() {
        for key in ["entry_error_m", "exit_error_m"] {
            let e = r[key].as_f64().unwrap_or(f64::NAN);
            assert!(e <= TOLERANCE_M, "{what}: stitch {i} {key} = {e}: {r}");
        }
    }
}

fn read_json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn random_plans_that_validate_run_to_completion() {
    let tmp = std::env::temp_dir().join(format!("suture-e2e-random-{}", std::process::id()));
    suture_tests::remove_scratch(&tmp);
    let plans = tmp.join("plans");
    // A handful of draws (seeds no other test uses); `scripts/plan-property.sh` runs 200.
    let out = run(&[
        "plan",
        "random",
        "--count",
        "3",
        "--seed",
        "7001",
        "--valid-only",
        "--out",
        plans.to_str().unwrap(),
    ]);
    let listed = String::from_utf8_lossy(&out.stdout).into_owned();
    let files: Vec<&str> = listed
        .lines()
        .filter_map(|l| l.split('\t').next())
        .collect();
    assert_eq!(files.len(), 3, "{listed}");
    let srv = Server::start(&tmp.join("data"), &tmp.join("models"), 50.0);
    for f in files {
        let plan = read_json(Path::new(f));
        let n = plan["stitches"].as_array().unwrap().len();
        let t = Instant::now();
        let task = run_plan(&srv, &plan, f).await;
        assert_completed(&task, n, f);
        eprintln!(
            "{f}: {n} stitches completed in {:.1} s",
            t.elapsed().as_secs_f64()
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_cell_follows_a_plan_with_moved_bases_or_a_lower_tissue() {
    let tmp = std::env::temp_dir().join(format!("suture-e2e-cell-{}", std::process::id()));
    suture_tests::remove_scratch(&tmp);
    let srv = Server::start(&tmp.join("data"), &tmp.join("models"), 50.0);
    let mut plan = srv.get("/plan").await;
    plan["stitches"] = json!(plan["stitches"].as_array().unwrap()[..2]);

    // Both bases 5 cm outwards: the sim must move them too (the grasp missed the needle when
    // only the planner knew).
    let mut moved = plan.clone();
    for (arm, dy) in [("primary_base", -0.05), ("secondary_base", 0.05)] {
        let y = moved["cell"][arm]["position_m"][1].as_f64().unwrap();
        moved["cell"][arm]["position_m"][1] = json!(y + dy);
    }
    let task = run_plan(&srv, &moved, "bases moved 5 cm outwards").await;
    assert_completed(&task, 2, "bases moved 5 cm outwards");

    // The tissue 2 cm lower: the sim's contact surface must follow (the insert timed out
    // settling on a surface that was not there).
    let mut lower = moved.clone();
    lower["calibration"]["origin_m"][2] = json!(0.10);
    let task = run_plan(&srv, &lower, "tissue 2 cm lower").await;
    assert_completed(&task, 2, "tissue 2 cm lower");

    // While a run is active, a plan with another cell layout is refused with the reason.
    let (s, v) = srv.call(reqwest::Method::PUT, "/plan", Some(&plan)).await;
    assert_eq!(s, 200, "{v}");
    let (s, v) = srv.call(reqwest::Method::POST, "/plan/go", None).await;
    assert_eq!(s, 202, "{v}");
    let (s, v) = srv.call(reqwest::Method::PUT, "/plan", Some(&moved)).await;
    assert_eq!(s, 409, "{v}");
    let reason = v["error"]["details"]["reason"].as_str().unwrap_or_default();
    assert!(!reason.is_empty(), "{v}");
    let (s, v) = srv.call(reqwest::Method::POST, "/task/abort", None).await;
    assert_eq!(s, 200, "{v}");
}

#[test]
fn a_plan_whose_insert_cannot_be_planned_is_invalid_and_says_where() {
    let tmp = std::env::temp_dir().join(format!("suture-e2e-wide-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).unwrap();
    let out = run(&["plan", "default"]);
    let mut plan: Value = serde_json::from_slice(&out.stdout).unwrap();
    // Every bite widened to 0.73 cm each side: the key poses are reachable, the insert is not.
    // (The default incision runs along image y = 4 cm. At 0.8 cm each side, 16 mm, the geometry
    // check already refuses the bites, `jaw_in_tissue`: wider than 14.7 mm the driver's jaw
    // would enter the tissue at the insert's end.)
    for s in plan["stitches"].as_array_mut().unwrap() {
        for key in ["insertion_cm", "exit_cm"] {
            let y = s[key][1].as_f64().unwrap();
            s[key][1] = json!(4.0 + (y - 4.0).signum() * 0.73);
        }
    }
    let file = tmp.join("wide.json");
    std::fs::write(&file, plan.to_string()).unwrap();
    let out = std::process::Command::new(suture_bin())
        .args(["plan", "validate", "--json"])
        .arg(&file)
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    let report: Value = serde_json::from_slice(&out.stdout).unwrap();
    let diags = report["diagnostics"].as_array().unwrap();
    assert!(!diags.is_empty(), "{report}");
    for d in diags {
        assert!(d["stitch"].is_u64(), "{d}");
        assert!(
            d["primitive"].is_string(),
            "a motion finding names its primitive: {d}"
        );
    }
}

/// A cell of two dVRK PSMs: `suture plan default --robot dvrk-psm` validates, and
/// `suture serve --plan` of it runs the PSM model (6 joints, the insertion prismatic, in
/// metres) and completes the whole default plan in the simulated cell, every entry and exit
/// within the world's tolerance; a plan of another robot is refused while it runs (the
/// robot is fixed at start), and a `--plan` that does not validate stops the server at start
/// with the findings.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cell_of_two_psms_runs_the_default_plan() {
    let tmp = std::env::temp_dir().join(format!("suture-e2e-psm-{}", std::process::id()));
    suture_tests::remove_scratch(&tmp);
    std::fs::create_dir_all(&tmp).unwrap();
    let out = run(&["plan", "default", "--robot", "dvrk-psm"]);
    let plan: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(plan["cell"]["robot"], "dvrk-psm");
    let file = tmp.join("psm.json");
    std::fs::write(&file, plan.to_string()).unwrap();
    run(&["plan", "validate", file.to_str().unwrap()]);

    let srv = Server::start_on(&tmp.join("data"), &tmp.join("models"), 50.0, Some(&file));
    let robot = srv.get("/robot").await;
    assert_eq!(robot["robot"], "dvrk-psm", "{robot}");
    let names: Vec<&str> = robot["joint_names"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert_eq!(names.len(), 6, "{robot}");
    assert_eq!(names[2], "outer_insertion", "{robot}");
    let model = srv.get("/robot/model").await;
    assert!(
        model["urdf"]
            .as_str()
            .unwrap()
            .contains("primary/outer_insertion"),
        "the served cell model is the PSMs'"
    );
    let t = Instant::now();
    let task = run_plan(&srv, &plan, "the PSM default plan").await;
    assert_completed(&task, 10, "the PSM default plan");
    eprintln!(
        "two PSMs: 10 stitches completed in {:.1} s",
        t.elapsed().as_secs_f64()
    );
    // The insertion joint stayed in metres inside its [0, 0.24] m range.
    let robot = srv.get("/robot").await;
    for arm in ["primary", "secondary"] {
        let q = robot["arms"][arm]["q"][2].as_f64().unwrap();
        assert!((0.05..=0.24).contains(&q), "{arm}: {robot}");
    }

    // Plans drawn the way the plan page draws them from the PSM cell, with bites its needle
    // spans: most do not validate (the layout suits incisions along the pad's long side), and
    // those that do run (seeds no other test uses).
    let drawn = tmp.join("drawn");
    let out = run(&[
        "plan",
        "random",
        "--robot",
        "dvrk-psm",
        "--count",
        "2",
        "--seed",
        "20001",
        "--bite-max",
        "0.85",
        "--valid-only",
        "--out",
        drawn.to_str().unwrap(),
    ]);
    let listed = String::from_utf8_lossy(&out.stdout).into_owned();
    let files: Vec<&str> = listed
        .lines()
        .filter_map(|l| l.split('\t').next())
        .collect();
    assert_eq!(files.len(), 2, "{listed}");
    for f in files {
        let drawn = read_json(Path::new(f));
        assert_eq!(drawn["cell"], plan["cell"], "{f}");
        let n = drawn["stitches"].as_array().unwrap().len();
        let task = run_plan(&srv, &drawn, f).await;
        assert_completed(&task, n, f);
    }

    let panda = serde_json::from_slice::<Value>(&run(&["plan", "default"]).stdout).unwrap();
    let (s, v) = srv.call(reqwest::Method::PUT, "/plan", Some(&panda)).await;
    assert_eq!(s, 409, "{v}");
    assert!(
        v.to_string().contains("robot model differs"),
        "the refusal says why: {v}"
    );

    // A plan that does not validate (the secondary's RCM 1 m away) stops the server at start.
    let mut far = plan.clone();
    far["cell"]["secondary_base"]["position_m"] = json!([0.0, 1.0, 0.2]);
    let bad = tmp.join("far.json");
    std::fs::write(&bad, far.to_string()).unwrap();
    let out = std::process::Command::new(suture_bin())
        .args(["serve", "--addr", "127.0.0.1:0", "--plan"])
        .arg(&bad)
        .arg("--data-dir")
        .arg(tmp.join("data-bad"))
        .env_remove("SUTURE_TOKEN")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("the plan is invalid") && err.contains("secondary arm"),
        "{err}"
    );
}
