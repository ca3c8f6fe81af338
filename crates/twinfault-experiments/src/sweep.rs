//! A sweep: every combination of the `[sweep]` values (noise levels, surrogate seeds,
//! classifier seeds) is a point, a full experiment with its own cached stages, and the results
//! collect each point's test sets and accuracy. The points are the work units of a sharded run:
//! shard i of n computes the points i, i + n, i + 2n, ...; `collect` reads every point's
//! evaluate stage from the cache and writes the same results a single process writes.

use std::collections::BTreeMap;
use std::time::Instant;

use twinfault_data::StagedDir;

use crate::cache::{Cache, StageOutcome};
use crate::config::{Experiment, SweepSection};
use crate::error::ExperimentError;
use crate::evaluate_stage::Output;
use crate::pipeline::{Evaluated, evaluate_cached};
use crate::results::{Metrics, SweepPoint, Traces, TwinSummary};
use crate::shard::{Shard, ShardSummary};
use crate::stage::{RunOptions, RunSummary};

/// One point of a sweep: the experiment it runs and the values that make it.
#[derive(Debug, Clone)]
pub struct Point {
    /// Its name inside the sweep (`noise_0.50mm`, `surrogate_seed_2-classifier_seed_1`, ...): test
    /// sets are reported as `SET@TAG`, models are kept in `runs/NAME-TAG/`.
    pub tag: String,
    /// The experiment of the point.
    pub exp: Experiment,
    /// The twin's xyz noise at this point (m).
    pub xyz_std: f64,
    /// The surrogate seed, if the sweep varies it.
    pub surrogate_seed: Option<u64>,
    /// The classifier seed, if the sweep varies it.
    pub classifier_seed: Option<u64>,
}

/// The points of a sweep, in order: noise levels outermost, then surrogate seeds, then
/// classifier seeds.
pub fn points(exp: &Experiment, sweep: &SweepSection) -> Vec<Point> {
    fn axis<T: Copy>(values: &[T]) -> Vec<Option<T>> {
        if values.is_empty() {
            vec![None]
        } else {
            values.iter().copied().map(Some).collect()
        }
    }
    let mut out = Vec::new();
    for noise in axis(&sweep.xyz_std) {
        for surrogate_seed in axis(&sweep.surrogate_seed) {
            for classifier_seed in axis(&sweep.classifier_seed) {
                let mut point = exp.clone();
                point.config.sweep = None;
                let mut tags = Vec::new();
                if let Some(std) = noise {
                    point.config.twin.noise.xyz_std = std;
                    tags.push(format!("noise_{:.2}mm", std * 1e3));
                }
                if let Some(seed) = surrogate_seed {
                    point.config.surrogate.seed = seed;
                    tags.push(format!("surrogate_seed_{seed}"));
                }
                if let Some(seed) = classifier_seed {
                    point.config.classifier.seeds = vec![seed];
                    tags.push(format!("classifier_seed_{seed}"));
                }
                let tag = tags.join("-");
                point.config.name = format!("{}-{tag}", exp.config.name);
                out.push(Point {
                    tag,
                    xyz_std: point.config.twin.noise.xyz_std,
                    exp: point,
                    surrogate_seed,
                    classifier_seed,
                });
            }
        }
    }
    out
}

/// Computes the points of `shard` into the runs folder (no results are written).
pub fn run_sweep_shard(
    exp: &Experiment,
    sweep: &SweepSection,
    opts: &RunOptions,
    shard: Shard,
) -> Result<ShardSummary, ExperimentError> {
    let cache = Cache::new(opts.runs_dir.join("cache"));
    let mut summary = ShardSummary {
        shard,
        units: Vec::new(),
        stages: Vec::new(),
    };
    for (i, point) in points(exp, sweep).into_iter().enumerate() {
        if !shard.owns(i) {
            continue;
        }
        let stages = evaluate_cached(&point.exp, opts, &cache)?.stages;
        summary.stages.extend(
            stages
                .into_iter()
                .map(|(s, t, o)| (format!("{s}@{}", point.tag), t, o)),
        );
        summary
            .units
            .push(format!("sweep point {i} ({})", point.tag));
    }
    Ok(summary)
}

/// Runs each point of the sweep (computing what the cache lacks, or with `collect` only reading
/// it) and writes one results folder for all of them.
pub fn run_sweep(
    exp: &Experiment,
    sweep: &SweepSection,
    opts: &RunOptions,
    collect: bool,
) -> Result<RunSummary, ExperimentError> {
    let start = Instant::now();
    let name = exp.config.name.clone();
    let mut cache = Cache::new(opts.runs_dir.join("cache"));
    if collect {
        cache = cache.read_only();
    }
    let mut test_sets = BTreeMap::new();
    let mut predictions = Vec::new();
    let mut timing = Vec::new();
    let mut traces = Traces::default();
    let mut stages: Vec<(String, f64, StageOutcome)> = Vec::new();
    let mut last = None;
    for (i, point) in points(exp, sweep).into_iter().enumerate() {
        let tag = &point.tag;
        let Evaluated {
            stages: point_stages,
            eval_dir,
            ..
        } = evaluate_cached(&point.exp, opts, &cache).map_err(|e| match e {
            ExperimentError::NotComputed { what, dir, .. } => ExperimentError::NotComputed {
                what: format!("sweep point {i} ({tag}): stage {what}"),
                dir,
                hint: format!(
                    "run `twinfault run {} --shard i/n` for every i < n first (point {i} \
                         belongs to shard {i} mod n)",
                    exp.path.display()
                ),
            },
            other => other,
        })?;
        let output = Output::read(&eval_dir)?;
        for (set, m) in output.metrics.test_sets {
            for (method, mm) in &m.methods {
                traces.sweep.push(SweepPoint {
                    xyz_std: point.xyz_std,
                    surrogate_seed: point.surrogate_seed,
                    classifier_seed: point.classifier_seed,
                    set: set.clone(),
                    method: method.clone(),
                    accuracy: mm.accuracy,
                    correct: mm.correct,
                    n: m.n,
                });
            }
            test_sets.insert(format!("{set}@{tag}"), m);
        }
        for mut p in output.predictions {
            p.set = format!("{}@{tag}", p.set);
            predictions.push(p);
        }
        for mut t in output.timing {
            t.set = format!("{}@{tag}", t.set);
            timing.push(t);
        }
        for (s, secs, o) in point_stages {
            stages.push((format!("{s}@{tag}"), secs, o));
        }
        last = Some(output.metrics.surrogate);
    }
    let results = opts.results_dir.join(&name);
    let staged = StagedDir::new(&results)?;
    let mut stage_seconds: BTreeMap<String, f64> =
        stages.iter().map(|(s, t, _)| (s.clone(), *t)).collect();
    stage_seconds.insert("total_before_figures".into(), start.elapsed().as_secs_f64());
    let axis = |v: &Vec<u64>| (!v.is_empty()).then(|| v.clone());
    let twin = TwinSummary {
        sweep_xyz_std_m: Some(sweep.xyz_std.clone()),
        sweep_surrogate_seed: axis(&sweep.surrogate_seed),
        sweep_classifier_seed: axis(&sweep.classifier_seed),
        ..TwinSummary::default()
    };
    let output = Output {
        metrics: Metrics {
            experiment: name.clone(),
            test_sets,
            surrogate: last.unwrap_or_default(),
            twin,
            calibration: None,
            stage_seconds,
            stage_cached: stages
                .iter()
                .map(|(s, _, o)| (s.clone(), matches!(o, StageOutcome::Cached)))
                .collect(),
            version: env!("CARGO_PKG_VERSION").to_string(),
            provenance: exp.provenance.clone(),
        },
        predictions,
        timing,
        traces,
    };
    output.write(staged.path(), exp)?;
    crate::results::keep_notes(&results, staged.path())?;
    staged.commit()?;
    Ok(RunSummary {
        models: opts.runs_dir.join(&name),
        results,
        metrics: output.metrics,
        stages,
    })
}
