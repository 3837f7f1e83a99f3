//! The crate's one error type.

use crate::plan::PointKind;

/// Everything that can go wrong in the planner (plan files, edits, kinematics underneath).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The text is not a suture plan (bad JSON or a missing/mistyped field).
    #[error("not a suture plan")]
    NotAPlan(#[from] serde_json::Error),
    /// The plan declares a format version this build does not read.
    #[error("unsupported plan version {found} (this build reads version {supported})")]
    UnsupportedVersion {
        /// Version found in the file.
        found: u32,
        /// Version this build reads and writes.
        supported: u32,
    },
    /// A stitch index outside the plan.
    #[error("stitch {index} does not exist (the plan has {count} stitches)")]
    NoSuchStitch {
        /// The index asked for.
        index: usize,
        /// The number of stitches in the plan.
        count: usize,
    },
    /// An edit argument is out of range or not finite.
    #[error("invalid {what}: {value}")]
    InvalidArgument {
        /// Which argument.
        what: &'static str,
        /// Its value.
        value: f64,
    },
    /// A point that must lie on the tissue does not.
    #[error("{kind} point ({x_cm}, {y_cm}) cm is off the tissue")]
    OffTissue {
        /// Insertion or exit.
        kind: PointKind,
        /// Image x (cm).
        x_cm: f64,
        /// Image y (cm).
        y_cm: f64,
    },
    /// The incision has zero length, so stitches cannot be placed along it.
    #[error("the incision has zero length")]
    DegenerateIncision,
    /// The plan's cell names a robot model the kinematics crate does not know, or another
    /// kinematics failure (IK not converging, joint limits) where it is not a per-stitch finding.
    #[error(transparent)]
    Kinematics(#[from] suture_kinematics::Error),
    /// Timing a contact motion ([`crate::MotionPlanner::limit_tip_speed`]) needs the tips'
    /// forward kinematics, and it failed at a sample.
    #[error("timing the insert: {source}")]
    ContactTiming {
        /// The motion's sample.
        sample: usize,
        /// The kinematics failure.
        #[source]
        source: Box<Error>,
    },
    /// A motion plan could not reach one of its waypoints.
    #[error("{primitive} for stitch {stitch}: waypoint {waypoint} of the {arm} arm is unreachable")]
    Unreachable {
        /// The primitive being planned.
        primitive: crate::task::PrimitiveKind,
        /// Stitch index.
        stitch: usize,
        /// Which arm.
        arm: crate::plan::Arm,
        /// Waypoint index within the primitive.
        waypoint: usize,
    },
}

/// `Result` with the planner's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
