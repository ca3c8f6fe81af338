//! In-memory trajectories, their labels and the dataset manifest.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// The condition a trajectory was recorded or simulated under.
///
/// Motors are numbered from 1 in the order of the diagnosed joints. With `n` diagnosed motors the
/// label ids are: 0 healthy, `1..=n` motor k stuck, `n+1..=2n` motor k steady-state error (the
/// ArmPi FPV's 0..8 of the published data).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Condition {
    /// Every motor follows its command.
    Healthy,
    /// Motor `motor` (1-based) stops responding from the onset on.
    Stuck {
        /// 1-based motor number.
        motor: u8,
    },
    /// Motor `motor` (1-based) tracks its command plus a piecewise-constant offset.
    SteadyStateError {
        /// 1-based motor number.
        motor: u8,
    },
}

impl Condition {
    /// The label id for `n_motors` diagnosed motors.
    pub fn id(&self, n_motors: usize) -> u8 {
        match *self {
            Condition::Healthy => 0,
            Condition::Stuck { motor } => motor,
            Condition::SteadyStateError { motor } => motor + n_motors as u8,
        }
    }

    /// The condition of label `id`, if it exists for `n_motors` motors.
    pub fn from_id(id: u8, n_motors: usize) -> Option<Self> {
        let n = n_motors as u8;
        match id {
            0 => Some(Condition::Healthy),
            k if k <= n => Some(Condition::Stuck { motor: k }),
            k if k <= 2 * n => Some(Condition::SteadyStateError { motor: k - n }),
            _ => None,
        }
    }

    /// The faulty motor (1-based), if any.
    pub fn motor(&self) -> Option<u8> {
        match *self {
            Condition::Healthy => None,
            Condition::Stuck { motor } | Condition::SteadyStateError { motor } => Some(motor),
        }
    }

    /// A stable machine-readable name: `healthy`, `motor_2_stuck`, `motor_4_steady_state_error`.
    pub fn name(&self) -> String {
        match *self {
            Condition::Healthy => "healthy".to_string(),
            Condition::Stuck { motor } => format!("motor_{motor}_stuck"),
            Condition::SteadyStateError { motor } => format!("motor_{motor}_steady_state_error"),
        }
    }

    /// Parses [`Condition::name`].
    pub fn from_name(name: &str) -> Option<Self> {
        if name == "healthy" {
            return Some(Condition::Healthy);
        }
        let rest = name.strip_prefix("motor_")?;
        let (motor, kind) = rest.split_once('_')?;
        let motor: u8 = motor.parse().ok().filter(|&m| m >= 1)?;
        match kind {
            "stuck" => Some(Condition::Stuck { motor }),
            "steady_state_error" => Some(Condition::SteadyStateError { motor }),
            _ => None,
        }
    }
}

/// All label names by id for `n_motors` diagnosed motors (`2 n + 1` labels).
pub fn label_names(n_motors: usize) -> BTreeMap<u8, String> {
    (0..=(2 * n_motors) as u8)
        .filter_map(|id| Condition::from_id(id, n_motors).map(|c| (id, c.name())))
        .collect()
}

/// One trajectory: per-step time, commands, reported joint positions and end-effector position.
///
/// Per-step arrays are row-major: `cmd[step * n_joints + j]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// Trajectory id, unique in its dataset.
    pub id: u32,
    /// Label id (see [`Condition`]).
    pub label: u8,
    /// Faulty motor (1-based), if any.
    pub fault_motor: Option<u8>,
    /// Fault onset (s), if any.
    pub fault_onset_s: Option<f64>,
    /// The seed this trajectory was simulated with (0 for recordings).
    pub seed: u64,
    /// Number of actuated joints (columns of `cmd` and `pos`).
    pub n_joints: usize,
    /// Time of each step (s).
    pub t: Vec<f64>,
    /// Command per step and joint (rad).
    pub cmd: Vec<f64>,
    /// Reported joint position per step and joint (rad).
    pub pos: Vec<f64>,
    /// End-effector position per step (m).
    pub xyz: Vec<[f64; 3]>,
}

impl Trajectory {
    /// Number of time steps.
    pub fn steps(&self) -> usize {
        self.t.len()
    }

    /// The commands of step `k`.
    pub fn cmd_at(&self, k: usize) -> &[f64] {
        &self.cmd[k * self.n_joints..(k + 1) * self.n_joints]
    }

    /// The reported joint positions of step `k`.
    pub fn pos_at(&self, k: usize) -> &[f64] {
        &self.pos[k * self.n_joints..(k + 1) * self.n_joints]
    }

    /// Column `j` of the commands.
    pub fn cmd_column(&self, j: usize) -> Vec<f64> {
        (0..self.steps())
            .map(|k| self.cmd[k * self.n_joints + j])
            .collect()
    }

    /// Column `j` of the reported positions.
    pub fn pos_column(&self, j: usize) -> Vec<f64> {
        (0..self.steps())
            .map(|k| self.pos[k * self.n_joints + j])
            .collect()
    }

    /// The steps where a movement starts: the commands of the first `joints` joints differ from
    /// the previous step's after a step at rest (the rule of the bank's
    /// `augmented.offset_restart = "movement"`; step 0 counts as at rest).
    pub fn movement_starts(&self, joints: usize) -> Vec<usize> {
        let joints = joints.min(self.n_joints);
        let moving = |k: usize| self.cmd_at(k)[..joints] != self.cmd_at(k - 1)[..joints];
        (1..self.steps())
            .filter(|&k| moving(k) && (k == 1 || !moving(k - 1)))
            .collect()
    }

    /// The first non-finite reading, as "non-finite value NaN in `x` at step 12 (t = 0.12 s)",
    /// scanning time, then each step's commands, positions and end-effector position.
    fn first_non_finite(&self) -> Option<String> {
        let nj = self.n_joints;
        let say = |column: String, k: usize, v: f64| {
            let t = self.t.get(k).copied().unwrap_or(f64::NAN);
            format!("non-finite value {v} in `{column}` at step {k} (t = {t} s)")
        };
        if let Some(k) = self.t.iter().position(|v| !v.is_finite()) {
            return Some(say("t".into(), k, self.t[k]));
        }
        for k in 0..self.steps() {
            for j in 0..nj {
                let (c, p) = (self.cmd[k * nj + j], self.pos[k * nj + j]);
                if !c.is_finite() {
                    return Some(say(format!("cmd_{}", j + 1), k, c));
                }
                if !p.is_finite() {
                    return Some(say(format!("pos_{}", j + 1), k, p));
                }
            }
            for (axis, &v) in ["x", "y", "z"].iter().zip(&self.xyz[k]) {
                if !v.is_finite() {
                    return Some(say((*axis).into(), k, v));
                }
            }
        }
        None
    }

    /// Checks that the arrays have consistent lengths and finite values; returns what is wrong
    /// (for a non-finite value: its column, step and time).
    pub fn check(&self) -> Result<(), String> {
        let n = self.steps();
        if n == 0 {
            return Err("no time steps".into());
        }
        if self.n_joints == 0 {
            return Err("no joints".into());
        }
        if self.cmd.len() != n * self.n_joints || self.pos.len() != n * self.n_joints {
            return Err(format!(
                "{n} steps but {} command and {} position values for {} joints",
                self.cmd.len(),
                self.pos.len(),
                self.n_joints
            ));
        }
        if self.xyz.len() != n {
            return Err(format!("{n} steps but {} positions", self.xyz.len()));
        }
        if let Some(problem) = self.first_non_finite() {
            return Err(problem);
        }
        if self.t.windows(2).any(|w| w[1] <= w[0]) {
            return Err("time is not strictly increasing".into());
        }
        Ok(())
    }
}

/// Where a dataset came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    /// Generated by the digital failure twin.
    Twin,
    /// Imported from real-robot recordings.
    Real,
}

impl std::fmt::Display for Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Source::Twin => "digital twin (simulated)",
            Source::Real => "real robot (recordings)",
        })
    }
}

/// The robot a dataset belongs to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotInfo {
    /// The URDF's robot name.
    pub name: String,
    /// SHA-256 of the URDF file.
    pub urdf_sha256: String,
    /// Actuated joint names, in column order (`cmd_1` is the first).
    pub joints: Vec<String>,
    /// How many of the first actuated joints are diagnosed (motors `1..=diagnosed`).
    pub diagnosed: usize,
    /// The end-effector link.
    pub end_effector: String,
}

/// Current schema version of the on-disk format.
pub const SCHEMA_VERSION: u32 = 1;

/// `manifest.json` of a dataset directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// On-disk format version ([`SCHEMA_VERSION`]).
    pub schema_version: u32,
    /// `twin` or `real`.
    pub source: Source,
    /// The robot.
    pub robot: RobotInfo,
    /// Master seed (twin datasets).
    pub seed: Option<u64>,
    /// Time step (s).
    pub dt: f64,
    /// Steps per trajectory.
    pub steps: usize,
    /// Label names by id (every label of the scheme, generated or not).
    pub labels: BTreeMap<u8, String>,
    /// Number of trajectories per label name.
    pub counts: BTreeMap<String, usize>,
    /// Total number of trajectories.
    pub trajectories: usize,
    /// Whether the stuck faults were applied to the recorded positions after the fact
    /// (`true` for the research group's real data and for the twin's `post_hoc` option) rather than
    /// physically in the robot or simulation.
    pub faults_post_hoc: bool,
    /// The resolved configuration that produced the dataset.
    pub config: serde_json::Value,
    /// Free-form provenance (source files, protocol options, ...).
    #[serde(default)]
    pub provenance: serde_json::Value,
    /// The twinfault version that wrote it.
    pub version: String,
}

/// A manifest with its trajectories.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    /// The manifest.
    pub manifest: Manifest,
    /// The trajectories, in id order.
    pub trajectories: Vec<Trajectory>,
}

impl Dataset {
    /// Builds the manifest's `counts` and `trajectories` fields from the trajectories.
    pub fn refresh_counts(&mut self) {
        let mut counts = BTreeMap::new();
        for tr in &self.trajectories {
            let name = self
                .manifest
                .labels
                .get(&tr.label)
                .cloned()
                .unwrap_or_else(|| format!("label_{}", tr.label));
            *counts.entry(name).or_insert(0) += 1;
        }
        self.manifest.counts = counts;
        self.manifest.trajectories = self.trajectories.len();
    }

    /// The name of label `id`.
    pub fn label_name(&self, id: u8) -> String {
        self.manifest
            .labels
            .get(&id)
            .cloned()
            .unwrap_or_else(|| format!("label_{id}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn label_ids_and_names_round_trip() {
        let names = label_names(4);
        assert_eq!(names.len(), 9);
        assert_eq!(names[&0], "healthy");
        assert_eq!(names[&3], "motor_3_stuck");
        assert_eq!(names[&8], "motor_4_steady_state_error");
        for (id, name) in &names {
            let c = Condition::from_name(name).unwrap();
            assert_eq!(c.id(4), *id);
            assert_eq!(Condition::from_id(*id, 4), Some(c));
        }
        assert_eq!(Condition::from_id(9, 4), None);
        assert_eq!(Condition::from_name("motor_0_stuck"), None);
    }

    /// Two joints, 12 steps: a ramp of joint 0 at steps 1-3, rest, a ramp of both at 7-8 (one
    /// movement, however many joints move), rest; joint 1 alone moving at step 11 is a start for
    /// both joints but not for joint 0 alone.
    #[test]
    fn movements_start_after_rest() {
        let c0 = [0.0, 0.1, 0.2, 0.3, 0.3, 0.3, 0.3, 0.4, 0.5, 0.5, 0.5, 0.5];
        let c1 = [
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -0.1, -0.2, -0.2, -0.2, -0.3,
        ];
        let tr = Trajectory {
            id: 0,
            label: 0,
            fault_motor: None,
            fault_onset_s: None,
            seed: 0,
            n_joints: 2,
            t: (0..12).map(|k| k as f64 * 0.01).collect(),
            cmd: c0.iter().zip(&c1).flat_map(|(a, b)| [*a, *b]).collect(),
            pos: vec![0.0; 24],
            xyz: vec![[0.0; 3]; 12],
        };
        assert_eq!(tr.movement_starts(2), [1, 7, 11]);
        assert_eq!(tr.movement_starts(1), [1, 7]);
    }
}
