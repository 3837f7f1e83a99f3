//! Golden files (insta, `tests/tests/e2e/snapshots/`) of what a client sees from a fresh
//! `suture serve`: the JSON shapes of the REST API and the stream, and a trace of the task state
//! machine driven through the API. Review changes with `cargo insta review` (or rerun with
//! `INSTA_UPDATE=always` and read the diff); a shape change is a change of the wire contract
//! and must agree with the README and the OpenAPI document.
//!
//! No volatile value reaches a snapshot: shapes replace every value by its JSON type (arrays by
//! the shape of their first element), and the trace keeps only states, events, allowed actions
//! and error codes, which the state machine fixes.

use std::time::{Duration, Instant};

use futures_util::StreamExt;
use serde_json::{Map, Value, json};
use tokio_tungstenite::tungstenite::Message;

use crate::util::Server;

/// `v` with every value replaced by its JSON type; arrays keep the shape of their first element
/// (`[]` when empty), objects every key.
fn shape(v: &Value) -> Value {
    match v {
        Value::Null => json!("null"),
        Value::Bool(_) => json!("bool"),
        Value::Number(_) => json!("number"),
        Value::String(_) => json!("string"),
        Value::Array(items) => Value::Array(items.first().map(shape).into_iter().collect()),
        Value::Object(m) => Value::Object(m.iter().map(|(k, x)| (k.clone(), shape(x))).collect()),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rest_and_stream_json_shapes() {
    let (data, models) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let s = Server::start(data.path(), models.path(), 1.0);
    let mut shapes = Map::new();
    for path in [
        "/task",
        "/robot",
        "/plan",
        "/models",
        "/runs",
        "/recordings",
        "/diagnostics",
    ] {
        shapes.insert(path.to_owned(), shape(&s.get(path).await));
    }
    // The stream's first telemetry frame.
    let url = format!(
        "{}?token={}",
        s.url("/stream").replace("http://", "ws://"),
        s.token
    );
    let (mut ws, _) = tokio_tungstenite::connect_async(url).await.unwrap();
    let until = Instant::now() + Duration::from_secs(20);
    let mut frame = None;
    while frame.is_none() && Instant::now() < until {
        let Ok(Some(Ok(Message::Text(text)))) =
            tokio::time::timeout(Duration::from_secs(5), ws.next()).await
        else {
            continue;
        };
        let m: Value = serde_json::from_str(text.as_str()).unwrap();
        if m["type"] == "telemetry" {
            frame = Some(m);
        }
    }
    let frame = frame.expect("a telemetry frame within 20 s");
    shapes.insert("WS /stream telemetry".to_owned(), shape(&frame));
    insta::assert_json_snapshot!("api_shapes", Value::Object(shapes));
}

/// One step of the trace: what was asked, the status, and the machine's answer.
async fn step(s: &Server, method: reqwest::Method, path: &str) -> Value {
    let (status, body) = s.call(method.clone(), path, None).await;
    // A reply holds the task; a refusal names the state it was refused in.
    let task = if body["task"].is_object() {
        &body["task"]
    } else if body["error"].is_object() {
        &body["error"]["details"]
    } else {
        &body
    };
    json!({
        "request": format!("{method} {path}"),
        "status": status,
        "transition": body["transition"],
        "error": body["error"]["code"],
        "reason": body["error"]["details"]["reason"],
        "meta_state": task["meta_state"],
        "phase": task["phase"],
        "allowed": task["allowed"],
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn task_transitions_through_the_api() {
    use reqwest::Method;
    let (data, models) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let s = Server::start(data.path(), models.path(), 4.0);
    let mut trace = vec![step(&s, Method::GET, "/task").await];
    for (method, path) in [
        (Method::POST, "/task/pause"),
        (Method::POST, "/task/resume"),
        (Method::POST, "/estop"),
        (Method::POST, "/task/reset"),
        (Method::POST, "/estop/release"),
        (Method::POST, "/task/reset"),
        (Method::POST, "/task/enable"),
        (Method::POST, "/task/disable"),
        (Method::POST, "/task/enable"),
        (Method::POST, "/task/home"),
    ] {
        trace.push(step(&s, method, path).await);
    }
    // Homing ends on its own (the loop settles, the supervisor feeds `home_reached`).
    let until = Instant::now() + Duration::from_secs(60);
    loop {
        let task = s.get("/task").await;
        if task["homed"] == true || Instant::now() > until {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    trace.push(step(&s, Method::GET, "/task").await);
    trace.push(step(&s, Method::POST, "/task/abort").await);
    trace.push(step(&s, Method::POST, "/task/reset").await);
    insta::assert_json_snapshot!("task_transitions", trace);
}
