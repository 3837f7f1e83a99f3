//! LeRobot datasets both ways through the real binary, on demonstrations `suture demo generate`
//! records: `suture export --format lerobot` (v3.0 and v2.1) and `suture import lerobot`.
//!
//! The interop test runs LeRobot's own code (`lerobot-dataset` 0.4.4 in the venv `make test`
//! builds, `SUTURE_LEROBOT_PYTHON`; skipped with a message when unset): its loader reads every
//! frame of our v3.0 export, its converter turns our v2.1 export into v3.0, its stats code
//! recomputes ours, mcap-ros2-support decodes the source recordings, and a dataset its writer
//! makes reads back through our import with identical values. The other tests need no Python:
//! round trips through our own reader and the typed errors.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use suture_tests::{ok, suture, tempdir};

use std::path::{Path, PathBuf};
use std::process::Command;

use suture_kinematics::Robot;
use suture_recordings::lerobot::Dataset;

fn lerobot_python() -> Option<PathBuf> {
    match std::env::var_os("SUTURE_LEROBOT_PYTHON") {
        Some(p) if !p.is_empty() => {
            let p = PathBuf::from(p);
            assert!(
                p.exists(),
                "SUTURE_LEROBOT_PYTHON={} does not exist (run make setup-lerobot-venv)",
                p.display()
            );
            Some(p)
        }
        _ => {
            eprintln!(
                "SKIP: SUTURE_LEROBOT_PYTHON is not set: skipping the LeRobot interop test (make test sets it)"
            );
            None
        }
    }
}

fn py(python: &Path, args: &[&str]) -> String {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/lerobot_interop.py");
    let out = Command::new(python)
        .arg(script)
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "lerobot_interop.py {args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let said = String::from_utf8_lossy(&out.stdout).into_owned();
    eprint!("{said}");
    said
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn demos(dir: &Path, count: &str, stitches: &str) -> PathBuf {
    let out = dir.join("demos");
    ok(&suture(&[
        "demo",
        "generate",
        "--count",
        count,
        "--seed",
        "5",
        "--stitches",
        stitches,
        "--out",
        s(&out),
    ]));
    out
}

fn export(inputs: &Path, out: &Path, extra: &[&str]) {
    let mut args = vec!["export", s(inputs), "--out", s(out), "--quiet"];
    args.extend_from_slice(extra);
    ok(&suture(&args));
}

fn import(dataset: &Path, out: &Path, extra: &[&str]) -> serde_json::Value {
    let mut args = vec!["import", "lerobot", s(dataset), "--out", s(out), "--json"];
    args.extend_from_slice(extra);
    serde_json::from_str(&ok(&suture(&args))).unwrap()
}

/// Fails with exit 2 and a message containing every part of `want`.
fn fails(args: &[&str], want: &[&str]) {
    let out = suture(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    for w in want {
        assert!(err.contains(w), "{args:?}: expected {w:?} in {err}");
    }
}

/// Per episode: index, every feature but LeRobot's defaults (in [`feature_names`] order) and
/// the frame indices, as our reader reads them.
type Episodes = Vec<(u64, Vec<Vec<f64>>, Vec<i64>)>;

fn feature_names(ds: &Dataset) -> Vec<String> {
    ds.features
        .iter()
        .filter(|f| {
            ![
                "timestamp",
                "frame_index",
                "episode_index",
                "index",
                "task_index",
            ]
            .contains(&f.name.as_str())
        })
        .map(|f| f.name.clone())
        .collect()
}

fn all_values(root: &Path) -> (Dataset, Episodes) {
    let ds = Dataset::open(root).unwrap();
    let names = feature_names(&ds);
    let refs: Vec<&str> = names.iter().map(String::as_str).collect();
    let mut eps = Vec::new();
    ds.read_episodes(&refs, None, &mut |e| {
        eps.push((e.episode_index, e.values, e.frame_index));
        Ok(())
    })
    .unwrap();
    (ds, eps)
}

#[test]
fn lerobot_reads_our_exports_and_we_read_its_writer() {
    let Some(python) = lerobot_python() else {
        return;
    };
    let d = tempdir("lerobot-interop");
    let demos = demos(&d, "2", "2");
    let v30 = d.join("v30");
    export(&demos, &v30, &["--format", "lerobot"]);
    let v21 = d.join("v21");
    export(
        &demos,
        &v21,
        &["--format", "lerobot", "--lerobot-version", "2.1"],
    );

    // LeRobot's writer makes a dataset for panda-wrist (joints in another order than the
    // robot's, a task change inside the last episode, 30 fps); our import reads it back.
    let robot = Robot::builtin("panda-wrist").unwrap();
    let joints: Vec<serde_json::Value> = robot
        .joint_names()
        .zip(robot.limits())
        .map(|(n, l)| serde_json::json!({"name": n, "lower": l.lower, "upper": l.upper}))
        .collect();
    let spec = serde_json::json!({
        "seed": 17, "fps": 30, "robot": "panda-wrist", "joints": joints,
        "episodes": [
            {"frames": 40, "tasks": ["approach"]},
            {"frames": 55, "tasks": ["insert"]},
            {"frames": 70, "tasks": ["insert", "pull_out"]},
        ]
    });
    let spec_path = d.join("spec.json");
    std::fs::write(&spec_path, spec.to_string()).unwrap();
    let written = d.join("written");
    py(&python, &["write", s(&written), s(&spec_path)]);
    let imported = d.join("imported");
    let report = import(&written, &imported, &[]);
    assert_eq!(report["codebase_version"], "v3.0");
    assert_eq!(report["episodes"].as_array().unwrap().len(), 3);
    assert_eq!(
        report["episodes"][2]["segments"].as_array().unwrap().len(),
        2
    );
    let flat = d.join("flat");
    export(&imported, &flat, &["--format", "parquet"]);
    let again = d.join("again");
    export(&imported, &again, &["--format", "lerobot"]);

    let said = py(
        &python,
        &[
            "check-all",
            s(&v30),
            s(&v21),
            s(&written),
            s(&flat),
            s(&again),
            s(&spec_path),
        ],
    );
    for check in [
        "check-export",
        "check-v21",
        "check-import",
        "check-roundtrip",
    ] {
        assert!(
            said.contains(&format!("{check}:")),
            "{check} did not report: {said}"
        );
    }
}

/// export v3.0 -> import -> export v3.0 gives the same values, and so does the v2.1 export;
/// the recordings carry the segments, arms and stitches.
#[test]
fn export_import_export_round_trips() {
    let d = tempdir("lerobot-roundtrip");
    let demos = demos(&d, "1", "1");
    let (v30, v21) = (d.join("v30"), d.join("v21"));
    export(&demos, &v30, &["--format", "lerobot"]);
    export(
        &demos,
        &v21,
        &["--format", "lerobot", "--lerobot-version", "2.1"],
    );
    let (first, want) = all_values(&v30);
    assert_eq!(first.version, "v3.0");
    assert!(want.len() >= 9, "{} episodes", want.len());
    for (tag, src) in [("from-v30", &v30), ("from-v21", &v21)] {
        let imported = d.join(format!("imported-{tag}"));
        let report = import(src, &imported, &[]);
        assert_eq!(report["tip_only"], false);
        let again = d.join(format!("again-{tag}"));
        export(&imported, &again, &["--format", "lerobot"]);
        let (ds, got) = all_values(&again);
        assert_eq!(ds.fps, first.fps, "{tag}");
        assert_eq!(ds.features, first.features, "{tag}");
        assert_eq!(
            ds.episodes, first.episodes,
            "{tag}: tasks, lengths, arms, stitches"
        );
        assert_eq!(got.len(), want.len());
        for (a, b) in got.iter().zip(&want) {
            assert_eq!(a.0, b.0);
            assert_eq!(a.2, b.2, "{tag}: frame indices of episode {}", a.0);
            for (k, (x, y)) in a.1.iter().zip(&b.1).enumerate() {
                assert!(
                    x.len() == y.len() && x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits()),
                    "{tag}: episode {} feature {} differs",
                    a.0,
                    feature_names(&ds)[k]
                );
            }
        }
    }
}

#[test]
fn lerobot_errors_are_clear() {
    let d = tempdir("lerobot-errors");
    let demos = demos(&d, "1", "1");
    let v30 = d.join("v30");
    fails(
        &[
            "export",
            s(&demos),
            "--out",
            s(&v30),
            "--format",
            "lerobot",
            "--lerobot-version",
            "4.0",
        ],
        &["LeRobot codebase version '4.0' is not supported"],
    );
    fails(
        &[
            "export",
            s(&demos),
            "--out",
            s(&v30),
            "--format",
            "parquet",
            "--lerobot-version",
            "3.0",
        ],
        &["apply to --format lerobot only"],
    );
    fails(
        &[
            "export",
            s(&demos),
            "--out",
            s(&v30),
            "--format",
            "lerobot",
            "--length",
            "50",
        ],
        &["--length", "one frame rate"],
    );
    fails(
        &[
            "export",
            s(&demos),
            "--out",
            s(&v30),
            "--format",
            "lerobot",
            "--rate",
            "33.3",
        ],
        &["whole number"],
    );
    export(&demos, &v30, &["--format", "lerobot"]);
    let out = d.join("imported");

    // An unknown codebase version.
    let old = d.join("old");
    std::fs::create_dir_all(old.join("meta")).unwrap();
    std::fs::write(
        old.join("meta/info.json"),
        r#"{"codebase_version": "v1.6", "fps": 30, "features": {}}"#,
    )
    .unwrap();
    fails(
        &[
            "import",
            "lerobot",
            s(&old),
            "--out",
            s(&out),
            "--robot",
            "panda-wrist",
        ],
        &[
            "LeRobot codebase version 'v1.6'",
            "info.json",
            "is not supported",
        ],
    );
    // Joints that are not the robot model's.
    fails(
        &[
            "import",
            "lerobot",
            s(&v30),
            "--out",
            s(&out),
            "--robot",
            "ur3-wrist",
        ],
        &["no source for these joints", "ur3-wrist", "panda_joint1"],
    );
    let map = |name: &str, text: &str| {
        let p = d.join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let m = map("elbow.toml", "[joints]\nelbow = \"observation.state[0]\"\n");
    fails(
        &[
            "import",
            "lerobot",
            s(&v30),
            "--out",
            s(&out),
            "--map",
            s(&m),
        ],
        &[
            "joint map: elbow",
            "has no joint of that name",
            "panda_joint1",
        ],
    );
    let m = map(
        "missing.toml",
        "[fields]\ntip = \"observation.camera_pose\"\n",
    );
    fails(
        &[
            "import",
            "lerobot",
            s(&v30),
            "--out",
            s(&out),
            "--map",
            s(&m),
        ],
        &[
            "has no feature 'observation.camera_pose'",
            "observation.state",
        ],
    );
    let m = map(
        "range.toml",
        "[joints]\npanda_joint1 = \"observation.state[40]\"\n",
    );
    fails(
        &[
            "import",
            "lerobot",
            s(&v30),
            "--out",
            s(&out),
            "--map",
            s(&m),
        ],
        &["joint map: panda_joint1", "has 11 values", "out of range"],
    );
    let m = map(
        "scale.toml",
        "[joints]\npanda_joint4 = { source = \"observation.state:panda_joint4\", scale = 10.0 }\n",
    );
    fails(
        &[
            "import",
            "lerobot",
            s(&v30),
            "--out",
            s(&out),
            "--map",
            s(&m),
        ],
        &["joint map: panda_joint4", "outside its limits"],
    );
    let m = map("width.toml", "[fields]\ntip = \"observation.state[0:3]\"\n");
    fails(
        &[
            "import",
            "lerobot",
            s(&v30),
            "--out",
            s(&out),
            "--map",
            s(&m),
        ],
        &["joint map: tip", "gives 3 values", "needs 7"],
    );
}

/// Another robot's tip trajectories: a map that gives only the tip, for a robot model none of
/// whose joints the dataset has, makes tip-trajectory recordings (q NaN) whose export holds the
/// dataset's tip poses.
#[test]
fn tip_only_import_keeps_the_tip() {
    let d = tempdir("lerobot-tip");
    let demos = demos(&d, "1", "1");
    let v30 = d.join("v30");
    export(
        &demos,
        &v30,
        &["--format", "lerobot", "--primitive", "insert"],
    );
    let m = d.join("tip.toml");
    std::fs::write(
        &m,
        "segment_by = \"episode\"\n[primitives]\ninsert = \"insert_tip\"\n[fields]\ntip = \"observation.tip_pose\"\n",
    )
    .unwrap();
    let out = d.join("imported");
    let report = import(&v30, &out, &["--map", s(&m), "--robot", "ur3-wrist"]);
    assert_eq!(report["tip_only"], true);
    let flat = d.join("flat");
    export(&out, &flat, &["--format", "lerobot", "--action", "tip"]);
    let (ds, got) = all_values(&flat);
    let (src, want) = all_values(&v30);
    let col = |ds: &Dataset, name: &str| feature_names(ds).iter().position(|f| f == name).unwrap();
    let (ti, si) = (
        col(&ds, "observation.tip_pose"),
        col(&src, "observation.tip_pose"),
    );
    assert_eq!(got.len(), want.len());
    for (a, b) in got.iter().zip(&want) {
        assert_eq!(a.1[ti], b.1[si], "tip poses of episode {}", a.0);
        // ur3-wrist: 9 joints, NaN without a source, then the jaw the dataset has.
        for row in a.1[col(&ds, "observation.state")].chunks(10) {
            assert!(
                row[..9].iter().all(|v| v.is_nan()),
                "q is NaN without joints"
            );
            assert!(row[9].is_finite(), "the jaw comes by name");
        }
    }
    assert_eq!(ds.episodes[0].tasks, ["insert_tip"]);
    let action = ds.features.iter().find(|f| f.name == "action").unwrap();
    assert_eq!(action.names[..3], ["x", "y", "z"]);
}
