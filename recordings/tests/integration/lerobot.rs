//! LeRobot export and import without Python: values against the closed-form signal the demo
//! recording holds, stats against direct computation, the v3.0 file roll-over, the v2.1
//! layout, and a hand-made v2.1 dataset in the older shape (variable-length lists, `names` as
//! `{"motors": [...]}`) imported. LeRobot's own code checks the same files in
//! `tests/tests/e2e/lerobot_cli.rs`.

use std::path::Path;
use std::sync::Arc;

use arrow_array::builder::{Float64Builder, ListBuilder};
use arrow_array::{ArrayRef, Float32Array, Int64Array, RecordBatch};
use arrow_schema::{Field, Schema};
use parquet::arrow::ArrowWriter;
use suture_recordings::Arm;
use suture_recordings::export::{Format, Resample, expand_inputs, export};
use suture_recordings::import::{ImportMap, ImportOptions, RobotJoint, import_lerobot};
use suture_recordings::lerobot::{Dataset, LerobotOptions, QUANTILES, Version};

use crate::export::opts;
use crate::roundtrip::{JOINTS, signal, write_demo};

fn lerobot(version: Version) -> Format {
    Format::Lerobot(LerobotOptions {
        version,
        ..LerobotOptions::default()
    })
}

/// Every frame of every episode: (episode index, [feature values], frame indices).
fn frames(ds: &Dataset, features: &[&str]) -> Vec<(u64, Vec<Vec<f64>>, Vec<i64>)> {
    let mut out = Vec::new();
    ds.read_episodes(features, None, &mut |e| {
        out.push((e.episode_index, e.values, e.frame_index));
        Ok(())
    })
    .unwrap();
    out
}

fn f32v(x: f64) -> f64 {
    f64::from(x as f32)
}

/// (arm, first recorded frame, frames) of the two completed segments `write_demo(1000)` holds,
/// in the order they end: the approach (primary, 100..500), the handover (secondary, 100..900).
const SEGMENTS: [(Arm, usize, usize, &str); 2] = [
    (Arm::Primary, 100, 400, "approach"),
    (Arm::Secondary, 100, 800, "handover"),
];

#[test]
fn v30_export_holds_the_recorded_signal() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("demo.mcap");
    write_demo(&src, 1000);
    let out = dir.path().join("v30");
    let report = export(&opts(vec![src], &out, lerobot(Version::V30)), &mut |_| {}).unwrap();
    assert_eq!(report.episodes.len(), 2);
    let ds = Dataset::open(&out).unwrap();
    assert_eq!(ds.version, "v3.0");
    assert_eq!(ds.fps, 1000.0, "the recording's own rate, measured");
    assert_eq!(ds.robot_type.as_deref(), Some("panda-wrist"));
    let state = ds.feature("observation.state").unwrap();
    let mut names: Vec<String> = (0..JOINTS).map(|i| format!("joint_{i}")).collect();
    names.push("jaw".into());
    assert_eq!(
        state.names, names,
        "joint names from the JointState messages"
    );
    assert_eq!(
        ds.feature("observation.condition").unwrap().names,
        ["depth", "stitch"]
    );
    for (e, (arm, _, n, task)) in SEGMENTS.iter().enumerate() {
        assert_eq!(ds.episodes[e].tasks, [*task]);
        assert_eq!(ds.episodes[e].length, *n as u64);
        assert_eq!(ds.episodes[e].arm.as_deref(), Some(arm.as_str()));
        assert_eq!(ds.episodes[e].stitch_index, Some(0));
    }
    let got = frames(
        &ds,
        &[
            "observation.state",
            "action",
            "observation.tip_pose",
            "observation.wrench",
            "observation.condition",
        ],
    );
    assert_eq!(got.len(), 2);
    for ((e, v, fi), (arm, first, n, _)) in got.iter().zip(SEGMENTS) {
        assert_eq!(fi, &(0..n as i64).collect::<Vec<_>>(), "episode {e}");
        let w = JOINTS + 1;
        for k in 0..n {
            let i = first + k;
            let s = signal(arm, i, 0);
            for j in 0..JOINTS {
                assert_eq!(v[0][k * w + j], f32v(signal(arm, i, j)), "q {e} {k} {j}");
                let next = (k + 1).min(n - 1) + first;
                assert_eq!(
                    v[1][k * w + j],
                    f32v(signal(arm, next, j)),
                    "action {e} {k} {j}"
                );
            }
            assert_eq!(v[0][k * w + JOINTS], f32v(s * 0.1), "jaw");
            assert_eq!(
                &v[2][k * 7..k * 7 + 7],
                &[s, s * 2.0, 0.5, 0.0, 0.6, 0.0, 0.8].map(f32v)
            );
            assert_eq!(
                &v[3][k * 6..k * 6 + 6],
                &[-s, 1.5, 2.5, 3.5, 4.5, 5.5].map(f32v)
            );
            assert_eq!(&v[4][k * 2..k * 2 + 2], &[f32v(0.004), 0.0]);
        }
    }
}

/// `meta/stats.json` against a direct computation on the exported values: min, max, mean, std
/// exactly (to double rounding), quantiles within one histogram bin of the empirical quantile
/// (the sample where the cumulative count reaches q * n), counts.
#[test]
fn stats_match_a_direct_computation() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("demo.mcap");
    write_demo(&src, 1000);
    let out = dir.path().join("v30");
    export(&opts(vec![src], &out, lerobot(Version::V30)), &mut |_| {}).unwrap();
    let ds = Dataset::open(&out).unwrap();
    let stats: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("meta/stats.json")).unwrap())
            .unwrap();
    for name in [
        "observation.state",
        "observation.tip_pose",
        "observation.velocity",
    ] {
        let w = ds.feature(name).unwrap().width();
        let all: Vec<f64> = frames(&ds, &[name])
            .into_iter()
            .flat_map(|(_, v, _)| v[0].clone())
            .collect();
        let n = all.len() / w;
        let s = &stats[name];
        assert_eq!(s["count"][0].as_u64(), Some(n as u64));
        for j in 0..w {
            let mut col: Vec<f64> = (0..n).map(|r| all[r * w + j]).collect();
            let mean = col.iter().sum::<f64>() / n as f64;
            let var = col.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
            col.sort_by(f64::total_cmp);
            let (lo, hi) = (col[0], col[n - 1]);
            let num = |k: &str| s[k][j].as_f64().unwrap();
            // serde_json (without float_roundtrip) may read a float one ulp off what was written.
            let ulps = |a: f64, b: f64| (a - b).abs() <= 2.0 * f64::EPSILON * b.abs();
            assert!(ulps(num("min"), lo) && ulps(num("max"), hi), "{name}[{j}]");
            let scale = mean.abs().max(var.sqrt()).max(1e-300);
            assert!(
                (num("mean") - mean).abs() <= 1e-12 * scale,
                "{name}[{j}] mean"
            );
            assert!(
                (num("std") - var.sqrt()).abs() <= 1e-9 * scale,
                "{name}[{j}] std"
            );
        }
    }
    // Quantiles, on a one-episode export (over episodes LeRobot averages them by count): each
    // lies within one bin of the empirical quantile.
    let one = dir.path().join("one.mcap");
    write_demo(&one, 1000);
    let out1 = dir.path().join("one");
    let mut o = opts(vec![one], &out1, lerobot(Version::V30));
    o.primitive = Some("handover".into());
    export(&o, &mut |_| {}).unwrap();
    let ds1 = Dataset::open(&out1).unwrap();
    let stats1: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out1.join("meta/stats.json")).unwrap())
            .unwrap();
    let v = frames(&ds1, &["observation.state"]).remove(0).1.remove(0);
    let w = JOINTS + 1;
    let n = v.len() / w;
    for j in 0..w {
        let mut col: Vec<f64> = (0..n).map(|r| v[r * w + j]).collect();
        col.sort_by(f64::total_cmp);
        let bin = (col[n - 1] - col[0] + 2e-10) / 5000.0;
        for (q, key) in QUANTILES.iter().zip(["q01", "q10", "q50", "q90", "q99"]) {
            let target = (q * n as f64).ceil() as usize;
            let empirical = col[target.clamp(1, n) - 1];
            let ours = stats1["observation.state"][key][j].as_f64().unwrap();
            assert!(
                (ours - empirical).abs() <= bin + 1e-12,
                "state[{j}] {key}: {ours} vs empirical {empirical} (bin {bin})"
            );
        }
    }
}

/// With a 1 MB data file limit, episodes spread over several files (never straddling two), the
/// metadata points at the right file and ranges, and every frame reads back.
#[test]
fn v30_data_files_roll_over_at_the_size_limit() {
    let dir = tempfile::tempdir().unwrap();
    let inputs: Vec<_> = (0..3)
        .map(|i| {
            let p = dir.path().join(format!("demo{i}.mcap"));
            write_demo(&p, 6000);
            p
        })
        .collect();
    let out = dir.path().join("v30");
    let mut o = opts(
        inputs,
        &out,
        Format::Lerobot(LerobotOptions {
            data_file_size_mb: 1,
            ..LerobotOptions::default()
        }),
    );
    o.resample = Resample::Rate { hz: 500.0 };
    let report = export(&o, &mut |_| {}).unwrap();
    assert_eq!(report.episodes.len(), 6);
    let ds = Dataset::open(&out).unwrap();
    assert_eq!(ds.fps, 500.0);
    let files = ds.data_files().to_vec();
    assert!(files.len() >= 3, "{files:?}");
    for (i, f) in files.iter().enumerate() {
        assert!(
            f.ends_with(format!("data/chunk-000/file-{i:03}.parquet")),
            "{f:?}"
        );
        let size = std::fs::metadata(f).unwrap().len();
        assert!(size < 3 << 20, "{f:?} is {size} bytes");
    }
    let meta = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(
        std::fs::File::open(out.join("meta/episodes/chunk-000/file-000.parquet")).unwrap(),
    )
    .unwrap()
    .build()
    .unwrap()
    .next()
    .unwrap()
    .unwrap();
    let col = |n: &str| -> Vec<i64> {
        meta.column_by_name(n)
            .unwrap()
            .as_any()
            .downcast_ref::<Int64Array>()
            .unwrap()
            .values()
            .to_vec()
    };
    let (from, to, file) = (
        col("dataset_from_index"),
        col("dataset_to_index"),
        col("data/file_index"),
    );
    let mut expect_from = 0;
    for e in 0..6 {
        assert_eq!(from[e], expect_from);
        assert_eq!(to[e] - from[e], ds.episodes[e].length as i64);
        expect_from = to[e];
        assert!(e == 0 || file[e] >= file[e - 1]);
    }
    // Each episode is wholly in the file its metadata names.
    let mut seen = 0usize;
    for (k, f) in files.iter().enumerate() {
        let b = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(
            std::fs::File::open(f).unwrap(),
        )
        .unwrap();
        for batch in b.build().unwrap() {
            let batch = batch.unwrap();
            let eps = batch
                .column_by_name("episode_index")
                .unwrap()
                .as_any()
                .downcast_ref::<Int64Array>()
                .unwrap()
                .values()
                .to_vec();
            for e in eps {
                assert_eq!(file[e as usize], k as i64, "episode {e} in file {k}");
                seen += 1;
            }
        }
    }
    assert_eq!(seen as u64, report.frames);
    let got = frames(&ds, &["observation.state"]);
    assert_eq!(got.len(), 6);
    assert_eq!(
        got.iter().map(|(_, _, f)| f.len() as u64).sum::<u64>(),
        report.frames
    );
}

#[test]
fn v21_layout_is_one_file_per_episode_and_json_lines() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("demo.mcap");
    write_demo(&src, 1000);
    let out = dir.path().join("v21");
    export(&opts(vec![src], &out, lerobot(Version::V21)), &mut |_| {}).unwrap();
    for e in 0..2 {
        assert!(
            out.join(format!("data/chunk-000/episode_{e:06}.parquet"))
                .is_file()
        );
    }
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("meta/info.json")).unwrap())
            .unwrap();
    assert_eq!(info["codebase_version"], "v2.1");
    assert_eq!(info["total_chunks"], 1);
    assert_eq!(info["total_videos"], 0);
    let lines = |name: &str| -> Vec<serde_json::Value> {
        std::fs::read_to_string(out.join("meta").join(name))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    };
    let eps = lines("episodes.jsonl");
    assert_eq!(eps[0]["tasks"][0], "approach");
    assert_eq!(eps[1]["arm"], "secondary");
    assert_eq!(lines("tasks.jsonl")[1]["task"], "handover");
    let st = lines("episodes_stats.jsonl");
    assert_eq!(st[0]["stats"]["observation.state"]["count"][0], 400);
    assert_eq!(st[1]["stats"]["frame_index"]["max"][0], 799);
    // Our reader reads it the same as v3.0.
    let ds = Dataset::open(&out).unwrap();
    assert_eq!(ds.version, "v2.1");
    assert_eq!(frames(&ds, &["observation.state"]).len(), 2);
}

/// A v2.1 dataset in the older shape (Open-H-Embodiment's generation): state as variable-length
/// float64 lists, element names as {"motors": [...]}, a robot with other joint names mapped by
/// index and scale; the import keeps every value.
#[test]
fn an_older_v21_dataset_imports_through_a_map() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("psm");
    std::fs::create_dir_all(root.join("meta")).unwrap();
    std::fs::create_dir_all(root.join("data/chunk-000")).unwrap();
    let info = serde_json::json!({
        "codebase_version": "v2.1", "robot_type": "dvrk_psm", "fps": 30, "chunks_size": 1000,
        "total_episodes": 2, "total_frames": 20, "total_tasks": 1,
        "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "features": {
            "observation.state": {"dtype": "float64", "shape": [3], "names": {"motors": ["psm_a", "psm_b", "psm_jaw"]}},
            "observation.images.endoscope": {"dtype": "video", "shape": [480, 640, 3], "names": ["height", "width", "channels"]},
            "annotation.phase": {"dtype": "int64", "shape": [1], "names": null},
            "timestamp": {"dtype": "float32", "shape": [1], "names": null},
            "frame_index": {"dtype": "int64", "shape": [1], "names": null},
            "episode_index": {"dtype": "int64", "shape": [1], "names": null},
            "index": {"dtype": "int64", "shape": [1], "names": null},
            "task_index": {"dtype": "int64", "shape": [1], "names": null},
        }
    });
    std::fs::write(root.join("meta/info.json"), info.to_string()).unwrap();
    std::fs::write(
        root.join("meta/tasks.jsonl"),
        "{\"task_index\": 0, \"task\": \"Tie a knot\"}\n",
    )
    .unwrap();
    std::fs::write(
        root.join("meta/episodes.jsonl"),
        "{\"episode_index\": 0, \"tasks\": [\"Tie a knot\"], \"length\": 10}\n{\"episode_index\": 1, \"tasks\": [\"Tie a knot\"], \"length\": 10}\n",
    )
    .unwrap();
    let value = |e: usize, i: usize, k: usize| 0.01 * (e * 10 + i) as f64 + 0.1 * k as f64;
    for e in 0..2 {
        let mut state = ListBuilder::new(Float64Builder::new());
        for i in 0..10 {
            for k in 0..3 {
                state.values().append_value(value(e, i, k));
            }
            state.append(true);
        }
        let cols: Vec<ArrayRef> = vec![
            Arc::new(state.finish()),
            // Phases 0 (frames 0..4), 1 (4..7), 2 (7..10).
            Arc::new(Int64Array::from_iter_values(
                (0..10).map(|i| (i >= 4) as i64 + (i >= 7) as i64),
            )),
            Arc::new(Float32Array::from_iter_values(
                (0..10).map(|i| i as f32 / 30.0),
            )),
            Arc::new(Int64Array::from_iter_values(0..10)),
            Arc::new(Int64Array::from(vec![e as i64; 10])),
            Arc::new(Int64Array::from_iter_values(
                (e as i64 * 10)..(e as i64 * 10 + 10),
            )),
            Arc::new(Int64Array::from(vec![0; 10])),
        ];
        let fields: Vec<Field> = [
            "observation.state",
            "annotation.phase",
            "timestamp",
            "frame_index",
            "episode_index",
            "index",
            "task_index",
        ]
        .iter()
        .zip(&cols)
        .map(|(n, c)| Field::new(*n, c.data_type().clone(), true))
        .collect();
        let batch = RecordBatch::try_new(Arc::new(Schema::new(fields)), cols).unwrap();
        let path = root.join(format!("data/chunk-000/episode_{e:06}.parquet"));
        let mut w =
            ArrowWriter::try_new(std::fs::File::create(&path).unwrap(), batch.schema(), None)
                .unwrap();
        w.write(&batch).unwrap();
        w.close().unwrap();
    }
    let map_text = r#"
arm = "secondary"
[primitives]
"Tie a knot" = "knot"
[joints]
j1 = "observation.state:psm_a"
j2 = { source = "observation.state[1]", scale = -1.0, offset = 0.5 }
j3 = 0.25
[fields]
jaw = "observation.state:psm_jaw"
"#;
    let map = ImportMap::parse_toml(map_text, "test map").unwrap();
    let joint = |n: &str| RobotJoint {
        name: n.into(),
        lower: -1.0,
        upper: 1.0,
    };
    let options = |map: ImportMap, out: &Path| ImportOptions {
        dataset: root.clone(),
        out_dir: out.to_path_buf(),
        map,
        robot_model: "test-3dof".into(),
        joints: vec![joint("j1"), joint("j2"), joint("j3")],
        urdf: None,
        software_version: "test".into(),
    };
    let recs = dir.path().join("recs");
    let report = import_lerobot(&options(map, &recs), &mut |_, _| {}).unwrap();
    assert_eq!(report.codebase_version, "v2.1");
    assert_eq!(report.frames, 20);
    assert_eq!(
        report.unused_features,
        ["annotation.phase", "observation.images.endoscope"]
    );
    assert_eq!(report.episodes[1].segments[0].primitive, "knot");
    // Back out flat: every value as mapped, at 30 fps.
    let flat = dir.path().join("flat");
    let files = expand_inputs(&[recs.to_string_lossy().into_owned()]).unwrap();
    let r = export(&opts(files, &flat, Format::Csv), &mut |_| {}).unwrap();
    assert_eq!(r.episodes.len(), 2);
    assert!(
        r.episodes
            .iter()
            .all(|e| e.arm == "secondary" && e.primitive == "knot")
    );
    let text = std::fs::read_to_string(flat.join("knot.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let at = |n: &str| header.iter().position(|h| *h == n).unwrap();
    for (row, line) in lines.enumerate() {
        let v: Vec<&str> = line.split(',').collect();
        let (e, i) = (row / 10, row % 10);
        let num = |n: &str| v[at(n)].parse::<f64>().unwrap();
        assert_eq!(num("episode_index") as usize, e);
        assert_eq!(num("q_0"), value(e, i, 0));
        assert_eq!(num("q_1"), -value(e, i, 1) + 0.5);
        assert_eq!(num("q_2"), 0.25);
        assert_eq!(num("jaw"), value(e, i, 2));
        assert!((num("timestamp") - i as f64 / 30.0).abs() < 1e-9);
        assert!(
            num("tip_x").is_nan() && num("dq_0").is_nan(),
            "no source: NaN"
        );
    }
    assert!(Path::new(&report.episodes[0].file).ends_with("episode_000000.mcap"));

    // Segments from an annotation column: phase 0 -> grasp, 1 -> none, 2 -> knot.
    let by_phase = ImportMap::parse_toml(
        &format!(
            "segment_by = \"annotation.phase\"\n{}",
            map_text.replace(
                "\"Tie a knot\" = \"knot\"",
                "\"0\" = \"grasp\"\n\"1\" = \"\"\n\"2\" = \"knot\""
            )
        ),
        "phase map",
    )
    .unwrap();
    let recs2 = dir.path().join("recs2");
    let report = import_lerobot(&options(by_phase, &recs2), &mut |_, _| {}).unwrap();
    let segs: Vec<(&str, usize, usize)> = report.episodes[0]
        .segments
        .iter()
        .map(|s| (s.primitive.as_str(), s.start_frame, s.end_frame))
        .collect();
    assert_eq!(segs, [("grasp", 0, 4), ("knot", 7, 10)]);
    let files = expand_inputs(&[recs2.to_string_lossy().into_owned()]).unwrap();
    let r = export(
        &opts(files, &dir.path().join("flat2"), Format::Csv),
        &mut |_| {},
    )
    .unwrap();
    let frames: Vec<(String, usize)> = r
        .episodes
        .iter()
        .map(|e| (e.primitive.clone(), e.frames))
        .collect();
    assert_eq!(
        frames,
        [
            ("grasp".into(), 4),
            ("knot".into(), 3),
            ("grasp".into(), 4),
            ("knot".into(), 3)
        ]
    );
}
