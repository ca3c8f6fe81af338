//! The end of a trajectory: the end-of-trajectory detection criterion, the plain stuck
//! observers' onsets, the nominal observer's statistics, and the [`Diagnosis`] assembled from the
//! observers' records.

use super::Engine;
use crate::bank::diagnosis::{argmin_by, gate_scores, offset_evidence};
use crate::bank::{Diagnosis, NominalStatistics, OnsetSource, Trace};
use crate::detect::{Detection, DetectionStatistic};
use crate::mmae::ModeProbabilities;
use crate::model::DynamicsModel;
use crate::modes::Mode;

impl<M: DynamicsModel> Engine<M> {
    /// Applies the end-of-trajectory RMSE criterion (if configured and nothing fired yet).
    pub(crate) fn end_of_trajectory_detection(&mut self) -> Option<Detection> {
        if self.detector.detection().is_some() {
            return None;
        }
        let det = &self.cfg.raw.detection;
        if det.statistic == DetectionStatistic::TrajectoryRmse {
            let level = det.threshold?;
            let rmse = self.trajectory_rmse(self.cfg.nominal);
            if rmse <= level && !rmse.is_nan() {
                return None;
            }
            let onset = self.end_onset(None, self.cfg.raw.onset);
            return self.detector.declare_at_end(onset, rmse);
        }
        let level = self.cfg.raw.detection.trajectory_threshold?;
        let rmse = self.trajectory_rmse(self.cfg.nominal);
        if rmse <= level {
            return None;
        }
        self.detector.force_detection(rmse)
    }

    /// The onset of the plain stuck observers after the last step: `known` when given, else by
    /// `source` (for `detection`: the alarm's estimate, or 0).
    pub(crate) fn end_onset(&self, known: Option<usize>, source: OnsetSource) -> usize {
        if let Some(k) = known {
            return k;
        }
        let last = self.steps.saturating_sub(1);
        match source {
            OnsetSource::Detection => self.detector.detection().map_or(0, |d| d.onset_estimate),
            OnsetSource::EndOfRun => {
                let rmse = self.trajectory_rmse(self.cfg.nominal);
                self.detector.onset(last, rmse).map_or(0, |(o, _)| o)
            }
            OnsetSource::LikelihoodChangePoint
            | OnsetSource::PerObserverChangePoint
            | OnsetSource::StuckAngleMatch => self.detector.change_point().map_or(0, |(_, o, _)| o),
        }
    }

    /// The position in `from_start` of the observer that dates motor `input`'s plain stuck
    /// observer: the stuck-augmented observer of that motor, an onset observer or a reported one.
    fn onset_observer(&self, input: usize) -> Option<usize> {
        self.from_start
            .iter()
            .position(|&j| self.obs[j].mode == Mode::StuckAugmented { input })
    }

    /// The onset of plain stuck observer `i` after the last step under `source`: its own motor's
    /// onset observer's change point for [`OnsetSource::PerObserverChangePoint`], the step after
    /// the command that observer's stuck angle matches for [`OnsetSource::StuckAngleMatch`] (see
    /// [`matched_onset`]), else `common`. `command(k)` is the input of step `k`.
    pub(in crate::bank) fn observer_onset<'a>(
        &self,
        i: usize,
        common: usize,
        known: Option<usize>,
        source: OnsetSource,
        command: impl Fn(usize) -> &'a [f64],
    ) -> usize {
        let Mode::Stuck { input } = self.obs[i].mode else {
            return common;
        };
        let own = matches!(
            source,
            OnsetSource::PerObserverChangePoint | OnsetSource::StuckAngleMatch
        );
        if known.is_some() || !own {
            return common;
        }
        let Some(c) = self.onset_observer(input) else {
            return common;
        };
        let Some((change, _)) = self.detector.change_point_of(c) else {
            return common;
        };
        let onset_observer = &self.obs[self.from_start[c]];
        if source == OnsetSource::PerObserverChangePoint || onset_observer.diverged.is_some() {
            return change;
        }
        let theta = onset_observer.core.state()[self.x0.len()];
        matched_onset(
            &self.movement_starts,
            self.steps,
            change,
            input,
            theta,
            command,
        )
    }

    fn trajectory_rmse(&self, i: usize) -> f64 {
        let sq = &self.obs[i].sq;
        (sq.iter().sum::<f64>() / sq.len() as f64).sqrt()
    }

    pub(crate) fn nominal_statistics(&self) -> NominalStatistics {
        let sq = &self.obs[self.cfg.nominal].sq;
        let warm = self
            .cfg
            .raw
            .detection
            .warmup
            .min(sq.len().saturating_sub(1));
        let tail = &sq[warm..];
        NominalStatistics {
            max_window_rmse: self.detector.max_window_rmse(),
            max_likelihood_cusum: self.detector.max_likelihood_cusum(),
            trajectory_rmse: self.trajectory_rmse(self.cfg.nominal),
            mean_squared_innovation: tail.iter().sum::<f64>() / tail.len() as f64,
        }
    }

    /// Index of the lowest-RMSE fault observer.
    fn best_fault(&self, rmse: &[f64]) -> Option<usize> {
        argmin_by(rmse, |i| self.obs[i].mode.is_fault())
    }

    /// The verdict from the observers' records (every observer must have run all steps), the
    /// plain stuck observers' onsets having come from `source`.
    pub(crate) fn assemble(&self, source: OnsetSource) -> Diagnosis {
        let steps = self.steps;
        let modes = self.cfg.modes.clone();
        let visible = &self.obs[..self.visible];
        let rmse: Vec<f64> = (0..self.visible).map(|i| self.trajectory_rmse(i)).collect();
        let augmented = &self.cfg.raw.augmented;
        let (offset_movements, offset_evidence) = match &augmented.offset_gate {
            Some(gate) => {
                let movements: Vec<Vec<crate::MovementData>> = visible
                    .iter()
                    .map(|o| match o.mode.offset_input() {
                        Some(_) => o.movements_until(augmented, self.x0.len(), steps),
                        None => Vec::new(),
                    })
                    .collect();
                let evidence = offset_evidence(gate, &modes, &movements);
                (movements, evidence)
            }
            None => (Vec::new(), Vec::new()),
        };
        let mut score: Vec<f64> = visible
            .iter()
            .map(|o| self.cfg.raw.score.score(&o.sq))
            .collect();
        gate_scores(&mut score, &offset_evidence);
        let mut probs = ModeProbabilities::new(modes.len(), self.cfg.raw.mmae.floor);
        let mut history = self
            .cfg
            .raw
            .mmae
            .record_history
            .then(|| Vec::with_capacity(steps));
        let mut row = self.ll_row.clone();
        for k in 0..steps {
            for (r, o) in row.iter_mut().zip(visible) {
                *r = o.ll[k];
            }
            probs.step(&row);
            if let Some(h) = history.as_mut() {
                h.push(probs.probabilities().to_vec());
            }
        }
        let probabilities = probs.probabilities().to_vec();
        let argmin = argmin_by(&score, |_| true).unwrap_or(self.cfg.nominal);
        let best_stuck = argmin_by(&score, |i| matches!(modes[i], Mode::Stuck { .. }));
        let best_augmented = argmin_by(&score, |i| matches!(modes[i], Mode::StuckAugmented { .. }));
        let best_fault = self.best_fault(&score);
        let detection = self.detector.detection();
        let detected = detection.is_some();
        let onset_estimate = match (source, self.stuck_onset) {
            (OnsetSource::Detection, None) => detection.map(|d| d.onset_estimate),
            (OnsetSource::PerObserverChangePoint | OnsetSource::StuckAngleMatch, Some(common)) => {
                // Each stuck observer has its own; the diagnosis is dated by the best one's.
                Some(best_stuck.map_or(common, |i| visible[i].onset))
            }
            (_, Some(common)) if self.refined => {
                Some(best_stuck.map_or(common, |i| visible[i].onset))
            }
            (_, onset) => onset.or(detection.map(|d| d.onset_estimate)),
        };
        let (isolation_step, isolated_mode) = match (detected, self.tracker.result) {
            (false, _) => (None, None),
            (true, Some((s, m))) => (Some(s), Some(m)),
            (true, None) => (Some(steps - 1), best_fault),
        };
        let trace = self.cfg.raw.trace.then(|| Trace {
            measurement_dim: self.cfg.dims.measurement,
            state_dims: visible.iter().map(|o| o.core.dims().0).collect(),
            predicted_measurements: visible.iter().map(|o| o.trace_z.clone()).collect(),
            states: visible.iter().map(|o| o.trace_x.clone()).collect(),
            squared_norms: visible.iter().map(|o| o.sq.clone()).collect(),
            log_likelihoods: visible.iter().map(|o| o.ll.clone()).collect(),
            nominal_window_rmse: self.window_trace.clone(),
            // A plain stuck observer shows its motor's onset observer's.
            likelihood_cusums: (0..self.visible)
                .map(|i| {
                    let c = match self.obs[i].mode {
                        Mode::Stuck { input } => self.onset_observer(input),
                        _ => self.from_start.iter().position(|&j| j == i),
                    };
                    c.map_or_else(Vec::new, |c| self.cusum_trace[c].clone())
                })
                .collect(),
        });
        let mut diagnosis = Diagnosis {
            rmse,
            score,
            predicted: self.cfg.nominal,
            argmin,
            best_stuck,
            best_augmented,
            detected,
            detection_step: detection.map(|d| d.step),
            onset_estimate,
            isolation_step,
            isolated_mode,
            probabilities,
            probability_history: history,
            hold_values: visible.iter().map(|o| o.hold).collect(),
            diverged: visible.iter().map(|o| o.diverged).collect(),
            failures: visible.iter().map(|o| o.failure.clone()).collect(),
            nominal: self.nominal_statistics(),
            steps,
            trace,
            window_means: visible
                .iter()
                .map(|o| self.cfg.raw.score.window_means(&o.sq))
                .collect(),
            score_window: self.cfg.raw.score.window,
            prices: self.cfg.raw.prices.clone(),
            offset_evidence,
            offset_movements,
            profile_rmse: if self.refined {
                visible
                    .iter()
                    .map(|o| o.profile.iter().map(|c| c.0).collect())
                    .collect()
            } else {
                Vec::new()
            },
            profile_window_means: if self.refined {
                visible
                    .iter()
                    .map(|o| o.profile.iter().map(|c| c.1.clone()).collect())
                    .collect()
            } else {
                Vec::new()
            },
            modes,
        };
        diagnosis.predicted = diagnosis.decide(self.cfg.raw.decision);
        diagnosis
    }
}

/// The onset of a stuck observer of `input` under [`OnsetSource::StuckAngleMatch`]: the step
/// after the step `s` whose command of `input` is closest to the stuck angle `theta` (the
/// earliest on ties), `s` ranging over the movement in which `change` falls — from the last step
/// before it began (the previous target) to the step before the next one begins. `starts` are
/// the steps where movements begin, in order (the engine's
/// [`OffsetRestart::Movement`](crate::OffsetRestart::Movement) rule: the commands change after
/// a step at rest); `steps` ≥ 1 is the trajectory's length, `command(k)` the input of step `k`.
pub(crate) fn matched_onset<'a>(
    starts: &[usize],
    steps: usize,
    change: usize,
    input: usize,
    theta: f64,
    command: impl Fn(usize) -> &'a [f64],
) -> usize {
    let change = change.min(steps - 1);
    let next = starts.partition_point(|&s| s <= change);
    let first = next.checked_sub(1).map_or(0, |i| starts[i]);
    let end = starts.get(next).copied().unwrap_or(steps);
    let gap = |s: usize| (command(s)[input] - theta).abs();
    let held = (first.saturating_sub(1)..end)
        .min_by(|&a, &b| gap(a).total_cmp(&gap(b)))
        .unwrap_or(change);
    held + 1
}

#[cfg(test)]
mod tests {
    use super::matched_onset;

    /// One input: at rest at 0 for 10 steps, a ramp to 1 over 10 steps, at rest, a ramp back
    /// down from step 40 (the movements begin at steps 10 and 40).
    fn commands() -> Vec<[f64; 1]> {
        (0..60)
            .map(|k| {
                let up = ((k as f64 - 9.0) / 10.0).clamp(0.0, 1.0);
                let down = ((k as f64 - 39.0) / 10.0).clamp(0.0, 1.0);
                [up - down]
            })
            .collect()
    }

    #[test]
    fn the_onset_follows_the_command_the_stuck_angle_matches() {
        let u = commands();
        let at = |k: usize| &u[k][..];
        let starts = [10, 40];
        // Stuck at 0.42 during the first ramp (command 0.4 at step 13, 0.5 at step 14): held
        // from step 14, whether the change point came early or late within the movement.
        for change in [10, 12, 20, 39] {
            assert_eq!(
                matched_onset(&starts, 60, change, 0, 0.42, at),
                14,
                "change {change}"
            );
        }
        // Stuck before the ramp: the previous target, from the ramp's first step.
        assert_eq!(matched_onset(&starts, 60, 15, 0, -0.05, at), 10);
        // A change point before the ramp began searches the rest before it.
        assert_eq!(matched_onset(&starts, 60, 2, 0, 0.42, at), 1);
        // A change point in the second movement searches that one only: 0.42 on the way down
        // is the command of step 45 (0.4); the first ramp's match is not reachable from there.
        assert_eq!(matched_onset(&starts, 60, 50, 0, 0.42, at), 46);
        // Beyond the trajectory's end the change point is clamped to its last step.
        assert_eq!(matched_onset(&starts, 60, 500, 0, 0.0, at), 49 + 1);
    }
}
