//! Geometric motion plans: joint trajectories of both arms (and their jaws) per primitive,
//! through IK, time-parameterised inside the joint velocity limits. They are the fallback when
//! no learned model is loaded and the expert behind synthetic demonstrations.
//!
//! Cartesian segments (descend, drive the needle about its centre, follow the arc out, loops
//! of the knot) are sampled every `max_step_m` / `max_step_rad` and each sample solved by a
//! local IK seeded with the previous one (no random restarts, so the arm never jumps branch);
//! free moves between segments are joint-space straight lines to a low-cost IK solution.
//! Between samples each joint moves linearly, and every interval lasts at least
//! `|dq_i| / (velocity_scale * dq_max_i)` for each joint, so the limits hold everywhere.

use nalgebra::{Isometry3, Point3, Translation3, Vector3};
use serde::Serialize;
use suture_kinematics::PositionIk;

use crate::clearance::{CellClearance, ClearancePolicy, Contact};
use crate::error::{Error, Result};
use crate::geometry::{StitchGeometry, needle_from_grasp, to_transform};
use crate::plan::{Arm, Plan, Pose};
use crate::reach::{CellKinematics, PoseName, ReachSettings};
use crate::task::PrimitiveKind;

/// Insert: the largest tip speed (m/s). The planner times every motion by the joint velocity
/// limits only, which lets a short Cartesian descent onto the insertion point run at 0.8 m/s
/// and overshoot into the tissue by millimetres; the insert is re-timed so that neither tip
/// moves faster than this ([`MotionPlanner::limit_tip_speed`]), a careful speed for entering
/// tissue.
pub const CONTACT_SPEED_M_S: f64 = 0.02;
/// Insert: the largest tip rotation speed (rad/s), see [`CONTACT_SPEED_M_S`].
pub const CONTACT_ANGULAR_SPEED_RAD_S: f64 = 0.5;

/// Settings of the motion planner.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionSettings {
    /// Fraction of each joint's velocity limit used (0, 1].
    pub velocity_scale: f64,
    /// Largest tip translation between Cartesian samples (m).
    pub max_step_m: f64,
    /// Largest tip rotation between Cartesian samples, and largest change of one joint between
    /// joint-space samples (rad; a prismatic joint in radian-equivalents).
    pub max_step_rad: f64,
    /// Clearance of approach and retreat moves (m).
    pub clearance_m: f64,
    /// Jaw opening when open (rad; closed is 0).
    pub jaw_open_rad: f64,
    /// Jaw speed (rad/s).
    pub jaw_speed_rad_s: f64,
    /// How long the tip localisation holds still (s).
    pub localize_hold_s: f64,
    /// Height of the handover meeting pose above the stitch (m).
    pub handover_height_m: f64,
    /// Radius of the knot's loops around the other jaw (m).
    pub knot_loop_radius_m: f64,
    /// Loops of the instrument tie.
    pub knot_loops: usize,
    /// Tip speed of the knot's loops (m/s). Timed by the joint limits alone the loops ran at
    /// 0.75 m/s, where the arm's tracking lag shrank and shifted the circle and the thread
    /// wound too few turns about the post; a surgeon's instrument tie takes seconds.
    pub knot_tip_speed_m_s: f64,
}

impl Default for MotionSettings {
    fn default() -> Self {
        Self {
            velocity_scale: 0.5,
            max_step_m: 0.002,
            max_step_rad: 0.05,
            clearance_m: 0.02,
            jaw_open_rad: 0.6,
            jaw_speed_rad_s: 1.0,
            localize_hold_s: 0.5,
            handover_height_m: 0.05,
            knot_loop_radius_m: 0.012,
            knot_loops: 2,
            knot_tip_speed_m_s: 0.05,
        }
    }
}

/// A pose a plan must hit at one of its samples.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Target {
    /// Sample index.
    pub index: usize,
    /// Which arm.
    pub arm: Arm,
    /// What it is (e.g. `"grasp"`, `"insertion"`).
    pub what: &'static str,
    /// `world_from_tip` required there.
    pub pose: Pose,
}

/// A joint trajectory of both arms.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MotionPlan {
    /// Which primitive (`None` for homing).
    pub primitive: Option<PrimitiveKind>,
    /// Which stitch.
    pub stitch: usize,
    /// Joints per arm.
    pub dof: usize,
    /// Sample times from 0 (s).
    pub t_s: Vec<f64>,
    /// Primary joints, one row of `dof` per sample (row-major).
    pub primary_q: Vec<f64>,
    /// Secondary joints, likewise.
    pub secondary_q: Vec<f64>,
    /// Primary jaw opening per sample (rad).
    pub primary_jaw: Vec<f64>,
    /// Secondary jaw opening per sample (rad).
    pub secondary_jaw: Vec<f64>,
    /// Poses the plan must hit.
    pub targets: Vec<Target>,
}

impl MotionPlan {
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

    /// Joints of an arm at sample `k`.
    pub fn q(&self, arm: Arm, k: usize) -> &[f64] {
        let q = match arm {
            Arm::Primary => &self.primary_q,
            Arm::Secondary => &self.secondary_q,
        };
        &q[k * self.dof..(k + 1) * self.dof]
    }

    /// Jaw of an arm at sample `k`.
    pub fn jaw(&self, arm: Arm, k: usize) -> f64 {
        match arm {
            Arm::Primary => self.primary_jaw[k],
            Arm::Secondary => self.secondary_jaw[k],
        }
    }
}

/// The state both arms are in between primitives.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmsState {
    /// Joints of each arm (primary, secondary).
    pub q: [Vec<f64>; 2],
    /// Jaw of each arm.
    pub jaw: [f64; 2],
}

fn ai(arm: Arm) -> usize {
    match arm {
        Arm::Primary => 0,
        Arm::Secondary => 1,
    }
}

/// Builds a plan sample by sample.
struct Builder {
    q: [Vec<f64>; 2],
    jaw: [Vec<f64>; 2],
    targets: Vec<Target>,
    dof: usize,
    /// Per sample, the shortest interval before it (s; 0 where only the limits time it).
    min_dt: Vec<f64>,
}

impl Builder {
    fn new(start: &ArmsState) -> Self {
        Self {
            q: [start.q[0].clone(), start.q[1].clone()],
            jaw: [vec![start.jaw[0]], vec![start.jaw[1]]],
            targets: Vec::new(),
            dof: start.q[0].len(),
            min_dt: vec![0.0],
        }
    }

    fn len(&self) -> usize {
        self.jaw[0].len()
    }

    fn last(&self, arm: Arm) -> &[f64] {
        let q = &self.q[ai(arm)];
        &q[q.len() - self.dof..]
    }

    fn last_jaw(&self, arm: Arm) -> f64 {
        self.jaw[ai(arm)][self.len() - 1]
    }

    /// Appends a sample: `arm` at `q` (and jaw), the other arm holding.
    fn push(&mut self, arm: Arm, q: &[f64], jaw: f64) {
        let other = match arm {
            Arm::Primary => Arm::Secondary,
            Arm::Secondary => Arm::Primary,
        };
        let hold = self.last(other).to_vec();
        let hold_jaw = self.last_jaw(other);
        self.q[ai(arm)].extend_from_slice(q);
        self.jaw[ai(arm)].push(jaw);
        self.q[ai(other)].extend_from_slice(&hold);
        self.jaw[ai(other)].push(hold_jaw);
        self.min_dt.push(0.0);
    }

    fn target(&mut self, arm: Arm, what: &'static str, pose: &Isometry3<f64>) {
        self.targets.push(Target {
            index: self.len() - 1,
            arm,
            what,
            pose: Pose::from_isometry(pose),
        });
    }
}

/// Plans the primitives of a plan for the dual-arm cell.
#[derive(Debug)]
pub struct MotionPlanner {
    cell: CellKinematics,
    plan: Plan,
    settings: MotionSettings,
    local_ik: PositionIk,
    /// The cell's clearance check for homing (built on first use; `None` when it cannot be).
    homing_clearance: Option<Option<Box<CellClearance>>>,
}

/// The largest change of one joint between two joint vectors (rad; a prismatic joint's in
/// radian-equivalents, `suture_kinematics::JointKind::per_rad`): what
/// [`MotionSettings::max_step_rad`] divides into steps.
fn largest_joint_change(robot: &suture_kinematics::Robot, a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .zip(robot.joint_kinds())
        .fold(0.0f64, |m, ((x, y), k)| m.max((x - y).abs() / k.per_rad()))
}

impl MotionPlanner {
    /// A planner for `plan`.
    ///
    /// # Errors
    /// [`Error::Kinematics`] for an unknown robot.
    pub fn new(plan: &Plan, settings: MotionSettings) -> Result<Self> {
        let cell = CellKinematics::new(plan, ReachSettings::for_robot(&plan.cell.robot))?;
        let local_ik = PositionIk {
            restarts: 0,
            max_iterations: 100,
            limit_margin_rad: crate::reach::PLAN_LIMIT_MARGIN_RAD,
            ..PositionIk::default()
        };
        Ok(Self {
            cell,
            plan: plan.clone(),
            settings,
            local_ik,
            homing_clearance: None,
        })
    }

    /// Both arms at home, jaws closed.
    pub fn home_state(&self) -> ArmsState {
        let h = self.cell.robot().home().to_vec();
        ArmsState {
            q: [h.clone(), h],
            jaw: [0.0, 0.0],
        }
    }

    /// The cell's kinematics (for FK checks).
    pub fn cell_mut(&mut self) -> &mut CellKinematics {
        &mut self.cell
    }

    /// The world pose of an arm's tip for `q`.
    ///
    /// # Errors
    /// Kinematics input errors.
    pub fn tip(&mut self, arm: Arm, q: &[f64]) -> Result<Isometry3<f64>> {
        self.cell.tip_in_world(arm, q)
    }

    /// Contact timing: stretches the intervals of `motion` so that neither arm's tip moves
    /// faster than [`CONTACT_SPEED_M_S`] or turns faster than [`CONTACT_ANGULAR_SPEED_RAD_S`]
    /// between samples. The path is unchanged, joint velocities only drop; the supervisor and
    /// demonstrations time every insert with it.
    ///
    /// # Errors
    /// [`Error::ContactTiming`]: forward kinematics failed for a sample (`motion` is then
    /// re-timed up to that sample only).
    pub fn limit_tip_speed(&mut self, motion: &mut MotionPlan) -> Result<()> {
        let mut prev: Option<[Isometry3<f64>; 2]> = None;
        let mut shift = 0.0;
        let mut last_t = 0.0;
        for k in 0..motion.len() {
            let mut tips = [Isometry3::identity(); 2];
            for (tip, arm) in tips.iter_mut().zip(Arm::ALL) {
                *tip = self
                    .tip(arm, motion.q(arm, k))
                    .map_err(|e| Error::ContactTiming {
                        sample: k,
                        source: Box::new(e),
                    })?;
            }
            let raw = motion.t_s[k];
            if let Some(p) = prev {
                let mut dt = raw - last_t;
                for (tip, p) in tips.iter().zip(&p) {
                    let lin = (tip.translation.vector - p.translation.vector).norm();
                    let ang = tip.rotation.angle_to(&p.rotation);
                    dt = dt
                        .max(lin / CONTACT_SPEED_M_S)
                        .max(ang / CONTACT_ANGULAR_SPEED_RAD_S);
                }
                shift += dt - (raw - last_t);
            }
            last_t = raw;
            motion.t_s[k] = raw + shift;
            prev = Some(tips);
        }
        Ok(())
    }

    fn geometry(&self, stitch: usize) -> Result<StitchGeometry> {
        let s = self.plan.stitches.get(stitch).ok_or(Error::NoSuchStitch {
            index: stitch,
            count: self.plan.stitches.len(),
        })?;
        StitchGeometry::new(&self.plan, s.insertion_cm, s.exit_cm).ok_or(Error::InvalidArgument {
            what: "bite_cm",
            value: s.bite_cm(),
        })
    }

    /// A joint-space move of `arm` to a low-cost IK solution of `pose` (seeded from where it is).
    fn move_to(
        &mut self,
        b: &mut Builder,
        arm: Arm,
        pose: &Isometry3<f64>,
        jaw: f64,
        kind: PrimitiveKind,
        stitch: usize,
    ) -> Result<()> {
        let from = b.last(arm).to_vec();
        let rep = self
            .cell
            .pose_report_canonical(PoseName::StandGrasp, arm, pose, &from)?;
        if !rep.reached {
            return Err(Error::Unreachable {
                primitive: kind,
                stitch,
                arm,
                waypoint: b.len(),
            });
        }
        let max_dq = largest_joint_change(self.cell.robot(), &from, &rep.q);
        let n = ((max_dq / self.settings.max_step_rad).ceil() as usize).max(1);
        let jaw0 = b.last_jaw(arm);
        let mut q = vec![0.0; from.len()];
        for k in 1..=n {
            let s = k as f64 / n as f64;
            for ((qi, a), c) in q.iter_mut().zip(&from).zip(&rep.q) {
                *qi = a + (c - a) * s;
            }
            b.push(arm, &q, jaw0 + (jaw - jaw0) * s);
        }
        Ok(())
    }

    /// A Cartesian path of `arm`: `path(s)` for s in (0, 1], sampled finely enough, each sample
    /// solved by local IK from the previous one.
    fn follow(
        &mut self,
        b: &mut Builder,
        arm: Arm,
        path: &dyn Fn(f64) -> Isometry3<f64>,
        kind: PrimitiveKind,
        stitch: usize,
    ) -> Result<()> {
        let a = path(0.0);
        // Length estimate from a few probes (paths here are lines and arcs).
        let mut lin = 0.0;
        let mut ang = 0.0;
        let mut prev = a;
        for k in 1..=16 {
            let p = path(k as f64 / 16.0);
            lin += (p.translation.vector - prev.translation.vector).norm();
            ang += p.rotation.angle_to(&prev.rotation);
            prev = p;
        }
        let n = ((lin / self.settings.max_step_m)
            .max(ang / self.settings.max_step_rad)
            .ceil() as usize)
            .max(1);
        let base_from_world = *self.cell.base_from_world(arm);
        let mut q = vec![0.0; b.dof];
        for k in 1..=n {
            let pose = path(k as f64 / n as f64);
            let target = to_transform(&(base_from_world * pose));
            let seed = b.last(arm).to_vec();
            let ok = self.cell.solve_with(&self.local_ik, &target, &seed, &mut q);
            if !ok {
                return Err(Error::Unreachable {
                    primitive: kind,
                    stitch,
                    arm,
                    waypoint: b.len(),
                });
            }
            let jaw = b.last_jaw(arm);
            b.push(arm, &q, jaw);
        }
        Ok(())
    }

    /// Jaw change of one arm, holding position.
    fn jaw(&self, b: &mut Builder, arm: Arm, to: f64) {
        let q = b.last(arm).to_vec();
        b.push(arm, &q, to);
    }

    /// Plans one primitive from `start`.
    ///
    /// # Errors
    /// [`Error::NoSuchStitch`], [`Error::Unreachable`] when IK fails along the way.
    pub fn plan(
        &mut self,
        kind: PrimitiveKind,
        stitch: usize,
        start: &ArmsState,
    ) -> Result<MotionPlan> {
        let mut b = Builder::new(start);
        let g = self.geometry(stitch)?;
        let n = self.plan.needle;
        let drive = needle_from_grasp(n.radius_m, &n.primary_grasp);
        let take = needle_from_grasp(n.radius_m, &n.secondary_grasp);
        let (p, s) = (self.plan.assignment.driver, self.plan.assignment.receiver);
        let up = |pose: &Isometry3<f64>, h: f64| Translation3::from(Vector3::z() * h) * pose;
        // Approach and retreat straight down and up: never through the tissue.
        let back = up;
        let c = self.settings.clearance_m;
        let open = self.settings.jaw_open_rad;
        let insert_end = g.exit_rad + n.overshoot_rad;
        let out_end = insert_end.max(2.0 * std::f64::consts::PI - g.enter_rad + 15f64.to_radians());
        match kind {
            PrimitiveKind::Approach => {
                // Both arms first go home, the driver first, out of each other's way (the last
                // knot left them crossed by the previous stitch).
                self.move_home(&mut b, s);
                self.move_home(&mut b, p);
                let grasp = n.stand.to_isometry() * drive;
                let pre = back(&grasp, c);
                self.move_to(&mut b, p, &pre, open, kind, stitch)?;
                b.target(p, "pre_grasp", &pre);
            }
            PrimitiveKind::Grasp => {
                let grasp = n.stand.to_isometry() * drive;
                let pre = back(&grasp, c);
                if b.last_jaw(p) < open {
                    self.jaw(&mut b, p, open);
                }
                self.follow(&mut b, p, &|t| pre.lerp_slerp(&grasp, t), kind, stitch)?;
                b.target(p, "grasp", &grasp);
                self.jaw(&mut b, p, 0.0);
                let lifted = up(&grasp, c);
                self.follow(&mut b, p, &|t| grasp.lerp_slerp(&lifted, t), kind, stitch)?;
            }
            PrimitiveKind::Insert => {
                let start = g.world_from_needle(g.enter_rad) * drive;
                let above = up(&start, c);
                self.move_to(&mut b, p, &above, 0.0, kind, stitch)?;
                // Where the needle's tip starts down onto the entry point.
                b.target(p, "above_insertion", &above);
                self.follow(&mut b, p, &|t| above.lerp_slerp(&start, t), kind, stitch)?;
                b.target(p, "insertion", &start);
                let (t0, t1) = (g.enter_rad, insert_end);
                self.follow(
                    &mut b,
                    p,
                    &|t| g.world_from_needle(t0 + (t1 - t0) * t) * drive,
                    kind,
                    stitch,
                )?;
                b.target(p, "insert_end", &(g.world_from_needle(t1) * drive));
            }
            PrimitiveKind::LocalizeTip => {
                // No motion: hold still while the imaging localises the tip.
                let q = b.last(p).to_vec();
                let jaw = b.last_jaw(p);
                b.push(p, &q, jaw);
            }
            PrimitiveKind::PullOut => {
                let grasp = g.world_from_needle(insert_end) * take;
                let pre = back(&grasp, c);
                self.move_to(&mut b, s, &pre, open, kind, stitch)?;
                self.follow(&mut b, s, &|t| pre.lerp_slerp(&grasp, t), kind, stitch)?;
                b.target(s, "tip_grasp", &grasp);
                self.jaw(&mut b, s, 0.0);
                // The primary lets go and backs off.
                self.jaw(&mut b, p, open);
                let held = g.world_from_needle(insert_end) * drive;
                let off = back(&held, c);
                self.follow(&mut b, p, &|t| held.lerp_slerp(&off, t), kind, stitch)?;
                self.jaw(&mut b, p, 0.0);
                // Follow the needle's own arc out of the tissue.
                let (t0, t1) = (insert_end, out_end);
                self.follow(
                    &mut b,
                    s,
                    &|t| g.world_from_needle(t0 + (t1 - t0) * t) * take,
                    kind,
                    stitch,
                )?;
                b.target(s, "pulled_out", &(g.world_from_needle(t1) * take));
                let end = g.world_from_needle(t1) * take;
                let lifted = up(&end, c);
                self.follow(&mut b, s, &|t| end.lerp_slerp(&lifted, t), kind, stitch)?;
            }
            PrimitiveKind::Handover => {
                // Meeting pose: the needle as the insert left it, raised above the stitch.
                let needle = up(
                    &g.world_from_needle(insert_end),
                    self.settings.handover_height_m,
                );
                let s_grasp = needle * take;
                self.move_to(&mut b, s, &s_grasp, 0.0, kind, stitch)?;
                b.target(s, "meeting", &s_grasp);
                let p_grasp = needle * drive;
                let pre = back(&p_grasp, c);
                self.move_to(&mut b, p, &pre, open, kind, stitch)?;
                self.follow(&mut b, p, &|t| pre.lerp_slerp(&p_grasp, t), kind, stitch)?;
                b.target(p, "regrasp", &p_grasp);
                self.jaw(&mut b, p, 0.0);
                self.jaw(&mut b, s, open);
                let off = back(&s_grasp, c);
                self.follow(&mut b, s, &|t| s_grasp.lerp_slerp(&off, t), kind, stitch)?;
                self.jaw(&mut b, s, 0.0);
            }
            PrimitiveKind::Knot => self.knot(&mut b, &g, stitch)?,
        }
        Ok(self.time(Some(kind), stitch, b))
    }

    /// Instrument tie: the secondary's jaw waits above the stitch pointing down; the primary
    /// (holding the needle and thread) winds `knot_loops` loops around it in a horizontal circle
    /// keeping its orientation; the secondary then takes the short tail at the insertion point
    /// and both pull apart along the bite; both jaws open (the thread is cut); both arms go
    /// home, the secondary first.
    fn knot(&mut self, b: &mut Builder, g: &StitchGeometry, stitch: usize) -> Result<()> {
        let kind = PrimitiveKind::Knot;
        let (p, s) = (self.plan.assignment.driver, self.plan.assignment.receiver);
        let st = self.settings;
        let mid = nalgebra::center(&g.insertion_m, &g.exit_m);
        let bite = g.world_from_bite.rotation * Vector3::x();
        // Secondary: jaw pointing down, jaw x along the bite, 3 cm above the stitch centre.
        let down = nalgebra::UnitQuaternion::face_towards(&-Vector3::z(), &bite);
        let wait =
            Isometry3::from_parts(Translation3::from(mid.coords + Vector3::z() * 0.03), down);
        self.move_to(b, s, &wait, 0.0, kind, stitch)?;
        b.target(s, "post", &wait);
        // Primary: the thread's head (the needle's tail, which the world winds about the post)
        // loops centred on the post 1 cm below its jaw tip, the primary keeping the orientation
        // it has at the loop's start. The tail sits a needle-sized lever away from the jaw
        // (`tail`, constant in world axes while the orientation is), so the jaw's circle is the
        // tail's shifted by it; circling the jaw itself about the post left the tail's circle
        // beside the post for some stitch directions (measured: 12 of 37 random valid plans
        // wound 1.24-1.73 of the 2 loops).
        let centre = wait.translation.vector - Vector3::z() * 0.01;
        let q0 = b.last(p).to_vec();
        let rot = self.tip(p, &q0)?.rotation;
        let n = &self.plan.needle;
        let tail_in_tip = needle_from_grasp(n.radius_m, &n.primary_grasp).inverse()
            * Point3::new(n.radius_m, 0.0, 0.0);
        let tail = rot * tail_in_tip.coords;
        let centre = centre - tail;
        let r = st.knot_loop_radius_m;
        let start = Isometry3::from_parts(Translation3::from(centre - bite * r), rot);
        // Onto the loop's start from 2 cm straight above it: a joint-space move passing near
        // the post sweeps the thread's head around it (measured: +0.37 turns against the loops'
        // sense); a vertical descent at the loop's radius winds nothing.
        let above = Translation3::from(Vector3::z() * 0.02) * start;
        self.move_to(b, p, &above, 0.0, kind, stitch)?;
        // Where the loops' path starts (the descent onto them is part of it): a learned knot
        // follows the planned loops from here, at its own pace.
        b.target(p, "above_loops", &above);
        self.follow(b, p, &|t| above.lerp_slerp(&start, t), kind, stitch)?;
        b.target(p, "loop_start", &start);
        let loops = st.knot_loops.max(1) as f64;
        let side = bite.cross(&Vector3::z());
        let circle = move |t: f64| {
            let a = std::f64::consts::TAU * loops * t;
            Isometry3::from_parts(
                Translation3::from(centre - bite * (r * a.cos()) + side * (r * a.sin())),
                rot,
            )
        };
        let first = b.len();
        self.follow(b, p, &circle, kind, stitch)?;
        // The loops at the tie's speed: the samples are equally spaced along the circle.
        let step = std::f64::consts::TAU * r * loops / (b.len() - first).max(1) as f64;
        for dt in &mut b.min_dt[first..] {
            *dt = step / st.knot_tip_speed_m_s.max(1e-3);
        }
        b.target(p, "loops_done", &circle(1.0));
        // Secondary takes the tail at the insertion point (3 mm above the surface).
        let tail = Isometry3::from_parts(
            Translation3::from(g.insertion_m.coords + Vector3::z() * 0.003),
            down,
        );
        let pre = Translation3::from(Vector3::z() * st.clearance_m) * tail;
        self.jaw(b, s, st.jaw_open_rad);
        self.follow(b, s, &|t| wait.lerp_slerp(&pre, t), kind, stitch)?;
        self.follow(b, s, &|t| pre.lerp_slerp(&tail, t), kind, stitch)?;
        b.target(s, "tail", &tail);
        self.jaw(b, s, 0.0);
        // Pull apart: the secondary towards the insertion side, the primary towards the exit.
        let s_end = Translation3::from(-bite * 0.02 + Vector3::z() * 0.01) * tail;
        self.follow(b, s, &|t| tail.lerp_slerp(&s_end, t), kind, stitch)?;
        // How far the tail is pulled tightens the knot: a learned receiver that met every other
        // key pose stopped short (measured: knots pulled 8.6 and 9.8 mm, 10 mm needed).
        b.target(s, "tail_pulled", &s_end);
        let p_from = circle(1.0);
        let p_end = Translation3::from(bite * 0.03) * p_from;
        self.follow(b, p, &|t| p_from.lerp_slerp(&p_end, t), kind, stitch)?;
        b.target(p, "pulled", &p_end);
        self.jaw(b, s, st.jaw_open_rad);
        self.jaw(b, p, st.jaw_open_rad);
        // Both arms go home, the receiver first: the next stitch starts with the instruments
        // apart (the tie leaves them crossed).
        self.move_home(b, s);
        self.move_home(b, p);
        Ok(())
    }

    /// A joint-space move of `arm` to home, its jaw closing (one sample when it is there).
    fn move_home(&self, b: &mut Builder, arm: Arm) {
        let home = self.cell.robot().home();
        let from = b.last(arm).to_vec();
        let max_dq = largest_joint_change(self.cell.robot(), &from, home);
        let jaw0 = b.last_jaw(arm);
        let n = ((max_dq / self.settings.max_step_rad).ceil() as usize).max(1);
        let mut q = vec![0.0; home.len()];
        for k in 1..=n {
            let s = k as f64 / n as f64;
            for ((qi, a), c) in q.iter_mut().zip(&from).zip(home) {
                *qi = a + (c - a) * s;
            }
            b.push(arm, &q, jaw0 * (1.0 - s));
        }
    }

    /// Homing: a joint-space move of both arms to home, jaws closed, one arm after the other:
    /// the primary first unless that order breaks the cell's clearance (the instruments may
    /// meet, as in [`Contact::Instruments`]) and the other order keeps it. An interrupted
    /// pull-out leaves the receiver at the needle beside the driver, whose links then swept
    /// through it on the way home (measured: every later run of the server refused homing).
    pub fn home(&mut self, start: &ArmsState) -> MotionPlan {
        let orders = [
            [Arm::Primary, Arm::Secondary],
            [Arm::Secondary, Arm::Primary],
        ];
        let mut first: Option<MotionPlan> = None;
        for order in orders {
            let mut b = Builder::new(start);
            for arm in order {
                self.move_home(&mut b, arm);
            }
            let plan = self.time(None, 0, b);
            if self.homing_keeps_clearance(&plan) {
                return plan;
            }
            if first.is_none() {
                first = Some(plan);
            }
        }
        match first {
            Some(plan) => plan,
            // Unreachable (two orders were tried); planned again rather than unwrapped.
            None => {
                let mut b = Builder::new(start);
                for arm in Arm::ALL {
                    self.move_home(&mut b, arm);
                }
                self.time(None, 0, b)
            }
        }
    }

    /// Whether every sample of a homing plan keeps the clearance (true when the cell has no
    /// clearance model).
    fn homing_keeps_clearance(&mut self, plan: &MotionPlan) -> bool {
        let plan_now = &self.plan;
        let check = self.homing_clearance.get_or_insert_with(|| {
            CellClearance::new(plan_now, ClearancePolicy::default())
                .ok()
                .map(Box::new)
        });
        let Some(c) = check else { return true };
        (0..plan.len()).all(|k| {
            c.check(
                Contact::Instruments,
                plan.q(Arm::Primary, k),
                plan.q(Arm::Secondary, k),
            )
            .is_ok()
        })
    }

    /// Assigns times: each interval lasts as long as its slowest joint (or jaw) needs at
    /// `velocity_scale` of its limit (at least 1 ms); the localisation hold gets its duration.
    fn time(&self, kind: Option<PrimitiveKind>, stitch: usize, b: Builder) -> MotionPlan {
        let dof = b.dof;
        let limits = self.cell.robot().limits();
        let vs = self.settings.velocity_scale.clamp(1e-3, 1.0);
        let n = b.len();
        let mut t_s = Vec::with_capacity(n);
        t_s.push(0.0);
        for k in 1..n {
            let mut dt: f64 = 1e-3;
            for arm in 0..2 {
                let a = &b.q[arm][(k - 1) * dof..k * dof];
                let c = &b.q[arm][k * dof..(k + 1) * dof];
                for ((x, y), l) in a.iter().zip(c).zip(limits) {
                    dt = dt.max((y - x).abs() / (vs * l.velocity));
                }
                dt = dt
                    .max((b.jaw[arm][k] - b.jaw[arm][k - 1]).abs() / self.settings.jaw_speed_rad_s);
            }
            if kind == Some(PrimitiveKind::LocalizeTip) {
                dt = dt.max(self.settings.localize_hold_s);
            }
            dt = dt.max(b.min_dt[k]);
            t_s.push(t_s[k - 1] + dt);
        }
        let [primary_q, secondary_q] = b.q;
        let [primary_jaw, secondary_jaw] = b.jaw;
        MotionPlan {
            primitive: kind,
            stitch,
            dof,
            t_s,
            primary_q,
            secondary_q,
            primary_jaw,
            secondary_jaw,
            targets: b.targets,
        }
    }

    /// The end state of a plan (start of the next).
    pub fn end_state(plan: &MotionPlan) -> ArmsState {
        let k = plan.len().saturating_sub(1);
        ArmsState {
            q: [
                plan.q(Arm::Primary, k).to_vec(),
                plan.q(Arm::Secondary, k).to_vec(),
            ],
            jaw: [plan.jaw(Arm::Primary, k), plan.jaw(Arm::Secondary, k)],
        }
    }

    /// Where the needle tip is (world) when an arm holding the needle with `grasp` has its
    /// tip at `world_from_tip`.
    pub fn needle_tip(&self, world_from_tip: &Isometry3<f64>, primary: bool) -> Point3<f64> {
        let n = &self.plan.needle;
        let grasp = if primary {
            &n.primary_grasp
        } else {
            &n.secondary_grasp
        };
        let needle = world_from_tip * needle_from_grasp(n.radius_m, grasp).inverse();
        needle * Point3::new(-n.radius_m, 0.0, 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Worst {
        target_mm: f64,
        target_rad: f64,
        max_step_rad: f64,
    }

    /// Checks limits, velocities and targets of a plan with forward kinematics (independent
    /// of the IK that produced it).
    fn check(mp: &mut MotionPlanner, plan: &MotionPlan, worst: &mut Worst) {
        let robot = mp.cell_mut().robot().clone();
        let limits = robot.limits().to_vec();
        assert!(plan.len() >= 2, "{:?}", plan.primitive);
        for k in 0..plan.len() {
            for arm in Arm::ALL {
                robot.check_limits(plan.q(arm, k)).unwrap();
                assert!((0.0..=1.0).contains(&plan.jaw(arm, k)));
            }
            if k > 0 {
                let dt = plan.t_s[k] - plan.t_s[k - 1];
                assert!(dt > 0.0);
                for arm in Arm::ALL {
                    for ((a, b), l) in plan.q(arm, k - 1).iter().zip(plan.q(arm, k)).zip(&limits) {
                        let v = (b - a).abs() / dt;
                        assert!(
                            v <= l.velocity * (1.0 + 1e-9),
                            "{:?} sample {k}: {v} > {}",
                            plan.primitive,
                            l.velocity
                        );
                        worst.max_step_rad = worst.max_step_rad.max((b - a).abs());
                    }
                }
            }
        }
        for t in &plan.targets {
            let tip = mp.tip(t.arm, plan.q(t.arm, t.index)).unwrap();
            let want = t.pose.to_isometry();
            let e = (tip.translation.vector - want.translation.vector).norm();
            let r = tip.rotation.angle_to(&want.rotation);
            assert!(e < 1e-3, "{:?} {}: {e} m", plan.primitive, t.what);
            assert!(r < 1e-2, "{:?} {}: {r} rad", plan.primitive, t.what);
            worst.target_mm = worst.target_mm.max(e * 1e3);
            worst.target_rad = worst.target_rad.max(r);
        }
    }

    /// Every primitive of the first `stitches` stitches, each planned from where the last one
    /// ended (as a run does).
    fn whole_plan(plan: &Plan, stitches: usize) -> Vec<MotionPlan> {
        let mut mp = MotionPlanner::new(plan, MotionSettings::default()).unwrap();
        let mut state = mp.home_state();
        let mut out = Vec::new();
        for stitch in 0..stitches {
            for kind in PrimitiveKind::ALL {
                let m = mp
                    .plan(kind, stitch, &state)
                    .unwrap_or_else(|e| panic!("{kind} {stitch}: {e}"));
                state = MotionPlanner::end_state(&m);
                out.push(m);
            }
        }
        out
    }

    /// Largest joint difference (rad) between two plans of one primitive, compared at the same
    /// fraction of their samples.
    fn joint_gap(a: &MotionPlan, b: &MotionPlan) -> f64 {
        let mut worst = 0.0f64;
        for f in 0..=20 {
            let u = f as f64 / 20.0;
            let ka = ((a.len() - 1) as f64 * u).round() as usize;
            let kb = ((b.len() - 1) as f64 * u).round() as usize;
            for arm in Arm::ALL {
                for (x, y) in a.q(arm, ka).iter().zip(b.q(arm, kb)) {
                    worst = worst.max((x - y).abs());
                }
            }
        }
        worst
    }

    /// Learning from demonstration needs the demonstrations of one stitch to agree: a stitch
    /// moved by a fraction of a millimetre must move the planned joints a little, not flip the
    /// arm onto another IK branch (which the learners would average into nonsense).
    #[test]
    fn planned_motions_move_continuously_with_the_stitch() {
        let stitches = 3;
        let base = Plan::default_plan();
        let nominal = whole_plan(&base, stitches);
        let mut worst = vec![0.0f64; nominal.len()];
        // Deterministic small perturbations of stitch points (cm) and the needle stand.
        let shifts = [
            (0.1, -0.1, 0.001, 0.03),
            (-0.1, 0.05, -0.001, -0.03),
            (0.05, 0.1, 0.0005, 0.02),
            (-0.05, -0.05, -0.0015, -0.04),
        ];
        for (dx, dy, stand_m, stand_rad) in shifts {
            let mut plan = base.clone();
            for (i, s) in plan.stitches.iter_mut().enumerate() {
                let sign = if i % 2 == 0 { 1.0 } else { -1.0 };
                s.insertion_cm[0] += dx;
                s.insertion_cm[1] += sign * dy;
                s.exit_cm[0] -= sign * dx;
                s.exit_cm[1] += dy;
            }
            plan.needle.stand.position_m[0] += stand_m;
            plan.needle.stand.position_m[1] -= stand_m;
            plan.needle.stand.rpy_rad[2] += stand_rad;
            let moved = whole_plan(&plan, stitches);
            for (w, (a, b)) in worst.iter_mut().zip(nominal.iter().zip(&moved)) {
                *w = w.max(joint_gap(a, b));
            }
        }
        let mut bad = Vec::new();
        for (m, w) in nominal.iter().zip(&worst) {
            let name = m.primitive.map(PrimitiveKind::as_str).unwrap_or("home");
            eprintln!(
                "stitch {} {name}: largest joint change {w:.3} rad",
                m.stitch
            );
            if *w > 0.25 {
                bad.push(format!("stitch {} {name}: {w:.3} rad", m.stitch));
            }
        }
        assert!(bad.is_empty(), "plans jump branch: {bad:?}");
    }

    /// Where an interrupted pull-out left the arms (a random plan's run, read from `GET /robot`):
    /// homing the primary first sweeps its links through the receiver; homing picks the other
    /// order, and every sample of it keeps the clearance (checked here sample by sample with a
    /// clearance model of its own).
    #[test]
    fn homing_after_an_interrupted_pull_out_keeps_the_clearance() {
        let plan = Plan::default_plan();
        let mut mp = MotionPlanner::new(&plan, MotionSettings::default()).unwrap();
        let start = ArmsState {
            q: [
                vec![
                    -0.155, -0.77, -1.147, -2.521, 0.128, 1.645, 0.036, -0.748, -0.297, 1.521,
                ],
                vec![
                    -0.115, -0.334, 0.308, -2.041, 0.017, 1.443, 2.137, 1.352, -0.234, 1.116,
                ],
            ],
            jaw: [0.0, 0.6],
        };
        let mut c = CellClearance::new(&plan, ClearancePolicy::default()).unwrap();
        let keeps = |c: &mut CellClearance, m: &MotionPlan| {
            (0..m.len()).all(|k| {
                c.check(
                    Contact::Instruments,
                    m.q(Arm::Primary, k),
                    m.q(Arm::Secondary, k),
                )
                .is_ok()
            })
        };
        assert!(
            c.check(Contact::Instruments, &start.q[0], &start.q[1])
                .is_ok()
        );
        let mut b = Builder::new(&start);
        mp.move_home(&mut b, Arm::Primary);
        mp.move_home(&mut b, Arm::Secondary);
        let primary_first = mp.time(None, 0, b);
        assert!(
            !keeps(&mut c, &primary_first),
            "primary first keeps the clearance here"
        );
        let home = mp.home(&start);
        assert!(keeps(&mut c, &home));
        let end = MotionPlanner::end_state(&home);
        let h = mp.cell_mut().robot().home().to_vec();
        for q in &end.q {
            assert!(
                q.iter().zip(&h).all(|(a, b)| (a - b).abs() < 1e-12),
                "{q:?}"
            );
        }
    }

    /// Contact timing: the default plan's first insert, re-timed, moves neither tip faster than
    /// [`CONTACT_SPEED_M_S`] / [`CONTACT_ANGULAR_SPEED_RAD_S`] between samples (the tips by
    /// forward kinematics, the speeds by finite differences), keeps its joints and its order,
    /// and only ever stretches the plan's intervals.
    #[test]
    fn a_timed_insert_keeps_its_path_and_the_contact_speed() {
        let plan = Plan::default_plan();
        let mut mp = MotionPlanner::new(&plan, MotionSettings::default()).unwrap();
        let mut state = mp.home_state();
        let mut insert = None;
        for kind in [
            PrimitiveKind::Approach,
            PrimitiveKind::Grasp,
            PrimitiveKind::Insert,
        ] {
            let m = mp.plan(kind, 0, &state).unwrap();
            state = MotionPlanner::end_state(&m);
            insert = Some(m);
        }
        let planned = insert.unwrap();
        let mut timed = planned.clone();
        mp.limit_tip_speed(&mut timed).unwrap();
        assert_eq!(timed.primary_q, planned.primary_q);
        assert_eq!(timed.secondary_q, planned.secondary_q);
        assert!(
            timed.duration_s() > planned.duration_s(),
            "the descent is slowed"
        );
        for k in 1..timed.len() {
            let dt = timed.t_s[k] - timed.t_s[k - 1];
            assert!(
                dt >= planned.t_s[k] - planned.t_s[k - 1] - 1e-12,
                "sample {k}"
            );
            for arm in Arm::ALL {
                let a = mp.tip(arm, timed.q(arm, k - 1)).unwrap();
                let b = mp.tip(arm, timed.q(arm, k)).unwrap();
                let lin = (b.translation.vector - a.translation.vector).norm();
                let ang = b.rotation.angle_to(&a.rotation);
                assert!(
                    lin <= CONTACT_SPEED_M_S * dt + 1e-12,
                    "{arm} at {k}: {lin} m"
                );
                assert!(
                    ang <= CONTACT_ANGULAR_SPEED_RAD_S * dt + 1e-12,
                    "{arm} at {k}"
                );
            }
        }
    }

    #[test]
    fn every_primitive_stays_in_limits_and_hits_its_targets() {
        let plan = Plan::default_plan();
        let mut mp = MotionPlanner::new(&plan, MotionSettings::default()).unwrap();
        let mut worst = Worst {
            target_mm: 0.0,
            target_rad: 0.0,
            max_step_rad: 0.0,
        };
        for stitch in [0, 9] {
            let mut state = mp.home_state();
            let home = mp.home(&state);
            check(&mut mp, &home, &mut worst);
            state = MotionPlanner::end_state(&home);
            for kind in PrimitiveKind::ALL {
                let m = mp
                    .plan(kind, stitch, &state)
                    .unwrap_or_else(|e| panic!("{kind} {stitch}: {e}"));
                check(&mut mp, &m, &mut worst);
                if kind == PrimitiveKind::Insert {
                    // The needle tip (from FK and the grasp) enters at the insertion point and
                    // passes the exit point, each within 1 mm (points from the calibration).
                    let s = plan.stitches[stitch];
                    let ins = plan.calibration.image_to_world(s.insertion_cm);
                    let exit = plan.calibration.image_to_world(s.exit_cm);
                    let at = m
                        .targets
                        .iter()
                        .find(|t| t.what == "insertion")
                        .unwrap()
                        .index;
                    let tip = mp.tip(Arm::Primary, m.q(Arm::Primary, at)).unwrap();
                    let needle_tip = mp.needle_tip(&tip, true);
                    assert!(
                        (needle_tip - ins).norm() < 1e-3,
                        "{}",
                        (needle_tip - ins).norm()
                    );
                    let closest = (at..m.len())
                        .map(|k| {
                            let tip = mp.tip(Arm::Primary, m.q(Arm::Primary, k)).unwrap();
                            (mp.needle_tip(&tip, true) - exit).norm()
                        })
                        .fold(f64::INFINITY, f64::min);
                    assert!(
                        closest < 1e-3,
                        "needle tip passes {closest} m from the exit"
                    );
                }
                state = MotionPlanner::end_state(&m);
                eprintln!(
                    "stitch {stitch} {kind}: {} samples, {:.2} s",
                    m.len(),
                    m.duration_s()
                );
            }
        }
        eprintln!(
            "worst target error {:.4} mm, {:.5} rad; largest joint step {:.3} rad",
            worst.target_mm, worst.target_rad, worst.max_step_rad
        );
        assert!(
            worst.max_step_rad < 0.3,
            "a joint jumped {} rad between samples",
            worst.max_step_rad
        );
    }
}
