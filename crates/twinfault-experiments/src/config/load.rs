//! Loading a configuration file: the `extends` chain merged under it, `--set` overrides laid
//! on top, relative paths resolved against the file that wrote them, and the provenance of it all.

use std::path::{Path, PathBuf};

use super::hint::parse_error;
use super::{ConfigProvenance, EXTENDS_KEY, Experiment, ExperimentConfig};
use crate::error::ExperimentError;

impl ExperimentConfig {
    /// Reads, validates and resolves an experiment file.
    pub fn load(path: &Path) -> Result<Experiment, ExperimentError> {
        Self::load_with(path, &[])
    }

    /// [`load`](Self::load) with `extends` resolved and `overrides` (`section.key=value`, the
    /// value in TOML syntax, a bare word taken as a string) merged in before the configuration
    /// is checked, so they meet the same unknown-key and range checks as the file.
    pub fn load_with(path: &Path, overrides: &[String]) -> Result<Experiment, ExperimentError> {
        let text = read_config(path)?;
        let table = parse_table(&text, path)?;
        if !table.contains_key(EXTENDS_KEY) && overrides.is_empty() {
            // The plain path keeps TOML's line and column in every error.
            let mut exp = Self::from_toml(&text, path)?;
            exp.provenance.source_commit = source_commit();
            return Ok(exp);
        }
        let mut extends = Vec::new();
        let top_dir = path.parent().unwrap_or(Path::new(""));
        let mut table = resolve_extends(table, path, top_dir, &mut extends)?;
        for o in overrides {
            apply_override(&mut table, o, path)?;
        }
        let config: ExperimentConfig = table
            .try_into()
            .map_err(|source| parse_error(source, path))?;
        let mut exp = config.resolved_and_checked(path)?;
        exp.provenance = ConfigProvenance {
            extends,
            overrides: overrides.to_vec(),
            source_commit: source_commit(),
        };
        Ok(exp)
    }

    /// Parses and validates TOML text; `path` locates relative paths and names the file in errors.
    pub fn from_toml(text: &str, path: &Path) -> Result<Experiment, ExperimentError> {
        let config: ExperimentConfig =
            toml::from_str(text).map_err(|source| parse_error(source, path))?;
        config.resolved_and_checked(path)
    }

    /// Makes the relative paths absolute against `path`'s folder, then [`check`](Self::check)s.
    fn resolved_and_checked(mut self, path: &Path) -> Result<Experiment, ExperimentError> {
        let base = path.parent().unwrap_or(Path::new("."));
        self.robot.urdf = resolve(base, &self.robot.urdf);
        if let Some(real) = &mut self.real {
            real.recordings = resolve(base, &real.recordings);
        }
        self.check(path)
    }
}

fn read_config(path: &Path) -> Result<String, ExperimentError> {
    std::fs::read_to_string(path)
        .map_err(|e| ExperimentError::io(path, "cannot read the experiment configuration", e))
}

fn parse_table(text: &str, path: &Path) -> Result<toml::Table, ExperimentError> {
    text.parse::<toml::Table>()
        .map_err(|source| parse_error(source, path))
}

/// The paths inside a configuration, relative to its own file.
const PATH_KEYS: [(&str, &str); 2] = [("robot", "urdf"), ("real", "recordings")];

/// `table` with the chain of files it extends merged under it (the nearer file wins, tables
/// merge key by key); `chain` receives the files in order. Relative paths stay relative to the
/// file that wrote them: an extended file's are rewritten for `top_dir`, the folder of the file
/// loaded, against which every relative path is resolved afterwards (unchanged when both files
/// share a folder, so an experiment and the one it extends share their cached stages).
fn resolve_extends(
    mut table: toml::Table,
    path: &Path,
    top_dir: &Path,
    chain: &mut Vec<PathBuf>,
) -> Result<toml::Table, ExperimentError> {
    let base_dir = path.parent().unwrap_or(Path::new(""));
    if base_dir != top_dir {
        absolutize_paths(&mut table, base_dir);
    }
    let Some(parent) = table.remove(EXTENDS_KEY) else {
        return Ok(table);
    };
    let Some(parent) = parent.as_str() else {
        return Err(ExperimentError::invalid(
            path,
            EXTENDS_KEY,
            format!("{parent}: expected the path of another configuration, as a string"),
        ));
    };
    let parent = resolve(base_dir, Path::new(parent));
    if parent == path || chain.contains(&parent) {
        return Err(ExperimentError::invalid(
            path,
            EXTENDS_KEY,
            format!("{}: extends itself (a cycle)", parent.display()),
        ));
    }
    if !parent.is_file() {
        return Err(ExperimentError::invalid(
            path,
            EXTENDS_KEY,
            format!("{}: no such configuration file", parent.display()),
        ));
    }
    chain.push(parent.clone());
    let text = read_config(&parent)?;
    let base = resolve_extends(parse_table(&text, &parent)?, &parent, top_dir, chain)?;
    Ok(merge(base, table))
}

/// The relative paths of `table` made absolute against `dir` (the folder of its file).
fn absolutize_paths(table: &mut toml::Table, dir: &Path) {
    for (section, key) in PATH_KEYS {
        if let Some(toml::Value::Table(t)) = table.get_mut(section)
            && let Some(toml::Value::String(p)) = t.get_mut(key)
        {
            let joined = resolve(dir, Path::new(p.as_str()));
            *p = std::path::absolute(&joined)
                .unwrap_or(joined)
                .to_string_lossy()
                .into_owned();
        }
    }
}

/// `over` laid on `base`: tables merge key by key, anything else replaces.
fn merge(mut base: toml::Table, over: toml::Table) -> toml::Table {
    for (k, v) in over {
        match (base.remove(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => {
                base.insert(k, toml::Value::Table(merge(b, o)));
            }
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
    base
}

/// Sets `section.key=value` in `table`; the value is parsed as TOML, a bare word is a string.
fn apply_override(table: &mut toml::Table, o: &str, path: &Path) -> Result<(), ExperimentError> {
    let bad = |problem: String| ExperimentError::invalid(path, format!("--set {o}"), problem);
    let Some((key, value)) = o.split_once('=') else {
        return Err(bad("expected KEY=VALUE, e.g. bank.q_scale=2.0".into()));
    };
    let parts: Vec<&str> = key.trim().split('.').map(str::trim).collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(bad(format!(
            "`{key}`: expected a dotted key such as bank.q_scale"
        )));
    }
    let value = value.trim();
    let value = match format!("v = {value}").parse::<toml::Table>() {
        Ok(mut t) => t.remove("v").unwrap_or(toml::Value::String(value.into())),
        Err(_) => toml::Value::String(value.into()),
    };
    let Some((last, sections)) = parts.split_last() else {
        return Err(bad("expected a key".into()));
    };
    let mut at = table;
    for (i, part) in sections.iter().enumerate() {
        let entry = at
            .entry((*part).to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        match entry {
            toml::Value::Table(t) => at = t,
            other => {
                return Err(bad(format!(
                    "`{}` is a {}, not a section",
                    parts[..=i].join("."),
                    other.type_str()
                )));
            }
        }
    }
    at.insert((*last).to_string(), value);
    Ok(())
}

/// `git rev-parse HEAD` of the source tree this binary was built from, when it is a git
/// checkout and git is installed.
fn source_commit() -> Option<String> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .current_dir(dir)
        .output()
        .ok()?;
    let commit = String::from_utf8(out.stdout).ok()?.trim().to_string();
    (out.status.success() && commit.len() == 40).then_some(commit)
}

fn resolve(base: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        base.join(p)
    }
}
