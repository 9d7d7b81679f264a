//! The tunings of `POST /api/tunes`: a bounded queue run one at a time by a worker thread of
//! their own (`controller::tune`, on all cores), their progress (evaluations so far) and their
//! results, kept in memory for this server's run (the newest [`KEPT`]).

use crate::state::lock;
use crate::wire::tunes::{TuneDoc, TuneResult, TuneState};
use controller::tune::{tune_with, TuneConfig};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{mpsc, Arc, Mutex};

/// Tunings waiting behind the running one, at most.
pub const MAX_WAITING: usize = 2;

/// Finished tunings kept.
pub const KEPT: usize = 32;

struct Entry {
    id: u64,
    state: TuneState,
    evaluations: Arc<AtomicUsize>,
    iterations: u64,
    error: Option<String>,
    result: Option<TuneResult>,
}

impl Entry {
    fn doc(&self) -> TuneDoc {
        TuneDoc {
            id: self.id,
            state: self.state,
            evaluations: self.evaluations.load(Ordering::Relaxed),
            iterations: self.iterations,
            error: self.error.clone(),
            result: self.result.clone(),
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
    entries: Mutex<VecDeque<Entry>>,
}

/// The queue and the tunings.
pub struct Tunes {
    shared: Arc<Shared>,
    tx: Mutex<Option<mpsc::Sender<Job>>>,
    next: std::sync::atomic::AtomicU64,
}

impl Default for Tunes {
    fn default() -> Self {
        Tunes {
            shared: Arc::default(),
            tx: Mutex::new(None),
            next: 1.into(),
        }
    }
}

fn set(shared: &Shared, id: u64, f: impl FnOnce(&mut Entry)) {
    if let Some(e) = lock(&shared.entries).iter_mut().find(|e| e.id == id) {
        f(e);
    }
}

fn worker(shared: Arc<Shared>, rx: mpsc::Receiver<Job>) {
    for job in rx {
        set(&shared, job.id, |e| e.state = TuneState::Running);
        let evaluations = job.evaluations.clone();
        let r = tune_with(&job.cfg, &|n| {
            evaluations.store(n, Ordering::Relaxed);
            true
        });
        set(&shared, job.id, |e| match r {
            Ok(t) => {
                e.state = TuneState::Done;
                e.result = Some(TuneResult::of(&job.cfg, &job.trajectory, &t));
            }
            Err(err) => {
                e.state = TuneState::Failed;
                e.error = Some(err);
            }
        });
    }
}

impl Tunes {
    /// Queues a tuning; `Err` (with the sentence) when the queue is full.
    pub fn submit(&self, cfg: TuneConfig, trajectory: String) -> Result<TuneDoc, String> {
        let mut entries = lock(&self.shared.entries);
        let waiting = entries
            .iter()
            .filter(|e| matches!(e.state, TuneState::Queued | TuneState::Running))
            .count();
        if waiting > MAX_WAITING {
            return Err(format!(
                "{waiting} tunings are queued or running; the limit is {}",
                MAX_WAITING + 1
            ));
        }
        let id = self.next.fetch_add(1, Ordering::Relaxed);
        let evaluations = Arc::new(AtomicUsize::new(0));
        let entry = Entry {
            id,
            state: TuneState::Queued,
            evaluations: evaluations.clone(),
            iterations: cfg.iterations,
            error: None,
            result: None,
        };
        let doc = entry.doc();
        let job = Job {
            id,
            cfg,
            trajectory,
            evaluations,
        };
        let mut tx = lock(&self.tx);
        let sender = tx.get_or_insert_with(|| {
            let (tx, rx) = mpsc::channel();
            let shared = self.shared.clone();
            let _ = std::thread::Builder::new()
                .name("tunes".into())
                .spawn(move || worker(shared, rx));
            tx
        });
        sender
            .send(job)
            .map_err(|_| "the tuning worker has stopped".to_string())?;
        entries.push_front(entry);
        // Forget the oldest finished ones beyond what is kept.
        while entries.len() > KEPT + MAX_WAITING + 1 {
            match entries
                .iter()
                .rposition(|e| matches!(e.state, TuneState::Done | TuneState::Failed))
            {
                Some(i) => {
                    entries.remove(i);
                }
                None => break,
            }
        }
        Ok(doc)
    }

    /// A tuning by id.
    pub fn get(&self, id: u64) -> Option<TuneDoc> {
        lock(&self.shared.entries)
            .iter()
            .find(|e| e.id == id)
            .map(Entry::doc)
    }

    /// Every tuning kept, newest first.
    pub fn list(&self) -> Vec<TuneDoc> {
        lock(&self.shared.entries).iter().map(Entry::doc).collect()
    }
}
