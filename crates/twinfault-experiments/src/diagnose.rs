//! `twinfault diagnose --models DIR DATASET`: the trained bank on any dataset in our format.

use std::path::Path;

use twinfault_data::{Dataset, Trajectory};
use twinfault_learn::Surrogate;
use twinfault_results::{ObserverTrace, csv_text};

use crate::artifacts::{BANK_FILE, BankModels, SURROGATE_DIR};
use crate::error::ExperimentError;
use crate::evaluate::{UNDECIDED, mode_label, numerical_flag, observer_trace, run_bank};

/// One row of the diagnosis table.
#[derive(Debug, Clone, PartialEq)]
pub struct DiagnosisRow {
    /// Trajectory id.
    pub trajectory: u32,
    /// True label name, when the dataset has labels.
    pub true_label: Option<String>,
    /// Predicted label name.
    pub predicted_label: String,
    /// Residual RMSE per observer (m).
    pub rmse: Vec<f64>,
    /// Detection time (s).
    pub detection_s: Option<f64>,
    /// Onset estimate (s).
    pub onset_estimate_s: Option<f64>,
    /// Mode probability per observer.
    pub probabilities: Vec<f64>,
    /// What failed numerically, if anything (see [`crate::evaluate::numerical_flag`]).
    pub flag: String,
}

/// Which of the trained surrogate banks diagnoses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BankChoice {
    /// The augmented bank when the models have one (the faster one, with no onset estimate),
    /// else the paper's. Which is more accurate depends on the experiment (README's tables).
    #[default]
    Recommended,
    /// The paper's bank: stuck observers holding the motor's last command from the onset
    /// estimate (`bank.json` `standard`).
    Standard,
    /// The stuck observers estimate the stuck angle as a filter state; detection by their
    /// likelihood ratio against the nominal observer (`bank.json` `augmented`).
    Augmented,
}

/// The diagnosis of every trajectory by `choice`'s bank, and the observer names.
pub fn diagnose(
    models: &Path,
    dataset: &Path,
    choice: BankChoice,
) -> Result<(Vec<String>, Vec<DiagnosisRow>), ExperimentError> {
    let diagnosis = diagnose_traced(models, dataset, choice, &[])?;
    Ok((diagnosis.observers, diagnosis.rows))
}

/// What [`diagnose_traced`] found.
#[derive(Debug, Clone)]
pub struct TracedDiagnosis {
    /// Observer names (label names of their modes), in the bank's order.
    pub observers: Vec<String>,
    /// One row per trajectory of the dataset.
    pub rows: Vec<DiagnosisRow>,
    /// Per traced trajectory (in the order asked for), every observer's one-step prediction of
    /// the end effector against the observed one; their set is the dataset folder's name.
    pub traces: Vec<ObserverTrace>,
}

/// [`diagnose`], with the observers of the trajectories `trace` (by id) traced step by step:
/// each traced trajectory runs again with tracing on, and its diagnosis is the same as without.
/// An id the dataset lacks is an error before anything runs.
pub fn diagnose_traced(
    models: &Path,
    dataset: &Path,
    choice: BankChoice,
    trace: &[u32],
) -> Result<TracedDiagnosis, ExperimentError> {
    let bank_file = models.join(BANK_FILE);
    let bank: BankModels = crate::results::read_json(&bank_file)?;
    let config = match choice {
        BankChoice::Recommended => bank.augmented.as_ref().unwrap_or(&bank.standard),
        BankChoice::Standard => &bank.standard,
        BankChoice::Augmented => {
            bank.augmented
                .as_ref()
                .ok_or_else(|| ExperimentError::Format {
                    path: bank_file.clone(),
                    problem:
                        "has no `augmented` bank (its experiment ran with `bank.augmented = false`)"
                            .to_string(),
                })?
        }
    };
    let surrogate = Surrogate::load(&models.join(SURROGATE_DIR))?;
    let data = Dataset::read(dataset)?;
    let m = bank.diagnosed;
    if data.manifest.robot.diagnosed < m || data.manifest.robot.joints.len() < m {
        return Err(ExperimentError::Format {
            path: dataset.to_path_buf(),
            problem: format!(
                "the dataset has {} diagnosed motors; the models diagnose {m}",
                data.manifest.robot.diagnosed
            ),
        });
    }
    let refs: Vec<&Trajectory> = data.trajectories.iter().collect();
    let traced = trace
        .iter()
        .map(|&id| {
            refs.iter()
                .copied()
                .find(|t| t.id == id)
                .ok_or_else(|| ExperimentError::Format {
                    path: dataset.to_path_buf(),
                    problem: format!(
                        "has no trajectory {id} to trace (its {} trajectories have ids {})",
                        refs.len(),
                        id_span(&refs)
                    ),
                })
        })
        .collect::<Result<Vec<&Trajectory>, _>>()?;
    let (model, input) = bank.surrogate(surrogate.to_step::<f32>());
    let verdicts = run_bank(&model, &input, config, m, &refs, &|| {})?;
    let name = |id: u8| {
        bank.labels
            .get(&id)
            .cloned()
            .unwrap_or_else(|| format!("label_{id}"))
    };
    let observers: Vec<String> = config
        .modes
        .iter()
        .map(|&mode| name(mode_label(mode, m)))
        .collect();
    let dt = data.manifest.dt;
    let has_labels = !data.manifest.counts.is_empty();
    let rows = refs
        .iter()
        .zip(verdicts)
        .map(|(tr, v)| {
            let d = v.diagnosis;
            DiagnosisRow {
                trajectory: tr.id,
                true_label: has_labels.then(|| name(tr.label)),
                predicted_label: if d.is_undecided() {
                    UNDECIDED.to_string()
                } else {
                    name(d.predicted_mode().map_or(0, |mode| mode_label(mode, m)))
                },
                rmse: d.rmse.clone(),
                detection_s: d.detection_step.map(|s| (s + 1) as f64 * dt),
                onset_estimate_s: d.onset_estimate.map(|s| (s + 1) as f64 * dt),
                probabilities: d.probabilities.clone(),
                flag: numerical_flag(&d, m, &name, dt),
            }
        })
        .collect();
    let mut traced_cfg = config.clone();
    traced_cfg.trace = true;
    let set = dataset.file_name().map_or_else(
        || "dataset".to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    let verdicts = run_bank(&model, &input, &traced_cfg, m, &traced, &|| {})?;
    let traces = traced
        .iter()
        .zip(&verdicts)
        .filter_map(|(tr, v)| observer_trace(&set, tr, v, m, &name))
        .collect();
    Ok(TracedDiagnosis {
        observers,
        rows,
        traces,
    })
}

/// The ids of `trajectories` as `a–b`, or `from a to b, not all in between` when they are not
/// one contiguous range.
fn id_span(trajectories: &[&Trajectory]) -> String {
    let (Some(lo), Some(hi)) = (
        trajectories.iter().map(|t| t.id).min(),
        trajectories.iter().map(|t| t.id).max(),
    ) else {
        return "none".into();
    };
    if (hi - lo) as usize + 1 == trajectories.len() {
        format!("{lo}–{hi}")
    } else {
        format!("from {lo} to {hi}, not all in between")
    }
}

/// The diagnosis table as CSV.
pub fn diagnosis_csv(observers: &[String], rows: &[DiagnosisRow]) -> String {
    let mut header: Vec<String> = ["trajectory", "true_label", "predicted_label"]
        .map(String::from)
        .to_vec();
    header.extend(observers.iter().map(|o| format!("rmse_mm_{o}")));
    header.extend(["detection_s", "onset_estimate_s"].map(String::from));
    header.extend(observers.iter().map(|o| format!("p_{o}")));
    header.push("flag".into());
    let opt = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v:.2}"));
    csv_text(
        &header,
        rows.iter().map(|r| {
            let mut row = vec![
                r.trajectory.to_string(),
                r.true_label.clone().unwrap_or_default(),
                r.predicted_label.clone(),
            ];
            row.extend(r.rmse.iter().map(|v| format!("{:.4}", v * 1e3)));
            row.extend([opt(r.detection_s), opt(r.onset_estimate_s)]);
            row.extend(r.probabilities.iter().map(|p| format!("{p:.4}")));
            row.push(r.flag.clone());
            row
        }),
    )
}
