//! Progress for batch jobs: when standard error is not a terminal, the progress bars draw
//! nothing, so training writes one line per epoch instead (always with `--log-format json`).

use std::io::IsTerminal;

/// Writes `what epoch k/n: line` to standard error, unless `quiet` or standard error is a
/// terminal (where the progress bar shows the same).
pub(crate) fn epoch(quiet: bool, what: &str, epoch: usize, epochs: usize, line: &str) {
    use twinfault_data::log::{LogFormat, event, format};
    if !quiet && (!std::io::stderr().is_terminal() || format() == LogFormat::Json) {
        event(
            "epoch",
            &format!("{what} epoch {epoch}/{epochs}: {line}"),
            &[
                ("model", what.into()),
                ("epoch", epoch.into()),
                ("epochs", epochs.into()),
            ],
        );
    }
}
