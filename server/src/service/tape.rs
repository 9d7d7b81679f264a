//! The tape of the live run in progress: its samples as a [`Series`], kept by the hub so that
//! an ended run is stored with its samples like a trial's repeat (`/api/runs/{run}/samples.csv`,
//! `plot.svg`, the step metrics of a `step` run).
//!
//! The tape keeps a sample every [`PERIOD_S`] of run time (a trial's default rate). Memory is
//! bounded whatever the run's length: when the tape holds [`MAX_SAMPLES`], every second sample
//! goes and the period doubles, so an hour's run is kept at 25 Hz rather than dropped.

use crate::doc::series::Series;
use controller::live::Telemetry;
use controller::rig::RigKind;

/// Run time between kept samples at the start, s (100 Hz).
pub const PERIOD_S: f64 = 0.01;
/// Samples kept at most; then the tape halves its rate.
pub const MAX_SAMPLES: usize = 120_000;

/// One run's samples while it runs.
pub struct Tape {
    kind: RigKind,
    run: Option<u64>,
    series: Series,
    period_s: f64,
    next_s: f64,
}

impl Tape {
    /// An idle tape for a rig.
    pub fn new(kind: RigKind) -> Tape {
        Tape {
            kind,
            run: None,
            series: Series::new(kind),
            period_s: PERIOD_S,
            next_s: f64::NEG_INFINITY,
        }
    }

    /// Starts taping run `id` (a run still on the tape is dropped: it never ended).
    pub fn start(&mut self, id: u64) {
        self.run = Some(id);
        self.series = Series::new(self.kind);
        self.period_s = PERIOD_S;
        self.next_s = f64::NEG_INFINITY;
    }

    /// Keeps a sample of the run, at the tape's rate (samples outside a run are not kept).
    pub fn push(&mut self, t: &Telemetry) {
        if self.run.is_none() || !t.run_t_s.is_finite() || t.run_t_s < self.next_s {
            return;
        }
        self.series.push(self.kind, t);
        self.next_s = t.run_t_s + self.period_s * 0.999;
        if self.series.len() >= MAX_SAMPLES {
            self.halve();
        }
    }

    /// Keeps every second sample and doubles the period.
    fn halve(&mut self) {
        every_other(&mut self.series.t_s);
        for c in &mut self.series.cols {
            every_other(c);
        }
        self.period_s *= 2.0;
    }

    /// The samples of run `id` when it ends (None for another run, or none taped).
    pub fn take(&mut self, id: u64) -> Option<Series> {
        if self.run != Some(id) {
            return None;
        }
        self.run = None;
        let s = std::mem::replace(&mut self.series, Series::new(self.kind));
        (!s.is_empty()).then_some(s)
    }
}

/// Keeps the first, third, fifth... element.
fn every_other<T>(v: &mut Vec<T>) {
    let mut k = 0usize;
    v.retain(|_| {
        k += 1;
        k % 2 == 1
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(run_t_s: f64) -> Telemetry {
        Telemetry {
            tick: 0,
            t_s: run_t_s,
            run_t_s,
            state: controller::live::State::Running,
            x_d: [run_t_s; 3],
            theta_d: [0.0; 3],
            theta_cmd: [0.0; 3],
            motor: [0.0; 3],
            rocker: [0.0; 3],
            strut: [0.0; 3],
            x_fb: [0.0; 3],
            imu: [0.0; 3],
            tablet: [f64::NAN; 2],
            truth: [0.0; 3],
            u: [0.0; 3],
        }
    }

    #[test]
    fn keeps_a_run_at_its_rate_and_nothing_outside_it() {
        let mut tape = Tape::new(RigKind::Mapaman);
        tape.push(&sample(0.0)); // no run yet
        tape.start(7);
        tape.push(&sample(f64::NAN)); // idle tick
        for k in 0..1000 {
            tape.push(&sample(k as f64 * 1e-3));
        }
        assert_eq!(tape.take(6), None, "another run's id takes nothing");
        let s = tape.take(7).unwrap();
        assert_eq!(s.len(), 100);
        assert!((s.t_s[1] - s.t_s[0] - PERIOD_S).abs() < 1e-9);
        assert_eq!(tape.take(7), None, "taken once");
    }

    #[test]
    fn a_long_run_is_kept_whole_at_a_lower_rate() {
        let mut tape = Tape::new(RigKind::Rrr3);
        tape.start(1);
        let n = 3 * MAX_SAMPLES;
        for k in 0..n {
            tape.push(&sample(k as f64 * PERIOD_S));
        }
        let s = tape.take(1).unwrap();
        assert!(s.len() < MAX_SAMPLES, "{}", s.len());
        assert!(s.len() > MAX_SAMPLES / 2 - 2, "{}", s.len());
        assert_eq!(s.t_s[0], 0.0);
        assert!(*s.t_s.last().unwrap() > (n as f64 - 5.0) * PERIOD_S);
        assert!(s.cols.iter().all(|c| c.len() == s.len()));
    }
}
