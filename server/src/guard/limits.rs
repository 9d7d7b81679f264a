//! The server's limits: connections, WebSocket clients, slow clients, the per-address rate of
//! mutating requests, and the pool and cache of heavy trajectory builds.

use crate::error::ApiError;
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use controller::rig::{Plan, RigKind};
use governor::clock::{Clock, DefaultClock};
use governor::{DefaultKeyedRateLimiter, Quota};
use std::collections::VecDeque;
use std::net::IpAddr;
use std::num::NonZeroU32;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::Semaphore;
use trajectories::Spec;

/// Every limit, with its command-line option (`serve --help` and docs/SECURITY.md).
#[derive(Debug, Clone)]
pub struct Limits {
    /// `--max-connections`: open HTTP connections (WebSockets are counted apart).
    pub max_connections: usize,
    /// `--max-ws-clients`: open WebSockets; further upgrades get a 503.
    pub max_ws_clients: usize,
    /// A WebSocket client whose send has been blocked this long is closed.
    pub ws_send_timeout: Duration,
    /// `--header-read-timeout-s` (hidden): a request head must arrive within this time, and
    /// an idle keep-alive connection is closed after it.
    pub header_read_timeout: Duration,
    /// `--mutation-rate-limit`: mutating requests per second per client address (the burst
    /// is as many); 0 turns the limit off. The e-stop is never limited.
    pub mutation_rate_limit: u32,
    /// Heavy trajectory builds at once (each on a blocking thread, off the async workers).
    pub build_workers: usize,
    /// Builds running or waiting; one more is a 503.
    pub build_queue: usize,
    /// Built plans kept, by canonical spec.
    pub cache_entries: usize,
    /// Samples kept in the cache over all its plans (48 bytes each).
    pub cache_samples: usize,
    /// Uploaded trajectories kept (each is held in memory, planned, ready to run).
    pub max_uploads: usize,
    /// Samples over all uploads (48 bytes each; one upload is at most 3600 s, 3.6 M samples).
    pub upload_samples: usize,
    /// Recordings of live runs kept in the store; a run with `"record": true` beyond it is a
    /// 409 until one is deleted.
    pub max_recordings: usize,
    /// Largest recording (MCAP bytes, held in memory while the run lasts); a recording that
    /// reaches it stops taking samples and says so.
    pub max_recording_bytes: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_connections: 1024,
            max_ws_clients: 256,
            ws_send_timeout: Duration::from_secs(5),
            header_read_timeout: Duration::from_secs(10),
            mutation_rate_limit: 100,
            build_workers: std::thread::available_parallelism()
                .map_or(1, |n| n.get().saturating_sub(1))
                .max(1),
            build_queue: 8,
            cache_entries: 32,
            cache_samples: 4_000_000,
            max_uploads: 32,
            upload_samples: 4_000_000,
            max_recordings: 32,
            max_recording_bytes: 256 << 20,
        }
    }
}

/// The per-address limiter of mutating requests.
pub struct RateLimit {
    limiter: Option<DefaultKeyedRateLimiter<IpAddr>>,
    checks: AtomicU64,
}

impl RateLimit {
    /// `per_second` requests per second per address, as a burst too; 0: no limit.
    pub fn new(per_second: u32) -> RateLimit {
        RateLimit {
            limiter: NonZeroU32::new(per_second)
                .map(|n| DefaultKeyedRateLimiter::keyed(Quota::per_second(n))),
            checks: AtomicU64::new(0),
        }
    }

    /// Takes one request of `ip`'s budget, or answers 429 with `Retry-After`. IPv6 clients
    /// share the budget of their /64, which one host usually has to itself.
    pub fn check(&self, ip: IpAddr) -> Result<(), Response> {
        let Some(l) = &self.limiter else {
            return Ok(());
        };
        let key = match ip {
            IpAddr::V6(v6) => match v6.to_ipv4_mapped() {
                Some(v4) => IpAddr::V4(v4),
                None => {
                    let s = v6.segments();
                    IpAddr::V6(std::net::Ipv6Addr::new(s[0], s[1], s[2], s[3], 0, 0, 0, 0))
                }
            },
            v4 => v4,
        };
        // Forget addresses that are back to a full budget now and then: the map stays bounded
        // by the addresses active in the last second.
        if self.checks.fetch_add(1, Ordering::Relaxed) % 4096 == 4095 {
            l.retain_recent();
            l.shrink_to_fit();
        }
        l.check_key(&key).map_err(|not_until| {
            let wait = not_until.wait_time_from(DefaultClock::default().now());
            let secs = wait.as_secs_f64().ceil().max(1.0) as u64;
            let mut r = ApiError::new(
                StatusCode::TOO_MANY_REQUESTS,
                "rate_limited",
                format!("too many changes from this address; try again in {secs} s"),
            )
            .into_response();
            r.headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from(secs));
            r
        })
    }
}

/// A cached build: a plan, or the error it gave (a refused heavy spec stays cheap too).
type Built = Result<Arc<Plan>, ApiError>;

/// The pool and cache of heavy trajectory builds (`Spec::build` + planning, and experiments).
pub struct Builds {
    queue: Arc<Semaphore>,
    workers: Arc<Semaphore>,
    cache: Mutex<VecDeque<(String, Built)>>,
    cache_entries: usize,
    cache_samples: usize,
}

fn busy() -> ApiError {
    ApiError::busy("the server is busy building other trajectories or figures; try again shortly")
}

impl Builds {
    /// A pool of `limits.build_workers` with a queue of `limits.build_queue`.
    pub fn new(limits: &Limits) -> Builds {
        Builds {
            queue: Arc::new(Semaphore::new(limits.build_queue.max(1))),
            workers: Arc::new(Semaphore::new(limits.build_workers.max(1))),
            cache: Mutex::new(VecDeque::new()),
            cache_entries: limits.cache_entries,
            cache_samples: limits.cache_samples,
        }
    }

    /// Runs `f` on a blocking thread once a worker is free; a full queue is a 429 `busy`.
    /// The slot and the worker stay taken until `f` returns, even if the request is gone.
    pub async fn run<T: Send + 'static>(
        &self,
        f: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
    ) -> Result<T, ApiError> {
        let slot = self.queue.clone().try_acquire_owned().map_err(|_| busy())?;
        let worker = self
            .workers
            .clone()
            .acquire_owned()
            .await
            .map_err(|_| busy())?;
        tokio::task::spawn_blocking(move || {
            let r = f();
            drop((worker, slot));
            r
        })
        .await
        .map_err(|e| ApiError::internal(format!("a trajectory build failed: {e}")))?
    }

    fn cached(&self, key: &str) -> Option<Built> {
        let mut c = crate::sync::lock(&self.cache);
        let i = c.iter().position(|(k, _)| k == key)?;
        let hit = c.remove(i)?;
        let v = hit.1.clone();
        c.push_front(hit);
        Some(v)
    }

    fn keep(&self, key: String, built: Built) {
        let weight = |b: &Built| b.as_ref().map_or(1, |p| p.traj.samples.len().max(1));
        if weight(&built) > self.cache_samples || self.cache_entries == 0 {
            return;
        }
        let mut c = crate::sync::lock(&self.cache);
        c.retain(|(k, _)| *k != key);
        c.push_front((key, built));
        let mut total: usize = c.iter().map(|(_, b)| weight(b)).sum();
        while c.len() > self.cache_entries || total > self.cache_samples {
            match c.pop_back() {
                Some((_, b)) => total -= weight(&b),
                None => break,
            }
        }
    }

    /// The plan of a spec (never `file`: the caller refuses it) for a rig: from the cache,
    /// or built and planned off the async workers.
    pub async fn plan(&self, kind: RigKind, spec: Spec) -> Built {
        let key = format!("{}/{spec}", kind.name());
        if let Some(b) = self.cached(&key) {
            return b;
        }
        let built = self
            .run(move || {
                let traj = spec
                    .build(&kind.frame())
                    .map_err(|e| ApiError::invalid("invalid_trajectory", e.to_string()))?;
                let plan = controller::experiment::plan(kind, &traj)?;
                Ok(Arc::new(plan))
            })
            .await;
        match &built {
            // A full queue or a failed thread says nothing about the spec: not kept.
            Err(e) if e.status.is_server_error() => {}
            _ => self.keep(key, built.clone()),
        }
        built
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn the_cache_is_bounded_and_keyed_by_the_canonical_spec() {
        let limits = Limits {
            cache_entries: 2,
            ..Limits::default()
        };
        let b = Builds::new(&limits);
        let kind = RigKind::Mapaman;
        let spec = |t: &str| t.parse::<Spec>().unwrap();
        let p1 = b.plan(kind, spec("step:hold_s=1")).await.unwrap();
        let p2 = b.plan(kind, spec(" step : hold_s = 1 ")).await.unwrap();
        assert!(Arc::ptr_eq(&p1, &p2), "the same spec was built twice");
        b.plan(kind, spec("step:hold_s=2")).await.unwrap();
        b.plan(kind, spec("step:hold_s=3")).await.unwrap();
        assert_eq!(crate::sync::lock(&b.cache).len(), 2);
        let p3 = b.plan(kind, spec("step:hold_s=1")).await.unwrap();
        assert!(!Arc::ptr_eq(&p1, &p3), "the oldest entry was kept");
        let e = b
            .plan(kind, spec("sine:axis=pitch_deg,amplitude=30"))
            .await
            .unwrap_err();
        assert_eq!(e.code, "unreachable_trajectory");
    }

    #[test]
    fn the_rate_limit_answers_429_with_retry_after() {
        let r = RateLimit::new(2);
        let ip: IpAddr = "127.0.0.1".parse().unwrap();
        assert!(r.check(ip).is_ok() && r.check(ip).is_ok());
        let resp = r.check(ip).unwrap_err();
        assert_eq!(resp.status(), StatusCode::TOO_MANY_REQUESTS);
        assert_eq!(resp.headers()[header::RETRY_AFTER], "1");
        assert!(r.check("127.0.0.2".parse().unwrap()).is_ok());
        assert!(RateLimit::new(0).check(ip).is_ok());
    }
}
