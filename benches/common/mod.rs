//! What the benchmarks share: their options from the environment and one HTTP/1.1 request on a
//! connection of its own (the benchmarks measure the server, so the client stays minimal: no
//! pool, no keep-alive, the whole answer read before the next request).

// Each benchmark uses some of these.
#![allow(dead_code)]

use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// A numeric option from the environment, or its default.
pub fn env(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// One request on its own connection (with `Authorization: Bearer TOKEN` when a token is
/// given); the status and the body's bytes, read to the end.
pub async fn request(
    addr: &str,
    method: &str,
    path: &str,
    token: Option<&str>,
    body: &str,
) -> (u16, Vec<u8>) {
    let mut s = tokio::net::TcpStream::connect(addr).await.expect("connect");
    let auth = token.map_or(String::new(), |t| format!("Authorization: Bearer {t}\r\n"));
    let req = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n{auth}\
         Content-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
    s.write_all(req.as_bytes()).await.expect("write");
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).await.expect("read");
    let split = buf
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .map_or(buf.len(), |i| i + 4);
    let head = String::from_utf8_lossy(&buf[..split]);
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    (status, buf.split_off(split))
}

/// A small body as JSON (null if it is not).
pub fn json(body: &[u8]) -> serde_json::Value {
    serde_json::from_slice(body).unwrap_or(serde_json::Value::Null)
}

/// A server in this process, on a loopback port of its own; [`Served::stop`] ends it.
pub struct Served {
    /// Its `HOST:PORT`.
    pub addr: String,
    stop: tokio::sync::oneshot::Sender<()>,
    task: tokio::task::JoinHandle<()>,
}

/// Starts the server of `cfg` (its `bind` is a loopback port 0) and gives it half a second to
/// come up (its control thread's first report).
pub async fn serve(cfg: server::Config) -> Served {
    let listener = tokio::net::TcpListener::bind(cfg.bind).await.expect("bind");
    let addr = listener.local_addr().expect("addr").to_string();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(async move {
        let _ = server::serve(cfg, listener, async {
            let _ = stopped.await;
        })
        .await;
    });
    tokio::time::sleep(std::time::Duration::from_millis(500)).await;
    Served { addr, stop, task }
}

impl Served {
    /// Stops the server and waits for it to finish.
    pub async fn stop(self) {
        let _ = self.stop.send(());
        let _ = self.task.await;
    }
}
