//! The audit trail: one row per mutation (allowed or refused), sign-in, and lease change, kept
//! `--audit-keep-days` (rows older are pruned at start-up and every hour). Rows are written
//! through the store's writer on the blocking pool; the request that caused one waits for it,
//! so a row is never lost to a full queue.

use super::state::Inner;
use crate::store::AuditRow;

/// Seconds since the Unix epoch now.
pub fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// How often old rows are pruned.
pub const PRUNE_EVERY: std::time::Duration = std::time::Duration::from_secs(3600);

impl Inner {
    /// Appends a row to the trail. A store that fails is logged (the request it records has
    /// already been answered).
    pub async fn audit(&self, row: AuditRow) {
        let r = self.store.call(move |st| st.audit(&row).map(|_| ())).await;
        if let Err(e) = r {
            tracing::error!("the audit trail could not be written: {e}");
        }
    }

    /// Deletes the rows older than the configured keep time.
    pub async fn prune_audit(&self) {
        let before = unix_now() - f64::from(self.cfg.audit_keep_days) * 86_400.0;
        if let Err(e) = self.store.call(move |st| st.prune_audit(before)).await {
            tracing::error!("the audit trail could not be pruned: {e}");
        }
    }
}

/// One row of the CSV export: the fields quoted by the `csv` crate.
pub fn csv_header() -> [&'static str; 8] {
    [
        "id", "at", "who", "role", "from", "action", "status", "detail",
    ]
}

/// A text cell of the CSV export: one that a spreadsheet would read as a formula (`=`, `+`,
/// `-`, `@`, a tab or a carriage return first) gets a leading `'`, as OWASP advises.
pub fn cell(text: &str) -> String {
    match text.chars().next() {
        Some('=' | '+' | '-' | '@' | '\t' | '\r') => format!("'{text}"),
        _ => text.to_string(),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn formula_cells_are_defused() {
        assert_eq!(super::cell("=HYPERLINK(1)"), "'=HYPERLINK(1)");
        assert_eq!(super::cell("/api/gains: kp"), "/api/gains: kp");
    }
}
