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
/// [`OffsetRestart::Movement`]: crate::OffsetRestart::Movement
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OffsetGate {
    /// The fault's offset magnitude range `[a, b]` in the input's unit (radians for joint
    /// commands), `0 ≤ a < b`.
    pub magnitude: [f64; 2],
    /// The largest weight of one movement's log Bayes factor, `> 0`.
    pub clip: f64,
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
        Ok(())
    }

    /// The clipped evidence of one movement whose offset ended at posterior `N(mean, variance)`
    /// from the prior `N(0, prior_variance)`: 0 when the movement carried no information.
    pub fn movement_term(&self, mean: f64, variance: f64, prior_variance: f64) -> f64 {
        let t = movement_log_bayes_factor(mean, variance, prior_variance, self.magnitude);
        t.clamp(-self.clip, self.clip)
    }
}

/// The unclipped log Bayes factor `t` of one movement (see [`OffsetGate`]); 0 when the data
/// carried no information on the offset (the posterior no narrower than the prior) or any input
/// is not finite.
pub fn movement_log_bayes_factor(
    mean: f64,
    variance: f64,
    prior_variance: f64,
    magnitude: [f64; 2],
) -> f64 {
    if !(mean.is_finite() && variance > 0.0 && prior_variance > 0.0) {
        return 0.0;
    }
    let precision = 1.0 / variance - 1.0 / prior_variance;
    // Less than a thousandth of the prior's precision: nothing was learnt.
    if precision.is_nan() || precision * prior_variance <= 1e-3 {
        return 0.0;
    }
    let s2 = 1.0 / precision;
    let s = s2.sqrt();
    let theta = mean * s2 / variance;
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
        };
        let (m, p) = posterior(0.0, 1e-6);
        assert_eq!(gate.movement_term(m, p, PRIOR), -3.0);
        let (m, p) = posterior(0.1, 1e-6);
        assert_eq!(gate.movement_term(m, p, PRIOR), 3.0);
        assert!(gate.check().is_ok());
        let bad = OffsetGate {
            magnitude: [0.2, 0.1],
            ..gate.clone()
        };
        assert!(bad.check().unwrap_err().to_string().contains("magnitude"));
        let bad = OffsetGate { clip: 0.0, ..gate };
        assert!(bad.check().unwrap_err().to_string().contains("clip"));
    }
}
