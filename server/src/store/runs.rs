//! Live runs' results in the store (schema 7): one row per run that ended, its document
//! (`RunSummary` as JSON: trajectory, strategy, outcome, times, metrics), so `GET /api/runs`
//! answers for the runs of before a restart too; and (schema 8) its samples, in the stored
//! series form of a trial's repeat, for the [`KEEP_SAMPLES`] newest runs (an older run keeps
//! its document and loses its samples, so a day of short runs does not fill the disk).

use super::{Store, StoreError};
use crate::doc::series::Series;
use controller::rig::RigKind;
use rusqlite::{params, OptionalExtension};

/// Runs whose samples are kept, per rig.
pub const KEEP_SAMPLES: usize = 200;

/// Schema 8.
pub(super) const SAMPLES: &str = "ALTER TABLE runs ADD COLUMN samples BLOB;";

/// Schema 7.
pub(super) const TABLE: &str = "CREATE TABLE runs (
        id INTEGER PRIMARY KEY,
        rig TEXT NOT NULL,
        doc TEXT NOT NULL
    );";

impl Store {
    /// Stores a live run's document and samples (a run id once: a second write replaces the
    /// first), and drops the samples of the runs beyond the newest [`KEEP_SAMPLES`].
    pub fn save_run(
        &self,
        id: u64,
        rig: &str,
        doc: &str,
        series: Option<&Series>,
    ) -> Result<(), StoreError> {
        let blob = series
            .map(Series::encode)
            .transpose()
            .map_err(StoreError::Series)?;
        self.write(|c| {
            let tx = c.unchecked_transaction()?;
            tx.execute(
                "INSERT OR REPLACE INTO runs (id, rig, doc, samples) VALUES (?1, ?2, ?3, ?4)",
                params![id as i64, rig, doc, blob],
            )?;
            tx.execute(
                "UPDATE runs SET samples = NULL WHERE rig = ?1 AND samples IS NOT NULL AND id < \
                 (SELECT MIN(id) FROM (SELECT id FROM runs WHERE rig = ?1 AND samples IS NOT \
                 NULL ORDER BY id DESC LIMIT ?2))",
                params![rig, KEEP_SAMPLES as i64],
            )?;
            tx.commit()?;
            Ok(())
        })
    }

    /// A run's samples (every channel, or only `only`): `Ok(None)` when the run has none kept.
    pub fn run_series(
        &self,
        kind: RigKind,
        id: u64,
        only: Option<&[&str]>,
    ) -> Result<Option<Series>, StoreError> {
        let blob: Option<Option<Vec<u8>>> = self.read(|c| {
            Ok(c.query_row(
                "SELECT samples FROM runs WHERE id = ?1 AND rig = ?2",
                params![id as i64, kind.name()],
                |r| r.get(0),
            )
            .optional()?)
        })?;
        match blob.flatten() {
            Some(b) => Series::decode(kind, b, only)
                .map(Some)
                .map_err(StoreError::Series),
            None => Ok(None),
        }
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
