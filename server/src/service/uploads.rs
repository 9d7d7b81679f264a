//! The uploaded trajectories (`POST /api/trajectories`) by name, as a service: the one place
//! they are held. A new upload is checked against the limits and stored under the same lock, so
//! two uploads cannot both take the last place, and a refused one changes nothing.

use crate::sync::lock;
use controller::rig::Plan;
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

/// An uploaded trajectory.
#[derive(Debug, Clone)]
pub struct Uploaded {
    /// Its plan.
    pub plan: Arc<Plan>,
    /// Where it came from: `spec` or `csv`.
    pub source: &'static str,
}

/// Why an upload was not added.
#[derive(Debug)]
pub enum Refused<E> {
    /// As many uploads as the limit (the count of the others).
    Count(usize),
    /// Too many samples together: this upload's and the others'.
    Samples {
        /// This upload's.
        this: usize,
        /// The others'.
        others: usize,
    },
    /// The store refused it.
    Store(E),
}

/// The uploads.
#[derive(Default)]
pub struct Uploads {
    by_name: Mutex<BTreeMap<String, Uploaded>>,
}

impl Uploads {
    /// Whether `name` is an upload.
    pub fn contains(&self, name: &str) -> bool {
        lock(&self.by_name).contains_key(name)
    }

    /// The upload named `name`.
    pub fn get(&self, name: &str) -> Option<Uploaded> {
        lock(&self.by_name).get(name).cloned()
    }

    /// Every upload, by name.
    pub fn all(&self) -> Vec<(String, Uploaded)> {
        lock(&self.by_name)
            .iter()
            .map(|(n, u)| (n.clone(), u.clone()))
            .collect()
    }

    /// Adds (or replaces) `name` if the others leave room: fewer than `max_count` of them, and
    /// at most `max_samples` samples with this one; `store` keeps it first.
    pub fn add<E>(
        &self,
        name: &str,
        up: Uploaded,
        (max_count, max_samples): (usize, usize),
        store: impl FnOnce() -> Result<(), E>,
    ) -> Result<(), Refused<E>> {
        let mut by_name = lock(&self.by_name);
        let others = by_name.iter().filter(|(n, _)| n.as_str() != name);
        let (count, samples) =
            others.fold((0, 0), |(c, n), (_, u)| (c + 1, n + u.plan.joints.len()));
        if count >= max_count {
            return Err(Refused::Count(count));
        }
        let this = up.plan.joints.len();
        if samples + this > max_samples {
            return Err(Refused::Samples {
                this,
                others: samples,
            });
        }
        store().map_err(Refused::Store)?;
        by_name.insert(name.to_string(), up);
        Ok(())
    }

    /// Forgets `name`.
    pub fn remove(&self, name: &str) {
        lock(&self.by_name).remove(name);
    }
}
