//! What the console does at a change of the lease's holder, and the lease's clock.
//!
//! At every change the rig is brought to a safe state before the next holder commands it: a
//! live run (a rig trial's too) is stopped — it decelerates along its path to standstill and
//! holds there — and the gains become the next holder's choice (`keep`, or the rig's
//! `defaults`; `serve --lease-gains` when they did not say). Then every client is told (the
//! `lease` frame). The lease's clock ticks once a second: leases past their time box or idle
//! limit pass on, warnings go out at 5 and 1 minute left; every two seconds the people are read
//! again from the store, and a removed or rotated person's lease passes on.

use super::lease::Change;
use super::state::AppState;
use crate::doc::wire::people::LeaseGains;
use crate::doc::wire::Frame;
use crate::store::AuditRow;
use controller::live::{Command, State};
use std::time::Duration;

/// Makes the rig safe for the next holder and tells everyone; returns the sentence the audit
/// trail keeps for the change.
pub async fn lease_changed(s: &AppState, c: &Change) -> String {
    let running = s
        .live
        .status()
        .is_some_and(|st| matches!(st.state, State::Running | State::Paused));
    if running {
        // A full command queue is retried (for up to half a second): the stop must reach
        // the loop.
        for _ in 0..100 {
            if s.live.send(Command::Stop).is_ok() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }
    let gains = c.gains.unwrap_or(s.cfg.lease_gains);
    if gains == LeaseGains::Defaults && !s.console.held_by_trial() {
        let defaults = controller::strategy::GainSet::defaults(s.kind());
        let _ = s
            .console
            .change_gains(|_| Ok::<_, super::console::QueueFull>(defaults));
    }
    s.broadcast(Frame::Lease(s.lease_doc()));
    let name = |n: &Option<String>| n.clone().unwrap_or_else(|| "nobody".into());
    format!(
        "lease {}: {} -> {}{}{}",
        c.why.name(),
        name(&c.from),
        name(&c.to),
        if running { "; the run was stopped" } else { "" },
        if gains == LeaseGains::Defaults {
            "; gains restored to the defaults"
        } else {
            "; gains kept"
        }
    )
}

/// A change the console made by itself, audited as `console`'s.
async fn by_console(s: &AppState, c: &Change) {
    let detail = lease_changed(s, c).await;
    s.audit(AuditRow {
        at_unix: super::audit::unix_now(),
        who: Some("console".into()),
        role: None,
        from: None,
        action: format!("lease.{}", c.why.name()),
        status: 200,
        detail,
    })
    .await;
}

/// The lease's clock and the people's reload, until the server stops.
pub async fn clock(s: AppState) {
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut n: u64 = 0;
    let mut pruned = tokio::time::Instant::now();
    s.prune_audit().await;
    while !s.stopping.load(std::sync::atomic::Ordering::Relaxed) {
        tick.tick().await;
        n += 1;
        if n.is_multiple_of(2) {
            reload_people(&s).await;
        }
        let t = s.lease.with(|b, now| b.tick(now));
        for c in &t.changes {
            by_console(&s, c).await;
        }
        if let Some((name, left_s)) = t.warning {
            s.broadcast(Frame::LeaseWarning { name, left_s });
        }
        if pruned.elapsed() >= super::audit::PRUNE_EVERY {
            pruned = tokio::time::Instant::now();
            s.prune_audit().await;
        }
    }
}

/// Reads the people again; a removed or rotated person's lease passes on.
pub async fn reload_people(s: &AppState) {
    match s.store.call(|st| st.users()).await {
        Ok(rows) => {
            for name in s.people.reload(&rows) {
                if let Some(c) = s.lease.with(|b, now| b.revoke(&name, now)) {
                    by_console(s, &c).await;
                }
            }
        }
        Err(e) => tracing::error!("the people could not be read from the store: {e}"),
    }
}
