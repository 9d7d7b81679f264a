//! PNG figures: the figure's SVG rendered by resvg, so the PNG and the SVG are one drawing.
//!
//! resvg shapes text with fonts from the machine (fontdb, loaded once per process: the
//! fontconfig setup and the usual font directories). A machine without any font would give a
//! picture without labels; that is refused ([`FigureError::NoFont`]) instead. Labels ask for
//! DejaVu Sans (Debian's `fonts-dejavu-core`); where it is missing, the generic families are
//! pointed at the first family the machine has, so the text is drawn whatever it is.

use super::FigureError;
use resvg::usvg::{self, fontdb};
use std::sync::{Arc, OnceLock};

/// Pixels of the PNG per pixel of the SVG.
pub const SCALE: u32 = 1;

/// The machine's fonts, loaded on first use.
pub fn system_fonts() -> Arc<fontdb::Database> {
    static FONTS: OnceLock<Arc<fontdb::Database>> = OnceLock::new();
    FONTS
        .get_or_init(|| {
            let mut db = fontdb::Database::new();
            db.load_system_fonts();
            Arc::new(with_generic_families(db))
        })
        .clone()
}

/// `db` with `sans-serif` (and the other generic names) set to a family it has: DejaVu Sans
/// when present, else its first.
fn with_generic_families(mut db: fontdb::Database) -> fontdb::Database {
    let has = |name: &str| {
        db.faces()
            .any(|f| f.families.iter().any(|(n, _)| n == name))
    };
    let family = if has("DejaVu Sans") {
        Some("DejaVu Sans".to_string())
    } else {
        db.faces()
            .next()
            .and_then(|f| f.families.first().map(|(n, _)| n.clone()))
    };
    if let Some(f) = family {
        db.set_sans_serif_family(f.clone());
        db.set_serif_family(f.clone());
        db.set_monospace_family(f);
    }
    db
}

/// The PNG of an SVG figure, [`SCALE`] times its size, with the text in `fonts`.
pub fn render(svg: &str, fonts: Arc<fontdb::Database>) -> Result<Vec<u8>, FigureError> {
    if fonts.is_empty() {
        return Err(FigureError::NoFont);
    }
    let opt = usvg::Options {
        fontdb: fonts,
        font_family: "sans-serif".into(),
        ..usvg::Options::default()
    };
    let tree = usvg::Tree::from_str(svg, &opt)
        .map_err(|e| FigureError::Draw(format!("reading a figure's SVG: {e}")))?;
    let size = tree.size().to_int_size();
    let mut pixmap = resvg::tiny_skia::Pixmap::new(size.width() * SCALE, size.height() * SCALE)
        .ok_or_else(|| FigureError::Draw("a figure of no size".into()))?;
    let s = SCALE as f32;
    resvg::render(
        &tree,
        resvg::tiny_skia::Transform::from_scale(s, s),
        &mut pixmap.as_mut(),
    );
    pixmap
        .encode_png()
        .map_err(|e| FigureError::Draw(format!("encoding a PNG: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    const SVG: &str = r#"<svg xmlns="http://www.w3.org/2000/svg" width="40" height="20"><text x="2" y="15" font-size="12">roll (°)</text></svg>"#;

    #[test]
    fn without_fonts_there_is_no_png() {
        let e = render(SVG, Arc::new(fontdb::Database::new()));
        assert_eq!(e, Err(FigureError::NoFont));
        assert!(FigureError::NoFont
            .to_string()
            .contains("fonts-dejavu-core"));
    }

    #[test]
    fn with_the_machines_fonts_the_text_is_drawn() {
        let fonts = system_fonts();
        let png = render(SVG, fonts).unwrap();
        assert_eq!(&png[1..4], b"PNG");
        // A blank picture of the same size, for comparison: the text made it bigger.
        let blank = render(
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="40" height="20"/>"#,
            system_fonts(),
        )
        .unwrap();
        assert!(
            png.len() > blank.len() + 100,
            "{} vs {}",
            png.len(),
            blank.len()
        );
    }
}
