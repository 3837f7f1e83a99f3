//! The ROS 2 messages the backend and `--ros2` exchange, as plain serde structs in field order
//! (CDR is positional), with their ROS 2 type names.
//!
//! Only the interfaces this crate uses: `std_msgs/Header`, `sensor_msgs/JointState`,
//! `geometry_msgs/PoseStamped`, `std_msgs/String`, and CRTK's `crtk_msgs/OperatingState` and
//! `crtk_msgs/StringStamped` (github.com/collaborative-robotics/crtk_msgs).

use serde::{Deserialize, Serialize};

/// `builtin_interfaces/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Time {
    /// Seconds since the Unix epoch.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}

impl Time {
    /// The wall clock now (ROS time without simulation).
    pub fn now() -> Self {
        let d = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        Self {
            sec: i32::try_from(d.as_secs()).unwrap_or(i32::MAX),
            nanosec: d.subsec_nanos(),
        }
    }

    /// Nanoseconds since the Unix epoch.
    pub fn nanos(&self) -> i64 {
        i64::from(self.sec) * 1_000_000_000 + i64::from(self.nanosec)
    }
}

/// `std_msgs/Header`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Header {
    /// Acquisition (or command) time.
    pub stamp: Time,
    /// The frame of the data.
    pub frame_id: String,
}

impl Header {
    /// Stamped now, in `frame_id`.
    pub fn now(frame_id: &str) -> Self {
        Self {
            stamp: Time::now(),
            frame_id: frame_id.to_owned(),
        }
    }
}

/// `sensor_msgs/JointState` (rad, rad/s, N m).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct JointState {
    /// Header.
    pub header: Header,
    /// Joint names.
    pub name: Vec<String>,
    /// Positions.
    pub position: Vec<f64>,
    /// Velocities (may be empty).
    pub velocity: Vec<f64>,
    /// Efforts (may be empty).
    pub effort: Vec<f64>,
}

/// `crtk_msgs/OperatingState`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct OperatingState {
    /// Header.
    pub header: Header,
    /// `DISABLED`, `ENABLED`, `PAUSED` or `FAULT`.
    pub state: String,
    /// Whether the arm is homed.
    pub is_homed: bool,
    /// Whether the arm is busy (homing, a state change under way).
    pub is_busy: bool,
}

/// `crtk_msgs/StringStamped` (state commands, an arm's error messages).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct StringStamped {
    /// Header.
    pub header: Header,
    /// The text (`enable`, `disable`, `home`, `pause`, `resume`; or a message).
    pub string: String,
}

/// `std_msgs/String`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct StdString {
    /// The text.
    pub data: String,
}

/// `geometry_msgs/Point` (m).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Point {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

/// `geometry_msgs/Pose`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose {
    /// Position (m).
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}

/// `geometry_msgs/PoseStamped`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseStamped {
    /// Header.
    pub header: Header,
    /// The pose in `header.frame_id`.
    pub pose: Pose,
}

/// ROS 2 package and type name of each message (`sensor_msgs`, `JointState`).
pub trait Named {
    /// Package.
    const PACKAGE: &'static str;
    /// Type.
    const TYPE: &'static str;
}

macro_rules! named {
    ($t:ty, $p:literal, $n:literal) => {
        impl Named for $t {
            const PACKAGE: &'static str = $p;
            const TYPE: &'static str = $n;
        }
    };
}

named!(JointState, "sensor_msgs", "JointState");
named!(OperatingState, "crtk_msgs", "OperatingState");
named!(StringStamped, "crtk_msgs", "StringStamped");
named!(StdString, "std_msgs", "String");
named!(PoseStamped, "geometry_msgs", "PoseStamped");
