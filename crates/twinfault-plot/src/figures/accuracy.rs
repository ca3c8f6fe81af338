//! `accuracy.png`: accuracy per test set and method as horizontal bars with Wilson 95 %
//! intervals, and the paper's published accuracies as reference lines.

use std::path::{Path, PathBuf};

use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use twinfault_results::{MethodMetrics, Metrics};

use crate::draw::{
    COLUMN, DESC, LABEL, Mark, STROKE, TopLegend, font, ink_text, text, text_width,
    title_and_legend,
};
use crate::error::PlotError;
use crate::names::{method_colour, method_name, method_order, set_name};
use crate::render::{Area, Backend, Drawn, Figure, render, s};

/// The paper's accuracies on the real runs: the filter bank and the LSTM classifier.
const PAPER: [(f64, &str); 2] = [(94.0, "bank"), (61.0, "LSTM")];

/// Height of one bar's row (px); the bar fills most of it and holds its value label.
const ROW: u32 = 48;
/// Gap between the blocks of two test sets, in rows.
const SET_GAP: f64 = 0.6;
/// Fixed parts of the figure's height: title, reference labels, axis (px).
const FRAME: u32 = 260;

/// The number of trajectories a method was evaluated on: the sum of its confusion matrix (a
/// method may see only part of a set, as the physics-twin bank sees 50 of the twin test set's
/// runs), or the set's size when the matrix is empty.
pub(crate) fn method_n(m: &MethodMetrics, set_n: usize) -> usize {
    let total: usize = m.confusion.iter().flatten().sum();
    if total == 0 { set_n } else { total }
}

/// One bar.
struct Bar {
    method: String,
    colour: RGBColor,
    /// Accuracy (%), if finite.
    accuracy: Option<f64>,
    /// Wilson interval (%), if finite and ordered.
    interval: Option<(f64, f64)>,
    /// Trajectories the method was evaluated on.
    n: usize,
    /// Centre of the bar on the chart's y axis.
    y: f64,
}

/// One test set's block of bars.
struct Block {
    name: String,
    n: usize,
    bars: Vec<Bar>,
}

/// The bars of every set with at least one method, top to bottom; the y axis runs from 0
/// (bottom) to the returned height.
fn blocks(metrics: &Metrics) -> (Vec<Block>, f64) {
    let sets: Vec<_> = metrics
        .test_sets
        .iter()
        .filter(|(_, t)| !t.methods.is_empty())
        .collect();
    let order = method_order(sets.iter().flat_map(|(_, t)| t.methods.keys()));
    let rows: usize = sets.iter().map(|(_, t)| t.methods.len()).sum();
    let top = rows as f64 + SET_GAP * sets.len().saturating_sub(1) as f64;
    let mut y = top;
    let mut out = Vec::new();
    for (set, t) in sets {
        let mut bars = Vec::new();
        for (mi, method) in order.iter().enumerate() {
            let Some(m) = t.methods.get(method) else {
                continue;
            };
            let acc = 100.0 * m.accuracy;
            let [lo, hi] = m.accuracy_ci95.map(|v| 100.0 * v);
            bars.push(Bar {
                method: method.clone(),
                colour: method_colour(method, mi),
                accuracy: acc.is_finite().then(|| acc.clamp(0.0, 100.0)),
                interval: (lo.is_finite() && hi.is_finite() && lo <= hi)
                    .then(|| (lo.clamp(0.0, 100.0), hi.clamp(0.0, 100.0))),
                n: method_n(m, t.n),
                y: y - 0.5,
            });
            y -= 1.0;
        }
        y -= SET_GAP;
        out.push(Block {
            name: set_name(set),
            n: t.n,
            bars,
        });
    }
    (out, top)
}

/// The value label of a bar: its accuracy, with its own n where that differs from the set's.
fn value_label(bar: &Bar, set_n: usize) -> String {
    let acc = bar
        .accuracy
        .map_or("n/a".to_string(), |a| format!("{a:.1} %"));
    if bar.n == set_n {
        acc
    } else {
        format!("{acc}, n = {}", bar.n)
    }
}

/// Black or white, whichever reads better on `c`.
fn ink_on(c: RGBColor) -> RGBColor {
    let l = 0.299 * c.0 as f64 + 0.587 * c.1 as f64 + 0.114 * c.2 as f64;
    if l > 135.0 { BLACK } else { WHITE }
}

struct Accuracy {
    blocks: Vec<Block>,
    top: f64,
    legend: TopLegend,
}

/// Draws `accuracy.png`; `None` when no set has a method.
pub(crate) fn accuracy(dir: &Path, metrics: &Metrics) -> Result<Option<PathBuf>, PlotError> {
    let (blocks, top) = blocks(metrics);
    if blocks.is_empty() {
        return Ok(None);
    }
    let methods = method_order(blocks.iter().flat_map(|b| b.bars.iter().map(|r| &r.method)));
    let mut entries: Vec<(Mark, String)> = methods
        .iter()
        .enumerate()
        .map(|(i, m)| (Mark::Square(method_colour(m, i)), method_name(m)))
        .collect();
    entries.push((Mark::Line(BLACK, false), "95 % Wilson interval".into()));
    entries.push((Mark::Line(GREY, true), "paper, real runs".into()));
    let key = TopLegend::new(entries);
    let legend_h = key.height;
    let plot_h = (top * ROW as f64).ceil() as u32;
    let size = (COLUMN, FRAME + legend_h + plot_h);
    let figure = Accuracy {
        blocks,
        top,
        legend: key,
    };
    render(&dir.join("accuracy.png"), size, &figure).map(Some)
}

/// The reference lines' colour.
const GREY: RGBColor = RGBColor(90, 90, 90);

impl Figure for Accuracy {
    fn draw<DB: Backend>(&self, root: &Area<DB>) -> Drawn {
        let plot_area = title_and_legend(root, "Accuracy per test set", &self.legend)?;
        let name_w = self
            .blocks
            .iter()
            .map(|b| text_width(&b.name, DESC).max(text_width(&format!("n = {}", b.n), LABEL)))
            .max()
            .unwrap_or(100)
            + 30;
        let mut chart = ChartBuilder::on(&plot_area)
            .margin_top(LABEL + 16)
            .margin_right(40)
            .margin_left(10)
            .x_label_area_size(DESC + LABEL + 40)
            .y_label_area_size(name_w)
            .build_cartesian_2d(0f64..100f64, 0f64..self.top)
            .map_err(s)?;
        chart
            .configure_mesh()
            .disable_y_mesh()
            .disable_y_axis()
            .x_desc("accuracy (%)")
            .x_labels(6)
            .x_label_formatter(&|v| format!("{v:.0}"))
            .label_style(font(LABEL))
            .axis_desc_style(font(DESC))
            .light_line_style(WHITE)
            .bold_line_style(RGBColor(225, 225, 225))
            .draw()
            .map_err(s)?;
        let half = 0.42;
        for block in &self.blocks {
            for bar in &block.bars {
                let (y0, y1) = (bar.y - half, bar.y + half);
                if let Some(a) = bar.accuracy {
                    chart
                        .draw_series([Rectangle::new([(0.0, y0), (a, y1)], bar.colour.filled())])
                        .map_err(s)?;
                }
                if let Some((lo, hi)) = bar.interval {
                    let cap = half * 0.55;
                    let st = BLACK.stroke_width(STROKE);
                    chart
                        .draw_series([
                            PathElement::new(vec![(lo, bar.y), (hi, bar.y)], st),
                            PathElement::new(vec![(lo, bar.y - cap), (lo, bar.y + cap)], st),
                            PathElement::new(vec![(hi, bar.y - cap), (hi, bar.y + cap)], st),
                        ])
                        .map_err(s)?;
                }
                // The value label sits inside the bar from its left end, clear of the
                // interval; where the bar is too short, right of the interval instead.
                let label = value_label(bar, block.n);
                let (x0, py) = chart.backend_coord(&(0.0, bar.y));
                let room_end = bar
                    .interval
                    .map(|(lo, _)| lo)
                    .or(bar.accuracy)
                    .unwrap_or(0.0);
                let (room, _) = chart.backend_coord(&(room_end, bar.y));
                let width = text_width(&label, LABEL) as i32;
                if x0 + 10 + width + 10 <= room {
                    let anchor = Pos::new(HPos::Left, VPos::Center);
                    let ink = ink_on(bar.colour);
                    ink_text(root, &label, (x0 + 10, py), LABEL, anchor, ink)?;
                } else {
                    let end = bar
                        .interval
                        .map(|(_, hi)| hi)
                        .or(bar.accuracy)
                        .unwrap_or(0.0);
                    let (px, _) = chart.backend_coord(&(end, bar.y));
                    text(root, &label, (px + 10, py), LABEL, HPos::Left, VPos::Center)?;
                }
            }
            if let (Some(first), Some(last)) = (block.bars.first(), block.bars.last()) {
                let (px, py) = chart.backend_coord(&(0.0, (first.y + last.y) / 2.0));
                text(
                    root,
                    &block.name,
                    (px - 14, py - 4),
                    DESC,
                    HPos::Right,
                    VPos::Bottom,
                )?;
                let n = format!("n = {}", block.n);
                text(root, &n, (px - 14, py + 4), LABEL, HPos::Right, VPos::Top)?;
            }
        }
        // The paper's numbers, labelled above the plot.
        for (v, label) in PAPER {
            chart
                .draw_series([DashedPathElement::new(
                    vec![(v, 0.0), (v, self.top)],
                    12,
                    8,
                    GREY.stroke_width(STROKE),
                )])
                .map_err(s)?;
            let (px, py) = chart.backend_coord(&(v, self.top));
            let label = format!("{label} {v:.0} %");
            text(root, &label, (px, py - 8), LABEL, HPos::Right, VPos::Bottom)?;
        }
        Ok(())
    }
}
