//! The stages before the calibration: generate (twin), import (real), surrogate and
//! classifier, each run or read from the cache, into the [`Prepared`] datasets and models.

use std::collections::BTreeMap;
use std::time::Instant;

use twinfault_data::{Condition, Dataset, GlitchPolicy, Trajectory};
use twinfault_learn::{
    Classifier, ClassifierConfig, Surrogate, SurrogateConfig, train_classifier, train_surrogate,
};

use crate::artifacts::{BANK_FILE, BankModels, ClassifierStageMeta, GenerateMeta, read_meta};
use crate::cache::{Cache, StageOutcome, stage_key};
use crate::calibrate_stage::calibrate_all;
use crate::config::Experiment;
use crate::datasets::{generate, import_real, real_set_name, split};
use crate::error::ExperimentError;
use crate::keys::{code, generate_key, import_key, recordings_digest};
use crate::results::{TrainingSummary, write_json};
use crate::stage::{Progress, RunOptions, Stage, forced};

/// The datasets and models of one experiment after the training stages.
pub(crate) struct Prepared {
    pub(crate) twin: Dataset,
    pub(crate) real: Vec<(String, GlitchPolicy, Dataset)>,
    pub(crate) surrogate: Surrogate,
    /// Healthy twin training-split trajectories the surrogate held out for early stopping: clean
    /// (no logging artifacts) and unseen by its weights.
    pub(crate) surrogate_validation: Vec<u32>,
    /// How the surrogate's training ended (epochs run, best epoch, why it stopped, seconds).
    pub(crate) surrogate_training: TrainingSummary,
    pub(crate) classifier: Option<(Classifier, ClassifierStageMeta)>,
    pub(crate) bank: BankModels,
    pub(crate) generate_meta: GenerateMeta,
    pub(crate) keys: BTreeMap<String, String>,
    pub(crate) stages: Vec<(String, f64, StageOutcome)>,
}

fn subset(data: &Dataset, idx: &[usize]) -> Vec<Trajectory> {
    idx.iter().map(|&i| data.trajectories[i].clone()).collect()
}

/// Runs (or reads from `cache`, one cache for all experiments: a stage key hashes exactly its
/// inputs, so experiments that share a dataset or a model share its stage) every stage up to
/// the calibration.
pub(crate) fn prepare(
    exp: &Experiment,
    opts: &RunOptions,
    cache: &Cache,
) -> Result<Prepared, ExperimentError> {
    let c = &exp.config;
    let p = Progress { quiet: opts.quiet };
    let mut stages = Vec::new();
    let mut keys = BTreeMap::new();
    let m = exp.diagnosed();

    // generate
    let t0 = Instant::now();
    let gen_key = generate_key(exp);
    let parts = cache.parts_dir("generate", &gen_key);
    let (gen_dir, outcome) =
        cache.run("generate", &gen_key, forced(opts, Stage::Generate), |dir| {
            // Shards that generated the dataset in parts (`run --shard`) leave less to do.
            if let Some((data, meta)) = crate::shard::assemble_parts(exp, &parts)? {
                p.say(format!(
                    "assembling the twin dataset from the shards' parts in {}",
                    parts.display()
                ));
                data.write(&dir.join("dataset"))?;
                return write_json(&dir.join("meta.json"), &meta);
            }
            let n = exp.conditions.len() * c.dataset.per_label;
            let bar = p.bar(n, "generate");
            let start = Instant::now();
            let data = generate(exp, &|| bar.inc(1));
            let wall = start.elapsed().as_secs_f64();
            bar.finish_and_clear();
            data.write(&dir.join("dataset"))?;
            let simulated = n as f64 * c.twin.commands.steps() as f64 * c.twin.dt;
            let threads = rayon::current_num_threads();
            write_json(
                &dir.join("meta.json"),
                &GenerateMeta {
                    trajectories: n,
                    simulated_s: simulated,
                    wall_s: wall,
                    threads,
                    real_time_factor: simulated / wall,
                    seconds_per_trajectory: wall * threads as f64 / n as f64,
                },
            )
        })?;
    if outcome == StageOutcome::Computed && parts.exists() {
        // The stage holds its own copy now; the parts only took disk space.
        let _ = std::fs::remove_dir_all(&parts);
    }
    let twin = Dataset::read(&gen_dir.join("dataset"))?;
    let generate_meta: GenerateMeta = read_meta(&gen_dir)?;
    let seconds = t0.elapsed().as_secs_f64();
    p.stage("generate", seconds, &outcome);
    stages.push(("generate".into(), seconds, outcome));
    keys.insert("generate".into(), gen_key.clone());

    // import
    let t0 = Instant::now();
    let mut real = Vec::new();
    let mut import_outcome = StageOutcome::Cached;
    if let Some(section) = &c.real {
        let recordings = recordings_digest(&section.recordings)?;
        for &policy in &section.glitches {
            let key = import_key(exp, policy, &recordings);
            let (dir, outcome) = cache.run(
                &format!("import-{}", policy.name()),
                &key,
                forced(opts, Stage::Import),
                |dir| {
                    let data = import_real(exp, policy)?.expect("real section present");
                    data.write(&dir.join("dataset"))?;
                    Ok(())
                },
            )?;
            if outcome == StageOutcome::Computed {
                import_outcome = StageOutcome::Computed;
            }
            let name = real_set_name(exp, policy).expect("real section present");
            real.push((name, policy, Dataset::read(&dir.join("dataset"))?));
            keys.insert(format!("import-{}", policy.name()), key);
        }
    }
    let seconds = t0.elapsed().as_secs_f64();
    p.stage("import", seconds, &import_outcome);
    stages.push(("import".into(), seconds, import_outcome));

    let splits = split(&twin.trajectories, exp);
    let train = subset(&twin, &splits.train);

    // surrogate
    let t0 = Instant::now();
    // Whether training prints its progress changes nothing it computes.
    let surrogate_for_key = SurrogateConfig {
        quiet: false,
        ..c.surrogate.clone()
    };
    let sur_key = stage_key(
        "surrogate",
        &(
            code::SURROGATE,
            &gen_key,
            &surrogate_for_key,
            &c.dataset.split,
            m,
        ),
    );
    let (sur_dir, outcome) = cache.run(
        "surrogate",
        &sur_key,
        forced(opts, Stage::Surrogate),
        |dir| {
            p.say(format!(
                "training the surrogate on {} healthy twin trajectories",
                train.iter().filter(|t| t.label == 0).count()
            ));
            let mut cfg = c.surrogate.clone();
            cfg.quiet = cfg.quiet || opts.quiet;
            let (model, report) = train_surrogate(&train, m, &cfg)?;
            model.save(&dir.join("model"))?;
            write_json(&dir.join("meta.json"), &report)
        },
    )?;
    let surrogate = Surrogate::load(&sur_dir.join("model"))?;
    let report: twinfault_learn::surrogate::TrainReport = read_meta(&sur_dir)?;
    let seconds = t0.elapsed().as_secs_f64();
    p.stage("surrogate", seconds, &outcome);
    stages.push(("surrogate".into(), seconds, outcome));
    keys.insert("surrogate".into(), sur_key.clone());

    // classifier
    let t0 = Instant::now();
    let mut classifier = None;
    let mut cls_outcome = StageOutcome::Cached;
    if c.classifier.enabled {
        let mut classifier_for_key = c.classifier.clone();
        classifier_for_key.model.quiet = false;
        let cls_key = stage_key(
            "classifier",
            &(
                code::CLASSIFIER,
                &gen_key,
                &classifier_for_key,
                &c.dataset.split,
                m,
                keys.get("import-drop"),
                keys.get("import-group"),
            ),
        );
        let test = subset(&twin, &splits.test);
        let (cls_dir, outcome) = cache.run(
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
                for &seed in &c.classifier.seeds {
                    p.say(format!(
                        "training the LSTM classifier (seed {seed}) on {} twin trajectories",
                        train.len()
                    ));
                    let cfg = ClassifierConfig {
                        seed,
                        quiet: c.classifier.model.quiet || opts.quiet,
                        ..c.classifier.model.clone()
                    };
                    let (model, report) = train_classifier(&train, m, &cfg)?;
                    let seed_dir = dir.join(format!("seed-{seed}"));
                    model.save(&seed_dir)?;
                    write_json(&seed_dir.join("report.json"), &report)?;
                    let mut counts = BTreeMap::new();
                    let mut sets: Vec<(String, &[Trajectory])> = vec![("twin_test".into(), &test)];
                    for (name, _, data) in &real {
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
        cls_outcome = outcome;
        let meta: ClassifierStageMeta = read_meta(&cls_dir)?;
        let model = Classifier::load(&cls_dir.join(format!("seed-{}", meta.kept_seed)))?;
        classifier = Some((model, meta));
        keys.insert("classifier".into(), cls_key);
    }
    let seconds = t0.elapsed().as_secs_f64();
    p.stage("classifier", seconds, &cls_outcome);
    stages.push(("classifier".into(), seconds, cls_outcome));

    // calibrate
    let t0 = Instant::now();
    let cal_key = stage_key(
        "calibrate",
        &(
            code::CALIBRATE,
            &sur_key,
            &c.bank,
            &c.physics_bank,
            &c.dataset.split,
            &c.twin.noise,
            m,
        ),
    );
    let calibration_set: Vec<&Trajectory> = splits
        .calibration
        .iter()
        .map(|&i| &twin.trajectories[i])
        .filter(|t| t.label == Condition::Healthy.id(m))
        .collect();
    let (cal_dir, outcome) = cache.run(
        "calibrate",
        &cal_key,
        forced(opts, Stage::Calibrate),
        |dir| {
            p.say(format!(
                "calibrating the banks on {} healthy twin calibration trajectories",
                calibration_set.len()
            ));
            let all: Vec<&Trajectory> = splits
                .calibration
                .iter()
                .map(|&i| &twin.trajectories[i])
                .collect();
            let steps = p.steps("calibrate");
            let models = calibrate_all(exp, &surrogate, &calibration_set, &all, &steps)?;
            steps.finish();
            write_json(&dir.join(BANK_FILE), &models)
        },
    )?;
    let bank: BankModels = crate::results::read_json(&cal_dir.join(BANK_FILE))?;
    let seconds = t0.elapsed().as_secs_f64();
    p.stage("calibrate", seconds, &outcome);
    stages.push(("calibrate".into(), seconds, outcome));
    keys.insert("calibrate".into(), cal_key);

    Ok(Prepared {
        twin,
        real,
        surrogate,
        surrogate_training: TrainingSummary {
            epochs_run: report.epochs_run,
            best_epoch: report.best_epoch,
            stopped: report.stopped.name().into(),
            seconds: report.seconds,
        },
        surrogate_validation: report.val_ids,
        classifier,
        bank,
        generate_meta,
        keys,
        stages,
    })
}
