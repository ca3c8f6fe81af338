//! What `twinfault run` and `collect` print when they finish: the accuracy table, the stage
//! times and where the results went.

use std::fmt;

use crate::results::Metrics;
use crate::stage::RunSummary;

/// One row per test set and method: accuracy, correct of all, seconds per trajectory.
#[derive(Debug, Clone, Copy)]
pub struct MetricsTable<'a>(pub &'a Metrics);

impl fmt::Display for MetricsTable<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{:<34} {:<26} {:>9} {:>9} {:>12}",
            "test set", "method", "accuracy", "correct", "s/traj"
        )?;
        for (set, m) in &self.0.test_sets {
            for (name, mm) in &m.methods {
                let n: usize = mm.confusion.iter().flatten().sum::<usize>().max(mm.correct);
                writeln!(
                    f,
                    "{set:<34} {name:<26} {:>8.1}% {:>9} {:>12.2e}",
                    100.0 * mm.accuracy,
                    format!("{}/{}", mm.correct, n),
                    mm.seconds_per_trajectory
                )?;
            }
        }
        Ok(())
    }
}

/// A finished run: its summary, and the figures drawn after it.
#[derive(Debug, Clone)]
pub struct RunReport<'a> {
    /// What the run did.
    pub summary: &'a RunSummary,
    /// Seconds spent drawing the figures.
    pub figure_seconds: f64,
    /// Figure files drawn.
    pub figures: usize,
    /// Seconds of the whole command.
    pub total_seconds: f64,
}

impl fmt::Display for RunReport<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = self.summary;
        writeln!(f, "\n{}", MetricsTable(&s.metrics))?;
        writeln!(f, "stage times:")?;
        crate::stage::write_stage_times(f, &s.stages, 28)?;
        writeln!(
            f,
            "  {:<28} {:>8.1} s ({} files)",
            "figures", self.figure_seconds, self.figures
        )?;
        writeln!(f, "  {:<28} {:>8.1} s", "total", self.total_seconds)?;
        writeln!(
            f,
            "\nresults: {}\nmodels:  {}",
            s.results.display(),
            s.models.display()
        )
    }
}
