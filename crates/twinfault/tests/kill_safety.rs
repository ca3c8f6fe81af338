//! Kill safety, from outside the process: `run` and `generate` are stopped with SIGKILL (and
//! `run` also with SIGINT) at points drawn at random inside every stage, at every stage boundary
//! and while the results and figures are written. After each stop nothing half-written may look
//! complete; the next run must resume from the last complete stage; and the run that finally
//! finishes must give the same results as one that was never interrupted.
#![cfg(unix)]

mod common;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use common::{Running, assert_same_results, is_stage, os, outcomes, repo, run_args, unfinished};
use nix::sys::signal::Signal;

/// The stages of `run`, in order, as its log names them.
const STAGES: [&str; 6] = twinfault_experiments::Stage::NAMES;

/// A small, seeded generator for the kill schedule (splitmix64), so a failure can be replayed.
struct Schedule(u64);

impl Schedule {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in `[lo, hi)`.
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// The stages whose cache folder is complete (its `.complete` marker written).
fn complete_stages(dir: &Path) -> BTreeSet<String> {
    let cache = dir.join("runs/cache");
    let Ok(entries) = std::fs::read_dir(&cache) else {
        return BTreeSet::new();
    };
    entries
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with('.') {
                return None;
            }
            // A folder under its final name is complete: it got there by one rename of a
            // finished staging folder.
            assert!(
                e.path().join(".complete").exists(),
                "{} is in place but not marked complete",
                e.path().display()
            );
            let stage = name.split_once('-').unwrap().0.to_owned();
            Some(stage)
        })
        .collect()
}

/// Where in a run to stop it: `delay` after the log reports `after` (or after the start).
#[derive(Debug, Clone, Copy)]
struct KillPoint {
    after: Option<&'static str>,
    delay: Duration,
    signal: Signal,
    what: &'static str,
}

#[test]
fn a_run_stopped_anywhere_resumes_and_ends_with_the_uninterrupted_results() {
    let tmp = tempfile::tempdir().unwrap();

    // The uninterrupted run, and how long each of its stages took (from the previous stage's
    // line: the classifier trains beside the surrogate, so its line may come first, and then
    // its time is 0 and the calibration's counts from it).
    let reference = tmp.path().join("reference");
    let started = Instant::now();
    let (status, events) = Running::start(&os(&run_args(&reference))).finish();
    assert!(status.success(), "the reference run failed: {events:?}");
    let mut last = started;
    let mut took = Vec::new();
    for stage in STAGES {
        let (at, _) = events.iter().find(|(_, e)| is_stage(e, stage)).unwrap();
        took.push(at.duration_since(last));
        last = *at;
    }
    let writing = events.last().unwrap().0.duration_since(last);
    let reference = reference.join("results/smoke");

    // Three stops at random inside each stage and one just after it ends, then two while the
    // results and figures are written; a few with SIGINT, the rest with SIGKILL.
    let mut schedule = Schedule(21);
    let mut points = Vec::new();
    for (i, stage) in STAGES.iter().enumerate() {
        let after = i.checked_sub(1).map(|j| STAGES[j]);
        for k in 0..3 {
            points.push(KillPoint {
                after,
                delay: took[i].mul_f64(schedule.uniform(0.1, 0.9)),
                signal: if k == 1 && (stage == &"surrogate" || stage == &"calibrate") {
                    Signal::SIGINT
                } else {
                    Signal::SIGKILL
                },
                what: stage,
            });
        }
        points.push(KillPoint {
            after: Some(stage),
            delay: Duration::from_millis(schedule.uniform(0.0, 30.0) as u64),
            signal: Signal::SIGKILL,
            what: "boundary",
        });
    }
    for _ in 0..2 {
        points.push(KillPoint {
            after: Some("evaluate"),
            delay: writing.mul_f64(schedule.uniform(0.05, 0.9)),
            signal: Signal::SIGKILL,
            what: "results and figures",
        });
    }

    let dir = tmp.path().join("stopped");
    let args = run_args(&dir);
    let mut stopped = 0;
    for point in &points {
        let before = complete_stages(&dir);
        let mut run = Running::start(&os(&args));
        if let Some(stage) = point.after {
            run.wait_for(|e| is_stage(e, stage));
        }
        std::thread::sleep(point.delay);
        let pid = run.child.id();
        let sent = run.stop(point.signal);
        let (status, events) = run.finish();
        let when = format!(
            "stop in {}: {:?} {:?} after {}",
            point.what,
            point.signal,
            point.delay,
            point.after.unwrap_or("the start")
        );

        // It resumed from the last complete stage: what was complete before came from the
        // cache, and everything else was computed.
        for (stage, outcome) in outcomes(&events) {
            let expected = if before.contains(&stage) {
                "cached"
            } else {
                "computed"
            };
            assert_eq!(outcome, expected, "{when}: stage {stage}");
        }
        // What is in place is complete (complete_stages checks the markers), and a results
        // folder, once there, is the finished one.
        let after = complete_stages(&dir);
        assert!(before.is_subset(&after), "{when}: {before:?} → {after:?}");
        let results = dir.join("results/smoke");
        if results.join("metrics.json").exists() {
            assert_same_results(&results, &reference, &when);
        }
        if !sent {
            assert!(status.success(), "{when}: {events:?}");
            continue;
        }
        stopped += 1;
        if point.signal == Signal::SIGINT {
            // Ctrl-C: a clear message, exit status 130, and nothing unfinished left behind.
            assert_eq!(status.code(), Some(130), "{when}: {events:?}");
            assert!(
                events.iter().any(|(_, e)| e["event"] == "interrupted"
                    && e["message"].as_str().unwrap().contains("resume")),
                "{when}: {events:?}"
            );
            let own = format!("-{pid}-");
            let left: Vec<PathBuf> = unfinished(&dir)
                .into_iter()
                .filter(|p| p.to_string_lossy().contains(&own))
                .collect();
            assert_eq!(
                left,
                Vec::<PathBuf>::new(),
                "{when}: left by the interrupted run"
            );
        } else {
            assert!(!status.success(), "{when}: it was killed");
        }
    }
    assert!(
        stopped >= 20,
        "only {stopped} of the stops hit a running process"
    );

    // The run that finishes gives the uninterrupted run's results, and sweeps what the killed
    // processes left half-written.
    let (status, events) = Running::start(&os(&args)).finish();
    assert!(status.success(), "{events:?}");
    assert_same_results(&dir.join("results/smoke"), &reference, "after the stops");
    assert!(
        dir.join("results/smoke/figures")
            .read_dir()
            .unwrap()
            .count()
            > 0
    );
    assert_eq!(unfinished(&dir), Vec::<PathBuf>::new(), "after the stops");
}

#[test]
fn a_killed_generate_leaves_no_dataset_or_the_whole_one() {
    let tmp = tempfile::tempdir().unwrap();
    let generate = |out: &Path| -> Vec<std::ffi::OsString> {
        vec![
            "generate".into(),
            repo().join("experiments/smoke.toml").into(),
            "--out".into(),
            out.into(),
        ]
    };
    let files = |dir: &Path| -> Vec<Vec<u8>> {
        ["manifest.json", "trajectories.parquet"]
            .iter()
            .map(|f| std::fs::read(dir.join(f)).unwrap())
            .collect()
    };
    let reference = tmp.path().join("reference");
    let started = Instant::now();
    let (status, events) = Running::start(&os(&generate(&reference))).finish();
    assert!(status.success(), "{events:?}");
    let took = started.elapsed();

    let out = tmp.path().join("data");
    let mut schedule = Schedule(5);
    let mut stopped = 0;
    for _ in 0..6 {
        let mut run = Running::start(&os(&generate(&out)));
        std::thread::sleep(took.mul_f64(schedule.uniform(0.2, 1.0)));
        stopped += usize::from(run.stop(Signal::SIGKILL));
        run.finish();
        // Either the whole dataset is there, bit for bit, or none of it.
        if out.exists() {
            assert!(
                files(&out) == files(&reference),
                "a partial dataset is in place"
            );
        }
    }
    assert!(
        stopped >= 3,
        "only {stopped} of 6 stops hit a running generate"
    );
    let (status, events) = Running::start(&os(&generate(&out))).finish();
    assert!(status.success(), "{events:?}");
    assert!(files(&out) == files(&reference));
    assert_eq!(unfinished(tmp.path()), Vec::<PathBuf>::new());
}
