//! A sweep of the sensor noise: every level is a full experiment (its own cached stages), and
//! the results collect accuracy against noise.

use std::collections::BTreeMap;
use std::time::Instant;

use twinfault_data::StagedDir;

use crate::cache::StageOutcome;
use crate::config::{Experiment, SweepSection};
use crate::error::ExperimentError;
use crate::results::{Metrics, SweepPoint, Traces};
use crate::runner::{Output, RunOptions, RunSummary, evaluate_all, prepare};

/// Runs each noise level of the sweep and writes one results folder for all of them.
pub fn run_sweep(
    exp: &Experiment,
    sweep: &SweepSection,
    opts: &RunOptions,
) -> Result<RunSummary, ExperimentError> {
    let start = Instant::now();
    let name = exp.config.name.clone();
    let mut test_sets = BTreeMap::new();
    let mut predictions = Vec::new();
    let mut timing = Vec::new();
    let mut traces = Traces::default();
    let mut stages: Vec<(String, f64, StageOutcome)> = Vec::new();
    let mut last = None;
    for &std in &sweep.xyz_std {
        let mut point = exp.clone();
        point.config.sweep = None;
        point.config.twin.noise.xyz_std = std;
        let tag = format!("noise_{:.2}mm", std * 1e3);
        point.config.name = format!("{name}-{tag}");
        let prepared = prepare(&point, opts)?;
        let output = evaluate_all(&point, &prepared, opts, &|_| true)?;
        for (set, m) in output.metrics.test_sets {
            for (method, mm) in &m.methods {
                traces.sweep.push(SweepPoint {
                    xyz_std: std,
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
        for (s, secs, o) in prepared.stages {
            stages.push((format!("{s}@{tag}"), secs, o));
        }
        last = Some(output.metrics.surrogate.clone());
    }
    let results = opts.results_dir.join(&name);
    let staged = StagedDir::new(&results)?;
    let mut stage_seconds: BTreeMap<String, f64> =
        stages.iter().map(|(s, t, _)| (s.clone(), *t)).collect();
    stage_seconds.insert("total_before_figures".into(), start.elapsed().as_secs_f64());
    let output = Output {
        metrics: Metrics {
            experiment: name.clone(),
            test_sets,
            surrogate: last.unwrap_or_default(),
            twin: serde_json::json!({ "sweep_xyz_std_m": sweep.xyz_std }),
            calibration: serde_json::Value::Null,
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
