//! REST and WebSocket handlers under `/api/v1`. Handlers are thin: they parse, ask the
//! supervisor or read a snapshot, and map the outcome to a status code.

pub mod dto;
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
use serde_json::{Value, json};
use suture_kinematics::HapticCost;
use suture_planner::{
    Event, EventKind, MetaState, OptimizeSettings, Plan, PrimitiveKind, ReachSettings, Report,
    optimize, validate,
};

use crate::state::AppState;
use crate::supervisor::{Accepted, Refusal};
pub use error::ApiError;
pub use openapi::{document as openapi_document, openapi};
pub use records::{
    audit, demo_start, demo_stop, export_recording, recording, recording_file, recordings, run,
    runs,
};
pub use robot_model::robot_model;
pub use stream::stream;

/// `GET /api/v1/health` (no token).
#[utoipa::path(get, path = "/health", summary = "Liveness (no token)", security(()),
    responses((status = 200, body = dto::Health)))]
pub async fn health(State(st): State<AppState>) -> Json<dto::Health> {
    Json(dto::Health {
        status: "ok",
        version: env!("CARGO_PKG_VERSION"),
        backend: st.control.backend.to_string(),
        uptime_s: st.started.elapsed().as_secs_f64(),
    })
}

/// `GET /api/v1/robot`: per arm q, dq, tau, tip pose, jaw, mu, H, force cue (24), IK mode,
/// wrenches; the simulated `world` at top level ([`dto::World`]).
#[utoipa::path(get, path = "/robot",
    summary = "Both arms: q, dq, tau, tip pose, jaw, mu, H, force cue, IK mode; the simulated world (needle pose and holder, tissue entry/exit, thread, images)",
    responses((status = 200, body = dto::RobotView)))]
pub async fn robot(State(st): State<AppState>) -> Result<Json<dto::RobotView>, ApiError> {
    let t = *st.telemetry.borrow();
    let robot = st.control.robot.clone();
    let mut ws = robot.workspace();
    let cost = HapticCost::for_robot(&robot);
    let ik_mode: dto::IkModeName = teleop::IkMode::load(&st.ik_mode).into();
    let mut arm = |a: usize| -> Result<dto::ArmView, ApiError> {
        let s = &t.arms[a];
        let q = s.q();
        let cue = cost
            .force_cue(&robot, q, &mut ws)
            .map_err(ApiError::internal)?;
        Ok(dto::ArmView {
            measured: s.into(),
            flange: s.flange.into(),
            mu: cue.cost.manipulability,
            h: cue.cost.total,
            force_cue_base: Some(cue.force()),
            ik_mode,
        })
    };
    let arms = dto::Arms {
        primary: arm(0)?,
        secondary: arm(1)?,
    };
    Ok(Json(dto::RobotView {
        backend: st.control.backend.to_string(),
        robot: robot.name().to_owned(),
        joint_names: robot.joint_names().map(str::to_owned).collect(),
        sim_time_s: t.sim_time_s,
        seq: t.seq,
        braked: t.braked,
        executing: t.executing,
        progress: t.progress,
        arms,
        world: t.world.as_ref().map(dto::World::from),
        // Without a world (real arms) a primitive succeeds on the joint-settle check alone.
        success_checks: if t.world.is_some() {
            dto::SuccessChecks::World
        } else {
            dto::SuccessChecks::JointSettle
        },
    }))
}

/// `GET /api/v1/task`.
#[utoipa::path(get, path = "/task",
    summary = "Task phase, meta-state, stitch, needle holder, allowed events, per-stitch world measurements (entry/exit errors, imaging, knot)",
    responses((status = 200, body = dto::TaskView)))]
pub async fn task(State(st): State<AppState>) -> Json<dto::TaskView> {
    Json(view(&st))
}

/// `GET /api/v1/diagnostics`: control-loop deadline statistics (with the e-stop latency in
/// ticks) and the recorder's frame counters.
#[utoipa::path(get, path = "/diagnostics", summary = "Control-loop deadline statistics",
    responses((status = 200, body = dto::Diagnostics)))]
pub async fn diagnostics(State(st): State<AppState>) -> Json<dto::Diagnostics> {
    let cfg = st.control.config;
    let snap = st
        .control
        .shared
        .stats
        .snapshot(cfg.period.as_secs_f64() * 1e6, st.control.speed);
    let t = *st.telemetry.borrow();
    Json(dto::Diagnostics {
        control_loop: snap.into(),
        recorder: st.recorder.counters.snapshot().into(),
        telemetry_seq: t.seq,
        sim_time_s: t.sim_time_s,
        estop_requested: st.control.estopped(),
    })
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

fn view(st: &AppState) -> dto::TaskView {
    dto::TaskView::from(&*st.supervisor.status.borrow())
}

fn command_reply(st: &AppState, a: Accepted) -> Json<dto::TaskCommandReply> {
    Json(dto::TaskCommandReply {
        transition: a.transition,
        task: view(st),
    })
}

/// `POST /api/v1/task/{home|pause|resume|abort|reset|enable|disable}`.
#[utoipa::path(post, path = "/task/{action}",
    summary = "home | pause | resume | abort | reset | enable | disable",
    params(("action" = dto::TaskAction, Path, description = "The command")),
    responses((status = 200, body = dto::TaskCommandReply), (status = 404), (status = 409), (status = 503)))]
pub async fn task_action(
    State(st): State<AppState>,
    Path(action): Path<String>,
) -> Result<Json<dto::TaskCommandReply>, ApiError> {
    let Ok(action) = serde_json::from_value::<dto::TaskAction>(Value::String(action.clone()))
    else {
        return Err(ApiError::NotFound {
            message: format!(
                "no task action {action:?} (home, pause, resume, abort, reset, enable, disable)"
            ),
        });
    };
    let event = match action {
        dto::TaskAction::Home => Event::Home,
        dto::TaskAction::Pause => Event::Pause,
        dto::TaskAction::Resume => Event::Resume,
        dto::TaskAction::Abort => Event::Abort,
        dto::TaskAction::Reset => Event::Reset,
        dto::TaskAction::Enable => Event::Enable,
        dto::TaskAction::Disable => Event::Disable,
    };
    let a = feed(&st, event).await?;
    Ok(command_reply(&st, a))
}

/// `POST /api/v1/estop`: the loop's flag first (honoured within one tick), then the machine.
#[utoipa::path(post, path = "/estop", summary = "Emergency stop (honoured within one control tick)",
    responses((status = 200, body = dto::TaskCommandReply), (status = 409)))]
pub async fn estop(State(st): State<AppState>) -> Result<Json<dto::TaskCommandReply>, ApiError> {
    if !st.control.estopped() {
        // The tick now running, for the latency in `GET /diagnostics`.
        st.control.shared.stats.estop_requested();
    }
    st.control.estop();
    let a = feed(&st, Event::EStop).await?;
    Ok(command_reply(&st, a))
}

/// `POST /api/v1/estop/release`: unlatches; a reset is still needed.
#[utoipa::path(post, path = "/estop/release", summary = "Unlatch the e-stop (a reset follows)",
    responses((status = 200, body = dto::TaskCommandReply), (status = 409)))]
pub async fn estop_release(
    State(st): State<AppState>,
) -> Result<Json<dto::TaskCommandReply>, ApiError> {
    let a = feed(&st, Event::EStopRelease).await?;
    Ok(command_reply(&st, a))
}

/// `POST /api/v1/primitives/{kind}` with `{"stitch": i}`: 202, or 409 naming the phase.
#[utoipa::path(post, path = "/primitives/{kind}",
    summary = "Run one primitive: approach | grasp | insert | localize_tip | pull_out | handover | knot",
    params(("kind" = PrimitiveKind, Path, description = "The primitive")),
    request_body = dto::PrimitiveBody,
    responses((status = 202, body = dto::PrimitiveAccepted), (status = 400), (status = 404), (status = 409), (status = 503)))]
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
    let body: dto::PrimitiveBody = if body.iter().all(u8::is_ascii_whitespace) {
        dto::PrimitiveBody::default()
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
        Json(dto::PrimitiveAccepted {
            primitive: kind,
            stitch,
            transition: a.transition,
        }),
    ))
}

/// `GET /api/v1/plan`.
#[utoipa::path(get, path = "/plan", summary = "The current suture plan",
    responses((status = 200, body = Plan)))]
pub async fn get_plan(State(st): State<AppState>) -> Json<Plan> {
    let plan = st.supervisor.plan.borrow().clone();
    Json((*plan).clone())
}

fn parse_plan(body: &[u8]) -> Result<Plan, ApiError> {
    let text = std::str::from_utf8(body).map_err(|_| ApiError::bad_request("not UTF-8"))?;
    Plan::from_json(text).map_err(|e| ApiError::bad_request(e.to_string()))
}

async fn check(plan: Plan) -> Result<(Plan, Report), ApiError> {
    tokio::task::spawn_blocking(move || {
        let report = validate(&plan, ReachSettings::for_robot(&plan.cell.robot));
        report.map(|r| (plan, r))
    })
    .await
    .map_err(ApiError::internal)?
    .map_err(|e| ApiError::bad_request(e.to_string()))
}

/// `PUT /api/v1/plan`: validates (422 with per-stitch diagnostics), then loads it.
#[utoipa::path(put, path = "/plan",
    summary = "Validate and load a plan (422 with per-stitch diagnostics)",
    request_body = Plan,
    responses((status = 200, body = dto::PlanLoaded), (status = 400), (status = 409), (status = 422)))]
pub async fn put_plan(
    State(st): State<AppState>,
    body: Bytes,
) -> Result<Json<dto::PlanLoaded>, ApiError> {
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
    Ok(Json(dto::PlanLoaded { plan, report }))
}

/// `POST /api/v1/plan/validate`: the body's plan, or the current one for an empty body.
#[utoipa::path(post, path = "/plan/validate",
    summary = "Validate a plan (empty body: the current one)",
    request_body = Plan,
    responses((status = 200, body = Report), (status = 400)))]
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
#[utoipa::path(post, path = "/plan/go", summary = "Run every remaining stitch of the plan",
    responses((status = 202, body = dto::GoAccepted), (status = 400), (status = 409), (status = 503)))]
pub async fn go(State(st): State<AppState>) -> Result<impl IntoResponse, ApiError> {
    let a = feed(&st, Event::Go).await?;
    Ok((
        StatusCode::ACCEPTED,
        Json(dto::GoAccepted {
            run_id: a.run_id,
            transition: a.transition,
        }),
    ))
}

/// `POST /api/v1/plan/optimize`: the body's plan (or the current one for an empty body),
/// optimised for lower haptic cost `H` (stitches shifted along the incision and turned). The
/// result is not loaded: `PUT /api/v1/plan` it to use it. 422 when the plan is invalid.
#[utoipa::path(post, path = "/plan/optimize",
    summary = "Optimise a plan for lower haptic cost (not loaded)",
    request_body = Plan,
    responses((status = 200, body = dto::Optimized), (status = 400), (status = 422)))]
pub async fn optimize_plan(
    State(st): State<AppState>,
    body: Bytes,
) -> Result<Json<dto::Optimized>, ApiError> {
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
    let out = tokio::task::spawn_blocking(move || {
        optimize(&plan, &OptimizeSettings::for_robot(&plan.cell.robot))
    })
    .await
    .map_err(ApiError::internal)?
    .map_err(|e| ApiError::bad_request(e.to_string()))?;
    let improvement = if out.before_total.is_finite() && out.before_total > 0.0 {
        Some(1.0 - out.after_total / out.before_total)
    } else {
        None
    };
    Ok(Json(dto::Optimized {
        plan: out.plan,
        costs: out.costs,
        before_total: out.before_total.is_finite().then_some(out.before_total),
        after_total: out.after_total.is_finite().then_some(out.after_total),
        improvement: improvement.filter(|x| x.is_finite()),
    }))
}

fn models_list(st: &AppState) -> Vec<dto::Model> {
    st.registry
        .status()
        .into_iter()
        .map(|m| {
            let manifest = st
                .registry
                .get(&m.primitive, &m.arm)
                .ok()
                .map(|model| dto::ModelManifest::from(model.manifest()));
            dto::Model {
                primitive: m.primitive,
                arm: m.arm,
                dir: m.dir.display().to_string(),
                backend: m.backend.map(|b| b.as_str().to_owned()),
                available: m.error.is_none(),
                error: m.error,
                manifest,
            }
        })
        .collect()
}

/// `GET /api/v1/models`: every model folder `models/<primitive>/<arm>/` and its state.
#[utoipa::path(get, path = "/models",
    summary = "Model folders models/<primitive>/<arm>/ and their state",
    responses((status = 200, body = dto::Models)))]
pub async fn models(State(st): State<AppState>) -> Json<dto::Models> {
    Json(dto::Models {
        root: st.registry.root().display().to_string(),
        models: models_list(&st),
    })
}

/// `POST /api/v1/models/reload`: rescans the model folder (new, changed, removed models).
#[utoipa::path(post, path = "/models/reload", summary = "Rescan the model folder",
    responses((status = 200, body = dto::ModelsReloaded)))]
pub async fn reload_models(
    State(st): State<AppState>,
) -> Result<Json<dto::ModelsReloaded>, ApiError> {
    let registry = st.registry.clone();
    let report = tokio::task::spawn_blocking(move || registry.refresh())
        .await
        .map_err(ApiError::internal)?;
    Ok(Json(dto::ModelsReloaded {
        root: st.registry.root().display().to_string(),
        models: models_list(&st),
        reload: report.into(),
    }))
}

/// JSON 404 for unknown paths.
pub async fn not_found() -> ApiError {
    ApiError::NotFound {
        message: "no such endpoint".to_owned(),
    }
}
