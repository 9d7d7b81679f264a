//! The control loop's per-tick work never allocates or frees: a counting global allocator
//! watches 20 000 ticks while another thread keeps commands, gain changes, runs, e-stops and
//! resets flowing and drains telemetry, events and status.

// A global allocator is an `unsafe` trait; this test binary is its only user.
#![allow(unsafe_code)]

use controller::live::io::SimRig;
use controller::live::{Command, LiveConfig, LiveRun, LoopCore};
use controller::params::PlantParams;
use controller::rig::{Kinematics, RigKind};
use controller::strategy::Gains;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

struct Counting;

static ALLOCS: AtomicU64 = AtomicU64::new(0);
static FREES: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static WATCHED: Cell<bool> = const { Cell::new(false) };
}

fn watched() -> bool {
    WATCHED.with(|w| w.get())
}

// SAFETY: every call is forwarded unchanged to the system allocator; the counters are atomics.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if watched() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: forwarded with the caller's layout.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if watched() {
            FREES.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: `ptr` came from `alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if watched() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: forwarded unchanged.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn check(kind: RigKind, spec: &str) {
    let io = SimRig::new(kind, PlantParams::for_rig(kind), 1, 1000.0).unwrap();
    let (mut core, ep) = LoopCore::detached(LiveConfig::for_rig(kind), Box::new(io)).unwrap();
    let s: trajectories::Spec = spec.parse().unwrap();
    let plan = Kinematics::nominal(kind)
        .plan(&s.build(&kind.frame()).unwrap())
        .unwrap();
    let ep = Arc::new(ep);
    let done = Arc::new(AtomicBool::new(false));
    let sent = Arc::new(AtomicU64::new(0));
    let feeder = {
        let (ep, done, sent) = (ep.clone(), done.clone(), sent.clone());
        std::thread::spawn(move || {
            let mut k = 0u64;
            let (mut tel, mut ev) = (Vec::new(), Vec::new());
            let (mut events, mut samples) = (0usize, 0usize);
            let strategies = kind.strategies();
            while !done.load(Ordering::Relaxed) {
                k += 1;
                let s = strategies[(k as usize) % strategies.len()];
                let mut g = Gains::default_for(kind, s);
                g.kp *= 1.0 + 0.01 * (k % 7) as f64;
                let c = match k % 12 {
                    0 => Command::Start(Box::new(LiveRun {
                        id: k,
                        plan: plan.clone(),
                    })),
                    3 => Command::Pause,
                    4 => Command::Resume,
                    7 => Command::Stop,
                    9 => {
                        ep.estop();
                        Command::Reset
                    }
                    10 => Command::SetStrategy(s),
                    _ => Command::SetGains(s, g),
                };
                if ep.send(c).is_ok() {
                    sent.fetch_add(1, Ordering::Relaxed);
                }
                ep.drain_telemetry(&mut tel);
                ep.drain_events(&mut ev);
                let _ = ep.status();
                events += ev.len();
                samples += tel.len();
                tel.clear();
                ev.clear();
                std::thread::sleep(std::time::Duration::from_micros(50));
            }
            (events, samples)
        })
    };
    // Warm up outside the watch (first-touch of lazily built state, if any).
    for _ in 0..100 {
        core.tick(0);
    }
    let (a0, f0) = (ALLOCS.load(Ordering::SeqCst), FREES.load(Ordering::SeqCst));
    // At least 20 000 ticks, and as many more as it takes for 300 commands to have flowed
    // (the feeder's pace depends on the machine's load).
    let mut n = 0u64;
    while n < 20_000 || sent.load(Ordering::Relaxed) < 300 {
        WATCHED.with(|w| w.set(true));
        assert!(core.tick(0));
        WATCHED.with(|w| w.set(false));
        n += 1;
        assert!(n < 5_000_000, "the feeder never got its commands through");
    }
    let (a1, f1) = (ALLOCS.load(Ordering::SeqCst), FREES.load(Ordering::SeqCst));
    done.store(true, Ordering::Relaxed);
    let (events, samples) = feeder.join().unwrap();
    assert_eq!(a1 - a0, 0, "{kind:?}: the control tick allocated");
    assert_eq!(f1 - f0, 0, "{kind:?}: the control tick freed memory");
    // The traffic really flowed: commands answered by events, telemetry drained.
    assert!(events > 50, "{events} events");
    assert!(samples > 1000, "{samples} samples");
    assert!(core.status().rig_time_s > 20.0);
}

#[test]
fn control_ticks_never_allocate_mapaman() {
    check(RigKind::Mapaman, "bicycle8:duration_s=10");
}

#[test]
fn control_ticks_never_allocate_rrr3() {
    check(RigKind::Rrr3, "circle:radius_mm=40,speed_mm_s=42");
}
