//! What the calibration stage chose and from what: the banks' thresholds and decision rules,
//! and every candidate of the selections on the twin calibration split.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use twinfault_filter::{Calibration, DecisionRule, DetectionStatistic, OffsetGate, OnsetSource};

/// The `calibration` section of `metrics.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationSummary {
    /// The paper's bank.
    pub mekf_surrogate: Calibration,
    /// The augmented bank, if configured.
    pub mekf_surrogate_augmented: Option<Calibration>,
    /// The physics-twin bank, if configured.
    pub mekf_physics: Option<Calibration>,
    /// Process-noise variances estimated for the surrogate (per state component).
    pub surrogate_process_noise_variance: Vec<f64>,
    /// Every candidate of the banks' selections, and which were kept.
    pub selection_on_twin_calibration_split: Vec<SelectionRow>,
    /// The augmented bank's likelihood-ratio clips.
    #[serde(default)]
    pub detector_selection_on_twin_calibration_split: Vec<DetectorRow>,
    /// The selection criterion's clips per bank (nested cross-validation).
    #[serde(default)]
    pub margin_clip_selection_on_twin_calibration_split: Vec<ClipRow>,
    /// The decision rule each bank kept.
    pub decision_rules: DecisionRules,
    /// The paper's bank's movement gate of its offset observers, as kept (with the healthy
    /// spread fitted on the twin calibration split, when configured); absent without a gate.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mekf_surrogate_offset_gate: Option<OffsetGate>,
    /// The augmented bank's, likewise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mekf_surrogate_augmented_offset_gate: Option<OffsetGate>,
    /// The stage keys of the run (which cached stages the results came from).
    pub cache_keys: BTreeMap<String, String>,
}

/// The decision rule each bank kept.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DecisionRules {
    /// The paper's bank.
    pub mekf_surrogate: DecisionRule,
    /// The augmented bank, if configured.
    pub mekf_surrogate_augmented: Option<DecisionRule>,
    /// The physics-twin bank, if configured.
    pub mekf_physics: Option<DecisionRule>,
}

/// How a bank turns its records into a decision, as selected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Protocol {
    /// Healthy unless the calibrated detector fires, then the best fault observer.
    DetectThenIsolate,
    /// The lowest score over all observers, the nominal one included.
    ArgminAll,
    /// The lowest priced log score over all observers: each fault observer's log score plus a
    /// price, the `(1 − false-alarm rate)` quantile of its log win over the nominal observer on
    /// healthy calibration runs.
    PricedArgmin,
}

impl Protocol {
    /// The bank's decision rule for this protocol.
    pub fn rule(self) -> DecisionRule {
        match self {
            Protocol::DetectThenIsolate => DecisionRule::Threshold,
            Protocol::ArgminAll => DecisionRule::ArgminAll,
            Protocol::PricedArgmin => DecisionRule::PricedArgmin,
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
    /// Drift of the onset's change point, as a fraction of the likelihood-ratio clip (banks
    /// dated by a change point only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub change_point_drift: Option<f64>,
    /// Where the stuck observers' onset came from (banks dated by a change point only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub onset: Option<OnsetSource>,
    /// Half-width (steps) of the onset's profile, when refined (see
    /// `twinfault_filter::OnsetProfile`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub onset_profile_span: Option<usize>,
    /// Decision protocol.
    pub protocol: Protocol,
    /// The detector's statistic (detect-then-isolate only).
    pub statistic: Option<DetectionStatistic>,
    /// Mean clipped log margin of the out-of-fold decisions (the criterion), at the kept clip.
    pub criterion: f64,
    /// Its standard error (sample standard deviation of the margins / √n).
    pub criterion_se: f64,
    /// Out-of-fold correct decisions.
    pub correct: usize,
    /// Calibration runs scored.
    pub n: usize,
    /// Out-of-fold alarms on healthy runs (detect-then-isolate), or healthy runs given to a fault
    /// observer (the priced lowest score; 0 for the unpriced one).
    pub healthy_alarms: usize,
    /// Healthy runs scored.
    pub healthy: usize,
    /// Whether the criterion lies within one standard error of the best row of this bank.
    pub within_one_se: bool,
    /// Whether this candidate was kept.
    pub chosen: bool,
    /// Whether its grid point was dropped as hopeless after the selection's first round
    /// (successive halving): then `criterion`, `correct` and `n` are those of the first round's
    /// runs only, and it was not a candidate of the final choice.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub dropped: bool,
}

/// One candidate clip of a bank's selection criterion, judged by nested cross-validation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClipRow {
    /// Which bank.
    pub bank: String,
    /// The clip `c` of the log margins.
    pub margin_clip: f64,
    /// Right decisions on the held folds of the candidates the rule kept on the other folds.
    pub nested_correct: usize,
    /// Calibration runs scored.
    pub n: usize,
    /// Whether this clip was kept.
    pub chosen: bool,
}

/// One clip of the augmented bank's likelihood-ratio detector, tried on the twin calibration split
/// with the bank's kept noise, trim and rule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectorRow {
    /// The clip `a` of the per-step likelihood ratios.
    pub llr_clip: f64,
    /// The alarm level calibrated on the healthy calibration runs at this clip.
    pub threshold: f64,
    /// Faulty calibration runs with an alarm.
    pub detected: usize,
    /// Faulty calibration runs.
    pub faulty: usize,
    /// Healthy calibration runs with an alarm (in-sample: their maxima set the level).
    pub healthy_alarms: usize,
    /// Healthy calibration runs.
    pub healthy: usize,
    /// Median over detected faulty runs of the alarm time minus the true onset (s).
    pub median_delay_s: Option<f64>,
    /// Correct decisions on the calibration split under the kept rule.
    pub correct: usize,
    /// Whether this clip was kept.
    pub chosen: bool,
}
