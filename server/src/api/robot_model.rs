//! `GET /api/v1/robot/model[?robot=NAME]`: the cell's robot model, one URDF for both arms
//! ([`crate::cell_model::CellModel`]), which the browser's 3D view and its forward kinematics load.
//!
//! The cell is the current plan's: its robot (`cell.robot`, or the built-in `robot` asked for)
//! at its two base poses. The body is `{robot, format: "urdf", root_link: "world", urdf, arms:
//! [{arm, prefix, base_link, tip_link, joint_names, world_from_base}], meshes: {}}`; the
//! built-in models have no mesh files (the URDF's visuals are primitives).

use axum::Json;
use axum::extract::{RawQuery, State};
use suture_kinematics::BUILTIN_ROBOTS;
use suture_planner::Arm;

use super::ApiError;
use crate::cell_model::{CellModel, ModelError};
use crate::state::AppState;

/// `GET /api/v1/robot/model`.
#[utoipa::path(get, path = "/robot/model",
    summary = "The cell's robot model: one URDF for both arms (prefixed links under world, the plan's base poses), the frames of /tf; ?robot= picks another built-in robot",
    params(("robot" = Option<String>, Query, description = "A built-in robot (default: the plan's)")),
    responses((status = 200, body = super::dto::RobotModel), (status = 400)))]
pub async fn robot_model(
    State(st): State<AppState>,
    RawQuery(q): RawQuery,
) -> Result<Json<super::dto::RobotModel>, ApiError> {
    let plan = st.supervisor.plan.borrow().clone();
    let asked = q
        .as_deref()
        .and_then(|q| q.split('&').find_map(|kv| kv.strip_prefix("robot=")));
    let robot = match asked {
        Some(r) if BUILTIN_ROBOTS.contains(&r) => r.to_owned(),
        Some(r) => {
            return Err(ApiError::bad_request(format!(
                "robot must be one of {} (got {r:?})",
                BUILTIN_ROBOTS.join(", ")
            )));
        }
        None => plan.cell.robot.clone(),
    };
    let bases = [Arm::Primary, Arm::Secondary].map(|a| plan.cell.base(a).to_isometry());
    let model = tokio::task::spawn_blocking(move || CellModel::new(&robot, bases))
        .await
        .map_err(ApiError::internal)?
        .map_err(|e| match e {
            ModelError::UnknownRobot { .. } => ApiError::bad_request(e.to_string()),
            other => ApiError::internal(other),
        })?;
    Ok(Json(super::dto::RobotModel::from(&model)))
}
