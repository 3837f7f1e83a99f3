"""ROS 2 message types for Eclipse Cyclone DDS (Python), with the names rmw gives them on the wire.

Each ROS 2 interface `pkg/msg/Name` is the DDS type `pkg::msg::dds_::Name_` on topic `rt/<name>`;
CDR is positional, so the fields below are in the order of the .msg files (std_msgs, sensor_msgs,
geometry_msgs, crtk_msgs).
"""
from dataclasses import dataclass, field

from cyclonedds.core import Policy, Qos
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float64, int32, sequence, uint32
from cyclonedds.util import duration


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    header: Header = field(default_factory=Header)
    name: sequence[str] = field(default_factory=list)
    position: sequence[float64] = field(default_factory=list)
    velocity: sequence[float64] = field(default_factory=list)
    effort: sequence[float64] = field(default_factory=list)


@dataclass
class OperatingState(IdlStruct, typename="crtk_msgs::msg::dds_::OperatingState_"):
    header: Header = field(default_factory=Header)
    state: str = "DISABLED"
    is_homed: bool = False
    is_busy: bool = False


@dataclass
class StringStamped(IdlStruct, typename="crtk_msgs::msg::dds_::StringStamped_"):
    header: Header = field(default_factory=Header)
    string: str = ""


@dataclass
class String(IdlStruct, typename="std_msgs::msg::dds_::String_"):
    data: str = ""


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)


def stamp_now(t_ns=None):
    import time

    t = time.time_ns() if t_ns is None else t_ns
    return Time(sec=t // 1_000_000_000, nanosec=t % 1_000_000_000)


def stamp_ns(s):
    return s.sec * 1_000_000_000 + s.nanosec


RELIABLE = Policy.Reliability.Reliable(duration(milliseconds=100))
BEST_EFFORT = Policy.Reliability.BestEffort
# What ROS 2 calls "sensor data" (the server reads measured_js so) and the rest.
SENSOR_QOS = Qos(BEST_EFFORT, Policy.Durability.Volatile, Policy.History.KeepLast(1))
RELIABLE_QOS = Qos(RELIABLE, Policy.Durability.Volatile, Policy.History.KeepLast(8))
LATCHED_QOS = Qos(RELIABLE, Policy.Durability.TransientLocal, Policy.History.KeepLast(1))
# The server's event log: the last 64 kept for a late subscriber.
EVENTS_QOS = Qos(RELIABLE, Policy.Durability.TransientLocal, Policy.History.KeepLast(64))
