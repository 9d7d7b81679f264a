//! The Foxglove endpoint against the real binary, checked with Foxglove's own client library
//! (`@foxglove/ws-protocol`, pinned in tests/foxglove): server info, every topic advertised
//! with a JSON schema, live messages decoded, the gains as parameters — set where REST would
//! let an anonymous client set them, refused when an operator token is configured; the
//! subprotocol required; a busy port a warning.

use crate::util;

use serde_json::Value;
use std::process::Command;
use util::Server;

const TOPICS: [&str; 5] = [
    "/labconsole/task",
    "/labconsole/joints",
    "/labconsole/controller",
    "/labconsole/status",
    "/labconsole/events",
];

fn client(s: &Server, param: &str, value: f64) -> Value {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/foxglove");
    assert!(
        std::path::Path::new(dir)
            .join("node_modules/@foxglove/ws-protocol")
            .exists(),
        "run `npm ci --prefix tests/foxglove` (scripts/test does)"
    );
    let status = s.get("/api/status");
    let url = status["foxglove"]
        .as_str()
        .expect("the endpoint is on")
        .to_string();
    assert!(url.starts_with("ws://127.0.0.1:"), "{url}");
    util::json_of(
        Command::new("node")
            .current_dir(dir)
            .args(["client.mjs", &url, &format!("http://{}", s.addr), param])
            .arg(value.to_string()),
    )
}

fn start(extra: &[&str]) -> Server {
    let dir = tempfile::tempdir().unwrap();
    let mut args = vec!["--foxglove", "127.0.0.1:0"];
    args.extend_from_slice(extra);
    let mut s = Server::start_args("mapaman", &dir.path().join("t.sqlite"), &args);
    s._dir = Some(dir);
    s
}

#[test]
fn foxgloves_client_sees_every_topic_decodes_live_messages_and_sets_a_gain() {
    let s = start(&[]);
    let out = client(&s, "dual.kpo", 0.65);
    let info = &out["serverInfo"];
    assert_eq!(info["name"], "labconsole");
    assert!(info["capabilities"]
        .as_array()
        .unwrap()
        .contains(&"parameters".into()));
    assert_eq!(info["metadata"]["rig"], "mapaman");
    let chans = out["channels"].as_array().unwrap();
    let topics: Vec<&str> = chans.iter().map(|c| c["topic"].as_str().unwrap()).collect();
    assert_eq!(topics, TOPICS);
    for c in chans {
        assert_eq!(c["encoding"], "json");
        assert_eq!(c["schemaEncoding"], "jsonschema");
        assert_eq!(c["schema"]["type"], "object", "{c}");
    }
    // Live: one message per control tick on each sample topic (1.5 s at 1 kHz), each decoded.
    for t in &TOPICS[..3] {
        let m = &out["messages"][t];
        let n = m["count"].as_u64().unwrap_or(0);
        assert!(n > 500, "{t}: {n} messages");
    }
    let task = &out["messages"]["/labconsole/task"]["first"];
    assert!(task["desired"]["roll_deg"].is_number(), "{task}");
    assert!(task["computed"]["heave_mm"].is_number(), "{task}");
    assert!(
        out["messages"]["/labconsole/status"]["count"]
            .as_u64()
            .unwrap()
            >= 1
    );
    assert_eq!(
        out["messages"]["/labconsole/status"]["first"]["type"],
        "status"
    );
    // Every gain is a parameter, STRATEGY.GAIN.
    let gains = s.get("/api/gains");
    let n_gains: usize = gains["gains"]
        .as_object()
        .unwrap()
        .values()
        .map(|g| g.as_object().unwrap().len())
        .sum();
    let params = out["get"]["parameters"].as_array().unwrap();
    assert_eq!(params.len(), n_gains, "{params:?}");
    assert!(params.iter().any(|p| p["name"] == "double-dual.ki_roll"));
    // No operator token: the set goes through PUT /api/gains's path.
    assert_eq!(out["set"]["parameters"][0]["value"], 0.65, "{}", out["set"]);
    assert_eq!(out["gains"]["gains"]["dual"]["kpo"], 0.65);
    assert_eq!(s.get("/api/gains")["gains"]["dual"]["kpo"], 0.65);
    // The change comes back as a parameter update to the subscribed client.
    let updates = out["updates"].as_array().unwrap();
    assert!(
        updates.iter().any(
            |u| u["parameters"][0]["name"] == "dual.kpo" && u["parameters"][0]["value"] == 0.65
        ),
        "{updates:?}"
    );
    // An out-of-range value is refused with a status, and nothing changes.
    let out = client(&s, "dual.kpo", 1e9);
    assert_eq!(out["set"]["parameters"][0]["value"], 0.65, "{}", out["set"]);
    let statuses = out["statuses"].as_array().unwrap();
    assert!(
        statuses
            .iter()
            .any(|st| st["level"] == 2 && st["message"].as_str().unwrap().contains("kpo")),
        "{statuses:?}"
    );
}

#[test]
fn with_an_operator_token_a_parameter_set_is_refused() {
    let s = start(&["--operator-token", util::TOKEN]);
    let before = s.get("/api/gains")["gains"]["dual"]["kpo"].clone();
    let out = client(&s, "dual.kpo", 0.66);
    assert_eq!(
        out["set"]["parameters"][0]["value"], before,
        "{}",
        out["set"]
    );
    assert_eq!(out["gains"]["gains"]["dual"]["kpo"], before);
    let statuses = out["statuses"].as_array().unwrap();
    assert!(
        statuses.iter().any(
            |st| st["level"] == 2 && st["message"].as_str().unwrap().contains("operator token")
        ),
        "{statuses:?}"
    );
    // Reading still works.
    assert!(
        out["messages"]["/labconsole/task"]["count"]
            .as_u64()
            .unwrap()
            > 500
    );
}

#[test]
fn the_endpoint_needs_its_subprotocol_and_a_busy_port_is_a_warning() {
    let s = start(&[]);
    let url = s.get("/api/status")["foxglove"]
        .as_str()
        .unwrap()
        .to_string();
    let addr = url.trim_start_matches("ws://").to_string();
    use tokio_tungstenite::tungstenite::{client::IntoClientRequest, connect, Error};
    let with = |proto: Option<&str>| {
        let mut req = format!("{url}/").into_client_request().unwrap();
        if let Some(p) = proto {
            req.headers_mut()
                .insert("Sec-WebSocket-Protocol", p.parse().unwrap());
        }
        connect(req)
    };
    match with(None) {
        Err(Error::Http(r)) => assert_eq!(r.status(), 400),
        other => panic!(
            "without the subprotocol: {:?}",
            other.map(|(_, r)| r.status())
        ),
    }
    let (_ws, r) = with(Some("foxglove.websocket.v1")).unwrap();
    assert_eq!(r.status(), 101);
    assert_eq!(
        r.headers()["sec-websocket-protocol"],
        "foxglove.websocket.v1"
    );
    let fox = Server {
        child: Command::new("true").spawn().unwrap(),
        addr: addr.clone(),
        db: s.db.clone(),
        _dir: None,
    };
    let (code, _, _) = fox.raw("GET", "/other", &[], b"");
    assert_eq!(code, 404);
    // The Host rule of the API (DNS rebinding): a foreign name is a 421.
    let (code, _, _) =
        fox.exchange(b"GET / HTTP/1.1\r\nHost: evil.example:8765\r\nConnection: close\r\n\r\n");
    assert_eq!(code, 421);
    // A second console asking for the same port starts, without the endpoint.
    let s2 = {
        let dir = tempfile::tempdir().unwrap();
        let mut s2 = Server::start_args(
            "mapaman",
            &dir.path().join("t.sqlite"),
            &["--foxglove", &addr],
        );
        s2._dir = Some(dir);
        s2
    };
    assert!(s2.get("/api/status")["foxglove"].is_null());
    assert!(s.get("/api/status")["foxglove"].is_string());
}
