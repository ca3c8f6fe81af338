//! Broken saved-model folders: each is refused at load with an error naming the file at fault
//! and what was expected. The first five are regressions found by `tests/fuzz_models.rs`:
//! before `src/saved.rs`, a huge `diagnosed` sized the network skeleton from the file, NaN or
//! 1e308 statistics and NaN weights loaded and stepped to NaN, and an out-of-range config
//! value gave an error that named no file.

mod common;

use std::path::Path;

use common::saved;
use twinfault_learn::{Classifier, Surrogate};

/// Replaces the first `from` with `to` in `dir/file`.
fn edit(dir: &Path, file: &str, from: &str, to: &str) {
    let path = dir.join(file);
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains(from), "{file} has no `{from}`:\n{text}");
    std::fs::write(&path, text.replacen(from, to, 1)).unwrap();
}

fn expect(result: Result<(), String>, dir: &Path, file: &str, words: &[&str]) {
    let msg = result.expect_err("the broken folder must be refused");
    assert!(
        msg.contains(&dir.join(file).display().to_string()),
        "does not name {file}: {msg}"
    );
    for w in words {
        assert!(msg.contains(w), "`{w}` not in: {msg}");
    }
}

fn surrogate(dir: &Path) -> Result<(), String> {
    Surrogate::load(dir).map(|_| ()).map_err(|e| e.to_string())
}

fn classifier(dir: &Path) -> Result<(), String> {
    Classifier::load(dir).map(|_| ()).map_err(|e| e.to_string())
}

#[test]
fn a_huge_motor_count_is_refused_before_a_network_is_built() {
    let dir = tempfile::tempdir().unwrap();
    saved::surrogate(dir.path());
    edit(
        dir.path(),
        "normalization.json",
        "\"diagnosed\": 4",
        "\"diagnosed\": 1000000000000",
    );
    let start = std::time::Instant::now();
    expect(
        surrogate(dir.path()),
        dir.path(),
        "normalization.json",
        &["`diagnosed` = 1000000000000", "1..=64"],
    );
    assert!(start.elapsed().as_secs() < 2);
}

#[test]
fn huge_or_missing_statistics_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    saved::surrogate(dir.path());
    let text = std::fs::read_to_string(dir.path().join("normalization.json")).unwrap();
    let norm: serde_json::Value = serde_json::from_str(&text).unwrap();
    let first_sd = norm["state"]["sd"][0].to_string();
    edit(dir.path(), "normalization.json", &first_sd, "1e308");
    expect(
        surrogate(dir.path()),
        dir.path(),
        "normalization.json",
        &["`state.sd[0]` = 1e308"],
    );
    saved::surrogate(dir.path());
    let text = std::fs::read_to_string(dir.path().join("normalization.json")).unwrap();
    let mut norm: serde_json::Value = serde_json::from_str(&text).unwrap();
    norm["tracking"]["mean"].as_array_mut().unwrap().pop();
    std::fs::write(dir.path().join("normalization.json"), norm.to_string()).unwrap();
    expect(
        surrogate(dir.path()),
        dir.path(),
        "normalization.json",
        &["`tracking` has 3 means", "expected 4"],
    );
}

#[test]
fn a_non_finite_weight_is_refused_with_its_tensor_named() {
    let dir = tempfile::tempdir().unwrap();
    saved::surrogate(dir.path());
    let path = dir.path().join("model.bpk");
    let mut bytes = std::fs::read(&path).unwrap();
    let n = bytes.len();
    bytes[n - 4..].copy_from_slice(&f32::NAN.to_le_bytes());
    std::fs::write(&path, bytes).unwrap();
    expect(
        surrogate(dir.path()),
        dir.path(),
        "model.bpk",
        &["tensor `", "NaN", "every weight must be finite"],
    );
}

#[test]
fn an_out_of_range_config_names_its_file() {
    let dir = tempfile::tempdir().unwrap();
    saved::surrogate(dir.path());
    edit(
        dir.path(),
        "config.json",
        "\"hidden_size\": 8",
        "\"hidden_size\": 0",
    );
    expect(
        surrogate(dir.path()),
        dir.path(),
        "config.json",
        &["hidden_size", "1..=1024"],
    );
}

#[test]
fn a_classifier_with_impossible_meta_or_statistics_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    saved::classifier(dir.path());
    edit(
        dir.path(),
        "meta.json",
        "\"classes\": 2",
        "\"classes\": 18446744073709551615",
    );
    expect(
        classifier(dir.path()),
        dir.path(),
        "meta.json",
        &["`classes` = 18446744073709551615", "1..=256"],
    );
    saved::classifier(dir.path());
    edit(
        dir.path(),
        "standardization.json",
        "\"diagnosed\": 4",
        "\"diagnosed\": 2",
    );
    expect(
        classifier(dir.path()),
        dir.path(),
        "standardization.json",
        &["`features` has 7 means", "expected 5"],
    );
    saved::classifier(dir.path());
    edit(dir.path(), "config.json", "\"layers\": 1", "\"layers\": 9");
    expect(
        classifier(dir.path()),
        dir.path(),
        "config.json",
        &["layers", "1..=4"],
    );
}

#[test]
fn truncated_files_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    saved::classifier(dir.path());
    let path = dir.path().join("model.bpk");
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    expect(
        classifier(dir.path()),
        dir.path(),
        "model.bpk",
        &["model record"],
    );
    saved::classifier(dir.path());
    let path = dir.path().join("standardization.json");
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::write(&path, &text[..text.len() / 2]).unwrap();
    expect(
        classifier(dir.path()),
        dir.path(),
        "standardization.json",
        &["bad JSON"],
    );
}
