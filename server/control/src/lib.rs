//! The 1 kHz control loop of the suture cell and the robot seam it drives.
//!
//! What it is for: executing joint trajectories on two arms, safely. A named OS thread
//! ([`spawn`]) owns a [`RobotBackend`] and, every real tick ([`Loop::tick`]), samples the
//! running [`Trajectory`], blends a learned motion with its reference (32)-(33), checks every
//! target (joint limits, velocity, the cell's clearance), writes it to the arms and reads them
//! back. What it deliberately is not: it knows no tokio, HTTP, JSON-over-the-wire or SQLite
//! (the server bridges its channels into async code), plans nothing (motions arrive as
//! validated trajectories) and simulates nothing (the simulated cell is `suture-sim`, one
//! implementation of the seam).
//!
//! The seam ([`RobotBackend`], [`Scene`]): the arms are what any real driver offers, one write
//! per control period ([`RobotBackend::set_target`] + [`RobotBackend::write`]) and one read per
//! real tick ([`RobotBackend::read`], [`RobotBackend::state`]), brakes, and typed errors
//! ([`BackendError`], with [`BackendError::Disconnected`] and [`BackendError::Timeout`]). A
//! backend that knows the cell's world (the simulator) also offers a [`Scene`]
//! ([`RobotBackend::scene`]): the world's state and success predicates ([`WorldState`],
//! [`WorldCheck`]), needle loading, tip imaging; without one, telemetry and completions carry no
//! world and [`Command::ImageTip`] answers `None`. The backend owns its time: a [`Clock`] says
//! how many control periods run per real tick (1 in real time; the simulator's sim speed).
//!
//! Interfaces of the loop (all bounded, none shared with a lock that async code can hold):
//! - commands in: a bounded `std::sync::mpsc::sync_channel` of the closed [`Command`] enum; the
//!   async side only ever `try_send`s ([`ControlHandle::send`]), the loop `try_recv`s at the
//!   start of each tick;
//! - the e-stop: an `AtomicBool` read at the start of every tick, so an e-stop is honoured
//!   within one tick whatever the command queue holds: the brakes engage, the running
//!   trajectory is dropped and nothing moves until a reset releases them;
//! - telemetry out: one fixed-size, `Copy` [`Telemetry`] frame per tick, `try_send` into a
//!   bounded channel (a full channel drops the frame and counts it); loop events
//!   ([`LoopEvent`]) likewise on their own channel; finished trajectories go back on a third
//!   channel so that freeing them happens outside the loop ([`Outputs`]);
//! - deadline statistics: atomics ([`SharedStats`]), read by `GET /api/v1/diagnostics`.
//!
//! Inside a tick the loop does not allocate, lock, log or block: the channels are array-based
//! and the receivers are polled (the server's bridge thread polls the outputs every 2 ms and
//! hands them to tokio). `tests/integration/alloc.rs` proves it with a counting allocator.
//! The thread runs under `SCHED_FIFO` when allowed (`realtime.rs`, with the counting
//! allocator of the tests this crate's only `unsafe`).
//!
//! Time: the loop ticks at 1 kHz of real time; each tick runs the control periods of 1 ms that
//! the backend's [`Clock`] has due (at sim speed `X`, `X` on average: fractions accumulate), so
//! the control law always runs at 1 kHz of the backend's time while a simulated plan finishes
//! `X` times faster.
//!
//! Executing a trajectory: each control period interpolates the trajectory at the current
//! time, checks the targets (joint limits, velocity against the previous target), refuses
//! (holds the arms and reports [`LoopEvent::Failed`]) rather than clamps, and hands them to the
//! backend. After the last sample the loop waits for the arms to settle within tolerance
//! ([`LoopEvent::Completed`]) or times out. An arm with a learned trajectory (`q_LfD`) gets the
//! (32)-(33) blend with the reference each period, with `d` measured from the arm's current
//! joints ([`suture_lfd::blend`]); the blended target passes the same checks. A backend whose
//! link fails ([`BackendError::is_link_fault`]) abandons the running trajectory
//! ([`FailReason::Robot`], with the robot's own words).
//!
//! Teleoperation: [`Command::Teleop`] streams checked joint targets (computed by the teleop
//! session's IK outside the loop) for one arm. The loop checks them again (limits, velocity
//! against the previous teleop target over the declared period) and forwards them. Watchdog: an
//! arm that receives no teleop target for [`TELEOP_WATCHDOG_TICKS`] real ticks (200 ms) is held
//! where it is ([`LoopEvent::TeleopHeld`]). A link fault of the backend under teleoperation (a
//! FAULT arm, a silent one, a disabled one) holds the teleoperated arms and answers
//! [`LoopEvent::TeleopRefused`] with the robot's words.
//!
//! ```
//! use suture_control::{Command, ControlConfig, LoopEvent, Trajectory, build};
//! use suture_planner::Plan;
//! use suture_sim::{SimCell, SimParams};
//!
//! let plan = Plan::default_plan();
//! let cell = SimCell::new(&plan, SimParams { speed: 10.0, ..SimParams::default() })?;
//! let (handle, outputs, mut lp) = build(Box::new(cell), ControlConfig::default());
//! let home = handle.robot.home().to_vec();
//! let mut end = home.clone();
//! end[0] += 0.1;
//! let both = |a: &[f64], b: &[f64]| [a, b].concat();
//! let trajectory = Trajectory::new(
//!     handle.robot.dof(),
//!     vec![0.0, 0.5],
//!     [both(&home, &end), both(&home, &home)],
//!     [vec![0.0; 2], vec![0.0; 2]],
//! );
//! trajectory.validate(&handle.robot)?;
//! handle.send(Command::Execute { id: 1, trajectory: Box::new(trajectory) })?;
//! // Ticks paced by the caller (`spawn` paces them at 1 kHz on its own thread).
//! for _ in 0..400 {
//!     lp.tick();
//!     while outputs.telemetry.try_recv().is_ok() {}
//! }
//! let events: Vec<LoopEvent> = outputs.events.try_iter().collect();
//! assert!(events.iter().any(|e| matches!(e, LoopEvent::Completed { id: 1, .. })));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![deny(missing_docs)]

mod backend;
mod control_loop;
mod realtime;
mod scene;
mod stats;
mod trajectory;

pub use backend::{ARMS, ArmState, BackendError, Clock, MAX_DOF, PoseXyzw, RobotBackend, Scene};
pub use control_loop::{
    ArmCues, Command, ControlConfig, ControlHandle, FailReason, Loop, LoopEvent, Outputs,
    SendError, SettledArms, Shared, TELEOP_WATCHDOG_TICKS, Telemetry, arm_cues, build, spawn,
};
pub use scene::{SceneLayout, THREAD_POINTS, TipImage, WorldCheck, WorldState};
pub use stats::{SharedStats, Snapshot};
pub use trajectory::{BlendLaw, KEY_SCALE_RAD, Trajectory, TrajectoryError};
