//! The toy arm both bank test files share: three first-order servo joints of a planar 3-link
//! arm, measured at the end point, joint k stuck from step 50 on (or healthy); trajectories,
//! bank configurations, the calibration on healthy runs and the evaluation over fresh ones.
// Each test file uses its own part of the fixture.
#![allow(dead_code)]

use std::sync::OnceLock;

use crate::common::{HeldFrom, ServoArm, randn, rng};
use rand::RngExt;
use twinfault_filter::{
    BankConfig, Calibration, CalibrationConfig, Covariance, Diagnosis, Ekf, EkfConfig, HoldValue,
    JacobianConfig, Mode, ObserverBank, calibrate,
};

pub const STEPS: usize = 300;
pub const ONSET: usize = 50;
pub const DT: f64 = 0.01;
pub const SIGMA_W: f64 = 1e-4;
pub const SIGMA_V: f64 = 0.005;
pub const PER_CLASS: usize = 25;
/// A fault is "visible early" when, 10 steps after the onset, the noise-free end point of the
/// stuck arm is at least 3σ of the sensor noise away from the healthy arm's. One that is not
/// (the joint sticks while standing still) cannot be timed to ±10 steps by any residual test.
pub const VISIBLE: f64 = 3.0 * SIGMA_V;

pub struct Trajectory {
    pub x0: Vec<f64>,
    pub u: Vec<[f64; 3]>,
    pub z: Vec<[f64; 2]>,
    /// Stuck joint, `None` when healthy.
    pub stuck: Option<usize>,
    /// The angle the stuck joint holds from the onset on.
    pub stuck_angle: Option<f64>,
    /// Noise-free end-point distance between the healthy and the stuck arm 10 steps after the
    /// onset: how visible the fault is early on.
    pub early_signal: f64,
}

pub fn simulate(seed: u64, stuck: Option<usize>) -> Trajectory {
    let mut g = rng(seed);
    let base = [0.3, 0.7, 0.6];
    // Two sinusoids per joint, 0.3–1 Hz, 0.15–0.4 rad.
    let mut waves = Vec::new();
    for b in base {
        let mut w = Vec::new();
        for _ in 0..2 {
            let amp: f64 = g.random_range(0.15..0.4);
            let freq: f64 = g.random_range(0.3..1.0);
            let phase: f64 = g.random_range(0.0..std::f64::consts::TAU);
            w.push((amp, freq, phase));
        }
        let offset: f64 = g.random_range(-0.3..0.3);
        waves.push((b + offset, w));
    }
    let command = |k: usize| -> [f64; 3] {
        let t = k as f64 * DT;
        let mut u = [0.0; 3];
        for (j, (c, w)) in waves.iter().enumerate() {
            u[j] = c + w
                .iter()
                .map(|(a, f, p)| a * (std::f64::consts::TAU * f * t + p).sin())
                .sum::<f64>();
        }
        u
    };
    drive(&mut g, command, stuck)
}

/// Like [`simulate`], with ramp-and-plateau commands as the research group's generator draws
/// them: every 40 steps each joint ramps linearly to a new target (within ±0.4 rad of its base)
/// over 10 or 20 steps, then holds it exactly.
pub fn simulate_ramps(seed: u64, stuck: Option<usize>) -> Trajectory {
    const MOVEMENT: usize = 40;
    let mut g = rng(seed);
    let base = [0.3, 0.7, 0.6];
    let movements = STEPS.div_ceil(MOVEMENT);
    // Per joint and movement: the target and the ramp's length.
    let plan: Vec<Vec<(f64, usize)>> = base
        .iter()
        .map(|b| {
            (0..movements)
                .map(|_| {
                    let target = b + g.random_range(-0.4..0.4);
                    (target, [10, 20][g.random_range(0..2)])
                })
                .collect()
        })
        .collect();
    let command = |k: usize| -> [f64; 3] {
        let (m, i) = (k / MOVEMENT, k % MOVEMENT);
        let mut u = [0.0; 3];
        for (j, moves) in plan.iter().enumerate() {
            let from = if m == 0 { base[j] } else { moves[m - 1].0 };
            let (to, ramp) = moves[m];
            u[j] = if i + 1 >= ramp {
                to
            } else {
                from + (to - from) * (i + 1) as f64 / ramp as f64
            };
        }
        u
    };
    drive(&mut g, command, stuck)
}

/// The arm driven by `command` from near its first command, joint `stuck` frozen from `ONSET`.
fn drive(
    g: &mut rand::rngs::StdRng,
    command: impl Fn(usize) -> [f64; 3],
    stuck: Option<usize>,
) -> Trajectory {
    let arm = ServoArm::new(true);
    let mut q = command(0);
    let x0: Vec<f64> = q.iter().map(|qi| qi + 0.01 * randn(g)).collect();
    let mut us = Vec::new();
    let mut zs = Vec::new();
    let mut early_signal = 0.0;
    let mut stuck_angle = None;
    for k in 0..STEPS {
        let u = command(k);
        if k == ONSET
            && let Some(j) = stuck
        {
            // Where the healthy arm would be 10 steps on, against the arm with joint j frozen now.
            let mut healthy = q;
            for i in ONSET..ONSET + 10 {
                for (h, c) in healthy.iter_mut().zip(command(i)) {
                    *h += arm.a * (c - *h);
                }
            }
            let mut frozen = healthy;
            frozen[j] = q[j];
            let (h, f) = (arm.end_point(&healthy), arm.end_point(&frozen));
            early_signal = (h[0] - f[0]).hypot(h[1] - f[1]);
            stuck_angle = Some(q[j]);
        }
        for j in 0..3 {
            if stuck == Some(j) && k >= ONSET {
                continue;
            }
            q[j] += arm.a * (u[j] - q[j]) + SIGMA_W * randn(g);
        }
        let p = arm.end_point(&q);
        zs.push([p[0] + SIGMA_V * randn(g), p[1] + SIGMA_V * randn(g)]);
        us.push(u);
    }
    Trajectory {
        x0,
        u: us,
        z: zs,
        stuck,
        stuck_angle,
        early_signal,
    }
}

/// The RMSE of a stand-alone EKF over the whole run with `input` held at the command before
/// `onset` from `onset` on.
pub fn held_rmse(cfg: &BankConfig, t: &Trajectory, input: usize, onset: usize) -> f64 {
    let model = HeldFrom {
        inner: ServoArm::new(true),
        input,
        from: onset,
        value: t.u[onset.saturating_sub(1)][input],
        calls: 0,
    };
    let mut ekf = Ekf::new(model, &cfg.ekf, &t.x0).unwrap();
    let sq: Vec<f64> =
        t.u.iter()
            .zip(&t.z)
            .map(|(u, z)| ekf.step(u, z).unwrap().squared_norm)
            .collect();
    (sq.iter().sum::<f64>() / sq.len() as f64).sqrt()
}

/// Asserts that each of the 3 stuck observers of `d` (modes 1..=3) has, to the bit, the RMSE of
/// a stand-alone EKF holding its input from `onset` ([`held_rmse`]).
pub fn assert_stuck_rmses_alone(cfg: &BankConfig, t: &Trajectory, d: &Diagnosis, onset: usize) {
    for input in 0..3 {
        let rmse = held_rmse(cfg, t, input, onset);
        assert_eq!(
            rmse.to_bits(),
            d.rmse[input + 1].to_bits(),
            "stuck[{input}], onset {onset}: {rmse} vs {}",
            d.rmse[input + 1]
        );
    }
}

pub fn base_config(modes: Vec<Mode>, hold: Vec<HoldValue>) -> BankConfig {
    BankConfig {
        ekf: EkfConfig {
            process_noise: Covariance::Isotropic(SIGMA_W * SIGMA_W),
            measurement_noise: Covariance::Isotropic(SIGMA_V * SIGMA_V),
            initial_covariance: Covariance::Isotropic(1e-4),
            jacobian: JacobianConfig::default(),
        },
        modes,
        hold_values: hold,
        ..BankConfig::default()
    }
}

pub fn estimate_hold() -> Vec<HoldValue> {
    (0..3).map(HoldValue::Estimate).collect()
}

pub struct Fixture {
    pub calibration: Calibration,
    pub test: Vec<Trajectory>,
}

/// `cfg`'s detector calibrated at 1 % false alarms on 200 healthy trajectories (seeds 10_000…).
pub fn calibrate_on_healthy(cfg: &BankConfig) -> Calibration {
    let mut bank = ObserverBank::new(ServoArm::new(true), cfg).unwrap();
    let healthy: Vec<_> = (0..200)
        .map(|i| {
            let t = simulate(10_000 + i, None);
            bank.nominal_statistics(&t.x0, &t.u, &t.z).unwrap()
        })
        .collect();
    calibrate(&healthy, &CalibrationConfig::default()).unwrap()
}

/// The standard bank's calibration, 4 × 25 test trajectories (seeds 1…).
pub fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let cfg = base_config(BankConfig::standard_modes(3), estimate_hold());
        let calibration = calibrate_on_healthy(&cfg);
        let mut test = Vec::new();
        for class in 0..4 {
            for i in 0..PER_CLASS {
                let stuck = (class > 0).then(|| class - 1);
                test.push(simulate((class * 1000 + i) as u64 + 1, stuck));
            }
        }
        Fixture { calibration, test }
    })
}

pub fn calibrated(mut cfg: BankConfig) -> BankConfig {
    fixture().calibration.apply(&mut cfg.detection).unwrap();
    cfg
}

/// The mode index a trajectory's truth corresponds to in `modes`.
pub fn truth_index(modes: &[Mode], stuck: Option<usize>) -> usize {
    modes
        .iter()
        .position(|m| m.stuck_input() == stuck)
        .expect("every class has an observer")
}

pub struct Summary {
    pub confusion: [[usize; 4]; 4],
    pub correct: usize,
    /// Onset errors of faults visible early (end-point deviation ≥ `VISIBLE` after 10 steps).
    pub onset_errors: Vec<i64>,
    /// Onset errors of faults that start at a standstill of the joint.
    pub onset_errors_faint: Vec<i64>,
    pub delays: Vec<usize>,
    pub true_mode_probability_above_0_9: usize,
}

pub fn evaluate(cfg: &BankConfig) -> (Summary, Vec<Diagnosis>) {
    let mut bank = ObserverBank::new(ServoArm::new(true), cfg).unwrap();
    let modes = bank.modes().to_vec();
    let mut s = Summary {
        confusion: [[0; 4]; 4],
        correct: 0,
        onset_errors: Vec::new(),
        onset_errors_faint: Vec::new(),
        delays: Vec::new(),
        true_mode_probability_above_0_9: 0,
    };
    let mut all = Vec::new();
    for t in &fixture().test {
        let d = bank.diagnose(&t.x0, &t.u, &t.z).unwrap();
        let truth = truth_index(&modes, t.stuck);
        s.confusion[truth][d.predicted] += 1;
        if d.predicted == truth {
            s.correct += 1;
        }
        if t.stuck.is_some()
            && let (Some(onset), Some(step)) = (d.onset_estimate, d.detection_step)
        {
            let err = onset as i64 - ONSET as i64;
            if t.early_signal >= VISIBLE {
                s.onset_errors.push(err);
            } else {
                s.onset_errors_faint.push(err);
            }
            s.delays.push(step - ONSET);
        }
        if d.probabilities[truth] > 0.9 {
            s.true_mode_probability_above_0_9 += 1;
        }
        all.push(d);
    }
    (s, all)
}

pub fn print(name: &str, s: &Summary) {
    let n = fixture().test.len();
    println!(
        "{name}: {}/{n} correct; confusion (rows truth, cols predicted):",
        s.correct
    );
    for row in &s.confusion {
        println!("    {row:?}");
    }
    let mut e = s.onset_errors.clone();
    e.sort();
    let mut faint = s.onset_errors_faint.clone();
    faint.sort();
    println!(
        "    onset errors ({} visible faults): min {:?} median {:?} max {:?}; {} faint ones: {faint:?}",
        e.len(),
        e.first(),
        e.get(e.len() / 2),
        e.last(),
        faint.len()
    );
    println!(
        "    detection delay median {:?} max {:?}; P(true) > 0.9: {}/{n}",
        {
            let mut d = s.delays.clone();
            d.sort();
            d.get(d.len() / 2).copied()
        },
        s.delays.iter().max(),
        s.true_mode_probability_above_0_9
    );
}
