//! [`plot_dataset`]: one figure per label of a dataset.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use plotters::prelude::*;
use twinfault_data::{Dataset, Source, Trajectory};

use crate::draw::{COLUMN, STROKE, colour};
use crate::error::PlotError;
use crate::names::file_part;
use crate::render::render;
use crate::timeseries::{Line, Panel, TwoColumns, time_range};

/// Width of a dataset figure.
pub(crate) const WIDTH: u32 = COLUMN;

/// Height of a dataset figure for `joints` actuated joints.
pub(crate) fn height(joints: usize) -> u32 {
    90 + 300 * joints.max(3) as u32
}

/// Draws one figure per label present in the dataset at `dir` into `out`:
/// `label_<id>_<name>.png` shows the first trajectory of that label — each actuated joint's
/// command (dashed) against its reported position (degrees) on the left, x, y, z (mm) on the
/// right, and the fault onset as a red dashed line. Each is written as `.png`, `.svg` and
/// `.pdf` (see [`plot_results`](crate::plot_results)). Returns the PNG paths, by label id.
///
/// A dataset without trajectories is an error; a trajectory without finite values is skipped.
pub fn plot_dataset(dir: &Path, out: &Path) -> Result<Vec<PathBuf>, PlotError> {
    let ds = Dataset::read(dir)?;
    if ds.trajectories.is_empty() {
        return Err(PlotError::Empty {
            path: dir.to_path_buf(),
            problem: "the dataset has no trajectories to draw".into(),
        });
    }
    let mut first: BTreeMap<u8, &Trajectory> = BTreeMap::new();
    for tr in &ds.trajectories {
        first.entry(tr.label).or_insert(tr);
    }
    let mut written = Vec::new();
    for (label, tr) in first {
        let name = ds.label_name(label);
        let path = out.join(format!("label_{label}_{}.png", file_part(&name)));
        written.extend(label_figure(&ds, tr, &name, &path)?);
    }
    Ok(written)
}

fn label_figure(
    ds: &Dataset,
    tr: &Trajectory,
    name: &str,
    path: &Path,
) -> Result<Option<PathBuf>, PlotError> {
    let n = tr.n_joints;
    let steps = tr.steps();
    let t = &tr.t;
    // Tolerate short arrays (never index past the end): a column is cut where the data ends.
    let column = |v: &[f64], j: usize| -> Vec<f64> {
        (0..steps)
            .map_while(|k| v.get(k * n + j).map(|r| r.to_degrees()))
            .collect()
    };
    let onset: Vec<(f64, String)> = tr
        .fault_onset_s
        .filter(|o| o.is_finite())
        .map(|o| (o, "fault onset".to_string()))
        .into_iter()
        .collect();
    let diagnosed = ds.manifest.robot.diagnosed;
    let joints: Vec<Panel> = (0..n)
        .map(|j| {
            let lines = vec![
                Line::new(
                    Some("command".into()),
                    RGBColor(120, 120, 120),
                    STROKE,
                    t,
                    column(&tr.cmd, j),
                )
                .dashed(),
                Line::new(
                    Some("reported position".into()),
                    colour(0),
                    STROKE,
                    t,
                    column(&tr.pos, j),
                ),
            ];
            let joint = ds
                .manifest
                .robot
                .joints
                .get(j)
                .cloned()
                .unwrap_or_else(|| format!("joint {}", j + 1));
            let mut p = Panel::new(format!("{joint} (°)"), lines);
            p.caption = Some(if j < diagnosed {
                format!("{joint}: motor {}", j + 1)
            } else {
                format!("{joint}: not diagnosed")
            });
            p.markers = onset.clone();
            p.legend = j == 0;
            p
        })
        .collect();
    let xyz: Vec<Panel> = ["x", "y", "z"]
        .iter()
        .enumerate()
        .map(|(axis, a)| {
            let line = Line::new(None, BLACK, STROKE, t, tr.xyz.iter().map(|p| p[axis] * 1e3));
            let mut p = Panel::new(format!("{a} (mm)"), vec![line]);
            p.caption = Some(format!("end effector {a}"));
            p.markers = onset.clone();
            p.legend = axis == 0 && !onset.is_empty();
            p
        })
        .collect();
    let Some(x) = time_range(joints.iter().chain(&xyz)) else {
        return Ok(None);
    };
    let source = match ds.manifest.source {
        Source::Twin => "twin",
        Source::Real => "real",
    };
    let fault = match (tr.fault_motor, tr.fault_onset_s) {
        (Some(m), Some(o)) if o.is_finite() => format!(", motor {m} from {o:.2} s"),
        (Some(m), _) => format!(", motor {m}"),
        _ => String::new(),
    };
    let title = format!("Label {} ({name}), {source} #{}{fault}", tr.label, tr.id);
    let rows = n.max(3);
    let figure = TwoColumns {
        title,
        left: joints,
        right: xyz,
        rows,
        x,
    };
    render(path, (WIDTH, height(n)), &figure).map(Some)
}
