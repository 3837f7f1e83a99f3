//! REST and WebSocket handlers under `/api/v1`. Handlers are thin: they parse, ask the
//! supervisor or read a snapshot, and map the outcome to a status code.

pub mod error;
mod openapi;
mod records;
mod robot_model;
mod stream;
pub mod teleop;

use axum::Json;
use axum::body::Bytes;
use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::response::IntoResponse;
use serde::Deserialize;
use serde_json::{Value, json};
use suture_control::ARMS;
use suture_kinematics::HapticCost;
use suture_planner::{
    Event, EventKind, MetaState, OptimizeSettings, Plan, PrimitiveKind, ReachSettings, Report,
    optimize, validate,
};

use crate::state::AppState;
use crate::supervisor::{Accepted, Refusal};
pub use error::ApiError;
pub use openapi::openapi;
pub use records::{
    audit, demo_start, demo_stop, export_recording, recording, recording_file, recordings, run,
    runs,
};
pub use robot_model::robot_model;
pub use stream::stream;

/// `GET /api/v1/health` (no token).
pub async fn health(State(st): State<AppState>) -> Json<Value> {
    Json(json!({
        "status": "ok",
        "version": env!("CARGO_PKG_VERSION"),
        "backend": st.control.backend,
        "uptime_s": st.started.elapsed().as_secs_f64(),
    }))
}

/// `GET /api/v1/robot`: per arm q, dq, tau, tip pose, jaw, mu, H, force cue (24), IK mode,
/// wrenches; the simulated `world` at top level ([`stream::world_json`]).
pub async fn robot(State(st): State<AppState>) -> Result<Json<Value>, ApiError> {
    let t = *st.telemetry.borrow();
    let robot = st.control.robot.clone();
    let mut ws = robot.workspace();
    let cost = HapticCost::default();
    let mut arms = serde_json::Map::new();
    for a in 0..ARMS {
        let s = &t.arms[a];
        let q = s.q();
        let cue = cost
            .force_cue(&robot, q, &mut ws)
            .map_err(ApiError::internal)?;
        let (mu, h) = (cue.cost.manipulability, cue.cost.total);
        let name = suture_planner::Arm::ALL[a].as_str();
        arms.insert(
            name.to_owned(),
            json!({
                "q": q,
                "dq": &s.dq[..s.dof],
                "tau": &s.tau[..s.dof],
                "tip": s.tip,
                "flange": s.flange,
                "jaw": s.jaw,
                "tool_motors": s.tool_motors,
                "wrench_estimated": s.wrench_estimated,
                "wrench_sensor": s.wrench_sensor,
                "mu": mu,
                "H": h,
                "force_cue_base": cue.force(),
                "ik_mode": teleop::IkMode::load(&st.ik_mode).as_str(),
            }),
        );
    }
    Ok(Json(json!({
        "backend": st.control.backend,
        "robot": robot.name(),
        "joint_names": robot.joint_names().collect::<Vec<_>>(),
        "sim_time_s": t.sim_time_s,
        "seq": t.seq,
        "braked": t.braked,
        "executing": t.executing,
        "progress": t.progress,
        "arms": arms,
        "world": t.world.as_ref().map(stream::world_json),
        // Without a world (real arms) a primitive succeeds on the joint-settle check alone.
        "success_checks": if t.world.is_some() { "world" } else { "joint_settle" },
    })))
}

/// `GET /api/v1/task`.
pub async fn task(State(st): State<AppState>) -> Json<Value> {
    let view = st.supervisor.status.borrow().clone();
    Json(serde_json::to_value(view).unwrap_or(Value::Null))
}

/// `GET /api/v1/diagnostics`: control-loop deadline statistics (with the e-stop latency in
/// ticks) and the recorder's frame counters.
pub async fn diagnostics(State(st): State<AppState>) -> Json<Value> {
    let cfg = st.control.config;
    let snap = st
        .control
        .shared
        .stats
        .snapshot(cfg.period.as_secs_f64() * 1e6, st.control.speed);
    let t = *st.telemetry.borrow();
    Json(json!({
        "control_loop": snap,
        "recorder": st.recorder.counters.snapshot(),
        "telemetry_seq": t.seq,
        "sim_time_s": t.sim_time_s,
        "estop_requested": st.control.estopped(),
    }))
}

fn status_details(r: &Refusal) -> Value {
    json!({
        "phase": r.status.phase,
        "meta_state": r.status.meta_state,
        "stitch": r.status.stitch,
        "expected_primitive": r.status.expected_primitive,
        "allowed": r.status.allowed,
        "expected": r.rejected.expected,
        "reason": r.rejected.reason,
    })
}

/// Maps a refusal: 503 for motion commands while in fault, else 409.
fn refused(r: Refusal) -> ApiError {
    let motion = !matches!(
        r.rejected.got.kind(),
        EventKind::Reset | EventKind::EStop | EventKind::EStopRelease | EventKind::Load
    );
    let details = status_details(&r);
    if motion && r.status.meta_state == MetaState::Fault {
        return ApiError::Unavailable {
            message: format!(
                "the robot is in fault ({}): reset first",
                if r.status.estop_latched {
                    "e-stop latched"
                } else {
                    "a primitive failed"
                }
            ),
            details,
        };
    }
    let message = match r.rejected.got {
        Event::Primitive { kind, stitch } => {
            let phase = serde_json::to_value(r.status.phase).unwrap_or(Value::Null);
            format!(
                "{kind} for stitch {stitch} rejected ({}): the task is in phase {}",
                r.rejected.reason,
                phase.as_str().unwrap_or("?"),
            )
        }
        _ => r.rejected.to_string(),
    };
    ApiError::Conflict { message, details }
}

async fn feed(st: &AppState, event: Event) -> Result<Accepted, ApiError> {
    st.supervisor
        .event(event)
        .await
        .map_err(ApiError::internal)?
        .map_err(refused)
}

fn view(st: &AppState) -> Value {
    serde_json::to_value(st.supervisor.status.borrow().clone()).unwrap_or(Value::Null)
}

/// `POST /api/v1/task/{home|pause|resume|abort|reset|enable|disable}`.
pub async fn task_action(
    State(st): State<AppState>,
    Path(action): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let event = match action.as_str() {
        "home" => Event::Home,
        "pause" => Event::Pause,
        "resume" => Event::Resume,
        "abort" => Event::Abort,
        "reset" => Event::Reset,
        "enable" => Event::Enable,
        "disable" => Event::Disable,
        other => {
            return Err(ApiError::NotFound {
                message: format!(
                    "no task action {other:?} (home, pause, resume, abort, reset, enable, disable)"
                ),
            });
        }
    };
    let a = feed(&st, event).await?;
    Ok(Json(json!({"transition": a.transition, "task": view(&st)})))
}

/// `POST /api/v1/estop`: the loop's flag first (honoured within one tick), then the machine.
pub async fn estop(State(st): State<AppState>) -> Result<Json<Value>, ApiError> {
    if !st.control.estopped() {
        // The tick now running, for the latency in `GET /diagnostics`.
        st.control.shared.stats.estop_requested();
    }
    st.control.estop();
    let a = feed(&st, Event::EStop).await?;
    Ok(Json(json!({"transition": a.transition, "task": view(&st)})))
}

/// `POST /api/v1/estop/release`: unlatches; a reset is still needed.
pub async fn estop_release(State(st): State<AppState>) -> Result<Json<Value>, ApiError> {
    let a = feed(&st, Event::EStopRelease).await?;
    Ok(Json(json!({"transition": a.transition, "task": view(&st)})))
}

/// Body of a primitive request.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PrimitiveBody {
    /// Stitch index (default: the current stitch).
    pub stitch: Option<usize>,
}

/// `POST /api/v1/primitives/{kind}` with `{"stitch": i}`: 202, or 409 naming the phase.
pub async fn primitive(
    State(st): State<AppState>,
    Path(kind): Path<String>,
    body: Bytes,
) -> Result<impl IntoResponse, ApiError> {
    let kind: PrimitiveKind = serde_json::from_value(Value::String(kind.clone())).map_err(|_| {
        ApiError::NotFound {
            message: format!(
                "no primitive {kind:?} (approach, grasp, insert, localize_tip, pull_out, handover, knot)"
            ),
        }
    })?;
    let body: PrimitiveBody = if body.iter().all(u8::is_ascii_whitespace) {
        PrimitiveBody::default()
    } else {
        serde_json::from_slice(&body).map_err(|e| ApiError::bad_request(e.to_string()))?
    };
    let stitch = match body.stitch {
        Some(s) => s,
        None => st.supervisor.status.borrow().status.stitch.unwrap_or(0),
    };
    let a = feed(&st, Event::Primitive { kind, stitch }).await?;
    Ok((
        StatusCode::ACCEPTED,
        Json(json!({"primitive": kind, "stitch": stitch, "transition": a.transition})),
    ))
}

/// `GET /api/v1/plan`.
pub async fn get_plan(State(st): State<AppState>) -> Json<Value> {
    let plan = st.supervisor.plan.borrow().clone();
    Json(serde_json::to_value(&*plan).unwrap_or(Value::Null))
}

fn parse_plan(body: &[u8]) -> Result<Plan, ApiError> {
    let text = std::str::from_utf8(body).map_err(|_| ApiError::bad_request("not UTF-8"))?;
    Plan::from_json(text).map_err(|e| ApiError::bad_request(e.to_string()))
}

async fn check(plan: Plan) -> Result<(Plan, Report), ApiError> {
    tokio::task::spawn_blocking(move || {
        let report = validate(&plan, ReachSettings::default());
        report.map(|r| (plan, r))
    })
    .await
    .map_err(ApiError::internal)?
    .map_err(|e| ApiError::bad_request(e.to_string()))
}

/// `PUT /api/v1/plan`: validates (422 with per-stitch diagnostics), then loads it.
pub async fn put_plan(State(st): State<AppState>, body: Bytes) -> Result<Json<Value>, ApiError> {
    let plan = parse_plan(&body)?;
    let (plan, report) = check(plan).await?;
    if !report.valid {
        return Err(ApiError::Unprocessable {
            message: format!(
                "the plan is invalid: {} finding(s)",
                report.diagnostics.len()
            ),
            details: json!({"valid": false, "diagnostics": report.diagnostics}),
        });
    }
    st.supervisor
        .load(plan.clone())
        .await
        .map_err(ApiError::internal)?
        .map_err(refused)?;
    Ok(Json(json!({"plan": plan, "report": report})))
}

/// `POST /api/v1/plan/validate`: the body's plan, or the current one for an empty body.
pub async fn validate_plan(
    State(st): State<AppState>,
    body: Bytes,
) -> Result<Json<Report>, ApiError> {
    let plan = if body.iter().all(u8::is_ascii_whitespace) {
        (*st.supervisor.plan.borrow().clone()).clone()
    } else {
        parse_plan(&body)?
    };
    let (_, report) = check(plan).await?;
    Ok(Json(report))
}

/// `POST /api/v1/plan/go`: 202 `{run_id}`; every remaining stitch runs in the cell.
pub async fn go(State(st): State<AppState>) -> Result<impl IntoResponse, ApiError> {
    let a = feed(&st, Event::Go).await?;
    Ok((
        StatusCode::ACCEPTED,
        Json(json!({"run_id": a.run_id, "transition": a.transition})),
    ))
}

/// `POST /api/v1/plan/optimize`: the body's plan (or the current one for an empty body),
/// optimised for lower haptic cost `H` (stitches shifted along the incision and turned). The
/// result is not loaded: `PUT /api/v1/plan` it to use it. 422 when the plan is invalid.
pub async fn optimize_plan(
    State(st): State<AppState>,
    body: Bytes,
) -> Result<Json<Value>, ApiError> {
    let plan = if body.iter().all(u8::is_ascii_whitespace) {
        (*st.supervisor.plan.borrow().clone()).clone()
    } else {
        parse_plan(&body)?
    };
    let geometry = suture_planner::check_geometry(&plan);
    if !geometry.is_empty() {
        return Err(ApiError::Unprocessable {
            message: format!(
                "the plan is invalid: {} finding(s); fix them before optimising",
                geometry.len()
            ),
            details: json!({"valid": false, "diagnostics": geometry}),
        });
    }
    let out = tokio::task::spawn_blocking(move || optimize(&plan, &OptimizeSettings::default()))
        .await
        .map_err(ApiError::internal)?
        .map_err(|e| ApiError::bad_request(e.to_string()))?;
    let improvement = if out.before_total.is_finite() && out.before_total > 0.0 {
        Some(1.0 - out.after_total / out.before_total)
    } else {
        None
    };
    Ok(Json(json!({
        "plan": out.plan,
        "costs": out.costs,
        "before_total": finite_or_null(out.before_total),
        "after_total": finite_or_null(out.after_total),
        "improvement": improvement,
    })))
}

fn finite_or_null(x: f64) -> Value {
    if x.is_finite() { json!(x) } else { Value::Null }
}

fn models_json(st: &AppState) -> Value {
    let models: Vec<Value> = st
        .registry
        .status()
        .into_iter()
        .map(|m| {
            let manifest = st
                .registry
                .get(&m.primitive, &m.arm)
                .ok()
                .map(|model| {
                    let man = model.manifest();
                    json!({
                        "dof": man.dof,
                        "duration_s": man.duration_s,
                        "condition": man.condition.iter().map(|c| json!({"name": c.name, "unit": c.unit})).collect::<Vec<_>>(),
                        "output": man.output,
                        "provenance": man.provenance,
                    })
                });
            json!({
                "primitive": m.primitive,
                "arm": m.arm,
                "dir": m.dir,
                "backend": m.backend.map(|b| b.as_str()),
                "available": m.error.is_none(),
                "error": m.error,
                "manifest": manifest,
            })
        })
        .collect();
    json!({"root": st.registry.root(), "models": models})
}

/// `GET /api/v1/models`: every model folder `models/<primitive>/<arm>/` and its state.
pub async fn models(State(st): State<AppState>) -> Json<Value> {
    Json(models_json(&st))
}

/// `POST /api/v1/models/reload`: rescans the model folder (new, changed, removed models).
pub async fn reload_models(State(st): State<AppState>) -> Result<Json<Value>, ApiError> {
    let registry = st.registry.clone();
    let report = tokio::task::spawn_blocking(move || registry.refresh())
        .await
        .map_err(ApiError::internal)?;
    let mut out = models_json(&st);
    out["reload"] = json!({
        "loaded": report.loaded,
        "failed": report.failed,
        "removed": report.removed,
    });
    Ok(Json(out))
}

/// JSON 404 for unknown paths.
pub async fn not_found() -> ApiError {
    ApiError::NotFound {
        message: "no such endpoint".to_owned(),
    }
}
