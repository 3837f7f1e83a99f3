//! The REST API's wire types: what each handler returns (and the bodies it takes), converted
//! from the internal types at the edge. They are the one description of the JSON: serde writes
//! it from them, and `utoipa` derives the OpenAPI document's schemas from them
//! ([`super::openapi`]), from which the web's TypeScript types are generated
//! (`web/src/lib/api.gen.ts`). The plan file format and the task machine's snapshot are the
//! planner's own types (its `openapi` feature derives their schemas); everything else the
//! server says is here.
//!
//! Frames are named in keys: `force_cue_base` is in the arm's base axes.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use serde_json::Value;
use suture_planner::{Plan, Report, StitchCost, Transition};
use utoipa::ToSchema;

use crate::store::{AuditRow, RecordingRow, RunRow};

/// `{"error": {code, message, details}}`: every error response.
#[derive(Debug, Serialize, ToSchema)]
#[schema(as = Error)]
#[serde(deny_unknown_fields)]
pub struct ErrorBody {
    /// The error.
    pub error: ErrorDetail,
}

/// What went wrong.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ErrorDetail {
    /// Stable machine-readable code.
    pub code: ErrorCode,
    /// A readable sentence.
    pub message: String,
    /// More about it (the task's state for a refusal, the diagnostics of an invalid plan, the
    /// limit of a too-large body), or `null`.
    #[schema(value_type = Option<Object>, required = true)]
    pub details: Value,
}

/// The error codes, one per status.
#[derive(Debug, Clone, Copy, Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCode {
    /// 400.
    BadRequest,
    /// 401.
    Unauthorized,
    /// 404.
    NotFound,
    /// 409.
    Conflict,
    /// 422.
    Invalid,
    /// 503: the robot is in fault.
    Fault,
    /// 408.
    Timeout,
    /// 413.
    PayloadTooLarge,
    /// 500.
    Internal,
}

/// `GET /health`.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Health {
    /// Always `ok`.
    #[schema(value_type = String, example = "ok")]
    pub status: &'static str,
    /// The server's version.
    pub version: &'static str,
    /// The robot backend (`sim`, `crtk`).
    pub backend: String,
    /// Seconds since the server started.
    pub uptime_s: f64,
}

/// A pose as position and unit quaternion (x, y, z, w), in the frame its key names.
#[derive(Debug, Clone, Copy, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PoseXyzw {
    /// Position (m).
    #[schema(min_items = 3, max_items = 3)]
    pub position_m: [f64; 3],
    /// Orientation, unit quaternion x, y, z, w.
    #[schema(min_items = 4, max_items = 4)]
    pub quaternion_xyzw: [f64; 4],
}

impl From<suture_control::PoseXyzw> for PoseXyzw {
    fn from(p: suture_control::PoseXyzw) -> Self {
        Self {
            position_m: p.position_m,
            quaternion_xyzw: p.quaternion_xyzw,
        }
    }
}

/// The teleoperation console's IK mode.
#[derive(Debug, Clone, Copy, Serialize, ToSchema)]
#[serde(rename_all = "kebab-case")]
pub enum IkModeName {
    /// (16)-(19): the pseudo-inverse with no nullspace motion.
    Conventional,
    /// (27)-(28): the nullspace maximises manipulability.
    ManipulabilityMax,
    /// Switches between the two by manipulability.
    Adaptive,
}

impl From<crate::teleop_ik::IkMode> for IkModeName {
    fn from(m: crate::teleop_ik::IkMode) -> Self {
        match m {
            crate::teleop_ik::IkMode::Conventional => IkModeName::Conventional,
            crate::teleop_ik::IkMode::ManipulabilityMax => IkModeName::ManipulabilityMax,
            crate::teleop_ik::IkMode::Adaptive => IkModeName::Adaptive,
        }
    }
}

/// What an arm measures, as both `GET /robot` and the stream's frames carry it: joints, tip
/// (base frame), jaw, motors, wrenches.
#[derive(Debug, Serialize, ToSchema)]
pub struct ArmMeasured {
    /// Joint positions (rad, m for prismatic).
    pub q: Vec<f64>,
    /// Joint velocities.
    pub dq: Vec<f64>,
    /// Joint torques (N m).
    pub tau: Vec<f64>,
    /// Instrument tip (base frame).
    pub tip: PoseXyzw,
    /// Jaw opening (rad).
    pub jaw: f64,
    /// The instrument's motor positions.
    pub tool_motors: Vec<f64>,
    /// Estimated tip wrench (N, N m; base frame).
    #[schema(min_items = 6, max_items = 6)]
    pub wrench_estimated: [f64; 6],
    /// Sensed tip wrench (N, N m; base frame).
    #[schema(min_items = 6, max_items = 6)]
    pub wrench_sensor: [f64; 6],
}

impl From<&suture_control::ArmState> for ArmMeasured {
    fn from(s: &suture_control::ArmState) -> Self {
        Self {
            q: s.q().to_vec(),
            dq: s.dq[..s.dof].to_vec(),
            tau: s.tau[..s.dof].to_vec(),
            tip: s.tip.into(),
            jaw: s.jaw,
            tool_motors: s.tool_motors.to_vec(),
            wrench_estimated: s.wrench_estimated,
            wrench_sensor: s.wrench_sensor,
        }
    }
}

/// One arm in `GET /robot`: what it measures, its flange, cost and cue.
#[derive(Debug, Serialize, ToSchema)]
#[schema(as = Arm)]
pub struct ArmView {
    /// What the arm measures.
    #[serde(flatten)]
    pub measured: ArmMeasured,
    /// Flange (base frame).
    pub flange: PoseXyzw,
    /// Manipulability `sqrt(det(J J^T))` (24).
    pub mu: f64,
    /// Haptic cost `H = h_j + h_s` (23).
    #[serde(rename = "H")]
    pub h: f64,
    /// The linear force cue `-k_f (J^+)^T dH/dq` (24), base axes (N); `null` when not
    /// computed.
    #[schema(min_items = 3, max_items = 3)]
    #[schema(required = true)]
    pub force_cue_base: Option<[f64; 3]>,
    /// The teleoperation IK mode.
    pub ik_mode: IkModeName,
}

/// Both arms of the cell.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Arms {
    /// The primary arm.
    pub primary: ArmView,
    /// The secondary arm.
    pub secondary: ArmView,
}

/// How a primitive's success is judged.
#[derive(Debug, Clone, Copy, Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum SuccessChecks {
    /// The simulated world's predicates (needle held, entry and exit, knot).
    World,
    /// No world (real arms): the arms settled at the reference's end.
    JointSettle,
}

/// `GET /robot`.
#[derive(Debug, Serialize, ToSchema)]
#[schema(as = Robot)]
#[serde(deny_unknown_fields)]
pub struct RobotView {
    /// The robot backend.
    pub backend: String,
    /// The robot model.
    pub robot: String,
    /// Joint names of each arm.
    pub joint_names: Vec<String>,
    /// Simulated time (s).
    pub sim_time_s: f64,
    /// Telemetry sequence number.
    pub seq: u64,
    /// Brakes engaged.
    pub braked: bool,
    /// The trajectory running, if any.
    #[schema(required = true)]
    pub executing: Option<u64>,
    /// Its progress, 0 to 1.
    pub progress: f64,
    /// Both arms.
    pub arms: Arms,
    /// The simulated world (needle, holder, tissue entry/exit, thread, imaging); `null` for a
    /// backend without one.
    #[schema(required = true)]
    pub world: Option<World>,
    /// How primitives are judged.
    pub success_checks: SuccessChecks,
}

/// The control loop's deadline statistics (`suture_control::Snapshot`).
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ControlLoop {
    /// Nominal period (us).
    pub period_nominal_us: f64,
    /// Mean measured period (us).
    pub period_mean_us: f64,
    /// Median |period - nominal| (us).
    pub jitter_p50_us: f64,
    /// 99th percentile |period - nominal| (us).
    pub jitter_p99_us: f64,
    /// Largest |period - nominal| (us).
    pub jitter_max_us: f64,
    /// Median work time of a tick (us).
    pub exec_p50_us: f64,
    /// 99th percentile work time of a tick (us).
    pub exec_p99_us: f64,
    /// Largest work time of a tick (us).
    pub exec_max_us: f64,
    /// Ticks that overran.
    pub overruns: u64,
    /// Ticks run.
    pub ticks: u64,
    /// Simulated control periods run.
    pub sim_steps: u64,
    /// Simulated time per real time.
    pub sim_speed: f64,
    /// Telemetry frames dropped.
    pub telemetry_dropped: u64,
    /// Loop events dropped.
    pub events_dropped: u64,
    /// Commands received.
    pub commands_received: u64,
    /// Joint targets refused by the limit or velocity checks.
    pub refused_targets: u64,
    /// The control thread's `SCHED_FIFO` priority (0: normal scheduler).
    pub realtime_priority: u64,
    /// The tick running when the latest e-stop was requested.
    #[schema(required = true)]
    pub estop_requested_tick: Option<u64>,
    /// The tick that engaged the brakes for it.
    #[schema(required = true)]
    pub estop_braked_tick: Option<u64>,
    /// Their difference (0 or 1: within one tick).
    #[schema(required = true)]
    pub estop_latency_ticks: Option<u64>,
}

impl From<suture_control::Snapshot> for ControlLoop {
    fn from(s: suture_control::Snapshot) -> Self {
        Self {
            period_nominal_us: s.period_nominal_us,
            period_mean_us: s.period_mean_us,
            jitter_p50_us: s.jitter_p50_us,
            jitter_p99_us: s.jitter_p99_us,
            jitter_max_us: s.jitter_max_us,
            exec_p50_us: s.exec_p50_us,
            exec_p99_us: s.exec_p99_us,
            exec_max_us: s.exec_max_us,
            overruns: s.overruns,
            ticks: s.ticks,
            sim_steps: s.sim_steps,
            sim_speed: s.sim_speed,
            telemetry_dropped: s.telemetry_dropped,
            events_dropped: s.events_dropped,
            commands_received: s.commands_received,
            refused_targets: s.refused_targets,
            realtime_priority: s.realtime_priority,
            estop_requested_tick: s.estop_requested_tick,
            estop_braked_tick: s.estop_braked_tick,
            estop_latency_ticks: s.estop_latency_ticks,
        }
    }
}

/// The recorder's frame counters.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RecorderCounters {
    /// Telemetry frames that reached the recorder.
    pub frames_in: u64,
    /// Frames missing from the sequence while a recording was active.
    pub frames_lost: u64,
    /// Frames written.
    pub frames_written: u64,
}

impl From<crate::recorder::RecorderSnapshot> for RecorderCounters {
    fn from(s: crate::recorder::RecorderSnapshot) -> Self {
        Self {
            frames_in: s.frames_in,
            frames_lost: s.frames_lost,
            frames_written: s.frames_written,
        }
    }
}

/// `GET /diagnostics`.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Diagnostics {
    /// The control loop.
    pub control_loop: ControlLoop,
    /// The recorder.
    pub recorder: RecorderCounters,
    /// The latest telemetry frame's sequence number.
    pub telemetry_seq: u64,
    /// Its simulated time (s).
    pub sim_time_s: f64,
    /// The loop's e-stop flag.
    pub estop_requested: bool,
}

/// What the world measured for one stitch in the last run (or single primitives).
#[derive(Debug, Clone, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct StitchResult {
    /// Where the tip entered the tissue (world, m).
    #[schema(min_items = 3, max_items = 3)]
    #[schema(required = true)]
    pub entry_m: Option<[f64; 3]>,
    /// Where it left it.
    #[schema(min_items = 3, max_items = 3)]
    #[schema(required = true)]
    pub exit_m: Option<[f64; 3]>,
    /// Distance of the entry from the planned insertion point (m).
    #[schema(required = true)]
    pub entry_error_m: Option<f64>,
    /// Distance of the exit from the planned exit point (m).
    #[schema(required = true)]
    pub exit_error_m: Option<f64>,
    /// The imaged tip (localize_tip).
    #[schema(min_items = 3, max_items = 3)]
    #[schema(required = true)]
    pub imaged_tip_m: Option<[f64; 3]>,
    /// Distance of the imaged tip from the true tip (m).
    #[schema(required = true)]
    pub imaging_error_m: Option<f64>,
    /// Loops of the knot around the other jaw.
    #[schema(required = true)]
    pub knot_loops: Option<f64>,
    /// How far the knot was pulled (m).
    #[schema(required = true)]
    pub knot_pull_m: Option<f64>,
}

impl From<&suture_sim::StitchMeasurements> for StitchResult {
    fn from(m: &suture_sim::StitchMeasurements) -> Self {
        Self {
            entry_m: m.entry_m,
            exit_m: m.exit_m,
            entry_error_m: m.entry_error_m,
            exit_error_m: m.exit_error_m,
            imaged_tip_m: m.imaged_tip_m,
            imaging_error_m: m.imaging_error_m,
            knot_loops: m.knot_loops,
            knot_pull_m: m.knot_pull_m,
        }
    }
}

/// `GET /task`: the task machine's snapshot plus the run.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct TaskView {
    /// The machine's snapshot.
    #[serde(flatten)]
    pub status: suture_planner::Status,
    /// The current (or last) `go` run.
    #[schema(required = true)]
    pub run_id: Option<u64>,
    /// How the last run ended (`completed`, `failed`, `aborted`), `null` while running.
    #[schema(required = true)]
    pub run_outcome: Option<String>,
    /// The last planning or execution error, if any.
    #[schema(required = true)]
    pub last_error: Option<String>,
    /// Per stitch of the current plan, what the world measured so far.
    pub stitch_results: Vec<StitchResult>,
}

impl From<&crate::supervisor::TaskView> for TaskView {
    fn from(v: &crate::supervisor::TaskView) -> Self {
        Self {
            status: v.status.clone(),
            run_id: v.run_id,
            run_outcome: v.run_outcome.map(str::to_owned),
            last_error: v.last_error.clone(),
            stitch_results: v.stitch_results.iter().map(StitchResult::from).collect(),
        }
    }
}

/// The answer to a task command (`/task/{action}`, `/estop`, `/estop/release`).
#[derive(Debug, Serialize, ToSchema)]
#[schema(as = TaskCommand)]
#[serde(deny_unknown_fields)]
pub struct TaskCommandReply {
    /// The transition taken.
    pub transition: Transition,
    /// The task after it.
    pub task: TaskView,
}

/// `202` of `POST /primitives/{kind}`.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PrimitiveAccepted {
    /// The primitive.
    pub primitive: suture_planner::PrimitiveKind,
    /// For which stitch.
    pub stitch: usize,
    /// The transition taken.
    pub transition: Transition,
}

/// `202` of `POST /plan/go`.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct GoAccepted {
    /// The run started (`null`: the plan continues one that is running).
    #[schema(required = true)]
    pub run_id: Option<u64>,
    /// The transition taken.
    pub transition: Transition,
}

/// `PUT /plan`: the plan loaded and its report.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PlanLoaded {
    /// The plan.
    pub plan: Plan,
    /// Its validation.
    pub report: Report,
}

/// `POST /plan/optimize`.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Optimized {
    /// The optimised plan (not loaded).
    pub plan: Plan,
    /// Per stitch, the cost before and after.
    pub costs: Vec<StitchCost>,
    /// Summed cost before (`null` when a pose is unreachable).
    #[schema(required = true)]
    pub before_total: Option<f64>,
    /// ... and after.
    #[schema(required = true)]
    pub after_total: Option<f64>,
    /// `1 - after / before`, when both are finite.
    #[schema(required = true)]
    pub improvement: Option<f64>,
}

/// One entry of a model's condition vector.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ConditionField {
    /// Field name (`insertion_x`, ...).
    pub name: String,
    /// Unit.
    pub unit: String,
}

/// Who trained a model, on what.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// The program that trained it.
    pub trainer: String,
    /// SHA-256 of the training data.
    pub dataset_sha256: String,
    /// Demonstrations used.
    pub episodes: usize,
    /// Creation time, RFC 3339.
    pub created: String,
}

/// What a model's output holds.
#[derive(Debug, Clone, Copy, Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum ModelOutput {
    /// The mean joint angles.
    Mean,
    /// The mean, then the log standard deviation.
    MeanLogstd,
}

/// The parts of a model's manifest the Models page shows.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ModelManifest {
    /// Joints per arm.
    pub dof: usize,
    /// Duration of the trajectory at t = 1 (s).
    pub duration_s: f64,
    /// The condition vector.
    pub condition: Vec<ConditionField>,
    /// What its output holds.
    pub output: ModelOutput,
    /// Who trained it.
    pub provenance: Provenance,
}

impl From<&suture_lfd::Manifest> for ModelManifest {
    fn from(m: &suture_lfd::Manifest) -> Self {
        Self {
            dof: m.dof,
            duration_s: m.duration_s,
            condition: m
                .condition
                .iter()
                .map(|c| ConditionField {
                    name: c.name.clone(),
                    unit: c.unit.clone(),
                })
                .collect(),
            output: match m.output {
                suture_lfd::OutputKind::Mean => ModelOutput::Mean,
                suture_lfd::OutputKind::MeanLogstd => ModelOutput::MeanLogstd,
            },
            provenance: Provenance {
                trainer: m.provenance.trainer.clone(),
                dataset_sha256: m.provenance.dataset_sha256.clone(),
                episodes: m.provenance.episodes,
                created: m.provenance.created.clone(),
            },
        }
    }
}

/// One model folder `models/<primitive>/<arm>/`.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Model {
    /// Primitive (folder name).
    pub primitive: String,
    /// Arm (folder name).
    pub arm: String,
    /// The folder.
    pub dir: String,
    /// `torchscript`, `promp` or `dmp`, when the manifest could be read.
    #[schema(required = true)]
    pub backend: Option<String>,
    /// Whether it loaded.
    pub available: bool,
    /// Why not, if it did not.
    #[schema(required = true)]
    pub error: Option<String>,
    /// Its manifest, when it loaded.
    #[schema(required = true)]
    pub manifest: Option<ModelManifest>,
}

/// `GET /models`.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Models {
    /// The model folder.
    pub root: String,
    /// Every model in it.
    pub models: Vec<Model>,
}

/// What a rescan changed: `[primitive, arm]` pairs (`[primitive, arm, error]` for failures).
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Reload {
    /// Loaded (new or changed).
    pub loaded: Vec<Vec<String>>,
    /// Failed to load.
    pub failed: Vec<Vec<String>>,
    /// Folders gone.
    pub removed: Vec<Vec<String>>,
}

impl From<suture_lfd::RefreshReport> for Reload {
    fn from(r: suture_lfd::RefreshReport) -> Self {
        Self {
            loaded: r.loaded.into_iter().map(|(p, a)| vec![p, a]).collect(),
            failed: r
                .failed
                .into_iter()
                .map(|(p, a, e)| vec![p, a, e])
                .collect(),
            removed: r.removed.into_iter().map(|(p, a)| vec![p, a]).collect(),
        }
    }
}

/// `POST /models/reload`.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ModelsReloaded {
    /// The model folder.
    pub root: String,
    /// Every model in it.
    pub models: Vec<Model>,
    /// What the rescan changed.
    pub reload: Reload,
}

/// One run.
// Open (no `deny_unknown_fields`): the detail view flattens it and adds fields.
#[derive(Debug, Serialize, ToSchema)]
pub struct Run {
    /// Run id.
    pub id: i64,
    /// Start (Unix ms).
    pub started_ms: i64,
    /// End (Unix ms), `null` while running.
    #[schema(required = true)]
    pub finished_ms: Option<i64>,
    /// `completed`, `failed`, `aborted`, `interrupted`, or `null` while running.
    #[schema(required = true)]
    pub outcome: Option<String>,
    /// Stitches in the plan.
    pub total_stitches: i64,
    /// Stitches completed when it ended.
    #[schema(required = true)]
    pub completed_stitches: Option<i64>,
    /// The recording that holds it.
    #[schema(required = true)]
    pub recording_id: Option<i64>,
    /// The last error of the run, if any.
    #[schema(required = true)]
    pub error: Option<String>,
}

impl From<RunRow> for Run {
    fn from(r: RunRow) -> Self {
        Self {
            id: r.id,
            started_ms: r.started_ms,
            finished_ms: r.finished_ms,
            outcome: r.outcome,
            total_stitches: r.total_stitches,
            completed_stitches: r.completed_stitches,
            recording_id: r.recording_id,
            error: r.error,
        }
    }
}

/// `GET /runs`.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Runs {
    /// Newest first.
    pub runs: Vec<Run>,
}

/// `GET /runs/{id}`: the run and its plan.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RunDetail {
    /// The run.
    #[serde(flatten)]
    pub run: Run,
    /// The plan it ran (`null` if the stored one no longer parses).
    #[schema(required = true)]
    pub plan: Option<Plan>,
}

/// What a recording holds.
#[derive(Debug, Clone, Copy, Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum RecordingKind {
    /// A `go` run.
    Run,
    /// A teleoperated demonstration.
    Demo,
}

/// One recording (an MCAP file in the data dir).
// Open (no `deny_unknown_fields`): the detail view flattens it and adds fields.
#[derive(Debug, Serialize, ToSchema)]
pub struct Recording {
    /// Recording id.
    pub id: i64,
    /// `run` or `demo`.
    pub kind: RecordingKind,
    /// A name (the demo's name, or `run-<id>`).
    pub name: String,
    /// File name inside the data dir's `recordings/`.
    pub file: String,
    /// Start (Unix ms).
    pub started_ms: i64,
    /// End (Unix ms), `null` while recording.
    #[schema(required = true)]
    pub finished_ms: Option<i64>,
    /// `recording`, `complete`, `recovered` or `failed`.
    pub status: String,
    /// The run recorded in it, if any.
    #[schema(required = true)]
    pub run_id: Option<i64>,
    /// File size (bytes).
    pub bytes: i64,
    /// Frames per arm.
    pub frames: i64,
    /// Completed primitive segments.
    pub segments: i64,
}

impl From<RecordingRow> for Recording {
    fn from(r: RecordingRow) -> Self {
        Self {
            id: r.id,
            kind: if r.kind == "demo" {
                RecordingKind::Demo
            } else {
                RecordingKind::Run
            },
            name: r.name,
            file: r.file,
            started_ms: r.started_ms,
            finished_ms: r.finished_ms,
            status: r.status,
            run_id: r.run_id,
            bytes: r.bytes,
            frames: r.frames,
            segments: r.segments,
        }
    }
}

/// `GET /recordings`.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Recordings {
    /// Newest first.
    pub recordings: Vec<Recording>,
}

/// One primitive segment of a recording.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Segment {
    /// Primitive.
    pub primitive: String,
    /// Arm.
    pub arm: String,
    /// Stitch index.
    pub stitch: i64,
    /// Start, seconds from the file's first message.
    pub start_s: f64,
    /// End, seconds from the file's first message.
    pub end_s: f64,
}

/// One topic of a recording.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Topic {
    /// Topic.
    pub topic: String,
    /// Message type.
    #[serde(rename = "type")]
    pub type_name: String,
    /// Message encoding.
    pub encoding: String,
    /// Messages.
    pub count: u64,
    /// Mean rate over the topic's span (Hz).
    #[schema(required = true)]
    pub rate_hz: Option<f64>,
    /// Messages that could not be decoded.
    pub skipped: u64,
    /// Why, when the whole channel is undecodable.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub skip_reason: Option<String>,
}

/// `GET /recordings/{id}`: the row plus what the file holds (a recording still being written,
/// or without a file, has only the row; one whose file cannot be read has `inspect_error`).
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RecordingDetail {
    /// The recording.
    #[serde(flatten)]
    pub recording: Recording,
    /// Its length (s).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub duration_s: Option<f64>,
    /// Its primitive segments.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub segments_detail: Option<Vec<Segment>>,
    /// Its topics.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub topics: Option<Vec<Topic>>,
    /// Why the file could not be read.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub inspect_error: Option<String>,
}

impl RecordingDetail {
    /// The row with what the file holds.
    pub fn new(
        row: RecordingRow,
        inspection: Option<Result<suture_recordings::Inspection, String>>,
    ) -> Self {
        let mut d = Self {
            recording: row.into(),
            duration_s: None,
            segments_detail: None,
            topics: None,
            inspect_error: None,
        };
        match inspection {
            Some(Ok(i)) => {
                d.duration_s = Some(i.duration_s);
                d.segments_detail = Some(
                    i.segments
                        .iter()
                        .map(|s| Segment {
                            primitive: s.primitive.clone(),
                            arm: s.arm.clone(),
                            stitch: s.stitch,
                            start_s: s.start_s,
                            end_s: s.end_s,
                        })
                        .collect(),
                );
                d.topics = Some(
                    i.topics
                        .iter()
                        .map(|t| Topic {
                            topic: t.topic.clone(),
                            type_name: t.type_name.clone(),
                            encoding: t.encoding.clone(),
                            count: t.count,
                            rate_hz: t.rate_hz.is_finite().then_some(t.rate_hz),
                            skipped: t.skipped,
                            skip_reason: t.skip_reason.clone(),
                        })
                        .collect(),
                );
            }
            Some(Err(e)) => d.inspect_error = Some(e),
            None => {}
        }
        d
    }
}

/// One exported episode.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ExportedEpisode {
    /// Its index in the export.
    pub episode_index: u64,
    /// Primitive.
    pub primitive: String,
    /// Arm.
    pub arm: String,
    /// Stitch.
    pub stitch_index: i64,
    /// Rows written.
    pub frames: usize,
    /// Frames of the recording it came from.
    pub source_frames: usize,
}

/// `POST /recordings/{id}/export`.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Exported {
    /// The recording.
    pub recording_id: i64,
    /// `parquet`, `npz`, `csv` or `lerobot`.
    pub format: String,
    /// Where the files are.
    pub out_dir: String,
    /// The files written.
    pub outputs: Vec<String>,
    /// The episodes.
    pub episodes: Vec<ExportedEpisode>,
    /// Segments dropped (aborted, or without frames).
    pub dropped_aborted: u64,
    /// Rows written in all.
    pub frames: u64,
}

/// `POST /demos/start` (201) and `POST /demos/stop`.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct DemoRecording {
    /// The demonstration's recording.
    pub recording_id: i64,
    /// Its row.
    #[schema(required = true)]
    pub recording: Option<Recording>,
}

/// One audit entry.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct AuditEntry {
    /// Sequence.
    pub id: i64,
    /// When (Unix ms).
    pub at_ms: i64,
    /// Who (peer address).
    pub client: String,
    /// What (`POST /api/v1/plan/go`).
    pub command: String,
    /// HTTP status of the outcome.
    pub status: i64,
}

impl From<AuditRow> for AuditEntry {
    fn from(r: AuditRow) -> Self {
        Self {
            id: r.id,
            at_ms: r.at_ms,
            client: r.client,
            command: r.command,
            status: r.status,
        }
    }
}

/// `GET /audit`.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Audit {
    /// Newest first.
    pub audit: Vec<AuditEntry>,
}

/// One arm of the cell's URDF.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ModelArm {
    /// Which arm.
    pub arm: suture_planner::Arm,
    /// Its link and joint prefix.
    pub prefix: String,
    /// Its base link.
    pub base_link: String,
    /// Its tip link.
    pub tip_link: String,
    /// Its joints, in order.
    pub joint_names: Vec<String>,
    /// Its base in the world.
    pub world_from_base: PoseXyzw,
}

/// `GET /robot/model`: one URDF for both arms (prefixed links under `world`).
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RobotModel {
    /// The robot model.
    pub robot: String,
    /// Always `urdf`.
    #[schema(value_type = String, example = "urdf")]
    pub format: &'static str,
    /// The root link (`world`).
    pub root_link: String,
    /// The URDF.
    pub urdf: String,
    /// Both arms.
    pub arms: Vec<ModelArm>,
    /// File name -> base64 content; the built-in models have none.
    pub meshes: BTreeMap<String, String>,
}

/// The commands of `POST /task/{action}` (the path is parsed by the handler, which answers
/// 404 naming them for any other).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum TaskAction {
    /// Move both arms home.
    Home,
    /// Hold the running motion.
    Pause,
    /// Continue it.
    Resume,
    /// Stop it and end the run.
    Abort,
    /// Clear a fault.
    Reset,
    /// Enable the arms.
    Enable,
    /// Disable them.
    Disable,
}

/// The export formats (the body's `format` is parsed by the handler, which names them in its
/// 400 for any other).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum ExportFormat {
    /// One Parquet file per primitive.
    Parquet,
    /// One `.npz` per episode.
    Npz,
    /// One CSV file per primitive.
    Csv,
    /// A LeRobot dataset (v3.0).
    Lerobot,
}

impl From<&crate::cell_model::CellModel> for RobotModel {
    fn from(m: &crate::cell_model::CellModel) -> Self {
        let arms = m
            .arms()
            .iter()
            .map(|a| {
                let t = a.world_from_base.translation.vector;
                let q = a.world_from_base.rotation.coords;
                ModelArm {
                    arm: a.arm,
                    prefix: a.prefix.clone(),
                    base_link: a.base_link.clone(),
                    tip_link: a.tip_link.clone(),
                    joint_names: a.joint_names.clone(),
                    world_from_base: PoseXyzw {
                        position_m: [t.x, t.y, t.z],
                        quaternion_xyzw: [q.x, q.y, q.z, q.w],
                    },
                }
            })
            .collect();
        Self {
            robot: m.robot_name().to_owned(),
            format: "urdf",
            root_link: crate::cell_model::WORLD_FRAME.to_owned(),
            urdf: m.urdf().to_owned(),
            arms,
            meshes: BTreeMap::new(),
        }
    }
}

impl ExportFormat {
    /// The recordings crate's format (LeRobot with its default options).
    pub fn format(self) -> suture_recordings::export::Format {
        use suture_recordings::export::Format;
        match self {
            ExportFormat::Parquet => Format::Parquet,
            ExportFormat::Npz => Format::Npz,
            ExportFormat::Csv => Format::Csv,
            ExportFormat::Lerobot => Format::Lerobot(Default::default()),
        }
    }
}

/// Body of `POST /primitives/{kind}`.
#[derive(Debug, Default, Deserialize, ToSchema)]
#[schema(as = PrimitiveRequest)]
#[serde(deny_unknown_fields)]
pub struct PrimitiveBody {
    /// Stitch index (default: the current stitch).
    #[schema(minimum = 0)]
    pub stitch: Option<usize>,
}

/// Body of `POST /recordings/{id}/export`.
#[derive(Debug, Default, Deserialize, ToSchema)]
#[schema(as = ExportRequest)]
#[serde(deny_unknown_fields)]
pub struct ExportBody {
    /// `parquet` (default), `npz`, `csv` or `lerobot`.
    #[schema(value_type = Option<ExportFormat>)]
    pub format: Option<String>,
    /// Resample every episode at this rate (Hz, at most
    /// [`super::records::MAX_EXPORT_RATE_HZ`]).
    #[schema(exclusive_minimum = 0.0, maximum = 1000.0)]
    pub rate_hz: Option<f64>,
    /// ... or to this many samples (2 to [`super::records::MAX_EXPORT_LENGTH`]).
    #[schema(minimum = 2, maximum = 10000)]
    pub length: Option<usize>,
    /// Only this primitive.
    pub primitive: Option<String>,
    /// Only this arm.
    pub arm: Option<String>,
    /// Only this stitch.
    pub stitch: Option<i64>,
}

/// Body of `POST /demos/start`.
#[derive(Debug, Default, Deserialize, ToSchema)]
#[schema(as = DemoRequest)]
#[serde(deny_unknown_fields)]
pub struct DemoBody {
    /// A name for the demonstration (default `demo`; the file is `demo-<name>-<ms>.mcap`).
    pub name: Option<String>,
}

// ---------------------------------------------------------------------------------------------
// `WS /api/v1/stream`: not REST, but its messages are in the document's schemas
// (`StreamMessage`) so the web's types for them are generated too.

/// The simulated world: world frame, metres.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct World {
    /// `world_from_needle`: the centre of the semicircle, the wire in its xy plane, the tail
    /// at +x.
    pub needle: PoseXyzw,
    /// The needle's radius.
    pub needle_radius_m: f64,
    /// The needle's tip.
    #[schema(min_items = 3, max_items = 3)]
    pub tip_m: [f64; 3],
    /// The arm whose grasp the needle follows, if any.
    #[schema(required = true)]
    pub holder: Option<suture_planner::Arm>,
    /// Every arm whose jaw closes on the needle.
    pub held_by: Vec<suture_planner::Arm>,
    /// The tip is inside the tissue.
    pub tip_in_tissue: bool,
    /// Some of the wire is inside the tissue.
    pub needle_in_tissue: bool,
    /// The last entry point into the tissue.
    #[schema(required = true, min_items = 3, max_items = 3)]
    pub entry_m: Option<[f64; 3]>,
    /// The last exit point.
    #[schema(required = true, min_items = 3, max_items = 3)]
    pub exit_m: Option<[f64; 3]>,
    /// The thread: a polyline from the needle's tail to its free end (points of 3).
    pub thread: Vec<Vec<f64>>,
    /// The arm holding the thread's free end, if any.
    #[schema(required = true)]
    pub thread_end_held_by: Option<suture_planner::Arm>,
    /// Loops of the thread around the other jaw.
    pub thread_loops: f64,
    /// How far the knot was pulled.
    pub knot_pull_m: f64,
    /// The tip as last imaged (localize_tip).
    #[schema(required = true, min_items = 3, max_items = 3)]
    pub imaged_tip_m: Option<[f64; 3]>,
    /// Images taken.
    pub images: u64,
    /// Needles loaded on the stand.
    pub needles_loaded: u64,
}

impl From<&suture_control::WorldState> for World {
    fn from(w: &suture_control::WorldState) -> Self {
        let c = &w.check;
        let arm = |a: usize| suture_planner::Arm::ALL.get(a).copied();
        Self {
            needle: w.needle.into(),
            needle_radius_m: w.radius_m,
            tip_m: w.tip_m,
            holder: c.holder.and_then(arm),
            held_by: (0..suture_control::ARMS)
                .filter(|&a| c.held_by[a])
                .filter_map(arm)
                .collect(),
            tip_in_tissue: c.tip_in_tissue,
            needle_in_tissue: c.needle_in_tissue,
            entry_m: c.entry_m,
            exit_m: c.exit_m,
            thread: w.thread.iter().map(|p| p.to_vec()).collect(),
            thread_end_held_by: c.thread_end_held_by.and_then(arm),
            thread_loops: c.thread_loops,
            knot_pull_m: c.knot_pull_m,
            imaged_tip_m: w.imaged_tip_m,
            images: w.images,
            needles_loaded: c.needles_loaded,
        }
    }
}

/// One arm of a telemetry frame: what it measures, and the cost and blend of the bridge.
#[derive(Debug, Serialize, ToSchema)]
pub struct ArmFrame {
    /// What the arm measures.
    #[serde(flatten)]
    pub measured: ArmMeasured,
    /// Manipulability (20), computed by the telemetry bridge at stream rate; `null` until the
    /// first computation.
    #[schema(required = true)]
    pub mu: Option<f64>,
    /// Haptic cost `H` (23); `null` until the first computation.
    #[serde(rename = "H")]
    #[schema(required = true)]
    pub h: Option<f64>,
    /// The linear force cue (24), base axes (N); `null` until the first computation.
    #[schema(required = true, min_items = 3, max_items = 3)]
    pub force_cue_base: Option<[f64; 3]>,
    /// The blend weight w (33) of the learned motion the arm runs; `null` on the plan.
    #[schema(required = true)]
    pub blend_w: Option<f64>,
}

/// Both arms of a telemetry frame.
#[derive(Debug, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ArmFrames {
    /// The primary arm.
    pub primary: ArmFrame,
    /// The secondary arm.
    pub secondary: ArmFrame,
}

/// A telemetry frame (`WS /stream`, 100 Hz).
#[derive(Debug, Serialize, ToSchema)]
pub struct TelemetryFrame {
    /// Sequence number (one per control tick).
    pub seq: u64,
    /// Simulated time (s).
    pub sim_time_s: f64,
    /// Brakes engaged.
    pub braked: bool,
    /// The trajectory running, if any.
    #[schema(required = true)]
    pub executing: Option<u64>,
    /// Its progress, 0 to 1.
    pub progress: f64,
    /// The motion is held (paused).
    pub held: bool,
    /// Both arms.
    pub arms: ArmFrames,
    /// The simulated world; `null` for a backend without one.
    #[schema(required = true)]
    pub world: Option<World>,
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

impl From<&suture_control::Telemetry> for TelemetryFrame {
    fn from(t: &suture_control::Telemetry) -> Self {
        let arm = |a: usize| {
            let cues = &t.cues[a];
            ArmFrame {
                measured: (&t.arms[a]).into(),
                mu: finite(cues.mu),
                h: finite(cues.h),
                force_cue_base: cues
                    .force_cue
                    .iter()
                    .all(|v| v.is_finite())
                    .then_some(cues.force_cue),
                blend_w: finite(t.blend_w[a]),
            }
        };
        Self {
            seq: t.seq,
            sim_time_s: t.sim_time_s,
            braked: t.braked,
            executing: t.executing,
            progress: t.progress,
            held: t.held,
            arms: ArmFrames {
                primary: arm(0),
                secondary: arm(1),
            },
            world: t.world.as_ref().map(World::from),
        }
    }
}

/// Where an arm's motion comes from.
#[derive(Debug, Clone, Copy, Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum MotionSource {
    /// The planner's geometric motion only.
    Geometric,
    /// A learned model blended with (or, `--lfd alone`, instead of) the geometric reference.
    Model,
}

/// A server event (`{"type": "event", "event": ...}` on the stream).
#[derive(Debug, Serialize, ToSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum StreamEvent {
    /// The state machine accepted an event.
    Transition {
        /// The transition.
        transition: Transition,
    },
    /// The control loop reported something.
    Loop {
        /// The loop's event.
        event: LoopEventView,
    },
    /// Planning a motion failed.
    PlanningFailed {
        /// What was being planned.
        activity: suture_planner::Activity,
        /// Why.
        message: String,
    },
    /// A `go` run ended.
    RunFinished {
        /// The run.
        run_id: u64,
        /// `completed`, `failed` or `aborted`.
        outcome: String,
    },
    /// A new plan was loaded.
    PlanLoaded {
        /// Its stitches.
        stitches: usize,
    },
    /// A motion was handed to the control loop.
    Executing {
        /// What.
        activity: suture_planner::Activity,
        /// Per arm (primary, secondary).
        #[schema(min_items = 2, max_items = 2)]
        sources: [MotionSource; 2],
        /// Models that were available but refused (validation), with the reason.
        refused_models: Vec<String>,
        /// How much slower than planned the motion runs (1: as planned).
        time_scale: f64,
        /// Per arm, the mean blend weight w (33) the motion is expected to run with; `null`
        /// for an arm on the plan.
        #[schema(min_items = 2, max_items = 2)]
        mean_w: [Option<f64>; 2],
        /// Models whose condition lies outside their training range, with the field: those
        /// arms run on the plan.
        outside_training_range: Vec<String>,
    },
    /// A run's or demonstration's recording finished.
    RecordingFinished {
        /// Recording id.
        recording_id: i64,
        /// `complete` or `failed`.
        status: String,
    },
}

impl From<&crate::supervisor::ServerEvent> for StreamEvent {
    fn from(e: &crate::supervisor::ServerEvent) -> Self {
        use crate::supervisor::ServerEvent as E;
        let source = |s: crate::learned::Source| match s {
            crate::learned::Source::Geometric => MotionSource::Geometric,
            crate::learned::Source::Model => MotionSource::Model,
        };
        match e {
            E::Transition { transition } => StreamEvent::Transition {
                transition: *transition,
            },
            E::Loop { event } => StreamEvent::Loop {
                event: event.into(),
            },
            E::PlanningFailed { activity, message } => StreamEvent::PlanningFailed {
                activity: *activity,
                message: message.clone(),
            },
            E::RunFinished { run_id, outcome } => StreamEvent::RunFinished {
                run_id: *run_id,
                outcome: (*outcome).to_owned(),
            },
            E::PlanLoaded { stitches } => StreamEvent::PlanLoaded {
                stitches: *stitches,
            },
            E::Executing {
                activity,
                sources,
                refused_models,
                time_scale,
                mean_w,
                outside_training_range,
            } => StreamEvent::Executing {
                activity: *activity,
                sources: sources.map(source),
                refused_models: refused_models.clone(),
                time_scale: *time_scale,
                mean_w: *mean_w,
                outside_training_range: outside_training_range.clone(),
            },
            E::RecordingFinished {
                recording_id,
                status,
            } => StreamEvent::RecordingFinished {
                recording_id: *recording_id,
                status: (*status).to_owned(),
            },
        }
    }
}

/// A message of `WS /api/v1/stream`, tagged by `type`.
// Built and serialised once per message: boxing the frame would only add an allocation.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Serialize, ToSchema)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum StreamMessage {
    /// The first message: the task now and the telemetry rate.
    Hello {
        /// The task.
        task: TaskView,
        /// Telemetry frames per second.
        stream_hz: u64,
    },
    /// A telemetry frame.
    Telemetry(TelemetryFrame),
    /// A server event.
    Event {
        /// The event.
        event: StreamEvent,
    },
    /// The client fell behind and missed events.
    Lagged {
        /// How many.
        missed_events: u64,
    },
}

/// Why the control loop refused or abandoned a motion (arms by index: 0 primary, 1
/// secondary).
#[derive(Debug, Clone, Serialize, ToSchema)]
#[schema(as = FailReason)]
#[serde(tag = "reason", rename_all = "snake_case")]
pub enum FailReasonView {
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
    /// A target closer to the other arm, the table or the pad than the cell's clearance.
    Clearance {
        /// Arm index.
        arm: usize,
    },
    /// The brakes are engaged (e-stop).
    Braked,
    /// Another trajectory is running.
    Busy,
    /// The backend refused the target.
    Backend,
    /// The robot faulted, went silent or was lost.
    Robot {
        /// What the robot reported.
        fault: String,
    },
}

impl From<suture_control::FailReason> for FailReasonView {
    fn from(r: suture_control::FailReason) -> Self {
        use suture_control::FailReason as R;
        match r {
            R::JointLimit { arm } => Self::JointLimit { arm },
            R::VelocityLimit { arm } => Self::VelocityLimit { arm },
            R::StartGap { arm } => Self::StartGap { arm },
            R::SettleTimeout => Self::SettleTimeout,
            R::Clearance { arm } => Self::Clearance { arm },
            R::Braked => Self::Braked,
            R::Busy => Self::Busy,
            R::Backend => Self::Backend,
            R::Robot { fault } => Self::Robot {
                fault: fault.to_owned(),
            },
        }
    }
}

/// What the success checks read of the world when a motion settled (arms by index).
#[derive(Debug, Clone, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct WorldCheck {
    /// Which jaws hold the needle.
    #[schema(min_items = 2, max_items = 2)]
    pub held_by: [bool; 2],
    /// The jaw the needle moves with.
    #[schema(required = true)]
    pub holder: Option<usize>,
    /// Body angle of each holding jaw's grasp point on the wire (rad; 0 tail, pi tip).
    #[schema(min_items = 2, max_items = 2)]
    pub grasp_angle_rad: [f64; 2],
    /// The tip is inside the tissue.
    pub tip_in_tissue: bool,
    /// Some of the wire is inside the tissue.
    pub needle_in_tissue: bool,
    /// Where the tip last entered the tissue (world, m).
    #[schema(required = true, min_items = 3, max_items = 3)]
    pub entry_m: Option<[f64; 3]>,
    /// Where it last left it (world, m).
    #[schema(required = true, min_items = 3, max_items = 3)]
    pub exit_m: Option<[f64; 3]>,
    /// Loops of the thread's head about the other jaw.
    pub thread_loops: f64,
    /// The jaw holding the thread's free end.
    #[schema(required = true)]
    pub thread_end_held_by: Option<usize>,
    /// How far the thread ends moved apart after the free end was grasped (m).
    pub knot_pull_m: f64,
    /// Needles placed on the stand so far.
    pub needles_loaded: u64,
}

impl From<&suture_control::WorldCheck> for WorldCheck {
    fn from(c: &suture_control::WorldCheck) -> Self {
        Self {
            held_by: c.held_by,
            holder: c.holder,
            grasp_angle_rad: c.grasp_angle_rad,
            tip_in_tissue: c.tip_in_tissue,
            needle_in_tissue: c.needle_in_tissue,
            entry_m: c.entry_m,
            exit_m: c.exit_m,
            thread_loops: c.thread_loops,
            thread_end_held_by: c.thread_end_held_by,
            knot_pull_m: c.knot_pull_m,
            needles_loaded: c.needles_loaded,
        }
    }
}

/// One image of the needle tip.
#[derive(Debug, Clone, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TipImage {
    /// The measured tip (world, m); `null` when the tip is inside the tissue.
    #[schema(required = true, min_items = 3, max_items = 3)]
    pub measured_m: Option<[f64; 3]>,
    /// The true tip (world, m).
    #[schema(min_items = 3, max_items = 3)]
    pub true_m: [f64; 3],
}

/// What the control loop reported, tagged by `loop_event` (arms by index).
#[derive(Debug, Clone, Serialize, ToSchema)]
#[schema(as = LoopEvent)]
#[serde(tag = "loop_event", rename_all = "snake_case")]
pub enum LoopEventView {
    /// A trajectory started.
    Started {
        /// Its id.
        id: u64,
        /// Simulated time of its first sample (s).
        sim_time_s: f64,
    },
    /// A trajectory ended and the arms settled at its end.
    Completed {
        /// Its id.
        id: u64,
        /// Simulated time when it settled (s).
        sim_time_s: f64,
        /// Per arm, `||q - q_ref(end)||` (rad) when it settled.
        #[schema(min_items = 2, max_items = 2)]
        reference_error_rad: [f64; 2],
        /// The world then, when the backend has one.
        #[schema(required = true)]
        world: Option<WorldCheck>,
    },
    /// The answer to an imaging request (`null`: the backend has no imaging).
    TipImaged {
        /// The image.
        #[schema(required = true)]
        image: Option<TipImage>,
    },
    /// A trajectory was refused before it started.
    Refused {
        /// Its id.
        id: u64,
        /// Why.
        why: FailReasonView,
    },
    /// A running trajectory was abandoned; the arms hold.
    Failed {
        /// Its id.
        id: u64,
        /// Why.
        why: FailReasonView,
        /// Simulated time when it was abandoned (s).
        sim_time_s: f64,
    },
    /// The e-stop engaged the brakes.
    #[serde(rename = "e_stopped")]
    EStopped {
        /// Simulated time (s).
        sim_time_s: f64,
        /// The trajectory that was running, if any.
        #[schema(required = true)]
        interrupted: Option<u64>,
    },
    /// The brakes were released.
    BrakesReleased,
    /// The cell now has the loaded plan's layout.
    CellRebuilt,
    /// The cell was not rebuilt for the loaded plan.
    CellRefused {
        /// Why.
        why: FailReasonView,
    },
    /// Teleoperation of an arm started.
    TeleopEngaged {
        /// Arm index.
        arm: usize,
    },
    /// The teleop watchdog (or a release) held an arm.
    TeleopHeld {
        /// Arm index.
        arm: usize,
        /// True when the watchdog fired.
        watchdog: bool,
    },
    /// A teleop target was refused; the arm holds.
    TeleopRefused {
        /// Arm index.
        arm: usize,
        /// Why.
        why: FailReasonView,
    },
}

impl From<&suture_control::LoopEvent> for LoopEventView {
    fn from(e: &suture_control::LoopEvent) -> Self {
        use suture_control::LoopEvent as E;
        match *e {
            E::Started { id, sim_time_s } => Self::Started { id, sim_time_s },
            E::Completed {
                id,
                sim_time_s,
                reference_error_rad,
                ref world,
                ..
            } => Self::Completed {
                id,
                sim_time_s,
                reference_error_rad,
                world: world.as_ref().map(WorldCheck::from),
            },
            E::TipImaged { ref image } => Self::TipImaged {
                image: image.as_ref().map(|i| TipImage {
                    measured_m: i.measured_m,
                    true_m: i.true_m,
                }),
            },
            E::Refused { id, why } => Self::Refused {
                id,
                why: why.into(),
            },
            E::Failed {
                id,
                why,
                sim_time_s,
            } => Self::Failed {
                id,
                why: why.into(),
                sim_time_s,
            },
            E::EStopped {
                sim_time_s,
                interrupted,
            } => Self::EStopped {
                sim_time_s,
                interrupted,
            },
            E::BrakesReleased => Self::BrakesReleased,
            E::CellRebuilt => Self::CellRebuilt,
            E::CellRefused { why } => Self::CellRefused { why: why.into() },
            E::TeleopEngaged { arm } => Self::TeleopEngaged { arm },
            E::TeleopHeld { arm, watchdog } => Self::TeleopHeld { arm, watchdog },
            E::TeleopRefused { arm, why } => Self::TeleopRefused {
                arm,
                why: why.into(),
            },
        }
    }
}

// ---------------------------------------------------------------------------------------------
// `WS /api/v1/teleop`: the virtual haptic device's replies (its commands are
// `api::teleop::ClientMsg`, schema `TeleopCommand`).

/// Why the console holds arms.
#[derive(Debug, Clone, Copy, Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum HeldReason {
    /// No input for the watchdog's time.
    Watchdog,
    /// The control loop refused a target or held an arm (its event says which).
    ControlLoop,
    /// The client asked (`{"type": "release"}`).
    Release,
}

/// The cost terms (21)-(23) at the commanded joints, or why they could not be computed.
#[derive(Debug, Clone, Serialize, ToSchema)]
#[serde(untagged)]
pub enum TeleopCost {
    /// The terms.
    Terms {
        /// `H = h_j + h_s` (23).
        #[serde(rename = "H")]
        h: f64,
        /// The joint-limit term (21).
        joint_limits: f64,
        /// The singularity term (22).
        singularity: f64,
        /// Manipulability (20).
        mu: f64,
    },
    /// Not computed.
    Error {
        /// Why.
        error: String,
    },
}

/// What the adaptive IK chose for a step (Algorithms 1 and 2).
#[derive(Debug, Clone, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct AdaptiveReport {
    /// The speed case the twist called for.
    pub decided: String,
    /// The case whose joint set was used.
    pub used: String,
    /// That set's joints.
    pub active_joints: Vec<usize>,
    /// The manipulability it aimed for.
    pub goal_manipulability: f64,
}

/// The clearance the commanded joints keep, and its push on the cue.
#[derive(Debug, Clone, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TeleopClearance {
    /// To the other arm (m).
    pub arms_m: f64,
    /// To the table and the pad (m).
    pub environment_m: f64,
    /// The cell's clearance (m).
    pub margin_m: f64,
    /// Why this step was held at the clearance, if it was.
    #[schema(required = true)]
    pub held: Option<String>,
    /// The push away from the clearance, world axes (N).
    #[schema(min_items = 3, max_items = 3)]
    pub cue_n: [f64; 3],
}

/// A message of `WS /api/v1/teleop` to the client, tagged by `type`.
// One per input (200 Hz), built and serialised at once: boxing `State` would add an allocation.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Serialize, ToSchema)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum TeleopMessage {
    /// The first message: the modes, the watchdog and the input limits.
    Hello {
        /// The IK mode now.
        ik_mode: IkModeName,
        /// Every mode.
        ik_modes: Vec<IkModeName>,
        /// Input older than this holds the arm (ms).
        watchdog_ms: u64,
        /// The arms, by name.
        arms: Vec<suture_planner::Arm>,
        /// Largest accepted linear input speed (m/s).
        max_linear_m_s: f64,
        /// Largest accepted angular input speed (rad/s).
        max_angular_rad_s: f64,
    },
    /// A command was refused.
    Error {
        /// `bad_request`, `conflict`, `fault`, `unavailable`, ...
        code: String,
        /// Why.
        message: String,
    },
    /// Arms the console no longer drives (they hold where they are).
    Held {
        /// Why.
        reason: HeldReason,
        /// Which.
        arms: Vec<suture_planner::Arm>,
        /// The control loop's event, for `control_loop`.
        #[serde(skip_serializing_if = "Option::is_none")]
        event: Option<Box<LoopEventView>>,
    },
    /// The IK mode was set.
    Mode {
        /// The mode.
        ik_mode: IkModeName,
        /// The nullspace gain of manipulability-max.
        nullspace_gain: f64,
    },
    /// The arm after one input.
    State {
        /// Input count of the session.
        seq: u64,
        /// The arm.
        arm: suture_planner::Arm,
        /// The IK mode the step used.
        ik_mode: IkModeName,
        /// The clutch was pressed (no motion).
        clutch: bool,
        /// The wrist joints were used.
        wrist: bool,
        /// The commanded joints.
        q: Vec<f64>,
        /// The commanded jaw (rad).
        jaw: f64,
        /// The tip target (base frame).
        target: PoseXyzw,
        /// The force cue (24) with the clearance push, world axes (N).
        #[schema(min_items = 3, max_items = 3)]
        force_cue_world: [f64; 3],
        /// The torque cue, world axes (N m).
        #[schema(min_items = 3, max_items = 3)]
        torque_cue_world: [f64; 3],
        /// The cost terms at the commanded joints.
        cost: TeleopCost,
        /// What the adaptive IK chose (adaptive mode only).
        #[schema(required = true)]
        adaptive: Option<AdaptiveReport>,
        /// Why the IK refused the step, if it did (the arm holds where it was).
        #[schema(required = true)]
        ik_error: Option<String>,
        /// The clearance, when the cell has one.
        #[schema(required = true)]
        clearance: Option<TeleopClearance>,
        /// Always false: the arm is driven.
        held: bool,
    },
}
