//! Writing figures: one drawing, generic over the plotters backend, becomes a PNG (bitmap
//! backend), an SVG (SVG backend) and a PDF (the SVG converted by svg2pdf), each written
//! atomically and only once all three are drawn.

use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use plotters::coord::Shift;
use plotters::prelude::*;
use svg2pdf::usvg;

use crate::error::PlotError;

/// DejaVu Sans, see `assets/LICENSE-DejaVu.txt`.
static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Units per em of the embedded font (its `head` table).
const UNITS_PER_EM: f64 = 2048.0;
/// Ascent minus descent of the embedded font (`hhea`: 1901 + 483 units): plotters' bitmap text
/// (`ab_glyph`) scales this height, not the em, to the font size.
const LINE_UNITS: f64 = 2384.0;
/// Height of the embedded font's capitals and digits (units).
const CAP_UNITS: f64 = 1493.0;

/// A plotters backend the figures are drawn on. Plotters puts the baseline of a text anchored
/// at `VPos::Center` at a different height on each backend, and neither puts the middle of the
/// digits on the anchor: the PNG's about 0.2 × size above it, the SVG's about 0.1 × size.
pub(crate) trait Backend: DrawingBackend {
    /// Pixels to move a `VPos::Center` text of plotters font size `size` down so that the middle
    /// of its capitals and digits lies on the anchor.
    fn centre_shift(size: u32) -> i32;
}

impl Backend for BitMapBackend<'_> {
    fn centre_shift(size: u32) -> i32 {
        // The anchor moves up by half of the layout height (size / 1.24, truncated, halved as an
        // integer) and the baseline is drawn size / 2 below the moved anchor (plotters'
        // `ab_glyph` font), where glyphs are `size / LINE_UNITS` px per unit.
        let s = f64::from(size);
        let half_layout = f64::from((s / 1.24) as i32 / 2);
        let baseline = s / 2.0 - half_layout;
        (CAP_UNITS / LINE_UNITS * s / 2.0 - baseline).round() as i32
    }
}

impl Backend for SVGBackend<'_> {
    fn centre_shift(size: u32) -> i32 {
        // `font-size` is size / 1.24 and the baseline `dy="0.5ex"` below the anchor, an ex being
        // half an em in usvg, which draws the PDF.
        let em = f64::from(size) / 1.24;
        ((CAP_UNITS / UNITS_PER_EM / 2.0 - 0.25) * em).round() as i32
    }
}

/// The drawing area of a figure on any plotters backend.
pub(crate) type Area<DB> = DrawingArea<DB, Shift>;

/// What a drawing step returns: plotters' errors as text (they borrow the backend).
pub(crate) type Drawn = Result<(), String>;

/// Font family every text uses (registered by [`ensure_font`]).
pub(crate) const FAMILY: &str = "sans-serif";

/// The resolution figures are designed for: a figure `w` pixels wide is meant to be printed
/// `w / 300` inches wide, so the PDF's page is that size and the PNG is a 300 dpi print image.
pub(crate) const DPI: f32 = 300.0;

/// A figure: something that draws itself on any plotters backend. Drawing is done once per
/// output format, so it must not consume anything.
pub(crate) trait Figure {
    /// Draws the figure on `root`, already filled white.
    fn draw<DB: Backend>(&self, root: &Area<DB>) -> Drawn;
}

/// Registers the embedded font once; plotters' `ab_glyph` text panics without a registered font.
fn ensure_font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    if ok { Ok(()) } else { Err(PlotError::Font) }
}

/// The font database of the SVG to PDF conversion: only the embedded font, also standing in
/// for the generic `sans-serif` family that plotters writes, so no system font is needed.
fn font_database() -> Arc<usvg::fontdb::Database> {
    static DB: OnceLock<Arc<usvg::fontdb::Database>> = OnceLock::new();
    DB.get_or_init(|| {
        let mut db = usvg::fontdb::Database::new();
        db.load_font_data(FONT.to_vec());
        db.set_sans_serif_family("DejaVu Sans");
        Arc::new(db)
    })
    .clone()
}

fn draw_on<DB: Backend>(root: Area<DB>, figure: &impl Figure) -> Drawn {
    root.fill(&WHITE).map_err(s)?;
    figure.draw(&root)?;
    root.present().map_err(s)
}

/// `svg` as a PDF page of the size the figure is designed for (see [`DPI`]), text kept as
/// text in the embedded font.
pub(crate) fn svg_to_pdf(svg: &str) -> Result<Vec<u8>, String> {
    let options = usvg::Options {
        font_family: "DejaVu Sans".into(),
        fontdb: font_database(),
        ..usvg::Options::default()
    };
    let tree = usvg::Tree::from_str(svg, &options).map_err(|e| format!("SVG for the PDF: {e}"))?;
    let page = svg2pdf::PageOptions { dpi: DPI };
    svg2pdf::to_pdf(&tree, svg2pdf::ConversionOptions::default(), page)
        .map_err(|e| format!("PDF conversion: {e}"))
}

/// The folder of `path` (`.` for a bare file name), created if needed.
fn folder_of(path: &Path) -> Result<PathBuf, PlotError> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&dir).map_err(|source| PlotError::Io {
        path: dir.clone(),
        action: "cannot create the figures folder",
        source,
    })?;
    Ok(dir)
}

/// A temporary file in `dir` that becomes `<stem>.<ext>` when persisted.
fn temporary(dir: &Path, stem: &str, ext: &str) -> Result<tempfile::NamedTempFile, PlotError> {
    tempfile::Builder::new()
        .prefix(&format!(".{stem}."))
        // The suffix tells plotters' bitmap encoder the format.
        .suffix(&format!(".{ext}"))
        .tempfile_in(dir)
        .map_err(|source| PlotError::Io {
            path: dir.to_path_buf(),
            action: "cannot create a temporary figure file",
            source,
        })
}

/// Makes the finished temporary file readable by everyone (temporary files are 0600) and moves
/// it to `path`.
fn persist(tmp: tempfile::NamedTempFile, path: &Path) -> Result<(), PlotError> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(tmp.path(), std::fs::Permissions::from_mode(0o644)).map_err(
            |source| PlotError::Io {
                path: tmp.path().to_path_buf(),
                action: "cannot make the figure readable",
                source,
            },
        )?;
    }
    tmp.persist(path).map_err(|e| PlotError::Io {
        path: path.to_path_buf(),
        action: "cannot move the finished figure into place",
        source: e.error,
    })?;
    Ok(())
}

/// Draws `figure` at `size` as `path` (a `.png`) and, beside it, the same drawing as `.svg`
/// and `.pdf`. Each is drawn into a temporary file in the same folder; the three are renamed
/// into place only once all three are complete, so a failure leaves no new or half-written
/// figure behind. Returns `path`.
pub(crate) fn render(
    path: &Path,
    size: (u32, u32),
    figure: &impl Figure,
) -> Result<PathBuf, PlotError> {
    ensure_font()?;
    let dir = folder_of(path)?;
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "figure".into());
    let failed = |message: String| PlotError::Draw {
        path: path.to_path_buf(),
        message,
    };
    let png = temporary(&dir, &stem, "png")?;
    draw_on(
        BitMapBackend::new(png.path(), size).into_drawing_area(),
        figure,
    )
    .map_err(failed)?;
    let mut svg_text = String::new();
    draw_on(
        SVGBackend::with_string(&mut svg_text, size).into_drawing_area(),
        figure,
    )
    .map_err(failed)?;
    let pdf_bytes = svg_to_pdf(&svg_text).map_err(failed)?;
    let mut written = Vec::new();
    for (ext, bytes) in [("svg", svg_text.as_bytes()), ("pdf", &pdf_bytes[..])] {
        let tmp = temporary(&dir, &stem, ext)?;
        std::fs::write(tmp.path(), bytes).map_err(|source| PlotError::Io {
            path: tmp.path().to_path_buf(),
            action: "cannot write the figure",
            source,
        })?;
        written.push((tmp, path.with_extension(ext)));
    }
    persist(png, path)?;
    for (tmp, target) in written {
        persist(tmp, &target)?;
    }
    Ok(path.to_path_buf())
}

/// Maps any displayable plotters error to text.
pub(crate) fn s<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

#[cfg(test)]
mod tests {
    use plotters::style::text_anchor::{HPos, Pos, VPos};

    use super::*;
    use crate::draw::{LABEL, ink_text};

    const SIZE: (u32, u32) = (200, 100);
    const ANCHOR: (i32, i32) = (100, 50);

    /// "80" anchored at its centre on [`ANCHOR`].
    struct Digits;

    impl Figure for Digits {
        fn draw<DB: Backend>(&self, root: &Area<DB>) -> Drawn {
            let centre = Pos::new(HPos::Center, VPos::Center);
            ink_text(root, "80", ANCHOR, LABEL, centre, BLACK)
        }
    }

    /// Middle row of the ink in the PNG of [`Digits`].
    fn png_middle() -> f64 {
        let (w, h) = SIZE;
        let mut buf = vec![0u8; (w * h * 3) as usize];
        draw_on(
            BitMapBackend::with_buffer(&mut buf, SIZE).into_drawing_area(),
            &Digits,
        )
        .unwrap();
        let inked: Vec<u32> = (0..h)
            .filter(|y| (0..w).any(|x| buf[((y * w + x) * 3) as usize] < 128))
            .collect();
        let (top, bottom) = (inked[0], inked[inked.len() - 1]);
        // Rows run from `top` to `bottom` inclusive: the ink's middle is half a pixel lower.
        f64::from(top + bottom + 1) / 2.0
    }

    /// Middle of the outlines of [`Digits`]' SVG as the PDF conversion lays it out.
    fn svg_middle() -> f64 {
        let mut svg = String::new();
        draw_on(
            SVGBackend::with_string(&mut svg, SIZE).into_drawing_area(),
            &Digits,
        )
        .unwrap();
        let options = usvg::Options {
            fontdb: font_database(),
            ..usvg::Options::default()
        };
        let tree = usvg::Tree::from_str(&svg, &options).unwrap();
        let text = tree
            .root()
            .children()
            .iter()
            .find_map(|n| match n {
                usvg::Node::Text(t) => Some(t.flattened().abs_bounding_box()),
                _ => None,
            })
            .expect("the SVG has a text");
        f64::from(text.top() + text.bottom()) / 2.0
    }

    #[test]
    fn centred_digits_sit_on_their_anchor_in_png_and_svg() {
        ensure_font().unwrap();
        let y = f64::from(ANCHOR.1);
        let (png, svg) = (png_middle(), svg_middle());
        assert!(
            (png - y).abs() <= 1.0,
            "PNG digits centred at {png}, not {y}"
        );
        assert!(
            (svg - y).abs() <= 1.0,
            "SVG digits centred at {svg}, not {y}"
        );
    }
}
