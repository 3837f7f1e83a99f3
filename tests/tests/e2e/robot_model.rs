//! One robot model for every viewer: `GET /api/v1/robot/model` through the real binary, against
//! golden fixtures that the web's vitest suite reads too (`tests/data/robot_model/`,
//! README there): the default plan (`suture plan default`), forward kinematics of every built-in
//! robot (`suture kinematics fk`) and the served model of each. The served URDF's chain to each
//! arm's tip, loaded by `suture-kinematics` itself, must put the tip where the plan's base pose
//! times the CLI's FK puts it.
//!
//! `UPDATE_EXPECT=1 cargo test -p suture-server --test robot_model` rewrites the fixtures.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] fns

use suture_tests::{ok, rows, suture};

use std::path::PathBuf;
use std::process::{Command, Stdio};

use nalgebra::{Isometry3, Matrix4};
use serde_json::{Value, json};
use suture_kinematics::{BUILTIN_ROBOTS, Robot};

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("data/robot_model")
        .join(name)
}

/// Compares `actual` with the fixture `name` (or rewrites it under `UPDATE_EXPECT=1`).
fn golden(name: &str, actual: &str) {
    let path = data(name);
    if std::env::var_os("UPDATE_EXPECT").is_some() {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, actual).unwrap();
        return;
    }
    let expected = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (UPDATE_EXPECT=1 writes it)", path.display()));
    assert!(
        expected == actual,
        "{} differs from what the binary gives now (UPDATE_EXPECT=1 rewrites it)",
        path.display()
    );
}

/// Joint samples of a robot: home, and two deterministic poses well inside the limits.
fn samples(robot: &Robot) -> Vec<Vec<f64>> {
    let home = robot.home().to_vec();
    let mut out = vec![home.clone()];
    for (k, amp) in [(1.0, 0.35), (2.0, 0.6)] {
        out.push(
            home.iter()
                .zip(robot.limits())
                .enumerate()
                .map(|(i, (&h, l))| {
                    let q = h + amp * (k * (i as f64 + 1.0)).sin() * (l.upper - l.lower) / 2.0;
                    let m = 0.1 * (l.upper - l.lower);
                    // Rounded so the fixture's q strings are exact.
                    (q.clamp(l.lower + m, l.upper - m) * 1e6).round() / 1e6
                })
                .collect(),
        );
    }
    out
}

fn csv(q: &[f64]) -> String {
    q.iter().map(f64::to_string).collect::<Vec<_>>().join(",")
}

fn fk_cli(robot: &str, q: &[f64]) -> Value {
    let out = suture(&["kinematics", "fk", "--robot", robot, "--q", &csv(q)]);
    serde_json::from_str(&ok(&out)).unwrap()
}

fn matrix(rows: &[Vec<f64>]) -> Matrix4<f64> {
    Matrix4::from_fn(|r, c| rows[r][c])
}

fn iso_matrix(iso: &Isometry3<f64>) -> Matrix4<f64> {
    iso.to_homogeneous()
}

#[test]
fn golden_default_plan() {
    golden("plan_default.json", &ok(&suture(&["plan", "default"])));
}

/// `fk.json`: per robot, joint samples and the pose `suture kinematics fk` prints for each.
#[test]
fn golden_fk_of_every_builtin_robot() {
    let mut robots = serde_json::Map::new();
    for name in BUILTIN_ROBOTS {
        let robot = Robot::builtin(name).unwrap();
        let cases: Vec<Value> = samples(&robot)
            .into_iter()
            .map(|q| {
                let v = fk_cli(name, &q);
                json!({"q": q, "frame": v["frame"], "pose": v["pose"]})
            })
            .collect();
        robots.insert(name.to_owned(), json!({"dof": robot.dof(), "cases": cases}));
    }
    let text = serde_json::to_string_pretty(&json!({
        "generator": "suture kinematics fk --robot R --q Q (tests/tests/e2e/robot_model.rs)",
        "robots": robots,
    }))
    .unwrap();
    golden("fk.json", &(text + "\n"));
}

struct Server {
    child: std::process::Child,
    base: String,
    token: String,
    _dir: tempfile::TempDir,
}

impl Drop for Server {
    fn drop(&mut self) {
        suture_tests::stop(&mut self.child);
    }
}

fn serve() -> Server {
    let dir = tempfile::tempdir().unwrap();
    let mut cmd = Command::new(suture_tests::suture_bin());
    cmd.args([
        "serve",
        "--addr",
        "127.0.0.1:0",
        "--rt-priority",
        "0",
        "--data-dir",
    ])
    .arg(dir.path())
    .arg("--models")
    .arg(dir.path().join("models"))
    .env_remove("SUTURE_TOKEN")
    .env("RUST_LOG", "warn")
    .stderr(Stdio::inherit());
    let s = suture_tests::spawn_server(cmd).unwrap();
    Server {
        child: s.child,
        base: s.base,
        token: s.token,
        _dir: dir,
    }
}

async fn get(srv: &Server, path: &str) -> (reqwest::StatusCode, Value) {
    let r = reqwest::Client::new()
        .get(format!("{}/api/v1{path}", srv.base))
        .bearer_auth(&srv.token)
        .send()
        .await
        .unwrap();
    (r.status(), r.json().await.unwrap_or(Value::Null))
}

/// Every built-in robot's served model is the golden one, and its URDF (read by
/// `suture-kinematics`) puts each arm's tip at `world_from_base * suture kinematics fk`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn served_model_of_every_builtin_robot_matches_the_cli_fk() {
    let srv = serve();
    let (status, default) = get(&srv, "/robot/model").await;
    assert_eq!(status, 200, "{default}");
    assert_eq!(default["robot"], "panda-wrist", "the default plan's robot");
    let (status, bad) = get(&srv, "/robot/model?robot=nope").await;
    assert_eq!(status, 400, "{bad}");
    assert_eq!(bad["error"]["code"], "bad_request");

    let plan: Value =
        serde_json::from_str(&std::fs::read_to_string(data("plan_default.json")).unwrap()).unwrap();
    let fk: Value =
        serde_json::from_str(&std::fs::read_to_string(data("fk.json")).unwrap()).unwrap();
    let base = |arm: &str| {
        let p = &plan["cell"][format!("{arm}_base")];
        let xyz: Vec<f64> = rows(&json!([p["position_m"]]))[0].clone();
        let rpy: Vec<f64> = rows(&json!([p["rpy_rad"]]))[0].clone();
        Isometry3::from_parts(
            nalgebra::Translation3::new(xyz[0], xyz[1], xyz[2]),
            nalgebra::UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
        )
    };
    for name in BUILTIN_ROBOTS {
        let (status, model) = get(&srv, &format!("/robot/model?robot={name}")).await;
        assert_eq!(status, 200, "{model}");
        golden(
            &format!("{name}.model.json"),
            &(serde_json::to_string_pretty(&model).unwrap() + "\n"),
        );
        let urdf = model["urdf"].as_str().unwrap();
        assert_eq!(model["arms"].as_array().unwrap().len(), 2);
        for arm in model["arms"].as_array().unwrap() {
            let a = arm["arm"].as_str().unwrap();
            let tip = arm["tip_link"].as_str().unwrap();
            // The cell URDF's chain from world to this arm's tip, as the kinematics loads it.
            let cell = Robot::from_urdf_str(urdf, Some(tip)).unwrap();
            let names: Vec<&str> = cell.joint_names().collect();
            let want: Vec<&str> = arm["joint_names"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_str().unwrap())
                .collect();
            assert_eq!(names, want, "{name} {a}: moving joints in q order");
            let mut ws = cell.workspace();
            for case in fk["robots"][name]["cases"].as_array().unwrap() {
                let q: Vec<f64> = rows(&json!([case["q"]]))[0].clone();
                let world_from_tip = cell.forward(&q, &mut ws).unwrap().to_row_major_4x4();
                let got = Matrix4::from_row_slice(&world_from_tip);
                let want = iso_matrix(&base(a)) * matrix(&rows(&case["pose"]));
                let err = (got - want).abs().max();
                assert!(
                    err < 1e-9,
                    "{name} {a} q={q:?}: served URDF vs CLI FK differ by {err}"
                );
            }
        }
    }
}
