//! Batched transitions for the bank: the observers' model calls of one time step computed in one
//! [`DynamicsModel::transition_jacobian_batch`] call, then handed to each observer's EKF step.
//!
//! Each observer's request is found by running its mode adapter over a [`Recorder`], which notes
//! the arguments that reach the bank's model and computes nothing; the EKF step then runs over a
//! [`Replay`], which answers that exact call (same memory, bitwise-equal `x` and `u`) from the
//! batch and passes any other call through. So an observer's step is the same computation with or
//! without batching, and the mode logic exists once.

use nalgebra::DMatrix;

use crate::model::{DynamicsModel, TransitionRequest};

/// One observer's recorded request and, once the batch ran, its answer.
#[derive(Debug, Clone)]
pub(crate) struct Slot<Mem> {
    /// A request was recorded for the coming step.
    pub(crate) recorded: bool,
    /// The batch answered it; the next matching call is served from here.
    pub(crate) ready: bool,
    /// Address of the memory the request was made with (identifies the observer's EKF).
    memory: usize,
    x: Vec<f64>,
    u: Vec<f64>,
    want_du: bool,
    x_next: Vec<f64>,
    dx: DMatrix<f64>,
    du: DMatrix<f64>,
    memory_next: Option<Mem>,
}

impl<Mem> Slot<Mem> {
    /// A slot for a model with state dimension `n` and input dimension `m`.
    pub(crate) fn new(n: usize, m: usize) -> Self {
        Slot {
            recorded: false,
            ready: false,
            memory: 0,
            x: vec![0.0; n],
            u: vec![0.0; m],
            want_du: false,
            x_next: vec![0.0; n],
            dx: DMatrix::zeros(n, n),
            du: DMatrix::zeros(n, m),
            memory_next: None,
        }
    }

    /// Forgets a recorded or unused answer.
    pub(crate) fn clear(&mut self) {
        self.recorded = false;
        self.ready = false;
        self.memory_next = None;
    }

    fn matches(&self, memory: &Mem, x: &[f64], u: &[f64], want_du: bool) -> bool {
        let same = |a: &[f64], b: &[f64]| {
            a.len() == b.len() && a.iter().zip(b).all(|(p, q)| p.to_bits() == q.to_bits())
        };
        self.memory == address(memory)
            && want_du == self.want_du
            && same(x, &self.x)
            && same(u, &self.u)
    }
}

fn address<Mem>(memory: &Mem) -> usize {
    std::ptr::from_ref(memory) as usize
}

/// Runs the model on every recorded slot in one batch (pairing slot `i` with `memories[i]`);
/// marks them ready. Returns `false`, with every slot cleared, when the model has no batched form.
pub(crate) fn run_batch<'m, M: DynamicsModel>(
    model: &mut M,
    slots: &mut [Slot<M::Memory>],
    memories: impl Iterator<Item = &'m M::Memory>,
) -> bool
where
    M::Memory: 'm,
{
    let mut requests: Vec<TransitionRequest<'_, M::Memory>> = slots
        .iter_mut()
        .zip(memories)
        .filter(|(s, _)| s.recorded)
        .map(|(s, memory)| {
            let Slot {
                x,
                u,
                want_du,
                x_next,
                dx,
                du,
                ..
            } = s;
            TransitionRequest {
                memory,
                x,
                u,
                x_next,
                dx,
                du: want_du.then_some(du),
                memory_next: None,
            }
        })
        .collect();
    if !model.transition_jacobian_batch(&mut requests) {
        drop(requests);
        slots.iter_mut().for_each(Slot::clear);
        return false;
    }
    let answers: Vec<Option<M::Memory>> =
        requests.iter_mut().map(|r| r.memory_next.take()).collect();
    drop(requests);
    for (s, memory) in slots.iter_mut().filter(|s| s.recorded).zip(answers) {
        s.recorded = false;
        s.ready = memory.is_some();
        s.memory_next = memory;
    }
    true
}

/// Notes the arguments of the one `transition_jacobian` call that reaches it; computes nothing
/// (returns `None`).
pub(crate) struct Recorder<'a, M: DynamicsModel> {
    pub(crate) inner: &'a M,
    pub(crate) slot: &'a mut Slot<M::Memory>,
}

impl<M: DynamicsModel> DynamicsModel for Recorder<'_, M> {
    type Memory = M::Memory;
    delegate_to_inner!();
    fn transition(
        &mut self,
        _memory: &Self::Memory,
        _x: &[f64],
        _u: &[f64],
        x_next: &mut [f64],
    ) -> Self::Memory {
        // Never reached: the bank records through `transition_jacobian` only. Answer something
        // harmless rather than panic; the recorded slot stays unset.
        x_next.fill(f64::NAN);
        self.inner.initial_memory()
    }
    fn transition_jacobian(
        &mut self,
        memory: &Self::Memory,
        x: &[f64],
        u: &[f64],
        _x_next: &mut [f64],
        _dx: &mut DMatrix<f64>,
        du: Option<&mut DMatrix<f64>>,
    ) -> Option<Self::Memory> {
        let s = &mut *self.slot;
        if s.x.len() == x.len() && s.u.len() == u.len() {
            s.x.copy_from_slice(x);
            s.u.copy_from_slice(u);
            s.want_du = du.is_some();
            s.memory = address(memory);
            s.recorded = true;
        }
        None
    }
}

/// The bank's model, answering the recorded call from the batch.
pub(crate) struct Replay<'a, M: DynamicsModel> {
    pub(crate) inner: &'a mut M,
    pub(crate) slot: &'a mut Slot<M::Memory>,
}

impl<M: DynamicsModel> DynamicsModel for Replay<'_, M> {
    type Memory = M::Memory;
    delegate_to_inner!();
    fn transition(
        &mut self,
        memory: &Self::Memory,
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
    ) -> Self::Memory {
        self.inner.transition(memory, x, u, x_next)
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
        let s = &mut *self.slot;
        if s.ready && s.matches(memory, x, u, du.is_some()) {
            s.ready = false;
            x_next.copy_from_slice(&s.x_next);
            dx.copy_from(&s.dx);
            if let Some(du) = du {
                du.copy_from(&s.du);
            }
            return s.memory_next.take();
        }
        s.clear();
        self.inner.transition_jacobian(memory, x, u, x_next, dx, du)
    }
}
