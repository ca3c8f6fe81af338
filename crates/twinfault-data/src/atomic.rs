//! Atomic writes: a file or a whole directory appears complete or not at all.
//!
//! Work in progress lives beside its target under a dot name that no reader opens
//! (`.NAME.partial-HOST-PID-XXXXXX`). A process killed outright (SIGKILL, a lost node) leaves such
//! a folder behind; the next [`StagedDir::new`] for the same target on the same host removes the
//! ones whose process is gone. A process that is asked to stop (Ctrl-C, SIGTERM) removes its own
//! with [`abandon_staged`] before it exits.

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};

use crate::error::DataError;

/// Staging folders and temporary files of this process that are not yet in place.
static LIVE: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

fn live() -> MutexGuard<'static, Vec<PathBuf>> {
    // A panic elsewhere while the list was held leaves it usable: it is only a list of paths.
    LIVE.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn forget(path: &Path, list: &mut Vec<PathBuf>) {
    list.retain(|p| p != path);
}

/// Removes every staging folder and temporary file this process has not moved into place, and
/// keeps any from being moved into place afterwards; returns how many it removed. For a signal
/// handler that is about to end the process: what was finished stays, what was not is gone.
pub fn abandon_staged() -> usize {
    let mut list = live();
    let n = list.len();
    let doomed: Vec<PathBuf> = list.drain(..).collect();
    // Best effort: the process is ending, and a leftover is swept by the next run. Other
    // threads run on while this one sweeps, and one that was writing into a staging folder can
    // recreate it (`create_dir_all` of a subfolder) just after its removal: a second pass a
    // moment later catches that.
    for pass in 0..2 {
        if pass > 0 {
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        for p in &doomed {
            let _ = if p.is_dir() {
                fs::remove_dir_all(p)
            } else {
                fs::remove_file(p)
            };
        }
    }
    // Held until the process exits, so no commit can start after the sweep.
    std::mem::forget(list);
    n
}

/// Writes `bytes` to `path` through a temporary file in the same directory and a rename, so that
/// an interrupted write never leaves a truncated file behind.
pub fn write_file_atomic(path: &Path, bytes: &[u8]) -> Result<(), DataError> {
    write_atomic_with(path, |tmp| {
        fs::write(tmp, bytes).map_err(|e| DataError::io(tmp, "cannot write", e))
    })
}

/// Like [`write_file_atomic`], for a writer that creates its file itself: `write` fills a
/// temporary file beside `path` (given by its path), which replaces `path` once `write` returns
/// `Ok` and the data is on disk.
pub fn write_atomic_with(
    path: &Path,
    write: impl FnOnce(&Path) -> Result<(), DataError>,
) -> Result<(), DataError> {
    let dir = parent_dir(path);
    // The folder and the file are created and listed under the lock, so a stop request can
    // neither fall between the two nor see the folder recreated after its sweep.
    let mut list = live();
    fs::create_dir_all(&dir).map_err(|e| DataError::io(&dir, "cannot create directory", e))?;
    let tmp = tempfile::NamedTempFile::new_in(&dir)
        .map_err(|e| DataError::io(&dir, "cannot create a temporary file", e))?;
    let tmp_path = tmp.path().to_path_buf();
    list.push(tmp_path.clone());
    drop(list);
    let written = write(&tmp_path).and_then(|()| {
        fs::File::open(&tmp_path)
            .and_then(|f| f.sync_all())
            .map_err(|e| DataError::io(&tmp_path, "cannot write", e))
    });
    let mut list = live();
    forget(&tmp_path, &mut list);
    written?;
    tmp.persist(path)
        .map_err(|e| DataError::io(path, "cannot move the finished file into place", e.error))?;
    Ok(())
}

/// An exclusive lock on a file beside a target, held until dropped, so that processes sharing
/// a folder (two runs on one machine, array jobs on a cluster's shared disk) take turns. The
/// operating system releases it when its process ends, killed or not, so a dead holder never
/// blocks anyone. On a filesystem without locks the lock is a no-op.
#[derive(Debug)]
pub struct TargetLock {
    _file: Option<fs::File>,
}

/// Takes the lock `.NAME.SUFFIX` beside `target`, calling `on_wait` once first if another
/// process holds it (then it waits for it).
pub fn lock_beside(
    target: &Path,
    suffix: &str,
    on_wait: impl FnOnce(&Path),
) -> Result<TargetLock, DataError> {
    let (parent, name) = beside(target)?;
    let path = parent.join(format!(".{name}.{suffix}"));
    let file = fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(|e| DataError::io(&path, "cannot open the lock file", e))?;
    match file.try_lock() {
        Ok(()) => {}
        Err(fs::TryLockError::WouldBlock) => {
            on_wait(&path);
            file.lock()
                .map_err(|e| DataError::io(&path, "cannot lock", e))?;
        }
        Err(fs::TryLockError::Error(e)) if e.kind() == std::io::ErrorKind::Unsupported => {
            return Ok(TargetLock { _file: None });
        }
        Err(fs::TryLockError::Error(e)) => return Err(DataError::io(&path, "cannot lock", e)),
    }
    Ok(TargetLock { _file: Some(file) })
}

/// `HOST-PID`, the part of a staging name that says whose it is; `None` where the host name is
/// unknown (then nothing is swept, since a folder's owner cannot be told apart).
fn owner_tag(pid: u32) -> Option<String> {
    let host = fs::read_to_string("/proc/sys/kernel/hostname").ok()?;
    let host: String = host
        .trim()
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    (!host.is_empty()).then(|| format!("{host}-{pid}"))
}

/// Removes the staging folders beside `target` left by processes of this host that no longer
/// run. A folder of a live process, or of another host (a shared runs folder on a cluster), is
/// left alone.
fn sweep_stale(parent: &Path, name: &str) {
    let Some(mine) = owner_tag(std::process::id()) else {
        return;
    };
    let host = &mine[..mine.rfind('-').unwrap_or(0)];
    let prefix = format!(".{name}.partial-{host}-");
    let Ok(entries) = fs::read_dir(parent) else {
        return;
    };
    for entry in entries.flatten() {
        let file = entry.file_name();
        let Some(rest) = file.to_str().and_then(|f| f.strip_prefix(&prefix)) else {
            continue;
        };
        let Some(pid) = rest.split('-').next().and_then(|p| p.parse::<u32>().ok()) else {
            continue;
        };
        if pid != std::process::id() && !Path::new("/proc").join(pid.to_string()).exists() {
            let _ = fs::remove_dir_all(entry.path());
        }
    }
}

/// A directory being filled; [`StagedDir::commit`] moves it to its final place in one rename.
/// Dropped without commit, the partial directory is removed.
#[derive(Debug)]
pub struct StagedDir {
    tmp: Option<tempfile::TempDir>,
    target: PathBuf,
}

impl StagedDir {
    /// Starts a staging directory beside `target` (same filesystem, so the final rename is atomic).
    pub fn new(target: &Path) -> Result<Self, DataError> {
        let (parent, name) = beside(target)?;
        sweep_stale(&parent, &name);
        let owner = owner_tag(std::process::id()).unwrap_or_else(|| "unknown".into());
        let mut list = live();
        let tmp = tempfile::Builder::new()
            .prefix(&format!(".{name}.partial-{owner}-"))
            .tempdir_in(&parent)
            .map_err(|e| DataError::io(&parent, "cannot create a staging directory", e))?;
        list.push(tmp.path().to_path_buf());
        drop(list);
        Ok(Self {
            tmp: Some(tmp),
            target: target.to_path_buf(),
        })
    }

    /// Where to write the files.
    pub fn path(&self) -> &Path {
        self.tmp.as_ref().expect("not committed yet").path()
    }

    /// Replaces `target` by the staged directory. An existing `target` is moved aside first and
    /// removed after the rename.
    pub fn commit(mut self) -> Result<PathBuf, DataError> {
        // Another process committing the same target waits for this one (and this one for it):
        // two renames onto one name at once could fail or move the other's output away.
        let _turn = lock_beside(&self.target, "commit-lock", |_| {})?;
        // Held across the renames: a stop request waits for them, then finds nothing to remove.
        let mut list = live();
        let tmp = self.tmp.take().expect("not committed yet").keep();
        forget(&tmp, &mut list);
        let mut old = None;
        if self.target.exists() {
            let aside = tmp.with_extension("old");
            fs::rename(&self.target, &aside).map_err(|e| {
                DataError::io(&self.target, "cannot move the previous output aside", e)
            })?;
            old = Some(aside);
        }
        fs::rename(&tmp, &self.target).map_err(|e| {
            DataError::io(
                &self.target,
                "cannot move the finished output into place",
                e,
            )
        })?;
        if let Some(old) = old {
            fs::remove_dir_all(&old).map_err(|e| DataError::io(&old, "cannot remove", e))?;
        }
        Ok(self.target.clone())
    }
}

impl Drop for StagedDir {
    fn drop(&mut self) {
        // Not committed: the folder removes itself, and is no longer this process's to abandon.
        if let Some(tmp) = &self.tmp {
            forget(tmp.path(), &mut live());
        }
    }
}

/// The folder `target` lies in (created if missing) and its file name, for the staging folders
/// and locks kept beside it.
fn beside(target: &Path) -> Result<(PathBuf, String), DataError> {
    let parent = parent_dir(target);
    fs::create_dir_all(&parent)
        .map_err(|e| DataError::io(&parent, "cannot create directory", e))?;
    let name = target
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    Ok((parent, name))
}

fn parent_dir(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn staged_dir_appears_only_on_commit() {
        let root = tempfile::tempdir().unwrap();
        let target = root.path().join("out");
        {
            let staged = StagedDir::new(&target).unwrap();
            fs::write(staged.path().join("a.txt"), "1").unwrap();
            assert!(!target.exists());
        } // dropped: nothing left behind
        assert_eq!(fs::read_dir(root.path()).unwrap().count(), 0);
        let staged = StagedDir::new(&target).unwrap();
        fs::write(staged.path().join("a.txt"), "2").unwrap();
        staged.commit().unwrap();
        assert_eq!(fs::read_to_string(target.join("a.txt")).unwrap(), "2");
        // Replacing keeps only the new content.
        let staged = StagedDir::new(&target).unwrap();
        fs::write(staged.path().join("b.txt"), "3").unwrap();
        staged.commit().unwrap();
        assert!(!target.join("a.txt").exists() && target.join("b.txt").exists());
        // The target and the (empty, reusable) lock file that orders commits onto it.
        let mut names: Vec<String> = fs::read_dir(root.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(names, [".out.commit-lock", "out"]);
    }

    #[test]
    fn staging_folders_of_dead_processes_on_this_host_are_swept_and_no_others() {
        let Some(mine) = owner_tag(std::process::id()) else {
            return; // no host name here: nothing is ever swept
        };
        let host = &mine[..mine.rfind('-').unwrap()];
        // A process that has ended: its id names no running process (until it is reused).
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        let root = tempfile::tempdir().unwrap();
        let leftovers = [
            format!(".out.partial-{host}-{dead}-aaaaaa"),
            format!(".out.partial-{host}-{dead}-bbbbbb.old"),
        ];
        let kept = [
            format!(".out.partial-{mine}-cccccc"),
            format!(".out.partial-otherhost-{dead}-dddddd"),
            format!(".other.partial-{host}-{dead}-eeeeee"),
        ];
        for name in leftovers.iter().chain(&kept) {
            fs::create_dir(root.path().join(name)).unwrap();
            fs::write(root.path().join(name).join("half.parquet"), "x").unwrap();
        }
        let staged = StagedDir::new(&root.path().join("out")).unwrap();
        for name in &leftovers {
            assert!(!root.path().join(name).exists(), "{name} was not swept");
        }
        for name in &kept {
            assert!(root.path().join(name).exists(), "{name} was swept");
        }
        let own = staged.path().file_name().unwrap().to_str().unwrap();
        assert!(own.starts_with(&format!(".out.partial-{mine}-")), "{own}");
    }

    #[test]
    fn atomic_file_replaces_content() {
        let root = tempfile::tempdir().unwrap();
        let p = root.path().join("sub/x.json");
        write_file_atomic(&p, b"one").unwrap();
        write_file_atomic(&p, b"two").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"two");
        assert_eq!(fs::read_dir(root.path().join("sub")).unwrap().count(), 1);
    }
}
