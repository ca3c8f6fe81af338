//! The multi-observer diagnosis bank of the paper's Sect. 3.1, run on a whole trajectory.
//!
//! One EKF per [`Mode`], all sharing one [`DynamicsModel`]. The nominal observer runs first and
//! feeds the [`ResidualDetector`]: a detection gives the onset estimate `τ`, and every
//! [`Mode::Stuck`] observer runs the trajectory with its input held from `τ` on (before `τ` it is
//! bit-for-bit the nominal observer, so it starts from the nominal observer's kept estimate at `τ`
//! instead of recomputing those steps). [`Mode::StuckAugmented`] observers estimate the stuck value
//! as an extra state from the first step and need no onset. Each observer's residual RMSE is
//! `sqrt(mean_k ‖z_k − h(x̂_{k|k-1})‖²)` over the whole trajectory (innovations, so that a wrong
//! mode cannot hide behind the correction step); the [`DecisionRule`] turns them into a decision.
//! The online variant is [`OnlineBank`](crate::OnlineBank); both share the code below and reach
//! the same decision on the same data.
//!
//! Observers due at the same step (the stuck ones after `τ`, the nominal and augmented ones) have
//! their model transitions computed in one [`DynamicsModel::transition_jacobian_batch`] call when
//! the model offers one; the results are bit-for-bit those of stepping them one at a time.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::batch::{Recorder, Replay, Slot, run_batch};
use crate::detect::{Detection, DetectionConfig, DetectionStatistic, ResidualDetector};
use crate::ekf::{EkfConfig, EkfCore, NoiseMatrices};
use crate::error::FilterError;
use crate::mmae::{MmaeConfig, ModeProbabilities};
use crate::model::{DynamicsModel, ModelDims};
use crate::modes::{Adapter, AugmentedScratch, HoldValue, Mode};

/// How the bank turns the observers' residuals into a decision.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DecisionRule {
    /// The paper's rule: if the nominal observer detected a fault (windowed detector, or the
    /// trajectory RMSE criterion when configured), the fault mode with the lowest RMSE; else
    /// nominal.
    #[default]
    Threshold,
    /// The lowest RMSE over all observers, nominal included.
    ArgminAll,
    /// The highest final MMAE probability.
    MaxProbability,
}

/// Where the plain [`Mode::Stuck`] observers' onset `τ` (the first held step) comes from.
///
/// In TOML: `"detection"`, `"end_of_run"`, `"likelihood_change_point"` or
/// `"per_observer_change_point"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OnsetSource {
    /// The detector's alarm: its onset estimate, or step 0 when nothing fired (and the
    /// end-of-trajectory criterion, when configured, dates the faults it declares).
    #[default]
    Detection,
    /// Every trajectory: the CUSUM of the nominal observer's squared innovations run at the end
    /// with the whole-trajectory RMSE as the level (see
    /// [`ResidualDetector::force_detection`](crate::ResidualDetector::force_detection)),
    /// whether or not a fault is declared.
    EndOfRun,
    /// Every trajectory: the maximum-likelihood change point of the clipped likelihood ratios
    /// (see [`ResidualDetector::change_point`](crate::ResidualDetector::change_point)) of one
    /// *onset observer* per stuck mode: a [`Mode::StuckAugmented`] observer of the same input
    /// that runs from the first step and serves the detector only. The onset observers appear
    /// in no score, probability or decision of the diagnosis. Every stuck observer holds from
    /// the change point of the onset observer with the largest evidence.
    LikelihoodChangePoint,
    /// As [`LikelihoodChangePoint`](Self::LikelihoodChangePoint), but each stuck observer holds
    /// from the change point of *its own* motor's onset observer: the onset is estimated under
    /// each hypothesis before the hypotheses are compared (a generalized likelihood ratio), so
    /// a wrong motor's strong evidence cannot misdate the right motor's observer. The reported
    /// onset is that of the best-scoring stuck observer.
    PerObserverChangePoint,
}

impl OnsetSource {
    /// Whether the onset comes from hidden onset observers (a likelihood change point).
    pub fn uses_onset_observers(self) -> bool {
        matches!(
            self,
            OnsetSource::LikelihoodChangePoint | OnsetSource::PerObserverChangePoint
        )
    }
}

/// The statistic the observers are compared by.
///
/// The innovations are cut into consecutive windows of `window` steps; the score of an observer
/// is `sqrt(mean ‖y‖²)` over the windows that remain after dropping the `trim_fraction` of its
/// windows with the largest mean. With `trim_fraction = 0` it is the paper's RMSE over the whole
/// trajectory. Trimming makes the comparison robust to short stretches where every mode is wrong
/// (a command logged late, a sensor dropout), while a stuck motor, which persists from its onset
/// to the end, still separates the modes over most windows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScoreConfig {
    /// Window length in steps (default: `25`).
    pub window: usize,
    /// Fraction of each observer's worst windows left out, in `[0, 0.9]` (default: `0.0`).
    pub trim_fraction: f64,
}

impl Default for ScoreConfig {
    fn default() -> Self {
        ScoreConfig {
            window: 25,
            trim_fraction: 0.0,
        }
    }
}

impl ScoreConfig {
    /// Validates the settings; errors name the field.
    pub fn check(&self) -> Result<(), FilterError> {
        if self.window == 0 {
            return Err(FilterError::config(
                "score.window",
                "must be at least 1 step",
            ));
        }
        let t = self.trim_fraction;
        if !(0.0..=0.9).contains(&t) {
            return Err(FilterError::config(
                "score.trim_fraction",
                format!("must be in [0, 0.9], got {t}"),
            ));
        }
        Ok(())
    }

    /// The score of one observer from its squared innovation norms.
    pub fn score(&self, squared_norms: &[f64]) -> f64 {
        if squared_norms.is_empty() {
            return f64::NAN;
        }
        if self.trim_fraction == 0.0 {
            return (squared_norms.iter().sum::<f64>() / squared_norms.len() as f64).sqrt();
        }
        self.trimmed(self.window_means(squared_norms))
    }

    /// The mean of `squared_norms` over each consecutive window of `window` steps (the last one
    /// may be shorter).
    pub fn window_means(&self, squared_norms: &[f64]) -> Vec<f64> {
        squared_norms
            .chunks(self.window.max(1))
            .map(|w| w.iter().sum::<f64>() / w.len() as f64)
            .collect()
    }

    /// The trimmed score from the window means.
    fn trimmed(&self, mut means: Vec<f64>) -> f64 {
        if means.is_empty() {
            return f64::NAN;
        }
        // NaN or inf (a diverged observer) sorts last and is never trimmed away unless all are.
        means.sort_by(f64::total_cmp);
        let keep = ((means.len() as f64) * (1.0 - self.trim_fraction)).ceil() as usize;
        let kept = &means[..keep.clamp(1, means.len())];
        (kept.iter().sum::<f64>() / kept.len() as f64).sqrt()
    }
}

/// The extra state of [`Mode::StuckAugmented`] observers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AugmentedConfig {
    /// Per-step random-walk variance of the held value `θ` (its entry of `Q`)
    /// (default: `1e-6`).
    pub random_walk_variance: f64,
    /// Initial variance of `θ` (its entry of `P_0`); `θ_0` is the first command, or the state
    /// component named by the input's [`HoldValue::Estimate`] (default: `1e-2`).
    pub initial_variance: f64,
    /// Per-step random-walk variance of the offset `θ` of [`Mode::OffsetAugmented`] observers
    /// (default: `1e-5`).
    pub offset_random_walk_variance: f64,
    /// Initial variance of the offset (it starts at 0) (default: `1e-2`).
    pub offset_initial_variance: f64,
}

impl Default for AugmentedConfig {
    fn default() -> Self {
        AugmentedConfig {
            random_walk_variance: 1e-6,
            initial_variance: 1e-2,
            offset_random_walk_variance: 1e-5,
            offset_initial_variance: 1e-2,
        }
    }
}

/// When an online bank names the failing mode before the end of the trajectory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IsolationConfig {
    /// Relative margin: the best fault observer's RMSE since the onset estimate must be at most
    /// `(1 − margin)` times the second best, in `[0, 1)` (default: `0.1`).
    pub margin: f64,
    /// For this many consecutive steps after the detection, with the same best mode
    /// (default: `25`).
    pub consecutive: usize,
}

impl Default for IsolationConfig {
    fn default() -> Self {
        IsolationConfig {
            margin: 0.1,
            consecutive: 25,
        }
    }
}

/// Configuration of a diagnosis bank (batch and online).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BankConfig {
    /// `Q`, `R`, `P_0` and Jacobians of every observer (default: see [`EkfConfig`]).
    pub ekf: EkfConfig,
    /// The observers, in report order; exactly one [`Mode::Nominal`]. Empty means nominal plus one
    /// [`Mode::Stuck`] per input (default: `[]`).
    pub modes: Vec<Mode>,
    /// Per input, where its held value comes from; empty means [`HoldValue::Command`] for every
    /// input (default: `[]`).
    pub hold_values: Vec<HoldValue>,
    /// Augmented observers' extra state (default: see [`AugmentedConfig`]).
    pub augmented: AugmentedConfig,
    /// The nominal observer's detector (default: see [`DetectionConfig`]).
    pub detection: DetectionConfig,
    /// Where the plain stuck observers' onset comes from (default: `"detection"`).
    pub onset: OnsetSource,
    /// Early isolation in online mode (default: see [`IsolationConfig`]).
    pub isolation: IsolationConfig,
    /// Decision rule (default: `"threshold"`).
    pub decision: DecisionRule,
    /// The statistic observers are compared by (default: the whole-trajectory RMSE).
    pub score: ScoreConfig,
    /// Mode probabilities (default: see [`MmaeConfig`]).
    pub mmae: MmaeConfig,
    /// Record per-step traces of every observer in the diagnosis (default: `false`).
    pub trace: bool,
}

/// A [`BankConfig`] checked against a model's dimensions, with its defaults resolved.
#[derive(Debug, Clone, PartialEq)]
pub struct ValidatedBankConfig {
    dims: ModelDims,
    modes: Vec<Mode>,
    nominal: usize,
    hold: Vec<HoldValue>,
    noise: NoiseMatrices,
    raw: BankConfig,
}

impl ValidatedBankConfig {
    /// The observers' modes, in report order.
    pub fn modes(&self) -> &[Mode] {
        &self.modes
    }
    /// Index of the nominal observer.
    pub fn nominal_index(&self) -> usize {
        self.nominal
    }
    /// The hold-value source of every input.
    pub fn hold_values(&self) -> &[HoldValue] {
        &self.hold
    }
    /// The model dimensions it was checked against.
    pub fn dims(&self) -> ModelDims {
        self.dims
    }
    /// The configuration as given.
    pub fn config(&self) -> &BankConfig {
        &self.raw
    }
}

impl BankConfig {
    /// Nominal plus one [`Mode::Stuck`] per input.
    pub fn standard_modes(inputs: usize) -> Vec<Mode> {
        std::iter::once(Mode::Nominal)
            .chain((0..inputs).map(|input| Mode::Stuck { input }))
            .collect()
    }

    /// Nominal plus one [`Mode::StuckAugmented`] per input.
    pub fn augmented_modes(inputs: usize) -> Vec<Mode> {
        std::iter::once(Mode::Nominal)
            .chain((0..inputs).map(|input| Mode::StuckAugmented { input }))
            .collect()
    }

    /// Validates everything against the model dimensions; errors name the field.
    pub fn check(&self, dims: ModelDims) -> Result<ValidatedBankConfig, FilterError> {
        let noise = self.ekf.check(dims).map_err(|e| e.in_section("ekf"))?;
        self.score.check()?;
        let modes = if self.modes.is_empty() {
            Self::standard_modes(dims.input)
        } else {
            self.modes.clone()
        };
        let nominals: Vec<usize> = (0..modes.len())
            .filter(|&i| modes[i] == Mode::Nominal)
            .collect();
        let nominal = match nominals[..] {
            [i] => i,
            _ => {
                return Err(FilterError::config(
                    "modes",
                    format!(
                        "needs exactly one \"nominal\" observer, found {}",
                        nominals.len()
                    ),
                ));
            }
        };
        for (i, mode) in modes.iter().enumerate() {
            if let Some(input) = mode.stuck_input().or(mode.offset_input())
                && input >= dims.input
            {
                return Err(FilterError::config(
                    format!("modes[{i}]"),
                    format!(
                        "input {input} does not exist (the model has {})",
                        dims.input
                    ),
                ));
            }
            if modes[..i].contains(mode) {
                return Err(FilterError::config(
                    format!("modes[{i}]"),
                    format!("{mode} appears twice"),
                ));
            }
        }
        let hold = if self.hold_values.is_empty() {
            vec![HoldValue::Command; dims.input]
        } else if self.hold_values.len() != dims.input {
            return Err(FilterError::config(
                "hold_values",
                format!(
                    "has {} entries, the model has {} inputs",
                    self.hold_values.len(),
                    dims.input
                ),
            ));
        } else {
            self.hold_values.clone()
        };
        for (i, h) in hold.iter().enumerate() {
            if let HoldValue::Estimate(j) = *h
                && j >= dims.state
            {
                return Err(FilterError::config(
                    format!("hold_values[{i}]"),
                    format!("state {j} does not exist (the model has {})", dims.state),
                ));
            }
        }
        let a = &self.augmented;
        for (field, v) in [
            ("augmented.random_walk_variance", a.random_walk_variance),
            ("augmented.initial_variance", a.initial_variance),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(FilterError::config(
                    field,
                    format!("must be finite and ≥ 0, got {v}"),
                ));
            }
        }
        self.detection
            .check()
            .map_err(|e| e.in_section("detection"))?;
        let plain_stuck = modes.iter().any(|m| matches!(m, Mode::Stuck { .. }));
        if self.onset.uses_onset_observers() && !plain_stuck {
            return Err(FilterError::config(
                "onset",
                "a change point dates the plain stuck observers, and there is no stuck mode",
            ));
        }
        // Augmented observers (and onset observers) are the fault observers that run from the
        // first step.
        if self.detection.statistic == DetectionStatistic::LikelihoodRatio
            && !modes.iter().any(Mode::is_augmented)
            && !self.onset.uses_onset_observers()
        {
            return Err(FilterError::config(
                "detection.statistic",
                "\"likelihood_ratio\" needs a fault observer that runs from the first step \
                 (a stuck_augmented or offset_augmented mode, or onset = \"likelihood_change_point\")",
            ));
        }
        let iso = &self.isolation;
        if !(iso.margin >= 0.0 && iso.margin < 1.0) {
            return Err(FilterError::config(
                "isolation.margin",
                format!("must be in [0, 1), got {}", iso.margin),
            ));
        }
        if iso.consecutive == 0 {
            return Err(FilterError::config(
                "isolation.consecutive",
                "must be at least 1",
            ));
        }
        self.mmae
            .check(modes.len())
            .map_err(|e| e.in_section("mmae"))?;
        Ok(ValidatedBankConfig {
            dims,
            modes,
            nominal,
            hold,
            noise,
            raw: self.clone(),
        })
    }
}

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
    /// (see [`detect`](crate::detect)); empty for the observers that do not run from the first
    /// step (the nominal one, plain stuck ones).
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
}

impl Diagnosis {
    /// The observers' scores under `score`, from the recorded window means: equal, bit for bit,
    /// to the `score` the bank would have given with that configuration. Fails when `score`
    /// asks for another window than the bank ran with, or is invalid.
    pub fn scores_with(&self, score: &ScoreConfig) -> Result<Vec<f64>, FilterError> {
        score.check()?;
        if score.trim_fraction == 0.0 {
            // The untrimmed score is the whole-trajectory RMSE, computed the same way.
            return Ok(self.rmse.clone());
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
        Ok(self
            .window_means
            .iter()
            .map(|means| score.trimmed(means.clone()))
            .collect())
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
            DecisionRule::MaxProbability => argmin_by(
                &self.probabilities.iter().map(|p| -p).collect::<Vec<_>>(),
                |_| true,
            )
            .unwrap_or(nominal),
        }
    }
}

pub(crate) struct Observer<Mem> {
    pub(crate) mode: Mode,
    core: EkfCore<Mem>,
    p0: DMatrix<f64>,
    pub(crate) sq: Vec<f64>,
    pub(crate) ll: Vec<f64>,
    trace_s: f64,
    diverged: Option<usize>,
    /// Why the observer failed, when `diverged` is set.
    failure: Option<String>,
    /// First held step of a plain stuck observer; `usize::MAX` while not scheduled.
    onset: usize,
    hold: Option<f64>,
    trace_z: Vec<f64>,
    trace_x: Vec<f64>,
}

/// Running since-onset residual sums of the fault observers and the consecutive-steps rule.
#[derive(Debug, Clone, Default)]
pub(crate) struct IsolationTracker {
    sums: Vec<f64>,
    best: Option<usize>,
    count: usize,
    pub(crate) result: Option<(usize, usize)>,
}

impl IsolationTracker {
    fn reset(&mut self) {
        self.sums.clear();
        self.best = None;
        self.count = 0;
        self.result = None;
    }

    /// Sums of `‖y‖²` over `onset..=upto` for every fault observer (NaN for the nominal one).
    pub(crate) fn init<Mem>(&mut self, obs: &[Observer<Mem>], onset: usize, upto: usize) {
        self.reset();
        for o in obs {
            self.sums.push(if o.mode.is_fault() {
                o.sq[onset..=upto].iter().sum()
            } else {
                f64::NAN
            });
        }
    }

    /// Adds step `k` and applies the rule; returns `(step, mode)` when it isolates.
    pub(crate) fn update<Mem>(
        &mut self,
        obs: &[Observer<Mem>],
        k: usize,
        cfg: &IsolationConfig,
    ) -> Option<(usize, usize)> {
        if self.result.is_some() {
            return self.result;
        }
        let mut best: Option<usize> = None;
        let mut second = f64::INFINITY;
        for (i, o) in obs.iter().enumerate() {
            if !o.mode.is_fault() {
                continue;
            }
            self.sums[i] += o.sq[k];
            let s = nan_as_inf(self.sums[i]);
            match best {
                Some(b) if s >= nan_as_inf(self.sums[b]) => second = second.min(s),
                Some(b) => {
                    second = nan_as_inf(self.sums[b]);
                    best = Some(i);
                }
                None => best = Some(i),
            }
        }
        let factor = (1.0 - cfg.margin) * (1.0 - cfg.margin);
        let clear = best.filter(|&b| {
            let s = self.sums[b];
            s.is_finite() && s <= factor * second
        });
        match clear {
            Some(b) if self.best == Some(b) => self.count += 1,
            Some(b) => {
                self.best = Some(b);
                self.count = 1;
            }
            None => {
                self.best = None;
                self.count = 0;
            }
        }
        if self.count >= cfg.consecutive {
            self.result = self.best.map(|b| (k, b));
        }
        self.result
    }
}

/// Everything a batch or online bank needs, with all buffers allocated once.
pub(crate) struct Engine<M: DynamicsModel> {
    pub(crate) model: M,
    pub(crate) cfg: ValidatedBankConfig,
    pub(crate) obs: Vec<Observer<M::Memory>>,
    pub(crate) detector: ResidualDetector,
    pub(crate) tracker: IsolationTracker,
    u_buf: Vec<f64>,
    aug: AugmentedScratch,
    x0: Vec<f64>,
    x0_aug: Vec<f64>,
    ll_row: Vec<f64>,
    /// The fault observers that run from the first step (the likelihood-ratio detector's), and
    /// their ratios of the current step.
    from_start: Vec<usize>,
    ratios: Vec<f64>,
    window_trace: Vec<Option<f64>>,
    /// Per observer in `from_start`, its likelihood-ratio CUSUM after each step (traces only).
    cusum_trace: Vec<Vec<f64>>,
    pub(crate) steps: usize,
    /// The reported observers `obs[..visible]` (those of the configured modes); the rest are
    /// onset observers.
    pub(crate) visible: usize,
    /// The onset the plain stuck observers held from, when it did not come from an alarm (an
    /// [`OnsetSource`] other than `detection`, or a given onset).
    stuck_onset: Option<usize>,
    /// Per observer, its batched transition of the coming step.
    slots: Vec<Slot<M::Memory>>,
    /// Whether to batch the observers' transitions: exact Jacobians are configured and the model
    /// has not declined a batch.
    batching: bool,
    /// Outputs of a recording call (never read).
    rec_x: Vec<f64>,
    rec_dx: DMatrix<f64>,
    /// The nominal observer's estimates after each step (`x̂`, `P`, memory), kept when the bank
    /// has plain stuck observers: before its onset a stuck observer is the nominal one, so it
    /// starts from here at its onset instead of recomputing the steps before.
    history: NominalHistory<M::Memory>,
}

/// The nominal observer's estimates after steps `0..len`, in reused buffers.
struct NominalHistory<Mem> {
    keep: bool,
    len: usize,
    x: Vec<f64>,
    cov: Vec<f64>,
    memory: Vec<Mem>,
}

impl<Mem: Clone> NominalHistory<Mem> {
    fn push(&mut self, core: &EkfCore<Mem>) {
        let (n, k) = (core.state().len(), self.len);
        let x = core.state();
        let cov = core.covariance().as_slice();
        if self.x.len() < (k + 1) * n {
            self.x.resize((k + 1) * n, 0.0);
            self.cov.resize((k + 1) * n * n, 0.0);
        }
        self.x[k * n..(k + 1) * n].copy_from_slice(x);
        self.cov[k * n * n..(k + 1) * n * n].copy_from_slice(cov);
        match self.memory.get_mut(k) {
            Some(m) => m.clone_from(core.memory()),
            None => self.memory.push(core.memory().clone()),
        }
        self.len += 1;
    }
}

fn argmin_by(values: &[f64], keep: impl Fn(usize) -> bool) -> Option<usize> {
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

fn nan_as_inf(v: f64) -> f64 {
    if v.is_nan() { f64::INFINITY } else { v }
}

pub(crate) fn check_sample(
    what: &'static str,
    v: &[f64],
    expected: usize,
) -> Result<(), FilterError> {
    if v.len() != expected {
        return Err(FilterError::DimensionMismatch {
            what,
            expected,
            found: v.len(),
        });
    }
    if let Some((index, &value)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        return Err(FilterError::InvalidValue { what, index, value });
    }
    Ok(())
}

impl<M: DynamicsModel> Engine<M> {
    pub(crate) fn new(model: M, cfg: ValidatedBankConfig) -> Result<Self, FilterError> {
        let dims = ModelDims::of(&model);
        if dims != cfg.dims {
            return Err(FilterError::config(
                "modes",
                format!(
                    "configuration was checked for dimensions {:?}, the model has {dims:?}",
                    cfg.dims
                ),
            ));
        }
        let (n, m, p) = (dims.state, dims.input, dims.measurement);
        let raw = &cfg.raw;
        // The onset observers of a likelihood change point follow the reported ones.
        let mut all_modes = cfg.modes.clone();
        if raw.onset.uses_onset_observers() {
            all_modes.extend(
                cfg.modes
                    .iter()
                    .filter_map(|m| match *m {
                        Mode::Stuck { input } => Some(Mode::StuckAugmented { input }),
                        _ => None,
                    })
                    .filter(|m| !cfg.modes.contains(m)),
            );
        }
        let mut obs = Vec::with_capacity(all_modes.len());
        for &mode in &all_modes {
            let (q, p0) = if mode.is_augmented() {
                let (walk, initial) = if mode.offset_input().is_some() {
                    (
                        raw.augmented.offset_random_walk_variance,
                        raw.augmented.offset_initial_variance,
                    )
                } else {
                    (
                        raw.augmented.random_walk_variance,
                        raw.augmented.initial_variance,
                    )
                };
                let mut q = DMatrix::zeros(n + 1, n + 1);
                q.view_mut((0, 0), (n, n)).copy_from(&cfg.noise.process);
                q[(n, n)] = walk;
                let mut p0 = DMatrix::zeros(n + 1, n + 1);
                p0.view_mut((0, 0), (n, n)).copy_from(&cfg.noise.initial);
                p0[(n, n)] = initial;
                (q, p0)
            } else {
                (cfg.noise.process.clone(), cfg.noise.initial.clone())
            };
            let dim = q.nrows();
            let core = EkfCore::from_parts(
                &vec![0.0; dim],
                p0.clone(),
                q,
                cfg.noise.measurement.clone(),
                m,
                raw.ekf.jacobian.clone(),
                model.initial_memory(),
            )?;
            obs.push(Observer {
                mode,
                core,
                p0,
                sq: Vec::new(),
                ll: Vec::new(),
                trace_s: f64::NAN,
                diverged: None,
                failure: None,
                onset: usize::MAX,
                hold: None,
                trace_z: Vec::new(),
                trace_x: Vec::new(),
            });
        }
        let detector = ResidualDetector::new(&raw.detection)?;
        let modes = cfg.modes.len();
        let from_start: Vec<usize> = (0..all_modes.len())
            .filter(|&i| all_modes[i].is_augmented())
            .collect();
        Ok(Engine {
            model,
            obs,
            detector,
            tracker: IsolationTracker::default(),
            u_buf: vec![0.0; m],
            aug: AugmentedScratch::new(n, m, p),
            x0: vec![0.0; n],
            x0_aug: vec![0.0; n + 1],
            ll_row: vec![0.0; modes],
            ratios: vec![0.0; from_start.len()],
            cusum_trace: vec![Vec::new(); from_start.len()],
            from_start,
            window_trace: Vec::new(),
            steps: 0,
            slots: (0..all_modes.len()).map(|_| Slot::new(n, m)).collect(),
            visible: modes,
            stuck_onset: None,
            batching: raw.ekf.jacobian.exact,
            rec_x: vec![0.0; n + 1],
            rec_dx: DMatrix::zeros(n + 1, n + 1),
            history: NominalHistory {
                keep: cfg.modes.iter().any(|m| matches!(m, Mode::Stuck { .. })),
                len: 0,
                x: Vec::new(),
                cov: Vec::new(),
                memory: Vec::new(),
            },
            cfg,
        })
    }

    pub(crate) fn dims(&self) -> ModelDims {
        self.cfg.dims
    }

    /// Starts a trajectory at `x0`.
    pub(crate) fn reset(&mut self, x0: &[f64]) -> Result<(), FilterError> {
        check_sample("initial state x0", x0, self.cfg.dims.state)?;
        let n = x0.len();
        self.x0.copy_from_slice(x0);
        self.x0_aug[..n].copy_from_slice(x0);
        for o in &mut self.obs {
            let start = if o.core.dims().0 == n {
                &self.x0[..]
            } else {
                &self.x0_aug[..]
            };
            o.core.reset(start, &o.p0, self.model.initial_memory())?;
            o.sq.clear();
            o.ll.clear();
            o.trace_z.clear();
            o.trace_x.clear();
            o.diverged = None;
            o.failure = None;
            o.hold = None;
            o.trace_s = f64::NAN;
            o.onset = if matches!(o.mode, Mode::Stuck { .. }) {
                usize::MAX
            } else {
                0
            };
        }
        self.slots.iter_mut().for_each(Slot::clear);
        self.stuck_onset = None;
        self.history.len = 0;
        self.detector.reset();
        self.tracker.reset();
        self.window_trace.clear();
        self.cusum_trace.iter_mut().for_each(Vec::clear);
        self.steps = 0;
        Ok(())
    }

    /// Observer `i`'s adapter at step `k`. Fixes the held value of a stuck observer at its onset
    /// and the initial `θ` of a stuck-augmented one; calling it again for the same step (the
    /// recording pass, then the step) gives the same adapter.
    fn adapter(&mut self, i: usize, k: usize, u: &[f64], u_prev: &[f64]) -> Adapter {
        let o = &mut self.obs[i];
        match o.mode {
            Mode::Nominal => Adapter::Plain,
            Mode::Stuck { .. } if k < o.onset => Adapter::Plain,
            Mode::Stuck { input } => {
                let value = match o.hold {
                    Some(v) if k != o.onset => v,
                    _ => match self.cfg.hold[input] {
                        HoldValue::Command => u_prev[input],
                        HoldValue::Estimate(j) => o.core.state()[j],
                    },
                };
                o.hold = Some(value);
                Adapter::Stuck { input, value }
            }
            Mode::StuckAugmented { input } => {
                if k == 0 {
                    let n = self.x0.len();
                    o.core.state_mut()[n] = match self.cfg.hold[input] {
                        HoldValue::Command => u[input],
                        HoldValue::Estimate(j) => self.x0[j],
                    };
                }
                Adapter::Augmented {
                    input,
                    offset: false,
                }
            }
            // θ starts at 0 (the state vector is zeroed past the model's state).
            Mode::OffsetAugmented { input } => Adapter::Augmented {
                input,
                offset: true,
            },
        }
    }

    /// Computes, in one batch, the transitions that the observers `include` picks (among those
    /// whose next step is `k`) will ask for at step `k`; their [`step_observer`](Self::step_observer)
    /// calls are then answered from it. Does nothing unless at least two are due and the model
    /// batches.
    fn batch_step(&mut self, k: usize, u: &[f64], u_prev: &[f64], include: impl Fn(&Mode) -> bool) {
        if !self.batching {
            return;
        }
        let due =
            |o: &Observer<M::Memory>| include(&o.mode) && o.sq.len() == k && o.diverged.is_none();
        if self.obs.iter().filter(|o| due(o)).count() < 2 {
            return;
        }
        for i in 0..self.obs.len() {
            if !due(&self.obs[i]) {
                continue;
            }
            let adapter = self.adapter(i, k, u, u_prev);
            let o = &self.obs[i];
            let dim = o.core.dims().0;
            let mut recorder = Recorder {
                inner: &self.model,
                slot: &mut self.slots[i],
            };
            let mut w = adapter.model(&mut recorder, &mut self.u_buf, &mut self.aug);
            // Computes nothing: the recorder returns `None` once it has noted the call.
            let _ = w.transition_jacobian(
                o.core.memory(),
                o.core.state(),
                u,
                &mut self.rec_x[..dim],
                &mut self.rec_dx,
                None,
            );
        }
        let memories = self.obs.iter().map(|o| o.core.memory());
        if !run_batch(&mut self.model, &mut self.slots, memories) {
            self.batching = false;
        }
    }

    /// Steps observer `i` at step `k` (which must be its next step).
    fn step_observer(&mut self, i: usize, k: usize, u: &[f64], z: &[f64], u_prev: &[f64]) {
        let trace = self.cfg.raw.trace;
        debug_assert_eq!(self.obs[i].sq.len(), k);
        let result = if self.obs[i].diverged.is_some() {
            None
        } else {
            let adapter = self.adapter(i, k, u, u_prev);
            let o = &mut self.obs[i];
            let slot = &mut self.slots[i];
            let r = if slot.ready {
                let mut replay = Replay {
                    inner: &mut self.model,
                    slot,
                };
                let mut w = adapter.model(&mut replay, &mut self.u_buf, &mut self.aug);
                o.core.step(&mut w, u, z)
            } else {
                let mut w = adapter.model(&mut self.model, &mut self.u_buf, &mut self.aug);
                o.core.step(&mut w, u, z)
            };
            self.slots[i].clear();
            match r {
                Ok(s) => Some(s),
                Err(e) => {
                    o.diverged = Some(k);
                    o.failure = Some(e.to_string());
                    None
                }
            }
        };
        let o = &mut self.obs[i];
        match result {
            Some(s) => {
                o.sq.push(s.squared_norm);
                o.ll.push(s.log_likelihood);
                o.trace_s = s.trace_s;
            }
            None => {
                o.sq.push(f64::INFINITY);
                o.ll.push(f64::NEG_INFINITY);
                o.trace_s = f64::INFINITY;
            }
        }
        if trace {
            if result.is_some() {
                o.trace_z.extend_from_slice(o.core.predicted_measurement());
                o.trace_x.extend_from_slice(o.core.state());
            } else {
                let (dim, _, p) = o.core.dims();
                o.trace_z.extend(std::iter::repeat_n(f64::NAN, p));
                o.trace_x.extend(std::iter::repeat_n(f64::NAN, dim));
            }
        }
    }

    /// Steps the nominal and augmented observers (and, if `with_stuck`, the plain stuck ones) at
    /// step `k = self.steps`, feeds the detector, returns a new detection.
    pub(crate) fn step_main(
        &mut self,
        u: &[f64],
        z: &[f64],
        u_prev: &[f64],
        with_stuck: bool,
    ) -> Option<Detection> {
        let k = self.steps;
        let include = |mode: &Mode| with_stuck || !matches!(mode, Mode::Stuck { .. });
        self.batch_step(k, u, u_prev, include);
        for i in 0..self.obs.len() {
            if include(&self.obs[i].mode) {
                self.step_observer(i, k, u, z, u_prev);
            }
        }
        let nom = &self.obs[self.cfg.nominal];
        if self.history.keep && nom.diverged.is_none() {
            self.history.push(&nom.core);
        }
        let det = self.feed_detector(k);
        if self.cfg.raw.trace {
            self.window_trace.push(self.detector.window_rmse());
            let mut g = self.detector.likelihood_cusums();
            for c in &mut self.cusum_trace {
                c.push(g.next().unwrap_or(0.0));
            }
        }
        self.steps += 1;
        det
    }

    /// Feeds step `k` of the nominal observer (and of the fault observers running from the first
    /// step, for the likelihood ratio) to the detector; returns a new detection.
    fn feed_detector(&mut self, k: usize) -> Option<Detection> {
        let nom = &self.obs[self.cfg.nominal];
        let det = self.detector.push(nom.sq[k], nom.trace_s);
        if self.from_start.is_empty() {
            return det;
        }
        let ll = nom.ll[k];
        for (r, &i) in self.ratios.iter_mut().zip(&self.from_start) {
            *r = self.obs[i].ll[k] - ll;
        }
        det.or(self.detector.push_likelihood_ratios(&self.ratios))
    }

    /// Runs every plain stuck observer `i` from step 0 through `upto` (inclusive) with its input
    /// held from `onset(i)` on.
    pub(crate) fn run_stuck<'a>(
        &mut self,
        onset: impl Fn(usize) -> usize,
        upto: usize,
        sample: impl Fn(usize) -> (&'a [f64], &'a [f64]),
    ) {
        let is_stuck = |mode: &Mode| matches!(mode, Mode::Stuck { .. });
        let mut start = upto + 1;
        for i in 0..self.obs.len() {
            if !is_stuck(&self.obs[i].mode) {
                continue;
            }
            let onset = onset(i);
            self.obs[i].onset = onset;
            if self.obs[i].sq.is_empty() {
                self.start_from_nominal(i, onset.min(upto + 1));
            }
            start = start.min(self.obs[i].sq.len());
        }
        // In lockstep, so that their transitions can be batched.
        for k in start..=upto {
            let (u, z) = sample(k);
            let (u_prev, _) = sample(k.saturating_sub(1));
            self.batch_step(k, u, u_prev, is_stuck);
            for i in 0..self.obs.len() {
                if is_stuck(&self.obs[i].mode) && self.obs[i].sq.len() == k {
                    self.step_observer(i, k, u, z, u_prev);
                }
            }
        }
    }

    /// Gives a not-yet-started stuck observer the nominal observer's records and estimate of
    /// steps `0..onset`: before its onset it computes exactly what the nominal one did.
    fn start_from_nominal(&mut self, i: usize, onset: usize) {
        let nominal = self.cfg.nominal;
        let (done, diverged, failure) = {
            let nom = &self.obs[nominal];
            (nom.sq.len(), nom.diverged, nom.failure.clone())
        };
        // Steps the history can replace: those the nominal observer has run and kept.
        let shared = match diverged {
            Some(d) if d < onset => onset.min(done),
            _ => onset.min(self.history.len),
        };
        if shared == 0 {
            return;
        }
        let (before, after) = self.obs.split_at_mut(i.max(nominal));
        let (o, nom) = if i > nominal {
            (&mut after[0], &before[nominal])
        } else {
            (&mut before[i], &after[0])
        };
        o.sq.extend_from_slice(&nom.sq[..shared]);
        o.ll.extend_from_slice(&nom.ll[..shared]);
        if self.cfg.raw.trace {
            let p = self.cfg.dims.measurement;
            let n = nom.core.dims().0;
            o.trace_z.extend_from_slice(&nom.trace_z[..shared * p]);
            o.trace_x.extend_from_slice(&nom.trace_x[..shared * n]);
        }
        match diverged {
            Some(d) if d < shared => {
                o.diverged = Some(d);
                o.failure = failure;
            }
            _ => {
                let n = nom.core.dims().0;
                let k = shared - 1;
                let h = &self.history;
                o.core.resume(
                    &h.x[k * n..(k + 1) * n],
                    &h.cov[k * n * n..(k + 1) * n * n],
                    &h.memory[k],
                    shared,
                );
            }
        }
        o.trace_s = f64::NAN;
    }

    /// Whether the plain stuck observers have been started.
    pub(crate) fn stuck_started(&self) -> bool {
        self.obs
            .iter()
            .all(|o| !matches!(o.mode, Mode::Stuck { .. }) || o.onset != usize::MAX)
    }

    /// Applies the end-of-trajectory RMSE criterion (if configured and nothing fired yet).
    pub(crate) fn end_of_trajectory_detection(&mut self) -> Option<Detection> {
        if self.detector.detection().is_some() {
            return None;
        }
        let det = &self.cfg.raw.detection;
        if det.statistic == DetectionStatistic::TrajectoryRmse {
            let level = det.threshold?;
            let rmse = self.trajectory_rmse(self.cfg.nominal);
            if rmse <= level && !rmse.is_nan() {
                return None;
            }
            let onset = self.end_onset(None);
            return self.detector.declare_at_end(onset, rmse);
        }
        let level = self.cfg.raw.detection.trajectory_threshold?;
        let rmse = self.trajectory_rmse(self.cfg.nominal);
        if rmse <= level {
            return None;
        }
        self.detector.force_detection(rmse)
    }

    /// The onset of the plain stuck observers after the last step: `known` when given, else by
    /// the configured [`OnsetSource`] (for `detection`: the alarm's estimate, or 0).
    pub(crate) fn end_onset(&self, known: Option<usize>) -> usize {
        if let Some(k) = known {
            return k;
        }
        let last = self.steps.saturating_sub(1);
        match self.cfg.raw.onset {
            OnsetSource::Detection => self.detector.detection().map_or(0, |d| d.onset_estimate),
            OnsetSource::EndOfRun => {
                let rmse = self.trajectory_rmse(self.cfg.nominal);
                self.detector.onset(last, rmse).map_or(0, |(o, _)| o)
            }
            OnsetSource::LikelihoodChangePoint | OnsetSource::PerObserverChangePoint => {
                self.detector.change_point().map_or(0, |(_, o, _)| o)
            }
        }
    }

    /// The onset of plain stuck observer `i` after the last step: its own onset observer's
    /// change point for [`OnsetSource::PerObserverChangePoint`], else `common`.
    fn observer_onset(&self, i: usize, common: usize, known: Option<usize>) -> usize {
        let Mode::Stuck { input } = self.obs[i].mode else {
            return common;
        };
        if known.is_some() || self.cfg.raw.onset != OnsetSource::PerObserverChangePoint {
            return common;
        }
        self.from_start
            .iter()
            .position(|&j| self.obs[j].mode == Mode::StuckAugmented { input })
            .and_then(|c| self.detector.change_point_of(c))
            .map_or(common, |(o, _)| o)
    }

    fn trajectory_rmse(&self, i: usize) -> f64 {
        let sq = &self.obs[i].sq;
        (sq.iter().sum::<f64>() / sq.len() as f64).sqrt()
    }

    pub(crate) fn nominal_statistics(&self) -> NominalStatistics {
        let sq = &self.obs[self.cfg.nominal].sq;
        let warm = self
            .cfg
            .raw
            .detection
            .warmup
            .min(sq.len().saturating_sub(1));
        let tail = &sq[warm..];
        NominalStatistics {
            max_window_rmse: self.detector.max_window_rmse(),
            max_likelihood_cusum: self.detector.max_likelihood_cusum(),
            trajectory_rmse: self.trajectory_rmse(self.cfg.nominal),
            mean_squared_innovation: tail.iter().sum::<f64>() / tail.len() as f64,
        }
    }

    /// Index of the lowest-RMSE fault observer.
    fn best_fault(&self, rmse: &[f64]) -> Option<usize> {
        argmin_by(rmse, |i| self.obs[i].mode.is_fault())
    }

    /// The verdict from the observers' records (every observer must have run all steps).
    pub(crate) fn assemble(&self) -> Diagnosis {
        let steps = self.steps;
        let modes = self.cfg.modes.clone();
        let visible = &self.obs[..self.visible];
        let rmse: Vec<f64> = (0..self.visible).map(|i| self.trajectory_rmse(i)).collect();
        let score: Vec<f64> = visible
            .iter()
            .map(|o| self.cfg.raw.score.score(&o.sq))
            .collect();
        let mut probs = ModeProbabilities::new(modes.len(), self.cfg.raw.mmae.floor);
        let mut history = self
            .cfg
            .raw
            .mmae
            .record_history
            .then(|| Vec::with_capacity(steps));
        let mut row = self.ll_row.clone();
        for k in 0..steps {
            for (r, o) in row.iter_mut().zip(visible) {
                *r = o.ll[k];
            }
            probs.step(&row);
            if let Some(h) = history.as_mut() {
                h.push(probs.probabilities().to_vec());
            }
        }
        let probabilities = probs.probabilities().to_vec();
        let argmin = argmin_by(&score, |_| true).unwrap_or(self.cfg.nominal);
        let best_stuck = argmin_by(&score, |i| matches!(modes[i], Mode::Stuck { .. }));
        let best_augmented = argmin_by(&score, |i| matches!(modes[i], Mode::StuckAugmented { .. }));
        let best_fault = self.best_fault(&score);
        let detection = self.detector.detection();
        let detected = detection.is_some();
        let onset_estimate = match (self.cfg.raw.onset, self.stuck_onset) {
            (OnsetSource::Detection, None) => detection.map(|d| d.onset_estimate),
            (OnsetSource::PerObserverChangePoint, Some(common)) => {
                // Each stuck observer has its own; the diagnosis is dated by the best one's.
                Some(best_stuck.map_or(common, |i| visible[i].onset))
            }
            (_, onset) => onset.or(detection.map(|d| d.onset_estimate)),
        };
        let (isolation_step, isolated_mode) = match (detected, self.tracker.result) {
            (false, _) => (None, None),
            (true, Some((s, m))) => (Some(s), Some(m)),
            (true, None) => (Some(steps - 1), best_fault),
        };
        let trace = self.cfg.raw.trace.then(|| Trace {
            measurement_dim: self.cfg.dims.measurement,
            state_dims: visible.iter().map(|o| o.core.dims().0).collect(),
            predicted_measurements: visible.iter().map(|o| o.trace_z.clone()).collect(),
            states: visible.iter().map(|o| o.trace_x.clone()).collect(),
            squared_norms: visible.iter().map(|o| o.sq.clone()).collect(),
            log_likelihoods: visible.iter().map(|o| o.ll.clone()).collect(),
            nominal_window_rmse: self.window_trace.clone(),
            likelihood_cusums: (0..self.visible)
                .map(|i| match self.from_start.iter().position(|&j| j == i) {
                    Some(c) => self.cusum_trace[c].clone(),
                    None => Vec::new(),
                })
                .collect(),
        });
        let mut diagnosis = Diagnosis {
            rmse,
            score,
            predicted: self.cfg.nominal,
            argmin,
            best_stuck,
            best_augmented,
            detected,
            detection_step: detection.map(|d| d.step),
            onset_estimate,
            isolation_step,
            isolated_mode,
            probabilities,
            probability_history: history,
            hold_values: visible.iter().map(|o| o.hold).collect(),
            diverged: visible.iter().map(|o| o.diverged).collect(),
            failures: visible.iter().map(|o| o.failure.clone()).collect(),
            nominal: self.nominal_statistics(),
            steps,
            trace,
            window_means: visible
                .iter()
                .map(|o| self.cfg.raw.score.window_means(&o.sq))
                .collect(),
            score_window: self.cfg.raw.score.window,
            modes,
        };
        diagnosis.predicted = diagnosis.decide(self.cfg.raw.decision);
        diagnosis
    }

    /// Log-likelihoods of step `k` for every observer, with not-yet-started stuck observers
    /// taking the nominal one's (they equal it until their onset).
    pub(crate) fn ll_row(&mut self, k: usize) -> &[f64] {
        let nominal = self.obs[self.cfg.nominal].ll[k];
        for (r, o) in self.ll_row.iter_mut().zip(&self.obs) {
            *r = o.ll.get(k).copied().unwrap_or(nominal);
        }
        &self.ll_row
    }
}

/// The batch bank: one [`Diagnosis`] per trajectory.
///
/// The bank keeps its buffers between trajectories; one bank per thread (the model is owned, or
/// borrowed as `&mut M`).
pub struct ObserverBank<M: DynamicsModel> {
    engine: Engine<M>,
}

impl<M: DynamicsModel> ObserverBank<M> {
    /// A bank for `model`; the configuration is checked against the model's dimensions.
    pub fn new(model: M, config: &BankConfig) -> Result<Self, FilterError> {
        let cfg = config.check(ModelDims::of(&model))?;
        Self::from_validated(model, cfg)
    }

    /// A bank from an already validated configuration.
    pub fn from_validated(model: M, config: ValidatedBankConfig) -> Result<Self, FilterError> {
        Ok(ObserverBank {
            engine: Engine::new(model, config)?,
        })
    }

    /// Diagnoses one trajectory: initial state `x0`, inputs `u_k` and measurements `z_k`
    /// (`k = 0..N`, `z_k` taken after applying `u_k`).
    pub fn diagnose<U: AsRef<[f64]>, Z: AsRef<[f64]>>(
        &mut self,
        x0: &[f64],
        inputs: &[U],
        measurements: &[Z],
    ) -> Result<Diagnosis, FilterError> {
        self.check_trajectory(inputs.len(), measurements.len(), |k| {
            (inputs[k].as_ref(), measurements[k].as_ref())
        })?;
        self.run(
            x0,
            inputs.len(),
            |k| (inputs[k].as_ref(), measurements[k].as_ref()),
            None,
        )
    }

    /// [`diagnose`](Self::diagnose) with the plain stuck observers held from step `onset` (a
    /// known fault onset) instead of the configured [`OnsetSource`]; detection and decision as
    /// configured. An onset past the last step holds nothing.
    pub fn diagnose_with_onset<U: AsRef<[f64]>, Z: AsRef<[f64]>>(
        &mut self,
        x0: &[f64],
        inputs: &[U],
        measurements: &[Z],
        onset: usize,
    ) -> Result<Diagnosis, FilterError> {
        self.check_trajectory(inputs.len(), measurements.len(), |k| {
            (inputs[k].as_ref(), measurements[k].as_ref())
        })?;
        self.run(
            x0,
            inputs.len(),
            |k| (inputs[k].as_ref(), measurements[k].as_ref()),
            Some(onset),
        )
    }

    /// [`diagnose`](Self::diagnose) on flat row-major arrays (`N·m` inputs, `N·p` measurements).
    pub fn diagnose_flat(
        &mut self,
        x0: &[f64],
        inputs: &[f64],
        measurements: &[f64],
    ) -> Result<Diagnosis, FilterError> {
        let (steps, m, p) = self.flat_steps(inputs, measurements)?;
        let sample = |k: usize| {
            (
                &inputs[k * m..(k + 1) * m],
                &measurements[k * p..(k + 1) * p],
            )
        };
        self.check_trajectory(steps, steps, sample)?;
        self.run(x0, steps, sample, None)
    }

    /// Runs the nominal observer, and the fault observers that run from the first step (the
    /// augmented ones, for the likelihood ratio), and returns the detector's statistics (for
    /// [`calibrate`]); the plain stuck observers are not run.
    ///
    /// [`calibrate`]: crate::calibrate()
    pub fn nominal_statistics<U: AsRef<[f64]>, Z: AsRef<[f64]>>(
        &mut self,
        x0: &[f64],
        inputs: &[U],
        measurements: &[Z],
    ) -> Result<NominalStatistics, FilterError> {
        let sample = |k: usize| (inputs[k].as_ref(), measurements[k].as_ref());
        self.check_trajectory(inputs.len(), measurements.len(), sample)?;
        let e = &mut self.engine;
        e.reset(x0)?;
        let nominal = e.cfg.nominal;
        for k in 0..inputs.len() {
            let (u, z) = sample(k);
            let (u_prev, _) = sample(k.saturating_sub(1));
            e.step_observer(nominal, k, u, z, u_prev);
            for j in 0..e.from_start.len() {
                e.step_observer(e.from_start[j], k, u, z, u_prev);
            }
            e.feed_detector(k);
            e.steps += 1;
        }
        Ok(e.nominal_statistics())
    }

    fn flat_steps(
        &self,
        inputs: &[f64],
        measurements: &[f64],
    ) -> Result<(usize, usize, usize), FilterError> {
        let d = self.engine.dims();
        let (m, p) = (d.input, d.measurement);
        if m == 0
            || p == 0
            || !inputs.len().is_multiple_of(m)
            || !measurements.len().is_multiple_of(p)
        {
            return Err(FilterError::DimensionMismatch {
                what: "flat inputs or measurements (not a multiple of the dimension)",
                expected: m.max(p),
                found: if m > 0 && !inputs.len().is_multiple_of(m) {
                    inputs.len()
                } else {
                    measurements.len()
                },
            });
        }
        let steps = inputs.len() / m;
        if measurements.len() / p != steps {
            return Err(FilterError::LengthMismatch {
                inputs: steps,
                measurements: measurements.len() / p,
            });
        }
        Ok((steps, m, p))
    }

    fn check_trajectory<'a>(
        &self,
        n_inputs: usize,
        n_measurements: usize,
        sample: impl Fn(usize) -> (&'a [f64], &'a [f64]),
    ) -> Result<(), FilterError> {
        if n_inputs != n_measurements {
            return Err(FilterError::LengthMismatch {
                inputs: n_inputs,
                measurements: n_measurements,
            });
        }
        if n_inputs == 0 {
            return Err(FilterError::Empty { what: "trajectory" });
        }
        let d = self.engine.dims();
        for k in 0..n_inputs {
            let (u, z) = sample(k);
            check_sample("input u_k", u, d.input)?;
            check_sample("measurement z_k", z, d.measurement)?;
        }
        Ok(())
    }

    fn run<'a>(
        &mut self,
        x0: &[f64],
        steps: usize,
        sample: impl Fn(usize) -> (&'a [f64], &'a [f64]) + Copy,
        known_onset: Option<usize>,
    ) -> Result<Diagnosis, FilterError> {
        let e = &mut self.engine;
        e.reset(x0)?;
        // Phase 1: nominal and augmented observers, the detector on the nominal residuals.
        for k in 0..steps {
            let (u, z) = sample(k);
            let (u_prev, _) = sample(k.saturating_sub(1));
            e.step_main(u, z, u_prev, false);
        }
        e.end_of_trajectory_detection();
        // Phase 2: plain stuck observers held from the onset (by the detection: from step 0
        // when healthy, so that every RMSE is reported).
        let detection = e.detector.detection();
        let onset = e.end_onset(known_onset);
        if known_onset.is_some() || e.cfg.raw.onset != OnsetSource::Detection {
            e.stuck_onset = Some(onset);
        }
        let onsets: Vec<usize> = (0..e.obs.len())
            .map(|i| e.observer_onset(i, onset, known_onset))
            .collect();
        e.run_stuck(|i| onsets[i], steps - 1, sample);
        // The online isolation rule, replayed on the records.
        if let Some(d) = detection {
            let visible = &e.obs[..e.visible];
            e.tracker.init(visible, onset, d.step);
            let iso = e.cfg.raw.isolation.clone();
            for k in d.step + 1..steps {
                if e.tracker.update(&e.obs[..e.visible], k, &iso).is_some() {
                    break;
                }
            }
        }
        Ok(e.assemble())
    }

    /// The observers' modes, in report order.
    pub fn modes(&self) -> &[Mode] {
        self.engine.cfg.modes()
    }
    /// The validated configuration.
    pub fn config(&self) -> &ValidatedBankConfig {
        &self.engine.cfg
    }
    /// The model.
    pub fn model(&self) -> &M {
        &self.engine.model
    }
    /// The model, mutably.
    pub fn model_mut(&mut self) -> &mut M {
        &mut self.engine.model
    }
    /// The same bank in online form; fails when its onset does not come from the detection
    /// (the online bank starts the stuck observers at the alarm).
    pub fn into_online(self) -> Result<crate::OnlineBank<M>, FilterError> {
        let Engine { model, cfg, .. } = self.engine;
        crate::OnlineBank::from_validated(model, cfg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trimmed_score_drops_the_worst_windows() {
        let plain = ScoreConfig::default();
        let sq: Vec<f64> = (0..100)
            .map(|k| if (40..50).contains(&k) { 100.0 } else { 1.0 })
            .collect();
        // Plain RMSE: sqrt((90 + 1000) / 100).
        assert!((plain.score(&sq) - (10.9f64).sqrt()).abs() < 1e-12);
        // Windows of 10: one window has mean 100; trimming 10 % leaves the nine with mean 1.
        let trimmed = ScoreConfig {
            window: 10,
            trim_fraction: 0.1,
        };
        assert!((trimmed.score(&sq) - 1.0).abs() < 1e-12);
        // A persistent excess is not trimmed away.
        let persistent: Vec<f64> = (0..100).map(|k| if k >= 30 { 4.0 } else { 1.0 }).collect();
        assert!((trimmed.score(&persistent) - 3f64.sqrt()).abs() < 1e-12);
        assert!(
            ScoreConfig {
                window: 0,
                trim_fraction: 0.0
            }
            .check()
            .is_err()
        );
        assert!(
            ScoreConfig {
                window: 5,
                trim_fraction: 0.95
            }
            .check()
            .is_err()
        );
    }

    #[test]
    fn argmin_skips_nan_and_filters() {
        let v = [f64::NAN, 3.0, 1.0, 1.0, f64::INFINITY];
        assert_eq!(argmin_by(&v, |_| true), Some(2));
        assert_eq!(argmin_by(&v, |i| i != 2), Some(3));
        assert_eq!(argmin_by(&v, |i| i == 0 || i == 4), Some(0));
        assert_eq!(argmin_by(&v, |_| false), None);
    }

    #[test]
    fn mode_list_checks_name_the_field() {
        let dims = ModelDims {
            state: 3,
            input: 2,
            measurement: 2,
        };
        let cfg = BankConfig {
            modes: vec![Mode::Nominal, Mode::Stuck { input: 2 }],
            ..BankConfig::default()
        };
        assert!(
            matches!(cfg.check(dims), Err(FilterError::InvalidConfig { field, .. }) if field == "modes[1]")
        );
        let cfg = BankConfig {
            modes: vec![Mode::Stuck { input: 0 }],
            ..BankConfig::default()
        };
        assert!(
            matches!(cfg.check(dims), Err(FilterError::InvalidConfig { field, .. }) if field == "modes")
        );
        let cfg = BankConfig {
            hold_values: vec![HoldValue::Command, HoldValue::Estimate(3)],
            ..BankConfig::default()
        };
        assert!(
            matches!(cfg.check(dims), Err(FilterError::InvalidConfig { field, .. }) if field == "hold_values[1]")
        );
        let ok = BankConfig::default().check(dims).unwrap();
        assert_eq!(
            ok.modes(),
            &[
                Mode::Nominal,
                Mode::Stuck { input: 0 },
                Mode::Stuck { input: 1 }
            ]
        );
    }
}
