//! The bicycle "8" ride for MaPaMan-I (MODELS.md §5.1).
//!
//! A rider on a figure of eight leans into each loop and flips the lean at the crossing; the
//! platform reproduces the bicycle's roll and pitch at constant heave. The series is built, in
//! degrees of the paper but stored in radians, as:
//!
//! - phase `Φ(t) = 2π ∫ f₈`, `f₈ = (1/T₈)(1 + 0.08 sin(2πt/55 s + 1))`, `T₈ = 18 s`, integrated
//!   in closed form;
//! - roll `A_r tanh(κ sin Φ)/tanh κ`, `A_r = 13°`, `κ = 2`;
//! - pitch `2.5° cos 2Φ + 0.6° sin(2π 1.2 Hz t)` plus low-pass noise of σ 1° at 0.05 Hz;
//! - disturbances: low-pass noise at 2 Hz of σ 0.8° (roll) and 0.4° (pitch), and Poisson bumps
//!   (0.12 /s) shaped as 0.25 s half-sines with amplitudes N(0, 1°) in roll, N(0, 0.8°) in pitch;
//! - a 3 s raised-cosine fade-in and fade-out, then a C¹ knee limiter (identity up to 12° roll /
//!   8° pitch, saturating at ±15° / ±10°); heave held at the home height.
//!
//! **Low-pass noise.** Each low-pass noise is white Gaussian noise through a second-order
//! Butterworth filter (ζ = 1/√2, natural frequency = the cut-off), discretised by impulse
//! invariance as the AR(2) recursion `y[k] = a₁y[k−1] + a₂y[k−2] + e[k]`. Its stationary
//! variance is known in closed form, `γ₀ = (1 − a₂) / ((1 + a₂)((1 − a₂)² − a₁²))` for unit
//! `e`, so the output is scaled by `σ / √γ₀`: the *stationary* σ is the stated one (the
//! realised series' σ scatters around it, by a lot for the slow 0.05 Hz pitch noise over 126 s).
//! The recursion's state is drawn from its stationary distribution, so the noise is stationary
//! from `t = 0` without a burn-in.
//!
//! Deterministic: the same seed gives the same series, bit for bit. Each random component draws
//! from its own ChaCha8 stream, so changing one component leaves the others as they were.

use std::f64::consts::{FRAC_1_SQRT_2, PI};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Exp1, StandardNormal};

use crate::shapes::{intervals, raised_cosine};
use crate::{TaskFrame, Trajectory, SAMPLE_DT};

/// Mean duration of one "8", s.
const T8_S: f64 = 18.0;
/// Relative lap-to-lap variation of the "8" frequency.
const LAP_VARIATION: f64 = 0.08;
/// Period of the lap-to-lap variation, s.
const LAP_VARIATION_PERIOD_S: f64 = 55.0;
/// Phase of the lap-to-lap variation, rad.
const LAP_VARIATION_PHASE: f64 = 1.0;
/// Roll amplitude `A_r`, deg.
const ROLL_AMPLITUDE_DEG: f64 = 13.0;
/// Flattening `κ` of the roll sine.
const ROLL_KAPPA: f64 = 2.0;
/// Pitch amplitude at twice the "8" frequency, deg.
const PITCH_AMPLITUDE_DEG: f64 = 2.5;
/// Pedalling pitch amplitude, deg.
const CADENCE_AMPLITUDE_DEG: f64 = 0.6;
/// Pedalling frequency, Hz.
const CADENCE_HZ: f64 = 1.2;
/// Slow pitch noise (slope and braking): σ, deg, and cut-off, Hz.
const PITCH_NOISE_DEG: f64 = 1.0;
const PITCH_NOISE_HZ: f64 = 0.05;
/// Disturbance noise: cut-off, Hz, and σ in roll and pitch, deg.
const DISTURBANCE_HZ: f64 = 2.0;
const ROLL_DISTURBANCE_DEG: f64 = 0.8;
const PITCH_DISTURBANCE_DEG: f64 = 0.4;
/// Bumps: Poisson rate, 1/s; half-sine duration, s; amplitude σ in roll and pitch, deg.
const BUMP_RATE_HZ: f64 = 0.12;
const BUMP_S: f64 = 0.25;
const ROLL_BUMP_DEG: f64 = 1.0;
const PITCH_BUMP_DEG: f64 = 0.8;
/// Raised-cosine fade-in and fade-out, s.
const FADE_S: f64 = 3.0;
/// Knee limiter: identity up to the knee, saturating at the limit, deg.
const ROLL_KNEE_DEG: f64 = 12.0;
const ROLL_LIMIT_DEG: f64 = 15.0;
const PITCH_KNEE_DEG: f64 = 8.0;
const PITCH_LIMIT_DEG: f64 = 10.0;

/// ChaCha8 stream of each random component.
const STREAM_PITCH_NOISE: u64 = 1;
const STREAM_ROLL_DISTURBANCE: u64 = 2;
const STREAM_PITCH_DISTURBANCE: u64 = 3;
const STREAM_BUMPS: u64 = 4;

/// The bicycle "8" ride: `duration_s` long (≥ 2 fade lengths; [`crate::Spec`] asks for ≥ 10 s),
/// random parts from `seed`. `axes` are the indices of roll, pitch and heave in the frame.
/// Roll and pitch are offsets from the home pose (level for MaPaMan-I); heave stays at home.
/// Metrics over the whole ride.
pub(crate) fn bicycle8(
    frame: &TaskFrame,
    axes: [usize; 3],
    seed: u64,
    duration_s: f64,
    name: String,
) -> Trajectory {
    let n = intervals(duration_s) + 1;
    let duration = (n - 1) as f64 * SAMPLE_DT;
    let deg = f64::to_radians;

    let pitch_noise = lowpass_noise(
        &mut rng(seed, STREAM_PITCH_NOISE),
        n,
        PITCH_NOISE_HZ,
        deg(PITCH_NOISE_DEG),
    );
    let roll_disturbance = lowpass_noise(
        &mut rng(seed, STREAM_ROLL_DISTURBANCE),
        n,
        DISTURBANCE_HZ,
        deg(ROLL_DISTURBANCE_DEG),
    );
    let pitch_disturbance = lowpass_noise(
        &mut rng(seed, STREAM_PITCH_DISTURBANCE),
        n,
        DISTURBANCE_HZ,
        deg(PITCH_DISTURBANCE_DEG),
    );
    let (roll_bumps, pitch_bumps) = bumps(&mut rng(seed, STREAM_BUMPS), n);

    let [ir, ip, ih] = axes;
    let roll_scale = deg(ROLL_AMPLITUDE_DEG) / ROLL_KAPPA.tanh();
    let samples = (0..n)
        .map(|k| {
            let t = k as f64 * SAMPLE_DT;
            let phi = phase(t);
            let roll =
                roll_scale * (ROLL_KAPPA * phi.sin()).tanh() + roll_disturbance[k] + roll_bumps[k];
            let pitch = deg(PITCH_AMPLITUDE_DEG) * (2.0 * phi).cos()
                + deg(CADENCE_AMPLITUDE_DEG) * (2.0 * PI * CADENCE_HZ * t).sin()
                + pitch_noise[k]
                + pitch_disturbance[k]
                + pitch_bumps[k];
            let w = raised_cosine(t / FADE_S) * raised_cosine((duration - t) / FADE_S);
            let mut p = frame.home;
            p[ir] += knee(w * roll, deg(ROLL_KNEE_DEG), deg(ROLL_LIMIT_DEG));
            p[ip] += knee(w * pitch, deg(PITCH_KNEE_DEG), deg(PITCH_LIMIT_DEG));
            p[ih] = frame.home[ih];
            p
        })
        .collect();
    Trajectory {
        name,
        dt: SAMPLE_DT,
        samples,
        measure: (0.0, duration),
    }
}

fn rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

/// The phase `Φ(t) = 2π ∫₀ᵗ f₈`, rad, in closed form.
fn phase(t: f64) -> f64 {
    let w = 2.0 * PI / LAP_VARIATION_PERIOD_S;
    let variation =
        LAP_VARIATION / w * ((LAP_VARIATION_PHASE).cos() - (w * t + LAP_VARIATION_PHASE).cos());
    2.0 * PI / T8_S * (t + variation)
}

/// C¹ knee limiter: the identity for `|x| ≤ knee`, then `knee + (limit − knee) tanh(..)`,
/// which joins with slope 1 and tends to `±limit` without reaching it.
fn knee(x: f64, knee: f64, limit: f64) -> f64 {
    let a = x.abs();
    if a <= knee {
        x
    } else {
        let w = limit - knee;
        (knee + w * ((a - knee) / w).tanh()).copysign(x)
    }
}

/// The AR(2) form of a second-order Butterworth low-pass at `cutoff_hz`, sampled at
/// [`SAMPLE_DT`] by impulse invariance.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Ar2 {
    a1: f64,
    a2: f64,
    /// Stationary variance of the output for unit-variance input.
    gain: f64,
}

impl Ar2 {
    fn butterworth(cutoff_hz: f64) -> Ar2 {
        let wn = 2.0 * PI * cutoff_hz;
        let zeta = FRAC_1_SQRT_2;
        // Poles z = r e^{±iθ}, from the continuous poles s = wn(−ζ ± i√(1 − ζ²)).
        let decay = zeta * wn * SAMPLE_DT;
        let theta = wn * SAMPLE_DT * (1.0 - zeta * zeta).sqrt();
        let r = (-decay).exp();
        let a1 = 2.0 * r * theta.cos();
        let a2 = -r * r;
        // γ₀ = (1 − a₂) / ((1 + a₂)(1 − a₂ − a₁)(1 − a₂ + a₁)), with the small factors in
        // cancellation-free forms: 1 + a₂ = 1 − r², 1 − a₂ − a₁ = (1 − r)² + 4r sin²(θ/2).
        let one_plus_a2 = -(-2.0 * decay).exp_m1();
        let one_minus_r = -(-decay).exp_m1();
        let low = one_minus_r * one_minus_r + 4.0 * r * (0.5 * theta).sin().powi(2);
        let high = 1.0 - a2 + a1;
        let gain = (1.0 - a2) / (one_plus_a2 * low * high);
        Ar2 { a1, a2, gain }
    }
}

/// `n` samples of Gaussian low-pass noise with cut-off `cutoff_hz` and stationary standard
/// deviation `sigma` (see the module documentation).
fn lowpass_noise(rng: &mut ChaCha8Rng, n: usize, cutoff_hz: f64, sigma: f64) -> Vec<f64> {
    let f = Ar2::butterworth(cutoff_hz);
    let scale = sigma / f.gain.sqrt();
    // Stationary start: (y[−2], y[−1]) jointly Gaussian with variance γ₀ and lag-1
    // correlation ρ₁ = a₁ / (1 − a₂).
    let rho = f.a1 / (1.0 - f.a2);
    let sd = f.gain.sqrt();
    let z0: f64 = rng.sample(StandardNormal);
    let z1: f64 = rng.sample(StandardNormal);
    let mut y2 = sd * z0;
    let mut y1 = rho * y2 + sd * (1.0 - rho * rho).max(0.0).sqrt() * z1;
    (0..n)
        .map(|_| {
            let e: f64 = rng.sample(StandardNormal);
            let y = f.a1 * y1 + f.a2 * y2 + e;
            y2 = y1;
            y1 = y;
            scale * y
        })
        .collect()
}

/// Poisson bumps over `n` samples: roll and pitch series of half-sines.
fn bumps(rng: &mut ChaCha8Rng, n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut roll = vec![0.0; n];
    let mut pitch = vec![0.0; n];
    let end = (n - 1) as f64 * SAMPLE_DT;
    let width = (BUMP_S / SAMPLE_DT).round() as usize;
    let mut t = 0.0;
    loop {
        let gap: f64 = rng.sample(Exp1);
        t += gap / BUMP_RATE_HZ;
        if t >= end {
            break;
        }
        let a_roll = ROLL_BUMP_DEG.to_radians() * rng.sample::<f64, _>(StandardNormal);
        let a_pitch = PITCH_BUMP_DEG.to_radians() * rng.sample::<f64, _>(StandardNormal);
        let first = (t / SAMPLE_DT).ceil() as usize;
        for k in first..(first + width + 1).min(n) {
            let u = (k as f64 * SAMPLE_DT - t) / BUMP_S;
            if (0.0..=1.0).contains(&u) {
                let shape = (PI * u).sin();
                roll[k] += a_roll * shape;
                pitch[k] += a_pitch * shape;
            }
        }
    }
    (roll, pitch)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shapes::tests::assert_at_rest;
    use crate::test_frames::mapaman;

    /// Statistics of a series, in degrees: (min, max, RMS, max |rate| in deg/s).
    fn stats(tr: &Trajectory, axis: usize) -> (f64, f64, f64, f64) {
        let v: Vec<f64> = tr.samples.iter().map(|p| p[axis].to_degrees()).collect();
        let min = v.iter().copied().fold(f64::INFINITY, f64::min);
        let max = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let rms = (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
        let rate = v
            .windows(2)
            .map(|w| ((w[1] - w[0]) / tr.dt).abs())
            .fold(0.0, f64::max);
        (min, max, rms, rate)
    }

    fn ride(seed: u64) -> Trajectory {
        bicycle8(&mapaman(), [0, 1, 2], seed, 126.0, "bicycle8".into())
    }

    #[test]
    fn seed_7_is_in_the_ballpark_of_the_models_report() {
        let tr = ride(7);
        assert_eq!(tr.samples.len(), 126_001);
        assert_eq!(tr.measure, (0.0, 126.0));
        let (rmin, rmax, rrms, rrate) = stats(&tr, 0);
        let (pmin, pmax, prms, prate) = stats(&tr, 1);
        println!(
            "seed 7: roll {rmin:.2}..{rmax:.2} deg, RMS {rrms:.2} deg, max rate {rrate:.1} deg/s; \
             pitch {pmin:.2}..{pmax:.2} deg, RMS {prms:.2} deg, max rate {prate:.1} deg/s"
        );
        let peak = rmax.max(-rmin);
        assert!((12.0..=15.0).contains(&peak), "roll peak {peak}");
        assert!((8.0..=12.0).contains(&rrms), "roll RMS {rrms}");
        assert!(pmax <= 10.0 && pmin >= -10.0, "pitch {pmin}..{pmax}");
        assert!((1.0..=3.0).contains(&prms), "pitch RMS {prms}");
        assert!(rrate < 120.0, "roll rate {rrate}");
        for p in &tr.samples {
            assert_eq!(p[2], 0.22);
        }
    }

    #[test]
    fn every_seed_stays_inside_the_limiter() {
        for seed in 0..5 {
            let tr = bicycle8(&mapaman(), [0, 1, 2], seed, 60.0, "b".into());
            let (rmin, rmax, ..) = stats(&tr, 0);
            let (pmin, pmax, ..) = stats(&tr, 1);
            assert!(rmin > -15.0 && rmax < 15.0 && pmin > -10.0 && pmax < 10.0);
        }
    }

    #[test]
    fn starts_and_ends_at_rest_at_home() {
        let frame = mapaman();
        let tr = ride(7);
        assert_at_rest(&tr, frame.home, frame.home, 1e-12);
        // Offsets are added to a non-level home.
        let mut frame = mapaman();
        frame.home = [0.01, -0.02, 0.21];
        let tr = bicycle8(&frame, [0, 1, 2], 3, 20.0, "b".into());
        assert_at_rest(&tr, frame.home, frame.home, 1e-12);
    }

    #[test]
    fn same_seed_same_ride_other_seed_other_ride() {
        let a = ride(7);
        assert_eq!(a, ride(7));
        let b = ride(8);
        assert_ne!(a.samples, b.samples);
        let diff = a
            .samples
            .iter()
            .zip(&b.samples)
            .map(|(x, y)| (x[0] - y[0]).abs())
            .fold(0.0, f64::max);
        assert!(diff.to_degrees() > 0.5, "{diff}");
    }

    #[test]
    fn knee_limiter_is_c1_and_bounded() {
        let (k, l) = (12.0, 15.0);
        assert_eq!(knee(5.0, k, l), 5.0);
        assert_eq!(knee(-12.0, k, l), -12.0);
        let h = 1e-6;
        let slope = (knee(k + h, k, l) - knee(k, k, l)) / h;
        assert!((slope - 1.0).abs() < 1e-5, "{slope}");
        assert!(knee(1e9, k, l) <= l && knee(-1e9, k, l) >= -l);
        assert!(knee(20.0, k, l) > knee(16.0, k, l));
        assert_eq!(knee(-20.0, k, l), -knee(20.0, k, l));
    }

    #[test]
    fn phase_averages_one_eight_per_18_s() {
        assert_eq!(phase(0.0), 0.0);
        // After a whole variation period, the variation has integrated to zero.
        let p = phase(LAP_VARIATION_PERIOD_S);
        assert!((p - 2.0 * PI * LAP_VARIATION_PERIOD_S / T8_S).abs() < 1e-12);
        // The frequency varies by ±8 %.
        let f = |t: f64| (phase(t + 1e-4) - phase(t - 1e-4)) / 2e-4 / (2.0 * PI) * T8_S;
        let (lo, hi) = (0..5500)
            .map(|k| f(k as f64 * 0.01))
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                (a.min(x), b.max(x))
            });
        assert!(
            (lo - 0.92).abs() < 1e-4 && (hi - 1.08).abs() < 1e-4,
            "{lo} {hi}"
        );
    }

    #[test]
    fn ar2_variance_gain_matches_the_impulse_response() {
        for fc in [0.05, 2.0] {
            let f = Ar2::butterworth(fc);
            // Σ h[k]² of the recursion's impulse response.
            let (mut y1, mut y2, mut sum) = (0.0, 0.0, 0.0);
            for k in 0..2_000_000 {
                let y = f.a1 * y1 + f.a2 * y2 + if k == 0 { 1.0 } else { 0.0 };
                sum += y * y;
                y2 = y1;
                y1 = y;
            }
            assert!(
                (sum / f.gain - 1.0).abs() < 1e-6,
                "{fc}: {sum} vs {}",
                f.gain
            );
        }
    }

    #[test]
    fn lowpass_noise_has_the_stated_sigma() {
        let sigma = 0.8_f64.to_radians();
        let v = lowpass_noise(&mut rng(1, 9), 2_000_000, 2.0, sigma);
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        let sd = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64).sqrt();
        assert!((sd / sigma - 1.0).abs() < 0.03, "{}", sd / sigma);
        // Stationary from the first sample: the start is as wide as the rest, over many seeds.
        let starts: Vec<f64> = (0..400)
            .map(|s| lowpass_noise(&mut rng(s, 9), 1, 0.05, sigma)[0])
            .collect();
        let sd0 = (starts.iter().map(|x| x * x).sum::<f64>() / starts.len() as f64).sqrt();
        assert!((sd0 / sigma - 1.0).abs() < 0.15, "{}", sd0 / sigma);
    }

    #[test]
    fn bumps_arrive_at_about_the_poisson_rate() {
        let n = 1_000_001; // 1000 s
        let (roll, _) = bumps(&mut rng(5, STREAM_BUMPS), n);
        // Count bump starts: a sample that is zero followed by a non-zero one.
        let starts = roll
            .windows(2)
            .filter(|w| w[0] == 0.0 && w[1] != 0.0)
            .count();
        assert!((80..=160).contains(&starts), "{starts}");
        assert!(roll.iter().all(|x| x.abs() < 10f64.to_radians()));
    }
}
