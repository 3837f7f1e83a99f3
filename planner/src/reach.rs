//! Reachability: IK of the poses each stitch needs, for the arm assigned to each, with the
//! manipulability and haptic cost `H` (21)-(23) of the solutions.

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};
use suture_kinematics::{HapticCost, PositionIk, Robot, Workspace};

/// How far inside the joint limits planned configurations stay (rad). A plan that sits exactly
/// on a limit (the instrument's wrist at +-90 degrees during some inserts) leaves no room: a
/// learned model of it overshoots the limit by a little and is refused, and the blend of
/// model and plan, tracked by the arm's dynamics, trips the control loop's limit stop.
pub const PLAN_LIMIT_MARGIN_RAD: f64 = 0.03;

use crate::error::Result;
use crate::geometry::{StitchGeometry, needle_from_grasp, to_transform};
use crate::plan::{Arm, Plan, Stitch};
use crate::validate::{Code, Diagnostic};

/// Thresholds and solvers of the reachability check.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReachSettings {
    /// Minimum manipulability at every pose (thesis Algorithm 2: 0.015).
    pub min_manipulability: f64,
    /// Maximum haptic cost `H` at every pose.
    pub max_cost: f64,
    /// How far past the exit the pull-out turns the needle after its tail reaches the exit (rad).
    pub pull_out_margin_rad: f64,
    /// The IK solver.
    pub ik: PositionIk,
    /// IK starts per pose: the given seed, then the robot's home, then deterministic random
    /// configurations; the lowest-cost solution wins.
    pub starts: usize,
    /// Null-space descent steps on `H` after IK (0: take the first IK solution as it is).
    pub refine_iterations: usize,
    /// The cost function.
    pub cost: HapticCost,
}

impl Default for ReachSettings {
    /// `mu >= 0.015`, `H <= 1` (with the default gains a joint 0.1 rad from its limit alone costs
    /// 0.61, and mu = 0.015 alone costs 0.98), 15 degrees of pull-out margin.
    fn default() -> Self {
        Self {
            min_manipulability: 0.015,
            max_cost: 1.0,
            pull_out_margin_rad: 15f64.to_radians(),
            ik: PositionIk {
                limit_margin_rad: PLAN_LIMIT_MARGIN_RAD,
                ..PositionIk::default()
            },
            refine_iterations: 40,
            starts: 4,
            cost: HapticCost::default(),
        }
    }
}

impl ReachSettings {
    /// The settings for a cell of `robot` (a built-in name): [`ReachSettings::default`], with
    /// the manipulability threshold scaled by the robot's
    /// [`Robot::manipulability_scale`] and the cost [`HapticCost::for_robot`] (a `dvrk-psm`:
    /// `mu >= 0.0015`, `beta_s = -10000`). An unknown name keeps the defaults (validation then
    /// reports the robot).
    pub fn for_robot(robot: &str) -> Self {
        let mut s = Self::default();
        if let Ok(r) = Robot::builtin(robot) {
            s.min_manipulability *= r.manipulability_scale();
            s.cost = HapticCost::for_robot(&r);
        }
        s
    }
}

/// Which pose of a stitch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseName {
    /// The primary's jaw on the needle on its stand.
    StandGrasp,
    /// The needle tip touching the insertion point.
    InsertStart,
    /// The needle driven through, tip past the exit point.
    InsertEnd,
    /// The secondary's jaw on the needle near its tip, where the insert left it.
    PullOutStart,
    /// The needle turned out of the tissue, tail past the exit point.
    PullOutEnd,
}

impl PoseName {
    /// The snake_case name.
    pub fn as_str(self) -> &'static str {
        match self {
            PoseName::StandGrasp => "stand_grasp",
            PoseName::InsertStart => "insert_start",
            PoseName::InsertEnd => "insert_end",
            PoseName::PullOutStart => "pull_out_start",
            PoseName::PullOutEnd => "pull_out_end",
        }
    }
}

/// The IK result for one pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseReport {
    /// Which pose.
    pub pose: PoseName,
    /// Which arm.
    pub arm: Arm,
    /// Whether IK converged inside the joint limits.
    pub reached: bool,
    /// Remaining position error (m).
    pub position_error_m: f64,
    /// Remaining orientation error (rad).
    pub orientation_error_rad: f64,
    /// Manipulability at the solution.
    pub manipulability: f64,
    /// Haptic cost `H` at the solution.
    pub cost: f64,
    /// The joint angles (rad).
    pub q: Vec<f64>,
}

/// The poses of one stitch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StitchReach {
    /// Stitch index.
    pub stitch: usize,
    /// Insert start/end (driver), pull-out start/end (receiver).
    pub poses: Vec<PoseReport>,
    /// Sum of `H` over the poses (infinite when one is unreachable).
    pub cost: f64,
}

/// The dual-arm cell's kinematics for one plan: the robot model, one workspace per arm and the
/// base poses.
#[derive(Debug)]
pub struct CellKinematics {
    robot: Robot,
    ws: Workspace,
    base_from_world: [Isometry3<f64>; 2],
    settings: ReachSettings,
}

/// One IK result before it is reported.
#[derive(Debug, Clone)]
struct Solved {
    q: Vec<f64>,
    reached: bool,
    position_error_m: f64,
    orientation_error_rad: f64,
}

fn idx(arm: Arm) -> usize {
    match arm {
        Arm::Primary => 0,
        Arm::Secondary => 1,
    }
}

impl CellKinematics {
    /// The cell of a plan.
    ///
    /// # Errors
    /// [`crate::Error::Kinematics`] for an unknown robot name.
    pub fn new(plan: &Plan, settings: ReachSettings) -> Result<Self> {
        let robot = Robot::builtin(&plan.cell.robot)?;
        let ws = robot.workspace();
        Ok(Self {
            robot,
            ws,
            base_from_world: [
                plan.cell.primary_base.to_isometry().inverse(),
                plan.cell.secondary_base.to_isometry().inverse(),
            ],
            settings,
        })
    }

    /// The robot model (both arms).
    pub fn robot(&self) -> &Robot {
        &self.robot
    }

    /// The settings.
    pub fn settings(&self) -> &ReachSettings {
        &self.settings
    }

    /// `base_from_world` of an arm.
    pub fn base_from_world(&self, arm: Arm) -> &Isometry3<f64> {
        &self.base_from_world[idx(arm)]
    }

    /// Local IK (whatever `ik` says, typically no restarts) of a base-frame target from `seed`;
    /// true when converged inside the limits.
    pub fn solve_with(
        &mut self,
        ik: &PositionIk,
        base_from_tip: &suture_kinematics::Transform,
        seed: &[f64],
        q_out: &mut [f64],
    ) -> bool {
        ik.solve(&self.robot, &mut self.ws, base_from_tip, seed, q_out)
            .is_ok()
            && self.robot.check_limits(q_out).is_ok()
    }

    /// The arm's tip pose in the world for joint angles `q` (forward kinematics).
    ///
    /// # Errors
    /// Kinematics input errors (length, non-finite).
    pub fn tip_in_world(&mut self, arm: Arm, q: &[f64]) -> Result<Isometry3<f64>> {
        let base_from_tip = crate::geometry::to_isometry(self.robot.forward(q, &mut self.ws)?);
        Ok(self.base_from_world[idx(arm)].inverse() * base_from_tip)
    }

    /// Solves IK for a world tip pose from `seed` into `q_out`; returns whether it converged
    /// (inside the limits) with the errors of the best configuration.
    ///
    /// # Errors
    /// Kinematics input errors only; non-convergence is `Ok((false, ..))`.
    pub fn solve(
        &mut self,
        arm: Arm,
        world_from_tip: &Isometry3<f64>,
        seed: &[f64],
        q_out: &mut [f64],
    ) -> Result<(bool, f64, f64)> {
        let target = to_transform(&(self.base_from_world[idx(arm)] * world_from_tip));
        let ik = self.settings.ik;
        self.solve_ik(&ik, &target, seed, q_out)
    }

    /// `ik` from `seed` to a base-frame target: whether it converged, and the remaining
    /// position and orientation errors.
    fn solve_ik(
        &mut self,
        ik: &PositionIk,
        target: &suture_kinematics::Transform,
        seed: &[f64],
        q_out: &mut [f64],
    ) -> Result<(bool, f64, f64)> {
        match ik.solve(&self.robot, &mut self.ws, target, seed, q_out) {
            Ok(s) => Ok((true, s.position_error_m, s.orientation_error_rad)),
            Err(suture_kinematics::Error::IkNotConverged {
                position_error_m,
                orientation_error_rad,
                ..
            }) => Ok((false, position_error_m, orientation_error_rad)),
            Err(e) => Err(e.into()),
        }
    }

    /// Lowers `H` at a fixed tip pose: steps along the null-space projection of `-dH/dq`
    /// (`g - J^T (J J^T)^-1 J g`), each step followed by a local IK correction (no restarts)
    /// back onto the pose, accepted only when `H` drops. `q` must already reach the pose.
    /// Returns the final cost.
    ///
    /// # Errors
    /// Kinematics input errors only.
    pub fn refine(
        &mut self,
        base_from_tip: &suture_kinematics::Transform,
        q: &mut [f64],
    ) -> Result<f64> {
        let n = self.robot.dof();
        let cost = self.settings.cost;
        let local = PositionIk {
            restarts: 0,
            max_iterations: 30,
            ..self.settings.ik
        };
        let mut g = vec![0.0; n];
        let mut trial = vec![0.0; n];
        let mut fixed = vec![0.0; n];
        let mut h = cost.gradient(&self.robot, q, &mut self.ws, &mut g)?.total;
        let mut step = 0.1;
        for _ in 0..self.settings.refine_iterations {
            // gradient() leaves the Jacobian of q in the workspace.
            let jac = self.ws.jacobian();
            let mut a = nalgebra::Matrix6::<f64>::zeros();
            let mut jg = nalgebra::Vector6::<f64>::zeros();
            for (col, gi) in jac.iter().zip(&g) {
                let c = nalgebra::Vector6::from_column_slice(col);
                a += c * c.transpose();
                jg += c * *gi;
            }
            let Some(y) = a.cholesky().map(|ch| ch.solve(&jg)) else {
                break;
            };
            for (gi, col) in g.iter_mut().zip(jac) {
                *gi -= (0..6).map(|r| col[r] * y[r]).sum::<f64>();
            }
            let gmax = g.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if gmax < 1e-9 {
                break;
            }
            let mut accepted = false;
            for _ in 0..6 {
                for ((t, qi), (gi, l)) in trial
                    .iter_mut()
                    .zip(q.iter())
                    .zip(g.iter().zip(self.robot.limits()))
                {
                    *t = (qi - step * gi / gmax).clamp(l.lower, l.upper);
                }
                if local
                    .solve(&self.robot, &mut self.ws, base_from_tip, &trial, &mut fixed)
                    .is_ok()
                {
                    let ht = cost.cost(&self.robot, &fixed, &mut self.ws)?;
                    if ht < h {
                        q.copy_from_slice(&fixed);
                        h = ht;
                        step = (step * 1.5).min(0.3);
                        accepted = true;
                        break;
                    }
                }
                step *= 0.5;
            }
            if !accepted {
                break;
            }
            h = cost.gradient(&self.robot, q, &mut self.ws, &mut g)?.total;
        }
        Ok(h)
    }

    /// IK, manipulability and cost of one pose: the lowest-cost solution over
    /// [`ReachSettings::starts`] IK starts (the seed, home, then deterministic random ones).
    ///
    /// # Errors
    /// Kinematics input errors only.
    pub fn pose_report(
        &mut self,
        pose: PoseName,
        arm: Arm,
        world_from_tip: &Isometry3<f64>,
        seed: &[f64],
    ) -> Result<PoseReport> {
        let mut best: Option<PoseReport> = None;
        let mut start = seed.to_vec();
        // Deterministic starts (splitmix64), so validation is reproducible.
        let mut state: u64 = 0x9e37_79b9_7f4a_7c15;
        for k in 0..self.settings.starts.max(1) {
            match k {
                0 => start.copy_from_slice(seed),
                1 => start.copy_from_slice(self.robot.home()),
                _ => {
                    for (s, l) in start.iter_mut().zip(self.robot.limits()) {
                        state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
                        let mut z = state;
                        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
                        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
                        let u = ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64;
                        *s = l.lower + u * (l.upper - l.lower);
                    }
                }
            }
            let ik = self.settings.ik;
            let target = to_transform(&(self.base_from_world[idx(arm)] * world_from_tip));
            let mut q = vec![0.0; self.robot.dof()];
            let (reached, pe, oe) = self.solve_ik(&ik, &target, &start, &mut q)?;
            let solved = Solved {
                q,
                reached,
                position_error_m: pe,
                orientation_error_rad: oe,
            };
            let rep = self.report(pose, arm, &target, solved, true)?;
            let better = match &best {
                None => true,
                Some(b) => {
                    (rep.reached, -rep.cost, -rep.position_error_m)
                        > (b.reached, -b.cost, -b.position_error_m)
                }
            };
            if better {
                best = Some(rep);
            }
        }
        // starts.max(1) >= 1 iteration always fills `best`.
        best.ok_or(crate::Error::InvalidArgument {
            what: "starts",
            value: 0.0,
        })
    }

    /// Like [`Self::pose_report`], but a function of the pose alone wherever it can be: one
    /// local IK (no random restarts) from the robot's home, taken as it is or else refined on
    /// `H`, whichever first reaches the pose with `H <= max_cost`; otherwise the multi-start
    /// search from `seed`.
    ///
    /// Why: the lowest-cost of several starts flips between IK branches of nearly equal cost
    /// when the pose moves a fraction of a millimetre, and the next motion inherits the flip.
    /// Demonstrations of one stitch then disagree by radians, and a model learned from them
    /// averages the branches into a motion that is none of them. From one fixed start, local
    /// IK and descent on `H` vary continuously with the pose.
    ///
    /// # Errors
    /// Kinematics input errors only.
    pub fn pose_report_canonical(
        &mut self,
        pose: PoseName,
        arm: Arm,
        world_from_tip: &Isometry3<f64>,
        seed: &[f64],
    ) -> Result<PoseReport> {
        let local = PositionIk {
            restarts: 0,
            max_iterations: 400,
            ..self.settings.ik
        };
        let target = to_transform(&(self.base_from_world[idx(arm)] * world_from_tip));
        let home = self.robot.home().to_vec();
        let mut q = vec![0.0; self.robot.dof()];
        let (reached, pe, oe) = self.solve_ik(&local, &target, &home, &mut q)?;
        let solved = Solved {
            q,
            reached,
            position_error_m: pe,
            orientation_error_rad: oe,
        };
        // The plain solution first (least sensitive to the pose), refined on H only when it
        // costs too much.
        for refine in [false, true] {
            let rep = self.report(pose, arm, &target, solved.clone(), refine)?;
            if rep.reached && rep.cost <= self.settings.max_cost {
                return Ok(rep);
            }
        }
        self.pose_report(pose, arm, world_from_tip, seed)
    }

    /// The report of one IK solution, refined on `H` first when `refine` (and it converged).
    fn report(
        &mut self,
        pose: PoseName,
        arm: Arm,
        target: &suture_kinematics::Transform,
        solved: Solved,
        refine: bool,
    ) -> Result<PoseReport> {
        let Solved {
            mut q,
            reached,
            position_error_m: mut pe,
            orientation_error_rad: mut oe,
        } = solved;
        if reached && refine && self.settings.refine_iterations > 0 {
            self.refine(target, &mut q)?;
            let tip = *self.robot.forward(&q, &mut self.ws)?;
            let e = suture_kinematics::pose_error(target, &tip);
            pe = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
            oe = (e[3] * e[3] + e[4] * e[4] + e[5] * e[5]).sqrt();
        }
        let terms = self.settings.cost.terms(&self.robot, &q, &mut self.ws)?;
        Ok(PoseReport {
            pose,
            arm,
            reached: reached && self.robot.check_limits(&q).is_ok(),
            position_error_m: pe,
            orientation_error_rad: oe,
            manipulability: terms.manipulability,
            cost: terms.total,
            q,
        })
    }

    /// The primary's jaw pose on the needle on its stand.
    pub fn stand_grasp_pose(plan: &Plan) -> Isometry3<f64> {
        plan.needle.stand.to_isometry()
            * needle_from_grasp(plan.needle.radius_m, &plan.needle.primary_grasp)
    }

    /// The four stitch poses (world tip poses), or `None` when the needle cannot make the bite.
    pub fn stitch_poses(
        &self,
        plan: &Plan,
        stitch: &Stitch,
    ) -> Option<[(PoseName, Arm, Isometry3<f64>); 4]> {
        let g = StitchGeometry::new(plan, stitch.insertion_cm, stitch.exit_cm)?;
        let n = &plan.needle;
        let drive = needle_from_grasp(n.radius_m, &n.primary_grasp);
        let take = needle_from_grasp(n.radius_m, &n.secondary_grasp);
        let insert_end = g.exit_rad + n.overshoot_rad;
        let out_end = insert_end
            .max(2.0 * std::f64::consts::PI - g.enter_rad + self.settings.pull_out_margin_rad);
        let (d, r) = (plan.assignment.driver, plan.assignment.receiver);
        Some([
            (
                PoseName::InsertStart,
                d,
                g.world_from_needle(g.enter_rad) * drive,
            ),
            (
                PoseName::InsertEnd,
                d,
                g.world_from_needle(insert_end) * drive,
            ),
            (
                PoseName::PullOutStart,
                r,
                g.world_from_needle(insert_end) * take,
            ),
            (PoseName::PullOutEnd, r, g.world_from_needle(out_end) * take),
        ])
    }

    /// IK of a stitch's four poses, each seeded from `seeds[arm]` (updated to the solutions, so
    /// consecutive stitches seed each other).
    ///
    /// # Errors
    /// Kinematics input errors only.
    pub fn stitch_reach(
        &mut self,
        plan: &Plan,
        index: usize,
        stitch: &Stitch,
        seeds: &mut [Vec<f64>; 2],
    ) -> Result<Option<StitchReach>> {
        let Some(poses) = self.stitch_poses(plan, stitch) else {
            return Ok(None);
        };
        let mut out = Vec::with_capacity(4);
        let mut cost = 0.0;
        for (name, arm, pose) in poses {
            let rep = self.pose_report(name, arm, &pose, &seeds[idx(arm)])?;
            if rep.reached {
                seeds[idx(arm)].copy_from_slice(&rep.q);
                cost += rep.cost;
            } else {
                cost = f64::INFINITY;
            }
            out.push(rep);
        }
        Ok(Some(StitchReach {
            stitch: index,
            poses: out,
            cost,
        }))
    }

    /// Diagnostics of one pose report (empty when fine).
    pub fn diagnose(&self, stitch: Option<usize>, rep: &PoseReport) -> Option<Diagnostic> {
        let field = match rep.pose {
            PoseName::StandGrasp => "needle.stand",
            PoseName::InsertStart => "insertion_cm",
            _ => "exit_cm",
        };
        let what = format!("{} arm at {}", rep.arm, rep.pose.as_str());
        if !rep.reached {
            Some(Diagnostic::new(
                stitch,
                field,
                Code::Unreachable,
                format!(
                    "{what}: no IK solution inside the joint limits (best: {:.2} mm, {:.2} deg off)",
                    rep.position_error_m * 1e3,
                    rep.orientation_error_rad.to_degrees()
                ),
            ))
        } else if rep.manipulability < self.settings.min_manipulability {
            Some(Diagnostic::new(
                stitch,
                field,
                Code::NearSingular,
                format!(
                    "{what}: manipulability {:.4} is below {}",
                    rep.manipulability, self.settings.min_manipulability
                ),
            ))
        } else if rep.cost > self.settings.max_cost {
            Some(Diagnostic::new(
                stitch,
                field,
                Code::HighCost,
                format!(
                    "{what}: cost H = {:.3} is above {}",
                    rep.cost, self.settings.max_cost
                ),
            ))
        } else {
            None
        }
    }
}

/// The reachability of a whole plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reachability {
    /// The primary's grasp of the needle on its stand.
    pub stand: PoseReport,
    /// Per stitch (stitches whose bite the needle cannot make are left out).
    pub stitches: Vec<StitchReach>,
}

/// Reachability of every stitch: IK of the stand grasp (primary), insert start and end (driver)
/// and pull-out start and end (receiver), each inside the joint limits with `mu >= 0.015` and
/// `H <= max_cost`. Returns the diagnostics (an unknown robot is one plan-wide diagnostic) and,
/// when the robot is known, the per-pose results.
///
/// # Errors
/// Kinematics input errors (non-finite numbers in the plan: run [`crate::check_geometry`] first).
pub fn check_reachability(
    plan: &Plan,
    settings: ReachSettings,
) -> Result<(Vec<Diagnostic>, Option<Reachability>)> {
    let mut cell = match CellKinematics::new(plan, settings) {
        Ok(c) => c,
        Err(e) => {
            return Ok((
                vec![Diagnostic::new(
                    None,
                    "cell.robot",
                    Code::UnknownRobot,
                    e.to_string(),
                )],
                None,
            ));
        }
    };
    let mut diags = Vec::new();
    let home = cell.robot().home().to_vec();
    let stand = cell.pose_report(
        PoseName::StandGrasp,
        Arm::Primary,
        &CellKinematics::stand_grasp_pose(plan),
        &home,
    )?;
    diags.extend(cell.diagnose(None, &stand));
    let mut seeds = [home.clone(), home];
    let mut stitches = Vec::new();
    for (i, s) in plan.stitches.iter().enumerate() {
        if let Some(r) = cell.stitch_reach(plan, i, s, &mut seeds)? {
            for p in &r.poses {
                diags.extend(cell.diagnose(Some(i), p));
            }
            stitches.push(r);
        }
    }
    Ok((diags, Some(Reachability { stand, stitches })))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::validate::validate;

    #[test]
    fn default_plan_is_reachable_with_margin() {
        let plan = Plan::default_plan();
        let (d, r) = check_reachability(&plan, ReachSettings::default()).unwrap();
        assert_eq!(d, vec![]);
        let r = r.unwrap();
        assert_eq!(r.stitches.len(), 10);
        let mut cell = CellKinematics::new(&plan, ReachSettings::default()).unwrap();
        for s in &r.stitches {
            let poses = cell.stitch_poses(&plan, &plan.stitches[s.stitch]).unwrap();
            for (p, (name, arm, want)) in s.poses.iter().zip(poses) {
                assert_eq!((p.pose, p.arm), (name, arm));
                assert!(
                    p.reached && p.manipulability >= 0.015 && p.cost <= 1.0,
                    "{p:?}"
                );
                // Forward kinematics of the reported joints lands on the pose (independent of IK).
                let tip = cell.tip_in_world(arm, &p.q).unwrap();
                assert!((tip.translation.vector - want.translation.vector).norm() < 1e-5);
                assert!(tip.rotation.angle_to(&want.rotation) < 1e-4);
            }
        }
        assert!(validate(&plan, ReachSettings::default()).unwrap().valid);
    }

    #[test]
    fn far_bases_make_stitches_unreachable() {
        let mut plan = Plan::default_plan();
        // 2 m away the Panda (reach about 0.85 m plus the 0.44 m instrument) cannot get there.
        plan.cell.secondary_base.position_m = [0.0, 2.0, 0.0];
        let report = validate(&plan, ReachSettings::default()).unwrap();
        assert!(!report.valid);
        for i in 0..10 {
            assert!(report.diagnostics.iter().any(|d| d.stitch == Some(i)
                && d.code == Code::Unreachable
                && d.field == "exit_cm"
                && d.message.contains("secondary")));
        }
        assert!(
            report
                .diagnostics
                .iter()
                .all(|d| d.code == Code::Unreachable)
        );
        plan.cell.robot = "nope".to_owned();
        let report = validate(&plan, ReachSettings::default()).unwrap();
        assert_eq!(report.diagnostics[0].code, Code::UnknownRobot);
    }

    /// The two-PSM cell's default plan validates whole with the PSM's thresholds, every key
    /// pose inside the limits with `mu` at least 4x the PSM's threshold; under the Panda's
    /// thresholds the plan is refused as "near singular" (`mu < 0.015`), which is why the
    /// thresholds follow the robot. Both arms' home tips stand 3 cm or more above the pad, so
    /// an arm waiting at home (the server's start) does not press into the tissue.
    #[test]
    fn the_psm_cell_validates_with_the_psms_thresholds_not_the_pandas() {
        let plan = Plan::default_plan_for("dvrk-psm");
        assert_eq!(plan.cell.robot, "dvrk-psm");
        assert_eq!(plan.stitches, Plan::default_plan().stitches);
        let psm = ReachSettings::for_robot("dvrk-psm");
        assert!((psm.min_manipulability - 0.0015).abs() < 1e-15);
        assert!((psm.cost.beta_s - -10_000.0).abs() < 1e-9);
        assert_eq!(
            ReachSettings::for_robot("panda-wrist"),
            ReachSettings::default()
        );
        let report = validate(&plan, psm).unwrap();
        assert!(report.valid, "{:?}", report.diagnostics);
        let (_, reach) = check_reachability(&plan, psm).unwrap();
        let reach = reach.unwrap();
        let poses: Vec<&PoseReport> = std::iter::once(&reach.stand)
            .chain(reach.stitches.iter().flat_map(|s| &s.poses))
            .collect();
        assert_eq!(poses.len(), 1 + 4 * 10);
        for p in &poses {
            assert!(p.reached && p.manipulability > 4.0 * 0.0015, "{p:?}");
        }
        let panda = validate(&plan, ReachSettings::default()).unwrap();
        assert!(!panda.valid);
        assert!(
            panda
                .diagnostics
                .iter()
                .all(|d| matches!(d.code, Code::NearSingular | Code::HighCost)),
            "{:?}",
            panda.diagnostics
        );
        let mut cell = CellKinematics::new(&plan, psm).unwrap();
        let home = cell.robot().home().to_vec();
        for arm in Arm::ALL {
            let tip = cell.tip_in_world(arm, &home).unwrap();
            let surface = plan.calibration.origin_m[2];
            assert!(tip.translation.z > surface + 0.03, "{arm}: {tip:?}");
        }
    }
}
