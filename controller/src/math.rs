//! The one place that names concrete nalgebra types; the rest of the crate uses these aliases.

/// A 3-vector of `f64` (points, directions, joint or task triples).
pub type Vec3 = nalgebra::Vector3<f64>;
/// A 3×3 matrix of `f64` (Jacobians, rotations, mass matrices).
pub type Mat3 = nalgebra::Matrix3<f64>;
/// A 2-vector of `f64` (planar points).
pub type Vec2 = nalgebra::Vector2<f64>;

/// Rotation `R = Rz(yaw) · Ry(pitch) · Rx(roll)` (ZYX, as an IMU reports it).
pub fn rot_zyx(roll: f64, pitch: f64, yaw: f64) -> Mat3 {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    Mat3::new(
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
        -sp,
        cp * sr,
        cp * cr,
    )
}

/// Roll, pitch, yaw (ZYX) of a rotation matrix.
pub fn zyx_of(r: &Mat3) -> (f64, f64, f64) {
    let roll = r[(2, 1)].atan2(r[(2, 2)]);
    let pitch = (-r[(2, 0)]).atan2(r[(0, 0)].hypot(r[(1, 0)]));
    let yaw = r[(1, 0)].atan2(r[(0, 0)]);
    (roll, pitch, yaw)
}

/// Rotation about z by `a`.
pub fn rot_z(a: f64) -> Mat3 {
    let (s, c) = a.sin_cos();
    Mat3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// `[f64; 3]` to [`Vec3`].
pub fn v3(a: [f64; 3]) -> Vec3 {
    Vec3::new(a[0], a[1], a[2])
}

/// [`Vec3`] to `[f64; 3]`.
pub fn arr(v: &Vec3) -> [f64; 3] {
    [v.x, v.y, v.z]
}

/// How far from its anchor [`SinCosNear`] and [`AngleNear`] evaluate by series, rad (as |Δ| or
/// |tan Δ|). There the series below are exact to about 1e-19 relative, far under an ulp;
/// beyond it the libm function is called and its argument becomes the new anchor.
pub const NEAR: f64 = 1.0 / 64.0;

/// `sin_cos` of an angle near the last one that needed libm: sin(a₀ + d) from a₀'s sine and
/// cosine and short Taylor series of d (|d| ≤ [`NEAR`]); angles within [`NEAR`] of 0 by the
/// series about 0. For the angles a control loop feeds in, which move by microradians a tick.
/// The error is within 2 ε·max(|value|, [`NEAR`]) of libm's: relative for values above
/// [`NEAR`] and for small angles, absolute (≈ 3e-18) near the other zeros of sin and cos.
/// Fixed size; whatever the anchor, the value is the same to rounding. (No `PartialEq`: the
/// empty anchor is NaN.)
#[derive(Debug, Clone, Copy)]
pub struct SinCosNear {
    angle: f64,
    sin: f64,
    cos: f64,
}

impl SinCosNear {
    /// No anchor yet: the first call takes libm's value (NaN never compares near).
    pub const NEW: SinCosNear = SinCosNear {
        angle: f64::NAN,
        sin: f64::NAN,
        cos: f64::NAN,
    };

    /// (sin a, cos a), as `f64::sin_cos`.
    #[inline]
    pub fn sin_cos(&mut self, a: f64) -> (f64, f64) {
        if a.abs() <= NEAR {
            // Near zero, about zero: sin a keeps its full relative precision.
            let (sa, cm1) = small_sin_cosm1(a);
            return (sa, 1.0 + cm1);
        }
        let d = a - self.angle;
        if d.abs() <= NEAR {
            let (sd, cm1) = small_sin_cosm1(d);
            // The small corrections first, so the result is rounded once, near a₀'s value.
            return (
                self.sin + (self.cos * sd + self.sin * cm1),
                self.cos + (self.cos * cm1 - self.sin * sd),
            );
        }
        let (s, c) = a.sin_cos();
        *self = SinCosNear {
            angle: a,
            sin: s,
            cos: c,
        };
        (s, c)
    }
}

/// sin d and cos d − 1 for |d| ≤ [`NEAR`], each to its d⁸ term (sin keeps the sign of a zero).
#[inline]
fn small_sin_cosm1(d: f64) -> (f64, f64) {
    let d2 = d * d;
    let sd = d * (1.0 - d2 * (1.0 / 6.0 - d2 * (1.0 / 120.0 - d2 * (1.0 / 5040.0))));
    let cm1 = -d2 * (0.5 - d2 * (1.0 / 24.0 - d2 * (1.0 / 720.0 - d2 * (1.0 / 40320.0))));
    (sd, cm1)
}

/// asin y for |y| ≤ [`NEAR`], to its y⁹ term (keeps the sign of a zero).
#[inline]
fn small_asin(y: f64) -> f64 {
    let y2 = y * y;
    y * (1.0 + y2 * (1.0 / 6.0 + y2 * (3.0 / 40.0 + y2 * (5.0 / 112.0 + y2 * (35.0 / 1152.0)))))
}

/// atan t for |t| ≤ [`NEAR`], to its t⁹ term (keeps the sign of a zero).
#[inline]
fn small_atan(t: f64) -> f64 {
    let t2 = t * t;
    t * (1.0 - t2 * (1.0 / 3.0 - t2 * (1.0 / 5.0 - t2 * (1.0 / 7.0 - t2 * (1.0 / 9.0)))))
}

/// `atan2(s, c)` near the last angle that needed libm: the anchor's angle plus the small angle
/// Δ between the two vectors, tan Δ = (anchor × v)/(anchor · v) (|tan Δ| ≤ [`NEAR`], by the
/// arctangent series; the vectors' lengths cancel); angles within [`NEAR`] of 0 by the series
/// about 0. Near the ±π cut, off the series' range, and for NaN or infinities, libm's `atan2`.
/// The error is within 2 ε·max(|angle|, [`NEAR`]) of libm's. (No `PartialEq`: the empty anchor
/// is NaN.)
#[derive(Debug, Clone, Copy)]
pub struct AngleNear {
    angle: f64,
    cos: f64,
    sin: f64,
}

impl AngleNear {
    /// No anchor yet: the first call takes libm's value (NaN never compares near).
    pub const NEW: AngleNear = AngleNear {
        angle: f64::NAN,
        cos: f64::NAN,
        sin: f64::NAN,
    };

    /// [`Self::angle`] of a vector its caller knows to be of unit length (a rotation's cosine
    /// and sine): the small angle by the arcsine of the sine (about zero) or of the cross
    /// product (about the anchor), without a division. A vector whose squared length is off 1
    /// by more than 1e-14 goes to [`Self::angle`].
    #[inline]
    pub fn unit_angle(&mut self, c: f64, s: f64) -> f64 {
        if (c * c + s * s - 1.0).abs() <= 1e-14 {
            if c > 0.0 && s.abs() <= NEAR {
                return small_asin(s);
            }
            let (y, x) = self.turn_from_anchor(c, s);
            if x > 0.0 && y.abs() <= NEAR {
                if let Some(a) = self.plus(small_asin(y)) {
                    return a;
                }
            }
        }
        self.angle(c, s)
    }

    /// The angle of the vector (`c`, `s`), as `s.atan2(c)`.
    #[inline]
    pub fn angle(&mut self, c: f64, s: f64) -> f64 {
        // The range tests multiply (a division only where a series is taken); an infinite or
        // NaN cosine fails them, so infinities reach libm.
        if c > 0.0 && c < f64::INFINITY && s.abs() <= NEAR * c {
            // Near zero, about zero: the angle keeps its full relative precision.
            return small_atan(s / c);
        }
        let (y, x) = self.turn_from_anchor(c, s);
        if x > 0.0 && x < f64::INFINITY && y.abs() <= NEAR * x {
            if let Some(a) = self.plus(small_atan(y / x)) {
                return a;
            }
        }
        let a = s.atan2(c);
        *self = AngleNear {
            angle: a,
            cos: c,
            sin: s,
        };
        a
    }

    /// |v|·|anchor| times the sine and cosine of the angle from the anchor to v = (`c`, `s`).
    #[inline]
    fn turn_from_anchor(&self, c: f64, s: f64) -> (f64, f64) {
        (s * self.cos - c * self.sin, c * self.cos + s * self.sin)
    }

    /// The anchor's angle plus `delta`, unless that is near the cut at ±π, where the sum could
    /// leave atan2's range (−π, π].
    #[inline]
    fn plus(&self, delta: f64) -> Option<f64> {
        let a = self.angle + delta;
        (a.abs() < std::f64::consts::PI - NEAR).then_some(a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zyx_round_trip() {
        for &(r, p, y) in &[(0.1, -0.2, 0.3), (-0.25, 0.17, -0.02), (0.0, 0.0, 0.0)] {
            let m = rot_zyx(r, p, y);
            let (r2, p2, y2) = zyx_of(&m);
            assert!((r - r2).abs() < 1e-14 && (p - p2).abs() < 1e-14 && (y - y2).abs() < 1e-14);
            assert!((m * m.transpose() - Mat3::identity()).norm() < 1e-14);
        }
    }

    /// Within 2 ulp of libm (of the value, or of [`NEAR`] for smaller values) over slow and
    /// fast random walks, jumps, both signs, NaN and infinities.
    #[test]
    fn near_anchor_trigonometry_matches_libm() {
        use rand::{Rng, SeedableRng};
        let ulps = |a: f64, b: f64| {
            if a == b {
                0.0
            } else {
                (a - b).abs() / (f64::EPSILON * a.abs().max(b.abs()).max(NEAR))
            }
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let (mut sc, mut an, mut unit) = (SinCosNear::NEW, AngleNear::NEW, AngleNear::NEW);
        let (mut worst_sc, mut worst_an, mut series) = (0.0f64, 0.0f64, 0u32);
        let mut a = 0.3f64;
        for k in 0..400_000u32 {
            let step = match k % 4000 {
                0 => rng.random_range(-3.0..3.0),
                1..=1999 => rng.random_range(-1e-5..1e-5),
                _ => rng.random_range(-3e-3..3e-3),
            };
            a = (a + step).clamp(-3.0, 3.0);
            let (s, c) = sc.sin_cos(a);
            let (s0, c0) = a.sin_cos();
            worst_sc = worst_sc.max(ulps(s, s0)).max(ulps(c, c0));
            // Absolute error in units of the angle's size class (sin of a tiny angle is tiny).
            let th = an.angle(c0, s0);
            let th0 = s0.atan2(c0);
            worst_an = worst_an.max(ulps(th, th0));
            worst_an = worst_an.max(ulps(unit.unit_angle(c0, s0), th0));
            series += u32::from(sc.angle != a);
        }
        eprintln!("near-anchor trigonometry: sin_cos {worst_sc:.2}, atan2 {worst_an:.2} ulp");
        assert!(worst_sc <= 2.0, "sin_cos: {worst_sc} ulp");
        assert!(worst_an <= 2.0, "atan2: {worst_an} ulp");
        assert!(series > 300_000, "only {series} of 400000 by series");
        let same = |a: f64, b: f64| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan());
        for v in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let (s, c) = sc.sin_cos(v);
            assert!(s.is_nan() && c.is_nan());
            for (c, s) in [(v, 0.5), (0.5, v), (v, v), (v, 0.0), (0.0, v)] {
                assert!(same(an.angle(c, s), s.atan2(c)), "atan2({s}, {c})");
            }
        }
        // Vectors of any length, signed zeros, both sides of the ±π cut (an anchor at
        // π − 0.01, then −π + 0.005), the angle's sign flipping between calls.
        let pi = std::f64::consts::PI;
        let cases = [
            (1.0, -0.0),
            (-1.0, -0.0),
            (-1.0, 0.0),
            (f64::INFINITY, 0.01),
            (1e-3 * 0.8f64.cos(), 1e-3 * 0.8f64.sin()),
            (1e3 * 0.8f64.cos(), 1e3 * 0.801f64.sin()),
            ((pi - 0.01).cos(), (pi - 0.01).sin()),
            ((-pi + 0.005).cos(), (-pi + 0.005).sin()),
            ((pi - 0.001).cos(), -0.0),
            (0.3f64.cos(), 0.3f64.sin()),
            (0.3f64.cos(), -(0.3f64.sin())),
            (2.0 * 0.305f64.cos(), 2.0 * 0.305f64.sin()),
        ];
        for (c, s) in cases {
            let b = s.atan2(c);
            let u = unit.unit_angle(c, s);
            assert!(
                ulps(u, b) <= 2.0 && u.is_sign_negative() == b.is_sign_negative(),
                "unit_angle({s:e}, {c:e}): {u} against {b}"
            );
            let a = an.angle(c, s);
            assert!(
                ulps(a, b) <= 2.0 && a.is_sign_negative() == b.is_sign_negative(),
                "atan2({s:e}, {c:e}): {a} against {b}"
            );
        }
        for a in [-0.0, 0.0, -1e-300, pi, -pi, pi / 2.0, 3.13, 1e6, -0.3, 0.3] {
            let (s, c) = sc.sin_cos(a);
            let (s0, c0) = a.sin_cos();
            assert!(
                ulps(s, s0) <= 2.0
                    && ulps(c, c0) <= 2.0
                    && s.is_sign_negative() == s0.is_sign_negative(),
                "sin_cos({a})"
            );
        }
        // And it recovers at once.
        assert_eq!(sc.sin_cos(0.25), 0.25f64.sin_cos());
        let (s, c) = 0.25f64.sin_cos();
        assert_eq!(an.angle(c, s), s.atan2(c));
    }
}
