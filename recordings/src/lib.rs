//! MCAP demonstration recordings for suture: the ROS 2 recording schema (SPEC §7), a crash-safe
//! [`Recorder`], a reader for any MCAP / ROS 2 bag ([`read_file`], indexed or linear), a generic
//! schema-driven CDR decoder ([`MsgSchema`]), training-data export ([`export`], including
//! LeRobot v3.0 and v2.1 datasets, [`lerobot`]) and the way back: LeRobot datasets imported as
//! recordings ([`import`]).
//!
//! It deliberately knows nothing about robots beyond the recorded numbers (no kinematics), no
//! HTTP and no async runtime: the server owns the recording thread and calls in.
//!
//! ```
//! use suture_recordings::{Arm, Collect, Frame, Pose, ReadOptions, Recorder, RecorderOptions, read_bytes};
//!
//! let names: Vec<String> = (0..2).map(|i| format!("j{i}")).collect();
//! let mut rec = Recorder::new(std::io::Cursor::new(Vec::new()), RecorderOptions::default())?;
//! let frame = Frame {
//!     arm: Arm::Primary, t_ns: 1_000, joint_names: &names, q: &[0.1, 0.2], dq: &[0.0, 0.0],
//!     tau: &[0.0, 0.0], flange: Pose::IDENTITY, tip: Pose::IDENTITY, wrench_estimated: [0.0; 6],
//!     wrench_sensor: [0.0; 6], jaw: 0.0, tool_motors: &[],
//! };
//! assert_eq!(rec.write_frame(&frame)?, 0);
//! let bytes = rec.finish()?.into_inner();
//!
//! let mut all = Collect::default();
//! let report = read_bytes(&bytes, &ReadOptions::default(), &mut all)?;
//! assert!(report.complete);
//! let (channel, _, _, _, data) = &all.messages[0];
//! assert_eq!(channel.topic, "/primary/joint_states");
//! let msg = channel.decode(data)?;
//! assert_eq!(msg.path("position.1").and_then(|v| v.as_f64()), Some(0.2));
//! # Ok::<(), suture_recordings::Error>(())
//! ```
#![deny(missing_docs)]

mod cdr;
mod error;
pub mod export;
pub mod import;
mod inspect;
pub mod lerobot;
mod reader;
mod recover;
mod schema;
mod value;
mod writer;

pub use cdr::{CdrWriter, MsgSchema, Prim};
pub use error::{Error, Result};
pub use inspect::{Inspection, Segment, TopicStats, inspect};
pub use reader::{
    AttachmentRec, ChannelInfo, Collect, Decoder, MessageRef, MetadataRec, ReadMode, ReadOptions,
    ReadReport, Visitor, read_bytes, read_file,
};
pub use recover::{RecoverReport, recover};
pub use schema::{
    Arm, ArmCost, Frame, FrameTransform, Pose, PrimitiveEvent, PrimitiveEventKind, TaskTransition,
    TeleopInput, arm_costs_schema, encode_arm_costs, encode_joint_state, encode_pose_stamped,
    encode_primitive_event, encode_string, encode_tf_message, encode_wrench_stamped,
    joint_state_schema, pose_stamped_schema, primitive_event_schema, string_schema,
    task_transition_schema, teleop_input_schema, tf_message_schema, topics, types,
    wrench_stamped_schema,
};
pub use value::Value;
pub use writer::{Recorder, RecorderOptions, RecordingInfo};
