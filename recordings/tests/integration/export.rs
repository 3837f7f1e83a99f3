//! Export: episodes from events, mapping for foreign bags, resampling, formats, manifest.

use std::path::{Path, PathBuf};

use suture_recordings::Arm;
use suture_recordings::export::{ExportOptions, Format, Mapping, Resample, SegmentSpec, export};

use crate::roundtrip::{JOINTS, signal, write_demo};
use crate::testutil::own_data;

pub fn opts(inputs: Vec<PathBuf>, out: &Path, format: Format) -> ExportOptions {
    ExportOptions {
        inputs,
        out_dir: out.to_path_buf(),
        format,
        resample: Resample::None,
        primitive: None,
        arm: None,
        stitch: None,
        time_range: None,
        maps: Vec::new(),
        segments: Vec::new(),
        software_version: "test".into(),
    }
}

fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header = lines
        .next()
        .unwrap()
        .split(',')
        .map(str::to_string)
        .collect();
    (
        header,
        lines
            .map(|l| l.split(',').map(str::to_string).collect())
            .collect(),
    )
}

fn col(header: &[String], name: &str) -> usize {
    header
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name}"))
}

#[test]
fn episodes_come_from_primitive_events() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("demo.mcap");
    write_demo(&src, 1000);
    let out = dir.path().join("csv");
    let report = export(&opts(vec![src.clone()], &out, Format::Csv), &mut |_| {}).unwrap();
    // approach (primary, frames 100..500) and handover (secondary, 100..900); the bite was aborted.
    let eps: Vec<_> = report
        .episodes
        .iter()
        .map(|e| (e.primitive.as_str(), e.arm.as_str(), e.frames))
        .collect();
    assert_eq!(
        eps,
        [("approach", "primary", 400), ("handover", "secondary", 800)]
    );
    assert_eq!(report.dropped_aborted, 1);
    let (h, rows) = read_csv(&out.join("approach.csv"));
    assert_eq!(
        &h[..7],
        [
            "episode_index",
            "frame_index",
            "timestamp",
            "t_norm",
            "primitive",
            "arm",
            "stitch_index"
        ]
    );
    assert_eq!(h.len(), 7 + 3 * JOINTS + 27 + 2, "{h:?}");
    assert_eq!(h.last().unwrap(), "cond_stitch");
    for (i, r) in rows.iter().enumerate() {
        let frame = 100 + i;
        for k in 0..JOINTS {
            let q: f64 = r[col(&h, &format!("q_{k}"))].parse().unwrap();
            assert_eq!(q, signal(Arm::Primary, frame, k), "row {i} joint {k}");
            let tau: f64 = r[col(&h, &format!("tau_{k}"))].parse().unwrap();
            assert_eq!(tau, signal(Arm::Primary, frame, k) * 3.0);
        }
        let tip_y: f64 = r[col(&h, "tip_y")].parse().unwrap();
        assert_eq!(tip_y, signal(Arm::Primary, frame, 0) * 2.0);
        let ws0: f64 = r[col(&h, "wrench_sensor_0")].parse().unwrap();
        assert_eq!(ws0, -signal(Arm::Primary, frame, 0));
        let jaw: f64 = r[col(&h, "jaw")].parse().unwrap();
        assert_eq!(jaw, signal(Arm::Primary, frame, 0) * 0.1);
        assert_eq!(r[col(&h, "cond_depth")], "0.004");
    }
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["sources"][0]["sha256"].as_str().unwrap().len(), 64);
    assert_eq!(manifest["episodes"][1]["arm"], "secondary");
    assert_eq!(manifest["dropped_aborted"], 1);
}

#[test]
fn filters_and_resampling() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("demo.mcap");
    write_demo(&src, 1000);
    let mut o = opts(vec![src.clone()], &dir.path().join("len"), Format::Csv);
    o.resample = Resample::Length { n: 50 };
    o.arm = Some("secondary".into());
    let report = export(&o, &mut |_| {}).unwrap();
    assert_eq!(report.episodes.len(), 1);
    assert_eq!(report.filtered_out, 1);
    let (h, rows) = read_csv(&dir.path().join("len/handover.csv"));
    assert_eq!(rows.len(), 50);
    assert_eq!(rows[49][col(&h, "t_norm")], "1");
    // Linear interpolation of a smooth signal: within 1e-6 of the signal at the sample time.
    for r in &rows {
        let t: f64 = r[col(&h, "timestamp")].parse().unwrap();
        let frame = 100.0 + t * 1000.0;
        let q0: f64 = r[col(&h, "q_0")].parse().unwrap();
        let (a, b) = (frame.floor() as usize, frame.ceil() as usize);
        let s = frame - frame.floor();
        let want = signal(Arm::Secondary, a, 0) * (1.0 - s) + signal(Arm::Secondary, b, 0) * s;
        assert!((q0 - want).abs() < 1e-9, "{q0} vs {want}");
    }
    let mut o = opts(vec![src], &dir.path().join("rate"), Format::Csv);
    o.resample = Resample::Rate { hz: 100.0 };
    o.primitive = Some("approach".into());
    let report = export(&o, &mut |_| {}).unwrap();
    assert_eq!(report.episodes.len(), 1);
    assert_eq!(
        report.episodes[0].frames, 40,
        "0.399 s at 100 Hz -> 40 samples"
    );
}

/// A bag written by Python mcap-ros2-support (tests/data/python_ros2.mcap): a lab's own topic
/// names through --map, one `unknown` episode per file, then a manual --segment.
#[test]
fn foreign_bag_with_mapping_and_segments() {
    let dir = tempfile::tempdir().unwrap();
    let mut o = opts(
        vec![own_data("python_ros2.mcap")],
        &dir.path().join("a"),
        Format::Csv,
    );
    o.maps = vec![
        Mapping::parse("q=/joint_states.position").unwrap(),
        Mapping::parse("dq=/joint_states.velocity").unwrap(),
        Mapping::parse("tip=/ee_pose").unwrap(),
        Mapping::parse("wrench_sensor=/ft.wrench").unwrap(),
    ];
    let report = export(&o, &mut |_| {}).unwrap();
    assert_eq!(report.episodes.len(), 1);
    assert_eq!(report.episodes[0].frames, 200);
    let (h, rows) = read_csv(&dir.path().join("a/unknown.csv"));
    let q3: f64 = rows[17][col(&h, "q_3")].parse().unwrap();
    assert_eq!(q3, (0.01f64 * 17.0 * 4.0).sin() + 0.1 * 3.0);
    let tip_x: f64 = rows[17][col(&h, "tip_x")].parse().unwrap();
    assert_eq!(tip_x, 0.1 * 17.0);
    assert_eq!(rows[17][col(&h, "tau_0")], "NaN", "unmapped fields are NaN");
    o.out_dir = dir.path().join("b");
    o.segments = vec![
        SegmentSpec::parse("reach:0.5..1.0").unwrap(),
        SegmentSpec::parse("pull:1.0..1.995").unwrap(),
    ];
    let report = export(&o, &mut |_| {}).unwrap();
    let eps: Vec<_> = report
        .episodes
        .iter()
        .map(|e| (e.primitive.as_str(), e.frames))
        .collect();
    assert_eq!(eps, [("reach", 50), ("pull", 100)]);
    // Bad arguments are errors naming what is wrong.
    assert!(
        Mapping::parse("elbow=/x.y")
            .unwrap_err()
            .to_string()
            .contains("NAME must be one of")
    );
    assert!(SegmentSpec::parse("reach:2..1").is_err());
    let toml = Mapping::parse_toml(
        "q = \"/joint_states.position\"\ntip = \"/ee_pose\"\n",
        "m.toml",
    )
    .unwrap();
    assert_eq!(toml.len(), 2);
}

#[test]
fn damaged_input_is_an_error_naming_file_and_offset() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("demo.mcap");
    write_demo(&src, 300);
    let bytes = std::fs::read(&src).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let err = export(
        &opts(vec![cut.clone()], &dir.path().join("o"), Format::Parquet),
        &mut |_| {},
    )
    .unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("cut.mcap") && msg.contains("byte offset"),
        "{msg}"
    );
    let missing = export(
        &opts(
            vec![dir.path().join("nope.mcap")],
            &dir.path().join("o"),
            Format::Parquet,
        ),
        &mut |_| {},
    );
    assert!(missing.unwrap_err().to_string().contains("nope.mcap"));
}
