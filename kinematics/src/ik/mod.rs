//! Inverse kinematics: velocity-level solvers for teleoperation (conventional (16)-(19),
//! manipulability maximisation (27)-(28), adaptive 4.2 with Algorithms 1 and 2), position-level
//! `solve(target, seed)`, and the configuration search of 4.2.2.

mod adaptive;
mod configs;
mod position;
mod velocity;

pub use adaptive::{AdaptiveIk, AdaptiveReport, DecisionThresholds, Speed, decide};
pub use configs::{ConfigProposal, ConfigSearch, RankedSet};
pub use position::{IkSolution, PositionIk};
pub(crate) use velocity::pinv_transpose_apply;
pub use velocity::{StepReport, VelocityIk};
