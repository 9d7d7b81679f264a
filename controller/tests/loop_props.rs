//! Property tests of the live loop's safety envelope (seeded, bounded; the unbounded version is
//! the `live_datagrams` fuzz target): a simulated rig whose frames are tampered with at random
//! ticks — any reading or time set to any f64 bit pattern, NaN, ±inf — while a run goes on.
//! Whatever arrives: `tick` never panics, every commanded voltage is finite and within the
//! amplifier's limit, a non-finite reading never reaches the control law (the loop is in
//! `fault` by the end of that tick), and in `fault` or `estop` every command carries `HOLD`.

use controller::live::io::{LinkStatus, RigIo, SimRig};
use controller::live::{Command, Controlword, Fault, LiveConfig, LiveRun, LoopCore, State};
use controller::params::PlantParams;
use controller::plant::Truth;
use controller::rig::{Kinematics, RigKind};
use controller::sensors::SensorFrame;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use std::sync::{Arc, Mutex};

/// (tick, which field, value) tampering.
type Tamper = (usize, u8, f64);

#[derive(Default)]
struct Seen {
    /// The last command stopped the drive (quick stop or torque off).
    stopping: bool,
    /// Whether the frame delivered this tick had a non-finite reading.
    poisoned: bool,
    /// Whether a frame's time has been tampered with (frames may then be stale, hence ignored
    /// rather than faulted on: the envelope holds, but "poisoned means fault" need not).
    clock_touched: bool,
}

struct Tampered {
    sim: SimRig,
    tamper: Vec<Tamper>,
    n: usize,
    seen: Arc<Mutex<Seen>>,
}

fn set(f: &mut SensorFrame, which: u8, v: f64) {
    let j = usize::from(which / 8) % 3;
    match which % 8 {
        0 => f.t = v,
        1 => f.motor[j] = v,
        2 => {
            if let Some(r) = f.rocker.as_mut() {
                r[j] = v;
            }
        }
        3 => {
            if let Some(r) = f.strut.as_mut() {
                r[j] = v;
            }
        }
        4 => {
            if let Some(i) = f.imu.as_mut() {
                i.value[j] = v;
            }
        }
        5 => {
            if let Some(i) = f.imu.as_mut() {
                i.t = v;
            }
        }
        6 => {
            if let Some(t) = f.tablet.as_mut() {
                t.value[j.min(1)] = v;
            }
        }
        _ => {
            if let Some(t) = f.tablet.as_mut() {
                t.t = v;
            }
        }
    }
}

fn poisoned(f: &SensorFrame) -> bool {
    let bad = |v: &[f64]| v.iter().any(|x| !x.is_finite());
    bad(&[f.t])
        || bad(&f.motor)
        || f.rocker.is_some_and(|r| bad(&r))
        || f.strut.is_some_and(|r| bad(&r))
        || f.imu.is_some_and(|i| bad(&i.value) || !i.t.is_finite())
        || f.tablet.is_some_and(|t| bad(&t.value) || !t.t.is_finite())
}

impl RigIo for Tampered {
    fn kind(&self) -> RigKind {
        self.sim.kind()
    }
    fn poll(&mut self) -> Result<Option<SensorFrame>, Fault> {
        let Some(mut f) = self.sim.poll()? else {
            return Ok(None);
        };
        self.n += 1;
        let mut seen = self.seen.lock().unwrap();
        for &(at, which, v) in &self.tamper {
            if at == self.n {
                set(&mut f, which, v);
                seen.clock_touched |= which % 8 == 0;
            }
        }
        seen.poisoned = poisoned(&f);
        Ok(Some(f))
    }
    fn command(&mut self, volts: [f64; 3], word: Controlword) -> Result<(), Fault> {
        self.seen.lock().unwrap().stopping =
            word.has(Controlword::QUICK_STOP) || word.has(Controlword::DISABLE);
        self.sim.command(volts, word)
    }
    fn link(&self) -> LinkStatus {
        self.sim.link()
    }
    fn truth(&self) -> Option<Truth> {
        self.sim.truth()
    }
    fn recover(&mut self) -> Result<(), Fault> {
        self.sim.recover()
    }
    fn describe(&self) -> String {
        "tampered".into()
    }
}

fn value() -> impl Strategy<Value = f64> {
    prop_oneof![
        any::<u64>().prop_map(f64::from_bits),
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        -10.0f64..10.0,
        Just(1e300),
        Just(-0.0),
    ]
}

fn run(kind: RigKind, tamper: Vec<Tamper>) -> Result<(), TestCaseError> {
    let seen = Arc::new(Mutex::new(Seen::default()));
    let io = Tampered {
        sim: SimRig::new(kind, PlantParams::for_rig(kind), 1, 1000.0).unwrap(),
        tamper,
        n: 0,
        seen: seen.clone(),
    };
    let cfg = LiveConfig::for_rig(kind);
    let v_max = cfg.v_max;
    let (mut core, ep) = LoopCore::detached(cfg, Box::new(io)).unwrap();
    let spec: trajectories::Spec = "sine:amplitude=2,freq_hz=2,cycles=1".parse().unwrap();
    let plan = Kinematics::nominal(kind)
        .plan(&spec.build(&kind.frame()).unwrap())
        .unwrap();
    ep.send(Command::Start(Box::new(LiveRun::new(1, plan))))
        .unwrap();
    let mut resets = 0;
    let mut sink = (Vec::new(), Vec::new());
    for tick in 0..600 {
        prop_assert!(core.tick(0));
        let state = core.state();
        let u = core.last_output().u;
        prop_assert!(
            u.iter().all(|v| v.is_finite() && v.abs() <= v_max + 1e-9),
            "tick {tick}: {u:?}"
        );
        let s = seen.lock().unwrap();
        if s.poisoned && !s.clock_touched {
            prop_assert!(
                matches!(state, State::Fault | State::Estop),
                "tick {tick}: a non-finite reading and the loop is {state:?}"
            );
        }
        if matches!(state, State::Fault | State::Estop) {
            prop_assert!(
                s.stopping,
                "tick {tick}: {state:?} without a stop to the drive"
            );
            if resets < 3 && tick % 50 == 0 {
                resets += 1;
                let _ = ep.reset(ep.status().map(|s| s.estop_seq));
            }
        }
        drop(s);
        ep.drain_telemetry(&mut sink.0);
        ep.drain_events(&mut sink.1);
        sink.0.clear();
        sink.1.clear();
    }
    Ok(())
}

#[test]
fn the_loop_stays_in_its_envelope_whatever_the_rig_sends() {
    let mut runner = TestRunner::new_with_rng(
        Config {
            cases: 48,
            failure_persistence: None,
            ..Config::default()
        },
        TestRng::from_seed(RngAlgorithm::ChaCha, &[7; 32]),
    );
    let tamper = prop::collection::vec((1usize..600, any::<u8>(), value()), 0..12);
    runner
        .run(&(any::<bool>(), tamper), |(rrr3, tamper)| {
            run(
                if rrr3 {
                    RigKind::Rrr3
                } else {
                    RigKind::Mapaman
                },
                tamper,
            )
        })
        .unwrap();
}
