//! Running the banks and the classifier over test sets, and turning their verdicts into metrics.

use std::time::Instant;

use rayon::prelude::*;
use twinfault_data::{Condition, Trajectory};
use twinfault_filter::{
    BankConfig, Calibration, CalibrationConfig, Covariance, DetectionStatistic, Diagnosis,
    DynamicsModel, Event, HoldValue, Mode, ObserverBank, OnlineBank, OnsetChoice, calibrate,
};

use crate::error::ExperimentError;
use crate::models::measured_joints;
pub use crate::models::{BankInput, PhysicsInput, SurrogateInput};
use crate::results::{DetectionTrace, MethodMetrics, NumericalFlags, ObserverTrace, Prediction};
pub use twinfault_results::{OnlineStats, OnsetStats};

/// The label a bank mode stands for: nominal → healthy, motor k stuck → label k, motor k offset
/// → motor k steady-state error.
pub fn mode_label(mode: Mode, diagnosed: usize) -> u8 {
    match (mode.stuck_input(), mode.offset_input()) {
        (Some(k), _) => Condition::Stuck { motor: k as u8 + 1 }.id(diagnosed),
        (None, Some(k)) => Condition::SteadyStateError { motor: k as u8 + 1 }.id(diagnosed),
        (None, None) => Condition::Healthy.id(diagnosed),
    }
}

/// A bank's verdict on one trajectory and the single-core time it took.
#[derive(Debug, Clone)]
pub struct BankVerdict {
    /// The diagnosis.
    pub diagnosis: Diagnosis,
    /// Wall time (s).
    pub seconds: f64,
}

/// The bank's inputs (the diagnosed commands) and measurements (x, y, z, then the first
/// `joints` joint readings, written into `buf` when there are any) of steps `1..` of `tr`, the
/// steps filtered after the state at step 0.
fn samples<'a>(
    tr: &'a Trajectory,
    diagnosed: usize,
    joints: usize,
    buf: &'a mut Vec<f64>,
) -> (Vec<&'a [f64]>, Vec<&'a [f64]>) {
    let u = (1..tr.steps())
        .map(|k| &tr.cmd_at(k)[..diagnosed])
        .collect();
    if joints == 0 {
        return (u, tr.xyz[1..].iter().map(|p| p.as_slice()).collect());
    }
    buf.clear();
    for k in 1..tr.steps() {
        buf.extend_from_slice(&tr.xyz[k]);
        buf.extend_from_slice(&tr.pos_at(k)[..joints]);
    }
    let buf: &'a Vec<f64> = buf;
    (u, buf.chunks_exact(3 + joints).collect())
}

/// Runs `config`'s bank with `model` over `trajectories` on all cores (one bank per task).
/// Steps 1.. of each trajectory are filtered from the state at step 0.
pub fn run_bank<M, I>(
    model: &M,
    input: &I,
    config: &BankConfig,
    diagnosed: usize,
    trajectories: &[&Trajectory],
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<BankVerdict>, ExperimentError>
where
    M: DynamicsModel + Clone + Send + Sync,
    I: BankInput + Sync,
{
    run_bank_with_onsets(
        model,
        input,
        config,
        diagnosed,
        trajectories,
        None,
        progress,
    )
}

/// The bank's step at which a fault that starts at trajectory time `onset_s` is first held:
/// the bank filters steps `1..` of a trajectory, and holds the last command before the onset.
pub fn onset_step(onset_s: f64, dt: f64) -> usize {
    ((onset_s / dt).round() as usize).saturating_sub(1)
}

/// [`run_bank`] with the plain stuck observers held from a given step of each trajectory (a
/// known onset, see [`onset_step`]) when `onsets` is given.
pub fn run_bank_with_onsets<M, I>(
    model: &M,
    input: &I,
    config: &BankConfig,
    diagnosed: usize,
    trajectories: &[&Trajectory],
    onsets: Option<&(dyn Fn(&Trajectory) -> usize + Sync)>,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<BankVerdict>, ExperimentError>
where
    M: DynamicsModel + Clone + Send + Sync,
    I: BankInput + Sync,
{
    let diagnose =
        |bank: &mut ObserverBank<M>, tr: &Trajectory, x0: &[f64], u: &[&[f64]], z: &[&[f64]]| {
            match onsets {
                Some(onset) => bank.diagnose_with_onset(x0, u, z, onset(tr)),
                None => bank.diagnose(x0, u, z),
            }
        };
    each_trajectory(
        model,
        input,
        config,
        diagnosed,
        trajectories,
        diagnose,
        progress,
    )
    .map(|runs| {
        runs.into_iter()
            .map(|(diagnosis, seconds)| BankVerdict { diagnosis, seconds })
            .collect()
    })
}

/// [`run_bank`] once per onset choice of `choices` (a source and its profile; all dating by a
/// change point, as the configured one must), sharing the nominal and onset observers between
/// them ([`ObserverBank::diagnose_each_onset`]): per choice, the verdict of every trajectory,
/// each with the seconds of the shared run.
pub fn run_bank_each_onset<M, I>(
    model: &M,
    input: &I,
    config: &BankConfig,
    diagnosed: usize,
    trajectories: &[&Trajectory],
    choices: &[OnsetChoice],
) -> Result<Vec<Vec<BankVerdict>>, ExperimentError>
where
    M: DynamicsModel + Clone + Send + Sync,
    I: BankInput + Sync,
{
    let diagnose =
        |bank: &mut ObserverBank<M>, _: &Trajectory, x0: &[f64], u: &[&[f64]], z: &[&[f64]]| {
            bank.diagnose_each_onset(x0, u, z, choices)
        };
    let runs = each_trajectory(
        model,
        input,
        config,
        diagnosed,
        trajectories,
        diagnose,
        &|| {},
    )?;
    let mut by_source: Vec<Vec<BankVerdict>> = (0..choices.len())
        .map(|_| Vec::with_capacity(trajectories.len()))
        .collect();
    for (each, seconds) in runs {
        for (s, diagnosis) in by_source.iter_mut().zip(each) {
            s.push(BankVerdict { diagnosis, seconds });
        }
    }
    Ok(by_source)
}

/// `diagnose` on every trajectory on all cores, one `config` bank per task, each given the
/// trajectory, its initial state, inputs and measurements ([`samples`]): what it returns and
/// the seconds it took, in the order of `trajectories`; `progress` after each.
pub(crate) fn each_trajectory<M, I, T>(
    model: &M,
    input: &I,
    config: &BankConfig,
    diagnosed: usize,
    trajectories: &[&Trajectory],
    diagnose: impl Fn(
        &mut ObserverBank<M>,
        &Trajectory,
        &[f64],
        &[&[f64]],
        &[&[f64]],
    ) -> Result<T, twinfault_filter::FilterError>
    + Sync,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<(T, f64)>, ExperimentError>
where
    M: DynamicsModel + Clone + Send + Sync,
    I: BankInput + Sync,
    T: Send,
{
    trajectories
        .par_iter()
        .map_init(
            || ObserverBank::new(model.clone(), config),
            |bank, tr| {
                let bank = bank
                    .as_mut()
                    .map_err(|e| ExperimentError::from(e.clone()))?;
                let x0 = input.initial_state(tr);
                let mut buf = Vec::new();
                let (u, z) = samples(tr, diagnosed, measured_joints(model), &mut buf);
                let start = Instant::now();
                let out = diagnose(bank, tr, &x0, &u, &z)?;
                let seconds = start.elapsed().as_secs_f64();
                progress();
                Ok((out, seconds))
            },
        )
        .collect()
}

/// The observers of the standard bank (nominal + one stuck observer per motor) or of the
/// augmented bank (nominal + one augmented stuck observer per motor), plus one offset observer
/// per motor when steady-state errors are diagnosed too.
pub fn bank_modes(diagnosed: usize, augmented: bool, offsets: bool) -> Vec<Mode> {
    let mut modes = vec![Mode::Nominal];
    for input in 0..diagnosed {
        modes.push(if augmented {
            Mode::StuckAugmented { input }
        } else {
            Mode::Stuck { input }
        });
    }
    if offsets {
        modes.extend((0..diagnosed).map(|input| Mode::OffsetAugmented { input }));
    }
    modes
}

/// Where a stuck observer's held value comes from for the surrogate: the nominal observer's
/// estimate of that motor's angle (state `3 + k`) or the command.
pub fn surrogate_hold_values(diagnosed: usize, from_estimate: bool) -> Vec<HoldValue> {
    (0..diagnosed)
        .map(|k| {
            if from_estimate {
                HoldValue::Estimate(3 + k)
            } else {
                HoldValue::Command
            }
        })
        .collect()
}

/// Per-component variance of the surrogate's one-step prediction error on healthy trajectories:
/// the process noise `Q` the filters should assume (calibrated on twin data only).
pub fn one_step_error_variance<M: DynamicsModel + Clone>(
    model: &M,
    input: &impl BankInput,
    states: impl Fn(&Trajectory, usize) -> Vec<f64>,
    diagnosed: usize,
    trajectories: &[&Trajectory],
) -> Vec<f64> {
    let mut model = model.clone();
    let n = model.state_dim();
    let mut sum = vec![0.0; n];
    let mut count = 0usize;
    let mut next = vec![0.0; n];
    for tr in trajectories {
        let mut mem = model.initial_memory();
        let mut x = input.initial_state(tr);
        for k in 1..tr.steps() {
            mem = model.transition(&mem, &x, &tr.cmd_at(k)[..diagnosed], &mut next);
            let truth = states(tr, k);
            for i in 0..n {
                sum[i] += (next[i] - truth[i]).powi(2);
            }
            count += 1;
            x = truth;
        }
    }
    sum.iter().map(|s| s / count.max(1) as f64).collect()
}

/// Calibrates the detection threshold on healthy trajectories (twin calibration split).
pub fn calibrate_bank<M, I>(
    model: &M,
    input: &I,
    config: &BankConfig,
    calibration: &CalibrationConfig,
    diagnosed: usize,
    healthy: &[&Trajectory],
) -> Result<Calibration, ExperimentError>
where
    M: DynamicsModel + Clone + Send + Sync,
    I: BankInput + Sync,
{
    let stats: Vec<_> = healthy
        .par_iter()
        .map_init(
            || ObserverBank::new(model.clone(), config),
            |bank, tr| {
                let bank = bank
                    .as_mut()
                    .map_err(|e| ExperimentError::from(e.clone()))?;
                let x0 = input.initial_state(tr);
                let mut buf = Vec::new();
                let (u, z) = samples(tr, diagnosed, measured_joints(model), &mut buf);
                Ok(bank.nominal_statistics(&x0, &u, &z)?)
            },
        )
        .collect::<Result<Vec<_>, ExperimentError>>()?;
    Ok(calibrate(&stats, calibration)?)
}

/// A diagonal covariance from variances, each floored so the matrix stays definite.
pub fn diagonal(variances: &[f64], floor: f64) -> Covariance {
    Covariance::Diagonal(variances.iter().map(|v| v.max(floor)).collect())
}

/// The bank's label index (into `labels`) for each verdict, and the prediction rows.
#[allow(clippy::too_many_arguments)]
pub fn bank_predictions(
    set: &str,
    method: &str,
    labels: &[u8],
    label_names: &dyn Fn(u8) -> String,
    diagnosed: usize,
    dt: f64,
    trajectories: &[&Trajectory],
    verdicts: &[BankVerdict],
) -> (Vec<(usize, usize)>, Vec<Prediction>) {
    let mut pairs = Vec::new();
    let mut rows = Vec::new();
    for (tr, v) in trajectories.iter().zip(verdicts) {
        let d = &v.diagnosis;
        let predicted = predicted_label(d, diagnosed);
        let t = labels.iter().position(|&l| l == tr.label);
        // A label with no finite score behind it is no diagnosis: it is reported `undecided`
        // and counted wrong, never passed off as the mode the rule fell back to.
        let p = labels
            .iter()
            .position(|&l| l == predicted)
            .filter(|_| !d.is_undecided());
        if let (Some(t), Some(p)) = (t, p) {
            pairs.push((t, p));
        } else if let Some(t) = t {
            // A predicted label outside the set's labels counts as wrong: index past the end.
            pairs.push((t, usize::MAX));
        }
        // Steps of the diagnosis are steps 1.. of the trajectory.
        let time = |step: usize| (step + 1) as f64 * dt;
        rows.push(Prediction {
            set: set.to_string(),
            method: method.to_string(),
            trajectory: tr.id,
            true_label: label_names(tr.label),
            predicted_label: if d.is_undecided() {
                UNDECIDED.to_string()
            } else {
                label_names(predicted)
            },
            rmse: d.rmse.clone(),
            probabilities: d.probabilities.clone(),
            detection_s: d.detection_step.map(time),
            onset_estimate_s: d.onset_estimate.map(time),
            true_onset_s: tr.fault_onset_s,
            flag: numerical_flag(d, diagnosed, label_names, dt),
        });
    }
    (pairs, rows)
}

/// The predicted label of a diagnosis with no finite score behind it
/// ([`Diagnosis::is_undecided`]).
pub const UNDECIDED: &str = "undecided";

/// The `flag` of a prediction: which observers failed numerically and when (times of the
/// trajectory, as in the other columns), and `undecided` when the label has no number behind
/// it. Empty for a sound diagnosis.
pub fn numerical_flag(
    d: &Diagnosis,
    diagnosed: usize,
    label_names: &dyn Fn(u8) -> String,
    dt: f64,
) -> String {
    let mut parts: Vec<String> = d
        .failed_observers()
        .map(|(mode, step, why)| {
            format!(
                "{} observer failed at {:.2} s ({why})",
                label_names(mode_label(mode, diagnosed)),
                (step + 1) as f64 * dt
            )
        })
        .collect();
    if d.is_undecided() {
        parts.push(format!(
            "{UNDECIDED}: no observer the decision rule could pick has a finite score"
        ));
    }
    parts.join("; ")
}

/// Records in `metrics` how many of its `rows` carry a numerical flag and how many of those
/// are `undecided` (nothing is added when none is flagged).
pub fn count_flags(metrics: &mut MethodMetrics, rows: &[Prediction]) {
    let flagged = rows.iter().filter(|r| !r.flag.is_empty()).count();
    if flagged > 0 {
        let undecided = rows
            .iter()
            .filter(|r| r.predicted_label == UNDECIDED)
            .count();
        metrics.extra.numerical_flags = Some(NumericalFlags { flagged, undecided });
    }
}

/// Metrics from (true, predicted) pairs where a predicted index may be out of range (wrong).
pub fn metrics_from_pairs(
    pairs: &[(usize, usize)],
    n_labels: usize,
    seconds: f64,
) -> MethodMetrics {
    let mut m = MethodMetrics::from_pairs(
        &pairs
            .iter()
            .filter(|(_, p)| *p < n_labels)
            .copied()
            .collect::<Vec<_>>(),
        n_labels,
        seconds,
    );
    let outside = pairs.iter().filter(|(_, p)| *p >= n_labels).count();
    if outside > 0 {
        // Still part of n; counted wrong, not in the matrix.
        m.extra.predicted_outside_labels = Some(outside);
        let n = pairs.len();
        m.accuracy = m.correct as f64 / n as f64;
        let (lo, hi) = crate::results::wilson_interval(m.correct, n);
        m.accuracy_ci95 = [lo, hi];
    }
    m
}

/// Runs `config`'s bank online over `trajectories` (all cores, one bank per task): every sample
/// is pushed as it would arrive, and the detection and isolation events are timed against the
/// true onset. The final diagnosis uses the configured decision rule, as the batch bank.
pub fn online_stats<M, I>(
    model: &M,
    input: &I,
    config: &BankConfig,
    diagnosed: usize,
    dt: f64,
    trajectories: &[&Trajectory],
) -> Result<OnlineStats, ExperimentError>
where
    M: DynamicsModel + Clone + Send + Sync,
    I: BankInput + Sync,
{
    struct Run {
        label: u8,
        onset_s: Option<f64>,
        detected_s: Option<f64>,
        isolated: Option<(f64, u8)>,
        final_label: u8,
    }
    let runs: Vec<Run> = trajectories
        .par_iter()
        .map_init(
            || OnlineBank::new(model.clone(), config),
            |bank, tr| {
                let bank = bank
                    .as_mut()
                    .map_err(|e| ExperimentError::from(e.clone()))?;
                bank.start(&input.initial_state(tr))?;
                let mut buf = Vec::new();
                let (u, z) = samples(tr, diagnosed, measured_joints(model), &mut buf);
                for (u, z) in u.iter().zip(&z) {
                    bank.push(u, z)?;
                }
                let modes = bank.modes().to_vec();
                // Event steps count the pushed samples from 0; sample j is trajectory step j + 1.
                let time = |step: usize| (step + 1) as f64 * dt;
                let mut detected_s = None;
                let mut isolated = None;
                for e in bank.events() {
                    match *e {
                        Event::Detected { step, .. } => detected_s = Some(time(step)),
                        Event::Isolated { step, mode } => {
                            isolated = Some((time(step), mode_label(modes[mode], diagnosed)))
                        }
                    }
                }
                let diagnosis = bank.finish()?;
                Ok(Run {
                    label: tr.label,
                    onset_s: tr.fault_onset_s,
                    detected_s,
                    isolated,
                    final_label: diagnosis
                        .predicted_mode()
                        .map_or(0, |mode| mode_label(mode, diagnosed)),
                })
            },
        )
        .collect::<Result<_, ExperimentError>>()?;
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        (!v.is_empty()).then(|| v[v.len() / 2])
    };
    let faulty: Vec<&Run> = runs.iter().filter(|r| r.label != 0).collect();
    let delays = |f: &dyn Fn(&Run) -> Option<f64>| {
        median(
            faulty
                .iter()
                .filter_map(|r| Some(f(r)? - r.onset_s?))
                .collect(),
        )
    };
    Ok(OnlineStats {
        faulty: faulty.len(),
        detected: faulty.iter().filter(|r| r.detected_s.is_some()).count(),
        median_detection_delay_s: delays(&|r| r.detected_s),
        isolated_early: faulty.iter().filter(|r| r.isolated.is_some()).count(),
        isolated_early_correct: faulty
            .iter()
            .filter(|r| r.isolated.is_some_and(|(_, l)| l == r.label))
            .count(),
        median_isolation_delay_s: delays(&|r| r.isolated.map(|(t, _)| t)),
        healthy: runs.len() - faulty.len(),
        healthy_alarms: runs
            .iter()
            .filter(|r| r.label == 0 && r.detected_s.is_some())
            .count(),
        final_correct: runs.iter().filter(|r| r.final_label == r.label).count(),
    })
}

/// Onset and detection statistics of a method's prediction rows.
/// Medians follow NumPy's convention ([`crate::stats::median`]).
pub fn onset_stats(rows: &[Prediction]) -> OnsetStats {
    let median = |v: Vec<f64>| crate::stats::median(&v);
    let faulty: Vec<&Prediction> = rows.iter().filter(|r| r.true_label != "healthy").collect();
    let healthy: Vec<&Prediction> = rows.iter().filter(|r| r.true_label == "healthy").collect();
    let mut onset_err = Vec::new();
    let mut delay = Vec::new();
    let mut detected = 0;
    for r in &faulty {
        if let (Some(o), Some(t)) = (r.onset_estimate_s, r.true_onset_s) {
            onset_err.push((o - t).abs());
        }
        if let Some(d) = r.detection_s {
            detected += 1;
            if let Some(t) = r.true_onset_s {
                delay.push(d - t);
            }
        }
    }
    OnsetStats {
        detected,
        faulty: faulty.len(),
        dated: onset_err.len(),
        median_onset_error_s: median(onset_err),
        median_detection_delay_s: median(delay),
        healthy_alarms: healthy.iter().filter(|r| r.detection_s.is_some()).count(),
        healthy: healthy.len(),
    }
}

/// The label a diagnosis predicts.
fn predicted_label(d: &Diagnosis, diagnosed: usize) -> u8 {
    d.predicted_mode()
        .map_or(0, |mode| mode_label(mode, diagnosed))
}

/// The likelihood-ratio CUSUMs of one diagnosis with traces on, for the figures; `None` without
/// traces or fault observers running from the first step, or when the detector is not the
/// likelihood ratio.
pub fn detection_trace(
    set: &str,
    method: &str,
    tr: &Trajectory,
    verdict: &BankVerdict,
    config: &BankConfig,
    diagnosed: usize,
    label_names: &dyn Fn(u8) -> String,
) -> Option<DetectionTrace> {
    let det = &config.detection;
    let threshold = det
        .threshold
        .filter(|_| det.statistic == DetectionStatistic::LikelihoodRatio)?;
    let d = &verdict.diagnosis;
    let trace = d.trace.as_ref()?;
    let (observers, cusums): (Vec<String>, Vec<Vec<f64>>) = d
        .modes
        .iter()
        .zip(&trace.likelihood_cusums)
        .filter(|(_, c)| !c.is_empty())
        .map(|(&m, c)| (label_names(mode_label(m, diagnosed)), c.clone()))
        .unzip();
    if observers.is_empty() {
        return None;
    }
    // Steps of the diagnosis are steps 1.. of the trajectory.
    let time = |step: usize| tr.t.get(step + 1).copied();
    Some(DetectionTrace {
        set: set.to_string(),
        method: method.to_string(),
        trajectory: tr.id,
        true_label: label_names(tr.label),
        predicted_label: label_names(predicted_label(d, diagnosed)),
        t: tr.t[1..].to_vec(),
        observers,
        cusums,
        threshold,
        detection_s: d.detection_step.and_then(time),
        onset_estimate_s: d.onset_estimate.and_then(time),
        true_onset_s: tr.fault_onset_s,
    })
}

/// The per-observer estimates of one diagnosis with traces on, for the figures.
pub fn observer_trace(
    set: &str,
    tr: &Trajectory,
    verdict: &BankVerdict,
    diagnosed: usize,
    label_names: &dyn Fn(u8) -> String,
) -> Option<ObserverTrace> {
    let d = &verdict.diagnosis;
    let trace = d.trace.as_ref()?;
    let observers: Vec<String> = d
        .modes
        .iter()
        .map(|&m| label_names(mode_label(m, diagnosed)))
        .collect();
    let steps = d.steps;
    let predicted = (0..d.modes.len())
        .map(|o| {
            (0..steps)
                .map(|k| {
                    trace
                        .predicted_measurement(o, k)
                        .map_or([f64::NAN; 3], |z| [z[0], z[1], z[2]])
                })
                .collect()
        })
        .collect();
    Some(ObserverTrace {
        set: set.to_string(),
        trajectory: tr.id,
        true_label: label_names(tr.label),
        predicted_label: label_names(predicted_label(d, diagnosed)),
        t: tr.t[1..].to_vec(),
        observed: tr.xyz[1..].to_vec(),
        observers,
        predicted,
        rmse: d.rmse.clone(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three steps of two joints, the first one diagnosed.
    fn trajectory() -> Trajectory {
        Trajectory {
            id: 0,
            label: 0,
            fault_motor: None,
            fault_onset_s: None,
            seed: 0,
            n_joints: 2,
            t: vec![0.0, 0.01, 0.02],
            cmd: vec![1.0, 9.0, 2.0, 9.0, 3.0, 9.0],
            pos: vec![0.5, 8.0, 1.5, 8.0, 2.5, 8.0],
            xyz: vec![[0.0; 3], [1.0, 1.1, 1.2], [2.0, 2.1, 2.2]],
        }
    }

    /// The steps after the first: the diagnosed commands, and the end effector followed by the
    /// diagnosed joints' readings when the input measures them.
    #[test]
    fn the_samples_carry_the_joint_readings_after_the_end_effector() {
        let tr = trajectory();
        let mut buf = Vec::new();
        let (u, z) = samples(&tr, 1, 0, &mut buf);
        assert_eq!(u, [&[2.0][..], &[3.0][..]]);
        assert_eq!(z, [&[1.0, 1.1, 1.2][..], &[2.0, 2.1, 2.2][..]]);
        let (u, z) = samples(&tr, 1, 1, &mut buf);
        assert_eq!(u.len(), 2);
        assert_eq!(z, [&[1.0, 1.1, 1.2, 1.5][..], &[2.0, 2.1, 2.2, 2.5][..]]);
    }
}
