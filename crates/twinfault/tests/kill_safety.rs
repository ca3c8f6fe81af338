//! Kill safety, from outside the process: `run` and `generate` are stopped with SIGKILL (and
//! `run` also with SIGINT) at points drawn at random inside every stage, at every stage boundary
//! and while the results and figures are written. After each stop nothing half-written may look
//! complete; the next run must resume from the last complete stage; and the run that finally
//! finishes must give the same results as one that was never interrupted.
#![cfg(unix)]

use std::collections::BTreeSet;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::time::{Duration, Instant};

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use serde_json::Value;

/// The stages of `run`, in order, as its log names them.
const STAGES: [&str; 6] = twinfault_experiments::Stage::NAMES;

/// Files of `results/NAME` that must not depend on how often the run was stopped.
const SAME_FILES: [&str; 4] = [
    "predictions.csv",
    "traces.json",
    "config.resolved.toml",
    "fidelity.csv",
];

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .and_then(Path::parent)
        .expect("crates/twinfault lies two levels below the repository")
}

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

/// A running `twinfault` whose JSON log lines arrive, with their arrival time, on a channel.
struct Running {
    child: Child,
    lines: Receiver<(Instant, Value)>,
    events: Vec<(Instant, Value)>,
}

impl Running {
    fn start(args: &[&std::ffi::OsStr]) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_twinfault"))
            .args(["--log-format", "json", "--threads", "2"])
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("the binary starts");
        let stderr = child.stderr.take().unwrap();
        let (tx, lines) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines() {
                let Ok(line) = line else { break };
                // A line that is not JSON (a panic message, say) is kept as text.
                let event = serde_json::from_str(&line).unwrap_or(Value::String(line));
                if tx.send((Instant::now(), event)).is_err() {
                    break;
                }
            }
        });
        Self {
            child,
            lines,
            events: Vec::new(),
        }
    }

    /// Waits until `done` holds for a log line (or the process ends); true if it held.
    fn wait_for(&mut self, done: impl Fn(&Value) -> bool) -> bool {
        let deadline = Instant::now() + Duration::from_secs(600);
        while Instant::now() < deadline {
            match self.lines.recv_timeout(Duration::from_millis(50)) {
                Ok((at, event)) => {
                    let hit = done(&event);
                    self.events.push((at, event));
                    if hit {
                        return true;
                    }
                }
                Err(RecvTimeoutError::Disconnected) => return false,
                Err(RecvTimeoutError::Timeout) => {}
            }
        }
        panic!("no progress in 600 s: {:?}", self.events);
    }

    /// Sends `signal` unless the process has already ended; true if it was still running.
    fn stop(&mut self, signal: Signal) -> bool {
        if self.child.try_wait().unwrap().is_some() {
            return false;
        }
        kill(Pid::from_raw(self.child.id() as i32), signal).unwrap();
        true
    }

    /// Waits for the process to end and for the rest of its log.
    fn finish(mut self) -> (ExitStatus, Vec<(Instant, Value)>) {
        let status = self.child.wait().unwrap();
        while let Ok(line) = self.lines.recv_timeout(Duration::from_secs(5)) {
            self.events.push(line);
        }
        (status, self.events)
    }
}

fn is_stage(event: &Value, stage: &str) -> bool {
    event["event"] == "stage" && event["stage"] == stage
}

/// The stages a log reports, with their outcome (`computed` or `cached`).
fn outcomes(events: &[(Instant, Value)]) -> Vec<(String, String)> {
    events
        .iter()
        .filter(|(_, e)| e["event"] == "stage")
        .map(|(_, e)| {
            (
                e["stage"].as_str().unwrap().to_owned(),
                e["outcome"].as_str().unwrap().to_owned(),
            )
        })
        .collect()
}

fn run_args(dir: &Path) -> Vec<std::ffi::OsString> {
    vec![
        "run".into(),
        repo().join("experiments/smoke.toml").into(),
        "--results-dir".into(),
        dir.join("results").into(),
        "--runs-dir".into(),
        dir.join("runs").into(),
    ]
}

fn os(args: &[std::ffi::OsString]) -> Vec<&std::ffi::OsStr> {
    args.iter().map(|a| a.as_os_str()).collect()
}

/// Every file and folder under `dir`, relative to it.
fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            out.push(path.strip_prefix(dir).unwrap().to_path_buf());
            if entry.file_type().unwrap().is_dir() {
                todo.push(path);
            }
        }
    }
    out.sort();
    out
}

/// Unfinished outputs: staging folders and temporary files, which no reader opens.
fn unfinished(dir: &Path) -> Vec<PathBuf> {
    walk(dir)
        .into_iter()
        .filter(|p| {
            p.components().any(|c| {
                let c = c.as_os_str().to_string_lossy();
                c.contains(".partial-") || c.starts_with(".tmp")
            })
        })
        .collect()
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

/// Whether a metrics.json key measures time (which no two runs share) rather than a result.
fn is_timing(key: &str) -> bool {
    key.contains("seconds")
        || key.contains("cached")
        || key.ends_with("_us")
        || key == "wall_s"
        || key == "real_time_factor"
}

/// metrics.json without what measures time.
fn timeless(v: &Value) -> Value {
    match v {
        Value::Object(map) => Value::Object(
            map.iter()
                .filter(|(k, _)| !is_timing(k))
                .map(|(k, v)| (k.clone(), timeless(v)))
                .collect(),
        ),
        Value::Array(items) => Value::Array(items.iter().map(timeless).collect()),
        other => other.clone(),
    }
}

/// The JSON paths at which `a` and `b` differ, with both values.
fn differences(a: &Value, b: &Value, at: &str, out: &mut Vec<String>) {
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            for k in x.keys().chain(y.keys()).collect::<BTreeSet<_>>() {
                let (va, vb) = (&x.get(k), &y.get(k));
                match (va, vb) {
                    (Some(va), Some(vb)) => differences(va, vb, &format!("{at}.{k}"), out),
                    _ => out.push(format!("{at}.{k}: {va:?} / {vb:?}")),
                }
            }
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => {
            for (i, (va, vb)) in x.iter().zip(y).enumerate() {
                differences(va, vb, &format!("{at}[{i}]"), out);
            }
        }
        _ if a != b => out.push(format!("{at}: {a} / {b}")),
        _ => {}
    }
}

fn metrics(results: &Path) -> Value {
    let text = std::fs::read_to_string(results.join("metrics.json")).unwrap();
    timeless(&serde_json::from_str(&text).unwrap())
}

/// What a complete `results/smoke` must hold: the same files and metrics as the reference.
fn assert_same_results(results: &Path, reference: &Path, when: &str) {
    let mut differ = Vec::new();
    differences(&metrics(results), &metrics(reference), "", &mut differ);
    assert!(
        differ.is_empty(),
        "{when}: metrics.json differs from the uninterrupted run's at {differ:?}"
    );
    for file in SAME_FILES {
        assert!(
            std::fs::read(results.join(file)).unwrap()
                == std::fs::read(reference.join(file)).unwrap(),
            "{when}: {file} differs from the uninterrupted run's"
        );
    }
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

    // The uninterrupted run, and how long each of its stages took.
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
