//! Configuration of the digital failure twin: servos, commands, faults, noise, randomization.
//!
//! Every struct deserializes from TOML with unknown keys rejected, has documented defaults, and a
//! `check()` that returns [`TwinError::Config`] naming the key and the allowed range.

use serde::{Deserialize, Serialize};

use crate::error::TwinError;

fn check_range(key: &str, value: f64, lo: f64, hi: f64, what: &str) -> Result<(), TwinError> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(())
    } else {
        Err(TwinError::Config {
            key: key.to_string(),
            problem: format!("{value} is outside the allowed range [{lo}, {hi}] ({what})"),
        })
    }
}

fn check_pair(key: &str, pair: [f64; 2], lo: f64, hi: f64, what: &str) -> Result<(), TwinError> {
    check_range(key, pair[0], lo, hi, what)?;
    check_range(key, pair[1], lo, hi, what)?;
    if pair[0] > pair[1] {
        return Err(TwinError::Config {
            key: key.to_string(),
            problem: format!(
                "[{}, {}]: the lower bound exceeds the upper",
                pair[0], pair[1]
            ),
        });
    }
    Ok(())
}

/// One position servo: a PD torque law with a torque limit and a rate-limited set-point, like
/// the internal loop of a small bus servo.
///
/// Defaults are those of a small 17 kg·cm-class bus servo (e.g. Hiwonder LX-15D: stall torque
/// ≈ 1.5 N·m, no-load speed ≈ 0.16 s/60° ≈ 6.5 rad/s). With the ArmPi's link inertias
/// (1e-4 – 3e-3 kg·m² about the joint axes) the gains give a closed-loop time constant of a few
/// hundredths of a second, so a step settles in about 0.1–0.3 s, as a hobby servo does.
/// These are datasheet-level figures, not fitted to any recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServoConfig {
    /// Proportional gain (N·m/rad) (default: `20.0`).
    pub stiffness: f64,
    /// Derivative gain on the joint velocity (N·m·s/rad) (default: `0.4`).
    pub damping: f64,
    /// Torque limit (N·m) (default: `1.5`).
    pub max_torque: f64,
    /// Set-point speed limit (rad/s): the set-point follows the command at most this fast
    /// (default: `6.5`).
    pub max_speed: f64,
    /// Viscous joint friction (rapier's per-DOF damping, 1/s) (default: `0.1`, rapier's own
    /// default, which is what every twin ran with while this setting did not reach the joints).
    pub joint_damping: f64,
    /// Transport delay (s): a command reaches the servo this long after it was sent (bus, servo
    /// firmware), rounded to whole samples (default: `0.0`).
    pub delay_s: f64,
    /// Deadband (degrees): once the set-point has come to rest, as soon as the joint is within
    /// this angle of it the servo takes the joint's angle as its target and holds it there
    /// (stiffly, against gravity), until the set-point moves farther than this from the held
    /// angle — so a move ends short of its target, as the ArmPi's bus servos do. The latch is
    /// decided on the joint angle at the start of the step, so a transition of the twin jumps
    /// where the angle crosses the band: finite-difference Jacobians (the physics bank) see that
    /// jump at the end of a move (default: `0.0`, no deadband).
    pub deadband_deg: f64,
}

impl Default for ServoConfig {
    fn default() -> Self {
        Self {
            stiffness: 20.0,
            damping: 0.4,
            max_torque: 1.5,
            max_speed: 6.5,
            joint_damping: 0.1,
            delay_s: 0.0,
            deadband_deg: 0.0,
        }
    }
}

impl ServoConfig {
    /// The largest transport delay a servo may have (s), here and in `randomization.delay_s`.
    pub const MAX_DELAY_S: f64 = 1.0;
    /// The largest deadband a servo may have (degrees), here and in
    /// `randomization.deadband_deg`.
    pub const MAX_DEADBAND_DEG: f64 = 20.0;

    /// Validates the values.
    pub fn check(&self, prefix: &str) -> Result<(), TwinError> {
        check_range(
            &format!("{prefix}.stiffness"),
            self.stiffness,
            1e-6,
            1e6,
            "N·m/rad",
        )?;
        check_range(
            &format!("{prefix}.damping"),
            self.damping,
            0.0,
            1e4,
            "N·m·s/rad",
        )?;
        check_range(
            &format!("{prefix}.max_torque"),
            self.max_torque,
            1e-6,
            1e4,
            "N·m",
        )?;
        check_range(
            &format!("{prefix}.max_speed"),
            self.max_speed,
            1e-3,
            1e3,
            "rad/s",
        )?;
        check_range(
            &format!("{prefix}.joint_damping"),
            self.joint_damping,
            0.0,
            1e3,
            "1/s",
        )?;
        check_range(
            &format!("{prefix}.delay_s"),
            self.delay_s,
            0.0,
            Self::MAX_DELAY_S,
            "s",
        )?;
        check_range(
            &format!("{prefix}.deadband_deg"),
            self.deadband_deg,
            0.0,
            Self::MAX_DEADBAND_DEG,
            "degrees",
        )
    }
}

/// The research group's command generator: `movements` random movements of equal length, each a
/// linear ramp over a random fraction of the movement to a uniform random target, then a plateau.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CommandConfig {
    /// Number of movements per trajectory (default: `5`).
    pub movements: usize,
    /// Samples per movement (default: `200`, i.e. 2 s at dt = 0.01 s).
    pub samples_per_movement: usize,
    /// Possible ramp durations as fractions of the movement, one drawn per motor and movement
    /// (default: `[0.3, 0.4, 0.5]`).
    pub ramp_fractions: Vec<f64>,
    /// Half-width of the uniform target range per diagnosed motor (degrees, around 0); the last
    /// entry applies to any further motor (default: `[80.0, 50.0, 50.0, 50.0]`).
    pub target_range_deg: Vec<f64>,
    /// Largest command change per sample (degrees); targets are clipped so the ramp respects it
    /// (default: `2.72`).
    pub max_step_deg: f64,
    /// Commands of the actuated joints that are not diagnosed (held constant, rad)
    /// (default: `0.0`).
    pub undiagnosed_command: f64,
    /// Start each trajectory from a random pose in the target ranges instead of 0, as real runs
    /// start wherever the previous run ended (default: `false`, the group's generator).
    pub random_start: bool,
    /// Probability that a movement (all but the last) reaches the servos late while the log
    /// shows it on time: the command-logging artifact of the ArmPi recordings, where a movement
    /// now and then starts 1–2 s after its logged time (default: `0.0`, the group's generator).
    pub delay_probability: f64,
    /// Range of such a delay (s), drawn uniformly (default: `[1.0, 2.0]`).
    pub delay_range_s: [f64; 2],
    /// Per diagnosed motor (entry `j` for motor `j + 1`), the probability that its servo ignores
    /// a movement: it keeps its previous target for the whole movement while the other motors
    /// carry it out, and follows the next movement's commands from where it stands. Seen on the
    /// ArmPi recordings, mostly in the base servo (`twinfault fit-servo` measures it). Motors
    /// without an entry never miss one (default: empty, the group's generator).
    pub missed_movement_probability: Vec<f64>,
}

impl Default for CommandConfig {
    fn default() -> Self {
        Self {
            movements: 5,
            samples_per_movement: 200,
            ramp_fractions: vec![0.3, 0.4, 0.5],
            target_range_deg: vec![80.0, 50.0, 50.0, 50.0],
            max_step_deg: 2.72,
            undiagnosed_command: 0.0,
            random_start: false,
            delay_probability: 0.0,
            delay_range_s: [1.0, 2.0],
            missed_movement_probability: Vec::new(),
        }
    }
}

impl CommandConfig {
    /// Validates the values.
    pub fn check(&self) -> Result<(), TwinError> {
        check_range(
            "commands.movements",
            self.movements as f64,
            1.0,
            1e4,
            "count",
        )?;
        check_range(
            "commands.samples_per_movement",
            self.samples_per_movement as f64,
            2.0,
            1e6,
            "samples",
        )?;
        if self.ramp_fractions.is_empty() {
            return Err(TwinError::Config {
                key: "commands.ramp_fractions".into(),
                problem: "empty; expected at least one fraction in (0, 1]".into(),
            });
        }
        for &f in &self.ramp_fractions {
            check_range(
                "commands.ramp_fractions",
                f,
                1e-3,
                1.0,
                "fraction of a movement",
            )?;
        }
        if self.target_range_deg.is_empty() {
            return Err(TwinError::Config {
                key: "commands.target_range_deg".into(),
                problem: "empty; expected one half-width per motor (degrees)".into(),
            });
        }
        for &r in &self.target_range_deg {
            check_range("commands.target_range_deg", r, 0.0, 180.0, "degrees")?;
        }
        check_range(
            "commands.max_step_deg",
            self.max_step_deg,
            1e-6,
            180.0,
            "degrees per sample",
        )?;
        check_range(
            "commands.delay_probability",
            self.delay_probability,
            0.0,
            1.0,
            "probability per movement",
        )?;
        check_pair("commands.delay_range_s", self.delay_range_s, 0.0, 60.0, "s")?;
        for (j, &p) in self.missed_movement_probability.iter().enumerate() {
            check_range(
                &format!("commands.missed_movement_probability[{j}]"),
                p,
                0.0,
                1.0,
                "probability per movement and motor",
            )?;
        }
        check_range(
            "commands.undiagnosed_command",
            self.undiagnosed_command,
            -std::f64::consts::PI,
            std::f64::consts::PI,
            "rad",
        )
    }

    /// Steps per trajectory.
    pub fn steps(&self) -> usize {
        self.movements * self.samples_per_movement
    }
}

/// When a fault starts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, untagged)]
pub enum Onset {
    /// At this sample index.
    Fixed(usize),
    /// At a sample drawn uniformly from `[lo, hi]`.
    Range([usize; 2]),
}

/// How a stuck motor is produced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum StuckMechanism {
    /// The joint is locked in the simulation from the onset on (its limits collapse to the angle
    /// it has at the onset), so the rest of the arm feels the lock.
    #[default]
    Physical,
    /// The research group's protocol: simulate healthy, then freeze the recorded position of the
    /// motor from the onset on (the end-effector follows by forward kinematics).
    PostHoc,
}

/// Fault injection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FaultConfig {
    /// Onset sample of stuck faults: an index or an inclusive `[lo, hi]` range (default: `50`).
    pub stuck_onset: Onset,
    /// How the stuck fault is produced (default: `"physical"`).
    pub stuck_mechanism: StuckMechanism,
    /// Range of the steady-state-error offset magnitude in servo units (default: `[10.0, 50.0]`).
    pub offset_units: [f64; 2],
    /// Samples between two offset redraws (default: `200`).
    pub offset_block: usize,
}

impl Default for FaultConfig {
    fn default() -> Self {
        Self {
            stuck_onset: Onset::Fixed(50),
            stuck_mechanism: StuckMechanism::Physical,
            offset_units: [10.0, 50.0],
            offset_block: 200,
        }
    }
}

impl FaultConfig {
    /// Validates against a trajectory length.
    pub fn check(&self, steps: usize) -> Result<(), TwinError> {
        let (lo, hi) = match self.stuck_onset {
            Onset::Fixed(s) => (s, s),
            Onset::Range([lo, hi]) => (lo, hi),
        };
        if lo > hi || hi >= steps {
            return Err(TwinError::Config {
                key: "faults.stuck_onset".into(),
                problem: format!(
                    "{lo}..={hi}: expected sample indices with lo <= hi < {steps} (the trajectory length)"
                ),
            });
        }
        check_pair(
            "faults.offset_units",
            self.offset_units,
            0.0,
            1000.0,
            "servo units",
        )?;
        check_range(
            "faults.offset_block",
            self.offset_block as f64,
            1.0,
            steps as f64,
            "samples",
        )
    }
}

/// Sensor model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseConfig {
    /// Standard deviation of white Gaussian noise added to x, y and z (m) (default: `0.0005`).
    pub xyz_std: f64,
    /// Whether `pos` is quantized to whole servo units, as the servos report it (default: `true`).
    pub quantize: bool,
    /// Period of the position readings (s); 0 reads every sample. The ArmPi's logger reads the
    /// servos at about 10 Hz (0.1 s), and its recordings are interpolated onto the 0.01 s grid
    /// (default: `0.0`).
    pub position_sample_period_s: f64,
    /// Probability that the logger pauses once in a trajectory (no readings; the interpolation
    /// bridges the pause with a straight line) (default: `0.0`).
    pub logging_pause_probability: f64,
    /// Length range of such a pause (s) (default: `[2.2, 2.8]`).
    pub logging_pause_s: [f64; 2],
}

impl Default for NoiseConfig {
    fn default() -> Self {
        Self {
            xyz_std: 0.0005,
            quantize: true,
            position_sample_period_s: 0.0,
            logging_pause_probability: 0.0,
            logging_pause_s: [2.2, 2.8],
        }
    }
}

impl NoiseConfig {
    /// Validates the values.
    pub fn check(&self) -> Result<(), TwinError> {
        check_range("noise.xyz_std", self.xyz_std, 0.0, 0.1, "m")?;
        check_range(
            "noise.position_sample_period_s",
            self.position_sample_period_s,
            0.0,
            10.0,
            "s",
        )?;
        check_range(
            "noise.logging_pause_probability",
            self.logging_pause_probability,
            0.0,
            1.0,
            "probability per trajectory",
        )?;
        check_pair(
            "noise.logging_pause_s",
            self.logging_pause_s,
            0.0,
            60.0,
            "s",
        )
    }
}

/// Per-trajectory randomization of the physics (domain randomization).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RandomizationConfig {
    /// Factor range on each servo's stiffness and damping, drawn per joint (default: `[0.8, 1.2]`).
    pub servo_gain: [f64; 2],
    /// Factor range on each servo's torque limit, drawn per joint (default: `[0.9, 1.1]`).
    pub max_torque: [f64; 2],
    /// Factor range on each body's mass and inertia, drawn per body (default: `[0.9, 1.1]`).
    pub mass: [f64; 2],
    /// Range of each servo's deadband (degrees), drawn per joint in place of `servo.deadband_deg`
    /// (default: none, every servo has `servo.deadband_deg`). Drawn from a stream of its own, so
    /// setting it changes nothing else of a trajectory.
    pub deadband_deg: Option<[f64; 2]>,
    /// Range of each servo's transport delay (s), drawn per joint in place of `servo.delay_s`
    /// (default: none). Drawn from the same stream as `deadband_deg`.
    pub delay_s: Option<[f64; 2]>,
}

impl Default for RandomizationConfig {
    fn default() -> Self {
        Self {
            servo_gain: [0.8, 1.2],
            max_torque: [0.9, 1.1],
            mass: [0.9, 1.1],
            deadband_deg: None,
            delay_s: None,
        }
    }
}

impl RandomizationConfig {
    /// Validates the values.
    pub fn check(&self) -> Result<(), TwinError> {
        check_pair(
            "randomization.servo_gain",
            self.servo_gain,
            0.01,
            100.0,
            "factor",
        )?;
        check_pair(
            "randomization.max_torque",
            self.max_torque,
            0.01,
            100.0,
            "factor",
        )?;
        check_pair("randomization.mass", self.mass, 0.01, 100.0, "factor")?;
        if let Some(range) = self.deadband_deg {
            let hi = ServoConfig::MAX_DEADBAND_DEG;
            check_pair("randomization.deadband_deg", range, 0.0, hi, "degrees")?;
        }
        if let Some(range) = self.delay_s {
            let hi = ServoConfig::MAX_DELAY_S;
            check_pair("randomization.delay_s", range, 0.0, hi, "s")?;
        }
        Ok(())
    }
}

/// Everything the twin needs besides the robot model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TwinConfig {
    /// Time step of the recorded samples (s) (default: `0.01`).
    pub dt: f64,
    /// rapier solver iterations per sample; rapier runs each as a sub-step of `dt / n`, so this
    /// sets the integration accuracy and the cost (default: `2`).
    pub solver_iterations: usize,
    /// Seconds of holding the initial command before the trajectory starts, so the arm has settled
    /// under gravity (default: `0.5`).
    pub settle_s: f64,
    /// Gravity along -z (m/s²) (default: `9.81`).
    pub gravity: f64,
    /// Servo parameters shared by all actuated joints (default: see [`ServoConfig`]).
    pub servo: ServoConfig,
    /// Command generator (default: see [`CommandConfig`]).
    pub commands: CommandConfig,
    /// Fault injection (default: see [`FaultConfig`]).
    pub faults: FaultConfig,
    /// Sensor noise (default: see [`NoiseConfig`]).
    pub noise: NoiseConfig,
    /// Domain randomization (default: see [`RandomizationConfig`]).
    pub randomization: RandomizationConfig,
}

impl Default for TwinConfig {
    fn default() -> Self {
        Self {
            dt: 0.01,
            solver_iterations: 2,
            settle_s: 0.5,
            gravity: 9.81,
            servo: ServoConfig::default(),
            commands: CommandConfig::default(),
            faults: FaultConfig::default(),
            noise: NoiseConfig::default(),
            randomization: RandomizationConfig::default(),
        }
    }
}

impl TwinConfig {
    /// Validates every value.
    pub fn check(&self) -> Result<(), TwinError> {
        check_range("dt", self.dt, 1e-5, 1.0, "s")?;
        check_range(
            "solver_iterations",
            self.solver_iterations as f64,
            1.0,
            64.0,
            "count",
        )?;
        check_range("settle_s", self.settle_s, 0.0, 60.0, "s")?;
        check_range("gravity", self.gravity, 0.0, 100.0, "m/s²")?;
        self.servo.check("servo")?;
        self.commands.check()?;
        self.faults.check(self.commands.steps())?;
        self.noise.check()?;
        self.randomization.check()
    }
}
