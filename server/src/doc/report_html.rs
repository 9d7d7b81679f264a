//! The `compare --report DIR` document: `index.html` with the metrics tables (the papers'
//! values beside ours), the figures as small SVG files beside it, the gains of every
//! strategy, the plant parameters and the console's version. Self-contained: no script, no
//! style sheet or font from elsewhere, nothing the page fetches but the SVG files in DIR.
//!
//! **Deterministic.** The same experiment gives the same files byte for byte, except the one
//! line that names the version (`<p class="version">`), so a committed report can be checked
//! against a fresh run: the runs are seeded (bit-identical whatever the number of threads),
//! the figures depend only on the samples, and what a run does not fix is left out (wall
//! times and real-time factors, dates, paths).
//!
//! The page is XHTML-compatible HTML (every element closed, no named entities), so that an
//! XML parser reads it too.

use crate::doc::channels;
use crate::doc::figures::{self, Figure, Trace};
use crate::doc::report::{self, source_tables};
use crate::doc::series::Series;
use controller::experiment::Experiment;
use controller::rig::{RigKind, Strategy};
use controller::strategy::gain_defs;
use controller::trial::{run_trial_recorded, TrialResult};
use std::fmt::Write as _;

/// The rate at which a report's figures sample a run, Hz (a stored trial's default).
pub const SAMPLE_HZ: f64 = 100.0;

/// The start of the line that names the version (the only line that may differ between two
/// runs of the same report).
pub const VERSION_LINE: &str = "<p class=\"version\">";

/// What a comparison gave: each strategy's result, and the series of its first repeat.
pub struct Recorded {
    /// Metrics per strategy, in the order they ran.
    pub results: Vec<(Strategy, TrialResult)>,
    /// Repeat 0 of each strategy at [`SAMPLE_HZ`].
    pub series: Vec<(Strategy, Series)>,
}

/// Why a report cannot be made.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A strategy's trial failed.
    #[error("{strategy} trial failed: {why}")]
    Trial {
        /// The strategy.
        strategy: &'static str,
        /// Why.
        why: controller::trial::TrialError,
    },
    /// A figure could not be drawn.
    #[error(transparent)]
    Figure(#[from] figures::FigureError),
}

/// Runs every strategy of the experiment (as [`Experiment::run`], the same metrics) and keeps
/// the samples of each strategy's first repeat.
pub fn run_recorded(exp: &Experiment, workers: usize) -> Result<Recorded, ReportError> {
    let kind = exp.kind;
    let every = (exp.rate_hz / SAMPLE_HZ).round().max(1.0) as u64;
    let mut out = Recorded {
        results: Vec::new(),
        series: Vec::new(),
    };
    for &(strategy, gains) in &exp.strategies {
        let spec = exp.trial_spec(strategy, gains);
        let mut first = None;
        let result = run_trial_recorded(
            &spec,
            &exp.plan,
            workers,
            |r| (r == 0).then(|| (Series::new(kind), 0u64)),
            |rec, s| {
                if let Some((series, n)) = rec {
                    if n.is_multiple_of(every) {
                        series.push(kind, &channels::from_sample(s));
                    }
                    *n += 1;
                }
                true
            },
            |_, _, rec| {
                if let Some((series, _)) = rec {
                    first = Some(series);
                }
                Ok::<(), std::convert::Infallible>(())
            },
        )
        .map_err(|why| ReportError::Trial {
            strategy: strategy.name(),
            why,
        })?;
        out.results.push((strategy, result));
        out.series
            .push((strategy, first.unwrap_or_else(|| Series::new(kind))));
    }
    Ok(out)
}

fn esc(s: &str) -> String {
    figures::svg::escape(s)
}

/// The rig's name as the papers write it.
fn rig_title(kind: RigKind) -> &'static str {
    match kind {
        RigKind::Mapaman => "MaPaMan-I",
        RigKind::Rrr3 => "3-RRR",
    }
}

const STYLE: &str = "body { font-family: 'DejaVu Sans', sans-serif; max-width: 60em; margin: 2em auto; padding: 0 1em; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
thead th { background: #f3f3f3; }
figure { margin: 1em 0; }
figure img { max-width: 100%; height: auto; }
.version { color: #666; font-size: 0.9em; }";

/// The report's files: `index.html` first, then one SVG per figure; names relative to DIR.
pub fn files(
    exp: &Experiment,
    rec: &Recorded,
    version: &str,
) -> Result<Vec<(String, String)>, ReportError> {
    let (svgs, figs_html) = figure_files(exp, rec)?;
    let mut h = String::new();
    head(&mut h, exp, version);
    metrics(&mut h, exp, rec);
    let _ = writeln!(
        h,
        "<h2>Figures</h2>\n<p>The first repeat of each strategy, sampled at {SAMPLE_HZ} Hz; \
         traces over time are decimated to at most {} points (the minimum and maximum of each \
         bucket). Errors are desired − measured at the same run time.</p>",
        figures::MAX_POINTS
    );
    h.push_str(&figs_html);
    gains(&mut h, exp);
    plant(&mut h, exp);
    let mut out = vec![("index.html".to_string(), h)];
    out.extend(svgs);
    Ok(out)
}

/// Each figure's SVG file, and the HTML that shows them.
fn figure_files(
    exp: &Experiment,
    rec: &Recorded,
) -> Result<(Vec<(String, String)>, String), ReportError> {
    let kind = exp.kind;
    let traj = &exp.plan.traj.name;
    let mut svgs = Vec::new();
    let mut figs_html = String::new();
    let traces: Vec<Trace<'_>> = rec
        .series
        .iter()
        .map(|(s, series)| Trace {
            strategy: s.name(),
            series,
        })
        .collect();
    for fig in Figure::all(kind) {
        let what = fig.describe(kind);
        let title = format!("{traj} · {what}, repeat 0");
        let svg = figures::svg(fig, &title, &traces)?;
        let file = format!("{}.svg", fig.stem());
        let _ = writeln!(
            figs_html,
            "<figure><img src=\"{file}\" alt=\"{}\"/><figcaption>{}</figcaption></figure>",
            esc(&title),
            esc(&what)
        );
        svgs.push((file, svg));
    }
    Ok((svgs, figs_html))
}

/// The document's head, title and the experiment's description.
fn head(h: &mut String, exp: &Experiment, version: &str) {
    let kind = exp.kind;
    let traj = &exp.plan.traj.name;
    let names: Vec<&str> = exp.strategies.iter().map(|(s, _)| s.name()).collect();
    let _ = writeln!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\"/>"
    );
    let _ = writeln!(
        h,
        "<title>labconsole report: {} · {}</title>\n<style>\n{STYLE}\n</style>\n</head>\n<body>",
        rig_title(kind),
        esc(traj)
    );
    let _ = writeln!(
        h,
        "<h1>{} · {}: {}</h1>",
        rig_title(kind),
        esc(traj),
        names.join(", ")
    );
    let _ = writeln!(h, "<p>{}</p>", esc(&report::heading(exp)));
    let _ = writeln!(
        h,
        "<p>Sensor draws: {}. Simulated plant; errors in degrees and millimetres, the maximum \
         and the RMS over each run, averaged over the runs.</p>",
        if exp.paired {
            "paired (every strategy sees the same seeds)"
        } else {
            "unpaired (each strategy its own)"
        }
    );
    let _ = writeln!(h, "{VERSION_LINE}version {}</p>", esc(version));
}

/// The metrics, one table per error source.
fn metrics(h: &mut String, exp: &Experiment, rec: &Recorded) {
    let _ = writeln!(h, "<h2>Metrics</h2>\n<p>{}</p>", esc(report::PAPER_NOTE));
    for t in source_tables(exp, &rec.results, true) {
        let n = t.channels.len();
        let _ = writeln!(h, "<h3>{}</h3>\n<table>\n<thead>", esc(t.title));
        let _ = writeln!(
            h,
            "<tr><th rowspan=\"2\">strategy</th><th colspan=\"{n}\">max error</th><th colspan=\"{n}\">RMS error</th></tr>"
        );
        let heads: String = t.channels.iter().map(|c| format!("<th>{c}</th>")).collect();
        let _ = writeln!(h, "<tr>{heads}{heads}</tr>\n</thead>\n<tbody>");
        for row in &t.rows {
            let cells: String = row
                .max
                .iter()
                .chain(&row.rms)
                .map(|c| format!("<td>{}</td>", esc(c)))
                .collect();
            let _ = writeln!(h, "<tr><td>{}</td>{cells}</tr>", esc(&row.label));
        }
        let _ = writeln!(h, "</tbody>\n</table>");
    }
}

/// Every strategy's gains.
fn gains(h: &mut String, exp: &Experiment) {
    let kind = exp.kind;
    let names: Vec<&str> = exp.strategies.iter().map(|(s, _)| s.name()).collect();
    let _ = writeln!(
        h,
        "<h2>Gains</h2>\n<table>\n<thead><tr><th>gain</th><th>unit</th>"
    );
    for n in &names {
        let _ = write!(h, "<th>{n}</th>");
    }
    let _ = writeln!(h, "</tr></thead>\n<tbody>");
    let mut gain_names: Vec<(&str, &str)> = Vec::new();
    for (s, _) in &exp.strategies {
        for d in gain_defs(kind, *s) {
            if !gain_names.iter().any(|(n, _)| *n == d.name) {
                gain_names.push((d.name, d.unit));
            }
        }
    }
    for (g, unit) in gain_names {
        let _ = write!(h, "<tr><td>{g}</td><td>{}</td>", esc(unit));
        for (s, gains) in &exp.strategies {
            let v = gains
                .get(kind, *s, g)
                .map_or("—".to_string(), |v| format!("{v}"));
            let _ = write!(h, "<td>{v}</td>");
        }
        let _ = writeln!(h, "</tr>");
    }
    let _ = writeln!(h, "</tbody>\n</table>");
}

/// The plant's parameters.
fn plant(h: &mut String, exp: &Experiment) {
    let _ = writeln!(
        h,
        "<h2>Plant parameters</h2>\n<table>\n<thead><tr><th>parameter</th><th>value</th><th>unit</th><th>what</th></tr></thead>\n<tbody>"
    );
    for d in controller::params::PLANT_PARAMS {
        let _ = writeln!(
            h,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            d.name,
            (d.get)(&exp.params),
            esc(d.unit),
            esc(d.doc)
        );
    }
    let _ = writeln!(h, "</tbody>\n</table>\n</body>\n</html>");
}
