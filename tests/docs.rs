//! docs/API.md and docs/CLI.md are kept true where it is cheap: every route of the router,
//! WebSocket frame type, error code and metric is in API.md; every command and option the
//! binary's help lists is in CLI.md; the README links both.

use std::process::Command;

fn read(path: &str) -> String {
    let p = format!("{}/{path}", env!("CARGO_MANIFEST_DIR"));
    std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{p}: {e}"))
}

/// The string literal after each `marker` in `text` (after `skip` commas first).
fn literals_after(text: &str, marker: &str, skip: usize) -> Vec<String> {
    let mut out = Vec::new();
    for (at, _) in text.match_indices(marker) {
        let mut rest = &text[at + marker.len()..];
        for _ in 0..skip {
            match rest.find(',') {
                Some(i) => rest = &rest[i + 1..],
                None => break,
            }
        }
        let rest = rest.trim_start();
        if let Some(lit) = rest.strip_prefix('"') {
            if let Some(end) = lit.find('"') {
                out.push(lit[..end].to_string());
            }
        }
    }
    out
}

/// `(METHOD, PATH)` of every `.route(...)` of the router in server/src/app.rs.
fn routes() -> Vec<(String, String)> {
    let app = read("server/src/app.rs");
    let mut out = Vec::new();
    for (at, _) in app.match_indices(".route(") {
        let rest = &app[at + ".route(".len()..];
        // The call ends where its parentheses balance.
        let mut depth = 1;
        let end = rest
            .char_indices()
            .find(|&(_, c)| {
                depth += match c {
                    '(' => 1,
                    ')' => -1,
                    _ => 0,
                };
                depth == 0
            })
            .map_or(rest.len(), |(i, _)| i);
        let call = &rest[..end];
        let path = call.trim_start().trim_start_matches('"');
        let path = &path[..path.find('"').unwrap()];
        for m in ["get", "put", "post", "delete"] {
            if call.contains(&format!("{m}(")) {
                out.push((m.to_ascii_uppercase(), path.to_string()));
            }
        }
    }
    out
}

#[test]
fn api_md_has_every_route_frame_error_code_and_metric() {
    let doc = read("docs/API.md");
    let rs = routes();
    assert!(rs.len() >= 28, "{rs:?}");
    for (m, p) in &rs {
        let named = doc.contains(&format!("`{m} {p}`"))
            || doc.contains(&format!(" {m} {p}"))
            || doc.contains(&format!("`{m} {p}?"))
            // `GET /api/trials/{id}, DELETE /api/trials/{id}`
            || doc.contains(&format!("{m} {p}`"));
        assert!(named, "docs/API.md does not describe {m} {p}");
    }
    for t in server::wire::Frame::TYPES {
        assert!(
            doc.contains(&format!("| `{t}` |")),
            "frame `{t}` missing from API.md"
        );
    }
    let mut codes = Vec::new();
    for f in [
        "api/mod.rs",
        "api/gains.rs",
        "api/run.rs",
        "api/status.rs",
        "api/trials.rs",
        "api/plots.rs",
        "catalog.rs",
        "faults.rs",
        "error.rs",
        "limits.rs",
        "security.rs",
        "app.rs",
    ] {
        let src = read(&format!("server/src/{f}"));
        codes.extend(literals_after(&src, "ApiError::invalid(", 0));
        codes.extend(literals_after(&src, "ApiError::conflict(", 0));
        codes.extend(literals_after(&src, "ApiError::new(", 1));
        codes.extend(literals_after(&src, "Self::new(", 1));
    }
    codes.push("too_many_connections".into());
    assert!(codes.len() > 30, "{codes:?}");
    for c in &codes {
        assert!(
            doc.contains(&format!("`{c}`")),
            "error code `{c}` missing from API.md"
        );
    }
    // Every metric is registered in `metrics.rs` under its exposed name, a string literal.
    let src = read("server/src/metrics.rs");
    let mut metrics: Vec<&str> = src
        .match_indices("\"labconsole_")
        .map(|(i, _)| {
            let name = &src[i + 1..];
            &name[..name.find('"').unwrap()]
        })
        .collect();
    metrics.dedup();
    assert!(metrics.len() >= 10, "{metrics:?}");
    for m in metrics {
        assert!(
            doc.contains(&format!("`{m}`")),
            "metric {m} missing from API.md"
        );
    }
}

#[test]
fn cli_md_has_every_command_and_option() {
    let doc = read("docs/CLI.md");
    let help = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_labconsole"))
            .args(args)
            .output()
            .unwrap();
        assert!(out.status.success(), "{args:?}");
        String::from_utf8(out.stdout).unwrap()
    };
    let top = help(&["--help"]);
    let commands: Vec<String> = top
        .lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next().map(String::from))
        .collect();
    assert!(commands.len() >= 5, "{top}");
    for c in &commands {
        assert!(
            doc.contains(&format!("| `{c}` |")),
            "command {c} missing from CLI.md"
        );
        if c == "help" {
            continue;
        }
        let text = help(&[c, "--help"]);
        for opt in text.split_whitespace().filter(|w| w.starts_with("--")) {
            let end = opt[2..]
                .find(|c: char| !(c.is_ascii_alphanumeric() || c == '-'))
                .map_or(opt.len(), |i| i + 2);
            let opt = &opt[..end];
            assert!(
                doc.contains(&format!("`{opt}")),
                "{c} {opt} missing from CLI.md"
            );
        }
    }
    let readme = read("README.md");
    for d in ["docs/API.md", "docs/CLI.md"] {
        assert!(
            readme.contains(&format!("]({d})")),
            "the README does not link {d}"
        );
    }
}
