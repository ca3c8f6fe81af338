//! The drivers behind the command line's tools: each loads its inputs, computes, writes its
//! outputs atomically and returns what the command prints, as a value that implements
//! [`Display`](std::fmt::Display). The binary only parses the flags and prints.

pub mod bench;
pub mod diagnose;
pub mod fidelity;
pub mod generate;
pub mod import;
pub mod run_report;
pub mod servo_fit;

use std::path::{Path, PathBuf};

use crate::config::Experiment;
use crate::error::ExperimentError;

/// A file shipped in the repository (`robots/...`, `experiments/...`): in the source tree the
/// binary was built from, so that the tools find it from any working directory; only when that
/// tree is gone (a binary copied elsewhere), the relative path, which the error then names as a
/// user would expect it.
pub fn shipped(relative: &Path) -> PathBuf {
    let built_from = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(relative);
    if built_from.exists() {
        built_from
    } else {
        relative.to_path_buf()
    }
}

/// `out`, else `results/NAME-SUFFIX`.
fn out_or_default(out: Option<PathBuf>, exp: &Experiment, suffix: &str) -> PathBuf {
    out.unwrap_or_else(|| PathBuf::from("results").join(format!("{}-{suffix}", exp.config.name)))
}

/// Creates the output folder.
fn create_out(out: &Path) -> Result<(), ExperimentError> {
    std::fs::create_dir_all(out).map_err(|e| ExperimentError::io(out, "cannot create", e))
}

/// Fails unless the experiment has a `[real]` section (`purpose` says why it is needed).
fn require_real(exp: &Experiment, purpose: &'static str) -> Result<(), ExperimentError> {
    match exp.config.real {
        Some(_) => Ok(()),
        None => Err(ExperimentError::NoRealSection {
            path: exp.path.clone(),
            purpose,
        }),
    }
}
