//! The online isolation rule's state: the fault observers' residual sums since the onset estimate
//! and the run of consecutive steps with the same clear best mode (see [`IsolationConfig`]).

use super::config::IsolationConfig;
use super::diagnosis::nan_as_inf;
use super::engine::Observer;

/// Running since-onset residual sums of the fault observers and the consecutive-steps rule.
#[derive(Debug, Clone, Default)]
pub(crate) struct IsolationTracker {
    sums: Vec<f64>,
    best: Option<usize>,
    count: usize,
    pub(crate) result: Option<(usize, usize)>,
}

impl IsolationTracker {
    pub(super) fn reset(&mut self) {
        self.sums.clear();
        self.best = None;
        self.count = 0;
        self.result = None;
    }

    /// Sums of `‖y‖²` over `onset..=upto` for every fault observer (NaN for the nominal one);
    /// zero when the onset comes after `upto` (an onset dated after an early alarm).
    pub(crate) fn init<Mem>(&mut self, obs: &[Observer<Mem>], onset: usize, upto: usize) {
        self.reset();
        for o in obs {
            self.sums.push(if o.mode.is_fault() {
                o.sq.get(onset..=upto).map_or(0.0, |sq| sq.iter().sum())
            } else {
                f64::NAN
            });
        }
    }

    /// Adds step `k` and applies the rule; returns `(step, mode)` when it isolates.
    pub(crate) fn update<Mem>(
        &mut self,
        obs: &[Observer<Mem>],
        k: usize,
        cfg: &IsolationConfig,
    ) -> Option<(usize, usize)> {
        if self.result.is_some() {
            return self.result;
        }
        let mut best: Option<usize> = None;
        let mut second = f64::INFINITY;
        for (i, o) in obs.iter().enumerate() {
            if !o.mode.is_fault() {
                continue;
            }
            self.sums[i] += o.sq[k];
            let s = nan_as_inf(self.sums[i]);
            match best {
                Some(b) if s >= nan_as_inf(self.sums[b]) => second = second.min(s),
                Some(b) => {
                    second = nan_as_inf(self.sums[b]);
                    best = Some(i);
                }
                None => best = Some(i),
            }
        }
        let factor = (1.0 - cfg.margin) * (1.0 - cfg.margin);
        let clear = best.filter(|&b| {
            let s = self.sums[b];
            s.is_finite() && s <= factor * second
        });
        match clear {
            Some(b) if self.best == Some(b) => self.count += 1,
            Some(b) => {
                self.best = Some(b);
                self.count = 1;
            }
            None => {
                self.best = None;
                self.count = 0;
            }
        }
        if self.count >= cfg.consecutive {
            self.result = self.best.map(|b| (k, b));
        }
        self.result
    }
}
