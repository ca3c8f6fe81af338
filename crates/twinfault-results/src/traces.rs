//! `traces.json`: the data every figure is drawn from, so that `twinfault plot` redraws them
//! without recomputing; and the twin's fidelity report.

use serde::{Deserialize, Serialize};

use crate::tables::csv_text;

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

/// Replay error of one real run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FidelityRow {
    /// Trajectory id of the real run.
    pub trajectory: u32,
    /// RMSE per diagnosed joint (degrees).
    pub joint_rmse_deg: Vec<f64>,
    /// RMSE of the end-effector position (mm, Euclidean per step).
    pub xyz_rmse_mm: f64,
}

/// The fidelity report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Fidelity {
    /// One row per healthy real run.
    pub runs: Vec<FidelityRow>,
    /// Over all runs: RMSE per joint (degrees).
    pub joint_rmse_deg: Vec<f64>,
    /// Over all runs: end-effector RMSE (mm).
    pub xyz_rmse_mm: f64,
    /// The run drawn in the figure, with time, measured and replayed joints (rad) and xyz (m).
    pub example: FidelityTrace,
}

/// One run, measured and replayed, for the figure.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct FidelityTrace {
    /// Trajectory id.
    pub trajectory: u32,
    /// Time (s).
    pub t: Vec<f64>,
    /// Measured joint angles, per diagnosed joint (rad).
    pub real_joints: Vec<Vec<f64>>,
    /// Replayed joint angles (rad).
    pub twin_joints: Vec<Vec<f64>>,
    /// Commands (rad).
    pub commands: Vec<Vec<f64>>,
    /// Measured xyz (m).
    pub real_xyz: Vec<[f64; 3]>,
    /// Replayed xyz (m).
    pub twin_xyz: Vec<[f64; 3]>,
}

impl Fidelity {
    /// The per-run table as CSV, one row per run (the overall RMSEs are in `metrics.json`'s
    /// `twin.fidelity` and in this report).
    pub fn to_csv(&self) -> String {
        let m = self.joint_rmse_deg.len();
        let mut header = vec!["run".to_string()];
        header.extend((1..=m).map(|j| format!("joint_{j}_rmse_deg")));
        header.push("xyz_rmse_mm".into());
        let rows = self.runs.iter().map(|r| {
            let mut row = vec![r.trajectory.to_string()];
            row.extend(r.joint_rmse_deg.iter().map(|v| format!("{v:.4}")));
            row.push(format!("{:.3}", r.xyz_rmse_mm));
            row
        });
        csv_text(&header, rows)
    }
}
