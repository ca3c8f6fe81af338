//! [`RecordingLayout`]: where things are in a recording session's folders and CSV files, the
//! protocol's constants, and the checks that every later step trusts.

use serde::{Deserialize, Serialize};
use twinfault_robot::ServoEncoding;

use crate::error::DataError;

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
    ///
    /// [`GlitchPolicy::Group`]: super::GlitchPolicy::Group
    pub dt_s: f64,
    /// Grid step (0-based) from which a stuck label's motor is frozen at its value there
    /// (default: `50`, i.e. t = 0.50 s). [`GlitchPolicy::Group`] reads it as the group's MATLAB
    /// 1-based index and freezes from 0-based step `freeze_step - 1` (see there).
    ///
    /// [`GlitchPolicy::Group`]: super::GlitchPolicy::Group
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
