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
