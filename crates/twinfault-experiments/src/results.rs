//! What an experiment writes to `results/NAME/`: `metrics.json` (the contract other tools read),
//! `predictions.csv`, `timing.csv`, `report.md`, the traces the figures are drawn from, and
//! `config.resolved.toml`. Everything the figures need is here, so `twinfault plot` redraws them
//! without recomputing.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use twinfault_data::write_file_atomic;

use crate::error::ExperimentError;
use crate::fidelity::Fidelity;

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
    /// The bank driven by the rapier twin itself.
    pub const MEKF_PHYSICS: &str = "mekf_physics";
    /// The LSTM-only classifier baseline.
    pub const LSTM_CLASSIFIER: &str = "lstm_classifier";
}

/// Wilson score interval for `correct` successes out of `n` at 95 % (z = 1.96).
pub fn wilson_interval(correct: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let z = 1.959_963_984_540_054_f64;
    let n_f = n as f64;
    let p = correct as f64 / n_f;
    let denom = 1.0 + z * z / n_f;
    let centre = (p + z * z / (2.0 * n_f)) / denom;
    let half = z * (p * (1.0 - p) / n_f + z * z / (4.0 * n_f * n_f)).sqrt() / denom;
    ((centre - half).max(0.0), (centre + half).min(1.0))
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
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub extra: BTreeMap<String, serde_json::Value>,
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
            extra: BTreeMap::new(),
        }
    }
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
    pub surrogate: serde_json::Value,
    /// Twin generation speed and fidelity.
    pub twin: serde_json::Value,
    /// Bank calibration (thresholds).
    #[serde(default)]
    pub calibration: serde_json::Value,
    /// Wall time per stage (s); a stage that came from the cache took only the time to find it.
    #[serde(default)]
    pub stage_seconds: BTreeMap<String, f64>,
    /// Per stage, whether it came from the cache in the run that wrote these metrics.
    #[serde(default)]
    pub stage_cached: BTreeMap<String, bool>,
    /// The twinfault version.
    pub version: String,
    /// How the configuration was assembled: files extended, `--set` overrides, source commit.
    #[serde(default)]
    pub provenance: crate::config::ConfigProvenance,
}

/// One row of `predictions.csv`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Prediction {
    /// Test set.
    pub set: String,
    /// Method.
    pub method: String,
    /// Trajectory id.
    pub trajectory: u32,
    /// True label name.
    pub true_label: String,
    /// Predicted label name.
    pub predicted_label: String,
    /// Residual RMSE per observer (m), observers in label order (bank methods).
    pub rmse: Vec<f64>,
    /// Mode probability per observer (bank methods) or class probability (classifier).
    pub probabilities: Vec<f64>,
    /// Detection time (s), if the nominal observer detected a fault.
    pub detection_s: Option<f64>,
    /// Onset estimate (s), if any.
    pub onset_estimate_s: Option<f64>,
    /// True onset (s), if the trajectory has a fault.
    pub true_onset_s: Option<f64>,
    /// What went wrong numerically, if anything: the observers that failed (a non-finite model
    /// output, a covariance no longer positive definite) and when, and whether the label is
    /// `undecided` because no observer the rule could pick gave a finite score. Empty when
    /// the diagnosis is sound.
    #[serde(default)]
    pub flag: String,
}

/// One row of `timing.csv`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    /// What was timed (`mekf_surrogate`, `mekf_physics`, `lstm_classifier`, `twin_generation`, ...).
    pub what: String,
    /// On which set.
    pub set: String,
    /// Seconds per trajectory on one core.
    pub seconds_per_trajectory: f64,
    /// Trajectories timed.
    pub trajectories: usize,
}

/// Per-step estimates of every observer on one trajectory, for the paper's Figs. 3–4.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObserverTrace {
    /// Test set.
    pub set: String,
    /// Trajectory id.
    pub trajectory: u32,
    /// True label name.
    pub true_label: String,
    /// Predicted label name.
    pub predicted_label: String,
    /// Time (s).
    pub t: Vec<f64>,
    /// Observed xyz (m).
    pub observed: Vec<[f64; 3]>,
    /// Observer names (label names of their modes).
    pub observers: Vec<String>,
    /// Per observer, one-step-ahead predicted xyz (m).
    pub predicted: Vec<Vec<[f64; 3]>>,
    /// Per observer, residual RMSE (m).
    pub rmse: Vec<f64>,
}

/// The likelihood-ratio detector of a bank on one trajectory: each fault observer's CUSUM
/// against the nominal observer over time, and its alarm level.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectionTrace {
    /// Test set.
    pub set: String,
    /// The bank (method name).
    pub method: String,
    /// Trajectory id.
    pub trajectory: u32,
    /// True label name.
    pub true_label: String,
    /// Predicted label name.
    pub predicted_label: String,
    /// Time (s).
    pub t: Vec<f64>,
    /// The fault observers (label names of their modes).
    pub observers: Vec<String>,
    /// Per fault observer, its CUSUM at every step.
    pub cusums: Vec<Vec<f64>>,
    /// Alarm level.
    pub threshold: f64,
    /// Alarm time (s).
    pub detection_s: Option<f64>,
    /// Onset estimate (s).
    pub onset_estimate_s: Option<f64>,
    /// True onset (s), for faulty runs.
    pub true_onset_s: Option<f64>,
}

/// Free run of the surrogate against the truth on one trajectory (the paper's Fig. 3 style).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FreeRunTrace {
    /// `twin` or `real`.
    pub source: String,
    /// Trajectory id.
    pub trajectory: u32,
    /// Time (s).
    pub t: Vec<f64>,
    /// True xyz (m).
    pub truth: Vec<[f64; 3]>,
    /// Free-running surrogate xyz (m).
    pub free_run: Vec<[f64; 3]>,
}

/// Everything the figures are drawn from, saved as `traces.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Traces {
    /// Observer estimates on selected trajectories.
    pub observers: Vec<ObserverTrace>,
    /// Surrogate free runs.
    pub free_runs: Vec<FreeRunTrace>,
    /// Twin fidelity, if measured.
    pub fidelity: Option<Fidelity>,
    /// For a sweep: (xyz noise std in m, set, method, accuracy, correct, n).
    #[serde(default)]
    pub sweep: Vec<SweepPoint>,
    /// Likelihood-ratio detector traces on selected trajectories.
    #[serde(default)]
    pub detections: Vec<DetectionTrace>,
}

/// One method on one test set at one point of a sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepPoint {
    /// Sensor noise standard deviation (m).
    pub xyz_std: f64,
    /// The surrogate's seed, when the sweep varies it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub surrogate_seed: Option<u64>,
    /// The classifier's seed, when the sweep varies it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub classifier_seed: Option<u64>,
    /// Test set.
    pub set: String,
    /// Method.
    pub method: String,
    /// Accuracy.
    pub accuracy: f64,
    /// Correct count.
    pub correct: usize,
    /// Set size.
    pub n: usize,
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

/// Copies the hand-written [`files::NOTES`] of the results directory `previous` (if it has one)
/// into `staged`, the directory that is about to replace it.
pub fn keep_notes(previous: &Path, staged: &Path) -> Result<(), ExperimentError> {
    let from = previous.join(files::NOTES);
    if !from.is_file() {
        return Ok(());
    }
    let to = staged.join(files::NOTES);
    std::fs::copy(&from, &to)
        .map(|_| ())
        .map_err(|e| ExperimentError::io(&to, "cannot carry the notes over", e))
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map_or(String::new(), |v| format!("{v:.4}"))
}

fn join(v: &[f64], digits: usize) -> String {
    v.iter()
        .map(|x| format!("{x:.digits$}"))
        .collect::<Vec<_>>()
        .join(";")
}

/// `predictions.csv`: vectors are `;`-separated inside their column.
pub fn predictions_csv(rows: &[Prediction]) -> String {
    let mut s = String::from(
        "set,method,trajectory,true_label,predicted_label,correct,rmse_m,probabilities,detection_s,onset_estimate_s,true_onset_s,flag\n",
    );
    for r in rows {
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.set,
            r.method,
            r.trajectory,
            r.true_label,
            r.predicted_label,
            u8::from(r.true_label == r.predicted_label),
            join(&r.rmse, 7),
            join(&r.probabilities, 4),
            fmt_opt(r.detection_s),
            fmt_opt(r.onset_estimate_s),
            fmt_opt(r.true_onset_s),
            r.flag.replace(',', ";"),
        ));
    }
    s
}

/// Parses [`predictions_csv`] back.
pub fn parse_predictions_csv(text: &str, path: &Path) -> Result<Vec<Prediction>, ExperimentError> {
    let bad = |line: usize, problem: String| ExperimentError::Format {
        path: path.to_path_buf(),
        problem: format!("line {line}: {problem}"),
    };
    let vec = |s: &str, line: usize| -> Result<Vec<f64>, ExperimentError> {
        if s.is_empty() {
            return Ok(Vec::new());
        }
        s.split(';')
            .map(|v| {
                v.parse()
                    .map_err(|_| bad(line, format!("`{v}` is not a number")))
            })
            .collect()
    };
    let opt = |s: &str, line: usize| -> Result<Option<f64>, ExperimentError> {
        if s.is_empty() {
            Ok(None)
        } else {
            s.parse()
                .map(Some)
                .map_err(|_| bad(line, format!("`{s}` is not a number")))
        }
    };
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let n = i + 1;
        let f: Vec<&str> = line.split(',').collect();
        // Files written before the `flag` column have 11 fields.
        if !(f.len() == 11 || f.len() == 12) {
            return Err(bad(
                n,
                format!(
                    "{} fields where 12 (11 without `flag`) were expected",
                    f.len()
                ),
            ));
        }
        out.push(Prediction {
            set: f[0].into(),
            method: f[1].into(),
            trajectory: f[2]
                .parse()
                .map_err(|_| bad(n, format!("trajectory `{}` is not an integer", f[2])))?,
            true_label: f[3].into(),
            predicted_label: f[4].into(),
            rmse: vec(f[6], n)?,
            probabilities: vec(f[7], n)?,
            detection_s: opt(f[8], n)?,
            onset_estimate_s: opt(f[9], n)?,
            true_onset_s: opt(f[10], n)?,
            flag: f.get(11).map_or_else(String::new, |s| (*s).to_string()),
        });
    }
    Ok(out)
}

/// `timing.csv`.
pub fn timing_csv(rows: &[Timing]) -> String {
    let mut s = String::from("what,set,seconds_per_trajectory,trajectories\n");
    for r in rows {
        s.push_str(&format!(
            "{},{},{:.6e},{}\n",
            r.what, r.set, r.seconds_per_trajectory, r.trajectories
        ));
    }
    s
}

/// Parses [`timing_csv`] back.
pub fn parse_timing_csv(text: &str, path: &Path) -> Result<Vec<Timing>, ExperimentError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let bad = || ExperimentError::Format {
            path: path.to_path_buf(),
            problem: format!(
                "line {}: expected what,set,seconds_per_trajectory,trajectories",
                i + 1
            ),
        };
        if f.len() != 4 {
            return Err(bad());
        }
        out.push(Timing {
            what: f[0].into(),
            set: f[1].into(),
            seconds_per_trajectory: f[2].parse().map_err(|_| bad())?,
            trajectories: f[3].parse().map_err(|_| bad())?,
        });
    }
    Ok(out)
}

/// Writes a JSON file atomically.
pub fn write_json(path: &Path, value: &impl Serialize) -> Result<(), ExperimentError> {
    let bytes = serde_json::to_vec_pretty(value).map_err(|source| ExperimentError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    write_file_atomic(path, &bytes)?;
    Ok(())
}

/// Reads a JSON file.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, ExperimentError> {
    let text =
        std::fs::read_to_string(path).map_err(|e| ExperimentError::io(path, "cannot read", e))?;
    serde_json::from_str(&text).map_err(|source| ExperimentError::Json {
        path: path.to_path_buf(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_interval_matches_known_values() {
        // 47/50: the standard Wilson 95 % interval is (0.8378, 0.9794).
        let (lo, hi) = wilson_interval(47, 50);
        assert!(
            (lo - 0.8378).abs() < 1e-3 && (hi - 0.9794).abs() < 1e-3,
            "{lo} {hi}"
        );
        let (lo, hi) = wilson_interval(50, 50);
        assert!(
            (hi - 1.0).abs() < 1e-12 && (lo - 0.9287).abs() < 1e-3,
            "{lo}"
        );
        assert_eq!(wilson_interval(0, 0), (0.0, 1.0));
    }

    #[test]
    fn confusion_and_counts() {
        let pairs = [(0, 0), (0, 1), (1, 1), (2, 1), (2, 2)];
        let m = MethodMetrics::from_pairs(&pairs, 3, 0.1);
        assert_eq!(m.correct, 3);
        assert_eq!(
            m.confusion,
            vec![vec![1, 1, 0], vec![0, 1, 0], vec![0, 1, 1]]
        );
        assert_eq!(m.detection_correct, Some(4));
        assert_eq!(
            m.isolation,
            Some(Isolation {
                detected: 3,
                correct: 2
            })
        );
        assert_eq!(m.confusion.iter().flatten().sum::<usize>(), 5);
    }

    #[test]
    fn predictions_round_trip() {
        let rows = vec![Prediction {
            set: "twin_test".into(),
            method: method::MEKF_SURROGATE.into(),
            trajectory: 3,
            true_label: "healthy".into(),
            predicted_label: "motor_1_stuck".into(),
            rmse: vec![0.001, 0.0002],
            probabilities: vec![0.1, 0.9],
            detection_s: Some(0.75),
            onset_estimate_s: None,
            true_onset_s: None,
            flag: "motor_2_stuck diverged at 1.25 s".into(),
        }];
        let back = parse_predictions_csv(&predictions_csv(&rows), Path::new("p.csv")).unwrap();
        assert_eq!(back, rows);
        // A file from before the `flag` column still reads, with no flags.
        let old = "h\ntwin_test,m,3,healthy,healthy,1,0.1;0.2,0.5;0.5,,,\n";
        let back = parse_predictions_csv(old, Path::new("p.csv")).unwrap();
        assert_eq!(back[0].flag, "");
        assert_eq!(back[0].rmse, vec![0.1, 0.2]);
        let err = parse_predictions_csv("h\n1,2\n", Path::new("p.csv")).unwrap_err();
        assert!(err.to_string().contains("line 2"));
    }
}
