//! Loop timing. The control thread only counts (ticks, late ticks, missed periods) and hands each
//! tick's raw period and execution time to the non-real-time side through a wait-free ring;
//! there an [`Aggregator`] keeps sliding-window HDR histograms, sized from the period, and
//! computes the percentiles when someone asks. Nothing on the control thread walks a histogram.

use hdrhistogram::Histogram;
use std::collections::VecDeque;

/// One tick's timing as the control thread measured it, ns (`period_ns` 0: the first tick).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TickTime {
    /// Start-to-start time since the previous tick, ns.
    pub period_ns: u64,
    /// Execution time of the tick, ns.
    pub exec_ns: u64,
}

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

/// A snapshot of the statistics for status reports.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LoopSnapshot {
    /// Ticks executed since start.
    pub ticks: u64,
    /// Overruns since start: ticks that started more than 1.5 periods after the previous one.
    pub overruns: u64,
    /// Periods missed altogether since start (skipped, never made up).
    pub missed: u64,
    /// Period between tick starts over the window, µs.
    pub period: Percentiles,
    /// Execution time of a tick over the window, µs.
    pub exec: Percentiles,
}

/// The control thread's counters: a few integer operations per tick.
#[derive(Debug, Clone, Copy)]
pub struct LoopCounters {
    /// Ticks executed since start.
    pub ticks: u64,
    /// Ticks whose period exceeded 1.5× nominal.
    pub overruns: u64,
    /// Periods missed altogether.
    pub missed: u64,
    /// Missed periods in a row (0 after an on-time tick).
    pub missed_in_a_row: u64,
    late_ns: u64,
}

impl LoopCounters {
    /// Counters for a loop at `rate_hz`.
    pub fn new(rate_hz: f64) -> Self {
        LoopCounters {
            ticks: 0,
            overruns: 0,
            missed: 0,
            missed_in_a_row: 0,
            late_ns: (1.5e9 / rate_hz) as u64,
        }
    }

    /// Counts a tick whose start followed the previous one's by `period_ns` (0 for the first).
    pub fn record(&mut self, period_ns: u64) {
        self.ticks += 1;
        if period_ns > self.late_ns {
            self.overruns += 1;
        }
    }

    /// Counts `n` periods missed before this tick (0: the tick was on time).
    pub fn skipped(&mut self, n: u64) {
        self.missed += n;
        self.missed_in_a_row = if n > 0 { self.missed_in_a_row + n } else { 0 };
    }
}

/// A sliding window of per-second histograms.
#[derive(Debug, Clone)]
struct Window {
    seconds: VecDeque<(Histogram<u64>, u64)>,
    len: usize,
    high: u64,
}

impl Window {
    fn new(seconds: usize, high: u64) -> Self {
        let mut w = Window {
            seconds: VecDeque::with_capacity(seconds + 1),
            len: seconds.max(1),
            high,
        };
        w.rotate();
        w
    }

    fn fresh(&self) -> Histogram<u64> {
        // 3 significant digits from 1 ns up to `high`; bounds are valid by construction.
        Histogram::new_with_bounds(1, self.high.max(2), 3)
            .unwrap_or_else(|_| Histogram::new(3).unwrap_or_else(|_| unreachable!()))
    }

    fn record(&mut self, ns: u64) {
        if let Some((h, max)) = self.seconds.back_mut() {
            h.saturating_record(ns.max(1));
            *max = (*max).max(ns);
        }
    }

    fn rotate(&mut self) {
        let h = self.fresh();
        self.seconds.push_back((h, 0));
        while self.seconds.len() > self.len {
            self.seconds.pop_front();
        }
    }

    fn percentiles(&self) -> Percentiles {
        let mut all = self.fresh();
        let mut max = 0;
        for (h, m) in &self.seconds {
            let _ = all.add(h);
            max = max.max(*m);
        }
        if all.is_empty() {
            return Percentiles::default();
        }
        let q = |q: f64| (all.value_at_quantile(q).min(max)) as f64 * 1e-3;
        Percentiles {
            p50: q(0.50),
            p99: q(0.99),
            max: max as f64 * 1e-3,
        }
    }
}

/// Percentiles of period and execution time over a sliding window of whole seconds; fed off
/// the control thread from its [`TickTime`]s.
#[derive(Debug, Clone)]
pub struct Aggregator {
    period: Window,
    exec: Window,
    ticks_per_second: u64,
    in_second: u64,
    cached: Option<(Percentiles, Percentiles)>,
}

impl Aggregator {
    /// A window of `seconds` at `rate_hz`; the histograms reach 100 periods (longer values
    /// count as that, their max stays exact).
    pub fn new(rate_hz: f64, seconds: usize) -> Self {
        let period_ns = 1e9 / rate_hz.max(1e-3);
        let high = (period_ns * 100.0).clamp(1e4, 1e12) as u64;
        Aggregator {
            period: Window::new(seconds, high),
            exec: Window::new(seconds, high),
            ticks_per_second: rate_hz.round().max(1.0) as u64,
            in_second: 0,
            cached: None,
        }
    }

    /// Adds one tick.
    pub fn record(&mut self, t: TickTime) {
        if t.period_ns > 0 {
            self.period.record(t.period_ns);
        }
        self.exec.record(t.exec_ns);
        self.cached = None;
        self.in_second += 1;
        if self.in_second >= self.ticks_per_second {
            self.in_second = 0;
            self.period.rotate();
            self.exec.rotate();
        }
    }

    /// (period, exec) percentiles over the window, µs.
    pub fn percentiles(&mut self) -> (Percentiles, Percentiles) {
        *self
            .cached
            .get_or_insert_with(|| (self.period.percentiles(), self.exec.percentiles()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tick(p: u64, e: u64) -> TickTime {
        TickTime {
            period_ns: p,
            exec_ns: e,
        }
    }

    #[test]
    fn percentiles_of_a_known_distribution() {
        let mut s = Aggregator::new(1000.0, 10);
        for k in 0..1000u64 {
            // Periods 1000 µs, 1 % at 1500 µs; exec times 1..=100 µs.
            let p = if k % 100 == 99 { 1_500_000 } else { 1_000_000 };
            s.record(tick(p, (k % 100 + 1) * 1000));
        }
        let (period, exec) = s.percentiles();
        assert!((period.p50 - 1000.0).abs() < 1.0, "{period:?}");
        assert!((period.p99 - 1000.0).abs() < 1.0, "{period:?}");
        assert_eq!(period.max, 1500.0);
        assert!((exec.p50 - 50.0).abs() < 0.5, "{exec:?}");
        assert!((exec.p99 - 99.0).abs() < 0.5, "{exec:?}");
        assert_eq!(exec.max, 100.0);
    }

    #[test]
    fn slow_rates_are_measured_not_saturated() {
        // 100 Hz: 10 ms periods (the old fixed histogram stopped at 4 ms).
        let mut s = Aggregator::new(100.0, 10);
        for _ in 0..50 {
            s.record(tick(10_000_000, 5_000));
        }
        let (period, _) = s.percentiles();
        assert!((period.p50 - 10_000.0).abs() < 10.0, "{period:?}");
        // 20 Hz too.
        let mut s = Aggregator::new(20.0, 10);
        s.record(tick(50_000_000, 5_000));
        assert!((s.percentiles().0.p99 - 50_000.0).abs() < 50.0);
    }

    #[test]
    fn a_short_run_has_figures_at_once_and_the_window_forgets() {
        let mut s = Aggregator::new(100.0, 2);
        s.record(tick(0, 3_000));
        assert_eq!(s.percentiles().1.max, 3.0);
        for _ in 0..100 {
            s.record(tick(9_000_000, 1000));
        }
        for _ in 0..200 {
            s.record(tick(10_000_000, 1000));
        }
        let (period, _) = s.percentiles();
        assert_eq!(period.max, 10_000.0);
        assert!(period.p50 > 9_900.0, "{period:?}");
    }

    #[test]
    fn overruns_are_periods_beyond_one_and_a_half_nominal() {
        let mut c = LoopCounters::new(1000.0);
        c.record(0);
        c.record(1_400_000);
        c.record(1_600_000);
        c.record(3_000_000);
        assert_eq!((c.ticks, c.overruns), (4, 2));
        c.skipped(2);
        c.skipped(3);
        assert_eq!(c.missed_in_a_row, 5);
        c.skipped(0);
        assert_eq!((c.missed, c.missed_in_a_row), (5, 0));
    }
}
