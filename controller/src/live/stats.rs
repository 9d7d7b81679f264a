//! Fixed-size loop-timing statistics: period and execution time, p50/p99/max over a sliding
//! window of whole seconds, kept in histograms allocated once at start. Recording a tick is a
//! few integer operations; nothing allocates after construction.

/// Histogram bucket width, ns (0.25 µs).
const BUCKET_NS: u64 = 250;
/// Buckets: 0 .. 4 ms at 0.25 µs; longer values land in the last bucket (their max is exact).
const BUCKETS: usize = 16_000;

/// p50, p99 and max of a quantity, µs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Percentiles {
    /// Median, µs.
    pub p50: f64,
    /// 99th percentile, µs.
    pub p99: f64,
    /// Maximum, µs.
    pub max: f64,
}

/// A sliding-window histogram: one histogram per second of the window plus their running sum.
#[derive(Debug, Clone)]
struct Window {
    per_second: Vec<Vec<u32>>,
    max_per_second: Vec<u64>,
    total: Vec<u64>,
    count: u64,
    slot: usize,
}

impl Window {
    fn new(seconds: usize) -> Self {
        Window {
            per_second: vec![vec![0; BUCKETS]; seconds],
            max_per_second: vec![0; seconds],
            total: vec![0; BUCKETS],
            count: 0,
            slot: 0,
        }
    }

    #[inline]
    fn record(&mut self, ns: u64) {
        let b = ((ns / BUCKET_NS) as usize).min(BUCKETS - 1);
        self.per_second[self.slot][b] += 1;
        self.total[b] += 1;
        self.count += 1;
        let m = &mut self.max_per_second[self.slot];
        *m = (*m).max(ns);
    }

    /// Starts the next second, forgetting the oldest.
    fn rotate(&mut self) {
        self.slot = (self.slot + 1) % self.per_second.len();
        let old = &mut self.per_second[self.slot];
        for (t, o) in self.total.iter_mut().zip(old.iter_mut()) {
            *t -= u64::from(*o);
            self.count -= u64::from(*o);
            *o = 0;
        }
        self.max_per_second[self.slot] = 0;
    }

    fn percentiles(&self) -> Percentiles {
        let max = self.max_per_second.iter().copied().max().unwrap_or(0);
        if self.count == 0 {
            return Percentiles::default();
        }
        let at = |q: f64| -> f64 {
            let rank = ((q * self.count as f64).ceil() as u64).max(1);
            let mut seen = 0;
            for (b, n) in self.total.iter().enumerate() {
                seen += n;
                if seen >= rank {
                    // The bucket's centre, but never above the exact maximum.
                    let centre = (b as f64 + 0.5) * BUCKET_NS as f64;
                    return centre.min(max as f64) * 1e-3;
                }
            }
            max as f64 * 1e-3
        };
        Percentiles {
            p50: at(0.50),
            p99: at(0.99),
            max: max as f64 * 1e-3,
        }
    }
}

/// Loop statistics of the control thread.
#[derive(Debug, Clone)]
pub struct LoopStats {
    period: Window,
    exec: Window,
    ticks_per_second: u64,
    in_second: u64,
    /// Ticks executed since start.
    pub ticks: u64,
    /// Deadlines missed since start (ticks skipped, never made up).
    pub overruns: u64,
}

/// A snapshot of the statistics for status reports.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LoopSnapshot {
    /// Ticks executed since start.
    pub ticks: u64,
    /// Missed deadlines since start.
    pub overruns: u64,
    /// Period between tick starts over the window, µs.
    pub period: Percentiles,
    /// Execution time of a tick over the window, µs.
    pub exec: Percentiles,
}

impl LoopStats {
    /// Statistics over a window of `seconds` whole seconds at `rate_hz`.
    pub fn new(rate_hz: f64, seconds: usize) -> Self {
        LoopStats {
            period: Window::new(seconds.max(1)),
            exec: Window::new(seconds.max(1)),
            ticks_per_second: rate_hz.round().max(1.0) as u64,
            in_second: 0,
            ticks: 0,
            overruns: 0,
        }
    }

    /// Records one tick: the period since the previous tick's start (None for the first) and
    /// this tick's execution time, ns. Does not allocate.
    pub fn record(&mut self, period_ns: Option<u64>, exec_ns: u64) {
        if let Some(p) = period_ns {
            self.period.record(p);
        }
        self.exec.record(exec_ns);
        self.ticks += 1;
        self.in_second += 1;
        if self.in_second >= self.ticks_per_second {
            self.in_second = 0;
            self.period.rotate();
            self.exec.rotate();
        }
    }

    /// The current figures (walks the histograms: call it at a status rate, not every tick).
    pub fn snapshot(&self) -> LoopSnapshot {
        LoopSnapshot {
            ticks: self.ticks,
            overruns: self.overruns,
            period: self.period.percentiles(),
            exec: self.exec.percentiles(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_known_distribution() {
        let mut s = LoopStats::new(1000.0, 10);
        for k in 0..1000u64 {
            // Periods 1000 µs, 1 % at 1500 µs; exec times 1..=100 µs.
            let p = if k % 100 == 99 { 1_500_000 } else { 1_000_000 };
            s.record(Some(p), (k % 100 + 1) * 1000);
        }
        let snap = s.snapshot();
        assert_eq!(snap.ticks, 1000);
        assert!((snap.period.p50 - 1000.125).abs() < 0.2, "{snap:?}");
        assert!((snap.period.p99 - 1000.125).abs() < 0.2, "{snap:?}");
        assert_eq!(snap.period.max, 1500.0);
        assert!((snap.exec.p50 - 50.0).abs() < 0.5, "{snap:?}");
        assert!((snap.exec.p99 - 99.0).abs() < 0.5, "{snap:?}");
        assert_eq!(snap.exec.max, 100.0);
    }

    #[test]
    fn the_window_forgets_old_seconds() {
        let mut s = LoopStats::new(100.0, 2);
        for _ in 0..100 {
            s.record(Some(9_000_000), 1000);
        }
        for _ in 0..200 {
            s.record(Some(10_000_000), 1000);
        }
        let snap = s.snapshot();
        // The 9 ms second has left the window; 10 ms is past the histogram and shows as max.
        assert_eq!(snap.period.max, 10_000.0);
        assert!(snap.period.p50 >= 3999.0, "{snap:?}");
    }
}
