// JSON shapes of the suture server (server/src/api, planner/src/plan.rs, planner/src/task.rs).
// Fields the UI does not use are still typed where known, so that drift shows in one place.

export type Vec2 = [number, number];
export type Vec3 = [number, number, number];

export interface Pose {
  position_m: Vec3;
  rpy_rad: Vec3;
}

export interface Grasp {
  angle_rad: number;
  tilt_rad: number;
}

export interface Stitch {
  insertion_cm: Vec2;
  exit_cm: Vec2;
}

export interface Calibration {
  /** World position of the image's top-left corner (m); z is the tissue surface height. */
  origin_m: Vec3;
  /** Angle from world x to image x about world z (rad). */
  yaw_rad: number;
  /** Image scale (pixels per centimetre). */
  px_per_cm: number;
}

/** The plan file format, version 1 (planner/src/plan.rs). */
export interface Plan {
  version: number;
  cell: { robot: string; primary_base: Pose; secondary_base: Pose };
  tissue: { width_cm: number; height_cm: number; thickness_mm: number };
  calibration: Calibration;
  incision: { start_cm: Vec2; end_cm: Vec2 };
  needle: {
    radius_m: number;
    stand: Pose;
    primary_grasp: Grasp;
    secondary_grasp: Grasp;
    overshoot_rad: number;
  };
  assignment: { driver: ArmName; receiver: ArmName };
  grid_cm: number;
  /** Distance of insertion and exit from the incision, each side (cm). */
  bite_cm: number;
  insert_on_left: boolean;
  stitches: Stitch[];
}

export type PointKind = "insertion" | "exit";
export type ArmName = "primary" | "secondary";
export const ARMS: ArmName[] = ["primary", "secondary"];

/** One validation finding (planner/src/validate.rs). */
export interface Diagnostic {
  stitch: number | null;
  /** The primitive whose planned motion fails (null for geometry and key-pose findings). */
  primitive?: string | null;
  field: string;
  code: string;
  message: string;
}

export interface Report {
  valid: boolean;
  diagnostics: Diagnostic[];
}

export type Phase =
  | "idle"
  | "homing"
  | "approach"
  | "grasp"
  | "insert"
  | "localize_tip"
  | "pull_out"
  | "handover"
  | "knot"
  | "done";

export const PHASES: Phase[] = [
  "idle",
  "homing",
  "approach",
  "grasp",
  "insert",
  "localize_tip",
  "pull_out",
  "handover",
  "knot",
  "done",
];

/** The task's primitives in task order: the one list in TypeScript (`tests/tests/e2e/
 * primitive_lists.rs` checks it against the Rust `suture_planner::PrimitiveKind::ALL`). */
export const PRIMITIVES = ["approach", "grasp", "insert", "localize_tip", "pull_out", "handover", "knot"] as const;

/** One of [`PRIMITIVES`]. */
export type PrimitiveKind = (typeof PRIMITIVES)[number];

export type MetaState = "disabled" | "enabled" | "paused" | "fault";

export type Activity =
  | { activity: "homing" }
  | { activity: "primitive"; kind: string; stitch: number };

/** `GET /api/v1/task` (the machine's status plus the run). */
export interface TaskView {
  phase: Phase;
  meta_state: MetaState;
  stitch: number | null;
  completed_stitches: number;
  total_stitches: number;
  needle_holder: "none" | ArmName;
  allowed: string[];
  expected_primitive?: Activity | null;
  running?: Activity | null;
  auto?: boolean;
  homed?: boolean;
  estop_latched?: boolean;
  run_id?: number | null;
  run_outcome?: string | null;
  last_error?: string | null;
  /** Per stitch, what the simulated world measured (entry/exit errors, imaging, knot). */
  stitch_results?: StitchResult[];
}

export interface StitchResult {
  entry_m: Vec3 | null;
  exit_m: Vec3 | null;
  entry_error_m: number | null;
  exit_error_m: number | null;
  imaged_tip_m: Vec3 | null;
  imaging_error_m: number | null;
  knot_loops: number | null;
  knot_pull_m: number | null;
}

export interface PoseXyzw {
  position_m: Vec3;
  quaternion_xyzw: [number, number, number, number];
}

/** One arm of a telemetry frame (`WS /api/v1/stream`, type `telemetry`). */
export interface ArmFrame {
  q: number[];
  dq: number[];
  tau: number[];
  jaw: number;
  tip: PoseXyzw;
  flange?: PoseXyzw;
  tool_motors?: number[];
  wrench_estimated?: number[];
  wrench_sensor?: number[];
  /** Manipulability (20), cost H (23) and the linear force cue (24, N, base axes), computed
   * by the server at stream rate; `null` until the first computation. */
  mu?: number | null;
  H?: number | null;
  force_cue_base?: number[] | null;
  /** The blend weight w (33) of the learned motion the arm runs; null on the plan. */
  blend_w?: number | null;
  /** Optional: link frames a server may stream. */
  frames?: PoseXyzw[] | Vec3[];
}

/** The simulated world (server/src/api/stream.rs `world_json`); world frame, metres. */
export interface WorldFrame {
  /** `world_from_needle`: centre of the semicircle, wire in its xy plane, tail at +x. */
  needle: PoseXyzw;
  needle_radius_m: number;
  tip_m: Vec3;
  holder: ArmName | null;
  held_by: ArmName[];
  tip_in_tissue: boolean;
  needle_in_tissue: boolean;
  entry_m: Vec3 | null;
  exit_m: Vec3 | null;
  /** Polyline from the needle's tail to the thread's free end. */
  thread: Vec3[];
  thread_end_held_by: ArmName | null;
  thread_loops: number;
  knot_pull_m: number;
  imaged_tip_m: Vec3 | null;
  images: number;
  needles_loaded: number;
}

export interface Telemetry {
  type: "telemetry";
  seq: number;
  sim_time_s: number;
  braked: boolean;
  executing: number | null;
  progress: number;
  held: boolean;
  arms: Record<ArmName, ArmFrame>;
  /** The simulated world (absent for a backend without one). */
  world?: WorldFrame | null;
}

/** `GET /api/v1/robot`. */
export interface RobotView {
  backend: string;
  robot: string;
  joint_names: string[];
  sim_time_s: number;
  seq: number;
  braked: boolean;
  arms: Record<ArmName, ArmFrame & { mu: number; H: number; force_cue_base: number[]; ik_mode: string }>;
  world?: WorldFrame | null;
}

/** Messages of `WS /api/v1/stream`. */
export type StreamMessage =
  | { type: "hello"; task: TaskView; stream_hz?: number }
  | Telemetry
  | { type: "event"; event: ServerEvent }
  | { type: "lagged"; missed_events: number };

export interface ServerEvent {
  kind: string;
  [k: string]: unknown;
}

/** Error body of every API error. */
export interface ErrorBody {
  error: { code: string; message: string; details: unknown };
}
