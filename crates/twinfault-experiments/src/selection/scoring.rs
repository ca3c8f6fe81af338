//! Scoring every candidate of a grid point on one set of calibration runs: the out-of-fold
//! detector levels and prices, and each run's decision and log margin under every protocol.

use twinfault_data::{Condition, Trajectory};
use twinfault_filter::{
    BankConfig, DetectionStatistic, Diagnosis, ScoreConfig, log_score_prices,
    threshold_for_false_alarm_rate,
};

use super::criterion::judge;
use super::{
    BankGrid, GridPoint, Protocol, Record, SelectionContext, SelectionRow, base_modes,
    point_config, statistic_of, stratified_folds,
};
use crate::error::ExperimentError;

/// The decision protocols every candidate is scored under.
const PROTOCOLS: [Protocol; 3] = [
    Protocol::DetectThenIsolate,
    Protocol::PricedArgmin,
    Protocol::ArgminAll,
];

/// `score` with each observer's price on its log score: `score_i · e^price_i`.
pub(super) fn priced_scores(score: &[f64], prices: &[f64]) -> Vec<f64> {
    score
        .iter()
        .zip(prices)
        .map(|(s, p)| if *p == 0.0 { *s } else { s * p.exp() })
        .collect()
}

/// Scores candidates on one set of calibration runs: its folds, healthy runs and the bank's
/// detector statistic and trims.
pub(super) struct Scoring<'a> {
    name: &'a str,
    runs: &'a [&'a Trajectory],
    /// The fold of each run (stratified by label).
    pub(super) folds: Vec<usize>,
    k: usize,
    /// The healthy runs, as indices.
    pub(super) healthy: Vec<usize>,
    healthy_label: u8,
    m: usize,
    alpha: f64,
    safety_factor: f64,
    trims: &'a [f64],
    statistic: DetectionStatistic,
}

impl<'a> Scoring<'a> {
    pub(super) fn new<M, I>(
        ctx: &SelectionContext<'a, M, I>,
        bank: &BankGrid<'a>,
        runs: &'a [&'a Trajectory],
    ) -> Self {
        let m = ctx.diagnosed;
        let healthy_label = Condition::Healthy.id(m);
        Self {
            name: bank.name,
            runs,
            folds: stratified_folds(runs, ctx.folds),
            k: ctx.folds,
            healthy: (0..runs.len())
                .filter(|&i| runs[i].label == healthy_label)
                .collect(),
            healthy_label,
            m,
            alpha: ctx.calibration.false_alarm_rate,
            safety_factor: ctx.calibration.safety_factor,
            trims: ctx.trims,
            statistic: bank.statistic,
        }
    }

    /// Scores every grid point that has diagnoses of this scoring's runs (`diagnosed[g]`):
    /// appends their rows to `rows`; returns each row's record and grid point.
    pub(super) fn score_grid(
        &self,
        bank: &BankGrid<'_>,
        diagnosed: &[Option<Vec<Diagnosis>>],
        rows: &mut Vec<SelectionRow>,
    ) -> Result<(Vec<Record>, Vec<usize>), ExperimentError> {
        let (mut records, mut point_of) = (Vec::new(), Vec::new());
        for (g, (point, diagnoses)) in bank.grid.iter().zip(diagnosed).enumerate() {
            let Some(diagnoses) = diagnoses else {
                continue;
            };
            let cfg = point_config(bank.base, bank.q, bank.xyz_states, point);
            let before = rows.len();
            self.score_point(point, &cfg, diagnoses, rows, &mut records)?;
            point_of.extend(std::iter::repeat_n(g, rows.len() - before));
        }
        Ok((records, point_of))
    }

    /// Appends one row per (trim, protocol) of grid point `point` (bank `cfg`, `diagnoses` of
    /// this scoring's runs) to `rows`, and its out-of-fold margins and right decisions to
    /// `records`.
    fn score_point(
        &self,
        point: &GridPoint,
        cfg: &BankConfig,
        diagnoses: &[Diagnosis],
        rows: &mut Vec<SelectionRow>,
        records: &mut Vec<Record>,
    ) -> Result<(), ExperimentError> {
        let (folds, healthy, alpha) = (&self.folds, &self.healthy, self.alpha);
        let stats: Vec<Option<f64>> = diagnoses
            .iter()
            .map(|d| statistic_of(&d.nominal, self.statistic))
            .collect();
        // The out-of-fold level of each fold, from the other folds' healthy runs.
        let mut levels = Vec::with_capacity(self.k);
        for f in 0..self.k {
            let values: Vec<f64> = healthy
                .iter()
                .filter(|&&i| folds[i] != f)
                .filter_map(|&i| stats[i])
                .filter(|v| v.is_finite())
                .collect();
            levels.push(if values.is_empty() {
                f64::INFINITY
            } else {
                threshold_for_false_alarm_rate(&values, alpha)? * self.safety_factor
            });
        }
        let modes = &base_modes(diagnoses);
        for &trim in self.trims {
            let score_cfg = ScoreConfig {
                trim_fraction: trim,
                ..cfg.score.clone()
            };
            let scores = diagnoses
                .iter()
                .map(|d| d.scores_with(&score_cfg))
                .collect::<Result<Vec<_>, _>>()?;
            // The priced scores, each fold's prices from the other folds' healthy runs.
            let mut fold_prices = Vec::with_capacity(self.k);
            for f in 0..self.k {
                let sample: Vec<&[f64]> = healthy
                    .iter()
                    .filter(|&&i| folds[i] != f)
                    .map(|&i| &scores[i][..])
                    .collect();
                fold_prices.push(log_score_prices(modes, &sample, alpha, |m| m.is_fault())?);
            }
            let priced: Vec<Vec<f64>> = scores
                .iter()
                .enumerate()
                .map(|(i, s)| priced_scores(s, &fold_prices[folds[i]]))
                .collect();
            for protocol in PROTOCOLS {
                let scores = if protocol == Protocol::PricedArgmin {
                    &priced
                } else {
                    &scores
                };
                let mut margins = Vec::with_capacity(diagnoses.len());
                let mut right = Vec::with_capacity(diagnoses.len());
                let mut alarms = 0;
                for (i, d) in diagnoses.iter().enumerate() {
                    let tr = self.runs[i];
                    let (margin, ok, alarmed) = judge(
                        d,
                        &scores[i],
                        tr.label,
                        self.healthy_label,
                        self.m,
                        protocol,
                        stats[i],
                        levels[folds[i]],
                    );
                    margins.push(margin);
                    right.push(ok);
                    let alarmed = match protocol {
                        Protocol::PricedArgmin => !ok,
                        _ => alarmed,
                    };
                    alarms += usize::from(alarmed && tr.label == self.healthy_label);
                }
                rows.push(SelectionRow {
                    bank: self.name.to_string(),
                    q_scale: point.q_scale,
                    q_xyz_scale: point.q_xyz_scale,
                    trim_fraction: trim,
                    change_point_drift: point.change_point_drift,
                    onset: point.onset,
                    onset_profile_span: point.onset_profile.filter(|p| !p.is_off()).map(|p| p.span),
                    protocol,
                    statistic: (protocol == Protocol::DetectThenIsolate).then_some(self.statistic),
                    criterion: f64::NAN,
                    criterion_se: f64::NAN,
                    correct: right.iter().filter(|&&ok| ok).count(),
                    n: diagnoses.len(),
                    healthy_alarms: if protocol == Protocol::ArgminAll {
                        0
                    } else {
                        alarms
                    },
                    healthy: healthy.len(),
                    within_one_se: false,
                    chosen: false,
                    dropped: false,
                });
                records.push((margins, right));
            }
        }
        Ok(())
    }
}
