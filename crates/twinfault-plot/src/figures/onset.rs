//! `onset.png`: per bank and test set, the median onset error and the median detection delay of
//! the faulty runs, with the runs alarmed and the healthy runs falsely alarmed in the label.

use std::path::{Path, PathBuf};

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, VPos};
use twinfault_experiments::results::Metrics;

use crate::error::PlotError;
use crate::figures::accuracy::method_order;
use crate::render::{DESC, LABEL, TITLE, font, method_colour, render, s, text, text_width};

/// Width of the figure; its height grows with the rows.
const WIDTH: u32 = 1500;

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
            let Some(o) = t.methods[method].extra.get("onset") else {
                continue;
            };
            let u = |k: &str| o.get(k).and_then(|v| v.as_u64()).unwrap_or(0);
            let f = |k: &str| o.get(k).and_then(|v| v.as_f64()).filter(|v| v.is_finite());
            rows.push(Row {
                label: format!(
                    "{method} · {set}: {}/{} alarmed, {}/{} healthy alarmed, {} dated",
                    u("detected"),
                    u("faulty"),
                    u("healthy_alarms"),
                    u("healthy"),
                    u("dated")
                ),
                colour: method_colour(method, i),
                onset_error: f("median_onset_error_s"),
                delay: f("median_detection_delay_s"),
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
        .map(|r| text_width(&r.label, LABEL) * 11 / 10)
        .max()
        .unwrap_or(100)
        .clamp(160, 900)
        + 30;
    let path = dir.join("onset.png");
    let height = (170 + 52 * n as u32).max(420);
    render(&path, (WIDTH, height), |root| {
        let area = root
            .titled(
                "Faulty runs: median onset error (dark bar) and detection delay (pale bar)",
                font(TITLE),
            )
            .map_err(s)?;
        let mut chart = ChartBuilder::on(&area)
            .margin(10)
            .margin_right(70)
            .x_label_area_size(60)
            .y_label_area_size(label_w)
            .build_cartesian_2d(0f64..top, -0.5f64..(n as f64 - 0.5))
            .map_err(s)?;
        chart
            .configure_mesh()
            .disable_y_mesh()
            .disable_y_axis()
            .x_desc("seconds after the true onset")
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
    })
    .map(Some)
}
