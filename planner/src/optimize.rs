//! Plan optimisation after Thananjeyan et al. (ISMR 2019): move each stitch along the incision
//! and turn its bite within bounds so the arms' summed haptic cost `H` (21)-(23) at the stitch's
//! poses drops, keeping every geometric rule (spacing >= 3 mm, opposite sides, on the tissue).

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::plan::{Plan, Stitch, v2};
use crate::reach::{CellKinematics, ReachSettings};
use crate::validate::check_geometry;

/// Bounds and resolution of the search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OptimizeSettings {
    /// Largest shift of a stitch along the incision (cm).
    pub max_shift_cm: f64,
    /// Shift step (cm).
    pub shift_step_cm: f64,
    /// Largest turn of a bite about its centre (rad).
    pub max_turn_rad: f64,
    /// Turn step (rad).
    pub turn_step_rad: f64,
    /// How poses are solved and scored. The default scores what the motion planner meets: one
    /// IK from the home configuration per pose, chained within the stitch, no null-space
    /// refinement, so the cost reflects the stitch's geometry rather than the solver's luck.
    pub reach: ReachSettings,
}

impl Default for OptimizeSettings {
    /// Shifts up to 2.5 mm in 0.5 mm steps, turns up to 15 degrees in 5 degree steps; the
    /// cost of the redundant arms ([`ReachSettings::default`]).
    fn default() -> Self {
        Self::for_robot("panda-wrist")
    }
}

impl OptimizeSettings {
    /// The default search, with the cost and thresholds of a cell of `robot`
    /// ([`ReachSettings::for_robot`]: a PSM's singularity cost is scaled to its manipulability).
    pub fn for_robot(robot: &str) -> Self {
        Self {
            max_shift_cm: 0.25,
            shift_step_cm: 0.05,
            max_turn_rad: 15f64.to_radians(),
            turn_step_rad: 5f64.to_radians(),
            reach: ReachSettings {
                starts: 1,
                refine_iterations: 0,
                ..ReachSettings::for_robot(robot)
            },
        }
    }
}

/// Before/after of one stitch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct StitchCost {
    /// Stitch index.
    pub stitch: usize,
    /// Summed `H` of the stitch's poses before (infinite when a pose is unreachable: `null`
    /// in JSON).
    #[cfg_attr(feature = "openapi", schema(value_type = Option<f64>))]
    pub before: f64,
    /// ... and after.
    #[cfg_attr(feature = "openapi", schema(value_type = Option<f64>))]
    pub after: f64,
    /// Shift chosen along the incision (cm).
    pub shift_cm: f64,
    /// Turn chosen (rad, counter-clockwise in the image as drawn with y down).
    pub turn_rad: f64,
}

/// The optimised plan and the cost table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Optimized {
    /// The improved plan.
    pub plan: Plan,
    /// Per stitch.
    pub costs: Vec<StitchCost>,
    /// Sum of `before` over the stitches.
    pub before_total: f64,
    /// Sum of `after` over the stitches.
    pub after_total: f64,
}

fn cost_of(cell: &mut CellKinematics, plan: &Plan, i: usize, s: &Stitch) -> Result<f64> {
    let home = cell.robot().home().to_vec();
    let mut seeds = [home.clone(), home];
    Ok(cell
        .stitch_reach(plan, i, s, &mut seeds)?
        .map_or(f64::INFINITY, |r| r.cost))
}

fn moved(plan: &Plan, s: &Stitch, shift_cm: f64, turn_rad: f64) -> Stitch {
    let dir = plan.incision.direction().unwrap_or_default();
    let c = v2(s.centre_cm()) + dir * shift_cm;
    let (sn, cs) = turn_rad.sin_cos();
    let rot = |p: [f64; 2]| {
        let d = v2(p) - v2(s.centre_cm());
        let r = nalgebra::Vector2::new(cs * d.x - sn * d.y, sn * d.x + cs * d.y) + c;
        [r.x, r.y]
    };
    Stitch {
        insertion_cm: rot(s.insertion_cm),
        exit_cm: rot(s.exit_cm),
    }
}

fn steps(max: f64, step: f64) -> Vec<f64> {
    if !(max > 0.0 && step > 0.0) {
        return vec![0.0];
    }
    let k = (max / step + 1e-9).floor() as i64;
    // Zero first, so ties keep the stitch where it is.
    std::iter::once(0.0)
        .chain((1..=k).flat_map(|i| [i as f64 * step, -(i as f64) * step]))
        .collect()
}

/// Optimises the stitches one at a time, in order (each stitch's cost depends only on its own
/// poses; the spacing rule couples neighbours, so later stitches see earlier moves): every
/// (shift, turn) on the grid that keeps the plan's geometric diagnostics from growing is scored,
/// the cheapest kept. A stitch never gets worse: its original placement is a candidate.
///
/// # Errors
/// [`crate::Error::Kinematics`] for an unknown robot, kinematics input errors.
pub fn optimize(plan: &Plan, settings: &OptimizeSettings) -> Result<Optimized> {
    let mut cell = CellKinematics::new(plan, settings.reach)?;
    let mut out = plan.clone();
    let shifts = steps(settings.max_shift_cm, settings.shift_step_cm);
    let turns = steps(settings.max_turn_rad, settings.turn_step_rad);
    let mut costs = Vec::with_capacity(plan.stitches.len());
    for i in 0..plan.stitches.len() {
        let orig = out.stitches[i];
        let before = cost_of(&mut cell, &out, i, &orig)?;
        let base_diags = check_geometry(&out).len();
        let mut best = (before, 0.0, 0.0, orig);
        for &ds in &shifts {
            for &dt in &turns {
                if ds == 0.0 && dt == 0.0 {
                    continue;
                }
                let cand = moved(&out, &orig, ds, dt);
                out.stitches[i] = cand;
                let ok = check_geometry(&out).len() <= base_diags;
                out.stitches[i] = orig;
                if !ok {
                    continue;
                }
                let c = cost_of(&mut cell, &out, i, &cand)?;
                if c < best.0 - 1e-12 {
                    best = (c, ds, dt, cand);
                }
            }
        }
        out.stitches[i] = best.3;
        costs.push(StitchCost {
            stitch: i,
            before,
            after: best.0,
            shift_cm: best.1,
            turn_rad: best.2,
        });
    }
    Ok(Optimized {
        plan: out,
        before_total: costs.iter().map(|c| c.before).sum(),
        after_total: costs.iter().map(|c| c.after).sum(),
        costs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn candidate_grid() {
        assert_eq!(steps(0.25, 0.1), vec![0.0, 0.1, -0.1, 0.2, -0.2]);
        assert_eq!(steps(0.0, 0.1), vec![0.0]);
        let plan = Plan::default_plan();
        let s = plan.stitches[0];
        // A pure shift moves both points along the incision (image x here).
        let m = moved(&plan, &s, 0.2, 0.0);
        assert!((m.insertion_cm[0] - 1.7).abs() < 1e-12 && (m.exit_cm[0] - 1.7).abs() < 1e-12);
        // A quarter turn lays the bite along the incision, about the centre (1.5, 4).
        let m = moved(&plan, &s, 0.0, std::f64::consts::FRAC_PI_2);
        assert!((m.insertion_cm[0] - 1.0).abs() < 1e-12 && (m.insertion_cm[1] - 4.0).abs() < 1e-12);
        assert!((m.bite_cm() - s.bite_cm()).abs() < 1e-12);
    }

    #[test]
    fn optimisation_lowers_cost_and_keeps_the_rules() {
        let plan = Plan::default_plan();
        let settings = OptimizeSettings::default();
        let o = optimize(&plan, &settings).unwrap();
        assert!(check_geometry(&o.plan).is_empty());
        assert!(o.after_total <= o.before_total);
        for (c, (a, b)) in o
            .costs
            .iter()
            .zip(o.plan.stitches.iter().zip(&plan.stitches))
        {
            assert!(c.after <= c.before, "{c:?}");
            assert!(c.shift_cm.abs() <= settings.max_shift_cm + 1e-12);
            assert!(c.turn_rad.abs() <= settings.max_turn_rad + 1e-12);
            // Bite length unchanged; centre moved by exactly the reported shift along x.
            assert!((a.bite_cm() - b.bite_cm()).abs() < 1e-9);
            assert!((a.centre_cm()[0] - b.centre_cm()[0] - c.shift_cm).abs() < 1e-9);
        }
        // The reported costs are what an independent evaluation of each placement gives.
        let mut cell = CellKinematics::new(&o.plan, settings.reach).unwrap();
        for c in &o.costs {
            let again = cost_of(&mut cell, &o.plan, c.stitch, &o.plan.stitches[c.stitch]).unwrap();
            assert!((again - c.after).abs() < 1e-9, "{again} vs {c:?}");
        }
    }
}
