//! The CSV tables of the results: `predictions.csv` (one row per trajectory and method) and
//! `timing.csv`, written and read with the `csv` crate. A vector (one value per observer) is
//! one cell, its values separated by `;`.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::ResultsError;

/// One row of `predictions.csv`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Prediction {
    /// Test set.
    pub set: String,
    /// Method.
    pub method: String,
    /// Trajectory id.
    pub trajectory: u32,
    /// True label name.
    pub true_label: String,
    /// Predicted label name.
    pub predicted_label: String,
    /// Residual RMSE per observer (m), observers in label order (bank methods).
    pub rmse: Vec<f64>,
    /// Mode probability per observer (bank methods) or class probability (classifier).
    pub probabilities: Vec<f64>,
    /// Detection time (s), if the nominal observer detected a fault.
    pub detection_s: Option<f64>,
    /// Onset estimate (s), if any.
    pub onset_estimate_s: Option<f64>,
    /// True onset (s), if the trajectory has a fault.
    pub true_onset_s: Option<f64>,
    /// What went wrong numerically, if anything: the observers that failed (a non-finite model
    /// output, a covariance no longer positive definite) and when, and whether the label is
    /// `undecided` because no observer the rule could pick gave a finite score. Empty when
    /// the diagnosis is sound.
    #[serde(default)]
    pub flag: String,
}

/// One row of `timing.csv`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    /// What was timed (`mekf_surrogate`, `mekf_physics`, `lstm_classifier`, `twin_generation`, ...).
    pub what: String,
    /// On which set.
    pub set: String,
    /// Seconds per trajectory on one core.
    pub seconds_per_trajectory: f64,
    /// Trajectories timed.
    pub trajectories: usize,
}

/// `header` and `rows` as CSV text (fields quoted only where they need it).
pub fn csv_text<I, R, S>(header: &[S], rows: I) -> String
where
    I: IntoIterator<Item = R>,
    R: IntoIterator<Item = S>,
    S: AsRef<[u8]>,
{
    let mut w = csv::WriterBuilder::new()
        .flexible(true)
        .from_writer(Vec::new());
    // Writing into memory cannot fail.
    w.write_record(header).expect("in-memory CSV");
    for r in rows {
        w.write_record(r).expect("in-memory CSV");
    }
    let bytes = w.into_inner().expect("in-memory CSV");
    String::from_utf8(bytes).expect("CSV of UTF-8 fields")
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map_or(String::new(), |v| format!("{v:.4}"))
}

fn join(v: &[f64], digits: usize) -> String {
    v.iter()
        .map(|x| format!("{x:.digits$}"))
        .collect::<Vec<_>>()
        .join(";")
}

/// The columns of `predictions.csv`.
const PREDICTION_COLUMNS: [&str; 12] = [
    "set",
    "method",
    "trajectory",
    "true_label",
    "predicted_label",
    "correct",
    "rmse_m",
    "probabilities",
    "detection_s",
    "onset_estimate_s",
    "true_onset_s",
    "flag",
];

/// `predictions.csv`: vectors are `;`-separated inside their column.
pub fn predictions_csv(rows: &[Prediction]) -> String {
    csv_text(
        &PREDICTION_COLUMNS.map(String::from),
        rows.iter().map(|r| {
            vec![
                r.set.clone(),
                r.method.clone(),
                r.trajectory.to_string(),
                r.true_label.clone(),
                r.predicted_label.clone(),
                u8::from(r.true_label == r.predicted_label).to_string(),
                join(&r.rmse, 7),
                join(&r.probabilities, 4),
                fmt_opt(r.detection_s),
                fmt_opt(r.onset_estimate_s),
                fmt_opt(r.true_onset_s),
                r.flag.clone(),
            ]
        }),
    )
}

/// The records of CSV `text` after its header, with their line numbers; `fields` says how many
/// fields a record may have.
fn records(
    text: &str,
    path: &Path,
    fields: &[usize],
    expected: &str,
) -> Result<Vec<(u64, csv::StringRecord)>, ResultsError> {
    let bad = |line: u64, problem: String| ResultsError::Format {
        path: path.to_path_buf(),
        problem: format!("line {line}: {problem}"),
    };
    let mut reader = csv::ReaderBuilder::new()
        .flexible(true)
        .from_reader(text.as_bytes());
    let mut out = Vec::new();
    for record in reader.records() {
        let record = record.map_err(|e| {
            let line = e.position().map_or(0, |p| p.line());
            bad(line, e.to_string())
        })?;
        let line = record.position().map_or(0, |p| p.line());
        if !fields.contains(&record.len()) {
            return Err(bad(
                line,
                format!("{} fields where {expected} were expected", record.len()),
            ));
        }
        out.push((line, record));
    }
    Ok(out)
}

/// Parses [`predictions_csv`] back.
pub fn parse_predictions_csv(text: &str, path: &Path) -> Result<Vec<Prediction>, ResultsError> {
    let bad = |line: u64, problem: String| ResultsError::Format {
        path: path.to_path_buf(),
        problem: format!("line {line}: {problem}"),
    };
    let number = |v: &str, line: u64| -> Result<f64, ResultsError> {
        v.parse()
            .map_err(|_| bad(line, format!("`{v}` is not a number")))
    };
    let vec = |s: &str, line: u64| -> Result<Vec<f64>, ResultsError> {
        if s.is_empty() {
            return Ok(Vec::new());
        }
        s.split(';').map(|v| number(v, line)).collect()
    };
    let opt = |s: &str, line: u64| -> Result<Option<f64>, ResultsError> {
        if s.is_empty() {
            Ok(None)
        } else {
            number(s, line).map(Some)
        }
    };
    // Files written before the `flag` column have 11 fields.
    let rows = records(text, path, &[11, 12], "12 (11 without `flag`)")?;
    rows.into_iter()
        .map(|(n, f)| {
            Ok(Prediction {
                set: f[0].into(),
                method: f[1].into(),
                trajectory: f[2]
                    .parse()
                    .map_err(|_| bad(n, format!("trajectory `{}` is not an integer", &f[2])))?,
                true_label: f[3].into(),
                predicted_label: f[4].into(),
                rmse: vec(&f[6], n)?,
                probabilities: vec(&f[7], n)?,
                detection_s: opt(&f[8], n)?,
                onset_estimate_s: opt(&f[9], n)?,
                true_onset_s: opt(&f[10], n)?,
                flag: f.get(11).unwrap_or_default().to_string(),
            })
        })
        .collect()
}

/// `timing.csv`.
pub fn timing_csv(rows: &[Timing]) -> String {
    csv_text(
        &["what", "set", "seconds_per_trajectory", "trajectories"].map(String::from),
        rows.iter().map(|r| {
            vec![
                r.what.clone(),
                r.set.clone(),
                format!("{:.6e}", r.seconds_per_trajectory),
                r.trajectories.to_string(),
            ]
        }),
    )
}

/// Parses [`timing_csv`] back.
pub fn parse_timing_csv(text: &str, path: &Path) -> Result<Vec<Timing>, ResultsError> {
    let expected = "4 (what,set,seconds_per_trajectory,trajectories)";
    let rows = records(text, path, &[4], expected)?;
    rows.into_iter()
        .map(|(n, f)| {
            let bad = |what: &str, v: &str| ResultsError::Format {
                path: path.to_path_buf(),
                problem: format!("line {n}: {what} `{v}` is not a number"),
            };
            Ok(Timing {
                what: f[0].into(),
                set: f[1].into(),
                seconds_per_trajectory: f[2]
                    .parse()
                    .map_err(|_| bad("seconds_per_trajectory", &f[2]))?,
                trajectories: f[3].parse().map_err(|_| bad("trajectories", &f[3]))?,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::method;

    fn row(flag: &str) -> Prediction {
        Prediction {
            set: "twin_test".into(),
            method: method::MEKF_SURROGATE.into(),
            trajectory: 3,
            true_label: "healthy".into(),
            predicted_label: "motor_1_stuck".into(),
            rmse: vec![0.001, 0.0002],
            probabilities: vec![0.1, 0.9],
            detection_s: Some(0.75),
            onset_estimate_s: None,
            true_onset_s: None,
            flag: flag.into(),
        }
    }

    #[test]
    fn predictions_round_trip() {
        let rows = vec![row("motor_2_stuck diverged at 1.25 s")];
        let text = predictions_csv(&rows);
        assert_eq!(
            text.lines().nth(1),
            Some(
                "twin_test,mekf_surrogate,3,healthy,motor_1_stuck,0,0.0010000;0.0002000,0.1000;0.9000,0.7500,,,motor_2_stuck diverged at 1.25 s"
            )
        );
        let back = parse_predictions_csv(&text, Path::new("p.csv")).unwrap();
        assert_eq!(back, rows);
        // A flag with a comma or a quote is quoted, and reads back whole.
        let rows = vec![row("a, \"b\"")];
        let back = parse_predictions_csv(&predictions_csv(&rows), Path::new("p.csv")).unwrap();
        assert_eq!(back, rows);
        // A file from before the `flag` column still reads, with no flags.
        let old = "h\ntwin_test,m,3,healthy,healthy,1,0.1;0.2,0.5;0.5,,,\n";
        let back = parse_predictions_csv(old, Path::new("p.csv")).unwrap();
        assert_eq!(back[0].flag, "");
        assert_eq!(back[0].rmse, vec![0.1, 0.2]);
        let err = parse_predictions_csv("h\n1,2\n", Path::new("p.csv")).unwrap_err();
        assert!(err.to_string().contains("p.csv: line 2: 2 fields"), "{err}");
        let bad = "h\ntwin_test,m,x,healthy,healthy,1,,,,,\n";
        let err = parse_predictions_csv(bad, Path::new("p.csv")).unwrap_err();
        assert!(err.to_string().contains("line 2: trajectory `x`"), "{err}");
    }

    #[test]
    fn timing_round_trip() {
        let rows = vec![Timing {
            what: "mekf_surrogate".into(),
            set: "twin_test".into(),
            seconds_per_trajectory: 0.0398,
            trajectories: 300,
        }];
        let text = timing_csv(&rows);
        assert_eq!(
            text,
            "what,set,seconds_per_trajectory,trajectories\nmekf_surrogate,twin_test,3.980000e-2,300\n"
        );
        assert_eq!(parse_timing_csv(&text, Path::new("t.csv")).unwrap(), rows);
        let err = parse_timing_csv("h\na,b,c,1\n", Path::new("t.csv")).unwrap_err();
        assert!(
            err.to_string()
                .contains("line 2: seconds_per_trajectory `c`"),
            "{err}"
        );
    }
}
