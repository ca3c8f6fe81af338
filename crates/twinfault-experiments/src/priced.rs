//! A price for the offset observers' freedom. An offset observer contains the nominal model
//! (offset 0), so it hardly ever explains a run worse, and the lowest score over all observers
//! calls any unmodelled bias a steady-state error. The priced decision adds to each offset
//! observer's log score a price: the 99 % quantile, over the healthy twin calibration runs, of
//! the log ratio by which it beat the nominal observer there. On healthy twin runs an offset
//! observer then wins over the nominal one in at most 1 % of the runs, and a fault has to beat
//! the nominal observer by more than healthy runs do. The other observers carry no price.

use twinfault_filter::{Mode, log_score_prices, priced_argmin};

use crate::evaluate::BankVerdict;

/// The false-alarm level of the price, per offset observer, on healthy twin runs.
pub(crate) const FALSE_ALARM: f64 = 0.01;

/// Per observer of `modes`, its price: for an offset observer the `1 − FALSE_ALARM` quantile of
/// `ln(score_nominal / score_observer)` over the healthy runs' scores `healthy` (at least 0), 0
/// for the others ([`log_score_prices`]). `None` without an offset observer, a nominal one or a
/// healthy run.
pub(crate) fn offset_prices(modes: &[Mode], healthy: &[&[f64]]) -> Option<Vec<f64>> {
    if healthy.is_empty() || !modes.iter().any(|m| m.offset_input().is_some()) {
        return None;
    }
    log_score_prices(modes, healthy, FALSE_ALARM, |m| m.offset_input().is_some()).ok()
}

/// The prices of a bank from its verdicts on healthy runs (see [`offset_prices`]).
pub(crate) fn prices_from(healthy: &[BankVerdict]) -> Option<Vec<f64>> {
    let modes = &healthy.first()?.diagnosis.modes;
    let scores: Vec<&[f64]> = healthy.iter().map(|v| &v.diagnosis.score[..]).collect();
    offset_prices(modes, &scores)
}

/// `verdicts` decided again by [`priced_argmin`] (a verdict without a finite score stays).
pub(crate) fn priced(verdicts: &[BankVerdict], prices: &[f64]) -> Vec<BankVerdict> {
    verdicts
        .iter()
        .map(|v| {
            let mut v = v.clone();
            if let Some(i) = priced_argmin(&v.diagnosis.score, prices) {
                v.diagnosis.predicted = i;
            }
            v
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const MODES: [Mode; 3] = [
        Mode::Nominal,
        Mode::StuckAugmented { input: 0 },
        Mode::OffsetAugmented { input: 0 },
    ];

    /// On 100 healthy runs the offset observer beats nominal by ln ratios 0.00, 0.01, …, 0.99:
    /// its price is their 99 % quantile (0.9801); a run it beats by e^0.5 stays healthy once
    /// priced, one it beats by e^2 is still a steady-state error, and the stuck observer, which
    /// has no price, wins where it is best.
    #[test]
    fn the_price_keeps_healthy_runs_healthy_and_strong_faults_faulty() {
        let healthy: Vec<[f64; 3]> = (0..100)
            .map(|i| [1.0, 5.0, (-(i as f64) / 100.0).exp()])
            .collect();
        let scores: Vec<&[f64]> = healthy.iter().map(|s| &s[..]).collect();
        let prices = offset_prices(&MODES, &scores).unwrap();
        assert_eq!(prices[..2], [0.0, 0.0]);
        assert!((prices[2] - 0.9801).abs() < 1e-9, "{prices:?}");
        let decided: Vec<Option<usize>> = [
            [1.0, 5.0, (-0.5f64).exp()],
            [1.0, 5.0, (-2.0f64).exp()],
            [1.0, 0.1, (-2.0f64).exp()],
            [f64::INFINITY, f64::NAN, f64::INFINITY],
        ]
        .iter()
        .map(|s| priced_argmin(s, &prices))
        .collect();
        assert_eq!(decided, [Some(0), Some(2), Some(1), None]);
    }

    #[test]
    fn a_bank_without_offset_observers_has_no_price() {
        let modes = [Mode::Nominal, Mode::StuckAugmented { input: 0 }];
        assert_eq!(offset_prices(&modes, &[&[1.0, 2.0][..]]), None);
        assert_eq!(offset_prices(&MODES, &[]), None);
    }
}
