//! The surrogate network in burn: stacked fused LSTM layers and a linear head.
//!
//! Input at step k: [`Normalization::features`] of the previous filter state `x_{k-1}` and the
//! commands `u_k` (`n + 2m` values). Output: `y_k` (`n` values), mapped to the next state by the
//! [`Normalization::output_map`](super::data::Normalization::output_map) of the
//! [`OutputMode`].

use std::path::Path;

use burn::module::Module;
use burn::nn::Linear;
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;

use crate::backend::inference_device;
use crate::error::LearnError;
use crate::kernel::Real;
use crate::lstm::{CellState, LstmCell, linear, to_vec_f32};
use crate::saved;
use crate::surrogate::backprop::{OutputConsts, Weights};
use crate::surrogate::config::{OutputMode, SurrogateConfig};
use crate::surrogate::data::{Normalization, WindowBatch, state_dim};
use crate::surrogate::inference::{ExportedLayer, StepParts, SurrogateStep};

/// The surrogate's burn module.
#[derive(Module, Debug)]
pub struct SurrogateNet {
    /// LSTM layers, input first.
    pub cells: Vec<LstmCell>,
    /// `h -> y`, weight `[H, n]`.
    pub head: Linear,
}

impl SurrogateNet {
    /// A network with weights drawn from `rng` (PyTorch's default scales).
    pub fn new(
        rng: &mut Xoshiro256PlusPlus,
        n: usize,
        m: usize,
        hidden: usize,
        layers: usize,
        device: &Device,
    ) -> Self {
        let cells = (0..layers)
            .map(|l| LstmCell::new(rng, if l == 0 { n + 2 * m } else { hidden }, hidden, device))
            .collect();
        let k = 1.0 / (hidden as f64).sqrt();
        let head = linear(rng, hidden, n, true, k, device);
        Self { cells, head }
    }

    /// A zero memory for `batch` rows.
    pub fn zero_memory(&self, batch: usize, device: &Device) -> Vec<CellState> {
        self.cells
            .iter()
            .map(|c| c.zero_state(batch, device))
            .collect()
    }

    /// One step: `input: [batch, n + 2m]` (features) -> head output `[batch, n]` and the new
    /// memory.
    pub fn step(&self, input: Tensor<2>, memory: Vec<CellState>) -> (Tensor<2>, Vec<CellState>) {
        let mut x = input;
        let mut next = Vec::with_capacity(memory.len());
        for (cell, state) in self.cells.iter().zip(memory) {
            let s = cell.step(x, state);
            x = s.h.clone();
            next.push(s);
        }
        (self.head.forward(x), next)
    }
}

/// Constants of the output map in normalized-state units, `s_k = alpha s_{k-1} + r + g y`
/// (see [`OutputTensors::new`]).
#[derive(Debug, Clone)]
pub(crate) struct OutputTensors {
    /// Tracking-error features from normalized `s` and `u`: `e = c0 + c1 u - c2 s_q`, `[1, m]`.
    pub c0: Tensor<2>,
    pub c1: Tensor<2>,
    pub c2: Tensor<2>,
    pub alpha: f64,
    /// `[1, n]`
    pub r: Tensor<2>,
    /// `[1, n]`
    pub g: Tensor<2>,
}

impl OutputTensors {
    /// From the physical output map `x_k = alpha x_{k-1} + offset + scale y` and the state
    /// moments: with `s = (x - mu) / sd`,
    /// `s_k = alpha s_{k-1} + (offset + (alpha - 1) mu) / sd + (scale / sd) y`.
    pub fn new(norm: &Normalization, mode: OutputMode, device: &Device) -> Self {
        let c = OutputConsts::new(norm, mode);
        let row = |v: Vec<f32>| -> Tensor<2> {
            let len = v.len();
            Tensor::from_data(TensorData::new(v, [1, len]), device)
        };
        Self {
            c0: row(c.c0),
            c1: row(c.c1),
            c2: row(c.c2),
            alpha: norm.output_map(mode).0,
            r: row(c.r),
            g: row(c.g),
        }
    }

    /// Network input from normalized state `s: [B, n]` and commands `u: [B, m]`.
    pub fn features(&self, s: Tensor<2>, u: Tensor<2>) -> Tensor<2> {
        let m = u.dims()[1];
        let q = s.clone().narrow(1, 3, m);
        let e = u.clone() * self.c1.clone() - q * self.c2.clone() + self.c0.clone();
        Tensor::cat(vec![s, u, e], 1)
    }

    pub fn apply(&self, prev: Tensor<2>, y: Tensor<2>) -> Tensor<2> {
        let base = y * self.g.clone() + self.r.clone();
        if self.alpha == 0.0 {
            base
        } else {
            prev.mul_scalar(self.alpha) + base
        }
    }
}

/// Losses of one batch of windows.
pub(crate) struct WindowLoss {
    /// Mean squared one-step error of the head output (teacher-forced).
    pub one_step: Tensor<1>,
    /// Mean squared normalized state error of the closed-loop rollout.
    pub rollout: Tensor<1>,
}

/// Runs one chunk of a batch of trajectories. Rows `0..B` are teacher-forced (true previous
/// state in); rows `B..2B` start from the same memory and the true state at the chunk's first
/// step, then run closed-loop on their own predictions — both in the same tensor ops. `memory`
/// is the teacher-forced memory carried over from the previous chunk (`None`: zeros, the start of
/// a trajectory); the teacher-forced memory at the chunk's end is returned, detached
/// (truncated back-propagation through time).
pub(crate) fn chunk_loss(
    net: &SurrogateNet,
    out: &OutputTensors,
    batch: &WindowBatch,
    memory: Option<Vec<CellState>>,
    n: usize,
    m: usize,
    device: &Device,
) -> (WindowLoss, Vec<CellState>) {
    let (b, w) = (batch.batch, batch.window);
    let upload = |v: &Vec<f32>, d: usize| -> Tensor<3> {
        Tensor::from_data(TensorData::new(v.clone(), [b, w, d]), device)
    };
    let input = upload(&batch.input, n + 2 * m);
    let command = upload(&batch.command, m);
    let at = |t: &Tensor<3>, k: usize, d: usize| t.clone().narrow(1, k, 1).reshape([b, d]);
    let s_start = Tensor::from_data(
        TensorData::new(
            batch
                .prev_state
                .chunks_exact(w * n)
                .flat_map(|r| r[..n].iter().copied())
                .collect::<Vec<f32>>(),
            [b, n],
        ),
        device,
    );

    let mut memory: Vec<CellState> = match memory {
        None => net.zero_memory(2 * b, device),
        Some(mem) => mem
            .into_iter()
            .map(|s| CellState {
                h: Tensor::cat(vec![s.h.clone(), s.h], 0),
                c: Tensor::cat(vec![s.c.clone(), s.c], 0),
            })
            .collect(),
    };
    let mut s_free = s_start;
    let mut y_tf = Vec::with_capacity(w);
    let mut s_fr = Vec::with_capacity(w);
    for k in 0..w {
        let a_tf = at(&input, k, n + 2 * m);
        let a_fr = if k == 0 {
            a_tf.clone()
        } else {
            out.features(s_free.clone(), at(&command, k, m))
        };
        let (y, mem) = net.step(Tensor::cat(vec![a_tf, a_fr], 0), memory);
        memory = mem;
        s_free = out.apply(s_free, y.clone().narrow(0, b, b));
        s_fr.push(s_free.clone());
        y_tf.push(y.narrow(0, 0, b));
    }
    let y_tf: Tensor<3> = Tensor::stack(y_tf, 1);
    let s_fr: Tensor<3> = Tensor::stack(s_fr, 1);
    let target =
        |v: &Vec<f32>| Tensor::<3>::from_data(TensorData::new(v.clone(), [b, w, n]), device);
    let one_step = (y_tf - target(&batch.target)).square().mean();
    let rollout = (s_fr - target(&batch.state)).square().mean();
    let carried = memory
        .into_iter()
        .map(|s| CellState {
            h: s.h.narrow(0, 0, b).detach(),
            c: s.c.narrow(0, 0, b).detach(),
        })
        .collect();
    (WindowLoss { one_step, rollout }, carried)
}

/// File names inside a saved surrogate directory.
pub const MODEL_FILE: &str = "model.bpk";
/// The normalization statistics.
pub const NORMALIZATION_FILE: &str = "normalization.json";
/// The resolved [`SurrogateConfig`].
pub const CONFIG_FILE: &str = "config.json";

/// A trained surrogate: the burn network on the inference device, its normalization and the
/// config that produced it.
#[derive(Debug, Clone)]
pub struct Surrogate {
    pub(crate) net: SurrogateNet,
    pub(crate) norm: Normalization,
    pub(crate) config: SurrogateConfig,
}

impl Surrogate {
    /// A surrogate with freshly initialized weights (drawn from `config.seed`) around
    /// `normalization`: what training starts from; for tests and benchmarks of the step.
    pub fn untrained(
        normalization: Normalization,
        config: &SurrogateConfig,
    ) -> Result<Self, LearnError> {
        config.check()?;
        let m = normalization.diagnosed;
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(config.seed);
        let net = SurrogateNet::new(
            &mut rng,
            state_dim(m),
            m,
            config.hidden_size,
            config.layers,
            &inference_device(),
        );
        Ok(Self {
            net,
            norm: normalization,
            config: config.clone(),
        })
    }

    /// The config it was trained with.
    pub fn config(&self) -> &SurrogateConfig {
        &self.config
    }

    /// Its normalization statistics.
    pub fn normalization(&self) -> &Normalization {
        &self.norm
    }

    /// Number of diagnosed motors `M`.
    pub fn diagnosed(&self) -> usize {
        self.norm.diagnosed
    }

    /// Writes `model.bpk` (the burn record, `f32` as trained), `normalization.json` and
    /// `config.json` into `dir` (created if needed).
    pub fn save(&self, dir: &Path) -> Result<(), LearnError> {
        std::fs::create_dir_all(dir).map_err(|e| LearnError::io("cannot create", dir, e))?;
        write_json(&dir.join(NORMALIZATION_FILE), &self.norm)?;
        write_json(&dir.join(CONFIG_FILE), &self.config)?;
        let path = dir.join(MODEL_FILE);
        self.net
            .clone()
            .into_record()
            .save(&path)
            .map_err(|e| LearnError::Record {
                path: path.clone(),
                message: e.to_string(),
            })
    }

    /// Reads a directory written by [`save`](Self::save).
    pub fn load(dir: &Path) -> Result<Self, LearnError> {
        let norm_path = dir.join(NORMALIZATION_FILE);
        let norm: Normalization = read_json(&norm_path)?;
        norm.check_saved(&norm_path)?;
        let config_path = dir.join(CONFIG_FILE);
        let config: SurrogateConfig = read_json(&config_path)?;
        config
            .check()
            .map_err(|e| saved::invalid(&config_path, e.to_string()))?;
        let path = dir.join(MODEL_FILE);
        let record = burn::store::ModuleRecord::load(&path).map_err(|e| LearnError::Record {
            path: path.clone(),
            message: e.to_string(),
        })?;
        let device = inference_device();
        let m = norm.diagnosed;
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
        let skeleton = SurrogateNet::new(
            &mut rng,
            state_dim(m),
            m,
            config.hidden_size,
            config.layers,
            &device,
        );
        let net = skeleton
            .try_load_record(record)
            .map_err(|e| LearnError::Record {
                path: path.clone(),
                message: e.to_string(),
            })?;
        saved::check_weights(&path, &net)?;
        Ok(Self { net, norm, config })
    }

    pub(crate) fn parts(&self) -> StepParts {
        let m = self.norm.diagnosed;
        let n = state_dim(m);
        let w = Weights::from_net(&self.net);
        let f64s = |v: &[f32]| v.iter().copied().map(f64::from).collect::<Vec<_>>();
        let layers = w
            .layers
            .iter()
            .map(|l| ExportedLayer {
                d_in: l.d_in,
                w_ih: f64s(&l.w_ih),
                w_hh: f64s(&l.w_hh),
                bias: f64s(&l.bias),
            })
            .collect();
        let (alpha, offset, scale) = self.norm.output_map(self.config.output);
        let (feat_a, feat_c) = self.norm.feature_map();
        let typical: Vec<f64> = self
            .norm
            .state
            .sd
            .iter()
            .chain(&self.norm.command.sd)
            .copied()
            .collect();
        StepParts {
            n,
            m,
            hidden: self.config.hidden_size,
            layers,
            head_w: f64s(&w.head_w),
            head_b: f64s(&w.head_b),
            feat_a,
            feat_c,
            typical,
            alpha,
            offset,
            scale,
        }
    }

    /// The plain-Rust step with the trained weights, its arithmetic in `T` (`f32` for the
    /// filters, `f64` for finite-difference Jacobians): `to_step::<f32>()`.
    pub fn to_step<T: Real>(&self) -> SurrogateStep<T> {
        SurrogateStep::from_parts(&self.parts())
    }

    /// A stepper that runs every step through burn (batch 1, host -> tensor -> host), for
    /// comparison and timing.
    pub fn burn_stepper(&self) -> BurnStepper {
        let device = inference_device();
        let (alpha, offset, scale) = self.norm.output_map(self.config.output);
        BurnStepper {
            net: self.net.clone(),
            memory: self.net.zero_memory(1, &device),
            norm: self.norm.clone(),
            alpha,
            offset,
            scale,
            device,
        }
    }
}

/// One-step prediction through burn's forward pass, batch 1 (see [`Surrogate::burn_stepper`]).
#[derive(Debug, Clone)]
pub struct BurnStepper {
    net: SurrogateNet,
    memory: Vec<CellState>,
    norm: Normalization,
    alpha: f64,
    offset: Vec<f64>,
    scale: Vec<f64>,
    device: Device,
}

impl BurnStepper {
    /// Back to the zero memory.
    pub fn reset(&mut self) {
        self.memory = self.net.zero_memory(1, &self.device);
    }

    /// Predicts `x_k` from `x = x_{k-1}` and `u = u_k`, advancing the memory.
    pub fn step(&mut self, x: &[f64], u: &[f64]) -> Vec<f64> {
        let n = x.len();
        let mut features = vec![0.0; self.norm.feature_dim()];
        self.norm.features(x, u, &mut features);
        let input: Vec<f32> = features.iter().map(|&v| v as f32).collect();
        let width = input.len();
        let a = Tensor::from_data(TensorData::new(input, [1, width]), &self.device);
        let memory = std::mem::take(&mut self.memory);
        let (y, memory) = self.net.step(a, memory);
        self.memory = memory;
        let y = to_vec_f32(y);
        (0..n)
            .map(|i| self.alpha * x[i] + self.offset[i] + self.scale[i] * f64::from(y[i]))
            .collect()
    }
}

pub(crate) fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<(), LearnError> {
    let text = serde_json::to_string_pretty(value).map_err(|source| LearnError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    std::fs::write(path, text).map_err(|e| LearnError::io("cannot write", path, e))
}

pub(crate) fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, LearnError> {
    let text = std::fs::read_to_string(path).map_err(|e| LearnError::io("cannot read", path, e))?;
    serde_json::from_str(&text).map_err(|source| LearnError::Json {
        path: path.to_path_buf(),
        source,
    })
}
