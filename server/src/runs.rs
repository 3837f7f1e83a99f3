//! Run persistence: what a `go` run leaves behind. Its row in the [`Store`] (plan, outcome,
//! completed stitches, last error, the recording that holds it), its MCAP recording through
//! the recorder thread (a run started while a demonstration records goes into that
//! recording, and its own recording row is marked `merged`), and the task transitions and
//! primitive start/end/abort events that recording carries.
//!
//! **Where the SQLite calls run: a dedicated writer thread (`suture-runs`) fed by an unbounded
//! channel, not `tokio::task::spawn_blocking`.** The supervisor's tokio task never calls
//! SQLite (a write waits on the connection's mutex and on the disk). A run's writes must land
//! in order: its row before its outcome and before the link to its recording, the
//! recording's end after its start.
//! Every `spawn_blocking` call is an independent task on whichever blocking thread is free, so
//! two writes of one run could land out of order; one thread draining a FIFO keeps the order
//! by construction, and sending to it is a non-blocking push from the supervisor. The thread
//! also waits for the recorder's answers (start, end), which the supervisor used to await in
//! tasks of their own, and reports a finished recording through a callback
//! ([`RecordingFinished`], the supervisor's event stream). It ends when the supervisor (the
//! last [`RunLog`]) is dropped, after the writes already queued.
//!
//! **The recording starts on the supervisor's task, not on the writer thread.** The
//! recorder's start is queued on the recorder's own channel when the run starts, before any
//! of the run's transitions or primitive events, which take that same channel: the recording
//! holds the run from its first motion on, however long the store takes. (Started from the
//! writer thread, after the store's rows, a slow disk let the first approach's start event
//! reach the recorder before the recording, and the run's recording lost its first segment.)
//! A run's recording is keyed in the recorder by [`recording_key`] until the writer has its
//! row; the row's id is what the store, the API and [`RecordingFinished`] report.
//!
//! The queue is what the supervisor's state runs ahead of: a run's outcome is queued before
//! the supervisor publishes it, so a client that sees the outcome (`GET /task`) and then reads
//! `GET /runs` races only that one queued write (microseconds; the store's reads take the same
//! connection lock).
//!
//! Errors are [`RunsError`] (typed, with the [`StoreError`] or [`RecorderError`] underneath)
//! and are handled once, here: logged with `tracing` on the writer thread. There is no one to
//! return them to: a row that could not be written never stops a motion.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::mpsc;

use suture_planner::{Activity, MetaState, Phase, Plan, Transition};
use suture_recordings::{PrimitiveEvent, PrimitiveEventKind, TaskTransition};
use tokio::sync::oneshot;

use crate::recorder::{RecorderError, RecorderHandle};
use crate::store::{Store, StoreError};

/// What went wrong persisting a run (logged by the writer thread).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RunsError {
    /// The last run id could not be read (runs count from 1 then).
    #[error("reading the last run id")]
    NextId(#[source] StoreError),
    /// The run's row was not written.
    #[error("recording the start of run {run}")]
    Started {
        /// The run.
        run: u64,
        /// Why.
        #[source]
        source: StoreError,
    },
    /// The run's recording row was not written: the recording is still made, into `file`
    /// in the recordings folder, but the store and the API do not list it.
    #[error("registering the recording of run {run} (it is still written to {file}, unlisted)")]
    RecordingRow {
        /// The run.
        run: u64,
        /// The recording's file name.
        file: String,
        /// Why.
        #[source]
        source: StoreError,
    },
    /// The recorder did not start the run's recording.
    #[error("starting the recording of run {run}")]
    RecordingStart {
        /// The run.
        run: u64,
        /// Why.
        #[source]
        source: RecorderError,
    },
    /// The run was not linked to its recording.
    #[error("linking run {run} to recording {recording}")]
    Link {
        /// The run.
        run: u64,
        /// The recording.
        recording: i64,
        /// Why.
        #[source]
        source: StoreError,
    },
    /// The run's outcome was not written.
    #[error("recording the outcome of run {run}")]
    Finished {
        /// The run.
        run: u64,
        /// Why.
        #[source]
        source: StoreError,
    },
    /// The recorder did not finish a recording properly.
    #[error("finishing recording {recording}")]
    Finishing {
        /// The recording.
        recording: i64,
        /// Why.
        #[source]
        source: RecorderError,
    },
    /// A recording's final status was not written.
    #[error("marking recording {recording} {status}")]
    RecordingStatus {
        /// The recording.
        recording: i64,
        /// `complete`, `failed` or `merged`.
        status: &'static str,
        /// Why.
        #[source]
        source: StoreError,
    },
}

impl RunsError {
    /// Logs the error once, with what lies underneath.
    fn log(&self) {
        let cause = std::error::Error::source(self).map(ToString::to_string);
        tracing::error!(error = cause.as_deref().unwrap_or(""), "{self}");
    }
}

/// Called on the writer thread when a run's recording has finished: its id and `complete` or
/// `failed`.
pub type RecordingFinished = Box<dyn Fn(i64, &'static str) + Send>;

/// How a run ended, from the state machine's state once it left auto mode.
pub fn outcome(phase: Phase, meta: MetaState) -> &'static str {
    if phase == Phase::Done {
        "completed"
    } else if meta == MetaState::Fault {
        "failed"
    } else {
        "aborted"
    }
}

enum Job {
    NextId(oneshot::Sender<u64>),
    Started {
        run: u64,
        plan_json: String,
        stitches: usize,
        file: String,
        /// The recorder's answer to the start queued by [`RunLog::started`].
        recording: oneshot::Receiver<Result<(), RecorderError>>,
    },
    Finished {
        run: u64,
        outcome: &'static str,
        completed: usize,
        last_error: Option<String>,
    },
}

/// The supervisor's side of run persistence: queues the store's writes for the writer thread
/// and sends the recorder the run's transitions and segments.
#[derive(Debug)]
pub struct RunLog {
    tx: mpsc::Sender<Job>,
    recorder: RecorderHandle,
    recordings_dir: PathBuf,
}

/// The recorder's key for run `run`'s recording until its row exists: negative, so it never
/// equals a store row id (demonstrations are keyed by theirs).
pub fn recording_key(run: u64) -> i64 {
    -(run.min(i64::MAX as u64) as i64)
}

/// The run whose recording the recorder key `key` is ([`recording_key`]), `None` for a
/// demonstration's (a store row id).
pub fn run_of_key(key: i64) -> Option<u64> {
    (key < 0).then(|| key.unsigned_abs())
}

/// A run's recording as the writer tracks it.
struct RunRecording {
    /// Its key in the recorder ([`recording_key`]).
    key: i64,
    /// Its store row, when that was written.
    row: Option<i64>,
}

impl RunLog {
    /// Starts the writer thread.
    ///
    /// # Errors
    /// The thread could not be started.
    pub fn spawn(
        store: Arc<Store>,
        recorder: RecorderHandle,
        recordings_dir: PathBuf,
        finished: RecordingFinished,
    ) -> std::io::Result<Self> {
        let (tx, rx) = mpsc::channel();
        let mut writer = Writer {
            store,
            recorder: recorder.clone(),
            finished,
            recording: None,
        };
        std::thread::Builder::new()
            .name("suture-runs".to_owned())
            .spawn(move || {
                for job in rx {
                    writer.run(job);
                }
            })?;
        Ok(Self {
            tx,
            recorder,
            recordings_dir,
        })
    }

    fn queue(&self, job: Job) {
        if self.tx.send(job).is_err() {
            // The writer only stops when this handle's channel closes or it panicked: there is
            // no one left to write, which the panic already reported.
            tracing::error!("the run writer has stopped: a run's row is not written");
        }
    }

    /// The id the next run gets (ids never repeat across restarts; 1 when the store cannot
    /// say, logged).
    pub async fn next_run_id(&self) -> u64 {
        let (reply, rx) = oneshot::channel();
        self.queue(Job::NextId(reply));
        rx.await.unwrap_or(1)
    }

    /// A run started: its recording starts now (queued on the recorder's channel ahead of
    /// the run's events), its rows on the writer thread (`robot`: the cell's robot model).
    pub fn started(&self, run: u64, plan: &Plan, robot: &str) {
        // A plan (plain numbers and strings) always serialises; an empty text is stored if not.
        let plan_json = serde_json::to_string(plan).unwrap_or_default();
        let file = format!("run-{run}-{}.mcap", crate::store::now_ms());
        let info = crate::recorder::info(robot, "conventional", Some(plan_json.clone()), "run");
        let recording =
            self.recorder
                .begin(recording_key(run), self.recordings_dir.join(&file), info);
        self.queue(Job::Started {
            run,
            plan_json,
            stitches: plan.stitches.len(),
            file,
            recording,
        });
    }

    /// A run ended (`outcome`: see [`outcome`]): its row, then the end of its recording.
    pub fn finished(
        &self,
        run: u64,
        outcome: &'static str,
        completed: usize,
        last_error: Option<String>,
    ) {
        self.queue(Job::Finished {
            run,
            outcome,
            completed,
            last_error,
        });
    }

    /// Records a task transition (`stitch`: the stitch the machine is at).
    pub fn transition(&self, t: &Transition, stitch: Option<usize>) {
        self.recorder.task(transition_record(t, stitch));
    }

    /// Records a primitive's start, end or abort, one event per arm it belongs to, with the
    /// same conditions as generated demonstrations ([`crate::learned::condition_json`]), so a
    /// run's recording is training data like any demonstration. Homing is not a segment.
    /// `sim_time_s`: the loop's simulated time of the event, when the loop reported it (else
    /// the recording's clock stamps it).
    pub fn primitive(
        &self,
        plan: &Plan,
        activity: Activity,
        kind: PrimitiveEventKind,
        sim_time_s: Option<f64>,
    ) {
        let Activity::Primitive { kind: p, stitch } = activity else {
            return;
        };
        for arm in p.arms() {
            let ev = PrimitiveEvent {
                t_ns: 0,
                primitive: p.as_str().to_owned(),
                arm: crate::recorder::recording_arm(arm.index()),
                kind,
                stitch_index: stitch as i32,
                condition_json: crate::learned::condition_json(plan, stitch, Some(p)),
            };
            match sim_time_s {
                Some(t) => self.recorder.primitive_at(ev, t),
                None => self.recorder.primitive(ev),
            }
        }
    }
}

/// A transition as recordings carry it: states as `phase/meta`, the event's name.
fn transition_record(t: &Transition, stitch: Option<usize>) -> TaskTransition {
    // The planner's enums serialise to snake_case strings; "?" never shows unless that changes.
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
    TaskTransition {
        t_ns: 0,
        from_state: state(t.from_phase, t.from_meta),
        to_state: state(t.to_phase, t.to_meta),
        event,
        stitch_index: stitch.map_or(-1, |s| s as i32),
    }
}

/// The writer thread's state.
struct Writer {
    store: Arc<Store>,
    recorder: RecorderHandle,
    finished: RecordingFinished,
    /// The current run's recording.
    recording: Option<RunRecording>,
}

impl Writer {
    fn run(&mut self, job: Job) {
        match job {
            Job::NextId(reply) => {
                let id = match self.store.next_run_id() {
                    Ok(id) => id.max(1) as u64,
                    Err(e) => {
                        RunsError::NextId(e).log();
                        1
                    }
                };
                // The supervisor waits for this answer; gone, it needs none.
                let _ = reply.send(id);
            }
            Job::Started {
                run,
                plan_json,
                stitches,
                file,
                recording,
            } => {
                if let Err(e) = self.begin(run, &plan_json, stitches, &file, recording) {
                    e.log();
                }
            }
            Job::Finished {
                run,
                outcome,
                completed,
                last_error,
            } => {
                if let Err(source) =
                    self.store
                        .run_finished(run as i64, outcome, completed, last_error.as_deref())
                {
                    RunsError::Finished { run, source }.log();
                }
                if let Some(rec) = self.recording.take() {
                    self.end_recording(&rec);
                }
            }
        }
    }

    /// Persists a started run and links it to its recording, which the recorder started
    /// (or refused) on the supervisor's side.
    fn begin(
        &mut self,
        run: u64,
        plan_json: &str,
        stitches: usize,
        file: &str,
        recording: oneshot::Receiver<Result<(), RecorderError>>,
    ) -> Result<(), RunsError> {
        if let Err(source) = self.store.run_started(run as i64, stitches, plan_json) {
            // The recording is still made, as the run still runs.
            RunsError::Started { run, source }.log();
        }
        let name = format!("run-{run}");
        let row = self
            .store
            .recording_started("run", &name, file, Some(run as i64))
            .map_err(|source| RunsError::RecordingRow {
                run,
                file: file.to_owned(),
                source,
            });
        let key = recording_key(run);
        let linked = match recording.blocking_recv() {
            Ok(Ok(())) => {
                // Recording, with or without its row: it is ended when the run ends.
                self.recording = Some(RunRecording {
                    key,
                    row: row.as_ref().ok().copied(),
                });
                row?
            }
            // A demonstration is recording: the run goes into it.
            Ok(Err(RecorderError::Busy(active))) => {
                let row = row?;
                self.set_status(row, "merged");
                active
            }
            Ok(Err(source)) => {
                let row = row?;
                self.set_status(row, "failed");
                return Err(RunsError::RecordingStart { run, source });
            }
            // The recorder thread is gone (shutting down): nothing records.
            Err(_) => return row.map(|_| ()),
        };
        self.store
            .set_run_recording(run as i64, linked)
            .map_err(|source| RunsError::Link {
                run,
                recording: linked,
                source,
            })
    }

    /// Ends the run's recording and reports how it ended (a recording without a row is only
    /// ended: the store has nothing to mark, and no one is told of an id that does not exist).
    fn end_recording(&mut self, rec: &RunRecording) {
        let outcome = self.recorder.end(rec.key).blocking_recv();
        let Some(row) = rec.row else {
            if let Ok(Err(source)) = outcome {
                RunsError::Finishing {
                    recording: rec.key,
                    source,
                }
                .log();
            }
            return;
        };
        let status = match outcome {
            Ok(Ok(stats)) => {
                if let Err(source) = self.store.recording_finished(
                    row,
                    "complete",
                    stats.bytes,
                    stats.frames,
                    stats.segments,
                ) {
                    RunsError::RecordingStatus {
                        recording: row,
                        status: "complete",
                        source,
                    }
                    .log();
                }
                "complete"
            }
            Ok(Err(source)) => {
                RunsError::Finishing {
                    recording: row,
                    source,
                }
                .log();
                self.set_status(row, "failed");
                "failed"
            }
            // The recorder thread is gone (shutting down): the store marks the file at restart.
            Err(_) => return,
        };
        (self.finished)(row, status);
    }

    /// Writes a recording's final status without a file (logged when it cannot).
    fn set_status(&self, rec: i64, status: &'static str) {
        if let Err(source) = self.store.recording_finished(rec, status, 0, 0, 0) {
            RunsError::RecordingStatus {
                recording: rec,
                status,
                source,
            }
            .log();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use suture_control::Telemetry;

    type Done = std::sync::mpsc::Receiver<(i64, &'static str)>;

    /// What a test holds: the folder, the store, the default plan, the run log, the receiver
    /// of its finished recordings, and the recorder's frame sender (dropped, the recorder
    /// stops).
    struct Fixture {
        dir: tempfile::TempDir,
        store: Arc<Store>,
        plan: Arc<Plan>,
        runs: RunLog,
        done_rx: Done,
        _frames: std::sync::mpsc::SyncSender<Telemetry>,
    }

    /// A store and a recorder in a temporary folder and a run log on them.
    fn fixture() -> Fixture {
        let dir = tempfile::tempdir().unwrap();
        let store = Arc::new(Store::open(&dir.path().join("db.sqlite")).unwrap());
        let (frames_tx, frames_rx) = std::sync::mpsc::sync_channel(16);
        let plan = Arc::new(Plan::default_plan());
        let robot = suture_kinematics::Robot::builtin(&plan.cell.robot).unwrap();
        let names = robot.joint_names().map(str::to_owned).collect();
        let (recorder, _thread) = crate::recorder::spawn(frames_rx, names).unwrap();
        let (done_tx, done_rx) = std::sync::mpsc::channel();
        let runs = RunLog::spawn(
            store.clone(),
            recorder,
            dir.path().to_owned(),
            Box::new(move |rec, status| done_tx.send((rec, status)).unwrap()),
        )
        .unwrap();
        Fixture {
            dir,
            store,
            plan,
            runs,
            done_rx,
            _frames: frames_tx,
        }
    }

    /// A run's rows land in order on the writer thread: the row, the recording linked to it,
    /// the outcome, and the recording's end, reported through the callback; the next id
    /// follows the stored runs (reference: the store's own rows, read back).
    #[tokio::test]
    async fn a_run_is_written_in_order_and_its_recording_reported() {
        let Fixture {
            dir: _dir,
            store,
            plan,
            runs,
            done_rx,
            _frames,
        } = fixture();
        assert_eq!(runs.next_run_id().await, 1);
        runs.started(1, &plan, &plan.cell.robot);
        runs.finished(1, "completed", 3, Some("a last error".to_owned()));
        let (rec, status) = tokio::task::spawn_blocking(move || {
            done_rx.recv_timeout(std::time::Duration::from_secs(30))
        })
        .await
        .unwrap()
        .unwrap();
        assert_eq!(status, "complete");
        let (row, plan_json) = store.run(1).unwrap().unwrap();
        assert_eq!(row.outcome.as_deref(), Some("completed"));
        assert_eq!(row.completed_stitches, Some(3));
        assert_eq!(row.error.as_deref(), Some("a last error"));
        assert_eq!(row.recording_id, Some(rec));
        assert_eq!(Plan::from_json(&plan_json).unwrap(), *plan);
        let recording = store.recording(rec).unwrap().unwrap();
        assert_eq!(
            (recording.status.as_str(), recording.run_id),
            ("complete", Some(1))
        );
        assert_eq!(runs.next_run_id().await, 2);
    }

    /// The run's first motion is in its recording however slow the store is: the primitive
    /// events sent right after the run starts, while the writer thread still waits on the
    /// store (held here by a long write transaction of another connection), are in the file
    /// (reference: the file read back by the recordings crate's own reader).
    #[tokio::test]
    async fn the_first_segment_is_recorded_while_the_store_is_slow() {
        let Fixture {
            dir,
            store,
            plan,
            runs,
            done_rx,
            _frames,
        } = fixture();
        let db = dir.path().join("db.sqlite");
        // Another writer holds the database for a while: the run's rows wait behind it.
        let blocker = rusqlite::Connection::open(&db).unwrap();
        blocker.execute_batch("BEGIN IMMEDIATE").unwrap();
        runs.started(1, &plan, &plan.cell.robot);
        let approach = Activity::Primitive {
            kind: suture_planner::PrimitiveKind::Approach,
            stitch: 0,
        };
        runs.primitive(&plan, approach, PrimitiveEventKind::Start, None);
        runs.primitive(&plan, approach, PrimitiveEventKind::End, None);
        std::thread::sleep(std::time::Duration::from_millis(300));
        blocker.execute_batch("COMMIT").unwrap();
        runs.finished(1, "completed", 1, None);
        let (rec, status) = tokio::task::spawn_blocking(move || {
            done_rx.recv_timeout(std::time::Duration::from_secs(30))
        })
        .await
        .unwrap()
        .unwrap();
        assert_eq!(status, "complete");
        let row = store.recording(rec).unwrap().unwrap();
        let seen = suture_recordings::inspect(&dir.path().join(&row.file)).unwrap();
        let approaches: Vec<_> = seen
            .segments
            .iter()
            .filter(|s| s.primitive == "approach" && s.stitch == 0)
            .collect();
        assert_eq!(
            approaches.len(),
            suture_planner::PrimitiveKind::Approach.arms().len(),
            "{:?}",
            seen.segments
        );
        assert_eq!(store.run(1).unwrap().unwrap().0.recording_id, Some(rec));
    }

    /// A run's recording key never equals a store row id and names its run.
    #[test]
    fn a_run_recording_key_names_its_run() {
        assert_eq!(run_of_key(recording_key(7)), Some(7));
        assert_eq!(run_of_key(3), None);
        assert!(recording_key(1) < 0);
    }

    /// How a run ended, from where the machine stopped.
    #[test]
    fn a_run_ends_completed_failed_or_aborted() {
        assert_eq!(outcome(Phase::Done, MetaState::Enabled), "completed");
        assert_eq!(outcome(Phase::Insert, MetaState::Fault), "failed");
        assert_eq!(outcome(Phase::Insert, MetaState::Enabled), "aborted");
    }
}
