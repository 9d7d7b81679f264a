//! The control thread's state machine and safety, stepped tick by tick on the simulated rig.

use super::io::{LinkStatus, RigIo, SimRig};
use super::*;
use crate::params::PlantParams;
use crate::plant::Truth;
use crate::rig::{Kinematics, Plan, RigKind, Strategy};
use crate::sensors::SensorFrame;
use crate::strategy::Gains;
use crate::trial::Source;

pub(super) fn sim(kind: RigKind) -> Box<dyn RigIo> {
    Box::new(SimRig::new(kind, PlantParams::for_rig(kind), 1, 1000.0).unwrap())
}

pub(super) fn core(kind: RigKind, io: Box<dyn RigIo>) -> (LoopCore, Endpoint) {
    LoopCore::detached(LiveConfig::for_rig(kind), io).unwrap()
}

pub(super) fn plan(kind: RigKind, spec: &str) -> Plan {
    let s: trajectories::Spec = spec.parse().unwrap();
    Kinematics::nominal(kind)
        .plan(&s.build(&kind.frame()).unwrap())
        .unwrap()
}

fn start(ep: &Endpoint, kind: RigKind, spec: &str, id: u64) {
    ep.send(Command::Start(Box::new(LiveRun::new(id, plan(kind, spec)))))
        .unwrap();
}

pub(super) fn ticks(c: &mut LoopCore, n: usize) {
    for _ in 0..n {
        assert!(c.tick(0));
    }
}

pub(super) fn events(ep: &Endpoint) -> Vec<Event> {
    let mut v = Vec::new();
    ep.drain_events(&mut v);
    v
}

/// A rig that misbehaves on cue: NaN readings, or silence, after `after` frames.
struct Faulty {
    inner: SimRig,
    frames: u64,
    after: u64,
    nan: bool,
}

impl RigIo for Faulty {
    fn kind(&self) -> RigKind {
        self.inner.kind()
    }
    fn poll(&mut self) -> Result<Option<SensorFrame>, Fault> {
        let f = self.inner.poll()?;
        if f.is_some() {
            self.frames += 1;
        }
        if self.frames > self.after {
            if self.nan {
                return Ok(f.map(|mut f| {
                    f.motor[1] = f64::NAN;
                    f
                }));
            }
            return Ok(None);
        }
        Ok(f)
    }
    fn command(&mut self, v: [f64; 3], word: Controlword) -> Result<(), Fault> {
        self.inner.command(v, word)
    }
    fn link(&self) -> LinkStatus {
        self.inner.link()
    }
    fn truth(&self) -> Option<Truth> {
        self.inner.truth()
    }
    fn describe(&self) -> String {
        "faulty".into()
    }
}

fn faulty(kind: RigKind, after: u64, nan: bool) -> Box<dyn RigIo> {
    Box::new(Faulty {
        inner: SimRig::new(kind, PlantParams::for_rig(kind), 1, 1000.0).unwrap(),
        frames: 0,
        after,
        nan,
    })
}

#[test]
fn state_machine_transitions() {
    let k = RigKind::Mapaman;
    let (mut c, ep) = core(k, sim(k));
    ticks(&mut c, 100);
    assert_eq!(c.state(), State::Idle);
    // Reset, resume, stop and pause need other states.
    for cmd in [
        Command::Reset { estop_seq: Some(0) },
        Command::Resume,
        Command::Stop,
        Command::Pause,
    ] {
        ep.send(cmd).unwrap();
    }
    ticks(&mut c, 1);
    let ev = events(&ep);
    assert_eq!(
        ev,
        vec![
            Event::Rejected(Rejection::NotStopped),
            Event::Rejected(Rejection::NotPaused),
            Event::Rejected(Rejection::NotRunning),
            Event::Rejected(Rejection::NotRunning),
        ]
    );
    start(
        &ep,
        k,
        "sine:axis=roll_deg,amplitude=5,freq_hz=1,cycles=1",
        7,
    );
    ticks(&mut c, 1);
    assert_eq!(c.state(), State::Running);
    assert!(events(&ep).contains(&Event::RunStarted { id: 7 }));
    // A second start while running is refused (and its plan handed back, not freed here).
    start(
        &ep,
        k,
        "sine:axis=roll_deg,amplitude=5,freq_hz=1,cycles=1",
        8,
    );
    ticks(&mut c, 1);
    assert!(events(&ep).contains(&Event::RunRefused {
        id: 8,
        why: Rejection::NotIdle
    }));
    ticks(&mut c, 300);
    ep.send(Command::Pause).unwrap();
    ticks(&mut c, 1);
    assert_eq!(c.state(), State::Paused);
    let t_pause = c.status().t_s;
    // A pause decelerates along the path, then the run's clock stands still.
    ticks(&mut c, 400);
    let t_paused = c.status().t_s;
    assert!(t_paused > t_pause + 0.01, "{t_pause} -> {t_paused}");
    ticks(&mut c, 200);
    assert_eq!(
        c.status().t_s,
        t_paused,
        "a paused run's clock stands still"
    );
    ep.send(Command::Resume).unwrap();
    ticks(&mut c, 1);
    assert_eq!(c.state(), State::Running);
    // The run completes by itself and the rig goes idle, holding the end pose.
    ticks(&mut c, 1500);
    assert_eq!(c.state(), State::Idle);
    let ended = events(&ep).into_iter().find_map(|e| match e {
        Event::RunEnded {
            id,
            outcome,
            metrics,
            ..
        } => Some((id, outcome, metrics)),
        _ => None,
    });
    let (id, outcome, metrics) = ended.expect("the run ended");
    assert_eq!((id, outcome), (7, RunOutcome::Completed));
    let m = metrics.finish();
    let rms = m.get(Source::Truth, "roll_deg").unwrap().rms;
    assert!(
        rms > 0.0 && rms < 1.5f64.to_radians(),
        "{}",
        rms.to_degrees()
    );
    // Stop mid-run.
    start(
        &ep,
        k,
        "sine:axis=pitch_deg,amplitude=4,freq_hz=0.5,cycles=2",
        9,
    );
    ticks(&mut c, 800);
    events(&ep);
    // The setpoint's speed when the stop comes, measured here.
    let before = c.last_output().theta_d;
    ticks(&mut c, 1);
    let after = c.last_output().theta_d;
    let speed = (0..3)
        .map(|k| ((after[k] - before[k]) / 1e-3).abs())
        .fold(0.0, f64::max);
    assert!(
        speed > 0.1,
        "the stop comes while the setpoint moves: {speed} rad/s"
    );
    ep.send(Command::Stop).unwrap();
    // A stop decelerates along the path at its rate (regression: the speed was read as 0 and
    // every stop took 50 ms), then ends at rest.
    ticks(&mut c, 1);
    assert_eq!(c.state(), State::Running);
    let t0 = c.status().t_s;
    let n = (0..1000).position(|_| {
        ticks(&mut c, 1);
        c.state() == State::Idle
    });
    let want = (speed / motion::STOP_DECEL).max(motion::STOP_MIN_S) * 1e3;
    let n = n.expect("the stop ends") as f64;
    assert!(
        (0.85 * want - 3.0..=1.15 * want + 3.0).contains(&n),
        "{n} ticks to stop from {speed} rad/s, {want} expected"
    );
    let th = c.last_output().theta_d;
    ticks(&mut c, 1);
    assert_eq!(c.last_output().theta_d, th, "at rest where the stop ended");
    assert!(t0 > 0.0);
    assert!(events(&ep).iter().any(|e| matches!(
        e,
        Event::RunEnded {
            id: 9,
            outcome: RunOutcome::Stopped,
            ..
        }
    )));
}

#[test]
fn estop_latches_within_two_ticks_and_only_reset_clears_it() {
    let k = RigKind::Rrr3;
    let (mut c, ep) = core(k, sim(k));
    start(&ep, k, "circle:radius_mm=40,speed_mm_s=42", 1);
    ticks(&mut c, 2000);
    // Fill the command queue: the e-stop flag must not wait behind it.
    while ep.send(Command::SetStrategy(Strategy::Dual)).is_ok() {}
    ep.estop();
    ticks(&mut c, 2);
    assert_eq!(c.state(), State::Estop);
    assert_eq!(c.status().fault, Some(Fault::EStop));
    // Commands other than reset do not clear it; the hold keeps the motors where they were.
    let held = c.last_output().theta_cmd;
    ticks(&mut c, 500);
    assert_eq!(c.state(), State::Estop);
    assert_eq!(c.last_output().theta_cmd, held);
    // Drain the queued strategy commands, then reset.
    ticks(&mut c, 20);
    ep.reset(Some(c.status().estop_seq)).unwrap();
    ticks(&mut c, 1);
    assert_eq!(c.state(), State::Idle);
    assert!(events(&ep).iter().any(|e| matches!(
        e,
        Event::RunEnded {
            outcome: RunOutcome::Faulted,
            ..
        }
    )));
}

#[test]
fn following_error_and_joint_limit_trip_into_a_safe_hold() {
    let k = RigKind::Mapaman;
    let mut cfg = LiveConfig::for_rig(k);
    cfg.limits.following = 0.05f64.to_radians();
    cfg.strategy = Strategy::Single;
    let (mut c, ep) = LoopCore::detached(cfg, sim(k)).unwrap();
    // Idle with the drive disabled, nothing is commanded and nothing can lag behind.
    ticks(&mut c, 50);
    assert_eq!(c.state(), State::Idle);
    start(
        &ep,
        k,
        "sine:axis=roll_deg,amplitude=10,freq_hz=0.5,cycles=1",
        1,
    );
    ticks(&mut c, 1500);
    assert_eq!(c.state(), State::Fault);
    assert!(matches!(
        c.status().fault,
        Some(Fault::FollowingError { .. })
    ));
    let sentence = c.status().fault.unwrap().to_string();
    assert!(
        sentence.starts_with("Following error on joint"),
        "{sentence}"
    );

    let mut cfg = LiveConfig::for_rig(k);
    let home = cfg.limits.joint.map(|(lo, hi)| 0.5 * (lo + hi));
    cfg.limits.joint = home.map(|h| (h - 3f64.to_radians(), h + 3f64.to_radians()));
    let (mut c, ep) = LoopCore::detached(cfg, sim(k)).unwrap();
    start(
        &ep,
        k,
        "sine:axis=roll_deg,amplitude=10,freq_hz=0.5,cycles=1",
        1,
    );
    ticks(&mut c, 2000);
    assert_eq!(c.state(), State::Fault);
    assert!(
        matches!(c.status().fault, Some(Fault::JointLimit { .. })),
        "{:?}",
        c.status().fault
    );
    // Reset holds where the rig is, inside its range: the joint travels back and stays idle.
    ep.reset(Some(c.status().estop_seq)).unwrap();
    ticks(&mut c, 1);
    assert_eq!(c.state(), State::Idle);
    ticks(&mut c, 2000);
    assert_eq!(c.state(), State::Idle, "{:?}", c.status().fault);
}

#[test]
fn watchdog_trips_within_50_ms_of_silence() {
    let k = RigKind::Rrr3;
    let (mut c, _ep) = core(k, faulty(k, 100, false));
    let mut n = 0;
    while c.state() != State::Fault {
        assert!(c.tick(0));
        n += 1;
        assert!(n < 1000, "no watchdog");
    }
    // 100 frames, then silence: the watchdog fires 50 ticks (50 ms at 1 kHz) later.
    assert!((150..=153).contains(&n), "tripped after {n} ticks");
    assert!(c
        .status()
        .fault
        .unwrap()
        .to_string()
        .contains("No sensor data"));
}

#[test]
fn non_finite_reading_faults() {
    let k = RigKind::Mapaman;
    let (mut c, _ep) = core(k, faulty(k, 10, true));
    ticks(&mut c, 11);
    assert_eq!(c.state(), State::Fault);
    assert_eq!(
        c.status().fault,
        Some(Fault::NonFinite {
            sensor: SensorKind::Motor,
            index: 1
        })
    );
    // The safe hold commands finite voltages.
    ticks(&mut c, 10);
    assert!(c.last_output().u.iter().all(|v| v.is_finite()));
}

#[test]
fn strategy_switch_while_running_is_bumpless() {
    for (k, spec, order) in [
        (
            RigKind::Mapaman,
            "bicycle8:duration_s=20",
            &[
                Strategy::Dual,
                Strategy::DoubleDual,
                Strategy::Single,
                Strategy::DoubleDual,
            ][..],
        ),
        (
            RigKind::Rrr3,
            "circle:radius_mm=80,speed_mm_s=42",
            &[Strategy::Single, Strategy::Dual, Strategy::Single][..],
        ),
    ] {
        let (mut c, ep) = core(k, sim(k));
        start(&ep, k, spec, 1);
        ticks(&mut c, 3000);
        for &s in order {
            // The largest step of the command per tick over 100 ticks of the old law, at the
            // switch (5 ticks), and over 100 ticks of the new law.
            let mut prev = c.last_output().theta_cmd;
            let mut step = |c: &mut LoopCore, n: usize| {
                let mut worst: f64 = 0.0;
                for _ in 0..n {
                    ticks(c, 1);
                    let now = c.last_output().theta_cmd;
                    for j in 0..3 {
                        worst = worst.max((now[j] - prev[j]).abs());
                    }
                    prev = now;
                }
                worst
            };
            let before = step(&mut c, 100);
            ep.send(Command::SetStrategy(s)).unwrap();
            let at = step(&mut c, 5);
            let after = step(&mut c, 100);
            let normal = before.max(after);
            assert_eq!(c.status().strategy, s);
            // No step: the switch moves the command no more than either law does from tick to
            // tick by itself (motion, and the outer loops' response to 0.25° rocker counts),
            // plus 0.01° for the seeded integrators' linearisation.
            assert!(
                at <= normal + 0.01f64.to_radians(),
                "{k:?} -> {s:?}: step {:.5}° vs {:.5}° per tick",
                at.to_degrees(),
                normal.to_degrees()
            );
            ticks(&mut c, 1000);
            assert_eq!(c.state(), State::Running, "{:?}", c.status().fault);
        }
    }
}

#[test]
fn gains_take_effect_on_the_next_tick() {
    let k = RigKind::Mapaman;
    let (mut c, ep) = core(k, sim(k));
    start(&ep, k, "step:axis=heave_mm,amplitude=1,hold_s=5", 1);
    ticks(&mut c, 200);
    let before = c.last_output().u;
    let mut g = Gains::default_for(k, Strategy::Dual);
    g.kp *= 2.0;
    ep.send(Command::SetGains(Strategy::Dual, g)).unwrap();
    ticks(&mut c, 1);
    let after = c.last_output().u;
    // Holding against gravity, the inner loop's voltage doubles with K_p (the error is the same
    // for one tick).
    for j in 0..3 {
        assert!(
            (after[j] / before[j] - 2.0).abs() < 0.2,
            "{before:?} -> {after:?}"
        );
    }
    assert!(events(&ep).contains(&Event::Gains(Strategy::Dual, g)));
}

#[test]
fn a_change_of_one_strategys_gains_is_one_event() {
    let k = RigKind::Mapaman;
    let (mut c, ep) = core(k, sim(k));
    let mut set = crate::strategy::GainSet::defaults(k);
    set[Strategy::Dual].kp *= 1.5;
    ep.send(Command::SetAllGains(Box::new(set))).unwrap();
    ticks(&mut c, 1);
    let gains: Vec<Event> = events(&ep)
        .into_iter()
        .filter(|e| matches!(e, Event::Gains(..)))
        .collect();
    assert_eq!(gains, [Event::Gains(Strategy::Dual, set[Strategy::Dual])]);
    // The same set again changes nothing and says nothing.
    ep.send(Command::SetAllGains(Box::new(set))).unwrap();
    ticks(&mut c, 1);
    assert!(!events(&ep).iter().any(|e| matches!(e, Event::Gains(..))));
}

#[test]
fn a_plan_for_the_other_rig_is_refused() {
    let (mut c, ep) = core(RigKind::Rrr3, sim(RigKind::Rrr3));
    start(&ep, RigKind::Mapaman, "bicycle8:duration_s=10", 3);
    ticks(&mut c, 1);
    assert!(events(&ep).contains(&Event::RunRefused {
        id: 3,
        why: Rejection::WrongRig
    }));
    assert_eq!(c.state(), State::Idle);
}

/// Regression (found by the dashboard's tests): on the 3-RRR, e-stop and reset after a stopped
/// run must leave the rig idle, not in a fault that no reset clears.
#[test]
fn rrr3_reset_after_estop_after_a_stopped_run_stays_idle() {
    let k = RigKind::Rrr3;
    let (mut c, ep) = core(k, sim(k));
    start(&ep, k, "circle:radius_mm=40,speed_mm_s=42", 1);
    ticks(&mut c, 10_000);
    ep.send(Command::Stop).unwrap();
    ticks(&mut c, 2000);
    assert_eq!(c.state(), State::Idle, "{:?}", c.status().fault);
    ep.estop();
    ticks(&mut c, 100);
    assert_eq!(c.state(), State::Estop);
    ep.reset(Some(c.status().estop_seq)).unwrap();
    ticks(&mut c, 3000);
    assert_eq!(
        c.state(),
        State::Idle,
        "{:?}",
        c.status().fault.map(|f| f.to_string())
    );
}

/// Regression (found under CPU load): after an overrun the readings moved over several periods;
/// the rate check must divide by the time that passed, not by one period.
#[test]
fn overruns_do_not_look_like_rate_spikes() {
    let k = RigKind::Mapaman;
    let (mut c, ep) = core(k, sim(k));
    start(&ep, k, "bicycle8:duration_s=20", 1);
    ticks(&mut c, 6000);
    for _ in 0..50 {
        assert!(c.tick(15));
        ticks(&mut c, 20);
    }
    assert_eq!(
        c.state(),
        State::Running,
        "{:?}",
        c.status().fault.map(|f| f.to_string())
    );
    assert_eq!(c.status().loop_stats.missed, 750);
}

/// A strategy change is in the status published on the tick that makes it, not up to a
/// status period later: the dashboard takes its active strategy from the status, and a stale
/// one arriving after the `strategy` event turned its selector back.
#[test]
fn a_strategy_change_is_in_the_next_status_at_once() {
    let kind = RigKind::Mapaman;
    let (mut c, ep) = core(kind, sim(kind));
    ticks(&mut c, 41);
    let before = ep.status().unwrap().strategy;
    let other = *kind.strategies().iter().find(|s| **s != before).unwrap();
    ep.send(Command::SetStrategy(other)).unwrap();
    ticks(&mut c, 1);
    assert!(events(&ep).contains(&Event::Strategy(other)));
    assert_eq!(ep.status().unwrap().strategy, other);
}
