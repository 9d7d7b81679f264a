//! The emulated rig through ethercrab over the in-process frame pair: CiA 402 drives enabled by
//! their controlwords move the simulated joints in CST and CSP, stop on a quick stop, and run
//! their fault reaction when their SubDevice drops out of OP.

use super::cia402::{self, cw, mode};
use super::description::RigDescription;
use super::esc::al;
use super::rig::{self, EmulatedRig, MOTOR_COUNTS};
use crate::live::drive::DriveState;
use crate::params::PlantParams;
use crate::rig::RigKind;
use ethercrab::error::Error;
use ethercrab::{MainDevice, MainDeviceConfig, PduStorage, Timeouts};
use std::cell::RefCell;
use std::time::Duration;

/// A drive's outputs: controlword, target torque (‰), target position (counts), mode.
fn outputs(word: u16, torque: i16, target: i32, m: u8) -> [u8; 9] {
    let mut o = [0u8; 9];
    o[..2].copy_from_slice(&word.to_le_bytes());
    o[2..4].copy_from_slice(&torque.to_le_bytes());
    o[4..8].copy_from_slice(&target.to_le_bytes());
    o[8] = m;
    o
}

/// A drive's inputs: state, motor position (counts), error code.
fn inputs(i: &[u8]) -> (Option<DriveState>, i32, u16) {
    let sw = u16::from_le_bytes([i[0], i[1]]);
    let pos = i32::from_le_bytes([i[2], i[3], i[4], i[5]]);
    let err = u16::from_le_bytes([i[12], i[13]]);
    (cia402::state_of(sw), pos, err)
}

#[test]
fn drives_enable_move_stop_and_fault_as_cia_402_drives_do() {
    static STORAGE: PduStorage<16, { PduStorage::element_size(1100) }> = PduStorage::new();
    let (tx, rx, pdu_loop) = STORAGE.try_split().unwrap();
    let timeouts = Timeouts {
        mailbox_response: Duration::from_millis(200),
        ..Default::default()
    };
    let md = MainDevice::new(pdu_loop, timeouts, MainDeviceConfig::default());
    let p = PlantParams::ideal(RigKind::Rrr3);
    let (rig, chain) =
        EmulatedRig::new(&RigDescription::emulated(RigKind::Rrr3), p, 1, 1000.0, None).unwrap();
    let (rig, chain) = (RefCell::new(rig), RefCell::new(chain));
    let work = async {
        let group = md
            .init_single_group::<8, 256>(ethercrab::std::ethercat_now)
            .await?;
        let rated: u32 = group.iter(&md).next().unwrap().sdo_read(0x6076, 0).await?;
        assert_eq!(rated, (rig::rated_torque(&p) * 1e3).round() as u32);
        let group = group.into_op(&md).await?;
        // One cycle: every drive gets `out`, the emulated rig runs one period; the inputs it
        // returns are those the exchange brought (of the period before).
        let cycle = |out: [[u8; 9]; 3]| {
            for (sd, o) in group.iter(&md).zip(out) {
                sd.outputs_raw_mut().copy_from_slice(&o);
            }
            let f = group.tx_rx(&md);
            async {
                f.await?;
                rig.borrow_mut().tick(&mut chain.borrow_mut()).unwrap();
                let got: Vec<_> = group
                    .iter(&md)
                    .take(3)
                    .map(|s| inputs(&s.inputs_raw()))
                    .collect();
                Ok::<_, Error>(got)
            }
        };
        let all = |w, t, m| [outputs(w, t, 0, m); 3];
        for w in [cw::SHUTDOWN, cw::SWITCH_ON, cw::ENABLE_OPERATION] {
            cycle(all(w, 0, mode::CST)).await?;
        }
        let got = cycle(all(cw::ENABLE_OPERATION, 0, mode::CST)).await?;
        assert!(
            got.iter()
                .all(|g| g.0 == Some(DriveState::OperationEnabled)),
            "{got:?}"
        );
        // CST: a positive torque on joint 1 turns it positive.
        let start = got[0].1;
        let mut out = all(cw::ENABLE_OPERATION, 0, mode::CST);
        out[0] = outputs(cw::ENABLE_OPERATION, 40, 0, mode::CST);
        let mut got = got;
        for _ in 0..50 {
            got = cycle(out).await?;
        }
        let moved = rig::radians(got[0].1 - start, MOTOR_COUNTS) / p.drive.n;
        assert!(moved > 0.005, "joint 1 moved {moved} rad");
        // CSP: a target 0.05 rad (at the link) from where joint 2 is; its own loop follows.
        let j2 = got[1].1;
        let target =
            j2 + (0.05 * p.drive.n * f64::from(MOTOR_COUNTS) / std::f64::consts::TAU) as i32;
        let mut out = all(cw::ENABLE_OPERATION, 0, mode::CST);
        out[1] = outputs(cw::ENABLE_OPERATION, 0, target, mode::CSP);
        for _ in 0..500 {
            got = cycle(out).await?;
        }
        let off = rig::radians(got[1].1 - target, MOTOR_COUNTS) / p.drive.n;
        assert!(off.abs() < 0.005, "joint 2 is {off} rad from its target");
        // A quick stop: quick-stop active, then switch-on disabled on its own within 0.3 s.
        // (The inputs a cycle brings are those of the period before it.)
        cycle(all(cw::QUICK_STOP, 0, mode::CST)).await?;
        let got = cycle(all(cw::QUICK_STOP, 0, mode::CST)).await?;
        assert!(
            got.iter().all(|g| g.0 == Some(DriveState::QuickStopActive)),
            "{got:?}"
        );
        let mut ticks = 0;
        while cycle(all(cw::QUICK_STOP, 0, mode::CST)).await?[0].0
            != Some(DriveState::SwitchOnDisabled)
        {
            ticks += 1;
            assert!(ticks < 300, "the quick stop never ended");
        }
        // Enabled again, drive 2's SubDevice drops out of OP: its fault reaction, then the
        // fault latched with the communication code; the others stay enabled.
        for w in [
            cw::SHUTDOWN,
            cw::SWITCH_ON,
            cw::ENABLE_OPERATION,
            cw::ENABLE_OPERATION,
        ] {
            cycle(all(w, 0, mode::CST)).await?;
        }
        chain.borrow_mut().escs[1].fall_to_safe_op(al::WATCHDOG);
        let mut got = cycle(all(cw::ENABLE_OPERATION, 0, mode::CST)).await?;
        for _ in 0..300 {
            got = cycle(all(cw::ENABLE_OPERATION, 0, mode::CST)).await?;
        }
        assert_eq!(rig.borrow().states()[1], DriveState::Fault);
        assert_eq!(rig.borrow().states()[0], DriveState::OperationEnabled);
        assert_eq!(got[0].0, Some(DriveState::OperationEnabled));
        // The SubDevice is no longer in OP: its inputs are the last it sent in OP, the
        // emulator's own state says why.
        assert_eq!(chain.borrow().escs[1].al_code(), al::WATCHDOG);
        Ok::<(), Error>(())
    };
    let serve = async { match super::loopback::serve(tx, rx, &chain).await {} };
    futures_lite::future::block_on(futures_lite::future::or(serve, work)).unwrap();
}
