//! Stepping one observer: its model adapter for the step (the held input of a stuck observer, the
//! extra state of an augmented one), and the batching of the due observers' transitions into one
//! model call, whose results are bit-for-bit those of stepping the observers one at a time.

use super::{Engine, Observer};
use crate::OffsetRestart;
use crate::batch::{Recorder, Replay, run_batch};
use crate::model::DynamicsModel;
use crate::modes::{Adapter, HoldValue, Mode};

impl<M: DynamicsModel> Engine<M> {
    /// Observer `i`'s adapter at step `k`. Fixes the held value of a stuck observer at its onset
    /// (and there its `θ`, when it estimates the held value) and the initial `θ` of a
    /// stuck-augmented one; calling it again for the same step (the recording pass, then the
    /// step) gives the same adapter.
    fn adapter(&mut self, i: usize, k: usize, u: &[f64], u_prev: &[f64]) -> Adapter {
        let o = &mut self.obs[i];
        match o.mode {
            Mode::Nominal => Adapter::Plain,
            Mode::Stuck { .. } if k < o.onset => Adapter::Plain,
            Mode::Stuck { input } => {
                let value = match o.hold {
                    Some(v) if k != o.onset => v,
                    _ => match self.cfg.hold[input] {
                        HoldValue::Command => u_prev[input],
                        HoldValue::Estimate(j) => o.core.state()[j],
                    },
                };
                o.hold = Some(value);
                let n = self.x0.len();
                if o.core.dims().0 == n {
                    Adapter::Stuck { input, value }
                } else {
                    // The held value is estimated: `θ` starts at it at the onset (its variance
                    // was set when the observer started from the nominal one).
                    debug_assert!(
                        k >= o.onset,
                        "an estimating stuck observer before its onset"
                    );
                    if k == o.onset {
                        o.core.state_mut()[n] = value;
                    }
                    Adapter::Augmented {
                        input,
                        offset: false,
                    }
                }
            }
            Mode::StuckAugmented { input } => {
                if k == 0 {
                    let n = self.x0.len();
                    o.core.state_mut()[n] = match self.cfg.hold[input] {
                        HoldValue::Command => u[input],
                        HoldValue::Estimate(j) => self.x0[j],
                    };
                }
                Adapter::Augmented {
                    input,
                    offset: false,
                }
            }
            // θ starts at 0 (the state vector is zeroed past the model's state), and again at
            // each movement when so configured (idempotent: this runs twice for one step).
            Mode::OffsetAugmented { input } => {
                let augmented = &self.cfg.raw.augmented;
                if self.movement_start && augmented.offset_restart == OffsetRestart::Movement {
                    let n = self.x0.len();
                    // The movement that ends here is recorded once (the first of the two
                    // calls; the second finds it empty).
                    if augmented.offset_gate.is_some() {
                        o.close_movement(augmented, n, k);
                    }
                    o.segment_start = k;
                    o.settled = None;
                    o.core
                        .restart_component(n, 0.0, augmented.offset_initial_variance);
                } else if augmented.offset_settle_steps > 0
                    && self.rest_steps == augmented.offset_settle_steps
                {
                    // Idempotent too: the state has not moved between the two calls.
                    o.settle(self.x0.len(), k);
                }
                Adapter::Augmented {
                    input,
                    offset: true,
                }
            }
        }
    }

    /// Computes, in one batch, the transitions that the observers `include` picks (among those
    /// whose next step is `k`) will ask for at step `k`; their [`step_observer`](Self::step_observer)
    /// calls are then answered from it. Does nothing unless at least two are due and the model
    /// batches.
    pub(super) fn batch_step(
        &mut self,
        k: usize,
        u: &[f64],
        u_prev: &[f64],
        include: impl Fn(usize, &Mode) -> bool,
    ) {
        if !self.batching {
            return;
        }
        let due = |i: usize, o: &Observer<M::Memory>| {
            include(i, &o.mode) && o.sq.len() == k && o.diverged.is_none()
        };
        if self
            .obs
            .iter()
            .enumerate()
            .filter(|(i, o)| due(*i, o))
            .count()
            < 2
        {
            return;
        }
        for i in 0..self.obs.len() {
            if !due(i, &self.obs[i]) {
                continue;
            }
            let adapter = self.adapter(i, k, u, u_prev);
            let o = &self.obs[i];
            let dim = o.core.dims().0;
            let mut recorder = Recorder {
                inner: &self.model,
                slot: &mut self.slots[i],
            };
            let mut w = adapter.model(&mut recorder, &mut self.u_buf, &mut self.aug);
            // Computes nothing: the recorder returns `None` once it has noted the call.
            let _ = w.transition_jacobian(
                o.core.memory(),
                o.core.state(),
                u,
                &mut self.rec_x[..dim],
                &mut self.rec_dx,
                None,
            );
        }
        let memories = self.obs.iter().map(|o| o.core.memory());
        if !run_batch(&mut self.model, &mut self.slots, memories) {
            self.batching = false;
        }
    }

    /// Steps observer `i` at step `k` (which must be its next step).
    pub(in crate::bank) fn step_observer(
        &mut self,
        i: usize,
        k: usize,
        u: &[f64],
        z: &[f64],
        u_prev: &[f64],
    ) {
        let trace = self.cfg.raw.trace;
        debug_assert_eq!(self.obs[i].sq.len(), k);
        let result = if self.obs[i].diverged.is_some() {
            None
        } else {
            let adapter = self.adapter(i, k, u, u_prev);
            let o = &mut self.obs[i];
            let slot = &mut self.slots[i];
            let r = if slot.ready {
                let mut replay = Replay {
                    inner: &mut self.model,
                    slot,
                };
                let mut w = adapter.model(&mut replay, &mut self.u_buf, &mut self.aug);
                o.core.step(&mut w, u, z)
            } else {
                let mut w = adapter.model(&mut self.model, &mut self.u_buf, &mut self.aug);
                o.core.step(&mut w, u, z)
            };
            self.slots[i].clear();
            match r {
                Ok(s) => Some(s),
                Err(e) => {
                    o.diverged = Some(k);
                    o.failure = Some(e.to_string());
                    None
                }
            }
        };
        let o = &mut self.obs[i];
        match result {
            Some(s) => {
                o.sq.push(s.squared_norm);
                o.ll.push(s.log_likelihood);
                o.trace_s = s.trace_s;
            }
            None => {
                o.sq.push(f64::INFINITY);
                o.ll.push(f64::NEG_INFINITY);
                o.trace_s = f64::INFINITY;
            }
        }
        if trace {
            if result.is_some() {
                o.trace_z.extend_from_slice(o.core.predicted_measurement());
                o.trace_x.extend_from_slice(o.core.state());
            } else {
                let (dim, _, p) = o.core.dims();
                o.trace_z.extend(std::iter::repeat_n(f64::NAN, p));
                o.trace_x.extend(std::iter::repeat_n(f64::NAN, dim));
            }
        }
    }
}
