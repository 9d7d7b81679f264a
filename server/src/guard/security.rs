//! Who may talk to the console: the `Host` a request names (the DNS-rebinding defence), the
//! browser `Origin`, the operator token, and the security headers of every response. The rules
//! only: the middleware that applies them to each request is `crate::edge::api::guard`.

use crate::error::ApiError;
use axum::http::{header, HeaderMap, HeaderValue, Method, StatusCode, Uri};
use axum::Router;
use sha2::{Digest, Sha256};
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};
use subtle::ConstantTimeEq;

/// The names, origins and token that decide access; built once when the server starts.
#[derive(Debug, Clone)]
pub struct Access {
    /// Host names (lower case, IPv6 in brackets, no port) a request may name.
    hosts: Vec<String>,
    /// Bound to every interface: any IP literal may be named (a rebinding page cannot name
    /// an IP literal: its requests carry its own domain name).
    any_ip: bool,
    /// The port we listen on: a same-origin page's origin has it.
    port: u16,
    /// Origins allowed besides our own (`--allow-origin`), exactly as given.
    origins: Vec<String>,
    /// SHA-256 of the operator token.
    token: Option<[u8; 32]>,
}

fn digest(text: &str) -> [u8; 32] {
    Sha256::digest(text.as_bytes()).into()
}

/// Splits `host[:port]` (IPv6 in brackets) into its lower-case host and its port; `None` when
/// it is not a well-formed host.
pub fn split_host(text: &str) -> Option<(String, Option<u16>)> {
    let (host, port) = if let Some(rest) = text.strip_prefix('[') {
        let (inside, after) = rest.split_once(']')?;
        inside.parse::<Ipv6Addr>().ok()?;
        let port = match after {
            "" => None,
            p => Some(p.strip_prefix(':')?.parse::<u16>().ok()?),
        };
        (format!("[{}]", inside.to_ascii_lowercase()), port)
    } else {
        let (h, port) = match text.rsplit_once(':') {
            Some((h, p)) => (h, Some(p.parse::<u16>().ok()?)),
            None => (text, None),
        };
        let h = h.strip_suffix('.').unwrap_or(h);
        let ok = !h.is_empty()
            && h.len() <= 253
            && h.bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'.' || b == b'-' || b == b'_');
        if !ok {
            return None;
        }
        (h.to_ascii_lowercase(), port)
    };
    Some((host, port))
}

/// How an address is written as a host name.
fn host_name(ip: IpAddr) -> String {
    match ip {
        IpAddr::V4(v4) => v4.to_string(),
        IpAddr::V6(v6) => format!("[{v6}]"),
    }
}

impl Access {
    /// The access rules of a server listening on `local`, with extra host names, extra
    /// origins and an operator token.
    pub fn new(
        local: SocketAddr,
        allow_host: &[String],
        allow_origin: &[String],
        token: Option<&str>,
    ) -> Access {
        let mut hosts: Vec<String> = ["localhost", "127.0.0.1", "[::1]"]
            .iter()
            .map(|h| h.to_string())
            .collect();
        if !local.ip().is_unspecified() {
            hosts.push(host_name(local.ip()));
        }
        for h in allow_host {
            if let Some((name, _)) = split_host(h.trim()) {
                hosts.push(name);
            }
        }
        Access {
            hosts,
            any_ip: local.ip().is_unspecified(),
            port: local.port(),
            origins: allow_origin.to_vec(),
            token: token.map(digest),
        }
    }

    /// Whether a request may name this host (without its port).
    fn host_ok(&self, host: &str) -> bool {
        if self.hosts.iter().any(|h| h == host) {
            return true;
        }
        self.any_ip
            && (host.parse::<Ipv4Addr>().is_ok()
                || host
                    .strip_prefix('[')
                    .and_then(|h| h.strip_suffix(']'))
                    .is_some_and(|h| h.parse::<Ipv6Addr>().is_ok()))
    }

    /// Checks the host a request names (its `Host` header, and the authority of an
    /// absolute-form target): 400 when there is none, 421 when it is not one of ours. Returns
    /// the host as named (with its port), for the page's `connect-src`.
    pub fn check_host(&self, uri: &Uri, headers: &HeaderMap) -> Result<String, ApiError> {
        let named = headers
            .get(header::HOST)
            .map(|v| v.to_str().unwrap_or("\u{0}").to_string())
            .or_else(|| uri.authority().map(|a| a.as_str().to_string()));
        let Some(named) = named else {
            return Err(ApiError::bad_request("the request names no Host"));
        };
        let mut all = vec![named.clone()];
        if let Some(a) = uri.authority() {
            all.push(a.as_str().to_string());
        }
        for h in &all {
            let ok = split_host(h).is_some_and(|(host, _)| self.host_ok(&host));
            if !ok {
                return Err(ApiError::new(
                    StatusCode::MISDIRECTED_REQUEST,
                    "unknown_host",
                    "this server does not answer to that host name; an operator may allow it with --allow-host",
                ));
            }
        }
        Ok(named.to_ascii_lowercase())
    }

    /// Whether a browser origin may use the console: one of `--allow-origin`, or an origin
    /// whose host is one of ours on our port. Never compared with the request's own `Host`.
    pub fn origin_ok(&self, origin: &str) -> bool {
        if self.origins.iter().any(|o| o == origin) {
            return true;
        }
        let Some((scheme, rest)) = origin.split_once("://") else {
            return false;
        };
        let default_port = match scheme {
            "http" => 80,
            "https" => 443,
            _ => return false,
        };
        split_host(rest).is_some_and(|(host, port)| {
            self.host_ok(&host) && port.unwrap_or(default_port) == self.port
        })
    }

    /// Whether the request may pass the origin check (no `Origin`: not a browser; the token
    /// decides).
    pub fn origin_allowed(&self, headers: &HeaderMap) -> bool {
        match headers.get(header::ORIGIN) {
            None => true,
            Some(v) => v.to_str().is_ok_and(|o| self.origin_ok(o)),
        }
    }

    /// Whether a token is needed at all.
    pub fn token_required(&self) -> bool {
        self.token.is_some()
    }

    /// Whether an `Authorization` header carries the operator token: `Bearer TOKEN`, the
    /// scheme in any case (RFC 9110). Compares SHA-256 digests in constant time, so neither
    /// the token's bytes nor its length show in the timing.
    pub fn token_ok(&self, auth: Option<&HeaderValue>) -> bool {
        let Some(want) = &self.token else {
            return true;
        };
        let given = auth
            .and_then(|v| v.to_str().ok())
            .map(str::trim)
            .and_then(|v| v.split_once([' ', '\t']))
            .filter(|(scheme, _)| scheme.eq_ignore_ascii_case("bearer"))
            .map(|(_, t)| t.trim())
            .filter(|t| !t.is_empty());
        let Some(given) = given else {
            return false;
        };
        bool::from(digest(given).ct_eq(want))
    }
}

/// Whether a method changes something (needs the token and counts against the rate limit).
pub fn mutating(method: &Method) -> bool {
    !matches!(*method, Method::GET | Method::HEAD | Method::OPTIONS)
}

/// The page's Content-Security-Policy: everything from its own origin only; no inline
/// scripts or styles, no frames, no plugins. `host` (already checked to be one of ours) names
/// the WebSocket's own origin for browsers whose `'self'` does not cover ws/wss.
pub fn csp(host: Option<&str>) -> String {
    let connect = match host {
        Some(h) => format!("connect-src 'self' ws://{h} wss://{h}"),
        None => "connect-src 'self'".to_string(),
    };
    format!(
        "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; \
         {connect}; object-src 'none'; base-uri 'self'; form-action 'self'; frame-ancestors 'none'"
    )
}

/// The headers every response carries, whatever answered it (tower-http's `SetResponseHeader`:
/// a well-kept layer rather than one more hand-written middleware): no MIME sniffing, no
/// framing, no referrer, and a CSP where the guard did not set one (its refusals).
pub fn headers<S: Clone + Send + Sync + 'static>(router: Router<S>) -> Router<S> {
    use tower_http::set_header::SetResponseHeaderLayer;
    router
        .layer(SetResponseHeaderLayer::overriding(
            header::X_CONTENT_TYPE_OPTIONS,
            HeaderValue::from_static("nosniff"),
        ))
        .layer(SetResponseHeaderLayer::overriding(
            header::X_FRAME_OPTIONS,
            HeaderValue::from_static("DENY"),
        ))
        .layer(SetResponseHeaderLayer::overriding(
            header::REFERRER_POLICY,
            HeaderValue::from_static("no-referrer"),
        ))
        .layer(SetResponseHeaderLayer::if_not_present(
            header::CONTENT_SECURITY_POLICY,
            HeaderValue::from_str(&csp(None))
                .unwrap_or(HeaderValue::from_static("default-src 'self'")),
        ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn access() -> Access {
        Access::new(
            "127.0.0.1:8080".parse().unwrap(),
            &["Demo.Example".to_string()],
            &["https://proxy.example".to_string()],
            Some("secret"),
        )
    }

    #[test]
    fn hosts_are_split_and_checked() {
        assert_eq!(
            split_host("LocalHost:80"),
            Some(("localhost".into(), Some(80)))
        );
        assert_eq!(split_host("[::1]:9"), Some(("[::1]".into(), Some(9))));
        assert_eq!(split_host("[::1"), None);
        assert_eq!(split_host("a b"), None);
        assert_eq!(split_host("h:99999"), None);
        assert_eq!(split_host("::1"), None);
        let a = access();
        assert!(a.host_ok("demo.example") && a.host_ok("localhost") && a.host_ok("[::1]"));
        assert!(!a.host_ok("10.0.0.1") && !a.host_ok("evil.example"));
        let any = Access::new("0.0.0.0:1".parse().unwrap(), &[], &[], None);
        assert!(any.host_ok("10.0.0.1") && any.host_ok("[fe80::1]") && !any.host_ok("x.example"));
    }

    #[test]
    fn origins_are_ours_on_our_port_or_allowed() {
        let a = access();
        assert!(a.origin_ok("http://localhost:8080"));
        assert!(a.origin_ok("http://demo.example:8080"));
        assert!(a.origin_ok("https://proxy.example"));
        assert!(!a.origin_ok("http://localhost:3000"));
        assert!(!a.origin_ok("http://evil.example:8080"));
        assert!(!a.origin_ok("null"));
        assert!(!a.origin_ok("ftp://localhost:8080"));
    }

    #[test]
    fn the_token_is_bearer_in_any_case_and_exact() {
        let a = access();
        let h = |s: &str| HeaderValue::from_str(s).unwrap();
        assert!(a.token_ok(Some(&h("Bearer secret"))));
        assert!(a.token_ok(Some(&h("bEaReR  secret "))));
        for bad in [
            "Bearer secre",
            "Bearer secrets",
            "Basic secret",
            "secret",
            "Bearer",
        ] {
            assert!(!a.token_ok(Some(&h(bad))), "{bad}");
        }
        assert!(!a.token_ok(None));
    }
}
