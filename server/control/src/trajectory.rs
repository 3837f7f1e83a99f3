//! Joint trajectories the control loop executes: sample times and, per arm, joint angles and
//! the jaw, linearly interpolated between samples. Built and validated outside the loop; the
//! loop only samples them (no allocation).
//!
//! A trajectory is a *reference* (the planner's geometric motion, `q_ref`) and, per arm,
//! optionally a learned trajectory `q_LfD` on the same sample times. With one, the loop blends
//! them every period by (32)-(33) ([`suture_lfd::blend`]): `q = w q_LfD + (1 - w) q_ref`,
//! `w = -1 + 2 / (1 + exp(-k exp(d)))`, with `d` chosen by the trajectory's [`BlendLaw`].
//!
//! The thesis (§5.4) reads the references as a few key configurations ("two reference points
//! ... for opening and closing") with the learned trajectory leading elsewhere. With `d` the
//! distance to the whole planned path (`d = ||q_current - q_ref(t)||`, [`BlendLaw::Path`]) the
//! arm tracks the plan, so `d` stays near 0 and `w` near `tanh(k / 2)` (0.05 at k = 0.1): the
//! executed motion was 95 % the plan's. [`BlendLaw::Keys`] (the default for learned motions)
//! measures `d` to the nearest of the motion's key configurations (its start, every target the
//! planner names, e.g. `grasp` or `insertion`, and its end) in units of `scale_rad`: near a key
//! configuration the plan corrects (w = tanh(k / 2)), between them the model leads (w -> 1 once
//! the arm is a few `scale_rad` away from every key). [`BlendLaw::Alone`] runs the learned
//! trajectory with w = 1.

use suture_kinematics::Robot;
use suture_planner::{Arm, Contact, MotionPlan};

use crate::backend::{ARMS, MAX_DOF};

/// Why a trajectory was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum TrajectoryError {
    /// Fewer than one sample, or arrays of the wrong length.
    #[error("malformed trajectory: {what}")]
    Malformed {
        /// What is wrong.
        what: &'static str,
    },
    /// Sample times not finite or not strictly increasing.
    #[error("sample {index}: times must be finite and strictly increasing")]
    Time {
        /// Sample index.
        index: usize,
    },
    /// A sample outside the joint limits (or not finite).
    #[error("{arm} arm, sample {index}: {source}")]
    Limits {
        /// Which arm.
        arm: &'static str,
        /// Sample index.
        index: usize,
        /// The kinematics check that failed.
        source: suture_kinematics::Error,
    },
    /// A segment faster than the velocity limits.
    #[error("{arm} arm, segment {index}: {source}")]
    Velocity {
        /// Which arm.
        arm: &'static str,
        /// Index of the segment's end sample.
        index: usize,
        /// The kinematics check that failed.
        source: suture_kinematics::Error,
    },
    /// A learned sample outside the joint limits (or not finite).
    #[error("{arm} arm, learned sample {index}: {source}")]
    LearnedLimits {
        /// Which arm.
        arm: &'static str,
        /// Sample index.
        index: usize,
        /// The kinematics check that failed.
        source: suture_kinematics::Error,
    },
    /// A learned segment faster than the velocity limits.
    #[error("{arm} arm, learned segment {index}: {source}")]
    LearnedVelocity {
        /// Which arm.
        arm: &'static str,
        /// Index of the segment's end sample.
        index: usize,
        /// The kinematics check that failed.
        source: suture_kinematics::Error,
    },
    /// A jaw value outside [0, 1] rad.
    #[error("{arm} arm, sample {index}: jaw {value} outside [0, 1] rad")]
    Jaw {
        /// Which arm.
        arm: &'static str,
        /// Sample index.
        index: usize,
        /// The value.
        value: f64,
    },
}

/// How the loop finds `d` of (33) for an arm with a learned trajectory (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BlendLaw {
    /// `d = ||q_current - q_ref(t)||` (rad): the plan leads everywhere for small k.
    Path,
    /// `d = min_i ||q_current - key_i|| / scale_rad` over the arm's key configurations.
    Keys {
        /// The distance (rad) that counts as 1 in (33).
        scale_rad: f64,
    },
    /// `w = 1`: the learned trajectory alone (`suture serve --lfd alone`).
    Alone,
}

/// The default [`BlendLaw::Keys`] scale (rad): the success check's joint tolerance, so the plan
/// corrects within a tolerance or two of a key configuration and the model leads from about four
/// away (w(4) = 0.99 at k = 0.1).
pub const KEY_SCALE_RAD: f64 = 0.05;

/// The fastest change of w (per second) the loop lets a blend make. The weight is feedback on
/// the measured joints, and through it the blended target moves by `dw/dt (q_LfD - q_ref)` on
/// top of both trajectories' own speed; unlimited, that term drove a knot past the velocity
/// limits (measured). At 2 /s a full hand-over from the plan to the model takes half a second.
/// A trajectory slowed down by [`Trajectory::stretch`] slows its blend by as much
/// ([`Trajectory::w_rate_per_s`]).
pub const BLEND_W_RATE_PER_S: f64 = 2.0;

/// `w` moved from `prev` towards `w` by at most `rate_per_s` `dt` (`prev` NaN: `w`).
pub fn rate_limited_w(prev: f64, w: f64, dt: f64, rate_per_s: f64) -> f64 {
    if !prev.is_finite() {
        return w;
    }
    let step = rate_per_s * dt.max(0.0);
    prev + (w - prev).clamp(-step, step)
}

/// A precomputed joint trajectory of both arms.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// Joints per arm.
    pub dof: usize,
    /// Sample times from 0 (s).
    pub t_s: Vec<f64>,
    /// Per arm, `dof` joint angles per sample (row-major).
    pub q: [Vec<f64>; ARMS],
    /// Per arm, the jaw opening per sample (rad).
    pub jaw: [Vec<f64>; ARMS],
    /// Per arm, an optional learned trajectory `q_LfD` (same layout as `q`), blended with the
    /// reference by (32)-(33).
    pub lfd: [Option<Vec<f64>>; ARMS],
    /// `k` of (33).
    pub blend_k: f64,
    /// How `d` of (33) is measured.
    pub law: BlendLaw,
    /// Per arm, the key configurations (`dof` values per key, row-major): the reference's
    /// first sample, its named targets and its last sample ([`BlendLaw::Keys`]).
    pub keys: [Vec<f64>; ARMS],
    /// Which contacts between the arms this motion allows (the loop's clearance check).
    pub contact: Contact,
    /// The fastest change of the blend weight w, per second of this trajectory's clock:
    /// [`BLEND_W_RATE_PER_S`], divided by [`Trajectory::stretch`]'s factor, so a motion slowed
    /// down is slowed down whole, its blend's hand-overs between plan and model too (with the
    /// rate in real time, the `dw/dt (q_LfD - q_ref)` term kept its speed however slow the
    /// motion, and a blend too fast for the limits stayed too fast: measured, 83 of the learned
    /// motions of 51 held-out plans were refused for it).
    pub w_rate_per_s: f64,
}

impl Trajectory {
    /// From the planner's motion plan (its primitive's contact set; homing allows the
    /// instruments' contact, since it may start where an interrupted pull-out, handover or knot
    /// left them together, and must still bring the arms home).
    pub fn from_motion_plan(plan: &MotionPlan) -> Self {
        let mut t = Self::new(
            plan.dof,
            plan.t_s.clone(),
            [plan.primary_q.clone(), plan.secondary_q.clone()],
            [plan.primary_jaw.clone(), plan.secondary_jaw.clone()],
        );
        t.contact = plan
            .primitive
            .map_or(Contact::Instruments, Contact::for_primitive);
        for (a, arm) in Arm::ALL.iter().enumerate() {
            let last = plan.len().saturating_sub(1);
            let mut at = vec![0];
            at.extend(
                plan.targets
                    .iter()
                    .filter(|x| x.arm == *arm && x.index <= last)
                    .map(|x| x.index),
            );
            at.push(last);
            at.dedup();
            t.keys[a] = at
                .iter()
                .flat_map(|&k| plan.q(*arm, k).iter().copied())
                .collect();
        }
        t
    }

    /// A reference-only trajectory.
    pub fn new(dof: usize, t_s: Vec<f64>, q: [Vec<f64>; ARMS], jaw: [Vec<f64>; ARMS]) -> Self {
        Self {
            dof,
            t_s,
            q,
            jaw,
            lfd: [None, None],
            blend_k: 0.0,
            law: BlendLaw::Path,
            keys: [Vec::new(), Vec::new()],
            contact: Contact::None,
            w_rate_per_s: BLEND_W_RATE_PER_S,
        }
    }

    /// The blend weight (33) of `arm` at `q_now`, with `q_ref` the reference's sample there.
    /// Does not allocate.
    pub fn blend_weight(&self, arm: usize, q_now: &[f64], q_ref: &[f64]) -> f64 {
        match self.law {
            BlendLaw::Alone => 1.0,
            BlendLaw::Path => suture_lfd::blend::blend_weight(
                self.blend_k,
                suture_lfd::blend::joint_distance(q_now, q_ref),
            ),
            BlendLaw::Keys { scale_rad } => {
                let d = self.keys[arm]
                    .chunks_exact(self.dof.max(1))
                    .map(|key| suture_lfd::blend::joint_distance(q_now, key))
                    .fold(f64::INFINITY, f64::min);
                // No keys: the reference's sample is the one key.
                let d = if d.is_finite() {
                    d
                } else {
                    suture_lfd::blend::joint_distance(q_now, q_ref)
                };
                suture_lfd::blend::blend_weight(self.blend_k, d / scale_rad)
            }
        }
    }

    /// What the loop's blend would command for `arm` if the arm followed each command exactly
    /// (w rate-limited as in the loop, [`rate_limited_w`]): per sample the blended joints
    /// (row-major, the reference's layout) and the mean `w`. `None` when the arm has no learned
    /// trajectory.
    pub fn predicted_blend(&self, arm: usize, q_start: &[f64]) -> Option<(Vec<f64>, f64)> {
        let d = self.dof;
        let lfd = self.lfd[arm].as_deref()?;
        let n = self.len();
        let mut out = Vec::with_capacity(n * d);
        let mut q_now = q_start.to_vec();
        let mut w_sum = 0.0;
        let mut prev = f64::NAN;
        for k in 0..n {
            let r = self.q_at(arm, k);
            let l = lfd.get(k * d..(k + 1) * d)?;
            let dt = if k == 0 {
                0.0
            } else {
                self.t_s[k] - self.t_s[k - 1]
            };
            let w = rate_limited_w(
                prev,
                self.blend_weight(arm, &q_now, r),
                dt,
                self.w_rate_per_s,
            );
            prev = w;
            w_sum += w;
            for ((q, x), y) in q_now.iter_mut().zip(l).zip(r) {
                *q = w * x + (1.0 - w) * y;
            }
            out.extend_from_slice(&q_now);
        }
        Some((out, w_sum / n.max(1) as f64))
    }

    /// Learned joint angles of an arm at sample `k`, if the arm has a learned trajectory.
    pub fn lfd_at(&self, arm: usize, k: usize) -> Option<&[f64]> {
        self.lfd[arm]
            .as_deref()
            .map(|q| &q[k * self.dof..(k + 1) * self.dof])
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.t_s.len()
    }

    /// No samples.
    pub fn is_empty(&self) -> bool {
        self.t_s.is_empty()
    }

    /// Duration (s).
    pub fn duration_s(&self) -> f64 {
        self.t_s.last().copied().unwrap_or(0.0)
    }

    /// The largest `|dq_i / dt| / dq_max_i` of joint rows `q` (this trajectory's layout) on
    /// this trajectory's sample times: above 1, `q` is faster than the velocity limits allow.
    /// Non-finite values give infinity.
    pub fn speed_ratio(&self, q: &[f64], robot: &Robot) -> f64 {
        (0..self.len().saturating_sub(1))
            .map(|k| self.segment_speed_ratio(q, robot, k))
            .fold(0.0, f64::max)
    }

    /// [`Trajectory::speed_ratio`] of segment `k` alone (sample k to k + 1); infinity where the
    /// rows are missing or a value is not finite.
    fn segment_speed_ratio(&self, q: &[f64], robot: &Robot, k: usize) -> f64 {
        let d = self.dof;
        let (Some(a), Some(b), Some(w)) = (
            q.get(k * d..(k + 1) * d),
            q.get((k + 1) * d..(k + 2) * d),
            self.t_s.get(k..k + 2),
        ) else {
            return f64::INFINITY;
        };
        let dt = w[1] - w[0];
        let mut worst = 0.0f64;
        for ((x, y), l) in a.iter().zip(b).zip(robot.limits()) {
            let r = (y - x).abs() / (dt * l.velocity);
            if !r.is_finite() {
                return f64::INFINITY;
            }
            worst = worst.max(r);
        }
        worst
    }

    /// The same reference sampled at least every `max_dt_s`: samples inserted evenly inside
    /// each longer segment, joints and jaw interpolated linearly, which is exactly what the loop
    /// does between samples, so the reference's motion is unchanged. A learned trajectory is
    /// generated at the reference's sample times; the planner's references are sparse (an
    /// approach has 6 samples), so without this a model's shape between them would be lost.
    /// Learned trajectories are dropped (generate them after densifying).
    pub fn densified(&self, max_dt_s: f64) -> Self {
        let d = self.dof;
        let n = self.len();
        if n < 2 || !(max_dt_s > 0.0 && max_dt_s.is_finite()) {
            let mut t = Self::new(d, self.t_s.clone(), self.q.clone(), self.jaw.clone());
            t.contact = self.contact;
            t.keys = self.keys.clone();
            return t;
        }
        let mut t_s = vec![self.t_s[0]];
        let mut q: [Vec<f64>; ARMS] = std::array::from_fn(|a| self.q_at(a, 0).to_vec());
        let mut jaw: [Vec<f64>; ARMS] = std::array::from_fn(|a| vec![self.jaw[a][0]]);
        for k in 1..n {
            let (t0, t1) = (self.t_s[k - 1], self.t_s[k]);
            let parts = (((t1 - t0) / max_dt_s).ceil() as usize).max(1);
            for p in 1..=parts {
                let s = p as f64 / parts as f64;
                t_s.push(t0 + (t1 - t0) * s);
                for a in 0..ARMS {
                    let (x0, x1) = (self.q_at(a, k - 1), self.q_at(a, k));
                    q[a].extend(x0.iter().zip(x1).map(|(u, v)| u + (v - u) * s));
                    let (j0, j1) = (self.jaw[a][k - 1], self.jaw[a][k]);
                    jaw[a].push(j0 + (j1 - j0) * s);
                }
            }
        }
        let mut t = Self::new(d, t_s, q, jaw);
        t.contact = self.contact;
        t.keys = self.keys.clone();
        t.w_rate_per_s = self.w_rate_per_s;
        t
    }

    /// Per segment (sample k to k + 1), the largest `|dq_i / dt| / dq_max_i` of joint rows `q`
    /// (this trajectory's layout) on this trajectory's clock: [`Trajectory::speed_ratio`]
    /// segment by segment (its largest value). Infinity for a segment whose rows are missing
    /// or whose value is not finite.
    pub fn segment_speed_ratios(&self, q: &[f64], robot: &Robot) -> Vec<f64> {
        (0..self.len().saturating_sub(1))
            .map(|k| self.segment_speed_ratio(q, robot, k))
            .collect()
    }

    /// Stretches segment k (sample k to k + 1) by `factors[k]` (> 1 slows every joint of the
    /// reference and the learned trajectories down there by that factor; the paths stay as
    /// they are). The blend weight's rate is divided by the stretch of the whole duration, so
    /// the blend's path stays exactly only where the factor is that mean ([`Trajectory::stretch`]
    /// keeps it everywhere): roll it out again. Returns `false`, changing nothing, unless there
    /// is one finite factor of at least 1 per segment.
    pub fn stretch_segments(&mut self, factors: &[f64]) -> bool {
        if factors.len() + 1 != self.t_s.len()
            || !factors.iter().all(|f| f.is_finite() && *f >= 1.0)
        {
            return false;
        }
        let before = self.duration_s() - self.t_s.first().copied().unwrap_or(0.0);
        let mut at = self.t_s[0];
        let mut stretched = Vec::with_capacity(self.t_s.len());
        stretched.push(at);
        for (w, f) in self.t_s.windows(2).zip(factors) {
            at += (w[1] - w[0]) * f;
            stretched.push(at);
        }
        let after = at - self.t_s[0];
        self.t_s = stretched;
        if before > 0.0 {
            self.w_rate_per_s /= after / before;
        }
        true
    }

    /// Stretches time by `factor` (> 1 slows every joint of the reference and the learned
    /// trajectories down by that factor, and the blend weight's rate with them; the paths, and
    /// the blend's path, stay as they are).
    pub fn stretch(&mut self, factor: f64) {
        for t in &mut self.t_s {
            *t *= factor;
        }
        self.w_rate_per_s /= factor;
    }

    /// Joint angles of an arm at sample `k`.
    pub fn q_at(&self, arm: usize, k: usize) -> &[f64] {
        &self.q[arm][k * self.dof..(k + 1) * self.dof]
    }

    /// Checks every sample against the position limits, every segment against the velocity
    /// limits and the jaw range. Nothing is clamped: a bad trajectory is refused whole.
    ///
    /// # Errors
    /// The first [`TrajectoryError`] found.
    pub fn validate(&self, robot: &Robot) -> Result<(), TrajectoryError> {
        let n = self.len();
        if n == 0 {
            return Err(TrajectoryError::Malformed { what: "no samples" });
        }
        if self.dof != robot.dof() || self.dof > MAX_DOF {
            return Err(TrajectoryError::Malformed {
                what: "joint count differs from the robot's",
            });
        }
        if !(self.w_rate_per_s.is_finite() && self.w_rate_per_s > 0.0) {
            return Err(TrajectoryError::Malformed {
                what: "the blend weight's rate is not a positive number",
            });
        }
        for a in 0..ARMS {
            if self.q[a].len() != n * self.dof || self.jaw[a].len() != n {
                return Err(TrajectoryError::Malformed {
                    what: "array lengths differ from the sample count",
                });
            }
        }
        for a in 0..ARMS {
            if self.lfd[a]
                .as_ref()
                .is_some_and(|l| l.len() != n * self.dof)
            {
                return Err(TrajectoryError::Malformed {
                    what: "the learned trajectory's length differs from the reference's",
                });
            }
        }
        if !(self.blend_k.is_finite() && self.blend_k >= 0.0) {
            return Err(TrajectoryError::Malformed {
                what: "the blend constant k must be finite and >= 0",
            });
        }
        if let BlendLaw::Keys { scale_rad } = self.law
            && !(scale_rad.is_finite() && scale_rad > 0.0)
        {
            return Err(TrajectoryError::Malformed {
                what: "the key scale must be finite and > 0",
            });
        }
        if self
            .keys
            .iter()
            .any(|k| k.len() % self.dof.max(1) != 0 || k.iter().any(|v| !v.is_finite()))
        {
            return Err(TrajectoryError::Malformed {
                what: "key configurations must be whole, finite joint rows",
            });
        }
        if !self.t_s[0].is_finite() {
            return Err(TrajectoryError::Time { index: 0 });
        }
        let mut dq = vec![0.0; self.dof];
        for k in 0..n {
            if k > 0 && !(self.t_s[k].is_finite() && self.t_s[k] > self.t_s[k - 1]) {
                return Err(TrajectoryError::Time { index: k });
            }
            for (a, arm) in Arm::ALL.iter().enumerate() {
                let arm = arm.as_str();
                robot
                    .check_limits(self.q_at(a, k))
                    .map_err(|source| TrajectoryError::Limits {
                        arm,
                        index: k,
                        source,
                    })?;
                if let Some(l) = self.lfd_at(a, k) {
                    robot
                        .check_limits(l)
                        .map_err(|source| TrajectoryError::LearnedLimits {
                            arm,
                            index: k,
                            source,
                        })?;
                }
                let jaw = self.jaw[a][k];
                if !(0.0..=1.0).contains(&jaw) {
                    return Err(TrajectoryError::Jaw {
                        arm,
                        index: k,
                        value: jaw,
                    });
                }
                if k > 0 {
                    let dt = self.t_s[k] - self.t_s[k - 1];
                    for ((v, x), y) in dq.iter_mut().zip(self.q_at(a, k - 1)).zip(self.q_at(a, k)) {
                        *v = (y - x) / dt;
                    }
                    robot
                        .check_velocity(&dq)
                        .map_err(|source| TrajectoryError::Velocity {
                            arm,
                            index: k,
                            source,
                        })?;
                    if let (Some(l0), Some(l1)) = (self.lfd_at(a, k - 1), self.lfd_at(a, k)) {
                        for ((v, x), y) in dq.iter_mut().zip(l0).zip(l1) {
                            *v = (y - x) / dt;
                        }
                        robot.check_velocity(&dq).map_err(|source| {
                            TrajectoryError::LearnedVelocity {
                                arm,
                                index: k,
                                source,
                            }
                        })?;
                    }
                }
            }
        }
        Ok(())
    }

    /// The segment at time `t` (clamped to the trajectory's span): samples `k`, `k1` and the
    /// fraction `s` between them. `cursor` is the segment index of the previous call (time only
    /// moves forward, so this is O(1) amortised). Does not allocate.
    pub fn segment(&self, t: f64, cursor: &mut usize) -> (usize, usize, f64) {
        let n = self.len();
        let last = n.saturating_sub(1);
        while *cursor + 1 < last && self.t_s[*cursor + 1] <= t {
            *cursor += 1;
        }
        let k = (*cursor).min(last);
        if k >= last {
            (last, last, 0.0)
        } else {
            let (t0, t1) = (self.t_s[k], self.t_s[k + 1]);
            (k, k + 1, ((t - t0) / (t1 - t0)).clamp(0.0, 1.0))
        }
    }

    /// Interpolates at time `t` into `q_out` (per arm, first `dof` entries; the reference) and
    /// `jaw_out`; see [`Trajectory::segment`]. Does not allocate.
    pub fn sample(
        &self,
        t: f64,
        cursor: &mut usize,
        q_out: &mut [[f64; MAX_DOF]; ARMS],
        jaw_out: &mut [f64; ARMS],
    ) {
        let (k, k1, s) = self.segment(t, cursor);
        let d = self.dof;
        for a in 0..ARMS {
            let q0 = self.q_at(a, k);
            let q1 = self.q_at(a, k1);
            for i in 0..d {
                q_out[a][i] = q0[i] + (q1[i] - q0[i]) * s;
            }
            jaw_out[a] = self.jaw[a][k] + (self.jaw[a][k1] - self.jaw[a][k]) * s;
        }
    }

    /// Interpolates the learned trajectory of `arm` on the segment `(k, k1, s)` into `out`;
    /// `false` when the arm has none. Does not allocate.
    pub fn sample_lfd(&self, arm: usize, seg: (usize, usize, f64), out: &mut [f64]) -> bool {
        let (k, k1, s) = seg;
        let (Some(l0), Some(l1)) = (self.lfd_at(arm, k), self.lfd_at(arm, k1)) else {
            return false;
        };
        for ((o, x), y) in out.iter_mut().zip(l0).zip(l1) {
            *o = x + (y - x) * s;
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn simple(robot: &Robot, dq: f64, dt: f64) -> Trajectory {
        let home = robot.home().to_vec();
        let mut end = home.clone();
        end[0] += dq;
        Trajectory::new(
            robot.dof(),
            vec![0.0, dt],
            [
                [home.clone(), end.clone()].concat(),
                [home.clone(), home].concat(),
            ],
            [vec![0.0, 0.5], vec![0.0, 0.0]],
        )
    }

    /// (33) under each law against its closed form `w = tanh(k e^d / 2)`, computed here: at a
    /// key configuration the plan leads, four key scales from every key the model does, the
    /// path law keeps the plan leading wherever the arm tracks it, and alone is 1.
    #[test]
    fn the_key_law_lets_the_model_lead_between_key_configurations() {
        let robot = Robot::builtin("panda-wrist").unwrap();
        let mut t = simple(&robot, 1.0, 2.0);
        let home = robot.home().to_vec();
        let mut end = home.clone();
        end[0] += 1.0;
        t.keys[0] = [home.clone(), end.clone()].concat();
        t.blend_k = 0.1;
        let closed = |d: f64| (0.1 * d.exp() / 2.0).tanh();
        let mut q = home.clone();
        t.law = BlendLaw::Keys { scale_rad: 0.05 };
        assert!((t.blend_weight(0, &q, &home) - closed(0.0)).abs() < 1e-12);
        q[0] += 0.2;
        // 0.2 rad from home, 0.8 from the end: d = 0.2 / 0.05 = 4.
        let w = t.blend_weight(0, &q, &q);
        assert!((w - closed(4.0)).abs() < 1e-12 && w > 0.99, "{w}");
        t.law = BlendLaw::Path;
        assert!((t.blend_weight(0, &q, &q) - closed(0.0)).abs() < 1e-12);
        assert!((t.blend_weight(0, &q, &home) - closed(0.2)).abs() < 1e-12);
        t.law = BlendLaw::Alone;
        assert_eq!(t.blend_weight(0, &q, &home), 1.0);
        // An arm without keys measures to its reference sample.
        t.law = BlendLaw::Keys { scale_rad: 0.05 };
        assert!((t.blend_weight(1, &q, &home) - closed(4.0)).abs() < 1e-12);
        // A bad scale or ragged keys are refused.
        t.law = BlendLaw::Keys { scale_rad: 0.0 };
        assert!(t.validate(&robot).is_err());
        t.law = BlendLaw::Keys { scale_rad: 0.05 };
        t.keys[1] = vec![0.0; 3];
        assert!(t.validate(&robot).is_err());
    }

    /// w moves by at most BLEND_W_RATE_PER_S per second; the first value is taken as it is.
    #[test]
    fn the_blend_weight_changes_at_a_bounded_rate() {
        let r = BLEND_W_RATE_PER_S;
        assert_eq!(rate_limited_w(f64::NAN, 0.7, 1e-3, r), 0.7);
        assert!((rate_limited_w(0.1, 0.9, 1e-3, r) - (0.1 + r * 1e-3)).abs() < 1e-15);
        assert!((rate_limited_w(0.9, 0.1, 1e-3, r) - (0.9 - r * 1e-3)).abs() < 1e-15);
        assert_eq!(rate_limited_w(0.5, 0.5005, 1e-3, r), 0.5005);
        assert_eq!(rate_limited_w(0.5, 0.9, 0.0, r), 0.5);
    }

    /// The roll-out of a learned trajectory equal to the reference is the reference (whatever
    /// w is); one offset from it lies between the two, by w; its mean w is in (0, 1].
    #[test]
    fn the_predicted_blend_lies_between_the_plan_and_the_model() {
        let robot = Robot::builtin("panda-wrist").unwrap();
        let mut t = simple(&robot, 0.2, 1.0).densified(0.02);
        t.blend_k = 0.1;
        t.law = BlendLaw::Keys { scale_rad: 0.05 };
        t.keys[0] = [t.q_at(0, 0).to_vec(), t.q_at(0, t.len() - 1).to_vec()].concat();
        assert!(t.predicted_blend(0, robot.home()).is_none());
        t.lfd[0] = Some(t.q[0].clone());
        let (path, w) = t.predicted_blend(0, robot.home()).unwrap();
        assert!(path.iter().zip(&t.q[0]).all(|(a, b)| (a - b).abs() < 1e-12));
        assert!(w > 0.0 && w <= 1.0, "{w}");
        let offset: Vec<f64> = t.q[0].iter().map(|v| v + 0.01).collect();
        t.lfd[0] = Some(offset.clone());
        let (path, _) = t.predicted_blend(0, robot.home()).unwrap();
        for (k, (p, r)) in path.iter().zip(&t.q[0]).enumerate() {
            let d = p - r;
            assert!((-1e-12..=0.01 + 1e-12).contains(&d), "sample {k}: {d}");
        }
        t.law = BlendLaw::Alone;
        let (path, w) = t.predicted_blend(0, robot.home()).unwrap();
        assert_eq!(path, offset);
        assert_eq!(w, 1.0);
    }

    /// Stretching a blended motion by 2 slows it down whole: its rolled-out blend keeps its path
    /// (the weight's rate is on the trajectory's clock) and its speed share halves, where the
    /// rate limit shapes the blend (a motion with an unlimited rate rolls out another path).
    #[test]
    fn a_stretched_blend_keeps_its_path_at_half_the_speed() {
        let robot = Robot::builtin("panda-wrist").unwrap();
        let mut t = simple(&robot, 0.6, 1.0).densified(0.02);
        t.blend_k = 0.1;
        t.law = BlendLaw::Keys { scale_rad: 0.05 };
        t.keys[0] = [t.q_at(0, 0).to_vec(), t.q_at(0, t.len() - 1).to_vec()].concat();
        let n = t.len();
        // The model bows away from the plan by up to 0.3 rad in the middle.
        let bowed: Vec<f64> = (0..n)
            .flat_map(|k| {
                let bump = 0.3 * (std::f64::consts::PI * k as f64 / (n - 1) as f64).sin();
                t.q_at(0, k)
                    .iter()
                    .map(move |v| v + bump)
                    .collect::<Vec<_>>()
            })
            .collect();
        t.lfd[0] = Some(bowed);
        let (path, _) = t.predicted_blend(0, robot.home()).unwrap();
        let share = t.speed_ratio(&path, &robot);
        let mut free = t.clone();
        free.w_rate_per_s = 1e9;
        let (unlimited, _) = free.predicted_blend(0, robot.home()).unwrap();
        let apart = path
            .iter()
            .zip(&unlimited)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(
            apart > 1e-3,
            "the rate limit does not shape this blend ({apart})"
        );
        // Segment by segment: each by its factor; all by one factor is `stretch`.
        let mut by_segment = t.clone();
        let factors: Vec<f64> = (1..t.len()).map(|k| 1.0 + (k % 3) as f64).collect();
        assert!(by_segment.stretch_segments(&factors));
        for (k, f) in factors.iter().enumerate() {
            let (was, now) = (
                t.t_s[k + 1] - t.t_s[k],
                by_segment.t_s[k + 1] - by_segment.t_s[k],
            );
            assert!((now - was * f).abs() < 1e-12, "segment {k}");
        }
        let mean = by_segment.duration_s() / t.duration_s();
        assert!((by_segment.w_rate_per_s - BLEND_W_RATE_PER_S / mean).abs() < 1e-12);
        let mut uniform = t.clone();
        assert!(uniform.stretch_segments(&vec![2.0; t.len() - 1]));
        let mut slow = t.clone();
        slow.stretch(2.0);
        for (a, b) in uniform.t_s.iter().zip(&slow.t_s) {
            assert!((a - b).abs() < 1e-12);
        }
        assert!((uniform.w_rate_per_s - slow.w_rate_per_s).abs() < 1e-15);
        // One factor short, or below 1, or not a number: nothing changes.
        let mut same = t.clone();
        assert!(!same.stretch_segments(&factors[1..]));
        assert!(!same.stretch_segments(&vec![0.5; t.len() - 1]));
        assert!(!same.stretch_segments(&vec![f64::NAN; t.len() - 1]));
        assert_eq!(same.t_s, t.t_s);
        assert!((slow.w_rate_per_s - BLEND_W_RATE_PER_S / 2.0).abs() < 1e-15);
        let (slow_path, _) = slow.predicted_blend(0, robot.home()).unwrap();
        for (a, b) in path.iter().zip(&slow_path) {
            assert!((a - b).abs() < 1e-12, "{a} vs {b}");
        }
        let slow_share = slow.speed_ratio(&slow_path, &robot);
        assert!(
            (slow_share - share / 2.0).abs() < 1e-9 * share.max(1.0),
            "{share} -> {slow_share}"
        );
        slow.w_rate_per_s = f64::NAN;
        assert!(slow.validate(&robot).is_err());
    }

    /// A planned motion's key configurations: its start, each named target of the arm, its end.
    #[test]
    fn key_configurations_come_from_the_planned_targets() {
        let plan = suture_planner::Plan::default_plan();
        let mut mp =
            suture_planner::MotionPlanner::new(&plan, suture_planner::MotionSettings::default())
                .unwrap();
        let start = mp.home_state();
        let m = mp
            .plan(suture_planner::PrimitiveKind::Grasp, 0, &start)
            .unwrap();
        let t = Trajectory::from_motion_plan(&m);
        let d = t.dof;
        let named = m.targets.iter().filter(|x| x.arm == Arm::Primary).count();
        assert!(named >= 1);
        assert_eq!(t.keys[0].len(), (named + 2) * d);
        assert_eq!(&t.keys[0][..d], m.q(Arm::Primary, 0));
        assert_eq!(
            &t.keys[0][t.keys[0].len() - d..],
            m.q(Arm::Primary, m.len() - 1)
        );
        let grasp = m.targets.iter().find(|x| x.what == "grasp").unwrap();
        assert!(
            t.keys[0]
                .chunks_exact(d)
                .any(|k| k == m.q(Arm::Primary, grasp.index))
        );
        // The secondary holds still: its start and end are its keys.
        assert_eq!(t.keys[1].len(), 2 * d);
        assert_eq!(t.densified(0.02).keys, t.keys);
    }

    #[test]
    fn densifying_keeps_the_motion_the_loop_would_run() {
        let robot = Robot::builtin("panda-wrist").unwrap();
        // Uneven segments: 0.5 s, 0.01 s, 0.25 s.
        let home = robot.home().to_vec();
        let row = |dq: f64| home.iter().map(|h| h + dq).collect::<Vec<_>>();
        let t = Trajectory::new(
            robot.dof(),
            vec![0.0, 0.5, 0.51, 0.76],
            [
                [row(0.0), row(0.2), row(0.21), row(0.0)].concat(),
                [row(0.0), row(-0.1), row(-0.1), row(0.05)].concat(),
            ],
            [vec![0.0, 0.5, 0.5, 1.0], vec![0.3, 0.3, 0.0, 0.0]],
        );
        let dense = t.densified(0.02);
        assert_eq!(dense.t_s.len(), 1 + 25 + 1 + 13);
        assert!(
            dense
                .t_s
                .windows(2)
                .all(|w| w[1] - w[0] <= 0.02 + 1e-12 && w[1] > w[0])
        );
        // The original samples are kept.
        for &tk in &t.t_s {
            assert!(dense.t_s.iter().any(|&x| (x - tk).abs() < 1e-12), "{tk}");
        }
        // At any time both give the same joints and jaw (the loop's own interpolation).
        let (mut ca, mut cb) = (0, 0);
        let (mut qa, mut qb) = ([[0.0; MAX_DOF]; ARMS], [[0.0; MAX_DOF]; ARMS]);
        let (mut ja, mut jb) = ([0.0; ARMS], [0.0; ARMS]);
        for i in 0..=760 {
            let time = i as f64 * 1e-3;
            t.sample(time, &mut ca, &mut qa, &mut ja);
            dense.sample(time, &mut cb, &mut qb, &mut jb);
            for a in 0..ARMS {
                for j in 0..robot.dof() {
                    assert!(
                        (qa[a][j] - qb[a][j]).abs() < 1e-12,
                        "t {time} arm {a} joint {j}"
                    );
                }
                assert!((ja[a] - jb[a]).abs() < 1e-12);
            }
        }
        assert!(dense.validate(&robot).is_ok());
    }

    #[test]
    fn a_too_fast_path_is_slowed_down_uniformly_until_it_validates() {
        let robot = Robot::builtin("panda-wrist").unwrap();
        // 0.1 rad of joint 0 in 20 ms = 5 rad/s; the published Panda limit is 2.175 rad/s.
        let mut t = simple(&robot, 0.1, 0.02);
        let primary = t.q[0].clone();
        let ratio = t.speed_ratio(&primary, &robot);
        assert!((ratio - 5.0 / 2.175).abs() < 1e-9, "{ratio}");
        assert!(t.validate(&robot).is_err());
        t.stretch(ratio * 1.001);
        assert!(t.validate(&robot).is_ok());
        assert!((t.duration_s() - 0.02 * ratio * 1.001).abs() < 1e-12);
        assert_eq!(t.q[0], primary, "the path itself is unchanged");
        // A malformed or non-finite learned path is infinitely fast: never "slow enough".
        let mut bad = primary.clone();
        bad[3] = f64::NAN;
        assert_eq!(t.speed_ratio(&bad, &robot), f64::INFINITY);
        assert_eq!(t.speed_ratio(&primary[..5], &robot), f64::INFINITY);
    }

    #[test]
    fn validation_refuses_fast_and_out_of_limit_trajectories() {
        let robot = Robot::builtin("panda-wrist").unwrap();
        assert!(simple(&robot, 0.1, 1.0).validate(&robot).is_ok());
        // 0.1 rad in 10 ms = 10 rad/s > 2.175 rad/s.
        assert!(matches!(
            simple(&robot, 0.1, 0.01).validate(&robot),
            Err(TrajectoryError::Velocity { index: 1, .. })
        ));
        assert!(matches!(
            simple(&robot, 10.0, 100.0).validate(&robot),
            Err(TrajectoryError::Limits { index: 1, .. })
        ));
        let mut t = simple(&robot, 0.1, 1.0);
        t.t_s[1] = 0.0;
        assert!(matches!(
            t.validate(&robot),
            Err(TrajectoryError::Time { index: 1 })
        ));
    }

    #[test]
    fn sampling_interpolates_and_holds_the_end() {
        let robot = Robot::builtin("panda-wrist").unwrap();
        let t = simple(&robot, 0.2, 2.0);
        let mut q = [[0.0; MAX_DOF]; ARMS];
        let mut jaw = [0.0; ARMS];
        let mut cursor = 0;
        t.sample(1.0, &mut cursor, &mut q, &mut jaw);
        assert!((q[0][0] - (robot.home()[0] + 0.1)).abs() < 1e-12);
        assert!((jaw[0] - 0.25).abs() < 1e-12);
        t.sample(5.0, &mut cursor, &mut q, &mut jaw);
        assert!((q[0][0] - (robot.home()[0] + 0.2)).abs() < 1e-12);
        assert_eq!(jaw[0], 0.5);
    }

    /// Homing after an interrupted two-handed primitive starts with the instruments together
    /// (here: the knot's loops, the driver's shaft through the receiver's wrist). Its trajectory
    /// allows the instruments' contact, so the loop's clearance check lets the arms go home,
    /// while the links stay checked; under the strict contact set the first sample would be
    /// refused and the cell could not be homed.
    #[test]
    fn homing_from_crossed_instruments_passes_the_clearance_check() {
        use suture_planner::{
            CellClearance, ClearancePolicy, MotionPlanner, MotionSettings, Plan, PrimitiveKind,
        };
        let plan = Plan::default_plan();
        let mut mp = MotionPlanner::new(&plan, MotionSettings::default()).unwrap();
        let mut c = CellClearance::new(&plan, ClearancePolicy::default()).unwrap();
        let mut state = mp.home_state();
        let mut crossed = None;
        for kind in PrimitiveKind::ALL {
            let m = mp.plan(kind, 0, &state).unwrap();
            for k in 0..m.len() {
                let (p, s) = (m.q(Arm::Primary, k), m.q(Arm::Secondary, k));
                if crossed.is_none()
                    && c.check(Contact::None, p, s).is_err()
                    && c.check(Contact::Instruments, p, s).is_ok()
                {
                    crossed = Some(suture_planner::ArmsState {
                        q: [p.to_vec(), s.to_vec()],
                        jaw: [m.jaw(Arm::Primary, k), m.jaw(Arm::Secondary, k)],
                    });
                }
            }
            state = MotionPlanner::end_state(&m);
        }
        let crossed = crossed.expect("a sample where only the instruments are close");
        let home = Trajectory::from_motion_plan(&mp.home(&crossed));
        assert_eq!(home.contact, Contact::Instruments);
        assert!(
            c.check(Contact::None, home.q_at(0, 0), home.q_at(1, 0))
                .is_err()
        );
        for k in 0..home.len() {
            if let Err(v) = c.check(home.contact, home.q_at(0, k), home.q_at(1, k)) {
                panic!("homing sample {k}: {}", c.describe(&v));
            }
        }
    }
}
