//! Cross-fitting nine_class: the two fold experiments test on disjoint halves of the 90 real
//! runs (5 per label each), `fit-servo` on a fold experiment fits on exactly the other half, and
//! the values written into each fold's configuration are the ones that fit gives — so nothing
//! in them was tuned by hand or on the runs the fold tests on (and paper.toml's missed
//! movements are its own fit's, on the labels it does not test).

use std::path::{Path, PathBuf};

use twinfault_data::GlitchPolicy;
use twinfault_experiments::ExperimentConfig;
use twinfault_experiments::datasets::{import_recordings, tested_runs};
use twinfault_experiments::servo_fit::fit_servo;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn config(name: &str) -> PathBuf {
    repo().join("experiments").join(name)
}

/// The deadband grid the fold configurations name in their header.
const DEADBANDS: [f64; 14] = [
    0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0,
];

#[test]
fn the_folds_are_disjoint_stratified_halves() {
    let folds: Vec<_> = (0..2)
        .map(|f| ExperimentConfig::load(&config(&format!("nine_class_fold{f}.toml"))).unwrap())
        .collect();
    let recordings = import_recordings(&folds[0], GlitchPolicy::Drop)
        .unwrap()
        .unwrap()
        .trajectories;
    assert_eq!(recordings.len(), 90);
    let tested: Vec<Vec<bool>> = folds.iter().map(|e| tested_runs(e, &recordings)).collect();
    for (i, t) in recordings.iter().enumerate() {
        assert!(
            tested[0][i] != tested[1][i],
            "run {} in both or neither",
            t.id
        );
    }
    for (f, fold) in tested.iter().enumerate() {
        for label in 0..9u8 {
            let n = recordings
                .iter()
                .zip(fold)
                .filter(|(t, x)| t.label == label && **x)
                .count();
            assert_eq!(n, 5, "fold {f}, label {label}");
        }
    }
}

#[test]
fn each_fold_carries_the_values_fitted_on_the_other() {
    for f in 0..2 {
        let exp = ExperimentConfig::load(&config(&format!("nine_class_fold{f}.toml"))).unwrap();
        let recordings = import_recordings(&exp, GlitchPolicy::Drop)
            .unwrap()
            .unwrap()
            .trajectories;
        let tested = tested_runs(&exp, &recordings);
        let fit = fit_servo(&exp, &recordings, &[0.0], &DEADBANDS).unwrap();
        // Fitted on the other fold only.
        let held_out: Vec<u32> = recordings
            .iter()
            .zip(&tested)
            .filter(|(_, t)| !**t)
            .map(|(r, _)| r.id)
            .collect();
        assert_eq!(fit.runs, held_out, "fold {f}");
        assert_eq!(fit.runs.len(), 45);
        let twin = &exp.config.twin;
        assert_eq!(
            twin.servo.deadband_deg, fit.rows[fit.best_end].deadband_deg,
            "fold {f}: twin.servo.deadband_deg"
        );
        let per_motor: Vec<f64> = fit
            .best_end_per_motor
            .iter()
            .map(|i| fit.rows[i.unwrap()].deadband_deg)
            .collect();
        let span = [
            per_motor.iter().copied().fold(f64::INFINITY, f64::min),
            per_motor.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        ];
        assert_eq!(
            twin.randomization.deadband_deg,
            Some(span),
            "fold {f}: twin.randomization.deadband_deg"
        );
        assert_eq!(
            twin.commands.missed_movement_probability, fit.missed_movement_probability,
            "fold {f}: twin.commands.missed_movement_probability"
        );
        let offset = fit
            .offset
            .as_ref()
            .expect("steady-state-error runs held out");
        assert_eq!(
            twin.faults.offset_units, offset.offset_units,
            "fold {f}: twin.faults.offset_units"
        );
        // The offset observers' variance is the fault's mean square, E[δ²] = (a² + ab + b²)/3.
        let rad = 240.0 / 1000.0 * std::f64::consts::PI / 180.0;
        let [a, b] = offset.offset_units.map(|u| u * rad);
        let mean_square = (a * a + a * b + b * b) / 3.0;
        let variance = exp.config.bank.filter.augmented.offset_initial_variance;
        assert!(
            (variance - mean_square).abs() < 0.005 * mean_square,
            "fold {f}: offset_initial_variance {variance}, the fault's E[δ²] {mean_square}"
        );
    }
}

/// paper.toml's missed movements are the ones `fit-servo` gives on its held-out runs (labels
/// 5-8), at its nominal servo (the grid's best point over all motors, `twin.servo`).
#[test]
fn the_paper_twin_carries_the_fitted_missed_movements() {
    let exp = ExperimentConfig::load(&config("paper.toml")).unwrap();
    let recordings = import_recordings(&exp, GlitchPolicy::Drop)
        .unwrap()
        .unwrap()
        .trajectories;
    let servo = &exp.config.twin.servo;
    let fit = fit_servo(&exp, &recordings, &[servo.delay_s], &[servo.deadband_deg]).unwrap();
    assert_eq!(fit.runs.len(), 40);
    assert_eq!(
        exp.config.twin.commands.missed_movement_probability,
        fit.missed_movement_probability
    );
    // The base servo is the one that misses movements beyond the twin's baseline.
    assert!(fit.missed_movement_probability[0] > 0.0);
}

/// Pooling a results folder with itself is refused: its real runs would count twice.
#[test]
fn pooling_overlapping_folds_is_refused() {
    let smoke = repo().join("results/smoke");
    let err = twinfault_experiments::pool::pool(&[smoke.clone(), smoke])
        .unwrap_err()
        .to_string();
    assert!(err.contains("not disjoint"), "{err}");
    assert!(err.contains("predictions.csv"), "{err}");
}

/// The committed pooled result is the pool of the committed folds.
#[test]
fn the_committed_pool_is_the_pool_of_the_committed_folds() {
    let results = repo().join("results");
    let folds = [0, 1].map(|f| results.join(format!("nine_class_fold{f}")));
    let pooled = twinfault_experiments::pool::pool(&folds).unwrap();
    let committed: twinfault_experiments::pool::Pooled = serde_json::from_str(
        &std::fs::read_to_string(results.join("nine_class_crossfit/pooled.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(pooled.test_sets, committed.test_sets);
    assert_eq!(pooled.experiments, ["nine_class_fold0", "nine_class_fold1"]);
    let real = &pooled.test_sets["real_2024_10_03"];
    for m in real.methods.values() {
        assert_eq!(m.n, 90);
        let diagonal: usize = (0..9).map(|i| m.confusion[i][i]).sum();
        assert_eq!(diagonal, m.correct);
    }
}
