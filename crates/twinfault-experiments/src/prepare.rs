//! The stages up to the evaluation: generate (twin), import (real), then the surrogate and the
//! calibration on this thread while the classifier trains on another
//! ([`crate::classifier_stage`]), each run or read from the cache, into the [`Prepared`]
//! datasets and models.

use std::collections::BTreeMap;
use std::time::Instant;

use twinfault_data::{Condition, Dataset, GlitchPolicy, Trajectory};
use twinfault_learn::{Classifier, Surrogate, SurrogateConfig, train_surrogate};

use crate::artifacts::{BANK_FILE, BankModels, ClassifierStageMeta, GenerateMeta, read_meta};
use crate::cache::{Cache, StageOutcome, stage_key};
use crate::calibrate_stage::calibrate_all;
use crate::classifier_stage::{ClassifierInputs, classifier_stage};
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

pub(crate) fn subset(data: &Dataset, idx: &[usize]) -> Vec<Trajectory> {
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

    // The surrogate's and the calibration's keys, known before either runs.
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
    // The classifier needs neither, so it trains on a thread of its own meanwhile; it draws its
    // progress bar only when neither of them will draw one.
    let busy =
        |stage: Stage, name: &str, key: &str| forced(opts, stage) || !cache.is_complete(name, key);
    let draw_bars = !busy(Stage::Surrogate, "surrogate", &sur_key)
        && !busy(Stage::Calibrate, "calibrate", &cal_key);
    let inputs = ClassifierInputs {
        train: &train,
        twin: &twin,
        test: &splits.test,
        real: &real,
        generate_key: &gen_key,
        import_keys: ["import-drop", "import-group"].map(|k| keys.get(k).map(String::as_str)),
    };
    let (classifier, trained) = std::thread::scope(|s| {
        let background = s.spawn(|| classifier_stage(exp, opts, cache, &inputs, draw_bars));
        let trained = surrogate_and_calibrate(
            exp,
            opts,
            cache,
            &twin,
            &splits,
            &train,
            [&sur_key, &cal_key],
        );
        let classifier = background
            .join()
            .unwrap_or_else(|panic| std::panic::resume_unwind(panic));
        (classifier, trained)
    });
    // (A failure of the surrogate or the calibration is reported once the classifier is done,
    // after the classifier's own, if it failed too.)
    let classifier = classifier?;
    let trained = trained?;
    stages.push((
        "surrogate".into(),
        trained.surrogate_seconds,
        trained.surrogate_outcome,
    ));
    keys.insert("surrogate".into(), sur_key);
    stages.push(("classifier".into(), classifier.seconds, classifier.outcome));
    if let Some(key) = classifier.key {
        keys.insert("classifier".into(), key);
    }
    stages.push((
        "calibrate".into(),
        trained.calibrate_seconds,
        trained.calibrate_outcome,
    ));
    keys.insert("calibrate".into(), cal_key);
    let report = trained.report;

    Ok(Prepared {
        twin,
        real,
        surrogate: trained.surrogate,
        surrogate_training: TrainingSummary {
            epochs_run: report.epochs_run,
            best_epoch: report.best_epoch,
            stopped: report.stopped.name().into(),
            seconds: report.seconds,
        },
        surrogate_validation: report.val_ids,
        classifier: classifier.classifier,
        bank: trained.bank,
        generate_meta,
        keys,
        stages,
    })
}

/// What the surrogate and calibrate stages leave.
struct Trained {
    surrogate: Surrogate,
    report: twinfault_learn::surrogate::TrainReport,
    surrogate_seconds: f64,
    surrogate_outcome: StageOutcome,
    bank: BankModels,
    calibrate_seconds: f64,
    calibrate_outcome: StageOutcome,
}

/// Runs (or reads from `cache`) the surrogate stage and then the calibrate stage, under their
/// keys `[surrogate, calibrate]`.
fn surrogate_and_calibrate(
    exp: &Experiment,
    opts: &RunOptions,
    cache: &Cache,
    twin: &Dataset,
    splits: &crate::datasets::Splits,
    train: &[Trajectory],
    [sur_key, cal_key]: [&str; 2],
) -> Result<Trained, ExperimentError> {
    let c = &exp.config;
    let p = Progress { quiet: opts.quiet };
    let m = exp.diagnosed();

    // surrogate
    let t0 = Instant::now();
    let (sur_dir, surrogate_outcome) = cache.run(
        "surrogate",
        sur_key,
        forced(opts, Stage::Surrogate),
        |dir| {
            p.say(format!(
                "training the surrogate on {} healthy twin trajectories",
                train.iter().filter(|t| t.label == 0).count()
            ));
            let mut cfg = c.surrogate.clone();
            cfg.quiet = cfg.quiet || opts.quiet;
            let (model, report) = train_surrogate(train, m, &cfg)?;
            model.save(&dir.join("model"))?;
            write_json(&dir.join("meta.json"), &report)
        },
    )?;
    let surrogate = Surrogate::load(&sur_dir.join("model"))?;
    let report: twinfault_learn::surrogate::TrainReport = read_meta(&sur_dir)?;
    let surrogate_seconds = t0.elapsed().as_secs_f64();
    p.stage("surrogate", surrogate_seconds, &surrogate_outcome);

    // calibrate
    let t0 = Instant::now();
    let calibration_set: Vec<&Trajectory> = splits
        .calibration
        .iter()
        .map(|&i| &twin.trajectories[i])
        .filter(|t| t.label == Condition::Healthy.id(m))
        .collect();
    let (cal_dir, calibrate_outcome) = cache.run(
        "calibrate",
        cal_key,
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
    let calibrate_seconds = t0.elapsed().as_secs_f64();
    p.stage("calibrate", calibrate_seconds, &calibrate_outcome);
    Ok(Trained {
        surrogate,
        report,
        surrogate_seconds,
        surrogate_outcome,
        bank,
        calibrate_seconds,
        calibrate_outcome,
    })
}
