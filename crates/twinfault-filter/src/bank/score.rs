//! [`ScoreConfig`]: the statistic the observers are compared by (the whole-trajectory RMSE, or
//! a trimmed mean over windows) and its computation from an observer's squared innovation norms.

use serde::{Deserialize, Serialize};

use crate::error::FilterError;

/// The statistic the observers are compared by.
///
/// The innovations are cut into consecutive windows of `window` steps; the score of an observer
/// is `sqrt(mean ‖y‖²)` over the windows that remain after dropping the `trim_fraction` of its
/// windows with the largest mean. With `trim_fraction = 0` it is the paper's RMSE over the whole
/// trajectory. Trimming makes the comparison robust to short stretches where every mode is wrong
/// (a command logged late, a sensor dropout), while a stuck motor, which persists from its onset
/// to the end, still separates the modes over most windows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScoreConfig {
    /// Window length in steps (default: `25`).
    pub window: usize,
    /// Fraction of each observer's worst windows left out, in `[0, 0.9]` (default: `0.0`).
    pub trim_fraction: f64,
}

impl Default for ScoreConfig {
    fn default() -> Self {
        ScoreConfig {
            window: 25,
            trim_fraction: 0.0,
        }
    }
}

impl ScoreConfig {
    /// Validates the settings; errors name the field.
    pub fn check(&self) -> Result<(), FilterError> {
        if self.window == 0 {
            return Err(FilterError::config(
                "score.window",
                "must be at least 1 step",
            ));
        }
        let t = self.trim_fraction;
        if !(0.0..=0.9).contains(&t) {
            return Err(FilterError::config(
                "score.trim_fraction",
                format!("must be in [0, 0.9], got {t}"),
            ));
        }
        Ok(())
    }

    /// The score of one observer from its squared innovation norms.
    pub fn score(&self, squared_norms: &[f64]) -> f64 {
        if squared_norms.is_empty() {
            return f64::NAN;
        }
        if self.trim_fraction == 0.0 {
            return (squared_norms.iter().sum::<f64>() / squared_norms.len() as f64).sqrt();
        }
        self.trimmed(self.window_means(squared_norms))
    }

    /// The mean of `squared_norms` over each consecutive window of `window` steps (the last one
    /// may be shorter).
    pub fn window_means(&self, squared_norms: &[f64]) -> Vec<f64> {
        squared_norms
            .chunks(self.window.max(1))
            .map(|w| w.iter().sum::<f64>() / w.len() as f64)
            .collect()
    }

    /// The trimmed score from the window means.
    pub(super) fn trimmed(&self, mut means: Vec<f64>) -> f64 {
        if means.is_empty() {
            return f64::NAN;
        }
        // NaN or inf (a diverged observer) sorts last and is never trimmed away unless all are.
        means.sort_by(f64::total_cmp);
        let keep = ((means.len() as f64) * (1.0 - self.trim_fraction)).ceil() as usize;
        let kept = &means[..keep.clamp(1, means.len())];
        (kept.iter().sum::<f64>() / kept.len() as f64).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trimmed_score_drops_the_worst_windows() {
        let plain = ScoreConfig::default();
        let sq: Vec<f64> = (0..100)
            .map(|k| if (40..50).contains(&k) { 100.0 } else { 1.0 })
            .collect();
        // Plain RMSE: sqrt((90 + 1000) / 100).
        assert!((plain.score(&sq) - (10.9f64).sqrt()).abs() < 1e-12);
        // Windows of 10: one window has mean 100; trimming 10 % leaves the nine with mean 1.
        let trimmed = ScoreConfig {
            window: 10,
            trim_fraction: 0.1,
        };
        assert!((trimmed.score(&sq) - 1.0).abs() < 1e-12);
        // A persistent excess is not trimmed away.
        let persistent: Vec<f64> = (0..100).map(|k| if k >= 30 { 4.0 } else { 1.0 }).collect();
        assert!((trimmed.score(&persistent) - 3f64.sqrt()).abs() < 1e-12);
        assert!(
            ScoreConfig {
                window: 0,
                trim_fraction: 0.0
            }
            .check()
            .is_err()
        );
        assert!(
            ScoreConfig {
                window: 5,
                trim_fraction: 0.95
            }
            .check()
            .is_err()
        );
    }
}
