//! Import of the real ArmPi FPV recordings (the research group's logger CSV files) into a
//! [`Dataset`], following the group's own protocol so that results are comparable with theirs.
//!
//! See [`import_armpi`] for the protocol.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use serde::{Deserialize, Serialize};
use serde_json::json;
use sha2::{Digest, Sha256};
use twinfault_robot::{RobotModel, ServoEncoding};

use crate::error::DataError;
use crate::trajectory::{
    Condition, Dataset, Manifest, RobotInfo, SCHEMA_VERSION, Source, Trajectory, label_names,
};

/// Where things are in a recording session's CSV files, and the protocol's constants.
///
/// The defaults describe the ArmPi FPV session of 2024-10-03 shipped in
/// `robots/armpi_fpv/recordings/`. Every field can be set from JSON or TOML; missing fields take
/// their default, unknown fields are rejected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecordingLayout {
    /// Pattern of the label folder names; `{}` stands for the label id (default: `"label_{}"`).
    pub label_dir_pattern: String,
    /// The command file in each label folder: one target per motor and row, in servo units
    /// (default: `"trajectory_monitoring_cmd.csv"`).
    pub command_file: String,
    /// The duration file: same rows and timestamps as the command file, one move duration per
    /// motor (default: `"trajectory_monitoring_cmd_duration.csv"`).
    pub duration_file: String,
    /// The measured positions, in servo units (default: `"trajectory_monitoring_position.csv"`).
    pub position_file: String,
    /// Name of the unix-time column (s) of all three files (default: `"timestamp"`).
    pub timestamp_column: String,
    /// Pattern of the motor column names; `{}` stands for the CSV motor index
    /// (default: `"motor_{}"`).
    pub motor_column_pattern: String,
    /// CSV motor index of each actuated joint of the robot, in the robot's joint order: entry
    /// `j - 1` is the column of the paper's motor `j` (default: `[6, 5, 4, 3, 2]`, i.e. motor `j`
    /// is `motor_(7 - j)`; `motor_1` is the gripper and is not read).
    pub motor_columns: Vec<u32>,
    /// How many of the first motors are diagnosed; labels are `0` healthy, `1..=n` motor k stuck,
    /// `n+1..=2n` motor k steady-state error (default: `4`).
    pub diagnosed_motors: usize,
    /// Command rows per run (default: `7`).
    pub rows_per_run: usize,
    /// The rows of a run (0-based within the run, increasing) that are its movements; the others
    /// (home command, repeated last target) are not used (default: `[1, 2, 3, 4, 5]`).
    pub movement_rows: Vec<usize>,
    /// Seconds per unit of the duration file (default: `0.001`).
    pub duration_unit_s: f64,
    /// Length of one run's trajectory (s) (default: `10.0`).
    pub run_length_s: f64,
    /// Grid time step (s); `run_length_s / dt_s` must be a whole number of steps
    /// (default: `0.01`). [`GlitchPolicy::Group`] keeps the number of steps but spreads them over
    /// the whole run, step `run_length_s / (steps - 1)` (see there).
    pub dt_s: f64,
    /// Grid step (0-based) from which a stuck label's motor is frozen at its value there
    /// (default: `50`, i.e. t = 0.50 s). [`GlitchPolicy::Group`] reads it as the group's MATLAB
    /// 1-based index and freezes from 0-based step `freeze_step - 1` (see there).
    pub freeze_step: usize,
    /// Servo units to radians, and the valid reading range (default: the Hiwonder bus servo,
    /// `rad = (120 - 0.24 u)°`, valid 0..1000).
    pub servo: ServoEncoding,
}

impl Default for RecordingLayout {
    fn default() -> Self {
        Self {
            label_dir_pattern: "label_{}".into(),
            command_file: "trajectory_monitoring_cmd.csv".into(),
            duration_file: "trajectory_monitoring_cmd_duration.csv".into(),
            position_file: "trajectory_monitoring_position.csv".into(),
            timestamp_column: "timestamp".into(),
            motor_column_pattern: "motor_{}".into(),
            motor_columns: vec![6, 5, 4, 3, 2],
            diagnosed_motors: 4,
            rows_per_run: 7,
            movement_rows: vec![1, 2, 3, 4, 5],
            duration_unit_s: 0.001,
            run_length_s: 10.0,
            dt_s: 0.01,
            freeze_step: 50,
            servo: ServoEncoding::HIWONDER_BUS,
        }
    }
}

impl RecordingLayout {
    /// Checks that the layout is usable; every later step trusts it.
    pub fn check(&self) -> Result<(), DataError> {
        let bad = |field: &'static str, problem: String| Err(DataError::Layout { field, problem });
        for (field, pattern) in [
            ("label_dir_pattern", &self.label_dir_pattern),
            ("motor_column_pattern", &self.motor_column_pattern),
        ] {
            if pattern.matches("{}").count() != 1 {
                return bad(
                    field,
                    format!("`{pattern}` must contain `{{}}` exactly once"),
                );
            }
        }
        for (field, name) in [
            ("command_file", &self.command_file),
            ("duration_file", &self.duration_file),
            ("position_file", &self.position_file),
            ("timestamp_column", &self.timestamp_column),
        ] {
            if name.trim().is_empty() {
                return bad(field, "must not be empty".into());
            }
        }
        if self.motor_columns.is_empty() {
            return bad("motor_columns", "no motor columns".into());
        }
        let names = self.motor_column_names();
        for (j, name) in names.iter().enumerate() {
            if names[..j].contains(name) || *name == self.timestamp_column {
                return bad("motor_columns", format!("column `{name}` is used twice"));
            }
        }
        if self.diagnosed_motors == 0 || self.diagnosed_motors > self.motor_columns.len() {
            return bad(
                "diagnosed_motors",
                format!(
                    "{} diagnosed motors, but the layout has {} motors",
                    self.diagnosed_motors,
                    self.motor_columns.len()
                ),
            );
        }
        if 2 * self.diagnosed_motors > u8::MAX as usize {
            return bad(
                "diagnosed_motors",
                "too many labels for a u8 label id".into(),
            );
        }
        if self.rows_per_run == 0 {
            return bad("rows_per_run", "must be at least 1".into());
        }
        if self.movement_rows.is_empty() {
            return bad("movement_rows", "a run needs at least one movement".into());
        }
        if self.movement_rows.windows(2).any(|w| w[1] <= w[0]) {
            return bad("movement_rows", "rows must be strictly increasing".into());
        }
        if let Some(&last) = self.movement_rows.last()
            && last >= self.rows_per_run
        {
            return bad(
                "movement_rows",
                format!(
                    "row {last} is outside a run of {} rows (rows are 0-based)",
                    self.rows_per_run
                ),
            );
        }
        for (field, v) in [
            ("duration_unit_s", self.duration_unit_s),
            ("run_length_s", self.run_length_s),
            ("dt_s", self.dt_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(field, format!("{v} is not a positive number"));
            }
        }
        let ratio = self.run_length_s / self.dt_s;
        if (ratio - ratio.round()).abs() > 1e-6 * ratio.max(1.0) || ratio.round() < 1.0 {
            return bad(
                "dt_s",
                format!(
                    "run_length_s / dt_s = {ratio} is not a whole number of steps (at least 1)"
                ),
            );
        }
        if self.freeze_step >= self.steps() {
            return bad(
                "freeze_step",
                format!(
                    "step {} is past the {} steps of a run",
                    self.freeze_step,
                    self.steps()
                ),
            );
        }
        let s = &self.servo;
        let servo_ok = [s.center, s.degrees_per_unit, s.sign, s.min, s.max]
            .iter()
            .all(|v| v.is_finite())
            && s.min < s.max
            && s.degrees_per_unit > 0.0
            && s.sign.abs() == 1.0;
        if !servo_ok {
            return bad(
                "servo",
                format!(
                    "{s:?} is not a valid encoding (need min < max, degrees_per_unit > 0, sign ±1)"
                ),
            );
        }
        Ok(())
    }

    /// Steps per trajectory: `run_length_s / dt_s`, rounded.
    pub fn steps(&self) -> usize {
        (self.run_length_s / self.dt_s).round() as usize
    }

    /// The CSV column name of each motor, in the robot's joint order.
    pub fn motor_column_names(&self) -> Vec<String> {
        self.motor_columns
            .iter()
            .map(|i| self.motor_column_pattern.replacen("{}", &i.to_string(), 1))
            .collect()
    }

    /// The label id of a folder name, if the name matches [`RecordingLayout::label_dir_pattern`].
    pub fn label_of_dir(&self, name: &str) -> Option<u8> {
        let (prefix, suffix) = self.label_dir_pattern.split_once("{}")?;
        let id = name.strip_prefix(prefix)?.strip_suffix(suffix)?;
        if id.is_empty() || !id.bytes().all(|b| b.is_ascii_digit()) {
            return None;
        }
        id.parse().ok()
    }
}

/// What to do with position readings outside the servo's valid range (glitches such as `-32441`),
/// and with that, whose sampling to follow.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GlitchPolicy {
    /// Discard invalid readings before interpolating: the position is interpolated between the
    /// valid neighbours. This is the physically sensible choice and the default.
    #[default]
    Drop,
    /// The research group's processing, exactly: interpolate through the invalid readings, then
    /// clamp to the valid range, so a joint jumps to ±120° for about 0.2 s around each glitch.
    /// Their published real-robot numbers were measured on such data; use this to compare like
    /// for like.
    ///
    /// Two more conventions of theirs come with it, both different from [`GlitchPolicy::Drop`]:
    ///
    /// - **The grid** is MATLAB's `linspace(start, start + run_length_s, steps)`: `steps` points
    ///   from the run's start to `run_length_s` after it *inclusive*, so the step is
    ///   `run_length_s / (steps - 1)` (10/999 s ≈ 0.01001 s by default, not 0.01 s; the last
    ///   point lies at 10.00 s, 10 ms later than [`GlitchPolicy::Drop`]'s). Commands and
    ///   positions are sampled on it, [`Trajectory::t`] holds these times and the manifest's `dt`
    ///   is this step.
    /// - **The freeze** of a stuck label: [`RecordingLayout::freeze_step`] is their 1-based
    ///   MATLAB index, so the motor is frozen from 0-based step `freeze_step - 1` (step 49, at
    ///   49 · 10/999 s ≈ 0.4905 s, by default) to the end, at the value there: the position
    ///   interpolated onto that grid (through glitches and clamped, as above), not a raw 10 Hz
    ///   sample. `fault_onset_s` is the time of that step.
    ///
    /// How this was found: their processed test files (`RobotPdMDataset_Testing`, ten of them
    /// under `crates/twinfault-data/tests/data/group_processed/`) match the 0.01 s grid with
    /// the freeze at step 50 only to medians of 0.04–0.05 mm on healthy runs and 0.17–4.6 mm on
    /// stuck runs. Fitting the stuck joint to their realized end-effector after the freeze gave
    /// frozen values at about 0.4905 s after the start in all eight stuck files (step 49 of the
    /// 0.01 s grid alone leaves 0.26 mm in `motor_2_stuck_run8`, where the motor moves at
    /// 530 units/s then), which is step 49 of the `linspace` grid. With both, every step of all
    /// ten files (realized and commanded end-effector, glitch spikes included) agrees to under
    /// 1e-6 mm, the rounding of their files; `tests/armpi_group_processed.rs` checks it.
    Group,
}

impl GlitchPolicy {
    /// `drop` or `group`.
    pub fn name(&self) -> &'static str {
        match self {
            GlitchPolicy::Drop => "drop",
            GlitchPolicy::Group => "group",
        }
    }
}

/// How a run is processed: the glitch policy, and with it the grid step and the step from which a
/// stuck motor is frozen.
#[derive(Debug, Clone, Copy)]
struct Sampling {
    glitches: GlitchPolicy,
    /// Time between grid points (s).
    step_s: f64,
    /// 0-based grid step from which a stuck motor holds its value there.
    freeze_step: usize,
}

impl Sampling {
    /// The sampling of `glitches` for a layout that passed [`RecordingLayout::check`].
    fn of(layout: &RecordingLayout, glitches: GlitchPolicy) -> Result<Self, DataError> {
        match glitches {
            GlitchPolicy::Drop => Ok(Self {
                glitches,
                step_s: layout.dt_s,
                freeze_step: layout.freeze_step,
            }),
            GlitchPolicy::Group => {
                let steps = layout.steps();
                if layout.freeze_step == 0 {
                    return Err(DataError::Layout {
                        field: "freeze_step",
                        problem: "the group policy reads it as a 1-based MATLAB index, so it \
                                  must be at least 1"
                            .into(),
                    });
                }
                let freeze_step = layout.freeze_step - 1;
                // MATLAB's linspace(0, run_length_s, steps); one point has no step.
                let step_s = if steps > 1 {
                    layout.run_length_s / (steps - 1) as f64
                } else {
                    layout.dt_s
                };
                Ok(Self {
                    glitches,
                    step_s,
                    freeze_step,
                })
            }
        }
    }
}

impl fmt::Display for GlitchPolicy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for GlitchPolicy {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "drop" => Ok(GlitchPolicy::Drop),
            "group" => Ok(GlitchPolicy::Group),
            other => Err(format!(
                "unknown glitch policy `{other}` (expected `drop` or `group`)"
            )),
        }
    }
}

/// Imports every label folder of a recording session `dir` as one trajectory per run.
///
/// `robot` gives the joint order, the end-effector and the forward kinematics; its actuated
/// joints must match [`RecordingLayout::motor_columns`] one to one. The result is sorted by
/// trajectory id and holds every label folder found (folders not matching
/// [`RecordingLayout::label_dir_pattern`] are ignored). Nothing is written; [`Dataset::write`]
/// does that atomically.
///
/// A recording directory holds one folder per label (`label_0` .. `label_8`), each with three CSV
/// files whose first column is a unix `timestamp`: the movement commands (targets in servo units),
/// their durations (ms) and the measured servo positions (about 10 Hz). [`RecordingLayout`]
/// describes where things are in those files. Every run becomes one trajectory on a fixed time
/// grid, by the research group's protocol:
///
/// 1. The time origin is the earliest timestamp of the folder's three files. A run starts at the
///    last position sample strictly before its first movement command and lasts
///    [`RecordingLayout::run_length_s`]; the grid is `start + k dt`, `k = 0 .. steps`
///    (the group's `linspace` grid under [`GlitchPolicy::Group`], `dt = run_length_s / (steps - 1)`).
/// 2. The command of each motor is the piecewise-linear curve through (send time, position
///    before the first command) and (send time + duration, target) for the first movement, then
///    (send time, previous target) and (send time + duration, new target) for each later one,
///    held before the first and after the last point. "Position before the first command" is the
///    measured position at the run's start sample, processed like every other position (so it
///    equals the position at step 0).
/// 3. The measured position of each motor is linearly interpolated onto the grid from the whole
///    position file (samples after the run's end shape its last steps); gaps at either end of the
///    file are filled with the nearest value. Readings outside the servo range (glitches such as
///    `-32441`) are handled by the [`GlitchPolicy`].
/// 4. Servo units become radians with the layout's [`ServoEncoding`]; CSV columns become motors
///    with [`RecordingLayout::motor_columns`].
/// 5. Stuck labels (`1..=n` for `n` diagnosed motors) were not physical in the group's data: the
///    stuck motor's position is frozen at its value at step [`RecordingLayout::freeze_step`] from
///    there to the end (step `freeze_step - 1`, their MATLAB index, under
///    [`GlitchPolicy::Group`]; the manifest says `faults_post_hoc: true`). Steady-state-error labels
///    (`n+1..=2n`) are as recorded; their fault is present from the start (onset 0 s).
/// 6. The end-effector position is the robot's forward kinematics of the (possibly frozen)
///    positions.
///
/// Trajectory ids are `label * 10 + run` (run 0-based, in command-file order) for up to ten runs
/// per label; with more runs the multiplier is the next power of ten (100, 1000, ...).
/// [`Trajectory::t`] is the time since the run's start (`k dt`, the manifest's `dt`); `seed` is 0.
///
/// ```no_run
/// use std::path::Path;
/// use twinfault_data::{GlitchPolicy, RecordingLayout, import_armpi};
/// use twinfault_robot::{ChainSpec, RobotModel};
///
/// let spec = ChainSpec {
///     actuated: (1..=5).map(|j| format!("joint{j}")).collect(),
///     end_effector: "gripper_base".into(),
/// };
/// let robot = RobotModel::from_urdf_file("robots/armpi_fpv/armpi_fpv.urdf", &spec)?;
/// let data = import_armpi(
///     Path::new("robots/armpi_fpv/recordings/2024-10-03"),
///     &robot,
///     &RecordingLayout::default(),
///     GlitchPolicy::Drop,
/// )?;
/// data.write(Path::new("data/armpi_real"))?;
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
///
/// # Errors
/// A bad layout ([`DataError::Layout`]), a missing or unreadable file ([`DataError::Io`]), a
/// label id outside the scheme or no label folder at all ([`DataError::Recording`]), and every
/// defect of a CSV file ([`DataError::Csv`], naming the file, the 1-based line with the header as
/// line 1, and the column): a header without an expected column, a non-numeric or non-finite
/// cell, timestamps not increasing, command and duration files that disagree, a run with too few
/// command rows, a movement target outside the servo range, a negative duration, a move that
/// has not ended when the next command is sent, a run with no position sample before its first
/// command, and a run with no valid position reading of some motor. [`GlitchPolicy::Group`] also
/// needs [`RecordingLayout::freeze_step`] ≥ 1 ([`DataError::Layout`]).
pub fn import_armpi(
    dir: &Path,
    robot: &RobotModel,
    layout: &RecordingLayout,
    glitches: GlitchPolicy,
) -> Result<Dataset, DataError> {
    layout.check()?;
    let sampling = Sampling::of(layout, glitches)?;
    if robot.dof() != layout.motor_columns.len() {
        return Err(DataError::Layout {
            field: "motor_columns",
            problem: format!(
                "{} motor columns, but robot `{}` has {} actuated joints ({})",
                layout.motor_columns.len(),
                robot.name,
                robot.dof(),
                robot.joint_names().join(", ")
            ),
        });
    }
    let n = layout.diagnosed_motors;
    let folders = label_folders(dir, layout)?;

    let mut recordings = Vec::with_capacity(folders.len());
    for (label, folder) in &folders {
        recordings.push((*label, folder, LabelRecording::read(folder, layout)?));
    }
    let max_runs = recordings.iter().map(|r| r.2.runs).max().unwrap_or(0);
    let mut id_stride: u32 = 10;
    while (id_stride as usize) < max_runs {
        id_stride = id_stride
            .checked_mul(10)
            .filter(|s| s.checked_mul(2 * n as u32 + 1).is_some())
            .ok_or_else(|| DataError::Recording {
                path: dir.to_path_buf(),
                problem: format!("{max_runs} runs in one label folder: too many for u32 ids"),
            })?;
    }

    let mut trajectories = Vec::new();
    let mut files = BTreeMap::new();
    let mut runs_json = Vec::new();
    let (mut first_unix, mut last_unix) = (f64::INFINITY, f64::NEG_INFINITY);
    for (label, folder, rec) in &recordings {
        let condition = Condition::from_id(*label, n).expect("label ids checked");
        let folder_name = file_name(folder);
        for table in [&rec.cmd, &rec.dur, &rec.pos] {
            files.insert(
                format!("{folder_name}/{}", file_name(&table.path)),
                json!({ "sha256": table.sha256, "rows": table.t.len() }),
            );
        }
        first_unix = first_unix.min(rec.origin);
        last_unix = last_unix.max(rec.pos.t[rec.pos.t.len() - 1]);
        for run in 0..rec.runs {
            let id = *label as u32 * id_stride + run as u32;
            let (tr, info) = rec.trajectory(run, id, condition, robot, layout, sampling)?;
            runs_json.push(json!({
                "id": id,
                "label_dir": folder_name,
                "run": run,
                "command_lines": info.command_lines,
                "start_sample_line": info.start_line,
                // As text: serde_json's default float parser may miss the last bit.
                "start_timestamp": info.start_unix_s.to_string(),
                "invalid_readings_in_window": info.invalid_in_window,
                // In ms-rounded seconds: short decimals survive serde_json's float parser.
                "longest_sample_gap": {
                    "after_s": round_ms(info.longest_gap.0),
                    "length_s": round_ms(info.longest_gap.1),
                },
            }));
            trajectories.push(tr);
        }
    }
    trajectories.sort_by_key(|t| t.id);
    let post_hoc = trajectories.iter().any(|t| {
        matches!(
            Condition::from_id(t.label, n),
            Some(Condition::Stuck { .. })
        )
    });

    let session = file_name(dir);
    const PROTOCOL: &str = concat!(
        "time origin: earliest timestamp of a label folder's three files; ",
        "run start: last position sample before its first movement command; ",
        "command: piecewise linear from the measured start position, each move linear over its duration; ",
        "positions: linear interpolation onto the grid, ends held; ",
        "x/y/z: forward kinematics of the positions",
    );
    let (protocol, freeze_text) = match glitches {
        GlitchPolicy::Drop => (
            PROTOCOL.to_string(),
            format!(
                "step {} (t = {:.2} s)",
                sampling.freeze_step,
                sampling.freeze_step as f64 * sampling.step_s
            ),
        ),
        GlitchPolicy::Group => (
            format!(
                "{PROTOCOL}; grid: the group's, {} points from the run's start to {} s after it \
                 inclusive (MATLAB linspace), step {} s",
                layout.steps(),
                layout.run_length_s,
                sampling.step_s
            ),
            format!(
                "step {} (the group's MATLAB index {}, t = {:.4} s)",
                sampling.freeze_step,
                layout.freeze_step,
                sampling.freeze_step as f64 * sampling.step_s
            ),
        ),
    };
    let provenance = json!({
        "importer": "twinfault_data::import_armpi",
        "source_dir": dir.display().to_string(),
        "session": session,
        "recorded_utc": {
            "first": utc_string(first_unix),
            "last": utc_string(last_unix),
        },
        "protocol": protocol,
        "glitches": match glitches {
            GlitchPolicy::Drop => "drop: readings outside the servo range discarded before interpolation",
            GlitchPolicy::Group => "group: interpolated through the invalid readings, then clamped to the servo range (the research group's processing)",
        },
        "faults": format!(
            "labels 1..={n} (stuck): post hoc, not physical: the motor's measured position is frozen \
             at its value at {freeze_text} to the end; labels {}..={} (steady-state error): \
             as recorded on the robot, fault present from t = 0",
            n + 1,
            2 * n
        ),
        "trajectory_id": format!("label * {id_stride} + run (run 0-based in command-file order)"),
        "files": files,
        "runs": runs_json,
    });

    let mut data = Dataset {
        manifest: Manifest {
            schema_version: SCHEMA_VERSION,
            source: Source::Real,
            robot: RobotInfo {
                name: robot.name.clone(),
                urdf_sha256: robot.urdf_sha256.clone(),
                joints: robot.joint_names().iter().map(|s| s.to_string()).collect(),
                diagnosed: n,
                end_effector: robot.end_effector_link.clone(),
            },
            seed: None,
            dt: sampling.step_s,
            steps: layout.steps(),
            labels: label_names(n),
            counts: BTreeMap::new(),
            trajectories: 0,
            faults_post_hoc: post_hoc,
            config: json!({ "layout": layout, "glitches": glitches }),
            provenance,
            version: env!("CARGO_PKG_VERSION").to_string(),
        },
        trajectories,
    };
    data.refresh_counts();
    Ok(data)
}

/// The label folders of `dir`, sorted by label id.
fn label_folders(dir: &Path, layout: &RecordingLayout) -> Result<Vec<(u8, PathBuf)>, DataError> {
    let entries =
        std::fs::read_dir(dir).map_err(|e| DataError::io(dir, "cannot read directory", e))?;
    let mut found: BTreeMap<u8, PathBuf> = BTreeMap::new();
    for entry in entries {
        let entry = entry.map_err(|e| DataError::io(dir, "cannot read directory", e))?;
        let path = entry.path();
        let Some(label) = layout.label_of_dir(&entry.file_name().to_string_lossy()) else {
            continue;
        };
        if !path.is_dir() {
            continue;
        }
        let n = layout.diagnosed_motors;
        if Condition::from_id(label, n).is_none() {
            return Err(DataError::Recording {
                path,
                problem: format!(
                    "label {label} is not in the scheme of {n} diagnosed motors (labels 0..={})",
                    2 * n
                ),
            });
        }
        if let Some(other) = found.insert(label, path.clone()) {
            return Err(DataError::Recording {
                path,
                problem: format!("label {label} also has folder {}", other.display()),
            });
        }
    }
    if found.is_empty() {
        return Err(DataError::Recording {
            path: dir.to_path_buf(),
            problem: format!(
                "no label folder (named like `{}`) in this directory",
                layout.label_dir_pattern
            ),
        });
    }
    Ok(found.into_iter().collect())
}

/// One CSV file: timestamps and the wanted value columns, with the line of every row.
#[derive(Debug)]
struct Table {
    path: PathBuf,
    sha256: String,
    /// Names of the value columns, in the order asked for.
    columns: Vec<String>,
    /// Unix time (s) per row.
    t: Vec<f64>,
    /// 1-based line per row (the header is line 1).
    lines: Vec<u64>,
    /// `values[c][row]`.
    values: Vec<Vec<f64>>,
}

impl Table {
    /// Reads `path`, keeping `time_column` and `columns` (found by name in the header).
    fn read(path: &Path, time_column: &str, columns: &[String]) -> Result<Self, DataError> {
        let bytes = std::fs::read(path).map_err(|e| DataError::io(path, "cannot read", e))?;
        let sha256 = Sha256::digest(&bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        let csv_error = |e: csv::Error| {
            let line = e.position().map_or(0, |p| p.line());
            let problem = format!("not readable as CSV: {e}");
            match e.into_kind() {
                csv::ErrorKind::Io(io) => DataError::io(path, "cannot read", io),
                _ => DataError::Csv {
                    path: path.to_path_buf(),
                    line,
                    column: "(any)".into(),
                    problem,
                },
            }
        };
        let mut reader = csv::ReaderBuilder::new()
            .flexible(true)
            .trim(csv::Trim::All)
            .from_reader(bytes.as_slice());
        let header: Vec<String> = reader
            .byte_headers()
            .map_err(csv_error)?
            .iter()
            .map(|h| String::from_utf8_lossy(h).into_owned())
            .collect();
        let wanted: Vec<&str> = std::iter::once(time_column)
            .chain(columns.iter().map(String::as_str))
            .collect();
        let mut index = Vec::with_capacity(wanted.len());
        for name in &wanted {
            match header.iter().position(|h| h == name) {
                Some(i) => index.push(i),
                None => {
                    return Err(DataError::Csv {
                        path: path.to_path_buf(),
                        line: 1,
                        column: name.to_string(),
                        problem: format!(
                            "the header has no such column (it has: {})",
                            header.join(", ")
                        ),
                    });
                }
            }
        }

        let mut t = Vec::new();
        let mut lines = Vec::new();
        let mut values = vec![Vec::new(); columns.len()];
        let mut record = csv::ByteRecord::new();
        while reader.read_byte_record(&mut record).map_err(csv_error)? {
            let line = record.position().map_or(0, |p| p.line());
            let mut row = vec![0.0; wanted.len()];
            for (k, (&i, name)) in index.iter().zip(&wanted).enumerate() {
                let cell_error = |problem: String| DataError::Csv {
                    path: path.to_path_buf(),
                    line,
                    column: name.to_string(),
                    problem,
                };
                let Some(cell) = record.get(i) else {
                    return Err(cell_error(format!(
                        "missing cell (the row has {} fields, the header {})",
                        record.len(),
                        header.len()
                    )));
                };
                let text = String::from_utf8_lossy(cell);
                row[k] = text
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| cell_error(format!("`{text}` is not a finite number")))?;
            }
            if let (Some(&prev), Some(&prev_line)) = (t.last(), lines.last())
                && row[0] <= prev
            {
                return Err(DataError::Csv {
                    path: path.to_path_buf(),
                    line,
                    column: time_column.to_string(),
                    problem: format!(
                        "timestamp {} is not after {} on line {prev_line}: timestamps must increase",
                        row[0], prev
                    ),
                });
            }
            t.push(row[0]);
            lines.push(line);
            for (c, v) in values.iter_mut().zip(&row[1..]) {
                c.push(*v);
            }
        }
        Ok(Self {
            path: path.to_path_buf(),
            sha256,
            columns: columns.to_vec(),
            t,
            lines,
            values,
        })
    }

    fn error(&self, row: usize, column: &str, problem: String) -> DataError {
        DataError::Csv {
            path: self.path.clone(),
            line: self.line(row),
            column: column.to_string(),
            problem,
        }
    }

    /// The line of `row`; one past the last line for `row == len`.
    fn line(&self, row: usize) -> u64 {
        match self.lines.get(row) {
            Some(&l) => l,
            None => self.lines.last().map_or(1, |l| l + 1),
        }
    }
}

/// The three files of one label folder, checked against each other.
#[derive(Debug)]
struct LabelRecording {
    cmd: Table,
    dur: Table,
    pos: Table,
    /// Earliest timestamp of the three files (unix s).
    origin: f64,
    /// Number of complete runs.
    runs: usize,
}

/// What the provenance records about one run.
struct RunInfo {
    command_lines: Vec<u64>,
    start_line: u64,
    start_unix_s: f64,
    invalid_in_window: usize,
    /// The longest interval between position samples in the window: (start after the run's
    /// start, length), both in s. The logger pauses for seconds in many runs; the positions there
    /// are a straight line between the samples around the pause.
    longest_gap: (f64, f64),
}

impl LabelRecording {
    fn read(folder: &Path, layout: &RecordingLayout) -> Result<Self, DataError> {
        let columns = layout.motor_column_names();
        let ts = layout.timestamp_column.as_str();
        let cmd = Table::read(&folder.join(&layout.command_file), ts, &columns)?;
        let dur = Table::read(&folder.join(&layout.duration_file), ts, &columns)?;
        let pos = Table::read(&folder.join(&layout.position_file), ts, &columns)?;

        let per_run = layout.rows_per_run;
        let runs = cmd.t.len() / per_run;
        let rest = cmd.t.len() % per_run;
        if cmd.t.is_empty() {
            return Err(cmd.error(0, ts, format!("no command rows; a run needs {per_run}")));
        }
        if rest != 0 {
            let first = runs * per_run;
            return Err(cmd.error(
                first,
                ts,
                format!(
                    "run {} starts here but has only {rest} of the {per_run} command rows a run needs \
                     (the file ends at line {})",
                    runs + 1,
                    cmd.line(cmd.t.len() - 1)
                ),
            ));
        }
        if dur.t.len() != cmd.t.len() {
            let row = dur.t.len().min(cmd.t.len());
            return Err(dur.error(
                row,
                ts,
                format!(
                    "{} rows, but the command file {} has {}; both must list the same commands",
                    dur.t.len(),
                    cmd.path.display(),
                    cmd.t.len()
                ),
            ));
        }
        for (row, (a, b)) in cmd.t.iter().zip(&dur.t).enumerate() {
            if (a - b).abs() > 1e-6 {
                return Err(dur.error(
                    row,
                    ts,
                    format!(
                        "timestamp {b} differs from {a} on line {} of the command file {}",
                        cmd.line(row),
                        cmd.path.display()
                    ),
                ));
            }
        }
        let servo = &layout.servo;
        for run in 0..runs {
            for &r in &layout.movement_rows {
                let row = run * per_run + r;
                for (c, name) in columns.iter().enumerate() {
                    let target = cmd.values[c][row];
                    if !servo.is_valid(target) {
                        return Err(cmd.error(
                            row,
                            name,
                            format!(
                                "movement target {target} is outside the servo range {}..{}",
                                servo.min, servo.max
                            ),
                        ));
                    }
                    let d = dur.values[c][row];
                    if d < 0.0 {
                        return Err(dur.error(row, name, format!("negative duration {d}")));
                    }
                }
            }
            for pair in layout.movement_rows.windows(2) {
                let (row, next) = (run * per_run + pair[0], run * per_run + pair[1]);
                let gap = cmd.t[next] - cmd.t[row];
                for (c, name) in columns.iter().enumerate() {
                    let d = dur.values[c][row] * layout.duration_unit_s;
                    if d > gap {
                        return Err(dur.error(
                            row,
                            name,
                            format!(
                                "the move lasts {d} s but the next movement command (line {}) \
                                 comes {gap:.6} s later; the protocol needs each move to end first",
                                cmd.line(next)
                            ),
                        ));
                    }
                }
            }
        }
        if pos.t.is_empty() {
            return Err(pos.error(0, ts, "no position rows".into()));
        }
        let origin = cmd.t[0].min(dur.t[0]).min(pos.t[0]);
        Ok(Self {
            cmd,
            dur,
            pos,
            origin,
            runs,
        })
    }

    /// Run `run` (0-based) as trajectory `id`.
    fn trajectory(
        &self,
        run: usize,
        id: u32,
        condition: Condition,
        robot: &RobotModel,
        layout: &RecordingLayout,
        sampling: Sampling,
    ) -> Result<(Trajectory, RunInfo), DataError> {
        let (cmd, dur, pos) = (&self.cmd, &self.dur, &self.pos);
        let servo = &layout.servo;
        let steps = layout.steps();
        let dt = sampling.step_s;
        let rows: Vec<usize> = layout
            .movement_rows
            .iter()
            .map(|r| run * layout.rows_per_run + r)
            .collect();

        // 1. The run starts at the last position sample before its first movement command.
        let first_send = cmd.t[rows[0]];
        let start = match pos.t.partition_point(|&t| t < first_send) {
            0 => {
                return Err(pos.error(
                    0,
                    &layout.timestamp_column,
                    format!(
                        "run {} has no position sample before its first movement command \
                         (line {} of {}, timestamp {first_send})",
                        run + 1,
                        cmd.line(rows[0]),
                        cmd.path.display()
                    ),
                ));
            }
            k => k - 1,
        };
        let rel = |unix: f64| unix - self.origin;
        let t0 = rel(pos.t[start]);
        let window_end = pos
            .t
            .partition_point(|&t| rel(t) <= t0 + layout.run_length_s);
        let grid: Vec<f64> = (0..steps).map(|k| t0 + k as f64 * dt).collect();
        let sample_t: Vec<f64> = pos.t.iter().map(|&t| rel(t)).collect();

        let n_joints = pos.columns.len();
        let mut cmd_units = vec![vec![0.0; steps]; n_joints];
        let mut pos_units = vec![vec![0.0; steps]; n_joints];
        let mut invalid_in_window = 0;
        for (c, name) in pos.columns.iter().enumerate() {
            let readings = &pos.values[c];
            let window = &readings[start..window_end];
            let invalid = window.iter().filter(|&&u| !servo.is_valid(u)).count();
            invalid_in_window += invalid;
            if invalid == window.len() {
                return Err(pos.error(
                    start,
                    name,
                    format!(
                        "run {} (lines {}..={}) has no valid reading of this motor: all {} lie \
                         outside the servo range {}..{}",
                        run + 1,
                        pos.line(start),
                        pos.line(window_end - 1),
                        window.len(),
                        servo.min,
                        servo.max
                    ),
                ));
            }
            // 3. Measured positions on the grid.
            match sampling.glitches {
                GlitchPolicy::Drop => {
                    let (xs, ys): (Vec<f64>, Vec<f64>) = sample_t
                        .iter()
                        .zip(readings)
                        .filter(|&(_, &u)| servo.is_valid(u))
                        .map(|(&t, &u)| (t, u))
                        .unzip();
                    for (p, &g) in pos_units[c].iter_mut().zip(&grid) {
                        *p = interpolate(&xs, &ys, g);
                    }
                }
                GlitchPolicy::Group => {
                    for (p, &g) in pos_units[c].iter_mut().zip(&grid) {
                        *p = interpolate(&sample_t, readings, g).clamp(servo.min, servo.max);
                    }
                }
            }
            // 2. The command: piecewise linear through the protocol's points.
            let mut knot_t = Vec::with_capacity(2 * rows.len());
            let mut knot_u = Vec::with_capacity(2 * rows.len());
            let mut previous = pos_units[c][0];
            for &row in &rows {
                let send = rel(cmd.t[row]);
                let target = cmd.values[c][row];
                knot_t.extend([send, send + dur.values[c][row] * layout.duration_unit_s]);
                knot_u.extend([previous, target]);
                previous = target;
            }
            for (u, &g) in cmd_units[c].iter_mut().zip(&grid) {
                *u = interpolate(&knot_t, &knot_u, g);
            }
        }

        // 4. Radians; 5. post-hoc stuck faults.
        let to_rad = |units: &Vec<Vec<f64>>| -> Vec<Vec<f64>> {
            units
                .iter()
                .map(|col| col.iter().map(|&u| servo.to_rad(u)).collect())
                .collect()
        };
        let cmd_rad = to_rad(&cmd_units);
        let mut pos_rad = to_rad(&pos_units);
        let (fault_motor, fault_onset_s) = match condition {
            Condition::Healthy => (None, None),
            Condition::Stuck { motor } => {
                let col = &mut pos_rad[motor as usize - 1];
                let frozen = col[sampling.freeze_step];
                col[sampling.freeze_step..].fill(frozen);
                (Some(motor), Some(sampling.freeze_step as f64 * dt))
            }
            Condition::SteadyStateError { motor } => (Some(motor), Some(0.0)),
        };

        // 6. Row-major arrays and forward kinematics.
        let mut cmd_flat = Vec::with_capacity(steps * n_joints);
        let mut pos_flat = Vec::with_capacity(steps * n_joints);
        let mut xyz = Vec::with_capacity(steps);
        for k in 0..steps {
            cmd_flat.extend(cmd_rad.iter().map(|col| col[k]));
            let q: Vec<f64> = pos_rad.iter().map(|col| col[k]).collect();
            let p = robot.end_effector(&q);
            xyz.push([p.x, p.y, p.z]);
            pos_flat.extend(q);
        }
        let trajectory = Trajectory {
            id,
            label: condition.id(layout.diagnosed_motors),
            fault_motor,
            fault_onset_s,
            seed: 0,
            n_joints,
            t: (0..steps).map(|k| k as f64 * dt).collect(),
            cmd: cmd_flat,
            pos: pos_flat,
            xyz,
        };
        let info = RunInfo {
            command_lines: rows.iter().map(|&r| cmd.line(r)).collect(),
            start_line: pos.line(start),
            start_unix_s: pos.t[start],
            invalid_in_window,
            longest_gap: sample_t[start..window_end]
                .windows(2)
                .map(|w| (w[0] - t0, w[1] - w[0]))
                .fold((0.0, 0.0), |a, b| if b.1 > a.1 { b } else { a }),
        };
        Ok((trajectory, info))
    }
}

/// Linear interpolation through `(xs, ys)` at `x`, holding the end values outside. `xs` must be
/// non-decreasing and non-empty; at repeated abscissae the later point wins (a step).
fn interpolate(xs: &[f64], ys: &[f64], x: f64) -> f64 {
    let i = xs.partition_point(|&v| v <= x);
    if i == 0 {
        ys[0]
    } else if i == xs.len() {
        ys[i - 1]
    } else {
        let (x0, x1, y0, y1) = (xs[i - 1], xs[i], ys[i - 1], ys[i]);
        y0 + (y1 - y0) * (x - x0) / (x1 - x0)
    }
}

fn round_ms(seconds: f64) -> f64 {
    (seconds * 1000.0).round() / 1000.0
}

fn file_name(path: &Path) -> String {
    path.file_name().map_or_else(
        || path.display().to_string(),
        |s| s.to_string_lossy().into_owned(),
    )
}

/// `YYYY-MM-DDThh:mm:ss.sssZ` of a unix time (proleptic Gregorian calendar, UTC).
fn utc_string(unix_s: f64) -> String {
    let ms_total = (unix_s * 1000.0).round() as i64;
    let (days, ms_of_day) = (
        ms_total.div_euclid(86_400_000),
        ms_total.rem_euclid(86_400_000),
    );
    // Howard Hinnant's civil_from_days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    let (h, m) = (ms_of_day / 3_600_000, ms_of_day / 60_000 % 60);
    let (s, ms) = (ms_of_day / 1000 % 60, ms_of_day % 1000);
    format!("{year:04}-{month:02}-{day:02}T{h:02}:{m:02}:{s:02}.{ms:03}Z")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolation_holds_ends_and_steps_at_repeated_points() {
        let xs = [1.0, 2.0, 2.0, 4.0];
        let ys = [10.0, 20.0, 30.0, 50.0];
        assert_eq!(interpolate(&xs, &ys, 0.0), 10.0);
        assert_eq!(interpolate(&xs, &ys, 1.5), 15.0);
        assert_eq!(interpolate(&xs, &ys, 2.0), 30.0);
        assert_eq!(interpolate(&xs, &ys, 3.0), 40.0);
        assert_eq!(interpolate(&xs, &ys, 9.0), 50.0);
    }

    #[test]
    fn utc_dates_match_known_instants() {
        assert_eq!(utc_string(0.0), "1970-01-01T00:00:00.000Z");
        assert_eq!(utc_string(951_782_400.5), "2000-02-29T00:00:00.500Z");
        assert_eq!(utc_string(1_677_764_085.514), "2023-03-02T13:34:45.514Z");
    }

    #[test]
    fn layout_defaults_check_and_reject_bad_values() {
        let layout = RecordingLayout::default();
        layout.check().unwrap();
        assert_eq!(layout.steps(), 1000);
        assert_eq!(
            layout.motor_column_names(),
            ["motor_6", "motor_5", "motor_4", "motor_3", "motor_2"]
        );
        assert_eq!(layout.label_of_dir("label_7"), Some(7));
        assert_eq!(layout.label_of_dir("label_x"), None);
        assert_eq!(layout.label_of_dir("label_"), None);
        let json = serde_json::to_string(&layout).unwrap();
        let back: RecordingLayout = serde_json::from_str(&json).unwrap();
        assert_eq!(back, layout);
        let partial: RecordingLayout = serde_json::from_str(r#"{"rows_per_run": 8}"#).unwrap();
        assert_eq!((partial.rows_per_run, partial.freeze_step), (8, 50));
        assert!(serde_json::from_str::<RecordingLayout>(r#"{"rows_per_rn": 8}"#).is_err());

        type Spoil = fn(&mut RecordingLayout);
        let cases: [(&str, Spoil); 6] = [
            ("movement_rows", |l| l.movement_rows = vec![1, 7]),
            ("movement_rows", |l| l.movement_rows = vec![2, 2]),
            ("dt_s", |l| l.dt_s = 0.003),
            ("freeze_step", |l| l.freeze_step = 1000),
            ("motor_columns", |l| l.motor_columns = vec![2, 2]),
            ("label_dir_pattern", |l| {
                l.label_dir_pattern = "label".into()
            }),
        ];
        for (field, spoil) in cases {
            let mut l = RecordingLayout::default();
            spoil(&mut l);
            match l.check() {
                Err(DataError::Layout { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{field}: {other:?}"),
            }
        }
    }

    #[test]
    fn glitch_policy_names_round_trip() {
        for p in [GlitchPolicy::Drop, GlitchPolicy::Group] {
            assert_eq!(p.name().parse::<GlitchPolicy>(), Ok(p));
            assert_eq!(serde_json::to_value(p).unwrap(), json!(p.name()));
        }
        assert!("Drop".parse::<GlitchPolicy>().is_err());
        assert_eq!(GlitchPolicy::default(), GlitchPolicy::Drop);
    }
}
