//! The suturing task state machine: pure, deterministic, no I/O and no clock.
//!
//! Per stitch the primitives run in the order of [`PrimitiveKind::ALL`]: approach the needle
//! on its stand, grasp it (primary), insert, localise the tip, pull out (secondary), hand over
//! (back to the primary), knot (both arms; the thread is cut and the used needle left, so the
//! next stitch starts with a fresh needle on the stand). Homing comes first, once. All of it
//! runs under the CRTK meta-states `disabled`, `enabled`, `paused`, `fault`.
//!
//! The machine does not move anything: [`Task::handle`] answers each [`Event`] with a
//! [`Transition`] whose [`Command`] tells the control loop what to start or stop, or with a
//! [`Rejected`] that lists what would have been accepted. A primitive's effect on the world
//! (who holds the needle) is applied only when the loop reports
//! [`Event::PrimitiveSucceeded`]; an aborted primitive leaves the world as it was, so it can be
//! retried.
//!
//! Outcomes, by event (anything else is rejected and changes nothing):
//!
//! | event | accepted when | result |
//! |---|---|---|
//! | `e_stop` | always | `fault`, e-stop latched, motion stopped |
//! | `e_stop_release` | latched | unlatched, still `fault` |
//! | `reset` | `fault` (unlatched), `paused`, or `enabled` with nothing running | `enabled`, not homed, the current stitch restarts with a fresh needle (after `done`: the whole plan restarts) |
//! | `enable` | `disabled` | `enabled` (not homed) |
//! | `disable` | `enabled`, `paused` | `disabled`, motion stopped, not homed |
//! | `home` | `enabled`, nothing running | homing |
//! | `home_reached` | homing, `enabled` | homed (and, under `go`, the next primitive starts) |
//! | `go` | `enabled`, nothing running, not done | homes if needed, then runs every remaining primitive of every stitch |
//! | `primitive` | `enabled`, homed, nothing running, and it is the next primitive of the current stitch | runs that one primitive |
//! | `primitive_succeeded` | a primitive running, `enabled` | effect applied, next phase (under `go`: started) |
//! | `primitive_failed` | something running, `enabled` | `fault` (unlatched) |
//! | `pause` | `enabled` | `paused`, motion held |
//! | `resume` | `paused` | `enabled`, held motion resumes |
//! | `abort` | something running, `enabled` or `paused` | `enabled`, motion stopped, not applied |
//! | `load` | `disabled` or `enabled`, nothing running | a new plan of `total_stitches`, from its start |

use crate::plan::Arm;
use serde::{Deserialize, Serialize};

/// One motion primitive of a stitch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum PrimitiveKind {
    /// Primary moves to a point above the needle on its stand.
    Approach,
    /// Primary opens, descends, closes on the needle.
    Grasp,
    /// Primary drives the needle through the tissue from insertion to exit.
    Insert,
    /// Locate the needle tip (imaging; no motion in simulation).
    LocalizeTip,
    /// Secondary grasps the tip, primary lets go, secondary follows the arc out.
    PullOut,
    /// Secondary brings the needle to a meeting pose; primary takes it.
    Handover,
    /// Instrument tie with both arms, then the thread is cut.
    Knot,
}

impl PrimitiveKind {
    /// Every primitive in execution order.
    pub const ALL: [PrimitiveKind; 7] = [
        PrimitiveKind::Approach,
        PrimitiveKind::Grasp,
        PrimitiveKind::Insert,
        PrimitiveKind::LocalizeTip,
        PrimitiveKind::PullOut,
        PrimitiveKind::Handover,
        PrimitiveKind::Knot,
    ];

    /// The primitive after this one within a stitch, `None` after the knot.
    pub fn next(self) -> Option<PrimitiveKind> {
        let i = Self::ALL
            .iter()
            .position(|k| *k == self)
            .unwrap_or(Self::ALL.len());
        Self::ALL.get(i + 1).copied()
    }

    /// The snake_case name.
    pub fn as_str(self) -> &'static str {
        match self {
            PrimitiveKind::Approach => "approach",
            PrimitiveKind::Grasp => "grasp",
            PrimitiveKind::Insert => "insert",
            PrimitiveKind::LocalizeTip => "localize_tip",
            PrimitiveKind::PullOut => "pull_out",
            PrimitiveKind::Handover => "handover",
            PrimitiveKind::Knot => "knot",
        }
    }

    /// The arms a primitive's segment belongs to (for recordings and models): the primary
    /// alone until the tip is localised, the secondary alone for the pull-out, both for the
    /// handover and the knot.
    pub fn arms(self) -> &'static [Arm] {
        match self {
            PrimitiveKind::Approach
            | PrimitiveKind::Grasp
            | PrimitiveKind::Insert
            | PrimitiveKind::LocalizeTip => &[Arm::Primary],
            PrimitiveKind::PullOut => &[Arm::Secondary],
            PrimitiveKind::Handover | PrimitiveKind::Knot => &[Arm::Primary, Arm::Secondary],
        }
    }

    fn phase(self) -> Phase {
        match self {
            PrimitiveKind::Approach => Phase::Approach,
            PrimitiveKind::Grasp => Phase::Grasp,
            PrimitiveKind::Insert => Phase::Insert,
            PrimitiveKind::LocalizeTip => Phase::LocalizeTip,
            PrimitiveKind::PullOut => Phase::PullOut,
            PrimitiveKind::Handover => Phase::Handover,
            PrimitiveKind::Knot => Phase::Knot,
        }
    }
}

impl std::fmt::Display for PrimitiveKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Where the task is: not homed (`idle`), `homing`, the primitive running or next, or `done`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Not homed yet.
    Idle,
    /// Moving to the home configuration.
    Homing,
    /// See [`PrimitiveKind::Approach`].
    Approach,
    /// See [`PrimitiveKind::Grasp`].
    Grasp,
    /// See [`PrimitiveKind::Insert`].
    Insert,
    /// See [`PrimitiveKind::LocalizeTip`].
    LocalizeTip,
    /// See [`PrimitiveKind::PullOut`].
    PullOut,
    /// See [`PrimitiveKind::Handover`].
    Handover,
    /// See [`PrimitiveKind::Knot`].
    Knot,
    /// Every stitch is done.
    Done,
}

/// CRTK-style operating state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum MetaState {
    /// Powered off or brakes on; no motion.
    Disabled,
    /// Ready; motion possible.
    Enabled,
    /// Motion held; resume continues it.
    Paused,
    /// E-stop or a failed primitive; needs reset.
    Fault,
}

/// Which arm holds the needle (`none`: on the stand, or not yet picked up).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum NeedleHolder {
    /// No arm holds it.
    None,
    /// The primary arm holds it.
    Primary,
    /// The secondary arm holds it.
    Secondary,
}

/// The closed set of inputs to the machine (JSON: `{"event": "go"}`,
/// `{"event": "primitive", "kind": "insert", "stitch": 3}`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    /// Disabled -> enabled.
    Enable,
    /// Enabled or paused -> disabled.
    Disable,
    /// Start homing.
    Home,
    /// The loop reached the home configuration.
    HomeReached,
    /// Run the whole remaining plan.
    Go,
    /// Run one primitive (must be the next one of the current stitch).
    Primitive {
        /// Which primitive.
        kind: PrimitiveKind,
        /// Which stitch (0-based).
        stitch: usize,
    },
    /// The loop finished the running primitive.
    PrimitiveSucceeded,
    /// The running primitive (or homing) failed.
    PrimitiveFailed,
    /// Hold motion.
    Pause,
    /// Continue held motion.
    Resume,
    /// Stop the running motion without applying it.
    Abort,
    /// Clear a fault (or restart the current stitch).
    Reset,
    /// Emergency stop, accepted in every state.
    EStop,
    /// Unlatch the e-stop (a reset is still needed).
    EStopRelease,
    /// Load a new plan of this many stitches.
    Load {
        /// Number of stitches.
        total_stitches: usize,
    },
}

/// [`Event`] without its fields: what the UI greys out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
#[allow(missing_docs)]
pub enum EventKind {
    Enable,
    Disable,
    Home,
    HomeReached,
    Go,
    Primitive,
    PrimitiveSucceeded,
    PrimitiveFailed,
    Pause,
    Resume,
    Abort,
    Reset,
    EStop,
    EStopRelease,
    Load,
}

impl EventKind {
    /// Every kind.
    pub const ALL: [EventKind; 15] = [
        EventKind::Enable,
        EventKind::Disable,
        EventKind::Home,
        EventKind::HomeReached,
        EventKind::Go,
        EventKind::Primitive,
        EventKind::PrimitiveSucceeded,
        EventKind::PrimitiveFailed,
        EventKind::Pause,
        EventKind::Resume,
        EventKind::Abort,
        EventKind::Reset,
        EventKind::EStop,
        EventKind::EStopRelease,
        EventKind::Load,
    ];
}

impl Event {
    /// The event's kind.
    pub fn kind(&self) -> EventKind {
        match self {
            Event::Enable => EventKind::Enable,
            Event::Disable => EventKind::Disable,
            Event::Home => EventKind::Home,
            Event::HomeReached => EventKind::HomeReached,
            Event::Go => EventKind::Go,
            Event::Primitive { .. } => EventKind::Primitive,
            Event::PrimitiveSucceeded => EventKind::PrimitiveSucceeded,
            Event::PrimitiveFailed => EventKind::PrimitiveFailed,
            Event::Pause => EventKind::Pause,
            Event::Resume => EventKind::Resume,
            Event::Abort => EventKind::Abort,
            Event::Reset => EventKind::Reset,
            Event::EStop => EventKind::EStop,
            Event::EStopRelease => EventKind::EStopRelease,
            Event::Load { .. } => EventKind::Load,
        }
    }
}

impl std::fmt::Display for Event {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Event::Primitive { kind, stitch } => write!(f, "primitive {kind} for stitch {stitch}"),
            Event::Load { total_stitches } => write!(f, "load {total_stitches} stitches"),
            other => {
                let v = serde_json::to_value(other).ok();
                let name = v.as_ref().and_then(|v| v["event"].as_str()).unwrap_or("?");
                f.write_str(name)
            }
        }
    }
}

/// What is moving.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(tag = "activity", rename_all = "snake_case")]
pub enum Activity {
    /// Moving to home.
    Homing,
    /// Executing a primitive.
    Primitive {
        /// Which primitive.
        kind: PrimitiveKind,
        /// For which stitch.
        stitch: usize,
    },
}

/// What the control loop must do after a transition.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(tag = "command", rename_all = "snake_case")]
pub enum Command {
    /// Nothing.
    None,
    /// Start moving both arms to home.
    StartHoming,
    /// Start a primitive's trajectory.
    StartPrimitive {
        /// Which primitive.
        kind: PrimitiveKind,
        /// For which stitch.
        stitch: usize,
    },
    /// Hold the running trajectory where it is.
    Hold,
    /// Continue the held trajectory.
    Resume,
    /// Stop all motion now and drop the running trajectory.
    Stop,
}

/// The whole state of the machine (small and `Copy`; the event log lives in [`Task`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct TaskState {
    meta: MetaState,
    homed: bool,
    running: Option<Activity>,
    auto: bool,
    estop_latched: bool,
    stitch: usize,
    next: PrimitiveKind,
    completed: usize,
    total: usize,
    needle: NeedleHolder,
    needle_in_tissue: bool,
}

/// A snapshot for the API (`GET /api/v1/task`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Status {
    /// Current phase.
    pub phase: Phase,
    /// CRTK meta-state.
    pub meta_state: MetaState,
    /// Current stitch (0-based), `null` when done.
    #[cfg_attr(feature = "openapi", schema(required = true))]
    pub stitch: Option<usize>,
    /// Stitches finished.
    pub completed_stitches: usize,
    /// Stitches in the plan.
    pub total_stitches: usize,
    /// Who holds the needle.
    pub needle_holder: NeedleHolder,
    /// Event kinds accepted now.
    pub allowed: Vec<EventKind>,
    /// The single primitive accepted now, if any.
    #[cfg_attr(feature = "openapi", schema(required = true))]
    pub expected_primitive: Option<Activity>,
    /// What is moving, if anything.
    #[cfg_attr(feature = "openapi", schema(required = true))]
    pub running: Option<Activity>,
    /// Whether `go` is driving the plan.
    pub auto: bool,
    /// Whether the arms have been homed since enabling.
    pub homed: bool,
    /// Whether the e-stop is latched.
    pub estop_latched: bool,
}

/// An accepted event.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Transition {
    /// The event.
    pub event: Event,
    /// Phase before.
    pub from_phase: Phase,
    /// Meta-state before.
    pub from_meta: MetaState,
    /// Phase after.
    pub to_phase: Phase,
    /// Meta-state after.
    pub to_meta: MetaState,
    /// What the control loop must do.
    pub command: Command,
}

/// A refused event: what came, what would have been accepted, and why.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, thiserror::Error)]
#[error("{got} rejected ({reason}); expected one of: {}", list(expected))]
pub struct Rejected {
    /// Events accepted in this state (parameterised ones concrete: the expected primitive).
    pub expected: Vec<Event>,
    /// The event refused.
    pub got: Event,
    /// Why.
    pub reason: &'static str,
}

fn list(events: &[Event]) -> String {
    events
        .iter()
        .map(|e| e.to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

/// One entry of the event log (sequence numbers, no clock).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct LogEntry {
    /// 0, 1, 2, ... over the task's lifetime.
    pub seq: u64,
    /// The event.
    pub event: Event,
    /// Whether it was accepted.
    pub accepted: bool,
    /// Phase after it.
    pub phase: Phase,
    /// Meta-state after it.
    pub meta_state: MetaState,
}

impl TaskState {
    /// A fresh task: disabled, not homed, at the first primitive of stitch 0.
    pub fn new(total_stitches: usize) -> Self {
        Self {
            meta: MetaState::Disabled,
            homed: false,
            running: None,
            auto: false,
            estop_latched: false,
            stitch: 0,
            next: PrimitiveKind::Approach,
            completed: 0,
            total: total_stitches,
            needle: NeedleHolder::None,
            needle_in_tissue: false,
        }
    }

    /// Every stitch done.
    pub fn done(&self) -> bool {
        self.completed >= self.total
    }

    /// The phase.
    pub fn phase(&self) -> Phase {
        if self.running == Some(Activity::Homing) {
            Phase::Homing
        } else if self.done() {
            Phase::Done
        } else if !self.homed {
            Phase::Idle
        } else {
            self.next.phase()
        }
    }

    /// The meta-state.
    pub fn meta_state(&self) -> MetaState {
        self.meta
    }

    /// What is moving.
    pub fn running(&self) -> Option<Activity> {
        self.running
    }

    /// Who holds the needle.
    pub fn needle_holder(&self) -> NeedleHolder {
        self.needle
    }

    /// Whether the needle is through the tissue (after insert, before pull-out).
    pub fn needle_in_tissue(&self) -> bool {
        self.needle_in_tissue
    }

    /// Stitches finished.
    pub fn completed_stitches(&self) -> usize {
        self.completed
    }

    /// Stitches in the plan.
    pub fn total_stitches(&self) -> usize {
        self.total
    }

    /// The current stitch, `None` when done.
    pub fn stitch(&self) -> Option<usize> {
        (!self.done()).then_some(self.stitch)
    }

    /// The next primitive of the current stitch (running or pending).
    pub fn next_primitive(&self) -> PrimitiveKind {
        self.next
    }

    /// Whether `go` is driving the plan.
    pub fn auto(&self) -> bool {
        self.auto
    }

    /// Whether homed.
    pub fn homed(&self) -> bool {
        self.homed
    }

    /// Whether the e-stop is latched.
    pub fn estop_latched(&self) -> bool {
        self.estop_latched
    }

    fn start_next(&mut self) -> Command {
        let a = Activity::Primitive {
            kind: self.next,
            stitch: self.stitch,
        };
        self.running = Some(a);
        Command::StartPrimitive {
            kind: self.next,
            stitch: self.stitch,
        }
    }

    fn apply(&mut self, kind: PrimitiveKind) {
        match kind {
            PrimitiveKind::Approach | PrimitiveKind::LocalizeTip => {}
            PrimitiveKind::Grasp => self.needle = NeedleHolder::Primary,
            PrimitiveKind::Insert => self.needle_in_tissue = true,
            PrimitiveKind::PullOut => {
                self.needle = NeedleHolder::Secondary;
                self.needle_in_tissue = false;
            }
            PrimitiveKind::Handover => self.needle = NeedleHolder::Primary,
            PrimitiveKind::Knot => self.needle = NeedleHolder::None,
        }
        match kind.next() {
            Some(n) => self.next = n,
            None => {
                self.next = PrimitiveKind::Approach;
                self.completed += 1;
                self.stitch += 1;
            }
        }
    }

    fn restart_stitch(&mut self) {
        self.next = PrimitiveKind::Approach;
        self.needle = NeedleHolder::None;
        self.needle_in_tissue = false;
        if self.done() {
            self.stitch = 0;
            self.completed = 0;
        }
    }

    /// The pure transition function: the state after `event` and the command for the loop, or
    /// why the event is refused (the state is then unchanged).
    ///
    /// # Errors
    /// `Err(reason)` when the event is not accepted in this state.
    pub fn next(&self, event: &Event) -> Result<(TaskState, Command), &'static str> {
        use MetaState::{Disabled, Enabled, Fault, Paused};
        let mut s = *self;
        let stop_if_running = |running: Option<Activity>| {
            if running.is_some() {
                Command::Stop
            } else {
                Command::None
            }
        };
        let cmd = match *event {
            Event::EStop => {
                s.meta = Fault;
                s.estop_latched = true;
                s.running = None;
                s.auto = false;
                Command::Stop
            }
            Event::EStopRelease => {
                if !self.estop_latched {
                    return Err("the e-stop is not latched");
                }
                s.estop_latched = false;
                Command::None
            }
            Event::Reset => {
                if self.estop_latched {
                    return Err("release the e-stop first");
                }
                match self.meta {
                    Disabled => return Err("disabled: enable first"),
                    Enabled if self.running.is_some() => {
                        return Err("abort or pause the running motion first");
                    }
                    _ => {}
                }
                s.meta = Enabled;
                s.running = None;
                s.auto = false;
                s.homed = false;
                s.restart_stitch();
                // A paused motion still holds a trajectory: drop it.
                stop_if_running(self.running)
            }
            Event::Enable => {
                if self.meta != Disabled {
                    return Err("only a disabled robot can be enabled");
                }
                s.meta = Enabled;
                Command::None
            }
            Event::Disable => {
                if !matches!(self.meta, Enabled | Paused) {
                    return Err("only an enabled or paused robot can be disabled");
                }
                s.meta = Disabled;
                s.running = None;
                s.auto = false;
                s.homed = false;
                stop_if_running(self.running)
            }
            Event::Home => {
                self.require_ready()?;
                s.running = Some(Activity::Homing);
                Command::StartHoming
            }
            Event::HomeReached => {
                if self.meta != Enabled || self.running != Some(Activity::Homing) {
                    return Err("not homing");
                }
                s.running = None;
                s.homed = true;
                if s.auto && !s.done() {
                    s.start_next()
                } else {
                    s.auto = false;
                    Command::None
                }
            }
            Event::Go => {
                self.require_ready()?;
                if self.done() {
                    return Err("every stitch is done: reset or load a plan");
                }
                s.auto = true;
                if self.homed {
                    s.start_next()
                } else {
                    s.running = Some(Activity::Homing);
                    Command::StartHoming
                }
            }
            Event::Primitive { kind, stitch } => {
                self.require_ready()?;
                if !self.homed {
                    return Err("home first");
                }
                if self.done() {
                    return Err("every stitch is done");
                }
                if kind != self.next || stitch != self.stitch {
                    return Err("not the next primitive of the current stitch");
                }
                s.auto = false;
                s.start_next()
            }
            Event::PrimitiveSucceeded => {
                let Some(Activity::Primitive { kind, .. }) = self.running else {
                    return Err("no primitive is running");
                };
                if self.meta != Enabled {
                    return Err("paused: resume first");
                }
                s.running = None;
                s.apply(kind);
                if s.auto && !s.done() {
                    s.start_next()
                } else {
                    s.auto = false;
                    Command::None
                }
            }
            Event::PrimitiveFailed => {
                if self.running.is_none() {
                    return Err("nothing is running");
                }
                if self.meta != Enabled {
                    return Err("paused: resume first");
                }
                s.meta = Fault;
                s.running = None;
                s.auto = false;
                Command::Stop
            }
            Event::Pause => {
                if self.meta != Enabled {
                    return Err("only an enabled robot can pause");
                }
                s.meta = Paused;
                if self.running.is_some() {
                    Command::Hold
                } else {
                    Command::None
                }
            }
            Event::Resume => {
                if self.meta != Paused {
                    return Err("not paused");
                }
                s.meta = Enabled;
                if self.running.is_some() {
                    Command::Resume
                } else {
                    Command::None
                }
            }
            Event::Abort => {
                if !matches!(self.meta, Enabled | Paused) || self.running.is_none() {
                    return Err("nothing is running");
                }
                s.meta = Enabled;
                s.running = None;
                s.auto = false;
                Command::Stop
            }
            Event::Load { total_stitches } => {
                if !matches!(self.meta, Enabled | Disabled) || self.running.is_some() {
                    return Err("a plan can be loaded only when disabled or enabled and idle");
                }
                s.total = total_stitches;
                s.stitch = 0;
                s.completed = 0;
                s.auto = false;
                s.restart_stitch();
                Command::None
            }
        };
        Ok((s, cmd))
    }

    fn require_ready(&self) -> Result<(), &'static str> {
        match self.meta {
            MetaState::Enabled if self.running.is_none() => Ok(()),
            MetaState::Enabled => Err("busy: one motion at a time"),
            MetaState::Paused => Err("paused: no motion until resume"),
            MetaState::Fault => Err("fault: no motion until reset"),
            MetaState::Disabled => Err("disabled: enable first"),
        }
    }

    /// Candidate events: every fieldless event, the expected primitive, and a reload of the
    /// same plan size.
    fn candidates(&self) -> [Event; 15] {
        [
            Event::Enable,
            Event::Disable,
            Event::Home,
            Event::HomeReached,
            Event::Go,
            Event::Primitive {
                kind: self.next,
                stitch: self.stitch,
            },
            Event::PrimitiveSucceeded,
            Event::PrimitiveFailed,
            Event::Pause,
            Event::Resume,
            Event::Abort,
            Event::Reset,
            Event::EStop,
            Event::EStopRelease,
            Event::Load {
                total_stitches: self.total,
            },
        ]
    }

    /// The events accepted now, parameterised ones concrete (the expected primitive; `load`
    /// with the current plan size, though any size is accepted).
    pub fn allowed(&self) -> Vec<Event> {
        self.candidates()
            .into_iter()
            .filter(|e| self.next(e).is_ok())
            .collect()
    }

    /// The event kinds accepted now (what the UI leaves enabled).
    pub fn allowed_kinds(&self) -> Vec<EventKind> {
        self.allowed().iter().map(Event::kind).collect()
    }

    /// The API snapshot.
    pub fn status(&self) -> Status {
        let expected_primitive = self.allowed().into_iter().find_map(|e| match e {
            Event::Primitive { kind, stitch } => Some(Activity::Primitive { kind, stitch }),
            _ => None,
        });
        Status {
            phase: self.phase(),
            meta_state: self.meta,
            stitch: self.stitch(),
            completed_stitches: self.completed,
            total_stitches: self.total,
            needle_holder: self.needle,
            allowed: self.allowed_kinds(),
            expected_primitive,
            running: self.running,
            auto: self.auto,
            homed: self.homed,
            estop_latched: self.estop_latched,
        }
    }
}

/// The task state machine with its event log.
///
/// ```
/// use suture_planner::{Command, Event, MetaState, Phase, PrimitiveKind, Task};
/// let mut task = Task::new(1);
/// task.handle(Event::Enable)?;
/// assert_eq!(task.handle(Event::Go)?.command, Command::StartHoming);
/// let t = task.handle(Event::HomeReached)?;
/// assert_eq!(t.command, Command::StartPrimitive { kind: PrimitiveKind::Approach, stitch: 0 });
/// // One primitive at a time: a second one is refused and the refusal says what fits.
/// let err = task.handle(Event::Home).unwrap_err();
/// assert!(err.expected.contains(&Event::PrimitiveSucceeded));
/// for _ in 0..7 {
///     task.handle(Event::PrimitiveSucceeded)?;
/// }
/// assert_eq!(task.state().phase(), Phase::Done);
/// assert_eq!(task.state().meta_state(), MetaState::Enabled);
/// # Ok::<(), suture_planner::Rejected>(())
/// ```
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Task {
    state: TaskState,
    log: Vec<LogEntry>,
    seq: u64,
}

impl Task {
    /// A fresh task for a plan of `total_stitches`.
    pub fn new(total_stitches: usize) -> Self {
        Self {
            state: TaskState::new(total_stitches),
            log: Vec::new(),
            seq: 0,
        }
    }

    /// The current state.
    pub fn state(&self) -> &TaskState {
        &self.state
    }

    /// The event log, oldest first (rejections included).
    pub fn log(&self) -> &[LogEntry] {
        &self.log
    }

    /// Empties the log (sequence numbers keep counting).
    pub fn clear_log(&mut self) {
        self.log.clear();
    }

    /// Events accepted now.
    pub fn allowed(&self) -> Vec<Event> {
        self.state.allowed()
    }

    /// The API snapshot.
    pub fn status(&self) -> Status {
        self.state.status()
    }

    /// Feeds one event.
    ///
    /// # Errors
    /// [`Rejected`] when the event is not accepted now; the state is unchanged (the rejection
    /// is logged).
    pub fn handle(&mut self, event: Event) -> Result<Transition, Rejected> {
        let from = self.state;
        let result = from.next(&event);
        let accepted = result.is_ok();
        let out = match result {
            Ok((to, command)) => {
                self.state = to;
                Ok(Transition {
                    event,
                    from_phase: from.phase(),
                    from_meta: from.meta,
                    to_phase: to.phase(),
                    to_meta: to.meta,
                    command,
                })
            }
            Err(reason) => Err(Rejected {
                expected: from.allowed(),
                got: event,
                reason,
            }),
        };
        self.log.push(LogEntry {
            seq: self.seq,
            event,
            accepted,
            phase: self.state.phase(),
            meta_state: self.state.meta,
        });
        self.seq += 1;
        out
    }
}

#[cfg(test)]
mod tests;
