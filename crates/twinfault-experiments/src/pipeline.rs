//! One experiment end to end: every stage through the cache, the models saved, and
//! `results/NAME` published from the evaluate stage's folder.

use std::path::{Path, PathBuf};
use std::time::Instant;

use twinfault_data::{StagedDir, write_file_atomic};

use crate::artifacts::{BANK_FILE, CLASSIFIER_DIR, SURROGATE_DIR};
use crate::cache::{Cache, StageOutcome, stage_key};
use crate::config::Experiment;
use crate::error::ExperimentError;
use crate::evaluate_stage::evaluate_all;
use crate::keys::{code, real_for_key};
use crate::prepare::{Prepared, prepare};
use crate::results::{Metrics, files, write_json};
use crate::stage::{Progress, RunOptions, RunSummary, Stage, forced};

/// What [`evaluate_cached`] leaves: where the results and the models are, and how each stage
/// went.
pub(crate) struct Evaluated {
    /// Per stage: its name, seconds, and whether it ran or came from the cache.
    pub(crate) stages: Vec<(String, f64, StageOutcome)>,
    /// The evaluate stage's folder (the results as they are written).
    pub(crate) eval_dir: PathBuf,
    /// `runs/NAME/models`.
    pub(crate) models: PathBuf,
}

/// Every stage of one experiment through `cache`, and its models saved in `runs/NAME/models`.
pub(crate) fn evaluate_cached(
    exp: &Experiment,
    opts: &RunOptions,
    cache: &Cache,
) -> Result<Evaluated, ExperimentError> {
    let p = Progress { quiet: opts.quiet };
    let prepared = prepare(exp, opts, cache)?;
    let c = &exp.config;
    let models = opts.runs_dir.join(&c.name).join("models");
    save_models(&prepared, &models)?;
    let t0 = Instant::now();
    let eval_key = stage_key(
        "evaluate",
        &(
            code::EVALUATE,
            &prepared.keys,
            &c.physics_bank,
            &c.bank,
            real_for_key(exp),
            &c.dataset,
            &c.name,
        ),
    );
    let mut stages = prepared.stages.clone();
    let (eval_dir, outcome) = cache.run(
        "evaluate",
        &eval_key,
        forced(opts, Stage::Evaluate),
        |dir| {
            // The stage record is the publishing run's (see run_single).
            let output = evaluate_all(exp, &prepared, opts, &|_| true)?;
            output.write(dir, exp)
        },
    )?;
    let seconds = t0.elapsed().as_secs_f64();
    p.stage("evaluate", seconds, &outcome);
    stages.push(("evaluate".into(), seconds, outcome));
    Ok(Evaluated {
        stages,
        eval_dir,
        models,
    })
}

pub(crate) fn run_single(
    exp: &Experiment,
    opts: &RunOptions,
    cache: &Cache,
) -> Result<RunSummary, ExperimentError> {
    let start = Instant::now();
    let Evaluated {
        stages,
        eval_dir,
        models,
    } = evaluate_cached(exp, opts, cache)?;
    // results/NAME is a copy of the evaluate stage's output, replaced in one rename.
    let results = opts.results_dir.join(&exp.config.name);
    let staged = StagedDir::new(&results)?;
    for entry in std::fs::read_dir(&eval_dir)
        .map_err(|e| ExperimentError::io(&eval_dir, "cannot list", e))?
    {
        let entry = entry.map_err(|e| ExperimentError::io(&eval_dir, "cannot list", e))?;
        let name = entry.file_name();
        if name.to_string_lossy().starts_with('.') {
            continue;
        }
        let to = staged.path().join(&name);
        std::fs::copy(entry.path(), &to)
            .map_err(|e| ExperimentError::io(&to, "cannot copy the results", e))?;
    }
    // A cached evaluation may come from an earlier run (another commit of this version, other
    // overrides that change no result): the configuration, provenance and stage record are
    // this run's.
    write_file_atomic(
        &staged.path().join(files::CONFIG),
        exp.resolved_toml().as_bytes(),
    )?;
    let metrics_path = staged.path().join(files::METRICS);
    let mut metrics: Metrics = crate::results::read_json(&metrics_path)?;
    metrics.provenance = exp.provenance.clone();
    for (name, secs, outcome) in &stages {
        metrics.stage_seconds.insert(name.clone(), *secs);
        let cached = matches!(outcome, StageOutcome::Cached);
        metrics.stage_cached.insert(name.clone(), cached);
    }
    metrics
        .stage_seconds
        .insert("total_before_figures".into(), start.elapsed().as_secs_f64());
    write_json(&metrics_path, &metrics)?;
    let traces: crate::results::Traces =
        crate::results::read_json(&staged.path().join(files::TRACES))?;
    write_file_atomic(
        &staged.path().join(files::REPORT),
        crate::report::report(exp, &metrics, &traces).as_bytes(),
    )?;
    crate::results::keep_notes(&results, staged.path())?;
    staged.commit()?;
    Ok(RunSummary {
        results,
        models,
        metrics,
        stages,
    })
}

fn save_models(prepared: &Prepared, models: &Path) -> Result<(), ExperimentError> {
    let staged = StagedDir::new(models)?;
    prepared
        .surrogate
        .save(&staged.path().join(SURROGATE_DIR))?;
    if let Some((cls, _)) = &prepared.classifier {
        cls.save(&staged.path().join(CLASSIFIER_DIR))?;
    }
    write_json(&staged.path().join(BANK_FILE), &prepared.bank)?;
    staged.commit()?;
    Ok(())
}
