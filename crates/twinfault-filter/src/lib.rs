//! Extended Kalman filters and the multi-observer diagnosis bank of twinfault (the paper's
//! Sect. 3: one EKF per failure mode, residual RMSE decides).
//!
//! The crate knows only the [`DynamicsModel`] trait: a discrete-time state transition with an
//! optional exact Jacobian and a measurement function. A learned surrogate and a physics twin
//! both plug in through it; the tests here use analytic toy systems.
//!
//! - [`Ekf`] / [`EkfCore`]: predict and update exactly as the paper, Jacobians exact or by finite
//!   differences ([`jacobian`]), Joseph-form covariance update, Cholesky gain, allocation-free
//!   steps.
//! - [`ObserverBank`]: nominal, [`Mode::Stuck`] and [`Mode::StuckAugmented`] observers over a
//!   trajectory, detection ([`detect`]: the nominal observer's windowed residual with a CUSUM
//!   onset estimate, or, with augmented observers, a clipped likelihood-ratio CUSUM of the fault
//!   observers against the nominal one), the stuck observers' onsets ([`OnsetSource`], refined
//!   by maximum likelihood over candidate onsets with an [`OnsetProfile`]), RMSE decision, MMAE
//!   mode probabilities ([`mmae`]); [`OnlineBank`] does the same sample by sample.
//! - [`calibrate()`]: thresholds for a target false-alarm rate from healthy trajectories.
//! - [`ProfiledModel`]: counts and times a model's transitions inside a bank, to tell the
//!   model's share of the bank's time from the filters'.
//!
//! ```
//! use nalgebra::DMatrix;
//! use twinfault_filter::{BankConfig, DynamicsModel, HoldValue, Mode, ObserverBank};
//!
//! /// One first-order servo: q_k = q_{k-1} + 0.2 (u_k − q_{k-1}), measured directly.
//! struct Servo;
//! impl DynamicsModel for Servo {
//!     type Memory = ();
//!     fn state_dim(&self) -> usize { 1 }
//!     fn input_dim(&self) -> usize { 1 }
//!     fn measurement_dim(&self) -> usize { 1 }
//!     fn initial_memory(&self) {}
//!     fn transition(&mut self, _: &(), x: &[f64], u: &[f64], x_next: &mut [f64]) {
//!         x_next[0] = x[0] + 0.2 * (u[0] - x[0]);
//!     }
//!     fn measure(&self, x: &[f64], z: &mut [f64]) { z[0] = x[0]; }
//! }
//!
//! // The servo follows a ramp, then sticks at step 60.
//! let u: Vec<[f64; 1]> = (0..200).map(|k| [0.01 * k as f64]).collect();
//! let mut q = 0.0;
//! let z: Vec<[f64; 1]> = u.iter().enumerate().map(|(k, u)| {
//!     if k < 60 { q += 0.2 * (u[0] - q); }
//!     [q]
//! }).collect();
//! let mut config = BankConfig {
//!     hold_values: vec![HoldValue::Estimate(0)],
//!     ..BankConfig::default()
//! };
//! config.detection.threshold = Some(0.01);
//! let mut bank = ObserverBank::new(Servo, &config)?;
//! let d = bank.diagnose(&[0.0], &u, &z)?;
//! assert_eq!(d.predicted_mode(), Some(Mode::Stuck { input: 0 }));
//! assert!(d.onset_estimate.unwrap().abs_diff(60) <= 3);
//! # Ok::<(), twinfault_filter::FilterError>(())
//! ```
#![warn(missing_docs)]

/// The methods of a model adapter that passes dimensions, memory and measurements through to
/// `self.inner` unchanged (inside an `impl DynamicsModel` block).
macro_rules! delegate_to_inner {
    () => {
        fn state_dim(&self) -> usize {
            self.inner.state_dim()
        }
        fn input_dim(&self) -> usize {
            self.inner.input_dim()
        }
        fn measurement_dim(&self) -> usize {
            self.inner.measurement_dim()
        }
        fn initial_memory(&self) -> Self::Memory {
            self.inner.initial_memory()
        }
        fn measure(&self, x: &[f64], z: &mut [f64]) {
            self.inner.measure(x, z)
        }
        fn measure_jacobian(&self, x: &[f64], h: &mut nalgebra::DMatrix<f64>) -> bool {
            self.inner.measure_jacobian(x, h)
        }
    };
}

mod bank;
mod batch;
pub mod calibrate;
pub mod detect;
mod ekf;
mod error;
mod gate;
pub mod jacobian;
mod linalg;
pub mod mmae;
mod model;
mod modes;
mod online;
mod profile;

pub use bank::{
    AugmentedConfig, BankConfig, DecisionRule, Diagnosis, IsolationConfig, NominalStatistics,
    ObserverBank, OffsetRestart, OnsetChoice, OnsetProfile, OnsetSource, ScoreConfig, Trace,
    ValidatedBankConfig, priced_argmin,
};
pub use calibrate::{
    Calibration, CalibrationConfig, calibrate, empirical_quantile, log_score_prices,
    threshold_for_false_alarm_rate,
};
pub use detect::{Detection, DetectionConfig, DetectionStatistic, ResidualDetector};
pub use ekf::{Covariance, Ekf, EkfConfig, EkfCore, NoiseMatrices, StepStats};
pub use error::FilterError;
pub use gate::{
    MovementData, OffsetGate, fit_healthy_variance, movement_data, movement_data_since,
    movement_log_bayes_factor,
};
pub use jacobian::{DifferenceScheme, JacobianConfig};
pub use mmae::{MmaeConfig, ModeProbabilities};
pub use model::{DynamicsModel, ModelDims, TransitionRequest};
pub use modes::{HoldValue, Mode};
pub use online::{Event, OnlineBank};
pub use profile::{ModelProfile, ProfiledModel};
