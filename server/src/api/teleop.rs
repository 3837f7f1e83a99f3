//! `WS /api/v1/teleop`: the browser (or any client) as a virtual haptic device.
//!
//! Client messages (JSON text, >= 500 Hz accepted):
//!
//! - `{"type": "input", "arm": "primary", "linear": [vx, vy, vz], "angular": [wx, wy, wz],
//!   "clutch": false, "wrist": false, "jaw": 0.3, "ik_mode": "adaptive",
//!   "marker": {"primitive": "insert", "event": "start", "stitch": 0}}`: a twist of the tip in
//!   world axes (m/s, rad/s; all fields but `type` optional). `clutch: true` decouples the
//!   device (the arm holds); `wrist: true` is the wrist-orientation pedal (orientation drives
//!   only the instrument joints). `marker` writes a primitive segment event into the active
//!   demonstration recording.
//! - `{"type": "mode", "ik_mode": "conventional" | "manipulability-max" | "adaptive",
//!   "nullspace_gain": 0.5}`.
//! - `{"type": "release"}`: stop teleoperating; the arms hold.
//!
//! Server messages: `hello` first, then one `state` per input with the commanded joints, the
//! tip pose, the force cue (24) in world axes, the cost terms (21)-(23), the manipulability and,
//! in adaptive mode, the active configuration; `mode` after a mode change; `held` when the
//! 200 ms watchdog fires (no input) or the loop refuses a target; `error` for a refused input.
//!
//! Each input runs one step of the console's IK on this connection's task
//! ([`TeleopIk`](crate::teleop_ik::TeleopIk), the one demonstration generation uses too); the
//! checked joints go to the control loop as [`Command::Teleop`], which checks them again and
//! holds the arm when input stops for 200 ms.
//!
//! Clearance (the same policy as validation and the control loop, with the instrument tips of
//! the two arms allowed to meet as in a handover): a step that would bring the arm inside the
//! clearance of the other arm, the table or the tissue pad is held (the arm stays, the reply's
//! `ik_error` and `clearance.held` say why) unless it moves out of it; the force cue gains a
//! push away from the other arm that grows linearly from 0 at
//! [`CLEARANCE_CUE_RANGE_M`](crate::teleop_ik::CLEARANCE_CUE_RANGE_M) outside the clearance to
//! [`CLEARANCE_CUE_N`](crate::teleop_ik::CLEARANCE_CUE_N) at it (added to `force_cue_world`, in
//! world axes like `torque_cue_world`). Each `state` carries `clearance: {arms_m,
//! environment_m, margin_m, held, cue_n}` (`held`: why the step was held, or null; `cue_n`: the
//! clearance part of the cue).

use std::time::Duration;

use super::dto::{
    AdaptiveReport, HeldReason, IkModeName, LoopEventView, PoseXyzw, TeleopClearance, TeleopCost,
    TeleopMessage,
};
use axum::extract::State;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::response::Response;
use serde::Deserialize;
use suture_control::{ARMS, Command, MAX_DOF, TELEOP_WATCHDOG_TICKS};
use suture_planner::{Arm, MetaState};
use suture_recordings::{PrimitiveEvent, PrimitiveEventKind};
use tokio::time::Instant;

use crate::state::AppState;
pub use crate::teleop_ik::IkMode;
use crate::teleop_ik::{StepRefused, TeleopIk};

/// Watchdog: no input for this long holds the arms.
pub const WATCHDOG: Duration = Duration::from_millis(TELEOP_WATCHDOG_TICKS);
/// Largest accepted linear input speed (m/s).
pub const MAX_LINEAR_M_S: f64 = 0.5;
/// Largest accepted angular input speed (rad/s).
pub const MAX_ANGULAR_RAD_S: f64 = 3.0;

/// A command of the client (`WS /api/v1/teleop`), tagged by `type`.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[schema(as = TeleopCommand)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ClientMsg {
    /// One step of the device.
    Input(Input),
    /// Set the IK mode (for every session: the mode is the server's).
    Mode {
        /// `conventional`, `manipulability-max` or `adaptive`.
        ik_mode: String,
        /// The nullspace gain of manipulability-max, 0 to 10.
        #[serde(default)]
        nullspace_gain: Option<f64>,
    },
    /// Stop teleoperating; the arms hold.
    Release,
}

/// One step of the device: a twist in world axes (the console's frame).
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[schema(as = TeleopInput)]
#[serde(deny_unknown_fields)]
pub struct Input {
    /// `primary` (default) or `secondary`.
    #[serde(default)]
    arm: Option<String>,
    /// Linear velocity (m/s, world axes).
    #[serde(default)]
    #[schema(min_items = 3, max_items = 3)]
    linear: [f64; 3],
    /// Angular velocity (rad/s, world axes).
    #[serde(default)]
    #[schema(min_items = 3, max_items = 3)]
    angular: [f64; 3],
    /// The clutch is pressed: no motion.
    #[serde(default)]
    clutch: bool,
    /// Use the wrist joints.
    #[serde(default)]
    wrist: bool,
    /// Jaw target (rad).
    #[serde(default)]
    jaw: Option<f64>,
    /// Set the IK mode with this step.
    #[serde(default)]
    ik_mode: Option<String>,
    /// A primitive segment marker for the demonstration's recording.
    #[serde(default)]
    marker: Option<Marker>,
}

/// A primitive segment marker.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[schema(as = TeleopMarker)]
#[serde(deny_unknown_fields)]
pub struct Marker {
    /// The primitive.
    primitive: String,
    /// `start`, `end` or `abort`.
    event: String,
    /// The stitch.
    #[serde(default)]
    stitch: Option<i32>,
}

struct Session {
    st: AppState,
    /// The console's IK for the plan's cell at session start (a plan with another cell is
    /// refused while teleoperating).
    ik: TeleopIk,
    /// Per arm, whether this session drives it.
    engaged: [bool; ARMS],
    /// Per arm, when its last input arrived.
    last: [Option<Instant>; ARMS],
    seq: u64,
}

/// Upgrades to a teleoperation session.
pub async fn teleop(State(st): State<AppState>, ws: WebSocketUpgrade) -> Response {
    ws.on_upgrade(move |socket| run(st, socket))
}

async fn send(socket: &mut WebSocket, m: &TeleopMessage) -> bool {
    // The wire types are plain data: serialising them cannot fail.
    let text = serde_json::to_string(m).unwrap_or_default();
    socket.send(Message::Text(text.into())).await.is_ok()
}

/// A refused command, sent as `{"type": "error", code, message}`.
struct Refused {
    code: &'static str,
    message: String,
}

impl Refused {
    fn new(code: &'static str, message: impl std::fmt::Display) -> Self {
        Self {
            code,
            message: message.to_string(),
        }
    }
}

impl From<Refused> for TeleopMessage {
    fn from(r: Refused) -> Self {
        error(r.code, r.message)
    }
}

fn error(code: &str, message: impl std::fmt::Display) -> TeleopMessage {
    TeleopMessage::Error {
        code: code.to_owned(),
        message: message.to_string(),
    }
}

async fn run(st: AppState, mut socket: WebSocket) {
    let plan = st.supervisor.plan.borrow().clone();
    let ik = TeleopIk::new(st.control.robot.clone(), &plan);
    let mut s = Session {
        st,
        ik,
        engaged: [false; ARMS],
        last: [None; ARMS],
        seq: 0,
    };
    let hello = TeleopMessage::Hello {
        ik_mode: IkMode::load(&s.st.ik_mode).into(),
        ik_modes: IkMode::ALL.into_iter().map(IkModeName::from).collect(),
        watchdog_ms: WATCHDOG.as_millis() as u64,
        arms: Arm::ALL.to_vec(),
        max_linear_m_s: MAX_LINEAR_M_S,
        max_angular_rad_s: MAX_ANGULAR_RAD_S,
    };
    if !send(&mut socket, &hello).await {
        return;
    }
    let mut loop_events = s.st.supervisor.events.subscribe();
    loop {
        let deadline = (0..ARMS)
            .filter(|&k| s.engaged[k])
            .filter_map(|k| s.last[k])
            .max()
            .map(|t| t + WATCHDOG);
        let watchdog = async {
            match deadline {
                Some(d) => tokio::time::sleep_until(d).await,
                None => std::future::pending::<()>().await,
            }
        };
        tokio::select! {
            msg = socket.recv() => {
                let text = match msg {
                    None | Some(Err(_)) | Some(Ok(Message::Close(_))) => break,
                    Some(Ok(Message::Text(t))) => t,
                    Some(Ok(_)) => continue,
                };
                let reply = match serde_json::from_str::<ClientMsg>(text.as_str()) {
                    Ok(m) => s.handle(m),
                    Err(e) => error("bad_request", e),
                };
                if !send(&mut socket, &reply).await {
                    break;
                }
            }
            () = watchdog => {
                let held = s.release_all();
                let msg = TeleopMessage::Held {
                    reason: HeldReason::Watchdog,
                    arms: held,
                    event: None,
                };
                if !send(&mut socket, &msg).await {
                    break;
                }
            }
            ev = loop_events.recv() => {
                // The loop refused a target or held an arm on its own: resynchronise.
                if let Ok(crate::supervisor::ServerEvent::Loop { event }) = ev {
                    use suture_control::LoopEvent;
                    let arm = match event {
                        LoopEvent::TeleopRefused { arm, .. } => Some(arm),
                        LoopEvent::TeleopHeld { arm, .. } => Some(arm),
                        LoopEvent::EStopped { .. } => None,
                        _ => continue,
                    };
                    let mut names = Vec::new();
                    for (i, engaged) in s.engaged.iter_mut().enumerate() {
                        if *engaged && arm.is_none_or(|k| k == i) {
                            *engaged = false;
                            names.push(Arm::ALL[i]);
                        }
                    }
                    if !names.is_empty() {
                        let msg = TeleopMessage::Held {
                            reason: HeldReason::ControlLoop,
                            arms: names,
                            event: Some(Box::new(LoopEventView::from(&event))),
                        };
                        if !send(&mut socket, &msg).await {
                            break;
                        }
                    }
                }
            }
        }
    }
    s.release_all();
}

impl Session {
    fn release_all(&mut self) -> Vec<Arm> {
        let mut held = Vec::new();
        for (i, engaged) in self.engaged.iter_mut().enumerate() {
            if *engaged {
                *engaged = false;
                // Refused only when the queue is full or the loop has ended: the loop's own
                // 200 ms teleop watchdog then holds the arm without this release.
                let _ = self.st.control.send(Command::TeleopRelease { arm: i });
                held.push(Arm::ALL[i]);
            }
        }
        held
    }

    fn handle(&mut self, m: ClientMsg) -> TeleopMessage {
        match m {
            ClientMsg::Mode {
                ik_mode,
                nullspace_gain,
            } => {
                if let Err(e) = self.set_mode(&ik_mode, nullspace_gain) {
                    return e.into();
                }
                TeleopMessage::Mode {
                    ik_mode: IkMode::load(&self.st.ik_mode).into(),
                    nullspace_gain: self.ik.nullspace_gain(),
                }
            }
            ClientMsg::Release => {
                let held = self.release_all();
                TeleopMessage::Held {
                    reason: HeldReason::Release,
                    arms: held,
                    event: None,
                }
            }
            ClientMsg::Input(input) => self.input(input),
        }
    }

    fn set_mode(&mut self, name: &str, gain: Option<f64>) -> Result<(), Refused> {
        let Some(mode) = IkMode::parse(name) else {
            return Err(Refused::new(
                "bad_request",
                format!("no IK mode {name:?} (conventional, manipulability-max, adaptive)"),
            ));
        };
        if mode == IkMode::Adaptive && !self.ik.has_adaptive() {
            return Err(Refused::new(
                "bad_request",
                "adaptive IK needs at least 6 joints",
            ));
        }
        if let Some(k) = gain {
            if !(k.is_finite() && (0.0..=10.0).contains(&k)) {
                return Err(Refused::new(
                    "bad_request",
                    "nullspace_gain must be in [0, 10]",
                ));
            }
            self.ik.set_nullspace_gain(k);
        }
        mode.store(&self.st.ik_mode);
        Ok(())
    }

    /// Whether the task lets the operator move the arms now.
    fn refusal(&self) -> Option<TeleopMessage> {
        let view = self.st.supervisor.status.borrow();
        let s = &view.status;
        let braked = self.st.telemetry.borrow().braked;
        if s.meta_state == MetaState::Fault || braked {
            return Some(error("fault", "the robot is in fault: reset first"));
        }
        if s.meta_state != MetaState::Enabled {
            return Some(error(
                "conflict",
                format!(
                    "teleoperation needs the robot enabled (it is {})",
                    serde_json::to_value(s.meta_state)
                        .ok()
                        .and_then(|v| v.as_str().map(str::to_owned))
                        .unwrap_or_default()
                ),
            ));
        }
        if s.running.is_some() || s.auto {
            return Some(error(
                "conflict",
                "a motion is running: pause or abort it before teleoperating",
            ));
        }
        None
    }

    fn input(&mut self, input: Input) -> TeleopMessage {
        self.seq += 1;
        let arm_name = input.arm.as_deref().unwrap_or("primary");
        let Some(k) = Arm::ALL.iter().position(|a| a.as_str() == arm_name) else {
            return error(
                "bad_request",
                format!("no arm {arm_name:?} (primary, secondary)"),
            );
        };
        if let Some(mode) = &input.ik_mode
            && let Err(e) = self.set_mode(mode, None)
        {
            return e.into();
        }
        let finite = input
            .linear
            .iter()
            .chain(&input.angular)
            .all(|x| x.is_finite());
        let norm = |v: [f64; 3]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        if !finite || norm(input.linear) > MAX_LINEAR_M_S || norm(input.angular) > MAX_ANGULAR_RAD_S
        {
            return error(
                "bad_request",
                format!(
                    "linear and angular must be finite, |linear| <= {MAX_LINEAR_M_S} m/s, |angular| <= {MAX_ANGULAR_RAD_S} rad/s"
                ),
            );
        }
        if let Some(j) = input.jaw
            && !(0.0..=1.0).contains(&j)
        {
            return error("bad_request", "jaw must be in [0, 1] rad");
        }
        if let Some(m) = &input.marker
            && let Err(e) = self.marker(k, m)
        {
            return e.into();
        }
        if let Some(r) = self.refusal() {
            if self.engaged[k] {
                self.engaged[k] = false;
                // As in `release_all`: the loop's teleop watchdog holds the arm if this is refused.
                let _ = self.st.control.send(Command::TeleopRelease { arm: k });
            }
            return r;
        }
        let now = Instant::now();
        let mode = IkMode::load(&self.st.ik_mode);
        let telemetry = *self.st.telemetry.borrow();
        if !self.engaged[k] {
            // Engage where the arm is.
            let arm = &telemetry.arms[k];
            if let Err(e) = self.ik.engage(k, arm.q(), arm.jaw) {
                return error("ik", e);
            }
            self.last[k] = None;
        }
        let dt = self.last[k]
            .map_or(0.002, |t| (now - t).as_secs_f64())
            .clamp(0.001, 0.05);
        self.last[k] = Some(now);
        if let Some(j) = input.jaw {
            self.ik.set_jaw(k, j);
        }
        let other = telemetry.arms[1 - k].q();
        let mut adaptive_report = None;
        let mut ik_error = None;
        let mut clearance_hold = None;
        if !input.clutch {
            let twist = self.ik.base_twist(k, input.linear, input.angular);
            match self.ik.step(k, mode, &twist, dt, input.wrist, other) {
                Ok(choice) => {
                    if let Some(c) = choice {
                        adaptive_report = Some(AdaptiveReport {
                            decided: c.decided.to_owned(),
                            used: c.used.to_owned(),
                            active_joints: c.active_joints,
                            goal_manipulability: c.goal_manipulability,
                        });
                    }
                }
                Err(e) => {
                    if let StepRefused::Clearance(why) = &e {
                        clearance_hold = Some(why.clone());
                    }
                    ik_error = Some(e.to_string());
                }
            }
        }
        let arm = self.ik.arm(k);
        let mut qa = [0.0; MAX_DOF];
        qa[..arm.q().len()].copy_from_slice(arm.q());
        if let Err(e) = self.st.control.send(Command::Teleop {
            arm: k,
            q: qa,
            jaw: arm.jaw(),
            dt_s: dt,
        }) {
            return error("unavailable", e);
        }
        self.engaged[k] = true;
        // Force cue (24), cost terms and clearance at the commanded joints, world axes.
        let cues = self.ik.cues(k, other);
        let cost = match &cues.cost {
            Ok(c) => TeleopCost::Terms {
                h: c.total,
                joint_limits: c.joint_limits,
                singularity: c.singularity,
                mu: c.manipulability,
            },
            Err(e) => TeleopCost::Error {
                error: e.to_string(),
            },
        };
        let clearance_info = cues.clearance.as_ref().map(|c| TeleopClearance {
            arms_m: c.arms_m,
            environment_m: c.environment_m,
            margin_m: c.margin_m,
            held: clearance_hold,
            cue_n: c.cue_n_world,
        });
        let f = cues.force_world;
        let t = cues.torque_world;
        let input_record = self.ik.recorded_input(k, input.clutch);
        self.st
            .recorder
            .teleop(input_record, [f[0], f[1], f[2], t[0], t[1], t[2]]);
        let arm = self.ik.arm(k);
        TeleopMessage::State {
            seq: self.seq,
            arm: Arm::ALL[k],
            ik_mode: mode.into(),
            clutch: input.clutch,
            wrist: input.wrist,
            q: arm.q().to_vec(),
            jaw: arm.jaw(),
            target: PoseXyzw {
                position_m: input_record.target.position,
                quaternion_xyzw: input_record.target.orientation,
            },
            force_cue_world: f,
            torque_cue_world: t,
            cost,
            adaptive: adaptive_report,
            ik_error,
            clearance: clearance_info,
            held: false,
        }
    }

    fn marker(&self, arm: usize, m: &Marker) -> Result<(), Refused> {
        let kind = match m.event.as_str() {
            "start" => PrimitiveEventKind::Start,
            "end" => PrimitiveEventKind::End,
            "abort" => PrimitiveEventKind::Abort,
            other => {
                return Err(Refused::new(
                    "bad_request",
                    format!("marker event {other:?} is not start, end or abort"),
                ));
            }
        };
        if m.primitive.is_empty() || m.primitive.len() > 64 {
            return Err(Refused::new(
                "bad_request",
                "marker primitive must be 1..=64 characters",
            ));
        }
        let plan = self.st.supervisor.plan.borrow().clone();
        let condition = match m.stitch {
            Some(s) if s >= 0 => {
                let kind = suture_planner::PrimitiveKind::ALL
                    .into_iter()
                    .find(|k| k.as_str() == m.primitive);
                crate::learned::condition_json(&plan, s as usize, kind)
            }
            _ => "{}".to_owned(),
        };
        self.st.recorder.primitive(PrimitiveEvent {
            t_ns: 0,
            primitive: m.primitive.clone(),
            arm: crate::recorder::recording_arm(arm),
            kind,
            stitch_index: m.stitch.unwrap_or(-1),
            condition_json: condition,
        });
        Ok(())
    }
}
