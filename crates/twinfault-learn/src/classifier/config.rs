//! [`ClassifierConfig`]: the LSTM classifier baseline's architecture and training.

use serde::{Deserialize, Serialize};

use crate::error::LearnError;
use crate::surrogate::config::Trainer;

/// How the sequence of hidden states becomes the input of the classification head.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Pooling {
    /// The last layer's hidden state at the last step (Keras' `return_sequences=False`).
    Last,
    /// The mean of the last layer's hidden states over all steps.
    Mean,
}

/// The LSTM-only classifier baseline. Defaults: the research group's published configuration
/// (Court et al. 2024): two stacked LSTM(100), dropout 0.1, Adam, 30 epochs, batch 32,
/// standardized inputs, features = commands of motors 1..M plus the end-effector x, y, z.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClassifierConfig {
    /// LSTM hidden size (default: `100`).
    pub hidden_size: usize,
    /// Stacked LSTM layers (default: `2`).
    pub layers: usize,
    /// Dropout on each LSTM layer's output sequence, before the next layer and the head
    /// (default: `0.1`).
    pub dropout: f64,
    /// Head input (default: `last`).
    pub pooling: Pooling,
    /// Maximum epochs (default: `30`).
    pub epochs: usize,
    /// Trajectories per optimizer step (default: `32`).
    pub batch_size: usize,
    /// Adam learning rate (default: `0.001`, Keras' default).
    pub learning_rate: f64,
    /// Keep every `downsample`-th sample of each trajectory (default: `10`: 1000 steps at
    /// 0.01 s become 100 steps at 0.1 s, so one 5-class 2000-trajectory run fits in 10 minutes on
    /// the project's 2-core CPU).
    pub downsample: usize,
    /// Epochs without a better validation loss before stopping (default: `5`).
    pub patience: usize,
    /// Fraction of the trajectories held out for validation, stratified by label
    /// (default: `0.2`).
    pub validation_fraction: f64,
    /// Seed of every random choice: weights, split, batches, dropout masks (default: `0`).
    pub seed: u64,
    /// Wall-clock guard: training stops after the first epoch that ends past this many seconds,
    /// keeping the best model so far (default: `570.0`).
    pub max_train_seconds: f64,
    /// What computes the gradients (default: `burn`; not written out when it is, so configs
    /// saved before the choice existed read and resolve as before).
    #[serde(skip_serializing_if = "Trainer::is_burn")]
    pub trainer: Trainer,
    /// Hide the progress bar (default: `false`).
    pub quiet: bool,
}

impl Default for ClassifierConfig {
    fn default() -> Self {
        Self {
            hidden_size: 100,
            layers: 2,
            dropout: 0.1,
            pooling: Pooling::Last,
            epochs: 30,
            batch_size: 32,
            learning_rate: 0.001,
            downsample: 10,
            patience: 5,
            validation_fraction: 0.2,
            seed: 0,
            max_train_seconds: 570.0,
            trainer: Trainer::Burn,
            quiet: false,
        }
    }
}

impl ClassifierConfig {
    /// Checks every field; the error names the first bad one and its allowed range.
    pub fn check(&self) -> Result<(), LearnError> {
        if !(1..=1024).contains(&self.hidden_size) {
            return Err(LearnError::config(
                "hidden_size",
                self.hidden_size,
                "1..=1024",
            ));
        }
        if !(1..=4).contains(&self.layers) {
            return Err(LearnError::config("layers", self.layers, "1..=4"));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Err(LearnError::config("dropout", self.dropout, "[0, 1)"));
        }
        if self.epochs == 0 {
            return Err(LearnError::config("epochs", self.epochs, ">= 1"));
        }
        if self.batch_size == 0 {
            return Err(LearnError::config("batch_size", self.batch_size, ">= 1"));
        }
        if !(self.learning_rate > 0.0 && self.learning_rate <= 1.0) {
            return Err(LearnError::config(
                "learning_rate",
                self.learning_rate,
                "(0, 1]",
            ));
        }
        if self.downsample == 0 {
            return Err(LearnError::config("downsample", self.downsample, ">= 1"));
        }
        if !(self.validation_fraction > 0.0 && self.validation_fraction < 1.0) {
            return Err(LearnError::config(
                "validation_fraction",
                self.validation_fraction,
                "(0, 1)",
            ));
        }
        if self.max_train_seconds.is_nan() || self.max_train_seconds <= 0.0 {
            return Err(LearnError::config(
                "max_train_seconds",
                self.max_train_seconds,
                "> 0",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn published_defaults_and_named_errors() {
        let c = ClassifierConfig::default();
        c.check().unwrap();
        assert_eq!(
            (c.hidden_size, c.layers, c.epochs, c.batch_size),
            (100, 2, 30, 32)
        );
        let msg = ClassifierConfig { dropout: 1.0, ..c }
            .check()
            .unwrap_err()
            .to_string();
        assert!(msg.contains("dropout") && msg.contains("[0, 1)"), "{msg}");
        assert!(serde_json::from_str::<ClassifierConfig>(r#"{"dropuot": 0.2}"#).is_err());
    }
}
