//! `residuals.png`: the distribution of each observer's residual RMSE, grouped by the true
//! label, one panel per test set (from the `mekf_surrogate` rows of `predictions.csv`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, VPos};
use twinfault_results::stats;
use twinfault_results::{Metrics, Prediction, method};

use crate::draw::{
    CAPTION, COLUMN, DESC, LABEL, Mark, STROKE, TopLegend, colour, decades, font, log_tick,
    log_ticks, text, title_and_legend,
};
use crate::error::PlotError;
use crate::names::{method_name, set_name, short_label};
use crate::render::{Area, Backend, Drawn, Figure, render, s};

/// Width of the residual figure.
pub(crate) const WIDTH: u32 = COLUMN;
/// Height of one test set's panel.
pub(crate) const PANEL_HEIGHT: u32 = 600;
/// Title strip above the panels.
pub(crate) const TITLE_HEIGHT: u32 = 80;

/// Residuals of one test set: per true label (in label order), per observer, values in mm.
struct SetResiduals {
    set: String,
    trajectories: usize,
    labels: Vec<String>,
    observers: Vec<String>,
    values: Vec<Vec<Vec<f64>>>,
}

/// Groups the bank's predictions per set, true label and observer; drops sets without any
/// positive finite residual.
fn collect(predictions: &[Prediction], metrics: Option<&Metrics>) -> Vec<SetResiduals> {
    let mut by_set: BTreeMap<&str, Vec<&Prediction>> = BTreeMap::new();
    for p in predictions
        .iter()
        .filter(|p| p.method == method::MEKF_SURROGATE)
    {
        by_set.entry(p.set.as_str()).or_default().push(p);
    }
    let mut out = Vec::new();
    for (set, rows) in by_set {
        let known = metrics
            .and_then(|m| m.test_sets.get(set))
            .map(|t| t.labels.clone());
        let mut labels = known.clone().unwrap_or_default();
        for r in &rows {
            if !labels.contains(&r.true_label) {
                labels.push(r.true_label.clone());
            }
        }
        let n_obs = rows.iter().map(|r| r.rmse.len()).max().unwrap_or(0);
        // Observers are in label order (one per mode of the bank).
        let observers: Vec<String> = (0..n_obs)
            .map(|i| {
                known
                    .as_ref()
                    .and_then(|l| l.get(i))
                    .map_or(format!("observer {}", i + 1), |l| short_label(l))
            })
            .collect();
        let mut values = vec![vec![Vec::new(); n_obs]; labels.len()];
        for r in &rows {
            let Some(g) = labels.iter().position(|l| *l == r.true_label) else {
                continue;
            };
            for (o, v) in r.rmse.iter().enumerate() {
                let mm = v * 1e3;
                if mm.is_finite() && mm > 0.0 {
                    values[g][o].push(mm);
                }
            }
        }
        // Only labels that occur in this set.
        let keep: Vec<usize> = (0..labels.len())
            .filter(|&g| rows.iter().any(|r| r.true_label == labels[g]))
            .collect();
        let labels: Vec<String> = keep.iter().map(|&g| labels[g].clone()).collect();
        let values: Vec<Vec<Vec<f64>>> = keep
            .iter()
            .map(|&g| std::mem::take(&mut values[g]))
            .collect();
        if values.iter().flatten().any(|v| !v.is_empty()) {
            out.push(SetResiduals {
                set: set.to_string(),
                trajectories: rows.len(),
                labels,
                observers,
                values,
            });
        }
    }
    out
}

/// Draws `residuals.png`; `None` without any bank residuals.
pub(crate) fn residuals(
    dir: &Path,
    predictions: &[Prediction],
    metrics: Option<&Metrics>,
) -> Result<Option<PathBuf>, PlotError> {
    let sets = collect(predictions, metrics);
    if sets.is_empty() {
        return Ok(None);
    }
    let mut entries: Vec<(Mark, String)> =
        vec![(Mark::Line(BLACK, false), "median, box: quartiles".into())];
    let observers = sets.iter().map(|r| &r.observers).max_by_key(|o| o.len());
    for (o, name) in observers.into_iter().flatten().enumerate() {
        entries.push((Mark::Square(colour(o)), format!("observer {name}")));
    }
    let key = TopLegend::new(entries);
    let legend_h = key.height;
    let size = (
        WIDTH,
        TITLE_HEIGHT + legend_h + 20 + PANEL_HEIGHT * sets.len() as u32,
    );
    let figure = Residuals { sets, legend: key };
    render(&dir.join("residuals.png"), size, &figure).map(Some)
}

struct Residuals {
    sets: Vec<SetResiduals>,
    legend: TopLegend,
}

impl Figure for Residuals {
    fn draw<DB: Backend>(&self, root: &Area<DB>) -> Drawn {
        let title = format!(
            "Residual RMSE per observer, {}",
            method_name(method::MEKF_SURROGATE)
        );
        let rest = title_and_legend(root, &title, &self.legend)?;
        let panels = rest.split_evenly((self.sets.len(), 1));
        for (set, panel) in self.sets.iter().zip(&panels) {
            draw_set(root, panel, set)?;
        }
        Ok(())
    }
}

fn draw_set<DB: Backend>(root: &Area<DB>, area: &Area<DB>, r: &SetResiduals) -> Drawn {
    let Some(y) = decades(r.values.iter().flatten().flatten().copied()) else {
        return Ok(());
    };
    let groups = r.labels.len();
    let mut chart = ChartBuilder::on(area)
        .caption(
            format!("{} ({} trajectories)", set_name(&r.set), r.trajectories),
            font(CAPTION),
        )
        .margin(10)
        .margin_right(30)
        .x_label_area_size(DESC * 2 + 40)
        .y_label_area_size(DESC + LABEL * 2 + 20)
        .build_cartesian_2d(
            0f64..groups as f64,
            y.clone().log_scale().with_key_points(log_ticks(&y)),
        )
        .map_err(s)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .disable_x_axis()
        .y_desc("RMSE (mm, log)")
        .y_label_formatter(&log_tick)
        .label_style(font(LABEL))
        .axis_desc_style(font(DESC))
        .light_line_style(WHITE)
        .draw()
        .map_err(s)?;
    let n_obs = r.observers.len().max(1);
    let bw = 0.84 / n_obs as f64;
    for (g, group) in r.values.iter().enumerate() {
        if g > 0 {
            let sep = RGBColor(200, 200, 200);
            chart
                .draw_series([PathElement::new(
                    vec![(g as f64, y.start), (g as f64, y.end)],
                    sep,
                )])
                .map_err(s)?;
        }
        for (o, vals) in group.iter().enumerate() {
            if vals.is_empty() {
                continue;
            }
            let c = colour(o);
            let x0 = g as f64 + 0.08 + o as f64 * bw;
            let (x1, xc) = (x0 + bw * 0.85, x0 + bw * 0.425);
            let q = |q| stats::quantile(vals, q).unwrap_or(f64::NAN);
            let (q1, med, q3) = (q(0.25), q(0.5), q(0.75));
            let (lo, hi) = (q(0.0), q(1.0));
            chart
                .draw_series([
                    PathElement::new(vec![(xc, lo), (xc, hi)], c.stroke_width(2)),
                    PathElement::new(vec![(x0, med), (x1, med)], BLACK.stroke_width(STROKE)),
                ])
                .map_err(s)?;
            chart
                .draw_series([
                    Rectangle::new([(x0, q1), (x1, q3)], c.mix(0.35).filled()),
                    Rectangle::new([(x0, q1), (x1, q3)], c.stroke_width(2)),
                ])
                .map_err(s)?;
            // Every trajectory as a point, spread deterministically across the box.
            chart
                .draw_series(vals.iter().enumerate().map(|(k, &val)| {
                    let jitter = ((k as f64 * 0.618_034).fract() - 0.5) * bw * 0.6;
                    Circle::new((xc + jitter, val), 4, c.filled())
                }))
                .map_err(s)?;
        }
        let (px, py) = chart.backend_coord(&(g as f64 + 0.5, y.start));
        text(
            root,
            &short_label(&r.labels[g]),
            (px, py + 10),
            LABEL,
            HPos::Center,
            VPos::Top,
        )?;
    }
    let (left, bottom) = chart.backend_coord(&(0.0, y.start));
    let (right, _) = chart.backend_coord(&(groups as f64, y.start));
    text(
        root,
        "true label",
        ((left + right) / 2, bottom + DESC as i32 + 24),
        DESC,
        HPos::Center,
        VPos::Top,
    )
}
