//! TLS against the real server on port 0 (HTTPS and WSS with a certificate made in the test),
//! the warning of a non-loopback bind without TLS, and bad network options at start-up.

use crate::util;

use futures_util::StreamExt;
use serde_json::Value;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::sync::Arc;
use std::time::Duration;
use util::{parse_response, Server};

fn header<'a>(h: &'a [(String, String)], name: &str) -> Option<&'a str> {
    h.iter().find(|(k, _)| k == name).map(|(_, v)| v.as_str())
}

fn tls_files(dir: &std::path::Path) -> (String, String, Vec<u8>) {
    let c = rcgen::generate_simple_self_signed(vec!["localhost".to_string()]).unwrap();
    let (cert, key) = (dir.join("cert.pem"), dir.join("key.pem"));
    std::fs::write(&cert, c.cert.pem()).unwrap();
    std::fs::write(&key, c.signing_key.serialize_pem()).unwrap();
    (
        cert.to_str().unwrap().to_string(),
        key.to_str().unwrap().to_string(),
        c.cert.der().to_vec(),
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_serves_https_and_wss() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let dir = tempfile::tempdir().unwrap();
    let (cert, key, der) = tls_files(dir.path());
    let s = Server::start_with(
        "mapaman",
        &dir.path().join("db.sqlite"),
        &["--tls-cert", &cert, "--tls-key", &key],
    );
    let port: u16 = s.addr.rsplit(':').next().unwrap().parse().unwrap();
    let mut roots = rustls::RootCertStore::empty();
    roots
        .add(rustls::pki_types::CertificateDer::from(der))
        .unwrap();
    // ring, as the server (no C library to build); its lack of post-quantum key exchange is
    // why rustls deprecates it, and no matter for this test.
    #[allow(deprecated)]
    let provider = rustls::crypto::ring::default_provider();
    let cfg = rustls::ClientConfig::builder_with_provider(Arc::new(provider))
        .with_safe_default_protocol_versions()
        .unwrap()
        .with_root_certificates(roots)
        .with_no_client_auth();
    let tls = tokio_rustls::TlsConnector::from(Arc::new(cfg));
    let connect = || async {
        let tcp = tokio::net::TcpStream::connect(("127.0.0.1", port))
            .await
            .unwrap();
        let name = rustls::pki_types::ServerName::try_from("localhost").unwrap();
        tls.connect(name, tcp).await.unwrap()
    };
    let mut c = connect().await;
    c.write_all(
        format!("GET /api/health HTTP/1.1\r\nHost: localhost:{port}\r\nConnection: close\r\n\r\n")
            .as_bytes(),
    )
    .await
    .unwrap();
    let mut buf = Vec::new();
    let _ = c.read_to_end(&mut buf).await;
    let (st, h, body) = parse_response(&buf);
    assert_eq!(st, 200, "{}", String::from_utf8_lossy(&body));
    assert_eq!(header(&h, "x-frame-options"), Some("DENY"));
    let (mut ws, _) =
        tokio_tungstenite::client_async(format!("wss://localhost:{port}/ws"), connect().await)
            .await
            .unwrap();
    let m = ws.next().await.unwrap().unwrap();
    let hello: Value = serde_json::from_str(m.to_text().unwrap()).unwrap();
    assert_eq!(hello["type"], "hello");
    // Plain HTTP on the TLS port gets no answer.
    let plain = tokio::task::block_in_place(|| {
        let mut c = TcpStream::connect(&s.addr).unwrap();
        c.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        let _ = c.write_all(b"GET /api/health HTTP/1.1\r\nHost: localhost\r\n\r\n");
        let mut buf = Vec::new();
        let _ = c.read_to_end(&mut buf);
        buf
    });
    assert!(!String::from_utf8_lossy(&plain).contains("200 OK"));
}

#[test]
fn a_non_loopback_bind_without_tls_warns() {
    let dir = tempfile::tempdir().unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_labconsole"))
        // At least 16 characters: a console beyond loopback refuses a shorter token.
        .args([
            "serve",
            "--bind",
            "0.0.0.0:0",
            "--operator-token",
            "a-token-long-enough",
        ])
        .arg("--db")
        .arg(dir.path().join("db.sqlite"))
        .env("RUST_LOG", "warn")
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(child.stdout.take().unwrap()),
        &mut line,
    )
    .unwrap();
    assert!(line.contains("http://"), "{line}");
    let _ = child.kill();
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("WARNING") && err.contains("--tls-cert"),
        "{err}"
    );
}

#[test]
fn bad_network_options_are_usage_errors() {
    let dir = tempfile::tempdir().unwrap();
    let junk = dir.path().join("junk.pem");
    std::fs::write(&junk, "not a certificate\n").unwrap();
    let junk = junk.to_str().unwrap();
    for (args, names) in [
        (vec!["--allow-host", "demo.example:80"], "--allow-host"),
        (vec!["--allow-host", "a b"], "--allow-host"),
        (vec!["--tls-cert", junk], "--tls-key"),
        (vec!["--tls-cert", junk, "--tls-key", junk], "--tls-cert"),
        (vec!["--max-ws-clients", "0"], "--max-ws-clients"),
        (vec!["--max-connections", "0"], "--max-connections"),
        (
            vec!["--operator-token", "x", "--operator-token-file", junk],
            "--operator-token-file",
        ),
    ] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_labconsole"))
            .args(["serve", "--bind", "127.0.0.1:0"])
            .args(&args)
            .arg("--db")
            .arg(dir.path().join("x.sqlite"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(names), "{args:?}: {err}");
    }
}
