//! How one candidate is scored: each run's out-of-fold decision and its log margin, the
//! clipped mean criterion with its standard error, and the simplest candidate within one
//! standard error of the best.

use twinfault_filter::{DecisionRule, Diagnosis, OnsetSource};

use super::{Protocol, SelectionRow};
use crate::evaluate::mode_label;
/// The observer whose mode stands for `label` (the first one), if any.
pub(super) fn observer_of(d: &Diagnosis, label: u8, m: usize) -> Option<usize> {
    d.modes
        .iter()
        .position(|&mode| mode_label(mode, m) == label)
}

pub(super) fn nan_as_inf(v: f64) -> f64 {
    if v.is_nan() { f64::INFINITY } else { v }
}

/// `ln(best score among `others` / score of `own`)` (`+inf`/`-inf` for failed observers).
pub(super) fn log_margin(score: &[f64], own: usize, others: impl Fn(usize) -> bool) -> f64 {
    let best_other = (0..score.len())
        .filter(|&i| i != own && others(i))
        .map(|i| nan_as_inf(score[i]))
        .fold(f64::INFINITY, f64::min);
    let own = nan_as_inf(score[own]);
    match (own.is_finite(), best_other.is_finite()) {
        (true, true) if own > 0.0 => (best_other / own).ln(),
        (true, false) => f64::INFINITY,
        (false, _) => f64::NEG_INFINITY,
        _ => 0.0,
    }
}

/// A log margin clipped to `±clip` (NaN: a failed decision, `-clip`).
pub(super) fn clipped(v: f64, clip: f64) -> f64 {
    if v.is_nan() {
        -clip
    } else {
        v.clamp(-clip, clip)
    }
}

/// One run's out-of-fold decision under a protocol: (log margin, correct, alarmed).
#[allow(clippy::too_many_arguments)]
pub(super) fn judge(
    d: &Diagnosis,
    score: &[f64],
    label: u8,
    healthy: u8,
    m: usize,
    protocol: Protocol,
    statistic: Option<f64>,
    level: f64,
) -> (f64, bool, bool) {
    let truth = observer_of(d, label, m);
    match protocol {
        // The priced protocol is judged on the priced scores its caller passes.
        Protocol::ArgminAll | Protocol::PricedArgmin => {
            let margin = truth.map_or(f64::NEG_INFINITY, |t| log_margin(score, t, |_| true));
            let chosen = d.decide_scored(score, DecisionRule::ArgminAll);
            let correct = mode_label(d.modes[chosen], m) == label;
            (margin, correct, false)
        }
        Protocol::DetectThenIsolate => {
            // A statistic the bank could not compute (NaN, a diverged observer) raises the alarm.
            let stat = statistic.map_or(f64::INFINITY, nan_as_inf);
            let alarmed = stat > level;
            let detection = if stat.is_finite() && stat > 0.0 && level > 0.0 {
                (stat / level).ln()
            } else if alarmed {
                f64::INFINITY
            } else {
                f64::NEG_INFINITY
            };
            let fault = |i: usize| d.modes[i].is_fault();
            let chosen = if alarmed {
                (0..score.len())
                    .filter(|&i| fault(i))
                    .min_by(|&a, &b| nan_as_inf(score[a]).total_cmp(&nan_as_inf(score[b])))
            } else {
                d.modes.iter().position(|mode| !mode.is_fault())
            };
            let correct = chosen.is_some_and(|c| mode_label(d.modes[c], m) == label);
            let margin = if label == healthy {
                -detection
            } else {
                let isolation = truth.map_or(f64::NEG_INFINITY, |t| log_margin(score, t, fault));
                detection.min(isolation)
            };
            (margin, correct, alarmed)
        }
    }
}

/// Each candidate's criterion and its standard error: the mean of its margins clipped to
/// `±clip` over the runs `take` accepts.
pub(super) fn criteria(
    records: &[(Vec<f64>, Vec<bool>)],
    clip: f64,
    take: impl Fn(&usize) -> bool,
) -> Vec<(f64, f64)> {
    records
        .iter()
        .map(|(margins, _)| {
            let kept: Vec<f64> = (0..margins.len())
                .filter(&take)
                .map(|i| clipped(margins[i], clip))
                .collect();
            crate::stats::mean_and_se(&kept)
        })
        .collect()
}

/// The candidate with the best criterion (ties: the first).
pub(super) fn best_of(criteria: &[(f64, f64)]) -> usize {
    (0..criteria.len())
        .max_by(|&a, &b| criteria[a].0.total_cmp(&criteria[b].0).then(b.cmp(&a)))
        .unwrap_or(0)
}

/// The simplest candidate within one standard error of the best (see the module docs).
pub(super) fn keep(rows: &[SelectionRow], criteria: &[(f64, f64)]) -> usize {
    let best = best_of(criteria);
    let bar = criteria[best].0 - criteria[best].1;
    // One onset for every stuck observer is simpler than one each, and one each from the change
    // points simpler than one each matched to the stuck angle; the estimate alone simpler than
    // a profile around it, a narrow profile simpler than a wide one.
    // The protocols whose healthy false-alarm rate the calibration fixes come first: the
    // detector's level, then the prices; the plain lowest score last.
    let simplest = |r: &SelectionRow| {
        (
            match r.protocol {
                Protocol::DetectThenIsolate => 0u8,
                Protocol::PricedArgmin => 1,
                Protocol::ArgminAll => 2,
            },
            [
                r.q_scale,
                r.q_xyz_scale,
                r.trim_fraction,
                r.change_point_drift.unwrap_or(0.0),
                match r.onset {
                    Some(OnsetSource::PerObserverChangePoint) => 1.0,
                    Some(OnsetSource::StuckAngleMatch) => 2.0,
                    _ => 0.0,
                },
                r.onset_profile_span.unwrap_or(0) as f64,
            ],
        )
    };
    (0..rows.len())
        .filter(|&i| criteria[i].0 >= bar)
        .min_by(|&a, &b| {
            let (ka, kb) = (simplest(&rows[a]), simplest(&rows[b]));
            ka.0.cmp(&kb.0)
                .then_with(|| {
                    ka.1.iter()
                        .zip(&kb.1)
                        .map(|(x, y)| x.total_cmp(y))
                        .find(|o| o.is_ne())
                        .unwrap_or(std::cmp::Ordering::Equal)
                })
                .then(a.cmp(&b))
        })
        .unwrap_or(best)
}
