//! Errors of the dataset crate.

use std::path::PathBuf;

/// What can go wrong while reading, writing or importing a dataset.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DataError {
    /// A file or directory could not be read or written.
    #[error("{path}: {action}")]
    Io {
        /// The path involved.
        path: PathBuf,
        /// What was being done (`cannot read`, `cannot create`, ...).
        action: &'static str,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The manifest is not the JSON we expect.
    #[error("{path}: not a valid twinfault manifest")]
    Manifest {
        /// The manifest path.
        path: PathBuf,
        /// The JSON error (with line and column).
        #[source]
        source: serde_json::Error,
    },
    /// The manifest's schema version is not one this build reads.
    #[error(
        "{path}: schema_version {found} is not supported; this build reads version {supported}"
    )]
    SchemaVersion {
        /// The manifest path.
        path: PathBuf,
        /// The version in the file.
        found: u32,
        /// The version this build reads.
        supported: u32,
    },
    /// The Parquet file could not be decoded.
    #[error("{path}: cannot decode the Parquet file")]
    Parquet {
        /// The Parquet path.
        path: PathBuf,
        /// The decoder's error.
        #[source]
        source: parquet::errors::ParquetError,
    },
    /// The file's own sizes or offsets are impossible (a corrupt footer or header).
    #[error("{path}: corrupt: {problem}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is impossible about it.
        problem: String,
    },
    /// A column we need is missing or has the wrong type.
    #[error("{path}: column `{column}`: {problem}")]
    Column {
        /// The Parquet path.
        path: PathBuf,
        /// The column name.
        column: String,
        /// What is wrong with it.
        problem: String,
    },
    /// The rows of a trajectory are inconsistent (steps out of order, changing labels, ...).
    #[error("{path}: trajectory {trajectory}: {problem}")]
    Inconsistent {
        /// The file.
        path: PathBuf,
        /// The trajectory id.
        trajectory: u32,
        /// What is wrong.
        problem: String,
    },
    /// The part files of a dataset written in shards are incomplete or do not fit together.
    #[error("{path}: {problem}")]
    Parts {
        /// The parts folder, or the part file at fault.
        path: PathBuf,
        /// What is missing or wrong.
        problem: String,
    },
    /// A recording CSV file has a problem at a given line and column.
    #[error("{path}:{line}: column `{column}`: {problem}")]
    Csv {
        /// The CSV path.
        path: PathBuf,
        /// 1-based line number (the header is line 1).
        line: u64,
        /// The column name.
        column: String,
        /// What is wrong.
        problem: String,
    },
    /// A recording layout description is not usable.
    #[error("recording layout: `{field}`: {problem}")]
    Layout {
        /// The layout field at fault.
        field: &'static str,
        /// What is wrong with it.
        problem: String,
    },
    /// A recording could not be turned into trajectories.
    #[error("{path}: {problem}")]
    Recording {
        /// The file or directory.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
}

impl DataError {
    pub(crate) fn io(
        path: impl Into<PathBuf>,
        action: &'static str,
        source: std::io::Error,
    ) -> Self {
        DataError::Io {
            path: path.into(),
            action,
            source,
        }
    }
}
