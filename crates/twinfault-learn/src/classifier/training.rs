//! Training the classifier baseline: cross-entropy, Adam, early stopping on the validation loss
//! (the kept model is the one of the best validation loss).

use std::collections::BTreeMap;
use std::time::Instant;

use burn::module::Module;
use burn::nn::loss::CrossEntropyLossConfig;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Int, Tensor, TensorData};
use indicatif::{ProgressBar, ProgressStyle};
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};
use twinfault_data::Trajectory;

use crate::backend::{inference_device, training_device};
use crate::backprop::Weights;
use crate::classifier::backprop::KernelTrainer;
use crate::classifier::config::ClassifierConfig;
use crate::classifier::data::{Standardization, check_trajectories, feature_dim, pack};
use crate::classifier::model::{Classifier, ClassifierNet, Masks};
use crate::error::LearnError;
use crate::surrogate::config::Trainer;

/// Losses and accuracies of one epoch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ClassifierEpoch {
    /// 1-based epoch.
    pub epoch: usize,
    /// Mean training cross-entropy.
    pub train_loss: f64,
    /// Training accuracy (with dropout active).
    pub train_accuracy: f64,
    /// Validation cross-entropy.
    pub val_loss: f64,
    /// Validation accuracy.
    pub val_accuracy: f64,
    /// Seconds since training started, at the end of this epoch.
    pub elapsed_s: f64,
}

/// What happened during training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassifierReport {
    /// Number of classes (largest label + 1).
    pub classes: usize,
    /// Training trajectories.
    pub train_trajectories: usize,
    /// Validation trajectories.
    pub val_trajectories: usize,
    /// Ids of the validation trajectories.
    pub val_ids: Vec<u32>,
    /// Sequence length after downsampling (of the first training trajectory).
    pub sequence_steps: usize,
    /// Epochs that ran.
    pub epochs_run: usize,
    /// Epoch of the kept model.
    pub best_epoch: usize,
    /// Its validation loss.
    pub best_val_loss: f64,
    /// Its validation accuracy.
    pub best_val_accuracy: f64,
    /// Whether patience or the time guard ended training early.
    pub stopped_early: bool,
    /// Wall-clock training time (s).
    pub seconds: f64,
    /// Per-epoch figures.
    pub history: Vec<ClassifierEpoch>,
}

/// Trains the classifier on `trajectories` (any labels; the class count is the largest label
/// + 1), whose first `diagnosed` joint columns are the diagnosed motors.
pub fn train_classifier(
    trajectories: &[Trajectory],
    diagnosed: usize,
    config: &ClassifierConfig,
) -> Result<(Classifier, ClassifierReport), LearnError> {
    config.check()?;
    let all: Vec<&Trajectory> = trajectories.iter().collect();
    check_trajectories(&all, diagnosed)?;
    let classes = all
        .iter()
        .map(|t| t.label as usize)
        .max()
        .map_or(0, |l| l + 1);
    let mut by_label: BTreeMap<u8, Vec<&Trajectory>> = BTreeMap::new();
    for t in &all {
        by_label.entry(t.label).or_default().push(t);
    }
    if by_label.len() < 2 {
        return Err(LearnError::Data {
            problem: format!(
                "{} distinct labels; a classifier needs at least 2",
                by_label.len()
            ),
        });
    }
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(config.seed);
    let (mut train, mut val) = (Vec::new(), Vec::new());
    for group in by_label.values_mut() {
        group.shuffle(&mut rng);
        let n_val = if group.len() >= 2 {
            ((group.len() as f64 * config.validation_fraction).round() as usize)
                .clamp(1, group.len() - 1)
        } else {
            0
        };
        val.extend(group.drain(..n_val));
        train.append(group);
    }
    if val.is_empty() {
        return Err(LearnError::Data {
            problem: "no label has 2 trajectories: nothing to validate on".into(),
        });
    }
    let stats = Standardization::fit(&train, diagnosed, config.downsample);
    let f = feature_dim(diagnosed);
    let train_x: Vec<Vec<f32>> = train
        .iter()
        .map(|t| stats.features(t, config.downsample))
        .collect();
    let val_x: Vec<Vec<f32>> = val
        .iter()
        .map(|t| stats.features(t, config.downsample))
        .collect();
    let train_y: Vec<i64> = train.iter().map(|t| i64::from(t.label)).collect();
    let val_y: Vec<i64> = val.iter().map(|t| i64::from(t.label)).collect();

    let device = training_device();
    device.seed(config.seed);
    let valid_device = inference_device();
    let mut net = ClassifierNet::new(
        &mut rng,
        f,
        config.hidden_size,
        config.layers,
        classes,
        &device,
    );
    let mut optim = AdamConfig::new().init();
    let mut kernel = (config.trainer == Trainer::Kernel).then(|| KernelTrainer::new(&net));
    let loss_fn = CrossEntropyLossConfig::new().init(&device);
    let val_loss_fn = CrossEntropyLossConfig::new().init(&valid_device);

    let bar = if config.quiet {
        ProgressBar::hidden()
    } else {
        let bar = ProgressBar::new(config.epochs as u64);
        bar.set_style(
            ProgressStyle::with_template("classifier {bar:30} {pos}/{len} epochs {elapsed} {msg}")
                .expect("a valid progress template"),
        );
        bar
    };
    let start = Instant::now();
    let mut history = Vec::new();
    let mut best: Option<(f64, f64, usize, Kept)> = None;
    let mut since_best = 0;
    let mut stopped_early = false;
    let mut order: Vec<usize> = (0..train.len()).collect();
    for epoch in 1..=config.epochs {
        order.shuffle(&mut rng);
        let (mut loss_sum, mut hits, mut seen) = (0.0, 0usize, 0usize);
        for chunk in order.chunks(config.batch_size) {
            let seqs: Vec<&Vec<f32>> = chunk.iter().map(|&i| &train_x[i]).collect();
            let (data, steps) = pack(&seqs, f);
            let labels: Vec<i64> = chunk.iter().map(|&i| train_y[i]).collect();
            let masks = Masks {
                rng: &mut rng,
                prob: config.dropout,
            };
            seen += chunk.len();
            if let Some(k) = kernel.as_mut() {
                let (sum, right) = k.step(
                    &data,
                    steps,
                    &labels,
                    config.pooling,
                    masks,
                    config.learning_rate,
                );
                loss_sum += sum;
                hits += right;
                continue;
            }
            let x = Tensor::from_data(TensorData::new(data, [chunk.len(), steps, f]), &device);
            let y: Tensor<1, Int> =
                Tensor::from_data(TensorData::new(labels.clone(), [chunk.len()]), &device);
            let logits = net.forward(x, config.pooling, Some(masks));
            hits += count_hits(logits.clone(), &labels);
            let loss = loss_fn.forward(logits, y);
            loss_sum += f64::from(loss.clone().into_scalar::<f32>()) * chunk.len() as f64;
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            net = optim.step(config.learning_rate, net, grads);
        }
        let (val_loss, val_accuracy, kept) = match kernel.as_mut() {
            Some(k) => {
                let (loss, acc) = evaluate(&val_x, &val_y, f, |data, steps, labels| {
                    k.evaluate(&data, steps, &labels, config.pooling)
                });
                (loss, acc, Kept::Weights(k.weights.clone()))
            }
            None => {
                let valid = net.valid();
                let (loss, acc) = evaluate_burn(&valid, &val_x, &val_y, f, config, &val_loss_fn);
                (loss, acc, Kept::Net(valid))
            }
        };
        let stats_e = ClassifierEpoch {
            epoch,
            train_loss: loss_sum / seen as f64,
            train_accuracy: hits as f64 / seen as f64,
            val_loss,
            val_accuracy,
            elapsed_s: start.elapsed().as_secs_f64(),
        };
        history.push(stats_e);
        let line = format!(
            "loss {:.3} acc {:.3} val loss {:.3} val acc {:.3}",
            stats_e.train_loss, stats_e.train_accuracy, val_loss, val_accuracy
        );
        crate::log::epoch(config.quiet, "classifier", epoch, config.epochs, &line);
        bar.set_message(line);
        bar.inc(1);
        if best.as_ref().is_none_or(|b| val_loss < b.0) {
            best = Some((val_loss, val_accuracy, epoch, kept));
            since_best = 0;
        } else {
            since_best += 1;
        }
        if since_best >= config.patience || stats_e.elapsed_s > config.max_train_seconds {
            stopped_early = epoch < config.epochs;
            break;
        }
    }
    bar.finish_and_clear();
    let (best_val_loss, best_val_accuracy, best_epoch, kept) =
        best.expect("at least one epoch ran");
    let best_net = match kept {
        Kept::Net(net) => net,
        Kept::Weights(w) => w.to_net(&valid_device),
    };
    let report = ClassifierReport {
        classes,
        train_trajectories: train.len(),
        val_trajectories: val.len(),
        val_ids: val.iter().map(|t| t.id).collect(),
        sequence_steps: train_x[0].len() / f,
        epochs_run: history.len(),
        best_epoch,
        best_val_loss,
        best_val_accuracy,
        stopped_early,
        seconds: start.elapsed().as_secs_f64(),
        history,
    };
    Ok((
        Classifier {
            net: best_net,
            stats,
            config: config.clone(),
            classes,
        },
        report,
    ))
}

/// The model of the best validation loss so far.
enum Kept {
    /// burn's network, on the inference device.
    Net(ClassifierNet),
    /// The kernel trainer's weights.
    Weights(Weights),
}

fn count_hits(logits: Tensor<2>, labels: &[i64]) -> usize {
    let pred: Vec<i64> = logits
        .argmax(1)
        .into_data()
        .convert::<i64>()
        .try_to_vec()
        .expect("argmax gives integers");
    pred.iter().zip(labels).filter(|(p, l)| p == l).count()
}

/// The mean loss and the accuracy of `batch` (a packed chunk's data, steps and labels, giving
/// its summed loss and right decisions) over `xs`, in chunks of 128.
fn evaluate(
    xs: &[Vec<f32>],
    ys: &[i64],
    f: usize,
    mut batch: impl FnMut(Vec<f32>, usize, Vec<i64>) -> (f64, usize),
) -> (f64, f64) {
    let (mut loss_sum, mut hits) = (0.0, 0usize);
    let idx: Vec<usize> = (0..xs.len()).collect();
    for chunk in idx.chunks(128) {
        let seqs: Vec<&Vec<f32>> = chunk.iter().map(|&i| &xs[i]).collect();
        let (data, steps) = pack(&seqs, f);
        let labels: Vec<i64> = chunk.iter().map(|&i| ys[i]).collect();
        let (sum, right) = batch(data, steps, labels);
        loss_sum += sum;
        hits += right;
    }
    (loss_sum / xs.len() as f64, hits as f64 / xs.len() as f64)
}

/// [`evaluate`] with burn's forward pass of `net`.
fn evaluate_burn(
    net: &ClassifierNet,
    xs: &[Vec<f32>],
    ys: &[i64],
    f: usize,
    config: &ClassifierConfig,
    loss_fn: &burn::nn::loss::CrossEntropyLoss,
) -> (f64, f64) {
    let device = inference_device();
    evaluate(xs, ys, f, |data, steps, labels| {
        let n = labels.len();
        let x = Tensor::from_data(TensorData::new(data, [n, steps, f]), &device);
        let y: Tensor<1, Int> = Tensor::from_data(TensorData::new(labels.clone(), [n]), &device);
        let logits = net.forward(x, config.pooling, None);
        let right = count_hits(logits.clone(), &labels);
        let loss = f64::from(loss_fn.forward(logits, y).into_scalar::<f32>()) * n as f64;
        (loss, right)
    })
}
