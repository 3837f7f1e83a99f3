//! `GET /api/v1/openapi.json`: the OpenAPI 3.1 description of the REST API, derived by
//! `utoipa` from the handlers' `#[utoipa::path]` attributes and the wire types of
//! [`super::dto`] (and the planner's, under its `openapi` feature). Nothing here lists a field:
//! a schema is the type serde writes the body from.
//!
//! On top of the derived document, [`document`] applies the rules every operation shares, in
//! one place: every error status answers the `Error` schema with its standard description,
//! every operation that needs the token may answer 401, every operation that takes a body may
//! answer 413 and takes it optionally (an empty body means "the current one" or the defaults),
//! and `?robot=` lists the built-in robots. `make test-api-schema` runs schemathesis against
//! the live server to keep the document and the handlers in step, and the web's TypeScript
//! types are generated from it (`web/openapi.json`, checked here to be current).

use axum::Json;
use serde_json::{Value, json};
use utoipa::OpenApi;

use super::dto;

/// The derived document: paths from the handlers, schemas from the types they name.
#[derive(OpenApi)]
#[openapi(
    info(
        title = "suture",
        description = "Orchestration server for autonomous robotic suturing. WebSockets (not described here): /api/v1/stream (telemetry and events) and /api/v1/teleop (virtual haptic device); both take ?token=."
    ),
    servers((url = "/api/v1")),
    security(("bearer" = [])),
    paths(
        super::health,
        super::robot,
        super::robot_model::robot_model,
        super::task,
        super::task_action,
        super::diagnostics,
        super::estop,
        super::estop_release,
        super::primitive,
        super::get_plan,
        super::put_plan,
        super::validate_plan,
        super::optimize_plan,
        super::go,
        super::models,
        super::reload_models,
        super::records::runs,
        super::records::run,
        super::records::recordings,
        super::records::recording,
        super::records::recording_file,
        super::records::export_recording,
        super::records::demo_start,
        super::records::demo_stop,
        super::records::audit,
        openapi,
    ),
    components(schemas(
        dto::ErrorBody,
        dto::TaskAction,
        suture_planner::PrimitiveKind,
        dto::StreamMessage,
        dto::TeleopMessage,
        super::teleop::ClientMsg,
    ))
)]
struct ApiDoc;

/// Standard descriptions of the statuses the API answers.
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
        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}
    })
}

/// The document served: the derived one with the shared rules applied.
pub fn document() -> Value {
    let mut doc = serde_json::to_value(ApiDoc::openapi()).unwrap_or(Value::Null);
    doc["info"]["version"] = json!(env!("CARGO_PKG_VERSION"));
    doc["components"]["securitySchemes"] = json!({"bearer": {"type": "http", "scheme": "bearer"}});
    let Some(paths) = doc["paths"].as_object_mut() else {
        return doc;
    };
    for item in paths.values_mut() {
        let Some(ops) = item.as_object_mut() else {
            continue;
        };
        for op in ops.values_mut() {
            apply_rules(op);
        }
    }
    doc
}

fn apply_rules(op: &mut Value) {
    // `security: [{}]` (the `security(())` of an attribute): no token needed.
    let open = op["security"].as_array().is_some_and(|s| {
        s.iter()
            .all(|r| r.as_object().is_some_and(|m| m.is_empty()))
    });
    if open {
        op["security"] = json!([]);
    }
    let has_body = op.get("requestBody").is_some();
    if has_body {
        op["requestBody"]["required"] = json!(false);
    }
    // `get_mut`, not `op["parameters"]`: indexing a missing key mutably inserts a null.
    if let Some(params) = op.get_mut("parameters").and_then(Value::as_array_mut) {
        for p in params {
            if p["name"] == "robot" && p["in"] == "query" {
                p["schema"] = json!({"type": "string", "enum": suture_kinematics::BUILTIN_ROBOTS});
            }
        }
    }
    let Some(responses) = op.get_mut("responses").and_then(Value::as_object_mut) else {
        return;
    };
    for (code, r) in responses.iter_mut() {
        if code.starts_with('4') || code.starts_with('5') {
            *r = error_response(code);
        } else if r["description"].as_str().is_none_or(str::is_empty) {
            r["description"] = json!(status_text(code));
        }
    }
    if !open {
        responses.insert("401".to_owned(), error_response("401"));
    }
    if has_body {
        responses.insert("413".to_owned(), error_response("413"));
    }
}

/// This document.
#[utoipa::path(
    get,
    path = "/openapi.json",
    responses((status = 200, description = "OK", body = Object))
)]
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
        assert!(d["paths"]["/health"]["get"]["responses"]["401"].is_null());
        assert!(d["paths"]["/plan/go"]["post"]["responses"]["401"].is_object());
        assert!(d["paths"]["/plan"]["put"]["responses"]["413"].is_object());
        assert_eq!(d["paths"]["/plan"]["put"]["requestBody"]["required"], false);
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

    /// Every `$ref` resolves, and every JSON success body is a closed object (serde's
    /// `deny_unknown_fields` on the wire type: a field added to the handler's answer without
    /// its type is a schemathesis failure, not silent drift).
    #[test]
    fn every_reference_resolves_and_success_bodies_are_closed_objects() {
        let d = document();
        let schemas = d["components"]["schemas"].as_object().unwrap();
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
        let mut refs = Vec::new();
        collect(&d, &mut refs);
        assert!(refs.len() > 40, "{}", refs.len());
        for r in &refs {
            let name = r.strip_prefix("#/components/schemas/").unwrap();
            assert!(schemas.contains_key(name), "{r} does not resolve");
        }
        let mut checked = 0;
        for (path, item) in d["paths"].as_object().unwrap() {
            for (method, op) in item.as_object().unwrap() {
                for (code, r) in op["responses"].as_object().unwrap() {
                    let Some(name) = r["content"]["application/json"]["schema"]["$ref"]
                        .as_str()
                        .and_then(|r| r.strip_prefix("#/components/schemas/"))
                    else {
                        continue;
                    };
                    if !code.starts_with('2') || name == "Plan" || name == "Report" {
                        continue; // the planner's types are open (plan files grow fields)
                    }
                    let s = &schemas[name];
                    let closed = s["additionalProperties"] == false
                        || s["allOf"].is_array()
                        || s["oneOf"].is_array();
                    assert!(closed, "{method} {path} {code}: {name} is not closed: {s}");
                    checked += 1;
                }
            }
        }
        assert!(checked >= 20, "{checked}");
    }

    /// The web's TypeScript types are generated from `web/openapi.json`
    /// (`npm run gen:api`): that copy must be this document. Regenerate it with
    /// `make openapi` when it is not.
    #[test]
    fn the_webs_copy_of_the_document_is_current() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../web/openapi.json");
        let Ok(text) = std::fs::read_to_string(path) else {
            panic!("{path} is missing: run `make openapi`");
        };
        let copy: Value = serde_json::from_str(&text).unwrap();
        assert!(
            copy == document(),
            "web/openapi.json is not the server's document: run `make openapi` (then `cd web && npm run gen:api`)"
        );
    }
}
