//! What the e2e tests share: the binary under test, running it, and a started server.

use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use serde_json::Value;
use tokio_tungstenite::tungstenite::Message;

pub use suture_tests::suture_bin;

/// Runs `suture ARGS` and asserts it succeeded.
pub fn run(args: &[&str]) -> Output {
    let out = Command::new(suture_bin()).args(args).output().unwrap();
    assert!(
        out.status.success(),
        "suture {args:?}: exit {:?}\nstdout: {}\nstderr: {}",
        out.status.code(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A started `suture serve` (killed on drop) and an HTTP client for it.
pub struct Server {
    child: Child,
    /// `http://HOST:PORT`.
    pub base: String,
    /// The API token.
    pub token: String,
    http: reqwest::Client,
}

impl Drop for Server {
    fn drop(&mut self) {
        suture_tests::stop(&mut self.child);
    }
}

impl Server {
    /// `suture serve --addr 127.0.0.1:0 --sim-speed SPEED --data-dir DATA --models MODELS`.
    pub fn start(data: &Path, models: &Path, sim_speed: f64) -> Self {
        Self::start_on(data, models, sim_speed, None)
    }

    /// [`Server::start`], with `--plan PLAN` when given (the plan, and so the cell's robot,
    /// the server starts on).
    pub fn start_on(data: &Path, models: &Path, sim_speed: f64, plan: Option<&Path>) -> Self {
        let mut cmd = Command::new(suture_bin());
        cmd.args(["serve", "--addr", "127.0.0.1:0", "--sim-speed"])
            .arg(sim_speed.to_string());
        if let Some(plan) = plan {
            cmd.arg("--plan").arg(plan);
        }
        cmd.arg("--data-dir")
            .arg(data)
            .arg("--models")
            .arg(models)
            .env_remove("SUTURE_TOKEN")
            .env("RUST_LOG", "warn")
            .stderr(Stdio::inherit());
        Self::from_command(cmd)
    }

    /// A server started by `cmd` (a whole `suture serve ...` command line).
    pub fn from_command(cmd: Command) -> Self {
        let s = suture_tests::spawn_server(cmd).unwrap();
        Self {
            child: s.child,
            base: s.base,
            token: s.token,
            http: reqwest::Client::new(),
        }
    }

    /// `BASE/api/v1PATH`.
    pub fn url(&self, path: &str) -> String {
        format!("{}/api/v1{path}", self.base)
    }

    /// One request; the status and the JSON body (`null` when there is none).
    pub async fn call(
        &self,
        method: reqwest::Method,
        path: &str,
        body: Option<&Value>,
    ) -> (u16, Value) {
        let mut req = self
            .http
            .request(method, self.url(path))
            .bearer_auth(&self.token);
        if let Some(b) = body {
            req = req.json(b);
        }
        let r = req.send().await.unwrap();
        let s = r.status().as_u16();
        (s, r.json().await.unwrap_or(Value::Null))
    }

    /// `GET path`, asserting 200.
    pub async fn get(&self, path: &str) -> Value {
        let (s, v) = self.call(reqwest::Method::GET, path, None).await;
        assert_eq!(s, 200, "GET {path}: {v}");
        v
    }

    /// `POST /plan/go` (asserting 202) with `WS /stream` open from before: the run's
    /// `executing` events, and its `run_finished` event (`None` when none came within
    /// `timeout`, or the stream stayed silent for 30 s).
    pub async fn go_and_watch(&self, timeout: Duration) -> (Vec<Value>, Option<Value>) {
        let stream = format!(
            "{}?token={}",
            self.url("/stream").replace("http://", "ws://"),
            self.token
        );
        let (mut ws, _) = tokio_tungstenite::connect_async(stream).await.unwrap();
        let (s, v) = self.call(reqwest::Method::POST, "/plan/go", None).await;
        assert_eq!(s, 202, "{v}");
        let mut executing = Vec::new();
        let until = Instant::now() + timeout;
        while Instant::now() < until {
            let Ok(Some(Ok(m))) = tokio::time::timeout(Duration::from_secs(30), ws.next()).await
            else {
                break;
            };
            let Message::Text(text) = m else { continue };
            let m: Value = serde_json::from_str(text.as_str()).unwrap();
            if m["type"] != "event" {
                continue;
            }
            match m["event"]["kind"].as_str() {
                Some("executing") => executing.push(m["event"].clone()),
                Some("run_finished") => return (executing, Some(m["event"].clone())),
                _ => {}
            }
        }
        (executing, None)
    }
}
