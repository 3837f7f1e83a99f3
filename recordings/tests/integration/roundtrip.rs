//! Write with the recorder, read back (indexed and linear), compare every value.

use std::collections::BTreeMap;
use std::path::Path;

use suture_recordings::{
    Arm, ArmCost, Collect, Frame, FrameTransform, Pose, PrimitiveEvent, PrimitiveEventKind,
    ReadMode, ReadOptions, Recorder, RecorderOptions, RecordingInfo, TaskTransition, TeleopInput,
    Value, read_file,
};

/// The robot description [`write_demo`] records.
pub const DESCRIPTION: &str = "<robot name=\"cell\"><link name=\"world\"/></robot>";

pub const JOINTS: usize = 10;

/// The deterministic test signal for frame `i` of `arm`.
pub fn signal(arm: Arm, i: usize, k: usize) -> f64 {
    let a = if arm == Arm::Primary { 1.0 } else { -1.0 };
    a * ((i as f64) * 0.001 * (k as f64 + 1.0)).sin() + k as f64 * 0.01
}

/// Writes a demo recording: `frames` per arm at 1 kHz, two primitives on the primary arm
/// (one completed, one aborted) and one on the secondary.
pub fn write_demo(path: &Path, frames: usize) -> RecordingInfo {
    let names: Vec<String> = (0..JOINTS).map(|i| format!("joint_{i}")).collect();
    let mut rec = Recorder::create(path, RecorderOptions::default()).unwrap();
    let mut gains = BTreeMap::new();
    gains.insert("kp".to_string(), 400.0);
    let info = RecordingInfo {
        robot_model: "panda-wrist".into(),
        ik_mode: "damped-least-squares".into(),
        gains,
        software_version: "0.1.0".into(),
        plan_json: Some("{\"stitches\":[]}".into()),
        urdf: Some("<robot name=\"x\"/>".into()),
        robot_description: Some(DESCRIPTION.into()),
        extra: BTreeMap::new(),
    };
    let t0: u64 = 1_700_000_000_000_000_000;
    rec.write_info(&info, t0).unwrap();
    let (mut q, mut dq, mut tau) = (vec![0.0; JOINTS], vec![0.0; JOINTS], vec![0.0; JOINTS]);
    let event = |t: u64, p: &str, arm: Arm, kind, stitch| PrimitiveEvent {
        t_ns: t,
        primitive: p.into(),
        arm,
        kind,
        stitch_index: stitch,
        condition_json: format!("{{\"depth\":0.004,\"stitch\":{stitch}}}"),
    };
    for i in 0..frames {
        let t = t0 + i as u64 * 1_000_000;
        if i == frames / 10 {
            rec.write_primitive_event(&event(
                t,
                "approach",
                Arm::Primary,
                PrimitiveEventKind::Start,
                0,
            ))
            .unwrap();
            rec.write_primitive_event(&event(
                t,
                "handover",
                Arm::Secondary,
                PrimitiveEventKind::Start,
                0,
            ))
            .unwrap();
            rec.write_task_transition(&TaskTransition {
                t_ns: t,
                from_state: "idle".into(),
                to_state: "stitching".into(),
                event: "start".into(),
                stitch_index: 0,
            })
            .unwrap();
        }
        if i == frames / 2 {
            rec.write_primitive_event(&event(
                t,
                "approach",
                Arm::Primary,
                PrimitiveEventKind::End,
                0,
            ))
            .unwrap();
            rec.write_primitive_event(&event(
                t,
                "bite",
                Arm::Primary,
                PrimitiveEventKind::Start,
                1,
            ))
            .unwrap();
        }
        if i == frames * 6 / 10 {
            rec.write_primitive_event(&event(
                t,
                "bite",
                Arm::Primary,
                PrimitiveEventKind::Abort,
                1,
            ))
            .unwrap();
        }
        if i == frames * 9 / 10 {
            rec.write_primitive_event(&event(
                t,
                "handover",
                Arm::Secondary,
                PrimitiveEventKind::End,
                0,
            ))
            .unwrap();
        }
        for arm in Arm::ALL {
            for k in 0..JOINTS {
                q[k] = signal(arm, i, k);
                dq[k] = signal(arm, i, k) * 2.0;
                tau[k] = signal(arm, i, k) * 3.0;
            }
            let s = signal(arm, i, 0);
            let f = Frame {
                arm,
                t_ns: t,
                joint_names: &names,
                q: &q,
                dq: &dq,
                tau: &tau,
                flange: Pose {
                    position: [s, 0.2, 0.3],
                    orientation: [0.0, 0.0, 0.0, 1.0],
                },
                tip: Pose {
                    position: [s, s * 2.0, 0.5],
                    orientation: [0.0, 0.6, 0.0, 0.8],
                },
                wrench_estimated: [s, 1.0, 2.0, 3.0, 4.0, 5.0],
                wrench_sensor: [-s, 1.5, 2.5, 3.5, 4.5, 5.5],
                jaw: s * 0.1,
                tool_motors: &q[..4],
            };
            assert_eq!(rec.write_frame(&f).unwrap(), i as u32);
            if i % 10 == 0 && arm == Arm::Secondary {
                let s = signal(arm, i, 1);
                rec.write_tf(
                    t,
                    &[
                        FrameTransform {
                            parent: "world",
                            child: "primary/base",
                            translation: [0.0, -0.3, 0.0],
                            rotation: [0.0, 0.0, 0.0, 1.0],
                        },
                        FrameTransform {
                            parent: "primary/base",
                            child: "primary/link1",
                            translation: [s, 0.0, 0.333],
                            rotation: [0.0, 0.0, 0.6, 0.8],
                        },
                    ],
                )
                .unwrap();
                let cost = |k: f64| ArmCost {
                    mu: s * k,
                    h: 0.5 * k,
                    force_cue: [k, -k, s],
                    blend_w: 0.25 * k,
                };
                rec.write_costs(t, &[cost(1.0), cost(2.0)]).unwrap();
            }
            if i % 10 == 0 {
                rec.write_teleop_input(&TeleopInput {
                    arm,
                    t_ns: t,
                    target: Pose::IDENTITY,
                    jaw: 0.2,
                    clutch: false,
                })
                .unwrap();
                rec.write_force_cue(arm, t, &[0.1, 0.2, 0.3, 0.0, 0.0, 0.0])
                    .unwrap();
            }
        }
    }
    rec.finish().unwrap();
    info
}

fn check(path: &Path, use_index: bool, frames: usize) {
    let mut got = Collect::default();
    let report = read_file(
        path,
        &ReadOptions {
            use_index,
            ..Default::default()
        },
        &mut got,
    )
    .unwrap();
    assert!(report.complete, "{:?}", report.error);
    assert_eq!(
        report.mode,
        if use_index {
            ReadMode::Indexed
        } else {
            ReadMode::Linear
        }
    );
    assert_eq!(report.profile, "ros2");
    assert_eq!(got.metadata.len(), 1);
    assert_eq!(got.metadata[0].metadata["robot_model"], "panda-wrist");
    assert_eq!(
        got.attachments
            .iter()
            .map(|a| a.name.as_str())
            .collect::<Vec<_>>(),
        ["plan.json", "robot.urdf"]
    );
    let mut per_topic: BTreeMap<String, Vec<(u32, Value)>> = BTreeMap::new();
    for (ch, seq, _, _, data) in &got.messages {
        per_topic
            .entry(ch.topic.clone())
            .or_default()
            .push((*seq, ch.decode(data).unwrap()));
    }
    for arm in Arm::ALL {
        let a = arm.as_str();
        let js = &per_topic[&format!("/{a}/joint_states")];
        assert_eq!(js.len(), frames);
        for (i, (seq, v)) in js.iter().enumerate() {
            assert_eq!(*seq as usize, i, "sequence numbers are gapless");
            for k in 0..JOINTS {
                assert_eq!(
                    v.path(&format!("position.{k}")).and_then(Value::as_f64),
                    Some(signal(arm, i, k))
                );
                assert_eq!(
                    v.path(&format!("effort.{k}")).and_then(Value::as_f64),
                    Some(signal(arm, i, k) * 3.0)
                );
            }
            assert_eq!(v.path("name.9").and_then(Value::as_str), Some("joint_9"));
        }
        let tip = &per_topic[&format!("/{a}/tip_pose")];
        assert_eq!(
            tip[7].1.path("pose.position.y").and_then(Value::as_f64),
            Some(signal(arm, 7, 0) * 2.0)
        );
        assert_eq!(
            tip[7].1.path("pose.orientation.w").and_then(Value::as_f64),
            Some(0.8)
        );
        let ws = &per_topic[&format!("/{a}/wrench_sensor")];
        assert_eq!(
            ws[3].1.path("wrench.force.x").and_then(Value::as_f64),
            Some(-signal(arm, 3, 0))
        );
        assert_eq!(
            ws[3].1.path("wrench.torque.z").and_then(Value::as_f64),
            Some(5.5)
        );
        let jaw = &per_topic[&format!("/{a}/jaw")];
        assert_eq!(
            jaw[5].1.path("position.0").and_then(Value::as_f64),
            Some(signal(arm, 5, 0) * 0.1)
        );
        let motors = &per_topic[&format!("/{a}/tool_motors")];
        assert_eq!(
            motors[5].1.path("position.3").and_then(Value::as_f64),
            Some(signal(arm, 5, 3))
        );
        assert_eq!(
            per_topic[&format!("/teleop/{a}/input")].len(),
            frames.div_ceil(10)
        );
        assert_eq!(
            per_topic[&format!("/teleop/{a}/force_cue")].len(),
            frames.div_ceil(10)
        );
    }
    let tf = &per_topic["/tf"];
    assert_eq!(tf.len(), frames.div_ceil(10));
    for (k, (seq, v)) in tf.iter().enumerate() {
        assert_eq!(*seq as usize, k);
        assert_eq!(
            v.path("transforms.1.transform.translation.x")
                .and_then(Value::as_f64),
            Some(signal(Arm::Secondary, k * 10, 1))
        );
        assert_eq!(
            v.path("transforms.1.header.frame_id")
                .and_then(Value::as_str),
            Some("primary/base")
        );
        assert_eq!(
            v.path("transforms.0.child_frame_id")
                .and_then(Value::as_str),
            Some("primary/base")
        );
    }
    let cost = &per_topic["/suture/cost"];
    assert_eq!(cost.len(), frames.div_ceil(10));
    assert_eq!(
        cost[3].1.path("secondary.mu").and_then(Value::as_f64),
        Some(signal(Arm::Secondary, 30, 1) * 2.0)
    );
    assert_eq!(
        cost[3]
            .1
            .path("primary.force_cue.1")
            .and_then(Value::as_f64),
        Some(-1.0)
    );
    let description = &per_topic["/robot_description"];
    assert_eq!(description.len(), 1);
    assert_eq!(
        description[0].1.path("data").and_then(Value::as_str),
        Some(DESCRIPTION)
    );
    let (ch, ..) = got
        .messages
        .iter()
        .find(|m| m.0.topic == "/robot_description")
        .unwrap();
    assert_eq!(ch.schema_name, "std_msgs/msg/String");
    assert!(
        ch.metadata["offered_qos_profiles"].contains("durability: 1"),
        "latched: {:?}",
        ch.metadata
    );
    let events = &per_topic["/suture/primitive"];
    assert_eq!(events.len(), 6);
    assert_eq!(
        per_topic["/suture/task"][0]
            .1
            .path("to_state")
            .and_then(Value::as_str),
        Some("stitching")
    );
}

#[test]
fn recorder_round_trip_indexed_and_linear() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("demo.mcap");
    write_demo(&path, 1500);
    check(&path, true, 1500);
    check(&path, false, 1500);
}

#[test]
fn inspect_reports_topics_segments_and_metadata() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("demo.mcap");
    write_demo(&path, 1000);
    let ins = suture_recordings::inspect(&path).unwrap();
    let js = ins
        .topics
        .iter()
        .find(|t| t.topic == "/primary/joint_states")
        .unwrap();
    assert_eq!(
        (js.count, js.type_name.as_str(), js.encoding.as_str()),
        (1000, "sensor_msgs/msg/JointState", "cdr")
    );
    assert!((js.rate_hz - 1000.0).abs() < 1e-6, "{}", js.rate_hz);
    assert!((ins.duration_s - 0.999).abs() < 1e-9);
    let segs: Vec<_> = ins
        .segments
        .iter()
        .map(|s| (s.primitive.as_str(), s.arm.as_str(), s.stitch))
        .collect();
    assert_eq!(
        segs,
        [("approach", "primary", 0), ("handover", "secondary", 0)]
    );
    assert!(
        (ins.segments[0].start_s - 0.1).abs() < 1e-9 && (ins.segments[0].end_s - 0.5).abs() < 1e-9
    );
    assert_eq!(ins.aborted_segments, 1);
    assert_eq!(ins.skipped, 0);
    assert_eq!(ins.attachments.len(), 2);
}
