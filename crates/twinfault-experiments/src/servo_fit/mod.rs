//! Fitting the servo's transport delay and deadband to real recordings the experiment does NOT
//! test on: the commands of each held-out run are replayed in the twin (nominal physics, no
//! noise) for every grid point, and the replayed angles of the motors that worked normally in
//! that run are compared with what the robot measured.
//!
//! The score of one motor in one run is the mean absolute angle error over the best 75 % of its
//! samples, so that the logger's late movements (a movement reaching the servos 1–2 s after its
//! logged time, up to a fifth of a run) do not decide the fit; a grid point's score is the mean
//! over the motor-runs. The late movements themselves are measured apart ([`LateMovements`]):
//! how often and how much later than the replay the real arm gets under way.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use twinfault_data::{Condition, Trajectory};
use twinfault_results::csv_text;
use twinfault_twin::{FaultConfig, TwinConfig, plan, replay, simulate_all, trajectory_seed};

use crate::config::Experiment;
use crate::datasets::tested_runs;
use crate::error::ExperimentError;
use crate::fidelity::{end_of_move_errors, median_abs, offset_end_errors, replay_config};

mod movements;

use movements::movement_timing;
pub use movements::{
    LATE_AFTER_S, LateMovements, MOVEMENT_GAP_S, MissedMovements, TIMED_MOVE_DEG,
    UNDER_WAY_FRACTION,
};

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
    /// Per diagnosed motor, the median |position − command| of the replay where a move ends
    /// (the command at rest ≥ 0.3 s), over the runs in which that motor worked normally
    /// (degrees).
    pub end_median_abs_deg: Vec<f64>,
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
    /// Per diagnosed motor, the measured median |position − command| where a move ends, over
    /// the same motor-runs (degrees).
    pub real_end_median_abs_deg: Vec<f64>,
    /// Index into `rows` of each motor's closest replayed end-of-move median to the measured
    /// one (`None` for a motor without runs).
    pub best_end_per_motor: Vec<Option<usize>>,
    /// Index into `rows` of the smallest sum over motors of that distance.
    pub best_end: usize,
    /// The steady-state-error fault's magnitude, when steady-state-error runs are held out.
    pub offset: Option<OffsetFit>,
    /// The late movements of the held-out runs.
    pub late_movements: LateMovements,
    /// The same measured on [`TWIN_LATE_RUNS`] healthy twin runs of the experiment's own twin
    /// (its `twin.commands` delays and `twin.noise` logger included, as in its calibration and
    /// test splits), against the same replay.
    pub twin_late_movements: LateMovements,
    /// How often each motor of the held-out runs ignored a movement the others carried out.
    pub missed_movements: MissedMovements,
    /// The same on the twin runs of [`ServoFit::twin_late_movements`].
    pub twin_missed_movements: MissedMovements,
    /// The same on those twin runs made without missed movements
    /// (`twin.commands.missed_movement_probability` cleared; the configured runs when it has
    /// no positive entry): what the twin's late movements and logger alone count as missed.
    pub baseline_missed_movements: MissedMovements,
    /// The fitted `twin.commands.missed_movement_probability`: per motor, the held-out runs'
    /// rate of missed movements beyond the baseline's ([`MissedMovements::excess_over`]).
    pub missed_movement_probability: Vec<f64>,
}

/// How many healthy twin runs [`ServoFit::twin_late_movements`] is measured on.
pub const TWIN_LATE_RUNS: usize = 200;

/// Factors on the group's steady-state-error magnitude (`FaultConfig::default().offset_units`,
/// ±U(10, 50) servo units) that [`fit_servo`] tries.
pub const OFFSET_SCALES: [f64; 9] = [0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0];

/// The steady-state-error fault's magnitude fitted on the held-out runs with that fault: their
/// commands replayed in the twin (servo of [`ServoFit::best_end`]) with an offset per movement
/// drawn from the group's magnitude times each of [`OFFSET_SCALES`], the faulty motor's
/// median |position − command| at the ends of moves compared with the measured one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OffsetFit {
    /// The held-out runs with a steady-state error.
    pub runs: Vec<u32>,
    /// Measured median (degrees).
    pub real_median_abs_deg: f64,
    /// Per scale of [`OFFSET_SCALES`], the replayed median (degrees).
    pub twin_median_abs_deg: Vec<f64>,
    /// Index of the closest scale.
    pub best: usize,
    /// The group's magnitude times the closest scale (servo units), for `twin.faults.offset_units`.
    pub offset_units: [f64; 2],
}

/// Motor `j` (0-based) worked normally in run `t`.
fn works(t: &Trajectory, j: usize) -> bool {
    t.fault_motor.map(usize::from) != Some(j + 1)
}

/// The experiment's replay twin with the servo of grid row `servo`.
fn replay_twin(exp: &Experiment, servo: &ServoFitRow) -> TwinConfig {
    let mut twin = replay_config(&exp.config.twin);
    twin.servo.delay_s = servo.delay_s;
    twin.servo.deadband_deg = servo.deadband_deg;
    twin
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
    let tested = tested_runs(exp, recordings);
    let held_out: Vec<_> = recordings
        .iter()
        .zip(&tested)
        .filter(|(_, tested)| !**tested)
        .map(|(t, _)| t)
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
            "every run of the recordings is in this experiment's real test set: no run is held \
             out to fit the servo on (test on fewer labels, or on one `real.fold`)",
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
    let motor_runs: Vec<usize> = (0..m)
        .map(|j| held_out.iter().filter(|t| works(t, j)).count())
        .collect();
    let count: usize = motor_runs.iter().sum();
    let mut rows = Vec::new();
    for &delay_s in delays_s {
        for &deadband_deg in deadbands_deg {
            let mut twin = replay_config(&exp.config.twin);
            twin.servo.delay_s = delay_s;
            twin.servo.deadband_deg = deadband_deg;
            twin.check().map_err(|e| {
                ExperimentError::invalid(
                    &exp.path,
                    "delays_s / deadbands_deg",
                    format!("grid point ({delay_s} s, {deadband_deg}°): {e}"),
                )
            })?;
            // Per run: (motor, score, its replay's end-of-move errors) of each motor that
            // worked normally.
            type MotorScore = (usize, f64, Vec<f64>);
            let scores: Vec<Vec<MotorScore>> = held_out
                .par_iter()
                .map(|tr| {
                    let pos = replay(&exp.robot, &twin, &tr.cmd, tr.pos_at(0));
                    let ends = end_of_move_errors(tr, &pos, n, m, twin.dt);
                    (0..m)
                        .filter(|&j| works(tr, j))
                        .map(|j| {
                            let errors = (0..tr.steps())
                                .map(|k| (pos[k * n + j] - tr.pos_at(k)[j]).abs().to_degrees())
                                .collect();
                            let end = ends.iter().map(|e| e[j]).collect();
                            (j, kept_mean(errors), end)
                        })
                        .collect()
                })
                .collect();
            let mut sum = vec![0.0; m];
            let mut ends = vec![Vec::new(); m];
            for (j, s, e) in scores.iter().flatten() {
                sum[*j] += s;
                ends[*j].extend_from_slice(e);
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
                end_median_abs_deg: ends.iter().map(|e| median_abs(e)).collect(),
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
    // The measured end-of-move errors, real position against its own command.
    let mut real_ends = vec![Vec::new(); m];
    for tr in &held_out {
        for e in end_of_move_errors(tr, &tr.pos, tr.n_joints, m, exp.config.twin.dt) {
            for j in (0..m).filter(|&j| works(tr, j)) {
                real_ends[j].push(e[j]);
            }
        }
    }
    let real_end_median_abs_deg: Vec<f64> = real_ends.iter().map(|e| median_abs(e)).collect();
    let best_end_per_motor = (0..m)
        .map(|j| argmin(&|r| (r.end_median_abs_deg[j] - real_end_median_abs_deg[j]).abs()))
        .collect();
    let best_end = argmin(&|r| {
        (0..m)
            .filter(|&j| motor_runs[j] > 0)
            .map(|j| (r.end_median_abs_deg[j] - real_end_median_abs_deg[j]).abs())
            .sum()
    })
    .unwrap_or(best);
    let offset = fit_offset(exp, &held_out, &rows[best_end]);
    let (late_movements, missed_movements) = movement_timing(exp, &held_out, &rows[best]);
    // A seed of its own, so that these runs are none of the experiment's dataset.
    let specs = plan(
        &[(Condition::Healthy, TWIN_LATE_RUNS)],
        trajectory_seed(exp.config.seed, u64::from(u32::MAX)),
    );
    let twin_runs = simulate_all(&exp.robot, &exp.config.twin, m, &specs, &|| {});
    let twin_runs: Vec<&Trajectory> = twin_runs.iter().collect();
    let (twin_late_movements, twin_missed_movements) =
        movement_timing(exp, &twin_runs, &rows[best]);
    // Without a positive entry the twin draws no miss: its runs are already the baseline.
    let misses = &exp.config.twin.commands.missed_movement_probability;
    let baseline_missed_movements = if misses.iter().all(|&p| p <= 0.0) {
        twin_missed_movements.clone()
    } else {
        let mut without = exp.config.twin.clone();
        without.commands.missed_movement_probability.clear();
        let runs = simulate_all(&exp.robot, &without, m, &specs, &|| {});
        movement_timing(exp, &runs.iter().collect::<Vec<_>>(), &rows[best]).1
    };
    let missed_movement_probability = missed_movements.excess_over(&baseline_missed_movements);
    Ok(ServoFit {
        runs: held_out.iter().map(|t| t.id).collect(),
        motor_runs,
        rows,
        best,
        best_per_motor,
        real_end_median_abs_deg,
        best_end_per_motor,
        best_end,
        offset,
        late_movements,
        twin_late_movements,
        missed_movements,
        twin_missed_movements,
        baseline_missed_movements,
        missed_movement_probability,
    })
}

/// [`OffsetFit`] on the held-out steady-state-error runs (`None` without any), with the servo of
/// grid row `servo`.
fn fit_offset(
    exp: &Experiment,
    held_out: &[&Trajectory],
    servo: &ServoFitRow,
) -> Option<OffsetFit> {
    let faulty: Vec<(&Trajectory, usize)> = held_out
        .iter()
        .filter_map(|t| match Condition::from_id(t.label, exp.diagnosed()) {
            Some(Condition::SteadyStateError { motor }) => Some((*t, usize::from(motor) - 1)),
            _ => None,
        })
        .collect();
    if faulty.is_empty() {
        return None;
    }
    let mut twin = replay_twin(exp, servo);
    // Factors on the group's generator (not on the configuration's own value, which may
    // already hold an earlier fit).
    let base = FaultConfig::default().offset_units;
    // The faulty motor's measured end-of-move errors (the same for every scale).
    let dt = exp.config.twin.dt;
    let real: Vec<f64> = faulty
        .iter()
        .flat_map(|&(tr, j)| {
            end_of_move_errors(tr, &tr.pos, tr.n_joints, exp.diagnosed(), dt)
                .into_iter()
                .map(move |e| e[j])
        })
        .collect();
    let real_median = median_abs(&real);
    let twin_median: Vec<f64> = OFFSET_SCALES
        .iter()
        .map(|&scale| {
            twin.faults.offset_units = [base[0] * scale, base[1] * scale];
            let replayed: Vec<Vec<f64>> = faulty
                .par_iter()
                .map(|&(tr, j)| offset_end_errors(exp, &twin, tr, j, exp.config.seed).1)
                .collect();
            median_abs(&replayed.concat())
        })
        .collect();
    let best = (0..OFFSET_SCALES.len())
        .min_by(|&a, &b| {
            (twin_median[a] - real_median)
                .abs()
                .total_cmp(&(twin_median[b] - real_median).abs())
        })
        .expect("OFFSET_SCALES is not empty");
    Some(OffsetFit {
        runs: faulty.iter().map(|(t, _)| t.id).collect(),
        real_median_abs_deg: real_median,
        twin_median_abs_deg: twin_median,
        best,
        offset_units: [base[0] * OFFSET_SCALES[best], base[1] * OFFSET_SCALES[best]],
    })
}

impl ServoFit {
    /// The grid as CSV: one row per grid point.
    pub fn to_csv(&self) -> String {
        let m = self.motor_runs.len();
        let mut header = vec!["delay_s".to_string(), "deadband_deg".to_string()];
        header.extend((1..=m).map(|j| format!("motor_{j}_deg")));
        header.push("all_deg".into());
        header.extend((1..=m).map(|j| format!("motor_{j}_end_median_abs_deg")));
        csv_text(
            &header,
            self.rows.iter().map(|r| {
                let mut row = vec![r.delay_s.to_string(), r.deadband_deg.to_string()];
                row.extend(r.motor_deg.iter().map(|v| format!("{v:.4}")));
                row.push(format!("{:.4}", r.all_deg));
                row.extend(r.end_median_abs_deg.iter().map(|v| format!("{v:.4}")));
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
