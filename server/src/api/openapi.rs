//! `GET /api/v1/openapi.json`: the OpenAPI 3.0 description of the REST API, written by hand
//! from one table (path, method, summary, request body, success status) so it stays next to
//! the router. Schemas are deliberately permissive objects where a response is large (robot,
//! task, plan); every error response uses the shared `Error` schema.

use axum::Json;
use serde_json::{Map, Value, json};

/// One operation of the table.
struct Op {
    path: &'static str,
    method: &'static str,
    summary: &'static str,
    /// Request body schema name in `components.schemas`, if it takes one.
    body: Option<&'static str>,
    /// Success status.
    ok: &'static str,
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

const fn op(
    path: &'static str,
    method: &'static str,
    summary: &'static str,
    body: Option<&'static str>,
    ok: &'static str,
    errors: &'static [&'static str],
    params: &'static [&'static str],
) -> Op {
    Op {
        path,
        method,
        summary,
        body,
        ok,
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
            &[],
            &[],
        ),
        op(
            "/task",
            "get",
            "Task phase, meta-state, stitch, needle holder, allowed events, per-stitch world measurements (entry/exit errors, imaging, knot)",
            None,
            "200",
            &[],
            &[],
        ),
        op(
            "/task/{action}",
            "post",
            "home | pause | resume | abort | reset | enable | disable",
            None,
            "200",
            &["404", "409", "503"],
            &["action"],
        ),
        op(
            "/diagnostics",
            "get",
            "Control-loop deadline statistics",
            None,
            "200",
            &[],
            &[],
        ),
        op(
            "/estop",
            "post",
            "Emergency stop (honoured within one control tick)",
            None,
            "200",
            &["409"],
            &[],
        ),
        op(
            "/estop/release",
            "post",
            "Unlatch the e-stop (a reset follows)",
            None,
            "200",
            &["409"],
            &[],
        ),
        op(
            "/primitives/{kind}",
            "post",
            "Run one primitive: approach | grasp | insert | localize_tip | pull_out | handover | knot",
            Some("PrimitiveRequest"),
            "202",
            &["400", "404", "409", "503"],
            &["kind"],
        ),
        op(
            "/plan",
            "get",
            "The current suture plan",
            None,
            "200",
            &[],
            &[],
        ),
        op(
            "/plan",
            "put",
            "Validate and load a plan (422 with per-stitch diagnostics)",
            Some("Plan"),
            "200",
            &["400", "409", "422"],
            &[],
        ),
        op(
            "/plan/validate",
            "post",
            "Validate a plan (empty body: the current one)",
            Some("Plan"),
            "200",
            &["400"],
            &[],
        ),
        op(
            "/plan/optimize",
            "post",
            "Optimise a plan for lower haptic cost (not loaded)",
            Some("Plan"),
            "200",
            &["400", "422"],
            &[],
        ),
        op(
            "/plan/go",
            "post",
            "Run every remaining stitch of the plan",
            None,
            "202",
            MOTION,
            &[],
        ),
        op(
            "/models",
            "get",
            "Model folders models/<primitive>/<arm>/ and their state",
            None,
            "200",
            &[],
            &[],
        ),
        op(
            "/models/reload",
            "post",
            "Rescan the model folder",
            None,
            "200",
            &[],
            &[],
        ),
        op(
            "/runs",
            "get",
            "Every run, newest first",
            None,
            "200",
            &[],
            &[],
        ),
        op(
            "/runs/{id}",
            "get",
            "One run with its plan",
            None,
            "200",
            &["404"],
            &["id"],
        ),
        op(
            "/recordings",
            "get",
            "Every recording (MCAP), newest first",
            None,
            "200",
            &[],
            &[],
        ),
        op(
            "/recordings/{id}",
            "get",
            "One recording with its topics and segments",
            None,
            "200",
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
            &["400", "404", "409", "422"],
            &["id"],
        ),
        op(
            "/demos/start",
            "post",
            "Start recording a teleoperated demonstration",
            Some("DemoRequest"),
            "201",
            &["400", "409"],
            &[],
        ),
        op(
            "/demos/stop",
            "post",
            "Stop the demonstration's recording",
            None,
            "200",
            &["409"],
            &[],
        ),
        op(
            "/audit",
            "get",
            "Audit log of commands",
            None,
            "200",
            &[],
            &[],
        ),
        op(
            "/openapi.json",
            "get",
            "This document",
            None,
            "200",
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
        _ => "Response",
    }
}

fn error_response(code: &str) -> Value {
    json!({
        "description": status_text(code),
        "content": {JSON: {"schema": {"$ref": "#/components/schemas/Error"}}}
    })
}

fn document() -> Value {
    let mut paths = Map::new();
    for o in table() {
        let mut responses = Map::new();
        let schema = if o.content == JSON {
            json!({"type": "object"})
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
        let mut operation = json!({
            "summary": o.summary,
            "operationId": format!("{}{}", o.method, o.path.replace(['/', '{', '}', '.'], "_")),
            "responses": responses,
        });
        if !o.auth {
            operation["security"] = json!([]);
        }
        if !o.params.is_empty() {
            operation["parameters"] = o
                .params
                .iter()
                .map(|p| json!({"name": p, "in": "path", "required": true, "schema": {"type": "string"}}))
                .collect();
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
            "schemas": {
                "Error": {
                    "type": "object",
                    "required": ["error"],
                    "properties": {"error": {
                        "type": "object",
                        "required": ["code", "message", "details"],
                        "properties": {
                            "code": {"type": "string"},
                            "message": {"type": "string"},
                            "details": {"nullable": true}
                        }
                    }}
                },
                "PrimitiveRequest": {
                    "type": "object",
                    "properties": {"stitch": {"type": "integer", "minimum": 0}},
                    "additionalProperties": false
                },
                "Plan": {"type": "object", "description": "The suture plan JSON of suture-planner (GET /plan for an example)."},
                "ExportRequest": {
                    "type": "object",
                    "additionalProperties": false,
                    "properties": {
                        "format": {"type": "string", "enum": ["parquet", "npz", "csv", "lerobot"]},
                        "rate_hz": {"type": "number", "exclusiveMinimum": true, "minimum": 0},
                        "length": {"type": "integer", "minimum": 2},
                        "primitive": {"type": "string"},
                        "arm": {"type": "string"},
                        "stitch": {"type": "integer"}
                    }
                },
                "DemoRequest": {
                    "type": "object",
                    "additionalProperties": false,
                    "properties": {"name": {"type": "string"}}
                }
            }
        }
    })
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
}
