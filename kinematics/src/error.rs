//! The crate's one error type. Variants on hot paths carry only `&'static str`, indices and
//! numbers, so building an error never allocates (the control loop may hit them every tick).

/// Everything that can go wrong in kinematics.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A slice had the wrong number of elements (e.g. a joint vector for another robot).
    #[error("{what} has {actual} values, expected {expected}")]
    WrongLength {
        /// What was passed.
        what: &'static str,
        /// The length the robot needs.
        expected: usize,
        /// The length that came.
        actual: usize,
    },
    /// A NaN or infinite value where a number was required.
    #[error("{what}[{index}] is not a finite number")]
    NotFinite {
        /// What was passed.
        what: &'static str,
        /// Index of the first bad element.
        index: usize,
    },
    /// A joint value outside its position limits. Nothing clamps it: the caller decides.
    #[error("joint {joint} = {value} rad is outside its limits [{lower}, {upper}]")]
    JointLimit {
        /// Joint index (0-based).
        joint: usize,
        /// The offending value (rad).
        value: f64,
        /// Lower limit (rad).
        lower: f64,
        /// Upper limit (rad).
        upper: f64,
    },
    /// A joint velocity above its limit.
    #[error("joint {joint} velocity {value} rad/s exceeds its limit {limit} rad/s")]
    VelocityLimit {
        /// Joint index (0-based).
        joint: usize,
        /// The offending velocity (rad/s).
        value: f64,
        /// The limit (rad/s).
        limit: f64,
    },
    /// Position IK did not reach the tolerances; the best configuration found is in the output.
    #[error(
        "IK did not converge after {iterations} iterations (position error {position_error_m} m, orientation error {orientation_error_rad} rad)"
    )]
    IkNotConverged {
        /// Iterations spent over all restarts.
        iterations: usize,
        /// Remaining position error of the best configuration (m).
        position_error_m: f64,
        /// Remaining orientation error of the best configuration (rad).
        orientation_error_rad: f64,
    },
    /// The motion would pass through (or end at) a singular configuration for every allowed
    /// joint set (Algorithm 2's "prevent the user to make that motion").
    #[error(
        "motion refused: manipulability {manipulability} is below {threshold} for every active joint set"
    )]
    Singular {
        /// Best manipulability that was found.
        manipulability: f64,
        /// The threshold (0.015 in the thesis).
        threshold: f64,
    },
    /// A workspace was used with a robot it was not created for.
    #[error("workspace belongs to another robot model")]
    WorkspaceMismatch,
    /// An active joint set names a joint the robot does not have, or is empty.
    #[error("invalid active joint set: {reason}")]
    InvalidActiveSet {
        /// Why.
        reason: &'static str,
    },
    /// A parameter is out of its allowed range (e.g. a negative gain).
    #[error("invalid parameter {what} = {value}: {reason}")]
    InvalidParameter {
        /// Which parameter.
        what: &'static str,
        /// The value given.
        value: f64,
        /// What it should be.
        reason: &'static str,
    },
    /// An index (of a body, an obstacle, a joint) beyond what exists.
    #[error("{what} index {index} is out of range (there are {len})")]
    IndexOutOfRange {
        /// What was indexed.
        what: &'static str,
        /// The index given.
        index: usize,
        /// How many there are.
        len: usize,
    },
    /// A fixed-capacity list is full (e.g. the obstacles of a collision cell).
    #[error("too many {what}: at most {capacity}")]
    CapacityExceeded {
        /// What overflowed.
        what: &'static str,
        /// The capacity.
        capacity: usize,
    },
    /// The robot has no instrument wrist, so wrist mode is unavailable.
    #[error("robot has no instrument wrist (joints named instrument_roll/pitch/yaw)")]
    NoWrist,
    /// No built-in robot has this name.
    #[error(
        "unknown robot {name:?} (built-ins: panda, panda-wrist, ur3-wrist, dvrk-psm; or pass a URDF path)"
    )]
    UnknownRobot {
        /// The name asked for.
        name: String,
    },
    /// The URDF could not be parsed or does not describe a usable chain.
    #[error("URDF: {reason}")]
    Urdf {
        /// Why.
        reason: String,
    },
}

/// Result with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

/// Checks a slice's length and that every value is finite.
pub(crate) fn check_vector(what: &'static str, v: &[f64], expected: usize) -> Result<()> {
    if v.len() != expected {
        return Err(Error::WrongLength {
            what,
            expected,
            actual: v.len(),
        });
    }
    check_finite(what, v)
}

/// Checks that every value is finite.
pub(crate) fn check_finite(what: &'static str, v: &[f64]) -> Result<()> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(Error::NotFinite { what, index }),
        None => Ok(()),
    }
}
