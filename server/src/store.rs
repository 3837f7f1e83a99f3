//! Persistence in SQLite (rusqlite, bundled): runs with their plan and outcome, recordings
//! (every run and demonstration, as MCAP files in the data dir), and the audit log of every
//! command (time, client, command, result).
//!
//! One connection behind a `std::sync::Mutex`, used from blocking workers and handlers only
//! (never from the control thread). WAL journal, so a crash loses at most the last write. At
//! open, runs that never finished (the server died under them) are marked `interrupted`.

use std::path::Path;
use std::sync::Mutex;
use std::time::{SystemTime, UNIX_EPOCH};

use rusqlite::{Connection, OptionalExtension, params};
use serde::Serialize;

/// Errors of the store.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum StoreError {
    /// SQLite failed.
    #[error("database: {0}")]
    Sqlite(#[from] rusqlite::Error),
    /// The connection's lock was poisoned by a panic.
    #[error("the database lock is poisoned")]
    Poisoned,
}

/// `Result` with [`StoreError`].
pub type Result<T> = std::result::Result<T, StoreError>;

/// One run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunRow {
    /// Run id.
    pub id: i64,
    /// Start (Unix ms).
    pub started_ms: i64,
    /// End (Unix ms), `null` while running.
    pub finished_ms: Option<i64>,
    /// `completed`, `failed`, `aborted`, `interrupted`, or `null` while running.
    pub outcome: Option<String>,
    /// Stitches in the plan.
    pub total_stitches: i64,
    /// Stitches completed when it ended.
    pub completed_stitches: Option<i64>,
    /// The recording that holds it.
    pub recording_id: Option<i64>,
    /// The last error of the run, if any.
    pub error: Option<String>,
}

/// One recording (an MCAP file in the data dir).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RecordingRow {
    /// Recording id.
    pub id: i64,
    /// `run` or `demo`.
    pub kind: String,
    /// A name (the demo's name, or `run-<id>`).
    pub name: String,
    /// File name inside the data dir's `recordings/`.
    pub file: String,
    /// Start (Unix ms).
    pub started_ms: i64,
    /// End (Unix ms), `null` while recording.
    pub finished_ms: Option<i64>,
    /// `recording`, `complete`, `recovered` or `failed`.
    pub status: String,
    /// The run recorded in it, if any.
    pub run_id: Option<i64>,
    /// File size (bytes).
    pub bytes: i64,
    /// Frames per arm.
    pub frames: i64,
    /// Completed primitive segments.
    pub segments: i64,
}

/// One audit entry.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AuditRow {
    /// Sequence.
    pub id: i64,
    /// When (Unix ms).
    pub at_ms: i64,
    /// Who (peer address).
    pub client: String,
    /// What (`POST /api/v1/plan/go`).
    pub command: String,
    /// HTTP status of the outcome.
    pub status: i64,
}

const RUN_COLUMNS: &str =
    "id, started_ms, finished_ms, outcome, total_stitches, completed_stitches, recording_id, error";

fn run_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<RunRow> {
    Ok(RunRow {
        id: r.get(0)?,
        started_ms: r.get(1)?,
        finished_ms: r.get(2)?,
        outcome: r.get(3)?,
        total_stitches: r.get(4)?,
        completed_stitches: r.get(5)?,
        recording_id: r.get(6)?,
        error: r.get(7)?,
    })
}

const REC_COLUMNS: &str =
    "id, kind, name, file, started_ms, finished_ms, status, run_id, bytes, frames, segments";

fn recording_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<RecordingRow> {
    Ok(RecordingRow {
        id: r.get(0)?,
        kind: r.get(1)?,
        name: r.get(2)?,
        file: r.get(3)?,
        started_ms: r.get(4)?,
        finished_ms: r.get(5)?,
        status: r.get(6)?,
        run_id: r.get(7)?,
        bytes: r.get(8)?,
        frames: r.get(9)?,
        segments: r.get(10)?,
    })
}

/// The database.
#[derive(Debug)]
pub struct Store {
    conn: Mutex<Connection>,
}

/// Milliseconds since the Unix epoch.
pub fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

impl Store {
    /// Opens (creating) the database at `path`, marks unfinished runs `interrupted`.
    ///
    /// # Errors
    /// SQLite errors.
    pub fn open(path: &Path) -> Result<Self> {
        let conn = Connection::open(path)?;
        Self::init(conn)
    }

    fn init(conn: Connection) -> Result<Self> {
        conn.pragma_update(None, "journal_mode", "WAL")?;
        conn.pragma_update(None, "synchronous", "NORMAL")?;
        conn.execute_batch(
            "CREATE TABLE IF NOT EXISTS runs (
                id INTEGER PRIMARY KEY,
                started_ms INTEGER NOT NULL,
                finished_ms INTEGER,
                outcome TEXT,
                total_stitches INTEGER NOT NULL,
                completed_stitches INTEGER,
                plan_json TEXT NOT NULL,
                recording_id INTEGER,
                error TEXT
            );
            CREATE TABLE IF NOT EXISTS recordings (
                id INTEGER PRIMARY KEY AUTOINCREMENT,
                kind TEXT NOT NULL,
                name TEXT NOT NULL,
                file TEXT NOT NULL,
                started_ms INTEGER NOT NULL,
                finished_ms INTEGER,
                status TEXT NOT NULL,
                run_id INTEGER,
                bytes INTEGER NOT NULL DEFAULT 0,
                frames INTEGER NOT NULL DEFAULT 0,
                segments INTEGER NOT NULL DEFAULT 0
            );
            CREATE TABLE IF NOT EXISTS audit (
                id INTEGER PRIMARY KEY AUTOINCREMENT,
                at_ms INTEGER NOT NULL,
                client TEXT NOT NULL,
                command TEXT NOT NULL,
                status INTEGER NOT NULL
            );",
        )?;
        conn.execute(
            "UPDATE runs SET outcome = 'interrupted', finished_ms = ?1 WHERE outcome IS NULL",
            params![now_ms()],
        )?;
        Ok(Self {
            conn: Mutex::new(conn),
        })
    }

    fn conn(&self) -> Result<std::sync::MutexGuard<'_, Connection>> {
        self.conn.lock().map_err(|_| StoreError::Poisoned)
    }

    /// The id the next run gets (ids never repeat across restarts).
    ///
    /// # Errors
    /// SQLite errors.
    pub fn next_run_id(&self) -> Result<i64> {
        let c = self.conn()?;
        let max: Option<i64> = c
            .query_row("SELECT MAX(id) FROM runs", [], |r| r.get(0))
            .optional()?
            .flatten();
        Ok(max.unwrap_or(0) + 1)
    }

    /// Records a started run.
    ///
    /// # Errors
    /// SQLite errors.
    pub fn run_started(&self, id: i64, total_stitches: usize, plan_json: &str) -> Result<()> {
        self.conn()?.execute(
            "INSERT OR REPLACE INTO runs (id, started_ms, total_stitches, plan_json) VALUES (?1, ?2, ?3, ?4)",
            params![id, now_ms(), total_stitches as i64, plan_json],
        )?;
        Ok(())
    }

    /// Records how a run ended.
    ///
    /// # Errors
    /// SQLite errors.
    pub fn run_finished(
        &self,
        id: i64,
        outcome: &str,
        completed_stitches: usize,
        error: Option<&str>,
    ) -> Result<()> {
        self.conn()?.execute(
            "UPDATE runs SET outcome = ?2, finished_ms = ?3, completed_stitches = ?4, error = ?5
             WHERE id = ?1",
            params![id, outcome, now_ms(), completed_stitches as i64, error],
        )?;
        Ok(())
    }

    /// Links a run to the recording that holds it.
    ///
    /// # Errors
    /// SQLite errors.
    pub fn set_run_recording(&self, run_id: i64, recording_id: i64) -> Result<()> {
        self.conn()?.execute(
            "UPDATE runs SET recording_id = ?2 WHERE id = ?1",
            params![run_id, recording_id],
        )?;
        Ok(())
    }

    /// One run and its plan JSON.
    ///
    /// # Errors
    /// SQLite errors.
    pub fn run(&self, id: i64) -> Result<Option<(RunRow, String)>> {
        let c = self.conn()?;
        Ok(c.query_row(
            &format!("SELECT {RUN_COLUMNS}, plan_json FROM runs WHERE id = ?1"),
            params![id],
            |r| Ok((run_row(r)?, r.get(8)?)),
        )
        .optional()?)
    }

    /// Registers a new recording (status `recording`) and returns its id.
    ///
    /// # Errors
    /// SQLite errors.
    pub fn recording_started(
        &self,
        kind: &str,
        name: &str,
        file: &str,
        run_id: Option<i64>,
    ) -> Result<i64> {
        let c = self.conn()?;
        c.execute(
            "INSERT INTO recordings (kind, name, file, started_ms, status, run_id)
             VALUES (?1, ?2, ?3, ?4, 'recording', ?5)",
            params![kind, name, file, now_ms(), run_id],
        )?;
        Ok(c.last_insert_rowid())
    }

    /// Records how a recording ended.
    ///
    /// # Errors
    /// SQLite errors.
    pub fn recording_finished(
        &self,
        id: i64,
        status: &str,
        bytes: u64,
        frames: u64,
        segments: u64,
    ) -> Result<()> {
        self.conn()?.execute(
            "UPDATE recordings SET status = ?2, finished_ms = ?3, bytes = ?4, frames = ?5,
             segments = ?6 WHERE id = ?1",
            params![
                id,
                status,
                now_ms(),
                bytes as i64,
                frames as i64,
                segments as i64
            ],
        )?;
        Ok(())
    }

    /// Replaces a recording's file (after recovery) and status.
    ///
    /// # Errors
    /// SQLite errors.
    pub fn recording_recovered(&self, id: i64, file: &str, status: &str, bytes: u64) -> Result<()> {
        self.conn()?.execute(
            "UPDATE recordings SET file = ?2, status = ?3, bytes = ?4,
             finished_ms = COALESCE(finished_ms, ?5) WHERE id = ?1",
            params![id, file, status, bytes as i64, now_ms()],
        )?;
        Ok(())
    }

    /// Every recording, newest first.
    ///
    /// # Errors
    /// SQLite errors.
    pub fn recordings(&self) -> Result<Vec<RecordingRow>> {
        let c = self.conn()?;
        let mut st = c.prepare(&format!(
            "SELECT {REC_COLUMNS} FROM recordings ORDER BY id DESC"
        ))?;
        let rows = st.query_map([], recording_row)?;
        Ok(rows.collect::<std::result::Result<_, _>>()?)
    }

    /// One recording.
    ///
    /// # Errors
    /// SQLite errors.
    pub fn recording(&self, id: i64) -> Result<Option<RecordingRow>> {
        let c = self.conn()?;
        Ok(c.query_row(
            &format!("SELECT {REC_COLUMNS} FROM recordings WHERE id = ?1"),
            params![id],
            recording_row,
        )
        .optional()?)
    }

    /// Recordings that were still being written when the server stopped (crash).
    ///
    /// # Errors
    /// SQLite errors.
    pub fn unfinished_recordings(&self) -> Result<Vec<RecordingRow>> {
        let c = self.conn()?;
        let mut st = c.prepare(&format!(
            "SELECT {REC_COLUMNS} FROM recordings WHERE status = 'recording' ORDER BY id"
        ))?;
        let rows = st.query_map([], recording_row)?;
        Ok(rows.collect::<std::result::Result<_, _>>()?)
    }

    /// Every run, newest first.
    ///
    /// # Errors
    /// SQLite errors.
    pub fn runs(&self) -> Result<Vec<RunRow>> {
        let c = self.conn()?;
        let mut st = c.prepare(&format!("SELECT {RUN_COLUMNS} FROM runs ORDER BY id DESC"))?;
        let rows = st.query_map([], run_row)?;
        Ok(rows.collect::<std::result::Result<_, _>>()?)
    }

    /// Appends an audit entry.
    ///
    /// # Errors
    /// SQLite errors.
    pub fn audit(&self, client: &str, command: &str, status: u16) -> Result<()> {
        self.conn()?.execute(
            "INSERT INTO audit (at_ms, client, command, status) VALUES (?1, ?2, ?3, ?4)",
            params![now_ms(), client, command, i64::from(status)],
        )?;
        Ok(())
    }

    /// The newest `limit` audit entries, newest first.
    ///
    /// # Errors
    /// SQLite errors.
    pub fn audit_log(&self, limit: usize) -> Result<Vec<AuditRow>> {
        let c = self.conn()?;
        let mut st = c.prepare(
            "SELECT id, at_ms, client, command, status FROM audit ORDER BY id DESC LIMIT ?1",
        )?;
        let rows = st.query_map(params![limit as i64], |r| {
            Ok(AuditRow {
                id: r.get(0)?,
                at_ms: r.get(1)?,
                client: r.get(2)?,
                command: r.get(3)?,
                status: r.get(4)?,
            })
        })?;
        Ok(rows.collect::<std::result::Result<_, _>>()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_survive_a_restart_and_unfinished_ones_are_interrupted() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("suture.db");
        {
            let s = Store::open(&path).unwrap();
            assert_eq!(s.next_run_id().unwrap(), 1);
            s.run_started(1, 10, "{}").unwrap();
            s.run_finished(1, "completed", 10, None).unwrap();
            let rec = s
                .recording_started("run", "run-1", "run-1.mcap", Some(1))
                .unwrap();
            s.set_run_recording(1, rec).unwrap();
            s.recording_finished(rec, "complete", 100, 5, 2).unwrap();
            s.recording_started("demo", "d", "demo-2.mcap", None)
                .unwrap();
            s.run_started(2, 10, "{}").unwrap();
            s.audit("127.0.0.1:1", "POST /api/v1/plan/go", 202).unwrap();
        }
        let s = Store::open(&path).unwrap();
        let runs = s.runs().unwrap();
        assert_eq!(runs.len(), 2);
        assert_eq!(runs[0].outcome.as_deref(), Some("interrupted"));
        assert_eq!(runs[1].outcome.as_deref(), Some("completed"));
        assert_eq!(s.next_run_id().unwrap(), 3);
        assert_eq!(runs[1].recording_id, Some(1));
        let (_, plan) = s.run(1).unwrap().unwrap();
        assert_eq!(plan, "{}");
        assert!(s.run(9).unwrap().is_none());
        let recs = s.recordings().unwrap();
        assert_eq!(recs.len(), 2);
        assert_eq!(recs[1].segments, 2);
        let open = s.unfinished_recordings().unwrap();
        assert_eq!(open.len(), 1);
        assert_eq!(open[0].file, "demo-2.mcap");
        s.recording_recovered(open[0].id, "demo-2.recovered.mcap", "recovered", 7)
            .unwrap();
        assert_eq!(
            s.recording(open[0].id).unwrap().unwrap().status,
            "recovered"
        );
        let log = s.audit_log(10).unwrap();
        assert_eq!(log[0].command, "POST /api/v1/plan/go");
        assert_eq!(log[0].status, 202);
    }
}
