//! `--set` overrides and `extends` inheritance of experiment configurations: merged before the
//! checks, recorded in the resolved configuration.

use std::path::{Path, PathBuf};

use twinfault_experiments::ExperimentConfig;

fn experiments() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ lies in the repository")
        .join("experiments")
}

fn set(items: &[&str]) -> Vec<String> {
    items.iter().map(|s| s.to_string()).collect()
}

fn message(e: &twinfault_experiments::ExperimentError) -> String {
    let mut s = e.to_string();
    let mut src = std::error::Error::source(e);
    while let Some(inner) = src {
        s.push_str(" | ");
        s.push_str(&inner.to_string());
        src = inner.source();
    }
    s
}

#[test]
fn lstm_seeds_is_paper_with_three_keys_changed() {
    let seeds = ExperimentConfig::load(&experiments().join("lstm_seeds.toml")).unwrap();
    let paper = ExperimentConfig::load_with(
        &experiments().join("paper.toml"),
        &set(&[
            "name=lstm_seeds",
            &format!("description={:?}", seeds.config.description),
            "classifier.seeds=[1, 2, 3, 4, 5]",
        ]),
    )
    .unwrap();
    assert_eq!(seeds.config, paper.config);
    assert_eq!(
        seeds.provenance.extends,
        vec![experiments().join("paper.toml")]
    );
    assert!(seeds.provenance.overrides.is_empty());
    assert_eq!(paper.provenance.overrides.len(), 3);
    // The resolved file says where it came from.
    let resolved = seeds.resolved_toml();
    assert!(resolved.starts_with("# extends: "), "{resolved}");
    assert!(
        paper
            .resolved_toml()
            .contains("# --set classifier.seeds=[1, 2, 3, 4, 5]")
    );
}

#[test]
fn overrides_change_values_and_meet_the_same_checks() {
    let paper = experiments().join("paper.toml");
    let exp = ExperimentConfig::load_with(
        &paper,
        &set(&[
            "bank.q_scale=2.5",
            "dataset.per_label = 40",
            "surrogate.epochs=3",
        ]),
    )
    .unwrap();
    assert_eq!(exp.config.bank.q_scale, 2.5);
    assert_eq!(exp.config.dataset.per_label, 40);
    assert_eq!(exp.config.surrogate.epochs, 3);
    // Paths stay relative to the file they were written in.
    assert!(
        exp.config
            .robot
            .urdf
            .ends_with("robots/armpi_fpv/armpi_fpv.urdf")
    );
    assert!(exp.config.robot.urdf.is_file());
    // A bare word is a string; unknown keys, bad values and bad syntax are errors naming the
    // file and the key.
    let cases: &[(&str, &[&str])] = &[
        (
            "bank.q_scael=2.0",
            &["q_scael", "did you mean `q_scale`?", "paper.toml"],
        ),
        ("dataset.per_label=1", &["dataset.per_label", "4..=100000"]),
        ("bank.q_scale", &["--set bank.q_scale", "KEY=VALUE"]),
        ("name.inner=1", &["`name` is a string, not a section"]),
        ("dataset.per_label=many", &["per_label", "paper.toml"]),
    ];
    for (o, parts) in cases {
        let e = ExperimentConfig::load_with(&paper, &set(&[o])).unwrap_err();
        let m = message(&e);
        for p in *parts {
            assert!(m.contains(p), "--set {o}: {m} does not mention {p}");
        }
    }
}

#[test]
fn extends_cycles_and_missing_files_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.toml");
    let b = dir.path().join("b.toml");
    std::fs::write(&a, "extends = \"b.toml\"\nname = \"a\"\n").unwrap();
    std::fs::write(&b, "extends = \"a.toml\"\nname = \"b\"\n").unwrap();
    let m = message(&ExperimentConfig::load(&a).unwrap_err());
    assert!(m.contains("extends") && m.contains("cycle"), "{m}");
    std::fs::write(&b, "extends = \"nowhere.toml\"\n").unwrap();
    let m = message(&ExperimentConfig::load(&a).unwrap_err());
    assert!(m.contains("nowhere.toml") && m.contains("no such"), "{m}");
    std::fs::write(&b, "extends = 3\n").unwrap();
    let m = message(&ExperimentConfig::load(&a).unwrap_err());
    assert!(m.contains("expected the path"), "{m}");
    // A child in another folder: the parent's relative paths stay the parent's.
    let child = dir.path().join("child.toml");
    std::fs::write(
        &child,
        format!(
            "extends = {:?}\nname = \"child\"\n[dataset]\nper_label = 8\n",
            experiments().join("paper.toml").display().to_string()
        ),
    )
    .unwrap();
    let exp = ExperimentConfig::load(&child).unwrap();
    assert_eq!(exp.config.dataset.per_label, 8);
    assert_eq!(exp.config.name, "child");
    assert!(
        exp.config.robot.urdf.is_file(),
        "{}",
        exp.config.robot.urdf.display()
    );
    assert_eq!(
        exp.config.dataset.labels.len(),
        5,
        "the rest comes from paper.toml"
    );
}

#[test]
fn relative_config_paths_resolve_the_same_with_overrides_and_extends() {
    // Tests run in tests/, so this is a relative path with a folder, as `twinfault run
    // experiments/lstm_seeds.toml` from the repository root gives.
    let rel = Path::new("../experiments");
    assert!(rel.join("paper.toml").is_file(), "run from tests/");
    let plain = ExperimentConfig::load(&rel.join("paper.toml")).unwrap();
    let overridden =
        ExperimentConfig::load_with(&rel.join("paper.toml"), &set(&["dataset.per_label=8"]))
            .unwrap();
    let extending = ExperimentConfig::load(&rel.join("lstm_seeds.toml")).unwrap();
    // The same robot section (paths included: stage keys hash it), so an experiment that
    // extends paper.toml, or is run with `--set`, shares paper.toml's cached stages.
    assert_eq!(overridden.config.robot, plain.config.robot);
    assert_eq!(extending.config.robot, plain.config.robot);
    assert_eq!(extending.config.real, plain.config.real);
    assert!(plain.config.robot.urdf.is_file());

    // An extended file in another folder keeps its paths pointing where it meant them.
    let tmp = tempfile::tempdir().unwrap();
    let child = tmp.path().join("child.toml");
    let paper = std::path::absolute(rel.join("paper.toml")).unwrap();
    std::fs::write(
        &child,
        format!(
            "extends = {:?}\nname = \"child\"\n",
            paper.display().to_string()
        ),
    )
    .unwrap();
    let exp = ExperimentConfig::load(&child).unwrap();
    assert!(
        exp.config.robot.urdf.is_file(),
        "{:?}",
        exp.config.robot.urdf
    );
    assert_eq!(
        std::fs::canonicalize(&exp.config.robot.urdf).unwrap(),
        std::fs::canonicalize(&plain.config.robot.urdf).unwrap()
    );
}
