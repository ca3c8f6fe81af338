//! `sag.png`: where the healthy real runs' moves end, position minus command, against the
//! gravity torque on the joint, measured and replayed in the twin, one panel per motor.

use std::path::{Path, PathBuf};

use plotters::prelude::*;
use twinfault_results::stats::quantile;
use twinfault_results::{SagPoint, SagRow};

use crate::draw::{
    CAPTION, COLUMN, DESC, LABEL, Mark, TopLegend, colour, font, marker, padded, plottable,
    title_and_legend,
};
use crate::error::PlotError;
use crate::render::{Area, Backend, Drawn, Figure, render, s};

/// Height of one panel (px).
const PANEL_HEIGHT: u32 = 620;

struct Panel {
    motor: usize,
    caption: String,
    real: Vec<(f64, f64)>,
    twin: Vec<(f64, f64)>,
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
}

struct Sag {
    panels: Vec<Panel>,
    legend: TopLegend,
}

/// Draws `sag.png`; `None` without any finite point.
pub(crate) fn sag(
    dir: &Path,
    rows: &[SagRow],
    points: &[SagPoint],
) -> Result<Option<PathBuf>, PlotError> {
    let mut panels = Vec::new();
    for row in rows {
        let mine: Vec<&SagPoint> = points
            .iter()
            .filter(|p| p.motor == row.motor && plottable(p.gravity_torque_nm))
            .collect();
        let real: Vec<(f64, f64)> = mine
            .iter()
            .filter(|p| plottable(p.real_error_deg))
            .map(|p| (p.gravity_torque_nm, p.real_error_deg))
            .collect();
        let twin: Vec<(f64, f64)> = mine
            .iter()
            .filter(|p| plottable(p.twin_error_deg))
            .map(|p| (p.gravity_torque_nm, p.twin_error_deg))
            .collect();
        if real.is_empty() && twin.is_empty() {
            continue;
        }
        // The y range covers the twin and the central 96 % of the measured errors, so that a
        // glitching run does not flatten the rest.
        let ys: Vec<f64> = real.iter().map(|p| p.1).collect();
        let lo = quantile(&ys, 0.02).unwrap_or(0.0);
        let hi = quantile(&ys, 0.98).unwrap_or(0.0);
        let (lo, hi) = twin.iter().fold((lo.min(0.0), hi.max(0.0)), |(a, b), p| {
            (a.min(p.1), b.max(p.1))
        });
        let y = padded(Some((lo, hi)));
        let clipped = real.iter().filter(|p| !y.contains(&p.1)).count();
        let xs = real.iter().chain(&twin).map(|p| p.0);
        let x = padded(crate::draw::finite_bounds(xs));
        let mut caption = format!(
            "motor {}: {:.1} °/N·m real, {:.1} twin",
            row.motor, row.real_deg_per_nm, row.twin_deg_per_nm
        );
        if clipped > 0 {
            caption.push_str(&format!(" ({clipped} off scale)"));
        }
        panels.push(Panel {
            motor: row.motor,
            caption,
            real,
            twin,
            x,
            y,
        });
    }
    if panels.is_empty() {
        return Ok(None);
    }
    let legend = TopLegend::new(vec![
        (Mark::Marker(BLACK, 0), "real".into()),
        (Mark::Marker(colour(0), 3), "twin replay".into()),
    ]);
    let height = 120 + legend.height + PANEL_HEIGHT * panels.len() as u32;
    let figure = Sag { panels, legend };
    render(&dir.join("sag.png"), (COLUMN, height), &figure).map(Some)
}

impl Figure for Sag {
    fn draw<DB: Backend>(&self, root: &Area<DB>) -> Drawn {
        let area = title_and_legend(root, "Ends of moves against gravity", &self.legend)?;
        let areas = area.split_evenly((self.panels.len(), 1));
        for (panel, area) in self.panels.iter().zip(&areas) {
            draw_panel(root, area, panel)?;
        }
        Ok(())
    }
}

/// Draws one motor's panel in `area`; markers go on `root`, in backend pixels.
fn draw_panel<DB: Backend>(root: &Area<DB>, area: &Area<DB>, p: &Panel) -> Drawn {
    let mut chart = ChartBuilder::on(area)
        .margin(10)
        .margin_right(40)
        .caption(&p.caption, font(CAPTION))
        .x_label_area_size(DESC + LABEL + 30)
        .y_label_area_size(DESC + LABEL * 2 + 30)
        .build_cartesian_2d(p.x.clone(), p.y.clone())
        .map_err(s)?;
    chart
        .configure_mesh()
        .x_desc("gravity torque (N·m)")
        .y_desc(format!("joint {} end error (°)", p.motor))
        .x_labels(5)
        .y_labels(5)
        .label_style(font(LABEL))
        .axis_desc_style(font(DESC))
        .light_line_style(WHITE)
        .bold_line_style(RGBColor(225, 225, 225))
        .draw()
        .map_err(s)?;
    for (points, shape, c) in [(&p.real, 0, BLACK), (&p.twin, 3, colour(0))] {
        for &(x, y) in points {
            if p.x.contains(&x) && p.y.contains(&y) {
                marker(root, chart.backend_coord(&(x, y)), shape, c)?;
            }
        }
    }
    Ok(())
}
