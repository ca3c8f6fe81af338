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
    /// Per diagnosed motor, how far the healthy runs' moves end from their command against the
    /// gravity torque the joint carries, measured and replayed (empty in results written before
    /// it was measured).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sag: Vec<SagRow>,
    /// Every end of a move behind `sag`, for the figure.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sag_points: Vec<SagPoint>,
    /// Per motor with steady-state-error runs among the real ones: the faulty motor's end-of-move
    /// error, measured, and replayed in the twin with the twin's steady-state-error fault.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub steady_state_error: Vec<PlateauRow>,
}

/// One move's end in a healthy real run: the gravity torque on a motor's joint at the commanded
/// pose, and the angle the joint ends past its command, measured and in the twin's replay.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SagPoint {
    /// Trajectory id of the real run.
    pub trajectory: u32,
    /// Motor (1-based).
    pub motor: usize,
    /// Gravity torque about the joint's axis (N·m).
    pub gravity_torque_nm: f64,
    /// Measured position minus command at the move's end (degrees).
    pub real_error_deg: f64,
    /// Replayed position minus command (degrees).
    pub twin_error_deg: f64,
}

/// One motor's sag: the end-of-move errors of the healthy real runs against gravity, measured
/// and replayed. The compliance is the least-squares slope through the origin (a servo of
/// stiffness `k` sags `τ / k`); the residual is what that line leaves unexplained.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SagRow {
    /// Motor (1-based).
    pub motor: usize,
    /// Move ends measured (the command at rest for at least 0.3 s before).
    pub moves: usize,
    /// Range of the gravity torque over those poses (N·m).
    pub gravity_torque_nm: [f64; 2],
    /// Measured compliance (degrees per N·m).
    pub real_deg_per_nm: f64,
    /// Replayed compliance (degrees per N·m).
    pub twin_deg_per_nm: f64,
    /// Median |measured end-of-move error| (degrees).
    pub real_median_abs_deg: f64,
    /// Median |replayed end-of-move error| (degrees).
    pub twin_median_abs_deg: f64,
    /// RMS of the measured end-of-move errors (degrees).
    pub real_rms_deg: f64,
    /// RMS of the replayed ones (degrees).
    pub twin_rms_deg: f64,
    /// RMS of the measured errors about the measured gravity line (degrees).
    pub real_residual_rms_deg: f64,
    /// RMS of the replayed errors about the replayed gravity line (degrees).
    pub twin_residual_rms_deg: f64,
}

/// The steady-state-error fault of one motor at the ends of moves: measured on the real runs of
/// that label, and replayed in the twin with an offset drawn per movement from the twin's fault
/// configuration; the same motor's errors in the healthy runs for scale.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlateauRow {
    /// Motor (1-based).
    pub motor: usize,
    /// Move ends measured (as for [`SagRow`]).
    pub moves: usize,
    /// Median |end-of-move error| of the faulty motor, measured (degrees).
    pub real_median_abs_deg: f64,
    /// The same, replayed with the twin's fault (degrees).
    pub twin_median_abs_deg: f64,
    /// 10 % and 90 % quantiles of the measured |error| (degrees).
    pub real_abs_deg_q10_q90: [f64; 2],
    /// 10 % and 90 % quantiles of the replayed |error| (degrees).
    pub twin_abs_deg_q10_q90: [f64; 2],
    /// Median |end-of-move error| of this motor in the healthy real runs (degrees).
    pub healthy_median_abs_deg: f64,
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
    /// The sag and steady-state-error tables as markdown (empty when neither was measured).
    pub fn sag_markdown(&self) -> String {
        use std::fmt::Write as _;
        let mut s = String::new();
        if !self.sag.is_empty() {
            s.push_str(
                "### Ends of moves against gravity (healthy real runs, and their replay)\n\n\
                 Position minus command where a move ends (the command at rest ≥ 0.3 s), against \
                 the gravity torque on the joint at the commanded pose; compliance = slope of the \
                 least-squares line through the origin, residual = RMS about it.\n\n\
                 | motor | moves | gravity torque (N·m) | compliance real / twin (°/N·m) | \
                 median abs real / twin (°) | RMS real / twin (°) | residual real / twin (°) |\n\
                 |---|---|---|---|---|---|---|\n",
            );
            for r in &self.sag {
                let _ = writeln!(
                    s,
                    "| {} | {} | {:.3} … {:.3} | {:.2} / {:.2} | {:.2} / {:.2} | {:.2} / {:.2} | {:.2} / {:.2} |",
                    r.motor,
                    r.moves,
                    r.gravity_torque_nm[0],
                    r.gravity_torque_nm[1],
                    r.real_deg_per_nm,
                    r.twin_deg_per_nm,
                    r.real_median_abs_deg,
                    r.twin_median_abs_deg,
                    r.real_rms_deg,
                    r.twin_rms_deg,
                    r.real_residual_rms_deg,
                    r.twin_residual_rms_deg
                );
            }
            s.push('\n');
        }
        if !self.steady_state_error.is_empty() {
            s.push_str(
                "### The steady-state-error fault at the ends of moves\n\n\
                 |error| of the faulty motor where a move ends: the real runs of that label, and \
                 their commands replayed in the twin with an offset per movement drawn from \
                 `twin.faults.offset_units`; the same motor in the healthy real runs for scale.\n\n\
                 | motor | moves | median real / twin (°) | 10–90 % real (°) | 10–90 % twin (°) | \
                 healthy real median (°) |\n|---|---|---|---|---|---|\n",
            );
            for r in &self.steady_state_error {
                let _ = writeln!(
                    s,
                    "| {} | {} | {:.2} / {:.2} | {:.2} … {:.2} | {:.2} … {:.2} | {:.2} |",
                    r.motor,
                    r.moves,
                    r.real_median_abs_deg,
                    r.twin_median_abs_deg,
                    r.real_abs_deg_q10_q90[0],
                    r.real_abs_deg_q10_q90[1],
                    r.twin_abs_deg_q10_q90[0],
                    r.twin_abs_deg_q10_q90[1],
                    r.healthy_median_abs_deg
                );
            }
            s.push('\n');
        }
        s
    }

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
