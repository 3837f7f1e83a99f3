//! Task-space models carry over to a cell they were not demonstrated in: demonstrations
//! recorded with the default base poses train ProMPs (`suture train`, task space by default),
//! and a server whose plan has both bases moved (the cell rebuilt to match) runs the approach,
//! the grasp and the insert (the needle's arc through the tissue at the model's pace) of every
//! stitch on those models, mapped onto the moved arms by the IK, and completes the plan.

use std::time::Duration;

use serde_json::{Value, json};

use crate::util::{Server, run};

const SESSIONS: &str = "4";
const STITCHES: usize = 2;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn task_space_models_learned_at_one_base_pose_run_at_another() {
    let tmp = std::env::temp_dir().join(format!("suture-e2e-task-{}", std::process::id()));
    suture_tests::remove_scratch(&tmp);
    std::fs::create_dir_all(&tmp).unwrap();
    let (demos, export, models) = (tmp.join("demos"), tmp.join("export"), tmp.join("models"));
    let stitches = STITCHES.to_string();
    run(&[
        "demo",
        "generate",
        "--count",
        SESSIONS,
        "--seed",
        "31",
        "--stitches",
        &stitches,
        "--plans",
        "default",
        "--out",
        demos.to_str().unwrap(),
    ]);
    let mut files: Vec<String> = std::fs::read_dir(&demos)
        .unwrap()
        .map(|e| e.unwrap().path().to_string_lossy().into_owned())
        .filter(|p| p.ends_with(".mcap"))
        .collect();
    files.sort();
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
    for (p, frame) in [
        ("approach", "needle"),
        ("grasp", "needle"),
        ("insert", "stitch"),
    ] {
        let out = run(&[
            "train",
            "--method",
            "promp",
            "--primitive",
            p,
            "--arm",
            "primary",
            "--data",
            export.to_str().unwrap(),
            "--out",
            models.to_str().unwrap(),
        ]);
        let report: Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(report["space"], "task", "{report}");
        assert_eq!(report["frame"], frame, "{report}");
    }

    // Both bases 3 cm outwards and the primary turned by 0.1 rad: no demonstration saw them.
    let srv = Server::start(&tmp.join("data"), &models, 50.0);
    let mut plan = srv.get("/plan").await;
    plan["stitches"] = json!(plan["stitches"].as_array().unwrap()[..STITCHES]);
    for (arm, dy) in [("primary_base", -0.03), ("secondary_base", 0.03)] {
        let y = plan["cell"][arm]["position_m"][1].as_f64().unwrap();
        plan["cell"][arm]["position_m"][1] = json!(y + dy);
    }
    let yaw = plan["cell"]["primary_base"]["rpy_rad"][2].as_f64().unwrap();
    plan["cell"]["primary_base"]["rpy_rad"][2] = json!(yaw + 0.1);
    let (s, v) = srv.call(reqwest::Method::PUT, "/plan", Some(&plan)).await;
    assert_eq!(s, 200, "{v}");
    let (executing, finished) = srv.go_and_watch(Duration::from_secs(300)).await;
    let task = srv.get("/task").await;
    let finished = finished.unwrap_or_else(|| panic!("the run never finished: {task}"));
    assert_eq!(finished["outcome"], "completed", "{finished}\n{task}");
    assert_eq!(task["completed_stitches"], STITCHES, "{task}");
    let learned: Vec<&Value> = executing
        .iter()
        .filter(|e| {
            let kind = e["activity"]["kind"].as_str().unwrap_or_default();
            kind == "approach" || kind == "grasp" || kind == "insert"
        })
        .collect();
    assert_eq!(learned.len(), 3 * STITCHES, "{executing:#?}");
    for e in learned {
        assert_eq!(
            e["sources"][0], "model",
            "ran on the plan at the moved base: {e}"
        );
        let w = e["mean_w"][0].as_f64().unwrap_or(-1.0);
        // The approach is far from its key configurations: the model leads it (a grasp is all
        // near its keys, where the blend hands the lead to the plan).
        let floor = if e["activity"]["kind"] == "approach" {
            0.1
        } else {
            0.0
        };
        assert!(w > floor, "{e}");
    }
    drop(srv);
    suture_tests::remove_scratch(&tmp);
}
