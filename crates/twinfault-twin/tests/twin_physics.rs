//! Physics of the ArmPi twin: forward kinematics agrees with rapier's link poses, a healthy joint
//! settles on a held command, a stuck joint stays locked while the others keep tracking, the
//! steady-state-error offsets stay in their configured band, and the servo's transport delay and
//! deadband: a delayed servo is the undelayed one fed the same commands later, a deadband ends a
//! move short of its target and holds there, the servo memory carries both across a state reset,
//! and drawing them per trajectory changes nothing else.

use std::path::Path;

use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use twinfault_data::Condition;
use twinfault_robot::{ChainSpec, RobotModel, ServoEncoding};
use twinfault_twin::{
    ArmSim, JointState, ServoConfig, SimParams, TrajectorySpec, TwinConfig, simulate,
};

const URDF: &str = include_str!("../../../robots/armpi_fpv/armpi_fpv.urdf");

fn armpi() -> RobotModel {
    let spec = ChainSpec {
        actuated: (1..=5).map(|j| format!("joint{j}")).collect(),
        end_effector: "gripper_base".into(),
    };
    RobotModel::from_urdf_str(URDF, Path::new("armpi_fpv.urdf"), &spec).unwrap()
}

fn nominal(robot: &RobotModel) -> SimParams {
    let c = TwinConfig::default();
    SimParams::nominal(robot, &c.servo, c.dt, c.solver_iterations, c.gravity)
}

#[test]
fn forward_kinematics_agrees_with_rapier_link_poses() {
    let robot = armpi();
    let mut rng = StdRng::seed_from_u64(11);
    let mut sim = ArmSim::new(&robot, &nominal(&robot), &[0.0; 5]);
    for _ in 0..20 {
        let q: Vec<f64> = robot
            .joints
            .iter()
            .map(|j| rng.random_range(-0.9 * j.upper.min(2.0)..0.9 * j.upper.min(2.0)))
            .collect();
        sim.set_state(&JointState {
            q: q.clone(),
            qd: vec![0.0; 5],
        });
        let read = sim.positions();
        for (a, b) in read.iter().zip(&q) {
            assert!((a - b).abs() < 1e-5, "{read:?} vs {q:?}");
        }
        let poses = sim.body_poses();
        let ee = (poses[4] * robot.end_effector_offset).translation.vector;
        let fk = robot.end_effector(&read);
        assert!(
            (ee - fk).norm() < 1e-5,
            "rapier {ee:?} vs FK {fk:?} at {q:?}"
        );
        let fk_bodies = robot.body_poses(&read);
        for (rb, fk) in poses.iter().zip(&fk_bodies[1..]) {
            assert!((rb.translation.vector - fk.translation.vector).norm() < 1e-5);
        }
    }
}

#[test]
fn healthy_joints_settle_on_a_held_command() {
    let robot = armpi();
    let mut sim = ArmSim::new(&robot, &nominal(&robot), &[0.0; 5]);
    let target = [0.8, -0.6, 0.7, -0.5, 0.0];
    // 1.5 s of holding the command: every joint ends within 0.5° (gravity sag included) and at
    // rest (it moves less than 1e-4 rad over the last 0.1 s).
    for _ in 0..140 {
        sim.step(&target);
    }
    let before = sim.positions();
    for _ in 0..10 {
        sim.step(&target);
    }
    let after = sim.positions();
    for i in 0..5 {
        assert!(
            (after[i] - target[i]).abs() < 0.5f64.to_radians(),
            "joint {i}: {after:?}"
        );
        assert!(
            (after[i] - before[i]).abs() < 1e-4,
            "joint {i} still moving: {before:?} -> {after:?}"
        );
    }
    // The response reaches 90 % of a 0.5 rad step within 0.3 s (a few tenths, like a bus servo).
    let mut sim = ArmSim::new(&robot, &nominal(&robot), &[0.0; 5]);
    let mut reached = None;
    for k in 0..100 {
        sim.step(&[0.5, 0.0, 0.0, 0.0, 0.0]);
        if reached.is_none() && sim.positions()[0] > 0.45 {
            reached = Some(k + 1);
        }
    }
    let reached = reached.expect("joint 1 reaches 90 % of its step");
    assert!((5..=30).contains(&reached), "90 % after {reached} samples");
}

#[test]
fn stuck_joint_stays_locked_while_others_track() {
    let robot = armpi();
    let mut config = TwinConfig::default();
    config.noise.xyz_std = 0.0;
    config.noise.quantize = false;
    for motor in 1..=4u8 {
        let spec = TrajectorySpec {
            id: 0,
            condition: Condition::Stuck { motor },
            seed: 40 + u64::from(motor),
        };
        let tr = simulate(&robot, &config, 4, &spec);
        let m = usize::from(motor) - 1;
        let onset = 50;
        let locked = tr.pos_at(onset - 1)[m];
        let mut cmd_span = 0.0f64;
        for k in onset..tr.steps() {
            assert!(
                (tr.pos_at(k)[m] - locked).abs() < 1e-3,
                "motor {motor} moved at step {k}"
            );
            cmd_span = cmd_span.max((tr.cmd_at(k)[m] - tr.cmd_at(onset)[m]).abs());
        }
        assert!(
            cmd_span > 0.2,
            "the command of motor {motor} moves by {cmd_span} rad"
        );
        // The other diagnosed joints keep tracking: within 3° of the command at each movement's end.
        for j in (0..4).filter(|&j| j != m) {
            for mv in 0..5 {
                let k = mv * 200 + 199;
                let err = (tr.pos_at(k)[j] - tr.cmd_at(k)[j]).abs();
                assert!(
                    err < 3f64.to_radians(),
                    "motor {} off by {err} rad at {k}",
                    j + 1
                );
            }
        }
    }
}

#[test]
fn a_locked_joint_is_locked_in_the_physics_not_only_in_the_report() {
    let robot = armpi();
    let mut sim = ArmSim::new(&robot, &nominal(&robot), &[0.0; 5]);
    for _ in 0..30 {
        sim.step(&[0.4, 0.3, -0.2, 0.1, 0.0]);
    }
    let lock = sim.positions()[1];
    sim.lock_joint(1, lock);
    let mut moved = 0.0f64;
    for k in 0..200 {
        let c = (k as f64 * 0.03).sin();
        sim.step(&[c, -c, 0.8 * c, 0.5 * c, 0.0]);
        let q = sim.positions();
        moved = moved.max((q[0] - 0.4).abs());
        // Link 2's world pose (from rapier) is that of joint 2 at the lock angle.
        let mut at = q.clone();
        at[1] = lock;
        let fk = robot.body_poses(&at);
        let rb = sim.body_poses();
        assert!((rb[1].translation.vector - fk[2].translation.vector).norm() < 1e-5);
        assert!(rb[1].rotation.angle_to(&fk[2].rotation) < 1e-3, "step {k}");
        assert!((rb[4].translation.vector - fk[5].translation.vector).norm() < 1e-5);
    }
    assert!(moved > 0.3, "the free joints move ({moved} rad)");
    sim.unlock_joint(1);
    for _ in 0..100 {
        sim.step(&[0.0, 0.2, 0.0, 0.0, 0.0]);
    }
    assert!(
        (sim.positions()[1] - 0.2).abs() < 0.5f64.to_radians(),
        "unlocked joint tracks again"
    );
}

/// A new twin stands at its initial angles, and locking a joint leaves the others where they
/// are: rapier fixes a new multibody's root only at its first step, and states written before
/// that once went to the root's coordinates (every free joint at 0, a jolt of the whole arm).
#[test]
fn a_new_or_rebuilt_twin_keeps_its_joint_angles() {
    let robot = armpi();
    let q0 = [0.3, -0.4, 0.5, 0.2, 0.0];
    let sim = ArmSim::new(&robot, &nominal(&robot), &q0);
    for (q, want) in sim.positions().iter().zip(q0) {
        assert!(
            (q - want).abs() < 1e-6,
            "{:?} against {q0:?}",
            sim.positions()
        );
    }
    let target = [0.6, 0.5, -0.5, 0.6, 0.0];
    for m in 0..4 {
        let mut locked = ArmSim::new(&robot, &nominal(&robot), &q0);
        for _ in 0..25 {
            locked.step(&target);
        }
        let before = locked.positions();
        locked.lock_joint(m, before[m]);
        let after = locked.positions();
        for (j, (a, b)) in after.iter().zip(&before).enumerate() {
            assert!((a - b).abs() < 1e-6, "lock {m}: joint {j} {b} -> {a}");
        }
        locked.step(&target);
        let moved = (robot.end_effector(&locked.positions()) - robot.end_effector(&before)).norm();
        assert!(
            moved < 0.005,
            "lock {m}: the end effector moved {moved} m in one step"
        );
    }
}

#[test]
fn steady_state_error_offsets_are_within_the_configured_band() {
    let robot = armpi();
    let mut config = TwinConfig::default();
    config.noise.quantize = false;
    config.randomization.servo_gain = [1.0, 1.0];
    let unit = ServoEncoding::HIWONDER_BUS.rad_per_unit();
    let mut seen_positive = false;
    let mut seen_negative = false;
    for seed in 0..4 {
        let spec = TrajectorySpec {
            id: 0,
            condition: Condition::SteadyStateError { motor: 3 },
            seed,
        };
        let tr = simulate(&robot, &config, 4, &spec);
        for block in 0..5 {
            // At the block's end the servo has settled on command + offset.
            let k = block * 200 + 199;
            let gap = (tr.pos_at(k)[2] - tr.cmd_at(k)[2]) / unit;
            assert!(
                gap.abs() >= 10.0 - 1.5 && gap.abs() <= 50.0 + 1.5,
                "block {block}: {gap} units"
            );
            seen_positive |= gap > 0.0;
            seen_negative |= gap < 0.0;
            // The healthy motors do not show such an offset.
            let healthy = (tr.pos_at(k)[0] - tr.cmd_at(k)[0]) / unit;
            assert!(healthy.abs() < 3.0, "motor 1 off by {healthy} units");
        }
    }
    assert!(seen_positive && seen_negative);
}

#[test]
fn post_hoc_freeze_reproduces_the_groups_protocol() {
    let robot = armpi();
    let mut config = TwinConfig::default();
    config.faults.stuck_mechanism = twinfault_twin::StuckMechanism::PostHoc;
    config.noise.xyz_std = 0.0;
    let healthy = simulate(
        &robot,
        &config,
        4,
        &TrajectorySpec {
            id: 0,
            condition: Condition::Healthy,
            seed: 5,
        },
    );
    let stuck = simulate(
        &robot,
        &config,
        4,
        &TrajectorySpec {
            id: 0,
            condition: Condition::Stuck { motor: 2 },
            seed: 5,
        },
    );
    // Same seed: the physics is identical; only motor 2's record freezes from sample 50.
    assert_eq!(healthy.cmd, stuck.cmd);
    for k in 0..1000 {
        for j in 0..5 {
            let expected = if j == 1 && k >= 50 {
                healthy.pos_at(50)[1]
            } else {
                healthy.pos_at(k)[j]
            };
            assert_eq!(stuck.pos_at(k)[j], expected);
        }
        let fk = robot.end_effector(stuck.pos_at(k));
        assert!((fk.x - stuck.xyz[k][0]).abs() < 1e-12);
    }
    assert_eq!(stuck.fault_onset_s, Some(0.5));
}

#[test]
fn same_seed_gives_the_same_bits_at_one_and_two_threads() {
    let robot = armpi();
    let config = TwinConfig::default();
    let counts = [
        (Condition::Healthy, 2),
        (Condition::Stuck { motor: 3 }, 2),
        (Condition::SteadyStateError { motor: 1 }, 2),
    ];
    let specs = twinfault_twin::plan(&counts, 99);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| twinfault_twin::simulate_all(&robot, &config, 4, &specs, &|| {}))
    };
    let (a, b) = (run(1), run(2));
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(bits(&x.pos), bits(&y.pos));
        assert_eq!(bits(&x.cmd), bits(&y.cmd));
        assert_eq!(bits(x.xyz.as_flattened()), bits(y.xyz.as_flattened()));
        assert_eq!(x.seed, y.seed);
    }
    // Different trajectories do differ.
    assert_ne!(bits(&a[0].cmd), bits(&a[1].cmd));
}

fn params(robot: &RobotModel, servo: ServoConfig) -> SimParams {
    let c = TwinConfig::default();
    SimParams::nominal(robot, &servo, c.dt, c.solver_iterations, c.gravity)
}

/// Commands: a ramp of every diagnosed joint to a target over 0.4 s, then a hold.
fn ramp_and_hold(steps: usize) -> Vec<Vec<f64>> {
    let target = [0.6, -0.4, 0.5, -0.7, 0.0];
    (0..steps)
        .map(|k| {
            let s = (k as f64 / 40.0).min(1.0);
            target.iter().map(|t| t * s).collect()
        })
        .collect()
}

fn run(sim: &mut ArmSim, commands: &[Vec<f64>]) -> Vec<Vec<f64>> {
    commands
        .iter()
        .map(|u| {
            sim.step(u);
            sim.positions()
        })
        .collect()
}

#[test]
fn a_delayed_servo_is_the_undelayed_one_fed_the_commands_later() {
    let robot = armpi();
    let q0 = [0.0; 5];
    let commands = ramp_and_hold(150);
    let delay = 4;
    let delayed = ServoConfig {
        delay_s: delay as f64 * 0.01,
        ..ServoConfig::default()
    };
    let mut late = ArmSim::new(&robot, &params(&robot, delayed), &q0);
    let got = run(&mut late, &commands);

    let mut shifted = vec![q0.to_vec(); delay];
    shifted.extend_from_slice(&commands[..commands.len() - delay]);
    let mut plain = ArmSim::new(&robot, &params(&robot, ServoConfig::default()), &q0);
    let want = run(&mut plain, &shifted);
    assert_eq!(got, want, "the delay must be a pure shift of the commands");

    let mut plain = ArmSim::new(&robot, &params(&robot, ServoConfig::default()), &q0);
    let undelayed = run(&mut plain, &commands);
    let lag = (undelayed[30][0] - got[30][0]).abs();
    assert!(lag > 0.01, "a 40 ms delay must show mid-ramp: {lag} rad");
}

#[test]
fn a_deadband_ends_a_move_short_of_its_target_and_holds_there() {
    let robot = armpi();
    let q0 = [0.0; 5];
    let commands = ramp_and_hold(250);
    let end = commands.last().unwrap().clone();
    let band = 1.0_f64;
    let with_band = ServoConfig {
        deadband_deg: band,
        ..ServoConfig::default()
    };
    let mut sim = ArmSim::new(&robot, &params(&robot, with_band), &q0);
    let got = run(&mut sim, &commands);
    let mut plain = ArmSim::new(&robot, &params(&robot, ServoConfig::default()), &q0);
    let free = run(&mut plain, &commands);
    for j in 0..4 {
        // Without a band a joint ends at the target, up to its sag under gravity.
        let sag = (free[249][j] - end[j]).to_degrees();
        assert!(
            sag.abs() < 0.5,
            "joint {j}: without a band it ends {sag}° away"
        );
        // With it, short of where it would end (the joint approached from 0), within the band,
        // and held still.
        let short = (got[249][j] - free[249][j]).to_degrees() * end[j].signum();
        assert!(
            (-band - 0.1..-0.2).contains(&short),
            "joint {j}: ended {short}° from the band-free end, not 0.2–{band}° short of it"
        );
        let drift = (got[249][j] - got[200][j]).to_degrees().abs();
        assert!(drift < 0.05, "joint {j}: drifted {drift}° while held");
    }
}

#[test]
fn the_servo_memory_carries_the_delay_and_the_hold_across_a_state_reset() {
    let robot = armpi();
    let q0 = [0.0; 5];
    let servo = ServoConfig {
        delay_s: 0.05,
        deadband_deg: 0.5,
        ..ServoConfig::default()
    };
    let p = params(&robot, servo);
    // A second move is sent from step 60 on; at the snapshot (step 64) the first move's end is
    // still held in the deadband and the second one's first commands are in transit.
    let mut commands = ramp_and_hold(60);
    commands.extend((1..=60).map(|k| {
        let s = (k as f64 / 10.0).min(1.0);
        [0.6 - 0.5 * s, -0.4 + 0.3 * s, 0.5, -0.7 + 0.4 * s, 0.0].to_vec()
    }));
    let mut sim = ArmSim::new(&robot, &p, &q0);
    run(&mut sim, &commands[..64]);
    let state = sim.state();
    let memory = sim.servo_memory().clone();
    assert!(memory.pending.iter().all(|p| p.len() == 5));
    assert!(
        memory.hold[..4].iter().all(Option::is_some),
        "the first move's end is held: {memory:?}"
    );
    let rest = run(&mut sim, &commands[64..]);

    // A fresh twin put into the same state and memory continues the same way (up to rapier's
    // warm start, which does not carry over).
    let mut restored = ArmSim::new(&robot, &p, &q0);
    restored.set_state(&state);
    restored.set_servo_memory(&memory);
    let again = run(&mut restored, &commands[64..]);
    // Without the memory the commands in transit are lost: the servo restarts from rest.
    let mut forgetful = ArmSim::new(&robot, &p, &q0);
    forgetful.set_state(&JointState {
        q: state.q.clone(),
        qd: state.qd.clone(),
    });
    let lost = run(&mut forgetful, &commands[64..]);
    let gap = |a: &[Vec<f64>], b: &[Vec<f64>]| {
        a.iter()
            .zip(b)
            .flat_map(|(x, y)| x.iter().zip(y).map(|(u, v)| (u - v).abs()))
            .fold(0.0, f64::max)
    };
    assert!(gap(&rest, &again) < 1e-3, "{}", gap(&rest, &again));
    assert!(gap(&rest, &lost) > 1e-2, "{}", gap(&rest, &lost));
}

#[test]
fn drawing_the_servo_timing_per_trajectory_changes_nothing_else() {
    let robot = armpi();
    let spec = TrajectorySpec {
        id: 3,
        condition: Condition::Healthy,
        seed: 77,
    };
    let base = TwinConfig::default();
    let plain = simulate(&robot, &base, 4, &spec);
    // Delays drawn from [0, 4 ms] all round to 0 samples: the draws happen, but change nothing
    // physical, so the trajectory must be the same, bit for bit.
    let mut zero = base.clone();
    zero.randomization.deadband_deg = Some([0.0, 0.0]);
    zero.randomization.delay_s = Some([0.0, 0.004]);
    assert_eq!(simulate(&robot, &zero, 4, &spec), plain);
    // Real ranges change the physics, not the commands.
    let mut spread = base;
    spread.randomization.deadband_deg = Some([0.2, 0.8]);
    spread.randomization.delay_s = Some([0.02, 0.06]);
    let other = simulate(&robot, &spread, 4, &spec);
    assert_eq!(other.cmd, plain.cmd);
    assert_ne!(other.pos, plain.pos);
}

#[test]
fn a_set_state_does_not_remember_what_the_twin_ran_before() {
    // The physics-twin bank sets the state before every transition; the step after it must
    // not depend on the twin's history (which trajectory, which observer ran before).
    let robot = armpi();
    let state = JointState {
        q: vec![0.3137, -0.7211, 1.0493, 0.2217, 0.0],
        qd: vec![0.05, -0.1, 0.2, 0.0, 0.0],
    };
    let command = [0.35, -0.7, 1.1, 0.25, 0.0];
    let step_from = |history: &[Vec<f64>]| {
        let mut sim = ArmSim::new(&robot, &nominal(&robot), &[0.0; 5]);
        for c in history {
            sim.step(c);
        }
        sim.set_state(&state);
        sim.step(&command);
        sim.state()
    };
    let fresh = step_from(&[]);
    for history in [ramp_and_hold(37), vec![vec![-1.2, 0.4, -0.9, 1.3, 0.0]; 25]] {
        let after = step_from(&history);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&after.q), bits(&fresh.q));
        assert_eq!(bits(&after.qd), bits(&fresh.qd));
    }
}
