//! The surrogate's output map constants for its hand-written training.

use crate::surrogate::config::OutputMode;
use crate::surrogate::data::Normalization;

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
