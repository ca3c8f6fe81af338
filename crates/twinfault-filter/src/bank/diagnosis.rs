//! What the bank returns for one trajectory: the [`Diagnosis`] (scores, decision, detection,
//! isolation, mode probabilities), the nominal observer's [`NominalStatistics`] and the optional
//! per-step [`Trace`]; and the decision rules, which can be re-applied to a diagnosis without
//! rerunning the bank.

use serde::{Deserialize, Serialize};

use super::config::DecisionRule;
use super::score::ScoreConfig;
use crate::error::FilterError;
use crate::gate::{MovementData, OffsetGate};
use crate::modes::Mode;

/// Per-step records of every observer, for figures (only with `trace = true`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trace {
    /// Measurement dimension `p`.
    pub measurement_dim: usize,
    /// State dimension of each observer (`n`, or `n + 1` for augmented ones).
    pub state_dims: Vec<usize>,
    /// Per observer, `h(x̂_{k|k-1})` of every step, row-major (steps × p); NaN once diverged.
    pub predicted_measurements: Vec<Vec<f64>>,
    /// Per observer, `x̂_{k|k}` of every step, row-major (steps × `state_dims[i]`).
    pub states: Vec<Vec<f64>>,
    /// Per observer, `‖y_k‖²` of every step.
    pub squared_norms: Vec<Vec<f64>>,
    /// Per observer, the innovation log-likelihood `ln N(y_k; 0, S_k)` of every step (`-inf`
    /// once diverged), what the mode probabilities are computed from.
    #[serde(default)]
    pub log_likelihoods: Vec<Vec<f64>>,
    /// The nominal observer's windowed RMSE at every step (`None` before the first full window).
    pub nominal_window_rmse: Vec<Option<f64>>,
    /// Per observer, its likelihood-ratio CUSUM against the nominal observer after every step
    /// (see [`detect`](crate::detect)); for a plain stuck observer, that of its motor's
    /// stuck-augmented observer (an onset observer or a reported one) when the bank has one;
    /// empty for the others (the nominal observer, plain stuck ones without such an observer).
    #[serde(default)]
    pub likelihood_cusums: Vec<Vec<f64>>,
}

impl Trace {
    /// `h(x̂_{k|k-1})` of observer `observer` at step `step` (`None` out of range).
    pub fn predicted_measurement(&self, observer: usize, step: usize) -> Option<&[f64]> {
        let p = self.measurement_dim;
        self.predicted_measurements
            .get(observer)?
            .get(step * p..(step + 1) * p)
    }
    /// `x̂_{k|k}` of observer `observer` at step `step` (`None` out of range).
    pub fn state(&self, observer: usize, step: usize) -> Option<&[f64]> {
        let n = *self.state_dims.get(observer)?;
        self.states.get(observer)?.get(step * n..(step + 1) * n)
    }
}

/// The detector's statistics on one trajectory: what thresholds are calibrated on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NominalStatistics {
    /// Largest windowed RMSE (`None` if the trajectory is shorter than warm-up plus one window).
    pub max_window_rmse: Option<f64>,
    /// Largest likelihood-ratio CUSUM of a fault observer against the nominal one (`None`
    /// without fault observers running from the first step, or within the warm-up).
    #[serde(default)]
    pub max_likelihood_cusum: Option<f64>,
    /// Whole-trajectory RMSE (the paper's statistic).
    pub trajectory_rmse: f64,
    /// Mean `‖y_k‖²` after the warm-up (the healthy baseline `μ₀` of the onset estimate).
    pub mean_squared_innovation: f64,
}

/// The bank's verdict on one trajectory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Diagnosis {
    /// The observers' modes (the order of every per-observer vector below).
    pub modes: Vec<Mode>,
    /// Residual RMSE of every observer over the whole trajectory (`inf` if it diverged).
    pub rmse: Vec<f64>,
    /// The statistic the decision compares ([`ScoreConfig`]; equal to `rmse` by default).
    pub score: Vec<f64>,
    /// The decision: index into `modes`, by the configured [`DecisionRule`].
    pub predicted: usize,
    /// Index of the lowest score over all observers.
    pub argmin: usize,
    /// Index of the lowest score among [`Mode::Stuck`] observers.
    pub best_stuck: Option<usize>,
    /// Index of the lowest score among [`Mode::StuckAugmented`] observers.
    pub best_augmented: Option<usize>,
    /// Whether the nominal observer detected a fault.
    pub detected: bool,
    /// Step of the detection.
    pub detection_step: Option<usize>,
    /// Estimated first faulty step (where the stuck observers start holding).
    pub onset_estimate: Option<usize>,
    /// Step of the isolation decision: the online rule's, or the last step when that never fired.
    pub isolation_step: Option<usize>,
    /// Mode named at `isolation_step` (lowest RMSE since the onset estimate among fault modes).
    pub isolated_mode: Option<usize>,
    /// Final MMAE mode probabilities.
    pub probabilities: Vec<f64>,
    /// MMAE probabilities after every step (only with `mmae.record_history`).
    pub probability_history: Option<Vec<Vec<f64>>>,
    /// Per observer, the value its stuck input was held at (plain stuck observers only).
    pub hold_values: Vec<Option<f64>>,
    /// Per observer, the step where it failed numerically, if it did.
    pub diverged: Vec<Option<usize>>,
    /// Per observer, why it failed numerically (the filter's error), if it did.
    #[serde(default)]
    pub failures: Vec<Option<String>>,
    /// The nominal observer's statistics (for calibration).
    pub nominal: NominalStatistics,
    /// Number of steps.
    pub steps: usize,
    /// Per-step records (only with `trace = true`).
    pub trace: Option<Trace>,
    /// Per observer, the mean `‖y‖²` of each `score_window`-step window: enough to score the
    /// observers with another trim fraction ([`Diagnosis::scores_with`]) without rerunning the
    /// bank.
    #[serde(default)]
    pub window_means: Vec<Vec<f64>>,
    /// The window length of `window_means` (the bank's `score.window`).
    #[serde(default)]
    pub score_window: usize,
    /// The bank's price per observer on its log score (the bank's `prices`; empty: none), which
    /// [`DecisionRule::PricedArgmin`] adds.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub prices: Vec<f64>,
    /// Per observer, the summed clipped evidence of its movements under the bank's
    /// [`OffsetGate`](crate::OffsetGate) (offset observers only; empty without a gate): an
    /// observer whose evidence is not positive scores `+inf`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub offset_evidence: Vec<Option<f64>>,
    /// Per observer, what the data of each of its movements said on its offset (offset
    /// observers only, the uninformative movements left out; empty without a gate): enough to
    /// judge the evidence under another gate ([`Diagnosis::regate`]) without rerunning the bank.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub offset_movements: Vec<Vec<MovementData>>,
    /// Per observer, the RMSE of every candidate onset of its [`OnsetProfile`] refinement
    /// (empty for an observer that was not refined; empty altogether when none was).
    ///
    /// [`OnsetProfile`]: crate::OnsetProfile
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub profile_rmse: Vec<Vec<f64>>,
    /// Per observer, the window means of every candidate onset, as `profile_rmse`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub profile_window_means: Vec<Vec<Vec<f64>>>,
}

impl Diagnosis {
    /// The observers' scores under `score`, from the recorded window means: equal, bit for bit,
    /// to the `score` the bank would have given with that configuration. Fails when `score`
    /// asks for another window than the bank ran with, or is invalid.
    ///
    /// An observer whose onset was refined ([`OnsetProfile`](crate::OnsetProfile)) scores as
    /// its best candidate under `score`, as the bank configured with `score` would have chosen.
    pub fn scores_with(&self, score: &ScoreConfig) -> Result<Vec<f64>, FilterError> {
        score.check()?;
        let refined = |i: usize| self.profile_rmse.get(i).filter(|c| !c.is_empty());
        let best = |values: &mut dyn Iterator<Item = f64>| {
            // The first of the lowest, as the bank picks its candidate.
            values
                .reduce(|b, v| if nan_as_inf(v) < nan_as_inf(b) { v } else { b })
                .unwrap_or(f64::NAN)
        };
        if score.trim_fraction == 0.0 {
            // The untrimmed score is the whole-trajectory RMSE, computed the same way.
            let mut scores: Vec<f64> = (0..self.rmse.len())
                .map(|i| match refined(i) {
                    Some(c) => best(&mut c.iter().copied()),
                    None => self.rmse[i],
                })
                .collect();
            gate_scores(&mut scores, &self.offset_evidence);
            return Ok(scores);
        }
        if score.window != self.score_window || self.window_means.len() != self.modes.len() {
            return Err(FilterError::config(
                "score.window",
                format!(
                    "{}: this diagnosis recorded windows of {} steps for {} of {} observers",
                    score.window,
                    self.score_window,
                    self.window_means.len(),
                    self.modes.len()
                ),
            ));
        }
        let mut scores: Vec<f64> = self
            .window_means
            .iter()
            .enumerate()
            .map(|(i, means)| match self.profile_window_means.get(i) {
                Some(c) if !c.is_empty() => best(&mut c.iter().map(|m| score.trimmed(m.clone()))),
                _ => score.trimmed(means.clone()),
            })
            .collect();
        gate_scores(&mut scores, &self.offset_evidence);
        Ok(scores)
    }

    /// Judges the offset observers' evidence under `gate` instead of the bank's (the bank must
    /// have run with a gate, which recorded the movements): `offset_evidence` becomes what a bank
    /// configured with `gate` would have recorded, so [`scores_with`](Self::scores_with) scores
    /// as that bank would. The bank's own verdict (`score`, `predicted`) is left as it was.
    pub fn regate(&mut self, gate: &OffsetGate) {
        if !self.offset_movements.is_empty() {
            self.offset_evidence = offset_evidence(gate, &self.modes, &self.offset_movements);
        }
    }

    /// Whether observer `index`'s decision has no number behind it: the observer failed
    /// numerically (a non-finite prediction or Jacobian from the model, a covariance no longer
    /// positive definite) or its score is not finite. When this holds for the predicted
    /// observer, every observer the rule could pick failed, or the rule fell back to the
    /// nominal mode although the nominal observer itself failed: the label is not a diagnosis.
    pub fn is_unsupported(&self, index: usize) -> bool {
        let diverged = self.diverged.get(index).is_some_and(Option::is_some);
        let finite = self.score.get(index).is_some_and(|s| s.is_finite());
        diverged || !finite
    }

    /// Whether the predicted label has no number behind it ([`Diagnosis::is_unsupported`]).
    pub fn is_undecided(&self) -> bool {
        self.is_unsupported(self.predicted)
    }

    /// The observers that failed numerically: mode, step, and why (the filter's error).
    pub fn failed_observers(&self) -> impl Iterator<Item = (Mode, usize, &str)> + '_ {
        self.modes
            .iter()
            .zip(&self.diverged)
            .enumerate()
            .filter_map(|(i, (&m, &d))| {
                let why = self.failures.get(i).and_then(|f| f.as_deref());
                Some((m, d?, why.unwrap_or("failed")))
            })
    }

    /// The predicted mode (`None` only for an inconsistent hand-made diagnosis).
    pub fn predicted_mode(&self) -> Option<Mode> {
        self.modes.get(self.predicted).copied()
    }

    /// The observer `rule` picks from this verdict's scores, detection and probabilities;
    /// `predicted` is this under the configured rule, so other rules can be compared on the same
    /// verdict without rerunning the bank.
    pub fn decide(&self, rule: DecisionRule) -> usize {
        self.decide_scored(&self.score, rule)
    }

    /// The observer `rule` picks when the observers are compared by `score` (one per observer,
    /// e.g. from [`Diagnosis::scores_with`]) instead of the recorded scores.
    pub fn decide_scored(&self, score: &[f64], rule: DecisionRule) -> usize {
        let nominal = self
            .modes
            .iter()
            .position(|&m| m == Mode::Nominal)
            .unwrap_or(0);
        match rule {
            DecisionRule::Threshold if self.detected => {
                argmin_by(score, |i| self.modes.get(i).is_some_and(|m| m.is_fault()))
                    .unwrap_or(nominal)
            }
            DecisionRule::Threshold => nominal,
            DecisionRule::ArgminAll => argmin_by(score, |_| true).unwrap_or(nominal),
            DecisionRule::PricedArgmin => priced_argmin(score, &self.prices).unwrap_or(nominal),
            DecisionRule::MaxProbability => argmin_by(
                &self.probabilities.iter().map(|p| -p).collect::<Vec<_>>(),
                |_| true,
            )
            .unwrap_or(nominal),
        }
    }
}

/// The observer with the lowest priced log score `ln score_i + prices[i]` (a missing price
/// counts 0), among those with a finite positive score; the first one on a tie, `None` when
/// there is none.
pub fn priced_argmin(score: &[f64], prices: &[f64]) -> Option<usize> {
    let mut best: Option<(usize, f64)> = None;
    for (i, &s) in score.iter().enumerate() {
        if !(s.is_finite() && s > 0.0) {
            continue;
        }
        let v = s.ln() + prices.get(i).copied().unwrap_or(0.0);
        if best.is_none_or(|(_, b)| v < b) {
            best = Some((i, v));
        }
    }
    best.map(|(i, _)| i)
}

/// Per observer, the clipped evidence summed over its movements under `gate` (offset
/// observers only).
pub(crate) fn offset_evidence(
    gate: &OffsetGate,
    modes: &[Mode],
    movements: &[Vec<MovementData>],
) -> Vec<Option<f64>> {
    modes
        .iter()
        .zip(movements)
        .map(|(mode, moves)| {
            mode.offset_input()
                .map(|input| moves.iter().fold(0.0, |e, &d| e + gate.term(d, input)))
        })
        .collect()
}

/// `+inf` for the score of every observer whose gate evidence is not positive (see
/// [`OffsetGate`](crate::OffsetGate)); `evidence` may be empty (no gate).
pub(super) fn gate_scores(score: &mut [f64], evidence: &[Option<f64>]) {
    for (s, e) in score.iter_mut().zip(evidence) {
        if e.is_some_and(|e| e.is_nan() || e <= 0.0) {
            *s = f64::INFINITY;
        }
    }
}

/// The index of the smallest of `values` that `keep` accepts, NaN counting as `inf`; the first
/// one on a tie.
pub(super) fn argmin_by(values: &[f64], keep: impl Fn(usize) -> bool) -> Option<usize> {
    let mut best: Option<(usize, f64)> = None;
    for (i, &v) in values.iter().enumerate() {
        if !keep(i) {
            continue;
        }
        let v = nan_as_inf(v);
        if best.is_none_or(|(_, b)| v < b) {
            best = Some((i, v));
        }
    }
    best.map(|(i, _)| i)
}

/// `inf` for NaN, else `v`.
pub(super) fn nan_as_inf(v: f64) -> f64 {
    if v.is_nan() { f64::INFINITY } else { v }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn argmin_skips_nan_and_filters() {
        let v = [f64::NAN, 3.0, 1.0, 1.0, f64::INFINITY];
        assert_eq!(argmin_by(&v, |_| true), Some(2));
        assert_eq!(argmin_by(&v, |i| i != 2), Some(3));
        assert_eq!(argmin_by(&v, |i| i == 0 || i == 4), Some(0));
        assert_eq!(argmin_by(&v, |_| false), None);
    }
}
