//! The files a stage leaves behind for the next: the trained bank (`runs/NAME/models`, what
//! `twinfault diagnose` loads) and the metadata saved beside a dataset or a classifier.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use twinfault_filter::{BankConfig, Calibration};

use crate::error::ExperimentError;
use crate::selection::{ClipRow, SelectionRow};
pub use twinfault_results::{DetectorRow, GenerateMeta};

/// The trained bank as `runs/NAME/models/bank.json`: what `twinfault diagnose` loads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BankModels {
    /// Number of diagnosed motors.
    pub diagnosed: usize,
    /// Label names by id.
    pub labels: BTreeMap<u8, String>,
    /// The standard bank, thresholds and noise filled in.
    pub standard: BankConfig,
    /// The augmented bank.
    pub augmented: Option<BankConfig>,
    /// Calibration of the standard bank.
    pub calibration: Calibration,
    /// Calibration of the augmented bank.
    pub augmented_calibration: Option<Calibration>,
    /// The physics-twin bank, if calibrated.
    pub physics: Option<BankConfig>,
    /// Its calibration.
    pub physics_calibration: Option<Calibration>,
    /// Process-noise variances estimated for the surrogate (per state component).
    pub surrogate_q: Vec<f64>,
    /// The candidates tried on the twin calibration split, and which were kept.
    pub selection: Vec<SelectionRow>,
    /// The augmented bank's likelihood-ratio clips tried on the twin calibration split.
    #[serde(default)]
    pub detector_selection: Vec<DetectorRow>,
    /// The selection criterion's clips tried per bank (nested cross-validation).
    #[serde(default)]
    pub margin_clips: Vec<ClipRow>,
    /// Whether the surrogate banks measure the joint readings beside the end effector (the
    /// variant of `bank.joint_reading_noise_deg`).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub reads_joints: bool,
}

impl BankModels {
    /// The surrogate banks' model from `step` and their input.
    pub fn surrogate(
        &self,
        step: twinfault_learn::SurrogateStep<f32>,
    ) -> (
        crate::models::SurrogateModel,
        crate::evaluate::SurrogateInput,
    ) {
        let input = crate::evaluate::SurrogateInput {
            diagnosed: self.diagnosed,
        };
        (
            crate::models::SurrogateModel::new(step).reading_joints(self.reads_joints),
            input,
        )
    }
}

/// File name of [`BankModels`] in a models directory.
pub const BANK_FILE: &str = "bank.json";
/// Sub-directory of the surrogate in a models directory.
pub const SURROGATE_DIR: &str = "surrogate";
/// Sub-directory of the kept classifier in a models directory.
pub const CLASSIFIER_DIR: &str = "classifier";

pub(crate) fn read_meta<T: serde::de::DeserializeOwned>(dir: &Path) -> Result<T, ExperimentError> {
    crate::results::read_json(&dir.join("meta.json"))
}

/// What the classifier stage keeps besides the model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassifierStageMeta {
    /// Seeds trained.
    pub seeds: Vec<u64>,
    /// Validation accuracy per seed.
    pub val_accuracy: Vec<f64>,
    /// Training seconds per seed.
    pub train_seconds: Vec<f64>,
    /// Seed of the kept model (best validation accuracy).
    pub kept_seed: u64,
    /// Per seed, per test set: (correct, n).
    pub test_counts: Vec<BTreeMap<String, (usize, usize)>>,
}
