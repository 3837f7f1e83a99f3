//! The recording thread (`suture-recorder`): writes the telemetry of both arms, task
//! transitions, primitive segment events, teleop input and force cues into one MCAP file at a
//! time through [`suture_recordings::Recorder`].
//!
//! It is fed by two channels and never by the control thread directly: telemetry frames come
//! from the telemetry bridge (a bounded channel the bridge `try_send`s into), everything else
//! from async code through [`RecorderHandle`]. Frames are decimated to [`RECORD_HZ`] of
//! simulated time. Every message is stamped on one clock: the wall-clock time when the server
//! started plus the simulated time of the latest frame, so a run sped up 100x is recorded in
//! simulated time and events line up with frames.
//!
//! Every frame also writes `/tf` (both arms, every link, [`crate::cell_model::TfFrames`]) for the
//! cell of the recording's plan and `/suture/cost` (mu, H, force cue, [`CellFrames`]), and the
//! recording starts with the cell's URDF on `/robot_description` ([`info`]), so a viewer shows
//! the arms moving with no other file.
//!
//! The thread sees every telemetry frame (one per tick, numbered by `seq`), so it counts the
//! frames that never reached it while a recording was active ([`RecorderCounters::frames_lost`]):
//! with that at 0 and the file's per-arm sequence numbers continuous, no frame was lost.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, TryRecvError};
use std::time::Duration;

use suture_control::{ARMS, ArmState, PoseXyzw, Telemetry};
use suture_kinematics::{HapticCost, Robot, Workspace};
use suture_recordings::{
    Arm, ArmCost, Frame, Pose, PrimitiveEvent, Recorder, RecorderOptions, RecordingInfo,
    TaskTransition, TeleopInput,
};
use tokio::sync::oneshot;

use crate::cell_model::{CellModel, TfFrames};

/// Recorded frames per second of simulated time.
pub const RECORD_HZ: f64 = 100.0;

/// What a finished recording holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RecordingStats {
    /// Frames per arm.
    pub frames: u64,
    /// Completed primitive segments (end events).
    pub segments: u64,
    /// File size (bytes).
    pub bytes: u64,
}

/// Why a recording request failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum RecorderError {
    /// Another recording is active.
    #[error("recording {0} is already active")]
    Busy(i64),
    /// No recording with that id is active.
    #[error("recording {0} is not active")]
    NotActive(i64),
    /// Writing failed.
    #[error("recording failed: {0}")]
    Write(String),
    /// The recording thread has stopped.
    #[error("the recording thread has stopped")]
    Gone,
}

enum Msg {
    Start {
        id: i64,
        path: PathBuf,
        info: Box<RecordingInfo>,
        reply: oneshot::Sender<Result<(), RecorderError>>,
    },
    Stop {
        id: i64,
        reply: oneshot::Sender<Result<RecordingStats, RecorderError>>,
    },
    Primitive(PrimitiveEvent),
    Task(TaskTransition),
    Teleop {
        input: TeleopInput,
        force_cue: [f64; 6],
    },
    Shutdown,
}

/// Counters of the recording thread (`GET /api/v1/diagnostics`), over the server's lifetime.
#[derive(Debug, Default)]
pub struct RecorderCounters {
    frames_in: AtomicU64,
    frames_lost: AtomicU64,
    frames_written: AtomicU64,
}

/// A snapshot of [`RecorderCounters`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct RecorderSnapshot {
    /// Telemetry frames that reached the thread.
    pub frames_in: u64,
    /// Frames missing from the telemetry sequence (`seq` gaps) while a recording was active.
    pub frames_lost: u64,
    /// Frames written (per arm, after decimation to [`RECORD_HZ`]).
    pub frames_written: u64,
}

impl RecorderCounters {
    /// Reads the counters.
    pub fn snapshot(&self) -> RecorderSnapshot {
        RecorderSnapshot {
            frames_in: self.frames_in.load(Ordering::Relaxed),
            frames_lost: self.frames_lost.load(Ordering::Relaxed),
            frames_written: self.frames_written.load(Ordering::Relaxed),
        }
    }
}

/// The async side's handle (cheap to clone).
#[derive(Debug, Clone)]
pub struct RecorderHandle {
    tx: Sender<Msg>,
    /// The thread's counters.
    pub counters: Arc<RecorderCounters>,
}

impl std::fmt::Debug for Msg {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("recorder message")
    }
}

impl RecorderHandle {
    /// Starts recording into `path` under the id `id`.
    ///
    /// # Errors
    /// [`RecorderError::Busy`] while another recording is active, [`RecorderError::Write`]
    /// when the file cannot be created, [`RecorderError::Gone`].
    pub async fn start(
        &self,
        id: i64,
        path: PathBuf,
        info: RecordingInfo,
    ) -> Result<(), RecorderError> {
        self.begin(id, path, info)
            .await
            .map_err(|_| RecorderError::Gone)?
    }

    /// Queues the start of a recording without waiting: messages sent after this call land in
    /// the new recording. The receiver yields the outcome.
    pub fn begin(
        &self,
        id: i64,
        path: PathBuf,
        info: RecordingInfo,
    ) -> oneshot::Receiver<Result<(), RecorderError>> {
        let (reply, rx) = oneshot::channel();
        // A send error drops `reply`, so the receiver reports the thread as gone.
        let _ = self.tx.send(Msg::Start {
            id,
            path,
            info: Box::new(info),
            reply,
        });
        rx
    }

    /// Finishes recording `id` (writes the MCAP summary).
    ///
    /// # Errors
    /// [`RecorderError::NotActive`], [`RecorderError::Write`], [`RecorderError::Gone`].
    pub async fn stop(&self, id: i64) -> Result<RecordingStats, RecorderError> {
        self.end(id).await.map_err(|_| RecorderError::Gone)?
    }

    /// Queues the end of recording `id` without waiting.
    pub fn end(&self, id: i64) -> oneshot::Receiver<Result<RecordingStats, RecorderError>> {
        let (reply, rx) = oneshot::channel();
        // As in `begin`: a send error drops `reply`, and the receiver reports the thread gone.
        let _ = self.tx.send(Msg::Stop { id, reply });
        rx
    }

    /// Records a primitive segment event (dropped when nothing is recording). Its `t_ns` is
    /// replaced by the recording clock.
    pub fn primitive(&self, ev: PrimitiveEvent) {
        // The thread is gone only at shutdown, when nothing records: the event is dropped as
        // when nothing records.
        let _ = self.tx.send(Msg::Primitive(ev));
    }

    /// Records a task transition (dropped when nothing is recording).
    pub fn task(&self, tr: TaskTransition) {
        // As in `primitive`.
        let _ = self.tx.send(Msg::Task(tr));
    }

    /// Records operator input and the force cue sent back (dropped when nothing is recording).
    pub fn teleop(&self, input: TeleopInput, force_cue: [f64; 6]) {
        // As in `primitive`.
        let _ = self.tx.send(Msg::Teleop { input, force_cue });
    }

    /// Ends the thread (an active recording is finished first).
    pub fn shutdown(&self) {
        // A thread that is gone has already shut down.
        let _ = self.tx.send(Msg::Shutdown);
    }
}

struct Active {
    id: i64,
    path: PathBuf,
    rec: Recorder,
    /// `/tf` and `/suture/cost` of the recording's cell (none without a plan or a built-in
    /// robot).
    cell: Option<CellFrames>,
    last_frame_s: Option<f64>,
    frames: u64,
    segments: u64,
}

struct Worker {
    frames: Receiver<Telemetry>,
    msgs: Receiver<Msg>,
    joint_names: Vec<String>,
    epoch_ns: u64,
    latest_sim_s: f64,
    active: Option<Active>,
    last_seq: Option<u64>,
    counters: Arc<RecorderCounters>,
}

/// Starts the recording thread. `frames` receives every telemetry frame from the bridge.
///
/// # Errors
/// The OS refused the thread.
pub fn spawn(
    frames: Receiver<Telemetry>,
    joint_names: Vec<String>,
) -> std::io::Result<(RecorderHandle, std::thread::JoinHandle<()>)> {
    let (tx, msgs) = std::sync::mpsc::channel();
    let epoch_ns = crate::store::now_ms().max(0) as u64 * 1_000_000;
    let counters = Arc::new(RecorderCounters::default());
    let mut w = Worker {
        frames,
        msgs,
        joint_names,
        epoch_ns,
        latest_sim_s: 0.0,
        active: None,
        last_seq: None,
        counters: counters.clone(),
    };
    let join = std::thread::Builder::new()
        .name("suture-recorder".to_owned())
        .spawn(move || w.run())?;
    Ok((RecorderHandle { tx, counters }, join))
}

fn pose(p: &PoseXyzw) -> Pose {
    Pose {
        position: p.position_m,
        orientation: p.quaternion_xyzw,
    }
}

impl Worker {
    fn now_ns(&self) -> u64 {
        self.epoch_ns + (self.latest_sim_s.max(0.0) * 1e9) as u64
    }

    fn run(&mut self) {
        loop {
            match self.frames.recv_timeout(Duration::from_millis(5)) {
                Ok(f) => self.frame(&f),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => {
                    // The loop has ended: finish what is open, then serve messages until told.
                    self.finish_active();
                    std::thread::sleep(Duration::from_millis(5));
                }
            }
            // Drain whatever else arrived with the frames.
            while let Ok(f) = self.frames.try_recv() {
                self.frame(&f);
            }
            loop {
                match self.msgs.try_recv() {
                    Ok(Msg::Shutdown) | Err(TryRecvError::Disconnected) => {
                        self.finish_active();
                        return;
                    }
                    Ok(m) => self.message(m),
                    Err(TryRecvError::Empty) => break,
                }
            }
            if let Some(a) = &mut self.active
                && let Err(e) = a.rec.flush_if_due()
            {
                tracing::error!(id = a.id, error = %e, "recording flush failed");
            }
        }
    }

    fn finish_active(&mut self) {
        if let Some(a) = self.active.take() {
            let id = a.id;
            if let Err(e) = finish(a) {
                tracing::error!(id, error = %e, "finishing the recording failed");
            }
        }
    }

    fn frame(&mut self, f: &Telemetry) {
        self.latest_sim_s = f.sim_time_s;
        let t_ns = self.now_ns();
        self.counters.frames_in.fetch_add(1, Ordering::Relaxed);
        let gap = self
            .last_seq
            .map_or(0, |last| f.seq.saturating_sub(last).saturating_sub(1));
        self.last_seq = Some(f.seq);
        let Some(a) = &mut self.active else { return };
        if gap > 0 {
            self.counters.frames_lost.fetch_add(gap, Ordering::Relaxed);
        }
        if let Some(last) = a.last_frame_s
            && f.sim_time_s - last < 1.0 / RECORD_HZ
        {
            return;
        }
        a.last_frame_s = Some(f.sim_time_s);
        if let Err(e) = write_frames(&mut a.rec, &self.joint_names, t_ns, &f.arms) {
            tracing::error!(id = a.id, error = %e, "writing a frame failed");
        }
        if let Some(cell) = &mut a.cell
            && let Err(e) = cell.write(&mut a.rec, t_ns, &f.arms, f.blend_w)
        {
            tracing::error!(id = a.id, error = %e, "writing /tf and /suture/cost failed");
        }
        a.frames += 1;
        self.counters.frames_written.fetch_add(1, Ordering::Relaxed);
    }

    fn message(&mut self, m: Msg) {
        let t_ns = self.now_ns();
        match m {
            Msg::Start {
                id,
                path,
                info,
                reply,
            } => {
                if let Some(a) = &self.active {
                    // The asker stopped waiting: nobody to tell (the same for the replies below).
                    let _ = reply.send(Err(RecorderError::Busy(a.id)));
                    return;
                }
                let cell = cell_of(&info);
                let out = start(&path, &info, t_ns).map(|rec| {
                    self.active = Some(Active {
                        id,
                        path,
                        rec,
                        cell,
                        last_frame_s: None,
                        frames: 0,
                        segments: 0,
                    });
                });
                // The caller stopped waiting for the answer (its request was dropped): the
                // recording started all the same and is ended by its stop.
                let _ = reply.send(out);
            }
            Msg::Stop { id, reply } => {
                let out = match self.active.take() {
                    Some(a) if a.id == id => finish(a),
                    other => {
                        self.active = other;
                        Err(RecorderError::NotActive(id))
                    }
                };
                // As for a start: nobody waits, the recording is finished either way.
                let _ = reply.send(out);
            }
            Msg::Primitive(mut ev) => {
                if let Some(a) = &mut self.active {
                    ev.t_ns = t_ns;
                    if ev.kind == suture_recordings::PrimitiveEventKind::End {
                        a.segments += 1;
                    }
                    if let Err(e) = a.rec.write_primitive_event(&ev) {
                        tracing::error!(id = a.id, error = %e, "writing a primitive event failed");
                    }
                }
            }
            Msg::Task(mut tr) => {
                if let Some(a) = &mut self.active {
                    tr.t_ns = t_ns;
                    if let Err(e) = a.rec.write_task_transition(&tr) {
                        tracing::error!(id = a.id, error = %e, "writing a transition failed");
                    }
                }
            }
            Msg::Teleop {
                mut input,
                force_cue,
            } => {
                if let Some(a) = &mut self.active {
                    input.t_ns = t_ns;
                    let r = a
                        .rec
                        .write_teleop_input(&input)
                        .and_then(|()| a.rec.write_force_cue(input.arm, t_ns, &force_cue));
                    if let Err(e) = r {
                        tracing::error!(id = a.id, error = %e, "writing teleop input failed");
                    }
                }
            }
            Msg::Shutdown => {}
        }
    }
}

/// Writes one frame per arm (joint state, poses, wrenches, jaw, instrument motors) at `t_ns`:
/// the layout every recording of this server uses, live runs and generated demonstrations.
///
/// # Errors
/// The writer failed (an I/O error).
pub fn write_frames(
    rec: &mut Recorder,
    joint_names: &[String],
    t_ns: u64,
    arms: &[ArmState; ARMS],
) -> suture_recordings::Result<()> {
    for (s, arm) in arms.iter().zip([Arm::Primary, Arm::Secondary]) {
        let n = s.dof;
        rec.write_frame(&Frame {
            arm,
            t_ns,
            joint_names,
            q: &s.q[..n],
            dq: &s.dq[..n],
            tau: &s.tau[..n],
            flange: pose(&s.flange),
            tip: pose(&s.tip),
            wrench_estimated: s.wrench_estimated,
            wrench_sensor: s.wrench_sensor,
            jaw: s.jaw,
            tool_motors: &s.tool_motors,
        })?;
    }
    Ok(())
}

/// What a recording adds to each frame for its cell: `/tf` (every link of both arms) and
/// `/suture/cost` (per arm mu, H and the force cue, as the telemetry bridge computes them, and
/// the blend weight w of a learned motion).
#[derive(Debug)]
pub struct CellFrames {
    tf: TfFrames,
    robot: std::sync::Arc<Robot>,
    ws: Workspace,
    cost: HapticCost,
}

impl CellFrames {
    /// The buffers for `model`'s cell.
    pub fn new(model: std::sync::Arc<CellModel>) -> CellFrames {
        let robot = model.robot().clone();
        CellFrames {
            tf: model.tf_frames(),
            ws: robot.workspace(),
            robot,
            cost: HapticCost::default(),
        }
    }

    /// Writes `/tf` and `/suture/cost` for one frame. A frame whose joint angles have no forward
    /// kinematics (not finite) writes no `/tf`, and NaN costs.
    ///
    /// # Errors
    /// The writer failed (an I/O error).
    pub fn write(
        &mut self,
        rec: &mut Recorder,
        t_ns: u64,
        arms: &[ArmState; ARMS],
        blend_w: [f64; ARMS],
    ) -> suture_recordings::Result<()> {
        if self.tf.compute_arms(arms).is_ok() {
            rec.write_tf(t_ns, &self.tf.frame_transforms())?;
        }
        let costs =
            [0, 1].map(
                |a| match self.cost.force_cue(&self.robot, arms[a].q(), &mut self.ws) {
                    Ok(cue) => ArmCost {
                        mu: cue.cost.manipulability,
                        h: cue.cost.total,
                        force_cue: cue.force(),
                        blend_w: blend_w[a],
                    },
                    Err(_) => ArmCost {
                        mu: f64::NAN,
                        h: f64::NAN,
                        force_cue: [f64::NAN; 3],
                        blend_w: blend_w[a],
                    },
                },
            );
        rec.write_costs(t_ns, &costs)
    }
}

/// The per-frame cell writer for a recording: its robot at its plan's bases (`None` without a
/// plan, or for a robot that is not built in).
fn cell_of(info: &RecordingInfo) -> Option<CellFrames> {
    let plan = info.plan_json.as_deref()?;
    match CellModel::of_recording(&info.robot_model, plan) {
        Ok(m) => Some(CellFrames::new(std::sync::Arc::new(m))),
        Err(e) => {
            tracing::warn!(error = %e, "this recording has no /tf");
            None
        }
    }
}

fn start(path: &Path, info: &RecordingInfo, t_ns: u64) -> Result<Recorder, RecorderError> {
    let mut rec = Recorder::create(path, RecorderOptions::default())
        .map_err(|e| RecorderError::Write(e.to_string()))?;
    rec.write_info(info, t_ns)
        .map_err(|e| RecorderError::Write(e.to_string()))?;
    Ok(rec)
}

fn finish(a: Active) -> Result<RecordingStats, RecorderError> {
    a.rec
        .finish()
        .map_err(|e| RecorderError::Write(e.to_string()))?;
    let bytes = std::fs::metadata(&a.path).map(|m| m.len()).unwrap_or(0);
    Ok(RecordingStats {
        frames: a.frames,
        segments: a.segments,
        bytes,
    })
}

/// The recordings' arm of the cell's arm `index` (0 primary, 1 secondary, as
/// [`suture_planner::Arm::index`]).
pub fn recording_arm(index: usize) -> suture_recordings::Arm {
    if index == 0 {
        suture_recordings::Arm::Primary
    } else {
        suture_recordings::Arm::Secondary
    }
}

/// Recording metadata for this server. With a plan, the robot description is the cell URDF
/// (both arms at the plan's bases, [`CellModel`]).
pub fn info(robot: &str, ik_mode: &str, plan_json: Option<String>, kind: &str) -> RecordingInfo {
    let robot_description = plan_json
        .as_deref()
        .and_then(|p| CellModel::of_recording(robot, p).ok())
        .map(|m| m.urdf().to_owned());
    let mut extra = BTreeMap::new();
    extra.insert("kind".to_owned(), kind.to_owned());
    extra.insert("record_hz".to_owned(), RECORD_HZ.to_string());
    RecordingInfo {
        robot_model: robot.to_owned(),
        ik_mode: ik_mode.to_owned(),
        gains: BTreeMap::new(),
        software_version: env!("CARGO_PKG_VERSION").to_owned(),
        plan_json,
        urdf: suture_kinematics::Robot::builtin_urdf(robot).map(str::to_owned),
        robot_description,
        extra,
    }
}
