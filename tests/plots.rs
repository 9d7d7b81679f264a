//! `GET /api/trials/{id}/plot.svg|png` against the real binary on port 0: every figure of
//! both rigs well-formed, with units on its axes, one trace per strategy and a legend; the PNG
//! decodes at the SVG's size and is not blank; bad queries, unknown trials and trials without
//! samples are 4xx in the error shape.

use crate::util;

use serde_json::{json, Value};
use util::figures::{check_figure, parse_xml};
use util::{assert_error, wait_trial, Server};

fn trial(s: &Server, body: Value) -> i64 {
    let (code, doc) = s.call("POST", "/api/trials", Some(body));
    assert_eq!(code, 202, "{doc}");
    doc["id"].as_i64().unwrap()
}

fn get(s: &Server, path: &str) -> (u16, String, Vec<u8>) {
    let (code, headers, body) = s.raw("GET", path, &[], b"");
    let ct = headers
        .iter()
        .find(|(k, _)| k == "content-type")
        .map(|(_, v)| v.clone())
        .unwrap_or_default();
    (code, ct, body)
}

fn error(s: &Server, path: &str, status: u16, code: &str) {
    let (got, ct, body) = get(s, path);
    assert!(ct.starts_with("application/json"), "{path}: {ct}");
    let v: Value = serde_json::from_slice(&body).unwrap();
    assert_error(got, &v, status, code);
}

/// Every axis of a rig, tracking and error: each SVG checked, as `check_figure` says.
fn every_figure(s: &Server, id: i64, axes: &[&str], strategies: &[&str]) {
    for axis in axes {
        for kind in ["tracking", "error"] {
            let (code, ct, body) = get(
                s,
                &format!("/api/trials/{id}/plot.svg?kind={kind}&axis={axis}&repeat=0"),
            );
            assert_eq!(code, 200, "{}", String::from_utf8_lossy(&body));
            assert_eq!(ct, "image/svg+xml");
            check_figure(&String::from_utf8(body).unwrap(), kind, axis, strategies);
        }
    }
}

#[test]
fn mapaman_figures_overlay_every_strategy_with_units_and_a_png_of_the_same() {
    let s = Server::start("mapaman");
    let id = trial(
        &s,
        json!({"trajectory": "bicycle8:duration_s=20", "repeats": 2}),
    );
    assert_eq!(wait_trial(&s, id, 120)["state"], "done");
    let all = ["single", "dual", "double-dual"];
    every_figure(&s, id, &["roll", "pitch", "heave"], &all);

    // The defaults: roll tracking of repeat 0; repeat 1 is another picture of the same axes.
    let (_, _, default) = get(&s, &format!("/api/trials/{id}/plot.svg"));
    let (_, _, explicit) = get(
        &s,
        &format!("/api/trials/{id}/plot.svg?kind=tracking&axis=roll&repeat=0"),
    );
    assert_eq!(default, explicit);
    let (code, _, other) = get(&s, &format!("/api/trials/{id}/plot.svg?repeat=1"));
    assert_eq!(code, 200);
    assert_ne!(other, default);

    let (code, ct, png) = get(
        &s,
        &format!("/api/trials/{id}/plot.png?kind=error&axis=heave"),
    );
    assert_eq!((code, ct.as_str()), (200, "image/png"));
    let svg = String::from_utf8(
        get(
            &s,
            &format!("/api/trials/{id}/plot.svg?kind=error&axis=heave"),
        )
        .2,
    )
    .unwrap();
    let doc = parse_xml(&svg);
    let size = |a: &str| {
        doc.root_element()
            .attribute(a)
            .unwrap()
            .parse::<u32>()
            .unwrap()
    };
    let mut reader = png::Decoder::new(std::io::Cursor::new(png))
        .read_info()
        .unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), (size("width"), size("height")));
    // Ink: text, axes and traces are drawn (a picture without fonts or lines would be white).
    let px = info.color_type.samples();
    let dark = buf[..info.buffer_size()]
        .chunks(px)
        .filter(|p| p[..3].iter().all(|c| *c < 96))
        .count();
    assert!(dark > 2_000, "{dark} dark pixels");
}

#[test]
fn the_3rrr_path_and_its_axes() {
    let s = Server::start("rrr3");
    let id = trial(&s, json!({"repeats": 1}));
    assert_eq!(wait_trial(&s, id, 120)["state"], "done");
    every_figure(&s, id, &["path", "x", "y"], &["single", "dual"]);
    // The default figure of this rig is the path, y against x with equal scales: the desired
    // circle is as wide as it is high in pixels.
    let svg = String::from_utf8(get(&s, &format!("/api/trials/{id}/plot.svg")).2).unwrap();
    let doc = parse_xml(&svg);
    let desired = doc
        .descendants()
        .find(|n| n.attribute("class") == Some("desired"))
        .unwrap();
    let pts: Vec<(f64, f64)> = desired
        .attribute("points")
        .unwrap()
        .split(' ')
        .map(|p| {
            let (x, y) = p.split_once(',').unwrap();
            (x.parse().unwrap(), y.parse().unwrap())
        })
        .collect();
    let extent = |f: fn(&(f64, f64)) -> f64| {
        let v: Vec<f64> = pts.iter().map(f).collect();
        v.iter().cloned().fold(f64::MIN, f64::max) - v.iter().cloned().fold(f64::MAX, f64::min)
    };
    let (w, h) = (extent(|p| p.0), extent(|p| p.1));
    assert!(w > 300.0 && (w - h).abs() <= 0.02 * w, "{w} x {h} px");
    error(
        &s,
        &format!("/api/trials/{id}/plot.svg?axis=roll"),
        422,
        "invalid_axis",
    );
}

#[test]
fn bad_queries_unknown_trials_and_trials_without_samples_are_refused() {
    let s = Server::start("mapaman");
    error(&s, "/api/trials/999/plot.svg", 404, "not_found");
    error(&s, "/api/trials/999/plot.png", 404, "not_found");
    // A long trial keeps the worker busy, so the next one stays queued without samples.
    let busy = trial(&s, json!({"repeats": 100}));
    let queued = trial(&s, json!({"repeats": 1, "strategy": "dual"}));
    for ext in ["svg", "png"] {
        let p = |q: &str| format!("/api/trials/{queued}/plot.{ext}{q}");
        error(&s, &p(""), 404, "no_samples");
        error(&s, &p("?kind=bode"), 422, "invalid_kind");
        error(&s, &p("?axis=path"), 422, "invalid_axis");
        error(&s, &p("?axis=%00roll"), 422, "invalid_axis");
        error(&s, &p("?repeat=1"), 422, "invalid_repeat");
        error(&s, &p("?repeat=4294967296"), 400, "bad_request");
        error(&s, &p("?repeat=-1"), 400, "bad_request");
        error(&s, &p("?colour=red"), 400, "bad_request");
    }
    for id in [queued, busy] {
        let (code, doc) = s.call("POST", &format!("/api/trials/{id}/cancel"), None);
        assert_eq!(code, 200, "{doc}");
    }
}
