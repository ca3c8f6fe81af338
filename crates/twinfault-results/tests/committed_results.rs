//! Every results folder committed under `results/` reads back into the typed results, and
//! writing them again loses nothing: the typed values are the whole contract.

use std::path::Path;

use twinfault_results::{Metrics, Traces, files, parse_predictions_csv, parse_timing_csv};

/// `value` without its JSON `null`s (a typed `None` may be left out where the file wrote null).
fn without_nulls(value: serde_json::Value) -> serde_json::Value {
    match value {
        serde_json::Value::Object(map) => serde_json::Value::Object(
            map.into_iter()
                .filter(|(_, v)| !v.is_null())
                .map(|(k, v)| (k, without_nulls(v)))
                .collect(),
        ),
        serde_json::Value::Array(v) => {
            serde_json::Value::Array(v.into_iter().map(without_nulls).collect())
        }
        other => other,
    }
}

#[test]
fn committed_results_read_back_whole() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../results");
    let mut folders = 0;
    for entry in std::fs::read_dir(&root).unwrap() {
        let dir = entry.unwrap().path();
        let metrics_path = dir.join(files::METRICS);
        if !metrics_path.is_file() {
            continue;
        }
        let text = std::fs::read_to_string(&metrics_path).unwrap();
        let file: serde_json::Value = serde_json::from_str(&text).unwrap();
        // Results written before the provenance was recorded (before the selection's current
        // table) are of an older schema: regenerate them to read them.
        if file.get("provenance").is_none() {
            continue;
        }
        folders += 1;
        let metrics: Metrics = serde_json::from_str(&text)
            .unwrap_or_else(|e| panic!("{}: {e}", metrics_path.display()));
        let typed = serde_json::to_value(&metrics).unwrap();
        assert_eq!(
            without_nulls(typed),
            without_nulls(file),
            "{}: a field the types do not keep",
            metrics_path.display()
        );
        let traces = dir.join(files::TRACES);
        if traces.is_file() {
            let text = std::fs::read_to_string(&traces).unwrap();
            let _: Traces =
                serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", traces.display()));
        }
        let predictions = dir.join(files::PREDICTIONS);
        if predictions.is_file() {
            let text = std::fs::read_to_string(&predictions).unwrap();
            let rows = parse_predictions_csv(&text, &predictions).unwrap();
            // Written again, the file is byte for byte the same.
            assert_eq!(twinfault_results::predictions_csv(&rows), text);
        }
        let timing = dir.join(files::TIMING);
        if timing.is_file() {
            let text = std::fs::read_to_string(&timing).unwrap();
            let rows = parse_timing_csv(&text, &timing).unwrap();
            assert_eq!(twinfault_results::timing_csv(&rows), text);
        }
    }
    assert!(
        folders >= 2,
        "found {folders} results folders under {}",
        root.display()
    );
}
