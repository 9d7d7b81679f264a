//! The trial store: SQLite (rusqlite, WAL), with numbered schema migrations. Trials keep their
//! request, state, progress and result; each finished repeat is committed on its own, with its
//! metrics and its sample series (a [`Series`] in its compressed Parquet form), in one
//! transaction (a trial's `completed_repeats` is the count of those rows): whatever happens to
//! the server later, a repeat that finished is kept. On open, trials that were queued or running when the server
//! stopped are marked `aborted`, with what they had completed. Uploaded trajectories, live
//! runs' recordings and tunings (`store/tunes.rs`) are kept too.

use crate::doc::series::Series;
use crate::doc::wire::TrialState;
use controller::rig::RigKind;
use rusqlite::{params, Connection, OptionalExtension, Transaction};
use std::path::Path;
use std::sync::Mutex;

mod frequency;
mod people;
mod pool;
pub mod runs;
mod stream;
mod tunes;

pub use people::{AuditQuery, AuditRow, UserRow};
pub use stream::BlobChunks;

/// Why the store failed.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// SQLite failed.
    #[error("the trial store failed: {0}")]
    Sqlite(#[from] rusqlite::Error),
    /// The file could not be opened.
    #[error("cannot open the trial store {path}: {source}")]
    Open {
        /// Its path.
        path: String,
        /// Why.
        source: rusqlite::Error,
    },
    /// The file is from a newer console.
    #[error("the trial store {path} has schema version {found}, newer than this console's {ours}")]
    Newer {
        /// Its path.
        path: String,
        /// Its version.
        found: usize,
        /// Ours.
        ours: usize,
    },
    /// A stored sample series could not be read or written.
    #[error(transparent)]
    Series(#[from] crate::doc::series::SeriesError),
    /// A blocking store task panicked or was cancelled (the server is stopping).
    #[error("the store's worker failed: {0}")]
    Worker(#[from] tokio::task::JoinError),
    /// A recording was deleted or replaced while it was downloaded.
    #[error("the recording of run {0} changed while it was read")]
    Changed(u64),
}

/// One schema step.
enum Migration {
    Sql(&'static str),
    Rust(fn(&Transaction<'_>) -> Result<(), StoreError>),
}

/// Schema migrations, in order; the store records how many it has applied.
const MIGRATIONS: &[Migration] = &[
    Migration::Sql(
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
    ),
    Migration::Sql(
        "CREATE TABLE trajectories (
        rig TEXT NOT NULL,
        name TEXT NOT NULL,
        created TEXT NOT NULL,
        body TEXT NOT NULL,
        PRIMARY KEY (rig, name)
    );",
    ),
    Migration::Rust(repeats_table),
    // Schema 4: recordings of live runs (`"record": true`), one MCAP file each, by run id.
    Migration::Sql(
        "CREATE TABLE recordings (
        run_id INTEGER PRIMARY KEY,
        created TEXT NOT NULL,
        trajectory TEXT NOT NULL,
        mcap BLOB NOT NULL
    );",
    ),
    // Schema 5: the tunings of `POST /api/tunes` (`store/tunes.rs`).
    Migration::Sql(tunes::TABLE),
    // Schema 6: people, the audit trail, who ran a trial or a recording (`store/people.rs`).
    Migration::Sql(people::TABLES),
    // Schema 7: live runs' results (`store/runs.rs`).
    Migration::Sql(runs::TABLE),
    // Schema 8: live runs' samples (`store/runs.rs`).
    Migration::Sql(runs::SAMPLES),
    // Schema 9: frequency-response jobs (`store/frequency.rs`).
    Migration::Sql(frequency::TABLE),
];

/// Schema 3: one row per finished repeat, with its metrics and its series in the binary
/// column form; the CSV text of schema 1 is converted, row by row, and dropped.
fn repeats_table(tx: &Transaction<'_>) -> Result<(), StoreError> {
    tx.execute_batch(
        "CREATE TABLE repeats (
            trial_id INTEGER NOT NULL REFERENCES trials(id) ON DELETE CASCADE,
            ord INTEGER NOT NULL,
            strategy TEXT NOT NULL,
            repeat INTEGER NOT NULL,
            metrics TEXT,
            n INTEGER NOT NULL,
            samples BLOB NOT NULL,
            PRIMARY KEY (trial_id, ord, repeat)
        );
",
    )?;
    let old: Vec<(i64, String, i64, String, Option<String>)> = {
        let mut st = tx.prepare(
            "SELECT s.trial_id, s.strategy, s.repeat, s.csv, t.request FROM samples s \
             JOIN trials t ON t.id = s.trial_id ORDER BY s.rowid",
        )?;
        let rows = st.query_map([], |r| {
            Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?))
        })?;
        rows.collect::<Result<_, _>>()?
    };
    for (id, strategy, repeat, csv, request) in old {
        let kind = request
            .as_deref()
            .and_then(|r| serde_json::from_str::<serde_json::Value>(r).ok())
            .and_then(|v| v["rig"].as_str().and_then(RigKind::from_name))
            .or_else(|| legacy_rig(&csv));
        let Some(kind) = kind else { continue };
        let series = legacy_series(kind, &csv);
        let ord: i64 = tx.query_row(
            "SELECT COUNT(DISTINCT strategy) FROM repeats WHERE trial_id = ?1 AND strategy <> ?2",
            params![id, strategy],
            |r| r.get(0),
        )?;
        let blob = series.encode().map_err(StoreError::Series)?;
        tx.execute(
            "INSERT OR REPLACE INTO repeats (trial_id, ord, strategy, repeat, metrics, n, samples) \
             VALUES (?1, ?2, ?3, ?4, NULL, ?5, ?6)",
            params![id, ord, strategy, repeat, series.len() as i64, blob],
        )?;
    }
    tx.execute_batch("DROP TABLE samples;")?;
    Ok(())
}

/// The rig of a schema-1 CSV chunk without a recorded rig: by its column count.
fn legacy_rig(csv: &str) -> Option<RigKind> {
    let cols = csv.lines().next()?.split(',').count();
    [RigKind::Mapaman, RigKind::Rrr3]
        .into_iter()
        .find(|k| crate::doc::channels::channels(*k).len() + 3 == cols)
}

/// A schema-1 CSV chunk (`strategy,repeat,t_s,` then the channels; empty for no value).
fn legacy_series(kind: RigKind, csv: &str) -> Series {
    let mut s = Series::new(kind);
    for line in csv.lines() {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != s.names.len() + 3 {
            continue;
        }
        let Ok(t) = f[2].parse::<f64>() else { continue };
        s.t_s.push(t);
        for (col, v) in s.cols.iter_mut().zip(&f[3..]) {
            col.push(v.parse::<f32>().unwrap_or(f32::NAN));
        }
    }
    s
}

/// A stored trial.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialRow {
    /// Id.
    pub id: i64,
    /// RFC 3339 creation time.
    pub created: String,
    /// Where it is (stored by its wire name).
    pub state: TrialState,
    /// 0..1.
    pub progress: f64,
    /// The request, JSON text.
    pub request: String,
    /// The result document, JSON text.
    pub result: Option<String>,
    /// Why it failed, was aborted or cancelled.
    pub error: Option<String>,
    /// Repeats committed so far, over all strategies (counted in `repeats`, not kept apart).
    pub completed_repeats: u32,
    /// Who asked for it (`None`: a console without people, or a trial from before them).
    pub by: Option<String>,
}

/// A committed repeat, without its samples.
#[derive(Debug, Clone, PartialEq)]
pub struct RepeatRow {
    /// The strategy's place in the trial (0 first).
    pub ord: u32,
    /// The strategy.
    pub strategy: String,
    /// 0-based repeat.
    pub repeat: u32,
    /// Its metrics document (JSON text; none for repeats converted from schema 1).
    pub metrics: Option<String>,
    /// Samples.
    pub n: u64,
    /// Stored bytes of the series.
    pub bytes: u64,
}

/// A stored recording, without its bytes.
#[derive(Debug, Clone)]
pub struct RecordingRow {
    /// The live run's id.
    pub run_id: u64,
    /// When it was stored (RFC 3339).
    pub created: String,
    /// The run's trajectory.
    pub trajectory: String,
    /// Size of the MCAP file.
    pub bytes: u64,
    /// Who started the run (`None`: a console without people).
    pub by: Option<String>,
}

/// The store: one writer connection behind a std Mutex and a few read-only connections
/// (`store/pool.rs`), each held only inside these methods. Every method is blocking I/O: the
/// async server calls them through [`Store::call`], never on an async worker.
pub struct Store {
    writer: Mutex<Connection>,
    readers: pool::Readers,
    /// Trials marked aborted when the store was opened.
    pub aborted_on_open: usize,
}

pub(super) fn now() -> String {
    humantime::format_rfc3339_seconds(std::time::SystemTime::now()).to_string()
}

/// A trial's state is stored as its wire name (`queued`, `running`, ...); a name the console
/// does not know is a corrupt row, an error, never read as some other state.
impl rusqlite::types::ToSql for TrialState {
    fn to_sql(&self) -> rusqlite::Result<rusqlite::types::ToSqlOutput<'_>> {
        Ok(self.name().into())
    }
}

impl rusqlite::types::FromSql for TrialState {
    fn column_result(v: rusqlite::types::ValueRef<'_>) -> rusqlite::types::FromSqlResult<Self> {
        let name = v.as_str()?;
        TrialState::from_name(name).ok_or_else(|| {
            rusqlite::types::FromSqlError::Other(format!("unknown trial state `{name}`").into())
        })
    }
}

impl Store {
    /// Opens (creating if missing) the store at `path`, migrates it, and aborts unfinished
    /// trials (keeping their committed repeats).
    pub fn open(path: &Path) -> Result<Store, StoreError> {
        let conn = Connection::open(path).map_err(|source| StoreError::Open {
            path: path.display().to_string(),
            source,
        })?;
        conn.pragma_update(None, "journal_mode", "WAL")?;
        conn.pragma_update(None, "synchronous", "NORMAL")?;
        conn.pragma_update(None, "foreign_keys", "ON")?;
        conn.busy_timeout(std::time::Duration::from_secs(5))?;
        let version = conn.query_row("PRAGMA user_version", [], |r| r.get::<_, i64>(0))? as usize;
        if version > MIGRATIONS.len() {
            return Err(StoreError::Newer {
                path: path.display().to_string(),
                found: version,
                ours: MIGRATIONS.len(),
            });
        }
        for (i, m) in MIGRATIONS.iter().enumerate().skip(version) {
            let tx = conn.unchecked_transaction()?;
            match m {
                Migration::Sql(sql) => tx.execute_batch(sql)?,
                Migration::Rust(f) => f(&tx)?,
            }
            tx.pragma_update(None, "user_version", (i + 1) as i64)?;
            tx.commit()?;
        }
        let aborted = conn.execute(
            "UPDATE trials SET state = 'aborted', error = 'the server stopped while the trial \
             was ' || state || '; ' || (SELECT COUNT(*) FROM repeats r WHERE r.trial_id = \
             trials.id) || ' finished repeats were kept' WHERE state IN ('queued', 'running')",
            [],
        )?;
        tunes::abort_unfinished(&conn)?;
        frequency::abort_unfinished(&conn)?;
        Ok(Store {
            readers: pool::Readers::open(path, pool::READERS)?,
            writer: Mutex::new(conn),
            aborted_on_open: aborted,
        })
    }

    /// Runs `f` on the writer (writes are serialised).
    fn write<T>(
        &self,
        f: impl FnOnce(&Connection) -> Result<T, StoreError>,
    ) -> Result<T, StoreError> {
        let c = self.writer.lock().unwrap_or_else(|e| e.into_inner());
        f(&c)
    }

    /// Runs `f` on a read-only connection: it sees the last commit and waits for no writer.
    fn read<T>(
        &self,
        f: impl FnOnce(&Connection) -> Result<T, StoreError>,
    ) -> Result<T, StoreError> {
        f(&self.readers.lend())
    }

    /// Runs blocking store work on tokio's blocking pool: how the async handlers reach the
    /// store, so that no SQLite I/O runs on an async worker. The work's error is the store's,
    /// or a domain's that a store error converts into (the backlash estimate's, say).
    pub async fn call<T, E>(
        self: &std::sync::Arc<Self>,
        f: impl FnOnce(&Store) -> Result<T, E> + Send + 'static,
    ) -> Result<T, E>
    where
        T: Send + 'static,
        E: From<StoreError> + Send + 'static,
    {
        let store = self.clone();
        tokio::task::spawn_blocking(move || f(&store))
            .await
            .map_err(|e| E::from(StoreError::Worker(e)))?
    }

    /// Stores a new queued trial; returns its id.
    pub fn insert_trial(&self, request: &str) -> Result<i64, StoreError> {
        self.insert_trial_by(request, None)
    }

    /// Stores a new queued trial that `by` asked for; returns its id.
    pub fn insert_trial_by(&self, request: &str, by: Option<&str>) -> Result<i64, StoreError> {
        self.write(|c| {
            c.execute(
                "INSERT INTO trials (created, state, request, by) VALUES (?1, 'queued', ?2, ?3)",
                params![now(), request, by],
            )?;
            Ok(c.last_insert_rowid())
        })
    }

    /// Moves a queued trial to `running`; false if it is no longer queued (cancelled).
    pub fn start(&self, id: i64) -> Result<bool, StoreError> {
        self.write(|c| {
            Ok(c.execute(
                "UPDATE trials SET state = 'running' WHERE id = ?1 AND state = 'queued'",
                params![id],
            )? == 1)
        })
    }

    /// Commits one finished repeat: its metrics, its series and the trial's progress, in one
    /// transaction.
    #[allow(clippy::too_many_arguments)]
    pub fn commit_repeat(
        &self,
        id: i64,
        ord: u32,
        strategy: &str,
        repeat: u32,
        metrics: &str,
        series: &Series,
        progress: f64,
    ) -> Result<(), StoreError> {
        let blob = series.encode().map_err(StoreError::Series)?;
        self.write(|c| {
            let tx = c.unchecked_transaction()?;
            tx.execute(
                "INSERT INTO repeats (trial_id, ord, strategy, repeat, metrics, n, samples) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
                params![
                    id,
                    ord,
                    strategy,
                    repeat,
                    metrics,
                    series.len() as i64,
                    blob
                ],
            )?;
            tx.execute(
                "UPDATE trials SET progress = ?2 WHERE id = ?1",
                params![id, progress],
            )?;
            tx.commit()?;
            Ok(())
        })
    }

    /// Marks a trial done with its result.
    pub fn finish(&self, id: i64, result: &str) -> Result<(), StoreError> {
        self.write(|c| {
            c.execute(
                "UPDATE trials SET state = 'done', progress = 1, result = ?2 WHERE id = ?1",
                params![id, result],
            )?;
            Ok(())
        })
    }

    /// Ends a trial that did not finish: `failed`, `aborted` or `cancelled`, with the reason
    /// (its committed repeats stay).
    pub fn end(&self, id: i64, state: TrialState, reason: &str) -> Result<(), StoreError> {
        self.write(|c| {
            c.execute(
                "UPDATE trials SET state = ?2, error = ?3 WHERE id = ?1",
                params![id, state, reason],
            )?;
            Ok(())
        })
    }

    /// Cancels a trial that is still queued; false if it is not queued any more.
    pub fn cancel_queued(&self, id: i64) -> Result<bool, StoreError> {
        self.write(|c| {
            Ok(c.execute(
                "UPDATE trials SET state = 'cancelled', error = 'cancelled before it started' \
                 WHERE id = ?1 AND state = 'queued'",
                params![id],
            )? == 1)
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
            completed_repeats: r.get(7)?,
            by: r.get(8)?,
        })
    }

    /// One trial.
    pub fn trial(&self, id: i64) -> Result<Option<TrialRow>, StoreError> {
        self.read(|c| {
            Ok(c.query_row(
                "SELECT id, created, state, progress, request, result, error, \
                 (SELECT COUNT(*) FROM repeats r WHERE r.trial_id = trials.id), by \
                 FROM trials WHERE id = ?1",
                params![id],
                Store::row,
            )
            .optional()?)
        })
    }

    /// The newest `limit` trials, newest first (without their results).
    pub fn trials(&self, limit: usize) -> Result<Vec<TrialRow>, StoreError> {
        self.trials_before(i64::MAX, limit)
    }

    /// Up to `limit` trials with ids below `before`, newest first (without their results): one
    /// page of a cursor walk (the next page starts before the last id of this one).
    pub fn trials_before(&self, before: i64, limit: usize) -> Result<Vec<TrialRow>, StoreError> {
        self.trials_of(None, before, limit)
    }

    /// As [`Store::trials_before`], only the trials of `rig` (`None`: every rig's).
    pub fn trials_of(
        &self,
        rig: Option<&str>,
        before: i64,
        limit: usize,
    ) -> Result<Vec<TrialRow>, StoreError> {
        self.read(|c| {
            let mut st = c.prepare(
                "SELECT id, created, state, progress, request, NULL, error, \
                 (SELECT COUNT(*) FROM repeats r WHERE r.trial_id = trials.id), by \
                 FROM trials WHERE id < ?1 AND (?3 IS NULL OR (CASE WHEN json_valid(request) \
                 THEN json_extract(request, '$.rig') END) = ?3) ORDER BY id DESC LIMIT ?2",
            )?;
            let rows = st.query_map(params![before, limit as i64, rig], Store::row)?;
            Ok(rows.collect::<Result<_, _>>()?)
        })
    }

    /// Deletes a finished trial and its repeats in one transaction; false if there is none.
    pub fn delete_trial(&self, id: i64) -> Result<bool, StoreError> {
        self.write(|c| {
            let tx = c.unchecked_transaction()?;
            tx.execute("DELETE FROM repeats WHERE trial_id = ?1", params![id])?;
            let n = tx.execute("DELETE FROM trials WHERE id = ?1", params![id])?;
            tx.commit()?;
            Ok(n > 0)
        })
    }

    /// A trial's committed repeats (without their samples), in trial order: strategy by
    /// strategy, repeat by repeat.
    pub fn repeats(&self, id: i64) -> Result<Vec<RepeatRow>, StoreError> {
        self.read(|c| {
            let mut st = c.prepare(
                "SELECT ord, strategy, repeat, metrics, n, length(samples) FROM repeats \
                 WHERE trial_id = ?1 ORDER BY ord, repeat",
            )?;
            let rows = st.query_map(params![id], |r| {
                Ok(RepeatRow {
                    ord: r.get(0)?,
                    strategy: r.get(1)?,
                    repeat: r.get(2)?,
                    metrics: r.get(3)?,
                    n: r.get::<_, i64>(4)? as u64,
                    bytes: r.get::<_, i64>(5)? as u64,
                })
            })?;
            Ok(rows.collect::<Result<_, _>>()?)
        })
    }

    /// One repeat's stored series (the Parquet bytes), if it was committed.
    pub fn series_bytes(
        &self,
        id: i64,
        strategy: &str,
        repeat: u32,
    ) -> Result<Option<Vec<u8>>, StoreError> {
        self.read(|c| {
            Ok(c.query_row(
                "SELECT samples FROM repeats WHERE trial_id = ?1 AND strategy = ?2 AND repeat = ?3",
                params![id, strategy, repeat],
                |r| r.get(0),
            )
            .optional()?)
        })
    }

    /// One repeat's series, decoded (every channel, or only `only`).
    pub fn series(
        &self,
        kind: RigKind,
        id: i64,
        strategy: &str,
        repeat: u32,
        only: Option<&[&str]>,
    ) -> Result<Option<Series>, StoreError> {
        match self.series_bytes(id, strategy, repeat)? {
            Some(b) => Series::decode(kind, b, only)
                .map(Some)
                .map_err(StoreError::Series),
            None => Ok(None),
        }
    }

    /// Stores a live run's recording (an MCAP file).
    pub fn save_recording(
        &self,
        run_id: u64,
        trajectory: &str,
        mcap: &[u8],
    ) -> Result<(), StoreError> {
        self.write(|c| {
            c.execute(
                "INSERT OR REPLACE INTO recordings (run_id, created, trajectory, mcap) \
                 VALUES (?1, ?2, ?3, ?4)",
                params![run_id as i64, now(), trajectory, mcap],
            )?;
            Ok(())
        })
    }

    /// A run's recording, if there is one.
    pub fn recording(&self, run_id: u64) -> Result<Option<Vec<u8>>, StoreError> {
        self.read(|c| {
            Ok(c.query_row(
                "SELECT mcap FROM recordings WHERE run_id = ?1",
                params![run_id as i64],
                |r| r.get(0),
            )
            .optional()?)
        })
    }

    /// The stored recordings, newest first: run id, when, trajectory, bytes.
    pub fn recordings(&self) -> Result<Vec<RecordingRow>, StoreError> {
        self.read(|c| {
            let mut st = c.prepare(
                "SELECT run_id, created, trajectory, length(mcap), by FROM recordings \
                 ORDER BY run_id DESC",
            )?;
            let rows = st.query_map([], |r| {
                Ok(RecordingRow {
                    run_id: r.get::<_, i64>(0)? as u64,
                    created: r.get(1)?,
                    trajectory: r.get(2)?,
                    bytes: r.get::<_, i64>(3)? as u64,
                    by: r.get(4)?,
                })
            })?;
            Ok(rows.collect::<Result<_, _>>()?)
        })
    }

    /// Deletes a recording; false if there was none.
    pub fn delete_recording(&self, run_id: u64) -> Result<bool, StoreError> {
        self.write(|c| {
            Ok(c.execute(
                "DELETE FROM recordings WHERE run_id = ?1",
                params![run_id as i64],
            )? > 0)
        })
    }

    /// The largest run id ever recorded (live run ids continue after it across restarts).
    pub fn last_recorded_run(&self) -> Result<u64, StoreError> {
        self.read(|c| {
            Ok(
                c.query_row("SELECT COALESCE(MAX(run_id), 0) FROM recordings", [], |r| {
                    r.get::<_, i64>(0)
                })? as u64,
            )
        })
    }

    /// Stores (or replaces) an uploaded trajectory's body (its JSON or CSV text).
    pub fn save_trajectory(&self, rig: &str, name: &str, body: &str) -> Result<(), StoreError> {
        self.write(|c| {
            c.execute(
                "INSERT OR REPLACE INTO trajectories (rig, name, created, body) VALUES (?1, ?2, ?3, ?4)",
                params![rig, name, now(), body],
            )?;
            Ok(())
        })
    }

    /// Deletes an uploaded trajectory; whether it existed.
    pub fn delete_trajectory(&self, rig: &str, name: &str) -> Result<bool, StoreError> {
        self.write(|c| {
            Ok(c.execute(
                "DELETE FROM trajectories WHERE rig = ?1 AND name = ?2",
                params![rig, name],
            )? > 0)
        })
    }

    /// Every uploaded trajectory of a rig: (name, body).
    pub fn trajectories(&self, rig: &str) -> Result<Vec<(String, String)>, StoreError> {
        self.read(|c| {
            let mut st =
                c.prepare("SELECT name, body FROM trajectories WHERE rig = ?1 ORDER BY name")?;
            let rows = st.query_map(params![rig], |r| Ok((r.get(0)?, r.get(1)?)))?;
            Ok(rows.collect::<Result<_, _>>()?)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> (std::path::PathBuf, std::path::PathBuf) {
        let dir = std::env::temp_dir().join(format!("lc-store-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.sqlite");
        (dir, path)
    }

    fn series(n: usize) -> Series {
        let mut s = Series::new(RigKind::Mapaman);
        for k in 0..n {
            s.t_s.push(k as f64 * 0.01);
            for col in s.cols.iter_mut() {
                col.push((k as f32 * 0.1).sin());
            }
        }
        s
    }

    #[test]
    fn committed_repeats_survive_a_reopen_and_unfinished_trials_are_aborted() {
        let (dir, path) = scratch("reopen");
        {
            let s = Store::open(&path).unwrap();
            let a = s.insert_trial("{\"a\":1}").unwrap();
            let b = s.insert_trial("{\"b\":2}").unwrap();
            assert!(s.start(a).unwrap());
            assert!(!s.start(a).unwrap(), "a running trial does not start twice");
            s.commit_repeat(a, 0, "dual", 0, "{\"m\":1}", &series(50), 0.5)
                .unwrap();
            s.finish(a, "{\"ok\":true}").unwrap();
            assert!(s.start(b).unwrap());
            s.commit_repeat(b, 0, "single", 0, "{}", &series(10), 0.1)
                .unwrap();
            s.commit_repeat(b, 1, "dual", 0, "{}", &series(10), 0.2)
                .unwrap();
            // The same repeat twice is refused, and changes nothing.
            assert!(s
                .commit_repeat(b, 1, "dual", 0, "{}", &series(10), 0.9)
                .is_err());
            s.save_trajectory("mapaman", "mine", "body").unwrap();
        }
        let s = Store::open(&path).unwrap();
        assert_eq!(s.aborted_on_open, 1);
        let t = s.trials(10).unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(t[0].state, TrialState::Aborted);
        assert_eq!(t[0].completed_repeats, 2);
        assert_eq!(t[0].progress, 0.2);
        assert!(t[0]
            .error
            .as_deref()
            .unwrap()
            .contains("2 finished repeats"));
        let reps = s.repeats(t[0].id).unwrap();
        assert_eq!(
            reps.iter().map(|r| r.strategy.as_str()).collect::<Vec<_>>(),
            ["single", "dual"]
        );
        let a = s.trial(t[1].id).unwrap().unwrap();
        assert_eq!(a.state, TrialState::Done);
        assert_eq!(a.result.as_deref(), Some("{\"ok\":true}"));
        let back = s
            .series(RigKind::Mapaman, a.id, "dual", 0, None)
            .unwrap()
            .unwrap();
        let want = series(50);
        assert!(back
            .t_s
            .iter()
            .zip(&want.t_s)
            .all(|(a, b)| (a - b).abs() < 1e-9));
        assert_eq!(back.len(), want.len());
        assert!(back
            .cols
            .iter()
            .flatten()
            .zip(want.cols.iter().flatten())
            .all(|(a, b)| (a - b).abs() <= 1e-5));
        assert!(s
            .series(RigKind::Mapaman, a.id, "dual", 1, None)
            .unwrap()
            .is_none());
        assert_eq!(s.trajectories("mapaman").unwrap().len(), 1);
        assert!(s.delete_trajectory("mapaman", "mine").unwrap());
        assert!(s.delete_trial(a.id).unwrap());
        assert!(s.repeats(a.id).unwrap().is_empty());
        assert!(s.trial(999).unwrap().is_none());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn only_a_queued_trial_is_cancelled_in_the_store() {
        let (dir, path) = scratch("cancel");
        let s = Store::open(&path).unwrap();
        let a = s.insert_trial("{}").unwrap();
        assert!(s.cancel_queued(a).unwrap());
        assert!(!s.start(a).unwrap(), "a cancelled trial never starts");
        let b = s.insert_trial("{}").unwrap();
        assert!(s.start(b).unwrap());
        assert!(!s.cancel_queued(b).unwrap());
        assert_eq!(s.trial(a).unwrap().unwrap().state, TrialState::Cancelled);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_schema_1_store_is_migrated_with_its_csv_samples_converted() {
        let (dir, path) = scratch("migrate");
        let kind = RigKind::Mapaman;
        let n = crate::doc::channels::channels(kind).len();
        {
            let c = Connection::open(&path).unwrap();
            let Migration::Sql(m0) = &MIGRATIONS[0] else {
                panic!()
            };
            let Migration::Sql(m1) = &MIGRATIONS[1] else {
                panic!()
            };
            c.execute_batch(m0).unwrap();
            c.execute_batch(m1).unwrap();
            c.pragma_update(None, "user_version", 2).unwrap();
            c.execute(
                "INSERT INTO trials (created, state, request) VALUES ('x', 'done', '{}')",
                [],
            )
            .unwrap();
            let mut csv = String::new();
            for k in 0..3 {
                csv.push_str(&format!("dual,0,{:.4}", k as f64 * 0.01));
                for j in 0..n {
                    if j == 6 {
                        csv.push(',');
                    } else {
                        csv.push_str(&format!(",{:.5}", j as f64 + 0.5));
                    }
                }
                csv.push('\n');
            }
            // Broken rows are skipped: too few fields, a time that is no number.
            csv.push_str("dual,0\ndual,0,x");
            csv.push_str(&",1".repeat(n));
            csv.push('\n');
            c.execute(
                "INSERT INTO samples (trial_id, strategy, repeat, csv) VALUES (1, 'dual', 0, ?1)",
                params![csv],
            )
            .unwrap();
        }
        let s = Store::open(&path).unwrap();
        let t = s.trial(1).unwrap().unwrap();
        assert_eq!(t.completed_repeats, 1);
        let back = s.series(kind, 1, "dual", 0, None).unwrap().unwrap();
        assert_eq!(back.t_s, vec![0.0, 0.01, 0.02]);
        assert_eq!(back.cols[0], vec![0.5; 3]);
        assert!(back.cols[6].iter().all(|v| v.is_nan()));
        assert_eq!(back.cols[n - 1], vec![n as f32 - 0.5; 3]);
        // Opening again changes nothing.
        drop(s);
        let s = Store::open(&path).unwrap();
        assert_eq!(s.repeats(1).unwrap().len(), 1);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
