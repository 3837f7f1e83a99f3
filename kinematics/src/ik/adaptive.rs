//! Adaptive IK (thesis 4.2): three 6-joint active sets chosen by the user's speed
//! (Algorithm 1) and verified against singularity (Algorithm 2).

use crate::error::{Error, Result};
use crate::linalg::Rows;
use crate::manipulability::{ActiveSet, mu_of};
use crate::robot::Robot;
use crate::transform::Transform;
use crate::workspace::Workspace;

use super::velocity::{StepReport, VelocityIk};

/// The three kinematic configurations of 4.2.2, from the one with the largest end-effector
/// speed to the finest.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Speed {
    /// Largest tip speed per joint speed (thesis "fastest", Config 0).
    Fast,
    /// Config 1.
    Medium,
    /// Finest motion (Config 2).
    Slow,
}

impl Speed {
    /// `fast`, `medium` or `slow`.
    pub fn as_str(&self) -> &'static str {
        match self {
            Speed::Fast => "fast",
            Speed::Medium => "medium",
            Speed::Slow => "slow",
        }
    }
    fn index(self) -> usize {
        match self {
            Speed::Fast => 0,
            Speed::Medium => 1,
            Speed::Slow => 2,
        }
    }
}

/// Thresholds of Algorithm 1 (absolute values; m/s and rad/s). The thesis gives no numbers;
/// the defaults reproduce its ramp experiment (fast above 0.1 m/s, medium above 0.05 m/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecisionThresholds {
    /// Below this average linear speed the angular input decides (`K_lower`).
    pub k_lower: f64,
    /// Above this average angular speed the angular input decides (`K_upper`).
    pub k_upper: f64,
    /// Dominant linear speed above which the fast set is used (`nu_config1`).
    pub nu_config1: f64,
    /// ... above which the medium set is used (`nu_config2`).
    pub nu_config2: f64,
    /// Dominant angular speed above which the fast set is used (`omega_config1`).
    pub omega_config1: f64,
    /// ... above which the medium set is used (`omega_config2`).
    pub omega_config2: f64,
}

impl Default for DecisionThresholds {
    fn default() -> Self {
        Self {
            k_lower: 0.001,
            k_upper: 0.5,
            nu_config1: 0.1,
            nu_config2: 0.05,
            omega_config1: 0.6,
            omega_config2: 0.3,
        }
    }
}

/// Algorithm 1 (kinematics decision maker). Averages and dominant axes use absolute values
/// (SPEC 4), so a motion in -x counts like one in +x.
pub fn decide(t: &DecisionThresholds, twist: &[f64; 6]) -> Speed {
    let v = [twist[0].abs(), twist[1].abs(), twist[2].abs()];
    let w = [twist[3].abs(), twist[4].abs(), twist[5].abs()];
    let v_avg = (v[0] + v[1] + v[2]) / 3.0;
    let w_avg = (w[0] + w[1] + w[2]) / 3.0;
    let pos_decision = !(v_avg < t.k_lower || w_avg > t.k_upper);
    let (dominant, c1, c2) = if pos_decision {
        (v[0].max(v[1]).max(v[2]), t.nu_config1, t.nu_config2)
    } else {
        (w[0].max(w[1]).max(w[2]), t.omega_config1, t.omega_config2)
    };
    if dominant > c1 {
        Speed::Fast
    } else if dominant > c2 {
        Speed::Medium
    } else {
        Speed::Slow
    }
}

/// Adaptive IK: Algorithm 1 picks a set from the input speed, Algorithm 2 moves to a faster set
/// while the chosen one would be singular at the goal (mu < `mu_min`, thesis 0.015), and refuses
/// the motion when even the fastest is. The step itself is [`VelocityIk::step_active`] (or
/// [`VelocityIk::step_wrist`] in wrist mode) on the chosen set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdaptiveIk {
    /// Active sets `[fast, medium, slow]`.
    pub sets: [ActiveSet; 3],
    /// Algorithm 1's thresholds.
    pub thresholds: DecisionThresholds,
    /// Algorithm 2's singularity threshold (0.015).
    pub mu_min: f64,
    /// The velocity solver used on the chosen set (its nullspace gain should be 0: a 6-joint
    /// set has no nullspace).
    pub ik: VelocityIk,
}

/// What an adaptive step chose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdaptiveReport {
    /// Algorithm 1's choice.
    pub decided: Speed,
    /// The set used after Algorithm 2.
    pub used: Speed,
    /// Manipulability of the used set at the goal.
    pub goal_manipulability: f64,
    /// The step.
    pub step: StepReport,
}

impl AdaptiveIk {
    /// Default sets for the built-in robots (found by [`super::ConfigSearch`] at the home pose:
    /// `suture kinematics choose-configs`), default thresholds, `mu_min = 0.015`.
    ///
    /// # Errors
    /// [`Error::InvalidActiveSet`] for a robot with fewer than 6 joints.
    pub fn for_robot(robot: &Robot) -> Result<Self> {
        let n = robot.dof();
        let sets: [&[usize]; 3] = match robot.name() {
            // `suture kinematics choose-configs` at each robot's home pose (mu 0.0956, 0.0612,
            // 0.0410 for ur3-wrist; 0.1108, 0.0578, 0.0314 for panda-wrist).
            "ur3-wrist" => [
                &[1, 3, 4, 5, 7, 8],
                &[0, 1, 2, 4, 5, 8],
                &[0, 2, 3, 4, 6, 8],
            ],
            "panda-wrist" => [
                &[0, 3, 4, 5, 8, 9],
                &[1, 2, 3, 4, 5, 6],
                &[0, 1, 2, 3, 4, 5],
            ],
            _ if n >= 6 => {
                // Base-side joints move the tip fastest, tip-side joints finest.
                let m = (n - 6) / 2;
                let fast: Vec<usize> = (0..6).collect();
                let medium: Vec<usize> = (m..m + 6).collect();
                let slow: Vec<usize> = (n - 6..n).collect();
                return Ok(Self::new([
                    ActiveSet::from_indices(&fast, n)?,
                    ActiveSet::from_indices(&medium, n)?,
                    ActiveSet::from_indices(&slow, n)?,
                ]));
            }
            _ => {
                return Err(Error::InvalidActiveSet {
                    reason: "adaptive IK needs at least 6 joints",
                });
            }
        };
        Ok(Self::new([
            ActiveSet::from_indices(sets[0], n)?,
            ActiveSet::from_indices(sets[1], n)?,
            ActiveSet::from_indices(sets[2], n)?,
        ]))
    }

    /// Adaptive IK with the given `[fast, medium, slow]` sets and default settings.
    pub fn new(sets: [ActiveSet; 3]) -> Self {
        Self {
            sets,
            thresholds: DecisionThresholds::default(),
            mu_min: 0.015,
            ik: VelocityIk::conventional(),
        }
    }

    /// One adaptive step. `wrist_mode` is the second pedal: orientation drives the instrument
    /// only (the arm joints of the chosen set solve translation).
    ///
    /// # Errors
    /// [`Error::Singular`] when every set is below `mu_min` at the goal (the motion is refused and
    /// `q` unchanged), and the errors of [`VelocityIk::step_active`].
    #[allow(clippy::too_many_arguments)]
    pub fn step(
        &self,
        robot: &Robot,
        ws: &mut Workspace,
        q: &mut [f64],
        twist: &[f64; 6],
        target: &Transform,
        dt_s: f64,
        wrist_mode: bool,
    ) -> Result<AdaptiveReport> {
        let decided = decide(&self.thresholds, twist);
        let mut case = decided;
        let mut best_mu: f64 = 0.0;
        let mut out = std::mem::take(&mut ws.q_c);
        let result = loop {
            let set = self.sets[case.index()];
            out.copy_from_slice(q);
            let step = if wrist_mode {
                self.ik
                    .step_wrist(robot, ws, &mut out, twist, target, dt_s, set)
            } else {
                self.ik
                    .step_active(robot, ws, &mut out, twist, target, dt_s, set)
            };
            // Algorithm 2, line 1: mu of this set at the goal configuration.
            let mu_goal = match step {
                Ok(_) => {
                    robot.fk_unchecked(&out, ws);
                    robot.jacobian_from_fk(ws);
                    mu_of(&ws.jacobian, set.0, Rows::ALL)
                }
                Err(Error::Singular { manipulability, .. }) => manipulability,
                Err(e) => break Err(e),
            };
            best_mu = best_mu.max(mu_goal);
            if mu_goal >= self.mu_min
                && let Ok(step) = step
            {
                q.copy_from_slice(&out);
                break Ok(AdaptiveReport {
                    decided,
                    used: case,
                    goal_manipulability: mu_goal,
                    step,
                });
            }
            case = match case {
                Speed::Slow => Speed::Medium,
                Speed::Medium => Speed::Fast,
                Speed::Fast => {
                    break Err(Error::Singular {
                        manipulability: best_mu,
                        threshold: self.mu_min,
                    });
                }
            };
        };
        ws.q_c = out;
        result
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn twist_v(vx: f64) -> [f64; 6] {
        [vx, 0.0, 0.0, 0.0, 0.0, 0.0]
    }

    #[test]
    fn algorithm_1_every_branch() {
        let t = DecisionThresholds::default();
        // Linear decision: lines 9-14.
        assert_eq!(decide(&t, &twist_v(0.15)), Speed::Fast);
        assert_eq!(decide(&t, &twist_v(-0.15)), Speed::Fast); // absolute values
        assert_eq!(decide(&t, &twist_v(0.07)), Speed::Medium);
        assert_eq!(decide(&t, &twist_v(0.02)), Speed::Slow);
        // Line 4, first condition: tiny linear input -> angular decision (lines 17-23).
        assert_eq!(decide(&t, &[0.0, 0.0, 0.0, 0.0, 0.0, 0.7]), Speed::Fast);
        assert_eq!(decide(&t, &[0.0, 0.0, 0.0, 0.4, 0.0, 0.0]), Speed::Medium);
        assert_eq!(decide(&t, &[0.0, 0.0, 0.0, 0.0, -0.1, 0.0]), Speed::Slow);
        // Line 4, second condition: large angular average overrides a linear motion.
        assert_eq!(
            decide(&t, &[0.2, 0.0, 0.0, 0.55, 0.55, 0.55]),
            Speed::Medium
        );
        // The linear average, not the dominant axis, gates line 4.
        assert_eq!(decide(&t, &[0.0025, 0.0, 0.0, 0.0, 0.0, 0.0]), Speed::Slow);
    }
}
