//! The nominal observer's kept estimates: before its onset (and after it, while the command equals
//! its held value) a plain stuck observer computes exactly what the nominal one did, so it starts
//! from the nominal estimate there instead of recomputing the steps before.

use super::Engine;
use crate::ekf::EkfCore;
use crate::model::DynamicsModel;

/// The nominal observer's estimates after steps `0..len`, in reused buffers.
pub(super) struct NominalHistory<Mem> {
    /// Whether to keep them (the bank has plain stuck observers).
    pub(super) keep: bool,
    /// Number of steps kept.
    pub(super) len: usize,
    x: Vec<f64>,
    cov: Vec<f64>,
    memory: Vec<Mem>,
}

impl<Mem: Clone> NominalHistory<Mem> {
    /// An empty history that keeps estimates when `keep` is set.
    pub(super) fn new(keep: bool) -> Self {
        NominalHistory {
            keep,
            len: 0,
            x: Vec::new(),
            cov: Vec::new(),
            memory: Vec::new(),
        }
    }

    /// Appends the estimate after the next step.
    pub(super) fn push(&mut self, core: &EkfCore<Mem>) {
        let (n, k) = (core.state().len(), self.len);
        let x = core.state();
        let cov = core.covariance().as_slice();
        if self.x.len() < (k + 1) * n {
            self.x.resize((k + 1) * n, 0.0);
            self.cov.resize((k + 1) * n * n, 0.0);
        }
        self.x[k * n..(k + 1) * n].copy_from_slice(x);
        self.cov[k * n * n..(k + 1) * n * n].copy_from_slice(cov);
        match self.memory.get_mut(k) {
            Some(m) => m.clone_from(core.memory()),
            None => self.memory.push(core.memory().clone()),
        }
        self.len += 1;
    }
}

impl<M: DynamicsModel> Engine<M> {
    /// Gives a not-yet-started stuck observer the nominal observer's records and estimate of
    /// steps `0..from`, which it would compute exactly as the nominal one did (its onset, or
    /// where the command first leaves its held value: [`stuck_start`](Self::stuck_start)).
    pub(super) fn start_from_nominal(&mut self, i: usize, from: usize) {
        let nominal = self.cfg.nominal;
        let (done, diverged, failure) = {
            let nom = &self.obs[nominal];
            (nom.sq.len(), nom.diverged, nom.failure.clone())
        };
        // Steps the history can replace: those the nominal observer has run and kept.
        let shared = match diverged {
            Some(d) if d < from => from.min(done),
            _ => from.min(self.history.len),
        };
        if shared == 0 {
            return;
        }
        let (before, after) = self.obs.split_at_mut(i.max(nominal));
        let (o, nom) = if i > nominal {
            (&mut after[0], &before[nominal])
        } else {
            (&mut before[i], &after[0])
        };
        o.sq.extend_from_slice(&nom.sq[..shared]);
        o.ll.extend_from_slice(&nom.ll[..shared]);
        let n = nom.core.dims().0;
        let dim = o.core.dims().0;
        if self.cfg.raw.trace {
            let p = self.cfg.dims.measurement;
            o.trace_z.extend_from_slice(&nom.trace_z[..shared * p]);
            if dim == n {
                o.trace_x.extend_from_slice(&nom.trace_x[..shared * n]);
            } else {
                // An estimated held value has no `θ` before the onset (where it starts).
                for row in nom.trace_x[..shared * n].chunks_exact(n) {
                    o.trace_x.extend_from_slice(row);
                    o.trace_x.extend(std::iter::repeat_n(f64::NAN, dim - n));
                }
            }
        }
        match diverged {
            Some(d) if d < shared => {
                o.diverged = Some(d);
                o.failure = failure;
            }
            _ => {
                let k = shared - 1;
                let h = &self.history;
                o.core.resume(
                    &h.x[k * n..(k + 1) * n],
                    &h.cov[k * n * n..(k + 1) * n * n],
                    &h.memory[k],
                    shared,
                );
                if dim > n {
                    // `θ` (set to the held value at the onset) starts with its prior variance.
                    let variance = self.cfg.raw.augmented.initial_variance;
                    o.core.restart_component(n, 0.0, variance);
                }
            }
        }
        o.trace_s = f64::NAN;
    }
}
