//! `WS /api/v1/stream`: telemetry at 100 Hz and every server event, as JSON text messages
//! `{"type": "telemetry", ...}` and `{"type": "event", ...}`. The first message is
//! `{"type": "hello", "task": ...}`.
//!
//! A telemetry message carries per arm the joint state, tip pose, wrenches and `mu`, `H`,
//! `force_cue_base` (in the arm's base axes, computed by the telemetry bridge at stream rate, [`suture_control::ArmCues`];
//! `null` until the first computation), and the simulated `world` ([`world_json`]).

use std::time::Duration;

use axum::extract::State;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::response::Response;
use serde_json::{Value, json};
use suture_control::{ARMS, Telemetry, WorldState};
use tokio::sync::broadcast::error::RecvError;

use crate::state::AppState;

/// Telemetry rate of the stream.
pub const STREAM_HZ: u64 = 100;

/// Upgrades to the stream.
pub async fn stream(State(st): State<AppState>, ws: WebSocketUpgrade) -> Response {
    ws.on_upgrade(move |socket| run(st, socket))
}

/// A telemetry frame as JSON.
pub fn telemetry_json(t: &Telemetry) -> Value {
    let mut arms = serde_json::Map::new();
    for a in 0..ARMS {
        let s = &t.arms[a];
        arms.insert(
            suture_planner::Arm::ALL[a].as_str().to_owned(),
            json!({
                "q": s.q(),
                "dq": &s.dq[..s.dof],
                "tau": &s.tau[..s.dof],
                "jaw": s.jaw,
                "tip": s.tip,
                "tool_motors": s.tool_motors,
                "wrench_estimated": s.wrench_estimated,
                "wrench_sensor": s.wrench_sensor,
                "mu": finite(t.cues[a].mu),
                "H": finite(t.cues[a].h),
                "force_cue_base": t.cues[a].force_cue.iter().all(|v| v.is_finite()).then_some(t.cues[a].force_cue),
                "blend_w": finite(t.blend_w[a]),
            }),
        );
    }
    json!({
        "type": "telemetry",
        "seq": t.seq,
        "sim_time_s": t.sim_time_s,
        "braked": t.braked,
        "executing": t.executing,
        "progress": t.progress,
        "held": t.held,
        "arms": arms,
        "world": t.world.as_ref().map(world_json),
    })
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// The world as JSON: `needle` (`{position_m, quaternion_xyzw}`, `world_from_needle`),
/// `needle_radius_m`, `tip_m`, `holder` (`"primary"`, `"secondary"` or `null`), `held_by`
/// (arm names), `tip_in_tissue`, `needle_in_tissue`, `entry_m`/`exit_m` (the last entry and
/// exit points, `null` when none), `thread` (polyline from the needle's tail, m),
/// `thread_loops`, `knot_pull_m`, `imaged_tip_m` and `images`. World frame, metres.
pub fn world_json(w: &WorldState) -> Value {
    let c = &w.check;
    let arm = |a: usize| suture_planner::Arm::ALL[a].as_str();
    let held_by: Vec<&str> = (0..ARMS).filter(|&a| c.held_by[a]).map(arm).collect();
    json!({
        "needle": w.needle,
        "needle_radius_m": w.radius_m,
        "tip_m": w.tip_m,
        "holder": c.holder.map(arm),
        "held_by": held_by,
        "tip_in_tissue": c.tip_in_tissue,
        "needle_in_tissue": c.needle_in_tissue,
        "entry_m": c.entry_m,
        "exit_m": c.exit_m,
        "thread": w.thread,
        "thread_end_held_by": c.thread_end_held_by.map(arm),
        "thread_loops": c.thread_loops,
        "knot_pull_m": c.knot_pull_m,
        "imaged_tip_m": w.imaged_tip_m,
        "images": w.images,
        "needles_loaded": c.needles_loaded,
    })
}

async fn send(socket: &mut WebSocket, v: &Value) -> bool {
    socket
        .send(Message::Text(v.to_string().into()))
        .await
        .is_ok()
}

async fn run(st: AppState, mut socket: WebSocket) {
    let mut events = st.supervisor.events.subscribe();
    let hello =
        json!({"type": "hello", "task": *st.supervisor.status.borrow(), "stream_hz": STREAM_HZ});
    if !send(&mut socket, &hello).await {
        return;
    }
    let mut tick = tokio::time::interval(Duration::from_micros(1_000_000 / STREAM_HZ));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut telemetry = st.telemetry.clone();
    loop {
        tokio::select! {
            _ = tick.tick() => {
                let frame = *telemetry.borrow_and_update();
                if !send(&mut socket, &telemetry_json(&frame)).await {
                    break;
                }
            }
            ev = events.recv() => {
                let msg = match ev {
                    Ok(ev) => json!({"type": "event", "event": ev}),
                    Err(RecvError::Lagged(n)) => json!({"type": "lagged", "missed_events": n}),
                    Err(RecvError::Closed) => break,
                };
                if !send(&mut socket, &msg).await {
                    break;
                }
            }
            msg = socket.recv() => match msg {
                None | Some(Err(_)) | Some(Ok(Message::Close(_))) => break,
                Some(Ok(_)) => {}
            },
        }
    }
}
