//! The detector run again on the records of phase 1 with another configuration: the nominal
//! observer and the observers from the first step never read the detector, so their records
//! serve every detector, and a selection over detector settings runs them once.

use super::{Engine, Phase1};
use crate::detect::{DetectionConfig, ResidualDetector};
use crate::error::FilterError;
use crate::model::DynamicsModel;

impl<M: DynamicsModel> Engine<M> {
    /// Configures the detector as `detection` and feeds it the records of the steps run since
    /// the last reset (which must have run as `expected`, over `steps` steps when given), as if
    /// it had been so configured from the start; the plain stuck observers go back to the
    /// start, so that phase 2 can run again. The statistic must stay the same: it decides which
    /// observers phase 1 runs. The next reset gives the bank its own detector back.
    pub(crate) fn replay_detector(
        &mut self,
        detection: &DetectionConfig,
        expected: Phase1,
        steps: Option<usize>,
    ) -> Result<(), FilterError> {
        if self.phase1 != expected {
            return Err(FilterError::config(
                "detection",
                format!(
                    "a replay of the detector needs the records of a {expected:?} run of the \
                     trajectory, the bank holds {:?}",
                    self.phase1
                ),
            ));
        }
        if let Some(n) = steps.filter(|&n| n != self.steps) {
            return Err(FilterError::config(
                "detection",
                format!(
                    "a replay of the detector runs on the trajectory of the records ({} steps), \
                     got one of {n}",
                    self.steps
                ),
            ));
        }
        let configured = self.cfg.raw.detection.statistic;
        if detection.statistic != configured {
            return Err(FilterError::config(
                "detection.statistic",
                format!(
                    "a replay keeps the statistic ({configured:?}), got {:?}",
                    detection.statistic
                ),
            ));
        }
        let mut raw = self.cfg.raw.clone();
        raw.detection = detection.clone();
        let cfg = raw.check(self.cfg.dims)?;
        self.detector = ResidualDetector::new(detection)?;
        let own = std::mem::replace(&mut self.cfg, cfg);
        self.own.get_or_insert(own);
        self.restart_stuck()?;
        self.window_trace.clear();
        self.cusum_trace.iter_mut().for_each(Vec::clear);
        for k in 0..self.steps {
            self.detect_step(k);
            self.push_traces();
        }
        Ok(())
    }
}
