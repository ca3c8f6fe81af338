//! From trajectories to the surrogate's filter state, normalization statistics and training
//! windows.
//!
//! Filter state `x = [x, y, z, q_1..q_M]` (m, rad) and input `u = [u_1..u_M]` (rad), with `M` the
//! number of diagnosed motors: the first `M` joint columns of a [`Trajectory`].

use serde::{Deserialize, Serialize};
use twinfault_data::Trajectory;

use crate::error::LearnError;
use crate::surrogate::config::OutputMode;

/// Size of the filter state for `diagnosed` motors: end-effector xyz plus one angle per motor.
pub fn state_dim(diagnosed: usize) -> usize {
    3 + diagnosed
}

/// Writes the filter state of step `k` (`[x, y, z, q_1..q_M]`) into `out` (length `3 + M`).
pub fn state_at(tr: &Trajectory, k: usize, diagnosed: usize, out: &mut [f64]) {
    out[..3].copy_from_slice(&tr.xyz[k]);
    out[3..3 + diagnosed].copy_from_slice(&tr.pos_at(k)[..diagnosed]);
}

/// The filter states of a whole trajectory, `steps x (3 + M)` row-major.
pub fn states(tr: &Trajectory, diagnosed: usize) -> Vec<f64> {
    let n = state_dim(diagnosed);
    let mut out = vec![0.0; tr.steps() * n];
    for (k, row) in out.chunks_exact_mut(n).enumerate() {
        state_at(tr, k, diagnosed, row);
    }
    out
}

/// The diagnosed motors' commands of a whole trajectory, `steps x M` row-major.
pub fn commands(tr: &Trajectory, diagnosed: usize) -> Vec<f64> {
    (0..tr.steps())
        .flat_map(|k| tr.cmd_at(k)[..diagnosed].iter().copied())
        .collect()
}

/// Mean and standard deviation per component.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Moments {
    /// Mean per component.
    pub mean: Vec<f64>,
    /// Standard deviation per component (floored, never 0).
    pub sd: Vec<f64>,
}

impl Moments {
    fn from_rows(rows: impl Iterator<Item = Vec<f64>>, dim: usize, floor: f64) -> Self {
        let (mut sum, mut sq, mut count) = (vec![0.0; dim], vec![0.0; dim], 0usize);
        for row in rows {
            for j in 0..dim {
                sum[j] += row[j];
                sq[j] += row[j] * row[j];
            }
            count += 1;
        }
        let nf = count.max(1) as f64;
        let mean: Vec<f64> = sum.iter().map(|s| s / nf).collect();
        let sd = sq
            .iter()
            .zip(&mean)
            .map(|(q, m)| (q / nf - m * m).max(0.0).sqrt().max(floor))
            .collect();
        Self { mean, sd }
    }
}

/// The normalization of the surrogate's inputs and outputs, from the training split only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normalization {
    /// Diagnosed motors `M`.
    pub diagnosed: usize,
    /// Of the filter state `x` (3 + M).
    pub state: Moments,
    /// Of the commands `u` (M).
    pub command: Moments,
    /// Of the one-step increments `x_k - x_{k-1}` (3 + M).
    pub increment: Moments,
    /// Of the tracking errors `u_{j,k} - q_{j,k-1}` (M).
    pub tracking: Moments,
}

impl Normalization {
    /// Checks statistics read from `path`: a motor count in range and, for each of the four
    /// moments, one finite mean and one positive finite deviation per component.
    pub(crate) fn check_saved(&self, path: &std::path::Path) -> Result<(), crate::LearnError> {
        use crate::saved::{check_diagnosed, check_moments};
        check_diagnosed(path, self.diagnosed)?;
        let (n, m) = (state_dim(self.diagnosed), self.diagnosed);
        for (what, moments, dim) in [
            ("state", &self.state, n),
            ("command", &self.command, m),
            ("increment", &self.increment, n),
            ("tracking", &self.tracking, m),
        ] {
            check_moments(path, what, &moments.mean, &moments.sd, dim)?;
        }
        Ok(())
    }

    /// Statistics over every step of `trajectories`.
    pub fn fit(trajectories: &[&Trajectory], diagnosed: usize) -> Self {
        let n = state_dim(diagnosed);
        let all_states: Vec<Vec<f64>> = trajectories.iter().map(|t| states(t, diagnosed)).collect();
        let state = Moments::from_rows(
            all_states
                .iter()
                .flat_map(|s| s.chunks_exact(n).map(<[f64]>::to_vec)),
            n,
            1e-6,
        );
        let increment = Moments::from_rows(
            all_states.iter().flat_map(|s| {
                s.chunks_exact(n)
                    .zip(s.chunks_exact(n).skip(1))
                    .map(|(a, b)| b.iter().zip(a).map(|(b, a)| b - a).collect::<Vec<_>>())
            }),
            n,
            1e-9,
        );
        let command = Moments::from_rows(
            trajectories
                .iter()
                .flat_map(|t| (0..t.steps()).map(move |k| t.cmd_at(k)[..diagnosed].to_vec())),
            diagnosed,
            1e-6,
        );
        let tracking = Moments::from_rows(
            trajectories.iter().flat_map(|t| {
                (1..t.steps()).map(move |k| {
                    let (u, q) = (&t.cmd_at(k)[..diagnosed], &t.pos_at(k - 1)[..diagnosed]);
                    u.iter().zip(q).map(|(u, q)| u - q).collect::<Vec<_>>()
                })
            }),
            diagnosed,
            1e-6,
        );
        Self {
            diagnosed,
            state,
            command,
            increment,
            tracking,
        }
    }

    /// Width of the network input: [`Normalization::features`].
    pub fn feature_dim(&self) -> usize {
        state_dim(self.diagnosed) + 2 * self.diagnosed
    }

    /// The network input for previous state `x` and commands `u` (physical units):
    /// `[(x - mean) / sd, (u - mean) / sd, (u_j - q_j - mean) / sd]`, the last block being each
    /// motor's tracking error. It is a linear function of `(x, u)`: the error only conditions
    /// what the network would otherwise have to form from two large, nearly equal inputs.
    pub fn features(&self, x: &[f64], u: &[f64], out: &mut [f64]) {
        let n = state_dim(self.diagnosed);
        let m = self.diagnosed;
        for j in 0..n {
            out[j] = (x[j] - self.state.mean[j]) / self.state.sd[j];
        }
        for j in 0..m {
            out[n + j] = (u[j] - self.command.mean[j]) / self.command.sd[j];
            out[n + m + j] = (u[j] - x[3 + j] - self.tracking.mean[j]) / self.tracking.sd[j];
        }
    }

    /// [`features`](Self::features) as `a = A v + c` with `v = [x, u]`: `(A, c)`, `A` row-major
    /// `feature_dim x (n + m)`.
    pub fn feature_map(&self) -> (Vec<f64>, Vec<f64>) {
        let (n, m) = (state_dim(self.diagnosed), self.diagnosed);
        let (d, w) = (self.feature_dim(), n + m);
        let mut c = vec![0.0; d];
        self.features(&vec![0.0; n], &vec![0.0; m], &mut c);
        let mut a = vec![0.0; d * w];
        let mut probe = vec![0.0; d];
        for i in 0..w {
            let mut v = vec![0.0; w];
            v[i] = 1.0;
            self.features(&v[..n], &v[n..], &mut probe);
            for f in 0..d {
                a[f * w + i] = probe[f] - c[f];
            }
        }
        (a, c)
    }

    /// The affine output map `x_k = alpha * x_{k-1} + offset + scale * y` for `mode`, per
    /// component: `(alpha, offset, scale)`.
    pub fn output_map(&self, mode: OutputMode) -> (f64, Vec<f64>, Vec<f64>) {
        match mode {
            OutputMode::Increment => (1.0, self.increment.mean.clone(), self.increment.sd.clone()),
            OutputMode::Absolute => (0.0, self.state.mean.clone(), self.state.sd.clone()),
        }
    }
}

/// Checks that every trajectory has `diagnosed` motors and at least `min_steps` steps.
pub(crate) fn check_trajectories(
    trajectories: &[&Trajectory],
    diagnosed: usize,
    min_steps: usize,
) -> Result<(), LearnError> {
    if diagnosed == 0 {
        return Err(LearnError::Data {
            problem: "diagnosed = 0: the surrogate needs at least one motor".into(),
        });
    }
    for tr in trajectories {
        if tr.n_joints < diagnosed {
            return Err(LearnError::Trajectory {
                trajectory: tr.id,
                problem: format!("{} joints but {diagnosed} diagnosed motors", tr.n_joints),
            });
        }
        if tr.steps() < min_steps {
            return Err(LearnError::Trajectory {
                trajectory: tr.id,
                problem: format!("{} steps, fewer than the {min_steps} needed", tr.steps()),
            });
        }
        tr.check().map_err(|problem| LearnError::Trajectory {
            trajectory: tr.id,
            problem,
        })?;
    }
    Ok(())
}

/// Host-side tensors of a batch of windows, `f32`, row-major `[batch, window, dim]`.
#[derive(Debug, Clone)]
pub(crate) struct WindowBatch {
    pub batch: usize,
    pub window: usize,
    /// Network input with the true previous state, [`Normalization::features`] (n + 2m).
    pub input: Vec<f32>,
    /// Normalized commands `u_k` (m).
    pub command: Vec<f32>,
    /// Normalized true state `s_k` (n), the closed-loop target.
    pub state: Vec<f32>,
    /// The one-step target of the head (n): normalized increment or normalized state.
    pub target: Vec<f32>,
    /// Normalized true previous state `s_{k-1}` at each step (n): the free run's start.
    pub prev_state: Vec<f32>,
}

/// A trajectory's states and commands, normalized once.
#[derive(Debug, Clone)]
pub(crate) struct Prepared {
    /// Normalized states, `steps x n`.
    pub s: Vec<f64>,
    /// Normalized commands, `steps x m`.
    pub u: Vec<f64>,
    /// Network input of each step `k >= 1` (row 0 unused), `steps x (n + 2m)`.
    pub a: Vec<f64>,
    /// Head targets for steps `1..`, `steps x n` (row 0 unused).
    pub y: Vec<f64>,
    pub steps: usize,
}

pub(crate) fn prepare(tr: &Trajectory, norm: &Normalization, mode: OutputMode) -> Prepared {
    let m = norm.diagnosed;
    let n = state_dim(m);
    let x = states(tr, m);
    let u = commands(tr, m);
    let s: Vec<f64> = x
        .chunks_exact(n)
        .flat_map(|r| (0..n).map(move |j| (r[j] - norm.state.mean[j]) / norm.state.sd[j]))
        .collect();
    let un: Vec<f64> = u
        .chunks_exact(m)
        .flat_map(|r| (0..m).map(move |j| (r[j] - norm.command.mean[j]) / norm.command.sd[j]))
        .collect();
    let d = norm.feature_dim();
    let mut a = vec![0.0; tr.steps() * d];
    for k in 1..tr.steps() {
        norm.features(
            &x[(k - 1) * n..k * n],
            &u[k * m..(k + 1) * m],
            &mut a[k * d..(k + 1) * d],
        );
    }
    let (alpha, offset, scale) = norm.output_map(mode);
    let mut y = vec![0.0; x.len()];
    for k in 1..tr.steps() {
        for j in 0..n {
            let target = x[k * n + j] - alpha * x[(k - 1) * n + j];
            y[k * n + j] = (target - offset[j]) / scale[j];
        }
    }
    Prepared {
        s,
        u: un,
        a,
        y,
        steps: tr.steps(),
    }
}

/// Packs windows `(trajectory, first predicted step)` of length `window` into a batch.
pub(crate) fn pack(
    prepared: &[Prepared],
    windows: &[(usize, usize)],
    window: usize,
    n: usize,
    m: usize,
) -> WindowBatch {
    let b = windows.len();
    let d = n + 2 * m;
    let mut out = WindowBatch {
        batch: b,
        window,
        input: Vec::with_capacity(b * window * d),
        command: Vec::with_capacity(b * window * m),
        state: Vec::with_capacity(b * window * n),
        target: Vec::with_capacity(b * window * n),
        prev_state: Vec::with_capacity(b * window * n),
    };
    for &(ti, k0) in windows {
        let p = &prepared[ti];
        for k in k0..k0 + window {
            let prev = &p.s[(k - 1) * n..k * n];
            let cmd = &p.u[k * m..(k + 1) * m];
            out.input
                .extend(p.a[k * d..(k + 1) * d].iter().map(|&v| v as f32));
            out.command.extend(cmd.iter().map(|&v| v as f32));
            out.state
                .extend(p.s[k * n..(k + 1) * n].iter().map(|&v| v as f32));
            out.target
                .extend(p.y[k * n..(k + 1) * n].iter().map(|&v| v as f32));
            out.prev_state.extend(prev.iter().map(|&v| v as f32));
        }
    }
    out
}
