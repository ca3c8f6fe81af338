//! Time-series figures from `traces.json`: observer predictions (the paper's Figs. 3–4),
//! surrogate free runs and the twin's fidelity against the real robot.

use std::path::{Path, PathBuf};

use plotters::prelude::*;
use twinfault_results::Fidelity;
use twinfault_results::{DetectionTrace, FreeRunTrace, ObserverTrace};

use crate::draw::{COLUMN, STROKE, TopLegend, colour};
use crate::error::PlotError;
use crate::names::{file_part, method_name, set_name, short_label};
use crate::render::render;
use crate::timeseries::{Line, Panel, Stack, TwoColumns, time_range};

const AXES: [&str; 3] = ["x", "y", "z"];

/// Size of the three-panel x/y/z figures.
pub(crate) const XYZ_SIZE: (u32, u32) = (COLUMN, 1100);

/// Height of the detection figure without its legend (px).
pub(crate) const DETECTION_HEIGHT: u32 = 800;

/// Height of one observer's residual panel (px).
pub(crate) const OBSERVER_PANEL: u32 = 250;

fn mm(v: &[[f64; 3]], axis: usize, n: usize) -> impl Iterator<Item = f64> + '_ {
    v.iter().take(n).map(move |p| p[axis] * 1e3)
}

/// The file `<kind>_<set>_<trajectory>.png` of a one-run figure, the run's name and its true
/// and predicted labels (the two title lines after the figure's kind).
fn run_figure(
    dir: &Path,
    kind: &str,
    set: &str,
    trajectory: u32,
    (truth, predicted): (&str, &str),
) -> (PathBuf, String, String) {
    let path = dir.join(format!("{kind}_{}_{trajectory}.png", file_part(set)));
    let title = format!(
        "true {}, predicted {}",
        short_label(truth),
        short_label(predicted)
    );
    (path, format!("{} #{trajectory}", set_name(set)), title)
}

/// Distance (mm) between the observed and a predicted end-effector position, per step.
fn distance_mm(observed: &[[f64; 3]], predicted: &[[f64; 3]], n: usize) -> Vec<f64> {
    observed
        .iter()
        .zip(predicted)
        .take(n)
        .map(|(o, p)| (0..3).map(|i| (o[i] - p[i]).powi(2)).sum::<f64>().sqrt() * 1e3)
        .collect()
}

/// `observers_<set>_<trajectory>.png`: each observer's residual, the distance of its one-step
/// prediction from the observed position (mm), in a panel of its own on a shared scale (the
/// predictions themselves lie on top of each other at any readable size).
pub(crate) fn observers(dir: &Path, tr: &ObserverTrace) -> Result<Option<PathBuf>, PlotError> {
    let n = tr.t.len().min(tr.observed.len());
    let mut panels: Vec<Panel> = tr
        .observers
        .iter()
        .zip(&tr.predicted)
        .enumerate()
        .map(|(i, (name, pred))| {
            let d = distance_mm(&tr.observed, pred, n);
            let line = Line::new(None, colour(i), STROKE, &tr.t[..n], d);
            let rmse = tr
                .rmse
                .get(i)
                .filter(|v| v.is_finite())
                .map_or("n/a".to_string(), |v| format!("{:.2} mm", v * 1e3));
            let mut p = Panel::new("mm", vec![line]);
            p.caption = Some(format!("observer {}: RMSE {rmse}", short_label(name)));
            p
        })
        .collect();
    let Some(x) = time_range(&panels) else {
        return Ok(None);
    };
    let top = crate::draw::finite_bounds(
        panels
            .iter()
            .flat_map(|p| p.lines.iter().flat_map(|l| l.points.iter().map(|q| q.1))),
    )
    .map_or(1.0, |(_, hi)| hi.max(1e-6));
    for p in &mut panels {
        p.y_range = Some(0.0..top * 1.05);
    }
    let (path, run, labels) = run_figure(
        dir,
        "observers",
        &tr.set,
        tr.trajectory,
        (&tr.true_label, &tr.predicted_label),
    );
    let size = (COLUMN, 140 + OBSERVER_PANEL * panels.len() as u32);
    let title = vec![format!("Residuals, {run}"), labels];
    let figure = Stack {
        title,
        legend: None,
        panels,
        x,
    };
    render(&path, size, &figure).map(Some)
}

/// `detection_<set>_<trajectory>.png`: a bank's likelihood-ratio CUSUM of each fault observer
/// against the nominal one over time, its alarm level, the alarm and the true onset.
pub(crate) fn detection(dir: &Path, tr: &DetectionTrace) -> Result<Option<PathBuf>, PlotError> {
    let n = tr.t.len();
    let lines = tr
        .observers
        .iter()
        .zip(&tr.cusums)
        .enumerate()
        .map(|(i, (name, g))| {
            let m = n.min(g.len());
            // Colours as in the observer figures, where index 0 is the nominal observer.
            Line::new(
                Some(short_label(name)),
                colour(i + 1),
                STROKE,
                &tr.t[..m],
                g[..m].iter().copied(),
            )
        })
        .collect();
    let mut panel = Panel::new("likelihood-ratio CUSUM", lines);
    let Some(x) = time_range(std::slice::from_ref(&panel)) else {
        return Ok(None);
    };
    let lines = &mut panel.lines;
    lines.push(
        Line::new(
            Some(format!("alarm level {:.1}", tr.threshold)),
            BLACK,
            STROKE,
            &[x.start, x.end],
            [tr.threshold; 2],
        )
        .dashed(),
    );
    if let Some(td) = tr.detection_s {
        let onset = tr
            .onset_estimate_s
            .map_or(String::new(), |o| format!(", onset estimate {o:.2} s"));
        lines.push(Line::new(
            Some(format!("alarm at {td:.2} s{onset}")),
            BLACK,
            STROKE + 1,
            &[td, td],
            [0.0, tr.threshold],
        ));
    }
    if let Some(t0) = tr.true_onset_s {
        panel.markers.push((t0, format!("true onset {t0:.2} s")));
    }
    // Inside the plot, up to seven entries would cover the curves: they go above it.
    let legend = TopLegend::new(panel.legend_entries());
    let size = (COLUMN, DETECTION_HEIGHT + legend.height);
    let (path, run, labels) = run_figure(
        dir,
        "detection",
        &tr.set,
        tr.trajectory,
        (&tr.true_label, &tr.predicted_label),
    );
    let title = vec![format!("{}, {run}", method_name(&tr.method)), labels];
    let figure = Stack {
        title,
        legend: Some(legend),
        panels: vec![panel],
        x,
    };
    render(&path, size, &figure).map(Some)
}

/// `surrogate_free_run_<source>.png`: truth vs the surrogate running on its own predictions.
pub(crate) fn free_run(
    dir: &Path,
    tr: &FreeRunTrace,
    name: &str,
) -> Result<Option<PathBuf>, PlotError> {
    let n = tr.t.len().min(tr.truth.len()).min(tr.free_run.len());
    let panels: Vec<Panel> = (0..3)
        .map(|axis| {
            let lines = vec![
                Line::new(
                    Some("truth".into()),
                    BLACK,
                    STROKE + 1,
                    &tr.t[..n],
                    mm(&tr.truth, axis, n),
                ),
                Line::new(
                    Some("surrogate free run".into()),
                    colour(0),
                    STROKE,
                    &tr.t[..n],
                    mm(&tr.free_run, axis, n),
                ),
            ];
            let mut p = Panel::new(format!("{} (mm)", AXES[axis]), lines);
            p.legend = axis == 0;
            p
        })
        .collect();
    let Some(x) = time_range(&panels) else {
        return Ok(None);
    };
    let sq: Vec<f64> = tr
        .truth
        .iter()
        .zip(&tr.free_run)
        .take(n)
        .map(|(a, b)| (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>())
        .filter(|v| v.is_finite())
        .collect();
    let rmse = if sq.is_empty() {
        "n/a".to_string()
    } else {
        format!(
            "{:.1} mm",
            (sq.iter().sum::<f64>() / sq.len() as f64).sqrt() * 1e3
        )
    };
    let title = format!(
        "Surrogate free run, {} #{}: RMSE {rmse}",
        tr.source, tr.trajectory
    );
    let title = vec![title];
    let figure = Stack {
        title,
        legend: None,
        panels,
        x,
    };
    render(&dir.join(name), XYZ_SIZE, &figure).map(Some)
}

/// `fidelity.png`: one run of the real robot against its replay in the twin, joints and xyz.
pub(crate) fn fidelity(dir: &Path, f: &Fidelity) -> Result<Option<PathBuf>, PlotError> {
    let ex = &f.example;
    let t = &ex.t;
    let deg = |v: &Vec<f64>| v.iter().map(|r| r.to_degrees()).collect::<Vec<_>>();
    let m = ex.real_joints.len().max(ex.twin_joints.len());
    let joints: Vec<Panel> = (0..m)
        .map(|j| {
            let mut lines = Vec::new();
            if let Some(c) = ex.commands.get(j) {
                lines.push(
                    Line::new(
                        Some("command".into()),
                        RGBColor(150, 150, 150),
                        STROKE,
                        t,
                        deg(c),
                    )
                    .dashed(),
                );
            }
            if let Some(r) = ex.real_joints.get(j) {
                lines.push(Line::new(Some("real".into()), BLACK, STROKE + 1, t, deg(r)));
            }
            if let Some(w) = ex.twin_joints.get(j) {
                lines.push(Line::new(Some("twin".into()), colour(0), STROKE, t, deg(w)));
            }
            let mut p = Panel::new(format!("joint {} (°)", j + 1), lines);
            if let Some(r) = f.joint_rmse_deg.get(j).filter(|v| v.is_finite()) {
                p.caption = Some(format!("motor {}: RMSE {r:.2}°", j + 1));
            }
            p.legend = j == 0;
            p
        })
        .collect();
    let n = t.len();
    let xyz: Vec<Panel> = (0..3)
        .map(|axis| {
            let lines = vec![
                Line::new(
                    Some("real".into()),
                    BLACK,
                    STROKE + 1,
                    t,
                    mm(&ex.real_xyz, axis, n),
                ),
                Line::new(
                    Some("twin".into()),
                    colour(0),
                    STROKE,
                    t,
                    mm(&ex.twin_xyz, axis, n),
                ),
            ];
            let mut p = Panel::new(format!("{} (mm)", AXES[axis]), lines);
            p.legend = axis == 0;
            p
        })
        .collect();
    let Some(x) = time_range(joints.iter().chain(&xyz)) else {
        return Ok(None);
    };
    let rows = m.max(3);
    let size = (COLUMN, 90 + 300 * rows as u32);
    let title = format!(
        "Twin vs real, run {} (RMSE of {} runs {:.1} mm)",
        ex.trajectory,
        f.runs.len(),
        f.xyz_rmse_mm
    );
    let figure = TwoColumns {
        title,
        left: joints,
        right: xyz,
        rows,
        x,
    };
    render(&dir.join("fidelity.png"), size, &figure).map(Some)
}

#[cfg(test)]
mod tests {
    //! Traces that cannot come through JSON (NaN, infinities) straight into the drawing code.
    use super::*;
    use twinfault_results::FidelityTrace;

    fn trace(t: Vec<f64>, observed: Vec<[f64; 3]>) -> ObserverTrace {
        let n = t.len();
        ObserverTrace {
            set: "../escape".into(),
            trajectory: 1,
            true_label: "healthy".into(),
            predicted_label: "healthy".into(),
            t,
            observed: observed.clone(),
            observers: vec!["healthy".into(), "motor_1_stuck".into()],
            predicted: vec![observed, vec![[f64::NAN; 3]; n]],
            rmse: vec![f64::NAN, 1e-3],
        }
    }

    #[test]
    fn nan_points_break_curves_instead_of_failing() {
        let dir = tempfile::tempdir().unwrap();
        let t: Vec<f64> = (0..100).map(|k| k as f64 * 0.01).collect();
        let mut xyz: Vec<[f64; 3]> = t.iter().map(|&t| [t, -t, 0.3]).collect();
        xyz[10] = [f64::NAN, f64::INFINITY, 1e300];
        let mut times = t.clone();
        times[20] = f64::NAN;
        let path = observers(dir.path(), &trace(times, xyz)).unwrap().unwrap();
        // The set name cannot lead outside the folder.
        assert_eq!(path, dir.path().join("observers____escape_1.png"));
        assert_eq!(std::fs::read(&path).unwrap()[..4], [0x89, b'P', b'N', b'G']);
    }

    #[test]
    fn traces_without_finite_points_are_skipped() {
        let dir = tempfile::tempdir().unwrap();
        let all_nan = trace(vec![f64::NAN; 5], vec![[f64::NAN; 3]; 5]);
        assert_eq!(observers(dir.path(), &all_nan).unwrap(), None);
        assert_eq!(
            observers(dir.path(), &trace(Vec::new(), Vec::new())).unwrap(),
            None
        );
        let f = Fidelity {
            runs: Vec::new(),
            joint_rmse_deg: Vec::new(),
            xyz_rmse_mm: f64::NAN,
            example: FidelityTrace::default(),
            sag: Vec::new(),
            sag_points: Vec::new(),
            steady_state_error: Vec::new(),
        };
        assert_eq!(fidelity(dir.path(), &f).unwrap(), None);
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }

    #[test]
    fn detection_figure_draws_and_skips_empty_traces() {
        let dir = tempfile::tempdir().unwrap();
        let t: Vec<f64> = (0..200).map(|k| k as f64 * 0.01).collect();
        let mut rising: Vec<f64> = t.iter().map(|&t| (t - 0.5).max(0.0) * 10.0).collect();
        rising[50] = f64::NAN;
        let tr = DetectionTrace {
            set: "twin_test".into(),
            method: "mekf_surrogate_augmented".into(),
            trajectory: 7,
            true_label: "motor_1_stuck".into(),
            predicted_label: "motor_1_stuck".into(),
            t: t.clone(),
            observers: vec!["motor_1_stuck".into(), "motor_2_stuck".into()],
            cusums: vec![rising, vec![0.0; 150]],
            threshold: 5.0,
            detection_s: Some(1.01),
            onset_estimate_s: Some(0.51),
            true_onset_s: Some(0.5),
        };
        let path = detection(dir.path(), &tr).unwrap().unwrap();
        assert_eq!(path, dir.path().join("detection_twin_test_7.png"));
        assert_eq!(std::fs::read(&path).unwrap()[..4], [0x89, b'P', b'N', b'G']);
        let empty = DetectionTrace {
            cusums: vec![vec![f64::NAN; 200], Vec::new()],
            ..tr
        };
        assert_eq!(detection(dir.path(), &empty).unwrap(), None);
    }

    #[test]
    fn a_single_time_step_draws() {
        let dir = tempfile::tempdir().unwrap();
        let tr = FreeRunTrace {
            source: "real".into(),
            trajectory: 0,
            t: vec![0.0],
            truth: vec![[0.1, 0.2, 0.3]],
            free_run: vec![[0.1, 0.2, 0.3]],
        };
        assert!(free_run(dir.path(), &tr, "f.png").unwrap().is_some());
    }
}
