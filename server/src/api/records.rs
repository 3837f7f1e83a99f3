//! Runs, recordings, demonstrations, export and the audit log: what the [`crate::store::Store`]
//! indexes and the recorder writes.

use axum::Json;
use axum::body::{Body, Bytes};
use axum::extract::{Path, RawQuery, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde_json::{Value, json};
use suture_recordings::export::{ExportOptions, Resample, export};

use super::{ApiError, dto};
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
#[utoipa::path(get, path = "/runs", summary = "Every run, newest first",
    responses((status = 200, body = dto::Runs)))]
pub async fn runs(State(st): State<AppState>) -> Result<Json<dto::Runs>, ApiError> {
    let runs = db(&st, Store::runs).await?;
    Ok(Json(dto::Runs {
        runs: runs.into_iter().map(dto::Run::from).collect(),
    }))
}

/// `GET /api/v1/runs/{id}`: one run with its plan.
#[utoipa::path(get, path = "/runs/{id}", summary = "One run with its plan",
    params(("id" = i64, Path, description = "Run id")),
    responses((status = 200, body = dto::RunDetail), (status = 404)))]
pub async fn run(
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<dto::RunDetail>, ApiError> {
    let id = parse_id(&id, "run")?;
    let Some((row, plan)) = db(&st, move |s| s.run(id)).await? else {
        return Err(ApiError::NotFound {
            message: format!("no run {id}"),
        });
    };
    Ok(Json(dto::RunDetail {
        run: row.into(),
        // A stored plan of an older format that no longer parses shows as null.
        plan: suture_planner::Plan::from_json(&plan).ok(),
    }))
}

/// `GET /api/v1/recordings`: every recording, newest first.
#[utoipa::path(get, path = "/recordings", summary = "Every recording (MCAP), newest first",
    responses((status = 200, body = dto::Recordings)))]
pub async fn recordings(State(st): State<AppState>) -> Result<Json<dto::Recordings>, ApiError> {
    let recs = db(&st, Store::recordings).await?;
    Ok(Json(dto::Recordings {
        recordings: recs.into_iter().map(dto::Recording::from).collect(),
    }))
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
#[utoipa::path(get, path = "/recordings/{id}", summary = "One recording with its topics and segments",
    params(("id" = i64, Path, description = "Recording id")),
    responses((status = 200, body = dto::RecordingDetail), (status = 404)))]
pub async fn recording(
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<dto::RecordingDetail>, ApiError> {
    let row = recording_row(&st, &id).await?;
    let inspection = if finished(&row).is_ok() {
        let path = file_of(&st, &row);
        let i = tokio::task::spawn_blocking(move || suture_recordings::inspect(&path))
            .await
            .map_err(ApiError::internal)?;
        Some(i.map_err(|e| e.to_string()))
    } else {
        None
    };
    Ok(Json(dto::RecordingDetail::new(row, inspection)))
}

/// `GET /api/v1/recordings/{id}/file`: the MCAP file.
#[utoipa::path(get, path = "/recordings/{id}/file", summary = "The MCAP file",
    params(("id" = i64, Path, description = "Recording id")),
    responses((status = 200, content_type = "application/octet-stream", body = Vec<u8>), (status = 404), (status = 409)))]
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

/// `POST /api/v1/recordings/{id}/export`: training data (per primitive segment) into the data
/// dir's `exports/`.
#[utoipa::path(post, path = "/recordings/{id}/export",
    summary = "Export training data (parquet | npz | csv | lerobot)",
    params(("id" = i64, Path, description = "Recording id")),
    request_body = dto::ExportBody,
    responses((status = 200, body = dto::Exported), (status = 400), (status = 404), (status = 409), (status = 422)))]
pub async fn export_recording(
    State(st): State<AppState>,
    Path(id): Path<String>,
    body: Bytes,
) -> Result<Json<dto::Exported>, ApiError> {
    let row = recording_row(&st, &id).await?;
    finished(&row)?;
    let b: dto::ExportBody = if body.iter().all(u8::is_ascii_whitespace) {
        dto::ExportBody::default()
    } else {
        serde_json::from_slice(&body).map_err(|e| ApiError::bad_request(e.to_string()))?
    };
    let fmt_name = b.format.clone().unwrap_or_else(|| "parquet".to_owned());
    let format = serde_json::from_value::<dto::ExportFormat>(Value::String(fmt_name.clone()))
        .map(dto::ExportFormat::format)
        .map_err(|_| {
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
    let episodes = report
        .episodes
        .iter()
        .map(|e| dto::ExportedEpisode {
            episode_index: e.episode_index,
            primitive: e.primitive.clone(),
            arm: e.arm.clone(),
            stitch_index: e.stitch_index,
            frames: e.frames,
            source_frames: e.source_frames,
        })
        .collect();
    Ok(Json(dto::Exported {
        recording_id: row.id,
        format: fmt_name,
        out_dir: out_dir.display().to_string(),
        outputs: report
            .outputs
            .iter()
            .map(|p| p.display().to_string())
            .collect(),
        episodes,
        dropped_aborted: report.dropped_aborted,
        frames: report.frames,
    }))
}

/// `POST /api/v1/demos/start`: starts recording a demonstration (teleoperate through
/// `WS /api/v1/teleop`; its primitive markers become segments). 201, or 409 while another
/// recording is active.
#[utoipa::path(post, path = "/demos/start", summary = "Start recording a teleoperated demonstration",
    request_body = dto::DemoBody,
    responses((status = 201, body = dto::DemoRecording), (status = 400), (status = 409)))]
pub async fn demo_start(
    State(st): State<AppState>,
    body: Bytes,
) -> Result<impl IntoResponse, ApiError> {
    let b: dto::DemoBody = if body.iter().all(u8::is_ascii_whitespace) {
        dto::DemoBody::default()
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
        Json(dto::DemoRecording {
            recording_id: id,
            recording: row.map(dto::Recording::from),
        }),
    ))
}

/// `POST /api/v1/demos/stop`: finishes the demonstration's recording. 409 when none records.
#[utoipa::path(post, path = "/demos/stop", summary = "Stop the demonstration's recording",
    responses((status = 200, body = dto::DemoRecording), (status = 409)))]
pub async fn demo_stop(State(st): State<AppState>) -> Result<Json<dto::DemoRecording>, ApiError> {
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
    Ok(Json(dto::DemoRecording {
        recording_id: id,
        recording: row.map(dto::Recording::from),
    }))
}

/// `GET /api/v1/audit?limit=N`: the newest audit entries (every command: time, client,
/// command, status).
#[utoipa::path(get, path = "/audit",
    summary = "Audit log of commands, newest first (?limit=N, default 100, at most 10000)",
    params(("limit" = Option<u32>, Query, minimum = 0, description = "Entries (default 100, at most 10000)")),
    responses((status = 200, body = dto::Audit), (status = 400)))]
pub async fn audit(
    State(st): State<AppState>,
    RawQuery(q): RawQuery,
) -> Result<Json<dto::Audit>, ApiError> {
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
    Ok(Json(dto::Audit {
        audit: rows.into_iter().map(dto::AuditEntry::from).collect(),
    }))
}
