//! `twinfault pool`: the folds of a cross-fitted experiment (each tested on its own fold of the
//! real runs, with what is identified from real runs fitted on the other folds) pooled into one
//! out-of-fold result: per test set and method the summed counts and confusion matrices, with
//! Wilson intervals. Every fold must have the set, the method and the same labels; a real run
//! tested in two folds is an error (the folds would not be disjoint).

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::{self, Write as _};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::ExperimentError;
use crate::results::{Metrics, files, parse_predictions_csv, read_json, wilson_interval};

/// One method on one test set, pooled over the folds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PooledMethod {
    /// Correct over all folds.
    pub correct: usize,
    /// Trajectories over all folds.
    pub n: usize,
    /// `correct / n`.
    pub accuracy: f64,
    /// 95 % Wilson interval.
    pub accuracy_ci95: [f64; 2],
    /// Per fold, `correct/n`.
    pub folds: Vec<String>,
    /// Summed confusion matrix (rows true, columns predicted, the set's label order).
    pub confusion: Vec<Vec<usize>>,
}

/// One test set pooled over the folds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PooledSet {
    /// Label names, in confusion order.
    pub labels: Vec<String>,
    /// Per method.
    pub methods: BTreeMap<String, PooledMethod>,
}

/// The pooled result (`pooled.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pooled {
    /// The folds' results folders, in the order given.
    pub folds: Vec<PathBuf>,
    /// The folds' experiment names.
    pub experiments: Vec<String>,
    /// Per test set present in every fold.
    pub test_sets: BTreeMap<String, PooledSet>,
}

/// Pools the results folders `folds` (at least 2).
pub fn pool(folds: &[PathBuf]) -> Result<Pooled, ExperimentError> {
    if folds.len() < 2 {
        return Err(ExperimentError::Option {
            option: "FOLDS".into(),
            problem: format!("expected at least 2 results folders, got {}", folds.len()),
        });
    }
    let metrics: Vec<Metrics> = folds
        .iter()
        .map(|d| read_json(&d.join(files::METRICS)))
        .collect::<Result<_, _>>()?;
    check_disjoint(folds)?;
    let first = &metrics[0];
    let mut test_sets = BTreeMap::new();
    for (set, t) in &first.test_sets {
        let Some(all) = metrics
            .iter()
            .map(|m| m.test_sets.get(set))
            .collect::<Option<Vec<_>>>()
        else {
            continue;
        };
        if let Some(i) = (1..all.len()).find(|&i| all[i].labels != t.labels) {
            return Err(ExperimentError::Format {
                path: folds[i].join(files::METRICS),
                problem: format!(
                    "test set {set}: labels {:?}, the first fold has {:?}",
                    all[i].labels, t.labels
                ),
            });
        }
        let mut methods = BTreeMap::new();
        for method in t.methods.keys() {
            let Some(per_fold) = all
                .iter()
                .map(|s| s.methods.get(method))
                .collect::<Option<Vec<_>>>()
            else {
                continue;
            };
            let k = t.labels.len();
            let mut confusion = vec![vec![0; k]; k];
            let (mut correct, mut n) = (0, 0);
            let mut counts = Vec::new();
            for (fold, m) in all.iter().zip(&per_fold) {
                // A physics bank may see part of a set: its own count, else the set's.
                let seen = m.extra.evaluated_trajectories.unwrap_or(fold.n);
                correct += m.correct;
                n += seen;
                counts.push(format!("{}/{seen}", m.correct));
                for (row, fold_row) in confusion.iter_mut().zip(&m.confusion) {
                    for (c, v) in row.iter_mut().zip(fold_row) {
                        *c += v;
                    }
                }
            }
            let (lo, hi) = wilson_interval(correct, n);
            methods.insert(
                method.clone(),
                PooledMethod {
                    correct,
                    n,
                    accuracy: if n == 0 {
                        0.0
                    } else {
                        correct as f64 / n as f64
                    },
                    accuracy_ci95: [lo, hi],
                    folds: counts,
                    confusion,
                },
            );
        }
        test_sets.insert(
            set.clone(),
            PooledSet {
                labels: t.labels.clone(),
                methods,
            },
        );
    }
    Ok(Pooled {
        folds: folds.to_vec(),
        experiments: metrics.iter().map(|m| m.experiment.clone()).collect(),
        test_sets,
    })
}

/// Fails when one real run appears in the predictions of two folds.
fn check_disjoint(folds: &[PathBuf]) -> Result<(), ExperimentError> {
    let mut seen: BTreeMap<(String, u32), usize> = BTreeMap::new();
    for (f, dir) in folds.iter().enumerate() {
        let path = dir.join(files::PREDICTIONS);
        let text = std::fs::read_to_string(&path)
            .map_err(|e| ExperimentError::io(&path, "cannot read", e))?;
        let runs: BTreeSet<(String, u32)> = parse_predictions_csv(&text, &path)?
            .into_iter()
            .filter(|p| p.set.starts_with("real"))
            .map(|p| (p.set, p.trajectory))
            .collect();
        for run in runs {
            if let Some(&other) = seen.get(&run) {
                return Err(ExperimentError::Format {
                    path,
                    problem: format!(
                        "{} trajectory {} is also tested in {}: the folds are not disjoint",
                        run.0,
                        run.1,
                        folds[other].display()
                    ),
                });
            }
            seen.insert(run, f);
        }
    }
    Ok(())
}

impl Pooled {
    /// Writes `pooled.json` and `report.md` into `out`.
    pub fn write(&self, out: &Path) -> Result<(), ExperimentError> {
        std::fs::create_dir_all(out).map_err(|e| ExperimentError::io(out, "cannot create", e))?;
        crate::results::write_json(&out.join("pooled.json"), self)?;
        twinfault_data::write_file_atomic(&out.join("report.md"), self.to_string().as_bytes())?;
        Ok(())
    }
}

impl fmt::Display for Pooled {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "# Pooled out-of-fold result\n\nFolds: {} (experiments {}). Each fold is tested on \
             its own part of the real runs, with what is identified from real runs fitted on \
             the other folds; a twin test set is each fold's own twin.\n",
            self.folds
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", "),
            self.experiments.join(", ")
        );
        for (set, t) in &self.test_sets {
            let _ = writeln!(
                s,
                "## {set}\n\n| method | accuracy | correct | 95 % CI | per fold |\n|---|---|---|---|---|"
            );
            for (method, m) in &t.methods {
                let _ = writeln!(
                    s,
                    "| {method} | {:.1} % | {}/{} | {:.1} %–{:.1} % | {} |",
                    100.0 * m.accuracy,
                    m.correct,
                    m.n,
                    100.0 * m.accuracy_ci95[0],
                    100.0 * m.accuracy_ci95[1],
                    m.folds.join(", ")
                );
            }
            s.push('\n');
            for (method, m) in &t.methods {
                let _ = writeln!(
                    s,
                    "Confusion of {method} (rows true, columns predicted):\n\n| true \\ predicted | {} |\n|---|{}",
                    t.labels.join(" | "),
                    "---|".repeat(t.labels.len())
                );
                for (label, row) in t.labels.iter().zip(&m.confusion) {
                    let cells: Vec<String> = row.iter().map(|v| v.to_string()).collect();
                    let _ = writeln!(s, "| {label} | {} |", cells.join(" | "));
                }
                s.push('\n');
            }
        }
        f.write_str(&s)
    }
}
