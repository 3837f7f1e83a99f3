//! Shared helpers.

use std::path::PathBuf;

/// `../shared/testdata/<sub>` relative to the workspace root, or None (and a printed skip).
pub fn shared_testdata(sub: &str) -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/testdata")
        .join(sub);
    if p.exists() {
        Some(p)
    } else {
        eprintln!(
            "SKIP: {} not present (needs ../shared/testdata)",
            p.display()
        );
        None
    }
}

/// `recordings/tests/data/<name>`.
pub fn own_data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
}

/// The interop Python (with mcap, mcap-ros2-support, pyarrow, numpy), from
/// `SUTURE_RECORDINGS_PYTHON` (set by `make test`), or None with a printed skip.
pub fn python() -> Option<PathBuf> {
    match std::env::var_os("SUTURE_RECORDINGS_PYTHON") {
        Some(p) if !p.is_empty() => {
            let p = PathBuf::from(p);
            assert!(
                p.exists(),
                "SUTURE_RECORDINGS_PYTHON={} does not exist",
                p.display()
            );
            Some(p)
        }
        _ => {
            eprintln!("SKIP: SUTURE_RECORDINGS_PYTHON not set (make test sets it)");
            None
        }
    }
}
