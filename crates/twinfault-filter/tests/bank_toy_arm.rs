//! The diagnosis bank on a toy arm (see `toy_arm`): detection, isolation, the online bank,
//! determinism, traces and the decision rules. Calibrated on healthy trajectories only,
//! evaluated on fresh ones.

mod common;
mod toy_arm;

use common::ServoArm;
use toy_arm::*;
use twinfault_filter::{
    BankConfig, DecisionRule, Event, Mode, ObserverBank, OnlineBank, OnsetSource,
};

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
fn an_onset_after_an_early_alarm_is_diagnosed_not_a_panic() {
    // A detector so sensitive that it alarms within the first steps, and stuck observers dated
    // at the end of the run: the onset lies after the alarm. The isolation replay must start at
    // the onset (it indexed the residuals from the onset to the alarm, and panicked).
    let mut cfg = base_config(BankConfig::standard_modes(3), Vec::new());
    cfg.onset = OnsetSource::EndOfRun;
    cfg.detection.threshold = Some(1e-9);
    let mut bank = ObserverBank::new(ServoArm::new(true), &cfg).unwrap();
    for t in fixture().test.iter().take(8) {
        let d = bank.diagnose(&t.x0, &t.u, &t.z).unwrap();
        let alarm = d.detection_step.expect("a threshold of 1e-9 alarms");
        let onset = d.onset_estimate.expect("dated at the end of the run");
        assert!(alarm < onset, "alarm {alarm}, onset {onset}");
        assert!(d.predicted < bank.modes().len());
        if let Some(k) = d.isolation_step {
            assert!(k >= onset, "isolated at {k} before the onset {onset}");
        }
    }
}
