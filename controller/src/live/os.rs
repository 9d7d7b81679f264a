//! The one audited module with `unsafe`: real-time thread setup and absolute-deadline sleeps,
//! through libc (Linux). Each call states why it is sound. Everything here is optional: the loop
//! runs correctly, if less precisely, when the machine refuses SCHED_FIFO, locked memory or
//! pinning, and the caller reports what it got.
#![allow(unsafe_code)]

/// What the real-time setup obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RtSetup {
    /// SCHED_FIFO at the requested priority.
    pub fifo: bool,
    /// mlockall(MCL_CURRENT | MCL_FUTURE).
    pub locked: bool,
    /// Pinned to this core.
    pub core: Option<usize>,
}

/// Raises this process's soft limit of open descriptors to its hard limit (a server with a
/// lecture hall of WebSocket viewers needs more than the usual 1024); returns the soft limit
/// now, or `None` when it cannot be read.
pub fn raise_fd_limit() -> Option<u64> {
    let mut l = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes the one valid, writable rlimit given; setrlimit reads it.
    unsafe {
        if libc::getrlimit(libc::RLIMIT_NOFILE, &mut l) != 0 {
            return None;
        }
        if l.rlim_cur < l.rlim_max {
            let raised = libc::rlimit {
                rlim_cur: l.rlim_max,
                rlim_max: l.rlim_max,
            };
            if libc::setrlimit(libc::RLIMIT_NOFILE, &raised) == 0 {
                l = raised;
            }
        }
    }
    Some(l.rlim_cur)
}

/// Monotonic clock, ns since an arbitrary origin (CLOCK_MONOTONIC).
#[inline]
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until the monotonic clock reads `deadline_ns` (absolute, so no drift accumulates).
/// Returns at once if the deadline has passed. Retries after signals.
#[inline]
pub fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remainder pointer may be null with
        // TIMER_ABSTIME. clock_nanosleep does not allocate.
        let r = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if r != libc::EINTR {
            return;
        }
    }
}

/// Asks for SCHED_FIFO at `priority`, locked memory and pinning to `core`, for the calling
/// thread. Each request may be refused (no privilege, a container); the result says what held.
pub fn setup_realtime(priority: i32, core: Option<usize>) -> RtSetup {
    let mut out = RtSetup::default();
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: pthread_self() is the calling thread; `param` is a valid sched_param.
    out.fifo =
        unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) } == 0;
    // SAFETY: mlockall takes flags only; failure leaves memory as it was.
    out.locked = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0;
    if let Some(c) = core {
        // SAFETY: `set` is a zeroed cpu_set_t (a plain bit array) that CPU_SET fills for a core
        // index below CPU_SETSIZE; sched_setaffinity(0, ..) applies to the calling thread.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            if c < libc::CPU_SETSIZE as usize {
                libc::CPU_SET(c, &mut set);
                if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0 {
                    out.core = Some(c);
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn absolute_sleep_reaches_its_deadline() {
        let t0 = now_ns();
        sleep_until(t0 + 2_000_000);
        assert!(now_ns() >= t0 + 2_000_000);
        // A past deadline returns at once.
        let t1 = now_ns();
        sleep_until(t1 - 1);
        assert!(now_ns() - t1 < 1_000_000_000);
    }
}
