//! Two runs at once that share one runs folder (two terminals on one machine, or array jobs on
//! a cluster's shared disk) compute every cached stage once: the first to need a stage takes its
//! lock and computes it, the other waits, says so, and reuses the output. Both end with the same
//! results as each other.
#![cfg(unix)]

mod common;

use std::ffi::OsString;

use common::{Running, assert_same_results, os, outcomes, repo, unfinished};

#[test]
fn two_runs_sharing_a_runs_folder_compute_each_stage_once() {
    let tmp = tempfile::tempdir().unwrap();
    let args = |i: usize| -> Vec<OsString> {
        vec![
            "run".into(),
            repo().join("experiments/smoke.toml").into(),
            "--results-dir".into(),
            tmp.path().join(format!("results-{i}")).into(),
            "--runs-dir".into(),
            tmp.path().join("runs").into(),
        ]
    };
    let first = Running::start(&os(&args(0)));
    let second = Running::start(&os(&args(1)));
    let (status_a, log_a) = first.finish();
    let (status_b, log_b) = second.finish();
    assert!(status_a.success(), "{log_a:?}");
    assert!(status_b.success(), "{log_b:?}");

    let (a, b) = (outcomes(&log_a), outcomes(&log_b));
    for stage in twinfault_experiments::Stage::NAMES {
        let computed = [&a, &b]
            .iter()
            .filter(|o| o.contains(&(stage.to_string(), "computed".to_string())))
            .count();
        let cached = [&a, &b]
            .iter()
            .filter(|o| o.contains(&(stage.to_string(), "cached".to_string())))
            .count();
        assert_eq!((computed, cached), (1, 1), "{stage}: {a:?} / {b:?}");
    }
    assert!(
        log_a
            .iter()
            .chain(&log_b)
            .any(|(_, e)| e["event"] == "waiting"
                && e["message"]
                    .as_str()
                    .is_some_and(|m| m.contains("another process is computing it"))),
        "neither run waited for the other"
    );
    assert_same_results(
        &tmp.path().join("results-0/smoke"),
        &tmp.path().join("results-1/smoke"),
        "the two runs",
    );
    assert_eq!(unfinished(tmp.path()), Vec::<std::path::PathBuf>::new());
}
