//! The `suture-crtk` thread: one ROS 2 node with, per arm, the CRTK subscriptions
//! (`measured_js`, `jaw/measured_js`, the latched `operating_state`, `error`) and publishers
//! (`servo_jp`, `jaw/servo_jp`, `state_command`). It wakes on every arriving sample (mio) and
//! at the `servo_jp` rate; deserialising and serialising (which allocate) happen here, never in
//! the control loop.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, TryRecvError};
use std::time::{Duration, Instant};

use ros2_client::dds::rustdds::mio1::{Events, Interest, Poll, Token};
use ros2_client::qos::{Durability, History, WhenFull};
use ros2_client::{
    Context, MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher, QosProfile,
    Subscription,
};
use suture_control::{ARMS, MAX_DOF};

use crate::exchange::{Exchange, MAX_SAMPLES, OpState};
use crate::msg::{Header, JointState, Named, OperatingState, StringStamped};
use crate::{Error, StateCommand};

/// The QoS of the measurements we read: best effort, newest only (matches a reliable or a
/// best-effort writer).
const SENSOR_QOS: QosProfile = QosProfile::subscription_default();

/// `operating_state`: reliable and TRANSIENT_LOCAL (latched), so a late joiner gets the state.
fn latched_qos() -> QosProfile {
    QosProfile::subscription_default()
        .reliability_reliable(WhenFull::DEFAULT)
        .durability(Durability::TransientLocal)
        .history(History::KeepLast { depth: 1 })
}

/// `servo_jp`: reliable; a full send window drops the sample rather than stall the thread
/// (the next one follows within one period).
fn servo_qos() -> QosProfile {
    QosProfile::publisher_default()
        .reliability_reliable(WhenFull::Fail)
        .history(History::KeepLast { depth: 1 })
}

/// `state_command` and `error`: reliable, a few deep.
fn command_qos() -> QosProfile {
    QosProfile::publisher_default()
        .reliability_reliable(WhenFull::DEFAULT)
        .history(History::KeepLast { depth: 8 })
}

/// Per arm, the entities of one CRTK namespace.
struct ArmIo {
    measured_js: Subscription<JointState>,
    jaw_measured_js: Subscription<JointState>,
    operating_state: Subscription<OperatingState>,
    error: Subscription<StringStamped>,
    servo_jp: Publisher<JointState>,
    jaw_servo_jp: Publisher<JointState>,
    state_command: Publisher<StringStamped>,
}

fn dds<E: std::fmt::Display>(what: &'static str) -> impl Fn(E) -> Error {
    move |e| Error::Dds {
        what,
        detail: e.to_string(),
    }
}

/// Topic `ns/[sub/]base` of message type `M`.
fn topic<M: Named>(
    node: &Node,
    ns: &str,
    base: &str,
    qos: &QosProfile,
) -> Result<ros2_client::dds::rustdds::Topic, Error> {
    let name = Name::parse(&format!("{ns}/{base}")).map_err(|e| Error::Namespace {
        namespace: ns.to_owned(),
        detail: e.to_string(),
    })?;
    node.create_topic(&name, MessageTypeName::new(M::PACKAGE, M::TYPE), qos)
        .map_err(dds("creating a topic"))
}

impl ArmIo {
    fn new(node: &mut Node, ns: &str) -> Result<Self, Error> {
        let latched = latched_qos();
        let servo = servo_qos();
        let command = command_qos();
        let t = topic::<JointState>(node, ns, "measured_js", &SENSOR_QOS)?;
        let measured_js = node
            .create_subscription(&t, Some(SENSOR_QOS))
            .map_err(dds("subscribing measured_js"))?;
        let t = topic::<JointState>(node, ns, "jaw/measured_js", &SENSOR_QOS)?;
        let jaw_measured_js = node
            .create_subscription(&t, Some(SENSOR_QOS))
            .map_err(dds("subscribing jaw/measured_js"))?;
        let t = topic::<OperatingState>(node, ns, "operating_state", &latched)?;
        let operating_state = node
            .create_subscription(&t, Some(latched.clone()))
            .map_err(dds("subscribing operating_state"))?;
        let t = topic::<StringStamped>(node, ns, "error", &command)?;
        let error = node
            .create_subscription(&t, Some(command.clone()))
            .map_err(dds("subscribing error"))?;
        let t = topic::<JointState>(node, ns, "servo_jp", &servo)?;
        let servo_jp = node
            .create_publisher(&t, Some(servo.clone()))
            .map_err(dds("publishing servo_jp"))?;
        let t = topic::<JointState>(node, ns, "jaw/servo_jp", &servo)?;
        let jaw_servo_jp = node
            .create_publisher(&t, Some(servo.clone()))
            .map_err(dds("publishing jaw/servo_jp"))?;
        let t = topic::<StringStamped>(node, ns, "state_command", &command)?;
        let state_command = node
            .create_publisher(&t, Some(command.clone()))
            .map_err(dds("publishing state_command"))?;
        Ok(Self {
            measured_js,
            jaw_measured_js,
            operating_state,
            error,
            servo_jp,
            jaw_servo_jp,
            state_command,
        })
    }
}

/// What the node thread needs.
pub(crate) struct NodeSetup {
    pub context: Context,
    pub namespaces: [String; ARMS],
    pub roles: [&'static str; ARMS],
    pub joint_names: Vec<String>,
    pub rate_hz: f64,
    pub exchange: Arc<Exchange>,
    pub commands: Receiver<(usize, StateCommand)>,
}

/// The node's entities, built on the caller's thread (so a bad namespace is an error at
/// start), then moved onto the node thread.
pub(crate) struct NodeThread {
    _node: Node,
    arms: Vec<ArmIo>,
    poll: Poll,
    setup: NodeSetup,
    interned: HashMap<String, &'static str>,
    last_error: [Option<String>; ARMS],
}

/// The most distinct fault sentences kept for the process's life (each is leaked once so the
/// loop can carry it as `&'static str`); past this, faults share one generic sentence.
const MAX_INTERNED: usize = 64;

impl NodeThread {
    pub(crate) fn new(setup: NodeSetup) -> Result<Self, Error> {
        let mut node = setup
            .context
            .new_node(
                NodeName::new("/suture", "crtk").map_err(dds("naming the node"))?,
                NodeOptions::new().enable_rosout(false),
            )
            .map_err(dds("creating the node"))?;
        let mut arms = Vec::with_capacity(ARMS);
        for ns in &setup.namespaces {
            arms.push(ArmIo::new(&mut node, ns)?);
        }
        let poll = Poll::new().map_err(dds("creating the poll"))?;
        for (a, io) in arms.iter_mut().enumerate() {
            let base = a * 4;
            let reg = poll.registry();
            reg.register(&mut io.measured_js, Token(base), Interest::READABLE)
                .map_err(dds("registering measured_js"))?;
            reg.register(&mut io.jaw_measured_js, Token(base + 1), Interest::READABLE)
                .map_err(dds("registering jaw/measured_js"))?;
            reg.register(&mut io.operating_state, Token(base + 2), Interest::READABLE)
                .map_err(dds("registering operating_state"))?;
            reg.register(&mut io.error, Token(base + 3), Interest::READABLE)
                .map_err(dds("registering error"))?;
        }
        Ok(Self {
            _node: node,
            arms,
            poll,
            setup,
            interned: HashMap::new(),
            last_error: [None, None],
        })
    }

    fn intern(&mut self, s: String) -> &'static str {
        if let Some(v) = self.interned.get(&s) {
            return v;
        }
        if self.interned.len() >= MAX_INTERNED {
            return "an arm reported FAULT (too many distinct faults to name them all)";
        }
        let v: &'static str = Box::leak(s.clone().into_boxed_str());
        self.interned.insert(s, v);
        v
    }

    /// Runs until [`Exchange::shutdown`].
    pub(crate) fn run(mut self) {
        let ex = self.setup.exchange.clone();
        let period = Duration::from_secs_f64(1.0 / self.setup.rate_hz);
        let mut events = Events::with_capacity(32);
        let mut next_publish = Instant::now() + period;
        let mut published_seq = [0u64; ARMS];
        let mut was_braked = false;
        let start = Instant::now();
        while !ex.shutdown.load(Ordering::Acquire) {
            let wait = next_publish
                .saturating_duration_since(Instant::now())
                .min(period);
            if let Err(e) = self.poll.poll(&mut events, Some(wait))
                && e.kind() != std::io::ErrorKind::Interrupted
            {
                tracing::error!(error = %e, "the CRTK node's poll failed; the link is lost");
                break;
            }
            for a in 0..ARMS {
                self.drain(a);
            }
            self.state_commands();
            let braked = ex.braked.load(Ordering::Acquire);
            if braked && !was_braked {
                // The e-stop: the arms are disabled at once, whatever else happens.
                for a in 0..ARMS {
                    self.send_state(a, StateCommand::Disable);
                }
            }
            was_braked = braked;
            let now = Instant::now();
            if now >= next_publish {
                // Paused arms ignore servo commands: none are sent until they are resumed.
                if !braked && !ex.paused.load(Ordering::Acquire) {
                    self.publish_servo(&mut published_seq, start);
                }
                next_publish += period;
                if now > next_publish + period {
                    next_publish = now + period;
                }
            }
        }
        ex.alive.store(false, Ordering::Release);
    }

    fn state_commands(&mut self) {
        loop {
            match self.setup.commands.try_recv() {
                Ok((a, c)) => self.send_state(a, c),
                Err(TryRecvError::Empty) => return,
                Err(TryRecvError::Disconnected) => return,
            }
        }
    }

    fn send_state(&self, arm: usize, c: StateCommand) {
        let msg = StringStamped {
            header: Header::now(""),
            string: c.as_str().to_owned(),
        };
        match self.arms[arm].state_command.publish(msg) {
            Ok(()) => tracing::info!(
                arm = self.setup.roles[arm],
                namespace = %self.setup.namespaces[arm],
                command = c.as_str(),
                "CRTK state_command"
            ),
            Err(e) => tracing::warn!(
                arm = self.setup.roles[arm],
                error = ?e,
                "publishing a CRTK state_command failed"
            ),
        }
    }

    /// Takes everything that arrived for arm `a`.
    fn drain(&mut self, a: usize) {
        let ex = self.setup.exchange.clone();
        while let Ok(Some((m, _))) = self.arms[a].error.take() {
            tracing::warn!(arm = self.setup.roles[a], error = %m.string, "the arm reports an error");
            self.last_error[a] = Some(m.string);
        }
        let mut newest: Option<JointState> = None;
        while let Ok(Some((m, _))) = self.arms[a].measured_js.take() {
            ex.measured_received.fetch_add(1, Ordering::Relaxed);
            newest = Some(m);
        }
        let mut jaw: Option<f64> = None;
        while let Ok(Some((m, _))) = self.arms[a].jaw_measured_js.take() {
            if let Some(&p) = m.position.first() {
                jaw = Some(p);
            }
        }
        let mut op: Option<OperatingState> = None;
        while let Ok(Some((m, _))) = self.arms[a].operating_state.take() {
            op = Some(m);
        }
        let mut fault: Option<Option<&'static str>> = None;
        if let Some(js) = &newest {
            let mut first = Exchange::lock(&ex.first_names);
            if first[a].is_none() {
                first[a] = Some(js.name.clone());
            }
            drop(first);
            let n = self.setup.joint_names.len();
            if js.position.len() != n || (!js.name.is_empty() && js.name != self.setup.joint_names)
            {
                let s = format!(
                    "{} arm {}: measured_js has joints {:?}, the robot model has {:?}",
                    self.setup.roles[a], self.setup.namespaces[a], js.name, self.setup.joint_names
                );
                fault = Some(Some(self.intern(s)));
                newest = None;
            }
        }
        let op_fault = op.as_ref().and_then(|o| {
            (OpState::parse(&o.state) == OpState::Fault).then(|| {
                let reason = self.last_error[a]
                    .clone()
                    .unwrap_or_else(|| "no reason given".to_owned());
                format!(
                    "{} arm {} reported FAULT: {reason}",
                    self.setup.roles[a], self.setup.namespaces[a]
                )
            })
        });
        let op_fault = op_fault.map(|s| self.intern(s));
        let mut m = Exchange::lock(&ex.measured[a]);
        if let Some(js) = newest {
            let n = js.position.len().min(MAX_DOF);
            m.n = n;
            m.q[..n].copy_from_slice(&js.position[..n]);
            m.dq = [0.0; MAX_DOF];
            if js.velocity.len() >= n {
                m.dq[..n].copy_from_slice(&js.velocity[..n]);
            }
            m.effort = [0.0; MAX_DOF];
            if js.effort.len() >= n {
                m.effort[..n].copy_from_slice(&js.effort[..n]);
            }
            m.received += 1;
            m.last_at = Some(Instant::now());
            m.stamp_ns = js.header.stamp.nanos();
            if m.fault.is_some() && m.op != OpState::Fault {
                // A well-formed message again clears a malformed one's fault.
                m.fault = None;
            }
        }
        if let Some(j) = jaw {
            m.jaw = Some(j);
        }
        if let Some(o) = op {
            m.op = OpState::parse(&o.state);
            m.homed = o.is_homed;
            m.busy = o.is_busy;
            m.fault = op_fault;
            if m.op != OpState::Fault {
                self.last_error[a] = None;
            }
        }
        if let Some(f) = fault {
            m.fault = f;
        }
    }

    fn publish_servo(&mut self, published_seq: &mut [u64; ARMS], start: Instant) {
        let ex = self.setup.exchange.clone();
        let targets = *Exchange::lock(&ex.targets);
        let n = self.setup.joint_names.len();
        let mut newest_stamp = i64::MIN;
        let mut any = false;
        for (a, published) in published_seq.iter_mut().enumerate() {
            if targets.seq[a] == *published {
                continue;
            }
            let m = ex.measured(a);
            *published = targets.seq[a];
            if m.op != OpState::Enabled {
                // A target written while the arm could not follow is dropped, never sent later:
                // the arm may have moved (homing) in between.
                continue;
            }
            newest_stamp = newest_stamp.max(m.stamp_ns);
            let header = Header::now("");
            let msg = JointState {
                header: header.clone(),
                name: self.setup.joint_names.clone(),
                position: targets.q[a][..n].to_vec(),
                velocity: Vec::new(),
                effort: Vec::new(),
            };
            if self.arms[a].servo_jp.publish(msg).is_ok() {
                ex.servo_published.fetch_add(1, Ordering::Relaxed);
                any = true;
            }
            let jaw = JointState {
                header,
                name: vec!["jaw".to_owned()],
                position: vec![targets.jaw[a]],
                velocity: Vec::new(),
                effort: Vec::new(),
            };
            // The jaw goes out beside the joints; a jaw sample the DDS writer refuses is
            // superseded by the next period's, as a refused joint sample is (counted above).
            let _ = self.arms[a].jaw_servo_jp.publish(jaw);
        }
        if any {
            let now_ns = crate::msg::Time::now().nanos();
            let mut s = Exchange::lock(&ex.samples);
            if s.age_us.len() < MAX_SAMPLES {
                if newest_stamp > 0 {
                    s.age_us.push((now_ns - newest_stamp) as f64 / 1e3);
                }
                s.publish_us.push(start.elapsed().as_secs_f64() * 1e6);
            }
        }
    }
}
