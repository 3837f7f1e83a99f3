//! The recorder: what the server writes demonstrations with.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use mcap::records::MessageHeader;

use crate::error::{Error, Result, io_err};
use crate::schema::{
    self, Arm, ArmCost, Frame, FrameTransform, PrimitiveEvent, TaskTransition, TeleopInput, topics,
    types,
};

/// `offered_qos_profiles` of a channel as rosbag2 writes it (`ros2 bag play` offers the same QoS):
/// reliable, keep-last `depth`, durability 1 (transient local: late subscribers get the last
/// message, a latched topic) or 2 (volatile), with infinite deadline, lifespan and lease.
fn qos_metadata(depth: u32, transient_local: bool) -> BTreeMap<String, String> {
    let never = "\n    sec: 9223372036\n    nsec: 854775807";
    let profile = format!(
        "- history: 1\n  depth: {depth}\n  reliability: 1\n  durability: {}\n  deadline:{never}\n  \
         lifespan:{never}\n  liveliness: 1\n  liveliness_lease_duration:{never}\n  \
         avoid_ros_namespace_conventions: false",
        if transient_local { 1 } else { 2 }
    );
    BTreeMap::from([("offered_qos_profiles".to_owned(), profile)])
}

/// Recorder settings.
#[derive(Debug, Clone)]
pub struct RecorderOptions {
    /// Target uncompressed chunk size in bytes (a chunk also closes on every flush).
    pub chunk_size: u64,
    /// Longest time buffered data may wait before it is on disk (the issue requires <= 1 s).
    pub flush_interval: Duration,
    /// zstd level (0 = zstd's default).
    pub compression_level: u32,
    /// `frame_id` written into pose and wrench headers (the arm's base frame).
    pub base_frame: String,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        RecorderOptions {
            chunk_size: 1 << 20,
            flush_interval: Duration::from_millis(500),
            compression_level: 0,
            base_frame: "base".to_string(),
        }
    }
}

/// Configuration stored with a recording: a `suture` metadata record plus attachments.
#[derive(Debug, Clone, Default)]
pub struct RecordingInfo {
    /// Robot model name (`panda-wrist`).
    pub robot_model: String,
    /// IK mode.
    pub ik_mode: String,
    /// IK and controller gains by name.
    pub gains: BTreeMap<String, f64>,
    /// Software version (`CARGO_PKG_VERSION` of the server).
    pub software_version: String,
    /// The suture plan as JSON text (attached as `plan.json`).
    pub plan_json: Option<String>,
    /// The robot URDF (attached as `robot.urdf`).
    pub urdf: Option<String>,
    /// The robot description published once on `/robot_description` (`std_msgs/msg/String`,
    /// transient-local like a latched ROS topic), e.g. a URDF of the whole cell whose link
    /// names are the frames of `/tf`. `None` writes no such topic.
    pub robot_description: Option<String>,
    /// Anything else (goes into the `suture` metadata record).
    pub extra: BTreeMap<String, String>,
}

/// Channel ids for one arm, indexed like [`topics::ARM_SUFFIXES`], then teleop input and force cue.
#[derive(Debug, Clone, Copy)]
struct ArmChannels {
    frame: [u16; 7],
    teleop_input: u16,
    force_cue: u16,
}

/// Writes a recording as MCAP (profile `ros2`, CDR, zstd chunks).
///
/// Crash safety: every write checks the clock and closes the current chunk and flushes to the OS
/// once [`RecorderOptions::flush_interval`] has passed, so a `kill -9` loses at most that much.
/// When writes pause, call [`Recorder::flush_if_due`] from the recording thread's idle path.
///
/// Each call to [`Recorder::write_frame`] returns the frame's sequence number (per arm, from 0,
/// without gaps); it is the MCAP `sequence` of every message of that frame, so a reader can prove
/// no frame was lost.
pub struct Recorder<W: Write + Seek = BufWriter<File>> {
    writer: Option<mcap::Writer<W>>,
    arms: [ArmChannels; 2],
    primitive: u16,
    task: u16,
    /// `/tf`, registered by the first [`Recorder::write_tf`].
    tf: Option<u16>,
    tf_seq: u32,
    /// `/suture/cost`, registered by the first [`Recorder::write_costs`].
    cost: Option<u16>,
    cost_seq: u32,
    frame_seq: [u32; 2],
    event_seq: u32,
    other_seq: u32,
    joint_count: Option<usize>,
    last_flush: Instant,
    opts: RecorderOptions,
    scratch: Vec<u8>,
    jaw_name: [String; 1],
    motor_names: Vec<String>,
    path: Option<PathBuf>,
}

impl<W: Write + Seek> std::fmt::Debug for Recorder<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("path", &self.path)
            .field("frame_seq", &self.frame_seq)
            .field("open", &self.writer.is_some())
            .finish()
    }
}

impl Recorder<BufWriter<File>> {
    /// Creates `path` and starts a recording.
    ///
    /// # Errors
    /// [`Error::Io`] if the file cannot be created, [`Error::McapWrite`] for MCAP errors.
    pub fn create(path: &Path, opts: RecorderOptions) -> Result<Self> {
        let file = File::create(path).map_err(io_err(path))?;
        let mut r = Recorder::new(BufWriter::with_capacity(1 << 16, file), opts)?;
        r.path = Some(path.to_path_buf());
        Ok(r)
    }
}

impl<W: Write + Seek> Recorder<W> {
    /// Starts a recording on any seekable writer.
    ///
    /// # Errors
    /// [`Error::McapWrite`] for MCAP errors.
    pub fn new(w: W, opts: RecorderOptions) -> Result<Self> {
        let mut writer = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("suture-recordings ", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(opts.compression_level)
            .compression_threads(0)
            .chunk_size(Some(opts.chunk_size))
            .create(w)?;
        let js = writer.add_schema(
            types::JOINT_STATE,
            "ros2msg",
            schema::joint_state_schema().as_bytes(),
        )?;
        let ps = writer.add_schema(
            types::POSE_STAMPED,
            "ros2msg",
            schema::pose_stamped_schema().as_bytes(),
        )?;
        let ws = writer.add_schema(
            types::WRENCH_STAMPED,
            "ros2msg",
            schema::wrench_stamped_schema().as_bytes(),
        )?;
        let pe = writer.add_schema(
            types::PRIMITIVE_EVENT,
            "ros2msg",
            schema::primitive_event_schema().as_bytes(),
        )?;
        let tt = writer.add_schema(
            types::TASK_TRANSITION,
            "ros2msg",
            schema::task_transition_schema().as_bytes(),
        )?;
        let ti = writer.add_schema(
            types::TELEOP_INPUT,
            "ros2msg",
            schema::teleop_input_schema().as_bytes(),
        )?;
        let meta = BTreeMap::new();
        let mut arms = [ArmChannels {
            frame: [0; 7],
            teleop_input: 0,
            force_cue: 0,
        }; 2];
        for (arm, chans) in Arm::ALL.iter().zip(arms.iter_mut()) {
            for (i, suffix) in topics::ARM_SUFFIXES.iter().enumerate() {
                let sid = match *suffix {
                    "joint_states" | "jaw" | "tool_motors" => js,
                    "flange_pose" | "tip_pose" => ps,
                    _ => ws,
                };
                chans.frame[i] = writer.add_channel(
                    sid,
                    &format!("/{}/{suffix}", arm.as_str()),
                    "cdr",
                    &meta,
                )?;
            }
            chans.teleop_input =
                writer.add_channel(ti, &format!("/teleop/{}/input", arm.as_str()), "cdr", &meta)?;
            chans.force_cue = writer.add_channel(
                ws,
                &format!("/teleop/{}/force_cue", arm.as_str()),
                "cdr",
                &meta,
            )?;
        }
        let primitive = writer.add_channel(pe, topics::PRIMITIVE, "cdr", &meta)?;
        let task = writer.add_channel(tt, topics::TASK, "cdr", &meta)?;
        Ok(Recorder {
            writer: Some(writer),
            arms,
            primitive,
            task,
            tf: None,
            tf_seq: 0,
            cost: None,
            cost_seq: 0,
            frame_seq: [0; 2],
            event_seq: 0,
            other_seq: 0,
            joint_count: None,
            last_flush: Instant::now(),
            opts,
            scratch: Vec::with_capacity(1024),
            jaw_name: ["jaw".to_string()],
            motor_names: Vec::new(),
            path: None,
        })
    }

    fn writer(&mut self) -> Result<&mut mcap::Writer<W>> {
        self.writer.as_mut().ok_or(Error::RecorderClosed {
            reason: "finish() was called or a write failed",
        })
    }

    fn put(&mut self, channel_id: u16, sequence: u32, t_ns: u64, data: Vec<u8>) -> Result<()> {
        let header = MessageHeader {
            channel_id,
            sequence,
            log_time: t_ns,
            publish_time: t_ns,
        };
        let res = self.writer()?.write_to_known_channel(&header, &data);
        self.scratch = data;
        if let Err(e) = res {
            // A half-written record cannot be continued; the file up to the last chunk is safe.
            self.writer = None;
            return Err(e.into());
        }
        Ok(())
    }

    fn take_scratch(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.scratch)
    }

    /// Writes the configuration: a `suture` metadata record, the plan/URDF attachments and, when
    /// [`RecordingInfo::robot_description`] is set, the one `/robot_description` message.
    ///
    /// # Errors
    /// [`Error::McapWrite`].
    pub fn write_info(&mut self, info: &RecordingInfo, t_ns: u64) -> Result<()> {
        let mut meta = info.extra.clone();
        meta.insert("robot_model".into(), info.robot_model.clone());
        meta.insert("ik_mode".into(), info.ik_mode.clone());
        meta.insert("software_version".into(), info.software_version.clone());
        meta.insert(
            "gains".into(),
            serde_json::to_string(&info.gains).unwrap_or_default(),
        );
        self.write_metadata("suture", meta)?;
        if let Some(plan) = &info.plan_json {
            self.attach("plan.json", "application/json", plan.as_bytes(), t_ns)?;
        }
        if let Some(urdf) = &info.urdf {
            self.attach("robot.urdf", "application/xml", urdf.as_bytes(), t_ns)?;
        }
        if let Some(description) = &info.robot_description {
            self.write_robot_description(description, t_ns)?;
        }
        Ok(())
    }

    /// Writes `description` (a URDF) as the `/robot_description` message (`std_msgs/msg/String`),
    /// on a channel whose QoS is transient local, so a player republishes it latched.
    ///
    /// # Errors
    /// [`Error::McapWrite`].
    pub fn write_robot_description(&mut self, description: &str, t_ns: u64) -> Result<()> {
        let w = self.writer()?;
        let sid = w.add_schema(types::STRING, "ros2msg", schema::string_schema().as_bytes())?;
        let ch = w.add_channel(
            sid,
            topics::ROBOT_DESCRIPTION,
            "cdr",
            &qos_metadata(1, true),
        )?;
        let b = schema::encode_string(self.take_scratch(), description);
        self.put(ch, 0, t_ns, b)?;
        self.flush_if_due()
    }

    /// Writes both arms' cost terms on `/suture/cost` (`suture_msgs/msg/ArmCosts`). The channel
    /// is registered by the first call.
    ///
    /// # Errors
    /// As [`Recorder::write_frame`].
    pub fn write_costs(&mut self, t_ns: u64, costs: &[ArmCost; 2]) -> Result<()> {
        let ch = match self.cost {
            Some(ch) => ch,
            None => {
                let w = self.writer()?;
                let sid = w.add_schema(
                    types::ARM_COSTS,
                    "ros2msg",
                    schema::arm_costs_schema().as_bytes(),
                )?;
                let ch = w.add_channel(sid, topics::COST, "cdr", &qos_metadata(100, false))?;
                self.cost = Some(ch);
                ch
            }
        };
        let b = schema::encode_arm_costs(self.take_scratch(), t_ns, costs);
        let seq = self.cost_seq;
        self.cost_seq = seq.wrapping_add(1);
        self.put(ch, seq, t_ns, b)?;
        self.flush_if_due()
    }

    /// Writes one `/tf` message (`tf2_msgs/msg/TFMessage`) with every transform stamped `t_ns`.
    /// The channel is registered by the first call, so a recording without transforms has none.
    ///
    /// # Errors
    /// As [`Recorder::write_frame`].
    pub fn write_tf(&mut self, t_ns: u64, transforms: &[FrameTransform<'_>]) -> Result<()> {
        let ch = match self.tf {
            Some(ch) => ch,
            None => {
                let w = self.writer()?;
                let sid = w.add_schema(
                    types::TF_MESSAGE,
                    "ros2msg",
                    schema::tf_message_schema().as_bytes(),
                )?;
                let ch = w.add_channel(sid, topics::TF, "cdr", &qos_metadata(100, false))?;
                self.tf = Some(ch);
                ch
            }
        };
        let b = schema::encode_tf_message(self.take_scratch(), t_ns, transforms);
        let seq = self.tf_seq;
        self.tf_seq = seq.wrapping_add(1);
        self.put(ch, seq, t_ns, b)?;
        self.flush_if_due()
    }

    /// Writes a metadata record.
    ///
    /// # Errors
    /// [`Error::McapWrite`].
    pub fn write_metadata(&mut self, name: &str, metadata: BTreeMap<String, String>) -> Result<()> {
        let m = mcap::records::Metadata {
            name: name.to_string(),
            metadata,
        };
        self.writer()?.write_metadata(&m)?;
        Ok(())
    }

    /// Writes an attachment.
    ///
    /// # Errors
    /// [`Error::McapWrite`].
    pub fn attach(&mut self, name: &str, media_type: &str, data: &[u8], t_ns: u64) -> Result<()> {
        let a = mcap::Attachment {
            log_time: t_ns,
            create_time: t_ns,
            name: name.to_string(),
            media_type: media_type.to_string(),
            data: std::borrow::Cow::Borrowed(data),
        };
        self.writer()?.attach(&a)?;
        Ok(())
    }

    /// Writes one frame of one arm (seven messages) and returns its sequence number.
    ///
    /// # Errors
    /// [`Error::WrongLength`] if `q`, `dq`, `tau` and `joint_names` differ in length or the
    /// joint count changes between frames; [`Error::McapWrite`] / [`Error::Io`] on write failure.
    pub fn write_frame(&mut self, f: &Frame<'_>) -> Result<u32> {
        let n = f.q.len();
        let expected = *self.joint_count.get_or_insert(n);
        for (what, len) in [
            ("q", n),
            ("dq", f.dq.len()),
            ("tau", f.tau.len()),
            ("joint_names", f.joint_names.len()),
        ] {
            if len != expected {
                return Err(Error::WrongLength {
                    what,
                    expected,
                    actual: len,
                });
            }
        }
        let ai = f.arm as usize;
        let seq = self.frame_seq[ai];
        let ch = self.arms[ai].frame;
        let frame_id = self.opts.base_frame.clone();
        let t = f.t_ns;
        let b = schema::encode_joint_state(
            self.take_scratch(),
            t,
            &frame_id,
            f.joint_names,
            f.q,
            f.dq,
            f.tau,
        );
        self.put(ch[0], seq, t, b)?;
        let b = schema::encode_pose_stamped(self.take_scratch(), t, &frame_id, &f.flange);
        self.put(ch[1], seq, t, b)?;
        let b = schema::encode_pose_stamped(self.take_scratch(), t, &frame_id, &f.tip);
        self.put(ch[2], seq, t, b)?;
        let b =
            schema::encode_wrench_stamped(self.take_scratch(), t, &frame_id, &f.wrench_estimated);
        self.put(ch[3], seq, t, b)?;
        let b = schema::encode_wrench_stamped(self.take_scratch(), t, &frame_id, &f.wrench_sensor);
        self.put(ch[4], seq, t, b)?;
        let b = schema::encode_joint_state(
            self.take_scratch(),
            t,
            &frame_id,
            &self.jaw_name,
            &[f.jaw],
            &[],
            &[],
        );
        self.put(ch[5], seq, t, b)?;
        if self.motor_names.len() != f.tool_motors.len() {
            self.motor_names = (0..f.tool_motors.len())
                .map(|i| format!("motor_{i}"))
                .collect();
        }
        let b = schema::encode_joint_state(
            self.take_scratch(),
            t,
            &frame_id,
            &self.motor_names,
            f.tool_motors,
            &[],
            &[],
        );
        self.put(ch[6], seq, t, b)?;
        self.frame_seq[ai] = seq.wrapping_add(1);
        self.flush_if_due()?;
        Ok(seq)
    }

    /// Writes a primitive start/end/abort event.
    ///
    /// # Errors
    /// As [`Recorder::write_frame`].
    pub fn write_primitive_event(&mut self, ev: &PrimitiveEvent) -> Result<()> {
        let b = schema::encode_primitive_event(self.take_scratch(), ev);
        let seq = self.event_seq;
        self.event_seq = seq.wrapping_add(1);
        self.put(self.primitive, seq, ev.t_ns, b)?;
        self.flush_if_due()
    }

    /// Writes a task state-machine transition.
    ///
    /// # Errors
    /// As [`Recorder::write_frame`].
    pub fn write_task_transition(&mut self, tr: &TaskTransition) -> Result<()> {
        let b = schema::encode_task_transition(self.take_scratch(), tr);
        let seq = self.next_other();
        self.put(self.task, seq, tr.t_ns, b)?;
        self.flush_if_due()
    }

    /// Writes operator input for one arm.
    ///
    /// # Errors
    /// As [`Recorder::write_frame`].
    pub fn write_teleop_input(&mut self, input: &TeleopInput) -> Result<()> {
        let b = schema::encode_teleop_input(self.take_scratch(), input);
        let seq = self.next_other();
        self.put(
            self.arms[input.arm as usize].teleop_input,
            seq,
            input.t_ns,
            b,
        )?;
        self.flush_if_due()
    }

    /// Writes the force cue rendered to the operator, `[fx, fy, fz, tx, ty, tz]`.
    ///
    /// # Errors
    /// As [`Recorder::write_frame`].
    pub fn write_force_cue(&mut self, arm: Arm, t_ns: u64, wrench: &[f64; 6]) -> Result<()> {
        let frame_id = self.opts.base_frame.clone();
        let b = schema::encode_wrench_stamped(self.take_scratch(), t_ns, &frame_id, wrench);
        let seq = self.next_other();
        self.put(self.arms[arm as usize].force_cue, seq, t_ns, b)?;
        self.flush_if_due()
    }

    fn next_other(&mut self) -> u32 {
        let s = self.other_seq;
        self.other_seq = s.wrapping_add(1);
        s
    }

    /// Frames written so far for `arm`.
    pub fn frames_written(&self, arm: Arm) -> u32 {
        self.frame_seq[arm as usize]
    }

    /// Closes the current chunk and flushes to the OS if the flush interval has passed.
    ///
    /// # Errors
    /// [`Error::McapWrite`].
    pub fn flush_if_due(&mut self) -> Result<()> {
        if self.last_flush.elapsed() >= self.opts.flush_interval {
            self.flush()?;
        }
        Ok(())
    }

    /// Closes the current chunk and flushes everything to the OS now.
    ///
    /// # Errors
    /// [`Error::McapWrite`].
    pub fn flush(&mut self) -> Result<()> {
        self.last_flush = Instant::now();
        if let Err(e) = self.writer()?.flush() {
            self.writer = None;
            return Err(e.into());
        }
        Ok(())
    }

    /// Writes the summary (indexes, statistics) and footer, and returns the inner writer.
    ///
    /// # Errors
    /// [`Error::McapWrite`], or [`Error::RecorderClosed`] if called twice.
    pub fn finish(mut self) -> Result<W> {
        let mut w = self.writer.take().ok_or(Error::RecorderClosed {
            reason: "finish() was called or a write failed",
        })?;
        w.finish()?;
        let mut inner = w.into_inner();
        inner
            .flush()
            .map_err(io_err(self.path.clone().unwrap_or_default()))?;
        Ok(inner)
    }
}
