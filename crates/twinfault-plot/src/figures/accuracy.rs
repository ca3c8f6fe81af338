//! `accuracy.png`: accuracy per test set and method, with Wilson 95 % intervals and the
//! paper's published accuracies as reference lines.

use std::path::{Path, PathBuf};

use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use twinfault_experiments::results::Metrics;

use crate::error::PlotError;
use crate::render::{DESC, LABEL, Mark, TITLE, font, legend, method_colour, render, s, text};

/// Size of the accuracy figure.
pub(crate) const SIZE: (u32, u32) = (1200, 650);

/// The paper's accuracies on the real runs: the filter bank and the LSTM classifier.
const PAPER: [(f64, &str); 2] = [(94.0, "paper: bank 94 %"), (61.0, "paper: LSTM 61 %")];

/// Methods in a fixed order: the known ones first, then any others alphabetically.
pub(crate) fn method_order<'a>(names: impl IntoIterator<Item = &'a String>) -> Vec<String> {
    use twinfault_experiments::results::method::*;
    let known = [
        MEKF_SURROGATE,
        MEKF_SURROGATE_KNOWN_ONSET,
        MEKF_SURROGATE_AUGMENTED,
        MEKF_PHYSICS,
        LSTM_CLASSIFIER,
    ];
    let mut all: Vec<String> = names.into_iter().cloned().collect();
    all.sort();
    all.dedup();
    let rank = |m: &String| known.iter().position(|k| k == m).unwrap_or(known.len());
    all.sort_by_key(|m| rank(m));
    all
}

/// Draws `accuracy.png`; `None` when no set has a method.
pub(crate) fn accuracy(dir: &Path, metrics: &Metrics) -> Result<Option<PathBuf>, PlotError> {
    let sets: Vec<(&String, _)> = metrics
        .test_sets
        .iter()
        .filter(|(_, t)| !t.methods.is_empty())
        .collect();
    if sets.is_empty() {
        return Ok(None);
    }
    let methods = method_order(sets.iter().flat_map(|(_, t)| t.methods.keys()));
    let path = dir.join("accuracy.png");
    let title = format!(
        "Accuracy per test set ({}), 95 % Wilson intervals",
        metrics.experiment
    );
    render(&path, SIZE, |root| {
        let area = root.titled(&title, font(TITLE)).map_err(s)?;
        let (w, _) = area.dim_in_pixel();
        let (plot_area, legend_area) = area.split_horizontally(w - 280);
        let groups = sets.len() as f64;
        let mut chart = ChartBuilder::on(&plot_area)
            .margin(10)
            .margin_right(20)
            .x_label_area_size(60)
            .y_label_area_size(80)
            .build_cartesian_2d(0f64..groups, 0f64..112f64)
            .map_err(s)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .disable_x_axis()
            .y_desc("accuracy (%)")
            .y_labels(12)
            .y_label_formatter(&|v| format!("{v:.0}"))
            .label_style(font(LABEL))
            .axis_desc_style(font(DESC))
            .light_line_style(WHITE)
            .draw()
            .map_err(s)?;
        // The paper's numbers behind the bars, labelled beside the plot.
        for (v, label) in PAPER {
            let st = RGBColor(90, 90, 90).stroke_width(2);
            chart
                .draw_series([DashedPathElement::new(
                    vec![(0.0, v), (groups, v)],
                    10,
                    6,
                    st,
                )])
                .map_err(s)?;
            let (px, py) = chart.backend_coord(&(groups, v));
            text(root, label, (px + 8, py), LABEL, HPos::Left, VPos::Center)?;
        }
        let bw = 0.8 / methods.len() as f64;
        for (mi, method) in methods.iter().enumerate() {
            let c = method_colour(method, mi);
            for (g, (_, set)) in sets.iter().enumerate() {
                let Some(m) = set.methods.get(method) else {
                    continue;
                };
                let x0 = g as f64 + 0.1 + mi as f64 * bw;
                let (x1, xc) = (x0 + bw * 0.9, x0 + bw * 0.45);
                let acc = 100.0 * m.accuracy;
                if acc.is_finite() {
                    let acc = acc.clamp(0.0, 100.0);
                    chart
                        .draw_series([Rectangle::new([(x0, 0.0), (x1, acc)], c.filled())])
                        .map_err(s)?;
                }
                let [lo, hi] = m.accuracy_ci95.map(|v| 100.0 * v);
                let mut top = if acc.is_finite() { acc } else { 0.0 };
                if lo.is_finite() && hi.is_finite() && lo <= hi {
                    let (lo, hi) = (lo.clamp(0.0, 100.0), hi.clamp(0.0, 100.0));
                    let cap = bw * 0.2;
                    let st = BLACK.stroke_width(2);
                    chart
                        .draw_series([
                            PathElement::new(vec![(xc, lo), (xc, hi)], st),
                            PathElement::new(vec![(xc - cap, lo), (xc + cap, lo)], st),
                            PathElement::new(vec![(xc - cap, hi), (xc + cap, hi)], st),
                        ])
                        .map_err(s)?;
                    top = top.max(hi);
                }
                let label = if acc.is_finite() {
                    format!("{acc:.1} %")
                } else {
                    "n/a".into()
                };
                chart
                    .draw_series([Text::new(
                        label,
                        (xc, top + 1.0),
                        font(LABEL)
                            .color(&BLACK)
                            .pos(Pos::new(HPos::Center, VPos::Bottom)),
                    )])
                    .map_err(s)?;
            }
        }
        for (g, (name, set)) in sets.iter().enumerate() {
            let (px, py) = chart.backend_coord(&(g as f64 + 0.5, 0.0));
            text(root, name, (px, py + 10), DESC, HPos::Center, VPos::Top)?;
            text(
                root,
                &format!("n = {}", set.n),
                (px, py + 34),
                LABEL,
                HPos::Center,
                VPos::Top,
            )?;
        }
        let mut entries: Vec<(Mark, String)> = methods
            .iter()
            .enumerate()
            .map(|(i, m)| (Mark::Square(method_colour(m, i)), m.clone()))
            .collect();
        entries.push((Mark::Line(BLACK, false), "95 % Wilson interval".into()));
        entries.push((
            Mark::Line(RGBColor(90, 90, 90), true),
            "paper (real runs)".into(),
        ));
        let (lx, ly) = legend_area.get_base_pixel();
        legend(root, (lx + 10, ly + 300), &entries)
    })
    .map(Some)
}
