//! Live runs in Foxglove (`suture serve --foxglove-addr HOST:PORT`), and the cell's robot model
//! every viewer shares ([`CellModel`]).
//!
//! The server speaks the Foxglove WebSocket protocol (subprotocol `foxglove.sdk.v1`) through the
//! `foxglove` crate, on its own [`::foxglove::Context`]. One tokio task publishes at
//! [`PUBLISH_HZ`]: it reads the telemetry watch and the supervisor's event broadcast, as
//! `WS /api/v1/stream` does, so the control thread never sees a Foxglove client. Each client has
//! a bounded queue in the crate that drops its oldest messages when the client is slow. Topics:
//!
//! | topic | schema (encoding) | what |
//! |---|---|---|
//! | `/tf` | `foxglove.FrameTransforms` (protobuf) | `world -> <arm>/<base> -> every link` of both arms |
//! | `/robot_description` | `std_msgs/msg/String` (JSON `{data}`) | the cell URDF ([`CellModel::urdf`]), sent to each new subscriber |
//! | `/<arm>/joint_states` | `sensor_msgs/msg/JointState` (JSON) | q, dq, tau as recordings have them |
//! | `/<arm>/wrench_estimated`, `/<arm>/wrench_sensor` | `geometry_msgs/msg/WrenchStamped` (JSON) | world axes |
//! | `/suture/cost` | `suture_msgs/msg/ArmCosts` (JSON) | per arm `mu`, `h` (the cost H), the force cue (N) and `blend_w` (w of (33), null without a learned motion), as recordings have them |
//! | `/suture/scene/cell` | `foxglove.SceneUpdate` | tissue pad, incision, planned insertion/exit points (on plan changes and to new subscribers) |
//! | `/suture/scene/world` | `foxglove.SceneUpdate` | needle, thread, last entry/exit points, imaged tip |
//! | `/suture/task` | `suture.TaskView` (JSON) | `GET /api/v1/task`'s body, on every change and to new subscribers |
//! | `/suture/events` | `suture.ServerEvent` (JSON) | every event of `WS /api/v1/stream` (transitions, primitive and loop events) |
//!
//! Message times are the simulated time on the wall clock of the first frame, so a run sped up
//! 10x plays back 10x faster than it happened. The protocol has no authentication: a
//! non-loopback address is refused unless `public` is set (`--foxglove-public`), and then a
//! warning is logged.

mod scene;

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use ::foxglove::messages::{FrameTransform, FrameTransforms, Quaternion, SceneUpdate, Vector3};
use ::foxglove::websocket::{ChannelView, Client, ServerListener};
use ::foxglove::{Channel, ChannelId, Context, Encode, PartialMetadata, RawChannel, Schema};
use serde_json::json;
use suture_control::{ARMS, Telemetry};
use tokio::sync::broadcast::error::TryRecvError;

use crate::cell_model::{CellModel, ModelError, TfFrames, WORLD_FRAME};

use crate::state::AppState;

/// Messages per second of every streamed topic.
pub const PUBLISH_HZ: u64 = 50;

/// Why the Foxglove server did not start.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FoxgloveError {
    /// The address does not resolve.
    #[error("--foxglove-addr {addr}: {source}")]
    Resolve {
        /// As given.
        addr: String,
        /// Why.
        source: std::io::Error,
    },
    /// A non-loopback address without `--foxglove-public`.
    #[error(
        "--foxglove-addr {addr} is not a loopback address: the Foxglove protocol has no \
         authentication, so anyone who reaches the port sees the robot; add --foxglove-public to \
         serve it anyway (or use 127.0.0.1 and an SSH tunnel)"
    )]
    NotLoopback {
        /// As given.
        addr: String,
    },
    /// The crate could not bind or start.
    #[error("starting the Foxglove server on {addr}: {source}")]
    Start {
        /// The address.
        addr: SocketAddr,
        /// Why.
        source: ::foxglove::FoxgloveError,
    },
    /// A channel could not be created.
    #[error("creating a Foxglove channel: {0}")]
    Channel(::foxglove::FoxgloveError),
    /// The robot model did not build.
    #[error(transparent)]
    Model(#[from] ModelError),
}

/// A running Foxglove server.
#[derive(Debug)]
pub struct FoxgloveServer {
    /// Where it listens (the port the OS chose for port 0).
    pub addr: SocketAddr,
    handle: ::foxglove::WebSocketServerHandle,
    task: tokio::task::JoinHandle<()>,
}

impl FoxgloveServer {
    /// `ws://HOST:PORT`.
    pub fn url(&self) -> String {
        format!("ws://{}", self.addr)
    }

    /// Stops publishing and closes every connection.
    pub async fn stop(self) {
        self.task.abort();
        self.handle.stop().wait().await;
    }
}

/// Resolves `addr` (`HOST:PORT`) and applies the loopback rule.
///
/// # Errors
/// [`FoxgloveError::Resolve`], [`FoxgloveError::NotLoopback`].
pub async fn resolve(addr: &str, public: bool) -> Result<SocketAddr, FoxgloveError> {
    let all: Vec<SocketAddr> = tokio::net::lookup_host(addr)
        .await
        .map_err(|source| FoxgloveError::Resolve {
            addr: addr.to_owned(),
            source,
        })?
        .collect();
    let Some(first) = all.first().copied() else {
        return Err(FoxgloveError::Resolve {
            addr: addr.to_owned(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no address"),
        });
    };
    if !all.iter().all(|a| a.ip().is_loopback()) {
        if !public {
            return Err(FoxgloveError::NotLoopback {
                addr: addr.to_owned(),
            });
        }
        tracing::warn!(
            addr,
            "the Foxglove server listens beyond loopback without authentication: anyone who \
             reaches the port sees the robot (prefer 127.0.0.1 and an SSH tunnel)"
        );
    }
    Ok(first)
}

/// The last message of a latched channel: the channel, the payload, its log time.
type LastMessage = (Arc<RawChannel>, Vec<u8>, u64);

/// Messages re-sent to each new subscriber of their channel (the last one of each).
#[derive(Default)]
struct Latched {
    last: Mutex<HashMap<ChannelId, LastMessage>>,
}

impl Latched {
    fn log(&self, channel: &Arc<RawChannel>, data: Vec<u8>, t_ns: u64) {
        channel.log_with_meta(&data, PartialMetadata::with_log_time(t_ns));
        if let Ok(mut last) = self.last.lock() {
            last.insert(channel.id(), (channel.clone(), data, t_ns));
        }
    }
}

impl ServerListener for Latched {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        let Ok(last) = self.last.lock() else { return };
        if let Some((raw, data, t_ns)) = last.get(&channel.id()) {
            raw.log_with_meta_to_sink(
                data,
                PartialMetadata::with_log_time(*t_ns),
                client.sink_id(),
            );
        }
    }
}

fn json_channel(
    ctx: &Arc<Context>,
    topic: &str,
    schema_name: &str,
    schema: serde_json::Value,
) -> Result<Arc<RawChannel>, ::foxglove::FoxgloveError> {
    let schema = Schema::new(schema_name, "jsonschema", schema.to_string().into_bytes());
    ctx.channel_builder(topic)
        .message_encoding("json")
        .schema(schema)
        .build_raw()
}

fn stamp_schema() -> serde_json::Value {
    json!({"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}})
}

fn header_schema() -> serde_json::Value {
    json!({"type": "object", "properties": {"stamp": stamp_schema(), "frame_id": {"type": "string"}}})
}

fn numbers() -> serde_json::Value {
    json!({"type": "array", "items": {"type": "number"}})
}

struct ArmChannels {
    joint_states: Arc<RawChannel>,
    wrench_estimated: Arc<RawChannel>,
    wrench_sensor: Arc<RawChannel>,
}

struct Channels {
    tf: Channel<FrameTransforms>,
    robot_description: Arc<RawChannel>,
    arms: [ArmChannels; ARMS],
    cost: Arc<RawChannel>,
    scene_cell: Arc<RawChannel>,
    scene_world: Channel<SceneUpdate>,
    task: Arc<RawChannel>,
    events: Arc<RawChannel>,
}

impl Channels {
    fn new(ctx: &Arc<Context>) -> Result<Channels, ::foxglove::FoxgloveError> {
        let vec3 = json!({"type": "object", "properties": {
            "x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}});
        let joint_state = json!({"type": "object", "properties": {
            "header": header_schema(), "name": {"type": "array", "items": {"type": "string"}},
            "position": numbers(), "velocity": numbers(), "effort": numbers()}});
        let wrench = json!({"type": "object", "properties": {
            "header": header_schema(),
            "wrench": {"type": "object", "properties": {"force": vec3, "torque": vec3}}}});
        let arm = |a: &str| -> Result<ArmChannels, ::foxglove::FoxgloveError> {
            let topic = |s: &str| format!("/{a}/{s}");
            Ok(ArmChannels {
                joint_states: json_channel(
                    ctx,
                    &topic("joint_states"),
                    "sensor_msgs/msg/JointState",
                    joint_state.clone(),
                )?,
                wrench_estimated: json_channel(
                    ctx,
                    &topic("wrench_estimated"),
                    "geometry_msgs/msg/WrenchStamped",
                    wrench.clone(),
                )?,
                wrench_sensor: json_channel(
                    ctx,
                    &topic("wrench_sensor"),
                    "geometry_msgs/msg/WrenchStamped",
                    wrench.clone(),
                )?,
            })
        };
        let arm_cost = json!({"type": "object", "properties": {
            "mu": {"type": ["number", "null"]}, "h": {"type": ["number", "null"]},
            "force_cue": {"type": ["array", "null"], "items": {"type": "number"}},
            "blend_w": {"type": ["number", "null"]}}});
        let scene_cell = {
            let mut b = ctx
                .channel_builder("/suture/scene/cell")
                .message_encoding(SceneUpdate::get_message_encoding());
            if let Some(s) = SceneUpdate::get_schema() {
                b = b.schema(s);
            }
            b.build_raw()?
        };
        Ok(Channels {
            tf: ctx.channel_builder("/tf").build(),
            robot_description: json_channel(
                ctx,
                "/robot_description",
                "std_msgs/msg/String",
                json!({"type": "object", "properties": {"data": {"type": "string"}}}),
            )?,
            arms: [arm("primary")?, arm("secondary")?],
            cost: json_channel(
                ctx,
                "/suture/cost",
                "suture_msgs/msg/ArmCosts",
                json!({"type": "object", "properties": {
                    "sim_time_s": {"type": "number"}, "primary": arm_cost, "secondary": arm_cost}}),
            )?,
            scene_cell,
            scene_world: ctx.channel_builder("/suture/scene/world").build(),
            task: json_channel(
                ctx,
                "/suture/task",
                "suture.TaskView",
                json!({"type": "object"}),
            )?,
            events: json_channel(
                ctx,
                "/suture/events",
                "suture.ServerEvent",
                json!({"type": "object", "properties": {"kind": {"type": "string"}}}),
            )?,
        })
    }
}

/// Starts the Foxglove server on `bind` (from [`resolve`]; see the module docs) for the cell
/// behind `state`.
///
/// # Errors
/// [`FoxgloveError`]: a port in use, a robot without a model.
pub async fn start(state: &AppState, bind: SocketAddr) -> Result<FoxgloveServer, FoxgloveError> {
    let ctx = Context::new();
    let channels = Channels::new(&ctx).map_err(FoxgloveError::Channel)?;
    let latched = Arc::new(Latched::default());
    let host = match bind.ip() {
        std::net::IpAddr::V6(ip) => format!("[{ip}]"),
        std::net::IpAddr::V4(ip) => ip.to_string(),
    };
    let handle = ctx
        .websocket_server()
        .name(format!("suture {}", env!("CARGO_PKG_VERSION")))
        .bind(host, bind.port())
        .listener(latched.clone())
        .start()
        .await
        .map_err(|source| FoxgloveError::Start { addr: bind, source })?;
    let bound = SocketAddr::new(bind.ip(), handle.port());
    let publisher = Publisher::new(state, channels, latched)?;
    let task = tokio::spawn(publisher.run(ctx));
    Ok(FoxgloveServer {
        addr: bound,
        handle,
        task,
    })
}

struct Publisher {
    st: AppState,
    ch: Channels,
    latched: Arc<Latched>,
    tf: TfFrames,
    tf_msg: FrameTransforms,
    /// Wall-clock ns at simulated time 0.
    epoch_ns: Option<u64>,
    last_seq: Option<u64>,
}

fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

impl Publisher {
    fn new(st: &AppState, ch: Channels, latched: Arc<Latched>) -> Result<Publisher, FoxgloveError> {
        let plan = st.supervisor.plan.borrow().clone();
        let tf = Self::model(st, &plan)?.tf_frames();
        let mut p = Publisher {
            st: st.clone(),
            ch,
            latched,
            tf_msg: FrameTransforms::default(),
            tf,
            epoch_ns: None,
            last_seq: None,
        };
        p.rebuild_tf_msg();
        Ok(p)
    }

    /// The sim's robot (whose joints the telemetry carries) at the plan's bases.
    fn model(st: &AppState, plan: &suture_planner::Plan) -> Result<Arc<CellModel>, ModelError> {
        let bases = [suture_planner::Arm::Primary, suture_planner::Arm::Secondary]
            .map(|a| plan.cell.base(a).to_isometry());
        Ok(Arc::new(CellModel::new(st.control.robot.name(), bases)?))
    }

    /// The reusable `/tf` message: names set once, numbers updated each tick.
    fn rebuild_tf_msg(&mut self) {
        self.tf_msg.transforms = self
            .tf
            .iter()
            .map(|(parent, child, _)| FrameTransform {
                timestamp: None,
                parent_frame_id: parent.to_owned(),
                child_frame_id: child.to_owned(),
                translation: Some(Vector3::default()),
                rotation: Some(Quaternion::default()),
            })
            .collect();
    }

    fn t_ns(&mut self, sim_time_s: f64) -> u64 {
        let sim_ns = (sim_time_s.max(0.0) * 1e9) as u64;
        let epoch = *self
            .epoch_ns
            .get_or_insert_with(|| now_ns().saturating_sub(sim_ns));
        epoch + sim_ns
    }

    fn publish_plan(&mut self, plan: &suture_planner::Plan, t_ns: u64) {
        match Self::model(&self.st, plan) {
            Ok(m) => {
                self.tf = m.tf_frames();
                self.rebuild_tf_msg();
                let data = json!({"data": m.urdf()}).to_string().into_bytes();
                self.latched.log(&self.ch.robot_description, data, t_ns);
            }
            Err(e) => tracing::warn!(error = %e, "Foxglove: no robot model for the plan's cell"),
        }
        let mut buf = Vec::new();
        if scene::cell(plan, t_ns).encode(&mut buf).is_ok() {
            self.latched.log(&self.ch.scene_cell, buf, t_ns);
        }
    }

    async fn run(mut self, _ctx: Arc<Context>) {
        let mut tick = tokio::time::interval(Duration::from_micros(1_000_000 / PUBLISH_HZ));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let mut events = self.st.supervisor.events.subscribe();
        let mut plan_rx = self.st.supervisor.plan.clone();
        let mut task_rx = self.st.supervisor.status.clone();
        let mut telemetry = self.st.telemetry.clone();
        let first = *telemetry.borrow();
        let t0 = self.t_ns(first.sim_time_s);
        let plan = plan_rx.borrow_and_update().clone();
        self.publish_plan(&plan, t0);
        let mut task_changed = true;
        loop {
            tick.tick().await;
            let frame = *telemetry.borrow_and_update();
            let t_ns = self.t_ns(frame.sim_time_s);
            if plan_rx.has_changed().unwrap_or(false) {
                let plan = plan_rx.borrow_and_update().clone();
                self.publish_plan(&plan, t_ns);
            }
            if task_rx.has_changed().unwrap_or(false) {
                task_changed = true;
            }
            if task_changed {
                task_changed = false;
                let view = task_rx.borrow_and_update().clone();
                if let Ok(data) = serde_json::to_vec(&view) {
                    self.latched.log(&self.ch.task, data, t_ns);
                }
            }
            loop {
                match events.try_recv() {
                    Ok(ev) => {
                        if let Ok(data) = serde_json::to_vec(&ev) {
                            self.ch
                                .events
                                .log_with_meta(&data, PartialMetadata::with_log_time(t_ns));
                        }
                    }
                    Err(TryRecvError::Lagged(n)) => {
                        let data = json!({"kind": "lagged", "missed_events": n}).to_string();
                        self.ch
                            .events
                            .log_with_meta(data.as_bytes(), PartialMetadata::with_log_time(t_ns));
                    }
                    Err(TryRecvError::Empty | TryRecvError::Closed) => break,
                }
            }
            if self.last_seq == Some(frame.seq) {
                continue;
            }
            self.last_seq = Some(frame.seq);
            self.publish_frame(&frame, t_ns);
        }
    }

    fn publish_frame(&mut self, f: &Telemetry, t_ns: u64) {
        let meta = PartialMetadata::with_log_time(t_ns);
        if self.ch.tf.has_sinks() {
            match self.tf.compute_arms(&f.arms) {
                Ok(()) => {
                    let ts = scene::timestamp(t_ns);
                    for (m, (_, _, e)) in self.tf_msg.transforms.iter_mut().zip(self.tf.iter()) {
                        m.timestamp = Some(ts);
                        m.translation = Some(Vector3 {
                            x: e.translation[0],
                            y: e.translation[1],
                            z: e.translation[2],
                        });
                        m.rotation = Some(Quaternion {
                            x: e.rotation[0],
                            y: e.rotation[1],
                            z: e.rotation[2],
                            w: e.rotation[3],
                        });
                    }
                    self.ch.tf.log_with_meta(&self.tf_msg, meta);
                }
                Err(e) => tracing::debug!(error = %e, "Foxglove: no transforms for this frame"),
            }
        }
        let stamp = json!({"sec": t_ns / 1_000_000_000, "nsec": t_ns % 1_000_000_000});
        let model = self.tf.model().clone();
        let names = model.arms();
        for (a, ch) in self.ch.arms.iter().enumerate() {
            let s = &f.arms[a];
            let n = s.dof;
            let frame_id = names[a].base_link.as_str();
            if ch.joint_states.has_sinks() {
                let v = json!({"header": {"stamp": stamp, "frame_id": frame_id},
                    "name": names[a].joint_names, "position": &s.q[..n], "velocity": &s.dq[..n], "effort": &s.tau[..n]});
                ch.joint_states
                    .log_with_meta(v.to_string().as_bytes(), meta);
            }
            for (chan, w) in [
                (&ch.wrench_estimated, &s.wrench_estimated),
                (&ch.wrench_sensor, &s.wrench_sensor),
            ] {
                if chan.has_sinks() {
                    let v = json!({"header": {"stamp": stamp, "frame_id": WORLD_FRAME}, "wrench": {
                        "force": {"x": w[0], "y": w[1], "z": w[2]}, "torque": {"x": w[3], "y": w[4], "z": w[5]}}});
                    chan.log_with_meta(v.to_string().as_bytes(), meta);
                }
            }
        }
        if self.ch.cost.has_sinks() {
            let arm = |a: usize| {
                let c = &f.cues[a];
                let finite = |v: f64| v.is_finite().then_some(v);
                json!({"mu": finite(c.mu), "h": finite(c.h),
                    "force_cue": c.force_cue.iter().all(|v| v.is_finite()).then_some(c.force_cue),
                    "blend_w": finite(f.blend_w[a])})
            };
            let v = json!({"sim_time_s": f.sim_time_s, "primary": arm(0), "secondary": arm(1)});
            self.ch.cost.log_with_meta(v.to_string().as_bytes(), meta);
        }
        if let Some(w) = &f.world
            && self.ch.scene_world.has_sinks()
        {
            self.ch
                .scene_world
                .log_with_meta(&scene::world(w, t_ns), meta);
        }
    }
}
