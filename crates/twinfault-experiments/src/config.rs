//! Experiment configuration: one TOML file per experiment under `experiments/`.
//!
//! Parsing rejects unknown keys; [`ExperimentConfig::load`] then validates every value and
//! resolves paths relative to the TOML file, so that everything past loading can trust its inputs.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use twinfault_data::{Condition, GlitchPolicy, RecordingLayout};
use twinfault_filter::{BankConfig, CalibrationConfig};
use twinfault_learn::{ClassifierConfig, SurrogateConfig};
use twinfault_robot::{ChainSpec, RobotModel};
use twinfault_twin::{TwinConfig, TwinError};

use crate::error::ExperimentError;

/// The robot under diagnosis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSection {
    /// URDF file, relative to the TOML file.
    pub urdf: PathBuf,
    /// Actuated revolute joints, root first (default: `joint1`..`joint5`).
    #[serde(default = "default_actuated")]
    pub actuated: Vec<String>,
    /// How many of the first actuated joints are diagnosed (motors `1..=diagnosed`) (default: `4`).
    #[serde(default = "default_diagnosed")]
    pub diagnosed: usize,
    /// End-effector link (default: `gripper_base`).
    #[serde(default = "default_end_effector")]
    pub end_effector: String,
}

fn default_actuated() -> Vec<String> {
    (1..=5).map(|j| format!("joint{j}")).collect()
}
fn default_diagnosed() -> usize {
    4
}
fn default_end_effector() -> String {
    "gripper_base".into()
}

/// Fractions of each label's twin trajectories per role.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SplitSection {
    /// Training of the surrogate (healthy only) and the classifier; each network holds out its
    /// own `validation_fraction` of these for early stopping (default: `0.7`).
    pub train: f64,
    /// Threshold calibration of the bank (healthy only) (default: `0.15`).
    pub calibration: f64,
    /// The twin test set (default: `0.15`).
    pub test: f64,
}

impl Default for SplitSection {
    fn default() -> Self {
        Self {
            train: 0.7,
            calibration: 0.15,
            test: 0.15,
        }
    }
}

/// The simulated dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DatasetSection {
    /// Label names to generate (default: healthy and every motor stuck).
    pub labels: Vec<String>,
    /// Trajectories per label (default: `400`).
    pub per_label: usize,
    /// Roles of the trajectories (default: see [`SplitSection`]).
    pub split: SplitSection,
    /// Whether the training trajectories also carry the twin's logging artifacts
    /// (`twin.commands.delay_probability`, `twin.noise.logging_pause_probability`); by default
    /// they are simulated without, so that the surrogate learns the servos, not the logger
    /// (default: `false`).
    pub artifacts_in_training: bool,
}

impl Default for DatasetSection {
    fn default() -> Self {
        Self {
            labels: [
                "healthy",
                "motor_1_stuck",
                "motor_2_stuck",
                "motor_3_stuck",
                "motor_4_stuck",
            ]
            .iter()
            .map(|s| s.to_string())
            .collect(),
            per_label: 400,
            split: SplitSection::default(),
            artifacts_in_training: false,
        }
    }
}

/// The real-robot recordings to test on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealSection {
    /// Directory with the `label_K` folders, relative to the TOML file.
    pub recordings: PathBuf,
    /// Test-set name in results (default: `real_` + the directory name with `-` as `_`).
    #[serde(default)]
    pub name: Option<String>,
    /// Labels to test on (default: the dataset's labels).
    #[serde(default)]
    pub labels: Option<Vec<String>>,
    /// Glitch policies to evaluate; the first is the headline test set, the others are reported
    /// as `NAME_POLICY` (default: `["drop", "group"]`).
    #[serde(default = "default_glitches")]
    pub glitches: Vec<GlitchPolicy>,
    /// Layout of the recordings (default: the ArmPi FPV sessions').
    #[serde(default)]
    pub layout: RecordingLayout,
}

fn default_glitches() -> Vec<GlitchPolicy> {
    vec![GlitchPolicy::Drop, GlitchPolicy::Group]
}

/// The LSTM classifier baseline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClassifierSection {
    /// Train it at all (default: `true`).
    pub enabled: bool,
    /// Seeds to repeat the training with; the best-validation model is kept and evaluated
    /// (default: `[1]`).
    pub seeds: Vec<u64>,
    /// Network and training, `[classifier.model]` (default: the research group's configuration).
    pub model: ClassifierConfig,
}

impl Default for ClassifierSection {
    fn default() -> Self {
        Self {
            enabled: true,
            seeds: vec![1],
            model: ClassifierConfig::default(),
        }
    }
}

/// The multi-observer bank(s).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BankSection {
    /// The observers: filters, detection, isolation, `[bank.filter]` (default: see [`BankConfig`]).
    pub filter: BankConfig,
    /// Threshold calibration (default: 1 % false alarms on healthy twin calibration runs).
    pub calibration: CalibrationConfig,
    /// Also evaluate the augmented variant (stuck angle as a filter state) (default: `true`).
    pub augmented: bool,
    /// The augmented bank's detection statistic: its fault observers run from the first step,
    /// so it can compare their likelihoods with the nominal one's (default:
    /// `"likelihood_ratio"`; `"window_rmse"` is the nominal residual test of the standard bank).
    pub augmented_detection: twinfault_filter::DetectionStatistic,
    /// Candidate clips `a` of the augmented bank's per-step likelihood ratios (see
    /// `twinfault_filter::DetectionConfig::llr_clip`), for `select_on_twin`. After the bank's
    /// noise, trim and rule are chosen, each clip gets its alarm level from the healthy
    /// calibration runs; kept is the clip with the most correct decisions on the twin
    /// calibration split (a clip matters for them only under the threshold rule), then the most
    /// faulty runs alarmed, then the shorter median delay, then the earlier one in the list
    /// (default: `[0.1]`).
    pub llr_clip_grid: Vec<f64>,
    /// Set `Q` from the surrogate's one-step error variance on the healthy calibration runs and
    /// `R` from the twin's sensor noise, instead of `filter.ekf` (default: `true`).
    pub estimate_noise: bool,
    /// Factor on the estimated `Q` (default: `1.0`).
    pub q_scale: f64,
    /// Factor on the estimated `R` (default: `1.0`).
    pub r_scale: f64,
    /// Standard deviation added in quadrature to the twin's sensor noise for `R` (m): the servo
    /// quantization seen through the forward kinematics (default: `0.0005`).
    pub measurement_noise_floor: f64,
    /// The physics-twin bank's stuck observers hold their motor at the nominal observer's
    /// estimate of its angle at the onset (`true`) or at its last command before the onset
    /// (`false`); the paper's surrogate bank always holds the last command, as the paper does
    /// (default: `true`).
    pub hold_from_estimate: bool,
    /// Choose the process-noise factors (from `q_scale_grid` × `q_xyz_scale_grid`), the trim
    /// and the decision protocol (detect-then-isolate, or the lowest score over all observers)
    /// on the twin calibration split, by cross-validation (see `crate::selection`)
    /// (default: `true`).
    pub select_on_twin: bool,
    /// Candidate factors on the estimated `Q` of the joint states for `select_on_twin`
    /// (default: `[0.1, 1.0, 10.0]`).
    pub q_scale_grid: Vec<f64>,
    /// Candidate factors on the estimated `Q` of the end-effector states (default:
    /// `[0.01, 0.1, 1.0]`).
    pub q_xyz_scale_grid: Vec<f64>,
    /// Candidate trim fractions of the observers' score (see `twinfault_filter::ScoreConfig`)
    /// for `select_on_twin` (default: `[0.0]`, the plain RMSE).
    pub trim_grid: Vec<f64>,
    /// Folds of the cross-validation over the twin calibration runs that scores every candidate
    /// of the selection (by run, stratified by label), ≥ 2 (default: `5`).
    pub selection_folds: usize,
    /// Candidate clips `c` of the selection criterion's log margins, > 0; the selection keeps
    /// the one whose pick is right most often on held-out calibration runs (nested
    /// cross-validation, see `crate::selection`) (default: `[1.0]`).
    pub margin_clip_grid: Vec<f64>,
    /// Candidate drifts of the paper's bank's onset change point, as fractions of the
    /// likelihood-ratio clip in `[0, 1)` (see `twinfault_filter::ResidualDetector::change_point`)
    /// (default: `[0.0]`).
    pub change_point_drift_grid: Vec<f64>,
    /// Candidate onsets of the paper's bank: `"likelihood_change_point"` (one onset, from the
    /// onset observer with the largest evidence) and/or `"per_observer_change_point"` (each
    /// stuck observer from its own motor's) (default: `["likelihood_change_point"]`).
    pub change_point_onset_grid: Vec<twinfault_filter::OnsetSource>,
    /// The onset the known-onset variant of the paper's bank holds healthy runs from, which have
    /// no fault onset (faulty runs use their own); the research group's protocol freezes the
    /// stuck motor at 0.50 s (default: `0.5`).
    pub known_onset_s: f64,
    /// Jacobians of the physics-twin bank: forward differences with a relative step of 1e-3,
    /// since rapier computes in `f32` (default: `{ relative_step = 1e-3 }`).
    pub physics_jacobian: twinfault_filter::JacobianConfig,
}

impl Default for BankSection {
    fn default() -> Self {
        Self {
            filter: BankConfig::default(),
            calibration: CalibrationConfig::default(),
            augmented: true,
            augmented_detection: twinfault_filter::DetectionStatistic::LikelihoodRatio,
            llr_clip_grid: vec![0.1],
            estimate_noise: true,
            q_scale: 1.0,
            r_scale: 1.0,
            measurement_noise_floor: 0.0005,
            hold_from_estimate: true,
            select_on_twin: true,
            q_scale_grid: vec![0.1, 1.0, 10.0],
            q_xyz_scale_grid: vec![0.01, 0.1, 1.0],
            trim_grid: vec![0.0],
            selection_folds: 5,
            margin_clip_grid: vec![crate::selection::MARGIN_CLIP],
            change_point_drift_grid: vec![0.0],
            change_point_onset_grid: vec![twinfault_filter::OnsetSource::LikelihoodChangePoint],
            known_onset_s: 0.5,
            physics_jacobian: twinfault_filter::JacobianConfig {
                relative_step: Some(1e-3),
                ..twinfault_filter::JacobianConfig::default()
            },
        }
    }
}

/// The physics-twin-driven bank (the expensive multi-observer the surrogate replaces).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PhysicsBankSection {
    /// Evaluate it at all (default: `true`).
    pub enabled: bool,
    /// At most this many twin test trajectories (evenly over labels); the real runs are all
    /// evaluated (default: `50`).
    pub max_twin_test: usize,
    /// At most this many healthy calibration runs for its threshold (default: `30`).
    pub max_calibration: usize,
    /// Candidate factors on its process noise (estimated from one-step errors of the nominal twin
    /// on healthy runs), chosen with the trim and decision rule on the twin calibration split
    /// when `bank.select_on_twin` (default: `[1.0]`).
    pub q_scale_grid: Vec<f64>,
}

impl Default for PhysicsBankSection {
    fn default() -> Self {
        Self {
            enabled: true,
            max_twin_test: 50,
            max_calibration: 30,
            q_scale_grid: vec![1.0],
        }
    }
}

/// A sweep: every combination of the listed values is a point, a full experiment with its own
/// cached stages (points that share a dataset or a model share its stage). An axis left empty
/// keeps the experiment's own value. `twinfault run --shard i/n` computes every n-th point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepSection {
    /// Standard deviations of the xyz sensor noise (m); each regenerates the twin data
    /// (default: none, the twin's own noise).
    #[serde(default)]
    pub xyz_std: Vec<f64>,
    /// Seeds of the surrogate's initialisation and batch order; each retrains the surrogate and
    /// recalibrates the banks on the same data (default: none, `surrogate.seed`).
    #[serde(default)]
    pub surrogate_seed: Vec<u64>,
    /// Seeds of the LSTM classifier; each point trains the classifier with one seed (default:
    /// none, `classifier.seeds`).
    #[serde(default)]
    pub classifier_seed: Vec<u64>,
}

impl SweepSection {
    /// Whether the sweep varies a seed (a seed study) rather than only the noise.
    pub fn varies_seeds(&self) -> bool {
        !self.surrogate_seed.is_empty() || !self.classifier_seed.is_empty()
    }
}

/// An experiment as written in TOML.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentConfig {
    /// Name of the experiment: results go to `results/NAME/`, models to `runs/NAME/`.
    pub name: String,
    /// One line on what the experiment shows (default: empty).
    #[serde(default)]
    pub description: String,
    /// Master seed of the twin data (default: `2024`).
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// The robot.
    pub robot: RobotSection,
    /// The digital failure twin (default: see [`TwinConfig`]).
    #[serde(default)]
    pub twin: TwinConfig,
    /// The simulated dataset (default: see [`DatasetSection`]).
    #[serde(default)]
    pub dataset: DatasetSection,
    /// Real recordings to test on (default: none).
    #[serde(default)]
    pub real: Option<RealSection>,
    /// The surrogate LSTM (default: see [`SurrogateConfig`]).
    #[serde(default)]
    pub surrogate: SurrogateConfig,
    /// The LSTM classifier baseline (default: see [`ClassifierSection`]).
    #[serde(default)]
    pub classifier: ClassifierSection,
    /// The bank (default: see [`BankSection`]).
    #[serde(default)]
    pub bank: BankSection,
    /// The physics-twin bank (default: see [`PhysicsBankSection`]).
    #[serde(default)]
    pub physics_bank: PhysicsBankSection,
    /// A noise sweep instead of a single run (default: none).
    #[serde(default)]
    pub sweep: Option<SweepSection>,
}

fn default_seed() -> u64 {
    2024
}

/// A loaded, validated experiment with its paths resolved.
#[derive(Debug, Clone)]
pub struct Experiment {
    /// The configuration, paths made absolute.
    pub config: ExperimentConfig,
    /// The TOML file it came from.
    pub path: PathBuf,
    /// The robot model.
    pub robot: RobotModel,
    /// The conditions of the generated labels.
    pub conditions: Vec<Condition>,
    /// Where the configuration came from: the files it extends and the overrides applied.
    pub provenance: ConfigProvenance,
}

/// How a configuration was assembled (recorded in `config.resolved.toml` and `metrics.json`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ConfigProvenance {
    /// The files the configuration extends, nearest first (`extends = "..."`).
    #[serde(default)]
    pub extends: Vec<PathBuf>,
    /// The `--set KEY=VALUE` overrides, in the order applied.
    #[serde(default)]
    pub overrides: Vec<String>,
    /// The git commit of the source tree the binary ran from, when known.
    #[serde(default)]
    pub source_commit: Option<String>,
}

/// The key of a configuration that names the file it extends (relative to itself).
pub const EXTENDS_KEY: &str = "extends";

impl ExperimentConfig {
    /// Reads, validates and resolves an experiment file.
    pub fn load(path: &Path) -> Result<Experiment, ExperimentError> {
        Self::load_with(path, &[])
    }

    /// [`load`](Self::load) with `extends` resolved and `overrides` (`section.key=value`, the
    /// value in TOML syntax, a bare word taken as a string) merged in before the configuration
    /// is checked, so they meet the same unknown-key and range checks as the file.
    pub fn load_with(path: &Path, overrides: &[String]) -> Result<Experiment, ExperimentError> {
        let text = read_config(path)?;
        let table = parse_table(&text, path)?;
        if !table.contains_key(EXTENDS_KEY) && overrides.is_empty() {
            // The plain path keeps TOML's line and column in every error.
            let mut exp = Self::from_toml(&text, path)?;
            exp.provenance.source_commit = source_commit();
            return Ok(exp);
        }
        let mut extends = Vec::new();
        let top_dir = path.parent().unwrap_or(Path::new(""));
        let mut table = resolve_extends(table, path, top_dir, &mut extends)?;
        for o in overrides {
            apply_override(&mut table, o, path)?;
        }
        let config: ExperimentConfig = table
            .try_into()
            .map_err(|source| parse_error(source, path))?;
        let mut exp = config.resolved_and_checked(path)?;
        exp.provenance = ConfigProvenance {
            extends,
            overrides: overrides.to_vec(),
            source_commit: source_commit(),
        };
        Ok(exp)
    }

    /// Parses and validates TOML text; `path` locates relative paths and names the file in errors.
    pub fn from_toml(text: &str, path: &Path) -> Result<Experiment, ExperimentError> {
        let config: ExperimentConfig =
            toml::from_str(text).map_err(|source| parse_error(source, path))?;
        config.resolved_and_checked(path)
    }

    /// Makes the relative paths absolute against `path`'s folder, then [`check`](Self::check)s.
    fn resolved_and_checked(mut self, path: &Path) -> Result<Experiment, ExperimentError> {
        let base = path.parent().unwrap_or(Path::new("."));
        self.robot.urdf = resolve(base, &self.robot.urdf);
        if let Some(real) = &mut self.real {
            real.recordings = resolve(base, &real.recordings);
        }
        self.check(path)
    }

    fn check(self, path: &Path) -> Result<Experiment, ExperimentError> {
        let bad = |key: &str, problem: String| ExperimentError::invalid(path, key, problem);
        if self.name.is_empty()
            || !self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return Err(bad(
                "name",
                format!(
                    "`{}`: expected a non-empty name of letters, digits, `_` and `-`",
                    self.name
                ),
            ));
        }
        if !self.robot.urdf.exists() {
            return Err(bad(
                "robot.urdf",
                format!("{} does not exist", self.robot.urdf.display()),
            ));
        }
        let spec = ChainSpec {
            actuated: self.robot.actuated.clone(),
            end_effector: self.robot.end_effector.clone(),
        };
        let robot = RobotModel::from_urdf_file(&self.robot.urdf, &spec).map_err(|source| {
            ExperimentError::RobotSection {
                path: path.to_path_buf(),
                source: Box::new(source),
            }
        })?;
        let n = robot.dof();
        if self.robot.diagnosed == 0 || self.robot.diagnosed > n {
            return Err(bad(
                "robot.diagnosed",
                format!(
                    "{}: expected 1..={n} (the number of actuated joints)",
                    self.robot.diagnosed
                ),
            ));
        }
        self.twin.check().map_err(|e| match e {
            TwinError::Config { key, problem } => bad(&format!("twin.{key}"), problem),
            other => bad("twin", other.to_string()),
        })?;
        let conditions = parse_labels(&self.dataset.labels, self.robot.diagnosed)
            .map_err(|p| bad("dataset.labels", p))?;
        if !conditions.contains(&Condition::Healthy) {
            return Err(bad(
                "dataset.labels",
                "must include `healthy`: the surrogate and the thresholds are learned from it"
                    .into(),
            ));
        }
        if !(4..=100_000).contains(&self.dataset.per_label) {
            return Err(bad(
                "dataset.per_label",
                format!("{}: expected 4..=100000", self.dataset.per_label),
            ));
        }
        let s = &self.dataset.split;
        for (key, v) in [
            ("dataset.split.train", s.train),
            ("dataset.split.calibration", s.calibration),
            ("dataset.split.test", s.test),
        ] {
            if !(v.is_finite() && v > 0.0 && v < 1.0) {
                return Err(bad(key, format!("{v}: expected a fraction in (0, 1)")));
            }
        }
        let total = s.train + s.calibration + s.test;
        if (total - 1.0).abs() > 1e-9 {
            return Err(bad(
                "dataset.split",
                format!("the fractions sum to {total}; expected 1"),
            ));
        }
        if let Some(real) = &self.real {
            if !real.recordings.is_dir() {
                return Err(bad(
                    "real.recordings",
                    format!("{} is not a directory", real.recordings.display()),
                ));
            }
            if let Some(labels) = &real.labels {
                parse_labels(labels, self.robot.diagnosed).map_err(|p| bad("real.labels", p))?;
            }
            if real.glitches.is_empty() {
                return Err(bad(
                    "real.glitches",
                    "empty; expected at least one of \"drop\", \"group\"".into(),
                ));
            }
            real.layout
                .check()
                .map_err(|e| section(path, "real.layout", e))?;
        }
        self.surrogate
            .check()
            .map_err(|e| section(path, "surrogate", e))?;
        self.classifier
            .model
            .check()
            .map_err(|e| section(path, "classifier.model", e))?;
        if self.classifier.enabled && self.classifier.seeds.is_empty() {
            return Err(bad(
                "classifier.seeds",
                "empty; expected at least one seed".into(),
            ));
        }
        let dims = twinfault_filter::ModelDims {
            state: 3 + self.robot.diagnosed,
            input: self.robot.diagnosed,
            measurement: 3,
        };
        self.bank
            .filter
            .check(dims)
            .map_err(|e| section(path, "bank.filter", e))?;
        self.bank
            .calibration
            .check()
            .map_err(|e| section(path, "bank.calibration", e))?;
        for (key, v, lo, hi) in [
            ("bank.q_scale", self.bank.q_scale, 1e-6, 1e6),
            ("bank.r_scale", self.bank.r_scale, 1e-6, 1e6),
            (
                "bank.measurement_noise_floor",
                self.bank.measurement_noise_floor,
                0.0,
                0.1,
            ),
        ] {
            if !(v.is_finite() && v >= lo && v <= hi) {
                return Err(bad(key, format!("{v}: expected {lo}..={hi}")));
            }
        }
        if self.bank.selection_folds < 2 {
            return Err(bad(
                "bank.selection_folds",
                format!("{}: expected at least 2 folds", self.bank.selection_folds),
            ));
        }
        let onset = self.bank.known_onset_s;
        if !(onset.is_finite() && onset >= 0.0) {
            return Err(bad(
                "bank.known_onset_s",
                format!("{onset}: expected a time ≥ 0 s"),
            ));
        }
        // A declared grid: not empty, every value as expected.
        fn grid<T: std::fmt::Debug>(
            (path, key): (&Path, &str),
            values: &[T],
            ok: impl Fn(&T) -> bool,
            expected: &str,
        ) -> Result<(), ExperimentError> {
            if values.is_empty() || !values.iter().all(ok) {
                let problem = format!("{values:?}: expected {expected}");
                return Err(ExperimentError::invalid(path, key, problem));
            }
            Ok(())
        }
        let positive = |v: &f64| v.is_finite() && *v > 0.0;
        let b = &self.bank;
        grid(
            (path, "bank.llr_clip_grid"),
            &b.llr_clip_grid,
            positive,
            "positive, finite clips",
        )?;
        grid(
            (path, "bank.change_point_drift_grid"),
            &b.change_point_drift_grid,
            |v| (0.0..1.0).contains(v),
            "fractions of the clip in [0, 1)",
        )?;
        grid(
            (path, "bank.change_point_onset_grid"),
            &b.change_point_onset_grid,
            |o| o.uses_onset_observers(),
            "\"likelihood_change_point\" and/or \"per_observer_change_point\"",
        )?;
        grid(
            (path, "bank.trim_grid"),
            &b.trim_grid,
            |v| (0.0..=0.9).contains(v),
            "fractions in [0, 0.9]",
        )?;
        grid(
            (path, "bank.margin_clip_grid"),
            &b.margin_clip_grid,
            positive,
            "positive clips",
        )?;
        for (key, values) in [
            ("bank.q_scale_grid", &b.q_scale_grid),
            ("bank.q_xyz_scale_grid", &b.q_xyz_scale_grid),
            ("physics_bank.q_scale_grid", &self.physics_bank.q_scale_grid),
        ] {
            grid((path, key), values, positive, "positive factors")?;
        }
        if self.physics_bank.enabled && self.physics_bank.max_calibration == 0 {
            return Err(bad(
                "physics_bank.max_calibration",
                "0: expected at least 1 healthy run".into(),
            ));
        }
        if let Some(sweep) = &self.sweep {
            if sweep.xyz_std.is_empty() && !sweep.varies_seeds() {
                return Err(bad(
                    "sweep",
                    "no values; expected xyz_std (m), surrogate_seed or classifier_seed".into(),
                ));
            }
            for &v in &sweep.xyz_std {
                if !(v.is_finite() && (0.0..=0.1).contains(&v)) {
                    return Err(bad("sweep.xyz_std", format!("{v}: expected 0..=0.1 m")));
                }
            }
            if !sweep.classifier_seed.is_empty() && !self.classifier.enabled {
                return Err(bad(
                    "sweep.classifier_seed",
                    "the classifier is disabled (classifier.enabled = false)".into(),
                ));
            }
            let repeated = |values: &[String]| {
                values
                    .iter()
                    .enumerate()
                    .find(|(i, v)| values[..*i].contains(v))
                    .map(|(_, v)| v.clone())
            };
            for (key, values) in [
                (
                    "sweep.xyz_std",
                    sweep
                        .xyz_std
                        .iter()
                        .map(|v| format!("{:.2} mm (to the 0.01 mm of its point's name)", v * 1e3))
                        .collect::<Vec<_>>(),
                ),
                (
                    "sweep.surrogate_seed",
                    sweep.surrogate_seed.iter().map(|v| v.to_string()).collect(),
                ),
                (
                    "sweep.classifier_seed",
                    sweep
                        .classifier_seed
                        .iter()
                        .map(|v| v.to_string())
                        .collect(),
                ),
            ] {
                if let Some(v) = repeated(&values) {
                    return Err(bad(
                        key,
                        format!("{v} is listed twice; expected distinct values"),
                    ));
                }
            }
        }
        Ok(Experiment {
            config: self,
            path: path.to_path_buf(),
            robot,
            conditions,
            provenance: ConfigProvenance::default(),
        })
    }
}

fn section(
    path: &Path,
    section: &'static str,
    source: impl std::error::Error + Send + Sync + 'static,
) -> ExperimentError {
    ExperimentError::Section {
        path: path.to_path_buf(),
        section,
        source: Box::new(source),
    }
}

/// For serde's "unknown field `x`, expected one of `a`, `b`" (or "expected `a` or `b`"), the
/// allowed key closest to `x` by edit distance, when it is close enough to be a misspelling
/// (at most a third of the key's length, and at least 1 edit, apart).
pub fn did_you_mean(message: &str) -> Option<String> {
    let rest = message.strip_prefix("unknown field `")?;
    let (unknown, rest) = rest.split_once('`')?;
    let allowed: Vec<&str> = rest
        .split('`')
        .skip(1)
        .step_by(2)
        .filter(|k| !k.is_empty())
        .collect();
    let (best, distance) = allowed
        .iter()
        .map(|k| (*k, edit_distance(unknown, k)))
        .min_by_key(|&(_, d)| d)?;
    let limit = (unknown.chars().count() / 3).max(1);
    (distance <= limit).then(|| best.to_string())
}

/// Levenshtein distance over characters.
fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut diagonal = row[0];
        row[0] = i + 1;
        for (j, &cb) in b.iter().enumerate() {
            let above = row[j + 1];
            row[j + 1] = (above + 1)
                .min(row[j] + 1)
                .min(diagonal + usize::from(ca != cb));
            diagonal = above;
        }
    }
    row[b.len()]
}

/// A TOML error of `path`, with the did-you-mean hint for a misspelt key.
fn parse_error(source: toml::de::Error, path: &Path) -> ExperimentError {
    ExperimentError::Parse {
        path: path.to_path_buf(),
        hint: did_you_mean(source.message())
            .map_or(String::new(), |k| format!(" (did you mean `{k}`?)")),
        source: Box::new(source),
    }
}

fn read_config(path: &Path) -> Result<String, ExperimentError> {
    std::fs::read_to_string(path)
        .map_err(|e| ExperimentError::io(path, "cannot read the experiment configuration", e))
}

fn parse_table(text: &str, path: &Path) -> Result<toml::Table, ExperimentError> {
    text.parse::<toml::Table>()
        .map_err(|source| parse_error(source, path))
}

/// The paths inside a configuration, relative to its own file.
const PATH_KEYS: [(&str, &str); 2] = [("robot", "urdf"), ("real", "recordings")];

/// `table` with the chain of files it extends merged under it (the nearer file wins, tables
/// merge key by key); `chain` receives the files in order. Relative paths stay relative to the
/// file that wrote them: an extended file's are rewritten for `top_dir`, the folder of the file
/// loaded, against which every relative path is resolved afterwards (unchanged when both files
/// share a folder, so an experiment and the one it extends share their cached stages).
fn resolve_extends(
    mut table: toml::Table,
    path: &Path,
    top_dir: &Path,
    chain: &mut Vec<PathBuf>,
) -> Result<toml::Table, ExperimentError> {
    let base_dir = path.parent().unwrap_or(Path::new(""));
    if base_dir != top_dir {
        absolutize_paths(&mut table, base_dir);
    }
    let Some(parent) = table.remove(EXTENDS_KEY) else {
        return Ok(table);
    };
    let Some(parent) = parent.as_str() else {
        return Err(ExperimentError::invalid(
            path,
            EXTENDS_KEY,
            format!("{parent}: expected the path of another configuration, as a string"),
        ));
    };
    let parent = resolve(base_dir, Path::new(parent));
    if parent == path || chain.contains(&parent) {
        return Err(ExperimentError::invalid(
            path,
            EXTENDS_KEY,
            format!("{}: extends itself (a cycle)", parent.display()),
        ));
    }
    if !parent.is_file() {
        return Err(ExperimentError::invalid(
            path,
            EXTENDS_KEY,
            format!("{}: no such configuration file", parent.display()),
        ));
    }
    chain.push(parent.clone());
    let text = read_config(&parent)?;
    let base = resolve_extends(parse_table(&text, &parent)?, &parent, top_dir, chain)?;
    Ok(merge(base, table))
}

/// The relative paths of `table` made absolute against `dir` (the folder of its file).
fn absolutize_paths(table: &mut toml::Table, dir: &Path) {
    for (section, key) in PATH_KEYS {
        if let Some(toml::Value::Table(t)) = table.get_mut(section)
            && let Some(toml::Value::String(p)) = t.get_mut(key)
        {
            let joined = resolve(dir, Path::new(p.as_str()));
            *p = std::path::absolute(&joined)
                .unwrap_or(joined)
                .to_string_lossy()
                .into_owned();
        }
    }
}

/// `over` laid on `base`: tables merge key by key, anything else replaces.
fn merge(mut base: toml::Table, over: toml::Table) -> toml::Table {
    for (k, v) in over {
        match (base.remove(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => {
                base.insert(k, toml::Value::Table(merge(b, o)));
            }
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
    base
}

/// Sets `section.key=value` in `table`; the value is parsed as TOML, a bare word is a string.
fn apply_override(table: &mut toml::Table, o: &str, path: &Path) -> Result<(), ExperimentError> {
    let bad = |problem: String| ExperimentError::invalid(path, format!("--set {o}"), problem);
    let Some((key, value)) = o.split_once('=') else {
        return Err(bad("expected KEY=VALUE, e.g. bank.q_scale=2.0".into()));
    };
    let parts: Vec<&str> = key.trim().split('.').map(str::trim).collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(bad(format!(
            "`{key}`: expected a dotted key such as bank.q_scale"
        )));
    }
    let value = value.trim();
    let value = match format!("v = {value}").parse::<toml::Table>() {
        Ok(mut t) => t.remove("v").unwrap_or(toml::Value::String(value.into())),
        Err(_) => toml::Value::String(value.into()),
    };
    let Some((last, sections)) = parts.split_last() else {
        return Err(bad("expected a key".into()));
    };
    let mut at = table;
    for (i, part) in sections.iter().enumerate() {
        let entry = at
            .entry((*part).to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        match entry {
            toml::Value::Table(t) => at = t,
            other => {
                return Err(bad(format!(
                    "`{}` is a {}, not a section",
                    parts[..=i].join("."),
                    other.type_str()
                )));
            }
        }
    }
    at.insert((*last).to_string(), value);
    Ok(())
}

/// `git rev-parse HEAD` of the source tree this binary was built from, when it is a git
/// checkout and git is installed.
fn source_commit() -> Option<String> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .current_dir(dir)
        .output()
        .ok()?;
    let commit = String::from_utf8(out.stdout).ok()?.trim().to_string();
    (out.status.success() && commit.len() == 40).then_some(commit)
}

fn resolve(base: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        base.join(p)
    }
}

/// Parses label names (`healthy`, `motor_K_stuck`, `motor_K_steady_state_error`) for `diagnosed`
/// motors; returns what is wrong otherwise.
pub fn parse_labels(names: &[String], diagnosed: usize) -> Result<Vec<Condition>, String> {
    if names.is_empty() {
        return Err("empty; expected label names such as \"healthy\", \"motor_1_stuck\"".into());
    }
    let mut out: Vec<Condition> = Vec::with_capacity(names.len());
    for name in names {
        let c = Condition::from_name(name)
            .filter(|c| c.motor().is_none_or(|m| usize::from(m) <= diagnosed))
            .ok_or_else(|| {
                format!(
                    "`{name}`: expected `healthy`, `motor_K_stuck` or `motor_K_steady_state_error` with K in 1..={diagnosed}"
                )
            })?;
        if out.contains(&c) {
            return Err(format!("`{name}` is listed twice"));
        }
        out.push(c);
    }
    Ok(out)
}

impl Experiment {
    /// Number of diagnosed motors.
    pub fn diagnosed(&self) -> usize {
        self.config.robot.diagnosed
    }

    /// The configuration as TOML (for `config.resolved.toml`).
    pub fn resolved_toml(&self) -> String {
        let mut head = String::new();
        let p = &self.provenance;
        for e in &p.extends {
            head.push_str(&format!("# extends: {}\n", e.display()));
        }
        for o in &p.overrides {
            head.push_str(&format!("# --set {o}\n"));
        }
        if let Some(c) = &p.source_commit {
            head.push_str(&format!("# source commit: {c}\n"));
        }
        head + &toml::to_string_pretty(&self.config)
            .unwrap_or_else(|e| format!("# cannot serialize: {e}\n"))
    }
}

#[cfg(test)]
mod hint_tests {
    use super::did_you_mean;

    #[test]
    fn closest_allowed_key_of_serde_messages() {
        let many = "unknown field `trim_gird`, expected one of `filter`, `trim_grid`, `q_scale`";
        assert_eq!(did_you_mean(many).as_deref(), Some("trim_grid"));
        let two = "unknown field `fold_x`, expected `selection_folds` or `folds_x`";
        assert_eq!(did_you_mean(two).as_deref(), Some("folds_x"));
        assert_eq!(did_you_mean("unknown field `zzz`, expected `abc`"), None);
        assert_eq!(did_you_mean("invalid type: string, expected f64"), None);
    }
}
