//! What every stage shares: the stage names, how a run is asked for and what it reports, the
//! progress messages, and the generate stage's key (the one the shards compute their parts under).

use std::path::PathBuf;

use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};

use crate::cache::StageOutcome;
use crate::results::Metrics;

/// The stages, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Simulate the twin dataset.
    Generate,
    /// Import the real recordings.
    Import,
    /// Train the surrogate.
    Surrogate,
    /// Train the classifier baseline.
    Classifier,
    /// Estimate the filters' noise and calibrate the thresholds.
    Calibrate,
    /// Run every method on every test set and write the results.
    Evaluate,
}

impl Stage {
    /// All stages in order.
    pub const ALL: [Stage; 6] = [
        Stage::Generate,
        Stage::Import,
        Stage::Surrogate,
        Stage::Classifier,
        Stage::Calibrate,
        Stage::Evaluate,
    ];

    /// The stage's name on the command line and in the cache.
    pub const fn name(&self) -> &'static str {
        match self {
            Stage::Generate => "generate",
            Stage::Import => "import",
            Stage::Surrogate => "surrogate",
            Stage::Classifier => "classifier",
            Stage::Calibrate => "calibrate",
            Stage::Evaluate => "evaluate",
        }
    }

    /// The names of [`Stage::ALL`], in order.
    pub const NAMES: [&'static str; 6] = {
        let mut names = [""; 6];
        let mut i = 0;
        while i < 6 {
            names[i] = Stage::ALL[i].name();
            i += 1;
        }
        names
    };

    /// Parses [`Stage::name`].
    pub fn from_name(s: &str) -> Option<Stage> {
        Stage::ALL.into_iter().find(|st| st.name() == s)
    }
}

/// `--force`'s spelling: one of [`Stage::NAMES`]; the error lists them.
impl std::str::FromStr for Stage {
    type Err = String;

    fn from_str(name: &str) -> Result<Stage, String> {
        Stage::from_name(name).ok_or_else(|| {
            format!(
                "unknown stage `{name}`; expected one of {}",
                Stage::NAMES.join(", ")
            )
        })
    }
}

/// How to run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Where `NAME/` results go (default `results/`).
    pub results_dir: PathBuf,
    /// Where caches and models go (default `runs/`).
    pub runs_dir: PathBuf,
    /// Stages to redo even if cached (and everything after them).
    pub force: Vec<Stage>,
    /// No progress bars or summaries.
    pub quiet: bool,
}

/// What a run did.
#[derive(Debug, Clone)]
pub struct RunSummary {
    /// `results/NAME/`.
    pub results: PathBuf,
    /// `runs/NAME/models/`.
    pub models: PathBuf,
    /// The metrics written.
    pub metrics: Metrics,
    /// Per stage: seconds and whether it came from the cache.
    pub stages: Vec<(String, f64, StageOutcome)>,
}

/// One line per stage, its name padded to `width`: its seconds, and ` (cached)` when it came
/// from the cache.
pub(crate) fn write_stage_times(
    f: &mut std::fmt::Formatter<'_>,
    stages: &[(String, f64, StageOutcome)],
    width: usize,
) -> std::fmt::Result {
    for (name, secs, outcome) in stages {
        let how = if *outcome == StageOutcome::Cached {
            " (cached)"
        } else {
            ""
        };
        writeln!(f, "  {name:<width$} {secs:>8.1} s{how}")?;
    }
    Ok(())
}

pub(crate) struct Progress {
    pub(crate) quiet: bool,
}

impl Progress {
    pub(crate) fn bar(&self, len: usize, what: &str) -> ProgressBar {
        if self.quiet {
            return ProgressBar::hidden();
        }
        let bar = ProgressBar::new(len as u64);
        bar.set_style(
            ProgressStyle::with_template(
                "{prefix:>12} [{bar:30}] {pos}/{len} {elapsed_precise} ETA {eta}",
            )
            .expect("valid template")
            .progress_chars("=> "),
        );
        bar.set_prefix(what.to_string());
        bar
    }

    pub(crate) fn say(&self, msg: impl AsRef<str>) {
        if !self.quiet {
            twinfault_data::log::event("message", msg.as_ref(), &[]);
        }
    }

    /// A bar over steps whose number is known later: on a terminal each step moves the bar and
    /// shows its message; elsewhere (a batch log) each step is a line.
    pub(crate) fn steps(&self, what: &str) -> Steps<'_> {
        let terminal = std::io::IsTerminal::is_terminal(&std::io::stderr());
        let bar = if terminal {
            self.bar(0, what)
        } else {
            ProgressBar::hidden()
        };
        if terminal {
            bar.set_style(
                ProgressStyle::with_template(
                    "{prefix:>12} [{bar:30}] {pos}/{len} {elapsed_precise} ETA {eta} {wide_msg}",
                )
                .expect("valid template")
                .progress_chars("=> "),
            );
        }
        Steps {
            progress: self,
            bar,
            terminal,
        }
    }

    /// One line per finished stage: whether it was computed or came from the cache.
    pub(crate) fn stage(&self, name: &str, seconds: f64, outcome: &StageOutcome) {
        if self.quiet {
            return;
        }
        let how = match outcome {
            StageOutcome::Cached => "cached",
            _ => "computed",
        };
        twinfault_data::log::event(
            "stage",
            &format!("stage {name}: {how} in {seconds:.1} s"),
            &[
                ("stage", name.into()),
                ("outcome", how.into()),
                ("seconds", seconds.into()),
            ],
        );
    }
}

/// See [`Progress::steps`].
pub(crate) struct Steps<'a> {
    progress: &'a Progress,
    bar: ProgressBar,
    terminal: bool,
}

impl Steps<'_> {
    /// Clears the progress bar.
    pub(crate) fn finish(&self) {
        self.bar.finish_and_clear();
    }

    /// Adds `n` steps to the total.
    pub(crate) fn expect(&self, n: usize) {
        self.bar.inc_length(n as u64);
    }

    /// One step done: `msg` says which.
    pub(crate) fn step(&self, msg: &str) {
        if self.terminal && !self.progress.quiet {
            self.bar.set_message(msg.to_string());
            self.bar.inc(1);
        } else {
            self.progress.say(msg);
        }
    }
}

pub(crate) fn forced(opts: &RunOptions, stage: Stage) -> bool {
    opts.force.iter().any(|&f| f <= stage)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn force_accepts_each_stage_name_and_nothing_else() {
        for stage in Stage::ALL {
            assert_eq!(stage.name().parse::<Stage>(), Ok(stage));
        }
        let err = "calibrate,evaluate".parse::<Stage>().unwrap_err();
        assert!(err.contains("unknown stage `calibrate,evaluate`"), "{err}");
        assert!(err.ends_with(&Stage::NAMES.join(", ")), "{err}");
    }
}
