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

/// An experiment beside its own copy of the URDF, extending the shipped paper.toml: `[robot]`
/// names the URDF relative to its own folder and another end effector than the default's.
fn config_beside_its_urdf(dir: &std::path::Path, extra: &str) -> std::path::PathBuf {
    std::fs::copy(
        repo().join("robots/armpi_fpv/armpi_fpv.urdf"),
        dir.join("arm.urdf"),
    )
    .unwrap();
    let config = dir.join("arm.toml");
    let paper = repo().join("experiments/paper.toml");
    std::fs::write(
        &config,
        format!(
            "extends = {:?}\n[robot]\nurdf = \"arm.urdf\"\nend_effector = \"grasping_frame\"\n{extra}",
            paper.display().to_string()
        ),
    )
    .unwrap();
    config
}

fn import_armpi_with(
    config: &std::path::Path,
    cwd: &std::path::Path,
    out: &std::path::Path,
) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_twinfault"))
        .current_dir(cwd)
        .arg("import-armpi")
        .arg(repo().join("robots/armpi_fpv/recordings/2024-10-03"))
        .arg("--out")
        .arg(out)
        .arg("--config")
        .arg(config)
        .output()
        .expect("the binary runs")
}

#[test]
fn import_armpi_takes_the_robot_from_the_config_relative_to_the_config() {
    let (configs, cwd) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let config = config_beside_its_urdf(configs.path(), "");
    let out = cwd.path().join("real");
    let run = import_armpi_with(&config, cwd.path(), &out);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["robot"]["end_effector"], "grasping_frame");
    assert_eq!(
        manifest["robot"]["joints"].as_array().map(Vec::len),
        Some(5)
    );
}

#[test]
fn import_armpi_takes_the_recording_layout_from_the_config() {
    let (configs, cwd) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let layout = "[real.layout]\ncommand_file = \"no_such_commands.csv\"\n";
    let config = config_beside_its_urdf(configs.path(), layout);
    let out = cwd.path().join("real");
    let run = import_armpi_with(&config, cwd.path(), &out);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success());
    assert!(stderr.contains("no_such_commands.csv"), "{stderr}");
    assert!(!out.exists());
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

/// `twinfault fidelity` writes its folder (no metrics.json: it once failed here asking for one)
/// and measures the servos against the recordings: on nine_class's real runs the twin sags with
/// gravity (a positive compliance for the shoulder, almost all of its end-of-move error on the
/// gravity line), and the replayed steady-state-error fault ends moves farther from the command
/// than the healthy real runs do.
#[test]
fn fidelity_measures_sag_and_the_steady_state_error_fault() {
    let tmp = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_twinfault"))
        .arg("fidelity")
        .arg(repo().join("experiments/nine_class.toml"))
        .arg("--out")
        .arg(tmp.path().join("fid"))
        .output()
        .expect("the binary runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("Ends of moves against gravity"), "{stdout}");
    for f in ["fidelity.csv", "traces.json", "figures/fidelity.png"] {
        assert!(tmp.path().join("fid").join(f).is_file(), "{f}");
    }
    let traces: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(tmp.path().join("fid/traces.json")).unwrap())
            .unwrap();
    let f = &traces["fidelity"];
    let sag = f["sag"].as_array().unwrap();
    assert_eq!(sag.len(), 4);
    let shoulder = &sag[1];
    assert!(
        shoulder["twin_deg_per_nm"].as_f64().unwrap() > 0.5,
        "{shoulder}"
    );
    assert!(
        shoulder["twin_residual_rms_deg"].as_f64().unwrap()
            < 0.5 * shoulder["twin_rms_deg"].as_f64().unwrap(),
        "{shoulder}"
    );
    let sse = f["steady_state_error"].as_array().unwrap();
    assert_eq!(sse.len(), 4);
    for row in sse {
        assert!(
            row["twin_median_abs_deg"].as_f64().unwrap()
                > row["healthy_median_abs_deg"].as_f64().unwrap(),
            "{row}"
        );
    }
}
