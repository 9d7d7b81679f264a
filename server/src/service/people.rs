//! Who a request is: a person's bearer token, their session cookie, the single operator token
//! (`--operator-token`), an open console's everyone, or an anonymous viewer.
//!
//! Tokens are 256-bit random strings (`labconsole users add`), so the store keeps their
//! SHA-256 and a request is looked up by its token's digest in a map: one hash per request,
//! no per-person comparison. A slow password hash (argon2) protects secrets people choose and
//! can guess; it adds nothing against a random 256-bit key and would let anyone make the
//! console burn tens of milliseconds of CPU per request. The people are read from the store
//! every two seconds, so `users add|remove|rotate` on a running console takes effect within
//! that; a removed or rotated person's sessions end then.
//!
//! Sessions live in memory only (a restart signs everyone out): the cookie carries a random
//! id, the map its SHA-256.

use super::lease::Person;
use crate::doc::wire::people::Role;
use crate::store::UserRow;
use crate::sync::lock;
use axum::http::{header, HeaderMap, HeaderValue};
use rand::Rng;
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, Instant};

/// The session cookie's name.
pub const COOKIE: &str = "labconsole_session";

/// How long a session lasts.
pub const SESSION_LENGTH: Duration = Duration::from_secs(12 * 3600);

/// The most sessions kept at once (the oldest goes first beyond it).
pub const MAX_SESSIONS: usize = 10_000;

/// The name the single operator token signs in as.
pub const OPERATOR: &str = "operator";

/// The name everyone has on an open console (loopback, no token, no people).
pub const LOCAL: &str = "local";

/// SHA-256 of a secret.
pub fn digest(text: &str) -> [u8; 32] {
    Sha256::digest(text.as_bytes()).into()
}

/// A new random token: 64 hexadecimal digits (256 bits).
pub fn new_token() -> String {
    let mut rng = rand::rng();
    (0..32)
        .map(|_| format!("{:02x}", rng.random::<u8>()))
        .collect()
}

/// How a request was identified.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Via {
    /// `Authorization: Bearer` with a person's token or the operator token.
    Token,
    /// The session cookie.
    Session,
    /// An open console: everyone is its operator.
    Open,
    /// Nobody in particular.
    Anonymous,
}

impl Via {
    /// The wire name.
    pub fn name(self) -> &'static str {
        match self {
            Via::Token => "token",
            Via::Session => "session",
            Via::Open => "open",
            Via::Anonymous => "anonymous",
        }
    }
}

/// Who made a request, and from where; put in the request's extensions by the guard.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Caller {
    /// The person (`None`: anonymous).
    pub person: Option<Person>,
    /// How they were identified.
    pub via: Via,
    /// The client's address.
    pub from: Option<IpAddr>,
}

impl Caller {
    /// The role (`None`: anonymous).
    pub fn role(&self) -> Option<Role> {
        self.person.as_ref().map(|p| p.role)
    }

    /// The name (`None`: anonymous).
    pub fn name(&self) -> Option<&str> {
        self.person.as_ref().map(|p| p.name.as_str())
    }
}

/// A credential was given and is wrong: the request is refused, never taken as anonymous.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("this token is not one of this console's; sign in again or ask an admin for a new one")]
pub struct BadToken;

#[derive(Debug, Clone)]
struct Session {
    person: Person,
    token: [u8; 32],
    ends: Instant,
}

/// People, their sessions and the operator token.
pub struct People {
    operator: Option<[u8; 32]>,
    /// By token digest: the person.
    users: RwLock<Arc<HashMap<[u8; 32], Person>>>,
    sessions: Mutex<HashMap<[u8; 32], Session>>,
    anonymous_viewers: bool,
    /// No token and no people: every request is the console's operator (loopback only).
    open_when_empty: bool,
}

impl People {
    /// People with the operator token `operator`; anonymous requests may watch when
    /// `anonymous_viewers`; `open` when the console may be used without any credential.
    pub fn new(operator: Option<&str>, anonymous_viewers: bool, open: bool) -> People {
        People {
            operator: operator.map(digest),
            users: RwLock::new(Arc::new(HashMap::new())),
            sessions: Mutex::new(HashMap::new()),
            anonymous_viewers,
            open_when_empty: open && operator.is_none(),
        }
    }

    fn users(&self) -> Arc<HashMap<[u8; 32], Person>> {
        self.users.read().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// Whether the console has people (then commanding the rig needs the lease).
    pub fn has_people(&self) -> bool {
        !self.users().is_empty()
    }

    /// Whether any credential exists (an operator token or people).
    pub fn credentials_exist(&self) -> bool {
        self.operator.is_some() || self.has_people()
    }

    /// Whether anonymous requests may watch.
    pub fn anonymous_viewers(&self) -> bool {
        self.anonymous_viewers || self.is_open()
    }

    /// Whether every request is the operator: no token, no people, and allowed.
    pub fn is_open(&self) -> bool {
        self.open_when_empty && !self.has_people()
    }

    /// Takes the people the store has now; returns the names that were removed or whose
    /// token changed (their sessions have ended; their lease should pass on).
    pub fn reload(&self, rows: &[UserRow]) -> Vec<String> {
        let fresh: HashMap<[u8; 32], Person> = rows
            .iter()
            .map(|u| {
                (
                    u.token_sha256,
                    Person {
                        name: u.name.clone(),
                        role: u.role,
                    },
                )
            })
            .collect();
        let old = self.users();
        let mut gone: Vec<String> = old
            .iter()
            .filter(|(k, p)| fresh.get(*k) != Some(p))
            .map(|(_, p)| p.name.clone())
            .collect();
        gone.sort();
        gone.dedup();
        lock(&self.sessions).retain(|_, s| fresh.get(&s.token) == Some(&s.person));
        *self.users.write().unwrap_or_else(|e| e.into_inner()) = Arc::new(fresh);
        gone
    }

    /// The person of a token (a person's or the operator's).
    pub fn by_token(&self, token: &str) -> Option<(Person, [u8; 32])> {
        let d = digest(token);
        if let Some(p) = self.users().get(&d) {
            return Some((p.clone(), d));
        }
        // The operator token's digest, compared in constant time (digests hide the length).
        let op = self.operator?;
        bool::from(subtle::ConstantTimeEq::ct_eq(&d[..], &op[..])).then(|| {
            (
                Person {
                    name: OPERATOR.into(),
                    role: Role::Admin,
                },
                d,
            )
        })
    }

    /// Who the request is. A wrong bearer token is an error; a stale cookie is ignored.
    pub fn caller(&self, headers: &HeaderMap, from: Option<IpAddr>) -> Result<Caller, BadToken> {
        let made = |person, via| Caller { person, via, from };
        if self.is_open() {
            // Everyone is the operator: a token sent to a console that has none means nothing.
            let local = Person {
                name: LOCAL.into(),
                role: Role::Admin,
            };
            return Ok(made(Some(local), Via::Open));
        }
        if let Some(auth) = headers.get(header::AUTHORIZATION) {
            let token = bearer(auth).ok_or(BadToken)?;
            let (person, _) = self.by_token(token).ok_or(BadToken)?;
            return Ok(made(Some(person), Via::Token));
        }
        if let Some(id) = cookie(headers) {
            let now = Instant::now();
            let mut sessions = lock(&self.sessions);
            let key = digest(id);
            match sessions.get(&key) {
                Some(s) if s.ends > now => return Ok(made(Some(s.person.clone()), Via::Session)),
                Some(_) => {
                    sessions.remove(&key);
                }
                None => {}
            }
        }
        Ok(made(None, Via::Anonymous))
    }

    /// Signs a token in: a new session for its person; returns the person and the cookie's id.
    pub fn sign_in(&self, token: &str) -> Option<(Person, String)> {
        let (person, token) = self.by_token(token)?;
        let id = new_token();
        let now = Instant::now();
        let mut sessions = lock(&self.sessions);
        if sessions.len() >= MAX_SESSIONS {
            sessions.retain(|_, s| s.ends > now);
        }
        if sessions.len() >= MAX_SESSIONS {
            if let Some(oldest) = sessions.iter().min_by_key(|(_, s)| s.ends).map(|(k, _)| *k) {
                sessions.remove(&oldest);
            }
        }
        sessions.insert(
            digest(&id),
            Session {
                person: person.clone(),
                token,
                ends: now + SESSION_LENGTH,
            },
        );
        Some((person, id))
    }

    /// Ends the request's session, if it has one.
    pub fn sign_out(&self, headers: &HeaderMap) {
        if let Some(id) = cookie(headers) {
            lock(&self.sessions).remove(&digest(id));
        }
    }
}

/// The token of `Authorization: Bearer TOKEN` (the scheme in any case, RFC 9110).
pub fn bearer(v: &HeaderValue) -> Option<&str> {
    v.to_str()
        .ok()
        .map(str::trim)
        .and_then(|v| v.split_once([' ', '\t']))
        .filter(|(scheme, _)| scheme.eq_ignore_ascii_case("bearer"))
        .map(|(_, t)| t.trim())
        .filter(|t| !t.is_empty())
}

/// The session cookie's value, if the request has one.
pub fn cookie(headers: &HeaderMap) -> Option<&str> {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|kv| kv.trim().split_once('='))
        .find(|(k, _)| *k == COOKIE)
        .map(|(_, v)| v.trim())
        .filter(|v| !v.is_empty() && v.len() <= 128)
}

/// The `Set-Cookie` of a new session (`Secure` under TLS), or of a signed-out one.
pub fn set_cookie(id: Option<&str>, secure: bool) -> String {
    let secure = if secure { "; Secure" } else { "" };
    match id {
        Some(id) => format!(
            "{COOKIE}={id}; Path=/; HttpOnly; SameSite=Strict; Max-Age={}{secure}",
            SESSION_LENGTH.as_secs()
        ),
        None => format!("{COOKIE}=; Path=/; HttpOnly; SameSite=Strict; Max-Age=0{secure}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(name: &str, role: Role, token: &str) -> UserRow {
        UserRow {
            name: name.into(),
            role,
            token_sha256: digest(token),
            since: String::new(),
        }
    }

    fn auth(v: &str) -> HeaderMap {
        let mut h = HeaderMap::new();
        h.insert(header::AUTHORIZATION, HeaderValue::from_str(v).unwrap());
        h
    }

    #[test]
    fn a_token_names_its_person_and_a_wrong_one_is_refused() {
        let p = People::new(Some("op-secret-0123456789"), true, false);
        p.reload(&[row("ada", Role::Operator, "ada-token")]);
        let c = p.caller(&auth("Bearer ada-token"), None).unwrap();
        assert_eq!((c.name(), c.via), (Some("ada"), Via::Token));
        let c = p
            .caller(&auth("bearer  op-secret-0123456789 "), None)
            .unwrap();
        assert_eq!((c.name(), c.role()), (Some(OPERATOR), Some(Role::Admin)));
        for bad in ["Bearer ada-toke", "Basic ada-token", "ada-token", "Bearer"] {
            assert_eq!(p.caller(&auth(bad), None), Err(BadToken), "{bad}");
        }
        assert_eq!(
            p.caller(&HeaderMap::new(), None).unwrap().via,
            Via::Anonymous
        );
    }

    #[test]
    fn sessions_follow_the_people_and_end_when_they_go() {
        let p = People::new(None, false, false);
        p.reload(&[row("ada", Role::Viewer, "t1")]);
        let (who, id) = p.sign_in("t1").unwrap();
        assert_eq!(who.role, Role::Viewer);
        assert!(p.sign_in("t2").is_none());
        let mut h = HeaderMap::new();
        h.insert(
            header::COOKIE,
            HeaderValue::from_str(&format!("a=b; {COOKIE}={id}")).unwrap(),
        );
        assert_eq!(p.caller(&h, None).unwrap().via, Via::Session);
        // Rotated: the old session ends, and the name is reported.
        assert_eq!(p.reload(&[row("ada", Role::Viewer, "t3")]), ["ada"]);
        assert_eq!(p.caller(&h, None).unwrap().via, Via::Anonymous);
        let (_, id) = p.sign_in("t3").unwrap();
        h.insert(
            header::COOKIE,
            HeaderValue::from_str(&format!("{COOKIE}={id}")).unwrap(),
        );
        p.sign_out(&h);
        assert_eq!(p.caller(&h, None).unwrap().via, Via::Anonymous);
    }

    #[test]
    fn an_open_console_closes_once_it_has_people() {
        let p = People::new(None, false, true);
        assert_eq!(p.caller(&HeaderMap::new(), None).unwrap().via, Via::Open);
        p.reload(&[row("ada", Role::Admin, "t")]);
        assert_eq!(
            p.caller(&HeaderMap::new(), None).unwrap().via,
            Via::Anonymous
        );
        assert!(!p.anonymous_viewers());
    }

    #[test]
    fn cookies_are_strict_and_secure_under_tls() {
        let c = set_cookie(Some("abc"), true);
        assert!(c.contains("HttpOnly") && c.contains("SameSite=Strict") && c.contains("Secure"));
        assert!(set_cookie(None, false).contains("Max-Age=0"));
    }
}
