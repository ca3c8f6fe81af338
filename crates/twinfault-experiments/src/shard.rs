//! Splitting a run across processes or cluster nodes that share one runs folder.
//!
//! The work units are a sweep's points, or, for a single experiment, ranges of the twin
//! dataset's trajectories. `twinfault run CONFIG --shard i/n` computes the units `i, i + n,
//! i + 2n, ...` into the shared cache (the stage locks make units that need the same stage
//! compute it once); `twinfault collect CONFIG` then writes `results/NAME`, the same results a
//! single process writes (timings aside).

use std::fmt;
use std::str::FromStr;

use crate::cache::StageOutcome;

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
        for (name, secs, outcome) in &self.stages {
            let how = if *outcome == StageOutcome::Cached {
                " (cached)"
            } else {
                ""
            };
            writeln!(f, "  {name:<40} {secs:>8.1} s{how}")?;
        }
        write!(
            f,
            "when every shard 0..{} is done: `twinfault collect CONFIG` writes the results",
            self.shard.count
        )
    }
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
