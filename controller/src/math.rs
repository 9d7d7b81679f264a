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
}
