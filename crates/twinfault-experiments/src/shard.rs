//! Splitting a run across processes or cluster nodes that share one runs folder.
//!
//! The work units are a sweep's points, or, for a single experiment, ranges of the twin
//! dataset's trajectories. `twinfault run CONFIG --shard i/n` computes the units `i, i + n,
//! i + 2n, ...` into the shared cache (the stage locks make units that need the same stage
//! compute it once); `twinfault collect CONFIG` then writes `results/NAME`, the same results a
//! single process writes (timings aside).

use std::fmt;
use std::path::Path;
use std::str::FromStr;
use std::time::Instant;

use serde::{Deserialize, Serialize};
use twinfault_data::{Dataset, complete_parts};

use crate::artifacts::GenerateMeta;
use crate::cache::{Cache, StageOutcome};
use crate::config::Experiment;
use crate::error::ExperimentError;
use crate::keys::generate_key;
use crate::results::write_json;
use crate::stage::{Progress, RunOptions, Stage, forced};

/// Shard `index` of `count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// This shard, `0..count`.
    pub index: usize,
    /// How many shards share the work.
    pub count: usize,
}

impl Shard {
    /// Whether work unit `unit` is this shard's: units are dealt round-robin.
    pub fn owns(&self, unit: usize) -> bool {
        unit % self.count == self.index
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl FromStr for Shard {
    type Err = String;

    /// Parses `i/n` with `0 <= i < n`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let expected = "expected i/n with 0 <= i < n, e.g. 0/4";
        let (i, n) = s
            .split_once('/')
            .ok_or_else(|| format!("`{s}`: {expected}"))?;
        let index: usize = i
            .trim()
            .parse()
            .map_err(|_| format!("`{s}`: shard `{i}` is not a number; {expected}"))?;
        let count: usize = n
            .trim()
            .parse()
            .map_err(|_| format!("`{s}`: shard count `{n}` is not a number; {expected}"))?;
        if count == 0 || index >= count {
            return Err(format!("`{s}`: {expected}"));
        }
        Ok(Shard { index, count })
    }
}

/// What one shard computed.
#[derive(Debug, Clone)]
pub struct ShardSummary {
    /// Which shard.
    pub shard: Shard,
    /// The work units it did, in words (`sweep point 2 (noise_2.00mm)`, ...).
    pub units: Vec<String>,
    /// Per stage of its units: seconds and whether it came from the cache.
    pub stages: Vec<(String, f64, StageOutcome)>,
}

impl fmt::Display for ShardSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.units.is_empty() {
            writeln!(f, "shard {}: no work units fall to this shard", self.shard)?;
        } else {
            writeln!(f, "shard {}: {} work unit(s)", self.shard, self.units.len())?;
            for unit in &self.units {
                writeln!(f, "  {unit}")?;
            }
        }
        crate::stage::write_stage_times(f, &self.stages, 40)?;
        write!(
            f,
            "when every shard 0..{} is done: `twinfault collect CONFIG` writes the results",
            self.shard.count
        )
    }
}

/// What one shard's part of the generate stage records, beside its part file.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct PartMeta {
    trajectories: usize,
    wall_s: f64,
    threads: usize,
}

/// Shard `shard`'s range of the twin dataset, as a part file of the generate stage.
pub(crate) fn generate_shard(
    exp: &Experiment,
    opts: &RunOptions,
    shard: Shard,
) -> Result<ShardSummary, ExperimentError> {
    let cache = Cache::new(opts.runs_dir.join("cache"));
    let key = generate_key(exp);
    let n = exp.conditions.len() * exp.config.dataset.per_label;
    let range = crate::datasets::part_range(n, shard.index, shard.count);
    let unit = format!(
        "twin trajectories {}..{} of {n} (part {shard})",
        range.start, range.end
    );
    let mut summary = ShardSummary {
        shard,
        units: vec![unit],
        stages: Vec::new(),
    };
    if cache.is_complete("generate", &key) && !forced(opts, Stage::Generate) {
        summary
            .stages
            .push(("generate".into(), 0.0, StageOutcome::Cached));
        return Ok(summary);
    }
    let p = Progress { quiet: opts.quiet };
    let t0 = Instant::now();
    let parts = cache.parts_dir("generate", &key);
    let bar = p.bar(range.len(), "generate");
    let data = crate::datasets::generate_part(exp, shard.index, shard.count, &|| bar.inc(1));
    bar.finish_and_clear();
    let meta = PartMeta {
        trajectories: data.trajectories.len(),
        wall_s: t0.elapsed().as_secs_f64(),
        threads: rayon::current_num_threads(),
    };
    write_json(
        &parts.join(format!(
            "meta-{:05}-of-{:05}.json",
            shard.index, shard.count
        )),
        &meta,
    )?;
    data.write_part(&parts.join("dataset"), shard.index, shard.count)?;
    let seconds = t0.elapsed().as_secs_f64();
    p.stage("generate (part)", seconds, &StageOutcome::Computed);
    summary
        .stages
        .push(("generate".into(), seconds, StageOutcome::Computed));
    Ok(summary)
}

/// The twin dataset from the shards' part files of the generate stage, with its meta, when
/// every part is there.
pub(crate) fn assemble_parts(
    exp: &Experiment,
    parts: &Path,
) -> Result<Option<(Dataset, GenerateMeta)>, ExperimentError> {
    let dir = parts.join("dataset");
    let files = match complete_parts(&dir) {
        Ok(Some(files)) => files,
        Ok(None) => return Ok(None),
        Err(e) => {
            // A run (not `collect`) does the whole stage itself rather than fail.
            twinfault_data::log::event(
                "parts",
                &format!(
                    "ignoring the shards' incomplete parts ({e}); generating every trajectory"
                ),
                &[],
            );
            return Ok(None);
        }
    };
    let data = Dataset::read(&dir)?;
    let mut wall = 0.0;
    let mut core_seconds = 0.0;
    let mut threads = 1;
    for i in 0..files.len() {
        let meta: PartMeta = crate::results::read_json(
            &parts.join(format!("meta-{i:05}-of-{:05}.json", files.len())),
        )?;
        wall += meta.wall_s;
        core_seconds += meta.wall_s * meta.threads as f64;
        threads = threads.max(meta.threads);
    }
    let c = &exp.config;
    let n = data.trajectories.len();
    let simulated = n as f64 * c.twin.commands.steps() as f64 * c.twin.dt;
    let meta = GenerateMeta {
        trajectories: n,
        simulated_s: simulated,
        wall_s: wall,
        threads,
        real_time_factor: simulated / wall.max(f64::MIN_POSITIVE),
        seconds_per_trajectory: core_seconds / n.max(1) as f64,
    };
    Ok(Some((data, meta)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_parse_and_deal_every_unit_once() {
        let s: Shard = "1/3".parse().unwrap();
        assert_eq!(s, Shard { index: 1, count: 3 });
        assert_eq!(s.to_string(), "1/3");
        for bad in ["3/3", "0/0", "1", "a/2", "1/b", "-1/2"] {
            assert!(bad.parse::<Shard>().is_err(), "{bad}");
        }
        let shards: Vec<Shard> = (0..3).map(|index| Shard { index, count: 3 }).collect();
        for unit in 0..10 {
            assert_eq!(shards.iter().filter(|s| s.owns(unit)).count(), 1);
        }
    }
}
