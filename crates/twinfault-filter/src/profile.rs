//! How much of a bank's time its model takes: [`ProfiledModel`] times every transition call of
//! the model it wraps and counts them, so a benchmark can report the model's share of the bank
//! measured in the same run (the part no change to the filters can remove).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use nalgebra::DMatrix;

use crate::model::{DynamicsModel, TransitionRequest};

/// What a [`ProfiledModel`] and its clones have counted so far.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ModelProfile {
    /// Calls of [`DynamicsModel::transition`] (finite-difference evaluations included).
    pub transitions: u64,
    /// Calls of [`DynamicsModel::transition_jacobian`] that the model answered.
    pub jacobians: u64,
    /// Calls of [`DynamicsModel::transition_jacobian_batch`] that the model answered.
    pub batches: u64,
    /// Requests served by those batches.
    pub batched_requests: u64,
    /// Seconds spent inside the calls counted above (a Jacobian or batch call the model did not
    /// answer is neither counted nor timed).
    pub seconds: f64,
}

impl ModelProfile {
    /// Transitions with their Jacobian, one by one or batched: the observer steps a bank with
    /// exact Jacobians took.
    pub fn jacobian_steps(&self) -> u64 {
        self.jacobians + self.batched_requests
    }
}

#[derive(Debug, Default)]
struct Counters {
    transitions: AtomicU64,
    jacobians: AtomicU64,
    batches: AtomicU64,
    batched_requests: AtomicU64,
    nanos: AtomicU64,
}

impl Counters {
    /// Adds the time elapsed since `start` to the total, and `by` to `count`.
    fn record(&self, start: Instant, count: &AtomicU64, by: u64) {
        let nanos = u64::try_from(start.elapsed().as_nanos()).unwrap_or(u64::MAX);
        self.nanos.fetch_add(nanos, Ordering::Relaxed);
        count.fetch_add(by, Ordering::Relaxed);
    }
}

/// A model adapter that leaves every result as the wrapped model computes it and records how
/// often, and for how long, the transition is called. Clones share the counters, so a bank run
/// on several threads (each with its own clone) is counted as a whole.
///
/// The clock is read twice per call (tens of nanoseconds), so time a bank without the adapter
/// for the headline figure and with it for the model's share.
#[derive(Debug, Clone)]
pub struct ProfiledModel<M> {
    inner: M,
    counters: Arc<Counters>,
}

impl<M> ProfiledModel<M> {
    /// Wraps `inner` with fresh counters.
    pub fn new(inner: M) -> Self {
        Self {
            inner,
            counters: Arc::default(),
        }
    }

    /// The counts so far, over this model and all its clones.
    pub fn profile(&self) -> ModelProfile {
        let c = &*self.counters;
        let load = |a: &AtomicU64| a.load(Ordering::Relaxed);
        ModelProfile {
            transitions: load(&c.transitions),
            jacobians: load(&c.jacobians),
            batches: load(&c.batches),
            batched_requests: load(&c.batched_requests),
            seconds: load(&c.nanos) as f64 * 1e-9,
        }
    }

    /// The wrapped model.
    pub fn inner(&self) -> &M {
        &self.inner
    }
}

impl<M: DynamicsModel> DynamicsModel for ProfiledModel<M> {
    type Memory = M::Memory;
    delegate_to_inner!();

    fn transition(
        &mut self,
        memory: &Self::Memory,
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
    ) -> Self::Memory {
        let start = Instant::now();
        let out = self.inner.transition(memory, x, u, x_next);
        let c = &*self.counters;
        c.record(start, &c.transitions, 1);
        out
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
        let start = Instant::now();
        let out = self.inner.transition_jacobian(memory, x, u, x_next, dx, du);
        if out.is_some() {
            let c = &*self.counters;
            c.record(start, &c.jacobians, 1);
        }
        out
    }

    fn transition_jacobian_batch(
        &mut self,
        requests: &mut [TransitionRequest<'_, Self::Memory>],
    ) -> bool {
        let start = Instant::now();
        let answered = self.inner.transition_jacobian_batch(requests);
        if answered {
            let c = &*self.counters;
            c.record(start, &c.batches, 1);
            c.batched_requests
                .fetch_add(requests.len() as u64, Ordering::Relaxed);
        }
        answered
    }
}
