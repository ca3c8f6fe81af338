//! The command line from a user's seat: defaults that work from any directory, and typed
//! arguments that say what they accept.

mod common;

use std::process::Command;

use common::repo;

#[test]
fn import_armpi_finds_the_shipped_urdf_from_another_directory() {
    let tmp = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_twinfault"))
        .current_dir(tmp.path())
        .arg("import-armpi")
        .arg(repo().join("robots/armpi_fpv/recordings/2024-10-03"))
        .arg("--out")
        .arg(tmp.path().join("real"))
        .output()
        .expect("the binary runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(tmp.path().join("real/manifest.json").is_file());
    assert!(tmp.path().join("real/trajectories.parquet").is_file());
}

#[test]
fn a_missing_urdf_is_named() {
    let tmp = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_twinfault"))
        .arg("import-armpi")
        .arg(repo().join("robots/armpi_fpv/recordings/2024-10-03"))
        .arg("--out")
        .arg(tmp.path().join("real"))
        .arg("--urdf")
        .arg(tmp.path().join("no_such.urdf"))
        .output()
        .expect("the binary runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("no_such.urdf"), "{stderr}");
    assert!(!tmp.path().join("real").exists());
}

#[test]
fn an_unknown_stage_to_force_lists_the_stages() {
    let out = Command::new(env!("CARGO_BIN_EXE_twinfault"))
        .arg("run")
        .arg(repo().join("experiments/smoke.toml"))
        .args(["--force", "calibration"])
        .output()
        .expect("the binary runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("unknown stage `calibration`")
            && stderr.contains("generate, import, surrogate, classifier, calibrate, evaluate"),
        "{stderr}"
    );
}
