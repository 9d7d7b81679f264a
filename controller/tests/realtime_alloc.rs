//! The control loop's per-tick work never allocates or frees: a counting global allocator
//! watches 20 000 ticks (the in-process plant) or 3 000 paced ticks (the UDP rig and the
//! emulator) while another thread keeps commands, gain changes, runs, injected faults, e-stops
//! and resets flowing and drains telemetry, events, status and the statistics; missed periods
//! and the timing record are on the watched path too.

// A global allocator is an `unsafe` trait; this test binary is its only user.
#![allow(unsafe_code)]

use controller::live::emulator;
use controller::live::inject::InjectSpec;
use controller::live::io::{RigIo, SimRig};
use controller::live::udp::UdpRig;
use controller::live::{Command, LiveConfig, LiveRun, LoopCore, RigKey};
use controller::params::PlantParams;
use controller::rig::{Kinematics, RigKind};
use controller::strategy::{GainSet, Gains};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::net::UdpSocket;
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

fn key() -> RigKey {
    RigKey::from_hex(b"00112233445566778899aabbccddeeff", "test").unwrap()
}

fn check(kind: RigKind, spec: &str, udp: bool) {
    let io: Box<dyn RigIo> = if udp {
        // The emulator in a thread of its own (its allocations are not the control thread's).
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        let addr = socket.local_addr().unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let st = stop.clone();
        std::thread::spawn(move || {
            let cfg = emulator::EmulatorConfig {
                kind,
                params: PlantParams::for_rig(kind),
                seed: 1,
                rate_hz: 1000.0,
                inject: Vec::new(),
                key: key(),
                start: None,
            };
            let _ = emulator::serve(socket, &cfg, || st.load(Ordering::Relaxed));
        });
        std::mem::forget(stop);
        let t = std::time::Duration::from_secs(3);
        Box::new(UdpRig::connect(kind, addr, &key(), t).unwrap())
    } else {
        Box::new(SimRig::new(kind, PlantParams::for_rig(kind), 1, 1000.0).unwrap())
    };
    let (mut core, ep) = LoopCore::detached(LiveConfig::for_rig(kind), io).unwrap();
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
            let stuck = InjectSpec::parse("stuck:sensor=motor,joint=2,duration_s=0.2").unwrap();
            while !done.load(Ordering::Relaxed) {
                k += 1;
                let s = strategies[(k as usize) % strategies.len()];
                let mut g = Gains::default_for(kind, s);
                g.kp *= 1.0 + 0.01 * (k % 7) as f64;
                let c = match k % 16 {
                    0 => Some(Command::Start(Box::new(LiveRun {
                        id: k,
                        plan: plan.clone(),
                        strategy: None,
                    }))),
                    3 => Some(Command::Pause),
                    4 => Some(Command::Resume),
                    5 => Some(Command::Inject(stuck)),
                    6 => Some(Command::ClearInjected),
                    7 => Some(Command::Stop),
                    9 => {
                        ep.estop();
                        None
                    }
                    10 => Some(Command::SetStrategy(s)),
                    11 => Some(Command::SetAllGains(Box::new(GainSet::defaults(kind)))),
                    12 => {
                        if ep.reset(ep.status().map(|s| s.estop_seq)).is_ok() {
                            sent.fetch_add(1, Ordering::Relaxed);
                        }
                        None
                    }
                    _ => Some(Command::SetGains(s, g)),
                };
                if let Some(c) = c {
                    if ep.send(c).is_ok() {
                        sent.fetch_add(1, Ordering::Relaxed);
                    }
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
        if udp {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
    }
    let (a0, f0) = (ALLOCS.load(Ordering::SeqCst), FREES.load(Ordering::SeqCst));
    // At least 20 000 ticks (3 000 paced ticks over UDP), and as many more as it takes for
    // 300 commands to have flowed (the feeder's pace depends on the machine's load). Every
    // 500th tick comes after missed periods, and every tick's timing goes to the statistics.
    let min = if udp { 3_000 } else { 20_000 };
    let mut n = 0u64;
    while n < min || sent.load(Ordering::Relaxed) < 300 {
        let skipped = if n % 500 == 499 { 3 } else { 0 };
        WATCHED.with(|w| w.set(true));
        assert!(core.tick(skipped));
        core.record_time(1_000_000 + 1_000 * (n % 700), 5_000);
        WATCHED.with(|w| w.set(false));
        if udp {
            std::thread::sleep(std::time::Duration::from_micros(900));
        }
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
    assert!(core.status().rig_time_s > 3.0);
}

#[test]
fn control_ticks_never_allocate_mapaman() {
    check(RigKind::Mapaman, "bicycle8:duration_s=10", false);
}

#[test]
fn control_ticks_never_allocate_rrr3() {
    check(RigKind::Rrr3, "circle:radius_mm=40,speed_mm_s=42", false);
}

#[test]
fn control_ticks_never_allocate_over_udp() {
    check(RigKind::Mapaman, "bicycle8:duration_s=10", true);
}
