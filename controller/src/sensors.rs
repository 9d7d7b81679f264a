//! Sensor models (MODELS.md §4.3) and the frame a rig delivers to the controller each tick.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// A reading that arrives at its own rate, stamped with the time it was taken.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Timed<T> {
    /// When the sensor took it, s (rig time).
    pub t: f64,
    /// Counts readings since start; a new value has a new `seq`.
    pub seq: u64,
    /// The reading.
    pub value: T,
}

/// Everything the rig's sensors say at one controller tick. SI units.
///
/// Fixed size and `Copy`: it crosses the real-time boundary and the wire without allocating.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SensorFrame {
    /// Counts frames since start.
    pub seq: u64,
    /// Rig time when sampled, s.
    pub t: f64,
    /// Motor encoders, expressed at the link (motor angle ÷ gear ratio), rad.
    pub motor: [f64; 3],
    /// Rocker encoders: the link-side crank angles (MaPaMan-I), rad.
    pub rocker: Option<[f64; 3]>,
    /// Strut encoders, absolute strut angles (MaPaMan-I), rad.
    pub strut: Option<[f64; 3]>,
    /// End-effector IMU roll, pitch, yaw (MaPaMan-I), rad; for evaluation only.
    pub imu: Option<Timed<[f64; 3]>>,
    /// Digitiser tablet (x, y) of the platform centroid (3-RRR), m.
    pub tablet: Option<Timed<[f64; 2]>>,
    /// Encoder channels the rig could not read for this frame (their values are not to be
    /// used): bit `3·s + j` for joint `j` (0-based) of sensor `s` (motor 0, rocker 1, strut 2).
    pub missing: u16,
}

/// The bit of [`SensorFrame::missing`] for joint `joint` (0-based) of encoder group `group`
/// (motor 0, rocker 1, strut 2).
pub const fn missing_bit(group: usize, joint: usize) -> u16 {
    1 << (3 * group + joint)
}

/// `x.floor()`, bit for bit, inline: on baseline x86-64 (no SSE4.1) `f64::floor` is a libm
/// call, and the plant reads nine encoders every control tick.
#[inline]
fn floor(x: f64) -> f64 {
    // Zero keeps its sign; beyond 2^52 (and inf, NaN) every value is whole already.
    if x == 0.0 || x.is_nan() || x.abs() >= 4_503_599_627_370_496.0 {
        return x;
    }
    let t = x as i64 as f64;
    if t > x {
        t - 1.0
    } else {
        t
    }
}

/// An incremental encoder: q̂ = Δ·floor(q/Δ + ξ), with a fixed random phase ξ ∈ [0, 1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Encoder {
    /// Resolution Δ, in the measured quantity's unit.
    res: f64,
    /// 1/Δ: a reading multiplies (nine readings a control tick; a division costs several
    /// multiplications).
    inv_res: f64,
    /// Phase ξ ∈ [0, 1): where the zero falls inside a count.
    pub phase: f64,
    /// Zero error added before quantising (e.g. a misaligned strut encoder), same unit.
    pub zero: f64,
}

impl Encoder {
    /// An encoder with a random phase and no zero error.
    pub fn new(res: f64, rng: &mut ChaCha8Rng) -> Encoder {
        Encoder {
            res,
            inv_res: 1.0 / res,
            phase: rng.random::<f64>(),
            zero: 0.0,
        }
    }

    /// The reading for true value `q`.
    pub fn read(&self, q: f64) -> f64 {
        self.res * floor((q + self.zero) * self.inv_res + self.phase)
    }
}

/// Quantises to the nearest multiple of `res` (IMU, tablet).
pub fn quantise_round(v: f64, res: f64) -> f64 {
    if res > 0.0 {
        (v / res).round() * res
    } else {
        v
    }
}

/// A standard normal sample.
pub fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

/// A sensor that samples every `every` ticks and delivers each sample one sample period later.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DelayedSampler<T: Copy> {
    every: u64,
    pending: Option<Timed<T>>,
    delivered: Option<Timed<T>>,
    seq: u64,
}

impl<T: Copy> DelayedSampler<T> {
    /// Samples every `every` controller ticks (at least 1).
    pub fn new(every: u64) -> Self {
        DelayedSampler {
            every: every.max(1),
            pending: None,
            delivered: None,
            seq: 0,
        }
    }

    /// Whether tick `tick` takes a sample.
    pub fn due(&self, tick: u64) -> bool {
        tick.is_multiple_of(self.every)
    }

    /// Takes a sample at time `t`: the previous one is delivered now, this one next time.
    pub fn take(&mut self, t: f64, value: T) {
        self.delivered = self.pending;
        self.seq += 1;
        self.pending = Some(Timed {
            t,
            seq: self.seq,
            value,
        });
    }

    /// The latest delivered reading.
    pub fn latest(&self) -> Option<Timed<T>> {
        self.delivered
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn inline_floor_is_f64_floor() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut cases = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            -1.5,
            2.0f64.powi(52),
            -(2.0f64.powi(52)) + 0.5,
            2.0f64.powi(53) + 2.0,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
            1.0 - f64::EPSILON,
            -1.0 + f64::EPSILON / 2.0,
            4503599627370495.5,
            -4503599627370495.5,
            f64::MAX,
            f64::MIN,
        ];
        for _ in 0..100_000 {
            let e: i32 = rng.random_range(-60..60);
            cases.push(rng.random_range(-1.0..1.0) * 2.0f64.powi(e));
        }
        for x in cases {
            assert_eq!(floor(x).to_bits(), x.floor().to_bits(), "{x:e}");
        }
        assert!(floor(f64::NAN).is_nan());
    }

    #[test]
    fn encoder_quantises_within_one_count() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let e = Encoder::new(0.25f64.to_radians(), &mut rng);
        let mut steps = std::collections::BTreeSet::new();
        for k in 0..10_000 {
            let q = -0.3 + 0.6 * k as f64 / 10_000.0;
            let r = e.read(q);
            let err = r - q;
            // floor(q/Δ + ξ)·Δ − q lies in [(ξ − 1)Δ, ξΔ).
            assert!(err >= (e.phase - 1.0) * e.res - 1e-15 && err < e.phase * e.res + 1e-15);
            steps.insert((r / e.res).round() as i64);
        }
        // 0.6 rad at 0.25° is 137.5 counts.
        assert!((137..=139).contains(&steps.len()), "{}", steps.len());
    }

    #[test]
    fn encoder_is_monotonic_and_uses_its_zero() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut e = Encoder::new(0.01, &mut rng);
        let a = e.read(0.123);
        e.zero = 0.05;
        assert!((e.read(0.123) - a - 0.05).abs() < 1e-12);
        assert!(e.read(0.2) >= e.read(0.19));
    }

    #[test]
    fn delayed_sampler_delivers_one_period_late() {
        let mut s = DelayedSampler::new(10);
        assert!(s.due(0) && !s.due(5) && s.due(10));
        s.take(0.0, 1.0);
        assert_eq!(s.latest(), None);
        s.take(0.01, 2.0);
        let r = s.latest().unwrap();
        assert_eq!((r.t, r.value, r.seq), (0.0, 1.0, 1));
    }

    #[test]
    fn round_quantiser() {
        assert_eq!(quantise_round(0.126, 0.05), 0.15000000000000002);
        assert_eq!(quantise_round(0.126, 0.0), 0.126);
    }
}
