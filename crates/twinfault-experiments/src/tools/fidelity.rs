//! `twinfault fidelity`: the healthy real runs' commands replayed in the twin, written as
//! `fidelity.csv` and the `traces.json` its figure is drawn from.

use std::fmt;
use std::path::{Path, PathBuf};

use crate::config::ExperimentConfig;
use crate::error::ExperimentError;
use crate::fidelity::{Fidelity, fidelity};
use crate::results::{Traces, write_json};

/// What `fidelity` wrote; prints the CSV.
#[derive(Debug, Clone)]
pub struct FidelityRun {
    /// The output folder (`results/NAME-fidelity` by default), for the figures.
    pub out: PathBuf,
    /// The measurement.
    pub fidelity: Fidelity,
}

impl fmt::Display for FidelityRun {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.fidelity.to_csv())?;
        let tables = self.fidelity.sag_markdown();
        if !tables.is_empty() {
            writeln!(f)?;
            f.write_str(&tables)?;
        }
        Ok(())
    }
}

/// Measures the fidelity of `config`'s twin on its healthy real runs (read with the first glitch
/// policy) and writes `fidelity.csv` and `traces.json` to `out` (default:
/// `results/NAME-fidelity`).
pub fn run(config: &Path, out: Option<PathBuf>) -> Result<FidelityRun, ExperimentError> {
    let exp = ExperimentConfig::load(config)?;
    super::require_real(&exp, "naming the recordings")?;
    let out = super::out_or_default(out, &exp, "fidelity");
    let policy = exp.config.real.as_ref().expect("checked above").glitches[0];
    let real = crate::datasets::import_real(&exp, policy)?.expect("checked above");
    let fidelity = fidelity(&exp, &real);
    let traces = Traces {
        fidelity: Some(fidelity.clone()),
        ..Default::default()
    };
    super::create_out(&out)?;
    twinfault_data::write_file_atomic(&out.join("fidelity.csv"), fidelity.to_csv().as_bytes())?;
    write_json(&out.join("traces.json"), &traces)?;
    Ok(FidelityRun { out, fidelity })
}
