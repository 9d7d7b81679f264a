//! Frequency-response jobs in the store (schema 9): one row per `POST
//! /api/identify/frequency`, its state and, when done, its document (`FrequencyDoc` as JSON).

use super::{now, Store, StoreError};
use rusqlite::{params, OptionalExtension};

/// Schema 9.
pub(super) const TABLE: &str = "CREATE TABLE frequency (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        rig TEXT NOT NULL,
        created TEXT NOT NULL,
        state TEXT NOT NULL,
        request TEXT NOT NULL,
        result TEXT,
        error TEXT
    );";

/// A stored job: (state, request, result, error).
pub type FrequencyRow = (String, String, Option<String>, Option<String>);

/// Jobs a stopped server left queued or running are aborted when the store opens.
pub(super) fn abort_unfinished(c: &rusqlite::Connection) -> Result<(), StoreError> {
    c.execute(
        "UPDATE frequency SET state = 'aborted', error = 'the server stopped while it ran' \
         WHERE state IN ('queued', 'running')",
        [],
    )?;
    Ok(())
}

impl Store {
    /// Stores a new queued job; its id.
    pub fn new_frequency(&self, rig: &str, request: &str) -> Result<i64, StoreError> {
        self.write(|c| {
            c.execute(
                "INSERT INTO frequency (rig, created, state, request) VALUES (?1, ?2, 'queued', ?3)",
                params![rig, now(), request],
            )?;
            Ok(c.last_insert_rowid())
        })
    }

    /// Sets a job's state, with its result or error.
    pub fn set_frequency(
        &self,
        id: i64,
        state: &str,
        result: Option<&str>,
        error: Option<&str>,
    ) -> Result<(), StoreError> {
        self.write(|c| {
            c.execute(
                "UPDATE frequency SET state = ?2, result = ?3, error = ?4 WHERE id = ?1",
                params![id, state, result, error],
            )?;
            Ok(())
        })
    }

    /// A job of `rig`.
    pub fn frequency(&self, id: i64, rig: &str) -> Result<Option<FrequencyRow>, StoreError> {
        self.read(|c| {
            Ok(c.query_row(
                "SELECT state, request, result, error FROM frequency WHERE id = ?1 AND rig = ?2",
                params![id, rig],
                |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)),
            )
            .optional()?)
        })
    }
}
