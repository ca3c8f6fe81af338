//! Cost of training the networks: one epoch (training and validation) on the synthetic stand-in
//! for the twin, with burn's autodiff and with the hand-written gradients
//! (`trainer = "kernel"`), measured in the same run: the surrogate with the paper's architecture
//! and chunking (hidden 64, chunks of 100, two training threads), the classifier with the
//! group's (two LSTM(100) layers, dropout 0.1, batch 32, 100 steps). Ends with the ratios burn /
//! kernel from a plain in-process timer (median of 5 rounds).
//!
//! `cargo bench -p twinfault-learn --bench train`

#[path = "../tests/common/synthetic.rs"]
mod synthetic;

use std::time::{Duration, Instant};

use criterion::Criterion;
use twinfault_data::Trajectory;
use twinfault_learn::surrogate::Trainer;
use twinfault_learn::{ClassifierConfig, SurrogateConfig, train_classifier, train_surrogate};

fn config(trainer: Trainer) -> SurrogateConfig {
    SurrogateConfig {
        epochs: 1,
        batch_size: 16,
        train_threads: 2,
        trainer,
        quiet: true,
        ..Default::default()
    }
}

fn epoch(data: &[Trajectory], trainer: Trainer) {
    let (_, report) =
        train_surrogate(data, synthetic::DIAGNOSED, &config(trainer)).expect("a valid config");
    assert_eq!(report.epochs_run, 1);
}

fn classifier_epoch(data: &[Trajectory], trainer: Trainer) {
    let config = ClassifierConfig {
        epochs: 1,
        trainer,
        quiet: true,
        ..Default::default()
    };
    let (_, report) =
        train_classifier(data, synthetic::DIAGNOSED, &config).expect("a valid config");
    assert_eq!(report.epochs_run, 1);
}

/// Median seconds of `run` over 5 rounds.
fn median_seconds(run: impl Fn()) -> f64 {
    let mut times: Vec<f64> = (0..5)
        .map(|_| {
            let start = Instant::now();
            run();
            start.elapsed().as_secs_f64()
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[2]
}

fn main() {
    // 40 healthy 10-s trajectories: 32 train (two batches of 16), 8 validate.
    let data = synthetic::dataset(&[0], 40, 1000, 5);
    let mut c = Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(10))
        .configure_from_args();
    for (name, trainer) in [("burn", Trainer::Burn), ("kernel", Trainer::Kernel)] {
        c.bench_function(&format!("surrogate epoch {name} h64"), |b| {
            b.iter(|| epoch(&data, trainer))
        });
    }
    // 5 labels x 32 trajectories of 10 s: 130 train (five batches of 32 or fewer), 30 validate.
    let labelled = synthetic::dataset(&[0, 1, 2, 3, 4], 32, 1000, 7);
    for (name, trainer) in [("burn", Trainer::Burn), ("kernel", Trainer::Kernel)] {
        c.bench_function(&format!("classifier epoch {name} h100"), |b| {
            b.iter(|| classifier_epoch(&labelled, trainer))
        });
    }
    c.final_summary();

    let burn = median_seconds(|| epoch(&data, Trainer::Burn));
    let kernel = median_seconds(|| epoch(&data, Trainer::Kernel));
    println!(
        "surrogate, one epoch: burn {burn:.3} s, kernel {kernel:.3} s: burn / kernel = {:.1}x",
        burn / kernel
    );
    let burn = median_seconds(|| classifier_epoch(&labelled, Trainer::Burn));
    let kernel = median_seconds(|| classifier_epoch(&labelled, Trainer::Kernel));
    println!(
        "classifier, one epoch: burn {burn:.3} s, kernel {kernel:.3} s: burn / kernel = {:.1}x",
        burn / kernel
    );
}
