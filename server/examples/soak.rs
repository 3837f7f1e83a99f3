//! The load and measurement half of the bounded soak (`server/bench/soak.sh`, issue 6 "Load and
//! faults"). The script starts and kills the server; this helper talks to it.
//!
//! ```text
//! soak load --base URL --token T [--duration-s 60] [--ws 50] [--rps 500] --env-out FILE
//!     POST /plan/go, then 50 `WS /api/v1/stream` clients and 500 REST requests/s for the
//!     duration; then GET /diagnostics, POST /estop, the e-stop latency in ticks, and the run's
//!     recording once it is finished. Prints a table; writes RUN_ID=, RECORDING_FILE= lines.
//! soak frames --record-hz 100 PRIMARY.jsonl SECONDARY.jsonl
//!     Checks `suture recordings echo --topic /<arm>/joint_states` output: per-arm MCAP sequence
//!     numbers 0, 1, 2, ... without a gap, equal counts, no log-time gap over 1.5 periods.
//! soak restart --base URL --token T --run-id N
//!     After a kill -9 and a restart: run N is `interrupted`, its recording `recovered`.
//!     Writes RECORDING_FILE= to --env-out.
//! ```
//!
//! Every check prints `PASS`/`FAIL`; the exit status is 1 when one failed, 2 on an error.

use std::collections::BTreeMap;
use std::io::BufRead;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use futures_util::StreamExt;
use serde_json::Value;
use tokio_tungstenite::tungstenite::Message;

fn main() -> ExitCode {
    match run() {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("soak: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// `--name value` flags and positional arguments.
struct Args {
    flags: BTreeMap<String, String>,
    positional: Vec<String>,
}

impl Args {
    fn parse(raw: impl Iterator<Item = String>) -> Result<Self> {
        let mut flags = BTreeMap::new();
        let mut positional = Vec::new();
        let mut raw = raw.peekable();
        while let Some(a) = raw.next() {
            if let Some(name) = a.strip_prefix("--") {
                let v = raw
                    .next()
                    .with_context(|| format!("--{name} needs a value"))?;
                flags.insert(name.to_owned(), v);
            } else {
                positional.push(a);
            }
        }
        Ok(Self { flags, positional })
    }

    fn get(&self, name: &str) -> Result<&str> {
        self.flags
            .get(name)
            .map(String::as_str)
            .with_context(|| format!("--{name} is required"))
    }

    fn num<T: std::str::FromStr>(&self, name: &str, default: T) -> Result<T> {
        match self.flags.get(name) {
            Some(v) => v
                .parse()
                .map_err(|_| anyhow!("--{name}: not a number: {v:?}")),
            None => Ok(default),
        }
    }
}

fn run() -> Result<bool> {
    let mut raw = std::env::args().skip(1);
    let cmd = raw.next().context("usage: soak load|frames|restart ...")?;
    let args = Args::parse(raw)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    match cmd.as_str() {
        "load" => rt.block_on(load(&args)),
        "frames" => frames(&args),
        "restart" => rt.block_on(restart(&args)),
        other => bail!("unknown subcommand {other:?}"),
    }
}

/// Prints one criterion and returns whether it held.
fn check(name: &str, value: impl std::fmt::Display, ok: bool) -> bool {
    println!(
        "| {name:<48} | {value:>28} | {} |",
        if ok { "PASS" } else { "FAIL" }
    );
    ok
}

fn row(name: &str, value: impl std::fmt::Display) {
    println!("| {name:<48} | {value:>28} |      |");
}

fn header(title: &str) {
    println!("\n{title}\n");
    println!("| {:<48} | {:>28} | ok   |", "measure", "value");
    println!("|{}|{}|------|", "-".repeat(50), "-".repeat(30));
}

struct Api {
    http: reqwest::Client,
    base: String,
    token: String,
}

impl Api {
    fn new(args: &Args) -> Result<Self> {
        Ok(Self {
            http: reqwest::Client::builder()
                .timeout(Duration::from_secs(10))
                .pool_max_idle_per_host(256)
                .build()?,
            base: args.get("base")?.trim_end_matches('/').to_owned(),
            token: args.get("token")?.to_owned(),
        })
    }

    fn url(&self, path: &str) -> String {
        format!("{}/api/v1{path}", self.base)
    }

    async fn call(&self, method: reqwest::Method, path: &str) -> Result<(u16, Value)> {
        let r = self
            .http
            .request(method, self.url(path))
            .bearer_auth(&self.token)
            .send()
            .await
            .with_context(|| path.to_owned())?;
        let status = r.status().as_u16();
        let body = r.json().await.unwrap_or(Value::Null);
        Ok((status, body))
    }

    async fn get(&self, path: &str) -> Result<Value> {
        let (s, v) = self.call(reqwest::Method::GET, path).await?;
        if s != 200 {
            bail!("GET {path}: {s} {v}");
        }
        Ok(v)
    }

    async fn post(&self, path: &str) -> Result<(u16, Value)> {
        self.call(reqwest::Method::POST, path).await
    }
}

#[derive(Default)]
struct RestStats {
    sent: AtomicU64,
    ok: AtomicU64,
    server_errors: AtomicU64,
    other: AtomicU64,
    failed: AtomicU64,
    skipped: AtomicU64,
    latency_us: std::sync::Mutex<Vec<u32>>,
}

#[derive(Default)]
struct WsStats {
    connected: AtomicU64,
    telemetry: AtomicU64,
    events: AtomicU64,
    out_of_order: AtomicU64,
    repeated: AtomicU64,
    min_rate_mhz: AtomicU64,
    errors: AtomicU64,
}

const REST_PATHS: &[&str] = &[
    "/task",
    "/robot",
    "/diagnostics",
    "/health",
    "/runs",
    "/plan",
    "/recordings",
    "/models",
];

async fn ws_client(url: String, until: Instant, stats: Arc<WsStats>) {
    let Ok((mut ws, _)) = tokio_tungstenite::connect_async(&url).await else {
        stats.errors.fetch_add(1, Ordering::Relaxed);
        return;
    };
    stats.connected.fetch_add(1, Ordering::Relaxed);
    let start = Instant::now();
    let (mut frames, mut last_seq) = (0u64, None::<u64>);
    while Instant::now() < until {
        let left = until.saturating_duration_since(Instant::now());
        let m = match tokio::time::timeout(left, ws.next()).await {
            Err(_) => break,
            Ok(None) => {
                stats.errors.fetch_add(1, Ordering::Relaxed);
                break;
            }
            Ok(Some(Err(_))) => {
                stats.errors.fetch_add(1, Ordering::Relaxed);
                break;
            }
            Ok(Some(Ok(m))) => m,
        };
        let Message::Text(t) = m else { continue };
        let Ok(v) = serde_json::from_str::<Value>(t.as_str()) else {
            stats.errors.fetch_add(1, Ordering::Relaxed);
            continue;
        };
        match v["type"].as_str() {
            Some("telemetry") => {
                frames += 1;
                let seq = v["seq"].as_u64();
                // The stream samples the latest frame at 100 Hz: a repeat (the telemetry bridge
                // had not published a newer frame yet) is allowed, going back is not.
                if let (Some(s), Some(l)) = (seq, last_seq) {
                    if s < l {
                        stats.out_of_order.fetch_add(1, Ordering::Relaxed);
                    } else if s == l {
                        stats.repeated.fetch_add(1, Ordering::Relaxed);
                    }
                }
                last_seq = seq.or(last_seq);
            }
            Some("event") => {
                stats.events.fetch_add(1, Ordering::Relaxed);
            }
            _ => {}
        }
    }
    stats.telemetry.fetch_add(frames, Ordering::Relaxed);
    let secs = start.elapsed().as_secs_f64().max(1e-3);
    let rate_mhz = (frames as f64 / secs * 1000.0) as u64;
    stats.min_rate_mhz.fetch_min(rate_mhz, Ordering::Relaxed);
    let _ = ws.close(None).await;
}

async fn rest_load(api: Arc<Api>, rps: u64, until: Instant, stats: Arc<RestStats>) {
    let sem = Arc::new(tokio::sync::Semaphore::new(128));
    let period = Duration::from_secs_f64(1.0 / rps.max(1) as f64);
    let start = Instant::now();
    let mut n = 0u64;
    let mut tasks = tokio::task::JoinSet::new();
    while Instant::now() < until {
        // Absolute schedule: request n goes out at start + n * period (a burst catches up).
        let due = start + period.mul_f64(n as f64);
        tokio::time::sleep_until(due.into()).await;
        let path = REST_PATHS[(n as usize) % REST_PATHS.len()];
        n += 1;
        let Ok(permit) = sem.clone().try_acquire_owned() else {
            stats.skipped.fetch_add(1, Ordering::Relaxed);
            continue;
        };
        let (api, stats) = (api.clone(), stats.clone());
        stats.sent.fetch_add(1, Ordering::Relaxed);
        tasks.spawn(async move {
            let t0 = Instant::now();
            let r = api
                .http
                .get(api.url(path))
                .bearer_auth(&api.token)
                .send()
                .await;
            match r {
                Ok(r) => {
                    let s = r.status();
                    let _ = r.bytes().await;
                    let c = if s.is_success() {
                        &stats.ok
                    } else if s.is_server_error() {
                        &stats.server_errors
                    } else {
                        &stats.other
                    };
                    c.fetch_add(1, Ordering::Relaxed);
                }
                Err(_) => {
                    stats.failed.fetch_add(1, Ordering::Relaxed);
                }
            }
            let us = t0.elapsed().as_micros().min(u128::from(u32::MAX)) as u32;
            if let Ok(mut l) = stats.latency_us.lock() {
                l.push(us);
            }
            drop(permit);
        });
        while tasks.try_join_next().is_some() {}
    }
    while tasks.join_next().await.is_some() {}
}

fn quantile(sorted: &[u32], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((sorted.len() as f64 * p).ceil() as usize).clamp(1, sorted.len()) - 1;
    f64::from(sorted[i]) / 1000.0
}

async fn load(args: &Args) -> Result<bool> {
    let api = Arc::new(Api::new(args)?);
    let duration = Duration::from_secs_f64(args.num("duration-s", 60.0)?);
    let n_ws: u64 = args.num("ws", 50)?;
    let rps: u64 = args.num("rps", 500)?;
    let env_out = args.get("env-out")?.to_owned();
    let mut ok = true;

    let (s, go) = api.post("/plan/go").await?;
    if s != 202 {
        bail!("POST /plan/go: {s} {go}");
    }
    let run_id = go["run_id"].as_u64().context("no run_id")?;
    println!(
        "run {run_id} started; load: {n_ws} stream clients + {rps} REST req/s for {:.0} s",
        duration.as_secs_f64()
    );

    let until = Instant::now() + duration;
    let ws_stats = Arc::new(WsStats {
        min_rate_mhz: AtomicU64::new(u64::MAX),
        ..WsStats::default()
    });
    let ws_url = format!(
        "{}/stream?token={}",
        api.url("").replace("http://", "ws://"),
        api.token
    );
    let mut clients = tokio::task::JoinSet::new();
    for _ in 0..n_ws {
        clients.spawn(ws_client(ws_url.clone(), until, ws_stats.clone()));
    }
    let rest_stats = Arc::new(RestStats::default());
    let t0 = Instant::now();
    rest_load(api.clone(), rps, until, rest_stats.clone()).await;
    let rest_s = t0.elapsed().as_secs_f64();
    while clients.join_next().await.is_some() {}

    // The loop's deadline statistics over the loaded period, read before the e-stop.
    let d = api.get("/diagnostics").await?;
    let cl = &d["control_loop"];
    let task = api.get("/task").await?;
    let num = |v: &Value| v.as_f64().unwrap_or(f64::NAN);

    header("Control loop (GET /api/v1/diagnostics, whole server lifetime)");
    let period = num(&cl["period_nominal_us"]);
    row("nominal period (us)", format!("{period:.0}"));
    row(
        "mean period (us)",
        format!("{:.1}", num(&cl["period_mean_us"])),
    );
    row("ticks", cl["ticks"].as_u64().unwrap_or(0));
    row(
        "control thread scheduling",
        match cl["realtime_priority"].as_u64() {
            Some(0) | None => "normal".to_owned(),
            Some(p) => format!("SCHED_FIFO {p}"),
        },
    );
    let p99 = num(&cl["jitter_p99_us"]);
    row(
        "jitter p50 (us)",
        format!("{:.0}", num(&cl["jitter_p50_us"])),
    );
    ok &= check(
        "jitter p99 (us) <= 10 % of the period",
        format!("{p99:.0} <= {:.0}", period * 0.1),
        p99 <= period * 0.1,
    );
    row(
        "jitter max (us)",
        format!("{:.0}", num(&cl["jitter_max_us"])),
    );
    row(
        "tick work p50 / p99 / max (us)",
        format!(
            "{:.0} / {:.0} / {:.0}",
            num(&cl["exec_p50_us"]),
            num(&cl["exec_p99_us"]),
            num(&cl["exec_max_us"])
        ),
    );
    let overruns = cl["overruns"].as_u64().unwrap_or(u64::MAX);
    ok &= check(
        "overruns (work > 1 ms or 1 ms late)",
        overruns,
        overruns == 0,
    );
    let dropped = cl["telemetry_dropped"].as_u64().unwrap_or(u64::MAX);
    ok &= check(
        "telemetry frames dropped by the loop",
        dropped,
        dropped == 0,
    );
    row(
        "task at the end of the load",
        format!(
            "{} stitch {}",
            task["phase"].as_str().unwrap_or("?"),
            task["stitch"]
        ),
    );

    header("Load");
    let sent = rest_stats.sent.load(Ordering::Relaxed);
    let rate = sent as f64 / rest_s.max(1e-3);
    ok &= check(
        "REST requests/s sent (>= 90 % of target)",
        format!("{rate:.0} of {rps}"),
        rate >= 0.9 * rps as f64,
    );
    let five = rest_stats.server_errors.load(Ordering::Relaxed);
    let failed = rest_stats.failed.load(Ordering::Relaxed);
    row("REST 2xx", rest_stats.ok.load(Ordering::Relaxed));
    ok &= check("REST 5xx", five, five == 0);
    ok &= check(
        "REST other status / transport errors",
        format!("{} / {failed}", rest_stats.other.load(Ordering::Relaxed)),
        failed == 0 && rest_stats.other.load(Ordering::Relaxed) == 0,
    );
    row(
        "REST skipped (128 in flight)",
        rest_stats.skipped.load(Ordering::Relaxed),
    );
    let mut lat = rest_stats
        .latency_us
        .lock()
        .map(|l| l.clone())
        .unwrap_or_default();
    lat.sort_unstable();
    row(
        "REST latency p50 / p99 / max (ms)",
        format!(
            "{:.1} / {:.1} / {:.1}",
            quantile(&lat, 0.5),
            quantile(&lat, 0.99),
            quantile(&lat, 1.0)
        ),
    );
    let connected = ws_stats.connected.load(Ordering::Relaxed);
    ok &= check(
        "stream clients connected",
        format!("{connected} of {n_ws}"),
        connected == n_ws,
    );
    let min_rate = ws_stats.min_rate_mhz.load(Ordering::Relaxed) as f64 / 1000.0;
    ok &= check(
        "slowest client telemetry rate (Hz, >= 50)",
        format!("{min_rate:.1}"),
        min_rate >= 50.0,
    );
    row(
        "telemetry messages / events received",
        format!(
            "{} / {}",
            ws_stats.telemetry.load(Ordering::Relaxed),
            ws_stats.events.load(Ordering::Relaxed)
        ),
    );
    let ooo = ws_stats.out_of_order.load(Ordering::Relaxed);
    let ws_err = ws_stats.errors.load(Ordering::Relaxed);
    ok &= check(
        "stream seq going back / client errors",
        format!("{ooo} / {ws_err}"),
        ooo == 0 && ws_err == 0,
    );
    row(
        "stream frames repeating the previous seq",
        ws_stats.repeated.load(Ordering::Relaxed),
    );

    // E-stop while the plan runs: latency in ticks, measured by the loop.
    header("E-stop");
    let was = task["running"].clone();
    let t_post = Instant::now();
    let (s, v) = api.post("/estop").await?;
    let post_ms = t_post.elapsed().as_secs_f64() * 1e3;
    if s != 200 {
        bail!("POST /estop: {s} {v}");
    }
    row("running when stopped", short(&was));
    row("POST /estop round trip (ms)", format!("{post_ms:.2}"));
    let latency = poll(Duration::from_secs(2), || async {
        let d = api.get("/diagnostics").await?;
        Ok(d["control_loop"]["estop_latency_ticks"].as_u64())
    })
    .await?;
    ok &= check(
        "e-stop latency (ticks, <= 1)",
        latency.map_or("none".to_owned(), |t| t.to_string()),
        latency.is_some_and(|t| t <= 1),
    );
    // GET /robot reads the telemetry the bridge republishes every 2 ms: wait for the braked
    // frame, then check that nothing moves any more.
    let t_brake = Instant::now();
    let robot = poll(Duration::from_secs(1), || async {
        let r = api.get("/robot").await?;
        Ok((r["braked"] == true).then_some(r))
    })
    .await?;
    let seen_ms = t_brake.elapsed().as_secs_f64() * 1e3;
    let robot = robot.unwrap_or(Value::Null);
    ok &= check(
        "braked frame in GET /robot (ms after the tick)",
        format!("{seen_ms:.1}"),
        robot["braked"] == true && robot["executing"].is_null(),
    );
    let q = |r: &Value| r["arms"]["primary"]["q"].clone();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let later = api.get("/robot").await?;
    ok &= check(
        "no motion 300 ms after the e-stop",
        if q(&robot) == q(&later) {
            "q unchanged"
        } else {
            "q changed"
        },
        !robot.is_null() && q(&robot) == q(&later),
    );

    // The run's recording, once the recorder has closed it.
    let (rec_id, file) = poll(Duration::from_secs(20), || async {
        let runs = api.get("/runs").await?;
        let run = runs["runs"]
            .as_array()
            .and_then(|r| r.iter().find(|r| r["id"].as_u64() == Some(run_id)))
            .cloned()
            .unwrap_or(Value::Null);
        let Some(rec) = run["recording_id"].as_i64() else {
            return Ok(None);
        };
        let r = api.get(&format!("/recordings/{rec}")).await?;
        Ok((r["status"] == "complete").then(|| (rec, r["file"].as_str().unwrap_or("").to_owned())))
    })
    .await?
    .context("the run's recording did not complete")?;
    let d = api.get("/diagnostics").await?;
    let lost = d["recorder"]["frames_lost"].as_u64().unwrap_or(u64::MAX);
    ok &= check(
        "frames lost before the recorder (seq gaps)",
        lost,
        lost == 0,
    );
    row(
        "recorder frames in / written",
        format!(
            "{} / {}",
            d["recorder"]["frames_in"], d["recorder"]["frames_written"]
        ),
    );
    row("recording", format!("{rec_id} ({file})"));
    std::fs::write(
        &env_out,
        format!("RUN_ID={run_id}\nRECORDING_ID={rec_id}\nRECORDING_FILE={file}\n"),
    )
    .with_context(|| env_out.clone())?;
    Ok(ok)
}

fn short(v: &Value) -> String {
    match v["kind"].as_str() {
        Some(k) => format!("{k} (stitch {})", v["stitch"]),
        None => v["activity"].as_str().unwrap_or("nothing").to_owned(),
    }
}

async fn poll<T, F, Fut>(timeout: Duration, mut f: F) -> Result<Option<T>>
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Result<Option<T>>>,
{
    let until = Instant::now() + timeout;
    loop {
        if let Some(v) = f().await? {
            return Ok(Some(v));
        }
        if Instant::now() >= until {
            return Ok(None);
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

/// Per-arm continuity of `suture recordings echo --topic /<arm>/joint_states` output.
struct Continuity {
    count: u64,
    gaps: u64,
    first: Option<u64>,
    max_dt_ms: f64,
}

fn continuity(path: &str) -> Result<Continuity> {
    let f = std::fs::File::open(path).with_context(|| path.to_owned())?;
    let mut c = Continuity {
        count: 0,
        gaps: 0,
        first: None,
        max_dt_ms: 0.0,
    };
    let (mut last_seq, mut last_t) = (None::<u64>, None::<u64>);
    for line in std::io::BufReader::new(f).lines() {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        let v: Value = serde_json::from_str(&line).with_context(|| format!("{path}: {line}"))?;
        let seq = v["sequence"].as_u64().context("no sequence")?;
        let t = v["log_time"].as_u64().context("no log_time")?;
        if let Some(l) = last_seq
            && seq != l + 1
        {
            c.gaps += 1;
        }
        if let Some(lt) = last_t {
            c.max_dt_ms = c.max_dt_ms.max(t.saturating_sub(lt) as f64 / 1e6);
        }
        c.first.get_or_insert(seq);
        last_seq = Some(seq);
        last_t = Some(t);
        c.count += 1;
    }
    Ok(c)
}

fn frames(args: &Args) -> Result<bool> {
    let hz: f64 = args.num("record-hz", 100.0)?;
    let [primary, secondary] = args.positional.as_slice() else {
        bail!("frames: give the primary and the secondary echo output");
    };
    let a = continuity(primary)?;
    let b = continuity(secondary)?;
    let title = args
        .flags
        .get("title")
        .map_or("Recorded frames", String::as_str);
    header(title);
    let mut ok = true;
    for (arm, c) in [("primary", &a), ("secondary", &b)] {
        ok &= check(
            &format!("{arm} joint_states frames (> 0)"),
            c.count,
            c.count > 0,
        );
        ok &= check(
            &format!("{arm} sequence 0, 1, 2, ... (gaps)"),
            format!("first {} / {} gaps", c.first.unwrap_or(0), c.gaps),
            c.first == Some(0) && c.gaps == 0,
        );
        let limit = 1.5e3 / hz;
        ok &= check(
            &format!("{arm} largest log-time step (ms)"),
            format!("{:.2} <= {limit:.1}", c.max_dt_ms),
            c.max_dt_ms <= limit,
        );
    }
    // A file recovered after a kill -9 may end inside a frame: the primary arm's messages of the
    // last tick written, the secondary's not.
    let torn_ok = args.flags.get("torn-tail") == Some(&"allowed".to_owned());
    let diff = a.count.abs_diff(b.count);
    ok &= check(
        if torn_ok {
            "both arms' frame counts (a torn last frame allowed)"
        } else {
            "both arms hold the same number of frames"
        },
        format!("{} / {}", a.count, b.count),
        diff == 0 || (torn_ok && diff == 1 && a.count > b.count),
    );
    Ok(ok)
}

async fn restart(args: &Args) -> Result<bool> {
    let api = Api::new(args)?;
    let run_id: u64 = args.num("run-id", 0)?;
    let env_out = args.get("env-out")?.to_owned();
    header("kill -9 mid-run, restart with the same data dir");
    let mut ok = true;
    let runs = api.get("/runs").await?;
    let run = runs["runs"]
        .as_array()
        .and_then(|r| r.iter().find(|r| r["id"].as_u64() == Some(run_id)))
        .cloned()
        .unwrap_or(Value::Null);
    ok &= check(
        &format!("run {run_id} outcome"),
        run["outcome"].as_str().unwrap_or("missing"),
        run["outcome"] == "interrupted",
    );
    let task = api.get("/task").await?;
    ok &= check(
        "task after the restart (idle, nothing running)",
        format!(
            "{} / {}",
            task["phase"].as_str().unwrap_or("?"),
            task["meta_state"].as_str().unwrap_or("?")
        ),
        task["phase"] == "idle" && task["running"].is_null(),
    );
    let rec = run["recording_id"]
        .as_i64()
        .context("the run has no recording")?;
    let r = api.get(&format!("/recordings/{rec}")).await?;
    ok &= check(
        &format!("recording {rec} status"),
        r["status"].as_str().unwrap_or("?"),
        r["status"] == "recovered",
    );
    let jointstates = r["topics"]
        .as_array()
        .and_then(|t| t.iter().find(|t| t["topic"] == "/primary/joint_states"))
        .map_or(0, |t| t["count"].as_u64().unwrap_or(0));
    ok &= check(
        "recovered file readable by the server (frames)",
        jointstates,
        r["inspect_error"].is_null() && jointstates > 0,
    );
    let file = r["file"].as_str().unwrap_or("").to_owned();
    std::fs::write(&env_out, format!("RECORDING_FILE={file}\n"))
        .with_context(|| env_out.clone())?;
    Ok(ok)
}
