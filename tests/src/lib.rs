//! End-to-end and interoperability tests for suture: every test that runs the real `suture`
//! binary lives here, in one test binary (`tests/e2e/`, a module per command family or API:
//! `api`, `foxglove`, `robot_model`, `*_cli`, and the learned and random-plan runs). They run the
//! binary cargo built for this workspace in a temporary directory; fixtures are in `data/`. This
//! library is the one harness: finding and running the binary, a started server, scratch
//! folders, JSON helpers.
#![deny(missing_docs)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

/// Every primitive and the arms that have a model of it (SPEC §6): the nine model folders a
/// complete set of learned models holds.
pub const PRIMITIVE_ARMS: [(&str, &str); 9] = [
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

/// A started `suture serve`: the process, the base URL (`http://127.0.0.1:PORT`) and the token.
#[derive(Debug)]
pub struct Spawned {
    /// The server process (kill it when done).
    pub child: Child,
    /// `http://HOST:PORT`, without `/api/v1`.
    pub base: String,
    /// The API token, from the UI URL the server prints first.
    pub token: String,
}

/// Why [`spawn_server`] got no server.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SpawnError {
    /// The process did not start.
    #[error("starting the server: {0}")]
    Start(std::io::Error),
    /// The command's stdout was not piped.
    #[error("no stdout pipe")]
    NoStdout,
    /// The process ended or failed before its first line.
    #[error("the server printed no first line ({0})")]
    NoFirstLine(String),
    /// The thread that drains stdout did not start.
    #[error("starting the stdout drain: {0}")]
    Drain(std::io::Error),
    /// The first line holds no `http://HOST:PORT/?token=T`.
    #[error("no UI URL in the first line {0:?}")]
    NoUrl(String),
}

/// Spawns `cmd` (a `suture serve ...` command line), reads the first stdout line
/// (`suture: UI at http://HOST:PORT/?token=T`) and keeps draining stdout on a thread so the
/// server never blocks on a full pipe.
///
/// # Errors
/// [`SpawnError`] when the process does not start or its first line holds no UI URL (the
/// process is killed then).
pub fn spawn_server(mut cmd: Command) -> Result<Spawned, SpawnError> {
    let mut child = cmd
        .stdout(Stdio::piped())
        .spawn()
        .map_err(SpawnError::Start)?;
    let Some(stdout) = child.stdout.take() else {
        stop(&mut child);
        return Err(SpawnError::NoStdout);
    };
    let mut lines = BufReader::new(stdout).lines();
    let first = match lines.next() {
        Some(Ok(l)) => l,
        other => {
            stop(&mut child);
            return Err(SpawnError::NoFirstLine(format!("{other:?}")));
        }
    };
    if let Err(e) = std::thread::Builder::new()
        .name("suture-stdout".to_owned())
        .spawn(move || for _ in lines {})
    {
        stop(&mut child);
        return Err(SpawnError::Drain(e));
    }
    let url = first
        .split_whitespace()
        .find(|w| w.starts_with("http://"))
        .and_then(|u| u.split_once("/?token="));
    match url {
        Some((base, token)) => Ok(Spawned {
            child,
            base: base.to_owned(),
            token: token.to_owned(),
        }),
        None => {
            stop(&mut child);
            Err(SpawnError::NoUrl(first))
        }
    }
}

/// Kills and reaps a process (a server a test is done with or gives up on). Both can only fail
/// when the process has already exited and been reaped, which is the state wanted, so their
/// errors are dropped.
pub fn stop(child: &mut Child) {
    let _ = child.kill();
    let _ = child.wait();
}

/// The workspace's root folder (the parent of this crate's).
pub fn workspace_root() -> PathBuf {
    let here = Path::new(env!("CARGO_MANIFEST_DIR"));
    here.parent().unwrap_or(here).to_path_buf()
}

/// The `suture` binary of this workspace: `SUTURE_BIN`, or the one cargo built next to this
/// test. `cargo test --workspace` (make test) builds it in the same invocation, with the same
/// features: `server/tests/binary.rs` is there so that cargo builds the server's binary at all;
/// a bare `cargo test -p suture-tests` does not, and runs whatever binary the last build left
/// there.
///
/// # Panics
/// When there is no such file (the test cannot run).
pub fn suture_bin() -> PathBuf {
    if let Some(p) = std::env::var_os("SUTURE_BIN") {
        return p.into();
    }
    // target/<profile>/deps/e2e-<hash>
    let bin = std::env::current_exe()
        .ok()
        .and_then(|exe| Some(exe.parent()?.parent()?.join("suture")));
    match bin {
        Some(bin) if bin.is_file() => bin,
        other => panic!(
            "{other:?} is missing: run this through `cargo test --workspace` with the features \
             of the Makefile's TORCH_FEATURES (make test-rust), or set SUTURE_BIN"
        ),
    }
}

/// Runs `suture ARGS...` and returns its output.
///
/// # Panics
/// When the binary cannot be started.
pub fn suture(args: &[&str]) -> Output {
    match Command::new(suture_bin()).args(args).output() {
        Ok(out) => out,
        Err(e) => panic!("running suture {args:?}: {e}"),
    }
}

/// Asserts exit 0 (printing stdout and stderr otherwise) and returns stdout.
///
/// # Panics
/// On any other exit.
pub fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "exit {:?}\nstdout: {}\nstderr: {}",
        out.status.code(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A JSON array of numbers.
///
/// # Panics
/// On anything else: a malformed CLI answer fails the test.
pub fn numbers(v: &serde_json::Value) -> Vec<f64> {
    let Some(items) = v.as_array() else {
        panic!("not a JSON array: {v}")
    };
    items
        .iter()
        .map(|x| x.as_f64().unwrap_or_else(|| panic!("not a number: {x}")))
        .collect()
}

/// A JSON array of arrays of numbers, row by row.
///
/// # Panics
/// As [`numbers`].
pub fn rows(v: &serde_json::Value) -> Vec<Vec<f64>> {
    let Some(items) = v.as_array() else {
        panic!("not a JSON array of rows: {v}")
    };
    items.iter().map(numbers).collect()
}

/// An empty folder under the temp dir, unique to this test process and `tag`.
///
/// # Panics
/// When it cannot be made.
pub fn tempdir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("suture-cli-{tag}-{}", std::process::id()));
    // Absent on a first run: only a leftover of an earlier process with this pid is removed.
    remove_scratch(&d);
    if let Err(e) = std::fs::create_dir_all(&d) {
        panic!("{}: {e}", d.display());
    }
    d
}

/// Removes a test's scratch folder, best effort: a folder that is already gone, or that the
/// OS' temp cleaner will take, is no test failure.
pub fn remove_scratch(dir: &Path) {
    let _ = std::fs::remove_dir_all(dir);
}
