//! Learned models of twinfault, the only crate that depends on burn:
//!
//! - [`surrogate`]: the LSTM surrogate of the digital twin (paper Sect. 2.2), trained in burn on
//!   healthy trajectories, with a plain-Rust [`SurrogateStep`] (exact and finite-difference
//!   Jacobians) for the EKF bank;
//! - [`classifier`]: the LSTM-only classifier baseline (Court et al. 2024).
//!
//! The burn backend is chosen in [`backend`]. Everything random is seeded from the configs
//! (`Xoshiro256PlusPlus` from `seed`; weights are drawn from it, not from burn's global RNG, and
//! so are the classifier's dropout masks). Training takes `&[Trajectory]` and the number of
//! diagnosed motors (`Manifest.robot.diagnosed`), so twin datasets drop in.
//!
//! # Surrogate: decisions and measurements
//!
//! Measured on the project's 2-core CPU while other builds ran (load 2-4), on the synthetic
//! stand-in for the twin in `tests/common/synthetic.rs` (first-order servo lag, ArmPi FPV
//! kinematics from the repo's URDF):
//!
//! - **State and input.** `x = [x, y, z, q_1..q_M]`, `u = [u_1..u_M]`; the network reads
//!   `(x_{k-1}, u_k)` normalized, plus each motor's normalized tracking error `u_k - q_{k-1}`
//!   (a linear function of the same inputs, folded into the first layer for the plain step:
//!   without it the network must form a small difference of two large, nearly equal inputs and
//!   learned far slower).
//! - **Output: the normalized increment** `(x_k - x_{k-1} - mean) / sd` ([`OutputMode`](surrogate::OutputMode)). On 100
//!   trajectories, 10 epochs: increment 0.50 mm one-step / 27 mm free run; absolute state
//!   11.1 mm one-step / 17 mm free run. The EKF lives on the one-step prediction, so increment.
//! - **Loss.** Truncated BPTT over whole trajectories (memory carried from step 0, as the filter
//!   runs it; chunks of 100 steps), one-step teacher-forced loss + a closed-loop loss of a free
//!   run started from the true state at every chunk (weight 1). Training on short windows that
//!   each restart from zero memory instead gave a model whose memory drifted on 1000-step runs.
//! - **400 healthy trajectories x 1000 steps, default config:** 36 epochs (early stop, best 28)
//!   in 298 s; held-out one-step RMSE 0.118 mm, 10-s free-run RMSE 5.5 mm (40 trajectories).
//! - **Step cost at hidden 64** (`benches/step.rs`, `examples/step_timing.rs`, load 2-4):
//!   step + exact Jacobian 2.4-3.6 us in `f32` (step alone 1.8-1.9 us), 5.6-6.5 us in `f64`;
//!   burn's batch-1 step 9-11 us in the same runs (3-4x the `f32` step + Jacobian) with the
//!   baseline x86-64 target (SSE2). Built for the host CPU (`.cargo/config.toml`,
//!   `target-cpu=native`), criterion gave 2.03 us for the `f32` step + exact Jacobian, 3.28 us
//!   in `f64` and 9.46 us for burn's batch-1 step in the same run; with the dot products and the
//!   tangent map in explicit SIMD vectors (`wide`, bit-identical) 1.68 us, 3.19 us and 9.06 us.
//!   Four steps at once ([`SurrogateStep::step_batch`], a bank's observers at one time step):
//!   6.15 us against 6.75 us one by one in `f32`. A single step streams its 77 KB of `f32` gate
//!   weights from L2; the batch reads each weight vector once for all four.
//! - **Backend.** burn's `flex` (pure Rust). `ndarray` was not rebuilt for this crate (the burn
//!   stack takes ~5 min to rebuild per feature change on 2 cores); the project's probe figures
//!   (`RUST_NOTES.md`: LSTM training step 1.3 s flex vs 1.9 s ndarray, batch-1 step 18 us vs
//!   250 us) already favour flex, and `cpu` cannot build offline.
//!
//! # Classifier
//!
//! The published configuration is the default ([`ClassifierConfig`]): two LSTM(100), dropout
//! 0.1, Adam (lr 1e-3), 30 epochs, batch 32, standardized `[u_1..u_M, x, y, z]`, head on the last
//! hidden state, early stopping on the validation loss (patience 5, best-validation model kept).
//! Downsampling: every 10th sample by default (1000 steps become 100). On the synthetic 5-class
//! 2000-trajectory set (1600 train / 400 validation): 30 epochs in 473 s here (7-8 s per epoch
//! when the machine was otherwise idle, 20+ s when other builds ran), best validation accuracy
//! 89 %, 90 % on 100 fresh trajectories, 2.4 ms inference per trajectory (batch 1). Factor 5
//! (200 steps) took 14-28 s per epoch (early stop after 21 epochs, 396 s, 67 %): too close to the
//! 10-minute budget under load, and no better.
#![warn(missing_docs)]

pub mod backend;
mod backprop;
pub mod classifier;
mod error;
mod kernel;
mod log;
mod lstm;
mod saved;
pub mod surrogate;

pub use classifier::{Classifier, ClassifierConfig, train_classifier};
pub use error::LearnError;
pub use kernel::Real;
pub use surrogate::{
    BatchScratch, LstmMemory, StepRequest, StepScratch, Surrogate, SurrogateConfig,
    SurrogateMetrics, SurrogateStep, surrogate_metrics, train_surrogate,
};
