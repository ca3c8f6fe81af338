//! Experiment configuration: one TOML file per experiment under `experiments/`.
//!
//! Parsing rejects unknown keys; [`ExperimentConfig::load`] then validates every value and
//! resolves paths relative to the TOML file, so that everything past loading can trust its inputs.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use twinfault_data::{Condition, GlitchPolicy, RecordingLayout};
use twinfault_filter::{BankConfig, CalibrationConfig};
use twinfault_learn::{ClassifierConfig, SurrogateConfig};
pub use twinfault_results::ConfigProvenance;
use twinfault_robot::RobotModel;
use twinfault_twin::TwinConfig;

mod check;
mod hint;
mod load;

pub use hint::did_you_mean;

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
    /// Whether the training trajectories also carry the twin's logging artifacts and missed
    /// movements (`twin.commands.delay_probability`, `twin.commands.missed_movement_probability`,
    /// `twin.noise.logging_pause_probability`); by default they are simulated without, so that the
    /// surrogate learns how the servos follow their commands, not the logger or the movements a
    /// servo ignores (default: `false`).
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
    /// Test on one fold of the runs only, for cross-fitting what is identified from the other
    /// folds (e.g. `twinfault fit-servo`, which fits on every run not tested on) (default: none,
    /// every run of the tested labels).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fold: Option<Fold>,
}

/// One fold of the real runs, stratified by label: of every label's runs in recording order,
/// those at positions `index`, `index + of`, `index + 2·of`, … (0-based).
///
/// In TOML: `fold = { index = 0, of = 2 }`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fold {
    /// Which fold, `0 ≤ index < of`.
    pub index: usize,
    /// How many folds, ≥ 2.
    pub of: usize,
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
    /// Where the augmented bank's stuck observers start estimating the angle their motor is
    /// stuck at: none, from the first step (from the joint's start estimate); or a change-point
    /// source of `twinfault_filter::OnsetSource` (`"likelihood_change_point"`,
    /// `"per_observer_change_point"`, `"stuck_angle_match"`): then each is the nominal observer
    /// until that onset, dated by onset observers of the first kind (which also feed its
    /// detector), and estimates the angle from there on, starting at that joint's estimate: a
    /// motor that sticks mid-movement moved before (default: none).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub augmented_onset: Option<twinfault_filter::OnsetSource>,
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
    /// and the decision protocol (detect-then-isolate, the lowest priced score, or the lowest
    /// score over all observers) on the twin calibration split, by cross-validation (see `crate::selection`)
    /// (default: `true`).
    pub select_on_twin: bool,
    /// Candidate factors on the estimated `Q` of the joint states for `select_on_twin`
    /// (default: `[0.1, 1.0, 10.0]`).
    pub q_scale_grid: Vec<f64>,
    /// Candidate factors on the estimated `Q` of the end-effector states (default:
    /// `[0.01, 0.1, 1.0]`).
    pub q_xyz_scale_grid: Vec<f64>,
    /// The paper's bank's own candidate factors on the joint states' `Q`, in place of
    /// `q_scale_grid` (its known-onset variant runs the row it keeps); the augmented bank, and
    /// with it the likelihood-ratio clip the paper's bank's onset observers share, keeps
    /// `q_scale_grid` (default: `q_scale_grid`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub paper_q_scale_grid: Option<Vec<f64>>,
    /// The paper's bank's own candidate factors on the end-effector states' `Q`, in place of
    /// `q_xyz_scale_grid` (default: `q_xyz_scale_grid`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub paper_q_xyz_scale_grid: Option<Vec<f64>>,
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
    /// Successive halving of the selection: the share of each label's calibration runs every
    /// grid point runs on first (and each further round adds, see `halving_rounds`), in
    /// `(0, 1]`; points hopeless there (see `halving_drop_se`) run no further, and the
    /// selection table marks them `dropped` with the scores (and `n`) of the round that dropped
    /// them. `1` runs every point on every run (default: `1.0`).
    pub halving_share: f64,
    /// Rounds of successive halving before the last: round `r` (from 1) runs the points still
    /// in on the first `r · halving_share` of each label's runs and drops those hopeless there,
    /// the last runs the others on every run; `halving_rounds · halving_share` must stay below
    /// 1 (default: `1`, a single round).
    #[serde(skip_serializing_if = "is_one")]
    pub halving_rounds: usize,
    /// How far behind a grid point must be after a round of halving to be dropped: at
    /// every margin clip, its best candidate's criterion more than this many standard errors
    /// (of the run-by-run difference) below the best candidate's; a difference that is the same
    /// on every run counts as beyond any number, so keep the first round to tens of runs or
    /// more (default: `3.0`).
    pub halving_drop_se: f64,
    /// Candidate drifts of the paper's bank's onset change point, as fractions of the
    /// likelihood-ratio clip in `[0, 1)` (see `twinfault_filter::ResidualDetector::change_point`)
    /// (default: `[0.0]`).
    pub change_point_drift_grid: Vec<f64>,
    /// Candidate onsets of the paper's bank: `"likelihood_change_point"` (one onset, from the
    /// onset observer with the largest evidence), `"per_observer_change_point"` (each stuck
    /// observer from its own motor's) and/or `"stuck_angle_match"` (each from the command its
    /// own motor's onset observer's stuck angle matches) (default: `["likelihood_change_point"]`).
    pub change_point_onset_grid: Vec<twinfault_filter::OnsetSource>,
    /// The onset the known-onset variant of the paper's bank holds healthy runs from, which have
    /// no fault onset (faulty runs use their own); the research group's protocol freezes the
    /// stuck motor at 0.50 s (default: `0.5`).
    pub known_onset_s: f64,
    /// The movement gate of the surrogate banks' offset observers (see
    /// `twinfault_filter::OffsetGate`): the largest weight of one movement's log Bayes factor
    /// "an offset of the twin's fault magnitude" (`twin.faults.offset_units`) against "no
    /// offset"; an offset observer whose clipped movement evidence does not sum to more than 0
    /// cannot be the diagnosis. Needs `filter.augmented.offset_restart = "movement"`; `0` turns
    /// the gate off (default: `0.0`).
    pub offset_gate_clip: f64,
    /// Whether the gate's null hypothesis has a healthy end error: per offset observer, the
    /// variance of the offset its movements show on the healthy runs of the twin calibration
    /// split (a fit robust to outlying movements, per grid point of the selection), so that a healthy arm's
    /// end errors, its own joint's and what the other joints' do to the end effector, are not
    /// taken for a fault. Needs `offset_gate_clip > 0` (default: `false`).
    pub offset_gate_healthy_spread: bool,
    /// The variant that reads the joint positions too (issue 16 allows it as its own method,
    /// never in place of the paper's observation): the surrogate banks measure the diagnosed
    /// motors' joint readings beside the end-effector position, each with this standard
    /// deviation (degrees) in `R` (default: none, the end-effector position only, as the
    /// paper). Needs `estimate_noise` and no physics bank. The observers' residual norm (their
    /// score) then sums metres and radians.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub joint_reading_noise_deg: Option<f64>,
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
            augmented_onset: None,
            llr_clip_grid: vec![0.1],
            estimate_noise: true,
            q_scale: 1.0,
            r_scale: 1.0,
            measurement_noise_floor: 0.0005,
            hold_from_estimate: true,
            select_on_twin: true,
            q_scale_grid: vec![0.1, 1.0, 10.0],
            q_xyz_scale_grid: vec![0.01, 0.1, 1.0],
            paper_q_scale_grid: None,
            paper_q_xyz_scale_grid: None,
            trim_grid: vec![0.0],
            selection_folds: 5,
            margin_clip_grid: vec![MARGIN_CLIP],
            halving_share: 1.0,
            halving_rounds: 1,
            halving_drop_se: 3.0,
            change_point_drift_grid: vec![0.0],
            change_point_onset_grid: vec![twinfault_filter::OnsetSource::LikelihoodChangePoint],
            known_onset_s: 0.5,
            offset_gate_clip: 0.0,
            offset_gate_healthy_spread: false,
            joint_reading_noise_deg: None,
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

/// Whether a count is its default of 1 (left out of the resolved configuration, so that a
/// configuration without it keeps its stage keys).
fn is_one(n: &usize) -> bool {
    *n == 1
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

/// The default clip of the selection's log margins (a factor of `e` counts as certain; see
/// `crate::selection`).
pub const MARGIN_CLIP: f64 = 1.0;

/// The key of a configuration that names the file it extends (relative to itself).
pub const EXTENDS_KEY: &str = "extends";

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
