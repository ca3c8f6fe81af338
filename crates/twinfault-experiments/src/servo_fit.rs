//! Fitting the servo's transport delay and deadband to real recordings the experiment does NOT
//! test on: the commands of each held-out run are replayed in the twin (nominal physics, no
//! noise) for every grid point, and the replayed angles of the motors that worked normally in
//! that run are compared with what the robot measured.
//!
//! The score of one motor in one run is the mean absolute angle error over the best 75 % of its
//! samples, so that the logger's late movements (a movement reaching the servos 1–2 s after its
//! logged time, up to a fifth of a run) do not decide the fit; a grid point's score is the mean
//! over the motor-runs.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use twinfault_data::Trajectory;
use twinfault_results::csv_text;
use twinfault_twin::replay;

use crate::config::Experiment;
use crate::datasets::real_conditions;
use crate::error::ExperimentError;

/// Fraction of a motor-run's samples, the smallest errors, that its score averages.
pub const KEPT_FRACTION: f64 = 0.75;

/// One grid point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ServoFitRow {
    /// Transport delay (s).
    pub delay_s: f64,
    /// Deadband (degrees).
    pub deadband_deg: f64,
    /// Score per diagnosed motor (degrees; mean over that motor's runs, NaN for a motor that was
    /// faulty in every held-out run).
    pub motor_deg: Vec<f64>,
    /// Score over all motor-runs (degrees).
    pub all_deg: f64,
}

/// The fit: every grid point, and the best ones.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ServoFit {
    /// Trajectory ids of the held-out runs used.
    pub runs: Vec<u32>,
    /// Motor-runs per diagnosed motor (the runs in which that motor worked normally).
    pub motor_runs: Vec<usize>,
    /// One row per grid point, delays outer, deadbands inner.
    pub rows: Vec<ServoFitRow>,
    /// Index into `rows` of the best score over all motor-runs.
    pub best: usize,
    /// Index into `rows` of each motor's best score (`None` for a motor without runs).
    pub best_per_motor: Vec<Option<usize>>,
}

/// The mean of the smallest [`KEPT_FRACTION`] of `errors` (consumed).
fn kept_mean(mut errors: Vec<f64>) -> f64 {
    errors.sort_by(f64::total_cmp);
    let kept = ((errors.len() as f64 * KEPT_FRACTION).round() as usize).clamp(1, errors.len());
    errors[..kept].iter().sum::<f64>() / kept as f64
}

/// Fits over the grid on the runs of `recordings` whose label is not in the experiment's real
/// test set. Fails, naming the experiment's file, when nothing is held out or a grid is empty.
pub fn fit_servo(
    exp: &Experiment,
    recordings: &[Trajectory],
    delays_s: &[f64],
    deadbands_deg: &[f64],
) -> Result<ServoFit, ExperimentError> {
    let m = exp.diagnosed();
    let n = exp.robot.dof();
    let tested: Vec<u8> = real_conditions(exp).iter().map(|c| c.id(m)).collect();
    let held_out: Vec<_> = recordings
        .iter()
        .filter(|t| !tested.contains(&t.label))
        .collect();
    if let Some(empty) = held_out.iter().find(|t| t.steps() == 0) {
        return Err(ExperimentError::invalid(
            &exp.path,
            "real.recordings",
            format!("held-out run {} has no samples", empty.id),
        ));
    }
    if held_out.is_empty() {
        return Err(ExperimentError::invalid(
            &exp.path,
            "real.labels",
            "every label of the recordings is in this experiment's real test set: no run is \
             held out to fit the servo on",
        ));
    }
    // The values themselves are checked with the twin's own limits, per grid point below.
    for (key, grid) in [("delays_s", delays_s), ("deadbands_deg", deadbands_deg)] {
        if grid.is_empty() {
            return Err(ExperimentError::invalid(
                &exp.path,
                key,
                "expected a non-empty list of values",
            ));
        }
    }
    // Motor j (0-based) worked normally in run t.
    let works = |t: &Trajectory, j: usize| t.fault_motor.map(usize::from) != Some(j + 1);
    let motor_runs: Vec<usize> = (0..m)
        .map(|j| held_out.iter().filter(|t| works(t, j)).count())
        .collect();
    let count: usize = motor_runs.iter().sum();
    let mut rows = Vec::new();
    for &delay_s in delays_s {
        for &deadband_deg in deadbands_deg {
            let mut twin = exp.config.twin.clone();
            twin.noise.xyz_std = 0.0;
            twin.noise.quantize = false;
            twin.servo.delay_s = delay_s;
            twin.servo.deadband_deg = deadband_deg;
            twin.check().map_err(|e| {
                ExperimentError::invalid(
                    &exp.path,
                    "delays_s / deadbands_deg",
                    format!("grid point ({delay_s} s, {deadband_deg}°): {e}"),
                )
            })?;
            // Per run: (motor, score) of each motor that worked normally.
            let scores: Vec<Vec<(usize, f64)>> = held_out
                .par_iter()
                .map(|tr| {
                    let pos = replay(&exp.robot, &twin, &tr.cmd, tr.pos_at(0));
                    (0..m)
                        .filter(|&j| works(tr, j))
                        .map(|j| {
                            let errors = (0..tr.steps())
                                .map(|k| (pos[k * n + j] - tr.pos_at(k)[j]).abs().to_degrees())
                                .collect();
                            (j, kept_mean(errors))
                        })
                        .collect()
                })
                .collect();
            let mut sum = vec![0.0; m];
            for (j, s) in scores.iter().flatten() {
                sum[*j] += s;
            }
            let total: f64 = sum.iter().sum();
            rows.push(ServoFitRow {
                delay_s,
                deadband_deg,
                motor_deg: sum
                    .iter()
                    .zip(&motor_runs)
                    .map(|(s, &c)| if c == 0 { f64::NAN } else { s / c as f64 })
                    .collect(),
                all_deg: if count == 0 {
                    f64::NAN
                } else {
                    total / count as f64
                },
            });
        }
    }
    let argmin = |key: &dyn Fn(&ServoFitRow) -> f64| {
        (0..rows.len())
            .filter(|&i| key(&rows[i]).is_finite())
            .min_by(|&a, &b| key(&rows[a]).total_cmp(&key(&rows[b])))
    };
    let best = argmin(&|r| r.all_deg).ok_or_else(|| {
        ExperimentError::invalid(
            &exp.path,
            "real.labels",
            "no held-out run has a motor that worked normally, or no grid point scored finite",
        )
    })?;
    let best_per_motor = (0..m).map(|j| argmin(&|r| r.motor_deg[j])).collect();
    Ok(ServoFit {
        runs: held_out.iter().map(|t| t.id).collect(),
        motor_runs,
        rows,
        best,
        best_per_motor,
    })
}

impl ServoFit {
    /// The grid as CSV: one row per grid point.
    pub fn to_csv(&self) -> String {
        let m = self.motor_runs.len();
        let mut header = vec!["delay_s".to_string(), "deadband_deg".to_string()];
        header.extend((1..=m).map(|j| format!("motor_{j}_deg")));
        header.push("all_deg".into());
        csv_text(
            &header,
            self.rows.iter().map(|r| {
                let mut row = vec![r.delay_s.to_string(), r.deadband_deg.to_string()];
                row.extend(r.motor_deg.iter().map(|v| format!("{v:.4}")));
                row.push(format!("{:.4}", r.all_deg));
                row
            }),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kept_mean_drops_the_largest_quarter() {
        // 8 values: the 6 smallest are kept.
        let v = vec![9.0, 1.0, 2.0, 100.0, 3.0, 4.0, 5.0, 6.0];
        assert_eq!(kept_mean(v), (1.0 + 2.0 + 3.0 + 4.0 + 5.0 + 6.0) / 6.0);
        assert_eq!(kept_mean(vec![7.0]), 7.0);
    }
}
