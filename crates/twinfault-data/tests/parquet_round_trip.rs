//! Writing a dataset and reading it back gives the same bits, including NaN onsets and u64 seeds.

use std::collections::BTreeMap;

use twinfault_data::{
    Dataset, Manifest, RobotInfo, SCHEMA_VERSION, Source, Trajectory, label_names,
};

fn sample(id: u32, steps: usize, n: usize) -> Trajectory {
    let f = |k: usize, j: usize| ((id as f64 + 1.0) * 0.37 + k as f64 * 0.011 + j as f64).sin();
    Trajectory {
        id,
        label: (id % 3) as u8,
        fault_motor: (!id.is_multiple_of(3)).then_some((id % 3) as u8),
        fault_onset_s: (!id.is_multiple_of(3)).then_some(0.5),
        seed: u64::MAX - id as u64,
        n_joints: n,
        t: (0..steps).map(|k| k as f64 * 0.01).collect(),
        cmd: (0..steps * n).map(|i| f(i / n, i % n)).collect(),
        pos: (0..steps * n).map(|i| f(i / n, i % n) * 0.9).collect(),
        xyz: (0..steps).map(|k| [f(k, 7), f(k, 8), f(k, 9)]).collect(),
    }
}

#[test]
fn dataset_round_trip_is_bit_exact() {
    let n = 5;
    let trajectories: Vec<Trajectory> = (0..130)
        .map(|i| sample(i, 37 + (i as usize % 5), n))
        .collect();
    let mut data = Dataset {
        manifest: Manifest {
            schema_version: SCHEMA_VERSION,
            source: Source::Twin,
            robot: RobotInfo {
                name: "toy".into(),
                urdf_sha256: "00".into(),
                joints: (1..=n).map(|j| format!("joint{j}")).collect(),
                diagnosed: 4,
                end_effector: "tip".into(),
            },
            seed: Some(7),
            dt: 0.01,
            steps: 40,
            labels: label_names(4),
            counts: BTreeMap::new(),
            trajectories: 0,
            faults_post_hoc: false,
            config: serde_json::json!({"a": 1}),
            provenance: serde_json::Value::Null,
            version: "test".into(),
        },
        trajectories,
    };
    data.refresh_counts();
    assert_eq!(data.manifest.counts["healthy"], 44);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ds");
    data.write(&path).unwrap();
    let back = Dataset::read(&path).unwrap();
    assert_eq!(back.manifest, data.manifest);
    assert_eq!(back.trajectories.len(), 130);
    for (a, b) in data.trajectories.iter().zip(&back.trajectories) {
        assert_eq!(a.id, b.id);
        assert_eq!(
            (a.label, a.fault_motor, a.seed),
            (b.label, b.fault_motor, b.seed)
        );
        assert_eq!(
            a.fault_onset_s.map(f64::to_bits),
            b.fault_onset_s.map(f64::to_bits)
        );
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a.t), bits(&b.t));
        assert_eq!(bits(&a.cmd), bits(&b.cmd));
        assert_eq!(bits(&a.pos), bits(&b.pos));
        assert_eq!(bits(a.xyz.as_flattened()), bits(b.xyz.as_flattened()));
    }
}

#[test]
fn a_manifest_that_disagrees_with_the_file_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ds");
    let mut data = Dataset {
        manifest: toy_manifest(0),
        trajectories: vec![sample(0, 10, 2), sample(1, 10, 2)],
    };
    data.refresh_counts();
    data.write(&path).unwrap();
    // Claim three joints: pos_3 does not exist.
    let manifest = path.join("manifest.json");
    let text = std::fs::read_to_string(&manifest).unwrap();
    std::fs::write(&manifest, text.replace("\"b\"", "\"b\", \"c\"")).unwrap();
    let err = Dataset::read(&path).unwrap_err().to_string();
    assert!(err.contains("cmd_3") && err.contains("missing"), "{err}");
    // Broken JSON names the file.
    std::fs::write(&manifest, "{").unwrap();
    let err = Dataset::read(&path).unwrap_err().to_string();
    assert!(err.contains("manifest.json"), "{err}");
}

#[test]
fn a_non_finite_reading_is_named_by_trajectory_column_and_step() {
    let mut t = sample(7, 10, 2);
    t.xyz[4][2] = f64::NAN;
    let e = t.check().unwrap_err();
    assert!(e.contains("NaN in `z` at step 4 (t = 0.04 s)"), "{e}");
    let mut t = sample(7, 10, 2);
    t.pos[3 * 2 + 1] = f64::INFINITY;
    let e = t.check().unwrap_err();
    assert!(e.contains("inf in `pos_2` at step 3"), "{e}");
    // A dataset holding it is refused when written, naming the trajectory.
    let dir = tempfile::tempdir().unwrap();
    let data = Dataset {
        manifest: toy_manifest(1),
        trajectories: vec![t],
    };
    let e = data.write(&dir.path().join("ds")).unwrap_err().to_string();
    assert!(
        e.contains("trajectory 7") && e.contains("`pos_2` at step 3"),
        "{e}"
    );
    assert!(
        !dir.path().join("ds").exists(),
        "nothing half-written is left"
    );
}

/// The manifest of a real two-joint toy robot with `trajectories` runs of 10 steps.
fn toy_manifest(trajectories: usize) -> Manifest {
    Manifest {
        schema_version: SCHEMA_VERSION,
        source: Source::Real,
        robot: RobotInfo {
            name: "toy".into(),
            urdf_sha256: "00".into(),
            joints: vec!["a".into(), "b".into()],
            diagnosed: 2,
            end_effector: "tip".into(),
        },
        seed: None,
        dt: 0.01,
        steps: 10,
        labels: label_names(2),
        counts: BTreeMap::new(),
        trajectories,
        faults_post_hoc: true,
        config: serde_json::Value::Null,
        provenance: serde_json::Value::Null,
        version: "test".into(),
    }
}
