//! Suture plans, the suturing task state machine and geometric motion plans.
//!
//! - [`Plan`]: the suture plan file (serde JSON, `"version": 1`): the dual-arm [`Cell`]
//!   layout, the flat [`Tissue`] pad and its image [`Calibration`] (image cm <-> world m), the
//!   [`Incision`], the semicircular [`Needle`], the [`Assignment`] of arms to roles and the
//!   [`Stitch`]es (insertion and exit points in image cm). [`Plan::default_plan`] gives 10
//!   equidistant stitches with mirrored exits; edits redistribute, move, add and remove.
//! - [`validate`]: per-stitch [`Diagnostic`]s with stable snake_case [`Code`]s: geometry
//!   ([`check_geometry`]), reachability of the key poses ([`check_reachability`]) and the
//!   rehearsal ([`rehearse`]: every primitive planned as a run at Go plans it, and checked), so
//!   a plan that validates is a plan whose every motion can be planned.
//! - [`CellClearance`]: the capsule model of both arms, the tissue pad and the table, with the
//!   clearance policy (10 mm between the arms except the instrument tips in the handover and
//!   knot, 5 mm to the pad and table) that validation, the control loop and teleoperation share.
//! - [`PlanDistribution`]: random plans drawn as a user makes them on the plan page (incision
//!   anywhere on the pad, any direction, 1-12 stitches, the page's bite range, the needle
//!   stand moved), for property tests, held-out evaluation plans and demonstrations.
//! - [`optimize`]: moves stitches along the incision and turns their bites within bounds to lower
//!   the arms' summed haptic cost `H` (after Thananjeyan et al., ISMR 2019), reporting
//!   before/after per stitch.
//! - [`Task`]: the pure, deterministic state machine of SPEC §6 (phases under CRTK meta-states);
//!   it never moves anything itself, it tells the control loop what to start ([`Command`]).
//! - [`MotionPlanner`]: geometric joint trajectories of both arms per primitive (approach,
//!   grasp, insert about the needle's centre after Jackson & Cavusoglu 2013, localise, pull out
//!   along the arc, handover, instrument-tie knot), time-parameterised inside the velocity
//!   limits; the fallback when no learned model is loaded.
//!
//! Frames: the world (cell) frame has z up; each arm's base pose is `world_from_base`; image
//! centimetres map to the tissue surface through [`Calibration`] (see the `plan` module docs on
//! [`Plan`]). Units: metres and radians in the world, centimetres in the image.
//!
//! Not here: I/O of any kind, clocks, threads, HTTP. The crate reads and writes plan JSON
//! strings; files are the caller's business.
//!
//! ```
//! use suture_planner::{check_geometry, Plan, PointKind};
//! let mut plan = Plan::default_plan();
//! assert_eq!(plan.stitches.len(), 10);
//! assert!(check_geometry(&plan).is_empty());
//! // Put stitch 3's exit on the insertion side: the diagnostic says which field and why.
//! plan.move_point(3, PointKind::Exit, [4.5, 4.8])?;
//! let d = &check_geometry(&plan)[0];
//! assert_eq!((d.stitch, d.field.as_str(), d.code.as_str()), (Some(3), "exit_cm", "same_side"));
//! # Ok::<(), suture_planner::Error>(())
//! ```
#![deny(missing_docs)]

mod clearance;
mod error;
mod frame;
mod geometry;
mod motion;
mod optimize;
mod plan;
mod reach;
mod rehearse;
mod sample;
mod task;
mod validate;

pub use clearance::{
    CellClearance, ClearancePolicy, Contact, OBSTACLE_PAD, OBSTACLE_TABLE, Violation,
};
pub use error::{Error, Result};
pub use frame::TaskFrame;
pub use geometry::{StitchGeometry, needle_from_grasp, to_isometry, to_transform};
pub use motion::{
    ArmsState, CONTACT_ANGULAR_SPEED_RAD_S, CONTACT_SPEED_M_S, MotionPlan, MotionPlanner,
    MotionSettings, Target,
};
pub use optimize::{OptimizeSettings, Optimized, StitchCost, optimize};
pub use plan::{
    Arm, Assignment, Calibration, Cell, DEFAULT_STITCHES, DEFAULT_SURFACE_Z_M, Grasp, Incision,
    Needle, PLAN_VERSION, Plan, PointKind, Pose, Stitch, Tissue, insertion_start_angle,
};
pub use reach::{
    CellKinematics, PLAN_LIMIT_MARGIN_RAD, PoseName, PoseReport, ReachSettings, Reachability,
    StitchReach, check_reachability,
};
pub use rehearse::{MotionCheck, Rehearsal, rehearse};
pub use sample::{PlanDistribution, SplitMix};
pub use task::{
    Activity, Command, Event, EventKind, LogEntry, MetaState, NeedleHolder, Phase, PrimitiveKind,
    Rejected, Status, Task, TaskState, Transition,
};
pub use validate::{
    Code, Diagnostic, MIN_SPACING_CM, Report, check_geometry, validate, validate_with,
    widest_bite_cm,
};
