//! `twinfault run`: the stages of an experiment, each cached on the configuration it depends on.
//!
//! generate (twin) → import (real) → surrogate → classifier → calibrate → evaluate; the figures
//! are drawn afterwards from the written results (the plot crate reads them).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};
use twinfault_data::{Condition, Dataset, GlitchPolicy, StagedDir, Trajectory, write_file_atomic};
use twinfault_filter::{BankConfig, Calibration, DecisionRule};
use twinfault_learn::{
    Classifier, ClassifierConfig, Precision, Surrogate, surrogate_metrics, train_classifier,
    train_surrogate,
};

use crate::cache::{Cache, StageOutcome, stage_key};
use crate::config::Experiment;
use crate::datasets::{generate, import_real, real_conditions, real_set_name, split};
use crate::error::ExperimentError;
use crate::evaluate::{
    PhysicsInput, SurrogateInput, bank_modes, bank_predictions, calibrate_bank, detection_trace,
    metrics_from_pairs, mode_label, observer_trace, one_step_error_variance, online_stats,
    onset_stats, onset_step, run_bank, run_bank_with_onsets, surrogate_hold_values,
};
use crate::fidelity::fidelity;
use crate::models::{PhysicsModel, SurrogateModel};
use crate::results::{
    FreeRunTrace, Metrics, Prediction, TestSetMetrics, Timing, Traces, files, method,
    predictions_csv, timing_csv, write_json,
};
use crate::selection::{ClipRow, GridPoint, SelectionContext, SelectionRow, select_bank};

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
    pub fn name(&self) -> &'static str {
        match self {
            Stage::Generate => "generate",
            Stage::Import => "import",
            Stage::Surrogate => "surrogate",
            Stage::Classifier => "classifier",
            Stage::Calibrate => "calibrate",
            Stage::Evaluate => "evaluate",
        }
    }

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

struct Progress {
    quiet: bool,
}

impl Progress {
    fn bar(&self, len: usize, what: &str) -> ProgressBar {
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

    fn say(&self, msg: impl AsRef<str>) {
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
    fn stage(&self, name: &str, seconds: f64, outcome: &StageOutcome) {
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
struct Steps<'a> {
    progress: &'a Progress,
    bar: ProgressBar,
    terminal: bool,
}

impl Steps<'_> {
    /// Adds `n` steps to the total.
    fn expect(&self, n: usize) {
        self.bar.inc_length(n as u64);
    }

    /// One step done: `msg` says which.
    fn step(&self, msg: &str) {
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
        None => run_single(exp, opts),
        Some(sweep) => crate::sweep::run_sweep(exp, sweep, opts),
    }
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

fn forced(opts: &RunOptions, stage: Stage) -> bool {
    opts.force.iter().any(|&f| f <= stage)
}

fn subset(data: &Dataset, idx: &[usize]) -> Vec<Trajectory> {
    idx.iter().map(|&i| data.trajectories[i].clone()).collect()
}

pub(crate) fn prepare(exp: &Experiment, opts: &RunOptions) -> Result<Prepared, ExperimentError> {
    let c = &exp.config;
    let p = Progress { quiet: opts.quiet };
    // One cache for all experiments: a stage key hashes exactly its inputs, so experiments that
    // share a dataset or a model share its stage.
    let cache = Cache::new(opts.runs_dir.join("cache"));
    let mut stages = Vec::new();
    let mut keys = BTreeMap::new();
    let m = exp.diagnosed();

    // generate
    let t0 = Instant::now();
    let gen_key = stage_key(
        "generate",
        &(
            &c.robot,
            &exp.robot.urdf_sha256,
            &c.twin,
            &c.dataset.labels,
            c.dataset.per_label,
            c.seed,
        ),
    );
    let (gen_dir, outcome) =
        cache.run("generate", &gen_key, forced(opts, Stage::Generate), |dir| {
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
    let sur_key = stage_key("surrogate", &(&gen_key, &c.surrogate, &c.dataset.split, m));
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
        let cls_key = stage_key(
            "classifier",
            &(
                &gen_key,
                &c.classifier,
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

/// One clip of the augmented bank's likelihood-ratio detector, tried on the twin calibration split
/// with the bank's kept noise, trim and rule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectorRow {
    /// The clip `a` of the per-step likelihood ratios.
    pub llr_clip: f64,
    /// The alarm level calibrated on the healthy calibration runs at this clip.
    pub threshold: f64,
    /// Faulty calibration runs with an alarm.
    pub detected: usize,
    /// Faulty calibration runs.
    pub faulty: usize,
    /// Healthy calibration runs with an alarm (in-sample: their maxima set the level).
    pub healthy_alarms: usize,
    /// Healthy calibration runs.
    pub healthy: usize,
    /// Median over detected faulty runs of the alarm time minus the true onset (s).
    pub median_delay_s: Option<f64>,
    /// Correct decisions on the calibration split under the kept rule.
    pub correct: usize,
    /// Whether this clip was kept.
    pub chosen: bool,
}

/// Keeps the likelihood-ratio clip of `clips` that detects the most faulty runs of `all` at the
/// alarm level calibrated on `healthy` (ties: the shorter median delay, then the earlier clip),
/// after the rest of `cfg` was chosen; returns the bank with that clip and its calibration. The
/// decision is scored too, and ranks first, since a clip changes it under the threshold rule.
#[allow(clippy::too_many_arguments)]
fn select_detector<M, I>(
    model: &M,
    input: &I,
    cfg: &BankConfig,
    clips: &[f64],
    calibration: &twinfault_filter::CalibrationConfig,
    labels: &[u8],
    dt: f64,
    m: usize,
    healthy: &[&Trajectory],
    all: &[&Trajectory],
    table: &mut Vec<DetectorRow>,
    say: &(dyn Fn(&str) + Sync),
) -> Result<(BankConfig, Calibration), ExperimentError>
where
    M: twinfault_filter::DynamicsModel + Clone + Send + Sync,
    I: crate::evaluate::BankInput + Sync,
{
    /// (correct, detected, minus the median delay in ms).
    type Score = (usize, usize, i64);
    let names = twinfault_data::label_names(m);
    let name = |l: u8| {
        names
            .get(&l)
            .cloned()
            .unwrap_or_else(|| format!("label_{l}"))
    };
    let healthy_name = name(Condition::Healthy.id(m));
    let mut best: Option<(Score, usize, BankConfig, Calibration)> = None;
    for (i, &clip) in clips.iter().enumerate() {
        say(&format!(
            "{}: likelihood-ratio clip {}/{} ({clip})",
            method::MEKF_SURROGATE_AUGMENTED,
            i + 1,
            clips.len()
        ));
        let mut c = cfg.clone();
        c.detection.llr_clip = clip;
        let cal = calibrate_bank(model, input, &c, calibration, m, healthy)?;
        cal.apply(&mut c.detection)?;
        let verdicts = run_bank(model, input, &c, m, all, &|| {})?;
        // The evaluation's own bookkeeping: prediction rows, their onset statistics.
        let (pairs, rows) =
            bank_predictions("calibration", "", labels, &name, m, dt, all, &verdicts);
        let correct = pairs.iter().filter(|(t, p)| t == p).count();
        let onset = onset_stats(&rows);
        let (detected, faulty) = (onset.detected, onset.faulty);
        let median_delay_s = onset.median_detection_delay_s;
        let alarms = rows
            .iter()
            .filter(|r| r.true_label == healthy_name && r.detection_s.is_some())
            .count();
        let threshold = cal.likelihood_threshold.unwrap_or(f64::NAN);
        table.push(DetectorRow {
            llr_clip: clip,
            threshold,
            detected,
            faulty,
            healthy_alarms: alarms,
            healthy: all.len() - faulty,
            median_delay_s,
            correct,
            chosen: false,
        });
        let delay_ms = median_delay_s.map_or(i64::MIN, |s| -(s * 1e3).round() as i64);
        let score = (correct, detected, delay_ms);
        if best.as_ref().is_none_or(|(b, _, _, _)| score > *b) {
            best = Some((score, table.len() - 1, c, cal));
        }
    }
    let (_, row, cfg, cal) = best.expect("the clip grid is not empty");
    table[row].chosen = true;
    Ok((cfg, cal))
}

/// Estimates the surrogate's process noise and the measurement noise from twin data, then
/// calibrates and selects every bank on the twin calibration split (thresholds on its healthy
/// runs, process-noise factor and decision rule on all of it).
fn calibrate_all(
    exp: &Experiment,
    surrogate: &Surrogate,
    healthy: &[&Trajectory],
    all: &[&Trajectory],
    steps: &Steps<'_>,
) -> Result<BankModels, ExperimentError> {
    let c = &exp.config;
    let m = exp.diagnosed();
    let model = SurrogateModel::new(surrogate.to_step(Precision::F32));
    let input = SurrogateInput { diagnosed: m };
    let surrogate_q = one_step_error_variance(
        &model,
        &input,
        |tr, k| {
            let mut x = tr.xyz[k].to_vec();
            x.extend_from_slice(&tr.pos_at(k)[..m]);
            x
        },
        m,
        healthy,
    );
    let section = &c.bank;
    let mut base = section.filter.clone();
    let mut q = surrogate_q.clone();
    if section.estimate_noise {
        let r = c.twin.noise.xyz_std.powi(2) + section.measurement_noise_floor.powi(2);
        base.ekf.measurement_noise = twinfault_filter::Covariance::Isotropic(r * section.r_scale);
        q.iter_mut().for_each(|v| *v *= section.q_scale);
    } else {
        q = process_variances(&base.ekf.process_noise, q.len());
    }
    let offsets = exp
        .conditions
        .iter()
        .any(|c| matches!(c, Condition::SteadyStateError { .. }));
    base.modes = bank_modes(m, false, offsets);
    base.hold_values = surrogate_hold_values(m, section.hold_from_estimate);
    let trims = if section.select_on_twin {
        section.trim_grid.clone()
    } else {
        vec![base.score.trim_fraction]
    };
    let point = |q_scale, q_xyz_scale| GridPoint {
        q_scale,
        q_xyz_scale,
        change_point_drift: None,
        onset: None,
    };
    let grid: Vec<GridPoint> = if section.select_on_twin {
        section
            .q_scale_grid
            .iter()
            .flat_map(|&j| section.q_xyz_scale_grid.iter().map(move |&x| point(j, x)))
            .collect()
    } else {
        vec![point(1.0, 1.0)]
    };
    let margin_clips = if section.select_on_twin {
        section.margin_clip_grid.clone()
    } else {
        vec![crate::selection::MARGIN_CLIP]
    };
    let ctx = SelectionContext {
        model: &model,
        input: &input,
        calibration: &section.calibration,
        diagnosed: m,
        runs: all,
        trims: &trims,
        folds: section.selection_folds,
        margin_clips: &margin_clips,
    };
    // The paper's bank's change-point drift and onset are further axes of its grid.
    let (drifts, onsets) = if section.select_on_twin {
        (
            section.change_point_drift_grid.clone(),
            section.change_point_onset_grid.clone(),
        )
    } else {
        (
            vec![0.0],
            vec![twinfault_filter::OnsetSource::LikelihoodChangePoint],
        )
    };
    let mut paper_grid = Vec::with_capacity(grid.len() * drifts.len() * onsets.len());
    for p in &grid {
        for &d in &drifts {
            for &o in &onsets {
                paper_grid.push(GridPoint {
                    change_point_drift: Some(d),
                    onset: Some(o),
                    ..*p
                });
            }
        }
    }
    let physics_grid: Vec<GridPoint> = if section.select_on_twin {
        c.physics_bank
            .q_scale_grid
            .iter()
            .map(|&f| point(f, 1.0))
            .collect()
    } else {
        vec![point(1.0, 1.0)]
    };
    let select_clip = section.select_on_twin
        && section.augmented_detection == twinfault_filter::DetectionStatistic::LikelihoodRatio;
    // The bar's steps: one bank run over the calibration split each.
    steps.expect(
        paper_grid.len()
            + if section.augmented {
                grid.len()
                    + if select_clip {
                        section.llr_clip_grid.len()
                    } else {
                        0
                    }
            } else {
                0
            }
            + if c.physics_bank.enabled {
                physics_grid.len()
            } else {
                0
            },
    );
    let say = &|msg: &str| steps.step(msg);
    let mut selection = Vec::new();
    let mut detector_selection = Vec::new();
    let mut clips = Vec::new();

    let (augmented, augmented_calibration) = if section.augmented {
        let mut aug = base.clone();
        aug.modes = bank_modes(m, true, offsets);
        aug.detection.statistic = section.augmented_detection;
        let (cfg, cal) = select_bank(
            &ctx,
            method::MEKF_SURROGATE_AUGMENTED,
            &aug,
            &q,
            3,
            &grid,
            section.augmented_detection,
            &mut selection,
            &mut clips,
            say,
        )?;
        let (cfg, cal) = if select_clip {
            let labels: Vec<u8> = exp.conditions.iter().map(|c| c.id(m)).collect();
            select_detector(
                &model,
                &input,
                &cfg,
                &section.llr_clip_grid,
                &section.calibration,
                &labels,
                c.twin.dt,
                m,
                healthy,
                all,
                &mut detector_selection,
                say,
            )?
        } else {
            (cfg, cal)
        };
        (Some(cfg), Some(cal))
    } else {
        (None, None)
    };

    // The paper's bank: the nominal observer over the whole run, a fault declared when its
    // whole-trajectory RMSE passes the level calibrated on healthy twin runs, then the stuck
    // observer with the lowest score; each stuck observer holds its motor's last command
    // before the onset, dated by the likelihood change point of one onset observer per motor
    // (with the augmented bank's likelihood-ratio clip when it has one).
    let mut paper = base.clone();
    paper.modes = bank_modes(m, false, offsets);
    paper.hold_values = surrogate_hold_values(m, false);
    paper.onset = twinfault_filter::OnsetSource::LikelihoodChangePoint;
    if let Some(aug) = &augmented {
        paper.detection.llr_clip = aug.detection.llr_clip;
        paper.detection.llr_drift = aug.detection.llr_drift;
    }
    let (standard, calibration) = select_bank(
        &ctx,
        method::MEKF_SURROGATE,
        &paper,
        &q,
        3,
        &paper_grid,
        twinfault_filter::DetectionStatistic::TrajectoryRmse,
        &mut selection,
        &mut clips,
        say,
    )?;

    let (physics, physics_calibration) = if c.physics_bank.enabled {
        let model = PhysicsModel::new(&exp.robot, &c.twin, m);
        let input = PhysicsInput { diagnosed: m };
        let dt = c.twin.dt;
        let few = &healthy[..healthy.len().min(c.physics_bank.max_calibration)];
        let q = one_step_error_variance(
            &model,
            &input,
            |tr, k| {
                let mut x = tr.pos_at(k)[..m].to_vec();
                let prev = tr.pos_at(k.saturating_sub(1));
                x.extend((0..m).map(|j| (tr.pos_at(k)[j] - prev[j]) / dt));
                x
            },
            m,
            few,
        );
        let mut cfg = base.clone();
        cfg.ekf.initial_covariance = twinfault_filter::Covariance::Isotropic(1e-4);
        cfg.ekf.jacobian = section.physics_jacobian.clone();
        cfg.hold_values = if section.hold_from_estimate {
            (0..m).map(twinfault_filter::HoldValue::Estimate).collect()
        } else {
            vec![twinfault_filter::HoldValue::Command; m]
        };
        let labels: Vec<u8> = exp.conditions.iter().map(|c| c.id(m)).collect();
        // Its calibration runs: evenly over the labels, plus healthy runs for the level.
        let mut runs = spread(all, &labels, c.physics_bank.max_calibration);
        for tr in few {
            if !runs.iter().any(|r| r.id == tr.id) {
                runs.push(tr);
            }
        }
        let q: Vec<f64> = q.iter().map(|v| v * section.q_scale).collect();
        // No end-effector states: the grid's second factor is unused.
        // The paper's protocol with the physics twin as the model; its onset is the CUSUM of
        // the nominal residuals at the end of the run (no onset observers: the timing baseline
        // keeps its five observers).
        cfg.onset = twinfault_filter::OnsetSource::EndOfRun;
        let pctx = SelectionContext {
            model: &model,
            input: &input,
            calibration: &section.calibration,
            diagnosed: m,
            runs: &runs,
            trims: &trims,
            folds: section.selection_folds,
            margin_clips: &margin_clips,
        };
        let (cfg, cal) = select_bank(
            &pctx,
            method::MEKF_PHYSICS,
            &cfg,
            &q,
            0,
            &physics_grid,
            twinfault_filter::DetectionStatistic::TrajectoryRmse,
            &mut selection,
            &mut clips,
            say,
        )?;
        (Some(cfg), Some(cal))
    } else {
        (None, None)
    };

    Ok(BankModels {
        diagnosed: m,
        labels: twinfault_data::label_names(m),
        standard,
        augmented,
        calibration,
        augmented_calibration,
        physics,
        physics_calibration,
        surrogate_q,
        selection,
        detector_selection,
        margin_clips: clips,
    })
}

/// The diagonal of a configured covariance (the process noise the user set by hand).
fn process_variances(cov: &twinfault_filter::Covariance, n: usize) -> Vec<f64> {
    match cov {
        twinfault_filter::Covariance::Isotropic(v) => vec![*v; n],
        twinfault_filter::Covariance::Diagonal(d) => d.clone(),
        twinfault_filter::Covariance::Full(rows) => (0..n).map(|i| rows[i][i]).collect(),
    }
}

fn run_single(exp: &Experiment, opts: &RunOptions) -> Result<RunSummary, ExperimentError> {
    let start = Instant::now();
    let p = Progress { quiet: opts.quiet };
    let prepared = prepare(exp, opts)?;
    let c = &exp.config;
    let models = opts.runs_dir.join(&c.name).join("models");
    save_models(&prepared, &models)?;
    // One cache for all experiments: a stage key hashes exactly its inputs, so experiments that
    // share a dataset or a model share its stage.
    let cache = Cache::new(opts.runs_dir.join("cache"));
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
            let mut output = evaluate_all(exp, &prepared, opts, &|_| true)?;
            for (name, secs, outcome) in &stages {
                output.metrics.stage_seconds.insert(name.clone(), *secs);
                let cached = matches!(outcome, StageOutcome::Cached);
                output.metrics.stage_cached.insert(name.clone(), cached);
            }
            output.metrics.stage_cached.insert("evaluate".into(), false);
            output
                .metrics
                .stage_seconds
                .insert("evaluate".into(), t0.elapsed().as_secs_f64());
            output
                .metrics
                .stage_seconds
                .insert("total_before_figures".into(), start.elapsed().as_secs_f64());
            output.write(dir, exp)
        },
    )?;
    let seconds = t0.elapsed().as_secs_f64();
    p.stage("evaluate", seconds, &outcome);
    stages.push(("evaluate".into(), seconds, outcome));
    // results/NAME is a copy of the evaluate stage's output, replaced in one rename.
    let results = opts.results_dir.join(&c.name);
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
    crate::results::keep_notes(&results, staged.path())?;
    staged.commit()?;
    let metrics: Metrics = crate::results::read_json(&results.join(files::METRICS))?;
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

/// Everything `evaluate` produces before it is written.
pub(crate) struct Output {
    pub(crate) metrics: Metrics,
    pub(crate) predictions: Vec<Prediction>,
    pub(crate) timing: Vec<Timing>,
    pub(crate) traces: Traces,
}

impl Output {
    pub(crate) fn write(&self, dir: &Path, exp: &Experiment) -> Result<(), ExperimentError> {
        write_json(&dir.join(files::METRICS), &self.metrics)?;
        write_file_atomic(
            &dir.join(files::PREDICTIONS),
            predictions_csv(&self.predictions).as_bytes(),
        )?;
        write_file_atomic(
            &dir.join(files::TIMING),
            timing_csv(&self.timing).as_bytes(),
        )?;
        write_json(&dir.join(files::TRACES), &self.traces)?;
        write_file_atomic(&dir.join(files::CONFIG), exp.resolved_toml().as_bytes())?;
        if let Some(f) = &self.traces.fidelity {
            write_file_atomic(&dir.join(files::FIDELITY), f.to_csv().as_bytes())?;
        }
        write_file_atomic(
            &dir.join(files::REPORT),
            crate::report::report(exp, &self.metrics, &self.traces).as_bytes(),
        )?;
        Ok(())
    }
}

/// Runs every method on every test set. `keep_set` filters the sets (the sweep keeps all).
pub(crate) fn evaluate_all(
    exp: &Experiment,
    prepared: &Prepared,
    opts: &RunOptions,
    keep_set: &dyn Fn(&str) -> bool,
) -> Result<Output, ExperimentError> {
    let c = &exp.config;
    let m = exp.diagnosed();
    let p = Progress { quiet: opts.quiet };
    let names = |id: u8| prepared.twin.label_name(id);
    let splits = split(&prepared.twin.trajectories, exp);

    let mut sets: Vec<(String, Vec<&Trajectory>, Vec<u8>)> = Vec::new();
    let twin_labels: Vec<u8> = exp.conditions.iter().map(|c| c.id(m)).collect();
    sets.push((
        "twin_test".into(),
        splits
            .test
            .iter()
            .map(|&i| &prepared.twin.trajectories[i])
            .collect(),
        twin_labels,
    ));
    let real_labels: Vec<u8> = real_conditions(exp).iter().map(|c| c.id(m)).collect();
    for (name, _, data) in &prepared.real {
        sets.push((
            name.clone(),
            data.trajectories.iter().collect(),
            real_labels.clone(),
        ));
    }
    sets.retain(|(name, _, _)| keep_set(name));

    let surrogate = SurrogateModel::new(prepared.surrogate.to_step(Precision::F32));
    let mut test_sets = BTreeMap::new();
    let mut predictions = Vec::new();
    let mut timing = Vec::new();
    let mut traces = Traces::default();

    for (set, trajectories, labels) in &sets {
        let label_names: Vec<String> = labels.iter().map(|&l| names(l)).collect();
        let mut methods = BTreeMap::new();
        let standard = &prepared.bank.standard;
        // With the onset given, the bank needs no onset observers; nothing else changes.
        let known_onset_bank = BankConfig {
            onset: twinfault_filter::OnsetSource::Detection,
            ..standard.clone()
        };
        let mut banks: Vec<(&str, BankConfig, bool)> = vec![
            (method::MEKF_SURROGATE, standard.clone(), false),
            (method::MEKF_SURROGATE_KNOWN_ONSET, known_onset_bank, true),
        ];
        if let Some(aug) = &prepared.bank.augmented {
            banks.push((method::MEKF_SURROGATE_AUGMENTED, aug.clone(), false));
        }
        let dt = c.twin.dt;
        let known_onset =
            |tr: &Trajectory| onset_step(tr.fault_onset_s.unwrap_or(c.bank.known_onset_s), dt);
        for (name, cfg, known) in banks {
            let bar = p.bar(trajectories.len(), name);
            let verdicts = run_bank_with_onsets(
                &surrogate,
                &SurrogateInput { diagnosed: m },
                &cfg,
                m,
                trajectories,
                known.then_some(&known_onset as &(dyn Fn(&Trajectory) -> usize + Sync)),
                &|| bar.inc(1),
            )?;
            bar.finish_and_clear();
            let secs = mean_seconds(&verdicts);
            let (pairs, rows) = bank_predictions(
                set,
                name,
                labels,
                &names,
                m,
                c.twin.dt,
                trajectories,
                &verdicts,
            );
            let mut metrics = metrics_from_pairs(&pairs, labels.len(), secs);
            metrics.extra.insert(
                "onset".into(),
                serde_json::to_value(onset_stats(&rows)).expect("serializable"),
            );
            metrics.extra.insert(
                "protocols".into(),
                protocol_counts(&cfg, trajectories, &verdicts, m),
            );
            // The online bank starts its stuck observers at the alarm (never at a known onset).
            if !known && cfg.onset == twinfault_filter::OnsetSource::Detection {
                let online = online_stats(
                    &surrogate,
                    &SurrogateInput { diagnosed: m },
                    &cfg,
                    m,
                    c.twin.dt,
                    trajectories,
                )?;
                metrics.extra.insert(
                    "online".into(),
                    serde_json::to_value(online).expect("serializable"),
                );
            }
            methods.insert(name.to_string(), metrics);
            timing.push(Timing {
                what: name.into(),
                set: set.clone(),
                seconds_per_trajectory: secs,
                trajectories: trajectories.len(),
            });
            predictions.extend(rows);
            // Figures: the standard bank's observers on the real runs, the augmented bank's
            // detector on the real and the twin test runs (drop policy only).
            let observers_here = name == method::MEKF_SURROGATE && set.starts_with("real");
            let detector_here = name == method::MEKF_SURROGATE_AUGMENTED;
            if (observers_here || detector_here) && !set.ends_with("_group") {
                for (tr, v) in traced_verdicts(exp, trajectories, &cfg, &surrogate)? {
                    if observers_here {
                        traces
                            .observers
                            .extend(observer_trace(set, tr, &v, m, &names));
                    }
                    if detector_here {
                        traces
                            .detections
                            .extend(detection_trace(set, name, tr, &v, &cfg, m, &names));
                    }
                }
            }
        }
        if let (Some(cfg), true) = (&prepared.bank.physics, c.physics_bank.enabled) {
            let model = PhysicsModel::new(&exp.robot, &c.twin, m);
            let chosen = spread(
                trajectories,
                labels,
                if set == "twin_test" {
                    c.physics_bank.max_twin_test
                } else {
                    usize::MAX
                },
            );
            let bar = p.bar(chosen.len(), method::MEKF_PHYSICS);
            let verdicts = run_bank(
                &model,
                &PhysicsInput { diagnosed: m },
                cfg,
                m,
                &chosen,
                &|| bar.inc(1),
            )?;
            bar.finish_and_clear();
            let secs = mean_seconds(&verdicts);
            let (pairs, rows) = bank_predictions(
                set,
                method::MEKF_PHYSICS,
                labels,
                &names,
                m,
                c.twin.dt,
                &chosen,
                &verdicts,
            );
            let mut metrics = metrics_from_pairs(&pairs, labels.len(), secs);
            metrics.extra.insert(
                "evaluated_trajectories".into(),
                serde_json::json!(chosen.len()),
            );
            metrics.extra.insert(
                "onset".into(),
                serde_json::to_value(onset_stats(&rows)).expect("serializable"),
            );
            metrics.extra.insert(
                "protocols".into(),
                protocol_counts(cfg, &chosen, &verdicts, m),
            );
            methods.insert(method::MEKF_PHYSICS.to_string(), metrics);
            timing.push(Timing {
                what: method::MEKF_PHYSICS.into(),
                set: set.clone(),
                seconds_per_trajectory: secs,
                trajectories: chosen.len(),
            });
            predictions.extend(rows);
        }
        if let Some((cls, meta)) = &prepared.classifier {
            let owned: Vec<Trajectory> = trajectories.iter().map(|t| (*t).clone()).collect();
            let start = Instant::now();
            let pred = cls.predict(&owned)?;
            let secs = start.elapsed().as_secs_f64() / owned.len().max(1) as f64;
            let mut pairs = Vec::new();
            for (tr, (label, probs)) in owned.iter().zip(&pred) {
                let t = labels
                    .iter()
                    .position(|&l| l == tr.label)
                    .expect("set labels");
                pairs.push((
                    t,
                    labels
                        .iter()
                        .position(|&l| l == *label)
                        .unwrap_or(usize::MAX),
                ));
                predictions.push(Prediction {
                    set: set.clone(),
                    method: method::LSTM_CLASSIFIER.into(),
                    trajectory: tr.id,
                    true_label: names(tr.label),
                    predicted_label: names(*label),
                    rmse: Vec::new(),
                    probabilities: probs.clone(),
                    detection_s: None,
                    onset_estimate_s: None,
                    true_onset_s: tr.fault_onset_s,
                });
            }
            let mut metrics = metrics_from_pairs(&pairs, labels.len(), secs);
            let per_seed: Vec<f64> = meta
                .test_counts
                .iter()
                .filter_map(|counts| counts.get(set).map(|&(k, n)| k as f64 / n.max(1) as f64))
                .collect();
            let counts: Vec<String> = meta
                .test_counts
                .iter()
                .filter_map(|counts| counts.get(set).map(|&(k, n)| format!("{k}/{n}")))
                .collect();
            let mean = per_seed.iter().sum::<f64>() / per_seed.len().max(1) as f64;
            let sd = if per_seed.len() > 1 {
                (per_seed.iter().map(|a| (a - mean).powi(2)).sum::<f64>()
                    / (per_seed.len() - 1) as f64)
                    .sqrt()
            } else {
                0.0
            };
            metrics
                .extra
                .insert("accuracy_mean".into(), serde_json::json!(mean));
            metrics
                .extra
                .insert("accuracy_sd".into(), serde_json::json!(sd));
            metrics
                .extra
                .insert("seeds".into(), serde_json::json!(per_seed));
            metrics
                .extra
                .insert("seed_values".into(), serde_json::json!(meta.seeds));
            metrics
                .extra
                .insert("seed_counts".into(), serde_json::json!(counts));
            metrics
                .extra
                .insert("kept_seed".into(), serde_json::json!(meta.kept_seed));
            methods.insert(method::LSTM_CLASSIFIER.to_string(), metrics);
            timing.push(Timing {
                what: method::LSTM_CLASSIFIER.into(),
                set: set.clone(),
                seconds_per_trajectory: secs,
                trajectories: owned.len(),
            });
        }
        test_sets.insert(
            set.clone(),
            TestSetMetrics {
                n: trajectories.len(),
                labels: label_names,
                methods,
            },
        );
    }

    timing.push(Timing {
        what: "twin_generation".into(),
        set: "twin".into(),
        seconds_per_trajectory: prepared.generate_meta.seconds_per_trajectory,
        trajectories: prepared.generate_meta.trajectories,
    });

    // Surrogate quality: `twin` on the clean healthy twin runs it held out for early stopping,
    // `twin_test` on the healthy twin test runs (which carry the logging artifacts when the
    // twin is configured with them), `real_healthy` on the healthy real runs.
    let step = prepared.surrogate.to_step(Precision::F64);
    let twin_clean: Vec<Trajectory> = prepared
        .twin
        .trajectories
        .iter()
        .filter(|t| prepared.surrogate_validation.contains(&t.id))
        .cloned()
        .collect();
    let twin_healthy: Vec<Trajectory> = splits
        .test
        .iter()
        .map(|&i| prepared.twin.trajectories[i].clone())
        .filter(|t| t.label == 0)
        .collect();
    let horizon = c.twin.commands.steps() as f64 * c.twin.dt;
    let mut one_step = serde_json::Map::new();
    let mut free_run = serde_json::Map::new();
    for (name, set) in [("twin", &twin_clean), ("twin_test", &twin_healthy)] {
        if set.is_empty() {
            continue;
        }
        let metrics = surrogate_metrics(&step, set, horizon)?;
        one_step.insert(name.into(), serde_json::json!(metrics.one_step_rmse_mm));
        free_run.insert(name.into(), serde_json::json!(metrics.free_run_rmse_mm));
    }
    if let Some(t) = twin_clean.first().or(twin_healthy.first()) {
        traces.free_runs.push(free_run_trace("twin", t, &step, m));
    }
    let real_healthy: Option<Vec<Trajectory>> = prepared.real.first().map(|(_, _, d)| {
        d.trajectories
            .iter()
            .filter(|t| t.label == 0)
            .cloned()
            .collect()
    });
    let mut fid = None;
    if let Some(real_healthy) = real_healthy.filter(|v| !v.is_empty()) {
        let rm = surrogate_metrics(&step, &real_healthy, horizon)?;
        one_step.insert(
            "real_healthy".into(),
            serde_json::json!(rm.one_step_rmse_mm),
        );
        free_run.insert(
            "real_healthy".into(),
            serde_json::json!(rm.free_run_rmse_mm),
        );
        traces
            .free_runs
            .push(free_run_trace("real", &real_healthy[0], &step, m));
        let (_, _, data) = &prepared.real[0];
        fid = Some(fidelity(exp, data));
    }
    // The banks run the f32 step; the f64 one is timed for comparison.
    let timing_step = prepared.surrogate.time_step_us(Precision::F32);
    let timing_step_f64 = prepared.surrogate.time_step_us(Precision::F64);
    let surrogate_json = serde_json::json!({
        "one_step_rmse_mm": one_step,
        "free_run_rmse_mm": free_run,
        "free_run_horizon_s": horizon,
        "step_us": timing_step.step_us,
        "step_only_us": timing_step.step_only_us,
        "step_burn_us": timing_step.step_burn_us,
        "step_precision": "f32",
        "step_f64_us": timing_step_f64.step_us,
        "step_only_f64_us": timing_step_f64.step_only_us,
        "hidden_size": step.hidden_size(),
        "layers": step.layers(),
        "training": prepared.surrogate_training,
    });
    let twin_json = serde_json::json!({
        "generation": prepared.generate_meta,
        "simulink_seconds_per_trajectory": 8.0 * 3600.0 / 3600.0,
        "fidelity": fid.as_ref().map(|f| serde_json::json!({
            "joint_rmse_deg": f.joint_rmse_deg,
            "xyz_rmse_mm": f.xyz_rmse_mm,
            "runs": f.runs.len(),
        })),
    });
    traces.fidelity = fid;
    let calibration_json = serde_json::json!({
        "mekf_surrogate": prepared.bank.calibration,
        "mekf_surrogate_augmented": prepared.bank.augmented_calibration,
        "mekf_physics": prepared.bank.physics_calibration,
        "surrogate_process_noise_variance": prepared.bank.surrogate_q,
        "selection_on_twin_calibration_split": prepared.bank.selection,
        "detector_selection_on_twin_calibration_split": prepared.bank.detector_selection,
        "margin_clip_selection_on_twin_calibration_split": prepared.bank.margin_clips,
        "decision_rules": {
            "mekf_surrogate": prepared.bank.standard.decision,
            "mekf_surrogate_augmented": prepared.bank.augmented.as_ref().map(|b| b.decision),
            "mekf_physics": prepared.bank.physics.as_ref().map(|b| b.decision),
        },
        "cache_keys": prepared.keys,
    });
    Ok(Output {
        metrics: Metrics {
            experiment: c.name.clone(),
            test_sets,
            surrogate: surrogate_json,
            twin: twin_json,
            calibration: calibration_json,
            stage_seconds: BTreeMap::new(),
            stage_cached: BTreeMap::new(),
            version: env!("CARGO_PKG_VERSION").to_string(),
            provenance: exp.provenance.clone(),
        },
        predictions,
        timing,
        traces,
    })
}

/// Correct decisions of a bank's verdicts under both decision protocols (detect-then-isolate
/// with the calibrated level, and the lowest score over all observers), and the kept one.
fn protocol_counts(
    cfg: &BankConfig,
    trajectories: &[&Trajectory],
    verdicts: &[crate::evaluate::BankVerdict],
    m: usize,
) -> serde_json::Value {
    let count = |rule: DecisionRule| {
        trajectories
            .iter()
            .zip(verdicts)
            .filter(|(tr, v)| {
                let d = &v.diagnosis;
                d.modes
                    .get(d.decide(rule))
                    .is_some_and(|&mode| mode_label(mode, m) == tr.label)
            })
            .count()
    };
    serde_json::json!({
        "detect_then_isolate": count(DecisionRule::Threshold),
        "argmin_all": count(DecisionRule::ArgminAll),
        "n": trajectories.len(),
        "kept": cfg.decision,
    })
}

fn mean_seconds(verdicts: &[crate::evaluate::BankVerdict]) -> f64 {
    verdicts.iter().map(|v| v.seconds).sum::<f64>() / verdicts.len().max(1) as f64
}

/// At most `max` trajectories, taken evenly over the labels in order.
fn spread<'a>(trajectories: &[&'a Trajectory], labels: &[u8], max: usize) -> Vec<&'a Trajectory> {
    if trajectories.len() <= max {
        return trajectories.to_vec();
    }
    let per = (max / labels.len().max(1)).max(1);
    let mut out = Vec::new();
    for &l in labels {
        out.extend(
            trajectories
                .iter()
                .filter(|t| t.label == l)
                .take(per)
                .copied(),
        );
    }
    out
}

fn free_run_trace(
    source: &str,
    tr: &Trajectory,
    step: &twinfault_learn::SurrogateStep,
    m: usize,
) -> FreeRunTrace {
    let n = step.state_dim();
    let mut x0 = tr.xyz[0].to_vec();
    x0.extend_from_slice(&tr.pos_at(0)[..m]);
    let u: Vec<f64> = (1..tr.steps())
        .flat_map(|k| tr.cmd_at(k)[..m].to_vec())
        .collect();
    let run = step.free_run(&x0, &u);
    FreeRunTrace {
        source: source.into(),
        trajectory: tr.id,
        t: tr.t.clone(),
        truth: tr.xyz.clone(),
        free_run: std::iter::once(tr.xyz[0])
            .chain(run.chunks_exact(n).map(|s| [s[0], s[1], s[2]]))
            .collect(),
    }
}

/// A bank's verdicts with traces on the first healthy and the first motor-1-stuck run of a set.
fn traced_verdicts<'a>(
    exp: &Experiment,
    trajectories: &[&'a Trajectory],
    cfg: &BankConfig,
    surrogate: &SurrogateModel,
) -> Result<Vec<(&'a Trajectory, crate::evaluate::BankVerdict)>, ExperimentError> {
    let m = exp.diagnosed();
    let mut cfg = cfg.clone();
    cfg.trace = true;
    let mut out = Vec::new();
    for label in [0u8, 1u8] {
        if let Some(&tr) = trajectories.iter().find(|t| t.label == label) {
            let v = run_bank(
                surrogate,
                &SurrogateInput { diagnosed: m },
                &cfg,
                m,
                &[tr],
                &|| {},
            )?;
            out.extend(v.into_iter().map(|v| (tr, v)));
        }
    }
    Ok(out)
}
