//! The recording thread (`suture-recorder`): writes the telemetry of both arms, task
//! transitions, primitive segment events, teleop input and force cues into one MCAP file at a
//! time through [`suture_recordings::Recorder`].
//!
//! It is fed by two channels and never by the control thread directly: telemetry frames come
//! from the telemetry bridge (a bounded channel the bridge `try_send`s into), everything else
//! from async code through [`RecorderHandle`]. Frames are decimated to [`RECORD_HZ`] of
//! simulated time. Every message is stamped on one clock: the wall-clock time when the server
//! started plus simulated time, so a run sped up 100x is recorded in simulated time and events
//! line up with frames. Frames carry their own simulated time; a run's segment events carry the
//! loop's time where they happened ([`RecorderHandle::primitive_at`]); everything else takes the
//! time of the latest frame the thread has seen.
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
    Primitive {
        ev: PrimitiveEvent,
        /// The loop's simulated time of the event; `None`: the recording clock.
        sim_time_s: Option<f64>,
    },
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
    /// replaced by the recording clock: the latest frame the thread has taken. For events of
    /// the control loop, whose simulated time is known, use [`RecorderHandle::primitive_at`].
    pub fn primitive(&self, ev: PrimitiveEvent) {
        // The thread is gone only at shutdown, when nothing records: the event is dropped as
        // when nothing records.
        let _ = self.tx.send(Msg::Primitive {
            ev,
            sim_time_s: None,
        });
    }

    /// Records a primitive segment event stamped at `sim_time_s`, the loop's simulated time
    /// where it happened. The thread may be behind or ahead of the frames: at 200x a 1 s
    /// motion is 5 ms of real time, and stamping it with the latest frame taken could give its
    /// start and end one stamp (an empty segment, dropped by the export). An event ahead of
    /// the frames written waits for them, so the file stays in time order.
    pub fn primitive_at(&self, ev: PrimitiveEvent, sim_time_s: f64) {
        // As in `primitive`.
        let _ = self.tx.send(Msg::Primitive {
            ev,
            sim_time_s: Some(sim_time_s),
        });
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
    /// Segment events stamped after the latest frame taken, in arrival order (the loop's
    /// order, which is time order).
    ahead: Vec<PrimitiveEvent>,
}

impl Active {
    fn write_event(&mut self, ev: &PrimitiveEvent) {
        if ev.kind == suture_recordings::PrimitiveEventKind::End {
            self.segments += 1;
        }
        if let Err(e) = self.rec.write_primitive_event(ev) {
            tracing::error!(id = self.id, error = %e, "writing a primitive event failed");
        }
    }

    /// Writes the events stamped at or before `t_ns` (all of them for `u64::MAX`).
    fn write_events_until(&mut self, t_ns: u64) {
        let n = self.ahead.iter().take_while(|e| e.t_ns <= t_ns).count();
        let due: Vec<PrimitiveEvent> = self.ahead.drain(..n).collect();
        for ev in &due {
            self.write_event(ev);
        }
    }
}

/// Simulated seconds as nanoseconds (negative and NaN as 0).
fn sim_ns(s: f64) -> u64 {
    (s.max(0.0) * 1e9) as u64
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
        self.epoch_ns + sim_ns(self.latest_sim_s)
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
        a.write_events_until(t_ns);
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
                        ahead: Vec::new(),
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
            Msg::Primitive { mut ev, sim_time_s } => {
                if let Some(a) = &mut self.active {
                    ev.t_ns = sim_time_s.map_or(t_ns, |s| self.epoch_ns + sim_ns(s));
                    if sim_time_s.is_none()
                        && let Some(last) = a.ahead.last()
                    {
                        // An unstamped event (an abort of the task) after one still waiting:
                        // it happened later, so it goes after it, not before.
                        ev.t_ns = ev.t_ns.max(last.t_ns);
                    }
                    if ev.t_ns > t_ns || !a.ahead.is_empty() {
                        // Ahead of the frames taken: written before the first frame after it.
                        a.ahead.push(ev);
                    } else {
                        a.write_event(&ev);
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
            cost: HapticCost::for_robot(&robot),
            robot,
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

fn finish(mut a: Active) -> Result<RecordingStats, RecorderError> {
    // Events ahead of the last frame end the file (the frames after them never came).
    a.write_events_until(u64::MAX);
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

#[cfg(test)]
mod tests {
    use super::*;
    use suture_control::ArmCues;
    use suture_recordings::PrimitiveEventKind;

    /// A frame of both arms at rest at `sim_time_s`.
    fn frame(seq: u64, sim_time_s: f64, dof: usize) -> Telemetry {
        let q = vec![0.1; dof];
        Telemetry {
            seq,
            sim_time_s,
            arms: [ArmState::new(dof, &q), ArmState::new(dof, &q)],
            braked: false,
            executing: Some(1),
            progress: 0.0,
            held: false,
            teleop: [false; ARMS],
            world: None,
            cues: [ArmCues::NONE; ARMS],
            blend_w: [f64::NAN; ARMS],
        }
    }

    fn event(kind: PrimitiveEventKind) -> PrimitiveEvent {
        PrimitiveEvent {
            t_ns: 0,
            primitive: "approach".to_owned(),
            arm: Arm::Primary,
            kind,
            stitch_index: 0,
            condition_json: "{}".to_owned(),
        }
    }

    /// Records 1 s of frames at 1 kHz and one approach from 0.2 s to 0.6 s stamped by the
    /// loop, with the events sent `ahead` of every frame (the thread has not taken a frame of
    /// the motion when both arrive: a stamp from the latest frame would give start and end
    /// one time) or after all of them. Returns the approach's exported rows.
    fn recorded_segment_rows(ahead: bool) -> (u64, f64, f64) {
        let dir = tempfile::tempdir().unwrap();
        let robot = Robot::builtin("panda-wrist").unwrap();
        let names: Vec<String> = robot.joint_names().map(str::to_owned).collect();
        let dof = names.len();
        let (tx, rx) = std::sync::mpsc::sync_channel(4096);
        let (rec, thread) = spawn(rx, names).unwrap();
        let path = dir.path().join("r.mcap");
        let started = rec.begin(1, path.clone(), info("panda-wrist", "rmrc", None, "run"));
        started.blocking_recv().unwrap().unwrap();
        let events = || {
            rec.primitive_at(event(PrimitiveEventKind::Start), 0.2);
            rec.primitive_at(event(PrimitiveEventKind::End), 0.6);
        };
        // Waits until the thread has taken every message sent before: a second recording is
        // refused in the order of the messages.
        let barrier = || {
            let busy = rec.begin(
                2,
                dir.path().join("b.mcap"),
                info("panda-wrist", "rmrc", None, "run"),
            );
            assert_eq!(busy.blocking_recv().unwrap(), Err(RecorderError::Busy(1)));
        };
        let all_frames = || {
            for i in 0..=1000 {
                tx.send(frame(i, i as f64 * 1e-3, dof)).unwrap();
            }
            while rec.counters.snapshot().frames_in < 1001 {
                std::thread::sleep(Duration::from_millis(5));
            }
        };
        if ahead {
            events();
            barrier();
            all_frames();
        } else {
            all_frames();
            events();
        }
        barrier();
        let stats = rec.end(1).blocking_recv().unwrap().unwrap();
        assert_eq!(stats.segments, 1);
        rec.shutdown();
        drop(tx);
        thread.join().unwrap();
        if ahead {
            // An event ahead of the frames waited for them: the file is in time order, so a
            // linear read (a file without its index) sees the segment too.
            struct Times(Vec<u64>);
            impl suture_recordings::Visitor for Times {
                fn message(
                    &mut self,
                    m: &suture_recordings::MessageRef<'_>,
                ) -> suture_recordings::Result<()> {
                    self.0.push(m.log_time);
                    Ok(())
                }
            }
            let mut times = Times(Vec::new());
            let linear = suture_recordings::ReadOptions {
                use_index: false,
                ..Default::default()
            };
            suture_recordings::read_file(&path, &linear, &mut times).unwrap();
            assert!(times.0.len() > 1000);
            assert!(
                times.0.windows(2).all(|w| w[0] <= w[1]),
                "out of time order"
            );
        }
        let seen = suture_recordings::inspect(&path).unwrap();
        assert_eq!(seen.segments.len(), 1, "{:?}", seen.segments);
        let s = &seen.segments[0];
        let opts = suture_recordings::export::ExportOptions {
            inputs: vec![path.clone()],
            out_dir: dir.path().join("out"),
            format: suture_recordings::export::Format::Csv,
            resample: suture_recordings::export::Resample::None,
            primitive: None,
            arm: None,
            stitch: None,
            time_range: None,
            maps: Vec::new(),
            segments: Vec::new(),
            software_version: "test".to_owned(),
        };
        let report = suture_recordings::export::export(&opts, &mut |_| {}).unwrap();
        assert_eq!(report.episodes.len(), 1, "{:?}", report.episodes);
        (
            report.episodes[0].source_frames as u64,
            s.start_ns as f64 * 1e-9,
            s.end_ns as f64 * 1e-9,
        )
    }

    /// A task abort (no loop time) of a motion whose start is still waiting for its frames is
    /// written after that start: the recording shows one aborted segment, not a segment that
    /// never ends (reference: the recordings crate's inspection of the file).
    #[test]
    fn an_unstamped_abort_follows_the_start_it_aborts() {
        let dir = tempfile::tempdir().unwrap();
        let robot = Robot::builtin("panda-wrist").unwrap();
        let names: Vec<String> = robot.joint_names().map(str::to_owned).collect();
        let dof = names.len();
        let (tx, rx) = std::sync::mpsc::sync_channel(4096);
        let (rec, thread) = spawn(rx, names).unwrap();
        let path = dir.path().join("r.mcap");
        let started = rec.begin(1, path.clone(), info("panda-wrist", "rmrc", None, "run"));
        started.blocking_recv().unwrap().unwrap();
        tx.send(frame(0, 0.0, dof)).unwrap();
        while rec.counters.snapshot().frames_in < 1 {
            std::thread::sleep(Duration::from_millis(5));
        }
        // The start is 0.5 s ahead of the frames taken; the abort comes before any frame after.
        rec.primitive_at(event(PrimitiveEventKind::Start), 0.5);
        rec.primitive(event(PrimitiveEventKind::Abort));
        // Both taken (a second recording is refused in message order) before the next frame.
        let busy = rec.begin(
            2,
            dir.path().join("b.mcap"),
            info("panda-wrist", "rmrc", None, "run"),
        );
        assert_eq!(busy.blocking_recv().unwrap(), Err(RecorderError::Busy(1)));
        for i in 1..=1000 {
            tx.send(frame(i, i as f64 * 1e-3, dof)).unwrap();
        }
        while rec.counters.snapshot().frames_in < 1001 {
            std::thread::sleep(Duration::from_millis(5));
        }
        let stats = rec.end(1).blocking_recv().unwrap().unwrap();
        rec.shutdown();
        drop(tx);
        thread.join().unwrap();
        assert_eq!(stats.segments, 0);
        // The segment events in log-time order (the index's): (event code, log time).
        struct Events(Vec<(u64, u64)>);
        impl suture_recordings::Visitor for Events {
            fn message(
                &mut self,
                m: &suture_recordings::MessageRef<'_>,
            ) -> suture_recordings::Result<()> {
                if m.channel.topic == suture_recordings::topics::PRIMITIVE {
                    let v = m.channel.decode(m.data)?.to_json();
                    self.0.push((v["event"].as_u64().unwrap_or(99), m.log_time));
                }
                Ok(())
            }
        }
        let mut events = Events(Vec::new());
        suture_recordings::read_file(&path, &Default::default(), &mut events).unwrap();
        let codes: Vec<u64> = events.0.iter().map(|e| e.0).collect();
        // 0 start, 2 abort (suture_msgs/msg/PrimitiveEvent).
        assert_eq!(codes, [0, 2], "{:?}", events.0);
    }

    /// The segment spans the loop's times whichever of events and frames the thread takes
    /// first: 0.4 s at [`RECORD_HZ`] is 40 rows (reference: the times the test sent; the rows
    /// counted by the recordings crate's exporter).
    #[test]
    fn segment_events_keep_the_loops_time_ahead_of_or_behind_the_frames() {
        for ahead in [true, false] {
            let (rows, start, end) = recorded_segment_rows(ahead);
            assert!(
                (end - start - 0.4).abs() < 1e-6,
                "ahead {ahead}: {start} {end}"
            );
            assert!((39..=41).contains(&rows), "ahead {ahead}: {rows} rows");
        }
    }
}
