//! The store's connections: one writer and a few read-only readers. SQLite in WAL mode lets
//! readers read while the writer writes (each reader sees the last committed state), so a long
//! read — a 100 MB recording, a trial's every series — never waits for a repeat's commit, and a
//! commit never waits for a download. Writers are serialised by the writer's mutex, which
//! SQLite would do anyway with its lock.
//!
//! Every use is blocking I/O: the async server reaches these through [`super::Store::call`]
//! (tokio's blocking pool), never on an async worker.

use super::StoreError;
use rusqlite::{Connection, OpenFlags};
use std::path::Path;
use std::sync::{Condvar, Mutex, MutexGuard};

/// Readers kept open. More than the machine's cores buys nothing: a read is CPU-bound once the
/// pages are cached.
pub(super) const READERS: usize = 4;

/// Read-only connections, lent one at a time.
pub(super) struct Readers {
    free: Mutex<Vec<Connection>>,
    returned: Condvar,
}

/// A lent reader, given back when dropped.
pub(super) struct Lent<'a> {
    pool: &'a Readers,
    conn: Option<Connection>,
}

impl std::ops::Deref for Lent<'_> {
    type Target = Connection;
    fn deref(&self) -> &Connection {
        self.conn
            .as_ref()
            .expect("a lent reader holds its connection until dropped")
    }
}

impl Drop for Lent<'_> {
    fn drop(&mut self) {
        if let Some(c) = self.conn.take() {
            relock(&self.pool.free).push(c);
            self.pool.returned.notify_one();
        }
    }
}

fn relock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Readers {
    /// Opens `n` read-only connections to the (already migrated) store at `path`.
    pub(super) fn open(path: &Path, n: usize) -> Result<Readers, StoreError> {
        let mut free = Vec::with_capacity(n);
        for _ in 0..n {
            let c = Connection::open_with_flags(
                path,
                OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
            )
            .map_err(|source| StoreError::Open {
                path: path.display().to_string(),
                source,
            })?;
            c.busy_timeout(std::time::Duration::from_secs(5))?;
            c.pragma_update(None, "foreign_keys", "ON")?;
            free.push(c);
        }
        Ok(Readers {
            free: Mutex::new(free),
            returned: Condvar::new(),
        })
    }

    /// A reader, waiting for one to be given back if all are lent.
    pub(super) fn lend(&self) -> Lent<'_> {
        let mut free = relock(&self.free);
        loop {
            if let Some(conn) = free.pop() {
                return Lent {
                    pool: self,
                    conn: Some(conn),
                };
            }
            free = self.returned.wait(free).unwrap_or_else(|e| e.into_inner());
        }
    }
}
