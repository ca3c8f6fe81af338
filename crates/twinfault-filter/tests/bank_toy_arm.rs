//! The diagnosis bank on a toy arm: three first-order servo joints of a planar 3-link arm,
//! measured at the end point, with joint k stuck from step 50 on (or healthy). Calibrated on
//! healthy trajectories only, evaluated on fresh ones.

mod common;

use std::sync::OnceLock;

use common::{ServoArm, randn, rng};
use nalgebra::DMatrix;
use rand::RngExt;
use twinfault_filter::{
    BankConfig, Calibration, CalibrationConfig, Covariance, DecisionRule, DetectionStatistic,
    Diagnosis, DynamicsModel, Ekf, EkfConfig, Event, FilterError, HoldValue, JacobianConfig, Mode,
    ObserverBank, OnlineBank, OnsetSource, ProfiledModel, TransitionRequest, calibrate,
};

const STEPS: usize = 300;
const ONSET: usize = 50;
const DT: f64 = 0.01;
const SIGMA_W: f64 = 1e-4;
const SIGMA_V: f64 = 0.005;
const PER_CLASS: usize = 25;
/// A fault is "visible early" when, 10 steps after the onset, the noise-free end point of the
/// stuck arm is at least 3σ of the sensor noise away from the healthy arm's. One that is not
/// (the joint sticks while standing still) cannot be timed to ±10 steps by any residual test.
const VISIBLE: f64 = 3.0 * SIGMA_V;

struct Trajectory {
    x0: Vec<f64>,
    u: Vec<[f64; 3]>,
    z: Vec<[f64; 2]>,
    /// Stuck joint, `None` when healthy.
    stuck: Option<usize>,
    /// Noise-free end-point distance between the healthy and the stuck arm 10 steps after the
    /// onset: how visible the fault is early on.
    early_signal: f64,
}

fn simulate(seed: u64, stuck: Option<usize>) -> Trajectory {
    let mut g = rng(seed);
    let arm = ServoArm::new(true);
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
    let mut q = command(0);
    let x0: Vec<f64> = q.iter().map(|qi| qi + 0.01 * randn(&mut g)).collect();
    let mut us = Vec::new();
    let mut zs = Vec::new();
    let mut early_signal = 0.0;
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
        }
        for j in 0..3 {
            if stuck == Some(j) && k >= ONSET {
                continue;
            }
            q[j] += arm.a * (u[j] - q[j]) + SIGMA_W * randn(&mut g);
        }
        let p = arm.end_point(&q);
        zs.push([
            p[0] + SIGMA_V * randn(&mut g),
            p[1] + SIGMA_V * randn(&mut g),
        ]);
        us.push(u);
    }
    Trajectory {
        x0,
        u: us,
        z: zs,
        stuck,
        early_signal,
    }
}

fn base_config(modes: Vec<Mode>, hold: Vec<HoldValue>) -> BankConfig {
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

fn estimate_hold() -> Vec<HoldValue> {
    (0..3).map(HoldValue::Estimate).collect()
}

struct Fixture {
    calibration: Calibration,
    test: Vec<Trajectory>,
}

/// `cfg`'s detector calibrated at 1 % false alarms on 200 healthy trajectories (seeds 10_000…).
fn calibrate_on_healthy(cfg: &BankConfig) -> Calibration {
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
fn fixture() -> &'static Fixture {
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

fn calibrated(mut cfg: BankConfig) -> BankConfig {
    fixture().calibration.apply(&mut cfg.detection).unwrap();
    cfg
}

/// The mode index a trajectory's truth corresponds to in `modes`.
fn truth_index(modes: &[Mode], stuck: Option<usize>) -> usize {
    modes
        .iter()
        .position(|m| m.stuck_input() == stuck)
        .expect("every class has an observer")
}

struct Summary {
    confusion: [[usize; 4]; 4],
    correct: usize,
    /// Onset errors of faults visible early (end-point deviation ≥ `VISIBLE` after 10 steps).
    onset_errors: Vec<i64>,
    /// Onset errors of faults that start at a standstill of the joint.
    onset_errors_faint: Vec<i64>,
    delays: Vec<usize>,
    true_mode_probability_above_0_9: usize,
}

fn evaluate(cfg: &BankConfig) -> (Summary, Vec<Diagnosis>) {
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

fn print(name: &str, s: &Summary) {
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

#[test]
fn stuck_bank_diagnoses_the_toy_arm() {
    let f = fixture();
    println!("calibration: {:?}", f.calibration);
    let cfg = calibrated(base_config(BankConfig::standard_modes(3), estimate_hold()));
    let (s, diags) = evaluate(&cfg);
    print("stuck bank, hold = estimate", &s);
    let n = f.test.len();
    assert!(
        s.correct as f64 >= 0.95 * n as f64,
        "accuracy {}/{n}",
        s.correct
    );
    for (class, row) in s.confusion.iter().enumerate() {
        assert!(
            row[class] as f64 >= 0.9 * PER_CLASS as f64,
            "class {class}: {row:?}"
        );
    }
    // Every faulty trajectory detected, after the onset. The onset estimate is within ±10 steps
    // wherever the fault is visible early; a joint that sticks while standing still shows
    // nothing until its command moves away, and then the estimate may only be late, never early.
    let faulty = 3 * PER_CLASS;
    assert_eq!(
        s.onset_errors.len() + s.onset_errors_faint.len(),
        faulty,
        "undetected faults"
    );
    assert!(
        s.onset_errors.len() >= faulty * 4 / 5,
        "too few visible faults to test onsets"
    );
    assert!(
        s.onset_errors.iter().all(|e| e.abs() <= 10),
        "{:?}",
        s.onset_errors
    );
    assert!(
        s.onset_errors_faint
            .iter()
            .all(|&e| (-10..=40).contains(&e)),
        "{:?}",
        s.onset_errors_faint
    );
    assert!(
        diags
            .iter()
            .zip(&f.test)
            .all(|(d, t)| t.stuck.is_none() || d.detection_step.is_some_and(|k| k >= ONSET))
    );
    // MMAE: the true mode ends above 0.9.
    assert!(
        s.true_mode_probability_above_0_9 as f64 >= 0.95 * n as f64,
        "P(true) > 0.9 in {}/{n}",
        s.true_mode_probability_above_0_9
    );
}

#[test]
fn stuck_bank_with_the_command_as_hold_value() {
    // The paper's hold value: the last command before the onset. The servo lags its command, so
    // this observer is slightly wrong about the stuck position; it must still isolate.
    let cfg = calibrated(base_config(BankConfig::standard_modes(3), Vec::new()));
    let (s, _) = evaluate(&cfg);
    print("stuck bank, hold = command", &s);
    let n = fixture().test.len();
    assert!(
        s.correct as f64 >= 0.9 * n as f64,
        "accuracy {}/{n}",
        s.correct
    );
}

#[test]
fn augmented_bank_identifies_the_stuck_joint() {
    let cfg = calibrated(base_config(BankConfig::augmented_modes(3), estimate_hold()));
    let (s, diags) = evaluate(&cfg);
    print("augmented bank", &s);
    let n = fixture().test.len();
    assert!(
        s.correct as f64 >= 0.95 * n as f64,
        "accuracy {}/{n}",
        s.correct
    );
    // The right joint among the augmented observers for every faulty trajectory that was detected.
    let mut right = 0;
    let mut faulty = 0;
    for (d, t) in diags.iter().zip(&fixture().test) {
        if let Some(j) = t.stuck {
            faulty += 1;
            let best = d.best_augmented.expect("augmented observers exist");
            if d.modes[best] == (Mode::StuckAugmented { input: j }) {
                right += 1;
            }
        }
    }
    println!("augmented: right joint {right}/{faulty}");
    assert!(right as f64 >= 0.95 * faulty as f64);
    // The θ column of the Jacobian by finite differences (model without exact Jacobians) gives
    // the same decisions and RMSEs within 1e-6 relative.
    let mut fd = ObserverBank::new(ServoArm::new(false), &cfg).unwrap();
    let mut worst = 0.0f64;
    for (d, t) in diags.iter().zip(&fixture().test).step_by(5) {
        let f = fd.diagnose(&t.x0, &t.u, &t.z).unwrap();
        assert_eq!(
            (f.predicted, f.best_augmented),
            (d.predicted, d.best_augmented)
        );
        for (a, b) in f.rmse.iter().zip(&d.rmse) {
            worst = worst.max((a - b).abs() / b);
        }
    }
    println!("augmented, finite differences vs exact: worst relative RMSE difference {worst:.1e}");
    assert!(worst < 1e-6);
}

#[test]
fn online_bank_reaches_the_batch_decision() {
    let mut modes = BankConfig::standard_modes(3);
    modes.extend((0..3).map(|input| Mode::StuckAugmented { input }));
    let mut cfg = calibrated(base_config(modes, estimate_hold()));
    cfg.mmae.record_history = true;
    cfg.trace = true;
    let mut batch = ObserverBank::new(ServoArm::new(true), &cfg).unwrap();
    let mut online = OnlineBank::new(ServoArm::new(true), &cfg).unwrap();
    let mut early = 0;
    let mut early_right = 0;
    for t in &fixture().test {
        let b = batch.diagnose(&t.x0, &t.u, &t.z).unwrap();
        online.start(&t.x0).unwrap();
        let mut events = Vec::new();
        for (u, z) in t.u.iter().zip(&t.z) {
            if let Some(e) = online.push(u, z).unwrap() {
                events.push(e);
            }
        }
        let o = online.finish().unwrap();
        assert!(o == b, "online and batch diagnoses differ:\n{o:?}\n{b:?}");
        for (r, s) in o.rmse.iter().zip(&b.rmse) {
            assert_eq!(r.to_bits(), s.to_bits());
        }
        // The events say the same as the diagnosis.
        if let Some(step) = b.detection_step {
            assert_eq!(
                events.first(),
                Some(&Event::Detected {
                    step,
                    onset_estimate: b.onset_estimate.unwrap()
                })
            );
            if let Some(Event::Isolated { step, mode }) = events.get(1) {
                assert_eq!(
                    (Some(*step), Some(*mode)),
                    (b.isolation_step, b.isolated_mode)
                );
                early += 1;
                if b.modes[*mode].stuck_input() == t.stuck {
                    early_right += 1;
                }
            }
        } else {
            assert!(events.is_empty());
        }
        assert_eq!(online.events().len(), usize::from(b.detected) * 2);
    }
    println!("online: early isolations {early}, right {early_right}");
    assert!(
        early >= 60,
        "the rule should isolate most faults before the end: {early}"
    );
    assert!(early_right as f64 >= 0.95 * early as f64);
}

#[test]
fn bank_runs_are_bit_for_bit_deterministic() {
    let cfg = calibrated(base_config(BankConfig::standard_modes(3), estimate_hold()));
    let t = &fixture().test[PER_CLASS + 3];
    let mut a = ObserverBank::new(ServoArm::new(true), &cfg).unwrap();
    let mut b = ObserverBank::new(ServoArm::new(false), &cfg).unwrap();
    let first = a.diagnose(&t.x0, &t.u, &t.z).unwrap();
    // Reusing a bank gives the same bits as a fresh one.
    let _ = a.diagnose(
        &fixture().test[0].x0,
        &fixture().test[0].u,
        &fixture().test[0].z,
    );
    let again = a.diagnose(&t.x0, &t.u, &t.z).unwrap();
    for (x, y) in first.rmse.iter().zip(&again.rmse) {
        assert_eq!(x.to_bits(), y.to_bits());
    }
    assert_eq!(first, again);
    // Finite differences instead of exact Jacobians: same decision, RMSEs within 1e-6.
    let fd = b.diagnose(&t.x0, &t.u, &t.z).unwrap();
    assert_eq!(fd.predicted, first.predicted);
    for (x, y) in first.rmse.iter().zip(&fd.rmse) {
        assert!((x - y).abs() <= 1e-6 * x.abs(), "{x} vs {y}");
    }
}

#[test]
fn traces_probability_history_and_alternative_rules() {
    let mut cfg = calibrated(base_config(BankConfig::standard_modes(3), estimate_hold()));
    cfg.trace = true;
    cfg.mmae.record_history = true;
    let mut bank = ObserverBank::new(ServoArm::new(true), &cfg).unwrap();
    let t = &fixture().test[2 * PER_CLASS + 1]; // joint 1 stuck
    let d = bank.diagnose(&t.x0, &t.u, &t.z).unwrap();
    let trace = d.trace.as_ref().unwrap();
    assert_eq!(trace.state_dims, vec![3; 4]);
    for (i, sq) in trace.squared_norms.iter().enumerate() {
        assert_eq!(sq.len(), STEPS);
        let rmse = (sq.iter().sum::<f64>() / STEPS as f64).sqrt();
        assert_eq!(rmse.to_bits(), d.rmse[i].to_bits());
    }
    // The nominal one-step predictions track the measurements before the fault (|y| < 5σ).
    for k in 0..ONSET {
        let zp = trace.predicted_measurement(0, k).unwrap();
        for (a, b) in zp.iter().zip(&t.z[k]) {
            assert!(
                (a - b).abs() < 5.0 * SIGMA_V + 0.05 * (k == 0) as u8 as f64,
                "step {k}"
            );
        }
    }
    assert!(trace.predicted_measurement(0, STEPS).is_none());
    assert_eq!(trace.state(3, STEPS - 1).map(<[f64]>::len), Some(3));
    assert_eq!(trace.nominal_window_rmse[23], None);
    assert!(trace.nominal_window_rmse[24].is_some());
    let history = d.probability_history.as_ref().unwrap();
    assert_eq!(history.len(), STEPS);
    assert_eq!(history.last().unwrap(), &d.probabilities);
    // Before the onset estimate the stuck observers are the nominal one: equal probabilities.
    let onset = d.onset_estimate.unwrap();
    assert!(
        history[onset - 1][1..]
            .iter()
            .all(|&p| p == history[onset - 1][0])
    );
    assert_eq!(d.hold_values[0], None);
    assert!(d.hold_values[2].is_some());

    // The other decision rules agree with the truth on every test trajectory here, and
    // re-deciding a verdict under a rule gives what a bank configured with that rule predicts.
    let mut plain = cfg.clone();
    plain.trace = false;
    plain.mmae.record_history = false;
    let (_, threshold_verdicts) = evaluate(&plain);
    for rule in [DecisionRule::ArgminAll, DecisionRule::MaxProbability] {
        let mut c = plain.clone();
        c.decision = rule;
        let (s, verdicts) = evaluate(&c);
        for (a, b) in threshold_verdicts.iter().zip(&verdicts) {
            assert_eq!(a.decide(rule), b.predicted, "{rule:?}");
        }
        print(&format!("{rule:?}"), &s);
        assert!(
            s.correct as f64 >= 0.95 * fixture().test.len() as f64,
            "{rule:?}"
        );
    }
}

#[test]
fn rescoring_with_another_trim_equals_a_rerun_bit_for_bit() {
    let cfg = calibrated(base_config(BankConfig::standard_modes(3), estimate_hold()));
    let (_, untrimmed) = evaluate(&cfg);
    let mut changed = 0;
    for trim in [0.0, 0.2, 0.5] {
        let mut c = cfg.clone();
        c.score.trim_fraction = trim;
        let (_, rerun) = evaluate(&c);
        for (a, b) in untrimmed.iter().zip(&rerun) {
            let scores = a.scores_with(&c.score).unwrap();
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&scores), bits(&b.score), "trim {trim}");
            for rule in [
                DecisionRule::Threshold,
                DecisionRule::ArgminAll,
                DecisionRule::MaxProbability,
            ] {
                assert_eq!(a.decide_scored(&scores, rule), b.decide(rule), "{rule:?}");
            }
            changed += usize::from(bits(&scores) != bits(&a.score));
        }
    }
    // Both trims change the scores of every trajectory, so the equality above is not vacuous.
    assert_eq!(changed, 2 * untrimmed.len());
    // Another window cannot be scored from the recorded ones.
    let mut other = cfg.score.clone();
    other.window += 1;
    other.trim_fraction = 0.2;
    let err = untrimmed[0].scores_with(&other).unwrap_err();
    assert!(err.to_string().contains("score.window"), "{err}");
    other.trim_fraction = 1.5;
    assert!(untrimmed[0].scores_with(&other).is_err());
}

#[test]
fn end_of_trajectory_criterion_alone() {
    // The paper's detector: the nominal RMSE over the whole trajectory against its own 1 %
    // threshold, no windowed detector. Detection happens at the last step; online == batch.
    let mut cfg = calibrated(base_config(BankConfig::standard_modes(3), estimate_hold()));
    cfg.detection.threshold = None;
    cfg.detection.trajectory_threshold = Some(fixture().calibration.trajectory_threshold);
    let (s, diags) = evaluate(&cfg);
    print("trajectory criterion", &s);
    let n = fixture().test.len();
    assert!(
        s.correct as f64 >= 0.9 * n as f64,
        "accuracy {}/{n}",
        s.correct
    );
    for d in diags.iter().filter(|d| d.detected) {
        assert_eq!(d.detection_step, Some(STEPS - 1));
        assert_eq!(d.isolation_step, Some(STEPS - 1));
    }
    let mut online = OnlineBank::new(ServoArm::new(true), &cfg).unwrap();
    for (t, b) in fixture().test.iter().zip(&diags).step_by(3) {
        online.start(&t.x0).unwrap();
        for (u, z) in t.u.iter().zip(&t.z) {
            assert_eq!(online.push(u, z).unwrap(), None);
        }
        assert_eq!(&online.finish().unwrap(), b);
        assert_eq!(online.events().len(), usize::from(b.detected) * 2);
    }
}

#[test]
fn likelihood_ratio_detector_alarms_after_the_onset_and_dates_it() {
    // The augmented bank's comparative detector: calibrated on the same 200 healthy runs at 1 %
    // false alarms, it must raise at most 3 false alarms (healthy test runs, or faulty ones
    // before their onset), detect every fault that is visible early and date its onset within
    // 10 steps of the truth; online == batch.
    let mut cfg = base_config(BankConfig::augmented_modes(3), estimate_hold());
    cfg.detection.statistic = DetectionStatistic::LikelihoodRatio;
    let cal = calibrate_on_healthy(&cfg);
    let level = cal
        .likelihood_threshold
        .expect("augmented observers run from step 0");
    cal.apply(&mut cfg.detection).unwrap();
    assert_eq!(cfg.detection.threshold, Some(level));
    cfg.trace = true;
    println!(
        "likelihood-ratio threshold {level:.2} (clip {})",
        cfg.detection.llr_clip
    );
    let mut bank = ObserverBank::new(ServoArm::new(true), &cfg).unwrap();
    let mut online = OnlineBank::new(ServoArm::new(true), &cfg).unwrap();
    let (mut false_alarms, mut early_alarms, mut missed_visible) = (0, 0, 0);
    let (mut errors, mut delays) = (Vec::new(), Vec::new());
    for t in &fixture().test {
        let d = bank.diagnose(&t.x0, &t.u, &t.z).unwrap();
        online.start(&t.x0).unwrap();
        for (u, z) in t.u.iter().zip(&t.z) {
            online.push(u, z).unwrap();
        }
        assert_eq!(online.finish().unwrap(), d);
        match (t.stuck, d.detection_step) {
            (None, Some(_)) => false_alarms += 1,
            (None, None) => {}
            // An alarm before the onset is a false alarm too.
            (Some(_), Some(step)) if step < ONSET => early_alarms += 1,
            (Some(_), Some(step)) => {
                // The traced CUSUMs cross the level exactly at the alarm.
                let cusums = &d.trace.as_ref().unwrap().likelihood_cusums;
                assert!(cusums[0].is_empty() && cusums[1..].iter().all(|c| c.len() == STEPS));
                let top = |k: usize| cusums[1..].iter().map(|c| c[k]).fold(0.0, f64::max);
                assert!(top(step) > level && top(step - 1) <= level);
                let onset = d.onset_estimate.unwrap();
                assert!(onset <= step);
                if t.early_signal >= VISIBLE {
                    errors.push(onset as i64 - ONSET as i64);
                    delays.push(step - ONSET);
                }
            }
            (Some(_), None) => missed_visible += usize::from(t.early_signal >= VISIBLE),
        }
    }
    errors.sort();
    delays.sort();
    println!(
        "likelihood ratio: {false_alarms}/{PER_CLASS} healthy alarmed, {early_alarms} faulty \
         ones before the onset, {missed_visible} visible faults missed; onset errors {errors:?}; \
         delays median {:?}",
        delays.get(delays.len() / 2)
    );
    // 1 % per run over 25 healthy runs and the 75 faulty runs' first 50 of 300 steps.
    assert!(
        false_alarms + early_alarms <= 3,
        "{false_alarms} + {early_alarms} false alarms"
    );
    assert_eq!(missed_visible, 0);
    assert!(errors.len() >= 3 * PER_CLASS * 4 / 5);
    assert!(errors.iter().all(|e| (-10..=10).contains(e)), "{errors:?}");
    // A bank with plain stuck observers too: they start at the likelihood-ratio onset estimate,
    // online as in batch.
    let mut mixed = cfg.clone();
    mixed.modes = BankConfig::standard_modes(3);
    mixed
        .modes
        .extend((0..3).map(|input| Mode::StuckAugmented { input }));
    let mut bank = ObserverBank::new(ServoArm::new(true), &mixed).unwrap();
    let mut online = OnlineBank::new(ServoArm::new(true), &mixed).unwrap();
    for t in fixture().test.iter().skip(PER_CLASS).step_by(7) {
        let d = bank.diagnose(&t.x0, &t.u, &t.z).unwrap();
        online.start(&t.x0).unwrap();
        for (u, z) in t.u.iter().zip(&t.z) {
            online.push(u, z).unwrap();
        }
        assert_eq!(online.finish().unwrap(), d);
        if d.detected {
            assert!(d.hold_values[1..=3].iter().all(Option::is_some), "{d:?}");
        }
    }
    // The bank without augmented observers cannot use it.
    let mut standard = base_config(BankConfig::standard_modes(3), estimate_hold());
    standard.detection.statistic = DetectionStatistic::LikelihoodRatio;
    match ObserverBank::new(ServoArm::new(true), &standard) {
        Err(FilterError::InvalidConfig { field, .. }) => assert_eq!(field, "detection.statistic"),
        Err(e) => panic!("wrong error {e}"),
        Ok(_) => panic!("a likelihood-ratio detector needs fault observers from step 0"),
    }
    assert!(fixture().calibration.likelihood_threshold.is_none());
    assert!(
        fixture()
            .calibration
            .apply(&mut standard.detection)
            .is_err()
    );
}

/// [`ServoArm`] with a batched transition (one by one inside), counting the batches.
struct BatchedArm {
    inner: ServoArm,
    batches: usize,
}

impl DynamicsModel for BatchedArm {
    type Memory = ();
    fn state_dim(&self) -> usize {
        self.inner.state_dim()
    }
    fn input_dim(&self) -> usize {
        self.inner.input_dim()
    }
    fn measurement_dim(&self) -> usize {
        self.inner.measurement_dim()
    }
    fn initial_memory(&self) {}
    fn transition(&mut self, m: &(), x: &[f64], u: &[f64], x_next: &mut [f64]) {
        self.inner.transition(m, x, u, x_next)
    }
    fn transition_jacobian(
        &mut self,
        m: &(),
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
        dx: &mut DMatrix<f64>,
        du: Option<&mut DMatrix<f64>>,
    ) -> Option<()> {
        self.inner.transition_jacobian(m, x, u, x_next, dx, du)
    }
    fn transition_jacobian_batch(&mut self, requests: &mut [TransitionRequest<'_, ()>]) -> bool {
        self.batches += 1;
        for r in requests.iter_mut() {
            r.memory_next = self.inner.transition_jacobian(
                r.memory,
                r.x,
                r.u,
                r.x_next,
                r.dx,
                r.du.as_deref_mut(),
            );
        }
        true
    }
    fn measure(&self, x: &[f64], z: &mut [f64]) {
        self.inner.measure(x, z)
    }
    fn measure_jacobian(&self, x: &[f64], h: &mut DMatrix<f64>) -> bool {
        self.inner.measure_jacobian(x, h)
    }
}

#[test]
fn batched_transitions_change_no_bit_of_the_diagnosis() {
    // Plain stuck, augmented and offset observers together, traces and probability histories
    // on; batch and online banks, with a model that batches and one that does not.
    let mut modes = BankConfig::standard_modes(3);
    modes.extend((0..3).map(|input| Mode::StuckAugmented { input }));
    modes.push(Mode::OffsetAugmented { input: 1 });
    let mut cfg = calibrated(base_config(modes, estimate_hold()));
    cfg.trace = true;
    cfg.mmae.record_history = true;
    let mut plain = ObserverBank::new(ServoArm::new(true), &cfg).unwrap();
    let batched_arm = BatchedArm {
        inner: ServoArm::new(true),
        batches: 0,
    };
    let mut batched = ObserverBank::new(batched_arm, &cfg).unwrap();
    let mut online = OnlineBank::new(
        BatchedArm {
            inner: ServoArm::new(true),
            batches: 0,
        },
        &cfg,
    )
    .unwrap();
    for t in fixture().test.iter().step_by(5) {
        let a = plain.diagnose(&t.x0, &t.u, &t.z).unwrap();
        let b = batched.diagnose(&t.x0, &t.u, &t.z).unwrap();
        assert!(a == b, "batched and plain diagnoses differ");
        online.start(&t.x0).unwrap();
        for (u, z) in t.u.iter().zip(&t.z) {
            online.push(u, z).unwrap();
        }
        assert!(
            online.finish().unwrap() == a,
            "online batched diagnosis differs"
        );
    }
    assert!(batched.model().batches > 0, "the bank never batched");
}

/// `ServoArm` with input `input` replaced by `value` from its `from`-th transition on.
struct HeldFrom {
    inner: ServoArm,
    input: usize,
    from: usize,
    value: f64,
    calls: usize,
}

impl DynamicsModel for HeldFrom {
    type Memory = ();
    fn state_dim(&self) -> usize {
        3
    }
    fn input_dim(&self) -> usize {
        3
    }
    fn measurement_dim(&self) -> usize {
        2
    }
    fn initial_memory(&self) {}
    fn transition(&mut self, m: &(), x: &[f64], u: &[f64], x_next: &mut [f64]) {
        let mut held = u.to_vec();
        if self.calls >= self.from {
            held[self.input] = self.value;
        }
        self.inner.transition(m, x, &held, x_next)
    }
    fn transition_jacobian(
        &mut self,
        m: &(),
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
        dx: &mut DMatrix<f64>,
        du: Option<&mut DMatrix<f64>>,
    ) -> Option<()> {
        let mut held = u.to_vec();
        if self.calls >= self.from {
            held[self.input] = self.value;
        }
        self.calls += 1;
        self.inner.transition_jacobian(m, x, &held, x_next, dx, du)
    }
    fn measure(&self, x: &[f64], z: &mut [f64]) {
        self.inner.measure(x, z)
    }
    fn measure_jacobian(&self, x: &[f64], h: &mut DMatrix<f64>) -> bool {
        self.inner.measure_jacobian(x, h)
    }
}

#[test]
fn stuck_observers_equal_their_own_filter_run_from_the_start() {
    // The bank starts each stuck observer from the nominal observer's estimate at the onset
    // instead of recomputing the steps before it; a stand-alone EKF holding the input from the
    // onset, run over the whole trajectory, must give the same RMSE to the bit.
    let cfg = calibrated(base_config(BankConfig::standard_modes(3), Vec::new()));
    let mut bank = ObserverBank::new(ServoArm::new(true), &cfg).unwrap();
    let mut late_onsets = 0;
    for t in fixture().test.iter().step_by(3) {
        let d = bank.diagnose(&t.x0, &t.u, &t.z).unwrap();
        let onset = d.onset_estimate.unwrap_or(0);
        late_onsets += usize::from(onset > 0);
        for input in 0..3 {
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
            let rmse = (sq.iter().sum::<f64>() / sq.len() as f64).sqrt();
            assert_eq!(
                rmse.to_bits(),
                d.rmse[input + 1].to_bits(),
                "stuck[{input}], onset {onset}: {rmse} vs {}",
                d.rmse[input + 1]
            );
            assert_eq!(
                d.hold_values[input + 1],
                Some(t.u[onset.saturating_sub(1)][input])
            );
        }
    }
    assert!(
        late_onsets > 5,
        "too few onsets after step 0 to test the shared start"
    );
}

#[test]
fn profiled_model_counts_every_observer_step_and_changes_no_bit() {
    let cfg = calibrated(base_config(BankConfig::standard_modes(3), estimate_hold()));
    let mut plain = ObserverBank::new(ServoArm::new(true), &cfg).unwrap();
    let mut one_by_one = ObserverBank::new(ProfiledModel::new(ServoArm::new(true)), &cfg).unwrap();
    let batched_arm = BatchedArm {
        inner: ServoArm::new(true),
        batches: 0,
    };
    let mut batched = ObserverBank::new(ProfiledModel::new(batched_arm), &cfg).unwrap();
    let mut differences =
        ObserverBank::new(ProfiledModel::new(ServoArm::new(false)), &cfg).unwrap();
    // The nominal observer steps through the whole trajectory; each stuck observer takes over
    // from it at the onset estimate (step 0 when nothing was detected) and runs to the end.
    let observer_steps = |d: &Diagnosis| STEPS + 3 * (STEPS - d.onset_estimate.unwrap_or(0));
    let (mut expected, mut expected_fd, mut runs, mut healthy) = (0, 0, 0, 0);
    for t in fixture().test.iter().step_by(4) {
        let a = plain.diagnose(&t.x0, &t.u, &t.z).unwrap();
        assert_eq!(one_by_one.diagnose(&t.x0, &t.u, &t.z).unwrap(), a);
        assert_eq!(batched.diagnose(&t.x0, &t.u, &t.z).unwrap(), a);
        let fd = differences.diagnose(&t.x0, &t.u, &t.z).unwrap();
        expected += observer_steps(&a);
        expected_fd += observer_steps(&fd);
        runs += 1;
        healthy += usize::from(a.onset_estimate.is_none());
    }
    assert!(
        healthy > 0 && healthy < runs,
        "both kinds of runs are counted"
    );
    let p = one_by_one.model().profile();
    assert_eq!(
        (p.jacobians, p.transitions, p.batches),
        (expected as u64, 0, 0)
    );
    assert!(p.seconds > 0.0);
    let b = batched.model().profile();
    assert!(b.batches > 0 && b.batched_requests > b.batches, "{b:?}");
    assert_eq!(b.jacobian_steps(), p.jacobian_steps());
    // Forward differences: one transition at the estimate and one per state component.
    let f = differences.model().profile();
    assert_eq!((f.jacobians, f.transitions), (0, 4 * expected_fd as u64));
}

#[test]
fn paper_protocol_with_a_likelihood_change_point_onset() {
    // The paper's bank: the nominal RMSE over the whole run against its 1 % level, then the
    // stuck observer with the lowest RMSE, each holding its joint's last command before an
    // onset dated by the likelihood change point of hidden onset observers.
    let mut cfg = base_config(BankConfig::standard_modes(3), vec![HoldValue::Command; 3]);
    cfg.onset = OnsetSource::LikelihoodChangePoint;
    cfg.detection.statistic = DetectionStatistic::TrajectoryRmse;
    let cal = calibrate_on_healthy(&cfg);
    assert!(
        cal.likelihood_threshold.is_some(),
        "the onset observers feed the likelihood ratio"
    );
    cal.apply(&mut cfg.detection).unwrap();
    assert_eq!(cfg.detection.threshold, Some(cal.trajectory_threshold));
    let mut bank = ObserverBank::new(ServoArm::new(true), &cfg).unwrap();
    let plain = base_config(BankConfig::standard_modes(3), vec![HoldValue::Command; 3]);
    let mut nominal_only = ObserverBank::new(ServoArm::new(true), &plain).unwrap();
    let (mut correct, mut false_alarms) = (0, 0);
    let mut errors = Vec::new();
    let mut known_correct = 0;
    for t in &fixture().test {
        let d = bank.diagnose(&t.x0, &t.u, &t.z).unwrap();
        // The onset observers are in no reported vector.
        assert_eq!(d.modes, BankConfig::standard_modes(3));
        assert_eq!(
            (d.rmse.len(), d.score.len(), d.probabilities.len()),
            (4, 4, 4)
        );
        assert_eq!(d.window_means.len(), 4);
        // They change nothing of the nominal observer.
        let reference = nominal_only.diagnose(&t.x0, &t.u, &t.z).unwrap();
        assert_eq!(d.rmse[0].to_bits(), reference.rmse[0].to_bits());
        // Every run is dated, detected or not; a detection is made at the end.
        let onset = d.onset_estimate.expect("every run gets an onset");
        assert_eq!(d.detected, d.rmse[0] > cal.trajectory_threshold);
        if d.detected {
            assert_eq!(d.detection_step, Some(STEPS - 1));
        }
        let truth = truth_index(&d.modes, t.stuck);
        correct += usize::from(d.predicted == truth);
        match t.stuck {
            None => false_alarms += usize::from(d.detected),
            Some(j) => {
                if t.early_signal >= VISIBLE {
                    errors.push(onset as i64 - ONSET as i64);
                }
                // The stuck observers hold the last command before the onset.
                assert_eq!(d.hold_values[j + 1], Some(t.u[onset.max(1) - 1][j]));
            }
        }
        // With the true onset: the same detection, the holds at the command before it.
        let k = bank.diagnose_with_onset(&t.x0, &t.u, &t.z, ONSET).unwrap();
        assert_eq!(k.detected, d.detected);
        assert_eq!(k.onset_estimate, Some(ONSET));
        for j in 0..3 {
            assert_eq!(k.hold_values[j + 1], Some(t.u[ONSET - 1][j]));
        }
        known_correct += usize::from(k.predicted == truth);
    }
    errors.sort();
    let n = fixture().test.len();
    let within = errors.iter().filter(|e| e.abs() <= 10).count();
    println!(
        "paper protocol: {correct}/{n} (known onset {known_correct}/{n}), {false_alarms}/{PER_CLASS} \
         healthy alarmed; onset errors of visible faults {errors:?}"
    );
    assert!(false_alarms <= 2, "{false_alarms} false alarms");
    assert!(
        within * 5 >= errors.len() * 4,
        "{within}/{} within 10 steps",
        errors.len()
    );
    assert!(correct as f64 >= 0.85 * n as f64, "{correct}/{n}");
    assert!(
        known_correct as f64 >= 0.85 * n as f64,
        "{known_correct}/{n}"
    );
    // The online bank dates a fault at its alarm, so it refuses this onset.
    match OnlineBank::new(ServoArm::new(true), &cfg) {
        Err(FilterError::InvalidConfig { field, .. }) => assert_eq!(field, "onset"),
        Err(e) => panic!("wrong error {e}"),
        Ok(_) => panic!("the online bank cannot use a change point of the whole run"),
    }
    // A change point needs stuck observers to date.
    let mut none = cfg.clone();
    none.modes = BankConfig::augmented_modes(3);
    match ObserverBank::new(ServoArm::new(true), &none) {
        Err(FilterError::InvalidConfig { field, .. }) => assert_eq!(field, "onset"),
        Err(e) => panic!("wrong error {e}"),
        Ok(_) => panic!("no stuck observer to date"),
    }
}

#[test]
fn per_observer_change_points_date_each_hypothesis_on_its_own_evidence() {
    // The same bank, but each stuck observer holds from its own motor's change point: the
    // onset is estimated under each hypothesis before they are compared.
    let mut cfg = base_config(BankConfig::standard_modes(3), vec![HoldValue::Command; 3]);
    cfg.onset = OnsetSource::PerObserverChangePoint;
    cfg.detection.statistic = DetectionStatistic::TrajectoryRmse;
    let cal = calibrate_on_healthy(&cfg);
    cal.apply(&mut cfg.detection).unwrap();
    let mut bank = ObserverBank::new(ServoArm::new(true), &cfg).unwrap();
    let mut common_cfg = cfg.clone();
    common_cfg.onset = OnsetSource::LikelihoodChangePoint;
    let mut common = ObserverBank::new(ServoArm::new(true), &common_cfg).unwrap();
    let (mut correct, mut differs) = (0, 0);
    for t in &fixture().test {
        let d = bank.diagnose(&t.x0, &t.u, &t.z).unwrap();
        let c = common.diagnose(&t.x0, &t.u, &t.z).unwrap();
        // The nominal observer and the detection do not depend on the onsets.
        assert_eq!(d.rmse[0].to_bits(), c.rmse[0].to_bits());
        assert_eq!(d.detected, c.detected);
        // Each stuck observer holds the last command before its own onset; the one with the
        // strongest evidence (the common onset's observer) agrees with the common bank.
        let onset = d.onset_estimate.expect("every run gets an onset");
        let best = d.best_stuck.expect("stuck observers");
        let j = best - 1;
        assert_eq!(d.hold_values[best], Some(t.u[onset.max(1) - 1][j]));
        let holds: Vec<Option<f64>> = d.hold_values.clone();
        differs += usize::from(holds != c.hold_values);
        correct += usize::from(d.predicted == truth_index(&d.modes, t.stuck));
    }
    let n = fixture().test.len();
    println!("per-observer onsets: {correct}/{n}, holds differ from the common onset in {differs}");
    assert!(differs > 0, "some hypotheses are dated differently");
    assert!(correct as f64 >= 0.85 * n as f64, "{correct}/{n}");
}
