//! A live run recorded as it is streamed (`POST /api/run` with `"record": true`).
//!
//! The hub hands the recorder every telemetry batch and every frame it sends to WebSocket
//! clients, through a bounded queue it only ever `try_send`s to; a recorder thread writes them
//! into an in-memory MCAP file (zstd chunks), and stores it when the run ends. The recorder
//! never slows the hub: a batch it cannot take is counted, and the file says so with a
//! `recording_lost` event. A file that reaches the size limit stops taking samples and says so
//! (`recording_truncated`), then is stored as it is. A run the control thread refused leaves no
//! recording.

use super::layout::Row;
use super::mcap::{ns, McapOut};
use crate::doc::wire::frames::Route;
use crate::store::Store;
use crate::stream::clients::EventFrame;
use crate::sync::lock;
use controller::live::Telemetry;
use serde_json::json;
use std::collections::BTreeMap;
use std::collections::BTreeSet;
use std::io::Write;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};

/// Batches (20 ms each) or frames the recorder may fall behind: about 10 s.
const QUEUE: usize = 512;
/// Room kept below the size limit for the chunk being filled and the summary.
const MARGIN: usize = 4 << 20;

enum Msg {
    Samples(Vec<Telemetry>),
    Frame(EventFrame),
}

#[derive(Default)]
struct Shared {
    discard: AtomicBool,
    lost: AtomicU64,
}

/// The recorder of one live run (held in `Inner::recording` while the run lasts).
pub struct Recorder {
    /// The run.
    pub run_id: u64,
    tx: SyncSender<Msg>,
    shared: Arc<Shared>,
    thread: std::thread::JoinHandle<()>,
}

/// A `Write` into memory that counts what it holds (read by the recorder thread).
struct Counted {
    buf: Vec<u8>,
    len: Arc<AtomicUsize>,
}

impl Write for Counted {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.buf.extend_from_slice(b);
        self.len.store(self.buf.len(), Ordering::Relaxed);
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// The live runs' recordings, a service: the recorder of the run being recorded (while it
/// lasts) and the runs whose files are still being written. The hub hands it what it sends;
/// the run handlers start, install and drop recorders through it.
pub struct Recordings {
    current: Mutex<Option<Recorder>>,
    pending: Arc<Mutex<BTreeSet<u64>>>,
    kind: controller::rig::RigKind,
    store: Arc<Store>,
    max_bytes: usize,
}

impl Recordings {
    /// Recordings of `kind`'s runs into `store`, each file at most `max_bytes`.
    pub fn new(kind: controller::rig::RigKind, store: Arc<Store>, max_bytes: usize) -> Self {
        Recordings {
            current: Mutex::new(None),
            pending: Arc::new(Mutex::new(BTreeSet::new())),
            kind,
            store,
            max_bytes,
        }
    }

    /// Starts a recorder for run `run_id` (its thread; `meta` are the file's metadata
    /// records), not yet the current one: [`Recordings::install`] makes it so.
    pub fn start(
        &self,
        run_id: u64,
        trajectory: String,
        meta: Vec<(&'static str, BTreeMap<String, String>)>,
    ) -> Result<Recorder, std::io::Error> {
        Recorder::start(self, run_id, trajectory, meta)
    }

    /// Makes `rec` the current recorder; one still current (its run never started) is
    /// discarded.
    pub fn install(&self, rec: Recorder) {
        if let Some(old) = lock(&self.current).replace(rec) {
            old.discard();
        }
    }

    /// Drops the recorder of run `id`, which did not start: nothing is stored.
    pub fn discard(&self, id: u64) {
        let mut r = lock(&self.current);
        if r.as_ref().is_some_and(|r| r.run_id == id) {
            if let Some(r) = r.take() {
                r.discard();
            }
        }
    }

    /// Ends the recording of run `id` if one is being made (the hub calls it after the run's
    /// end frame): the recorder thread writes what is queued, finishes the file and stores it.
    pub fn end(&self, id: u64) {
        let mut r = lock(&self.current);
        if r.as_ref().is_some_and(|r| r.run_id == id) {
            *r = None;
        }
    }

    /// Ends whatever recording is being made and waits until its file is stored.
    pub fn finish(&self) {
        let r = lock(&self.current).take();
        if let Some(r) = r {
            r.finish();
        }
    }

    /// The run being recorded.
    pub fn current_run(&self) -> Option<u64> {
        lock(&self.current).as_ref().map(|r| r.run_id)
    }

    /// Whether run `run_id`'s file is still being written.
    pub fn writing(&self, run_id: u64) -> bool {
        lock(&self.pending).contains(&run_id)
    }

    /// Hands a telemetry batch to the current recorder (never waits).
    pub fn samples(&self, tel: &[Telemetry]) {
        if let Some(r) = lock(&self.current).as_ref() {
            r.samples(tel);
        }
    }

    /// Hands a frame sent to WebSocket clients to the current recorder (never waits).
    pub fn frame(&self, f: &EventFrame) {
        if let Some(r) = lock(&self.current).as_ref() {
            r.frame(f);
        }
    }
}

impl Recorder {
    fn start(
        recordings: &Recordings,
        run_id: u64,
        trajectory: String,
        meta: Vec<(&'static str, BTreeMap<String, String>)>,
    ) -> Result<Recorder, std::io::Error> {
        let (tx, rx) = sync_channel(QUEUE);
        let shared = Arc::new(Shared::default());
        let sh = shared.clone();
        let (kind, max, store) = (
            recordings.kind,
            recordings.max_bytes,
            recordings.store.clone(),
        );
        let by = meta
            .iter()
            .find(|(k, _)| *k == "labconsole.run")
            .and_then(|(_, m)| m.get("by").cloned());
        let pending = recordings.pending.clone();
        lock(&pending).insert(run_id);
        let done = pending.clone();
        let thread = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || {
                match record(kind, rx, &sh, meta, max) {
                    Ok(_) if sh.discard.load(Ordering::Relaxed) => {}
                    Ok(bytes) => {
                        let saved =
                            store
                                .save_recording(run_id, &trajectory, &bytes)
                                .and_then(|()| {
                                    by.as_deref()
                                        .map_or(Ok(()), |by| store.set_recording_by(run_id, by))
                                });
                        if let Err(e) = saved {
                            tracing::warn!("the recording of run {run_id} was not stored: {e}");
                        }
                    }
                    Err(e) => tracing::warn!("the recording of run {run_id} failed: {e}"),
                }
                lock(&done).remove(&run_id);
            })
            .inspect_err(|_| {
                lock(&pending).remove(&run_id);
            })?;
        Ok(Recorder {
            run_id,
            tx,
            shared,
            thread,
        })
    }

    fn put(&self, m: Msg) {
        if let Err(TrySendError::Full(_)) = self.tx.try_send(m) {
            self.shared.lost.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn samples(&self, tel: &[Telemetry]) {
        self.put(Msg::Samples(tel.to_vec()));
    }

    fn frame(&self, f: &EventFrame) {
        self.put(Msg::Frame(f.clone()));
    }

    /// The run did not start: keep nothing.
    fn discard(self) {
        self.shared.discard.store(true, Ordering::Relaxed);
    }
}

impl Recorder {
    /// Ends the recording now (the run did not end: the control thread died, or the server
    /// stops) and waits until its file is stored. Dropped instead, a recorder ends as soon as
    /// its thread has written what is queued.
    fn finish(self) {
        let Recorder { tx, thread, .. } = self;
        drop(tx);
        let _ = thread.join();
    }
}

/// The recorder thread: writes until the queue's sender is gone.
fn record(
    kind: controller::rig::RigKind,
    rx: Receiver<Msg>,
    shared: &Shared,
    meta: Vec<(&'static str, BTreeMap<String, String>)>,
    max: usize,
) -> std::io::Result<Vec<u8>> {
    let len = Arc::new(AtomicUsize::new(0));
    let mut f = McapOut::new(
        kind,
        Counted {
            buf: Vec::new(),
            len: len.clone(),
        },
    )?;
    for (name, entries) in meta {
        f.metadata(name, entries)?;
    }
    let mut events = f.frames(false)?;
    let mut status = f.frames(true)?;
    let mut s3 = f.series("", &BTreeMap::new())?;
    let mut row = Row::new(kind);
    let (mut lost_seen, mut last_ns, mut full) = (0, 0, false);
    while let Ok(m) = rx.recv() {
        let lost = shared.lost.load(Ordering::Relaxed);
        if lost != lost_seen {
            let ev = json!({"type": "recording_lost", "batches": lost - lost_seen});
            f.frame(&mut events, &ev.to_string(), last_ns)?;
            lost_seen = lost;
        }
        match m {
            Msg::Samples(tel) if !full => {
                for t in &tel {
                    row.fill(kind, t);
                    last_ns = ns(t.t_s);
                    f.row(&mut s3, &row, last_ns)?;
                }
                if len.load(Ordering::Relaxed) + MARGIN > max {
                    full = true;
                    let ev = json!({"type": "recording_truncated",
                        "reason": format!("the recording reached its size limit of {max} bytes")});
                    f.frame(&mut events, &ev.to_string(), last_ns)?;
                }
            }
            Msg::Samples(_) => {}
            Msg::Frame(frame) => {
                let chan = match frame.route {
                    Route::Status => &mut status,
                    Route::Gains(_) | Route::Event => &mut events,
                };
                f.frame(chan, frame.text.as_str(), last_ns)?;
            }
        }
    }
    Ok(f.finish()?.buf)
}
