//! Kinematics of redundant surgical arms: a Franka Panda carrying a 3-DOF wristed instrument
//! (10 DOF), a UR3 with the same instrument (9 DOF), the da Vinci Research Kit's PSM (6 DOF, a
//! prismatic insertion), or any serial chain of revolute and prismatic joints from URDF.
//!
//! What it does: forward kinematics (11)-(13), the geometric Jacobian, its analytic Hessian,
//! manipulability (20)/(29) of the chain or of an active-joint subset and its gradient (31),
//! velocity-level IK (16)-(19) with damped least squares and FK error correction,
//! manipulability maximisation (27)-(28) (also passive), adaptive IK (4.2, Algorithms 1 and 2,
//! wrist mode), the configuration search of 4.2.2, position-level IK with restarts, haptic
//! costs and force cues (21)-(24), instrument decoupling (8) and the control laws (1)-(7).
//! Collision geometry for a two-arm cell: capsules on the links, the minimum signed distance
//! between the arms and to obstacles (table, tissue box) with its joint gradient
//! ([`CellCollision::clearance`], allocation-free).
//! Equation numbers are the thesis's (`../shared/seed/thesis.txt`).
//!
//! What it deliberately is not: it does no I/O (a URDF is parsed from a string the caller
//! read), knows no time source, and never allocates after [`Robot::workspace`]: every
//! algorithm reads its inputs, writes into the [`Workspace`] or a caller's buffer, and
//! validates before computing. Joint limits are checked, never silently clamped (position IK
//! searches inside the limits, which is different).
//!
//! Conventions: metres, radians, seconds; Jacobian rows `[vx vy vz wx wy wz]`, the linear
//! velocity of the tip origin and the angular velocity, both in base axes. A joint vector holds
//! each joint in its own unit ([`JointKind`]): rad for revolute joints, m for prismatic ones, and
//! so do limits, speeds and gains per joint (a prismatic column of the Jacobian is `[axis; 0]`).
//!
//! Deviations from the thesis (SPEC 4), each documented where it is implemented:
//! (22) uses `J J^T`; (31) is `mu tr((J J^T)^-1 J H_i^T)` (the missing 1/2 cancels); the
//! haptic betas are negative, (26) uses `beta_s` and the chain-rule factor `mu`; (24) carries a
//! minus sign so the cue points to lower cost and (25)'s `Delta H` is dropped; in (2) the filtered
//! quantity is the joint angle; pose errors are SE(3) (axis-angle), not Euler differences.
//!
//! ```
//! use suture_kinematics::{Robot, PositionIk};
//!
//! let robot = Robot::builtin("panda-wrist")?;
//! let mut ws = robot.workspace();
//! let q = robot.home().to_vec();
//! let tip = *robot.forward(&q, &mut ws)?;
//! let mu = robot.manipulability(&q, &mut ws)?;
//! assert!(mu > 0.0);
//!
//! let mut solution = vec![0.0; robot.dof()];
//! let ik = PositionIk::default();
//! let report = ik.solve(&robot, &mut ws, &tip, &q, &mut solution)?;
//! assert!(report.position_error_m < 1e-6);
//! robot.check_limits(&solution)?;
//! # Ok::<(), suture_kinematics::Error>(())
//! ```
#![deny(missing_docs)]

mod chain;
mod collision;
mod control;
mod cost;
mod error;
mod experiment;
mod ik;
mod instrument;
mod linalg;
mod manipulability;
mod robot;
mod transform;
mod workspace;

pub use collision::{
    Arm, ArmBodies, Attachment, Body, BodyKind, Capsule, CellCollision, Clearance, Closest,
    CollisionWorkspace, Counterpart, DEFAULT_LINK_RADIUS_M, JAW_RADIUS_M, MAX_BODIES, MAX_JOINTS,
    MAX_OBSTACLES, Obstacle, Proximity, SHAFT_RADIUS_M, SegmentClosest, Separation, WRIST_RADIUS_M,
    capsule_distance, distance_between_segments,
};
pub use control::{BackwardDifference, JointImpedance, JointTargetFilter, VelocityFilter};
pub use cost::{CostTerms, ForceCue, HapticCost};
pub use error::{Error, Result};
pub use experiment::{PegAndRing, PegAndRingReport};
pub use ik::{
    AdaptiveIk, AdaptiveReport, ConfigProposal, ConfigSearch, DecisionThresholds, IkSolution,
    PositionIk, RankedSet, Speed, StepReport, VelocityIk, decide,
};
pub use instrument::InstrumentCoupling;
pub use manipulability::ActiveSet;
pub use robot::{BUILTIN_ROBOTS, JointKind, JointLimits, PRISMATIC_M_PER_RAD, Robot};
pub use transform::{Transform, exp_so3, log_so3, pose_error, rot_x, rot_y, rot_z};
pub use workspace::Workspace;
