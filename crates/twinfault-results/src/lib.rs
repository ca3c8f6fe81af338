//! The results of a twinfault experiment as typed values: what `twinfault run` writes to
//! `results/NAME/` and what the figures, the report and other tools read back.
//!
//! - [`Metrics`] (`metrics.json`): per test set and method the counts, the confusion matrix,
//!   a 95 % Wilson interval and the method's [`MethodExtra`]s; the surrogate's accuracy and
//!   speed, the twin's, the calibration's selection tables, the stage times and provenance.
//! - [`Prediction`] and [`Timing`] (`predictions.csv`, `timing.csv`), through the `csv` crate.
//! - [`Traces`] (`traces.json`): what the figures are drawn from.
//! - [`stats`]: the median, quantile, mean/sd and Wilson interval conventions every number uses.
//!
//! The crate holds no computation beyond those statistics, so a reader of the results (the plot
//! crate, a notebook's Rust side) builds without the learning and simulation stacks.

pub mod calibration;
mod error;
mod metrics;
pub mod stats;
mod tables;
mod traces;

use std::path::Path;

pub use calibration::{
    CalibrationSummary, ClipRow, DecisionRules, DetectorRow, Protocol, SelectionRow,
};
pub use error::ResultsError;
pub use metrics::{
    ConfigProvenance, FidelitySummary, GenerateMeta, Isolation, MethodExtra, MethodMetrics,
    Metrics, NumericalFlags, OnlineStats, OnsetStats, ProtocolCounts, SurrogateSummary,
    TestSetMetrics, TrainingSummary, TwinSummary, files, method,
};
pub use stats::wilson_interval;
pub use tables::{
    Prediction, Timing, csv_text, parse_predictions_csv, parse_timing_csv, predictions_csv,
    timing_csv,
};
pub use traces::{
    DetectionTrace, Fidelity, FidelityRow, FidelityTrace, FreeRunTrace, ObserverTrace, PlateauRow,
    SagPoint, SagRow, SweepPoint, Traces,
};

/// `value` as pretty-printed JSON (`path` names the file in the error).
pub fn json_bytes(path: &Path, value: &impl serde::Serialize) -> Result<Vec<u8>, ResultsError> {
    serde_json::to_vec_pretty(value).map_err(|source| ResultsError::Json {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads a JSON results file.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, ResultsError> {
    let text = std::fs::read_to_string(path).map_err(|source| ResultsError::Io {
        path: path.to_path_buf(),
        action: "cannot read",
        source,
    })?;
    serde_json::from_str(&text).map_err(|source| ResultsError::Json {
        path: path.to_path_buf(),
        source,
    })
}
