//! ethercrab, unmodified, against the emulated chain over the in-process frame pair: it scans
//! the chain, reads each SubDevice's identity, remaps a PDO over CoE, brings the chain to OP
//! and exchanges process data with CiA 402 drives; a SubDevice that drops out of OP shows in
//! the next cycle.

use super::cia402::{self, cw, obj, Axis};
use super::esc::{self, Esc};
use super::frame::Chain;
use super::od::{Access, Dictionary};
use super::sii::Identity;
use crate::live::drive::DriveState;
use ethercrab::error::{Error, MailboxError};
use ethercrab::{MainDevice, MainDeviceConfig, PduStorage, SubDeviceState, Timeouts};
use std::cell::RefCell;
use std::time::Duration;

const VENDOR: u32 = 0x0000_0C0E;

fn drive(joint: u32) -> Esc {
    let id = Identity {
        vendor: VENDOR,
        product: 0x0000_0402,
        revision: 1,
        serial: 100 + joint,
    };
    let od = cia402::dictionary(&id, &[(0x2110, 0, 32)]);
    Esc::new(id, &format!("labconsole drive j{joint}"), od)
}

fn imu() -> Esc {
    let id = Identity {
        vendor: VENDOR,
        product: 0x0000_1400,
        revision: 1,
        serial: 7,
    };
    let mut od = Dictionary::default();
    for k in 1..=3 {
        od.add(0x6000, k, 32, Access::Ro, true);
    }
    od.add_mapping(0x1A00, &[(0x6000, 1, 32), (0x6000, 2, 32), (0x6000, 3, 32)]);
    // No outputs: its SM2 is assigned no PDO.
    od.add(0x1C12, 0, 8, Access::Rw, false);
    Esc::new(id, "labconsole imu", od)
}

fn chain() -> Chain {
    Chain::new(vec![drive(1), drive(2), drive(3), imu()])
}

/// The drives' firmware for one cycle: outputs in, the state machine, inputs out.
fn firmware(chain: &mut Chain, axes: &mut [Axis; 3]) {
    for (k, a) in axes.iter_mut().enumerate() {
        let e = &mut chain.escs[k];
        if e.take_outputs() {
            a.command(e.od.get(obj::CONTROLWORD, 0) as u16);
        }
        e.od.set(obj::STATUSWORD, 0, u32::from(cia402::statusword(a.state)));
        e.od.set(0x2110, 0, 1000 * (k as u32 + 1));
        e.put_inputs();
        e.tick(0.001);
    }
    chain.escs[3].od.set(0x6000, 2, (-1234i32) as u32);
    chain.escs[3].put_inputs();
}

fn main_device(
    storage: &'static PduStorage<16, { PduStorage::element_size(1100) }>,
) -> (
    MainDevice<'static>,
    ethercrab::PduTx<'static>,
    ethercrab::PduRx<'static>,
) {
    let (tx, rx, pdu_loop) = storage.try_split().expect("one split per storage");
    let timeouts = Timeouts {
        wait_loop_delay: Duration::from_millis(0),
        mailbox_response: Duration::from_millis(200),
        ..Default::default()
    };
    (
        MainDevice::new(
            pdu_loop,
            timeouts,
            MainDeviceConfig {
                dc_static_sync_iterations: 100,
                ..MainDeviceConfig::default()
            },
        ),
        tx,
        rx,
    )
}

#[test]
fn ethercrab_brings_the_emulated_chain_to_op_and_exchanges_process_data() {
    static STORAGE: PduStorage<16, { PduStorage::element_size(1100) }> = PduStorage::new();
    let (md, tx, rx) = main_device(&STORAGE);
    let chain = RefCell::new(chain());
    let work = async {
        let group = md
            .init_single_group::<8, 256>(ethercrab::std::ethercat_now)
            .await?;
        assert_eq!(group.len(), 4);
        let names: Vec<String> = group.iter(&md).map(|s| s.name().to_string()).collect();
        assert_eq!(names[0], "labconsole drive j1");
        assert_eq!(names[3], "labconsole imu");
        for (k, sd) in group.iter(&md).enumerate().take(3) {
            let id = sd.identity();
            assert_eq!(
                (id.vendor_id, id.product_id, id.serial),
                (VENDOR, 0x402, 101 + k as u32)
            );
            let vendor: u32 = sd.sdo_read(obj::IDENTITY, 1).await?;
            assert_eq!(vendor, VENDOR);
            let mode: u8 = sd.sdo_read(obj::MODES, 0).await?;
            assert_eq!(mode, cia402::mode::CST);
        }
        // A read-only object written: the drive's abort code comes back.
        let d1 = group.iter(&md).next().unwrap();
        match d1.sdo_write(obj::STATUSWORD, 0, 0u16).await {
            Err(Error::Mailbox(MailboxError::Aborted { code, .. })) => {
                assert_eq!(u32::from(code), super::od::Abort::READ_ONLY.0);
            }
            other => panic!("{other:?}"),
        }
        // Joint 3's inputs remapped in PRE-OP: statusword and the link encoder only.
        let d3 = group.iter(&md).nth(2).unwrap();
        d3.sdo_write(0x1C13, 0, 0u8).await?;
        d3.sdo_write(0x1A00, 0, 0u8).await?;
        d3.sdo_write(0x1A00, 1, 0x6041_0010u32).await?;
        d3.sdo_write(0x1A00, 2, 0x2110_0020u32).await?;
        d3.sdo_write(0x1A00, 0, 2u8).await?;
        d3.sdo_write(0x1C13, 0, 1u8).await?;
        let group = group.into_op(&md).await?;
        {
            let sizes: Vec<(usize, usize)> = group
                .iter(&md)
                .map(|s| (s.inputs_raw().len(), s.outputs_raw().len()))
                .collect();
            assert_eq!(sizes, vec![(19, 9), (19, 9), (6, 9), (12, 0)]);
        }
        // Enable the drives through the controlword, as the console will.
        let mut axes = [Axis::default(); 3];
        for word in [
            cw::SHUTDOWN,
            cw::SWITCH_ON,
            cw::ENABLE_OPERATION,
            cw::ENABLE_OPERATION,
        ] {
            for sd in group.iter(&md).take(3) {
                sd.outputs_raw_mut()[..2].copy_from_slice(&word.to_le_bytes());
            }
            let r = group.tx_rx(&md).await?;
            assert_eq!(
                r.working_counter,
                3 * 3 + 1,
                "three drives in and out, the IMU in"
            );
            firmware(&mut chain.borrow_mut(), &mut axes);
        }
        group.tx_rx(&md).await?;
        for (k, sd) in group.iter(&md).take(3).enumerate() {
            let i = sd.inputs_raw();
            let sw = u16::from_le_bytes([i[0], i[1]]);
            assert_eq!(
                cia402::state_of(sw),
                Some(DriveState::OperationEnabled),
                "{k}"
            );
            let link_at = if k == 2 { 2 } else { 15 };
            let link = u32::from_le_bytes(i[link_at..link_at + 4].try_into().unwrap());
            assert_eq!(link, 1000 * (k as u32 + 1));
        }
        let pitch = group.iter(&md).nth(3).unwrap().inputs_raw()[4..8].to_vec();
        assert_eq!(i32::from_le_bytes(pitch.try_into().unwrap()), -1234);
        // Drive 2 drops out of OP: the next cycle's states say so.
        chain.borrow_mut().escs[1].fall_to_safe_op(esc::al::WATCHDOG);
        let r = group.tx_rx(&md).await?;
        assert_eq!(r.subdevice_states[0], SubDeviceState::Op);
        assert_ne!(r.subdevice_states[1], SubDeviceState::Op);
        // Drive 1's outputs stop for longer than its watchdog: it leaves OP on its own.
        chain.borrow_mut().escs[0].tick(esc::WATCHDOG_S + 0.01);
        let r = group.tx_rx(&md).await?;
        assert_ne!(r.subdevice_states[0], SubDeviceState::Op);
        assert_eq!(chain.borrow().escs[0].al_code(), esc::al::WATCHDOG);
        Ok::<(), Error>(())
    };
    let serve = async { match super::loopback::serve(tx, rx, &chain).await {} };
    futures_lite::future::block_on(futures_lite::future::or(serve, work)).unwrap();
}

/// Distributed clocks as ethercrab sets them up: every emulated ESC offers a 64-bit clock
/// with SYNC0; after the static drift compensation they keep one system time, in step with
/// the MainDevice's; SYNC0 runs on it at the period asked, and a DC cycle says when the next
/// cycle is due.
#[test]
fn ethercrab_starts_sync0_on_the_emulated_distributed_clocks() {
    use ethercrab::subdevice_group::DcConfiguration;
    use ethercrab::{DcSupport, DcSync};
    static STORAGE: PduStorage<16, { PduStorage::element_size(1100) }> = PduStorage::new();
    let (md, tx, rx) = main_device(&STORAGE);
    let chain = RefCell::new(chain());
    let period = Duration::from_millis(1);
    let work = async {
        let mut group = md
            .init_single_group::<8, 256>(ethercrab::std::ethercat_now)
            .await?;
        for mut sd in group.iter_mut(&md) {
            assert_eq!(sd.dc_support(), DcSupport::Bits64);
            sd.set_dc_sync(DcSync::Sync0);
        }
        let dc = DcConfiguration {
            start_delay: Duration::from_millis(10),
            sync0_period: period,
            sync0_shift: period / 2,
        };
        let group = group.into_pre_op_pdi(&md).await?;
        let group = group.configure_dc_sync(&md, dc).await?;
        let group = group.into_safe_op(&md).await?.into_op(&md).await?;
        let r = group.tx_rx_dc(&md).await?;
        let c = chain.borrow();
        let t = c.escs[0].system_time();
        for e in &c.escs {
            assert!(e.system_time().abs_diff(t) < 1_000, "one system time");
        }
        let theirs = ethercrab::std::ethercat_now();
        assert!(
            theirs.abs_diff(t) < 50_000_000,
            "ethercrab {theirs}, ESC {t}"
        );
        assert!(r.extra.dc_system_time.abs_diff(t) < 50_000_000);
        assert!(r.extra.next_cycle_wait <= period * 2, "{:?}", r.extra);
        let now = crate::live::os::now_ns();
        let (at, cycle) = c.next_sync0(now).expect("SYNC0 runs");
        assert_eq!(cycle, 1_000_000);
        assert!(at > now && at <= now + 11_000_000, "{at} after {now}");
        let (after, _) = c.next_sync0(at).unwrap();
        assert_eq!(after - at, 1_000_000, "one event a period");
        Ok::<(), Error>(())
    };
    let serve = async { match super::loopback::serve(tx, rx, &chain).await {} };
    futures_lite::future::block_on(futures_lite::future::or(serve, work)).unwrap();
}

/// Regression: a hostile MainDevice's DC registers (an offset and a SYNC0 start that wrap the
/// system time) gave a SYNC0 event in the past, and the emulator's loop ticked at CPU speed
/// without answering another frame. Whatever the registers hold, the next event is after
/// the time asked, or there is none.
#[test]
fn hostile_dc_registers_never_give_a_sync0_event_in_the_past() {
    let mut rng = 0x2701_u64;
    let mut next = || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        rng
    };
    let mut e = drive(1);
    let edge = [0, 1, u64::MAX, u64::MAX - 1, 1 << 63, (1 << 63) - 1];
    for round in 0..20_000u32 {
        let pick = |r: u64, k: u32| {
            if k.is_multiple_of(3) {
                edge[(r % 6) as usize]
            } else {
                r
            }
        };
        let (offset, start) = (pick(next(), round), pick(next(), round / 3));
        let cycle = match round % 4 {
            0 => 1,
            1 => 1_000_000,
            2 => u64::from(u32::MAX),
            _ => next() % 5_000_000,
        } as u32;
        e.write(0x0920, &offset.to_le_bytes());
        e.write(0x0990, &start.to_le_bytes());
        e.write(0x09A0, &cycle.to_le_bytes());
        e.write(0x0981, &[0x03]);
        let now = pick(next(), round / 7);
        if let Some((at, c)) = e.next_sync0(now) {
            assert!(at > now, "round {round}: event {at} not after {now}");
            assert_eq!(c, u64::from(cycle));
        }
    }
}

#[test]
fn a_refused_transition_has_a_code_and_must_be_acknowledged() {
    let mut e = drive(1);
    e.write(0x0120, &[esc::al::INIT | 0x10]);
    assert_eq!(e.al_state(), (esc::al::INIT, false));
    // No mailbox configured: PRE-OP is refused with its code, and the error must be
    // acknowledged before going up.
    e.write(0x0120, &[esc::al::PRE_OP]);
    assert_eq!(
        (e.al_state(), e.al_code()),
        ((esc::al::INIT, true), esc::al::INVALID_TRANSITION)
    );
    e.write(0x0120, &[esc::al::INIT | 0x10]);
    assert_eq!(e.al_state(), (esc::al::INIT, false));
}

/// A datagram frame of one `cmd` at configured address 0x1000 + `ado` with `data`.
fn frame(cmd: u8, adp: u16, ado: u16, data: &[u8]) -> Vec<u8> {
    let mut f = vec![0xFF; 6];
    f.extend([0x10; 6]);
    f.extend(super::frame::ETHERTYPE.to_be_bytes());
    let len = 10 + data.len() + 2;
    f.extend(((len as u16) | 0x1000).to_le_bytes());
    f.extend([cmd, 0]);
    f.extend(adp.to_le_bytes());
    f.extend(ado.to_le_bytes());
    f.extend((data.len() as u16).to_le_bytes());
    f.extend([0, 0]);
    f.extend(data);
    f.extend([0, 0]);
    f
}

/// Regression: a MainDevice that configured a sync manager past the ESC's memory (SM1 at
/// 0x1FF0, 0x200 long) panicked the emulator at its next mailbox or process-data access. Now
/// such a sync manager is disabled, and seeded hostile frames never panic the chain.
#[test]
fn hostile_frames_never_panic_the_chain() {
    use super::cmd;
    let mut chain = chain();
    let mut sm = [0u8; 8];
    sm[..2].copy_from_slice(&0x1FF0u16.to_le_bytes());
    sm[2..4].copy_from_slice(&0x0200u16.to_le_bytes());
    sm[6] = 1;
    for n in 0..4u16 {
        let mut f = frame(cmd::BWR, 0, 0x0800 + 8 * n, &sm);
        chain.process(&mut f).unwrap();
    }
    // Into PRE-OP and beyond, a mailbox write, process data, an inputs tick.
    for ctl in [esc::al::PRE_OP, esc::al::SAFE_OP, esc::al::OP] {
        chain
            .process(&mut frame(cmd::BWR, 0, 0x0120, &[ctl, 0]))
            .unwrap();
    }
    chain
        .process(&mut frame(cmd::BWR, 0, 0x1FF0, &[0xAB; 16]))
        .unwrap();
    chain
        .process(&mut frame(cmd::BRD, 0, 0x1FF0, &[0; 16]))
        .unwrap();
    for e in &mut chain.escs {
        e.take_outputs();
        e.put_inputs();
        e.tick(1.0);
    }
    // Random frames: every command, addresses anywhere, lengths cut or overlong.
    let mut s = 0x2545_F491_4F6C_DD1Du64;
    let mut next = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s
    };
    for _ in 0..20_000 {
        let n = (next() % 64) as usize;
        let data: Vec<u8> = (0..n).map(|_| next() as u8).collect();
        let mut f = frame((next() % 16) as u8, next() as u16, next() as u16, &data);
        let cut = (next() as usize) % (f.len() + 1);
        if next() % 4 == 0 {
            f.truncate(cut);
        } else if next() % 4 == 0 {
            f[14] = next() as u8;
            f[15] = next() as u8;
        }
        let _ = chain.process(&mut f);
        for e in &mut chain.escs {
            e.take_outputs();
            e.put_inputs();
        }
    }
}
