//! `twinfault diagnose`: every trajectory of a dataset diagnosed by the trained bank, as a CSV
//! table on the terminal or in a file; chosen trajectories' observers traced into a folder.

use std::fmt;
use std::path::{Path, PathBuf};

use twinfault_results::{Traces, files};

use crate::diagnose::{BankChoice, DiagnosisRow, diagnose_traced, diagnosis_csv};
use crate::error::ExperimentError;

/// Which trajectories to trace, and the folder their traces go to.
#[derive(Debug, Clone, PartialEq)]
pub struct TraceRequest {
    /// Trajectory ids, in the order the traces are written.
    pub ids: Vec<u32>,
    /// The folder: `traces.json` there (the figures are drawn into its `figures/`).
    pub dir: PathBuf,
}

/// What `diagnose` found; prints the table, or, when it went to a file, the counts.
#[derive(Debug, Clone)]
pub struct Diagnosed {
    /// One row per trajectory.
    pub rows: Vec<DiagnosisRow>,
    /// The CSV table.
    pub csv: String,
    /// The file the table was written to (`None`: the terminal).
    pub out: Option<PathBuf>,
    /// The traces file written, and how many trajectories it traces (`None`: none asked for).
    pub traces: Option<(PathBuf, usize)>,
}

impl fmt::Display for Diagnosed {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let Some(path) = &self.out else {
            f.write_str(&self.csv)?;
            return self.fmt_traces(f);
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
        self.fmt_traces(f)
    }
}

impl Diagnosed {
    /// The traces line, if any were asked for.
    fn fmt_traces(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.traces {
            Some((path, n)) => {
                writeln!(f, "{n} trajectories traced, written to {}", path.display())
            }
            None => Ok(()),
        }
    }
}

/// Diagnoses `dataset` with the bank `choice` of the `models` folder; writes the table to `out`
/// when given, and the observer traces of `trace`'s trajectories to its folder's `traces.json`
/// (the same format as a results folder's, observers only). Nothing is written unless every
/// traced id is in the dataset and the whole diagnosis ran.
pub fn run(
    models: &Path,
    dataset: &Path,
    choice: BankChoice,
    out: Option<PathBuf>,
    trace: Option<&TraceRequest>,
) -> Result<Diagnosed, ExperimentError> {
    let ids = trace.map_or(&[][..], |t| &t.ids);
    let diagnosis = diagnose_traced(models, dataset, choice, ids)?;
    let csv = diagnosis_csv(&diagnosis.observers, &diagnosis.rows);
    let traces = match trace {
        Some(t) => {
            std::fs::create_dir_all(&t.dir)
                .map_err(|e| ExperimentError::io(&t.dir, "cannot create the traces folder", e))?;
            let path = t.dir.join(files::TRACES);
            let n = diagnosis.traces.len();
            let traces = Traces {
                observers: diagnosis.traces,
                ..Traces::default()
            };
            crate::results::write_json(&path, &traces)?;
            Some((path, n))
        }
        None => None,
    };
    if let Some(path) = &out {
        twinfault_data::write_file_atomic(path, csv.as_bytes())?;
    }
    Ok(Diagnosed {
        rows: diagnosis.rows,
        csv,
        out,
        traces,
    })
}
