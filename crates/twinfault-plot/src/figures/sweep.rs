//! `sweep.png`: accuracy against the sensor noise of x, y, z, per method and test set, with
//! Wilson 95 % intervals from the saved counts.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use plotters::element::DashedPathElement;
use plotters::prelude::*;
use twinfault_results::{SweepPoint, wilson_interval};

use crate::draw::{
    COLUMN, DESC, LABEL, Mark, STROKE, TopLegend, finite_bounds, finite_runs, font, marker, padded,
    title_and_legend,
};
use crate::error::PlotError;
use crate::names::{method_colour, method_name, method_order, set_name};
use crate::render::{Area, Backend, Drawn, Figure, render, s};

/// Height of the plot itself (px), under the title and legend.
const PLOT_HEIGHT: u32 = 700;

/// One point of a curve: noise σ (mm), accuracy (%) and its Wilson interval (%).
type Point = (f64, f64, Option<(f64, f64)>);

/// One curve: a method on a test set.
struct Curve {
    colour: RGBColor,
    /// Marker shape and dashing follow the test set.
    set_index: usize,
    /// (noise σ in mm, accuracy in %, interval in %), sorted by σ, finite only.
    points: Vec<Point>,
}

struct Sweep {
    curves: Vec<Curve>,
    x: std::ops::Range<f64>,
    /// Horizontal offset between curves (mm), so their intervals stay apart.
    dodge: f64,
    legend: TopLegend,
}

/// Draws `sweep.png`; `None` without any finite point.
pub(crate) fn sweep(dir: &Path, points: &[SweepPoint]) -> Result<Option<PathBuf>, PlotError> {
    let mut series: BTreeMap<(&str, &str), Vec<Point>> = BTreeMap::new();
    for p in points {
        let interval = (p.n > 0 && p.correct <= p.n).then(|| {
            let (lo, hi) = wilson_interval(p.correct, p.n);
            (100.0 * lo, 100.0 * hi)
        });
        series
            .entry((p.method.as_str(), p.set.as_str()))
            .or_default()
            .push((p.xyz_std * 1e3, p.accuracy * 100.0, interval));
    }
    for pts in series.values_mut() {
        pts.retain(|(x, y, _)| x.is_finite() && x.abs() < 1e12 && y.is_finite());
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    series.retain(|_, p| !p.is_empty());
    let Some((lo, hi)) = finite_bounds(series.values().flatten().map(|p| p.0)) else {
        return Ok(None);
    };
    let x = padded(Some((lo, hi)));
    let x = x.start.max(if lo >= 0.0 {
        -0.04 * (hi - lo)
    } else {
        x.start
    })..x.end;
    let methods = method_order(
        series
            .keys()
            .map(|k| k.0.to_string())
            .collect::<Vec<_>>()
            .iter(),
    );
    let mut sets: Vec<&str> = series.keys().map(|k| k.1).collect();
    sets.sort();
    sets.dedup();
    let mut order: Vec<_> = series.into_iter().collect();
    order.sort_by_key(|((m, set), _)| (methods.iter().position(|x| x == m), *set));
    let mut entries = Vec::new();
    let mut curves = Vec::new();
    for ((method, set), points) in order {
        let mi = methods.iter().position(|m| m == method).unwrap_or(0);
        let si = sets.iter().position(|v| *v == set).unwrap_or(0);
        let colour = method_colour(method, mi);
        entries.push((
            Mark::Line(colour, si % 2 == 1),
            format!("{}, {}", method_name(method), set_name(set)),
        ));
        curves.push(Curve {
            colour,
            set_index: si,
            points,
        });
    }
    let key = TopLegend::new(entries);
    let legend_h = key.height;
    let size = (COLUMN, 120 + legend_h + PLOT_HEIGHT);
    let dodge = 0.012 * (x.end - x.start);
    let figure = Sweep {
        curves,
        x,
        dodge,
        legend: key,
    };
    render(&dir.join("sweep.png"), size, &figure).map(Some)
}

impl Figure for Sweep {
    fn draw<DB: Backend>(&self, root: &Area<DB>) -> Drawn {
        let plot_area =
            title_and_legend(root, "Accuracy vs xyz noise, 95 % intervals", &self.legend)?;
        let mut chart = ChartBuilder::on(&plot_area)
            .margin(10)
            .margin_right(40)
            .x_label_area_size(DESC + LABEL + 40)
            .y_label_area_size(DESC + LABEL * 2 + 30)
            .build_cartesian_2d(self.x.clone(), 0f64..100f64)
            .map_err(s)?;
        chart
            .configure_mesh()
            .x_desc("xyz noise standard deviation (mm)")
            .y_desc("accuracy (%)")
            .x_labels(6)
            .y_labels(6)
            .y_label_formatter(&|v| format!("{v:.0}"))
            .label_style(font(LABEL))
            .axis_desc_style(font(DESC))
            .light_line_style(WHITE)
            .bold_line_style(RGBColor(225, 225, 225))
            .draw()
            .map_err(s)?;
        let count = self.curves.len() as f64;
        for (i, c) in self.curves.iter().enumerate() {
            let dx = (i as f64 - (count - 1.0) / 2.0) * self.dodge;
            let st = c.colour.stroke_width(STROKE);
            let line: Vec<(f64, f64)> = c.points.iter().map(|p| (p.0 + dx, p.1)).collect();
            for run in finite_runs(&line) {
                if c.set_index % 2 == 1 {
                    chart
                        .draw_series([DashedPathElement::new(run, 14, 8, st)])
                        .map_err(s)?;
                } else {
                    chart.draw_series([PathElement::new(run, st)]).map_err(s)?;
                }
            }
            for &(x, y, interval) in &c.points {
                let x = x + dx;
                if let Some((lo, hi)) = interval {
                    chart
                        .draw_series([PathElement::new(
                            vec![(x, lo.clamp(0.0, 100.0)), (x, hi.clamp(0.0, 100.0))],
                            c.colour.stroke_width(STROKE),
                        )])
                        .map_err(s)?;
                }
                let at = chart.backend_coord(&(x, y.clamp(0.0, 100.0)));
                marker(root, at, 0, c.colour)?;
            }
        }
        Ok(())
    }
}
