//! The bank's configuration: [`BankConfig`] and its sections (decision rule, onset source, the
//! augmented observers' extra state, online isolation), and [`BankConfig::check`], which resolves
//! the defaults against a model's dimensions into a [`ValidatedBankConfig`].

use serde::{Deserialize, Serialize};

use super::score::ScoreConfig;
use crate::detect::{DetectionConfig, DetectionStatistic};
use crate::ekf::{EkfConfig, NoiseMatrices};
use crate::error::FilterError;
use crate::gate::OffsetGate;
use crate::mmae::MmaeConfig;
use crate::model::ModelDims;
use crate::modes::{HoldValue, Mode};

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
    /// The lowest priced log score over all observers, `ln score_i + prices[i]` (see
    /// [`BankConfig::prices`]): an observer that contains the nominal model has to beat it by
    /// more than its price, which is calibrated on healthy runs, so that its freedom to absorb
    /// what no mode models does not turn healthy runs into faults.
    PricedArgmin,
}

/// Where the plain [`Mode::Stuck`] observers' onset `τ` (the first held step) comes from.
///
/// In TOML: `"detection"`, `"end_of_run"`, `"likelihood_change_point"`,
/// `"per_observer_change_point"` or `"stuck_angle_match"`.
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
    /// As [`PerObserverChangePoint`](Self::PerObserverChangePoint), but dated by what the
    /// motor holds: a stuck joint stays where it was at the onset, and the onset observer of its
    /// motor estimates that angle `θ̂` as a state. Each stuck observer holds the command of its
    /// motor, within the movement in which its onset observer's change point falls, that is
    /// closest to that observer's final `θ̂` (the earliest such step); its onset is the step
    /// after that command. A motor that sticks mid-ramp stops short of the command it was
    /// given at that moment, by the servo's lag, so the command it still holds is an earlier
    /// one; a change point a few tenths of a second off still finds it. The reported onset is
    /// that of the best-scoring stuck observer.
    StuckAngleMatch,
}

impl OnsetSource {
    /// Whether the onset comes from hidden onset observers (a likelihood change point).
    pub fn uses_onset_observers(self) -> bool {
        matches!(
            self,
            OnsetSource::LikelihoodChangePoint
                | OnsetSource::PerObserverChangePoint
                | OnsetSource::StuckAngleMatch
        )
    }
}

/// The maximum-likelihood refinement of the plain stuck observers' onsets: each stuck observer
/// runs from every candidate onset within `span` steps of its estimated one, `step` steps apart,
/// and keeps the candidate its score ranks best (ties: the candidate nearest the estimate, the
/// earlier one first). A generalized likelihood ratio over the onset, as Willsky and Jones date
/// a jump: the change point of the onset observers is off by a few tenths of a second where
/// their evidence builds slowly, and a stuck observer holds the command of its onset, which on
/// a ramp changes with every step. The observer's records, hold value and onset are those of
/// its best candidate; the diagnosis keeps every candidate's RMSE and window means, so that a
/// score with another trim picks its own best candidate
/// ([`Diagnosis::scores_with`](crate::Diagnosis::scores_with)). Not applied to a given onset.
///
/// In TOML: `{ span = 30, step = 15 }` (candidates at 0, −15, +15, −30, +30 steps).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OnsetProfile {
    /// Half-width of the candidates around the estimated onset, in steps (default: `0`, off).
    pub span: usize,
    /// Steps between candidates, ≥ 1 (default: `1`).
    pub step: usize,
}

impl Default for OnsetProfile {
    fn default() -> Self {
        OnsetProfile { span: 0, step: 1 }
    }
}

impl OnsetProfile {
    /// Whether there is only the estimated onset itself.
    pub fn is_off(&self) -> bool {
        self.span == 0
    }

    /// The candidate offsets from the estimated onset, in the order ties are broken:
    /// `0, −step, +step, −2·step, +2·step, …` within `±span`.
    pub fn offsets(&self) -> Vec<isize> {
        let step = self.step.max(1);
        let mut out = vec![0];
        let mut d = step;
        while d <= self.span {
            out.extend([-(d as isize), d as isize]);
            d += step;
        }
        out
    }
}

/// An onset source and its profile: one of the phase-2 runs that
/// [`ObserverBank::diagnose_each_onset`](crate::ObserverBank::diagnose_each_onset) shares one
/// phase 1 between.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OnsetChoice {
    /// Where the estimated onset comes from.
    pub source: OnsetSource,
    /// Its refinement.
    pub profile: OnsetProfile,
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
    /// When the offset observers start their offset afresh (default: `"never"`).
    #[serde(skip_serializing_if = "OffsetRestart::is_never")]
    pub offset_restart: OffsetRestart,
    /// The movement gate of the offset observers (default: none; needs
    /// `offset_restart = "movement"`): an offset observer whose movements do not show the
    /// fault's offset scores `+inf` (see [`OffsetGate`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub offset_gate: Option<OffsetGate>,
    /// What the gate reads of each movement (default: `0`, all of it): with `s > 0`, only the
    /// data from the step at which the command has been at rest for `s` steps to the
    /// movement's end — the offset's posterior at the end with its posterior at that step
    /// (widened by the random walk) divided out — so that a steady-state error is judged where
    /// it is steady, not through the ramp, whose timing the model reproduces less well than its
    /// plateau. A movement that never comes to rest for `s` steps says nothing to the gate.
    /// Without a gate it has no effect.
    #[serde(skip_serializing_if = "is_zero")]
    pub offset_settle_steps: usize,
    /// Whether the plain [`Mode::Stuck`] observers estimate their held value as well (default:
    /// `false`): from its onset on such an observer carries `θ` as an extra state, started at
    /// the value it would hold (its [`HoldValue`] at the onset) with `initial_variance` and
    /// following `random_walk_variance`, as a stuck-augmented observer's `θ` does; before its
    /// onset it is the nominal observer. A motor that sticks mid-movement is then modelled as
    /// moving until the onset and stuck at an estimated angle after it.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub estimate_held_value: bool,
}

/// When a [`Mode::OffsetAugmented`] observer starts its offset `θ` afresh.
///
/// In TOML: `"never"` or `"movement"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OffsetRestart {
    /// `θ` follows its random walk through the whole trajectory.
    #[default]
    Never,
    /// At the first step of every movement — a step whose command differs from the previous
    /// one after a step at rest — `θ` restarts at 0 with `offset_initial_variance` and no
    /// correlation with the other states: an offset that is redrawn with every command (a
    /// servo's steady-state error), constant within a movement apart from its random walk.
    Movement,
}

fn is_zero(v: &usize) -> bool {
    *v == 0
}

impl OffsetRestart {
    fn is_never(&self) -> bool {
        *self == OffsetRestart::Never
    }
}

impl Default for AugmentedConfig {
    fn default() -> Self {
        AugmentedConfig {
            random_walk_variance: 1e-6,
            initial_variance: 1e-2,
            offset_random_walk_variance: 1e-5,
            offset_initial_variance: 1e-2,
            offset_restart: OffsetRestart::Never,
            offset_gate: None,
            offset_settle_steps: 0,
            estimate_held_value: false,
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
    /// The maximum-likelihood refinement of that onset (default: off; see [`OnsetProfile`]).
    #[serde(skip_serializing_if = "OnsetProfile::is_off")]
    pub onset_profile: OnsetProfile,
    /// Early isolation in online mode (default: see [`IsolationConfig`]).
    pub isolation: IsolationConfig,
    /// Decision rule (default: `"threshold"`).
    pub decision: DecisionRule,
    /// The statistic observers are compared by (default: the whole-trajectory RMSE).
    pub score: ScoreConfig,
    /// Per observer (in the order of `modes`), the price on its log score that
    /// [`DecisionRule::PricedArgmin`] adds, finite and ≥ 0; empty: none (default: `[]`).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub prices: Vec<f64>,
    /// Mode probabilities (default: see [`MmaeConfig`]).
    pub mmae: MmaeConfig,
    /// Record per-step traces of every observer in the diagnosis (default: `false`).
    pub trace: bool,
}

/// A [`BankConfig`] checked against a model's dimensions, with its defaults resolved.
#[derive(Debug, Clone, PartialEq)]
pub struct ValidatedBankConfig {
    pub(super) dims: ModelDims,
    pub(super) modes: Vec<Mode>,
    pub(super) nominal: usize,
    pub(super) hold: Vec<HoldValue>,
    pub(super) noise: NoiseMatrices,
    pub(super) raw: BankConfig,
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
        if !self.prices.is_empty() && self.prices.len() != modes.len() {
            return Err(FilterError::config(
                "prices",
                format!(
                    "has {} entries, the bank has {} observers",
                    self.prices.len(),
                    modes.len()
                ),
            ));
        }
        if let Some((i, p)) = self
            .prices
            .iter()
            .enumerate()
            .find(|(_, p)| !(p.is_finite() && **p >= 0.0))
        {
            return Err(FilterError::config(
                format!("prices[{i}]"),
                format!("must be finite and ≥ 0, got {p}"),
            ));
        }
        if self.decision == DecisionRule::PricedArgmin && self.prices.is_empty() {
            return Err(FilterError::config(
                "prices",
                "the decision \"priced_argmin\" needs one price per observer",
            ));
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
            (
                "augmented.offset_random_walk_variance",
                a.offset_random_walk_variance,
            ),
            (
                "augmented.offset_initial_variance",
                a.offset_initial_variance,
            ),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(FilterError::config(
                    field,
                    format!("must be finite and ≥ 0, got {v}"),
                ));
            }
        }
        if let Some(gate) = &a.offset_gate {
            gate.check()?;
            if a.offset_restart != OffsetRestart::Movement {
                return Err(FilterError::config(
                    "augmented.offset_gate",
                    "judges the offset of each movement: it needs offset_restart = \"movement\"",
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
        if !self.onset_profile.is_off() && self.onset_profile.step == 0 {
            return Err(FilterError::config(
                "onset_profile.step",
                "must be at least 1 step",
            ));
        }
        if !self.onset_profile.is_off() && !plain_stuck {
            return Err(FilterError::config(
                "onset_profile",
                "refines the plain stuck observers' onsets, and there is no stuck mode",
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ekf::Covariance;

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

    /// Every variance of the configuration (`Q`, `R`, `P_0`, the augmented observers' random
    /// walks and initial variances) is checked: a NaN, an infinity or a negative value is refused
    /// with the field's name; zero is accepted where it means something (all but `R`).
    #[test]
    fn every_variance_is_checked() {
        let dims = ModelDims {
            state: 2,
            input: 2,
            measurement: 1,
        };
        let refused_field = |c: &BankConfig| match c.check(dims) {
            Err(FilterError::InvalidConfig { field, .. }) => field,
            other => panic!("expected an invalid-configuration error, got {other:?}"),
        };
        type Set = fn(&mut BankConfig, f64);
        let variances: [(&str, Set); 7] = [
            ("ekf.process_noise", |c, v| {
                c.ekf.process_noise = Covariance::Isotropic(v)
            }),
            ("ekf.measurement_noise", |c, v| {
                c.ekf.measurement_noise = Covariance::Isotropic(v)
            }),
            ("ekf.initial_covariance", |c, v| {
                c.ekf.initial_covariance = Covariance::Isotropic(v)
            }),
            ("augmented.random_walk_variance", |c, v| {
                c.augmented.random_walk_variance = v
            }),
            ("augmented.initial_variance", |c, v| {
                c.augmented.initial_variance = v
            }),
            ("augmented.offset_random_walk_variance", |c, v| {
                c.augmented.offset_random_walk_variance = v
            }),
            ("augmented.offset_initial_variance", |c, v| {
                c.augmented.offset_initial_variance = v
            }),
        ];
        for (field, set) in variances {
            for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -1e-6] {
                let mut c = BankConfig::default();
                set(&mut c, bad);
                assert_eq!(refused_field(&c), field, "{field} = {bad}");
            }
            let mut c = BankConfig::default();
            set(&mut c, 0.0);
            if field == "ekf.measurement_noise" {
                assert_eq!(refused_field(&c), field, "R must be positive definite");
            } else {
                assert!(c.check(dims).is_ok(), "{field} = 0 is a valid variance");
            }
        }
    }
}
