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
                let mut trained = if workers > 1 {
                    p.say(format!(
                        "training the LSTM classifier (seeds {seeds:?}, {workers} at a time) on \
                         {} twin trajectories{beside}",
                        inputs.train.len()
                    ));
                    train_side_by_side(seeds, workers, |seed| {
                        let out = train_classifier(inputs.train, m, &config(seed));
                        if let Ok((_, r)) = &out {
                            p.say(format!(
                                "LSTM classifier seed {seed}: {} epochs, best validation \
                                 accuracy {:.3} at epoch {}, {:.1} s",
                                r.epochs_run, r.best_val_accuracy, r.best_epoch, r.seconds
                            ));
                        }
                        Some(out)
                    })
                } else {
                    Vec::new()
                };
                for (i, &seed) in seeds.iter().enumerate() {
                    let (model, report) = match trained.get_mut(i).and_then(Option::take) {
                        Some(out) => out?,
                        None => {
                            p.say(format!(
                                "training the LSTM classifier (seed {seed}) on {} twin \
                                 trajectories{beside}",
                                inputs.train.len()
                            ));
                            train_classifier(inputs.train, m, &config(seed))?
                        }
                    };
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

/// `train` of every seed of `seeds` on `workers` threads, each taking the next seed when done;
/// the results in the order of the seeds.
fn train_side_by_side<T: Send>(
    seeds: &[u64],
    workers: usize,
    train: impl Fn(u64) -> T + Sync,
) -> Vec<T> {
    let next = std::sync::atomic::AtomicUsize::new(0);
    let done: std::sync::Mutex<Vec<(usize, T)>> = std::sync::Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(&seed) = seeds.get(i) else { break };
                    let out = train(seed);
                    done.lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .push((i, out));
                }
            });
        }
    });
    let mut done = done.into_inner().unwrap_or_else(|e| e.into_inner());
    done.sort_by_key(|(i, _)| *i);
    done.into_iter().map(|(_, t)| t).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn side_by_side_every_seed_trains_once_and_comes_back_in_order() {
        let calls = std::sync::Mutex::new(Vec::new());
        let seeds = [5, 1, 4, 2, 3];
        for workers in [1, 2, 3, 8] {
            calls.lock().unwrap().clear();
            let out = train_side_by_side(&seeds, workers, |seed| {
                // Uneven work, so that the workers finish out of order.
                std::thread::sleep(std::time::Duration::from_millis(seed * 3));
                calls.lock().unwrap().push(seed);
                seed * 10
            });
            assert_eq!(out, vec![50, 10, 40, 20, 30], "{workers} workers");
            let mut called = calls.lock().unwrap().clone();
            called.sort();
            assert_eq!(called, vec![1, 2, 3, 4, 5]);
        }
    }
}
