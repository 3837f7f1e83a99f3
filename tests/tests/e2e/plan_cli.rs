//! `suture plan ...` through the real binary: the plan JSON shape outside checks use, and the
//! exit codes of `validate` (0 valid, 1 invalid, 2 not a plan).
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] fns

use suture_tests::suture;

use serde_json::Value;

#[test]
fn default_plan_validates_and_edits_are_diagnosed() {
    let dir = std::env::temp_dir().join(format!("suture-plan-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = suture(&["plan", "default"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let plan: Value = serde_json::from_slice(&out.stdout).unwrap();
    let stitches = plan["stitches"].as_array().unwrap();
    assert_eq!(stitches.len(), 10);
    // Exits mirror insertions across the incision line, 5 mm bite each side.
    let (a, b) = (&plan["incision"]["start_cm"], &plan["incision"]["end_cm"]);
    let (ax, ay, bx, by) = (
        a[0].as_f64().unwrap(),
        a[1].as_f64().unwrap(),
        b[0].as_f64().unwrap(),
        b[1].as_f64().unwrap(),
    );
    let side = |p: &Value| {
        let (x, y) = (p[0].as_f64().unwrap(), p[1].as_f64().unwrap());
        ((bx - ax) * (y - ay) - (by - ay) * (x - ax)) / ((bx - ax).hypot(by - ay))
    };
    for s in stitches {
        let (d_in, d_out) = (side(&s["insertion_cm"]), side(&s["exit_cm"]));
        assert!(
            (d_in + d_out).abs() < 1e-9 && (d_in.abs() - 0.5).abs() < 1e-9,
            "{s}"
        );
    }
    let path = dir.join("plan.json");
    std::fs::write(&path, &out.stdout).unwrap();
    let p = path.to_str().unwrap();
    let v = suture(&["plan", "validate", p, "--json"]);
    assert_eq!(
        v.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&v.stdout)
    );
    let report: Value = serde_json::from_slice(&v.stdout).unwrap();
    assert_eq!(report["valid"], true);

    // Put stitch 3's exit on the insertion side: invalid, exit 1, a diagnostic for stitch 3.
    let mut bad = plan.clone();
    bad["stitches"][3]["exit_cm"] = bad["stitches"][3]["insertion_cm"].clone();
    bad["stitches"][3]["exit_cm"][0] =
        Value::from(bad["stitches"][3]["insertion_cm"][0].as_f64().unwrap() + 0.2);
    std::fs::write(&path, serde_json::to_vec(&bad).unwrap()).unwrap();
    let v = suture(&["plan", "validate", p, "--json"]);
    assert_eq!(v.status.code(), Some(1));
    let report: Value = serde_json::from_slice(&v.stdout).unwrap();
    assert_eq!(report["valid"], false);
    let diags = report["diagnostics"].as_array().unwrap();
    assert!(
        diags
            .iter()
            .any(|d| d["stitch"] == 3 && d["code"].is_string() && d["field"].is_string()),
        "{diags:?}"
    );

    // Not a plan: exit 2.
    std::fs::write(&path, b"{\"hello\": 1}").unwrap();
    assert_eq!(suture(&["plan", "validate", p]).status.code(), Some(2));
    suture_tests::remove_scratch(&dir);
}
