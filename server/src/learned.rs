//! LfD preparation: what turns a learned model's output into a motion the loop may run, or
//! says why it may not (the supervisor runs the plan then).
//!
//! [`prepare`] takes the planner's validated reference of a primitive and, for each arm the
//! registry has a model for: builds the model's condition ([`condition_for`]: the stitch's
//! [`condition_values`], the arm's start joints), refuses a condition outside the model's
//! training range, generates the model on the reference's (densified, [`LEARNED_SAMPLE_S`])
//! times, turns a task-space model's poses into joints ([`retarget_task`]: the task frame of
//! this stitch, pinned to the arm, the plan's key poses and its end, on the plan's path where
//! the task fixes it, [`FIXED_PATHS`], then the velocity IK), moves a joint-space model's ends
//! onto the arm and the plan ([`align_ends`]), slows the motion down where the learned path or
//! its blend is too fast ([`time_scale`]: by up to [`MAX_LOCAL_TIME_SCALE`] there, the whole
//! motion by up to [`MAX_TIME_SCALE`]), and checks the blend the
//! loop will command, rolled out ([`run_checks`]: limits and velocity, the speed share, the key
//! poses, the fixed paths, the knot's winding, the end, the cell's clearance). A model that
//! fails is reported in [`Prepared::refused_models`] with a [`Refused`] reason, and its arm runs
//! on the plan.
//!
//! Everything here is a plain function of its arguments: no IO, no async, no clock; the
//! supervisor calls [`prepare`] on a blocking worker. The recordings' segment conditions
//! ([`condition_json`]) use the same names, so demonstrations and runs are training data for
//! the models this module runs.

use std::collections::BTreeMap;

use serde::Serialize;
use suture_control::{ARMS, BlendLaw, KEY_SCALE_RAD, Trajectory, TrajectoryError};
use suture_lfd::{Registry, TrajectoryModel};
use suture_planner::{
    Activity, Arm, ArmsState, CellClearance, ClearancePolicy, Contact, Plan, PrimitiveKind,
};
use suture_sim::{ENTRY_TOLERANCE_M, SUCCESS_TOLERANCE_RAD};

/// `k` of the (33) blend weight for learned trajectories (w(0) = tanh(k/2) = 0.05).
pub const BLEND_K: f64 = 0.1;

/// Where an arm's motion came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    /// The planner's geometric motion only.
    Geometric,
    /// A learned model blended with the geometric reference.
    Model,
}

/// How learned models run (`suture serve --lfd blend|alone|off`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LfdMode {
    /// The (32)-(33) blend with [`BlendLaw::Keys`]: the model leads between the motion's key
    /// configurations, the plan corrects near them.
    #[default]
    Blend,
    /// w = 1: the learned trajectory alone (checked like any motion before it moves).
    Alone,
    /// Models are ignored: every motion is the plan's.
    Off,
}

impl LfdMode {
    /// The name on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            LfdMode::Blend => "blend",
            LfdMode::Alone => "alone",
            LfdMode::Off => "off",
        }
    }
}

/// The motion [`prepare`] hands to the loop, and what it says about the models.
pub struct Prepared {
    /// The reference, with each accepted arm's learned motion.
    pub trajectory: Box<Trajectory>,
    /// Per arm: the plan's or a model's.
    pub sources: [Source; ARMS],
    /// Models refused, with the reason (`primitive/arm: why`).
    pub refused_models: Vec<String>,
    /// How much slower than planned the motion runs.
    pub time_scale: f64,
    /// Per arm, the rolled-out blend's mean `w` (`None`: on the plan).
    pub mean_w: [Option<f64>; ARMS],
    /// Models whose condition lies outside their training range, with the field.
    pub outside_training_range: Vec<String>,
}

/// Why a learned motion does not run (after `primitive/arm: ` in
/// [`Prepared::refused_models`]; `scripts/sim-eval.py` counts these texts, keep them).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Refused {
    /// The learned trajectory fails the loop's checks (finite, limits, velocity).
    #[error(transparent)]
    Invalid(#[from] TrajectoryError),
    /// The trajectory has no learned motion to blend (a bug: it was just put in).
    #[error("no learned trajectory")]
    NoLearnedTrajectory,
    /// The rolled-out blend is too fast.
    #[error(
        "the blend would move at {:.0} % of the velocity limits (at most {:.0} %)",
        .share * 100.0,
        BLEND_SPEED_SHARE * 100.0
    )]
    TooFast {
        /// Its peak share of the velocity limits.
        share: f64,
    },
    /// The blend would take the needle off a grasp pose (where the needle stays).
    #[error(
        "would take the needle {:.1} mm / {:.1} deg off its {what} pose (tolerance {:.1} mm / {:.0} deg: the needle stays where the jaw takes it)",
        .off_m * 1e3,
        .off_rad.to_degrees(),
        PATH_TOLERANCE_M * 1e3,
        PATH_TOLERANCE_RAD.to_degrees()
    )]
    OffTheGrasp {
        /// Which key pose.
        what: &'static str,
        /// How far (m).
        off_m: f64,
        /// How far (rad).
        off_rad: f64,
    },
    /// The blend would miss a key pose.
    #[error(
        "would miss its {what} pose by {:.1} mm / {:.1} deg (tolerance {:.1} mm / {:.0} deg)",
        .off_m * 1e3,
        .off_rad.to_degrees(),
        KEY_POSE_TOLERANCE_M * 1e3,
        KEY_POSE_TOLERANCE_RAD.to_degrees()
    )]
    MissesKeyPose {
        /// Which key pose.
        what: &'static str,
        /// How far (m).
        off_m: f64,
        /// How far (rad).
        off_rad: f64,
    },
    /// The blend would leave a path the task fixes ([`FIXED_PATHS`]).
    #[error(
        "would leave the planned path by {:.1} mm / {:.1} deg at {:.0} % of the motion (tolerance {:.1} mm / {:.0} deg)",
        .off_m * 1e3,
        .off_rad.to_degrees(),
        .at_percent,
        .tolerance_m * 1e3,
        .tolerance_rad.to_degrees()
    )]
    LeavesPath {
        /// How far (m).
        off_m: f64,
        /// How far (rad).
        off_rad: f64,
        /// Where, in % of the motion's duration.
        at_percent: f64,
        /// The path's tolerance (m).
        tolerance_m: f64,
        /// The path's tolerance (rad).
        tolerance_rad: f64,
    },
    /// A knot that would wind the thread fewer turns than the plan's.
    #[error(
        "would wind the thread {got:.2} turns about the post, the plan {want:.2} (at most {tolerance} fewer)",
        tolerance = WINDING_TOLERANCE_TURNS
    )]
    TooFewTurns {
        /// The blend's turns.
        got: f64,
        /// The plan's.
        want: f64,
    },
    /// The motion has no samples.
    #[error("an empty motion")]
    EmptyMotion,
    /// The blend would end too far from the plan's end.
    #[error(
        "would end {gap_rad:.3} rad from the plan's end (at most {:.3})",
        0.5 * SUCCESS_TOLERANCE_RAD
    )]
    EndsOffPlan {
        /// Joint distance from the plan's end (rad).
        gap_rad: f64,
    },
    /// A sample of the other arm's motion is missing (a bug: both have the reference's length).
    #[error("sample {sample} missing from the motion")]
    MissingSample {
        /// The sample.
        sample: usize,
    },
    /// The blend would break the cell's clearance.
    #[error("would break the clearance at {at_percent:.0} % of the motion: {bodies}")]
    BreaksClearance {
        /// Where, in % of the motion's duration.
        at_percent: f64,
        /// Which bodies, and by how much ([`CellClearance::describe`]).
        bodies: String,
    },
    /// The model names a task frame this build does not know.
    #[error("unknown task frame {frame:?}")]
    UnknownFrame {
        /// The manifest's frame.
        frame: Option<String>,
    },
    /// The stitch has no such frame.
    #[error("stitch {stitch} has no {frame} frame")]
    NoFrame {
        /// The stitch.
        stitch: usize,
        /// The frame.
        frame: &'static str,
    },
    /// The model gave another number of poses than samples asked for.
    #[error("{poses} poses for {samples} samples")]
    PoseCount {
        /// Poses given.
        poses: usize,
        /// Samples asked for.
        samples: usize,
    },
    /// Retargeting the model's poses failed.
    #[error(transparent)]
    Retarget(#[from] suture_lfd::Error),
    /// Forward kinematics of the plan or the arm failed.
    #[error(transparent)]
    Kinematics(#[from] suture_kinematics::Error),
    /// The velocity IK cannot follow the learned tip path.
    #[error("the IK cannot follow the learned tip path: {0}")]
    IkCannotFollow(#[source] suture_lfd::Error),
}

/// The control loop's clearance check for `plan`'s cell (`None`, logged, when it cannot be
/// built: validation refuses such a plan before it gets here).
pub fn clearance_for(plan: &Plan) -> Option<Box<CellClearance>> {
    match CellClearance::new(plan, ClearancePolicy::default()) {
        Ok(c) => Some(Box::new(c)),
        Err(e) => {
            tracing::error!(target: "suture::supervisor", error = %e, "no clearance model for the cell");
            None
        }
    }
}

/// The task parameters of a stitch by name (metres, world frame): `bite_m` (insertion to exit),
/// `insertion_x|y|z`, `exit_x|y|z`, `stitch`.
pub fn condition_values(plan: &Plan, stitch: usize) -> Vec<(&'static str, f64)> {
    let Some(s) = plan.stitches.get(stitch) else {
        return Vec::new();
    };
    let i = plan.to_world(s.insertion_cm);
    let e = plan.to_world(s.exit_cm);
    vec![
        ("bite_m", (e - i).norm()),
        ("insertion_x", i.x),
        ("insertion_y", i.y),
        ("insertion_z", i.z),
        ("exit_x", e.x),
        ("exit_y", e.y),
        ("exit_z", e.z),
        ("stitch", stitch as f64),
    ]
}

/// The task frame of a primitive in the world frame the recorded tip poses are in
/// (`world_from_frame`), by the names of the condition JSON's `frame_*` fields
/// ([`suture_lfd::task::FRAME_FIELDS`]): what a task-space model's training data is expressed
/// against. Empty for a stitch that has no frame.
pub fn frame_values(plan: &Plan, stitch: usize, kind: PrimitiveKind) -> Vec<(&'static str, f64)> {
    let Some(f) = suture_planner::TaskFrame::of(kind).world_from_frame(plan, stitch) else {
        return Vec::new();
    };
    let (t, q) = (f.translation.vector, f.rotation.coords);
    suture_lfd::task::FRAME_FIELDS
        .into_iter()
        .zip([t.x, t.y, t.z, q.x, q.y, q.z, q.w])
        .collect()
}

/// The model's condition vector for a stitch: fields known by name, start joints as
/// `q_start_<i>` (or `q0_<i>`), anything else at the model's training mean.
fn condition_for(model: &dyn TrajectoryModel, plan: &Plan, stitch: usize, q0: &[f64]) -> Vec<f64> {
    let known = condition_values(plan, stitch);
    let m = model.manifest();
    m.condition
        .iter()
        .enumerate()
        .map(|(i, f)| {
            if let Some((_, v)) = known.iter().find(|(k, _)| *k == f.name) {
                return *v;
            }
            let joint = f
                .name
                .strip_prefix("q_start_")
                .or_else(|| f.name.strip_prefix("q0_"))
                .and_then(|j| j.parse::<usize>().ok());
            if let Some(j) = joint
                && let Some(v) = q0.get(j)
            {
                return *v;
            }
            m.normalization
                .condition_mean
                .get(i)
                .copied()
                .unwrap_or(0.0)
        })
        .collect()
}

/// The most a learned motion as a whole is slowed down (its duration) to keep it inside the
/// velocity limits; a model that needs more is refused (its output is far from what it was
/// trained on). One part of it may be slowed more, [`MAX_LOCAL_TIME_SCALE`].
pub const MAX_TIME_SCALE: f64 = 2.0;

/// Longest interval between the samples a learned trajectory is generated at (s): the
/// reference is densified to it first ([`Trajectory::densified`]).
pub const LEARNED_SAMPLE_S: f64 = 0.02;

/// Margin on the slow-down, so the stretched motion is not exactly at a limit.
const TIME_SCALE_SLACK: f64 = 1.02;

/// Share of a learned trajectory at each end over which [`align_ends`] fades an offset.
pub const ALIGN_FRACTION: f64 = 0.3;

/// The plan says where a primitive starts and ends, the model how it moves in between (as a
/// DMP's start and goal do): `q_LfD(s) += (q0 - q_LfD(0)) (1 - m(s / f)) + (q_end - q_LfD(1))
/// m((s - 1 + f) / f)`, `m` the minimum-jerk ramp 0 -> 1, `f` = [`ALIGN_FRACTION`], `q0` the
/// arm's joints, `q_end` the reference's last sample. Without it the blend (32) would step at
/// the first tick (with `w >= tanh(k / 2)` a start offset of the model is a jump of `w` times
/// it) and settle `w` times the model's end error away from the planned end. The result is
/// validated like any model output (limits, velocity) before it is used.
pub fn align_ends(q: &mut [f64], times: &[f64], q0: &[f64], q_end: &[f64]) {
    let n = q0.len();
    if n == 0 || q_end.len() != n || q.len() < n || times.is_empty() {
        return;
    }
    let ramp = suture_lfd::retarget::ramp;
    let start: Vec<f64> = q0.iter().zip(&q[..n]).map(|(a, b)| a - b).collect();
    let last = q.len() - n;
    let end: Vec<f64> = q_end.iter().zip(&q[last..]).map(|(a, b)| a - b).collect();
    for (row, s) in q.chunks_exact_mut(n).zip(times) {
        let ms = 1.0 - ramp(s / ALIGN_FRACTION);
        let me = ramp((s - 1.0 + ALIGN_FRACTION) / ALIGN_FRACTION);
        for ((v, a), b) in row.iter_mut().zip(&start).zip(&end) {
            *v += a * ms + b * me;
        }
    }
}

/// One arm's learned trajectory before validation.
struct Candidate {
    /// `primitive/arm`, for messages.
    name: String,
    /// With its ends on the arm and the plan ([`align_ends`]).
    aligned: Vec<f64>,
    /// As the model generated it.
    raw: Vec<f64>,
    /// The reference in the tissue retimed to the model's pace: from this sample on, these
    /// rows replace the plan's ([`retarget_task`]); the plan's own rows, to put back if the
    /// model is refused.
    retimed: Option<Retimed>,
    /// Whether the model predicts tip poses (retargeted here) rather than joints.
    task_space: bool,
}

/// Why an arm's model was not run (its arm runs on the plan).
enum NotRun {
    /// Refused: `primitive/arm: reason` ([`Prepared::refused_models`]).
    Refused(String),
    /// Its condition lies outside its training range
    /// ([`Prepared::outside_training_range`]).
    OutsideTrainingRange(String),
}

/// What [`prepare`] works with, for one primitive of one stitch.
#[derive(Clone, Copy)]
struct Setting<'a> {
    kind: PrimitiveKind,
    stitch: usize,
    plan: &'a Plan,
    robot: &'a suture_kinematics::Robot,
    start: &'a ArmsState,
    keys: &'a [KeyPose],
}

/// The reference of one arm in the tissue, retimed to a learned motion's pace along the same
/// arc ([`suture_lfd::retarget::follow_path`]): the plan's path, the model's clock. With the
/// reference and the learned motion at the same point of the arc, the blend (32) of the two is
/// on the arc whatever `w` is (blending joints at two points of the arc cut across it, measured:
/// 3.9 deg off the planned path at 90 % of a learned insert).
#[derive(Debug, Clone)]
struct Retimed {
    /// The first sample it replaces.
    from: usize,
    /// The retimed rows (`dof` per sample).
    rows: Vec<f64>,
    /// The plan's rows they replace.
    plan: Vec<f64>,
}

impl Retimed {
    /// Puts the retimed rows (`true`) or the plan's (`false`) into `arm`'s reference.
    fn apply(&self, t: &mut Trajectory, arm: usize, retimed: bool) {
        let d = t.dof;
        let rows = if retimed { &self.rows } else { &self.plan };
        if let Some(dst) = t.q[arm].get_mut(self.from * d..self.from * d + rows.len()) {
            dst.copy_from_slice(rows);
        }
    }
}

/// How learned motions are blended: `k` of (33) and the `--lfd` mode.
#[derive(Debug, Clone, Copy)]
pub struct Blending {
    /// `k` of (33).
    pub k: f64,
    /// `--lfd`.
    pub mode: LfdMode,
}

/// A key pose of a motion: a target the planner names (`grasp`, `insertion`, ...), where a
/// learned motion must pass within [`KEY_POSE_TOLERANCE_M`] / [`KEY_POSE_TOLERANCE_RAD`].
#[derive(Debug, Clone)]
pub struct KeyPose {
    arm: usize,
    what: &'static str,
    /// `world_from_tip` the plan requires there.
    pose: nalgebra::Isometry3<f64>,
    /// The planned joints there (to find the moment in the densified reference).
    q: Vec<f64>,
}

/// How far a learned motion may pass from a key pose and still run (m): three quarters of the
/// insert's entry and exit tolerance, the tightest success tolerance of any primitive.
pub const KEY_POSE_TOLERANCE_M: f64 = 0.75 * ENTRY_TOLERANCE_M;
/// The orientation part of [`KEY_POSE_TOLERANCE_M`] (rad): the needle's tip sits a needle
/// radius or two from the jaw, so 3 degrees move it by about 1 mm (with 0.2 rad a learned
/// insert passed its key poses and entered the tissue 3.3 mm off).
pub const KEY_POSE_TOLERANCE_RAD: f64 = 0.05;
/// How far a learned motion may pass from a fixed path ([`FIXED_PATHS`], m): a quarter of the
/// entry and exit tolerance. Learned poses there are put on the path ([`retarget_task`]), so
/// only the IK and the blend move them off it; with the key poses' 1.5 mm / 3 degrees, a jaw
/// 1.4 mm and 2.5 degrees off put the needle's tip 2.38 mm from the planned entry (tolerance
/// 2 mm), measured.
pub const PATH_TOLERANCE_M: f64 = 0.25 * ENTRY_TOLERANCE_M;
/// The orientation part of [`PATH_TOLERANCE_M`] (rad): 1 degree moves the needle's tip
/// by about 0.3 mm.
pub const PATH_TOLERANCE_RAD: f64 = 0.0175;

/// The key poses where a jaw closes on the needle: where it takes the needle, the needle sits
/// in the jaw until the next grasp, and every later needle tip position inherits the offset, so
/// a learned motion must meet these within [`PATH_TOLERANCE_M`] /
/// [`PATH_TOLERANCE_RAD`] (measured: a learned grasp within the key poses' 1.5 mm / 3
/// degrees, then an insert on the planned path, entered the tissue 2.37 mm from the planned
/// point).
const NEEDLE_GRASPS: [&str; 3] = ["grasp", "tip_grasp", "regrasp"];
/// The largest share of the velocity limits the rolled-out blend may use (the loop blends every
/// millisecond, the roll-out every [`LEARNED_SAMPLE_S`]: a margin for what lies between).
pub const BLEND_SPEED_SHARE: f64 = 0.9;

/// The key poses of a planned motion.
pub fn key_poses(m: &suture_planner::MotionPlan) -> Vec<KeyPose> {
    m.targets
        .iter()
        .filter(|t| t.index < m.len())
        .map(|t| KeyPose {
            arm: t.arm.index(),
            what: t.what,
            pose: t.pose.to_isometry(),
            q: m.q(t.arm, t.index).to_vec(),
        })
        .collect()
}

/// The reference's sample where `arm` is at joints `q` (the planned moment of a key pose).
fn moment(t: &Trajectory, arm: usize, q: &[f64]) -> usize {
    (0..t.len())
        .min_by(|&i, &j| {
            let di = suture_lfd::blend::joint_distance(t.q_at(arm, i), q);
            let dj = suture_lfd::blend::joint_distance(t.q_at(arm, j), q);
            di.total_cmp(&dj)
        })
        .unwrap_or(0)
}

/// The key poses between which the task fixes the instrument's path, so that a learned motion
/// follows the plan's path there at its own pace ([`suture_lfd::retarget::follow_path`]) and is
/// checked against it within the span's tolerance (m, rad), not only at its key poses. The
/// insert's needle from where its tip starts down onto the entry point (a learned descent that
/// met the insertion pose had pierced the tissue 2.37 mm away on the way, measured) to where it
/// is left; the pull-out's from the tip grasp to where the needle is out (blends that met both
/// of the insert's key poses left the tissue 4.5 mm off the exit point, or never entered it,
/// measured): both in the tissue, at [`PATH_TOLERANCE_M`] / [`PATH_TOLERANCE_RAD`]. The knot's
/// loops from above their start to their end: the thread must wind about the other jaw, and an
/// average of demonstrations that started the loops at different moments starts them during
/// the descent (measured: learned knots wound the thread 1.00 of the plan's 2.00 turns, on
/// every held-out plan); in the air, at the key poses' tolerance.
pub const FIXED_PATHS: [(PrimitiveKind, &str, &str, f64, f64); 3] = [
    (
        PrimitiveKind::Insert,
        "above_insertion",
        "insert_end",
        PATH_TOLERANCE_M,
        PATH_TOLERANCE_RAD,
    ),
    (
        PrimitiveKind::PullOut,
        "tip_grasp",
        "pulled_out",
        PATH_TOLERANCE_M,
        PATH_TOLERANCE_RAD,
    ),
    (
        PrimitiveKind::Knot,
        "above_loops",
        "loops_done",
        KEY_POSE_TOLERANCE_M,
        KEY_POSE_TOLERANCE_RAD,
    ),
];

/// How far a learned motion may leave the fixed path of a `kind` motion ([`FIXED_PATHS`]; m,
/// rad).
fn fixed_path_tolerance(kind: PrimitiveKind) -> (f64, f64) {
    FIXED_PATHS
        .iter()
        .find(|f| f.0 == kind)
        .map_or((PATH_TOLERANCE_M, PATH_TOLERANCE_RAD), |f| (f.3, f.4))
}

/// The samples of `arm` on a fixed path during a `kind` motion of `t`: from the moment of the
/// first key pose [`FIXED_PATHS`] names to the second's. `None` when the motion has no such
/// span for this arm.
fn fixed_path(
    t: &Trajectory,
    kind: PrimitiveKind,
    arm: usize,
    keys: &[KeyPose],
) -> Option<std::ops::RangeInclusive<usize>> {
    let (_, from, to, _, _) = FIXED_PATHS.iter().find(|f| f.0 == kind)?;
    let key = |what: &str| keys.iter().find(|k| k.arm == arm && k.what == what);
    let (a, b) = (moment(t, arm, &key(from)?.q), moment(t, arm, &key(to)?.q));
    (b > a).then_some(a..=b)
}

/// Turns of the thread's head (the needle's tail, carried by the driver's jaw) about the vertical
/// axis through `post` over `path` (the reference's layout) from sample `from` to `to`.
fn thread_turns(
    path: &[f64],
    dof: usize,
    (from, to): (usize, usize),
    post: &nalgebra::Point3<f64>,
    world_from_base: &nalgebra::Isometry3<f64>,
    tail_in_tip: &nalgebra::Point3<f64>,
    robot: &suture_kinematics::Robot,
) -> f64 {
    let mut ws = robot.workspace();
    let tails = (from..=to).filter_map(|k| {
        let q = path.get(k * dof..(k + 1) * dof)?;
        let tip = robot.forward(q, &mut ws).ok()?;
        Some(world_from_base * suture_planner::to_isometry(tip) * tail_in_tip)
    });
    turns_about(tails, post)
}

/// Signed turns (counter-clockwise seen from above positive) of a sequence of points about the
/// vertical axis through `post`.
fn turns_about(
    points: impl Iterator<Item = nalgebra::Point3<f64>>,
    post: &nalgebra::Point3<f64>,
) -> f64 {
    let mut prev: Option<f64> = None;
    let mut turns = 0.0;
    for tail in points {
        let a = (tail.y - post.y).atan2(tail.x - post.x);
        if let Some(p) = prev {
            let mut da = a - p;
            while da > std::f64::consts::PI {
                da -= std::f64::consts::TAU;
            }
            while da < -std::f64::consts::PI {
                da += std::f64::consts::TAU;
            }
            turns += da / std::f64::consts::TAU;
        }
        prev = Some(a);
    }
    turns
}

/// How many fewer turns than the plan's a learned knot may wind the thread about the post.
pub const WINDING_TOLERANCE_TURNS: f64 = 0.1;

/// The first of a learned motion's tip poses (`tips`, one per sample of a fixed span; `None`
/// where the FK failed) that lies farther than `lin` (m) / `ang` (rad) from the planned tip path
/// of the span (`planned`), with its distance and angle; `None` when every one is on it. The
/// walk goes along the path at the motion's own pace and never backs up: each pose is compared
/// with the part of the path from the last match on, as far along it as the tip can have come
/// since ([`PATH_REACH`] times the tip's own step plus twice the tolerance). A path that
/// comes back onto itself, such as the knot's loops (two turns of one circle), is then matched
/// turn by turn (searched to its end, a pose of the first turn matched a point of the second,
/// and the motion's second turn was measured against the lift after it: 3 to 5 learned knots
/// of 240 per method were refused 1.5-2.0 mm "off the planned path" at the second turn's start).
fn first_off_path(
    tips: &[Option<nalgebra::Isometry3<f64>>],
    planned: &[nalgebra::Isometry3<f64>],
    lin: f64,
    ang: f64,
) -> Option<(usize, (f64, f64))> {
    let mut from = 0usize;
    let mut previous: Option<nalgebra::Vector3<f64>> = None;
    for (i, here) in tips.iter().enumerate() {
        let step = match (previous, here) {
            (Some(p), Some(h)) => (h.translation.vector - p).norm(),
            _ => 0.0,
        };
        let reach = PATH_REACH * (step + 2.0 * lin);
        let (j, off) = nearest_on_path(here.as_ref(), planned, from, reach)?;
        if !(off.0 <= lin && off.1 <= ang) {
            return Some((i, off));
        }
        from = j;
        previous = here.map(|h| h.translation.vector);
    }
    None
}

/// How much longer than the straight line between two poses the path between their nearest
/// points may be ([`first_off_path`]): an arc is at most pi/2 times its chord up to a half
/// circle.
const PATH_REACH: f64 = 2.0;

/// The point of a planned tip path (`planned`, from sample `from` on, at most `reach` m along
/// it) nearest to `here`: the sample it lies closest to, and the distance (m, to the path's
/// segments on either side of that sample) and angle (rad, to that sample's orientation).
/// `None` for an empty path; an unknown pose (`here` `None`) is infinitely far.
fn nearest_on_path(
    here: Option<&nalgebra::Isometry3<f64>>,
    planned: &[nalgebra::Isometry3<f64>],
    from: usize,
    reach: f64,
) -> Option<(usize, (f64, f64))> {
    let last = planned.len().checked_sub(1)?;
    let from = from.min(last);
    let Some(here) = here else {
        return Some((from, (f64::INFINITY, f64::INFINITY)));
    };
    let p = here.translation.vector;
    let point = |j: usize| planned[j].translation.vector;
    let to_segment = |a: nalgebra::Vector3<f64>, b: nalgebra::Vector3<f64>| {
        let ab = b - a;
        let l2 = ab.norm_squared();
        let u = if l2 > 0.0 {
            ((p - a).dot(&ab) / l2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (a + ab * u - p).norm()
    };
    // The samples within `reach` along the path (the first always).
    let mut along = 0.0;
    let within = (from..=last).take_while(|&j| {
        if j > from {
            along += (point(j) - point(j - 1)).norm();
        }
        along <= reach
    });
    let j = within.min_by(|&x, &y| (point(x) - p).norm().total_cmp(&(point(y) - p).norm()))?;
    let mut lin = (point(j) - p).norm();
    if j > from {
        lin = lin.min(to_segment(point(j - 1), point(j)));
    }
    if j < last {
        lin = lin.min(to_segment(point(j), point(j + 1)));
    }
    Some((j, (lin, here.rotation.angle_to(&planned[j].rotation))))
}

/// Checks the blended motion of `arm` (`path`, the reference's layout) before it moves: it is at
/// each of its key poses at the planned moment (the jaws open and close on the plan's clock: a
/// learned grasp that arrives a little late grasped the needle off its planned point, measured,
/// and the insert after it missed by 3.5 mm), it stays on the planned tip path, at its own speed
/// along it, wherever the task fixes the path ([`FIXED_PATHS`]), a knot winds the
/// thread as the plan's does, and it ends within half the success check's tolerance of the
/// plan's end. `Err` says what it misses, and by how much.
fn check_key_poses(
    t: &Trajectory,
    kind: PrimitiveKind,
    arm: usize,
    path: &[f64],
    keys: &[KeyPose],
    plan: &Plan,
    robot: &suture_kinematics::Robot,
) -> Result<(), Refused> {
    let d = t.dof;
    let n = t.len();
    let world_from_base = plan.cell.base(Arm::ALL[arm]).to_isometry();
    let mut ws = robot.workspace();
    let mut tip = |q: &[f64]| {
        robot
            .forward(q, &mut ws)
            .ok()
            .map(|x| world_from_base * suture_planner::to_isometry(x))
    };
    let miss = |a: Option<nalgebra::Isometry3<f64>>, b: &nalgebra::Isometry3<f64>| {
        a.map_or((f64::INFINITY, f64::INFINITY), |a| {
            (
                (a.translation.vector - b.translation.vector).norm(),
                a.rotation.angle_to(&b.rotation),
            )
        })
    };
    let within =
        |(lin, ang): (f64, f64)| lin <= KEY_POSE_TOLERANCE_M && ang <= KEY_POSE_TOLERANCE_RAD;
    for key in keys.iter().filter(|k| k.arm == arm) {
        let at = moment(t, arm, &key.q);
        // At the key pose for as long as the plan holds it there (a jaw opens or closes).
        let mut k = at;
        while k < n && (k == at || suture_lfd::blend::joint_distance(t.q_at(arm, k), &key.q) < 1e-9)
        {
            let off = miss(path.get(k * d..(k + 1) * d).and_then(&mut tip), &key.pose);
            let grasp = NEEDLE_GRASPS.contains(&key.what);
            if grasp && !(off.0 <= PATH_TOLERANCE_M && off.1 <= PATH_TOLERANCE_RAD) {
                return Err(Refused::OffTheGrasp {
                    what: key.what,
                    off_m: off.0,
                    off_rad: off.1,
                });
            }
            if !within(off) {
                return Err(Refused::MissesKeyPose {
                    what: key.what,
                    off_m: off.0,
                    off_rad: off.1,
                });
            }
            k += 1;
        }
    }
    if let Some(span) = fixed_path(t, kind, arm, keys) {
        // On the planned path in the tissue: each sample near the nearest point of it (on a
        // segment between planned samples), never backing up along it. The needle's arc is
        // fixed by the tissue; how fast the needle moves along it is the model's (comparing
        // the two at the same moment refused every learned insert that drove the arc at its
        // own speed, measured: 1.4 mm / 2.9 deg at 73 % of the motion).
        let planned: Vec<nalgebra::Isometry3<f64>> =
            span.clone().filter_map(|k| tip(t.q_at(arm, k))).collect();
        let (lin, ang) = fixed_path_tolerance(kind);
        let tips: Vec<_> = span
            .clone()
            .map(|k| path.get(k * d..(k + 1) * d).and_then(&mut tip))
            .collect();
        if let Some((i, off)) = first_off_path(&tips, &planned, lin, ang) {
            let k = span.start() + i;
            return Err(Refused::LeavesPath {
                off_m: off.0,
                off_rad: off.1,
                at_percent: 100.0 * t.t_s[k] / t.duration_s().max(1e-9),
                tolerance_m: lin,
                tolerance_rad: ang,
            });
        }
    }
    // The knot's loops, rolled out, must wind the thread about the post (the receiver's jaw at
    // its `post` key pose) as the plan's do, within WINDING_TOLERANCE_TURNS: the key poses at the
    // loops' start and end say nothing of what lies between (measured: a learned knot that met
    // every key pose wound 1.00 of the 1.75 turns the world needs).
    'winding: {
        if !(kind == PrimitiveKind::Knot && Arm::ALL[arm] == plan.assignment.driver) {
            break 'winding;
        }
        let find = |what: &str| keys.iter().find(|k| k.what == what);
        let (Some(start), Some(done), Some(post)) =
            (find("loop_start"), find("loops_done"), find("post"))
        else {
            break 'winding;
        };
        let (from, to) = (moment(t, arm, &start.q), moment(t, arm, &done.q));
        if to <= from {
            break 'winding;
        }
        let needle = &plan.needle;
        let tail_in_tip = suture_planner::needle_from_grasp(needle.radius_m, &needle.primary_grasp)
            .inverse()
            * nalgebra::Point3::new(needle.radius_m, 0.0, 0.0);
        let world_from_base = plan.cell.base(Arm::ALL[arm]).to_isometry();
        let post = nalgebra::Point3::from(post.pose.translation.vector);
        let planned: Vec<f64> = (0..t.len()).flat_map(|k| t.q_at(arm, k).to_vec()).collect();
        let args = (&post, &world_from_base, &tail_in_tip, robot);
        let want = thread_turns(&planned, t.dof, (from, to), args.0, args.1, args.2, args.3);
        let got = thread_turns(path, t.dof, (from, to), args.0, args.1, args.2, args.3);
        if got * want.signum() < want.abs() - WINDING_TOLERANCE_TURNS {
            return Err(Refused::TooFewTurns { got, want });
        }
    }
    let (Some(end), Some(planned)) = (
        path.get(n.saturating_sub(1) * d..n * d),
        (n > 0).then(|| t.q_at(arm, n - 1)),
    ) else {
        return Err(Refused::EmptyMotion);
    };
    let gap = robot.joint_distance(end, planned);
    if gap > 0.5 * SUCCESS_TOLERANCE_RAD {
        return Err(Refused::EndsOffPlan { gap_rad: gap });
    }
    Ok(())
}

/// Puts `lfd` in as `arm`'s learned motion and checks it: the trajectory validates (limits,
/// speeds), and the blend the loop will command, rolled out, stays inside the speed share, passes
/// the motion's key poses ([`check_key_poses`]) and keeps the clearance ([`check_clearance`]).
/// `Ok` is the blend's mean `w`; on `Err` the motion stays in `t` (the caller takes it out).
fn run_checks(
    t: &mut Trajectory,
    arm: usize,
    lfd: Vec<f64>,
    (kind, keys, plan, robot, start): (
        PrimitiveKind,
        &[KeyPose],
        &Plan,
        &suture_kinematics::Robot,
        &ArmsState,
    ),
    clearance: Option<&mut CellClearance>,
) -> Result<f64, Refused> {
    t.lfd[arm] = Some(lfd);
    t.validate(robot)?;
    let (path, w) = t
        .predicted_blend(arm, &start.q[arm])
        .ok_or(Refused::NoLearnedTrajectory)?;
    // The blend moves between the plan and the model as w changes, which adds speed neither
    // has: the loop would refuse it mid-motion (measured: a knot stopped at the velocity
    // limit), so it is refused here, before it moves.
    let speed = t.speed_ratio(&path, robot);
    if speed > BLEND_SPEED_SHARE {
        return Err(Refused::TooFast { share: speed });
    }
    check_key_poses(t, kind, arm, &path, keys, plan, robot)?;
    check_clearance(t, arm, &path, start, clearance)?;
    Ok(w)
}

/// Checks the blended motion of `arm` (`path`, the reference's layout) against the cell's
/// clearance at every sample, with the other arm where it will be: on its own blend when it
/// already has a learned motion, on the plan otherwise (the arms are decided in order, so the
/// last one decided sees the final pair). `None` (no clearance model for this cell): nothing
/// to check here; the control loop has none either.
fn check_clearance(
    t: &Trajectory,
    arm: usize,
    path: &[f64],
    start: &ArmsState,
    clearance: Option<&mut CellClearance>,
) -> Result<(), Refused> {
    let Some(c) = clearance else {
        return Ok(());
    };
    let d = t.dof;
    let other = 1 - arm;
    let other_path = t.predicted_blend(other, &start.q[other]).map(|(p, _)| p);
    for k in 0..t.len() {
        let (Some(q), Some(o)) = (
            path.get(k * d..(k + 1) * d),
            other_path
                .as_deref()
                .map_or(Some(t.q_at(other, k)), |p| p.get(k * d..(k + 1) * d)),
        ) else {
            return Err(Refused::MissingSample { sample: k });
        };
        let (p, s) = if arm == 0 { (q, o) } else { (o, q) };
        if let Err(v) = c.check(t.contact, p, s) {
            return Err(Refused::BreaksClearance {
                at_percent: 100.0 * t.t_s[k] / t.duration_s().max(1e-9),
                bodies: c.describe(&v),
            });
        }
    }
    Ok(())
}

/// How far beyond the clearance between the arms (m) the retarget starts to push an arm away
/// from the other ([`CellKeepout`]). Wide, because the other arm can come fast: measured on a
/// held-out plan's receiver's knot, the driver's wrist closed 12 cm in 0.12 s; a band of 5 mm
/// started the push 0.02 s before the clearance and the arms still came 6.8 mm together
/// (clearance 10 mm), 2 and 4 cm left 7.0 and 9.3 mm (at a push gain of 2), 6 cm (at 3,
/// [`suture_lfd::retarget::KEEPOUT_GAIN`]) kept them apart.
pub const ARMS_KEEPOUT_BAND_M: f64 = 0.06;

/// The same beyond the clearance to the table and the pad: they stand still, so the band only
/// has to cover the arm's own approach between two asks (20 ms), and a wider one would move
/// the posture of every motion whose links work near the table.
pub const ENVIRONMENT_KEEPOUT_BAND_M: f64 = 0.005;

/// What one arm's task-space motion keeps clear of while it is retargeted
/// ([`suture_lfd::retarget::Keepout`]): the cell's clearance under the motion's contact set,
/// with the other arm on its plan and, where it already has a learned motion, on that too (its
/// blend lies between the two). The smallest margin to the bands ([`ARMS_KEEPOUT_BAND_M`],
/// [`ENVIRONMENT_KEEPOUT_BAND_M`]) that the arm can change is the one reported.
/// Measured before it: the one learned motion of 243 held-out stitches (seed 99) still refused
/// was a receiver's knot whose arms came 6.3-9.6 mm together (clearance 10 mm), the IK only
/// checked against it.
struct CellKeepout<'a> {
    clearance: &'a mut CellClearance,
    contact: Contact,
    arm: Arm,
    /// Joints per arm.
    d: usize,
    /// The other arm's rows (`T x d`) it may be on: the plan's and its learned motion's.
    others: [Option<&'a [f64]>; 2],
    /// The reference's sample that the retarget's sample 0 is (a run from a later key pose).
    from: usize,
}

impl suture_lfd::retarget::Keepout for CellKeepout<'_> {
    fn margin(&mut self, sample: usize, q: &[f64], gradient: &mut [f64]) -> Option<f64> {
        let (k, d) = (self.from + sample, self.d);
        let mut smallest: Option<f64> = None;
        for other in self.others.iter().flatten() {
            let o = other.get(k * d..(k + 1) * d)?;
            let (p, s) = match self.arm {
                Arm::Primary => (q, o),
                Arm::Secondary => (o, q),
            };
            // Inside the clearance is a small margin here, not an error: the checks of the
            // rolled-out blend refuse what is still inside after the retarget.
            let _ = self.clearance.check(self.contact, p, s);
            let [arms, environment] = self.clearance.margins(self.contact, self.arm);
            for (m, g) in [
                (arms.0 - ARMS_KEEPOUT_BAND_M, arms.1),
                (environment.0 - ENVIRONMENT_KEEPOUT_BAND_M, environment.1),
            ] {
                if m.is_finite()
                    && smallest.is_none_or(|b| m < b)
                    && g.len() == gradient.len()
                    && g.iter().any(|x| *x != 0.0)
                {
                    smallest = Some(m);
                    gradient.copy_from_slice(g);
                }
            }
        }
        smallest
    }
}

/// A task-space model's output (`T x 9` at the normalised `times`) as joints of `arm`: the poses
/// in the arm's base frame (the model's task frame of this stitch), pinned to the arm's tip at
/// the start, the plan's key poses at their moments and its last pose at the end
/// ([`suture_lfd::retarget::align_pose_keys`]), then
/// the IK along the path from the arm's joints, its nullspace drawn toward the plan's joints
/// ([`suture_lfd::retarget::Retarget`]). Where that leaves the plan's IK branch (a tip path
/// does not say how the plan reconfigures the arm), the plan's joints up to the next key pose,
/// and the IK from there.
#[allow(clippy::too_many_arguments)]
fn retarget_task(
    features: &[f64],
    frame: suture_planner::TaskFrame,
    times: &[f64],
    t: &Trajectory,
    a: usize,
    arm: Arm,
    plan: &Plan,
    stitch: usize,
    robot: &suture_kinematics::Robot,
    q_start: &[f64],
    keys: &[KeyPose],
    kind: PrimitiveKind,
    mut keepout: Option<&mut CellKeepout<'_>>,
) -> Result<(Vec<f64>, Option<Retimed>), Refused> {
    use suture_lfd::retarget::{
        Keepout, MAX_ARC_SPEEDUP, Retarget, align_pose_keys, follow_path, poses_in_base,
    };
    let base_from_frame = frame
        .base_from_frame(plan, stitch, arm)
        .ok_or(Refused::NoFrame {
            stitch,
            frame: frame.as_str(),
        })?;
    let mut poses = Vec::with_capacity(times.len());
    poses_in_base(
        features,
        &suture_planner::to_transform(&base_from_frame),
        &mut poses,
    )?;
    let n = t.len();
    if poses.len() != n || n == 0 {
        return Err(Refused::PoseCount {
            poses: poses.len(),
            samples: n,
        });
    }
    let mut ws = robot.workspace();
    let start_tip = *robot.forward(q_start, &mut ws)?;
    let end_tip = *robot.forward(t.q_at(a, n - 1), &mut ws)?;
    // The model reaches the plan's key poses at its own moments (its demonstrations kept other
    // paces): moved onto the plan's, where the other arm and the pins below expect them.
    let planned_tips = (0..n)
        .map(|k| robot.forward(t.q_at(a, k), &mut ws).copied())
        .collect::<Result<Vec<_>, _>>()?;
    let key_samples: Vec<usize> = keys
        .iter()
        .filter(|k| k.arm == a)
        .map(|k| moment(t, a, &k.q))
        .collect();
    suture_lfd::retarget::retime_to_keys(&mut poses, times, &planned_tips, &key_samples);
    // The plan's key poses of this arm at their planned moments, between the arm's tip now
    // and the plan's last pose.
    let base_from_world = plan.cell.base(arm).to_isometry().inverse();
    let mut pins = vec![(0.0, 0.0, start_tip)];
    let mut pin_samples = Vec::new();
    for k in keys.iter().filter(|k| k.arm == a) {
        let from = moment(t, a, &k.q);
        // Held for as long as the plan holds it (a jaw opens or closes there).
        let mut to = from;
        while to + 1 < n && suture_lfd::blend::joint_distance(t.q_at(a, to + 1), &k.q) < 1e-9 {
            to += 1;
        }
        let pose = suture_planner::to_transform(&(base_from_world * k.pose));
        let at = |i: usize| times.get(i).copied().unwrap_or(0.0);
        pins.push((at(from), at(to), pose));
        pin_samples.push((from, to));
    }
    pins.push((1.0, 1.0, end_tip));
    align_pose_keys(&mut poses, times, &pins);
    let d = t.dof;
    let mut posture: Vec<f64> = (0..n).flat_map(|k| t.q_at(a, k).iter().copied()).collect();
    // Where the task fixes the path (the needle's arc in the tissue, FIXED_PATHS): the plan's
    // tip path, at the model's progress along it, and the IK's posture the plan's joints at that
    // same progress (at the same moment they would pull the arm toward another
    // point of the arc: measured, a wrist joint lagging 0.8 rad and then rushing at 6 rad/s).
    let mut retimed = None;
    let span = fixed_path(t, kind, a, keys);
    let tight = span.as_ref().map(|span| (*span.start(), *span.end()));
    if let Some(span) = span {
        let planned = span
            .clone()
            .map(|j| robot.forward(t.q_at(a, j), &mut ws).copied())
            .collect::<Result<Vec<_>, _>>()?;
        let first = *span.start();
        let len = span.end() + 1 - first;
        if let Some(model) = poses.get_mut(span) {
            let at = follow_path(model, &planned, MAX_ARC_SPEEDUP)?;
            for (i, x) in at.iter().enumerate() {
                let (j, u) = (x.floor() as usize, x.fract());
                let (qa, qb) = (t.q_at(a, first + j), t.q_at(a, (first + j + 1).min(n - 1)));
                for (p, (ya, yb)) in posture[(first + i) * d..(first + i + 1) * d]
                    .iter_mut()
                    .zip(qa.iter().zip(qb))
                {
                    *p = ya + (yb - ya) * u;
                }
            }
            retimed = Some(Retimed {
                from: first,
                rows: posture[first * d..(first + len) * d].to_vec(),
                plan: t.q[a][first * d..(first + len) * d].to_vec(),
            });
        }
    }
    let mut out = vec![0.0; n * t.dof];
    let followed = Retarget {
        tight,
        ..Retarget::default()
    }
    .run_keeping_out(
        robot,
        &mut ws,
        &poses,
        &t.t_s,
        q_start,
        &posture,
        &mut out,
        keepout.as_deref_mut().map(|k| k as &mut dyn Keepout),
    );
    if let Ok(r) = &followed
        && r.keepout_samples > 0
    {
        tracing::debug!(
            target: "suture::supervisor",
            primitive = kind.as_str(),
            arm = arm.as_str(),
            samples = r.keepout_samples,
            min_margin_mm = r.min_margin_m * 1e3,
            "learned motion kept clear of the cell"
        );
    }
    let ends_on_plan = |out: &[f64]| {
        robot.joint_distance(&out[(n - 1) * d..], &posture[(n - 1) * d..])
            <= 0.5 * SUCCESS_TOLERANCE_RAD
    };
    if followed.is_ok() && ends_on_plan(&out) {
        return Ok((out, retimed));
    }
    // The IK followed the model's tip into another IK branch than the plan's (or could not
    // follow it). Where the plan reconfigures the arm (a joint-space move from one branch to
    // another, such as the receiver's from home to a tip grasp it only reaches leaning over),
    // a tip path does not say how the joints go, and following it from where the arm is keeps
    // the branch it starts in: measured, on the 4 of 51 held-out plans whose receiver works in
    // another branch than home's, every learned pull-out and knot would have ended 3.9-4.6 rad
    // from the plan's joints. So the motion takes the plan's joints from its start up to the
    // first key pose at or after the sample where it left the plan's joints, and the model's
    // tip from there (the model is at that key pose there, and the IK starts on the plan's
    // joints for it, so the two join without a jump).
    let failed_at = match &followed {
        Err(suture_lfd::Error::Retarget { sample, .. }) => *sample,
        Err(_) => {
            return followed
                .map(|_| (out, retimed))
                .map_err(Refused::IkCannotFollow);
        }
        Ok(_) => n,
    };
    let left_at = (0..failed_at.min(n))
        .find(|&k| {
            robot.joint_distance(&out[k * d..(k + 1) * d], &posture[k * d..(k + 1) * d])
                > RECONFIGURATION_GAP_RAD
        })
        .unwrap_or(failed_at);
    let join = pin_samples
        .iter()
        .map(|&(from, _)| from)
        .filter(|&k| k >= left_at && k + 1 < n)
        .min();
    let mut joints = match (join, followed) {
        (Some(join), followed) => {
            let mut through = vec![0.0; n * d];
            through[..(join + 1) * d].copy_from_slice(&posture[..(join + 1) * d]);
            let from_plan = posture[join * d..(join + 1) * d].to_vec();
            let tight = tight.and_then(|(from, to)| {
                (to >= join).then(|| (from.saturating_sub(join), to - join))
            });
            if let Some(k) = keepout.as_deref_mut() {
                k.from = join;
            }
            match (Retarget {
                tight,
                ..Retarget::default()
            })
            .run_keeping_out(
                robot,
                &mut ws,
                &poses[join..],
                &t.t_s[join..],
                &from_plan,
                &posture[join * d..],
                &mut through[join * d..],
                keepout.map(|k| k as &mut dyn Keepout),
            ) {
                Ok(_) => {
                    tracing::info!(
                        target: "suture::supervisor",
                        primitive = kind.as_str(),
                        arm = arm.as_str(),
                        until_percent = 100.0 * t.t_s[join] / t.duration_s().max(1e-9),
                        "learned motion takes the plan's joints through a reconfiguration"
                    );
                    through
                }
                // The first failure is the one to report.
                Err(_) => followed.map(|_| out).map_err(Refused::IkCannotFollow)?,
            }
        }
        (None, followed) => followed.map(|_| out).map_err(Refused::IkCannotFollow)?,
    };
    // After its last key pose a motion only has to end where the plan does (the next motion
    // starts there), and the plan gets there in joint space (the knot's homing): a tip path
    // followed from elsewhere ends elsewhere (measured: 24 of 243 learned driver's knots would
    // have ended 0.03-1.25 rad from home). There the joints are drawn onto the plan's end
    // along a minimum-jerk ramp from the last key pose on; the checks then see the result.
    if let Some(&(_, last)) = pin_samples.iter().max_by_key(|&&(_, to)| to)
        && !ends_on_plan(&joints)
    {
        end_on(&mut joints, &t.t_s, d, last, &posture[(n - 1) * d..]);
    }
    Ok((joints, retimed))
}

/// Draws the rows of `joints` (`T x d`, at times `t_s`) after sample `from` onto `q_end` at the
/// last: the last row's offset to `q_end` added along the minimum-jerk ramp over the time from
/// `from` to the end, so rows up to `from` stay and the last is `q_end`. Nothing when `from` is
/// the last sample or the lengths disagree.
fn end_on(joints: &mut [f64], t_s: &[f64], d: usize, from: usize, q_end: &[f64]) {
    let n = t_s.len();
    if d == 0 || q_end.len() != d || joints.len() != n * d || from + 1 >= n {
        return;
    }
    let offset: Vec<f64> = q_end
        .iter()
        .zip(&joints[(n - 1) * d..])
        .map(|(p, q)| p - q)
        .collect();
    let (t0, t1) = (t_s[from], t_s[n - 1]);
    for k in from + 1..n {
        let m = suture_lfd::retarget::ramp((t_s[k] - t0) / (t1 - t0).max(1e-9));
        for (q, o) in joints[k * d..(k + 1) * d].iter_mut().zip(&offset) {
            *q += o * m;
        }
    }
}

/// Joint distance (rad) from the plan's joints at which a retargeted motion counts as having
/// left the plan's IK branch (the posture term keeps a motion in the plan's branch within a
/// few tenths of a radian; another branch is radians away).
const RECONFIGURATION_GAP_RAD: f64 = 0.5;

/// Adds learned trajectories to a validated reference where the registry has a model, keeping
/// each only if the result still validates and, rolled out through the blend, passes every key
/// pose of its arm within tolerance. A model whose condition lies outside its training range is
/// not run (the plan is).
///
/// The steps: each arm's [`candidate`] (condition, range, generation, retargeting, ends), the
/// blend law, the slow-down ([`time_scale`]) that keeps the learned paths and their blends
/// inside the velocity limits, then per arm [`choose`] (the checks of the rolled-out blend, with a
/// second form of the motion when the first fails).
#[allow(clippy::too_many_arguments)]
pub fn prepare(
    mut t: Trajectory,
    activity: Activity,
    plan: &Plan,
    registry: &Registry,
    robot: &suture_kinematics::Robot,
    start: &ArmsState,
    blending: Blending,
    keys: &[KeyPose],
) -> Prepared {
    let mut sources = [Source::Geometric; ARMS];
    let mut refused_models = Vec::new();
    let mut outside_training_range = Vec::new();
    let mut mean_w = [None; ARMS];
    let mut time_scale = 1.0;
    if let Activity::Primitive { kind, stitch } = activity
        && blending.mode != LfdMode::Off
    {
        let at = Setting {
            kind,
            stitch,
            plan,
            robot,
            start,
            keys,
        };
        let modelled = Arm::ALL
            .iter()
            .any(|arm| registry.get(kind.as_str(), arm.as_str()).is_ok());
        if modelled {
            t = t.densified(LEARNED_SAMPLE_S);
        }
        let duration = t.duration_s().max(1e-9);
        let times: Vec<f64> = t
            .t_s
            .iter()
            .map(|x| (x / duration).clamp(0.0, 1.0))
            .collect();
        // The cell's clearance, as the control loop checks every target (a learned insert that
        // met every key pose brushed the pad and was stopped mid-motion, measured): kept by the
        // task-space retarget, checked on the rolled-out blend.
        let mut clearance = modelled.then(|| clearance_for(plan)).flatten();
        let mut candidates: [Option<Candidate>; ARMS] = [None, None];
        for (a, arm) in Arm::ALL.iter().enumerate() {
            let Ok(model) = registry.get(kind.as_str(), arm.as_str()) else {
                continue;
            };
            // The arms are prepared in order: the second keeps clear of the first's learned
            // motion as well as of its plan.
            let other = candidates[1 - a].as_ref().map(|c| c.raw.as_slice());
            match candidate(
                model.as_ref(),
                a,
                &t,
                &times,
                at,
                clearance.as_deref_mut(),
                other,
            ) {
                Ok(c) => candidates[a] = Some(c),
                Err(NotRun::Refused(why)) => refused_models.push(why),
                Err(NotRun::OutsideTrainingRange(why)) => outside_training_range.push(why),
            }
        }
        t.blend_k = blending.k;
        t.law = match blending.mode {
            LfdMode::Alone => BlendLaw::Alone,
            _ => BlendLaw::Keys {
                scale_rad: KEY_SCALE_RAD,
            },
        };
        // In the tissue the reference moves at the model's pace (see `Retimed`).
        for (a, c) in candidates.iter().enumerate() {
            if let Some(r) = c.as_ref().and_then(|c| c.retimed.as_ref()) {
                r.apply(&mut t, a, true);
            }
        }
        time_scale = self::time_scale(&mut t, &candidates, robot, start);
        for (a, c) in candidates.into_iter().enumerate() {
            let Some(c) = c else { continue };
            match choose(&mut t, a, c, at, clearance.as_deref_mut()) {
                Ok(w) => {
                    sources[a] = Source::Model;
                    mean_w[a] = Some(w);
                }
                Err(why) => refused_models.push(why),
            }
        }
    }
    if !refused_models.is_empty() || !outside_training_range.is_empty() {
        // Logged under the supervisor's target as before the split: `RUST_LOG` filters and
        // `scripts/sim-eval.py` read this line.
        tracing::warn!(
            target: "suture::supervisor",
            ?refused_models,
            ?outside_training_range,
            "learned models not used; the geometric motion is"
        );
    }
    Prepared {
        trajectory: Box::new(t),
        sources,
        refused_models,
        time_scale,
        mean_w,
        outside_training_range,
    }
}

/// Arm `a`'s learned motion over the reference `t` (on the normalised `times`), before any
/// check: the model's condition, refused outside its training range, generated, retargeted
/// when the model is in task space, and a copy with its ends on the arm and the plan.
fn candidate(
    model: &dyn TrajectoryModel,
    a: usize,
    t: &Trajectory,
    times: &[f64],
    at: Setting<'_>,
    clearance: Option<&mut CellClearance>,
    other: Option<&[f64]>,
) -> Result<Candidate, NotRun> {
    let arm = Arm::ALL[a];
    let m = model.manifest();
    let name = format!("{}/{}", at.kind.as_str(), arm.as_str());
    let task_space = m.space == suture_lfd::Space::Task;
    if !task_space && m.dof != t.dof {
        return Err(NotRun::Refused(format!(
            "{name}: the model has {} joints, the robot {}",
            m.dof, t.dof
        )));
    }
    let c = condition_for(model, at.plan, at.stitch, &at.start.q[a]);
    if let Some(range) = &m.training_range {
        let outside = range.outside(&c);
        if !outside.is_empty() {
            let fields: Vec<String> = outside
                .iter()
                .map(|(i, v, lo, hi)| {
                    let field = m.condition.get(*i).map_or("?", |f| f.name.as_str());
                    format!("{field} = {v:.4} outside [{lo:.4}, {hi:.4}]")
                })
                .collect();
            return Err(NotRun::OutsideTrainingRange(format!(
                "{name}: {}",
                fields.join(", ")
            )));
        }
    }
    let n = t.len();
    let mut ws = model.workspace();
    let mut q = vec![0.0; n * m.dof];
    model
        .generate_into(&c, times, &mut ws, &mut q, None)
        .map_err(|e| NotRun::Refused(format!("{name}: {e}")))?;
    let mut retimed = None;
    if task_space {
        // The model said where the tip goes in its frame; the arm's IK says how.
        let frame = m
            .frame
            .as_deref()
            .and_then(suture_planner::TaskFrame::parse)
            .ok_or_else(|| Refused::UnknownFrame {
                frame: m.frame.clone(),
            })
            .map_err(|e| NotRun::Refused(format!("{name}: {e}")))?;
        let mut keepout = clearance.map(|clearance| CellKeepout {
            clearance,
            contact: t.contact,
            arm,
            d: t.dof,
            others: [Some(t.q[1 - a].as_slice()), other],
            from: 0,
        });
        let (joints, r) = retarget_task(
            &q,
            frame,
            times,
            t,
            a,
            arm,
            at.plan,
            at.stitch,
            at.robot,
            &at.start.q[a],
            at.keys,
            at.kind,
            keepout.as_mut(),
        )
        .map_err(|e| NotRun::Refused(format!("{name}: {e}")))?;
        q = joints;
        retimed = r;
    }
    let mut aligned = q.clone();
    align_ends(
        &mut aligned,
        times,
        &at.start.q[a],
        t.q_at(a, n.saturating_sub(1)),
    );
    Ok(Candidate {
        name,
        aligned,
        raw: q,
        retimed,
        task_space,
    })
}

/// The slow-down of the motion, applied to `t`: a learned path (or the blend of it with the
/// plan, which moves between the two as w changes and adds speed neither has) faster than the
/// velocity limits on the reference's clock is run slower, never clamped (the checks roll the
/// blend out again on the stretched clock). Blended, the whole motion is slowed uniformly by
/// its worst segment's need (so the blend's path stays as it was rolled out); alone (`--lfd
/// alone`, w = 1) each segment is stretched by what it needs ([`local_time_factors`]: the
/// margin included, fading in and out at [`TIME_SCALE_RATE_PER_S`], so the speed changes
/// smoothly). Either way at most [`MAX_LOCAL_TIME_SCALE`] anywhere and [`MAX_TIME_SCALE`] for
/// the whole duration. Returns how much
/// longer the motion now takes: 1 when nothing is too fast, or too fast for those limits (then
/// the checks refuse it). A uniform slow-down by the worst segment's need (as before) slowed
/// every motion whose start was fast by the same factor to its end, and refused those that
/// needed more than 2x at one place: the retiming onto the plan's key moments compresses a
/// model's own timing up to 3x ([`suture_lfd::retarget::MAX_RETIME_RATE`]), measured on the
/// receiver's pull-outs of a held-out plan, 2.0x needed over their first 0.1 s.
fn time_scale(
    t: &mut Trajectory,
    candidates: &[Option<Candidate>; ARMS],
    robot: &suture_kinematics::Robot,
    start: &ArmsState,
) -> f64 {
    let n = t.len();
    if n < 2 {
        return 1.0;
    }
    let mut need = vec![0.0f64; n - 1];
    let worst = |need: &mut [f64], ratios: Vec<f64>, share: f64| {
        for (x, r) in need.iter_mut().zip(ratios) {
            *x = x.max(r / share);
        }
    };
    for (a, c) in candidates.iter().enumerate() {
        let Some(c) = c else { continue };
        worst(&mut need, t.segment_speed_ratios(&c.aligned, robot), 1.0);
        t.lfd[a] = Some(c.aligned.clone());
        if let Some((path, _)) = t.predicted_blend(a, &start.q[a]) {
            worst(
                &mut need,
                t.segment_speed_ratios(&path, robot),
                BLEND_SPEED_SHARE,
            );
        }
        t.lfd[a] = None;
    }
    if need.iter().all(|r| *r <= 1.0) {
        return 1.0;
    }
    // With the blend the whole motion is slowed by its worst segment's need: w is rate-limited
    // on the trajectory's clock, and only a uniform stretch keeps the blend's rolled-out path
    // (stretched locally, 161-197 blended motions per method of seed 4242's plans were then
    // refused as too fast, against none uniformly). Alone (w = 1) only the path counts.
    let factors = if t.law == BlendLaw::Alone {
        local_time_factors(&t.t_s, &need)
    } else {
        let worst = need.iter().copied().fold(0.0, f64::max) * TIME_SCALE_SLACK;
        vec![worst.max(1.0); need.len()]
    };
    let before = t.duration_s() - t.t_s[0];
    let after: f64 = t
        .t_s
        .windows(2)
        .zip(&factors)
        .map(|(w, f)| (w[1] - w[0]) * f)
        .sum();
    let peak = factors.iter().copied().fold(1.0, f64::max);
    // Stretched only when both limits hold (`&&` stops at the first that does not).
    if !(peak <= MAX_LOCAL_TIME_SCALE
        && after <= MAX_TIME_SCALE * before
        && t.stretch_segments(&factors))
    {
        return 1.0;
    }
    after / before.max(1e-12)
}

/// The most one part of a learned motion is slowed down ([`time_scale`]): as much as retiming
/// onto the plan's key moments may compress the model's own timing
/// ([`suture_lfd::retarget::MAX_RETIME_RATE`]).
pub const MAX_LOCAL_TIME_SCALE: f64 = suture_lfd::retarget::MAX_RETIME_RATE;

/// How fast the slow-down may change along the motion (factor per second of the reference's
/// clock): a factor of 2 fades to 1 over 0.5 s on either side of where it is needed, so the
/// joints' speed changes smoothly instead of in a step.
pub const TIME_SCALE_RATE_PER_S: f64 = 2.0;

/// Per segment of the clock `t_s`, the stretch [`time_scale`] applies alone: at least 1, at
/// least the segment's own need (`need[k]`, its speed over the limit, 1 = at it) times
/// [`TIME_SCALE_SLACK`], and at least any other segment's factor less
/// [`TIME_SCALE_RATE_PER_S`] per second between them: a tent around each peak, built by a
/// forward and a backward pass. Infinite needs stay infinite.
fn local_time_factors(t_s: &[f64], need: &[f64]) -> Vec<f64> {
    let mut f: Vec<f64> = need
        .iter()
        .map(|r| (r * TIME_SCALE_SLACK).max(1.0))
        .collect();
    let mid = |k: usize| 0.5 * (t_s[k] + t_s[k + 1]);
    for k in 1..f.len() {
        let fall = TIME_SCALE_RATE_PER_S * (mid(k) - mid(k - 1));
        f[k] = f[k].max(f[k - 1] - fall);
    }
    for k in (0..f.len().saturating_sub(1)).rev() {
        let fall = TIME_SCALE_RATE_PER_S * (mid(k + 1) - mid(k));
        f[k] = f[k].max(f[k + 1] - fall);
    }
    f
}

/// Puts arm `a`'s learned motion into `t` if it passes [`run_checks`]: its mean `w`, or the
/// first failure as `primitive/arm: reason` (the motion taken out again, the plan's rows put
/// back in the tissue).
fn choose(
    t: &mut Trajectory,
    a: usize,
    c: Candidate,
    at: Setting<'_>,
    mut clearance: Option<&mut CellClearance>,
) -> Result<f64, String> {
    let Candidate {
        name,
        aligned,
        raw,
        retimed,
        task_space,
    } = c;
    // Aligned first, and when that fails a check (moving the ends onto the arm and the plan
    // can make a model far from both too fast), the model's own output as it came. A
    // task-space model's retargeted joints already start on the arm and end on the plan's pose:
    // they are tried as they came first (moving their end joints onto the plan's shifts every
    // pose in between, the tissue's too: measured, an insert entered 2.38 mm off). The first
    // failure's reason is reported.
    let (first, second) = if task_space {
        (raw, aligned)
    } else {
        (aligned, raw)
    };
    let setting = (at.kind, at.keys, at.plan, at.robot, at.start);
    let checked = run_checks(t, a, first, setting, clearance.as_deref_mut())
        .or_else(|first| run_checks(t, a, second, setting, clearance).map_err(|_| first));
    checked.map_err(|e| {
        t.lfd[a] = None;
        if let Some(r) = &retimed {
            r.apply(t, a, false);
        }
        format!("{name}: {e}")
    })
}

/// A segment's condition JSON: [`condition_values`] of the stitch (the names the server fills
/// in for a model at run time) and, for a primitive, its task frame in the world
/// ([`frame_values`], what task-space training data is expressed in).
pub fn condition_json(plan: &Plan, stitch: usize, kind: Option<PrimitiveKind>) -> String {
    let frame = kind.map_or_else(Vec::new, |k| frame_values(plan, stitch, k));
    let map: BTreeMap<String, serde_json::Value> = condition_values(plan, stitch)
        .into_iter()
        .chain(frame)
        .map(|(k, v)| (k.to_owned(), serde_json::json!(v)))
        .collect();
    // A map of strings to numbers always serialises; "{}" is a defensive default.
    serde_json::to_string(&map).unwrap_or_else(|_| "{}".to_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The refusal texts `scripts/sim-eval.py` counts (its `REASONS`) and the rest, word for
    /// word as before they were typed (reference: the format strings they replaced).
    #[test]
    fn refusal_reasons_read_as_sim_eval_counts_them() {
        let ik = suture_lfd::Error::Manifest("x".to_owned());
        for (refused, text) in [
            (
                Refused::TooFast { share: 0.953 },
                "the blend would move at 95 % of the velocity limits (at most 90 %)",
            ),
            (
                Refused::OffTheGrasp {
                    what: "grasp",
                    off_m: 0.00061,
                    off_rad: 0.01,
                },
                "would take the needle 0.6 mm / 0.6 deg off its grasp pose (tolerance 0.5 mm / 1 deg: the needle stays where the jaw takes it)",
            ),
            (
                Refused::MissesKeyPose {
                    what: "insertion",
                    off_m: 0.0021,
                    off_rad: 0.1,
                },
                "would miss its insertion pose by 2.1 mm / 5.7 deg (tolerance 1.5 mm / 3 deg)",
            ),
            (
                Refused::LeavesPath {
                    off_m: 0.0006,
                    off_rad: 0.02,
                    at_percent: 73.4,
                    tolerance_m: PATH_TOLERANCE_M,
                    tolerance_rad: PATH_TOLERANCE_RAD,
                },
                "would leave the planned path by 0.6 mm / 1.1 deg at 73 % of the motion (tolerance 0.5 mm / 1 deg)",
            ),
            (
                Refused::TooFewTurns {
                    got: 1.0,
                    want: 2.0,
                },
                "would wind the thread 1.00 turns about the post, the plan 2.00 (at most 0.1 fewer)",
            ),
            (
                Refused::EndsOffPlan { gap_rad: 0.04 },
                "would end 0.040 rad from the plan's end (at most 0.025)",
            ),
            (
                Refused::BreaksClearance {
                    at_percent: 12.0,
                    bodies: "a and b".to_owned(),
                },
                "would break the clearance at 12 % of the motion: a and b",
            ),
            (
                Refused::UnknownFrame {
                    frame: Some("x".to_owned()),
                },
                "unknown task frame Some(\"x\")",
            ),
            (
                Refused::IkCannotFollow(ik),
                "the IK cannot follow the learned tip path: invalid manifest: x",
            ),
        ] {
            assert_eq!(refused.to_string(), text);
        }
    }

    /// `align_ends` puts the first sample on the arm and the last on the plan's end, leaves the
    /// middle 40 % as the model made it, and moves smoothly in between (no sample jumps more
    /// than the offsets allow).
    #[test]
    fn learned_trajectories_are_aligned_at_both_ends_only() {
        let times: Vec<f64> = (0..=100).map(|k| f64::from(k) / 100.0).collect();
        let model: Vec<f64> = times.iter().flat_map(|s| [s.sin(), 2.0 * s]).collect();
        let mut q = model.clone();
        let (q0, q_end) = ([0.3, -0.2], [1.5, 1.0]);
        align_ends(&mut q, &times, &q0, &q_end);
        assert_eq!(&q[..2], &q0);
        assert!((q[200] - q_end[0]).abs() < 1e-12 && (q[201] - q_end[1]).abs() < 1e-12);
        for (k, s) in times.iter().enumerate() {
            let (a, b) = (&q[2 * k..2 * k + 2], &model[2 * k..2 * k + 2]);
            if (*s >= ALIGN_FRACTION) && (*s <= 1.0 - ALIGN_FRACTION) {
                assert_eq!(a, b, "s = {s}");
            }
            if k > 0 {
                // The offsets are 0.3 / 0.2 and 0.66 / 1.0; min-jerk peaks at 1.875x the mean
                // slope over 30 % of the span: a step stays below the model's plus that.
                for j in 0..2 {
                    let step = (a[j] - q[2 * (k - 1) + j]).abs();
                    let model_step = (b[j] - model[2 * (k - 1) + j]).abs();
                    assert!(step <= model_step + 1.875 * 1.0 / 30.0 + 1e-9, "s = {s}");
                }
            }
        }
    }

    /// The nearest point of a planned path: on its segments (not only at its samples), from the
    /// last match on (a path that backs up is far from it), and an unknown pose is infinitely far.
    /// Reference: the distance from a point to the x axis, by hand.
    #[test]
    fn a_tip_on_the_planned_path_at_another_speed_is_on_it() {
        let planned: Vec<nalgebra::Isometry3<f64>> = (0..=10)
            .map(|i| nalgebra::Isometry3::translation(0.001 * f64::from(i), 0.0, 0.0))
            .collect();
        let at = |x: f64, y: f64| nalgebra::Isometry3::translation(x, y, 0.0);
        let (j, (lin, ang)) =
            nearest_on_path(Some(&at(0.0045, 0.0003)), &planned, 0, f64::INFINITY).unwrap();
        assert!(j == 4 || j == 5, "{j}");
        assert!((lin - 0.0003).abs() < 1e-12 && ang.abs() < 1e-12, "{lin}");
        let (j, (lin, _)) =
            nearest_on_path(Some(&at(0.002, 0.0)), &planned, 7, f64::INFINITY).unwrap();
        assert_eq!(j, 7);
        assert!((lin - 0.005).abs() < 1e-9, "backing up is far: {lin}");
        let (_, (lin, _)) = nearest_on_path(None, &planned, 0, f64::INFINITY).unwrap();
        assert!(lin.is_infinite());
        assert!(nearest_on_path(Some(&at(0.0, 0.0)), &[], 0, f64::INFINITY).is_none());
        // Only as far along as `reach`: 3.5 mm from the start ends at the sample at 3 mm, and
        // the point 9 mm along is 5 mm from the segment after it.
        let (j, (lin, _)) = nearest_on_path(Some(&at(0.009, 0.0)), &planned, 0, 0.0035).unwrap();
        assert_eq!(j, 3);
        assert!((lin - 0.005).abs() < 1e-9, "{lin}");
    }

    /// The local slow-down's factors: the need times the margin where it is needed, falling off
    /// linearly at the rate on both sides, 1 far from it; infinite stays infinite. Reference:
    /// the tent by hand.
    #[test]
    fn the_slow_down_fades_in_and_out_around_where_it_is_needed() {
        let t_s: Vec<f64> = (0..=200).map(|k| 0.01 * f64::from(k)).collect();
        let mut need = vec![0.5; 200];
        need[100] = 2.0;
        let f = local_time_factors(&t_s, &need);
        let peak = 2.0 * TIME_SCALE_SLACK;
        for (k, x) in f.iter().enumerate() {
            let away = 0.01 * (k as f64 - 100.0).abs();
            let want = (peak - TIME_SCALE_RATE_PER_S * away).max(1.0);
            assert!((x - want).abs() < 1e-9, "segment {k}: {x} vs {want}");
        }
        need[3] = f64::INFINITY;
        assert!(
            local_time_factors(&t_s, &need)
                .iter()
                .all(|x| x.is_infinite())
        );
    }

    /// A learned insert too fast over its first 0.15 s only is slowed down there when it runs
    /// alone: afterwards no segment is over the limits, and the motion takes a fraction of the
    /// time the uniform slow-down by the worst segment would add. Blended, it is that uniform
    /// slow-down, exactly `stretch`. Reference: the velocity limits, by `speed_ratio` on the
    /// new clock; the uniform stretch's duration and blend rate.
    #[test]
    fn a_motion_too_fast_at_its_start_is_slowed_down_there_only() {
        let (plan, t, _) = planned(PrimitiveKind::Insert);
        let mut t = t.densified(LEARNED_SAMPLE_S);
        let robot = suture_kinematics::Robot::builtin(&plan.cell.robot).unwrap();
        let d = t.dof;
        let n = t.len();
        // The plan's rows with joint 0 swung 0.15 rad out and back over the first 0.15 s.
        let mut fast: Vec<f64> = (0..n).flat_map(|k| t.q_at(0, k).to_vec()).collect();
        for k in 0..n {
            let u = t.t_s[k] / 0.15;
            if u < 1.0 {
                fast[k * d] += 0.15 * (std::f64::consts::PI * u).sin().powi(2);
            }
        }
        let before = t.speed_ratio(&fast, &robot);
        assert!(before > 1.2 && before < 2.0, "{before}");
        let duration = t.duration_s();
        let start = ArmsState {
            q: [t.q_at(0, 0).to_vec(), t.q_at(1, 0).to_vec()],
            jaw: [0.0; 2],
        };
        let c = || Candidate {
            name: "insert/primary".to_owned(),
            aligned: fast.clone(),
            raw: fast.clone(),
            retimed: None,
            task_space: true,
        };
        let mut blended = t.clone();
        t.law = BlendLaw::Alone;
        let scale = time_scale(&mut t, &[Some(c()), None], &robot, &start);
        let after = t.speed_ratio(&fast, &robot);
        assert!(after <= 1.0, "still {after} of the limits");
        assert!((scale - t.duration_s() / duration).abs() < 1e-9);
        // Alone, the blend is the learned path, held to the blend's share of the limits.
        let uniform = before / BLEND_SPEED_SHARE * TIME_SCALE_SLACK;
        assert!(
            scale > 1.0 && scale - 1.0 < 0.2 * (uniform - 1.0),
            "{scale} against {uniform}"
        );
        // Blended, the whole motion by the worst segment's need, as `stretch` does it.
        blended.law = BlendLaw::Keys {
            scale_rad: KEY_SCALE_RAD,
        };
        let duration = blended.duration_s();
        let mut whole = blended.clone();
        let scale = time_scale(&mut blended, &[Some(c()), None], &robot, &start);
        assert!(scale > 1.0 && scale <= uniform, "{scale} against {uniform}");
        whole.stretch(scale);
        for (x, y) in blended.t_s.iter().zip(&whole.t_s) {
            assert!((x - y).abs() < 1e-9 * duration, "{x} vs {y}");
        }
        assert!((blended.w_rate_per_s - whole.w_rate_per_s).abs() < 1e-12);
    }

    /// Two turns of one circle (the knot's loops) and a lift after them: a motion that goes
    /// round twice at its own pace is on the path, though its samples fall between the plan's
    /// and the plan's second turn's samples between its first's; one that goes round once and
    /// lifts is not, nor one that leaves the circle. Searched to the path's end (unbounded
    /// reach, as before), the first was refused at its second turn. Reference: the geometry
    /// by hand (every pose of the first motion lies on the circle or the lift line).
    #[test]
    fn a_motion_round_the_loops_twice_is_on_them_turn_by_turn() {
        use std::f64::consts::TAU;
        let r = 0.005;
        let on = |theta: f64, z: f64| {
            nalgebra::Isometry3::translation(r * theta.cos(), r * theta.sin(), z)
        };
        // The plan: 36.5 samples per turn, 2 turns, then 20 mm up in 20 samples.
        let mut planned: Vec<_> = (0..=73)
            .map(|i| on(TAU * f64::from(i) / 36.5, 0.0))
            .collect();
        planned.extend((1..=20).map(|i| on(2.0 * TAU, 0.001 * f64::from(i))));
        // The motion: 45 samples per turn, `turns` turns, then the lift in 15 samples.
        let motion = |turns: u32, radius: f64| -> Vec<Option<nalgebra::Isometry3<f64>>> {
            let n = 45 * turns;
            let end = TAU * f64::from(turns);
            let round = (0..=n).map(|k| {
                let th = TAU * f64::from(k) / 45.0;
                nalgebra::Isometry3::translation(radius * th.cos(), radius * th.sin(), 0.0)
            });
            let lift = (1..=15).map(|k| {
                nalgebra::Isometry3::translation(
                    radius * end.cos(),
                    radius * end.sin(),
                    0.02 * f64::from(k) / 15.0,
                )
            });
            round.chain(lift).map(Some).collect()
        };
        let (lin, ang) = (KEY_POSE_TOLERANCE_M, KEY_POSE_TOLERANCE_RAD);
        assert_eq!(first_off_path(&motion(2, r), &planned, lin, ang), None);
        // Once round, then up: off where the lift leaves the second turn's start behind.
        let (i, (off, _)) = first_off_path(&motion(1, r), &planned, lin, ang).unwrap();
        assert!(i > 45 && off > lin, "{i}: {off}");
        // On a circle 2 mm wider: off from the first sample after the start.
        let (i, (off, _)) = first_off_path(&motion(2, r + 0.002), &planned, lin, ang).unwrap();
        assert!(i <= 1 && (off - 0.002).abs() < 2e-4, "{i}: {off}");
        // The search as it was (to the path's end): the twice-round motion was refused.
        let mut from = 0;
        let mut refused = None;
        for (k, here) in motion(2, r).iter().enumerate() {
            let (j, (off, _)) =
                nearest_on_path(here.as_ref(), &planned, from, f64::INFINITY).unwrap();
            if off > lin {
                refused = Some(k);
                break;
            }
            from = j;
        }
        assert!(refused.is_some_and(|k| k > 45), "{refused:?}");
    }

    /// The default plan's first insert and pull-out as Go plans them (home, approach, grasp,
    /// then those), with their key poses.
    fn planned(kind: PrimitiveKind) -> (Plan, Trajectory, Vec<KeyPose>) {
        use suture_planner::{MotionPlanner, MotionSettings};
        let plan = Plan::default_plan();
        let mut mp = MotionPlanner::new(&plan, MotionSettings::default()).unwrap();
        let mut state = mp.home_state();
        for k in PrimitiveKind::ALL {
            let m = mp.plan(k, 0, &state).unwrap();
            if k == kind {
                return (plan, Trajectory::from_motion_plan(&m), key_poses(&m));
            }
            state = suture_planner::MotionPlanner::end_state(&m);
        }
        unreachable!("{kind:?} is a primitive")
    }

    /// The insert's needle is on its path from above the insertion point to its end pose, the
    /// pull-out's from the tip grasp to the pulled-out pose, on the arm that holds it (the
    /// samples where the plan's FK is at those key poses, an independent check); other motions
    /// and the other arm have no such span.
    #[test]
    fn the_needle_is_in_the_tissue_between_its_entry_and_exit_key_poses() {
        for (kind, arm, from, to) in [
            (PrimitiveKind::Insert, 0, "above_insertion", "insert_end"),
            (PrimitiveKind::PullOut, 1, "tip_grasp", "pulled_out"),
            (PrimitiveKind::Knot, 0, "above_loops", "loops_done"),
        ] {
            let (plan, t, keys) = planned(kind);
            let span = fixed_path(&t, kind, arm, &keys).unwrap();
            let robot = suture_kinematics::Robot::builtin(&plan.cell.robot).unwrap();
            let mut ws = robot.workspace();
            let world = plan.cell.base(Arm::ALL[arm]).to_isometry();
            for (k, what) in [(*span.start(), from), (*span.end(), to)] {
                let key = keys.iter().find(|x| x.what == what).unwrap();
                let tip = world
                    * suture_planner::to_isometry(robot.forward(t.q_at(arm, k), &mut ws).unwrap());
                let gap = (tip.translation.vector - key.pose.translation.vector).norm();
                assert!(gap < 1e-6, "{kind:?} sample {k} is {gap} m from {what}");
            }
            assert!(span.end() - span.start() > 10, "{kind:?}: {span:?}");
            assert!(fixed_path(&t, kind, 1 - arm, &keys).is_none());
        }
        let (_, t, keys) = planned(PrimitiveKind::Grasp);
        assert!(fixed_path(&t, PrimitiveKind::Grasp, 0, &keys).is_none());
    }

    /// Plan-99-0008 of `suture demo plans --seed 99` with its stitches 3 and 4 (9 degrees
    /// apart): the receiver takes the first's needle tip in home's IK branch, the second's
    /// leaning over (`j1` 1 rad and more from the first's). Returns the plan, and `kind`'s
    /// motion of the second stitch as Go plans it (after every primitive of the first), its
    /// key poses, and a model's output for `arm`: what a model that learned the first stitch's
    /// motion says, its tip path in its task frame at the second's normalised times (linear
    /// between the first's samples), with those times.
    fn neighbours(
        kind: PrimitiveKind,
        arm: Arm,
    ) -> (Plan, Trajectory, Vec<KeyPose>, Vec<f64>, Vec<f64>) {
        use suture_planner::{MotionPlanner, MotionSettings, TaskFrame};
        let mut plan = Plan::default_plan();
        plan.needle.stand.position_m = [0.07949880985291834, -0.05703115317559205, 0.15];
        plan.needle.stand.rpy_rad = [
            std::f64::consts::FRAC_PI_2,
            -0.9419214012998451,
            1.5242844665183757,
        ];
        plan.insert_on_left = false;
        plan.bite_cm = 0.6136033125890267;
        plan.incision.start_cm = [5.379503541540438, 1.2493416051074149];
        plan.incision.end_cm = [2.062808034625042, 4.029534353914413];
        plan.stitches.truncate(2);
        plan.stitches[0].insertion_cm = [3.8639070778682747, 3.4678152486180136];
        plan.stitches[0].exit_cm = [3.1400217194608913, 2.254256282489742];
        plan.stitches[1].insertion_cm = [3.3687878405570224, 3.706352605094473];
        plan.stitches[1].exit_cm = [2.400059787797604, 2.984417383507205];
        let a = arm.index();
        let mut mp = MotionPlanner::new(&plan, MotionSettings::default()).unwrap();
        let mut state = mp.home_state();
        let mut motions = Vec::new();
        let mut grasps = Vec::new();
        for stitch in 0..2 {
            for k in PrimitiveKind::ALL {
                let m = mp.plan(k, stitch, &state).unwrap();
                state = MotionPlanner::end_state(&m);
                if k == PrimitiveKind::PullOut {
                    let keys = key_poses(&m);
                    grasps.push(keys.into_iter().find(|k| k.what == "tip_grasp").unwrap().q);
                }
                if k == kind {
                    motions.push(m);
                }
            }
        }
        let branches = suture_lfd::blend::joint_distance(&grasps[0], &grasps[1]);
        assert!(
            branches > 1.0,
            "the stitches' tip grasps are {branches} rad apart"
        );
        let robot = suture_kinematics::Robot::builtin(&plan.cell.robot).unwrap();
        let mut ws = robot.workspace();
        let seen = Trajectory::from_motion_plan(&motions[0]).densified(LEARNED_SAMPLE_S);
        let t = Trajectory::from_motion_plan(&motions[1]).densified(LEARNED_SAMPLE_S);
        let seen_frame = TaskFrame::of(kind)
            .base_from_frame(&plan, 0, arm)
            .unwrap()
            .inverse();
        let seen_features: Vec<[f64; 9]> = (0..seen.len())
            .map(|k| {
                let tip =
                    suture_planner::to_isometry(robot.forward(seen.q_at(a, k), &mut ws).unwrap());
                suture_lfd::task::pose_to_features(&suture_planner::to_transform(
                    &(seen_frame * tip),
                ))
            })
            .collect();
        let seen_times: Vec<f64> = seen.t_s.iter().map(|x| x / seen.duration_s()).collect();
        let times: Vec<f64> = t.t_s.iter().map(|x| x / t.duration_s()).collect();
        let features: Vec<f64> = times
            .iter()
            .flat_map(|&u| {
                let j = seen_times
                    .partition_point(|&s| s <= u)
                    .clamp(1, seen.len() - 1);
                let (s0, s1) = (seen_times[j - 1], seen_times[j]);
                let w = ((u - s0) / (s1 - s0).max(1e-12)).clamp(0.0, 1.0);
                let (f0, f1) = (seen_features[j - 1], seen_features[j]);
                (0..9).map(move |i| f0[i] + (f1[i] - f0[i]) * w)
            })
            .collect();
        let keys = key_poses(&motions[1]);
        (plan, t, keys, features, times)
    }

    /// `kind`'s learned motion of `arm` from [`neighbours`], retargeted: inside the limits, at
    /// every key pose of the arm, on the needle's arc where the task fixes the path, and
    /// ending on the plan's joints (all checked by the FK of the result against the plan's).
    fn retargeted_from_neighbour_ends_on_the_plan(kind: PrimitiveKind, arm: Arm) {
        let (plan, t, keys, features, times) = neighbours(kind, arm);
        let a = arm.index();
        let robot = suture_kinematics::Robot::builtin(&plan.cell.robot).unwrap();
        let mut ws = robot.workspace();
        let mut tip = |q: &[f64]| suture_planner::to_isometry(robot.forward(q, &mut ws).unwrap());
        let n = t.len();
        let frame = suture_planner::TaskFrame::of(kind);
        let (out, _) = retarget_task(
            &features,
            frame,
            &times,
            &t,
            a,
            arm,
            &plan,
            1,
            &robot,
            t.q_at(a, 0),
            &keys,
            kind,
            None,
        )
        .unwrap();
        let d = t.dof;
        let row = |k: usize| &out[k * d..(k + 1) * d];
        let gap = suture_lfd::blend::joint_distance(row(n - 1), t.q_at(a, n - 1));
        assert!(
            gap <= 0.5 * SUCCESS_TOLERANCE_RAD,
            "ends {gap} rad off the plan"
        );
        for k in 0..n {
            robot.check_limits(row(k)).unwrap();
        }
        for key in keys.iter().filter(|k| k.arm == a) {
            let at = moment(&t, a, &key.q);
            let world = plan.cell.base(arm).to_isometry() * tip(row(at));
            let off = (world.translation.vector - key.pose.translation.vector).norm();
            assert!(off < 5e-4, "{} is {off} m off", key.what);
        }
        if let Some(span) = fixed_path(&t, kind, a, &keys) {
            let arc: Vec<_> = span.clone().map(|k| tip(t.q_at(a, k))).collect();
            for k in span {
                let (_, (off, _)) =
                    nearest_on_path(Some(&tip(row(k))), &arc, 0, f64::INFINITY).unwrap();
                assert!(off < 5e-4, "sample {k} is {off} m off the fixed path");
            }
        }
    }

    /// The receiver's pull-out of [`neighbours`]: followed by the tip IK from home the
    /// first stitch's path ends 4 rad from the plan's joints (in home's branch); it takes the
    /// plan's joints through the reconfiguration instead, then the model's tip, and ends on
    /// the plan.
    #[test]
    fn a_learned_pull_out_through_the_plans_reconfiguration_ends_on_the_plan() {
        retargeted_from_neighbour_ends_on_the_plan(PrimitiveKind::PullOut, Arm::Secondary);
    }

    /// [`end_on`]: the rows up to `from` stay, the last is the plan's end, and the offset
    /// grows along the minimum-jerk ramp, whose fastest rate is 15/8 of the mean (reference:
    /// `d/dx (10x^3 - 15x^4 + 6x^5)` at x = 1/2), so no step outgrows it.
    #[test]
    fn the_end_after_the_last_key_pose_is_drawn_onto_the_plans() {
        let (n, d, from) = (101, 2, 60);
        let t_s: Vec<f64> = (0..n).map(|k| 0.01 * k as f64).collect();
        let original: Vec<f64> = (0..n).flat_map(|k| [0.1 * k as f64, -0.2]).collect();
        let mut joints = original.clone();
        let q_end = [9.5, 0.6];
        end_on(&mut joints, &t_s, d, from, &q_end);
        assert_eq!(joints[..(from + 1) * d], original[..(from + 1) * d]);
        assert!(
            (joints[(n - 1) * d] - 9.5).abs() < 1e-12
                && (joints[(n - 1) * d + 1] - 0.6).abs() < 1e-12
        );
        let offset: [f64; 2] = [9.5 - 10.0, 0.6 + 0.2];
        let span = t_s[n - 1] - t_s[from];
        for k in from + 1..n {
            for i in 0..d {
                let step = (joints[k * d + i] - original[k * d + i])
                    - (joints[(k - 1) * d + i] - original[(k - 1) * d + i]);
                let most = 15.0 / 8.0 * offset[i].abs() / span * (t_s[k] - t_s[k - 1]);
                assert!(
                    step.abs() <= most * (1.0 + 1e-9),
                    "sample {k} joint {i}: {step}"
                );
                assert!(step * offset[i] >= 0.0, "the offset grows one way");
            }
        }
        let mut unchanged = original.clone();
        end_on(&mut unchanged, &t_s, d, n - 1, &q_end);
        assert_eq!(unchanged, original);
    }

    /// The knots of [`neighbours`], both arms: the receiver's starts leaning over and the
    /// plan moves it back to home's branch for the post; the driver's ends with the plan's
    /// joint-space homing.
    #[test]
    fn learned_knots_end_on_the_plan_after_its_reconfigurations() {
        for arm in Arm::ALL {
            retargeted_from_neighbour_ends_on_the_plan(PrimitiveKind::Knot, arm);
        }
    }

    /// The plan's own insert keeps the cell's clearance; the same motion with the primary's
    /// shoulder lowered by 0.8 rad drives it into the pad and table and is refused with the
    /// bodies named.
    #[test]
    fn a_learned_motion_into_the_cell_is_refused_before_it_moves() {
        let (plan, t, _) = planned(PrimitiveKind::Insert);
        let mut c = clearance_for(&plan).unwrap();
        let start = ArmsState {
            q: [t.q_at(0, 0).to_vec(), t.q_at(1, 0).to_vec()],
            jaw: [0.0, 0.0],
        };
        let own: Vec<f64> = (0..t.len()).flat_map(|k| t.q_at(0, k).to_vec()).collect();
        check_clearance(&t, 0, &own, &start, Some(&mut c)).unwrap();
        let mut low = own.clone();
        for q in low.chunks_exact_mut(t.dof) {
            q[1] += 0.8;
        }
        let err = check_clearance(&t, 0, &low, &start, Some(&mut c))
            .unwrap_err()
            .to_string();
        assert!(err.contains("would break the clearance"), "{err}");
        assert!(check_clearance(&t, 0, &low, &start, None).is_ok());
    }

    /// The keep-out reports the smallest margin to its bands over the other arm's rows it is
    /// given (the plan's, the learned one's), with the gradient of that distance: checked
    /// against `CellClearance::check`'s own distances and their central differences, with the
    /// primary's plan tilted toward the receiver as a second "learned" row set.
    #[test]
    fn the_keepout_reports_the_nearest_of_the_other_arms_rows_to_its_bands() {
        use suture_lfd::retarget::Keepout;
        let (plan, t, _) = planned(PrimitiveKind::Insert);
        let d = t.dof;
        let k = t.len() / 2;
        let plan_rows = t.q[0].clone();
        let mut leaning = plan_rows.clone();
        for q in leaning.chunks_exact_mut(d) {
            q[0] -= 0.3;
        }
        let q = t.q_at(1, k).to_vec();
        let mut c = clearance_for(&plan).unwrap();
        let mut reference = clearance_for(&plan).unwrap();
        let policy = ClearancePolicy::default();
        let mut margin_of = |other: &[f64], q: &[f64]| {
            let _ = reference.check(t.contact, other, q);
            let [arms, env] = reference.last_distances_m();
            (
                arms - policy.arms_m - ARMS_KEEPOUT_BAND_M,
                env - policy.environment_m - ENVIRONMENT_KEEPOUT_BAND_M,
            )
        };
        let (plan_arms, _) = margin_of(&plan_rows[k * d..(k + 1) * d], &q);
        let (lean_arms, _) = margin_of(&leaning[k * d..(k + 1) * d], &q);
        assert!(lean_arms < plan_arms, "{lean_arms} vs {plan_arms}");
        let mut keep = CellKeepout {
            clearance: &mut c,
            contact: t.contact,
            arm: Arm::Secondary,
            d,
            others: [Some(&plan_rows), Some(&leaning)],
            from: 0,
        };
        let mut g = vec![0.0; d];
        let m = keep.margin(k, &q, &mut g).unwrap();
        let (_, lean_env) = margin_of(&leaning[k * d..(k + 1) * d], &q);
        let (_, plan_env) = margin_of(&plan_rows[k * d..(k + 1) * d], &q);
        let want = lean_arms.min(plan_arms).min(lean_env).min(plan_env);
        assert!((m - want).abs() < 1e-12, "{m} vs {want}");
        assert!(g.iter().any(|x| x.abs() > 1e-4), "{g:?}");
        // The gradient is that of the nearest: by central differences of the same distance.
        let other = if (m - lean_arms).abs() < 1e-12 || (m - lean_env).abs() < 1e-12 {
            &leaning[k * d..(k + 1) * d]
        } else {
            &plan_rows[k * d..(k + 1) * d]
        };
        let arms_is_nearest = (m - lean_arms).abs() < 1e-12 || (m - plan_arms).abs() < 1e-12;
        for i in 0..d {
            let mut at = |x: f64| {
                let mut y = q.clone();
                y[i] += x;
                let (a, e) = margin_of(other, &y);
                if arms_is_nearest { a } else { e }
            };
            let fd = (at(1e-6) - at(-1e-6)) / 2e-6;
            assert!((fd - g[i]).abs() < 1e-5, "joint {i}: {fd} vs {}", g[i]);
        }
        // The sample index counts from `from` (a run from a later key pose).
        keep.from = 1;
        let m1 = keep.margin(k - 1, &q, &mut g).unwrap();
        assert!((m1 - m).abs() < 1e-12);
    }

    /// Turns about a vertical axis: two loops around it are 2 (clockwise -2), a loop beside it
    /// is 0, whatever the height (reference: the loops as drawn).
    #[test]
    fn turns_about_the_post_count_loops_around_it_only() {
        let post = nalgebra::Point3::new(0.1, 0.2, 0.0);
        let circle = |cx: f64, sense: f64| {
            (0..=400).map(move |k| {
                let a = sense * std::f64::consts::TAU * 2.0 * f64::from(k) / 400.0;
                nalgebra::Point3::new(cx + 0.01 * a.cos(), 0.2 + 0.01 * a.sin(), 0.03 * a.sin())
            })
        };
        assert!((turns_about(circle(0.1, 1.0), &post) - 2.0).abs() < 1e-9);
        assert!((turns_about(circle(0.1, -1.0), &post) + 2.0).abs() < 1e-9);
        assert!(turns_about(circle(0.13, 1.0), &post).abs() < 1e-9);
        assert_eq!(turns_about(std::iter::empty(), &post), 0.0);
    }
}
