//! Runs, recordings, demonstrations, export and the audit log: what the [`crate::store::Store`]
//! indexes and the recorder writes.

use axum::Json;
use axum::body::{Body, Bytes};
use axum::extract::{Path, RawQuery, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use serde_json::{Value, json};
use suture_recordings::export::{ExportOptions, Format, Resample, export};

use super::ApiError;
use crate::state::AppState;
use crate::store::{RecordingRow, Store};

/// Runs a store call on a blocking worker.
async fn db<T: Send + 'static>(
    st: &AppState,
    f: impl FnOnce(&Store) -> crate::store::Result<T> + Send + 'static,
) -> Result<T, ApiError> {
    let store = st.store.clone();
    tokio::task::spawn_blocking(move || f(&store))
        .await
        .map_err(ApiError::internal)?
        .map_err(ApiError::internal)
}

/// Marks a demonstration's recording `failed` after the recorder failed on it. The recorder's
/// error is what the client gets; a failure to write this row is logged here, not returned.
async fn mark_failed(st: &AppState, id: i64) {
    if let Err(e) = db(st, move |s| s.recording_finished(id, "failed", 0, 0, 0)).await {
        tracing::error!(recording = id, error = %e, "marking the demonstration's recording failed");
    }
}

fn parse_id(id: &str, what: &str) -> Result<i64, ApiError> {
    id.parse::<i64>().map_err(|_| ApiError::NotFound {
        message: format!("no {what} {id:?}"),
    })
}

/// `GET /api/v1/runs`: every run, newest first.
pub async fn runs(State(st): State<AppState>) -> Result<Json<Value>, ApiError> {
    let runs = db(&st, Store::runs).await?;
    Ok(Json(json!({"runs": runs})))
}

/// `GET /api/v1/runs/{id}`: one run with its plan.
pub async fn run(
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let id = parse_id(&id, "run")?;
    let Some((row, plan)) = db(&st, move |s| s.run(id)).await? else {
        return Err(ApiError::NotFound {
            message: format!("no run {id}"),
        });
    };
    let mut v = serde_json::to_value(row).map_err(ApiError::internal)?;
    v["plan"] = serde_json::from_str(&plan).unwrap_or(Value::Null);
    Ok(Json(v))
}

/// `GET /api/v1/recordings`: every recording, newest first.
pub async fn recordings(State(st): State<AppState>) -> Result<Json<Value>, ApiError> {
    let recs = db(&st, Store::recordings).await?;
    Ok(Json(json!({"recordings": recs})))
}

async fn recording_row(st: &AppState, id: &str) -> Result<RecordingRow, ApiError> {
    let id = parse_id(id, "recording")?;
    db(st, move |s| s.recording(id))
        .await?
        .ok_or_else(|| ApiError::NotFound {
            message: format!("no recording {id}"),
        })
}

fn file_of(st: &AppState, row: &RecordingRow) -> std::path::PathBuf {
    st.data_dir.join("recordings").join(&row.file)
}

fn finished(row: &RecordingRow) -> Result<(), ApiError> {
    if row.status == "recording" {
        return Err(ApiError::Conflict {
            message: format!("recording {} is still being written", row.id),
            details: json!({"status": row.status}),
        });
    }
    if !matches!(row.status.as_str(), "complete" | "recovered") {
        return Err(ApiError::Conflict {
            message: format!("recording {} has no file ({})", row.id, row.status),
            details: json!({"status": row.status}),
        });
    }
    Ok(())
}

/// `GET /api/v1/recordings/{id}`: the row plus what the file holds (topics, segments).
pub async fn recording(
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let row = recording_row(&st, &id).await?;
    let mut v = serde_json::to_value(&row).map_err(ApiError::internal)?;
    if finished(&row).is_ok() {
        let path = file_of(&st, &row);
        let inspection = tokio::task::spawn_blocking(move || suture_recordings::inspect(&path))
            .await
            .map_err(ApiError::internal)?;
        match inspection {
            Ok(i) => {
                v["duration_s"] = json!(i.duration_s);
                v["segments_detail"] = serde_json::to_value(&i.segments).unwrap_or(Value::Null);
                v["topics"] = serde_json::to_value(&i.topics).unwrap_or(Value::Null);
            }
            Err(e) => v["inspect_error"] = json!(e.to_string()),
        }
    }
    Ok(Json(v))
}

/// `GET /api/v1/recordings/{id}/file`: the MCAP file.
pub async fn recording_file(
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let row = recording_row(&st, &id).await?;
    finished(&row)?;
    let path = file_of(&st, &row);
    let bytes = tokio::fs::read(&path)
        .await
        .map_err(|e| ApiError::NotFound {
            message: format!("recording {}: the file is gone ({e})", row.id),
        })?;
    let disposition = format!(
        "attachment; filename=\"{}\"",
        row.file.replace(['"', '\\'], "_")
    );
    let mut resp = Response::new(Body::from(bytes));
    let h = resp.headers_mut();
    h.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/octet-stream"),
    );
    if let Ok(v) = HeaderValue::from_str(&disposition) {
        h.insert(header::CONTENT_DISPOSITION, v);
    }
    Ok(resp)
}

/// Largest `rate_hz` of an export (the control rate; recordings hold 100 Hz): episodes are built
/// in memory, so an unbounded rate (or length) would let one request exhaust it.
pub const MAX_EXPORT_RATE_HZ: f64 = 1_000.0;

/// Largest `length` (samples per episode) of an export.
pub const MAX_EXPORT_LENGTH: usize = 10_000;

/// Body of `POST /api/v1/recordings/{id}/export`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExportBody {
    /// `parquet` (default), `npz`, `csv` or `lerobot`.
    pub format: Option<String>,
    /// Resample every episode at this rate (Hz).
    pub rate_hz: Option<f64>,
    /// ... or to this many samples.
    pub length: Option<usize>,
    /// Only this primitive.
    pub primitive: Option<String>,
    /// Only this arm.
    pub arm: Option<String>,
    /// Only this stitch.
    pub stitch: Option<i64>,
}

/// `POST /api/v1/recordings/{id}/export`: training data (per primitive segment) into the data
/// dir's `exports/`.
pub async fn export_recording(
    State(st): State<AppState>,
    Path(id): Path<String>,
    body: Bytes,
) -> Result<Json<Value>, ApiError> {
    let row = recording_row(&st, &id).await?;
    finished(&row)?;
    let b: ExportBody = if body.iter().all(u8::is_ascii_whitespace) {
        ExportBody::default()
    } else {
        serde_json::from_slice(&body).map_err(|e| ApiError::bad_request(e.to_string()))?
    };
    let fmt_name = b.format.clone().unwrap_or_else(|| "parquet".to_owned());
    let format = Format::parse(&fmt_name).ok_or_else(|| {
        ApiError::bad_request(format!(
            "format {fmt_name:?} is not one of parquet, npz, csv, lerobot"
        ))
    })?;
    let resample = match (b.rate_hz, b.length) {
        (Some(_), Some(_)) => {
            return Err(ApiError::bad_request("give rate_hz or length, not both"));
        }
        (Some(hz), None) if !(hz.is_finite() && hz > 0.0 && hz <= MAX_EXPORT_RATE_HZ) => {
            return Err(ApiError::bad_request(format!(
                "rate_hz must be a number in (0, {MAX_EXPORT_RATE_HZ}]"
            )));
        }
        (Some(hz), None) => Resample::Rate { hz },
        (None, Some(n)) if !(2..=MAX_EXPORT_LENGTH).contains(&n) => {
            return Err(ApiError::bad_request(format!(
                "length must be in 2..={MAX_EXPORT_LENGTH}"
            )));
        }
        (None, Some(n)) => Resample::Length { n },
        (None, None) => Resample::None,
    };
    let out_dir = st.data_dir.join("exports").join(format!(
        "recording-{}-{fmt_name}-{}",
        row.id,
        crate::store::now_ms()
    ));
    let opts = ExportOptions {
        inputs: vec![file_of(&st, &row)],
        out_dir: out_dir.clone(),
        format,
        resample,
        primitive: b.primitive,
        arm: b.arm,
        stitch: b.stitch,
        time_range: None,
        maps: Vec::new(),
        segments: Vec::new(),
        software_version: env!("CARGO_PKG_VERSION").to_owned(),
    };
    let report = tokio::task::spawn_blocking(move || export(&opts, &mut |_| {}))
        .await
        .map_err(ApiError::internal)?
        .map_err(|e| ApiError::Unprocessable {
            message: format!("export failed: {e}"),
            details: Value::Null,
        })?;
    let episodes: Vec<Value> = report
        .episodes
        .iter()
        .map(|e| {
            json!({
                "episode_index": e.episode_index,
                "primitive": e.primitive,
                "arm": e.arm,
                "stitch_index": e.stitch_index,
                "frames": e.frames,
                "source_frames": e.source_frames,
            })
        })
        .collect();
    Ok(Json(json!({
        "recording_id": row.id,
        "format": fmt_name,
        "out_dir": out_dir,
        "outputs": report.outputs,
        "episodes": episodes,
        "dropped_aborted": report.dropped_aborted,
        "frames": report.frames,
    })))
}

/// Body of `POST /api/v1/demos/start`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DemoBody {
    /// A name for the demonstration (default `demo`; the file is `demo-<name>-<ms>.mcap`).
    pub name: Option<String>,
}

/// `POST /api/v1/demos/start`: starts recording a demonstration (teleoperate through
/// `WS /api/v1/teleop`; its primitive markers become segments). 201, or 409 while another
/// recording is active.
pub async fn demo_start(
    State(st): State<AppState>,
    body: Bytes,
) -> Result<impl IntoResponse, ApiError> {
    let b: DemoBody = if body.iter().all(u8::is_ascii_whitespace) {
        DemoBody::default()
    } else {
        serde_json::from_slice(&body).map_err(|e| ApiError::bad_request(e.to_string()))?
    };
    let mut demo = st.demo.lock().await;
    if let Some(active) = *demo {
        return Err(ApiError::Conflict {
            message: format!("demonstration {active} is already recording: stop it first"),
            details: json!({"recording_id": active}),
        });
    }
    let name = b
        .name
        .filter(|n| !n.trim().is_empty())
        .unwrap_or_else(|| "demo".to_owned());
    let safe: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .take(64)
        .collect();
    let file = format!("demo-{safe}-{}.mcap", crate::store::now_ms());
    let (n, f) = (name.clone(), file.clone());
    let id = db(&st, move |s| s.recording_started("demo", &n, &f, None)).await?;
    let plan_json = serde_json::to_string(&*st.supervisor.plan.borrow().clone()).ok();
    let mode = super::teleop::IkMode::load(&st.ik_mode).as_str();
    let info = crate::recorder::info(st.control.robot.name(), mode, plan_json, "demo");
    let path = st.data_dir.join("recordings").join(&file);
    if let Err(e) = st.recorder.start(id, path, info).await {
        mark_failed(&st, id).await;
        return Err(match e {
            crate::recorder::RecorderError::Busy(active) => {
                // A run's recording is keyed by its run (`runs::recording_key`), not its row.
                let run = crate::runs::run_of_key(active);
                ApiError::Conflict {
                    message: match run {
                        Some(run) => format!("run {run} is recording: wait for it to end"),
                        None => format!("recording {active} is active: wait for it to end"),
                    },
                    details: json!({"run_id": run}),
                }
            }
            other => ApiError::internal(other),
        });
    }
    *demo = Some(id);
    let row = db(&st, move |s| s.recording(id)).await?;
    Ok((
        StatusCode::CREATED,
        Json(json!({"recording_id": id, "recording": row})),
    ))
}

/// `POST /api/v1/demos/stop`: finishes the demonstration's recording. 409 when none records.
pub async fn demo_stop(State(st): State<AppState>) -> Result<Json<Value>, ApiError> {
    let mut demo = st.demo.lock().await;
    let Some(id) = *demo else {
        return Err(ApiError::Conflict {
            message: "no demonstration is recording".to_owned(),
            details: Value::Null,
        });
    };
    let stats = st.recorder.stop(id).await;
    *demo = None;
    let stats = match stats {
        Ok(s) => s,
        Err(e) => {
            mark_failed(&st, id).await;
            return Err(ApiError::internal(e));
        }
    };
    db(&st, move |s| {
        s.recording_finished(id, "complete", stats.bytes, stats.frames, stats.segments)
    })
    .await?;
    // No subscriber (no stream client) is not an error: the event is for them only.
    let _ = st
        .supervisor
        .events
        .send(crate::supervisor::ServerEvent::RecordingFinished {
            recording_id: id,
            status: "complete",
        });
    let row = db(&st, move |s| s.recording(id)).await?;
    Ok(Json(json!({"recording_id": id, "recording": row})))
}

/// `GET /api/v1/audit?limit=N`: the newest audit entries (every command: time, client,
/// command, status).
pub async fn audit(
    State(st): State<AppState>,
    RawQuery(q): RawQuery,
) -> Result<Json<Value>, ApiError> {
    let limit = match q
        .as_deref()
        .and_then(|q| q.split('&').find_map(|kv| kv.strip_prefix("limit=")))
    {
        Some(v) => v
            .parse::<usize>()
            .map_err(|_| ApiError::bad_request("limit must be a non-negative integer"))?,
        None => 100,
    }
    .min(10_000);
    let rows = db(&st, move |s| s.audit_log(limit)).await?;
    Ok(Json(json!({"audit": rows})))
}
