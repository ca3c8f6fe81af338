//! Fuzzing the real-recording CSV importer from the shipped ArmPi recordings: one or two of a
//! label folder's three CSV files edited (rows deleted, duplicated, swapped; columns dropped or
//! swapped; numbers made huge, negative, NaN or empty; truncation; flipped bits), then imported
//! with either glitch policy.
//!
//! Every case must import, or fail with an error naming a file of the session; never panic or
//! hang; an import that succeeds must hold only trajectories that pass `Trajectory::check`.
//! Long run: `TWINFAULT_FUZZ_SECONDS=600 cargo test --release -p twinfault-data --test
//! fuzz_recordings -- --nocapture --test-threads=1` (docs/RELIABILITY.md).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use proptest::prelude::*;
use twinfault_data::{GlitchPolicy, RecordingLayout, import_armpi};
use twinfault_fuzz::{Format, Mutation, Verdict, apply, mutations, run, verdict};
use twinfault_robot::{ChainSpec, RobotModel};

const FILES: [&str; 3] = [
    "trajectory_monitoring_cmd.csv",
    "trajectory_monitoring_cmd_duration.csv",
    "trajectory_monitoring_position.csv",
];

const CSV: Format = Format {
    nest: ("1677764088.2,", "\"", "\""),
    snippets: &[
        "timestamp,motor_1,motor_2,motor_3,motor_4,motor_5,motor_6",
        "1677764088.2264504,500.0,500.0,500.0,500.0,500.0,500.0",
        ",,,,,,",
        "1677764088.2264504,500.0",
        "1677764088.2264504,500.0,500.0,500.0,500.0,500.0,500.0,500.0,500.0",
        "\"unterminated,1,2",
        "",
        "0,0,0,0,0,0,0",
    ],
    columns: true,
};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn robot() -> &'static RobotModel {
    static ROBOT: OnceLock<RobotModel> = OnceLock::new();
    ROBOT.get_or_init(|| {
        let spec = ChainSpec {
            actuated: (1..=5).map(|j| format!("joint{j}")).collect(),
            end_effector: "gripper_base".into(),
        };
        RobotModel::from_urdf_file(repo().join("robots/armpi_fpv/armpi_fpv.urdf"), &spec)
            .expect("the repo's URDF loads")
    })
}

/// The seed files: label folders 0 (healthy), 1 (motor 1 stuck) and 5 (a steady-state error).
fn seeds() -> &'static Vec<(u8, [Vec<u8>; 3])> {
    static SEEDS: OnceLock<Vec<(u8, [Vec<u8>; 3])>> = OnceLock::new();
    SEEDS.get_or_init(|| {
        [0u8, 1, 5]
            .iter()
            .map(|&label| {
                let dir = repo().join(format!(
                    "robots/armpi_fpv/recordings/2024-10-03/label_{label}"
                ));
                let read = |f: &str| std::fs::read(dir.join(f)).expect("a shipped recording");
                (label, FILES.map(read))
            })
            .collect()
    })
}

#[derive(Debug, Clone)]
struct Case {
    seed: usize,
    /// Which file gets `edits`, and which (possibly the same) gets `more`.
    file: usize,
    edits: Vec<Mutation>,
    other: usize,
    more: Vec<Mutation>,
    group_policy: bool,
}

fn case() -> impl Strategy<Value = Case> {
    (
        0..3usize,
        0..3usize,
        mutations(CSV, 4),
        0..3usize,
        proptest::collection::vec(mutations(CSV, 2), 0..=1),
        any::<bool>(),
    )
        .prop_map(|(seed, file, edits, other, more, group_policy)| Case {
            seed,
            file,
            edits,
            other,
            more: more.into_iter().flatten().collect(),
            group_policy,
        })
}

fn import(case: &Case) -> Result<Verdict, TestCaseError> {
    let fail = |e: std::io::Error| TestCaseError::fail(e.to_string());
    let session = tempfile::tempdir().map_err(fail)?;
    let (label, files) = &seeds()[case.seed];
    let folder = session.path().join(format!("label_{label}"));
    std::fs::create_dir(&folder).map_err(fail)?;
    for (i, (name, seed)) in FILES.iter().zip(files).enumerate() {
        let mut bytes = seed.clone();
        if i == case.file {
            bytes = apply(&bytes, CSV, &case.edits);
        }
        if i == case.other {
            bytes = apply(&bytes, CSV, &case.more);
        }
        std::fs::write(folder.join(name), bytes).map_err(fail)?;
    }
    let policy = if case.group_policy {
        GlitchPolicy::Group
    } else {
        GlitchPolicy::Drop
    };
    let result = import_armpi(session.path(), robot(), &RecordingLayout::default(), policy);
    if let Ok(data) = &result {
        for tr in &data.trajectories {
            prop_assert!(
                tr.check().is_ok(),
                "imported trajectory {} fails its check: {:?}",
                tr.id,
                tr.check()
            );
        }
    }
    // The error may be about another file of the session than the edited one (a duration file
    // that no longer matches its commands): it must name the session folder.
    verdict(&result, session.path())
}

#[test]
fn the_seeds_import() {
    for seed in 0..seeds().len() {
        let case = Case {
            seed,
            file: 0,
            edits: Vec::new(),
            other: 0,
            more: Vec::new(),
            group_policy: seed == 1,
        };
        assert_eq!(import(&case).unwrap(), Verdict::Accepted);
    }
}

#[test]
fn mutated_recordings_import_or_name_the_file() {
    let report = run("recordings", 60, case(), |case| import(&case));
    assert!(report.refused > 0 && report.accepted > 0, "{report:?}");
}
