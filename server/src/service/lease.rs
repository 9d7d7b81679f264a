//! The control lease: one holder commands the rig, the others wait in a visible queue.
//!
//! The rules are those of remote-lab platforms (Sahara Labs, WebLab-Deusto, LabsLand): one
//! controller at a time; a lease is time-boxed (`--lease-s`, warnings at 5 and 1 minute left);
//! a holder without a sign of life for `--lease-idle-s` counts as gone; control passes by
//! request → accept (the asker queues, the holder hands over) or by an admin's force; when the
//! lease ends the queue's first gets it. Every change is a [`Change`] the caller acts on: the rig
//! brought to a safe state, the change audited and broadcast (`service::access`).
//!
//! [`LeaseBook`] is the state machine alone, with the time passed in, so its rules are tested
//! without sleeping; [`Lease`] puts it behind a mutex held only for an update.

use crate::doc::wire::people::{LeaseDoc, LeaseGains, LeaseHolder, LeaseWaiting, Role};
use crate::sync::lock;
use std::collections::VecDeque;
use std::sync::Mutex;
use std::time::{Duration, Instant, SystemTime};

/// Warnings before a lease's end, seconds left.
pub const WARNINGS_S: [u64; 2] = [300, 60];

/// The most people who may wait at once.
pub const MAX_QUEUE: usize = 256;

/// A person, as the lease knows them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Person {
    /// The name.
    pub name: String,
    /// The role.
    pub role: Role,
}

/// Why the holder changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Why {
    /// Taken while free, or passed to the queue's first at a release.
    Taken,
    /// The holder released it.
    Released,
    /// The holder handed it to someone in the queue.
    HandedOver,
    /// An admin forced it.
    Forced,
    /// Its time box ran out.
    Expired,
    /// The holder gave no sign of life for the idle limit.
    Idle,
    /// The holder is no longer a person of this console (removed, or their token rotated).
    Revoked,
}

impl Why {
    /// The audit action's name (`lease.` and this).
    pub fn name(self) -> &'static str {
        match self {
            Why::Taken => "take",
            Why::Released => "release",
            Why::HandedOver => "handoff",
            Why::Forced => "force",
            Why::Expired => "expire",
            Why::Idle => "idle",
            Why::Revoked => "revoke",
        }
    }
}

/// A change of holder: the rig is made safe at every one.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Change {
    /// The holder before (`None`: free).
    pub from: Option<String>,
    /// The holder after (`None`: free).
    pub to: Option<String>,
    /// Why.
    pub why: Why,
    /// What the new holder asked the gains to become.
    pub gains: Option<LeaseGains>,
}

/// What asking for the lease did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Asked {
    /// It was free: it is yours.
    Granted(Change),
    /// Someone holds it: you wait at this place (1 is next).
    Queued(usize),
    /// You hold it already (your sign of life is noted).
    Holding,
}

/// Why a lease request is refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LeaseError {
    /// Only the holder may hand over.
    #[error("only the lease's holder may hand it over; {0}")]
    NotHolder(String),
    /// The hand-off names someone who is not waiting.
    #[error("`{0}` is not in the lease's queue: a hand-off goes to someone who asked for the lease (POST /api/lease)")]
    NotQueued(String),
    /// The queue is full.
    #[error("the lease's queue is full ({MAX_QUEUE} people); try again later")]
    QueueFull,
}

impl LeaseError {
    /// The stable code.
    pub fn code(&self) -> &'static str {
        match self {
            LeaseError::NotHolder(_) => "lease_required",
            LeaseError::NotQueued(_) => "not_queued",
            LeaseError::QueueFull => "busy",
        }
    }
}

#[derive(Debug, Clone)]
struct Holding {
    who: Person,
    since: SystemTime,
    ends: Instant,
    seen: Instant,
    warned: usize,
}

#[derive(Debug, Clone)]
struct Waiting {
    who: Person,
    since: SystemTime,
    gains: Option<LeaseGains>,
}

/// The lease's state, with the time passed in.
#[derive(Debug)]
pub struct LeaseBook {
    length: Duration,
    idle: Duration,
    holder: Option<Holding>,
    queue: VecDeque<Waiting>,
}

/// What [`LeaseBook::tick`] found: changes and warnings (seconds left).
#[derive(Debug, Default, PartialEq, Eq)]
pub struct Ticked {
    /// Leases that ended and who got them next.
    pub changes: Vec<Change>,
    /// A warning: the holder and the seconds left.
    pub warning: Option<(String, u64)>,
}

impl LeaseBook {
    /// A free lease of `length`, released after `idle` without a sign of life.
    pub fn new(length: Duration, idle: Duration) -> LeaseBook {
        LeaseBook {
            length,
            idle,
            holder: None,
            queue: VecDeque::new(),
        }
    }

    fn grant(&mut self, who: Person, now: Instant) {
        self.holder = Some(Holding {
            who,
            since: SystemTime::now(),
            ends: now + self.length,
            seen: now,
            warned: 0,
        });
    }

    /// The holder's name.
    pub fn holder(&self) -> Option<&str> {
        self.holder.as_ref().map(|h| h.who.name.as_str())
    }

    /// Whether `name` holds the lease.
    pub fn holds(&self, name: &str) -> bool {
        self.holder() == Some(name)
    }

    /// `name` showed a sign of life.
    pub fn touch(&mut self, name: &str, now: Instant) {
        if let Some(h) = self.holder.as_mut().filter(|h| h.who.name == name) {
            h.seen = now;
        }
    }

    /// `who` asks for the lease.
    pub fn ask(
        &mut self,
        who: Person,
        gains: Option<LeaseGains>,
        now: Instant,
    ) -> Result<Asked, LeaseError> {
        if self.holds(&who.name) {
            self.touch(&who.name, now);
            return Ok(Asked::Holding);
        }
        if self.holder.is_none() {
            let name = who.name.clone();
            self.queue.retain(|w| w.who.name != name);
            self.grant(who, now);
            return Ok(Asked::Granted(Change {
                from: None,
                to: Some(name),
                why: Why::Taken,
                gains,
            }));
        }
        if let Some(i) = self.queue.iter().position(|w| w.who.name == who.name) {
            self.queue[i].gains = gains;
            return Ok(Asked::Queued(i + 1));
        }
        if self.queue.len() >= MAX_QUEUE {
            return Err(LeaseError::QueueFull);
        }
        self.queue.push_back(Waiting {
            who,
            since: SystemTime::now(),
            gains,
        });
        Ok(Asked::Queued(self.queue.len()))
    }

    /// The lease passes from its holder (for `why`) to the queue's first, if anyone waits.
    fn pass_on(&mut self, why: Why, now: Instant) -> Change {
        let from = self.holder.take().map(|h| h.who.name);
        let next = self.queue.pop_front();
        let gains = next.as_ref().and_then(|w| w.gains);
        let to = next.map(|w| {
            let name = w.who.name.clone();
            self.grant(w.who, now);
            name
        });
        Change {
            from,
            to,
            why,
            gains,
        }
    }

    /// `name` leaves: releases the lease if they hold it, or their place in the queue.
    /// `None` when they had neither.
    pub fn leave(&mut self, name: &str, now: Instant) -> Option<Option<Change>> {
        if self.holds(name) {
            return Some(Some(self.pass_on(Why::Released, now)));
        }
        let before = self.queue.len();
        self.queue.retain(|w| w.who.name != name);
        (self.queue.len() < before).then_some(None)
    }

    /// The holder `from` hands the lease to `to`, who waits in the queue.
    pub fn hand_off(&mut self, from: &str, to: &str, now: Instant) -> Result<Change, LeaseError> {
        if !self.holds(from) {
            let holder = match self.holder() {
                Some(h) => format!("`{h}` holds it"),
                None => "nobody holds it".to_string(),
            };
            return Err(LeaseError::NotHolder(holder));
        }
        let Some(i) = self.queue.iter().position(|w| w.who.name == to) else {
            return Err(LeaseError::NotQueued(to.to_string()));
        };
        let next = self.queue.remove(i).expect("the index was just found");
        self.grant(next.who, now);
        Ok(Change {
            from: Some(from.to_string()),
            to: Some(to.to_string()),
            why: Why::HandedOver,
            gains: next.gains,
        })
    }

    /// An admin gives the lease to `to` (`None`: nobody holds it; the queue's first gets it).
    pub fn force(&mut self, to: Option<Person>, now: Instant) -> Change {
        match to {
            None => self.pass_on(Why::Forced, now),
            Some(p) => {
                let from = self.holder.take().map(|h| h.who.name);
                let name = p.name.clone();
                self.queue.retain(|w| w.who.name != name);
                self.grant(p, now);
                Change {
                    from,
                    to: Some(name),
                    why: Why::Forced,
                    gains: None,
                }
            }
        }
    }

    /// Drops `name` everywhere (a person removed or rotated): their lease passes on.
    pub fn revoke(&mut self, name: &str, now: Instant) -> Option<Change> {
        self.queue.retain(|w| w.who.name != name);
        self.holds(name).then(|| self.pass_on(Why::Revoked, now))
    }

    /// Ends a lease past its time or idle limit (the next holder starts fresh) and says when a
    /// warning is due; called about once a second.
    pub fn tick(&mut self, now: Instant) -> Ticked {
        let mut out = Ticked::default();
        // A lease passed to someone who then idles ends too, so loop (bounded by the queue).
        for _ in 0..=self.queue.len() {
            let Some(h) = &self.holder else { break };
            let why = if now >= h.ends {
                Why::Expired
            } else if now.duration_since(h.seen) >= self.idle {
                Why::Idle
            } else {
                break;
            };
            out.changes.push(self.pass_on(why, now));
        }
        if let Some(h) = self.holder.as_mut() {
            let left = h.ends.saturating_duration_since(now).as_secs();
            let due = WARNINGS_S.iter().filter(|w| left < **w).count();
            if due > h.warned && self.length.as_secs() > WARNINGS_S[due - 1] {
                out.warning = Some((h.who.name.clone(), WARNINGS_S[due - 1]));
            }
            h.warned = h.warned.max(due);
        }
        out
    }

    /// The wire document.
    pub fn doc(&self, now: Instant, required: bool) -> LeaseDoc {
        let stamp = |t: SystemTime| humantime::format_rfc3339_seconds(t).to_string();
        LeaseDoc {
            holder: self.holder.as_ref().map(|h| {
                let idle_end = h.seen + self.idle;
                LeaseHolder {
                    name: h.who.name.clone(),
                    role: h.who.role,
                    since: stamp(h.since),
                    expires_in_s: h.ends.saturating_duration_since(now).as_secs_f64().round(),
                    idle_in_s: idle_end
                        .saturating_duration_since(now)
                        .as_secs_f64()
                        .round(),
                }
            }),
            queue: self
                .queue
                .iter()
                .map(|w| LeaseWaiting {
                    name: w.who.name.clone(),
                    since: stamp(w.since),
                })
                .collect(),
            length_s: self.length.as_secs_f64(),
            idle_s: self.idle.as_secs_f64(),
            required,
        }
    }
}

/// The lease behind a mutex held only for an update.
pub struct Lease {
    book: Mutex<LeaseBook>,
}

impl Lease {
    /// A free lease.
    pub fn new(length: Duration, idle: Duration) -> Lease {
        Lease {
            book: Mutex::new(LeaseBook::new(length, idle)),
        }
    }

    /// Runs `f` on the book at the time now.
    pub fn with<T>(&self, f: impl FnOnce(&mut LeaseBook, Instant) -> T) -> T {
        f(&mut lock(&self.book), Instant::now())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(name: &str) -> Person {
        Person {
            name: name.into(),
            role: Role::Operator,
        }
    }

    fn book() -> (LeaseBook, Instant) {
        (
            LeaseBook::new(Duration::from_secs(900), Duration::from_secs(60)),
            Instant::now(),
        )
    }

    #[test]
    fn one_holder_a_queue_and_a_handoff_by_request_and_accept() {
        let (mut b, t) = book();
        assert!(matches!(b.ask(p("ada"), None, t), Ok(Asked::Granted(_))));
        assert_eq!(b.ask(p("ben"), None, t), Ok(Asked::Queued(1)));
        assert_eq!(b.ask(p("cy"), None, t), Ok(Asked::Queued(2)));
        assert_eq!(b.ask(p("ben"), None, t), Ok(Asked::Queued(1)));
        assert_eq!(b.ask(p("ada"), None, t), Ok(Asked::Holding));
        assert!(matches!(
            b.hand_off("ben", "cy", t),
            Err(LeaseError::NotHolder(_))
        ));
        assert_eq!(
            b.hand_off("ada", "dan", t),
            Err(LeaseError::NotQueued("dan".into()))
        );
        let c = b.hand_off("ada", "cy", t).unwrap();
        assert_eq!(
            (c.from.as_deref(), c.to.as_deref()),
            (Some("ada"), Some("cy"))
        );
        assert!(b.holds("cy") && !b.holds("ada"));
        assert_eq!(b.doc(t, true).queue.len(), 1);
    }

    #[test]
    fn a_release_passes_the_lease_to_the_queues_first() {
        let (mut b, t) = book();
        b.ask(p("ada"), None, t).unwrap();
        b.ask(p("ben"), Some(LeaseGains::Defaults), t).unwrap();
        let c = b.leave("ada", t).unwrap().unwrap();
        assert_eq!(c.to.as_deref(), Some("ben"));
        assert_eq!(c.gains, Some(LeaseGains::Defaults));
        assert_eq!(b.leave("ben", t).unwrap().unwrap().to, None);
        assert_eq!(b.leave("ben", t), None);
    }

    #[test]
    fn leases_end_at_their_time_box_or_when_the_holder_goes_quiet() {
        let (mut b, t) = book();
        b.ask(p("ada"), None, t).unwrap();
        b.ask(p("ben"), None, t).unwrap();
        for s in (0..=600).step_by(30) {
            b.touch("ada", t + Duration::from_secs(s));
        }
        assert_eq!(
            b.tick(t + Duration::from_secs(601)),
            Ticked {
                changes: vec![],
                warning: Some(("ada".into(), 300))
            }
        );
        assert_eq!(b.tick(t + Duration::from_secs(602)).warning, None);
        b.touch("ada", t + Duration::from_secs(840));
        assert_eq!(
            b.tick(t + Duration::from_secs(841)).warning,
            Some(("ada".into(), 60))
        );
        let ended = b.tick(t + Duration::from_secs(900));
        assert_eq!(ended.changes[0].why, Why::Expired);
        assert!(b.holds("ben"));
        // Ben never shows a sign of life after taking it: idle after 60 s.
        let ended = b.tick(t + Duration::from_secs(960));
        assert_eq!(ended.changes[0].why, Why::Idle);
        assert_eq!(b.holder(), None);
    }

    #[test]
    fn an_admin_forces_and_a_revoked_holder_loses_the_lease() {
        let (mut b, t) = book();
        b.ask(p("ada"), None, t).unwrap();
        b.ask(p("ben"), None, t).unwrap();
        let c = b.force(Some(p("root")), t);
        assert_eq!(
            (c.from.as_deref(), c.to.as_deref()),
            (Some("ada"), Some("root"))
        );
        assert_eq!(b.force(None, t).to.as_deref(), Some("ben"));
        assert_eq!(b.revoke("ben", t).unwrap().why, Why::Revoked);
        assert_eq!(b.holder(), None);
    }

    #[test]
    fn a_short_lease_gets_only_the_warnings_that_fit() {
        let mut b = LeaseBook::new(Duration::from_secs(120), Duration::from_secs(600));
        let t = Instant::now();
        b.ask(p("ada"), None, t).unwrap();
        assert_eq!(b.tick(t + Duration::from_secs(1)).warning, None);
        assert_eq!(
            b.tick(t + Duration::from_secs(61)).warning,
            Some(("ada".into(), 60))
        );
    }
}
