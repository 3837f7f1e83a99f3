//! [`AppState`]: everything the handlers share, built once by `suture serve` and passed to
//! the router ([`crate::app::app`]), the API handlers, Foxglove and the ROS 2 side. Its own
//! module so that what uses the state does not depend on the router that serves it.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicU8;
use std::time::Instant;

use suture_control::{ControlHandle, Telemetry};

use crate::recorder::RecorderHandle;
use crate::store::Store;
use crate::supervisor::SupervisorHandle;

/// Everything the handlers share (cheap to clone; the parts are handles).
#[derive(Debug, Clone)]
pub struct AppState {
    /// The control loop.
    pub control: ControlHandle,
    /// The task supervisor.
    pub supervisor: SupervisorHandle,
    /// The latest telemetry frame.
    pub telemetry: tokio::sync::watch::Receiver<Telemetry>,
    /// The API token.
    pub token: Arc<str>,
    /// When the server started.
    pub started: Instant,
    /// The IK mode of teleoperation ([`crate::api::teleop::IkMode`] as `u8`).
    pub ik_mode: Arc<AtomicU8>,
    /// The database.
    pub store: Arc<Store>,
    /// The recording thread.
    pub recorder: RecorderHandle,
    /// Learned models.
    pub registry: Arc<suture_lfd::Registry>,
    /// The data directory.
    pub data_dir: Arc<Path>,
    /// The active demonstration's recording id.
    pub demo: Arc<tokio::sync::Mutex<Option<i64>>>,
    /// The web UI folder, when it exists.
    pub web_dir: Option<Arc<Path>>,
}
