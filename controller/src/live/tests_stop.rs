//! What the loop publishes while it holds in e-stop or fault: the measured pose goes on, the
//! desired pose is the hold's target, the voltages are what the drives apply.

use super::tests::{core, plan, sim, ticks};
use super::*;
use crate::rig::RigKind;

fn telemetry(ep: &Endpoint) -> Vec<Telemetry> {
    let mut v = Vec::new();
    ep.drain_telemetry(&mut v);
    v
}

#[test]
fn an_estop_keeps_the_measured_pose_and_shows_the_hold_target_and_the_applied_volts() {
    for k in [RigKind::Mapaman, RigKind::Rrr3] {
        let (mut c, ep) = core(k, sim(k));
        let spec = if k == RigKind::Mapaman {
            "bicycle8:duration_s=20"
        } else {
            "circle:radius_mm=40,speed_mm_s=42"
        };
        ep.send(Command::Start(Box::new(LiveRun::new(1, plan(k, spec)))))
            .unwrap();
        ticks(&mut c, 5000);
        telemetry(&ep);
        ep.estop();
        ticks(&mut c, 300);
        assert_eq!(c.state(), State::Estop);
        let held = c.last_output().theta_cmd;
        let tail = telemetry(&ep);
        let stopped: Vec<_> = tail.iter().filter(|t| t.state == State::Estop).collect();
        assert!(
            stopped.len() > 200,
            "{k:?}: {} samples in e-stop",
            stopped.len()
        );
        for t in &stopped {
            // The measured pose: computed FK on MaPaMan-I, the tablet on the 3-RRR.
            let measured = if k == RigKind::Mapaman {
                t.x_fb
            } else {
                [t.tablet[0], t.tablet[1], 0.0]
            };
            assert!(
                measured[..2].iter().all(|v| v.is_finite()),
                "{k:?}: measured {measured:?}"
            );
            assert!(
                t.x_fb[..2].iter().all(|v| v.is_finite()),
                "{k:?}: x_fb {:?}",
                t.x_fb
            );
            // The desired traces: the hold's target, not the run's last setpoint or home.
            assert_eq!(t.theta_d, held, "{k:?}");
            assert!(
                t.x_d.iter().all(|v| v.is_finite()),
                "{k:?}: x_d {:?}",
                t.x_d
            );
            // The voltages: what the simulated drives apply under their own hold.
            assert!(t.u.iter().all(|v| v.is_finite()), "{k:?}: u {:?}", t.u);
        }
        // The target pose is the forward kinematics of the held joints: near the measured pose.
        let last = stopped.last().unwrap();
        let m = if k == RigKind::Mapaman {
            last.x_fb
        } else {
            [last.tablet[0], last.tablet[1], 0.0]
        };
        for i in 0..2 {
            assert!(
                (last.x_d[i] - m[i]).abs() < 0.02,
                "{k:?} axis {i}: target {} measured {}",
                last.x_d[i],
                m[i]
            );
        }
    }
}
