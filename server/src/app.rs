//! The application: [`app`], the router with its middleware, over the handlers' shared
//! [`AppState`].
//!
//! Everything under `/api/v1` but `GET /api/v1/health` needs `Authorization: Bearer <token>`
//! (or `?token=<token>`, for the browser's WebSocket, which cannot set headers). Middleware,
//! outermost first: tracing, a 1 MiB body limit, a 30 s timeout, and CORS that allows no other
//! origin (the UI is served from the same origin). Every command (any method but GET) under
//! `/api/v1` goes into the audit log with the client's address and the response status.
//!
//! The built web UI (`web/dist`) is served at `/` when it exists, with `index.html` for every
//! path that is not a file (client-side routes); without it `/` is a small placeholder page.

use std::net::SocketAddr;
use std::time::Duration;

use axum::Router;
use axum::extract::{ConnectInfo, OriginalUri, Request, State};
use axum::http::{HeaderValue, Method, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::{get, post};
use tower::ServiceBuilder;
use tower_http::cors::CorsLayer;
use tower_http::limit::RequestBodyLimitLayer;
use tower_http::services::{ServeDir, ServeFile};
use tower_http::timeout::TimeoutLayer;
use tower_http::trace::TraceLayer;

use crate::api::{self, ApiError};
use crate::state::AppState;

/// Largest request body (bytes).
pub const BODY_LIMIT: usize = 1 << 20;

/// Longest a REST request may take (s) before it is answered 408.
pub const REQUEST_TIMEOUT_S: u64 = 30;

/// The router with all routes, middleware and the state.
pub fn app(state: AppState) -> Router {
    let protected = Router::new()
        .route("/robot", get(api::robot))
        .route("/robot/model", get(api::robot_model))
        .route("/task", get(api::task))
        .route("/task/{action}", post(api::task_action))
        .route("/diagnostics", get(api::diagnostics))
        .route("/estop", post(api::estop))
        .route("/estop/release", post(api::estop_release))
        .route("/primitives/{kind}", post(api::primitive))
        .route("/plan", get(api::get_plan).put(api::put_plan))
        .route("/plan/validate", post(api::validate_plan))
        .route("/plan/go", post(api::go))
        .route("/plan/optimize", post(api::optimize_plan))
        .route("/models", get(api::models))
        .route("/models/reload", post(api::reload_models))
        .route("/runs", get(api::runs))
        .route("/runs/{id}", get(api::run))
        .route("/recordings", get(api::recordings))
        .route("/recordings/{id}", get(api::recording))
        .route("/recordings/{id}/file", get(api::recording_file))
        .route("/recordings/{id}/export", post(api::export_recording))
        .route("/demos/start", post(api::demo_start))
        .route("/demos/stop", post(api::demo_stop))
        .route("/audit", get(api::audit))
        .route("/openapi.json", get(api::openapi))
        .route("/teleop", get(api::teleop::teleop))
        .route("/stream", get(api::stream))
        .route_layer(middleware::from_fn_with_state(state.clone(), require_token));
    let v1 = Router::new()
        .route("/health", get(api::health))
        .merge(protected)
        .fallback(api::not_found)
        .layer(middleware::from_fn_with_state(state.clone(), audit));
    let root = Router::new().nest("/api/v1", v1);
    let root = match &state.web_dir {
        Some(dir) => {
            let index = ServeFile::new(dir.join("index.html"));
            root.fallback_service(ServeDir::new(dir).fallback(index))
        }
        None => root.route("/", get(index)).fallback(api::not_found),
    };
    root.layer(
        ServiceBuilder::new()
            .layer(TraceLayer::new_for_http())
            .layer(middleware::from_fn(error_shape))
            .layer(RequestBodyLimitLayer::new(BODY_LIMIT))
            .layer(TimeoutLayer::with_status_code(
                StatusCode::REQUEST_TIMEOUT,
                Duration::from_secs(REQUEST_TIMEOUT_S),
            ))
            // No origin is allowed: browsers only call the API from the UI's own origin.
            .layer(CorsLayer::new()),
    )
    .with_state(state)
}

/// Gives the body-limit and timeout layers' bare 413 and 408 answers (plain text or empty) the
/// API's error shape `{"error":{code,message,details}}`, as every other error has.
async fn error_shape(req: Request, next: Next) -> Response {
    let res = next.run(req).await;
    let json = res
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/json"));
    match res.status() {
        StatusCode::PAYLOAD_TOO_LARGE if !json => ApiError::PayloadTooLarge {
            limit_bytes: BODY_LIMIT,
        }
        .into_response(),
        StatusCode::REQUEST_TIMEOUT if !json => ApiError::Timeout {
            seconds: REQUEST_TIMEOUT_S,
        }
        .into_response(),
        _ => res,
    }
}

/// A placeholder page until the web UI lands: links to the API.
async fn index() -> impl IntoResponse {
    (
        [(header::CACHE_CONTROL, HeaderValue::from_static("no-store"))],
        Html(
            "<!doctype html><title>suture</title><h1>suture</h1>\
             <p>The server is running. API: <code>/api/v1</code> \
             (bearer token from the URL's <code>token</code> parameter).</p>",
        ),
    )
}

/// Equal-time comparison of two byte strings.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Whether `req` carries the API token (for middleware outside [`app`], such as the CRTK
/// backend's state commands).
#[cfg_attr(not(feature = "ros2"), allow(dead_code))]
pub(crate) fn authorized(st: &AppState, req: &Request) -> bool {
    presented_token(req).is_some_and(|t| same(t.as_bytes(), st.token.as_bytes()))
}

fn presented_token(req: &Request) -> Option<&str> {
    if let Some(v) = req.headers().get(header::AUTHORIZATION)
        && let Ok(v) = v.to_str()
        && let Some(t) = v.strip_prefix("Bearer ")
    {
        return Some(t.trim());
    }
    req.uri()
        .query()?
        .split('&')
        .find_map(|kv| kv.strip_prefix("token="))
}

/// Writes every command (method other than GET/HEAD/OPTIONS) to the audit log, off the async
/// threads, after the response is known.
async fn audit(State(st): State<AppState>, req: Request, next: Next) -> Response {
    let method = req.method().clone();
    if matches!(method, Method::GET | Method::HEAD | Method::OPTIONS) {
        return next.run(req).await;
    }
    let client = req
        .extensions()
        .get::<ConnectInfo<SocketAddr>>()
        .map_or_else(|| "unknown".to_owned(), |c| c.0.to_string());
    let path = req
        .extensions()
        .get::<OriginalUri>()
        .map_or_else(|| req.uri().path().to_owned(), |u| u.path().to_owned());
    let command = format!("{method} {path}");
    let resp = next.run(req).await;
    let status = resp.status().as_u16();
    let store = st.store.clone();
    tokio::task::spawn_blocking(move || {
        if let Err(e) = store.audit(&client, &command, status) {
            tracing::error!(error = %e, "writing the audit log");
        }
    });
    resp
}

async fn require_token(
    State(st): State<AppState>,
    req: Request,
    next: Next,
) -> Result<Response, ApiError> {
    match presented_token(&req) {
        Some(t) if same(t.as_bytes(), st.token.as_bytes()) => Ok(next.run(req).await),
        _ => Err(ApiError::Unauthorized),
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use futures_util::StreamExt;
    use serde_json::Value;
    use suture_planner::Plan;
    use tokio_tungstenite::tungstenite::{self, Message as WsMessage};

    use super::*;
    use crate::cli::serve::{CellOptions, Running, start_cell};

    async fn serve(speed: f64, dir: &std::path::Path) -> (String, Running) {
        let running = start_cell(CellOptions {
            plan: Plan::default_plan(),
            sim_speed: speed,
            token: "t0k".to_owned(),
            data_dir: dir.to_owned(),
            models: dir.join("models"),
            web_dir: None,
            rt_priority: 0,
            blend_k: crate::learned::BLEND_K,
            lfd: crate::learned::LfdMode::Blend,
        })
        .unwrap();
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap().to_string();
        let router = app(running.state.clone());
        tokio::spawn(async move { axum::serve(listener, router).await });
        (addr, running)
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn the_stream_needs_the_token_and_sends_telemetry_and_events() {
        let dir = tempfile::tempdir().unwrap();
        let (addr, running) = serve(20.0, dir.path()).await;
        let err = tokio_tungstenite::connect_async(format!("ws://{addr}/api/v1/stream"))
            .await
            .unwrap_err();
        match err {
            tungstenite::Error::Http(r) => assert_eq!(r.status(), 401),
            other => panic!("{other}"),
        }
        let (mut ws, _) =
            tokio_tungstenite::connect_async(format!("ws://{addr}/api/v1/stream?token=t0k"))
                .await
                .unwrap();
        let text = |m: WsMessage| -> Value {
            match m {
                WsMessage::Text(t) => serde_json::from_str(t.as_str()).unwrap(),
                other => panic!("{other:?}"),
            }
        };
        let hello = text(ws.next().await.unwrap().unwrap());
        assert_eq!(hello["type"], "hello");
        assert_eq!(hello["task"]["meta_state"], "enabled");
        // Trigger events: homing.
        let r = reqwest::Client::new()
            .post(format!("http://{addr}/api/v1/task/home"))
            .bearer_auth("t0k")
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200);
        let start = std::time::Instant::now();
        let (mut frames, mut events, mut last_seq) = (0, Vec::new(), 0u64);
        let mut last = serde_json::Value::Null;
        while start.elapsed() < Duration::from_secs(1) {
            let m = text(ws.next().await.unwrap().unwrap());
            match m["type"].as_str().unwrap() {
                "telemetry" => {
                    let seq = m["seq"].as_u64().unwrap();
                    assert!(seq >= last_seq);
                    last_seq = seq;
                    assert_eq!(m["arms"]["primary"]["q"].as_array().unwrap().len(), 10);
                    frames += 1;
                    last = m;
                }
                "event" => events.push(m["event"].clone()),
                other => panic!("unexpected {other}"),
            }
        }
        assert!(frames >= 50, "{frames} telemetry frames in 1 s");
        // The world and the per-arm cues (computed at stream rate by the bridge).
        let w = &last["world"];
        assert_eq!(
            w["needle"]["quaternion_xyzw"].as_array().unwrap().len(),
            4,
            "{w}"
        );
        assert!(w["holder"].is_null(), "{w}");
        assert_eq!(w["tip_in_tissue"], false);
        assert_eq!(w["thread"].as_array().unwrap().len(), 24);
        for arm in ["primary", "secondary"] {
            let a = &last["arms"][arm];
            assert!(a["mu"].as_f64().unwrap() > 0.0, "{a}");
            assert!(a["H"].as_f64().unwrap() >= 0.0, "{a}");
            assert_eq!(a["force_cue_base"].as_array().unwrap().len(), 3, "{a}");
        }
        assert!(
            events
                .iter()
                .any(|e| e["kind"] == "transition" && e["transition"]["event"]["event"] == "home"),
            "{events:?}"
        );
        drop(ws);
        tokio::task::spawn_blocking(move || running.shutdown())
            .await
            .unwrap();
    }

    #[test]
    fn tokens_compare_by_content_and_length() {
        assert!(same(b"abc", b"abc"));
        assert!(!same(b"abc", b"abd"));
        assert!(!same(b"abc", b"abcd"));
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_body_over_the_limit_is_a_413_in_the_error_shape() {
        let dir = tempfile::tempdir().unwrap();
        let (addr, _running) = serve(20.0, dir.path()).await;
        let check = |status: u16, body: &str| {
            assert_eq!(status, 413, "{body}");
            let v: Value = serde_json::from_str(body).unwrap();
            assert_eq!(v["error"]["code"], "payload_too_large", "{v}");
            assert_eq!(v["error"]["details"]["limit_bytes"], BODY_LIMIT, "{v}");
            assert!(
                v["error"]["message"].as_str().unwrap().contains("1048576"),
                "{v}"
            );
        };
        // Declared too large (Content-Length): refused before the handler, so before the body
        // is read. Only the head is sent: a client still writing the body when the server
        // answers and closes gets a broken pipe (reqwest did, now and then).
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let mut tcp = tokio::net::TcpStream::connect(&addr).await.unwrap();
        let head = format!(
            "POST /api/v1/plan/validate HTTP/1.1\r\nHost: {addr}\r\nAuthorization: Bearer t0k\r\n\
             Content-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
            BODY_LIMIT + 1
        );
        tcp.write_all(head.as_bytes()).await.unwrap();
        let mut raw = Vec::new();
        tokio::time::timeout(Duration::from_secs(30), tcp.read_to_end(&mut raw))
            .await
            .unwrap()
            .unwrap();
        let raw = String::from_utf8_lossy(&raw);
        let (head, body) = raw.split_once("\r\n\r\n").unwrap();
        let status: u16 = head.split_whitespace().nth(1).unwrap().parse().unwrap();
        check(status, body);
        // Streamed too large (chunked, no length): the handler's body read hits the limit.
        let mut tcp = tokio::net::TcpStream::connect(&addr).await.unwrap();
        let head = format!(
            "POST /api/v1/plan/validate HTTP/1.1\r\nHost: {addr}\r\nAuthorization: Bearer t0k\r\n\
             Content-Type: application/json\r\nTransfer-Encoding: chunked\r\nConnection: close\r\n\r\n"
        );
        tcp.write_all(head.as_bytes()).await.unwrap();
        let chunk = vec![b' '; BODY_LIMIT + 1];
        // The server may answer 413 and close before the body is all sent: writes after that
        // fail, and what was read back is checked below.
        let _ = tcp
            .write_all(format!("{:x}\r\n", chunk.len()).as_bytes())
            .await;
        let _ = tcp.write_all(&chunk).await;
        let _ = tcp.write_all(b"\r\n0\r\n\r\n").await;
        let mut raw = Vec::new();
        let _ = tcp.read_to_end(&mut raw).await;
        let raw = String::from_utf8_lossy(&raw);
        let (head, body) = raw.split_once("\r\n\r\n").unwrap();
        let status: u16 = head.split_whitespace().nth(1).unwrap().parse().unwrap();
        check(status, body);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn the_web_ui_is_served_with_the_index_fallback_and_the_api_keeps_json_404s() {
        use tower::ServiceExt;
        let dir = tempfile::tempdir().unwrap();
        let web = dir.path().join("dist");
        std::fs::create_dir_all(web.join("assets")).unwrap();
        std::fs::write(web.join("index.html"), "<!doctype html><p>ui</p>").unwrap();
        std::fs::write(web.join("assets/app.js"), "console.log(1)").unwrap();
        let running = start_cell(CellOptions {
            plan: Plan::default_plan(),
            sim_speed: 1.0,
            token: "t0k".to_owned(),
            data_dir: dir.path().to_owned(),
            models: dir.path().join("models"),
            web_dir: Some(web),
            rt_priority: 0,
            blend_k: crate::learned::BLEND_K,
            lfd: crate::learned::LfdMode::Blend,
        })
        .unwrap();
        let get = |uri: &str| {
            Request::builder()
                .uri(uri)
                .body(axum::body::Body::empty())
                .unwrap()
        };
        let body = |r: Response| async move {
            let b = axum::body::to_bytes(r.into_body(), 1 << 20).await.unwrap();
            String::from_utf8(b.to_vec()).unwrap()
        };
        let router = app(running.state.clone());
        for (uri, want) in [
            ("/", "<p>ui</p>"),
            ("/?token=t0k", "<p>ui</p>"),
            ("/plan/edit", "<p>ui</p>"),
            ("/assets/app.js", "console.log(1)"),
        ] {
            let r = router.clone().oneshot(get(uri)).await.unwrap();
            assert_eq!(r.status(), StatusCode::OK, "{uri}");
            assert!(body(r).await.contains(want), "{uri}");
        }
        let r = router
            .clone()
            .oneshot(get("/api/v1/nope?token=t0k"))
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::NOT_FOUND);
        assert!(body(r).await.contains("not_found"));
        let r = router.oneshot(get("/api/v1/health")).await.unwrap();
        assert_eq!(r.status(), StatusCode::OK);
        tokio::task::spawn_blocking(move || running.shutdown())
            .await
            .unwrap();
    }
}
