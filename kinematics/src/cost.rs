//! Haptic force cues (thesis 4.3): joint-limit cost (21), singularity cost (22), total (23),
//! and the force cue (24), with SPEC 4's corrections.

use crate::error::{Error, Result};
use crate::ik::pinv_transpose_apply;
use crate::manipulability::ActiveSet;
use crate::robot::Robot;
use crate::workspace::Workspace;

/// Gains of the cost functions and the force cue.
///
/// Deviations from the thesis, all deliberate (SPEC 4):
/// - `beta_j` and `beta_s` must be **negative** so the costs are negligible far from a limit or
///   singularity and grow near it (with positive betas they would explode far away).
/// - (22) uses `mu = sqrt(det(J J^T))`, not `J^T J` (singular for n > 6).
/// - (26) has `beta_j` where `beta_s` is meant and drops the chain-rule factor `mu`; here
///   `dh_s/dq = 2 alpha_s beta_s mu exp(beta_s mu^2) dmu/dq`.
/// - (25)'s extra factor `Delta H` is dropped; (24) gets a minus sign, `F = -k_f (J^+)^T dH/dq`,
///   so the cue points towards lower cost (a small tip step along it lowers H).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HapticCost {
    /// `alpha_j` of (21).
    pub alpha_j: f64,
    /// `beta_j` of (21), negative (1/rad^2). A prismatic joint's distance to its limits counts
    /// in radian-equivalents, metres over [`crate::PRISMATIC_M_PER_RAD`]: a PSM's insertion
    /// 1 cm from its end costs what a revolute joint 0.1 rad from its limit costs.
    pub beta_j: f64,
    /// `alpha_s` of (22).
    pub alpha_s: f64,
    /// `beta_s` of (22), negative.
    pub beta_s: f64,
    /// `k_f` of (24) (thesis: 0.5, 0.75, 1.0).
    pub k_f: f64,
}

impl Default for HapticCost {
    /// `beta_j = -50`: a joint 0.1 rad from a limit costs 0.61, 0.3 rad from it 0.011.
    /// `beta_s = -100`: mu = 0.015 costs 0.98, mu = 0.1 costs 0.37, mu = 0.3 costs 1e-4.
    fn default() -> Self {
        Self {
            alpha_j: 1.0,
            beta_j: -50.0,
            alpha_s: 1.0,
            beta_s: -100.0,
            k_f: 0.5,
        }
    }
}

/// The parts of the cost at one configuration.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CostTerms {
    /// Joint-limit cost `h_j` (21).
    pub joint_limits: f64,
    /// Singularity cost `h_s` (22).
    pub singularity: f64,
    /// `H = h_j + h_s` (23).
    pub total: f64,
    /// Manipulability used for `h_s`.
    pub manipulability: f64,
}

/// A force cue (24).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ForceCue {
    /// `-k_f (J^+)^T dH/dq`, 6 values `[fx fy fz tx ty tz]` in base axes.
    pub wrench: [f64; 6],
    /// The cost at this configuration.
    pub cost: CostTerms,
}

impl ForceCue {
    /// The linear part, sent to the haptic device (N, base axes).
    pub fn force(&self) -> [f64; 3] {
        [self.wrench[0], self.wrench[1], self.wrench[2]]
    }
}

impl HapticCost {
    /// The default gains for `robot`: `beta_s` divided by the square of
    /// [`Robot::manipulability_scale`], so a `dvrk-psm`'s `mu = 0.01` costs what a Panda's
    /// `mu = 0.1` does (0.37) instead of 0.99.
    pub fn for_robot(robot: &Robot) -> Self {
        let d = Self::default();
        let k = robot.manipulability_scale();
        Self {
            beta_s: d.beta_s / (k * k),
            ..d
        }
    }

    fn validate(&self) -> Result<()> {
        let bad = |what, value, reason| {
            Err(Error::InvalidParameter {
                what,
                value,
                reason,
            })
        };
        if !(self.beta_j < 0.0 && self.beta_j.is_finite()) {
            return bad("beta_j", self.beta_j, "must be negative (SPEC 4)");
        }
        if !(self.beta_s < 0.0 && self.beta_s.is_finite()) {
            return bad("beta_s", self.beta_s, "must be negative (SPEC 4)");
        }
        for (what, v) in [
            ("alpha_j", self.alpha_j),
            ("alpha_s", self.alpha_s),
            ("k_f", self.k_f),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return bad(what, v, "must be finite and >= 0");
            }
        }
        Ok(())
    }

    /// `H(q)` (23).
    ///
    /// # Errors
    /// Input errors, [`Error::InvalidParameter`] for non-negative betas.
    pub fn cost(&self, robot: &Robot, q: &[f64], ws: &mut Workspace) -> Result<f64> {
        Ok(self.terms(robot, q, ws)?.total)
    }

    /// `h_j`, `h_s` and `H` (21)-(23).
    ///
    /// # Errors
    /// As [`HapticCost::cost`].
    pub fn terms(&self, robot: &Robot, q: &[f64], ws: &mut Workspace) -> Result<CostTerms> {
        self.validate()?;
        let mu = robot.manipulability(q, ws)?;
        Ok(self.terms_with_mu(robot, q, mu))
    }

    fn terms_with_mu(&self, robot: &Robot, q: &[f64], mu: f64) -> CostTerms {
        let hj: f64 = q
            .iter()
            .zip(robot.limits())
            .zip(robot.joint_kinds())
            .map(|((&qi, l), k)| {
                let (a, b) = ((qi - l.lower) / k.per_rad(), (l.upper - qi) / k.per_rad());
                (self.beta_j * a * a).exp() + (self.beta_j * b * b).exp()
            })
            .sum::<f64>()
            * self.alpha_j;
        let hs = self.alpha_s * (self.beta_s * mu * mu).exp();
        CostTerms {
            joint_limits: hj,
            singularity: hs,
            total: hj + hs,
            manipulability: mu,
        }
    }

    /// `dH/dq` into `out` (analytic: (21) differentiated per joint, (26) corrected); returns
    /// the cost terms.
    ///
    /// # Errors
    /// As [`HapticCost::cost`], plus [`Error::WrongLength`] for `out`.
    pub fn gradient(
        &self,
        robot: &Robot,
        q: &[f64],
        ws: &mut Workspace,
        out: &mut [f64],
    ) -> Result<CostTerms> {
        self.validate()?;
        let mu = robot.manipulability_gradient(q, ActiveSet::all(robot.dof()), ws, out)?;
        let terms = self.terms_with_mu(robot, q, mu);
        let ks = 2.0 * self.alpha_s * self.beta_s * mu * (self.beta_s * mu * mu).exp();
        let joints = robot.limits().iter().zip(robot.joint_kinds());
        for ((o, &qi), (l, k)) in out.iter_mut().zip(q).zip(joints) {
            // In radian-equivalents a = (q - lower) / s; d/dq = (1/s) d/da.
            let s = k.per_rad();
            let a = (qi - l.lower) / s;
            let b = (l.upper - qi) / s;
            let dhj = 2.0
                * self.beta_j
                * (a * (self.beta_j * a * a).exp() - b * (self.beta_j * b * b).exp())
                / s;
            *o = self.alpha_j * dhj + ks * *o;
        }
        Ok(terms)
    }

    /// The force cue (24): `F = -k_f (J^+)^T dH/dq` with `J^+ = J^T (J J^T)^-1` (damped by
    /// 1e-6 so it stays finite at a singularity, where the cue is largest).
    ///
    /// # Errors
    /// As [`HapticCost::gradient`].
    pub fn force_cue(&self, robot: &Robot, q: &[f64], ws: &mut Workspace) -> Result<ForceCue> {
        let mut g = std::mem::take(&mut ws.q_d);
        let terms = self.gradient(robot, q, ws, &mut g);
        let result = terms.map(|cost| {
            // ws.jacobian holds J(q) from the gradient computation.
            let w = pinv_transpose_apply(ws, &g, 1e-6).unwrap_or([0.0; 6]);
            ForceCue {
                wrench: w.map(|x| -self.k_f * x),
                cost,
            }
        });
        ws.q_d = g;
        result
    }
}
