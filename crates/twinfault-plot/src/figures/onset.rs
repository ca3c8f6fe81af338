//! `onset.png`: per bank and test set, the median onset error and the median detection delay of
//! the faulty runs, with the runs alarmed and the healthy runs falsely alarmed in the label.

use std::path::{Path, PathBuf};

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, VPos};
use twinfault_results::Metrics;

use crate::draw::{COLUMN, DESC, LABEL, font, text, text_width, titled_lines};
use crate::error::PlotError;
use crate::names::{method_colour, method_name, method_order, set_name};
use crate::render::{Area, Backend, Drawn, Figure, render, s};

/// Width of the figure, two columns (7 in at 300 dpi: its row labels need the room); its
/// height grows with the rows.
const WIDTH: u32 = 2 * COLUMN;

struct Row {
    label: String,
    colour: RGBColor,
    onset_error: Option<f64>,
    delay: Option<f64>,
}

fn rows(metrics: &Metrics) -> Vec<Row> {
    let mut rows = Vec::new();
    for (set, t) in &metrics.test_sets {
        for (i, method) in method_order(t.methods.keys()).iter().enumerate() {
            let Some(o) = &t.methods[method].extra.onset else {
                continue;
            };
            let finite = |v: Option<f64>| v.filter(|v| v.is_finite());
            rows.push(Row {
                label: format!(
                    "{}, {}: {}/{} alarmed, {}/{} healthy alarmed, {} dated",
                    method_name(method),
                    set_name(set),
                    o.detected,
                    o.faulty,
                    o.healthy_alarms,
                    o.healthy,
                    o.dated
                ),
                colour: method_colour(method, i),
                onset_error: finite(o.median_onset_error_s),
                delay: finite(o.median_detection_delay_s),
            });
        }
    }
    rows
}

/// Draws `onset.png`; `None` when no method reports onset statistics.
pub(crate) fn onset(dir: &Path, metrics: &Metrics) -> Result<Option<PathBuf>, PlotError> {
    let rows = rows(metrics);
    if rows.is_empty() {
        return Ok(None);
    }
    let n = rows.len();
    let top = rows
        .iter()
        .flat_map(|r| [r.onset_error, r.delay])
        .flatten()
        .fold(1.0f64, f64::max)
        * 1.15;
    let label_w = rows
        .iter()
        .map(|r| text_width(&r.label, LABEL))
        .max()
        .unwrap_or(100)
        .clamp(160, 1500)
        + 40;
    let height = (200 + 110 * n as u32).max(500);
    let figure = Onset { rows, top, label_w };
    render(&dir.join("onset.png"), (WIDTH, height), &figure).map(Some)
}

struct Onset {
    rows: Vec<Row>,
    top: f64,
    label_w: u32,
}

impl Figure for Onset {
    fn draw<DB: Backend>(&self, root: &Area<DB>) -> Drawn {
        let (rows, top, label_w, n) = (&self.rows, self.top, self.label_w, self.rows.len());
        let area = titled_lines(
            root,
            &["Faulty runs: median onset error (dark bar) and detection delay (pale bar)".into()],
        )?;
        let mut chart = ChartBuilder::on(&area)
            .margin(10)
            .margin_right(140)
            .x_label_area_size(DESC + LABEL + 40)
            .y_label_area_size(label_w)
            .build_cartesian_2d(0f64..top, -0.5f64..(n as f64 - 0.5))
            .map_err(s)?;
        chart
            .configure_mesh()
            .disable_y_mesh()
            .disable_y_axis()
            .x_desc("seconds after the true onset")
            .x_labels(6)
            .label_style(font(LABEL))
            .axis_desc_style(font(DESC))
            .light_line_style(WHITE)
            .draw()
            .map_err(s)?;
        for (i, r) in rows.iter().enumerate() {
            let y = (n - 1 - i) as f64;
            for (value, offset, solid) in [(r.onset_error, 0.17, true), (r.delay, -0.17, false)] {
                let (py0, py1) = (y + offset - 0.15, y + offset + 0.15);
                match value {
                    Some(v) => {
                        let style = if solid {
                            r.colour.filled()
                        } else {
                            r.colour.mix(0.35).filled()
                        };
                        chart
                            .draw_series([Rectangle::new([(0.0, py0), (v, py1)], style)])
                            .map_err(s)?;
                        let (px, py) = chart.backend_coord(&(v, y + offset));
                        text(
                            root,
                            &format!("{v:.2} s"),
                            (px + 6, py),
                            LABEL,
                            HPos::Left,
                            VPos::Center,
                        )?;
                    }
                    None => {
                        let (px, py) = chart.backend_coord(&(0.0, y + offset));
                        text(root, "none", (px + 6, py), LABEL, HPos::Left, VPos::Center)?;
                    }
                }
            }
            let (lx, py) = chart.backend_coord(&(0.0, y));
            text(
                root,
                &r.label,
                (lx - 10, py),
                LABEL,
                HPos::Right,
                VPos::Center,
            )?;
        }
        Ok(())
    }
}
