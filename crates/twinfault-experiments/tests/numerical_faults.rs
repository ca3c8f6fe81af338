//! Numerical faults never pass as a diagnosis: a model that returns NaN, a filter whose
//! covariance stops being positive definite. The bank goes on with the observers that still
//! work, names the ones that failed (observer, time, the filter's error) in the prediction's
//! `flag`, and reports `undecided` — counted wrong — when no observer it could pick is left.
//! Non-finite readings in a dataset are refused when it is read (`parquet_round_trip.rs`).

use std::path::Path;

use nalgebra::DMatrix;
use twinfault_data::{Condition, Trajectory};
use twinfault_experiments::evaluate::{
    BankInput, UNDECIDED, bank_predictions, metrics_from_pairs, run_bank, run_bank_with_onsets,
};
use twinfault_experiments::results::{parse_predictions_csv, predictions_csv};
use twinfault_filter::{BankConfig, Covariance, DecisionRule, DynamicsModel, EkfConfig, Mode};

const DT: f64 = 0.01;
const STEPS: usize = 200;
const MOTORS: usize = 2;

/// What goes wrong in [`Servo`].
#[derive(Debug, Clone, Copy, PartialEq)]
enum Fault {
    None,
    /// NaN predictions once motor 2's input passes 0.5 rad, as a surrogate driven outside the
    /// range it was trained on may give.
    NanAboveHalf,
    /// NaN predictions always.
    NanAlways,
    /// An exact state Jacobian of 1e200: the predicted covariance overflows and the innovation
    /// covariance is no longer positive definite.
    ExplodingJacobian,
}

/// Two first-order servos measured as `(q1, q2, q1 + q2)`.
#[derive(Debug, Clone)]
struct Servo {
    fault: Fault,
}

const GAIN: f64 = 0.2;

impl DynamicsModel for Servo {
    type Memory = ();
    fn state_dim(&self) -> usize {
        MOTORS
    }
    fn input_dim(&self) -> usize {
        MOTORS
    }
    fn measurement_dim(&self) -> usize {
        3
    }
    fn initial_memory(&self) {}
    fn transition(&mut self, _: &(), x: &[f64], u: &[f64], x_next: &mut [f64]) {
        for i in 0..MOTORS {
            x_next[i] = x[i] + GAIN * (u[i] - x[i]);
        }
        let poisoned = match self.fault {
            Fault::NanAboveHalf => u[1] > 0.5,
            Fault::NanAlways => true,
            Fault::None | Fault::ExplodingJacobian => false,
        };
        if poisoned {
            x_next[0] = f64::NAN;
        }
    }
    fn transition_jacobian(
        &mut self,
        memory: &(),
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
        dx: &mut DMatrix<f64>,
        du: Option<&mut DMatrix<f64>>,
    ) -> Option<()> {
        self.transition(memory, x, u, x_next);
        let slope = if self.fault == Fault::ExplodingJacobian {
            1e200
        } else {
            1.0 - GAIN
        };
        dx.fill(0.0);
        for i in 0..MOTORS {
            dx[(i, i)] = slope;
        }
        if let Some(du) = du {
            du.fill(0.0);
            for i in 0..MOTORS {
                du[(i, i)] = GAIN;
            }
        }
        Some(())
    }
    fn measure(&self, x: &[f64], z: &mut [f64]) {
        z[0] = x[0];
        z[1] = x[1];
        z[2] = x[0] + x[1];
    }
}

/// The state at step 0 is the first reading of the two joints.
struct FirstReading;

impl BankInput for FirstReading {
    fn initial_state(&self, tr: &Trajectory) -> Vec<f64> {
        tr.xyz[0][..MOTORS].to_vec()
    }
}

/// Motor 1 swings, motor 2 ramps from 0 to 1 rad; `stuck` holds motor 2 from step 10 on.
fn trajectory(id: u32, stuck: bool) -> Trajectory {
    let mut cmd = Vec::new();
    let mut pos = Vec::new();
    let mut xyz = Vec::new();
    let mut q = [0.0, 0.0];
    for k in 0..STEPS {
        let u = [0.3 * (k as f64 * DT * 3.0).sin(), k as f64 / STEPS as f64];
        let held = if stuck && k >= 10 { q[1] } else { u[1] };
        q = [q[0] + GAIN * (u[0] - q[0]), q[1] + GAIN * (held - q[1])];
        cmd.extend_from_slice(&u);
        pos.extend_from_slice(&q);
        xyz.push([q[0], q[1], q[0] + q[1]]);
    }
    let condition = if stuck {
        Condition::Stuck { motor: 2 }
    } else {
        Condition::Healthy
    };
    Trajectory {
        id,
        label: condition.id(MOTORS),
        fault_motor: stuck.then_some(2),
        fault_onset_s: stuck.then_some(10.0 * DT),
        seed: 0,
        n_joints: MOTORS,
        t: (0..STEPS).map(|k| k as f64 * DT).collect(),
        cmd,
        pos,
        xyz,
    }
}

fn config(decision: DecisionRule) -> BankConfig {
    BankConfig {
        ekf: EkfConfig {
            process_noise: Covariance::Isotropic(1e-8),
            measurement_noise: Covariance::Isotropic(1e-6),
            initial_covariance: Covariance::Isotropic(1e-6),
            ..EkfConfig::default()
        },
        modes: vec![
            Mode::Nominal,
            Mode::Stuck { input: 0 },
            Mode::Stuck { input: 1 },
        ],
        decision,
        ..BankConfig::default()
    }
}

fn name(label: u8) -> String {
    Condition::from_id(label, MOTORS).map_or_else(|| format!("label_{label}"), |c| c.name())
}

const LABELS: [u8; 3] = [0, 1, 2];

/// The prediction rows and (true, predicted) pairs of `fault`'s model on `trajectories`, the
/// stuck observers held from the true onset.
fn diagnose(
    fault: Fault,
    decision: DecisionRule,
    trajectories: &[Trajectory],
) -> (
    Vec<(usize, usize)>,
    Vec<twinfault_experiments::results::Prediction>,
) {
    let refs: Vec<&Trajectory> = trajectories.iter().collect();
    let onset = |_: &Trajectory| 9;
    let verdicts = run_bank_with_onsets(
        &Servo { fault },
        &FirstReading,
        &config(decision),
        MOTORS,
        &refs,
        Some(&onset),
        &|| {},
    )
    .expect("a numerical fault is no error of the run");
    bank_predictions("test", "bank", &LABELS, &name, MOTORS, DT, &refs, &verdicts)
}

#[test]
fn a_sound_model_gives_no_flags() {
    let data = [trajectory(0, false), trajectory(1, true)];
    let (pairs, rows) = diagnose(Fault::None, DecisionRule::ArgminAll, &data);
    assert_eq!(pairs, vec![(0, 0), (2, 2)]);
    assert!(rows.iter().all(|r| r.flag.is_empty()), "{rows:?}");
}

#[test]
fn observers_a_nan_model_breaks_are_named_and_the_others_decide() {
    // Motor 2 is stuck at its value of step 10 (~0.05 rad): only its observer keeps motor 2's
    // input below 0.5 rad; the nominal and motor-1 observers fail when the ramp passes it.
    let data = [trajectory(1, true)];
    let (pairs, rows) = diagnose(Fault::NanAboveHalf, DecisionRule::ArgminAll, &data);
    let r = &rows[0];
    assert_eq!(r.predicted_label, "motor_2_stuck", "{r:?}");
    assert_eq!(pairs, vec![(2, 2)]);
    assert!(
        r.flag.contains("healthy observer failed at")
            && r.flag.contains("motor_1_stuck observer failed at"),
        "{}",
        r.flag
    );
    assert!(
        r.flag.contains("non-finite value in predicted state"),
        "{}",
        r.flag
    );
    assert!(!r.flag.contains("motor_2_stuck observer"), "{}", r.flag);
    assert!(!r.flag.contains(UNDECIDED), "{}", r.flag);
    // The failure time is where motor 2's command passes 0.5 rad (step 101, t = 1.01 s).
    let at = r
        .flag
        .split("healthy observer failed at ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|s| s.parse::<f64>().ok())
        .expect("a time");
    assert!((at - 1.01).abs() < 0.015, "{at}");
    assert!(
        r.rmse[0].is_infinite() && r.rmse[2].is_finite(),
        "{:?}",
        r.rmse
    );
}

#[test]
fn when_every_observer_fails_the_label_is_undecided_and_counted_wrong() {
    let data = [trajectory(0, false), trajectory(1, true)];
    for fault in [Fault::NanAlways, Fault::ExplodingJacobian] {
        let (pairs, rows) = diagnose(fault, DecisionRule::ArgminAll, &data);
        for r in &rows {
            assert_eq!(r.predicted_label, UNDECIDED, "{fault:?}: {r:?}");
            assert!(r.flag.contains(UNDECIDED), "{}", r.flag);
            for observer in ["healthy", "motor_1_stuck", "motor_2_stuck"] {
                assert!(
                    r.flag.contains(&format!("{observer} observer failed at")),
                    "{fault:?}: {}",
                    r.flag
                );
            }
        }
        if fault == Fault::ExplodingJacobian {
            assert!(
                rows[0].flag.contains("not positive definite")
                    || rows[0].flag.contains("non-finite value in state Jacobian"),
                "{}",
                rows[0].flag
            );
        }
        // The healthy run would have been "right" had the rule's fallback (nominal) counted.
        let m = metrics_from_pairs(&pairs, LABELS.len(), 0.0);
        assert_eq!((m.correct, m.accuracy), (0, 0.0), "{fault:?}");
        assert_eq!(m.extra.predicted_outside_labels, Some(2), "{fault:?}");
        // The flag survives predictions.csv (commas in the filter's message included).
        let back = parse_predictions_csv(&predictions_csv(&rows), Path::new("p.csv")).unwrap();
        assert_eq!(back[0].predicted_label, UNDECIDED);
        assert!(back[0].flag.contains("undecided"), "{}", back[0].flag);
    }
}

#[test]
fn the_papers_rule_does_not_fall_back_to_a_failed_nominal_observer() {
    // No detection threshold: the paper's rule names the nominal mode unless it detects. The
    // nominal observer failed, so "healthy" has nothing behind it.
    let data = [trajectory(1, true)];
    let (pairs, rows) = diagnose(Fault::NanAboveHalf, DecisionRule::Threshold, &data);
    assert_eq!(rows[0].predicted_label, UNDECIDED, "{:?}", rows[0]);
    assert_eq!(pairs[0].1, usize::MAX);
}

#[test]
fn the_bank_without_a_known_onset_flags_too() {
    let data = [trajectory(0, false)];
    let refs: Vec<&Trajectory> = data.iter().collect();
    let verdicts = run_bank(
        &Servo {
            fault: Fault::NanAlways,
        },
        &FirstReading,
        &config(DecisionRule::Threshold),
        MOTORS,
        &refs,
        &|| {},
    )
    .unwrap();
    let d = &verdicts[0].diagnosis;
    assert!(d.is_undecided());
    assert_eq!(d.failed_observers().count(), 3);
}
