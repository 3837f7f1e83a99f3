//! What the CRTK node thread and the control loop share: per arm the latest measurement and
//! operating state (written by the node thread), the joint targets (written by the loop), and
//! flags. The loop only ever `try_lock`s (a busy lock keeps last tick's copy, or retries the
//! write next period), so it never waits on the node thread; nothing here is shared with async
//! code.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard};
use std::time::Instant;

use suture_control::{ARMS, MAX_DOF};

/// An arm's CRTK operating state (`crtk_msgs/OperatingState.state`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum OpState {
    /// No `operating_state` received yet.
    #[default]
    Unknown,
    /// `DISABLED`.
    Disabled,
    /// `ENABLED`.
    Enabled,
    /// `PAUSED`.
    Paused,
    /// `FAULT`.
    Fault,
}

impl OpState {
    /// From the message's string (unknown strings are [`OpState::Unknown`]).
    pub fn parse(s: &str) -> Self {
        match s.trim().to_ascii_uppercase().as_str() {
            "DISABLED" => Self::Disabled,
            "ENABLED" => Self::Enabled,
            "PAUSED" => Self::Paused,
            "FAULT" => Self::Fault,
            _ => Self::Unknown,
        }
    }
}

/// One arm as the node thread last heard it (fixed size, `Copy`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Measured {
    /// Joints in the last accepted `measured_js`.
    pub n: usize,
    /// Positions (rad).
    pub q: [f64; MAX_DOF],
    /// Velocities (rad/s; zero when the message had none).
    pub dq: [f64; MAX_DOF],
    /// Efforts (N m; zero when the message had none).
    pub effort: [f64; MAX_DOF],
    /// The jaw (`jaw/measured_js`), once heard.
    pub jaw: Option<f64>,
    /// `measured_js` messages accepted.
    pub received: u64,
    /// When the last one arrived.
    pub last_at: Option<Instant>,
    /// Its header stamp (ns since the epoch).
    pub stamp_ns: i64,
    /// The operating state.
    pub op: OpState,
    /// `is_homed`.
    pub homed: bool,
    /// `is_busy`.
    pub busy: bool,
    /// A fault to report (the arm's FAULT with its reason, a malformed message), as a whole
    /// sentence.
    pub fault: Option<&'static str>,
}

impl Measured {
    pub(crate) const EMPTY: Measured = Measured {
        n: 0,
        q: [0.0; MAX_DOF],
        dq: [0.0; MAX_DOF],
        effort: [0.0; MAX_DOF],
        jaw: None,
        received: 0,
        last_at: None,
        stamp_ns: 0,
        op: OpState::Unknown,
        homed: false,
        busy: false,
        fault: None,
    };
}

/// The loop's joint and jaw targets; `seq[arm]` counts the writes that carried a target for
/// that arm (the node thread publishes `servo_jp` only while it advances).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Targets {
    pub q: [[f64; MAX_DOF]; ARMS],
    pub jaw: [f64; ARMS],
    pub seq: [u64; ARMS],
}

/// The shared part.
#[derive(Debug)]
pub(crate) struct Exchange {
    pub measured: [Mutex<Measured>; ARMS],
    pub targets: Mutex<Targets>,
    /// The loop's brakes (e-stop): nothing is published, and the arms are sent `disable`.
    pub braked: AtomicBool,
    /// The server paused the arms ([`crate::CrtkHandle::pause`]): PAUSED is what they should
    /// report, not a fault, and nothing is published until they are resumed.
    pub paused: AtomicBool,
    /// The node thread runs.
    pub alive: AtomicBool,
    /// Asks the node thread to end.
    pub shutdown: AtomicBool,
    /// `servo_jp` messages published (both arms).
    pub servo_published: AtomicU64,
    /// `measured_js` messages received (both arms).
    pub measured_received: AtomicU64,
    /// The first joint names each arm sent (for the check at start).
    pub first_names: Mutex<[Option<Vec<String>>; ARMS]>,
    /// Per published `servo_jp`, the age of the measurement it followed: publish time minus
    /// the newest `measured_js` stamp (us), and the publish instants (us since start), for the
    /// statistics (bounded).
    pub samples: Mutex<Samples>,
}

/// Bounded timing samples of the node thread.
#[derive(Debug, Default)]
pub(crate) struct Samples {
    pub age_us: Vec<f64>,
    pub publish_us: Vec<f64>,
}

/// At most this many timing samples are kept (a few minutes at 500 Hz).
pub(crate) const MAX_SAMPLES: usize = 200_000;

impl Exchange {
    pub(crate) fn new() -> Self {
        Self {
            measured: [Mutex::new(Measured::EMPTY), Mutex::new(Measured::EMPTY)],
            targets: Mutex::new(Targets {
                q: [[0.0; MAX_DOF]; ARMS],
                jaw: [0.0; ARMS],
                seq: [0; ARMS],
            }),
            braked: AtomicBool::new(false),
            paused: AtomicBool::new(false),
            alive: AtomicBool::new(true),
            shutdown: AtomicBool::new(false),
            servo_published: AtomicU64::new(0),
            measured_received: AtomicU64::new(0),
            first_names: Mutex::new([None, None]),
            samples: Mutex::new(Samples::default()),
        }
    }

    /// Locks a mutex outside the loop (a poisoned one is still usable: plain data).
    pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
        m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// The arm's measurement now (outside the loop).
    pub(crate) fn measured(&self, arm: usize) -> Measured {
        *Self::lock(&self.measured[arm])
    }

    pub(crate) fn is_alive(&self) -> bool {
        self.alive.load(Ordering::Acquire)
    }
}
