//! The effect of each calibration parameter on the plant (MODELS.md §4, `params`): link-side
//! Stribeck friction, IMU lag and random walk, rocker and joint zero errors, tablet
//! registration. A child of `plant`, so that it can set and read the plant's state.

use super::*;

/// Link 1 of the horizontal 3-RRR (no backlash, so no impact) driven by `volts` on motor 1 for
/// `ticks` ms: how far it turns.
fn drive_link(set: &[(&str, f64)], volts: f64, ticks: u32) -> f64 {
    let mut p = PlantParams::ideal(RigKind::Rrr3);
    p.drive.backlash = 0.0;
    for (k, v) in set {
        p.set(k, *v).unwrap();
    }
    let mut plant = Plant::new(RigKind::Rrr3, p, 1, 1000.0).unwrap();
    let q0 = plant.truth().link[0];
    for _ in 0..ticks {
        plant.step([volts, 0.0, 0.0]).unwrap();
    }
    plant.truth().link[0] - q0
}

/// 0.4 V (≈ 0.2 N·m at stall through the gears) for 0.5 s.
fn push_link(set: &[(&str, f64)]) -> f64 {
    drive_link(set, 0.4, 500).abs()
}

#[test]
fn link_coulomb_and_stribeck_friction_hold_a_link_against_a_small_torque() {
    let free = push_link(&[("link_coulomb_nm", 0.05)]);
    assert!(free > 0.05, "{free}");
    // The same Coulomb level with 0.3 N·m of static excess: the drive cannot break it away.
    let stuck = push_link(&[("link_coulomb_nm", 0.05), ("link_stribeck_nm", 0.3)]);
    assert!(stuck < 1e-6, "{stuck}");
    // As much Coulomb friction: stuck too.
    let coulomb = push_link(&[("link_coulomb_nm", 0.35)]);
    assert!(coulomb < 1e-6, "{coulomb}");
}

#[test]
fn stribeck_friction_fades_with_speed() {
    // Moving well above the Stribeck velocity, the excess is nearly gone: the link turns
    // almost as far as with Coulomb friction alone; at a high Stribeck velocity it does not.
    let driven = |set: &[(&str, f64)]| drive_link(set, 2.0, 150);
    let coulomb = driven(&[("link_coulomb_nm", 0.05)]);
    let slow = driven(&[("link_coulomb_nm", 0.05), ("link_stribeck_nm", 0.5)]);
    let fast = driven(&[
        ("link_coulomb_nm", 0.05),
        ("link_stribeck_nm", 0.5),
        ("stribeck_vel_deg_s", 100.0),
    ]);
    assert!(
        (slow - coulomb).abs() < 0.05 * coulomb,
        "{slow} vs {coulomb}"
    );
    assert!(fast < 0.95 * coulomb, "{fast} vs {coulomb}");
}

/// A quiet MaPaMan-I plant (no IMU noise or bias) with the given parameters.
fn quiet_mapaman(set: &[(&str, f64)]) -> Plant {
    let mut p = PlantParams::ideal(RigKind::Mapaman);
    for (k, v) in [("imu_noise_deg", 0.0), ("imu_bias_deg", 0.0)]
        .iter()
        .chain(set)
    {
        p.set(k, *v).unwrap();
    }
    Plant::new(RigKind::Mapaman, p, 1, 1000.0).unwrap()
}

#[test]
fn imu_lag_delays_the_attitude() {
    // A step of 1° in the true roll, read 50 times at 1 kHz: the reading follows the
    // first-order lag 1 − exp(−t/τ), within one 0.05° count.
    for lag in [0.01, 0.2] {
        let mut plant = quiet_mapaman(&[("imu_lag_s", lag), ("imu_random_walk_deg_sqrt_s", 0.0)]);
        let roll0 = plant.imu_angles[0];
        plant.imu_angles[0] = roll0 + 1f64.to_radians();
        let mut last = 0.0;
        for _ in 0..51 {
            if let Some(imu) = plant.sense().imu {
                last = imu.value[0] - roll0;
            }
        }
        // The delivered sample was taken one call earlier: 50 lag updates.
        let expect = 1f64.to_radians() * (1.0 - (-0.05 / lag).exp());
        assert!(
            (last - expect).abs() <= 0.05f64.to_radians(),
            "lag {lag}: {last} vs {expect}"
        );
    }
}

#[test]
fn imu_random_walk_drifts_a_still_platform() {
    // 5000 samples at 100 Hz (50 s) of a still platform: constant without the walk, spread
    // by about 0.5°/√s · √50 s ≈ 3.5° (σ) with it.
    let spread = |walk: f64| {
        let mut plant = quiet_mapaman(&[("imu_random_walk_deg_sqrt_s", walk)]);
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for _ in 0..5000 {
            if let Some(imu) = plant.sense().imu {
                lo = lo.min(imu.value[1]);
                hi = hi.max(imu.value[1]);
            }
        }
        hi - lo
    };
    assert_eq!(spread(0.0), 0.0);
    assert!(spread(0.5) > 1f64.to_radians(), "{}", spread(0.5));
}

#[test]
fn a_rocker_zero_error_shifts_that_rocker_reading() {
    let mut a = quiet_mapaman(&[]);
    let mut b = quiet_mapaman(&[("rocker_zero_deg_2", 1.0)]);
    let (ra, rb) = (a.sense().rocker.unwrap(), b.sense().rocker.unwrap());
    let res = a.p.sensors.link_res;
    assert!((rb[1] - ra[1] - 1f64.to_radians()).abs() <= res + 1e-12);
    assert_eq!((ra[0], ra[2]), (rb[0], rb[2]));
    // The motors and the truth are untouched: the error is the encoder's.
    assert_eq!(a.truth(), b.truth());
}

#[test]
fn a_joint_zero_error_shifts_that_motor_reading() {
    let p = PlantParams::ideal(RigKind::Rrr3);
    let mut q = p;
    q.set("joint_zero_deg_3", -0.7).unwrap();
    let mut a = Plant::new(RigKind::Rrr3, p, 1, 1000.0).unwrap();
    let mut b = Plant::new(RigKind::Rrr3, q, 1, 1000.0).unwrap();
    let (ma, mb) = (a.sense().motor, b.sense().motor);
    let count = 2.0 * std::f64::consts::PI / p.sensors.motor_counts / p.drive.n;
    assert!((mb[2] - ma[2] + 0.7f64.to_radians()).abs() <= count + 1e-12);
    assert_eq!((ma[0], ma[1]), (mb[0], mb[1]));
}

#[test]
fn tablet_registration_rotates_scales_and_offsets_the_readings() {
    let read = |set: &[(&str, f64)]| {
        let mut p = PlantParams::ideal(RigKind::Rrr3);
        p.sensors.tablet_noise = 0.0;
        p.sensors.tablet_res = 0.0;
        for (k, v) in set {
            p.set(k, *v).unwrap();
        }
        let mut plant = Plant::new(RigKind::Rrr3, p, 1, 1000.0).unwrap();
        plant.pose = [0.05, 0.0, 0.0];
        plant.sense();
        plant.tick = 10;
        plant.sense().tablet.unwrap().value
    };
    let id = read(&[]);
    assert!(
        (id[0] - 0.05).abs() < 1e-12 && id[1].abs() < 1e-12,
        "{id:?}"
    );
    let s = read(&[("tablet_scale", 1.02)]);
    assert!((s[0] - 0.051).abs() < 1e-12, "{s:?}");
    let r = read(&[("tablet_rotation_deg", 1.0)]);
    assert!(
        (r[1] - 0.05 * 1f64.to_radians().sin()).abs() < 1e-12,
        "{r:?}"
    );
    let o = read(&[("tablet_offset_x_mm", 2.0), ("tablet_offset_y_mm", -3.0)]);
    assert!(
        (o[0] - 0.052).abs() < 1e-12 && (o[1] + 0.003).abs() < 1e-12,
        "{o:?}"
    );
}
