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
    /// `--max-connections-per-address`: open HTTP connections from one client address (IPv6:
    /// its /64).
    pub max_connections_per_address: usize,
    /// `--max-ws-clients`: open WebSockets; further upgrades get a 503.
    pub max_ws_clients: usize,
    /// A WebSocket client whose send has been blocked this long is closed.
    pub ws_send_timeout: Duration,
    /// A connection whose client has read nothing of an answer for this long is closed (a
    /// download nobody reads holds no thread, buffer or connection slot beyond it).
    pub write_stall_timeout: Duration,
    /// Connections kept for the e-stop when every other slot is taken (by all clients, or by
    /// the client's address): they serve `POST /api/estop` only, one request each.
    pub estop_connections: usize,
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
            max_connections_per_address: 64,
            max_ws_clients: 2048,
            ws_send_timeout: Duration::from_secs(5),
            write_stall_timeout: Duration::from_secs(10),
            estop_connections: 16,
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

/// The address a client's limits are counted by: an IPv4 address (IPv4-mapped IPv6 as
/// IPv4), or an IPv6 address's /64, which one host usually has to itself.
pub fn client_key(ip: IpAddr) -> IpAddr {
    match ip {
        IpAddr::V6(v6) => match v6.to_ipv4_mapped() {
            Some(v4) => IpAddr::V4(v4),
            None => {
                let s = v6.segments();
                IpAddr::V6(std::net::Ipv6Addr::new(s[0], s[1], s[2], s[3], 0, 0, 0, 0))
            }
        },
        v4 => v4,
    }
}

/// Open connections by client address, capped; a slot is given back when dropped.
pub struct PerAddress {
    counts: Mutex<std::collections::HashMap<IpAddr, usize>>,
    cap: usize,
}

/// One connection's place in [`PerAddress`].
pub struct AddressSlot {
    of: Arc<PerAddress>,
    key: IpAddr,
}

impl PerAddress {
    /// At most `cap` connections per address.
    pub fn new(cap: usize) -> Arc<PerAddress> {
        Arc::new(PerAddress {
            counts: Mutex::new(std::collections::HashMap::new()),
            cap: cap.max(1),
        })
    }

    /// A slot for `ip`, or `None` when it has as many connections as it may.
    pub fn take(self: &Arc<Self>, ip: IpAddr) -> Option<AddressSlot> {
        let key = client_key(ip);
        let mut c = crate::sync::lock(&self.counts);
        let n = c.entry(key).or_insert(0);
        if *n >= self.cap {
            return None;
        }
        *n += 1;
        Some(AddressSlot {
            of: self.clone(),
            key,
        })
    }
}

impl Drop for AddressSlot {
    fn drop(&mut self) {
        let mut c = crate::sync::lock(&self.of.counts);
        if let Some(n) = c.get_mut(&self.key) {
            *n -= 1;
            if *n == 0 {
                c.remove(&self.key);
            }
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

    /// Takes one request of `ip`'s budget; false when it has none left.
    pub fn allow(&self, ip: IpAddr) -> bool {
        self.limiter
            .as_ref()
            .is_none_or(|l| l.check_key(&client_key(ip)).is_ok())
    }

    /// Takes one request of `ip`'s budget, or answers 429 with `Retry-After`. IPv6 clients
    /// share the budget of their /64, which one host usually has to itself.
    pub fn check(&self, ip: IpAddr) -> Result<(), Response> {
        let Some(l) = &self.limiter else {
            return Ok(());
        };
        let key = client_key(ip);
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

/// Watchers' uncached trajectory builds a second, per address.
pub const WATCH_BUILDS_PER_S: u32 = 2;

/// Who asks for a build.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Asker {
    /// An operator or admin: the main queue.
    Operator,
    /// A viewer or anonymous (from this address): the watchers' queue and rate.
    Watcher(Option<IpAddr>),
}

/// The pool and cache of heavy trajectory builds (`Spec::build` + planning, and experiments).
pub struct Builds {
    queue: Arc<Semaphore>,
    /// The queue of builds that watchers (viewers, anonymous) ask for: apart from the
    /// operators', so previews cannot fill the pool a run needs.
    watch_queue: Arc<Semaphore>,
    /// Watchers' uncached builds per second per address.
    watch_rate: RateLimit,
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
            watch_queue: Arc::new(Semaphore::new((limits.build_queue / 4).max(1))),
            watch_rate: RateLimit::new(WATCH_BUILDS_PER_S),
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
        self.run_for(Asker::Operator, f).await
    }

    /// As [`Builds::run`], for `asker`: a watcher's build takes a slot of the watchers' own
    /// queue, and at most [`WATCH_BUILDS_PER_S`] a second from one address.
    pub async fn run_for<T: Send + 'static>(
        &self,
        asker: Asker,
        f: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
    ) -> Result<T, ApiError> {
        let queue = match asker {
            Asker::Operator => &self.queue,
            Asker::Watcher(ip) => {
                if let Some(ip) = ip {
                    if !self.watch_rate.allow(ip) {
                        return Err(ApiError::new(
                            StatusCode::TOO_MANY_REQUESTS,
                            "rate_limited",
                            format!("at most {WATCH_BUILDS_PER_S} new trajectory previews a second from one address; sign in as an operator for more"),
                        ));
                    }
                }
                &self.watch_queue
            }
        };
        let slot = queue.clone().try_acquire_owned().map_err(|_| busy())?;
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
    pub async fn plan(&self, kind: RigKind, spec: Spec, asker: Asker) -> Built {
        let key = format!("{}/{spec}", kind.name());
        if let Some(b) = self.cached(&key) {
            return b;
        }
        let built = self
            .run_for(asker, move || {
                let traj = spec
                    .build(&kind.frame())
                    .map_err(|e| ApiError::invalid("invalid_trajectory", e.to_string()))?;
                let plan = controller::experiment::plan(kind, &traj)?;
                Ok(Arc::new(plan))
            })
            .await;
        match &built {
            // A full queue, a rate limit or a failed thread says nothing about the spec: not
            // kept (a refusal cached would refuse everyone after).
            Err(e) if e.status.is_server_error() || e.status == StatusCode::TOO_MANY_REQUESTS => {}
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
        let p1 = b
            .plan(kind, spec("step:hold_s=1"), Asker::Operator)
            .await
            .unwrap();
        let p2 = b
            .plan(kind, spec(" step : hold_s = 1 "), Asker::Operator)
            .await
            .unwrap();
        assert!(Arc::ptr_eq(&p1, &p2), "the same spec was built twice");
        b.plan(kind, spec("step:hold_s=2"), Asker::Operator)
            .await
            .unwrap();
        b.plan(kind, spec("step:hold_s=3"), Asker::Operator)
            .await
            .unwrap();
        assert_eq!(crate::sync::lock(&b.cache).len(), 2);
        let p3 = b
            .plan(kind, spec("step:hold_s=1"), Asker::Operator)
            .await
            .unwrap();
        assert!(!Arc::ptr_eq(&p1, &p3), "the oldest entry was kept");
        let e = b
            .plan(
                kind,
                spec("sine:axis=pitch_deg,amplitude=30"),
                Asker::Operator,
            )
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
