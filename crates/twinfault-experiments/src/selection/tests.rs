//! Tests of the selection: folds, grouping of grid points, margins, the simplest-candidate
//! rule and prices; `diagnosis` and `runs_with_labels` serve the halving's tests too.

use super::criterion::{clipped, judge};
use super::scoring::priced_scores;
use super::*;
use twinfault_filter::Mode;

pub(super) fn diagnosis(score: Vec<f64>) -> Diagnosis {
    let modes = vec![
        Mode::Nominal,
        Mode::Stuck { input: 0 },
        Mode::Stuck { input: 1 },
    ];
    let json = serde_json::json!({
        "modes": modes, "rmse": score, "score": score, "predicted": 0, "argmin": 0,
        "best_stuck": null, "best_augmented": null, "detected": false,
        "detection_step": null, "onset_estimate": null, "isolation_step": null,
        "isolated_mode": null, "probabilities": [0.4, 0.3, 0.3],
        "probability_history": null, "hold_values": [null, null, null],
        "diverged": [null, null, null],
        "nominal": { "max_window_rmse": 1.0, "max_likelihood_cusum": null,
                     "trajectory_rmse": score[0], "mean_squared_innovation": 1.0 },
        "steps": 10, "trace": null,
    });
    serde_json::from_value(json).unwrap()
}

#[test]
fn folds_are_stratified_round_robin() {
    let runs = runs_with_labels(&[0, 0, 1, 0, 1, 1, 0, 2]);
    let refs: Vec<&Trajectory> = runs.iter().collect();
    assert_eq!(stratified_folds(&refs, 2), vec![0, 1, 0, 0, 1, 0, 1, 0]);
}

pub(super) fn runs_with_labels(labels: &[u8]) -> Vec<Trajectory> {
    labels
        .iter()
        .enumerate()
        .map(|(i, &l)| Trajectory {
            id: i as u32,
            label: l,
            fault_motor: None,
            fault_onset_s: None,
            seed: 0,
            n_joints: 1,
            t: Vec::new(),
            cmd: Vec::new(),
            pos: Vec::new(),
            xyz: Vec::new(),
        })
        .collect()
}

#[test]
fn points_that_differ_only_in_a_change_point_onset_share_a_run() {
    let p = |q: f64, onset: Option<OnsetSource>| GridPoint {
        q_scale: q,
        q_xyz_scale: 1.0,
        change_point_drift: None,
        onset,
        onset_profile: None,
    };
    let (a, b) = (
        Some(OnsetSource::LikelihoodChangePoint),
        Some(OnsetSource::PerObserverChangePoint),
    );
    let wide = GridPoint {
        onset_profile: Some(OnsetProfile { span: 30, step: 15 }),
        ..p(1.0, a)
    };
    let grid = [
        p(1.0, a),
        p(2.0, a),
        p(1.0, b),
        p(2.0, b),
        p(1.0, None),
        p(1.0, None),
        wide,
    ];
    assert_eq!(
        run_groups(&grid),
        vec![vec![0, 2, 6], vec![1, 3], vec![4], vec![5]]
    );
}

#[test]
fn margins_of_both_protocols() {
    // Scores: nominal 2, stuck 0: 1, stuck 1: 4; labels 0 healthy, 1 and 2 the stuck motors.
    let d = diagnosis(vec![2.0, 1.0, 4.0]);
    let score = d.score.clone();
    let ln = f64::ln;
    // Lowest over all: stuck 0 wins by ln(2/1) over the nominal.
    let (m, ok, _) = judge(&d, &score, 1, 0, 2, Protocol::ArgminAll, None, 0.0);
    assert!((m - ln(2.0)).abs() < 1e-12 && ok);
    let (m, ok, _) = judge(&d, &score, 0, 0, 2, Protocol::ArgminAll, None, 0.0);
    assert!((m - ln(0.5)).abs() < 1e-12 && !ok);
    // Detect-then-isolate at level 1.5 with statistic 2 (the nominal RMSE): alarmed.
    let dti = Protocol::DetectThenIsolate;
    let (m, ok, alarmed) = judge(&d, &score, 0, 0, 2, dti, Some(2.0), 1.5);
    assert!(alarmed && !ok && (m + ln(2.0 / 1.5)).abs() < 1e-12);
    // A stuck-0 run: detected by ln(2/1.5), isolated by ln(4/1): the smaller counts.
    let (m, ok, _) = judge(&d, &score, 1, 0, 2, dti, Some(2.0), 1.5);
    assert!(ok && (m - ln(2.0 / 1.5)).abs() < 1e-12);
    // Below the level a faulty run is called healthy; margins are clipped at ±1.
    let (m, ok, alarmed) = judge(&d, &score, 2, 0, 2, dti, Some(2.0), 100.0);
    assert!(!alarmed && !ok && (m - ln(2.0 / 100.0)).abs() < 1e-12);
    assert_eq!(clipped(m, MARGIN_CLIP), -MARGIN_CLIP);
    assert_eq!(clipped(f64::NAN, 0.1), -0.1);
    // A statistic the bank could not compute raises the alarm.
    let (_, _, alarmed) = judge(&d, &score, 0, 0, 2, dti, Some(f64::NAN), 1.5);
    assert!(alarmed);
}

fn row(q_scale: f64, protocol: Protocol) -> SelectionRow {
    SelectionRow {
        bank: "b".into(),
        q_scale,
        q_xyz_scale: 1.0,
        trim_fraction: 0.0,
        change_point_drift: None,
        onset: None,
        onset_profile_span: None,
        protocol,
        statistic: None,
        criterion: f64::NAN,
        criterion_se: f64::NAN,
        correct: 0,
        n: 0,
        healthy_alarms: 0,
        healthy: 0,
        within_one_se: false,
        chosen: false,
        dropped: false,
    }
}

#[test]
fn the_clip_decides_between_confident_mistakes_and_narrow_right_answers() {
    // Candidate 0 is right on 8 of 10 runs by a factor of 20 and wrong on 2 by a factor of
    // 1.1; candidate 1 is right on every run by 1 %.
    let wide: Vec<f64> = (0..10)
        .map(|i| if i < 8 { 20f64.ln() } else { -(1.1f64.ln()) })
        .collect();
    let records = vec![
        (wide.clone(), wide.iter().map(|&v| v > 0.0).collect()),
        (vec![1.01f64.ln(); 10], vec![true; 10]),
    ];
    let rows = vec![row(1.0, Protocol::ArgminAll), row(1.0, Protocol::ArgminAll)];
    let all = |_: &usize| true;
    // A factor of e counts as certain: the confident candidate is best, the other more
    // than one SE below.
    assert_eq!(keep(&rows, &criteria(&records, 1.0, all)), 0);
    // A clip below both margins counts right decisions: the narrow candidate.
    assert_eq!(keep(&rows, &criteria(&records, 0.001, all)), 1);
    // Within one SE the simplest wins: the smaller factor, detect-then-isolate first.
    let rows = vec![
        row(1.0, Protocol::DetectThenIsolate),
        row(0.1, Protocol::ArgminAll),
    ];
    let flat = vec![
        (vec![0.5, 0.6], vec![true; 2]),
        (vec![0.55, 0.6], vec![true; 2]),
    ];
    assert_eq!(keep(&rows, &criteria(&flat, 1.0, all)), 0);
    // Only the runs taken count.
    let c = criteria(&flat, 1.0, |&i| i == 0);
    assert_eq!((c[0].0, c[1].0), (0.5, 0.55));
}

#[test]
fn the_priced_protocol_ranks_between_the_detector_and_the_plain_lowest_score() {
    let flat = vec![(vec![0.5, 0.6], vec![true; 2]); 3];
    let all = |_: &usize| true;
    // Alike criteria, the smaller factor on the plain lowest score: the priced one is
    // simpler, whatever its factor, and the detector simpler still.
    let rows = vec![
        row(0.1, Protocol::ArgminAll),
        row(1.0, Protocol::PricedArgmin),
        row(10.0, Protocol::PricedArgmin),
    ];
    assert_eq!(keep(&rows, &criteria(&flat, 1.0, all)), 1);
    let rows = vec![
        row(0.1, Protocol::PricedArgmin),
        row(1.0, Protocol::ArgminAll),
        row(10.0, Protocol::DetectThenIsolate),
    ];
    assert_eq!(keep(&rows, &criteria(&flat, 1.0, all)), 2);
}

#[test]
fn the_estimated_onset_alone_is_simpler_than_a_profile_around_it() {
    let flat = vec![(vec![0.5, 0.6], vec![true; 2]); 3];
    let all = |_: &usize| true;
    let with = |span: Option<usize>| SelectionRow {
        onset_profile_span: span,
        ..row(1.0, Protocol::PricedArgmin)
    };
    let rows = vec![with(Some(30)), with(Some(15)), with(None)];
    assert_eq!(keep(&rows, &criteria(&flat, 1.0, all)), 2);
    let rows = vec![with(Some(30)), with(Some(15))];
    assert_eq!(keep(&rows, &criteria(&flat, 1.0, all)), 1);
    // Far ahead, the wide profile is kept.
    let ahead = vec![
        (vec![0.9, 0.9], vec![true; 2]),
        (vec![0.5, 0.6], vec![true; 2]),
    ];
    assert_eq!(keep(&rows, &criteria(&ahead, 1.0, all)), 0);
}

#[test]
fn a_price_multiplies_the_score_and_can_turn_the_decision() {
    // Stuck 0 beats the nominal observer by ln(2/1.8) ≈ 0.105: under a price of 0.2 the
    // nominal observer wins, as the filter's own priced rule decides.
    let score = [2.0, 1.8, 4.0];
    let prices = [0.0, 0.2, 0.2];
    let priced = priced_scores(&score, &prices);
    assert_eq!(priced[0], 2.0);
    assert!((priced[1] - 1.8 * 0.2f64.exp()).abs() < 1e-12);
    let d = diagnosis(score.to_vec());
    let (m, ok, _) = judge(&d, &priced, 0, 0, 2, Protocol::PricedArgmin, None, 0.0);
    assert!(ok && (m - (priced[1] / 2.0).ln()).abs() < 1e-12);
    assert_eq!(twinfault_filter::priced_argmin(&score, &prices), Some(0));
    assert_eq!(twinfault_filter::priced_argmin(&score, &[0.0; 3]), Some(1));
}

/// The gate's healthy spread is fitted per offset observer's input on the healthy diagnoses
/// only, and every diagnosis is judged under the fitted gate.
#[test]
fn the_gates_healthy_spread_is_fitted_on_the_healthy_runs_only() {
    let modes = vec![
        Mode::Nominal,
        Mode::OffsetAugmented { input: 0 },
        Mode::OffsetAugmented { input: 1 },
    ];
    let with_movements = |offsets: [f64; 2]| {
        let mut d = diagnosis(vec![1.0, 1.0, 1.0]);
        d.modes.clone_from(&modes);
        let moves = |o: f64| {
            (0..40)
                .map(|k| MovementData {
                    offset: if k % 2 == 0 { o } else { -o },
                    variance: 1e-6,
                })
                .collect::<Vec<_>>()
        };
        d.offset_movements = vec![Vec::new(), moves(offsets[0]), moves(offsets[1])];
        d.offset_evidence = vec![None, Some(1.0), Some(1.0)];
        d
    };
    // Healthy runs: input 0 scatters by 0.01, input 1 by 0.03; the faulty run by 0.1.
    let mut diagnoses = vec![
        with_movements([0.01, 0.03]),
        with_movements([0.01, 0.03]),
        with_movements([0.1, 0.1]),
    ];
    let gate = OffsetGate {
        magnitude: [0.05, 0.2],
        clip: 5.0,
        healthy_variance: Vec::new(),
    };
    let fitted = fit_gate_spread(&gate, &mut diagnoses, |i| i < 2);
    assert_eq!(fitted.healthy_variance.len(), 2);
    // θ̂ = ±o exactly, s² = 1e-6: the median of o² / (s² + σ²) is χ²₁'s 0.4549 at
    // σ² = o² / 0.4549 − s².
    for (v, o) in fitted.healthy_variance.iter().zip([0.01f64, 0.03]) {
        let expected = o * o / 0.454_936_4 - 1e-6;
        assert!(
            (v - expected).abs() < 1e-9,
            "{v} for {o}: expected {expected}"
        );
    }
    assert_eq!((fitted.magnitude, fitted.clip), (gate.magnitude, gate.clip));
    for d in &diagnoses {
        assert_eq!(d.offset_evidence[0], None);
    }
    // The healthy runs' offsets are no fault under the fitted gate; the faulty run's still are.
    assert!(diagnoses[0].offset_evidence[1].unwrap() < 0.0);
    assert!(diagnoses[0].offset_evidence[2].unwrap() < 0.0);
    assert!(diagnoses[2].offset_evidence[1].unwrap() > 0.0);
    assert!(diagnoses[2].offset_evidence[2].unwrap() > 0.0);
}
