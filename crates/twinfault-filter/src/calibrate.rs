//! Detection thresholds from healthy validation trajectories.
//!
//! The threshold for a target per-trajectory false-alarm rate `α` is the empirical
//! `(1 − α)`-quantile of the statistic over healthy trajectories: the largest windowed RMSE of
//! each trajectory for the windowed detector, the largest likelihood-ratio CUSUM for the
//! likelihood-ratio detector, the whole-trajectory RMSE for the paper's end-of-trajectory
//! criterion. Quantiles interpolate linearly between order statistics
//! (Hyndman & Fan's type 7, the default of R and NumPy): with the sorted values
//! `x_(0) ≤ … ≤ x_(n-1)` and `h = (n − 1) q`, `Q(q) = x_(⌊h⌋) + (h − ⌊h⌋)(x_(⌊h⌋+1) − x_(⌊h⌋))`.
//! With this rule at most `⌈α (n − 1)⌉` of the calibration values lie strictly above the
//! threshold.
//! Calibrate on twin data only, never on the recordings the bank is evaluated on.

use serde::{Deserialize, Serialize};

use crate::bank::NominalStatistics;
use crate::detect::{DetectionConfig, DetectionStatistic};
use crate::error::FilterError;

/// Settings of the threshold calibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrationConfig {
    /// Target per-trajectory false-alarm rate `α`, in `(0, 1)` (default: `0.01`).
    pub false_alarm_rate: f64,
    /// Factor applied to both quantiles, ≥ 1 to leave a margin for model mismatch on real data
    /// (default: `1.0`).
    pub safety_factor: f64,
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        CalibrationConfig {
            false_alarm_rate: 0.01,
            safety_factor: 1.0,
        }
    }
}

impl CalibrationConfig {
    /// Validates the settings; errors name the field.
    pub fn check(&self) -> Result<(), FilterError> {
        let a = self.false_alarm_rate;
        if !(a > 0.0 && a < 1.0) {
            return Err(FilterError::config(
                "false_alarm_rate",
                format!("must be in (0, 1), got {a}"),
            ));
        }
        let s = self.safety_factor;
        if !(s.is_finite() && s > 0.0) {
            return Err(FilterError::config(
                "safety_factor",
                format!("must be finite and > 0, got {s}"),
            ));
        }
        Ok(())
    }
}

/// Calibrated detector levels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// Threshold for the windowed residual RMSE ([`DetectionConfig::threshold`]).
    pub threshold: f64,
    /// Threshold for the whole-trajectory RMSE ([`DetectionConfig::trajectory_threshold`]).
    pub trajectory_threshold: f64,
    /// Threshold for the likelihood-ratio CUSUM (`None` when the bank has no fault observer
    /// running from the first step).
    #[serde(default)]
    pub likelihood_threshold: Option<f64>,
    /// Mean healthy `‖y‖²` ([`DetectionConfig::baseline`]).
    pub baseline: f64,
    /// The false-alarm rate it was calibrated for.
    pub false_alarm_rate: f64,
    /// Number of healthy trajectories used.
    pub trajectories: usize,
}

impl Calibration {
    /// Sets the threshold of `detection`'s statistic and the baseline (the trajectory threshold
    /// is left as it is: enable it explicitly, each criterion adds up to `α` false alarms).
    /// Fails when the statistic is the likelihood ratio and none was calibrated.
    pub fn apply(&self, detection: &mut DetectionConfig) -> Result<(), FilterError> {
        detection.threshold = Some(match detection.statistic {
            DetectionStatistic::WindowRmse => self.threshold,
            DetectionStatistic::TrajectoryRmse => self.trajectory_threshold,
            DetectionStatistic::LikelihoodRatio => self.likelihood_threshold.ok_or_else(|| {
                FilterError::config(
                    "detection.statistic",
                    "no likelihood-ratio threshold was calibrated (the calibration bank had no \
                     fault observer running from the first step)",
                )
            })?,
        });
        detection.baseline = Some(self.baseline);
        Ok(())
    }
}

/// The type-7 empirical quantile of `values` at probability `q ∈ [0, 1]` (see the module docs).
pub fn empirical_quantile(values: &[f64], q: f64) -> Result<f64, FilterError> {
    if values.is_empty() {
        return Err(FilterError::Empty {
            what: "quantile sample",
        });
    }
    if !(0.0..=1.0).contains(&q) {
        return Err(FilterError::config(
            "quantile",
            format!("probability must be in [0, 1], got {q}"),
        ));
    }
    if let Some((index, &value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(FilterError::InvalidValue {
            what: "quantile sample",
            index,
            value,
        });
    }
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let h = (sorted.len() - 1) as f64 * q;
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    Ok(sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo]))
}

/// The threshold whose empirical false-alarm rate on `healthy` is `rate`: the `(1 − rate)`
/// quantile.
pub fn threshold_for_false_alarm_rate(healthy: &[f64], rate: f64) -> Result<f64, FilterError> {
    if !(rate > 0.0 && rate < 1.0) {
        return Err(FilterError::config(
            "false_alarm_rate",
            format!("must be in (0, 1), got {rate}"),
        ));
    }
    empirical_quantile(healthy, 1.0 - rate)
}

/// Per observer of `modes`, the price [`DecisionRule::PricedArgmin`](crate::DecisionRule) adds
/// to its log score: for each observer that `priced` accepts, the `(1 − rate)` quantile over the
/// healthy runs' scores `healthy` (one score per observer and run) of the log ratio
/// `ln(score_nominal / score_observer)` by which it beat the nominal observer there, at least 0;
/// 0 for the others. Once priced, such an observer wins over the nominal one on at most a
/// fraction `rate` of those runs. Runs where either score is not finite and positive are left
/// out of that observer's sample; an observer with no such run gets price 0. Fails without a
/// nominal mode, or for a `rate` outside (0, 1).
pub fn log_score_prices(
    modes: &[crate::Mode],
    healthy: &[&[f64]],
    rate: f64,
    priced: impl Fn(crate::Mode) -> bool,
) -> Result<Vec<f64>, FilterError> {
    let nominal = modes
        .iter()
        .position(|m| *m == crate::Mode::Nominal)
        .ok_or_else(|| FilterError::config("modes", "prices need a \"nominal\" observer"))?;
    let usable = |s: f64| s.is_finite() && s > 0.0;
    modes
        .iter()
        .enumerate()
        .map(|(i, &mode)| {
            if i == nominal || !priced(mode) {
                return Ok(0.0);
            }
            let ratios: Vec<f64> = healthy
                .iter()
                .filter(|s| usable(s[nominal]) && usable(s[i]))
                .map(|s| (s[nominal] / s[i]).ln())
                .collect();
            if ratios.is_empty() {
                return Ok(0.0);
            }
            Ok(threshold_for_false_alarm_rate(&ratios, rate)?.max(0.0))
        })
        .collect()
}

/// Calibrates the detector on the nominal-observer statistics of healthy validation
/// trajectories (from [`ObserverBank::nominal_statistics`](crate::ObserverBank::nominal_statistics)
/// or [`Diagnosis::nominal`](crate::Diagnosis::nominal)).
pub fn calibrate(
    healthy: &[NominalStatistics],
    config: &CalibrationConfig,
) -> Result<Calibration, FilterError> {
    config.check()?;
    let mut windows = Vec::with_capacity(healthy.len());
    for (index, s) in healthy.iter().enumerate() {
        match s.max_window_rmse {
            Some(w) => windows.push(w),
            None => {
                return Err(FilterError::InvalidValue {
                    what: "max window RMSE (trajectory shorter than warm-up plus one window)",
                    index,
                    value: f64::NAN,
                });
            }
        }
    }
    let whole: Vec<f64> = healthy.iter().map(|s| s.trajectory_rmse).collect();
    let base: Vec<f64> = healthy.iter().map(|s| s.mean_squared_innovation).collect();
    let a = config.false_alarm_rate;
    let threshold = threshold_for_false_alarm_rate(&windows, a)? * config.safety_factor;
    let cusums: Option<Vec<f64>> = healthy.iter().map(|s| s.max_likelihood_cusum).collect();
    let likelihood_threshold = match cusums {
        Some(c) => Some(threshold_for_false_alarm_rate(&c, a)? * config.safety_factor),
        None => None,
    };
    let trajectory_threshold = threshold_for_false_alarm_rate(&whole, a)? * config.safety_factor;
    if let Some((index, &value)) = base.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(FilterError::InvalidValue {
            what: "mean squared innovation",
            index,
            value,
        });
    }
    Ok(Calibration {
        threshold,
        trajectory_threshold,
        likelihood_threshold,
        baseline: base.iter().sum::<f64>() / base.len() as f64,
        false_alarm_rate: a,
        trajectories: healthy.len(),
    })
}
