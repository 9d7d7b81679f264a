//! The connection loop: plain TCP or TLS (rustls), HTTP/1.1 with upgrades (WebSockets), a cap
//! on open connections, a deadline for request heads (slow clients), and graceful shutdown.
//!
//! Written over hyper directly because `axum::serve` offers neither a header timeout nor TLS.

use crate::guard::limits::Limits;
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

/// Loads a PEM certificate chain and private key into a TLS acceptor (HTTP/1.1 over ALPN).
pub fn tls_acceptor(cert: &Path, key: &Path) -> Result<tokio_rustls::TlsAcceptor, TlsError> {
    use rustls::pki_types::pem::PemObject;
    use rustls::pki_types::{CertificateDer, PrivateKeyDer};
    let certs = CertificateDer::pem_file_iter(cert)
        .and_then(|it| it.collect::<Result<Vec<_>, _>>())
        .map_err(|why| TlsError::Cert {
            path: cert.to_path_buf(),
            why,
        })?;
    if certs.is_empty() {
        return Err(TlsError::NoCert(cert.to_path_buf()));
    }
    let key = PrivateKeyDer::from_pem_file(key).map_err(|why| TlsError::Key {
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

async fn connection<I>(
    io: I,
    peer: SocketAddr,
    app: Router,
    header_timeout: Duration,
    stop: watch::Receiver<bool>,
) where
    I: AsyncRead + AsyncWrite + Unpin + Send + 'static,
{
    let svc = app.map_request(move |mut req: axum::http::Request<hyper::body::Incoming>| {
        req.extensions_mut().insert(ConnectInfo(peer));
        req
    });
    let svc = hyper_util::service::TowerToHyperService::new(svc);
    let mut builder = hyper::server::conn::http1::Builder::new();
    builder
        .timer(TokioTimer::new())
        .header_read_timeout(header_timeout)
        .keep_alive(true);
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
    let lingering = Arc::new(Semaphore::new(64));
    let header_timeout = limits.header_read_timeout;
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
        let Ok(permit) = conns.clone().try_acquire_owned() else {
            if tls.is_none() {
                refuse(tcp, &lingering);
            }
            continue;
        };
        let (app, tls, stop) = (app.clone(), tls.clone(), stop_rx.clone());
        tokio::spawn(async move {
            let _permit = permit;
            match tls {
                None => connection(tcp, peer, app, header_timeout, stop).await,
                Some(acceptor) => {
                    // The handshake gets the same deadline as a request head.
                    match tokio::time::timeout(header_timeout, acceptor.accept(tcp)).await {
                        Ok(Ok(io)) => connection(io, peer, app, header_timeout, stop).await,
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
