//! `--ros2`: the run on the ROS 2 graph, so `ros2 topic echo` and RViz see it (any backend).
//!
//! | topic | type | QoS | rate |
//! |---|---|---|---|
//! | `/suture/{primary,secondary}/measured_js` | `sensor_msgs/msg/JointState` | reliable, volatile | 100 Hz |
//! | `/suture/{primary,secondary}/jaw/measured_js` | `sensor_msgs/msg/JointState` | reliable, volatile | 100 Hz |
//! | `/suture/{primary,secondary}/measured_cp` | `geometry_msgs/msg/PoseStamped` (tip, frame `world`) | reliable, volatile | 100 Hz |
//! | `/suture/task/state` | `std_msgs/msg/String` (the `GET /api/v1/task` JSON) | reliable, TRANSIENT_LOCAL | on change |
//! | `/suture/task/events` | `std_msgs/msg/String` (the stream's event JSON: transitions, executing, loop events, run_finished) | reliable, TRANSIENT_LOCAL, the last 64 | per event |
//!
//! A tokio task samples the telemetry watch at 100 Hz and forwards it with the task's state and
//! events to the `suture-ros2` thread, which owns the node and publishes; a full queue drops
//! (the control loop is never involved: it only feeds the watch, as for the WebSocket stream).

use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::time::Duration;

use anyhow::Context as _;
use suture_control::{ARMS, Telemetry};
use suture_crtk::msg::{
    Header, JointState, Named, Point, Pose, PoseStamped, Quaternion, StdString,
};
use suture_crtk::ros2_client::qos::{Durability, History, WhenFull};
use suture_crtk::ros2_client::{
    Context, MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher, QosProfile,
};
use suture_planner::Arm;

use crate::state::AppState;

/// Telemetry rate on the graph (Hz).
pub const RATE_HZ: u64 = 100;

enum Out {
    Frame(Box<Telemetry>),
    State(String),
    Event(String),
}

/// The running publishers (stopped by [`Graph::stop`] or when the server ends).
#[derive(Debug)]
pub struct Graph {
    forward: tokio::task::JoinHandle<()>,
}

struct ArmPubs {
    js: Publisher<JointState>,
    jaw: Publisher<JointState>,
    cp: Publisher<PoseStamped>,
}

struct Pubs {
    _node: Node,
    arms: Vec<ArmPubs>,
    state: Publisher<StdString>,
    events: Publisher<StdString>,
    joint_names: Vec<String>,
}

fn create<M: Named + serde::Serialize>(
    node: &mut Node,
    name: &str,
    qos: QosProfile,
) -> anyhow::Result<Publisher<M>> {
    let topic = node
        .create_topic(
            &Name::parse(name).map_err(|e| anyhow::anyhow!("{name}: {e}"))?,
            MessageTypeName::new(M::PACKAGE, M::TYPE),
            &qos,
        )
        .map_err(|e| anyhow::anyhow!("creating {name}: {e}"))?;
    node.create_publisher(&topic, Some(qos))
        .map_err(|e| anyhow::anyhow!("publishing {name}: {e}"))
}

impl Pubs {
    fn new(context: &Context, joint_names: Vec<String>) -> anyhow::Result<Self> {
        let mut node = context
            .new_node(
                NodeName::new("/suture", "server").map_err(|e| anyhow::anyhow!("{e}"))?,
                NodeOptions::new().enable_rosout(false),
            )
            .map_err(|e| anyhow::anyhow!("creating the ROS 2 node: {e}"))?;
        let stream = QosProfile::publisher_default()
            .reliability_reliable(WhenFull::Fail)
            .history(History::KeepLast { depth: 4 });
        let latched = QosProfile::publisher_default()
            .durability(Durability::TransientLocal)
            .history(History::KeepLast { depth: 1 });
        // The last 64 events stay for a late subscriber that asks for them (TRANSIENT_LOCAL).
        let events = QosProfile::publisher_default()
            .durability(Durability::TransientLocal)
            .history(History::KeepLast { depth: 64 });
        let mut arms = Vec::with_capacity(ARMS);
        for arm in Arm::ALL {
            let a = arm.as_str();
            arms.push(ArmPubs {
                js: create(
                    &mut node,
                    &format!("/suture/{a}/measured_js"),
                    stream.clone(),
                )?,
                jaw: create(
                    &mut node,
                    &format!("/suture/{a}/jaw/measured_js"),
                    stream.clone(),
                )?,
                cp: create(
                    &mut node,
                    &format!("/suture/{a}/measured_cp"),
                    stream.clone(),
                )?,
            });
        }
        Ok(Self {
            state: create(&mut node, "/suture/task/state", latched)?,
            events: create(&mut node, "/suture/task/events", events)?,
            _node: node,
            arms,
            joint_names,
        })
    }

    /// Publishes one frame. A failed publish (DDS refused one sample) is dropped here and in
    /// [`Self::run`]: the topics are a live view, the next frame follows at the telemetry rate.
    fn frame(&self, t: &Telemetry) {
        for (p, s) in self.arms.iter().zip(&t.arms) {
            let header = Header::now("world");
            let _ = p.js.publish(JointState {
                header: header.clone(),
                name: self.joint_names.clone(),
                position: s.q().to_vec(),
                velocity: s.dq[..s.dof].to_vec(),
                effort: s.tau[..s.dof].to_vec(),
            });
            let _ = p.jaw.publish(JointState {
                header: header.clone(),
                name: vec!["jaw".to_owned()],
                position: vec![s.jaw],
                velocity: Vec::new(),
                effort: Vec::new(),
            });
            let [x, y, z] = s.tip.position_m;
            let [qx, qy, qz, qw] = s.tip.quaternion_xyzw;
            let _ = p.cp.publish(PoseStamped {
                header,
                pose: Pose {
                    position: Point { x, y, z },
                    orientation: Quaternion {
                        x: qx,
                        y: qy,
                        z: qz,
                        w: qw,
                    },
                },
            });
        }
    }

    fn run(self, rx: Receiver<Out>) {
        for out in rx {
            match out {
                Out::Frame(t) => self.frame(&t),
                Out::State(s) => {
                    // As in `frame`.
                    let _ = self.state.publish(StdString { data: s });
                }
                Out::Event(s) => {
                    let _ = self.events.publish(StdString { data: s });
                }
            }
        }
    }
}

fn offer(tx: &SyncSender<Out>, out: Out) -> bool {
    !matches!(tx.try_send(out), Err(TrySendError::Disconnected(_)))
}

impl Graph {
    /// Creates the node and its publishers and starts forwarding the server's telemetry, task
    /// state and events to them.
    ///
    /// # Errors
    /// A topic or publisher cannot be created, or the OS refused the thread.
    pub fn start(context: &Context, state: &AppState) -> anyhow::Result<Self> {
        let names = state
            .control
            .robot
            .joint_names()
            .map(str::to_owned)
            .collect();
        let pubs = Pubs::new(context, names)?;
        let (tx, rx) = sync_channel::<Out>(256);
        std::thread::Builder::new()
            .name("suture-ros2".to_owned())
            .spawn(move || pubs.run(rx))
            .context("starting the ROS 2 publisher thread")?;
        let mut telemetry = state.telemetry.clone();
        let mut status = state.supervisor.status.clone();
        let mut events = state.supervisor.events.subscribe();
        let forward = tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_millis(1000 / RATE_HZ));
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
            let first = serde_json::to_string(&*status.borrow_and_update()).unwrap_or_default();
            if !offer(&tx, Out::State(first)) {
                return;
            }
            let mut last_seq = None;
            loop {
                let alive = tokio::select! {
                    _ = tick.tick() => {
                        let t = *telemetry.borrow_and_update();
                        if last_seq == Some(t.seq) {
                            true
                        } else {
                            last_seq = Some(t.seq);
                            offer(&tx, Out::Frame(Box::new(t)))
                        }
                    }
                    changed = status.changed() => match changed {
                        Ok(()) => {
                            let s = serde_json::to_string(&*status.borrow_and_update()).unwrap_or_default();
                            offer(&tx, Out::State(s))
                        }
                        Err(_) => false,
                    },
                    ev = events.recv() => match ev {
                        Ok(e) => offer(&tx, Out::Event(serde_json::to_string(&e).unwrap_or_default())),
                        Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => true,
                        Err(tokio::sync::broadcast::error::RecvError::Closed) => false,
                    },
                };
                if !alive {
                    break;
                }
            }
        });
        tracing::info!(
            rate_hz = RATE_HZ,
            "publishing the run on the ROS 2 graph under /suture"
        );
        Ok(Self { forward })
    }

    /// Stops forwarding (the thread ends with its channel).
    pub fn stop(self) {
        self.forward.abort();
    }
}
