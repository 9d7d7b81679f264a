//! Live runs' results in the store (schema 7): one row per run that ended, its document
//! (`RunSummary` as JSON: trajectory, strategy, outcome, times, metrics), so `GET /api/runs`
//! answers for the runs of before a restart too.

use super::{Store, StoreError};
use rusqlite::{params, OptionalExtension};

/// Schema 7.
pub(super) const TABLE: &str = "CREATE TABLE runs (
        id INTEGER PRIMARY KEY,
        rig TEXT NOT NULL,
        doc TEXT NOT NULL
    );";

impl Store {
    /// Stores a live run's document (a run id once: a second write replaces the first).
    pub fn save_run(&self, id: u64, rig: &str, doc: &str) -> Result<(), StoreError> {
        self.write(|c| {
            c.execute(
                "INSERT OR REPLACE INTO runs (id, rig, doc) VALUES (?1, ?2, ?3)",
                params![id as i64, rig, doc],
            )?;
            Ok(())
        })
    }

    /// One run's document.
    pub fn run_doc(&self, id: u64, rig: &str) -> Result<Option<String>, StoreError> {
        self.read(|c| {
            Ok(c.query_row(
                "SELECT doc FROM runs WHERE id = ?1 AND rig = ?2",
                params![id as i64, rig],
                |r| r.get(0),
            )
            .optional()?)
        })
    }

    /// Up to `limit` run documents of `rig` with ids below `before`, newest first.
    pub fn run_docs(
        &self,
        rig: &str,
        before: u64,
        limit: usize,
    ) -> Result<Vec<(u64, String)>, StoreError> {
        self.read(|c| {
            let mut st = c.prepare(
                "SELECT id, doc FROM runs WHERE rig = ?1 AND id < ?2 ORDER BY id DESC LIMIT ?3",
            )?;
            let rows = st.query_map(
                params![rig, before.min(i64::MAX as u64) as i64, limit as i64],
                |r| Ok((r.get::<_, i64>(0)? as u64, r.get(1)?)),
            )?;
            Ok(rows.collect::<Result<_, _>>()?)
        })
    }
}
