//! Regression tests of the safety hardening: each names the defect it guards against.

use super::inject::InjectSpec;
use super::io::{LinkStatus, RigIo, SimRig};
use super::tests::{core, events, plan, sim, ticks};
use super::*;
use crate::params::PlantParams;
use crate::plant::Truth;
use crate::rig::{RigKind, Strategy};
use crate::sensors::SensorFrame;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

type Script = Box<dyn FnMut(u64, SensorFrame) -> Option<SensorFrame> + Send>;

/// What a scripted rig was told, for the assertions.
#[derive(Default)]
struct Log {
    /// (volts, whether the word left the drive to itself: not `VOLTS`) of every command.
    commands: Mutex<Vec<([f64; 3], bool)>>,
    /// What the rig says of its link, over the drive's own state: holding, unacknowledged.
    link: Mutex<(bool, u32)>,
    panic_on_poll: AtomicBool,
    polls: AtomicU64,
}

/// The simulated rig with a script between its sensors and the loop.
struct Scripted {
    inner: SimRig,
    frames: u64,
    script: Script,
    log: Arc<Log>,
}

impl RigIo for Scripted {
    fn kind(&self) -> RigKind {
        self.inner.kind()
    }
    fn poll(&mut self) -> Result<Option<SensorFrame>, Fault> {
        self.log.polls.fetch_add(1, Ordering::SeqCst);
        if self.log.panic_on_poll.load(Ordering::SeqCst) {
            panic!("a bug in a rig driver");
        }
        let Some(f) = self.inner.poll()? else {
            return Ok(None);
        };
        self.frames += 1;
        Ok((self.script)(self.frames, f))
    }
    fn command(&mut self, v: [f64; 3], word: Controlword) -> Result<(), Fault> {
        self.log
            .commands
            .lock()
            .unwrap()
            .push((v, word != Controlword::VOLTS));
        self.inner.command(v, word)
    }
    fn truth(&self) -> Option<Truth> {
        self.inner.truth()
    }
    fn describe(&self) -> String {
        "scripted".into()
    }
    fn link(&self) -> LinkStatus {
        let (rig_holding, unacked) = *self.log.link.lock().unwrap();
        LinkStatus {
            rig_holding: rig_holding || self.inner.link().rig_holding,
            unacked,
            ..self.inner.link()
        }
    }
    fn inject(&mut self, spec: InjectSpec) -> Result<(), InjectSpec> {
        self.inner.inject(spec)
    }
    fn applied(&self) -> Option<[f64; 3]> {
        self.inner.applied()
    }
    fn skipped(&mut self, n: u32) -> Result<(), Fault> {
        self.inner.skipped(n)
    }
}

fn scripted(kind: RigKind, script: Script) -> (Box<dyn RigIo>, Arc<Log>) {
    let log = Arc::new(Log::default());
    let rig = Scripted {
        inner: SimRig::new(kind, PlantParams::for_rig(kind), 1, 1000.0).unwrap(),
        frames: 0,
        script,
        log: log.clone(),
    };
    (Box::new(rig), log)
}

fn start(ep: &Endpoint, kind: RigKind, spec: &str) {
    ep.send(Command::Start(Box::new(LiveRun::new(1, plan(kind, spec)))))
        .unwrap();
}

/// Ticks until the state is `s`, at most `max`; how many it took.
fn ticks_until(c: &mut LoopCore, s: State, max: usize) -> usize {
    for n in 1..=max {
        assert!(c.tick(0));
        if c.state() == s {
            return n;
        }
    }
    panic!(
        "still {:?} after {max} ticks ({:?})",
        c.state(),
        c.status().fault.map(|f| f.to_string())
    );
}

fn fault(c: &LoopCore) -> Fault {
    c.status().fault.expect("a fault")
}

/// Regression: a non-finite sample time reached `Trajectory::at` and killed the thread.
#[test]
fn non_finite_times_fault_instead_of_crashing() {
    let k = RigKind::Mapaman;
    for bad in [f64::NAN, f64::INFINITY, -1.0, 1e300] {
        let (io, _) = scripted(
            k,
            Box::new(move |n, mut f| {
                if n == 3000 {
                    f.t = bad;
                }
                Some(f)
            }),
        );
        let (mut c, ep) = core(k, io);
        start(&ep, k, "bicycle8:duration_s=20");
        ticks_until(&mut c, State::Fault, 3100);
        assert!(
            matches!(fault(&c), Fault::RigClock { .. }),
            "{:?}",
            fault(&c)
        );
        // Still ticking, holding.
        ticks(&mut c, 100);
    }
    for which in 0..2 {
        let k = [RigKind::Mapaman, RigKind::Rrr3][which];
        let (io, _) = scripted(
            k,
            Box::new(move |n, mut f| {
                if n >= 2000 {
                    if let Some(i) = f.imu.as_mut() {
                        i.t = f64::NAN;
                    }
                    if let Some(t) = f.tablet.as_mut() {
                        t.t = f64::NAN;
                    }
                }
                Some(f)
            }),
        );
        let (mut c, ep) = core(k, io);
        let spec = [
            "bicycle8:duration_s=20",
            "circle:radius_mm=40,speed_mm_s=42",
        ][which];
        start(&ep, k, spec);
        let n = ticks_until(&mut c, State::Fault, 2100);
        assert!(n <= 2001, "{n}");
        assert!(matches!(fault(&c), Fault::Stale { .. }), "{:?}", fault(&c));
    }
}

/// Regression: a reset handled in the same tick as an e-stop request cleared the e-stop.
#[test]
fn an_estop_after_a_reset_is_never_lost() {
    let k = RigKind::Mapaman;
    let (mut c, ep) = core(k, sim(k));
    ticks(&mut c, 10);
    ep.estop();
    ticks(&mut c, 1);
    assert_eq!(c.state(), State::Estop);
    // The reset is issued, then someone presses e-stop again before the loop's next tick.
    ep.reset(Some(c.status().estop_seq)).unwrap();
    ep.estop();
    ticks(&mut c, 1);
    assert_eq!(c.state(), State::Estop);
    assert!(events(&ep).contains(&Event::Rejected(Rejection::EstopPending)));
    ticks(&mut c, 100);
    assert_eq!(c.state(), State::Estop);
    // An e-stop pressed before the reset is what the reset clears.
    ep.reset(Some(c.status().estop_seq)).unwrap();
    ticks(&mut c, 2);
    assert_eq!(c.state(), State::Idle);
    // Many e-stops racing many resets: the last word is an e-stop, so it stands.
    for _ in 0..20 {
        ep.reset(Some(c.status().estop_seq)).unwrap();
        ep.estop();
    }
    ticks(&mut c, 10);
    assert_eq!(c.state(), State::Estop);
}

/// Regression: a frozen motor encoder went unnoticed for over a second. Now it trips once the
/// joint has been commanded 1° with no change of the reading (30 ms on MaPaMan-I's sine,
/// longer where the 3-RRR circle barely moves a joint).
#[test]
fn a_stuck_motor_encoder_trips_within_a_degree_of_commanded_motion() {
    for k in [RigKind::Mapaman, RigKind::Rrr3] {
        for s in k.strategies() {
            let (mut c, ep) = core(k, sim(k));
            ep.send(Command::SetStrategy(*s)).unwrap();
            let spec = match k {
                RigKind::Mapaman => "sine:axis=roll_deg,amplitude=10,freq_hz=0.5,cycles=3",
                RigKind::Rrr3 => "circle:radius_mm=40,speed_mm_s=42",
            };
            start(&ep, k, spec);
            ticks(&mut c, 4000);
            assert_eq!(c.state(), State::Running, "{:?}", c.status().fault);
            ep.send(Command::Inject(
                InjectSpec::parse("stuck:sensor=motor,joint=2").unwrap(),
            ))
            .unwrap();
            let within = if k == RigKind::Mapaman { 60 } else { 2000 };
            let n = ticks_until(&mut c, State::Fault, within);
            let f = fault(&c);
            assert!(
                matches!(
                    f,
                    Fault::Frozen {
                        sensor: SensorKind::Motor,
                        joint: 1,
                        ..
                    }
                ),
                "{k:?} {s:?}: {f:?} after {n} ticks"
            );
        }
    }
}

/// A stuck rocker encoder on MaPaMan-I disagrees with its motor encoder.
#[test]
fn a_stuck_rocker_encoder_trips() {
    let k = RigKind::Mapaman;
    let (mut c, ep) = core(k, sim(k));
    start(
        &ep,
        k,
        "sine:axis=roll_deg,amplitude=10,freq_hz=0.5,cycles=3",
    );
    ticks(&mut c, 3000);
    ep.send(Command::Inject(
        InjectSpec::parse("stuck:sensor=rocker,joint=2").unwrap(),
    ))
    .unwrap();
    let n = ticks_until(&mut c, State::Fault, 100);
    assert!(
        matches!(
            fault(&c),
            Fault::Frozen {
                sensor: SensorKind::Rocker,
                joint: 1,
                ..
            } | Fault::Disagree {
                sensor: SensorKind::Rocker,
                index: 1,
                ..
            } | Fault::FollowingError { joint: 1, .. }
        ),
        "{:?} after {n}",
        fault(&c)
    );
}

/// Regression: frames whose rig time stands still looked fresh forever.
#[test]
fn a_frozen_rig_clock_trips_the_watchdog() {
    let k = RigKind::Rrr3;
    let (io, _) = scripted(
        k,
        Box::new(|n, mut f| {
            if n > 500 {
                f.t = 0.5;
            }
            Some(f)
        }),
    );
    let (mut c, _ep) = core(k, io);
    let n = ticks_until(&mut c, State::Fault, 600);
    assert!((550..=553).contains(&n), "{n}");
    assert!(matches!(fault(&c), Fault::Watchdog { .. }));
}

/// Regression: a reset while the link was dead restarted the watchdog with a stale frame and
/// drove the motors from it for ~50 ms.
#[test]
fn a_reset_with_a_dead_link_holds_and_trips_again() {
    let k = RigKind::Mapaman;
    let (io, log) = scripted(k, Box::new(|n, f| (n <= 200).then_some(f)));
    let (mut c, ep) = core(k, io);
    ticks_until(&mut c, State::Fault, 300);
    assert!(matches!(fault(&c), Fault::Watchdog { .. }));
    log.commands.lock().unwrap().clear();
    ep.reset(Some(c.status().estop_seq)).unwrap();
    let n = ticks_until(&mut c, State::Fault, 100);
    assert!((50..=53).contains(&n), "{n}");
    // Every command meanwhile: 0 V and the rig's own hold.
    for (u, hold) in log.commands.lock().unwrap().iter() {
        assert!(*hold);
        assert_eq!(*u, [0.0; 3]);
    }
}

/// Regression: a fault on the first frame held "home" (saturated volts), and `SimRig` ignored
/// the hold flag.
#[test]
fn a_fault_on_the_first_frame_holds_where_the_rig_is() {
    let k = RigKind::Mapaman;
    let (io, log) = scripted(
        k,
        Box::new(|_, mut f| {
            // The rig is 4° away from home on joint 1, and a strut encoder reads NaN.
            f.motor[0] += 4f64.to_radians();
            if let Some(r) = f.rocker.as_mut() {
                r[0] += 4f64.to_radians();
            }
            if let Some(s) = f.strut.as_mut() {
                s[2] = f64::NAN;
            }
            Some(f)
        }),
    );
    let (mut c, _ep) = core(k, io);
    ticks(&mut c, 1);
    assert_eq!(c.state(), State::Fault);
    ticks(&mut c, 50);
    for (u, hold) in log.commands.lock().unwrap().iter() {
        assert!(*hold);
        assert!(u.iter().all(|v| v.abs() < 1.0), "{u:?}");
    }
    // The simulated drive holds on its own: the plant does not move.
    let mut rig = SimRig::new(k, PlantParams::for_rig(k), 1, 1000.0).unwrap();
    let before = rig.truth().unwrap().motor;
    for _ in 0..500 {
        rig.poll().unwrap();
        rig.command([24.0, -24.0, 24.0], Controlword(Controlword::DISABLE))
            .unwrap();
    }
    let after = rig.truth().unwrap().motor;
    for j in 0..3 {
        assert!((after[j] - before[j]).abs() < 0.5f64.to_radians(), "{j}");
    }
}

/// Regression: a joint far beyond its range could not be recovered by a reset (an immediate
/// following-error trip).
#[test]
fn a_joint_far_beyond_its_range_ramps_back_after_a_reset() {
    let k = RigKind::Mapaman;
    let mut cfg = LiveConfig::for_rig(k);
    let home = cfg.limits.joint.map(|(lo, hi)| 0.5 * (lo + hi));
    cfg.limits.joint = home.map(|h| (h - 3f64.to_radians(), h + 3f64.to_radians()));
    // Trip on the joint limit only: a wide following-error limit lets the joint run far out.
    cfg.limits.following = 40f64.to_radians();
    let (mut c, ep) = LoopCore::detached(cfg, sim(k)).unwrap();
    start(
        &ep,
        k,
        "sine:axis=roll_deg,amplitude=20,freq_hz=0.25,cycles=1",
    );
    ticks_until(&mut c, State::Fault, 6000);
    assert!(
        matches!(fault(&c), Fault::JointLimit { .. }),
        "{:?}",
        fault(&c)
    );
    // Let it coast/hold, then reset: it returns on a ramp and stays idle.
    ticks(&mut c, 200);
    ep.reset(Some(c.status().estop_seq)).unwrap();
    ticks(&mut c, 1);
    assert_eq!(c.state(), State::Idle);
    ticks(&mut c, 6000);
    assert_eq!(c.state(), State::Idle, "{:?}", c.status().fault);
    // A start waits for the return: refused while it lasts, fine after.
    start(
        &ep,
        k,
        "sine:axis=roll_deg,amplitude=1,freq_hz=0.5,cycles=1",
    );
    ticks(&mut c, 2);
    assert_eq!(c.state(), State::Running);
}

/// Regression: a stall of the console up to 0.5 s was ridden out, and the run jumped ahead on
/// frames dozens of ticks old; missed periods as long as the drive's command timeout are now
/// communication lost, the drive has stopped on its own, and it stays stopped.
#[test]
fn a_stall_as_long_as_the_command_timeout_is_communication_lost() {
    for (k, stall) in [
        (RigKind::Rrr3, 60u64),
        (RigKind::Mapaman, 300),
        (RigKind::Mapaman, 51),
    ] {
        let (mut c, ep) = core(k, sim(k));
        ticks(&mut c, 10);
        // Idle with the drive disabled: a stall commands nothing, so nothing is lost.
        assert!(c.tick(stall));
        assert_eq!(c.state(), State::Idle);
        let spec = if k == RigKind::Mapaman {
            "sine:axis=roll_deg,amplitude=3,freq_hz=0.5,cycles=3"
        } else {
            "sine:axis=x_mm,amplitude=10,freq_hz=0.5,cycles=3"
        };
        start(&ep, k, spec);
        ticks(&mut c, 1500);
        assert_eq!(c.state(), State::Running);
        // Shorter stalls are ridden out.
        for _ in 0..10 {
            assert!(c.tick(3));
        }
        ticks(&mut c, 1);
        assert_eq!(c.state(), State::Running);
        assert!(c.tick(stall));
        assert_eq!(c.state(), State::Fault, "{k:?} {stall}");
        assert_eq!(fault(&c).code(), "communication_lost");
        // The drive timed out on its own and stays stopped, whatever the console sends, until
        // a reset and a new enable.
        ticks(&mut c, 400);
        let link = c.io.link();
        assert!(
            matches!(link.drive, DriveState::Fault | DriveState::SwitchOnDisabled),
            "{:?}",
            link.drive
        );
        // A reset clears the drive's latched fault too, and a new run enables it again.
        ep.reset(None).unwrap();
        ticks(&mut c, 20);
        assert_eq!(c.state(), State::Idle, "{k:?}: {:?}", c.status().fault);
        assert_eq!(c.io.link().drive, DriveState::SwitchOnDisabled);
        start(&ep, k, spec);
        ticks(&mut c, 50);
        assert_eq!(c.state(), State::Running, "{k:?}: {:?}", c.status().fault);
        assert_eq!(c.io.link().drive, DriveState::OperationEnabled);
    }
}

/// Regression: the console's "safe hold" PD was never applied (every rig ignored voltages under
/// HOLD) and held on the encoder that may have failed. Now a fault or e-stop is the drive's quick
/// stop on its own encoder, then torque off and the brake; a motor-encoder fault is torque off at
/// once. Gain changes still wait for a reset.
#[test]
fn a_fault_stops_the_drive_and_gains_wait_for_a_reset() {
    let k = RigKind::Mapaman;
    let (io, log) = scripted(k, Box::new(|_, f| Some(f)));
    let (mut c, ep) = core(k, io);
    start(
        &ep,
        k,
        "sine:axis=roll_deg,amplitude=3,freq_hz=0.5,cycles=3",
    );
    ticks(&mut c, 1200);
    assert!(c.enabled);
    ep.estop();
    ticks(&mut c, 1);
    assert_eq!(c.state(), State::Estop);
    assert_eq!(c.word, Controlword(Controlword::QUICK_STOP));
    assert_eq!(c.io.link().drive, DriveState::QuickStopActive);
    // The console computes nothing: the drive decelerates and then switches off.
    log.commands.lock().unwrap().clear();
    ticks(&mut c, 400);
    assert!(log
        .commands
        .lock()
        .unwrap()
        .iter()
        .all(|(u, own)| *own && *u == [0.0; 3]));
    assert_eq!(c.io.link().drive, DriveState::SwitchOnDisabled);
    assert!(c.io.applied().unwrap() == [0.0; 3]);
    events(&ep);
    let zero = crate::strategy::Gains::default_for(k, Strategy::Dual);
    ep.send(Command::SetGains(Strategy::Dual, zero)).unwrap();
    ep.send(Command::SetStrategy(Strategy::Single)).unwrap();
    ticks(&mut c, 1);
    let ev = events(&ep);
    assert_eq!(
        ev,
        vec![
            Event::Rejected(Rejection::Stopped),
            Event::Rejected(Rejection::Stopped)
        ]
    );
    assert_eq!(c.status().strategy, Strategy::Dual);
    // A motor-encoder fault: torque off and the brake at once, no quick stop on that encoder.
    let (io, _log) = scripted(k, Box::new(|_, f| Some(f)));
    let (mut c, ep) = core(k, io);
    start(
        &ep,
        k,
        "sine:axis=roll_deg,amplitude=3,freq_hz=0.5,cycles=3",
    );
    ticks(&mut c, 1200);
    ep.send(Command::Inject(
        InjectSpec::parse("nan:sensor=motor,joint=2").unwrap(),
    ))
    .unwrap();
    ticks_until(&mut c, State::Fault, 10);
    ticks(&mut c, 1);
    assert_eq!(c.word, Controlword(Controlword::DISABLE));
    assert_eq!(c.io.link().drive, DriveState::SwitchOnDisabled);
}

/// The rig says it holds while commanded, or acknowledges nothing: the console→rig link is lost.
#[test]
fn a_lost_command_link_is_seen() {
    let k = RigKind::Mapaman;
    let (io, log) = scripted(k, Box::new(|_, f| Some(f)));
    let (mut c, ep) = core(k, io);
    start(
        &ep,
        k,
        "sine:axis=roll_deg,amplitude=3,freq_hz=0.5,cycles=3",
    );
    ticks(&mut c, 100);
    assert_eq!(c.state(), State::Running);
    log.link.lock().unwrap().0 = true;
    let n = ticks_until(&mut c, State::Fault, 100);
    assert!((50..=53).contains(&n), "{n}");
    assert!(matches!(fault(&c), Fault::RigHolding { .. }));

    let (io, log) = scripted(k, Box::new(|_, f| Some(f)));
    let (mut c, _ep) = core(k, io);
    ticks(&mut c, 100);
    log.link.lock().unwrap().1 = 500;
    ticks(&mut c, 1);
    assert_eq!(fault(&c), Fault::LinkOut { unacked: 500 });
}

/// A panic inside a tick: the rig is told to hold, the loop is marked dead, everyone is told.
#[test]
fn a_panic_in_the_loop_holds_the_rig_and_says_so() {
    let k = RigKind::Mapaman;
    let (io, log) = scripted(k, Box::new(|_, f| Some(f)));
    let mut cfg = LiveConfig::for_rig(k);
    cfg.rt_priority = 0;
    let h = LiveHandle::spawn(cfg, io).unwrap();
    while log.polls.load(Ordering::SeqCst) < 20 {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    assert!(h.alive());
    log.panic_on_poll.store(true, Ordering::SeqCst);
    let t0 = std::time::Instant::now();
    while h.alive() {
        assert!(t0.elapsed().as_secs() < 5, "still alive");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let st = h.status().unwrap();
    assert!(!st.alive);
    assert_eq!(st.state, State::Fault);
    assert_eq!(st.fault, Some(Fault::LoopDown));
    let last = *log.commands.lock().unwrap().last().unwrap();
    assert_eq!(last, ([0.0; 3], true));
    let mut ev = Vec::new();
    h.drain_events(&mut ev);
    assert!(ev.contains(&Event::State {
        state: State::Fault,
        fault: Some(Fault::LoopDown)
    }));
}

/// Every sensor fault kind on every sensor trips a documented check, and a reset after the
/// fault is cleared restores normal operation.
#[test]
fn every_injected_sensor_fault_trips_and_resets_cleanly() {
    let cases: &[(RigKind, &str, usize)] = &[
        (RigKind::Mapaman, "nan:sensor=motor,joint=2", 2),
        (RigKind::Mapaman, "nan:sensor=rocker,joint=1", 2),
        (RigKind::Mapaman, "nan:sensor=strut,joint=3", 2),
        (RigKind::Mapaman, "nan:sensor=imu,joint=1", 2),
        (RigKind::Rrr3, "nan:sensor=tablet,joint=2", 20),
        (RigKind::Mapaman, "jump:sensor=motor,joint=1,size_deg=10", 2),
        (
            RigKind::Mapaman,
            "jump:sensor=rocker,joint=1,size_deg=4",
            30,
        ),
        (
            RigKind::Mapaman,
            "bias:sensor=rocker,joint=3,offset_deg=6",
            30,
        ),
        (
            RigKind::Mapaman,
            "bias:sensor=imu,joint=2,offset_deg=10",
            40,
        ),
        (RigKind::Rrr3, "bias:sensor=tablet,joint=1,offset_mm=30", 40),
        (
            RigKind::Mapaman,
            "noise:sensor=motor,joint=1,sigma_deg=20",
            5,
        ),
        (RigKind::Mapaman, "dropout:sensor=motor,joint=1", 55),
        (RigKind::Mapaman, "dropout:sensor=imu,joint=1", 300),
        (RigKind::Rrr3, "dropout:sensor=tablet,joint=1", 300),
        (RigKind::Mapaman, "stuck:sensor=motor,joint=2", 60),
        (RigKind::Mapaman, "stuck:sensor=rocker,joint=3", 100),
        (RigKind::Mapaman, "stuck:sensor=imu,joint=1", 1500),
        // (The circle is only starting to move at the injection: the frozen x shows later.)
        (RigKind::Rrr3, "stuck:sensor=tablet,joint=1", 4000),
        // (A stuck 3-RRR motor encoder: see the dedicated test; after its run-away the
        // reset's recovery is not yet clean, a known gap.)
    ];
    for &(k, spec, within) in cases {
        let (mut c, ep) = core(k, sim(k));
        let traj = match k {
            RigKind::Mapaman => "sine:axis=roll_deg,amplitude=10,freq_hz=0.5,cycles=4",
            RigKind::Rrr3 => "circle:radius_mm=40,speed_mm_s=42",
        };
        start(&ep, k, traj);
        ticks(&mut c, 3000);
        assert_eq!(c.state(), State::Running, "{spec}: {:?}", c.status().fault);
        ep.send(Command::Inject(InjectSpec::parse(spec).unwrap()))
            .unwrap();
        let n = ticks_until(&mut c, State::Fault, within);
        let f = fault(&c);
        let sentence = f.to_string();
        assert!(sentence.ends_with('.'), "{spec}: {sentence}");
        // Clear the fault, reset: idle again, and a new run runs.
        ep.send(Command::ClearInjected).unwrap();
        ticks(&mut c, 200);
        ep.reset(Some(c.status().estop_seq)).unwrap();
        ticks(&mut c, 3000);
        assert_eq!(
            c.state(),
            State::Idle,
            "{spec} ({f:?} after {n}): {:?}",
            c.status().fault
        );
        start(&ep, k, traj);
        ticks(&mut c, 3000);
        assert_eq!(c.state(), State::Running, "{spec}: {:?}", c.status().fault);
    }
}

/// Regression: on a plant whose link friction holds a crank against small commands (the
/// `paper` preset: 1.12 N·m of link friction against 0.78 N·m of gravity), the rocker stood
/// still while the desired joint moved 2.5°, and the frozen-encoder check tripped a healthy
/// rig ("has not changed for 4039 ms while the joint was commanded 2.5°"). A rocker encoder is
/// frozen when its motor moves and it does not; a joint held by friction is the following
/// error's business.
#[test]
fn stiction_is_not_a_frozen_encoder() {
    let k = RigKind::Mapaman;
    for strategy in [Strategy::Single, Strategy::Dual, Strategy::DoubleDual] {
        for spec in [
            "sine:axis=heave_mm,amplitude=20,freq_hz=0.25,cycles=2",
            "bicycle8:duration_s=20",
        ] {
            let p = crate::presets::preset("paper").unwrap().params(k);
            let io = Box::new(SimRig::new(k, p, 1, 1000.0).unwrap());
            let (mut c, ep) = core(k, io);
            ep.send(Command::SetStrategy(strategy)).unwrap();
            start(&ep, k, spec);
            ticks(&mut c, 100);
            assert_eq!(c.state(), State::Running);
            let mut n = 0;
            while c.state() == State::Running && n < 40_000 {
                assert!(c.tick(0));
                n += 1;
            }
            assert_eq!(
                c.state(),
                State::Idle,
                "{strategy:?} {spec}: {:?}",
                c.status().fault.map(|f| f.to_string())
            );
        }
    }
}

/// Regression: the IMU-vs-FK cross-check compared the IMU with the FK pose of the same tick; an
/// IMU behind a 0.19 s attitude filter (the `paper` preset's fitted lag) lags a 0.5 Hz, 10° roll
/// sine by about 6° and "disagreed" on a healthy rig. The FK pose now goes through the IMU's
/// own lag first; a stuck IMU still trips (`every_injected_sensor_fault_trips_and_resets_cleanly`).
#[test]
fn a_slow_imu_filter_is_not_a_disagreement() {
    let k = RigKind::Mapaman;
    let mut p = crate::presets::preset("paper").unwrap().params(k);
    p.set("imu_lag_s", 0.25).unwrap();
    let io = Box::new(SimRig::new(k, p, 1, 1000.0).unwrap());
    let mut cfg = LiveConfig::for_rig(k);
    cfg.limits.imu_lag_s = 0.25;
    let (mut c, ep) = LoopCore::detached(cfg, io).unwrap();
    start(
        &ep,
        k,
        "sine:axis=roll_deg,amplitude=10,freq_hz=0.5,cycles=3",
    );
    let (mut n, mut ran) = (0, 0);
    while c.state() != State::Idle || n < 100 {
        assert!(c.tick(0));
        n += 1;
        ran += usize::from(c.state() == State::Running);
        assert!(
            n < 20_000 && c.state() != State::Fault,
            "{:?}",
            c.status().fault
        );
    }
    assert!(ran >= 6000, "the run lasted {ran} ticks");
}
