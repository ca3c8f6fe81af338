//! The machinery that the batch and the online bank share: an [`Engine`] owns the model, one
//! [`Observer`] (an EKF and its records) per mode, the detector and the isolation tracker, with
//! every buffer allocated once. This file builds it, starts a trajectory and steps the observers;
//! `step.rs` steps one observer (batching the model's transitions), `history.rs` keeps the
//! nominal observer's estimates that the stuck observers start from, and `verdict.rs` turns the
//! records into a [`Diagnosis`](crate::Diagnosis).

mod history;
mod refine;
mod replay;
mod step;
mod verdict;

use nalgebra::DMatrix;

use self::history::NominalHistory;
use super::config::ValidatedBankConfig;
use super::isolation::IsolationTracker;
use crate::batch::Slot;
use crate::detect::{Detection, ResidualDetector};
use crate::ekf::EkfCore;
use crate::error::FilterError;
use crate::model::{DynamicsModel, ModelDims};
use crate::modes::{AugmentedScratch, HoldValue, Mode};

/// One observer: the EKF of its mode and its per-step records.
pub(crate) struct Observer<Mem> {
    pub(crate) mode: Mode,
    core: EkfCore<Mem>,
    p0: DMatrix<f64>,
    pub(crate) sq: Vec<f64>,
    pub(crate) ll: Vec<f64>,
    trace_s: f64,
    diverged: Option<usize>,
    /// Why the observer failed, when `diverged` is set.
    failure: Option<String>,
    /// First held step of a plain stuck observer; `usize::MAX` while not scheduled.
    onset: usize,
    hold: Option<f64>,
    trace_z: Vec<f64>,
    trace_x: Vec<f64>,
    /// A refined plain stuck observer's candidates (see [`OnsetProfile`](crate::OnsetProfile)):
    /// per candidate, its RMSE and window means; empty when not refined.
    profile: Vec<(f64, Vec<f64>)>,
    /// An offset observer's movement gate (see [`OffsetGate`](crate::OffsetGate)): the first step
    /// of its current movement, and what the data of each movement before it said on the offset
    /// (the uninformative ones left out).
    segment_start: usize,
    movements: Vec<crate::MovementData>,
    /// With [`offset_settle_steps`](crate::AugmentedConfig::offset_settle_steps): the offset's
    /// posterior mean and variance where the current movement came to rest, and that step.
    settled: Option<(f64, f64, usize)>,
}

impl<Mem: Clone> Observer<Mem> {
    /// Records what the data of the movement that started at `segment_start` said on the offset
    /// up to step `end` (nothing when it is empty; the caller then starts the next movement).
    fn close_movement(&mut self, augmented: &crate::AugmentedConfig, n: usize, end: usize) {
        if let Some(data) = self.open_movement(augmented, n, end) {
            self.movements.push(data);
        }
    }

    /// What the data of the movement that started at `segment_start` said on the offset up to
    /// step `end` (`None`: nothing yet, or nothing informative), from the offset's current
    /// posterior (the offset is state `n`; its prior is the restart's variance widened by the
    /// random walk).
    fn open_movement(
        &self,
        augmented: &crate::AugmentedConfig,
        n: usize,
        end: usize,
    ) -> Option<crate::MovementData> {
        if end <= self.segment_start {
            return None;
        }
        let (mean, variance) = (self.core.state()[n], self.core.covariance()[(n, n)]);
        if augmented.offset_settle_steps > 0 {
            let (settled_mean, settled_variance, at) = self.settled?;
            let steps = end.checked_sub(at)? as f64;
            let prior = settled_variance + steps * augmented.offset_random_walk_variance;
            return crate::movement_data_since(mean, variance, settled_mean, prior);
        }
        let steps = (end - self.segment_start) as f64;
        let prior =
            augmented.offset_initial_variance + steps * augmented.offset_random_walk_variance;
        crate::movement_data(mean, variance, prior)
    }

    /// Notes the offset's posterior (state `n`) as where the current movement came to rest, at
    /// step `k` (before its update).
    fn settle(&mut self, n: usize, k: usize) {
        self.settled = Some((self.core.state()[n], self.core.covariance()[(n, n)], k));
    }

    /// Every movement's data up to step `end`: the closed ones and the open one.
    fn movements_until(
        &self,
        augmented: &crate::AugmentedConfig,
        n: usize,
        end: usize,
    ) -> Vec<crate::MovementData> {
        let mut all = self.movements.clone();
        all.extend(self.open_movement(augmented, n, end));
        all
    }

    /// Back to the start of a trajectory at `x0`: the filter reset, the records cleared, a plain
    /// stuck observer unscheduled.
    fn restart(&mut self, x0: &[f64], memory: Mem) -> Result<(), FilterError> {
        self.core.reset(x0, &self.p0, memory)?;
        self.sq.clear();
        self.ll.clear();
        self.trace_z.clear();
        self.trace_x.clear();
        self.diverged = None;
        self.failure = None;
        self.hold = None;
        self.profile.clear();
        self.segment_start = 0;
        self.movements.clear();
        self.settled = None;
        self.trace_s = f64::NAN;
        self.onset = if matches!(self.mode, Mode::Stuck { .. }) {
            usize::MAX
        } else {
            0
        };
        Ok(())
    }
}

/// Everything a batch or online bank needs, with all buffers allocated once.
pub(crate) struct Engine<M: DynamicsModel> {
    pub(crate) model: M,
    pub(crate) cfg: ValidatedBankConfig,
    pub(crate) obs: Vec<Observer<M::Memory>>,
    pub(crate) detector: ResidualDetector,
    pub(crate) tracker: IsolationTracker,
    u_buf: Vec<f64>,
    aug: AugmentedScratch,
    x0: Vec<f64>,
    x0_aug: Vec<f64>,
    ll_row: Vec<f64>,
    /// The fault observers that run from the first step (the likelihood-ratio detector's), and
    /// their ratios of the current step.
    pub(super) from_start: Vec<usize>,
    ratios: Vec<f64>,
    window_trace: Vec<Option<f64>>,
    /// Per observer in `from_start`, its likelihood-ratio CUSUM after each step (traces only).
    cusum_trace: Vec<Vec<f64>>,
    pub(crate) steps: usize,
    /// Whether the command changed at the previous step, and whether a movement starts at this
    /// one (see [`OffsetRestart::Movement`](crate::OffsetRestart::Movement)).
    moving: bool,
    pub(super) movement_start: bool,
    /// Steps since the command last changed (0 at a step whose command differs from the
    /// previous one).
    pub(super) rest_steps: usize,
    /// The steps where a movement started, in order (phase 1 records them).
    pub(super) movement_starts: Vec<usize>,
    /// The reported observers `obs[..visible]` (those of the configured modes); the rest are
    /// onset observers.
    pub(crate) visible: usize,
    /// The onset the plain stuck observers held from, when it did not come from an alarm (an
    /// [`OnsetSource`](crate::OnsetSource) other than `detection`, or a given onset).
    pub(super) stuck_onset: Option<usize>,
    /// Whether the plain stuck observers' onsets were refined (each has its own).
    pub(super) refined: bool,
    /// Per observer, its batched transition of the coming step.
    slots: Vec<Slot<M::Memory>>,
    /// Whether to batch the observers' transitions: exact Jacobians are configured and the model
    /// has not declined a batch.
    batching: bool,
    /// Outputs of a recording call (never read).
    rec_x: Vec<f64>,
    rec_dx: DMatrix<f64>,
    /// The nominal observer's estimates after each step (`x̂`, `P`, memory), kept when the bank
    /// has plain stuck observers: before its onset a stuck observer is the nominal one, so it
    /// starts from here (see [`stuck_start`](Self::stuck_start)) instead of recomputing the
    /// steps before.
    history: NominalHistory<M::Memory>,
    /// The nominal observer's `tr S` at each step fed to the detector (for a replay).
    trace_s_fed: Vec<f64>,
    /// What the steps run since the last [`reset`](Self::reset) were (for a replay).
    pub(crate) phase1: Phase1,
    /// The bank's own configuration while a replay's detector stands in for its own (the next
    /// reset restores it).
    own: Option<ValidatedBankConfig>,
}

/// Which observers the steps since the last reset ran: what a replay of the detector may
/// rebuild on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Phase1 {
    /// Nothing yet.
    None,
    /// The nominal observer and those from the first step, one by one (the statistics).
    Statistics,
    /// Every observer but the plain stuck ones, batched (a diagnosis).
    Diagnosis,
}

pub(crate) fn check_sample(
    what: &'static str,
    v: &[f64],
    expected: usize,
) -> Result<(), FilterError> {
    if v.len() != expected {
        return Err(FilterError::DimensionMismatch {
            what,
            expected,
            found: v.len(),
        });
    }
    if let Some((index, &value)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        return Err(FilterError::InvalidValue { what, index, value });
    }
    Ok(())
}

impl<M: DynamicsModel> Engine<M> {
    pub(crate) fn new(model: M, cfg: ValidatedBankConfig) -> Result<Self, FilterError> {
        let dims = ModelDims::of(&model);
        if dims != cfg.dims {
            return Err(FilterError::config(
                "modes",
                format!(
                    "configuration was checked for dimensions {:?}, the model has {dims:?}",
                    cfg.dims
                ),
            ));
        }
        let (n, m, p) = (dims.state, dims.input, dims.measurement);
        let raw = &cfg.raw;
        // The onset observers of a likelihood change point follow the reported ones.
        let mut all_modes = cfg.modes.clone();
        if raw.onset.uses_onset_observers() {
            all_modes.extend(
                cfg.modes
                    .iter()
                    .filter_map(|m| match *m {
                        Mode::Stuck { input } => Some(Mode::StuckAugmented { input }),
                        _ => None,
                    })
                    .filter(|m| !cfg.modes.contains(m)),
            );
        }
        let mut obs = Vec::with_capacity(all_modes.len());
        for &mode in &all_modes {
            let estimates_hold =
                raw.augmented.estimate_held_value && matches!(mode, Mode::Stuck { .. });
            let (q, p0) = if mode.is_augmented() || estimates_hold {
                let (walk, initial) = if mode.offset_input().is_some() {
                    (
                        raw.augmented.offset_random_walk_variance,
                        raw.augmented.offset_initial_variance,
                    )
                } else {
                    (
                        raw.augmented.random_walk_variance,
                        raw.augmented.initial_variance,
                    )
                };
                let mut q = DMatrix::zeros(n + 1, n + 1);
                q.view_mut((0, 0), (n, n)).copy_from(&cfg.noise.process);
                q[(n, n)] = walk;
                let mut p0 = DMatrix::zeros(n + 1, n + 1);
                p0.view_mut((0, 0), (n, n)).copy_from(&cfg.noise.initial);
                p0[(n, n)] = initial;
                (q, p0)
            } else {
                (cfg.noise.process.clone(), cfg.noise.initial.clone())
            };
            let dim = q.nrows();
            let core = EkfCore::from_parts(
                &vec![0.0; dim],
                p0.clone(),
                q,
                cfg.noise.measurement.clone(),
                m,
                raw.ekf.jacobian.clone(),
                model.initial_memory(),
            )?;
            obs.push(Observer {
                mode,
                core,
                p0,
                sq: Vec::new(),
                ll: Vec::new(),
                trace_s: f64::NAN,
                diverged: None,
                failure: None,
                onset: usize::MAX,
                hold: None,
                trace_z: Vec::new(),
                trace_x: Vec::new(),
                profile: Vec::new(),
                segment_start: 0,
                movements: Vec::new(),
                settled: None,
            });
        }
        let detector = ResidualDetector::new(&raw.detection)?;
        let modes = cfg.modes.len();
        let from_start: Vec<usize> = (0..all_modes.len())
            .filter(|&i| all_modes[i].is_augmented())
            .collect();
        Ok(Engine {
            model,
            obs,
            detector,
            tracker: IsolationTracker::default(),
            u_buf: vec![0.0; m],
            aug: AugmentedScratch::new(n, m, p),
            x0: vec![0.0; n],
            x0_aug: vec![0.0; n + 1],
            ll_row: vec![0.0; modes],
            ratios: vec![0.0; from_start.len()],
            cusum_trace: vec![Vec::new(); from_start.len()],
            from_start,
            window_trace: Vec::new(),
            steps: 0,
            moving: false,
            movement_start: false,
            rest_steps: 0,
            movement_starts: Vec::new(),
            slots: (0..all_modes.len()).map(|_| Slot::new(n, m)).collect(),
            visible: modes,
            stuck_onset: None,
            refined: false,
            batching: raw.ekf.jacobian.exact,
            rec_x: vec![0.0; n + 1],
            rec_dx: DMatrix::zeros(n + 1, n + 1),
            history: NominalHistory::new(cfg.modes.iter().any(|m| matches!(m, Mode::Stuck { .. }))),
            trace_s_fed: Vec::new(),
            phase1: Phase1::None,
            own: None,
            cfg,
        })
    }

    pub(crate) fn dims(&self) -> ModelDims {
        self.cfg.dims
    }

    /// Starts a trajectory at `x0`.
    pub(crate) fn reset(&mut self, x0: &[f64]) -> Result<(), FilterError> {
        check_sample("initial state x0", x0, self.cfg.dims.state)?;
        if let Some(own) = self.own.take() {
            self.detector = ResidualDetector::new(&own.raw.detection)?;
            self.cfg = own;
        }
        let n = x0.len();
        self.x0.copy_from_slice(x0);
        self.x0_aug[..n].copy_from_slice(x0);
        self.restart_observers(|_| true)?;
        self.stuck_onset = None;
        self.refined = false;
        self.history.len = 0;
        self.detector.reset();
        self.tracker.reset();
        self.window_trace.clear();
        self.cusum_trace.iter_mut().for_each(Vec::clear);
        self.steps = 0;
        self.moving = false;
        self.movement_start = false;
        self.rest_steps = 0;
        self.movement_starts.clear();
        self.trace_s_fed.clear();
        self.phase1 = Phase1::None;
        Ok(())
    }

    /// Returns the plain stuck observers (and what phase 2 derived from them: their batched
    /// transitions, the isolation tracker, the held onset) to where [`reset`](Self::reset) left
    /// them, so that phase 2 can run again after phase 1 with another onset.
    pub(crate) fn restart_stuck(&mut self) -> Result<(), FilterError> {
        self.restart_stuck_observers()?;
        self.stuck_onset = None;
        self.refined = false;
        self.tracker.reset();
        Ok(())
    }

    /// The plain stuck observers alone back to where [`reset`](Self::reset) left them.
    fn restart_stuck_observers(&mut self) -> Result<(), FilterError> {
        self.restart_observers(|mode| matches!(mode, Mode::Stuck { .. }))
    }

    /// The observers whose mode `which` picks back at the trajectory's start (`x0`, extended
    /// by `θ = 0` for those with an extra state), their batched transitions cleared.
    fn restart_observers(&mut self, which: impl Fn(&Mode) -> bool) -> Result<(), FilterError> {
        let n = self.x0.len();
        for o in self.obs.iter_mut().filter(|o| which(&o.mode)) {
            let start = if o.core.dims().0 == n {
                &self.x0[..]
            } else {
                &self.x0_aug[..]
            };
            o.restart(start, self.model.initial_memory())?;
        }
        self.slots.iter_mut().for_each(Slot::clear);
        Ok(())
    }

    /// Steps the nominal and augmented observers (and, if `with_stuck`, the plain stuck ones) at
    /// step `k = self.steps`, feeds the detector, returns a new detection.
    pub(crate) fn step_main(
        &mut self,
        u: &[f64],
        z: &[f64],
        u_prev: &[f64],
        with_stuck: bool,
    ) -> Option<Detection> {
        let k = self.steps;
        let moving = u != u_prev;
        self.movement_start = moving && !self.moving;
        self.moving = moving;
        self.rest_steps = if moving { 0 } else { self.rest_steps + 1 };
        if self.movement_start {
            self.movement_starts.push(k);
        }
        let include = |_: usize, mode: &Mode| with_stuck || !matches!(mode, Mode::Stuck { .. });
        self.batch_step(k, u, u_prev, include);
        for i in 0..self.obs.len() {
            if include(i, &self.obs[i].mode) {
                self.step_observer(i, k, u, z, u_prev);
            }
        }
        let nom = &self.obs[self.cfg.nominal];
        if self.history.keep && nom.diverged.is_none() {
            self.history.push(&nom.core);
        }
        let det = self.feed_detector(k);
        self.push_traces();
        self.steps += 1;
        det
    }

    /// The detector's traces after a step (when traces are configured).
    fn push_traces(&mut self) {
        if self.cfg.raw.trace {
            self.window_trace.push(self.detector.window_rmse());
            let mut g = self.detector.likelihood_cusums();
            for c in &mut self.cusum_trace {
                c.push(g.next().unwrap_or(0.0));
            }
        }
    }

    /// Feeds step `k` of the nominal observer (and of the fault observers running from the first
    /// step, for the likelihood ratio) to the detector; returns a new detection.
    pub(super) fn feed_detector(&mut self, k: usize) -> Option<Detection> {
        let nom = &self.obs[self.cfg.nominal];
        self.trace_s_fed.push(nom.trace_s);
        self.detect_step(k)
    }

    /// The detector's step `k` from the records: the nominal observer's squared innovation and
    /// `tr S`, and the log-likelihood ratios of the observers from the first step.
    fn detect_step(&mut self, k: usize) -> Option<Detection> {
        let nom = &self.obs[self.cfg.nominal];
        let det = self.detector.push(nom.sq[k], self.trace_s_fed[k]);
        if self.from_start.is_empty() {
            return det;
        }
        let ll = nom.ll[k];
        for (r, &i) in self.ratios.iter_mut().zip(&self.from_start) {
            *r = self.obs[i].ll[k] - ll;
        }
        det.or(self.detector.push_likelihood_ratios(&self.ratios))
    }

    /// Runs every plain stuck observer `i` from step 0 through `upto` (inclusive) with its input
    /// held from `onset(i)` on.
    pub(crate) fn run_stuck<'a>(
        &mut self,
        onset: impl Fn(usize) -> usize,
        upto: usize,
        sample: impl Fn(usize) -> (&'a [f64], &'a [f64]),
    ) {
        self.run_stuck_where(onset, |_| true, upto, sample);
    }

    /// [`run_stuck`](Self::run_stuck) for the plain stuck observers that `active` picks; the
    /// others stay unstarted. Each starts from the nominal observer's kept estimate at the
    /// step [`stuck_start`](Self::stuck_start) gives, where it first computes something else.
    pub(crate) fn run_stuck_where<'a>(
        &mut self,
        onset: impl Fn(usize) -> usize,
        active: impl Fn(usize) -> bool,
        upto: usize,
        sample: impl Fn(usize) -> (&'a [f64], &'a [f64]),
    ) {
        let due = |i: usize, mode: &Mode| matches!(mode, Mode::Stuck { .. }) && active(i);
        let mut start = upto + 1;
        for i in 0..self.obs.len() {
            if !due(i, &self.obs[i].mode) {
                continue;
            }
            let onset = onset(i);
            self.obs[i].onset = onset;
            if self.obs[i].sq.is_empty() {
                let (from, hold) = self.stuck_start(i, onset, upto, &sample);
                self.start_from_nominal(i, from);
                if hold.is_some() {
                    self.obs[i].hold = hold;
                }
            }
            start = start.min(self.obs[i].sq.len());
        }
        // In lockstep, so that their transitions can be batched.
        for k in start..=upto {
            let (u, z) = sample(k);
            let (u_prev, _) = sample(k.saturating_sub(1));
            self.batch_step(k, u, u_prev, due);
            for i in 0..self.obs.len() {
                if due(i, &self.obs[i].mode) && self.obs[i].sq.len() == k {
                    self.step_observer(i, k, u, z, u_prev);
                }
            }
        }
    }

    /// The step from which plain stuck observer `i`, holding its input from `onset`, has to be
    /// computed, and the value it holds when that is known here: a stuck observer that holds the
    /// command computes exactly what the nominal one does as long as the command equals the held
    /// value (bit for bit), so it starts where the command first differs (at the latest at
    /// `upto`, so that its last step is its own). Its onset otherwise (an estimated held value,
    /// or a nominal observer that failed, whose kept estimates stop there).
    pub(crate) fn stuck_start<'a>(
        &self,
        i: usize,
        onset: usize,
        upto: usize,
        sample: &impl Fn(usize) -> (&'a [f64], &'a [f64]),
    ) -> (usize, Option<f64>) {
        let o = &self.obs[i];
        let unchanged = (onset.min(upto + 1), None);
        let Mode::Stuck { input } = o.mode else {
            return unchanged;
        };
        let held_command =
            self.cfg.hold[input] == HoldValue::Command && o.core.dims().0 == self.x0.len();
        if !held_command || onset > upto || self.obs[self.cfg.nominal].diverged.is_some() {
            return unchanged;
        }
        let hold = sample(onset.saturating_sub(1)).0[input];
        let from = (onset..upto)
            .find(|&k| sample(k).0[input].to_bits() != hold.to_bits())
            .unwrap_or(upto);
        (from, Some(hold))
    }

    /// Whether the plain stuck observers have been started.
    pub(crate) fn stuck_started(&self) -> bool {
        self.obs
            .iter()
            .all(|o| !matches!(o.mode, Mode::Stuck { .. }) || o.onset != usize::MAX)
    }

    /// Log-likelihoods of step `k` for every observer, with not-yet-started stuck observers
    /// taking the nominal one's (they equal it until their onset).
    pub(crate) fn ll_row(&mut self, k: usize) -> &[f64] {
        let nominal = self.obs[self.cfg.nominal].ll[k];
        for (r, o) in self.ll_row.iter_mut().zip(&self.obs) {
            *r = o.ll.get(k).copied().unwrap_or(nominal);
        }
        &self.ll_row
    }
}
