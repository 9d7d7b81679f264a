//! The excitation of a frequency-response measurement: a periodic signal added to one joint's
//! target, so the strategy under test keeps running (closed loop), and every estimate is taken
//! at the harmonics of its period, free of leakage (a rectangular window over whole periods).
//!
//! Three signals, each periodic with period `T_p = 1 / f_min`:
//! - `multisine`: log-spaced harmonics in [f_min, f_max] with Schroeder phases (a low crest
//!   factor), the amplitude tapering as 1/f above [`TAPER_HZ`] (the rate stays bounded);
//! - `chirp`: a log sweep up and back down within one period (continuous in value and rate at
//!   the wrap), the amplitude tapering the same way;
//! - `prbs`: a maximum-length sequence, smoothed by a first-order low-pass at f_max (a step
//!   would break the rate limit).
//!
//! **Travel-safe by construction.** Each signal is scaled so that its exact largest value is the
//! travel window (`amplitude`) and its largest rate, sample to sample, at most [`RATE_SHARE`]
//! of the rig's joint rate limit, whichever is smaller; the planned run is then checked against
//! the joint ranges, the rate and following-error limits like any trajectory, and the live
//! loop's safety checks stay in charge while it runs.

use std::f64::consts::PI;

/// The share of the joint rate limit the excitation may use (the rest is the strategy's).
pub const RATE_SHARE: f64 = 0.5;
/// Above this frequency the multisine's and the chirp's amplitude falls as 1/f.
pub const TAPER_HZ: f64 = 5.0;
/// Random-phase realisations of the multisine: the spread of their estimates is each line's
/// uncertainty, the plant's nonlinear distortions (backlash, friction) included, not only its
/// noise (the "best linear approximation" of Pintelon and Schoukens).
pub const REALISATIONS: usize = 4;
/// Periods measured per multisine realisation.
pub const MULTISINE_PERIODS: usize = 2;
/// Periods measured of the chirp and the PRBS (one realisation: their spread is the noise's).
pub const PERIODS: usize = 8;
/// Lines (frequencies) estimated at most, log-spaced over the band.
pub const MAX_LINES: usize = 40;

/// Which signal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Signal {
    /// A log sweep up and down.
    Chirp,
    /// A smoothed maximum-length binary sequence.
    Prbs,
    /// A Schroeder-phased sum of sines.
    Multisine,
}

impl Signal {
    /// Every signal, in the order the docs list them.
    pub const ALL: [Signal; 3] = [Signal::Chirp, Signal::Prbs, Signal::Multisine];

    /// Its name (`chirp`, `prbs`, `multisine`).
    pub fn name(self) -> &'static str {
        match self {
            Signal::Chirp => "chirp",
            Signal::Prbs => "prbs",
            Signal::Multisine => "multisine",
        }
    }

    /// The signal of a name.
    pub fn parse(s: &str) -> Option<Signal> {
        Signal::ALL.into_iter().find(|x| x.name() == s)
    }
}

/// What the user asks for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Design {
    /// The signal.
    pub signal: Signal,
    /// Lowest frequency, Hz (also 1 / the period).
    pub f_min_hz: f64,
    /// Highest frequency, Hz (at most a third of the loop rate).
    pub f_max_hz: f64,
    /// The travel window: the excitation never moves the joint's target further from its
    /// start, rad.
    pub amplitude: f64,
    /// The rig's joint rate limit, rad/s.
    pub rate_limit: f64,
    /// The loop period, s.
    pub dt: f64,
}

/// Why a design cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DesignError {
    /// A band that is not one.
    #[error("the band must have 0.1 Hz <= f_min_hz < f_max_hz <= {max:.0} Hz (a third of the loop rate), not {f_min} to {f_max} Hz")]
    Band {
        /// Asked.
        f_min: f64,
        /// Asked.
        f_max: f64,
        /// The loop rate's third.
        max: f64,
    },
    /// An amplitude out of range.
    #[error("amplitude_deg must be between 0.05 and 5 degrees, not {0}")]
    Amplitude(f64),
}

/// The planned excitation: its samples at the loop rate and where the estimator looks.
///
/// Each realisation is a fade-in period (the loop settles into the periodic response), a
/// settling period for the chirp and the PRBS, its measured periods, and a fade-out period,
/// so the target starts and ends every realisation at the joint's own, without a jump.
#[derive(Debug, Clone, PartialEq)]
pub struct Excitation {
    /// The design.
    pub design: Design,
    /// The offset to the joint's target at each tick, rad.
    pub samples: Vec<f64>,
    /// Samples per period.
    pub period: usize,
    /// The harmonics of the period that are estimated (line k is at `k / (period·dt)` Hz).
    pub harmonics: Vec<usize>,
    /// Per realisation, the first sample of each measured period.
    pub measured: Vec<Vec<usize>>,
}

impl Excitation {
    /// Builds the signal of `d`: checked, scaled to its travel window and rate share.
    pub fn new(d: Design) -> Result<Excitation, DesignError> {
        let max = 1.0 / (3.0 * d.dt);
        if !(d.f_min_hz >= 0.1 && d.f_min_hz < d.f_max_hz && d.f_max_hz <= max + 1e-9) {
            return Err(DesignError::Band {
                f_min: d.f_min_hz,
                f_max: d.f_max_hz,
                max,
            });
        }
        let deg = d.amplitude.to_degrees();
        if !(0.05..=5.0).contains(&deg) {
            return Err(DesignError::Amplitude(deg));
        }
        let period = (1.0 / (d.f_min_hz * d.dt)).round() as usize;
        let df = 1.0 / (period as f64 * d.dt);
        let harmonics = log_harmonics(d.f_min_hz / df, d.f_max_hz / df);
        let (count, periods, settle) = match d.signal {
            Signal::Multisine => (REALISATIONS, MULTISINE_PERIODS, 0),
            _ => (1, PERIODS, 1),
        };
        let mut samples = Vec::with_capacity(period * count * (periods + settle + 2) + 1);
        let mut measured = Vec::with_capacity(count);
        for r in 0..count {
            let one = match d.signal {
                Signal::Multisine => multisine(period, &harmonics, TAPER_HZ / df, r as u64),
                Signal::Chirp => chirp(period, d.f_min_hz, d.f_max_hz, d.dt),
                Signal::Prbs => prbs(period, d.f_max_hz, d.dt),
            };
            let scaled = scale(&one, d.amplitude, RATE_SHARE * d.rate_limit * d.dt, d.dt);
            let total = periods + settle + 2;
            let mut starts = Vec::with_capacity(periods);
            for p in 0..total {
                if p > settle && p < total - 1 {
                    starts.push(samples.len());
                }
                for (n, v) in scaled.iter().enumerate() {
                    let x = n as f64 / period as f64;
                    let fade = if p == 0 {
                        0.5 - 0.5 * (PI * x).cos()
                    } else if p == total - 1 {
                        0.5 + 0.5 * (PI * x).cos()
                    } else {
                        1.0
                    };
                    samples.push(fade * v);
                }
            }
            measured.push(starts);
        }
        samples.push(0.0);
        Ok(Excitation {
            design: d,
            samples,
            period,
            harmonics,
            measured,
        })
    }

    /// Its duration, s.
    pub fn duration_s(&self) -> f64 {
        (self.samples.len() - 1) as f64 * self.design.dt
    }

    /// The frequency of line `k`, Hz.
    pub fn f_hz(&self, harmonic: usize) -> f64 {
        harmonic as f64 / (self.period as f64 * self.design.dt)
    }
}

/// Up to [`MAX_LINES`] distinct harmonics log-spaced between `lo` and `hi` (in harmonics of
/// the period).
fn log_harmonics(lo: f64, hi: f64) -> Vec<usize> {
    let (lo, hi) = (lo.round().max(1.0), hi.floor().max(1.0));
    let mut out: Vec<usize> = (0..MAX_LINES)
        .map(|i| {
            let x = lo * (hi / lo).powf(i as f64 / (MAX_LINES - 1) as f64);
            x.round() as usize
        })
        .collect();
    out.dedup();
    out
}

/// The multisine's relative amplitude at `f` (in harmonics, with the taper corner in the same).
fn taper(f: f64, corner: f64) -> f64 {
    if f <= corner {
        1.0
    } else {
        corner / f
    }
}

/// One period of a multisine over `harmonics`, tapering above `corner` (in harmonics):
/// realisation 0 has Schroeder's phases (a low crest factor), the others random phases drawn
/// from a fixed seed (SplitMix64 of the realisation and the line), so runs repeat.
fn multisine(period: usize, harmonics: &[usize], corner: f64, realisation: u64) -> Vec<f64> {
    let n = harmonics.len() as f64;
    let phases: Vec<f64> = (0..harmonics.len())
        .map(|k| {
            if realisation == 0 {
                -PI * (k * (k + 1)) as f64 / n
            } else {
                let u = crate::trial::run_seed(realisation, k as u32) as f64 / u64::MAX as f64;
                2.0 * PI * u
            }
        })
        .collect();
    (0..period)
        .map(|s| {
            harmonics
                .iter()
                .enumerate()
                .map(|(k, &h)| {
                    let phase = phases[k];
                    let w = 2.0 * PI * h as f64 * s as f64 / period as f64;
                    taper(h as f64, corner) * (w + phase).sin()
                })
                .sum()
        })
        .collect()
}

/// One period of a log chirp from `f0` up to `f1` and back down; a whole number of cycles, so
/// the period wraps without a jump in value or rate.
fn chirp(period: usize, f0: f64, f1: f64, dt: f64) -> Vec<f64> {
    let half = period as f64 * dt / 2.0;
    let ratio = f1 / f0;
    // Instantaneous frequency: up exponentially over the first half, the mirror after.
    let f = |t: f64| {
        let u = if t < half {
            t / half
        } else {
            (2.0 * half - t) / half
        };
        f0 * ratio.powf(u)
    };
    let mut phase = Vec::with_capacity(period);
    let mut acc = 0.0;
    for s in 0..period {
        phase.push(acc);
        acc += 2.0 * PI * f(s as f64 * dt) * dt;
    }
    let cycles = (acc / (2.0 * PI)).round().max(1.0);
    let k = cycles * 2.0 * PI / acc;
    (0..period)
        .map(|s| taper(f(s as f64 * dt), TAPER_HZ.max(f0)) * (k * phase[s]).sin())
        .collect()
}

/// One period of a maximum-length sequence (±1, a bit per tick, as long as the period allows,
/// repeated to fill it), low-passed at `f_max` circularly (its second pass is periodic).
fn prbs(period: usize, f_max: f64, dt: f64) -> Vec<f64> {
    // A 16-bit Fibonacci LFSR (taps 16, 14, 13, 11): period 65535, more than any here.
    let mut lfsr: u16 = 0xACE1;
    let bits: Vec<f64> = (0..period)
        .map(|_| {
            let bit = (lfsr ^ (lfsr >> 2) ^ (lfsr >> 3) ^ (lfsr >> 5)) & 1;
            lfsr = (lfsr >> 1) | (bit << 15);
            if lfsr & 1 == 1 {
                1.0
            } else {
                -1.0
            }
        })
        .collect();
    let a = 1.0 - (-2.0 * PI * f_max * dt).exp();
    let mut y = 0.0;
    let mut out = vec![0.0; period];
    for pass in 0..2 {
        for (k, b) in bits.iter().enumerate() {
            y += a * (b - y);
            if pass == 1 {
                out[k] = y;
            }
        }
    }
    out
}

/// `one` scaled so its largest value is `amplitude`, its largest step (sample to sample, the
/// wrap included) at most `max_step`, and the following error the plan's check estimates for
/// it (rate and acceleration over the same ±10 ms) at most [`RATE_SHARE`] of what the limit
/// leaves above the error at rest, on either rig.
fn scale(one: &[f64], amplitude: f64, max_step: f64, dt: f64) -> Vec<f64> {
    use crate::rig::limits::{FollowingEstimate, FOLLOWING_ERROR};
    let peak = one.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let n = one.len();
    let at = |k: isize| one[k.rem_euclid(n as isize) as usize];
    let step = (0..n).fold(0.0f64, |m, k| m.max((one[(k + 1) % n] - one[k]).abs()));
    let est = FollowingEstimate::for_rig(crate::rig::RigKind::Rrr3);
    let h = ((crate::rig::MOTION_WINDOW_S / dt).round() as isize).max(1);
    let follow = (0..n as isize).fold(0.0f64, |m, k| {
        let rate = (at(k + h) - at(k - h)) / (2.0 * h as f64 * dt);
        let accel = (at(k + h) - 2.0 * at(k) + at(k - h)) / (h as f64 * dt).powi(2);
        m.max(est.lag_s * rate.abs() + est.lag_s2 * accel.abs())
    });
    let budget = RATE_SHARE * (FOLLOWING_ERROR - est.at_rest);
    let s = (amplitude / peak.max(1e-12))
        .min(max_step / step.max(1e-12))
        .min(budget / follow.max(1e-12));
    one.iter().map(|v| v * s).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn design(signal: Signal) -> Design {
        Design {
            signal,
            f_min_hz: 1.0,
            f_max_hz: 300.0,
            amplitude: 1f64.to_radians(),
            rate_limit: 3.0,
            dt: 1e-3,
        }
    }

    #[test]
    fn every_signal_stays_in_its_travel_window_and_rate_share() {
        for s in Signal::ALL {
            let e = Excitation::new(design(s)).unwrap();
            let peak = e.samples.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(peak <= 1f64.to_radians() * (1.0 + 1e-9), "{s:?} {peak}");
            let rate = e
                .samples
                .windows(2)
                .fold(0.0f64, |m, w| m.max((w[1] - w[0]).abs() / 1e-3));
            assert!(rate <= RATE_SHARE * 3.0 * (1.0 + 1e-9), "{s:?} {rate}");
            // Something to measure: a tenth of the window at least.
            assert!(
                peak > 0.1f64.to_radians() || rate > 0.5 * RATE_SHARE * 3.0,
                "{s:?}"
            );
            assert_eq!(e.samples[0], 0.0, "starts at the target");
            assert!(e.duration_s() < 30.0, "{}", e.duration_s());
        }
    }

    #[test]
    fn lines_are_harmonics_of_the_period_inside_the_band() {
        let e = Excitation::new(design(Signal::Multisine)).unwrap();
        assert_eq!(e.period, 1000);
        assert!(e.harmonics.len() > 20 && e.harmonics.len() <= MAX_LINES);
        assert_eq!(e.f_hz(e.harmonics[0]), 1.0);
        assert!(e.f_hz(*e.harmonics.last().unwrap()) <= 300.0);
        assert!(e.harmonics.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn a_band_or_amplitude_out_of_range_is_refused() {
        let mut d = design(Signal::Chirp);
        d.f_max_hz = 400.0;
        assert!(matches!(Excitation::new(d), Err(DesignError::Band { .. })));
        d.f_max_hz = 0.5;
        assert!(matches!(Excitation::new(d), Err(DesignError::Band { .. })));
        d.f_max_hz = f64::NAN;
        assert!(Excitation::new(d).is_err());
        let mut d = design(Signal::Prbs);
        d.amplitude = 10f64.to_radians();
        assert!(matches!(Excitation::new(d), Err(DesignError::Amplitude(_))));
    }
}
