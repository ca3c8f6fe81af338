//! A dataset directory: `manifest.json` + `trajectories.parquet`, written atomically; or, for a
//! dataset generated in shards, `manifest.json` + `trajectories/part-IIIII-of-NNNNN.parquet`, one
//! file per trajectory range, which any Parquet dataset reader (pyarrow, DuckDB, polars) opens
//! as one table.

use std::path::{Path, PathBuf};

use crate::atomic::{StagedDir, write_atomic_with, write_file_atomic};
use crate::error::DataError;
use crate::parquet_io::{read_trajectories, write_trajectories};
use crate::trajectory::{Dataset, Manifest, SCHEMA_VERSION, Trajectory};

/// File name of the manifest inside a dataset directory.
pub const MANIFEST_FILE: &str = "manifest.json";
/// File name of the trajectory table inside a dataset directory.
pub const TRAJECTORIES_FILE: &str = "trajectories.parquet";
/// Folder of the part files of a dataset written in shards.
pub const PARTS_DIR: &str = "trajectories";

/// The file name of part `index` of `count`.
pub fn part_file_name(index: usize, count: usize) -> String {
    format!("part-{index:05}-of-{count:05}.parquet")
}

/// Parses [`part_file_name`].
fn parse_part_name(name: &str) -> Option<(usize, usize)> {
    let rest = name.strip_prefix("part-")?.strip_suffix(".parquet")?;
    let (i, n) = rest.split_once("-of-")?;
    if i.len() != 5 || n.len() != 5 {
        return None;
    }
    Some((i.parse().ok()?, n.parse().ok()?))
}

/// The part files of the sharded dataset in `dir`, in order, once all of them are written.
/// `Ok(None)` when `dir` has no parts folder; an error names the missing parts.
pub fn complete_parts(dir: &Path) -> Result<Option<Vec<PathBuf>>, DataError> {
    let parts = dir.join(PARTS_DIR);
    if !parts.is_dir() {
        return Ok(None);
    }
    let mut found: Vec<(usize, usize, PathBuf)> = Vec::new();
    let entries = std::fs::read_dir(&parts).map_err(|e| DataError::io(&parts, "cannot list", e))?;
    for entry in entries {
        let entry = entry.map_err(|e| DataError::io(&parts, "cannot list", e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') {
            continue;
        }
        let Some((i, n)) = parse_part_name(&name) else {
            return Err(DataError::Parts {
                path: entry.path(),
                problem: "not a part file; expected part-IIIII-of-NNNNN.parquet".into(),
            });
        };
        found.push((i, n, entry.path()));
    }
    let Some(&(_, count, _)) = found.first() else {
        return Ok(None);
    };
    if let Some((_, other, path)) = found.iter().find(|(_, n, _)| *n != count) {
        return Err(DataError::Parts {
            path: path.clone(),
            problem: format!("a part of {other} beside parts of {count}; expected one sharding"),
        });
    }
    found.sort();
    let missing: Vec<String> = (0..count)
        .filter(|i| !found.iter().any(|(j, _, _)| j == i))
        .map(|i| i.to_string())
        .collect();
    if !missing.is_empty() || found.iter().any(|(i, _, _)| *i >= count) {
        return Err(DataError::Parts {
            path: parts,
            problem: format!(
                "parts {} of {count} are missing (each shard i/{count} writes part i)",
                missing.join(", ")
            ),
        });
    }
    Ok(Some(found.into_iter().map(|(_, _, p)| p).collect()))
}

impl Dataset {
    /// Writes the dataset to `dir`, replacing what was there only once everything is written.
    pub fn write(&self, dir: &Path) -> Result<(), DataError> {
        if let Some(bad) = self.trajectories.iter().find(|t| t.check().is_err()) {
            return Err(DataError::Inconsistent {
                path: dir.to_path_buf(),
                trajectory: bad.id,
                problem: bad.check().unwrap_err(),
            });
        }
        let staged = StagedDir::new(dir)?;
        let manifest_path = staged.path().join(MANIFEST_FILE);
        let json =
            serde_json::to_vec_pretty(&self.manifest).map_err(|source| DataError::Manifest {
                path: manifest_path.clone(),
                source,
            })?;
        std::fs::write(&manifest_path, json)
            .map_err(|e| DataError::io(&manifest_path, "cannot write", e))?;
        write_trajectories(&staged.path().join(TRAJECTORIES_FILE), &self.trajectories)?;
        staged.commit()?;
        Ok(())
    }

    /// Writes this dataset's trajectories as part `index` of `count` of the sharded dataset in
    /// `dir` (`self.manifest` describes the whole dataset; every shard writes the same one).
    /// Each file appears complete or not at all; a manifest that differs from the one another
    /// shard wrote is an error.
    pub fn write_part(&self, dir: &Path, index: usize, count: usize) -> Result<(), DataError> {
        if index >= count {
            return Err(DataError::Parts {
                path: dir.to_path_buf(),
                problem: format!("part {index} of {count}: expected a part below {count}"),
            });
        }
        if self.trajectories.is_empty() {
            return Err(DataError::Parts {
                path: dir.to_path_buf(),
                problem: format!(
                    "part {index} of {count} holds no trajectories; expected at most as many \
                     parts as the dataset's {} trajectories",
                    self.manifest.trajectories
                ),
            });
        }
        if let Some(bad) = self.trajectories.iter().find(|t| t.check().is_err()) {
            return Err(DataError::Inconsistent {
                path: dir.to_path_buf(),
                trajectory: bad.id,
                problem: bad.check().unwrap_err(),
            });
        }
        let manifest_path = dir.join(MANIFEST_FILE);
        let json =
            serde_json::to_vec_pretty(&self.manifest).map_err(|source| DataError::Manifest {
                path: manifest_path.clone(),
                source,
            })?;
        match std::fs::read(&manifest_path) {
            Ok(existing) if existing != json => {
                return Err(DataError::Parts {
                    path: manifest_path,
                    problem: "another shard wrote a different manifest (a different \
                              configuration or twinfault version?); expected the same dataset"
                        .into(),
                });
            }
            Ok(_) => {}
            Err(_) => write_file_atomic(&manifest_path, &json)?,
        }
        let part = dir.join(PARTS_DIR).join(part_file_name(index, count));
        write_atomic_with(&part, |tmp| write_trajectories(tmp, &self.trajectories))
    }

    /// Reads only the manifest of the dataset in `dir`.
    pub fn read_manifest(dir: &Path) -> Result<Manifest, DataError> {
        let path = dir.join(MANIFEST_FILE);
        let text =
            std::fs::read_to_string(&path).map_err(|e| DataError::io(&path, "cannot read", e))?;
        let manifest: Manifest =
            serde_json::from_str(&text).map_err(|source| DataError::Manifest {
                path: path.clone(),
                source,
            })?;
        if manifest.schema_version != SCHEMA_VERSION {
            return Err(DataError::SchemaVersion {
                path,
                found: manifest.schema_version,
                supported: SCHEMA_VERSION,
            });
        }
        Ok(manifest)
    }

    /// Reads the dataset in `dir` and checks it against its manifest.
    pub fn read(dir: &Path) -> Result<Self, DataError> {
        let manifest = Self::read_manifest(dir)?;
        let single = dir.join(TRAJECTORIES_FILE);
        let files = if single.exists() {
            vec![single]
        } else {
            complete_parts(dir)?.unwrap_or(vec![single])
        };
        let mut trajectories: Vec<Trajectory> = Vec::new();
        let mut path = dir.to_path_buf();
        for file in files {
            let part = read_trajectories(&file, manifest.robot.joints.len())?;
            for tr in &part {
                tr.check().map_err(|problem| DataError::Inconsistent {
                    path: file.clone(),
                    trajectory: tr.id,
                    problem,
                })?;
            }
            if let (Some(last), Some(first)) = (trajectories.last(), part.first())
                && last.id >= first.id
            {
                return Err(DataError::Inconsistent {
                    path: file.clone(),
                    trajectory: first.id,
                    problem: format!(
                        "starts at trajectory {} but the part before ends at {}; expected each \
                         part to continue the one before",
                        first.id, last.id
                    ),
                });
            }
            trajectories.extend(part);
            path = file;
        }
        if trajectories.len() != manifest.trajectories {
            return Err(DataError::Inconsistent {
                path,
                trajectory: trajectories.last().map_or(0, |t| t.id),
                problem: format!(
                    "the Parquet data holds {} trajectories but the manifest says {}",
                    trajectories.len(),
                    manifest.trajectories
                ),
            });
        }
        Ok(Self {
            manifest,
            trajectories,
        })
    }
}
