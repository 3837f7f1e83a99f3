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
//! Executing a primitive: the planner's geometric motion is the reference `q_ref` (an insert
//! timed for contact, [`MotionPlanner::limit_tip_speed`]); when the model registry holds a
//! model for the primitive and an arm, [`crate::learned::prepare`] adds its `q_LfD`, checked,
//! or reports why it does not (the arm then runs on the plan). After the loop reports
//! completion, the success criteria ([`suture_sim::settled_check`], then
//! [`suture_sim::world_check`] on the [`suture_control::WorldCheck`] taken in the tick the arms
//! settled) decide before the state machine hears `primitive_succeeded`; a failed check is a
//! `primitive_failed` with the reason in `last_error`. Each stitch's measured entry/exit points,
//! their errors and the imaging error are kept in [`TaskView::stitch_results`]. A fresh needle
//! is placed on the stand before every approach ([`suture_control::Command::LoadNeedle`]:
//! interrupted sutures, one needle each).
//!
//! Persistence ([`crate::runs`]): every `go` run is a row in the [`Store`] (plan, outcome) and
//! is recorded to MCAP by the recorder thread; task transitions and primitive start/end/abort
//! events go to the recorder. The store's writes run on the run writer's thread, never here.

use std::path::PathBuf;
use std::sync::Arc;

use serde::Serialize;
use suture_control::{
    ARMS, BackendError, Command, ControlHandle, LoopEvent, RobotBackend, SceneLayout, Telemetry,
    TipImage, Trajectory, TrajectoryError,
};
use suture_lfd::Registry;
use suture_planner::{
    Activity, ArmsState, Command as TaskCommand, Event, MetaState, MotionPlanner, MotionSettings,
    Plan, PrimitiveKind, Rejected, Status, Task, Transition,
};
use suture_recordings::PrimitiveEventKind;
use suture_sim::{StitchMeasurements, settled_check, world_check};
use tokio::sync::{broadcast, mpsc, oneshot, watch};

use crate::learned::{Blending, LfdMode, Prepared, Source, clearance_for, key_poses, prepare};
use crate::recorder::RecorderHandle;
use crate::runs::RunLog;
use crate::store::Store;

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
    pub stitch_results: Vec<StitchMeasurements>,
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
    /// `k` of the (33) blend weight for learned motions ([`crate::learned::BLEND_K`] unless
    /// told otherwise).
    pub blend_k: f64,
    /// How learned models run (`suture serve --lfd`).
    pub lfd: LfdMode,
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

/// Why a motion could not be handed to the loop (the text is `last_error` and the
/// `planning_failed` event's message).
#[derive(Debug, thiserror::Error)]
enum PlanningError {
    /// The planner found no motion (or could not time the insert's contact).
    #[error(transparent)]
    Plan(#[from] suture_planner::Error),
    /// The planned motion fails the loop's checks (limits, velocity).
    #[error("the planned trajectory was refused: {0}")]
    Refused(#[source] TrajectoryError),
}

/// Why the supervisor could not start.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SpawnError {
    /// The plan's robot model is unknown.
    #[error(transparent)]
    Plan(#[from] suture_planner::Error),
    /// The run writer thread could not be started.
    #[error("starting the run writer thread")]
    Thread(#[from] std::io::Error),
}

enum Internal {
    Planned {
        token: u64,
        generation: u64,
        planner: Box<MotionPlanner>,
        result: Result<Prepared, PlanningError>,
    },
}

#[derive(Clone, Copy)]
struct Current {
    id: u64,
    activity: Activity,
    /// The loop has started its trajectory (and the recording has its start event).
    started: bool,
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
    last_error: Option<String>,
    /// Per stitch of the plan, what the world measured in the last run.
    results: Vec<StitchMeasurements>,
    image: Option<TipImage>,
    /// Both arms as the loop reported them when our last trajectory settled; cleared by any
    /// loop event after which they may have moved. The next motion starts here, not at the
    /// telemetry watch (which can lag the loop by many ticks on a busy machine).
    settled: Option<ArmsState>,
    /// The run's rows and recording.
    runs: RunLog,
    deps: Deps,
}

/// Starts the supervisor for `plan`, enables the robot, and returns its handle.
///
/// # Errors
/// The plan's robot model is unknown, or the run writer thread could not start.
pub fn spawn(
    plan: Plan,
    settings: MotionSettings,
    control: ControlHandle,
    telemetry: watch::Receiver<Telemetry>,
    loop_events: mpsc::UnboundedReceiver<LoopEvent>,
    deps: Deps,
) -> Result<SupervisorHandle, SpawnError> {
    let planner = MotionPlanner::new(&plan, settings)?;
    let mut task = Task::new(plan.stitches.len());
    // The simulated cell is powered on at start: enabled, not homed. `enable` is accepted in
    // a new machine's `disabled` state (the machine's table), so there is no refusal to drop.
    let _ = task.handle(Event::Enable);
    task.clear_log();
    let results = vec![StitchMeasurements::default(); plan.stitches.len()];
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
    let finished_events = events.clone();
    let runs = RunLog::spawn(
        deps.store.clone(),
        deps.recorder.clone(),
        deps.recordings_dir.clone(),
        Box::new(move |recording_id, status| {
            // No subscriber (no stream client) is not an error: the event is for them only.
            let _ = finished_events.send(ServerEvent::RecordingFinished {
                recording_id,
                status,
            });
        }),
    )?;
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
        // Read from the store when the task starts (`run`), before any request.
        next_run: 1,
        run: None,
        run_outcome: None,
        last_error: None,
        results,
        image: None,
        runs,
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
        self.next_run = self.runs.next_run_id().await;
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

    /// Sends a stream event. No subscriber (no stream client) is not an error: the events are
    /// for them only.
    fn broadcast(&self, event: ServerEvent) {
        let _ = self.events.send(event);
    }

    /// Feeds an event the supervisor raises itself (a motion failed, a deferred success). The
    /// machine refuses it when the motion no longer matters (aborted, e-stopped meanwhile):
    /// that is the machine's decision, logged, not an error.
    fn feed_internal(&mut self, event: Event) {
        if let Err(r) = self.feed(event) {
            tracing::debug!(
                ?event,
                reason = r.reason,
                "the task refused an internal event"
            );
        }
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
                            self.results =
                                vec![StitchMeasurements::default(); self.plan.stitches.len()];
                            self.runs.started(id, &self.plan, self.control.robot.name());
                            self.publish();
                            Some(id)
                        } else {
                            None
                        };
                        Ok(Accepted { transition, run_id })
                    }
                    Err(r) => Err(self.refusal(r)),
                };
                // The handler stopped waiting (its client went away): nobody to tell.
                let _ = reply.send(out);
            }
            Request::Load { plan, reply } => {
                let out = self.load(*plan);
                // As above.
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
        self.broadcast(ServerEvent::PlanLoaded {
            stitches: plan.stitches.len(),
        });
        self.results = vec![StitchMeasurements::default(); plan.stitches.len()];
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
            self.broadcast(ServerEvent::Transition { transition: *t });
            self.record_transition(t);
            match event {
                Event::EStopRelease => self.control.clear_estop(),
                Event::Reset => {
                    self.send(Command::ReleaseBrakes);
                    self.last_error = None;
                }
                _ => {}
            }
            self.dispatch(t.command);
            if event == Event::Resume
                && let Some(deferred) = self.deferred.take()
            {
                self.feed_internal(deferred);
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
        let outcome = crate::runs::outcome(s.phase(), s.meta_state());
        // Queued before the outcome is published, so a client that sees it finds the row.
        let completed = self.task.status().completed_stitches;
        self.runs
            .finished(run, outcome, completed, self.last_error.clone());
        self.run_outcome = Some(outcome);
        self.publish();
        self.broadcast(ServerEvent::RunFinished {
            run_id: run,
            outcome,
        });
    }

    fn record_transition(&self, t: &Transition) {
        self.runs.transition(t, self.task.status().stitch);
    }

    /// Records a segment event; `sim_time_s` is the loop's time of it when the loop reported
    /// it. An abort is recorded only for a motion whose start was.
    fn record_primitive(&self, c: &Current, kind: PrimitiveEventKind, sim_time_s: Option<f64>) {
        if kind == PrimitiveEventKind::Start || c.started {
            self.runs
                .primitive(&self.plan, c.activity, kind, sim_time_s);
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
                    self.record_primitive(&c, PrimitiveEventKind::Abort, None);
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
            let result = plan.map_err(PlanningError::from).and_then(|mut m| {
                if let Activity::Primitive {
                    kind: PrimitiveKind::Insert,
                    ..
                } = activity
                {
                    planner.limit_tip_speed(&mut m)?;
                }
                let t = Trajectory::from_motion_plan(&m);
                t.validate(&robot).map_err(PlanningError::Refused)?;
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
            // The supervisor is gone (shutting down): nobody waits for this motion.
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
        self.broadcast(ServerEvent::PlanningFailed {
            activity,
            message: message.clone(),
        });
        self.last_error = Some(message);
        self.feed_internal(Event::PrimitiveFailed);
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
                        self.current = Some(Current {
                            id,
                            activity,
                            started: false,
                        });
                        tracing::info!(
                            ?activity,
                            sources = ?p.sources,
                            time_scale = p.time_scale,
                            mean_w = ?p.mean_w,
                            refused = p.refused_models.len(),
                            outside = p.outside_training_range.len(),
                            "executing"
                        );
                        self.broadcast(ServerEvent::Executing {
                            activity,
                            sources: p.sources,
                            refused_models: p.refused_models,
                            time_scale: p.time_scale,
                            mean_w: p.mean_w,
                            outside_training_range: p.outside_training_range,
                        });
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
                    Err(e) => self.planning_failed(activity, e.to_string()),
                }
            }
        }
    }

    fn on_loop_event(&mut self, ev: LoopEvent) {
        self.broadcast(ServerEvent::Loop { event: ev });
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
            LoopEvent::Started { id, sim_time_s } => {
                if let Some(c) = self.current.as_mut().filter(|c| c.id == id) {
                    c.started = true;
                    let c = *c;
                    self.record_primitive(&c, PrimitiveEventKind::Start, Some(sim_time_s));
                }
            }
            LoopEvent::Completed {
                id,
                reference_error_rad,
                world,
                sim_time_s,
                ..
            } => {
                if current_id == Some(id)
                    && let Some(c) = self.current.take()
                {
                    let activity = c.activity;
                    let checked = settled_check(&reference_error_rad).and_then(|()| {
                        world_check(
                            activity,
                            world.as_ref(),
                            &self.plan,
                            &self.settings,
                            self.image.as_ref(),
                            &mut self.results,
                        )
                    });
                    if let Err(e) = checked {
                        let message = e.to_string();
                        tracing::warn!(%message, "primitive failed its success check");
                        self.record_primitive(&c, PrimitiveEventKind::Abort, Some(sim_time_s));
                        self.last_error = Some(message);
                        self.feed_internal(Event::PrimitiveFailed);
                        return;
                    }
                    self.record_primitive(&c, PrimitiveEventKind::End, Some(sim_time_s));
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
            LoopEvent::Failed { id, why, .. } | LoopEvent::Refused { id, why } => {
                if current_id == Some(id)
                    && let Some(c) = self.current.take()
                {
                    let activity = c.activity;
                    let at = match ev {
                        LoopEvent::Failed { sim_time_s, .. } => Some(sim_time_s),
                        _ => None,
                    };
                    self.record_primitive(&c, PrimitiveEventKind::Abort, at);
                    let message = format!(
                        "{activity:?} stopped by the control loop: {}",
                        serde_json::to_string(&why).unwrap_or_default()
                    );
                    tracing::warn!(%message, "execution failed");
                    self.last_error = Some(message);
                    self.feed_internal(Event::PrimitiveFailed);
                }
            }
            LoopEvent::EStopped { sim_time_s, .. } => {
                if let Some(c) = self.current.take() {
                    self.record_primitive(&c, PrimitiveEventKind::Abort, Some(sim_time_s));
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
            LoopEvent::BrakesReleased
            | LoopEvent::TeleopEngaged { .. }
            | LoopEvent::TeleopHeld { .. }
            | LoopEvent::TeleopRefused { .. } => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
            blend_k: crate::learned::BLEND_K,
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
            // A timeout only re-checks the deadline above.
            let _ = tokio::time::timeout(std::time::Duration::from_secs(1), status.changed()).await;
        }
    }
}
