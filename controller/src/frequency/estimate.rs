//! Frequency responses from a periodic excitation in closed loop. The excitation `r` (the
//! offset added to the joint's target) is the instrument: every response is a ratio of cross
//! spectra with `r`, so the sensor noise and the disturbances that the loop feeds back, which
//! are uncorrelated with `r`, average out instead of biasing the estimate (an H1 estimate from
//! the plant's own input would be biased towards the inverse controller in closed loop).
//!
//! Each measured period is a DFT at the excited harmonics (a rectangular window over whole
//! periods: no leakage). With `R_p`, `U_p`, `Y_p` the line's values in period p:
//! - the plant seen by an encoder, `P = Σ Y_p R_p* / Σ U_p R_p*` (motor angle per volt);
//! - the closed loop, `T = Σ Y_p R_p* / Σ |R_p|²` (the encoder's angle per target offset);
//! - the coherence of `y` with `r` over the periods, `|Σ Y R*|² / (Σ|Y|² Σ|R|²)`;
//! - the relative standard error of `P` from the spread of the estimates of the multisine's
//!   random-phase realisations (noise and nonlinear distortion both), or of the periods' own
//!   ratios for the chirp and the PRBS (noise only), divided by √count.

use super::excite::Excitation;
use nalgebra::Complex;
use std::f64::consts::PI;

/// A complex number.
pub type C = Complex<f64>;

/// One line of one response.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Line {
    /// The response.
    pub h: C,
    /// Its relative standard error (σ / |h|).
    pub sigma_rel: f64,
    /// The coherence of the measured signal with the excitation, 0..1.
    pub coherence: f64,
}

/// The responses of one measurement, per line.
#[derive(Debug, Clone, PartialEq)]
pub struct Responses {
    /// The lines' frequencies, Hz.
    pub f_hz: Vec<f64>,
    /// Plant seen by the motor encoder, rad/V.
    pub motor: Vec<Line>,
    /// Plant seen by the link-side encoder (rocker, or the tablet's joint), rad/V.
    pub link: Vec<Line>,
    /// Closed loop, target offset to motor encoder.
    pub closed_motor: Vec<Line>,
}

/// The DFT of `x[start..][..period]` at `harmonic`, for each start.
fn periods(x: &[f64], starts: &[usize], period: usize, harmonic: usize) -> Vec<C> {
    let w = -2.0 * PI * harmonic as f64 / period as f64;
    starts
        .iter()
        .map(|&first| {
            x[first..first + period]
                .iter()
                .enumerate()
                .map(|(n, v)| C::from_polar(*v, w * n as f64))
                .sum()
        })
        .collect()
}

/// `Σ a b* / Σ c b*`.
fn iv(a: &[C], c: &[C], b: &[C]) -> C {
    let num: C = a.iter().zip(b).map(|(a, b)| a * b.conj()).sum();
    let den: C = c.iter().zip(b).map(|(c, b)| c * b.conj()).sum();
    num / den
}

/// One line of the ratio `a / c` with instrument `b`, over realisations (each a list of
/// periods): the mean of the realisations' estimates; its error from their spread (several
/// realisations) or from the periods' (one); the coherence of `a` with `b` over every period.
fn ratio(a: &[Vec<C>], c: &[Vec<C>], b: &[Vec<C>]) -> Line {
    let groups: Vec<(Vec<C>, Vec<C>, Vec<C>)> = if a.len() > 1 {
        (0..a.len())
            .map(|r| (a[r].clone(), c[r].clone(), b[r].clone()))
            .collect()
    } else {
        (0..a[0].len())
            .map(|p| (vec![a[0][p]], vec![c[0][p]], vec![b[0][p]]))
            .collect()
    };
    let each: Vec<C> = groups.iter().map(|(a, c, b)| iv(a, c, b)).collect();
    let n = each.len() as f64;
    let h = each.iter().sum::<C>() / n;
    let var = each.iter().map(|x| (x - h).norm_sqr()).sum::<f64>() / (n - 1.0).max(1.0);
    let sigma_rel = (var / n).sqrt() / h.norm().max(1e-300);
    let (af, bf): (Vec<C>, Vec<C>) = (a.concat(), b.concat());
    let num: C = af.iter().zip(&bf).map(|(a, b)| a * b.conj()).sum();
    let paa: f64 = af.iter().map(|v| v.norm_sqr()).sum();
    let pbb: f64 = bf.iter().map(|v| v.norm_sqr()).sum();
    let coherence = num.norm_sqr() / (paa * pbb);
    Line {
        h,
        sigma_rel: if sigma_rel.is_finite() {
            sigma_rel
        } else {
            f64::INFINITY
        },
        coherence: if coherence.is_finite() {
            coherence.clamp(0.0, 1.0)
        } else {
            0.0
        },
    }
}

/// The recorded signals of a measurement, one sample per tick from the excitation's start: the
/// excitation `r`, the joint's voltage `u`, its motor and link-side encoders.
pub struct Record<'a> {
    /// Excitation, rad.
    pub r: &'a [f64],
    /// Voltage, V.
    pub u: &'a [f64],
    /// Motor encoder, rad.
    pub motor: &'a [f64],
    /// Link-side encoder, rad (NaN where there is no reading yet: held at the previous one).
    pub link: &'a [f64],
}

/// The responses at every line of `e` from the measured periods of `rec`; `None` when the
/// record is shorter than the excitation's measured periods.
pub fn responses(e: &Excitation, rec: &Record<'_>) -> Option<Responses> {
    let need = e.measured.iter().flatten().max()? + e.period;
    let n = rec
        .r
        .len()
        .min(rec.u.len())
        .min(rec.motor.len())
        .min(rec.link.len());
    if n < need {
        return None;
    }
    let link = held(&rec.link[..need]);
    let (mut motor, mut linkl, mut closed) = (Vec::new(), Vec::new(), Vec::new());
    for &h in &e.harmonics {
        let dft = |x: &[f64]| -> Vec<Vec<C>> {
            e.measured
                .iter()
                .map(|starts| periods(x, starts, e.period, h))
                .collect()
        };
        let (r, u, m, l) = (dft(rec.r), dft(rec.u), dft(rec.motor), dft(&link));
        motor.push(ratio(&m, &u, &r));
        linkl.push(ratio(&l, &u, &r));
        closed.push(ratio(&m, &r, &r));
    }
    Some(Responses {
        f_hz: e.harmonics.iter().map(|&h| e.f_hz(h)).collect(),
        motor,
        link: linkl,
        closed_motor: closed,
    })
}

/// `x` with each NaN replaced by the value before it (the first finite one before any).
pub fn held(x: &[f64]) -> Vec<f64> {
    let first = x.iter().copied().find(|v| v.is_finite()).unwrap_or(0.0);
    let mut last = first;
    x.iter()
        .map(|v| {
            if v.is_finite() {
                last = *v;
            }
            last
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::super::excite::{Design, Excitation, Signal};
    use super::*;

    /// A discrete first-order lag y[k+1] = a y[k] + b u[k] under a P controller u = K (r − y),
    /// with noise on y: the estimate is the lag's own response, however much noise.
    #[test]
    fn a_known_discrete_plant_in_closed_loop_is_recovered() {
        let dt = 1e-3;
        let e = Excitation::new(Design {
            signal: Signal::Multisine,
            f_min_hz: 1.0,
            f_max_hz: 200.0,
            amplitude: 1f64.to_radians(),
            rate_limit: 3.0,
            dt,
        })
        .unwrap();
        let (a, b, k) = (0.98, 0.05, 2.0);
        let mut rng = 12345u64;
        let mut noise = || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            (rng as f64 / u64::MAX as f64 - 0.5) * 2e-6
        };
        let (mut y, mut u_rec, mut y_rec) = (0.0, Vec::new(), Vec::new());
        for &r in &e.samples {
            let meas = y + noise();
            let u = k * (r - meas);
            u_rec.push(u);
            y_rec.push(meas);
            y = a * y + b * u;
        }
        let rec = Record {
            r: &e.samples,
            u: &u_rec,
            motor: &y_rec,
            link: &y_rec,
        };
        let got = responses(&e, &rec).unwrap();
        for (f, line) in got.f_hz.iter().zip(&got.motor) {
            let z = C::from_polar(1.0, 2.0 * PI * f * dt);
            let want = C::new(b, 0.0) / (z - a);
            let db = 20.0 * (line.h.norm() / want.norm()).log10();
            let deg = (line.h / want).arg().to_degrees();
            assert!(db.abs() < 0.5 && deg.abs() < 3.0, "{f} Hz: {db} dB {deg}°");
            assert!(line.coherence > 0.9, "{f} Hz: coherence {}", line.coherence);
            assert!(line.sigma_rel < 0.05, "{f} Hz: σ {}", line.sigma_rel);
        }
    }
}
