//! Training gradients written out by hand, shared by the surrogate's and the classifier's
//! `trainer = "kernel"`: an LSTM layer's step forward and backward over a batch of rows, the
//! weights as plain buffers, the row-major products, and burn's default Adam.
//!
//! Layouts are row-major as burn stores the weights: `w_ih: [d_in, 4H]`, `w_hh: [H, 4H]`, gates
//! in the order `[i, f, g, o]`; every record is time-major (`[steps, rows, ..]`).

mod adam;
mod products;
mod weights;

pub(crate) use adam::Adam;
pub(crate) use products::{gemm, gemm_beta};
pub(crate) use weights::{LayerWeights, LayersAndHead, Weights, layers_and_head};

use crate::kernel::{sigmoid_in_place, tanh_in_place};

/// One layer's record of a sequence of steps, kept for its backward pass.
#[derive(Debug, Clone, Default)]
pub(crate) struct LayerTape {
    /// `h` before step 0, then after every step: `[steps + 1, rows, H]`.
    pub h: Vec<f32>,
    /// `c` likewise.
    pub c: Vec<f32>,
    /// Gate activations `[i, f, g, o]`: `[steps, rows, 4H]`; after
    /// [`backward_gates`](Self::backward_gates), the pre-activation gradients.
    pub gates: Vec<f32>,
    /// `tanh(c)` after every step: `[steps, rows, H]`.
    pub tanh_c: Vec<f32>,
}

impl LayerTape {
    /// Sized for `steps` steps of `rows` rows of width `hsz` (the contents are stale; the
    /// caller sets the initial `h` and `c`).
    pub fn resize(&mut self, steps: usize, rows: usize, hsz: usize) {
        self.h.resize((steps + 1) * rows * hsz, 0.0);
        self.c.resize((steps + 1) * rows * hsz, 0.0);
        self.gates.resize(steps * rows * 4 * hsz, 0.0);
        self.tanh_c.resize(steps * rows * hsz, 0.0);
    }

    /// Step `k` forward from the recorded `h` and `c` before it, on the input `x: [rows, d_in]`.
    pub fn forward_step(&mut self, lw: &LayerWeights, x: &[f32], k: usize, rows: usize) {
        let h4 = lw.bias.len();
        let hsz = h4 / 4;
        let z = &mut self.gates[k * rows * h4..(k + 1) * rows * h4];
        for row in z.chunks_exact_mut(h4) {
            row.copy_from_slice(&lw.bias);
        }
        gemm(z, x, false, &lw.w_ih, false, rows, lw.d_in, h4);
        let (hs, h_next) = self.h.split_at_mut((k + 1) * rows * hsz);
        let h_prev = &hs[k * rows * hsz..];
        gemm(z, h_prev, false, &lw.w_hh, false, rows, hsz, h4);
        let (cs, c_next) = self.c.split_at_mut((k + 1) * rows * hsz);
        let c_prev = &cs[k * rows * hsz..];
        let tc = &mut self.tanh_c[k * rows * hsz..(k + 1) * rows * hsz];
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

    /// Step `k` backward through the gates: `dh` is the gradient reaching `h` after the step,
    /// `dc` the one reaching `c` after it (replaced by the one reaching `c` before it); the
    /// step's gate record becomes the pre-activation gradients.
    pub fn backward_gates(
        &mut self,
        dh: &[f32],
        dc: &mut [f32],
        k: usize,
        rows: usize,
        hsz: usize,
    ) {
        let h4 = 4 * hsz;
        let c_prev = &self.c[k * rows * hsz..(k + 1) * rows * hsz];
        let tc = &self.tanh_c[k * rows * hsz..(k + 1) * rows * hsz];
        let z = &mut self.gates[k * rows * h4..(k + 1) * rows * h4];
        for r in 0..rows {
            let zr = &mut z[r * h4..(r + 1) * h4];
            for j in 0..hsz {
                let at = r * hsz + j;
                let (i, f, g, o) = (zr[j], zr[hsz + j], zr[2 * hsz + j], zr[3 * hsz + j]);
                let t = tc[at];
                let dht = dh[at];
                let dct = dc[at] + dht * o * (1.0 - t * t);
                zr[j] = dct * g * i * (1.0 - i);
                zr[hsz + j] = dct * c_prev[at] * f * (1.0 - f);
                zr[2 * hsz + j] = dct * i * (1.0 - g * g);
                zr[3 * hsz + j] = dht * t * o * (1.0 - o);
                dc[at] = dct * f;
            }
        }
    }

    /// Adds this layer's weight gradients over all `steps x rows` recorded rows into `g`, given
    /// its inputs `x: [steps, rows, d_in]` (after [`backward_gates`](Self::backward_gates) ran
    /// on every step).
    pub fn weight_grads(&self, x: &[f32], steps: usize, rows: usize, g: &mut LayerWeights) {
        let h4 = g.bias.len();
        let hsz = h4 / 4;
        let total = steps * rows;
        gemm(&mut g.w_ih, x, true, &self.gates, false, g.d_in, total, h4);
        gemm(
            &mut g.w_hh,
            &self.h,
            true,
            &self.gates,
            false,
            hsz,
            total,
            h4,
        );
        for row in self.gates.chunks_exact(h4) {
            g.bias.iter_mut().zip(row).for_each(|(a, v)| *a += v);
        }
    }
}

/// What the tests of the hand-written gradients compare with burn's.
#[cfg(test)]
pub(crate) mod testing {
    use burn::module::Param;
    use burn::optim::GradientsParams;
    use burn::tensor::Tensor;

    use super::{LayersAndHead, Weights};
    use crate::lstm::to_vec_f32;

    /// The largest difference between `got` and `want`, relative to `want`'s largest magnitude.
    pub fn relative(got: &[f32], want: &[f32]) -> f64 {
        assert_eq!(got.len(), want.len());
        let scale = want.iter().fold(0.0f32, |a, v| a.max(v.abs())).max(1e-12);
        f64::from(largest_difference(got, want) / scale)
    }

    /// The largest absolute difference between `a` and `b`.
    pub fn largest_difference(a: &[f32], b: &[f32]) -> f32 {
        a.iter()
            .zip(b)
            .fold(0.0f32, |d, (x, y)| d.max((x - y).abs()))
    }

    /// Asserts that every weight of `ours` is within `tol` of `theirs`'s.
    pub fn assert_close(ours: &Weights, theirs: &Weights, tol: f32, what: &str) {
        for (i, (a, b)) in ours.tensors().into_iter().zip(theirs.tensors()).enumerate() {
            let diff = largest_difference(a, b);
            assert!(diff < tol, "{what}, tensor {i}: {diff}");
        }
    }

    /// burn's gradients of a network's weights, as plain buffers.
    pub fn burn_grads(net: &impl LayersAndHead, grads: &GradientsParams) -> Weights {
        let (cells, head) = net.parts();
        let grad2 = |p: &Param<Tensor<2>>| to_vec_f32(grads.get::<2>(p.id).unwrap());
        let grad1 = |p: &Param<Tensor<1>>| to_vec_f32(grads.get::<1>(p.id).unwrap());
        let mut want = Weights::from_net(net).zeros_like();
        for (l, cell) in cells.iter().enumerate() {
            want.layers[l].w_ih = grad2(&cell.input.weight);
            want.layers[l].bias = grad1(cell.input.bias.as_ref().unwrap());
            want.layers[l].w_hh = grad2(&cell.recurrent.weight);
        }
        want.head_w = grad2(&head.weight);
        want.head_b = grad1(head.bias.as_ref().unwrap());
        want
    }
}
