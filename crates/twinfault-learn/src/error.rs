//! The crate's one error type.

use std::path::PathBuf;

/// Everything that can go wrong while training, saving, loading or running a learned model.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LearnError {
    /// A configuration field is outside its allowed range.
    #[error("config field `{field}` = {value} is invalid: allowed {allowed}")]
    Config {
        /// The field's name.
        field: &'static str,
        /// The offending value, printed.
        value: String,
        /// The allowed range or set, in words.
        allowed: &'static str,
    },
    /// The trajectories handed over cannot be used.
    #[error("unusable data: {problem}")]
    Data {
        /// What is wrong.
        problem: String,
    },
    /// A trajectory is too short or has too few joints for the model.
    #[error("trajectory {trajectory}: {problem}")]
    Trajectory {
        /// The trajectory id.
        trajectory: u32,
        /// What is wrong.
        problem: String,
    },
    /// A file could not be read or written.
    #[error("{action} {path}")]
    Io {
        /// What was attempted ("cannot read", "cannot write", ...).
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A JSON file (config or normalization statistics) could not be parsed or written.
    #[error("bad JSON in {path}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: serde_json::Error,
    },
    /// burn could not save or load the model record.
    #[error("model record {path}: {message}")]
    Record {
        /// The record file.
        path: PathBuf,
        /// burn's message (its error type is not `'static`-friendly to wrap).
        message: String,
    },
    /// A saved model's file holds what no saved model can (a size out of range, a non-finite
    /// statistic or weight, a config that fails its check).
    #[error("{path}: {problem}")]
    Saved {
        /// The file.
        path: PathBuf,
        /// What is wrong in it.
        problem: String,
    },
    /// A saved model does not fit the data or the request (dimensions, classes).
    #[error("model mismatch: {problem}")]
    Mismatch {
        /// What does not fit.
        problem: String,
    },
}

impl LearnError {
    pub(crate) fn io(action: &'static str, path: &std::path::Path, source: std::io::Error) -> Self {
        Self::Io {
            action,
            path: path.to_path_buf(),
            source,
        }
    }

    pub(crate) fn config(field: &'static str, value: impl ToString, allowed: &'static str) -> Self {
        Self::Config {
            field,
            value: value.to_string(),
            allowed,
        }
    }
}
