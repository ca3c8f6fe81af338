//! `twinfault run`: the stages of an experiment, each cached on the configuration it depends on.
//!
//! generate (twin) → import (real) → surrogate → classifier → calibrate → evaluate; the figures
//! are drawn afterwards from the written results (the plot crate reads them).

use twinfault_data::complete_parts;

use crate::cache::Cache;
use crate::config::Experiment;
use crate::error::ExperimentError;
use crate::keys::generate_key;
use crate::pipeline::run_single;
use crate::shard::{Shard, ShardSummary};
use crate::stage::{RunOptions, RunSummary};

/// Runs every stage of `exp` (a single experiment, or each point of its sweep).
pub fn run(exp: &Experiment, opts: &RunOptions) -> Result<RunSummary, ExperimentError> {
    match &exp.config.sweep {
        None => run_single(exp, opts, &Cache::new(opts.runs_dir.join("cache"))),
        Some(sweep) => crate::sweep::run_sweep(exp, sweep, opts, false),
    }
}

/// Computes shard `shard`'s work units of `exp` into the shared runs folder, writing no
/// results: its sweep points, or for a single experiment its range of the twin dataset's
/// trajectories (part files that the generate stage assembles). See [`crate::shard`].
pub fn run_shard(
    exp: &Experiment,
    opts: &RunOptions,
    shard: Shard,
) -> Result<ShardSummary, ExperimentError> {
    match &exp.config.sweep {
        Some(sweep) => crate::sweep::run_sweep_shard(exp, sweep, opts, shard),
        None => crate::shard::generate_shard(exp, opts, shard),
    }
}

/// Writes `results/NAME` from what the shards computed. A sweep only reads its points'
/// stages, and names any point not computed yet; a single experiment assembles its twin
/// dataset from the shards' part files and runs the stages after it here.
pub fn collect(exp: &Experiment, opts: &RunOptions) -> Result<RunSummary, ExperimentError> {
    if let Some(sweep) = &exp.config.sweep {
        return crate::sweep::run_sweep(exp, sweep, opts, true);
    }
    let cache = Cache::new(opts.runs_dir.join("cache"));
    let key = generate_key(exp);
    let parts = cache.parts_dir("generate", &key).join("dataset");
    if !cache.is_complete("generate", &key) && complete_parts(&parts)?.is_none() {
        return Err(ExperimentError::NotComputed {
            what: "generate".into(),
            dir: parts,
            hint: format!(
                "run `twinfault run {} --shard i/n` for every i < n first",
                exp.path.display()
            ),
        });
    }
    run_single(exp, opts, &cache)
}
