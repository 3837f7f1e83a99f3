//! The real `suture serve` binary on a free loopback port with a temporary data dir, driven
//! over HTTP and WebSocket: auth and the token file, the default plan run to the end, e-stop in
//! the middle of an insert, primitives in the right and wrong phases, plan validation and
//! optimisation, runs and recordings persisted (and recovered after a kill -9), a teleoperated
//! demonstration recorded, read back and exported, models listed and reloaded.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] fns

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use reqwest::StatusCode;
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message as WsMessage;

struct Server {
    child: Child,
    base: String,
    token: String,
    dir: PathBuf,
    _tmp: Option<tempfile::TempDir>,
    http: reqwest::Client,
}

impl Drop for Server {
    fn drop(&mut self) {
        suture_tests::stop(&mut self.child);
    }
}

fn start(sim_speed: f64, extra: &[&str], env_token: Option<&str>) -> Server {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_owned();
    let mut s = start_in(&dir, sim_speed, extra, env_token);
    s._tmp = Some(tmp);
    s
}

fn start_in(dir: &Path, sim_speed: f64, extra: &[&str], env_token: Option<&str>) -> Server {
    let mut cmd = Command::new(suture_tests::suture_bin());
    cmd.args(["serve", "--addr", "127.0.0.1:0", "--data-dir"])
        .arg(dir)
        .arg("--models")
        .arg(dir.join("models"))
        .args(["--sim-speed", &sim_speed.to_string()])
        .args(extra)
        .env_remove("SUTURE_TOKEN")
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit());
    if let Some(t) = env_token {
        cmd.env("SUTURE_TOKEN", t);
    }
    let spawned = suture_tests::spawn_server(cmd).unwrap();
    Server {
        child: spawned.child,
        base: spawned.base,
        token: spawned.token,
        dir: dir.to_owned(),
        _tmp: None,
        http: reqwest::Client::new(),
    }
}

impl Server {
    fn url(&self, path: &str) -> String {
        format!("{}/api/v1{path}", self.base)
    }

    async fn get(&self, path: &str) -> (StatusCode, Value) {
        let r = self
            .http
            .get(self.url(path))
            .bearer_auth(&self.token)
            .send()
            .await
            .unwrap();
        let s = r.status();
        (s, r.json().await.unwrap_or(Value::Null))
    }

    async fn post(&self, path: &str, body: Option<Value>) -> (StatusCode, Value) {
        let mut req = self.http.post(self.url(path)).bearer_auth(&self.token);
        if let Some(b) = body {
            req = req.json(&b);
        }
        let r = req.send().await.unwrap();
        let s = r.status();
        (s, r.json().await.unwrap_or(Value::Null))
    }

    async fn put(&self, path: &str, body: &Value) -> (StatusCode, Value) {
        let r = self
            .http
            .put(self.url(path))
            .bearer_auth(&self.token)
            .json(body)
            .send()
            .await
            .unwrap();
        let s = r.status();
        (s, r.json().await.unwrap_or(Value::Null))
    }

    async fn task(&self) -> Value {
        let (s, v) = self.get("/task").await;
        assert_eq!(s, StatusCode::OK);
        v
    }

    /// Polls the task until `pred` holds.
    async fn wait_task(&self, what: &str, timeout_s: u64, pred: impl Fn(&Value) -> bool) -> Value {
        let until = Instant::now() + Duration::from_secs(timeout_s);
        loop {
            let t = self.task().await;
            if pred(&t) {
                return t;
            }
            assert!(Instant::now() < until, "timed out waiting for {what}: {t}");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    async fn q(&self, arm: &str) -> Vec<f64> {
        let (s, v) = self.get("/robot").await;
        assert_eq!(s, StatusCode::OK);
        serde_json::from_value(v["arms"][arm]["q"].clone()).unwrap()
    }
}

fn idle(t: &Value) -> bool {
    t["running"].is_null()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tokens_health_and_401s() {
    let srv = start(1.0, &[], None);
    // Health needs no token.
    let r = srv.http.get(srv.url("/health")).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    assert_eq!(r.json::<Value>().await.unwrap()["status"], "ok");
    // Everything else does: none, wrong, right (header or query).
    for path in [
        "/task",
        "/robot",
        "/diagnostics",
        "/plan",
        "/models",
        "/runs",
        "/recordings",
        "/audit",
        "/openapi.json",
    ] {
        let r = srv.http.get(srv.url(path)).send().await.unwrap();
        assert_eq!(r.status(), StatusCode::UNAUTHORIZED, "{path}");
        let body: Value = r.json().await.unwrap();
        assert_eq!(body["error"]["code"], "unauthorized");
        assert!(body["error"]["message"].is_string());
        let r = srv
            .http
            .get(srv.url(path))
            .bearer_auth("wrong")
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::UNAUTHORIZED, "{path}");
        let (s, _) = srv.get(path).await;
        assert_eq!(s, StatusCode::OK, "{path}");
    }
    for path in ["/estop", "/plan/go", "/demos/start", "/models/reload"] {
        let r = srv.http.post(srv.url(path)).send().await.unwrap();
        assert_eq!(r.status(), StatusCode::UNAUTHORIZED, "{path}");
    }
    // The WebSockets need it too.
    for ws in ["/teleop", "/stream"] {
        let url = srv.url(ws).replace("http://", "ws://");
        match tokio_tungstenite::connect_async(url).await {
            Err(tokio_tungstenite::tungstenite::Error::Http(r)) => {
                assert_eq!(r.status(), 401, "{ws}")
            }
            other => panic!("{ws}: {other:?}"),
        }
    }
    // The 401s were audited, with the client's address.
    let (_, audit) = srv.get("/audit?limit=50").await;
    let rows = audit["audit"].as_array().unwrap();
    assert!(
        rows.iter().any(|r| r["command"] == "POST /api/v1/estop"
            && r["status"] == 401
            && r["client"].as_str().unwrap().starts_with("127.0.0.1:")),
        "{audit}"
    );
    // OpenAPI describes the API.
    let (s, doc) = srv.get("/openapi.json").await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(doc["openapi"], "3.1.0");
    assert!(doc["paths"]["/plan/go"]["post"].is_object());
    // Without web/dist, `/` is the placeholder page.
    let r = srv.http.get(format!("{}/", srv.base)).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    let r = srv
        .http
        .get(format!("{}?token={}", srv.url("/task"), srv.token))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    // The generated token was written 0600 into the data dir.
    let path = srv.dir.join("token");
    assert_eq!(std::fs::read_to_string(&path).unwrap().trim(), srv.token);
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&path).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600);
    }
    // The task starts enabled and idle; the robot reports both arms.
    let t = srv.task().await;
    for k in [
        "phase",
        "meta_state",
        "stitch",
        "completed_stitches",
        "total_stitches",
        "needle_holder",
        "allowed",
    ] {
        assert!(t.get(k).is_some(), "task lacks {k}: {t}");
    }
    assert_eq!(t["phase"], "idle");
    assert_eq!(t["meta_state"], "enabled");
    assert_eq!(t["total_stitches"], 10);
    let (_, robot) = srv.get("/robot").await;
    for arm in ["primary", "secondary"] {
        let a = &robot["arms"][arm];
        assert_eq!(a["q"].as_array().unwrap().len(), 10);
        assert!(a["mu"].as_f64().unwrap() > 0.0);
        assert!(a["H"].as_f64().is_some());
        assert!(a["tip"]["position_m"].is_array());
    }
    let (_, diag) = srv.get("/diagnostics").await;
    assert!(diag["control_loop"]["ticks"].as_u64().unwrap() > 0);
    // An unknown endpoint is a JSON 404.
    let (s, v) = srv.get("/nope").await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    assert_eq!(v["error"]["code"], "not_found");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn token_from_flag_and_env() {
    let srv = start(1.0, &["--token", "flag-token"], Some("env-token"));
    assert_eq!(srv.token, "flag-token");
    drop(srv);
    let srv = start(1.0, &[], Some("env-token"));
    assert_eq!(srv.token, "env-token");
    let (s, _) = srv.get("/task").await;
    assert_eq!(s, StatusCode::OK);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn default_plan_go_runs_every_stitch() {
    let srv = start(200.0, &[], None);
    let t0 = Instant::now();
    let (s, v) = srv.post("/plan/go", None).await;
    assert_eq!(s, StatusCode::ACCEPTED, "{v}");
    let run = v["run_id"].as_u64().unwrap();
    // Go again while running: 409.
    let (s, v) = srv.post("/plan/go", None).await;
    assert_eq!(s, StatusCode::CONFLICT, "{v}");
    let t = srv
        .wait_task("all stitches", 600, |t| {
            t["phase"] == "done" || t["meta_state"] == "fault"
        })
        .await;
    let elapsed = t0.elapsed();
    assert_eq!(t["phase"], "done", "{t}");
    assert_eq!(t["completed_stitches"], 10);
    assert_eq!(t["meta_state"], "enabled");
    assert_eq!(t["run_id"], run);
    assert_eq!(t["run_outcome"], "completed");
    // The world measured every stitch: entry and exit within 2 mm of the plan, the tip
    // imaged, the knot looped and pulled.
    let results = t["stitch_results"].as_array().unwrap();
    assert_eq!(results.len(), 10, "{t}");
    let mut worst = [0.0f64; 3];
    for (i, r) in results.iter().enumerate() {
        let e = r["entry_error_m"].as_f64().unwrap_or(f64::NAN);
        let x = r["exit_error_m"].as_f64().unwrap_or(f64::NAN);
        let img = r["imaging_error_m"].as_f64().unwrap_or(f64::NAN);
        assert!(e <= 2e-3 && x <= 2e-3, "stitch {i}: {r}");
        assert!(img < 5e-3, "stitch {i}: {r}");
        assert!(r["knot_loops"].as_f64().unwrap() >= 1.75, "stitch {i}: {r}");
        assert!(
            r["knot_pull_m"].as_f64().unwrap() >= 0.01,
            "stitch {i}: {r}"
        );
        worst = [worst[0].max(e), worst[1].max(x), worst[2].max(img)];
    }
    eprintln!(
        "worst entry error {:.3} mm, exit {:.3} mm, imaging {:.3} mm",
        worst[0] * 1e3,
        worst[1] * 1e3,
        worst[2] * 1e3
    );
    let (_, robot) = srv.get("/robot").await;
    let w = &robot["world"];
    assert!(
        w["needle"]["quaternion_xyzw"].as_array().unwrap().len() == 4,
        "{robot}"
    );
    assert_eq!(w["thread"].as_array().unwrap().len(), 24, "{w}");
    for arm in ["primary", "secondary"] {
        assert!(robot["arms"][arm]["mu"].as_f64().unwrap() > 0.0, "{robot}");
        assert_eq!(
            robot["arms"][arm]["force_cue_base"]
                .as_array()
                .unwrap()
                .len(),
            3
        );
    }
    let (_, diag) = srv.get("/diagnostics").await;
    eprintln!(
        "default plan: {:.1} s real, {:.1} s simulated; loop {}",
        elapsed.as_secs_f64(),
        robot["sim_time_s"].as_f64().unwrap(),
        diag["control_loop"]
    );
    assert_eq!(diag["control_loop"]["refused_targets"], 0);

    // Learning from the run: export its approach segments, train a ProMP on them, put it in the
    // model folder, and run again: the approach now executes the learned trajectory blended
    // with the geometric reference.
    let (_, runs) = srv.get("/runs").await;
    let rec = runs["runs"][0]["recording_id"].as_i64().unwrap();
    wait_recording(&srv, rec).await;
    let (s, ex) = srv
        .post(
            &format!("/recordings/{rec}/export"),
            Some(json!({"format": "parquet", "length": 60, "primitive": "approach", "arm": "primary"})),
        )
        .await;
    assert_eq!(s, StatusCode::OK, "{ex}");
    // Every approach of the run is an episode: at 200x an approach is a few ms of real time,
    // and its segment events carry the loop's simulated time, so the recording thread lagging
    // behind (or running ahead of) the frames cannot empty it.
    assert_eq!(ex["episodes"].as_array().unwrap().len(), 10, "{ex}");
    let data = suture_lfd::Dataset::load(
        Path::new(ex["out_dir"].as_str().unwrap()),
        "approach",
        "primary",
    )
    .unwrap();
    let model_dir = srv.dir.join("models").join("approach").join("primary");
    suture_lfd::train::train_native(&data, suture_lfd::Method::Promp, &model_dir).unwrap();
    let (_, models) = srv.post("/models/reload", None).await;
    assert_eq!(models["models"][0]["available"], true, "{models}");
    let url = format!(
        "{}?token={}",
        srv.url("/stream").replace("http://", "ws://"),
        srv.token
    );
    let (mut ws, _) = tokio_tungstenite::connect_async(url).await.unwrap();
    load_stitches(&srv, 2).await;
    let (s, v) = srv.post("/plan/go", None).await;
    assert_eq!(s, StatusCode::ACCEPTED, "{v}");
    let mut executing = Vec::new();
    let until = Instant::now() + Duration::from_secs(60);
    while Instant::now() < until {
        let Ok(Some(Ok(m))) = tokio::time::timeout(Duration::from_secs(5), ws.next()).await else {
            break;
        };
        let Some(m) = ws_json(m) else { continue };
        if m["type"] != "event" {
            continue;
        }
        let ev = &m["event"];
        if ev["kind"] == "executing" {
            executing.push(ev.clone());
        }
        if ev["kind"] == "run_finished" {
            assert_eq!(ev["outcome"], "completed", "{ev} {executing:?}");
            break;
        }
    }
    let approaches: Vec<&Value> = executing
        .iter()
        .filter(|e| e["activity"]["kind"] == "approach")
        .collect();
    assert_eq!(approaches.len(), 2, "{executing:?}");
    // The model was trained on every stitch of the run: both approaches run on it.
    for a in approaches {
        assert_eq!(a["outside_training_range"], json!([]), "{a}");
        assert_eq!(a["sources"], json!(["model", "geometric"]), "{a}");
        // The model leads between the approach's key configurations: its mean w is well above
        // the w = tanh(k / 2) = 0.05 the plan would hold it at; the arm without one has none.
        let w = a["mean_w"][0].as_f64().unwrap_or(f64::NAN);
        assert!(w > 0.1 && w <= 1.0, "{a}");
        assert_eq!(a["mean_w"][1], Value::Null, "{a}");
    }
    let others = executing
        .iter()
        .filter(|e| e["activity"]["kind"] == "insert");
    for e in others {
        assert_eq!(e["sources"], json!(["geometric", "geometric"]), "{e}");
    }
    assert_eq!(srv.task().await["phase"], "done");

    // A stitch with a bite 1 mm wider than every demonstration's (the default plan's stitches
    // all lie on two lines) is outside the model's training range: the approach runs on the
    // plan and says which condition field is outside.
    let (_, plan) = srv.get("/plan").await;
    let mut moved = plan.clone();
    let mut st = plan["stitches"][0].clone();
    st["insertion_cm"][1] = json!(st["insertion_cm"][1].as_f64().unwrap() + 0.1);
    st["exit_cm"][1] = json!(st["exit_cm"][1].as_f64().unwrap() - 0.1);
    moved["stitches"] = json!([st]);
    let (s, v) = srv.put("/plan", &moved).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    let (s, v) = srv.post("/plan/go", None).await;
    assert_eq!(s, StatusCode::ACCEPTED, "{v}");
    let until = Instant::now() + Duration::from_secs(60);
    let mut approach = None;
    while approach.is_none() && Instant::now() < until {
        let Ok(Some(Ok(m))) = tokio::time::timeout(Duration::from_secs(5), ws.next()).await else {
            break;
        };
        let Some(m) = ws_json(m) else { continue };
        if m["type"] == "event"
            && m["event"]["kind"] == "executing"
            && m["event"]["activity"]["kind"] == "approach"
        {
            approach = Some(m["event"].clone());
        }
    }
    let a = approach.expect("an approach");
    assert_eq!(a["sources"], json!(["geometric", "geometric"]), "{a}");
    let outside = a["outside_training_range"].as_array().unwrap();
    assert_eq!(outside.len(), 1, "{a}");
    let why = outside[0].as_str().unwrap();
    assert!(
        why.starts_with("approach/primary: ") && why.contains("outside ["),
        "{why}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn estop_in_the_middle_of_an_insert_faults_and_stops_motion() {
    let srv = start(5.0, &[], None);
    let (s, _) = srv.post("/plan/go", None).await;
    assert_eq!(s, StatusCode::ACCEPTED);
    srv.wait_task("insert running", 300, |t| {
        t["running"]["activity"] == "primitive" && t["running"]["kind"] == "insert"
    })
    .await;
    // Teleoperation is refused while the plan runs.
    let url = format!(
        "{}?token={}",
        srv.url("/teleop").replace("http://", "ws://"),
        srv.token
    );
    let (mut ws, _) = tokio_tungstenite::connect_async(url).await.unwrap();
    let _hello = ws.next().await.unwrap().unwrap();
    let input = json!({"type": "input", "linear": [0.01, 0.0, 0.0]}).to_string();
    ws.send(WsMessage::Text(input.clone().into()))
        .await
        .unwrap();
    let m = ws_json(ws.next().await.unwrap().unwrap()).unwrap();
    assert_eq!(m["type"], "error", "{m}");
    assert_eq!(m["code"], "conflict", "{m}");
    // Let the insert trajectory get under way.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let (s, v) = srv.post("/estop", None).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert_eq!(v["task"]["meta_state"], "fault");
    assert_eq!(v["task"]["estop_latched"], true);
    assert_eq!(v["task"]["phase"], "insert");
    tokio::time::sleep(Duration::from_millis(50)).await;
    let a = srv.q("primary").await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let b = srv.q("primary").await;
    assert_eq!(a, b, "no motion after the e-stop");
    let (_, robot) = srv.get("/robot").await;
    assert_eq!(robot["braked"], true);
    assert!(robot["executing"].is_null());
    // Honoured within one tick, measured by the loop itself; no telemetry frame reached the
    // recorder out of sequence while the run recorded.
    let (_, d) = srv.get("/diagnostics").await;
    let cl = &d["control_loop"];
    let latency = cl["estop_latency_ticks"].as_u64().unwrap_or(u64::MAX);
    assert!(latency <= 1, "e-stop latency {latency} ticks: {cl}");
    assert!(cl["estop_braked_tick"].as_u64() >= cl["estop_requested_tick"].as_u64());
    assert_eq!(d["recorder"]["frames_lost"], 0, "{d}");
    assert!(d["recorder"]["frames_written"].as_u64().unwrap() > 0, "{d}");
    // The run ended as failed and its recording holds the aborted insert.
    let (_, runs) = srv.get("/runs").await;
    assert_eq!(runs["runs"][0]["outcome"], "failed", "{runs}");
    let rec = runs["runs"][0]["recording_id"].as_i64().unwrap();
    let r = wait_recording(&srv, rec).await;
    assert_eq!(r["status"], "complete", "{r}");
    let info = inspect_bytes(&download(&srv, rec).await);
    assert!(info.aborted_segments >= 1, "{:?}", info.segments);
    ws.send(WsMessage::Text(input.into())).await.unwrap();
    let m = ws_json(ws.next().await.unwrap().unwrap()).unwrap();
    assert_eq!(m["code"], "fault", "{m}");
    drop(ws);
    // Motion commands: 503 while in fault.
    let (s, v) = srv.post("/plan/go", None).await;
    assert_eq!(s, StatusCode::SERVICE_UNAVAILABLE, "{v}");
    assert_eq!(v["error"]["code"], "fault");
    let (s, _) = srv
        .post("/primitives/insert", Some(json!({"stitch": 0})))
        .await;
    assert_eq!(s, StatusCode::SERVICE_UNAVAILABLE);
    let (s, _) = srv.post("/task/home", None).await;
    assert_eq!(s, StatusCode::SERVICE_UNAVAILABLE);
    // Reset needs the release first.
    let (s, v) = srv.post("/task/reset", None).await;
    assert_eq!(s, StatusCode::CONFLICT, "{v}");
    let (s, _) = srv.post("/estop/release", None).await;
    assert_eq!(s, StatusCode::OK);
    let (s, v) = srv.post("/task/reset", None).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert_eq!(v["task"]["meta_state"], "enabled");
    // Still no motion after the reset until something is commanded.
    let c = srv.q("primary").await;
    for (x, y) in b.iter().zip(&c) {
        assert!((x - y).abs() < 1e-6);
    }
    // The loop releases the brakes at its next tick.
    let until = Instant::now() + Duration::from_secs(2);
    loop {
        let (_, robot) = srv.get("/robot").await;
        if robot["braked"] == false {
            break;
        }
        assert!(Instant::now() < until, "the brakes stayed on: {robot}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn primitives_in_the_right_and_wrong_phases() {
    let srv = start(50.0, &[], None);
    // Not homed: a primitive is refused.
    let (s, v) = srv
        .post("/primitives/grasp", Some(json!({"stitch": 0})))
        .await;
    assert_eq!(s, StatusCode::CONFLICT, "{v}");
    let (s, _) = srv.post("/task/home", None).await;
    assert_eq!(s, StatusCode::OK);
    srv.wait_task("homed", 60, |t| t["homed"] == true && idle(t))
        .await;
    // Wrong phase: the 409 names the phase and the expected primitive.
    let (s, v) = srv
        .post("/primitives/grasp", Some(json!({"stitch": 0})))
        .await;
    assert_eq!(s, StatusCode::CONFLICT, "{v}");
    assert_eq!(v["error"]["code"], "conflict");
    assert_eq!(v["error"]["details"]["phase"], "approach");
    assert_eq!(
        v["error"]["details"]["expected_primitive"]["kind"],
        "approach"
    );
    assert!(v["error"]["message"].as_str().unwrap().contains("approach"));
    // Right phase.
    let (s, v) = srv
        .post("/primitives/approach", Some(json!({"stitch": 0})))
        .await;
    assert_eq!(s, StatusCode::ACCEPTED, "{v}");
    // Busy: one motion at a time.
    let (s, _) = srv
        .post("/primitives/grasp", Some(json!({"stitch": 0})))
        .await;
    assert_eq!(s, StatusCode::CONFLICT);
    srv.wait_task("approach done", 60, |t| t["phase"] == "grasp" && idle(t))
        .await;
    // Wrong stitch.
    let (s, _) = srv
        .post("/primitives/grasp", Some(json!({"stitch": 3})))
        .await;
    assert_eq!(s, StatusCode::CONFLICT);
    // No body: the current stitch.
    let (s, v) = srv.post("/primitives/grasp", None).await;
    assert_eq!(s, StatusCode::ACCEPTED, "{v}");
    let t = srv
        .wait_task("grasp done", 60, |t| t["phase"] == "insert" && idle(t))
        .await;
    assert_eq!(t["needle_holder"], "primary");
    // Unknown primitive and bad body.
    let (s, v) = srv.post("/primitives/teleport", None).await;
    assert_eq!(s, StatusCode::NOT_FOUND, "{v}");
    let (s, v) = srv
        .post("/primitives/insert", Some(json!({"stitch": "x"})))
        .await;
    assert_eq!(s, StatusCode::BAD_REQUEST, "{v}");
    assert_eq!(v["error"]["code"], "bad_request");
    // Pause / resume / abort around a running primitive.
    let (s, _) = srv.post("/primitives/insert", None).await;
    assert_eq!(s, StatusCode::ACCEPTED);
    let (s, v) = srv.post("/task/pause", None).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert_eq!(v["task"]["meta_state"], "paused");
    let (s, v) = srv.post("/task/abort", None).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    let t = srv.task().await;
    assert_eq!(t["phase"], "insert");
    assert!(idle(&t));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plans_are_validated_with_per_stitch_diagnostics() {
    let srv = start(1.0, &[], None);
    let (s, plan) = srv.get("/plan").await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(plan["stitches"].as_array().unwrap().len(), 10);
    // Stitch 3's exit on the insertion side.
    let mut bad = plan.clone();
    bad["stitches"][3]["exit_cm"] = json!([4.5, 4.8]);
    let (s, v) = srv.put("/plan", &bad).await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    let diags = v["error"]["details"]["diagnostics"].as_array().unwrap();
    assert!(
        diags
            .iter()
            .any(|d| d["stitch"] == 3 && d["field"] == "exit_cm"),
        "{v}"
    );
    let (s, v) = srv.post("/plan/validate", Some(bad)).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(v["valid"], false);
    // Not a plan at all: 400.
    let (s, v) = srv.put("/plan", &json!({"version": 1})).await;
    assert_eq!(s, StatusCode::BAD_REQUEST, "{v}");
    // A valid edit: 3 stitches.
    let mut three = plan.clone();
    three["stitches"] = json!(plan["stitches"].as_array().unwrap()[..3]);
    let (s, v) = srv.put("/plan", &three).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert_eq!(srv.task().await["total_stitches"], 3);
}

/// The first `n` stitches of the default plan, loaded.
async fn load_stitches(srv: &Server, n: usize) {
    let (_, plan) = srv.get("/plan").await;
    let mut short = plan.clone();
    short["stitches"] = json!(plan["stitches"].as_array().unwrap()[..n]);
    let (s, v) = srv.put("/plan", &short).await;
    assert_eq!(s, StatusCode::OK, "{v}");
}

async fn download(srv: &Server, id: i64) -> Vec<u8> {
    let r = srv
        .http
        .get(srv.url(&format!("/recordings/{id}/file")))
        .bearer_auth(&srv.token)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    assert_eq!(
        r.headers()["content-type"].to_str().unwrap(),
        "application/octet-stream"
    );
    r.bytes().await.unwrap().to_vec()
}

/// Inspects MCAP bytes with the recordings crate.
fn inspect_bytes(bytes: &[u8]) -> suture_recordings::Inspection {
    let f = tempfile::NamedTempFile::new().unwrap();
    std::fs::write(f.path(), bytes).unwrap();
    suture_recordings::inspect(f.path()).unwrap()
}

async fn wait_recording(srv: &Server, id: i64) -> Value {
    let until = Instant::now() + Duration::from_secs(20);
    loop {
        let (_, v) = srv.get(&format!("/recordings/{id}")).await;
        if v["status"] != "recording" {
            return v;
        }
        assert!(Instant::now() < until, "recording {id} never finished: {v}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn go_runs_two_stitches_recorded_indexed_and_exported() {
    let srv = start(200.0, &[], None);
    load_stitches(&srv, 2).await;
    let (s, v) = srv.post("/plan/go", None).await;
    assert_eq!(s, StatusCode::ACCEPTED, "{v}");
    let run = v["run_id"].as_i64().unwrap();
    let t = srv
        .wait_task("two stitches", 120, |t| {
            t["phase"] == "done" || t["meta_state"] == "fault"
        })
        .await;
    assert_eq!(t["phase"], "done", "{t}");
    assert_eq!(t["completed_stitches"], 2);
    // The run is indexed with its plan and outcome.
    let (_, runs) = srv.get("/runs").await;
    let row = &runs["runs"][0];
    assert_eq!(row["id"], run);
    assert_eq!(row["outcome"], "completed");
    assert_eq!(row["completed_stitches"], 2);
    let (s, one) = srv.get(&format!("/runs/{run}")).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(one["plan"]["stitches"].as_array().unwrap().len(), 2);
    let (s, _) = srv.get("/runs/999").await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    // ... and recorded: every primitive of both stitches is a segment.
    let rec = row["recording_id"].as_i64().expect("a recording");
    let r = wait_recording(&srv, rec).await;
    assert_eq!(r["status"], "complete", "{r}");
    assert_eq!(r["kind"], "run");
    assert_eq!(r["run_id"], run);
    // approach, grasp, insert, localize_tip, pull_out, handover x2 arms, knot x2 arms.
    assert_eq!(r["segments"], 18, "{r}");
    let bytes = download(&srv, rec).await;
    let info = inspect_bytes(&bytes);
    assert_eq!(info.segments.len(), 18);
    assert!(
        info.segments
            .iter()
            .any(|s| s.primitive == "insert" && s.arm == "primary")
    );
    assert!(
        info.topics
            .iter()
            .any(|t| t.topic == "/primary/joint_states" && t.count > 10)
    );
    assert!(info.topics.iter().any(|t| t.topic == "/suture/task"));
    // Export through the API.
    let (s, ex) = srv
        .post(
            &format!("/recordings/{rec}/export"),
            Some(json!({"format": "parquet", "length": 50, "primitive": "insert"})),
        )
        .await;
    assert_eq!(s, StatusCode::OK, "{ex}");
    assert_eq!(ex["episodes"].as_array().unwrap().len(), 2, "{ex}");
    assert!(!ex["outputs"].as_array().unwrap().is_empty());
    let (s, v) = srv
        .post(
            &format!("/recordings/{rec}/export"),
            Some(json!({"format": "xls"})),
        )
        .await;
    assert_eq!(s, StatusCode::BAD_REQUEST, "{v}");
    // Every command is in the audit log.
    let (_, audit) = srv.get("/audit").await;
    let cmds: Vec<&str> = audit["audit"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["command"].as_str().unwrap())
        .collect();
    for c in ["PUT /api/v1/plan", "POST /api/v1/plan/go"] {
        assert!(cmds.contains(&c), "{cmds:?}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn kill_9_mid_run_then_restart_marks_it_interrupted_and_recovers_the_mcap() {
    let tmp = tempfile::tempdir().unwrap();
    let mut srv = start_in(tmp.path(), 5.0, &[], None);
    let (s, v) = srv.post("/plan/go", None).await;
    assert_eq!(s, StatusCode::ACCEPTED, "{v}");
    let run = v["run_id"].as_i64().unwrap();
    srv.wait_task("a primitive running", 60, |t| {
        t["running"]["activity"] == "primitive"
    })
    .await;
    // More than the recorder's flush interval.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    srv.child.kill().unwrap();
    srv.child.wait().unwrap();
    drop(srv);
    let srv = start_in(tmp.path(), 5.0, &[], None);
    let (_, runs) = srv.get("/runs").await;
    let row = &runs["runs"][0];
    assert_eq!(row["id"], run);
    assert_eq!(row["outcome"], "interrupted", "{runs}");
    let rec = row["recording_id"].as_i64().unwrap();
    let (_, r) = srv.get(&format!("/recordings/{rec}")).await;
    assert_eq!(r["status"], "recovered", "{r}");
    let info = inspect_bytes(&download(&srv, rec).await);
    let frames = info
        .topics
        .iter()
        .find(|t| t.topic == "/primary/joint_states")
        .map_or(0, |t| t.count);
    assert!(frames > 10, "{frames} frames recovered");
    // Run ids keep counting after the restart.
    let (s, v) = srv.post("/plan/go", None).await;
    assert_eq!(s, StatusCode::ACCEPTED, "{v}");
    assert_eq!(v["run_id"].as_i64().unwrap(), run + 1);
}

fn ws_json(m: WsMessage) -> Option<Value> {
    match m {
        WsMessage::Text(t) => Some(serde_json::from_str(t.as_str()).unwrap()),
        _ => None,
    }
}

async fn tip_x(srv: &Server) -> f64 {
    let (_, r) = srv.get("/robot").await;
    r["arms"]["primary"]["tip"]["position_m"][0]
        .as_f64()
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn teleop_demo_moves_the_tip_holds_on_the_watchdog_and_is_recorded_and_exported() {
    let srv = start(1.0, &[], None);
    let (s, v) = srv
        .post("/demos/start", Some(json!({"name": "insert demo"})))
        .await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    let rec = v["recording_id"].as_i64().unwrap();
    let (s, _) = srv.post("/demos/start", None).await;
    assert_eq!(s, StatusCode::CONFLICT);
    let x0 = tip_x(&srv).await;
    let url = format!(
        "{}?token={}",
        srv.url("/teleop").replace("http://", "ws://"),
        srv.token
    );
    let (mut ws, _) = tokio_tungstenite::connect_async(url).await.unwrap();
    let hello = ws_json(ws.next().await.unwrap().unwrap()).unwrap();
    assert_eq!(hello["type"], "hello");
    assert_eq!(hello["watchdog_ms"], 200);
    // A bad mode is refused, the connection stays.
    ws.send(WsMessage::Text(
        json!({"type": "mode", "ik_mode": "psychic"})
            .to_string()
            .into(),
    ))
    .await
    .unwrap();
    let m = ws_json(ws.next().await.unwrap().unwrap()).unwrap();
    assert_eq!(m["type"], "error", "{m}");
    // Every mode the socket accepts is what GET /robot then reports, and the OpenAPI document
    // allows that value (schemathesis never switches modes, so it cannot see a mismatch).
    let (_, doc) = srv.get("/openapi.json").await;
    // The mode's schema, behind its reference.
    let schemas = &doc["components"]["schemas"];
    // `Arm` is the measured fields (`allOf`) plus its own: `ik_mode` is in one of its parts.
    let arm = &schemas["Arm"];
    let parts = std::iter::once(arm).chain(arm["allOf"].as_array().into_iter().flatten());
    let mode_ref = parts
        .filter_map(|p| p["properties"]["ik_mode"]["$ref"].as_str())
        .next()
        .unwrap_or_default();
    let mode_schema = mode_ref.rsplit('/').next().unwrap_or_default();
    let allowed = schemas[mode_schema]["enum"].clone();
    for mode in ["conventional", "manipulability-max", "adaptive"] {
        ws.send(WsMessage::Text(
            json!({"type": "mode", "ik_mode": mode}).to_string().into(),
        ))
        .await
        .unwrap();
        let m = ws_json(ws.next().await.unwrap().unwrap()).unwrap();
        assert_eq!(m["type"], "mode", "{m}");
        let (_, robot) = srv.get("/robot").await;
        let reported = &robot["arms"]["primary"]["ik_mode"];
        assert_eq!(reported, mode, "{robot}");
        assert!(
            allowed.as_array().is_some_and(|a| a.contains(reported)),
            "{reported} not in the schema's {allowed}"
        );
    }
    // 0.6 s at 500 Hz: +x at 5 cm/s in adaptive mode, with segment markers.
    let mut tick = tokio::time::interval(Duration::from_millis(2));
    let n = 300;
    let mut last = Value::Null;
    for i in 0..n {
        tick.tick().await;
        let mut input = json!({
            "type": "input", "arm": "primary", "linear": [0.05, 0.0, 0.0],
            "angular": [0.0, 0.0, 0.0], "jaw": 0.2, "ik_mode": "adaptive"
        });
        if i == 0 {
            input["marker"] = json!({"primitive": "insert", "event": "start", "stitch": 0});
        }
        if i == n - 1 {
            input["marker"] = json!({"primitive": "insert", "event": "end", "stitch": 0});
        }
        ws.send(WsMessage::Text(input.to_string().into()))
            .await
            .unwrap();
        loop {
            let m = ws_json(ws.next().await.unwrap().unwrap()).unwrap();
            if m["type"] == "state" {
                last = m;
                break;
            }
            assert_ne!(m["type"], "error", "{m}");
        }
    }
    assert_eq!(last["ik_mode"], "adaptive");
    assert!(last["ik_error"].is_null(), "{last}");
    assert_eq!(
        last["adaptive"]["active_joints"].as_array().unwrap().len(),
        6
    );
    assert!(last["force_cue_world"].as_array().unwrap().len() == 3);
    assert!(last["cost"]["H"].as_f64().is_some(), "{last}");
    // The watchdog: no input for 200 ms holds the arm.
    let t0 = Instant::now();
    let held = loop {
        let m = tokio::time::timeout(Duration::from_secs(2), ws.next())
            .await
            .expect("a held message")
            .unwrap()
            .unwrap();
        if let Some(m) = ws_json(m)
            && m["type"] == "held"
        {
            break m;
        }
    };
    let waited = t0.elapsed();
    assert!(
        waited >= Duration::from_millis(150) && waited < Duration::from_millis(1000),
        "{waited:?}"
    );
    assert_eq!(held["arms"][0], "primary", "{held}");
    tokio::time::sleep(Duration::from_millis(300)).await;
    let x1 = tip_x(&srv).await;
    assert!(x1 - x0 > 0.015, "the tip moved {} m", x1 - x0);
    let a = srv.q("primary").await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    let b = srv.q("primary").await;
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() < 1e-4, "held: {a:?} vs {b:?}");
    }
    let (_, robot) = srv.get("/robot").await;
    assert_eq!(robot["arms"]["primary"]["ik_mode"], "adaptive");
    drop(ws);
    // Stop the demo: one segment, read back from the file.
    let (s, v) = srv.post("/demos/stop", None).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert_eq!(v["recording"]["status"], "complete");
    assert_eq!(v["recording"]["segments"], 1);
    let (s, _) = srv.post("/demos/stop", None).await;
    assert_eq!(s, StatusCode::CONFLICT);
    let bytes = download(&srv, rec).await;
    let info = inspect_bytes(&bytes);
    assert_eq!(info.segments.len(), 1);
    assert_eq!(info.segments[0].primitive, "insert");
    assert_eq!(info.segments[0].arm, "primary");
    assert!(info.segments[0].end_s - info.segments[0].start_s > 0.4);
    assert!(
        info.topics
            .iter()
            .any(|t| t.topic.starts_with("/teleop/") && t.count > 100),
        "{:?}",
        info.topics
    );
    // ... and exported with `suture export`.
    let out = tempfile::tempdir().unwrap();
    let mcap = out.path().join("demo.mcap");
    std::fs::write(&mcap, &bytes).unwrap();
    let st = Command::new(suture_tests::suture_bin())
        .arg("export")
        .arg(&mcap)
        .arg("--out")
        .arg(out.path().join("export"))
        .args(["--format", "csv", "--length", "20", "--quiet"])
        .status()
        .unwrap();
    assert!(st.success());
    assert!(
        std::fs::read_dir(out.path().join("export"))
            .unwrap()
            .count()
            > 0
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn models_are_listed_and_reloaded_and_plans_optimised() {
    let srv = start(1.0, &[], None);
    let (s, v) = srv.get("/models").await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(v["models"].as_array().unwrap().len(), 0, "{v}");
    // A ProMP for insert/primary trained on synthetic demonstrations, and a broken model.
    let work = tempfile::tempdir().unwrap();
    let episodes = suture_lfd::synth::insert_episodes(12, 40, 1, 0.002);
    suture_lfd::synth::write_export(&work.path().join("insert.parquet"), &episodes, 4.0).unwrap();
    let data = suture_lfd::Dataset::load(work.path(), "insert", "primary").unwrap();
    let dir = srv.dir.join("models").join("insert").join("primary");
    suture_lfd::train::train_native(&data, suture_lfd::Method::Promp, &dir).unwrap();
    let bad = srv.dir.join("models").join("grasp").join("primary");
    std::fs::create_dir_all(&bad).unwrap();
    std::fs::write(bad.join("model.json"), "{").unwrap();
    let (s, v) = srv.post("/models/reload", None).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    let models = v["models"].as_array().unwrap();
    assert_eq!(models.len(), 2, "{v}");
    let good = models.iter().find(|m| m["primitive"] == "insert").unwrap();
    assert_eq!(good["available"], true, "{good}");
    assert_eq!(good["backend"], "promp");
    assert_eq!(good["manifest"]["dof"], 10);
    let broken = models.iter().find(|m| m["primitive"] == "grasp").unwrap();
    assert_eq!(broken["available"], false);
    assert!(broken["error"].is_string());
    // Optimisation returns a plan and the cost table; an invalid plan is a 422.
    let (_, plan) = srv.get("/plan").await;
    let mut two = plan.clone();
    two["stitches"] = json!(plan["stitches"].as_array().unwrap()[..2]);
    let (s, v) = srv.post("/plan/optimize", Some(two)).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert_eq!(v["costs"].as_array().unwrap().len(), 2);
    assert_eq!(v["plan"]["stitches"].as_array().unwrap().len(), 2);
    let mut bad_plan = plan.clone();
    bad_plan["stitches"][1]["exit_cm"] = bad_plan["stitches"][1]["insertion_cm"].clone();
    let (s, v) = srv.post("/plan/optimize", Some(bad_plan)).await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    assert!(
        v["error"]["details"]["diagnostics"]
            .as_array()
            .unwrap()
            .iter()
            .any(|d| d["stitch"] == 1)
    );
}

/// [plan-truth] teleop: driving the primary's tip straight at the secondary arm, the session
/// holds the arm at the cell's clearance (10 mm between the arms): it never gets closer, the
/// replies say it was held and why, and the clearance part of the force cue pushes back
/// (towards the primary's side, world -y) harder the closer it gets.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn teleop_into_the_other_arm_stops_at_the_clearance_and_the_cue_pushes_back() {
    let srv = start(1.0, &[], None);
    let url = format!(
        "{}?token={}",
        srv.url("/teleop").replace("http://", "ws://"),
        srv.token
    );
    let (mut ws, _) = tokio_tungstenite::connect_async(url).await.unwrap();
    let hello = ws_json(ws.next().await.unwrap().unwrap()).unwrap();
    assert_eq!(hello["type"], "hello");
    let mut tick = tokio::time::interval(Duration::from_millis(5));
    let mut closest = f64::INFINITY;
    let mut held = 0;
    let mut cues: Vec<(f64, f64)> = Vec::new();
    // Up to 10 s at 8 cm/s towards the secondary (it stands at world y = +0.3).
    for _ in 0..2000 {
        tick.tick().await;
        let input = json!({"type": "input", "arm": "primary", "linear": [0.0, 0.08, 0.0]});
        ws.send(WsMessage::Text(input.to_string().into()))
            .await
            .unwrap();
        let m = ws_json(ws.next().await.unwrap().unwrap()).unwrap();
        assert_eq!(m["type"], "state", "{m}");
        let c = &m["clearance"];
        let arms = c["arms_m"].as_f64().unwrap();
        closest = closest.min(arms);
        if !c["held"].is_null() {
            held += 1;
            assert!(
                m["ik_error"].as_str().unwrap_or("").contains("clearance"),
                "{m}"
            );
        }
        let margin = arms - 0.010;
        if margin < 0.03 {
            cues.push((margin, c["cue_n"][1].as_f64().unwrap()));
        }
        if held > 50 {
            break;
        }
    }
    eprintln!("closest {:.1} mm, held {held} times", closest * 1e3);
    assert!(held > 50, "the arm was never held (closest {closest} m)");
    assert!(
        closest >= 0.010 - 1e-4,
        "got inside the clearance: {closest} m"
    );
    // The loop saw nothing inside the clearance either: the arm is still engaged, not refused.
    let (_, d) = srv.get("/robot").await;
    assert_eq!(d["braked"], false, "{d}");
    // Inside the cue's range the cue points back (world -y) and grows as the margin shrinks.
    assert!(cues.len() > 10, "{cues:?}");
    assert!(cues.iter().all(|(_, y)| *y <= 0.0), "{cues:?}");
    let far = cues
        .iter()
        .filter(|(m, _)| *m > 0.02)
        .map(|(_, y)| -y)
        .fold(0.0, f64::max);
    let near = cues
        .iter()
        .filter(|(m, _)| *m < 0.002)
        .map(|(_, y)| -y)
        .fold(0.0, f64::max);
    assert!(
        near > 1.0 && near > 1.5 * far,
        "cue near {near} N, far {far} N: {cues:?}"
    );
}
