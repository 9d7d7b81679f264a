//! The papers' figures, drawn from stored sample series: the one place that draws them, for
//! `GET /api/trials/{id}/plot.svg|png` and for the `compare --report` document.
//!
//! A figure is a [`Kind`] (`tracking`: desired and measured; `error`: desired − measured at
//! the same run time, the sign of the papers' plots and of every other surface) of an [`Axis`], with one trace per strategy (the same repeat of each).
//! MaPaMan-I: roll and pitch in degrees, heave in mm, measured by the `computed` source (FK of
//! the rocker and strut encoders, the `*_fb_*` channels) over time in seconds. 3-RRR: x and y
//! in mm as the tablet measures them over time, and `path`: tracking is the path itself (y
//! against x, equal scales), error its distance from the desired point. The tablet samples at
//! 100 Hz behind a delay and its value holds in between, so the plotted tablet error includes
//! that lag (speed × delay); the metrics instead compare each tablet sample with the desired
//! point of its own sampling time.
//!
//! Traces over time are decimated with [`Series::decimate`] (each bucket's min and max, so a
//! long trial keeps its envelope in a small file); the error is formed per sample first. A
//! path (y against x) is thinned by a stride instead, since min and max per column would pair
//! an x with a y of another sample. Samples without a value (no tablet reading yet) are left
//! out of a trace.
//!
//! Plotters lays out the axes, ticks, labels and legend; [`svg::SvgBackend`] writes them with a
//! class on each element: `desired`, `trace strategy-NAME` (one polyline per strategy),
//! `legend`. The output depends only on the samples and the title (no clock, no fonts), so the
//! same trial always gives the same bytes.

pub mod heatmap;
pub mod png;
pub mod svg;

use crate::doc::series::Series;
use controller::rig::RigKind;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::cell::RefCell;
use std::rc::Rc;

/// Points per trace over time at most (min and max of 400 buckets, about two per pixel).
pub const MAX_POINTS: usize = 800;
/// Points of a path (y against x) at most.
const MAX_PATH_POINTS: usize = 1500;

/// What a figure shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// Desired and measured.
    Tracking,
    /// Desired − measured.
    Error,
}

/// A task-space axis of a rig, or the 3-RRR's path.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Axis {
    /// Its name without its unit (`roll`); a query takes it or [`Axis::full`] (`roll_deg`).
    pub name: &'static str,
    /// Its name with its unit, as every other surface names it (`roll_deg`; `path` has none).
    pub full: &'static str,
    /// Its unit (`°`, `mm`).
    pub unit: &'static str,
    /// The desired channel(s): one, or x and y for the path.
    desired: &'static [&'static str],
    /// The measured channel(s), as `desired`.
    measured: &'static [&'static str],
}

const fn axis(
    (name, full): (&'static str, &'static str),
    unit: &'static str,
    desired: &'static [&'static str],
    measured: &'static [&'static str],
) -> Axis {
    Axis {
        name,
        full,
        unit,
        desired,
        measured,
    }
}

const MAPAMAN_AXES: [Axis; 3] = [
    axis(("roll", "roll_deg"), "°", &["roll_d_deg"], &["roll_fb_deg"]),
    axis(
        ("pitch", "pitch_deg"),
        "°",
        &["pitch_d_deg"],
        &["pitch_fb_deg"],
    ),
    axis(
        ("heave", "heave_mm"),
        "mm",
        &["heave_d_mm"],
        &["heave_fb_mm"],
    ),
];
const RRR3_AXES: [Axis; 3] = [
    axis(
        ("path", "path"),
        "mm",
        &["x_d_mm", "y_d_mm"],
        &["x_tab_mm", "y_tab_mm"],
    ),
    axis(("x", "x_mm"), "mm", &["x_d_mm"], &["x_tab_mm"]),
    axis(("y", "y_mm"), "mm", &["y_d_mm"], &["y_tab_mm"]),
];

/// The axes of a rig, the default first.
pub fn axes(rig: RigKind) -> &'static [Axis] {
    match rig {
        RigKind::Mapaman => &MAPAMAN_AXES,
        RigKind::Rrr3 => &RRR3_AXES,
    }
}

/// One figure: a kind of an axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Figure {
    /// Tracking or error.
    pub kind: Kind,
    /// The axis.
    pub axis: Axis,
}

impl Figure {
    /// The figure a query names (`kind` default `tracking`, `axis` default the rig's first),
    /// or the error code and sentence.
    pub fn parse(
        rig: RigKind,
        kind: Option<&str>,
        axis: Option<&str>,
    ) -> Result<Figure, (&'static str, String)> {
        let kind = match kind.unwrap_or("tracking") {
            "tracking" => Kind::Tracking,
            "error" => Kind::Error,
            k => {
                return Err((
                    "invalid_kind",
                    format!(
                        "unknown figure kind `{}`; kinds: tracking, error",
                        trajectories::quote(k)
                    ),
                ))
            }
        };
        let all = axes(rig);
        let axis = match axis {
            None => all[0],
            Some(a) => *all
                .iter()
                .find(|x| x.name == a || x.full == a)
                .ok_or_else(|| {
                    (
                        "invalid_axis",
                        format!(
                            "no axis `{}` on {}; axes: {}",
                            trajectories::quote(a),
                            rig.name(),
                            all.iter().map(|x| x.full).collect::<Vec<_>>().join(", ")
                        ),
                    )
                })?,
        };
        Ok(Figure { kind, axis })
    }

    /// Every figure of a rig, in report order: per axis, tracking then error.
    pub fn all(rig: RigKind) -> Vec<Figure> {
        axes(rig)
            .iter()
            .flat_map(|&axis| [Kind::Tracking, Kind::Error].map(|kind| Figure { kind, axis }))
            .collect()
    }

    /// A file name stem: `tracking-roll`.
    pub fn stem(&self) -> String {
        let k = match self.kind {
            Kind::Tracking => "tracking",
            Kind::Error => "error",
        };
        format!("{k}-{}", self.axis.name)
    }

    /// The channels the figure reads.
    pub fn channels(&self) -> Vec<&'static str> {
        self.axis
            .desired
            .iter()
            .chain(self.axis.measured)
            .copied()
            .collect()
    }

    /// What it shows, in words: `roll: desired and computed`, `roll error: desired − computed`.
    pub fn describe(&self, rig: RigKind) -> String {
        let source = match rig {
            RigKind::Mapaman => "computed",
            RigKind::Rrr3 => "tablet",
        };
        match (self.kind, self.axis.name) {
            (Kind::Tracking, "path") => format!("path: desired and {source}"),
            (Kind::Error, "path") => format!("path error: |desired − {source}|"),
            (Kind::Tracking, a) => format!("{a}: desired and {source}"),
            (Kind::Error, a) => format!("{a} error: desired − {source}"),
        }
    }
}

/// One strategy's series.
pub struct Trace<'a> {
    /// The strategy's name.
    pub strategy: &'a str,
    /// Its samples (at least the figure's channels).
    pub series: &'a Series,
}

/// Why a figure could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FigureError {
    /// Nothing to draw: no trace, or no sample with a value.
    #[error("{0}")]
    NoSamples(String),
    /// No font to draw a PNG's text with.
    #[error(
        "this machine has no font to draw the PNG's text with: install one (Debian: \
         fonts-dejavu-core) or ask for plot.svg"
    )]
    NoFont,
    /// A heat map whose cells do not match its axes.
    #[error("a heat map needs a value (or none) per pair of axis values")]
    HeatMapShape,
    /// Drawing or rendering failed (a bug): the drawing library's sentence.
    #[error("{0}")]
    Draw(String),
}

/// A line to draw, in data coordinates.
struct Line {
    class: String,
    label: String,
    color: RGBColor,
    width: u32,
    pts: Vec<(f64, f64)>,
}

/// A strategy's colour (the same in every figure).
/// The error of sample `k`: desired − measured (the papers' sign, every surface's), or for the
/// path the distance between the two points.
fn error_at(d: &[&[f32]], m: &[&[f32]], k: usize, path: bool) -> f32 {
    if path {
        (d[0][k] - m[0][k]).hypot(d[1][k] - m[1][k])
    } else {
        d[0][k] - m[0][k]
    }
}

/// One colour per strategy, the dashboard's too (`web/dom.js`, `STRATEGY_COLORS`).
pub const STRATEGY_COLORS: [(&str, RGBColor); 3] = [
    ("single", RGBColor(0x3b, 0x8e, 0xea)),
    ("dual", RGBColor(0xf0, 0x8a, 0x24)),
    ("double-dual", RGBColor(0x22, 0xb3, 0x5e)),
];

fn color(strategy: &str) -> RGBColor {
    STRATEGY_COLORS
        .iter()
        .find(|(s, _)| *s == strategy)
        .map_or(RGBColor(0x94, 0x67, 0xbd), |(_, c)| *c)
}

/// A column of a series, or a sentence naming what is missing.
fn col<'a>(s: &'a Series, name: &str, strategy: &str) -> Result<&'a [f32], FigureError> {
    s.col(name).ok_or_else(|| {
        FigureError::NoSamples(format!("the series of {strategy} has no channel {name}"))
    })
}

/// `(t, v)` decimated to [`MAX_POINTS`], samples without a value left out.
fn over_time(t_s: &[f64], v: Vec<f32>) -> Vec<(f64, f64)> {
    let one = Series {
        t_s: t_s.to_vec(),
        names: vec!["v"],
        cols: vec![v],
    }
    .decimate(MAX_POINTS);
    finite(
        one.t_s
            .iter()
            .copied()
            .zip(one.cols[0].iter().map(|v| f64::from(*v))),
    )
}

fn finite(pts: impl Iterator<Item = (f64, f64)>) -> Vec<(f64, f64)> {
    pts.filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect()
}

/// `(x, y)` pairs thinned by a stride to at most [`MAX_PATH_POINTS`].
fn path(x: &[f32], y: &[f32]) -> Vec<(f64, f64)> {
    let stride = x.len().div_ceil(MAX_PATH_POINTS).max(1);
    finite(
        x.iter()
            .zip(y)
            .step_by(stride)
            .map(|(a, b)| (f64::from(*a), f64::from(*b))),
    )
}

/// The SVG text of a figure with a title over the traces (one per strategy, drawn in order).
pub fn svg(fig: Figure, title: &str, traces: &[Trace<'_>]) -> Result<String, FigureError> {
    let Some(first) = traces.first() else {
        return Err(FigureError::NoSamples("no series to draw".into()));
    };
    let ax = fig.axis;
    let is_path = ax.desired.len() == 2;
    let mut lines = Vec::new();
    if fig.kind == Kind::Tracking {
        // The desired motion is the trial's plan, the same for every strategy.
        let s = first.series;
        let pts = if is_path {
            let (x, y) = (
                col(s, ax.desired[0], first.strategy)?,
                col(s, ax.desired[1], first.strategy)?,
            );
            path(x, y)
        } else {
            over_time(&s.t_s, col(s, ax.desired[0], first.strategy)?.to_vec())
        };
        lines.push(Line {
            class: "desired".into(),
            label: "desired".into(),
            color: RGBColor(0x55, 0x55, 0x55),
            width: 3,
            pts,
        });
    }
    for tr in traces {
        let s = tr.series;
        let m: Vec<&[f32]> = ax
            .measured
            .iter()
            .map(|n| col(s, n, tr.strategy))
            .collect::<Result<_, _>>()?;
        let pts = match (fig.kind, is_path) {
            (Kind::Tracking, true) => path(m[0], m[1]),
            (Kind::Tracking, false) => over_time(&s.t_s, m[0].to_vec()),
            (Kind::Error, _) => {
                let d: Vec<&[f32]> = ax
                    .desired
                    .iter()
                    .map(|n| col(s, n, tr.strategy))
                    .collect::<Result<_, _>>()?;
                let e = (0..s.len()).map(|k| error_at(&d, &m, k, is_path)).collect();
                over_time(&s.t_s, e)
            }
        };
        lines.push(Line {
            class: format!("trace strategy-{}", tr.strategy),
            label: tr.strategy.to_string(),
            color: color(tr.strategy),
            width: 1,
            pts,
        });
    }
    if lines.iter().all(|l| l.pts.is_empty()) {
        return Err(FigureError::NoSamples(format!(
            "the series have no {} values to draw",
            ax.name
        )));
    }
    let unit = ax.unit;
    let (size, xlabel, ylabel) = match (fig.kind, is_path) {
        (Kind::Tracking, true) => ((640, 600), format!("x ({unit})"), format!("y ({unit})")),
        (Kind::Error, true) => (
            (800, 420),
            "time (s)".into(),
            format!("path error ({unit})"),
        ),
        (Kind::Tracking, false) => (
            (800, 420),
            "time (s)".into(),
            format!("{} ({unit})", ax.name),
        ),
        (Kind::Error, false) => (
            (800, 420),
            "time (s)".into(),
            format!("{} error ({unit})", ax.name),
        ),
    };
    draw(
        size,
        title,
        &xlabel,
        &ylabel,
        &lines,
        is_path && fig.kind == Kind::Tracking,
    )
}

/// The smallest and largest of some values, padded by 5 % (a flat line gets ±0.5).
fn span(v: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = v.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
        (a.min(x), b.max(x))
    });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = (hi - lo) * 0.05;
    if pad < 1e-9 {
        (lo - 0.5, hi + 0.5)
    } else {
        (lo - pad, hi + pad)
    }
}

type Chart<'a> = ChartContext<'a, svg::SvgBackend, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// The chart's frame (caption, margins, label areas) over some ranges.
fn frame<'a>(
    root: &DrawingArea<svg::SvgBackend, Shift>,
    title: &str,
    x: (f64, f64),
    y: (f64, f64),
) -> Result<Chart<'a>, FigureError> {
    ChartBuilder::on(root)
        .caption(title, ("sans-serif", 19))
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(62)
        .build_cartesian_2d(x.0..x.1, y.0..y.1)
        .map_err(|e| FigureError::Draw(format!("drawing a figure: {e}")))
}

/// Draws the lines; with `equal`, one data unit is as long on both axes (a circle stays round).
fn draw(
    (w, h): (u32, u32),
    title: &str,
    xlabel: &str,
    ylabel: &str,
    lines: &[Line],
    equal: bool,
) -> Result<String, FigureError> {
    let err = |e: DrawingAreaErrorKind<std::convert::Infallible>| {
        FigureError::Draw(format!("drawing a figure: {e}"))
    };
    let all = || lines.iter().flat_map(|l| l.pts.iter());
    let mut x = span(all().map(|p| p.0));
    let mut y = span(all().map(|p| p.1));
    if !equal {
        // Time runs exactly over the samples.
        x = all()
            .map(|p| p.0)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), t| {
                (a.min(t), b.max(t))
            });
        if x.1 <= x.0 {
            x.1 = x.0 + 1.0;
        }
    }
    if equal {
        // The plot area's size, from the same frame on a scratch document.
        let scratch = Rc::new(RefCell::new(svg::Doc::default()));
        let root = svg::SvgBackend::new(w, h, scratch).into_drawing_area();
        let (pw, ph) = frame(&root, title, x, y)?.plotting_area().dim_in_pixel();
        let per_px = ((x.1 - x.0) / f64::from(pw.max(1))).max((y.1 - y.0) / f64::from(ph.max(1)));
        let (cx, cy) = ((x.0 + x.1) / 2.0, (y.0 + y.1) / 2.0);
        let (hx, hy) = (per_px * f64::from(pw) / 2.0, per_px * f64::from(ph) / 2.0);
        x = (cx - hx, cx + hx);
        y = (cy - hy, cy + hy);
    }
    let doc = Rc::new(RefCell::new(svg::Doc::default()));
    let set_class = |c: &str| c.clone_into(&mut doc.borrow_mut().class);
    {
        let root = svg::SvgBackend::new(w, h, doc.clone()).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let mut chart = frame(&root, title, x, y)?;
        set_class("axes");
        chart
            .configure_mesh()
            .x_desc(xlabel)
            .y_desc(ylabel)
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 16))
            .light_line_style(TRANSPARENT)
            .bold_line_style(RGBColor(0xdd, 0xdd, 0xdd))
            .draw()
            .map_err(err)?;
        for l in lines {
            set_class(&l.class);
            let style = ShapeStyle::from(l.color).stroke_width(l.width);
            chart
                .draw_series(std::iter::once(PathElement::new(l.pts.clone(), style)))
                .map_err(err)?
                .label(l.label.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], style));
        }
        set_class("legend");
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font(("sans-serif", 15))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(0x99, 0x99, 0x99))
            .draw()
            .map_err(err)?;
        root.present().map_err(err)?;
    }
    let text = std::mem::take(&mut doc.borrow_mut().text);
    Ok(text)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A MaPaMan-like series: desired a sine, measured lagging it; no IMU at first.
    fn series(n: usize, lag: f32) -> Series {
        let mut s = Series::new(RigKind::Mapaman);
        for k in 0..n {
            let t = k as f64 * 0.01;
            s.t_s.push(t);
            for (name, col) in s.names.iter().zip(s.cols.iter_mut()) {
                let v = match *name {
                    "roll_d_deg" => (t as f32).sin() * 5.0,
                    "roll_fb_deg" => ((t as f32) - lag).sin() * 5.0,
                    _ if k < 3 => f32::NAN,
                    _ => 0.0,
                };
                col.push(v);
            }
        }
        s
    }

    #[test]
    fn the_error_is_desired_minus_measured() {
        let (d, m): (&[f32], &[f32]) = (&[1.0, 2.0], &[0.25, 3.0]);
        assert_eq!(error_at(&[d], &[m], 0, false), 0.75);
        assert_eq!(error_at(&[d], &[m], 1, false), -1.0);
        assert_eq!(error_at(&[d, d], &[m, m], 0, true), 0.75f32.hypot(0.75));
        let f = Figure::parse(RigKind::Mapaman, Some("error"), None).unwrap();
        assert_eq!(
            f.describe(RigKind::Mapaman),
            "roll error: desired − computed"
        );
    }

    #[test]
    fn each_strategy_has_the_dashboards_colour() {
        let dom =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../web/dom.js")).unwrap();
        let line = dom
            .lines()
            .find(|l| l.starts_with("export const STRATEGY_COLORS"))
            .expect("STRATEGY_COLORS in web/dom.js");
        for (name, c) in STRATEGY_COLORS {
            let hex = format!("'{name}': '#{:02x}{:02x}{:02x}'", c.0, c.1, c.2);
            let bare = hex.replacen('\'', "", 2);
            assert!(
                line.contains(&hex) || line.contains(&bare),
                "{name}: {line}"
            );
        }
    }

    #[test]
    fn queries_name_kinds_and_axes_of_the_rig() {
        let f = Figure::parse(RigKind::Mapaman, None, None).unwrap();
        assert_eq!((f.kind, f.axis.name), (Kind::Tracking, "roll"));
        let f = Figure::parse(RigKind::Rrr3, Some("error"), Some("y")).unwrap();
        assert_eq!((f.kind, f.axis.name), (Kind::Error, "y"));
        assert_eq!(
            Figure::parse(RigKind::Mapaman, Some("bode"), None)
                .unwrap_err()
                .0,
            "invalid_kind"
        );
        let (code, msg) = Figure::parse(RigKind::Mapaman, None, Some("path")).unwrap_err();
        assert_eq!(code, "invalid_axis");
        assert!(msg.contains("roll_deg, pitch_deg, heave_mm"), "{msg}");
        // With the unit or without, as every surface takes an axis.
        for name in ["roll", "roll_deg"] {
            let f = Figure::parse(RigKind::Mapaman, None, Some(name)).unwrap();
            assert_eq!(f.axis.full, "roll_deg");
        }
        assert_eq!(
            Figure::parse(RigKind::Rrr3, None, Some("x_mm"))
                .unwrap()
                .axis
                .name,
            "x"
        );
        assert_eq!(Figure::all(RigKind::Rrr3).len(), 6);
    }

    #[test]
    fn the_same_series_give_the_same_bytes_and_long_ones_are_decimated() {
        let (a, b) = (series(20_000, 0.05), series(20_000, 0.1));
        let traces = [
            Trace {
                strategy: "single",
                series: &a,
            },
            Trace {
                strategy: "dual",
                series: &b,
            },
        ];
        let fig = Figure::parse(RigKind::Mapaman, Some("error"), None).unwrap();
        let one = svg(fig, "t", &traces).unwrap();
        assert_eq!(one, svg(fig, "t", &traces).unwrap());
        assert!(one.len() < 60_000, "{} bytes", one.len());
        for s in ["single", "dual"] {
            assert_eq!(
                one.matches(&format!("class=\"trace strategy-{s}\""))
                    .count(),
                1
            );
        }
    }

    #[test]
    fn nothing_to_draw_is_an_error() {
        let empty = Series::new(RigKind::Mapaman);
        let fig = Figure::parse(RigKind::Mapaman, None, None).unwrap();
        let e = svg(
            fig,
            "t",
            &[Trace {
                strategy: "dual",
                series: &empty,
            }],
        );
        assert!(matches!(e, Err(FigureError::NoSamples(_))), "{e:?}");
        assert!(matches!(svg(fig, "t", &[]), Err(FigureError::NoSamples(_))));
    }
}
