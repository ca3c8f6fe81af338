//! The LSTM-only classifier baseline (issue 5; Court et al. 2024): stacked LSTMs over the
//! standardized, downsampled commands and end-effector positions, a linear head on the pooled
//! hidden state, softmax over the labels.
//!
//! - [`config`]: [`ClassifierConfig`] (the group's published configuration as the default).
//! - [`data`]: features and standardization.
//! - [`model`]: the burn network, the trained [`Classifier`], save/load.
//! - [`training`]: [`train_classifier`] and its report; `backprop`: its hand-written gradients
//!   (`trainer = "kernel"`).
//! - [`inference`]: [`Classifier::predict`], timing, accuracy.

mod backprop;
pub mod config;
pub mod data;
pub mod inference;
pub mod model;
pub mod training;

pub use config::{ClassifierConfig, Pooling};
pub use model::Classifier;
pub use training::{ClassifierEpoch, ClassifierReport, train_classifier};
