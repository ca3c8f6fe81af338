//! `twinfault generate`: an experiment's twin dataset, whole or one part of it, written to a
//! dataset folder.

use std::fmt;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::time::Instant;

use twinfault_data::{PARTS_DIR, Summary, part_file_name};

use crate::config::ExperimentConfig;
use crate::datasets::{generate, generate_part, part_range};
use crate::error::ExperimentError;
use crate::shard::Shard;

/// How `generate` is asked for.
#[derive(Debug, Clone)]
pub struct GenerateOptions {
    /// The experiment configuration.
    pub config: PathBuf,
    /// `--set` overrides, applied before the configuration is checked.
    pub set: Vec<String>,
    /// Output dataset directory (default: `data/NAME`).
    pub out: Option<PathBuf>,
    /// Only part I of N (default: the whole dataset).
    pub shard: Option<Shard>,
    /// No progress bar (default: `false`).
    pub quiet: bool,
}

/// What `generate` wrote.
#[derive(Debug, Clone)]
pub enum Generated {
    /// One part of the dataset.
    Part {
        /// Which part.
        shard: Shard,
        /// Its trajectory ids.
        range: Range<usize>,
        /// Trajectories in the whole dataset.
        total: usize,
        /// Wall-clock seconds.
        seconds: f64,
        /// The part's file.
        file: PathBuf,
    },
    /// The whole dataset.
    Whole {
        /// Its summary.
        summary: Box<Summary>,
        /// Trajectories.
        trajectories: usize,
        /// Simulated seconds.
        simulated: f64,
        /// Wall-clock seconds.
        wall: f64,
        /// The dataset directory.
        out: PathBuf,
    },
}

impl fmt::Display for Generated {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Generated::Part {
                shard,
                range,
                total,
                seconds,
                file,
            } => writeln!(
                f,
                "part {shard}: trajectories {}..{} of {total} in {seconds:.1} s, written to {}",
                range.start,
                range.end,
                file.display()
            ),
            Generated::Whole {
                summary,
                trajectories: n,
                simulated,
                wall,
                out,
            } => {
                write!(f, "{summary}")?;
                writeln!(
                    f,
                    "\n{n} trajectories ({simulated:.0} simulated s) in {wall:.1} s: {:.0}x real time; written to {}",
                    simulated / wall,
                    out.display()
                )
            }
        }
    }
}

/// Generates the dataset (or the part) of the configuration and writes it; the whole dataset
/// shows a progress bar unless `quiet`.
pub fn run(opts: &GenerateOptions) -> Result<Generated, ExperimentError> {
    let exp = ExperimentConfig::load_with(&opts.config, &opts.set)?;
    let out = opts
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("data").join(&exp.config.name));
    let n = exp.conditions.len() * exp.config.dataset.per_label;
    let start = Instant::now();
    if let Some(shard) = opts.shard {
        let data = generate_part(&exp, shard.index, shard.count, &|| {});
        data.write_part(&out, shard.index, shard.count)?;
        return Ok(Generated::Part {
            shard,
            range: part_range(n, shard.index, shard.count),
            total: n,
            seconds: start.elapsed().as_secs_f64(),
            file: part_file(&out, shard),
        });
    }
    let bar = if opts.quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(n as u64)
    };
    let data = generate(&exp, &|| bar.inc(1));
    bar.finish_and_clear();
    let wall = start.elapsed().as_secs_f64();
    data.write(&out)?;
    Ok(Generated::Whole {
        summary: Box::new(Summary::of(&data)),
        trajectories: n,
        simulated: n as f64 * exp.config.twin.commands.steps() as f64 * exp.config.twin.dt,
        wall,
        out,
    })
}

/// `OUT/trajectories/part-IIIII-of-NNNNN.parquet`.
fn part_file(out: &Path, shard: Shard) -> PathBuf {
    out.join(PARTS_DIR)
        .join(part_file_name(shard.index, shard.count))
}
