//! Timing the movements of a run against the twin's replay of the same commands: how often and
//! how late the arm carries a movement out after its logged time ([`LateMovements`]), and how
//! often one servo ignores a movement the others carry out ([`MissedMovements`]).

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use twinfault_data::Trajectory;
use twinfault_twin::replay;

use super::{ServoFitRow, replay_twin, works};
use crate::config::Experiment;
use crate::fidelity::median_abs;

/// A movement is late when the real arm gets under way more than this long (s) after the
/// twin's replay of the same commands does: the logger's late movements of the recordings'
/// README, which `twin.commands.delay_probability` and `delay_range_s` model.
pub const LATE_AFTER_S: f64 = 0.6;
/// The arm is under way once its motor has covered this fraction of the movement's change.
pub const UNDER_WAY_FRACTION: f64 = 0.3;
/// Movements whose largest commanded change (over the motors timed) is smaller (degrees) are
/// not timed.
pub const TIMED_MOVE_DEG: f64 = 10.0;
/// Command changes closer together than this (s) belong to one movement.
pub const MOVEMENT_GAP_S: f64 = 0.3;

/// How often, and how late, a set of runs (the held-out real ones, or twin runs) carries out a
/// movement after its logged time, against the replay of the servo of [`ServoFit::best`]: per
/// movement, the motor that worked normally with the largest commanded change is timed.
///
/// [`ServoFit::best`]: super::ServoFit::best
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LateMovements {
    /// Movements timed.
    pub movements: usize,
    /// Movements the arm never got under way (to the end of its run).
    pub never: usize,
    /// For each late movement, how much later than the replay the arm got under way (s), sorted.
    pub late_s: Vec<f64>,
    /// Median time (s) the arm took to get under way in the movements that were not late.
    pub on_time_median_s: f64,
}

/// One movement of a run: where it starts, the motor timed, and when that motor got under way.
#[derive(Debug, Clone, Copy, PartialEq)]
struct TimedMovement {
    start: usize,
    motor: usize,
    /// Seconds from `start` until the motor had covered [`UNDER_WAY_FRACTION`] of the change,
    /// `None` if it never did.
    lag_s: Option<f64>,
}

/// The movements of one run (`cmd` and `pos` with `n` joints per step) and how long `pos` took
/// to get under way in each, timing among `motors` the one with the largest commanded change (a
/// movement runs from its first command change to the next movement's; smaller than
/// [`TIMED_MOVE_DEG`]: not timed).
fn timed_movements(
    cmd: &[f64],
    pos: &[f64],
    n: usize,
    motors: &[usize],
    dt: f64,
) -> Vec<TimedMovement> {
    let steps = cmd.len() / n;
    movement_bounds(cmd, n, dt)
        .into_iter()
        .filter_map(|(start, end)| {
            let change = |j: usize| commanded_change(cmd, n, start, end, j).abs();
            let &motor = motors
                .iter()
                .max_by(|&&a, &&b| change(a).total_cmp(&change(b)))?;
            let lag_s = lag_of(cmd, pos, n, dt, (start, end), steps, motor)?;
            Some(TimedMovement {
                start,
                motor,
                lag_s,
            })
        })
        .collect()
}

/// Motor `j`'s commanded change over the movement `start..end`.
fn commanded_change(cmd: &[f64], n: usize, start: usize, end: usize, j: usize) -> f64 {
    cmd[(end - 1) * n + j] - cmd[(start - 1) * n + j]
}

/// For motor `j` in the movement `start..end`: `None` when its commanded change is smaller than
/// [`TIMED_MOVE_DEG`] (not timed), else the seconds until `pos` had covered
/// [`UNDER_WAY_FRACTION`] of the change, searched up to step `until` (`Some(None)`: not by then).
fn lag_of(
    cmd: &[f64],
    pos: &[f64],
    n: usize,
    dt: f64,
    (start, end): (usize, usize),
    until: usize,
    j: usize,
) -> Option<Option<f64>> {
    let d = commanded_change(cmd, n, start, end, j);
    if d.abs().to_degrees() < TIMED_MOVE_DEG {
        return None;
    }
    let from = pos[(start - 1) * n + j];
    Some(
        (start..until)
            .find(|&k| (pos[k * n + j] - from) * d.signum() >= UNDER_WAY_FRACTION * d.abs())
            .map(|k| (k - start) as f64 * dt),
    )
}

/// The movements of a run (`cmd` with `n` joints per step) as `(start, end)` steps: a movement
/// runs from its first command change to the next movement's (changes closer together than
/// [`MOVEMENT_GAP_S`] belong to one), the last to the run's end.
fn movement_bounds(cmd: &[f64], n: usize, dt: f64) -> Vec<(usize, usize)> {
    let steps = cmd.len() / n;
    let gap = (MOVEMENT_GAP_S / dt).round() as usize;
    let mut starts: Vec<usize> = Vec::new();
    let mut last_change = None;
    for k in 1..steps {
        if (0..n).any(|j| cmd[k * n + j] != cmd[(k - 1) * n + j]) {
            if last_change.is_none_or(|l| k - l > gap) {
                starts.push(k);
            }
            last_change = Some(k);
        }
    }
    let ends = starts.iter().skip(1).copied().chain([steps]);
    starts.iter().copied().zip(ends).collect()
}

/// Per movement of [`movement_bounds`], each motor of `motors` whose commanded change is at least
/// [`TIMED_MOVE_DEG`], with the seconds until `pos` had covered [`UNDER_WAY_FRACTION`] of it
/// before the movement ended (`None`: it had not).
fn motor_lags(
    cmd: &[f64],
    pos: &[f64],
    n: usize,
    motors: &[usize],
    dt: f64,
) -> Vec<Vec<(usize, Option<f64>)>> {
    movement_bounds(cmd, n, dt)
        .into_iter()
        .map(|bounds| {
            motors
                .iter()
                .filter_map(|&j| Some((j, lag_of(cmd, pos, n, dt, bounds, bounds.1, j)?)))
                .collect()
        })
        .collect()
}

/// Per diagnosed motor, how often a servo that worked normally ignored a whole movement that the
/// other motors carried out on time, against the replay of the servo of [`ServoFit::best`]
/// (`twin.commands.missed_movement_probability` models it).
///
/// [`ServoFit::best`]: super::ServoFit::best
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MissedMovements {
    /// Per motor, the movements in which a miss could be seen: the motor's commanded change is
    /// at least [`TIMED_MOVE_DEG`] and its replay gets under way before the movement ends, and
    /// another motor that worked normally, with a change as large, got under way no more than
    /// [`LATE_AFTER_S`] after its own replay.
    pub opportunities: Vec<usize>,
    /// Per motor, those of its opportunities in which it never got under way before the next
    /// movement.
    pub missed: Vec<usize>,
}

impl MissedMovements {
    /// None counted yet, for `m` motors.
    fn zeros(m: usize) -> Self {
        Self {
            opportunities: vec![0; m],
            missed: vec![0; m],
        }
    }

    /// Adds the counts of `other` (the same motors).
    fn add(&mut self, other: &MissedMovements) {
        for (a, b) in self.opportunities.iter_mut().zip(&other.opportunities) {
            *a += b;
        }
        for (a, b) in self.missed.iter_mut().zip(&other.missed) {
            *a += b;
        }
    }

    /// Per motor, missed movements per opportunity (0 without any).
    pub fn rates(&self) -> Vec<f64> {
        self.missed
            .iter()
            .zip(&self.opportunities)
            .map(|(&m, &o)| if o == 0 { 0.0 } else { m as f64 / o as f64 })
            .collect()
    }

    /// The probability per movement that a twin's servo should miss one, per motor: the rate
    /// of `self` (the held-out real runs) beyond the rate of `baseline` (twin runs without
    /// missed movements, whose late movements and logger can look like one), rounded to 0.01,
    /// and never below 0.
    pub fn excess_over(&self, baseline: &MissedMovements) -> Vec<f64> {
        self.rates()
            .iter()
            .zip(baseline.rates())
            .map(|(r, b)| ((r - b).max(0.0) * 100.0).round() / 100.0)
            .collect()
    }
}

/// [`LateMovements`] and [`MissedMovements`] of `runs` against their replay with the servo of
/// grid row `servo` (each run replayed once). A movement the replay never gets under way is not
/// timed.
pub(super) fn movement_timing(
    exp: &Experiment,
    runs: &[&Trajectory],
    servo: &ServoFitRow,
) -> (LateMovements, MissedMovements) {
    let twin = replay_twin(exp, servo);
    let (m, n, dt) = (exp.diagnosed(), exp.robot.dof(), exp.config.twin.dt);
    // Per run: (real lag, replay lag) per movement, and the run's missed movements.
    type RunTiming = (Vec<(Option<f64>, Option<f64>)>, MissedMovements);
    let per_run: Vec<RunTiming> = runs
        .par_iter()
        .map(|tr| {
            let motors: Vec<usize> = (0..m).filter(|&j| works(tr, j)).collect();
            let replayed = replay(&exp.robot, &twin, &tr.cmd, tr.pos_at(0));
            // The same commands give the same movements and motors in both.
            let real = timed_movements(&tr.cmd, &tr.pos, n, &motors, dt);
            let twin = timed_movements(&tr.cmd, &replayed, n, &motors, dt);
            let lags = real
                .iter()
                .zip(&twin)
                .map(|(r, t)| (r.lag_s, t.lag_s))
                .collect();
            let missed = count_missed(
                &motor_lags(&tr.cmd, &tr.pos, n, &motors, dt),
                &motor_lags(&tr.cmd, &replayed, n, &motors, dt),
                m,
            );
            (lags, missed)
        })
        .collect();
    let mut late = LateMovements {
        movements: 0,
        never: 0,
        late_s: Vec::new(),
        on_time_median_s: f64::NAN,
    };
    let mut missed = MissedMovements::zeros(m);
    let mut on_time = Vec::new();
    for (lags, run) in per_run {
        for (real, replayed) in lags {
            let Some(replayed) = replayed else { continue };
            late.movements += 1;
            match real {
                None => late.never += 1,
                Some(r) if r - replayed > LATE_AFTER_S => late.late_s.push(r - replayed),
                Some(r) => on_time.push(r),
            }
        }
        missed.add(&run);
    }
    late.late_s.sort_by(f64::total_cmp);
    late.on_time_median_s = median_abs(&on_time);
    (late, missed)
}

/// Counts the missed movements of one run from its [`motor_lags`] (`real`) and its replay's
/// (`twin`, the same commands, so the same movements and motors).
fn count_missed(
    real: &[Vec<(usize, Option<f64>)>],
    twin: &[Vec<(usize, Option<f64>)>],
    m: usize,
) -> MissedMovements {
    let mut out = MissedMovements::zeros(m);
    for (real, twin) in real.iter().zip(twin) {
        let on_time = |i: usize| match (real[i].1, twin[i].1) {
            (Some(r), Some(t)) => r - t <= LATE_AFTER_S,
            _ => false,
        };
        for (a, &(j, lag)) in real.iter().enumerate() {
            if twin[a].1.is_none() || !(0..real.len()).any(|i| i != a && on_time(i)) {
                continue;
            }
            out.opportunities[j] += 1;
            if lag.is_none() {
                out.missed[j] += 1;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn movements_are_timed_on_their_largest_working_motor() {
        // Two joints, 0.01 s steps. Joint 0 ramps 0 -> 0.5 rad over steps 100-109 and steps to
        // 0.2 at 250; joint 1 moves 0.05 rad at 100 and 0.4 rad at 330; a 5-degree step of joint
        // 0 at 390 is not timed. The position follows joint 0 12 steps late in the first movement
        // and 100 steps late in the second.
        let (n, steps, dt) = (2, 450, 0.01);
        let mut cmd = vec![0.0; n * steps];
        for k in 0..steps {
            cmd[k * n] = match k {
                0..100 => 0.0,
                100..110 => 0.05 * (k - 99) as f64,
                110..250 => 0.5,
                250..390 => 0.2,
                _ => 0.2 + 5f64.to_radians(),
            };
            cmd[k * n + 1] = match k {
                0..100 => 0.0,
                100..330 => 0.05,
                _ => 0.45,
            };
        }
        let mut pos = vec![0.0; n * steps];
        for k in 0..steps {
            let lag = if k < 250 { 12 } else { 100 };
            pos[k * n] = cmd[k.saturating_sub(lag) * n];
            pos[k * n + 1] = cmd[k * n + 1];
        }
        let moves = timed_movements(&cmd, &pos, n, &[0, 1], dt);
        let starts: Vec<usize> = moves.iter().map(|m| m.start).collect();
        let motors: Vec<usize> = moves.iter().map(|m| m.motor).collect();
        assert_eq!(starts, [100, 250, 330]);
        assert_eq!(motors, [0, 0, 1]);
        // 30 % of 0.5 rad is covered at the ramp's third sample, 12 steps late.
        let lags: Vec<f64> = moves.iter().map(|m| m.lag_s.unwrap()).collect();
        for (lag, want) in lags.iter().zip([0.14, 1.0, 0.0]) {
            assert!((lag - want).abs() < 1e-9, "{lags:?}");
        }
        // Joint 0 alone, on an arm that never moves: neither of its movements gets under way
        // (the one at 330 moves joint 1 only and is not timed).
        let still = vec![0.0; n * steps];
        let moves = timed_movements(&cmd, &still, n, &[0], dt);
        assert_eq!(moves.len(), 2);
        assert!(moves.iter().all(|m| m.lag_s.is_none()));
    }

    #[test]
    fn a_motor_misses_a_movement_only_when_another_carries_it_out() {
        // Three joints, 0.01 s steps, movements at 100 and 300: all three ramp 20 degrees. In
        // the first, joint 2 stays put while 0 and 1 follow at once; in the second, nobody
        // moves for 150 steps (a late movement, not a miss), then all follow.
        let (n, steps, dt) = (3, 500, 0.01);
        let step = 20f64.to_radians();
        let mut cmd = vec![0.0; n * steps];
        for k in 0..steps {
            let level = match k {
                0..100 => 0.0,
                100..300 => step,
                _ => 2.0 * step,
            };
            for j in 0..n {
                cmd[k * n + j] = level;
            }
        }
        let mut pos = cmd.clone();
        for k in 100..300 {
            pos[k * n + 2] = 0.0;
        }
        for k in 300..450 {
            for j in 0..2 {
                pos[k * n + j] = step;
            }
            pos[k * n + 2] = 0.0;
        }
        for k in 450..steps {
            pos[k * n + 2] = 2.0 * step;
        }
        let real = motor_lags(&cmd, &pos, n, &[0, 1, 2], dt);
        let replay = motor_lags(&cmd, &cmd, n, &[0, 1, 2], dt);
        assert_eq!(real.len(), 2);
        assert_eq!(real[0][2], (2, None));
        let counted = count_missed(&real, &replay, n);
        // First movement: each motor had another on time; only joint 2 missed. Second: no
        // motor was on time, so none of them could be seen to miss.
        assert_eq!(counted.opportunities, vec![1, 1, 1]);
        assert_eq!(counted.missed, vec![0, 0, 1]);
        assert_eq!(counted.rates(), vec![0.0, 0.0, 1.0]);
        let baseline = MissedMovements {
            opportunities: vec![4, 0, 10],
            missed: vec![1, 0, 2],
        };
        assert_eq!(counted.excess_over(&baseline), vec![0.0, 0.0, 0.8]);
    }
}
