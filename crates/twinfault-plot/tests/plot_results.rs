//! `plot_results` on a small synthetic results folder written with the experiments crate's own
//! writers: every figure appears as a PNG of the documented size with its SVG and PDF beside
//! it, and nothing else is left in `figures/`; time-axis tick labels leave room between them,
//! and the detection figure's legend lies clear of its plot.

mod common;

use std::collections::BTreeMap;
use std::path::Path;

use common::{keep_for_review, listing, metrics_of, png_size, with_siblings, write_json};
use twinfault_plot::{PlotError, plot_results};
use twinfault_results::{
    DetectionTrace, FreeRunTrace, MethodMetrics, Metrics, ObserverTrace, Prediction, SweepPoint,
    TestSetMetrics, Timing, Traces, files, method, predictions_csv, timing_csv,
};
use twinfault_results::{Fidelity, FidelityRow, FidelityTrace};

const LABELS: [&str; 3] = ["healthy", "motor_1_stuck", "motor_2_stuck"];
const SETS: [&str; 2] = ["twin_test", "real_2024_10_03"];

fn labels() -> Vec<String> {
    LABELS.iter().map(|s| s.to_string()).collect()
}

/// Two trajectories per label; the bank gets one wrong on the real set, the LSTM two.
fn pairs(set: usize, method: usize) -> Vec<(usize, usize)> {
    let mut p: Vec<(usize, usize)> = (0..6).map(|i| (i / 2, i / 2)).collect();
    if set == 1 {
        p[5].1 = 0;
        if method == 1 {
            p[2].1 = 2;
        }
    }
    p
}

fn metrics() -> Metrics {
    let mut test_sets = BTreeMap::new();
    for (si, set) in SETS.iter().enumerate() {
        let mut methods = BTreeMap::new();
        for (mi, m) in [method::MEKF_SURROGATE, method::LSTM_CLASSIFIER]
            .iter()
            .enumerate()
        {
            methods.insert(
                m.to_string(),
                MethodMetrics::from_pairs(&pairs(si, mi), 3, 1e-3 * (mi + 1) as f64),
            );
        }
        test_sets.insert(
            set.to_string(),
            TestSetMetrics {
                n: 6,
                labels: labels(),
                methods,
            },
        );
    }
    metrics_of("synthetic", test_sets)
}

fn predictions() -> Vec<Prediction> {
    let mut rows = Vec::new();
    for (si, set) in SETS.iter().enumerate() {
        for (mi, m) in [method::MEKF_SURROGATE, method::LSTM_CLASSIFIER]
            .iter()
            .enumerate()
        {
            for (i, (t, p)) in pairs(si, mi).into_iter().enumerate() {
                // The observer of the true mode has the smallest residual.
                let rmse = if mi == 0 {
                    (0..3)
                        .map(|o| {
                            if o == t {
                                4e-4
                            } else {
                                3e-3 + 1e-3 * (o + i) as f64
                            }
                        })
                        .collect()
                } else {
                    Vec::new()
                };
                rows.push(Prediction {
                    set: set.to_string(),
                    method: m.to_string(),
                    trajectory: i as u32,
                    true_label: LABELS[t].into(),
                    predicted_label: LABELS[p].into(),
                    rmse,
                    probabilities: vec![0.2, 0.3, 0.5],
                    detection_s: (t > 0).then_some(0.7),
                    onset_estimate_s: (t > 0).then_some(0.55),
                    true_onset_s: (t > 0).then_some(0.5),
                    flag: String::new(),
                });
            }
        }
    }
    rows
}

fn timing() -> Vec<Timing> {
    vec![
        Timing {
            what: method::MEKF_SURROGATE.into(),
            set: SETS[1].into(),
            seconds_per_trajectory: 2.1e-3,
            trajectories: 6,
        },
        Timing {
            what: method::LSTM_CLASSIFIER.into(),
            set: SETS[1].into(),
            seconds_per_trajectory: 3.0e-4,
            trajectories: 6,
        },
        Timing {
            what: "twin_generation".into(),
            set: "twin".into(),
            seconds_per_trajectory: 4.5e-3,
            trajectories: 3600,
        },
    ]
}

fn xyz(t: f64, k: f64) -> [f64; 3] {
    [
        0.1 + 0.05 * (t * k).sin(),
        0.02 * (2.0 * t).cos(),
        0.25 + 0.01 * t,
    ]
}

fn traces() -> Traces {
    let t: Vec<f64> = (0..200).map(|k| k as f64 * 0.01).collect();
    let observer = |trajectory: u32, true_label: &str| ObserverTrace {
        set: SETS[1].into(),
        trajectory,
        true_label: true_label.into(),
        predicted_label: true_label.into(),
        t: t.clone(),
        observed: t.iter().map(|&t| xyz(t, 1.0)).collect(),
        observers: labels(),
        predicted: (0..3)
            .map(|o| t.iter().map(|&t| xyz(t, 1.0 + 0.1 * o as f64)).collect())
            .collect(),
        rmse: vec![4e-4, 2.5e-3, 3.1e-3],
    };
    let joints = |phase: f64| -> Vec<Vec<f64>> {
        (0..4)
            .map(|j| {
                t.iter()
                    .map(|&t| 0.5 * (t + phase + j as f64).sin())
                    .collect()
            })
            .collect()
    };
    Traces {
        observers: vec![observer(0, "healthy"), observer(3, "motor_1_stuck")],
        free_runs: vec![FreeRunTrace {
            source: "twin".into(),
            trajectory: 7,
            t: t.clone(),
            truth: t.iter().map(|&t| xyz(t, 1.0)).collect(),
            free_run: t.iter().map(|&t| xyz(t, 1.05)).collect(),
        }],
        fidelity: Some(Fidelity {
            runs: vec![FidelityRow {
                trajectory: 0,
                joint_rmse_deg: vec![1.0, 2.0, 1.5, 0.5],
                xyz_rmse_mm: 4.2,
            }],
            joint_rmse_deg: vec![1.0, 2.0, 1.5, 0.5],
            xyz_rmse_mm: 4.2,
            example: FidelityTrace {
                trajectory: 0,
                t: t.clone(),
                real_joints: joints(0.0),
                twin_joints: joints(0.05),
                commands: joints(0.1),
                real_xyz: t.iter().map(|&t| xyz(t, 1.0)).collect(),
                twin_xyz: t.iter().map(|&t| xyz(t, 1.02)).collect(),
            },
            sag: Vec::new(),
            sag_points: Vec::new(),
            steady_state_error: Vec::new(),
        }),
        sweep: [0.0, 0.5e-3, 1e-3, 2e-3]
            .iter()
            .enumerate()
            .flat_map(|(i, &std)| {
                [method::MEKF_SURROGATE, method::LSTM_CLASSIFIER].map(|m| SweepPoint {
                    xyz_std: std,
                    surrogate_seed: None,
                    classifier_seed: None,
                    set: SETS[1].into(),
                    method: m.into(),
                    accuracy: if m == method::MEKF_SURROGATE {
                        1.0 - 0.05 * i as f64
                    } else {
                        0.8 - 0.1 * i as f64
                    },
                    correct: 6 - i,
                    n: 6,
                })
            })
            .collect(),
        detections: vec![DetectionTrace {
            set: SETS[1].into(),
            method: method::MEKF_SURROGATE_AUGMENTED.into(),
            trajectory: 3,
            true_label: "motor_1_stuck".into(),
            predicted_label: "motor_1_stuck".into(),
            t: t.clone(),
            observers: labels()[1..].to_vec(),
            cusums: vec![
                t.iter().map(|&t| (t - 0.5).max(0.0) * 20.0).collect(),
                vec![0.0; t.len()],
            ],
            threshold: 20.0,
            detection_s: Some(1.51),
            onset_estimate_s: Some(0.52),
            true_onset_s: Some(0.5),
        }],
    }
}

fn write_results(dir: &Path) {
    write_json(&dir.join(files::METRICS), &metrics()).unwrap();
    std::fs::write(
        dir.join(files::PREDICTIONS),
        predictions_csv(&predictions()),
    )
    .unwrap();
    std::fs::write(dir.join(files::TIMING), timing_csv(&timing())).unwrap();
    write_json(&dir.join(files::TRACES), &traces()).unwrap();
}

/// (file name, width, height) of every figure of the synthetic folder; no height where it
/// follows the legend's layout.
fn expected() -> Vec<(String, u32, Option<u32>)> {
    let mut v = vec![
        // 140 px title + 250 px per observer (3).
        (
            "observers_real_2024_10_03_0.png".to_string(),
            1050,
            Some(890),
        ),
        (
            "observers_real_2024_10_03_3.png".to_string(),
            1050,
            Some(890),
        ),
        ("detection_real_2024_10_03_3.png".to_string(), 1050, None),
        ("accuracy.png".to_string(), 1050, None),
        ("timing.png".to_string(), 1050, None),
        ("residuals.png".to_string(), 1050, None),
        ("surrogate_free_run_twin.png".to_string(), 1050, Some(1100)),
        // 90 px title + 300 px per joint row (4 joints).
        ("fidelity.png".to_string(), 1050, Some(1290)),
        ("sweep.png".to_string(), 1050, None),
    ];
    for set in SETS {
        for m in [method::LSTM_CLASSIFIER, method::MEKF_SURROGATE] {
            v.push((format!("confusion_{set}_{m}.png"), 1050, Some(1050)));
        }
    }
    v.sort();
    v
}

#[test]
fn every_figure_is_a_png_of_the_documented_size() {
    let root = tempfile::tempdir().unwrap();
    write_results(root.path());
    let written = plot_results(root.path()).unwrap();
    let fig_dir = root.path().join(files::FIGURES);
    let mut names: Vec<String> = written
        .iter()
        .map(|p| {
            assert_eq!(p.parent().unwrap(), fig_dir);
            p.file_name().unwrap().to_string_lossy().into_owned()
        })
        .collect();
    names.sort();
    let want = expected();
    assert_eq!(names, want.iter().map(|w| w.0.clone()).collect::<Vec<_>>());
    keep_for_review(&fig_dir, "results");
    // Each figure in three formats, and no temporary files left beside them.
    assert_eq!(listing(&fig_dir), with_siblings(&names));
    for (name, w, h) in want {
        let (pw, ph, bytes) = png_size(&fig_dir.join(&name));
        assert_eq!(pw, w, "{name}");
        match h {
            Some(h) => assert_eq!(ph, h, "{name}"),
            None => assert!((400..3000).contains(&ph), "{name}: {ph} px high"),
        }
        // A blank white figure of this size encodes to a few kB; text and curves take more.
        assert!(
            bytes > 20_000,
            "{name}: only {bytes} bytes, is anything drawn?"
        );
    }
}

#[test]
fn redrawing_replaces_the_figures() {
    let root = tempfile::tempdir().unwrap();
    write_results(root.path());
    let first = plot_results(root.path()).unwrap();
    let again = plot_results(root.path()).unwrap();
    assert_eq!(first, again);
    assert_eq!(
        listing(&root.path().join(files::FIGURES)).len(),
        3 * expected().len()
    );
}

#[test]
fn missing_metrics_is_an_error_naming_the_file() {
    let root = tempfile::tempdir().unwrap();
    std::fs::write(root.path().join(files::TIMING), timing_csv(&timing())).unwrap();
    let err = plot_results(root.path()).unwrap_err();
    assert!(matches!(err, PlotError::Missing { .. }), "{err:?}");
    let msg = err.to_string();
    assert!(
        msg.contains(&root.path().join("metrics.json").display().to_string()),
        "{msg}"
    );
    assert!(!root.path().join(files::FIGURES).exists());
}

#[test]
fn malformed_inputs_are_errors_naming_the_file() {
    let root = tempfile::tempdir().unwrap();
    write_results(root.path());
    std::fs::write(root.path().join(files::TRACES), "{\"observers\": [").unwrap();
    let msg = plot_results(root.path()).unwrap_err().to_string();
    assert!(msg.contains("traces.json"), "{msg}");

    write_results(root.path());
    std::fs::write(root.path().join(files::PREDICTIONS), "header\na,b,c\n").unwrap();
    let msg = plot_results(root.path()).unwrap_err().to_string();
    assert!(
        msg.contains("predictions.csv") && msg.contains("line 2"),
        "{msg}"
    );
}

/// The sorted file names of the PNG figures `plot_results` writes for `dir`.
fn drawn(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = plot_results(dir)
        .unwrap()
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

#[test]
fn missing_optional_inputs_skip_only_their_figures() {
    let root = tempfile::tempdir().unwrap();
    write_json(&root.path().join(files::METRICS), &metrics()).unwrap();
    let names = drawn(root.path());
    let want: Vec<String> = expected()
        .into_iter()
        .map(|w| w.0)
        .filter(|n| n.starts_with("confusion_") || n == "accuracy.png")
        .collect();
    assert_eq!(names, want);
    assert_eq!(names.len(), 5);
}

#[test]
fn non_finite_and_empty_values_do_not_panic() {
    let root = tempfile::tempdir().unwrap();
    let mut m = metrics();
    let real = m.test_sets.get_mut(SETS[1]).unwrap();
    let bank = real.methods.get_mut(method::MEKF_SURROGATE).unwrap();
    // JSON has no NaN (serde_json writes null, which does not read back as a number): use
    // out-of-range values instead.
    bank.accuracy = -7.5;
    bank.accuracy_ci95 = [0.9, 1e300];
    // A ragged confusion matrix and a set without labels.
    bank.confusion = vec![vec![2], vec![], vec![0, 1, 1, 9]];
    m.test_sets.insert(
        "empty".into(),
        TestSetMetrics {
            n: 0,
            labels: Vec::new(),
            methods: BTreeMap::new(),
        },
    );
    write_json(&root.path().join(files::METRICS), &m).unwrap();
    let mut p = predictions();
    p[0].rmse = vec![f64::NAN, f64::INFINITY, 0.0];
    p[1].rmse = vec![-1.0];
    std::fs::write(root.path().join(files::PREDICTIONS), predictions_csv(&p)).unwrap();
    let mut tm = timing();
    tm[0].seconds_per_trajectory = f64::NAN;
    tm[1].seconds_per_trajectory = 0.0;
    std::fs::write(root.path().join(files::TIMING), timing_csv(&tm)).unwrap();
    let mut tr = traces();
    // Zero-length and ragged traces: skipped or cut to the shorter length.
    tr.observers[0].t.clear();
    tr.observers[1].predicted[1].truncate(10);
    tr.observers[1].rmse.clear();
    tr.free_runs[0].free_run.truncate(50);
    tr.fidelity.as_mut().unwrap().example.twin_joints.pop();
    tr.sweep[0].xyz_std = 1e300;
    // Ragged CUSUMs and an alarm outside the time range still draw.
    tr.detections[0].cusums[1].truncate(5);
    tr.detections[0].detection_s = Some(1e9);
    write_json(&root.path().join(files::TRACES), &tr).unwrap();

    let written = plot_results(root.path()).unwrap();
    keep_for_review(&root.path().join(files::FIGURES), "bad_values");
    let names: Vec<String> = written
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert!(
        !names.contains(&"observers_real_2024_10_03_0.png".to_string()),
        "{names:?}"
    );
    for n in [
        "observers_real_2024_10_03_3.png",
        "detection_real_2024_10_03_3.png",
        "confusion_real_2024_10_03_mekf_surrogate.png",
        "accuracy.png",
        "timing.png",
        "residuals.png",
        "surrogate_free_run_twin.png",
        "fidelity.png",
        "sweep.png",
    ] {
        assert!(names.contains(&n.to_string()), "{n} missing from {names:?}");
        png_size(&root.path().join(files::FIGURES).join(n));
    }
    assert_eq!(names.len(), 12, "{names:?}");
}

/// (x, y, text) of every text in the SVG figure `name` anchored like plotters' x-axis tick
/// labels (centred, hanging from their anchor) that is a number.
fn x_tick_labels(dir: &Path, name: &str) -> Vec<(f64, f64, String)> {
    let text = std::fs::read_to_string(dir.join(name)).unwrap();
    let doc = roxmltree::Document::parse(&text).unwrap();
    doc.descendants()
        .filter(|n| n.has_tag_name("text"))
        .filter(|n| n.attribute("text-anchor") == Some("middle"))
        .filter(|n| n.attribute("dy") == Some("0.76em"))
        .filter_map(|n| {
            let label = n.text()?.trim().to_string();
            label.parse::<f64>().ok()?;
            let x = n.attribute("x")?.parse().ok()?;
            let y = n.attribute("y")?.parse().ok()?;
            Some((x, y, label))
        })
        .collect()
}

#[test]
fn time_tick_labels_of_half_width_panels_leave_room() {
    let root = tempfile::tempdir().unwrap();
    write_results(root.path());
    plot_results(root.path()).unwrap();
    let dir = root.path().join(files::FIGURES);
    keep_for_review(&dir, "layout");
    let ticks = x_tick_labels(&dir, "fidelity.svg");
    // One row of tick labels per panel: 4 joints, x, y and z.
    let mut rows: BTreeMap<(i64, bool), Vec<(f64, String)>> = BTreeMap::new();
    for (x, y, label) in ticks {
        rows.entry((y as i64, x > 525.0))
            .or_default()
            .push((x, label));
    }
    assert_eq!(rows.len(), 7, "{rows:?}");
    // DejaVu's digits are 0.64 em wide, the font 37 / 1.24 px; half an em between labels.
    let em = 37.0 / 1.24;
    let width = |l: &str| l.chars().count() as f64 * 0.64 * em;
    for row in rows.values_mut() {
        assert!(row.len() >= 2, "{row:?}");
        row.sort_by(|a, b| a.0.total_cmp(&b.0));
        for pair in row.windows(2) {
            let ((xa, a), (xb, b)) = (&pair[0], &pair[1]);
            let needed = (width(a) + width(b)) / 2.0 + em / 2.0;
            assert!(
                xb - xa >= needed,
                "{a} and {b} {} px apart: {row:?}",
                xb - xa
            );
        }
    }
}

/// The (left, top, right, bottom) pixel box that the grid lines of an SVG figure span.
fn plot_box(doc: &roxmltree::Document) -> (f64, f64, f64, f64) {
    let mut b = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for n in doc.descendants().filter(|n| n.has_tag_name("line")) {
        let at = |a: &str| n.attribute(a).unwrap().parse::<f64>().unwrap();
        let (x1, y1, x2, y2) = (at("x1"), at("y1"), at("x2"), at("y2"));
        b = (
            b.0.min(x1.min(x2)),
            b.1.min(y1.min(y2)),
            b.2.max(x1.max(x2)),
            b.3.max(y1.max(y2)),
        );
    }
    b
}

#[test]
fn detection_legend_lies_outside_the_plot() {
    let root = tempfile::tempdir().unwrap();
    write_results(root.path());
    plot_results(root.path()).unwrap();
    let dir = root.path().join(files::FIGURES);
    let svg = std::fs::read_to_string(dir.join("detection_real_2024_10_03_3.svg")).unwrap();
    let doc = roxmltree::Document::parse(&svg).unwrap();
    let (left, top, right, bottom) = plot_box(&doc);
    assert!(
        bottom - top > 400.0 && right - left > 700.0,
        "{:?}",
        plot_box(&doc)
    );
    let entries = [
        "m1 stuck",
        "m2 stuck",
        "alarm level 20.0",
        "alarm at 1.51 s, onset estimate 0.52 s",
        "true onset 0.50 s",
    ];
    // Legend labels are 37 / 1.24 px high and centred on their anchor.
    let half = 37.0 / 1.24 / 2.0;
    for entry in entries {
        let texts: Vec<_> = doc
            .descendants()
            .filter(|n| n.has_tag_name("text") && n.text().map(str::trim) == Some(entry))
            .collect();
        assert_eq!(texts.len(), 1, "{entry}");
        let y: f64 = texts[0].attribute("y").unwrap().parse().unwrap();
        assert!(
            y + half < top || y - half > bottom,
            "{entry} at y = {y} inside the plot's {top}..{bottom}"
        );
    }
}

#[test]
fn a_seed_study_draws_only_its_traces_figures() {
    let root = tempfile::tempdir().unwrap();
    write_results(root.path());
    let mut tr = traces();
    for (i, p) in tr.sweep.iter_mut().enumerate() {
        p.surrogate_seed = Some(i as u64);
    }
    write_json(&root.path().join(files::TRACES), &tr).unwrap();
    let names = drawn(root.path());
    // No per-set figure and no noise sweep: the spread over seeds is report.md's table.
    let want: Vec<String> = expected()
        .into_iter()
        .map(|w| w.0)
        .filter(|n| {
            n.starts_with("observers_")
                || n.starts_with("detection_")
                || n.starts_with("surrogate_free_run")
                || n == "fidelity.png"
        })
        .collect();
    assert_eq!(names, want);
}
