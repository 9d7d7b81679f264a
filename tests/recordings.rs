//! MCAP recordings against the real binary, read back with an independent reader (the `mcap`
//! package from PyPI): a stored trial's file (channels, schemas, one message per sample per
//! topic, metadata) and a live run recorded with `"record": true`; the recording limit.

use crate::util;

use serde_json::{json, Value};
use std::process::Command;
use std::time::{Duration, Instant};
use util::{assert_error, Server};

/// Reads an MCAP file with the `mcap` package and prints what a test needs as JSON: per
/// channel its topic, encoding, schema (name, encoding, parsed JSON) and message count
/// (counted by reading every message, each parsed as JSON), the summary's counts, the
/// metadata records and the first message of each topic.
const READER: &str = r#"
import json, sys
from mcap.reader import make_reader
with open(sys.argv[1], "rb") as f:
    r = make_reader(f, validate_crcs=True)
    summary = r.get_summary()
    chans = {}
    first = {}
    for schema, channel, message in r.iter_messages():
        c = chans.setdefault(channel.id, {
            "topic": channel.topic, "encoding": channel.message_encoding,
            "metadata": dict(channel.metadata),
            "schema_name": schema.name, "schema_encoding": schema.encoding,
            "schema": json.loads(schema.data), "count": 0})
        c["count"] += 1
        doc = json.loads(message.data)
        first.setdefault(channel.topic, doc)
    meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
    stats = {str(k): v for k, v in summary.statistics.channel_message_counts.items()}
print(json.dumps({"channels": list(chans.values()), "metadata": meta, "first": first,
                  "stats": stats, "messages": summary.statistics.message_count}))
"#;

pub(crate) fn read_mcap(bytes: &[u8]) -> Value {
    let ok = Command::new("python3")
        .args(["-c", "import mcap"])
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "the mcap package is missing: pip install mcap (scripts/test installs it)"
    );
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("r.mcap");
    std::fs::write(&path, bytes).unwrap();
    util::json_of(Command::new("python3").args(["-c", READER]).arg(&path))
}

fn topic<'a>(doc: &'a Value, name: &str) -> &'a Value {
    doc["channels"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["topic"] == name)
        .unwrap_or_else(|| panic!("no channel {name} in {}", doc["channels"]))
}

#[test]
fn a_trial_recording_is_read_back_by_the_mcap_package() {
    let s = Server::start("rrr3");
    let (code, doc) = s.call(
        "POST",
        "/api/trials",
        Some(json!({"repeats": 2, "trajectory": "sine:axis=y_mm,amplitude=4,freq_hz=1,cycles=2"})),
    );
    assert_eq!(code, 202, "{doc}");
    let id = doc["id"].as_i64().unwrap();
    let t = util::wait_trial(&s, id, 60);
    assert_eq!(t["state"], "done", "{t}");
    let (code, headers, body) = s.raw("GET", &format!("/api/trials/{id}/recording.mcap"), &[], b"");
    assert_eq!(code, 200);
    assert!(headers
        .iter()
        .any(|(k, v)| k == "content-type" && v == "application/x-mcap"));
    let m = read_mcap(&body);
    let runs = t["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 4, "{t}");
    let mut total = 0;
    for r in runs {
        let (st, k, n) = (
            r["strategy"].as_str().unwrap(),
            r["repeat"].as_u64().unwrap(),
            r["samples"].as_u64().unwrap(),
        );
        assert!(n > 100, "{r}");
        for leaf in ["task", "joints", "controller"] {
            let c = topic(&m, &format!("/labconsole/{st}/{k}/{leaf}"));
            assert_eq!(
                c["count"].as_u64(),
                Some(n),
                "{st}/{k}/{leaf}: one message per sample"
            );
            assert_eq!(c["encoding"], "json");
            assert_eq!(c["schema_encoding"], "jsonschema");
            assert_eq!(c["metadata"]["strategy"], st);
            assert_eq!(c["schema"]["type"], "object");
            total += n;
        }
    }
    let ev = topic(&m, "/labconsole/events");
    assert_eq!(ev["count"].as_u64(), Some(4), "one event per repeat");
    assert_eq!(
        m["messages"].as_u64(),
        Some(total + 4),
        "the summary agrees"
    );
    // The schema describes the message: the task message has the schema's groups.
    let task = &m["first"]["/labconsole/single/0/task"];
    let schema = &topic(&m, "/labconsole/single/0/task")["schema"];
    for group in ["desired", "tablet", "truth", "error"] {
        assert!(task[group].is_object(), "{group} in {task}");
        assert!(
            schema["properties"][group]["properties"].is_object(),
            "{group} in the schema"
        );
    }
    assert!(task["desired"]["x_mm"].is_number(), "{task}");
    let controller = &m["first"]["/labconsole/single/0/controller"];
    assert!(controller["leg1"]["voltage_v"].is_number(), "{controller}");
    // Metadata: the trial, gains per strategy, every plant parameter, metrics per repeat.
    let meta = &m["metadata"];
    assert_eq!(meta["labconsole.trial"]["id"], id.to_string());
    assert_eq!(meta["labconsole.trial"]["rig"], "rrr3");
    assert!(meta["labconsole.trial"]["version"]
        .as_str()
        .unwrap()
        .contains('.'));
    let gains: Value =
        serde_json::from_str(meta["labconsole.gains"]["dual"].as_str().unwrap()).unwrap();
    assert_eq!(
        gains, t["request"]["gains"]["dual"],
        "the gains the trial used"
    );
    assert_eq!(
        meta["labconsole.plant"].as_object().unwrap().len(),
        t["request"]["plant"].as_object().unwrap().len()
    );
    assert!(meta["labconsole.metrics"]["dual/1"]
        .as_str()
        .unwrap()
        .contains("rms"));
}

/// Polls `GET /api/runs/{id}/recording.mcap` until the run has ended and its file is stored.
fn wait_recording(s: &Server, id: u64) -> Vec<u8> {
    let t0 = Instant::now();
    loop {
        let (code, _, body) = s.raw("GET", &format!("/api/runs/{id}/recording.mcap"), &[], b"");
        if code == 200 {
            return body;
        }
        let doc: Value = serde_json::from_slice(&body).unwrap();
        assert_eq!(code, 409, "{doc}");
        assert_eq!(doc["error"]["code"], "recording_in_progress");
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "run {id} never ended"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn a_live_run_is_recorded_with_its_events_and_context() {
    let dir = tempfile::tempdir().unwrap();
    let s = Server::start_args(
        "mapaman",
        &dir.path().join("t.sqlite"),
        &["--max-recordings", "1"],
    );
    let run = |record: Value| {
        s.call(
            "POST",
            "/api/run",
            Some(
                json!({"trajectory": "sine:axis=roll_deg,amplitude=2,freq_hz=1,cycles=1",
                        "strategy": "dual", "record": record}),
            ),
        )
    };
    let (code, started) = run(json!(true));
    assert_eq!(code, 202, "{started}");
    let id = started["run_id"].as_u64().unwrap();
    assert_eq!(
        started["recording"],
        format!("/api/runs/{id}/recording.mcap")
    );
    let m = read_mcap(&wait_recording(&s, id));
    let task = topic(&m, "/labconsole/task");
    let n = task["count"].as_u64().unwrap();
    assert!(n >= 500, "about a second of run at 1 kHz: {n}");
    for leaf in ["joints", "controller"] {
        assert_eq!(
            topic(&m, &format!("/labconsole/{leaf}"))["count"].as_u64(),
            Some(n)
        );
    }
    assert!(topic(&m, "/labconsole/status")["count"].as_u64().unwrap() >= 1);
    assert_eq!(m["first"]["/labconsole/status"]["type"], "status");
    // The run's own frames are in the events: started, then completed.
    let ev = topic(&m, "/labconsole/events");
    assert!(ev["count"].as_u64().unwrap() >= 2, "{ev}");
    let meta = &m["metadata"];
    assert_eq!(meta["labconsole.run"]["run_id"], id.to_string());
    assert_eq!(meta["labconsole.run"]["strategy"], "dual");
    assert!(meta["labconsole.gains"]["double-dual"]
        .as_str()
        .unwrap()
        .contains("ki_roll"));
    assert!(
        meta["labconsole.plant"]["backlash_deg"].is_string(),
        "{meta}"
    );
    // The live task message carries rig time and the run's time.
    let first = &m["first"]["/labconsole/task"];
    assert!(
        first["t_s"].is_number() && first["computed"]["roll_deg"].is_number(),
        "{first}"
    );

    // The store keeps one recording (--max-recordings 1): another is refused until it is
    // deleted, and a run without `record` still runs.
    let (code, doc) = run(json!(true));
    assert_error(code, &doc, 409, "too_many_recordings");
    let listed = s.get("/api/recordings");
    assert_eq!(
        listed["recordings"][0]["run_id"].as_u64(),
        Some(id),
        "{listed}"
    );
    assert!(listed["recordings"][0]["bytes"].as_u64().unwrap() > 1000);
    let (code, doc) = run(json!("yes"));
    assert_eq!(code, 422, "{doc}");
    let (code, doc) = s.call("DELETE", &format!("/api/runs/{id}/recording"), None);
    assert_eq!(code, 200, "{doc}");
    let (code, doc) = s.call("GET", &format!("/api/runs/{id}/recording.mcap"), None);
    assert_error(code, &doc, 404, "not_found");
    let (code, doc) = s.call("DELETE", &format!("/api/runs/{id}/recording"), None);
    assert_error(code, &doc, 404, "not_found");
    let (code, doc) = s.call("GET", "/api/runs/99999999999999999999/recording.mcap", None);
    assert_eq!(code, 400, "{doc}");
}

/// A recording is not lost when the server stops in the middle of the run: it is finished and
/// stored on the way down, and the restarted console serves it (and numbers its next run
/// after it).
#[test]
fn a_recording_survives_the_server_stopping_mid_run() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("t.sqlite");
    let mut s = Server::start_args("mapaman", &db, &[]);
    let (code, started) = s.call(
        "POST",
        "/api/run",
        Some(json!({"trajectory": "bicycle8", "record": true})),
    );
    assert_eq!(code, 202, "{started}");
    let id = started["run_id"].as_u64().unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    s.stop();
    let s = Server::start_args("mapaman", &db, &[]);
    let (code, _, body) = s.raw("GET", &format!("/api/runs/{id}/recording.mcap"), &[], b"");
    assert_eq!(code, 200);
    let m = read_mcap(&body);
    assert!(topic(&m, "/labconsole/task")["count"].as_u64().unwrap() > 500);
    let (code, next) = s.call("POST", "/api/run", Some(json!({"trajectory": "step"})));
    assert_eq!(code, 202, "{next}");
    assert!(next["run_id"].as_u64().unwrap() > id, "{next}");
}
