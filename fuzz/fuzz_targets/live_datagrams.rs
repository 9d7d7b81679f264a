//! The live loop fed malformed sensor datagrams: a simulated rig whose stream of sensor
//! frames is interleaved with datagrams from the fuzzer, filtered as `UdpRig` filters them
//! (decoded, a sensors datagram of this rig, of the session's boot id, a newer sequence number)
//! except for the tag: fuzzed bytes never carry a valid one, so the HMAC check
//! (`Auth::verify`) is skipped and whatever `decode` accepts reaches the loop, as if the key
//! were known. An accepted datagram's frame replaces the simulation's for that tick, and what
//! it says of the drive (its state, its fault, the rig-holding flag) replaces the simulated
//! drive's in `RigIo::link` until the next poll; the first accepted datagram's boot id is the
//! session's, and another one is a restart (`rig_restarted`) until a reset opens a new session.
//! The loop runs a short plan; whatever the datagrams carry (non-finite or absurd readings and
//! times, jumps, any drive state or fault), every `LoopCore::tick` returns without a panic, the
//! loop stays in one of its states, and its fault, if any, reads as a sentence. A fault is
//! reset once, to exercise the reset path.
//!
//! Input: a first byte choosing the rig (bit 0) and the strategy (bits 1-2), then datagrams
//! of the sensors length (184 bytes, protocol v3: a 28-byte header, 140 bytes of payload, a
//! 16-byte tag) one after the other, one per tick. Besides not panicking, the loop stays in
//! its safety envelope: every voltage it commands is finite and within the amplifier's limit
//! (`controller/tests/loop_props.rs` also checks that in `fault` and `estop` every command's
//! control word stops the drive).

#![no_main]

use controller::live::io::{LinkStatus, RigIo, SimRig};
use controller::live::protocol::{decode, Packet, SeqTracker, FLAG_RIG_HOLDING, SENSORS_LEN};
use controller::live::{Command, Controlword, Fault, LiveConfig, LiveRun, LoopCore, State};
use controller::params::PlantParams;
use controller::plant::Truth;
use controller::rig::{Kinematics, RigKind};
use controller::sensors::SensorFrame;
use libfuzzer_sys::fuzz_target;

struct Interleaved {
    sim: SimRig,
    datagrams: Vec<Vec<u8>>,
    next: usize,
    rx: SeqTracker,
    /// The session's rig boot id: the first accepted datagram's (a stand-in for the welcome).
    boot: Option<u32>,
    /// A datagram of another boot id arrived: the rig "restarted" (until a reset).
    restarted: bool,
    /// What this tick's datagram said of the drive, if one was accepted.
    report: Option<LinkStatus>,
}

impl RigIo for Interleaved {
    fn kind(&self) -> RigKind {
        self.sim.kind()
    }
    fn poll(&mut self) -> Result<Option<SensorFrame>, Fault> {
        let real = self.sim.poll()?;
        self.report = None;
        if let Some(d) = self.datagrams.get(self.next) {
            self.next += 1;
            // As `UdpRig::sensors`, without `Auth::verify` (the tag is not checked).
            if let Ok(Packet::Sensors {
                header,
                frame,
                drive,
                fault,
            }) = decode(d)
            {
                if header.rig == self.sim.kind() {
                    let boot = *self.boot.get_or_insert(header.boot);
                    if header.boot != boot {
                        self.restarted = true;
                    } else if self.rx.accept(header.seq) {
                        self.report = Some(LinkStatus {
                            rig_holding: header.flags & FLAG_RIG_HOLDING != 0,
                            drive,
                            drive_fault: fault,
                            ..self.sim.link()
                        });
                        return Ok(Some(frame));
                    }
                }
            }
        }
        Ok(real)
    }
    fn command(&mut self, volts: [f64; 3], word: Controlword) -> Result<(), Fault> {
        self.sim.command(volts, word)
    }
    fn skipped(&mut self, n: u32) -> Result<(), Fault> {
        self.sim.skipped(n)
    }
    fn truth(&self) -> Option<Truth> {
        self.sim.truth()
    }
    fn applied(&self) -> Option<[f64; 3]> {
        self.sim.applied()
    }
    fn recover(&mut self) -> Result<(), Fault> {
        self.sim.recover()
    }
    fn describe(&self) -> String {
        "fuzz".into()
    }
    fn link(&self) -> LinkStatus {
        LinkStatus {
            restarted: self.restarted,
            ..self.report.unwrap_or_else(|| self.sim.link())
        }
    }
    fn resync(&mut self) {
        self.sim.resync();
        self.rx.resync();
        self.report = None;
        if std::mem::take(&mut self.restarted) {
            // A new session: the next datagram's boot id is its own.
            self.boot = None;
        }
    }
    fn simulated(&self) -> bool {
        self.sim.simulated()
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((&config, rest)) = data.split_first() else {
        return;
    };
    let kind = RigKind::ALL[usize::from(config & 1)];
    let strategies = kind.strategies();
    let strategy = strategies[usize::from((config >> 1) & 3) % strategies.len()];
    let datagrams: Vec<Vec<u8>> = rest.chunks(SENSORS_LEN).map(<[u8]>::to_vec).collect();
    let ticks = datagrams.len() + 200;
    let io = Interleaved {
        sim: SimRig::new(kind, PlantParams::for_rig(kind), 1, 1000.0).unwrap(),
        datagrams,
        next: 0,
        rx: SeqTracker::default(),
        boot: None,
        restarted: false,
        report: None,
    };
    let cfg = LiveConfig {
        strategy,
        ..LiveConfig::for_rig(kind)
    };
    let v_max = cfg.v_max;
    let (mut core, endpoint) = LoopCore::detached(cfg, Box::new(io)).unwrap();
    let spec: trajectories::Spec = "sine:amplitude=2,freq_hz=2,cycles=1".parse().unwrap();
    let plan = Kinematics::nominal(kind)
        .plan(&spec.build(&kind.frame()).unwrap())
        .unwrap();
    endpoint
        .send(Command::Start(Box::new(LiveRun::new(1, plan))))
        .unwrap();
    let mut reset = false;
    let (mut telemetry, mut events) = (Vec::new(), Vec::new());
    for _ in 0..ticks {
        assert!(core.tick(0));
        let state = core.state();
        let u = core.last_output().u;
        assert!(
            u.iter().all(|v| v.is_finite() && v.abs() <= v_max + 1e-9),
            "{u:?}"
        );
        assert!(matches!(
            state,
            State::Idle | State::Running | State::Paused | State::Fault | State::Estop
        ));
        if state == State::Fault {
            let status = core.status();
            let sentence = status.fault.map(|f| f.to_string()).unwrap_or_default();
            assert!(sentence.ends_with('.'), "{sentence}");
            if !reset {
                reset = true;
                // The reset names the e-stops of the status it acted on (none here).
                let _ = endpoint.reset(Some(status.estop_seq));
            }
        }
        endpoint.drain_telemetry(&mut telemetry);
        endpoint.drain_events(&mut events);
        telemetry.clear();
        events.clear();
    }
});
