//! The recording schema (SPEC §7): topic names, `ros2msg` schema texts, and the CDR encoders
//! for the messages our writer produces.
//!
//! The standard definitions (`sensor_msgs/msg/JointState`, `geometry_msgs/msg/PoseStamped`,
//! `geometry_msgs/msg/WrenchStamped`) have the same fields, in the same order, as ROS 2's
//! `.msg` files, with dependencies concatenated the way rosbag2 writes them, so Foxglove,
//! `ros2 bag` and `mcap-ros2-support` decode them. The `suture_msgs` types are ours.

use crate::cdr::CdrWriter;

const SEP: &str =
    "================================================================================\n";

/// `std_msgs/Header` and its dependency, as appended to schemas that use a header.
fn header_deps() -> String {
    format!(
        "{SEP}MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n\
         {SEP}MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
    )
}

/// `sensor_msgs/msg/JointState`.
pub fn joint_state_schema() -> String {
    format!(
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n\
         float64[] effort\n{}",
        header_deps()
    )
}

fn pose_deps() -> String {
    format!(
        "{SEP}MSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n\
         {SEP}MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n\
         {SEP}MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
    )
}

/// `geometry_msgs/msg/PoseStamped`.
pub fn pose_stamped_schema() -> String {
    format!(
        "std_msgs/Header header\nPose pose\n{}{}",
        header_deps(),
        pose_deps()
    )
}

/// `geometry_msgs/msg/WrenchStamped`.
pub fn wrench_stamped_schema() -> String {
    format!(
        "std_msgs/Header header\nWrench wrench\n{}{SEP}MSG: geometry_msgs/Wrench\n\
         Vector3 force\nVector3 torque\n{SEP}MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\n\
         float64 z\n",
        header_deps()
    )
}

/// `suture_msgs/msg/PrimitiveEvent` (ours).
pub fn primitive_event_schema() -> String {
    format!(
        "# A motion primitive starts, ends or is aborted on one arm.\n\
         uint8 EVENT_START=0\nuint8 EVENT_END=1\nuint8 EVENT_ABORT=2\n\
         builtin_interfaces/Time stamp\nstring primitive\nstring arm\nuint8 event\n\
         int32 stitch_index\n# Condition of the primitive (targets, via points) as JSON text.\n\
         string condition_json\n{SEP}MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
    )
}

/// `suture_msgs/msg/TaskTransition` (ours).
pub fn task_transition_schema() -> String {
    format!(
        "builtin_interfaces/Time stamp\nstring from_state\nstring to_state\nstring event\n\
         int32 stitch_index\n{SEP}MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
    )
}

/// `suture_msgs/msg/TeleopInput` (ours): the operator's commanded tip pose, jaw and clutch.
pub fn teleop_input_schema() -> String {
    format!(
        "std_msgs/Header header\ngeometry_msgs/Pose target\nfloat64 jaw\nbool clutch\n{}{}",
        header_deps(),
        pose_deps()
    )
}

/// `tf2_msgs/msg/TFMessage`: `geometry_msgs/TransformStamped[] transforms` and its
/// dependencies, as rosbag2 writes them.
pub fn tf_message_schema() -> String {
    format!(
        "geometry_msgs/TransformStamped[] transforms\n\
         {SEP}MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\n\
         Transform transform\n{}{SEP}MSG: geometry_msgs/Transform\nVector3 translation\n\
         Quaternion rotation\n{SEP}MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n\
         {SEP}MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
        header_deps()
    )
}

/// `suture_msgs/msg/ArmCosts` (ours): per arm the manipulability, the haptic cost and the force
/// cue, as `WS /api/v1/stream` and the live Foxglove `/suture/cost` carry them.
pub fn arm_costs_schema() -> String {
    format!(
        "# Per arm: manipulability mu (20), cost H (23) as h, linear force cue (24) in N, base axes,\n\
         # and the blend weight w (33) of a learned motion. NaN where there is none.\n\
         builtin_interfaces/Time stamp\nArmCost primary\nArmCost secondary\n\
         {SEP}MSG: suture_msgs/ArmCost\nfloat64 mu\nfloat64 h\nfloat64[3] force_cue\nfloat64 blend_w\n\
         {SEP}MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
    )
}

/// `std_msgs/msg/String`.
pub fn string_schema() -> String {
    "string data\n".to_owned()
}

/// Schema names.
pub mod types {
    /// Joint states.
    pub const JOINT_STATE: &str = "sensor_msgs/msg/JointState";
    /// Poses.
    pub const POSE_STAMPED: &str = "geometry_msgs/msg/PoseStamped";
    /// Wrenches.
    pub const WRENCH_STAMPED: &str = "geometry_msgs/msg/WrenchStamped";
    /// Primitive events.
    pub const PRIMITIVE_EVENT: &str = "suture_msgs/msg/PrimitiveEvent";
    /// Task transitions.
    pub const TASK_TRANSITION: &str = "suture_msgs/msg/TaskTransition";
    /// Teleop input.
    pub const TELEOP_INPUT: &str = "suture_msgs/msg/TeleopInput";
    /// Transforms (`/tf`).
    pub const TF_MESSAGE: &str = "tf2_msgs/msg/TFMessage";
    /// Text (`/robot_description`).
    pub const STRING: &str = "std_msgs/msg/String";
    /// Per-arm cost (`/suture/cost`).
    pub const ARM_COSTS: &str = "suture_msgs/msg/ArmCosts";
}

/// One of the two arms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Arm {
    /// The primary arm.
    Primary,
    /// The secondary arm.
    Secondary,
}

impl Arm {
    /// Both arms.
    pub const ALL: [Arm; 2] = [Arm::Primary, Arm::Secondary];

    /// `primary` / `secondary`.
    pub fn as_str(self) -> &'static str {
        match self {
            Arm::Primary => "primary",
            Arm::Secondary => "secondary",
        }
    }

    /// Parses `primary` / `secondary`.
    pub fn parse(s: &str) -> Option<Arm> {
        match s {
            "primary" => Some(Arm::Primary),
            "secondary" => Some(Arm::Secondary),
            _ => None,
        }
    }
}

/// Per-arm topics, in the order the recorder registers them.
pub mod topics {
    /// `/suture/primitive`.
    pub const PRIMITIVE: &str = "/suture/primitive";
    /// `/suture/task`.
    pub const TASK: &str = "/suture/task";
    /// `/tf`: every link's transform from its parent, at the recording rate.
    pub const TF: &str = "/tf";
    /// `/robot_description`: the URDF, once at the start (transient-local, i.e. latched).
    pub const ROBOT_DESCRIPTION: &str = "/robot_description";
    /// `/suture/cost`: both arms' mu, H and force cue, at the recording rate.
    pub const COST: &str = "/suture/cost";
    /// Suffixes of the per-arm frame topics (`/<arm>/<suffix>`).
    pub const ARM_SUFFIXES: [&str; 7] = [
        "joint_states",
        "flange_pose",
        "tip_pose",
        "wrench_estimated",
        "wrench_sensor",
        "jaw",
        "tool_motors",
    ];
}

/// A rigid pose: position (m) and unit quaternion (x, y, z, w), in the arm's base frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose {
    /// Position, metres.
    pub position: [f64; 3],
    /// Orientation quaternion `[x, y, z, w]`.
    pub orientation: [f64; 4],
}

impl Pose {
    /// The identity pose.
    pub const IDENTITY: Pose = Pose {
        position: [0.0; 3],
        orientation: [0.0, 0.0, 0.0, 1.0],
    };
}

/// One control-loop sample of one arm. Slices are borrowed so the control loop can record from
/// its own buffers without allocating.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    /// Which arm.
    pub arm: Arm,
    /// Sample time, nanoseconds since the Unix epoch.
    pub t_ns: u64,
    /// Joint names (length n).
    pub joint_names: &'a [String],
    /// Joint positions, rad or m (length n).
    pub q: &'a [f64],
    /// Joint velocities (length n).
    pub dq: &'a [f64],
    /// Joint torques, N·m or N (length n).
    pub tau: &'a [f64],
    /// Flange (7-DOF arm end-effector) pose in the cell's world frame (`/tf` has world ->
    /// each arm's base), as the server records it.
    pub flange: Pose,
    /// Tool-tip (10-DOF end-effector) pose in the cell's world frame, as the server records it.
    pub tip: Pose,
    /// Estimated wrench at the tip `[fx, fy, fz, tx, ty, tz]`, N and N·m.
    pub wrench_estimated: [f64; 6],
    /// Measured wrench (force/torque sensor), same layout.
    pub wrench_sensor: [f64; 6],
    /// Jaw opening angle, rad.
    pub jaw: f64,
    /// Tool motor angles, rad (any length).
    pub tool_motors: &'a [f64],
}

/// Encodes a `sensor_msgs/msg/JointState`.
pub fn encode_joint_state(
    buf: Vec<u8>,
    t_ns: u64,
    frame_id: &str,
    names: &[String],
    position: &[f64],
    velocity: &[f64],
    effort: &[f64],
) -> Vec<u8> {
    let mut w = CdrWriter::new(buf);
    w.header(t_ns, frame_id)
        .string_seq(names)
        .f64_seq(position)
        .f64_seq(velocity)
        .f64_seq(effort);
    w.finish()
}

/// Encodes a `geometry_msgs/msg/PoseStamped`.
pub fn encode_pose_stamped(buf: Vec<u8>, t_ns: u64, frame_id: &str, pose: &Pose) -> Vec<u8> {
    let mut w = CdrWriter::new(buf);
    w.header(t_ns, frame_id);
    write_pose(&mut w, pose);
    w.finish()
}

fn write_pose(w: &mut CdrWriter, pose: &Pose) {
    for v in pose.position.iter().chain(pose.orientation.iter()) {
        w.f64(*v);
    }
}

/// Encodes a `geometry_msgs/msg/WrenchStamped` from `[fx, fy, fz, tx, ty, tz]`.
pub fn encode_wrench_stamped(
    buf: Vec<u8>,
    t_ns: u64,
    frame_id: &str,
    wrench: &[f64; 6],
) -> Vec<u8> {
    let mut w = CdrWriter::new(buf);
    w.header(t_ns, frame_id);
    for v in wrench {
        w.f64(*v);
    }
    w.finish()
}

/// One transform of a `/tf` message: `parent_from_child` (the child frame's origin and
/// orientation in the parent frame), metres and a unit quaternion `[x, y, z, w]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameTransform<'a> {
    /// Parent frame (`header.frame_id`).
    pub parent: &'a str,
    /// Child frame (`child_frame_id`).
    pub child: &'a str,
    /// Translation, metres.
    pub translation: [f64; 3],
    /// Rotation quaternion `[x, y, z, w]`.
    pub rotation: [f64; 4],
}

/// Encodes a `tf2_msgs/msg/TFMessage`: every transform stamped `t_ns`.
pub fn encode_tf_message(buf: Vec<u8>, t_ns: u64, transforms: &[FrameTransform<'_>]) -> Vec<u8> {
    let mut w = CdrWriter::new(buf);
    w.u32(u32::try_from(transforms.len()).unwrap_or(u32::MAX));
    for t in transforms {
        w.header(t_ns, t.parent).string(t.child);
        for v in t.translation.iter().chain(t.rotation.iter()) {
            w.f64(*v);
        }
    }
    w.finish()
}

/// One arm's cost terms on `/suture/cost`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmCost {
    /// Manipulability `mu` (20).
    pub mu: f64,
    /// Haptic cost `H` (23).
    pub h: f64,
    /// Linear force cue (24), N, base axes.
    pub force_cue: [f64; 3],
    /// Blend weight w (33) of the learned motion (NaN when the arm runs none).
    pub blend_w: f64,
}

/// Encodes a `suture_msgs/msg/ArmCosts` (primary, secondary).
pub fn encode_arm_costs(buf: Vec<u8>, t_ns: u64, costs: &[ArmCost; 2]) -> Vec<u8> {
    let mut w = CdrWriter::new(buf);
    w.time(t_ns);
    for c in costs {
        w.f64(c.mu).f64(c.h);
        for v in c.force_cue {
            w.f64(v);
        }
        w.f64(c.blend_w);
    }
    w.finish()
}

/// Encodes a `std_msgs/msg/String`.
pub fn encode_string(buf: Vec<u8>, data: &str) -> Vec<u8> {
    let mut w = CdrWriter::new(buf);
    w.string(data);
    w.finish()
}

/// What happened to a primitive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PrimitiveEventKind {
    /// It started.
    Start = 0,
    /// It ended normally.
    End = 1,
    /// It was aborted (the export drops the episode and counts it).
    Abort = 2,
}

impl PrimitiveEventKind {
    /// From the wire value.
    pub fn from_u8(v: u8) -> Option<Self> {
        match v {
            0 => Some(Self::Start),
            1 => Some(Self::End),
            2 => Some(Self::Abort),
            _ => None,
        }
    }
}

/// A primitive segment event on `/suture/primitive`.
#[derive(Debug, Clone, PartialEq)]
pub struct PrimitiveEvent {
    /// Time, ns since the epoch.
    pub t_ns: u64,
    /// Primitive name (`approach`, `bite`, ...).
    pub primitive: String,
    /// Arm.
    pub arm: Arm,
    /// Start / end / abort.
    pub kind: PrimitiveEventKind,
    /// Stitch index.
    pub stitch_index: i32,
    /// Condition as JSON text (an object; its numeric fields become `cond_<name>` columns).
    pub condition_json: String,
}

/// Encodes a `suture_msgs/msg/PrimitiveEvent`.
pub fn encode_primitive_event(buf: Vec<u8>, ev: &PrimitiveEvent) -> Vec<u8> {
    let mut w = CdrWriter::new(buf);
    w.time(ev.t_ns)
        .string(&ev.primitive)
        .string(ev.arm.as_str())
        .u8(ev.kind as u8)
        .i32(ev.stitch_index)
        .string(&ev.condition_json);
    w.finish()
}

/// A task state-machine transition on `/suture/task`.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskTransition {
    /// Time, ns since the epoch.
    pub t_ns: u64,
    /// State before.
    pub from_state: String,
    /// State after.
    pub to_state: String,
    /// The event that caused it.
    pub event: String,
    /// Stitch index.
    pub stitch_index: i32,
}

/// Encodes a `suture_msgs/msg/TaskTransition`.
pub fn encode_task_transition(buf: Vec<u8>, tr: &TaskTransition) -> Vec<u8> {
    let mut w = CdrWriter::new(buf);
    w.time(tr.t_ns)
        .string(&tr.from_state)
        .string(&tr.to_state)
        .string(&tr.event)
        .i32(tr.stitch_index);
    w.finish()
}

/// Operator input for one arm on `/teleop/<arm>/input`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TeleopInput {
    /// Which arm.
    pub arm: Arm,
    /// Time, ns since the epoch.
    pub t_ns: u64,
    /// Commanded tip pose.
    pub target: Pose,
    /// Commanded jaw angle, rad.
    pub jaw: f64,
    /// Clutch pressed.
    pub clutch: bool,
}

/// Encodes a `suture_msgs/msg/TeleopInput`.
pub fn encode_teleop_input(buf: Vec<u8>, input: &TeleopInput) -> Vec<u8> {
    let mut w = CdrWriter::new(buf);
    w.header(input.t_ns, input.arm.as_str());
    write_pose(&mut w, &input.target);
    w.f64(input.jaw).bool(input.clutch);
    w.finish()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cdr::MsgSchema;
    use crate::value::Value;

    #[test]
    fn our_schemas_parse_and_decode_what_we_encode() {
        let names = vec!["j0".to_string(), "j1".to_string()];
        let js = MsgSchema::parse(types::JOINT_STATE, &joint_state_schema()).unwrap();
        let v = js
            .decode(&encode_joint_state(
                Vec::new(),
                1_500_000_000,
                "base",
                &names,
                &[1.0, 2.0],
                &[3.0, 4.0],
                &[5.0, 6.0],
            ))
            .unwrap();
        assert_eq!(v.path("header.stamp.sec"), Some(&Value::Int(1)));
        assert_eq!(
            v.path("header.stamp.nanosec"),
            Some(&Value::UInt(500_000_000))
        );
        assert_eq!(v.path("effort.1"), Some(&Value::Float(6.0)));
        assert_eq!(v.path("name.0").and_then(Value::as_str), Some("j0"));

        let ps = MsgSchema::parse(types::POSE_STAMPED, &pose_stamped_schema()).unwrap();
        let pose = Pose {
            position: [1.0, 2.0, 3.0],
            orientation: [0.0, 0.0, 0.6, 0.8],
        };
        let v = ps
            .decode(&encode_pose_stamped(Vec::new(), 0, "", &pose))
            .unwrap();
        assert_eq!(v.path("pose.orientation.w"), Some(&Value::Float(0.8)));

        let ws = MsgSchema::parse(types::WRENCH_STAMPED, &wrench_stamped_schema()).unwrap();
        let v = ws
            .decode(&encode_wrench_stamped(
                Vec::new(),
                0,
                "",
                &[1., 2., 3., 4., 5., 6.],
            ))
            .unwrap();
        assert_eq!(v.path("wrench.torque.z"), Some(&Value::Float(6.0)));

        let pe = MsgSchema::parse(types::PRIMITIVE_EVENT, &primitive_event_schema()).unwrap();
        let ev = PrimitiveEvent {
            t_ns: 7,
            primitive: "bite".into(),
            arm: Arm::Secondary,
            kind: PrimitiveEventKind::Abort,
            stitch_index: 3,
            condition_json: "{\"depth\":0.004}".into(),
        };
        let v = pe.decode(&encode_primitive_event(Vec::new(), &ev)).unwrap();
        assert_eq!(v.path("event"), Some(&Value::UInt(2)));
        assert_eq!(v.path("stitch_index"), Some(&Value::Int(3)));
        assert_eq!(
            v.path("condition_json").and_then(Value::as_str),
            Some("{\"depth\":0.004}")
        );

        let tt = MsgSchema::parse(types::TASK_TRANSITION, &task_transition_schema()).unwrap();
        assert_eq!(
            tt.field_names(),
            vec!["stamp", "from_state", "to_state", "event", "stitch_index"]
        );
        let ti = MsgSchema::parse(types::TELEOP_INPUT, &teleop_input_schema()).unwrap();
        let input = TeleopInput {
            arm: Arm::Primary,
            t_ns: 0,
            target: Pose::IDENTITY,
            jaw: 0.3,
            clutch: true,
        };
        let v = ti.decode(&encode_teleop_input(Vec::new(), &input)).unwrap();
        assert_eq!(v.path("clutch"), Some(&Value::Bool(true)));
        assert_eq!(v.path("jaw"), Some(&Value::Float(0.3)));

        let tf = MsgSchema::parse(types::TF_MESSAGE, &tf_message_schema()).unwrap();
        let transforms = [
            FrameTransform {
                parent: "world",
                child: "primary/panda_link0",
                translation: [0.1, -0.2, 0.3],
                rotation: [0.0, 0.0, 0.6, 0.8],
            },
            FrameTransform {
                parent: "primary/panda_link0",
                child: "primary/panda_link1",
                translation: [0.0, 0.0, 0.333],
                rotation: [0.0, 0.0, 0.0, 1.0],
            },
        ];
        let v = tf
            .decode(&encode_tf_message(Vec::new(), 2_000_000_001, &transforms))
            .unwrap();
        assert_eq!(
            v.path("transforms.1.header.frame_id")
                .and_then(Value::as_str),
            Some("primary/panda_link0")
        );
        assert_eq!(
            v.path("transforms.0.header.stamp.nanosec"),
            Some(&Value::UInt(1))
        );
        assert_eq!(
            v.path("transforms.1.child_frame_id")
                .and_then(Value::as_str),
            Some("primary/panda_link1")
        );
        assert_eq!(
            v.path("transforms.0.transform.rotation.z"),
            Some(&Value::Float(0.6))
        );
        assert_eq!(
            v.path("transforms.1.transform.translation.z"),
            Some(&Value::Float(0.333))
        );
        let ac = MsgSchema::parse(types::ARM_COSTS, &arm_costs_schema()).unwrap();
        let c = |mu, h| ArmCost {
            mu,
            h,
            force_cue: [1.0, -2.0, 3.0],
            blend_w: 0.75,
        };
        let v = ac
            .decode(&encode_arm_costs(
                Vec::new(),
                5,
                &[c(0.3, 0.1), c(0.2, f64::NAN)],
            ))
            .unwrap();
        assert_eq!(v.path("primary.mu"), Some(&Value::Float(0.3)));
        assert_eq!(v.path("secondary.force_cue.1"), Some(&Value::Float(-2.0)));
        assert_eq!(v.path("secondary.blend_w"), Some(&Value::Float(0.75)));
        assert!(
            v.path("secondary.h")
                .and_then(Value::as_f64)
                .is_some_and(f64::is_nan)
        );
        let st = MsgSchema::parse(types::STRING, &string_schema()).unwrap();
        let v = st.decode(&encode_string(Vec::new(), "<robot/>")).unwrap();
        assert_eq!(v.path("data").and_then(Value::as_str), Some("<robot/>"));
    }
}
