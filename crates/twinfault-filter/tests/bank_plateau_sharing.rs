//! Stuck observers on commands that hold still: a plain stuck observer that holds the command
//! computes what the nominal one does while the command equals its held value, so the bank
//! starts it where the command first differs, and runs candidate onsets of the onset profile
//! that start there with the same held value only once. Both must change no bit: each
//! candidate's RMSE is checked against a stand-alone EKF holding the input from that candidate's
//! onset over the whole run, and the model's step count against the runs the bank may skip.

mod common;
mod toy_arm;

use common::ServoArm;
use toy_arm::*;
use twinfault_filter::{
    BankConfig, DetectionStatistic, HoldValue, ObserverBank, OnlineBank, OnsetProfile, OnsetSource,
    ProfiledModel,
};

const PROFILE: OnsetProfile = OnsetProfile { span: 8, step: 4 };

/// The paper's bank on the toy arm: an onset from the likelihood change point of three onset
/// observers, the stuck observers holding the last command before it.
fn paper_bank(profile: OnsetProfile) -> BankConfig {
    let mut cfg = base_config(BankConfig::standard_modes(3), vec![HoldValue::Command; 3]);
    cfg.onset = OnsetSource::LikelihoodChangePoint;
    cfg.detection.statistic = DetectionStatistic::TrajectoryRmse;
    cfg.onset_profile = profile;
    let cal = calibrate_on_healthy(&cfg);
    cal.apply(&mut cfg.detection).unwrap();
    cfg
}

fn runs() -> Vec<Trajectory> {
    (0..4)
        .flat_map(|class| {
            (0..6).map(move |i| {
                let stuck = (class > 0).then(|| class - 1);
                simulate_ramps(500 + (class * 100 + i) as u64, stuck)
            })
        })
        .collect()
}

/// Where an observer holding `input` from `onset` first computes something the nominal one does
/// not (the last step at the latest), and the value it holds.
fn first_difference(t: &Trajectory, input: usize, onset: usize) -> (usize, u64) {
    let hold = t.u[onset.saturating_sub(1)][input];
    let from = (onset..STEPS - 1)
        .find(|&k| t.u[k][input].to_bits() != hold.to_bits())
        .unwrap_or(STEPS - 1);
    (from, hold.to_bits())
}

#[test]
fn stuck_observers_start_where_the_command_leaves_their_held_value() {
    // Without a profile every stuck observer holds from the change point: its RMSE is a
    // stand-alone filter's, and the model steps each only from its first difference on.
    let cfg = paper_bank(OnsetProfile::default());
    let mut bank = ObserverBank::new(ProfiledModel::new(ServoArm::new(true)), &cfg).unwrap();
    let (mut expected, mut unshared, mut on_plateau) = (0u64, 0u64, 0);
    for t in &runs() {
        let d = bank.diagnose(&t.x0, &t.u, &t.z).unwrap();
        let onset = d.onset_estimate.unwrap_or(0);
        // The nominal observer and the three onset observers run through the whole trajectory.
        expected += 4 * STEPS as u64;
        unshared += 4 * STEPS as u64;
        assert_stuck_rmses_alone(&cfg, t, &d, onset);
        for input in 0..3 {
            let (from, _) = first_difference(t, input, onset);
            on_plateau += usize::from(from > onset);
            expected += (STEPS - from) as u64;
            unshared += (STEPS - onset) as u64;
        }
    }
    assert!(on_plateau > 5, "too few onsets on a plateau: {on_plateau}");
    let p = bank.model().profile();
    assert_eq!(p.jacobians, expected);
    assert!(p.jacobians < unshared);
}

#[test]
fn candidate_onsets_on_one_plateau_share_one_run() {
    let cfg = paper_bank(PROFILE);
    let unrefined = paper_bank(OnsetProfile::default());
    let mut bank = ObserverBank::new(ProfiledModel::new(ServoArm::new(true)), &cfg).unwrap();
    let mut plain = ObserverBank::new(ServoArm::new(true), &unrefined).unwrap();
    let offsets = PROFILE.offsets();
    let (mut expected, mut shared) = (0u64, 0);
    for t in &runs() {
        let d = bank.diagnose(&t.x0, &t.u, &t.z).unwrap();
        // The profile's centre: the change point of the same phase 1.
        let centre = plain
            .diagnose(&t.x0, &t.u, &t.z)
            .unwrap()
            .onset_estimate
            .unwrap_or(0);
        expected += 4 * STEPS as u64;
        for input in 0..3 {
            let mut runs: Vec<(usize, u64)> = Vec::new();
            assert_eq!(d.profile_rmse[input + 1].len(), offsets.len());
            for (&offset, &rmse) in offsets.iter().zip(&d.profile_rmse[input + 1]) {
                let onset = centre.saturating_add_signed(offset).min(STEPS - 1);
                let alone = held_rmse(&cfg, t, input, onset);
                assert_eq!(
                    alone.to_bits(),
                    rmse.to_bits(),
                    "stuck[{input}] from {onset} (offset {offset})"
                );
                let key = first_difference(t, input, onset);
                if runs.contains(&key) {
                    shared += 1;
                } else {
                    runs.push(key);
                    expected += (STEPS - key.0) as u64;
                }
            }
        }
    }
    assert!(shared > 10, "too few candidates shared a run: {shared}");
    assert_eq!(bank.model().profile().jacobians, expected);
}

#[test]
fn the_online_bank_starts_its_stuck_observers_late_as_the_batch_bank_does() {
    // Onsets from the detector's alarms: the online bank starts its stuck observers at the
    // alarm, through the step it has seen, and goes on with them step by step.
    let mut cfg = calibrated(base_config(
        BankConfig::standard_modes(3),
        vec![HoldValue::Command; 3],
    ));
    cfg.trace = true;
    let mut batch = ObserverBank::new(ServoArm::new(true), &cfg).unwrap();
    let mut online = OnlineBank::new(ServoArm::new(true), &cfg).unwrap();
    let (mut detected, mut on_plateau) = (0, 0);
    for t in &runs() {
        let d = batch.diagnose(&t.x0, &t.u, &t.z).unwrap();
        online.start(&t.x0).unwrap();
        for (u, z) in t.u.iter().zip(&t.z) {
            online.push(u, z).unwrap();
        }
        assert!(online.finish().unwrap() == d, "online and batch differ");
        let Some(onset) = d.onset_estimate else {
            continue;
        };
        detected += 1;
        assert_stuck_rmses_alone(&cfg, t, &d, onset);
        for input in 0..3 {
            on_plateau += usize::from(first_difference(t, input, onset).0 > onset);
        }
    }
    assert!(
        detected > 5 && on_plateau > 3,
        "{detected} alarms, {on_plateau} on a plateau"
    );
}
