//! `confusion_<set>_<method>.png`: a heat map of the confusion matrix with the counts.

use std::path::{Path, PathBuf};

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use twinfault_results::MethodMetrics;

use crate::draw::{
    COLUMN, DESC, LABEL, TITLE, ink_text, text, text_width, titled_lines, vertical_text,
};
use crate::error::PlotError;
use crate::names::{file_part, method_name, set_name, short_label};
use crate::render::{Area, Backend, Drawn, Figure, render, s};

/// Size of a confusion-matrix figure.
pub(crate) const SIZE: (u32, u32) = (COLUMN, 1050);

/// Cell colour for a row share in 0..=1: white to dark blue.
fn shade(share: f64) -> RGBColor {
    let a = share.clamp(0.0, 1.0);
    let mix = |white: f64, full: f64| (white + (full - white) * a).round() as u8;
    RGBColor(mix(255.0, 8.0), mix(255.0, 48.0), mix(255.0, 107.0))
}

/// Draws the confusion matrix of `method` on `set`; `None` when the set has no labels.
pub(crate) fn confusion(
    dir: &Path,
    set: &str,
    n: usize,
    labels: &[String],
    method: &str,
    m: &MethodMetrics,
) -> Result<Option<PathBuf>, PlotError> {
    let k = labels.len();
    if k == 0 {
        return Ok(None);
    }
    let cell = |i: usize, j: usize| {
        m.confusion
            .get(i)
            .and_then(|r| r.get(j))
            .copied()
            .unwrap_or(0)
    };
    let total: usize = (0..k)
        .map(|i| (0..k).map(|j| cell(i, j)).sum::<usize>())
        .sum();
    // The method's own count: it may have seen only part of the set.
    let n = if total == 0 { n } else { total };
    let pct = if n == 0 {
        0.0
    } else {
        100.0 * m.correct as f64 / n as f64
    };
    let title = [
        method_name(method),
        format!("{}: {}/{n} = {pct:.1} %", set_name(set), m.correct),
    ];
    let path = dir.join(format!(
        "confusion_{}_{}.png",
        file_part(set),
        file_part(method)
    ));
    let names: Vec<String> = labels.iter().map(|l| short_label(l)).collect();
    let cells = (0..k)
        .map(|i| (0..k).map(|j| cell(i, j)).collect())
        .collect();
    let figure = Confusion {
        title,
        names,
        cells,
    };
    render(&path, SIZE, &figure).map(Some)
}

struct Confusion {
    /// Two title lines: the method, then the set and the accuracy.
    title: [String; 2],
    /// Label names, in matrix order.
    names: Vec<String>,
    /// Counts, rows true and columns predicted label.
    cells: Vec<Vec<usize>>,
}

impl Figure for Confusion {
    fn draw<DB: Backend>(&self, root: &Area<DB>) -> Drawn {
        let k = self.names.len();
        let area = titled_lines(root, &self.title)?;
        let (w, h) = area.dim_in_pixel();
        let name_w = self
            .names
            .iter()
            .map(|n| text_width(n, DESC))
            .max()
            .unwrap_or(100) as i32;
        // Column names wider than a cell turn upright so they do not run into each other
        // (the cells are at most the width less the row names, over k).
        let upright = (name_w + 16) * k as i32 > w as i32 - name_w - DESC as i32 - 80;
        let left = name_w + DESC as i32 + 50;
        let below = if upright {
            name_w + 30
        } else {
            DESC as i32 + 20
        } + DESC as i32
            + 30;
        let side = (w as i32 - left - 30).min(h as i32 - below - 20).max(50);
        let x0 = left + (w as i32 - left - 30 - side).max(0) / 2;
        let mut chart = ChartBuilder::on(&area.shrink((x0, 10), (side as u32, side as u32)))
            .build_cartesian_2d(0f64..k as f64, 0f64..k as f64)
            .map_err(s)?;
        let count_size = if k <= 6 { TITLE } else { LABEL };
        for (i, row) in self.cells.iter().enumerate() {
            let total: usize = row.iter().sum();
            for (j, &c) in row.iter().enumerate() {
                let share = if total == 0 {
                    0.0
                } else {
                    c as f64 / total as f64
                };
                // Row 0 (the first true label) at the top.
                let y = (k - 1 - i) as f64;
                let x = j as f64;
                chart
                    .draw_series([Rectangle::new(
                        [(x, y), (x + 1.0, y + 1.0)],
                        shade(share).filled(),
                    )])
                    .map_err(s)?;
                let colour = if share > 0.55 { WHITE } else { BLACK };
                let centre = chart.backend_coord(&(x + 0.5, y + 0.5));
                let anchor = Pos::new(HPos::Center, VPos::Center);
                ink_text(root, &c.to_string(), centre, count_size, anchor, colour)?;
            }
        }
        // Grid and frame.
        for g in 0..=k {
            let g = g as f64;
            let grey = RGBColor(180, 180, 180).stroke_width(2);
            chart
                .draw_series([
                    PathElement::new(vec![(g, 0.0), (g, k as f64)], grey),
                    PathElement::new(vec![(0.0, g), (k as f64, g)], grey),
                ])
                .map_err(s)?;
        }
        chart
            .draw_series([Rectangle::new(
                [(0.0, 0.0), (k as f64, k as f64)],
                BLACK.stroke_width(3),
            )])
            .map_err(s)?;
        // Label names: columns below, rows to the left.
        for (j, name) in self.names.iter().enumerate() {
            let (px, py) = chart.backend_coord(&(j as f64 + 0.5, 0.0));
            if upright {
                let wn = text_width(name, DESC) as i32;
                vertical_text(root, name, (px, py + 12 + wn / 2), DESC)?;
            } else {
                text(root, name, (px, py + 10), DESC, HPos::Center, VPos::Top)?;
            }
        }
        for (i, name) in self.names.iter().enumerate() {
            let (px, py) = chart.backend_coord(&(0.0, (k - 1 - i) as f64 + 0.5));
            text(root, name, (px - 12, py), DESC, HPos::Right, VPos::Center)?;
        }
        let (left_px, bottom) = chart.backend_coord(&(0.0, 0.0));
        let (right_px, top) = chart.backend_coord(&(k as f64, k as f64));
        let label_h = if upright {
            name_w + 30
        } else {
            DESC as i32 + 24
        };
        text(
            root,
            "predicted label (shade: share of the row)",
            ((left_px + right_px) / 2, bottom + label_h),
            DESC,
            HPos::Center,
            VPos::Top,
        )?;
        vertical_text(
            root,
            "true label",
            (left_px - name_w - 40, (top + bottom) / 2),
            DESC,
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nine_labels_with_three_digit_counts_fit() {
        let dir = tempfile::tempdir().unwrap();
        let labels: Vec<String> = twinfault_data::label_names(4).into_values().collect();
        let pairs: Vec<(usize, usize)> = (0..9 * 400)
            .map(|i| (i % 9, if i % 37 == 0 { (i + 1) % 9 } else { i % 9 }))
            .collect();
        let m = MethodMetrics::from_pairs(&pairs, 9, 1e-3);
        let path = confusion(
            dir.path(),
            "twin_test",
            pairs.len(),
            &labels,
            "mekf_surrogate",
            &m,
        )
        .unwrap()
        .unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[16..24], &[0, 0, 0x04, 0x1a, 0, 0, 0x04, 0x1a]); // 1050 × 1050
        if let Some(keep) = std::env::var_os("TWINFAULT_PLOT_KEEP") {
            std::fs::copy(
                &path,
                std::path::Path::new(&keep).join("confusion_nine.png"),
            )
            .unwrap();
        }
    }
}
