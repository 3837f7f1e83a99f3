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
//! Each input runs one IK step on this connection's task ([`VelocityIk`] or [`AdaptiveIk`],
//! with their own [`Workspace`]); the checked joints go to the control loop as
//! [`Command::Teleop`], which checks them again and holds the arm when input stops for 200 ms.
//!
//! Clearance ([`CellClearance`], the same policy as validation and the control loop, with the
//! instrument tips of the two arms allowed to meet as in a handover): a step that would bring
//! the arm inside the clearance of the other arm, the table or the tissue pad is held (the arm
//! stays, the reply's `ik_error` and `clearance.held` say why) unless it moves out of it; the
//! force cue gains a push away from the other arm that grows linearly from 0 at
//! [`CLEARANCE_CUE_RANGE_M`] outside the clearance to [`CLEARANCE_CUE_N`] at it (added to
//! `force_cue_world`, in world axes like `torque_cue_world`). Each `state` carries `clearance: {arms_m, environment_m, margin_m, held,
//! cue_n}` (`held`: why the step was held, or null; `cue_n`: the clearance part of the cue).

use std::sync::atomic::{AtomicU8, Ordering};
use std::time::Duration;

use axum::extract::State;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::response::Response;
use nalgebra::{Matrix3, Vector3};
use serde::Deserialize;
use serde_json::{Value, json};
use suture_control::{ARMS, Command, MAX_DOF, TELEOP_WATCHDOG_TICKS};
use suture_kinematics::{
    ActiveSet, AdaptiveIk, HapticCost, Robot, Speed, Transform, VelocityIk, Workspace,
};
use suture_planner::{Arm, CellClearance, ClearancePolicy, Contact, MetaState};
use suture_recordings::{PrimitiveEvent, PrimitiveEventKind, TeleopInput};
use tokio::time::Instant;

use crate::state::AppState;

/// Watchdog: no input for this long holds the arms.
pub const WATCHDOG: Duration = Duration::from_millis(TELEOP_WATCHDOG_TICKS);
/// Largest accepted linear input speed (m/s).
pub const MAX_LINEAR_M_S: f64 = 0.5;
/// Largest accepted angular input speed (rad/s).
pub const MAX_ANGULAR_RAD_S: f64 = 3.0;
/// Distance margin (m, beyond the cell's clearance) inside which the force cue pushes the arm
/// away from the other arm or the environment.
pub const CLEARANCE_CUE_RANGE_M: f64 = 0.03;
/// The clearance cue's magnitude at the clearance itself (N), growing linearly from 0 at
/// [`CLEARANCE_CUE_RANGE_M`] outside it.
pub const CLEARANCE_CUE_N: f64 = 3.0;

/// The IK mode of teleoperation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IkMode {
    /// (16)-(19).
    Conventional = 0,
    /// (27)-(28), nullspace manipulability gradient.
    ManipulabilityMax = 1,
    /// Adaptive active joint sets (Algorithms 1 and 2).
    Adaptive = 2,
}

impl IkMode {
    /// Every mode, in wire order.
    pub const ALL: [IkMode; 3] = [
        IkMode::Conventional,
        IkMode::ManipulabilityMax,
        IkMode::Adaptive,
    ];

    /// `conventional`, `manipulability-max`, `adaptive`.
    pub fn as_str(self) -> &'static str {
        match self {
            IkMode::Conventional => "conventional",
            IkMode::ManipulabilityMax => "manipulability-max",
            IkMode::Adaptive => "adaptive",
        }
    }

    /// From the wire name.
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.as_str() == s)
    }

    /// The mode stored in the shared atomic.
    pub fn load(a: &AtomicU8) -> Self {
        match a.load(Ordering::Relaxed) {
            1 => IkMode::ManipulabilityMax,
            2 => IkMode::Adaptive,
            _ => IkMode::Conventional,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
enum ClientMsg {
    Input(Input),
    Mode {
        ik_mode: String,
        #[serde(default)]
        nullspace_gain: Option<f64>,
    },
    Release,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Input {
    #[serde(default)]
    arm: Option<String>,
    #[serde(default)]
    linear: [f64; 3],
    #[serde(default)]
    angular: [f64; 3],
    #[serde(default)]
    clutch: bool,
    #[serde(default)]
    wrist: bool,
    #[serde(default)]
    jaw: Option<f64>,
    #[serde(default)]
    ik_mode: Option<String>,
    #[serde(default)]
    marker: Option<Marker>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Marker {
    primitive: String,
    event: String,
    #[serde(default)]
    stitch: Option<i32>,
}

#[derive(Debug)]
struct ArmSession {
    engaged: bool,
    q: Vec<f64>,
    target: Transform,
    jaw: f64,
    last: Option<Instant>,
    ws: Workspace,
    world_from_base: Matrix3<f64>,
    base_translation: Vector3<f64>,
}

struct Session {
    st: AppState,
    robot: std::sync::Arc<Robot>,
    arms: Vec<ArmSession>,
    adaptive: Option<AdaptiveIk>,
    nullspace_gain: f64,
    seq: u64,
    /// The cell's clearance (the plan's cell at session start; a plan with another cell is
    /// refused while teleoperating).
    clearance: Option<CellClearance>,
}

/// Upgrades to a teleoperation session.
pub async fn teleop(State(st): State<AppState>, ws: WebSocketUpgrade) -> Response {
    ws.on_upgrade(move |socket| run(st, socket))
}

async fn send(socket: &mut WebSocket, v: &Value) -> bool {
    socket
        .send(Message::Text(v.to_string().into()))
        .await
        .is_ok()
}

fn error(code: &str, message: impl std::fmt::Display) -> Value {
    json!({"type": "error", "code": code, "message": message.to_string()})
}

fn v3(v: &Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

async fn run(st: AppState, mut socket: WebSocket) {
    let robot = st.control.robot.clone();
    let plan = st.supervisor.plan.borrow().clone();
    let arms = Arm::ALL
        .iter()
        .take(ARMS)
        .map(|a| {
            let iso = plan.cell.base(*a).to_isometry();
            ArmSession {
                engaged: false,
                q: robot.home().to_vec(),
                target: Transform::identity(),
                jaw: 0.0,
                last: None,
                ws: robot.workspace(),
                world_from_base: *iso.rotation.to_rotation_matrix().matrix(),
                base_translation: iso.translation.vector,
            }
        })
        .collect();
    let adaptive = AdaptiveIk::for_robot(&robot).ok();
    let clearance = match CellClearance::new(&plan, ClearancePolicy::default()) {
        Ok(c) => Some(c),
        Err(e) => {
            tracing::error!(error = %e, "no clearance model for teleoperation: the loop still checks");
            None
        }
    };
    let mut s = Session {
        st,
        robot,
        arms,
        adaptive,
        nullspace_gain: 0.5,
        seq: 0,
        clearance,
    };
    let hello = json!({
        "type": "hello",
        "ik_mode": IkMode::load(&s.st.ik_mode).as_str(),
        "ik_modes": IkMode::ALL.map(IkMode::as_str),
        "watchdog_ms": WATCHDOG.as_millis() as u64,
        "arms": Arm::ALL.map(|a| a.as_str()),
        "max_linear_m_s": MAX_LINEAR_M_S,
        "max_angular_rad_s": MAX_ANGULAR_RAD_S,
    });
    if !send(&mut socket, &hello).await {
        return;
    }
    let mut loop_events = s.st.supervisor.events.subscribe();
    loop {
        let deadline = s
            .arms
            .iter()
            .filter(|a| a.engaged)
            .filter_map(|a| a.last)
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
                let msg = json!({"type": "held", "reason": "watchdog", "arms": held});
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
                    for (i, a) in s.arms.iter_mut().enumerate() {
                        if a.engaged && arm.is_none_or(|k| k == i) {
                            a.engaged = false;
                            names.push(Arm::ALL[i].as_str());
                        }
                    }
                    if !names.is_empty() {
                        let msg = json!({"type": "held", "reason": "control_loop", "arms": names, "event": event});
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
    fn release_all(&mut self) -> Vec<&'static str> {
        let mut held = Vec::new();
        for (i, a) in self.arms.iter_mut().enumerate() {
            if a.engaged {
                a.engaged = false;
                // Refused only when the queue is full or the loop has ended: the loop's own
                // 200 ms teleop watchdog then holds the arm without this release.
                let _ = self.st.control.send(Command::TeleopRelease { arm: i });
                held.push(Arm::ALL[i].as_str());
            }
        }
        held
    }

    fn handle(&mut self, m: ClientMsg) -> Value {
        match m {
            ClientMsg::Mode {
                ik_mode,
                nullspace_gain,
            } => {
                if let Err(e) = self.set_mode(&ik_mode, nullspace_gain) {
                    return e;
                }
                json!({"type": "mode", "ik_mode": ik_mode, "nullspace_gain": self.nullspace_gain})
            }
            ClientMsg::Release => {
                let held = self.release_all();
                json!({"type": "held", "reason": "release", "arms": held})
            }
            ClientMsg::Input(input) => self.input(input),
        }
    }

    fn set_mode(&mut self, name: &str, gain: Option<f64>) -> Result<(), Value> {
        let Some(mode) = IkMode::parse(name) else {
            return Err(error(
                "bad_request",
                format!("no IK mode {name:?} (conventional, manipulability-max, adaptive)"),
            ));
        };
        if mode == IkMode::Adaptive && self.adaptive.is_none() {
            return Err(error("bad_request", "adaptive IK needs at least 6 joints"));
        }
        if let Some(k) = gain {
            if !(k.is_finite() && (0.0..=10.0).contains(&k)) {
                return Err(error("bad_request", "nullspace_gain must be in [0, 10]"));
            }
            self.nullspace_gain = k;
        }
        self.st.ik_mode.store(mode as u8, Ordering::Relaxed);
        Ok(())
    }

    /// Whether the task lets the operator move the arms now.
    fn refusal(&self) -> Option<Value> {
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

    fn input(&mut self, input: Input) -> Value {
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
            return e;
        }
        let finite = input
            .linear
            .iter()
            .chain(&input.angular)
            .all(|x| x.is_finite());
        let lin = Vector3::from(input.linear);
        let ang = Vector3::from(input.angular);
        if !finite || lin.norm() > MAX_LINEAR_M_S || ang.norm() > MAX_ANGULAR_RAD_S {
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
            return e;
        }
        if let Some(r) = self.refusal() {
            if self.arms[k].engaged {
                self.arms[k].engaged = false;
                // As in `release_all`: the loop's teleop watchdog holds the arm if this is refused.
                let _ = self.st.control.send(Command::TeleopRelease { arm: k });
            }
            return r;
        }
        let now = Instant::now();
        let mode = IkMode::load(&self.st.ik_mode);
        let robot = self.robot.clone();
        let telemetry = *self.st.telemetry.borrow();
        let a = &mut self.arms[k];
        if !a.engaged {
            // Engage where the arm is.
            a.q = telemetry.arms[k].q().to_vec();
            a.jaw = telemetry.arms[k].jaw;
            match robot.forward(&a.q, &mut a.ws) {
                Ok(t) => a.target = *t,
                Err(e) => return error("ik", e),
            }
            a.last = None;
        }
        let dt = a
            .last
            .map_or(0.002, |t| (now - t).as_secs_f64())
            .clamp(0.001, 0.05);
        a.last = Some(now);
        if let Some(j) = input.jaw {
            a.jaw = j;
        }
        let r_t = a.world_from_base.transpose();
        let lv = r_t * lin;
        let av = r_t * ang;
        let twist = [lv.x, lv.y, lv.z, av.x, av.y, av.z];
        let mut adaptive_report = Value::Null;
        let mut ik_error = Value::Null;
        let mut clearance_hold = Value::Null;
        if !input.clutch {
            let target = a.target.integrate_twist(&twist, dt);
            let mut q = a.q.clone();
            let step = match mode {
                IkMode::Conventional | IkMode::ManipulabilityMax => {
                    let ik = if mode == IkMode::Conventional {
                        VelocityIk::conventional()
                    } else {
                        VelocityIk::manipulability_max(self.nullspace_gain)
                    };
                    if input.wrist {
                        ik.step_wrist(
                            &robot,
                            &mut a.ws,
                            &mut q,
                            &twist,
                            &target,
                            dt,
                            ActiveSet::all(robot.dof()),
                        )
                        .map(|_| ())
                    } else {
                        ik.step(&robot, &mut a.ws, &mut q, &twist, &target, dt)
                            .map(|_| ())
                    }
                }
                IkMode::Adaptive => match &self.adaptive {
                    Some(ad) => ad
                        .step(&robot, &mut a.ws, &mut q, &twist, &target, dt, input.wrist)
                        .map(|r| {
                            let set = match r.used {
                                Speed::Fast => ad.sets[0],
                                Speed::Medium => ad.sets[1],
                                Speed::Slow => ad.sets[2],
                            };
                            adaptive_report = json!({
                                "decided": r.decided.as_str(),
                                "used": r.used.as_str(),
                                "active_joints": set.indices().collect::<Vec<_>>(),
                                "goal_manipulability": r.goal_manipulability,
                            });
                        }),
                    None => Ok(()),
                },
            };
            let step = step.map_err(|e| e.to_string()).and_then(|()| {
                // Held at the clearance: a step into it is refused unless it moves out.
                let Some(c) = self.clearance.as_mut() else {
                    return Ok(());
                };
                let other = telemetry.arms[1 - k].q().to_vec();
                let pair = |mine: &[f64]| -> (Vec<f64>, Vec<f64>) {
                    if k == 0 {
                        (mine.to_vec(), other.clone())
                    } else {
                        (other.clone(), mine.to_vec())
                    }
                };
                let (p1, s1) = pair(&q);
                let Err(v) = c.check(Contact::Instruments, &p1, &s1) else {
                    return Ok(());
                };
                let after = c.last_margin_m();
                let message = c.describe(&v);
                let (p0, s0) = pair(&a.q);
                let before = match c.check(Contact::Instruments, &p0, &s0) {
                    Ok(()) => f64::INFINITY,
                    Err(_) => c.last_margin_m(),
                };
                if after > before {
                    Ok(())
                } else {
                    clearance_hold = json!(message);
                    Err(format!("held at the clearance: {message}"))
                }
            });
            match step {
                Ok(()) => {
                    a.q = q;
                    a.target = target;
                }
                Err(e) => {
                    // Refused: the arm holds, the target snaps back to where it is.
                    if let Ok(t) = robot.forward(&a.q, &mut a.ws) {
                        a.target = *t;
                    }
                    ik_error = json!(e);
                }
            }
        }
        let mut qa = [0.0; MAX_DOF];
        qa[..a.q.len()].copy_from_slice(&a.q);
        if let Err(e) = self.st.control.send(Command::Teleop {
            arm: k,
            q: qa,
            jaw: a.jaw,
            dt_s: dt,
        }) {
            return error("unavailable", e);
        }
        a.engaged = true;
        // Force cue (24) and cost terms at the commanded joints, into world axes.
        let (force, torque, cost) = match HapticCost::default().force_cue(&robot, &a.q, &mut a.ws) {
            Ok(cue) => {
                let w = cue.wrench;
                let f = a.world_from_base * Vector3::new(w[0], w[1], w[2]);
                let t = a.world_from_base * Vector3::new(w[3], w[4], w[5]);
                (
                    v3(&f),
                    v3(&t),
                    json!({
                        "H": cue.cost.total,
                        "joint_limits": cue.cost.joint_limits,
                        "singularity": cue.cost.singularity,
                        "mu": cue.cost.manipulability,
                    }),
                )
            }
            Err(e) => ([0.0; 3], [0.0; 3], json!({"error": e.to_string()})),
        };
        // The clearance cue: pushes the tip away from the closest body of the other arm (or the
        // environment) as the arm nears it, from 0 at CLEARANCE_CUE_RANGE_M outside the
        // clearance to CLEARANCE_CUE_N at it.
        let mut force = force;
        let mut clearance_info = Value::Null;
        let mut cue_n = [0.0; 3];
        if let Some(c) = self.clearance.as_mut() {
            let other = telemetry.arms[1 - k].q().to_vec();
            let (p, s2) = if k == 0 {
                (a.q.clone(), other)
            } else {
                (other, a.q.clone())
            };
            // Only the distances of this check are wanted (`last_margin_m`, `last_distances_m`
            // below); whether it passed is read from the margin, and the step itself was
            // checked before it was sent.
            let _ = c.check(Contact::Instruments, &p, &s2);
            let margin = c.last_margin_m();
            let [arms_m, env_m] = c.last_distances_m();
            let arms_margin = arms_m - c.policy().arms_m;
            if arms_margin.is_finite() && arms_margin < CLEARANCE_CUE_RANGE_M {
                let push = CLEARANCE_CUE_N * (1.0 - arms_margin / CLEARANCE_CUE_RANGE_M).min(1.0);
                if let Some((_, _, n)) = c.arms_witness(Contact::Instruments) {
                    // `n` points from the secondary's body to the primary's.
                    let sign = if k == 0 { 1.0 } else { -1.0 };
                    for i in 0..3 {
                        cue_n[i] = sign * push * n[i];
                        force[i] += cue_n[i];
                    }
                }
            }
            clearance_info = json!({
                "arms_m": arms_m, "environment_m": env_m, "margin_m": margin,
                "held": clearance_hold, "cue_n": cue_n,
            });
        }
        let tip_base = a.target;
        let tip_world_p = a.world_from_base * tip_base.translation + a.base_translation;
        let tip_world_r = a.world_from_base * tip_base.rotation;
        let tip_world = Transform::from_parts(tip_world_r, tip_world_p);
        let quat = tip_world.quaternion_xyzw();
        let wrench6 = [
            force[0], force[1], force[2], torque[0], torque[1], torque[2],
        ];
        self.st.recorder.teleop(
            TeleopInput {
                arm: crate::recorder::recording_arm(k),
                t_ns: 0,
                target: suture_recordings::Pose {
                    position: v3(&tip_world_p),
                    orientation: quat,
                },
                jaw: a.jaw,
                clutch: input.clutch,
            },
            wrench6,
        );
        json!({
            "type": "state",
            "seq": self.seq,
            "arm": arm_name,
            "ik_mode": mode.as_str(),
            "clutch": input.clutch,
            "wrist": input.wrist,
            "q": a.q,
            "jaw": a.jaw,
            "target": {"position_m": v3(&tip_world_p), "quaternion_xyzw": quat},
            "force_cue_world": force,
            "torque_cue_world": torque,
            "cost": cost,
            "adaptive": adaptive_report,
            "ik_error": ik_error,
            "clearance": clearance_info,
            "held": false,
        })
    }

    fn marker(&self, arm: usize, m: &Marker) -> Result<(), Value> {
        let kind = match m.event.as_str() {
            "start" => PrimitiveEventKind::Start,
            "end" => PrimitiveEventKind::End,
            "abort" => PrimitiveEventKind::Abort,
            other => {
                return Err(error(
                    "bad_request",
                    format!("marker event {other:?} is not start, end or abort"),
                ));
            }
        };
        if m.primitive.is_empty() || m.primitive.len() > 64 {
            return Err(error(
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
