//! `twinfault fit-servo`: the servo's delay and deadband fitted on the held-out real runs,
//! written as `servo_fit.csv` and `servo_fit.json`.

use std::fmt;
use std::path::{Path, PathBuf};

use twinfault_twin::ServoConfig;

use crate::config::ExperimentConfig;
use crate::error::ExperimentError;
use crate::servo_fit::{ServoFit, fit_servo};

fn rounded(v: &[f64]) -> Vec<f64> {
    v.iter().map(|x| (x * 1000.0).round() / 1000.0).collect()
}

/// What `fit-servo` wrote; prints the best grid points and the CSV's path.
#[derive(Debug, Clone)]
pub struct ServoFitRun {
    /// The output folder (`results/NAME-servo-fit` by default).
    pub out: PathBuf,
    /// The fit.
    pub fit: ServoFit,
}

impl ServoFitRun {
    /// The CSV written.
    pub fn csv(&self) -> PathBuf {
        self.out.join("servo_fit.csv")
    }

    fn show(&self, f: &mut fmt::Formatter<'_>, what: &str, i: usize) -> fmt::Result {
        let r = &self.fit.rows[i];
        let motors: Vec<String> = r.motor_deg.iter().map(|v| format!("{v:.3}")).collect();
        writeln!(
            f,
            "{what}: delay {} s, deadband {} deg: per motor {motors:?} deg, all {:.4} deg",
            r.delay_s, r.deadband_deg, r.all_deg
        )
    }
}

impl fmt::Display for ServoFitRun {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let fit = &self.fit;
        writeln!(
            f,
            "{} held-out runs; motor-runs per motor {:?}",
            fit.runs.len(),
            fit.motor_runs
        )?;
        self.show(f, "best over all motors", fit.best)?;
        for (j, best) in fit.best_per_motor.iter().enumerate() {
            match best {
                Some(i) => self.show(f, &format!("best for motor {}", j + 1), *i)?,
                None => writeln!(f, "motor {}: faulty in every held-out run", j + 1)?,
            }
        }
        let end = &fit.rows[fit.best_end];
        writeln!(
            f,
            "ends of moves, measured median |error| per motor {:?} deg; closest replay over all \
             motors: delay {} s, deadband {} deg ({:?} deg)",
            rounded(&fit.real_end_median_abs_deg),
            end.delay_s,
            end.deadband_deg,
            rounded(&end.end_median_abs_deg)
        )?;
        for (j, best) in fit.best_end_per_motor.iter().enumerate() {
            if let Some(i) = best {
                let r = &fit.rows[*i];
                writeln!(
                    f,
                    "  motor {}: closest replay delay {} s, deadband {} deg ({:.3} deg)",
                    j + 1,
                    r.delay_s,
                    r.deadband_deg,
                    r.end_median_abs_deg[j]
                )?;
            }
        }
        if let Some(o) = &fit.offset {
            writeln!(
                f,
                "steady-state error ({} runs): measured median |error| of the faulty motor {:.3} \
                 deg; replayed per offset scale {:?} deg; closest scale {} (offset_units = {:?})",
                o.runs.len(),
                o.real_median_abs_deg,
                rounded(&o.twin_median_abs_deg),
                crate::servo_fit::OFFSET_SCALES[o.best],
                o.offset_units
            )?;
        }
        let runs = format!("{} healthy twin runs", crate::servo_fit::TWIN_LATE_RUNS);
        for (what, late) in [
            ("held-out runs", &fit.late_movements),
            (runs.as_str(), &fit.twin_late_movements),
        ] {
            let share = 100.0 * late.late_s.len() as f64 / late.movements.max(1) as f64;
            write!(
                f,
                "late movements, {what} (under way more than {} s after the replay): {} of {} \
                 ({share:.1} %), never under way {}",
                crate::servo_fit::LATE_AFTER_S,
                late.late_s.len(),
                late.movements,
                late.never
            )?;
            if let (Some(first), Some(last)) = (late.late_s.first(), late.late_s.last()) {
                write!(f, "; late by {first:.2}-{last:.2} s")?;
            }
            writeln!(
                f,
                "; on time under way after a median {:.2} s",
                late.on_time_median_s
            )?;
        }
        for (what, missed) in [
            ("held-out runs", &fit.missed_movements),
            (runs.as_str(), &fit.twin_missed_movements),
            (
                "the same without missed movements",
                &fit.baseline_missed_movements,
            ),
        ] {
            let per_motor: Vec<String> = missed
                .missed
                .iter()
                .zip(&missed.opportunities)
                .map(|(m, o)| format!("{m}/{o}"))
                .collect();
            writeln!(
                f,
                "missed movements (one motor idle while another is under way on time), {what}: \
                 per motor {}",
                per_motor.join(", ")
            )?;
        }
        writeln!(
            f,
            "fitted twin.commands.missed_movement_probability = {:?}",
            fit.missed_movement_probability
        )?;
        writeln!(f, "{}", self.csv().display())
    }
}

/// Fits `config`'s servo over the grid of `delays` (s) and `deadbands` (degrees) on the real runs
/// it does not test on, and writes `servo_fit.csv` and `servo_fit.json` to `out` (default:
/// `results/NAME-servo-fit`). The grids must lie within the twin's limits.
pub fn run(
    config: &Path,
    delays: &[f64],
    deadbands: &[f64],
    out: Option<PathBuf>,
) -> Result<ServoFitRun, ExperimentError> {
    for (option, grid, hi, unit) in [
        ("--delays", delays, ServoConfig::MAX_DELAY_S, "s"),
        (
            "--deadbands",
            deadbands,
            ServoConfig::MAX_DEADBAND_DEG,
            "degrees",
        ),
    ] {
        if let Some(v) = grid.iter().find(|v| !(0.0..=hi).contains(*v)) {
            return Err(ExperimentError::Option {
                option: option.into(),
                problem: format!("{v} is outside [0, {hi}] {unit}"),
            });
        }
    }
    let exp = ExperimentConfig::load(config)?;
    super::require_real(&exp, "naming the recordings")?;
    let out = super::out_or_default(out, &exp, "servo-fit");
    let policy = exp.config.real.as_ref().expect("checked above").glitches[0];
    let recordings = crate::datasets::import_recordings(&exp, policy)?.expect("checked above");
    let fit = fit_servo(&exp, &recordings.trajectories, delays, deadbands)?;
    super::create_out(&out)?;
    let run = ServoFitRun { out, fit };
    twinfault_data::write_file_atomic(&run.csv(), run.fit.to_csv().as_bytes())?;
    crate::results::write_json(&run.out.join("servo_fit.json"), &run.fit)?;
    Ok(run)
}
