//! The tunings of `POST /api/tunes`: a bounded queue run one at a time by a worker thread of
//! their own (`controller::tune`, on all cores), and their documents in the store
//! (`store/tunes.rs`). A queued or running tuning is also held here, with its progress
//! (evaluations so far, which the store does not follow); the store has every document, the
//! result and trace of a finished one included. Should the store fail to take a finished
//! document, it is kept here for this server's run instead of being lost.

use crate::doc::wire::tunes::{TuneDoc, TuneResult, TuneState};
use crate::store::{Store, StoreError};
use crate::sync::lock;
use controller::tune::{tune_with, TuneConfig};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{mpsc, Arc, Mutex};

/// Tunings waiting behind the running one, at most.
pub const MAX_WAITING: usize = 2;

/// Tunings `GET /api/tunes` lists, the newest (older ones stay readable by id).
pub const LISTED: usize = 32;

/// A queued or running tuning.
struct Active {
    state: TuneState,
    evaluations: Arc<AtomicUsize>,
    iterations: u64,
}

impl Active {
    fn doc(&self, id: u64) -> TuneDoc {
        TuneDoc {
            id,
            state: self.state,
            evaluations: self.evaluations.load(Ordering::Relaxed),
            iterations: self.iterations,
            error: None,
            result: None,
        }
    }
}

struct Job {
    id: u64,
    cfg: TuneConfig,
    trajectory: String,
    evaluations: Arc<AtomicUsize>,
}

#[derive(Default)]
struct Shared {
    active: Mutex<BTreeMap<u64, Active>>,
    /// Finished documents the store would not take (its error was logged).
    unsaved: Mutex<BTreeMap<u64, TuneDoc>>,
}

/// The queue and the tunings.
#[derive(Default)]
pub struct Tunes {
    shared: Arc<Shared>,
    tx: Mutex<Option<mpsc::Sender<Job>>>,
}

/// Why a tuning was not queued.
#[derive(Debug)]
pub enum SubmitError {
    /// The queue is full (the sentence says so).
    Busy(String),
    /// The store could not take it.
    Store(StoreError),
}

/// What [`Tunes::delete`] did.
#[derive(Debug, PartialEq, Eq)]
pub enum Deleted {
    /// It is gone.
    Yes,
    /// There is no such tuning.
    NotFound,
    /// It is queued or running.
    Active,
}

fn text(doc: &TuneDoc) -> String {
    // A TuneDoc has string keys and numbers only (NaN becomes null): it always serialises.
    serde_json::to_string(doc).unwrap_or_default()
}

/// A stored document; a damaged one reads as a failed tuning that says so, so that one bad
/// row neither hides the others nor stops the server.
fn parse(id: u64, text: &str) -> TuneDoc {
    match serde_json::from_str::<TuneDoc>(text) {
        Ok(d) => TuneDoc { id, ..d },
        Err(e) => TuneDoc {
            id,
            state: TuneState::Failed,
            evaluations: 0,
            iterations: 0,
            error: Some(format!(
                "the stored document of this tuning is damaged: {e}"
            )),
            result: None,
        },
    }
}

fn worker(shared: Arc<Shared>, store: Arc<Store>, rx: mpsc::Receiver<Job>) {
    for job in rx {
        let iterations = job.cfg.iterations;
        if let Some(a) = lock(&shared.active).get_mut(&job.id) {
            a.state = TuneState::Running;
            let doc = a.doc(job.id);
            if let Err(e) = store.update_tune(job.id as i64, TuneState::Running, &text(&doc)) {
                tracing::warn!("tuning {}: the store did not take its start: {e}", job.id);
            }
        }
        let evaluations = job.evaluations.clone();
        // A panic in the search fails this tuning, not the worker and the ones behind it.
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            tune_with(&job.cfg, &|n| {
                evaluations.store(n, Ordering::Relaxed);
                true
            })
        }))
        .map_err(|_| "the tuning stopped on an internal error".to_string())
        .and_then(|r| r.map_err(|e| e.to_string()));
        let mut doc = TuneDoc {
            id: job.id,
            state: TuneState::Done,
            evaluations: job.evaluations.load(Ordering::Relaxed),
            iterations,
            error: None,
            result: None,
        };
        match r {
            Ok(t) => doc.result = Some(TuneResult::of(&job.cfg, &job.trajectory, &t)),
            Err(err) => {
                doc.state = TuneState::Failed;
                doc.error = Some(err);
            }
        }
        let state = if doc.result.is_some() {
            TuneState::Done
        } else {
            TuneState::Failed
        };
        if let Err(e) = store.update_tune(job.id as i64, state, &text(&doc)) {
            tracing::warn!(
                "tuning {}: the store did not take its result (kept in memory): {e}",
                job.id
            );
            lock(&shared.unsaved).insert(job.id, doc);
        }
        lock(&shared.active).remove(&job.id);
    }
}

impl Tunes {
    /// Queues a tuning of rig `rig` (stored first, so it has its id). Nothing is queued or
    /// stored when the queue is full or the store fails; should the worker have stopped, the
    /// stored tuning is marked failed and the call answers busy.
    pub fn submit(
        &self,
        store: &Arc<Store>,
        rig: &str,
        cfg: TuneConfig,
        trajectory: String,
    ) -> Result<TuneDoc, SubmitError> {
        let mut active = lock(&self.shared.active);
        if active.len() > MAX_WAITING {
            return Err(SubmitError::Busy(format!(
                "{} tunings are queued or running; the limit is {}",
                active.len(),
                MAX_WAITING + 1
            )));
        }
        let entry = Active {
            state: TuneState::Queued,
            evaluations: Arc::new(AtomicUsize::new(0)),
            iterations: cfg.iterations,
        };
        let id = store
            .insert_tune(rig, TuneState::Queued, |id| text(&entry.doc(id as u64)))
            .map_err(SubmitError::Store)? as u64;
        let job = Job {
            id,
            cfg,
            trajectory,
            evaluations: entry.evaluations.clone(),
        };
        let doc = entry.doc(id);
        let mut tx = lock(&self.tx);
        let sender = tx.get_or_insert_with(|| {
            let (tx, rx) = mpsc::channel();
            let (shared, store) = (self.shared.clone(), store.clone());
            let _ = std::thread::Builder::new()
                .name("tunes".into())
                .spawn(move || worker(shared, store, rx));
            tx
        });
        if sender.send(job).is_err() {
            let why = "the tuning worker has stopped";
            let failed = TuneDoc {
                state: TuneState::Failed,
                error: Some(why.into()),
                ..doc
            };
            let _ = store.update_tune(id as i64, TuneState::Failed, &text(&failed));
            return Err(SubmitError::Busy(why.into()));
        }
        active.insert(id, entry);
        Ok(doc)
    }

    /// A tuning's document by id: its live progress while active, else as stored.
    pub fn get(&self, store: &Store, id: u64) -> Result<Option<TuneDoc>, StoreError> {
        if let Some(a) = lock(&self.shared.active).get(&id) {
            return Ok(Some(a.doc(id)));
        }
        if let Some(v) = lock(&self.shared.unsaved).get(&id) {
            return Ok(Some(v.clone()));
        }
        let Ok(row) = i64::try_from(id) else {
            return Ok(None);
        };
        Ok(store.tune(row)?.map(|(_, t)| parse(id, &t)))
    }

    /// The newest [`LISTED`] tunings, newest first.
    pub fn list(&self, store: &Store) -> Result<Vec<TuneDoc>, StoreError> {
        // The active ones first: one that ends meanwhile is finished in the store, and the
        // store's finished document then wins over the snapshot.
        let active: Vec<(u64, TuneDoc)> = lock(&self.shared.active)
            .iter()
            .map(|(id, a)| (*id, a.doc(*id)))
            .collect();
        let mut by_id: BTreeMap<u64, TuneDoc> = BTreeMap::new();
        for (id, t) in store.tunes(LISTED)? {
            let id = id as u64;
            by_id.insert(id, parse(id, &t));
        }
        by_id.extend(lock(&self.shared.unsaved).clone());
        for (id, d) in active {
            let finished = by_id
                .get(&id)
                .is_some_and(|s| matches!(s.state, TuneState::Done | TuneState::Failed));
            if !finished {
                by_id.insert(id, d);
            }
        }
        Ok(by_id.into_values().rev().take(LISTED).collect())
    }

    /// Deletes a finished tuning.
    pub fn delete(&self, store: &Store, id: u64) -> Result<Deleted, StoreError> {
        if lock(&self.shared.active).contains_key(&id) {
            return Ok(Deleted::Active);
        }
        let Ok(row) = i64::try_from(id) else {
            return Ok(Deleted::NotFound);
        };
        // Finished here but not in the store (it would not take the result): its row still
        // reads as running, and goes with it.
        let unsaved = lock(&self.shared.unsaved).contains_key(&id);
        if store.delete_tune(row, unsaved)? {
            lock(&self.shared.unsaved).remove(&id);
            return Ok(Deleted::Yes);
        }
        if lock(&self.shared.unsaved).remove(&id).is_some() {
            return Ok(Deleted::Yes);
        }
        // Still there: another console on the same store is running it.
        Ok(match store.tune(row)? {
            Some(_) => Deleted::Active,
            None => Deleted::NotFound,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_damaged_stored_tuning_reads_as_failed_and_hides_nothing() {
        let dir = std::env::temp_dir().join(format!("lc-tunes-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let store = Store::open(&dir.join("s.sqlite")).unwrap();
        let good = |id: i64| {
            text(&TuneDoc {
                id: id as u64,
                state: TuneState::Failed,
                evaluations: 3,
                iterations: 4,
                error: Some("it faulted".into()),
                result: None,
            })
        };
        let a = store
            .insert_tune("mapaman", TuneState::Failed, good)
            .unwrap() as u64;
        let b = store
            .insert_tune("mapaman", TuneState::Done, |_| {
                r#"{"id": 1, "state": "do"#.into()
            })
            .unwrap() as u64;
        let tunes = Tunes::default();
        let list = tunes.list(&store).unwrap();
        assert_eq!(list.iter().map(|d| d.id).collect::<Vec<_>>(), [b, a]);
        assert_eq!(list[0].state, TuneState::Failed);
        assert!(list[0].error.as_deref().unwrap().contains("damaged"));
        assert_eq!(list[1].error.as_deref(), Some("it faulted"));
        assert_eq!(tunes.get(&store, b).unwrap().unwrap(), list[0]);
        assert_eq!(tunes.delete(&store, b).unwrap(), Deleted::Yes);
        // Finished in memory only (the store would not take it): its row, still running, goes.
        let c = store
            .insert_tune("mapaman", TuneState::Running, good)
            .unwrap() as u64;
        let mut done = tunes.get(&store, a).unwrap().unwrap();
        done.id = c;
        lock(&tunes.shared.unsaved).insert(c, done);
        assert_eq!(tunes.delete(&store, c).unwrap(), Deleted::Yes);
        assert!(tunes.get(&store, c).unwrap().is_none());
        assert_eq!(tunes.delete(&store, b).unwrap(), Deleted::NotFound);
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
