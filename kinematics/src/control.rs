//! Control laws of thesis chapter 3: the input filters (1)-(2), joint impedance (3)-(6) and the
//! backward-difference velocity estimate (7). Buffers are sized at construction; updates never
//! allocate.

use crate::error::{Error, Result, check_vector};

/// (1): `V_f(k+1) = alpha V_target(k) + (1 - alpha) V_f(k)` for a velocity command; when no
/// input arrives, each component decays towards zero at `decay` per second (thesis 3.2.2:
/// "decreased using a constant decay rate until there was new input or the velocity reaches
/// zero").
#[derive(Debug, Clone, PartialEq)]
pub struct VelocityFilter {
    alpha: f64,
    decay: f64,
    value: Vec<f64>,
}

impl VelocityFilter {
    /// A filter of `n` values, `alpha` in (0, 1], `decay` >= 0 (units per second).
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for `alpha` outside (0, 1] or a negative `decay`.
    pub fn new(n: usize, alpha: f64, decay: f64) -> Result<Self> {
        check_alpha(alpha)?;
        if !(decay >= 0.0 && decay.is_finite()) {
            return Err(Error::InvalidParameter {
                what: "decay",
                value: decay,
                reason: "must be finite and >= 0",
            });
        }
        Ok(Self {
            alpha,
            decay,
            value: vec![0.0; n],
        })
    }

    /// One update with a target (`Some`) or without input (`None`, decay). Returns the
    /// filtered value.
    ///
    /// # Errors
    /// [`Error::WrongLength`]/[`Error::NotFinite`] for the target.
    pub fn update(&mut self, target: Option<&[f64]>, dt_s: f64) -> Result<&[f64]> {
        match target {
            Some(t) => {
                check_vector("velocity target", t, self.value.len())?;
                for (v, &t) in self.value.iter_mut().zip(t) {
                    *v = self.alpha * t + (1.0 - self.alpha) * *v;
                }
            }
            None => {
                let step = self.decay * dt_s;
                for v in &mut self.value {
                    *v = v.signum() * (v.abs() - step).max(0.0);
                }
            }
        }
        Ok(&self.value)
    }

    /// The current filtered value.
    pub fn value(&self) -> &[f64] {
        &self.value
    }
}

/// (2): `q_f(k+1) = alpha q_target(k) + (1 - alpha) q_f(k)` (the filtered quantity is the joint
/// angle; the thesis' text calls it a velocity). No decay: the joints stop at the target.
#[derive(Debug, Clone, PartialEq)]
pub struct JointTargetFilter {
    alpha: f64,
    value: Vec<f64>,
}

impl JointTargetFilter {
    /// Starts at `q0`.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for `alpha` outside (0, 1]; [`Error::NotFinite`] for `q0`.
    pub fn new(q0: &[f64], alpha: f64) -> Result<Self> {
        check_alpha(alpha)?;
        check_vector("q0", q0, q0.len())?;
        Ok(Self {
            alpha,
            value: q0.to_vec(),
        })
    }

    /// One update towards `target`.
    ///
    /// # Errors
    /// [`Error::WrongLength`]/[`Error::NotFinite`].
    pub fn update(&mut self, target: &[f64]) -> Result<&[f64]> {
        check_vector("joint target", target, self.value.len())?;
        for (v, &t) in self.value.iter_mut().zip(target) {
            *v = self.alpha * t + (1.0 - self.alpha) * *v;
        }
        Ok(&self.value)
    }

    /// The current filtered angles.
    pub fn value(&self) -> &[f64] {
        &self.value
    }

    /// Resets to `q` (e.g. after an e-stop).
    ///
    /// # Errors
    /// [`Error::WrongLength`]/[`Error::NotFinite`].
    pub fn reset(&mut self, q: &[f64]) -> Result<()> {
        check_vector("q", q, self.value.len())?;
        self.value.copy_from_slice(q);
        Ok(())
    }
}

fn check_alpha(alpha: f64) -> Result<()> {
    if alpha > 0.0 && alpha <= 1.0 {
        Ok(())
    } else {
        Err(Error::InvalidParameter {
            what: "alpha",
            value: alpha,
            reason: "the filter constant must be in (0, 1]",
        })
    }
}

/// Joint impedance control (3)-(6):
/// `e = q_target - q` (3), `e_dot = (e(k) - e(k-1)) / T` (4), `tau = K e + D e_dot` (5),
/// `tau_sat = tau_Jd + clamp(tau - tau_Jd, -tau_max, tau_max)` (6).
/// The saturation is the controller's torque-rate bound, not a safety limit on joint angles.
#[derive(Debug, Clone, PartialEq)]
pub struct JointImpedance {
    stiffness: Vec<f64>,
    damping: Vec<f64>,
    tau_max: Vec<f64>,
    prev_error: Vec<f64>,
    primed: bool,
}

impl JointImpedance {
    /// Gains per joint: `K` (N m/rad), `D` (N m s/rad), `tau_max` (N m), all >= 0.
    ///
    /// # Errors
    /// [`Error::WrongLength`] when the lengths differ, [`Error::InvalidParameter`] for negative
    /// or non-finite gains.
    pub fn new(stiffness: &[f64], damping: &[f64], tau_max: &[f64]) -> Result<Self> {
        let n = stiffness.len();
        check_vector("damping", damping, n)?;
        check_vector("tau_max", tau_max, n)?;
        for (what, v) in [
            ("stiffness", stiffness),
            ("damping", damping),
            ("tau_max", tau_max),
        ] {
            check_vector(what, v, n)?;
            if let Some(&bad) = v.iter().find(|x| **x < 0.0) {
                return Err(Error::InvalidParameter {
                    what,
                    value: bad,
                    reason: "gains must be >= 0",
                });
            }
        }
        Ok(Self {
            stiffness: stiffness.to_vec(),
            damping: damping.to_vec(),
            tau_max: tau_max.to_vec(),
            prev_error: vec![0.0; n],
            primed: false,
        })
    }

    /// One control tick: writes the saturated torques into `tau_out`. On the first tick the
    /// error derivative is 0 (no history yet).
    ///
    /// # Errors
    /// [`Error::WrongLength`]/[`Error::NotFinite`] for any input, [`Error::InvalidParameter`]
    /// for a non-positive period.
    pub fn update(
        &mut self,
        q_target: &[f64],
        q: &[f64],
        tau_jd: &[f64],
        period_s: f64,
        tau_out: &mut [f64],
    ) -> Result<()> {
        let n = self.stiffness.len();
        check_vector("q_target", q_target, n)?;
        check_vector("q", q, n)?;
        check_vector("tau_Jd", tau_jd, n)?;
        if tau_out.len() != n {
            return Err(Error::WrongLength {
                what: "tau_out",
                expected: n,
                actual: tau_out.len(),
            });
        }
        if !(period_s > 0.0 && period_s.is_finite()) {
            return Err(Error::InvalidParameter {
                what: "period_s",
                value: period_s,
                reason: "must be finite and > 0",
            });
        }
        for i in 0..n {
            let e = q_target[i] - q[i];
            let e_dot = if self.primed {
                (e - self.prev_error[i]) / period_s
            } else {
                0.0
            };
            self.prev_error[i] = e;
            let tau = self.stiffness[i] * e + self.damping[i] * e_dot;
            tau_out[i] = tau_jd[i] + (tau - tau_jd[i]).clamp(-self.tau_max[i], self.tau_max[i]);
        }
        self.primed = true;
        Ok(())
    }

    /// Forgets the error history (after a hold or e-stop).
    pub fn reset(&mut self) {
        self.primed = false;
        self.prev_error.iter_mut().for_each(|e| *e = 0.0);
    }
}

/// (7): `V(k) = (3 X(k) - 4 X(k-1) + X(k-2)) / (2 T)`, the second-order one-sided backward
/// difference (used for the Touch device's angular velocity). With fewer than three samples it
/// falls back to the first-order difference, and to zero for the first sample.
#[derive(Debug, Clone, PartialEq)]
pub struct BackwardDifference {
    history: [Vec<f64>; 2],
    samples: usize,
    out: Vec<f64>,
}

impl BackwardDifference {
    /// For `n`-vectors.
    pub fn new(n: usize) -> Self {
        Self {
            history: [vec![0.0; n], vec![0.0; n]],
            samples: 0,
            out: vec![0.0; n],
        }
    }

    /// Adds the sample `x(k)` taken `period_s` after the previous one; returns `V(k)`.
    ///
    /// # Errors
    /// [`Error::WrongLength`]/[`Error::NotFinite`]; [`Error::InvalidParameter`] for a
    /// non-positive period.
    pub fn update(&mut self, x: &[f64], period_s: f64) -> Result<&[f64]> {
        check_vector("sample", x, self.out.len())?;
        if !(period_s > 0.0 && period_s.is_finite()) {
            return Err(Error::InvalidParameter {
                what: "period_s",
                value: period_s,
                reason: "must be finite and > 0",
            });
        }
        let [h1, h2] = &mut self.history; // h1 = x(k-1), h2 = x(k-2)
        for i in 0..x.len() {
            self.out[i] = match self.samples {
                0 => 0.0,
                1 => (x[i] - h1[i]) / period_s,
                _ => (3.0 * x[i] - 4.0 * h1[i] + h2[i]) / (2.0 * period_s),
            };
            h2[i] = h1[i];
            h1[i] = x[i];
        }
        self.samples = (self.samples + 1).min(2);
        Ok(&self.out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn velocity_filter_follows_then_decays_to_zero() {
        let mut f = VelocityFilter::new(2, 0.5, 1.0).unwrap();
        assert_eq!(f.update(Some(&[1.0, -1.0]), 0.01).unwrap(), &[0.5, -0.5]);
        assert_eq!(f.update(Some(&[1.0, -1.0]), 0.01).unwrap(), &[0.75, -0.75]);
        // 0.75 at 1 unit/s: 75 ticks of 10 ms to zero, never overshooting.
        for _ in 0..74 {
            f.update(None, 0.01).unwrap();
        }
        assert!(f.value()[0] > 0.0 && f.value()[1] < 0.0);
        f.update(None, 0.01).unwrap();
        f.update(None, 0.01).unwrap();
        assert_eq!(f.value(), &[0.0, 0.0]);
        assert!(VelocityFilter::new(2, 0.0, 1.0).is_err());
        assert!(f.update(Some(&[f64::NAN, 0.0]), 0.01).is_err());
    }

    #[test]
    fn joint_filter_converges_geometrically() {
        let mut f = JointTargetFilter::new(&[0.0], 0.1).unwrap();
        for _ in 0..10 {
            f.update(&[1.0]).unwrap();
        }
        // 1 - 0.9^10
        assert!((f.value()[0] - (1.0 - 0.9f64.powi(10))).abs() < 1e-15);
    }

    #[test]
    fn impedance_matches_hand_computation_and_saturates_around_tau_jd() {
        let mut c = JointImpedance::new(&[100.0], &[10.0], &[5.0]).unwrap();
        let mut tau = [0.0];
        c.update(&[0.01], &[0.0], &[0.0], 0.001, &mut tau).unwrap();
        assert!((tau[0] - 1.0).abs() < 1e-12); // K e, no derivative yet
        c.update(&[0.01], &[0.005], &[0.0], 0.001, &mut tau)
            .unwrap();
        // e = 0.005, e_dot = (0.005 - 0.01)/0.001 = -5 -> 0.5 - 50 = -49.5 -> saturated at -5.
        assert!((tau[0] + 5.0).abs() < 1e-12);
        // Saturation is around tau_Jd.
        c.update(&[0.01], &[0.005], &[2.0], 0.001, &mut tau)
            .unwrap();
        assert!((tau[0] - (2.0 + (0.5 - 2.0))).abs() < 1e-12);
    }

    #[test]
    fn backward_difference_is_exact_for_quadratics() {
        // x(t) = t^2: the second-order formula gives 2t exactly.
        let mut d = BackwardDifference::new(1);
        let t = 0.01;
        let mut v = 0.0;
        for k in 0..5 {
            let tk = k as f64 * t;
            v = d.update(&[tk * tk], t).unwrap()[0];
        }
        assert!((v - 2.0 * 4.0 * t).abs() < 1e-12);
    }
}
