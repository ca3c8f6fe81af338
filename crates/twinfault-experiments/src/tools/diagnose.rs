//! `twinfault diagnose`: every trajectory of a dataset diagnosed by the trained bank, as a CSV
//! table on the terminal or in a file.

use std::fmt;
use std::path::{Path, PathBuf};

use crate::diagnose::{BankChoice, DiagnosisRow, diagnose, diagnosis_csv};
use crate::error::ExperimentError;

/// What `diagnose` found; prints the table, or, when it went to a file, the counts.
#[derive(Debug, Clone)]
pub struct Diagnosed {
    /// One row per trajectory.
    pub rows: Vec<DiagnosisRow>,
    /// The CSV table.
    pub csv: String,
    /// The file the table was written to (`None`: the terminal).
    pub out: Option<PathBuf>,
}

impl fmt::Display for Diagnosed {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let Some(path) = &self.out else {
            return f.write_str(&self.csv);
        };
        writeln!(
            f,
            "{} trajectories diagnosed, written to {}",
            self.rows.len(),
            path.display()
        )?;
        let labelled: Vec<_> = self
            .rows
            .iter()
            .filter(|r| r.true_label.is_some())
            .collect();
        if !labelled.is_empty() {
            let correct = labelled
                .iter()
                .filter(|r| r.true_label.as_deref() == Some(r.predicted_label.as_str()))
                .count();
            writeln!(f, "accuracy {correct}/{}", labelled.len())?;
        }
        Ok(())
    }
}

/// Diagnoses `dataset` with the bank `choice` of the `models` folder; writes the table to `out`
/// when given.
pub fn run(
    models: &Path,
    dataset: &Path,
    choice: BankChoice,
    out: Option<PathBuf>,
) -> Result<Diagnosed, ExperimentError> {
    let (observers, rows) = diagnose(models, dataset, choice)?;
    let csv = diagnosis_csv(&observers, &rows);
    if let Some(path) = &out {
        twinfault_data::write_file_atomic(path, csv.as_bytes())?;
    }
    Ok(Diagnosed { rows, csv, out })
}
