//! The teleoperation console's IK, one for every source of operator input: the teleop
//! WebSocket (a device's tip twists, [`crate::api::teleop`]) and demonstration generation (a
//! synthetic hand's tip poses, [`crate::demo`]). Both reach the arms the same way, so a model
//! trained on generated demonstrations learns what the console does with a hand, and a change
//! to the console changes both.
//!
//! Per arm it keeps the commanded joints, the commanded tip pose (the arm's base frame) and the
//! jaw. One input is one [`TeleopIk::step`]: the mode's IK ([`IkMode`]: (16)-(19), (27)-(28) or
//! the adaptive active sets of Algorithms 1 and 2), optionally with a posture term in its
//! nullspace ([`Posture`], what generation uses to keep the redundant joints near a plan), then
//! the console's clearance hold: a step that brings the arm inside the cell's clearance
//! ([`CellClearance`], the instruments of the two arms allowed to meet as in a handover) is
//! refused unless it moves out of it. A refused step leaves the arm where it was and snaps the
//! commanded pose back onto it.
//!
//! What goes back to the operator, [`TeleopIk::cues`], is in named frames: the force cue (24)
//! with the clearance push, and the torque cue, in world axes (`*_world`), the cost terms
//! (21)-(23) at the commanded joints. What is recorded, [`TeleopIk::recorded_input`], is the
//! commanded tip pose in the world, the jaw and the clutch (`/teleop/input`).
//!
//! The joints still go to the control loop as [`suture_control::Command::Teleop`], which checks
//! them again (limits, velocity, clearance): this module never moves an arm.

use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};

use nalgebra::{Matrix3, Vector3};
use suture_control::ARMS;
use suture_kinematics::{
    ActiveSet, AdaptiveIk, HapticCost, Robot, Speed, Transform, VelocityIk, Workspace,
};
use suture_planner::{Arm, CellClearance, ClearancePolicy, Contact, Plan};
use suture_recordings::{Pose, TeleopInput};

/// Distance margin (m, beyond the cell's clearance) inside which the force cue pushes the arm
/// away from the other arm.
pub const CLEARANCE_CUE_RANGE_M: f64 = 0.03;
/// The clearance cue's magnitude at the clearance itself (N), growing linearly from 0 at
/// [`CLEARANCE_CUE_RANGE_M`] outside it.
pub const CLEARANCE_CUE_N: f64 = 3.0;
/// The nullspace gain of manipulability maximisation until a client sets one.
pub const DEFAULT_NULLSPACE_GAIN: f64 = 0.5;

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

    /// The mode stored in an atomic ([`IkMode::store`]).
    pub fn load(a: &AtomicU8) -> Self {
        match a.load(Ordering::Relaxed) {
            1 => IkMode::ManipulabilityMax,
            2 => IkMode::Adaptive,
            _ => IkMode::Conventional,
        }
    }

    /// Stores the mode in an atomic.
    pub fn store(self, a: &AtomicU8) {
        a.store(self as u8, Ordering::Relaxed);
    }
}

/// A posture the velocity IK pulls the joints towards in its nullspace: `gain` (1/s) times the
/// distance, without pulling the tip (generation keeps the redundant joints near the plan's).
#[derive(Debug, Clone, Copy)]
pub struct Posture<'a> {
    /// The posture (rad).
    pub q: &'a [f64],
    /// Gain (1/s).
    pub gain: f64,
}

/// What the adaptive IK chose for a step.
#[derive(Debug, Clone, PartialEq)]
pub struct AdaptiveChoice {
    /// The speed case the twist called for.
    pub decided: &'static str,
    /// The case whose joint set was used.
    pub used: &'static str,
    /// That set's joints.
    pub active_joints: Vec<usize>,
    /// The manipulability it aimed for.
    pub goal_manipulability: f64,
}

/// Why a step was refused (the arm holds where it was).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum StepRefused {
    /// The IK refused (a joint limit, a singular configuration, bad input).
    #[error("{0}")]
    Ik(String),
    /// The step would bring the arm inside the cell's clearance.
    #[error("held at the clearance: {0}")]
    Clearance(String),
}

/// The cost terms (21)-(23) at the commanded joints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CostTerms {
    /// `H = h_j + h_s`.
    pub total: f64,
    /// The joint-limit term.
    pub joint_limits: f64,
    /// The singularity term.
    pub singularity: f64,
    /// Manipulability (20).
    pub manipulability: f64,
}

/// The clearance the commanded joints keep, and the push it adds to the force cue.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClearanceCue {
    /// Distance between the arms (m).
    pub arms_m: f64,
    /// Distance to the table and the tissue pad (m).
    pub environment_m: f64,
    /// The smallest distance beyond its clearance (m; negative inside).
    pub margin_m: f64,
    /// The push away from the other arm (N, world axes), part of the force cue.
    pub cue_n_world: [f64; 3],
}

/// What goes back to the operator after a step.
#[derive(Debug, Clone, PartialEq)]
pub struct Cues {
    /// The force cue (24) plus the clearance push (N, world axes).
    pub force_world: [f64; 3],
    /// The torque cue (N m, world axes).
    pub torque_world: [f64; 3],
    /// The cost terms, or why they could not be computed.
    pub cost: Result<CostTerms, suture_kinematics::Error>,
    /// The clearance, when the cell has a clearance model.
    pub clearance: Option<ClearanceCue>,
}

/// One arm of the console.
#[derive(Debug, Clone)]
pub struct ArmIk {
    q: Vec<f64>,
    target: Transform,
    jaw: f64,
    ws: Workspace,
    world_from_base: Matrix3<f64>,
    base_translation: Vector3<f64>,
}

impl ArmIk {
    /// The commanded joints (rad).
    pub fn q(&self) -> &[f64] {
        &self.q
    }

    /// The commanded jaw (rad).
    pub fn jaw(&self) -> f64 {
        self.jaw
    }

    /// The commanded tip pose in the world.
    pub fn target_world(&self) -> Transform {
        Transform::from_parts(
            self.world_from_base * self.target.rotation,
            self.world_from_base * self.target.translation + self.base_translation,
        )
    }
}

/// The console's IK for both arms of a cell (see the module docs).
#[derive(Debug)]
pub struct TeleopIk {
    robot: Arc<Robot>,
    arms: [ArmIk; ARMS],
    adaptive: Option<AdaptiveIk>,
    nullspace_gain: f64,
    clearance: Option<CellClearance>,
}

impl TeleopIk {
    /// The console for `plan`'s cell, both arms at the robot's home (engage them where they
    /// are with [`TeleopIk::engage`]). Without a clearance model for the cell (logged) the
    /// console does not hold at the clearance; the control loop still checks it.
    pub fn new(robot: Arc<Robot>, plan: &Plan) -> Self {
        let arms = Arm::ALL.map(|a| {
            let iso = plan.cell.base(a).to_isometry();
            ArmIk {
                q: robot.home().to_vec(),
                target: Transform::identity(),
                jaw: 0.0,
                ws: robot.workspace(),
                world_from_base: *iso.rotation.to_rotation_matrix().matrix(),
                base_translation: iso.translation.vector,
            }
        });
        let clearance = match CellClearance::new(plan, ClearancePolicy::default()) {
            Ok(c) => Some(c),
            Err(e) => {
                tracing::error!(error = %e, "no clearance model for teleoperation: the loop still checks");
                None
            }
        };
        Self {
            adaptive: AdaptiveIk::for_robot(&robot).ok(),
            robot,
            arms,
            nullspace_gain: DEFAULT_NULLSPACE_GAIN,
            clearance,
        }
    }

    /// One arm (0 primary, 1 secondary).
    pub fn arm(&self, k: usize) -> &ArmIk {
        &self.arms[k.min(ARMS - 1)]
    }

    /// Whether the adaptive mode is available (at least 6 joints).
    pub fn has_adaptive(&self) -> bool {
        self.adaptive.is_some()
    }

    /// The nullspace gain of manipulability maximisation.
    pub fn nullspace_gain(&self) -> f64 {
        self.nullspace_gain
    }

    /// Sets the nullspace gain (the caller checks its range).
    pub fn set_nullspace_gain(&mut self, k: f64) {
        self.nullspace_gain = k;
    }

    /// Engages arm `k` where it is: joints `q`, jaw `jaw`, the commanded pose its FK.
    ///
    /// # Errors
    /// The joints do not fit the robot.
    pub fn engage(
        &mut self,
        k: usize,
        q: &[f64],
        jaw: f64,
    ) -> Result<(), suture_kinematics::Error> {
        let robot = self.robot.clone();
        let a = &mut self.arms[k.min(ARMS - 1)];
        a.target = *robot.forward(q, &mut a.ws)?;
        a.q.clear();
        a.q.extend_from_slice(q);
        a.jaw = jaw;
        Ok(())
    }

    /// Sets arm `k`'s jaw (the caller checks its range).
    pub fn set_jaw(&mut self, k: usize, jaw: f64) {
        self.arms[k.min(ARMS - 1)].jaw = jaw;
    }

    /// A twist given in world axes (m/s, rad/s), in arm `k`'s base axes: `[v w]`.
    pub fn base_twist(
        &self,
        k: usize,
        linear_world: [f64; 3],
        angular_world: [f64; 3],
    ) -> [f64; 6] {
        let r_t = self.arm(k).world_from_base.transpose();
        let v = r_t * Vector3::from(linear_world);
        let w = r_t * Vector3::from(angular_world);
        [v.x, v.y, v.z, w.x, w.y, w.z]
    }

    /// One input of a device: the commanded pose moves by `twist` (base axes) over `dt_s`,
    /// then [`TeleopIk::step_to`] that pose.
    ///
    /// # Errors
    /// As [`TeleopIk::step_to`].
    pub fn step(
        &mut self,
        k: usize,
        mode: IkMode,
        twist: &[f64; 6],
        dt_s: f64,
        wrist: bool,
        other_q: &[f64],
    ) -> Result<Option<AdaptiveChoice>, StepRefused> {
        let target = self.arm(k).target.integrate_twist(twist, dt_s);
        self.step_to(k, mode, twist, &target, dt_s, wrist, None, other_q)
    }

    /// One IK step of arm `k` in `mode` towards the tip pose `target` (base frame) moving at
    /// `twist` (base axes) over `dt_s`; `wrist`: orientation drives only the instrument joints;
    /// `posture`: a nullspace pull (the velocity IK modes; the adaptive mode has its own
    /// nullspace and ignores it); `other_q`: the other arm's joints, for the clearance hold.
    /// The adaptive mode's choice comes back.
    ///
    /// # Errors
    /// [`StepRefused`]: the arm holds where it was and its commanded pose snaps back onto it.
    #[allow(clippy::too_many_arguments)]
    pub fn step_to(
        &mut self,
        k: usize,
        mode: IkMode,
        twist: &[f64; 6],
        target: &Transform,
        dt_s: f64,
        wrist: bool,
        posture: Option<Posture<'_>>,
        other_q: &[f64],
    ) -> Result<Option<AdaptiveChoice>, StepRefused> {
        let k = k.min(ARMS - 1);
        let robot = self.robot.clone();
        let n = robot.dof();
        let a = &mut self.arms[k];
        let mut q = a.q.clone();
        let mut choice = None;
        let stepped = match mode {
            IkMode::Conventional | IkMode::ManipulabilityMax => {
                let ik = if mode == IkMode::Conventional {
                    VelocityIk::conventional()
                } else {
                    VelocityIk::manipulability_max(self.nullspace_gain)
                };
                match (posture, wrist) {
                    (Some(p), _) => ik
                        .step_posture(
                            &robot,
                            &mut a.ws,
                            &mut q,
                            twist,
                            target,
                            dt_s,
                            p.q,
                            p.gain,
                            ActiveSet::all(n),
                        )
                        .map(|_| ()),
                    (None, true) => ik
                        .step_wrist(
                            &robot,
                            &mut a.ws,
                            &mut q,
                            twist,
                            target,
                            dt_s,
                            ActiveSet::all(n),
                        )
                        .map(|_| ()),
                    (None, false) => ik
                        .step(&robot, &mut a.ws, &mut q, twist, target, dt_s)
                        .map(|_| ()),
                }
            }
            IkMode::Adaptive => match &self.adaptive {
                Some(ad) => ad
                    .step(&robot, &mut a.ws, &mut q, twist, target, dt_s, wrist)
                    .map(|r| {
                        let set = match r.used {
                            Speed::Fast => ad.sets[0],
                            Speed::Medium => ad.sets[1],
                            Speed::Slow => ad.sets[2],
                        };
                        choice = Some(AdaptiveChoice {
                            decided: r.decided.as_str(),
                            used: r.used.as_str(),
                            active_joints: set.indices().collect(),
                            goal_manipulability: r.goal_manipulability,
                        });
                    }),
                // Refused by the caller (`has_adaptive`); holding is the safe answer.
                None => Ok(()),
            },
        };
        let held = match stepped {
            Err(e) => Err(StepRefused::Ik(e.to_string())),
            Ok(()) => match self.clearance.as_mut() {
                Some(c) => clearance_hold(c, k, &a.q, &q, other_q),
                None => Ok(()),
            },
        };
        match held {
            Ok(()) => {
                a.q = q;
                a.target = *target;
                Ok(choice)
            }
            Err(e) => {
                // The arm holds; the commanded pose snaps back to where it is.
                if let Ok(t) = robot.forward(&a.q, &mut a.ws) {
                    a.target = *t;
                }
                Err(e)
            }
        }
    }

    /// Moves arm `k`'s command to joints `q` by other means than the IK (generation's posture
    /// assist along the plan), its commanded pose their FK.
    ///
    /// # Errors
    /// The joints do not fit the robot.
    pub fn place(&mut self, k: usize, q: &[f64]) -> Result<(), suture_kinematics::Error> {
        let jaw = self.arm(k).jaw;
        self.engage(k, q, jaw)
    }

    /// The cues at arm `k`'s commanded joints (`other_q`: the other arm's joints).
    pub fn cues(&mut self, k: usize, other_q: &[f64]) -> Cues {
        let k = k.min(ARMS - 1);
        let robot = self.robot.clone();
        let a = &mut self.arms[k];
        let (mut force, torque, cost) =
            match HapticCost::for_robot(&robot).force_cue(&robot, &a.q, &mut a.ws) {
                Ok(cue) => {
                    let w = cue.wrench;
                    let f = a.world_from_base * Vector3::new(w[0], w[1], w[2]);
                    let t = a.world_from_base * Vector3::new(w[3], w[4], w[5]);
                    (
                        [f.x, f.y, f.z],
                        [t.x, t.y, t.z],
                        Ok(CostTerms {
                            total: cue.cost.total,
                            joint_limits: cue.cost.joint_limits,
                            singularity: cue.cost.singularity,
                            manipulability: cue.cost.manipulability,
                        }),
                    )
                }
                Err(e) => ([0.0; 3], [0.0; 3], Err(e)),
            };
        let clearance = self.clearance.as_mut().map(|c| {
            let (p, s) = pair(k, &a.q, other_q);
            // Only the distances of this check are wanted (read below); whether it passed is
            // the margin's sign, and the step itself was held before it was commanded.
            let _ = c.check(Contact::Instruments, p, s);
            let margin_m = c.last_margin_m();
            let [arms_m, environment_m] = c.last_distances_m();
            // Pushes the tip away from the closest body of the other arm as the arm nears it,
            // from 0 at CLEARANCE_CUE_RANGE_M outside the clearance to CLEARANCE_CUE_N at it.
            let mut cue = [0.0; 3];
            let arms_margin = arms_m - c.policy().arms_m;
            if arms_margin.is_finite() && arms_margin < CLEARANCE_CUE_RANGE_M {
                let push = CLEARANCE_CUE_N * (1.0 - arms_margin / CLEARANCE_CUE_RANGE_M).min(1.0);
                if let Some((_, _, n)) = c.arms_witness(Contact::Instruments) {
                    // `n` points from the secondary's body to the primary's.
                    let sign = if k == 0 { 1.0 } else { -1.0 };
                    for i in 0..3 {
                        cue[i] = sign * push * n[i];
                        force[i] += cue[i];
                    }
                }
            }
            ClearanceCue {
                arms_m,
                environment_m,
                margin_m,
                cue_n_world: cue,
            }
        });
        Cues {
            force_world: force,
            torque_world: torque,
            cost,
            clearance,
        }
    }

    /// What the recording keeps of arm `k`'s input: the commanded tip pose in the world, the
    /// jaw and the clutch (`t_ns` 0: the recorder stamps it).
    pub fn recorded_input(&self, k: usize, clutch: bool) -> TeleopInput {
        let tip = self.arm(k).target_world();
        TeleopInput {
            arm: crate::recorder::recording_arm(k),
            t_ns: 0,
            target: Pose {
                position: [tip.translation.x, tip.translation.y, tip.translation.z],
                orientation: tip.quaternion_xyzw(),
            },
            jaw: self.arm(k).jaw,
            clutch,
        }
    }
}

/// The joints of both arms in (primary, secondary) order, arm `k`'s being `mine`.
fn pair<'a>(k: usize, mine: &'a [f64], other: &'a [f64]) -> (&'a [f64], &'a [f64]) {
    if k == 0 { (mine, other) } else { (other, mine) }
}

/// The console's clearance hold: a step from `before` to `after` (arm `k`) that ends inside the
/// clearance is refused unless it moves out of it (an arm that is inside can always back away).
fn clearance_hold(
    c: &mut CellClearance,
    k: usize,
    before: &[f64],
    after: &[f64],
    other: &[f64],
) -> Result<(), StepRefused> {
    let (p1, s1) = pair(k, after, other);
    let Err(v) = c.check(Contact::Instruments, p1, s1) else {
        return Ok(());
    };
    let margin_after = c.last_margin_m();
    let message = c.describe(&v);
    let (p0, s0) = pair(k, before, other);
    let margin_before = match c.check(Contact::Instruments, p0, s0) {
        Ok(()) => f64::INFINITY,
        Err(_) => c.last_margin_m(),
    };
    if margin_after > margin_before {
        Ok(())
    } else {
        Err(StepRefused::Clearance(message))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn console() -> (TeleopIk, Plan) {
        let plan = Plan::default_plan();
        let robot = Arc::new(Robot::builtin(&plan.cell.robot).unwrap());
        (TeleopIk::new(robot, &plan), plan)
    }

    /// The tip in the world by forward kinematics and the plan's base pose (computed here, not
    /// by the console).
    fn tip_world(plan: &Plan, robot: &Robot, k: usize, q: &[f64]) -> Vector3<f64> {
        let mut ws = robot.workspace();
        let t = robot.forward(q, &mut ws).unwrap();
        let iso = plan.cell.base(Arm::ALL[k]).to_isometry();
        iso.rotation * t.translation + iso.translation.vector
    }

    /// A device twist in world axes moves the commanded tip by `v dt` in the world (5 mm/s for
    /// 20 steps of 2 ms: 0.2 mm), on each arm, in each mode; the recorded input is that tip.
    #[test]
    fn a_world_twist_moves_the_tip_along_it_in_every_mode() {
        for mode in IkMode::ALL {
            let (mut ik, plan) = console();
            let robot = ik.robot.clone();
            let home = robot.home().to_vec();
            for k in 0..ARMS {
                ik.engage(k, &home, 0.2).unwrap();
                let before = tip_world(&plan, &robot, k, &home);
                let v = [0.005, -0.003, 0.002];
                let twist = ik.base_twist(k, v, [0.0; 3]);
                for _ in 0..20 {
                    ik.step(k, mode, &twist, 0.002, false, &home).unwrap();
                }
                let after = tip_world(&plan, &robot, k, ik.arm(k).q());
                let moved = after - before;
                let want = Vector3::from(v) * 0.04;
                assert!(
                    (moved - want).norm() < 2e-5,
                    "{mode:?} arm {k}: moved {moved:?}, want {want:?}"
                );
                let rec = ik.recorded_input(k, false);
                let commanded = ik.arm(k).target_world().translation;
                assert!((Vector3::from(rec.target.position) - commanded).norm() < 1e-12);
                assert!((commanded - after).norm() < 2e-5);
                assert_eq!(rec.jaw, 0.2);
            }
        }
    }

    /// A step that would take the tip into the table is held: the joints stay, the commanded
    /// pose snaps back onto them, the reason names the clearance; stepping back up is allowed.
    #[test]
    fn a_step_into_the_table_is_held_at_the_clearance() {
        let (mut ik, plan) = console();
        let robot = ik.robot.clone();
        let home = robot.home().to_vec();
        ik.engage(0, &home, 0.0).unwrap();
        let down = ik.base_twist(0, [0.0, 0.0, -0.3], [0.0; 3]);
        let mut held = None;
        for _ in 0..2000 {
            match ik.step(0, IkMode::Conventional, &down, 0.002, false, &home) {
                Ok(_) => {}
                Err(e) => {
                    held = Some(e);
                    break;
                }
            }
        }
        let Some(StepRefused::Clearance(why)) = held else {
            panic!("never held at the clearance: {held:?}");
        };
        assert!(!why.is_empty());
        let q = ik.arm(0).q().to_vec();
        let z = tip_world(&plan, &robot, 0, &q).z;
        assert!(z > 0.0, "the tip reached z = {z} m");
        let snapped = ik.arm(0).target_world().translation;
        assert!((snapped - tip_world(&plan, &robot, 0, &q)).norm() < 1e-9);
        let up = ik.base_twist(0, [0.0, 0.0, 0.05], [0.0; 3]);
        assert!(
            ik.step(0, IkMode::Conventional, &up, 0.002, false, &home)
                .is_ok()
        );
    }
}
