//! `suture demo generate` through the real binary: the sessions hold every primitive of every
//! stitch in task order, the teleop input and force cue beside the joint states, the same seed
//! gives the same messages and another seed other ones, and `suture export` turns them into
//! one episode per segment.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use suture_tests::{ok, suture, tempdir};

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
    let expect = suture_tests::PRIMITIVE_ARMS;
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
    for p in suture_planner::PrimitiveKind::ALL.map(suture_planner::PrimitiveKind::as_str) {
        assert!(ex.join(format!("{p}.parquet")).is_file(), "{p}.parquet");
    }
    suture_tests::remove_scratch(&d);
}

#[test]
fn bad_arguments_are_refused_with_exit_2() {
    let out = suture(&["demo", "generate", "--count", "0", "--out", "/tmp/never"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--count"));
}

/// Held-out plans: drawn as the sessions' are (`--plans default`: the default plan moved by
/// millimetres; `--plans page`, the default: the plan page's distribution), each valid,
/// reproducible by seed.
#[test]
fn held_out_plans_are_drawn_valid_and_reproducible() {
    let dir = tempdir("plans");
    let list_of = |sub: &str, seed: &str, plans: &str| -> Vec<Value> {
        let out = ok(&suture(&[
            "demo",
            "plans",
            "--count",
            "3",
            "--seed",
            seed,
            "--stitches",
            "2",
            "--plans",
            plans,
            "--out",
            dir.join(sub).to_str().unwrap(),
        ]));
        let files: Vec<&str> = out.lines().collect();
        assert_eq!(files.len(), 3, "{out}");
        files
            .iter()
            .map(|f| {
                // Each one passes the planner's own validation through the CLI (exit 0).
                ok(&suture(&["plan", "validate", f]));
                serde_json::from_str(&std::fs::read_to_string(f).unwrap()).unwrap()
            })
            .collect()
    };
    let list = |sub: &str, seed: &str| list_of(sub, seed, "default");
    let a = list("a", "5");
    let default: Value = serde_json::from_str(&ok(&suture(&["plan", "default"]))).unwrap();
    for p in &a {
        assert_eq!(p["stitches"].as_array().unwrap().len(), 2);
        // Moved by at most the generator's jitter (0.15 cm), and moved.
        let mut moved = 0.0f64;
        for (s, d) in p["stitches"]
            .as_array()
            .unwrap()
            .iter()
            .zip(default["stitches"].as_array().unwrap())
        {
            for key in ["insertion_cm", "exit_cm"] {
                for (x, y) in s[key]
                    .as_array()
                    .unwrap()
                    .iter()
                    .zip(d[key].as_array().unwrap())
                {
                    let dx = (x.as_f64().unwrap() - y.as_f64().unwrap()).abs();
                    assert!(dx <= 0.15 + 1e-12, "{dx} cm");
                    moved = moved.max(dx);
                }
            }
        }
        assert!(moved > 1e-4, "the plan is the default plan");
    }
    assert_ne!(a[0], a[1]);
    assert_eq!(a, list("b", "5"), "same seed, same plans");
    assert_ne!(a, list("c", "6"));
    // From the page: up to 2 stitches each, incisions other than the default's, reproducible.
    let page = list_of("p", "5", "page");
    for p in &page {
        let n = p["stitches"].as_array().unwrap().len();
        assert!((1..=2).contains(&n), "{p}");
        assert_ne!(p["incision"], default["incision"], "{p}");
    }
    assert_ne!(page[0]["incision"], page[1]["incision"]);
    assert_eq!(page, list_of("q", "5", "page"));
    let out = suture(&["demo", "plans", "--count", "0", "--out", "/tmp/never"]);
    assert_eq!(out.status.code(), Some(2));
}

/// The first stitch's insertion and exit points (world, m) of a session, from its first segment
/// event's condition.
fn first_stitch(file: &std::path::Path) -> ([f64; 3], [f64; 3]) {
    let line = echo(file, "/suture/primitive");
    let first: Value = serde_json::from_str(line.lines().next().unwrap()).unwrap();
    let c: Value =
        serde_json::from_str(first["message"]["condition_json"].as_str().unwrap()).unwrap();
    let p = |k: &str| ["x", "y", "z"].map(|a| c[format!("{k}_{a}")].as_f64().unwrap());
    (p("insertion"), p("exit"))
}

/// `--plans page` (the default) draws each session's plan from the plan page's distribution:
/// the first stitches of four sessions lie centimetres apart with different bites; `--plans
/// default` keeps them within the default plan's few millimetres of jitter.
#[test]
fn sessions_are_drawn_from_the_plan_page_unless_told_otherwise() {
    let d = tempdir("demo-space");
    let sessions = |plans: &str| -> Vec<([f64; 3], [f64; 3])> {
        let dir = d.join(plans);
        ok(&suture(&[
            "demo",
            "generate",
            "--count",
            "4",
            "--seed",
            "8",
            "--stitches",
            "1",
            "--plans",
            plans,
            "--out",
            dir.to_str().unwrap(),
        ]));
        (0..4)
            .map(|i| first_stitch(&dir.join(format!("demo-8-{i:04}.mcap"))))
            .collect()
    };
    let dist = |a: &[f64; 3], b: &[f64; 3]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y) * (x - y))
            .sum::<f64>()
            .sqrt()
    };
    let spread = |s: &[([f64; 3], [f64; 3])]| {
        let mut m = 0.0f64;
        for a in s {
            for b in s {
                m = m.max(dist(&a.0, &b.0));
            }
        }
        m
    };
    let bites = |s: &[([f64; 3], [f64; 3])]| {
        let b: Vec<f64> = s.iter().map(|(i, e)| dist(i, e)).collect();
        b.iter().copied().fold(f64::MIN, f64::max) - b.iter().copied().fold(f64::MAX, f64::min)
    };
    let page = sessions("page");
    let default = sessions("default");
    assert!(spread(&page) > 0.01, "{page:?}");
    assert!(bites(&page) > 1e-3, "{page:?}");
    // Each axis moved by at most 1.5 mm: two points at most 2 sqrt(3) 1.5 mm apart.
    assert!(
        spread(&default) < 2.0 * 3f64.sqrt() * 1.5e-3 + 1e-9,
        "{default:?}"
    );
}
