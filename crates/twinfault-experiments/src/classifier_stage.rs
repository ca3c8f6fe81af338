//! The classifier stage: the LSTM-only baseline, trained on the twin training split once per
//! configured seed (the best validation accuracy kept) and counted on the twin test and real
//! sets. Nothing after it but the evaluation needs it, so [`crate::prepare`] runs it on a thread
//! of its own beside the surrogate and calibrate stages. Its training uses one core and the
//! surrogate's two threads do not keep both busy: side by side the two trainings ran at 1.36
//! times the speed of one alone (paper.toml, 2 cores, results/paper/NOTES.md). With the
//! hand-written trainer (`classifier.model.trainer = "kernel"`, one thread, deterministic) the
//! seeds train side by side, one per core; each seed's model is the one it trains alone.

use std::collections::BTreeMap;
use std::time::Instant;

use rayon::prelude::*;
use twinfault_data::{GlitchPolicy, Trajectory};
use twinfault_learn::surrogate::Trainer;
use twinfault_learn::{Classifier, ClassifierConfig, train_classifier};

use crate::artifacts::{ClassifierStageMeta, read_meta};
use crate::cache::{Cache, StageOutcome, stage_key};
use crate::config::Experiment;
use crate::error::ExperimentError;
use crate::keys::code;
use crate::results::write_json;
use crate::stage::{Progress, RunOptions, Stage, forced};

/// What the classifier stage leaves: the kept model and its record (`None` when the
/// configuration has no classifier), its cache key, and how the stage went.
pub(crate) struct ClassifierStage {
    pub(crate) classifier: Option<(Classifier, ClassifierStageMeta)>,
    pub(crate) key: Option<String>,
    pub(crate) seconds: f64,
    pub(crate) outcome: StageOutcome,
}

/// What the stage trains and counts on.
pub(crate) struct ClassifierInputs<'a> {
    /// The twin training split.
    pub(crate) train: &'a [Trajectory],
    /// The twin dataset and its test split (indices), copied only when the stage trains.
    pub(crate) twin: &'a twinfault_data::Dataset,
    pub(crate) test: &'a [usize],
    /// The real test sets: name, glitch policy, dataset.
    pub(crate) real: &'a [(String, GlitchPolicy, twinfault_data::Dataset)],
    /// The stage keys it depends on: generate, and each import's (by policy name).
    pub(crate) generate_key: &'a str,
    pub(crate) import_keys: [Option<&'a str>; 2],
}

/// Runs (or reads from `cache`) the classifier stage. `draw_bars`: whether its training may
/// draw a progress bar (not while another stage draws one on the same terminal); the epoch
/// lines of a batch log are written either way.
pub(crate) fn classifier_stage(
    exp: &Experiment,
    opts: &RunOptions,
    cache: &Cache,
    inputs: &ClassifierInputs<'_>,
    draw_bars: bool,
) -> Result<ClassifierStage, ExperimentError> {
    let c = &exp.config;
    let p = Progress { quiet: opts.quiet };
    let m = exp.diagnosed();
    let t0 = Instant::now();
    let mut classifier = None;
    let mut outcome = StageOutcome::Cached;
    let mut key = None;
    if c.classifier.enabled {
        let mut classifier_for_key = c.classifier.clone();
        classifier_for_key.model.quiet = false;
        let cls_key = stage_key(
            "classifier",
            &(
                code::CLASSIFIER,
                inputs.generate_key,
                &classifier_for_key,
                &c.dataset.split,
                m,
                inputs.import_keys[0],
                inputs.import_keys[1],
            ),
        );
        let terminal = std::io::IsTerminal::is_terminal(&std::io::stderr());
        let (cls_dir, o) = cache.run(
            "classifier",
            &cls_key,
            forced(opts, Stage::Classifier),
            |dir| {
                let mut meta = ClassifierStageMeta {
                    seeds: c.classifier.seeds.clone(),
                    val_accuracy: Vec::new(),
                    train_seconds: Vec::new(),
                    kept_seed: c.classifier.seeds[0],
                    test_counts: Vec::new(),
                };
                let mut best = f64::NEG_INFINITY;
                let test = crate::prepare::subset(inputs.twin, inputs.test);
                let seeds = &c.classifier.seeds;
                // The hand-written trainer is single-threaded and deterministic: several seeds
                // train side by side, one per core, each alone in its epoch lines' silence (they
                // would interleave), with a line when it is done.
                let workers = if c.classifier.model.trainer == Trainer::Kernel {
                    std::thread::available_parallelism()
                        .map_or(1, |n| n.get())
                        .min(seeds.len())
                } else {
                    1
                };
                let beside = if draw_bars {
                    ""
                } else {
                    ", beside the other stages"
                };
                let config = |seed: u64| ClassifierConfig {
                    seed,
                    // On a terminal without its bar it says nothing until it is done.
                    quiet: c.classifier.model.quiet
                        || opts.quiet
                        || (terminal && !draw_bars)
                        || workers > 1,
                    ..c.classifier.model.clone()
                };
                let train = |seed: u64| {
                    if workers == 1 {
                        p.say(format!(
                            "training the LSTM classifier (seed {seed}) on {} twin \
                             trajectories{beside}",
                            inputs.train.len()
                        ));
                    }
                    let out = train_classifier(inputs.train, m, &config(seed));
                    if let (true, Ok((_, r))) = (workers > 1, &out) {
                        p.say(format!(
                            "LSTM classifier seed {seed}: {} epochs, best validation accuracy \
                             {:.3} at epoch {}, {:.1} s",
                            r.epochs_run, r.best_val_accuracy, r.best_epoch, r.seconds
                        ));
                    }
                    out
                };
                // Side by side on a pool of their own (not the one the calibration's banks run
                // on beside this stage); results in the seeds' order either way.
                let pool = (workers > 1)
                    .then(|| {
                        rayon::ThreadPoolBuilder::new()
                            .num_threads(workers)
                            .build()
                            .ok()
                    })
                    .flatten();
                let trained: Vec<_> = match &pool {
                    Some(pool) => {
                        p.say(format!(
                            "training the LSTM classifier (seeds {seeds:?}, {workers} at a time) \
                             on {} twin trajectories{beside}",
                            inputs.train.len()
                        ));
                        pool.install(|| seeds.par_iter().map(|&seed| train(seed)).collect())
                    }
                    None => seeds.iter().map(|&seed| train(seed)).collect(),
                };
                for (&seed, out) in seeds.iter().zip(trained) {
                    let (model, report) = out?;
                    let seed_dir = dir.join(format!("seed-{seed}"));
                    model.save(&seed_dir)?;
                    write_json(&seed_dir.join("report.json"), &report)?;
                    let mut counts = BTreeMap::new();
                    let mut sets: Vec<(String, &[Trajectory])> = vec![("twin_test".into(), &test)];
                    for (name, _, data) in inputs.real {
                        sets.push((name.clone(), &data.trajectories));
                    }
                    for (name, trs) in sets {
                        let pred = model.predict(trs)?;
                        let correct = pred
                            .iter()
                            .zip(trs)
                            .filter(|((l, _), t)| *l == t.label)
                            .count();
                        counts.insert(name, (correct, trs.len()));
                    }
                    meta.test_counts.push(counts);
                    meta.val_accuracy.push(report.best_val_accuracy);
                    meta.train_seconds.push(report.seconds);
                    if report.best_val_accuracy > best {
                        best = report.best_val_accuracy;
                        meta.kept_seed = seed;
                    }
                }
                write_json(&dir.join("meta.json"), &meta)
            },
        )?;
        outcome = o;
        let meta: ClassifierStageMeta = read_meta(&cls_dir)?;
        let model = Classifier::load(&cls_dir.join(format!("seed-{}", meta.kept_seed)))?;
        classifier = Some((model, meta));
        key = Some(cls_key);
    }
    let seconds = t0.elapsed().as_secs_f64();
    p.stage("classifier", seconds, &outcome);
    Ok(ClassifierStage {
        classifier,
        key,
        seconds,
        outcome,
    })
}
