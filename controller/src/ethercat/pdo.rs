//! The drives' process data as the console maps it: the PDO mapping written at start, each
//! drive's outputs for the console's command, and a cycle's inputs decoded into a sensor frame
//! and the drives' states, with the cycle's faults.

use super::cia402::{self, cw, mode};
use super::rig::{vendor, LINK_COUNTS, NO_READING};
use crate::live::drive::{Controlword, DriveState};
use crate::live::safety::{Fault, FieldbusFault};
use crate::params::PlantParams;
use crate::rig::RigKind;
use crate::sensors::{missing_bit, SensorFrame, Timed};
use ethercrab::subdevice_group::Op;
use ethercrab::{DefaultLock, MainDevice, SubDeviceGroup, SubDeviceState};

/// SubDevices of a rig's chain: three drives and a sensor.
pub(super) const SUBDEVICES: usize = 4;
/// The group's process image, bytes.
pub(super) const PDI: usize = 256;
/// What every SubDevice in OP adds to a cycle's working counter: 3 per drive (inputs read,
/// outputs written), 1 for the sensor (inputs).
pub(super) const WKC: u16 = 3 * 3 + 1;

pub(super) type Group<S> = SubDeviceGroup<SUBDEVICES, PDI, DefaultLock, S>;

/// A command for the fieldbus thread.
#[derive(Debug, Clone, Copy)]
pub(super) struct Cmd {
    pub(super) volts: [f64; 3],
    pub(super) word: Controlword,
}

/// What one cycle brought back.
#[derive(Debug, Clone, Copy)]
pub(super) struct Reading {
    pub(super) frame: SensorFrame,
    pub(super) drives: [DriveState; 3],
    pub(super) fault: Option<Fault>,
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

/// Whether a drive in this state has its torque on.
pub(super) fn torque_on(s: DriveState) -> bool {
    matches!(
        s,
        DriveState::OperationEnabled
            | DriveState::QuickStopActive
            | DriveState::FaultReactionActive
    )
}

/// The drives' inputs as mapped: statusword, position, velocity, torque, error code, mode,
/// then (MaPaMan-I) the link and strut encoders, and the encoders' status.
pub(super) fn tx_mapping(kind: RigKind) -> Vec<u32> {
    let mut m = vec![
        0x6041_0010,
        0x6064_0020,
        0x606C_0020,
        0x6077_0010,
        0x603F_0010,
        0x6061_0008,
    ];
    if kind == RigKind::Mapaman {
        m.push(u32::from(vendor::LINK_POSITION) << 16 | 0x20);
        m.push(u32::from(vendor::STRUT_POSITION) << 16 | 0x20);
    }
    m.push(u32::from(vendor::ENCODER_STATUS) << 16 | 0x10);
    m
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
}

/// A cycle's fault: a SubDevice out of OP, a wrong working counter, a drive's own fault (not
/// while the console resets it).
pub(super) fn check(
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
                subdevice: k as u8 + 1,
                what: FieldbusFault::DriveError { code: d.errors[k] },
            });
        }
    }
    None
}

/// Drive `k`'s outputs for the console's command: its CiA 402 controlword for the state it
/// is in (or `word`, a fault reset's), and the target torque of the voltage (or, while it
/// enables, a hold where it is).
pub(super) fn outputs(
    cmd: Cmd,
    word: Option<u16>,
    k: usize,
    last: &Decoded,
    s: &Scale,
    p: &PlantParams,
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
    let (m, torque, target) = if hold {
        (mode::CSP, 0i16, last.positions[k])
    } else {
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
/// states.
pub(super) fn decode(
    kind: RigKind,
    group: &Group<Op>,
    md: &MainDevice<'_>,
    scales: &[Scale; 3],
    t: f64,
    n: u64,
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
    for (k, sd) in group.iter(md).take(3).enumerate() {
        let i = sd.inputs_raw();
        let s = scales[k];
        d.drives[k] = cia402::state_of(u16_at(&i, 0)).unwrap_or(DriveState::NotReady);
        let pos = i32_at(&i, 2);
        d.positions[k] = pos;
        d.speeds[k] = f64::from(i32_at(&i, 6)) * tau / s.counts;
        d.errors[k] = u16_at(&i, 12);
        let status_at = if kind == RigKind::Mapaman { 23 } else { 15 };
        let status = u16_at(&i, status_at);
        let motor = f64::from(pos) * tau / s.counts / s.gear;
        if pos == NO_READING || status & 1 != 0 {
            d.frame.motor[k] = f64::NAN;
            d.frame.missing |= missing_bit(0, k);
        } else {
            d.frame.motor[k] = motor;
        }
        if kind == RigKind::Mapaman {
            for (g, at, out) in [(1, 15, &mut rocker), (2, 19, &mut strut)] {
                let c = i32_at(&i, at);
                if c == NO_READING || status & (1 << g) != 0 {
                    d.frame.missing |= missing_bit(g, k);
                } else {
                    out[k] = f64::from(c) * tau / f64::from(LINK_COUNTS);
                }
            }
        }
    }
    let sensor = group
        .iter(md)
        .nth(3)
        .map(|sd| sd.inputs_raw().to_vec())
        .unwrap_or_default();
    let value = |k: usize| f64::from(i32_at(&sensor, 4 * k)) * 1e-6;
    match kind {
        RigKind::Mapaman => {
            d.frame.rocker = Some(rocker);
            d.frame.strut = Some(strut);
            let seq = i32_at(&sensor, 12) as u32;
            let age = f64::from(i32_at(&sensor, 16) as u32) * 1e-6;
            d.frame.imu = (seq != 0).then(|| Timed {
                t: t - age,
                seq: u64::from(seq),
                value: [value(0), value(1), value(2)],
            });
        }
        RigKind::Rrr3 => {
            let seq = i32_at(&sensor, 8) as u32;
            let age = f64::from(i32_at(&sensor, 12) as u32) * 1e-6;
            d.frame.tablet = (seq != 0).then(|| Timed {
                t: t - age,
                seq: u64::from(seq),
                value: [value(0), value(1)],
            });
        }
    }
    d
}
