//! `compare --report DIR` against the real binary: the committed reports under docs/report/
//! are what `scripts/report` produces (regenerated here into a temporary directory, the
//! version line apart), and every report is self-contained and well-formed, its figures with
//! units on their axes and one trace per strategy.

use crate::util;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;
use util::figures::{check_figure, parse_xml};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The `report compare ...` lines of scripts/report, as argument lists.
fn script_lines() -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(root().join("scripts/report")).unwrap();
    let lines: Vec<Vec<String>> = text
        .lines()
        .filter(|l| l.starts_with("report compare "))
        .map(|l| l.split_whitespace().skip(1).map(String::from).collect())
        .collect();
    assert_eq!(lines.len(), 2, "scripts/report: {text}");
    lines
}

/// The value after `--report`.
fn report_dir(args: &[String]) -> &str {
    let i = args.iter().position(|a| a == "--report").unwrap();
    &args[i + 1]
}

fn files(dir: &Path) -> BTreeSet<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect()
}

/// The text without its version line (the one line a rebuild may change).
fn without_version(text: &str) -> String {
    text.lines()
        .filter(|l| !l.starts_with(server::doc::report_html::VERSION_LINE))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The strategies a report compares, from its first table's rows.
fn strategies(dir: &Path) -> Vec<String> {
    let html = std::fs::read_to_string(dir.join("index.html")).unwrap();
    let doc = parse_xml(&html);
    let table = doc.descendants().find(|n| n.has_tag_name("tbody")).unwrap();
    table
        .children()
        .filter(|n| n.has_tag_name("tr"))
        .filter_map(|tr| tr.children().find(|c| c.has_tag_name("td")))
        .filter_map(|td| td.text().map(str::to_string))
        .filter(|s| !s.ends_with('%'))
        .collect()
}

/// A report: index.html parses as XML, fetches nothing from elsewhere (no script, no
/// style sheet, every `src`/`href` a file in the directory), shows the version, the tables
/// with the papers' values, the gains and plant parameters; each figure is well-formed with
/// labelled axes and one trace per strategy.
fn check_report(dir: &Path, rig: &str) {
    let html = std::fs::read_to_string(dir.join("index.html")).unwrap();
    let doc = parse_xml(&html);
    let names = files(dir);
    let mut figures = 0;
    for n in doc.descendants().filter(|n| n.is_element()) {
        let tag = n.tag_name().name();
        assert!(
            !matches!(tag, "script" | "link" | "iframe" | "object"),
            "<{tag}> in {dir:?}"
        );
        for a in n.attributes() {
            if matches!(a.name(), "src" | "href") {
                let v = a.value();
                assert!(
                    !v.contains('/') && !v.contains(':') && names.contains(v),
                    "{dir:?}: {} = {v} is not a file beside index.html",
                    a.name()
                );
                figures += usize::from(v.ends_with(".svg"));
            }
        }
    }
    assert!(!html.contains("url("), "the style fetches something");
    assert_eq!(figures, 6, "{dir:?}");
    for want in [
        "version 0.1.0+",
        "[in brackets: the paper",
        "<h2>Gains</h2>",
        "backlash_deg",
    ] {
        assert!(html.contains(want), "{dir:?} lacks {want}");
    }
    let paper = if rig == "mapaman" { "1.32]" } else { "4.71]" };
    assert!(html.contains(paper), "{dir:?}: no paper value {paper}");
    let strategies = strategies(dir);
    let want: &[&str] = if rig == "mapaman" {
        &["single", "dual", "double-dual"]
    } else {
        &["single", "dual"]
    };
    assert_eq!(strategies, want, "{dir:?}");
    for f in names.iter().filter(|f| f.ends_with(".svg")) {
        let svg = std::fs::read_to_string(dir.join(f)).unwrap();
        let kind = if f.starts_with("tracking") {
            "tracking"
        } else {
            "error"
        };
        let axis = f.trim_end_matches(".svg").split('-').nth(1).unwrap();
        check_figure(&svg, kind, axis, want);
    }
}

/// Regenerates every report of scripts/report into a temporary directory: the committed
/// files are the same (the same names; the same bytes except the version line). A change
/// that moves the results must commit the regenerated report (`scripts/report`).
#[test]
fn the_committed_reports_are_what_the_script_produces() {
    let tmp = tempfile::tempdir().unwrap();
    for args in script_lines() {
        let committed = root().join(report_dir(&args));
        let fresh = tmp.path().join(committed.file_name().unwrap());
        let mut run = args.clone();
        let i = run.iter().position(|a| a == "--report").unwrap();
        run[i + 1] = fresh.display().to_string();
        let out = Command::new(env!("CARGO_BIN_EXE_labconsole"))
            .args(&run)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{run:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let rig = &args[args.iter().position(|a| a == "--rig").unwrap() + 1];
        check_report(&fresh, rig);
        assert_eq!(
            files(&fresh),
            files(&committed),
            "{committed:?}: run scripts/report"
        );
        for f in files(&fresh) {
            let a = std::fs::read_to_string(fresh.join(&f)).unwrap();
            let b = std::fs::read_to_string(committed.join(&f)).unwrap();
            assert!(
                without_version(&a) == without_version(&b),
                "{committed:?}/{f} differs from what scripts/report produces now: run scripts/report"
            );
        }
    }
}

/// A DIR that cannot be a directory is refused with a sentence before anything runs.
#[test]
fn a_report_dir_that_cannot_be_made_is_a_usage_error() {
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("a-file");
    std::fs::write(&file, "x").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_labconsole"))
        .args(["compare", "--repeats", "1", "--report"])
        .arg(&file)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--report: cannot create the directory"),
        "{err}"
    );
    assert!(
        out.stdout.is_empty(),
        "it ran: {}",
        String::from_utf8_lossy(&out.stdout)
    );
}
