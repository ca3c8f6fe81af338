//! The README's results tables against the committed `results/*/metrics.json`: every count,
//! total and timing quoted in the main table and the noise-sweep table must be the one the run
//! wrote, so an experiment rerun without refreshing the README (or a hand-edited number) fails
//! here.

use std::path::{Path, PathBuf};

use serde_json::Value;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ lies in the repository")
        .to_path_buf()
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn metrics(experiment: &str) -> Value {
    let path = repo().join("results").join(experiment).join("metrics.json");
    serde_json::from_str(&read(&path)).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The rows of the Markdown table whose header line starts with `header`, as cells.
fn table(readme: &str, header: &str) -> Vec<Vec<String>> {
    let mut lines = readme.lines().skip_while(|l| !l.starts_with(header));
    assert!(
        lines.next().is_some(),
        "README has no table starting {header:?}"
    );
    lines
        .skip(1) // the |---| line
        .take_while(|l| l.starts_with('|'))
        .map(|l| {
            l.trim_matches('|')
                .split('|')
                .map(|c| c.trim().to_string())
                .collect()
        })
        .collect()
}

/// The `(correct/total` of a cell such as `**74 %** (37/50; 60–84 %)`.
fn count(cell: &str) -> (u64, u64) {
    let inner = cell
        .split_once('(')
        .and_then(|(_, r)| r.split([';', ')']).next())
        .unwrap_or_else(|| panic!("no (correct/total) in {cell:?}"));
    let (c, t) = inner
        .split_once('/')
        .unwrap_or_else(|| panic!("no correct/total in {cell:?}"));
    let parse = |s: &str| {
        s.trim()
            .parse()
            .unwrap_or_else(|_| panic!("not a count: {s:?}"))
    };
    (parse(c), parse(t))
}

fn method<'a>(m: &'a Value, set: &str, key: &str) -> &'a Value {
    let v = &m["test_sets"][set]["methods"][key];
    assert!(v.is_object(), "metrics.json has no {set}/{key}");
    v
}

/// Trajectories a method was scored on: the test set's size, or fewer where it ran on a subset.
fn total(m: &Value, set: &str, key: &str) -> u64 {
    method(m, set, key)["extra"]["evaluated_trajectories"]
        .as_u64()
        .or_else(|| m["test_sets"][set]["n"].as_u64())
        .expect("a trajectory count")
}

#[test]
fn main_results_table_matches_the_paper_run() {
    let readme = read(&repo().join("README.md"));
    let m = metrics("paper");
    let rows = table(&readme, "| method | real 2024-10-03 (drop)");
    let keys = [
        ("surrogate EKF bank (the paper", "mekf_surrogate"),
        ("the same bank, true onset", "mekf_surrogate_known_onset"),
        (
            "surrogate EKF bank, stuck observers augmented",
            "mekf_surrogate_augmented",
        ),
        ("physics-twin", "mekf_physics"),
        ("LSTM classifier", "lstm_classifier"),
    ];
    assert_eq!(rows.len(), keys.len(), "one row per method");
    let sets = ["real_2024_10_03", "real_2024_10_03_group", "twin_test"];
    for (row, (label, key)) in rows.iter().zip(keys) {
        assert!(
            row[0].starts_with(label),
            "row {:?} is not {label:?}",
            row[0]
        );
        for (cell, set) in row[1..=3].iter().zip(sets) {
            let correct = method(&m, set, key)["correct"].as_u64().expect("correct");
            assert_eq!(
                count(cell),
                (correct, total(&m, set, key)),
                "README {key} on {set}: {cell:?}"
            );
        }
        // Seconds per trajectory on the drop set, printed to three significant digits.
        let quoted: f64 = row[4].parse().expect("seconds per trajectory");
        let s = method(&m, sets[0], key)["seconds_per_trajectory"]
            .as_f64()
            .expect("seconds_per_trajectory");
        let digits = 2 - s.log10().floor() as i32;
        let rounded = (s * 10f64.powi(digits)).round() / 10f64.powi(digits);
        assert!(
            (quoted - rounded).abs() <= 1e-12,
            "README {key}: {quoted} s, metrics.json {s} s"
        );
    }
}

#[test]
fn noise_sweep_table_matches_its_run() {
    let readme = read(&repo().join("README.md"));
    let m = metrics("noise_sweep");
    let rows = table(&readme, "| twin xyz noise σ");
    assert!(!rows.is_empty());
    let keys = [
        "mekf_surrogate_augmented",
        "mekf_surrogate",
        "lstm_classifier",
    ];
    for row in &rows {
        let mm: f64 = row[0]
            .trim_end_matches(" mm")
            .parse()
            .unwrap_or_else(|_| panic!("noise level {:?}", row[0]));
        for (cell, set) in row[1..=2].iter().zip(["real_2024_10_03", "twin_test"]) {
            let set = format!("{set}@noise_{mm:.2}mm");
            let quoted: Vec<u64> = cell
                .split('/')
                .map(|c| c.trim().parse().expect("a count"))
                .collect();
            let actual: Vec<u64> = keys
                .iter()
                .map(|k| method(&m, &set, k)["correct"].as_u64().expect("correct"))
                .collect();
            assert_eq!(quoted, actual, "README noise sweep {set}: {cell:?}");
        }
    }
    // The column headers' totals.
    for (header, set) in [("real (", "real_2024_10_03"), ("twin test (", "twin_test")] {
        let head = readme
            .lines()
            .find(|l| l.starts_with("| twin xyz noise σ"))
            .expect("header");
        let n: u64 = head
            .split(header)
            .nth(1)
            .and_then(|r| r.split(')').next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("no {header}N) in {head:?}"));
        assert_eq!(
            Some(n),
            m["test_sets"][format!("{set}@noise_0.00mm")]["n"].as_u64(),
            "README noise sweep header {header}"
        );
    }
}

#[test]
fn nine_class_table_matches_its_runs() {
    let readme = read(&repo().join("README.md"));
    let (m, joints) = (metrics("nine_class"), metrics("nine_class_joints"));
    let pooled_of = |name: &str| -> Value {
        let path = repo().join("results").join(name).join("pooled.json");
        serde_json::from_str(&read(&path)).expect("pooled.json")
    };
    let (pooled, pooled_joints) = (
        pooled_of("nine_class_crossfit"),
        pooled_of("nine_class_joints_crossfit"),
    );
    let rows = table(&readme, "| method (nine classes)");
    // The last row is the variant that reads the joints, from its own runs.
    let keys = [
        ("paper's bank", "mekf_surrogate", &m, &pooled),
        ("augmented bank +", "mekf_surrogate_augmented", &m, &pooled),
        (
            "augmented bank, offsets priced",
            "mekf_surrogate_augmented_priced",
            &m,
            &pooled,
        ),
        ("LSTM classifier", "lstm_classifier", &m, &pooled),
        (
            "augmented bank reading the joints",
            "mekf_surrogate_augmented",
            &joints,
            &pooled_joints,
        ),
    ];
    assert_eq!(rows.len(), keys.len(), "one row per method");
    let real = "real_2024_10_03";
    for (row, (label, key, m, pooled)) in rows.iter().zip(keys) {
        assert!(
            row[0].starts_with(label),
            "row {:?} is not {label:?}",
            row[0]
        );
        let correct =
            |m: &Value, set: &str| method(m, set, key)["correct"].as_u64().expect("correct");
        assert_eq!(
            count(&row[1]),
            (correct(m, real), total(m, real, key)),
            "README nine_class {key}, twin-only: {:?}",
            row[1]
        );
        if row[2] != "—" {
            let p = &pooled["test_sets"][real]["methods"][key];
            assert_eq!(
                count(&row[2]),
                (p["correct"].as_u64().unwrap(), p["n"].as_u64().unwrap()),
                "README nine_class {key}, cross-fitted: {:?}",
                row[2]
            );
        }
        assert_eq!(
            count(&row[3]),
            (correct(m, "twin_test"), total(m, "twin_test", key)),
            "README nine_class {key}, twin test: {:?}",
            row[3]
        );
    }
}
