//! Position-level IK `solve(target, seed)`: damped Gauss-Newton (Levenberg-Marquardt with the
//! error-dependent damping of Sugihara 2011) inside the joint limits, with random restarts.

use crate::error::{Error, Result, check_vector};
use crate::linalg::{Cholesky, Rows, gram};
use crate::robot::Robot;
use crate::transform::{Transform, pose_error};
use crate::workspace::Workspace;

/// Settings of the position-level solver. Each attempt iterates
/// `dq = J^T (J J^T + lambda I)^-1 e` with `e` the SE(3) error (position, axis-angle),
/// `lambda = |e|^2 / 2 + lambda_bias` (Sugihara), and projects `q` back inside the position
/// limits after each step (the solution is guaranteed inside the limits, never outside). An
/// attempt that stalls restarts from a uniformly random configuration inside the limits (each
/// joint uniform over its own range: angles in rad, prismatic joints in m; nothing wraps).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionIk {
    /// Iterations per attempt.
    pub max_iterations: usize,
    /// Attempts after the first (from random configurations).
    pub restarts: usize,
    /// Converged when the position error is below this (m).
    pub position_tolerance_m: f64,
    /// ... and the orientation error below this (rad).
    pub orientation_tolerance_rad: f64,
    /// Constant part of the damping.
    pub lambda_bias: f64,
    /// Seed of the restart sampler (deterministic).
    pub seed: u64,
    /// The search stays this far inside every joint's limits (rad; a prismatic joint's margin
    /// is this times [`crate::PRISMATIC_M_PER_RAD`]: 0.03 keeps a PSM's insertion 3 mm off its
    /// ends; 0 searches up to them).
    /// A planner that leaves a margin keeps its plans learnable: a model fitted to joints that
    /// sit exactly on a limit overshoots it half of the time.
    pub limit_margin_rad: f64,
}

impl Default for PositionIk {
    fn default() -> Self {
        Self {
            max_iterations: 60,
            restarts: 60,
            position_tolerance_m: 1e-6,
            orientation_tolerance_rad: 1e-5,
            lambda_bias: 1e-9,
            seed: 0x5eed_5eed,
            limit_margin_rad: 0.0,
        }
    }
}

/// A converged position-IK result (the joint angles are in the caller's output buffer).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolution {
    /// Iterations over all attempts.
    pub iterations: usize,
    /// Final position error (m).
    pub position_error_m: f64,
    /// Final orientation error (rad).
    pub orientation_error_rad: f64,
}

/// splitmix64: a tiny deterministic generator, so restarts never allocate or read a clock.
#[derive(Debug, Clone, Copy)]
pub(crate) struct SplitMix(pub u64);

impl SplitMix {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

impl PositionIk {
    /// Finds joint angles whose tip pose is `target`, starting from `seed` (clamped into the
    /// limits), into `q_out`.
    ///
    /// # Errors
    /// [`Error::WrongLength`]/[`Error::NotFinite`] for bad inputs; [`Error::IkNotConverged`]
    /// when no attempt reached the tolerances, with the best configuration left in `q_out`
    /// (inside the limits).
    pub fn solve(
        &self,
        robot: &Robot,
        ws: &mut Workspace,
        target: &Transform,
        seed: &[f64],
        q_out: &mut [f64],
    ) -> Result<IkSolution> {
        robot.check_ws(seed, ws)?;
        check_vector("q_out", q_out, robot.dof())?;
        target.check_finite("target")?;
        let n = robot.dof();
        let limits = robot.limits();
        let mut rng = SplitMix(self.seed);
        let mut q = std::mem::take(&mut ws.q_c);
        let mut best = std::mem::take(&mut ws.q_best);
        let mut best_err = (f64::INFINITY, f64::INFINITY);
        let mut iterations = 0;
        let mut found = false;
        // The searched box: the limits shrunk by the margin (not below a zero-width box).
        let kinds = robot.joint_kinds();
        let lo = |i: usize| {
            let l = &limits[i];
            (l.lower + self.limit_margin_rad * kinds[i].per_rad()).min(l.mid())
        };
        let hi = |i: usize| {
            let l = &limits[i];
            (l.upper - self.limit_margin_rad * kinds[i].per_rad()).max(l.mid())
        };
        for attempt in 0..=self.restarts {
            if attempt == 0 {
                for i in 0..n {
                    q[i] = seed[i].clamp(lo(i), hi(i));
                }
            } else {
                for (i, qi) in q.iter_mut().enumerate() {
                    *qi = lo(i) + rng.unit() * (hi(i) - lo(i));
                }
            }
            let mut prev = f64::INFINITY;
            let mut stall = 0;
            for _ in 0..self.max_iterations {
                iterations += 1;
                robot.fk_unchecked(&q, ws);
                let e = pose_error(target, &ws.tip);
                let ep = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
                let er = (e[3] * e[3] + e[4] * e[4] + e[5] * e[5]).sqrt();
                if ep + er < best_err.0 + best_err.1 {
                    best_err = (ep, er);
                    best.copy_from_slice(&q);
                }
                if ep < self.position_tolerance_m && er < self.orientation_tolerance_rad {
                    best_err = (ep, er);
                    best.copy_from_slice(&q);
                    found = true;
                    break;
                }
                let cost = ep * ep + er * er;
                // Stalled: no 1 % improvement for 5 iterations (stuck at a limit or a local
                // minimum) -> restart.
                if cost > 0.99 * prev {
                    stall += 1;
                    if stall >= 5 {
                        break;
                    }
                } else {
                    stall = 0;
                }
                prev = prev.min(cost);
                robot.jacobian_from_fk(ws);
                let lambda = 0.5 * cost + self.lambda_bias;
                let all = (1u64 << n) - 1;
                let Some(ch) = Cholesky::factor(&gram(&ws.jacobian, all, Rows::ALL, lambda), 6)
                else {
                    break;
                };
                let mut y = e;
                ch.solve(&mut y);
                for (i, qi) in q.iter_mut().enumerate() {
                    let c = &ws.jacobian[i];
                    let dq: f64 = (0..6).map(|r| c[r] * y[r]).sum();
                    *qi = (*qi + dq).clamp(lo(i), hi(i));
                }
            }
            if found {
                break;
            }
        }
        q_out.copy_from_slice(&best);
        ws.q_c = q;
        ws.q_best = best;
        if found {
            Ok(IkSolution {
                iterations,
                position_error_m: best_err.0,
                orientation_error_rad: best_err.1,
            })
        } else {
            Err(Error::IkNotConverged {
                iterations,
                position_error_m: best_err.0,
                orientation_error_rad: best_err.1,
            })
        }
    }
}
