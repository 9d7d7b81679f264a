//! Who may talk to the console: the `Host` a request names (the DNS-rebinding defence), the
//! browser `Origin`, and the security headers of every response. The rules only: the
//! middleware that applies them to each request is `crate::edge::api::guard`; who the caller
//! is, `crate::service::people`; what they may do, `super::policy`.

use crate::error::ApiError;
use axum::http::{header, HeaderMap, HeaderValue, StatusCode, Uri};
use axum::Router;
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};

/// A secret (a token): shown by `Debug` as `[redacted]`, so no log or panic message prints it.
#[derive(Clone, PartialEq, Eq)]
pub struct Secret(String);

impl Secret {
    /// Wraps a secret.
    pub fn new(text: impl Into<String>) -> Secret {
        Secret(text.into())
    }

    /// The secret itself, for the one place that needs it.
    pub fn expose(&self) -> &str {
        &self.0
    }
}

impl std::fmt::Debug for Secret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("[redacted]")
    }
}

/// The names and origins that decide access; built once when the server starts.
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
    /// The access rules of a server listening on `local`, with extra host names and extra
    /// origins.
    pub fn new(local: SocketAddr, allow_host: &[String], allow_origin: &[String]) -> Access {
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
        }
    }

    /// Whether a request may name this host (without its port).
    fn host_ok(&self, host: &str) -> bool {
        if self.hosts.iter().any(|h| h == host) {
            return true;
        }
        self.any_ip && is_ip_literal(host)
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
    /// whose host is one of our names on our port. An IP-literal origin passes only when it is
    /// the address the request was sent to (`reached`, its checked `Host`) on a console bound
    /// to every interface: a page served by this console, however it was reached (a LAN
    /// address, a NAT's public one). A page served from any other address at our port — another
    /// machine's — does not, though its requests name one of our IP literals as their Host.
    pub fn origin_ok(&self, origin: &str, reached: Option<&str>) -> bool {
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
        let Some((host, port)) = split_host(rest) else {
            return false;
        };
        if port.unwrap_or(default_port) != self.port {
            return false;
        }
        if self.hosts.contains(&host) {
            return true;
        }
        let reached = reached.and_then(split_host).map(|(h, _)| h);
        self.any_ip && is_ip_literal(&host) && reached.as_deref() == Some(host.as_str())
    }

    /// Whether the request may pass the origin check (no `Origin`: not a browser; the
    /// credentials decide).
    pub fn origin_allowed(&self, headers: &HeaderMap) -> bool {
        let reached = headers.get(header::HOST).and_then(|v| v.to_str().ok());
        match headers.get(header::ORIGIN) {
            None => true,
            Some(v) => v.to_str().is_ok_and(|o| self.origin_ok(o, reached)),
        }
    }
}

/// Whether a host (as [`split_host`] gives it) is an IP address.
fn is_ip_literal(host: &str) -> bool {
    host.parse::<Ipv4Addr>().is_ok()
        || host
            .strip_prefix('[')
            .and_then(|h| h.strip_suffix(']'))
            .is_some_and(|h| h.parse::<Ipv6Addr>().is_ok())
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
        let any = Access::new("0.0.0.0:1".parse().unwrap(), &[], &[]);
        assert!(any.host_ok("10.0.0.1") && any.host_ok("[fe80::1]") && !any.host_ok("x.example"));
    }

    #[test]
    fn origins_are_ours_on_our_port_or_allowed() {
        let a = access();
        assert!(a.origin_ok("http://localhost:8080", None));
        assert!(a.origin_ok("http://demo.example:8080", None));
        assert!(a.origin_ok("https://proxy.example", None));
        assert!(!a.origin_ok("http://localhost:3000", None));
        assert!(!a.origin_ok("http://evil.example:8080", None));
        assert!(!a.origin_ok("null", None));
        assert!(!a.origin_ok("ftp://localhost:8080", None));
    }

    #[test]
    fn on_every_interface_an_ip_origin_must_be_the_address_reached() {
        let any = Access::new("0.0.0.0:8080".parse().unwrap(), &[], &[]);
        // Our own page, reached at a LAN address.
        assert!(any.origin_ok("http://10.0.0.5:8080", Some("10.0.0.5:8080")));
        assert!(any.origin_ok("http://[fd00::5]:8080", Some("[fd00::5]:8080")));
        // Another machine's page at our port, sending to us: refused.
        assert!(!any.origin_ok("http://10.0.0.66:8080", Some("10.0.0.5:8080")));
        assert!(!any.origin_ok("http://10.0.0.66:8080", None));
        assert!(!any.origin_ok("http://10.0.0.5:9999", Some("10.0.0.5:8080")));
        // Loopback is always ours.
        assert!(any.origin_ok("http://127.0.0.1:8080", Some("10.0.0.5:8080")));
    }

    #[test]
    fn a_secret_never_shows_in_debug() {
        let s = Secret::new("hunter2-hunter2-hunter2");
        assert_eq!(format!("{s:?}"), "[redacted]");
        assert_eq!(s.expose(), "hunter2-hunter2-hunter2");
    }
}
