//! What one drive axis does on its own, whatever its console says: hold a position on its
//! motor encoder ([`AxisHold`]) and stop along a profile ([`StopProfile`]). The rig's drive
//! (`drive::DriveModel`, three axes under one state) and each emulated EtherCAT drive
//! (`ethercat::rig`, one axis each) run them.

/// The quick stop's deceleration at the link, rad/s² (≈ 1150°/s²: a joint at its 3 rad/s rate
/// limit stops within 0.15 s and 13°; at the papers' trajectory speeds, within 30 ms and 0.5°).
pub const QUICK_STOP_DECEL: f64 = 20.0;
/// How long a quick stop holds at standstill before the torque goes off and the brake on, s.
pub const QUICK_STOP_SETTLE_S: f64 = 0.1;

/// Gains of the drive hold: a PID on the motor position (V/rad, V/(rad·s), V·s/rad at the
/// link). The integral takes up the load (gravity) within about a tenth of a second; it acts
/// on the motor side of the gearhead, so the backlash cannot make it hunt.
const HOLD_KP: f64 = 70.0;
const HOLD_KI: f64 = 700.0;
const HOLD_KD: f64 = 0.1;
/// Clamp of the integral term, V.
const HOLD_I_MAX: f64 = 6.0;

/// A drive's own position hold on its motor encoder: where the console's voltages stopped
/// when it asks the drive to hold, or a quick stop's moving target.
#[derive(Debug, Clone, Copy, Default)]
pub struct AxisHold {
    at: Option<f64>,
    prev: Option<f64>,
    integral: f64,
}

impl AxisHold {
    /// The hold's voltage for the motor position `motor` (rad at the link), period `dt`.
    pub fn volts(&mut self, motor: f64, dt: f64) -> f64 {
        if self.at.is_none() {
            self.integral = 0.0;
        }
        let at = *self.at.get_or_insert(motor);
        let prev = self.prev.unwrap_or(motor);
        self.prev = Some(motor);
        let e = at - motor;
        self.integral = (self.integral + HOLD_KI * e * dt).clamp(-HOLD_I_MAX, HOLD_I_MAX);
        HOLD_KP * e + self.integral - HOLD_KD * (motor - prev) / dt
    }

    /// The voltage that brings the motor position `motor` to `target` (a moving hold: a
    /// quick stop's profile, a position target), period `dt`.
    pub fn track(&mut self, target: f64, motor: f64, dt: f64) -> f64 {
        if self.at.is_none() {
            self.integral = 0.0;
        }
        self.at = Some(target);
        self.volts(motor, dt)
    }

    /// Releases the hold (the console commands again).
    pub fn release(&mut self, motor: f64) {
        self.at = None;
        self.prev = Some(motor);
    }
}

/// A quick stop's profile on one axis: from its speed when the stop starts (clamped to
/// `limit`), at [`QUICK_STOP_DECEL`] to standstill, then held there for
/// [`QUICK_STOP_SETTLE_S`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopProfile {
    /// The profile's position, rad at the link.
    pub pos: f64,
    /// Its velocity, rad/s.
    pub vel: f64,
    /// Time at standstill so far, s.
    pub still: f64,
}

impl StopProfile {
    /// A profile from `pos` at `rate` (rad/s, clamped to ±`limit`).
    pub fn start(pos: f64, rate: f64, limit: f64) -> StopProfile {
        StopProfile {
            pos,
            vel: rate.clamp(-limit, limit),
            still: 0.0,
        }
    }

    /// Advances it by `dt`: its position, or `None` once it has stood still for the settle
    /// time (torque off, brake on).
    pub fn step(&mut self, dt: f64) -> Option<f64> {
        let dv = QUICK_STOP_DECEL * dt;
        let v = self.vel;
        let nv = if v.abs() <= dv {
            0.0
        } else {
            v - dv * v.signum()
        };
        self.pos += 0.5 * (v + nv) * dt;
        self.vel = nv;
        if nv == 0.0 {
            self.still += dt;
        }
        (self.still <= QUICK_STOP_SETTLE_S).then_some(self.pos)
    }
}
