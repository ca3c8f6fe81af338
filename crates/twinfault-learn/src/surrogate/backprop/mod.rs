//! The surrogate's training step written out by hand (`trainer = "kernel"`): the forward pass of
//! the fused LSTM layers and the head over one chunk, teacher-forced and free-run rows side by
//! side as [`chunk_loss`](super::model::chunk_loss) runs them, its back-propagation through time,
//! and the optimizer burn's `AdamConfig` builds by default (per-tensor gradient-norm clipping,
//! then Adam with `beta = (0.9, 0.999)`, `epsilon = 1e-5`).
//!
//! The same loss and the same gradients as burn's autodiff, up to rounding (tested against it),
//! without a tensor graph: the layers' steps are [`crate::backprop`]'s, the weight gradients one
//! product per chunk over all its steps.
//!
//! A chunk's rows are the batch's `b` teacher-forced rows, then its `b` free-run rows; `head_w`
//! is `[H, n]`.

mod consts;
mod trainer;

pub(crate) use crate::backprop::{Adam, Weights};
pub(crate) use consts::OutputConsts;
pub(crate) use trainer::KernelTrainer;

use crate::backprop::{LayerTape, gemm, gemm_beta};
use crate::surrogate::data::WindowBatch;
use crate::surrogate::model::SurrogateNet;

crate::backprop::layers_and_head!(SurrogateNet);

/// A chunk's forward record, kept for its backward pass; reused from chunk to chunk.
#[derive(Debug, Clone, Default)]
pub(crate) struct Tape {
    rows: usize,
    steps: usize,
    /// The first layer's input `[steps, rows, d]`.
    input: Vec<f32>,
    layers: Vec<LayerTape>,
    /// Head outputs `[steps, rows, n]`; in the backward pass, their gradients.
    y: Vec<f32>,
    /// The free run's states `[steps, b, n]`.
    s_free: Vec<f32>,
}

/// A chunk's mean one-step and rollout losses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ChunkLoss {
    pub one_step: f64,
    pub rollout: f64,
}

/// The teacher-forced memory `(h, c)` per layer, each `[b, H]`.
pub(crate) type Memory = Vec<(Vec<f32>, Vec<f32>)>;

/// Runs one chunk forward (see [`chunk_loss`](super::model::chunk_loss)), recording it in
/// `tape`; returns its losses and the teacher-forced memory at its end.
pub(crate) fn forward(
    w: &Weights,
    out: &OutputConsts,
    batch: &WindowBatch,
    memory: Option<&Memory>,
    tape: &mut Tape,
) -> (ChunkLoss, Memory) {
    let (b, steps) = (batch.batch, batch.window);
    let (n, hsz) = (w.n, w.hidden);
    let m = out.c0.len();
    let d = n + 2 * m;
    let rows = 2 * b;
    tape.rows = rows;
    tape.steps = steps;
    tape.input.resize(steps * rows * d, 0.0);
    tape.y.resize(steps * rows * n, 0.0);
    tape.s_free.resize(steps * b * n, 0.0);
    tape.layers.resize(w.layers.len(), LayerTape::default());
    for (l, lt) in tape.layers.iter_mut().enumerate() {
        lt.resize(steps, rows, hsz);
        let (h0, c0) = (&mut lt.h[..rows * hsz], &mut lt.c[..rows * hsz]);
        match memory {
            None => {
                h0.fill(0.0);
                c0.fill(0.0);
            }
            Some(mem) => {
                let (mh, mc) = &mem[l];
                for half in 0..2 {
                    h0[half * b * hsz..(half + 1) * b * hsz].copy_from_slice(mh);
                    c0[half * b * hsz..(half + 1) * b * hsz].copy_from_slice(mc);
                }
            }
        }
    }
    let mut s_prev: Vec<f32> = (0..b)
        .flat_map(|r| {
            batch.prev_state[r * steps * n..r * steps * n + n]
                .iter()
                .copied()
        })
        .collect();
    let (mut sum1, mut sum_r) = (0.0f64, 0.0f64);
    for k in 0..steps {
        // The first layer's input: teacher-forced rows from the batch, free-run rows from the
        // free run's state (at the chunk's first step, the true one).
        let a = &mut tape.input[k * rows * d..(k + 1) * rows * d];
        for r in 0..b {
            let src = &batch.input[(r * steps + k) * d..(r * steps + k + 1) * d];
            a[r * d..(r + 1) * d].copy_from_slice(src);
            let fr = &mut a[(b + r) * d..(b + r + 1) * d];
            if k == 0 {
                fr.copy_from_slice(src);
            } else {
                let s = &s_prev[r * n..(r + 1) * n];
                let u = &batch.command[(r * steps + k) * m..(r * steps + k + 1) * m];
                fr[..n].copy_from_slice(s);
                fr[n..n + m].copy_from_slice(u);
                for j in 0..m {
                    fr[n + m + j] = u[j] * out.c1[j] - s[3 + j] * out.c2[j] + out.c0[j];
                }
            }
        }
        for l in 0..w.layers.len() {
            let (below, here) = tape.layers.split_at_mut(l);
            let x: &[f32] = if l == 0 {
                &tape.input[k * rows * d..(k + 1) * rows * d]
            } else {
                &below[l - 1].h[(k + 1) * rows * hsz..(k + 2) * rows * hsz]
            };
            here[0].forward_step(&w.layers[l], x, k, rows);
        }
        let top = &tape.layers[w.layers.len() - 1].h[(k + 1) * rows * hsz..(k + 2) * rows * hsz];
        let y = &mut tape.y[k * rows * n..(k + 1) * rows * n];
        for row in y.chunks_exact_mut(n) {
            row.copy_from_slice(&w.head_b);
        }
        gemm(y, top, false, &w.head_w, false, rows, hsz, n);
        let s_free = &mut tape.s_free[k * b * n..(k + 1) * b * n];
        for r in 0..b {
            for j in 0..n {
                let t = (r * steps + k) * n + j;
                let e1 = y[r * n + j] - batch.target[t];
                sum1 += f64::from(e1 * e1);
                let mut s = y[(b + r) * n + j] * out.g[j] + out.r[j];
                if out.alpha != 0.0 {
                    s += s_prev[r * n + j] * out.alpha;
                }
                s_free[r * n + j] = s;
                let er = s - batch.state[t];
                sum_r += f64::from(er * er);
            }
        }
        s_prev.copy_from_slice(s_free);
    }
    let count = (b * steps * n) as f64;
    let carried = tape
        .layers
        .iter()
        .map(|lt| {
            let at = steps * rows * hsz;
            (
                lt.h[at..at + b * hsz].to_vec(),
                lt.c[at..at + b * hsz].to_vec(),
            )
        })
        .collect();
    (
        ChunkLoss {
            one_step: sum1 / count,
            rollout: sum_r / count,
        },
        carried,
    )
}

/// The gradient of `scale * (one_step + rollout_weight * rollout)` of the chunk recorded in
/// `tape` (by [`forward`] with `w`, `out` and `batch`), added into `grads`. Consumes the tape's
/// gate and output records.
pub(crate) fn backward(
    w: &Weights,
    out: &OutputConsts,
    batch: &WindowBatch,
    tape: &mut Tape,
    rollout_weight: f64,
    scale: f64,
    grads: &mut Weights,
) {
    let (rows, steps) = (tape.rows, tape.steps);
    let b = rows / 2;
    let (n, hsz) = (w.n, w.hidden);
    let m = out.c0.len();
    let d = n + 2 * m;
    let h4 = 4 * hsz;
    let nl = w.layers.len();
    let count = (b * steps * n) as f32;
    let k1 = (2.0 * scale) as f32 / count;
    let kr = (2.0 * scale * rollout_weight) as f32 / count;

    // Per layer: the gradient reaching h from the next step and c's.
    let mut dh_rec: Vec<Vec<f32>> = vec![vec![0.0; rows * hsz]; nl];
    let mut dc: Vec<Vec<f32>> = vec![vec![0.0; rows * hsz]; nl];
    let mut dh = vec![0.0f32; rows * hsz];
    let mut dx = vec![0.0f32; rows * hsz.max(d)];
    // The gradient reaching the free run's state after step k from later steps.
    let mut ds_next = vec![0.0f32; b * n];
    for k in (0..steps).rev() {
        // Head outputs: the one-step error on teacher-forced rows; on free-run rows the state's
        // gradient (its own error plus what later steps send back) through `s = alpha s' + r + g y`.
        let y = &mut tape.y[k * rows * n..(k + 1) * rows * n];
        let s_free = &tape.s_free[k * b * n..(k + 1) * b * n];
        let mut ds = vec![0.0f32; b * n];
        for r in 0..b {
            for j in 0..n {
                let t = (r * steps + k) * n + j;
                y[r * n + j] = k1 * (y[r * n + j] - batch.target[t]);
                let g = kr * (s_free[r * n + j] - batch.state[t]) + ds_next[r * n + j];
                ds[r * n + j] = g;
                y[(b + r) * n + j] = g * out.g[j];
            }
        }
        // dh of the top layer: from the head, plus the recurrent one.
        dh.copy_from_slice(&dh_rec[nl - 1]);
        gemm(&mut dh, y, false, &w.head_w, true, rows, n, hsz);
        for l in (0..nl).rev() {
            let lw = &w.layers[l];
            let lt = &mut tape.layers[l];
            lt.backward_gates(&dh, &mut dc[l], k, rows, hsz);
            let z = &lt.gates[k * rows * h4..(k + 1) * rows * h4];
            gemm_beta(&mut dh_rec[l], z, false, &lw.w_hh, true, rows, h4, hsz, 0.0);
            if l > 0 {
                gemm_beta(&mut dh, z, false, &lw.w_ih, true, rows, h4, hsz, 0.0);
                for (a, r) in dh.iter_mut().zip(&dh_rec[l - 1]) {
                    *a += r;
                }
            } else if k > 0 {
                // The free-run rows' input gradient, into the previous state's.
                let dxf = &mut dx[..b * d];
                gemm_beta(dxf, &z[b * h4..], false, &lw.w_ih, true, b, h4, d, 0.0);
                for r in 0..b {
                    for j in 0..n {
                        ds_next[r * n + j] = dxf[r * d + j] + out.alpha * ds[r * n + j];
                    }
                    for j in 0..m {
                        ds_next[r * n + 3 + j] -= out.c2[j] * dxf[r * d + n + m + j];
                    }
                }
            }
        }
    }
    // Weight gradients: one product over every step of the chunk.
    for l in 0..nl {
        let x: &[f32] = if l == 0 {
            &tape.input
        } else {
            &tape.layers[l - 1].h[rows * hsz..]
        };
        tape.layers[l].weight_grads(x, steps, rows, &mut grads.layers[l]);
    }
    let total = steps * rows;
    let top = &tape.layers[nl - 1].h[rows * hsz..];
    gemm(&mut grads.head_w, top, true, &tape.y, false, hsz, total, n);
    for row in tape.y.chunks_exact(n) {
        grads.head_b.iter_mut().zip(row).for_each(|(a, v)| *a += v);
    }
}

/// The learning crate's synthetic stand-in for the twin (shared with its integration tests).
#[cfg(test)]
#[path = "../../../tests/common/synthetic.rs"]
mod synthetic;

#[cfg(test)]
mod tests {
    use burn::grad_clipping::GradientClippingConfig;
    use burn::optim::{AdamConfig, GradientsParams};
    use rand::SeedableRng;
    use rand::rngs::Xoshiro256PlusPlus;

    use super::synthetic;
    use super::*;
    use crate::backend::training_device;
    use crate::backprop::testing::{assert_close, burn_grads, relative};
    use crate::lstm::to_vec_f32;
    use crate::surrogate::config::OutputMode;
    use crate::surrogate::data::{Normalization, Prepared, pack, prepare, state_dim};
    use crate::surrogate::model::{OutputTensors, SurrogateNet, chunk_loss};

    /// Two chunks of three trajectories through a two-layer net, the second from the first's
    /// carried memory: the losses, the carried memory and every weight's gradient as burn's
    /// autodiff computes them; then two optimizer steps with clipping that binds, as burn's Adam.
    #[test]
    fn gradients_and_adam_steps_match_burn() {
        let m = synthetic::DIAGNOSED;
        let n = state_dim(m);
        let data = synthetic::dataset(&[0], 3, 90, 5);
        let refs: Vec<_> = data.iter().collect();
        let norm = Normalization::fit(&refs, m);
        let mode = OutputMode::Increment;
        let prep: Vec<Prepared> = refs.iter().map(|t| prepare(t, &norm, mode)).collect();
        let device = training_device();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
        let net = SurrogateNet::new(&mut rng, n, m, 12, 2, &device);
        let tensors = OutputTensors::new(&norm, mode, &device);
        let consts = OutputConsts::new(&norm, mode);
        let weights = Weights::from_net(&net);
        let rollout_weight = 0.7;
        let first = pack(&prep, &[(0, 1), (1, 1), (2, 1)], 17, n, m);
        let second = pack(&prep, &[(0, 18), (1, 18), (2, 18)], 25, n, m);

        let (_, burn_memory) = chunk_loss(&net, &tensors, &first, None, n, m, &device);
        let mut tape = Tape::default();
        let (_, memory) = forward(&weights, &consts, &first, None, &mut tape);
        for (l, (h, c)) in memory.iter().enumerate() {
            assert!(relative(h, &to_vec_f32(burn_memory[l].h.clone())) < 1e-5);
            assert!(relative(c, &to_vec_f32(burn_memory[l].c.clone())) < 1e-5);
        }

        let (burn_loss, _) = chunk_loss(&net, &tensors, &second, Some(burn_memory), n, m, &device);
        let (loss, _) = forward(&weights, &consts, &second, Some(&memory), &mut tape);
        let one_step = f64::from(burn_loss.one_step.clone().into_scalar::<f32>());
        let rollout = f64::from(burn_loss.rollout.clone().into_scalar::<f32>());
        assert!(
            (loss.one_step - one_step).abs() < 1e-5 * one_step,
            "{loss:?} {one_step}"
        );
        assert!(
            (loss.rollout - rollout).abs() < 1e-5 * rollout,
            "{loss:?} {rollout}"
        );

        let total = burn_loss.one_step + burn_loss.rollout.mul_scalar(rollout_weight);
        let burn_grads_b = GradientsParams::from_grads(total.backward(), &net);
        let mut grads = weights.zeros_like();
        backward(
            &weights,
            &consts,
            &second,
            &mut tape,
            rollout_weight,
            1.0,
            &mut grads,
        );
        let want = burn_grads(&net, &burn_grads_b);
        for (i, (g, w)) in grads.tensors().into_iter().zip(want.tensors()).enumerate() {
            let r = relative(g, w);
            assert!(r < 1e-4, "tensor {i}: relative difference {r}");
            assert!(w.iter().any(|v| *v != 0.0), "tensor {i} has a gradient");
        }

        // Adam on burn's own gradients, clipped at a norm most tensors exceed.
        let clip = 0.05;
        let mut optim = AdamConfig::new()
            .with_grad_clipping(Some(GradientClippingConfig::Norm(clip)))
            .init();
        let mut adam = Adam::new(&weights, Some(clip));
        let (mut burn_net, mut ours) = (net, weights);
        for step in 0..2 {
            let (loss, _) = chunk_loss(&burn_net, &tensors, &first, None, n, m, &device);
            let total = loss.one_step + loss.rollout.mul_scalar(rollout_weight);
            let g = GradientsParams::from_grads(total.backward(), &burn_net);
            let mut plain = burn_grads(&burn_net, &g);
            burn_net = optim.step(0.01, burn_net, g);
            adam.step(0.01, &mut ours, &mut plain);
            let after = Weights::from_net(&burn_net);
            assert_close(&ours, &after, 1e-6, &format!("step {step}"));
            ours = after;
        }
    }
}
