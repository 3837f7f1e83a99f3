//! End-to-end and interoperability tests for suture. The tests live in `tests/e2e/`; they run the
//! real `suture` binary (built by cargo for this workspace) in a temporary directory. The
//! library holds what every test that starts a server needs, so the server crate's own suites
//! use it too.
#![deny(missing_docs)]

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};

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

/// Spawns `cmd` (a `suture serve ...` command line), reads the first stdout line
/// (`suture: UI at http://HOST:PORT/?token=T`) and keeps draining stdout on a thread so the
/// server never blocks on a full pipe.
///
/// # Errors
/// A message when the process does not start or its first line holds no UI URL.
pub fn spawn_server(mut cmd: Command) -> Result<Spawned, String> {
    let mut child = cmd
        .stdout(Stdio::piped())
        .spawn()
        .map_err(|e| format!("starting the server: {e}"))?;
    let stdout = child
        .stdout
        .take()
        .ok_or_else(|| "no stdout pipe".to_owned())?;
    let mut lines = BufReader::new(stdout).lines();
    let first = match lines.next() {
        Some(Ok(l)) => l,
        other => {
            let _ = child.kill();
            return Err(format!("the server printed no first line: {other:?}"));
        }
    };
    std::thread::Builder::new()
        .name("suture-stdout".to_owned())
        .spawn(move || for _ in lines {})
        .map_err(|e| format!("starting the stdout drain: {e}"))?;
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
            let _ = child.kill();
            Err(format!("no UI URL in the first line {first:?}"))
        }
    }
}
