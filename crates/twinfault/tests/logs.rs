//! A run whose stderr is not a terminal logs every stage and every training epoch, as text or
//! as JSON lines.

mod common;

use std::process::Command;

use common::repo;
use serde_json::Value;

#[test]
fn a_batch_run_logs_every_stage_as_json_lines() {
    let tmp = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_twinfault"))
        .args(["--log-format", "json", "--threads", "2", "run"])
        .arg(repo().join("experiments/smoke.toml"))
        .arg("--results-dir")
        .arg(tmp.path().join("results"))
        .arg("--runs-dir")
        .arg(tmp.path().join("runs"))
        // smoke.toml silences the training loops; a batch job would not.
        .args(["--set", "surrogate.quiet=false"])
        .args(["--set", "classifier.model.quiet=false"])
        .output()
        .expect("the binary runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let events: Vec<Value> = stderr
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not a JSON line ({e}): {l}")))
        .collect();
    let stages: Vec<&str> = events
        .iter()
        .filter(|e| e["event"] == "stage")
        .map(|e| e["stage"].as_str().unwrap())
        .collect();
    // The classifier trains beside the surrogate and the calibration, so its line comes
    // anywhere between the import's and the evaluation's; the others keep their order.
    let others: Vec<&str> = stages
        .iter()
        .copied()
        .filter(|&s| s != "classifier")
        .collect();
    assert_eq!(
        others,
        ["generate", "import", "surrogate", "calibrate", "evaluate"],
        "{stages:?}"
    );
    let at = |name: &str| stages.iter().position(|&s| s == name);
    let classifier = at("classifier").expect("the classifier stage is logged");
    assert!(
        at("import") < Some(classifier) && Some(classifier) < at("evaluate"),
        "{stages:?}"
    );
    assert_eq!(stages.len(), 6, "{stages:?}");
    assert!(
        events
            .iter()
            .filter(|e| e["event"] == "stage")
            .all(|e| e["outcome"] == "computed" && e["seconds"].as_f64().unwrap() >= 0.0)
    );
    // smoke.toml trains the surrogate for a few epochs and two classifiers for 2 each.
    let epochs = |model: &str| {
        events
            .iter()
            .filter(|e| e["event"] == "epoch" && e["model"] == model)
            .count()
    };
    assert!(epochs("surrogate") >= 1, "{stderr}");
    assert!(epochs("classifier") >= 2, "{stderr}");
    assert!(
        events
            .iter()
            .any(|e| e["event"] == "message"
                && e["message"].as_str().unwrap().contains("grid point")),
        "the calibration logs its grid points"
    );
}
