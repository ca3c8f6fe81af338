//! The classifier's training step written out by hand (`trainer = "kernel"`): the stacked LSTM
//! layers over a batch of sequences with dropout on each layer's output, the pooled head,
//! softmax cross-entropy, back-propagation through time, and burn's default Adam (no clipping).
//!
//! The same loss and gradients as burn's autodiff of [`ClassifierNet::forward`] up to rounding
//! (tested against it), with the same dropout masks: they are drawn from the config's RNG in the
//! order burn's forward draws them (step by step, layer by layer, row-major `[batch, H]`), so the
//! batches and masks of every epoch are the ones the burn trainer sees.

use crate::backprop::{Adam, LayerTape, Weights, gemm, gemm_beta};
use crate::classifier::config::Pooling;
use crate::classifier::model::{ClassifierNet, Masks, draw_mask};

crate::backprop::layers_and_head!(ClassifierNet);

/// A batch's forward record, kept for its backward pass; reused from batch to batch.
#[derive(Debug, Clone, Default)]
pub(crate) struct Tape {
    rows: usize,
    steps: usize,
    /// The first layer's input `[steps, rows, F]`.
    input: Vec<f32>,
    layers: Vec<LayerTape>,
    /// Each layer's output after dropout `[steps, rows, H]`: the next layer's input, or the
    /// head's before pooling.
    outs: Vec<Vec<f32>>,
    /// Each layer's dropout multipliers `[steps, rows, H]` (empty without dropout).
    masks: Vec<Vec<f32>>,
    /// The head's input `[rows, H]`.
    pooled: Vec<f32>,
    /// Logits `[rows, classes]`; after [`loss`], their gradients.
    logits: Vec<f32>,
}

impl Tape {
    /// The logits of the last [`forward`], `[rows, classes]`.
    pub fn logits(&self) -> &[f32] {
        &self.logits
    }
}

/// Runs `x: [rows, steps, F]` (batch-major, as `pack` lays it out) forward, recording it in
/// `tape`; dropout only when `dropout` is given.
pub(crate) fn forward(
    w: &Weights,
    x: &[f32],
    rows: usize,
    steps: usize,
    pooling: Pooling,
    mut dropout: Option<Masks<'_>>,
    tape: &mut Tape,
) {
    let hsz = w.hidden;
    let f = w.layers[0].d_in;
    let nl = w.layers.len();
    tape.rows = rows;
    tape.steps = steps;
    tape.input.resize(steps * rows * f, 0.0);
    for r in 0..rows {
        for k in 0..steps {
            let src = &x[(r * steps + k) * f..(r * steps + k + 1) * f];
            tape.input[(k * rows + r) * f..(k * rows + r + 1) * f].copy_from_slice(src);
        }
    }
    let dropping = dropout.as_ref().is_some_and(|d| d.prob > 0.0);
    tape.layers.resize(nl, LayerTape::default());
    tape.outs.resize(nl, Vec::new());
    tape.masks.resize(nl, Vec::new());
    for l in 0..nl {
        let lt = &mut tape.layers[l];
        lt.resize(steps, rows, hsz);
        lt.h[..rows * hsz].fill(0.0);
        lt.c[..rows * hsz].fill(0.0);
        tape.outs[l].resize(steps * rows * hsz, 0.0);
        tape.masks[l].resize(if dropping { steps * rows * hsz } else { 0 }, 0.0);
    }
    let block = rows * hsz;
    for k in 0..steps {
        for l in 0..nl {
            let (below, here) = tape.outs.split_at_mut(l);
            let x: &[f32] = if l == 0 {
                &tape.input[k * rows * f..(k + 1) * rows * f]
            } else {
                &below[l - 1][k * block..(k + 1) * block]
            };
            let lt = &mut tape.layers[l];
            lt.forward_step(&w.layers[l], x, k, rows);
            let h = &lt.h[(k + 1) * block..(k + 2) * block];
            let out = &mut here[0][k * block..(k + 1) * block];
            match dropout.as_mut() {
                Some(d) if dropping => {
                    let mask = &mut tape.masks[l][k * block..(k + 1) * block];
                    draw_mask(d.rng, d.prob, mask);
                    for ((o, &v), &m) in out.iter_mut().zip(h).zip(mask.iter()) {
                        *o = v * m;
                    }
                }
                _ => out.copy_from_slice(h),
            }
        }
    }
    let top = &tape.outs[nl - 1];
    tape.pooled.resize(block, 0.0);
    match pooling {
        Pooling::Last => tape
            .pooled
            .copy_from_slice(&top[(steps - 1) * block..steps * block]),
        Pooling::Mean => {
            tape.pooled.copy_from_slice(&top[..block]);
            for k in 1..steps {
                let at = &top[k * block..(k + 1) * block];
                tape.pooled.iter_mut().zip(at).for_each(|(p, v)| *p += v);
            }
            let steps = steps as f32;
            tape.pooled.iter_mut().for_each(|p| *p /= steps);
        }
    }
    let classes = w.n;
    tape.logits.resize(rows * classes, 0.0);
    for row in tape.logits.chunks_exact_mut(classes) {
        row.copy_from_slice(&w.head_b);
    }
    gemm(
        &mut tape.logits,
        &tape.pooled,
        false,
        &w.head_w,
        false,
        rows,
        hsz,
        classes,
    );
}

/// The softmax cross-entropy of the recorded logits against `labels`, summed over rows; with
/// `grad`, the logits become the gradient of the mean over rows.
pub(crate) fn loss(tape: &mut Tape, labels: &[i64], classes: usize, grad: bool) -> f64 {
    let rows = labels.len();
    let mut sum = 0.0f64;
    for (row, &y) in tape.logits.chunks_exact_mut(classes).zip(labels) {
        let max = row.iter().fold(f32::NEG_INFINITY, |a, &v| a.max(v));
        let total: f32 = row.iter().map(|&v| (v - max).exp()).sum();
        let log_total = total.ln();
        sum += f64::from(max + log_total - row[y as usize]);
        if grad {
            let scale = 1.0 / rows as f32;
            for (j, v) in row.iter_mut().enumerate() {
                let p = (*v - max - log_total).exp();
                let hot = if j == y as usize { 1.0 } else { 0.0 };
                *v = (p - hot) * scale;
            }
        }
    }
    sum
}

/// The gradient of the mean cross-entropy of the batch recorded in `tape` (by [`forward`] and
/// [`loss`] with `grad`), added into `grads`. Consumes the tape's gate records.
pub(crate) fn backward(w: &Weights, pooling: Pooling, tape: &mut Tape, grads: &mut Weights) {
    let (rows, steps) = (tape.rows, tape.steps);
    let hsz = w.hidden;
    let classes = w.n;
    let nl = w.layers.len();
    let block = rows * hsz;
    let h4 = 4 * hsz;
    // The head.
    gemm(
        &mut grads.head_w,
        &tape.pooled,
        true,
        &tape.logits,
        false,
        hsz,
        rows,
        classes,
    );
    for row in tape.logits.chunks_exact(classes) {
        grads.head_b.iter_mut().zip(row).for_each(|(a, v)| *a += v);
    }
    let mut d_pooled = vec![0.0f32; block];
    gemm(
        &mut d_pooled,
        &tape.logits,
        false,
        &w.head_w,
        true,
        rows,
        classes,
        hsz,
    );
    if pooling == Pooling::Mean {
        let steps = steps as f32;
        d_pooled.iter_mut().for_each(|v| *v /= steps);
    }
    // Per layer: the gradient reaching h from the next step, and c's.
    let mut dh_rec = vec![vec![0.0f32; block]; nl];
    let mut dc = vec![vec![0.0f32; block]; nl];
    // The gradient reaching a layer's (dropped-out) output at this step.
    let mut d_out = vec![0.0f32; block];
    let mut dh = vec![0.0f32; block];
    for k in (0..steps).rev() {
        if pooling == Pooling::Mean || k == steps - 1 {
            d_out.copy_from_slice(&d_pooled);
        } else {
            d_out.fill(0.0);
        }
        for l in (0..nl).rev() {
            let mask = &tape.masks[l];
            for j in 0..block {
                let through = if mask.is_empty() {
                    d_out[j]
                } else {
                    d_out[j] * mask[k * block + j]
                };
                dh[j] = through + dh_rec[l][j];
            }
            let lt = &mut tape.layers[l];
            lt.backward_gates(&dh, &mut dc[l], k, rows, hsz);
            let z = &lt.gates[k * rows * h4..(k + 1) * rows * h4];
            let lw = &w.layers[l];
            gemm_beta(&mut dh_rec[l], z, false, &lw.w_hh, true, rows, h4, hsz, 0.0);
            if l > 0 {
                gemm_beta(&mut d_out, z, false, &lw.w_ih, true, rows, h4, hsz, 0.0);
            }
        }
    }
    // Weight gradients: one product over every step.
    for l in 0..nl {
        let x: &[f32] = if l == 0 {
            &tape.input
        } else {
            &tape.outs[l - 1]
        };
        tape.layers[l].weight_grads(x, steps, rows, &mut grads.layers[l]);
    }
}

/// The state of a kernel-trained classifier: its weights, optimizer, tape and gradients.
#[derive(Debug, Clone)]
pub(crate) struct KernelTrainer {
    pub weights: Weights,
    adam: Adam,
    tape: Tape,
    grads: Weights,
}

impl KernelTrainer {
    /// Starts from `net`'s weights.
    pub fn new(net: &ClassifierNet) -> Self {
        let weights = Weights::from_net(net);
        Self {
            adam: Adam::new(&weights, None),
            tape: Tape::default(),
            grads: weights.zeros_like(),
            weights,
        }
    }

    /// One optimizer step on the batch `x: [rows, steps, F]`; returns the summed cross-entropy
    /// and the rows whose largest logit is their label (with dropout active).
    pub fn step(
        &mut self,
        x: &[f32],
        steps: usize,
        labels: &[i64],
        pooling: Pooling,
        dropout: Masks<'_>,
        learning_rate: f64,
    ) -> (f64, usize) {
        let rows = labels.len();
        forward(
            &self.weights,
            x,
            rows,
            steps,
            pooling,
            Some(dropout),
            &mut self.tape,
        );
        let hits = hits(self.tape.logits(), labels, self.weights.n);
        let sum = loss(&mut self.tape, labels, self.weights.n, true);
        self.grads
            .tensors_mut()
            .into_iter()
            .for_each(|t| t.fill(0.0));
        backward(&self.weights, pooling, &mut self.tape, &mut self.grads);
        self.adam
            .step(learning_rate, &mut self.weights, &mut self.grads);
        (sum, hits)
    }

    /// The summed cross-entropy and the right decisions of the batch `x` without dropout.
    pub fn evaluate(
        &mut self,
        x: &[f32],
        steps: usize,
        labels: &[i64],
        pooling: Pooling,
    ) -> (f64, usize) {
        let rows = labels.len();
        forward(&self.weights, x, rows, steps, pooling, None, &mut self.tape);
        let hits = hits(self.tape.logits(), labels, self.weights.n);
        (loss(&mut self.tape, labels, self.weights.n, false), hits)
    }
}

/// Rows whose largest logit (the first of equal ones) is their label.
fn hits(logits: &[f32], labels: &[i64], classes: usize) -> usize {
    logits
        .chunks_exact(classes)
        .zip(labels)
        .filter(|(row, y)| {
            let best = row
                .iter()
                .enumerate()
                .fold(
                    (0, f32::NEG_INFINITY),
                    |b, (j, &v)| if v > b.1 { (j, v) } else { b },
                );
            best.0 as i64 == **y
        })
        .count()
}

#[cfg(test)]
mod tests {
    use burn::nn::loss::CrossEntropyLossConfig;
    use burn::optim::{AdamConfig, GradientsParams};
    use burn::tensor::{Int, Tensor, TensorData};
    use rand::rngs::Xoshiro256PlusPlus;
    use rand::{RngExt, SeedableRng};

    use super::*;
    use crate::backend::training_device;
    use crate::backprop::testing::{assert_close, burn_grads, relative};
    use crate::lstm::to_vec_f32;

    /// Four sequences of nine steps through a two-layer net with dropout, both poolings: the
    /// logits, the loss and every weight's gradient as burn's autodiff computes them, the RNG
    /// left where burn's forward leaves it; then two Adam steps as burn's.
    #[test]
    fn gradients_and_adam_steps_match_burn() {
        let (rows, steps, f, hidden, classes) = (4, 9, 7, 12, 5);
        let device = training_device();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
        let x: Vec<f32> = (0..rows * steps * f)
            .map(|_| rng.random::<f32>() * 2.0 - 1.0)
            .collect();
        let labels: Vec<i64> = vec![0, 3, 4, 3];
        let loss_fn = CrossEntropyLossConfig::new().init(&device);
        let burn_loss = |net: &ClassifierNet, pooling, rng: &mut Xoshiro256PlusPlus| {
            let xt = Tensor::from_data(TensorData::new(x.clone(), [rows, steps, f]), &device);
            let y: Tensor<1, Int> =
                Tensor::from_data(TensorData::new(labels.clone(), [rows]), &device);
            let masks = Masks { rng, prob: 0.3 };
            let logits = net.forward(xt, pooling, Some(masks));
            (logits.clone(), loss_fn.forward(logits, y))
        };
        for pooling in [Pooling::Last, Pooling::Mean] {
            let net = ClassifierNet::new(&mut rng, f, hidden, 2, classes, &device);
            let weights = Weights::from_net(&net);
            let (mut ra, mut rb) = (
                Xoshiro256PlusPlus::seed_from_u64(9),
                Xoshiro256PlusPlus::seed_from_u64(9),
            );
            let (logits, loss_b) = burn_loss(&net, pooling, &mut ra);
            let mut tape = Tape::default();
            let dropout = Masks {
                rng: &mut rb,
                prob: 0.3,
            };
            forward(&weights, &x, rows, steps, pooling, Some(dropout), &mut tape);
            assert!(relative(tape.logits(), &to_vec_f32(logits)) < 1e-5);
            assert_eq!(ra.random::<u64>(), rb.random::<u64>(), "the same draws");
            let sum = loss(&mut tape, &labels, classes, true);
            let want = f64::from(loss_b.clone().into_scalar::<f32>());
            assert!(
                (sum / rows as f64 - want).abs() < 1e-5 * want,
                "{sum} {want}"
            );

            let grads_b = GradientsParams::from_grads(loss_b.backward(), &net);
            let want = burn_grads(&net, &grads_b);
            let mut grads = weights.zeros_like();
            backward(&weights, pooling, &mut tape, &mut grads);
            for (i, (g, w)) in grads.tensors().into_iter().zip(want.tensors()).enumerate() {
                let r = relative(g, w);
                assert!(r < 1e-4, "{pooling:?}, tensor {i}: relative difference {r}");
                assert!(w.iter().any(|v| *v != 0.0), "tensor {i} has a gradient");
            }
        }

        // Adam on burn's own gradients (no clipping: the classifier's optimizer has none).
        let net = ClassifierNet::new(&mut rng, f, hidden, 2, classes, &device);
        let mut optim = AdamConfig::new().init();
        let mut adam = Adam::new(&Weights::from_net(&net), None);
        let (mut burn_net, mut ours) = (net.clone(), Weights::from_net(&net));
        for step in 0..2 {
            let mut r = Xoshiro256PlusPlus::seed_from_u64(step);
            let (_, loss_b) = burn_loss(&burn_net, Pooling::Last, &mut r);
            let g = GradientsParams::from_grads(loss_b.backward(), &burn_net);
            let mut plain = burn_grads(&burn_net, &g);
            burn_net = optim.step(0.01, burn_net, g);
            adam.step(0.01, &mut ours, &mut plain);
            let after = Weights::from_net(&burn_net);
            assert_close(&ours, &after, 1e-6, &format!("step {step}"));
            ours = after;
        }
        // The weights go back into a burn network unchanged.
        let back: ClassifierNet = ours.to_net(&device);
        assert_eq!(Weights::from_net(&back), ours);
    }
}
