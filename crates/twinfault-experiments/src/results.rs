//! What an experiment writes to `results/NAME/`: `metrics.json` (the contract other tools read),
//! `predictions.csv`, `timing.csv`, `report.md`, the traces the figures are drawn from, and
//! `config.resolved.toml`. The types live in the [`twinfault_results`] crate (re-exported here);
//! this module writes them atomically.

use std::path::Path;

use serde::Serialize;
use twinfault_data::write_file_atomic;
pub use twinfault_results::*;

use crate::error::ExperimentError;

/// Copies the hand-written [`files::NOTES`] of the results directory `previous` (if it has one)
/// into `staged`, the directory that is about to replace it.
pub fn keep_notes(previous: &Path, staged: &Path) -> Result<(), ExperimentError> {
    let from = previous.join(files::NOTES);
    if !from.is_file() {
        return Ok(());
    }
    let to = staged.join(files::NOTES);
    std::fs::copy(&from, &to)
        .map(|_| ())
        .map_err(|e| ExperimentError::io(&to, "cannot carry the notes over", e))
}

/// Writes a JSON file atomically.
pub fn write_json(path: &Path, value: &impl Serialize) -> Result<(), ExperimentError> {
    write_file_atomic(path, &json_bytes(path, value)?)?;
    Ok(())
}

/// Reads a JSON file.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, ExperimentError> {
    Ok(twinfault_results::read_json(path)?)
}
