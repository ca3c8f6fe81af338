//! Import of the real ArmPi FPV recordings (the research group's logger CSV files) into a
//! [`Dataset`], following the group's own protocol so that results are comparable with theirs.
//!
//! See [`import_armpi`] for the protocol.
mod layout;
mod recording;
mod sampling;
mod table;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::json;
use twinfault_robot::RobotModel;

pub use layout::RecordingLayout;
use recording::LabelRecording;
pub use sampling::GlitchPolicy;
use sampling::Sampling;

use crate::error::DataError;
use crate::trajectory::{
    Condition, Dataset, Manifest, RobotInfo, SCHEMA_VERSION, Source, label_names,
};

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
///
/// [`ServoEncoding`]: twinfault_robot::ServoEncoding
/// [`Trajectory::t`]: crate::Trajectory::t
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
    fn utc_dates_match_known_instants() {
        assert_eq!(utc_string(0.0), "1970-01-01T00:00:00.000Z");
        assert_eq!(utc_string(951_782_400.5), "2000-02-29T00:00:00.500Z");
        assert_eq!(utc_string(1_677_764_085.514), "2023-03-02T13:34:45.514Z");
    }
}
