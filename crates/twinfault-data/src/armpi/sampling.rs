//! [`GlitchPolicy`] (what to do with readings outside the servo range) and the [`Sampling`] it
//! implies (grid step and freeze step), and the linear interpolation that puts readings and
//! commands onto the grid.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use super::RecordingLayout;
use crate::error::DataError;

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
    ///
    /// [`Trajectory::t`]: crate::Trajectory::t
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

/// How a run is processed: the glitch policy, and with it the grid step and the step from which a
/// stuck motor is frozen.
#[derive(Debug, Clone, Copy)]
pub(super) struct Sampling {
    pub(super) glitches: GlitchPolicy,
    /// Time between grid points (s).
    pub(super) step_s: f64,
    /// 0-based grid step from which a stuck motor holds its value there.
    pub(super) freeze_step: usize,
}

impl Sampling {
    /// The sampling of `glitches` for a layout that passed [`RecordingLayout::check`].
    pub(super) fn of(layout: &RecordingLayout, glitches: GlitchPolicy) -> Result<Self, DataError> {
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

/// Linear interpolation through `(xs, ys)` at `x`, holding the end values outside. `xs` must be
/// non-decreasing and non-empty; at repeated abscissae the later point wins (a step).
pub(super) fn interpolate(xs: &[f64], ys: &[f64], x: f64) -> f64 {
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

#[cfg(test)]
mod tests {
    use serde_json::json;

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
    fn glitch_policy_names_round_trip() {
        for p in [GlitchPolicy::Drop, GlitchPolicy::Group] {
            assert_eq!(p.name().parse::<GlitchPolicy>(), Ok(p));
            assert_eq!(serde_json::to_value(p).unwrap(), json!(p.name()));
        }
        assert!("Drop".parse::<GlitchPolicy>().is_err());
        assert_eq!(GlitchPolicy::default(), GlitchPolicy::Drop);
    }
}
