//! Fault detection on the nominal observer's residuals and the onset estimate.
//!
//! **Detection.** With `e_k = ‖y_k‖²` the nominal observer's squared innovation norm, the windowed
//! residual RMSE is `w_k = sqrt(mean(e_{k-W+1..=k}))`, defined once a full window of `W` steps
//! after the warm-up exists. The detection step `d` is the first `k` with `w_k > threshold`.
//!
//! **Onset estimate.** A one-sided CUSUM (Page 1954) run over `e_{warmup..=d}` with reference
//! `c = μ₀ + ρ (threshold² − μ₀)`: `g_j = max(0, g_{j-1} + e_j − c)`; the onset estimate is the
//! step after the last `j ≤ d` where `g_j = 0`, i.e. the start of the excursion that produced the
//! alarm (the maximum-likelihood change time of the CUSUM). `μ₀` is the healthy mean of `e`: the
//! configured `baseline` (from [`calibrate`](crate::calibrate())) when given, else the mean of `e`
//! over the steps before the detection window (`warmup..d+1-W`), else, when that range is empty,
//! the mean of the filter's own predicted innovation variance `tr S_k` over `warmup..=d`. `ρ`
//! (`cusum_reference`, default 0.5) places the reference halfway between the healthy level and
//! the alarm level, the classic CUSUM choice of "half the shift to detect".
//!
//! A fault that starts while it is invisible (a joint that sticks while standing still) is dated
//! from when its residual emerges: the estimate is then late, never much early.
//!
//! **Likelihood-ratio detection** (`statistic = "likelihood_ratio"`, for banks whose fault
//! observers run from the first step: the augmented ones). The nominal observer's residual
//! alone hides a stuck motor (its correction step follows the arm), and a healthy run whose
//! logger pauses or whose movement starts late looks faulty for a few seconds, so the evidence
//! is *comparative* and accumulated: for each fault observer `j`, with `ℓ` the innovation
//! log-likelihoods, `r_j = clip(ℓ_j − ℓ_nominal, −a, a)` and a one-sided CUSUM
//! `g_j = max(0, g_j + r_j − δ)` (`a` = `llr_clip`, `δ` = `llr_drift`). The alarm is the first
//! step where `max_j g_j > threshold`; the onset estimate is the step after the winning
//! observer's last `g_j = 0`. Clipping makes the statistic count steps rather than sum
//! log-likelihoods, which model mismatch inflates by orders of magnitude (with `a` small it is a
//! sign test: steps where the fault mode explains the data better minus steps where it explains
//! it worse); the threshold is in the same units and is calibrated the same way, on healthy twin
//! runs for a false-alarm rate.
//!
//! **End-of-trajectory criterion** (optional, the paper's own statistic): when the windowed
//! detector did not fire but the nominal RMSE over the whole trajectory exceeds
//! `trajectory_threshold`, the detection is placed at the last step and the same CUSUM runs with
//! the observed trajectory RMSE as the alarm level (see [`ResidualDetector::force_detection`]).

use serde::{Deserialize, Serialize};

use crate::error::FilterError;

/// The statistic that raises the alarm (see the module docs).
///
/// In TOML: `"window_rmse"` or `"likelihood_ratio"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DetectionStatistic {
    /// The nominal observer's windowed residual RMSE (the paper's residual test).
    #[default]
    WindowRmse,
    /// The largest clipped log-likelihood-ratio CUSUM of a fault observer against the nominal
    /// one; needs fault observers that run from the first step (augmented modes, or the onset
    /// observers of [`OnsetSource::LikelihoodChangePoint`](crate::OnsetSource)).
    LikelihoodRatio,
    /// The paper's test: the nominal observer's residual RMSE over the whole trajectory, compared
    /// with `threshold` at the end of the trajectory (the detection is placed at the last step).
    TrajectoryRmse,
}

/// Settings of the bank's detector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectionConfig {
    /// The statistic compared with `threshold` (default: `"window_rmse"`).
    pub statistic: DetectionStatistic,
    /// Alarm level of `statistic` (an RMSE for the windowed residual, a CUSUM value for the
    /// likelihood ratio); `None` disables detection — calibrate it on healthy twin trajectories
    /// with [`calibrate`](crate::calibrate()) (default: absent).
    pub threshold: Option<f64>,
    /// Window length `W` in steps (default: `25`).
    pub window: usize,
    /// Steps at the start left out of the windows and the CUSUM (initial transient)
    /// (default: `0`).
    pub warmup: usize,
    /// Healthy mean `μ₀` of `‖y‖²` for the onset estimate; `None` estimates it from the trajectory
    /// (default: absent).
    pub baseline: Option<f64>,
    /// CUSUM reference `ρ` in `c = μ₀ + ρ (threshold² − μ₀)`, in `(0, 1]` (default: `0.5`).
    pub cusum_reference: f64,
    /// Also declare a fault at the end of a trajectory whose whole-trajectory nominal RMSE (the
    /// paper's statistic) exceeds this, when the windowed detector did not fire (default: absent).
    pub trajectory_threshold: Option<f64>,
    /// Clip `a` of the per-step log-likelihood ratios of the likelihood-ratio statistic, > 0
    /// (default: `0.1`).
    pub llr_clip: f64,
    /// Drift `δ` subtracted from each clipped ratio, in `[0, llr_clip)` (default: `0.0`).
    pub llr_drift: f64,
}

impl Default for DetectionConfig {
    fn default() -> Self {
        DetectionConfig {
            threshold: None,
            window: 25,
            warmup: 0,
            baseline: None,
            cusum_reference: 0.5,
            trajectory_threshold: None,
            statistic: DetectionStatistic::WindowRmse,
            llr_clip: 0.1,
            llr_drift: 0.0,
        }
    }
}

fn positive(field: &str, v: Option<f64>) -> Result<(), FilterError> {
    match v {
        Some(t) if !(t.is_finite() && t > 0.0) => Err(FilterError::config(
            field,
            format!("must be finite and > 0, got {t}"),
        )),
        _ => Ok(()),
    }
}

impl DetectionConfig {
    /// Validates the settings; errors name the field.
    pub fn check(&self) -> Result<(), FilterError> {
        positive("threshold", self.threshold)?;
        positive("trajectory_threshold", self.trajectory_threshold)?;
        if let Some(b) = self.baseline
            && !(b.is_finite() && b >= 0.0)
        {
            return Err(FilterError::config(
                "baseline",
                format!("must be finite and ≥ 0, got {b}"),
            ));
        }
        if self.window == 0 {
            return Err(FilterError::config("window", "must be at least 1 step"));
        }
        let r = self.cusum_reference;
        if !(r > 0.0 && r <= 1.0) {
            return Err(FilterError::config(
                "cusum_reference",
                format!("must be in (0, 1], got {r}"),
            ));
        }
        let a = self.llr_clip;
        if !(a.is_finite() && a > 0.0) {
            return Err(FilterError::config(
                "llr_clip",
                format!("must be finite and > 0, got {a}"),
            ));
        }
        let d = self.llr_drift;
        if !(d >= 0.0 && d < a) {
            return Err(FilterError::config(
                "llr_drift",
                format!("must be in [0, llr_clip = {a}), got {d}"),
            ));
        }
        Ok(())
    }
}

/// A detection: when, and from when the fault is estimated to act.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    /// Step at which the alarm was raised.
    pub step: usize,
    /// Estimated first faulty step (≤ `step`).
    pub onset_estimate: usize,
    /// The statistic that crossed the level (windowed RMSE, likelihood-ratio CUSUM, or
    /// trajectory RMSE at the end).
    pub statistic: f64,
    /// The healthy level `μ₀` the onset estimate used (the drift `δ` for the likelihood ratio).
    pub baseline: f64,
}

/// The streaming detector of the bank (see the module docs for the rules).
#[derive(Debug, Clone)]
pub struct ResidualDetector {
    cfg: DetectionConfig,
    e: Vec<f64>,
    tr_s: Vec<f64>,
    window_rmse: Option<f64>,
    max_window_rmse: Option<f64>,
    /// Per fault observer, its likelihood-ratio CUSUM and the last step it was 0 (`None`: not
    /// since the warm-up).
    llr: Vec<(f64, Option<usize>)>,
    max_llr: Option<f64>,
    /// The clipped ratios of every step after the warm-up, row-major (steps × observers), for
    /// the change point.
    clipped: Vec<f64>,
    detection: Option<Detection>,
}

impl ResidualDetector {
    /// A detector with validated settings.
    pub fn new(config: &DetectionConfig) -> Result<Self, FilterError> {
        config.check()?;
        Ok(ResidualDetector {
            cfg: config.clone(),
            e: Vec::new(),
            tr_s: Vec::new(),
            window_rmse: None,
            max_window_rmse: None,
            llr: Vec::new(),
            max_llr: None,
            clipped: Vec::new(),
            detection: None,
        })
    }

    /// Forgets the trajectory (keeps the buffers' capacity).
    pub fn reset(&mut self) {
        self.e.clear();
        self.tr_s.clear();
        self.window_rmse = None;
        self.max_window_rmse = None;
        self.llr.clear();
        self.max_llr = None;
        self.clipped.clear();
        self.detection = None;
    }

    /// Consumes step `k = len()`: its squared innovation norm and `tr S_k`. Returns the detection
    /// at the step where it happens (once per trajectory).
    pub fn push(&mut self, squared_norm: f64, trace_s: f64) -> Option<Detection> {
        let k = self.e.len();
        self.e.push(squared_norm);
        self.tr_s.push(trace_s);
        let w = self.cfg.window;
        if k + 1 < self.cfg.warmup + w {
            return None;
        }
        let sum: f64 = self.e[k + 1 - w..=k].iter().sum();
        let rmse = (sum / w as f64).sqrt();
        self.window_rmse = Some(rmse);
        self.max_window_rmse = Some(self.max_window_rmse.map_or(rmse, |m| m.max(rmse)));
        if self.detection.is_none()
            && self.cfg.statistic == DetectionStatistic::WindowRmse
            && let Some(t) = self.cfg.threshold
            && (rmse > t || rmse.is_nan())
        {
            let (onset, baseline) = self.onset_at(k, t);
            let det = Detection {
                step: k,
                onset_estimate: onset,
                statistic: rmse,
                baseline,
            };
            self.detection = Some(det);
            return Some(det);
        }
        None
    }

    /// Consumes the fault observers' log-likelihood ratios `ℓ_j − ℓ_nominal` of the step last
    /// [`push`](Self::push)ed, always in the same order (call it after `push`, every step).
    /// Returns the detection at the step where it happens when the statistic is the likelihood
    /// ratio. A ratio of `+inf` (the nominal observer failed) counts as `+a`, `-inf` as `-a`,
    /// NaN (both failed) as no evidence.
    pub fn push_likelihood_ratios(&mut self, ratios: &[f64]) -> Option<Detection> {
        let k = self.e.len().checked_sub(1)?;
        if self.llr.len() != ratios.len() {
            self.llr = vec![(0.0, None); ratios.len()];
        }
        if k < self.cfg.warmup {
            return None;
        }
        let (a, drift) = (self.cfg.llr_clip, self.cfg.llr_drift);
        let mut best: Option<(usize, f64)> = None;
        for (j, (&r, (g, last_zero))) in ratios.iter().zip(&mut self.llr).enumerate() {
            let r = if r.is_nan() { 0.0 } else { r.clamp(-a, a) };
            self.clipped.push(r);
            *g = (*g + r - drift).max(0.0);
            if *g == 0.0 {
                *last_zero = Some(k);
            }
            if best.is_none_or(|(_, b)| *g > b) {
                best = Some((j, *g));
            }
        }
        let (j, g) = best?;
        self.max_llr = Some(self.max_llr.map_or(g, |m| m.max(g)));
        if self.detection.is_none()
            && self.cfg.statistic == DetectionStatistic::LikelihoodRatio
            && let Some(t) = self.cfg.threshold
            && g > t
        {
            let onset = self.llr[j].1.map_or(self.cfg.warmup, |z| z + 1).min(k);
            let det = Detection {
                step: k,
                onset_estimate: onset,
                statistic: g,
                baseline: drift,
            };
            self.detection = Some(det);
            return Some(det);
        }
        None
    }

    /// Declares a detection at the last pushed step (the end-of-trajectory criterion: the
    /// trajectory RMSE `statistic` exceeded its threshold), unless one exists already; `None` when
    /// nothing was pushed. The onset's CUSUM takes `statistic` as the alarm level: the observed
    /// mean square lower-bounds the mean after the onset and lies above the threshold. For a
    /// fault whose residual grows, this estimate tends to be late rather than early, which is
    /// the safer side: an onset before the true one holds the stuck input at a stale value.
    pub fn force_detection(&mut self, statistic: f64) -> Option<Detection> {
        if self.detection.is_some() {
            return self.detection;
        }
        let d = self.e.len().checked_sub(1)?;
        let (onset, baseline) = self.onset_at(d, statistic);
        self.detection = Some(Detection {
            step: d,
            onset_estimate: onset,
            statistic,
            baseline,
        });
        self.detection
    }

    /// Declares a detection at the last pushed step with the given onset estimate (the paper's
    /// whole-trajectory test, decided at the end), unless one exists already; `None` when
    /// nothing was pushed.
    pub fn declare_at_end(&mut self, onset_estimate: usize, statistic: f64) -> Option<Detection> {
        if self.detection.is_some() {
            return self.detection;
        }
        let d = self.e.len().checked_sub(1)?;
        self.detection = Some(Detection {
            step: d,
            onset_estimate: onset_estimate.min(d),
            statistic,
            baseline: self.cfg.baseline.unwrap_or(f64::NAN),
        });
        self.detection
    }

    /// The maximum-likelihood change point of the clipped likelihood ratios over the steps
    /// pushed so far (see the module docs): `(observer, onset step, suffix sum)` with the largest
    /// suffix sum of `r − δ` (`δ` = `llr_drift`; ties: the earlier onset, then the lower
    /// observer); `None` without ratios after the warm-up.
    ///
    /// With `δ = 0` a step counts as evidence for the fault as soon as the fault observer
    /// explains it at all better, which a stuck observer does about half the time before a
    /// motor sticks while it barely moves: the suffix sum then keeps growing into the
    /// pre-fault steps and the estimate comes early. A drift `δ` between the ratios' level
    /// before and after the change (Hinkley 1971: the change point of a mean shift with known
    /// means takes the midpoint) makes those steps cost evidence instead.
    pub fn change_point(&self) -> Option<(usize, usize, f64)> {
        let mut best: Option<(usize, usize, f64)> = None;
        for j in 0..self.llr.len() {
            let Some((onset, sum)) = self.change_point_of(j) else {
                continue;
            };
            let better = match best {
                None => true,
                Some((_, bk, bs)) => sum > bs || (sum == bs && onset < bk),
            };
            if better {
                best = Some((j, onset, sum));
            }
        }
        best
    }

    /// The change point of fault observer `j` alone: `(onset step, suffix sum)` as in
    /// [`change_point`](Self::change_point) (ties: the earlier onset); `None` without ratios
    /// after the warm-up or for an unknown `j`.
    pub fn change_point_of(&self, j: usize) -> Option<(usize, f64)> {
        let j_count = self.llr.len();
        if j >= j_count || self.clipped.is_empty() {
            return None;
        }
        let rows = self.clipped.len() / j_count;
        let first = self.e.len() - rows;
        let mut best: Option<(usize, f64)> = None;
        let mut sum = 0.0;
        for row in (0..rows).rev() {
            sum += self.clipped[row * j_count + j] - self.cfg.llr_drift;
            if best.is_none_or(|(_, bs)| sum >= bs) {
                best = Some((row + first, sum));
            }
        }
        best
    }

    /// The CUSUM onset estimate for an alarm at step `d` against `level` (an RMSE), and the
    /// baseline `μ₀` used; `None` if step `d` was not pushed yet.
    pub fn onset(&self, d: usize, level: f64) -> Option<(usize, f64)> {
        (d < self.e.len()).then(|| self.onset_at(d, level))
    }

    fn onset_at(&self, d: usize, level: f64) -> (usize, f64) {
        let lo = self.cfg.warmup.min(d);
        let baseline = self.cfg.baseline.unwrap_or_else(|| {
            let hi = (d + 1).saturating_sub(self.cfg.window);
            if hi > lo {
                mean(&self.e[lo..hi])
            } else {
                mean(&self.tr_s[lo..=d])
            }
        });
        let c = baseline + self.cfg.cusum_reference * (level * level - baseline).max(0.0);
        let mut g = 0.0_f64;
        let mut last_zero = None;
        for j in lo..=d {
            g = (g + self.e[j] - c).max(0.0);
            if g == 0.0 {
                last_zero = Some(j);
            }
        }
        let onset = last_zero.map_or(lo, |j| j + 1).min(d);
        (onset, baseline)
    }

    /// Number of steps consumed.
    pub fn len(&self) -> usize {
        self.e.len()
    }
    /// Whether no step was consumed yet.
    pub fn is_empty(&self) -> bool {
        self.e.is_empty()
    }
    /// The windowed RMSE at the last step (`None` before the first full window).
    pub fn window_rmse(&self) -> Option<f64> {
        self.window_rmse
    }
    /// The largest windowed RMSE so far (what the window threshold is calibrated on).
    pub fn max_window_rmse(&self) -> Option<f64> {
        self.max_window_rmse
    }
    /// The current likelihood-ratio CUSUM of each fault observer (empty before the first ratios).
    pub fn likelihood_cusums(&self) -> impl Iterator<Item = f64> + '_ {
        self.llr.iter().map(|&(g, _)| g)
    }
    /// The largest likelihood-ratio CUSUM so far over the fault observers (what the
    /// likelihood-ratio threshold is calibrated on; `None` without ratios after the warm-up).
    pub fn max_likelihood_cusum(&self) -> Option<f64> {
        self.max_llr
    }
    /// The detection, if one happened.
    pub fn detection(&self) -> Option<Detection> {
        self.detection
    }
    /// The squared innovation norms consumed so far.
    pub fn squared_norms(&self) -> &[f64] {
        &self.e
    }
    /// The settings.
    pub fn config(&self) -> &DetectionConfig {
        &self.cfg
    }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic pseudo-random sequence in [0, 1) (no RNG dependency in unit tests).
    fn lcg(state: &mut u64) -> f64 {
        *state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (*state >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Onset errors (estimate − truth) over 50 seeds for e ~ Exp(1) plus `excess(k − 120)`.
    fn onset_errors(excess: impl Fn(f64) -> f64) -> Vec<i64> {
        let cfg = DetectionConfig {
            threshold: Some(1.6),
            baseline: Some(1.0),
            ..DetectionConfig::default()
        };
        let mut errors = Vec::new();
        for seed in 0..50u64 {
            let mut s = seed + 1;
            let mut det = ResidualDetector::new(&cfg).unwrap();
            let mut found = None;
            for k in 0..400usize {
                let noise = -(1.0 - lcg(&mut s)).ln();
                let fault = if k >= 120 {
                    excess((k - 120) as f64)
                } else {
                    0.0
                };
                if let Some(d) = det.push(noise + fault, 1.0) {
                    found = Some(d);
                }
            }
            let d = found.expect("the fault must be detected");
            assert!(d.step >= 120, "false alarm at {}", d.step);
            assert!(d.onset_estimate <= d.step);
            errors.push(d.onset_estimate as i64 - 120);
        }
        errors.sort();
        errors
    }

    #[test]
    fn onset_of_a_mean_shift_in_noise_is_found_within_a_few_steps() {
        // Healthy mean 1 (σ = 1), shifted by 1.5σ at step 120: median error 0, 90 % of the
        // estimates within ±5 steps, none further than 12.
        let e = onset_errors(|_| 1.5);
        let worst = e.iter().map(|v| v.abs()).max().unwrap();
        let ok = e[e.len() / 2] == 0 && e[2] >= -5 && e[47] <= 5 && worst <= 12;
        assert!(ok, "onset errors {e:?}");
    }

    #[test]
    fn onset_of_a_slow_ramp_lags_by_a_few_steps_only() {
        // A ramp of 0.15σ per step: below the noise for the first ~7 steps, so the estimate lags
        // a little; it must stay within 10 steps and have a median lag ≤ 7.
        let e = onset_errors(|t| 0.15 * t);
        let worst = e.iter().map(|v| v.abs()).max().unwrap();
        assert!(worst <= 10 && e[e.len() / 2] <= 7, "onset errors {e:?}");
    }

    #[test]
    fn window_statistic_and_warmup() {
        let cfg = DetectionConfig {
            threshold: Some(10.0),
            window: 4,
            warmup: 2,
            ..DetectionConfig::default()
        };
        let mut det = ResidualDetector::new(&cfg).unwrap();
        for e in [100.0, 100.0, 1.0, 4.0, 9.0] {
            assert!(det.push(e, 1.0).is_none());
            assert!(
                det.window_rmse().is_none(),
                "no full window after warm-up yet"
            );
        }
        assert!(det.push(16.0, 1.0).is_none());
        assert!((det.window_rmse().unwrap() - 7.5f64.sqrt()).abs() < 1e-15);
        let d = det.push(400.0, 1.0).unwrap();
        assert_eq!(d.step, 6);
        assert!((d.statistic - (429.0f64 / 4.0).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn likelihood_ratio_cusum_counts_clipped_evidence_and_dates_the_excursion() {
        let cfg = DetectionConfig {
            statistic: DetectionStatistic::LikelihoodRatio,
            threshold: Some(2.05),
            llr_clip: 0.1,
            ..DetectionConfig::default()
        };
        let mut det = ResidualDetector::new(&cfg).unwrap();
        // Observer 0 is always far worse (−1e6 counts as −0.1); observer 1 alternates ±1e3
        // (±0.1, no drift) until step 100, then is better by a huge margin, which counts as only
        // +0.1 per step: the CUSUM passes 2.05 at the 21st step (120), and its last zero before
        // that is step 99 (the step before the excursion started).
        let mut found = None;
        for k in 0..200usize {
            let r1 = match k {
                ..100 if k % 2 == 0 => 1e3,
                ..100 => -1e3,
                _ => f64::INFINITY,
            };
            det.push(1.0, 1.0);
            if let Some(d) = det.push_likelihood_ratios(&[-1e6, r1]) {
                assert!(found.is_none());
                found = Some(d);
            }
        }
        let d = found.expect("the excursion must be detected");
        assert_eq!((d.step, d.onset_estimate), (120, 100));
        assert!(
            (d.statistic - 2.1).abs() < 1e-9 && d.baseline == 0.0,
            "{d:?}"
        );
        // The healthy phase's CUSUM never exceeded one clipped step.
        let mut healthy = ResidualDetector::new(&cfg).unwrap();
        for k in 0..100usize {
            healthy.push(1.0, 1.0);
            let r = if k % 2 == 0 { 1e3 } else { -1e3 };
            assert!(healthy.push_likelihood_ratios(&[-1e6, r]).is_none());
        }
        assert!((healthy.max_likelihood_cusum().unwrap() - 0.1).abs() < 1e-12);
        // With the window statistic configured, the ratios are tracked but never alarm.
        let mut window = ResidualDetector::new(&DetectionConfig {
            statistic: DetectionStatistic::WindowRmse,
            ..cfg.clone()
        })
        .unwrap();
        for _ in 0..50 {
            window.push(1.0, 1.0);
            assert!(window.push_likelihood_ratios(&[f64::INFINITY]).is_none());
        }
        assert!((window.max_likelihood_cusum().unwrap() - 5.0).abs() < 1e-9);
        let bad = DetectionConfig {
            llr_drift: 0.1,
            ..cfg
        };
        assert!(
            matches!(bad.check(), Err(FilterError::InvalidConfig { field, .. }) if field == "llr_drift")
        );
    }

    #[test]
    fn config_errors_name_the_field() {
        let bad = DetectionConfig {
            window: 0,
            ..DetectionConfig::default()
        };
        match bad.check() {
            Err(FilterError::InvalidConfig { field, .. }) => assert_eq!(field, "window"),
            other => panic!("{other:?}"),
        }
        let bad = DetectionConfig {
            threshold: Some(-1.0),
            ..DetectionConfig::default()
        };
        assert!(
            matches!(bad.check(), Err(FilterError::InvalidConfig { field, .. }) if field == "threshold")
        );
    }

    #[test]
    fn change_point_is_the_largest_suffix_sum() {
        // Observer 1 explains the data better from step 120 on, observer 0 never; a warm-up of
        // 10 steps is left out.
        let cfg = DetectionConfig {
            warmup: 10,
            llr_clip: 1.0,
            ..DetectionConfig::default()
        };
        let mut det = ResidualDetector::new(&cfg).unwrap();
        assert_eq!(det.change_point(), None);
        let mut s = 7u64;
        for k in 0..300usize {
            det.push(1.0, 1.0);
            let noise = 0.2 * (lcg(&mut s) - 0.5);
            let r1 = if k >= 120 { 0.5 } else { -0.5 } + noise;
            det.push_likelihood_ratios(&[-0.3 + noise, r1]);
        }
        let (j, onset, sum) = det.change_point().unwrap();
        assert_eq!((j, onset), (1, 120));
        assert!(sum > 0.4 * 180.0, "{sum}");
        // Clipped ratios: one huge ratio counts as the clip, so it does not outweigh ten steps
        // of steady evidence later on.
        let mut det = ResidualDetector::new(&cfg).unwrap();
        for k in 0..50usize {
            det.push(1.0, 1.0);
            let r = match k {
                20 => 1e9,
                40.. => 0.5,
                _ => -0.1,
            };
            det.push_likelihood_ratios(&[r]);
        }
        let (j, onset, sum) = det.change_point().unwrap();
        assert_eq!((j, onset), (0, 40));
        assert!((sum - 5.0).abs() < 1e-12, "{sum}");
        // A declaration at the end carries the onset it is given.
        let d = det.declare_at_end(40, 2.0).unwrap();
        assert_eq!((d.step, d.onset_estimate, d.statistic), (49, 40, 2.0));
    }

    #[test]
    fn a_drift_keeps_the_change_point_off_undecided_steps() {
        // Before step 60 the fault observer explains two steps in three better (a motor that
        // barely moves before it sticks); from step 60 on, every step.
        let ratios = |k: usize| if k >= 60 || k % 3 != 2 { 0.1 } else { -0.1 };
        let run = |drift: f64| {
            let cfg = DetectionConfig {
                llr_clip: 0.1,
                llr_drift: drift,
                ..DetectionConfig::default()
            };
            let mut det = ResidualDetector::new(&cfg).unwrap();
            for k in 0..100usize {
                det.push(1.0, 1.0);
                det.push_likelihood_ratios(&[ratios(k)]);
            }
            det.change_point().unwrap()
        };
        // No drift: the suffix sum still grows before the change, the estimate is at the start.
        assert_eq!(run(0.0).1, 0);
        // The midpoint between the levels before (1/30) and after (0.1) dates it exactly.
        let (_, onset, sum) = run(0.5 * (0.1 / 3.0 + 0.1));
        assert_eq!(onset, 60);
        assert!((sum - 40.0 * (0.1 - 0.2 / 3.0)).abs() < 1e-9, "{sum}");
    }
}
