//! The official MCAP conformance inputs: every file reads, and the messages, schemas, channels,
//! attachments and metadata we report equal the expected JSON.

use std::collections::BTreeMap;
use std::path::Path;

use serde_json::Value as J;
use suture_recordings::{Collect, ReadMode, ReadOptions, read_file};

use crate::testutil::shared_testdata;

fn fields(rec: &J) -> BTreeMap<String, J> {
    rec["fields"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| (f[0].as_str().unwrap().to_string(), f[1].clone()))
        .collect()
}

fn bytes(v: &J) -> Vec<u8> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|b| b.as_str().unwrap().parse::<u8>().unwrap())
        .collect()
}

fn num(v: &J) -> u64 {
    v.as_str().unwrap().parse().unwrap()
}

type Msg = (u16, u32, u64, u64, Vec<u8>);

fn check_file(mcap: &Path, use_index: bool) -> ReadMode {
    let expected: J =
        serde_json::from_str(&std::fs::read_to_string(mcap.with_extension("json")).unwrap())
            .unwrap();
    let mut want_msgs: Vec<Msg> = Vec::new();
    let mut want_att = Vec::new();
    let mut want_meta = Vec::new();
    let mut want_channels = BTreeMap::new();
    let mut want_schemas = BTreeMap::new();
    for rec in expected["records"].as_array().unwrap() {
        let f = fields(rec);
        match rec["type"].as_str().unwrap() {
            "Message" => want_msgs.push((
                num(&f["channel_id"]) as u16,
                num(&f["sequence"]) as u32,
                num(&f["log_time"]),
                num(&f["publish_time"]),
                bytes(&f["data"]),
            )),
            "Attachment" => want_att.push((
                f["name"].as_str().unwrap().to_string(),
                f["media_type"].as_str().unwrap().to_string(),
                num(&f["log_time"]),
                num(&f["create_time"]),
                bytes(&f["data"]),
            )),
            "Metadata" => {
                let m: BTreeMap<String, String> =
                    serde_json::from_value(f["metadata"].clone()).unwrap();
                want_meta.push((f["name"].as_str().unwrap().to_string(), m));
            }
            "Channel" => {
                let m: BTreeMap<String, String> =
                    serde_json::from_value(f["metadata"].clone()).unwrap();
                want_channels.insert(
                    num(&f["id"]) as u16,
                    (
                        f["topic"].as_str().unwrap().to_string(),
                        f["message_encoding"].as_str().unwrap().to_string(),
                        num(&f["schema_id"]) as u16,
                        m,
                    ),
                );
            }
            "Schema" => {
                want_schemas.insert(
                    num(&f["id"]) as u16,
                    (
                        f["name"].as_str().unwrap().to_string(),
                        f["encoding"].as_str().unwrap().to_string(),
                        bytes(&f["data"]),
                    ),
                );
            }
            _ => {}
        }
    }
    let mut got = Collect::default();
    let opts = ReadOptions {
        use_index,
        ..ReadOptions::default()
    };
    let report =
        read_file(mcap, &opts, &mut got).unwrap_or_else(|e| panic!("{}: {e}", mcap.display()));
    assert!(report.complete, "{}: {:?}", mcap.display(), report.error);
    let mut got_msgs: Vec<Msg> = got
        .messages
        .iter()
        .map(|(c, s, l, p, d)| (c.id, *s, *l, *p, d.clone()))
        .collect();
    if report.mode == ReadMode::Indexed {
        // Indexed reading yields log-time order; the expected JSON lists file order.
        let key = |m: &Msg| (m.2, m.0, m.1, m.3);
        want_msgs.sort_by_key(key);
        got_msgs.sort_by_key(key);
    }
    assert_eq!(got_msgs, want_msgs, "{}: messages", mcap.display());
    let got_att: Vec<_> = got
        .attachments
        .iter()
        .map(|a| {
            (
                a.name.clone(),
                a.media_type.clone(),
                a.log_time,
                a.create_time,
                a.data.clone(),
            )
        })
        .collect();
    assert_eq!(got_att, want_att, "{}: attachments", mcap.display());
    let got_meta: Vec<_> = got
        .metadata
        .iter()
        .map(|m| (m.name.clone(), m.metadata.clone()))
        .collect();
    assert_eq!(got_meta, want_meta, "{}: metadata", mcap.display());
    for ch in &got.channels {
        let (topic, enc, sid, meta) = &want_channels[&ch.id];
        assert_eq!(
            (&ch.topic, &ch.message_encoding, ch.schema_id, &ch.metadata),
            (topic, enc, *sid, meta),
            "{}",
            mcap.display()
        );
        if ch.schema_id != 0 {
            let (name, enc, data) = &want_schemas[&ch.schema_id];
            assert_eq!(
                (&ch.schema_name, &ch.schema_encoding, &ch.schema_data),
                (name, enc, data),
                "{}",
                mcap.display()
            );
        }
    }
    assert_eq!(
        got.channels.len(),
        want_channels.len(),
        "{}: channels",
        mcap.display()
    );
    report.mode
}

#[test]
fn conformance_suite_reads_and_matches_expected_json() {
    let Some(root) = shared_testdata("mcap-conformance") else {
        return;
    };
    let mut files: Vec<_> = glob::glob(&format!("{}/*/*.mcap", root.display()))
        .unwrap()
        .map(Result::unwrap)
        .collect();
    files.sort();
    assert!(
        files.len() >= 400,
        "expected the 416 conformance files, found {}",
        files.len()
    );
    let (mut indexed, mut linear) = (0, 0);
    for f in &files {
        match check_file(f, true) {
            ReadMode::Indexed => indexed += 1,
            ReadMode::Linear => linear += 1,
        }
        // Linear reading must agree too, for every file.
        assert_eq!(check_file(f, false), ReadMode::Linear);
    }
    eprintln!(
        "conformance: {} files ({indexed} indexed, {linear} linear) match",
        files.len()
    );
    assert!(indexed > 0 && linear > 0);
}
