//! The end of a trajectory: the end-of-trajectory detection criterion, the plain stuck
//! observers' onsets, the nominal observer's statistics, and the [`Diagnosis`] assembled from the
//! observers' records.

use super::Engine;
use crate::bank::diagnosis::argmin_by;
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
            let onset = self.end_onset(None);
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
    /// the configured [`OnsetSource`] (for `detection`: the alarm's estimate, or 0).
    pub(crate) fn end_onset(&self, known: Option<usize>) -> usize {
        if let Some(k) = known {
            return k;
        }
        let last = self.steps.saturating_sub(1);
        match self.cfg.raw.onset {
            OnsetSource::Detection => self.detector.detection().map_or(0, |d| d.onset_estimate),
            OnsetSource::EndOfRun => {
                let rmse = self.trajectory_rmse(self.cfg.nominal);
                self.detector.onset(last, rmse).map_or(0, |(o, _)| o)
            }
            OnsetSource::LikelihoodChangePoint | OnsetSource::PerObserverChangePoint => {
                self.detector.change_point().map_or(0, |(_, o, _)| o)
            }
        }
    }

    /// The onset of plain stuck observer `i` after the last step: its own onset observer's
    /// change point for [`OnsetSource::PerObserverChangePoint`], else `common`.
    pub(in crate::bank) fn observer_onset(
        &self,
        i: usize,
        common: usize,
        known: Option<usize>,
    ) -> usize {
        let Mode::Stuck { input } = self.obs[i].mode else {
            return common;
        };
        if known.is_some() || self.cfg.raw.onset != OnsetSource::PerObserverChangePoint {
            return common;
        }
        self.from_start
            .iter()
            .position(|&j| self.obs[j].mode == Mode::StuckAugmented { input })
            .and_then(|c| self.detector.change_point_of(c))
            .map_or(common, |(o, _)| o)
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

    /// The verdict from the observers' records (every observer must have run all steps).
    pub(crate) fn assemble(&self) -> Diagnosis {
        let steps = self.steps;
        let modes = self.cfg.modes.clone();
        let visible = &self.obs[..self.visible];
        let rmse: Vec<f64> = (0..self.visible).map(|i| self.trajectory_rmse(i)).collect();
        let score: Vec<f64> = visible
            .iter()
            .map(|o| self.cfg.raw.score.score(&o.sq))
            .collect();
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
        let onset_estimate = match (self.cfg.raw.onset, self.stuck_onset) {
            (OnsetSource::Detection, None) => detection.map(|d| d.onset_estimate),
            (OnsetSource::PerObserverChangePoint, Some(common)) => {
                // Each stuck observer has its own; the diagnosis is dated by the best one's.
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
            likelihood_cusums: (0..self.visible)
                .map(|i| match self.from_start.iter().position(|&j| j == i) {
                    Some(c) => self.cusum_trace[c].clone(),
                    None => Vec::new(),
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
            modes,
        };
        diagnosis.predicted = diagnosis.decide(self.cfg.raw.decision);
        diagnosis
    }
}
