//! Choosing a bank's process noise, residual trim and decision protocol on the twin calibration
//! split, so that the choice does not overfit a flat criterion.
//!
//! For every point of the declared grid (joint-state factor × end-effector-state factor, and for
//! a bank dated by a likelihood change point, its drift and whether each stuck observer is dated
//! on its own) the bank runs once over the calibration
//! runs; the trim and the decision protocol only change how the recorded innovations and
//! detector statistics are read, so they cost no further run. Every candidate is scored by
//! **k-fold cross-validation over the calibration runs** (folds by run, stratified by label): the
//! detector's level is calibrated at the configured false-alarm rate on the healthy runs of the
//! other folds and applied to the held fold. Its criterion is smooth: the mean over runs of the
//! decision's **log margin**, clipped to `±c`:
//!
//! - *detect-then-isolate* (healthy unless the calibrated detector fires, then the best fault
//!   observer): a healthy run scores `ln(level / statistic)`; a faulty run the smaller of
//!   `ln(statistic / level)` (it must be detected) and `ln(best wrong fault score / true fault
//!   score)` (and isolated);
//! - *lowest score over all observers*: `ln(best wrong score / true score)`;
//! - *lowest priced score*: the same on priced scores, each fault observer's log score plus its
//!   price, the `(1 − false-alarm rate)` quantile of its log win over the nominal observer on
//!   the healthy runs of the other folds (`twinfault_filter::log_score_prices`), so that on
//!   healthy runs a fault observer wins at about the calibrated rate.
//!
//! Positive margins are right decisions; the clip keeps a few runs that are decided by a wide
//! margin from outweighing many narrow ones. Kept is the **simplest candidate within one
//! standard error** of the best criterion: the detect-then-isolate protocol first, then the
//! priced lowest score (the healthy false-alarm rate of both is fixed by the calibration; an
//! argmin over nested models turns every unmodelled difference into a fault), then the plain
//! lowest score; then the smallest joint-state factor, the smallest
//! end-effector factor, the smallest trim, the smallest drift, one onset for all stuck
//! observers before one each (from the change points, then matched to the stuck angle). The
//! kept priced candidate's prices come from every healthy calibration run.
//!
//! **The clip `c`** decides how much a confident decision counts against a narrow one: a wide
//! clip rewards margins beyond what a right decision needs and can prefer confident mistakes to
//! narrow right answers; a tiny one is the raw count of right decisions. It is itself chosen on
//! the calibration runs, by **nested cross-validation**: for each declared clip and each fold,
//! the whole rule above (criterion, one SE, simplest) keeps a candidate on the other folds' runs,
//! and that candidate's decisions on the held fold are counted. Kept is the clip with the most
//! right held-out decisions (ties: the first declared). The inner criterion reuses the
//! out-of-fold margins of the outer pass, whose detector levels came from the healthy runs of
//! every other fold, the held one included: a small leak into the inner choice only, none into
//! the held-out count. The whole table (candidates and clips) is kept in the results.
//!
//! **Successive halving** (optional, [`Halving`]): every grid point first runs on a stratified
//! share of the calibration runs and is scored there by the same cross-validation; a point
//! whose best candidate trails the best, at every clip, by more than the configured number of
//! standard errors of their run-by-run difference runs no further. With more rounds the others
//! run on the next share and are judged again on all the runs so far; after the last round the
//! survivors run on the rest and are scored on all runs as above, so a point that would have
//! been kept is never lost to the halving unless it was that far behind; the dropped rows stay
//! in the table, marked, with the scores and run count of the round that dropped them.

use twinfault_data::{Condition, Trajectory};
use twinfault_filter::{
    BankConfig, Calibration, CalibrationConfig, DetectionStatistic, Diagnosis, DynamicsModel, Mode,
    MovementData, NominalStatistics, OffsetGate, OnsetChoice, OnsetProfile, OnsetSource, calibrate,
    fit_healthy_variance, log_score_prices,
};

use crate::error::ExperimentError;
pub use twinfault_results::{ClipRow, Protocol, SelectionRow};

mod criterion;
mod halving;
mod scoring;

use crate::evaluate::{BankInput, diagonal, run_bank, run_bank_each_onset};
use criterion::{best_of, criteria, keep};
pub use halving::Halving;
use halving::{hopeless_points, in_run_order, round_runs};
use scoring::Scoring;

pub use crate::config::MARGIN_CLIP;

/// One candidate's out-of-fold log margins and right decisions, run by run.
type Record = (Vec<f64>, Vec<bool>);

/// One point of a selection grid: the process-noise factors and, for a bank dated by a
/// likelihood change point, its drift as a fraction of the likelihood-ratio clip.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridPoint {
    /// Factor on the estimated process noise of the joint states.
    pub q_scale: f64,
    /// Factor on the estimated process noise of the end-effector states.
    pub q_xyz_scale: f64,
    /// Drift of the change point as a fraction of `llr_clip` (`None`: the bank's own).
    pub change_point_drift: Option<f64>,
    /// Where the stuck observers' onset comes from (`None`: the bank's own).
    pub onset: Option<OnsetSource>,
    /// Its refinement (`None`: the bank's own).
    pub onset_profile: Option<OnsetProfile>,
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
    /// Candidate clips of the log margins, > 0 (chosen by nested cross-validation).
    pub margin_clips: &'a [f64],
    /// Successive halving over the runs (`None`: every grid point runs on all of them).
    pub halving: Option<Halving>,
    /// Whether each grid point's offset gate gets the healthy spread its healthy runs show
    /// ([`fit_gate_spread`]).
    pub gate_healthy_spread: bool,
}

/// The bank a selection runs: its base configuration and the grid it is chosen from.
pub struct BankGrid<'a> {
    /// Which bank (`mekf_surrogate`, `mekf_surrogate_augmented`, `mekf_physics`).
    pub name: &'a str,
    /// The configuration every candidate starts from.
    pub base: &'a BankConfig,
    /// The estimated process-noise variances the factors scale.
    pub q: &'a [f64],
    /// How many leading states take the end-effector factor.
    pub xyz_states: usize,
    /// The grid points.
    pub grid: &'a [GridPoint],
    /// The detector's statistic for detect-then-isolate.
    pub statistic: DetectionStatistic,
}

/// Every candidate and clip tried, over all banks (saved with the results).
#[derive(Debug, Clone, Default)]
pub struct SelectionTables {
    /// The candidates.
    pub rows: Vec<SelectionRow>,
    /// The criterion's clips.
    pub clips: Vec<ClipRow>,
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

/// The bank of grid point `point`: `base` with the process noise scaled by its factors (the
/// first `xyz_states` states by the end-effector factor), its change-point drift and onset, and
/// no detection level (the records serve every level).
fn point_config(base: &BankConfig, q: &[f64], xyz_states: usize, point: &GridPoint) -> BankConfig {
    let mut cfg = base.clone();
    let scaled: Vec<f64> = q
        .iter()
        .enumerate()
        .map(|(i, v)| {
            v * if i < xyz_states {
                point.q_xyz_scale
            } else {
                point.q_scale
            }
        })
        .collect();
    cfg.ekf.process_noise = diagonal(&scaled, 1e-14);
    if let Some(d) = point.change_point_drift {
        cfg.detection.llr_drift = d * cfg.detection.llr_clip;
    }
    if let Some(o) = point.onset {
        cfg.onset = o;
    }
    if let Some(p) = point.onset_profile {
        cfg.onset_profile = p;
    }
    cfg.detection.threshold = None;
    cfg.detection.trajectory_threshold = None;
    cfg
}

/// The observers' modes of a bank's diagnoses (all alike; none without a diagnosis).
fn base_modes(diagnoses: &[Diagnosis]) -> Vec<Mode> {
    diagnoses
        .first()
        .map(|d| d.modes.clone())
        .unwrap_or_default()
}

/// The detector statistic of a diagnosis (`None` when the bank did not compute it).
pub fn statistic_of(s: &NominalStatistics, statistic: DetectionStatistic) -> Option<f64> {
    match statistic {
        DetectionStatistic::WindowRmse => s.max_window_rmse,
        DetectionStatistic::LikelihoodRatio => s.max_likelihood_cusum,
        DetectionStatistic::TrajectoryRmse => Some(s.trajectory_rmse),
    }
}

/// The name a value serializes to: an enum's TOML/JSON spelling (empty for anything else).
pub(crate) fn serialized_name(v: &impl serde::Serialize) -> String {
    serde_json::to_value(v)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default()
}

/// Runs the bank at every grid point over the calibration runs, scores every (point, trim,
/// protocol) by k-fold cross-validation, chooses the margin clip by nested cross-validation and
/// keeps the simplest candidate within one standard error of the best (see the module docs).
/// Returns the kept bank (level calibrated on every healthy calibration run) and its
/// calibration; appends every candidate and clip to `tables`.
pub fn select_bank<M, I>(
    ctx: &SelectionContext<'_, M, I>,
    bank: &BankGrid<'_>,
    tables: &mut SelectionTables,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<(BankConfig, Calibration), ExperimentError>
where
    M: DynamicsModel + Clone + Send + Sync,
    I: BankInput + Sync,
{
    let BankGrid {
        name,
        base,
        q,
        xyz_states,
        grid,
        statistic,
    } = *bank;
    let (table, clips) = (&mut tables.rows, &mut tables.clips);
    let alpha = ctx.calibration.false_alarm_rate;
    let invalid = |key: &str, problem: String| ExperimentError::Invalid {
        path: std::path::PathBuf::new(),
        key: key.into(),
        problem: format!("{name}: {problem}"),
    };
    if grid.is_empty() {
        return Err(invalid(
            "bank.q_scale_grid",
            "the selection grid is empty".into(),
        ));
    }
    if ctx.margin_clips.is_empty() || ctx.margin_clips.iter().any(|c| c.is_nan() || *c <= 0.0) {
        return Err(invalid(
            "bank.margin_clip_grid",
            format!("expected positive clips, got {:?}", ctx.margin_clips),
        ));
    }
    let first = table.len();
    let groups = run_groups(grid);
    // Successive halving: every group runs on the first round's runs; after each round the
    // hopeless ones run no further, the others on the next round's runs, so that every
    // survivor of the last round is scored on all of them.
    let (mut have, _) = match &ctx.halving {
        Some(h) => round_runs(ctx.runs, h, 1),
        None => ((0..ctx.runs.len()).collect(), Vec::new()),
    };
    // Per grid point: its diagnoses of the runs `have` (in their order), `None` once dropped.
    let mut diagnosed: Vec<Option<Vec<Diagnosis>>> = vec![None; grid.len()];
    // With halving, one step of the progress bar per grid point and round: its run on that
    // round's runs, or its drop.
    let note = |have: &[usize], added: usize| {
        if ctx.halving.is_none() {
            String::new()
        } else if have.len() == added {
            format!(", first {added} runs")
        } else if have.len() == ctx.runs.len() {
            format!(", the other {added} runs")
        } else {
            format!(", {added} more runs ({} of {})", have.len(), ctx.runs.len())
        }
    };
    let mut have_runs = pick(ctx.runs, &have);
    for group in &groups {
        say_group(name, grid, group, &note(&have, have.len()), progress);
        let each = run_group(ctx, bank, group, &have_runs)?;
        for (&g, d) in group.iter().zip(each) {
            diagnosed[g] = Some(d);
        }
    }
    // Per grid point, its gate with the healthy spread fitted on the runs it has diagnosed.
    let mut gates: Vec<Option<OffsetGate>> = vec![None; grid.len()];
    let fit_gates = |diagnosed: &mut [Option<Vec<Diagnosis>>],
                     gates: &mut [Option<OffsetGate>],
                     runs: &[&Trajectory]| {
        let Some(gate) = base.augmented.offset_gate.as_ref() else {
            return;
        };
        if !ctx.gate_healthy_spread {
            return;
        }
        let healthy = Condition::Healthy.id(ctx.diagnosed);
        for (d, g) in diagnosed.iter_mut().zip(gates.iter_mut()) {
            if let Some(d) = d {
                *g = Some(fit_gate_spread(gate, d, |i| runs[i].label == healthy));
            }
        }
    };
    fit_gates(&mut diagnosed, &mut gates, &have_runs);
    let mut dropped_rows: Vec<(SelectionRow, Record)> = Vec::new();
    let rounds = ctx
        .halving
        .into_iter()
        .flat_map(|h| (1..=h.rounds).map(move |r| (h, r)));
    for (h, round) in rounds {
        let mut rows = Vec::new();
        let (records, point_of) =
            Scoring::new(ctx, bank, &have_runs).score_grid(bank, &diagnosed, &mut rows)?;
        let hopeless =
            hopeless_points(&records, &point_of, grid.len(), ctx.margin_clips, h.drop_se);
        let (next, added) = round_runs(ctx.runs, &h, round + 1);
        let added_runs = pick(ctx.runs, &added);
        let added_note = note(&next, added.len());
        for group in &groups {
            // Dropped in an earlier round.
            if group.iter().any(|&g| diagnosed[g].is_none()) {
                continue;
            }
            if group.iter().all(|&g| hopeless[g]) {
                for &g in group {
                    progress(&format!(
                        "{name}: grid point {}/{} dropped as hopeless after {} of {} runs",
                        g + 1,
                        grid.len(),
                        have.len(),
                        ctx.runs.len()
                    ));
                    diagnosed[g] = None;
                }
                continue;
            }
            say_group(name, grid, group, &added_note, progress);
            let each = if added.is_empty() {
                vec![Vec::new(); group.len()]
            } else {
                run_group(ctx, bank, group, &added_runs)?
            };
            for (&g, later) in group.iter().zip(each) {
                let early = diagnosed[g].take().unwrap_or_default();
                diagnosed[g] = Some(in_run_order(early, later, &have, &added));
            }
        }
        // The rows of this round's points (all still in before it) whose diagnoses it dropped.
        dropped_rows.extend(
            rows.into_iter()
                .zip(records)
                .zip(point_of)
                .filter(|(_, g)| diagnosed[*g].is_none())
                .map(|((mut row, record), _)| {
                    row.dropped = true;
                    (row, record)
                }),
        );
        have = next;
        have_runs = pick(ctx.runs, &have);
        if round < h.rounds {
            fit_gates(&mut diagnosed, &mut gates, &have_runs);
        }
    }
    fit_gates(&mut diagnosed, &mut gates, ctx.runs);
    let scoring = Scoring::new(ctx, bank, ctx.runs);
    let (records, point_of) = scoring.score_grid(bank, &diagnosed, table)?;
    let (folds, healthy) = (&scoring.folds, &scoring.healthy);
    let rows = &mut table[first..];

    // The clip, by nested cross-validation: the rule's pick on the other folds, counted on each.
    let first_clip = clips.len();
    for &clip in ctx.margin_clips {
        let mut nested_correct = 0;
        for f in 0..ctx.folds {
            let inner = |i: &usize| folds[*i] != f;
            let criteria = criteria(&records, clip, inner);
            let kept = keep(rows, &criteria);
            nested_correct += (0..ctx.runs.len())
                .filter(|&i| folds[i] == f && records[kept].1[i])
                .count();
        }
        clips.push(ClipRow {
            bank: name.to_string(),
            margin_clip: clip,
            nested_correct,
            n: ctx.runs.len(),
            chosen: false,
        });
    }
    let clip_rows = &mut clips[first_clip..];
    let best_clip = (0..clip_rows.len())
        .max_by(|&a, &b| {
            clip_rows[a]
                .nested_correct
                .cmp(&clip_rows[b].nested_correct)
                .then(b.cmp(&a))
        })
        .unwrap_or(0);
    clip_rows[best_clip].chosen = true;
    let clip = clip_rows[best_clip].margin_clip;

    // The candidate, with that clip on every run.
    let criteria = criteria(&records, clip, |_| true);
    let kept = keep(rows, &criteria);
    let best = best_of(&criteria);
    let bar = criteria[best].0 - criteria[best].1;
    for (r, &(c, se)) in rows.iter_mut().zip(&criteria) {
        (r.criterion, r.criterion_se) = (c, se);
        r.within_one_se = c >= bar;
    }
    rows[kept].chosen = true;
    let row = rows[kept].clone();
    // The dropped points' rows, with their first-round criterion at the same clip.
    for (mut r, record) in dropped_rows {
        (r.criterion, r.criterion_se) = criterion::criteria(&[record], clip, |_| true)[0];
        table.push(r);
    }
    let point = point_of[kept];
    let mut cfg = point_config(base, q, xyz_states, &grid[point]);
    if let Some(gate) = gates[point].take() {
        cfg.augmented.offset_gate = Some(gate);
    }
    let diagnoses = diagnosed[point].take().unwrap_or_default();
    let healthy_stats: Vec<NominalStatistics> =
        healthy.iter().map(|&i| diagnoses[i].nominal).collect();
    let cal = calibrate(&healthy_stats, ctx.calibration)?;
    cfg.score.trim_fraction = row.trim_fraction;
    cfg.decision = row.protocol.rule();
    if row.protocol == Protocol::PricedArgmin {
        let scores = healthy
            .iter()
            .map(|&i| diagnoses[i].scores_with(&cfg.score))
            .collect::<Result<Vec<_>, _>>()?;
        let sample: Vec<&[f64]> = scores.iter().map(|s| &s[..]).collect();
        cfg.prices = log_score_prices(&base_modes(&diagnoses), &sample, alpha, |m| m.is_fault())?;
    }
    cfg.detection.statistic = statistic;
    cal.apply(&mut cfg.detection)?;
    Ok((cfg, cal))
}

/// `gate` with the healthy spread of each offset observer's input fitted on the movements of
/// the diagnoses that `healthy` picks (by index), and every one of `diagnoses` judged under it
/// ([`Diagnosis::regate`]): the variance a healthy arm's offset shows, per offset observer
/// ([`fit_healthy_variance`]).
pub fn fit_gate_spread(
    gate: &OffsetGate,
    diagnoses: &mut [Diagnosis],
    healthy: impl Fn(usize) -> bool,
) -> OffsetGate {
    let mut fitted = gate.clone();
    let inputs = diagnoses
        .first()
        .map(|d| d.modes.iter().filter_map(|m| m.offset_input()).max())
        .unwrap_or_default();
    fitted.healthy_variance = match inputs {
        Some(last) => (0..=last)
            .map(|input| {
                let movements: Vec<MovementData> = diagnoses
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| healthy(*i))
                    .flat_map(|(_, d)| {
                        d.modes
                            .iter()
                            .zip(&d.offset_movements)
                            .filter(|(m, _)| m.offset_input() == Some(input))
                            .flat_map(|(_, moves)| moves.iter().copied())
                    })
                    .collect();
                fit_healthy_variance(&movements)
            })
            .collect(),
        None => Vec::new(),
    };
    for d in diagnoses.iter_mut() {
        d.regate(&fitted);
    }
    fitted
}

/// The grid points that share one bank run: those differing only in a change-point onset (or
/// its profile) share the nominal and onset observers, and only the stuck observers run once
/// per onset (and candidate onset of its profiles);
/// every other point runs alone. In grid order.
fn run_groups(grid: &[GridPoint]) -> Vec<Vec<usize>> {
    let mut placed = vec![false; grid.len()];
    let mut groups = Vec::new();
    for g in 0..grid.len() {
        if placed[g] {
            continue;
        }
        let point = grid[g];
        let group: Vec<usize> = match point.onset {
            Some(o) if o.uses_onset_observers() => (g..grid.len())
                .filter(|&h| {
                    let p = grid[h];
                    !placed[h]
                        && p.onset.is_some_and(OnsetSource::uses_onset_observers)
                        && (p.q_scale, p.q_xyz_scale, p.change_point_drift)
                            == (point.q_scale, point.q_xyz_scale, point.change_point_drift)
                })
                .collect(),
            _ => vec![g],
        };
        for &h in &group {
            placed[h] = true;
        }
        groups.push(group);
    }
    groups
}

/// The runs at `indices`.
fn pick<'a>(runs: &[&'a Trajectory], indices: &[usize]) -> Vec<&'a Trajectory> {
    indices.iter().map(|&i| runs[i]).collect()
}

/// One step of the progress bar per grid point, a group's all at once; `note` ends each line.
fn say_group(
    name: &str,
    grid: &[GridPoint],
    group: &[usize],
    note: &str,
    progress: &(dyn Fn(&str) + Sync),
) {
    for &h in group {
        let p = grid[h];
        let drift = p
            .change_point_drift
            .map_or(String::new(), |d| format!(", change-point drift {d}"));
        let onset = p.onset.map_or(String::new(), |o| {
            format!(", onset {}", serialized_name(&o))
        });
        let onset = match p.onset_profile {
            Some(q) if !q.is_off() => format!("{onset} ± {} steps", q.span),
            _ => onset,
        };
        progress(&format!(
            "{name}: grid point {}/{} (joint factor {}, end-effector factor {}{drift}{onset}{note})",
            h + 1,
            grid.len(),
            p.q_scale,
            p.q_xyz_scale,
        ));
    }
}

/// The bank at the grid points of `group` over `runs`: per point, its diagnoses in run order.
fn run_group<M, I>(
    ctx: &SelectionContext<'_, M, I>,
    bank: &BankGrid<'_>,
    group: &[usize],
    runs: &[&Trajectory],
) -> Result<Vec<Vec<Diagnosis>>, ExperimentError>
where
    M: DynamicsModel + Clone + Send + Sync,
    I: BankInput + Sync,
{
    let (grid, m) = (bank.grid, ctx.diagnosed);
    let cfg = point_config(bank.base, bank.q, bank.xyz_states, &grid[group[0]]);
    let diagnoses = |verdicts: Vec<crate::evaluate::BankVerdict>| {
        verdicts
            .into_iter()
            .map(|v| v.diagnosis)
            .collect::<Vec<_>>()
    };
    if group.len() == 1 {
        let verdicts = run_bank(ctx.model, ctx.input, &cfg, m, runs, &|| {})?;
        return Ok(vec![diagnoses(verdicts)]);
    }
    let choices: Vec<OnsetChoice> = group
        .iter()
        .map(|&h| OnsetChoice {
            source: grid[h].onset.unwrap_or(cfg.onset),
            profile: grid[h].onset_profile.unwrap_or(cfg.onset_profile),
        })
        .collect();
    let each = run_bank_each_onset(ctx.model, ctx.input, &cfg, m, runs, &choices)?;
    Ok(each.into_iter().map(diagnoses).collect())
}

#[cfg(test)]
mod tests;
