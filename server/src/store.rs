//! The trial store: SQLite (rusqlite, WAL), with numbered schema migrations. Trials keep their
//! request, state, progress, result and sample series; uploaded trajectories are kept too.
//! Every write is its own transaction, so nothing completed is ever lost; on open, trials that
//! were queued or running when the server stopped are marked `aborted`.

use rusqlite::{params, Connection, OptionalExtension};
use std::path::Path;
use std::sync::Mutex;

/// Schema migrations, in order; the store records how many it has applied.
const MIGRATIONS: &[&str] = &[
    "CREATE TABLE trials (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        created TEXT NOT NULL,
        state TEXT NOT NULL,
        progress REAL NOT NULL DEFAULT 0,
        request TEXT NOT NULL,
        result TEXT,
        error TEXT
    );
    CREATE TABLE samples (
        trial_id INTEGER NOT NULL REFERENCES trials(id) ON DELETE CASCADE,
        strategy TEXT NOT NULL,
        repeat INTEGER NOT NULL,
        csv TEXT NOT NULL
    );
    CREATE INDEX samples_by_trial ON samples(trial_id);",
    "CREATE TABLE trajectories (
        rig TEXT NOT NULL,
        name TEXT NOT NULL,
        created TEXT NOT NULL,
        body TEXT NOT NULL,
        PRIMARY KEY (rig, name)
    );",
];

/// A stored trial.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialRow {
    /// Id.
    pub id: i64,
    /// RFC 3339 creation time.
    pub created: String,
    /// `queued`, `running`, `done`, `failed`, `aborted`.
    pub state: String,
    /// 0..1.
    pub progress: f64,
    /// The request, JSON text.
    pub request: String,
    /// The result document, JSON text.
    pub result: Option<String>,
    /// Why it failed.
    pub error: Option<String>,
}

/// The store. A std Mutex around one connection: held only inside these methods, never across
/// an await.
pub struct Store {
    conn: Mutex<Connection>,
    /// Trials marked aborted when the store was opened.
    pub aborted_on_open: usize,
}

fn now() -> String {
    humantime::format_rfc3339_seconds(std::time::SystemTime::now()).to_string()
}

fn err(e: rusqlite::Error) -> String {
    format!("the trial store failed: {e}")
}

impl Store {
    /// Opens (creating if missing) the store at `path`, migrates it, and aborts unfinished
    /// trials.
    pub fn open(path: &Path) -> Result<Store, String> {
        let conn = Connection::open(path)
            .map_err(|e| format!("cannot open the trial store {}: {e}", path.display()))?;
        conn.pragma_update(None, "journal_mode", "WAL")
            .map_err(err)?;
        conn.pragma_update(None, "synchronous", "NORMAL")
            .map_err(err)?;
        conn.pragma_update(None, "foreign_keys", "ON")
            .map_err(err)?;
        conn.busy_timeout(std::time::Duration::from_secs(5))
            .map_err(err)?;
        let version: usize = conn
            .query_row("PRAGMA user_version", [], |r| r.get::<_, i64>(0))
            .map_err(err)? as usize;
        if version > MIGRATIONS.len() {
            return Err(format!(
                "the trial store {} has schema version {version}, newer than this console's {}",
                path.display(),
                MIGRATIONS.len()
            ));
        }
        for (i, m) in MIGRATIONS.iter().enumerate().skip(version) {
            let tx = conn.unchecked_transaction().map_err(err)?;
            tx.execute_batch(m).map_err(err)?;
            tx.pragma_update(None, "user_version", (i + 1) as i64)
                .map_err(err)?;
            tx.commit().map_err(err)?;
        }
        let aborted = conn
            .execute(
                "UPDATE trials SET state = 'aborted', error = 'the server stopped while the trial \
                 was queued or running' WHERE state IN ('queued', 'running')",
                [],
            )
            .map_err(err)?;
        Ok(Store {
            conn: Mutex::new(conn),
            aborted_on_open: aborted,
        })
    }

    fn with<T>(&self, f: impl FnOnce(&Connection) -> rusqlite::Result<T>) -> Result<T, String> {
        let c = self.conn.lock().unwrap_or_else(|e| e.into_inner());
        f(&c).map_err(err)
    }

    /// Stores a new queued trial; returns its id.
    pub fn insert_trial(&self, request: &str) -> Result<i64, String> {
        self.with(|c| {
            c.execute(
                "INSERT INTO trials (created, state, request) VALUES (?1, 'queued', ?2)",
                params![now(), request],
            )?;
            Ok(c.last_insert_rowid())
        })
    }

    /// Updates a trial's state and progress.
    pub fn set_state(&self, id: i64, state: &str, progress: f64) -> Result<(), String> {
        self.with(|c| {
            c.execute(
                "UPDATE trials SET state = ?2, progress = ?3 WHERE id = ?1",
                params![id, state, progress],
            )
            .map(|_| ())
        })
    }

    /// Marks a trial done with its result.
    pub fn finish(&self, id: i64, result: &str) -> Result<(), String> {
        self.with(|c| {
            c.execute(
                "UPDATE trials SET state = 'done', progress = 1, result = ?2 WHERE id = ?1",
                params![id, result],
            )
            .map(|_| ())
        })
    }

    /// Marks a trial failed.
    pub fn fail(&self, id: i64, error: &str) -> Result<(), String> {
        self.with(|c| {
            c.execute(
                "UPDATE trials SET state = 'failed', error = ?2 WHERE id = ?1",
                params![id, error],
            )
            .map(|_| ())
        })
    }

    /// Stores one run's sample rows (CSV, no header).
    pub fn insert_samples(
        &self,
        id: i64,
        strategy: &str,
        repeat: u32,
        csv: &str,
    ) -> Result<(), String> {
        self.with(|c| {
            c.execute(
                "INSERT INTO samples (trial_id, strategy, repeat, csv) VALUES (?1, ?2, ?3, ?4)",
                params![id, strategy, repeat, csv],
            )
            .map(|_| ())
        })
    }

    fn row(r: &rusqlite::Row<'_>) -> rusqlite::Result<TrialRow> {
        Ok(TrialRow {
            id: r.get(0)?,
            created: r.get(1)?,
            state: r.get(2)?,
            progress: r.get(3)?,
            request: r.get(4)?,
            result: r.get(5)?,
            error: r.get(6)?,
        })
    }

    /// One trial.
    pub fn trial(&self, id: i64) -> Result<Option<TrialRow>, String> {
        self.with(|c| {
            c.query_row(
                "SELECT id, created, state, progress, request, result, error FROM trials WHERE id = ?1",
                params![id],
                Store::row,
            )
            .optional()
        })
    }

    /// The newest `limit` trials, newest first (without their results).
    pub fn trials(&self, limit: usize) -> Result<Vec<TrialRow>, String> {
        self.trials_before(i64::MAX, limit)
    }

    /// Up to `limit` trials with ids below `before`, newest first (without their results): one
    /// page of a cursor walk (the next page starts before the last id of this one).
    pub fn trials_before(&self, before: i64, limit: usize) -> Result<Vec<TrialRow>, String> {
        self.with(|c| {
            let mut st = c.prepare(
                "SELECT id, created, state, progress, request, NULL, error FROM trials \
                 WHERE id < ?1 ORDER BY id DESC LIMIT ?2",
            )?;
            let rows = st.query_map(params![before, limit as i64], Store::row)?;
            rows.collect()
        })
    }

    /// Deletes a finished trial and its samples in one transaction; false if there is none.
    pub fn delete_trial(&self, id: i64) -> Result<bool, String> {
        self.with(|c| {
            let tx = c.unchecked_transaction()?;
            tx.execute("DELETE FROM samples WHERE trial_id = ?1", params![id])?;
            let n = tx.execute("DELETE FROM trials WHERE id = ?1", params![id])?;
            tx.commit()?;
            Ok(n > 0)
        })
    }

    /// A trial's sample rows, in the order they were stored.
    pub fn samples(&self, id: i64) -> Result<Vec<String>, String> {
        self.with(|c| {
            let mut st = c.prepare("SELECT csv FROM samples WHERE trial_id = ?1 ORDER BY rowid")?;
            let rows = st.query_map(params![id], |r| r.get(0))?;
            rows.collect()
        })
    }

    /// Stores (or replaces) an uploaded trajectory's body (its JSON or CSV text).
    pub fn save_trajectory(&self, rig: &str, name: &str, body: &str) -> Result<(), String> {
        self.with(|c| {
            c.execute(
                "INSERT OR REPLACE INTO trajectories (rig, name, created, body) VALUES (?1, ?2, ?3, ?4)",
                params![rig, name, now(), body],
            )
            .map(|_| ())
        })
    }

    /// Deletes an uploaded trajectory; whether it existed.
    pub fn delete_trajectory(&self, rig: &str, name: &str) -> Result<bool, String> {
        self.with(|c| {
            c.execute(
                "DELETE FROM trajectories WHERE rig = ?1 AND name = ?2",
                params![rig, name],
            )
            .map(|n| n > 0)
        })
    }

    /// Every uploaded trajectory of a rig: (name, body).
    pub fn trajectories(&self, rig: &str) -> Result<Vec<(String, String)>, String> {
        self.with(|c| {
            let mut st =
                c.prepare("SELECT name, body FROM trajectories WHERE rig = ?1 ORDER BY name")?;
            let rows = st.query_map(params![rig], |r| Ok((r.get(0)?, r.get(1)?)))?;
            rows.collect()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trials_survive_a_reopen_and_unfinished_ones_are_aborted() {
        let dir = std::env::temp_dir().join(format!("lc-store-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.sqlite");
        let _ = std::fs::remove_file(&path);
        {
            let s = Store::open(&path).unwrap();
            let a = s.insert_trial("{\"a\":1}").unwrap();
            let b = s.insert_trial("{\"b\":2}").unwrap();
            s.set_state(b, "running", 0.5).unwrap();
            s.insert_samples(a, "dual", 0, "dual,0,0.0,1\n").unwrap();
            s.finish(a, "{\"ok\":true}").unwrap();
            s.save_trajectory("mapaman", "mine", "body").unwrap();
        }
        let s = Store::open(&path).unwrap();
        assert_eq!(s.aborted_on_open, 1);
        let t = s.trials(10).unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(t[0].state, "aborted");
        assert_eq!(t[1].state, "done");
        let a = s.trial(t[1].id).unwrap().unwrap();
        assert_eq!(a.result.as_deref(), Some("{\"ok\":true}"));
        assert_eq!(s.samples(a.id).unwrap(), vec!["dual,0,0.0,1\n".to_string()]);
        assert_eq!(s.trajectories("mapaman").unwrap().len(), 1);
        assert!(s.delete_trajectory("mapaman", "mine").unwrap());
        assert!(s.trial(999).unwrap().is_none());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
