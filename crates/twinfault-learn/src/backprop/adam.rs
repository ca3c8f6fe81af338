//! burn's default optimizer, written out: per-tensor norm clipping, then Adam.

use super::Weights;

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
