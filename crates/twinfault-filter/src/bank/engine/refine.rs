//! The maximum-likelihood refinement of the plain stuck observers' onsets
//! ([`OnsetProfile`]): every stuck observer runs once from each candidate onset around its
//! estimate, and each profile asked for then installs, per observer, the records of the
//! candidate its score ranks best among that profile's candidates.

use super::Engine;
use crate::bank::OnsetProfile;
use crate::bank::diagnosis::nan_as_inf;
use crate::error::FilterError;
use crate::model::DynamicsModel;
use crate::modes::Mode;

/// One plain stuck observer's records from one candidate onset.
#[derive(Debug, Clone)]
pub(crate) struct Candidate {
    offset: isize,
    score: f64,
    rmse: f64,
    window_means: Vec<f64>,
    onset: usize,
    hold: Option<f64>,
    sq: Vec<f64>,
    ll: Vec<f64>,
    trace_s: f64,
    diverged: Option<usize>,
    failure: Option<String>,
    trace_z: Vec<f64>,
    trace_x: Vec<f64>,
}

impl<M: DynamicsModel> Engine<M> {
    /// Runs every plain stuck observer `i` through the last of `steps` steps from
    /// `onsets[i] + δ` (clamped to the trajectory) for each `δ` of `offsets`, and returns per
    /// observer (indexed like the observers; empty for the others) its candidates in the order
    /// of `offsets`. Leaves the stuck observers restarted.
    ///
    /// A candidate that would start where an earlier one of the same observer started, holding
    /// the same value (onsets on one plateau of the held command), computes exactly what that
    /// one did ([`stuck_start`](Self::stuck_start)), so it takes its records instead of being
    /// run again.
    pub(crate) fn run_candidates<'a>(
        &mut self,
        onsets: &[usize],
        offsets: &[isize],
        steps: usize,
        sample: impl Fn(usize) -> (&'a [f64], &'a [f64]) + Copy,
    ) -> Result<Vec<Vec<Candidate>>, FilterError> {
        let mut out: Vec<Vec<Candidate>> = vec![Vec::new(); self.obs.len()];
        // Per observer, the start, held value and index of each candidate run so far.
        let mut runs: Vec<Vec<(usize, u64, usize)>> = vec![Vec::new(); self.obs.len()];
        let last = steps.saturating_sub(1);
        for &d in offsets {
            let onset = |i: usize| onsets[i].saturating_add_signed(d).min(last);
            let earlier_run: Vec<Option<usize>> = (0..self.obs.len())
                .map(|i| {
                    if !matches!(self.obs[i].mode, Mode::Stuck { .. }) {
                        return None;
                    }
                    let (from, hold) = self.stuck_start(i, onset(i), last, &sample);
                    let hold = hold?.to_bits();
                    let earlier = runs[i].iter().find(|r| (r.0, r.1) == (from, hold));
                    match earlier {
                        Some(&(_, _, j)) => Some(j),
                        None => {
                            runs[i].push((from, hold, out[i].len()));
                            None
                        }
                    }
                })
                .collect();
            self.run_stuck_where(onset, |i| earlier_run[i].is_none(), last, sample);
            let score = &self.cfg.raw.score;
            for (i, (o, cands)) in self.obs.iter_mut().zip(&mut out).enumerate() {
                if !matches!(o.mode, Mode::Stuck { .. }) {
                    continue;
                }
                if let Some(j) = earlier_run[i] {
                    let mut c = cands[j].clone();
                    c.offset = d;
                    c.onset = onset(i);
                    cands.push(c);
                    continue;
                }
                cands.push(Candidate {
                    offset: d,
                    score: score.score(&o.sq),
                    rmse: (o.sq.iter().sum::<f64>() / o.sq.len() as f64).sqrt(),
                    window_means: score.window_means(&o.sq),
                    onset: o.onset,
                    hold: o.hold,
                    sq: std::mem::take(&mut o.sq),
                    ll: std::mem::take(&mut o.ll),
                    trace_s: o.trace_s,
                    diverged: o.diverged,
                    failure: o.failure.take(),
                    trace_z: std::mem::take(&mut o.trace_z),
                    trace_x: std::mem::take(&mut o.trace_x),
                });
            }
            self.restart_stuck_observers()?;
        }
        Ok(out)
    }

    /// Gives every plain stuck observer the records of its best candidate among those whose
    /// offset `profile` allows (the lowest score; ties: the first in `profile`'s order), and the
    /// RMSEs and window means of all those candidates (none when `profile` is off: then the
    /// observer is exactly an unrefined one).
    pub(crate) fn install_best(&mut self, candidates: &[Vec<Candidate>], profile: OnsetProfile) {
        let allowed = profile.offsets();
        for (o, cands) in self.obs.iter_mut().zip(candidates) {
            let eligible: Vec<&Candidate> = allowed
                .iter()
                .filter_map(|d| cands.iter().find(|c| c.offset == *d))
                .collect();
            let Some(best) = eligible.iter().copied().reduce(|b, c| {
                if nan_as_inf(c.score) < nan_as_inf(b.score) {
                    c
                } else {
                    b
                }
            }) else {
                continue;
            };
            o.onset = best.onset;
            o.hold = best.hold;
            o.sq.clone_from(&best.sq);
            o.ll.clone_from(&best.ll);
            o.trace_s = best.trace_s;
            o.diverged = best.diverged;
            o.failure.clone_from(&best.failure);
            o.trace_z.clone_from(&best.trace_z);
            o.trace_x.clone_from(&best.trace_x);
            // Off: the estimate alone, as an unrefined run records it.
            o.profile = if profile.is_off() {
                Vec::new()
            } else {
                eligible
                    .iter()
                    .map(|c| (c.rmse, c.window_means.clone()))
                    .collect()
            };
        }
        self.refined = !profile.is_off();
    }
}
