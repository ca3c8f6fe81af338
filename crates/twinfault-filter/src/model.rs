//! The model trait the filters are written against.

use nalgebra::DMatrix;

/// Discrete-time model `x_k = f(x_{k-1}, u_k; memory)`, `z_k = h(x_k) + v_k`.
///
/// `Memory` is deterministic internal state the filter does not estimate (e.g. an LSTM's
/// hidden/cell state); it is passed explicitly so that finite differences and several observers
/// can share one model. Each observer keeps its own memory and advances it along its own estimated
/// trajectory: `memory_k` is what [`transition`](Self::transition) returned for
/// `(memory_{k-1}, x̂_{k-1|k-1}, u_k)`.
///
/// Contract: [`transition`](Self::transition), [`transition_jacobian`](Self::transition_jacobian)
/// and [`measure`](Self::measure) are pure functions of their arguments (the `&mut self` is for
/// scratch buffers only). The bank relies on this: an observer that only differs from the nominal
/// one after some step is bit-for-bit equal to it before.
pub trait DynamicsModel {
    /// Internal state carried along, not estimated (use `()` for a plain state-space model).
    type Memory: Clone;
    /// Dimension `n` of the estimated state `x`.
    fn state_dim(&self) -> usize;
    /// Dimension `m` of the input `u`.
    fn input_dim(&self) -> usize;
    /// Dimension `p` of the measurement `z`.
    fn measurement_dim(&self) -> usize;
    /// Memory at the start of a trajectory.
    fn initial_memory(&self) -> Self::Memory;
    /// Writes `f(x, u)` into `x_next`, returns the advanced memory. Must be a pure function of its
    /// arguments.
    fn transition(
        &mut self,
        memory: &Self::Memory,
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
    ) -> Self::Memory;
    /// Optionally exact Jacobians: writes `f(x, u)` into `x_next`, `∂f/∂x` (n×n) into `dx` and, if
    /// `du` is `Some`, `∂f/∂u` (n×m) into it; returns the advanced memory. Returns `None` if the
    /// model has no exact Jacobian (then the filter uses finite differences through
    /// [`transition`](Self::transition)). A model that returns `Some` must fill `du` whenever it
    /// is given: the augmented stuck-mode observer takes its extra Jacobian column from it.
    fn transition_jacobian(
        &mut self,
        _memory: &Self::Memory,
        _x: &[f64],
        _u: &[f64],
        _x_next: &mut [f64],
        _dx: &mut DMatrix<f64>,
        _du: Option<&mut DMatrix<f64>>,
    ) -> Option<Self::Memory> {
        None
    }
    /// Several [`transition_jacobian`](Self::transition_jacobian) calls at once (the observers
    /// of a bank at one time step), for models that compute them faster together. Returns
    /// `false`, and writes nothing, when the model has no batched form (the default); the bank
    /// then steps its observers one at a time. A model that returns `true` must have filled
    /// every request exactly as `transition_jacobian` would (`memory_next` set): the bank's
    /// results may not depend on whether it batched.
    fn transition_jacobian_batch(
        &mut self,
        _requests: &mut [TransitionRequest<'_, Self::Memory>],
    ) -> bool {
        false
    }
    /// Writes `h(x)` into `z`.
    fn measure(&self, x: &[f64], z: &mut [f64]);
    /// Optionally the exact measurement Jacobian `∂h/∂x` (p×n) written into `h`; returns `false`
    /// when the model has none (then the filter uses finite differences through
    /// [`measure`](Self::measure)).
    fn measure_jacobian(&self, _x: &[f64], _h: &mut DMatrix<f64>) -> bool {
        false
    }
}

impl<M: DynamicsModel + ?Sized> DynamicsModel for &mut M {
    type Memory = M::Memory;
    fn state_dim(&self) -> usize {
        (**self).state_dim()
    }
    fn input_dim(&self) -> usize {
        (**self).input_dim()
    }
    fn measurement_dim(&self) -> usize {
        (**self).measurement_dim()
    }
    fn initial_memory(&self) -> Self::Memory {
        (**self).initial_memory()
    }
    fn transition(
        &mut self,
        memory: &Self::Memory,
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
    ) -> Self::Memory {
        (**self).transition(memory, x, u, x_next)
    }
    fn transition_jacobian(
        &mut self,
        memory: &Self::Memory,
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
        dx: &mut DMatrix<f64>,
        du: Option<&mut DMatrix<f64>>,
    ) -> Option<Self::Memory> {
        (**self).transition_jacobian(memory, x, u, x_next, dx, du)
    }
    fn transition_jacobian_batch(
        &mut self,
        requests: &mut [TransitionRequest<'_, Self::Memory>],
    ) -> bool {
        (**self).transition_jacobian_batch(requests)
    }
    fn measure(&self, x: &[f64], z: &mut [f64]) {
        (**self).measure(x, z)
    }
    fn measure_jacobian(&self, x: &[f64], h: &mut DMatrix<f64>) -> bool {
        (**self).measure_jacobian(x, h)
    }
}

/// One call of [`DynamicsModel::transition_jacobian_batch`]: the arguments of
/// [`transition_jacobian`](DynamicsModel::transition_jacobian) and where its results go.
#[derive(Debug)]
pub struct TransitionRequest<'a, Mem> {
    /// The memory before the transition.
    pub memory: &'a Mem,
    /// `x` (n).
    pub x: &'a [f64],
    /// `u` (m).
    pub u: &'a [f64],
    /// Receives `f(x, u)` (n).
    pub x_next: &'a mut [f64],
    /// Receives `∂f/∂x` (n×n).
    pub dx: &'a mut DMatrix<f64>,
    /// Receives `∂f/∂u` (n×m) when given.
    pub du: Option<&'a mut DMatrix<f64>>,
    /// Receives the advanced memory.
    pub memory_next: Option<Mem>,
}

/// The three dimensions of a model, for validating configurations against it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ModelDims {
    /// State dimension `n`.
    pub state: usize,
    /// Input dimension `m`.
    pub input: usize,
    /// Measurement dimension `p`.
    pub measurement: usize,
}

impl ModelDims {
    /// The dimensions a model reports.
    pub fn of<M: DynamicsModel + ?Sized>(model: &M) -> Self {
        ModelDims {
            state: model.state_dim(),
            input: model.input_dim(),
            measurement: model.measurement_dim(),
        }
    }
}
