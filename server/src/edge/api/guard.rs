//! The access middleware in front of every route: `crate::guard::security`'s rules (the host,
//! the origin), who the caller is (`crate::service::people`), what the route needs
//! (`crate::guard::policy`) and the lease, `crate::guard::limits`' rate limit; then the audit
//! trail's row for every mutation, allowed or refused.

use crate::error::{ApiError, AuditNote, Refusal};
use crate::guard::policy::{self, Need};
use crate::guard::security::csp;
use crate::service::people::Caller;
use crate::service::state::AppState;
use crate::store::AuditRow;
use axum::extract::{ConnectInfo, MatchedPath, Request, State};
use axum::http::{header, HeaderValue, Method, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::net::SocketAddr;

/// The access middleware, in order: the host (421), the origin (403), CORS preflights, the
/// rate limit of mutating requests and sign-ins (429, never the e-stop), the caller (401 for a
/// wrong token), the route's need (401, 403) and the lease (409); then CORS and the page's
/// CSP on the answer, and the audit row.
pub async fn guard(State(s): State<AppState>, req: Request, next: Next) -> Response {
    let host = match s.access.check_host(req.uri(), req.headers()) {
        Ok(h) => h,
        Err(e) => return e.into_response(),
    };
    let origin = req.headers().get(header::ORIGIN).cloned();
    if !s.access.origin_allowed(req.headers()) {
        return ApiError::new(
            StatusCode::FORBIDDEN,
            "forbidden_origin",
            "this origin may not use the console",
        )
        .into_response();
    }
    let method = req.method().clone();
    if method == Method::OPTIONS {
        let mut r = StatusCode::NO_CONTENT.into_response();
        finish(&mut r, origin.as_ref(), &host);
        return r;
    }
    let path = req.uri().path().to_string();
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| path.clone(), |m| m.as_str().to_string());
    let peer = req
        .extensions()
        .get::<ConnectInfo<SocketAddr>>()
        .map(|c| c.0.ip());
    let need = policy::need(&method, &path);
    let limited = (policy::mutating(&method) && need != Need::Estop)
        || path == "/api/auth"
        || path == "/api/session";
    if limited {
        if let Some(ip) = peer {
            if let Err(r) = s.rate.check(ip) {
                return r;
            }
        }
    }
    let caller = s.people.caller(req.headers(), peer);
    let mut r = match caller
        .as_ref()
        .map_err(|e| ApiError::new(StatusCode::UNAUTHORIZED, "unauthorized", e))
    {
        Err(e) => e.into_response(),
        Ok(c) => match allowed(&s, c, need) {
            Err(e) => e.into_response(),
            Ok(()) => {
                if let Some(name) = c.name() {
                    s.lease.with(|b, now| b.touch(name, now));
                }
                let mut req = req;
                req.extensions_mut().insert(c.clone());
                next.run(req).await
            }
        },
    };
    finish(&mut r, origin.as_ref(), &host);
    if let Some(action) = policy::action(&method, &route) {
        // A sign-in's row names who signed in (the handler says), not the anonymous request.
        let caller = r
            .extensions()
            .get::<Caller>()
            .cloned()
            .or(caller.ok())
            .unwrap_or(Caller {
                person: None,
                via: crate::service::people::Via::Anonymous,
                from: peer,
            });
        let row = audit_row(&caller, action, &path, &r);
        s.audit(row).await;
    }
    r
}

/// Whether `c` may command the rig now (as `PUT /api/gains` needs): the Foxglove endpoint's
/// parameter sets go through this too.
pub(crate) fn may_command(s: &AppState, c: &Caller) -> Result<(), ApiError> {
    allowed(s, c, Need::Operate { lease: true })
}

/// Whether `c` may make a request that needs `need`.
fn allowed(s: &AppState, c: &Caller, need: Need) -> Result<(), ApiError> {
    use crate::doc::wire::people::Role;
    let watch = c.person.is_some() || s.people.anonymous_viewers();
    let sign_in = || {
        ApiError::new(
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            "sign in first: this console needs a person's token (Authorization: Bearer TOKEN, \
             or the sign-in link `labconsole users add` printed)",
        )
    };
    let forbidden = |what: &str| {
        ApiError::new(
            StatusCode::FORBIDDEN,
            "forbidden",
            format!("{what}; ask an admin for another role"),
        )
    };
    match need {
        Need::Open => Ok(()),
        Need::Watch | Need::Estop if watch => Ok(()),
        Need::Watch | Need::Estop => Err(sign_in()),
        Need::Admin => match c.role() {
            Some(Role::Admin) => Ok(()),
            Some(r) => Err(forbidden(&format!(
                "this needs an admin; you are {}",
                r.name()
            ))),
            None => Err(sign_in()),
        },
        Need::Operate { lease } => {
            let Some(p) = &c.person else {
                return Err(if s.people.credentials_exist() {
                    ApiError::new(
                        StatusCode::UNAUTHORIZED,
                        "unauthorized",
                        "this request needs a token: Authorization: Bearer TOKEN (the operator \
                         token, or a person's)",
                    )
                } else {
                    sign_in()
                });
            };
            if p.role < Role::Operator {
                return Err(forbidden(
                    "a viewer may watch and stop the rig, not command it",
                ));
            }
            if lease && s.people.has_people() && !s.lease.with(|b, _| b.holds(&p.name)) {
                let holder = s.lease.with(|b, _| b.holder().map(str::to_string));
                let who = match holder {
                    Some(h) => format!("`{h}` holds it"),
                    None => "nobody holds it: take it with POST /api/lease".to_string(),
                };
                return Err(ApiError::conflict(
                    "lease_required",
                    format!("commanding the rig needs the control lease; {who}"),
                ));
            }
            Ok(())
        }
    }
}

/// The audit row of a mutation: who, from where, what, its status and details (the
/// handler's note, or the refusal's code and sentence). A request the rate limit refused is
/// not written (it is counted in `/metrics`): a flood must not fill the trail.
fn audit_row(c: &Caller, action: &'static str, path: &str, r: &Response) -> AuditRow {
    let detail = match (
        r.extensions().get::<AuditNote>(),
        r.extensions().get::<Refusal>(),
    ) {
        (Some(n), _) => format!("{path}: {}", n.0),
        (None, Some(e)) => format!("{path}: {}: {}", e.code, e.message),
        (None, None) => path.to_string(),
    };
    AuditRow {
        at_unix: crate::service::audit::unix_now(),
        who: c.name().map(str::to_string),
        role: c.role(),
        from: c.from.map(|ip| ip.to_string()),
        action: action.to_string(),
        status: r.status().as_u16(),
        detail,
    }
}

/// CORS for an allowed origin, and the CSP naming our own WebSocket origin.
fn finish(r: &mut Response, origin: Option<&HeaderValue>, host: &str) {
    let h = r.headers_mut();
    if let Ok(v) = HeaderValue::from_str(&csp(Some(host))) {
        h.insert(header::CONTENT_SECURITY_POLICY, v);
    }
    if let Some(o) = origin {
        h.insert(header::ACCESS_CONTROL_ALLOW_ORIGIN, o.clone());
        h.insert(
            header::ACCESS_CONTROL_ALLOW_HEADERS,
            HeaderValue::from_static("authorization, content-type"),
        );
        h.insert(
            header::ACCESS_CONTROL_ALLOW_METHODS,
            HeaderValue::from_static("GET, POST, PUT, DELETE, OPTIONS"),
        );
        h.insert(header::VARY, HeaderValue::from_static("origin"));
    }
}
