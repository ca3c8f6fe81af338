//! The diagnosis bank on a toy arm (see `toy_arm`), its onset estimates and its models: the
//! likelihood-ratio detector and change points, batched and profiled transitions, and the stuck
//! observers against their own filter runs.

mod common;
mod toy_arm;

use common::ServoArm;
use nalgebra::DMatrix;
use toy_arm::*;
use twinfault_filter::{
    BankConfig, DetectionStatistic, Diagnosis, DynamicsModel, FilterError, HoldValue, Mode,
    ObserverBank, OnlineBank, OnsetChoice, OnsetProfile, OnsetSource, ProfiledModel,
    TransitionRequest,
};

#[test]
fn likelihood_ratio_detector_alarms_after_the_onset_and_dates_it() {
    // The augmented bank's comparative detector: calibrated on the same 200 healthy runs at 1 %
    // false alarms, it must raise at most 3 false alarms (healthy test runs, or faulty ones
    // before their onset), detect every fault that is visible early and date its onset within
    // 10 steps of the truth; online == batch.
    let mut cfg = base_config(BankConfig::augmented_modes(3), estimate_hold());
    cfg.detection.statistic = DetectionStatistic::LikelihoodRatio;
    let cal = calibrate_on_healthy(&cfg);
    let level = cal
        .likelihood_threshold
        .expect("augmented observers run from step 0");
    cal.apply(&mut cfg.detection).unwrap();
    assert_eq!(cfg.detection.threshold, Some(level));
    cfg.trace = true;
    println!(
        "likelihood-ratio threshold {level:.2} (clip {})",
        cfg.detection.llr_clip
    );
    let mut bank = ObserverBank::new(ServoArm::new(true), &cfg).unwrap();
    let mut online = OnlineBank::new(ServoArm::new(true), &cfg).unwrap();
    let (mut false_alarms, mut early_alarms, mut missed_visible) = (0, 0, 0);
    let (mut errors, mut delays) = (Vec::new(), Vec::new());
    for t in &fixture().test {
        let d = bank.diagnose(&t.x0, &t.u, &t.z).unwrap();
        online.start(&t.x0).unwrap();
        for (u, z) in t.u.iter().zip(&t.z) {
            online.push(u, z).unwrap();
        }
        assert_eq!(online.finish().unwrap(), d);
        match (t.stuck, d.detection_step) {
            (None, Some(_)) => false_alarms += 1,
            (None, None) => {}
            // An alarm before the onset is a false alarm too.
            (Some(_), Some(step)) if step < ONSET => early_alarms += 1,
            (Some(_), Some(step)) => {
                // The traced CUSUMs cross the level exactly at the alarm.
                let cusums = &d.trace.as_ref().unwrap().likelihood_cusums;
                assert!(cusums[0].is_empty() && cusums[1..].iter().all(|c| c.len() == STEPS));
                let top = |k: usize| cusums[1..].iter().map(|c| c[k]).fold(0.0, f64::max);
                assert!(top(step) > level && top(step - 1) <= level);
                let onset = d.onset_estimate.unwrap();
                assert!(onset <= step);
                if t.early_signal >= VISIBLE {
                    errors.push(onset as i64 - ONSET as i64);
                    delays.push(step - ONSET);
                }
            }
            (Some(_), None) => missed_visible += usize::from(t.early_signal >= VISIBLE),
        }
    }
    errors.sort();
    delays.sort();
    println!(
        "likelihood ratio: {false_alarms}/{PER_CLASS} healthy alarmed, {early_alarms} faulty \
         ones before the onset, {missed_visible} visible faults missed; onset errors {errors:?}; \
         delays median {:?}",
        delays.get(delays.len() / 2)
    );
    // 1 % per run over 25 healthy runs and the 75 faulty runs' first 50 of 300 steps.
    assert!(
        false_alarms + early_alarms <= 3,
        "{false_alarms} + {early_alarms} false alarms"
    );
    assert_eq!(missed_visible, 0);
    assert!(errors.len() >= 3 * PER_CLASS * 4 / 5);
    assert!(errors.iter().all(|e| (-10..=10).contains(e)), "{errors:?}");
    // A bank with plain stuck observers too: they start at the likelihood-ratio onset estimate,
    // online as in batch.
    let mut mixed = cfg.clone();
    mixed.modes = BankConfig::standard_modes(3);
    mixed
        .modes
        .extend((0..3).map(|input| Mode::StuckAugmented { input }));
    let mut bank = ObserverBank::new(ServoArm::new(true), &mixed).unwrap();
    let mut online = OnlineBank::new(ServoArm::new(true), &mixed).unwrap();
    for t in fixture().test.iter().skip(PER_CLASS).step_by(7) {
        let d = bank.diagnose(&t.x0, &t.u, &t.z).unwrap();
        online.start(&t.x0).unwrap();
        for (u, z) in t.u.iter().zip(&t.z) {
            online.push(u, z).unwrap();
        }
        assert_eq!(online.finish().unwrap(), d);
        if d.detected {
            assert!(d.hold_values[1..=3].iter().all(Option::is_some), "{d:?}");
        }
    }
    // The bank without augmented observers cannot use it.
    let mut standard = base_config(BankConfig::standard_modes(3), estimate_hold());
    standard.detection.statistic = DetectionStatistic::LikelihoodRatio;
    match ObserverBank::new(ServoArm::new(true), &standard) {
        Err(FilterError::InvalidConfig { field, .. }) => assert_eq!(field, "detection.statistic"),
        Err(e) => panic!("wrong error {e}"),
        Ok(_) => panic!("a likelihood-ratio detector needs fault observers from step 0"),
    }
    assert!(fixture().calibration.likelihood_threshold.is_none());
    assert!(
        fixture()
            .calibration
            .apply(&mut standard.detection)
            .is_err()
    );
}

/// [`ServoArm`] with a batched transition (one by one inside), counting the batches.
struct BatchedArm {
    inner: ServoArm,
    batches: usize,
}

impl DynamicsModel for BatchedArm {
    type Memory = ();
    fn state_dim(&self) -> usize {
        self.inner.state_dim()
    }
    fn input_dim(&self) -> usize {
        self.inner.input_dim()
    }
    fn measurement_dim(&self) -> usize {
        self.inner.measurement_dim()
    }
    fn initial_memory(&self) {}
    fn transition(&mut self, m: &(), x: &[f64], u: &[f64], x_next: &mut [f64]) {
        self.inner.transition(m, x, u, x_next)
    }
    fn transition_jacobian(
        &mut self,
        m: &(),
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
        dx: &mut DMatrix<f64>,
        du: Option<&mut DMatrix<f64>>,
    ) -> Option<()> {
        self.inner.transition_jacobian(m, x, u, x_next, dx, du)
    }
    fn transition_jacobian_batch(&mut self, requests: &mut [TransitionRequest<'_, ()>]) -> bool {
        self.batches += 1;
        for r in requests.iter_mut() {
            r.memory_next = self.inner.transition_jacobian(
                r.memory,
                r.x,
                r.u,
                r.x_next,
                r.dx,
                r.du.as_deref_mut(),
            );
        }
        true
    }
    fn measure(&self, x: &[f64], z: &mut [f64]) {
        self.inner.measure(x, z)
    }
    fn measure_jacobian(&self, x: &[f64], h: &mut DMatrix<f64>) -> bool {
        self.inner.measure_jacobian(x, h)
    }
}

#[test]
fn batched_transitions_change_no_bit_of_the_diagnosis() {
    // Plain stuck, augmented and offset observers together, traces and probability histories
    // on; batch and online banks, with a model that batches and one that does not.
    let mut modes = BankConfig::standard_modes(3);
    modes.extend((0..3).map(|input| Mode::StuckAugmented { input }));
    modes.push(Mode::OffsetAugmented { input: 1 });
    let mut cfg = calibrated(base_config(modes, estimate_hold()));
    cfg.trace = true;
    cfg.mmae.record_history = true;
    let mut plain = ObserverBank::new(ServoArm::new(true), &cfg).unwrap();
    let batched_arm = BatchedArm {
        inner: ServoArm::new(true),
        batches: 0,
    };
    let mut batched = ObserverBank::new(batched_arm, &cfg).unwrap();
    let mut online = OnlineBank::new(
        BatchedArm {
            inner: ServoArm::new(true),
            batches: 0,
        },
        &cfg,
    )
    .unwrap();
    for t in fixture().test.iter().step_by(5) {
        let a = plain.diagnose(&t.x0, &t.u, &t.z).unwrap();
        let b = batched.diagnose(&t.x0, &t.u, &t.z).unwrap();
        assert!(a == b, "batched and plain diagnoses differ");
        online.start(&t.x0).unwrap();
        for (u, z) in t.u.iter().zip(&t.z) {
            online.push(u, z).unwrap();
        }
        assert!(
            online.finish().unwrap() == a,
            "online batched diagnosis differs"
        );
    }
    assert!(batched.model().batches > 0, "the bank never batched");
}

#[test]
fn stuck_observers_equal_their_own_filter_run_from_the_start() {
    // The bank starts each stuck observer from the nominal observer's estimate at the onset
    // instead of recomputing the steps before it; a stand-alone EKF holding the input from the
    // onset, run over the whole trajectory, must give the same RMSE to the bit.
    let cfg = calibrated(base_config(BankConfig::standard_modes(3), Vec::new()));
    let mut bank = ObserverBank::new(ServoArm::new(true), &cfg).unwrap();
    let mut late_onsets = 0;
    for t in fixture().test.iter().step_by(3) {
        let d = bank.diagnose(&t.x0, &t.u, &t.z).unwrap();
        let onset = d.onset_estimate.unwrap_or(0);
        late_onsets += usize::from(onset > 0);
        assert_stuck_rmses_alone(&cfg, t, &d, onset);
        for input in 0..3 {
            assert_eq!(
                d.hold_values[input + 1],
                Some(t.u[onset.saturating_sub(1)][input])
            );
        }
    }
    assert!(
        late_onsets > 5,
        "too few onsets after step 0 to test the shared start"
    );
}

#[test]
fn profiled_model_counts_every_observer_step_and_changes_no_bit() {
    let cfg = calibrated(base_config(BankConfig::standard_modes(3), estimate_hold()));
    let mut plain = ObserverBank::new(ServoArm::new(true), &cfg).unwrap();
    let mut one_by_one = ObserverBank::new(ProfiledModel::new(ServoArm::new(true)), &cfg).unwrap();
    let batched_arm = BatchedArm {
        inner: ServoArm::new(true),
        batches: 0,
    };
    let mut batched = ObserverBank::new(ProfiledModel::new(batched_arm), &cfg).unwrap();
    let mut differences =
        ObserverBank::new(ProfiledModel::new(ServoArm::new(false)), &cfg).unwrap();
    // The nominal observer steps through the whole trajectory; each stuck observer takes over
    // from it at the onset estimate (step 0 when nothing was detected) and runs to the end.
    let observer_steps = |d: &Diagnosis| STEPS + 3 * (STEPS - d.onset_estimate.unwrap_or(0));
    let (mut expected, mut expected_fd, mut runs, mut healthy) = (0, 0, 0, 0);
    for t in fixture().test.iter().step_by(4) {
        let a = plain.diagnose(&t.x0, &t.u, &t.z).unwrap();
        assert_eq!(one_by_one.diagnose(&t.x0, &t.u, &t.z).unwrap(), a);
        assert_eq!(batched.diagnose(&t.x0, &t.u, &t.z).unwrap(), a);
        let fd = differences.diagnose(&t.x0, &t.u, &t.z).unwrap();
        expected += observer_steps(&a);
        expected_fd += observer_steps(&fd);
        runs += 1;
        healthy += usize::from(a.onset_estimate.is_none());
    }
    assert!(
        healthy > 0 && healthy < runs,
        "both kinds of runs are counted"
    );
    let p = one_by_one.model().profile();
    assert_eq!(
        (p.jacobians, p.transitions, p.batches),
        (expected as u64, 0, 0)
    );
    assert!(p.seconds > 0.0);
    let b = batched.model().profile();
    assert!(b.batches > 0 && b.batched_requests > b.batches, "{b:?}");
    assert_eq!(b.jacobian_steps(), p.jacobian_steps());
    // Forward differences: one transition at the estimate and one per state component.
    let f = differences.model().profile();
    assert_eq!((f.jacobians, f.transitions), (0, 4 * expected_fd as u64));
}

#[test]
fn paper_protocol_with_a_likelihood_change_point_onset() {
    // The paper's bank: the nominal RMSE over the whole run against its 1 % level, then the
    // stuck observer with the lowest RMSE, each holding its joint's last command before an
    // onset dated by the likelihood change point of hidden onset observers.
    let mut cfg = base_config(BankConfig::standard_modes(3), vec![HoldValue::Command; 3]);
    cfg.onset = OnsetSource::LikelihoodChangePoint;
    cfg.detection.statistic = DetectionStatistic::TrajectoryRmse;
    let cal = calibrate_on_healthy(&cfg);
    assert!(
        cal.likelihood_threshold.is_some(),
        "the onset observers feed the likelihood ratio"
    );
    cal.apply(&mut cfg.detection).unwrap();
    assert_eq!(cfg.detection.threshold, Some(cal.trajectory_threshold));
    let mut bank = ObserverBank::new(ServoArm::new(true), &cfg).unwrap();
    let plain = base_config(BankConfig::standard_modes(3), vec![HoldValue::Command; 3]);
    let mut nominal_only = ObserverBank::new(ServoArm::new(true), &plain).unwrap();
    let (mut correct, mut false_alarms) = (0, 0);
    let mut errors = Vec::new();
    let mut known_correct = 0;
    for t in &fixture().test {
        let d = bank.diagnose(&t.x0, &t.u, &t.z).unwrap();
        // The onset observers are in no reported vector.
        assert_eq!(d.modes, BankConfig::standard_modes(3));
        assert_eq!(
            (d.rmse.len(), d.score.len(), d.probabilities.len()),
            (4, 4, 4)
        );
        assert_eq!(d.window_means.len(), 4);
        // They change nothing of the nominal observer.
        let reference = nominal_only.diagnose(&t.x0, &t.u, &t.z).unwrap();
        assert_eq!(d.rmse[0].to_bits(), reference.rmse[0].to_bits());
        // Every run is dated, detected or not; a detection is made at the end.
        let onset = d.onset_estimate.expect("every run gets an onset");
        assert_eq!(d.detected, d.rmse[0] > cal.trajectory_threshold);
        if d.detected {
            assert_eq!(d.detection_step, Some(STEPS - 1));
        }
        let truth = truth_index(&d.modes, t.stuck);
        correct += usize::from(d.predicted == truth);
        match t.stuck {
            None => false_alarms += usize::from(d.detected),
            Some(j) => {
                if t.early_signal >= VISIBLE {
                    errors.push(onset as i64 - ONSET as i64);
                }
                // The stuck observers hold the last command before the onset.
                assert_eq!(d.hold_values[j + 1], Some(t.u[onset.max(1) - 1][j]));
            }
        }
        // With the true onset: the same detection, the holds at the command before it.
        let k = bank.diagnose_with_onset(&t.x0, &t.u, &t.z, ONSET).unwrap();
        assert_eq!(k.detected, d.detected);
        assert_eq!(k.onset_estimate, Some(ONSET));
        for j in 0..3 {
            assert_eq!(k.hold_values[j + 1], Some(t.u[ONSET - 1][j]));
        }
        known_correct += usize::from(k.predicted == truth);
    }
    errors.sort();
    let n = fixture().test.len();
    let within = errors.iter().filter(|e| e.abs() <= 10).count();
    println!(
        "paper protocol: {correct}/{n} (known onset {known_correct}/{n}), {false_alarms}/{PER_CLASS} \
         healthy alarmed; onset errors of visible faults {errors:?}"
    );
    assert!(false_alarms <= 2, "{false_alarms} false alarms");
    assert!(
        within * 5 >= errors.len() * 4,
        "{within}/{} within 10 steps",
        errors.len()
    );
    assert!(correct as f64 >= 0.85 * n as f64, "{correct}/{n}");
    assert!(
        known_correct as f64 >= 0.85 * n as f64,
        "{known_correct}/{n}"
    );
    // The online bank dates a fault at its alarm, so it refuses this onset.
    match OnlineBank::new(ServoArm::new(true), &cfg) {
        Err(FilterError::InvalidConfig { field, .. }) => assert_eq!(field, "onset"),
        Err(e) => panic!("wrong error {e}"),
        Ok(_) => panic!("the online bank cannot use a change point of the whole run"),
    }
    // A change point needs stuck observers to date.
    let mut none = cfg.clone();
    none.modes = BankConfig::augmented_modes(3);
    match ObserverBank::new(ServoArm::new(true), &none) {
        Err(FilterError::InvalidConfig { field, .. }) => assert_eq!(field, "onset"),
        Err(e) => panic!("wrong error {e}"),
        Ok(_) => panic!("no stuck observer to date"),
    }
}

/// The paper's bank with each stuck observer dated on its own (`source`) against the same bank
/// dated by `against`, over the test runs: (right decisions, runs whose holds differ, runs).
/// Asserts on every run that the nominal observer and the detection do not depend on the
/// onsets, and that the best stuck observer holds the last command before its own onset.
fn own_onsets_against(source: OnsetSource, against: OnsetSource) -> (usize, usize, usize) {
    let mut cfg = base_config(BankConfig::standard_modes(3), vec![HoldValue::Command; 3]);
    cfg.onset = source;
    cfg.detection.statistic = DetectionStatistic::TrajectoryRmse;
    let cal = calibrate_on_healthy(&cfg);
    cal.apply(&mut cfg.detection).unwrap();
    let mut bank = ObserverBank::new(ServoArm::new(true), &cfg).unwrap();
    let mut other_cfg = cfg.clone();
    other_cfg.onset = against;
    let mut other = ObserverBank::new(ServoArm::new(true), &other_cfg).unwrap();
    let (mut correct, mut differs) = (0, 0);
    for t in &fixture().test {
        let d = bank.diagnose(&t.x0, &t.u, &t.z).unwrap();
        let c = other.diagnose(&t.x0, &t.u, &t.z).unwrap();
        assert_eq!(d.rmse[0].to_bits(), c.rmse[0].to_bits());
        assert_eq!(d.detected, c.detected);
        let onset = d.onset_estimate.expect("every run gets an onset");
        let best = d.best_stuck.expect("stuck observers");
        assert_eq!(d.hold_values[best], Some(t.u[onset.max(1) - 1][best - 1]));
        differs += usize::from(d.hold_values != c.hold_values);
        correct += usize::from(d.predicted == truth_index(&d.modes, t.stuck));
    }
    (correct, differs, fixture().test.len())
}

#[test]
fn per_observer_onsets_date_each_hypothesis_on_its_own_evidence() {
    // Each stuck observer holds from its own motor's change point (the onset is estimated under
    // each hypothesis before they are compared), or the command, within that change point's
    // movement, closest to the stuck angle its motor's onset observer estimated.
    for (source, against) in [
        (
            OnsetSource::PerObserverChangePoint,
            OnsetSource::LikelihoodChangePoint,
        ),
        (
            OnsetSource::StuckAngleMatch,
            OnsetSource::PerObserverChangePoint,
        ),
    ] {
        let (correct, differs, n) = own_onsets_against(source, against);
        println!("{source:?}: {correct}/{n}, holds differ from {against:?} in {differs}");
        assert!(differs > 0, "{source:?} dates some hypotheses differently");
        assert!(
            correct as f64 >= 0.85 * n as f64,
            "{source:?}: {correct}/{n}"
        );
    }
}

#[test]
fn one_run_per_onset_source_gives_each_sources_own_diagnosis() {
    // The nominal and onset observers run once, the stuck observers once per source (and per
    // candidate onset of the profiles, shared between the profiles of one source): bit for bit
    // what a bank configured with each choice gives alone, in any order of the choices.
    let mut cfg = base_config(BankConfig::standard_modes(3), vec![HoldValue::Command; 3]);
    cfg.onset = OnsetSource::LikelihoodChangePoint;
    cfg.detection.statistic = DetectionStatistic::TrajectoryRmse;
    cfg.score.trim_fraction = 0.3;
    cfg.score.window = 10;
    let cal = calibrate_on_healthy(&cfg);
    cal.apply(&mut cfg.detection).unwrap();
    let off = OnsetProfile::default();
    let wide = OnsetProfile { span: 8, step: 4 };
    let choice = |source, profile| OnsetChoice { source, profile };
    let choices = [
        choice(OnsetSource::PerObserverChangePoint, off),
        choice(OnsetSource::LikelihoodChangePoint, off),
        choice(OnsetSource::StuckAngleMatch, off),
        choice(OnsetSource::LikelihoodChangePoint, wide),
        choice(
            OnsetSource::PerObserverChangePoint,
            OnsetProfile { span: 4, step: 4 },
        ),
        choice(
            OnsetSource::LikelihoodChangePoint,
            OnsetProfile { span: 4, step: 4 },
        ),
    ];
    let mut shared = ObserverBank::new(ServoArm::new(true), &cfg).unwrap();
    let alone_cfg = |c: &OnsetChoice| BankConfig {
        onset: c.source,
        onset_profile: c.profile,
        ..cfg.clone()
    };
    let mut alone: Vec<ObserverBank<ServoArm>> = choices
        .iter()
        .map(|c| ObserverBank::new(ServoArm::new(true), &alone_cfg(c)).unwrap())
        .collect();
    // The widest profile with another trim: its scores re-decided from the records.
    let retrimmed = BankConfig {
        score: twinfault_filter::ScoreConfig {
            window: 10,
            trim_fraction: 0.0,
        },
        ..alone_cfg(&choices[3])
    };
    let mut retrimmed = ObserverBank::new(ServoArm::new(true), &retrimmed).unwrap();
    let (mut differ, mut refined, mut moved) = (0, 0, 0);
    for t in fixture().test.iter().step_by(3) {
        let each = shared
            .diagnose_each_onset(&t.x0, &t.u, &t.z, &choices)
            .unwrap();
        assert_eq!(each.len(), choices.len());
        for (d, bank) in each.iter().zip(&mut alone) {
            assert_eq!(*d, bank.diagnose(&t.x0, &t.u, &t.z).unwrap());
        }
        differ += usize::from(each[0].hold_values != each[2].hold_values);
        // A profile contains the estimate itself: no stuck observer scores worse refined, and
        // each keeps one RMSE per candidate (5 for the widest).
        let (plain, wide_d) = (&each[1], &each[3]);
        for i in 1..4 {
            assert!(wide_d.score[i] <= plain.score[i], "{i}: {wide_d:?}");
            assert_eq!(wide_d.profile_rmse[i].len(), 5);
        }
        assert!(wide_d.profile_rmse[0].is_empty() && plain.profile_rmse.is_empty());
        refined += usize::from(wide_d.score != plain.score);
        moved += usize::from(wide_d.onset_estimate != plain.onset_estimate);
        let other = retrimmed.diagnose(&t.x0, &t.u, &t.z).unwrap();
        assert_eq!(
            wide_d.scores_with(&other_score()).unwrap(),
            other.score,
            "another trim picks its own best candidates"
        );
        // The bank itself keeps its configured choice.
        assert_eq!(shared.diagnose(&t.x0, &t.u, &t.z).unwrap(), each[1]);
    }
    assert!(differ > 0, "the sources give different holds");
    assert!(refined > 0 && moved > 0, "the profile never moved an onset");
    // Only change-point sources share their onset observers.
    let t = &fixture().test[0];
    let err = shared
        .diagnose_each_onset(&t.x0, &t.u, &t.z, &[choice(OnsetSource::EndOfRun, off)])
        .unwrap_err();
    assert!(matches!(err, FilterError::InvalidConfig { field, .. } if field == "onset"));
    // A profile needs a step, and the online bank cannot rerun its stuck observers.
    let bad = OnsetProfile { span: 4, step: 0 };
    let err = shared
        .diagnose_each_onset(
            &t.x0,
            &t.u,
            &t.z,
            &[choice(OnsetSource::LikelihoodChangePoint, bad)],
        )
        .unwrap_err();
    assert!(
        matches!(err, FilterError::InvalidConfig { field, .. } if field == "onset_profile.step")
    );
    let online = BankConfig {
        onset: OnsetSource::Detection,
        onset_profile: wide,
        ..cfg.clone()
    };
    assert!(OnlineBank::new(ServoArm::new(true), &online).is_err());
}

fn other_score() -> twinfault_filter::ScoreConfig {
    twinfault_filter::ScoreConfig {
        window: 10,
        trim_fraction: 0.0,
    }
}

#[test]
fn onset_profile_offsets_run_outward_from_the_estimate() {
    assert_eq!(OnsetProfile::default().offsets(), vec![0]);
    assert_eq!(
        OnsetProfile { span: 30, step: 15 }.offsets(),
        vec![0, -15, 15, -30, 30]
    );
    assert_eq!(
        OnsetProfile { span: 7, step: 3 }.offsets(),
        vec![0, -3, 3, -6, 6]
    );
}

#[test]
fn stuck_observers_that_estimate_their_held_value_find_the_stuck_angle() {
    // Held from a known onset 5 steps late, a plain stuck observer holds its last command there,
    // which the lagging servo had not reached; one that estimates its held value starts `θ`
    // there and must end close to the angle the joint froze at, be the nominal observer before
    // its onset bit for bit, and give online what it gives in batch.
    let late = ONSET + 5;
    let plain = calibrated(base_config(
        BankConfig::standard_modes(3),
        vec![HoldValue::Command; 3],
    ));
    let mut estimating = plain.clone();
    estimating.augmented.estimate_held_value = true;
    estimating.trace = true;
    let mut plain_bank = ObserverBank::new(ServoArm::new(true), &plain).unwrap();
    let mut bank = ObserverBank::new(ServoArm::new(true), &estimating).unwrap();
    let (mut plain_errors, mut errors) = (Vec::new(), Vec::new());
    let (mut plain_correct, mut correct, mut faulty) = (0, 0, 0);
    for t in fixture().test.iter().filter(|t| t.stuck.is_some()) {
        let (j, angle) = (t.stuck.unwrap(), t.stuck_angle.unwrap());
        let p = plain_bank
            .diagnose_with_onset(&t.x0, &t.u, &t.z, late)
            .unwrap();
        let d = bank.diagnose_with_onset(&t.x0, &t.u, &t.z, late).unwrap();
        let trace = d.trace.as_ref().unwrap();
        let observer = j + 1;
        assert_eq!(trace.state_dims[observer], 4);
        assert_eq!(
            trace.squared_norms[observer][..late],
            trace.squared_norms[0][..late]
        );
        // No `θ` before the onset; at it, the held value the plain observer holds.
        assert!(trace.state(observer, late - 1).unwrap()[3].is_nan());
        assert_eq!(d.hold_values[observer], p.hold_values[observer]);
        let theta = trace.state(observer, STEPS - 1).unwrap()[3];
        plain_errors.push((p.hold_values[observer].unwrap() - angle).abs());
        errors.push((theta - angle).abs());
        faulty += 1;
        plain_correct += usize::from(p.predicted == observer);
        correct += usize::from(d.predicted == observer);
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (plain_median, median_error) = (median(&mut plain_errors), median(&mut errors));
    println!(
        "held value from onset {late}: median error {plain_median:.4} rad held, \
         {median_error:.4} rad estimated; stuck runs right {plain_correct}/{faulty} held, \
         {correct}/{faulty} estimated"
    );
    assert!(
        median_error < 0.5 * plain_median,
        "{median_error} vs {plain_median}"
    );
    assert!(median_error < 0.02, "{median_error}");
    assert!(correct >= plain_correct, "{correct} vs {plain_correct}");
    // Online and with batched transitions, from the bank's own onset (the alarm), as in batch
    // (untraced: a trace's `NaN`s before the onset compare unequal).
    estimating.trace = false;
    let mut bank = ObserverBank::new(ServoArm::new(true), &estimating).unwrap();
    let mut online = OnlineBank::new(ServoArm::new(true), &estimating).unwrap();
    let batched_arm = BatchedArm {
        inner: ServoArm::new(true),
        batches: 0,
    };
    let mut batched = ObserverBank::new(batched_arm, &estimating).unwrap();
    let mut late_onsets = 0;
    for t in fixture().test.iter().step_by(5) {
        let d = bank.diagnose(&t.x0, &t.u, &t.z).unwrap();
        assert_eq!(batched.diagnose(&t.x0, &t.u, &t.z).unwrap(), d);
        late_onsets += usize::from(d.onset_estimate.is_some_and(|k| k > 0));
        online.start(&t.x0).unwrap();
        for (u, z) in t.u.iter().zip(&t.z) {
            online.push(u, z).unwrap();
        }
        assert_eq!(online.finish().unwrap(), d);
    }
    assert!(
        late_onsets > 5,
        "{late_onsets} runs with an onset after step 0"
    );
    assert!(batched.model().batches > 0, "the bank never batched");
    // Dated by their own motors' onset observers, with the likelihood-ratio detector: the
    // trace shows each stuck observer its onset observer's CUSUM.
    let mut dated = base_config(BankConfig::standard_modes(3), estimate_hold());
    dated.augmented.estimate_held_value = true;
    dated.onset = OnsetSource::PerObserverChangePoint;
    dated.detection.statistic = DetectionStatistic::LikelihoodRatio;
    calibrate_on_healthy(&dated)
        .apply(&mut dated.detection)
        .unwrap();
    dated.trace = true;
    let mut bank = ObserverBank::new(ServoArm::new(true), &dated).unwrap();
    let (mut right, mut faulty) = (0, 0);
    for t in fixture().test.iter().filter(|t| t.stuck.is_some()) {
        let d = bank.diagnose(&t.x0, &t.u, &t.z).unwrap();
        let cusums = &d.trace.as_ref().unwrap().likelihood_cusums;
        assert!(cusums[0].is_empty() && cusums[1..].iter().all(|c| c.len() == STEPS));
        right += usize::from(d.predicted == truth_index(&d.modes, t.stuck));
        faulty += 1;
    }
    println!("dated by their own onset observers: {right}/{faulty} stuck runs right");
    assert!(right as f64 >= 0.9 * faulty as f64, "{right}/{faulty}");
}
