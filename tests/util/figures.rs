//! Checks of a figure's SVG, shared by the endpoint and report tests: well-formed XML, both
//! axes labelled with their unit, one trace per strategy (the backend's `trace strategy-NAME`
//! class), the desired motion on tracking figures only, and a legend naming each.

/// Parses XML (the report's HTML too: it is XHTML-compatible, with its doctype).
pub fn parse_xml(text: &str) -> roxmltree::Document<'_> {
    let opt = roxmltree::ParsingOptions {
        allow_dtd: true,
        ..Default::default()
    };
    roxmltree::Document::parse_with_options(text, opt)
        .unwrap_or_else(|e| panic!("not well-formed: {e}\n{}", &text[..text.len().min(400)]))
}

/// The axis labels a figure must have: (x, y).
fn labels(kind: &str, axis: &str) -> (String, String) {
    let unit = if matches!(axis, "roll" | "pitch") {
        "°"
    } else {
        "mm"
    };
    match (kind, axis) {
        ("tracking", "path") => ("x (mm)".into(), "y (mm)".into()),
        ("error", "path") => ("time (s)".into(), "path error (mm)".into()),
        ("tracking", a) => ("time (s)".into(), format!("{a} ({unit})")),
        (_, a) => ("time (s)".into(), format!("{a} error ({unit})")),
    }
}

/// Checks one figure of `kind` (`tracking`, `error`) of `axis` over `strategies`.
pub fn check_figure(svg: &str, kind: &str, axis: &str, strategies: &[&str]) {
    let doc = parse_xml(svg);
    let root = doc.root_element();
    assert_eq!(root.tag_name().name(), "svg");
    assert!(root.attribute("width").is_some() && root.attribute("height").is_some());
    let texts: Vec<&str> = doc
        .descendants()
        .filter(|n| n.has_tag_name("text"))
        .filter_map(|n| n.text())
        .collect();
    let (x, y) = labels(kind, axis);
    for l in [&x, &y] {
        assert!(
            texts.contains(&l.as_str()),
            "{kind}-{axis}: no axis label {l}: {texts:?}"
        );
    }
    let class_count = |c: &str| {
        doc.descendants()
            .filter(|n| n.attribute("class") == Some(c))
            .count()
    };
    let traces: Vec<_> = doc
        .descendants()
        .filter(|n| {
            n.attribute("class")
                .is_some_and(|c| c.starts_with("trace "))
        })
        .collect();
    assert_eq!(traces.len(), strategies.len(), "{kind}-{axis}: traces");
    for s in strategies {
        let class = format!("trace strategy-{s}");
        assert_eq!(class_count(&class), 1, "{kind}-{axis}: {class}");
        let t = traces
            .iter()
            .find(|n| n.attribute("class") == Some(class.as_str()))
            .unwrap();
        assert_eq!(t.tag_name().name(), "polyline");
        let points = t.attribute("points").unwrap().split(' ').count();
        assert!(points > 50, "{kind}-{axis}: {s} has {points} points");
    }
    let desired = usize::from(kind == "tracking");
    assert_eq!(class_count("desired"), desired, "{kind}-{axis}: desired");
    let legend: Vec<&str> = doc
        .descendants()
        .filter(|n| n.has_tag_name("text") && n.attribute("class") == Some("legend"))
        .filter_map(|n| n.text())
        .collect();
    let mut want: Vec<&str> = strategies.to_vec();
    if desired == 1 {
        want.insert(0, "desired");
    }
    assert_eq!(legend, want, "{kind}-{axis}: legend");
}
