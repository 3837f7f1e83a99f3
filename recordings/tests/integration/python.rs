//! Interop with Python mcap / mcap-ros2-support / pyarrow / numpy (`make test` sets
//! SUTURE_RECORDINGS_PYTHON; skipped with a message otherwise).

use std::path::Path;
use std::process::Command;

use suture_recordings::export::{Format, Mapping, Resample, export};
use suture_recordings::lerobot::{LerobotOptions, Version};
use suture_recordings::{Collect, ReadOptions, read_file};

use crate::export::opts;
use crate::roundtrip::write_demo;
use crate::testutil::{own_data, python};

fn py(python: &Path, args: &[&str]) -> String {
    let out = Command::new(python)
        .arg(own_data("py_interop.py"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "python {args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn close(a: &serde_json::Value, b: &serde_json::Value) -> bool {
    use serde_json::Value as J;
    match (a, b) {
        (J::Number(x), J::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            x == y || (x - y).abs() <= 1e-12 * x.abs().max(y.abs())
        }
        (J::Array(x), J::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(a, b)| close(a, b))
        }
        (J::Object(x), J::Object(y)) => {
            x.len() == y.len() && x.iter().all(|(k, v)| y.get(k).is_some_and(|w| close(v, w)))
        }
        _ => a == b,
    }
}

/// (a) Python writes a ros2 bag; our export reads it and every value matches (checked in Python).
#[test]
fn python_written_bag_exports_exactly() {
    let Some(python) = python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("py.mcap");
    py(&python, &["write", bag.to_str().unwrap()]);
    let mut o = opts(vec![bag.clone()], &dir.path().join("out"), Format::Parquet);
    o.maps = [
        "q=/joint_states.position",
        "dq=/joint_states.velocity",
        "tau=/joint_states.effort",
        "tip=/ee_pose",
        "wrench_sensor=/ft",
    ]
    .iter()
    .map(|m| Mapping::parse(m).unwrap())
    .collect();
    export(&o, &mut |_| {}).unwrap();
    let said = py(
        &python,
        &[
            "check-export",
            bag.to_str().unwrap(),
            dir.path().join("out").to_str().unwrap(),
        ],
    );
    assert!(said.contains("match"), "{said}");
}

/// (b) Our writer writes; Python mcap-ros2-support decodes every message to the same values.
#[test]
fn python_decodes_every_message_we_write() {
    let Some(python) = python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("demo.mcap");
    write_demo(&path, 300);
    let out = Command::new(&python)
        .arg(own_data("py_decode.py"))
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let theirs: Vec<serde_json::Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let mut ours = Collect::default();
    read_file(
        &path,
        &ReadOptions {
            use_index: false,
            ..Default::default()
        },
        &mut ours,
    )
    .unwrap();
    assert_eq!(theirs.len(), ours.messages.len());
    for (t, (ch, seq, log_time, _, data)) in theirs.iter().zip(&ours.messages) {
        assert_eq!(t["topic"], ch.topic.as_str());
        assert_eq!(t["log_time"].as_u64(), Some(*log_time));
        assert_eq!(t["sequence"].as_u64(), Some(u64::from(*seq)));
        let mine = ch.decode(data).unwrap().to_json();
        assert!(
            close(&mine, &t["value"]),
            "{}: ours {mine} vs python {}",
            ch.topic,
            t["value"]
        );
    }
    eprintln!("python decoded {} messages identically", theirs.len());
}

/// (c) Parquet, NPZ and LeRobot v2.1 outputs load in pyarrow / numpy with the expected shapes
/// (LeRobot's own loader checks v3.0 and v2.1 in `tests/tests/e2e/lerobot_cli.rs`).
#[test]
fn outputs_load_in_pyarrow_and_numpy() {
    let Some(python) = python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("demo.mcap");
    write_demo(&src, 1000);
    let v21 = Format::Lerobot(LerobotOptions {
        version: Version::V21,
        ..LerobotOptions::default()
    });
    for (format, kind) in [
        (Format::Parquet, "parquet"),
        (Format::Npz, "npz"),
        (v21, "lerobot"),
    ] {
        let out = dir.path().join(kind);
        let mut o = opts(vec![src.clone()], &out, format);
        if format == v21 {
            o.resample = Resample::Rate { hz: 50.0 };
        }
        export(&o, &mut |_| {}).unwrap();
        let said = py(&python, &["check-outputs", kind, out.to_str().unwrap()]);
        eprint!("{said}");
    }
}
