//! The physics-twin bank's diagnosis of a run does not depend on which runs the same model
//! ran before: rayon hands a bank (and its model) several trajectories, in an order that
//! changes from run to run, so any memory in the twin would make the results irreproducible.

use std::path::Path;

use twinfault_data::Trajectory;
use twinfault_experiments::ExperimentConfig;
use twinfault_experiments::evaluate::{BankInput, PhysicsInput, bank_modes};
use twinfault_experiments::models::PhysicsModel;
use twinfault_filter::{BankConfig, Covariance, HoldValue, ObserverBank};

#[test]
fn a_run_gets_the_same_bits_whatever_ran_before_it() {
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments/smoke.toml");
    let exp = ExperimentConfig::load(&config).unwrap();
    let m = exp.diagnosed();
    let data = twinfault_experiments::datasets::generate(&exp, &|| {});
    // A healthy run and a stuck one, cut short to keep the test quick.
    let runs: Vec<_> = [0u8, 1]
        .iter()
        .map(|&label| {
            let mut tr = data
                .trajectories
                .iter()
                .find(|t| t.label == label)
                .unwrap()
                .clone();
            let keep = 150;
            tr.t.truncate(keep);
            tr.cmd.truncate(keep * tr.n_joints);
            tr.pos.truncate(keep * tr.n_joints);
            tr.xyz.truncate(keep);
            tr
        })
        .collect();
    let model = PhysicsModel::new(&exp.robot, &exp.config.twin, m);
    let mut cfg = BankConfig {
        modes: bank_modes(m, false, false),
        hold_values: vec![HoldValue::Command; m],
        ..BankConfig::default()
    };
    cfg.ekf.process_noise = Covariance::Isotropic(1e-6);
    cfg.ekf.measurement_noise = Covariance::Isotropic(1e-6);
    // One bank (one model) diagnosing runs in turn, as a rayon worker does.
    let input = PhysicsInput { diagnosed: m };
    let rmse_bits = |bank: &mut ObserverBank<PhysicsModel>, tr: &Trajectory| {
        let x0 = input.initial_state(tr);
        let u: Vec<&[f64]> = (1..tr.steps()).map(|k| &tr.cmd_at(k)[..m]).collect();
        let z: Vec<&[f64]> = (1..tr.steps()).map(|k| &tr.xyz[k][..]).collect();
        let d = bank.diagnose(&x0, &u, &z).unwrap();
        d.rmse.iter().map(|r| r.to_bits()).collect::<Vec<u64>>()
    };
    let fresh = || ObserverBank::new(model.clone(), &cfg).unwrap();
    let alone = rmse_bits(&mut fresh(), &runs[1]);
    let mut bank = fresh();
    rmse_bits(&mut bank, &runs[0]);
    assert_eq!(rmse_bits(&mut bank, &runs[1]), alone, "after another run");
    // And the same bank again on the same run.
    assert_eq!(rmse_bits(&mut bank, &runs[1]), alone, "a second time");
}
