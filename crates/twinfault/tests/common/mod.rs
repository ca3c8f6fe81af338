//! What the tests that drive the real binary share: starting it with JSON logs, reading what
//! it reports, and comparing two runs' results with the timings aside.
#![allow(dead_code)] // each test file uses its own part

use std::collections::BTreeSet;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::time::{Duration, Instant};

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use serde_json::Value;

/// Files of `results/NAME` that must not depend on how often the run was stopped.
pub const SAME_FILES: [&str; 4] = [
    "predictions.csv",
    "traces.json",
    "config.resolved.toml",
    "fidelity.csv",
];

pub fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .and_then(Path::parent)
        .expect("crates/twinfault lies two levels below the repository")
}

/// A running `twinfault` whose JSON log lines arrive, with their arrival time, on a channel.
pub struct Running {
    pub child: Child,
    lines: Receiver<(Instant, Value)>,
    events: Vec<(Instant, Value)>,
}

impl Running {
    pub fn start(args: &[&std::ffi::OsStr]) -> Self {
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
    pub fn wait_for(&mut self, done: impl Fn(&Value) -> bool) -> bool {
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
    pub fn stop(&mut self, signal: Signal) -> bool {
        if self.child.try_wait().unwrap().is_some() {
            return false;
        }
        kill(Pid::from_raw(self.child.id() as i32), signal).unwrap();
        true
    }

    /// Waits for the process to end and for the rest of its log.
    pub fn finish(mut self) -> (ExitStatus, Vec<(Instant, Value)>) {
        let status = self.child.wait().unwrap();
        while let Ok(line) = self.lines.recv_timeout(Duration::from_secs(5)) {
            self.events.push(line);
        }
        (status, self.events)
    }
}

pub fn is_stage(event: &Value, stage: &str) -> bool {
    event["event"] == "stage" && event["stage"] == stage
}

/// The stages a log reports, with their outcome (`computed` or `cached`).
pub fn outcomes(events: &[(Instant, Value)]) -> Vec<(String, String)> {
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

pub fn run_args(dir: &Path) -> Vec<std::ffi::OsString> {
    vec![
        "run".into(),
        repo().join("experiments/smoke.toml").into(),
        "--results-dir".into(),
        dir.join("results").into(),
        "--runs-dir".into(),
        dir.join("runs").into(),
    ]
}

pub fn os(args: &[std::ffi::OsString]) -> Vec<&std::ffi::OsStr> {
    args.iter().map(|a| a.as_os_str()).collect()
}

/// Every file and folder under `dir`, relative to it.
pub fn walk(dir: &Path) -> Vec<PathBuf> {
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
pub fn unfinished(dir: &Path) -> Vec<PathBuf> {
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

/// Whether a metrics.json key measures time (which no two runs share) rather than a result.
pub fn is_timing(key: &str) -> bool {
    key.contains("seconds")
        || key.contains("cached")
        || key.ends_with("_us")
        || key == "wall_s"
        || key == "real_time_factor"
}

/// metrics.json without what measures time.
pub fn timeless(v: &Value) -> Value {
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
pub fn differences(a: &Value, b: &Value, at: &str, out: &mut Vec<String>) {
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

pub fn metrics(results: &Path) -> Value {
    let text = std::fs::read_to_string(results.join("metrics.json")).unwrap();
    timeless(&serde_json::from_str(&text).unwrap())
}

/// What a complete `results/smoke` must hold: the same files and metrics as the reference.
pub fn assert_same_results(results: &Path, reference: &Path, when: &str) {
    let mut differ = Vec::new();
    differences(&metrics(results), &metrics(reference), "", &mut differ);
    assert!(
        differ.is_empty(),
        "{when}: metrics.json differs from the uninterrupted run's at {differ:?}"
    );
    for file in SAME_FILES {
        // A sweep writes no fidelity.csv; a file the reference lacks must be absent here too.
        let read = |dir: &Path| std::fs::read(dir.join(file)).ok();
        assert!(
            read(results) == read(reference),
            "{when}: {file} differs from the reference run's (or only one of them has it)"
        );
    }
}
