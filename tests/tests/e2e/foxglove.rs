//! Live runs in Foxglove: the real `suture serve --foxglove-addr 127.0.0.1:0` and a real client
//! over that port. The client offers the `foxglove.sdk.v1` subprotocol, receives `serverInfo`
//! and an `advertise` with `/tf`, subscribes, and decodes `foxglove.FrameTransforms` messages
//! (protobuf) while a plan runs: composed from `<arm>/<base>` to `<arm>/<tip>` they must give
//! the pose `suture kinematics fk` gives for the joint angles streamed at the same time, within
//! 1e-6 m (and 1e-6 in the rotation). Also: `/robot_description` reaches a late subscriber, and
//! a non-loopback `--foxglove-addr` is refused without `--foxglove-public`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] fns

use suture_tests::{ok, rows, suture};

use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use foxglove::Decode;
use foxglove::messages::{FrameTransforms, SceneUpdate};
use futures_util::{SinkExt, StreamExt};
use nalgebra::{Isometry3, Matrix4, Quaternion, Translation3, UnitQuaternion};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

struct Server {
    child: Child,
    base: String,
    token: String,
    foxglove: String,
    _dir: tempfile::TempDir,
}

impl Drop for Server {
    fn drop(&mut self) {
        suture_tests::stop(&mut self.child);
    }
}

/// Starts the server (Foxglove on `127.0.0.1:0` unless `extra` names `--foxglove-addr`) and
/// reads its stdout up to the Foxglove line.
fn serve(extra: &[&str]) -> Server {
    let dir = tempfile::tempdir().unwrap();
    let fox: &[&str] = if extra.contains(&"--foxglove-addr") {
        &[]
    } else {
        &["--foxglove-addr", "127.0.0.1:0"]
    };
    let mut child = Command::new(suture_tests::suture_bin())
        .args(["serve", "--addr", "127.0.0.1:0", "--rt-priority", "0"])
        .args(fox)
        .arg("--data-dir")
        .arg(dir.path())
        .arg("--models")
        .arg(dir.path().join("models"))
        .args(extra)
        .env_remove("SUTURE_TOKEN")
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let (mut base, mut token, mut foxglove) = (None, None, None);
    for line in lines.by_ref() {
        let line = line.unwrap();
        for w in line.split_whitespace() {
            if let Some((b, t)) = w
                .strip_prefix("http://")
                .and_then(|u| u.split_once("/?token="))
            {
                base = Some(format!("http://{b}"));
                token = Some(t.to_owned());
            }
            if w.starts_with("ws://") {
                foxglove = Some(w.to_owned());
            }
        }
        if foxglove.is_some() {
            break;
        }
    }
    std::thread::Builder::new()
        .name("suture-stdout".to_owned())
        .spawn(move || for _ in lines {})
        .unwrap();
    Server {
        child,
        base: base.expect("a UI line"),
        token: token.expect("a token"),
        foxglove: foxglove.expect("a Foxglove line on stdout"),
        _dir: dir,
    }
}

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn connect(url: &str) -> Ws {
    let mut req = url.into_client_request().unwrap();
    req.headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let (ws, resp) = tokio_tungstenite::connect_async(req).await.unwrap();
    assert_eq!(
        resp.headers()
            .get("sec-websocket-protocol")
            .and_then(|v| v.to_str().ok()),
        Some("foxglove.sdk.v1"),
        "the server speaks the subprotocol the client asked for"
    );
    ws
}

async fn next(ws: &mut Ws, until: Instant) -> Message {
    let left = until.saturating_duration_since(Instant::now());
    match tokio::time::timeout(left, ws.next()).await {
        Ok(Some(Ok(m))) => m,
        other => panic!("no message from the Foxglove server: {other:?}"),
    }
}

/// Reads `serverInfo` and the advertisements until every topic in `want` is advertised;
/// returns topic -> channel JSON.
async fn advertised(ws: &mut Ws, want: &[&str]) -> HashMap<String, Value> {
    let until = Instant::now() + Duration::from_secs(10);
    let mut info = false;
    let mut channels = HashMap::new();
    while !(info && want.iter().all(|t| channels.contains_key(*t))) {
        if let Message::Text(t) = next(ws, until).await {
            let v: Value = serde_json::from_str(&t).unwrap();
            match v["op"].as_str() {
                Some("serverInfo") => info = true,
                Some("advertise") => {
                    for c in v["channels"].as_array().unwrap() {
                        channels.insert(c["topic"].as_str().unwrap().to_owned(), c.clone());
                    }
                }
                _ => {}
            }
        }
    }
    channels
}

async fn subscribe(ws: &mut Ws, channels: &HashMap<String, Value>, topics: &[&str]) {
    let subs: Vec<Value> = topics
        .iter()
        .enumerate()
        .map(|(i, t)| json!({"id": i, "channelId": channels[*t]["id"]}))
        .collect();
    ws.send(Message::Text(
        json!({"op": "subscribe", "subscriptions": subs})
            .to_string()
            .into(),
    ))
    .await
    .unwrap();
}

/// A binary `messageData`: (subscription id, log time, payload).
fn message_data(b: &[u8]) -> Option<(u32, u64, &[u8])> {
    if b.len() < 13 || b[0] != 1 {
        return None;
    }
    let sub = u32::from_le_bytes(b[1..5].try_into().ok()?);
    let t = u64::from_le_bytes(b[5..13].try_into().ok()?);
    Some((sub, t, &b[13..]))
}

fn iso(t: &foxglove::messages::FrameTransform) -> Isometry3<f64> {
    let p = t.translation.unwrap();
    let r = t.rotation.unwrap();
    Isometry3::from_parts(
        Translation3::new(p.x, p.y, p.z),
        UnitQuaternion::from_quaternion(Quaternion::new(r.w, r.x, r.y, r.z)),
    )
}

/// `from_frame -> to_frame` composed along the tree of `tf` (child -> (parent, transform)).
fn chain(tf: &HashMap<String, (String, Isometry3<f64>)>, from: &str, to: &str) -> Isometry3<f64> {
    let mut out = Isometry3::identity();
    let mut frame = to.to_owned();
    while frame != from {
        let (parent, t) = tf
            .get(&frame)
            .unwrap_or_else(|| panic!("no transform to {frame} (chain {from} -> {to})"));
        out = t * out;
        frame = parent.clone();
    }
    out
}

fn cli_fk(q: &[f64]) -> Matrix4<f64> {
    let qs: Vec<String> = q.iter().map(f64::to_string).collect();
    let v: Value = serde_json::from_str(&ok(&suture(&[
        "kinematics",
        "fk",
        "--robot",
        "panda-wrist",
        "--q",
        &qs.join(","),
    ])))
    .unwrap();
    let r = rows(&v["pose"]);
    Matrix4::from_fn(|i, j| r[i][j])
}

/// What arrived for one log time: the transforms and both arms' joint angles.
type Sample = (Option<FrameTransforms>, [Option<Vec<f64>>; 2]);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn foxglove_client_gets_tf_whose_chains_match_the_cli_fk() {
    let srv = serve(&["--sim-speed", "5"]);
    let mut ws = connect(&srv.foxglove).await;
    let topics = ["/tf", "/primary/joint_states", "/secondary/joint_states"];
    let channels = advertised(
        &mut ws,
        &[&topics[..], &["/robot_description", "/suture/scene/world"]].concat(),
    )
    .await;
    let tf_ch = &channels["/tf"];
    assert_eq!(tf_ch["schemaName"], "foxglove.FrameTransforms");
    assert_eq!(tf_ch["encoding"], "protobuf");
    subscribe(&mut ws, &channels, &topics).await;

    // Make the arms move: run the default plan.
    let http = reqwest::Client::new();
    let r = http
        .post(format!("{}/api/v1/plan/go", srv.base))
        .bearer_auth(&srv.token)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 202);

    // Frames: log time -> (tf, q primary, q secondary).
    let mut frames: HashMap<u64, Sample> = HashMap::new();
    let mut checked = 0;
    let mut moved = 0.0f64;
    let mut home: Option<Vec<f64>> = None;
    let until = Instant::now() + Duration::from_secs(60);
    while checked < 12 || moved < 0.05 {
        let Message::Binary(b) = next(&mut ws, until).await else {
            continue;
        };
        let Some((sub, t, payload)) = message_data(&b) else {
            continue;
        };
        let entry = frames.entry(t).or_default();
        match sub {
            0 => entry.0 = Some(FrameTransforms::decode(payload).unwrap()),
            s @ (1 | 2) => {
                let v: Value = serde_json::from_slice(payload).unwrap();
                entry.1[s as usize - 1] = Some(rows(&json!([v["position"]]))[0].clone());
            }
            _ => {}
        }
        let complete = entry.0.is_some() && entry.1.iter().all(Option::is_some);
        if !complete {
            continue;
        }
        let (tf, [qp, qs]) = frames.remove(&t).unwrap();
        let tf = tf.unwrap();
        let mut tree = HashMap::new();
        for x in &tf.transforms {
            assert_eq!(
                x.timestamp.unwrap().total_nanos(),
                t,
                "stamped with the log time"
            );
            tree.insert(
                x.child_frame_id.clone(),
                (x.parent_frame_id.clone(), iso(x)),
            );
        }
        for (arm, q) in [("primary", qp.unwrap()), ("secondary", qs.unwrap())] {
            if arm == "primary" {
                let h = home.get_or_insert_with(|| q.clone());
                moved = moved.max(
                    q.iter()
                        .zip(h.iter())
                        .map(|(a, b)| (a - b).abs())
                        .fold(0.0, f64::max),
                );
            }
            let base_from_tip = chain(
                &tree,
                &format!("{arm}/panda_link0"),
                &format!("{arm}/tool_tip"),
            )
            .to_homogeneous();
            let want = cli_fk(&q);
            let err_p =
                (base_from_tip.fixed_view::<3, 1>(0, 3) - want.fixed_view::<3, 1>(0, 3)).norm();
            let err_r = (base_from_tip.fixed_view::<3, 3>(0, 0) - want.fixed_view::<3, 3>(0, 0))
                .abs()
                .max();
            assert!(
                err_p < 1e-6 && err_r < 1e-6,
                "{arm} at q={q:?}: /tf tip off by {err_p} m, rotation by {err_r}"
            );
            // world -> base is the plan's base pose.
            let world_base = chain(&tree, "world", &format!("{arm}/panda_link0"));
            let y = if arm == "primary" { -0.3 } else { 0.3 };
            assert!(
                (world_base.translation.vector - nalgebra::Vector3::new(0.0, y, 0.0)).norm()
                    < 1e-12
            );
        }
        checked += 1;
    }
    eprintln!("checked {checked} /tf frames; the primary arm moved up to {moved:.3} rad");

    // A late subscriber still gets the robot description (sent to each new subscriber).
    subscribe_one(&mut ws, &channels, "/robot_description", 10).await;
    let until = Instant::now() + Duration::from_secs(10);
    loop {
        if let Message::Binary(b) = next(&mut ws, until).await
            && let Some((10, _, payload)) = message_data(&b)
        {
            let v: Value = serde_json::from_slice(payload).unwrap();
            let urdf = v["data"].as_str().unwrap();
            assert!(urdf.contains("<robot name=\"suture-cell-panda-wrist\">"));
            assert!(urdf.contains("<link name=\"secondary/tool_tip\">"));
            break;
        }
    }

    // The scene: the plan's cell (sent to the new subscriber) and the simulated world.
    subscribe_one(&mut ws, &channels, "/suture/scene/cell", 11).await;
    subscribe_one(&mut ws, &channels, "/suture/scene/world", 12).await;
    let (mut cell, mut world) = (None, None);
    while cell.is_none() || world.is_none() {
        if let Message::Binary(b) = next(&mut ws, until).await
            && let Some((sub @ (11 | 12), _, payload)) = message_data(&b)
        {
            let u = SceneUpdate::decode(payload).unwrap();
            if sub == 11 {
                cell = Some(u)
            } else {
                world = Some(u)
            }
        }
    }
    let entity =
        |u: &SceneUpdate, id: &str| u.entities.iter().find(|e| e.id == id).cloned().unwrap();
    let cell = cell.unwrap();
    assert_eq!(
        entity(&cell, "stitches").spheres.len(),
        2 * 10,
        "insertion and exit of 10 stitches"
    );
    assert_eq!(entity(&cell, "tissue").cubes.len(), 1);
    let world = world.unwrap();
    let needle = entity(&world, "needle");
    assert_eq!(needle.frame_id, "world");
    assert_eq!(needle.lines[0].points.len(), 25, "the needle's semicircle");
    assert!(entity(&world, "thread").lines[0].points.len() > 2);
    // The server may have closed first: nothing to do then.
    let _ = ws.close(None).await;
}

async fn subscribe_one(ws: &mut Ws, channels: &HashMap<String, Value>, topic: &str, id: u32) {
    ws.send(Message::Text(
        json!({"op": "subscribe", "subscriptions": [{"id": id, "channelId": channels[topic]["id"]}]})
            .to_string()
            .into(),
    ))
    .await
    .unwrap();
}

#[test]
fn a_non_loopback_foxglove_addr_needs_foxglove_public() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(suture_tests::suture_bin())
        .args(["serve", "--addr", "127.0.0.1:0", "--rt-priority", "0"])
        .args(["--foxglove-addr", "0.0.0.0:0", "--data-dir"])
        .arg(dir.path())
        .env_remove("SUTURE_TOKEN")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("not a loopback address") && err.contains("--foxglove-public"),
        "{err}"
    );
    // --foxglove-public needs --foxglove-addr.
    let out = suture(&["serve", "--foxglove-public"]);
    assert_eq!(out.status.code(), Some(2));
}

/// With `--foxglove-public` a non-loopback address is served (all interfaces here).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn foxglove_public_serves_beyond_loopback() {
    let srv = serve(&["--foxglove-addr", "0.0.0.0:0", "--foxglove-public"]);
    let port = srv.foxglove.rsplit(':').next().unwrap();
    assert!(
        srv.foxglove.starts_with("ws://0.0.0.0:"),
        "{}",
        srv.foxglove
    );
    let mut ws = connect(&format!("ws://127.0.0.1:{port}")).await;
    advertised(&mut ws, &["/tf"]).await;
    // The server may have closed first: nothing to do then.
    let _ = ws.close(None).await;
}

/// Every topic the shipped layout refers to: its message paths' topics and the 3D panel's.
fn layout_topics() -> Vec<String> {
    let path = suture_tests::workspace_root().join("server/layouts/foxglove-run.json");
    let layout: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let mut topics = Vec::new();
    for panel in layout["configById"].as_object().unwrap().values() {
        let paths = panel["paths"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|p| &p["value"]);
        for v in paths.chain(std::iter::once(&panel["topicPath"])) {
            if let Some(v) = v.as_str() {
                // "/primary/joint_states.position[:]" -> "/primary/joint_states"
                topics.push(v.split(['.', '{', '[']).next().unwrap().to_owned());
            }
        }
        for t in panel["topics"].as_object().into_iter().flatten() {
            topics.push(t.0.clone());
        }
    }
    topics.sort();
    topics.dedup();
    assert!(topics.len() > 8, "{topics:?}");
    topics
}

/// The interop Python (mcap, mcap-ros2-support) from `SUTURE_RECORDINGS_PYTHON` (set by `make
/// test`), or None with a printed skip.
fn recordings_python() -> Option<std::path::PathBuf> {
    match std::env::var_os("SUTURE_RECORDINGS_PYTHON") {
        Some(p) if !p.is_empty() => {
            let p = std::path::PathBuf::from(p);
            assert!(
                p.exists(),
                "SUTURE_RECORDINGS_PYTHON={} does not exist",
                p.display()
            );
            Some(p)
        }
        _ => {
            eprintln!("SKIP: SUTURE_RECORDINGS_PYTHON not set (make test sets it)");
            None
        }
    }
}

async fn api(
    srv: &Server,
    method: reqwest::Method,
    path: &str,
    body: Option<&Value>,
) -> (u16, Value) {
    let mut req = reqwest::Client::new()
        .request(method, format!("{}/api/v1{path}", srv.base))
        .bearer_auth(&srv.token);
    if let Some(b) = body {
        req = req.json(b);
    }
    let r = req.send().await.unwrap();
    (r.status().as_u16(), r.json().await.unwrap_or(Value::Null))
}

/// A recorded run read back by Python mcap-ros2-support: `/tf` at the recording rate whose
/// base -> tip chains match `suture kinematics fk` for the recorded joint states (1e-6 m), and one
/// latched `/robot_description` holding the cell URDF.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn recorded_runs_carry_tf_and_robot_description() {
    let srv = serve(&["--sim-speed", "200"]);
    let (_, plan) = api(&srv, reqwest::Method::GET, "/plan", None).await;
    let mut short = plan.clone();
    short["stitches"] = json!(plan["stitches"].as_array().unwrap()[..1]);
    let (s, v) = api(&srv, reqwest::Method::PUT, "/plan", Some(&short)).await;
    assert_eq!(s, 200, "{v}");
    let (s, v) = api(&srv, reqwest::Method::POST, "/plan/go", None).await;
    assert_eq!(s, 202, "{v}");
    let until = Instant::now() + Duration::from_secs(120);
    let rec = loop {
        let (_, runs) = api(&srv, reqwest::Method::GET, "/recordings", None).await;
        let done = runs["recordings"]
            .as_array()
            .and_then(|r| r.first())
            .filter(|r| r["status"] == "complete")
            .and_then(|r| r["id"].as_i64());
        if let Some(id) = done {
            break id;
        }
        assert!(
            Instant::now() < until,
            "the run's recording never completed: {runs}"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    };
    let bytes = reqwest::Client::new()
        .get(format!("{}/api/v1/recordings/{rec}/file", srv.base))
        .bearer_auth(&srv.token)
        .send()
        .await
        .unwrap()
        .bytes()
        .await
        .unwrap();
    let file = tempfile::NamedTempFile::new().unwrap();
    std::fs::write(file.path(), &bytes).unwrap();
    // /tf at the recording rate: one message per recorded frame (our own reader).
    let info = suture_recordings::inspect(file.path()).unwrap();
    let count = |topic: &str| {
        info.topics
            .iter()
            .find(|t| t.topic == topic)
            .map_or(0, |t| t.count)
    };
    assert!(count("/tf") > 50, "{:?}", info.topics);
    assert_eq!(count("/tf"), count("/primary/joint_states"));
    assert_eq!(count("/robot_description"), 1);
    assert_eq!(
        count("/suture/cost"),
        count("/tf"),
        "mu, H and the force cue every frame"
    );

    // The layout's topics are what the live server advertises or a recording holds.
    let mut ws = connect(&srv.foxglove).await;
    let live = advertised(&mut ws, &["/tf"]).await;
    let recorded: Vec<&str> = info.topics.iter().map(|t| t.topic.as_str()).collect();
    for topic in layout_topics() {
        assert!(
            live.contains_key(&topic) || recorded.contains(&topic.as_str()),
            "server/layouts/foxglove-run.json names {topic}, which neither the live server nor a recording has"
        );
    }
    // The server may have closed first: nothing to do then.
    let _ = ws.close(None).await;

    let Some(python) = recordings_python() else {
        return;
    };
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/read_tf.py");
    let out = Command::new(&python)
        .arg(&script)
        .arg(file.path())
        .arg("7")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let desc: Vec<&Value> = lines
        .iter()
        .filter(|l| l["kind"] == "description")
        .collect();
    assert_eq!(desc.len(), 1, "one /robot_description message");
    let d = desc[0];
    assert_eq!(d["schema"], "std_msgs/msg/String");
    assert!(
        d["qos"].as_str().unwrap().contains("durability: 1"),
        "latched: {d}"
    );
    let urdf = d["urdf"].as_str().unwrap();
    // The description is the cell URDF: suture-kinematics loads each arm's chain from it.
    for arm in ["primary", "secondary"] {
        suture_kinematics::Robot::from_urdf_str(urdf, Some(&format!("{arm}/tool_tip"))).unwrap();
    }
    assert_eq!(d["tf_messages"].as_u64(), Some(count("/tf")));
    let frames: Vec<&Value> = lines.iter().filter(|l| l["kind"] == "frame").collect();
    assert!(frames.len() >= 10, "{} sampled frames", frames.len());
    let mut moved = 0.0f64;
    let mut first: Option<Vec<f64>> = None;
    for f in &frames {
        assert_eq!(
            f["stamps"],
            json!([f["t"]]),
            "every transform is stamped with the frame time"
        );
        let q = rows(&json!([f["q"]]))[0].clone();
        if f["arm"] == "primary" {
            let h = first.get_or_insert_with(|| q.clone());
            moved = moved.max(
                q.iter()
                    .zip(h.iter())
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max),
            );
        }
        let got = rows(&f["base_from_tip"]);
        let want = cli_fk(&q);
        let err_p = (0..3)
            .map(|r| (got[r][3] - want[(r, 3)]).powi(2))
            .sum::<f64>()
            .sqrt();
        let err_r = (0..3)
            .flat_map(|r| (0..3).map(move |c| (r, c)))
            .map(|(r, c)| (got[r][c] - want[(r, c)]).abs())
            .fold(0.0, f64::max);
        assert!(
            err_p < 1e-6 && err_r < 1e-6,
            "{} t={}: recorded /tf tip off by {err_p} m, rotation {err_r}",
            f["arm"],
            f["t"]
        );
    }
    assert!(moved > 0.1, "the run moved the arm ({moved} rad)");
    eprintln!(
        "{} recorded /tf frames checked against suture kinematics fk (q moved {moved:.2} rad)",
        frames.len()
    );
}
