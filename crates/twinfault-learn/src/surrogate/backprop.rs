//! The surrogate's training step written out by hand (`trainer = "kernel"`): the forward pass of
//! the fused LSTM layers and the head over one chunk, teacher-forced and free-run rows side by
//! side as [`chunk_loss`](super::model::chunk_loss) runs them, its back-propagation through time,
//! and the optimizer burn's `AdamConfig` builds by default (per-tensor gradient-norm clipping,
//! then Adam with `beta = (0.9, 0.999)`, `epsilon = 1e-5`).
//!
//! The same loss and the same gradients as burn's autodiff, up to rounding (tested against it),
//! without a tensor graph: the matrix products are nalgebra's `gemm` (matrixmultiply's SIMD
//! kernels), the weight gradients one product per chunk over all its steps, the gates the
//! filter-side step's polynomial `exp`.
//!
//! Layouts are row-major as burn stores the weights: `w_ih: [d_in, 4H]`, `w_hh: [H, 4H]`,
//! `head_w: [H, n]`; a chunk's rows are the batch's `b` teacher-forced rows, then its `b` free-run
//! rows.

use burn::module::Param;
use burn::nn::Linear;
use burn::tensor::{Device, Tensor, TensorData};
use nalgebra::{Dyn, MatrixView, MatrixViewMut};

use crate::kernel::{sigmoid_in_place, tanh_in_place};
use crate::lstm::{LstmCell, to_vec_f32};
use crate::surrogate::config::{OutputMode, SurrogateConfig};
use crate::surrogate::data::{Normalization, Prepared, WindowBatch};
use crate::surrogate::model::SurrogateNet;
use crate::surrogate::training::{chunks, group_steps, shares};

/// `c = beta c + A B` on row-major buffers: `A` is `r x k` (`a` holds `A^T`, `k x r`, when `ta`),
/// `B` is `k x q` (`b` holds `B^T` when `tb`), `c` is `r x q`.
#[allow(clippy::too_many_arguments)]
fn gemm(c: &mut [f32], a: &[f32], ta: bool, b: &[f32], tb: bool, r: usize, k: usize, q: usize) {
    gemm_beta(c, a, ta, b, tb, r, k, q, 1.0);
}

#[allow(clippy::too_many_arguments)]
fn gemm_beta(
    c: &mut [f32],
    a: &[f32],
    ta: bool,
    b: &[f32],
    tb: bool,
    r: usize,
    k: usize,
    q: usize,
    beta: f32,
) {
    let (ars, acs) = if ta { (1, r) } else { (k, 1) };
    let (brs, bcs) = if tb { (1, k) } else { (q, 1) };
    // nalgebra 0.35 hands a product to matrixmultiply only when `r`, `q` and `k` all exceed 5;
    // its own path for smaller ones ignores a row stride other than 1 and writes outside the
    // view (seen under valgrind), so those are summed here.
    if r <= 5 || q <= 5 || k <= 5 {
        for i in 0..r {
            for j in 0..q {
                let sum: f32 = (0..k)
                    .map(|t| a[i * ars + t * acs] * b[t * brs + j * bcs])
                    .sum();
                c[i * q + j] = if beta == 0.0 {
                    sum
                } else {
                    beta * c[i * q + j] + sum
                };
            }
        }
        return;
    }
    let a =
        MatrixView::<f32, Dyn, Dyn, Dyn, Dyn>::from_slice_with_strides(&a[..r * k], r, k, ars, acs);
    let b =
        MatrixView::<f32, Dyn, Dyn, Dyn, Dyn>::from_slice_with_strides(&b[..k * q], k, q, brs, bcs);
    let mut c = MatrixViewMut::<f32, Dyn, Dyn, Dyn, Dyn>::from_slice_with_strides_mut(
        &mut c[..r * q],
        r,
        q,
        q,
        1,
    );
    c.gemm(1.0, &a, &b, beta);
}

/// One layer's weights (or their gradients).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct LayerWeights {
    /// Input width `d_in`.
    pub d_in: usize,
    /// `[d_in, 4H]`.
    pub w_ih: Vec<f32>,
    /// `[4H]`.
    pub bias: Vec<f32>,
    /// `[H, 4H]`.
    pub w_hh: Vec<f32>,
}

/// A `Linear`'s bias, zeros (`width` of them) when it has none.
fn bias_of(linear: &Linear, width: usize) -> Vec<f32> {
    linear
        .bias
        .as_ref()
        .map(|b| to_vec_f32(b.val()))
        .unwrap_or_else(|| vec![0.0; width])
}

/// The surrogate network's weights as plain buffers (or their gradients, same shapes).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Weights {
    /// Hidden size `H`.
    pub hidden: usize,
    /// Output width `n`.
    pub n: usize,
    /// Layers, input first.
    pub layers: Vec<LayerWeights>,
    /// `[H, n]`.
    pub head_w: Vec<f32>,
    /// `[n]`.
    pub head_b: Vec<f32>,
}

impl Weights {
    /// Copies a burn network's weights.
    pub fn from_net(net: &SurrogateNet) -> Self {
        let layers = net
            .cells
            .iter()
            .map(|cell| {
                let w_ih = to_vec_f32(cell.input.weight.val());
                let h4 = 4 * cell.hidden;
                LayerWeights {
                    d_in: w_ih.len() / h4,
                    w_ih,
                    bias: bias_of(&cell.input, h4),
                    w_hh: to_vec_f32(cell.recurrent.weight.val()),
                }
            })
            .collect();
        let head_w = to_vec_f32(net.head.weight.val());
        let hidden = net.cells[0].hidden;
        let n = head_w.len() / hidden;
        Self {
            hidden,
            n,
            layers,
            head_w,
            head_b: bias_of(&net.head, n),
        }
    }

    /// A burn network with these weights, on `device`.
    pub fn to_net(&self, device: &Device) -> SurrogateNet {
        let param2 = |v: &[f32], shape: [usize; 2]| {
            Param::from_tensor(Tensor::from_data(
                TensorData::new(v.to_vec(), shape),
                device,
            ))
        };
        let param1 = |v: &[f32]| {
            Param::from_tensor(Tensor::from_data(
                TensorData::new(v.to_vec(), [v.len()]),
                device,
            ))
        };
        let h = self.hidden;
        let cells = self
            .layers
            .iter()
            .map(|l| LstmCell {
                input: Linear {
                    weight: param2(&l.w_ih, [l.d_in, 4 * h]),
                    bias: Some(param1(&l.bias)),
                },
                recurrent: Linear {
                    weight: param2(&l.w_hh, [h, 4 * h]),
                    bias: None,
                },
                hidden: h,
            })
            .collect();
        SurrogateNet {
            cells,
            head: Linear {
                weight: param2(&self.head_w, [h, self.n]),
                bias: Some(param1(&self.head_b)),
            },
        }
    }

    /// Zeros of the same shapes.
    pub fn zeros_like(&self) -> Self {
        let mut z = self.clone();
        z.tensors_mut().into_iter().for_each(|t| t.fill(0.0));
        z
    }

    /// Every tensor, in a fixed order.
    pub fn tensors(&self) -> Vec<&[f32]> {
        let mut out: Vec<&[f32]> = Vec::with_capacity(3 * self.layers.len() + 2);
        for l in &self.layers {
            out.extend([l.w_ih.as_slice(), l.bias.as_slice(), l.w_hh.as_slice()]);
        }
        out.extend([self.head_w.as_slice(), self.head_b.as_slice()]);
        out
    }

    /// Every tensor, mutably, in the order of [`tensors`](Self::tensors).
    pub fn tensors_mut(&mut self) -> Vec<&mut Vec<f32>> {
        let mut out: Vec<&mut Vec<f32>> = Vec::with_capacity(3 * self.layers.len() + 2);
        for l in &mut self.layers {
            out.push(&mut l.w_ih);
            out.push(&mut l.bias);
            out.push(&mut l.w_hh);
        }
        out.push(&mut self.head_w);
        out.push(&mut self.head_b);
        out
    }

    /// `self += other` (gradients of two shares of a batch).
    pub fn add(&mut self, other: &Weights) {
        for (a, b) in self.tensors_mut().into_iter().zip(other.tensors()) {
            a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
        }
    }
}

/// The output map and feature constants in normalized units, as
/// [`OutputTensors`](super::model::OutputTensors) holds them (the same `f32` values).
#[derive(Debug, Clone)]
pub(crate) struct OutputConsts {
    c0: Vec<f32>,
    c1: Vec<f32>,
    c2: Vec<f32>,
    alpha: f32,
    r: Vec<f32>,
    g: Vec<f32>,
}

impl OutputConsts {
    pub fn new(norm: &Normalization, mode: OutputMode) -> Self {
        let (alpha, offset, scale) = norm.output_map(mode);
        let (mu, sd) = (&norm.state.mean, &norm.state.sd);
        let m = norm.diagnosed;
        let (cm, cs) = (&norm.command, &norm.tracking);
        Self {
            c0: (0..m)
                .map(|j| ((cm.mean[j] - mu[3 + j] - cs.mean[j]) / cs.sd[j]) as f32)
                .collect(),
            c1: (0..m).map(|j| (cm.sd[j] / cs.sd[j]) as f32).collect(),
            c2: (0..m).map(|j| (sd[3 + j] / cs.sd[j]) as f32).collect(),
            alpha: alpha as f32,
            r: (0..offset.len())
                .map(|j| ((offset[j] + (alpha - 1.0) * mu[j]) / sd[j]) as f32)
                .collect(),
            g: (0..offset.len())
                .map(|j| (scale[j] / sd[j]) as f32)
                .collect(),
        }
    }
}

/// One layer's record of a chunk, every buffer time-major (`[steps, rows, ..]`).
#[derive(Debug, Clone, Default)]
struct LayerTape {
    /// `h` before step 0, then after every step: `[steps + 1, rows, H]`.
    h: Vec<f32>,
    /// `c` likewise.
    c: Vec<f32>,
    /// Gate activations `[i, f, g, o]`: `[steps, rows, 4H]`; in the backward pass, the
    /// pre-activation gradients.
    gates: Vec<f32>,
    /// `tanh(c)` after every step: `[steps, rows, H]`.
    tanh_c: Vec<f32>,
}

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
    let h4 = 4 * hsz;
    tape.rows = rows;
    tape.steps = steps;
    tape.input.resize(steps * rows * d, 0.0);
    tape.y.resize(steps * rows * n, 0.0);
    tape.s_free.resize(steps * b * n, 0.0);
    tape.layers.resize(w.layers.len(), LayerTape::default());
    for (l, lt) in tape.layers.iter_mut().enumerate() {
        lt.h.resize((steps + 1) * rows * hsz, 0.0);
        lt.c.resize((steps + 1) * rows * hsz, 0.0);
        lt.gates.resize(steps * rows * h4, 0.0);
        lt.tanh_c.resize(steps * rows * hsz, 0.0);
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
            let lw = &w.layers[l];
            let (below, here) = tape.layers.split_at_mut(l);
            let lt = &mut here[0];
            let x: &[f32] = if l == 0 {
                &tape.input[k * rows * d..(k + 1) * rows * d]
            } else {
                &below[l - 1].h[(k + 1) * rows * hsz..(k + 2) * rows * hsz]
            };
            let z = &mut lt.gates[k * rows * h4..(k + 1) * rows * h4];
            for row in z.chunks_exact_mut(h4) {
                row.copy_from_slice(&lw.bias);
            }
            gemm(z, x, false, &lw.w_ih, false, rows, lw.d_in, h4);
            let (hs, h_next) = lt.h.split_at_mut((k + 1) * rows * hsz);
            let h_prev = &hs[k * rows * hsz..];
            gemm(z, h_prev, false, &lw.w_hh, false, rows, hsz, h4);
            let (cs, c_next) = lt.c.split_at_mut((k + 1) * rows * hsz);
            let c_prev = &cs[k * rows * hsz..];
            let tc = &mut lt.tanh_c[k * rows * hsz..(k + 1) * rows * hsz];
            for r in 0..rows {
                let zr = &mut z[r * h4..(r + 1) * h4];
                sigmoid_in_place(&mut zr[..2 * hsz]);
                tanh_in_place(&mut zr[2 * hsz..3 * hsz]);
                sigmoid_in_place(&mut zr[3 * hsz..]);
                for j in 0..hsz {
                    let c = zr[hsz + j] * c_prev[r * hsz + j] + zr[j] * zr[2 * hsz + j];
                    c_next[r * hsz + j] = c;
                    tc[r * hsz + j] = c;
                }
                tanh_in_place(&mut tc[r * hsz..(r + 1) * hsz]);
                for j in 0..hsz {
                    h_next[r * hsz + j] = zr[3 * hsz + j] * tc[r * hsz + j];
                }
            }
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
            let c_prev = &lt.c[k * rows * hsz..(k + 1) * rows * hsz];
            let tc = &lt.tanh_c[k * rows * hsz..(k + 1) * rows * hsz];
            let z = &mut lt.gates[k * rows * h4..(k + 1) * rows * h4];
            let dcl = &mut dc[l];
            for r in 0..rows {
                let zr = &mut z[r * h4..(r + 1) * h4];
                for j in 0..hsz {
                    let at = r * hsz + j;
                    let (i, f, g, o) = (zr[j], zr[hsz + j], zr[2 * hsz + j], zr[3 * hsz + j]);
                    let t = tc[at];
                    let dht = dh[at];
                    let dct = dcl[at] + dht * o * (1.0 - t * t);
                    zr[j] = dct * g * i * (1.0 - i);
                    zr[hsz + j] = dct * c_prev[at] * f * (1.0 - f);
                    zr[2 * hsz + j] = dct * i * (1.0 - g * g);
                    zr[3 * hsz + j] = dht * t * o * (1.0 - o);
                    dcl[at] = dct * f;
                }
            }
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
    let total = steps * rows;
    for l in 0..nl {
        let lt = &tape.layers[l];
        let g = &mut grads.layers[l];
        let x: &[f32] = if l == 0 {
            &tape.input
        } else {
            &tape.layers[l - 1].h[rows * hsz..]
        };
        let d_in = w.layers[l].d_in;
        gemm(&mut g.w_ih, x, true, &lt.gates, false, d_in, total, h4);
        gemm(&mut g.w_hh, &lt.h, true, &lt.gates, false, hsz, total, h4);
        for row in lt.gates.chunks_exact(h4) {
            g.bias.iter_mut().zip(row).for_each(|(a, v)| *a += v);
        }
    }
    let top = &tape.layers[nl - 1].h[rows * hsz..];
    gemm(&mut grads.head_w, top, true, &tape.y, false, hsz, total, n);
    for row in tape.y.chunks_exact(n) {
        grads.head_b.iter_mut().zip(row).for_each(|(a, v)| *a += v);
    }
}

/// Per-tensor gradient-norm clipping and Adam, as burn's `AdamConfig::new()` with
/// `GradientClippingConfig::Norm` computes them.
#[derive(Debug, Clone)]
pub(crate) struct Adam {
    clip: Option<f32>,
    time: i32,
    moment_1: Weights,
    moment_2: Weights,
}

const BETA_1: f32 = 0.9;
const BETA_2: f32 = 0.999;
const EPSILON: f32 = 1e-5;

impl Adam {
    /// Zero moments shaped like `w`; `clip`: the norm threshold, `None` for none.
    pub fn new(w: &Weights, clip: Option<f32>) -> Self {
        Self {
            clip,
            time: 0,
            moment_1: w.zeros_like(),
            moment_2: w.zeros_like(),
        }
    }

    /// One step of `w` down `grads` (clipped in place) at `learning_rate`.
    pub fn step(&mut self, learning_rate: f64, w: &mut Weights, grads: &mut Weights) {
        self.time += 1;
        let bc2 = (1.0 - BETA_2.powi(self.time)).sqrt();
        let factor = bc2 / (1.0 - BETA_1.powi(self.time));
        let lr = learning_rate as f32;
        let tensors = w
            .tensors_mut()
            .into_iter()
            .zip(grads.tensors_mut())
            .zip(self.moment_1.tensors_mut())
            .zip(self.moment_2.tensors_mut());
        for (((p, g), m1), m2) in tensors {
            if let Some(threshold) = self.clip {
                let norm = g.iter().map(|v| v * v).sum::<f32>().sqrt();
                let coef = (threshold / (norm + f32::MIN_POSITIVE)).min(1.0);
                g.iter_mut().for_each(|v| *v *= coef);
            }
            for (((p, &g), m1), m2) in p
                .iter_mut()
                .zip(g.iter())
                .zip(m1.iter_mut())
                .zip(m2.iter_mut())
            {
                *m1 = *m1 * BETA_1 + g * (1.0 - BETA_1);
                *m2 = *m2 * BETA_2 + g * g * (1.0 - BETA_2);
                *p -= *m1 * factor / (m2.sqrt() + EPSILON * bc2) * lr;
            }
        }
    }
}

/// The learning crate's synthetic stand-in for the twin (shared with its integration tests).
#[cfg(test)]
#[path = "../../tests/common/synthetic.rs"]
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
    use crate::surrogate::data::{pack, prepare, state_dim};
    use crate::surrogate::model::{OutputTensors, chunk_loss};

    /// The largest difference between `got` and `want`, relative to `want`'s largest magnitude.
    fn relative(got: &[f32], want: &[f32]) -> f64 {
        assert_eq!(got.len(), want.len());
        let scale = want.iter().fold(0.0f32, |a, v| a.max(v.abs())).max(1e-12);
        let diff = got
            .iter()
            .zip(want)
            .fold(0.0f32, |a, (g, w)| a.max((g - w).abs()));
        f64::from(diff / scale)
    }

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
        let burn_grads = GradientsParams::from_grads(total.backward(), &net);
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
        let grad2 = |p: &Param<Tensor<2>>| to_vec_f32(burn_grads.get::<2>(p.id).unwrap());
        let grad1 = |p: &Param<Tensor<1>>| to_vec_f32(burn_grads.get::<1>(p.id).unwrap());
        let mut want = weights.zeros_like();
        for (l, cell) in net.cells.iter().enumerate() {
            want.layers[l].w_ih = grad2(&cell.input.weight);
            want.layers[l].bias = grad1(cell.input.bias.as_ref().unwrap());
            want.layers[l].w_hh = grad2(&cell.recurrent.weight);
        }
        want.head_w = grad2(&net.head.weight);
        want.head_b = grad1(net.head.bias.as_ref().unwrap());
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
            let mut plain = ours.zeros_like();
            for (l, cell) in burn_net.cells.iter().enumerate() {
                plain.layers[l].w_ih = to_vec_f32(g.get::<2>(cell.input.weight.id).unwrap());
                let bias = cell.input.bias.as_ref().unwrap();
                plain.layers[l].bias = to_vec_f32(g.get::<1>(bias.id).unwrap());
                plain.layers[l].w_hh = to_vec_f32(g.get::<2>(cell.recurrent.weight.id).unwrap());
            }
            plain.head_w = to_vec_f32(g.get::<2>(burn_net.head.weight.id).unwrap());
            let bias = burn_net.head.bias.as_ref().unwrap();
            plain.head_b = to_vec_f32(g.get::<1>(bias.id).unwrap());
            burn_net = optim.step(0.01, burn_net, g);
            adam.step(0.01, &mut ours, &mut plain);
            let after = Weights::from_net(&burn_net);
            for (i, (a, b)) in ours.tensors().into_iter().zip(after.tensors()).enumerate() {
                let diff = a
                    .iter()
                    .zip(b)
                    .fold(0.0f32, |d, (x, y)| d.max((x - y).abs()));
                assert!(diff < 1e-6, "step {step}, tensor {i}: {diff}");
            }
            ours = after;
        }
    }

    fn plain(a: &[f32], b: &[f32], r: usize, k: usize, q: usize) -> Vec<f32> {
        let mut c = vec![0.0; r * q];
        for i in 0..r {
            for j in 0..q {
                c[i * q + j] = (0..k).map(|t| a[i * k + t] * b[t * q + j]).sum();
            }
        }
        c
    }

    fn transpose(a: &[f32], r: usize, c: usize) -> Vec<f32> {
        let mut t = vec![0.0; r * c];
        for i in 0..r {
            for j in 0..c {
                t[j * r + i] = a[i * c + j];
            }
        }
        t
    }

    #[test]
    fn products_of_row_major_buffers_match_a_plain_loop_with_every_transpose() {
        // matrixmultiply's path, and the plain sums for a dimension of 5 or less.
        for (r, k, q) in [(9, 7, 11), (3, 7, 11), (9, 2, 11), (9, 7, 4)] {
            check_products(r, k, q);
        }
    }

    fn check_products(r: usize, k: usize, q: usize) {
        let a: Vec<f32> = (0..r * k).map(|i| ((i * 37) % 17) as f32 - 8.0).collect();
        let b: Vec<f32> = (0..k * q).map(|i| ((i * 11) % 13) as f32 - 6.0).collect();
        let want = plain(&a, &b, r, k, q);
        for (ta, tb) in [(false, false), (true, false), (false, true), (true, true)] {
            let aa = if ta { transpose(&a, r, k) } else { a.clone() };
            let bb = if tb { transpose(&b, k, q) } else { b.clone() };
            let mut c = vec![1.0; r * q];
            gemm(&mut c, &aa, ta, &bb, tb, r, k, q);
            let shifted: Vec<f32> = want.iter().map(|v| v + 1.0).collect();
            assert_eq!(c, shifted, "ta {ta} tb {tb}");
        }
    }
}

/// `work` on every job, the first on this thread and each other one on its own; the results in
/// the jobs' order.
fn on_threads<J: Send, R: Send>(jobs: Vec<J>, work: &(impl Fn(J) -> R + Sync)) -> Vec<R> {
    std::thread::scope(|s| {
        let mut jobs = jobs.into_iter();
        let Some(mine) = jobs.next() else {
            return Vec::new();
        };
        let handles: Vec<_> = jobs.map(|job| s.spawn(move || work(job))).collect();
        let mut out = vec![work(mine)];
        out.extend(
            handles
                .into_iter()
                .map(|h| h.join().expect("a training thread panicked")),
        );
        out
    })
}

/// The state of a kernel-trained surrogate: its weights, optimizer, and each training thread's
/// tape and gradient buffers.
#[derive(Debug, Clone)]
pub(crate) struct KernelTrainer {
    pub weights: Weights,
    adam: Adam,
    out: OutputConsts,
    tapes: Vec<Tape>,
    grads: Vec<Weights>,
}

impl KernelTrainer {
    /// Starts from `net`'s weights.
    pub fn new(net: &SurrogateNet, norm: &Normalization, config: &SurrogateConfig) -> Self {
        let weights = Weights::from_net(net);
        let clip = (config.grad_clip > 0.0).then_some(config.grad_clip as f32);
        let threads = config.train_threads.max(1);
        Self {
            adam: Adam::new(&weights, clip),
            out: OutputConsts::new(norm, config.output),
            tapes: vec![Tape::default(); threads],
            grads: vec![weights.zeros_like(); threads],
            weights,
        }
    }

    /// One group of trajectories through every chunk, one Adam step per chunk, its rows split
    /// over `config.train_threads` shares as burn's training splits them. Returns the sums of
    /// the one-step and rollout losses weighted by rows x steps, and that weight.
    #[allow(clippy::too_many_arguments)]
    pub fn train_group(
        &mut self,
        prepared: &[Prepared],
        group: &[usize],
        first: usize,
        learning_rate: f64,
        config: &SurrogateConfig,
        n: usize,
        m: usize,
    ) -> (f64, f64, f64) {
        let steps = group_steps(prepared, group);
        let parts = shares(group, config.train_threads.max(1));
        let mut carries: Vec<Option<Memory>> = vec![None; parts.len()];
        let mut each: Vec<_> = parts
            .iter()
            .map(|p| chunks(prepared, p, steps, config.rollout_steps, first, n, m))
            .collect();
        let (mut sum1, mut sum_r, mut weight) = (0.0, 0.0, 0.0);
        while let Some(batches) = each
            .iter_mut()
            .map(Iterator::next)
            .collect::<Option<Vec<_>>>()
        {
            let (w, out) = (&self.weights, &self.out);
            type Job<'j> = (
                (&'j (usize, usize, WindowBatch), &'j mut Option<Memory>),
                (&'j mut Tape, &'j mut Weights),
            );
            let work = |(((k0, _, batch), carry), (tape, grads)): Job<'_>| {
                let memory = if *k0 == 1 { None } else { carry.take() };
                let (loss, carried) = forward(w, out, batch, memory.as_ref(), tape);
                *carry = Some(carried);
                grads.tensors_mut().into_iter().for_each(|t| t.fill(0.0));
                let scale = batch.batch as f64 / group.len() as f64;
                backward(w, out, batch, tape, config.rollout_weight, scale, grads);
                loss
            };
            let jobs: Vec<_> = batches
                .iter()
                .zip(carries.iter_mut())
                .zip(self.tapes.iter_mut().zip(self.grads.iter_mut()))
                .collect();
            let losses: Vec<ChunkLoss> = on_threads(jobs, &work);
            for ((_, len, batch), loss) in batches.iter().zip(&losses) {
                let wgt = (len * batch.batch) as f64;
                sum1 += wgt * loss.one_step;
                sum_r += wgt * loss.rollout;
                weight += wgt;
            }
            let (total, rest) = self.grads[..batches.len()]
                .split_first_mut()
                .expect("at least one share");
            for g in rest.iter() {
                total.add(g);
            }
            self.adam.step(learning_rate, &mut self.weights, total);
        }
        (sum1, sum_r, weight)
    }

    /// Mean one-step and rollout losses over whole trajectories, forward only, as burn's
    /// validation runs them (groups of 256, chunks of full length), each group's rows split
    /// over the training threads.
    pub fn evaluate(
        &mut self,
        prepared: &[Prepared],
        config: &SurrogateConfig,
        n: usize,
        m: usize,
    ) -> (f64, f64) {
        let (w, out) = (&self.weights, &self.out);
        let (mut s1, mut sr, mut count) = (0.0, 0.0, 0.0);
        let all: Vec<usize> = (0..prepared.len()).collect();
        for group in all.chunks(256) {
            let steps = group_steps(prepared, group);
            let parts = shares(group, config.train_threads.max(1));
            let run = |(part, tape): (&[usize], &mut Tape)| {
                let (mut s1, mut sr, mut count) = (0.0, 0.0, 0.0);
                let mut carry: Option<Memory> = None;
                let len = config.rollout_steps;
                for (_, l, batch) in chunks(prepared, part, steps, len, len, n, m) {
                    let (loss, carried) = forward(w, out, &batch, carry.as_ref(), tape);
                    carry = Some(carried);
                    let wgt = (l * part.len()) as f64;
                    s1 += wgt * loss.one_step;
                    sr += wgt * loss.rollout;
                    count += wgt;
                }
                (s1, sr, count)
            };
            let jobs: Vec<_> = parts.into_iter().zip(self.tapes.iter_mut()).collect();
            let sums: Vec<(f64, f64, f64)> = on_threads(jobs, &run);
            for (a, b, c) in sums {
                s1 += a;
                sr += b;
                count += c;
            }
        }
        (s1 / count, sr / count)
    }
}
