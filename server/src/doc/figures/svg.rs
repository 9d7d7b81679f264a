//! A plotters drawing backend that writes SVG text, written here rather than taking
//! `plotters-svg` because a figure's tests and readers need to tell its traces apart: every
//! element is written with the class the figure code set before drawing it (`trace
//! strategy-dual`, `desired`, `legend`), which `plotters-svg` has no way to say.
//!
//! Everything is in integer pixels, as plotters hands it over. A path's consecutive points
//! on the same pixel are written once (a decimated trace at 100 Hz often sits on one pixel
//! for several points), which keeps the files small without changing the picture. Text is
//! measured with a fixed width per character, never with the machine's fonts, so the layout,
//! and thus the file, is the same wherever it is drawn.

use plotters_backend::text_anchor::{HPos, VPos};
use plotters_backend::{BackendColor, BackendCoord, BackendStyle, BackendTextStyle, FontTransform};
use plotters_backend::{DrawingBackend, DrawingErrorKind};
use std::cell::RefCell;
use std::convert::Infallible;
use std::fmt::Write as _;
use std::rc::Rc;

/// The document being written and the class of what is drawn next; shared between the
/// backend (owned by plotters' drawing area) and the figure code.
#[derive(Default)]
pub struct Doc {
    /// The SVG text so far (the closing tag comes with [`SvgBackend::present`]).
    pub text: String,
    /// The class of the elements drawn next (empty: none).
    pub class: String,
}

/// The backend: a size and the shared document.
pub struct SvgBackend {
    size: (u32, u32),
    doc: Rc<RefCell<Doc>>,
    open: bool,
}

type Result<T = ()> = std::result::Result<T, DrawingErrorKind<Infallible>>;

/// Text width per character, in em (about DejaVu Sans' average).
const CHAR_EM: f64 = 0.58;

/// The font size written for a plotters text size. Plotters lays text out with its own
/// estimate (0.7 × size / 1.24² per character, whatever the backend says), so the text is
/// written at size / 1.24, where DejaVu Sans takes about that room.
fn font_px(size: f64) -> f64 {
    size / 1.24
}

impl SvgBackend {
    /// A `w` × `h` pixel drawing into `doc`.
    pub fn new(w: u32, h: u32, doc: Rc<RefCell<Doc>>) -> SvgBackend {
        SvgBackend {
            size: (w, h),
            doc,
            open: false,
        }
    }

    /// Writes one element: `<TAG class=".." ATTRS>` and, with `body`, its escaped text.
    fn element(&mut self, tag: &str, attrs: &str, body: Option<&str>) {
        let mut d = self.doc.borrow_mut();
        let Doc { text, class } = &mut *d;
        text.push('<');
        text.push_str(tag);
        if !class.is_empty() {
            let _ = write!(text, " class=\"{}\"", escape(class));
        }
        text.push_str(attrs);
        match body {
            None => text.push_str("/>\n"),
            Some(b) => {
                let _ = writeln!(text, ">{}</{tag}>", escape(b));
            }
        }
    }
}

/// `&`, `<`, `>` and `"` as entities.
pub fn escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            c => o.push(c),
        }
    }
    o
}

/// ` ATTR="#rrggbb"` and its opacity when not opaque.
fn paint(attr: &str, c: BackendColor) -> String {
    let (r, g, b) = c.rgb;
    let mut s = format!(" {attr}=\"#{r:02x}{g:02x}{b:02x}\"");
    if c.alpha < 1.0 {
        let _ = write!(s, " {attr}-opacity=\"{:.2}\"", c.alpha);
    }
    s
}

/// `x,y x,y ...`, each pixel once in a row.
fn points(path: impl IntoIterator<Item = BackendCoord>) -> (String, usize) {
    let mut s = String::new();
    let mut last = None;
    let mut n = 0;
    for p in path {
        if last == Some(p) {
            continue;
        }
        if n > 0 {
            s.push(' ');
        }
        let _ = write!(s, "{},{}", p.0, p.1);
        last = Some(p);
        n += 1;
    }
    (s, n)
}

impl DrawingBackend for SvgBackend {
    type ErrorType = Infallible;

    fn get_size(&self) -> (u32, u32) {
        self.size
    }

    fn ensure_prepared(&mut self) -> Result {
        if !self.open {
            let (w, h) = self.size;
            let _ = writeln!(
                self.doc.borrow_mut().text,
                "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" \
                 viewBox=\"0 0 {w} {h}\" font-family=\"DejaVu Sans, sans-serif\">"
            );
            self.open = true;
        }
        Ok(())
    }

    fn present(&mut self) -> Result {
        if self.open {
            self.doc.borrow_mut().text.push_str("</svg>\n");
            self.open = false;
        }
        Ok(())
    }

    fn draw_pixel(&mut self, p: BackendCoord, c: BackendColor) -> Result {
        if c.alpha > 0.0 {
            let attrs = format!(" x=\"{}\" y=\"{}\" width=\"1\" height=\"1\"", p.0, p.1);
            self.element("rect", &(attrs + &paint("fill", c)), None);
        }
        Ok(())
    }

    fn draw_line<S: BackendStyle>(&mut self, a: BackendCoord, b: BackendCoord, s: &S) -> Result {
        if s.color().alpha > 0.0 {
            let attrs = format!(
                " x1=\"{}\" y1=\"{}\" x2=\"{}\" y2=\"{}\" stroke-width=\"{}\"",
                a.0,
                a.1,
                b.0,
                b.1,
                s.stroke_width()
            );
            self.element("line", &(attrs + &paint("stroke", s.color())), None);
        }
        Ok(())
    }

    fn draw_rect<S: BackendStyle>(
        &mut self,
        a: BackendCoord,
        b: BackendCoord,
        s: &S,
        fill: bool,
    ) -> Result {
        if s.color().alpha > 0.0 {
            let mut attrs = format!(
                " x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\"",
                a.0,
                a.1,
                b.0 - a.0,
                b.1 - a.1
            );
            if fill {
                attrs += &paint("fill", s.color());
            } else {
                let _ = write!(
                    attrs,
                    " fill=\"none\" stroke-width=\"{}\"",
                    s.stroke_width()
                );
                attrs += &paint("stroke", s.color());
            }
            self.element("rect", &attrs, None);
        }
        Ok(())
    }

    fn draw_path<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        path: I,
        s: &S,
    ) -> Result {
        let (pts, n) = points(path);
        if s.color().alpha > 0.0 && n > 0 {
            let attrs = format!(
                " fill=\"none\" stroke-width=\"{}\" stroke-linejoin=\"round\"{} points=\"{pts}\"",
                s.stroke_width(),
                paint("stroke", s.color())
            );
            self.element("polyline", &attrs, None);
        }
        Ok(())
    }

    fn draw_circle<S: BackendStyle>(
        &mut self,
        c: BackendCoord,
        r: u32,
        s: &S,
        fill: bool,
    ) -> Result {
        if s.color().alpha > 0.0 {
            let mut attrs = format!(" cx=\"{}\" cy=\"{}\" r=\"{r}\"", c.0, c.1);
            if fill {
                attrs += &paint("fill", s.color());
            } else {
                attrs += " fill=\"none\"";
                attrs += &paint("stroke", s.color());
            }
            self.element("circle", &attrs, None);
        }
        Ok(())
    }

    fn fill_polygon<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        vert: I,
        s: &S,
    ) -> Result {
        let (pts, n) = points(vert);
        if s.color().alpha > 0.0 && n > 0 {
            let attrs = format!(" points=\"{pts}\"{}", paint("fill", s.color()));
            self.element("polygon", &attrs, None);
        }
        Ok(())
    }

    fn draw_text<T: BackendTextStyle>(&mut self, text: &str, s: &T, pos: BackendCoord) -> Result {
        let c = s.color();
        if c.alpha == 0.0 {
            return Ok(());
        }
        let size = font_px(s.size());
        let anchor = match s.anchor().h_pos {
            HPos::Left => "start",
            HPos::Center => "middle",
            HPos::Right => "end",
        };
        // Baseline offset from the anchor point: the text's top, middle or bottom there.
        let dy = match s.anchor().v_pos {
            VPos::Top => 0.8 * size,
            VPos::Center => 0.35 * size,
            VPos::Bottom => -0.2 * size,
        };
        let rotate = match s.transform() {
            FontTransform::None => 0,
            FontTransform::Rotate90 => 90,
            FontTransform::Rotate180 => 180,
            FontTransform::Rotate270 => 270,
        };
        let mut attrs = format!(
            " x=\"{}\" y=\"{}\" dy=\"{dy:.1}\" font-size=\"{size:.1}\" text-anchor=\"{anchor}\"",
            pos.0, pos.1
        );
        if rotate != 0 {
            let _ = write!(
                attrs,
                " transform=\"rotate({rotate}, {}, {})\"",
                pos.0, pos.1
            );
        }
        attrs += &paint("fill", c);
        self.element("text", &attrs, Some(text));
        Ok(())
    }

    fn estimate_text_size<T: BackendTextStyle>(&self, text: &str, s: &T) -> Result<(u32, u32)> {
        let size = font_px(s.size());
        let w = (CHAR_EM * size * text.chars().count() as f64).round();
        Ok((w as u32, size.round() as u32))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_write_each_pixel_once_and_text_is_escaped() {
        let doc = Rc::new(RefCell::new(Doc::default()));
        let mut b = SvgBackend::new(10, 10, doc.clone());
        b.ensure_prepared().unwrap();
        doc.borrow_mut().class = "trace strategy-dual".into();
        let black = BackendColor {
            alpha: 1.0,
            rgb: (0, 0, 0),
        };
        b.draw_path([(1, 1), (1, 1), (2, 3), (2, 3), (1, 1)], &black)
            .unwrap();
        b.present().unwrap();
        let text = doc.borrow().text.clone();
        assert!(
            text.contains("class=\"trace strategy-dual\"")
                && text.contains("points=\"1,1 2,3 1,1\""),
            "{text}"
        );
        assert_eq!(escape("a<b & \"c\">"), "a&lt;b &amp; &quot;c&quot;&gt;");
    }
}
