//! The fieldbus cycle's timing as the fieldbus thread measures it: the period between the
//! starts of successive cycles, µs, in a histogram the thread records into without waiting
//! (a sample is dropped, and counted, when a reader holds it), for `run --json`'s `fieldbus`
//! and scripts/loop-timing.

use hdrhistogram::Histogram;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// Periods above this are recorded as this, µs.
const HIGHEST_US: u64 = 10_000_000;

/// The cycle periods so far.
pub struct BusTiming {
    periods: Mutex<Histogram<u64>>,
    dropped: AtomicU64,
}

/// Percentiles of the cycle period, µs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeriodStats {
    /// Cycles measured.
    pub cycles: u64,
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Longest.
    pub max: f64,
}

impl Default for BusTiming {
    fn default() -> Self {
        let h = Histogram::new_with_bounds(1, HIGHEST_US, 3)
            .unwrap_or_else(|_| Histogram::new(3).unwrap_or_else(|_| unreachable!()));
        BusTiming {
            periods: Mutex::new(h),
            dropped: AtomicU64::new(0),
        }
    }
}

impl BusTiming {
    /// One cycle's period, ns (the fieldbus thread; never waits).
    pub fn record(&self, period_ns: u64) {
        let us = (period_ns / 1000).clamp(1, HIGHEST_US);
        match self.periods.try_lock() {
            Ok(mut h) => h.saturating_record(us),
            Err(_) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// The percentiles so far (`None` before two cycles).
    pub fn stats(&self) -> Option<PeriodStats> {
        let h = self.periods.lock().unwrap_or_else(|e| e.into_inner());
        (!h.is_empty()).then(|| PeriodStats {
            cycles: h.len(),
            p50: h.value_at_quantile(0.5) as f64,
            p99: h.value_at_quantile(0.99) as f64,
            max: h.max() as f64,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn periods_are_kept_in_microseconds_and_saturate() {
        let t = BusTiming::default();
        assert_eq!(t.stats(), None);
        for _ in 0..98 {
            t.record(1_000_000);
        }
        t.record(5_000_000);
        t.record(u64::MAX);
        let s = t.stats().unwrap();
        assert_eq!(s.cycles, 100);
        assert!((s.p50 - 1000.0).abs() <= 1.0, "{s:?}");
        assert!(s.p99 >= 4990.0 && s.p99 <= 5010.0, "{s:?}");
        assert!(s.max >= 0.999 * HIGHEST_US as f64, "{s:?}");
    }
}
