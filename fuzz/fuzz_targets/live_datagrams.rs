//! The live loop fed malformed sensor datagrams: a simulated rig whose stream of sensor
//! frames is interleaved with datagrams from the fuzzer, filtered as `UdpRig` filters them
//! (decoded, a sensors datagram of this rig, a newer sequence number). The loop runs a short
//! plan; whatever the datagrams carry (non-finite or absurd readings and times, jumps), every
//! `LoopCore::tick` returns without a panic, the loop stays in one of its states, and its
//! fault, if any, reads as a sentence. A fault is reset once, to exercise the reset path.
//!
//! Input: a first byte choosing the rig (bit 0) and the strategy (bits 1-2), then datagrams
//! of the sensors length (168 bytes, protocol v2) one after the other, one per tick. Besides
//! not panicking, the loop stays in its safety envelope: every voltage it commands is finite and
//! within the amplifier's limit (`controller/tests/loop_props.rs` also checks the `HOLD` flag).

#![no_main]

use controller::live::io::{RigIo, SimRig};
use controller::live::protocol::{decode, Packet, SeqTracker, SENSORS_LEN};
use controller::live::{Command, Fault, LiveConfig, LiveRun, LoopCore, State};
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
}

impl RigIo for Interleaved {
    fn kind(&self) -> RigKind {
        self.sim.kind()
    }
    fn poll(&mut self) -> Result<Option<SensorFrame>, Fault> {
        let real = self.sim.poll()?;
        if let Some(d) = self.datagrams.get(self.next) {
            self.next += 1;
            if let Ok(Packet::Sensors { header, frame }) = decode(d) {
                if header.rig == self.sim.kind() && self.rx.accept(header.boot, header.seq) {
                    return Ok(Some(frame));
                }
            }
        }
        Ok(real)
    }
    fn command(&mut self, volts: [f64; 3], hold: bool) -> Result<(), Fault> {
        self.sim.command(volts, hold)
    }
    fn truth(&self) -> Option<Truth> {
        self.sim.truth()
    }
    fn recover(&mut self) -> Result<(), Fault> {
        self.sim.recover()
    }
    fn describe(&self) -> String {
        "fuzz".into()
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
        assert!(u.iter().all(|v| v.is_finite() && v.abs() <= v_max + 1e-9), "{u:?}");
        assert!(matches!(
            state,
            State::Idle | State::Running | State::Paused | State::Fault | State::Estop
        ));
        if state == State::Fault {
            let sentence = core
                .status()
                .fault
                .map(|f| f.to_string())
                .unwrap_or_default();
            assert!(sentence.ends_with('.'), "{sentence}");
            if !reset {
                reset = true;
                let _ = endpoint.reset();
            }
        }
        endpoint.drain_telemetry(&mut telemetry);
        endpoint.drain_events(&mut events);
        telemetry.clear();
        events.clear();
    }
});
