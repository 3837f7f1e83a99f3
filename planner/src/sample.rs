//! Random plans drawn the way a user makes them on the plan page: the distribution that the
//! validator's property test, held-out evaluation plans and synthetic demonstrations share.
//!
//! A draw starts from [`Plan::default_plan`] (its cell, pad, calibration and needle; or from
//! another base plan, [`PlanDistribution::draw_from`]) and then,
//! as a user would on the page:
//! - draws an incision anywhere on the pad: its centre uniform on the pad, its direction
//!   uniform in [0, 2 pi), its length uniform in `incision_length_cm`, redrawn until both ends
//!   lie on the pad (this is the page's own constraint, not a validation finding);
//! - picks which side the insertions go (`insert_on_left`, fair coin);
//! - sets the bite (distance of insertion and exit from the incision, each side) uniform in
//!   `bite_cm` (the page's field allows 0.1 to 3 cm; a bite the needle cannot span is then a
//!   validation finding) and the stitch count uniform in `stitches` (stitches equidistant
//!   along the incision, as the page's count field places them);
//! - drags every insertion and exit point by up to `drag_cm` in x and y;
//! - moves the needle stand by up to `stand_offset_m` in x and y and turns it by up to
//!   `stand_yaw_rad` about the vertical.
//!
//! Draws are reproducible: [`PlanDistribution::draw`] of the same seed gives the same plan.

use crate::plan::Plan;

/// A small, fast, seeded generator (SplitMix64): reproducible across platforms and releases,
/// which a library `Rng` does not promise.
#[derive(Debug, Clone)]
pub struct SplitMix(u64);

impl SplitMix {
    /// A generator seeded `seed`.
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Uniform integer in [lo, hi] (inclusive).
    pub fn int(&mut self, lo: usize, hi: usize) -> usize {
        lo + (self.next_u64() % ((hi - lo + 1) as u64)) as usize
    }
}

/// The distribution of plans a user can make on the plan page (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanDistribution {
    /// Incision length range (cm).
    pub incision_length_cm: (f64, f64),
    /// Stitch count range (inclusive).
    pub stitches: (usize, usize),
    /// Bite range, each side of the incision (cm).
    pub bite_cm: (f64, f64),
    /// Largest drag of each stitch point in x and y (cm).
    pub drag_cm: f64,
    /// Largest move of the needle stand in x and y (m).
    pub stand_offset_m: f64,
    /// Largest turn of the needle stand about the vertical (rad).
    pub stand_yaw_rad: f64,
}

impl Default for PlanDistribution {
    /// The plan page's limits: 1-12 stitches, bites of 0.1-3 cm (the page's bite field), an
    /// incision of 2-11 cm anywhere on the 12 x 8 cm pad, points dragged by up to 1.5 mm,
    /// the stand moved by up to 1 cm and 15 degrees.
    fn default() -> Self {
        Self {
            incision_length_cm: (2.0, 11.0),
            stitches: (1, 12),
            bite_cm: (0.1, 3.0),
            drag_cm: 0.15,
            stand_offset_m: 0.01,
            stand_yaw_rad: 15f64.to_radians(),
        }
    }
}

impl PlanDistribution {
    /// One plan drawn from the distribution with `seed` (not validated: the caller keeps
    /// those that validate).
    pub fn draw(&self, seed: u64) -> Plan {
        self.draw_bite(&Plan::default_plan(), seed, None)
    }

    /// One plan drawn as [`PlanDistribution::draw`] draws it, but from `base` instead of the
    /// default plan: its cell, pad, calibration and needle (e.g.
    /// [`Plan::default_plan_for`]`("dvrk-psm")`). `draw(seed)` is `draw_from(&default, seed)`.
    pub fn draw_from(&self, base: &Plan, seed: u64) -> Plan {
        self.draw_bite(base, seed, None)
    }

    /// The plan [`PlanDistribution::draw`] draws with `seed`, but with the bite (each side of
    /// the incision, before the points are dragged) set to `bite_cm` instead of drawn: for a
    /// caller that spreads the bites of a set of plans over their range itself (a stratified
    /// draw), such as the demonstration sessions. Everything else is drawn as `draw` draws it.
    pub fn draw_with_bite(&self, seed: u64, bite_cm: f64) -> Plan {
        self.draw_bite(&Plan::default_plan(), seed, Some(bite_cm))
    }

    fn draw_bite(&self, base: &Plan, seed: u64, bite_cm: Option<f64>) -> Plan {
        let mut rng = SplitMix::new(seed);
        let mut plan = base.clone();
        let (w, h) = (plan.tissue.width_cm, plan.tissue.height_cm);
        // The incision: redrawn until it lies on the pad (at most 1000 tries; the fallback is
        // the default incision, which always does).
        for _ in 0..1000 {
            let c = [rng.range(0.0, w), rng.range(0.0, h)];
            let a = rng.range(0.0, std::f64::consts::TAU);
            let len = rng.range(self.incision_length_cm.0, self.incision_length_cm.1);
            let d = [a.cos() * len / 2.0, a.sin() * len / 2.0];
            let start = [c[0] - d[0], c[1] - d[1]];
            let end = [c[0] + d[0], c[1] + d[1]];
            if plan.on_tissue(start) && plan.on_tissue(end) {
                plan.incision.start_cm = start;
                plan.incision.end_cm = end;
                break;
            }
        }
        plan.insert_on_left = rng.uniform() < 0.5;
        // Drawn even when it is given, so the rest of the draw is the same.
        let drawn = rng.range(self.bite_cm.0, self.bite_cm.1);
        plan.bite_cm = bite_cm.unwrap_or(drawn);
        let n = rng.int(
            self.stitches.0.max(1),
            self.stitches.1.max(self.stitches.0.max(1)),
        );
        // Cannot fail: the incision has a length of at least `incision_length_cm.0`.
        let _ = plan.set_count(n);
        for s in &mut plan.stitches {
            for v in s.insertion_cm.iter_mut().chain(s.exit_cm.iter_mut()) {
                *v += rng.range(-self.drag_cm, self.drag_cm);
            }
        }
        let r = self.stand_offset_m;
        plan.needle.stand.position_m[0] += rng.range(-r, r);
        plan.needle.stand.position_m[1] += rng.range(-r, r);
        plan.needle.stand.rpy_rad[2] += rng.range(-self.stand_yaw_rad, self.stand_yaw_rad);
        plan
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_are_reproducible_and_stay_inside_the_page_limits() {
        let d = PlanDistribution::default();
        let base = Plan::default_plan();
        let mut counts = [0usize; 13];
        for seed in 0..300 {
            let p = d.draw(seed);
            assert_eq!(p, d.draw(seed));
            assert!(p.on_tissue(p.incision.start_cm) && p.on_tissue(p.incision.end_cm));
            let len = p.incision.length_cm();
            assert!((2.0..=11.0).contains(&len), "{len}");
            assert!((1..=12).contains(&p.stitches.len()));
            counts[p.stitches.len()] += 1;
            assert!((0.1..=3.0).contains(&p.bite_cm));
            for k in 0..2 {
                let moved = p.needle.stand.position_m[k] - base.needle.stand.position_m[k];
                assert!(moved.abs() <= 0.01);
            }
            let turned = p.needle.stand.rpy_rad[2] - base.needle.stand.rpy_rad[2];
            assert!(turned.abs() <= 15f64.to_radians());
        }
        // Every count is drawn.
        assert!(counts[1..].iter().all(|c| *c > 0), "{counts:?}");
        assert_ne!(d.draw(1), d.draw(2));
    }

    /// A given bite changes the bite and nothing else of the draw.
    #[test]
    fn a_given_bite_changes_only_the_bite() {
        let d = PlanDistribution::default();
        for seed in 0..50 {
            let (a, b) = (d.draw(seed), d.draw_with_bite(seed, 0.37));
            assert!((b.bite_cm - 0.37).abs() < 1e-15);
            assert_eq!(a.incision, b.incision);
            assert_eq!(a.needle, b.needle);
            assert_eq!(a.stitches.len(), b.stitches.len());
            // Each stitch point is its own point moved by the same drag: the bite moved it by
            // the difference of the bites along the stitch's normal.
            let shift = (b.bite_cm - a.bite_cm).abs();
            for (sa, sb) in a.stitches.iter().zip(&b.stitches) {
                let moved = (sa.insertion_cm[0] - sb.insertion_cm[0])
                    .hypot(sa.insertion_cm[1] - sb.insertion_cm[1]);
                assert!(
                    (moved - shift).abs() < 1e-9,
                    "seed {seed}: {moved} vs {shift}"
                );
            }
        }
    }
}
