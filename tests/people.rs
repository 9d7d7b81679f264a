//! Sharing one rig: people and roles (`labconsole users`), signing in, the control lease with
//! its queue, hand-off, force and idle release (the rig made safe at each change), the audit
//! trail and its exports, and anonymous viewing as the deployment's choice; against the real
//! binary.

use crate::util::{self, assert_error, Server};
use serde_json::{json, Value};
use std::process::Command;
use std::time::{Duration, Instant};

fn users(db: &std::path::Path, args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_labconsole"))
        .arg("users")
        .args(args)
        .arg("--db")
        .arg(db)
        .output()
        .unwrap()
}

/// Adds a person; returns their token.
fn add(db: &std::path::Path, name: &str, role: &str) -> String {
    let out = users(db, &["add", name, "--role", role, "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let doc: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(doc["name"], name);
    assert_eq!(doc["role"], role);
    let token = doc["token"].as_str().unwrap().to_string();
    assert_eq!(token.len(), 64, "{doc}");
    assert_eq!(
        doc["sign_in_url"],
        format!("http://127.0.0.1:8080/#sign-in={token}")
    );
    token
}

struct Lab {
    s: Server,
    ada: String,
    ben: String,
    vera: String,
    root: String,
    _dir: tempfile::TempDir,
}

fn lab(extra: &[&str]) -> Lab {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("lab.sqlite");
    let (ada, ben) = (add(&db, "ada", "operator"), add(&db, "ben", "operator"));
    let (vera, root) = (add(&db, "vera", "viewer"), add(&db, "root", "admin"));
    let s = Server::start_args("mapaman", &db, extra);
    Lab {
        s,
        ada,
        ben,
        vera,
        root,
        _dir: dir,
    }
}

impl Lab {
    /// An anonymous read (the default lets anonymous viewers watch).
    fn get(&self, path: &str) -> Value {
        let (st, v) = self.s.call_as("GET", path, None, None);
        assert_eq!(st, 200, "GET {path}: {v}");
        v
    }

    fn call(&self, who: &str, method: &str, path: &str, body: Option<Value>) -> (u16, Value) {
        self.s.call_as(method, path, body, Some(who))
    }
}

fn kpo(v: f64) -> Value {
    json!({"dual": {"kpo": v}})
}

#[test]
fn users_are_added_listed_rotated_and_removed_with_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("u.sqlite");
    let first = add(&db, "ada", "operator");
    // A taken name, a bad role, a bad name, a reserved one: exit 2, a sentence, nothing changed.
    for args in [
        &["add", "ada", "--role", "viewer"][..],
        &["add", "bob", "--role", "root"],
        &["add", "b b", "--role", "viewer"],
        &["add", "console", "--role", "viewer"],
        &[
            "add",
            "bob",
            "--role",
            "viewer",
            "--url",
            "javascript:alert(1)",
        ],
        &["remove", "nobody-here"],
        &["rotate", "nobody-here"],
    ] {
        let out = users(&db, args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        assert!(!out.stderr.is_empty(), "{args:?}");
    }
    let list: Value = serde_json::from_slice(&users(&db, &["list", "--json"]).stdout).unwrap();
    assert_eq!(list.as_array().unwrap().len(), 1, "{list}");
    assert_eq!(list[0]["role"], "operator");
    // The store keeps no token.
    let bytes = std::fs::read(&db).unwrap();
    assert!(!bytes.windows(64).any(|w| w == first.as_bytes()));
    let out = users(&db, &["rotate", "ada", "--json"]);
    let rotated: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_ne!(rotated["token"], first);
    assert!(users(&db, &["remove", "ada"]).status.success());
    let list: Value = serde_json::from_slice(&users(&db, &["list", "--json"]).stdout).unwrap();
    assert_eq!(list, json!([]));
}

#[test]
fn one_holder_commands_the_rig_others_queue_and_the_lease_is_handed_over() {
    let l = lab(&[]);
    // Anonymous viewers watch (the default) but command nothing.
    assert_eq!(l.s.call_as("GET", "/api/status", None, None).0, 200);
    let (st, v) = l.s.call_as("PUT", "/api/gains", Some(kpo(0.6)), None);
    assert_error(st, &v, 401, "unauthorized");
    // A wrong token is refused, never taken as anonymous.
    let (st, v) = l.call("not-a-token-of-ours", "GET", "/api/status", None);
    assert_error(st, &v, 401, "unauthorized");
    // A viewer may not command or ask for the lease.
    let (st, v) = l.call(&l.vera, "PUT", "/api/gains", Some(kpo(0.6)));
    assert_error(st, &v, 403, "forbidden");
    let (st, v) = l.call(&l.vera, "POST", "/api/lease", None);
    assert_error(st, &v, 403, "forbidden");
    // An operator needs the lease.
    let (st, v) = l.call(&l.ada, "PUT", "/api/gains", Some(kpo(0.6)));
    assert_error(st, &v, 409, "lease_required");
    let (st, v) = l.call(&l.ada, "POST", "/api/lease", None);
    assert_eq!(st, 200, "{v}");
    assert_eq!(v["holder"]["name"], "ada");
    assert_eq!(v["required"], true);
    assert!(v["holder"]["expires_in_s"].as_f64().unwrap() > 890.0, "{v}");
    let (st, v) = l.call(
        &l.ben,
        "POST",
        "/api/lease",
        Some(json!({"gains": "defaults"})),
    );
    assert_eq!(st, 202, "{v}");
    assert_eq!(v["queue"][0]["name"], "ben");
    let (st, v) = l.call(&l.ben, "PUT", "/api/gains", Some(kpo(0.6)));
    assert_error(st, &v, 409, "lease_required");
    assert!(
        v["error"]["message"].as_str().unwrap().contains("ada"),
        "{v}"
    );
    let (st, v) = l.call(&l.ada, "PUT", "/api/gains", Some(kpo(0.61)));
    assert_eq!(st, 200, "{v}");
    // Ada starts a run; the hand-off stops it and ben's choice restores the default gains.
    let (st, v) = l.call(
        &l.ada,
        "POST",
        "/api/run",
        Some(json!({"trajectory": "bicycle8"})),
    );
    assert_eq!(st, 202, "{v}");
    let (st, v) = l.call(
        &l.ada,
        "POST",
        "/api/lease/handoff",
        Some(json!({"to": "vera"})),
    );
    assert_error(st, &v, 409, "not_queued");
    let (st, v) = l.call(
        &l.ben,
        "POST",
        "/api/lease/handoff",
        Some(json!({"to": "ben"})),
    );
    assert_error(st, &v, 409, "lease_required");
    let (st, v) = l.call(
        &l.ada,
        "POST",
        "/api/lease/handoff",
        Some(json!({"to": "ben"})),
    );
    assert_eq!(st, 200, "{v}");
    assert_eq!(v["holder"]["name"], "ben");
    assert_eq!(v["queue"], json!([]));
    let t0 = Instant::now();
    while l.get("/api/status")["state"] != "idle" {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "the run did not stop at the hand-off"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let defaults = l.get("/api/gains")["schema"]["dual"]["kpo"]["default"].clone();
    assert_eq!(l.get("/api/gains")["gains"]["dual"]["kpo"], defaults);
    let (st, v) = l.call(&l.ada, "PUT", "/api/gains", Some(kpo(0.6)));
    assert_error(st, &v, 409, "lease_required");
    // Anyone may stop the rig, no lease needed; an admin may force the lease.
    assert_eq!(l.call(&l.vera, "POST", "/api/estop", None).0, 200);
    assert_eq!(l.s.call_as("POST", "/api/estop", None, None).0, 200);
    let (st, v) = l.call(
        &l.ada,
        "POST",
        "/api/lease/force",
        Some(json!({"to": "ada"})),
    );
    assert_error(st, &v, 403, "forbidden");
    let (st, v) = l.call(
        &l.root,
        "POST",
        "/api/lease/force",
        Some(json!({"to": "nobody-at-all"})),
    );
    assert_error(st, &v, 422, "unknown_person");
    let (st, v) = l.call(
        &l.root,
        "POST",
        "/api/lease/force",
        Some(json!({"to": "ada"})),
    );
    assert_eq!(st, 200, "{v}");
    assert_eq!(v["holder"]["name"], "ada");
    let (st, v) = l.call(&l.ada, "DELETE", "/api/lease", None);
    assert_eq!(st, 200, "{v}");
    assert_eq!(v["holder"], Value::Null);
    let (st, v) = l.call(&l.ada, "DELETE", "/api/lease", None);
    assert_error(st, &v, 409, "not_queued");
}

#[test]
fn every_mutation_and_refusal_is_in_the_audit_trail_for_admins() {
    let l = lab(&[]);
    l.call(&l.ada, "POST", "/api/lease", None);
    assert_eq!(l.call(&l.ada, "PUT", "/api/gains", Some(kpo(0.62))).0, 200);
    l.call(&l.ben, "PUT", "/api/gains", Some(kpo(0.7)));
    // A stored trial says who ran it.
    let trial = json!({"trajectory": "step", "strategy": "single", "repeats": 1});
    let (st, v) = l.call(&l.ada, "POST", "/api/trials", Some(trial));
    assert_eq!(st, 202, "{v}");
    let id = v["id"].as_i64().unwrap();
    assert_eq!(l.get(&format!("/api/trials/{id}"))["by"], "ada");
    l.call(&l.vera, "POST", "/api/estop", None);
    // Not for operators.
    let (st, v) = l.call(&l.ada, "GET", "/api/audit", None);
    assert_error(st, &v, 403, "forbidden");
    let (st, v) = l.s.call_as("GET", "/api/audit.csv", None, None);
    assert_error(st, &v, 401, "unauthorized");
    let (st, page) = l.call(&l.root, "GET", "/api/audit", None);
    assert_eq!(st, 200, "{page}");
    let entries = page["entries"].as_array().unwrap();
    let find = |who: &str, action: &str| {
        entries
            .iter()
            .find(|e| e["who"] == who && e["action"] == action)
            .unwrap_or_else(|| panic!("no {action} by {who} in {page}"))
    };
    let gains = find("ada", "gains");
    assert_eq!(gains["status"], 200);
    assert_eq!(gains["from"], "127.0.0.1");
    assert_eq!(gains["role"], "operator");
    assert!(
        gains["detail"].as_str().unwrap().contains("dual.kpo"),
        "{gains}"
    );
    assert!(
        gains["detail"].as_str().unwrap().contains("-> 0.62"),
        "{gains}"
    );
    let refused = find("ben", "gains");
    assert_eq!(refused["status"], 409);
    assert!(
        refused["detail"]
            .as_str()
            .unwrap()
            .contains("lease_required"),
        "{refused}"
    );
    assert_eq!(find("vera", "estop")["status"], 200);
    assert!(find("ada", "lease.ask")["detail"]
        .as_str()
        .unwrap()
        .contains("nobody -> ada"));
    // Filters, pages and exports.
    let (_, mine) = l.call(&l.root, "GET", "/api/audit?who=ben", None);
    assert!(mine["entries"]
        .as_array()
        .unwrap()
        .iter()
        .all(|e| e["who"] == "ben"));
    let (_, leases) = l.call(&l.root, "GET", "/api/audit?action=lease", None);
    assert!(leases["entries"]
        .as_array()
        .unwrap()
        .iter()
        .all(|e| e["action"].as_str().unwrap().starts_with("lease.")));
    let (_, one) = l.call(&l.root, "GET", "/api/audit?limit=1", None);
    assert_eq!(one["entries"].as_array().unwrap().len(), 1);
    let cursor = one["next"].as_str().unwrap().to_string();
    let (_, two) = l.call(
        &l.root,
        "GET",
        &format!("/api/audit?limit=1&cursor={cursor}"),
        None,
    );
    assert!(two["entries"][0]["id"].as_i64() < one["entries"][0]["id"].as_i64());
    for bad in [
        "limit=0",
        "limit=5000",
        "cursor=x",
        "since=yesterday",
        "action=DROP%20TABLE",
        "color=red",
    ] {
        let (st, v) = l.call(&l.root, "GET", &format!("/api/audit?{bad}"), None);
        assert_eq!(st / 100, 4, "{bad}: {v}");
    }
    let auth = format!("Bearer {}", l.root);
    let (st, h, csv) =
        l.s.raw("GET", "/api/audit.csv", &[("Authorization", &auth)], b"");
    assert_eq!(st, 200);
    assert!(h
        .iter()
        .any(|(k, v)| k == "content-type" && v.starts_with("text/csv")));
    let csv = String::from_utf8(csv).unwrap();
    assert!(
        csv.starts_with("id,at,who,role,from,action,status,detail\n"),
        "{csv}"
    );
    let (st, _, jsonl) =
        l.s.raw("GET", "/api/audit.jsonl", &[("Authorization", &auth)], b"");
    assert_eq!(st, 200);
    let lines: Vec<Value> = String::from_utf8(jsonl)
        .unwrap()
        .lines()
        .map(|x| serde_json::from_str(x).unwrap())
        .collect();
    assert_eq!(lines.len(), csv.lines().count() - 1);
}

#[test]
fn a_sign_in_sets_a_strict_session_cookie_that_acts_for_its_person() {
    let l = lab(&[]);
    let body = serde_json::to_vec(&json!({"token": l.ada})).unwrap();
    let (st, h, b) = l.s.raw(
        "POST",
        "/api/session",
        &[("Content-Type", "application/json")],
        &body,
    );
    assert_eq!(st, 200, "{}", String::from_utf8_lossy(&b));
    let cookie = h
        .iter()
        .find(|(k, _)| k == "set-cookie")
        .map(|(_, v)| v.clone())
        .unwrap();
    for part in ["HttpOnly", "SameSite=Strict", "Path=/", "Max-Age="] {
        assert!(cookie.contains(part), "{cookie}");
    }
    let pair = cookie.split(';').next().unwrap().to_string();
    let (st, _, who) = l.s.raw("GET", "/api/session", &[("Cookie", &pair)], b"");
    assert_eq!(st, 200);
    let who: Value = serde_json::from_slice(&who).unwrap();
    assert_eq!(
        (who["name"].as_str(), who["via"].as_str()),
        (Some("ada"), Some("session"))
    );
    let (st, _, _) = l.s.raw("POST", "/api/lease", &[("Cookie", &pair)], b"");
    assert_eq!(st, 200);
    let wrong = serde_json::to_vec(&json!({"token": "guess"})).unwrap();
    let (st, _, _) = l.s.raw(
        "POST",
        "/api/session",
        &[("Content-Type", "application/json")],
        &wrong,
    );
    assert_eq!(st, 401);
    // Signed out: the cookie acts for no one.
    let (st, _, _) = l.s.raw("DELETE", "/api/session", &[("Cookie", &pair)], b"");
    assert_eq!(st, 200);
    let (_, _, who) = l.s.raw("GET", "/api/session", &[("Cookie", &pair)], b"");
    assert_eq!(
        serde_json::from_slice::<Value>(&who).unwrap()["via"],
        "anonymous"
    );
    let (_, page) = l.call(&l.root, "GET", "/api/audit?action=sign_in", None);
    let rows = page["entries"].as_array().unwrap();
    assert!(
        rows.iter().any(|e| e["who"] == "ada" && e["status"] == 200),
        "{page}"
    );
    assert!(rows.iter().any(|e| e["status"] == 401), "{page}");
}

#[test]
fn a_quiet_holder_loses_the_lease_and_a_removed_person_loses_everything() {
    let l = lab(&["--lease-idle-s", "5"]);
    l.call(&l.ada, "POST", "/api/lease", None);
    l.call(&l.ben, "POST", "/api/lease", None);
    // Ada says nothing for the idle limit: ben gets the lease.
    let t0 = Instant::now();
    loop {
        let lease = l.s.call_as("GET", "/api/lease", None, None).1;
        if lease["holder"]["name"] == "ben" {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(15), "{lease}");
        std::thread::sleep(Duration::from_millis(250));
    }
    assert!(
        t0.elapsed() >= Duration::from_secs(3),
        "released before the idle limit"
    );
    let (_, page) = l.call(&l.root, "GET", "/api/audit?who=console", None);
    assert!(
        page["entries"]
            .as_array()
            .unwrap()
            .iter()
            .any(|e| e["action"] == "lease.idle"),
        "{page}"
    );
    // Ben is removed while the console runs: his token stops working, his lease passes on.
    assert!(users(&l.s.db, &["remove", "ben"]).status.success());
    let t0 = Instant::now();
    loop {
        let (st, _) = l.call(&l.ben, "GET", "/api/status", None);
        if st == 401 {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "ben's token still works"
        );
        std::thread::sleep(Duration::from_millis(250));
    }
    assert_eq!(
        l.call(&l.root, "GET", "/api/lease", None).1["holder"],
        Value::Null
    );
}

#[test]
fn without_anonymous_viewers_only_the_page_and_health_are_open() {
    let l = lab(&["--anonymous-viewers", "off"]);
    for path in ["/api/status", "/api/trials", "/api/lease", "/metrics"] {
        let (st, v) = l.s.call_as("GET", path, None, None);
        assert_error(st, &v, 401, "unauthorized");
        assert_eq!(l.call(&l.vera, "GET", path, None).0, 200, "{path}");
    }
    let (st, v) = l.s.call_as("POST", "/api/estop", None, None);
    assert_error(st, &v, 401, "unauthorized");
    assert_eq!(l.s.call_as("GET", "/api/health", None, None).0, 200);
    assert_eq!(l.s.raw("GET", "/", &[], b"").0, 200);
    let ws = tokio_tungstenite::tungstenite::connect(format!("ws://{}/ws", l.s.addr));
    assert!(ws.is_err(), "an anonymous WebSocket was let in");
    let _ = util::TOKEN;
}

/// What a hostile or broken client may send to the people's routes: each is a 4xx in the JSON
/// error shape (or read as no one), never a 500, and changes nothing.
#[test]
fn broken_sign_ins_lease_bodies_and_cookies_change_nothing() {
    let l = lab(&[]);
    let (st, _) = l.call(&l.ada, "POST", "/api/lease", None);
    assert_eq!(st, 200);
    let before = l.get("/api/lease");
    let json_ct = [("Content-Type", "application/json")];
    for (path, who, body) in [
        ("/api/session", None, &b"not json"[..]),
        ("/api/session", None, br#"{"token": 12345678901234567890}"#),
        ("/api/session", None, br#"{"token": null}"#),
        ("/api/session", None, br#"{"token": "a", "extra": 1}"#),
        ("/api/lease/force", Some(&l.root), br#"{"to": 5}"#),
        ("/api/lease/force", Some(&l.root), br#"{"to": "nobody"}"#),
        (
            "/api/lease/force",
            Some(&l.root),
            "{\"to\": \"a\\u0000b\"}".as_bytes(),
        ),
        ("/api/lease/handoff", Some(&l.ada), br#"{"to": ["ben"]}"#),
        ("/api/lease/handoff", Some(&l.ada), b"{"),
    ] {
        let auth = who.map(|t| format!("Bearer {t}"));
        let mut headers: Vec<(&str, &str)> = json_ct.to_vec();
        if let Some(a) = &auth {
            headers.push(("Authorization", a));
        }
        let (st, _, b) = l.s.raw("POST", path, &headers, body);
        let v: Value = serde_json::from_slice(&b).unwrap_or(Value::Null);
        assert!(
            (400..500).contains(&st) && v["error"]["code"].is_string(),
            "{path} {}: {st} {v}",
            String::from_utf8_lossy(body)
        );
    }
    // A very long token is refused as any wrong one.
    let long = format!(r#"{{"token": "{}"}}"#, "x".repeat(100_000));
    let (st, _, _) = l.s.raw("POST", "/api/session", &json_ct, long.as_bytes());
    assert!((400..500).contains(&st), "{st}");
    // Cookies that are not ours, repeated, long or broken read as no one.
    for cookie in [
        "labconsole_session=",
        "labconsole_session=%zz%",
        "labconsole_session=a; labconsole_session=b",
        "a=b; c",
        &format!("labconsole_session={}", "y".repeat(6000)),
    ] {
        let (st, _, b) = l.s.raw("GET", "/api/session", &[("Cookie", cookie)], b"");
        let v: Value = serde_json::from_slice(&b).unwrap_or(Value::Null);
        assert!(
            (st == 200 && v["via"] == "anonymous") || (400..500).contains(&st),
            "{cookie:.60}: {st} {v}"
        );
    }
    assert_eq!(l.get("/api/lease")["holder"], before["holder"]);
}
