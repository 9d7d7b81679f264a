//! docs/API.md and docs/CLI.md are kept true where it is cheap: every route of the router,
//! WebSocket frame type, error code and metric is in API.md, each error code in one row of its
//! status table with the status the server answers it with; every command and option the
//! binary's help lists is in CLI.md; the README links both.

use std::process::Command;

fn read(path: &str) -> String {
    let p = format!("{}/{path}", env!("CARGO_MANIFEST_DIR"));
    std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{p}: {e}"))
}

/// Every source file of the server outside its tests: (its path under server/src, its code).
fn server_sources() -> Vec<(String, String)> {
    let dir = std::path::PathBuf::from(format!("{}/server/src", env!("CARGO_MANIFEST_DIR")));
    let mut out = Vec::new();
    let mut todo = vec![dir.clone()];
    while let Some(p) = todo.pop() {
        if p.is_dir() {
            todo.extend(std::fs::read_dir(&p).unwrap().map(|e| e.unwrap().path()));
        } else if p.extension().is_some_and(|e| e == "rs") {
            let text = std::fs::read_to_string(&p).unwrap();
            let code = text.split("#[cfg(test)]").next().unwrap_or("").to_string();
            let name = p.strip_prefix(&dir).unwrap_or(&p).display().to_string();
            out.push((name, code));
        }
    }
    out.sort();
    out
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

/// `(METHOD, PATH)` of every `.route(...)` of the router in server/src/edge/app.rs.
fn routes() -> Vec<(String, String)> {
    let app = read("server/src/edge/app.rs");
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
    for t in server::doc::wire::Frame::TYPES {
        assert!(
            doc.contains(&format!("| `{t}` |")),
            "frame `{t}` missing from API.md"
        );
    }
    let mut codes = Vec::new();
    for (_, src) in server_sources() {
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
    let src = read("server/src/service/metrics.rs");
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

/// The status of each error code in docs/API.md's table of statuses (`| 409 | `a`, `b` | ...`).
fn documented_statuses(doc: &str) -> Vec<(u16, String)> {
    let mut out = Vec::new();
    for line in doc.lines() {
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        let Some(status) = cells.get(1).and_then(|c| c.parse::<u16>().ok()) else {
            continue;
        };
        if !(400..600).contains(&status) {
            continue;
        }
        for code in cells[2].split(',') {
            let code = code.trim().trim_matches('`');
            if !code.is_empty() {
                out.push((status, code.to_string()));
            }
        }
    }
    out
}

/// One meaning per code: every error code is in one row of API.md's status table, and every
/// place in the server that answers with a code gives it that row's status (a code the handlers
/// answered with two statuses, `busy` as 429 and as 503, was how the two drifted apart).
#[test]
fn every_error_code_has_one_status_in_the_docs_and_in_the_code() {
    let doc = read("docs/API.md");
    let table = documented_statuses(&doc);
    assert!(table.len() > 40, "{table:?}");
    let mut status_of = std::collections::BTreeMap::new();
    for (st, code) in &table {
        if let Some(other) = status_of.insert(code.clone(), *st) {
            assert_eq!(other, *st, "`{code}` is documented as {other} and as {st}");
        }
    }
    // (constructor, how many arguments come before the code, the status it gives).
    let fixed = [
        ("ApiError::invalid(", 0, Some(422)),
        ("ApiError::conflict(", 0, Some(409)),
        ("ApiError::new(StatusCode::", 1, None),
        ("ApiError::new(\n", 1, None),
        ("Self::new(StatusCode::", 1, None),
    ];
    let mut seen = 0;
    let mut problems = Vec::new();
    for (name, src) in server_sources() {
        for (marker, skip, status) in fixed {
            for (at, _) in src.match_indices(marker) {
                let call = &src[at..];
                let status = status.or_else(|| status_named(call));
                let Some(code) = literal_at(&call[marker.len()..], skip) else {
                    continue;
                };
                let Some(status) = status else { continue };
                match status_of.get(&code) {
                    None => problems.push(format!("{name}: `{code}` is not in the table")),
                    Some(&want) if want != status => problems.push(format!(
                        "{name}: `{code}` answered with {status}; the table says {want}"
                    )),
                    Some(_) => {}
                }
                seen += 1;
            }
        }
    }
    assert!(seen > 40, "only {seen} error sites found");
    problems.sort();
    problems.dedup();
    assert!(
        problems.is_empty(),
        "docs/API.md's status table and the server disagree:\n{}",
        problems.join("\n")
    );
}

/// The string literal that starts `rest` after `skip` commas (of this call only: none if
/// something else stands there).
fn literal_at(mut rest: &str, skip: usize) -> Option<String> {
    for _ in 0..skip {
        rest = &rest[rest.find(',')? + 1..];
    }
    let lit = rest.trim_start().strip_prefix('"')?;
    Some(lit[..lit.find('"')?].to_string())
}

/// The status of an `ApiError::new(StatusCode::NAME, ...)` call, by the constant's name.
fn status_named(call: &str) -> Option<u16> {
    let at = call.find("StatusCode::")? + "StatusCode::".len();
    let name: String = call[at..]
        .chars()
        .take_while(|c| c.is_ascii_uppercase() || *c == '_')
        .collect();
    Some(match name.as_str() {
        "BAD_REQUEST" => 400,
        "UNAUTHORIZED" => 401,
        "FORBIDDEN" => 403,
        "NOT_FOUND" => 404,
        "METHOD_NOT_ALLOWED" => 405,
        "CONFLICT" => 409,
        "PAYLOAD_TOO_LARGE" => 413,
        "UNSUPPORTED_MEDIA_TYPE" => 415,
        "MISDIRECTED_REQUEST" => 421,
        "UNPROCESSABLE_ENTITY" => 422,
        "TOO_MANY_REQUESTS" => 429,
        "INTERNAL_SERVER_ERROR" => 500,
        "SERVICE_UNAVAILABLE" => 503,
        other => panic!("a status the test does not know: {other}"),
    })
}
