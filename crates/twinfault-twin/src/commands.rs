//! The research group's command generator: random ramp-and-plateau movements.

use rand::{Rng, RngExt};

use crate::config::CommandConfig;

/// Commands for `n_joints` actuated joints of which the first `n_diagnosed` move, row-major
/// (`steps × n_joints`, rad).
///
/// Each movement of `samples_per_movement` samples ramps every diagnosed motor linearly from the
/// previous target (`start` for the first movement) to a new uniform target in
/// ±`target_range_deg`, over a ramp fraction drawn per motor from `ramp_fractions`, then holds it.
/// Targets are clipped so that no sample changes by more than `max_step_deg`. The other joints
/// hold `undiagnosed_command`.
pub fn generate_commands<R: Rng + ?Sized>(
    config: &CommandConfig,
    n_joints: usize,
    n_diagnosed: usize,
    start: &[f64],
    rng: &mut R,
) -> Vec<f64> {
    let m = config.samples_per_movement;
    let steps = config.steps();
    let mut cmd = vec![config.undiagnosed_command; steps * n_joints];
    let max_step = config.max_step_deg.to_radians();
    for j in 0..n_diagnosed.min(n_joints) {
        let half = config.target_range_deg[j.min(config.target_range_deg.len() - 1)].to_radians();
        let mut start = start[j];
        for mv in 0..config.movements {
            let fraction = config.ramp_fractions[rng.random_range(0..config.ramp_fractions.len())];
            let ramp = ((fraction * m as f64).round() as usize).clamp(1, m);
            let mut target = if half > 0.0 {
                rng.random_range(-half..=half)
            } else {
                0.0
            };
            let reach = max_step * ramp as f64;
            target = target.clamp(start - reach, start + reach);
            for k in 0..m {
                let a = ((k + 1) as f64 / ramp as f64).min(1.0);
                cmd[(mv * m + k) * n_joints + j] = start + a * (target - start);
            }
            start = target;
        }
    }
    cmd
}

/// The pose a trajectory starts from, at rest: 0 for the diagnosed joints (the group's generator),
/// or, with `random_start`, a uniform draw in their target ranges — the real robot starts each
/// run wherever the previous one ended. The other joints start at `undiagnosed_command`. Draws
/// nothing unless `random_start`.
pub fn start_pose<R: Rng + ?Sized>(
    config: &CommandConfig,
    n_joints: usize,
    n_diagnosed: usize,
    rng: &mut R,
) -> Vec<f64> {
    let mut q0 = vec![config.undiagnosed_command; n_joints];
    for (j, q) in q0.iter_mut().enumerate().take(n_diagnosed) {
        let half = config.target_range_deg[j.min(config.target_range_deg.len() - 1)].to_radians();
        *q = if config.random_start && half > 0.0 {
            rng.random_range(-half..=half)
        } else {
            0.0
        };
    }
    q0
}

/// What the servos actually receive when some movements reach them late (see
/// [`CommandConfig::delay_probability`]): a delayed movement holds the previous target for its
/// delay, then follows its own commands shifted by the delay; the next movement starts on time.
/// Returns `commands` unchanged when the probability is zero (and draws nothing).
/// `initial` is the pose held before the first movement.
pub fn delayed_execution<R: Rng + ?Sized>(
    config: &CommandConfig,
    commands: &[f64],
    initial: &[f64],
    dt: f64,
    rng: &mut R,
) -> Vec<f64> {
    let n_joints = initial.len();
    let mut out = commands.to_vec();
    if config.delay_probability <= 0.0 {
        return out;
    }
    let m = config.samples_per_movement;
    let [lo, hi] = config.delay_range_s;
    for mv in 0..config.movements.saturating_sub(1) {
        if !rng.random_bool(config.delay_probability.min(1.0)) {
            continue;
        }
        let seconds = if hi > lo {
            rng.random_range(lo..=hi)
        } else {
            lo
        };
        let d = ((seconds / dt).round() as usize).min(m);
        let start = mv * m;
        for k in start..start + m {
            for j in 0..n_joints {
                out[k * n_joints + j] = if k < start + d {
                    if start == 0 {
                        initial[j]
                    } else {
                        commands[(start - 1) * n_joints + j]
                    }
                } else {
                    commands[(k - d) * n_joints + j]
                };
            }
        }
    }
    out
}

/// Applies [`CommandConfig::missed_movement_probability`] to what the servos receive
/// (`executed`, `steps × n_joints`, in place): per movement and diagnosed motor with an entry,
/// with that probability the motor keeps the target it had before the movement (`initial` before
/// the first) for the whole movement. Draws one number per movement and motor with a non-zero
/// entry, nothing when there is none.
pub fn missed_movements<R: Rng + ?Sized>(
    config: &CommandConfig,
    executed: &mut [f64],
    initial: &[f64],
    rng: &mut R,
) {
    let n_joints = initial.len();
    let m = config.samples_per_movement;
    let steps = executed.len() / n_joints.max(1);
    for mv in 0..config.movements {
        let start = mv * m;
        for (j, &p) in config
            .missed_movement_probability
            .iter()
            .enumerate()
            .take(n_joints)
        {
            if p <= 0.0 || !rng.random_bool(p.min(1.0)) {
                continue;
            }
            let held = if start == 0 {
                initial[j]
            } else {
                executed[(start - 1) * n_joints + j]
            };
            for k in start..(start + m).min(steps) {
                executed[k * n_joints + j] = held;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn ramps_respect_ranges_slopes_and_plateaus() {
        let config = CommandConfig::default();
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        for _ in 0..50 {
            let cmd = generate_commands(&config, 5, 4, &[0.0; 5], &mut rng);
            assert_eq!(cmd.len(), 1000 * 5);
            for j in 0..5 {
                let col: Vec<f64> = (0..1000).map(|k| cmd[k * 5 + j]).collect();
                let limit = if j == 0 { 80f64 } else { 50.0 }.to_radians();
                if j == 4 {
                    assert!(col.iter().all(|&v| v == 0.0));
                    continue;
                }
                assert!(col.iter().all(|v| v.abs() <= limit + 1e-12));
                // Starts from 0: the first sample is one ramp increment away from 0.
                assert!(col[0].abs() <= 2.72f64.to_radians() + 1e-12);
                for w in col.windows(2) {
                    assert!((w[1] - w[0]).abs() <= 2.72f64.to_radians() + 1e-12);
                }
                // Each movement ends on a plateau of at least half its length.
                for mv in 0..5 {
                    let seg = &col[mv * 200..(mv + 1) * 200];
                    assert!(seg[100..].iter().all(|&v| v == seg[199]));
                    assert!(seg[..99].iter().any(|&v| v != seg[199]) || mv > 0);
                }
            }
        }
    }

    #[test]
    fn delayed_movements_hold_then_shift() {
        let mut config = CommandConfig::default();
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let cmd = generate_commands(&config, 2, 2, &[0.0; 2], &mut rng);
        assert_eq!(
            delayed_execution(&config, &cmd, &[0.0; 2], 0.01, &mut rng),
            cmd
        );
        config.delay_probability = 1.0;
        config.delay_range_s = [1.5, 1.5];
        let out = delayed_execution(&config, &cmd, &[0.0; 2], 0.01, &mut rng);
        for mv in 1..4 {
            let start = mv * 200;
            for j in 0..2 {
                // Held at the previous target for 150 samples, then shifted by 150.
                assert_eq!(out[(start + 10) * 2 + j], cmd[(start - 1) * 2 + j]);
                assert_eq!(out[(start + 170) * 2 + j], cmd[(start + 20) * 2 + j]);
            }
        }
        // The first movement holds the initial pose; the last is never delayed.
        assert_eq!(out[10 * 2], 0.0);
        assert_eq!(out[4 * 200 * 2..], cmd[4 * 200 * 2..]);
    }

    #[test]
    fn a_missed_movement_holds_one_motor_at_its_previous_target() {
        let mut config = CommandConfig::default();
        let mut rng = rand::rngs::StdRng::seed_from_u64(6);
        let cmd = generate_commands(&config, 3, 3, &[0.0; 3], &mut rng);
        // No entry, or zeros: nothing changes and nothing is drawn.
        let mut out = cmd.clone();
        config.missed_movement_probability = vec![0.0, 0.0];
        let (mut a, mut b) = (
            rand::rngs::StdRng::seed_from_u64(7),
            rand::rngs::StdRng::seed_from_u64(7),
        );
        missed_movements(&config, &mut out, &[0.1; 3], &mut a);
        assert_eq!(out, cmd);
        assert_eq!(a.random::<u64>(), b.random::<u64>());
        // Motor 2 misses every movement: it holds the initial pose throughout; motor 1 (no
        // miss) and motor 3 (no entry) follow their commands.
        config.missed_movement_probability = vec![0.0, 1.0];
        missed_movements(&config, &mut out, &[0.1; 3], &mut rng);
        for k in 0..1000 {
            assert_eq!(out[k * 3 + 1], 0.1);
            assert_eq!(out[k * 3], cmd[k * 3]);
            assert_eq!(out[k * 3 + 2], cmd[k * 3 + 2]);
        }
        // At one half, about half the movements (of 20 runs) are missed and the others carried
        // out whole; a missed one holds the target the motor had when it began.
        config.missed_movement_probability = vec![0.5];
        let mut missed = 0;
        for _ in 0..20 {
            let cmd = generate_commands(&config, 3, 3, &[0.0; 3], &mut rng);
            let mut out = cmd.clone();
            missed_movements(&config, &mut out, &[0.0; 3], &mut rng);
            for mv in 0..5 {
                let (start, end) = (mv * 200, mv * 200 + 200);
                let held = if mv == 0 { 0.0 } else { out[(start - 1) * 3] };
                if (start..end).all(|k| out[k * 3] == held) {
                    missed += 1;
                } else {
                    assert!((start..end).all(|k| out[k * 3] == cmd[k * 3]));
                }
            }
        }
        assert!((30..=70).contains(&missed), "{missed} of 100");
    }

    #[test]
    fn random_start_poses_lie_in_the_target_ranges_and_start_the_ramps() {
        let config = CommandConfig {
            random_start: true,
            ..CommandConfig::default()
        };
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        let mut spread = 0.0f64;
        for _ in 0..20 {
            let q0 = start_pose(&config, 5, 4, &mut rng);
            assert_eq!(q0[4], 0.0);
            assert!(q0[0].abs() <= 80f64.to_radians() && q0[1].abs() <= 50f64.to_radians());
            spread = spread.max(q0[0].abs());
            let cmd = generate_commands(&config, 5, 4, &q0, &mut rng);
            for j in 0..4 {
                assert!((cmd[j] - q0[j]).abs() <= 2.72f64.to_radians() + 1e-12);
            }
        }
        assert!(spread > 0.3, "poses are spread out");
        let zero = start_pose(&CommandConfig::default(), 5, 4, &mut rng);
        assert_eq!(zero, vec![0.0; 5]);
    }
}
