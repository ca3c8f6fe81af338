//! Progress for batch jobs: when standard error is not a terminal, the progress bars draw
//! nothing, so training writes one plain line per epoch instead.

use std::io::IsTerminal;

/// Writes `what epoch k/n: line` to standard error, unless `quiet` or standard error is a
/// terminal (where the progress bar shows the same).
pub(crate) fn epoch(quiet: bool, what: &str, epoch: usize, epochs: usize, line: &str) {
    if !quiet && !std::io::stderr().is_terminal() {
        eprintln!("{what} epoch {epoch}/{epochs}: {line}");
    }
}
