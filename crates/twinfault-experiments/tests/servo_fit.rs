//! `fit_servo` recovers the delay and deadband of twin runs made with known values, uses only the
//! runs the experiment does not test on, and refuses to fit when every run is a test run.

use std::path::Path;

use twinfault_data::Condition;
use twinfault_experiments::ExperimentConfig;
use twinfault_experiments::servo_fit::fit_servo;
use twinfault_twin::{TrajectorySpec, simulate};

const TOML: &str = r#"
name = "fit"
[robot]
urdf = "../robots/armpi_fpv/armpi_fpv.urdf"
[dataset]
labels = ["healthy", "motor_1_stuck", "motor_2_stuck", "motor_3_stuck", "motor_4_stuck"]
[real]
recordings = "../robots/armpi_fpv/recordings/2024-10-03"
labels = ["healthy", "motor_1_stuck", "motor_2_stuck", "motor_3_stuck", "motor_4_stuck"]
"#;

#[test]
fn the_fit_recovers_known_servo_timing_from_held_out_runs_only() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../experiments/__fit__.toml");
    let exp = ExperimentConfig::from_toml(TOML, &path).unwrap();
    // "Recordings" made by the twin itself with a known servo: no noise, no randomization.
    let mut truth = exp.config.twin.clone();
    truth.servo.delay_s = 0.04;
    truth.servo.deadband_deg = 0.5;
    truth.noise.xyz_std = 0.0;
    truth.noise.quantize = false;
    truth.randomization.servo_gain = [1.0, 1.0];
    truth.randomization.max_torque = [1.0, 1.0];
    truth.randomization.mass = [1.0, 1.0];
    let mut conditions = vec![Condition::Healthy, Condition::Healthy];
    conditions.extend((1..=4).map(|motor| Condition::SteadyStateError { motor }));
    let runs: Vec<_> = conditions
        .iter()
        .enumerate()
        .map(|(i, &condition)| {
            let spec = TrajectorySpec {
                id: i as u32,
                condition,
                seed: 1000 + i as u64,
            };
            simulate(&exp.robot, &truth, 4, &spec)
        })
        .collect();
    let fit = fit_servo(&exp, &runs, &[0.0, 0.02, 0.04, 0.06], &[0.0, 0.5, 1.0]).unwrap();
    // The healthy runs are test runs of this experiment: never used.
    assert_eq!(fit.runs, vec![2, 3, 4, 5]);
    // Each motor is left out of the run in which it is the faulty one.
    assert_eq!(fit.motor_runs, vec![3, 3, 3, 3]);
    assert_eq!(fit.rows.len(), 12);
    let best = &fit.rows[fit.best];
    assert_eq!(
        (best.delay_s, best.deadband_deg),
        (0.04, 0.5),
        "{}",
        fit.to_csv()
    );
    let worst = fit.rows.iter().map(|r| r.all_deg).fold(0.0, f64::max);
    assert!(best.all_deg < 0.25 * worst, "{}", fit.to_csv());

    // Nothing held out: refused, naming the file and the key.
    let err = fit_servo(&exp, &runs[..2], &[0.0], &[0.0])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("__fit__.toml") && err.contains("real.labels"),
        "{err}"
    );
    let err = fit_servo(&exp, &runs, &[], &[0.0]).unwrap_err().to_string();
    assert!(err.contains("delays_s"), "{err}");
    let err = fit_servo(&exp, &runs, &[0.0], &[f64::NAN])
        .unwrap_err()
        .to_string();
    assert!(err.contains("deadbands_deg"), "{err}");
}

#[test]
fn the_fit_recovers_a_known_rate_of_missed_movements() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../experiments/__fit__.toml");
    let exp = ExperimentConfig::from_toml(TOML, &path).unwrap();
    // Twin "recordings" in which motor 1 ignores 30 % of its movements and the others none:
    // 40 steady-state-error runs (held out: the experiment tests labels 0-4), none with motor 1
    // faulty so that it is timed in all of them.
    let mut truth = exp.config.twin.clone();
    truth.commands.missed_movement_probability = vec![0.3, 0.0, 0.0, 0.0];
    let runs: Vec<_> = (0..40u32)
        .map(|i| {
            let spec = TrajectorySpec {
                id: i,
                condition: Condition::SteadyStateError {
                    motor: 2 + (i % 3) as u8,
                },
                seed: 2000 + u64::from(i),
            };
            simulate(&exp.robot, &truth, 4, &spec)
        })
        .collect();
    let fit = fit_servo(&exp, &runs, &[0.0], &[0.0]).unwrap();
    let missed = &fit.missed_movements;
    assert_eq!(missed.opportunities.len(), 4);
    assert!(missed.opportunities[0] >= 60, "{missed:?}");
    // The experiment's own twin has no late movements and no logger pauses: it counts none.
    assert_eq!(fit.baseline_missed_movements.missed, vec![0; 4]);
    assert_eq!(fit.baseline_missed_movements, fit.twin_missed_movements);
    let p = &fit.missed_movement_probability;
    assert!((p[0] - 0.3).abs() <= 0.12, "{p:?} from {missed:?}");
    assert_eq!(p[1..], [0.0; 3], "{missed:?}");
}
