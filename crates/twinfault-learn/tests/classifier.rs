//! The LSTM classifier baseline on the synthetic stand-in for the twin: above chance on
//! stuck-motor classes, deterministic for a seed, bit-identical after save/load.

mod common;

use common::synthetic::{self, DIAGNOSED};
use twinfault_learn::{Classifier, ClassifierConfig, train_classifier};

const LABELS: [u8; 5] = [0, 1, 2, 3, 4];

fn small_config() -> ClassifierConfig {
    ClassifierConfig {
        hidden_size: 16,
        layers: 2,
        epochs: 2,
        batch_size: 8,
        downsample: 20,
        quiet: true,
        ..Default::default()
    }
}

#[test]
fn classifier_beats_chance_on_synthetic_stuck_motors() {
    // Healthy, motor 1 stuck, motor 2 stuck: three classes, chance 1/3.
    let labels = [0, 1, 2];
    let train = synthetic::dataset(&labels, 60, 1000, 3);
    let test = synthetic::dataset(&labels, 20, 1000, 4);
    let config = ClassifierConfig {
        hidden_size: 32,
        layers: 1,
        epochs: 30,
        batch_size: 16,
        learning_rate: 0.005,
        downsample: 10,
        patience: 30,
        quiet: true,
        ..Default::default()
    };
    let (classifier, report) = train_classifier(&train, DIAGNOSED, &config).unwrap();
    assert_eq!(report.classes, 3);
    assert_eq!(report.sequence_steps, 100);
    let accuracy = classifier.accuracy(&test).unwrap();
    assert!(accuracy > 0.5, "held-out accuracy {accuracy} (chance 1/3)");
    let pred = classifier.predict(&test[..5]).unwrap();
    for (label, p) in &pred {
        assert_eq!(p.len(), 3);
        assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-5);
        let best = p.iter().cloned().fold(f64::MIN, f64::max);
        assert_eq!(p[*label as usize], best);
    }
}

#[test]
fn classifier_is_deterministic_and_reload_is_bit_identical() {
    let train = synthetic::dataset(&LABELS, 4, 200, 5);
    let (a, ra) = train_classifier(&train, DIAGNOSED, &small_config()).unwrap();
    let (b, rb) = train_classifier(&train, DIAGNOSED, &small_config()).unwrap();
    let losses = |r: &twinfault_learn::classifier::ClassifierReport| -> Vec<u64> {
        r.history
            .iter()
            .flat_map(|e| [e.train_loss.to_bits(), e.val_loss.to_bits()])
            .collect()
    };
    assert_eq!(losses(&ra), losses(&rb));
    let bits = |c: &Classifier| -> Vec<u64> {
        c.predict(&train)
            .unwrap()
            .into_iter()
            .flat_map(|(_, p)| p.into_iter().map(f64::to_bits))
            .collect()
    };
    assert_eq!(bits(&a), bits(&b), "same seed, same model");
    let dir = tempfile::tempdir().unwrap();
    a.save(dir.path()).unwrap();
    let loaded = Classifier::load(dir.path()).unwrap();
    assert_eq!(loaded.classes(), 5);
    assert_eq!(loaded.config(), a.config());
    assert_eq!(bits(&loaded), bits(&a));
}

#[test]
fn one_label_is_a_data_error() {
    let train = synthetic::dataset(&[0], 4, 100, 6);
    let err = train_classifier(&train, DIAGNOSED, &small_config()).unwrap_err();
    assert!(err.to_string().contains("distinct labels"), "{err}");
}

#[test]
fn the_hand_written_gradients_train_as_burn_does_and_save_like_it() {
    // The kernel trainer against burn's autodiff, both poolings, with dropout: the same
    // losses and accuracies epoch by epoch up to rounding (the same split, batches and masks),
    // deterministic, and a model that saves, loads and predicts like burn's up to that
    // rounding; the trainer is saved with the model.
    use twinfault_learn::classifier::{ClassifierReport, Pooling};
    use twinfault_learn::surrogate::Trainer;
    let train = synthetic::dataset(&LABELS, 8, 400, 11);
    for pooling in [Pooling::Last, Pooling::Mean] {
        let burn = ClassifierConfig {
            epochs: 3,
            dropout: 0.2,
            pooling,
            patience: 10,
            ..small_config()
        };
        let kernel = ClassifierConfig {
            trainer: Trainer::Kernel,
            ..burn.clone()
        };
        let (cb, rb) = train_classifier(&train, DIAGNOSED, &burn).unwrap();
        let (ck, rk) = train_classifier(&train, DIAGNOSED, &kernel).unwrap();
        let (_, again) = train_classifier(&train, DIAGNOSED, &kernel).unwrap();
        let figures = |r: &ClassifierReport| -> Vec<f64> {
            r.history
                .iter()
                .flat_map(|e| [e.train_loss, e.train_accuracy, e.val_loss, e.val_accuracy])
                .collect()
        };
        assert_eq!(figures(&rk), figures(&again), "deterministic");
        assert_ne!(figures(&rk), figures(&rb), "its own rounding");
        for (k, b) in figures(&rk).iter().zip(figures(&rb)) {
            assert!(
                (k - b).abs() <= 1e-4 * b.abs().max(1.0),
                "{pooling:?}: {k} vs {b}"
            );
        }
        assert_eq!(rk.best_epoch, rb.best_epoch);
        assert_eq!(rk.val_ids, rb.val_ids, "the same split");

        let dir = tempfile::tempdir().unwrap();
        ck.save(dir.path()).unwrap();
        let loaded = Classifier::load(dir.path()).unwrap();
        assert_eq!(loaded.config().trainer, Trainer::Kernel);
        let (pl, pk, pb) = (
            loaded.predict(&train).unwrap(),
            ck.predict(&train).unwrap(),
            cb.predict(&train).unwrap(),
        );
        assert_eq!(pl, pk, "the loaded model is the trained one");
        let worst = pk
            .iter()
            .zip(&pb)
            .flat_map(|((_, p), (_, q))| p.iter().zip(q).map(|(a, b)| (a - b).abs()))
            .fold(0.0f64, f64::max);
        assert!(worst < 1e-3, "{pooling:?}: probabilities differ by {worst}");
    }
}
