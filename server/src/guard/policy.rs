//! Who may do what: each route's need (watch, stop, operate, administer; with the lease or
//! not), and each mutation's name in the audit trail. The rules only; the guard
//! (`crate::edge::api::guard`) applies them with the caller and the lease.

use axum::http::Method;

/// What a request needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Need {
    /// Nothing: the page's files, health, signing in and out.
    Open,
    /// To watch: signed in, or an anonymous viewer where the console allows them.
    Watch,
    /// The e-stop: whoever may watch may stop the rig. No lease, no rate limit.
    Estop,
    /// An operator (or admin); with `lease`, the holder of the lease where it is required.
    Operate {
        /// Whether the lease is needed.
        lease: bool,
    },
    /// An admin.
    Admin,
}

/// Whether a method changes something.
pub fn mutating(method: &Method) -> bool {
    !matches!(*method, Method::GET | Method::HEAD | Method::OPTIONS)
}

/// The need of `method` on `path`.
pub fn need(method: &Method, path: &str) -> Need {
    let api = path == "/ws" || path == "/metrics" || path.starts_with("/api/");
    match path {
        "/api/health" | "/api/session" => return Need::Open,
        "/api/estop" if *method == Method::POST => return Need::Estop,
        "/api/audit" | "/api/audit.csv" | "/api/audit.jsonl" | "/api/lease/force" => {
            return Need::Admin
        }
        // The operator token's probe: as strict as a mutation.
        "/api/auth" => return Need::Operate { lease: false },
        _ => {}
    }
    if !api {
        return Need::Open;
    }
    if !mutating(method) {
        return Need::Watch;
    }
    Need::Operate {
        lease: !(path == "/api/lease" || path.starts_with("/api/lease/")),
    }
}

/// The audit trail's name of a mutation on a route (its matched template); `None` for a
/// request that changes nothing.
pub fn action(method: &Method, route: &str) -> Option<&'static str> {
    if !mutating(method) {
        return None;
    }
    let del = *method == Method::DELETE;
    Some(match route {
        "/api/gains" => "gains",
        "/api/strategy" => "strategy",
        "/api/run" => "run.start",
        "/api/run/stop" => "run.stop",
        "/api/run/pause" => "run.pause",
        "/api/run/resume" => "run.resume",
        "/api/estop" => "estop",
        "/api/reset" => "reset",
        "/api/trials" => "trial",
        "/api/trials/{id}" if del => "trial.delete",
        "/api/trials/{id}/cancel" => "trial.cancel",
        "/api/trajectories" => "upload",
        "/api/trajectories/{name}" if del => "upload.delete",
        "/api/faults" if del => "fault.clear",
        "/api/faults" => "fault",
        "/api/tunes" => "tune",
        "/api/tunes/{id}" if del => "tune.delete",
        "/api/runs/{run}/recording" if del => "recording.delete",
        "/api/lease" if del => "lease.leave",
        "/api/lease" => "lease.ask",
        "/api/lease/handoff" => "lease.handoff",
        "/api/lease/force" => "lease.force",
        "/api/session" if del => "sign_out",
        "/api/session" => "sign_in",
        _ if route.starts_with("/api/identify") => "identify",
        _ => "request",
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_route_has_its_need() {
        let (get, post, put, del) = (Method::GET, Method::POST, Method::PUT, Method::DELETE);
        assert_eq!(need(&get, "/"), Need::Open);
        assert_eq!(need(&get, "/app.js"), Need::Open);
        assert_eq!(need(&get, "/api/health"), Need::Open);
        assert_eq!(need(&post, "/api/session"), Need::Open);
        assert_eq!(need(&get, "/api/status"), Need::Watch);
        assert_eq!(need(&get, "/ws"), Need::Watch);
        assert_eq!(need(&get, "/metrics"), Need::Watch);
        assert_eq!(need(&post, "/api/estop"), Need::Estop);
        assert_eq!(need(&get, "/api/audit.csv"), Need::Admin);
        assert_eq!(need(&post, "/api/lease/force"), Need::Admin);
        assert_eq!(need(&post, "/api/lease"), Need::Operate { lease: false });
        assert_eq!(
            need(&post, "/api/lease/handoff"),
            Need::Operate { lease: false }
        );
        assert_eq!(need(&put, "/api/gains"), Need::Operate { lease: true });
        assert_eq!(need(&del, "/api/trials/3"), Need::Operate { lease: true });
        // A mutation on a path that is no route still needs an operator: a 404 is no oracle.
        assert_eq!(need(&post, "/api/nothing"), Need::Operate { lease: true });
    }

    #[test]
    fn mutations_have_names_and_reads_none() {
        assert_eq!(action(&Method::PUT, "/api/gains"), Some("gains"));
        assert_eq!(action(&Method::DELETE, "/api/lease"), Some("lease.leave"));
        assert_eq!(action(&Method::POST, "/api/lease"), Some("lease.ask"));
        assert_eq!(
            action(&Method::POST, "/api/identify/frequency"),
            Some("identify")
        );
        assert_eq!(action(&Method::GET, "/api/gains"), None);
    }
}
