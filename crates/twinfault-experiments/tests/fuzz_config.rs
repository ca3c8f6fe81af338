//! Fuzzing the experiment-configuration loader from the shipped `experiments/*.toml`: keys
//! deleted, duplicated or moved under another table, numbers made huge, negative, NaN or empty,
//! tables and `extends` chains inserted, deeply nested arrays, truncation, flipped bits.
//!
//! Each case copies every shipped configuration into a temporary `experiments/` folder (beside
//! a link to the repo's `robots/`, so relative paths resolve as in the repo), edits one, and
//! loads it, or a configuration that extends it, through `ExperimentConfig::load`. Every case
//! must load, or fail with an error naming a file of that folder; never panic or hang.
//! Long run: `TWINFAULT_FUZZ_SECONDS=600 cargo test --release -p twinfault-experiments --test
//! fuzz_config -- --nocapture --test-threads=1` (docs/RELIABILITY.md).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use proptest::prelude::*;
use twinfault_experiments::ExperimentConfig;
use twinfault_fuzz::{Format, Mutation, Verdict, apply, mutations, run, verdict};

const TOML: Format = Format {
    nest: ("deep = ", "[", "]"),
    snippets: &[
        "[twin]",
        "[robot]",
        "[[dataset]]",
        "extends = \"paper.toml\"",
        "extends = \"lstm_seeds.toml\"",
        "extends = \"nowhere.toml\"",
        "extends = 5",
        "name = \"dup\"",
        "urdf = \"/dev/null\"",
        "[robot]\nurdf = \"/dev/zero\"",
        "recordings = \"/\"",
        "per_label = 18446744073709551615",
        "steps = 1000000000000",
        "seeds = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20]",
        "when = 1979-05-27T07:32:00Z",
        "x = { a = { b = { c = 1 } } }",
        "'''",
        "\"\"\"",
        "=",
    ],
    columns: false,
};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Every shipped configuration: (file name, text).
fn seeds() -> &'static Vec<(String, Vec<u8>)> {
    static SEEDS: OnceLock<Vec<(String, Vec<u8>)>> = OnceLock::new();
    SEEDS.get_or_init(|| {
        let mut out: Vec<(String, Vec<u8>)> = std::fs::read_dir(repo().join("experiments"))
            .expect("experiments/")
            .map(|e| e.expect("an entry").path())
            .filter(|p| p.extension().is_some_and(|e| e == "toml"))
            .map(|p| {
                let name = p
                    .file_name()
                    .expect("a file")
                    .to_string_lossy()
                    .into_owned();
                (name, std::fs::read(&p).expect("a shipped config"))
            })
            .collect();
        out.sort();
        assert!(out.len() >= 4, "the shipped configurations: {out:?}");
        out
    })
}

#[derive(Debug, Clone)]
struct Case {
    /// Which configuration is edited.
    edited: usize,
    edits: Vec<Mutation>,
    /// Load `lstm_seeds.toml` (which extends `paper.toml`) instead of the edited file.
    through_extends: bool,
}

fn case() -> impl Strategy<Value = Case> {
    (0..seeds().len(), mutations(TOML, 4), any::<bool>()).prop_map(
        |(edited, edits, through_extends)| Case {
            edited,
            edits,
            through_extends,
        },
    )
}

fn load(case: &Case) -> Result<Verdict, TestCaseError> {
    let fail = |e: std::io::Error| TestCaseError::fail(e.to_string());
    let root = tempfile::tempdir().map_err(fail)?;
    std::os::unix::fs::symlink(repo().join("robots"), root.path().join("robots")).map_err(fail)?;
    let dir = root.path().join("experiments");
    std::fs::create_dir(&dir).map_err(fail)?;
    for (i, (name, text)) in seeds().iter().enumerate() {
        let text = if i == case.edited {
            apply(text, TOML, &case.edits)
        } else {
            text.clone()
        };
        std::fs::write(dir.join(name), text).map_err(fail)?;
    }
    let edited = &seeds()[case.edited].0;
    let path = if case.through_extends {
        dir.join("lstm_seeds.toml")
    } else {
        dir.join(edited)
    };
    let result = ExperimentConfig::load(&path);
    verdict(&result, &dir)
}

#[test]
fn the_seeds_load() {
    for edited in 0..seeds().len() {
        let case = Case {
            edited,
            edits: Vec::new(),
            through_extends: false,
        };
        assert_eq!(
            load(&case).unwrap(),
            Verdict::Accepted,
            "{}",
            seeds()[edited].0
        );
    }
}

#[test]
fn mutated_configs_load_or_name_the_file() {
    let report = run("config", 150, case(), |case| load(&case));
    assert!(report.refused > 0 && report.accepted > 0, "{report:?}");
}

/// Regression (found writing this file's snippets): `robot.urdf` naming a device (`/dev/zero`)
/// made the URDF reader read forever, its buffer growing until the fuzz binaries' allocation
/// cap (without the cap, until the machine ran out of memory); a URDF must be a regular file.
#[test]
fn a_urdf_that_is_a_device_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("dev.toml");
    std::fs::write(&path, "name = \"t\"\n[robot]\nurdf = \"/dev/zero\"\n").unwrap();
    let start = std::time::Instant::now();
    let err = ExperimentConfig::load(&path).unwrap_err();
    assert!(
        start.elapsed().as_millis() < 500,
        "took {:?}",
        start.elapsed()
    );
    let mut chain = err.to_string();
    let mut source = std::error::Error::source(&err);
    while let Some(inner) = source {
        chain.push_str(&format!(" | {inner}"));
        source = inner.source();
    }
    assert!(chain.contains("dev.toml"), "{chain}");
    assert!(
        chain.contains("/dev/zero: cannot be read as a URDF: not a regular file"),
        "{chain}"
    );
}
