//! Simulating labelled trajectories: randomized physics, the group's commands, injected faults,
//! servo quantization and sensor noise.

use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use twinfault_data::{Condition, Trajectory};
use twinfault_robot::{RobotModel, ServoEncoding};

use crate::commands::{delayed_execution, generate_commands, missed_movements, start_pose};
use crate::config::{Onset, RandomizationConfig, StuckMechanism, TwinConfig};
use crate::sim::{ArmSim, SimParams};

/// What to simulate: an id, a condition and the trajectory's own seed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrajectorySpec {
    /// Trajectory id.
    pub id: u32,
    /// Healthy or which fault.
    pub condition: Condition,
    /// The trajectory's seed (see [`trajectory_seed`]).
    pub seed: u64,
}

/// The seed of trajectory `index` under a master seed: a SplitMix64 mix, so that every trajectory
/// has an independent stream whatever the thread count or the order of simulation.
pub fn trajectory_seed(master: u64, index: u64) -> u64 {
    fn mix(mut z: u64) -> u64 {
        z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    mix(master ^ mix(index))
}

/// Specs for `counts` trajectories per condition, in the given order, ids from 0.
pub fn plan(counts: &[(Condition, usize)], master_seed: u64) -> Vec<TrajectorySpec> {
    let mut specs = Vec::new();
    for &(condition, count) in counts {
        for _ in 0..count {
            let id = specs.len() as u32;
            specs.push(TrajectorySpec {
                id,
                condition,
                seed: trajectory_seed(master_seed, u64::from(id)),
            });
        }
    }
    specs
}

/// A uniform draw from `[lo, hi]`, or `lo` (drawing nothing) when the range is empty.
fn draw_in<R: rand::Rng + ?Sized>(rng: &mut R, [lo, hi]: [f64; 2]) -> f64 {
    if hi > lo {
        rng.random_range(lo..=hi)
    } else {
        lo
    }
}

/// The randomized physical parameters of one trajectory (the servos' delay and deadband, where
/// randomized, are drawn separately by [`spread_servo_timing`]).
pub fn randomized_params<R: rand::Rng + ?Sized>(
    robot: &RobotModel,
    config: &TwinConfig,
    rng: &mut R,
) -> SimParams {
    let mut params = SimParams::nominal(
        robot,
        &config.servo,
        config.dt,
        config.solver_iterations,
        config.gravity,
    );
    let r = &config.randomization;
    for servo in &mut params.servos {
        let g = draw_in(rng, r.servo_gain);
        servo.stiffness *= g;
        servo.damping *= g;
        servo.max_torque *= draw_in(rng, r.max_torque);
    }
    for s in &mut params.mass_scale {
        *s = draw_in(rng, r.mass);
    }
    params
}

/// Index of the stream [`spread_servo_timing`] draws from (under the trajectory's seed).
const SERVO_TIMING_STREAM: u64 = 0x5E12_0D1A;

/// Draws each servo's deadband and transport delay from `randomization.deadband_deg` and
/// `randomization.delay_s` where they are set. The draws come from a stream of their own (seeded
/// from `seed`), so the rest of a trajectory — commands, faults, noise — is the same with or
/// without them.
pub fn spread_servo_timing(randomization: &RandomizationConfig, params: &mut SimParams, seed: u64) {
    if randomization.deadband_deg.is_none() && randomization.delay_s.is_none() {
        return;
    }
    let mut rng = StdRng::seed_from_u64(trajectory_seed(seed, SERVO_TIMING_STREAM));
    for servo in &mut params.servos {
        if let Some(range) = randomization.deadband_deg {
            servo.deadband_deg = draw_in(&mut rng, range);
        }
        if let Some(range) = randomization.delay_s {
            servo.delay_s = draw_in(&mut rng, range);
        }
    }
}

/// Simulates one trajectory.
///
/// `n_diagnosed` is the number of leading actuated joints that get random commands and can fail
/// (motors `1..=n_diagnosed`); the others hold `commands.undiagnosed_command`. Conventions: step
/// `k` applies `cmd_k` for one sample time, after which `pos_k` (the servo's report) and `xyz_k`
/// (forward kinematics of the reported angles, plus sensor noise) are read; `t_k = k · dt`.
pub fn simulate(
    robot: &RobotModel,
    config: &TwinConfig,
    n_diagnosed: usize,
    spec: &TrajectorySpec,
) -> Trajectory {
    let n = robot.dof();
    let mut rng = StdRng::seed_from_u64(spec.seed);
    let mut params = randomized_params(robot, config, &mut rng);
    spread_servo_timing(&config.randomization, &mut params, spec.seed);
    let q0 = start_pose(&config.commands, n, n_diagnosed, &mut rng);
    let cmd = generate_commands(&config.commands, n, n_diagnosed, &q0, &mut rng);
    let steps = config.commands.steps();
    let encoding = ServoEncoding::HIWONDER_BUS;
    let fault = &config.faults;

    let onset = match spec.condition {
        Condition::Stuck { .. } => Some(match fault.stuck_onset {
            Onset::Fixed(s) => s,
            Onset::Range([lo, hi]) => rng.random_range(lo..=hi),
        }),
        Condition::SteadyStateError { .. } => Some(0),
        Condition::Healthy => None,
    };
    let motor = spec.condition.motor().map(|m| usize::from(m) - 1);
    // Steady-state error: ±U(lo, hi) servo units per block, added to what the motor receives
    // (the recorded command does not show it, as on the real robot).
    let offsets: Vec<f64> = match spec.condition {
        Condition::SteadyStateError { .. } => {
            let blocks = steps.div_ceil(fault.offset_block);
            (0..blocks)
                .map(|_| {
                    let [lo, hi] = fault.offset_units;
                    let units = if hi > lo {
                        rng.random_range(lo..=hi)
                    } else {
                        lo
                    };
                    let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                    sign * units * encoding.rad_per_unit()
                })
                .collect()
        }
        _ => Vec::new(),
    };

    // What the servos receive: the logged commands, some movements late and some missed by a
    // servo (drawn last, so that datasets without these artifacts are unchanged).
    let mut executed = delayed_execution(&config.commands, &cmd, &q0, config.dt, &mut rng);
    missed_movements(&config.commands, &mut executed, &q0, &mut rng);
    let mut sim = ArmSim::new(robot, &params, &q0);
    let settle = (config.settle_s / config.dt).round() as usize;
    for _ in 0..settle {
        sim.step(&q0);
    }

    let physical_lock = matches!(spec.condition, Condition::Stuck { .. })
        && fault.stuck_mechanism == StuckMechanism::Physical;
    let mut pos = vec![0.0; steps * n];
    let mut applied = vec![0.0; n];
    for k in 0..steps {
        applied.copy_from_slice(&executed[k * n..(k + 1) * n]);
        if let (Some(m), false) = (motor, offsets.is_empty()) {
            applied[m] += offsets[k / fault.offset_block];
        }
        if physical_lock && Some(k) == onset {
            let m = motor.expect("stuck faults name a motor");
            let q = sim.positions()[m];
            sim.lock_joint(m, q);
        }
        sim.step(&applied);
        let q = sim.positions();
        pos[k * n..(k + 1) * n].copy_from_slice(&q);
    }
    // What the logger records: quantized servo readings, sampled and interpolated like the
    // ArmPi's logger when configured so; then the group's post-hoc freeze, which works on the
    // recorded positions.
    let mut pos = crate::sensor::record(&config.noise, &pos, n, config.dt, &mut rng);
    if let (Condition::Stuck { .. }, StuckMechanism::PostHoc, Some(o), Some(m)) =
        (spec.condition, fault.stuck_mechanism, onset, motor)
    {
        let frozen = pos[o * n + m];
        for k in o..steps {
            pos[k * n + m] = frozen;
        }
    }
    let noise = Normal::new(0.0, config.noise.xyz_std).expect("checked: finite, >= 0");
    let xyz = (0..steps)
        .map(|k| {
            let p = robot.end_effector(&pos[k * n..(k + 1) * n]);
            [
                p.x + noise.sample(&mut rng),
                p.y + noise.sample(&mut rng),
                p.z + noise.sample(&mut rng),
            ]
        })
        .collect();
    Trajectory {
        id: spec.id,
        label: spec.condition.id(n_diagnosed),
        fault_motor: spec.condition.motor(),
        fault_onset_s: onset.map(|o| o as f64 * config.dt),
        seed: spec.seed,
        n_joints: n,
        t: (0..steps).map(|k| k as f64 * config.dt).collect(),
        cmd,
        pos,
        xyz,
    }
}

/// Replays given commands (`steps × n_joints`, rad) in the twin with nominal parameters, from rest
/// at `q0`, without noise or quantization; returns the joint angles after each step (same layout).
/// This is how recorded commands of the real robot are compared with the twin.
pub fn replay(robot: &RobotModel, config: &TwinConfig, commands: &[f64], q0: &[f64]) -> Vec<f64> {
    let n = robot.dof();
    let params = SimParams::nominal(
        robot,
        &config.servo,
        config.dt,
        config.solver_iterations,
        config.gravity,
    );
    let mut sim = ArmSim::new(robot, &params, q0);
    let settle = (config.settle_s / config.dt).round() as usize;
    for _ in 0..settle {
        sim.step(q0);
    }
    let mut pos = Vec::with_capacity(commands.len());
    for u in commands.chunks_exact(n) {
        sim.step(u);
        pos.extend(sim.positions());
    }
    pos
}

/// Simulates every spec in parallel (rayon); the result is in spec order and does not depend on
/// the thread count. `progress` is called once per finished trajectory.
pub fn simulate_all(
    robot: &RobotModel,
    config: &TwinConfig,
    n_diagnosed: usize,
    specs: &[TrajectorySpec],
    progress: &(dyn Fn() + Sync),
) -> Vec<Trajectory> {
    specs
        .par_iter()
        .map(|spec| {
            let t = simulate(robot, config, n_diagnosed, spec);
            progress();
            t
        })
        .collect()
}
