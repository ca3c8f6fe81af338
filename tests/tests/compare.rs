//! `twinfault compare`: a known table and p-value on hand-made predictions, and a clear error
//! when the two results do not hold the same trajectories.

use std::path::Path;

use twinfault_experiments::compare::compare;
use twinfault_experiments::results::{Prediction, predictions_csv};

fn row(set: &str, method: &str, id: u32, truth: &str, predicted: &str) -> Prediction {
    Prediction {
        set: set.into(),
        method: method.into(),
        trajectory: id,
        true_label: truth.into(),
        predicted_label: predicted.into(),
        rmse: vec![0.1, 0.2],
        probabilities: vec![0.5, 0.5],
        detection_s: None,
        onset_estimate_s: None,
        true_onset_s: None,
        flag: String::new(),
    }
}

/// 10 runs; `right` says which are predicted right.
fn results(dir: &Path, method: &str, right: &[bool], extra: Option<&str>) {
    std::fs::create_dir_all(dir).unwrap();
    let mut rows: Vec<Prediction> = right
        .iter()
        .enumerate()
        .map(|(i, &ok)| {
            let truth = if i % 2 == 0 {
                "healthy"
            } else {
                "motor_1_stuck"
            };
            let wrong = if i % 2 == 0 {
                "motor_2_stuck"
            } else {
                "healthy"
            };
            row(
                "real",
                method,
                i as u32,
                truth,
                if ok { truth } else { wrong },
            )
        })
        .collect();
    if let Some(m) = extra {
        rows.push(row("real", m, 0, "healthy", "healthy"));
    }
    std::fs::write(dir.join("predictions.csv"), predictions_csv(&rows)).unwrap();
}

#[test]
fn paired_counts_and_mcnemar_p() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    // A right on 8, B right on 4: A alone right on 5, B alone on 1, both on 3, neither on 1.
    let ra = [true, true, true, true, true, true, true, true, false, false];
    let rb = [
        true, true, true, false, false, false, false, false, true, false,
    ];
    results(&a, "bank", &ra, Some("only_in_a"));
    results(&b, "bank", &rb, None);
    let c = compare(&a, &b).unwrap();
    assert_eq!(c.rows.len(), 1);
    let r = &c.rows[0];
    assert_eq!((r.n, r.correct_a, r.correct_b), (10, 8, 4));
    assert_eq!((r.only_a, r.only_b, r.difference()), (5, 1, -4));
    assert!((r.p_value - 14.0 / 64.0).abs() < 1e-15, "{}", r.p_value);
    assert_eq!(c.unpaired, vec!["real / only_in_a (only in A)".to_string()]);
    let md = c.markdown();
    assert!(
        md.contains("| real | bank | 8/10 | 4/10 | -4 | 5 | 1 | 0.2188 |"),
        "{md}"
    );
    let text = c.to_string();
    assert!(
        text.contains("McNemar p") && text.contains("0.2188"),
        "{text}"
    );
}

#[test]
fn different_trajectories_are_an_error() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    results(&a, "bank", &[true; 10], None);
    results(&b, "bank", &[true; 9], None);
    let e = compare(&a, &b).unwrap_err().to_string();
    assert!(
        e.contains("real / bank") && e.contains("trajectory 9 is missing"),
        "{e}"
    );
    // Same ids, other labels.
    let rows = vec![row("real", "bank", 0, "motor_3_stuck", "healthy")];
    std::fs::write(b.join("predictions.csv"), predictions_csv(&rows)).unwrap();
    results(&a, "bank", &[true], None);
    let e = compare(&a, &b).unwrap_err().to_string();
    assert!(
        e.contains("trajectory 0 is `healthy` in A and `motor_3_stuck` in B"),
        "{e}"
    );
    // A directory without predictions names the file.
    let e = compare(&a, &tmp.path().join("nowhere"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("predictions.csv"), "{e}");
}
