//! The simulated dual-arm cell: a [`RobotBackend`] with a [`Scene`], the embedded default
//! robot of `suture serve` and the cell that demonstrations are generated on.
//!
//! What it is for: standing in for two real arms behind the seam of [`suture_control`] (one
//! write per control period, one read per real tick, brakes) and adding what real arms do not
//! have, the world: a needle that jaws grasp and carry, tissue entry and exit of its tip, the
//! thread and the knot, noisy imaging of the tip ([`World`]). What it is not: a physics engine
//! (no contact dynamics between bodies, no gravity on the needle) or a driver of real arms.
//!
//! Two arms (`primary`, `secondary`) of one robot model (panda-wrist by default), with the base
//! poses of the plan's cell layout ([`suture_planner::Cell`]). Per arm and per control period
//! ([`RobotBackend::write`]):
//!
//! 1. the raw joint target passes the first-order target filter (2) ([`JointTargetFilter`]);
//! 2. joint impedance (3)-(6) ([`JointImpedance`]) turns the filtered target into joint torques,
//!    saturated around `tau_Jd = 0` (gravity is assumed compensated) at the joints' effort limits;
//! 3. second-order joint dynamics `I_i ddq_i = tau_i + tau_ext_i - b_i dq_i` (diagonal inertia,
//!    viscous friction) are integrated with semi-implicit Euler. The joints' mechanical end stops
//!    are part of the physics (a joint that reaches one stops there); commanded targets never
//!    rely on them, the control loop refuses out-of-limit targets before they get here.
//!
//! Once per real control tick, [`RobotBackend::read`] runs forward kinematics and the Jacobian:
//! the tip pose (world frame), the tissue contact (a spring below the flat tissue surface, the
//! only external force of this first version), the joint torques it causes (`J^T F`), the
//! *estimated* external wrench (from the joint-torque residual with a 5 % inertia model error,
//! `F = (J J^T + l^2 I)^-1 J tau_res`) and the F/T sensor reading (the true wrench plus small
//! deterministic noise). The jaw moves towards its target at a bounded rate; the instrument's
//! four motor angles follow the wrist joints through the coupling (8) ([`InstrumentCoupling`]).
//!
//! Time: the cell owns a [`Clock`] of [`SimParams::speed`] control periods per real tick, so a
//! plan runs `speed` times faster than real time while the control law runs at 1 kHz of
//! simulated time.
//!
//! Brakes: [`RobotBackend::set_brakes`] stops every joint at once and freezes it (the e-stop).
//!
//! The world ([`World`]: needle, tissue, thread, imaging) advances every simulated period after
//! the arms, from the tips' forward kinematics and the jaw openings; [`Scene::world`] is its
//! state, with the success predicates ([`suture_control::WorldCheck`]) the supervisor reads.
//! What they must say after each primitive, the success criteria, is [`world_check`] (and,
//! for any backend, [`settled_check`]): one place for the supervisor and demonstrations.
//!
//! Nothing here allocates after [`SimCell::new`]: every buffer is a fixed-size array.
//!
//! ```
//! use suture_control::{RobotBackend, Scene};
//! use suture_planner::Plan;
//! use suture_sim::{SimCell, SimParams};
//!
//! let plan = Plan::default_plan();
//! let mut cell = SimCell::new(&plan, SimParams::default())?;
//! let mut q = cell.state(0).q().to_vec();
//! q[0] += 0.1;
//! cell.set_target(0, &q, 0.5)?;
//! for _ in 0..1000 {
//!     cell.write(1e-3)?;
//! }
//! cell.read()?;
//! assert!((cell.state(0).q[0] - q[0]).abs() < 1e-2);
//! assert_eq!(cell.world().check.needles_loaded, 1);
//! # Ok::<(), suture_control::BackendError>(())
//! ```

#![deny(missing_docs)]

mod success;
mod world;

use std::sync::Arc;

use nalgebra::{Isometry3, Matrix6, Vector3, Vector6};
use suture_control::{
    ARMS, ArmState, BackendError, Clock, MAX_DOF, PoseXyzw, RobotBackend, Scene, SceneLayout,
    TipImage, WorldState,
};
use suture_kinematics::{InstrumentCoupling, JointImpedance, JointTargetFilter, Robot, Workspace};
use suture_planner::{Arm, Plan};

pub use success::{
    CheckFailed, ENTRY_TOLERANCE_M, KNOT_PULL_M, SUCCESS_TOLERANCE_RAD, StitchMeasurements,
    WorldMiss, settled_check, world_check,
};
pub use world::{World, WorldParams};

/// Physical and control parameters of the simulated arms.
#[derive(Debug, Clone, PartialEq)]
pub struct SimParams {
    /// Filter constant of (2) per tick, in (0, 1].
    pub filter_alpha: f64,
    /// Joint stiffness K (N m/rad), first `dof` entries used.
    pub stiffness: [f64; MAX_DOF],
    /// Joint damping D (N m s/rad).
    pub damping: [f64; MAX_DOF],
    /// Link inertia about each joint (kg m^2).
    pub inertia: [f64; MAX_DOF],
    /// Viscous friction (N m s/rad).
    pub friction: [f64; MAX_DOF],
    /// Jaw speed (rad/s).
    pub jaw_speed_rad_s: f64,
    /// Tissue stiffness under the surface (N/m).
    pub tissue_stiffness_n_m: f64,
    /// Standard deviation-like amplitude of the F/T sensor noise (N).
    pub sensor_noise_n: f64,
    /// The world's tolerances, thread and imaging noise.
    pub world: WorldParams,
    /// Simulated control periods per real tick (the cell's [`Clock`]; 1: real time).
    pub speed: f64,
}

impl Default for SimParams {
    /// Well-damped joints (about 30 rad/s bandwidth, damping ratio near 1).
    fn default() -> Self {
        let inertia: [f64; MAX_DOF] = [0.6, 0.6, 0.4, 0.4, 0.1, 0.1, 0.05, 0.004, 0.002, 0.002];
        let mut stiffness = [0.0; MAX_DOF];
        let mut damping = [0.0; MAX_DOF];
        for i in 0..MAX_DOF {
            // omega = 30 rad/s, zeta ~ 1 (with friction helping).
            stiffness[i] = inertia[i] * 900.0;
            damping[i] = 2.0 * 0.9 * (stiffness[i] * inertia[i]).sqrt();
        }
        let friction = inertia.map(|i| 0.1 * 30.0 * i);
        Self {
            filter_alpha: 0.2,
            stiffness,
            damping,
            inertia,
            friction,
            jaw_speed_rad_s: 2.0,
            tissue_stiffness_n_m: 300.0,
            sensor_noise_n: 0.02,
            world: WorldParams::default(),
            speed: 1.0,
        }
    }
}

/// The smallest acceleration (rad/s^2, or m/s^2 for a prismatic joint) a joint's effort limit
/// must give its simulated inertia; see [`SimParams::fitted_to`].
pub const MIN_JOINT_ACCELERATION: f64 = 30.0;

impl SimParams {
    /// These parameters for `robot`'s joints: a joint whose effort limit would accelerate its
    /// inertia by less than [`MIN_JOINT_ACCELERATION`] gets its inertia, stiffness, damping and
    /// friction scaled down together (the same 30 rad/s bandwidth and damping ratio), so it is
    /// a light joint with a small motor, not a heavy one that the motor cannot move.
    ///
    /// The default inertias are an arm's (0.6 kg m^2 at the shoulder, a few g m^2 at the
    /// instrument's wrist). A dVRK PSM's joints carry far less and their motors are small
    /// (3.3 N m yaw and pitch, 0.2-0.33 N m at the instrument, 9.9 N on the insertion): with the
    /// default inertias its roll could accelerate at 0.8 rad/s^2 and every planned motion would
    /// lag. Every `panda` and `panda-wrist` joint already gives 97 rad/s^2 or more and keeps
    /// these numbers; of `ur3-wrist`'s only the instrument roll (0.39 N m on 0.05 kg m^2, the
    /// slot of a Panda's seventh joint: 7.8 rad/s^2) is lightened.
    pub fn fitted_to(&self, robot: &Robot) -> SimParams {
        let mut p = self.clone();
        for (i, l) in robot.limits().iter().enumerate().take(MAX_DOF) {
            let k = (l.effort / (MIN_JOINT_ACCELERATION * p.inertia[i])).min(1.0);
            if k.is_finite() && k > 0.0 {
                p.inertia[i] *= k;
                p.stiffness[i] *= k;
                p.damping[i] *= k;
                p.friction[i] *= k;
            }
        }
        p
    }
}

#[derive(Debug)]
struct SimArm {
    world_from_base: Isometry3<f64>,
    filter: JointTargetFilter,
    impedance: JointImpedance,
    target: [f64; MAX_DOF],
    jaw_target: f64,
    tau_ext: [f64; MAX_DOF],
    ddq: [f64; MAX_DOF],
    state: ArmState,
    ws: Workspace,
}

/// The simulated dual-arm cell.
#[derive(Debug)]
pub struct SimCell {
    robot: Arc<Robot>,
    params: SimParams,
    arms: [SimArm; ARMS],
    coupling: InstrumentCoupling,
    brakes: bool,
    tau_jd: [f64; MAX_DOF],
    noise: u64,
    dof: usize,
    world: World,
    clock: Clock,
}

impl SimCell {
    /// A cell laid out as `plan.cell` says, both arms at the robot's home, jaws closed.
    ///
    /// # Errors
    /// Unknown robot, too many joints, or bad gains ([`BackendError`]).
    pub fn new(plan: &Plan, params: SimParams) -> Result<Self, BackendError> {
        let robot = Arc::new(Robot::builtin(&plan.cell.robot)?);
        let dof = robot.dof();
        if dof > MAX_DOF {
            return Err(BackendError::TooManyJoints { dof, max: MAX_DOF });
        }
        let params = params.fitted_to(&robot);
        let home = robot.home().to_vec();
        let tau_max: Vec<f64> = robot.limits().iter().map(|l| l.effort).collect();
        let make = |arm: Arm| -> Result<SimArm, BackendError> {
            let mut target = [0.0; MAX_DOF];
            target[..dof].copy_from_slice(&home);
            Ok(SimArm {
                world_from_base: plan.cell.base(arm).to_isometry(),
                filter: JointTargetFilter::new(&home, params.filter_alpha)?,
                impedance: JointImpedance::new(
                    &params.stiffness[..dof],
                    &params.damping[..dof],
                    &tau_max,
                )?,
                target,
                jaw_target: 0.0,
                tau_ext: [0.0; MAX_DOF],
                ddq: [0.0; MAX_DOF],
                state: ArmState::new(dof, &home),
                ws: robot.workspace(),
            })
        };
        let arms = [make(Arm::Primary)?, make(Arm::Secondary)?];
        let world = World::new(plan, params.world, &[0.0; ARMS]);
        let clock = Clock::new(params.speed);
        let mut cell = Self {
            robot,
            params,
            arms,
            coupling: InstrumentCoupling::default(),
            brakes: false,
            tau_jd: [0.0; MAX_DOF],
            noise: 0x9E37_79B9_7F4A_7C15,
            dof,
            world,
            clock,
        };
        cell.read()?;
        Ok(cell)
    }

    /// The world after one period: the tips by forward kinematics, then [`World::update`].
    fn update_world(&mut self) -> Result<(), BackendError> {
        let n = self.dof;
        let mut tips = [Isometry3::identity(); ARMS];
        let mut jaw = [0.0; ARMS];
        for (k, a) in self.arms.iter_mut().enumerate() {
            let base_from_tip = self.robot.forward(&a.state.q[..n], &mut a.ws)?;
            tips[k] = a.world_from_base * suture_planner::to_isometry(base_from_tip);
            jaw[k] = a.state.jaw;
        }
        self.world.update(&tips, &jaw);
        Ok(())
    }

    /// A small deterministic noise sample in [-1, 1] (xorshift64*).
    fn noise(&mut self) -> f64 {
        let mut x = self.noise;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.noise = x;
        let v = x.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11;
        (v as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
}

impl RobotBackend for SimCell {
    fn name(&self) -> &'static str {
        "sim"
    }

    fn robot(&self) -> &Arc<Robot> {
        &self.robot
    }

    fn periods(&mut self) -> u64 {
        self.clock.periods()
    }

    fn speed(&self) -> f64 {
        self.clock.speed()
    }

    fn state(&self, arm: usize) -> &ArmState {
        &self.arms[arm.min(ARMS - 1)].state
    }

    fn set_target(&mut self, arm: usize, q: &[f64], jaw: f64) -> Result<(), BackendError> {
        let a = self.arms.get_mut(arm).ok_or(BackendError::NoSuchArm(arm))?;
        self.robot.check_limits(q)?;
        if !(0.0..=1.0).contains(&jaw) {
            return Err(BackendError::Kinematics(
                suture_kinematics::Error::InvalidParameter {
                    what: "jaw",
                    value: jaw,
                    reason: "the jaw opening must be in [0, 1] rad",
                },
            ));
        }
        a.target[..self.dof].copy_from_slice(q);
        a.jaw_target = jaw;
        Ok(())
    }

    fn hold(&mut self, arm: usize) {
        if let Some(a) = self.arms.get_mut(arm) {
            let n = a.state.dof;
            a.target[..n].copy_from_slice(&a.state.q[..n]);
            a.jaw_target = a.state.jaw;
        }
    }

    fn set_brakes(&mut self, on: bool) {
        self.brakes = on;
        let n = self.dof;
        for a in &mut self.arms {
            a.state.dq = [0.0; MAX_DOF];
            a.state.tau = [0.0; MAX_DOF];
            a.ddq = [0.0; MAX_DOF];
            a.target[..n].copy_from_slice(&a.state.q[..n]);
            a.jaw_target = a.state.jaw;
            a.state.q_filtered = a.state.q;
            // Cannot fail: q has the model's length and is finite.
            let _ = a.filter.reset(&a.state.q[..n]);
            a.impedance.reset();
        }
    }

    fn brakes(&self) -> bool {
        self.brakes
    }

    fn write(&mut self, dt_s: f64) -> Result<(), BackendError> {
        if self.brakes {
            return Ok(());
        }
        let n = self.dof;
        let limits = self.robot.limits();
        let p = &self.params;
        for a in &mut self.arms {
            let filtered = a.filter.update(&a.target[..n])?;
            a.state.q_filtered[..n].copy_from_slice(filtered);
            let mut tau = [0.0; MAX_DOF];
            a.impedance.update(
                &a.state.q_filtered[..n],
                &a.state.q[..n],
                &self.tau_jd[..n],
                dt_s,
                &mut tau[..n],
            )?;
            for i in 0..n {
                let s = &mut a.state;
                let ddq = (tau[i] + a.tau_ext[i] - p.friction[i] * s.dq[i]) / p.inertia[i];
                a.ddq[i] = ddq;
                s.dq[i] += ddq * dt_s;
                s.q[i] += s.dq[i] * dt_s;
                // Mechanical end stops (physics, not a command clamp).
                let l = &limits[i];
                if s.q[i] < l.lower {
                    s.q[i] = l.lower;
                    s.dq[i] = s.dq[i].max(0.0);
                } else if s.q[i] > l.upper {
                    s.q[i] = l.upper;
                    s.dq[i] = s.dq[i].min(0.0);
                }
            }
            a.state.tau = tau;
            let step = p.jaw_speed_rad_s * dt_s;
            let d = a.jaw_target - a.state.jaw;
            a.state.jaw += d.clamp(-step, step);
        }
        self.update_world()
    }

    fn scene(&self) -> Option<&dyn Scene> {
        Some(self)
    }

    fn scene_mut(&mut self) -> Option<&mut dyn Scene> {
        Some(self)
    }

    fn read(&mut self) -> Result<(), BackendError> {
        let n = self.dof;
        let wrist = self.robot.wrist_start();
        let mut noise = [0.0; 2 * 6];
        for v in &mut noise {
            *v = self.noise();
        }
        let p = &self.params;
        // The tissue surface has one source of truth, the world's (the plan's calibration,
        // updated with each scene).
        let surface_z_m = self.world.surface_z_m();
        for (k, a) in self.arms.iter_mut().enumerate() {
            let q = &a.state.q[..n];
            self.robot.jacobian(q, &mut a.ws)?;
            let base_from_tip = *a.ws.tip();
            let world_from_tip = a.world_from_base * suture_planner::to_isometry(&base_from_tip);
            a.state.tip = PoseXyzw::from_isometry(&world_from_tip);
            // The flange: frame of the last arm joint (before the instrument), when known.
            let flange = match wrist {
                Some(w) if w > 0 => a.ws.joint_frames()[w - 1],
                _ => base_from_tip,
            };
            a.state.flange = PoseXyzw::from_isometry(
                &(a.world_from_base * suture_planner::to_isometry(&flange)),
            );
            // Tissue contact: a spring pushing the tip up out of the surface.
            let z = world_from_tip.translation.vector.z;
            let pen = surface_z_m - z;
            let mut f_world = Vector6::zeros();
            if pen > 0.0 {
                f_world[2] = p.tissue_stiffness_n_m * pen;
            }
            // Into base axes, then tau_ext = J^T F.
            let r = a.world_from_base.rotation.inverse();
            let f_lin = r * Vector3::new(f_world[0], f_world[1], f_world[2]);
            let f_ang = r * Vector3::new(f_world[3], f_world[4], f_world[5]);
            let f_base = [f_lin.x, f_lin.y, f_lin.z, f_ang.x, f_ang.y, f_ang.z];
            let jac = a.ws.jacobian();
            let mut tau_res = [0.0; MAX_DOF];
            for i in 0..n {
                let col = &jac[i];
                a.tau_ext[i] = (0..6).map(|r| col[r] * f_base[r]).sum();
                // Residual with a 5 % inertia error: what a momentum observer would see.
                let s = &a.state;
                tau_res[i] = 1.05 * p.inertia[i] * a.ddq[i] + p.friction[i] * s.dq[i] - s.tau[i];
            }
            // F_est = (J J^T + l^2 I)^-1 J tau_res (base axes).
            let mut jjt = Matrix6::<f64>::identity() * 1e-6;
            let mut jt = Vector6::<f64>::zeros();
            for i in 0..n {
                let c = Vector6::from_row_slice(&jac[i]);
                jjt += c * c.transpose();
                jt += c * tau_res[i];
            }
            let est = jjt
                .cholesky()
                .map(|c| c.solve(&jt))
                .unwrap_or_else(Vector6::zeros);
            let wr = a.world_from_base.rotation;
            let el = wr * Vector3::new(est[0], est[1], est[2]);
            let ea = wr * Vector3::new(est[3], est[4], est[5]);
            a.state.wrench_estimated = [el.x, el.y, el.z, ea.x, ea.y, ea.z];
            for r in 0..6 {
                a.state.wrench_sensor[r] = f_world[r] + p.sensor_noise_n * noise[k * 6 + r];
            }
            if let Some(w) = wrist
                && w + 3 <= n
            {
                a.state.tool_motors = self.coupling.motors(&[q[w], q[w + 1], q[w + 2]]);
            }
        }
        Ok(())
    }
}

impl Scene for SimCell {
    fn world(&self) -> &WorldState {
        self.world.state()
    }

    fn load_needle(&mut self, layout: &SceneLayout) {
        self.world.set_scene(layout);
        self.world.load_needle();
    }

    fn image_tip(&mut self) -> TipImage {
        self.world.image_tip()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[allow(clippy::needless_range_loop)]
    fn a_step_target_is_reached_and_held_and_out_of_limit_targets_are_refused() {
        let plan = Plan::default_plan();
        let mut sim = SimCell::new(&plan, SimParams::default()).unwrap();
        let mut q = sim.state(0).q().to_vec();
        q[0] += 0.2;
        q[8] -= 0.3;
        sim.set_target(0, &q, 0.5).unwrap();
        for _ in 0..2000 {
            sim.write(1e-3).unwrap();
        }
        sim.read().unwrap();
        let s = *sim.state(0);
        for i in 0..s.dof {
            assert!(
                (s.q[i] - q[i]).abs() < 1e-3,
                "joint {i}: {} vs {}",
                s.q[i],
                q[i]
            );
            assert!(s.dq[i].abs() < 1e-2);
        }
        assert!((s.jaw - 0.5).abs() < 1e-9);
        // The secondary did not move.
        let home = sim.robot().home().to_vec();
        assert_eq!(sim.state(1).q(), &home[..]);
        // Out of limits: refused, the target stays.
        let mut bad = q.clone();
        bad[3] = 0.5;
        assert!(sim.set_target(0, &bad, 0.0).is_err());
        // The wrist motors follow (8).
        let m = InstrumentCoupling::default().motors(&[q[7], q[8], q[9]]);
        for (a, b) in s.tool_motors.iter().zip(&m) {
            assert!((a - b).abs() < 1e-12, "{:?} vs {m:?}", s.tool_motors);
        }
    }

    /// A PSM cell's joints follow a step on every joint (the roll by 0.5 rad, the insertion by
    /// 2 cm) within 0.3 s: with the arm's default inertias its 0.33 N m roll motor would
    /// accelerate at 0.8 rad/s^2 and cover 0.04 rad in that time. The redundant arms' parameters
    /// are not changed by the fit.
    #[test]
    fn a_psm_follows_a_step_on_every_joint_with_its_small_motors() {
        let plan = Plan::default_plan_for("dvrk-psm");
        let mut sim = SimCell::new(&plan, SimParams::default()).unwrap();
        let mut q = sim.state(0).q().to_vec();
        let step = [0.2, -0.2, 0.02, 0.5, 0.3, -0.3];
        for (qi, d) in q.iter_mut().zip(step) {
            *qi += d;
        }
        sim.set_target(0, &q, 0.0).unwrap();
        for _ in 0..300 {
            sim.write(1e-3).unwrap();
        }
        sim.read().unwrap();
        let s = *sim.state(0);
        for (i, (d, qi)) in step.iter().zip(&q).enumerate() {
            assert!(
                (s.q[i] - qi).abs() < 0.05 * d.abs(),
                "joint {i}: {} vs {qi}",
                s.q[i]
            );
        }
        for name in ["panda", "panda-wrist"] {
            let robot = Robot::builtin(name).unwrap();
            assert_eq!(SimParams::default().fitted_to(&robot), SimParams::default());
        }
    }

    #[test]
    fn brakes_freeze_the_arm() {
        let plan = Plan::default_plan();
        let mut sim = SimCell::new(&plan, SimParams::default()).unwrap();
        let mut q = sim.state(1).q().to_vec();
        q[1] += 0.3;
        sim.set_target(1, &q, 0.0).unwrap();
        for _ in 0..50 {
            sim.write(1e-3).unwrap();
        }
        assert!(sim.state(1).dq[1].abs() > 0.01);
        sim.set_brakes(true);
        let frozen = sim.state(1).q;
        for _ in 0..500 {
            sim.write(1e-3).unwrap();
        }
        assert_eq!(sim.state(1).q, frozen);
    }
}
