//! The rig behind an emulated EtherCAT chain: one CiA 402 drive per joint and the rig's own
//! sensor (the MaPaMan-I's IMU, the 3-RRR's tablet) as SubDevices, in front of the simulated
//! plant. Each cycle the drives' firmware takes the outputs (controlword, mode, target torque
//! or position), acts as a drive does, steps the plant, and writes the inputs (statusword, the
//! motor encoder, the link-side encoders, the error code). What the drives do on their own:
//! [`crate::live::axis`]'s hold and quick-stop profile; a drive whose ESC leaves OP while it
//! has torque on runs its fault reaction and latches [`COMM_FAULT`].

use super::cia402::{self, mode, obj, torque_on, Axis};
pub use super::description::{
    vendor, DRIVE_PRODUCT, IMU_PRODUCT, LINK_COUNTS, TABLET_PRODUCT, VENDOR,
};
use super::description::{Device, RigDescription, SUBDEVICES};
use super::esc::{al, Esc};
use super::frame::Chain;
use super::od::{Access, Dictionary};
use super::sii::Identity;
use crate::live::axis::{AxisHold, StopProfile};
use crate::live::drive::DriveState;
use crate::params::PlantParams;
use crate::plant::{Plant, PlantError};
use crate::rig::RigKind;
use crate::sensors::SensorFrame;

/// Motor encoder increments per motor revolution (0x608F).
pub const MOTOR_COUNTS: u32 = 1 << 16;
/// A reading the encoder could not take.
pub const NO_READING: i32 = i32::MIN;
/// The error code (0x603F) of a drive that lost its process data (its ESC left OP).
pub const COMM_FAULT: u16 = 0x8130;

/// Radians to counts of `per_rev` a revolution (`NO_READING` for a non-finite angle).
pub fn counts(rad: f64, per_rev: u32) -> i32 {
    let c = (rad * f64::from(per_rev) / std::f64::consts::TAU).round();
    if c.is_finite() && c.abs() < 2.0e9 {
        c as i32
    } else {
        NO_READING
    }
}

/// Counts back to radians.
pub fn radians(c: i32, per_rev: u32) -> f64 {
    f64::from(c) * std::f64::consts::TAU / f64::from(per_rev)
}

/// The identity of a described device (its serial, or `serial` where the description leaves
/// it open).
fn identity(d: &Device, serial: u32) -> Identity {
    Identity {
        vendor: d.vendor,
        product: d.product,
        revision: 1,
        serial: d.serial.unwrap_or(serial),
    }
}

/// The chain `desc` describes: each joint's drive and the rig's sensor at their places.
pub fn chain(desc: &RigDescription, p: &PlantParams) -> Chain {
    let mut escs: Vec<Option<Esc>> = (0..SUBDEVICES).map(|_| None).collect();
    for k in 0..3 {
        let d = desc.drive(k);
        let id = identity(&d.device, k as u32 + 1);
        let extra: Vec<(u16, u8, u8)> = [d.link.map(|e| e.object), d.strut.map(|e| e.object)]
            .into_iter()
            .flatten()
            .map(|o| (o.index, o.subindex, 32))
            .chain(d.status.map(|o| (o.index, o.subindex, 16)))
            .collect();
        let mut od = cia402::dictionary(&id, &extra);
        od.set(obj::ENCODER_RESOLUTION, 1, MOTOR_COUNTS);
        od.set(obj::ENCODER_RESOLUTION, 2, 1);
        od.set(obj::GEAR_RATIO, 1, (p.drive.n * 1000.0).round() as u32);
        od.set(obj::GEAR_RATIO, 2, 1000);
        od.set(obj::RATED_TORQUE, 0, (rated_torque(p) * 1e3).round() as u32);
        let name = format!("labconsole drive j{}", k + 1);
        escs[usize::from(d.device.position) - 1] = Some(Esc::new(id, &name, od));
    }
    let (name, values) = match desc.kind() {
        RigKind::Mapaman => ("labconsole imu", 3),
        RigKind::Rrr3 => ("labconsole tablet", 2),
    };
    let sensor = desc.sensor();
    let id = identity(sensor, 1);
    let mut od = Dictionary::default();
    let mut map = Vec::new();
    for k in 1..=values + 2 {
        od.add(vendor::SENSOR, k, 32, Access::Ro, true);
        map.push((vendor::SENSOR, k, 32));
    }
    od.add_mapping(0x1A00, &map);
    // No outputs: its outputs' sync manager is assigned no PDO.
    od.add(0x1C12, 0, 8, Access::Rw, false);
    escs[usize::from(sensor.position) - 1] = Some(Esc::new(id, name, od));
    // A checked description has every place taken once.
    Chain::new(escs.into_iter().flatten().collect())
}

/// The drives' rated torque, N·m at the motor: the stall torque at the supply voltage, so that
/// 1000 ‰ at standstill is the full voltage.
pub fn rated_torque(p: &PlantParams) -> f64 {
    p.drive.k_t * p.drive.v_max / p.drive.r
}

/// One drive's firmware state.
#[derive(Debug, Clone, Copy, Default)]
struct Firmware {
    axis: Axis,
    hold: AxisHold,
    stop: Option<StopProfile>,
    error: u16,
    volts: f64,
}

/// The emulated rig: the drives' firmware and the plant behind the chain (which the raw
/// socket or the in-process frame pair passes frames through, and each tick is handed).
pub struct EmulatedRig {
    desc: RigDescription,
    plant: Plant,
    drives: [Firmware; 3],
    frame: SensorFrame,
    prev_motor: [f64; 3],
    dt: f64,
}

impl EmulatedRig {
    /// The rig `desc` describes with plant `p` (run seed `seed`) cycling at `rate_hz`, its
    /// joints at `start` (home when `None`), brakes applied, every drive switch-on disabled;
    /// and its chain.
    pub fn new(
        desc: &RigDescription,
        p: PlantParams,
        seed: u64,
        rate_hz: f64,
        start: Option<[f64; 3]>,
    ) -> Result<(EmulatedRig, Chain), PlantError> {
        let mut plant = Plant::new_at(desc.kind(), p, seed, rate_hz, start)?;
        plant.set_brake(true);
        let frame = plant.sense();
        let mut chain = chain(desc, &p);
        let rig = EmulatedRig {
            desc: *desc,
            prev_motor: frame.motor,
            frame,
            plant,
            drives: [Firmware::default(); 3],
            dt: 1.0 / rate_hz,
        };
        rig.write_inputs(&mut chain);
        Ok((rig, chain))
    }

    /// Chain index of joint `k`'s drive.
    fn at(&self, k: usize) -> usize {
        usize::from(self.desc.drive(k).device.position) - 1
    }

    /// The plant (its truth, for tests).
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// The drives' states.
    pub fn states(&self) -> [DriveState; 3] {
        self.drives.map(|d| d.axis.state)
    }

    /// One cycle of the drives and the plant behind `chain`.
    pub fn tick(&mut self, chain: &mut Chain) -> Result<(), PlantError> {
        let motor = self.frame.motor;
        let rate = [0, 1, 2].map(|k| {
            let r = (motor[k] - self.prev_motor[k]) / self.dt;
            if r.is_finite() {
                r
            } else {
                0.0
            }
        });
        self.prev_motor = motor;
        let p = *self.plant.params();
        let mut volts = [0.0; 3];
        for k in 0..3 {
            self.command(chain, k);
            volts[k] = self.act(chain, k, motor[k], rate[k], &p);
            self.drives[k].volts = volts[k];
        }
        let off = self.drives.iter().all(|d| !torque_on(d.axis.state));
        self.plant.set_brake(off);
        self.plant.step(volts)?;
        self.frame = self.plant.sense();
        self.write_inputs(chain);
        for e in &mut chain.escs {
            e.tick(self.dt);
        }
        Ok(())
    }

    /// Drive `k`'s outputs, if new; its fault reaction if its ESC has left OP.
    fn command(&mut self, chain: &mut Chain, k: usize) {
        let e = &mut chain.escs[self.at(k)];
        let d = &mut self.drives[k];
        if e.take_outputs() {
            let before = d.axis.state;
            d.axis.command(e.od.get(obj::CONTROLWORD, 0) as u16);
            if before == DriveState::Fault && d.axis.state != DriveState::Fault {
                d.error = 0;
            }
        } else if e.al_state().0 != al::OP && torque_on(d.axis.state) {
            d.axis.fault();
            d.error = COMM_FAULT;
        }
        if d.axis.state == DriveState::FaultReactionActive && d.error == 0 {
            d.error = COMM_FAULT;
        }
    }

    /// Drive `k`'s voltage this cycle.
    fn act(&mut self, chain: &Chain, k: usize, motor: f64, rate: f64, p: &PlantParams) -> f64 {
        let od = &chain.escs[self.at(k)].od;
        let m = od.get(obj::MODES, 0) as u8;
        let torque = f64::from(od.get(obj::TARGET_TORQUE, 0) as u16 as i16);
        let target = od.get(obj::TARGET_POSITION, 0) as i32;
        let d = &mut self.drives[k];
        match d.axis.state {
            DriveState::OperationEnabled => {
                d.stop = None;
                if m == mode::CSP {
                    let at = radians(target, MOTOR_COUNTS) / p.drive.n;
                    d.hold.track(at, motor, self.dt)
                } else if m == mode::CST {
                    d.hold.release(motor);
                    // The drive's current loop: the voltage that gives this torque at this
                    // speed (the motor model, inductance neglected over a period).
                    let tau = torque / 1000.0 * rated_torque(p);
                    let w_m = rate * p.drive.n;
                    tau * p.drive.r / p.drive.k_t + p.drive.k_t * w_m
                } else {
                    d.hold.volts(motor, self.dt)
                }
            }
            DriveState::QuickStopActive | DriveState::FaultReactionActive => {
                let limit = crate::rig::limits::JOINT_RATE;
                if !motor.is_finite() {
                    d.axis.stopped();
                    return 0.0;
                }
                let s = d
                    .stop
                    .get_or_insert_with(|| StopProfile::start(motor, rate, limit));
                match s.step(self.dt) {
                    Some(target) => d.hold.track(target, motor, self.dt),
                    None => {
                        d.axis.stopped();
                        d.stop = None;
                        d.hold = AxisHold::default();
                        0.0
                    }
                }
            }
            _ => {
                d.stop = None;
                d.hold = AxisHold::default();
                0.0
            }
        }
    }

    /// The inputs of every SubDevice from the latest readings.
    fn write_inputs(&self, chain: &mut Chain) {
        let f = self.frame;
        let p = *self.plant.params();
        let stall = rated_torque(&p);
        for k in 0..3 {
            let d = self.drives[k];
            let desc = *self.desc.drive(k);
            let e = &mut chain.escs[self.at(k)];
            let motor = counts(f.motor[k] * p.drive.n, MOTOR_COUNTS);
            let w = (f.motor[k] - self.prev_motor[k]) / self.dt * p.drive.n;
            let tau = p.drive.k_t * (d.volts - p.drive.k_t * w) / p.drive.r;
            let bit = |g: usize| f.missing & crate::sensors::missing_bit(g, k) != 0;
            let mut status = 0u32;
            let od = &mut e.od;
            od.set(
                obj::STATUSWORD,
                0,
                u32::from(cia402::statusword(d.axis.state)),
            );
            od.set(obj::POSITION_ACTUAL, 0, motor as u32);
            od.set(obj::VELOCITY_ACTUAL, 0, counts(w, MOTOR_COUNTS) as u32);
            let per_mille = (tau / stall * 1000.0).clamp(-32767.0, 32767.0);
            od.set(
                obj::TORQUE_ACTUAL,
                0,
                (per_mille.round() as i16) as u16 as u32,
            );
            od.set(obj::ERROR_CODE, 0, u32::from(d.error));
            od.set(obj::MODES_DISPLAY, 0, od.get(obj::MODES, 0));
            if motor == NO_READING || bit(0) {
                status |= 1;
            }
            for (g, enc, angles) in [(1, desc.link, f.rocker), (2, desc.strut, f.strut)] {
                let (Some(e), Some(a)) = (enc, angles) else {
                    continue;
                };
                let c = if bit(g) {
                    NO_READING
                } else {
                    counts(a[k], e.counts_per_rev)
                };
                od.set(e.object.index, e.object.subindex, c as u32);
                status |= u32::from(c == NO_READING) << g;
            }
            if let Some(o) = desc.status {
                od.set(o.index, o.subindex, status);
            }
            e.put_inputs();
        }
        let e = &mut chain.escs[usize::from(self.desc.sensor().position) - 1];
        let (values, seq, t): (Vec<i32>, u64, f64) = match self.desc.kind() {
            RigKind::Mapaman => f.imu.map_or((vec![0; 3], 0, f.t), |s| {
                (s.value.iter().map(|&v| micro(v)).collect(), s.seq, s.t)
            }),
            RigKind::Rrr3 => f.tablet.map_or((vec![0; 2], 0, f.t), |s| {
                (s.value.iter().map(|&v| micro(v)).collect(), s.seq, s.t)
            }),
        };
        for (k, v) in values.iter().enumerate() {
            e.od.set(vendor::SENSOR, k as u8 + 1, *v as u32);
        }
        let n = values.len() as u8;
        e.od.set(vendor::SENSOR, n + 1, seq as u32);
        let age = ((f.t - t) * 1e6).round().clamp(0.0, f64::from(u32::MAX));
        e.od.set(vendor::SENSOR, n + 2, age as u32);
        e.put_inputs();
    }
}

/// A value in millionths (µrad, µm), saturated.
fn micro(v: f64) -> i32 {
    let x = (v * 1e6).round();
    if x.is_finite() {
        x.clamp(f64::from(i32::MIN + 1), f64::from(i32::MAX)) as i32
    } else {
        NO_READING
    }
}
