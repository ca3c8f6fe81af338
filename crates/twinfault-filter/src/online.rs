//! The bank consuming samples one at a time.
//!
//! Before a detection only the nominal and the augmented observers run. At the detection step
//! `d` the plain stuck observers are started by replaying the buffered samples from step 0 with
//! their input held from the onset estimate `τ` on (before `τ` they equal the nominal observer,
//! so replaying from 0 or from `τ` gives the same numbers; from 0 needs no snapshots of the
//! nominal observer's state and memory). From then on every observer runs on every new sample,
//! and the isolation rule watches the fault observers' RMSE since `τ`: the mode whose RMSE is the
//! lowest, by the configured relative margin over the second, for the configured number of
//! consecutive steps after `d`, is isolated. [`OnlineBank::finish`] returns the same
//! [`Diagnosis`] as [`ObserverBank::diagnose`](crate::ObserverBank::diagnose) on the same data;
//! when the rule never fired, isolation happens there, at the last step.

use serde::{Deserialize, Serialize};

use crate::bank::{BankConfig, Diagnosis, Engine, OnsetSource, ValidatedBankConfig, check_sample};
use crate::detect::Detection;
use crate::error::FilterError;
use crate::mmae::ModeProbabilities;
use crate::model::{DynamicsModel, ModelDims};
use crate::modes::Mode;

/// A decision of the online bank, with its time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Event {
    /// The nominal observer's windowed residual crossed the threshold at `step`.
    Detected {
        /// Step of the alarm.
        step: usize,
        /// Estimated first faulty step.
        onset_estimate: usize,
    },
    /// The failing mode is named.
    Isolated {
        /// Step of the decision.
        step: usize,
        /// Index into the bank's modes.
        mode: usize,
    },
}

/// The online bank: [`start`](Self::start), [`push`](Self::push) every sample,
/// [`finish`](Self::finish).
pub struct OnlineBank<M: DynamicsModel> {
    engine: Engine<M>,
    inputs: Vec<f64>,
    measurements: Vec<f64>,
    started: bool,
    events: Vec<Event>,
    probs: ModeProbabilities,
}

impl<M: DynamicsModel> OnlineBank<M> {
    /// An online bank for `model`; the configuration is checked against the model's dimensions.
    pub fn new(model: M, config: &BankConfig) -> Result<Self, FilterError> {
        let cfg = config.check(ModelDims::of(&model))?;
        Self::from_validated(model, cfg)
    }

    /// An online bank from an already validated configuration. Its stuck observers start at the
    /// alarm, so the onset must come from the detection.
    pub(crate) fn from_validated(model: M, cfg: ValidatedBankConfig) -> Result<Self, FilterError> {
        if cfg.config().onset != OnsetSource::Detection {
            return Err(FilterError::config(
                "onset",
                "the online bank dates a fault at its alarm: it needs onset = \"detection\"",
            ));
        }
        if !cfg.config().onset_profile.is_off() {
            return Err(FilterError::config(
                "onset_profile",
                "the online bank holds its stuck observers from the alarm on; it cannot rerun \
                 them from other onsets",
            ));
        }
        Ok(Self::from_engine(Engine::new(model, cfg)?))
    }

    fn from_engine(engine: Engine<M>) -> Self {
        let probs = ModeProbabilities::new(engine.visible, engine.cfg.config().mmae.floor);
        OnlineBank {
            engine,
            inputs: Vec::new(),
            measurements: Vec::new(),
            started: false,
            events: Vec::new(),
            probs,
        }
    }

    /// Starts a trajectory at `x0`, forgetting the previous one (buffers keep their capacity).
    pub fn start(&mut self, x0: &[f64]) -> Result<(), FilterError> {
        self.engine.reset(x0)?;
        self.inputs.clear();
        self.measurements.clear();
        self.events.clear();
        self.probs.reset();
        self.started = true;
        Ok(())
    }

    /// Consumes `u_k` and `z_k`; returns the event this step produced, if any.
    pub fn push(&mut self, u: &[f64], z: &[f64]) -> Result<Option<Event>, FilterError> {
        if !self.started {
            return Err(FilterError::NotStarted);
        }
        let d = self.engine.dims();
        check_sample("input u_k", u, d.input)?;
        check_sample("measurement z_k", z, d.measurement)?;
        let k = self.engine.steps;
        let m = d.input;
        self.inputs.extend_from_slice(u);
        self.measurements.extend_from_slice(z);
        let detected_before = self.engine.detector.detection().is_some();
        let u_prev = &self.inputs[k.saturating_sub(1) * m..(k.saturating_sub(1) + 1) * m];
        let new_detection = self.engine.step_main(u, z, u_prev, detected_before);
        let mut event = None;
        if let Some(det) = new_detection {
            self.start_stuck(det, k);
            event = Some(Event::Detected {
                step: det.step,
                onset_estimate: det.onset_estimate,
            });
            // The replay changed the stuck observers' likelihoods since τ: recompute.
            self.probs.reset();
            for j in 0..=k {
                self.probs.step(self.engine.ll_row(j));
            }
        } else {
            if detected_before && self.engine.tracker.result.is_none() {
                let iso = self.engine.cfg.config().isolation.clone();
                if let Some((step, mode)) =
                    self.engine
                        .tracker
                        .update(&self.engine.obs[..self.engine.visible], k, &iso)
                {
                    event = Some(Event::Isolated { step, mode });
                }
            }
            self.probs.step(self.engine.ll_row(k));
        }
        if let Some(e) = event {
            self.events.push(e);
        }
        Ok(event)
    }

    fn start_stuck(&mut self, det: Detection, upto: usize) {
        let d = self.engine.dims();
        let (m, p) = (d.input, d.measurement);
        let (inputs, measurements) = (&self.inputs, &self.measurements);
        self.engine.run_stuck(
            |_| det.onset_estimate,
            upto,
            |k| {
                (
                    &inputs[k * m..(k + 1) * m],
                    &measurements[k * p..(k + 1) * p],
                )
            },
        );
        self.engine.tracker.init(
            &self.engine.obs[..self.engine.visible],
            det.onset_estimate,
            det.step,
        );
    }

    /// Ends the trajectory: applies the end-of-trajectory criterion, runs the stuck observers
    /// that have not run yet (from step 0 when nothing was detected), isolates at the last step
    /// if the rule never fired, and returns the diagnosis. [`start`](Self::start) begins the
    /// next trajectory.
    pub fn finish(&mut self) -> Result<Diagnosis, FilterError> {
        if !self.started {
            return Err(FilterError::NotStarted);
        }
        let steps = self.engine.steps;
        if steps == 0 {
            return Err(FilterError::Empty { what: "trajectory" });
        }
        self.started = false;
        if let Some(det) = self.engine.end_of_trajectory_detection() {
            self.start_stuck(det, steps - 1);
            self.events.push(Event::Detected {
                step: det.step,
                onset_estimate: det.onset_estimate,
            });
        }
        if !self.engine.stuck_started() {
            let d = self.engine.dims();
            let (m, p) = (d.input, d.measurement);
            let (inputs, measurements) = (&self.inputs, &self.measurements);
            self.engine.run_stuck(
                |_| 0,
                steps - 1,
                |k| {
                    (
                        &inputs[k * m..(k + 1) * m],
                        &measurements[k * p..(k + 1) * p],
                    )
                },
            );
        }
        let diagnosis = self.engine.assemble(self.engine.cfg.config().onset);
        if self.engine.tracker.result.is_none()
            && let (Some(step), Some(mode)) = (diagnosis.isolation_step, diagnosis.isolated_mode)
        {
            self.events.push(Event::Isolated { step, mode });
        }
        Ok(diagnosis)
    }

    /// The events of the current (or just finished) trajectory, in order.
    pub fn events(&self) -> &[Event] {
        &self.events
    }
    /// The current mode probabilities (stuck observers not yet started count as nominal).
    pub fn probabilities(&self) -> &[f64] {
        self.probs.probabilities()
    }
    /// Number of samples consumed in the current trajectory.
    pub fn steps(&self) -> usize {
        self.engine.steps
    }
    /// The detection, once it happened.
    pub fn detection(&self) -> Option<Detection> {
        self.engine.detector.detection()
    }
    /// The observers' modes, in report order.
    pub fn modes(&self) -> &[Mode] {
        self.engine.cfg.modes()
    }
    /// The model.
    pub fn model(&self) -> &M {
        &self.engine.model
    }
}
