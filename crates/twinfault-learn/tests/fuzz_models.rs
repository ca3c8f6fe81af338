//! Fuzzing the saved-model loaders (`Surrogate::load`, `Classifier::load`) from a small saved
//! surrogate and a small trained classifier: their JSON files (normalization or
//! standardization statistics, config, meta) edited as text, and the burn record `model.bpk`
//! edited as bytes, mostly in its header and CBOR metadata (tensor shapes, offsets, sizes).
//!
//! Every case must load, or fail with an error naming the file; never panic, hang or allocate
//! gigabytes; a model that loads must step (surrogate) or predict (classifier) to finite numbers.
//! Long run: `TWINFAULT_FUZZ_SECONDS=600 cargo test --release -p twinfault-learn --test
//! fuzz_models -- --nocapture --test-threads=1` (docs/RELIABILITY.md).

mod common;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use common::{saved, synthetic};
use proptest::prelude::*;
use twinfault_fuzz::{
    ByteMutation, Format, Mutation, Verdict, apply, apply_bytes, byte_mutations, mutations, run,
    verdict,
};
use twinfault_learn::{Classifier, Surrogate};

const JSON: Format = Format {
    nest: ("\"deep\": ", "[", "]"),
    snippets: &[
        "\"diagnosed\": 1000000000000,",
        "\"diagnosed\": 0,",
        "\"classes\": 18446744073709551615,",
        "\"hidden_size\": 1024,",
        "\"layers\": 4,",
        "\"mean\": [],",
        "\"sd\": [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0],",
        "\"unknown\": 1,",
        "{",
        "\"",
    ],
    columns: false,
};

/// The seed model folders, saved once: (kind, file name, bytes) for every file.
struct Seeds {
    surrogate: Vec<(String, Vec<u8>)>,
    classifier: Vec<(String, Vec<u8>)>,
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .expect("a saved model")
        .map(|e| {
            let p = e.expect("an entry").path();
            let name = p
                .file_name()
                .expect("a file")
                .to_string_lossy()
                .into_owned();
            (name, std::fs::read(&p).expect("a saved file"))
        })
        .collect();
    out.sort();
    out
}

fn seeds() -> &'static Seeds {
    static SEEDS: OnceLock<Seeds> = OnceLock::new();
    SEEDS.get_or_init(|| {
        let dir = tempfile::tempdir().expect("a temp dir");
        saved::surrogate(&dir.path().join("s"));
        saved::classifier(&dir.path().join("c"));
        Seeds {
            surrogate: files(&dir.path().join("s")),
            classifier: files(&dir.path().join("c")),
        }
    })
}

fn probe() -> &'static twinfault_data::Trajectory {
    static PROBE: OnceLock<twinfault_data::Trajectory> = OnceLock::new();
    PROBE.get_or_init(|| synthetic::trajectory(99, 1, 120, 3))
}

#[derive(Debug, Clone)]
enum Edit {
    /// One of the JSON files edited as text.
    Json(usize, Vec<Mutation>),
    /// `model.bpk` edited as bytes: in its first 512 bytes (header and metadata) or anywhere.
    Record {
        head: bool,
        edits: Vec<ByteMutation>,
    },
}

#[derive(Debug, Clone)]
struct Case {
    classifier: bool,
    edit: Edit,
}

fn case() -> impl Strategy<Value = Case> {
    let edit = prop_oneof![
        (0..3usize, mutations(JSON, 4)).prop_map(|(f, m)| Edit::Json(f, m)),
        (any::<bool>(), byte_mutations(4)).prop_map(|(head, edits)| Edit::Record { head, edits }),
    ];
    (any::<bool>(), edit).prop_map(|(classifier, edit)| Case { classifier, edit })
}

fn load(case: &Case) -> Result<Verdict, TestCaseError> {
    let fail = |e: std::io::Error| TestCaseError::fail(e.to_string());
    let root = tempfile::tempdir().map_err(fail)?;
    let dir = root.path().join("model");
    std::fs::create_dir(&dir).map_err(fail)?;
    let seed = if case.classifier {
        &seeds().classifier
    } else {
        &seeds().surrogate
    };
    let json: Vec<usize> = (0..seed.len())
        .filter(|&i| seed[i].0.ends_with(".json"))
        .collect();
    let mut named: PathBuf = dir.clone();
    for (i, (name, bytes)) in seed.iter().enumerate() {
        let mut bytes = bytes.clone();
        match &case.edit {
            Edit::Json(f, edits) if json[f % json.len()] == i => {
                // A size edited consistently with its file can still disagree with another
                // (a hidden size the record's tensors do not have): any file of the folder.
                bytes = apply(&bytes, JSON, edits);
            }
            Edit::Record { head, edits } if name.ends_with(".bpk") => {
                let focus = if *head { 0..512 } else { 0..bytes.len() };
                apply_bytes(&mut bytes, focus, edits);
                named = dir.join(name);
            }
            _ => {}
        }
        std::fs::write(dir.join(name), bytes).map_err(fail)?;
    }
    if case.classifier {
        let result = Classifier::load(&dir);
        if let Ok(c) = &result {
            let predicted = c.predict(std::slice::from_ref(probe()));
            if let Ok(p) = &predicted {
                prop_assert!(
                    p.iter()
                        .all(|(_, probs)| probs.iter().all(|v| v.is_finite())),
                    "loaded, but predicts {p:?}"
                );
            }
        }
        verdict(&result, &named)
    } else {
        let result = Surrogate::load(&dir);
        if let Ok(s) = &result {
            let step = s.to_step::<f64>();
            let norm = s.normalization();
            let mut next = vec![0.0; step.state_dim()];
            step.step(
                &step.initial_memory(),
                &norm.state.mean,
                &norm.command.mean,
                &mut next,
            );
            prop_assert!(
                next.iter().all(|v| v.is_finite()),
                "loaded, but steps to {next:?}"
            );
        }
        verdict(&result, &named)
    }
}

#[test]
fn the_seeds_load() {
    for classifier in [false, true] {
        let case = Case {
            classifier,
            edit: Edit::Json(0, Vec::new()),
        };
        assert_eq!(load(&case).unwrap(), Verdict::Accepted);
    }
}

#[test]
fn mutated_models_load_or_name_the_file() {
    let report = run("models", 100, case(), |case| load(&case));
    assert!(report.refused > 0 && report.accepted > 0, "{report:?}");
}
