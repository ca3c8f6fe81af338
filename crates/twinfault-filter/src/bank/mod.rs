//! The multi-observer diagnosis bank of the paper's Sect. 3.1, run on a whole trajectory.
//!
//! One EKF per [`Mode`], all sharing one [`DynamicsModel`]. The nominal observer runs first and
//! feeds the [`ResidualDetector`](crate::ResidualDetector): a detection gives the onset estimate
//! `τ`, and every [`Mode::Stuck`] observer runs the trajectory with its input held from `τ` on
//! (before `τ` it is bit-for-bit the nominal observer, and so after `τ` while the command equals
//! the held value, so it starts from the nominal observer's kept estimate where the command first
//! differs instead of recomputing those steps; with [`AugmentedConfig::estimate_held_value`] it
//! starts at `τ` and also estimates the held value from `τ` on).
//! [`Mode::StuckAugmented`] observers estimate the stuck value as an extra state from the first
//! step and need no onset. Each observer's residual RMSE is `sqrt(mean_k ‖z_k − h(x̂_{k|k-1})‖²)`
//! over the whole trajectory (innovations, so that a wrong mode cannot hide behind the
//! correction step); the [`DecisionRule`] turns them into a decision.
//! The online variant is [`OnlineBank`](crate::OnlineBank); both share the engine (`engine/`)
//! and reach the same decision on the same data.
//!
//! Observers due at the same step (the stuck ones after `τ`, the nominal and augmented ones) have
//! their model transitions computed in one [`DynamicsModel::transition_jacobian_batch`] call when
//! the model offers one; the results are bit-for-bit those of stepping them one at a time.
//!
//! Where the parts live:
//! - `config.rs`: [`BankConfig`] and its sections, checked into a [`ValidatedBankConfig`];
//! - `score.rs`: [`ScoreConfig`], the statistic the observers are compared by;
//! - `diagnosis.rs`: what a run returns ([`Diagnosis`], [`NominalStatistics`], [`Trace`]) and
//!   the decision rules, which can be re-applied to a diagnosis;
//! - `isolation.rs`: the online isolation rule's running sums;
//! - `engine/`: the observers, the detector and their buffers, shared by the batch and the
//!   online bank (building and stepping them, the nominal history, the verdict);
//! - this file: [`ObserverBank`], the batch bank over whole trajectories.

mod config;
mod diagnosis;
mod engine;
mod isolation;
mod score;

pub use config::{
    AugmentedConfig, BankConfig, DecisionRule, IsolationConfig, OffsetRestart, OnsetChoice,
    OnsetProfile, OnsetSource, ValidatedBankConfig,
};
pub use diagnosis::{Diagnosis, NominalStatistics, Trace, priced_argmin};
pub(crate) use engine::{Engine, check_sample};
pub use score::ScoreConfig;

use crate::error::FilterError;
use crate::model::{DynamicsModel, ModelDims};
use crate::modes::Mode;

/// The batch bank: one [`Diagnosis`] per trajectory.
///
/// The bank keeps its buffers between trajectories; one bank per thread (the model is owned, or
/// borrowed as `&mut M`).
pub struct ObserverBank<M: DynamicsModel> {
    engine: Engine<M>,
}

impl<M: DynamicsModel> ObserverBank<M> {
    /// A bank for `model`; the configuration is checked against the model's dimensions.
    pub fn new(model: M, config: &BankConfig) -> Result<Self, FilterError> {
        let cfg = config.check(ModelDims::of(&model))?;
        Self::from_validated(model, cfg)
    }

    /// A bank from an already validated configuration.
    pub fn from_validated(model: M, config: ValidatedBankConfig) -> Result<Self, FilterError> {
        Ok(ObserverBank {
            engine: Engine::new(model, config)?,
        })
    }

    /// Diagnoses one trajectory: initial state `x0`, inputs `u_k` and measurements `z_k`
    /// (`k = 0..N`, `z_k` taken after applying `u_k`).
    pub fn diagnose<U: AsRef<[f64]>, Z: AsRef<[f64]>>(
        &mut self,
        x0: &[f64],
        inputs: &[U],
        measurements: &[Z],
    ) -> Result<Diagnosis, FilterError> {
        self.diagnose_samples(x0, inputs, measurements, None)
    }

    /// [`diagnose`](Self::diagnose) with the plain stuck observers held from step `onset` (a
    /// known fault onset) instead of the configured [`OnsetSource`]; detection and decision as
    /// configured. An onset past the last step holds nothing.
    pub fn diagnose_with_onset<U: AsRef<[f64]>, Z: AsRef<[f64]>>(
        &mut self,
        x0: &[f64],
        inputs: &[U],
        measurements: &[Z],
        onset: usize,
    ) -> Result<Diagnosis, FilterError> {
        self.diagnose_samples(x0, inputs, measurements, Some(onset))
    }

    /// [`diagnose`](Self::diagnose), with the plain stuck observers held from `known_onset` when
    /// given.
    fn diagnose_samples<U: AsRef<[f64]>, Z: AsRef<[f64]>>(
        &mut self,
        x0: &[f64],
        inputs: &[U],
        measurements: &[Z],
        known_onset: Option<usize>,
    ) -> Result<Diagnosis, FilterError> {
        let sample = |k: usize| (inputs[k].as_ref(), measurements[k].as_ref());
        self.check_trajectory(inputs.len(), measurements.len(), sample)?;
        self.run(x0, inputs.len(), sample, known_onset)
    }

    /// [`diagnose`](Self::diagnose) on flat row-major arrays (`N·m` inputs, `N·p` measurements).
    pub fn diagnose_flat(
        &mut self,
        x0: &[f64],
        inputs: &[f64],
        measurements: &[f64],
    ) -> Result<Diagnosis, FilterError> {
        let (steps, m, p) = self.flat_steps(inputs, measurements)?;
        let sample = |k: usize| {
            (
                &inputs[k * m..(k + 1) * m],
                &measurements[k * p..(k + 1) * p],
            )
        };
        self.check_trajectory(steps, steps, sample)?;
        self.run(x0, steps, sample, None)
    }

    /// Runs the nominal observer, and the fault observers that run from the first step (the
    /// augmented ones, for the likelihood ratio), and returns the detector's statistics (for
    /// [`calibrate`]); the plain stuck observers are not run.
    ///
    /// [`calibrate`]: crate::calibrate()
    pub fn nominal_statistics<U: AsRef<[f64]>, Z: AsRef<[f64]>>(
        &mut self,
        x0: &[f64],
        inputs: &[U],
        measurements: &[Z],
    ) -> Result<NominalStatistics, FilterError> {
        let sample = |k: usize| (inputs[k].as_ref(), measurements[k].as_ref());
        self.check_trajectory(inputs.len(), measurements.len(), sample)?;
        let e = &mut self.engine;
        e.reset(x0)?;
        let nominal = e.cfg.nominal;
        for k in 0..inputs.len() {
            let (u, z) = sample(k);
            let (u_prev, _) = sample(k.saturating_sub(1));
            e.step_observer(nominal, k, u, z, u_prev);
            for j in 0..e.from_start.len() {
                e.step_observer(e.from_start[j], k, u, z, u_prev);
            }
            e.feed_detector(k);
            e.steps += 1;
        }
        e.phase1 = engine::Phase1::Statistics;
        Ok(e.nominal_statistics())
    }

    fn flat_steps(
        &self,
        inputs: &[f64],
        measurements: &[f64],
    ) -> Result<(usize, usize, usize), FilterError> {
        let d = self.engine.dims();
        let (m, p) = (d.input, d.measurement);
        if m == 0
            || p == 0
            || !inputs.len().is_multiple_of(m)
            || !measurements.len().is_multiple_of(p)
        {
            return Err(FilterError::DimensionMismatch {
                what: "flat inputs or measurements (not a multiple of the dimension)",
                expected: m.max(p),
                found: if m > 0 && !inputs.len().is_multiple_of(m) {
                    inputs.len()
                } else {
                    measurements.len()
                },
            });
        }
        let steps = inputs.len() / m;
        if measurements.len() / p != steps {
            return Err(FilterError::LengthMismatch {
                inputs: steps,
                measurements: measurements.len() / p,
            });
        }
        Ok((steps, m, p))
    }

    fn check_trajectory<'a>(
        &self,
        n_inputs: usize,
        n_measurements: usize,
        sample: impl Fn(usize) -> (&'a [f64], &'a [f64]),
    ) -> Result<(), FilterError> {
        if n_inputs != n_measurements {
            return Err(FilterError::LengthMismatch {
                inputs: n_inputs,
                measurements: n_measurements,
            });
        }
        if n_inputs == 0 {
            return Err(FilterError::Empty { what: "trajectory" });
        }
        let d = self.engine.dims();
        for k in 0..n_inputs {
            let (u, z) = sample(k);
            check_sample("input u_k", u, d.input)?;
            check_sample("measurement z_k", z, d.measurement)?;
        }
        Ok(())
    }

    fn run<'a>(
        &mut self,
        x0: &[f64],
        steps: usize,
        sample: impl Fn(usize) -> (&'a [f64], &'a [f64]) + Copy,
        known_onset: Option<usize>,
    ) -> Result<Diagnosis, FilterError> {
        self.run_main(x0, steps, sample)?;
        self.finish(steps, sample, known_onset)
    }

    /// [`diagnose`](Self::diagnose) of the trajectory the last `diagnose` diagnosed, by this
    /// bank with its detector configured as `detection` (the statistic unchanged): bit for bit
    /// what a bank so configured gives, but the observers the detector does not steer (the
    /// nominal one and those from the first step) are not run again, only the detector on their
    /// records and the plain stuck observers. `inputs` and `measurements` must be that
    /// trajectory's. The bank's own configuration comes back with the next trajectory.
    pub fn rediagnose_with_detection<U: AsRef<[f64]>, Z: AsRef<[f64]>>(
        &mut self,
        detection: &crate::DetectionConfig,
        inputs: &[U],
        measurements: &[Z],
    ) -> Result<Diagnosis, FilterError> {
        let sample = |k: usize| (inputs[k].as_ref(), measurements[k].as_ref());
        self.check_trajectory(inputs.len(), measurements.len(), sample)?;
        self.engine
            .replay_detector(detection, engine::Phase1::Diagnosis, Some(inputs.len()))?;
        self.engine.end_of_trajectory_detection();
        self.finish(inputs.len(), sample, None)
    }

    /// [`nominal_statistics`](Self::nominal_statistics) of the trajectory the last
    /// `nominal_statistics` ran, with the detector configured as `detection` (the statistic
    /// unchanged), from the records of that run. The bank's own configuration comes back with
    /// the next trajectory.
    pub fn renominal_statistics(
        &mut self,
        detection: &crate::DetectionConfig,
    ) -> Result<NominalStatistics, FilterError> {
        self.engine
            .replay_detector(detection, engine::Phase1::Statistics, None)?;
        Ok(self.engine.nominal_statistics())
    }

    /// Phase 2 and the verdict after phase 1 ([`run_main`](Self::run_main)).
    fn finish<'a>(
        &mut self,
        steps: usize,
        sample: impl Fn(usize) -> (&'a [f64], &'a [f64]) + Copy,
        known_onset: Option<usize>,
    ) -> Result<Diagnosis, FilterError> {
        let raw = &self.engine.cfg.raw;
        let choice = OnsetChoice {
            source: raw.onset,
            profile: raw.onset_profile,
        };
        let mut out =
            self.run_held(steps, sample, known_onset, choice.source, &[choice.profile])?;
        Ok(out.remove(0))
    }

    /// [`diagnose`](Self::diagnose) once per onset choice of `choices` (a source and its
    /// [`OnsetProfile`]), each diagnosis bit for bit that of this bank configured with that
    /// choice: what does not depend on the onset (the nominal and onset observers, the
    /// detector) runs once, the plain stuck observers once per source and candidate onset
    /// (choices with the same source share their candidates). Every source, and the configured
    /// one, must date by a change point ([`OnsetSource::uses_onset_observers`]), so that they
    /// share the onset observers.
    pub fn diagnose_each_onset<U: AsRef<[f64]>, Z: AsRef<[f64]>>(
        &mut self,
        x0: &[f64],
        inputs: &[U],
        measurements: &[Z],
        choices: &[OnsetChoice],
    ) -> Result<Vec<Diagnosis>, FilterError> {
        let configured = self.engine.cfg.raw.onset;
        if let Some(s) = std::iter::once(configured)
            .chain(choices.iter().map(|c| c.source))
            .find(|s| !s.uses_onset_observers())
        {
            return Err(FilterError::config(
                "onset",
                format!("onsets are shared only between change-point sources, got {s:?}"),
            ));
        }
        if let Some(c) = choices.iter().find(|c| c.profile.step == 0) {
            return Err(FilterError::config(
                "onset_profile.step",
                format!("must be at least 1 step, got {:?}", c.profile),
            ));
        }
        let sample = |k: usize| (inputs[k].as_ref(), measurements[k].as_ref());
        self.check_trajectory(inputs.len(), measurements.len(), sample)?;
        let steps = inputs.len();
        self.run_main(x0, steps, sample)?;
        let mut out: Vec<Option<Diagnosis>> = vec![None; choices.len()];
        let mut first = true;
        for (i, c) in choices.iter().enumerate() {
            if out[i].is_some() {
                continue;
            }
            let same: Vec<usize> = (i..choices.len())
                .filter(|&j| choices[j].source == c.source)
                .collect();
            let profiles: Vec<OnsetProfile> = same.iter().map(|&j| choices[j].profile).collect();
            if !first {
                self.engine.restart_stuck()?;
            }
            first = false;
            let diagnoses = self.run_held(steps, sample, None, c.source, &profiles)?;
            for (j, d) in same.into_iter().zip(diagnoses) {
                out[j] = Some(d);
            }
        }
        Ok(out.into_iter().flatten().collect())
    }

    /// Phase 1: the nominal and augmented observers, the detector on the nominal residuals, and
    /// the end-of-trajectory criterion.
    fn run_main<'a>(
        &mut self,
        x0: &[f64],
        steps: usize,
        sample: impl Fn(usize) -> (&'a [f64], &'a [f64]) + Copy,
    ) -> Result<(), FilterError> {
        let e = &mut self.engine;
        e.reset(x0)?;
        for k in 0..steps {
            let (u, z) = sample(k);
            let (u_prev, _) = sample(k.saturating_sub(1));
            e.step_main(u, z, u_prev, false);
        }
        e.phase1 = engine::Phase1::Diagnosis;
        e.end_of_trajectory_detection();
        Ok(())
    }

    /// Phase 2: the plain stuck observers held from the onset `known_onset`, else from
    /// `source`'s (by the detection: from step 0 when healthy, so that every RMSE is reported),
    /// refined by each of `profiles` in turn (not a known onset), the online isolation rule
    /// replayed on the records, and the verdict: one per profile.
    fn run_held<'a>(
        &mut self,
        steps: usize,
        sample: impl Fn(usize) -> (&'a [f64], &'a [f64]) + Copy,
        known_onset: Option<usize>,
        source: OnsetSource,
        profiles: &[OnsetProfile],
    ) -> Result<Vec<Diagnosis>, FilterError> {
        let e = &mut self.engine;
        let onset = e.end_onset(known_onset, source);
        if known_onset.is_some() || source != OnsetSource::Detection {
            e.stuck_onset = Some(onset);
        }
        let onsets: Vec<usize> = (0..e.obs.len())
            .map(|i| e.observer_onset(i, onset, known_onset, source, |k| sample(k).0))
            .collect();
        if known_onset.is_some() || profiles.iter().all(OnsetProfile::is_off) {
            e.run_stuck(|i| onsets[i], steps - 1, sample);
            let d = self.verdict(steps, onset, source);
            return Ok(vec![d; profiles.len()]);
        }
        let mut offsets: Vec<isize> = Vec::new();
        for p in profiles {
            for d in p.offsets() {
                if !offsets.contains(&d) {
                    offsets.push(d);
                }
            }
        }
        let candidates = e.run_candidates(&onsets, &offsets, steps, sample)?;
        let mut out = Vec::with_capacity(profiles.len());
        for &p in profiles {
            self.engine.install_best(&candidates, p);
            out.push(self.verdict(steps, onset, source));
        }
        Ok(out)
    }

    /// The online isolation rule replayed on the plain stuck observers' records (held from
    /// `onset`, or from their own refined onsets), and the verdict.
    fn verdict(&mut self, steps: usize, onset: usize, source: OnsetSource) -> Diagnosis {
        let e = &mut self.engine;
        if let Some(d) = e.detector.detection() {
            let visible = &e.obs[..e.visible];
            e.tracker.init(visible, onset, d.step);
            let iso = e.cfg.raw.isolation.clone();
            // An onset after the alarm (dated at the end of the run, or given): the stuck
            // observers differ from the nominal one only from it on.
            for k in (d.step + 1).max(onset)..steps {
                if e.tracker.update(&e.obs[..e.visible], k, &iso).is_some() {
                    break;
                }
            }
        }
        e.assemble(source)
    }

    /// The observers' modes, in report order.
    pub fn modes(&self) -> &[Mode] {
        self.engine.cfg.modes()
    }
    /// The validated configuration.
    pub fn config(&self) -> &ValidatedBankConfig {
        &self.engine.cfg
    }
    /// The model.
    pub fn model(&self) -> &M {
        &self.engine.model
    }
    /// The model, mutably.
    pub fn model_mut(&mut self) -> &mut M {
        &mut self.engine.model
    }
    /// The same bank in online form; fails when its onset does not come from the detection
    /// (the online bank starts the stuck observers at the alarm).
    pub fn into_online(self) -> Result<crate::OnlineBank<M>, FilterError> {
        let Engine { model, cfg, .. } = self.engine;
        crate::OnlineBank::from_validated(model, cfg)
    }
}
