// JSON shapes of the suture server. Those of the REST API come from its OpenAPI document
// (web/openapi.json, `GET /api/v1/openapi.json`) through the generated ./api.gen.ts
// (`npm run gen:api`; `npm run check:api`, part of `npm run build`, fails on a stale copy).
// Edit the server's document, not these aliases. Only what the document does not describe
// (the WebSocket stream, UI-side helpers) is still written by hand below.

import type { components } from "./api.gen";

/** Every component schema of the OpenAPI document, by its name there. */
export type Schemas = components["schemas"];

// ---------------------------------------------------------------------------------------------
// Geometry helpers (UI-side; the document's fixed-length arrays generate the same tuples).

export type Vec2 = [number, number];
export type Vec3 = [number, number, number];

/** A pose as position and quaternion (tips, flanges, robot bases). */
export type PoseXyzw = Schemas["PoseXyzw"];

// ---------------------------------------------------------------------------------------------
// The plan file format, version 1 (planner/src/plan.rs): schema `Plan`.

export type Plan = Schemas["Plan"];

/** A pose as position and roll-pitch-yaw: the plan's base poses and needle stand. */
export type Pose = Schemas["Pose"];

export type Grasp = Schemas["Grasp"];

export type Stitch = Schemas["Stitch"];

/** `origin_m`: world position of the image's top-left corner (m), z the tissue surface height;
 * `yaw_rad`: angle from world x to image x about world z; `px_per_cm`: image scale. */
export type Calibration = Schemas["Calibration"];

export type ArmName = Schemas["ArmName"];
export const ARMS: ArmName[] = ["primary", "secondary"];

/** Which end of a stitch (UI-side, the plan editor's drag handles). */
export type PointKind = "insertion" | "exit";

// ---------------------------------------------------------------------------------------------
// Validation (planner/src/validate.rs).

/** One validation finding; `primitive` is the primitive whose planned motion fails (null for
 * geometry and key-pose findings). */
export type Diagnostic = Schemas["Diagnostic"];

export type Report = Schemas["Report"];

// ---------------------------------------------------------------------------------------------
// The task (planner/src/task.rs).

export type Phase = Schemas["Phase"];

/** The phases in task order (`types.test.ts` checks them against the document's enum). */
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

/** One primitive kind, as the document lists them. */
export type PrimitiveKind = Schemas["PrimitiveKind"];

/** The task's primitives in task order: the one list in TypeScript (`tests/tests/e2e/
 * primitive_lists.rs` checks it against the Rust `suture_planner::PrimitiveKind::ALL`,
 * `types.test.ts` against the document's enum). */
export const PRIMITIVES = ["approach", "grasp", "insert", "localize_tip", "pull_out", "handover", "knot"] as const satisfies readonly PrimitiveKind[];

export type MetaState = Schemas["MetaState"];

/** What runs or is expected next: `{activity: "homing"}` or `{activity: "primitive", kind,
 * stitch}`. */
export type Activity = Schemas["Activity"];

/** `GET /api/v1/task` (the machine's status plus the run). */
export type TaskView = Schemas["TaskView"];

/** One of `TaskView.stitch_results`: what the simulated world measured for a stitch. */
export type StitchResult = Schemas["StitchResult"];

// ---------------------------------------------------------------------------------------------
// The robot.

/** One arm of `GET /api/v1/robot` (schema `Arm`). */
export type RobotArm = Schemas["Arm"];

/** `GET /api/v1/robot`. */
export type RobotView = Schemas["Robot"];

/** `GET /api/v1/robot/model`. */
export type RobotModel = Schemas["RobotModel"];

// ---------------------------------------------------------------------------------------------
// The other REST bodies, by their schema names (the pages that read them parse defensively).

export type Health = Schemas["Health"];
export type Audit = Schemas["Audit"];
/** `GET /api/v1/diagnostics` (not a validation [`Diagnostic`]). */
export type ServerDiagnostics = Schemas["Diagnostics"];
export type ControlLoop = Schemas["ControlLoop"];
export type PlanLoaded = Schemas["PlanLoaded"];
export type Optimized = Schemas["Optimized"];
export type GoAccepted = Schemas["GoAccepted"];
export type Transition = Schemas["Transition"];
export type TaskCommand = Schemas["TaskCommand"];
export type PrimitiveRequest = Schemas["PrimitiveRequest"];
export type PrimitiveAccepted = Schemas["PrimitiveAccepted"];
export type Recording = Schemas["Recording"];
export type RecordingDetail = Schemas["RecordingDetail"];
export type Recordings = Schemas["Recordings"];
export type ExportRequest = Schemas["ExportRequest"];
export type Exported = Schemas["Exported"];
export type DemoRequest = Schemas["DemoRequest"];
export type DemoRecording = Schemas["DemoRecording"];
export type Run = Schemas["Run"];
export type RunDetail = Schemas["RunDetail"];
export type Runs = Schemas["Runs"];
export type Model = Schemas["Model"];
export type Models = Schemas["Models"];
export type ModelsReloaded = Schemas["ModelsReloaded"];

/** Error body of every API error (schema `Error`). */
export type ErrorBody = Schemas["Error"];

// ---------------------------------------------------------------------------------------------
// `WS /api/v1/stream`: the document's `StreamMessage` schemas (not REST, but described there).

/** One arm of a telemetry frame: joints, tip (base frame), wrenches; `mu`, `H` (23) and the
 * linear force cue (24, N, base axes), computed by the server at stream rate (`null` until the
 * first computation); `blend_w`, the blend weight w (33) of the learned motion the arm runs
 * (`null` on the plan). */
export type ArmFrame = Schemas["ArmFrame"] & {
  /** UI-side: link frames a viewer may be handed (not sent by this server). */
  frames?: PoseXyzw[] | Vec3[];
};

/** The simulated world; world frame, metres. Also the `world` of `GET /api/v1/robot`. */
export type WorldFrame = Schemas["World"];

/** A telemetry frame (100 Hz). */
export type Telemetry = Omit<Extract<Schemas["StreamMessage"], { type: "telemetry" }>, "arms"> & {
  arms: Record<ArmName, ArmFrame>;
};

/** Messages of `WS /api/v1/stream` (the document's `StreamMessage`). */
export type StreamMessage =
  | Extract<Schemas["StreamMessage"], { type: "hello" | "lagged" }>
  | Telemetry
  | { type: "event"; event: ServerEvent };

/** An event of the stream (`{type: "event", event}`), tagged by `kind`: exactly one of
 * [`StreamEvent`]. The pages read events they do not know loosely, so this is the open form. */
export interface ServerEvent {
  kind: string;
  [k: string]: unknown;
}

/** The document's events, by `kind`. */
export type StreamEvent = Schemas["StreamEvent"];

// ---------------------------------------------------------------------------------------------
// `WS /api/v1/teleop`: the document's `TeleopMessage` (server to client) and `TeleopCommand`
// (client to server) schemas.

export type TeleopMessage = Schemas["TeleopMessage"];
export type TeleopCommand = Schemas["TeleopCommand"];
