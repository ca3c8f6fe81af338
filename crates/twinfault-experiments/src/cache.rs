//! Cached stages: each stage's output lives in `runs/NAME/cache/STAGE-KEY/`, where KEY hashes
//! exactly the configuration the stage depends on (and the keys of the stages it reads), so a
//! rerun skips what is done and a changed option redoes only what it affects. Processes that
//! share the folder compute each stage once: the first takes the stage's lock
//! (`.STAGE-KEY.lock`), the others wait for it and reuse its output.

use std::path::{Path, PathBuf};

use serde::Serialize;
use sha2::{Digest, Sha256};
use twinfault_data::{StagedDir, lock_beside};

use crate::error::ExperimentError;

/// Name of the file that marks a finished stage directory.
const COMPLETE: &str = ".complete";

/// A stage's cache key: the first 16 hex digits of SHA-256 over the stage name, the twinfault
/// version and the JSON of its inputs.
pub fn stage_key(stage: &str, inputs: &impl Serialize) -> String {
    let json = serde_json::to_string(inputs).expect("configuration types serialize");
    let mut h = Sha256::new();
    h.update(stage.as_bytes());
    h.update([0]);
    h.update(env!("CARGO_PKG_VERSION").as_bytes());
    h.update([0]);
    h.update(json.as_bytes());
    h.finalize()
        .iter()
        .take(8)
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The cache folder of one experiment.
#[derive(Debug, Clone)]
pub struct Cache {
    root: PathBuf,
    /// Whether a missing stage may be computed (`false` for `collect`, which only reads).
    compute: bool,
}

/// Whether a stage ran or came from the cache.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StageOutcome {
    /// Computed now.
    Computed,
    /// Reused from an earlier run.
    Cached,
}

impl Cache {
    /// The cache under `root` (usually `runs/NAME/cache`).
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self {
            root: root.into(),
            compute: true,
        }
    }

    /// The same cache, for reading only: a stage that is not complete is a
    /// [`ExperimentError::NotComputed`] error instead of being computed.
    pub fn read_only(mut self) -> Self {
        self.compute = false;
        self
    }

    /// Where the output of `stage` with `key` lives.
    pub fn dir(&self, stage: &str, key: &str) -> PathBuf {
        self.root.join(format!("{stage}-{key}"))
    }

    /// Where the shards of a stage leave their parts before the stage assembles them.
    pub fn parts_dir(&self, stage: &str, key: &str) -> PathBuf {
        self.root.join(format!("{stage}-{key}.parts"))
    }

    /// Whether the stage's output is complete.
    pub fn is_complete(&self, stage: &str, key: &str) -> bool {
        self.dir(stage, key).join(COMPLETE).exists()
    }

    /// Returns the stage's directory, computing it first unless a complete copy exists and
    /// `force` is false. `compute` fills a staging directory that is moved into place only when
    /// it returns `Ok`, so an interrupted stage leaves nothing behind and reruns cleanly.
    pub fn run(
        &self,
        stage: &str,
        key: &str,
        force: bool,
        compute: impl FnOnce(&Path) -> Result<(), ExperimentError>,
    ) -> Result<(PathBuf, StageOutcome), ExperimentError> {
        let dir = self.dir(stage, key);
        if !force && dir.join(COMPLETE).exists() {
            return Ok((dir, StageOutcome::Cached));
        }
        if !self.compute {
            return Err(ExperimentError::NotComputed {
                what: stage.to_string(),
                dir,
                hint: "run every shard first (`twinfault run CONFIG --shard i/n`, i = 0..n)".into(),
            });
        }
        // One process computes a stage; others that need it wait, then take its output. A
        // killed holder's lock goes with its process, and its staging folder is never read.
        let _lock = lock_beside(&dir, "lock", |path| {
            twinfault_data::log::event(
                "waiting",
                &format!(
                    "{stage}: another process is computing it; waiting for it (lock {})",
                    path.display()
                ),
                &[("stage", serde_json::Value::from(stage))],
            );
        })?;
        if !force && dir.join(COMPLETE).exists() {
            return Ok((dir, StageOutcome::Cached));
        }
        let staged = StagedDir::new(&dir)?;
        compute(staged.path())?;
        let marker = staged.path().join(COMPLETE);
        std::fs::write(&marker, key)
            .map_err(|e| ExperimentError::io(&marker, "cannot write", e))?;
        staged.commit()?;
        Ok((dir, StageOutcome::Computed))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_change_with_inputs_and_stages_are_reused() {
        assert_eq!(stage_key("a", &[1, 2]), stage_key("a", &[1, 2]));
        assert_ne!(stage_key("a", &[1, 2]), stage_key("a", &[1, 3]));
        assert_ne!(stage_key("a", &[1, 2]), stage_key("b", &[1, 2]));
        let tmp = tempfile::tempdir().unwrap();
        let cache = Cache::new(tmp.path());
        let mut runs = 0;
        for _ in 0..2 {
            let (dir, _) = cache
                .run("s", "k", false, |d| {
                    runs += 1;
                    std::fs::write(d.join("x"), "1").map_err(|e| ExperimentError::io(d, "w", e))
                })
                .unwrap();
            assert!(dir.join("x").exists());
        }
        assert_eq!(runs, 1);
        // A failing stage leaves no directory behind.
        let err = cache.run("t", "k", false, |_| {
            Err(ExperimentError::Format {
                path: "x".into(),
                problem: "boom".into(),
            })
        });
        assert!(err.is_err() && !cache.dir("t", "k").exists());
        let (_, outcome) = cache.run("s", "k", true, |_| Ok(())).unwrap();
        assert_eq!(outcome, StageOutcome::Computed);
    }

    #[test]
    fn racing_runs_of_one_stage_compute_it_once() {
        // Each thread opens the lock file itself, so they contend as processes do.
        let tmp = tempfile::tempdir().unwrap();
        let computed = std::sync::atomic::AtomicUsize::new(0);
        let outcomes: Vec<StageOutcome> = std::thread::scope(|scope| {
            let handles: Vec<_> = (0..4)
                .map(|_| {
                    scope.spawn(|| {
                        let cache = Cache::new(tmp.path());
                        let (dir, outcome) = cache
                            .run("s", "k", false, |d| {
                                computed.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                                std::thread::sleep(std::time::Duration::from_millis(200));
                                std::fs::write(d.join("x"), "1")
                                    .map_err(|e| ExperimentError::io(d, "w", e))
                            })
                            .unwrap();
                        assert!(dir.join("x").exists());
                        outcome
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        assert_eq!(computed.into_inner(), 1);
        let fresh = outcomes
            .iter()
            .filter(|&&o| o == StageOutcome::Computed)
            .count();
        assert_eq!(fresh, 1, "{outcomes:?}");
    }
}
