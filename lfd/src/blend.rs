//! The kinematic feedback blend of thesis §5.4, equations (32)-(33), and its grasp logic.
//!
//! `q_final = w q_LfD + (1 - w) q_ref` (32) with `w = -1 + 2 / (1 + exp(-k exp(d)))` (33) and
//! `d = ||q_current - q_ref_active||` (Euclidean, radians). Implemented exactly as written. Note
//! that `w = tanh(k e^d / 2)`, so for `d >= 0` the weight lies in `[tanh(k / 2), 1)`: it never
//! reaches 0, and `k` must be small for the reference to dominate near it (k = 0.1 gives
//! w(0) = 0.05). The grasp logic has two references: "open" is active until the arm is within
//! `tolerance` of it, then "close" stays active (latched) until [`GraspFeedback::reset`].
//! Nothing here allocates after construction.

use crate::{Error, Result};

/// The blend weight (33): `w = -1 + 2 / (1 + exp(-k exp(d)))`.
pub fn blend_weight(k: f64, d: f64) -> f64 {
    -1.0 + 2.0 / (1.0 + (-k * d.exp()).exp())
}

/// Euclidean distance between two joint vectors.
pub fn joint_distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

/// The blend (32) into `out`: `out = w q_lfd + (1 - w) q_ref`.
///
/// # Errors
/// [`Error::WrongLength`] when the slices differ in length.
pub fn blend(w: f64, q_lfd: &[f64], q_ref: &[f64], out: &mut [f64]) -> Result<()> {
    for (what, len) in [("q_ref", q_ref.len()), ("out", out.len())] {
        if len != q_lfd.len() {
            return Err(Error::WrongLength {
                what,
                expected: q_lfd.len(),
                actual: len,
            });
        }
    }
    for ((o, l), r) in out.iter_mut().zip(q_lfd).zip(q_ref) {
        *o = w * l + (1.0 - w) * r;
    }
    Ok(())
}

/// Which grasp reference is active.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GraspReference {
    /// Opening the grasper: active until reached.
    Open,
    /// Closing the grasper: active once "open" was reached.
    Close,
}

/// What one [`GraspFeedback::step`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlendStep {
    /// Reference used for this step.
    pub active: GraspReference,
    /// Distance `d` from the current joints to it.
    pub distance: f64,
    /// Weight `w` (33).
    pub weight: f64,
    /// True on the step where "open" was reached and "close" became active.
    pub switched: bool,
}

/// The two-reference grasp feedback loop of Figure 34.
#[derive(Debug, Clone)]
pub struct GraspFeedback {
    open: Vec<f64>,
    close: Vec<f64>,
    k: f64,
    tolerance: f64,
    active: GraspReference,
}

impl GraspFeedback {
    /// A loop with the "open" and "close" reference joints, scaling constant `k` and switching
    /// tolerance (radians, on `d`).
    ///
    /// # Errors
    /// [`Error::WrongLength`] when the references differ in length.
    pub fn new(open: Vec<f64>, close: Vec<f64>, k: f64, tolerance: f64) -> Result<Self> {
        if open.len() != close.len() {
            return Err(Error::WrongLength {
                what: "close reference",
                expected: open.len(),
                actual: close.len(),
            });
        }
        Ok(GraspFeedback {
            open,
            close,
            k,
            tolerance,
            active: GraspReference::Open,
        })
    }

    /// The active reference.
    pub fn active(&self) -> GraspReference {
        self.active
    }

    /// Back to the "open" reference.
    pub fn reset(&mut self) {
        self.active = GraspReference::Open;
    }

    /// One tick: picks the active reference (switching from "open" to "close" once
    /// `d <= tolerance`), computes `d` and `w` against it, and writes (32) into `out`.
    ///
    /// # Errors
    /// [`Error::WrongLength`] when a slice does not match the references' length.
    pub fn step(&mut self, q_current: &[f64], q_lfd: &[f64], out: &mut [f64]) -> Result<BlendStep> {
        let n = self.open.len();
        for (what, len) in [
            ("q_current", q_current.len()),
            ("q_lfd", q_lfd.len()),
            ("out", out.len()),
        ] {
            if len != n {
                return Err(Error::WrongLength {
                    what,
                    expected: n,
                    actual: len,
                });
            }
        }
        let mut switched = false;
        if self.active == GraspReference::Open
            && joint_distance(q_current, &self.open) <= self.tolerance
        {
            self.active = GraspReference::Close;
            switched = true;
        }
        let reference = match self.active {
            GraspReference::Open => &self.open,
            GraspReference::Close => &self.close,
        };
        let distance = joint_distance(q_current, reference);
        let weight = blend_weight(self.k, distance);
        blend(weight, q_lfd, reference, out)?;
        Ok(BlendStep {
            active: self.active,
            distance,
            weight,
            switched,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Hand-computed: k = 0.5, d = 0 -> w = -1 + 2 / (1 + e^-0.5) = 0.244918662403709;
    /// k = 0.1, d = 1 -> k e = 0.271828182845905, w = -1 + 2 / (1 + e^-0.2718...) = 0.1350833...
    #[test]
    fn weight_against_hand_values() {
        let cases = [
            (0.5, 0.0, 0.244_918_662_403_709_1),
            (0.1, 0.0, 0.049_958_374_957_880_3),
            (0.1, 1.0, 0.135_083_332_039_310_8),
            (1.0, 2.0, 0.998_764_805_345_682_1),
        ];
        for (k, d, want) in cases {
            let w = blend_weight(k, d);
            assert!((w - want).abs() < 1e-12, "k={k} d={d}: {w} vs {want}");
            // The identity w = tanh(k e^d / 2).
            assert!((w - (k * f64::exp(d) / 2.0).tanh()).abs() < 1e-14);
        }
    }

    #[test]
    fn blend_against_hand_values() {
        // w = 0.25: 0.25 * [1, 2] + 0.75 * [3, -2] = [2.5, -1].
        let mut out = [0.0; 2];
        blend(0.25, &[1.0, 2.0], &[3.0, -2.0], &mut out).unwrap();
        assert_eq!(out, [2.5, -1.0]);
        assert!(blend(0.5, &[1.0], &[1.0, 2.0], &mut out).is_err());
    }

    proptest! {
        #[test]
        fn weight_in_range_and_monotone(k in 0.001f64..5.0, d in 0.0f64..3.0, dd in 1e-6f64..1.0) {
            let w = blend_weight(k, d);
            prop_assert!(w >= (k / 2.0).tanh() - 1e-15);
            prop_assert!(w <= 1.0);
            let w2 = blend_weight(k, d + dd);
            prop_assert!(w2 >= w, "w({}) = {} < w({}) = {}", d + dd, w2, d, w);
        }
    }

    #[test]
    fn weight_strictly_below_one_for_moderate_distance() {
        // Strict: for k e^d small enough that tanh does not round to 1 in f64.
        for d in [0.0, 0.5, 1.0, 2.0] {
            assert!(blend_weight(0.5, d) < 1.0);
        }
        assert!((blend_weight(0.5, 0.0) - (0.25f64).tanh()).abs() < 1e-15);
    }

    #[test]
    fn reference_switch_open_then_close_latched() {
        let open = vec![0.0, 0.0];
        let close = vec![1.0, 0.0];
        let mut fb = GraspFeedback::new(open, close, 0.1, 0.01).unwrap();
        let mut out = [0.0; 2];
        // Far from "open": stays on open.
        let s = fb.step(&[0.5, 0.0], &[0.5, 0.0], &mut out).unwrap();
        assert_eq!((s.active, s.switched), (GraspReference::Open, false));
        assert!((s.distance - 0.5).abs() < 1e-15);
        // Within tolerance of "open": switches, and d is measured to "close".
        let s = fb.step(&[0.005, 0.0], &[0.0, 0.0], &mut out).unwrap();
        assert_eq!((s.active, s.switched), (GraspReference::Close, true));
        assert!((s.distance - 0.995).abs() < 1e-12);
        let w = blend_weight(0.1, 0.995);
        assert!((out[0] - (1.0 - w)).abs() < 1e-15);
        // Moving away from "open" again does not switch back.
        let s = fb.step(&[-3.0, 0.0], &[0.0, 0.0], &mut out).unwrap();
        assert_eq!((s.active, s.switched), (GraspReference::Close, false));
        fb.reset();
        assert_eq!(fb.active(), GraspReference::Open);
    }
}
