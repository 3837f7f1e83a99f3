//! The 1 kHz control loop: a named OS thread that owns the [`RobotBackend`] and executes joint
//! trajectories.
//!
//! Interfaces (all bounded, none shared with a lock that async code can hold):
//! - commands in: a bounded `std::sync::mpsc::sync_channel` of the closed [`Command`] enum; the
//!   async side only ever `try_send`s, the loop `try_recv`s at the start of each tick;
//! - the e-stop: an `AtomicBool` read at the start of every tick, so an e-stop is honoured
//!   within one tick whatever the command queue holds: the brakes engage, the running
//!   trajectory is dropped and nothing moves until a reset releases them;
//! - telemetry out: one fixed-size, `Copy` [`Telemetry`] frame per tick, `try_send` into a
//!   bounded channel (a full channel drops the frame and counts it); loop events
//!   ([`LoopEvent`]) likewise on their own channel; finished trajectories go back on a third
//!   channel so that freeing them happens outside the loop;
//! - deadline statistics: atomics ([`stats::SharedStats`]), read by `GET /api/v1/diagnostics`.
//!
//! Inside a tick the loop does not allocate, lock, log or block: the channels are array-based
//! and the receivers are polled (the [`spawn_bridge`] thread polls the outputs every 2 ms and
//! hands them to tokio).
//!
//! Time: the loop ticks at 1 kHz of real time; with `sim_speed = X` each tick runs X control
//! periods of 1 ms of simulated time (fractions accumulate), so the control law always runs at
//! 1 kHz of simulated time while a plan finishes X times faster.
//!
//! Executing a trajectory: each simulated period interpolates the trajectory at the current
//! time, checks the targets (joint limits, velocity against the previous target), refuses
//! (holds the arms and reports [`LoopEvent::Failed`]) rather than clamps, and hands them to the
//! backend. After the last sample the loop waits for the arms to settle within tolerance
//! ([`LoopEvent::Completed`]) or times out. An arm with a learned trajectory (`q_LfD`) gets the
//! (32)-(33) blend with the reference each period, with `d` measured from the arm's current
//! joints ([`suture_lfd::blend`]); the blended target passes the same checks.
//!
//! Teleoperation: [`Command::Teleop`] streams checked joint targets (computed by the teleop
//! session's IK outside the loop) for one arm. The loop checks them again (limits, velocity
//! against the previous teleop target over the declared period) and forwards them. Watchdog: an
//! arm that receives no teleop target for [`TELEOP_WATCHDOG_TICKS`] real ticks (200 ms) is held
//! where it is ([`LoopEvent::TeleopHeld`]).

pub mod realtime;
pub mod stats;
pub mod trajectory;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, TrySendError, sync_channel};
use std::time::{Duration, Instant};

use serde::Serialize;
use suture_lfd::blend::{blend, joint_distance};

use suture_planner::{CellClearance, Contact};

use crate::sim::{ARMS, ArmState, MAX_DOF, RobotBackend, Scene, TipImage, WorldCheck, WorldState};

/// Real ticks (1 ms) without a teleop target after which the arm is held: 200 ms.
pub const TELEOP_WATCHDOG_TICKS: u64 = 200;
use stats::{Histogram, SharedStats};
pub use trajectory::{BlendLaw, KEY_SCALE_RAD, Trajectory};

/// Commands to the loop (a closed set).
#[derive(Debug)]
pub enum Command {
    /// Start executing a validated trajectory (refused while braked or busy).
    Execute {
        /// Caller's id, echoed in the events.
        id: u64,
        /// The trajectory.
        trajectory: Box<Trajectory>,
    },
    /// Freeze the running trajectory's clock; the arms hold its current point.
    Hold,
    /// Continue a held trajectory.
    Resume,
    /// Drop the running trajectory; the arms hold where they are.
    Stop,
    /// Release the brakes (honoured only while the e-stop flag is clear).
    ReleaseBrakes,
    /// A teleoperation joint target for one arm (refused while braked or executing).
    Teleop {
        /// Arm index (0 primary, 1 secondary).
        arm: usize,
        /// Joint target (first `dof` entries), rad.
        q: [f64; MAX_DOF],
        /// Jaw target, rad.
        jaw: f64,
        /// The period the IK step was computed for (s); the velocity check uses it.
        dt_s: f64,
    },
    /// End teleoperation of an arm: it holds where it is.
    TeleopRelease {
        /// Arm index.
        arm: usize,
    },
    /// Place a fresh needle and thread on the stand of this scene (the simulated assistant).
    LoadNeedle(Scene),
    /// Image the needle tip now; answered by [`LoopEvent::TipImaged`].
    ImageTip,
    /// Check every commanded target of both arms against this cell clearance from now on
    /// (`None`: no clearance check). A target that violates it is refused like a joint-limit
    /// violation ([`FailReason::Clearance`]).
    SetClearance(Option<Box<CellClearance>>),
    /// Replace the robot backend with one built for a new plan's cell (bases, tissue):
    /// honoured only while nothing executes and no arm is teleoperated, answered by
    /// [`LoopEvent::CellRebuilt`] or [`LoopEvent::CellRefused`]. The new backend must have the
    /// same robot model (joint count); it takes over the loop's brake state.
    Replace(Box<dyn RobotBackend>),
    /// End the loop.
    Shutdown,
}

/// Why the loop refused or abandoned a trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(tag = "reason", rename_all = "snake_case")]
pub enum FailReason {
    /// A target outside the joint limits.
    JointLimit {
        /// Arm index.
        arm: usize,
    },
    /// A target step faster than the velocity limits.
    VelocityLimit {
        /// Arm index.
        arm: usize,
    },
    /// The trajectory's first sample is too far from where the arm is.
    StartGap {
        /// Arm index.
        arm: usize,
    },
    /// The arms did not settle at the end within the timeout.
    SettleTimeout,
    /// A target that brings the arms closer to each other (or to the table or tissue pad)
    /// than the cell's clearance.
    Clearance {
        /// Arm index of the first body of the closest pair.
        arm: usize,
    },
    /// The brakes are engaged (e-stop).
    Braked,
    /// Another trajectory is running.
    Busy,
    /// The backend refused the target.
    Backend,
}

/// What the loop reports (in order).
// `Completed` is large (the settled arms); boxing it would allocate inside a tick.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "loop_event", rename_all = "snake_case")]
pub enum LoopEvent {
    /// A trajectory started.
    Started {
        /// Its id.
        id: u64,
    },
    /// A trajectory ended and the arms settled at its end.
    Completed {
        /// Its id.
        id: u64,
        /// Simulated time when it settled (s).
        sim_time_s: f64,
        /// Per arm, the joint distance `||q - q_ref(end)||` (rad) of the settled arm from the
        /// reference's last sample, measured in the same tick (the success check's input).
        reference_error_rad: [f64; ARMS],
        /// The world in that tick (holder, tissue entry/exit, knot), when the backend has one.
        world: Option<WorldCheck>,
        /// Both arms in that tick: where the next motion must start. The telemetry watch may
        /// lag behind the loop by many ticks when the machine is busy (and at high sim speed),
        /// so a planner that read it could start from a pose the arm has already left.
        #[serde(skip)]
        settled: SettledArms,
    },
    /// The answer to [`Command::ImageTip`] (`None`: the backend has no imaging).
    TipImaged {
        /// The image.
        image: Option<TipImage>,
    },
    /// A trajectory was refused before it started.
    Refused {
        /// Its id.
        id: u64,
        /// Why.
        why: FailReason,
    },
    /// A running trajectory was abandoned; the arms hold.
    Failed {
        /// Its id.
        id: u64,
        /// Why.
        why: FailReason,
    },
    /// The e-stop engaged the brakes.
    EStopped {
        /// Simulated time (s).
        sim_time_s: f64,
        /// The trajectory that was running, if any.
        interrupted: Option<u64>,
    },
    /// The brakes were released.
    BrakesReleased,
    /// [`Command::Replace`] took effect: the cell now has the new layout, arms where the new
    /// backend put them (home, for the simulator).
    CellRebuilt,
    /// [`Command::Replace`] was refused (busy, teleoperated, or another robot model).
    CellRefused {
        /// Why.
        why: FailReason,
    },
    /// Teleoperation of an arm started (its first accepted target).
    TeleopEngaged {
        /// Arm index.
        arm: usize,
    },
    /// The teleop watchdog (or a release) held an arm.
    TeleopHeld {
        /// Arm index.
        arm: usize,
        /// True when the watchdog fired (no input for 200 ms).
        watchdog: bool,
    },
    /// A teleop target was refused; the arm holds.
    TeleopRefused {
        /// Arm index.
        arm: usize,
        /// Why.
        why: FailReason,
    },
}

/// Joints and jaws of both arms in one tick (fixed size, `Copy`; the first `dof` joints are
/// valid).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SettledArms {
    /// Joints in use.
    pub dof: usize,
    /// Per arm, the joint angles (rad).
    pub q: [[f64; MAX_DOF]; ARMS],
    /// Per arm, the jaw opening (rad).
    pub jaw: [f64; ARMS],
}

impl SettledArms {
    fn of(a: &ArmState, b: &ArmState) -> Self {
        Self {
            dof: a.dof,
            q: [a.q, b.q],
            jaw: [a.jaw, b.jaw],
        }
    }

    /// Per arm, the joints in use.
    pub fn q(&self, arm: usize) -> &[f64] {
        &self.q[arm][..self.dof]
    }
}

/// One telemetry frame (fixed size, `Copy`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Telemetry {
    /// 0, 1, 2, ... one per tick.
    pub seq: u64,
    /// Simulated time (s).
    pub sim_time_s: f64,
    /// Both arms.
    pub arms: [ArmState; ARMS],
    /// Brakes engaged.
    pub braked: bool,
    /// The running trajectory's id.
    pub executing: Option<u64>,
    /// Its progress in [0, 1].
    pub progress: f64,
    /// Whether it is held (paused).
    pub held: bool,
    /// Per arm, whether teleoperation drives it now.
    pub teleop: [bool; ARMS],
    /// The simulated world, when the backend has one.
    pub world: Option<WorldState>,
    /// Per arm, manipulability, cost and force cue: filled in by the telemetry bridge at stream
    /// rate (the loop leaves them at [`ArmCues::NONE`]).
    pub cues: [ArmCues; ARMS],
    /// Per arm, the blend weight w (33) of the learned motion this tick (1: the model alone,
    /// near `tanh(k / 2)`: the plan); NaN when the arm runs no learned trajectory.
    pub blend_w: [f64; ARMS],
}

/// Manipulability (20), cost H (23) and force cue (24) of one arm (SPEC 4's corrections).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmCues {
    /// `mu = sqrt(det(J J^T))`; NaN when not computed.
    pub mu: f64,
    /// `H = h_j + h_s`; NaN when not computed.
    pub h: f64,
    /// The linear force cue `-k_f (J^+)^T dH/dq`, base axes (N); NaN when not computed.
    pub force_cue: [f64; 3],
}

impl ArmCues {
    /// Not computed.
    pub const NONE: ArmCues = ArmCues {
        mu: f64::NAN,
        h: f64::NAN,
        force_cue: [f64::NAN; 3],
    };
}

/// Settings of the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlConfig {
    /// Real tick period.
    pub period: Duration,
    /// Simulated control periods per tick.
    pub sim_speed: f64,
    /// Busy-wait this long before each deadline instead of sleeping (us), at normal priority.
    pub spin_us: u64,
    /// `SCHED_FIFO` priority for the control thread (1..=99; 0: normal scheduling). Refused
    /// by the OS, the loop runs at normal priority and says so in the diagnostics.
    pub rt_priority: u8,
    /// The busy-wait under `SCHED_FIFO` (us): longer, since a FIFO thread that spins cannot be
    /// preempted by ordinary work, and the sleep's wake-up is what jitters.
    pub rt_spin_us: u64,
    /// Largest distance of a trajectory's first sample from the arm (rad).
    pub start_tolerance_rad: f64,
    /// Settled: every joint within this of the end (rad) ...
    pub settle_tolerance_rad: f64,
    /// ... and slower than this (rad/s).
    pub settle_velocity_rad_s: f64,
    /// How long (simulated s) to wait for settling after the last sample.
    pub settle_timeout_s: f64,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            period: Duration::from_millis(1),
            sim_speed: 1.0,
            spin_us: 80,
            rt_priority: 0,
            rt_spin_us: 500,
            start_tolerance_rad: 0.05,
            settle_tolerance_rad: 5e-3,
            settle_velocity_rad_s: 0.05,
            settle_timeout_s: 3.0,
        }
    }
}

/// State shared with the async side: only atomics.
#[derive(Debug, Default)]
pub struct Shared {
    /// E-stop requested (set by the API, read every tick).
    pub estop: AtomicBool,
    /// Deadline statistics.
    pub stats: SharedStats,
}

/// The async side's handle on the loop (cheap to clone).
#[derive(Debug, Clone)]
pub struct ControlHandle {
    commands: SyncSender<Command>,
    /// Shared atomics.
    pub shared: Arc<Shared>,
    /// The configuration the loop runs with.
    pub config: ControlConfig,
    /// The robot model of both arms.
    pub robot: Arc<suture_kinematics::Robot>,
    /// Backend name.
    pub backend: &'static str,
}

/// The command queue is full or the loop has ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("the control loop is not accepting commands ({0})")]
pub struct SendError(&'static str);

impl ControlHandle {
    /// Queues a command without blocking.
    ///
    /// # Errors
    /// [`SendError`] when the queue is full or the loop has ended.
    pub fn send(&self, cmd: Command) -> Result<(), SendError> {
        self.commands.try_send(cmd).map_err(|e| match e {
            TrySendError::Full(_) => SendError("queue full"),
            TrySendError::Disconnected(_) => SendError("loop ended"),
        })
    }

    /// Requests the e-stop: honoured at the start of the next tick.
    pub fn estop(&self) {
        self.shared.estop.store(true, Ordering::SeqCst);
    }

    /// Clears the e-stop request (the brakes stay on until [`Command::ReleaseBrakes`]).
    pub fn clear_estop(&self) {
        self.shared.estop.store(false, Ordering::SeqCst);
    }

    /// Whether the e-stop is requested.
    pub fn estopped(&self) -> bool {
        self.shared.estop.load(Ordering::SeqCst)
    }
}

/// The loop's output channels, consumed by [`spawn_bridge`].
#[derive(Debug)]
pub struct Outputs {
    /// One frame per tick.
    pub telemetry: Receiver<Telemetry>,
    /// Loop events.
    pub events: Receiver<LoopEvent>,
    /// Finished trajectories, to be freed outside the loop.
    pub retired: Receiver<Box<Trajectory>>,
}

struct Exec {
    id: u64,
    trajectory: Box<Trajectory>,
    t: f64,
    cursor: usize,
    settle_s: f64,
}

#[derive(Clone, Copy)]
struct TeleopArm {
    q: [f64; MAX_DOF],
    last_tick: u64,
}

struct Loop {
    backend: Box<dyn RobotBackend>,
    cfg: ControlConfig,
    shared: Arc<Shared>,
    commands: Receiver<Command>,
    telemetry: SyncSender<Telemetry>,
    events: SyncSender<LoopEvent>,
    retired: SyncSender<Box<Trajectory>>,
    exec: Option<Exec>,
    held: bool,
    braked: bool,
    teleop: [Option<TeleopArm>; ARMS],
    clearance: Option<Box<CellClearance>>,
    ref_target: [[f64; MAX_DOF]; ARMS],
    lfd_target: [f64; MAX_DOF],
    /// Per arm, the blend weight w (33) of the last tick (NaN without a learned trajectory).
    blend_w: [f64; ARMS],
    target: [[f64; MAX_DOF]; ARMS],
    prev_target: [[f64; MAX_DOF]; ARMS],
    jaw: [f64; ARMS],
    dq: [f64; MAX_DOF],
    sim_time_s: f64,
    seq: u64,
    accumulator: f64,
    shutdown: bool,
}

/// Starts the loop on its own thread (`suture-control`).
///
/// # Errors
/// The OS refused the thread.
pub fn spawn(
    backend: Box<dyn RobotBackend>,
    cfg: ControlConfig,
) -> std::io::Result<(ControlHandle, Outputs, std::thread::JoinHandle<()>)> {
    let (handle, outputs, mut lp) = build(backend, cfg);
    let join = std::thread::Builder::new()
        .name("suture-control".to_owned())
        .spawn(move || lp.run())?;
    Ok((handle, outputs, join))
}

/// The loop and its channels, not yet running (all of its allocation happens here).
fn build(backend: Box<dyn RobotBackend>, cfg: ControlConfig) -> (ControlHandle, Outputs, Loop) {
    let (cmd_tx, cmd_rx) = sync_channel(64);
    let (tel_tx, tel_rx) = sync_channel(512);
    let (ev_tx, ev_rx) = sync_channel(1024);
    let (ret_tx, ret_rx) = sync_channel(16);
    let shared = Arc::new(Shared::default());
    let handle = ControlHandle {
        commands: cmd_tx,
        shared: shared.clone(),
        config: cfg,
        robot: backend.robot().clone(),
        backend: backend.name(),
    };
    let lp = Loop {
        backend,
        cfg,
        shared,
        commands: cmd_rx,
        telemetry: tel_tx,
        events: ev_tx,
        retired: ret_tx,
        exec: None,
        held: false,
        braked: false,
        teleop: [None; ARMS],
        clearance: None,
        ref_target: [[0.0; MAX_DOF]; ARMS],
        lfd_target: [0.0; MAX_DOF],
        blend_w: [f64::NAN; ARMS],
        target: [[0.0; MAX_DOF]; ARMS],
        prev_target: [[0.0; MAX_DOF]; ARMS],
        jaw: [0.0; ARMS],
        dq: [0.0; MAX_DOF],
        sim_time_s: 0.0,
        seq: 0,
        accumulator: 0.0,
        shutdown: false,
    };
    (
        handle,
        Outputs {
            telemetry: tel_rx,
            events: ev_rx,
            retired: ret_rx,
        },
        lp,
    )
}

impl Loop {
    fn run(&mut self) {
        // Every allocation of the loop happens here, before the first tick.
        let mut jitter = Histogram::new();
        let mut exec_h = Histogram::new();
        let nominal_us = self.cfg.period.as_secs_f64() * 1e6;
        let mut ticks = 0u64;
        let mut overruns = 0u64;
        let mut period_sum_us = 0.0;
        let start = Instant::now();
        let mut deadline = start;
        let mut last_start: Option<Instant> = None;
        let spin = match realtime::enter(self.cfg.rt_priority) {
            realtime::Scheduling::Fifo(p) => {
                tracing::info!(priority = p, "control loop runs under SCHED_FIFO");
                self.shared.stats.set_realtime_priority(p);
                self.cfg.rt_spin_us
            }
            realtime::Scheduling::Normal(errno) => {
                if self.cfg.rt_priority > 0 {
                    tracing::warn!(
                        priority = self.cfg.rt_priority,
                        ?errno,
                        "SCHED_FIFO refused; the control loop runs at normal priority"
                    );
                }
                self.cfg.spin_us
            }
        };
        let spin = Duration::from_micros(spin);
        while !self.shutdown {
            let tick_start = Instant::now();
            if let Some(prev) = last_start {
                let period_us = (tick_start - prev).as_secs_f64() * 1e6;
                period_sum_us += period_us;
                jitter.add((period_us - nominal_us).abs());
            }
            last_start = Some(tick_start);
            self.tick();
            ticks += 1;
            let work_us = tick_start.elapsed().as_secs_f64() * 1e6;
            exec_h.add(work_us);
            let late = tick_start.saturating_duration_since(deadline);
            if work_us > nominal_us || late > self.cfg.period {
                overruns += 1;
            }
            if ticks == 1 || ticks.is_multiple_of(100) {
                self.shared
                    .stats
                    .publish(ticks, overruns, period_sum_us, &jitter, &exec_h);
            }
            deadline += self.cfg.period;
            let now = Instant::now();
            if now > deadline + self.cfg.period {
                // Far behind (the machine was busy): restart the schedule, don't burst.
                deadline = now + self.cfg.period;
            }
            wait_until(deadline, spin);
        }
    }

    fn emit(&self, ev: LoopEvent) {
        if self.events.try_send(ev).is_err() {
            self.shared.stats.inc_events_dropped();
        }
    }

    fn retire(&self, exec: Exec) {
        // A full queue frees it here, which only happens if the bridge stalls.
        let _ = self.retired.try_send(exec.trajectory);
    }

    fn tick(&mut self) {
        // 1. The e-stop first, whatever else is queued.
        self.shared.stats.tick_started(self.seq);
        if self.shared.estop.load(Ordering::SeqCst) && !self.braked {
            self.backend.set_brakes(true);
            self.braked = true;
            self.shared.stats.estop_braked(self.seq);
            let interrupted = self.exec.take().map(|e| {
                let id = e.id;
                self.retire(e);
                id
            });
            self.teleop = [None; ARMS];
            self.emit(LoopEvent::EStopped {
                sim_time_s: self.sim_time_s,
                interrupted,
            });
        }
        // 1b. The teleop watchdog.
        for a in 0..ARMS {
            if let Some(t) = self.teleop[a]
                && self.seq.saturating_sub(t.last_tick) > TELEOP_WATCHDOG_TICKS
            {
                self.teleop[a] = None;
                self.backend.hold(a);
                self.emit(LoopEvent::TeleopHeld {
                    arm: a,
                    watchdog: true,
                });
            }
        }
        // 2. Commands (a bounded number per tick).
        for _ in 0..16 {
            match self.commands.try_recv() {
                Ok(cmd) => {
                    self.shared.stats.inc_commands();
                    self.handle(cmd);
                }
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => {
                    self.shutdown = true;
                    break;
                }
            }
        }
        // 3. Simulated control periods.
        self.accumulator += self.cfg.sim_speed;
        let steps = self.accumulator.floor();
        self.accumulator -= steps;
        let dt = self.cfg.period.as_secs_f64();
        let steps = steps as u64;
        for _ in 0..steps {
            self.control_step(dt);
        }
        self.shared.stats.add_sim_steps(steps);
        if self.backend.sense().is_err() {
            self.shared.stats.inc_refused();
        }
        // 4. Telemetry.
        let (executing, progress) = match &self.exec {
            Some(e) => (
                Some(e.id),
                (e.t / e.trajectory.duration_s().max(1e-9)).min(1.0),
            ),
            None => (None, 0.0),
        };
        let frame = Telemetry {
            seq: self.seq,
            sim_time_s: self.sim_time_s,
            arms: [*self.backend.state(0), *self.backend.state(1)],
            braked: self.braked || self.backend.brakes(),
            executing,
            progress,
            held: self.held,
            teleop: [self.teleop[0].is_some(), self.teleop[1].is_some()],
            world: self.backend.world().copied(),
            cues: [ArmCues::NONE; ARMS],
            blend_w: if self.exec.is_some() {
                self.blend_w
            } else {
                [f64::NAN; ARMS]
            },
        };
        self.seq += 1;
        if self.telemetry.try_send(frame).is_err() {
            self.shared.stats.inc_telemetry_dropped();
        }
    }

    fn handle(&mut self, cmd: Command) {
        match cmd {
            Command::Execute { id, trajectory } => {
                let why = if self.braked {
                    Some(FailReason::Braked)
                } else if self.exec.is_some() {
                    Some(FailReason::Busy)
                } else {
                    self.start_gap(&trajectory)
                };
                let exec = Exec {
                    id,
                    trajectory,
                    t: 0.0,
                    cursor: 0,
                    settle_s: 0.0,
                };
                if let Some(why) = why {
                    self.retire(exec);
                    self.emit(LoopEvent::Refused { id, why });
                    return;
                }
                let mut cursor = 0;
                exec.trajectory
                    .sample(0.0, &mut cursor, &mut self.prev_target, &mut self.jaw);
                self.ref_target = self.prev_target;
                self.blend_into_targets(&exec.trajectory, (0, 0, 0.0), true, 0.0);
                self.teleop = [None; ARMS];
                self.exec = Some(exec);
                self.held = false;
                self.emit(LoopEvent::Started { id });
            }
            Command::Hold => {
                self.held = true;
                self.release_teleop();
            }
            Command::Resume => self.held = false,
            Command::Teleop { arm, q, jaw, dt_s } => self.teleop_target(arm, &q, jaw, dt_s),
            Command::TeleopRelease { arm } => {
                if arm < ARMS && self.teleop[arm].take().is_some() {
                    self.backend.hold(arm);
                    self.emit(LoopEvent::TeleopHeld {
                        arm,
                        watchdog: false,
                    });
                }
            }
            Command::Stop => {
                if let Some(e) = self.exec.take() {
                    self.retire(e);
                }
                self.release_teleop();
                self.held = false;
                for a in 0..ARMS {
                    self.backend.hold(a);
                }
            }
            Command::ReleaseBrakes => {
                if self.braked && !self.shared.estop.load(Ordering::SeqCst) {
                    self.backend.set_brakes(false);
                    self.braked = false;
                    for a in 0..ARMS {
                        self.backend.hold(a);
                    }
                    self.emit(LoopEvent::BrakesReleased);
                }
            }
            Command::LoadNeedle(scene) => self.backend.load_needle(&scene),
            Command::ImageTip => {
                let image = self.backend.image_tip();
                self.emit(LoopEvent::TipImaged { image });
            }
            Command::SetClearance(c) => self.clearance = c,
            Command::Replace(mut backend) => {
                let why = if self.exec.is_some() || self.teleop.iter().any(Option::is_some) {
                    Some(FailReason::Busy)
                } else if backend.robot().dof() != self.backend.robot().dof() {
                    Some(FailReason::Backend)
                } else {
                    None
                };
                if let Some(why) = why {
                    self.emit(LoopEvent::CellRefused { why });
                    return;
                }
                backend.set_brakes(self.braked);
                for a in 0..ARMS {
                    backend.hold(a);
                }
                // The old backend is freed here: a rare command, not a tick's work.
                self.backend = backend;
                self.held = false;
                self.emit(LoopEvent::CellRebuilt);
            }
            Command::Shutdown => self.shutdown = true,
        }
    }

    fn release_teleop(&mut self) {
        for a in 0..ARMS {
            if self.teleop[a].take().is_some() {
                self.backend.hold(a);
                self.emit(LoopEvent::TeleopHeld {
                    arm: a,
                    watchdog: false,
                });
            }
        }
    }

    /// Checks and applies one teleop target (no allocation).
    fn teleop_target(&mut self, arm: usize, q: &[f64; MAX_DOF], jaw: f64, dt_s: f64) {
        if arm >= ARMS {
            return;
        }
        let refuse = |lp: &mut Self, why| {
            if lp.teleop[arm].take().is_some() {
                lp.backend.hold(arm);
            }
            lp.emit(LoopEvent::TeleopRefused { arm, why });
        };
        if self.braked {
            return refuse(self, FailReason::Braked);
        }
        if self.exec.is_some() {
            return refuse(self, FailReason::Busy);
        }
        let robot = self.backend.robot().clone();
        let n = robot.dof();
        if robot.check_limits(&q[..n]).is_err() || !(0.0..=1.0).contains(&jaw) {
            return refuse(self, FailReason::JointLimit { arm });
        }
        let first = self.teleop[arm].is_none();
        if first {
            // The first target must start where the arm is.
            let s = self.backend.state(arm);
            let far = (0..n).any(|i| (q[i] - s.q[i]).abs() > self.cfg.start_tolerance_rad);
            if far {
                return refuse(self, FailReason::StartGap { arm });
            }
        } else if let Some(prev) = self.teleop[arm] {
            let dt = if dt_s.is_finite() {
                dt_s.max(self.cfg.period.as_secs_f64())
            } else {
                self.cfg.period.as_secs_f64()
            };
            for ((v, x), p) in self.dq[..n].iter_mut().zip(&q[..n]).zip(&prev.q[..n]) {
                *v = (x - p) / dt;
            }
            if robot.check_velocity(&self.dq[..n]).is_err() {
                return refuse(self, FailReason::VelocityLimit { arm });
            }
        }
        if let Some(c) = self.clearance.as_mut() {
            let other = 1 - arm;
            let q_other = match self.teleop[other] {
                Some(t) => t.q,
                None => self.backend.state(other).q,
            };
            let (p, s) = if arm == 0 {
                (&q[..n], &q_other[..n])
            } else {
                (&q_other[..n], &q[..n])
            };
            // Teleoperation may bring the instrument tips together (handover, knot). A target
            // inside the clearance is refused unless it moves out of it (an arm that is inside
            // can always back away).
            if c.check(Contact::Instruments, p, s).is_err() {
                let after = c.last_margin_m();
                let q_prev = self.teleop[arm].map_or(self.backend.state(arm).q, |t| t.q);
                let (p0, s0) = if arm == 0 {
                    (&q_prev[..n], &q_other[..n])
                } else {
                    (&q_other[..n], &q_prev[..n])
                };
                let before = match c.check(Contact::Instruments, p0, s0) {
                    Ok(()) => f64::INFINITY,
                    Err(_) => c.last_margin_m(),
                };
                if after.is_nan() || after <= before {
                    return refuse(self, FailReason::Clearance { arm });
                }
            }
        }
        if self.backend.set_target(arm, &q[..n], jaw).is_err() {
            return refuse(self, FailReason::Backend);
        }
        self.teleop[arm] = Some(TeleopArm {
            q: *q,
            last_tick: self.seq,
        });
        if first {
            self.emit(LoopEvent::TeleopEngaged { arm });
        }
    }

    /// Blends `self.ref_target` with the trajectory's learned samples on `seg` into
    /// `self.target` (or `self.prev_target` when `initial`), per (32)-(33); arms without a
    /// learned trajectory take the reference.
    fn blend_into_targets(
        &mut self,
        t: &Trajectory,
        seg: (usize, usize, f64),
        initial: bool,
        dt: f64,
    ) {
        let n = t.dof;
        for a in 0..ARMS {
            let out = if initial {
                &mut self.prev_target[a]
            } else {
                &mut self.target[a]
            };
            out[..n].copy_from_slice(&self.ref_target[a][..n]);
            let prev = if initial { f64::NAN } else { self.blend_w[a] };
            self.blend_w[a] = f64::NAN;
            if t.sample_lfd(a, seg, &mut self.lfd_target[..n]) {
                let q_now = self.backend.state(a).q();
                let w = trajectory::rate_limited_w(
                    prev,
                    t.blend_weight(a, q_now, &self.ref_target[a][..n]),
                    dt,
                );
                self.blend_w[a] = w;
                // Lengths match by construction; on a mismatch the reference stays.
                let _ = blend(
                    w,
                    &self.lfd_target[..n],
                    &self.ref_target[a][..n],
                    &mut out[..n],
                );
            }
        }
    }

    fn start_gap(&self, t: &Trajectory) -> Option<FailReason> {
        if t.is_empty() || t.dof != self.backend.robot().dof() {
            return Some(FailReason::Backend);
        }
        for a in 0..ARMS {
            let q = self.backend.state(a).q();
            let far = t
                .q_at(a, 0)
                .iter()
                .zip(q)
                .any(|(x, y)| (x - y).abs() > self.cfg.start_tolerance_rad);
            if far {
                return Some(FailReason::StartGap { arm: a });
            }
        }
        None
    }

    fn fail(&mut self, why: FailReason) {
        if let Some(e) = self.exec.take() {
            let id = e.id;
            self.retire(e);
            self.shared.stats.inc_refused();
            for a in 0..ARMS {
                self.backend.hold(a);
            }
            self.emit(LoopEvent::Failed { id, why });
        }
    }

    fn control_step(&mut self, dt: f64) {
        if self.braked {
            return;
        }
        self.sim_time_s += dt;
        if let Some(why) = self.follow(dt) {
            self.fail(why);
        }
        // Cannot fail with checked inputs; a failure holds the arms.
        if self.backend.step(dt).is_err() {
            self.fail(FailReason::Backend);
        }
    }

    /// One period of trajectory following; `Some(reason)` to abandon it.
    fn follow(&mut self, dt: f64) -> Option<FailReason> {
        let held = self.held;
        let mut exec = self.exec.take()?;
        if !held {
            exec.t += dt;
        }
        let seg = exec.trajectory.segment(exec.t, &mut exec.cursor);
        exec.trajectory.sample(
            exec.t,
            &mut exec.cursor,
            &mut self.ref_target,
            &mut self.jaw,
        );
        self.blend_into_targets(&exec.trajectory, seg, false, if held { 0.0 } else { dt });
        self.exec = Some(exec);
        let exec = self.exec.as_mut()?;
        let robot = self.backend.robot().clone();
        let n = robot.dof();
        for a in 0..ARMS {
            if robot.check_limits(&self.target[a][..n]).is_err() {
                return Some(FailReason::JointLimit { arm: a });
            }
            for i in 0..n {
                self.dq[i] = (self.target[a][i] - self.prev_target[a][i]) / dt;
            }
            if robot.check_velocity(&self.dq[..n]).is_err() {
                return Some(FailReason::VelocityLimit { arm: a });
            }
        }
        if let Some(c) = self.clearance.as_mut()
            && let Err(v) = c.check(
                exec.trajectory.contact,
                &self.target[0][..n],
                &self.target[1][..n],
            )
        {
            return Some(FailReason::Clearance {
                arm: usize::from(v.arm == suture_planner::Arm::Secondary),
            });
        }
        for a in 0..ARMS {
            if self
                .backend
                .set_target(a, &self.target[a][..n], self.jaw[a])
                .is_err()
            {
                return Some(FailReason::Backend);
            }
        }
        self.prev_target = self.target;
        if exec.t >= exec.trajectory.duration_s() {
            exec.settle_s += dt;
            let settled = (0..ARMS).all(|a| {
                let s = self.backend.state(a);
                (0..n).all(|i| {
                    (s.q[i] - self.target[a][i]).abs() <= self.cfg.settle_tolerance_rad
                        && s.dq[i].abs() <= self.cfg.settle_velocity_rad_s
                }) && (s.jaw - self.jaw[a]).abs() <= 1e-3
            });
            if settled {
                let id = exec.id;
                let last = exec.trajectory.len().saturating_sub(1);
                let mut reference_error_rad = [0.0; ARMS];
                for (a, err) in reference_error_rad.iter_mut().enumerate() {
                    *err = joint_distance(self.backend.state(a).q(), exec.trajectory.q_at(a, last));
                }
                if let Some(e) = self.exec.take() {
                    self.retire(e);
                }
                let world = self.backend.world().map(|w| w.check);
                self.emit(LoopEvent::Completed {
                    id,
                    sim_time_s: self.sim_time_s,
                    reference_error_rad,
                    world,
                    settled: SettledArms::of(self.backend.state(0), self.backend.state(1)),
                });
            } else if exec.settle_s > self.cfg.settle_timeout_s {
                return Some(FailReason::SettleTimeout);
            }
        }
        None
    }
}

/// Sleeps until `spin` before `deadline`, then busy-waits to it.
fn wait_until(deadline: Instant, spin: Duration) {
    let now = Instant::now();
    if deadline <= now {
        return;
    }
    let left = deadline - now;
    if left > spin {
        std::thread::sleep(left - spin);
    }
    while Instant::now() < deadline {
        std::hint::spin_loop();
    }
}

/// Per arm, mu, H and the force cue of a frame's joints ([`ArmCues`]); an arm whose
/// computation fails keeps [`ArmCues::NONE`].
pub fn arm_cues(
    robot: &suture_kinematics::Robot,
    ws: &mut suture_kinematics::Workspace,
    frame: &Telemetry,
) -> [ArmCues; ARMS] {
    let cost = suture_kinematics::HapticCost::default();
    let mut out = [ArmCues::NONE; ARMS];
    for (o, s) in out.iter_mut().zip(&frame.arms) {
        if let Ok(cue) = cost.force_cue(robot, s.q(), ws) {
            *o = ArmCues {
                mu: cue.cost.manipulability,
                h: cue.cost.total,
                force_cue: cue.force(),
            };
        }
    }
    out
}

/// Moves the loop's outputs into tokio: the latest telemetry frame into a `watch`, every loop
/// event into an unbounded channel, retired trajectories to the allocator. A plain thread
/// (`suture-telemetry`) that polls every 2 ms, so the control loop never meets a waker lock.
/// With `robot`, it fills in the frames' [`ArmCues`] for the watch at most every 10 ms (the
/// stream's rate; frames in between carry the last ones). It ends when the loop has ended.
///
/// # Errors
/// The OS refused the thread.
pub fn spawn_bridge(
    out: Outputs,
    telemetry: tokio::sync::watch::Sender<Telemetry>,
    events: tokio::sync::mpsc::UnboundedSender<LoopEvent>,
    frames: Option<SyncSender<Telemetry>>,
    robot: Option<Arc<suture_kinematics::Robot>>,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new()
        .name("suture-telemetry".to_owned())
        .spawn(move || {
            let mut ws = robot.as_ref().map(|r| r.workspace());
            let mut cues = [ArmCues::NONE; ARMS];
            let mut last_cues: Option<Instant> = None;
            loop {
                let mut latest = None;
                let mut ended = false;
                loop {
                    match out.telemetry.try_recv() {
                        Ok(f) => {
                            if let Some(tx) = &frames {
                                let _ = tx.try_send(f);
                            }
                            latest = Some(f);
                        }
                        Err(TryRecvError::Empty) => break,
                        Err(TryRecvError::Disconnected) => {
                            ended = true;
                            break;
                        }
                    }
                }
                if let Some(mut f) = latest {
                    if let (Some(r), Some(ws)) = (&robot, ws.as_mut())
                        && last_cues.is_none_or(|t| t.elapsed() >= Duration::from_millis(10))
                    {
                        cues = arm_cues(r, ws, &f);
                        last_cues = Some(Instant::now());
                    }
                    f.cues = cues;
                    telemetry.send_replace(f);
                }
                while let Ok(ev) = out.events.try_recv() {
                    let _ = events.send(ev);
                }
                while out.retired.try_recv().is_ok() {}
                if ended {
                    break;
                }
                std::thread::sleep(Duration::from_millis(2));
            }
        })
}

#[cfg(test)]
mod tests_support {
    use super::*;
    use crate::sim::{SimCell, SimParams};
    use suture_planner::Plan;

    pub fn start(speed: f64) -> (ControlHandle, Outputs, std::thread::JoinHandle<()>) {
        let plan = Plan::default_plan();
        let sim = SimCell::new(&plan, SimParams::default()).unwrap();
        let cfg = ControlConfig {
            sim_speed: speed,
            ..ControlConfig::default()
        };
        spawn(Box::new(sim), cfg).unwrap()
    }

    pub fn wait_event(out: &Outputs, pred: impl Fn(&LoopEvent) -> bool) -> LoopEvent {
        let until = Instant::now() + Duration::from_secs(20);
        while Instant::now() < until {
            while let Ok(ev) = out.events.try_recv() {
                if pred(&ev) {
                    return ev;
                }
            }
            while out.telemetry.try_recv().is_ok() {}
            std::thread::sleep(Duration::from_millis(1));
        }
        panic!("no such event");
    }

    pub fn latest(out: &Outputs) -> Telemetry {
        std::thread::sleep(Duration::from_millis(5));
        let mut last = None;
        while let Ok(t) = out.telemetry.try_recv() {
            last = Some(t);
        }
        last.unwrap()
    }

    /// Executes a trajectory to its end; the frame after it completed.
    pub fn run(h: &ControlHandle, out: &Outputs, id: u64, t: Trajectory) -> Telemetry {
        t.validate(&h.robot).unwrap();
        h.send(Command::Execute {
            id,
            trajectory: Box::new(t),
        })
        .unwrap();
        let ev = wait_event(out, |e| {
            matches!(
                e,
                LoopEvent::Completed { .. } | LoopEvent::Failed { .. } | LoopEvent::Refused { .. }
            )
        });
        assert!(matches!(ev, LoopEvent::Completed { .. }), "{ev:?}");
        latest(out)
    }
}

#[cfg(test)]
mod tests {
    use super::tests_support::*;
    use super::*;
    use suture_lfd::blend::blend_weight;
    use suture_planner::{MotionPlanner, MotionSettings, Plan};

    #[test]
    fn executes_a_planned_primitive_and_settles_at_its_end() {
        let (h, out, join) = start(20.0);
        let plan = Plan::default_plan();
        let mut mp = MotionPlanner::new(&plan, MotionSettings::default()).unwrap();
        let home = mp.home_state();
        let m = mp
            .plan(suture_planner::PrimitiveKind::Approach, 0, &home)
            .unwrap();
        let traj = Trajectory::from_motion_plan(&m);
        traj.validate(&h.robot).unwrap();
        h.send(Command::Execute {
            id: 7,
            trajectory: Box::new(traj.clone()),
        })
        .unwrap();
        let ev = wait_event(&out, |e| {
            matches!(
                e,
                LoopEvent::Completed { .. } | LoopEvent::Failed { .. } | LoopEvent::Refused { .. }
            )
        });
        assert!(matches!(ev, LoopEvent::Completed { id: 7, .. }), "{ev:?}");
        let t = latest(&out);
        let end = traj.q_at(0, traj.len() - 1);
        for (i, (a, b)) in t.arms[0].q().iter().zip(end).enumerate() {
            assert!((a - b).abs() < 6e-3, "joint {i}: {a} vs {b}");
        }
        h.send(Command::Shutdown).unwrap();
        join.join().unwrap();
    }

    /// [plan-truth] the loop's safety layer: a trajectory that drives the primary through the
    /// secondary is abandoned at the first target inside the clearance, before it reaches the
    /// robot; the arm stops short of the collision (checked with the same capsule model,
    /// independently of the loop, on the arm's measured joints).
    #[test]
    fn a_trajectory_into_the_other_arm_is_stopped_at_the_clearance() {
        let (h, out, join) = start(5.0);
        let plan = Plan::default_plan();
        let policy = suture_planner::ClearancePolicy::default();
        let guard = suture_planner::CellClearance::new(&plan, policy).unwrap();
        h.send(Command::SetClearance(Some(Box::new(guard))))
            .unwrap();
        let robot = h.robot.clone();
        let home = robot.home().to_vec();
        let mut into = home.clone();
        into[0] = 0.0;
        into[1] = 1.2;
        into[3] = -0.3;
        let mut check = suture_planner::CellClearance::new(&plan, policy).unwrap();
        assert!(
            check.check(Contact::None, &into, &home).is_err(),
            "the end collides"
        );
        let traj = Trajectory::new(
            robot.dof(),
            vec![0.0, 4.0],
            [
                [home.clone(), into.clone()].concat(),
                [home.clone(), home.clone()].concat(),
            ],
            [vec![0.0, 0.0], vec![0.0, 0.0]],
        );
        traj.validate(&robot).unwrap();
        h.send(Command::Execute {
            id: 3,
            trajectory: Box::new(traj),
        })
        .unwrap();
        let ev = wait_event(&out, |e| {
            matches!(
                e,
                LoopEvent::Completed { .. } | LoopEvent::Failed { .. } | LoopEvent::Refused { .. }
            )
        });
        assert!(
            matches!(
                ev,
                LoopEvent::Failed {
                    id: 3,
                    why: FailReason::Clearance { .. }
                }
            ),
            "{ev:?}"
        );
        std::thread::sleep(Duration::from_millis(300));
        let t = latest(&out);
        let q = t.arms[0].q().to_vec();
        check
            .check(Contact::None, &q, t.arms[1].q())
            .unwrap_or_else(|v| panic!("the arm went into the clearance: {}", check.describe(&v)));
        let moved = (q[1] - home[1]).abs();
        assert!(moved > 0.1, "it moved before being stopped ({moved} rad)");
        h.send(Command::Shutdown).unwrap();
        join.join().unwrap();
    }

    #[test]
    fn estop_mid_trajectory_stops_motion_within_a_tick_and_refuses_new_work() {
        let (h, out, join) = start(1.0);
        let robot = h.robot.clone();
        let home = robot.home().to_vec();
        let mut end = home.clone();
        end[0] += 1.0;
        let traj = Trajectory::new(
            robot.dof(),
            vec![0.0, 1.0],
            [
                [home.clone(), end].concat(),
                [home.clone(), home.clone()].concat(),
            ],
            [vec![0.0, 0.0], vec![0.0, 0.0]],
        );
        traj.validate(&robot).unwrap();
        h.send(Command::Execute {
            id: 1,
            trajectory: Box::new(traj.clone()),
        })
        .unwrap();
        wait_event(&out, |e| matches!(e, LoopEvent::Started { id: 1 }));
        std::thread::sleep(Duration::from_millis(300));
        h.estop();
        let ev = wait_event(&out, |e| matches!(e, LoopEvent::EStopped { .. }));
        assert!(matches!(
            ev,
            LoopEvent::EStopped {
                interrupted: Some(1),
                ..
            }
        ));
        let a = latest(&out);
        assert!(a.braked);
        assert!(a.arms[0].q[0] > home[0] + 0.01, "it was moving");
        std::thread::sleep(Duration::from_millis(200));
        let b = latest(&out);
        assert_eq!(a.arms[0].q, b.arms[0].q, "no motion after the e-stop");
        h.send(Command::Execute {
            id: 2,
            trajectory: Box::new(traj),
        })
        .unwrap();
        let ev = wait_event(&out, |e| matches!(e, LoopEvent::Refused { .. }));
        assert_eq!(
            ev,
            LoopEvent::Refused {
                id: 2,
                why: FailReason::Braked
            }
        );
        h.send(Command::Shutdown).unwrap();
        join.join().unwrap();
    }

    #[test]
    fn a_learned_trajectory_is_blended_with_the_reference_by_32_33() {
        let (h, out, join) = start(20.0);
        let robot = h.robot.clone();
        let home = robot.home().to_vec();
        let mut end = home.clone();
        end[0] += 0.2;
        // q_LfD: the reference offset by 0.3 rad on joint 1 at every sample.
        let offset = |q: &[f64]| {
            let mut q = q.to_vec();
            q[1] += 0.3;
            q
        };
        let mut traj = Trajectory::new(
            robot.dof(),
            vec![0.0, 0.5, 1.0],
            [
                [home.clone(), home.clone(), end.clone()].concat(),
                [home.clone(), home.clone(), home.clone()].concat(),
            ],
            [vec![0.0; 3], vec![0.0; 3]],
        );
        traj.lfd[0] = Some([offset(&home), offset(&home), offset(&end)].concat());
        traj.blend_k = 0.1;
        traj.validate(&robot).unwrap();
        h.send(Command::Execute {
            id: 3,
            trajectory: Box::new(traj),
        })
        .unwrap();
        let ev = wait_event(&out, |e| {
            matches!(
                e,
                LoopEvent::Completed { .. } | LoopEvent::Failed { .. } | LoopEvent::Refused { .. }
            )
        });
        assert!(matches!(ev, LoopEvent::Completed { id: 3, .. }), "{ev:?}");
        let t = latest(&out);
        // Settled at q = w q_LfD + (1 - w) q_ref with d = ||q - q_ref|| = w 0.3 (a fixed point).
        let d = t.arms[0].q[1] - end[1];
        let w = blend_weight(0.1, d);
        assert!(d > 0.0 && (d - w * 0.3).abs() < 2e-3, "d = {d}, w = {w}");
        assert!((t.arms[0].q[0] - end[0]).abs() < 6e-3);
        // The secondary had no model: it follows the reference.
        assert!((t.arms[1].q[1] - home[1]).abs() < 1e-3);
        h.send(Command::Shutdown).unwrap();
        join.join().unwrap();
    }

    #[test]
    fn teleop_targets_move_the_arm_and_the_watchdog_holds_it() {
        let (h, out, join) = start(1.0);
        let robot = h.robot.clone();
        let mut q = [0.0; MAX_DOF];
        q[..robot.dof()].copy_from_slice(robot.home());
        // 0.3 s of targets at 2 ms, 0.5 rad/s on joint 0.
        for _ in 0..150 {
            q[0] += 0.5 * 0.002;
            h.send(Command::Teleop {
                arm: 0,
                q,
                jaw: 0.0,
                dt_s: 0.002,
            })
            .unwrap();
            std::thread::sleep(Duration::from_millis(2));
        }
        wait_event(&out, |e| matches!(e, LoopEvent::TeleopEngaged { arm: 0 }));
        let ev = wait_event(&out, |e| matches!(e, LoopEvent::TeleopHeld { .. }));
        assert_eq!(
            ev,
            LoopEvent::TeleopHeld {
                arm: 0,
                watchdog: true
            }
        );
        let a = latest(&out);
        assert!(a.arms[0].q[0] > robot.home()[0] + 0.05, "it moved");
        std::thread::sleep(Duration::from_millis(300));
        let b = latest(&out);
        assert!((a.arms[0].q[0] - b.arms[0].q[0]).abs() < 0.02);
        std::thread::sleep(Duration::from_millis(200));
        let c = latest(&out);
        assert!((b.arms[0].q[0] - c.arms[0].q[0]).abs() < 1e-4, "held");
        // A jump is refused.
        q[0] = c.arms[0].q[0] + 0.5;
        h.send(Command::Teleop {
            arm: 0,
            q,
            jaw: 0.0,
            dt_s: 0.002,
        })
        .unwrap();
        let ev = wait_event(&out, |e| matches!(e, LoopEvent::TeleopRefused { .. }));
        assert!(
            matches!(
                ev,
                LoopEvent::TeleopRefused {
                    arm: 0,
                    why: FailReason::StartGap { arm: 0 }
                }
            ),
            "{ev:?}"
        );
        h.send(Command::Shutdown).unwrap();
        join.join().unwrap();
    }
}

#[cfg(test)]
mod world_tests {
    use super::tests_support::*;
    use super::*;
    use suture_planner::{MotionPlanner, MotionSettings, Plan, PrimitiveKind};

    #[test]
    fn grasp_and_insert_through_the_loop_hit_the_planned_points() {
        let (h, out, join) = start(50.0);
        let plan = Plan::default_plan();
        let mut mp = MotionPlanner::new(&plan, MotionSettings::default()).unwrap();
        let mut state = mp.home_state();
        let mut id = 0;
        for kind in [
            PrimitiveKind::Approach,
            PrimitiveKind::Grasp,
            PrimitiveKind::Insert,
        ] {
            let m = mp.plan(kind, 0, &state).unwrap();
            state = MotionPlanner::end_state(&m);
            id += 1;
            let mut traj = Trajectory::from_motion_plan(&m);
            if kind == PrimitiveKind::Insert {
                crate::supervisor::limit_tip_speed(&mut mp, &mut traj).unwrap();
            }
            let t = run(&h, &out, id, traj);
            let w = t.world.unwrap();
            eprintln!("{kind:?}: {:?}", w.check);
        }
        let t = latest(&out);
        let c = t.world.unwrap().check;
        let s = plan.stitches[0];
        let ins = plan.to_world(s.insertion_cm);
        let exit = plan.to_world(s.exit_cm);
        let e = nalgebra::Point3::from(c.entry_m.unwrap());
        let x = nalgebra::Point3::from(c.exit_m.unwrap());
        eprintln!(
            "entry {e} vs {ins}: {:.3} mm; exit {x} vs {exit}: {:.3} mm",
            (e - ins).norm() * 1e3,
            (x - exit).norm() * 1e3
        );
        assert_eq!(c.holder, Some(0));
        let tol = crate::supervisor::ENTRY_TOLERANCE_M;
        assert!((e - ins).norm() < tol && (x - exit).norm() < tol);
        h.send(Command::Shutdown).unwrap();
        join.join().unwrap();
    }

    #[test]
    fn a_grasp_where_the_needle_is_not_grasps_nothing() {
        // The assistant puts the needle 1 cm off the planned stand: the planned grasp closes
        // the jaw on air.
        let (h, out, join) = start(50.0);
        let plan = Plan::default_plan();
        let mut scene = crate::sim::Scene::of_plan(&plan);
        scene.stand.translation.vector.x += 0.01;
        h.send(Command::LoadNeedle(scene)).unwrap();
        let mut mp = MotionPlanner::new(&plan, MotionSettings::default()).unwrap();
        let mut state = mp.home_state();
        for (id, kind) in [PrimitiveKind::Approach, PrimitiveKind::Grasp]
            .into_iter()
            .enumerate()
        {
            let m = mp.plan(kind, 0, &state).unwrap();
            state = MotionPlanner::end_state(&m);
            run(&h, &out, id as u64, Trajectory::from_motion_plan(&m));
        }
        let w = latest(&out).world.unwrap();
        assert_eq!(w.check.holder, None);
        assert_eq!(w.check.needles_loaded, 2);
        let stand = scene.stand.translation.vector;
        assert!(
            (w.needle.position_m[0] - stand.x).abs() < 1e-12,
            "the needle stayed"
        );
        h.send(Command::Shutdown).unwrap();
        join.join().unwrap();
    }
}

/// A counting global allocator (per thread, so parallel tests do not interfere) for the
/// no-allocation tests of the loop and the simulated world.
#[cfg(test)]
pub(crate) mod counting_alloc {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;

    struct Counting;

    thread_local! {
        static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
    }

    // SAFETY: forwards to the system allocator; only counts.
    #[allow(unsafe_code)]
    unsafe impl GlobalAlloc for Counting {
        unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
            let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
            unsafe { System.alloc(layout) }
        }
        unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
            unsafe { System.dealloc(ptr, layout) }
        }
        unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
            let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
            unsafe { System.realloc(ptr, layout, new_size) }
        }
    }

    #[global_allocator]
    static GLOBAL: Counting = Counting;

    /// Allocations of this thread so far.
    pub fn allocations() -> usize {
        ALLOCATIONS.with(|c| c.get())
    }
}

#[cfg(test)]
mod alloc_tests {
    use super::counting_alloc::allocations;
    use super::*;
    use crate::sim::{SimCell, SimParams};
    use suture_planner::{MotionPlanner, MotionSettings, Plan, PrimitiveKind};

    #[test]
    fn loop_ticks_with_the_world_allocate_nothing() {
        // Setup (allowed to allocate): a loop at 20x running approach and grasp, so the world
        // sees the jaw open, close on the needle, attach and carry it.
        let plan = Plan::default_plan();
        let sim = SimCell::new(&plan, SimParams::default()).unwrap();
        let cfg = ControlConfig {
            sim_speed: 20.0,
            ..ControlConfig::default()
        };
        let (h, out, mut lp) = build(Box::new(sim), cfg);
        // Every target also passes the cell's clearance check.
        h.send(Command::SetClearance(Some(Box::new(
            suture_planner::CellClearance::new(&plan, suture_planner::ClearancePolicy::default())
                .unwrap(),
        ))))
        .unwrap();
        let mut mp = MotionPlanner::new(&plan, MotionSettings::default()).unwrap();
        let home = mp.home_state();
        let a = mp.plan(PrimitiveKind::Approach, 0, &home).unwrap();
        let g = mp
            .plan(PrimitiveKind::Grasp, 0, &MotionPlanner::end_state(&a))
            .unwrap();
        let mut trajectories = vec![
            Box::new(Trajectory::from_motion_plan(&a)),
            Box::new(Trajectory::from_motion_plan(&g)),
        ];
        let mut allocated = 0;
        let mut ticks = 0;
        for (id, t) in trajectories.drain(..).enumerate() {
            h.send(Command::Execute {
                id: id as u64,
                trajectory: t,
            })
            .unwrap();
            h.send(Command::ImageTip).unwrap();
            let before = allocations();
            for _ in 0..400 {
                lp.tick();
                ticks += 1;
                if lp.exec.is_none() {
                    break;
                }
            }
            allocated += allocations() - before;
            // Drain outside the counted region (the loop's channels are bounded).
            while out.telemetry.try_recv().is_ok() {}
            while out.events.try_recv().is_ok() {}
            while out.retired.try_recv().is_ok() {}
        }
        assert_eq!(allocated, 0, "{allocated} allocations in {ticks} ticks");
        assert!(
            lp.clearance.is_some(),
            "the clearance check ran in those ticks"
        );
        let w = lp.backend.world().unwrap();
        assert_eq!(w.check.holder, Some(0), "the grasp attached the needle");
        assert!(ticks > 20, "{ticks}");
    }
}
