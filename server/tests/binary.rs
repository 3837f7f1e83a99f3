//! The `suture` binary starts. This file also makes `cargo test --workspace` build
//! `target/<profile>/suture`. The process-level tests in `suture-tests` run that binary, and cargo
//! builds a package's binaries only for that package's own integration tests.

use std::process::Command;

/// `suture --version` exits 0 and names the program and this crate's version.
#[test]
fn the_binary_starts_and_names_its_version() {
    let out = match Command::new(env!("CARGO_BIN_EXE_suture"))
        .arg("--version")
        .output()
    {
        Ok(out) => out,
        Err(e) => panic!("the binary did not start: {e}"),
    };
    assert!(out.status.success(), "{out:?}");
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        text.trim(),
        format!("suture {}", env!("CARGO_PKG_VERSION")),
        "{text}"
    );
}
