//! External clients against the real server on port 0: schemathesis (property-based, against
//! the OpenAPI document), the REST automation example, and the dashboard in headless Chromium.
//! `scripts/test` installs the tools these need (pinned versions).

use crate::util;

use std::process::Command;
use util::{Server, TOKEN};

fn need(tool: &str, what: &str) {
    let ok = Command::new("sh")
        .args(["-c", &format!("command -v {tool}")])
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(ok, "`{tool}` is missing: {what} (scripts/test installs it)");
}

fn repo(path: &str) -> String {
    format!("{}/{path}", env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn schemathesis_finds_no_server_error_and_no_schema_violation() {
    // One at a time, and never beside a timing-bound test: each is CPU-hungry.
    let _one = util::cpu_hungry();
    need("schemathesis", "pip install schemathesis==4.32.5");
    // The mutation rate limit off: schemathesis sends bursts of mutations faster than the
    // default 100/s, and a 429 would stand in for the answer under test (the limit has its own
    // test in tests/security.rs).
    let db = tempfile::tempdir().unwrap();
    let s = Server::start_with(
        "mapaman",
        &db.path().join("t.sqlite"),
        &["--mutation-rate-limit", "0"],
    );
    // schemathesis keeps a cache in its working directory: give it a scratch one.
    let scratch = tempfile::tempdir().unwrap();
    let out = Command::new("schemathesis")
        .current_dir(scratch.path())
        .args(["run", &format!("http://{}/api/openapi.json", s.addr)])
        .args(["-H", &format!("Authorization: Bearer {TOKEN}")])
        // Every response against its typed schema (ErrorBody for every 4xx/5xx), every status
        // documented, 405 for a wrong method, 401 without the token on every mutation that
        // declares the bearer scheme, and every request that violates its schema refused. Not
        // `positive_data_acceptance`: state-dependent refusals (409, an unknown gain name)
        // cannot be in a schema.
        .args([
            "--checks",
            "not_a_server_error,response_schema_conformance,status_code_conformance,\
             content_type_conformance,response_headers_conformance,unsupported_method,\
             ignored_auth,missing_required_header,use_after_free,ensure_resource_availability,\
             negative_data_rejection",
        ])
        .args([
            "--max-examples",
            "30",
            "--seed",
            "1",
            "--request-timeout",
            "20",
        ])
        .env("SCHEMATHESIS_HOOKS", "")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "schemathesis found failures:\n{text}");
    assert!(text.contains("passed"), "{text}");
    // The control loop kept its deadlines under the fuzzing.
    let st = s.get("/api/status");
    let l = &st["loop"];
    assert!(l["ticks"].as_u64().unwrap() > 1000, "{l}");
}

#[test]
fn the_rest_example_runs_the_papers_experiment() {
    // One at a time, and never beside a timing-bound test: each is CPU-hungry.
    let _one = util::cpu_hungry();
    need(
        "python3",
        "Python 3 (the table needs only its standard library)",
    );
    let s = Server::start("rrr3");
    let scratch = tempfile::tempdir().unwrap();
    let svg = scratch.path().join("repeat.svg");
    let out = Command::new("python3")
        .arg(repo("examples/compare.py"))
        .args(["--url", &format!("http://{}", s.addr), "--token", TOKEN])
        .args([
            "--trajectory",
            "circle:radius_mm=40,speed_mm_s=42",
            "--repeats",
            "2",
            "--repeat",
            "1",
            "--plot",
        ])
        .arg(&svg)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("tablet") && text.contains("dual %"), "{text}");
    assert!(text.contains("2 runs per strategy"), "{text}");
    // The plot path: samples.parquet through pandas, one repeat of both strategies, per axis
    // the desired trace and each strategy's error.
    assert!(text.contains("plot of repeat 1"), "{text}");
    let drawn = std::fs::read_to_string(&svg).unwrap();
    assert_eq!(drawn.matches("<polyline").count(), 9, "{drawn:.400}");
    assert!(
        drawn.contains("x error") && drawn.contains("dual error"),
        "{drawn:.400}"
    );
}

#[test]
fn the_dashboard_in_headless_chromium() {
    // One at a time, and never beside a timing-bound test: each is CPU-hungry.
    let _one = util::cpu_hungry();
    need("node", "Node.js");
    need("chromium", "Debian's chromium package");
    assert!(
        std::path::Path::new(&repo("tests/browser/node_modules/playwright-core")).exists(),
        "playwright-core is missing: npm ci --prefix tests/browser (scripts/test does)"
    );
    // The calibrated plant with a backlash the estimate on the page must find (the
    // `backlash-estimate` test in scope.test.mjs checks each joint within 25 % of it).
    let db = tempfile::tempdir().unwrap();
    let s = Server::start_with(
        "mapaman",
        &db.path().join("t.sqlite"),
        &["--preset", "paper", "--set", "backlash_deg=1.2"],
    );
    let screenshot_dir = std::env::var("LABCONSOLE_SCREENSHOT_DIR")
        .unwrap_or_else(|_| std::env::temp_dir().display().to_string());
    let screenshot = std::env::var("LABCONSOLE_SCREENSHOT").unwrap_or_else(|_| {
        std::env::temp_dir()
            .join("labconsole-dashboard.png")
            .display()
            .to_string()
    });
    let text = browser_tests(
        &s,
        &[
            "dashboard.test.mjs",
            "scope.test.mjs",
            "tune.test.mjs",
            "results.test.mjs",
        ],
        &[
            ("LABCONSOLE_BACKLASH_DEG", "1.2"),
            // The tuning and 400 px pictures go to LABCONSOLE_SCREENSHOT_DIR (docs/ to refresh
            // them).
            ("LABCONSOLE_SCREENSHOT_DIR", screenshot_dir.as_str()),
            // The README's screenshot is refreshed only on request
            // (LABCONSOLE_SCREENSHOT=docs/screenshot.png), so a test run leaves the tree clean.
            ("LABCONSOLE_SCREENSHOT", screenshot.as_str()),
        ],
    );
    // The measured page load (bytes/s, main-thread share), for the log.
    for line in text.lines().filter(|l| l.contains("page: WebSocket")) {
        println!("{line}");
    }
    drop(s);
    // What the page shows differently on the 3-RRR, against a server of that rig, and its
    // tune action (the path RMS objective).
    browser_tests(
        &Server::start("rrr3"),
        &["rrr3.test.mjs", "tune.test.mjs"],
        &[],
    );
}

/// Runs these files of `tests/browser/` in node's test runner against `s`; fails unless every
/// test passed. Returns the runner's output.
fn browser_tests(s: &Server, files: &[&str], env: &[(&str, &str)]) -> String {
    let out = Command::new("node")
        .args(["--test", "--test-concurrency=1"])
        .args(files.iter().map(|f| repo(&format!("tests/browser/{f}"))))
        .env("LABCONSOLE_URL", format!("http://{}", s.addr))
        .env("LABCONSOLE_TOKEN", TOKEN)
        .envs(env.iter().copied())
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "browser tests {files:?} failed:\n{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("# pass"), "{text}");
    assert!(text.contains("# fail 0"), "{text}");
    text
}
