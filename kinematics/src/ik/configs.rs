//! The configuration search of thesis 4.2.2: enumerate 6-of-n active joint sets, keep those
//! that follow random preset trajectories, rank them by manipulability, propose three.

use crate::error::{Error, Result};
use crate::linalg::Rows;
use crate::manipulability::{ActiveSet, mu_of};
use crate::robot::Robot;

use super::position::SplitMix;
use super::velocity::VelocityIk;

/// Settings of the search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConfigSearch {
    /// Random preset trajectories each set must follow.
    pub trajectories: usize,
    /// Steps per trajectory.
    pub steps: usize,
    /// Period (s).
    pub dt_s: f64,
    /// Largest linear speed of a preset trajectory (m/s).
    pub max_linear_speed: f64,
    /// Largest angular speed of a preset trajectory (rad/s).
    pub max_angular_speed: f64,
    /// A set passes when the tip stays within this of the trajectory (m).
    pub tracking_tolerance_m: f64,
    /// ... and mu of the set stays above this (Algorithm 2's 0.015).
    pub mu_min: f64,
    /// Seed of the trajectory generator.
    pub seed: u64,
}

impl Default for ConfigSearch {
    fn default() -> Self {
        Self {
            trajectories: 4,
            steps: 200,
            dt_s: 0.005,
            max_linear_speed: 0.05,
            max_angular_speed: 0.2,
            tracking_tolerance_m: 1e-3,
            mu_min: 0.015,
            seed: 42,
        }
    }
}

/// One tested set.
#[derive(Debug, Clone, PartialEq)]
pub struct RankedSet {
    /// The active joints.
    pub set: ActiveSet,
    /// Its manipulability at the start configuration.
    pub manipulability: f64,
    /// Whether it followed every preset trajectory.
    pub follows: bool,
    /// Worst tracking error over the trajectories (m).
    pub worst_error_m: f64,
}

/// The proposal: fast = largest mu among the sets that follow, slow = the smallest mu still
/// above `2 mu_min` (a margin, so that Algorithm 2 rarely has to leave the slow set as the arm
/// moves), medium = the one closest to their geometric mean.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigProposal {
    /// Largest end-effector speed.
    pub fast: RankedSet,
    /// In between.
    pub medium: RankedSet,
    /// Finest motion.
    pub slow: RankedSet,
    /// Every set tested, ranked by manipulability (descending).
    pub ranked: Vec<RankedSet>,
}

impl ConfigSearch {
    /// Runs the search from configuration `q0` (e.g. [`Robot::home`]).
    ///
    /// # Errors
    /// [`Error::InvalidActiveSet`] when the robot has fewer than 6 joints or fewer than three
    /// sets follow the trajectories; input errors for `q0`.
    pub fn run(&self, robot: &Robot, q0: &[f64]) -> Result<ConfigProposal> {
        let n = robot.dof();
        robot.check_limits(q0)?;
        if !(6..=20).contains(&n) {
            return Err(Error::InvalidActiveSet {
                reason: "the configuration search needs 6 to 20 joints",
            });
        }
        let mut ws = robot.workspace();
        // The same random preset trajectories (constant twists) for every set.
        let mut rng = SplitMix(self.seed);
        let twists: Vec<[f64; 6]> = (0..self.trajectories)
            .map(|_| {
                let mut t = [0.0; 6];
                for (k, x) in t.iter_mut().enumerate() {
                    let m = if k < 3 {
                        self.max_linear_speed
                    } else {
                        self.max_angular_speed
                    };
                    *x = (2.0 * rng.unit() - 1.0) * m;
                }
                t
            })
            .collect();
        let ik = VelocityIk::conventional();
        let mut ranked = Vec::new();
        let mut q = vec![0.0; n];
        for bits in 0u64..(1 << n) {
            if bits.count_ones() != 6 {
                continue;
            }
            let set = ActiveSet(bits);
            robot.jacobian(q0, &mut ws)?;
            let mu0 = mu_of(&ws.jacobian, bits, Rows::ALL);
            let mut follows = mu0 >= self.mu_min;
            let mut worst: f64 = 0.0;
            for twist in &twists {
                if !follows {
                    break;
                }
                q.copy_from_slice(q0);
                let mut target = *robot.forward(q0, &mut ws)?;
                for _ in 0..self.steps {
                    target = target.integrate_twist(twist, self.dt_s);
                    match ik.step_active(robot, &mut ws, &mut q, twist, &target, self.dt_s, set) {
                        Ok(r) if r.manipulability >= self.mu_min => {
                            worst = worst.max(r.position_error_m);
                        }
                        _ => {
                            follows = false;
                            break;
                        }
                    }
                }
                let tip = robot.forward(&q, &mut ws)?;
                let e = crate::transform::pose_error(&target, tip);
                worst = worst.max((e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt());
                if worst > self.tracking_tolerance_m {
                    follows = false;
                }
            }
            ranked.push(RankedSet {
                set,
                manipulability: mu0,
                follows,
                worst_error_m: worst,
            });
        }
        ranked.sort_by(|a, b| b.manipulability.total_cmp(&a.manipulability));
        let good: Vec<&RankedSet> = ranked
            .iter()
            .filter(|r| r.follows && r.manipulability >= 2.0 * self.mu_min)
            .collect();
        if good.len() < 3 {
            return Err(Error::InvalidActiveSet {
                reason: "fewer than three 6-joint sets follow the preset trajectories",
            });
        }
        let fast = good[0].clone();
        let slow = good[good.len() - 1].clone();
        let mean = (fast.manipulability * slow.manipulability).sqrt();
        let medium = good[1..good.len() - 1]
            .iter()
            .min_by(|a, b| {
                (a.manipulability.ln() - mean.ln())
                    .abs()
                    .total_cmp(&(b.manipulability.ln() - mean.ln()).abs())
            })
            .map(|r| (*r).clone())
            .unwrap_or_else(|| good[1].clone());
        Ok(ConfigProposal {
            fast,
            medium,
            slow,
            ranked,
        })
    }
}
