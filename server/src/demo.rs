//! `suture demo generate`: synthetic teleoperated demonstrations of every primitive.
//!
//! Each demonstration is one recorded session, as a surgeon at the console would produce it:
//! a plan and, for every stitch, every primitive in task order (approach, grasp, insert,
//! localize tip, pull out, handover, knot). The plan is drawn ([`PlanSpace`]) from the plans a
//! user can make on the plan page and the validator accepts ([`PlanDistribution`]: an incision
//! anywhere on the pad in any direction, 1-12 stitches, any bite the page allows, points
//! dragged, the needle stand moved by up to 1 cm / 15 degrees; drawn again until it validates),
//! or, with `--plans default`, the default plan with its stitch points moved by up to
//! [`STITCH_JITTER_CM`] and the needle stand by up to [`STAND_JITTER_M`] / [`STAND_JITTER_RAD`].
//!
//! The "surgeon" knows where the plan must be, its key poses (where a jaw closes on the needle,
//! where the needle enters and leaves the tissue, where the loops start), and takes its own way
//! between them ([`Way`]): on every stretch between two key poses of an arm at least
//! [`WAY_MIN_LENGTH_M`] long, with the instruments [`WAY_APART_M`] apart, outside the spans
//! where the task fixes the path ([`crate::learned::FIXED_PATHS`]), the planner's tip path is
//! lifted by up to [`WAY_LIFT_M`], bowed sideways by up to [`WAY_SIDE_M`] and the instrument
//! rolled by up to [`WAY_ROLL_RAD`] about its axis, drawn per stretch and faded in and out by
//! `sin^2` of the progress, so the key poses are met as planned and the way between them is the
//! operator's (a model learns this operator's approach paths and wrist use, not the planner's).
//! The intended tip pose reaches the arms through the teleoperation path, not as joint
//! trajectories: perturbed like a human hand moves it, differentiated into a tip twist, and fed
//! to the velocity IK `WS /api/v1/teleop` uses in its conventional mode
//! ([`VelocityIk::conventional`], (16)-(19)). A posture assist in the IK's nullspace keeps the
//! redundant joints near the planned ones ([`POSTURE_GAIN`] per tick; where the IK refuses a
//! step at a limit, or the step would be too fast, it walks the arm along the planned joints at
//! <= 90 % of the velocity limits), so the demonstrations vary where a human varies, not in the
//! null space.
//!
//! The joint targets reach the simulated cell through the real control loop
//! ([`suture_control::build`], ticked here one control period at a time, as fast as the
//! machine runs) as teleop targets ([`Command::Teleop`]), so they pass the loop's own checks,
//! those of a run and of `WS /api/v1/teleop`: joint limits, velocity against the previous
//! target, and the cell's clearance model ([`crate::learned::clearance_for`]). A refused target
//! discards the draw with the loop's reason. The needle is loaded and the tip imaged by the
//! loop's commands, as in a run.
//!
//! Human-like variability:
//!
//! - time warping: the whole primitive 0.85-1.3x the planned duration, and a smooth monotone
//!   warp of its progress (`u + a sin(2 pi u) / (2 pi)`, |a| <= 0.3: faster and slower parts);
//! - tremor-like noise: per arm and axis, three sines at 7-11 Hz, 0.05-0.12 mm each, faded in
//!   and out (`sin^2` of the progress) so the hand is steady where precision matters, at the
//!   start and at the target;
//! - small corrective pauses: up to two holds of 0.1-0.4 s inside the motion.
//!
//! Each primitive ends like a supervised run: the loop holds the last command until the arms
//! settle (its tolerance, speed and timeout: a trajectory that holds it, with the primitive's
//! contact set), then the run's success check is asked of the settled arms and the world
//! ([`suture_sim::settled_check`], [`suture_sim::world_check`] (needle in the right jaw,
//! entry and exit within 2 mm of the plan, tip imaged, knot looped and pulled). A session
//! whose primitive fails is discarded (its file removed) and drawn again, as a lab keeps only
//! successful demonstrations; the summary counts the discarded ones.
//!
//! Recorded like a real session ([`crate::recorder::write_frames`], 100 Hz of simulated time):
//! joint states, poses, wrenches, the teleop input and force cue (24), and primitive segment
//! events per arm whose conditions are the stitch's insertion and exit points and its index,
//! which is what the server gives a model at run time
//! ([`crate::learned::condition_values`]; it moves the model's start onto the arm's joints,
//! [`crate::learned::align_ends`]). Everything is seeded: the same `--seed` gives the same
//! messages (the bytes differ: chunks are flushed on a wall-clock interval). A session is
//! written to `<file>.part` and renamed when it is complete, so a crash or a failed draw never
//! leaves a partial recording under the final name.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use suture_control::{
    ARMS, Command, ControlConfig, ControlHandle, FailReason, Loop, LoopEvent, MAX_DOF, Outputs,
    RobotBackend, SceneLayout, Telemetry, TipImage, Trajectory, WorldCheck,
};
use suture_kinematics::{Robot, Transform, Workspace};
use suture_lfd::synth::SplitMix;
use suture_planner::{
    Activity, Arm, ArmsState, MotionPlanner, MotionSettings, Plan, PlanDistribution, PrimitiveKind,
    ReachSettings,
};
use suture_recordings::{PrimitiveEvent, PrimitiveEventKind, Recorder, RecorderOptions};
use suture_sim::{SimCell, SimParams, StitchMeasurements, settled_check, world_check};

use crate::learned::{FIXED_PATHS, condition_json};
use crate::recorder::{self, RECORD_HZ};
use crate::teleop_ik::{IkMode, Posture, TeleopIk};

/// Control period of the simulated cell (s).
pub const DT_S: f64 = 0.001;
/// Largest move of a stitch point (cm, each axis).
pub const STITCH_JITTER_CM: f64 = 0.15;
/// Largest move of the needle stand (m, each horizontal axis).
pub const STAND_JITTER_M: f64 = 0.0015;
/// Largest turn of the needle stand about the vertical (rad).
pub const STAND_JITTER_RAD: f64 = 0.05;
/// Fraction of the distance to the planned joints the posture assist closes per tick (in the
/// IK's nullspace: the tip is not pulled back onto the planned path).
pub const POSTURE_GAIN: f64 = 0.05;
/// Longest corrective hold at the end of a primitive (s).
const CORRECT_S: f64 = 0.5;
/// Largest lift of the operator's own way between two key poses above the planner's (m).
pub const WAY_LIFT_M: f64 = 0.015;
/// Largest sideways bow of the operator's own way (m, horizontal, across the way).
pub const WAY_SIDE_M: f64 = 0.01;
/// Largest roll of the instrument about its own axis on the way (rad).
pub const WAY_ROLL_RAD: f64 = 0.26;
/// Shortest planned stretch between key poses on which the operator takes its own way (m of
/// tip path): short moves (onto a grasp, a jaw closing) are made as planned.
const WAY_MIN_LENGTH_M: f64 = 0.03;
/// Closest the two instruments' tips come on a stretch the operator takes its own way on (m):
/// where they work together (the handover, the knot's loops about the other jaw) the way is the
/// plan's.
const WAY_APART_M: f64 = 0.05;
/// Draws per session before giving up.
const MAX_ATTEMPTS: usize = 8;
/// Plans drawn from the page's distribution per valid one before giving up (about 3 % of the
/// page's plans validate, most of the rest for a bite the needle cannot span).
const PAGE_DRAWS: usize = 400;

/// Where the sessions' (and held-out) plans come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum PlanSpace {
    /// Drawn as a user makes plans on the plan page ([`PlanDistribution::default`]), kept when
    /// they validate: learned models must suture any plan a user draws.
    #[default]
    Page,
    /// The default plan with its stitch points and needle stand moved by a few millimetres.
    Default,
}

/// What can stop the generator (a failed draw is not an error: it is drawn again).
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// The output folder or a file could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The recording writer failed.
    #[error("recording {path}: {message}")]
    Recording {
        /// The file.
        path: PathBuf,
        /// What failed.
        message: String,
    },
    /// Every draw of a session failed (the last reason).
    #[error("session {session}: {attempts} draws failed, the last one: {last}")]
    Exhausted {
        /// Session index.
        session: usize,
        /// Draws tried.
        attempts: usize,
        /// The last failure.
        last: String,
    },
    /// The default plan or its cell could not be built (a bug).
    #[error("setting up the cell: {0}")]
    Setup(String),
}

/// Why a draw was discarded (not an error: the session is drawn again; the text goes into the
/// summary's `discarded_because`).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Discarded {
    /// No plan of the page's distribution validated.
    #[error("no valid plan in {draws} draws from the plan page's distribution")]
    NoPagePlan {
        /// Plans drawn.
        draws: usize,
    },
    /// No perturbed default plan validated.
    #[error("no valid perturbed plan in {draws} draws")]
    NoPerturbedPlan {
        /// Plans drawn.
        draws: usize,
    },
    /// A primitive failed.
    #[error("stitch {stitch} {primitive}: {why}")]
    Primitive {
        /// The stitch.
        stitch: usize,
        /// The primitive.
        primitive: PrimitiveKind,
        /// Why.
        why: Failed,
    },
}

/// Why one primitive of a demonstration failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Failed {
    /// The planner found no motion.
    #[error("planning: {0}")]
    Planning(#[source] suture_planner::Error),
    /// The insert's contact could not be timed.
    #[error(transparent)]
    ContactTiming(suture_planner::Error),
    /// The planned motion fails the loop's checks.
    #[error("the planned motion was refused: {0}")]
    Refused(#[source] suture_control::TrajectoryError),
    /// Forward kinematics of the plan failed.
    #[error(transparent)]
    Kinematics(suture_kinematics::Error),
    /// The control loop refused a teleop target or the final settle (joint or velocity
    /// limit, the cell's clearance, the arms not settling, the backend), as it would in a run.
    #[error("the control loop refused: {}", loop_reason(.0))]
    Loop(FailReason),
    /// The world says the primitive did not do its job.
    #[error(transparent)]
    Check(#[from] suture_sim::CheckFailed),
}

/// A loop refusal in the words of the wire (`{"reason":"clearance","arm":0}`).
fn loop_reason(why: &FailReason) -> String {
    serde_json::to_string(why).unwrap_or_else(|_| format!("{why:?}"))
}

/// Options of [`generate`].
#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// Sessions to write.
    pub count: usize,
    /// Seed of every random choice.
    pub seed: u64,
    /// Output folder (created).
    pub out: PathBuf,
    /// Stitches per session (at most; all of the drawn plan's when `None`).
    pub stitches: Option<usize>,
    /// Where the plans come from.
    pub plans: PlanSpace,
}

/// One written session.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SessionReport {
    /// The MCAP file.
    pub file: PathBuf,
    /// Stitches done.
    pub stitches: usize,
    /// Primitive segments (per arm).
    pub segments: usize,
    /// Frames per arm.
    pub frames: u64,
    /// Simulated duration (s).
    pub duration_s: f64,
    /// Arm-ticks where the teleop IK refused (a limit) and the posture assist moved the arm
    /// along the planned joints instead.
    pub assisted_ticks: u64,
    /// Draws discarded before this one succeeded.
    pub discarded: usize,
    /// Why they were discarded.
    pub discarded_because: Vec<String>,
}

/// Writes `opts.count` sessions into `opts.out` (`demo-<seed>-<i>.mcap`).
///
/// # Errors
/// I/O, or a session whose every draw failed.
pub fn generate(opts: &DemoOptions) -> Result<Vec<SessionReport>, DemoError> {
    std::fs::create_dir_all(&opts.out).map_err(|source| DemoError::Io {
        path: opts.out.clone(),
        source,
    })?;
    // Sessions are independent: one worker per core, each taking the next index.
    let next = std::sync::atomic::AtomicUsize::new(0);
    let workers = std::thread::available_parallelism()
        .map_or(1, usize::from)
        .min(opts.count.max(1));
    let results: Vec<Result<Vec<(usize, SessionReport)>, DemoError>> =
        std::thread::scope(|scope| {
            let handles: Vec<_> = (0..workers)
                .filter_map(|w| {
                    std::thread::Builder::new()
                        .name(format!("suture-demo-{w}"))
                        .spawn_scoped(scope, || {
                            let mut mine = Vec::new();
                            loop {
                                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                                if i >= opts.count {
                                    return Ok(mine);
                                }
                                mine.push((i, one_session(opts, i)?));
                            }
                        })
                        .ok()
                })
                .collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join().unwrap_or_else(|_| {
                        Err(DemoError::Setup("a demo worker panicked".to_owned()))
                    })
                })
                .collect()
        });
    if results.is_empty() {
        return Err(DemoError::Setup(
            "no demo worker thread could start".to_owned(),
        ));
    }
    let mut reports = Vec::with_capacity(opts.count);
    for r in results {
        reports.extend(r?);
    }
    reports.sort_by_key(|(i, _)| *i);
    Ok(reports.into_iter().map(|(_, r)| r).collect())
}

/// `count` plans of `space` that validate, each drawn independently (on the page: its bite drawn
/// too, where the sessions spread theirs, [`session_bite_cm`]), written as
/// `plan-<seed>-<i>.json` into `out`: held-out plans for evaluating models learned from
/// demonstrations of another seed, drawn as a user draws plans. Returns the files.
///
/// # Errors
/// I/O, or no valid perturbed plan in 20 draws.
pub fn write_plans(
    count: usize,
    seed: u64,
    out: &Path,
    stitches: Option<usize>,
    space: PlanSpace,
) -> Result<Vec<PathBuf>, DemoError> {
    std::fs::create_dir_all(out).map_err(|source| DemoError::Io {
        path: out.to_owned(),
        source,
    })?;
    let mut files = Vec::with_capacity(count);
    for i in 0..count {
        // Drawn with the seed of session i's first draw (its bite drawn, not spread).
        let mut rng = SplitMix::new(draw_seed(seed, i * MAX_ATTEMPTS));
        let plan = drawn_plan(&mut rng, stitches, space, None)
            .map_err(|e| DemoError::Setup(e.to_string()))?;
        let path = out.join(format!("plan-{seed}-{i:04}.json"));
        let json = serde_json::to_string_pretty(&plan)
            .map_err(|e| DemoError::Setup(format!("serialising a plan: {e}")))?;
        // Written aside and renamed, so a plan file is never half written.
        let part = path.with_extension("json.part");
        std::fs::write(&part, json)
            .and_then(|()| std::fs::rename(&part, &path))
            .map_err(|source| DemoError::Io {
                path: path.clone(),
                source,
            })?;
        files.push(path);
    }
    Ok(files)
}

/// The seed of draw `k` of a generator seeded `seed` (session i's attempt a is draw
/// `i * MAX_ATTEMPTS + a`).
fn draw_seed(seed: u64, k: usize) -> u64 {
    seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(k as u64 + 1)
}

/// Session `i`: drawn until one succeeds (at most [`MAX_ATTEMPTS`] draws).
fn one_session(opts: &DemoOptions, i: usize) -> Result<SessionReport, DemoError> {
    let path = opts.out.join(format!("demo-{}-{i:04}.mcap", opts.seed));
    let part = path.with_extension("mcap.part");
    let mut reasons = Vec::new();
    for attempt in 0..MAX_ATTEMPTS {
        match session(
            &part,
            draw_seed(opts.seed, i * MAX_ATTEMPTS + attempt),
            opts.stitches,
            opts.plans,
            session_bite_cm(opts.seed, i),
        )? {
            Ok(mut r) => {
                std::fs::rename(&part, &path).map_err(|source| DemoError::Io {
                    path: path.clone(),
                    source,
                })?;
                r.file = path;
                r.discarded = attempt;
                r.discarded_because = reasons;
                return Ok(r);
            }
            Err(why) => {
                tracing::info!(session = i, attempt, %why, "demonstration discarded");
                // The draw is discarded; a leftover `.part` file is never read (only complete
                // sessions are renamed) and is replaced by the next draw.
                let _ = std::fs::remove_file(&part);
                reasons.push(why.to_string());
            }
        }
    }
    Err(DemoError::Exhausted {
        session: i,
        attempts: MAX_ATTEMPTS,
        last: reasons.pop().unwrap_or_default(),
    })
}

/// A plan of `space` that validates, with at most `stitches` stitches (and, for a page plan, the
/// bite `bite_cm` each side when given).
fn drawn_plan(
    rng: &mut SplitMix,
    stitches: Option<usize>,
    space: PlanSpace,
    bite_cm: Option<f64>,
) -> Result<Plan, Discarded> {
    match space {
        PlanSpace::Default => perturbed_plan(rng, stitches),
        PlanSpace::Page => page_plan(rng, stitches, bite_cm),
    }
}

/// 1 / the golden ratio: the step of the sessions' bite sequence ([`session_bite_cm`]).
const GOLDEN_STEP: f64 = 0.618_033_988_749_894_8;

/// The bite (each side of the incision) of session `i`'s page plan: spread evenly over the bites
/// the needle can make, from the page's narrowest (0.1 cm) to half the widest stitch the plan's
/// needle spans with the jaw above the tissue ([`suture_planner::widest_bite_cm`]; the page
/// allows wider, but those plans do not validate). The sessions' quantiles follow the golden
/// ratio's additive sequence from a start drawn from `seed`, so every first `n` sessions (the
/// data-efficiency subsets as much as the whole set) lie spread over the range with no gap
/// wider than 2 / n of it (the ends included), and each one's bite is still uniform over it. Drawn
/// independently, 40 sessions left the narrowest and widest stitches of 3 of 51 held-out plans
/// outside the models' training range; a lab demonstrates the extremes of what it will run.
/// The rest of the plan (incision, count, drags, stand) is drawn as the page draws it.
fn session_bite_cm(seed: u64, i: usize) -> Option<f64> {
    let dist = PlanDistribution::default();
    let lo = dist.bite_cm.0;
    let hi = dist
        .bite_cm
        .1
        .min(suture_planner::widest_bite_cm(&Plan::default_plan()) / 2.0);
    (hi > lo).then(|| {
        let start = SplitMix::new(seed ^ 0xB17E_B17E_B17E_B17E).uniform();
        let u = (start + i as f64 * GOLDEN_STEP).fract();
        lo + (hi - lo) * u
    })
}

/// A plan from the plan page's distribution that validates (with its first `stitches`, and the
/// bite `bite_cm` each side when given).
fn page_plan(
    rng: &mut SplitMix,
    stitches: Option<usize>,
    bite_cm: Option<f64>,
) -> Result<Plan, Discarded> {
    let dist = PlanDistribution::default();
    for _ in 0..PAGE_DRAWS {
        // 53 random bits are plenty for a plan's seed.
        let seed = (rng.uniform() * (1u64 << 53) as f64) as u64;
        let mut plan = match bite_cm {
            Some(b) => dist.draw_with_bite(seed, b),
            None => dist.draw(seed),
        };
        if let Some(n) = stitches {
            plan.stitches.truncate(n.max(1));
        }
        if let Ok(r) = suture_planner::validate(&plan, ReachSettings::for_robot(&plan.cell.robot))
            && r.valid
        {
            return Ok(plan);
        }
    }
    Err(Discarded::NoPagePlan { draws: PAGE_DRAWS })
}

/// A perturbed default plan that validates (stitch points and needle stand moved).
fn perturbed_plan(rng: &mut SplitMix, stitches: Option<usize>) -> Result<Plan, Discarded> {
    const DRAWS: usize = 20;
    let base = Plan::default_plan();
    for _ in 0..DRAWS {
        let mut plan = base.clone();
        if let Some(n) = stitches {
            plan.stitches.truncate(n.max(1));
        }
        let mut j = |scale: f64| (rng.uniform() * 2.0 - 1.0) * scale;
        for s in &mut plan.stitches {
            for v in s.insertion_cm.iter_mut().chain(s.exit_cm.iter_mut()) {
                *v += j(STITCH_JITTER_CM);
            }
        }
        plan.needle.stand.position_m[0] += j(STAND_JITTER_M);
        plan.needle.stand.position_m[1] += j(STAND_JITTER_M);
        plan.needle.stand.rpy_rad[2] += j(STAND_JITTER_RAD);
        match suture_planner::validate(&plan, ReachSettings::for_robot(&plan.cell.robot)) {
            Ok(r) if r.valid => return Ok(plan),
            _ => continue,
        }
    }
    Err(Discarded::NoPerturbedPlan { draws: DRAWS })
}

/// How a human's hand moves through one primitive (see the module docs).
#[derive(Debug, Clone)]
struct Hand {
    /// Duration of the primitive at the hand (s).
    duration_s: f64,
    /// Warp amplitude `a`.
    warp: f64,
    /// Pauses: (progress where it starts, length in s).
    pauses: Vec<(f64, f64)>,
    /// Per arm, axis and component: (amplitude m, frequency Hz, phase rad).
    tremor: [[[(f64, f64, f64); 3]; 3]; ARMS],
}

impl Hand {
    /// `peak` is the planned motion's largest joint speed as a fraction of its limit: the hand
    /// never moves faster than 90 % of the limits (a surgeon slows down instead).
    fn draw(rng: &mut SplitMix, planned_s: f64, peak: f64) -> Self {
        let mut u = || rng.uniform();
        let warp = (u() * 2.0 - 1.0) * 0.3;
        // Speed-up at the fastest point: planned_s / duration_s * (1 + |warp|).
        let min_duration = planned_s * (1.0 + warp.abs()) * peak / 0.9;
        let duration_s = (planned_s * (0.85 + 0.45 * u())).max(min_duration);
        let mut pauses = Vec::new();
        let n = (u() * 3.0) as usize;
        for _ in 0..n {
            pauses.push((0.15 + 0.7 * u(), 0.1 + 0.3 * u()));
        }
        pauses.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut tremor = [[[(0.0, 0.0, 0.0); 3]; 3]; ARMS];
        for arm in &mut tremor {
            for axis in arm.iter_mut() {
                for c in axis.iter_mut() {
                    *c = (
                        5e-5 + 7e-5 * u(),
                        7.0 + 4.0 * u(),
                        std::f64::consts::TAU * u(),
                    );
                }
            }
        }
        Self {
            duration_s,
            warp,
            pauses,
            tremor,
        }
    }

    /// Planned time for progress `u` in [0, 1].
    fn warped(&self, u: f64, planned_s: f64) -> f64 {
        let w = u + self.warp * (std::f64::consts::TAU * u).sin() / std::f64::consts::TAU;
        (w.clamp(0.0, 1.0)) * planned_s
    }

    /// The tremor offset of `arm` at time `t` (s), faded by progress `u`.
    fn tremor(&self, arm: usize, t: f64, u: f64) -> Vector3<f64> {
        let fade = (std::f64::consts::PI * u).sin().powi(2);
        let mut v = Vector3::zeros();
        for (axis, comps) in self.tremor[arm].iter().enumerate() {
            v[axis] = comps
                .iter()
                .map(|(a, f, p)| a * (std::f64::consts::TAU * f * t + p).sin())
                .sum::<f64>()
                * fade;
        }
        v
    }
}

/// The operator's own way over one stretch of a primitive between two of the plan's key poses
/// of an arm (see the module docs): the planned tip path bowed up and sideways and the
/// instrument rolled about its axis, by `sin^2` of the progress through the stretch, so the
/// key poses at its ends are met as planned and the way between them is the operator's.
#[derive(Debug, Clone, Copy)]
struct Way {
    /// Planned time where the stretch starts (s).
    from_s: f64,
    /// Planned time where it ends (s).
    to_s: f64,
    /// The largest offset of the tip from the planned path (world frame, m).
    offset_world: Vector3<f64>,
    /// The largest roll about the tip's z axis (rad).
    roll_rad: f64,
}

impl Way {
    /// The offset (world, m) and roll (rad) at planned time `t` (zero outside the stretch).
    fn at(&self, t: f64) -> Option<(Vector3<f64>, f64)> {
        if !(t > self.from_s && t < self.to_s) {
            return None;
        }
        let v = (t - self.from_s) / (self.to_s - self.from_s);
        let bump = (std::f64::consts::PI * v).sin().powi(2);
        Some((self.offset_world * bump, self.roll_rad * bump))
    }
}

/// One session's state.
struct Session {
    /// The control loop the operator's targets go through, ticked here: one control period of
    /// the simulated cell per tick, as fast as the machine runs.
    lp: Loop,
    control: ControlHandle,
    outputs: Outputs,
    /// The latest telemetry frame (the arms and world after the last tick).
    last: Telemetry,
    /// Loop events of the current primitive not yet looked at.
    events: Vec<LoopEvent>,
    /// Id of the next settle trajectory.
    next_id: u64,
    robot: Arc<Robot>,
    planner: MotionPlanner,
    plan: Plan,
    settings: MotionSettings,
    rec: Recorder,
    path: PathBuf,
    joint_names: Vec<String>,
    epoch_ns: u64,
    t_s: f64,
    last_frame_s: f64,
    frames: u64,
    segments: usize,
    assisted: u64,
    ws: [Workspace; ARMS],
    /// The teleoperation console's IK, as `WS /api/v1/teleop` runs it (conventional mode).
    console: TeleopIk,
    world_from_base: [(Matrix3<f64>, Vector3<f64>); ARMS],
    rng: SplitMix,
    results: Vec<StitchMeasurements>,
    image: Option<TipImage>,
    /// `/tf` and `/suture/cost` of the session's cell.
    cell: recorder::CellFrames,
}

fn rec_err(path: &Path, e: impl std::fmt::Display) -> DemoError {
    DemoError::Recording {
        path: path.to_owned(),
        message: e.to_string(),
    }
}

/// Records one session into `path`: `Ok(Err(why))` when a primitive failed (discard it).
fn session(
    path: &Path,
    seed: u64,
    stitches: Option<usize>,
    space: PlanSpace,
    bite_cm: Option<f64>,
) -> Result<Result<SessionReport, Discarded>, DemoError> {
    let mut rng = SplitMix::new(seed);
    let plan = match drawn_plan(&mut rng, stitches, space, bite_cm) {
        Ok(p) => p,
        Err(why) => return Ok(Err(why)),
    };
    let mut s = Session::new(path, seed, plan, rng)?;
    s.record_frame(true)?;
    let n_stitches = s.plan.stitches.len();
    for stitch in 0..n_stitches {
        for kind in PrimitiveKind::ALL {
            if let Err(why) = s.primitive(kind, stitch)? {
                return Ok(Err(Discarded::Primitive {
                    stitch,
                    primitive: kind,
                    why,
                }));
            }
        }
    }
    s.rec.finish().map_err(|e| rec_err(path, e))?;
    Ok(Ok(SessionReport {
        file: path.to_owned(),
        stitches: n_stitches,
        segments: s.segments,
        frames: s.frames,
        duration_s: s.t_s,
        assisted_ticks: s.assisted,
        discarded: 0,
        discarded_because: Vec::new(),
    }))
}

impl Session {
    /// A session of `plan` recording into `path` (its cell at home, nothing recorded yet).
    fn new(path: &Path, seed: u64, plan: Plan, rng: SplitMix) -> Result<Self, DemoError> {
        let settings = MotionSettings::default();
        let sim = SimCell::new(&plan, SimParams::default())
            .map_err(|e| DemoError::Setup(e.to_string()))?;
        let robot = sim.robot().clone();
        let (control, outputs, mut lp) =
            suture_control::build(Box::new(sim), ControlConfig::default());
        // The run's clearance model: the operator's targets keep the same distances.
        control
            .send(Command::SetClearance(crate::learned::clearance_for(&plan)))
            .map_err(|e| DemoError::Setup(e.to_string()))?;
        lp.tick();
        let last = outputs
            .telemetry
            .try_recv()
            .map_err(|_| DemoError::Setup("the control loop sent no telemetry".to_owned()))?;
        let planner =
            MotionPlanner::new(&plan, settings).map_err(|e| DemoError::Setup(e.to_string()))?;
        let mut rec =
            Recorder::create(path, RecorderOptions::default()).map_err(|e| rec_err(path, e))?;
        let plan_json = serde_json::to_string(&plan).ok();
        let mut info = recorder::info(&plan.cell.robot, "conventional", plan_json, "demo");
        info.extra
            .insert("generator".to_owned(), "suture demo generate".to_owned());
        info.extra.insert("seed".to_owned(), seed.to_string());
        let epoch_ns =
            1_800_000_000_000_000_000u64.wrapping_add((seed % 1_000_000) * 1_000_000_000);
        rec.write_info(&info, epoch_ns)
            .map_err(|e| rec_err(path, e))?;
        let world_from_base = Arm::ALL.map(|a| {
            let iso = plan.cell.base(a).to_isometry();
            (
                iso.rotation.to_rotation_matrix().into_inner(),
                iso.translation.vector,
            )
        });
        let n_stitches = plan.stitches.len();
        let cell = recorder::CellFrames::new(Arc::new(
            crate::cell_model::CellModel::of_plan(&plan)
                .map_err(|e| DemoError::Setup(e.to_string()))?,
        ));
        Ok(Session {
            lp,
            control,
            outputs,
            last,
            events: Vec::new(),
            next_id: 1,
            joint_names: robot.joint_names().map(str::to_owned).collect(),
            ws: [robot.workspace(), robot.workspace()],
            planner,
            settings,
            rec,
            path: path.to_owned(),
            epoch_ns,
            t_s: 0.0,
            last_frame_s: f64::NEG_INFINITY,
            frames: 0,
            segments: 0,
            assisted: 0,
            console: TeleopIk::new(robot.clone(), &plan),
            robot,
            world_from_base,
            rng,
            results: vec![StitchMeasurements::default(); n_stitches],
            image: None,
            cell,
            plan,
        })
    }

    fn now_ns(&self) -> u64 {
        self.epoch_ns + (self.t_s * 1e9) as u64
    }

    fn arms_state(&self) -> ArmsState {
        ArmsState {
            q: [0, 1].map(|a| self.last.arms[a].q().to_vec()),
            jaw: [0, 1].map(|a| self.last.arms[a].jaw),
        }
    }

    /// Queues a command for the loop's next tick.
    fn send(&self, cmd: Command) -> Result<(), DemoError> {
        self.control
            .send(cmd)
            .map_err(|e| DemoError::Setup(format!("the control loop: {e}")))
    }

    /// One tick of the loop (its commands, one control period, one read), then its outputs:
    /// the latest frame and the events kept for [`Session::take_event`]. Callers record the
    /// frame ([`Session::record_frame`]) after anything they record for the same instant.
    fn tick(&mut self) {
        self.lp.tick();
        while let Ok(t) = self.outputs.telemetry.try_recv() {
            self.last = t;
        }
        self.events.extend(self.outputs.events.try_iter());
        // Finished trajectories come back to be freed outside the loop: here.
        while self.outputs.retired.try_recv().is_ok() {}
        self.t_s = self.last.sim_time_s;
    }

    /// The first kept event that `pick` maps to a value (removed with the events before it).
    fn take_event<T>(&mut self, mut pick: impl FnMut(&LoopEvent) -> Option<T>) -> Option<T> {
        let at = self.events.iter().position(|e| pick(e).is_some())?;
        let out = pick(&self.events[at]);
        self.events.drain(..=at);
        out
    }

    /// Writes a frame of both arms when one is due (100 Hz of simulated time) or `force`d.
    fn record_frame(&mut self, force: bool) -> Result<(), DemoError> {
        if !force && self.t_s - self.last_frame_s < 1.0 / RECORD_HZ - 1e-9 {
            return Ok(());
        }
        self.last_frame_s = self.t_s;
        let arms = self.last.arms;
        let t_ns = self.now_ns();
        recorder::write_frames(&mut self.rec, &self.joint_names, t_ns, &arms)
            .map_err(|e| rec_err(&self.path, e))?;
        self.cell
            .write(&mut self.rec, t_ns, &arms, [f64::NAN; ARMS])
            .map_err(|e| rec_err(&self.path, e))?;
        self.rec
            .flush_if_due()
            .map_err(|e| rec_err(&self.path, e))?;
        self.frames += 1;
        Ok(())
    }

    /// The console's recorded input and force cue of arm `arm` (what `WS /api/v1/teleop`
    /// records): the commanded tip pose in the world, the jaw, the cue in world axes.
    fn record_input(&mut self, arm: usize, other_q: &[f64]) -> Result<(), DemoError> {
        let mut input = self.console.recorded_input(arm, false);
        let cues = self.console.cues(arm, other_q);
        let (f, t) = (cues.force_world, cues.torque_world);
        input.t_ns = self.now_ns();
        self.rec
            .write_teleop_input(&input)
            .and_then(|()| {
                self.rec.write_force_cue(
                    input.arm,
                    input.t_ns,
                    &[f[0], f[1], f[2], t[0], t[1], t[2]],
                )
            })
            .map_err(|e| rec_err(&self.path, e))
    }

    fn segment_event(
        &mut self,
        kind: PrimitiveKind,
        stitch: usize,
        ev: PrimitiveEventKind,
    ) -> Result<(), DemoError> {
        for arm in kind.arms() {
            let a = arm.index();
            let condition = condition_json(&self.plan, stitch, Some(kind));
            self.rec
                .write_primitive_event(&PrimitiveEvent {
                    t_ns: self.now_ns(),
                    primitive: kind.as_str().to_owned(),
                    arm: recorder::recording_arm(a),
                    kind: ev,
                    stitch_index: stitch as i32,
                    condition_json: condition,
                })
                .map_err(|e| rec_err(&self.path, e))?;
            if ev == PrimitiveEventKind::End {
                self.segments += 1;
            }
        }
        Ok(())
    }

    /// One primitive through the teleop path; `Ok(Err(why))` when it failed.
    fn primitive(
        &mut self,
        kind: PrimitiveKind,
        stitch: usize,
    ) -> Result<Result<(), Failed>, DemoError> {
        let start = self.arms_state();
        let mut motion = match self.planner.plan(kind, stitch, &start) {
            Ok(m) => m,
            Err(e) => return Ok(Err(Failed::Planning(e))),
        };
        if kind == PrimitiveKind::Insert
            && let Err(e) = self.planner.limit_tip_speed(&mut motion)
        {
            return Ok(Err(Failed::ContactTiming(e)));
        }
        let traj = Trajectory::from_motion_plan(&motion);
        if let Err(e) = traj.validate(&self.robot) {
            return Ok(Err(Failed::Refused(e)));
        }
        self.events.clear();
        if kind == PrimitiveKind::Approach {
            // The assistant loads a needle before the first tick of the approach.
            self.send(Command::LoadNeedle(SceneLayout::of_plan(&self.plan)))?;
        }
        self.segment_event(kind, stitch, PrimitiveEventKind::Start)?;
        if kind == PrimitiveKind::LocalizeTip {
            self.send(Command::ImageTip)?;
            self.tick();
            self.record_frame(false)?;
            self.image = self
                .take_event(|e| match e {
                    LoopEvent::TipImaged { image } => Some(*image),
                    _ => None,
                })
                .flatten();
        }
        let ways = self.ways(&traj, &motion, kind);
        let result = self.drive(&traj, &ways, kind)?;
        // The run's success check: settled at the end, then what the world shows.
        let result = result.and_then(|(errors, world)| {
            settled_check(&errors)
                .and_then(|()| {
                    world_check(
                        Activity::Primitive { kind, stitch },
                        world.as_ref(),
                        &self.plan,
                        &self.settings,
                        self.image.as_ref(),
                        &mut self.results,
                    )
                })
                .map_err(Failed::from)
        });
        match result {
            Ok(()) => {
                self.segment_event(kind, stitch, PrimitiveEventKind::End)?;
                Ok(Ok(()))
            }
            Err(why) => {
                self.segment_event(kind, stitch, PrimitiveEventKind::Abort)?;
                Ok(Err(why))
            }
        }
    }

    /// The operator's own ways of each arm over a planned motion ([`Way`]): one per stretch
    /// between consecutive key poses of the arm (and the motion's ends) that is at least
    /// [`WAY_MIN_LENGTH_M`] long, keeps the instruments [`WAY_APART_M`] apart and lies outside
    /// the spans where the task fixes the path ([`crate::learned::FIXED_PATHS`]: the needle
    /// in the tissue, the knot's loops).
    fn ways(
        &mut self,
        traj: &Trajectory,
        motion: &suture_planner::MotionPlan,
        kind: PrimitiveKind,
    ) -> [Vec<Way>; ARMS] {
        let n = traj.len();
        let mut out: [Vec<Way>; ARMS] = [Vec::new(), Vec::new()];
        if n < 2 {
            return out;
        }
        // Both tips in the world at every sample.
        let mut tips: [Vec<Vector3<f64>>; ARMS] = [Vec::with_capacity(n), Vec::with_capacity(n)];
        for (a, tips) in tips.iter_mut().enumerate() {
            let (r, p) = self.world_from_base[a];
            for k in 0..n {
                match self.robot.forward(traj.q_at(a, k), &mut self.ws[a]) {
                    Ok(t) => tips.push(r * t.translation + p),
                    Err(_) => return [Vec::new(), Vec::new()],
                }
            }
        }
        for (a, arm) in Arm::ALL.iter().enumerate() {
            let index_of = |what: &str| {
                motion
                    .targets
                    .iter()
                    .find(|t| t.arm == *arm && t.what == what)
                    .map(|t| t.index)
            };
            let fixed: Option<(usize, usize)> = FIXED_PATHS
                .iter()
                .filter(|f| f.0 == kind)
                .find_map(|f| Some((index_of(f.1)?, index_of(f.2)?)));
            let mut cuts: Vec<usize> = motion
                .targets
                .iter()
                .filter(|t| t.arm == *arm && t.index < n)
                .map(|t| t.index)
                .chain([0, n - 1])
                .collect();
            cuts.sort_unstable();
            cuts.dedup();
            for w in cuts.windows(2) {
                let (i0, i1) = (w[0], w[1]);
                if fixed.is_some_and(|(f0, f1)| i0 < f1 && i1 > f0) {
                    continue;
                }
                let length: f64 = (i0..i1).map(|k| (tips[a][k + 1] - tips[a][k]).norm()).sum();
                let apart = (i0..=i1)
                    .map(|k| (tips[a][k] - tips[1 - a][k]).norm())
                    .fold(f64::INFINITY, f64::min);
                if length < WAY_MIN_LENGTH_M || apart < WAY_APART_M {
                    continue;
                }
                let chord = tips[a][i1] - tips[a][i0];
                let side = Vector3::z()
                    .cross(&chord)
                    .try_normalize(1e-6)
                    .unwrap_or_else(Vector3::x);
                let mut u = || self.rng.uniform();
                let lift = WAY_LIFT_M * (0.2 + 0.8 * u());
                let sideways = WAY_SIDE_M * (2.0 * u() - 1.0);
                let roll_rad = WAY_ROLL_RAD * (2.0 * u() - 1.0);
                out[a].push(Way {
                    from_s: traj.t_s[i0],
                    to_s: traj.t_s[i1],
                    offset_world: Vector3::z() * lift + side * sideways,
                    roll_rad,
                });
            }
        }
        out
    }

    /// Drives the planned motion through the hand, the teleop IK and the control loop's teleop
    /// path, then settles through the loop (its settle rule and timeout): the arms' distance
    /// from the last command and the world when they settled.
    fn drive(
        &mut self,
        traj: &Trajectory,
        ways: &[Vec<Way>; ARMS],
        kind: PrimitiveKind,
    ) -> Result<Result<Settled, Failed>, DemoError> {
        let planned_s = traj.duration_s();
        let n = self.robot.dof();
        let hand = Hand::draw(
            &mut self.rng,
            planned_s.max(DT_S),
            peak_speed(traj, &self.robot),
        );
        // Arms whose reference moves are teleoperated; the others hold their reference.
        let last = traj.len().saturating_sub(1);
        let moving: [bool; ARMS] = [0, 1].map(|a| {
            traj.q_at(a, 0)
                .iter()
                .zip(traj.q_at(a, last))
                .any(|(x, y)| (x - y).abs() > 1e-9)
        });
        let mut q_cmd: [Vec<f64>; ARMS] = [0, 1].map(|a| self.last.arms[a].q().to_vec());
        for (a, q) in q_cmd.iter().enumerate() {
            let jaw = self.last.arms[a].jaw;
            if let Err(e) = self.console.engage(a, q, jaw) {
                return Ok(Err(Failed::Kinematics(e)));
            }
        }
        let mut q_ref = [[0.0; MAX_DOF]; ARMS];
        let mut jaw = [0.0; ARMS];
        let mut cursor = 0usize;
        traj.sample(0.0, &mut cursor, &mut q_ref, &mut jaw);
        // Per arm, the hand's intended tip pose of the previous tick (the twist is its
        // derivative, the IK's target the pose itself, as a haptic device integrates it).
        let mut goal_prev: [Transform; ARMS] = [Transform::identity(); ARMS];
        for a in 0..ARMS {
            goal_prev[a] = match self.robot.forward(&q_ref[a][..n], &mut self.ws[a]) {
                Ok(t) => *t,
                Err(e) => return Ok(Err(Failed::Kinematics(e))),
            };
        }
        let mut t_hand = 0.0;
        let mut u = 0.0f64;
        let mut pause = 0usize;
        let mut paused_left = 0.0f64;
        let mut dq = vec![0.0; n];
        let mut corrected = 0.0;
        let mut assisted = 0u64;
        loop {
            let done = u >= 1.0 && paused_left <= 0.0;
            if !done {
                t_hand += DT_S;
                if paused_left > 0.0 {
                    paused_left -= DT_S;
                } else {
                    u = (u + DT_S / hand.duration_s).min(1.0);
                    if let Some((at, len)) = hand.pauses.get(pause)
                        && u >= *at
                    {
                        paused_left = *len;
                        pause += 1;
                    }
                }
            }
            let tau = hand.warped(u, planned_s);
            traj.sample(tau, &mut cursor, &mut q_ref, &mut jaw);
            for a in 0..ARMS {
                let prev = q_cmd[a].clone();
                let planned = &q_ref[a][..n];
                if !moving[a] {
                    assist(&self.robot, &mut q_cmd[a], planned);
                } else {
                    let mut goal = match self.robot.forward(planned, &mut self.ws[a]) {
                        Ok(t) => *t,
                        Err(e) => return Ok(Err(Failed::Kinematics(e))),
                    };
                    // The operator's own way between the key poses, in the arm's base frame.
                    if let Some((offset, roll)) = ways[a].iter().find_map(|w| w.at(tau)) {
                        let (r, _) = self.world_from_base[a];
                        goal.translation += r.transpose() * offset;
                        goal.rotation *=
                            *nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), roll)
                                .matrix();
                    }
                    goal.translation += hand.tremor(a, t_hand, u);
                    let twist = if done {
                        [0.0; 6]
                    } else {
                        twist_between(&goal_prev[a], &goal, DT_S)
                    };
                    goal_prev[a] = goal;
                    // The console's step, with a posture assist in the IK's nullspace: the
                    // redundant joints stay near the planned ones without pulling the tip back
                    // onto the planned path.
                    let stepped = self
                        .console
                        .step_to(
                            a,
                            IkMode::Conventional,
                            &twist,
                            &goal,
                            DT_S,
                            false,
                            Some(Posture {
                                q: planned,
                                gain: POSTURE_GAIN / DT_S,
                            }),
                            &q_cmd[1 - a],
                        )
                        .is_ok();
                    let q = self.console.arm(a).q();
                    if stepped {
                        for i in 0..n {
                            dq[i] = (q[i] - prev[i]) / DT_S;
                        }
                    }
                    if stepped && self.robot.check_velocity(&dq).is_ok() {
                        q_cmd[a].copy_from_slice(q);
                    } else {
                        // Refused (a limit, the clearance), or too fast with the posture
                        // term: the console walks the arm along the planned joints instead.
                        assisted += 1;
                        assist(&self.robot, &mut q_cmd[a], planned);
                    }
                }
                if let Err(e) = self.console.place(a, &q_cmd[a]) {
                    return Ok(Err(Failed::Kinematics(e)));
                }
                self.console.set_jaw(a, jaw[a]);
                // The loop checks the target (limits, velocity, clearance) as in a run.
                let mut q = [0.0; MAX_DOF];
                q[..n].copy_from_slice(&q_cmd[a]);
                self.send(Command::Teleop {
                    arm: a,
                    q,
                    jaw: jaw[a],
                    dt_s: DT_S,
                })?;
            }
            self.tick();
            // The input of this tick is recorded with the frame it produced.
            let due = self.t_s - self.last_frame_s >= 1.0 / RECORD_HZ - 1e-9;
            if due {
                for a in 0..ARMS {
                    if moving[a] {
                        let other = q_cmd[1 - a].clone();
                        self.record_input(a, &other)?;
                    }
                }
            }
            self.record_frame(false)?;
            if let Some(why) = self.take_event(|e| match e {
                LoopEvent::TeleopRefused { why, .. } => Some(*why),
                _ => None,
            }) {
                return Ok(Err(Failed::Loop(why)));
            }
            if done {
                // The hand holds still at the target until the tip is there (a few ticks of
                // corrections; at most CORRECT_S).
                corrected += DT_S;
                let there = (0..ARMS).all(|a| {
                    !moving[a]
                        || self
                            .robot
                            .forward(&q_cmd[a], &mut self.ws[a])
                            .is_ok_and(|t| (t.translation - goal_prev[a].translation).norm() < 5e-5)
                });
                if there || corrected >= CORRECT_S {
                    break;
                }
            }
        }
        self.assisted += assisted;
        self.settle(&q_cmd, jaw, kind)
    }

    /// Settles the arms on the last command through the loop: a trajectory that holds it, with
    /// the primitive's contact set; the loop reports the arms settled (its tolerance, speed and
    /// timeout) or fails it.
    fn settle(
        &mut self,
        q_cmd: &[Vec<f64>; ARMS],
        jaw: [f64; ARMS],
        kind: PrimitiveKind,
    ) -> Result<Result<Settled, Failed>, DemoError> {
        let n = self.robot.dof();
        let id = self.next_id;
        self.next_id += 1;
        let hold = |q: &[f64]| [q, q].concat();
        let mut settle = Trajectory::new(
            n,
            vec![0.0, DT_S],
            [hold(&q_cmd[0]), hold(&q_cmd[1])],
            [vec![jaw[0]; 2], vec![jaw[1]; 2]],
        );
        settle.contact = suture_planner::Contact::for_primitive(kind);
        self.send(Command::Execute {
            id,
            trajectory: Box::new(settle),
        })?;
        // The loop answers within its settle timeout; a loop that stays silent a second longer
        // than that is taken as not settling.
        let patience = ((self.control.config.settle_timeout_s + 1.0) / DT_S) as usize;
        for _ in 0..patience {
            self.tick();
            self.record_frame(false)?;
            let ended = self.take_event(|e| match e {
                LoopEvent::Completed {
                    id: done,
                    reference_error_rad,
                    world,
                    ..
                } if *done == id => Some(Ok((*reference_error_rad, *world))),
                LoopEvent::Failed { id: done, why, .. } | LoopEvent::Refused { id: done, why }
                    if *done == id =>
                {
                    Some(Err(Failed::Loop(*why)))
                }
                _ => None,
            });
            if let Some(ended) = ended {
                return Ok(ended);
            }
        }
        Ok(Err(Failed::Loop(FailReason::SettleTimeout)))
    }
}

/// How a primitive's arms settled: per arm the distance from the last command (rad), and the
/// world in that tick.
type Settled = ([f64; ARMS], Option<WorldCheck>);

/// One posture-assist tick: `q` moves towards the planned `q_ref` at <= 90 % of the velocity
/// limits (always feasible: both are inside the position limits).
fn assist(robot: &Robot, q: &mut [f64], q_ref: &[f64]) {
    for ((x, r), l) in q.iter_mut().zip(q_ref).zip(robot.limits()) {
        let step = 0.9 * l.velocity * DT_S;
        *x += (r - *x).clamp(-step, step);
    }
}

/// The planned motion's largest joint speed as a fraction of the joint's limit.
fn peak_speed(traj: &Trajectory, robot: &Robot) -> f64 {
    let limits = robot.limits();
    let mut peak = 0.0f64;
    for a in 0..ARMS {
        for k in 1..traj.len() {
            let dt = traj.t_s[k] - traj.t_s[k - 1];
            if dt <= 0.0 {
                continue;
            }
            for ((x, y), l) in traj.q_at(a, k - 1).iter().zip(traj.q_at(a, k)).zip(limits) {
                peak = peak.max((y - x).abs() / dt / l.velocity);
            }
        }
    }
    peak
}

/// The twist `[v w]` (base axes) that moves `from` to `to` in `dt` (`to = exp([w] dt) from`).
fn twist_between(from: &Transform, to: &Transform, dt: f64) -> [f64; 6] {
    let v = (to.translation - from.translation) / dt;
    // The quaternion route is robust for tiny angles (acos of a trace a hair above 3 is NaN).
    let r = UnitQuaternion::from_matrix(&(to.rotation * from.rotation.transpose()));
    let w = r.scaled_axis() / dt;
    [v.x, v.y, v.z, w.x, w.y, w.z]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The operator's own ways over the default plan's first stitch: the approach has one, each
    /// way lifts the tip by 0.2-1x [`WAY_LIFT_M`] and bows it at most [`WAY_SIDE_M`] sideways,
    /// and no way lies where the task fixes the path (the insert's descent and arc, the
    /// pull-out's arc, the knot's loops) or where the two tips (forward kinematics of the plan
    /// in the world, computed here) come closer than [`WAY_APART_M`].
    /// Every first n sessions' bites spread over the range, the ends included, for any seed;
    /// and a session at either end of the range still finds a plan that validates.
    #[test]
    fn the_sessions_bites_spread_over_the_range_the_needle_can_make() {
        let lo = PlanDistribution::default().bite_cm.0;
        let hi = suture_planner::widest_bite_cm(&Plan::default_plan()) / 2.0;
        assert!(
            hi > lo && hi < PlanDistribution::default().bite_cm.1,
            "{hi}"
        );
        for seed in 0..30 {
            let bites: Vec<f64> = (0..100)
                .map(|i| session_bite_cm(seed, i).unwrap())
                .collect();
            for n in 1..=bites.len() {
                let mut u: Vec<f64> = bites[..n].iter().map(|b| (b - lo) / (hi - lo)).collect();
                u.sort_by(f64::total_cmp);
                assert!(u.iter().all(|u| (0.0..1.0).contains(u)));
                let widest = u
                    .windows(2)
                    .map(|w| w[1] - w[0])
                    .chain([u[0], 1.0 - u[n - 1]])
                    .fold(0.0, f64::max);
                assert!(
                    widest <= 2.0 / n as f64,
                    "seed {seed}, {n} sessions: gap {widest}"
                );
            }
        }
        // The ends: plans with those bites validate, within the draws a session has.
        for bite in [lo, hi * 0.999] {
            for seed in 0..2 {
                let mut rng = SplitMix::new(seed);
                let plan = page_plan(&mut rng, None, Some(bite)).unwrap();
                assert!((plan.bite_cm - bite).abs() < 1e-12);
                let widest = plan
                    .stitches
                    .iter()
                    .map(suture_planner::Stitch::bite_cm)
                    .fold(0.0, f64::max);
                assert!(widest <= 2.0 * hi + 1e-9, "{widest}");
            }
        }
    }

    #[test]
    fn the_operator_takes_its_own_way_between_key_poses_but_not_where_the_path_is_fixed() {
        let dir = std::env::temp_dir().join(format!("suture-way-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let plan = Plan::default_plan();
        let mut s = Session::new(&dir.join("s.mcap"), 5, plan.clone(), SplitMix::new(5)).unwrap();
        let mut planner = MotionPlanner::new(&plan, MotionSettings::default()).unwrap();
        let robot = s.robot.clone();
        let mut ws = robot.workspace();
        let mut state = s.arms_state();
        let mut total = 0;
        for kind in PrimitiveKind::ALL {
            let m = planner.plan(kind, 0, &state).unwrap();
            let traj = Trajectory::from_motion_plan(&m);
            let ways = s.ways(&traj, &m, kind);
            let fixed = FIXED_PATHS.iter().find(|f| f.0 == kind);
            for (a, arm_ways) in ways.iter().enumerate() {
                let base = plan.cell.base(Arm::ALL[a]).to_isometry();
                let other = plan.cell.base(Arm::ALL[1 - a]).to_isometry();
                for w in arm_ways {
                    total += 1;
                    let lift = w.offset_world.z;
                    assert!(
                        (0.2 * WAY_LIFT_M - 1e-12..=WAY_LIFT_M).contains(&lift),
                        "{lift}"
                    );
                    assert!(w.offset_world.xy().norm() <= WAY_SIDE_M + 1e-12);
                    assert!(w.roll_rad.abs() <= WAY_ROLL_RAD);
                    for k in
                        (0..traj.len()).filter(|&k| traj.t_s[k] > w.from_s && traj.t_s[k] < w.to_s)
                    {
                        let mut tip = |arm: usize, iso: &nalgebra::Isometry3<f64>| {
                            iso * suture_planner::to_isometry(
                                robot.forward(traj.q_at(arm, k), &mut ws).unwrap(),
                            )
                        };
                        let gap = (tip(a, &base).translation.vector
                            - tip(1 - a, &other).translation.vector)
                            .norm();
                        assert!(
                            gap >= WAY_APART_M,
                            "{kind:?} arm {a}: tips {gap} m apart on a way"
                        );
                        if let Some((_, from, to, _, _)) = fixed {
                            let at = |what: &str| {
                                m.targets
                                    .iter()
                                    .find(|t| t.arm == Arm::ALL[a] && t.what == what)
                                    .map(|t| t.index)
                            };
                            if let (Some(f0), Some(f1)) = (at(from), at(to)) {
                                assert!(
                                    k <= f0 || k >= f1,
                                    "{kind:?} arm {a}: a way inside {from}..{to}"
                                );
                            }
                        }
                    }
                }
            }
            if kind == PrimitiveKind::Approach {
                assert!(!ways[0].is_empty(), "the approach is made as planned");
            }
            state = MotionPlanner::end_state(&m);
        }
        assert!(total >= 2, "{total} ways over a whole stitch");
        // Cleaning up the test's temp dir; a leftover is harmless.
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// The operator's hand goes through the console and the control loop: a hand that takes
    /// the instrument 0.3 m down from its home pose 0.2 m above the table, over 5 s (slow enough
    /// for the IK to follow), is held by the console at the clearance (the posture assist walks
    /// the arm along the plan instead), and the control loop, which refuses any target inside
    /// the clearance, accepts every target and settles; the approach as planned passes, and the
    /// grasp after it holds the needle the loop loaded.
    #[test]
    fn the_console_holds_a_hand_that_would_hit_the_table() {
        let dir = tempfile::tempdir().unwrap();
        let plan = Plan::default_plan();
        let mut s = Session::new(&dir.path().join("s.mcap"), 5, plan, SplitMix::new(5)).unwrap();
        let state = s.arms_state();
        let mut moved = state.q[0].clone();
        moved[0] += 0.01;
        let traj = Trajectory::new(
            s.robot.dof(),
            vec![0.0, 5.0],
            [
                [state.q[0].clone(), moved].concat(),
                [state.q[1].clone(), state.q[1].clone()].concat(),
            ],
            [vec![state.jaw[0]; 2], vec![state.jaw[1]; 2]],
        );
        let down = Way {
            from_s: 0.0,
            to_s: 5.0,
            offset_world: Vector3::new(0.0, 0.0, -0.3),
            roll_rad: 0.0,
        };
        let kind = PrimitiveKind::Approach;
        let out = s.drive(&traj, &[vec![down], Vec::new()], kind).unwrap();
        assert!(out.is_ok(), "{out:?}");
        assert!(s.assisted > 100, "held {} ticks", s.assisted);
        let text = Failed::Loop(FailReason::Clearance { arm: 0 }).to_string();
        assert!(text.contains("\"reason\":\"clearance\""), "{text}");

        let mut s = Session::new(
            &dir.path().join("t.mcap"),
            5,
            Plan::default_plan(),
            SplitMix::new(5),
        )
        .unwrap();
        for kind in [PrimitiveKind::Approach, PrimitiveKind::Grasp] {
            let result = s.primitive(kind, 0).unwrap();
            assert!(result.is_ok(), "{kind:?}: {result:?}");
        }
        // The needle the loop loaded is in the driver's jaw.
        let world = s.last.world.unwrap();
        assert_eq!(
            world.check.holder,
            Some(s.plan.assignment.driver.index()),
            "{world:?}"
        );
    }

    /// The twist between two poses, integrated the way a teleop target is
    /// ([`Transform::integrate_twist`]), lands on the second pose.
    #[test]
    fn the_hand_twist_integrates_back_to_the_next_pose() {
        let from = Transform::from_xyz_rpy([0.4, -0.1, 0.3], [0.2, -0.4, 1.1]);
        let to = Transform::from_xyz_rpy([0.4003, -0.1002, 0.2999], [0.2015, -0.401, 1.0992]);
        let dt = 1e-3;
        let back = from.integrate_twist(&twist_between(&from, &to, dt), dt);
        assert!((back.translation - to.translation).norm() < 1e-12);
        assert!((back.rotation - to.rotation).norm() < 1e-9);
        assert_eq!(twist_between(&from, &from, dt), [0.0; 6]);
    }

    /// Warping is monotone, starts at 0 and ends at the planned duration; tremor is zero at
    /// both ends of the progress and stays under its amplitude sum.
    #[test]
    fn the_hand_warps_monotonically_and_trembles_only_inside() {
        let mut rng = SplitMix::new(11);
        for _ in 0..50 {
            let h = Hand::draw(&mut rng, 2.0, 0.5);
            assert!(h.duration_s >= 2.0 * (1.0 + h.warp.abs()) * 0.5 / 0.9 - 1e-12);
            let mut prev = -1.0;
            for k in 0..=1000 {
                let t = h.warped(f64::from(k) / 1000.0, 2.0);
                assert!(t >= prev);
                prev = t;
            }
            assert_eq!(h.warped(0.0, 2.0), 0.0);
            assert!((h.warped(1.0, 2.0) - 2.0).abs() < 1e-12);
            for arm in 0..ARMS {
                assert!(h.tremor(arm, 0.37, 0.0).norm() < 1e-15);
                assert!(h.tremor(arm, 0.37, 1.0).norm() < 1e-15);
                assert!(h.tremor(arm, 0.37, 0.5).norm() < 3.0_f64.sqrt() * 3.0 * 1.2e-4);
            }
        }
    }
}
