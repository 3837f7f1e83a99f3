//! `suture recordings inspect|echo|recover` and `suture export` through the real binary, on a
//! real MCAP file written by the recordings crate's `Recorder`. Expected values come from the
//! closed-form signal the test writes, not from the reader under test.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] fns

use suture_tests::{ok, suture, tempdir};

use std::path::Path;

use serde_json::Value;
use suture_recordings::{
    Arm, Frame, Pose, PrimitiveEvent, PrimitiveEventKind, Recorder, RecorderOptions,
};

const HZ: u64 = 100;
const SECONDS: u64 = 3;
const T0: u64 = 1_700_000_000_000_000_000;
const DOF: usize = 10;

/// Joint k of `arm` at frame i: a distinct smooth signal per arm and joint.
fn q_of(arm: Arm, i: u64, k: usize) -> f64 {
    let a = if arm == Arm::Primary { 1.0 } else { -1.0 };
    a * 0.1 * (k as f64 + 1.0) * ((i as f64) / HZ as f64).sin() + 0.01 * k as f64
}

/// The segments written: (primitive, arm, stitch, start frame, end frame, aborted).
const SEGMENTS: [(&str, Arm, i32, u64, u64, bool); 3] = [
    ("grasp", Arm::Primary, 0, 20, 100, false),
    ("insert", Arm::Primary, 0, 120, 250, false),
    ("pull_out", Arm::Secondary, 0, 130, 200, true),
];

fn write_demo(path: &Path) {
    write_demo_with(path, RecorderOptions::default());
}

fn write_demo_with(path: &Path, options: RecorderOptions) {
    let names: Vec<String> = (0..DOF).map(|i| format!("joint_{i}")).collect();
    let mut rec = Recorder::create(path, options).unwrap();
    let mut q = [0.0; DOF];
    for i in 0..SECONDS * HZ {
        let t = T0 + i * (1_000_000_000 / HZ);
        for &(primitive, arm, stitch, a, b, aborted) in &SEGMENTS {
            let kind = if i == a {
                PrimitiveEventKind::Start
            } else if i == b && aborted {
                PrimitiveEventKind::Abort
            } else if i == b {
                PrimitiveEventKind::End
            } else {
                continue;
            };
            rec.write_primitive_event(&PrimitiveEvent {
                t_ns: t,
                primitive: primitive.into(),
                arm,
                kind,
                stitch_index: stitch,
                condition_json: "{\"insertion_x\":0.45}".into(),
            })
            .unwrap();
        }
        for arm in Arm::ALL {
            for (k, v) in q.iter_mut().enumerate() {
                *v = q_of(arm, i, k);
            }
            let p = Pose {
                position: [q[0], q[1], q[2]],
                orientation: [0.0, 0.0, 0.0, 1.0],
            };
            rec.write_frame(&Frame {
                arm,
                t_ns: t,
                joint_names: &names,
                q: &q,
                dq: &q,
                tau: &q,
                flange: p,
                tip: p,
                wrench_estimated: [0.0; 6],
                wrench_sensor: [0.0; 6],
                jaw: 0.5,
                tool_motors: &q[..4],
            })
            .unwrap();
        }
    }
    rec.finish().unwrap();
}

#[test]
fn inspect_json_reports_what_was_written() {
    let dir = tempdir("inspect");
    let file = dir.join("demo.mcap");
    write_demo(&file);
    let out = ok(&suture(&[
        "recordings",
        "inspect",
        file.to_str().unwrap(),
        "--json",
    ]));
    let v: Value = serde_json::from_str(&out).unwrap();
    let topics = v["topics"].as_array().unwrap();
    let count = |name: &str| {
        topics
            .iter()
            .find(|t| t["topic"] == name)
            .unwrap_or_else(|| panic!("no topic {name} in {out}"))["count"]
            .as_u64()
            .unwrap()
    };
    assert_eq!(count("/primary/joint_states"), SECONDS * HZ);
    assert_eq!(count("/secondary/tip_pose"), SECONDS * HZ);
    assert_eq!(count("/suture/primitive"), 2 * SEGMENTS.len() as u64);
    for t in topics {
        assert!(t["type"].is_string() && t["encoding"].is_string(), "{t}");
    }
    let duration = v["duration_s"].as_f64().unwrap();
    let expected = (SECONDS * HZ - 1) as f64 / HZ as f64;
    assert!(
        (duration - expected).abs() < 1e-6,
        "{duration} vs {expected}"
    );
    // Completed segments only; the aborted one is counted apart.
    let segs = v["segments"].as_array().unwrap();
    let done: Vec<_> = SEGMENTS.iter().filter(|s| !s.5).collect();
    assert_eq!(segs.len(), done.len(), "{segs:?}");
    for (s, w) in segs.iter().zip(done) {
        assert_eq!(s["primitive"], w.0);
        assert_eq!(s["arm"], w.1.as_str());
        assert_eq!(s["stitch"], w.2);
        let (a, b) = (w.3 as f64 / HZ as f64, w.4 as f64 / HZ as f64);
        assert!((s["start_s"].as_f64().unwrap() - a).abs() < 1e-6, "{s}");
        assert!((s["end_s"].as_f64().unwrap() - b).abs() < 1e-6, "{s}");
    }
    assert_eq!(v["skipped"], 0);

    // The human table names the topics too.
    let table = ok(&suture(&["recordings", "inspect", file.to_str().unwrap()]));
    assert!(table.contains("/primary/joint_states"), "{table}");

    // echo decodes the messages of one topic, one JSON object per line.
    let echo = ok(&suture(&[
        "recordings",
        "echo",
        file.to_str().unwrap(),
        "--topic",
        "/primary/joint_states",
        "--limit",
        "3",
    ]));
    let lines: Vec<&str> = echo.lines().collect();
    assert_eq!(lines.len(), 3, "{echo}");
    let last: Value = serde_json::from_str(lines[2]).unwrap();
    let text = last.to_string();
    let q2 = q_of(Arm::Primary, 2, 1);
    assert!(
        text.contains(&format!("{q2}")) || text.contains(&format!("{q2:e}")),
        "frame 2 joint 1 = {q2} not in {text}"
    );
}

#[test]
fn export_csv_resamples_episodes_and_names_bad_files() {
    let dir = tempdir("export");
    let file = dir.join("demo.mcap");
    write_demo(&file);
    let out = dir.join("csv");
    ok(&suture(&[
        "export",
        file.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--format",
        "csv",
        "--length",
        "11",
        "--quiet",
    ]));
    // Every CSV row in the output, keyed by its header.
    let mut rows: Vec<std::collections::HashMap<String, String>> = Vec::new();
    for entry in std::fs::read_dir(&out).unwrap() {
        let p = entry.unwrap().path();
        if p.extension().is_some_and(|e| e == "csv") {
            let text = std::fs::read_to_string(&p).unwrap();
            let mut lines = text.lines();
            let header: Vec<String> = lines
                .next()
                .unwrap()
                .split(',')
                .map(str::to_owned)
                .collect();
            for l in lines {
                rows.push(
                    header
                        .iter()
                        .cloned()
                        .zip(l.split(',').map(str::to_owned))
                        .collect(),
                );
            }
        }
    }
    // Two completed episodes, each time-normalised to 11 frames; the aborted one dropped.
    assert_eq!(rows.len(), 2 * 11, "{rows:?}");
    let manifest: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
    assert!(manifest.to_string().contains("sha256"), "{manifest}");
    // The first frame of each episode is the start frame of its segment (joint 3).
    for &(primitive, arm, _, a, _, aborted) in &SEGMENTS {
        let first = rows
            .iter()
            .find(|r| r["primitive"] == primitive && r["frame_index"] == "0");
        if aborted {
            assert!(first.is_none(), "aborted {primitive} was exported");
            continue;
        }
        let first = first.unwrap_or_else(|| panic!("no episode {primitive}"));
        let got: f64 = first["q_3"].parse().unwrap();
        let want = q_of(arm, a, 3);
        assert!(
            (got - want).abs() < 1e-9,
            "{primitive}: q_3 {got} vs {want}"
        );
        assert_eq!(first["arm"], arm.as_str());
    }

    // A missing input and a malformed input both fail with the file named.
    let missing = dir.join("nope.mcap");
    let r = suture(&[
        "export",
        missing.to_str().unwrap(),
        "--out",
        dir.join("x").to_str().unwrap(),
        "--format",
        "csv",
    ]);
    assert!(!r.status.success());
    assert!(
        String::from_utf8_lossy(&r.stderr).contains("nope.mcap"),
        "{}",
        String::from_utf8_lossy(&r.stderr)
    );
    let garbage = dir.join("garbage.mcap");
    std::fs::write(&garbage, b"this is not an mcap file at all").unwrap();
    let r = suture(&[
        "export",
        garbage.to_str().unwrap(),
        "--out",
        dir.join("y").to_str().unwrap(),
        "--format",
        "parquet",
    ]);
    assert!(!r.status.success());
    assert!(
        String::from_utf8_lossy(&r.stderr).contains("garbage.mcap"),
        "{}",
        String::from_utf8_lossy(&r.stderr)
    );
    let r = suture(&[
        "export",
        file.to_str().unwrap(),
        "--out",
        dir.join("z").to_str().unwrap(),
        "--format",
        "xlsx",
    ]);
    assert!(!r.status.success());
}

#[test]
fn recover_rewrites_a_truncated_recording() {
    let dir = tempdir("recover");
    let file = dir.join("demo.mcap");
    // Small chunks, as a long recording has many: the cut lands among them.
    write_demo_with(
        &file,
        RecorderOptions {
            chunk_size: 16 << 10,
            ..RecorderOptions::default()
        },
    );
    let bytes = std::fs::read(&file).unwrap();
    // Cut the file at 70 %: no summary, no footer, a torn last record.
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 7 / 10]).unwrap();
    let fixed = dir.join("fixed.mcap");
    let r = suture(&[
        "recordings",
        "recover",
        cut.to_str().unwrap(),
        "--out",
        fixed.to_str().unwrap(),
    ]);
    ok(&r);
    assert!(String::from_utf8_lossy(&r.stderr).contains("recovered"));
    let v: Value = serde_json::from_str(&ok(&suture(&[
        "recordings",
        "inspect",
        fixed.to_str().unwrap(),
        "--json",
    ])))
    .unwrap();
    assert_eq!(v["complete"], true, "{v}");
    let n = v["topics"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["topic"] == "/primary/joint_states")
        .unwrap()["count"]
        .as_u64()
        .unwrap();
    assert!(n > 0 && n < SECONDS * HZ, "{n} frames recovered");
    // Inspecting the damaged file itself works too and says it is incomplete.
    let v: Value = serde_json::from_str(&ok(&suture(&[
        "recordings",
        "inspect",
        cut.to_str().unwrap(),
        "--json",
    ])))
    .unwrap();
    assert_eq!(v["complete"], false, "{v}");
}
