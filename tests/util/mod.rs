//! Shared helpers of the integration tests: the real `labconsole` binary started on port 0, and
//! a small blocking HTTP/1.1 client (the server is real; the client needs no more than this).
#![allow(dead_code)]

pub mod figures;
pub mod rig;

use serde_json::Value;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// Timing-bound and CPU-hungry tests, kept apart. The suite is one binary, so its tests share two
/// cores; a test that measures deadlines (a real-time run, a stall, a timeout) takes
/// [`timing_bound`], one that loads both cores for a while (a browser, schemathesis, a sweep,
/// Slurm) takes [`cpu_hungry`]. Timing-bound tests run beside each other and beside any untagged
/// test, as they did when each file was its own binary; a CPU-hungry one runs alone among the
/// tagged ones. A test that failed and poisoned the lock does not stop the others.
static KEEP_APART: std::sync::RwLock<()> = std::sync::RwLock::new(());

/// A test's place in [`KEEP_APART`], held until it is dropped at the test's end (also across
/// the awaits of an async test: the lock orders whole tests, no task of a test waits for it).
pub enum KeptApart {
    /// Beside other timing-bound tests.
    Timing(#[allow(dead_code)] std::sync::RwLockReadGuard<'static, ()>),
    /// Alone among the tagged tests.
    Hungry(#[allow(dead_code)] std::sync::RwLockWriteGuard<'static, ()>),
}

/// See [`KEEP_APART`]: held for the whole of a test that measures time.
pub fn timing_bound() -> KeptApart {
    KeptApart::Timing(KEEP_APART.read().unwrap_or_else(|e| e.into_inner()))
}

/// See [`KEEP_APART`]: held for the whole of a test that loads the machine.
pub fn cpu_hungry() -> KeptApart {
    KeptApart::Hungry(KEEP_APART.write().unwrap_or_else(|e| e.into_inner()))
}

/// The operator token the test servers use.
pub const TOKEN: &str = "test-token";

/// A running server, stopped (SIGTERM, then kill) when dropped.
pub struct Server {
    pub child: Child,
    pub addr: String,
    pub db: PathBuf,
    pub _dir: Option<tempfile::TempDir>,
}

impl Server {
    /// Starts `labconsole serve` on a free port with a fresh store.
    pub fn start(rig: &str) -> Server {
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("trials.sqlite");
        let mut s = Server::start_with(rig, &db, &[]);
        s._dir = Some(dir);
        s
    }

    /// Starts `labconsole serve` on a free port with the store at `db`.
    pub fn start_with(rig: &str, db: &std::path::Path, extra: &[&str]) -> Server {
        let mut args = vec!["--operator-token", TOKEN];
        args.extend_from_slice(extra);
        Server::start_args(rig, db, &args)
    }

    /// Starts `labconsole serve` on a free port with the store at `db` and exactly these extra
    /// options (no operator token unless they give one).
    pub fn start_args(rig: &str, db: &std::path::Path, extra: &[&str]) -> Server {
        // The Foxglove endpoint's default port would be shared by every test server: off
        // unless a test asks for it.
        let foxglove: &[&str] = if extra.contains(&"--foxglove") {
            &[]
        } else {
            &["--foxglove", "off"]
        };
        let mut child = Command::new(env!("CARGO_BIN_EXE_labconsole"))
            .args(["serve", "--bind", "127.0.0.1:0", "--rig", rig])
            .arg("--db")
            .arg(db)
            .args(foxglove)
            .args(extra)
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("the server starts");
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        // `labconsole: RIG on PLANT at SCHEME://ADDR`: the address is after the last `://`.
        let addr = line
            .rsplit("://")
            .next()
            .filter(|_| line.contains("://"))
            .map(|s| s.trim().to_string())
            .unwrap_or_else(|| panic!("no address in `{line}`"));
        Server {
            child,
            addr,
            db: db.to_path_buf(),
            _dir: None,
        }
    }

    /// Stops the server gracefully (SIGTERM) and waits.
    pub fn stop(&mut self) {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        for _ in 0..100 {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// A request; returns (status, headers lower-cased, body).
    pub fn raw(
        &self,
        method: &str,
        path: &str,
        headers: &[(&str, &str)],
        body: &[u8],
    ) -> (u16, Vec<(String, String)>, Vec<u8>) {
        let mut req = format!(
            "{method} {path} HTTP/1.1\r\nHost: {}\r\nConnection: close\r\nContent-Length: {}\r\n",
            self.addr,
            body.len()
        )
        .into_bytes();
        for (k, v) in headers {
            req.extend_from_slice(format!("{k}: {v}\r\n").as_bytes());
        }
        req.extend_from_slice(b"\r\n");
        req.extend_from_slice(body);
        self.exchange(&req)
    }

    /// Sends these bytes as they are (a whole request, `Connection: close`) and reads the
    /// response; returns (status, headers lower-cased, body).
    pub fn exchange(&self, req: &[u8]) -> (u16, Vec<(String, String)>, Vec<u8>) {
        let mut s = TcpStream::connect(&self.addr).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
        s.write_all(req).unwrap();
        let mut buf = Vec::new();
        s.read_to_end(&mut buf).unwrap();
        parse_response(&buf)
    }

    /// A JSON request with the operator token; returns (status, JSON body or Null).
    pub fn call(&self, method: &str, path: &str, body: Option<Value>) -> (u16, Value) {
        self.call_as(method, path, body, Some(TOKEN))
    }

    /// A JSON request with an optional token.
    pub fn call_as(
        &self,
        method: &str,
        path: &str,
        body: Option<Value>,
        token: Option<&str>,
    ) -> (u16, Value) {
        let auth = token.map(|t| format!("Bearer {t}"));
        let mut h: Vec<(&str, &str)> = Vec::new();
        if let Some(a) = &auth {
            h.push(("Authorization", a));
        }
        let bytes = match &body {
            Some(b) => {
                h.push(("Content-Type", "application/json"));
                serde_json::to_vec(b).unwrap()
            }
            None => Vec::new(),
        };
        let (st, _, b) = self.raw(method, path, &h, &bytes);
        (st, serde_json::from_slice(&b).unwrap_or(Value::Null))
    }

    /// GET a JSON document (expects 200).
    pub fn get(&self, path: &str) -> Value {
        let (st, v) = self.call("GET", path, None);
        assert_eq!(st, 200, "GET {path}: {v}");
        v
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Parses an HTTP/1.1 response: (status, headers lower-cased, body, de-chunked).
pub fn parse_response(buf: &[u8]) -> (u16, Vec<(String, String)>, Vec<u8>) {
    let split = buf
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("a response head");
    let head = String::from_utf8_lossy(&buf[..split]).to_string();
    let mut lines = head.lines();
    let status: u16 = lines
        .next()
        .unwrap()
        .split_whitespace()
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    let hs: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_string()))
        .collect();
    let mut body = buf[split + 4..].to_vec();
    if hs
        .iter()
        .any(|(k, v)| k == "transfer-encoding" && v.contains("chunked"))
    {
        body = dechunk(&body);
    }
    (status, hs, body)
}

fn dechunk(b: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        let Some(end) = b[i..].windows(2).position(|w| w == b"\r\n") else {
            break;
        };
        let n =
            usize::from_str_radix(String::from_utf8_lossy(&b[i..i + end]).trim(), 16).unwrap_or(0);
        i += end + 2;
        if n == 0 {
            break;
        }
        out.extend_from_slice(&b[i..i + n]);
        i += n + 2;
    }
    out
}

/// Asserts the API's error shape and code.
/// Runs a command that prints one JSON document; fails the test with its stderr if it fails.
pub fn json_of(cmd: &mut Command) -> Value {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

pub fn assert_error(status: u16, body: &Value, want_status: u16, code: &str) {
    assert_eq!(status, want_status, "{body}");
    assert_eq!(body["error"]["code"], code, "{body}");
    assert!(
        body["error"]["message"]
            .as_str()
            .is_some_and(|m| !m.is_empty()),
        "{body}"
    );
}

/// Polls a trial until it is done or failed.
pub fn wait_trial(s: &Server, id: i64, secs: u64) -> Value {
    let t0 = std::time::Instant::now();
    loop {
        let t = s.get(&format!("/api/trials/{id}"));
        if ["done", "failed", "cancelled", "aborted"].contains(&t["state"].as_str().unwrap_or("")) {
            return t;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(secs),
            "trial {id} still {t}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Starts `cmd` (stdin and stdout closed, stderr piped) and reads the first line it prints on
/// its standard error, where the emulators and the C agent say where they listen.
pub fn first_line(mut cmd: Command) -> (Child, String) {
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the program starts");
    let mut line = String::new();
    BufReader::new(child.stderr.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    (child, line)
}

/// The `udp://HOST:PORT` address in a line an emulator printed.
pub fn udp_address(line: &str) -> std::net::SocketAddr {
    line.split("udp://")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|a| a.parse().ok())
        .unwrap_or_else(|| panic!("no address in `{line}`"))
}
