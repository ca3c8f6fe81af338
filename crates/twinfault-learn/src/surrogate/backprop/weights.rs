//! The network's weights (and gradients) as plain buffers, and the output map's constants.

use burn::module::Param;
use burn::nn::Linear;
use burn::tensor::{Device, Tensor, TensorData};

use crate::lstm::{LstmCell, to_vec_f32};
use crate::surrogate::config::OutputMode;
use crate::surrogate::data::Normalization;
use crate::surrogate::model::SurrogateNet;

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

/// The output map and feature constants in normalized units, `f32` (see
/// [`OutputTensors::new`](crate::surrogate::model::OutputTensors::new), which uploads them):
/// the tracking-error feature `e = c0 + c1 u - c2 s_q` and the map `s_k = alpha s_{k-1} + r + g y`.
#[derive(Debug, Clone)]
pub(crate) struct OutputConsts {
    /// `[m]`.
    pub c0: Vec<f32>,
    /// `[m]`.
    pub c1: Vec<f32>,
    /// `[m]`.
    pub c2: Vec<f32>,
    /// `alpha` in `f32` (`OutputTensors` keeps the `f64` one).
    pub alpha: f32,
    /// `[n]`.
    pub r: Vec<f32>,
    /// `[n]`.
    pub g: Vec<f32>,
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
