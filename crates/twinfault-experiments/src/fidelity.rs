//! Twin fidelity: the commands of the healthy real runs replayed in the twin (nominal physics, no
//! noise), compared with what the robot measured; the servos' sag against gravity at the ends of
//! moves; and, where the real runs have steady-state errors, the faulty motor's end-of-move
//! error against the twin's fault replayed on the same commands. A measurement of the
//! sim-to-real gap — nothing is fitted to it.

use nalgebra::Vector3;
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use twinfault_data::{Condition, Dataset, Trajectory};
use twinfault_robot::ServoEncoding;
use twinfault_twin::{TwinConfig, replay};

use crate::config::Experiment;
use crate::results::stats::{median, quantile};
pub use twinfault_results::{Fidelity, FidelityRow, FidelityTrace, PlateauRow, SagPoint, SagRow};

/// A move's end counts when the commands have rested this long before it (s): the servo has
/// settled.
const SETTLED_S: f64 = 0.3;

/// Replays every healthy run of `real` in the twin and measures the gap.
pub fn fidelity(exp: &Experiment, real: &Dataset) -> Fidelity {
    let m = exp.diagnosed();
    let n = exp.robot.dof();
    let twin = replay_config(&exp.config.twin);
    let healthy: Vec<_> = real
        .trajectories
        .iter()
        .filter(|t| t.label == Condition::Healthy.id(m))
        .collect();
    let mut runs = Vec::new();
    let mut joint_sse = vec![0.0; m];
    let mut xyz_sse = 0.0;
    let mut count = 0usize;
    let mut example = FidelityTrace::default();
    let mut sag_points = Vec::new();
    let gravity = Vector3::new(0.0, 0.0, -exp.config.twin.gravity);
    for (r, tr) in healthy.iter().enumerate() {
        let pos = replay(&exp.robot, &twin, &tr.cmd, tr.pos_at(0));
        let steps = tr.steps();
        let mut js = vec![0.0; m];
        let mut xs = 0.0;
        let mut twin_xyz = Vec::with_capacity(steps);
        for k in 0..steps {
            let q = &pos[k * n..(k + 1) * n];
            for j in 0..m {
                js[j] += (q[j] - tr.pos_at(k)[j]).powi(2);
            }
            let p = exp.robot.end_effector(q);
            let d = [p.x - tr.xyz[k][0], p.y - tr.xyz[k][1], p.z - tr.xyz[k][2]];
            xs += d.iter().map(|v| v * v).sum::<f64>();
            twin_xyz.push([p.x, p.y, p.z]);
        }
        for j in 0..m {
            joint_sse[j] += js[j];
        }
        xyz_sse += xs;
        count += steps;
        runs.push(FidelityRow {
            trajectory: tr.id,
            joint_rmse_deg: js
                .iter()
                .map(|s| (s / steps as f64).sqrt().to_degrees())
                .collect(),
            xyz_rmse_mm: (xs / steps as f64).sqrt() * 1e3,
        });
        for k in settled_move_ends(tr, m, exp.config.twin.dt) {
            let tau = exp.robot.gravity_torques(tr.cmd_at(k), &gravity);
            for j in 0..m {
                let cmd = tr.cmd_at(k)[j];
                sag_points.push(SagPoint {
                    trajectory: tr.id,
                    motor: j + 1,
                    gravity_torque_nm: tau[j],
                    real_error_deg: (tr.pos_at(k)[j] - cmd).to_degrees(),
                    twin_error_deg: (pos[k * n + j] - cmd).to_degrees(),
                });
            }
        }
        if r == 0 {
            let col = |v: &[f64], j: usize| (0..steps).map(|k| v[k * n + j]).collect::<Vec<f64>>();
            example = FidelityTrace {
                trajectory: tr.id,
                t: tr.t.clone(),
                real_joints: (0..m).map(|j| tr.pos_column(j)).collect(),
                twin_joints: (0..m).map(|j| col(&pos, j)).collect(),
                commands: (0..m).map(|j| tr.cmd_column(j)).collect(),
                real_xyz: tr.xyz.clone(),
                twin_xyz,
            };
        }
    }
    let denom = count.max(1) as f64;
    let sag = (1..=m)
        .filter_map(|motor| sag_row(motor, &sag_points))
        .collect();
    let steady_state_error = (1..=m)
        .filter_map(|motor| plateau_row(exp, real, motor, &sag_points))
        .collect();
    Fidelity {
        runs,
        joint_rmse_deg: joint_sse
            .iter()
            .map(|s| (s / denom).sqrt().to_degrees())
            .collect(),
        xyz_rmse_mm: (xyz_sse / denom).sqrt() * 1e3,
        example,
        sag,
        sag_points,
        steady_state_error,
    }
}

/// The twin as a replay sees it: nominal physics, no sensor noise, no quantization.
pub fn replay_config(twin: &TwinConfig) -> TwinConfig {
    let mut twin = twin.clone();
    twin.noise.xyz_std = 0.0;
    twin.noise.quantize = false;
    twin
}

/// The last step of every movement of `tr` (before the next one starts, or the run's end) whose
/// commands of the first `joints` joints have rested for at least [`SETTLED_S`] by then.
fn settled_move_ends(tr: &Trajectory, joints: usize, dt: f64) -> Vec<usize> {
    let steps = tr.steps();
    if steps < 2 {
        return Vec::new();
    }
    let settle = (SETTLED_S / dt).round() as usize;
    let starts = tr.movement_starts(joints);
    let ends = starts
        .iter()
        .skip(1)
        .map(|&s| s - 1)
        .chain(std::iter::once(steps - 1));
    ends.filter(|&end| {
        // The commands at `end` have been the same since `end - settle`.
        end >= settle
            && (end - settle..end).all(|k| tr.cmd_at(k)[..joints] == tr.cmd_at(end)[..joints])
    })
    .collect()
}

/// At every settled move end of `tr` (a movement's last step, its commands at rest for at
/// least 0.3 s), position minus command of the first `joints` joints (degrees), the positions
/// `pos` (`steps × n`, rad) being the recording's own or a replay's.
pub fn end_of_move_errors(
    tr: &Trajectory,
    pos: &[f64],
    n: usize,
    joints: usize,
    dt: f64,
) -> Vec<Vec<f64>> {
    settled_move_ends(tr, joints, dt)
        .into_iter()
        .map(|k| {
            (0..joints)
                .map(|j| (pos[k * n + j] - tr.cmd_at(k)[j]).to_degrees())
                .collect()
        })
        .collect()
}

/// The least-squares slope through the origin of `y` on `x`, and the RMS of `y` about it.
fn line_through_origin(x: &[f64], y: &[f64]) -> (f64, f64) {
    let sxx: f64 = x.iter().map(|v| v * v).sum();
    let slope = if sxx > 0.0 {
        x.iter().zip(y).map(|(a, b)| a * b).sum::<f64>() / sxx
    } else {
        0.0
    };
    let residual = rms(x.iter().zip(y).map(|(a, b)| b - slope * a));
    (slope, residual)
}

fn rms(v: impl Iterator<Item = f64>) -> f64 {
    let (sum, count) = v.fold((0.0, 0usize), |(s, c), x| (s + x * x, c + 1));
    if count == 0 {
        f64::NAN
    } else {
        (sum / count as f64).sqrt()
    }
}

/// The median of `|v|` (NaN when empty).
pub fn median_abs(v: &[f64]) -> f64 {
    let abs: Vec<f64> = v.iter().map(|x| x.abs()).collect();
    median(&abs).unwrap_or(f64::NAN)
}

fn sag_row(motor: usize, points: &[SagPoint]) -> Option<SagRow> {
    let p: Vec<&SagPoint> = points.iter().filter(|p| p.motor == motor).collect();
    if p.is_empty() {
        return None;
    }
    let tau: Vec<f64> = p.iter().map(|p| p.gravity_torque_nm).collect();
    let real: Vec<f64> = p.iter().map(|p| p.real_error_deg).collect();
    let twin: Vec<f64> = p.iter().map(|p| p.twin_error_deg).collect();
    let (real_slope, real_residual) = line_through_origin(&tau, &real);
    let (twin_slope, twin_residual) = line_through_origin(&tau, &twin);
    let lo = tau.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = tau.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    Some(SagRow {
        motor,
        moves: p.len(),
        gravity_torque_nm: [lo, hi],
        real_deg_per_nm: real_slope,
        twin_deg_per_nm: twin_slope,
        real_median_abs_deg: median_abs(&real),
        twin_median_abs_deg: median_abs(&twin),
        real_rms_deg: rms(real.iter().copied()),
        twin_rms_deg: rms(twin.iter().copied()),
        real_residual_rms_deg: real_residual,
        twin_residual_rms_deg: twin_residual,
    })
}

/// The steady-state-error fault of motor `j` (0-based) replayed on the commands of `tr`: an
/// offset per movement drawn from `twin.faults.offset_units` (seeded by `seed` and the run's
/// id). Returns |position − command| of motor `j` at every settled move end (degrees), measured
/// and replayed.
pub fn offset_end_errors(
    exp: &Experiment,
    twin: &TwinConfig,
    tr: &Trajectory,
    j: usize,
    seed: u64,
) -> (Vec<f64>, Vec<f64>) {
    let m = exp.diagnosed();
    let n = exp.robot.dof();
    let [lo, hi] = twin.faults.offset_units;
    let rad_per_unit = ServoEncoding::HIWONDER_BUS.rad_per_unit();
    let mut rng = StdRng::seed_from_u64(seed ^ (u64::from(tr.id) << 32));
    let mut received = tr.cmd.clone();
    for &start in &tr.movement_starts(m) {
        let units = if hi > lo {
            rng.random_range(lo..=hi)
        } else {
            lo
        };
        let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let offset = sign * units * rad_per_unit;
        for k in start..tr.steps() {
            received[k * n + j] = tr.cmd[k * n + j] + offset;
        }
    }
    let pos = replay(&exp.robot, twin, &received, tr.pos_at(0));
    settled_move_ends(tr, m, twin.dt)
        .into_iter()
        .map(|k| {
            let cmd = tr.cmd_at(k)[j];
            (
                (tr.pos_at(k)[j] - cmd).abs().to_degrees(),
                (pos[k * n + j] - cmd).abs().to_degrees(),
            )
        })
        .unzip()
}

/// The steady-state-error runs of `motor` in `real`, measured and replayed with an offset per
/// movement drawn from the twin's `faults.offset_units` (seeded by the experiment's seed and the
/// run's id). `None` when `real` has no such run.
fn plateau_row(
    exp: &Experiment,
    real: &Dataset,
    motor: usize,
    healthy_points: &[SagPoint],
) -> Option<PlateauRow> {
    let m = exp.diagnosed();
    let label = Condition::SteadyStateError {
        motor: u8::try_from(motor).ok()?,
    }
    .id(m);
    let twin = replay_config(&exp.config.twin);
    let (mut real_abs, mut twin_abs) = (Vec::new(), Vec::new());
    for tr in real.trajectories.iter().filter(|t| t.label == label) {
        let (r, t) = offset_end_errors(exp, &twin, tr, motor - 1, exp.config.seed);
        real_abs.extend(r);
        twin_abs.extend(t);
    }
    if real_abs.is_empty() {
        return None;
    }
    let healthy: Vec<f64> = healthy_points
        .iter()
        .filter(|p| p.motor == motor)
        .map(|p| p.real_error_deg.abs())
        .collect();
    let q = |v: &[f64], p: f64| quantile(v, p).unwrap_or(f64::NAN);
    Some(PlateauRow {
        motor,
        moves: real_abs.len(),
        real_median_abs_deg: median(&real_abs).unwrap_or(f64::NAN),
        twin_median_abs_deg: median(&twin_abs).unwrap_or(f64::NAN),
        real_abs_deg_q10_q90: [q(&real_abs, 0.1), q(&real_abs, 0.9)],
        twin_abs_deg_q10_q90: [q(&twin_abs, 0.1), q(&twin_abs, 0.9)],
        healthy_median_abs_deg: median(&healthy).unwrap_or(f64::NAN),
    })
}
