//! `suture demo generate` through the real binary: the sessions hold every primitive of every
//! stitch in task order, the teleop input and force cue beside the joint states, the same seed
//! gives the same messages and another seed other ones, and `suture export` turns them into
//! one episode per segment.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;
use common::{ok, suture, tempdir};

use serde_json::Value;

fn generate(dir: &std::path::Path, seed: &str) -> std::path::PathBuf {
    let out = ok(&suture(&[
        "demo",
        "generate",
        "--count",
        "1",
        "--seed",
        seed,
        "--stitches",
        "1",
        "--out",
        dir.to_str().unwrap(),
    ]));
    assert!(out.contains("1 sessions, 9 segments"), "{out}");
    dir.join(format!("demo-{seed}-0000.mcap"))
}

fn echo(file: &std::path::Path, topic: &str) -> String {
    ok(&suture(&[
        "recordings",
        "echo",
        file.to_str().unwrap(),
        "--topic",
        topic,
    ]))
}

#[test]
fn sessions_hold_every_primitive_reproducibly_and_export() {
    let d = tempdir("demo");
    let a = generate(&d.join("a"), "3");
    let b = generate(&d.join("b"), "3");
    let c = generate(&d.join("c"), "4");

    let inspect: Value = serde_json::from_str(&ok(&suture(&[
        "recordings",
        "inspect",
        a.to_str().unwrap(),
        "--json",
    ])))
    .unwrap();
    let segs: Vec<(String, String)> = inspect["segments"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            (
                s["primitive"].as_str().unwrap().to_owned(),
                s["arm"].as_str().unwrap().to_owned(),
            )
        })
        .collect();
    let expect = [
        ("approach", "primary"),
        ("grasp", "primary"),
        ("insert", "primary"),
        ("localize_tip", "primary"),
        ("pull_out", "secondary"),
        ("handover", "primary"),
        ("handover", "secondary"),
        ("knot", "primary"),
        ("knot", "secondary"),
    ];
    let mut got = segs.clone();
    got.sort();
    let mut want: Vec<(String, String)> = expect
        .iter()
        .map(|(p, a)| ((*p).to_owned(), (*a).to_owned()))
        .collect();
    want.sort();
    assert_eq!(got, want, "{inspect}");
    // Task order: the start times follow the primitive order of a stitch.
    let order: Vec<&str> = inspect["segments"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["primitive"].as_str().unwrap())
        .collect();
    let rank = |p: &str| expect.iter().position(|(q, _)| *q == p).unwrap();
    assert!(
        order.windows(2).all(|w| rank(w[0]) <= rank(w[1])),
        "{order:?}"
    );
    assert_eq!(inspect["aborted_segments"].as_u64(), Some(0), "{inspect}");
    let topics = inspect["topics"].to_string();
    for t in [
        "/teleop/primary/input",
        "/teleop/primary/force_cue",
        "/primary/joint_states",
    ] {
        assert!(topics.contains(t), "{t} missing: {topics}");
    }

    // Same seed, same messages; another seed, other ones.
    let ja = echo(&a, "/primary/joint_states");
    assert!(ja.lines().count() > 1000, "{} frames", ja.lines().count());
    assert_eq!(ja, echo(&b, "/primary/joint_states"));
    assert_ne!(ja, echo(&c, "/primary/joint_states"));

    let ex = d.join("export");
    ok(&suture(&[
        "export",
        a.to_str().unwrap(),
        "--out",
        ex.to_str().unwrap(),
        "--format",
        "parquet",
        "--quiet",
    ]));
    let manifest: Value =
        serde_json::from_str(&std::fs::read_to_string(ex.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(
        manifest["episodes"].as_array().unwrap().len(),
        9,
        "{manifest}"
    );
    for p in [
        "approach",
        "grasp",
        "insert",
        "localize_tip",
        "pull_out",
        "handover",
        "knot",
    ] {
        assert!(ex.join(format!("{p}.parquet")).is_file(), "{p}.parquet");
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn bad_arguments_are_refused_with_exit_2() {
    let out = suture(&["demo", "generate", "--count", "0", "--out", "/tmp/never"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--count"));
}
