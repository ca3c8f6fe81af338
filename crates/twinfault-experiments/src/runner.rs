//! `twinfault run`: the stages of an experiment, each cached on the configuration it depends on.
//!
//! generate (twin) → import (real) → surrogate → classifier → calibrate → evaluate; the figures
//! are drawn afterwards from the written results (the plot crate reads them).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};
use twinfault_data::{
    Condition, Dataset, GlitchPolicy, StagedDir, Trajectory, complete_parts, write_file_atomic,
};
use twinfault_filter::{BankConfig, Calibration};
use twinfault_learn::{
    Classifier, ClassifierConfig, Surrogate, SurrogateConfig, train_classifier, train_surrogate,
};

use crate::cache::{Cache, StageOutcome, stage_key};
pub use crate::calibrate_stage::DetectorRow;
use crate::calibrate_stage::calibrate_all;
use crate::config::Experiment;
use crate::datasets::{generate, import_real, real_conditions, real_set_name, split};
use crate::error::ExperimentError;
pub(crate) use crate::evaluate_stage::evaluate_all;
use crate::results::{Metrics, files, write_json};
use crate::selection::{ClipRow, SelectionRow};
use crate::shard::{Shard, ShardSummary};

/// The stages, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Simulate the twin dataset.
    Generate,
    /// Import the real recordings.
    Import,
    /// Train the surrogate.
    Surrogate,
    /// Train the classifier baseline.
    Classifier,
    /// Estimate the filters' noise and calibrate the thresholds.
    Calibrate,
    /// Run every method on every test set and write the results.
    Evaluate,
}

impl Stage {
    /// All stages in order.
    pub const ALL: [Stage; 6] = [
        Stage::Generate,
        Stage::Import,
        Stage::Surrogate,
        Stage::Classifier,
        Stage::Calibrate,
        Stage::Evaluate,
    ];

    /// The stage's name on the command line and in the cache.
    pub const fn name(&self) -> &'static str {
        match self {
            Stage::Generate => "generate",
            Stage::Import => "import",
            Stage::Surrogate => "surrogate",
            Stage::Classifier => "classifier",
            Stage::Calibrate => "calibrate",
            Stage::Evaluate => "evaluate",
        }
    }

    /// The names of [`Stage::ALL`], in order.
    pub const NAMES: [&'static str; 6] = {
        let mut names = [""; 6];
        let mut i = 0;
        while i < 6 {
            names[i] = Stage::ALL[i].name();
            i += 1;
        }
        names
    };

    /// Parses [`Stage::name`].
    pub fn from_name(s: &str) -> Option<Stage> {
        Stage::ALL.into_iter().find(|st| st.name() == s)
    }
}

/// How to run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Where `NAME/` results go (default `results/`).
    pub results_dir: PathBuf,
    /// Where caches and models go (default `runs/`).
    pub runs_dir: PathBuf,
    /// Stages to redo even if cached (and everything after them).
    pub force: Vec<Stage>,
    /// No progress bars or summaries.
    pub quiet: bool,
}

/// What a run did.
#[derive(Debug, Clone)]
pub struct RunSummary {
    /// `results/NAME/`.
    pub results: PathBuf,
    /// `runs/NAME/models/`.
    pub models: PathBuf,
    /// The metrics written.
    pub metrics: Metrics,
    /// Per stage: seconds and whether it came from the cache.
    pub stages: Vec<(String, f64, StageOutcome)>,
}

/// The trained bank as `runs/NAME/models/bank.json`: what `twinfault diagnose` loads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BankModels {
    /// Number of diagnosed motors.
    pub diagnosed: usize,
    /// Label names by id.
    pub labels: BTreeMap<u8, String>,
    /// The standard bank, thresholds and noise filled in.
    pub standard: BankConfig,
    /// The augmented bank.
    pub augmented: Option<BankConfig>,
    /// Calibration of the standard bank.
    pub calibration: Calibration,
    /// Calibration of the augmented bank.
    pub augmented_calibration: Option<Calibration>,
    /// The physics-twin bank, if calibrated.
    pub physics: Option<BankConfig>,
    /// Its calibration.
    pub physics_calibration: Option<Calibration>,
    /// Process-noise variances estimated for the surrogate (per state component).
    pub surrogate_q: Vec<f64>,
    /// The candidates tried on the twin calibration split, and which were kept.
    pub selection: Vec<SelectionRow>,
    /// The augmented bank's likelihood-ratio clips tried on the twin calibration split.
    #[serde(default)]
    pub detector_selection: Vec<DetectorRow>,
    /// The selection criterion's clips tried per bank (nested cross-validation).
    #[serde(default)]
    pub margin_clips: Vec<ClipRow>,
}

/// File name of [`BankModels`] in a models directory.
pub const BANK_FILE: &str = "bank.json";
/// Sub-directory of the surrogate in a models directory.
pub const SURROGATE_DIR: &str = "surrogate";
/// Sub-directory of the kept classifier in a models directory.
pub const CLASSIFIER_DIR: &str = "classifier";

pub(crate) struct Progress {
    pub(crate) quiet: bool,
}

impl Progress {
    pub(crate) fn bar(&self, len: usize, what: &str) -> ProgressBar {
        if self.quiet {
            return ProgressBar::hidden();
        }
        let bar = ProgressBar::new(len as u64);
        bar.set_style(
            ProgressStyle::with_template(
                "{prefix:>12} [{bar:30}] {pos}/{len} {elapsed_precise} ETA {eta}",
            )
            .expect("valid template")
            .progress_chars("=> "),
        );
        bar.set_prefix(what.to_string());
        bar
    }

    pub(crate) fn say(&self, msg: impl AsRef<str>) {
        if !self.quiet {
            twinfault_data::log::event("message", msg.as_ref(), &[]);
        }
    }

    /// A bar over steps whose number is known later: on a terminal each step moves the bar and
    /// shows its message; elsewhere (a batch log) each step is a line.
    fn steps(&self, what: &str) -> Steps<'_> {
        let terminal = std::io::IsTerminal::is_terminal(&std::io::stderr());
        let bar = if terminal {
            self.bar(0, what)
        } else {
            ProgressBar::hidden()
        };
        if terminal {
            bar.set_style(
                ProgressStyle::with_template(
                    "{prefix:>12} [{bar:30}] {pos}/{len} {elapsed_precise} ETA {eta} {wide_msg}",
                )
                .expect("valid template")
                .progress_chars("=> "),
            );
        }
        Steps {
            progress: self,
            bar,
            terminal,
        }
    }

    /// One line per finished stage: whether it was computed or came from the cache.
    pub(crate) fn stage(&self, name: &str, seconds: f64, outcome: &StageOutcome) {
        if self.quiet {
            return;
        }
        let how = match outcome {
            StageOutcome::Cached => "cached",
            _ => "computed",
        };
        twinfault_data::log::event(
            "stage",
            &format!("stage {name}: {how} in {seconds:.1} s"),
            &[
                ("stage", name.into()),
                ("outcome", how.into()),
                ("seconds", seconds.into()),
            ],
        );
    }
}

/// See [`Progress::steps`].
pub(crate) struct Steps<'a> {
    progress: &'a Progress,
    bar: ProgressBar,
    terminal: bool,
}

impl Steps<'_> {
    /// Adds `n` steps to the total.
    pub(crate) fn expect(&self, n: usize) {
        self.bar.inc_length(n as u64);
    }

    /// One step done: `msg` says which.
    pub(crate) fn step(&self, msg: &str) {
        if self.terminal && !self.progress.quiet {
            self.bar.set_message(msg.to_string());
            self.bar.inc(1);
        } else {
            self.progress.say(msg);
        }
    }
}

fn read_meta<T: serde::de::DeserializeOwned>(dir: &Path) -> Result<T, ExperimentError> {
    crate::results::read_json(&dir.join("meta.json"))
}

/// Generation speed, saved with the dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GenerateMeta {
    /// Trajectories simulated.
    pub trajectories: usize,
    /// Simulated seconds.
    pub simulated_s: f64,
    /// Wall seconds.
    pub wall_s: f64,
    /// Threads used.
    pub threads: usize,
    /// Simulated seconds per wall second.
    pub real_time_factor: f64,
    /// Single-core seconds per trajectory (wall × threads / trajectories).
    pub seconds_per_trajectory: f64,
}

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

/// The generate stage's key: the robot, the twin, the labels, their count and the seed.
pub(crate) fn generate_key(exp: &Experiment) -> String {
    let c = &exp.config;
    stage_key(
        "generate",
        &(
            &c.robot,
            &exp.robot.urdf_sha256,
            &c.twin,
            &c.dataset.labels,
            c.dataset.per_label,
            c.seed,
        ),
    )
}

/// The datasets and models of one experiment after the training stages.
pub(crate) struct Prepared {
    pub(crate) twin: Dataset,
    pub(crate) real: Vec<(String, GlitchPolicy, Dataset)>,
    pub(crate) surrogate: Surrogate,
    /// Healthy twin training-split trajectories the surrogate held out for early stopping: clean
    /// (no logging artifacts) and unseen by its weights.
    pub(crate) surrogate_validation: Vec<u32>,
    /// How the surrogate's training ended (epochs run, best epoch, why it stopped, seconds).
    pub(crate) surrogate_training: serde_json::Value,
    pub(crate) classifier: Option<(Classifier, ClassifierStageMeta)>,
    pub(crate) bank: BankModels,
    pub(crate) generate_meta: GenerateMeta,
    pub(crate) keys: BTreeMap<String, String>,
    pub(crate) stages: Vec<(String, f64, StageOutcome)>,
}

/// What the classifier stage keeps besides the model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassifierStageMeta {
    /// Seeds trained.
    pub seeds: Vec<u64>,
    /// Validation accuracy per seed.
    pub val_accuracy: Vec<f64>,
    /// Training seconds per seed.
    pub train_seconds: Vec<f64>,
    /// Seed of the kept model (best validation accuracy).
    pub kept_seed: u64,
    /// Per seed, per test set: (correct, n).
    pub test_counts: Vec<BTreeMap<String, (usize, usize)>>,
}

pub(crate) fn forced(opts: &RunOptions, stage: Stage) -> bool {
    opts.force.iter().any(|&f| f <= stage)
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
        for &policy in &section.glitches {
            let key = stage_key(
                "import",
                &(
                    &c.robot,
                    &exp.robot.urdf_sha256,
                    section,
                    policy,
                    real_conditions(exp),
                ),
            );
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
        &(&gen_key, &surrogate_for_key, &c.dataset.split, m),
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
            steps.bar.finish_and_clear();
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
        surrogate_training: serde_json::json!({
            "epochs_run": report.epochs_run,
            "best_epoch": report.best_epoch,
            "stopped": report.stopped,
            "seconds": report.seconds,
        }),
        surrogate_validation: report.val_ids,
        classifier,
        bank,
        generate_meta,
        keys,
        stages,
    })
}

/// Every stage of one experiment through `cache`, and its models saved in `runs/NAME/models`:
/// the stages' times and outcomes, the evaluate stage's folder (the results as they are
/// written) and the models folder.
#[allow(clippy::type_complexity)]
pub(crate) fn evaluate_cached(
    exp: &Experiment,
    opts: &RunOptions,
    cache: &Cache,
) -> Result<(Vec<(String, f64, StageOutcome)>, PathBuf, PathBuf), ExperimentError> {
    let p = Progress { quiet: opts.quiet };
    let prepared = prepare(exp, opts, cache)?;
    let c = &exp.config;
    let models = opts.runs_dir.join(&c.name).join("models");
    save_models(&prepared, &models)?;
    let t0 = Instant::now();
    let eval_key = stage_key(
        "evaluate",
        &(
            &prepared.keys,
            &c.physics_bank,
            &c.bank,
            &c.real,
            &c.dataset,
            &c.name,
            &c.description,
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
    Ok((stages, eval_dir, models))
}

fn run_single(
    exp: &Experiment,
    opts: &RunOptions,
    cache: &Cache,
) -> Result<RunSummary, ExperimentError> {
    let start = Instant::now();
    let (stages, eval_dir, models) = evaluate_cached(exp, opts, cache)?;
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
