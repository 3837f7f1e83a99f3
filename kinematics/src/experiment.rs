//! The thesis' Table 4 experiment, replayed: a peg-and-ring-like task (several pick-and-place
//! moves) tracked by conventional IK (16)-(19) and by manipulability-maximising IK (28) on the
//! same tip trajectory; compares mean manipulability and the tip poses.

use nalgebra::Vector3;

use crate::error::{Error, Result};
use crate::ik::VelocityIk;
use crate::robot::Robot;
use crate::transform::{Transform, exp_so3, log_so3, pose_error};

/// Settings of the replay.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PegAndRing {
    /// Pick-and-place moves (ring from one peg to the other and back, ...).
    pub moves: usize,
    /// Control period (s); the thesis' Panda runs at 1 kHz.
    pub dt_s: f64,
    /// Duration of each motion segment (s).
    pub segment_s: f64,
    /// Hold between moves (s), while the maximiser keeps working passively.
    pub pause_s: f64,
    /// Nullspace gain `k` of (28).
    pub nullspace_gain: f64,
    /// Distance between the pegs (m).
    pub peg_distance_m: f64,
    /// Height of the lift over a peg (m).
    pub lift_m: f64,
    /// Ring twist about the vertical at each place (rad).
    pub twist_rad: f64,
}

impl Default for PegAndRing {
    fn default() -> Self {
        Self {
            moves: 4,
            dt_s: 0.001,
            segment_s: 1.0,
            pause_s: 0.5,
            nullspace_gain: 5.0,
            peg_distance_m: 0.16,
            lift_m: 0.06,
            twist_rad: 0.4,
        }
    }
}

/// The Table-4-like result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PegAndRingReport {
    /// Control steps per solver.
    pub steps: usize,
    /// Mean manipulability with conventional IK.
    pub mean_mu_conventional: f64,
    /// Mean manipulability with manipulability maximisation.
    pub mean_mu_maximised: f64,
    /// `mean_mu_maximised / mean_mu_conventional` (thesis: 0.5726 / 0.3237 = 1.77).
    pub ratio: f64,
    /// Largest tip position difference between the two runs (m).
    pub max_position_difference_m: f64,
    /// Largest tip orientation difference between the two runs (rad).
    pub max_orientation_difference_rad: f64,
    /// Largest tracking error of either run against the reference trajectory (m).
    pub max_tracking_error_m: f64,
}

fn min_jerk(s: f64) -> (f64, f64) {
    let s = s.clamp(0.0, 1.0);
    let p = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s);
    let v = 30.0 * s * s * (1.0 - s) * (1.0 - s);
    (p, v)
}

impl PegAndRing {
    /// The panda-wrist start pose of the experiment: the elbow tucked in (joints 2 and 4 bent,
    /// joint 6 opened), a pose a teleoperator reaches easily and leaves the arm with mean
    /// manipulability 0.33 under conventional IK (thesis Table 4: 0.32).
    pub const TUCKED_START: [f64; 10] = [0.0, -0.8, 0.0, -2.8, 0.0, 2.0, 0.785, 0.0, 0.0, 0.0];

    /// The reference tip poses (one per step) starting at `start`.
    fn waypoints(&self, start: &Transform) -> Vec<Transform> {
        let down = -Vector3::z();
        let side = Vector3::y();
        let pegs = [
            start.translation,
            start.translation + side * self.peg_distance_m + Vector3::x() * 0.04,
        ];
        let mut out = vec![*start];
        let mut rot_angle = 0.0;
        for m in 0..self.moves {
            let (from, to) = (pegs[m % 2], pegs[(m + 1) % 2]);
            let next_angle = if m % 2 == 0 { self.twist_rad } else { 0.0 };
            let tilt = if m % 2 == 0 { 0.25 } else { 0.0 };
            let r_from = exp_so3(&(Vector3::z() * rot_angle)) * start.rotation;
            let r_to = exp_so3(&(Vector3::x() * tilt))
                * exp_so3(&(Vector3::z() * next_angle))
                * start.rotation;
            let up_from = from - down * self.lift_m;
            let up_to = to - down * self.lift_m;
            out.push(Transform::from_parts(r_from, up_from)); // lift the ring
            out.push(Transform::from_parts(r_to, up_to)); // carry and turn it
            out.push(Transform::from_parts(r_to, to)); // lower it onto the peg
            out.push(Transform::from_parts(r_to, to)); // pause
            rot_angle = next_angle;
        }
        out
    }

    /// Runs both solvers on `robot` from `q0` and compares them.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for bad settings; any IK error of either run (a limit
    /// violation ends the replay with that error, nothing is clamped).
    pub fn run(&self, robot: &Robot, q0: &[f64]) -> Result<PegAndRingReport> {
        if self.moves == 0
            || self.dt_s.is_nan()
            || self.dt_s <= 0.0
            || self.segment_s.is_nan()
            || self.segment_s <= self.dt_s
        {
            return Err(Error::InvalidParameter {
                what: "peg-and-ring settings",
                value: self.dt_s,
                reason: "need moves >= 1 and segment_s > dt_s > 0",
            });
        }
        robot.check_limits(q0)?;
        let mut ws = robot.workspace();
        let start = *robot.forward(q0, &mut ws)?;
        let wps = self.waypoints(&start);
        let conventional = VelocityIk::conventional();
        let maximising = VelocityIk::manipulability_max(self.nullspace_gain);
        let mut qa = q0.to_vec();
        let mut qb = q0.to_vec();
        let mut wa = robot.workspace();
        let mut wb = robot.workspace();
        let (mut sum_a, mut sum_b, mut steps) = (0.0, 0.0, 0usize);
        let (mut max_dp, mut max_dr, mut max_track): (f64, f64, f64) = (0.0, 0.0, 0.0);
        for (k, pair) in wps.windows(2).enumerate() {
            let (a, b) = (&pair[0], &pair[1]);
            let is_pause = k % 4 == 3;
            let duration = if is_pause {
                self.pause_s
            } else {
                self.segment_s
            };
            let n = (duration / self.dt_s).round() as usize;
            let dp = b.translation - a.translation;
            let dr = log_so3(&(b.rotation * a.rotation.transpose()));
            for i in 1..=n {
                let (s, ds) = min_jerk(i as f64 / n as f64);
                let target =
                    Transform::from_parts(exp_so3(&(dr * s)) * a.rotation, a.translation + dp * s);
                let rate = ds / duration;
                let twist = [
                    dp[0] * rate,
                    dp[1] * rate,
                    dp[2] * rate,
                    dr[0] * rate,
                    dr[1] * rate,
                    dr[2] * rate,
                ];
                let ra = conventional.step(robot, &mut wa, &mut qa, &twist, &target, self.dt_s)?;
                let rb = maximising.step(robot, &mut wb, &mut qb, &twist, &target, self.dt_s)?;
                sum_a += ra.manipulability;
                sum_b += rb.manipulability;
                steps += 1;
                let ta = *robot.forward(&qa, &mut ws)?;
                let tb = *robot.forward(&qb, &mut ws)?;
                let e = pose_error(&ta, &tb);
                max_dp = max_dp.max(Vector3::new(e[0], e[1], e[2]).norm());
                max_dr = max_dr.max(Vector3::new(e[3], e[4], e[5]).norm());
                for t in [&ta, &tb] {
                    let e = pose_error(&target, t);
                    max_track = max_track.max(Vector3::new(e[0], e[1], e[2]).norm());
                }
            }
        }
        let mean_a = sum_a / steps as f64;
        let mean_b = sum_b / steps as f64;
        Ok(PegAndRingReport {
            steps,
            mean_mu_conventional: mean_a,
            mean_mu_maximised: mean_b,
            ratio: mean_b / mean_a,
            max_position_difference_m: max_dp,
            max_orientation_difference_rad: max_dr,
            max_tracking_error_m: max_track,
        })
    }
}
