//! The supervisor: one tokio task that owns the planner's task state machine
//! ([`suture_planner::Task`]), the current plan and its [`MotionPlanner`], and turns the
//! machine's commands into control-loop commands.
//!
//! - Handlers send it [`Request`]s (an event, or a plan to load) and await the outcome.
//! - A `StartHoming`/`StartPrimitive` command plans the motion on a blocking worker (IK is too
//!   slow for an async task), validates the trajectory (limits, velocity) and hands it to the
//!   loop; the loop's `Completed`/`Failed` events come back as `home_reached`,
//!   `primitive_succeeded` or `primitive_failed`, so `go` runs every stitch of the plan.
//! - Status snapshots go out through a `watch` (read by `GET /api/v1/task` without waiting on
//!   this task); transitions and loop events through a `broadcast` (the WebSocket stream).
//!
//! The e-stop does not wait for this task: the handler sets the loop's atomic flag first
//! ([`ControlHandle::estop`]) and then tells the state machine.
//!
//! Executing a primitive: the planner's geometric motion is the reference `q_ref`; when the
//! model registry holds a model for the primitive and an arm, it generates `q_LfD` on the
//! reference's normalised times for the stitch's condition (insertion and exit points). The
//! learned trajectory is validated (finite, limits, velocity) and blended with the reference
//! by (32)-(33) in the loop; a learned path faster than the velocity limits on the planned
//! clock slows the whole motion down uniformly (up to [`MAX_TIME_SCALE`]), and a model that
//! still fails validation is dropped for the geometric fallback. After the loop reports completion, the success check compares where the arms
//! settled with the reference's end and then asks the simulated world
//! ([`suture_control::WorldCheck`], taken in the tick the arms settled) whether the primitive did
//! its job before the state machine hears `primitive_succeeded`:
//! - grasp: the needle is attached to the driver's jaw;
//! - insert: the tip entered within [`ENTRY_TOLERANCE_M`] of the planned insertion point and
//!   left within it of the planned exit point, the driver still holding the needle;
//! - localize_tip: the tip was imaged (visible, i.e. out of the tissue), see
//!   [`suture_control::Command::ImageTip`];
//! - pull_out: the receiver holds the needle by its tip half and the needle is clear of the
//!   tissue;
//! - handover: the driver holds the needle, the receiver does not;
//! - knot: the thread's head made at least `knot_loops - 0.25` loops around the receiver's jaw
//!   and, after the receiver took the free end, the ends were pulled [`KNOT_PULL_M`] apart.
//!
//! A failed check is a `primitive_failed` with the reason in `last_error`. Each stitch's
//! measured entry/exit points, their errors and the imaging error are kept in
//! [`TaskView::stitch_results`]. A fresh needle is placed on the stand before every approach
//! ([`suture_control::Command::LoadNeedle`]: interrupted sutures, one needle each).
//!
//! Persistence: every `go` run is a row in the [`Store`] (plan, outcome) and is recorded to
//! MCAP by the recorder thread (a run started while a demonstration records goes into that
//! recording); task transitions and primitive start/end/abort events go to the recorder.

use std::path::PathBuf;
use std::sync::Arc;

use serde::Serialize;
use suture_control::{
    ARMS, BackendError, BlendLaw, Command, ControlHandle, KEY_SCALE_RAD, LoopEvent, RobotBackend,
    SceneLayout, Telemetry, TipImage, Trajectory, WorldCheck,
};
use suture_lfd::{Registry, TrajectoryModel};
use suture_planner::{
    Activity, Arm, ArmsState, CellClearance, ClearancePolicy, Command as TaskCommand, Event,
    MetaState, MotionPlanner, MotionSettings, Phase, Plan, PrimitiveKind, Rejected, Status, Task,
    Transition,
};
use suture_recordings::{PrimitiveEvent, PrimitiveEventKind, TaskTransition};
use tokio::sync::{broadcast, mpsc, oneshot, watch};

use crate::recorder::RecorderHandle;
use crate::store::Store;

/// `k` of the (33) blend weight for learned trajectories (w(0) = tanh(k/2) = 0.05).
pub const BLEND_K: f64 = 0.1;
/// Success check: largest joint distance (rad) of a settled arm from the reference's end.
pub const SUCCESS_TOLERANCE_RAD: f64 = 0.05;
/// Insert check: largest distance of the measured entry (exit) point from the planned
/// insertion (exit) point (m).
pub const ENTRY_TOLERANCE_M: f64 = 2e-3;
/// Insert: the largest tip speed (m/s). The planner times every motion by the joint velocity
/// limits only, which lets a short Cartesian descent onto the insertion point run at 0.8 m/s
/// and overshoot into the tissue by millimetres; the insert is re-timed so that neither tip
/// moves faster than this ([`limit_tip_speed`]), a careful speed for entering tissue.
pub const CONTACT_SPEED_M_S: f64 = 0.02;
/// Insert: the largest tip rotation speed (rad/s), see [`CONTACT_SPEED_M_S`].
pub const CONTACT_ANGULAR_SPEED_RAD_S: f64 = 0.5;
/// Knot check: how far the thread ends must be pulled apart after the free end is taken (m).
pub const KNOT_PULL_M: f64 = 0.01;

/// What the world measured for one stitch (world frame, m).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct StitchResult {
    /// Where the tip entered the tissue.
    pub entry_m: Option<[f64; 3]>,
    /// Where it left it.
    pub exit_m: Option<[f64; 3]>,
    /// Distance of the entry from the planned insertion point.
    pub entry_error_m: Option<f64>,
    /// Distance of the exit from the planned exit point.
    pub exit_error_m: Option<f64>,
    /// The imaged tip (localize_tip).
    pub imaged_tip_m: Option<[f64; 3]>,
    /// Distance of the imaged tip from the true tip.
    pub imaging_error_m: Option<f64>,
    /// Loops of the knot around the other jaw.
    pub knot_loops: Option<f64>,
    /// How far the knot was pulled (m).
    pub knot_pull_m: Option<f64>,
}

/// Where an arm's motion came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    /// The planner's geometric motion only.
    Geometric,
    /// A learned model blended with the geometric reference.
    Model,
}

/// What the API shows for the task (`GET /api/v1/task`): the machine's status plus the run.
#[derive(Debug, Clone, Serialize)]
pub struct TaskView {
    /// The state machine's snapshot.
    #[serde(flatten)]
    pub status: Status,
    /// The current (or last) `go` run.
    pub run_id: Option<u64>,
    /// How the last run ended (`completed`, `failed`, `aborted`), `null` while running.
    pub run_outcome: Option<&'static str>,
    /// The last planning or execution error, if any.
    pub last_error: Option<String>,
    /// Per stitch of the current plan, what the world measured in the last run (or single
    /// primitives) so far.
    pub stitch_results: Vec<StitchResult>,
}

/// Events for the WebSocket stream.
// `Loop` carries the loop's fixed-size event as it is (a few hundred bytes, a few per second).
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ServerEvent {
    /// The state machine accepted an event.
    Transition {
        /// The transition.
        transition: Transition,
    },
    /// The control loop reported something.
    Loop {
        /// The loop event.
        event: LoopEvent,
    },
    /// Planning a motion failed.
    PlanningFailed {
        /// What was being planned.
        activity: Activity,
        /// Why.
        message: String,
    },
    /// A `go` run ended.
    RunFinished {
        /// The run.
        run_id: u64,
        /// `completed`, `failed` or `aborted`.
        outcome: &'static str,
    },
    /// A new plan was loaded.
    PlanLoaded {
        /// Its stitches.
        stitches: usize,
    },
    /// A motion was handed to the control loop.
    Executing {
        /// What.
        activity: Activity,
        /// Per arm (primary, secondary): geometric or model.
        sources: [Source; ARMS],
        /// Models that were available but refused (validation), with the reason.
        refused_models: Vec<String>,
        /// How much slower than planned the motion runs (1: as planned; above 1: a learned
        /// path was faster than the velocity limits allow on the planned clock).
        time_scale: f64,
        /// Per arm, the mean blend weight w (33) the motion is expected to run with (the
        /// blend rolled out along the trajectory as if the arm followed each command; 1 alone);
        /// `null` for an arm on the plan.
        mean_w: [Option<f64>; ARMS],
        /// Models whose condition lies outside the range they were trained on, with the field:
        /// those arms run on the plan.
        outside_training_range: Vec<String>,
    },
    /// A run's or demonstration's recording finished.
    RecordingFinished {
        /// Recording id.
        recording_id: i64,
        /// `complete` or `failed`.
        status: &'static str,
    },
}

/// Builds a robot backend laid out as a plan's cell, calibration and tissue say. The simulator
/// has one; a backend whose bases cannot move (a real robot) has none, and a plan with another
/// cell layout is refused.
#[derive(Clone)]
pub struct CellBuilder(
    #[allow(clippy::type_complexity)]
    pub  Arc<dyn Fn(&Plan) -> Result<Box<dyn RobotBackend>, BackendError> + Send + Sync>,
);

impl std::fmt::Debug for CellBuilder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("CellBuilder")
    }
}

/// Whether two plans lay out the cell differently: robot, bases, calibration (the tissue
/// surface height is its origin's z) or tissue pad.
pub fn cell_differs(a: &Plan, b: &Plan) -> bool {
    a.cell != b.cell || a.calibration != b.calibration || a.tissue != b.tissue
}

/// The control loop's clearance check for `plan`'s cell (`None`, logged, when it cannot be
/// built: validation refuses such a plan before it gets here).
pub fn clearance_for(plan: &Plan) -> Option<Box<CellClearance>> {
    match CellClearance::new(plan, ClearancePolicy::default()) {
        Ok(c) => Some(Box::new(c)),
        Err(e) => {
            tracing::error!(error = %e, "no clearance model for the cell");
            None
        }
    }
}

/// What the supervisor needs besides the plan and the loop.
#[derive(Debug, Clone)]
pub struct Deps {
    /// Rebuilds the cell for a plan with another layout (`None`: the cell cannot change).
    pub cell_builder: Option<CellBuilder>,
    /// The database.
    pub store: Arc<Store>,
    /// The recording thread.
    pub recorder: RecorderHandle,
    /// Learned models.
    pub registry: Arc<Registry>,
    /// Where recordings go.
    pub recordings_dir: PathBuf,
    /// `k` of the (33) blend weight for learned motions ([`BLEND_K`] unless told otherwise).
    pub blend_k: f64,
    /// How learned models run (`suture serve --lfd`).
    pub lfd: LfdMode,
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

/// An accepted request.
#[derive(Debug, Clone)]
pub struct Accepted {
    /// The transition.
    pub transition: Transition,
    /// The run started by `go`.
    pub run_id: Option<u64>,
}

/// A refused request: the machine's refusal and the status it was refused in.
#[derive(Debug, Clone)]
pub struct Refusal {
    /// What the machine said.
    pub rejected: Rejected,
    /// The status at the time.
    pub status: Box<Status>,
}

/// A request to the supervisor.
#[derive(Debug)]
pub enum Request {
    /// Feed an event to the state machine.
    Event {
        /// The event.
        event: Event,
        /// The outcome.
        reply: oneshot::Sender<Result<Accepted, Refusal>>,
    },
    /// Load a (validated) plan.
    Load {
        /// The plan.
        plan: Box<Plan>,
        /// The outcome.
        reply: oneshot::Sender<Result<Accepted, Refusal>>,
    },
}

/// The supervisor is gone (server shutting down).
#[derive(Debug, Clone, Copy, thiserror::Error)]
#[error("the supervisor has stopped")]
pub struct Gone;

/// The handlers' side of the supervisor.
#[derive(Debug, Clone)]
pub struct SupervisorHandle {
    tx: mpsc::Sender<Request>,
    /// Latest task view.
    pub status: watch::Receiver<TaskView>,
    /// The current plan.
    pub plan: watch::Receiver<Arc<Plan>>,
    /// Transitions and loop events.
    pub events: broadcast::Sender<ServerEvent>,
}

impl SupervisorHandle {
    /// Feeds one event and waits for the outcome.
    ///
    /// # Errors
    /// [`Gone`] when the supervisor has stopped.
    pub async fn event(&self, event: Event) -> Result<Result<Accepted, Refusal>, Gone> {
        let (reply, rx) = oneshot::channel();
        self.tx
            .send(Request::Event { event, reply })
            .await
            .map_err(|_| Gone)?;
        rx.await.map_err(|_| Gone)
    }

    /// Loads a plan and waits for the outcome.
    ///
    /// # Errors
    /// [`Gone`] when the supervisor has stopped.
    pub async fn load(&self, plan: Plan) -> Result<Result<Accepted, Refusal>, Gone> {
        let (reply, rx) = oneshot::channel();
        self.tx
            .send(Request::Load {
                plan: Box::new(plan),
                reply,
            })
            .await
            .map_err(|_| Gone)?;
        rx.await.map_err(|_| Gone)
    }
}

struct Prepared {
    trajectory: Box<Trajectory>,
    sources: [Source; ARMS],
    refused_models: Vec<String>,
    time_scale: f64,
    mean_w: [Option<f64>; ARMS],
    outside_training_range: Vec<String>,
}

enum Internal {
    Planned {
        token: u64,
        generation: u64,
        planner: Box<MotionPlanner>,
        result: Result<Prepared, String>,
    },
}

struct Current {
    id: u64,
    activity: Activity,
}

struct Supervisor {
    task: Task,
    plan: Arc<Plan>,
    planner: Option<Box<MotionPlanner>>,
    generation: u64,
    settings: MotionSettings,
    control: ControlHandle,
    telemetry: watch::Receiver<Telemetry>,
    status_tx: watch::Sender<TaskView>,
    plan_tx: watch::Sender<Arc<Plan>>,
    events: broadcast::Sender<ServerEvent>,
    internal_tx: mpsc::UnboundedSender<Internal>,
    pending: Option<(u64, Activity)>,
    current: Option<Current>,
    deferred: Option<Event>,
    next_token: u64,
    next_exec: u64,
    next_run: u64,
    run: Option<u64>,
    run_outcome: Option<&'static str>,
    run_recording: Option<i64>,
    last_error: Option<String>,
    results: Vec<StitchResult>,
    image: Option<TipImage>,
    /// Both arms as the loop reported them when our last trajectory settled; cleared by any
    /// loop event after which they may have moved. The next motion starts here, not at the
    /// telemetry watch (which can lag the loop by many ticks on a busy machine).
    settled: Option<ArmsState>,
    deps: Deps,
}

/// Starts the supervisor for `plan`, enables the robot, and returns its handle.
///
/// # Errors
/// The plan's robot model is unknown.
pub fn spawn(
    plan: Plan,
    settings: MotionSettings,
    control: ControlHandle,
    telemetry: watch::Receiver<Telemetry>,
    loop_events: mpsc::UnboundedReceiver<LoopEvent>,
    deps: Deps,
) -> Result<SupervisorHandle, suture_planner::Error> {
    let planner = MotionPlanner::new(&plan, settings)?;
    let next_run = match deps.store.next_run_id() {
        Ok(id) => id.max(1) as u64,
        Err(e) => {
            tracing::error!(error = %e, "reading the last run id");
            1
        }
    };
    let mut task = Task::new(plan.stitches.len());
    // The simulated cell is powered on at start: enabled, not homed.
    let _ = task.handle(Event::Enable);
    task.clear_log();
    let results = vec![StitchResult::default(); plan.stitches.len()];
    let view = TaskView {
        status: task.status(),
        run_id: None,
        run_outcome: None,
        last_error: None,
        stitch_results: results.clone(),
    };
    let (status_tx, status_rx) = watch::channel(view);
    let plan = Arc::new(plan);
    let (plan_tx, plan_rx) = watch::channel(plan.clone());
    let (events, _) = broadcast::channel(1024);
    let (tx, rx) = mpsc::channel(64);
    let (internal_tx, internal_rx) = mpsc::unbounded_channel();
    let sup = Supervisor {
        task,
        plan,
        planner: Some(Box::new(planner)),
        generation: 0,
        settings,
        control,
        telemetry,
        status_tx,
        plan_tx,
        events: events.clone(),
        internal_tx,
        pending: None,
        current: None,
        deferred: None,
        settled: None,
        next_token: 1,
        next_exec: 1,
        next_run,
        run: None,
        run_outcome: None,
        run_recording: None,
        last_error: None,
        results,
        image: None,
        deps,
    };
    tokio::spawn(sup.run(rx, loop_events, internal_rx));
    Ok(SupervisorHandle {
        tx,
        status: status_rx,
        plan: plan_rx,
        events,
    })
}

impl Supervisor {
    async fn run(
        mut self,
        mut requests: mpsc::Receiver<Request>,
        mut loop_events: mpsc::UnboundedReceiver<LoopEvent>,
        mut internal: mpsc::UnboundedReceiver<Internal>,
    ) {
        loop {
            tokio::select! {
                req = requests.recv() => match req {
                    Some(req) => self.on_request(req),
                    None => break,
                },
                Some(ev) = loop_events.recv() => self.on_loop_event(ev),
                Some(msg) = internal.recv() => self.on_internal(msg),
            }
        }
    }

    fn publish(&self) {
        self.status_tx.send_replace(TaskView {
            status: self.task.status(),
            run_id: self.run,
            run_outcome: self.run_outcome,
            last_error: self.last_error.clone(),
            stitch_results: self.results.clone(),
        });
    }

    fn refusal(&self, rejected: Rejected) -> Refusal {
        Refusal {
            rejected,
            status: Box::new(self.task.status()),
        }
    }

    fn on_request(&mut self, req: Request) {
        match req {
            Request::Event { event, reply } => {
                let out = self.feed(event);
                let out = match out {
                    Ok(transition) => {
                        let run_id = if event == Event::Go {
                            // `go` was accepted (and auto mode entered) by `feed`; the run's
                            // bookkeeping starts now.
                            let id = self.next_run;
                            self.next_run += 1;
                            self.run = Some(id);
                            self.run_outcome = None;
                            self.results = vec![StitchResult::default(); self.plan.stitches.len()];
                            self.begin_run(id);
                            self.publish();
                            Some(id)
                        } else {
                            None
                        };
                        Ok(Accepted { transition, run_id })
                    }
                    Err(r) => Err(self.refusal(r)),
                };
                let _ = reply.send(out);
            }
            Request::Load { plan, reply } => {
                let out = self.load(*plan);
                let _ = reply.send(out);
            }
        }
    }

    fn load_refusal(&self, plan: &Plan, reason: &'static str) -> Refusal {
        self.refusal(Rejected {
            expected: self.task.allowed(),
            got: Event::Load {
                total_stitches: plan.stitches.len(),
            },
            reason,
        })
    }

    /// A new backend for `plan` when its cell differs from the running one's (`None` when it
    /// does not), or the refusal: another robot model, a backend that cannot move its bases,
    /// an arm under teleoperation.
    fn rebuilt_cell(&mut self, plan: &Plan) -> Result<Option<Box<dyn RobotBackend>>, Refusal> {
        if !cell_differs(plan, &self.plan) {
            return Ok(None);
        }
        if plan.cell.robot != self.plan.cell.robot {
            return Err(self.load_refusal(
                plan,
                "the plan's robot model differs from the running cell's: the cell's robot is fixed when the server starts",
            ));
        }
        let Some(builder) = self.deps.cell_builder.clone() else {
            return Err(self.load_refusal(
                plan,
                "this robot cannot move its bases or tissue: the plan's cell, calibration and tissue must match the running cell's",
            ));
        };
        if self.telemetry.borrow().teleop.iter().any(|t| *t) {
            return Err(self.load_refusal(
                plan,
                "teleoperation is active: release both arms before loading a plan with another cell layout",
            ));
        }
        if self.pending.is_some() || self.current.is_some() {
            return Err(self.load_refusal(
                plan,
                "a motion is running: a plan with another cell layout can be loaded only when idle",
            ));
        }
        match (builder.0)(plan) {
            Ok(b) => Ok(Some(b)),
            Err(e) => {
                self.last_error = Some(format!("building the cell for the plan: {e}"));
                Err(self.load_refusal(plan, "the cell for the plan could not be built"))
            }
        }
    }

    fn load(&mut self, plan: Plan) -> Result<Accepted, Refusal> {
        let planner = match MotionPlanner::new(&plan, self.settings) {
            Ok(p) => p,
            Err(e) => {
                self.last_error = Some(e.to_string());
                return Err(self.load_refusal(&plan, "the plan's robot model is unknown"));
            }
        };
        let rebuilt = self.rebuilt_cell(&plan)?;
        let transition = self
            .feed(Event::Load {
                total_stitches: plan.stitches.len(),
            })
            .map_err(|r| self.refusal(r))?;
        if let Some(backend) = rebuilt {
            // The loop takes it before any later command (commands run in order), so the next
            // motion starts at the new cell's home.
            tracing::info!("the plan lays out the cell differently: rebuilding the cell");
            self.send(Command::Replace(backend));
            self.send(Command::SetClearance(clearance_for(&plan)));
            self.settled = Some(planner.home_state());
        }
        self.generation += 1;
        self.planner = Some(Box::new(planner));
        let _ = self.events.send(ServerEvent::PlanLoaded {
            stitches: plan.stitches.len(),
        });
        self.results = vec![StitchResult::default(); plan.stitches.len()];
        self.plan = Arc::new(plan);
        self.plan_tx.send_replace(self.plan.clone());
        Ok(Accepted {
            transition,
            run_id: None,
        })
    }

    /// Feeds the machine, dispatches the command, tracks the run, publishes.
    fn feed(&mut self, event: Event) -> Result<Transition, Rejected> {
        let out = self.task.handle(event);
        self.task.clear_log();
        if let Ok(t) = &out {
            // The new state first, so a client reacting to the event reads it.
            self.publish();
            let _ = self.events.send(ServerEvent::Transition { transition: *t });
            self.record_transition(t);
            match event {
                Event::EStopRelease => self.control.clear_estop(),
                Event::Reset => {
                    let _ = self.control.send(Command::ReleaseBrakes);
                    self.last_error = None;
                }
                _ => {}
            }
            self.dispatch(t.command);
            if event == Event::Resume
                && let Some(deferred) = self.deferred.take()
            {
                let _ = self.feed(deferred);
            }
            self.track_run();
        }
        self.publish();
        out
    }

    fn track_run(&mut self) {
        let Some(run) = self.run else { return };
        if self.run_outcome.is_some() {
            return;
        }
        let s = self.task.state();
        if s.auto() {
            return;
        }
        let outcome = if s.phase() == Phase::Done {
            "completed"
        } else if s.meta_state() == MetaState::Fault {
            "failed"
        } else {
            "aborted"
        };
        self.run_outcome = Some(outcome);
        self.publish();
        let _ = self.events.send(ServerEvent::RunFinished {
            run_id: run,
            outcome,
        });
        let completed = self.task.status().completed_stitches;
        if let Err(e) =
            self.deps
                .store
                .run_finished(run as i64, outcome, completed, self.last_error.as_deref())
        {
            tracing::error!(run, error = %e, "recording the run's outcome");
        }
        if let Some(rec) = self.run_recording.take() {
            let rx = self.deps.recorder.end(rec);
            let store = self.deps.store.clone();
            let events = self.events.clone();
            tokio::spawn(async move {
                finish_recording(rec, rx, &store, &events).await;
            });
        }
    }

    /// Persists a started run and starts its recording.
    fn begin_run(&mut self, id: u64) {
        let plan_json = serde_json::to_string(&*self.plan).unwrap_or_default();
        let store = &self.deps.store;
        if let Err(e) = store.run_started(id as i64, self.plan.stitches.len(), &plan_json) {
            tracing::error!(run = id, error = %e, "recording the run start");
        }
        let name = format!("run-{id}");
        let file = format!("{name}-{}.mcap", crate::store::now_ms());
        let rec = match store.recording_started("run", &name, &file, Some(id as i64)) {
            Ok(rec) => rec,
            Err(e) => {
                tracing::error!(run = id, error = %e, "registering the run's recording");
                return;
            }
        };
        let info = crate::recorder::info(
            self.control.robot.name(),
            "conventional",
            Some(plan_json),
            "run",
        );
        let rx = self
            .deps
            .recorder
            .begin(rec, self.deps.recordings_dir.join(&file), info);
        self.run_recording = Some(rec);
        let store = store.clone();
        tokio::spawn(async move {
            let linked = match rx.await {
                Ok(Ok(())) => Some(rec),
                // A demonstration is recording: the run goes into it.
                Ok(Err(crate::recorder::RecorderError::Busy(active))) => {
                    let _ = store.recording_finished(rec, "merged", 0, 0, 0);
                    Some(active)
                }
                Ok(Err(e)) => {
                    tracing::error!(run = id, error = %e, "starting the run's recording");
                    let _ = store.recording_finished(rec, "failed", 0, 0, 0);
                    None
                }
                Err(_) => None,
            };
            if let Some(r) = linked
                && let Err(e) = store.set_run_recording(id as i64, r)
            {
                tracing::error!(run = id, error = %e, "linking the run's recording");
            }
        });
    }

    fn record_transition(&self, t: &Transition) {
        let name = |v: serde_json::Value| v.as_str().unwrap_or("?").to_owned();
        let state = |p: Phase, m: MetaState| {
            format!(
                "{}/{}",
                name(serde_json::to_value(p).unwrap_or_default()),
                name(serde_json::to_value(m).unwrap_or_default())
            )
        };
        let event = serde_json::to_value(t.event)
            .ok()
            .and_then(|v| v.get("event").and_then(|e| e.as_str()).map(str::to_owned))
            .unwrap_or_else(|| "?".to_owned());
        self.deps.recorder.task(TaskTransition {
            t_ns: 0,
            from_state: state(t.from_phase, t.from_meta),
            to_state: state(t.to_phase, t.to_meta),
            event,
            stitch_index: self.task.status().stitch.map_or(-1, |s| s as i32),
        });
    }

    fn record_primitive(&self, activity: Activity, kind: PrimitiveEventKind) {
        let Activity::Primitive { kind: p, stitch } = activity else {
            return;
        };
        // The same conditions as generated demonstrations, so a run's recording is training
        // data like any demonstration.
        for arm in arms_of(p) {
            let condition = crate::demo::condition_json(&self.plan, stitch, Some(p));
            self.deps.recorder.primitive(PrimitiveEvent {
                t_ns: 0,
                primitive: p.as_str().to_owned(),
                arm: match arm {
                    Arm::Primary => suture_recordings::Arm::Primary,
                    Arm::Secondary => suture_recordings::Arm::Secondary,
                },
                kind,
                stitch_index: stitch as i32,
                condition_json: condition,
            });
        }
    }

    fn dispatch(&mut self, cmd: TaskCommand) {
        match cmd {
            TaskCommand::None => {}
            TaskCommand::StartHoming => self.start(Activity::Homing),
            TaskCommand::StartPrimitive { kind, stitch } => {
                self.start(Activity::Primitive { kind, stitch })
            }
            TaskCommand::Hold => self.send(Command::Hold),
            TaskCommand::Resume => self.send(Command::Resume),
            TaskCommand::Stop => {
                self.pending = None;
                if let Some(c) = self.current.take() {
                    self.record_primitive(c.activity, PrimitiveEventKind::Abort);
                }
                self.deferred = None;
                self.send(Command::Stop);
            }
        }
    }

    fn send(&self, cmd: Command) {
        let stop = matches!(cmd, Command::Stop | Command::Hold);
        if let Err(e) = self.control.send(cmd) {
            tracing::error!(error = %e, "control command not delivered");
            if stop {
                // A stop that cannot be queued becomes an e-stop: never keep moving.
                self.control.estop();
            }
        }
    }

    /// Where the next motion starts: the arms as our last trajectory settled, when nothing may
    /// have moved them since, else the latest telemetry frame.
    fn arms_state(&self) -> ArmsState {
        if let Some(s) = &self.settled {
            return s.clone();
        }
        let t = self.telemetry.borrow();
        ArmsState {
            q: [t.arms[0].q().to_vec(), t.arms[1].q().to_vec()],
            jaw: [t.arms[0].jaw, t.arms[1].jaw],
        }
    }

    fn start(&mut self, activity: Activity) {
        let Some(mut planner) = self.planner.take() else {
            self.planning_failed(activity, "the motion planner is busy".to_owned());
            return;
        };
        let start = self.arms_state();
        let token = self.next_token;
        self.next_token += 1;
        self.pending = Some((token, activity));
        let generation = self.generation;
        let robot = self.control.robot.clone();
        let tx = self.internal_tx.clone();
        let registry = self.deps.registry.clone();
        let blend_k = self.deps.blend_k;
        let lfd = self.deps.lfd;
        let plan_now = self.plan.clone();
        tokio::task::spawn_blocking(move || {
            let plan = match activity {
                Activity::Homing => Ok(planner.home(&start)),
                Activity::Primitive { kind, stitch } => planner.plan(kind, stitch, &start),
            };
            let result = plan.map_err(|e| e.to_string()).and_then(|m| {
                let mut t = Trajectory::from_motion_plan(&m);
                if let Activity::Primitive {
                    kind: PrimitiveKind::Insert,
                    ..
                } = activity
                {
                    limit_tip_speed(&mut planner, &mut t)?;
                }
                t.validate(&robot)
                    .map_err(|e| format!("the planned trajectory was refused: {e}"))?;
                let keys = key_poses(&m);
                Ok(prepare(
                    t,
                    activity,
                    &plan_now,
                    &registry,
                    &robot,
                    &start,
                    Blending {
                        k: blend_k,
                        mode: lfd,
                    },
                    &keys,
                ))
            });
            let _ = tx.send(Internal::Planned {
                token,
                generation,
                planner,
                result,
            });
        });
    }

    fn planning_failed(&mut self, activity: Activity, message: String) {
        tracing::warn!(?activity, %message, "planning failed");
        let _ = self.events.send(ServerEvent::PlanningFailed {
            activity,
            message: message.clone(),
        });
        self.last_error = Some(message);
        let _ = self.feed(Event::PrimitiveFailed);
    }

    fn on_internal(&mut self, msg: Internal) {
        match msg {
            Internal::Planned {
                token,
                generation,
                planner,
                result,
            } => {
                if generation == self.generation {
                    self.planner = Some(planner);
                }
                let Some((want, activity)) = self.pending else {
                    return;
                };
                if want != token {
                    return;
                }
                self.pending = None;
                match result {
                    Ok(p) => {
                        let id = self.next_exec;
                        self.next_exec += 1;
                        self.current = Some(Current { id, activity });
                        tracing::info!(
                            ?activity,
                            sources = ?p.sources,
                            time_scale = p.time_scale,
                            mean_w = ?p.mean_w,
                            refused = p.refused_models.len(),
                            outside = p.outside_training_range.len(),
                            "executing"
                        );
                        let _ = self.events.send(ServerEvent::Executing {
                            activity,
                            sources: p.sources,
                            refused_models: p.refused_models,
                            time_scale: p.time_scale,
                            mean_w: p.mean_w,
                            outside_training_range: p.outside_training_range,
                        });
                        self.record_primitive(activity, PrimitiveEventKind::Start);
                        let kind = match activity {
                            Activity::Primitive { kind, .. } => Some(kind),
                            Activity::Homing => None,
                        };
                        if kind == Some(PrimitiveKind::Approach) {
                            self.send(Command::LoadNeedle(SceneLayout::of_plan(&self.plan)));
                        }
                        self.send(Command::Execute {
                            id,
                            trajectory: p.trajectory,
                        });
                        if kind == Some(PrimitiveKind::LocalizeTip) {
                            // Imaged at the start of the hold (the loop runs commands in order).
                            self.image = None;
                            self.send(Command::ImageTip);
                        }
                        if self.task.state().meta_state() == MetaState::Paused {
                            self.send(Command::Hold);
                        }
                    }
                    Err(message) => self.planning_failed(activity, message),
                }
            }
        }
    }

    /// The success check: both arms settled within [`SUCCESS_TOLERANCE_RAD`] of the
    /// reference's end (measured by the loop in the tick it settled). `Err` names the arm.
    fn success_check(errors: &[f64; ARMS]) -> Result<(), String> {
        for (a, d) in errors.iter().enumerate() {
            if d.is_nan() || *d > SUCCESS_TOLERANCE_RAD {
                return Err(format!(
                    "success check failed: the {} arm settled {d:.4} rad from the reference's end (tolerance {SUCCESS_TOLERANCE_RAD})",
                    Arm::ALL[a].as_str()
                ));
            }
        }
        Ok(())
    }

    fn on_loop_event(&mut self, ev: LoopEvent) {
        let _ = self.events.send(ServerEvent::Loop { event: ev });
        let current_id = self.current.as_ref().map(|c| c.id);
        match ev {
            LoopEvent::Completed { settled, .. } => {
                self.settled = Some(ArmsState {
                    q: [settled.q(0).to_vec(), settled.q(1).to_vec()],
                    jaw: settled.jaw,
                });
            }
            LoopEvent::TipImaged { .. } | LoopEvent::CellRebuilt => {}
            _ => self.settled = None,
        }
        match ev {
            LoopEvent::TipImaged { image } => self.image = image,
            LoopEvent::Completed {
                id,
                reference_error_rad,
                world,
                ..
            } => {
                if current_id == Some(id)
                    && let Some(c) = self.current.take()
                {
                    let activity = c.activity;
                    let checked = Self::success_check(&reference_error_rad).and_then(|()| {
                        world_check(
                            activity,
                            world.as_ref(),
                            &self.plan,
                            &self.settings,
                            self.image.as_ref(),
                            &mut self.results,
                        )
                    });
                    if let Err(message) = checked {
                        tracing::warn!(%message, "primitive failed its success check");
                        self.record_primitive(activity, PrimitiveEventKind::Abort);
                        self.last_error = Some(message);
                        let _ = self.feed(Event::PrimitiveFailed);
                        return;
                    }
                    self.record_primitive(activity, PrimitiveEventKind::End);
                    let event = match activity {
                        Activity::Homing => Event::HomeReached,
                        Activity::Primitive { .. } => Event::PrimitiveSucceeded,
                    };
                    if self.feed(event).is_err()
                        && self.task.state().meta_state() == MetaState::Paused
                    {
                        self.deferred = Some(event);
                    }
                }
            }
            LoopEvent::Failed { id, why } | LoopEvent::Refused { id, why } => {
                if current_id == Some(id)
                    && let Some(c) = self.current.take()
                {
                    let activity = c.activity;
                    self.record_primitive(activity, PrimitiveEventKind::Abort);
                    let message = format!(
                        "{activity:?} stopped by the control loop: {}",
                        serde_json::to_string(&why).unwrap_or_default()
                    );
                    tracing::warn!(%message, "execution failed");
                    self.last_error = Some(message);
                    let _ = self.feed(Event::PrimitiveFailed);
                }
            }
            LoopEvent::EStopped { .. } => {
                if let Some(c) = self.current.take() {
                    self.record_primitive(c.activity, PrimitiveEventKind::Abort);
                }
            }
            LoopEvent::CellRebuilt => tracing::info!("the cell follows the loaded plan"),
            LoopEvent::CellRefused { why } => {
                let message = format!(
                    "the cell was not rebuilt for the loaded plan ({}): load it again when idle",
                    serde_json::to_string(&why).unwrap_or_default()
                );
                tracing::error!(%message);
                self.last_error = Some(message);
            }
            LoopEvent::Started { .. }
            | LoopEvent::BrakesReleased
            | LoopEvent::TeleopEngaged { .. }
            | LoopEvent::TeleopHeld { .. }
            | LoopEvent::TeleopRefused { .. } => {}
        }
    }
}

async fn finish_recording(
    rec: i64,
    rx: oneshot::Receiver<Result<crate::recorder::RecordingStats, crate::recorder::RecorderError>>,
    store: &Store,
    events: &broadcast::Sender<ServerEvent>,
) {
    let status = match rx.await {
        Ok(Ok(stats)) => {
            if let Err(e) =
                store.recording_finished(rec, "complete", stats.bytes, stats.frames, stats.segments)
            {
                tracing::error!(rec, error = %e, "recording the recording's end");
            }
            "complete"
        }
        // Not active: the run went into a demonstration's recording, which goes on.
        Ok(Err(crate::recorder::RecorderError::NotActive(_))) => return,
        Ok(Err(e)) => {
            tracing::error!(rec, error = %e, "finishing the recording");
            let _ = store.recording_finished(rec, "failed", 0, 0, 0);
            "failed"
        }
        Err(_) => return,
    };
    let _ = events.send(ServerEvent::RecordingFinished {
        recording_id: rec,
        status,
    });
}

/// Stretches the intervals of `t` so that neither arm's tip moves faster than
/// [`CONTACT_SPEED_M_S`] or turns faster than [`CONTACT_ANGULAR_SPEED_RAD_S`] between samples
/// (the path is unchanged, joint velocities only drop).
///
/// # Errors
/// Forward kinematics failed for a sample (a message).
pub fn limit_tip_speed(planner: &mut MotionPlanner, t: &mut Trajectory) -> Result<(), String> {
    let mut prev: Option<[nalgebra::Isometry3<f64>; ARMS]> = None;
    let mut shift = 0.0;
    let mut last_t = 0.0;
    for k in 0..t.len() {
        let mut tips = [nalgebra::Isometry3::identity(); ARMS];
        for (a, arm) in Arm::ALL.iter().enumerate() {
            tips[a] = planner
                .tip(*arm, t.q_at(a, k))
                .map_err(|e| format!("timing the insert: {e}"))?;
        }
        let raw = t.t_s[k];
        if let Some(p) = prev {
            let mut dt = raw - last_t;
            for a in 0..ARMS {
                let lin = (tips[a].translation.vector - p[a].translation.vector).norm();
                let ang = tips[a].rotation.angle_to(&p[a].rotation);
                dt = dt
                    .max(lin / CONTACT_SPEED_M_S)
                    .max(ang / CONTACT_ANGULAR_SPEED_RAD_S);
            }
            shift += dt - (raw - last_t);
        }
        last_t = raw;
        t.t_s[k] = raw + shift;
        prev = Some(tips);
    }
    Ok(())
}

/// The world part of the success check (see the module docs) of `activity` under `plan`;
/// records the stitch's measurements in `results`. `image` is the localisation's image. Backends
/// without a world (`None`) pass.
///
/// # Errors
/// The reason the check failed, for `last_error`.
pub fn world_check(
    activity: Activity,
    world: Option<&WorldCheck>,
    plan: &Plan,
    settings: &MotionSettings,
    image: Option<&TipImage>,
    results: &mut [StitchResult],
) -> Result<(), String> {
    let Activity::Primitive { kind, stitch } = activity else {
        return Ok(());
    };
    let Some(w) = world else { return Ok(()) };
    let driver = arm_index(plan.assignment.driver);
    let receiver = arm_index(plan.assignment.receiver);
    let name = |a: usize| Arm::ALL[a].as_str();
    let holder = |w: &WorldCheck| w.holder.map_or("nothing", name);
    let fail = |what: String| Err(format!("success check failed ({}): {what}", kind.as_str()));
    let planned = plan
        .stitches
        .get(stitch)
        .map(|s| (plan.to_world(s.insertion_cm), plan.to_world(s.exit_cm)));
    let result = results.get_mut(stitch);
    let dist = |a: [f64; 3], b: &nalgebra::Point3<f64>| (nalgebra::Point3::from(a) - b).norm();
    match kind {
        PrimitiveKind::Approach => Ok(()),
        PrimitiveKind::Grasp => {
            if w.held_by[driver] {
                Ok(())
            } else {
                fail(format!(
                    "the {} jaw closed without the needle (the needle is held by {})",
                    name(driver),
                    holder(w)
                ))
            }
        }
        PrimitiveKind::Insert => {
            let Some((ins, exit)) = planned else {
                return Ok(());
            };
            let entry_err = w.entry_m.map(|e| dist(e, &ins));
            let exit_err = w.exit_m.map(|e| dist(e, &exit));
            if let Some(r) = result {
                r.entry_m = w.entry_m;
                r.exit_m = w.exit_m;
                r.entry_error_m = entry_err;
                r.exit_error_m = exit_err;
            }
            let mm = |e: Option<f64>| e.map_or("none".to_owned(), |e| format!("{:.2} mm", e * 1e3));
            let tol = ENTRY_TOLERANCE_M * 1e3;
            match (entry_err, exit_err) {
                _ if !w.held_by[driver] => fail(format!(
                    "the {} jaw lost the needle (held by {})",
                    name(driver),
                    holder(w)
                )),
                (Some(e), Some(x)) if e <= ENTRY_TOLERANCE_M && x <= ENTRY_TOLERANCE_M => Ok(()),
                (e, x) => fail(format!(
                    "the tip entered {} and left {} from the planned points (tolerance {tol} mm)",
                    mm(e),
                    mm(x)
                )),
            }
        }
        PrimitiveKind::LocalizeTip => match image.copied() {
            Some(TipImage {
                measured_m: Some(m),
                true_m,
            }) => {
                if let Some(r) = result {
                    r.imaged_tip_m = Some(m);
                    r.imaging_error_m = Some(dist(m, &nalgebra::Point3::from(true_m)));
                }
                Ok(())
            }
            Some(_) => fail("the needle tip is inside the tissue, not visible".to_owned()),
            None => fail("no image of the needle tip".to_owned()),
        },
        PrimitiveKind::PullOut => {
            if w.holder != Some(receiver) || w.held_by[driver] {
                fail(format!(
                    "the needle is held by {}, not the {} alone",
                    holder(w),
                    name(receiver)
                ))
            } else if w.grasp_angle_rad[receiver] < std::f64::consts::FRAC_PI_2 {
                fail(format!(
                    "the {} holds the needle at {:.0} deg, not by its tip half",
                    name(receiver),
                    w.grasp_angle_rad[receiver].to_degrees()
                ))
            } else if w.needle_in_tissue {
                fail("the needle is still in the tissue".to_owned())
            } else {
                Ok(())
            }
        }
        PrimitiveKind::Handover => {
            if w.holder == Some(driver) && !w.held_by[receiver] {
                Ok(())
            } else {
                fail(format!(
                    "the needle is held by {}, not the {} alone",
                    holder(w),
                    name(driver)
                ))
            }
        }
        PrimitiveKind::Knot => {
            if let Some(r) = result {
                r.knot_loops = Some(w.thread_loops);
                r.knot_pull_m = Some(w.knot_pull_m);
            }
            let need = settings.knot_loops.max(1) as f64 - 0.25;
            if w.thread_loops < need {
                fail(format!(
                    "the thread made {:.2} loops around the {} jaw, {need} needed",
                    w.thread_loops,
                    name(receiver)
                ))
            } else if w.knot_pull_m < KNOT_PULL_M {
                fail(format!(
                    "the knot was pulled {:.1} mm, {} mm needed",
                    w.knot_pull_m * 1e3,
                    KNOT_PULL_M * 1e3
                ))
            } else {
                Ok(())
            }
        }
    }
}

/// The arm's index in the cell (0 primary, 1 secondary).
pub fn arm_index(arm: Arm) -> usize {
    match arm {
        Arm::Primary => 0,
        Arm::Secondary => 1,
    }
}

/// The arms a primitive's segment belongs to (for recordings and models).
pub fn arms_of(kind: PrimitiveKind) -> &'static [Arm] {
    match kind {
        PrimitiveKind::Approach
        | PrimitiveKind::Grasp
        | PrimitiveKind::Insert
        | PrimitiveKind::LocalizeTip => &[Arm::Primary],
        PrimitiveKind::PullOut => &[Arm::Secondary],
        PrimitiveKind::Handover | PrimitiveKind::Knot => &[Arm::Primary, Arm::Secondary],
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

/// The most a learned motion is slowed down to keep it inside the velocity limits; a model that
/// needs more is refused (its output is far from what it was trained on).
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
    let ramp = |x: f64| {
        let x = x.clamp(0.0, 1.0);
        x * x * x * (10.0 - 15.0 * x + 6.0 * x * x)
    };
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
struct Blending {
    k: f64,
    mode: LfdMode,
}

/// A key pose of a motion: a target the planner names (`grasp`, `insertion`, ...), where a
/// learned motion must pass within [`KEY_POSE_TOLERANCE_M`] / [`KEY_POSE_TOLERANCE_RAD`].
#[derive(Debug, Clone)]
struct KeyPose {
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
fn key_poses(m: &suture_planner::MotionPlan) -> Vec<KeyPose> {
    m.targets
        .iter()
        .filter(|t| t.index < m.len())
        .map(|t| KeyPose {
            arm: arm_index(t.arm),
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
pub(crate) const FIXED_PATHS: [(PrimitiveKind, &str, &str, f64, f64); 3] = [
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

/// The point of a planned tip path (`planned`, from sample `from` on) nearest to `here`: the
/// sample it lies closest to, and the distance (m, to the path's segments on either side of that
/// sample) and angle (rad, to that sample's orientation). `None` for an empty path; an unknown
/// pose (`here` `None`) is infinitely far.
fn nearest_on_path(
    here: Option<&nalgebra::Isometry3<f64>>,
    planned: &[nalgebra::Isometry3<f64>],
    from: usize,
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
    let j =
        (from..=last).min_by(|&x, &y| (point(x) - p).norm().total_cmp(&(point(y) - p).norm()))?;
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
) -> Result<(), String> {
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
    let tolerance = format!(
        "tolerance {:.1} mm / {:.0} deg",
        KEY_POSE_TOLERANCE_M * 1e3,
        KEY_POSE_TOLERANCE_RAD.to_degrees()
    );
    for key in keys.iter().filter(|k| k.arm == arm) {
        let at = moment(t, arm, &key.q);
        // At the key pose for as long as the plan holds it there (a jaw opens or closes).
        let mut k = at;
        while k < n && (k == at || suture_lfd::blend::joint_distance(t.q_at(arm, k), &key.q) < 1e-9)
        {
            let off = miss(path.get(k * d..(k + 1) * d).and_then(&mut tip), &key.pose);
            let grasp = NEEDLE_GRASPS.contains(&key.what);
            if grasp && !(off.0 <= PATH_TOLERANCE_M && off.1 <= PATH_TOLERANCE_RAD) {
                return Err(format!(
                    "would take the needle {:.1} mm / {:.1} deg off its {} pose (tolerance {:.1} mm / {:.0} deg: the needle stays where the jaw takes it)",
                    off.0 * 1e3,
                    off.1.to_degrees(),
                    key.what,
                    PATH_TOLERANCE_M * 1e3,
                    PATH_TOLERANCE_RAD.to_degrees()
                ));
            }
            if !within(off) {
                return Err(format!(
                    "would miss its {} pose by {:.1} mm / {:.1} deg ({tolerance})",
                    key.what,
                    off.0 * 1e3,
                    off.1.to_degrees(),
                ));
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
        let mut from = 0usize;
        for k in span {
            let Some(q) = path.get(k * d..(k + 1) * d) else {
                continue;
            };
            let here = tip(q);
            let Some((j, off)) = nearest_on_path(here.as_ref(), &planned, from) else {
                continue;
            };
            if !(off.0 <= lin && off.1 <= ang) {
                return Err(format!(
                    "would leave the planned path by {:.1} mm / {:.1} deg at {:.0} % of the motion (tolerance {:.1} mm / {:.0} deg)",
                    off.0 * 1e3,
                    off.1.to_degrees(),
                    100.0 * t.t_s[k] / t.duration_s().max(1e-9),
                    lin * 1e3,
                    ang.to_degrees()
                ));
            }
            from = j;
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
            return Err(format!(
                "would wind the thread {got:.2} turns about the post, the plan {want:.2} (at most \
                 {WINDING_TOLERANCE_TURNS} fewer)"
            ));
        }
    }
    let (Some(end), Some(planned)) = (
        path.get(n.saturating_sub(1) * d..n * d),
        (n > 0).then(|| t.q_at(arm, n - 1)),
    ) else {
        return Err("an empty motion".to_owned());
    };
    let gap = suture_lfd::blend::joint_distance(end, planned);
    if gap > 0.5 * SUCCESS_TOLERANCE_RAD {
        return Err(format!(
            "would end {gap:.3} rad from the plan's end (at most {:.3})",
            0.5 * SUCCESS_TOLERANCE_RAD
        ));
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
) -> Result<f64, String> {
    t.lfd[arm] = Some(lfd);
    t.validate(robot).map_err(|e| e.to_string())?;
    let (path, w) = t
        .predicted_blend(arm, &start.q[arm])
        .ok_or_else(|| "no learned trajectory".to_owned())?;
    // The blend moves between the plan and the model as w changes, which adds speed neither
    // has: the loop would refuse it mid-motion (measured: a knot stopped at the velocity
    // limit), so it is refused here, before it moves.
    let speed = t.speed_ratio(&path, robot);
    if speed > BLEND_SPEED_SHARE {
        return Err(format!(
            "the blend would move at {:.0} % of the velocity limits (at most {:.0} %)",
            speed * 100.0,
            BLEND_SPEED_SHARE * 100.0
        ));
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
) -> Result<(), String> {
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
            return Err(format!("sample {k} missing from the motion"));
        };
        let (p, s) = if arm == 0 { (q, o) } else { (o, q) };
        if let Err(v) = c.check(t.contact, p, s) {
            return Err(format!(
                "would break the clearance at {:.0} % of the motion: {}",
                100.0 * t.t_s[k] / t.duration_s().max(1e-9),
                c.describe(&v)
            ));
        }
    }
    Ok(())
}

/// A task-space model's output (`T x 9` at the normalised `times`) as joints of `arm`: the poses
/// in the arm's base frame (the model's task frame of this stitch), pinned to the arm's tip at
/// the start, the plan's key poses at their moments and its last pose at the end
/// ([`suture_lfd::retarget::align_pose_keys`]), then
/// the IK along the path from the arm's joints, its nullspace drawn toward the plan's joints
/// ([`suture_lfd::retarget::Retarget`]).
#[allow(clippy::too_many_arguments)]
fn retarget_task(
    features: &[f64],
    m: &suture_lfd::Manifest,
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
) -> Result<(Vec<f64>, Option<Retimed>), String> {
    use suture_lfd::retarget::{
        MAX_ARC_SPEEDUP, Retarget, align_pose_keys, follow_path, poses_in_base,
    };
    let frame = m
        .frame
        .as_deref()
        .and_then(suture_planner::TaskFrame::parse)
        .ok_or_else(|| format!("unknown task frame {:?}", m.frame))?;
    let base_from_frame = frame
        .base_from_frame(plan, stitch, arm)
        .ok_or_else(|| format!("stitch {stitch} has no {} frame", frame.as_str()))?;
    let mut poses = Vec::with_capacity(times.len());
    poses_in_base(
        features,
        &suture_planner::to_transform(&base_from_frame),
        &mut poses,
    )
    .map_err(|e| e.to_string())?;
    let n = t.len();
    if poses.len() != n || n == 0 {
        return Err(format!("{} poses for {n} samples", poses.len()));
    }
    let mut ws = robot.workspace();
    let start_tip = *robot.forward(q_start, &mut ws).map_err(|e| e.to_string())?;
    let end_tip = *robot
        .forward(t.q_at(a, n - 1), &mut ws)
        .map_err(|e| e.to_string())?;
    // The model reaches the plan's key poses at its own moments (its demonstrations kept other
    // paces): moved onto the plan's, where the other arm and the pins below expect them.
    let planned_tips = (0..n)
        .map(|k| robot.forward(t.q_at(a, k), &mut ws).copied())
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| e.to_string())?;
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
    if let Some(span) = fixed_path(t, kind, a, keys) {
        let planned = span
            .clone()
            .map(|j| robot.forward(t.q_at(a, j), &mut ws).copied())
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| e.to_string())?;
        let first = *span.start();
        let len = span.end() + 1 - first;
        if let Some(model) = poses.get_mut(span) {
            let at = follow_path(model, &planned, MAX_ARC_SPEEDUP).map_err(|e| e.to_string())?;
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
    Retarget::default()
        .run(robot, &mut ws, &poses, &t.t_s, q_start, &posture, &mut out)
        .map_err(|e| format!("the IK cannot follow the learned tip path: {e}"))?;
    Ok((out, retimed))
}

/// Adds learned trajectories to a validated reference where the registry has a model, keeping
/// each only if the result still validates and, rolled out through the blend, passes every key
/// pose of its arm within tolerance. A model whose condition lies outside its training range is
/// not run (the plan is).
#[allow(clippy::too_many_arguments)]
fn prepare(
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
        let modelled = Arm::ALL
            .iter()
            .any(|arm| registry.get(kind.as_str(), arm.as_str()).is_ok());
        if modelled {
            t = t.densified(LEARNED_SAMPLE_S);
        }
        let n = t.len();
        let duration = t.duration_s().max(1e-9);
        let times: Vec<f64> = t
            .t_s
            .iter()
            .map(|x| (x / duration).clamp(0.0, 1.0))
            .collect();
        let mut candidates: [Option<Candidate>; ARMS] = [None, None];
        let mut task_spaces = [false; ARMS];
        for (a, arm) in Arm::ALL.iter().enumerate() {
            let Ok(model) = registry.get(kind.as_str(), arm.as_str()) else {
                continue;
            };
            let m = model.manifest();
            let name = format!("{}/{}", kind.as_str(), arm.as_str());
            let task_space = m.space == suture_lfd::Space::Task;
            task_spaces[a] = task_space;
            if !task_space && m.dof != t.dof {
                refused_models.push(format!(
                    "{name}: the model has {} joints, the robot {}",
                    m.dof, t.dof
                ));
                continue;
            }
            let c = condition_for(model.as_ref(), plan, stitch, &start.q[a]);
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
                    outside_training_range.push(format!("{name}: {}", fields.join(", ")));
                    continue;
                }
            }
            let mut ws = model.workspace();
            let mut q = vec![0.0; n * m.dof];
            if let Err(e) = model.generate_into(&c, &times, &mut ws, &mut q, None) {
                refused_models.push(format!("{name}: {e}"));
                continue;
            }
            let mut retimed = None;
            if task_space {
                // The model said where the tip goes in its frame; the arm's IK says how.
                match retarget_task(
                    &q,
                    m,
                    &times,
                    &t,
                    a,
                    *arm,
                    plan,
                    stitch,
                    robot,
                    &start.q[a],
                    keys,
                    kind,
                ) {
                    Ok((joints, r)) => {
                        q = joints;
                        retimed = r;
                    }
                    Err(e) => {
                        refused_models.push(format!("{name}: {e}"));
                        continue;
                    }
                }
            }
            let mut aligned = q.clone();
            align_ends(
                &mut aligned,
                &times,
                &start.q[a],
                t.q_at(a, n.saturating_sub(1)),
            );
            candidates[a] = Some(Candidate {
                name,
                aligned,
                raw: q,
                retimed,
            });
        }
        t.blend_k = blending.k;
        t.law = match blending.mode {
            LfdMode::Alone => BlendLaw::Alone,
            _ => BlendLaw::Keys {
                scale_rad: KEY_SCALE_RAD,
            },
        };
        // A learned path (or the blend of it with the plan, which moves between the two as w
        // changes and adds speed neither has) faster than the velocity limits on the
        // reference's clock is run slower: the whole motion, uniformly, by up to
        // MAX_TIME_SCALE, never clamped (the checks below roll the blend out again on the
        // stretched clock).
        // In the tissue the reference moves at the model's pace (see `Retimed`).
        for (a, c) in candidates.iter().enumerate() {
            if let Some(r) = c.as_ref().and_then(|c| c.retimed.as_ref()) {
                r.apply(&mut t, a, true);
            }
        }
        let mut ratio = 0.0f64;
        for (a, c) in candidates.iter().enumerate() {
            let Some(c) = c else { continue };
            ratio = ratio.max(t.speed_ratio(&c.aligned, robot));
            t.lfd[a] = Some(c.aligned.clone());
            if let Some((path, _)) = t.predicted_blend(a, &start.q[a]) {
                ratio = ratio.max(t.speed_ratio(&path, robot) / BLEND_SPEED_SHARE);
            }
            t.lfd[a] = None;
        }
        // The cell's clearance, as the control loop checks every target (a learned insert that
        // met every key pose brushed the pad and was stopped mid-motion, measured).
        let mut clearance = candidates
            .iter()
            .any(Option::is_some)
            .then(|| clearance_for(plan))
            .flatten();
        if ratio > 1.0 && ratio * TIME_SCALE_SLACK <= MAX_TIME_SCALE {
            time_scale = ratio * TIME_SCALE_SLACK;
            t.stretch(time_scale);
        }
        for (a, candidate) in candidates.into_iter().enumerate() {
            let Some(Candidate {
                name,
                aligned,
                raw,
                retimed,
            }) = candidate
            else {
                continue;
            };
            // Aligned first, and when that fails a check (moving the ends onto the arm and the
            // plan can make a model far from both too fast), the model's own output as it came.
            // A task-space model's retargeted joints already start on the arm and end on the
            // plan's pose: they are tried as they came first (moving their end joints onto the
            // plan's shifts every pose in between, the tissue's too: measured, an insert entered
            // 2.38 mm off). The first failure's reason is reported.
            let (first, second) = if task_spaces[a] {
                (raw, aligned)
            } else {
                (aligned, raw)
            };
            let mut checked = run_checks(
                &mut t,
                a,
                first,
                (kind, keys, plan, robot, start),
                clearance.as_deref_mut(),
            );
            if checked.is_err() {
                let again = run_checks(
                    &mut t,
                    a,
                    second,
                    (kind, keys, plan, robot, start),
                    clearance.as_deref_mut(),
                );
                if again.is_ok() {
                    checked = again;
                }
            }
            match checked {
                Ok(w) => {
                    sources[a] = Source::Model;
                    mean_w[a] = Some(w);
                }
                Err(e) => {
                    refused_models.push(format!("{name}: {e}"));
                    t.lfd[a] = None;
                    if let Some(r) = &retimed {
                        r.apply(&mut t, a, false);
                    }
                }
            }
        }
    }
    if !refused_models.is_empty() || !outside_training_range.is_empty() {
        tracing::warn!(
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

#[cfg(test)]
mod tests {
    use super::*;

    fn check(kind: PrimitiveKind, w: &WorldCheck, image: Option<&TipImage>) -> Result<(), String> {
        let plan = Plan::default_plan();
        let mut results = vec![StitchResult::default(); plan.stitches.len()];
        world_check(
            Activity::Primitive { kind, stitch: 3 },
            Some(w),
            &plan,
            &MotionSettings::default(),
            image,
            &mut results,
        )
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
        let (j, (lin, ang)) = nearest_on_path(Some(&at(0.0045, 0.0003)), &planned, 0).unwrap();
        assert!(j == 4 || j == 5, "{j}");
        assert!((lin - 0.0003).abs() < 1e-12 && ang.abs() < 1e-12, "{lin}");
        let (j, (lin, _)) = nearest_on_path(Some(&at(0.002, 0.0)), &planned, 7).unwrap();
        assert_eq!(j, 7);
        assert!((lin - 0.005).abs() < 1e-9, "backing up is far: {lin}");
        let (_, (lin, _)) = nearest_on_path(None, &planned, 0).unwrap();
        assert!(lin.is_infinite());
        assert!(nearest_on_path(Some(&at(0.0, 0.0)), &[], 0).is_none());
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
        let err = check_clearance(&t, 0, &low, &start, Some(&mut c)).unwrap_err();
        assert!(err.contains("would break the clearance"), "{err}");
        assert!(check_clearance(&t, 0, &low, &start, None).is_ok());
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

    fn world() -> WorldCheck {
        WorldCheck {
            needles_loaded: 1,
            ..WorldCheck::default()
        }
    }

    #[test]
    fn world_checks_pass_and_fail_with_a_reason() {
        let plan = Plan::default_plan();
        let s = plan.stitches[3];
        let (i, e) = (plan.to_world(s.insertion_cm), plan.to_world(s.exit_cm));
        // Grasp: only with the needle on the driver's jaw.
        let mut w = world();
        let err = check(PrimitiveKind::Grasp, &w, None).unwrap_err();
        assert!(err.contains("closed without the needle"), "{err}");
        w.held_by = [true, false];
        w.holder = Some(0);
        check(PrimitiveKind::Grasp, &w, None).unwrap();
        // Insert: entry 1.9 mm off passes, 2.1 mm fails; a missing exit fails.
        w.entry_m = Some([i.x + 0.0019, i.y, i.z]);
        w.exit_m = Some([e.x, e.y, e.z]);
        check(PrimitiveKind::Insert, &w, None).unwrap();
        w.entry_m = Some([i.x + 0.0021, i.y, i.z]);
        let err = check(PrimitiveKind::Insert, &w, None).unwrap_err();
        assert!(err.contains("2.10 mm"), "{err}");
        w.entry_m = Some([i.x, i.y, i.z]);
        w.exit_m = None;
        assert!(check(PrimitiveKind::Insert, &w, None).is_err());
        // Localisation: an image of a visible tip.
        let hidden = TipImage {
            measured_m: None,
            true_m: [0.0; 3],
        };
        assert!(check(PrimitiveKind::LocalizeTip, &w, Some(&hidden)).is_err());
        assert!(check(PrimitiveKind::LocalizeTip, &w, None).is_err());
        let seen = TipImage {
            measured_m: Some([0.0; 3]),
            true_m: [0.0; 3],
        };
        check(PrimitiveKind::LocalizeTip, &w, Some(&seen)).unwrap();
        // Pull-out: the receiver alone, by the tip half, needle out of the tissue.
        w.held_by = [false, true];
        w.holder = Some(1);
        w.grasp_angle_rad = [0.5, 2.8];
        check(PrimitiveKind::PullOut, &w, None).unwrap();
        w.needle_in_tissue = true;
        assert!(check(PrimitiveKind::PullOut, &w, None).is_err());
        w.needle_in_tissue = false;
        w.grasp_angle_rad[1] = 0.5;
        assert!(check(PrimitiveKind::PullOut, &w, None).is_err());
        // Handover: back with the driver alone.
        assert!(check(PrimitiveKind::Handover, &w, None).is_err());
        w.held_by = [true, false];
        w.holder = Some(0);
        check(PrimitiveKind::Handover, &w, None).unwrap();
        // Knot: 2 loops (1.75 with the margin) and a 1 cm pull.
        w.thread_loops = 1.6;
        w.knot_pull_m = 0.02;
        assert!(check(PrimitiveKind::Knot, &w, None).is_err());
        w.thread_loops = 1.9;
        check(PrimitiveKind::Knot, &w, None).unwrap();
        w.knot_pull_m = 0.005;
        assert!(check(PrimitiveKind::Knot, &w, None).is_err());
    }
    /// The next motion starts where the last one settled, as the loop saw it, even when the
    /// telemetry watch lags behind (here: frozen at the first frame, the worst case of a busy
    /// machine). Planning from the watch would start the approach at the pose before homing
    /// (a start-gap refusal) or with the jaw of an earlier frame (a dropped needle).
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn motions_start_where_the_last_one_settled_not_at_stale_telemetry() {
        use crate::bridge::spawn_bridge;
        use suture_control::ControlConfig;
        use suture_planner::Phase;
        use suture_sim::{SimCell, SimParams};

        let dir = tempfile::tempdir().unwrap();
        let mut plan = Plan::default_plan();
        plan.stitches.truncate(1);
        let params = SimParams {
            speed: 100.0,
            ..SimParams::default()
        };
        let sim = SimCell::new(&plan, params).unwrap();
        let cfg = ControlConfig::default();
        let (handle, outputs, _control) = suture_control::spawn(Box::new(sim), cfg).unwrap();
        let first = outputs
            .telemetry
            .recv_timeout(std::time::Duration::from_secs(5))
            .unwrap();
        // The bridge feeds a watch nobody reads; the supervisor's watch never moves.
        let (live_tx, _live_rx) = watch::channel(first);
        let (_frozen_tx, frozen_rx) = watch::channel(first);
        let (ev_tx, ev_rx) = mpsc::unbounded_channel();
        let (frames_tx, frames_rx) = std::sync::mpsc::sync_channel(4096);
        let names = handle.robot.joint_names().map(str::to_owned).collect();
        let (recorder, _rec) = crate::recorder::spawn(frames_rx, names).unwrap();
        let _bridge = spawn_bridge(outputs, live_tx, ev_tx, Some(frames_tx), None).unwrap();
        let recordings_dir = dir.path().join("recordings");
        std::fs::create_dir_all(&recordings_dir).unwrap();
        let deps = Deps {
            cell_builder: None,
            store: Arc::new(Store::open(&dir.path().join("db.sqlite")).unwrap()),
            recorder,
            registry: Arc::new(Registry::open(dir.path().join("models"), None)),
            recordings_dir,
            blend_k: BLEND_K,
            lfd: LfdMode::Blend,
        };
        let sup = spawn(
            plan,
            MotionSettings::default(),
            handle.clone(),
            frozen_rx,
            ev_rx,
            deps,
        )
        .unwrap();
        sup.event(Event::Go).await.unwrap().unwrap();
        let mut status = sup.status.clone();
        let until = std::time::Instant::now() + std::time::Duration::from_secs(120);
        loop {
            let view = status.borrow_and_update().clone();
            let s = &view.status;
            if s.phase == Phase::Done || s.meta_state == MetaState::Fault {
                assert_eq!(s.phase, Phase::Done, "{:?}", view.last_error);
                assert_eq!(s.completed_stitches, 1);
                break;
            }
            assert!(std::time::Instant::now() < until, "not done: {s:?}");
            let _ = tokio::time::timeout(std::time::Duration::from_secs(1), status.changed()).await;
        }
    }
}
