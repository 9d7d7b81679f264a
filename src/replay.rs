//! `labconsole trial --from-trial FILE|URL`: a stored trial run again on the simulated plant.
//! The trial's document (`GET /api/trials/{id}`) records everything its result depends on —
//! rig, trajectory, strategies, repeats, seed, control rate, effective gains and the overrides —
//! so the same experiment rebuilt from it reproduces the metrics bit for bit.

use crate::args::{usage, CliError};
use controller::experiment::{build_spec, Experiment, ExperimentInput};
use controller::rig::RigKind;
use controller::strategy::GainSet;
use serde_json::Value;
use std::io::{Read, Write};
use std::time::Duration;

/// Largest trial document read, bytes.
const MAX_DOC: u64 = 64 << 20;

/// The experiment of the stored trial at `src` (a file, or an `http://` URL).
pub fn experiment(src: &str) -> Result<Experiment, CliError> {
    let text = match src.strip_prefix("http://") {
        Some(rest) => fetch(rest).map_err(|e| usage(format!("--from-trial {src}: {e}")))?,
        None => {
            let f = std::fs::File::open(src)
                .map_err(|e| usage(format!("--from-trial {src}: cannot read it ({e})")))?;
            let mut s = String::new();
            f.take(MAX_DOC)
                .read_to_string(&mut s)
                .map_err(|e| usage(format!("--from-trial {src}: cannot read it ({e})")))?;
            s
        }
    };
    let doc: Value = serde_json::from_str(&text)
        .map_err(|e| usage(format!("--from-trial {src}: not a trial document ({e})")))?;
    from_request(doc.get("request").unwrap_or(&doc))
        .map_err(|e| usage(format!("--from-trial {src}: {e}")))
}

fn from_request(req: &Value) -> Result<Experiment, String> {
    let field = |k: &str| {
        req.get(k)
            .ok_or_else(|| format!("the trial's request has no `{k}`"))
    };
    let rig = field("rig")?.as_str().ok_or("`rig` is not a name")?;
    let kind = RigKind::from_name(rig).ok_or_else(|| format!("unknown rig `{rig}`"))?;
    let traj_name = field("trajectory")?
        .as_str()
        .ok_or("`trajectory` is not a spec")?;
    let (spec, traj) = build_spec(kind, traj_name).map_err(|e| {
        format!("its trajectory `{traj_name}` cannot be rebuilt here (an upload is not stored in the document): {e}")
    })?;
    let strategies: Vec<String> = field("strategies")?
        .as_array()
        .ok_or("`strategies` is not a list")?
        .iter()
        .map(|s| {
            s.as_str()
                .map(str::to_string)
                .ok_or("a strategy is not a name")
        })
        .collect::<Result<_, _>>()?;
    let repeats = field("repeats")?
        .as_u64()
        .and_then(|r| u32::try_from(r).ok())
        .ok_or("`repeats` is not a count")?;
    let seed = field("seed")?.as_u64().ok_or("`seed` is not a number")?;
    let rate_hz = field("rate_hz")?
        .as_f64()
        .ok_or("`rate_hz` is not a number")?;
    let mut gains = GainSet::defaults(kind);
    if let Some(Value::Object(m)) = req.get("gains") {
        for (sname, values) in m {
            let st = kind.strategy(sname)?;
            let Value::Object(values) = values else {
                return Err(format!("`gains.{sname}` is not an object"));
            };
            for (g, v) in values {
                let v = v
                    .as_f64()
                    .ok_or_else(|| format!("`gains.{sname}.{g}` is not a number"))?;
                gains[st].set(kind, st, g, v)?;
            }
        }
    }
    let overrides: Vec<(String, f64)> = match req.get("overrides") {
        Some(Value::Object(m)) => m
            .iter()
            .map(|(k, v)| {
                v.as_f64()
                    .map(|x| (k.clone(), x))
                    .ok_or_else(|| format!("`overrides.{k}` is not a number"))
            })
            .collect::<Result<_, _>>()?,
        _ => Vec::new(),
    };
    Experiment::new(ExperimentInput {
        kind,
        traj,
        spec: Some(spec),
        strategy: None,
        strategies: &strategies,
        repeats,
        seed,
        rate_hz,
        overrides: &overrides,
        base_gains: Some(gains),
        paired: req.get("paired").and_then(Value::as_bool).unwrap_or(true),
        // Trials stored before presets existed ran on the first release's plant.
        preset: Some(req.get("preset").and_then(Value::as_str).unwrap_or("ideal")),
    })
}

/// GET of `host[:port]/path` over plain HTTP/1.1; the body of a 200.
fn fetch(rest: &str) -> Result<String, String> {
    use std::net::ToSocketAddrs;
    let (host, path) = match rest.split_once('/') {
        Some((h, p)) => (h, format!("/{p}")),
        None => (rest, "/".to_string()),
    };
    let addr = host
        .to_socket_addrs()
        .map_err(|e| format!("cannot resolve {host}: {e}"))?
        .next()
        .ok_or_else(|| format!("cannot resolve {host}"))?;
    let mut s = std::net::TcpStream::connect_timeout(&addr, Duration::from_secs(5))
        .map_err(|e| format!("cannot connect to {host}: {e}"))?;
    s.set_read_timeout(Some(Duration::from_secs(30)))
        .map_err(|e| e.to_string())?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {host}\r\nAccept: application/json\r\nConnection: close\r\n\r\n"
    )
    .map_err(|e| format!("cannot send to {host}: {e}"))?;
    let mut raw = Vec::new();
    s.take(MAX_DOC)
        .read_to_end(&mut raw)
        .map_err(|e| format!("cannot read from {host}: {e}"))?;
    let split = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .ok_or("not an HTTP response")?;
    let head = String::from_utf8_lossy(&raw[..split]).to_string();
    let mut body = raw[split + 4..].to_vec();
    let status = head.split_whitespace().nth(1).unwrap_or("");
    if head.lines().any(|l| {
        l.to_ascii_lowercase().starts_with("transfer-encoding:")
            && l.to_ascii_lowercase().contains("chunked")
    }) {
        body = dechunk(&body)?;
    }
    let text = String::from_utf8(body).map_err(|_| "the body is not UTF-8".to_string())?;
    if status != "200" {
        return Err(format!("the server answered {status}: {}", text.trim()));
    }
    Ok(text)
}

/// Decodes a chunked transfer encoding.
fn dechunk(mut b: &[u8]) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    loop {
        let line = b
            .windows(2)
            .position(|w| w == b"\r\n")
            .ok_or("a malformed chunk")?;
        let size_text = String::from_utf8_lossy(&b[..line]);
        let size = usize::from_str_radix(size_text.split(';').next().unwrap_or("").trim(), 16)
            .map_err(|_| "a malformed chunk size".to_string())?;
        b = &b[line + 2..];
        if size == 0 {
            return Ok(out);
        }
        if b.len() < size + 2 {
            return Err("a truncated chunk".into());
        }
        out.extend_from_slice(&b[..size]);
        b = &b[size + 2..];
    }
}
