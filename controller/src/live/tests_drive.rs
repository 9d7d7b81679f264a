//! Regression tests of the loop as a motion controller: enabling where the rig is, the approach
//! on a profile, e-stops a reset's sender has not seen, fault injection on the rig's clock, and
//! gains that cannot shake a real rig. Each names the finding it guards against.

use super::io::{LinkStatus, RigIo, SimRig};
use super::tests::{core, events, plan, ticks};
use super::*;
use crate::params::PlantParams;
use crate::plant::Truth;
use crate::rig::{RigKind, Strategy};
use crate::sensors::SensorFrame;
use crate::strategy::Gains;

fn displaced(kind: RigKind, offset_deg: [f64; 3]) -> (Box<dyn RigIo>, [f64; 3]) {
    let home = crate::rig::Kinematics::nominal(kind)
        .ik(crate::rig::Kinematics::nominal(kind).home())
        .unwrap();
    let at = [0, 1, 2].map(|k| home[k] + offset_deg[k].to_radians());
    let rig = SimRig::new_at(kind, PlantParams::for_rig(kind), 3, 1000.0, Some(at)).unwrap();
    (Box::new(rig), at)
}

fn link(t: &Truth) -> [f64; 3] {
    t.link
}

/// Regression: a console that had just started drove a displaced rig home within 50 ms (it held
/// "home" from the first tick), and faulted at once when the rig was more than 5° away.
#[test]
fn a_displaced_rig_is_not_moved_until_a_run_and_then_approaches_on_a_profile() {
    for (kind, off) in [
        (RigKind::Mapaman, [17.0, -20.0, 9.5]),
        (RigKind::Mapaman, [-6.0, 3.5, 19.0]),
        (RigKind::Rrr3, [-20.0, 14.0, 20.0]),
        (RigKind::Rrr3, [10.0, -8.0, 5.0]),
    ] {
        let (io, _) = displaced(kind, off);
        let (mut c, ep) = core(kind, io);
        ticks(&mut c, 1);
        let start = link(&c.io.truth().unwrap());
        ticks(&mut c, 1500);
        assert_eq!(
            c.state(),
            State::Idle,
            "{kind:?} {off:?}: {:?}",
            c.status().fault
        );
        let now = link(&c.io.truth().unwrap());
        for k in 0..3 {
            let moved = (now[k] - start[k]).abs().to_degrees();
            assert!(moved < 0.2, "{kind:?} {off:?}: joint {k} moved {moved}°");
        }
        assert_eq!(c.status().drive, DriveState::SwitchOnDisabled);
        // A run: enable where the rig is, then a planned move to the start.
        let spec = if kind == RigKind::Mapaman {
            "sine:axis=roll_deg,amplitude=2,freq_hz=0.5,cycles=1"
        } else {
            "sine:axis=x_mm,amplitude=5,freq_hz=0.5,cycles=1"
        };
        ep.send(Command::Start(Box::new(LiveRun::new(1, plan(kind, spec)))))
            .unwrap();
        let mut peak_rate: f64 = 0.0;
        let mut prev = now;
        let mut enabled_at = None;
        for tick in 0..8000 {
            ticks(&mut c, 1);
            let l = link(&c.io.truth().unwrap());
            if enabled_at.is_none() && c.status().drive == DriveState::OperationEnabled {
                enabled_at = Some(tick);
            }
            for k in 0..3 {
                peak_rate = peak_rate.max(((l[k] - prev[k]) / 1e-3).abs());
            }
            prev = l;
            if c.state() != State::Running {
                break;
            }
        }
        assert_eq!(
            c.state(),
            State::Idle,
            "{kind:?} {off:?}: {:?}",
            c.status().fault
        );
        let ended = events(&ep).into_iter().find_map(|e| match e {
            Event::RunEnded { outcome, .. } => Some(outcome),
            _ => None,
        });
        assert_eq!(ended, Some(RunOutcome::Completed), "{kind:?} {off:?}");
        // Three enable steps, and the approach never faster than its profile (plus the
        // loop's lag and the plant's backlash settling).
        assert!(enabled_at.is_some_and(|t| t <= 5), "{enabled_at:?}");
        assert!(
            peak_rate < 1.5 * motion::RAMP_SPEED,
            "{kind:?} {off:?}: {peak_rate} rad/s"
        );
    }
}

/// A rig with one period of command delay (transport and drive, as over UDP) that counts the
/// saturated voltages it was sent.
struct Counting {
    inner: SimRig,
    pending: ([f64; 3], Controlword),
    saturated: std::sync::Arc<std::sync::atomic::AtomicU64>,
    real: bool,
}

impl RigIo for Counting {
    fn kind(&self) -> RigKind {
        self.inner.kind()
    }
    fn poll(&mut self) -> Result<Option<SensorFrame>, Fault> {
        self.inner.poll()
    }
    fn command(&mut self, v: [f64; 3], word: Controlword) -> Result<(), Fault> {
        if v.iter().any(|x| x.abs() >= 11.4) {
            self.saturated
                .fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        }
        let (v0, w0) = std::mem::replace(&mut self.pending, (v, word));
        self.inner.command(v0, w0)
    }
    fn truth(&self) -> Option<Truth> {
        self.inner.truth()
    }
    fn describe(&self) -> String {
        "counting".into()
    }
    fn link(&self) -> LinkStatus {
        self.inner.link()
    }
    fn simulated(&self) -> bool {
        !self.real
    }
}

/// Regression: `single.kp=1000, kd=10, deriv_cutoff_hz=400` switched ±12 V at ~140 Hz over a
/// rig with one tick of delay for a whole run, "completed"; all-zero gains were accepted too.
#[test]
fn a_chattering_loop_faults_and_limp_gains_are_refused_on_a_real_rig() {
    let k = RigKind::Mapaman;
    let saturated = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let rig = Counting {
        inner: SimRig::new(k, PlantParams::for_rig(k), 1, 1000.0).unwrap(),
        pending: ([0.0; 3], Controlword(Controlword::DISABLE)),
        saturated: saturated.clone(),
        real: true,
    };
    let mut cfg = LiveConfig::for_rig(k);
    cfg.strategy = Strategy::Single;
    let (mut c, ep) = LoopCore::detached(cfg, Box::new(rig)).unwrap();
    let mut limp = Gains::default_for(k, Strategy::Single);
    limp.kp = 0.0;
    limp.kd = 0.0;
    ep.send(Command::SetGains(Strategy::Single, limp)).unwrap();
    ticks(&mut c, 1);
    assert!(events(&ep).contains(&Event::Rejected(Rejection::LimpGains)));
    // A bang-bang gain set: far too stiff, the derivative filter wide open.
    let mut hot = Gains::default_for(k, Strategy::Single);
    hot.kp = 1000.0;
    hot.kd = 10.0;
    hot.deriv_cutoff_hz = 400.0;
    ep.send(Command::SetGains(Strategy::Single, hot)).unwrap();
    ep.send(Command::Start(Box::new(LiveRun::new(
        1,
        plan(k, "sine:axis=roll_deg,amplitude=3,freq_hz=0.5,cycles=2"),
    ))))
    .unwrap();
    let mut n = 0;
    while c.state() != State::Fault && n < 5000 {
        ticks(&mut c, 1);
        n += 1;
    }
    let f = c.status().fault;
    assert!(
        matches!(
            f,
            Some(Fault::OutputChatter { .. } | Fault::OutputSaturated { .. })
        ),
        "{f:?} after {n} ticks, {} saturated",
        saturated.load(std::sync::atomic::Ordering::SeqCst)
    );
    assert!(f.unwrap().code().starts_with("output_"));
    assert!(n < 200 + 10, "tripped after {n} ticks");
}

/// Regression: the injector's clock advanced only while a fault was active, so `at_s=1` after
/// 5 s of a run never acted and `at_s=3` acted at once.
#[test]
fn an_injected_fault_acts_within_one_tick_of_its_at_s() {
    let k = RigKind::Mapaman;
    for (before, at_s) in [(5000usize, 1.0f64), (2300, 0.437), (700, 3.0)] {
        let (mut c, ep) = core(k, super::tests::sim(k));
        ep.send(Command::Start(Box::new(LiveRun::new(
            1,
            plan(k, "sine:axis=pitch_deg,amplitude=2,freq_hz=0.2,cycles=2"),
        ))))
        .unwrap();
        ticks(&mut c, before);
        assert_eq!(c.state(), State::Running);
        let spec =
            super::inject::InjectSpec::parse(&format!("nan:sensor=rocker,joint=3,at_s={at_s}"))
                .unwrap();
        ep.send(Command::Inject(spec)).unwrap();
        let t0 = c.status().rig_time_s;
        let mut n = 0;
        while c.state() == State::Running && n < 10_000 {
            ticks(&mut c, 1);
            n += 1;
        }
        let dt = c.status().rig_time_s - t0;
        assert!(
            (dt - at_s).abs() <= 1.5e-3,
            "handed over after {before} ticks: acted {dt} s later, not {at_s}"
        );
        assert!(matches!(c.status().fault, Some(Fault::NonFinite { .. })));
    }
}

/// Regression: an e-stop pressed just after a reset sent on another connection was cleared by
/// that reset: the reset now carries the e-stop count of the status its sender acted on.
#[test]
fn a_reset_clears_only_the_estops_its_sender_has_seen() {
    let k = RigKind::Rrr3;
    let (mut c, ep) = core(k, super::tests::sim(k));
    ticks(&mut c, 10);
    ep.estop();
    ticks(&mut c, 1);
    let seen = c.status().estop_seq;
    assert_eq!(seen, 1);
    // A second e-stop before the reset arrives: the reset that saw one clears nothing.
    ep.estop();
    ep.reset(Some(seen)).unwrap();
    ticks(&mut c, 2);
    assert_eq!(c.state(), State::Estop);
    // Without a count, and with a count ahead of the console's: refused.
    for r in [None, Some(9)] {
        events(&ep);
        ep.reset(r).unwrap();
        ticks(&mut c, 1);
        assert_eq!(c.state(), State::Estop, "{r:?}");
        let ev = events(&ep);
        assert!(
            ev.contains(&Event::Rejected(Rejection::EstopPending))
                || ev.contains(&Event::Rejected(Rejection::EstopSeqAhead)),
            "{r:?}: {ev:?}"
        );
    }
    ep.reset(Some(c.status().estop_seq)).unwrap();
    ticks(&mut c, 5);
    assert_eq!(c.state(), State::Idle);
    // A plain fault is reset without a count.
    ep.send(Command::Inject(
        super::inject::InjectSpec::parse("nan:sensor=motor,joint=1,duration_s=0.01").unwrap(),
    ))
    .unwrap();
    ticks(&mut c, 30);
    assert_eq!(c.state(), State::Fault);
    ep.reset(None).unwrap();
    ticks(&mut c, 5);
    assert_eq!(c.state(), State::Idle, "{:?}", c.status().fault);
}
