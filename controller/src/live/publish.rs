//! What [`LoopCore`] hands out: each tick's telemetry sample and status snapshot, the heap
//! objects it is done with (back through rings, never freed on the thread), the outside views
//! of the loop, and its last act when the thread fails.

use super::core::LoopCore;
use super::drive::Controlword;
use super::messages::{Event, LiveRun, State, Status, Telemetry};
use super::safety::Fault;
use super::stats::{LoopSnapshot, TickTime};
use crate::sensors::SensorFrame;
use crate::strategy::{ControlOutput, GainSet};
use std::sync::atomic::Ordering;

/// Ticks between status snapshots (at 1 kHz: 50 Hz).
const STATUS_EVERY: u64 = 20;

impl LoopCore {
    // --- Publishing ------------------------------------------------------------------------

    pub(super) fn publish(
        &mut self,
        x_d: [f64; 3],
        theta_d: [f64; 3],
        frame: &SensorFrame,
        out: &ControlOutput,
    ) {
        let nan3 = [f64::NAN; 3];
        let truth = self.io.truth();
        // Unless the console drives the rig, the drive applies its own voltages (or none): show
        // what it applies where the rig says, nothing where it cannot. Under cyclic
        // synchronous position the drive's own loop always applies them.
        let console = self.io.drive_mode() != super::io::DriveMode::Csp;
        let u = if self.word == Controlword::VOLTS && console {
            out.u
        } else {
            self.io.applied().unwrap_or(nan3)
        };
        let running = self.run.is_some() && self.approach.is_none() && self.enabling.is_none();
        let sample = Telemetry {
            tick: self.tick,
            t_s: self.tick as f64 * self.dt,
            run_t_s: if running { self.run_t } else { f64::NAN },
            state: self.state,
            x_d,
            theta_d,
            theta_cmd: out.theta_cmd,
            motor: frame.motor,
            rocker: frame.rocker.unwrap_or(nan3),
            strut: frame.strut.unwrap_or(nan3),
            x_fb: out.x_fb.unwrap_or(nan3),
            imu: frame.imu.map_or(nan3, |i| i.value),
            tablet: frame.tablet.map_or([f64::NAN; 2], |t| t.value),
            truth: truth.map_or(nan3, |t| t.pose),
            u,
        };
        if self.rings.telemetry.push(sample).is_err() {
            self.telemetry_dropped += 1;
        }
        self.publish_status();
    }

    pub(super) fn publish_status(&mut self) {
        self.shared.heartbeat.store(self.tick, Ordering::Relaxed);
        if self.status_due || self.tick.is_multiple_of(STATUS_EVERY) {
            let st = self.status();
            // A full ring (nobody draining) drops this one; the next gets through.
            self.status_due = self.rings.status.push(st).is_err() && self.status_due;
        }
    }

    // --- Heap objects ----------------------------------------------------------------------

    /// Hands a heap object back to the non-real-time side instead of freeing it here.
    pub(super) fn discard(&mut self, run: Box<LiveRun>) {
        let Err(rtrb::PushError::Full(run)) = self.rings.trash.push(run) else {
            return;
        };
        for slot in &mut self.deferred_trash {
            if slot.is_none() {
                *slot = Some(run);
                return;
            }
        }
        // Every place is full: keep it alive for good rather than free it on this thread.
        std::mem::forget(run);
    }

    /// A gain set handed over by the command is freed off this thread too.
    pub(super) fn shelve(&mut self, set: Box<GainSet>) {
        if let Err(rtrb::PushError::Full(set)) = self.rings.spent.push(set) {
            std::mem::forget(set);
        }
    }

    pub(super) fn retry_trash(&mut self) {
        for k in 0..self.deferred_trash.len() {
            if let Some(run) = self.deferred_trash[k].take() {
                if let Err(rtrb::PushError::Full(run)) = self.rings.trash.push(run) {
                    self.deferred_trash[k] = Some(run);
                    return;
                }
            }
        }
    }

    // --- Outside views --------------------------------------------------------------------

    /// Counts one tick's timing and hands it to the statistics (off this thread).
    pub fn record_time(&mut self, period_ns: u64, exec_ns: u64) {
        self.counters.record(period_ns);
        let _ = self.rings.times.push(TickTime { period_ns, exec_ns });
    }

    /// A status snapshot now (loop percentiles are filled in by the [`super::Endpoint`]).
    pub fn status(&self) -> Status {
        let (t_s, progress) = match (&self.run, self.approach) {
            (Some(_), Some(ap)) => (ap.t - ap.duration, 0.0),
            (Some(_), None) if self.enabling.is_some() => (0.0, 0.0),
            (Some(run), None) => (
                self.run_t,
                (self.run_t / run.plan.traj.duration().max(1e-9)).clamp(0.0, 1.0),
            ),
            (None, _) => (0.0, 0.0),
        };
        Status {
            state: self.state,
            fault: self.fault,
            strategy: self.ctl.strategy(),
            run_id: self.run.as_ref().map(|r| r.id),
            t_s,
            progress,
            rig_time_s: self.tick as f64 * self.dt,
            loop_stats: LoopSnapshot {
                ticks: self.counters.ticks,
                overruns: self.counters.overruns,
                missed: self.counters.missed,
                ..LoopSnapshot::default()
            },
            rate_hz: self.cfg.rate_hz,
            telemetry_dropped: self.telemetry_dropped,
            events_dropped: self.events_dropped,
            rt: self.rt,
            alive: true,
            rejected: self.io.rejected(),
            drive: self.io.link().drive,
            drive_mode: self.io.drive_mode(),
            estop_seq: self.estops_seen,
            loop_delay_ticks: self.io.link().unacked,
        }
    }

    /// The state now.
    pub fn state(&self) -> State {
        self.state
    }

    /// The last control output.
    pub fn last_output(&self) -> ControlOutput {
        self.last_out
    }

    /// The control thread failed: command the drive's quick stop (guarded: the rig itself may
    /// be what failed; without further commands its timeout stops it anyway), tell everyone,
    /// mark the loop dead.
    pub(super) fn die(&mut self) {
        let io = &mut self.io;
        let _ = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            let _ = io.command([0.0; 3], Controlword(Controlword::QUICK_STOP));
        }));
        self.shared.alive.store(false, Ordering::SeqCst);
        self.fault = Some(Fault::LoopDown);
        self.state = State::Fault;
        self.emit(Event::State {
            state: State::Fault,
            fault: Some(Fault::LoopDown),
        });
        let mut st = self.status();
        st.alive = false;
        let _ = self.rings.status.push(st);
    }
}
