//! `twinfault compare A B`: two results directories, method by method on the same trajectories,
//! with McNemar's exact test on the paired decisions.
//!
//! For each test set and method present in both `predictions.csv`, the runs are paired by
//! trajectory id; `only_a` counts the runs A got right and B wrong, `only_b` the reverse. Under
//! the hypothesis that both are equally accurate, each discordant run is a fair coin, so the
//! two-sided exact p-value is `min(1, 2 · P[X ≤ min(only_a, only_b)])` with `X ~ Bin(only_a +
//! only_b, 1/2)` (1 without discordant runs). Paired sets must hold the same trajectories with
//! the same true labels: anything else is an error naming the set, the method and the first
//! trajectory that differs.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use crate::error::ExperimentError;
use crate::results::{Prediction, files, parse_predictions_csv};

/// One test set and method, A against B.
#[derive(Debug, Clone, PartialEq)]
pub struct ComparisonRow {
    /// Test set.
    pub set: String,
    /// Method.
    pub method: String,
    /// Paired trajectories.
    pub n: usize,
    /// Correct in A.
    pub correct_a: usize,
    /// Correct in B.
    pub correct_b: usize,
    /// Right in A, wrong in B.
    pub only_a: usize,
    /// Right in B, wrong in A.
    pub only_b: usize,
    /// McNemar's exact two-sided p-value.
    pub p_value: f64,
}

impl ComparisonRow {
    /// `correct_b − correct_a`.
    pub fn difference(&self) -> i64 {
        self.correct_b as i64 - self.correct_a as i64
    }
}

/// A comparison of two results directories.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    /// The first directory.
    pub a: PathBuf,
    /// The second directory.
    pub b: PathBuf,
    /// The (set, method) pairs in both, sorted.
    pub rows: Vec<ComparisonRow>,
    /// `set / method` present in only one of them, with the directory's letter.
    pub unpaired: Vec<String>,
}

/// McNemar's exact two-sided p-value for `only_a` and `only_b` discordant pairs.
pub fn mcnemar_exact(only_a: usize, only_b: usize) -> f64 {
    let n = only_a + only_b;
    if n == 0 {
        return 1.0;
    }
    let k = only_a.min(only_b);
    // P[X ≤ k] for X ~ Bin(n, 1/2), summed in log space (no underflow for large n).
    let ln_half_n = -(n as f64) * std::f64::consts::LN_2;
    let mut ln_c = 0.0_f64;
    let mut tail = 0.0;
    for i in 0..=k {
        if i > 0 {
            ln_c += ((n - i + 1) as f64).ln() - (i as f64).ln();
        }
        tail += (ln_c + ln_half_n).exp();
    }
    (2.0 * tail).min(1.0)
}

fn read(dir: &Path) -> Result<Vec<Prediction>, ExperimentError> {
    let path = dir.join(files::PREDICTIONS);
    let text = std::fs::read_to_string(&path).map_err(|e| {
        ExperimentError::io(
            &path,
            "cannot read the predictions of a results directory",
            e,
        )
    })?;
    Ok(parse_predictions_csv(&text, &path)?)
}

type Keyed<'a> = BTreeMap<(&'a str, &'a str), BTreeMap<u32, &'a Prediction>>;

fn keyed(rows: &[Prediction]) -> Keyed<'_> {
    let mut out: Keyed<'_> = BTreeMap::new();
    for r in rows {
        out.entry((r.set.as_str(), r.method.as_str()))
            .or_default()
            .insert(r.trajectory, r);
    }
    out
}

/// Compares the `predictions.csv` of two results directories (see the module docs).
pub fn compare(a: &Path, b: &Path) -> Result<Comparison, ExperimentError> {
    let (rows_a, rows_b) = (read(a)?, read(b)?);
    let (ka, kb) = (keyed(&rows_a), keyed(&rows_b));
    let mismatch = |set: &str, method: &str, problem: String| ExperimentError::Format {
        path: b.join(files::PREDICTIONS),
        problem: format!(
            "{set} / {method}: not the same trajectories as {}: {problem}",
            a.join(files::PREDICTIONS).display()
        ),
    };
    let mut rows = Vec::new();
    let mut unpaired = Vec::new();
    for (&(set, method), ta) in &ka {
        let Some(tb) = kb.get(&(set, method)) else {
            unpaired.push(format!("{set} / {method} (only in A)"));
            continue;
        };
        if let Some(id) = ta.keys().find(|id| !tb.contains_key(id)) {
            return Err(mismatch(set, method, format!("trajectory {id} is missing")));
        }
        if let Some(id) = tb.keys().find(|id| !ta.contains_key(id)) {
            return Err(mismatch(set, method, format!("trajectory {id} is extra")));
        }
        let mut row = ComparisonRow {
            set: set.to_string(),
            method: method.to_string(),
            n: ta.len(),
            correct_a: 0,
            correct_b: 0,
            only_a: 0,
            only_b: 0,
            p_value: 1.0,
        };
        for (id, pa) in ta {
            let pb = tb[id];
            if pa.true_label != pb.true_label {
                return Err(mismatch(
                    set,
                    method,
                    format!(
                        "trajectory {id} is `{}` in A and `{}` in B",
                        pa.true_label, pb.true_label
                    ),
                ));
            }
            let (ra, rb) = (
                pa.predicted_label == pa.true_label,
                pb.predicted_label == pb.true_label,
            );
            row.correct_a += usize::from(ra);
            row.correct_b += usize::from(rb);
            row.only_a += usize::from(ra && !rb);
            row.only_b += usize::from(rb && !ra);
        }
        row.p_value = mcnemar_exact(row.only_a, row.only_b);
        rows.push(row);
    }
    for &(set, method) in kb.keys() {
        if !ka.contains_key(&(set, method)) {
            unpaired.push(format!("{set} / {method} (only in B)"));
        }
    }
    Ok(Comparison {
        a: a.to_path_buf(),
        b: b.to_path_buf(),
        rows,
        unpaired,
    })
}

impl Comparison {
    fn cells(r: &ComparisonRow) -> [String; 8] {
        [
            r.set.clone(),
            r.method.clone(),
            format!("{}/{}", r.correct_a, r.n),
            format!("{}/{}", r.correct_b, r.n),
            format!("{:+}", r.difference()),
            r.only_a.to_string(),
            r.only_b.to_string(),
            if r.p_value < 1e-4 {
                format!("{:.1e}", r.p_value)
            } else {
                format!("{:.4}", r.p_value)
            },
        ]
    }

    const HEADER: [&'static str; 8] = [
        "set",
        "method",
        "A correct",
        "B correct",
        "B − A",
        "only A right",
        "only B right",
        "McNemar p",
    ];

    /// The table as Markdown.
    pub fn markdown(&self) -> String {
        let mut s = format!(
            "A = `{}`, B = `{}` (paired by trajectory; McNemar's exact two-sided test)\n\n",
            self.a.display(),
            self.b.display()
        );
        s.push_str(&format!("| {} |\n", Self::HEADER.join(" | ")));
        s.push_str(&format!("|{}\n", "---|".repeat(Self::HEADER.len())));
        for r in &self.rows {
            s.push_str(&format!("| {} |\n", Self::cells(r).join(" | ")));
        }
        for u in &self.unpaired {
            s.push_str(&format!("\nnot compared: {u}"));
        }
        s.push('\n');
        s
    }
}

impl fmt::Display for Comparison {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "A = {}", self.a.display())?;
        writeln!(f, "B = {}", self.b.display())?;
        let cells: Vec<[String; 8]> = self.rows.iter().map(Self::cells).collect();
        let mut width = Self::HEADER.map(|h| h.chars().count());
        for row in &cells {
            for (w, c) in width.iter_mut().zip(row) {
                *w = (*w).max(c.chars().count());
            }
        }
        let line = |f: &mut fmt::Formatter<'_>, row: &[String]| {
            let padded: Vec<String> = row
                .iter()
                .zip(width)
                .map(|(c, w)| format!("{c:<w$}"))
                .collect();
            writeln!(f, "{}", padded.join("  ").trim_end())
        };
        line(f, &Self::HEADER.map(String::from))?;
        for row in &cells {
            line(f, row)?;
        }
        for u in &self.unpaired {
            writeln!(f, "not compared: {u}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::mcnemar_exact;

    #[test]
    fn exact_p_values() {
        assert_eq!(mcnemar_exact(0, 0), 1.0);
        // 5 vs 1 discordant: 2 · (1 + 6) / 64.
        assert!((mcnemar_exact(5, 1) - 14.0 / 64.0).abs() < 1e-15);
        assert!((mcnemar_exact(1, 5) - 14.0 / 64.0).abs() < 1e-15);
        // 10 vs 0: 2 / 1024.
        assert!((mcnemar_exact(10, 0) - 2.0 / 1024.0).abs() < 1e-15);
        assert_eq!(mcnemar_exact(3, 3), 1.0);
        // Large counts stay finite and symmetric.
        let p = mcnemar_exact(700, 500);
        assert!(p > 0.0 && p < 1e-6, "{p}");
    }
}
