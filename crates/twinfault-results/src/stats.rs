//! Summary statistics with one documented convention each: the median and quantiles follow
//! NumPy (linear interpolation), standard deviations use `n − 1`, intervals are Wilson's.

/// The median with NumPy's convention: the middle value of the sorted sample, or the mean of the
/// two middle values for an even count; `None` for an empty sample. NaN sorts last.
pub fn median(values: &[f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

/// The `q` quantile (0 ≤ q ≤ 1) with NumPy's default (linear) convention: position
/// `q · (n − 1)` of the sorted sample, interpolated between its neighbours; so `quantile(v, 0.5)`
/// is [`median`]. `None` for an empty sample or a `q` outside [0, 1]. NaN sorts last.
pub fn quantile(values: &[f64], q: f64) -> Option<f64> {
    if values.is_empty() || !(0.0..=1.0).contains(&q) {
        return None;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let pos = q * (v.len() - 1) as f64;
    let (i, f) = (pos.floor() as usize, pos.fract());
    Some(if i + 1 < v.len() {
        v[i] * (1.0 - f) + v[i + 1] * f
    } else {
        v[i]
    })
}

/// The mean and its standard error (sample standard deviation with `n − 1`, over `√n`; 0 for
/// fewer than two values); `(NaN, NaN)` for an empty sample.
pub fn mean_and_se(values: &[f64]) -> (f64, f64) {
    let n = values.len();
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return (mean, 0.0);
    }
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    (mean, (var / n as f64).sqrt())
}

/// The mean and the sample standard deviation (`n − 1`; 0 for fewer than two values);
/// `(NaN, NaN)` for an empty sample.
pub fn mean_and_sd(values: &[f64]) -> (f64, f64) {
    let (mean, se) = mean_and_se(values);
    (mean, se * (values.len() as f64).sqrt())
}

/// Wilson score interval for `correct` successes out of `n` at 95 % (z = 1.96); `(0, 1)` for
/// `n = 0`.
pub fn wilson_interval(correct: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let z = 1.959_963_984_540_054_f64;
    let n_f = n as f64;
    let p = correct as f64 / n_f;
    let denom = 1.0 + z * z / n_f;
    let centre = (p + z * z / (2.0 * n_f)) / denom;
    let half = z * (p * (1.0 - p) / n_f + z * z / (4.0 * n_f * n_f)).sqrt() / denom;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_interval_matches_known_values() {
        // 47/50: the standard Wilson 95 % interval is (0.8378, 0.9794).
        let (lo, hi) = wilson_interval(47, 50);
        assert!(
            (lo - 0.8378).abs() < 1e-3 && (hi - 0.9794).abs() < 1e-3,
            "{lo} {hi}"
        );
        let (lo, hi) = wilson_interval(50, 50);
        assert!(
            (hi - 1.0).abs() < 1e-12 && (lo - 0.9287).abs() < 1e-3,
            "{lo}"
        );
        assert_eq!(wilson_interval(0, 0), (0.0, 1.0));
    }

    #[test]
    fn median_follows_numpy() {
        assert_eq!(median(&[]), None);
        assert_eq!(median(&[3.0]), Some(3.0));
        assert_eq!(median(&[4.0, 1.0, 3.0]), Some(3.0));
        // numpy.median([1, 2, 3, 10]) == 2.5
        assert_eq!(median(&[10.0, 1.0, 3.0, 2.0]), Some(2.5));
    }

    #[test]
    fn quantiles_follow_numpy() {
        let v = [10.0, 1.0, 3.0, 2.0];
        // numpy.quantile([1, 2, 3, 10], [0, 0.25, 0.5, 0.75, 1]) == [1, 1.75, 2.5, 4.75, 10]
        let q: Vec<f64> = [0.0, 0.25, 0.5, 0.75, 1.0]
            .iter()
            .map(|&q| quantile(&v, q).unwrap())
            .collect();
        assert_eq!(q, vec![1.0, 1.75, 2.5, 4.75, 10.0]);
        assert_eq!(quantile(&v, 0.5), median(&v));
        assert_eq!(quantile(&[], 0.5), None);
        assert_eq!(quantile(&v, 1.5), None);
    }

    #[test]
    fn mean_and_standard_error() {
        let (m, se) = mean_and_se(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(m, 2.5);
        // sd = sqrt(5/3), se = sd / 2
        assert!((se - (5.0f64 / 3.0).sqrt() / 2.0).abs() < 1e-15);
        assert_eq!(mean_and_se(&[7.0]), (7.0, 0.0));
        assert!(mean_and_se(&[]).0.is_nan());
        let (m, sd) = mean_and_sd(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(m, 2.5);
        assert!((sd - (5.0f64 / 3.0).sqrt()).abs() < 1e-15);
    }
}
