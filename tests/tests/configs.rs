//! Every `experiments/*.toml` loads and validates, and a corpus of malformed configurations is
//! refused with an error naming the file, the key and what is allowed.

use std::path::{Path, PathBuf};

use twinfault_experiments::ExperimentConfig;

fn experiments_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments")
}

#[test]
fn every_experiment_config_loads() {
    let mut count = 0;
    for entry in std::fs::read_dir(experiments_dir()).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let exp = ExperimentConfig::load(&path)
                .unwrap_or_else(|e| panic!("{}: {e:#?}", path.display()));
            assert!(!exp.conditions.is_empty());
            assert_eq!(exp.robot.dof(), 5);
            count += 1;
        }
    }
    assert!(
        count >= 4,
        "paper, nine_class, noise_sweep, smoke: found {count}"
    );
}

fn error_of(toml: &str) -> String {
    // Written beside the real configs so relative paths resolve the same way.
    let path = experiments_dir().join("__bad__.toml");
    match ExperimentConfig::from_toml(toml, &path) {
        Ok(_) => panic!("accepted:\n{toml}"),
        Err(e) => {
            let mut s = e.to_string();
            let mut src = std::error::Error::source(&e);
            while let Some(inner) = src {
                s.push_str(" | ");
                s.push_str(&inner.to_string());
                src = inner.source();
            }
            assert!(
                s.contains("__bad__.toml"),
                "error does not name the file: {s}"
            );
            s
        }
    }
}

const BASE: &str = r#"
name = "t"
[robot]
urdf = "../robots/armpi_fpv/armpi_fpv.urdf"
"#;

fn with(extra: &str) -> String {
    format!("{BASE}\n{extra}")
}

#[test]
fn the_base_config_is_valid() {
    let path = experiments_dir().join("__ok__.toml");
    ExperimentConfig::from_toml(BASE, &path).unwrap();
}

#[test]
fn malformed_configs_are_refused_with_the_key_named() {
    let cases: &[(&str, &[&str])] = &[
        // Unknown keys, at the top and nested.
        (&with("colour = 3"), &["colour"]),
        (&with("[twin]\nsubsteps = 3"), &["substeps"]),
        (&with("[twin.servo]\nstifness = 3.0"), &["stifness"]),
        // A sweep with nothing to sweep, a repeated point, or seeds of a disabled classifier.
        (&with("[sweep]"), &["`sweep`", "surrogate_seed"]),
        (
            &with("[sweep]\nsurrogate_seed = [1, 2, 1]"),
            &["sweep.surrogate_seed", "1 is listed twice"],
        ),
        (
            &with("[sweep]\nxyz_std = [0.001, 0.001004]"),
            &["sweep.xyz_std", "listed twice"],
        ),
        (
            &with("[classifier]\nenabled = false\n[sweep]\nclassifier_seed = [1]"),
            &["sweep.classifier_seed", "disabled"],
        ),
        (&with("[sweep]\nseeds = [1]"), &["seeds"]),
        // Out-of-range values name the key and the range.
        (
            &with("[twin.servo]\nstiffness = -1.0"),
            &["twin.servo.stiffness", "allowed range"],
        ),
        (&with("[twin]\ndt = 0.0"), &["`twin.dt`", "allowed range"]),
        (
            &with("[twin.commands]\nmissed_movement_probability = [0.05, 1.5]"),
            &[
                "twin.commands.missed_movement_probability[1]",
                "1.5",
                "allowed range",
            ],
        ),
        (
            &with("[twin.noise]\nxyz_std = 5.0"),
            &["twin.noise.xyz_std"],
        ),
        (
            &with("[twin.faults]\nstuck_onset = 5000"),
            &["twin.faults.stuck_onset", "< 1000"],
        ),
        (
            &with("[dataset]\nper_label = 1"),
            &["dataset.per_label", "4..=100000"],
        ),
        (
            &with("[dataset]\nlabels = [\"motor_7_stuck\"]"),
            &["dataset.labels", "motor_7_stuck"],
        ),
        (
            &with("[dataset]\nlabels = [\"motor_1_stuck\"]"),
            &["dataset.labels", "healthy"],
        ),
        (
            &with("[dataset.split]\ntrain = 0.9"),
            &["dataset.split", "sum"],
        ),
        (&with("[bank]\nq_scale = -2.0"), &["bank.q_scale"]),
        (
            &with("[physics_bank]\nq_scale_grid = [0.1, 0.0]"),
            &["physics_bank.q_scale_grid", "positive"],
        ),
        (
            &with("[bank]\npaper_q_scale_grid = [0.1, -1.0]"),
            &["bank.paper_q_scale_grid", "positive"],
        ),
        (
            &with("[bank]\npaper_q_xyz_scale_grid = []"),
            &["bank.paper_q_xyz_scale_grid", "positive"],
        ),
        (
            &with("[bank]\nllr_clip_grid = [0.1, -1.0]"),
            &["bank.llr_clip_grid", "positive"],
        ),
        (&with("[bank]\nllr_clip_grid = []"), &["bank.llr_clip_grid"]),
        (
            &with("[bank]\naugmented_onset = \"detection\""),
            &["bank.augmented_onset", "likelihood_change_point"],
        ),
        (
            &with("[bank]\nmargin_clip_grid = [1.0, 0.0]"),
            &["bank.margin_clip_grid", "positive"],
        ),
        (
            &with("[bank]\nchange_point_drift_grid = [0.5, 1.0]"),
            &["bank.change_point_drift_grid", "[0, 1)"],
        ),
        (
            &with("[bank]\nselection_folds = 1"),
            &["bank.selection_folds", "at least 2"],
        ),
        (
            &with("[bank]\nhalving_share = 0.0"),
            &["bank.halving_share", "(0, 1]"],
        ),
        (
            &with("[bank]\nhalving_share = 0.4\nhalving_rounds = 3"),
            &["bank.halving_rounds", "below 1"],
        ),
        (
            &with("[bank]\nhalving_drop_se = -1.0"),
            &["bank.halving_drop_se", "positive"],
        ),
        (
            &with("[bank]\nknown_onset_s = -0.5"),
            &["bank.known_onset_s", "≥ 0"],
        ),
        (
            &with("[bank]\nalways_onset_grid = [true]"),
            &["always_onset_grid"],
        ),
        (
            &with("[bank.filter]\nonset = \"whenever\""),
            &["onset", "likelihood_change_point"],
        ),
        // A misspelt key gets the closest allowed one as a hint; a far-off one gets none.
        (
            &with("[bank]\nq_scale_gird = [1.0]"),
            &["q_scale_gird", "did you mean `q_scale_grid`?"],
        ),
        (
            &with("[surrogate]\nepocs = 3"),
            &["epocs", "did you mean `epochs`?"],
        ),
        (
            &with("[twin.servo]\ndelay_s = -0.01"),
            &["twin.servo.delay_s", "allowed range"],
        ),
        (
            &with("[twin.servo]\ndeadband_deg = 45.0"),
            &["twin.servo.deadband_deg", "allowed range"],
        ),
        (
            &with("[twin.randomization]\ndeadband_deg = [0.5, 0.1]"),
            &["twin.randomization.deadband_deg", "lower bound exceeds"],
        ),
        (
            &with("[twin.randomization]\ndelay_s = [0.0, 2.0]"),
            &["twin.randomization.delay_s", "allowed range"],
        ),
        // Wrong types and missing sections.
        (&with("[dataset]\nper_label = \"many\""), &["per_label"]),
        ("name = \"t\"", &["robot"]),
        // Paths that do not exist, resolved relative to the file.
        (
            "name = \"t\"\n[robot]\nurdf = \"nowhere.urdf\"",
            &["robot.urdf", "nowhere.urdf", "does not exist"],
        ),
        (
            &with("[real]\nrecordings = \"no/such/dir\""),
            &["real.recordings", "not a directory"],
        ),
        (
            &with(
                "[real]\nrecordings = \"../robots/armpi_fpv/recordings/2024-10-03\"\n\
                 fold = { index = 2, of = 2 }",
            ),
            &["real.fold", "0 <= index < of"],
        ),
        (
            &with(
                "[real]\nrecordings = \"../robots/armpi_fpv/recordings/2024-10-03\"\n\
                 fold = { index = 0, of = 1 }",
            ),
            &["real.fold", "at least 2 folds"],
        ),
        // The robot section names joints the URDF does not have.
        (&with("actuated = [\"joint9\"]"), &["joint9"]),
        (&with("diagnosed = 9"), &["robot.diagnosed", "1..=5"]),
        // A bad name.
        (&BASE.replace("name = \"t\"", "name = \"a/b\""), &["`name`"]),
        // Filter and learning sections are validated too.
        (&with("[surrogate]\nhidden_size = 0"), &["hidden_size"]),
        (
            &with("[bank.calibration]\nfalse_alarm_rate = 1.5"),
            &["false_alarm_rate"],
        ),
        // The offset gate judges movements: it needs a clip >= 0 and offsets restarted per movement.
        (
            &with("[bank]\noffset_gate_clip = -1.0"),
            &["bank.offset_gate_clip", ">= 0"],
        ),
        (
            &with("[bank]\noffset_gate_clip = 5.0"),
            &["bank.offset_gate_clip", "offset_restart = \"movement\""],
        ),
        (
            &with(
                "[bank.filter.augmented]\noffset_restart = \"movement\"\n\
                 offset_gate = { magnitude = [0.2, 0.1], clip = 5.0 }",
            ),
            &["offset_gate.magnitude", "0 <= a < b"],
        ),
        // ... and a fault magnitude that is a range, which the twin alone does not need.
        (
            &with(
                "[twin.faults]\noffset_units = [20.0, 20.0]\n\
                 [bank]\noffset_gate_clip = 5.0\n\
                 [bank.filter.augmented]\noffset_restart = \"movement\"",
            ),
            &[
                "bank.offset_gate_clip",
                "twin.faults.offset_units",
                "lo < hi",
            ],
        ),
        // The gate's healthy spread belongs to a gate.
        (
            &with("[bank]\noffset_gate_healthy_spread = true"),
            &["bank.offset_gate_healthy_spread", "offset_gate_clip > 0"],
        ),
        // The variant that reads the joints: a positive deviation, the estimated noise, no
        // physics bank.
        (
            &with("[bank]\njoint_reading_noise_deg = -1.0"),
            &["bank.joint_reading_noise_deg", "> 0"],
        ),
        (
            &with("[bank]\njoint_reading_noise_deg = 0.5\n\n[physics_bank]\nenabled = true"),
            &[
                "bank.joint_reading_noise_deg",
                "physics_bank.enabled = false",
            ],
        ),
        // So does the part of a movement it reads.
        (
            &with("[bank.filter.augmented]\noffset_settle_steps = 30"),
            &[
                "bank.filter.augmented.offset_settle_steps",
                "offset_gate_clip > 0",
            ],
        ),
        (
            &with(
                "[bank.filter.augmented]\noffset_restart = \"movement\"\n\
                 offset_gate = { magnitude = [0.1, 0.2], clip = 5.0, healthy_variance = [-1.0] }",
            ),
            &["offset_gate.healthy_variance", ">= 0"],
        ),
    ];
    assert!(cases.len() >= 10);
    for (toml, parts) in cases {
        let err = error_of(toml);
        for p in *parts {
            assert!(
                err.contains(p),
                "error for\n{toml}\ndoes not mention `{p}`:\n{err}"
            );
        }
    }
}

#[test]
fn no_hint_for_a_key_unlike_any_allowed_one() {
    let err = error_of(&with("[bank]\nbanana = 1"));
    assert!(err.contains("banana"), "{err}");
    assert!(!err.contains("did you mean"), "{err}");
}

#[test]
fn sweep_points_are_named_and_ordered_noise_then_surrogate_then_classifier_seed() {
    use twinfault_experiments::sweep::points;
    let load = |name: &str| ExperimentConfig::load(&experiments_dir().join(name)).unwrap();
    let noise = load("noise_sweep.toml");
    let tags: Vec<String> = points(&noise, noise.config.sweep.as_ref().unwrap())
        .into_iter()
        .map(|p| p.tag)
        .collect();
    // The names the committed noise-sweep results use.
    assert_eq!(
        tags,
        [
            "noise_0.00mm",
            "noise_0.50mm",
            "noise_2.00mm",
            "noise_5.00mm"
        ]
    );
    let seeds = load("sweep_smoke.toml");
    let pts = points(&seeds, seeds.config.sweep.as_ref().unwrap());
    let tags: Vec<&str> = pts.iter().map(|p| p.tag.as_str()).collect();
    assert_eq!(
        tags,
        [
            "surrogate_seed_1-classifier_seed_1",
            "surrogate_seed_1-classifier_seed_2",
            "surrogate_seed_2-classifier_seed_1",
            "surrogate_seed_2-classifier_seed_2",
        ]
    );
    let p = &pts[2];
    assert_eq!(p.exp.config.surrogate.seed, 2);
    assert_eq!(p.exp.config.classifier.seeds, vec![1]);
    assert_eq!(
        p.exp.config.name,
        "sweep_smoke-surrogate_seed_2-classifier_seed_1"
    );
    assert!(p.exp.config.sweep.is_none());
    // Everything else is the base experiment's.
    assert_eq!(p.exp.config.twin, seeds.config.twin);
}
