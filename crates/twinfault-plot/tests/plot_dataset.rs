//! `plot_dataset` on a tiny synthetic dataset written by `Dataset::write`: one figure per label
//! present (PNG of the documented size, SVG, PDF), and errors that name what is wrong.

mod common;

use std::path::Path;

use common::{keep_for_review, listing, png_size, with_siblings};
use twinfault_data::{
    Dataset, Manifest, RobotInfo, SCHEMA_VERSION, Source, Trajectory, label_names,
};
use twinfault_plot::{PlotError, plot_dataset};

const JOINTS: usize = 5;
const STEPS: usize = 120;

fn trajectory(id: u32, label: u8, motor: Option<u8>) -> Trajectory {
    let t: Vec<f64> = (0..STEPS).map(|k| k as f64 * 0.01).collect();
    let mut cmd = Vec::new();
    let mut pos = Vec::new();
    for (k, &tk) in t.iter().enumerate() {
        for j in 0..JOINTS {
            let c = if j == 4 {
                0.0
            } else {
                0.6 * (tk * (j + 1) as f64).sin()
            };
            cmd.push(c);
            // The faulty motor freezes at step 50.
            let frozen = motor == Some(j as u8 + 1) && k >= 50;
            let p = if frozen {
                0.6 * (0.5 * (j + 1) as f64).sin()
            } else {
                c - 0.02
            };
            pos.push(p);
        }
    }
    let xyz = t
        .iter()
        .map(|&tk| [0.1 + 0.01 * tk, 0.02 * tk.sin(), 0.3 - 0.01 * tk])
        .collect();
    Trajectory {
        id,
        label,
        fault_motor: motor,
        fault_onset_s: motor.map(|_| 0.5),
        seed: u64::from(id),
        n_joints: JOINTS,
        t,
        cmd,
        pos,
        xyz,
    }
}

fn dataset(trajectories: Vec<Trajectory>) -> Dataset {
    let mut ds = Dataset {
        manifest: Manifest {
            schema_version: SCHEMA_VERSION,
            source: Source::Twin,
            robot: RobotInfo {
                name: "armpi_fpv".into(),
                urdf_sha256: "0".repeat(64),
                joints: (1..=JOINTS).map(|j| format!("joint{j}")).collect(),
                diagnosed: 4,
                end_effector: "gripper_base".into(),
            },
            seed: Some(1),
            dt: 0.01,
            steps: STEPS,
            labels: label_names(4),
            counts: Default::default(),
            trajectories: 0,
            faults_post_hoc: false,
            config: serde_json::json!({}),
            provenance: serde_json::Value::Null,
            version: "test".into(),
        },
        trajectories,
    };
    ds.refresh_counts();
    ds
}

fn write(dir: &Path, ds: &Dataset) {
    ds.write(dir).unwrap();
}

#[test]
fn one_figure_per_label_present() {
    let root = tempfile::tempdir().unwrap();
    let data = root.path().join("data");
    write(
        &data,
        &dataset(vec![
            trajectory(0, 0, None),
            trajectory(1, 1, Some(1)),
            trajectory(2, 0, None),
            trajectory(3, 5, Some(1)),
        ]),
    );
    let out = root.path().join("figs");
    let written = plot_dataset(&data, &out).unwrap();
    let want = [
        "label_0_healthy.png",
        "label_1_motor_1_stuck.png",
        "label_5_motor_1_steady_state_error.png",
    ];
    let names: Vec<String> = written
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, want);
    keep_for_review(&out, "dataset");
    assert_eq!(listing(&out), with_siblings(&want));
    for name in want {
        let (w, h, bytes) = png_size(&out.join(name));
        // 90 px title + 300 px per joint row (5 joints).
        assert_eq!((w, h), (1050, 1590), "{name}");
        assert!(bytes > 20_000, "{name}: only {bytes} bytes");
    }
}

#[test]
fn missing_dataset_is_an_error_naming_the_manifest() {
    let root = tempfile::tempdir().unwrap();
    let err = plot_dataset(&root.path().join("nowhere"), &root.path().join("figs")).unwrap_err();
    assert!(matches!(err, PlotError::Data(_)), "{err:?}");
    assert!(err.to_string().contains("manifest.json"), "{err}");
    assert!(!root.path().join("figs").exists());
}

#[test]
fn empty_dataset_is_an_error_naming_the_folder() {
    let root = tempfile::tempdir().unwrap();
    let data = root.path().join("empty");
    write(&data, &dataset(Vec::new()));
    let err = plot_dataset(&data, &root.path().join("figs")).unwrap_err();
    // Today the data crate already refuses to read an empty table back (`PlotError::Data`); if
    // it reads, `plot_dataset` refuses with `PlotError::Empty`. Either way the folder is named.
    assert!(
        matches!(err, PlotError::Empty { .. } | PlotError::Data(_)),
        "{err:?}"
    );
    assert!(
        err.to_string().contains(&data.display().to_string()),
        "{err}"
    );
    assert!(!root.path().join("figs").exists());
}
