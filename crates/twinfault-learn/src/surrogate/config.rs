//! [`SurrogateConfig`]: every knob of the surrogate's architecture and training.

use serde::{Deserialize, Serialize};

use crate::error::LearnError;

/// What the network's output head predicts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputMode {
    /// The normalized increment `(x_k - x_{k-1} - mean) / sd` (statistics of the training
    /// increments); `x_k = x_{k-1} + mean + sd * y`.
    Increment,
    /// The normalized state itself; `x_k = mean + sd * y`.
    Absolute,
}

/// What computes the training gradients (of the surrogate and of the classifier).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Trainer {
    /// burn's autodiff over the network's tensor graph.
    #[default]
    Burn,
    /// The forward pass and back-propagation through time written out by hand (the networks'
    /// `backprop` modules), with the same Adam: the same loss and gradients up to rounding, without a
    /// tensor graph. The rounding differs, so the trained model does too.
    Kernel,
}

impl Trainer {
    pub(crate) fn is_burn(&self) -> bool {
        *self == Trainer::Burn
    }
}

/// Architecture and training of the LSTM surrogate twin.
///
/// Parsed from JSON or TOML (unknown fields are refused, missing ones take their defaults), then
/// validated with [`SurrogateConfig::check`]. The resolved config is saved beside the model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SurrogateConfig {
    /// LSTM hidden size (default: `64`).
    pub hidden_size: usize,
    /// Stacked LSTM layers (default: `1`).
    pub layers: usize,
    /// What the head predicts (default: `increment`).
    pub output: OutputMode,
    /// Maximum training epochs (default: `60`).
    pub epochs: usize,
    /// Trajectories run side by side, one optimizer step per chunk (default: `32`).
    pub batch_size: usize,
    /// Adam learning rate (default: `0.002`).
    pub learning_rate: f64,
    /// The learning rate at the last epoch as a fraction of `learning_rate`: the rate falls
    /// from `learning_rate` at the first epoch to this fraction of it at epoch `epochs` along a
    /// half cosine (Loshchilov & Hutter's annealing without restarts), so a fixed epoch budget
    /// ends on small steps; `1` keeps the rate constant (default: `1.0`).
    pub final_lr_fraction: f64,
    /// Gradient-norm clipping threshold, 0 for none (default: `1.0`).
    pub grad_clip: f64,
    /// Chunk length of truncated back-propagation through time, and horizon of the closed-loop
    /// loss: each trajectory is run from its start with the memory carried across chunks (as the
    /// filter runs it); in every chunk a free run starts from the true state (default: `100`).
    pub rollout_steps: usize,
    /// Weight of the closed-loop (free-run) loss against the one-step loss (default: `1.0`).
    pub rollout_weight: f64,
    /// Epochs without a better validation loss before stopping (default: `8`).
    pub patience: usize,
    /// Fraction of the healthy trajectories held out for validation, split by trajectory
    /// (default: `0.2`).
    pub validation_fraction: f64,
    /// Seed of every random choice: initial weights, split, windows (default: `0`).
    pub seed: u64,
    /// Wall-clock guard: training stops after the first epoch that ends past this many seconds,
    /// keeping the best model so far (default: `540.0`).
    pub max_train_seconds: f64,
    /// Threads each batch is split over: every thread computes the gradient of its share of the
    /// trajectories on its own copy of the network, and the shares' gradients, weighted by their
    /// size, are summed before the one optimizer step — the batch's gradient, up to rounding. `1`
    /// is the single-threaded training. Part of the configuration, not of the machine (no
    /// `--threads` changes it), because the rounding, and so the trained model, depends on it
    /// (default: `1`).
    pub train_threads: usize,
    /// What computes the gradients (default: `burn`; not written out when it is, so configs
    /// saved before the choice existed read and resolve as before).
    #[serde(skip_serializing_if = "Trainer::is_burn")]
    pub trainer: Trainer,
    /// Hide the progress bar (default: `false`).
    pub quiet: bool,
}

impl Default for SurrogateConfig {
    fn default() -> Self {
        Self {
            hidden_size: 64,
            layers: 1,
            output: OutputMode::Increment,
            epochs: 60,
            batch_size: 32,
            learning_rate: 0.002,
            final_lr_fraction: 1.0,
            grad_clip: 1.0,
            rollout_steps: 100,
            rollout_weight: 1.0,
            patience: 8,
            validation_fraction: 0.2,
            seed: 0,
            max_train_seconds: 540.0,
            train_threads: 1,
            trainer: Trainer::Burn,
            quiet: false,
        }
    }
}

impl SurrogateConfig {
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
        if !(self.final_lr_fraction > 0.0 && self.final_lr_fraction <= 1.0) {
            return Err(LearnError::config(
                "final_lr_fraction",
                self.final_lr_fraction,
                "(0, 1] (1 = constant)",
            ));
        }
        if !(self.grad_clip >= 0.0 && self.grad_clip.is_finite()) {
            return Err(LearnError::config(
                "grad_clip",
                self.grad_clip,
                ">= 0 (0 = off)",
            ));
        }
        if self.rollout_steps == 0 {
            return Err(LearnError::config(
                "rollout_steps",
                self.rollout_steps,
                ">= 1",
            ));
        }
        if !(self.rollout_weight >= 0.0 && self.rollout_weight.is_finite()) {
            return Err(LearnError::config(
                "rollout_weight",
                self.rollout_weight,
                ">= 0",
            ));
        }
        if !(self.validation_fraction > 0.0 && self.validation_fraction < 1.0) {
            return Err(LearnError::config(
                "validation_fraction",
                self.validation_fraction,
                "(0, 1)",
            ));
        }
        if !(1..=64).contains(&self.train_threads) {
            return Err(LearnError::config(
                "train_threads",
                self.train_threads,
                "1..=64",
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

    /// The learning rate of epoch `epoch` (1-based) under the schedule of
    /// [`final_lr_fraction`](Self::final_lr_fraction): exactly `learning_rate` at every epoch
    /// when the fraction is 1.
    pub fn epoch_learning_rate(&self, epoch: usize) -> f64 {
        if self.final_lr_fraction == 1.0 || self.epochs <= 1 {
            return self.learning_rate;
        }
        let progress = (epoch.clamp(1, self.epochs) - 1) as f64 / (self.epochs - 1) as f64;
        let cosine = 0.5 * (1.0 + (std::f64::consts::PI * progress).cos());
        let f = self.final_lr_fraction;
        self.learning_rate * (f + (1.0 - f) * cosine)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_pass_and_bad_fields_are_named() {
        SurrogateConfig::default().check().unwrap();
        let bad = SurrogateConfig {
            validation_fraction: 1.0,
            ..Default::default()
        };
        let msg = bad.check().unwrap_err().to_string();
        assert!(
            msg.contains("validation_fraction") && msg.contains("(0, 1)"),
            "{msg}"
        );
        let parsed: SurrogateConfig = serde_json::from_str(r#"{"hidden_size": 32}"#).unwrap();
        assert_eq!(parsed.hidden_size, 32);
        assert_eq!(parsed.layers, 1);
        assert!(serde_json::from_str::<SurrogateConfig>(r#"{"hiden_size": 32}"#).is_err());
        let bad = SurrogateConfig {
            final_lr_fraction: 0.0,
            ..Default::default()
        };
        assert!(
            bad.check()
                .unwrap_err()
                .to_string()
                .contains("final_lr_fraction")
        );
    }

    #[test]
    fn the_learning_rate_anneals_from_the_first_to_the_last_epoch() {
        let constant = SurrogateConfig::default();
        for epoch in 1..=constant.epochs {
            assert_eq!(constant.epoch_learning_rate(epoch), constant.learning_rate);
        }
        let cosine = SurrogateConfig {
            epochs: 11,
            final_lr_fraction: 0.1,
            ..Default::default()
        };
        let rates: Vec<f64> = (1..=11).map(|e| cosine.epoch_learning_rate(e)).collect();
        assert_eq!(rates[0], cosine.learning_rate);
        assert!((rates[10] - 0.1 * cosine.learning_rate).abs() < 1e-15);
        // Halfway, halfway between the two rates.
        assert!((rates[5] - 0.55 * cosine.learning_rate).abs() < 1e-15);
        assert!(rates.windows(2).all(|w| w[1] < w[0]), "{rates:?}");
    }
}
