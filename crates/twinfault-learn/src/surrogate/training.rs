//! Training the surrogate on healthy trajectories.
//!
//! Truncated back-propagation through time over whole trajectories, `batch_size` of them side by
//! side: each is run from its first step with zero memory (as the filter runs it), the memory
//! carried across chunks of `rollout_steps` steps (detached between chunks, one Adam step per
//! chunk; the first chunk's length is drawn at random each epoch so chunk boundaries move). Per
//! chunk:
//! - the one-step loss is the mean squared error of the head output against its target
//!   (normalized increment, or normalized state) with the true previous state as input — what
//!   the EKF does, feeding back its corrected estimate;
//! - the closed-loop loss is the mean squared normalized state error of a free run started from
//!   the true state and the teacher-forced memory at the chunk's first step, feeding the model its
//!   own predictions — what a drifting surrogate is punished for. Both branches share the same
//!   tensor ops (the batch is doubled).
//!
//! Total: `one_step + rollout_weight * rollout`, on training and validation alike. Early stopping
//! keeps the model of the best validation loss.
//!
//! The gradients come from burn's autodiff, or with `trainer = "kernel"` from the hand-written
//! forward and backward pass of `backprop` (the same data order, draws, chunks, validation and
//! stopping; only the arithmetic's rounding differs).

use std::time::Instant;

use burn::grad_clipping::GradientClippingConfig;
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsAccumulator, GradientsParams};
use burn::tensor::Device;
use indicatif::{ProgressBar, ProgressStyle};
use rand::rngs::Xoshiro256PlusPlus;
use rand::seq::SliceRandom;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};
use twinfault_data::Trajectory;

use crate::backend::{inference_device, training_device};
use crate::error::LearnError;
use crate::surrogate::backprop::{KernelTrainer, Weights};
use crate::surrogate::config::{SurrogateConfig, Trainer};
use crate::surrogate::data::{
    Normalization, Prepared, WindowBatch, check_trajectories, pack, prepare, state_dim,
};
use crate::surrogate::model::{OutputTensors, Surrogate, SurrogateNet, chunk_loss};

/// Why training stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// All configured epochs ran.
    Epochs,
    /// The validation loss did not improve for `patience` epochs.
    EarlyStopping,
    /// `max_train_seconds` was reached.
    TimeLimit,
}

impl StopReason {
    /// The name it serializes to (`epochs`, `early_stopping`, `time_limit`).
    pub fn name(self) -> &'static str {
        match self {
            StopReason::Epochs => "epochs",
            StopReason::EarlyStopping => "early_stopping",
            StopReason::TimeLimit => "time_limit",
        }
    }
}

/// Losses of one epoch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpochStats {
    /// 1-based epoch.
    pub epoch: usize,
    /// Mean training loss (`one_step + rollout_weight * rollout`).
    pub train_loss: f64,
    /// Mean training one-step loss.
    pub train_one_step: f64,
    /// Mean training rollout loss.
    pub train_rollout: f64,
    /// Validation loss.
    pub val_loss: f64,
    /// Validation one-step loss.
    pub val_one_step: f64,
    /// Validation rollout loss.
    pub val_rollout: f64,
    /// Seconds since training started, at the end of this epoch.
    pub elapsed_s: f64,
}

/// What happened during training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainReport {
    /// Healthy trajectories used for training.
    pub train_trajectories: usize,
    /// Healthy trajectories held out for validation.
    pub val_trajectories: usize,
    /// Ids of the validation trajectories.
    pub val_ids: Vec<u32>,
    /// Epochs that ran.
    pub epochs_run: usize,
    /// Epoch of the kept model.
    pub best_epoch: usize,
    /// Its validation loss.
    pub best_val_loss: f64,
    /// Why training stopped.
    pub stopped: StopReason,
    /// Wall-clock training time (s).
    pub seconds: f64,
    /// Per-epoch losses.
    pub history: Vec<EpochStats>,
}

/// Trains a surrogate on the healthy (label 0) trajectories of `trajectories`, whose first
/// `diagnosed` joint columns are the diagnosed motors.
pub fn train_surrogate(
    trajectories: &[Trajectory],
    diagnosed: usize,
    config: &SurrogateConfig,
) -> Result<(Surrogate, TrainReport), LearnError> {
    config.check()?;
    let healthy: Vec<&Trajectory> = trajectories.iter().filter(|t| t.label == 0).collect();
    if healthy.len() < 2 {
        return Err(LearnError::Data {
            problem: format!(
                "{} healthy (label 0) trajectories; at least 2 are needed (train + validation)",
                healthy.len()
            ),
        });
    }
    check_trajectories(&healthy, diagnosed, 2)?;
    let (n, m) = (state_dim(diagnosed), diagnosed);

    let mut rng = Xoshiro256PlusPlus::seed_from_u64(config.seed);
    let mut order: Vec<usize> = (0..healthy.len()).collect();
    order.shuffle(&mut rng);
    let n_val = ((healthy.len() as f64 * config.validation_fraction).round() as usize)
        .clamp(1, healthy.len() - 1);
    let (val_idx, train_idx) = order.split_at(n_val);
    let train: Vec<&Trajectory> = train_idx.iter().map(|&i| healthy[i]).collect();
    let val: Vec<&Trajectory> = val_idx.iter().map(|&i| healthy[i]).collect();

    let norm = Normalization::fit(&train, diagnosed);
    let prep = |set: &[&Trajectory]| -> Vec<Prepared> {
        set.iter()
            .map(|t| prepare(t, &norm, config.output))
            .collect()
    };
    let train_prep = prep(&train);
    let val_prep = prep(&val);

    let device = training_device();
    device.seed(config.seed);
    let valid_device = inference_device();
    let mut net = SurrogateNet::new(&mut rng, n, m, config.hidden_size, config.layers, &device);
    let out_train = OutputTensors::new(&norm, config.output, &device);
    let out_valid = OutputTensors::new(&norm, config.output, &valid_device);

    let mut adam = AdamConfig::new();
    if config.grad_clip > 0.0 {
        adam = adam.with_grad_clipping(Some(GradientClippingConfig::Norm(config.grad_clip as f32)));
    }
    let mut optim = adam.init();
    let mut kernel =
        (config.trainer == Trainer::Kernel).then(|| KernelTrainer::new(&net, &norm, config));

    let bar = if config.quiet {
        ProgressBar::hidden()
    } else {
        let bar = ProgressBar::new(config.epochs as u64);
        bar.set_style(
            ProgressStyle::with_template("surrogate {bar:30} {pos}/{len} epochs {elapsed} {msg}")
                .expect("a valid progress template"),
        );
        bar
    };

    let start = Instant::now();
    let mut history = Vec::new();
    let mut best: Option<(f64, usize, Kept)> = None;
    let mut since_best = 0;
    let mut stopped = StopReason::Epochs;
    for epoch in 1..=config.epochs {
        let learning_rate = config.epoch_learning_rate(epoch);
        let mut carry = None;
        let mut order: Vec<usize> = (0..train_prep.len()).collect();
        order.shuffle(&mut rng);
        let (mut sum1, mut sum_r, mut weight) = (0.0, 0.0, 0.0);
        for group in order.chunks(config.batch_size) {
            let first = rng.random_range(1..=config.rollout_steps);
            if let Some(k) = kernel.as_mut() {
                let (s1, sr, w) =
                    k.train_group(&train_prep, group, first, learning_rate, config, n, m);
                sum1 += s1;
                sum_r += sr;
                weight += w;
                continue;
            }
            let steps = group_steps(&train_prep, group);
            if config.train_threads > 1 && group.len() > 1 {
                let parts = shares(group, config.train_threads);
                let mut carries: Vec<Option<Vec<crate::lstm::CellState>>> = vec![None; parts.len()];
                let mut each: Vec<_> = parts
                    .iter()
                    .map(|p| chunks(&train_prep, p, steps, config.rollout_steps, first, n, m))
                    .collect();
                // Every share has the same chunks (the group's shortest trajectory bounds them).
                while let Some(batches) = each
                    .iter_mut()
                    .map(Iterator::next)
                    .collect::<Option<Vec<_>>>()
                {
                    let mut acc = GradientsAccumulator::<SurrogateNet>::new();
                    let results = share_gradients(
                        &net,
                        &out_train,
                        &batches,
                        &mut carries,
                        group.len(),
                        config,
                        n,
                        m,
                        &device,
                    );
                    for (grads, (one_step, rollout), (_, len, batch)) in results
                        .into_iter()
                        .zip(&batches)
                        .map(|(r, b)| (r.0, r.1, b))
                    {
                        let w = (len * batch.batch) as f64;
                        sum1 += w * one_step;
                        sum_r += w * rollout;
                        weight += w;
                        acc.accumulate(&net, grads);
                    }
                    net = optim.step(learning_rate, net, acc.grads());
                }
                continue;
            }
            for (k0, len, batch) in
                chunks(&train_prep, group, steps, config.rollout_steps, first, n, m)
            {
                let (loss, carried) = chunk_loss(
                    &net,
                    &out_train,
                    &batch,
                    memory_for(k0, &mut carry),
                    n,
                    m,
                    &device,
                );
                carry = Some(carried);
                let total =
                    loss.one_step.clone() + loss.rollout.clone().mul_scalar(config.rollout_weight);
                let w = (len * group.len()) as f64;
                sum1 += w * f64::from(loss.one_step.into_scalar::<f32>());
                sum_r += w * f64::from(loss.rollout.into_scalar::<f32>());
                weight += w;
                let grads = GradientsParams::from_grads(total.backward(), &net);
                net = optim.step(learning_rate, net, grads);
            }
        }
        let (train_one_step, train_rollout) = (sum1 / weight, sum_r / weight);
        let (valid, (val_one_step, val_rollout)) = match kernel.as_mut() {
            Some(k) => (
                Kept::Weights(k.weights.clone()),
                k.evaluate(&val_prep, config, n, m),
            ),
            None => {
                let valid = net.valid();
                let losses = evaluate(&valid, &out_valid, &val_prep, config, n, m);
                (Kept::Net(valid), losses)
            }
        };
        let val_loss = val_one_step + config.rollout_weight * val_rollout;
        let stats = EpochStats {
            epoch,
            train_loss: train_one_step + config.rollout_weight * train_rollout,
            train_one_step,
            train_rollout,
            val_loss,
            val_one_step,
            val_rollout,
            elapsed_s: start.elapsed().as_secs_f64(),
        };
        history.push(stats);
        let line = format!(
            "loss {:.4} (1-step {:.4}, rollout {:.4}) val {:.4}",
            stats.train_loss, train_one_step, train_rollout, val_loss
        );
        crate::log::epoch(config.quiet, "surrogate", epoch, config.epochs, &line);
        bar.set_message(line);
        bar.inc(1);
        let improved = best.as_ref().is_none_or(|(b, _, _)| val_loss < *b);
        if improved {
            best = Some((val_loss, epoch, valid));
            since_best = 0;
        } else {
            since_best += 1;
        }
        if since_best >= config.patience {
            stopped = StopReason::EarlyStopping;
            break;
        }
        // The limit stops what is left; after the last epoch nothing is.
        if epoch < config.epochs && stats.elapsed_s > config.max_train_seconds {
            stopped = StopReason::TimeLimit;
            break;
        }
    }
    bar.finish_and_clear();
    let (best_val_loss, best_epoch, best_net) = best.expect("at least one epoch ran");
    let best_net = match best_net {
        Kept::Net(net) => net,
        Kept::Weights(w) => w.to_net(&valid_device),
    };
    let report = TrainReport {
        train_trajectories: train.len(),
        val_trajectories: val.len(),
        val_ids: val.iter().map(|t| t.id).collect(),
        epochs_run: history.len(),
        best_epoch,
        best_val_loss,
        stopped,
        seconds: start.elapsed().as_secs_f64(),
        history,
    };
    Ok((
        Surrogate {
            net: best_net,
            norm,
            config: config.clone(),
        },
        report,
    ))
}

/// The model of an epoch, kept while it is the best: burn's inference copy, or the kernel
/// trainer's weights.
enum Kept {
    Net(SurrogateNet),
    Weights(Weights),
}

/// The carried memory for a chunk starting at `k0` (none at a trajectory's start).
fn memory_for(
    k0: usize,
    carry: &mut Option<Vec<crate::lstm::CellState>>,
) -> Option<Vec<crate::lstm::CellState>> {
    if k0 == 1 { None } else { carry.take() }
}

/// The steps a group of trajectories runs together: its shortest one's.
pub(super) fn group_steps(prepared: &[Prepared], group: &[usize]) -> usize {
    group.iter().map(|&i| prepared[i].steps).min().unwrap_or(0)
}

/// `group` cut into at most `threads` contiguous shares, the first ones one larger when it does
/// not divide evenly.
pub(super) fn shares(group: &[usize], threads: usize) -> Vec<&[usize]> {
    let k = threads.min(group.len()).max(1);
    let (base, extra) = (group.len() / k, group.len() % k);
    let mut out = Vec::with_capacity(k);
    let mut at = 0;
    for i in 0..k {
        let size = base + usize::from(i < extra);
        out.push(&group[at..at + size]);
        at += size;
    }
    out
}

/// One chunk of every share of a batch, each on its own thread and its own fork of `net`: per
/// share, the gradient of its loss weighted by its share of the `batch` trajectories (so that
/// the shares' gradients sum to the batch's) and its one-step and rollout losses. Each share's
/// carried memory is taken from and put back into `carries`.
#[allow(clippy::too_many_arguments)]
fn share_gradients(
    net: &SurrogateNet,
    out: &OutputTensors,
    batches: &[(usize, usize, WindowBatch)],
    carries: &mut [Option<Vec<crate::lstm::CellState>>],
    batch: usize,
    config: &SurrogateConfig,
    n: usize,
    m: usize,
    device: &Device,
) -> Vec<(GradientsParams, (f64, f64))> {
    let results: Vec<_> = std::thread::scope(|s| {
        let handles: Vec<_> = batches
            .iter()
            .zip(carries.iter_mut())
            .map(|((k0, _, b), carry)| {
                let memory = memory_for(*k0, carry);
                let share = net.clone().fork(device);
                s.spawn(move || {
                    let (loss, carried) = chunk_loss(&share, out, b, memory, n, m, device);
                    let weight = b.batch as f64 / batch as f64;
                    let total = (loss.one_step.clone()
                        + loss.rollout.clone().mul_scalar(config.rollout_weight))
                    .mul_scalar(weight);
                    let grads = GradientsParams::from_grads(total.backward(), &share);
                    let one_step = f64::from(loss.one_step.into_scalar::<f32>());
                    let rollout = f64::from(loss.rollout.into_scalar::<f32>());
                    (grads, (one_step, rollout), carried)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("a training share panicked"))
            .collect()
    });
    results
        .into_iter()
        .zip(carries.iter_mut())
        .map(|((grads, losses, carried), carry)| {
            *carry = Some(carried);
            (grads, losses)
        })
        .collect()
}

/// The chunks of a group of trajectories, run together for `steps` steps (at most the shortest
/// one's): `(first step, length, batch)`, the first chunk `first` steps long, the others `len`
/// (the last may be shorter).
pub(super) fn chunks<'a>(
    prepared: &'a [Prepared],
    group: &'a [usize],
    steps: usize,
    len: usize,
    first: usize,
    n: usize,
    m: usize,
) -> impl Iterator<Item = (usize, usize, WindowBatch)> + 'a {
    let mut k0 = 1;
    let mut size = first.min(len);
    std::iter::from_fn(move || {
        if k0 >= steps {
            return None;
        }
        let l = size.min(steps - k0);
        let windows: Vec<(usize, usize)> = group.iter().map(|&i| (i, k0)).collect();
        let batch = pack(prepared, &windows, l, n, m);
        let out = (k0, l, batch);
        k0 += l;
        size = len;
        Some(out)
    })
}

/// Mean one-step and rollout losses over whole validation trajectories, forward only, chunked
/// as in training (first chunk of full length).
fn evaluate(
    net: &SurrogateNet,
    out: &OutputTensors,
    prepared: &[Prepared],
    config: &SurrogateConfig,
    n: usize,
    m: usize,
) -> (f64, f64) {
    let device = inference_device();
    let (mut s1, mut sr, mut count) = (0.0, 0.0, 0.0);
    let all: Vec<usize> = (0..prepared.len()).collect();
    for group in all.chunks(256) {
        let mut carry = None;
        for (k0, len, batch) in chunks(
            prepared,
            group,
            group_steps(prepared, group),
            config.rollout_steps,
            config.rollout_steps,
            n,
            m,
        ) {
            let (loss, carried) =
                chunk_loss(net, out, &batch, memory_for(k0, &mut carry), n, m, &device);
            carry = Some(carried);
            let w = (len * group.len()) as f64;
            s1 += w * f64::from(loss.one_step.into_scalar::<f32>());
            sr += w * f64::from(loss.rollout.into_scalar::<f32>());
            count += w;
        }
    }
    (s1 / count, sr / count)
}

#[cfg(test)]
mod tests {
    use super::StopReason;

    #[test]
    fn stop_reason_names_are_their_serialized_names() {
        for r in [
            StopReason::Epochs,
            StopReason::EarlyStopping,
            StopReason::TimeLimit,
        ] {
            assert_eq!(
                serde_json::to_string(&r).unwrap(),
                format!("\"{}\"", r.name())
            );
        }
    }
}
