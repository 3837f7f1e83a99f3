//! ROS 2 bags from ros2/rosbag2's tests and the mcap crate's own test files.

use std::collections::BTreeMap;

use suture_recordings::{Collect, ReadOptions, Value, inspect, read_file, recover};

use crate::testutil::{own_data, shared_testdata};

/// `cdr_test` decodes field by field to what Python mcap-ros2-support decodes
/// (tests/data/cdr_test.expected.jsonl, made by tests/data/py_decode.py).
#[test]
fn cdr_test_bag_decodes_field_by_field() {
    let Some(dir) = shared_testdata("rosbag2/rosbag2_tests/resources/mcap/cdr_test") else {
        return;
    };
    let mut got = Collect::default();
    let report = read_file(
        &dir.join("cdr_test_0.mcap"),
        &ReadOptions::default(),
        &mut got,
    )
    .unwrap();
    assert!(report.complete);
    let expected = std::fs::read_to_string(own_data("cdr_test.expected.jsonl")).unwrap();
    let expected: Vec<serde_json::Value> = expected
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(got.messages.len(), expected.len());
    // Both lists are in file order per topic; compare per topic in order.
    let mut by_topic: BTreeMap<String, Vec<serde_json::Value>> = BTreeMap::new();
    for e in &expected {
        by_topic
            .entry(e["topic"].as_str().unwrap().to_string())
            .or_default()
            .push(e["value"].clone());
    }
    let mut ours: BTreeMap<String, Vec<serde_json::Value>> = BTreeMap::new();
    for (ch, _, _, _, data) in &got.messages {
        ours.entry(ch.topic.clone())
            .or_default()
            .push(ch.decode(data).unwrap().to_json());
    }
    for (topic, want) in &by_topic {
        let have = &ours[topic];
        assert_eq!(have.len(), want.len(), "{topic}");
        for (i, (h, w)) in have.iter().zip(want).enumerate() {
            for (field, wv) in w.as_object().unwrap() {
                assert_eq!(&h[field], wv, "{topic} message {i} field {field}");
            }
            assert_eq!(
                h.as_object().unwrap().len(),
                w.as_object().unwrap().len(),
                "{topic} message {i}"
            );
        }
    }
    // A spot check of the nested, defaulted and bounded parts, independent of the golden file.
    let arrays = ours["/array_topic"].last().unwrap();
    assert_eq!(
        arrays["string_values_default"],
        serde_json::json!(["", "max value", "min value"])
    );
    assert_eq!(
        arrays["int64_values_default"][2],
        serde_json::json!(i64::MIN)
    );
}

#[test]
fn wrong_rmw_bag_is_skipped_with_a_clear_message() {
    let Some(dir) = shared_testdata("rosbag2/rosbag2_tests/resources/mcap/wrong_rmw_test") else {
        return;
    };
    let ins = inspect(&dir.join("wrong_rmw_test_0.mcap")).unwrap();
    assert_eq!(ins.skipped, 7);
    for t in &ins.topics {
        let why = t.skip_reason.as_deref().unwrap();
        assert!(
            why.contains("'wrong_format'") && why.contains("cdr or json"),
            "{why}"
        );
    }
    let mut got = Collect::default();
    read_file(
        &dir.join("wrong_rmw_test_0.mcap"),
        &ReadOptions::default(),
        &mut got,
    )
    .unwrap();
    let err = got.messages[0]
        .0
        .decode(&got.messages[0].4)
        .unwrap_err()
        .to_string();
    assert!(err.contains("wrong_format"), "{err}");
}

#[test]
fn every_rosbag2_and_mcap_crate_file_reads() {
    let Some(root) = shared_testdata("rosbag2") else {
        return;
    };
    let mut n = 0;
    for f in glob::glob(&format!("{}/**/*.mcap", root.display())).unwrap() {
        let f = f.unwrap();
        let ins = inspect(&f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        assert!(ins.read.complete, "{}: {:?}", f.display(), ins.read.error);
        for t in &ins.topics {
            // rosbag2 stores the `.srv` text as the schema of service-event topics, which no
            // ros2msg parser (Python's included) accepts: skipped and counted, never fatal.
            let expected_skip =
                f.to_string_lossy().contains("wrong_rmw") || t.type_name.contains("/srv/");
            if expected_skip {
                assert_eq!(t.skipped, t.count, "{}: {t:?}", f.display());
                assert!(t.skip_reason.is_some());
            } else {
                assert_eq!(t.skipped, 0, "{}: {t:?}", f.display());
            }
        }
        n += 1;
    }
    assert!(n >= 15, "{n}");
    let Some(crate_dir) = shared_testdata("mcap-crate") else {
        return;
    };
    for name in [
        "compressed.mcap",
        "uncompressed.mcap",
        "zstd_chunk_with_padding.mcap",
    ] {
        let mut all = Collect::default();
        let report = read_file(&crate_dir.join(name), &ReadOptions::default(), &mut all).unwrap();
        assert!(report.complete && report.messages > 0, "{name}: {report:?}");
        let mut linear = Collect::default();
        read_file(
            &crate_dir.join(name),
            &ReadOptions {
                use_index: false,
                ..Default::default()
            },
            &mut linear,
        )
        .unwrap();
        assert_eq!(linear.messages.len(), all.messages.len(), "{name}");
    }
}

#[test]
fn chunk_not_closed_is_read_partially_and_recovered() {
    let Some(dir) = shared_testdata("mcap-crate") else {
        return;
    };
    let src = dir.join("chunk_not_closed.mcap");
    let ins = inspect(&src).unwrap();
    assert!(!ins.read.complete);
    assert!(ins.read.error.is_some());
    let out = tempfile::tempdir().unwrap();
    let fixed = out.path().join("fixed.mcap");
    let rep = recover(&src, &fixed).unwrap();
    assert!(!rep.read.complete);
    let mut all = Collect::default();
    let report = read_file(&fixed, &ReadOptions::default(), &mut all).unwrap();
    assert!(report.complete, "{report:?}");
    assert_eq!(report.messages, rep.messages);
    let _ = Value::Null;
}

/// Regression (issue 3, found by the fuzz target): a malformed uncompressed chunk makes mcap
/// 0.26's linear reader overflow; we report damage instead of panicking.
#[test]
fn issue3_fuzz_uncompressed_chunk_overflow_is_damage_not_a_panic() {
    let data = std::fs::read(own_data("fuzz_mcap_uncompressed_chunk_overflow.mcap")).unwrap();
    for use_index in [true, false] {
        let mut all = Collect::default();
        let opts = ReadOptions {
            use_index,
            ..Default::default()
        };
        match suture_recordings::read_bytes(&data, &opts, &mut all) {
            Ok(report) => assert!(!report.complete || report.messages == all.messages.len() as u64),
            Err(e) => assert!(!e.to_string().is_empty()),
        }
    }
}
