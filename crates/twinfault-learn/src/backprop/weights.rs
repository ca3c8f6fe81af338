//! An LSTM network's weights (and gradients) as plain buffers: the layers and the linear head
//! the surrogate and the classifier share.

use burn::module::Param;
use burn::nn::Linear;
use burn::tensor::{Device, Tensor, TensorData};

use crate::lstm::{LstmCell, to_vec_f32};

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

/// A burn network of stacked LSTM layers and a linear head: the surrogate's and the
/// classifier's.
pub(crate) trait LayersAndHead {
    /// The layers, input first, and the head.
    fn parts(&self) -> (&[LstmCell], &Linear);
    /// The network of these layers and head.
    fn from_parts(cells: Vec<LstmCell>, head: Linear) -> Self;
}

/// [`LayersAndHead`] for a network struct whose fields are `cells` and `head`.
macro_rules! layers_and_head {
    ($net:ty) => {
        impl $crate::backprop::LayersAndHead for $net {
            fn parts(&self) -> (&[$crate::lstm::LstmCell], &burn::nn::Linear) {
                (&self.cells, &self.head)
            }

            fn from_parts(cells: Vec<$crate::lstm::LstmCell>, head: burn::nn::Linear) -> Self {
                Self { cells, head }
            }
        }
    };
}
pub(crate) use layers_and_head;

/// A network's weights as plain buffers (or their gradients, same shapes).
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
    pub fn from_net(net: &impl LayersAndHead) -> Self {
        let (cells, head) = net.parts();
        let layers = cells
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
        let head_w = to_vec_f32(head.weight.val());
        let hidden = cells[0].hidden;
        let n = head_w.len() / hidden;
        Self {
            hidden,
            n,
            layers,
            head_w,
            head_b: bias_of(head, n),
        }
    }

    /// A burn network with these weights, on `device`.
    pub fn to_net<N: LayersAndHead>(&self, device: &Device) -> N {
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
        let head = Linear {
            weight: param2(&self.head_w, [h, self.n]),
            bias: Some(param1(&self.head_b)),
        };
        N::from_parts(cells, head)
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
