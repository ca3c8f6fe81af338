//! Configuration parsing and validation (errors name the field), user-data errors instead of
//! panics, and the threshold calibration's quantile rule.

mod common;

use common::{ServoArm, randn, rng};
use twinfault_filter::{
    BankConfig, CalibrationConfig, Covariance, DecisionRule, DetectionConfig, DetectionStatistic,
    EkfConfig, FilterError, HoldValue, Mode, NominalStatistics, ObserverBank, OnlineBank,
    calibrate, empirical_quantile, log_score_prices, priced_argmin, threshold_for_false_alarm_rate,
};

fn dims() -> twinfault_filter::ModelDims {
    twinfault_filter::ModelDims::of(&ServoArm::new(true))
}

fn field_of(r: Result<impl std::fmt::Debug, FilterError>) -> String {
    match r {
        Err(FilterError::InvalidConfig { field, .. }) => field,
        other => panic!("expected a configuration error, got {other:?}"),
    }
}

#[test]
fn default_config_round_trips_through_toml_and_checks() {
    let cfg = BankConfig::default();
    let text = toml::to_string(&cfg).unwrap();
    let back: BankConfig = toml::from_str(&text).unwrap();
    assert_eq!(back, cfg);
    assert!(cfg.check(dims()).is_ok());
    // An empty file is the default configuration.
    assert_eq!(toml::from_str::<BankConfig>("").unwrap(), cfg);
}

#[test]
fn a_full_toml_configuration_parses() {
    let text = r#"
        modes = ["nominal", { stuck = { input = 0 } }, { stuck_augmented = { input = 2 } }]
        hold_values = ["command", { estimate = 1 }, { estimate = 2 }]
        decision = "argmin_all"
        trace = true
        [ekf]
        process_noise = { diagonal = [1e-8, 1e-8, 2e-8] }
        measurement_noise = { full = [[2.5e-5, 0.0], [0.0, 2.5e-5]] }
        initial_covariance = { isotropic = 1e-4 }
        jacobian = { scheme = "central", relative_step = 1e-5, absolute_floor = 0.5, exact = false }
        [augmented]
        random_walk_variance = 1e-7
        [detection]
        threshold = 0.015
        window = 30
        warmup = 5
        cusum_reference = 0.4
        [isolation]
        margin = 0.2
        consecutive = 10
        [mmae]
        floor = 1e-5
        record_history = true
    "#;
    let cfg: BankConfig = toml::from_str(text).unwrap();
    let v = cfg.check(dims()).unwrap();
    assert_eq!(
        v.modes(),
        &[
            Mode::Nominal,
            Mode::Stuck { input: 0 },
            Mode::StuckAugmented { input: 2 }
        ]
    );
    assert_eq!(v.hold_values()[1], HoldValue::Estimate(1));
    assert_eq!(cfg.detection.window, 30);
    assert_eq!(cfg.ekf.jacobian.relative_step, Some(1e-5));
}

#[test]
fn unknown_fields_are_rejected_and_named() {
    for (text, name) in [
        ("tresh = 1.0", "tresh"),
        ("[detection]\nthreshhold = 0.1", "threshhold"),
        ("[ekf]\nprocess_nois = { isotropic = 1.0 }", "process_nois"),
        ("[ekf.jacobian]\nstep = 1e-6", "step"),
        ("[mmae]\nflor = 0.1", "flor"),
    ] {
        let err = toml::from_str::<BankConfig>(text).unwrap_err().to_string();
        assert!(err.contains(name), "{text}: {err}");
    }
}

#[test]
fn check_errors_name_the_field() {
    let d = dims();
    let with = |f: &dyn Fn(&mut BankConfig)| {
        let mut c = BankConfig::default();
        f(&mut c);
        field_of(c.check(d))
    };
    assert_eq!(
        with(&|c| c.ekf.measurement_noise = Covariance::Isotropic(0.0)),
        "ekf.measurement_noise"
    );
    assert_eq!(
        with(&|c| c.ekf.process_noise = Covariance::Diagonal(vec![1.0, 1.0])),
        "ekf.process_noise"
    );
    assert_eq!(
        with(&|c| c.ekf.initial_covariance = Covariance::Full(vec![
            vec![1.0, 2.0, 0.0],
            vec![2.0, 1.0, 0.0],
            vec![0.0, 0.0, 1.0]
        ])),
        "ekf.initial_covariance",
        "indefinite"
    );
    assert_eq!(
        with(&|c| c.ekf.process_noise = Covariance::Full(vec![
            vec![1.0, 0.5, 0.0],
            vec![0.0, 1.0, 0.0],
            vec![0.0, 0.0, 1.0]
        ])),
        "ekf.process_noise",
        "asymmetric"
    );
    assert_eq!(
        with(&|c| c.ekf.process_noise = Covariance::Isotropic(f64::NAN)),
        "ekf.process_noise"
    );
    assert_eq!(
        with(&|c| c.ekf.jacobian.relative_step = Some(0.0)),
        "ekf.jacobian.relative_step"
    );
    assert_eq!(
        with(&|c| c.ekf.jacobian.absolute_floor = -1.0),
        "ekf.jacobian.absolute_floor"
    );
    assert_eq!(with(&|c| c.detection.window = 0), "detection.window");
    assert_eq!(
        with(&|c| c.detection.threshold = Some(f64::INFINITY)),
        "detection.threshold"
    );
    assert_eq!(
        with(&|c| c.detection.cusum_reference = 0.0),
        "detection.cusum_reference"
    );
    assert_eq!(with(&|c| c.isolation.margin = 1.0), "isolation.margin");
    assert_eq!(
        with(&|c| c.isolation.consecutive = 0),
        "isolation.consecutive"
    );
    assert_eq!(with(&|c| c.mmae.floor = 0.5), "mmae.floor");
    assert_eq!(
        with(&|c| c.augmented.random_walk_variance = -1.0),
        "augmented.random_walk_variance"
    );
    assert_eq!(
        with(&|c| c.hold_values = vec![HoldValue::Command]),
        "hold_values"
    );
    assert_eq!(
        with(&|c| c.modes = vec![Mode::Nominal, Mode::Nominal]),
        "modes"
    );
    assert_eq!(
        with(&|c| c.modes = vec![
            Mode::Nominal,
            Mode::Stuck { input: 0 },
            Mode::Stuck { input: 0 }
        ]),
        "modes[2]"
    );
    // The message says what is wrong, too.
    let mut c = BankConfig::default();
    c.ekf.measurement_noise = Covariance::Diagonal(vec![1.0]);
    let msg = c.check(d).unwrap_err().to_string();
    assert!(
        msg.contains("ekf.measurement_noise") && msg.contains("the model needs 2"),
        "{msg}"
    );
    let ekf = EkfConfig {
        measurement_noise: Covariance::Isotropic(-1.0),
        ..EkfConfig::default()
    };
    assert_eq!(field_of(ekf.check(d)), "measurement_noise");
    assert_eq!(
        field_of(
            CalibrationConfig {
                false_alarm_rate: 1.5,
                ..CalibrationConfig::default()
            }
            .check()
        ),
        "false_alarm_rate"
    );
}

#[test]
fn bad_user_data_gives_errors_not_panics() {
    let mut bank = ObserverBank::new(ServoArm::new(true), &BankConfig::default()).unwrap();
    let x0 = [0.1, 0.2, 0.3];
    let u = vec![[0.0; 3]; 10];
    let z = vec![[1.0, 1.0]; 10];
    assert!(bank.diagnose(&x0, &u, &z).is_ok());
    assert!(matches!(
        bank.diagnose(&[0.0; 2], &u, &z),
        Err(FilterError::DimensionMismatch {
            expected: 3,
            found: 2,
            ..
        })
    ));
    assert!(matches!(
        bank.diagnose(&x0, &u[..9], &z),
        Err(FilterError::LengthMismatch {
            inputs: 9,
            measurements: 10
        })
    ));
    let short_u = vec![vec![0.0; 2]; 10];
    assert!(matches!(
        bank.diagnose(&x0, &short_u, &z),
        Err(FilterError::DimensionMismatch {
            expected: 3,
            found: 2,
            ..
        })
    ));
    let empty: Vec<[f64; 3]> = Vec::new();
    let empty_z: Vec<[f64; 2]> = Vec::new();
    assert!(matches!(
        bank.diagnose(&x0, &empty, &empty_z),
        Err(FilterError::Empty { .. })
    ));
    let mut bad_z = z.clone();
    bad_z[4][1] = f64::NAN;
    assert!(matches!(
        bank.diagnose(&x0, &u, &bad_z),
        Err(FilterError::InvalidValue { index: 1, .. })
    ));
    assert!(matches!(
        bank.diagnose_flat(&x0, &[0.0; 29], &[0.0; 20]),
        Err(FilterError::DimensionMismatch { .. })
    ));
    assert!(matches!(
        bank.diagnose_flat(&x0, &[0.0; 30], &[0.0; 18]),
        Err(FilterError::LengthMismatch {
            inputs: 10,
            measurements: 9
        })
    ));
    // Flat and nested inputs agree.
    let flat_u: Vec<f64> = u.iter().flatten().copied().collect();
    let flat_z: Vec<f64> = z.iter().flatten().copied().collect();
    assert_eq!(
        bank.diagnose_flat(&x0, &flat_u, &flat_z).unwrap(),
        bank.diagnose(&x0, &u, &z).unwrap()
    );
    let mut online = OnlineBank::new(ServoArm::new(true), &BankConfig::default()).unwrap();
    assert!(matches!(
        online.push(&[0.0; 3], &[0.0; 2]),
        Err(FilterError::NotStarted)
    ));
    online.start(&x0).unwrap();
    assert!(matches!(
        online.push(&[0.0; 4], &[0.0; 2]),
        Err(FilterError::DimensionMismatch { .. })
    ));
    assert!(matches!(online.finish(), Err(FilterError::Empty { .. })));
}

#[test]
fn quantile_follows_the_type_7_rule() {
    let v: Vec<f64> = (1..=100).map(f64::from).collect();
    assert!((empirical_quantile(&v, 0.99).unwrap() - 99.01).abs() < 1e-12);
    assert!((empirical_quantile(&v, 0.5).unwrap() - 50.5).abs() < 1e-12);
    assert_eq!(empirical_quantile(&v, 0.0).unwrap(), 1.0);
    assert_eq!(empirical_quantile(&v, 1.0).unwrap(), 100.0);
    // Order does not matter; NumPy's np.quantile([3,1,4,1,5,9,2,6], 0.9) = 6.9.
    let w = [3.0, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0, 6.0];
    assert!((empirical_quantile(&w, 0.9).unwrap() - 6.9).abs() < 1e-12);
    assert_eq!(empirical_quantile(&[4.2], 0.3).unwrap(), 4.2);
    assert!(matches!(
        empirical_quantile(&[], 0.5),
        Err(FilterError::Empty { .. })
    ));
    assert!(matches!(
        empirical_quantile(&[1.0, f64::NAN], 0.5),
        Err(FilterError::InvalidValue { index: 1, .. })
    ));
    assert!(empirical_quantile(&v, 1.5).is_err());
}

#[test]
fn calibrated_threshold_has_the_target_false_alarm_rate() {
    // Gaussian statistics: the 1 % threshold is the 0.99 normal quantile, 2.326.
    let mut g = rng(99);
    let healthy: Vec<f64> = (0..20_000).map(|_| randn(&mut g)).collect();
    let t = threshold_for_false_alarm_rate(&healthy, 0.01).unwrap();
    let above = healthy.iter().filter(|&&v| v > t).count();
    println!("threshold {t:.4}, {above} of {} above", healthy.len());
    assert!((t - 2.326).abs() < 0.06, "{t}");
    // At most ⌈α (n − 1)⌉ calibration values lie strictly above a type-7 quantile.
    assert!(above as f64 <= (0.01 * (healthy.len() - 1) as f64).ceil());
    // On fresh healthy values the false-alarm rate is close to 1 %.
    let fresh = (0..20_000).filter(|_| randn(&mut g) > t).count() as f64 / 20_000.0;
    println!("fresh false-alarm rate {fresh:.4}");
    assert!((fresh - 0.01).abs() < 0.003);
}

#[test]
fn prices_are_the_healthy_runs_quantile_of_each_fault_observers_log_win() {
    let modes = [
        Mode::Nominal,
        Mode::Stuck { input: 0 },
        Mode::OffsetAugmented { input: 0 },
    ];
    // 101 healthy runs: the stuck observer loses to the nominal one in every run, the offset
    // observer wins by a log ratio of 0, 0.01, …, 1.0 (one run unusable for it: a NaN score).
    let mut runs: Vec<[f64; 3]> = (0..=100)
        .map(|i| [1.0, 3.0, (-(i as f64) / 100.0).exp()])
        .collect();
    runs.push([1.0, 3.0, f64::NAN]);
    let healthy: Vec<&[f64]> = runs.iter().map(|r| &r[..]).collect();
    let prices = log_score_prices(&modes, &healthy, 0.01, |m| m.is_fault()).unwrap();
    assert_eq!(prices[..2], [0.0, 0.0], "never winning costs nothing");
    assert!((prices[2] - 0.99).abs() < 1e-12, "{prices:?}");
    // Only the observers asked for are priced.
    let offset_only = log_score_prices(&modes, &healthy, 0.01, |m| m.offset_input().is_some());
    assert_eq!(offset_only.unwrap(), prices);
    let none = log_score_prices(&modes, &healthy, 0.01, |_| false).unwrap();
    assert_eq!(none, [0.0; 3]);
    // A win by e^0.5 stays healthy once priced, one by e^2 does not; unpriced the offset
    // observer takes both.
    assert_eq!(
        priced_argmin(&[1.0, 3.0, (-0.5f64).exp()], &prices),
        Some(0)
    );
    assert_eq!(
        priced_argmin(&[1.0, 3.0, (-2.0f64).exp()], &prices),
        Some(2)
    );
    assert_eq!(priced_argmin(&[1.0, 3.0, (-0.5f64).exp()], &[]), Some(2));
    assert_eq!(
        priced_argmin(&[f64::NAN, 0.0, f64::INFINITY], &prices),
        None
    );
    // Without a nominal observer there is nothing to price against.
    assert!(log_score_prices(&modes[1..], &healthy, 0.01, |_| true).is_err());
    assert!(log_score_prices(&modes, &healthy, 1.5, |_| true).is_err());
}

#[test]
fn prices_are_checked_against_the_observers() {
    let d = dims();
    let with = |prices: Vec<f64>, decision: DecisionRule| {
        let c = BankConfig {
            prices,
            decision,
            ..BankConfig::default()
        };
        c.check(d).map(|_| ())
    };
    // The default bank has a nominal and one stuck observer per input.
    let n = 1 + d.input;
    assert!(with(vec![0.1; n], DecisionRule::PricedArgmin).is_ok());
    assert_eq!(
        field_of(with(vec![0.1; n + 1], DecisionRule::PricedArgmin)),
        "prices"
    );
    let mut negative = vec![0.1; n];
    negative[1] = -0.1;
    assert_eq!(
        field_of(with(negative, DecisionRule::ArgminAll)),
        "prices[1]"
    );
    assert_eq!(
        field_of(with(Vec::new(), DecisionRule::PricedArgmin)),
        "prices"
    );
}

#[test]
fn calibrate_combines_the_statistics() {
    let stats: Vec<NominalStatistics> = (0..101)
        .map(|i| NominalStatistics {
            max_window_rmse: Some(1.0 + i as f64 / 100.0),
            max_likelihood_cusum: Some(10.0 + i as f64),
            trajectory_rmse: 0.5 + i as f64 / 1000.0,
            mean_squared_innovation: 0.2,
        })
        .collect();
    let c = calibrate(
        &stats,
        &CalibrationConfig {
            false_alarm_rate: 0.05,
            safety_factor: 1.1,
        },
    )
    .unwrap();
    // Type-7 0.95 quantile of 1.00..=2.00 in steps of 0.01 is 1.95.
    assert!((c.threshold - 1.95 * 1.1).abs() < 1e-12, "{}", c.threshold);
    assert!((c.trajectory_threshold - 0.595 * 1.1).abs() < 1e-12);
    assert!((c.baseline - 0.2).abs() < 1e-15);
    assert_eq!(c.trajectories, 101);
    let mut det = DetectionConfig::default();
    c.apply(&mut det).unwrap();
    assert_eq!(
        (det.threshold, det.baseline),
        (Some(c.threshold), Some(c.baseline))
    );
    // The likelihood-ratio level: the 0.95 quantile of 10..=110 is 105.
    let level = c.likelihood_threshold.unwrap();
    assert!((level - 105.0 * 1.1).abs() < 1e-9, "{level}");
    det.statistic = DetectionStatistic::LikelihoodRatio;
    c.apply(&mut det).unwrap();
    assert_eq!(det.threshold, Some(level));
    // One trajectory without the statistic: no likelihood-ratio level, and applying it fails.
    let mut partial = stats.clone();
    partial[3].max_likelihood_cusum = None;
    let c = calibrate(&partial, &CalibrationConfig::default()).unwrap();
    assert_eq!(c.likelihood_threshold, None);
    assert!(matches!(
        c.apply(&mut det),
        Err(FilterError::InvalidConfig { field, .. }) if field == "detection.statistic"
    ));
    let mut short = stats.clone();
    short[7].max_window_rmse = None;
    assert!(matches!(
        calibrate(&short, &CalibrationConfig::default()),
        Err(FilterError::InvalidValue { index: 7, .. })
    ));
}
