//! The connection loop: plain TCP or TLS (rustls), HTTP/1.1 with upgrades (WebSockets), caps
//! on open connections (in all, and per client address), a few connections kept for the
//! e-stop when the caps are reached, deadlines for request heads and for a client that reads
//! nothing of an answer (slow clients), and graceful shutdown.
//!
//! Written over hyper directly because `axum::serve` offers neither a header timeout nor TLS.

use crate::guard::limits::{Limits, PerAddress};
use axum::extract::ConnectInfo;
use axum::Router;
use hyper_util::rt::{TokioIo, TokioTimer};
use std::future::Future;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{watch, Semaphore};
use tower::ServiceExt;

/// Why the TLS certificate and key cannot serve.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    /// The certificate file cannot be read as PEM.
    #[error("--tls-cert {}: {why}", path.display())]
    Cert {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        why: rustls::pki_types::pem::Error,
    },
    /// A file that cannot be read as PEM at all.
    #[error("{option} {}: {why}", path.display())]
    File {
        /// The option.
        option: &'static str,
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        why: String,
    },
    /// The certificate file holds no certificate.
    #[error("--tls-cert {}: no certificate in the file", .0.display())]
    NoCert(std::path::PathBuf),
    /// The key file cannot be read as PEM.
    #[error("--tls-key {}: {why}", path.display())]
    Key {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        why: rustls::pki_types::pem::Error,
    },
    /// rustls refuses its protocol versions.
    #[error("TLS: {0}")]
    Protocols(rustls::Error),
    /// The certificate and key do not make a pair rustls takes.
    #[error("--tls-cert/--tls-key: {0}")]
    Pair(rustls::Error),
}

/// The largest PEM file read: a certificate chain or key is a few kilobytes.
const MAX_PEM: u64 = 1 << 20;

/// A PEM file's bytes: a regular file of at most [`MAX_PEM`] bytes (`/dev/zero` or a FIFO
/// would never end).
fn pem_file(path: &Path, option: &'static str) -> Result<Vec<u8>, TlsError> {
    use std::io::Read;
    let bad = |why: String| TlsError::File {
        option,
        path: path.to_path_buf(),
        why,
    };
    let meta = std::fs::metadata(path).map_err(|e| bad(e.to_string()))?;
    if !meta.is_file() {
        return Err(bad("not a regular file".into()));
    }
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(MAX_PEM + 1).read_to_end(&mut bytes))
        .map_err(|e| bad(e.to_string()))?;
    if bytes.len() as u64 > MAX_PEM {
        return Err(bad(format!(
            "larger than {MAX_PEM} bytes; a PEM file is a few kilobytes"
        )));
    }
    Ok(bytes)
}

/// Loads a PEM certificate chain and private key into a TLS acceptor (HTTP/1.1 over ALPN).
pub fn tls_acceptor(cert: &Path, key: &Path) -> Result<tokio_rustls::TlsAcceptor, TlsError> {
    use rustls::pki_types::pem::PemObject;
    use rustls::pki_types::{CertificateDer, PrivateKeyDer};
    let cert_pem = pem_file(cert, "--tls-cert")?;
    let key_pem = pem_file(key, "--tls-key")?;
    let certs = CertificateDer::pem_slice_iter(&cert_pem)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|why| TlsError::Cert {
            path: cert.to_path_buf(),
            why,
        })?;
    if certs.is_empty() {
        return Err(TlsError::NoCert(cert.to_path_buf()));
    }
    let key = PrivateKeyDer::from_pem_slice(&key_pem).map_err(|why| TlsError::Key {
        path: key.to_path_buf(),
        why,
    })?;
    // ring rather than aws-lc-rs: no C library to build with cmake on every machine. rustls
    // deprecates ring's provider for lacking post-quantum key exchange, which a lab console's
    // TLS does not need today.
    #[allow(deprecated)]
    let provider = rustls::crypto::ring::default_provider();
    let mut cfg = rustls::ServerConfig::builder_with_provider(Arc::new(provider))
        .with_safe_default_protocol_versions()
        .map_err(TlsError::Protocols)?
        .with_no_client_auth()
        .with_single_cert(certs, key)
        .map_err(TlsError::Pair)?;
    cfg.alpn_protocols = vec![b"http/1.1".to_vec()];
    Ok(tokio_rustls::TlsAcceptor::from(Arc::new(cfg)))
}

/// The answer to a connection over the cap (plain HTTP only), in the API's error shape.
fn over_capacity() -> Vec<u8> {
    let body = r#"{"error":{"code":"too_many_connections","message":"the server has as many connections as it takes; try again shortly"}}"#;
    format!(
        "HTTP/1.1 503 Service Unavailable\r\ncontent-type: application/json\r\ncontent-length: {}\r\nretry-after: 1\r\nconnection: close\r\n\r\n{body}",
        body.len()
    )
    .into_bytes()
}

/// Tells a connection over the cap so (when a lingering slot is free), then closes it; the
/// request is read and dropped first, so the close does not reset the answer away.
fn refuse(mut tcp: TcpStream, lingering: &Arc<Semaphore>) {
    let Ok(slot) = lingering.clone().try_acquire_owned() else {
        return;
    };
    tokio::spawn(async move {
        let _slot = slot;
        let _ = tokio::time::timeout(Duration::from_secs(2), async {
            let _ = tcp.write_all(&over_capacity()).await;
            let _ = tcp.shutdown().await;
            let mut sink = [0u8; 1024];
            loop {
                match tokio::io::AsyncReadExt::read(&mut tcp, &mut sink).await {
                    Ok(0) | Err(_) => break,
                    Ok(_) => {}
                }
            }
        })
        .await;
    });
}

/// How a connection is served.
#[derive(Clone, Copy)]
struct Terms {
    header_timeout: Duration,
    stall: Duration,
    /// A connection past the caps, kept for the e-stop: it serves `POST /api/estop` only, one
    /// request, with a short deadline for its head.
    estop_only: bool,
}

/// The answer of an e-stop-only connection to anything but the e-stop.
fn estop_only_refusal() -> axum::response::Response {
    use axum::response::IntoResponse;
    let mut r = crate::error::ApiError::new(
        axum::http::StatusCode::SERVICE_UNAVAILABLE,
        "too_many_connections",
        "the server has as many connections as it takes (from this address, or in all); only \
         the e-stop is served now; try again shortly",
    )
    .into_response();
    r.headers_mut().insert(
        axum::http::header::RETRY_AFTER,
        axum::http::HeaderValue::from(1),
    );
    r
}

async fn connection<I>(
    io: I,
    peer: SocketAddr,
    app: Router,
    terms: Terms,
    stop: watch::Receiver<bool>,
) where
    I: AsyncRead + AsyncWrite + Unpin + Send + 'static,
{
    let estop_only = terms.estop_only;
    let svc = tower::service_fn(move |mut req: axum::http::Request<hyper::body::Incoming>| {
        req.extensions_mut().insert(ConnectInfo(peer));
        let app = app.clone();
        async move {
            let estop =
                req.method() == axum::http::Method::POST && req.uri().path() == "/api/estop";
            if estop_only && !estop {
                return Ok::<_, std::convert::Infallible>(estop_only_refusal());
            }
            app.oneshot(req).await
        }
    });
    let svc = hyper_util::service::TowerToHyperService::new(svc);
    let mut builder = hyper::server::conn::http1::Builder::new();
    let head = if estop_only {
        terms.header_timeout.min(Duration::from_secs(2))
    } else {
        terms.header_timeout
    };
    builder
        .timer(TokioTimer::new())
        .header_read_timeout(head)
        .keep_alive(!estop_only);
    let io = super::stall::Stall::new(io, terms.stall);
    let conn = builder
        .serve_connection(TokioIo::new(io), svc)
        .with_upgrades();
    tokio::pin!(conn);
    tokio::select! {
        _ = conn.as_mut() => {}
        _ = stopped(stop) => {
            conn.as_mut().graceful_shutdown();
            let _ = conn.await;
        }
    }
}

/// Resolves once the server stops.
async fn stopped(mut stop: watch::Receiver<bool>) {
    let _ = stop.wait_for(|s| *s).await.map(|_| ());
}

/// Serves `app` on `listener` until `shutdown` resolves; then lets open requests finish (at
/// most 5 s).
pub async fn serve(
    listener: TcpListener,
    app: Router,
    tls: Option<tokio_rustls::TlsAcceptor>,
    limits: &Limits,
    shutdown: impl Future<Output = ()> + Send + 'static,
) {
    let slots = limits.max_connections.max(1);
    let conns = Arc::new(Semaphore::new(slots));
    let estop_slots = Arc::new(Semaphore::new(limits.estop_connections));
    let per_address = PerAddress::new(limits.max_connections_per_address);
    let lingering = Arc::new(Semaphore::new(64));
    let terms = Terms {
        header_timeout: limits.header_read_timeout,
        // Never shorter than a WebSocket's send timeout: an upgraded connection is closed by
        // its own rule, with a reason, first.
        stall: limits.write_stall_timeout.max(limits.ws_send_timeout),
        estop_only: false,
    };
    let (stop_tx, stop_rx) = watch::channel(false);
    tokio::pin!(shutdown);
    loop {
        let (tcp, peer) = tokio::select! {
            r = listener.accept() => match r {
                Ok(c) => c,
                Err(e) => {
                    // Out of descriptors or a reset before accept: wait a little, go on.
                    tracing::debug!("accept: {e}");
                    tokio::time::sleep(Duration::from_millis(20)).await;
                    continue;
                }
            },
            _ = &mut shutdown => break,
        };
        let _ = tcp.set_nodelay(true);
        // A small send buffer per connection: a client that stops reading fills it quickly, so
        // its WebSocket send blocks soon (and the client is closed) instead of parking
        // megabytes in the kernel.
        let _ = socket2::SockRef::from(&tcp).set_send_buffer_size(128 * 1024);
        // A slot in all and one of the address's, or else one of the e-stop's; or else the
        // connection is told so (plain HTTP) and closed.
        let address = per_address.take(peer.ip());
        let permit = match (&address, conns.clone().try_acquire_owned()) {
            (Some(_), Ok(p)) => Some(p),
            _ => None,
        };
        let mut terms = terms;
        let permit = match permit {
            Some(p) => p,
            None => match estop_slots.clone().try_acquire_owned() {
                Ok(p) => {
                    terms.estop_only = true;
                    p
                }
                Err(_) => {
                    if tls.is_none() {
                        refuse(tcp, &lingering);
                    }
                    continue;
                }
            },
        };
        let (app, tls, stop) = (app.clone(), tls.clone(), stop_rx.clone());
        tokio::spawn(async move {
            let _held = (permit, address);
            match tls {
                None => connection(tcp, peer, app, terms, stop).await,
                Some(acceptor) => {
                    // The handshake gets the same deadline as a request head.
                    match tokio::time::timeout(terms.header_timeout, acceptor.accept(tcp)).await {
                        Ok(Ok(io)) => connection(io, peer, app, terms, stop).await,
                        Ok(Err(e)) => tracing::debug!("TLS handshake with {peer}: {e}"),
                        Err(_) => tracing::debug!("TLS handshake with {peer} timed out"),
                    }
                }
            }
        });
    }
    drop(listener);
    let _ = stop_tx.send(true);
    let _ = tokio::time::timeout(Duration::from_secs(5), conns.acquire_many(slots as u32)).await;
}
