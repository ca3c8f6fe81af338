//! Small saved model folders for the load tests (`fuzz_models.rs`, `malformed_models.rs`): an
//! untrained surrogate (hidden size 8) and a classifier trained for one epoch on two labels.
#![allow(dead_code)]

use std::path::Path;

use twinfault_learn::surrogate::data::Normalization;
use twinfault_learn::{ClassifierConfig, Surrogate, SurrogateConfig, train_classifier};

use super::synthetic::{self, DIAGNOSED};

/// Saves the surrogate into `dir`.
pub fn surrogate(dir: &Path) {
    let data = synthetic::dataset(&[0], 2, 120, 7);
    let refs: Vec<_> = data.iter().collect();
    let config = SurrogateConfig {
        hidden_size: 8,
        quiet: true,
        ..Default::default()
    };
    Surrogate::untrained(Normalization::fit(&refs, DIAGNOSED), &config)
        .expect("an untrained surrogate")
        .save(dir)
        .expect("saves");
}

/// Saves the classifier into `dir`.
pub fn classifier(dir: &Path) {
    let data = synthetic::dataset(&[0, 1], 3, 120, 7);
    let config = ClassifierConfig {
        hidden_size: 8,
        layers: 1,
        epochs: 1,
        batch_size: 4,
        quiet: true,
        ..Default::default()
    };
    train_classifier(&data, DIAGNOSED, &config)
        .expect("a tiny classifier trains")
        .0
        .save(dir)
        .expect("saves");
}
