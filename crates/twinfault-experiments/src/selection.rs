//! Choosing a bank's process noise, residual trim and decision protocol on the twin calibration
//! split, so that the choice does not overfit a flat criterion.
//!
//! For every point of the declared grid (joint-state factor × end-effector-state factor) the bank
//! runs once over the calibration runs; the trim and the decision protocol only change how the
//! recorded innovations and detector statistics are read, so they cost no further run. Every
//! candidate is scored by **k-fold cross-validation over the calibration runs** (folds by run,
//! stratified by label): the detector's level is calibrated at the configured false-alarm rate on
//! the healthy runs of the other folds and applied to the held fold. Its criterion is smooth: the
//! mean over runs of the decision's **log margin**, clipped to `±MARGIN_CLIP`:
//!
//! - *detect-then-isolate* (healthy unless the calibrated detector fires, then the best fault
//!   observer): a healthy run scores `ln(level / statistic)`; a faulty run the smaller of
//!   `ln(statistic / level)` (it must be detected) and `ln(best wrong fault score / true fault
//!   score)` (and isolated);
//! - *lowest score over all observers*: `ln(best wrong score / true score)`.
//!
//! Positive margins are right decisions; the clip keeps a few runs that are decided by a wide
//! margin from outweighing many narrow ones, and a factor of `e` counts as certain. Kept is the
//! **simplest candidate within one standard error** of the best criterion: the detect-then-isolate
//! protocol first (its healthy false-alarm rate is fixed by the calibration; an argmin over
//! nested models turns every unmodelled difference into a fault), then the smallest joint-state
//! factor, the smallest end-effector factor, the smallest trim. The whole table is kept in the
//! results.

use serde::{Deserialize, Serialize};
use twinfault_data::{Condition, Trajectory};
use twinfault_filter::{
    BankConfig, Calibration, CalibrationConfig, DecisionRule, DetectionStatistic, Diagnosis,
    DynamicsModel, NominalStatistics, ScoreConfig, calibrate, threshold_for_false_alarm_rate,
};

use crate::error::ExperimentError;
use crate::evaluate::{BankInput, diagonal, mode_label, run_bank};

/// Log margins are clipped to `±MARGIN_CLIP` (a factor of `e`).
pub const MARGIN_CLIP: f64 = 1.0;

/// How a bank turns its records into a decision, as selected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Protocol {
    /// Healthy unless the calibrated detector fires, then the best fault observer.
    DetectThenIsolate,
    /// The lowest score over all observers, the nominal one included.
    ArgminAll,
}

impl Protocol {
    /// The bank's decision rule for this protocol.
    pub fn rule(self) -> DecisionRule {
        match self {
            Protocol::DetectThenIsolate => DecisionRule::Threshold,
            Protocol::ArgminAll => DecisionRule::ArgminAll,
        }
    }
}

/// One candidate of a bank's selection on the twin calibration split.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SelectionRow {
    /// Which bank (`mekf_surrogate`, `mekf_surrogate_augmented`, `mekf_physics`).
    pub bank: String,
    /// Factor on the estimated process noise of the joint states.
    pub q_scale: f64,
    /// Factor on the estimated process noise of the end-effector states.
    pub q_xyz_scale: f64,
    /// Trim fraction of the observers' score.
    pub trim_fraction: f64,
    /// Decision protocol.
    pub protocol: Protocol,
    /// The detector's statistic (detect-then-isolate only).
    pub statistic: Option<DetectionStatistic>,
    /// Mean clipped log margin of the out-of-fold decisions (the criterion).
    pub criterion: f64,
    /// Its standard error (sample standard deviation of the margins / √n).
    pub criterion_se: f64,
    /// Out-of-fold correct decisions.
    pub correct: usize,
    /// Calibration runs scored.
    pub n: usize,
    /// Out-of-fold alarms on healthy runs (detect-then-isolate only).
    pub healthy_alarms: usize,
    /// Healthy runs scored.
    pub healthy: usize,
    /// Whether the criterion lies within one standard error of the best row of this bank.
    pub within_one_se: bool,
    /// Whether this candidate was kept.
    pub chosen: bool,
}

/// What a selection needs besides the bank: the calibration runs and how they are split.
pub struct SelectionContext<'a, M, I> {
    /// The bank's model.
    pub model: &'a M,
    /// The bank's initial states.
    pub input: &'a I,
    /// The detector's false-alarm rate.
    pub calibration: &'a CalibrationConfig,
    /// Diagnosed motors.
    pub diagnosed: usize,
    /// Calibration runs (twin data only), healthy and faulty.
    pub runs: &'a [&'a Trajectory],
    /// Candidate trims.
    pub trims: &'a [f64],
    /// Number of folds, ≥ 2.
    pub folds: usize,
}

/// The fold of each run: by label, in the order of the runs, round robin.
pub fn stratified_folds(runs: &[&Trajectory], folds: usize) -> Vec<usize> {
    let mut seen = std::collections::BTreeMap::<u8, usize>::new();
    runs.iter()
        .map(|tr| {
            let rank = seen.entry(tr.label).or_insert(0);
            let f = *rank % folds.max(1);
            *rank += 1;
            f
        })
        .collect()
}

/// The detector statistic of a diagnosis (`None` when the bank did not compute it).
pub fn statistic_of(s: &NominalStatistics, statistic: DetectionStatistic) -> Option<f64> {
    match statistic {
        DetectionStatistic::WindowRmse => s.max_window_rmse,
        DetectionStatistic::LikelihoodRatio => s.max_likelihood_cusum,
        DetectionStatistic::TrajectoryRmse => Some(s.trajectory_rmse),
    }
}

/// The observer whose mode stands for `label` (the first one), if any.
fn observer_of(d: &Diagnosis, label: u8, m: usize) -> Option<usize> {
    d.modes
        .iter()
        .position(|&mode| mode_label(mode, m) == label)
}

fn nan_as_inf(v: f64) -> f64 {
    if v.is_nan() { f64::INFINITY } else { v }
}

/// `ln(best score among `others` / score of `own`)` (`+inf`/`-inf` for failed observers).
fn log_margin(score: &[f64], own: usize, others: impl Fn(usize) -> bool) -> f64 {
    let best_other = (0..score.len())
        .filter(|&i| i != own && others(i))
        .map(|i| nan_as_inf(score[i]))
        .fold(f64::INFINITY, f64::min);
    let own = nan_as_inf(score[own]);
    match (own.is_finite(), best_other.is_finite()) {
        (true, true) if own > 0.0 => (best_other / own).ln(),
        (true, false) => f64::INFINITY,
        (false, _) => f64::NEG_INFINITY,
        _ => 0.0,
    }
}

/// One run's out-of-fold decision under a protocol: (clipped margin, correct, alarmed).
#[allow(clippy::too_many_arguments)]
fn judge(
    d: &Diagnosis,
    score: &[f64],
    label: u8,
    healthy: u8,
    m: usize,
    protocol: Protocol,
    statistic: Option<f64>,
    level: f64,
) -> (f64, bool, bool) {
    let truth = observer_of(d, label, m);
    let clip = |v: f64| {
        if v.is_nan() {
            -MARGIN_CLIP
        } else {
            v.clamp(-MARGIN_CLIP, MARGIN_CLIP)
        }
    };
    match protocol {
        Protocol::ArgminAll => {
            let margin = truth.map_or(f64::NEG_INFINITY, |t| log_margin(score, t, |_| true));
            let chosen = d.decide_scored(score, DecisionRule::ArgminAll);
            let correct = mode_label(d.modes[chosen], m) == label;
            (clip(margin), correct, false)
        }
        Protocol::DetectThenIsolate => {
            // A statistic the bank could not compute (NaN, a diverged observer) raises the alarm.
            let stat = statistic.map_or(f64::INFINITY, nan_as_inf);
            let alarmed = stat > level;
            let detection = if stat.is_finite() && stat > 0.0 && level > 0.0 {
                (stat / level).ln()
            } else if alarmed {
                f64::INFINITY
            } else {
                f64::NEG_INFINITY
            };
            let fault = |i: usize| d.modes[i].is_fault();
            let chosen = if alarmed {
                (0..score.len())
                    .filter(|&i| fault(i))
                    .min_by(|&a, &b| nan_as_inf(score[a]).total_cmp(&nan_as_inf(score[b])))
            } else {
                d.modes.iter().position(|mode| !mode.is_fault())
            };
            let correct = chosen.is_some_and(|c| mode_label(d.modes[c], m) == label);
            let margin = if label == healthy {
                -detection
            } else {
                let isolation = truth.map_or(f64::NEG_INFINITY, |t| log_margin(score, t, fault));
                detection.min(isolation)
            };
            (clip(margin), correct, alarmed)
        }
    }
}

/// Runs `base` at every grid point over the calibration runs, scores every (point, trim,
/// protocol) by k-fold cross-validation and keeps the simplest within one standard error of
/// the best (see the module docs). `statistic` is the bank's detector for detect-then-isolate;
/// `xyz_states` leading states take the second factor. Returns the kept bank (level calibrated
/// on every healthy calibration run) and its calibration; appends every candidate to `table`.
#[allow(clippy::too_many_arguments)]
pub fn select_bank<M, I>(
    ctx: &SelectionContext<'_, M, I>,
    name: &str,
    base: &BankConfig,
    q: &[f64],
    xyz_states: usize,
    grid: &[(f64, f64)],
    statistic: DetectionStatistic,
    table: &mut Vec<SelectionRow>,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<(BankConfig, Calibration), ExperimentError>
where
    M: DynamicsModel + Clone + Send + Sync,
    I: BankInput + Sync,
{
    let m = ctx.diagnosed;
    let healthy_label = Condition::Healthy.id(m);
    let folds = stratified_folds(ctx.runs, ctx.folds);
    let healthy: Vec<usize> = (0..ctx.runs.len())
        .filter(|&i| ctx.runs[i].label == healthy_label)
        .collect();
    let alpha = ctx.calibration.false_alarm_rate;
    let first = table.len();
    // Per grid point: the bank run once, its diagnoses kept for the final calibration.
    let mut runs: Vec<(BankConfig, Vec<Diagnosis>)> = Vec::with_capacity(grid.len());
    for (g, &(scale, xyz_scale)) in grid.iter().enumerate() {
        progress(&format!(
            "{name}: grid point {}/{} (joint factor {scale}, end-effector factor {xyz_scale})",
            g + 1,
            grid.len()
        ));
        let mut cfg = base.clone();
        let scaled: Vec<f64> = q
            .iter()
            .enumerate()
            .map(|(i, v)| v * if i < xyz_states { xyz_scale } else { scale })
            .collect();
        cfg.ekf.process_noise = diagonal(&scaled, 1e-14);
        // The records serve every level: run without a detection level.
        cfg.detection.threshold = None;
        cfg.detection.trajectory_threshold = None;
        let verdicts = run_bank(ctx.model, ctx.input, &cfg, m, ctx.runs, &|| {})?;
        let diagnoses: Vec<Diagnosis> = verdicts.into_iter().map(|v| v.diagnosis).collect();
        let stats: Vec<Option<f64>> = diagnoses
            .iter()
            .map(|d| statistic_of(&d.nominal, statistic))
            .collect();
        // The out-of-fold level of each fold, from the other folds' healthy runs.
        let mut levels = Vec::with_capacity(ctx.folds);
        for f in 0..ctx.folds {
            let values: Vec<f64> = healthy
                .iter()
                .filter(|&&i| folds[i] != f)
                .filter_map(|&i| stats[i])
                .filter(|v| v.is_finite())
                .collect();
            levels.push(if values.is_empty() {
                f64::INFINITY
            } else {
                threshold_for_false_alarm_rate(&values, alpha)? * ctx.calibration.safety_factor
            });
        }
        for &trim in ctx.trims {
            let score_cfg = ScoreConfig {
                trim_fraction: trim,
                ..cfg.score.clone()
            };
            let scores = diagnoses
                .iter()
                .map(|d| d.scores_with(&score_cfg))
                .collect::<Result<Vec<_>, _>>()?;
            for protocol in [Protocol::DetectThenIsolate, Protocol::ArgminAll] {
                let mut margins = Vec::with_capacity(diagnoses.len());
                let (mut correct, mut alarms) = (0, 0);
                for (i, d) in diagnoses.iter().enumerate() {
                    let tr = ctx.runs[i];
                    let (margin, ok, alarmed) = judge(
                        d,
                        &scores[i],
                        tr.label,
                        healthy_label,
                        m,
                        protocol,
                        stats[i],
                        levels[folds[i]],
                    );
                    margins.push(margin);
                    correct += usize::from(ok);
                    alarms += usize::from(alarmed && tr.label == healthy_label);
                }
                let (criterion, criterion_se) = crate::stats::mean_and_se(&margins);
                table.push(SelectionRow {
                    bank: name.to_string(),
                    q_scale: scale,
                    q_xyz_scale: xyz_scale,
                    trim_fraction: trim,
                    protocol,
                    statistic: (protocol == Protocol::DetectThenIsolate).then_some(statistic),
                    criterion,
                    criterion_se,
                    correct,
                    n: diagnoses.len(),
                    healthy_alarms: if protocol == Protocol::DetectThenIsolate {
                        alarms
                    } else {
                        0
                    },
                    healthy: healthy.len(),
                    within_one_se: false,
                    chosen: false,
                });
            }
        }
        runs.push((cfg, diagnoses));
    }
    let rows = &mut table[first..];
    let best = rows
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.criterion.total_cmp(&b.1.criterion).then(b.0.cmp(&a.0)))
        .map(|(i, _)| i)
        .ok_or_else(|| ExperimentError::Invalid {
            path: std::path::PathBuf::new(),
            key: "bank.q_scale_grid".into(),
            problem: format!("{name}: the selection grid is empty"),
        })?;
    let bar = rows[best].criterion - rows[best].criterion_se;
    for r in rows.iter_mut() {
        r.within_one_se = r.criterion >= bar;
    }
    let simplest = |r: &SelectionRow| {
        (
            r.protocol != Protocol::DetectThenIsolate,
            r.q_scale,
            r.q_xyz_scale,
            r.trim_fraction,
        )
    };
    let kept = (0..rows.len())
        .filter(|&i| rows[i].within_one_se)
        .min_by(|&a, &b| {
            let (ka, kb) = (simplest(&rows[a]), simplest(&rows[b]));
            ka.0.cmp(&kb.0)
                .then(ka.1.total_cmp(&kb.1))
                .then(ka.2.total_cmp(&kb.2))
                .then(ka.3.total_cmp(&kb.3))
                .then(a.cmp(&b))
        })
        .unwrap_or(best);
    rows[kept].chosen = true;
    let row = rows[kept].clone();
    let point = grid
        .iter()
        .position(|&(s, x)| s == row.q_scale && x == row.q_xyz_scale)
        .unwrap_or(0);
    let (cfg, diagnoses) = runs.swap_remove(point);
    let healthy_stats: Vec<NominalStatistics> =
        healthy.iter().map(|&i| diagnoses[i].nominal).collect();
    let cal = calibrate(&healthy_stats, ctx.calibration)?;
    let mut cfg = cfg;
    cfg.score.trim_fraction = row.trim_fraction;
    cfg.decision = row.protocol.rule();
    cfg.detection.statistic = statistic;
    cal.apply(&mut cfg.detection)?;
    Ok((cfg, cal))
}

#[cfg(test)]
mod tests {
    use super::*;
    use twinfault_filter::Mode;

    fn diagnosis(score: Vec<f64>) -> Diagnosis {
        let modes = vec![
            Mode::Nominal,
            Mode::Stuck { input: 0 },
            Mode::Stuck { input: 1 },
        ];
        let json = serde_json::json!({
            "modes": modes, "rmse": score, "score": score, "predicted": 0, "argmin": 0,
            "best_stuck": null, "best_augmented": null, "detected": false,
            "detection_step": null, "onset_estimate": null, "isolation_step": null,
            "isolated_mode": null, "probabilities": [0.4, 0.3, 0.3],
            "probability_history": null, "hold_values": [null, null, null],
            "diverged": [null, null, null],
            "nominal": { "max_window_rmse": 1.0, "max_likelihood_cusum": null,
                         "trajectory_rmse": score[0], "mean_squared_innovation": 1.0 },
            "steps": 10, "trace": null,
        });
        serde_json::from_value(json).unwrap()
    }

    #[test]
    fn folds_are_stratified_round_robin() {
        let labels = [0u8, 0, 1, 0, 1, 1, 0, 2];
        let runs: Vec<Trajectory> = labels
            .iter()
            .enumerate()
            .map(|(i, &l)| Trajectory {
                id: i as u32,
                label: l,
                fault_motor: None,
                fault_onset_s: None,
                seed: 0,
                n_joints: 1,
                t: Vec::new(),
                cmd: Vec::new(),
                pos: Vec::new(),
                xyz: Vec::new(),
            })
            .collect();
        let refs: Vec<&Trajectory> = runs.iter().collect();
        assert_eq!(stratified_folds(&refs, 2), vec![0, 1, 0, 0, 1, 0, 1, 0]);
    }

    #[test]
    fn margins_of_both_protocols() {
        // Scores: nominal 2, stuck 0: 1, stuck 1: 4; labels 0 healthy, 1 and 2 the stuck motors.
        let d = diagnosis(vec![2.0, 1.0, 4.0]);
        let score = d.score.clone();
        let ln = f64::ln;
        // Lowest over all: stuck 0 wins by ln(2/1) over the nominal.
        let (m, ok, _) = judge(&d, &score, 1, 0, 2, Protocol::ArgminAll, None, 0.0);
        assert!((m - ln(2.0)).abs() < 1e-12 && ok);
        let (m, ok, _) = judge(&d, &score, 0, 0, 2, Protocol::ArgminAll, None, 0.0);
        assert!((m - ln(0.5)).abs() < 1e-12 && !ok);
        // Detect-then-isolate at level 1.5 with statistic 2 (the nominal RMSE): alarmed.
        let dti = Protocol::DetectThenIsolate;
        let (m, ok, alarmed) = judge(&d, &score, 0, 0, 2, dti, Some(2.0), 1.5);
        assert!(alarmed && !ok && (m + ln(2.0 / 1.5)).abs() < 1e-12);
        // A stuck-0 run: detected by ln(2/1.5), isolated by ln(4/1): the smaller counts.
        let (m, ok, _) = judge(&d, &score, 1, 0, 2, dti, Some(2.0), 1.5);
        assert!(ok && (m - ln(2.0 / 1.5)).abs() < 1e-12);
        // Below the level a faulty run is called healthy; margins are clipped at ±1.
        let (m, ok, alarmed) = judge(&d, &score, 2, 0, 2, dti, Some(2.0), 100.0);
        assert!(!alarmed && !ok && m == -MARGIN_CLIP);
        // A statistic the bank could not compute raises the alarm.
        let (_, _, alarmed) = judge(&d, &score, 0, 0, 2, dti, Some(f64::NAN), 1.5);
        assert!(alarmed);
    }
}
