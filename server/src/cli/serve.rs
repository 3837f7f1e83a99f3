//! `suture serve`: the orchestration server with the simulated dual-arm cell.
//!
//! Defaults work at once: `127.0.0.1:8080`, the `sim` backend (two panda-wrist arms laid out as
//! the default plan's cell), `./models`, `./suture-data`. The token comes from `--token`, else
//! `SUTURE_TOKEN`, else the data dir's `token` file (created 0600 with a random token on first
//! start). The first stdout line is the UI URL with `?token=`.
//!
//! The data dir holds `suture.db` (SQLite: runs, recordings, audit log), `recordings/*.mcap`
//! and `exports/`. At start, recordings that were still open when the server died are
//! recovered (`suture_recordings::recover`) and their runs marked `interrupted`. The web UI is
//! served from `--web-dir` (default `web/dist`) when it exists.
//!
//! Exit codes: 0 after a clean shutdown (Ctrl-C / SIGTERM), 2 on bad flags or when the address
//! cannot be bound.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, bail};
use suture_control::{Command, ControlConfig, RobotBackend};
use suture_lfd::{Limits, Registry};
use suture_planner::{MotionSettings, Plan};
use suture_sim::{SimCell, SimParams};

use crate::app::app;
use crate::bridge;
use crate::recorder;
use crate::state::AppState;
use crate::store::Store;
use crate::supervisor;

/// `suture serve` flags.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Address to listen on (HOST:PORT; port 0 picks a free one).
    #[arg(long, default_value = "127.0.0.1:8080", value_name = "HOST:PORT")]
    pub addr: String,
    /// API token (default: env SUTURE_TOKEN, else generated into the data dir).
    #[arg(long, value_name = "T")]
    pub token: Option<String>,
    /// Data directory (recordings, database, token).
    #[arg(long, default_value = "suture-data", value_name = "DIR")]
    pub data_dir: PathBuf,
    /// Model directory (learned trajectory models).
    #[arg(long, default_value = "models", value_name = "DIR")]
    pub models: PathBuf,
    /// The plan to start with (JSON; default: `suture plan default`). Its cell's robot is the
    /// server's for its whole run: `PUT /plan` takes plans of that robot only. A dVRK starts
    /// from `suture plan default --robot dvrk-psm` (with the lab's RCM poses as the bases).
    /// It must validate.
    #[arg(long, value_name = "FILE")]
    pub plan: Option<PathBuf>,
    /// The robot the control loop drives: `sim`, the simulated cell; `crtk`, two arms that speak
    /// CRTK over ROS 2 DDS (`--crtk`; needs the `ros2` feature, which `make build` turns on).
    #[arg(long, value_enum, default_value_t = Backend::Sim)]
    pub backend: Backend,
    /// `--backend crtk`: the CRTK namespace of each arm.
    #[arg(long, value_name = "primary=/NS1,secondary=/NS2")]
    pub crtk: Option<String>,
    /// The ROS 2 domain of `--backend crtk` and `--ros2` (default: env ROS_DOMAIN_ID, else 0).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(0..=232))]
    pub ros_domain_id: Option<u16>,
    /// `--backend crtk`: the rate of `servo_jp` (Hz; the loop's trajectory sampled at it).
    #[arg(long, default_value_t = 500.0, value_name = "HZ")]
    pub crtk_rate: f64,
    /// `--backend crtk`: an arm whose `measured_js` is silent for longer faults the motion (ms).
    #[arg(long, default_value_t = 50, value_name = "MS")]
    pub crtk_watchdog_ms: u64,
    /// `--backend crtk`: how far past a joint limit an arm's `measured_js` may report a joint
    /// (its tracking error on a limit) before the motion faults (rad; targets get none).
    /// (`suture_crtk::LIMIT_TOLERANCE_RAD`; ros2_crtk.rs checks they agree.)
    #[arg(long, default_value_t = 0.01, value_name = "RAD")]
    pub crtk_limit_tolerance: f64,
    /// Also publish the run on the ROS 2 graph (any backend): each arm's `measured_js` and
    /// `measured_cp`, the task state and the primitive events under `/suture/...`.
    #[arg(long)]
    pub ros2: bool,
    /// Simulated time per real time (e.g. 50 runs the cell 50x faster than real time).
    #[arg(long, default_value_t = 1.0, value_name = "X")]
    pub sim_speed: f64,
    /// The built web UI to serve at `/` (when the folder exists).
    #[arg(long, default_value = "web/dist", value_name = "DIR")]
    pub web_dir: PathBuf,
    /// SCHED_FIFO priority of the 1 kHz control thread (1-99; 0: normal scheduling). Default:
    /// 80 in real time (`--sim-speed 1`), 0 when fast-forwarding (a sped-up simulation is not
    /// a real-time task, and several of them must share the cores).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u8).range(0..=99))]
    pub rt_priority: Option<u8>,
    /// `k` of the blend weight (33), `w = tanh(k e^d / 2)`, for learned motions: 0.1 (w = 0.05
    /// on the reference: the plan leads, the model shapes) as the thesis; a large k (e.g. 20,
    /// w = 1) runs the learned trajectories alone, to measure the models themselves.
    #[arg(long, default_value_t = crate::learned::BLEND_K, value_name = "K")]
    pub blend_k: f64,
    /// How learned models run: `blend` (the (32)-(33) blend, the model leading between the
    /// motion's key configurations and the plan correcting near them), `alone` (w = 1: the
    /// learned trajectory only, still checked before it moves) or `off` (the models are ignored,
    /// every motion is the plan's).
    #[arg(long, value_enum, default_value_t = crate::learned::LfdMode::Blend)]
    pub lfd: crate::learned::LfdMode,
    /// Also serve live runs to Foxglove (WebSocket, `foxglove.sdk.v1`) on HOST:PORT (port 0
    /// picks a free one). Off by default; a non-loopback host needs `--foxglove-public`.
    #[arg(long, value_name = "HOST:PORT")]
    pub foxglove_addr: Option<String>,
    /// Allow a non-loopback `--foxglove-addr` (the protocol has no authentication).
    #[arg(long, requires = "foxglove_addr")]
    pub foxglove_public: bool,
}

/// `--backend`: which [`RobotBackend`] the control loop drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Backend {
    /// The simulated dual-arm cell and its world (`suture-sim`).
    #[default]
    Sim,
    /// Two CRTK arms over ROS 2 DDS (`suture-crtk`): no world, joint-settle success checks.
    Crtk,
}

impl Backend {
    /// The flag's value.
    pub fn as_str(self) -> &'static str {
        match self {
            Backend::Sim => "sim",
            Backend::Crtk => "crtk",
        }
    }
}

/// The control thread's default real-time priority at `--sim-speed 1`.
pub const DEFAULT_RT_PRIORITY: u8 = 80;

/// What [`start_cell`] needs.
#[derive(Debug, Clone)]
pub struct CellOptions {
    /// The plan loaded at start.
    pub plan: Plan,
    /// Simulated time per real time.
    pub sim_speed: f64,
    /// The API token.
    pub token: String,
    /// Data directory (created when missing).
    pub data_dir: PathBuf,
    /// Model directory.
    pub models: PathBuf,
    /// The web UI folder, if it exists.
    pub web_dir: Option<PathBuf>,
    /// The control thread's `SCHED_FIFO` priority (0: normal scheduling).
    pub rt_priority: u8,
    /// `k` of the (33) blend weight for learned motions (finite, >= 0).
    pub blend_k: f64,
    /// How learned models run.
    pub lfd: crate::learned::LfdMode,
}

/// A started cell: the state for [`app`] and the threads behind it.
#[derive(Debug)]
pub struct Running {
    /// The application state.
    pub state: AppState,
    /// The control thread.
    pub control_thread: std::thread::JoinHandle<()>,
    /// The telemetry bridge thread.
    pub bridge_thread: std::thread::JoinHandle<()>,
    /// The recording thread.
    pub recorder_thread: std::thread::JoinHandle<()>,
}

impl Running {
    /// Stops the control loop, finishes any open recording and waits for the threads.
    pub fn shutdown(self) {
        // A loop that has already ended needs no shutdown command.
        let _ = self.state.control.send(Command::Shutdown);
        // A thread that panicked has reported its panic; shutting down goes on without it.
        let _ = self.control_thread.join();
        let _ = self.bridge_thread.join();
        self.state.recorder.shutdown();
        let _ = self.recorder_thread.join();
    }
}

/// Recovers recordings left open by a crash: each is rewritten by
/// [`suture_recordings::recover`] next to the original (`*.recovered.mcap`) and marked
/// `recovered` (or `failed`, when nothing could be read).
fn recover_open_recordings(store: &Store, dir: &Path) -> anyhow::Result<()> {
    for r in store.unfinished_recordings()? {
        let input = dir.join(&r.file);
        let stem = r.file.trim_end_matches(".mcap");
        let file = format!("{stem}.recovered.mcap");
        let output = dir.join(&file);
        match suture_recordings::recover(&input, &output) {
            Ok(report) => {
                let bytes = std::fs::metadata(&output).map(|m| m.len()).unwrap_or(0);
                tracing::warn!(
                    id = r.id,
                    messages = report.messages,
                    "recovered a recording cut by a crash"
                );
                store.recording_recovered(r.id, &file, "recovered", bytes)?;
            }
            Err(e) => {
                tracing::error!(id = r.id, error = %e, "a recording cut by a crash could not be recovered");
                store.recording_recovered(r.id, &r.file, "failed", 0)?;
            }
        }
    }
    Ok(())
}

/// Starts the simulated cell, its control loop and the supervisor (inside a tokio runtime).
///
/// # Errors
/// Bad simulation parameters, an unusable data dir or database, or the OS refusing a thread.
#[cfg(test)]
pub fn start_cell(opts: CellOptions) -> anyhow::Result<Running> {
    start_cell_on(opts, None)
}

/// Starts the cell, its control loop and the supervisor (inside a tokio runtime) on `robot` when given (real arms: no scene, and a plan must keep the running
/// cell's layout, since such a backend cannot move its bases), else on the simulated cell.
///
/// # Errors
/// Bad simulation parameters, an unusable data dir or database, or the OS refusing a thread.
pub fn start_cell_on(
    opts: CellOptions,
    robot: Option<Box<dyn RobotBackend>>,
) -> anyhow::Result<Running> {
    let CellOptions {
        plan,
        sim_speed,
        token,
        data_dir,
        models,
        web_dir,
        rt_priority,
        blend_k,
        lfd,
    } = opts;
    if !(blend_k.is_finite() && blend_k >= 0.0) {
        anyhow::bail!("--blend-k must be finite and >= 0, not {blend_k}");
    }
    let recordings_dir = data_dir.join("recordings");
    std::fs::create_dir_all(&recordings_dir)
        .with_context(|| format!("creating {}", recordings_dir.display()))?;
    let db = data_dir.join("suture.db");
    let store = Arc::new(
        Store::open(&db).with_context(|| format!("opening the database {}", db.display()))?,
    );
    recover_open_recordings(&store, &recordings_dir).context("recovering recordings")?;
    // The simulated cell owns the sim-speed clock; a rebuilt cell (a new plan's layout) keeps it.
    let params = SimParams {
        speed: sim_speed,
        ..SimParams::default()
    };
    let real = robot.is_some();
    let backend = match robot {
        Some(b) => b,
        None => {
            Box::new(SimCell::new(&plan, params.clone()).context("building the simulated cell")?)
        }
    };
    let cfg = ControlConfig {
        rt_priority,
        ..ControlConfig::default()
    };
    let (handle, outputs, control_thread) =
        suture_control::spawn(backend, cfg).context("starting the control thread")?;
    // Every commanded target is checked against the cell's clearance.
    handle
        .send(Command::SetClearance(crate::learned::clearance_for(&plan)))
        .map_err(|e| anyhow::anyhow!("{e}"))
        .context("setting the cell's clearance")?;
    // The first frame: read once, before anything moves.
    let first = outputs
        .telemetry
        .recv_timeout(std::time::Duration::from_secs(5))
        .context("the control loop did not start")?;
    let (tel_tx, tel_rx) = tokio::sync::watch::channel(first);
    let (ev_tx, ev_rx) = tokio::sync::mpsc::unbounded_channel();
    let (frames_tx, frames_rx) = std::sync::mpsc::sync_channel(4096);
    let joint_names: Vec<String> = handle.robot.joint_names().map(str::to_owned).collect();
    let (recorder, recorder_thread) =
        recorder::spawn(frames_rx, joint_names).context("starting the recording thread")?;
    let bridge_thread = bridge::spawn_bridge(
        outputs,
        tel_tx,
        ev_tx,
        Some(frames_tx),
        Some(handle.robot.clone()),
    )
    .context("starting the telemetry thread")?;
    let registry = Arc::new(Registry::open(
        models.clone(),
        Some(Limits::of_robot(&handle.robot)),
    ));
    // Hot reload: changed, new and removed model folders are picked up every 2 s (the thread
    // ends with the registry).
    Registry::watch(&registry, std::time::Duration::from_secs(2), |r| {
        tracing::info!(loaded = ?r.loaded, failed = ?r.failed, removed = ?r.removed, "models reloaded");
    })
    .context("starting the model watcher")?;
    let supervisor = supervisor::spawn(
        plan,
        MotionSettings::default(),
        handle.clone(),
        tel_rx.clone(),
        ev_rx,
        supervisor::Deps {
            cell_builder: (!real).then(|| {
                supervisor::CellBuilder(Arc::new(move |plan: &Plan| {
                    SimCell::new(plan, params.clone()).map(|c| Box::new(c) as Box<dyn RobotBackend>)
                }))
            }),
            store: store.clone(),
            recorder: recorder.clone(),
            registry: registry.clone(),
            recordings_dir: recordings_dir.clone(),
            blend_k,
            lfd,
        },
    )
    .context("starting the supervisor")?;
    Ok(Running {
        state: AppState {
            control: handle,
            supervisor,
            telemetry: tel_rx,
            token: Arc::from(token),
            started: Instant::now(),
            ik_mode: Arc::new(std::sync::atomic::AtomicU8::new(0)),
            store,
            recorder,
            registry,
            data_dir: Arc::from(data_dir.as_path()),
            demo: Arc::new(tokio::sync::Mutex::new(None)),
            web_dir: web_dir.map(|p| Arc::from(p.as_path())),
        },
        control_thread,
        bridge_thread,
        recorder_thread,
    })
}

fn random_token() -> anyhow::Result<String> {
    let mut bytes = [0u8; 24];
    getrandom::fill(&mut bytes).map_err(|e| anyhow::anyhow!("no randomness for a token: {e}"))?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// The token: `--token`, else `SUTURE_TOKEN`, else `DATA_DIR/token` (created 0600 when missing).
///
/// # Errors
/// The token file cannot be read or written.
pub fn resolve_token(flag: Option<String>, data_dir: &Path) -> anyhow::Result<String> {
    let given = flag.or_else(|| std::env::var("SUTURE_TOKEN").ok());
    if let Some(t) = given.map(|t| t.trim().to_owned()) {
        if t.is_empty() {
            bail!("the token must not be empty");
        }
        return Ok(t);
    }
    let path = data_dir.join("token");
    if path.exists() {
        let t = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        let t = t.trim();
        if !t.is_empty() {
            return Ok(t.to_owned());
        }
    }
    let token = random_token()?;
    let mut opts = std::fs::OpenOptions::new();
    opts.write(true).create(true).truncate(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        opts.mode(0o600);
    }
    let mut f = opts
        .open(&path)
        .with_context(|| format!("writing {}", path.display()))?;
    writeln!(f, "{token}").with_context(|| format!("writing {}", path.display()))?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600))
            .with_context(|| format!("restricting {}", path.display()))?;
    }
    Ok(token)
}

/// Runs `suture serve`.
///
/// # Errors
/// Bad flags, an unusable data dir, an address that cannot be bound.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    // Fails only when a subscriber is already installed (tests start several servers): that
    // one logs.
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
                tracing_subscriber::EnvFilter::new(
                    "info,rustdds=warn,ros2_client::distributions=error",
                )
            }),
        )
        .with_writer(std::io::stderr)
        .try_init();
    if !(args.sim_speed.is_finite() && args.sim_speed > 0.0 && args.sim_speed <= 1000.0) {
        bail!("--sim-speed must be in (0, 1000], got {}", args.sim_speed);
    }
    std::fs::create_dir_all(&args.data_dir)
        .with_context(|| format!("creating the data dir {}", args.data_dir.display()))?;
    let token = resolve_token(args.token.clone(), &args.data_dir)?;
    if !args.models.is_dir() {
        tracing::info!(models = %args.models.display(), "no model directory: the planner's geometric motions are used");
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("suture-async")
        .build()
        .context("starting the async runtime")?;
    rt.block_on(serve(args, token))?;
    Ok(ExitCode::SUCCESS)
}

/// `--plan FILE`: read, and refused unless it validates (with the findings, as
/// `suture plan validate` prints them).
fn starting_plan(path: &std::path::Path) -> anyhow::Result<Plan> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let plan =
        Plan::from_json(&text).with_context(|| format!("reading plan {}", path.display()))?;
    let report = suture_planner::validate(
        &plan,
        suture_planner::ReachSettings::for_robot(&plan.cell.robot),
    )
    .with_context(|| format!("validating {}", path.display()))?;
    if !report.valid {
        let findings: Vec<String> = report
            .diagnostics
            .iter()
            .take(5)
            .map(|d| d.message.clone())
            .collect();
        anyhow::bail!(
            "--plan {}: the plan is invalid ({} finding(s); `suture plan validate` lists them): {}",
            path.display(),
            report.diagnostics.len(),
            findings.join("; ")
        );
    }
    Ok(plan)
}

async fn serve(args: Args, token: String) -> anyhow::Result<()> {
    let listener = tokio::net::TcpListener::bind(&args.addr)
        .await
        .with_context(|| format!("binding {}", args.addr))?;
    // Refused before anything starts: a non-loopback Foxglove address without --foxglove-public.
    let foxglove_addr = match &args.foxglove_addr {
        Some(a) => Some(crate::foxglove::resolve(a, args.foxglove_public).await?),
        None => None,
    };
    let addr = listener.local_addr().context("reading the bound address")?;
    let web_dir = args.web_dir.is_dir().then(|| args.web_dir.clone());
    let plan = match &args.plan {
        Some(path) => tokio::task::block_in_place(|| starting_plan(path))?,
        None => Plan::default_plan(),
    };
    let mut ros = tokio::task::block_in_place(|| RosSide::start(&args, &plan))?;
    let running = tokio::task::block_in_place(|| {
        start_cell_on(
            CellOptions {
                plan,
                sim_speed: args.sim_speed,
                token: token.clone(),
                data_dir: args.data_dir.clone(),
                models: args.models.clone(),
                web_dir,
                rt_priority: args.rt_priority.unwrap_or(if args.sim_speed <= 1.0 {
                    DEFAULT_RT_PRIORITY
                } else {
                    0
                }),
                blend_k: args.blend_k,
                lfd: args.lfd,
            },
            ros.take_backend(),
        )
    })?;
    let ros = ros.attach(&running.state)?;
    {
        let mut out = std::io::stdout().lock();
        writeln!(out, "suture: UI at http://{addr}/?token={token}")?;
        writeln!(
            out,
            "suture: API at http://{addr}/api/v1 ({} backend, sim speed {}x, data dir {}, models {}, blend k {}, lfd {})",
            args.backend.as_str(),
            args.sim_speed,
            args.data_dir.display(),
            args.models.display(),
            args.blend_k,
            args.lfd.as_str()
        )?;
        out.flush()?;
    }
    let foxglove = match foxglove_addr {
        Some(a) => {
            let f = crate::foxglove::start(&running.state, a).await?;
            let mut out = std::io::stdout().lock();
            writeln!(
                out,
                "suture: Foxglove at {} (Foxglove: Open connection > Foxglove WebSocket)",
                f.url()
            )?;
            out.flush()?;
            Some(f)
        }
        None => None,
    };
    tracing::info!(%addr, "serving");
    let router = ros.layer(app(running.state.clone()));
    axum::serve(
        listener,
        router.into_make_service_with_connect_info::<std::net::SocketAddr>(),
    )
    .with_graceful_shutdown(shutdown_signal())
    .await
    .context("serving HTTP")?;
    tracing::info!("shutting down");
    if let Some(f) = foxglove {
        f.stop().await;
    }
    tokio::task::spawn_blocking(move || running.shutdown())
        .await
        .context("stopping the control loop")?;
    ros.shutdown();
    Ok(())
}

/// The ROS 2 side of `serve` (`--backend crtk`, `--ros2`), or its refusal in a binary built
/// without the `ros2` feature.
#[cfg(feature = "ros2")]
type RosSide = crate::cli::ros2_crtk::RosSide;

#[cfg(not(feature = "ros2"))]
#[derive(Debug)]
struct RosSide;

#[cfg(not(feature = "ros2"))]
impl RosSide {
    fn start(args: &Args, _plan: &Plan) -> anyhow::Result<Self> {
        if args.backend == Backend::Crtk || args.ros2 || args.crtk.is_some() {
            bail!(
                "--backend crtk, --crtk and --ros2 need the binary's `ros2` feature (`make build` turns it on; cargo build --features suture-server/ros2)"
            );
        }
        Ok(Self)
    }

    fn take_backend(&mut self) -> Option<Box<dyn RobotBackend>> {
        None
    }

    fn attach(self, _state: &AppState) -> anyhow::Result<Self> {
        Ok(self)
    }

    fn layer(&self, router: axum::Router) -> axum::Router {
        router
    }

    fn shutdown(self) {}
}

async fn shutdown_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut term =
            match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                Ok(s) => s,
                Err(_) => {
                    // No SIGTERM handler: Ctrl-C alone; an error there means no signal ever
                    // comes, and the server runs until killed, as without a handler.
                    let _ = ctrl_c.await;
                    return;
                }
            };
        tokio::select! {
            _ = ctrl_c => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    {
        // As above.
        let _ = ctrl_c.await;
    }
}
