//! `timing.png`: a dot plot of the seconds per trajectory on a log axis, one row per method
//! (a marker per test set), with our twin's dataset generation and the research group's
//! Simulink twin as a reference.

use std::path::{Path, PathBuf};

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, VPos};
use twinfault_results::Timing;

use crate::draw::{
    COLUMN, DESC, LABEL, Mark, TopLegend, decades, fmt_seconds, font, log_tick, log_ticks, marker,
    text, text_width, title_and_legend,
};
use crate::error::PlotError;
use crate::names::{TWIN_GENERATION, method_colour, method_name, method_order, set_name};
use crate::render::{Area, Backend, Drawn, Figure, render, s};

/// The Simulink twin's published cost per trajectory: 8 h (in s) for 3600 trajectories.
pub(crate) const SIMULINK_SECONDS: f64 = 8.0 * 3600.0 / 3600.0;

/// Height of one row (px).
const ROW: u32 = 64;
/// Title, axis and margins (px).
const FRAME: u32 = 230;

/// Height of the timing figure for `rows` rows and a legend `legend_h` px high.
pub(crate) fn height(rows: usize, legend_h: u32) -> u32 {
    FRAME + legend_h + ROW * rows as u32
}

/// One row: a method (or the twin generation, or the Simulink reference) and its times.
struct Row {
    label: String,
    colour: RGBColor,
    /// (marker shape, seconds per trajectory), one per test set.
    points: Vec<(usize, f64)>,
}

/// The rows: every method with a positive finite time (in method order), the twin generation,
/// then the Simulink reference; and the test sets, in the order of their marker shapes.
fn rows(timing: &[Timing]) -> (Vec<Row>, Vec<String>) {
    let usable: Vec<&Timing> = timing
        .iter()
        .filter(|t| t.seconds_per_trajectory.is_finite() && t.seconds_per_trajectory > 0.0)
        .collect();
    let mut sets: Vec<String> = Vec::new();
    for t in usable.iter().filter(|t| t.what != TWIN_GENERATION) {
        if !sets.contains(&t.set) {
            sets.push(t.set.clone());
        }
    }
    let mut whats = method_order(
        usable
            .iter()
            .map(|t| &t.what)
            .filter(|w| *w != TWIN_GENERATION),
    );
    if usable.iter().any(|t| t.what == TWIN_GENERATION) {
        whats.push(TWIN_GENERATION.into());
    }
    let mut rows: Vec<Row> = whats
        .iter()
        .enumerate()
        .map(|(i, what)| Row {
            label: method_name(what),
            colour: method_colour(what, i),
            points: usable
                .iter()
                .filter(|t| t.what == *what)
                .map(|t| {
                    let shape = sets.iter().position(|x| *x == t.set).unwrap_or(0);
                    (shape, t.seconds_per_trajectory)
                })
                .collect(),
        })
        .collect();
    rows.push(Row {
        label: "Simulink twin (published)".into(),
        colour: RGBColor(110, 110, 110),
        points: vec![(0, SIMULINK_SECONDS)],
    });
    (rows, sets)
}

/// The value label of a row: one time, or the range when the sets differ by more than 5 %.
fn value_label(points: &[(usize, f64)]) -> String {
    let lo = points.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
    let hi = points.iter().map(|p| p.1).fold(0.0, f64::max);
    if hi > lo * 1.05 {
        format!("{}–{}", fmt_seconds(lo), fmt_seconds(hi))
    } else {
        fmt_seconds(hi)
    }
}

struct TimingFigure {
    rows: Vec<Row>,
    x: std::ops::Range<f64>,
    legend: TopLegend,
}

/// Draws `timing.png`; `None` when no row has a positive finite time.
pub(crate) fn timing(dir: &Path, timing: &[Timing]) -> Result<Option<PathBuf>, PlotError> {
    let (rows, sets) = rows(timing);
    // Only the Simulink reference: nothing of ours to show.
    if rows.len() < 2 {
        return Ok(None);
    }
    // Room on the right for the value labels: half a decade more.
    let all = rows
        .iter()
        .flat_map(|r| r.points.iter().flat_map(|p| [p.1, p.1 * 8.0]));
    let Some(x) = decades(all) else {
        return Ok(None);
    };
    let entries: Vec<(Mark, String)> = sets
        .iter()
        .enumerate()
        .map(|(i, set)| (Mark::Marker(BLACK, i), set_name(set)))
        .collect();
    let key = TopLegend::new(entries);
    let legend_h = key.height;
    let size = (COLUMN, height(rows.len(), legend_h));
    let figure = TimingFigure {
        rows,
        x,
        legend: key,
    };
    render(&dir.join("timing.png"), size, &figure).map(Some)
}

impl Figure for TimingFigure {
    fn draw<DB: Backend>(&self, root: &Area<DB>) -> Drawn {
        let plot_area = title_and_legend(root, "Wall time per trajectory, one core", &self.legend)?;
        let n = self.rows.len();
        let label_w = self
            .rows
            .iter()
            .map(|r| text_width(&r.label, LABEL))
            .max()
            .unwrap_or(100)
            + 24;
        let x = &self.x;
        let mut chart = ChartBuilder::on(&plot_area)
            .margin(10)
            .margin_right(40)
            .x_label_area_size(DESC + LABEL + 40)
            .y_label_area_size(label_w)
            .build_cartesian_2d(
                x.clone().log_scale().with_key_points(log_ticks(x)),
                -0.5f64..(n as f64 - 0.5),
            )
            .map_err(s)?;
        chart
            .configure_mesh()
            .disable_y_mesh()
            .disable_y_axis()
            .x_desc("seconds per trajectory (log)")
            .x_label_formatter(&log_tick)
            .label_style(font(LABEL))
            .axis_desc_style(font(DESC))
            .light_line_style(WHITE)
            .bold_line_style(RGBColor(225, 225, 225))
            .draw()
            .map_err(s)?;
        for (i, r) in self.rows.iter().enumerate() {
            let y = (n - 1 - i) as f64;
            // A faint guide from the axis to the markers, as dot plots have.
            let hi = r.points.iter().map(|p| p.1).fold(0.0, f64::max);
            chart
                .draw_series([PathElement::new(
                    vec![(x.start, y), (x.end, y)],
                    RGBColor(210, 210, 210).stroke_width(1),
                )])
                .map_err(s)?;
            for &(shape, v) in &r.points {
                marker(root, chart.backend_coord(&(v, y)), shape, r.colour)?;
            }
            let (px, py) = chart.backend_coord(&(hi, y));
            let value = value_label(&r.points);
            text(root, &value, (px + 22, py), LABEL, HPos::Left, VPos::Center)?;
            let (lx, _) = chart.backend_coord(&(x.start, y));
            text(
                root,
                &r.label,
                (lx - 12, py),
                LABEL,
                HPos::Right,
                VPos::Center,
            )?;
        }
        Ok(())
    }
}
