//! The robot seam: what the control loop needs from a robot ([`RobotBackend`]: the arms) and
//! what only a simulated cell adds ([`Scene`]: the world, needle loading, tip imaging).
//!
//! The arms are what any real driver offers: per control period one write (the joint and jaw
//! targets of both arms, [`RobotBackend::set_target`] then [`RobotBackend::write`]) and per
//! real tick one read ([`RobotBackend::read`], after which [`RobotBackend::state`] is the
//! latest measurement). Brakes hold both arms. The backend owns its time ([`Clock`]): a real
//! robot runs one control period per real tick, a simulator may run several.

use std::sync::Arc;

use suture_kinematics::Robot;

use crate::scene::{SceneLayout, TipImage, WorldState};

/// The largest number of joints per arm the fixed-size buffers hold.
pub const MAX_DOF: usize = 10;
/// Arms in the cell: primary (0), secondary (1).
pub const ARMS: usize = 2;

/// Errors of a robot backend (hot path: no allocation when built).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum BackendError {
    /// The robot model has more joints than the fixed buffers hold.
    #[error("the robot has {dof} joints, at most {max} are supported")]
    TooManyJoints {
        /// Joints of the model.
        dof: usize,
        /// [`MAX_DOF`].
        max: usize,
    },
    /// An arm index other than 0 or 1.
    #[error("no arm {0}")]
    NoSuchArm(usize),
    /// A kinematics error (limits, lengths, non-finite values, bad gains).
    #[error(transparent)]
    Kinematics(#[from] suture_kinematics::Error),
    /// The connection to the robot is gone (a driver's transport closed, a process ended).
    #[error("{what}: the connection to the robot is lost")]
    Disconnected {
        /// What was lost (an arm's name, a topic).
        what: &'static str,
    },
    /// The robot reports a fault, or measures what it must not (a real arm: the driver's FAULT
    /// state with its reason, joints outside the model's limits, an arm disabled under a
    /// running motion). `what` is the whole sentence, built once outside the loop.
    #[error("the robot reports a fault: {what}")]
    Fault {
        /// What the robot reported.
        what: &'static str,
    },
    /// The robot did not answer in time (no measurement, no state change).
    #[error("{what}: no answer from the robot within {waited_ms} ms")]
    Timeout {
        /// What was awaited.
        what: &'static str,
        /// How long (ms).
        waited_ms: u64,
    },
}

impl BackendError {
    /// Whether the error is the link to the robot or the robot itself
    /// ([`BackendError::Disconnected`], [`BackendError::Timeout`], [`BackendError::Fault`])
    /// rather than a refused input: the loop cannot follow a trajectory on arms it cannot read,
    /// write or trust.
    pub fn is_link_fault(&self) -> bool {
        matches!(
            self,
            Self::Disconnected { .. } | Self::Timeout { .. } | Self::Fault { .. }
        )
    }

    /// What the loop reports when this error abandons a trajectory: the robot's own words for a
    /// link fault ([`FailReason::Robot`](crate::FailReason::Robot)), else
    /// [`FailReason::Backend`](crate::FailReason::Backend).
    pub fn fail_reason(&self) -> crate::FailReason {
        match *self {
            Self::Disconnected { what } | Self::Timeout { what, .. } | Self::Fault { what } => {
                crate::FailReason::Robot { fault: what }
            }
            _ => crate::FailReason::Backend,
        }
    }
}

/// A rigid pose for the wire: position (m) and unit quaternion `[x, y, z, w]`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PoseXyzw {
    /// Position (m).
    pub position_m: [f64; 3],
    /// Orientation as a unit quaternion `[x, y, z, w]`.
    pub quaternion_xyzw: [f64; 4],
}

impl PoseXyzw {
    /// The identity pose.
    pub const IDENTITY: PoseXyzw = PoseXyzw {
        position_m: [0.0; 3],
        quaternion_xyzw: [0.0, 0.0, 0.0, 1.0],
    };

    /// From an isometry.
    pub fn from_isometry(iso: &nalgebra::Isometry3<f64>) -> Self {
        let t = iso.translation.vector;
        let q = iso.rotation.coords;
        Self {
            position_m: [t.x, t.y, t.z],
            quaternion_xyzw: [q.x, q.y, q.z, q.w],
        }
    }
}

/// What one arm reports each tick (fixed-size, `Copy`; the first `dof` entries are valid).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmState {
    /// Joints in use.
    pub dof: usize,
    /// Joint angles (rad).
    pub q: [f64; MAX_DOF],
    /// Joint velocities (rad/s).
    pub dq: [f64; MAX_DOF],
    /// Measured joint torques, the impedance output (N m).
    pub tau: [f64; MAX_DOF],
    /// The joint target after the filter (2) (rad).
    pub q_filtered: [f64; MAX_DOF],
    /// Jaw opening (rad, 0 closed).
    pub jaw: f64,
    /// Instrument motor angles M1..M4 of (8) (rad).
    pub tool_motors: [f64; 4],
    /// `world_from_flange` (7-DOF arm end-effector).
    pub flange: PoseXyzw,
    /// `world_from_tip` (10-DOF end-effector).
    pub tip: PoseXyzw,
    /// Estimated external wrench at the tip, `[fx fy fz tx ty tz]`, world axes (N, N m).
    pub wrench_estimated: [f64; 6],
    /// F/T sensor reading, world axes (N, N m).
    pub wrench_sensor: [f64; 6],
}

impl ArmState {
    /// An arm at rest at `q` (the first `dof` entries; `dof <= MAX_DOF`): zero velocity,
    /// torque and wrenches, jaw closed, poses at the identity.
    pub fn new(dof: usize, q: &[f64]) -> Self {
        debug_assert!(dof <= MAX_DOF && q.len() >= dof);
        let mut s = Self {
            dof,
            q: [0.0; MAX_DOF],
            dq: [0.0; MAX_DOF],
            tau: [0.0; MAX_DOF],
            q_filtered: [0.0; MAX_DOF],
            jaw: 0.0,
            tool_motors: [0.0; 4],
            flange: PoseXyzw::IDENTITY,
            tip: PoseXyzw::IDENTITY,
            wrench_estimated: [0.0; 6],
            wrench_sensor: [0.0; 6],
        };
        s.q[..dof].copy_from_slice(&q[..dof]);
        s.q_filtered[..dof].copy_from_slice(&q[..dof]);
        s
    }

    /// The joint angles in use.
    pub fn q(&self) -> &[f64] {
        &self.q[..self.dof]
    }
}

/// The two arms of a cell as the control loop sees them. The loop owns the backend (one
/// thread); every method is called from inside a tick and must not allocate, block or lock.
///
/// Per real tick the loop asks for [`periods`](RobotBackend::periods) control periods; in each
/// it sets both arms' targets ([`set_target`](RobotBackend::set_target), or
/// [`hold`](RobotBackend::hold)) and calls [`write`](RobotBackend::write) once; after the last
/// period it calls [`read`](RobotBackend::read) once and reads [`state`](RobotBackend::state).
pub trait RobotBackend: Send + std::fmt::Debug {
    /// A short name (`"sim"`).
    fn name(&self) -> &'static str;
    /// The robot model of both arms.
    fn robot(&self) -> &Arc<Robot>;
    /// The control periods to run in this real tick: 1 for a robot in real time (the
    /// default); the simulator's [`Clock`] runs `speed` periods per tick on average.
    fn periods(&mut self) -> u64 {
        1
    }
    /// Control periods per real tick on average (1 in real time).
    fn speed(&self) -> f64 {
        1.0
    }
    /// The latest measured state of arm `arm` (0 primary, 1 secondary), as of the last
    /// [`read`](RobotBackend::read).
    fn state(&self, arm: usize) -> &ArmState;
    /// Sets the raw joint target and jaw target of an arm for the coming
    /// [`write`](RobotBackend::write). The caller has checked them (limits, velocity); the
    /// backend checks the position limits again.
    ///
    /// # Errors
    /// [`BackendError::Kinematics`] for an out-of-limit or non-finite target (nothing changes),
    /// [`BackendError::NoSuchArm`].
    fn set_target(&mut self, arm: usize, q: &[f64], jaw: f64) -> Result<(), BackendError>;
    /// Holds an arm where it is now (target = measured angles).
    fn hold(&mut self, arm: usize);
    /// Engages (true) or releases (false) the brakes of both arms. Engaging stops every joint
    /// at once; while engaged nothing moves.
    fn set_brakes(&mut self, on: bool);
    /// Whether the brakes are engaged.
    fn brakes(&self) -> bool;
    /// The write of one control period of `dt_s` seconds: the targets go to the arms (the
    /// simulator integrates the period).
    ///
    /// # Errors
    /// Kinematics input errors (a bug: the inputs are checked before);
    /// [`BackendError::Disconnected`] when the arms cannot be reached.
    fn write(&mut self, dt_s: f64) -> Result<(), BackendError>;
    /// The read of one real tick: refreshes [`state`](RobotBackend::state) (joints, poses,
    /// wrenches).
    ///
    /// # Errors
    /// Kinematics input errors; [`BackendError::Disconnected`] or [`BackendError::Timeout`]
    /// when no fresh measurement arrived.
    fn read(&mut self) -> Result<(), BackendError>;
    /// The cell's world, when the backend has one (the simulator); real arms have none.
    fn scene(&self) -> Option<&dyn Scene> {
        None
    }
    /// The cell's world, mutably (needle loading, imaging).
    fn scene_mut(&mut self) -> Option<&mut dyn Scene> {
        None
    }
}

/// The optional capability of a backend that knows the cell's world: the needle, tissue and
/// thread ([`WorldState`], whose [`WorldCheck`](crate::WorldCheck) the success checks read), an
/// assistant that loads a fresh needle, and imaging of the needle tip. Called from inside a
/// tick: no allocation, blocking or locks.
pub trait Scene: Send + std::fmt::Debug {
    /// The world now (fixed size, `Copy`).
    fn world(&self) -> &WorldState;
    /// Places a fresh needle and thread on the stand of `layout` (which becomes the scene).
    fn load_needle(&mut self, layout: &SceneLayout);
    /// Images the needle tip now.
    fn image_tip(&mut self) -> TipImage;
}

/// A backend's time: how many control periods of simulated time run per real tick. At speed
/// `X` each tick runs `X` periods on average (fractions accumulate), so a control law always
/// runs at its own rate in simulated time while a plan finishes `X` times faster.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clock {
    speed: f64,
    accumulator: f64,
}

impl Clock {
    /// One period per tick.
    pub const REAL_TIME: Clock = Clock {
        speed: 1.0,
        accumulator: 0.0,
    };

    /// `speed` periods per tick on average; a speed that is not finite and positive runs in
    /// real time.
    pub fn new(speed: f64) -> Self {
        let speed = if speed.is_finite() && speed > 0.0 {
            speed
        } else {
            1.0
        };
        Self {
            speed,
            accumulator: 0.0,
        }
    }

    /// Periods per tick on average.
    pub fn speed(&self) -> f64 {
        self.speed
    }

    /// The periods due in this tick.
    pub fn periods(&mut self) -> u64 {
        self.accumulator += self.speed;
        let steps = self.accumulator.floor();
        self.accumulator -= steps;
        steps as u64
    }
}

impl Default for Clock {
    fn default() -> Self {
        Self::REAL_TIME
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_clock_runs_its_speed_in_periods_on_average() {
        let mut c = Clock::new(2.5);
        let n: u64 = (0..100).map(|_| c.periods()).sum();
        assert_eq!(n, 250);
        let mut slow = Clock::new(0.25);
        let n: Vec<u64> = (0..8).map(|_| slow.periods()).collect();
        assert_eq!(n, [0, 0, 0, 1, 0, 0, 0, 1]);
        assert_eq!(Clock::new(f64::NAN), Clock::REAL_TIME);
        assert!(!BackendError::NoSuchArm(3).is_link_fault());
        assert!(
            BackendError::Timeout {
                what: "measured_js",
                waited_ms: 50
            }
            .is_link_fault()
        );
        let fault = BackendError::Fault {
            what: "primary arm /PSM1 reported FAULT",
        };
        assert!(fault.is_link_fault());
        assert_eq!(
            fault.fail_reason(),
            crate::FailReason::Robot {
                fault: "primary arm /PSM1 reported FAULT"
            }
        );
        assert_eq!(
            BackendError::NoSuchArm(2).fail_reason(),
            crate::FailReason::Backend
        );
    }
}
