//! The loop itself: [`build`] (channels and buffers, all of the loop's allocation),
//! [`Loop::tick`] (one real tick) and [`spawn`] (the named, paced thread); see the crate docs.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, TrySendError, sync_channel};
use std::time::{Duration, Instant};

use serde::Serialize;
use suture_lfd::blend::blend;

use suture_planner::{CellClearance, Contact};

use crate::backend::{ARMS, ArmState, MAX_DOF, RobotBackend};
use crate::realtime;
use crate::scene::{SceneLayout, TipImage, WorldCheck, WorldState};
use crate::stats::{Histogram, SharedStats};
use crate::trajectory::{self, Trajectory};

/// Real ticks (1 ms) without a teleop target after which the arm is held: 200 ms.
pub const TELEOP_WATCHDOG_TICKS: u64 = 200;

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
    /// Place a fresh needle and thread on the stand of this layout (the simulated assistant;
    /// ignored by a backend without a [`Scene`](crate::Scene)).
    LoadNeedle(SceneLayout),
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
    /// The robot faulted, went silent or was lost under the running trajectory (a real arm's
    /// FAULT with its reason, a measurement watchdog, joints outside the limits).
    Robot {
        /// What the robot reported (a whole sentence, for `last_error`).
        fault: &'static str,
    },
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
        /// Simulated time of its first sample (s): the clock recordings stamp segments with.
        sim_time_s: f64,
    },
    /// A trajectory ended and the arms settled at its end.
    Completed {
        /// Its id.
        id: u64,
        /// Simulated time when it settled (s).
        sim_time_s: f64,
        /// Per arm, the joint distance `||q - q_ref(end)||` (rad; radian-equivalents, see
        /// `Robot::joint_distance`) of the settled arm from the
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
        /// Simulated time when it was abandoned (s).
        sim_time_s: f64,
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
    /// Real tick period, and the control period the backend's [`Clock`](crate::Clock) counts.
    pub period: Duration,
    /// Busy-wait this long before each deadline instead of sleeping (us), at normal priority.
    pub spin_us: u64,
    /// `SCHED_FIFO` priority for the control thread (1..=99; 0: normal scheduling). Refused
    /// by the OS, the loop runs at normal priority and says so in the diagnostics.
    pub rt_priority: u8,
    /// The busy-wait under `SCHED_FIFO` (us): longer, since a FIFO thread that spins cannot be
    /// preempted by ordinary work, and the sleep's wake-up is what jitters.
    pub rt_spin_us: u64,
    /// Largest distance of a trajectory's first sample from the arm, per joint (rad; times
    /// [`suture_kinematics::JointKind::per_rad`] for a prismatic joint: 0.05 is 5 mm of a
    /// PSM's insertion).
    pub start_tolerance_rad: f64,
    /// Settled: every joint within this of the end (rad, prismatic joints scaled alike) ...
    pub settle_tolerance_rad: f64,
    /// ... and slower than this (rad/s, prismatic joints scaled alike).
    pub settle_velocity_rad_s: f64,
    /// How long (simulated s) to wait for settling after the last sample.
    pub settle_timeout_s: f64,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            period: Duration::from_millis(1),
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
    /// Control periods per real tick of the backend's clock (1: real time).
    pub speed: f64,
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

/// The loop's output channels, consumed by the server's bridge thread (polled, never awaited).
#[derive(Debug)]
pub struct Outputs {
    /// One frame per tick.
    pub telemetry: Receiver<Telemetry>,
    /// Loop events.
    pub events: Receiver<LoopEvent>,
    /// Finished trajectories, to be freed outside the loop.
    pub retired: Receiver<Box<Trajectory>>,
}

#[derive(Debug)]
struct Exec {
    id: u64,
    trajectory: Box<Trajectory>,
    t: f64,
    cursor: usize,
    settle_s: f64,
}

#[derive(Debug, Clone, Copy)]
struct TeleopArm {
    q: [f64; MAX_DOF],
    last_tick: u64,
}

/// The control loop, built by [`build`]: [`spawn`] runs it on its own paced thread; a caller
/// that owns the clock (a test, a synchronous demonstration) calls [`Loop::tick`] itself.
#[derive(Debug)]
pub struct Loop {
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
pub fn build(backend: Box<dyn RobotBackend>, cfg: ControlConfig) -> (ControlHandle, Outputs, Loop) {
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
        speed: backend.speed(),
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
    /// The backend the loop drives.
    pub fn backend(&self) -> &dyn RobotBackend {
        &*self.backend
    }

    /// The id of the trajectory being executed.
    pub fn executing(&self) -> Option<u64> {
        self.exec.as_ref().map(|e| e.id)
    }

    /// Whether commanded targets are checked against a cell clearance.
    pub fn checks_clearance(&self) -> bool {
        self.clearance.is_some()
    }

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

    /// One real tick: the e-stop, the teleop watchdog, queued commands, the backend clock's
    /// control periods (trajectory following, checks, one write each), one read, one telemetry
    /// frame. Allocation-free.
    pub fn tick(&mut self) {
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
        // 3. The control periods the backend's clock has due, then one read.
        let steps = self.backend.periods();
        let dt = self.cfg.period.as_secs_f64();
        for _ in 0..steps {
            self.control_step(dt);
        }
        self.shared.stats.add_sim_steps(steps);
        if let Err(e) = self.backend.read() {
            if e.is_link_fault() && self.exec.is_some() {
                // Arms that cannot be read are not followed: the trajectory is abandoned.
                self.fail(e.fail_reason());
            } else if e.is_link_fault() && self.teleop.iter().any(Option::is_some) {
                // Nor teleoperated: the operator's arms are held and the session is told
                // why, rather than streaming targets to an arm that does not follow them (and
                // would jump to the newest one when it did again).
                self.shared.stats.inc_refused();
                for arm in 0..ARMS {
                    if self.teleop[arm].take().is_some() {
                        self.backend.hold(arm);
                        self.emit(LoopEvent::TeleopRefused {
                            arm,
                            why: e.fail_reason(),
                        });
                    }
                }
            } else {
                self.shared.stats.inc_refused();
            }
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
            world: self.backend.scene().map(|s| *s.world()),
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
                self.emit(LoopEvent::Started {
                    id,
                    sim_time_s: self.sim_time_s,
                });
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
            Command::LoadNeedle(layout) => {
                if let Some(scene) = self.backend.scene_mut() {
                    scene.load_needle(&layout);
                }
            }
            Command::ImageTip => {
                let image = self.backend.scene_mut().map(|s| s.image_tip());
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
            let kinds = robot.joint_kinds();
            let far = (0..n)
                .any(|i| (q[i] - s.q[i]).abs() > self.cfg.start_tolerance_rad * kinds[i].per_rad());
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
                    t.w_rate_per_s,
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
        let kinds = self.backend.robot().joint_kinds();
        for a in 0..ARMS {
            let q = self.backend.state(a).q();
            let far = t
                .q_at(a, 0)
                .iter()
                .zip(q)
                .zip(kinds)
                .any(|((x, y), k)| (x - y).abs() > self.cfg.start_tolerance_rad * k.per_rad());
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
            self.emit(LoopEvent::Failed {
                id,
                why,
                sim_time_s: self.sim_time_s,
            });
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
        if self.backend.write(dt).is_err() {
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
            let kinds = self.backend.robot().joint_kinds();
            let settled = (0..ARMS).all(|a| {
                let s = self.backend.state(a);
                (0..n).all(|i| {
                    let k = kinds[i].per_rad();
                    (s.q[i] - self.target[a][i]).abs() <= self.cfg.settle_tolerance_rad * k
                        && s.dq[i].abs() <= self.cfg.settle_velocity_rad_s * k
                }) && (s.jaw - self.jaw[a]).abs() <= 1e-3
            });
            if settled {
                let id = exec.id;
                let last = exec.trajectory.len().saturating_sub(1);
                let mut reference_error_rad = [0.0; ARMS];
                for (a, err) in reference_error_rad.iter_mut().enumerate() {
                    *err = self
                        .backend
                        .robot()
                        .joint_distance(self.backend.state(a).q(), exec.trajectory.q_at(a, last));
                }
                if let Some(e) = self.exec.take() {
                    self.retire(e);
                }
                let world = self.backend.scene().map(|s| s.world().check);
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
    let cost = suture_kinematics::HapticCost::for_robot(robot);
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
