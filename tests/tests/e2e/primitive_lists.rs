//! One primitive list per language, checked against the Rust one
//! (`suture_planner::PrimitiveKind::ALL`) and the model folders (`suture_tests::PRIMITIVE_ARMS`):
//! the web's `PRIMITIVES` (`web/src/lib/types.ts`), the evaluation script's `PAIRS`
//! (`scripts/sim-eval.py`, whose `PRIMITIVES` derives from it), the pairs the shell scripts
//! train (`scripts/train-models.sh`, `scripts/sim-eval.sh`), and the Python trainer's
//! needle-frame primitives (`lfd/python/train_cnmp.py`). Reads the files as text.

use suture_planner::PrimitiveKind;
use suture_tests::{PRIMITIVE_ARMS, workspace_root};

fn read(path: &str) -> String {
    std::fs::read_to_string(workspace_root().join(path)).unwrap()
}

/// The text from `start` to the first `end` after it.
fn between<'a>(text: &'a str, start: &str, end: &str) -> &'a str {
    let from = text.find(start).unwrap_or_else(|| panic!("no {start:?}")) + start.len();
    let len = text[from..]
        .find(end)
        .unwrap_or_else(|| panic!("no {end:?}"));
    &text[from..from + len]
}

/// Every `"word"` in `text`, in order.
fn quoted(text: &str) -> Vec<String> {
    text.split('"')
        .skip(1)
        .step_by(2)
        .map(str::to_owned)
        .collect()
}

/// Every `primitive:arm` pair in `text`, in order.
fn colon_pairs(text: &str) -> Vec<(String, String)> {
    text.split_whitespace()
        .filter_map(|w| w.trim_end_matches(['\\', ';']).split_once(':'))
        .filter(|(_, arm)| *arm == "primary" || *arm == "secondary")
        .map(|(p, a)| (p.to_owned(), a.to_owned()))
        .collect()
}

fn rust_pairs() -> Vec<(String, String)> {
    PRIMITIVE_ARMS
        .iter()
        .map(|(p, a)| ((*p).to_owned(), (*a).to_owned()))
        .collect()
}

#[test]
fn every_language_lists_the_rust_primitives() {
    let rust: Vec<String> = PrimitiveKind::ALL
        .map(PrimitiveKind::as_str)
        .map(str::to_owned)
        .to_vec();
    let mut of_pairs: Vec<String> = Vec::new();
    for (p, _) in PRIMITIVE_ARMS {
        if !of_pairs.iter().any(|x| x == p) {
            of_pairs.push(p.to_owned());
        }
    }
    assert_eq!(
        of_pairs, rust,
        "PRIMITIVE_ARMS covers every primitive in task order"
    );

    let ts = read("web/src/lib/types.ts");
    let ts = quoted(between(&ts, "export const PRIMITIVES = [", "]"));
    assert_eq!(ts, rust, "web/src/lib/types.ts PRIMITIVES");

    let py = read("scripts/sim-eval.py");
    let py = quoted(between(&py, "PAIRS = [", "]"));
    let py: Vec<(String, String)> = py
        .chunks_exact(2)
        .map(|c| (c[0].clone(), c[1].clone()))
        .collect();
    assert_eq!(py, rust_pairs(), "scripts/sim-eval.py PAIRS");

    let train = read("scripts/train-models.sh");
    let train = colon_pairs(between(&train, "pairs=\"", "\""));
    assert_eq!(train, rust_pairs(), "scripts/train-models.sh pairs");

    let eval = read("scripts/sim-eval.sh");
    let eval = colon_pairs(between(&eval, "pairs=\"", "\""));
    assert_eq!(eval, rust_pairs(), "scripts/sim-eval.sh pairs");

    // The Python trainer's task frames: the primitives it puts in the needle frame are the
    // planner's (`TaskFrame::of`), every other one's is the stitch frame.
    let trainer = read("lfd/python/train_cnmp.py");
    let needle = quoted(between(&trainer, "NEEDLE_FRAME = (", ")"));
    let planner: Vec<String> = PrimitiveKind::ALL
        .into_iter()
        .filter(|k| suture_planner::TaskFrame::of(*k) == suture_planner::TaskFrame::Needle)
        .map(|k| k.as_str().to_owned())
        .collect();
    assert_eq!(needle, planner, "lfd/python/train_cnmp.py NEEDLE_FRAME");
}
