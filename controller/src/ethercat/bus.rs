//! The fieldbus thread: ethercrab's MainDevice brings the chain up (scan, identities, PDO
//! mapping over CoE, OP) and then cycles it at the loop's rate, taking the newest command from
//! the console's ring and handing back each cycle's reading.

use super::cia402::{cw, mode, obj, torque_on};
use super::description::{RigDescription, SUBDEVICES};
use super::pdo::{check, decode, outputs, Cmd, Decoded, Group, Reading, Scale, PDI, RX_MAPPING};
use super::timing::BusTiming;
use crate::live::drive::{Controlword, DriveState};
use crate::live::io::DriveMode;
use crate::live::os;
use crate::live::plant::Iface;
use crate::live::safety::{Fault, FieldbusFault};
use crate::params::PlantParams;
use crate::sensors::SensorFrame;
use ethercrab::subdevice_group::{DcConfiguration, HasDc, Op, PreOp};
use ethercrab::{DcSync, MainDevice, MainDeviceConfig, PduStorage, SubDeviceState, Timeouts};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// Why the chain could not be brought up.
#[derive(Debug, thiserror::Error)]
pub enum ConnectError {
    /// A second chain in one process (the frame storage is the process's).
    #[error("this process already drives an EtherCAT chain")]
    Twice,
    /// The raw socket.
    #[error("cannot open {iface} for EtherCAT: {source} (it needs CAP_NET_RAW: run as root or `setcap cap_net_raw+ep`)")]
    Open {
        /// The interface.
        iface: String,
        /// Why.
        source: std::io::Error,
    },
    /// ethercrab's scan, configuration or state change failed.
    #[error("the EtherCAT chain on {iface} did not come up: {source}")]
    Init {
        /// The interface.
        iface: String,
        /// ethercrab's error.
        source: ethercrab::error::Error,
    },
    /// The chain is not the rig's.
    #[error("the EtherCAT chain on {iface} is not this rig's: {why}")]
    Chain {
        /// The interface.
        iface: String,
        /// Which SubDevice differs and how.
        why: String,
    },
    /// The fieldbus thread did not report within the time allowed.
    #[error("the EtherCAT chain on {0} did not come up within 20 s")]
    Timeout(String),
    /// The fieldbus thread could not be started.
    #[error("cannot start the fieldbus thread: {0}")]
    Thread(std::io::Error),
}

const MAX_FRAMES: usize = 16;
const FRAME_DATA: usize = PduStorage::element_size(1100);
/// The frames ethercrab sends and receives: one chain per process.
pub(super) static STORAGE: PduStorage<MAX_FRAMES, FRAME_DATA> = PduStorage::new();

/// The fieldbus thread's side.
pub(super) struct Bus {
    pub(super) desc: RigDescription,
    pub(super) iface: Iface,
    pub(super) params: PlantParams,
    pub(super) mode: DriveMode,
    pub(super) period_ns: u64,
    pub(super) cmds: rtrb::Consumer<Cmd>,
    pub(super) readings: rtrb::Producer<Reading>,
    pub(super) stop: Arc<AtomicBool>,
    pub(super) recover: Arc<AtomicU32>,
    pub(super) timing: Arc<BusTiming>,
}

impl Bus {
    pub(super) fn run(
        mut self,
        ready: std::sync::mpsc::Sender<Result<Option<Duration>, ConnectError>>,
    ) {
        let name = self.iface.as_str().to_string();
        let Ok((tx, rx, pdu_loop)) = STORAGE.try_split() else {
            let _ = ready.send(Err(ConnectError::Twice));
            return;
        };
        let io = match ethercrab::std::tx_rx_task(&name, tx, rx) {
            Ok(io) => io,
            Err(source) => {
                let _ = ready.send(Err(ConnectError::Open {
                    iface: name,
                    source,
                }));
                return;
            }
        };
        // ethercrab's defaults (30 ms a PDU, 10 ms an EEPROM read) leave no room for a busy
        // machine: a longer wait costs nothing when the chain answers, and a chain that does
        // not is caught by the console's own 50 ms watchdog first.
        let timeouts = Timeouts {
            pdu: Duration::from_millis(100),
            eeprom: Duration::from_millis(100),
            state_transition: Duration::from_secs(5),
            mailbox_response: Duration::from_secs(1),
            ..Timeouts::default()
        };
        // The static drift compensation at start: ethercrab's default of 10 000 round trips
        // takes seconds on a loaded machine; a thousand align the clocks as well (the emulated
        // ones do not drift, and a real chain's are kept aligned every cycle after).
        let config = MainDeviceConfig {
            dc_static_sync_iterations: 1000,
            ..MainDeviceConfig::default()
        };
        let md = MainDevice::new(pdu_loop, timeouts, config);
        let work = self.work(&md, &ready);
        let io = async {
            // The socket's task ends only when the interface fails.
            let _ = io.await;
        };
        futures_lite::future::block_on(futures_lite::future::or(io, work));
        // Whatever ended it, the console hears no more from the chain: its watchdog trips.
        let _ = self.readings.push(Reading {
            frame: SensorFrame::default(),
            drives: [DriveState::NotReady; 3],
            fault: Some(Fault::Fieldbus {
                subdevice: 0,
                what: FieldbusFault::NoAnswer,
            }),
            applied: [0.0; 3],
            epoch: self.recover.load(Ordering::SeqCst),
        });
    }

    async fn work(
        &mut self,
        md: &MainDevice<'_>,
        ready: &std::sync::mpsc::Sender<Result<Option<Duration>, ConnectError>>,
    ) {
        let iface = self.iface.as_str().to_string();
        let init = |source| ConnectError::Init {
            iface: iface.clone(),
            source,
        };
        let group = match md
            .init_single_group::<SUBDEVICES, PDI>(ethercrab::std::ethercat_now)
            .await
        {
            Ok(g) => g,
            Err(e) => {
                let _ = ready.send(Err(init(e)));
                return;
            }
        };
        let found: Vec<(String, u32, u32, u32)> = group
            .iter(md)
            .map(|sd| {
                let id = sd.identity();
                (
                    sd.name().to_string(),
                    id.vendor_id,
                    id.product_id,
                    id.serial,
                )
            })
            .collect();
        if let Err(why) = self.desc.check(&found) {
            let _ = ready.send(Err(ConnectError::Chain {
                iface: iface.clone(),
                why,
            }));
            return;
        }
        let scales = match self.configure(&group, md).await {
            Ok(s) => s,
            Err(e) => {
                let _ = ready.send(Err(init(e)));
                return;
            }
        };
        let dc = group.iter(md).any(|sd| sd.dc_support().any());
        if !dc {
            let group = match group.into_op(md).await {
                Ok(g) => g,
                Err(e) => {
                    let _ = ready.send(Err(init(e)));
                    return;
                }
            };
            let _ = ready.send(Ok(None));
            return self.cycle(&group, md, scales).await;
        }
        match self.op_on_sync0(group, md).await {
            Ok(group) => {
                let _ = ready.send(Ok(Some(Duration::from_nanos(self.period_ns))));
                self.cycle(&group, md, scales).await;
            }
            Err(e) => {
                let _ = ready.send(Err(init(e)));
            }
        }
    }
}

impl Bus {
    /// With distributed clocks: every SubDevice that has them on SYNC0 at the loop's period,
    /// started 100 ms on; the cycles then run half a period after each SYNC0, so that the
    /// outputs are in place at the next (as a drive in cyclic synchronous mode wants them).
    /// The outputs cycle (zeros: controlword 0, disable voltage) until every SubDevice is in OP.
    async fn op_on_sync0(
        &self,
        mut group: Group<PreOp>,
        md: &MainDevice<'_>,
    ) -> Result<Group<Op, HasDc>, ethercrab::error::Error> {
        for mut sd in group.iter_mut(md) {
            if sd.dc_support().any() {
                sd.set_dc_sync(DcSync::Sync0);
            }
        }
        let period = Duration::from_nanos(self.period_ns);
        let group = group
            .into_pre_op_pdi(md)
            .await?
            .configure_dc_sync(
                md,
                DcConfiguration {
                    start_delay: Duration::from_millis(100),
                    sync0_period: period,
                    sync0_shift: period / 2,
                },
            )
            .await?;
        // OP is asked for while the process data cycles on SYNC0, as DC drives want it (many
        // refuse SAFE-OP → OP, or trip their watchdog, without cyclic outputs).
        let group = group.into_safe_op(md).await?.request_into_op(md).await?;
        let t0 = std::time::Instant::now();
        loop {
            let started = os::now_ns();
            let r = group.tx_rx_dc(md).await?;
            if r.all_op() {
                return Ok(group);
            }
            if t0.elapsed() > Duration::from_secs(5) {
                return Err(ethercrab::error::Error::Timeout(
                    ethercrab::error::TimeoutError::StateTransition,
                ));
            }
            let wait = r.extra.next_cycle_wait.min(period * 2);
            os::sleep_until(started + wait.as_nanos() as u64);
        }
    }

    /// Maps each drive's PDOs (as a lab configures a drive in PRE-OP) and reads its scale.
    async fn configure(
        &self,
        group: &Group<PreOp>,
        md: &MainDevice<'_>,
    ) -> Result<[Scale; 3], ethercrab::error::Error> {
        let mut scales = [Scale {
            counts: 1.0,
            gear: 1.0,
            rated: 1.0,
        }; 3];
        for (at, sd) in group.iter(md).enumerate() {
            let Some(k) = self.desc.joint_at(at) else {
                continue;
            };
            for (assign, pdo, map) in [
                (0x1C12u16, 0x1600u16, RX_MAPPING.to_vec()),
                (0x1C13, 0x1A00, self.desc.tx_mapping(k)),
            ] {
                sd.sdo_write(assign, 0, 0u8).await?;
                sd.sdo_write(pdo, 0, 0u8).await?;
                for (i, m) in map.iter().enumerate() {
                    sd.sdo_write(pdo, i as u8 + 1, *m).await?;
                }
                sd.sdo_write(pdo, 0, map.len() as u8).await?;
                sd.sdo_write(assign, 1, pdo).await?;
                sd.sdo_write(assign, 0, 1u8).await?;
            }
            let m = match self.mode {
                DriveMode::Csp => mode::CSP,
                DriveMode::Voltage | DriveMode::Cst => mode::CST,
            };
            sd.sdo_write(obj::MODES, 0, m).await?;
            let inc: u32 = sd.sdo_read(obj::ENCODER_RESOLUTION, 1).await?;
            let revs: u32 = sd.sdo_read(obj::ENCODER_RESOLUTION, 2).await?;
            let motor: u32 = sd.sdo_read(obj::GEAR_RATIO, 1).await?;
            let shaft: u32 = sd.sdo_read(obj::GEAR_RATIO, 2).await?;
            let rated: u32 = sd.sdo_read(obj::RATED_TORQUE, 0).await?;
            scales[k] = Scale {
                counts: f64::from(inc) / f64::from(revs.max(1)),
                gear: f64::from(motor) / f64::from(shaft.max(1)),
                rated: f64::from(rated.max(1)) * 1e-3,
            };
        }
        Ok(scales)
    }

    /// The cycles, until the console lets go of the rig.
    async fn cycle<DC>(&mut self, group: &Group<Op, DC>, md: &MainDevice<'_>, scales: [Scale; 3])
    where
        Group<Op, DC>: Exchange,
    {
        let t0 = os::now_ns();
        let mut next = t0 + self.period_ns;
        let mut cmd = Cmd {
            volts: [0.0; 3],
            word: Controlword(Controlword::DISABLE),
            target: None,
        };
        let mut last = Decoded::default();
        let (mut decoded, mut held) = (false, [None::<i32>; 3]);
        let mut n = 0u64;
        let mut stopping: Option<u64> = None;
        let mut epoch = 0u32;
        let mut reset_left = 0u8;
        let mut pending: Option<u64> = None;
        let mut started: Option<u64> = None;
        loop {
            os::sleep_until(next);
            let now = os::now_ns();
            if let Some(before) = started.replace(now) {
                self.timing.record(now - before);
            }
            // On its own clock, the next period; on SYNC0, as the exchange says (below).
            next += (now.saturating_sub(next) / self.period_ns + 1) * self.period_ns;
            // The newest command; a fault reset among those that came since counts, whichever
            // came last.
            let mut reset = false;
            while let Ok(c) = self.cmds.pop() {
                reset |= c.word.has(Controlword::FAULT_RESET);
                cmd = c;
            }
            // The console let go: the drives stop on their quick-stop ramp and switch their
            // torque off before the cycles end (a drive left with torque on would fault on its
            // watchdog); at most for `LET_GO_S`.
            if self.stop.load(Ordering::Relaxed) {
                let since = *stopping.get_or_insert(now);
                let off = last.drives.iter().all(|d| !torque_on(*d));
                if off || now - since > (LET_GO_S * 1e9) as u64 {
                    return;
                }
                cmd = Cmd {
                    volts: [0.0; 3],
                    word: Controlword(Controlword::QUICK_STOP),
                    target: None,
                };
            }
            let asked = self.recover.load(Ordering::SeqCst);
            if asked != epoch {
                epoch = asked;
                for sd in group.iter(md) {
                    // OP with the error acknowledged, for a SubDevice that fell out of it.
                    let _ = sd.register_write(0x0120u16, 0x0018u16).await;
                }
            }
            // A fault reset as CiA 402 wants it: bit 7 clear, then set for three cycles (a
            // rising edge whichever cycle the drive reads), then two cycles of grace for the
            // inputs, a cycle behind, to show it.
            // A drive still in its fault reaction cannot be reset yet: the reset waits for the
            // reaction to end (at most `LET_GO_S`), its fault not reported meanwhile.
            if reset {
                pending = Some(pending.unwrap_or(now));
            }
            if let Some(since) = pending {
                let reacting = last.drives.contains(&DriveState::FaultReactionActive);
                if !reacting && reset_left == 0 {
                    reset_left = 6;
                    pending = None;
                } else if now - since > (LET_GO_S * 1e9) as u64 {
                    pending = None;
                }
            }
            let word = match reset_left {
                6 => Some(cw::DISABLE_VOLTAGE),
                3..=5 => Some(cw::FAULT_RESET),
                _ => None,
            };
            let resetting = reset_left > 0 || pending.is_some();
            reset_left = reset_left.saturating_sub(1);
            // Nothing but zeros (controlword 0: disable voltage) before the first inputs came:
            // a hold needs the position it holds.
            for (at, sd) in group.iter(md).enumerate().filter(|_| decoded) {
                if let Some(k) = self.desc.joint_at(at) {
                    let model = (&self.params, self.mode);
                    let out = outputs((cmd, word), (k, &mut held[k]), &last, &scales[k], model);
                    sd.outputs_raw_mut()[..9].copy_from_slice(&out);
                }
            }
            n += 1;
            let t = (os::now_ns() - t0) as f64 * 1e-9;
            let reading = match group.exchange(md).await {
                Err(_) => Reading {
                    frame: last.frame,
                    drives: last.drives,
                    fault: Some(Fault::Fieldbus {
                        subdevice: 0,
                        what: FieldbusFault::NoAnswer,
                    }),
                    applied: last.applied(&self.params),
                    epoch,
                },
                Ok(r) => {
                    if let Some(wait) = r
                        .wait
                        .filter(|w| w.as_nanos() <= 2 * u128::from(self.period_ns))
                    {
                        next = now + wait.as_nanos() as u64;
                    }
                    last = decode(&self.desc, group, md, &scales, (t, n));
                    decoded = true;
                    Reading {
                        frame: last.frame,
                        drives: last.drives,
                        fault: check(&self.desc, &r.states[..r.n], r.wkc, &last, resetting),
                        applied: last.applied(&self.params),
                        epoch,
                    }
                }
            };
            let _ = self.readings.push(reading);
        }
    }
}

/// How long the cycles go on after the console let go, for the drives' own stop, s.
const LET_GO_S: f64 = 1.0;

/// One exchange's answer.
struct Exchanged {
    wkc: u16,
    states: [SubDeviceState; SUBDEVICES],
    n: usize,
    /// With distributed clocks: how long after the cycle's start the next should start.
    wait: Option<Duration>,
}

impl Exchanged {
    fn of(wkc: u16, found: &[SubDeviceState], wait: Option<Duration>) -> Exchanged {
        let mut states = [SubDeviceState::None; SUBDEVICES];
        let n = found.len().min(SUBDEVICES);
        states[..n].copy_from_slice(&found[..n]);
        Exchanged {
            wkc,
            states,
            n,
            wait,
        }
    }
}

/// One process-data exchange, on the fieldbus thread's own clock or on SYNC0.
trait Exchange {
    async fn exchange(&self, md: &MainDevice<'_>) -> Result<Exchanged, ethercrab::error::Error>;
}

impl Exchange for Group<Op> {
    async fn exchange(&self, md: &MainDevice<'_>) -> Result<Exchanged, ethercrab::error::Error> {
        let r = self.tx_rx(md).await?;
        Ok(Exchanged::of(r.working_counter, &r.subdevice_states, None))
    }
}

impl Exchange for Group<Op, HasDc> {
    async fn exchange(&self, md: &MainDevice<'_>) -> Result<Exchanged, ethercrab::error::Error> {
        let r = self.tx_rx_dc(md).await?;
        let wait = Some(r.extra.next_cycle_wait);
        Ok(Exchanged::of(r.working_counter, &r.subdevice_states, wait))
    }
}
