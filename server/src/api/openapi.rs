//! `GET /api/v1/openapi.json`: the OpenAPI 3.0 description of the REST API, written by hand
//! from one table (path, method, summary, request body, success status and schema) so it stays
//! next to the router. Every success response names its schema in `components.schemas`, with
//! the properties the handler really returns (`make test-api-schema` runs schemathesis against
//! the live server to keep the two in step); every error response uses the shared `Error`
//! schema.

use axum::Json;
use serde_json::{Map, Value, json};

use super::records::{MAX_EXPORT_LENGTH, MAX_EXPORT_RATE_HZ};

/// One operation of the table.
struct Op {
    path: &'static str,
    method: &'static str,
    summary: &'static str,
    /// Request body schema name in `components.schemas`, if it takes one.
    body: Option<&'static str>,
    /// Success status.
    ok: &'static str,
    /// Success schema name in `components.schemas` (JSON responses).
    schema: &'static str,
    /// Integer query parameters (name, minimum).
    query: &'static [(&'static str, i64)],
    /// String query parameters (name, allowed values).
    enum_query: &'static [(&'static str, &'static [&'static str])],
    /// Extra error statuses.
    errors: &'static [&'static str],
    /// Path parameters.
    params: &'static [&'static str],
    /// Needs the token.
    auth: bool,
    /// Success content type (`application/json` unless stated).
    content: &'static str,
}

const JSON: &str = "application/json";

#[expect(clippy::too_many_arguments, reason = "one positional row of the table")]
const fn op(
    path: &'static str,
    method: &'static str,
    summary: &'static str,
    body: Option<&'static str>,
    ok: &'static str,
    schema: &'static str,
    errors: &'static [&'static str],
    params: &'static [&'static str],
) -> Op {
    Op {
        path,
        method,
        summary,
        body,
        ok,
        schema,
        query: &[],
        enum_query: &[],
        errors,
        params,
        auth: true,
        content: JSON,
    }
}

const MOTION: &[&str] = &["400", "409", "503"];

fn table() -> Vec<Op> {
    vec![
        Op {
            auth: false,
            ..op(
                "/health",
                "get",
                "Liveness (no token)",
                None,
                "200",
                "Health",
                &[],
                &[],
            )
        },
        op(
            "/robot",
            "get",
            "Both arms: q, dq, tau, tip pose, jaw, mu, H, force cue, IK mode; the simulated world (needle pose and holder, tissue entry/exit, thread, imaged tip)",
            None,
            "200",
            "Robot",
            &[],
            &[],
        ),
        Op {
            enum_query: &[("robot", &suture_kinematics::BUILTIN_ROBOTS)],
            ..op(
                "/robot/model",
                "get",
                "The cell's robot model: one URDF for both arms (prefixed links under world, the plan's base poses), the frames of /tf; ?robot= picks another built-in",
                None,
                "200",
                "RobotModel",
                &["400"],
                &[],
            )
        },
        op(
            "/task",
            "get",
            "Task phase, meta-state, stitch, needle holder, allowed events, per-stitch world measurements (entry/exit errors, imaging, knot)",
            None,
            "200",
            "TaskView",
            &[],
            &[],
        ),
        op(
            "/task/{action}",
            "post",
            "home | pause | resume | abort | reset | enable | disable",
            None,
            "200",
            "TaskCommand",
            &["404", "409", "503"],
            &["action"],
        ),
        op(
            "/diagnostics",
            "get",
            "Control-loop deadline statistics",
            None,
            "200",
            "Diagnostics",
            &[],
            &[],
        ),
        op(
            "/estop",
            "post",
            "Emergency stop (honoured within one control tick)",
            None,
            "200",
            "TaskCommand",
            &["409"],
            &[],
        ),
        op(
            "/estop/release",
            "post",
            "Unlatch the e-stop (a reset follows)",
            None,
            "200",
            "TaskCommand",
            &["409"],
            &[],
        ),
        op(
            "/primitives/{kind}",
            "post",
            "Run one primitive: approach | grasp | insert | localize_tip | pull_out | handover | knot",
            Some("PrimitiveRequest"),
            "202",
            "PrimitiveAccepted",
            &["400", "404", "409", "503"],
            &["kind"],
        ),
        op(
            "/plan",
            "get",
            "The current suture plan",
            None,
            "200",
            "Plan",
            &[],
            &[],
        ),
        op(
            "/plan",
            "put",
            "Validate and load a plan (422 with per-stitch diagnostics)",
            Some("Plan"),
            "200",
            "PlanLoaded",
            &["400", "409", "422"],
            &[],
        ),
        op(
            "/plan/validate",
            "post",
            "Validate a plan (empty body: the current one)",
            Some("Plan"),
            "200",
            "Report",
            &["400"],
            &[],
        ),
        op(
            "/plan/optimize",
            "post",
            "Optimise a plan for lower haptic cost (not loaded)",
            Some("Plan"),
            "200",
            "Optimized",
            &["400", "422"],
            &[],
        ),
        op(
            "/plan/go",
            "post",
            "Run every remaining stitch of the plan",
            None,
            "202",
            "GoAccepted",
            MOTION,
            &[],
        ),
        op(
            "/models",
            "get",
            "Model folders models/<primitive>/<arm>/ and their state",
            None,
            "200",
            "Models",
            &[],
            &[],
        ),
        op(
            "/models/reload",
            "post",
            "Rescan the model folder",
            None,
            "200",
            "ModelsReloaded",
            &[],
            &[],
        ),
        op(
            "/runs",
            "get",
            "Every run, newest first",
            None,
            "200",
            "Runs",
            &[],
            &[],
        ),
        op(
            "/runs/{id}",
            "get",
            "One run with its plan",
            None,
            "200",
            "RunDetail",
            &["404"],
            &["id"],
        ),
        op(
            "/recordings",
            "get",
            "Every recording (MCAP), newest first",
            None,
            "200",
            "Recordings",
            &[],
            &[],
        ),
        op(
            "/recordings/{id}",
            "get",
            "One recording with its topics and segments",
            None,
            "200",
            "RecordingDetail",
            &["404"],
            &["id"],
        ),
        Op {
            content: "application/octet-stream",
            ..op(
                "/recordings/{id}/file",
                "get",
                "The MCAP file",
                None,
                "200",
                "",
                &["404", "409"],
                &["id"],
            )
        },
        op(
            "/recordings/{id}/export",
            "post",
            "Export training data (parquet | npz | csv | lerobot)",
            Some("ExportRequest"),
            "200",
            "Exported",
            &["400", "404", "409", "422"],
            &["id"],
        ),
        op(
            "/demos/start",
            "post",
            "Start recording a teleoperated demonstration",
            Some("DemoRequest"),
            "201",
            "DemoRecording",
            &["400", "409"],
            &[],
        ),
        op(
            "/demos/stop",
            "post",
            "Stop the demonstration's recording",
            None,
            "200",
            "DemoRecording",
            &["409"],
            &[],
        ),
        Op {
            query: &[("limit", 0)],
            ..op(
                "/audit",
                "get",
                "Audit log of commands, newest first (?limit=N, default 100, at most 10000)",
                None,
                "200",
                "Audit",
                &["400"],
                &[],
            )
        },
        op(
            "/openapi.json",
            "get",
            "This document",
            None,
            "200",
            "OpenApi",
            &[],
            &[],
        ),
    ]
}

fn status_text(code: &str) -> &'static str {
    match code {
        "200" => "OK",
        "201" => "Created",
        "202" => "Accepted",
        "400" => "Malformed request",
        "401" => "No valid bearer token",
        "404" => "Not found",
        "409" => "Not allowed in the current state (names the expected phase)",
        "422" => "Invalid (with diagnostics)",
        "503" => "The robot is in fault",
        "408" => "The request took longer than 30 s",
        "413" => "The request body is larger than 1 MiB",
        _ => "Response",
    }
}

fn error_response(code: &str) -> Value {
    json!({
        "description": status_text(code),
        "content": {JSON: {"schema": {"$ref": "#/components/schemas/Error"}}}
    })
}

/// The schema of a path parameter.
fn param_schema(name: &str) -> Value {
    match name {
        "id" => json!({"type": "integer", "format": "int64"}),
        "action" => json!({"type": "string", "enum": TASK_ACTIONS}),
        "kind" => json!({"type": "string", "enum": PRIMITIVES}),
        _ => json!({"type": "string"}),
    }
}

const TASK_ACTIONS: &[&str] = &[
    "home", "pause", "resume", "abort", "reset", "enable", "disable",
];
const PRIMITIVES: &[&str] = &[
    "approach",
    "grasp",
    "insert",
    "localize_tip",
    "pull_out",
    "handover",
    "knot",
];

fn document() -> Value {
    let mut paths = Map::new();
    for o in table() {
        let mut responses = Map::new();
        let schema = if o.content == JSON {
            json!({"$ref": format!("#/components/schemas/{}", o.schema)})
        } else {
            json!({"type": "string", "format": "binary"})
        };
        responses.insert(
            o.ok.to_owned(),
            json!({"description": status_text(o.ok), "content": {o.content: {"schema": schema}}}),
        );
        for e in o.errors {
            responses.insert((*e).to_owned(), error_response(e));
        }
        if o.auth {
            responses.insert("401".to_owned(), error_response("401"));
        }
        if o.body.is_some() {
            responses.insert("413".to_owned(), error_response("413"));
        }
        let mut operation = json!({
            "summary": o.summary,
            "operationId": format!("{}{}", o.method, o.path.replace(['/', '{', '}', '.'], "_")),
            "responses": responses,
        });
        if !o.auth {
            operation["security"] = json!([]);
        }
        let mut parameters: Vec<Value> = o
            .params
            .iter()
            .map(|p| json!({"name": p, "in": "path", "required": true, "schema": param_schema(p)}))
            .collect();
        parameters.extend(o.query.iter().map(|(name, min)| {
            json!({"name": name, "in": "query", "required": false,
                   "schema": {"type": "integer", "minimum": min}})
        }));
        parameters.extend(o.enum_query.iter().map(|(name, values)| {
            json!({"name": name, "in": "query", "required": false,
                   "schema": {"type": "string", "enum": values}})
        }));
        if !parameters.is_empty() {
            operation["parameters"] = Value::Array(parameters);
        }
        if let Some(b) = o.body {
            operation["requestBody"] = json!({
                "required": false,
                "content": {JSON: {"schema": {"$ref": format!("#/components/schemas/{b}")}}}
            });
        }
        let entry = paths
            .entry(o.path.to_owned())
            .or_insert_with(|| Value::Object(Map::new()));
        entry[o.method] = operation;
    }
    json!({
        "openapi": "3.0.3",
        "info": {
            "title": "suture",
            "version": env!("CARGO_PKG_VERSION"),
            "description": "Orchestration server for autonomous robotic suturing. WebSockets (not described here): /api/v1/stream (telemetry and events) and /api/v1/teleop (virtual haptic device); both take ?token=.",
        },
        "servers": [{"url": "/api/v1"}],
        "security": [{"bearer": []}],
        "paths": paths,
        "components": {
            "securitySchemes": {"bearer": {"type": "http", "scheme": "bearer"}},
            "schemas": schemas(),
        }
    })
}

/// A closed object: every property listed is present (`required`), no others.
fn obj(props: Value) -> Value {
    let required: Vec<Value> = props
        .as_object()
        .map(|m| m.keys().map(|k| Value::String(k.clone())).collect())
        .unwrap_or_default();
    json!({"type": "object", "required": required, "properties": props, "additionalProperties": false})
}

fn r(name: &str) -> Value {
    json!({"$ref": format!("#/components/schemas/{name}")})
}

fn nullable(mut schema: Value) -> Value {
    if schema.get("$ref").is_some() {
        return json!({"nullable": true, "allOf": [schema]});
    }
    schema["nullable"] = json!(true);
    schema
}

fn array(items: Value) -> Value {
    json!({"type": "array", "items": items})
}

fn numbers(n: Option<usize>) -> Value {
    match n {
        Some(n) => {
            json!({"type": "array", "items": {"type": "number"}, "minItems": n, "maxItems": n})
        }
        None => array(json!({"type": "number"})),
    }
}

fn enumeration(values: &[&str]) -> Value {
    json!({"type": "string", "enum": values})
}

const PHASES: &[&str] = &[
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
const META: &[&str] = &["disabled", "enabled", "paused", "fault"];

/// `components.schemas`: the shapes the handlers return, property by property.
fn schemas() -> Value {
    let int = json!({"type": "integer"});
    let num = json!({"type": "number"});
    let string = json!({"type": "string"});
    let boolean = json!({"type": "boolean"});
    let opt_int = nullable(int.clone());
    let opt_num = nullable(num.clone());
    let opt_string = nullable(string.clone());
    // Tagged enums of the planner: the tag is always there, the variant's fields are optional.
    let tagged = |tag: &str| {
        json!({"type": "object", "required": [tag], "properties": {
            tag: {"type": "string"},
            "kind": {"type": "string", "enum": PRIMITIVES},
            "stitch": {"type": "integer", "minimum": 0},
        }})
    };
    let pose = obj(json!({"position_m": numbers(Some(3)), "quaternion_xyzw": numbers(Some(4))}));
    let placement = obj(json!({"position_m": numbers(Some(3)), "rpy_rad": numbers(Some(3))}));
    let grasp = obj(json!({"angle_rad": num, "tilt_rad": num}));
    let point = numbers(Some(2));
    let run = obj(json!({
        "id": int, "started_ms": int, "finished_ms": opt_int, "outcome": opt_string,
        "total_stitches": int, "completed_stitches": opt_int, "recording_id": opt_int,
        "error": opt_string,
    }));
    let mut run_detail = run.clone();
    run_detail["properties"]["plan"] = nullable(r("Plan"));
    if let Some(a) = run_detail["required"].as_array_mut() {
        a.push(json!("plan"));
    }
    let recording = obj(json!({
        "id": int, "kind": enumeration(&["run", "demo"]), "name": string, "file": string,
        "started_ms": int, "finished_ms": opt_int, "status": string, "run_id": opt_int,
        "bytes": int, "frames": int, "segments": int,
    }));
    let mut recording_detail = recording.clone();
    for (k, v) in [
        ("duration_s", num.clone()),
        (
            "segments_detail",
            array(obj(json!({
                "primitive": string, "arm": string, "stitch": int, "start_s": num, "end_s": num,
            }))),
        ),
        (
            "topics",
            array(json!({
                "type": "object",
                "required": ["topic", "type", "encoding", "count", "rate_hz", "skipped"],
                "additionalProperties": false,
                "properties": {
                    "topic": string, "type": string, "encoding": string, "count": int,
                    "rate_hz": opt_num, "skipped": int, "skip_reason": string,
                },
            })),
        ),
        ("inspect_error", string.clone()),
    ] {
        recording_detail["properties"][k] = v;
    }
    let model = obj(json!({
        "primitive": string, "arm": string, "dir": string, "backend": opt_string,
        "available": boolean, "error": opt_string,
        "manifest": nullable(json!({"type": "object", "required": ["dof", "duration_s", "condition", "output", "provenance"], "properties": {
            "dof": int, "duration_s": num,
            "condition": array(obj(json!({"name": string, "unit": string}))),
        }})),
    }));
    let models = obj(json!({"root": string, "models": array(r("Model"))}));
    let mut models_reloaded = models.clone();
    models_reloaded["properties"]["reload"] = obj(json!({
        "loaded": array(array(string.clone())),
        "failed": array(array(string.clone())),
        "removed": array(array(string.clone())),
    }));
    if let Some(a) = models_reloaded["required"].as_array_mut() {
        a.push(json!("reload"));
    }
    let arm = obj(json!({
        "q": numbers(None), "dq": numbers(None), "tau": numbers(None),
        "tip": r("Pose"), "flange": r("Pose"), "jaw": num, "tool_motors": numbers(None),
        "wrench_estimated": numbers(Some(6)), "wrench_sensor": numbers(Some(6)),
        "mu": num, "H": num,
        "ik_mode": enumeration(&["conventional", "manipulability-max", "adaptive"]),
        "force_cue_base": nullable(numbers(Some(3))),
    }));
    let snapshot = obj(json!({
        "period_nominal_us": num, "period_mean_us": num,
        "jitter_p50_us": num, "jitter_p99_us": num, "jitter_max_us": num,
        "exec_p50_us": num, "exec_p99_us": num, "exec_max_us": num,
        "overruns": int, "ticks": int, "sim_steps": int, "sim_speed": num,
        "telemetry_dropped": int, "events_dropped": int, "commands_received": int,
        "refused_targets": int, "realtime_priority": int,
        "estop_requested_tick": opt_int, "estop_braked_tick": opt_int,
        "estop_latency_ticks": opt_int,
    }));
    let entries: Vec<(&str, Value)> = vec![
        (
            "Error",
            json!({
                "type": "object",
                "required": ["error"],
                "additionalProperties": false,
                "properties": {"error": {
                    "type": "object",
                    "required": ["code", "message", "details"],
                    "additionalProperties": false,
                    "properties": {
                        "code": enumeration(&["bad_request", "unauthorized", "not_found", "conflict", "invalid", "fault", "timeout", "payload_too_large", "internal"]),
                        "message": {"type": "string"},
                        "details": {"nullable": true}
                    }
                }}
            }),
        ),
        (
            "PrimitiveRequest",
            json!({
                "type": "object",
                "properties": {"stitch": {"type": "integer", "minimum": 0}},
                "additionalProperties": false
            }),
        ),
        (
            "ExportRequest",
            json!({
                "type": "object",
                "additionalProperties": false,
                "properties": {
                    "format": {"type": "string", "enum": ["parquet", "npz", "csv", "lerobot"]},
                    "rate_hz": {"type": "number", "exclusiveMinimum": true, "minimum": 0, "maximum": MAX_EXPORT_RATE_HZ},
                    "length": {"type": "integer", "minimum": 2, "maximum": MAX_EXPORT_LENGTH},
                    "primitive": {"type": "string"},
                    "arm": {"type": "string"},
                    "stitch": {"type": "integer"}
                }
            }),
        ),
        (
            "DemoRequest",
            json!({
                "type": "object",
                "additionalProperties": false,
                "properties": {"name": {"type": "string"}}
            }),
        ),
        (
            "Plan",
            json!({
                "description": "The suture plan JSON of suture-planner (GET /plan for an example).",
                "type": "object",
                "required": ["version", "cell", "tissue", "calibration", "incision", "needle", "assignment", "grid_cm", "bite_cm", "insert_on_left", "stitches"],
                "properties": {
                    "version": {"type": "integer", "minimum": 0},
                    "cell": {"type": "object", "required": ["robot", "primary_base", "secondary_base"], "properties": {
                        "robot": string, "primary_base": placement, "secondary_base": placement,
                    }},
                    "tissue": {"type": "object", "required": ["width_cm", "height_cm", "thickness_mm"], "properties": {
                        "width_cm": num, "height_cm": num, "thickness_mm": num,
                    }},
                    "calibration": {"type": "object", "required": ["origin_m", "px_per_cm", "yaw_rad"], "properties": {
                        "origin_m": numbers(Some(3)), "px_per_cm": num, "yaw_rad": num,
                    }},
                    "incision": {"type": "object", "required": ["start_cm", "end_cm"], "properties": {
                        "start_cm": point, "end_cm": point,
                    }},
                    "needle": {"type": "object", "required": ["radius_m", "overshoot_rad", "stand", "primary_grasp", "secondary_grasp"], "properties": {
                        "radius_m": num, "overshoot_rad": num, "stand": placement,
                        "primary_grasp": grasp, "secondary_grasp": grasp,
                    }},
                    "assignment": {"type": "object", "required": ["driver", "receiver"], "properties": {
                        "driver": enumeration(&["primary", "secondary"]),
                        "receiver": enumeration(&["primary", "secondary"]),
                    }},
                    "grid_cm": num,
                    "bite_cm": num,
                    "insert_on_left": boolean,
                    "stitches": array(json!({"type": "object", "required": ["insertion_cm", "exit_cm"], "properties": {
                        "insertion_cm": point, "exit_cm": point,
                    }})),
                }
            }),
        ),
        (
            "Health",
            obj(json!({
                "status": enumeration(&["ok"]), "version": string, "backend": string, "uptime_s": num,
            })),
        ),
        ("Pose", pose),
        ("Arm", arm),
        (
            "Robot",
            obj(json!({
                "backend": string, "robot": string, "joint_names": array(string.clone()),
                "sim_time_s": num, "seq": int, "braked": boolean, "executing": opt_int,
                "progress": num,
                "arms": obj(json!({"primary": r("Arm"), "secondary": r("Arm")})),
                // The simulated world (needle, holder, tissue entry/exit, thread, imaging); null
                // for a backend without one. Its fields are described in server/src/api/stream.rs.
                "world": nullable(json!({"type": "object"})),
                // `world`: the world's success predicates; `joint_settle`: no world (real arms).
                "success_checks": enumeration(&["world", "joint_settle"]),
            })),
        ),
        (
            "RobotModel",
            obj(json!({
                "robot": enumeration(&suture_kinematics::BUILTIN_ROBOTS),
                "format": enumeration(&["urdf"]),
                "root_link": string,
                "urdf": string,
                "arms": {"type": "array", "minItems": 2, "maxItems": 2, "items": obj(json!({
                    "arm": enumeration(&["primary", "secondary"]), "prefix": string,
                    "base_link": string, "tip_link": string, "joint_names": array(string.clone()),
                    "world_from_base": r("Pose"),
                }))},
                // File name -> base64 content; the built-in models have none.
                "meshes": {"type": "object", "additionalProperties": string},
            })),
        ),
        ("Activity", tagged("activity")),
        (
            "TaskView",
            obj(json!({
                "phase": enumeration(PHASES), "meta_state": enumeration(META),
                "stitch": opt_int, "completed_stitches": int, "total_stitches": int,
                "needle_holder": enumeration(&["none", "primary", "secondary"]),
                "allowed": array(string.clone()),
                "expected_primitive": nullable(r("Activity")),
                "running": nullable(r("Activity")),
                "auto": boolean, "homed": boolean, "estop_latched": boolean,
                "run_id": opt_int, "run_outcome": opt_string, "last_error": opt_string,
                "stitch_results": array(json!({"type": "object"})),
            })),
        ),
        (
            "Transition",
            obj(json!({
                "event": tagged("event"), "command": tagged("command"),
                "from_phase": enumeration(PHASES), "from_meta": enumeration(META),
                "to_phase": enumeration(PHASES), "to_meta": enumeration(META),
            })),
        ),
        (
            "TaskCommand",
            obj(json!({"transition": r("Transition"), "task": r("TaskView")})),
        ),
        (
            "PrimitiveAccepted",
            obj(json!({
                "primitive": enumeration(PRIMITIVES), "stitch": int, "transition": r("Transition"),
            })),
        ),
        (
            "GoAccepted",
            obj(json!({"run_id": opt_int, "transition": r("Transition")})),
        ),
        ("ControlLoop", snapshot),
        (
            "Diagnostics",
            obj(json!({
                "control_loop": r("ControlLoop"),
                "recorder": obj(json!({"frames_in": int, "frames_lost": int, "frames_written": int})),
                "telemetry_seq": int, "sim_time_s": num,
                "estop_requested": boolean,
            })),
        ),
        (
            "Diagnostic",
            obj(json!({
                "stitch": opt_int, "field": string, "code": string, "message": string,
                "primitive": nullable(json!({"type": "string", "enum": suture_planner::PrimitiveKind::ALL.map(suture_planner::PrimitiveKind::as_str)})),
            })),
        ),
        (
            "Report",
            obj(json!({"valid": boolean, "diagnostics": array(r("Diagnostic"))})),
        ),
        (
            "PlanLoaded",
            obj(json!({"plan": r("Plan"), "report": r("Report")})),
        ),
        (
            "Optimized",
            obj(json!({
                "plan": r("Plan"),
                "costs": array(obj(json!({
                    "stitch": int, "before": opt_num, "after": opt_num, "shift_cm": num,
                    "turn_rad": num,
                }))),
                "before_total": opt_num, "after_total": opt_num, "improvement": opt_num,
            })),
        ),
        ("Model", model),
        ("Models", models),
        ("ModelsReloaded", models_reloaded),
        ("Run", run),
        ("Runs", obj(json!({"runs": array(r("Run"))}))),
        ("RunDetail", run_detail),
        ("Recording", recording),
        (
            "Recordings",
            obj(json!({"recordings": array(r("Recording"))})),
        ),
        ("RecordingDetail", recording_detail),
        (
            "Exported",
            obj(json!({
                "recording_id": int, "format": string, "out_dir": string,
                "outputs": array(string.clone()),
                "episodes": array(obj(json!({
                    "episode_index": int, "primitive": string, "arm": string,
                    "stitch_index": int, "frames": int, "source_frames": int,
                }))),
                "dropped_aborted": int, "frames": int,
            })),
        ),
        (
            "DemoRecording",
            obj(json!({"recording_id": int, "recording": nullable(r("Recording"))})),
        ),
        (
            "Audit",
            obj(json!({"audit": array(obj(json!({
                "id": int, "at_ms": int, "client": string, "command": string, "status": int,
            })))})),
        ),
        (
            "OpenApi",
            json!({
                "type": "object",
                "required": ["openapi", "info", "paths", "components"],
                "properties": {"openapi": string, "info": {"type": "object"}, "paths": {"type": "object"}},
            }),
        ),
    ];
    Value::Object(
        entries
            .into_iter()
            .map(|(k, v)| (k.to_owned(), v))
            .collect(),
    )
}

/// `GET /api/v1/openapi.json`.
pub async fn openapi() -> Json<Value> {
    Json(document())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_operation_is_described_with_errors_and_auth() {
        let d = document();
        let paths = d["paths"].as_object().unwrap();
        assert!(paths.len() >= 24, "{}", paths.len());
        assert_eq!(
            d["paths"]["/plan"]["put"]["responses"]["422"]["content"]["application/json"]["schema"]
                ["$ref"],
            "#/components/schemas/Error"
        );
        assert_eq!(d["paths"]["/health"]["get"]["security"], json!([]));
        assert!(d["paths"]["/plan/go"]["post"]["responses"]["401"].is_object());
        assert_eq!(
            d["paths"]["/plan/go"]["post"]["responses"]["202"]["description"],
            "Accepted"
        );
    }

    #[test]
    fn every_route_of_the_router_is_described() {
        let d = document();
        let router = include_str!("../app.rs");
        let mut routes = 0;
        for line in router.lines() {
            let Some(rest) = line.trim().strip_prefix(".route(\"") else {
                continue;
            };
            let path = rest.split('"').next().unwrap();
            if matches!(path, "/" | "/teleop" | "/stream") {
                continue; // the page and the WebSockets are not REST operations
            }
            routes += 1;
            assert!(
                d["paths"][path].is_object(),
                "{path} is not in the document"
            );
        }
        assert!(routes >= 24, "{routes}");
    }

    #[test]
    fn every_response_schema_reference_resolves_and_success_bodies_are_closed_objects() {
        let d = document();
        let schemas = d["components"]["schemas"].as_object().unwrap();
        let mut refs = Vec::new();
        fn collect(v: &Value, out: &mut Vec<String>) {
            match v {
                Value::Object(m) => {
                    if let Some(Value::String(r)) = m.get("$ref") {
                        out.push(r.clone());
                    }
                    m.values().for_each(|x| collect(x, out));
                }
                Value::Array(a) => a.iter().for_each(|x| collect(x, out)),
                _ => {}
            }
        }
        collect(&d, &mut refs);
        for r in &refs {
            let name = r.strip_prefix("#/components/schemas/").unwrap();
            assert!(schemas.contains_key(name), "{r} does not resolve");
        }
        for o in table() {
            if o.content != JSON || o.schema == "OpenApi" || o.schema == "Plan" {
                continue;
            }
            let s = &schemas[o.schema];
            assert_eq!(s["additionalProperties"], false, "{}", o.schema);
            assert!(
                !s["required"].as_array().unwrap().is_empty(),
                "{}",
                o.schema
            );
        }
    }
}
