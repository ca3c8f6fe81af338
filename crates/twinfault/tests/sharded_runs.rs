//! A run split across processes: `run --shard 0/2` and `run --shard 1/2` at once on one shared
//! runs folder, then `collect`, write the same results as one `run` (timings aside), for a sweep
//! (its points are the work units) and for a single experiment (ranges of its twin
//! trajectories); `collect` before the shards are done names what is missing and writes
//! nothing; a dataset generated in parts reads as the whole one.
#![cfg(unix)]

mod common;

use std::ffi::OsString;
use std::path::Path;

use common::{Running, assert_same_results, os, repo, unfinished};
use serde_json::Value;
use twinfault_data::Dataset;

fn args(command: &str, config: &str, dir: &Path, extra: &[&str]) -> Vec<OsString> {
    let mut v: Vec<OsString> = vec![
        command.into(),
        repo().join("experiments").join(config).into(),
        "--results-dir".into(),
        dir.join("results").into(),
        "--runs-dir".into(),
        dir.join("runs").into(),
    ];
    v.extend(extra.iter().map(OsString::from));
    v
}

fn succeed(running: Running, what: &str) -> Vec<Value> {
    let (status, log) = running.finish();
    assert!(status.success(), "{what}: {log:?}");
    log.into_iter().map(|(_, e)| e).collect()
}

/// One process for the whole run, then two shards at once and `collect` in another folder.
fn single_and_sharded(config: &str, tmp: &Path) {
    let single = tmp.join("single");
    let sharded = tmp.join("sharded");
    succeed(
        Running::start(&os(&args("run", config, &single, &[]))),
        "the single run",
    );
    let a = Running::start(&os(&args("run", config, &sharded, &["--shard", "0/2"])));
    let b = Running::start(&os(&args("run", config, &sharded, &["--shard", "1/2"])));
    succeed(a, "shard 0/2");
    succeed(b, "shard 1/2");
    assert!(
        !sharded.join("results").exists(),
        "a shard wrote results; only collect may"
    );
    succeed(
        Running::start(&os(&args("collect", config, &sharded, &[]))),
        "collect",
    );
    let name = config.trim_end_matches(".toml");
    assert_same_results(
        &sharded.join("results").join(name),
        &single.join("results").join(name),
        &format!("{config}: shards 0/2 + 1/2 + collect against one run"),
    );
    assert_eq!(unfinished(tmp), Vec::<std::path::PathBuf>::new());
}

#[test]
fn a_sweep_in_two_shards_and_collect_equals_one_run() {
    let tmp = tempfile::tempdir().unwrap();
    // Nothing computed yet: collect says which point and what to run, and writes nothing.
    let early = tmp.path().join("early");
    let (status, log) =
        Running::start(&os(&args("collect", "sweep_smoke.toml", &early, &[]))).finish();
    assert!(!status.success());
    let text: String = log.iter().map(|(_, e)| format!("{e}\n")).collect();
    assert!(
        text.contains("sweep point 0") && text.contains("not computed") && text.contains("--shard"),
        "{text}"
    );
    assert!(!early.join("results").exists());

    single_and_sharded("sweep_smoke.toml", tmp.path());
    // Every point's models, and so its selection rows, are the single run's.
    let points = [
        "surrogate_seed_1-classifier_seed_1",
        "surrogate_seed_1-classifier_seed_2",
        "surrogate_seed_2-classifier_seed_1",
        "surrogate_seed_2-classifier_seed_2",
    ];
    for point in points {
        let bank = |run: &str| {
            std::fs::read(
                tmp.path()
                    .join(run)
                    .join(format!("runs/sweep_smoke-{point}/models/bank.json")),
            )
            .unwrap()
        };
        assert!(
            bank("single") == bank("sharded"),
            "{point}: bank.json differs"
        );
    }
    let report =
        std::fs::read_to_string(tmp.path().join("sharded/results/sweep_smoke/report.md")).unwrap();
    assert!(report.contains("## Over the seeds"), "{report}");
}

#[test]
fn one_experiment_generated_in_two_shards_and_collected_equals_one_run() {
    let tmp = tempfile::tempdir().unwrap();
    single_and_sharded("smoke.toml", tmp.path());
}

#[test]
fn a_dataset_generated_in_parts_reads_as_the_whole() {
    let tmp = tempfile::tempdir().unwrap();
    let config = repo().join("experiments/smoke.toml");
    let generate = |out: &Path, extra: &[&str]| {
        let mut a: Vec<OsString> = vec![
            "generate".into(),
            config.clone().into(),
            "--out".into(),
            out.into(),
            "-q".into(),
        ];
        a.extend(extra.iter().map(OsString::from));
        succeed(Running::start(&os(&a)), "generate");
    };
    let whole = tmp.path().join("whole");
    let parts = tmp.path().join("parts");
    generate(&whole, &[]);
    generate(&parts, &["--shard", "2/3"]);
    generate(&parts, &["--shard", "0/3"]);
    // Two of three parts: not a dataset yet, and the error names the missing part.
    let err = Dataset::read(&parts).unwrap_err().to_string();
    assert!(err.contains("parts 1 of 3 are missing"), "{err}");
    generate(&parts, &["--shard", "1/3"]);
    let (a, b) = (
        Dataset::read(&whole).unwrap(),
        Dataset::read(&parts).unwrap(),
    );
    assert_eq!(a, b);
    assert_eq!(
        std::fs::read_dir(parts.join("trajectories"))
            .unwrap()
            .count(),
        3
    );
}
