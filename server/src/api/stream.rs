//! `WS /api/v1/stream`: telemetry at 100 Hz and every server event, as JSON text messages
//! `{"type": "telemetry", ...}` and `{"type": "event", ...}`. The first message is
//! `{"type": "hello", "task": ...}`.
//!
//! A telemetry message carries per arm the joint state, tip pose, wrenches and `mu`, `H`,
//! `force_cue_base` (in the arm's base axes, computed by the telemetry bridge at stream rate, [`suture_control::ArmCues`];
//! `null` until the first computation), and the simulated `world`. The messages are the wire
//! types of [`dto::StreamMessage`], described in the OpenAPI document's schemas.

use std::time::Duration;

use axum::extract::State;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::response::Response;
use tokio::sync::broadcast::error::RecvError;

use super::dto::{self, StreamMessage};
use crate::state::AppState;

/// Telemetry rate of the stream.
pub const STREAM_HZ: u64 = 100;

/// Upgrades to the stream.
pub async fn stream(State(st): State<AppState>, ws: WebSocketUpgrade) -> Response {
    ws.on_upgrade(move |socket| run(st, socket))
}

async fn send(socket: &mut WebSocket, m: &StreamMessage) -> bool {
    // The wire types are plain data: serialising them cannot fail.
    let text = serde_json::to_string(m).unwrap_or_default();
    socket.send(Message::Text(text.into())).await.is_ok()
}

async fn run(st: AppState, mut socket: WebSocket) {
    let mut events = st.supervisor.events.subscribe();
    let hello = StreamMessage::Hello {
        task: dto::TaskView::from(&*st.supervisor.status.borrow()),
        stream_hz: STREAM_HZ,
    };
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
                if !send(&mut socket, &StreamMessage::Telemetry((&frame).into())).await {
                    break;
                }
            }
            ev = events.recv() => {
                let msg = match ev {
                    Ok(ev) => StreamMessage::Event { event: (&ev).into() },
                    Err(RecvError::Lagged(missed_events)) => StreamMessage::Lagged { missed_events },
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
