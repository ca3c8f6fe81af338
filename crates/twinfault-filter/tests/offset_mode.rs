//! Offset observers (`Mode::OffsetAugmented`): on the toy servo arm, a joint that tracks its
//! command plus a constant unknown offset (a steady-state error) is named by the offset observer
//! of that joint (with a clear margin over the nominal observer), healthy arms by the nominal one.

mod common;

use common::{ServoArm, randn, rng};
use rand::RngExt;
use twinfault_filter::{
    AugmentedConfig, BankConfig, Covariance, DecisionRule, Diagnosis, EkfConfig, JacobianConfig,
    Mode, ObserverBank, OffsetGate, OffsetRestart, ScoreConfig, fit_healthy_variance,
};

const STEPS: usize = 300;
const SIGMA_V: f64 = 0.005;

fn simulate(seed: u64, offset: Option<(usize, f64)>) -> (Vec<f64>, Vec<[f64; 3]>, Vec<[f64; 2]>) {
    let mut g = rng(seed);
    let arm = ServoArm::new(true);
    let centre: Vec<f64> = (0..3).map(|_| g.random_range(-0.5..0.5)).collect();
    let amp: Vec<f64> = (0..3).map(|_| g.random_range(0.2..0.4)).collect();
    let freq: Vec<f64> = (0..3).map(|_| g.random_range(0.3..1.0)).collect();
    let command = |k: usize| -> [f64; 3] {
        let t = k as f64 * 0.01;
        let mut u = [0.0; 3];
        for j in 0..3 {
            u[j] = centre[j] + amp[j] * (std::f64::consts::TAU * freq[j] * t).sin();
        }
        u
    };
    let mut q = command(0);
    let x0 = q.to_vec();
    let (mut us, mut zs) = (Vec::new(), Vec::new());
    for k in 0..STEPS {
        let u = command(k);
        for j in 0..3 {
            let target = u[j] + offset.filter(|&(i, _)| i == j).map_or(0.0, |(_, o)| o);
            q[j] += arm.a * (target - q[j]);
        }
        let p = arm.end_point(&q);
        zs.push([
            p[0] + SIGMA_V * randn(&mut g),
            p[1] + SIGMA_V * randn(&mut g),
        ]);
        us.push(u);
    }
    (x0, us, zs)
}

#[test]
fn offset_observer_names_the_joint_with_a_steady_state_error() {
    let mut modes = vec![Mode::Nominal];
    modes.extend((0..3).map(|input| Mode::OffsetAugmented { input }));
    let config = BankConfig {
        ekf: EkfConfig {
            process_noise: Covariance::Isotropic(1e-8),
            measurement_noise: Covariance::Isotropic(SIGMA_V * SIGMA_V),
            initial_covariance: Covariance::Isotropic(1e-4),
            jacobian: JacobianConfig::default(),
        },
        modes,
        decision: DecisionRule::ArgminAll,
        ..BankConfig::default()
    };
    let mut bank = ObserverBank::new(ServoArm::new(true), &config).unwrap();
    let mut correct = 0;
    let mut total = 0;
    for seed in 0..12u64 {
        for fault in [None, Some(0), Some(1), Some(2)] {
            let sign = if seed % 2 == 0 { 1.0 } else { -1.0 };
            let (x0, u, z) = simulate(seed, fault.map(|j| (j, sign * 0.15)));
            let d = bank.diagnose(&x0, &u, &z).unwrap();
            let expected = match fault {
                None => Mode::Nominal,
                Some(input) => Mode::OffsetAugmented { input },
            };
            total += 1;
            if d.predicted_mode() == Some(expected) {
                correct += 1;
            }
            if let Some(j) = fault {
                // The faulty joint's offset observer explains the data far better than nominal.
                assert!(
                    d.score[j + 1] < 0.7 * d.score[0],
                    "seed {seed} joint {j}: {:?}",
                    d.score
                );
            }
        }
    }
    assert!(correct >= total * 95 / 100, "{correct}/{total}");
}

/// Five movements of 100 steps (a 30-step ramp to a random target, then a plateau); with a fault,
/// joint `j` receives a fresh offset `±U(0.05, 0.2)` with every movement, as a servo with a
/// steady-state error does.
fn simulate_movements(
    seed: u64,
    faulty: Option<usize>,
) -> (Vec<f64>, Vec<[f64; 3]>, Vec<[f64; 2]>) {
    simulate_scattered_movements(seed, faulty, 0.0)
}

/// As [`simulate_movements`], and every joint also ends each movement off its command by
/// `±U(0, scatter)` (drawn only when `scatter > 0`): a healthy servo's end error that no
/// observer models.
fn simulate_scattered_movements(
    seed: u64,
    faulty: Option<usize>,
    scatter: f64,
) -> (Vec<f64>, Vec<[f64; 3]>, Vec<[f64; 2]>) {
    simulate_servos(seed, faulty, scatter, 1.0)
}

/// As [`simulate_scattered_movements`], the servos `speed` times as fast as the observers'
/// model has them (a slower servo lags further behind a ramp: a mismatch while the arm moves
/// that is gone once it is at rest).
fn simulate_servos(
    seed: u64,
    faulty: Option<usize>,
    scatter: f64,
    speed: f64,
) -> (Vec<f64>, Vec<[f64; 3]>, Vec<[f64; 2]>) {
    let mut g = rng(1000 + seed);
    let arm = ServoArm::new(true);
    let mut q: [f64; 3] = std::array::from_fn(|_| g.random_range(-0.3..0.3));
    let x0 = q.to_vec();
    let mut start = q;
    let (mut us, mut zs) = (Vec::new(), Vec::new());
    for _ in 0..5 {
        let target: [f64; 3] = std::array::from_fn(|_| g.random_range(-0.6..0.6));
        let magnitude: f64 = g.random_range(0.05..0.2);
        let offset = if g.random_bool(0.5) {
            magnitude
        } else {
            -magnitude
        };
        let end_error: [f64; 3] = if scatter > 0.0 {
            std::array::from_fn(|_| g.random_range(-scatter..scatter))
        } else {
            [0.0; 3]
        };
        for k in 0..100 {
            let a = ((k + 1) as f64 / 30.0).min(1.0);
            let u: [f64; 3] = std::array::from_fn(|j| start[j] + a * (target[j] - start[j]));
            for j in 0..3 {
                let fault = if faulty == Some(j) { offset } else { 0.0 };
                let received = u[j] + fault + end_error[j];
                q[j] += arm.a * speed * (received - q[j]);
            }
            let p = arm.end_point(&q);
            zs.push([
                p[0] + SIGMA_V * randn(&mut g),
                p[1] + SIGMA_V * randn(&mut g),
            ]);
            us.push(u);
        }
        start = target;
    }
    (x0, us, zs)
}

/// Nominal and one offset observer per joint of the toy arm, decided by the lowest score, with
/// `augmented`'s restart and gate and an initial offset variance of 0.015 (the movements'
/// mean square offset, about 0.12²).
fn movement_bank(augmented: AugmentedConfig) -> BankConfig {
    let mut modes = vec![Mode::Nominal];
    modes.extend((0..3).map(|input| Mode::OffsetAugmented { input }));
    BankConfig {
        ekf: EkfConfig {
            process_noise: Covariance::Isotropic(1e-8),
            measurement_noise: Covariance::Isotropic(SIGMA_V * SIGMA_V),
            initial_covariance: Covariance::Isotropic(1e-4),
            jacobian: JacobianConfig::default(),
        },
        modes,
        augmented: AugmentedConfig {
            offset_initial_variance: 0.015,
            ..augmented
        },
        decision: DecisionRule::ArgminAll,
        ..BankConfig::default()
    }
}

/// With `offset_restart = "movement"` the offset observer starts its offset afresh with every
/// movement, so an offset redrawn at each command (random sign) is tracked: the faulty joint's
/// observer's residual RMSE falls well below the nominal one's — by a factor e^0.3 more than
/// with the random-walk offset (measured: ln ratio 2.80 against 2.36) — and the argmin names
/// the joint (and healthy arms as healthy) at least as often.
#[test]
fn an_offset_redrawn_with_every_movement_is_followed_by_a_restarting_observer() {
    let config = |restart: OffsetRestart| {
        movement_bank(AugmentedConfig {
            offset_restart: restart,
            ..AugmentedConfig::default()
        })
    };
    let mut results = Vec::new();
    for restart in [OffsetRestart::Never, OffsetRestart::Movement] {
        let mut bank = ObserverBank::new(ServoArm::new(true), &config(restart)).unwrap();
        let (mut correct, mut gain) = (0, 0.0);
        for seed in 0..10u64 {
            for fault in [None, Some(0), Some(1), Some(2)] {
                let (x0, u, z) = simulate_movements(seed, fault);
                let d = bank.diagnose(&x0, &u, &z).unwrap();
                let expected = fault.map_or(Mode::Nominal, |input| Mode::OffsetAugmented { input });
                correct += usize::from(d.predicted_mode() == Some(expected));
                if let Some(j) = fault {
                    gain += (d.rmse[0] / d.rmse[j + 1]).ln();
                }
            }
        }
        results.push((correct, gain / 30.0));
    }
    let [(never_correct, never_gain), (restart_correct, restart_gain)] = results[..] else {
        unreachable!()
    };
    assert!(
        restart_gain > never_gain + 0.3,
        "mean ln(RMSE nominal / RMSE faulty joint's observer): restart {restart_gain:.3}, never {never_gain:.3}"
    );
    assert!(
        restart_correct >= never_correct && restart_correct >= 36,
        "correct of 40: restart {restart_correct}, never {never_correct}"
    );
}

/// Healthy joints that end every movement up to 0.02 off their command (an end error no
/// observer models) look like a steady-state error to the lowest score (0 of 10 healthy runs
/// called healthy); the movement gate with the fault's magnitude (`±U(0.05, 0.2)`) keeps most
/// of them healthy (measured: 6 of 10; the distal joint's offset observer, which moves the end
/// point least, absorbs the other joints' end errors as a larger offset and passes in the
/// others), and still names the faulty joint, whose every movement shows the fault. A gated
/// observer scores `+inf` exactly when its evidence is not positive, and re-scoring the
/// diagnosis (`scores_with`) applies the same gate.
#[test]
fn the_movement_gate_keeps_a_scattering_healthy_servo_healthy() {
    let config = |gate: Option<OffsetGate>| {
        movement_bank(AugmentedConfig {
            offset_restart: OffsetRestart::Movement,
            offset_gate: gate,
            ..AugmentedConfig::default()
        })
    };
    let gate = OffsetGate {
        magnitude: [0.05, 0.2],
        clip: 5.0,
        healthy_variance: Vec::new(),
    };
    let mut counts = Vec::new();
    for g in [None, Some(gate)] {
        let gated = g.is_some();
        let mut bank = ObserverBank::new(ServoArm::new(true), &config(g)).unwrap();
        let sim = |seed, fault| simulate_scattered_movements(seed, fault, 0.02);
        counts.push(tally(&mut bank, sim, |fault, d| {
            if gated {
                assert_eq!(d.offset_evidence.len(), 4);
                assert_eq!(d.offset_evidence[0], None);
                for i in 1..4 {
                    let e = d.offset_evidence[i].unwrap();
                    assert_eq!(d.score[i].is_infinite(), e <= 0.0, "{e} {:?}", d.score);
                }
                if let Some(j) = fault {
                    assert!(
                        d.offset_evidence[j + 1].unwrap() > 0.0,
                        "{:?}",
                        d.offset_evidence
                    );
                }
                let rescored = d.scores_with(&ScoreConfig::default()).unwrap();
                assert_eq!(rescored, d.score);
            } else {
                assert!(d.offset_evidence.is_empty());
            }
        }));
    }
    assert_gain("gated against plain", counts[1], counts[0], [0, 5, 27]);
}

/// Runs `bank` on 10 seeds of a healthy arm and of each joint faulty (`simulate(seed, fault)`),
/// hands each diagnosis to `check`, and counts the runs named right: `(healthy of 10, faulty of
/// 30)`.
fn tally(
    bank: &mut ObserverBank<ServoArm>,
    simulate: impl Fn(u64, Option<usize>) -> (Vec<f64>, Vec<[f64; 3]>, Vec<[f64; 2]>),
    mut check: impl FnMut(Option<usize>, &Diagnosis),
) -> (usize, usize) {
    let (mut healthy, mut faulty) = (0, 0);
    for seed in 0..10u64 {
        for fault in [None, Some(0), Some(1), Some(2)] {
            let (x0, u, z) = simulate(seed, fault);
            let d = bank.diagnose(&x0, &u, &z).unwrap();
            let expected = fault.map_or(Mode::Nominal, |input| Mode::OffsetAugmented { input });
            let right = usize::from(d.predicted_mode() == Some(expected));
            match fault {
                None => healthy += right,
                Some(_) => faulty += right,
            }
            check(fault, &d);
        }
    }
    (healthy, faulty)
}

/// The gate's healthy spread, fitted on other healthy runs (`fit_healthy_variance` on the
/// movements the gated bank records), keeps healthy the runs of the test above that the gate
/// alone gives to the distal joint, and still names every faulty joint; re-judging a plain
/// gated bank's diagnoses under the fitted gate (`regate`) gives, bit for bit, the evidence and
/// scores of a bank run with it.
#[test]
fn the_gates_healthy_spread_keeps_the_distal_joint_from_absorbing_end_errors() {
    let config = |gate: OffsetGate| {
        movement_bank(AugmentedConfig {
            offset_restart: OffsetRestart::Movement,
            offset_gate: Some(gate),
            ..AugmentedConfig::default()
        })
    };
    let plain = OffsetGate {
        magnitude: [0.05, 0.2],
        clip: 5.0,
        healthy_variance: Vec::new(),
    };
    let mut bank = ObserverBank::new(ServoArm::new(true), &config(plain.clone())).unwrap();
    let mut movements = vec![Vec::new(); 3];
    for seed in 100..120u64 {
        let (x0, u, z) = simulate_scattered_movements(seed, None, 0.02);
        let d = bank.diagnose(&x0, &u, &z).unwrap();
        assert_eq!(d.offset_movements.len(), 4);
        assert!(d.offset_movements[0].is_empty());
        for (all, moves) in movements.iter_mut().zip(&d.offset_movements[1..]) {
            assert!(!moves.is_empty());
            all.extend(moves.iter().copied());
        }
    }
    let healthy_variance: Vec<f64> = movements.iter().map(|m| fit_healthy_variance(m)).collect();
    // Measured sd 0.010, 0.018, 0.046: the first joint's own scatter (±0.02 uniform, sd 0.0115),
    // and the distal joint's offset observer sees the other joints' end errors as well.
    assert!(
        (healthy_variance[0].sqrt() - 0.0115).abs() < 0.005,
        "{healthy_variance:?}"
    );
    assert!(
        healthy_variance[2] > 2.0 * healthy_variance[0].max(healthy_variance[1]),
        "{healthy_variance:?}"
    );
    let fitted = OffsetGate {
        healthy_variance,
        ..plain.clone()
    };
    let mut fitted_bank = ObserverBank::new(ServoArm::new(true), &config(fitted.clone())).unwrap();
    let (mut counts, mut plain_counts) = ([0; 2], [0; 2]);
    for seed in 0..10u64 {
        for fault in [None, Some(0), Some(1), Some(2)] {
            let (x0, u, z) = simulate_scattered_movements(seed, fault, 0.02);
            let d = fitted_bank.diagnose(&x0, &u, &z).unwrap();
            let mut p = bank.diagnose(&x0, &u, &z).unwrap();
            let expected = fault.map_or(Mode::Nominal, |input| Mode::OffsetAugmented { input });
            let which = usize::from(fault.is_some());
            counts[which] += usize::from(d.predicted_mode() == Some(expected));
            plain_counts[which] += usize::from(p.predicted_mode() == Some(expected));
            p.regate(&fitted);
            assert_eq!(p.offset_evidence, d.offset_evidence);
            assert_eq!(p.scores_with(&ScoreConfig::default()).unwrap(), d.score);
        }
    }
    // Measured: healthy 10 of 10 (6 with the gate alone), faulty 30 of 30 (30).
    let ([healthy, faulty], [plain_healthy, plain_faulty]) = (counts, plain_counts);
    assert_gain(
        "with the spread against the gate alone",
        (healthy, faulty),
        (plain_healthy, plain_faulty),
        [9, 3, 29],
    );
}

/// Healthy and faulty runs named right, `(of 10, of 30)`, by a variant and by what it is
/// compared with: the variant names at least `at_least[0]` healthy runs and `at_least[1]` more
/// than the other, at least `at_least[2]` faulty runs and at most one fewer than the other.
fn assert_gain(what: &str, new: (usize, usize), old: (usize, usize), at_least: [usize; 3]) {
    let [healthy, gain, faulty] = at_least;
    assert!(
        new.0 >= healthy && new.0 >= old.0 + gain,
        "healthy of 10, {what}: {} against {}",
        new.0,
        old.0
    );
    assert!(
        new.1 >= faulty && new.1 + 1 >= old.1,
        "faulty of 30, {what}: {} against {}",
        new.1,
        old.1
    );
}

/// Servos 0.4 times as fast as the observers' model lag further behind every ramp, which the
/// offset observers take for an offset; judged over the whole movement the gate lets them
/// through and healthy runs are called faulty (measured: 2 of 10 healthy). Read from the step at
/// which the command has rested 20 steps (`offset_settle_steps`), where the slow servo has
/// caught up and the model is right again, the healthy runs stay healthy (10 of 10); the faulty
/// runs, which the slower servo also makes harder to tell apart by their residuals, are named
/// as often as before (18 of 30 either way).
#[test]
fn the_gate_reading_the_settled_movement_ignores_a_slower_servo_than_the_model() {
    let config = |settle: usize| {
        movement_bank(AugmentedConfig {
            offset_restart: OffsetRestart::Movement,
            offset_gate: Some(OffsetGate {
                magnitude: [0.05, 0.2],
                clip: 5.0,
                healthy_variance: Vec::new(),
            }),
            offset_settle_steps: settle,
            ..AugmentedConfig::default()
        })
    };
    let mut counts = Vec::new();
    for settle in [0, 20] {
        let mut bank = ObserverBank::new(ServoArm::new(true), &config(settle)).unwrap();
        let sim = |seed, fault| simulate_servos(seed, fault, 0.0, 0.4);
        counts.push(tally(&mut bank, sim, |_, d| {
            // Five movements, each coming to rest: read settled, every offset observer judged
            // exactly those five (the first step, before the first ramp, never rests long
            // enough).
            if settle > 0 {
                for moves in &d.offset_movements[1..] {
                    assert_eq!(moves.len(), 5);
                }
            }
        }));
    }
    assert_gain(
        "settled against the whole movement",
        counts[1],
        counts[0],
        [9, 5, 15],
    );
}
