//! Shared drawing machinery: the embedded font, atomic PNG output, colours, ranges and labels.

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::error::PlotError;

/// DejaVu Sans, see `assets/LICENSE-DejaVu.txt`.
static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// The drawing area of a bitmap figure.
pub(crate) type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// What a drawing step returns: plotters' errors as text (they borrow the backend).
pub(crate) type Drawn = Result<(), String>;

/// Font family every text uses (registered by [`ensure_font`]).
pub(crate) const FAMILY: &str = "sans-serif";
/// Figure title size (px).
pub(crate) const TITLE: u32 = 23;
/// Panel caption size (px).
pub(crate) const CAPTION: u32 = 20;
/// Axis description size (px).
pub(crate) const DESC: u32 = 18;
/// Tick label and legend size (px).
pub(crate) const LABEL: u32 = 16;

/// Registers the embedded font once; plotters' `ab_glyph` text panics without a registered font.
fn ensure_font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    if ok { Ok(()) } else { Err(PlotError::Font) }
}

/// Draws a `size` PNG at `path` atomically: into a temporary file in the same folder, renamed
/// into place only once complete.
pub(crate) fn render(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&Area<'_>) -> Drawn,
) -> Result<PathBuf, PlotError> {
    ensure_font()?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&dir).map_err(|source| PlotError::Io {
        path: dir.clone(),
        action: "cannot create the figures folder",
        source,
    })?;
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "figure".into());
    // The `.png` suffix tells plotters' encoder the format.
    let tmp = tempfile::Builder::new()
        .prefix(&format!(".{stem}."))
        .suffix(".png")
        .tempfile_in(&dir)
        .map_err(|source| PlotError::Io {
            path: dir.clone(),
            action: "cannot create a temporary figure file",
            source,
        })?;
    let drawn = {
        let root = BitMapBackend::new(tmp.path(), size).into_drawing_area();
        root.fill(&WHITE)
            .map_err(|e| e.to_string())
            .and_then(|()| draw(&root))
            .and_then(|()| root.present().map_err(|e| e.to_string()))
    };
    drawn.map_err(|message| PlotError::Draw {
        path: path.to_path_buf(),
        message,
    })?;
    // Temporary files are private (0600); a figure is for everyone to read.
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
    Ok(path.to_path_buf())
}

/// Maps any displayable plotters error to text.
pub(crate) fn s<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// A font of the embedded family.
pub(crate) fn font(size: u32) -> FontDesc<'static> {
    (FAMILY, size).into_font()
}

/// Text style anchored at `h`/`v`.
pub(crate) fn text_style(size: u32, h: HPos, v: VPos) -> TextStyle<'static> {
    font(size).color(&BLACK).pos(Pos::new(h, v))
}

/// Draws `text` at pixel `pos` of `area`, anchored at `h`/`v`.
pub(crate) fn text(
    area: &Area<'_>,
    text: &str,
    pos: (i32, i32),
    size: u32,
    h: HPos,
    v: VPos,
) -> Drawn {
    area.draw(&Text::new(text.to_string(), pos, text_style(size, h, v)))
        .map_err(s)
}

/// Draws `text` rotated by 270° (reading bottom to top) centred at pixel `pos`.
pub(crate) fn vertical_text(area: &Area<'_>, text: &str, pos: (i32, i32), size: u32) -> Drawn {
    let style = font(size)
        .transform(FontTransform::Rotate270)
        .color(&BLACK)
        .pos(Pos::new(HPos::Center, VPos::Center));
    area.draw(&Text::new(text.to_string(), pos, style))
        .map_err(s)
}

/// Tableau 10: distinguishable on white, one per observer or method.
pub(crate) const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// The `i`-th palette colour (cycling).
pub(crate) fn colour(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// The same colour for a method in every figure; unknown methods take palette colours from 5 on.
pub(crate) fn method_colour(method: &str, fallback: usize) -> RGBColor {
    use twinfault_experiments::results::method;
    match method {
        method::MEKF_SURROGATE => PALETTE[0],
        method::MEKF_PHYSICS => PALETTE[1],
        method::LSTM_CLASSIFIER => PALETTE[2],
        method::MEKF_SURROGATE_AUGMENTED => PALETTE[4],
        method::MEKF_SURROGATE_KNOWN_ONSET => PALETTE[9],
        "twin_generation" => PALETTE[3],
        _ => colour(5 + fallback),
    }
}

/// Whether `v` can be drawn: finite and below 1e15 in magnitude (larger values are garbage for
/// any quantity drawn here, and would overflow range and pixel arithmetic).
pub(crate) fn plottable(v: f64) -> bool {
    v.is_finite() && v.abs() < 1e15
}

/// Smallest and largest [`plottable`] value, if any.
pub(crate) fn finite_bounds(values: impl IntoIterator<Item = f64>) -> Option<(f64, f64)> {
    values
        .into_iter()
        .filter(|v| plottable(*v))
        .fold(None, |acc, v| match acc {
            None => Some((v, v)),
            Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
        })
}

/// `lo..hi` widened by 5 % on each side, and to a visible span when flat; `-1..1` without data.
pub(crate) fn padded(bounds: Option<(f64, f64)>) -> Range<f64> {
    let Some((lo, hi)) = bounds.filter(|(lo, hi)| plottable(*lo) && plottable(*hi) && lo <= hi)
    else {
        return -1.0..1.0;
    };
    let span = hi - lo;
    if span <= 1e-9 * lo.abs().max(hi.abs()).max(1e-12) {
        let d = (lo.abs() * 0.05).max(1.0);
        return (lo - d)..(hi + d);
    }
    let d = span * 0.05;
    (lo - d)..(hi + d)
}

/// Whole decades around the positive finite values (`None` without any).
pub(crate) fn decades(values: impl IntoIterator<Item = f64>) -> Option<Range<f64>> {
    let (lo, hi) = finite_bounds(values.into_iter().filter(|v| *v > 0.0))?;
    let lo_e = lo.log10().floor();
    let mut hi_e = hi.log10().ceil();
    if hi_e <= lo_e {
        hi_e = lo_e + 1.0;
    }
    // Keep plotters' key-point search in a sane range even for absurd inputs.
    let lo_e = lo_e.max(-15.0);
    let hi_e = hi_e.min(15.0).max(lo_e + 1.0);
    Some(10f64.powf(lo_e)..10f64.powf(hi_e))
}

/// Key points of a log axis over `range`: 1, 2, 5 per decade over up to three decades, whole
/// decades over more.
pub(crate) fn log_ticks(range: &Range<f64>) -> Vec<f64> {
    let lo = range.start.log10().floor() as i32;
    let hi = range.end.log10().ceil() as i32;
    let mults: &[f64] = if hi - lo <= 3 {
        &[1.0, 2.0, 5.0]
    } else {
        &[1.0]
    };
    let mut ticks = Vec::new();
    for e in lo.max(-15)..=hi.min(15) {
        for m in mults {
            let v = m * 10f64.powi(e);
            if v >= range.start * (1.0 - 1e-9) && v <= range.end * (1.0 + 1e-9) {
                ticks.push(v);
            }
        }
    }
    ticks
}

/// Tick label of a log axis: `0.001`, `0.2`, `50`, `2e-5`, `1e6`.
pub(crate) fn log_tick(v: &f64) -> String {
    if !v.is_finite() || *v <= 0.0 {
        return String::new();
    }
    // Three significant digits, then the shortest form.
    let r: f64 = format!("{v:.2e}").parse().unwrap_or(*v);
    if (1e-3..1e5).contains(&r) {
        return format!("{r}");
    }
    let e = r.log10().floor();
    let m: f64 = format!("{:.2}", r / 10f64.powf(e)).parse().unwrap_or(1.0);
    if m == 1.0 {
        format!("1e{e}")
    } else {
        format!("{m}e{e}")
    }
}

/// A time in seconds with three significant digits: `25.0 µs`, `300 µs`, `12.3 ms`, `8.00 s`.
pub(crate) fn fmt_seconds(v: f64) -> String {
    if !v.is_finite() {
        return "n/a".into();
    }
    let sig3 = |x: f64| {
        let a = x.abs();
        if a >= 100.0 {
            format!("{x:.0}")
        } else if a >= 10.0 {
            format!("{x:.1}")
        } else {
            format!("{x:.2}")
        }
    };
    let a = v.abs();
    if a >= 1.0 {
        format!("{} s", sig3(v))
    } else if a >= 1e-3 {
        format!("{} ms", sig3(v * 1e3))
    } else {
        format!("{} µs", sig3(v * 1e6))
    }
}

/// A short label name: `healthy`, `m1 stuck`, `m3 SSE`; other names with spaces for `_`.
pub(crate) fn short_label(name: &str) -> String {
    if let Some(rest) = name.strip_prefix("motor_")
        && let Some((motor, kind)) = rest.split_once('_')
        && motor.chars().all(|c| c.is_ascii_digit())
    {
        let kind = match kind {
            "stuck" => "stuck".to_string(),
            "steady_state_error" => "SSE".to_string(),
            other => other.replace('_', " "),
        };
        return format!("m{motor} {kind}");
    }
    let s = name.replace('_', " ");
    if s.chars().count() > 16 {
        let cut: String = s.chars().take(15).collect();
        format!("{cut}…")
    } else {
        s
    }
}

/// A name safe inside a file name: anything but ASCII letters, digits, `-` and `_` becomes `_`.
pub(crate) fn file_part(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.is_empty() { "_".into() } else { s }
}

/// Splits a polyline at points that are not [`plottable`] into runs of at least one point.
pub(crate) fn finite_runs(points: &[(f64, f64)]) -> Vec<Vec<(f64, f64)>> {
    let mut runs = Vec::new();
    let mut cur = Vec::new();
    for &(x, y) in points {
        if plottable(x) && plottable(y) {
            cur.push((x, y));
        } else if !cur.is_empty() {
            runs.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        runs.push(cur);
    }
    runs
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_labels() {
        assert_eq!(short_label("healthy"), "healthy");
        assert_eq!(short_label("motor_1_stuck"), "m1 stuck");
        assert_eq!(short_label("motor_4_steady_state_error"), "m4 SSE");
        assert_eq!(short_label("something_else"), "something else");
        assert_eq!(
            short_label("a_very_long_label_name_indeed").chars().count(),
            16
        );
    }

    #[test]
    fn file_parts_cannot_escape_the_folder() {
        assert_eq!(file_part("../../etc"), "______etc");
        assert_eq!(file_part("real_2024_10_03"), "real_2024_10_03");
        assert_eq!(file_part(""), "_");
    }

    #[test]
    fn ranges_survive_bad_values() {
        assert_eq!(
            finite_bounds([f64::NAN, 2.0, f64::INFINITY, -1.0]),
            Some((-1.0, 2.0))
        );
        assert_eq!(finite_bounds([f64::NAN, 1e300]), None);
        let r = padded(Some((3.0, 3.0)));
        assert!(r.start < 3.0 && r.end > 3.0);
        assert_eq!(padded(None), -1.0..1.0);
        assert_eq!(decades([0.0, -1.0, 0.002, 0.3]), Some(1e-3..1.0));
        assert_eq!(decades([5.0]), Some(1.0..10.0));
        assert_eq!(decades([0.0, f64::NAN]), None);
    }

    #[test]
    fn runs_split_at_nan() {
        let p = [
            (0.0, 1.0),
            (1.0, f64::NAN),
            (2.0, 2.0),
            (3.0, 3.0),
            (f64::NAN, 0.0),
        ];
        let runs = finite_runs(&p);
        assert_eq!(runs, vec![vec![(0.0, 1.0)], vec![(2.0, 2.0), (3.0, 3.0)]]);
    }

    #[test]
    fn tick_and_time_formats() {
        assert_eq!(log_tick(&1e-3), "0.001");
        assert_eq!(log_tick(&0.2), "0.2");
        assert_eq!(log_tick(&(5.0 * 10f64.powi(-1))), "0.5");
        assert_eq!(log_tick(&100.0), "100");
        assert_eq!(log_tick(&2e-6), "2e-6");
        assert_eq!(log_tick(&1e6), "1e6");
        assert_eq!(log_tick(&f64::NAN), "");
        assert_eq!(
            log_ticks(&(0.1..10.0)),
            vec![0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0]
        );
        assert_eq!(log_ticks(&(1e-4..10.0)).len(), 6);
        assert_eq!(fmt_seconds(8.0), "8.00 s");
        assert_eq!(fmt_seconds(0.0123), "12.3 ms");
        assert_eq!(fmt_seconds(3e-4), "300 µs");
        assert_eq!(fmt_seconds(2.5e-5), "25.0 µs");
    }
}

/// The symbol of a hand-drawn legend entry.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Mark {
    /// A filled square (bars, boxes).
    Square(RGBColor),
    /// A line, solid or dashed.
    Line(RGBColor, bool),
}

/// Draws a legend of `entries` with its top-left corner at pixel `at` of `area`.
pub(crate) fn legend(area: &Area<'_>, at: (i32, i32), entries: &[(Mark, String)]) -> Drawn {
    let (x, y0) = at;
    for (i, (mark, label)) in entries.iter().enumerate() {
        let y = y0 + 12 + 28 * i as i32;
        match *mark {
            Mark::Square(c) => area
                .draw(&Rectangle::new([(x, y - 8), (x + 24, y + 8)], c.filled()))
                .map_err(s)?,
            Mark::Line(c, false) => area
                .draw(&PathElement::new(
                    vec![(x, y), (x + 24, y)],
                    c.stroke_width(3),
                ))
                .map_err(s)?,
            Mark::Line(c, true) => area
                .draw(&DashedPathElement::new(
                    vec![(x, y), (x + 24, y)],
                    5,
                    3,
                    c.stroke_width(3),
                ))
                .map_err(s)?,
        }
        text(area, label, (x + 32, y), LABEL, HPos::Left, VPos::Center)?;
    }
    Ok(())
}

/// Rough pixel width of `text` at `size` px (DejaVu Sans averages ~0.55 em per character).
pub(crate) fn text_width(text: &str, size: u32) -> u32 {
    (text.chars().count() as f64 * size as f64 * 0.58).ceil() as u32
}
