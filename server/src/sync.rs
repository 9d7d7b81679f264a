//! Locking as the server does it: a std Mutex held for a few statements, never across an
//! await or I/O, and never poisoned for good.

use std::sync::Mutex;

/// Locks a std Mutex, recovering from poisoning (the data are plain values).
pub fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}
