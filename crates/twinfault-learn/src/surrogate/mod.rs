//! The LSTM surrogate of the digital twin (paper Sect. 2.2, issue 3).
//!
//! The filter state is `x = [x, y, z, q_1..q_M]` (m, rad), the input `u = [u_1..u_M]` (rad), `M`
//! the diagnosed motors. At step k the LSTM reads `(x_{k-1}, u_k)` — the paper's previous
//! end-effector position and current commands, plus the previous motor positions (the paper's
//! Fig. 2 has the model output them as well; feeding them back makes the filter state
//! self-contained) — and predicts `x_k`.
//!
//! - [`config`]: the [`SurrogateConfig`].
//! - [`data`]: the state layout, normalization, training windows.
//! - [`model`]: the burn network, the trained [`Surrogate`], save/load.
//! - [`training`]: [`train_surrogate`] and its report; `backprop`: its hand-written gradients
//!   (`trainer = "kernel"`).
//! - [`inference`]: the plain-Rust [`SurrogateStep`] for the filters.
//! - [`metrics`]: RMSE and timing figures.

mod backprop;
pub mod config;
pub mod data;
pub mod inference;
pub mod metrics;
pub mod model;
pub mod training;

pub use config::{OutputMode, SurrogateConfig, Trainer};
pub use inference::{BatchScratch, LstmMemory, StepRequest, StepScratch, SurrogateStep};
pub use metrics::{StepTiming, SurrogateMetrics, surrogate_metrics};
pub use model::{BurnStepper, Surrogate};
pub use training::{EpochStats, StopReason, TrainReport, train_surrogate};
