//! Signing in (`/api/session`), the control lease (`/api/lease`, its hand-off and an admin's
//! force) and the audit trail (`/api/audit`, as JSON pages, CSV or JSON Lines).

use super::ApiResult;
use crate::doc::wire::people::{
    AuditEntry, AuditPage, Force, HandOff, LeaseAsk, LeaseDoc, SessionDoc, SignIn,
};
use crate::error::{ApiError, AuditNote, Json, Query};
use crate::service::lease::{Asked, Person};
use crate::service::people::{set_cookie, Caller, Via};
use crate::service::state::AppState;
use crate::store::AuditQuery;
use axum::extract::State;
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Extension;
use axum::Json as Answer;
use serde::Deserialize;

fn session_doc(s: &AppState, c: &Caller) -> SessionDoc {
    SessionDoc {
        name: c.name().map(str::to_string),
        role: c.role(),
        via: c.via.name(),
        lease_required: s.people.has_people(),
    }
}

#[utoipa::path(get, path = "/api/session", responses((status = 200, description = "Who this request is: name, role, how identified", body = SessionDoc)))]
/// Who the request is.
pub async fn get_session(
    State(s): State<AppState>,
    Extension(c): Extension<Caller>,
) -> Answer<SessionDoc> {
    Answer(session_doc(&s, &c))
}

#[utoipa::path(post, path = "/api/session", request_body = SignIn,
    responses((status = 200, description = "Signed in: a session cookie (HttpOnly, SameSite=Strict, Secure under TLS, 12 h) and who you are", body = SessionDoc),
              (status = 401, description = "Not a token of this console (`unauthorized`)", body = Object)))]
/// Exchanges a person's token for a session cookie.
pub async fn sign_in(
    State(s): State<AppState>,
    Extension(c): Extension<Caller>,
    Json(body): Json<SignIn>,
) -> ApiResult<Response> {
    let Some((person, id)) = s.people.sign_in(body.token.trim()) else {
        return Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            "this token is not one of this console's; ask an admin for a sign-in link",
        ));
    };
    let doc = SessionDoc {
        name: Some(person.name.clone()),
        role: Some(person.role),
        via: Via::Session.name(),
        lease_required: s.people.has_people(),
    };
    let cookie = set_cookie(Some(&id), s.cfg.tls.is_some());
    let mut r = ([(header::SET_COOKIE, cookie)], axum::Json(doc)).into_response();
    r.extensions_mut().insert(AuditNote(format!(
        "{} signed in as {}{}",
        person.name,
        person.role.name(),
        c.name()
            .map(|n| format!(" (the request was {n}'s)"))
            .unwrap_or_default()
    )));
    // The audit row names the person who signed in, not the anonymous request.
    r.extensions_mut().insert(Caller {
        person: Some(person),
        via: Via::Session,
        from: c.from,
    });
    Ok(r)
}

#[utoipa::path(delete, path = "/api/session", responses((status = 200, description = "Signed out: the cookie cleared", body = SessionDoc)))]
/// Ends the request's session.
pub async fn sign_out(State(s): State<AppState>, headers: HeaderMap) -> Response {
    s.people.sign_out(&headers);
    let doc = SessionDoc {
        name: None,
        role: None,
        via: Via::Anonymous.name(),
        lease_required: s.people.has_people(),
    };
    let cookie = set_cookie(None, s.cfg.tls.is_some());
    ([(header::SET_COOKIE, cookie)], axum::Json(doc)).into_response()
}

#[utoipa::path(get, path = "/api/lease", responses((status = 200, description = "The holder (null: free), the queue, the lease's length and idle limit", body = LeaseDoc)))]
/// The lease.
pub async fn get_lease(State(s): State<AppState>) -> Answer<LeaseDoc> {
    Answer(s.lease_doc())
}

fn person(c: &Caller) -> ApiResult<Person> {
    c.person
        .clone()
        .ok_or_else(|| ApiError::new(StatusCode::UNAUTHORIZED, "unauthorized", "sign in first"))
}

fn noted(status: StatusCode, doc: LeaseDoc, note: String) -> Response {
    let mut r = (status, axum::Json(doc)).into_response();
    r.extensions_mut().insert(AuditNote(note));
    r
}

#[utoipa::path(post, path = "/api/lease", request_body(content = Option<LeaseAsk>, description = "Optional: what the gains become when the lease comes to you"),
    responses((status = 200, description = "The lease is yours (it was free, or you held it)", body = LeaseDoc),
              (status = 202, description = "Queued: the lease comes to you when the holder releases, hands over or times out", body = LeaseDoc),
              (status = 403, description = "A viewer may not command the rig (`forbidden`)", body = Object)))]
/// Asks for the lease: takes it when free, queues otherwise.
pub async fn ask_lease(
    State(s): State<AppState>,
    Extension(c): Extension<Caller>,
    body: axum::body::Bytes,
) -> ApiResult<Response> {
    let p = person(&c)?;
    // The body is optional: none, or a `LeaseAsk`.
    let gains = if body.iter().all(u8::is_ascii_whitespace) {
        None
    } else {
        serde_json::from_slice::<LeaseAsk>(&body)
            .map_err(|e| {
                ApiError::invalid(
                    "invalid_body",
                    format!("the body is not a lease request: {e}"),
                )
            })?
            .gains
    };
    let asked = s
        .lease
        .with(|b, now| b.ask(p, gains, now))
        .map_err(|e| ApiError::new(StatusCode::TOO_MANY_REQUESTS, e.code(), e))?;
    Ok(match asked {
        Asked::Granted(change) => {
            let note = crate::service::control::lease_changed(&s, &change).await;
            noted(StatusCode::OK, s.lease_doc(), note)
        }
        Asked::Holding => noted(StatusCode::OK, s.lease_doc(), "already the holder".into()),
        Asked::Queued(place) => {
            let doc = s.lease_doc();
            s.broadcast(crate::doc::wire::Frame::Lease(doc.clone()));
            noted(
                StatusCode::ACCEPTED,
                doc,
                format!("queued at place {place}"),
            )
        }
    })
}

#[utoipa::path(delete, path = "/api/lease", responses((status = 200, description = "Released (the queue's first gets it) or left the queue", body = LeaseDoc),
    (status = 409, description = "Neither holding nor queued (`not_queued`)", body = Object)))]
/// Releases the lease, or leaves its queue.
pub async fn leave_lease(
    State(s): State<AppState>,
    Extension(c): Extension<Caller>,
) -> ApiResult<Response> {
    let p = person(&c)?;
    match s.lease.with(|b, now| b.leave(&p.name, now)) {
        None => Err(ApiError::conflict(
            "not_queued",
            "you neither hold the lease nor wait for it",
        )),
        Some(Some(change)) => {
            let note = crate::service::control::lease_changed(&s, &change).await;
            Ok(noted(StatusCode::OK, s.lease_doc(), note))
        }
        Some(None) => {
            let doc = s.lease_doc();
            s.broadcast(crate::doc::wire::Frame::Lease(doc.clone()));
            Ok(noted(StatusCode::OK, doc, "left the queue".into()))
        }
    }
}

#[utoipa::path(post, path = "/api/lease/handoff", request_body = HandOff,
    responses((status = 200, description = "Handed over: the rig was made safe and `to` holds the lease", body = LeaseDoc),
              (status = 409, description = "You do not hold the lease (`lease_required`), or `to` is not queued (`not_queued`)", body = Object)))]
/// The holder hands the lease to someone in the queue (who asked: request → accept).
pub async fn hand_off(
    State(s): State<AppState>,
    Extension(c): Extension<Caller>,
    Json(body): Json<HandOff>,
) -> ApiResult<Response> {
    let p = person(&c)?;
    let change = s
        .lease
        .with(|b, now| b.hand_off(&p.name, &body.to, now))
        .map_err(|e| ApiError::conflict(e.code(), e))?;
    let note = crate::service::control::lease_changed(&s, &change).await;
    Ok(noted(StatusCode::OK, s.lease_doc(), note))
}

#[utoipa::path(post, path = "/api/lease/force", request_body = Force,
    responses((status = 200, description = "Forced: the rig was made safe and `to` holds the lease (null: the queue's first, or nobody)", body = LeaseDoc),
              (status = 403, description = "Not an admin (`forbidden`)", body = Object),
              (status = 422, description = "`to` is no person of this console (`unknown_person`)", body = Object)))]
/// An admin gives the lease to anyone, or takes it from its holder.
pub async fn force_lease(
    State(s): State<AppState>,
    Extension(c): Extension<Caller>,
    Json(body): Json<Force>,
) -> ApiResult<Response> {
    let to = match body.to {
        None => None,
        Some(name) => Some(known_person(&s, &c, &name).await?),
    };
    let change = s.lease.with(|b, now| b.force(to, now));
    let note = crate::service::control::lease_changed(&s, &change).await;
    Ok(noted(StatusCode::OK, s.lease_doc(), note))
}

/// A person of this console by name (the caller themselves included, as the operator token's
/// or an open console's person).
async fn known_person(s: &AppState, c: &Caller, name: &str) -> ApiResult<Person> {
    if let Some(p) = c.person.as_ref().filter(|p| p.name == name) {
        return Ok(p.clone());
    }
    let owned = name.to_string();
    let row = s.store.call(move |st| st.user(&owned)).await?;
    let row = row.ok_or_else(|| {
        ApiError::invalid(
            "unknown_person",
            format!(
                "`{}` is no person of this console (labconsole users list)",
                trajectories::quote(name)
            ),
        )
    })?;
    Ok(Person {
        name: row.name,
        role: row.role,
    })
}

/// `GET /api/audit?who=&action=&since=&limit=&cursor=`.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
pub struct AuditParams {
    /// Only this person's rows.
    pub who: Option<String>,
    /// Only this action (`gains`), or family (`lease` for `lease.take`, `lease.expire`, ...).
    pub action: Option<String>,
    /// Only rows at or after this time (RFC 3339).
    pub since: Option<String>,
    /// Rows per page (1..=1000, default 100; the exports: up to 100000, default all).
    pub limit: Option<u32>,
    /// The `next` of the previous page.
    pub cursor: Option<String>,
}

impl AuditParams {
    fn query(self, default: usize, max: usize) -> ApiResult<AuditQuery> {
        let bad = |m: String| ApiError::invalid("invalid_query", m);
        let limit = match self.limit {
            None => default,
            Some(n) if (1..=max as u32).contains(&n) => n as usize,
            Some(_) => return Err(bad(format!("limit must be between 1 and {max}"))),
        };
        if let Some(a) = &self.action {
            if a.is_empty()
                || a.len() > 40
                || !a
                    .bytes()
                    .all(|b| b.is_ascii_lowercase() || b == b'.' || b == b'_')
            {
                return Err(bad(
                    "action takes an action's name, like gains or lease".into()
                ));
            }
        }
        if self
            .who
            .as_ref()
            .is_some_and(|w| w.is_empty() || w.len() > 64)
        {
            return Err(bad("who takes a person's name".into()));
        }
        let since = match &self.since {
            None => None,
            Some(t) => Some(
                humantime::parse_rfc3339_weak(t)
                    .map_err(|_| {
                        bad(format!(
                            "since takes an RFC 3339 time like 2026-12-25T09:00:00Z, not `{}`",
                            trajectories::quote(t)
                        ))
                    })?
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0.0, |d| d.as_secs_f64()),
            ),
        };
        let before = match &self.cursor {
            None => None,
            Some(c) => Some(
                c.parse::<i64>()
                    .ok()
                    .filter(|n| *n > 0)
                    .ok_or_else(|| bad("cursor takes the `next` of the previous page".into()))?,
            ),
        };
        Ok(AuditQuery {
            who: self.who,
            action: self.action,
            since,
            before,
            limit,
        })
    }
}

#[utoipa::path(get, path = "/api/audit", params(AuditParams),
    responses((status = 200, description = "A page of the audit trail, newest first, and the cursor of the next (older) page", body = AuditPage),
              (status = 403, description = "Not an admin (`forbidden`)", body = Object),
              (status = 422, description = "A parameter out of range (`invalid_query`)", body = Object)))]
/// The audit trail (admin).
pub async fn audit(
    State(s): State<AppState>,
    Query(p): Query<AuditParams>,
) -> ApiResult<Answer<AuditPage>> {
    let q = p.query(100, 1000)?;
    let limit = q.limit;
    let entries = s.store.call(move |st| st.audit_rows(&q)).await?;
    let next = (entries.len() == limit)
        .then(|| entries.last().map(|e| e.id.to_string()))
        .flatten();
    Ok(Answer(AuditPage { entries, next }))
}

async fn export(s: &AppState, p: AuditParams) -> ApiResult<Vec<AuditEntry>> {
    let q = p.query(100_000, 100_000)?;
    Ok(s.store.call(move |st| st.audit_rows(&q)).await?)
}

#[utoipa::path(get, path = "/api/audit.csv", params(AuditParams),
    responses((status = 200, description = "The audit trail as CSV (a header, then newest first)", content_type = "text/csv", body = String),
              (status = 422, description = "A parameter out of range (`invalid_query`)", body = Object)))]
/// The audit trail as CSV (admin).
pub async fn audit_csv(
    State(s): State<AppState>,
    Query(p): Query<AuditParams>,
) -> ApiResult<Response> {
    let rows = export(&s, p).await?;
    let mut w = csv::Writer::from_writer(Vec::new());
    let csv_err = |e: csv::Error| ApiError::internal(format!("the CSV could not be written: {e}"));
    w.write_record(crate::service::audit::csv_header())
        .map_err(csv_err)?;
    for e in &rows {
        w.write_record([
            e.id.to_string(),
            e.at.clone(),
            e.who.clone().unwrap_or_default(),
            e.role.map(|r| r.name().to_string()).unwrap_or_default(),
            e.from.clone().unwrap_or_default(),
            e.action.clone(),
            e.status.to_string(),
            // A leading formula character is quoted away for spreadsheets.
            crate::service::audit::cell(&e.detail),
        ])
        .map_err(csv_err)?;
    }
    let body = w
        .into_inner()
        .map_err(|e| ApiError::internal(e.to_string()))?;
    Ok((
        [
            (header::CONTENT_TYPE, "text/csv; charset=utf-8"),
            (
                header::CONTENT_DISPOSITION,
                "attachment; filename=\"audit.csv\"",
            ),
        ],
        body,
    )
        .into_response())
}

#[utoipa::path(get, path = "/api/audit.jsonl", params(AuditParams),
    responses((status = 200, description = "The audit trail as JSON Lines, one entry per line, newest first", content_type = "application/jsonl", body = String),
              (status = 422, description = "A parameter out of range (`invalid_query`)", body = Object)))]
/// The audit trail as JSON Lines (admin).
pub async fn audit_jsonl(
    State(s): State<AppState>,
    Query(p): Query<AuditParams>,
) -> ApiResult<Response> {
    let rows = export(&s, p).await?;
    let mut body = String::new();
    for e in &rows {
        body.push_str(&serde_json::to_string(e).map_err(|e| ApiError::internal(e.to_string()))?);
        body.push('\n');
    }
    Ok((
        [
            (header::CONTENT_TYPE, "application/jsonl"),
            (
                header::CONTENT_DISPOSITION,
                "attachment; filename=\"audit.jsonl\"",
            ),
        ],
        body,
    )
        .into_response())
}
