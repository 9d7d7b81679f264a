//! A heat map of a value over two axes of a grid (a two-axis sweep's truth RMS): one cell per
//! pair of values, coloured on a viridis scale from the smallest to the largest value and
//! labelled with its value; an empty cell (no row) is left grey. Drawn through the same SVG
//! backend as the trial figures (cells classed `cell`, labels `value`), so the same table gives
//! the same bytes.

use super::svg as backend;
use super::FigureError;
use plotters::prelude::*;
use std::cell::RefCell;
use std::rc::Rc;

/// What a heat map shows.
pub struct HeatMap<'a> {
    /// Title over it.
    pub title: &'a str,
    /// The x axis: its name and its values (columns, left to right).
    pub x: (&'a str, &'a [f64]),
    /// The y axis: its name and its values (rows, bottom to top).
    pub y: (&'a str, &'a [f64]),
    /// What the colour is (with its unit).
    pub value: &'a str,
    /// `cells[j][i]`: the value at y[j], x[i].
    pub cells: &'a [Vec<Option<f64>>],
}

/// Viridis at five stops, interpolated linearly.
fn viridis(u: f64) -> RGBColor {
    const STOPS: [(u8, u8, u8); 5] = [
        (68, 1, 84),
        (59, 82, 139),
        (33, 145, 140),
        (94, 201, 98),
        (253, 231, 37),
    ];
    let u = if u.is_finite() {
        u.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = u * (STOPS.len() - 1) as f64;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f64;
    let mix = |a: u8, b: u8| (f64::from(a) + f * (f64::from(b) - f64::from(a))).round() as u8;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// A number as a tick label: at most four significant digits, no trailing zeros.
fn tick(v: f64) -> String {
    let s = format!("{v:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".into()
    } else {
        s.to_string()
    }
}

/// The SVG text of a heat map.
pub fn svg(h: &HeatMap<'_>) -> Result<String, FigureError> {
    let (nx, ny) = (h.x.1.len(), h.y.1.len());
    if nx == 0 || ny == 0 || h.cells.len() != ny || h.cells.iter().any(|r| r.len() != nx) {
        return Err(FigureError::HeatMapShape);
    }
    let values: Vec<f64> = h.cells.iter().flatten().flatten().copied().collect();
    let lo = values.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let scale = |v: f64| if hi > lo { (v - lo) / (hi - lo) } else { 0.5 };
    let err = |e: DrawingAreaErrorKind<std::convert::Infallible>| {
        FigureError::Draw(format!("drawing a heat map: {e}"))
    };
    let doc = Rc::new(RefCell::new(backend::Doc::default()));
    let set_class = |c: &str| c.clone_into(&mut doc.borrow_mut().class);
    let (w, hgt) = (140 + 90 * nx as u32, 130 + 60 * ny as u32);
    let (w, hgt) = (w.max(640), hgt.max(360));
    {
        let root = backend::SvgBackend::new(w, hgt, doc.clone()).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let caption = if values.is_empty() {
            h.title.to_string()
        } else {
            format!("{} — {}: {} to {}", h.title, h.value, tick(lo), tick(hi))
        };
        let mut chart = ChartBuilder::on(&root)
            .caption(caption, ("sans-serif", 17))
            .margin(12)
            .x_label_area_size(42)
            .y_label_area_size(62)
            .build_cartesian_2d(-0.5..nx as f64 - 0.5, -0.5..ny as f64 - 0.5)
            .map_err(|e| FigureError::Draw(format!("drawing a heat map: {e}")))?;
        set_class("axes");
        let (xs, ys) = (h.x.1, h.y.1);
        let label = |vals: &[f64], v: f64| {
            let i = v.round();
            if (v - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < vals.len() {
                tick(vals[i as usize])
            } else {
                String::new()
            }
        };
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc(h.x.0)
            .y_desc(h.y.0)
            .x_labels(nx)
            .y_labels(ny)
            .x_label_formatter(&|v| label(xs, *v))
            .y_label_formatter(&|v| label(ys, *v))
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 15))
            .draw()
            .map_err(err)?;
        for (j, row) in h.cells.iter().enumerate() {
            for (i, v) in row.iter().enumerate() {
                let (x, y) = (i as f64, j as f64);
                let color = v.map_or(RGBColor(0xcc, 0xcc, 0xcc), |v| viridis(scale(v)));
                set_class("cell");
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(x - 0.5, y - 0.5), (x + 0.5, y + 0.5)],
                        color.filled(),
                    )))
                    .map_err(err)?;
                if let Some(v) = v {
                    set_class("value");
                    let ink = if scale(*v) > 0.6 { BLACK } else { WHITE };
                    let style = ("sans-serif", 14).into_font().color(&ink).pos(
                        plotters::style::text_anchor::Pos::new(
                            plotters::style::text_anchor::HPos::Center,
                            plotters::style::text_anchor::VPos::Center,
                        ),
                    );
                    chart
                        .draw_series(std::iter::once(Text::new(tick(*v), (x, y), style)))
                        .map_err(err)?;
                }
            }
        }
        root.present().map_err(err)?;
    }
    let text = std::mem::take(&mut doc.borrow_mut().text);
    Ok(text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_are_drawn_with_their_values_and_the_scale_ends() {
        let cells = vec![vec![Some(1.0), Some(2.0)], vec![None, Some(4.0)]];
        let s = svg(&HeatMap {
            title: "t",
            x: ("kpo", &[0.3, 0.5]),
            y: ("backlash_deg", &[0.5, 1.0]),
            value: "truth RMS (deg)",
            cells: &cells,
        })
        .unwrap();
        assert_eq!(s.matches("class=\"cell\"").count(), 4);
        assert_eq!(s.matches("class=\"value\"").count(), 3);
        assert!(s.contains("truth RMS (deg): 1 to 4"), "{s}");
        // The smallest value is the scale's dark end, the largest its bright end.
        assert!(s.contains("#440154"), "{s}");
        assert_eq!(
            svg(&HeatMap {
                cells: &cells[..1],
                ..HeatMap {
                    title: "t",
                    x: ("a", &[1.0, 2.0]),
                    y: ("b", &[1.0, 2.0]),
                    value: "v",
                    cells: &cells,
                }
            })
            .map(|_| ()),
            Err(FigureError::HeatMapShape)
        );
    }
}
