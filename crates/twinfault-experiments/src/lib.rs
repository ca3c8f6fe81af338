//! Experiments of twinfault: TOML configurations, cached stages (generate → import → train
//! surrogate → train classifier → calibrate → evaluate), the fidelity measurement, the two
//! filter models (surrogate and physics twin), metrics and results files.
#![warn(missing_docs)]

pub mod artifacts;
pub mod cache;
mod calibrate_stage;
mod classifier_stage;
pub mod compare;
pub mod config;
pub mod datasets;
pub mod diagnose;
mod error;
pub mod evaluate;
mod evaluate_stage;
pub mod fidelity;
mod keys;
pub mod models;
mod pipeline;
pub mod pool;
mod prepare;
mod priced;
pub mod report;
pub mod results;
pub mod runner;
pub mod selection;
pub mod servo_fit;
pub mod shard;
pub mod stage;
pub mod sweep;
pub mod tools;

pub use twinfault_results::stats;

pub use config::{Experiment, ExperimentConfig};
pub use error::ExperimentError;
pub use runner::{collect, run, run_shard};
pub use shard::{Shard, ShardSummary};
pub use stage::{RunOptions, RunSummary, Stage};
