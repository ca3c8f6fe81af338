//! Stacked time-series panels: the building block of the observer, free-run, fidelity and
//! dataset figures.

use std::ops::Range;

use plotters::element::DashedPathElement;
use plotters::prelude::*;

use crate::draw::{
    CAPTION, DESC, LABEL, Mark, Ticks, TopLegend, finite_bounds, finite_runs, font, padded,
    plottable, text_size, text_width, titled_lines, top_legend,
};
use crate::render::{Area, Backend, Drawn, Figure, s};

/// One curve of a panel.
pub(crate) struct Line {
    /// Legend entry (none: not in the legend).
    pub label: Option<String>,
    /// Colour.
    pub colour: RGBColor,
    /// Stroke width (px).
    pub width: u32,
    /// Dashed instead of solid.
    pub dashed: bool,
    /// (time, value); non-finite points break the curve.
    pub points: Vec<(f64, f64)>,
}

impl Line {
    /// A solid line from matching time and value slices (the shorter one sets the length).
    pub fn new(
        label: Option<String>,
        colour: RGBColor,
        width: u32,
        t: &[f64],
        y: impl IntoIterator<Item = f64>,
    ) -> Self {
        Self {
            label,
            colour,
            width,
            dashed: false,
            points: t.iter().copied().zip(y).collect(),
        }
    }

    /// The same line, dashed.
    pub fn dashed(mut self) -> Self {
        self.dashed = true;
        self
    }
}

/// One panel: a y quantity over time.
pub(crate) struct Panel {
    /// Caption above the panel.
    pub caption: Option<String>,
    /// y axis description with unit.
    pub y_desc: String,
    /// Curves, drawn in order (later on top).
    pub lines: Vec<Line>,
    /// Vertical markers (time, legend label), e.g. a fault onset.
    pub markers: Vec<(f64, String)>,
    /// Whether to draw the legend in this panel (inside the plot, top right).
    pub legend: bool,
    /// A fixed y range (shared by panels that are compared); the data's, padded, without.
    pub y_range: Option<Range<f64>>,
}

impl Panel {
    /// A panel without caption, markers or legend.
    pub fn new(y_desc: impl Into<String>, lines: Vec<Line>) -> Self {
        Self {
            caption: None,
            y_desc: y_desc.into(),
            lines,
            markers: Vec::new(),
            legend: false,
            y_range: None,
        }
    }

    /// Legend entries of the labelled curves, then of the first marker.
    pub fn legend_entries(&self) -> Vec<(Mark, String)> {
        let lines = self.lines.iter().filter_map(|l| {
            let label = l.label.clone()?;
            Some((Mark::Line(l.colour, l.dashed), label))
        });
        let marker = self
            .markers
            .first()
            .map(|(_, label)| (Mark::Line(MARKER, true), label.clone()));
        lines.chain(marker).collect()
    }
}

/// Colour of the vertical markers.
const MARKER: RGBColor = RED;

/// The common time axis of a set of panels (`None` when no curve has a finite point).
pub(crate) fn time_range<'a>(panels: impl IntoIterator<Item = &'a Panel>) -> Option<Range<f64>> {
    let (lo, hi) = finite_bounds(panels.into_iter().flat_map(|p| {
        p.lines.iter().flat_map(|l| {
            l.points
                .iter()
                .filter(|(_, y)| plottable(*y))
                .map(|(x, _)| *x)
        })
    }))?;
    Some(if hi > lo {
        lo..hi
    } else {
        (lo - 0.5)..(hi + 0.5)
    })
}

/// Draws `panel` into `area` over time range `x`; `x_desc` labels the time axis (bottom panels).
pub(crate) fn draw_panel<DB: Backend>(
    area: &Area<DB>,
    panel: &Panel,
    x: Range<f64>,
    x_desc: Option<&str>,
) -> Drawn {
    let y = panel.y_range.clone().unwrap_or_else(|| {
        padded(finite_bounds(panel.lines.iter().flat_map(|l| {
            l.points
                .iter()
                .filter(|(t, _)| plottable(*t))
                .map(|(_, y)| *y)
        })))
    });
    let x_area = if x_desc.is_some() {
        DESC + LABEL + 30
    } else {
        LABEL + 16
    };
    let y_area = DESC + LABEL * 3;
    // The ticks get the room the plot will have: the area less margins, label areas and caption.
    let (w, h) = area.dim_in_pixel();
    let caption = panel
        .caption
        .as_ref()
        .map_or(0, |c| text_size(c, CAPTION).1 + 10);
    let plot_w = w.saturating_sub(8 + 30 + y_area);
    let plot_h = h.saturating_sub(8 + 8 + x_area + caption);
    let x_ticks = Ticks::fit(&x, plot_w, 6, |l| text_width(l, LABEL) + LABEL);
    let y_ticks = Ticks::fit(&y, plot_h, 4, |_| LABEL);
    let mut builder = ChartBuilder::on(area);
    builder
        .margin(8)
        .margin_right(30)
        .x_label_area_size(x_area)
        .y_label_area_size(y_area);
    if let Some(c) = &panel.caption {
        builder.caption(c, font(CAPTION));
    }
    let mut chart = builder
        .build_cartesian_2d(x.clone(), y.clone())
        .map_err(s)?;
    let y_fmt = |v: &f64| y_ticks.label(*v);
    let x_fmt = |v: &f64| x_ticks.label(*v);
    let mut mesh = chart.configure_mesh();
    mesh.y_desc(panel.y_desc.as_str())
        .y_label_formatter(&y_fmt)
        .x_label_formatter(&x_fmt)
        .label_style(font(LABEL))
        .axis_desc_style(font(DESC))
        // Plotters picks the finest step of 1, 2 or 5 × 10^k with at most this many ticks:
        // the step of `Ticks`, which is the finest that also leaves room for the labels.
        .x_labels(x_ticks.values.len())
        .y_labels(y_ticks.values.len())
        .light_line_style(WHITE);
    if let Some(d) = x_desc {
        mesh.x_desc(d);
    }
    mesh.draw().map_err(s)?;

    let mut labelled = false;
    for line in &panel.lines {
        let style = line.colour.stroke_width(line.width);
        let runs = finite_runs(&line.points);
        if runs.is_empty() {
            continue;
        }
        let anno = if line.dashed {
            chart.draw_series(
                runs.into_iter()
                    .map(|r| DashedPathElement::new(r, 8, 5, style)),
            )
        } else {
            chart.draw_series(runs.into_iter().map(|r| PathElement::new(r, style)))
        }
        .map_err(s)?;
        if let Some(label) = &line.label {
            labelled = true;
            let key = style.stroke_width(3);
            let anno = anno.label(label.as_str());
            if line.dashed {
                anno.legend(move |(x, y)| {
                    DashedPathElement::new(vec![(x, y), (x + 36, y)], 8, 5, key)
                });
            } else {
                anno.legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 36, y)], key));
            }
        }
    }
    for (i, (t, label)) in panel.markers.iter().enumerate() {
        if !plottable(*t) || !x.contains(t) {
            continue;
        }
        let style = MARKER.stroke_width(3);
        let anno = chart
            .draw_series(std::iter::once(DashedPathElement::new(
                vec![(*t, y.start), (*t, y.end)],
                6,
                4,
                style,
            )))
            .map_err(s)?;
        if i == 0 {
            labelled = true;
            anno.label(label.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 36, y)], style));
        }
    }
    if panel.legend && labelled {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(font(LABEL))
            .legend_area_size(50)
            .draw()
            .map_err(s)?;
    }
    Ok(())
}

/// Draws `panels` stacked top to bottom in `area`, the time axis labelled on the last one.
pub(crate) fn draw_stack<DB: Backend>(area: &Area<DB>, panels: &[Panel], x: Range<f64>) -> Drawn {
    if panels.is_empty() {
        return Ok(());
    }
    // The bottom panel also holds the time axis' description: it gets that much more height,
    // so every plot is the same size.
    let (_, h) = area.dim_in_pixel();
    let extra = (DESC + 14) as i32;
    let n = panels.len() as i32;
    let each = ((h as i32 - extra) / n).max(1);
    let mut rest = area.clone();
    for (i, panel) in panels.iter().enumerate() {
        let last = i + 1 == panels.len();
        let (row, below) = if last {
            (rest.clone(), rest.clone())
        } else {
            rest.split_vertically(each)
        };
        draw_panel(&row, panel, x.clone(), last.then_some("time (s)"))?;
        rest = below;
    }
    Ok(())
}

/// A titled stack of panels over a common time axis (observer, free-run figures).
pub(crate) struct Stack {
    /// Figure title, one or more lines.
    pub title: Vec<String>,
    /// A legend under the title, clear of the curves (none: each panel's own, if any).
    pub legend: Option<TopLegend>,
    /// Panels, top to bottom.
    pub panels: Vec<Panel>,
    /// Time range.
    pub x: Range<f64>,
}

impl Figure for Stack {
    fn draw<DB: Backend>(&self, root: &Area<DB>) -> Drawn {
        let mut area = titled_lines(root, &self.title)?;
        if let Some(top) = &self.legend {
            area = top_legend(&area, top)?;
        }
        draw_stack(&area, &self.panels, self.x.clone())
    }
}

/// A titled figure of two columns of panels (fidelity and dataset figures): joints on the left,
/// x, y, z on the right, `rows` rows each.
pub(crate) struct TwoColumns {
    /// Figure title.
    pub title: String,
    /// Left column, top to bottom.
    pub left: Vec<Panel>,
    /// Right column, top to bottom.
    pub right: Vec<Panel>,
    /// Rows of each column.
    pub rows: usize,
    /// Time range.
    pub x: Range<f64>,
}

impl Figure for TwoColumns {
    fn draw<DB: Backend>(&self, root: &Area<DB>) -> Drawn {
        let area = titled_lines(root, std::slice::from_ref(&self.title))?;
        let (l, r) = area.split_horizontally(area.dim_in_pixel().0 / 2);
        for (col, panels) in [(l, &self.left), (r, &self.right)] {
            let cells = col.split_evenly((self.rows, 1));
            for (i, (p, cell)) in panels.iter().zip(&cells).enumerate() {
                let desc = (i + 1 == panels.len()).then_some("time (s)");
                draw_panel(cell, p, self.x.clone(), desc)?;
            }
        }
        Ok(())
    }
}
