//! The ROS 2 side of `suture serve` (feature `ros2`): the CRTK backend (`--backend crtk`) and
//! the `--ros2` publishers, on one DDS participant.
//!
//! The task's meta-states map to CRTK states here, in a middleware outside the router (so the
//! supervisor and the handlers stay backend-agnostic):
//! - `POST /api/v1/task/enable`, and `POST /api/v1/plan/go`, `/task/home`, `/primitives/*`
//!   while the task is enabled: every arm that is not ENABLED gets `enable`, every arm that is
//!   not homed `home`, each waited for (its operating state) before the request reaches the
//!   supervisor, so no motion starts on arms that cannot follow it; a timeout answers 503 with
//!   the arms' states;
//! - `POST /api/v1/task/pause` (after the supervisor accepted it: the loop holds the motion)
//!   sends `pause` and waits for PAUSED, and no `servo_jp` goes out while paused;
//!   `POST /api/v1/task/resume` sends `resume` and waits for ENABLED before the request reaches
//!   the supervisor (a timeout answers 503 and the task stays paused); `POST /api/v1/task/abort`
//!   from a pause resumes the arms, which hold;
//! - `POST /api/v1/task/disable` (after the supervisor accepted it) sends `disable` and waits;
//! - the e-stop needs nothing here: the loop's brakes stop `servo_jp` and send `disable` from
//!   the backend itself, within one node cycle;
//! - an arm's FAULT, a silent `measured_js` or joints outside the limits fault the running
//!   motion in the loop (`FailReason::Robot`, with the arm's words in `last_error`).
//!
//! `GET /api/v1/robot/crtk` (token required) shows both arms' CRTK states and the `servo_jp`
//! stream's timing.

use std::sync::Arc;
use std::time::Duration;

use anyhow::Context as _;
use axum::extract::{Request, State};
use axum::http::Method;
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use serde_json::json;
use suture_control::RobotBackend;
use suture_crtk::{CrtkConfig, CrtkHandle};

// `--crtk-limit-tolerance`'s default (cli/serve.rs, which builds without this feature) is the
// crate's.
const _: () = assert!(suture_crtk::LIMIT_TOLERANCE_RAD == 0.01);
use suture_planner::{MetaState, Plan};

use crate::api::ApiError;
use crate::cli::serve::{Args, Backend};
use crate::ros2_graph::Graph;
use crate::state::AppState;

/// `--backend crtk` and `--ros2` of one server.
pub struct RosSide {
    context: Option<suture_crtk::ros2_client::Context>,
    backend: Option<Box<dyn RobotBackend>>,
    crtk: Option<(CrtkHandle, CrtkConfig)>,
    graph_wanted: bool,
    gate: Option<Gate>,
    graph: Option<Graph>,
}

impl std::fmt::Debug for RosSide {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RosSide")
            .field("ros2_context", &self.context.is_some())
            .field("crtk", &self.crtk)
            .field("graph", &self.graph)
            .finish_non_exhaustive()
    }
}

/// What the middleware needs.
#[derive(Debug, Clone)]
struct Gate {
    app: AppState,
    crtk: CrtkHandle,
    config: Arc<CrtkConfig>,
}

fn domain_id(args: &Args) -> anyhow::Result<u16> {
    if let Some(d) = args.ros_domain_id {
        return Ok(d);
    }
    match std::env::var("ROS_DOMAIN_ID") {
        Ok(v) if !v.trim().is_empty() => v
            .trim()
            .parse::<u16>()
            .ok()
            .filter(|d| *d <= 232)
            .with_context(|| format!("ROS_DOMAIN_ID={v:?} is not a domain id (0-232)")),
        _ => Ok(0),
    }
}

impl RosSide {
    /// Connects to the CRTK arms (`--backend crtk`: waits for both arms' `measured_js` and
    /// checks their joints against the plan's robot model) and prepares `--ros2`.
    ///
    /// # Errors
    /// Bad flags, no DDS participant, silent arms, joints that differ from the model's.
    pub fn start(args: &Args, plan: &Plan) -> anyhow::Result<Self> {
        let crtk_wanted = args.backend == Backend::Crtk;
        if !crtk_wanted && args.crtk.is_some() {
            anyhow::bail!("--crtk is for --backend crtk");
        }
        let mut side = Self {
            context: None,
            backend: None,
            crtk: None,
            graph_wanted: args.ros2,
            gate: None,
            graph: None,
        };
        if !crtk_wanted && !args.ros2 {
            return Ok(side);
        }
        let domain = domain_id(args)?;
        let context = suture_crtk::context(domain).context("joining the ROS 2 domain")?;
        if crtk_wanted {
            let spec = args
                .crtk
                .as_deref()
                .context("--backend crtk needs --crtk primary=/NS1,secondary=/NS2")?;
            let namespaces = CrtkConfig::parse_namespaces(spec)?;
            if args.crtk_watchdog_ms == 0 {
                anyhow::bail!("--crtk-watchdog-ms must be positive");
            }
            let tolerance = args.crtk_limit_tolerance;
            if !(tolerance.is_finite() && (0.0..=0.1).contains(&tolerance)) {
                anyhow::bail!(
                    "--crtk-limit-tolerance must be between 0 and 0.1 rad, not {tolerance}"
                );
            }
            let config = CrtkConfig {
                domain_id: domain,
                rate_hz: args.crtk_rate,
                watchdog: Duration::from_millis(args.crtk_watchdog_ms),
                limit_tolerance_rad: tolerance,
                ..CrtkConfig::new(namespaces)
            };
            let robot = Arc::new(
                suture_kinematics::Robot::builtin(&plan.cell.robot)
                    .with_context(|| format!("the plan's robot model {}", plan.cell.robot))?,
            );
            let (arms, handle) = suture_crtk::connect(&context, robot, plan, &config)
                .context("connecting to the CRTK arms")?;
            side.backend = Some(Box::new(arms));
            side.crtk = Some((handle, config));
        }
        side.context = Some(context);
        Ok(side)
    }

    /// The CRTK arms for the loop (once).
    pub fn take_backend(&mut self) -> Option<Box<dyn RobotBackend>> {
        self.backend.take()
    }

    /// Starts `--ros2`'s publishers on the running server and arms the middleware.
    ///
    /// # Errors
    /// The publishers cannot be created.
    pub fn attach(mut self, state: &AppState) -> anyhow::Result<Self> {
        if let Some((crtk, config)) = &self.crtk {
            self.gate = Some(Gate {
                app: state.clone(),
                crtk: crtk.clone(),
                config: Arc::new(config.clone()),
            });
        }
        if self.graph_wanted
            && let Some(context) = &self.context
        {
            self.graph = Some(Graph::start(context, state).context("starting --ros2")?);
        }
        Ok(self)
    }

    /// The router with the CRTK middleware outside it (unchanged without `--backend crtk`).
    pub fn layer(&self, router: axum::Router) -> axum::Router {
        match &self.gate {
            Some(g) => router.layer(middleware::from_fn_with_state(g.clone(), gate)),
            None => router,
        }
    }

    /// Stops the node threads (after the loop has stopped), logging the `servo_jp` timing.
    pub fn shutdown(self) {
        if let Some(g) = self.graph {
            g.stop();
        }
        if let Some((crtk, _)) = self.crtk {
            let s = crtk.servo_stats();
            tracing::info!(
                published = s.published,
                cycles = s.cycles,
                rate_hz = s.rate_hz,
                age_p50_ms = s.age_p50_ms,
                age_p99_ms = s.age_p99_ms,
                "CRTK servo_jp stream"
            );
            crtk.shutdown();
        }
    }
}

fn unavailable(e: suture_crtk::Error, crtk: &CrtkHandle) -> Response {
    ApiError::Unavailable {
        message: format!("the CRTK arms are not ready: {e}"),
        details: json!({ "arms": crtk.status() }),
    }
    .into_response()
}

/// Enables and homes the arms before a request that moves them (see the module docs).
async fn gate(State(g): State<Gate>, req: Request, next: Next) -> Response {
    let path = req.uri().path().to_owned();
    if req.method() == Method::GET && path == "/api/v1/robot/crtk" {
        if !crate::app::authorized(&g.app, &req) {
            return ApiError::Unauthorized.into_response();
        }
        return axum::Json(json!({
            "arms": g.crtk.status(),
            "servo_jp": g.crtk.servo_stats(),
            "rate_hz": g.config.rate_hz,
            "watchdog_ms": g.config.watchdog.as_secs_f64() * 1e3,
            "limit_tolerance_rad": g.config.limit_tolerance_rad,
        }))
        .into_response();
    }
    if req.method() != Method::POST || !crate::app::authorized(&g.app, &req) {
        return next.run(req).await;
    }
    let enabled = || g.app.supervisor.status.borrow().status.meta_state == MetaState::Enabled;
    let moves = path == "/api/v1/plan/go"
        || path == "/api/v1/task/home"
        || path.starts_with("/api/v1/primitives/");
    if path == "/api/v1/task/enable" || (moves && enabled()) {
        let crtk = g.crtk.clone();
        let (enable, home) = (g.config.enable_timeout, g.config.home_timeout);
        let ready = tokio::task::spawn_blocking(move || crtk.enable_and_home(enable, home)).await;
        match ready {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return unavailable(e, &g.crtk),
            Err(e) => return ApiError::internal(e).into_response(),
        }
        return next.run(req).await;
    }
    if path == "/api/v1/task/pause" || path == "/api/v1/task/abort" {
        // Paused: the loop holds the motion, and the arms are paused too (they stop following
        // servo commands, which stop). Aborted from a pause: the arms are resumed, holding.
        let pausing = path == "/api/v1/task/pause";
        let resp = next.run(req).await;
        if resp.status().is_success() && (pausing || g.crtk.paused()) {
            let crtk = g.crtk.clone();
            let timeout = g.config.enable_timeout;
            let done = tokio::task::spawn_blocking(move || {
                if pausing {
                    crtk.pause(timeout)
                } else {
                    crtk.resume(timeout)
                }
            })
            .await;
            match done {
                Ok(Ok(())) => {}
                // The task's own state holds either way (the loop holds a paused motion); the
                // arms' states are in /robot/crtk.
                Ok(Err(e)) => tracing::warn!(error = %e, path, "pausing or resuming the CRTK arms"),
                Err(e) => tracing::error!(error = %e, path, "pausing or resuming the CRTK arms"),
            }
        }
        return resp;
    }
    if path == "/api/v1/task/resume" && g.crtk.paused() {
        // The arms first: the motion resumes only on arms that follow it again.
        let crtk = g.crtk.clone();
        let timeout = g.config.enable_timeout;
        match tokio::task::spawn_blocking(move || crtk.resume(timeout)).await {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return unavailable(e, &g.crtk),
            Err(e) => return ApiError::internal(e).into_response(),
        }
        return next.run(req).await;
    }
    if path == "/api/v1/task/disable" {
        let resp = next.run(req).await;
        if resp.status().is_success() {
            let crtk = g.crtk.clone();
            let timeout = g.config.disable_timeout;
            match tokio::task::spawn_blocking(move || crtk.disable(timeout)).await {
                Ok(Ok(())) => {}
                Ok(Err(e)) => tracing::warn!(error = %e, "disabling the CRTK arms"),
                Err(e) => tracing::error!(error = %e, "disabling the CRTK arms"),
            }
        }
        return resp;
    }
    next.run(req).await
}
