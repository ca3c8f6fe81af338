//! Shared drawing helpers, generic over the backend: text sizes, text, legends, colours,
//! ranges, tick labels and number formats.
//!
//! # Text sizes
//!
//! Figures are drawn for print at 300 dpi ([`DPI`](crate::render::DPI)): a one-column figure
//! is [`COLUMN`] = 1050 px wide, which is 3.5 in. A plotters font size of `s` px becomes an
//! SVG `font-size` of `s / 1.24` px (plotters' conversion; in the PNG the glyphs come out a
//! little larger, `s` being ascent plus descent, about 1.16 em), and one pixel at 300 dpi is
//! 72 / 300 = 0.24 pt, so the printed em is `s / 1.24 × 0.24 = 0.194 s` pt. Hence
//! [`LABEL`] = 37 px prints at 7.2 pt, [`DESC`] = 40 px at 7.7 pt, [`CAPTION`] = 42 px at
//! 8.1 pt and [`TITLE`] = 44 px at 8.5 pt when the figure is 3.5 in wide. No text is drawn
//! smaller than [`LABEL`]. A wider figure keeps that size in print only at `width / 300`
//! inches; every figure here is one column wide.

use std::ops::Range;

use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::render::{Area, Backend, Drawn, FAMILY, s};

/// Width of a one-column figure: 3.5 in at 300 dpi.
pub(crate) const COLUMN: u32 = 1050;
/// Figure title size (px), 8.5 pt in print.
pub(crate) const TITLE: u32 = 44;
/// Panel caption size (px), 8.1 pt in print.
pub(crate) const CAPTION: u32 = 42;
/// Axis description size (px), 7.7 pt in print.
pub(crate) const DESC: u32 = 40;
/// Tick label, legend and value label size (px), 7.2 pt in print: the smallest text.
pub(crate) const LABEL: u32 = 37;
/// Stroke width of data lines (px), 0.7 pt in print.
pub(crate) const STROKE: u32 = 3;

/// A font of the embedded family.
pub(crate) fn font(size: u32) -> FontDesc<'static> {
    (FAMILY, size).into_font()
}

/// Draws `text` at pixel `pos` of `area`, anchored at `h`/`v`.
pub(crate) fn text<DB: Backend>(
    area: &Area<DB>,
    text: &str,
    pos: (i32, i32),
    size: u32,
    h: HPos,
    v: VPos,
) -> Drawn {
    ink_text(area, text, pos, size, Pos::new(h, v), BLACK)
}

/// Draws `text` in `colour` at pixel `pos` of `area`, anchored at `anchor`. A text anchored at
/// `VPos::Center` has the middle of its digits and capitals on `pos`, in the PNG as in the SVG
/// (plotters itself puts it a few pixels higher, by a different amount on each backend).
pub(crate) fn ink_text<DB: Backend>(
    area: &Area<DB>,
    text: &str,
    pos: (i32, i32),
    size: u32,
    anchor: Pos,
    colour: RGBColor,
) -> Drawn {
    let (x, mut y) = pos;
    if matches!(anchor.v_pos, VPos::Center) {
        y += DB::centre_shift(size);
    }
    let style = font(size).color(&colour).pos(anchor);
    area.draw(&Text::new(text.to_string(), (x, y), style))
        .map_err(s)
}

/// Draws `text` rotated by 270° (reading bottom to top) centred at pixel `pos`.
pub(crate) fn vertical_text<DB: Backend>(
    area: &Area<DB>,
    text: &str,
    pos: (i32, i32),
    size: u32,
) -> Drawn {
    let style = font(size)
        .transform(FontTransform::Rotate270)
        .color(&BLACK)
        .pos(Pos::new(HPos::Center, VPos::Center));
    area.draw(&Text::new(text.to_string(), pos, style))
        .map_err(s)
}

/// Draws `lines` as a title, centred one under the other, and returns the area below them.
pub(crate) fn titled_lines<DB: Backend>(
    root: &Area<DB>,
    lines: &[String],
) -> Result<Area<DB>, String> {
    let (w, _) = root.dim_in_pixel();
    let step = TITLE as i32 + 8;
    for (i, line) in lines.iter().enumerate() {
        let at = (w as i32 / 2, 10 + step * i as i32);
        text(root, line, at, TITLE, HPos::Center, VPos::Top)?;
    }
    let (_, below) = root.split_vertically(20 + step * lines.len() as i32);
    Ok(below)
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

/// Evenly spaced ticks of a linear axis, and the decimals their labels need.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Ticks {
    /// Tick positions, ascending.
    pub values: Vec<f64>,
    /// Decimals of every label: as many as the step needs (`2`, `2.5`, `0.25`).
    pub decimals: usize,
}

impl Ticks {
    /// The finest ticks over `range` that are a step of 1, 2 or 5 × 10^k apart, at most `max`
    /// of them, and (with more than one) at least `room(label)` px apart for each label on an
    /// axis `length` px long.
    pub(crate) fn fit(
        range: &Range<f64>,
        length: u32,
        max: usize,
        room: impl Fn(&str) -> u32,
    ) -> Self {
        let span = range.end - range.start;
        if !(plottable(range.start) && plottable(range.end) && span > 0.0) {
            return Self {
                values: Vec::new(),
                decimals: 0,
            };
        }
        // From one step as wide as the whole span down to finer ones, until one does not fit.
        let top = span.log10().ceil() as i32;
        let mut best = Self::with_step(range, 10f64.powi(top), 0.max(-top) as usize);
        'finer: for e in (top - 20..top).rev() {
            for m in [5.0, 2.0, 1.0] {
                let step = m * 10f64.powi(e);
                let candidate = Self::with_step(range, step, 0.max(-e) as usize);
                let apart = f64::from(length) * step / span;
                let fits = candidate.values.len() <= max
                    && candidate
                        .values
                        .iter()
                        .all(|v| f64::from(room(&candidate.label(*v))) <= apart);
                if !fits {
                    break 'finer;
                }
                best = candidate;
            }
        }
        best
    }

    /// Every multiple of `step` in `range`.
    fn with_step(range: &Range<f64>, step: f64, decimals: usize) -> Self {
        let first = (range.start / step - 1e-9).ceil() as i64;
        let last = (range.end / step + 1e-9).floor() as i64;
        let values = (first..=last).map(|i| i as f64 * step).collect();
        Self { values, decimals }
    }

    /// The label of tick `v`.
    pub(crate) fn label(&self, v: f64) -> String {
        let text = format!("{v:.*}", self.decimals);
        // No "-0" for a zero that came out of the multiplication as a negative zero.
        if text
            .trim_start_matches('-')
            .chars()
            .all(|c| c == '0' || c == '.')
        {
            text.trim_start_matches('-').to_string()
        } else {
            text
        }
    }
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

/// Pixel width and height of `text` at `size` px, as plotters lays it out (the same on every
/// backend); a rough estimate if the font cannot measure it.
pub(crate) fn text_size(text: &str, size: u32) -> (u32, u32) {
    font(size).box_size(text).unwrap_or((
        (text.chars().count() as f64 * size as f64 * 0.58).ceil() as u32,
        size,
    ))
}

/// Pixel width of `text` at `size` px.
pub(crate) fn text_width(text: &str, size: u32) -> u32 {
    text_size(text, size).0
}

/// The symbol of a hand-drawn legend entry.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Mark {
    /// A filled square (bars, boxes).
    Square(RGBColor),
    /// A line, solid or dashed.
    Line(RGBColor, bool),
    /// A marker of [`marker`]'s shape `.1` (dot plots).
    Marker(RGBColor, usize),
}

/// Draws marker `shape` centred at pixel `at`, told apart where they overlap: 0 a filled
/// circle, 1 an open triangle, 2 an open square, 3 a cross (cycling).
pub(crate) fn marker<DB: Backend>(
    area: &Area<DB>,
    at: (i32, i32),
    shape: usize,
    c: RGBColor,
) -> Drawn {
    let (x, y) = at;
    let st = c.stroke_width(STROKE);
    match shape % 4 {
        0 => area.draw(&Circle::new(at, 11, c.filled())),
        1 => area.draw(&PathElement::new(
            vec![(x, y - 14), (x + 13, y + 9), (x - 13, y + 9), (x, y - 14)],
            st,
        )),
        2 => area.draw(&Rectangle::new([(x - 10, y - 10), (x + 10, y + 10)], st)),
        _ => area
            .draw(&PathElement::new(
                vec![(x - 11, y - 11), (x + 11, y + 11)],
                st,
            ))
            .and_then(|()| {
                area.draw(&PathElement::new(
                    vec![(x - 11, y + 11), (x + 11, y - 11)],
                    st,
                ))
            }),
    }
    .map_err(s)
}

/// Width of a legend symbol and the gap after it (px).
const KEY: i32 = 44;
/// Height of a legend row (px).
const ROW: i32 = LABEL as i32 + 12;
/// Gap between legend entries on one row (px).
const GAP: i32 = 36;

/// Top-left corners of `entries` flowed into rows at most `width` px wide (an entry wider than
/// that gets a row of its own), and the height they take.
fn legend_layout(entries: &[(Mark, String)], width: u32) -> (Vec<(i32, i32)>, u32) {
    let mut at = Vec::with_capacity(entries.len());
    let (mut x, mut y) = (0i32, 0i32);
    for (_, label) in entries {
        let w = KEY + text_width(label, LABEL) as i32;
        if x > 0 && x + w > width as i32 {
            x = 0;
            y += ROW;
        }
        at.push((x, y));
        x += w + GAP;
    }
    let height = if entries.is_empty() { 0 } else { y + ROW };
    (at, height as u32)
}

/// Height (px) of [`legend`] for `entries` flowed into `width` px.
pub(crate) fn legend_height(entries: &[(Mark, String)], width: u32) -> u32 {
    legend_layout(entries, width).1
}

/// Draws a legend of `entries` from its top-left corner `at` on `area`, flowed into rows at most
/// `width` px wide (give a small width for one entry per row).
pub(crate) fn legend<DB: Backend>(
    area: &Area<DB>,
    at: (i32, i32),
    width: u32,
    entries: &[(Mark, String)],
) -> Drawn {
    let (corners, _) = legend_layout(entries, width);
    for ((mark, label), (dx, dy)) in entries.iter().zip(corners) {
        let (x, y) = (at.0 + dx, at.1 + dy + ROW / 2);
        let key = KEY - 12;
        match *mark {
            Mark::Square(c) => area
                .draw(&Rectangle::new(
                    [(x, y - 12), (x + key, y + 12)],
                    c.filled(),
                ))
                .map_err(s)?,
            Mark::Marker(c, shape) => marker(area, (x + key / 2, y), shape, c)?,
            Mark::Line(c, false) => area
                .draw(&PathElement::new(
                    vec![(x, y), (x + key, y)],
                    c.stroke_width(STROKE + 1),
                ))
                .map_err(s)?,
            Mark::Line(c, true) => area
                .draw(&DashedPathElement::new(
                    vec![(x, y), (x + key, y)],
                    8,
                    5,
                    c.stroke_width(STROKE + 1),
                ))
                .map_err(s)?,
        }
        text(area, label, (x + KEY, y), LABEL, HPos::Left, VPos::Center)?;
    }
    Ok(())
}

/// A legend across the top of a one-column figure, under its title.
pub(crate) struct TopLegend {
    /// The entries, flowed into rows.
    pub entries: Vec<(Mark, String)>,
    /// The height they take (px).
    pub height: u32,
}

impl TopLegend {
    /// Lays `entries` out across a [`COLUMN`]-wide figure.
    pub(crate) fn new(entries: Vec<(Mark, String)>) -> Self {
        let height = legend_height(&entries, COLUMN - 40) + 30;
        Self { entries, height }
    }
}

/// Draws `title` and then `legend` at the top of `root`; returns the area below them.
pub(crate) fn title_and_legend<DB: Backend>(
    root: &Area<DB>,
    title: &str,
    top: &TopLegend,
) -> Result<Area<DB>, String> {
    let area = titled_lines(root, &[title.to_string()])?;
    top_legend(&area, top)
}

/// Draws `top` across the top of `area`; returns the area below it.
pub(crate) fn top_legend<DB: Backend>(
    area: &Area<DB>,
    top: &TopLegend,
) -> Result<Area<DB>, String> {
    let (w, _) = area.dim_in_pixel();
    let (legend_area, below) = area.split_vertically(top.height);
    legend(&legend_area, (20, 10), w - 40, &top.entries)?;
    Ok(below)
}

#[cfg(test)]
mod tests {
    use super::*;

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
    fn linear_ticks_take_the_finest_step_that_fits() {
        let wide = |_: &str| 0;
        // 0..10 with at most 6 ticks: a step of 2, labels without decimals.
        let t = Ticks::fit(&(0.0..9.98), 800, 6, wide);
        assert_eq!(t.values, vec![0.0, 2.0, 4.0, 6.0, 8.0]);
        assert_eq!(t.label(4.0), "4");
        // Labels 100 px wide on a 300 px axis: 10 / 2 = 5 steps of 60 px do not fit, 2 of
        // 150 px do.
        let t = Ticks::fit(&(0.0..10.0), 300, 6, |_| 100);
        assert_eq!(t.values, vec![0.0, 5.0, 10.0]);
        let t = Ticks::fit(&(-0.3..0.45), 800, 4, wide);
        assert_eq!(t.values.len(), 4);
        assert_eq!(
            t.values.iter().map(|v| t.label(*v)).collect::<Vec<_>>(),
            ["-0.2", "0.0", "0.2", "0.4"]
        );
        assert_eq!(
            Ticks::fit(&(5.0..5.0), 800, 4, wide).values,
            Vec::<f64>::new()
        );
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
