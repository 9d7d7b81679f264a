//! The faults injected over REST (`/api/faults`) as a service: each as it was requested, with
//! the rig times it is in force, the expired ones forgotten as they are read.

use crate::doc::wire::InjectedFault;
use crate::sync::lock;
use std::sync::Mutex;

/// Why a fault was not added.
#[derive(Debug)]
pub enum NotAdded<E> {
    /// As many faults in force as the limit.
    Full,
    /// The control thread did not take it.
    Send(E),
}

/// The injected faults.
#[derive(Default)]
pub struct Injected(Mutex<Vec<InjectedFault>>);

impl Injected {
    /// The faults still in force at rig time `now`.
    pub fn in_force(&self, now: f64) -> Vec<InjectedFault> {
        let mut list = lock(&self.0);
        list.retain(|f| f.until_rig_s.is_none_or(|u| u > now));
        list.clone()
    }

    /// Adds `fault` when fewer than `max` are in force at `now` and `send` gives it to the
    /// control thread (under the same lock: two requests cannot both take the last place).
    pub fn add<E>(
        &self,
        now: f64,
        max: usize,
        fault: InjectedFault,
        send: impl FnOnce() -> Result<(), E>,
    ) -> Result<(), NotAdded<E>> {
        let mut list = lock(&self.0);
        list.retain(|f| f.until_rig_s.is_none_or(|u| u > now));
        if list.len() >= max {
            return Err(NotAdded::Full);
        }
        send().map_err(NotAdded::Send)?;
        list.push(fault);
        Ok(())
    }

    /// Forgets every fault.
    pub fn clear(&self) {
        lock(&self.0).clear();
    }
}
