//! The gains a real rig takes: not limp, and stable on the calibrated twin with the rig's loop
//! delay.
//!
//! The in-process twin has no command latency and an ideal amplifier, so a stiff gain set that
//! runs cleanly there can chatter on a rig with a tick of delay (`single.kp=1000, kd=10,
//! deriv_cutoff_hz=400` does: ±12 V at 140 Hz over the emulator). Before a gain set reaches a
//! real rig, [`check`] runs the strategy on the calibrated twin (the console's plant parameters)
//! with the measured loop delay as a command delay, through a small sine on every axis, under
//! the live loop's output monitor and following-error limit. A set that trips either, or leaves
//! the joints limp, is refused with the gain most out of line with its default and the reason.

use crate::live::monitor::{OutputMonitor, Verdict};
use crate::params::PlantParams;
use crate::plant::Plant;
use crate::rig::{Kinematics, RigKind, Strategy};
use crate::strategy::{gain_defs, Controller, Gains, LIMP_SHARE};
use std::fmt;

/// The longest loop delay the check models, ticks.
pub const MAX_DELAY_TICKS: usize = 16;
/// The excitation: a sine of this amplitude on the rig's first task axis (roll, deg; the
/// 3-RRR's x, mm) ...
const AMPLITUDE: f64 = 1.0;
/// ... at this frequency, Hz, for two cycles.
const FREQ_HZ: f64 = 1.0;

/// Why a gain set was refused for a real rig.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GainRefusal {
    /// The inner stiffness is below what holds the joints.
    #[error(
        "{strategy}.kp = {kp} leaves a real rig's joints limp: at least {min} V/rad ({share} % of \
         the default {default} V/rad)"
    )]
    Limp {
        /// The strategy.
        strategy: &'static str,
        /// Its inner K_p.
        kp: f64,
        /// The least accepted.
        min: f64,
        /// As a share of the default, %.
        share: f64,
        /// The default.
        default: f64,
    },
    /// The twin with the rig's delay trips the output monitor or the following error.
    #[error(
        "{strategy} gains refused for a real rig: on the calibrated twin with {delay} tick(s) of \
         loop delay, {why}; {gain} = {value} is {ratio} its default {default}"
    )]
    Unstable {
        /// The strategy.
        strategy: &'static str,
        /// The loop delay modelled, ticks.
        delay: usize,
        /// What happened on the twin.
        why: Why,
        /// The gain most out of line with its default.
        gain: &'static str,
        /// Its value.
        value: f64,
        /// Its default.
        default: f64,
        /// How far out of line ("14×", "1/20 of").
        ratio: Ratio,
    },
}

/// What the twin showed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Why {
    /// The output monitor's verdict.
    Output(Verdict),
    /// A following error beyond the live limit, rad, on a joint.
    Following(usize, f64),
    /// The simulation diverged or the kinematics failed.
    Diverged,
}

impl fmt::Display for Why {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Why::Output(Verdict::Chatter { joint, duty, hz }) => write!(
                f,
                "joint {} chatters (at the voltage limit {:.0} % of 100 ms, reversing {hz:.0} \
                 times a second)",
                joint + 1,
                duty * 100.0
            ),
            Why::Output(Verdict::Saturated { joint, share }) => write!(
                f,
                "the voltage is at its limit on {:.0} % of the ticks (joint {} most often)",
                share * 100.0,
                joint + 1
            ),
            Why::Following(joint, e) => write!(
                f,
                "joint {} lags {:.1}° behind a small 1 Hz sine",
                joint + 1,
                e.to_degrees()
            ),
            Why::Diverged => f.write_str("the simulation diverged"),
        }
    }
}

/// How far a gain is from its default, in words.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ratio(pub f64);

impl fmt::Display for Ratio {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.0 >= 1.0 {
            write!(f, "{:.1}×", self.0)
        } else if self.0 > 0.0 {
            write!(f, "1/{:.1} of", 1.0 / self.0)
        } else {
            f.write_str("zero against")
        }
    }
}

/// Refuses limp gains: an inner K_p below [`LIMP_SHARE`] of the default.
pub fn check_limp(kind: RigKind, strategy: Strategy, g: &Gains) -> Result<(), GainRefusal> {
    if !g.limp() {
        return Ok(());
    }
    let default = Gains::default_for(kind, strategy).kp;
    Err(GainRefusal::Limp {
        strategy: strategy.name(),
        kp: g.kp,
        min: LIMP_SHARE * default,
        share: LIMP_SHARE * 100.0,
        default,
    })
}

/// Checks a gain set for a real rig: not limp, and on the twin `params` at `rate_hz` with
/// `delay` ticks of loop delay (at least one), no chatter, no run-long saturation and no
/// following error beyond the live loop's limit. Off the control thread: it plans a trajectory.
pub fn check(
    kind: RigKind,
    params: &PlantParams,
    rate_hz: f64,
    strategy: Strategy,
    g: &Gains,
    delay: usize,
) -> Result<(), GainRefusal> {
    check_limp(kind, strategy, g)?;
    let delay = delay.clamp(1, MAX_DELAY_TICKS);
    let Some(why) = simulate(kind, params, rate_hz, strategy, g, delay) else {
        return Ok(());
    };
    let (gain, value, default, ratio) = most_out_of_line(kind, strategy, g);
    Err(GainRefusal::Unstable {
        strategy: strategy.name(),
        delay,
        why,
        gain,
        value,
        default,
        ratio: Ratio(ratio),
    })
}

/// The gain of `g` whose value is furthest from its default, by ratio either way: (name, value,
/// default, value / default).
fn most_out_of_line(kind: RigKind, s: Strategy, g: &Gains) -> (&'static str, f64, f64, f64) {
    let d = Gains::default_for(kind, s);
    let mut best = ("kp", g.kp, d.kp, 1.0, 1.0);
    for def in gain_defs(kind, s) {
        let (Some(v), Some(dv)) = (g.get(kind, s, def.name), d.get(kind, s, def.name)) else {
            continue;
        };
        if dv == 0.0 || !v.is_finite() {
            continue;
        }
        let r = v / dv;
        let off = if r > 0.0 {
            r.max(1.0 / r)
        } else {
            f64::INFINITY
        };
        if off > best.4 {
            best = (def.name, v, dv, r, off);
        }
    }
    (best.0, best.1, best.2, best.3)
}

/// Runs the strategy on the twin; what went wrong, if anything.
fn simulate(
    kind: RigKind,
    params: &PlantParams,
    rate_hz: f64,
    strategy: Strategy,
    g: &Gains,
    delay: usize,
) -> Option<Why> {
    let kin = Kinematics::nominal(kind);
    let frame = kind.frame();
    let spec = format!(
        "sine:axis={},amplitude={AMPLITUDE},freq_hz={FREQ_HZ},cycles=2",
        frame.axes[0].name
    );
    // Fails closed: what cannot be simulated is not accepted.
    let Some(plan) = spec
        .parse::<trajectories::Spec>()
        .ok()
        .and_then(|s| s.build(&frame).ok())
        .and_then(|t| kin.plan(&t).ok())
    else {
        return Some(Why::Diverged);
    };
    let Ok(mut plant) = Plant::new(kind, *params, 1, rate_hz) else {
        return Some(Why::Diverged);
    };
    let dt = 1.0 / rate_hz;
    let mut ctl = Controller::new(kind, strategy, *g, rate_hz, params.drive.v_max);
    let mut monitor = OutputMonitor::new(dt);
    let limit = crate::rig::limits::FOLLOWING_ERROR;
    let mut queue = [[0.0; 3]; MAX_DELAY_TICKS];
    let n = ((plan.traj.duration() + 0.3) * rate_hz).ceil() as usize;
    for tick in 0..n {
        let t = tick as f64 * dt;
        let f = plant.sense();
        let (x_d, theta_d) = plan.setpoint(t);
        let Ok(out) = ctl.tick(x_d, theta_d, &f) else {
            return Some(Why::Diverged);
        };
        if let Err(v) = monitor.observe(out.u, params.drive.v_max, true) {
            return Some(Why::Output(v));
        }
        let link = f.rocker.unwrap_or(f.motor);
        if let Some(k) = (0..3).find(|&k| (theta_d[k] - link[k]).abs() > limit) {
            return Some(Why::Following(k, (theta_d[k] - link[k]).abs()));
        }
        // The voltages of `delay` ticks ago act now (none before the first).
        queue[tick % MAX_DELAY_TICKS] = out.u;
        let applied = if tick >= delay {
            queue[(tick - delay) % MAX_DELAY_TICKS]
        } else {
            [0.0; 3]
        };
        if !out.u.iter().all(|v| v.is_finite()) || plant.step(applied).is_err() {
            return Some(Why::Diverged);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_pass_and_a_bang_bang_set_or_limp_gains_are_refused_with_a_reason() {
        for kind in RigKind::ALL {
            let p = PlantParams::for_rig(kind);
            for &s in kind.strategies() {
                let g = Gains::default_for(kind, s);
                for delay in [1, 2, 5] {
                    assert_eq!(
                        check(kind, &p, 1000.0, s, &g, delay),
                        Ok(()),
                        "{kind:?} {s:?}"
                    );
                }
            }
        }
        let k = RigKind::Mapaman;
        let p = PlantParams::for_rig(k);
        let mut hot = Gains::default_for(k, Strategy::Single);
        hot.kp = 1000.0;
        hot.kd = 10.0;
        hot.deriv_cutoff_hz = 400.0;
        let e = check(k, &p, 1000.0, Strategy::Single, &hot, 1).unwrap_err();
        let text = e.to_string();
        assert!(matches!(e, GainRefusal::Unstable { .. }), "{text}");
        assert!(
            text.contains("kd = 10") || text.contains("kp = 1000"),
            "{text}"
        );
        let mut limp = Gains::default_for(k, Strategy::Dual);
        limp.kp = 0.0;
        let e = check(k, &p, 1000.0, Strategy::Dual, &limp, 1).unwrap_err();
        assert!(e.to_string().contains("limp"), "{e}");
        assert_eq!(Ratio(14.0).to_string(), "14.0×");
        assert_eq!(Ratio(0.05).to_string(), "1/20.0 of");
    }
}
