//! The drives' process data as the console maps it: the PDO mapping written at start, each
//! drive's outputs for the console's command, and a cycle's inputs decoded into a sensor frame
//! and the drives' states, with the cycle's faults.

use super::cia402::{self, cw, mode};
use super::description::{RigDescription, SUBDEVICES};
use super::rig::NO_READING;
use crate::live::drive::{Controlword, DriveState};
use crate::live::io::DriveMode;
use crate::live::safety::{Fault, FieldbusFault};
use crate::params::PlantParams;
use crate::rig::RigKind;
use crate::sensors::{missing_bit, SensorFrame, Timed};
use ethercrab::subdevice_group::{NoDc, Op};
use ethercrab::{DefaultLock, MainDevice, SubDeviceGroup, SubDeviceState};

/// The group's process image, bytes.
pub(super) const PDI: usize = 256;
/// What every SubDevice in OP adds to a cycle's working counter: 3 per drive (inputs read,
/// outputs written), 1 for the sensor (inputs).
pub(super) const WKC: u16 = 3 * 3 + 1;

pub(super) type Group<S, DC = NoDc> = SubDeviceGroup<SUBDEVICES, PDI, DefaultLock, S, DC>;

/// A command for the fieldbus thread.
#[derive(Debug, Clone, Copy)]
pub(super) struct Cmd {
    pub(super) volts: [f64; 3],
    pub(super) word: Controlword,
    /// The position target θ_cmd (rad at the link), under cyclic synchronous position.
    pub(super) target: Option<[f64; 3]>,
}

/// What one cycle brought back.
#[derive(Debug, Clone, Copy)]
pub(super) struct Reading {
    pub(super) frame: SensorFrame,
    pub(super) drives: [DriveState; 3],
    pub(super) fault: Option<Fault>,
    /// What the drives apply, as the nominal motor model's voltages.
    pub(super) applied: [f64; 3],
    /// The resets the fieldbus thread had acted on when it took this reading.
    pub(super) epoch: u32,
}

/// A drive's scale, read from its dictionary at start.
#[derive(Debug, Clone, Copy)]
pub(super) struct Scale {
    /// Motor encoder increments per motor revolution.
    pub(super) counts: f64,
    /// Motor revolutions per link revolution.
    pub(super) gear: f64,
    /// Rated torque, N·m.
    pub(super) rated: f64,
}

/// The drives' outputs as mapped: controlword, target torque, target position, mode.
pub(super) const RX_MAPPING: [u32; 4] = [0x6040_0010, 0x6071_0010, 0x607A_0020, 0x6060_0008];

/// The last cycle's inputs, decoded.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Decoded {
    pub(super) frame: SensorFrame,
    pub(super) drives: [DriveState; 3],
    pub(super) errors: [u16; 3],
    /// Motor positions, increments (for a hold at the actual position).
    pub(super) positions: [i32; 3],
    /// Motor speeds, rad/s at the motor.
    pub(super) speeds: [f64; 3],
    /// The drives' actual torques, N·m at the motor.
    pub(super) torques: [f64; 3],
}

impl Decoded {
    /// The voltages that give the drives' actual torques at their speeds (the nominal motor
    /// model, as the console's voltages become target torques).
    pub(super) fn applied(&self, p: &PlantParams) -> [f64; 3] {
        [0, 1, 2].map(|k| self.torques[k] * p.drive.r / p.drive.k_t + p.drive.k_t * self.speeds[k])
    }
}

/// A cycle's fault: a SubDevice out of OP, a wrong working counter, a drive's own fault (not
/// while the console resets it).
pub(super) fn check(
    desc: &RigDescription,
    states: &[SubDeviceState],
    wkc: u16,
    d: &Decoded,
    resetting: bool,
) -> Option<Fault> {
    for (k, s) in states.iter().enumerate() {
        if *s != SubDeviceState::Op {
            let state = match *s {
                SubDeviceState::Init => 1,
                SubDeviceState::PreOp => 2,
                SubDeviceState::Bootstrap => 3,
                SubDeviceState::SafeOp => 4,
                SubDeviceState::Op => 8,
                SubDeviceState::Other(x) => x,
                SubDeviceState::None => 0,
            };
            return Some(Fault::Fieldbus {
                subdevice: k as u8 + 1,
                what: FieldbusFault::NotOp { state },
            });
        }
    }
    if wkc != WKC {
        return Some(Fault::Fieldbus {
            subdevice: 0,
            what: FieldbusFault::WorkingCounter {
                expected: WKC,
                got: wkc,
            },
        });
    }
    for k in 0..3 {
        let faulted = matches!(
            d.drives[k],
            DriveState::Fault | DriveState::FaultReactionActive
        );
        if faulted && d.errors[k] != 0 && !resetting {
            return Some(Fault::Fieldbus {
                subdevice: desc.drive(k).device.position as u8,
                what: FieldbusFault::DriveError { code: d.errors[k] },
            });
        }
    }
    None
}

/// Drive `k`'s outputs for the console's command in `m` (cyclic synchronous torque or
/// position): its CiA 402 controlword for the state it is in (or `word`, a fault reset's), and
/// the target torque of the voltage or the target position of θ_cmd (while it enables, or
/// without a finite target in range, a hold where the joint was when the hold began, kept in
/// `held` while the drive stays enabled).
pub(super) fn outputs(
    (cmd, word): (Cmd, Option<u16>),
    (k, held): (usize, &mut Option<i32>),
    last: &Decoded,
    s: &Scale,
    (p, m): (&PlantParams, DriveMode),
) -> [u8; 9] {
    use DriveState as S;
    let w = cmd.word;
    let state = last.drives[k];
    let hold = w.has(Controlword::ENABLE) || w.has(Controlword::HOLD);
    let word = if let Some(word) = word {
        word
    } else if w.has(Controlword::FAULT_RESET) || w.has(Controlword::DISABLE) {
        cw::DISABLE_VOLTAGE
    } else if w.has(Controlword::QUICK_STOP) {
        cw::QUICK_STOP
    } else if w.has(Controlword::ENABLE) {
        match state {
            S::NotReady | S::SwitchOnDisabled => cw::SHUTDOWN,
            S::ReadyToSwitchOn => cw::SWITCH_ON,
            S::SwitchedOn | S::OperationEnabled => cw::ENABLE_OPERATION,
            S::QuickStopActive | S::FaultReactionActive | S::Fault => cw::DISABLE_VOLTAGE,
        }
    } else {
        cw::ENABLE_OPERATION
    };
    let target = cmd
        .target
        .map(|t| t[k] * s.gear * s.counts / std::f64::consts::TAU)
        .filter(|c| c.is_finite() && c.abs() < 2.0e9);
    // A hold is at the position where it began (`held`), not wherever the joint has crept to;
    // it begins once the drive is enabled. Until then (enabling, stopped, off) the target is
    // where the joint is, so that an enable starts there (commanded = actual).
    let mut hold_at = || {
        if state == S::OperationEnabled {
            *held.get_or_insert(last.positions[k])
        } else {
            *held = None;
            last.positions[k]
        }
    };
    let (m, torque, target) = if hold {
        (mode::CSP, 0i16, hold_at())
    } else if m == DriveMode::Csp {
        match target {
            Some(c) => {
                *held = None;
                (mode::CSP, 0i16, c.round() as i32)
            }
            None => (mode::CSP, 0i16, hold_at()),
        }
    } else {
        *held = None;
        let u = cmd.volts[k].clamp(-p.drive.v_max, p.drive.v_max);
        let u = if u.is_finite() { u } else { 0.0 };
        let tau = p.drive.k_t * (u - p.drive.k_t * last.speeds[k]) / p.drive.r;
        let per_mille = (tau / s.rated * 1000.0).round().clamp(-32767.0, 32767.0);
        (mode::CST, per_mille as i16, last.positions[k])
    };
    let mut o = [0u8; 9];
    o[..2].copy_from_slice(&word.to_le_bytes());
    o[2..4].copy_from_slice(&torque.to_le_bytes());
    o[4..8].copy_from_slice(&target.to_le_bytes());
    o[8] = m;
    o
}

fn i32_at(b: &[u8], at: usize) -> i32 {
    b.get(at..at + 4)
        .map_or(NO_READING, |x| i32::from_le_bytes([x[0], x[1], x[2], x[3]]))
}

fn u16_at(b: &[u8], at: usize) -> u16 {
    b.get(at..at + 2)
        .map_or(0, |x| u16::from_le_bytes([x[0], x[1]]))
}

/// The cycle's inputs as a sensor frame (time `t`, s since the chain came up) and the drives'
/// states, each SubDevice where `desc` has it.
pub(super) fn decode<DC>(
    desc: &RigDescription,
    group: &Group<Op, DC>,
    md: &MainDevice<'_>,
    scales: &[Scale; 3],
    (t, n): (f64, u64),
) -> Decoded {
    let tau = std::f64::consts::TAU;
    let mut d = Decoded {
        frame: SensorFrame {
            seq: n,
            t,
            ..SensorFrame::default()
        },
        ..Decoded::default()
    };
    let (mut rocker, mut strut) = ([f64::NAN; 3], [f64::NAN; 3]);
    for (at, sd) in group.iter(md).enumerate() {
        let i = sd.inputs_raw();
        let Some(k) = desc.joint_at(at) else {
            if at + 1 == usize::from(desc.sensor().position) {
                sense(desc.kind(), &i, t, &mut d.frame);
            }
            continue;
        };
        let s = scales[k];
        let layout = desc.layout(k);
        d.drives[k] = cia402::state_of(u16_at(&i, 0)).unwrap_or(DriveState::NotReady);
        let pos = i32_at(&i, 2);
        d.positions[k] = pos;
        d.speeds[k] = f64::from(i32_at(&i, 6)) * tau / s.counts;
        d.torques[k] = f64::from(u16_at(&i, 10) as i16) / 1000.0 * s.rated;
        d.errors[k] = u16_at(&i, 12);
        let status = layout.status.map_or(0, |at| u16_at(&i, at));
        let motor = f64::from(pos) * tau / s.counts / s.gear;
        if pos == NO_READING || status & 1 != 0 {
            d.frame.motor[k] = f64::NAN;
            d.frame.missing |= missing_bit(0, k);
        } else {
            d.frame.motor[k] = motor;
        }
        for (g, enc, out) in [(1, layout.link, &mut rocker), (2, layout.strut, &mut strut)] {
            let Some((at, per_rev)) = enc else { continue };
            let c = i32_at(&i, at);
            if c == NO_READING || status & (1 << g) != 0 {
                d.frame.missing |= missing_bit(g, k);
            } else {
                out[k] = f64::from(c) * tau / f64::from(per_rev);
            }
        }
    }
    if desc.kind() == RigKind::Mapaman {
        d.frame.rocker = Some(rocker);
        d.frame.strut = Some(strut);
    }
    d
}

/// The rig's sensor from its SubDevice's inputs: values (µrad or µm), sample counter, age.
fn sense(kind: RigKind, sensor: &[u8], t: f64, frame: &mut SensorFrame) {
    let value = |k: usize| f64::from(i32_at(sensor, 4 * k)) * 1e-6;
    let n = match kind {
        RigKind::Mapaman => 3,
        RigKind::Rrr3 => 2,
    };
    let seq = i32_at(sensor, 4 * n) as u32;
    let age = f64::from(i32_at(sensor, 4 * n + 4) as u32) * 1e-6;
    let (t, seq64) = (t - age, u64::from(seq));
    match kind {
        RigKind::Mapaman => {
            frame.imu = (seq != 0).then(|| Timed {
                t,
                seq: seq64,
                value: [value(0), value(1), value(2)],
            });
        }
        RigKind::Rrr3 => {
            frame.tablet = (seq != 0).then(|| Timed {
                t,
                seq: seq64,
                value: [value(0), value(1)],
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mode_and_target(o: [u8; 9]) -> (u8, i16, i32) {
        (
            o[8],
            i16::from_le_bytes([o[2], o[3]]),
            i32::from_le_bytes([o[4], o[5], o[6], o[7]]),
        )
    }

    /// Under CSP a drive gets θ_cmd as its target through the gear and the encoder; without a
    /// finite target, or while it enables, it holds where it is; under CST the voltage's torque.
    #[test]
    fn each_mode_sends_its_target_and_a_missing_one_holds() {
        let p = PlantParams::for_rig(RigKind::Rrr3);
        let s = Scale {
            counts: 65536.0,
            gear: 100.0,
            rated: 0.5,
        };
        let last = Decoded {
            drives: [DriveState::OperationEnabled; 3],
            positions: [1234, -5, 7],
            ..Decoded::default()
        };
        let cmd = |target| Cmd {
            volts: [2.0; 3],
            word: Controlword::VOLTS,
            target,
        };
        let rad = 0.01;
        let want = (rad * 100.0 * 65536.0 / std::f64::consts::TAU).round() as i32;
        let csp = (&p, DriveMode::Csp);
        let out =
            |c: Cmd, k: usize, last: &Decoded, m| outputs((c, None), (k, &mut None), last, &s, m);
        let o = out(cmd(Some([rad, 0.0, 0.0])), 0, &last, csp);
        assert_eq!(mode_and_target(o), (mode::CSP, 0, want));
        assert_eq!(u16::from_le_bytes([o[0], o[1]]), cw::ENABLE_OPERATION);
        for t in [
            None,
            Some([f64::NAN; 3]),
            Some([f64::INFINITY; 3]),
            Some([1e12; 3]),
        ] {
            let o = out(cmd(t), 0, &last, csp);
            assert_eq!(mode_and_target(o), (mode::CSP, 0, 1234), "{t:?}");
        }
        let enabling = Cmd {
            word: Controlword(Controlword::ENABLE),
            ..cmd(Some([rad; 3]))
        };
        let o = out(enabling, 1, &last, csp);
        assert_eq!(mode_and_target(o), (mode::CSP, 0, -5));
        // A hold stays where it began while the joint creeps; a target ends it.
        let mut held = None;
        let mut crept = last;
        for drift in [0, 40, 90] {
            crept.positions[1] = -5 + drift;
            let o = outputs((enabling, None), (1, &mut held), &crept, &s, csp);
            assert_eq!(mode_and_target(o), (mode::CSP, 0, -5), "crept {drift}");
        }
        outputs((cmd(Some([rad; 3])), None), (1, &mut held), &crept, &s, csp);
        assert_eq!(held, None);
        // Regression: a hold latched before a stop outlived it. A CSP drive quick-stopped and
        // switched off away from its last hold was enabled again onto that old position (a
        // jerk back). A drive without torque holds nothing: the next enable starts where the
        // joint is (commanded = actual).
        let off = Cmd {
            word: Controlword(Controlword::DISABLE),
            ..cmd(None)
        };
        let mut stopped = crept;
        stopped.positions[1] = 700;
        outputs((off, None), (1, &mut held), &crept, &s, csp);
        stopped.drives[1] = DriveState::SwitchOnDisabled;
        outputs((off, None), (1, &mut held), &stopped, &s, csp);
        let o = outputs((enabling, None), (1, &mut held), &stopped, &s, csp);
        assert_eq!(
            mode_and_target(o),
            (mode::CSP, 0, 700),
            "enabled where it is"
        );
        let o = out(cmd(Some([rad; 3])), 2, &last, (&p, DriveMode::Cst));
        let (m, torque, _) = mode_and_target(o);
        assert_eq!(m, mode::CST);
        assert!(torque > 0, "{torque}");
    }
}
