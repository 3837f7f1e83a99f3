//! kill -9 mid-recording: `recover` keeps everything but at most the last second.
//!
//! The child is this same test binary re-run on `crash_child_records_forever` with
//! `SUTURE_CRASH_CHILD=<path>`; it records at 1 kHz (wall-clock stamps) until killed.

use std::collections::BTreeMap;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use suture_recordings::{
    Arm, Collect, Frame, Pose, ReadOptions, Recorder, RecorderOptions, inspect, read_file, recover,
};

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
}

#[test]
fn crash_child_records_forever() {
    let Some(path) = std::env::var_os("SUTURE_CRASH_CHILD") else {
        return;
    };
    let names: Vec<String> = (0..10).map(|i| format!("joint_{i}")).collect();
    let mut rec = Recorder::create(path.as_ref(), RecorderOptions::default()).unwrap();
    rec.write_metadata(
        "suture",
        BTreeMap::from([("robot_model".to_string(), "panda-wrist".to_string())]),
    )
    .unwrap();
    let q = [0.1; 10];
    let start = Instant::now();
    for i in 0u64.. {
        // Hold 1 kHz against the wall clock.
        let due = start + Duration::from_micros(i * 1000);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        let f = Frame {
            arm: Arm::Primary,
            t_ns: now_ns(),
            joint_names: &names,
            q: &q,
            dq: &q,
            tau: &q,
            flange: Pose::IDENTITY,
            tip: Pose::IDENTITY,
            wrench_estimated: [0.0; 6],
            wrench_sensor: [0.0; 6],
            jaw: 0.0,
            tool_motors: &q[..4],
        };
        rec.write_frame(&f).unwrap();
    }
}

#[test]
fn kill_9_then_recover_keeps_all_but_the_last_second() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("killed.mcap");
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "crash::crash_child_records_forever",
            "--nocapture",
            "--test-threads=1",
        ])
        .env("SUTURE_CRASH_CHILD", &path)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(2500));
    child.kill().unwrap(); // SIGKILL
    let killed_at = now_ns();
    child.wait().unwrap();

    // The damaged file reads linearly and says how far it got.
    let ins = inspect(&path).unwrap();
    assert!(!ins.read.complete, "a killed recording has no footer");
    assert!(ins.read.error.is_some());

    let fixed = dir.path().join("fixed.mcap");
    let rep = recover(&path, &fixed).unwrap();
    let mut all = Collect::default();
    let report = read_file(&fixed, &ReadOptions::default(), &mut all).unwrap();
    assert!(report.complete);
    assert_eq!(all.metadata.len(), 1);
    let seqs: Vec<u32> = all
        .messages
        .iter()
        .filter(|m| m.0.topic == "/primary/joint_states")
        .map(|m| m.1)
        .collect();
    assert!(!seqs.is_empty());
    assert!(
        seqs.iter().enumerate().all(|(i, s)| *s as usize == i),
        "no frame lost before the cut"
    );
    let last = report.last_log_time.unwrap();
    let lost_ms = (killed_at - last) as f64 * 1e-6;
    eprintln!(
        "kill -9: recovered {} frames ({} messages); last frame {:.0} ms before the kill",
        seqs.len(),
        rep.messages,
        lost_ms
    );
    assert!(lost_ms < 1000.0, "lost {lost_ms} ms (> 1 s)");
    assert!(seqs.len() > 1000, "{} frames in 2.5 s", seqs.len());
}
