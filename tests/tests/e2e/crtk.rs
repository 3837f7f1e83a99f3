//! The CRTK backend and `--ros2` against an independent DDS implementation: Eclipse Cyclone DDS
//! (the library behind `rmw_cyclonedds_cpp`) through its Python binding, with ROS 2 type names
//! on the wire. `tests/python/crtk_fake_arms.py` is a fake CRTK arm pair (operating states,
//! state commands, `servo_jp` integrated into `measured_js`); `tests/python/ros2_listen.py`
//! subscribes to the `--ros2` topics. Both need `SUTURE_CYCLONEDDS_PYTHON` (a Python with
//! `cyclonedds`; `make test` installs it) and are skipped, saying so, without it.

use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::Value;

use crate::util::{Server, suture_bin};

fn python() -> Option<PathBuf> {
    match std::env::var_os("SUTURE_CYCLONEDDS_PYTHON") {
        Some(p) if PathBuf::from(&p).is_file() => Some(p.into()),
        _ => {
            eprintln!(
                "skipped: SUTURE_CYCLONEDDS_PYTHON is unset or missing (make test installs Python cyclonedds and sets it)"
            );
            None
        }
    }
}

fn script(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("python")
        .join(name)
}

/// A ROS domain of this test process (tests run in parallel, and so may other checkouts).
fn domain(offset: u32) -> u16 {
    (10 + (std::process::id() * 2 + offset) % 200) as u16
}

/// A Python peer: its stdin, and every JSON line it printed so far.
struct Peer {
    child: Child,
    stdin: Option<ChildStdin>,
    lines: Arc<Mutex<Vec<Value>>>,
}

impl Drop for Peer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Peer {
    fn start(python: &PathBuf, script_name: &str, args: &[String]) -> Self {
        let mut child = Command::new(python)
            .arg(script(script_name))
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        let lines = Arc::new(Mutex::new(Vec::new()));
        let sink = lines.clone();
        std::thread::Builder::new()
            .name(format!("peer-{script_name}"))
            .spawn(move || {
                for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                    if let Ok(v) = serde_json::from_str::<Value>(&line) {
                        sink.lock().unwrap().push(v);
                    }
                }
            })
            .unwrap();
        let peer = Self {
            stdin: child.stdin.take(),
            child,
            lines,
        };
        peer.wait_for("ready", Duration::from_secs(20), |v| v["ev"] == "ready");
        peer
    }

    fn say(&mut self, line: &str) {
        let stdin = self.stdin.as_mut().unwrap();
        writeln!(stdin, "{line}").unwrap();
        stdin.flush().unwrap();
    }

    /// The first line (from the start) that `pred` accepts, waiting up to `timeout`.
    fn wait_for(&self, what: &str, timeout: Duration, pred: impl Fn(&Value) -> bool) -> Value {
        let until = Instant::now() + timeout;
        loop {
            if let Some(v) = self.lines.lock().unwrap().iter().find(|v| pred(v)) {
                return v.clone();
            }
            assert!(
                Instant::now() < until,
                "the peer printed no {what} within {timeout:?}: {:?}",
                self.lines.lock().unwrap()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn count(&self, pred: impl Fn(&Value) -> bool) -> usize {
        self.lines
            .lock()
            .unwrap()
            .iter()
            .filter(|v| pred(v))
            .count()
    }
}

const NS: [&str; 2] = ["/suture_test/PSM1", "/suture_test/PSM2"];

/// The fake arm pair with the built-in `panda-wrist`'s joints, at its home.
fn fake_arms(python: &PathBuf, domain: u16) -> Peer {
    let robot = suture_kinematics::Robot::builtin("panda-wrist").unwrap();
    let names: Vec<&str> = robot.joint_names().collect();
    fake_arms_with(python, domain, &names, robot.home())
}

fn fake_arms_with(python: &PathBuf, domain: u16, names: &[&str], q0: &[f64]) -> Peer {
    let q0: Vec<String> = q0.iter().map(f64::to_string).collect();
    let mut args = vec!["--domain".to_owned(), domain.to_string()];
    for ns in NS {
        args.extend(["--ns".to_owned(), ns.to_owned()]);
    }
    args.extend([
        "--joints".to_owned(),
        names.join(","),
        "--q0".to_owned(),
        q0.join(","),
    ]);
    Peer::start(python, "crtk_fake_arms.py", &args)
}

fn crtk_server(data: &std::path::Path, domain: u16, extra: &[&str]) -> Command {
    let mut cmd = Command::new(suture_bin());
    cmd.args([
        "serve",
        "--addr",
        "127.0.0.1:0",
        "--backend",
        "crtk",
        "--crtk",
    ])
    .arg(format!("primary={},secondary={}", NS[0], NS[1]))
    .arg("--ros-domain-id")
    .arg(domain.to_string())
    // A watchdog above the default 50 ms: the fake arms are Python on a machine that runs
    // other suites beside this one, and a 50 ms pause of theirs is not the server's fault.
    .args(["--crtk-watchdog-ms", "250"])
    .arg("--data-dir")
    .arg(data)
    .arg("--models")
    .arg(data.join("no-models"))
    .args(extra)
    .env_remove("SUTURE_TOKEN")
    .env("RUST_LOG", "warn,ros2_client::distributions=error")
    .stderr(Stdio::inherit());
    cmd
}

fn state_of(fake: &Peer, ns: &str, state: &str) -> usize {
    fake.count(|v| v["ev"] == "state" && v["ns"] == ns && v["state"] == state)
}

fn commanded(fake: &Peer, ns: &str, command: &str) -> usize {
    fake.count(|v| v["ev"] == "command" && v["ns"] == ns && v["command"] == command)
}

async fn wait_task(server: &Server, timeout: Duration, pred: impl Fn(&Value) -> bool) -> Value {
    let until = Instant::now() + timeout;
    loop {
        let t = server.get("/task").await;
        if pred(&t) {
            return t;
        }
        assert!(Instant::now() < until, "task never got there: {t}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// The fake arms' `servo_jp` statistics (asked for now).
fn fake_stats(fake: &mut Peer) -> Value {
    let before = fake.count(|v| v["ev"] == "stats");
    fake.say("stats");
    let until = Instant::now() + Duration::from_secs(5);
    loop {
        let got: Vec<Value> = fake
            .lines
            .lock()
            .unwrap()
            .iter()
            .filter(|v| v["ev"] == "stats")
            .cloned()
            .collect();
        if got.len() > before {
            return got[got.len() - 1].clone();
        }
        assert!(Instant::now() < until, "no stats from the fake arms");
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The whole CRTK life cycle against the fake arms: connect (joints checked), Go enables and
/// homes the arms and runs a one-stitch plan to completion on them, the e-stop disables them,
/// a paused task pauses them (no servo_jp while paused) and resuming completes the run,
/// an arm's FAULT faults the task with the arm's reason, and a silent arm faults it through
/// the watchdog.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_plan_runs_on_crtk_arms_and_their_faults_fault_the_task() {
    let Some(python) = python() else { return };
    let domain = domain(0);
    let mut fake = fake_arms(&python, domain);
    let dir = tempfile_dir("crtk-run");
    let server = Server::from_command(crtk_server(&dir, domain, &[]));

    let robot = server.get("/robot").await;
    assert_eq!(robot["backend"], "crtk", "{robot}");
    assert_eq!(robot["success_checks"], "joint_settle", "{robot}");
    assert!(robot["world"].is_null(), "{robot}");
    let crtk = server.get("/robot/crtk").await;
    assert_eq!(crtk["arms"][0]["namespace"], NS[0], "{crtk}");
    assert_eq!(crtk["arms"][0]["state"], "DISABLED", "{crtk}");

    // A one-stitch plan of the same cell.
    let mut plan = server.get("/plan").await;
    plan["stitches"].as_array_mut().unwrap().truncate(1);
    let (s, v) = server
        .call(reqwest::Method::PUT, "/plan", Some(&plan))
        .await;
    assert_eq!(s, 200, "{v}");

    let t0 = Instant::now();
    let (executing, finished) = server.go_and_watch(Duration::from_secs(90)).await;
    let run_s = t0.elapsed().as_secs_f64();
    for ns in NS {
        assert_eq!(commanded(&fake, ns, "enable"), 1, "{ns}");
        assert_eq!(commanded(&fake, ns, "home"), 1, "{ns}");
    }
    let finished = finished.expect("the run did not finish");
    let task = server.get("/task").await;
    assert_eq!(finished["outcome"], "completed", "{finished} {task}");
    assert_eq!(task["completed_stitches"], 1, "{task}");
    assert!(!executing.is_empty());
    let stats = fake_stats(&mut fake);
    for ns in NS {
        let a = &stats["arms"][ns];
        assert!(a["servo_jp"].as_u64().unwrap() > 100, "{stats}");
        assert_eq!(a["servo_ignored"], 0, "{stats}");
    }
    let crtk = server.get("/robot/crtk").await;
    eprintln!(
        "crtk run: one stitch in {run_s:.1} s; fake arms {}; server {}",
        stats["arms"], crtk["servo_jp"]
    );

    // The e-stop disables both arms.
    let disabled_before: Vec<usize> = NS
        .iter()
        .map(|ns| state_of(&fake, ns, "DISABLED"))
        .collect();
    let (s, v) = server.call(reqwest::Method::POST, "/estop", None).await;
    assert_eq!(s, 200, "{v}");
    let until = Instant::now() + Duration::from_secs(2);
    for (ns, before) in NS.iter().zip(disabled_before) {
        while state_of(&fake, ns, "DISABLED") <= before {
            assert!(
                Instant::now() < until,
                "{ns} was not disabled by the e-stop"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_eq!(commanded(&fake, ns, "disable"), 1, "{ns}");
    }
    for path in ["/estop/release", "/task/reset"] {
        let (s, v) = server.call(reqwest::Method::POST, path, None).await;
        assert_eq!(s, 200, "{path}: {v}");
    }

    // Pausing the task pauses the arms, and no servo_jp reaches them while paused; resuming
    // resumes them first, and the run completes.
    let (s, v) = server
        .call(reqwest::Method::PUT, "/plan", Some(&plan))
        .await;
    assert_eq!(s, 200, "{v}");
    let (s, v) = server.call(reqwest::Method::POST, "/plan/go", None).await;
    assert_eq!(s, 202, "{v}");
    wait_task(&server, Duration::from_secs(20), |t| {
        !t["running"].is_null()
    })
    .await;
    let (s, v) = server
        .call(reqwest::Method::POST, "/task/pause", None)
        .await;
    assert_eq!(s, 200, "{v}");
    let until = Instant::now() + Duration::from_secs(5);
    for ns in NS {
        while state_of(&fake, ns, "PAUSED") == 0 {
            if Instant::now() >= until {
                let crtk = server.get("/robot/crtk").await;
                let task = server.get("/task").await;
                panic!(
                    "{ns} was not paused: {} pause commands; {crtk}; {task}",
                    commanded(&fake, ns, "pause")
                );
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_eq!(commanded(&fake, ns, "pause"), 1, "{ns}");
    }
    let task = server.get("/task").await;
    assert_eq!(task["meta_state"], "paused", "{task}");
    let crtk = server.get("/robot/crtk").await;
    assert_eq!(crtk["arms"][0]["state"], "PAUSED", "{crtk}");
    let before = fake_stats(&mut fake);
    std::thread::sleep(Duration::from_millis(300));
    let after = fake_stats(&mut fake);
    for ns in NS {
        assert_eq!(
            before["arms"][ns]["servo_jp"], after["arms"][ns]["servo_jp"],
            "servo_jp reached {ns} while paused"
        );
    }
    let enabled_before: Vec<usize> = NS.iter().map(|ns| state_of(&fake, ns, "ENABLED")).collect();
    let (s, v) = server
        .call(reqwest::Method::POST, "/task/resume", None)
        .await;
    assert_eq!(s, 200, "{v}");
    for (ns, before) in NS.iter().zip(enabled_before) {
        assert_eq!(commanded(&fake, ns, "resume"), 1, "{ns}");
        assert!(
            state_of(&fake, ns, "ENABLED") > before,
            "{ns} was not resumed"
        );
    }
    let task = wait_task(&server, Duration::from_secs(90), |t| {
        t["phase"] == "done" || t["meta_state"] == "fault"
    })
    .await;
    assert_eq!(task["phase"], "done", "{task}");
    assert_eq!(task["run_outcome"], "completed", "{task}");

    // An arm that goes FAULT faults the task with its reason.
    let (s, v) = server
        .call(reqwest::Method::PUT, "/plan", Some(&plan))
        .await;
    assert_eq!(s, 200, "{v}");
    let err = fault_under_a_motion(
        &server,
        &mut fake,
        &format!("fault {} joint 3 encoder and potentiometer disagree", NS[0]),
    )
    .await;
    assert!(
        err.contains("encoder and potentiometer disagree") && err.contains(NS[0]),
        "{err}"
    );

    // A silent arm faults it through the watchdog.
    let (s, v) = server
        .call(reqwest::Method::POST, "/task/reset", None)
        .await;
    assert_eq!(s, 200, "{v}");
    let err = fault_under_a_motion(&server, &mut fake, &format!("silent {}", NS[1])).await;
    assert!(
        err.contains("no measured_js") && err.contains(NS[1]),
        "{err}"
    );
}

/// Go, and once a motion runs, tells the fake arms `line`: the task must fault; its
/// `last_error`.
async fn fault_under_a_motion(server: &Server, fake: &mut Peer, line: &str) -> String {
    let (s, v) = server.call(reqwest::Method::POST, "/plan/go", None).await;
    assert_eq!(s, 202, "{v}");
    wait_task(server, Duration::from_secs(20), |t| !t["running"].is_null()).await;
    fake.say(line);
    let task = wait_task(server, Duration::from_secs(20), |t| {
        t["meta_state"] == "fault"
    })
    .await;
    task["last_error"].as_str().unwrap_or_default().to_owned()
}

/// Joints that are not the plan's robot model's are a clear error at start.
/// Two dVRK PSMs over CRTK: fake arms with `dvrk-psm`'s joint names (the dVRK's own
/// `measured_js` names), at its home with the insertion in metres, and
/// `serve --backend crtk --plan` of a one-stitch PSM plan: Go enables and homes them and
/// completes the stitch; every `servo_jp` they took stayed inside the PSM's limits, and the
/// insertion moved by centimetres (metres on the wire, not radians).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_psm_plan_runs_on_crtk_psms() {
    let Some(python) = python() else { return };
    let domain = domain(2);
    let psm = suture_kinematics::Robot::builtin("dvrk-psm").unwrap();
    let names: Vec<&str> = psm.joint_names().collect();
    let mut fake = fake_arms_with(&python, domain, &names, psm.home());
    let dir = tempfile_dir("crtk-psm");
    let mut plan: Value = serde_json::from_slice(
        &Command::new(suture_bin())
            .args(["plan", "default", "--robot", "dvrk-psm"])
            .output()
            .unwrap()
            .stdout,
    )
    .unwrap();
    plan["stitches"].as_array_mut().unwrap().truncate(1);
    let file = dir.join("psm-plan.json");
    std::fs::write(&file, plan.to_string()).unwrap();
    let server = Server::from_command(crtk_server(
        &dir,
        domain,
        &["--plan", file.to_str().unwrap()],
    ));
    let robot = server.get("/robot").await;
    assert_eq!(robot["robot"], "dvrk-psm", "{robot}");
    let (executing, finished) = server.go_and_watch(Duration::from_secs(120)).await;
    let task = server.get("/task").await;
    let finished = finished.unwrap_or_else(|| panic!("the run did not finish: {task}"));
    assert_eq!(finished["outcome"], "completed", "{finished} {task}");
    assert_eq!(task["completed_stitches"], 1, "{task}");
    assert!(!executing.is_empty());
    let stats = fake_stats(&mut fake);
    for ns in NS {
        assert_eq!(commanded(&fake, ns, "enable"), 1, "{ns}");
        assert_eq!(commanded(&fake, ns, "home"), 1, "{ns}");
        let a = &stats["arms"][ns];
        assert!(a["servo_jp"].as_u64().unwrap() > 100, "{stats}");
        let lo: Vec<f64> = serde_json::from_value(a["target_min"].clone()).unwrap();
        let hi: Vec<f64> = serde_json::from_value(a["target_max"].clone()).unwrap();
        for (i, l) in psm.limits().iter().enumerate() {
            assert!(
                lo[i] >= l.lower && hi[i] <= l.upper,
                "{ns} joint {i}: {stats}"
            );
        }
        let travel = hi[2] - lo[2];
        assert!(
            (0.005..0.2).contains(&travel),
            "{ns}: the insertion moved {travel} m: {stats}"
        );
    }
}

#[test]
fn crtk_arms_with_other_joints_are_refused_at_start() {
    let Some(python) = python() else { return };
    let domain = domain(1);
    let _fake = fake_arms_with(
        &python,
        domain,
        &["outer_yaw", "outer_pitch", "outer_insertion"],
        &[0.0, 0.0, 0.1],
    );
    let dir = tempfile_dir("crtk-mismatch");
    let out = crtk_server(&dir, domain, &[])
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("joint counts and names must match") && stderr.contains("outer_yaw"),
        "{stderr}"
    );
    assert!(
        stderr.contains("--plan") && stderr.contains("dvrk-psm"),
        "the refusal says how to start a PSM cell: {stderr}"
    );
}

/// `--ros2` with the simulator: a Cyclone DDS subscriber sees each arm's joints and tip pose,
/// the task state and the run's events.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_server_run_is_on_the_ros2_graph() {
    let Some(python) = python() else { return };
    let domain = domain(2);
    let listener = Peer::start(
        &python,
        "ros2_listen.py",
        &[
            "--domain".to_owned(),
            domain.to_string(),
            "--seconds".to_owned(),
            "6".to_owned(),
        ],
    );
    let dir = tempfile_dir("ros2-graph");
    let mut cmd = Command::new(suture_bin());
    cmd.args([
        "serve",
        "--addr",
        "127.0.0.1:0",
        "--sim-speed",
        "5",
        "--ros2",
    ])
    .arg("--ros-domain-id")
    .arg(domain.to_string())
    .arg("--data-dir")
    .arg(&*dir)
    .arg("--models")
    .arg(dir.join("no-models"))
    .env_remove("SUTURE_TOKEN")
    .env("RUST_LOG", "warn,ros2_client::distributions=error")
    .stderr(Stdio::inherit());
    let server = Server::from_command(cmd);
    // Discovery first (events are kept for late subscribers, but not forever).
    tokio::time::sleep(Duration::from_secs(1)).await;
    let (s, v) = server.call(reqwest::Method::POST, "/task/home", None).await;
    assert_eq!(s, 200, "{v}");
    let summary = listener.wait_for("summary", Duration::from_secs(20), |v| v["ev"] == "summary");
    let count = &summary["count"];
    let last = &summary["last"];
    for arm in ["primary", "secondary"] {
        let js = format!("/suture/{arm}/measured_js");
        // 100 Hz for the seconds the server ran (a few of the listener's six).
        assert!(count[&js].as_u64().unwrap() > 100, "{summary}");
        assert_eq!(
            last[&js]["position"].as_array().unwrap().len(),
            10,
            "{summary}"
        );
        assert_eq!(last[&js]["name"][0], "panda_joint1", "{summary}");
        let cp = format!("/suture/{arm}/measured_cp");
        assert!(count[&cp].as_u64().unwrap() > 100, "{summary}");
        assert_eq!(last[&cp]["frame_id"], "world", "{summary}");
    }
    assert!(
        count["/suture/task/state"].as_u64().unwrap() >= 1,
        "{summary}"
    );
    assert!(last["/suture/task/state"]["phase"].is_string(), "{summary}");
    let kinds = summary["event_kinds"].as_array().unwrap();
    assert!(kinds.iter().any(|k| k == "transition"), "{summary}");
    assert!(kinds.iter().any(|k| k == "loop"), "{summary}");
}

/// A fresh scratch directory, removed when dropped.
struct Scratch(PathBuf);

impl std::ops::Deref for Scratch {
    type Target = std::path::Path;
    fn deref(&self) -> &std::path::Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn tempfile_dir(name: &str) -> Scratch {
    let d = std::env::temp_dir().join(format!("suture-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    Scratch(d)
}
