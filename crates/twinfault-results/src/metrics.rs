//! `metrics.json`: per test set and method the counts, confusion matrix and extras, and what
//! the run knows about its surrogate, twin, calibration and stages.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use twinfault_filter::DecisionRule;

use crate::calibration::CalibrationSummary;
use crate::stats::wilson_interval;

/// Method names in results.
pub mod method {
    /// The paper's bank: surrogate-driven EKFs; a fault is declared by the nominal observer's
    /// whole-run RMSE, then the stuck observer with the lowest score, each holding its motor's
    /// last command before an estimated onset.
    pub const MEKF_SURROGATE: &str = "mekf_surrogate";
    /// The paper's bank with the dataset's true onset (0.50 s on the real runs) instead of the
    /// estimated one: the paper's number like for like, and the cost of estimating the onset.
    pub const MEKF_SURROGATE_KNOWN_ONSET: &str = "mekf_surrogate_known_onset";
    /// The same bank with the stuck angle as an extra filter state (no onset estimate).
    pub const MEKF_SURROGATE_AUGMENTED: &str = "mekf_surrogate_augmented";
    /// The augmented bank decided with a price on its offset observers' freedom, calibrated on
    /// healthy twin runs (only where the bank has offset observers).
    pub const MEKF_SURROGATE_AUGMENTED_PRICED: &str = "mekf_surrogate_augmented_priced";
    /// The bank driven by the rapier twin itself.
    pub const MEKF_PHYSICS: &str = "mekf_physics";
    /// The LSTM-only classifier baseline.
    pub const LSTM_CLASSIFIER: &str = "lstm_classifier";
}

/// One method on one test set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MethodMetrics {
    /// `correct / n`.
    pub accuracy: f64,
    /// Trajectories classified correctly.
    pub correct: usize,
    /// Rows: true label, columns: predicted label, in the order of the set's `labels`.
    pub confusion: Vec<Vec<usize>>,
    /// Mean wall time per trajectory on one core (s).
    pub seconds_per_trajectory: f64,
    /// 95 % Wilson interval of the accuracy.
    pub accuracy_ci95: [f64; 2],
    /// Fault detection: healthy vs faulty, correct count.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detection_correct: Option<usize>,
    /// Of the faulty trajectories detected as faulty, how many were given the right label.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub isolation: Option<Isolation>,
    /// Method-specific extras (onset error, detection delay, per-seed accuracies, ...).
    #[serde(default, skip_serializing_if = "MethodExtra::is_empty")]
    pub extra: MethodExtra,
}

/// Isolation among the detected faults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Isolation {
    /// Faulty trajectories detected as faulty.
    pub detected: usize,
    /// Of those, given the right fault label.
    pub correct: usize,
}

impl MethodMetrics {
    /// Metrics from (true, predicted) label indices into `labels` (`n_labels` of them).
    pub fn from_pairs(
        pairs: &[(usize, usize)],
        n_labels: usize,
        seconds_per_trajectory: f64,
    ) -> Self {
        let mut confusion = vec![vec![0; n_labels]; n_labels];
        for &(t, p) in pairs {
            confusion[t][p] += 1;
        }
        let correct = pairs.iter().filter(|(t, p)| t == p).count();
        let n = pairs.len();
        // Label index 0 is healthy in every set we build.
        let detection_correct = pairs.iter().filter(|(t, p)| (*t == 0) == (*p == 0)).count();
        let detected: Vec<_> = pairs.iter().filter(|(t, p)| *t != 0 && *p != 0).collect();
        let (lo, hi) = wilson_interval(correct, n);
        Self {
            accuracy: if n == 0 {
                0.0
            } else {
                correct as f64 / n as f64
            },
            correct,
            confusion,
            seconds_per_trajectory,
            accuracy_ci95: [lo, hi],
            detection_correct: Some(detection_correct),
            isolation: Some(Isolation {
                detected: detected.len(),
                correct: detected.iter().filter(|(t, p)| t == p).count(),
            }),
            extra: MethodExtra::default(),
        }
    }
}

/// The extras of one method on one test set; which are present depends on the method.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MethodExtra {
    /// Banks: onset-estimate and detection-delay statistics.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub onset: Option<OnsetStats>,
    /// Banks: correct decisions under each decision protocol, and the kept one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub protocols: Option<ProtocolCounts>,
    /// The augmented bank run online, sample by sample.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub online: Option<OnlineStats>,
    /// The physics bank: trajectories it ran on (a spread subset of the set).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub evaluated_trajectories: Option<usize>,
    /// Predictions with a numerical flag.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub numerical_flags: Option<NumericalFlags>,
    /// Predictions of a label outside the set's labels (counted wrong, not in the matrix).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub predicted_outside_labels: Option<usize>,
    /// The classifier: mean accuracy over its seeds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accuracy_mean: Option<f64>,
    /// The classifier: sample standard deviation of the accuracy over its seeds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accuracy_sd: Option<f64>,
    /// The classifier: accuracy per seed, in the order of `seed_values`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seeds: Option<Vec<f64>>,
    /// The classifier: the seeds trained.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed_values: Option<Vec<u64>>,
    /// The classifier: `correct/n` per seed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed_counts: Option<Vec<String>>,
    /// The classifier: the seed of the kept model (best validation accuracy).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kept_seed: Option<u64>,
}

impl MethodExtra {
    /// Whether no extra is recorded.
    pub fn is_empty(&self) -> bool {
        *self == Self::default()
    }
}

/// Correct decisions of a bank under both decision protocols, and the protocol it keeps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProtocolCounts {
    /// Healthy unless the calibrated detector fires, then the best fault observer.
    pub detect_then_isolate: usize,
    /// The lowest score over all observers.
    pub argmin_all: usize,
    /// The lowest priced log score over all observers, for a bank with prices.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub priced_argmin: Option<usize>,
    /// Trajectories.
    pub n: usize,
    /// The bank's decision rule.
    pub kept: DecisionRule,
}

/// How many predictions carry a numerical flag.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NumericalFlags {
    /// Predictions with a flag.
    pub flagged: usize,
    /// Of them, `undecided` (no observer the rule could pick gave a finite score).
    pub undecided: usize,
}

/// Onset-estimate and detection-delay statistics over faulty trajectories (seconds).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct OnsetStats {
    /// Faulty trajectories detected.
    pub detected: usize,
    /// Faulty trajectories in the set.
    pub faulty: usize,
    /// Median |onset estimate − true onset| (s) over the faulty trajectories with an onset
    /// estimate (detected or not: a bank whose onset does not come from its alarm dates every
    /// run).
    pub median_onset_error_s: Option<f64>,
    /// Faulty trajectories with an onset estimate.
    #[serde(default)]
    pub dated: usize,
    /// Median detection delay after the true onset (s).
    pub median_detection_delay_s: Option<f64>,
    /// Healthy trajectories with an alarm (false alarms).
    #[serde(default)]
    pub healthy_alarms: usize,
    /// Healthy trajectories in the set.
    #[serde(default)]
    pub healthy: usize,
}

/// What the online bank (samples one at a time) decided on a test set, and when.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OnlineStats {
    /// Faulty trajectories.
    pub faulty: usize,
    /// Of them, detected by the windowed residual before the end of the run.
    pub detected: usize,
    /// Median time of that detection after the true onset (s).
    pub median_detection_delay_s: Option<f64>,
    /// Faulty trajectories whose early-isolation rule named a mode before the end of the run.
    pub isolated_early: usize,
    /// Of them, the mode named was the true one.
    pub isolated_early_correct: usize,
    /// Median time of the isolation decision after the true onset (s).
    pub median_isolation_delay_s: Option<f64>,
    /// Healthy trajectories.
    pub healthy: usize,
    /// Of them, with an online alarm (false alarms).
    pub healthy_alarms: usize,
    /// Trajectories whose final diagnosis (at the last sample) is correct.
    pub final_correct: usize,
}

/// One test set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TestSetMetrics {
    /// Number of trajectories.
    pub n: usize,
    /// Label names, in confusion-matrix order.
    pub labels: Vec<String>,
    /// Per method.
    pub methods: BTreeMap<String, MethodMetrics>,
}

/// `metrics.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Experiment name.
    pub experiment: String,
    /// Per test set (`twin_test`, `real_2024_10_03`, ...).
    pub test_sets: BTreeMap<String, TestSetMetrics>,
    /// Surrogate quality and speed.
    pub surrogate: SurrogateSummary,
    /// Twin generation speed and fidelity (a sweep: its axes).
    pub twin: TwinSummary,
    /// Bank calibration: thresholds, the selection tables, the stage keys (`None` for a sweep,
    /// whose points have their own).
    #[serde(default)]
    pub calibration: Option<CalibrationSummary>,
    /// Wall time per stage (s); a stage that came from the cache took only the time to find it.
    /// The classifier trains beside the surrogate and calibrate stages, so its time overlaps
    /// theirs: `total_before_figures` is the run's own wall time, not the stages' sum.
    #[serde(default)]
    pub stage_seconds: BTreeMap<String, f64>,
    /// Per stage, whether it came from the cache in the run that wrote these metrics.
    #[serde(default)]
    pub stage_cached: BTreeMap<String, bool>,
    /// The twinfault version.
    pub version: String,
    /// How the configuration was assembled: files extended, `--set` overrides, source commit.
    #[serde(default)]
    pub provenance: ConfigProvenance,
}

/// The surrogate's accuracy and speed.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SurrogateSummary {
    /// One-step-ahead RMSE of the end effector (mm) per set (`twin`, `twin_test`,
    /// `real_healthy`).
    pub one_step_rmse_mm: BTreeMap<String, f64>,
    /// Free-run RMSE of the end effector (mm) per set.
    pub free_run_rmse_mm: BTreeMap<String, f64>,
    /// Free-run horizon (s).
    pub free_run_horizon_s: f64,
    /// Filter-side step with its Jacobian (µs), at `step_precision`.
    pub step_us: f64,
    /// Filter-side step alone (µs).
    pub step_only_us: f64,
    /// The same step through burn (µs).
    pub step_burn_us: f64,
    /// Precision of the banks' step (`f32`).
    pub step_precision: String,
    /// Step with its Jacobian in f64 (µs).
    pub step_f64_us: f64,
    /// Step alone in f64 (µs).
    pub step_only_f64_us: f64,
    /// LSTM hidden size.
    pub hidden_size: usize,
    /// LSTM layers.
    pub layers: usize,
    /// How training ended (results written before it was recorded have none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub training: Option<TrainingSummary>,
}

/// How the surrogate's training ended.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainingSummary {
    /// Epochs run.
    pub epochs_run: usize,
    /// Epoch of the kept weights.
    pub best_epoch: usize,
    /// Why it stopped (`epochs`, `early_stopping`, `time_limit`).
    pub stopped: String,
    /// Wall seconds.
    pub seconds: f64,
}

/// Twin generation speed and fidelity; for a sweep, its axes.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TwinSummary {
    /// Generation speed of the twin dataset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub generation: Option<GenerateMeta>,
    /// The research group's Simulink twin, for comparison (s per trajectory).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub simulink_seconds_per_trajectory: Option<f64>,
    /// Replay error of the healthy real runs in the twin.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fidelity: Option<FidelitySummary>,
    /// A sweep: its sensor noise values (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sweep_xyz_std_m: Option<Vec<f64>>,
    /// A sweep: its surrogate seeds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sweep_surrogate_seed: Option<Vec<u64>>,
    /// A sweep: its classifier seeds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sweep_classifier_seed: Option<Vec<u64>>,
}

/// The twin's replay error over the healthy real runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FidelitySummary {
    /// RMSE per diagnosed joint (degrees).
    pub joint_rmse_deg: Vec<f64>,
    /// End-effector RMSE (mm).
    pub xyz_rmse_mm: f64,
    /// Runs replayed.
    pub runs: usize,
}

/// Generation speed, saved with the dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GenerateMeta {
    /// Trajectories simulated.
    pub trajectories: usize,
    /// Simulated seconds.
    pub simulated_s: f64,
    /// Wall seconds.
    pub wall_s: f64,
    /// Threads used.
    pub threads: usize,
    /// Simulated seconds per wall second.
    pub real_time_factor: f64,
    /// Single-core seconds per trajectory (wall × threads / trajectories).
    pub seconds_per_trajectory: f64,
}

/// How a configuration was assembled (recorded in `config.resolved.toml` and `metrics.json`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ConfigProvenance {
    /// The files the configuration extends, nearest first (`extends = "..."`).
    #[serde(default)]
    pub extends: Vec<PathBuf>,
    /// The `--set KEY=VALUE` overrides, in the order applied.
    #[serde(default)]
    pub overrides: Vec<String>,
    /// The git commit of the source tree the binary ran from, when known.
    #[serde(default)]
    pub source_commit: Option<String>,
}

/// File names inside `results/NAME/`.
pub mod files {
    /// The metrics contract.
    pub const METRICS: &str = "metrics.json";
    /// Per trajectory and method.
    pub const PREDICTIONS: &str = "predictions.csv";
    /// Per method and set.
    pub const TIMING: &str = "timing.csv";
    /// Human-readable tables.
    pub const REPORT: &str = "report.md";
    /// Figure data.
    pub const TRACES: &str = "traces.json";
    /// The configuration that produced the results.
    pub const CONFIG: &str = "config.resolved.toml";
    /// Twin fidelity per run.
    pub const FIDELITY: &str = "fidelity.csv";
    /// Figures folder.
    pub const FIGURES: &str = "figures";
    /// Hand-written notes on the results (the run never writes it, and keeps it across reruns).
    pub const NOTES: &str = "NOTES.md";
}
