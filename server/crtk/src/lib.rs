//! A [`RobotBackend`](suture_control::RobotBackend) for two arms that speak CRTK over ROS 2
//! DDS (the da Vinci Research Kit and other surgical research arms), with no ROS installation:
//! `ros2-client` on RustDDS, pure Rust.
//!
//! What it is for: driving real (or a ROS simulator's) arms from the suture control loop. Per
//! arm a CRTK namespace (`/PSM1`); the crate subscribes `measured_js`
//! (`sensor_msgs/msg/JointState`), `jaw/measured_js`, the latched `operating_state`
//! (`crtk_msgs/msg/OperatingState`, TRANSIENT_LOCAL) and `error` (`crtk_msgs/msg/StringStamped`,
//! the dVRK's fault messages), and publishes `servo_jp` (RELIABLE) and `jaw/servo_jp` at the
//! CRTK rate while the loop drives the arms, and `state_command` (`enable`, `disable`, `home`,
//! `pause`, `resume`). What it deliberately is not: a ROS client library (no services, actions
//! or parameters), a trajectory generator (the loop samples its own trajectory; the arm gets
//! the newest target at the CRTK rate), or a simulator (no [`Scene`](suture_control::Scene):
//! the server's success checks are the joint-settle checks).
//!
//! Threads: [`connect`] starts one node thread (`suture-crtk`) that owns every DDS entity,
//! deserialises, serialises and publishes; [`CrtkArms`] (moved into the loop) and the thread
//! share fixed-size snapshots behind mutexes the loop only ever `try_lock`s, so a tick never
//! allocates, blocks or waits on DDS. [`CrtkHandle`] is the server's side: enable and home,
//! disable, each waiting with a timeout for the matching operating state.
//!
//! Safety: every target the loop hands over has passed its joint-limit, velocity and clearance
//! checks, and [`CrtkArms`] checks the position limits again before anything is published.
//! Each tick's read faults (the loop abandons the running motion, [`suture_control::FailReason::Robot`]
//! with the arm's words) when an arm reports FAULT (with its last `error` message), sends no
//! `measured_js` for longer than the watchdog (default [`WATCHDOG`]), measures joints outside
//! the model's limits, or is not ENABLED while a motion drives it. The loop's brakes (the
//! e-stop) stop the `servo_jp` stream and send `disable` to both arms within one node cycle.
//!
//! ```no_run
//! use std::sync::Arc;
//! use suture_control::{ControlConfig, spawn};
//! use suture_crtk::{CrtkConfig, connect};
//!
//! let plan = suture_planner::Plan::default_plan();
//! let robot = Arc::new(suture_kinematics::Robot::builtin(&plan.cell.robot)?);
//! let config = CrtkConfig::new(["/PSM1".to_owned(), "/PSM2".to_owned()]);
//! let context = suture_crtk::context(config.domain_id)?;
//! let (arms, handle) = connect(&context, robot, &plan, &config)?;
//! let (_loop, _outputs, _thread) = spawn(Box::new(arms), ControlConfig::default())?;
//! handle.enable_and_home(config.enable_timeout, config.home_timeout)?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![deny(missing_docs)]

mod backend;
mod exchange;
pub mod msg;
mod node;

use std::sync::Arc;
use std::time::{Duration, Instant};

pub use backend::{ArmStatus, CrtkArms, CrtkHandle, ServoStats};
pub use exchange::OpState;
/// The ROS 2 client library this crate speaks through (for `--ros2`'s publishers on the same
/// DDS participant).
pub use ros2_client;
use suture_control::{ARMS, MAX_DOF};
use suture_kinematics::Robot;
use suture_planner::{Arm, Plan};

/// Default `measured_js` watchdog: an arm silent for longer faults the running motion.
pub const WATCHDOG: Duration = Duration::from_millis(50);
/// Default tolerance on the measured joints' limits (rad): how far past a limit a real arm's
/// `measured_js` may report a joint (its tracking error while it holds a target on the limit)
/// before the backend faults; a prismatic joint's is this times
/// `suture_kinematics::PRISMATIC_M_PER_RAD` (1 mm of a PSM's insertion). Commanded targets get
/// none.
pub const LIMIT_TOLERANCE_RAD: f64 = 0.01;
/// Default `servo_jp` rate (Hz).
pub const DEFAULT_RATE_HZ: f64 = 500.0;

/// Errors of the CRTK backend.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A DDS entity could not be created (or the participant failed).
    #[error("ROS 2 / DDS: {what}: {detail}")]
    Dds {
        /// What was being done.
        what: &'static str,
        /// The library's message.
        detail: String,
    },
    /// A namespace that is not a ROS 2 name.
    #[error("{namespace:?} is not a ROS 2 namespace: {detail}")]
    Namespace {
        /// The namespace.
        namespace: String,
        /// Why.
        detail: String,
    },
    /// Bad settings (a rate, a namespace list).
    #[error("{0}")]
    Config(&'static str),
    /// The robot model has more joints than the loop's buffers.
    #[error("the robot model has {dof} joints, at most {} are supported", MAX_DOF)]
    TooManyJoints {
        /// Its joints.
        dof: usize,
    },
    /// No `measured_js` arrived from an arm at start.
    #[error(
        "no measured_js from the {arm} arm on {namespace}/measured_js within {timeout_ms} ms (is the arm running, on ROS domain {domain_id}?)"
    )]
    NoMeasurement {
        /// The arm's role.
        arm: &'static str,
        /// Its namespace.
        namespace: String,
        /// The ROS domain.
        domain_id: u16,
        /// How long we waited.
        timeout_ms: u64,
    },
    /// The arm's joints are not the plan's robot model's.
    #[error(
        "the {arm} arm on {namespace} has joints {got:?}, the plan's robot model {robot} has {expected:?}: joint counts and names must match (start the server with `--plan` of a plan whose cell.robot has the arm's joints; `suture plan default --robot dvrk-psm` for a dVRK PSM)"
    )]
    JointMismatch {
        /// The arm's role.
        arm: &'static str,
        /// Its namespace.
        namespace: String,
        /// The model's name.
        robot: String,
        /// The model's joint names.
        expected: Vec<String>,
        /// What the arm sent.
        got: Vec<String>,
    },
    /// An arm did not reach the awaited operating state in time.
    #[error("the {arm} arm on {namespace} did not become {awaited} within {timeout_ms} ms (state {state:?}, homed {is_homed}{})", fault.as_ref().map(|f| format!("; {f}")).unwrap_or_default())]
    StateTimeout {
        /// The arm's role.
        arm: &'static str,
        /// Its namespace.
        namespace: String,
        /// What was awaited.
        awaited: &'static str,
        /// The state it was in.
        state: OpState,
        /// Whether it was homed.
        is_homed: bool,
        /// How long we waited.
        timeout_ms: u64,
        /// The fault it reported, if any.
        fault: Option<String>,
    },
    /// The node thread has ended.
    #[error("the CRTK node thread has ended")]
    NodeGone,
}

/// `Result` of this crate.
pub type Result<T> = std::result::Result<T, Error>;

/// A CRTK `state_command`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StateCommand {
    /// `enable`.
    Enable,
    /// `disable`.
    Disable,
    /// `home`.
    Home,
    /// `pause`.
    Pause,
    /// `resume`.
    Resume,
}

impl StateCommand {
    /// The command's string on the wire.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Enable => "enable",
            Self::Disable => "disable",
            Self::Home => "home",
            Self::Pause => "pause",
            Self::Resume => "resume",
        }
    }
}

/// Settings of the CRTK backend.
#[derive(Debug, Clone, PartialEq)]
pub struct CrtkConfig {
    /// Per arm (primary, secondary), the CRTK namespace (`/PSM1`).
    pub namespaces: [String; ARMS],
    /// The ROS domain (`ROS_DOMAIN_ID`).
    pub domain_id: u16,
    /// `servo_jp` rate (Hz).
    pub rate_hz: f64,
    /// `measured_js` watchdog.
    pub watchdog: Duration,
    /// How far past a joint limit `measured_js` may lie before it faults (rad, >= 0).
    pub limit_tolerance_rad: f64,
    /// How long [`connect`] waits for each arm's first `measured_js`.
    pub connect_timeout: Duration,
    /// How long `enable` may take.
    pub enable_timeout: Duration,
    /// How long `home` may take.
    pub home_timeout: Duration,
    /// How long `disable` may take.
    pub disable_timeout: Duration,
}

impl CrtkConfig {
    /// Defaults for two namespaces: domain 0, [`DEFAULT_RATE_HZ`], [`WATCHDOG`], 10 s to
    /// connect, 5 s to enable or disable, 60 s to home.
    pub fn new(namespaces: [String; ARMS]) -> Self {
        Self {
            namespaces,
            domain_id: 0,
            rate_hz: DEFAULT_RATE_HZ,
            watchdog: WATCHDOG,
            limit_tolerance_rad: LIMIT_TOLERANCE_RAD,
            connect_timeout: Duration::from_secs(10),
            enable_timeout: Duration::from_secs(5),
            home_timeout: Duration::from_secs(60),
            disable_timeout: Duration::from_secs(5),
        }
    }

    /// Parses `primary=/NS1,secondary=/NS2` (either order).
    ///
    /// # Errors
    /// [`Error::Config`] for another shape, a missing arm or a namespace without a leading `/`.
    pub fn parse_namespaces(s: &str) -> Result<[String; ARMS]> {
        let mut out: [Option<String>; ARMS] = [None, None];
        for part in s.split(',') {
            let (k, v) = part
                .split_once('=')
                .ok_or(Error::Config("--crtk wants primary=/NS1,secondary=/NS2"))?;
            let slot = match k.trim() {
                "primary" => 0,
                "secondary" => 1,
                _ => return Err(Error::Config("--crtk names the arms primary and secondary")),
            };
            let v = v.trim().trim_end_matches('/');
            if !v.starts_with('/') || v.len() < 2 {
                return Err(Error::Config(
                    "--crtk namespaces are absolute ROS 2 names (/PSM1)",
                ));
            }
            out[slot] = Some(v.to_owned());
        }
        match out {
            [Some(a), Some(b)] => Ok([a, b]),
            _ => Err(Error::Config(
                "--crtk needs both arms: primary=/NS1,secondary=/NS2",
            )),
        }
    }
}

/// A ROS 2 context (one DDS participant) on `domain_id`, for [`connect`] and any other
/// publishers of the process.
///
/// # Errors
/// [`Error::Dds`] when the participant cannot be created.
pub fn context(domain_id: u16) -> Result<ros2_client::Context> {
    ros2_client::Context::with_options(ros2_client::ContextOptions::new().domain_id(domain_id))
        .map_err(|e| Error::Dds {
            what: "creating the DDS participant",
            detail: e.to_string(),
        })
}

/// Connects to both arms: creates the node and its topics, starts the node thread, waits for
/// each arm's first `measured_js` and checks its joints against `robot` (count and names).
/// The arms' base poses are the plan's cell (`world_from_base`, for the tip poses of the
/// telemetry).
///
/// # Errors
/// [`Error::Config`] for a bad rate, [`Error::Namespace`], [`Error::Dds`],
/// [`Error::NoMeasurement`] when an arm is silent, [`Error::JointMismatch`].
pub fn connect(
    context: &ros2_client::Context,
    robot: Arc<Robot>,
    plan: &Plan,
    config: &CrtkConfig,
) -> Result<(CrtkArms, CrtkHandle)> {
    if !(config.rate_hz.is_finite() && config.rate_hz > 0.0 && config.rate_hz <= 1000.0) {
        return Err(Error::Config("--crtk-rate must be in (0, 1000] Hz"));
    }
    if robot.dof() > MAX_DOF {
        return Err(Error::TooManyJoints { dof: robot.dof() });
    }
    let roles = [Arm::Primary.as_str(), Arm::Secondary.as_str()];
    let joint_names: Vec<String> = robot.joint_names().map(str::to_owned).collect();
    let exchange = Arc::new(exchange::Exchange::new());
    let (tx, rx) = std::sync::mpsc::channel();
    let node = node::NodeThread::new(node::NodeSetup {
        context: context.clone(),
        namespaces: config.namespaces.clone(),
        roles,
        joint_names: joint_names.clone(),
        rate_hz: config.rate_hz,
        exchange: exchange.clone(),
        commands: rx,
    })?;
    std::thread::Builder::new()
        .name("suture-crtk".to_owned())
        .spawn(move || node.run())
        .map_err(|e| Error::Dds {
            what: "starting the CRTK node thread",
            detail: e.to_string(),
        })?;
    let handle = CrtkHandle {
        exchange: exchange.clone(),
        commands: tx,
        namespaces: config.namespaces.clone(),
        roles,
    };
    let until = Instant::now() + config.connect_timeout;
    for (a, role) in roles.iter().enumerate() {
        loop {
            let first = exchange::Exchange::lock(&exchange.first_names)[a].clone();
            if let Some(got) = first {
                if got != joint_names {
                    handle.shutdown();
                    return Err(Error::JointMismatch {
                        arm: role,
                        namespace: config.namespaces[a].clone(),
                        robot: robot.name().to_owned(),
                        expected: joint_names,
                        got,
                    });
                }
                if exchange.measured(a).received > 0 {
                    break;
                }
            }
            if Instant::now() >= until {
                handle.shutdown();
                return Err(Error::NoMeasurement {
                    arm: role,
                    namespace: config.namespaces[a].clone(),
                    domain_id: config.domain_id,
                    timeout_ms: u64::try_from(config.connect_timeout.as_millis())
                        .unwrap_or(u64::MAX),
                });
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    let world_from_base = [
        plan.cell.base(Arm::Primary).to_isometry(),
        plan.cell.base(Arm::Secondary).to_isometry(),
    ];
    let sentences = [
        backend::Sentences::new(
            roles[0],
            &config.namespaces[0],
            config.watchdog,
            config.limit_tolerance_rad,
        ),
        backend::Sentences::new(
            roles[1],
            &config.namespaces[1],
            config.watchdog,
            config.limit_tolerance_rad,
        ),
    ];
    let arms = CrtkArms::new(
        robot,
        exchange,
        world_from_base,
        (config.watchdog, config.limit_tolerance_rad),
        sentences,
    )?;
    tracing::info!(
        primary = %config.namespaces[0],
        secondary = %config.namespaces[1],
        domain_id = config.domain_id,
        rate_hz = config.rate_hz,
        "connected to the CRTK arms"
    );
    Ok((arms, handle))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_crtk_flag_names_both_arms() {
        assert_eq!(
            CrtkConfig::parse_namespaces("primary=/PSM1,secondary=/PSM2/").unwrap(),
            ["/PSM1".to_owned(), "/PSM2".to_owned()]
        );
        assert_eq!(
            CrtkConfig::parse_namespaces("secondary=/b, primary=/a").unwrap(),
            ["/a".to_owned(), "/b".to_owned()]
        );
        for bad in [
            "primary=/a",
            "primary=a,secondary=/b",
            "left=/a,right=/b",
            "/a,/b",
        ] {
            assert!(CrtkConfig::parse_namespaces(bad).is_err(), "{bad}");
        }
        assert_eq!(OpState::parse("enabled"), OpState::Enabled);
        assert_eq!(OpState::parse("FAULT"), OpState::Fault);
        assert_eq!(OpState::parse("?"), OpState::Unknown);
    }
}
