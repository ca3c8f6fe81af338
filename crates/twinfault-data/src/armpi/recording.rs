//! [`LabelRecording`]: the three files of one label folder, checked against each other, and the
//! processing of one run into a [`Trajectory`] by the protocol of [`import_armpi`].
//!
//! [`import_armpi`]: super::import_armpi

use std::path::Path;

use twinfault_robot::RobotModel;

use super::RecordingLayout;
use super::sampling::{GlitchPolicy, Sampling, interpolate};
use super::table::Table;
use crate::error::DataError;
use crate::trajectory::{Condition, Trajectory};

/// The three files of one label folder, checked against each other.
#[derive(Debug)]
pub(super) struct LabelRecording {
    pub(super) cmd: Table,
    pub(super) dur: Table,
    pub(super) pos: Table,
    /// Earliest timestamp of the three files (unix s).
    pub(super) origin: f64,
    /// Number of complete runs.
    pub(super) runs: usize,
}

/// What the provenance records about one run.
pub(super) struct RunInfo {
    pub(super) command_lines: Vec<u64>,
    pub(super) start_line: u64,
    pub(super) start_unix_s: f64,
    pub(super) invalid_in_window: usize,
    /// The longest interval between position samples in the window: (start after the run's
    /// start, length), both in s. The logger pauses for seconds in many runs; the positions there
    /// are a straight line between the samples around the pause.
    pub(super) longest_gap: (f64, f64),
}

impl LabelRecording {
    pub(super) fn read(folder: &Path, layout: &RecordingLayout) -> Result<Self, DataError> {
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
    pub(super) fn trajectory(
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
