//! People and the control lease on the wire: a person's role, who is signed in
//! (`GET /api/session`), the lease (`GET /api/lease`, the `lease` frame), the audit trail
//! (`GET /api/audit`) and what `labconsole users` prints.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// What a person may do. Ordered: an admin may do all an operator may, an operator all a
/// viewer may.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, ToSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Watches: status, telemetry, trials, figures; may latch the e-stop.
    Viewer,
    /// Commands the rig while holding the lease; runs trials, uploads, tunes.
    Operator,
    /// An operator who may also force the lease, read the audit trail and manage people.
    Admin,
}

impl Role {
    /// The wire name.
    pub fn name(self) -> &'static str {
        match self {
            Role::Viewer => "viewer",
            Role::Operator => "operator",
            Role::Admin => "admin",
        }
    }

    /// The role of a wire name.
    pub fn from_name(name: &str) -> Option<Role> {
        [Role::Viewer, Role::Operator, Role::Admin]
            .into_iter()
            .find(|r| r.name() == name)
    }
}

/// `GET /api/session`, and what signing in answers: who the request is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SessionDoc {
    /// The person's name (`null`: anonymous).
    pub name: Option<String>,
    /// Their role (`null`: anonymous; anonymous viewers may watch where the console allows).
    pub role: Option<Role>,
    /// How the request was identified: `token` (a bearer token), `session` (the sign-in
    /// cookie), `open` (a console without tokens, on loopback: everyone is its operator) or
    /// `anonymous`.
    pub via: &'static str,
    /// Whether this console has people (`labconsole users`): then commanding the rig needs
    /// the lease.
    pub lease_required: bool,
}

/// `POST /api/session`: a person's token, exchanged for a session cookie.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SignIn {
    /// The token `labconsole users add` (or `rotate`) printed.
    pub token: String,
}

/// The lease's holder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct LeaseHolder {
    /// Their name.
    pub name: String,
    /// Their role.
    pub role: Role,
    /// When they took the lease (RFC 3339).
    pub since: String,
    /// Seconds until the lease's time box ends.
    pub expires_in_s: f64,
    /// Seconds until the lease is released for want of a sign of life from the holder.
    pub idle_in_s: f64,
}

/// A person waiting for the lease.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct LeaseWaiting {
    /// Their name.
    pub name: String,
    /// When they asked (RFC 3339).
    pub since: String,
}

/// `GET /api/lease`, what every lease route answers, and the `lease` frame's body.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"holder": {"name": "ada", "role": "operator",
    "since": "2026-12-25T09:00:00Z", "expires_in_s": 812.0, "idle_in_s": 57.0},
    "queue": [{"name": "ben", "since": "2026-12-25T09:03:10Z"}], "length_s": 900.0,
    "idle_s": 60.0, "required": true}))]
pub struct LeaseDoc {
    /// Who holds the lease (`null`: nobody).
    pub holder: Option<LeaseHolder>,
    /// Who waits, first first.
    pub queue: Vec<LeaseWaiting>,
    /// A lease's length, s (`serve --lease-s`).
    pub length_s: f64,
    /// The idle limit, s (`serve --lease-idle-s`).
    pub idle_s: f64,
    /// Whether commanding the rig needs the lease (a console with people); a single-operator
    /// console keeps the lease routes but does not require them.
    pub required: bool,
}

/// `POST /api/lease`'s optional body: what the gains become when the lease comes to you.
#[derive(Debug, Clone, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct LeaseAsk {
    /// `keep` (the last holder's gains stay) or `defaults` (the rig's defaults); absent: the
    /// console's `--lease-gains`.
    pub gains: Option<LeaseGains>,
}

/// What the gains become at a change of holder.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum LeaseGains {
    /// The gains stay as the last holder left them.
    Keep,
    /// The rig's default gains.
    Defaults,
}

/// `POST /api/lease/handoff`.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct HandOff {
    /// The person in the queue who takes the lease.
    pub to: String,
}

/// `POST /api/lease/force` (admin).
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Force {
    /// Who gets the lease (a person of this console); `null`: nobody (the queue's first is
    /// then offered it, as at a release).
    pub to: Option<String>,
}

/// One row of the audit trail.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct AuditEntry {
    /// Its id (the order of the trail).
    pub id: i64,
    /// When (RFC 3339, milliseconds).
    pub at: String,
    /// Who (`null`: anonymous; `console` for what the console did by itself, a lease that
    /// expired, say).
    pub who: Option<String>,
    /// Their role then.
    pub role: Option<Role>,
    /// From where: the client's address (`null` for the console's own actions).
    pub from: Option<String>,
    /// What: `gains`, `strategy`, `run.start`, `lease.take`, `sign_in`, ... (docs/API.md).
    pub action: String,
    /// The answer's status (200, 409, ...).
    pub status: u16,
    /// The details: the gains' diff, the run's trajectory, a refusal's code and sentence.
    pub detail: String,
}

/// `GET /api/audit`: a page of the trail, newest first.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct AuditPage {
    /// The rows.
    pub entries: Vec<AuditEntry>,
    /// The cursor of the next (older) page (`null`: this is the last).
    pub next: Option<String>,
}

/// What `labconsole users add|rotate --json` prints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NewToken {
    /// The person.
    pub name: String,
    /// Their role.
    pub role: Role,
    /// The token, shown this once (the store keeps only its SHA-256).
    pub token: String,
    /// A link that signs them in (the token rides in the fragment, which no server sees).
    pub sign_in_url: String,
}

/// One person of `labconsole users list --json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PersonDoc {
    /// The name.
    pub name: String,
    /// The role.
    pub role: Role,
    /// When added or last rotated (RFC 3339).
    pub since: String,
}
