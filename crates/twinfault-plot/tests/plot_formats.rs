//! The SVG and PDF figures and the defects mended for issue 19: each SVG parses as XML and
//! holds the expected series (one bar per method and set, one marker per sweep point, its
//! interval, one panel per observer), each PDF is a real PDF with the font embedded, the
//! accuracy axis ends at 100 %, and a method evaluated on part of a set shows its own n.

mod common;

use std::collections::BTreeMap;
use std::path::Path;

use common::{keep_for_review, listing, metrics_of, png_size, with_siblings, write_json};
use twinfault_plot::plot_results;
use twinfault_results::{
    MethodMetrics, Metrics, ObserverTrace, SweepPoint, TestSetMetrics, Timing, Traces, files,
    method, timing_csv,
};

const LABELS: [&str; 3] = ["healthy", "motor_1_stuck", "motor_2_stuck"];
/// Tableau blue and orange: the paper's bank and the physics-twin bank in every figure.
const BANK: &str = "#1F77B4";
const PHYSICS: &str = "#FF7F0E";

/// `n` (true, predicted) pairs over three labels, `wrong` of them misclassified.
fn pairs(n: usize, wrong: usize) -> Vec<(usize, usize)> {
    (0..n)
        .map(|i| (i % 3, if i < wrong { (i + 1) % 3 } else { i % 3 }))
        .collect()
}

/// Twin test with 300 runs, on which the physics-twin bank saw only 50 (40 right, as in the
/// paper's results); a real set of 50 runs for both banks.
fn metrics() -> Metrics {
    let mut test_sets = BTreeMap::new();
    for (set, n, bank_wrong, physics) in [
        ("twin_test", 300, 19, (50, 10)),
        ("real_2024_10_03", 50, 4, (50, 8)),
    ] {
        let mut methods = BTreeMap::new();
        methods.insert(
            method::MEKF_SURROGATE.to_string(),
            MethodMetrics::from_pairs(&pairs(n, bank_wrong), 3, 0.03),
        );
        methods.insert(
            method::MEKF_PHYSICS.to_string(),
            MethodMetrics::from_pairs(&pairs(physics.0, physics.1), 3, 0.6),
        );
        test_sets.insert(
            set.to_string(),
            TestSetMetrics {
                n,
                labels: LABELS.iter().map(|s| s.to_string()).collect(),
                methods,
            },
        );
    }
    metrics_of("formats", test_sets)
}

fn traces() -> Traces {
    let t: Vec<f64> = (0..100).map(|k| k as f64 * 0.01).collect();
    let at = |t: f64, k: f64| [0.1 + 0.01 * (k * t).sin(), 0.02, 0.3];
    Traces {
        observers: vec![ObserverTrace {
            set: "real_2024_10_03".into(),
            trajectory: 4,
            true_label: LABELS[1].into(),
            predicted_label: LABELS[1].into(),
            t: t.clone(),
            observed: t.iter().map(|&t| at(t, 1.0)).collect(),
            observers: LABELS.iter().map(|s| s.to_string()).collect(),
            predicted: (0..3)
                .map(|o| t.iter().map(|&t| at(t, 1.0 + 0.2 * o as f64)).collect())
                .collect(),
            rmse: vec![1e-3, 2e-4, 3e-3],
        }],
        sweep: [0.0, 1e-3, 2e-3, 5e-3]
            .iter()
            .enumerate()
            .flat_map(|(i, &std)| {
                [method::MEKF_SURROGATE, method::MEKF_PHYSICS].map(|m| SweepPoint {
                    xyz_std: std,
                    surrogate_seed: None,
                    classifier_seed: None,
                    set: "twin_test".into(),
                    method: m.into(),
                    accuracy: (45 - 5 * i) as f64 / 50.0,
                    correct: 45 - 5 * i,
                    n: 50,
                })
            })
            .collect(),
        ..Default::default()
    }
}

fn timing() -> Vec<Timing> {
    [
        (method::MEKF_SURROGATE, "twin_test", 3e-2),
        (method::MEKF_SURROGATE, "real_2024_10_03", 3.1e-2),
        (method::MEKF_PHYSICS, "twin_test", 0.6),
    ]
    .map(|(what, set, s)| Timing {
        what: what.into(),
        set: set.into(),
        seconds_per_trajectory: s,
        trajectories: 50,
    })
    .to_vec()
}

/// Draws every figure of the synthetic folder and returns the figures folder.
fn draw(root: &Path) -> std::path::PathBuf {
    write_json(&root.join(files::METRICS), &metrics()).unwrap();
    write_json(&root.join(files::TRACES), &traces()).unwrap();
    std::fs::write(root.join(files::TIMING), timing_csv(&timing())).unwrap();
    plot_results(root).unwrap();
    let dir = root.join(files::FIGURES);
    keep_for_review(&dir, "formats");
    dir
}

/// The SVG figure `name`, parsed: every text and every element's attributes.
struct Svg {
    texts: Vec<String>,
    /// (tag, fill, stroke, points) of every element.
    shapes: Vec<(String, String, String, String)>,
}

fn svg(dir: &Path, name: &str) -> Svg {
    let path = dir.join(name);
    let text = std::fs::read_to_string(&path).unwrap();
    let doc = roxmltree::Document::parse(&text)
        .unwrap_or_else(|e| panic!("{}: not XML: {e}", path.display()));
    assert_eq!(doc.root_element().tag_name().name(), "svg");
    let mut texts = Vec::new();
    let mut shapes = Vec::new();
    for node in doc.descendants().filter(|n| n.is_element()) {
        let attr = |a: &str| node.attribute(a).unwrap_or("").to_string();
        if node.tag_name().name() == "text" {
            texts.push(node.text().unwrap_or("").trim().to_string());
        }
        shapes.push((
            node.tag_name().name().to_string(),
            attr("fill"),
            attr("stroke"),
            attr("points"),
        ));
    }
    Svg { texts, shapes }
}

impl Svg {
    fn count(&self, tag: &str, fill: &str) -> usize {
        self.shapes
            .iter()
            .filter(|s| s.0 == tag && s.1 == fill)
            .count()
    }

    fn has_text(&self, t: &str) -> bool {
        self.texts.iter().any(|x| x == t)
    }
}

#[test]
fn accuracy_svg_has_one_bar_per_method_and_set_and_readable_names() {
    let root = tempfile::tempdir().unwrap();
    let dir = draw(root.path());
    let s = svg(&dir, "accuracy.svg");
    // Two sets: two bars per method, and one square in the legend.
    assert_eq!(s.count("rect", BANK), 3, "{:?}", s.texts);
    assert_eq!(s.count("rect", PHYSICS), 3, "{:?}", s.texts);
    for name in [
        "paper's bank (surrogate)",
        "physics-twin bank",
        "twin test",
        "real (drop)",
    ] {
        assert_eq!(s.texts.iter().filter(|t| *t == name).count(), 1, "{name}");
    }
    assert!(
        !s.texts.iter().any(|t| t.contains("mekf_")),
        "{:?}",
        s.texts
    );
    // The axis ends at 100 %.
    assert!(s.has_text("100"), "{:?}", s.texts);
    assert!(!s.has_text("110") && !s.has_text("105"), "{:?}", s.texts);
}

#[test]
fn a_method_evaluated_on_part_of_a_set_shows_its_own_n() {
    let root = tempfile::tempdir().unwrap();
    let dir = draw(root.path());
    let s = svg(&dir, "accuracy.svg");
    // 40 of the physics bank's 50 twin-test runs: 80 %, with its n beside the value.
    assert!(s.has_text("80.0 %, n = 50"), "{:?}", s.texts);
    assert!(s.has_text("n = 300"), "{:?}", s.texts);
    assert!(s.has_text("93.7 %"), "{:?}", s.texts);
    // Its confusion matrix counts the same 50.
    let c = svg(&dir, "confusion_twin_test_mekf_physics.svg");
    assert!(c.has_text("twin test: 40/50 = 80.0 %"), "{:?}", c.texts);
}

#[test]
fn sweep_svg_has_a_marker_and_an_interval_per_point() {
    let root = tempfile::tempdir().unwrap();
    let dir = draw(root.path());
    let s = svg(&dir, "sweep.svg");
    for colour in [BANK, PHYSICS] {
        assert_eq!(s.count("circle", colour), 4, "{colour}");
        // An interval is a vertical two-point line of the curve's colour.
        let intervals = s
            .shapes
            .iter()
            .filter(|e| e.0 == "polyline" && e.2 == colour)
            .filter(|e| {
                let pts: Vec<&str> = e.3.split_whitespace().collect();
                pts.len() == 2
                    && pts[0].split(',').next() == pts[1].split(',').next()
                    && pts[0] != pts[1]
            })
            .count();
        assert_eq!(intervals, 4, "{colour}");
    }
}

#[test]
fn timing_is_a_dot_plot_and_observers_a_panel_each() {
    let root = tempfile::tempdir().unwrap();
    let dir = draw(root.path());
    let t = svg(&dir, "timing.svg");
    assert_eq!(t.count("rect", BANK), 0, "no bars");
    // The bank's two sets: a filled circle (twin test) and an open triangle (real).
    assert_eq!(t.count("circle", BANK), 1);
    assert!(t.has_text("paper's bank (surrogate)") && t.has_text("real (drop)"));
    let o = svg(&dir, "observers_real_2024_10_03_4.svg");
    let panels: Vec<&String> = o
        .texts
        .iter()
        .filter(|t| t.starts_with("observer "))
        .collect();
    assert_eq!(panels.len(), 3, "{panels:?}");
    assert!(o.has_text("observer m1 stuck: RMSE 0.20 mm"), "{panels:?}");
}

#[test]
fn pdfs_are_pdfs_with_the_font_embedded() {
    let root = tempfile::tempdir().unwrap();
    let dir = draw(root.path());
    // Every PNG has its SVG and PDF beside it, and nothing else is there.
    let pngs: Vec<String> = listing(&dir)
        .into_iter()
        .filter(|n| n.ends_with(".png"))
        .collect();
    assert_eq!(pngs.len(), 8, "{pngs:?}");
    assert_eq!(listing(&dir), with_siblings(&pngs));
    assert_eq!(png_size(&dir.join("accuracy.png")).0, 1050);
    for name in ["accuracy.pdf", "sweep.pdf", "timing.pdf"] {
        let bytes = std::fs::read(dir.join(name)).unwrap();
        assert_eq!(&bytes[..5], b"%PDF-", "{name}");
        assert!(bytes.len() > 5_000, "{name}: only {} bytes", bytes.len());
        let has = |needle: &[u8]| bytes.windows(needle.len()).any(|w| w == needle);
        assert!(has(b"DejaVuSans"), "{name}: font not embedded");
        assert!(has(b"%%EOF"), "{name}: truncated");
    }
}
