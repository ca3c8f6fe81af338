//! The detector replayed on a bank's records with another configuration
//! (`ObserverBank::rediagnose_with_detection`, `renominal_statistics`) against banks configured
//! so from the start, on the toy arm (see `toy_arm`).

mod common;
mod toy_arm;

use common::ServoArm;
use toy_arm::*;
use twinfault_filter::{
    BankConfig, DetectionStatistic, Diagnosis, FilterError, HoldValue, Mode, ObserverBank,
    OnsetProfile, OnsetSource,
};

/// The augmented bank (traced) and the paper's bank (plain stuck observers held from the
/// likelihood change point of hidden onset observers, with an onset profile), both on the
/// likelihood-ratio statistic.
fn banks() -> Vec<BankConfig> {
    let mut augmented = base_config(BankConfig::augmented_modes(3), estimate_hold());
    augmented.detection.statistic = DetectionStatistic::LikelihoodRatio;
    augmented.trace = true;
    let mut paper = base_config(BankConfig::standard_modes(3), vec![HoldValue::Command; 3]);
    paper.onset = OnsetSource::LikelihoodChangePoint;
    paper.onset_profile = OnsetProfile { span: 10, step: 5 };
    paper.detection.statistic = DetectionStatistic::LikelihoodRatio;
    let mut mixed = augmented.clone();
    mixed.trace = false;
    mixed.modes = BankConfig::standard_modes(3);
    mixed
        .modes
        .extend((0..3).map(|input| Mode::StuckAugmented { input }));
    vec![augmented, paper, mixed]
}

/// Bit for bit the same diagnosis (traces hold `NaN`s, which compare unequal).
fn same(a: &Diagnosis, b: &Diagnosis) {
    assert_eq!(format!("{a:?}"), format!("{b:?}"));
}

#[test]
fn a_replayed_detector_gives_the_diagnosis_of_a_bank_configured_so() {
    for base in banks() {
        // Each clip with its own level, calibrated on healthy runs at 1 % false alarms.
        let configs: Vec<BankConfig> = [0.03, 0.1, 1.0]
            .iter()
            .map(|&clip| {
                let mut cfg = base.clone();
                cfg.detection.llr_clip = clip;
                calibrate_on_healthy(&cfg)
                    .apply(&mut cfg.detection)
                    .unwrap();
                cfg
            })
            .collect();
        assert!(
            configs
                .windows(2)
                .all(|w| w[0].detection.threshold != w[1].detection.threshold),
            "the clips share a level"
        );
        let mut replayed = ObserverBank::new(ServoArm::new(true), &configs[0]).unwrap();
        let mut fresh: Vec<ObserverBank<ServoArm>> = configs
            .iter()
            .map(|c| ObserverBank::new(ServoArm::new(true), c).unwrap())
            .collect();
        let mut differ = 0;
        for t in fixture().test.iter().step_by(3) {
            let first = replayed.diagnose(&t.x0, &t.u, &t.z).unwrap();
            same(&first, &fresh[0].diagnose(&t.x0, &t.u, &t.z).unwrap());
            // Every clip in turn, then the first again: each replay as its own bank gives it.
            for (c, bank) in configs.iter().zip(&mut fresh).skip(1).chain([(
                &configs[0],
                &mut ObserverBank::new(ServoArm::new(true), &configs[0]).unwrap(),
            )]) {
                let again = replayed
                    .rediagnose_with_detection(&c.detection, &t.u, &t.z)
                    .unwrap();
                let own = bank.diagnose(&t.x0, &t.u, &t.z).unwrap();
                same(&again, &own);
                differ += usize::from(again.detection_step != first.detection_step);
            }
            // The statistics the levels come from, replayed the same way.
            let stats = replayed.nominal_statistics(&t.x0, &t.u, &t.z).unwrap();
            assert_eq!(
                stats,
                fresh[0].nominal_statistics(&t.x0, &t.u, &t.z).unwrap()
            );
            for (c, bank) in configs.iter().zip(&mut fresh).skip(1) {
                assert_eq!(
                    replayed.renominal_statistics(&c.detection).unwrap(),
                    bank.nominal_statistics(&t.x0, &t.u, &t.z).unwrap()
                );
            }
        }
        assert!(
            differ > 0,
            "no clip moved a detection: the test shows nothing"
        );
    }
}

#[test]
fn a_replay_needs_the_records_it_replays() {
    let cfg = &banks()[0];
    let t = &fixture().test[30];
    let mut bank = ObserverBank::new(ServoArm::new(true), cfg).unwrap();
    // Nothing run yet.
    let err = bank
        .rediagnose_with_detection(&cfg.detection, &t.u, &t.z)
        .unwrap_err();
    assert!(matches!(err, FilterError::InvalidConfig { .. }), "{err}");
    // Statistics are not a diagnosis' records, nor the reverse.
    bank.nominal_statistics(&t.x0, &t.u, &t.z).unwrap();
    assert!(
        bank.rediagnose_with_detection(&cfg.detection, &t.u, &t.z)
            .is_err()
    );
    bank.diagnose(&t.x0, &t.u, &t.z).unwrap();
    assert!(bank.renominal_statistics(&cfg.detection).is_err());
    // Another trajectory's length, another statistic.
    let err = bank
        .rediagnose_with_detection(&cfg.detection, &t.u[1..], &t.z[1..])
        .unwrap_err();
    assert!(err.to_string().contains("299"), "{err}");
    let mut other = cfg.detection.clone();
    other.statistic = DetectionStatistic::WindowRmse;
    let err = bank
        .rediagnose_with_detection(&other, &t.u, &t.z)
        .unwrap_err();
    assert!(err.to_string().contains("statistic"), "{err}");
    // A bad clip is refused like a bad configuration.
    let mut bad = cfg.detection.clone();
    bad.llr_clip = -1.0;
    assert!(bank.rediagnose_with_detection(&bad, &t.u, &t.z).is_err());
}
