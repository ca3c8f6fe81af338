//! Errors of the plot crate.

use std::path::PathBuf;

/// What can go wrong while reading results or datasets and drawing figures.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlotError {
    /// A required input file is absent.
    #[error("{path}: missing (it is needed for {needed_for})")]
    Missing {
        /// The file that should be there.
        path: PathBuf,
        /// What it is needed for.
        needed_for: &'static str,
    },
    /// A file could not be read, or a folder or figure could not be created or moved into place.
    #[error("{path}: {action}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What was being done.
        action: &'static str,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A JSON results file does not parse.
    #[error("{path}: invalid JSON")]
    Json {
        /// The file.
        path: PathBuf,
        /// The JSON error (line and column).
        #[source]
        source: serde_json::Error,
    },
    /// A results file (metrics, predictions, timing) does not parse.
    #[error(transparent)]
    Results(#[from] twinfault_results::ResultsError),
    /// A dataset could not be read.
    #[error(transparent)]
    Data(#[from] twinfault_data::DataError),
    /// An input holds nothing that can be drawn (no trajectories, no labels).
    #[error("{path}: {problem}")]
    Empty {
        /// The input.
        path: PathBuf,
        /// What is missing.
        problem: String,
    },
    /// plotters failed while drawing or encoding a figure.
    #[error("{path}: cannot draw the figure: {message}")]
    Draw {
        /// The figure being drawn.
        path: PathBuf,
        /// plotters' error, as text (its error types borrow the backend).
        message: String,
    },
    /// The embedded font could not be registered with plotters.
    #[error("the embedded DejaVu Sans font could not be loaded")]
    Font,
}
