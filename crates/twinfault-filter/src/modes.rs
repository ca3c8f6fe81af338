//! Failure modes of the bank and the model adapters that implement them.

use std::cell::RefCell;
use std::fmt;

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::model::DynamicsModel;

/// A system status one observer of the bank models.
///
/// In TOML: `"nominal"`, `{ stuck = { input = 1 } }`, `{ stuck_augmented = { input = 1 } }`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// The model as it is.
    Nominal,
    /// Input `input` replaced by a held value from the onset estimate on (paper Sect. 3.2: "fixing
    /// the input to the last valid value before the stuck failure occurs"). The value comes from
    /// the [`HoldValue`] configured for that input.
    Stuck {
        /// Index of the stuck input.
        input: usize,
    },
    /// Input `input` replaced, from the first step on, by an extra filter state `θ` with a small
    /// random walk (an augmented EKF): the stuck value is estimated, no onset estimate is needed.
    StuckAugmented {
        /// Index of the stuck input.
        input: usize,
    },
    /// Input `input` receives an unknown offset `θ` on top of its command (a steady-state error):
    /// `u_input + θ`, with `θ` an extra filter state starting at 0 and following a random walk, so
    /// that offsets that are redrawn now and then are tracked (an augmented EKF).
    OffsetAugmented {
        /// Index of the input with the offset.
        input: usize,
    },
}

impl Mode {
    /// The input this mode freezes, if any.
    pub fn stuck_input(&self) -> Option<usize> {
        match *self {
            Mode::Nominal | Mode::OffsetAugmented { .. } => None,
            Mode::Stuck { input } | Mode::StuckAugmented { input } => Some(input),
        }
    }
    /// The input with a steady-state offset, if this is an offset mode.
    pub fn offset_input(&self) -> Option<usize> {
        match *self {
            Mode::OffsetAugmented { input } => Some(input),
            _ => None,
        }
    }
    /// Whether the mode carries an extra filter state (`θ`).
    pub fn is_augmented(&self) -> bool {
        matches!(
            self,
            Mode::StuckAugmented { .. } | Mode::OffsetAugmented { .. }
        )
    }
    /// Whether this is a fault mode (not [`Mode::Nominal`]).
    pub fn is_fault(&self) -> bool {
        !matches!(self, Mode::Nominal)
    }
}

impl fmt::Display for Mode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Mode::Nominal => write!(f, "nominal"),
            Mode::Stuck { input } => write!(f, "stuck[{input}]"),
            Mode::StuckAugmented { input } => write!(f, "stuck_augmented[{input}]"),
            Mode::OffsetAugmented { input } => write!(f, "offset_augmented[{input}]"),
        }
    }
}

/// Where the value a stuck input is held at comes from.
///
/// In TOML: `"command"` or `{ estimate = 0 }`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HoldValue {
    /// The command itself: `u_{τ-1}[k]`, the last command before the onset estimate `τ` (`u_0[k]`
    /// when `τ = 0`), as in the paper.
    #[default]
    Command,
    /// The observer's estimate of a state component just before the onset, `x̂_{τ-1|τ-1}[i]`
    /// (`x_0[i]` when `τ = 0`), e.g. the motor's estimated position when the input is a position
    /// command that the motor follows with a lag.
    Estimate(usize),
}

/// `u` with one component replaced by a held value.
pub(crate) struct StuckModel<'a, M> {
    pub(crate) inner: &'a mut M,
    pub(crate) input: usize,
    pub(crate) value: f64,
    pub(crate) u: &'a mut [f64],
}

impl<M: DynamicsModel> DynamicsModel for StuckModel<'_, M> {
    type Memory = M::Memory;
    delegate_to_inner!();
    fn transition(
        &mut self,
        memory: &Self::Memory,
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
    ) -> Self::Memory {
        self.u.copy_from_slice(u);
        self.u[self.input] = self.value;
        self.inner.transition(memory, x, self.u, x_next)
    }
    fn transition_jacobian(
        &mut self,
        memory: &Self::Memory,
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
        dx: &mut DMatrix<f64>,
        mut du: Option<&mut DMatrix<f64>>,
    ) -> Option<Self::Memory> {
        self.u.copy_from_slice(u);
        self.u[self.input] = self.value;
        let mem =
            self.inner
                .transition_jacobian(memory, x, self.u, x_next, dx, du.as_deref_mut())?;
        if let Some(du) = du {
            du.column_mut(self.input).fill(0.0);
        }
        Some(mem)
    }
}

/// Buffers an [`AugmentedModel`] borrows.
#[derive(Debug, Clone)]
pub(crate) struct AugmentedScratch {
    pub(crate) fx: DMatrix<f64>,
    pub(crate) fu: DMatrix<f64>,
    pub(crate) h: RefCell<DMatrix<f64>>,
}

impl AugmentedScratch {
    pub(crate) fn new(n: usize, m: usize, p: usize) -> Self {
        AugmentedScratch {
            fx: DMatrix::zeros(n, n),
            fu: DMatrix::zeros(n, m),
            h: RefCell::new(DMatrix::zeros(p, n)),
        }
    }
}

/// State `[x; θ]`: `f_a([x; θ], u) = [f(x, u with u_k = θ); θ]`, `h_a([x; θ]) = h(x)`.
pub(crate) struct AugmentedModel<'a, M> {
    pub(crate) inner: &'a mut M,
    pub(crate) input: usize,
    /// `θ` is added to the command (offset mode) instead of replacing it (stuck mode).
    pub(crate) offset: bool,
    pub(crate) u: &'a mut [f64],
    pub(crate) scratch: &'a mut AugmentedScratch,
}

impl<M: DynamicsModel> DynamicsModel for AugmentedModel<'_, M> {
    type Memory = M::Memory;
    fn state_dim(&self) -> usize {
        self.inner.state_dim() + 1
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
    fn transition(
        &mut self,
        memory: &Self::Memory,
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
    ) -> Self::Memory {
        let n = x.len() - 1;
        self.u.copy_from_slice(u);
        self.u[self.input] = if self.offset {
            u[self.input] + x[n]
        } else {
            x[n]
        };
        x_next[n] = x[n];
        self.inner
            .transition(memory, &x[..n], self.u, &mut x_next[..n])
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
        let n = x.len() - 1;
        self.u.copy_from_slice(u);
        self.u[self.input] = if self.offset {
            u[self.input] + x[n]
        } else {
            x[n]
        };
        let s = &mut *self.scratch;
        let mem = self.inner.transition_jacobian(
            memory,
            &x[..n],
            self.u,
            &mut x_next[..n],
            &mut s.fx,
            Some(&mut s.fu),
        )?;
        x_next[n] = x[n];
        dx.fill(0.0);
        dx.view_mut((0, 0), (n, n)).copy_from(&s.fx);
        dx.view_mut((0, n), (n, 1))
            .copy_from(&s.fu.column(self.input));
        dx[(n, n)] = 1.0;
        if let Some(du) = du {
            du.fill(0.0);
            du.view_mut((0, 0), (n, s.fu.ncols())).copy_from(&s.fu);
            if !self.offset {
                // A stuck input no longer depends on its command.
                du.column_mut(self.input).fill(0.0);
            }
        }
        Some(mem)
    }
    fn measure(&self, x: &[f64], z: &mut [f64]) {
        self.inner.measure(&x[..x.len() - 1], z)
    }
    fn measure_jacobian(&self, x: &[f64], h: &mut DMatrix<f64>) -> bool {
        let n = x.len() - 1;
        let mut hb = self.scratch.h.borrow_mut();
        if !self.inner.measure_jacobian(&x[..n], &mut hb) {
            return false;
        }
        h.view_mut((0, 0), (hb.nrows(), n)).copy_from(&*hb);
        h.column_mut(n).fill(0.0);
        true
    }
}

/// How one observer's model differs from the bank's model at one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Adapter {
    /// The model as it is (nominal, or a stuck observer before its onset).
    Plain,
    /// [`StuckModel`] with input `input` held at `value`.
    Stuck { input: usize, value: f64 },
    /// [`AugmentedModel`] on input `input`.
    Augmented { input: usize, offset: bool },
}

impl Adapter {
    /// The adapted model over `inner`, borrowing the adapters' buffers.
    pub(crate) fn model<'a, M>(
        self,
        inner: &'a mut M,
        u: &'a mut [f64],
        scratch: &'a mut AugmentedScratch,
    ) -> ObserverModel<'a, M> {
        match self {
            Adapter::Plain => ObserverModel::Plain(inner),
            Adapter::Stuck { input, value } => ObserverModel::Stuck(StuckModel {
                inner,
                input,
                value,
                u,
            }),
            Adapter::Augmented { input, offset } => ObserverModel::Augmented(AugmentedModel {
                inner,
                input,
                offset,
                u,
                scratch,
            }),
        }
    }
}

/// One observer's model: the bank's model through its mode's adapter.
pub(crate) enum ObserverModel<'a, M> {
    Plain(&'a mut M),
    Stuck(StuckModel<'a, M>),
    Augmented(AugmentedModel<'a, M>),
}

macro_rules! dispatch {
    ($self:ident, $m:ident => $e:expr) => {
        match $self {
            ObserverModel::Plain($m) => $e,
            ObserverModel::Stuck($m) => $e,
            ObserverModel::Augmented($m) => $e,
        }
    };
}

impl<M: DynamicsModel> DynamicsModel for ObserverModel<'_, M> {
    type Memory = M::Memory;
    fn state_dim(&self) -> usize {
        dispatch!(self, m => m.state_dim())
    }
    fn input_dim(&self) -> usize {
        dispatch!(self, m => m.input_dim())
    }
    fn measurement_dim(&self) -> usize {
        dispatch!(self, m => m.measurement_dim())
    }
    fn initial_memory(&self) -> Self::Memory {
        dispatch!(self, m => m.initial_memory())
    }
    fn transition(
        &mut self,
        memory: &Self::Memory,
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
    ) -> Self::Memory {
        dispatch!(self, m => m.transition(memory, x, u, x_next))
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
        dispatch!(self, m => m.transition_jacobian(memory, x, u, x_next, dx, du))
    }
    fn measure(&self, x: &[f64], z: &mut [f64]) {
        dispatch!(self, m => m.measure(x, z))
    }
    fn measure_jacobian(&self, x: &[f64], h: &mut DMatrix<f64>) -> bool {
        dispatch!(self, m => m.measure_jacobian(x, h))
    }
}
