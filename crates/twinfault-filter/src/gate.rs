//! The movement gate of the offset observers: [`OffsetGate`] and the log Bayes factor of one
//! movement.

use serde::{Deserialize, Serialize};

use crate::error::FilterError;

/// The movement gate of the offset observers: does the offset an observer estimated in each
/// movement look like the steady-state-error fault, or like no offset at all?
///
/// An offset observer restarted at every movement ([`OffsetRestart::Movement`]) ends each
/// movement with a Gaussian posterior `N(μ, P)` of that movement's offset, from the prior
/// `N(0, σ²)` it restarted with (widened by its random walk). Dividing the prior out gives what
/// the movement's data say about the offset, `N(θ̂, s²)` with `1/s² = 1/P − 1/σ²` and
/// `θ̂ = μ s² / P`. The movement's evidence is the log Bayes factor of two hypotheses on that
/// offset: the fault's, an offset of random sign with magnitude uniform in `[a, b]` (the group's
/// generator draws one per movement), against none at all:
///
/// ```text
/// t = ln ½(b − a)⁻¹ ∫_a^b [N(θ̂; δ, s²) + N(θ̂; −δ, s²)] dδ − ln N(θ̂; 0, s²)
/// ```
///
/// Each movement's `t` is clipped to `±clip` and the clipped values are summed over the
/// movements: an observer passes the gate when the sum is positive. The fault is in every
/// movement, so most movements must show an offset nearer the fault's magnitude than zero; one
/// movement that an unmodelled error drives far off cannot carry a run, and a movement that
/// hardly moves the end effector (large `s`) says little either way. An offset observer that
/// fails the gate scores `+inf`: it cannot be the diagnosis.
///
/// A healthy servo does not end every movement exactly on its command either, and an offset
/// observer also absorbs what the other joints' end errors do to the end effector. With
/// `healthy_variance` (per input, fitted on healthy runs by [`fit_healthy_variance`]) the offset
/// a movement ends with is that healthy error `e ~ N(0, σ_h²)` under both hypotheses (plus the
/// fault's under the first): the same factor with `s²` widened to `s² + σ_h²`.
///
/// [`OffsetRestart::Movement`]: crate::OffsetRestart::Movement
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OffsetGate {
    /// The fault's offset magnitude range `[a, b]` in the input's unit (radians for joint
    /// commands), `0 ≤ a < b`.
    pub magnitude: [f64; 2],
    /// The largest weight of one movement's log Bayes factor, `> 0`.
    pub clip: f64,
    /// Per input (indexed like the model's inputs), the variance of a healthy servo's offset at
    /// the end of a movement as its offset observer sees it, in the input's unit squared (empty,
    /// or an input beyond its end: 0, the offset of a healthy servo is exactly 0).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub healthy_variance: Vec<f64>,
}

impl OffsetGate {
    /// Validates the settings; errors name the field.
    pub fn check(&self) -> Result<(), FilterError> {
        let [a, b] = self.magnitude;
        if !(a.is_finite() && b.is_finite() && 0.0 <= a && a < b) {
            return Err(FilterError::config(
                "augmented.offset_gate.magnitude",
                format!("must be [a, b] with 0 <= a < b, got [{a}, {b}]"),
            ));
        }
        if !(self.clip.is_finite() && self.clip > 0.0) {
            return Err(FilterError::config(
                "augmented.offset_gate.clip",
                format!("must be a positive number, got {}", self.clip),
            ));
        }
        if let Some(v) = self
            .healthy_variance
            .iter()
            .find(|v| !(v.is_finite() && **v >= 0.0))
        {
            return Err(FilterError::config(
                "augmented.offset_gate.healthy_variance",
                format!("must be variances (finite, >= 0), got {v}"),
            ));
        }
        Ok(())
    }

    /// The clipped evidence of one movement whose data say `N(θ̂, s²)` on the offset of `input`
    /// ([`movement_data`]).
    pub fn term(&self, data: MovementData, input: usize) -> f64 {
        let healthy = self.healthy_variance.get(input).copied().unwrap_or(0.0);
        let t = log_bayes_factor(data.offset, data.variance + healthy, self.magnitude);
        t.clamp(-self.clip, self.clip)
    }
}

/// What one movement's data say about its offset, the prior divided out: `N(offset, variance)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MovementData {
    /// `θ̂`.
    pub offset: f64,
    /// `s²`.
    pub variance: f64,
}

/// The data's `N(θ̂, s²)` of a movement whose offset ended at posterior `N(mean, variance)` from
/// the prior `N(0, prior_variance)` (see [`OffsetGate`]); `None` when the data carried no
/// information on the offset (the posterior no narrower than the prior) or any input is not
/// finite.
pub fn movement_data(mean: f64, variance: f64, prior_variance: f64) -> Option<MovementData> {
    if !(mean.is_finite() && variance > 0.0 && prior_variance > 0.0) {
        return None;
    }
    let precision = 1.0 / variance - 1.0 / prior_variance;
    // Less than a thousandth of the prior's precision: nothing was learnt.
    if precision.is_nan() || precision * prior_variance <= 1e-3 {
        return None;
    }
    let s2 = 1.0 / precision;
    let offset = mean * s2 / variance;
    (offset.is_finite() && s2.is_finite()).then_some(MovementData {
        offset,
        variance: s2,
    })
}

/// The data's `N(θ̂, s²)` of the part of a movement after a point where the offset's posterior
/// was `N(prior_mean, prior_variance)` (widened by the random walk since), when it ended at
/// posterior `N(mean, variance)`: `1/s² = 1/P − 1/σ²`, `θ̂ = s² (μ/P − μ₀/σ²)`; `None` as for
/// [`movement_data`].
pub fn movement_data_since(
    mean: f64,
    variance: f64,
    prior_mean: f64,
    prior_variance: f64,
) -> Option<MovementData> {
    if !prior_mean.is_finite() {
        return None;
    }
    let from_zero = movement_data(mean, variance, prior_variance)?;
    let s2 = from_zero.variance;
    let offset = s2 * (mean / variance - prior_mean / prior_variance);
    offset.is_finite().then_some(MovementData {
        offset,
        variance: s2,
    })
}

/// The unclipped log Bayes factor `t` of one movement (see [`OffsetGate`]) from its posterior;
/// 0 when the data carried no information on the offset ([`movement_data`]).
pub fn movement_log_bayes_factor(
    mean: f64,
    variance: f64,
    prior_variance: f64,
    magnitude: [f64; 2],
) -> f64 {
    movement_data(mean, variance, prior_variance)
        .map_or(0.0, |d| log_bayes_factor(d.offset, d.variance, magnitude))
}

/// The variance `σ_h² ≥ 0` of a healthy servo's offset from movements whose data say
/// `N(θ̂_m, s_m²)` on it, with `θ̂_m ~ N(0, s_m² + σ_h²)`: the value at which the median of the
/// standardized squares `θ̂_m² / (s_m² + σ_h²)` is the median of χ²₁ (0.4549), 0 when it is no
/// larger at `σ_h² = 0` (or there are no movements).
///
/// A median rather than the likelihood, because the movements of healthy twin runs have heavy
/// tails: a command that reaches the servo late, a logger pause or a fast ramp make one movement
/// in ten look like an offset 20–50 of its own standard errors off (measured on nine_class's
/// calibration split), which would inflate a Gaussian fit without bound; the median ignores
/// any minority of them.
pub fn fit_healthy_variance(movements: &[MovementData]) -> f64 {
    /// The median of the χ² distribution with one degree of freedom.
    const CHI2_1_MEDIAN: f64 = 0.454_936_423_119_572_8;
    let data: Vec<MovementData> = movements
        .iter()
        .copied()
        .filter(|d| d.offset.is_finite() && d.variance.is_finite() && d.variance > 0.0)
        .collect();
    if data.is_empty() {
        return 0.0;
    }
    let median = |v: f64| -> f64 {
        let mut z: Vec<f64> = data
            .iter()
            .map(|d| d.offset * d.offset / (d.variance + v))
            .collect();
        let mid = z.len() / 2;
        let (_, m, _) = z.select_nth_unstable_by(mid, f64::total_cmp);
        *m
    };
    if median(0.0) <= CHI2_1_MEDIAN {
        return 0.0;
    }
    // The median falls with σ_h²; at the largest θ̂² / CHI2_1_MEDIAN every square is below it.
    let (mut lo, mut hi) = (
        0.0,
        data.iter().map(|d| d.offset * d.offset).fold(0.0, f64::max) / CHI2_1_MEDIAN,
    );
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if median(mid) > CHI2_1_MEDIAN {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// The unclipped log Bayes factor of an offset whose data say `N(theta, s2)`.
fn log_bayes_factor(theta: f64, s2: f64, magnitude: [f64; 2]) -> f64 {
    if !(theta.is_finite() && s2.is_finite() && s2 > 0.0) {
        return 0.0;
    }
    let s = s2.sqrt();
    let [a, b] = magnitude;
    // ∫_a^b N(θ̂; ±δ, s²) dδ = Φ((±θ̂ − a)/s) − Φ((±θ̂ − b)/s).
    let plus = ln_phi_difference((theta - a) / s, (theta - b) / s);
    let minus = ln_phi_difference((-theta - a) / s, (-theta - b) / s);
    let ln_fault = ln_add(plus, minus) - (2.0 * (b - a)).ln();
    let ln_none = -0.5 * theta * theta / s2 - s.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln();
    let t = ln_fault - ln_none;
    if t.is_finite() { t } else { 0.0 }
}

/// `ln(e^x + e^y)`.
fn ln_add(x: f64, y: f64) -> f64 {
    let (hi, lo) = if x > y { (x, y) } else { (y, x) };
    if hi == f64::NEG_INFINITY {
        return hi;
    }
    hi + (lo - hi).exp().ln_1p()
}

/// `ln Φ(x)` of the standard normal distribution, accurate far into the lower tail.
fn ln_phi(x: f64) -> f64 {
    if x > -30.0 {
        (0.5 * libm::erfc(-x / std::f64::consts::SQRT_2)).ln()
    } else {
        // Mills' ratio: Φ(x) = φ(x)/|x| · (1 − 1/x² + 3/x⁴ − …).
        let x2 = x * x;
        -0.5 * x2 - (-x).ln() - 0.5 * (2.0 * std::f64::consts::PI).ln()
            + (1.0 - 1.0 / x2 + 3.0 / (x2 * x2)).ln()
    }
}

/// `ln(Φ(x) − Φ(y))` for `x > y` (`-inf` when `x ≤ y`), without cancellation in either tail.
fn ln_phi_difference(x: f64, y: f64) -> f64 {
    if x <= y {
        return f64::NEG_INFINITY;
    }
    if y >= 0.0 {
        // Φ(x) − Φ(y) = Φ(−y) − Φ(−x), both in the lower tail.
        let (hi, lo) = (ln_phi(-y), ln_phi(-x));
        hi + (-(lo - hi).exp()).ln_1p()
    } else if x <= 0.0 {
        let (hi, lo) = (ln_phi(x), ln_phi(y));
        hi + (-(lo - hi).exp()).ln_1p()
    } else {
        (1.0 - (ln_phi(y)).exp() - (ln_phi(-x)).exp()).ln()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The group's 10–50 servo units in radians.
    const FAULT: [f64; 2] = [0.0419, 0.2094];
    const PRIOR: f64 = 0.0181;

    /// The posterior of a movement whose data say `N(theta, s2)`, from the prior.
    fn posterior(theta: f64, s2: f64) -> (f64, f64) {
        let p = 1.0 / (1.0 / s2 + 1.0 / PRIOR);
        (theta * p / s2, p)
    }

    fn t(theta: f64, s2: f64) -> f64 {
        let (m, p) = posterior(theta, s2);
        movement_log_bayes_factor(m, p, PRIOR, FAULT)
    }

    #[test]
    fn an_offset_near_zero_is_no_fault_and_one_in_the_range_is() {
        let s2 = 0.005f64.powi(2);
        assert!(t(0.0, s2) < -20.0, "{}", t(0.0, s2));
        assert!(t(0.01, s2) < -10.0);
        assert!(t(0.1, s2) > 50.0, "{}", t(0.1, s2));
        // Symmetric in the sign.
        assert!((t(-0.1, s2) - t(0.1, s2)).abs() < 1e-9);
        assert!((t(-0.01, s2) - t(0.01, s2)).abs() < 1e-9);
        // Nearer a than 0 favours the fault, nearer 0 does not.
        assert!(t(0.025, s2) > 0.0 && t(0.017, s2) < 0.0);
    }

    /// Uninformative data (a large `s`) give a factor near 0; none at all gives exactly 0.
    #[test]
    fn a_movement_that_says_little_weighs_little() {
        let vague = t(0.03, 10.0);
        assert!(vague.abs() < 0.05, "{vague}");
        assert_eq!(movement_log_bayes_factor(0.0, PRIOR, PRIOR, FAULT), 0.0);
        assert_eq!(movement_log_bayes_factor(f64::NAN, 1e-4, PRIOR, FAULT), 0.0);
    }

    /// The data after a point where the posterior was `N(μ₀, σ²)`: Bayes' rule from that prior
    /// and data `N(θ̂, s²)` to the end posterior, then `movement_data_since` back to the data;
    /// from a zero mean it is `movement_data`.
    #[test]
    fn the_data_since_a_point_are_recovered_from_the_posteriors() {
        for (mu0, var0, theta, s2) in [(0.08, 0.004, -0.05, 1e-4), (-0.2, 1e-3, 0.1, 4e-4)] {
            let p = 1.0 / (1.0 / s2 + 1.0 / var0);
            let mean = p * (theta / s2 + mu0 / var0);
            let d = movement_data_since(mean, p, mu0, var0).unwrap();
            assert!((d.offset - theta).abs() < 1e-12, "{d:?}");
            assert!((d.variance / s2 - 1.0).abs() < 1e-9, "{d:?}");
        }
        let (m, p) = posterior(0.07, 1e-4);
        let since = movement_data_since(m, p, 0.0, PRIOR).unwrap();
        let from_zero = movement_data(m, p, PRIOR).unwrap();
        assert!((since.offset - from_zero.offset).abs() < 1e-15);
        assert_eq!(since.variance, from_zero.variance);
        // Nothing learnt since, or a mean that is not a number: no data.
        assert_eq!(movement_data_since(0.1, PRIOR, 0.1, PRIOR), None);
        assert_eq!(movement_data_since(m, p, f64::NAN, PRIOR), None);
    }

    /// Against direct numerical integration where no tail is involved.
    #[test]
    fn the_factor_matches_a_numerical_integral() {
        let (theta, s2) = (0.05, 0.02f64.powi(2));
        let s = s2.sqrt();
        let n = |x: f64| (-0.5 * x * x / s2).exp() / (s * (2.0 * std::f64::consts::PI).sqrt());
        let [a, b] = FAULT;
        let steps = 20_000;
        let h = (b - a) / steps as f64;
        let integral: f64 = (0..steps)
            .map(|i| {
                let d = a + (i as f64 + 0.5) * h;
                0.5 * (n(theta - d) + n(theta + d)) * h
            })
            .sum::<f64>()
            / (b - a);
        let expected = integral.ln() - n(theta).ln();
        assert!(
            (t(theta, s2) - expected).abs() < 1e-6,
            "{} {expected}",
            t(theta, s2)
        );
        // Far tails are computed (not the fallback 0 of a non-finite value) and ordered: an
        // offset of 0 known to 1e-6 lies 41 900 s below a, so t ≈ −a²/(2s²) ≈ −8.8e8.
        assert!(t(0.0, 1e-12) < -1e8 && t(0.0, 1e-12) < t(0.0, 1e-8));
        // Beyond the range an offset is still nearer the fault than none.
        assert!(t(1.0, 1e-8) > 0.0);
    }

    #[test]
    fn the_term_is_clipped_and_the_settings_checked() {
        let gate = OffsetGate {
            magnitude: FAULT,
            clip: 3.0,
            healthy_variance: Vec::new(),
        };
        let term = |theta: f64| {
            let (m, p) = posterior(theta, 1e-6);
            gate.term(movement_data(m, p, PRIOR).unwrap(), 0)
        };
        assert_eq!(term(0.0), -3.0);
        assert_eq!(term(0.1), 3.0);
        assert!(gate.check().is_ok());
        let bad = OffsetGate {
            magnitude: [0.2, 0.1],
            ..gate.clone()
        };
        assert!(bad.check().unwrap_err().to_string().contains("magnitude"));
        let bad = OffsetGate {
            clip: 0.0,
            ..gate.clone()
        };
        assert!(bad.check().unwrap_err().to_string().contains("clip"));
        let bad = OffsetGate {
            healthy_variance: vec![0.0, -1e-4],
            ..gate
        };
        assert!(
            bad.check()
                .unwrap_err()
                .to_string()
                .contains("healthy_variance")
        );
    }

    /// A healthy end error of the gate's spread is no fault; the same offset without the spread
    /// is, and an offset of the fault's size stays one.
    #[test]
    fn a_healthy_spread_widens_the_null() {
        let gate = OffsetGate {
            magnitude: FAULT,
            clip: 50.0,
            healthy_variance: vec![0.0, 0.02f64.powi(2)],
        };
        let data = MovementData {
            offset: 0.035,
            variance: 0.003f64.powi(2),
        };
        assert!(gate.term(data, 0) > 0.0, "{}", gate.term(data, 0));
        assert!(gate.term(data, 1) < 0.0, "{}", gate.term(data, 1));
        // Inputs past the list's end have no spread.
        assert_eq!(gate.term(data, 5), gate.term(data, 0));
        let fault = MovementData {
            offset: 0.15,
            ..data
        };
        assert!(gate.term(fault, 1) > 2.0, "{}", gate.term(fault, 1));
    }

    /// The fit recovers the spread of simulated healthy offsets, with or without a tenth of
    /// them far out, and gives 0 when the offsets scatter no more than their own uncertainty
    /// says.
    #[test]
    fn the_healthy_variance_fit_recovers_the_spread() {
        use rand::{RngExt, SeedableRng};
        use rand_distr::{Distribution, Normal};
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let sigma_h = 0.01;
        let data: Vec<MovementData> = (0..4000)
            .map(|_| {
                let s: f64 = rng.random_range(0.002..0.02);
                let e = Normal::new(0.0, (sigma_h * sigma_h + s * s).sqrt()).unwrap();
                MovementData {
                    offset: e.sample(&mut rng),
                    variance: s * s,
                }
            })
            .collect();
        let fitted = fit_healthy_variance(&data).sqrt();
        assert!((fitted - sigma_h).abs() < 0.001, "{fitted}");
        // One movement in ten 30 of its standard errors off moves it little: the median is then
        // the others' 56 % quantile, about 25 % more variance (measured 0.0126), where a fit of
        // the mean square would give about 0.1.
        let mut outlying = data.clone();
        for d in outlying.iter_mut().step_by(10) {
            d.offset = 30.0 * d.variance.sqrt();
        }
        let fitted = fit_healthy_variance(&outlying).sqrt();
        assert!((fitted - sigma_h).abs() < 0.004, "{fitted}");
        let tight: Vec<MovementData> = data
            .iter()
            .map(|d| MovementData {
                offset: d.offset * 0.1,
                variance: d.variance,
            })
            .collect();
        assert_eq!(fit_healthy_variance(&tight), 0.0);
        assert_eq!(fit_healthy_variance(&[]), 0.0);
    }
}
