//! Shared helpers of the plot tests.

use std::collections::BTreeMap;
use std::path::Path;

use twinfault_results::{Metrics, TestSetMetrics};

/// The eight bytes every PNG starts with.
pub const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];

/// Checks that `path` is a PNG and returns its width and height from the IHDR chunk
/// (bytes 16..24, big-endian), and its size in bytes.
pub fn png_size(path: &Path) -> (u32, u32, usize) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(
        bytes.len() > 33,
        "{}: only {} bytes",
        path.display(),
        bytes.len()
    );
    assert_eq!(bytes[..8], PNG_SIGNATURE, "{}: not a PNG", path.display());
    assert_eq!(
        &bytes[12..16],
        b"IHDR",
        "{}: first chunk is not IHDR",
        path.display()
    );
    let w = u32::from_be_bytes([bytes[16], bytes[17], bytes[18], bytes[19]]);
    let h = u32::from_be_bytes([bytes[20], bytes[21], bytes[22], bytes[23]]);
    (w, h, bytes.len())
}

/// Names of the files in `dir`, sorted.
pub fn listing(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// Copies the figures in `dir` to `$TWINFAULT_PLOT_KEEP/<name>/` when that variable is set, for
/// looking at them after the test (the temporary folder is removed).
pub fn keep_for_review(dir: &Path, name: &str) {
    let Some(keep) = std::env::var_os("TWINFAULT_PLOT_KEEP") else {
        return;
    };
    let target = Path::new(&keep).join(name);
    std::fs::create_dir_all(&target).unwrap();
    for f in listing(dir) {
        std::fs::copy(dir.join(&f), target.join(&f)).unwrap();
    }
}

/// Every file a figure `name.png` comes with: itself, its SVG and its PDF, sorted.
pub fn with_siblings<S: AsRef<str>>(names: &[S]) -> Vec<String> {
    let mut all: Vec<String> = names
        .iter()
        .flat_map(|n| {
            let n = n.as_ref();
            let stem = n.trim_end_matches(".png");
            [n.to_string(), format!("{stem}.svg"), format!("{stem}.pdf")]
        })
        .collect();
    all.sort();
    all
}

/// `metrics.json` of experiment `name` with these test sets and nothing else.
// Not every test file that shares this module draws results.
#[allow(dead_code)]
pub fn metrics_of(name: &str, test_sets: BTreeMap<String, TestSetMetrics>) -> Metrics {
    Metrics {
        experiment: name.into(),
        test_sets,
        surrogate: Default::default(),
        twin: Default::default(),
        calibration: None,
        stage_seconds: BTreeMap::new(),
        stage_cached: BTreeMap::new(),
        version: "test".into(),
        provenance: Default::default(),
    }
}

/// Writes `value` as pretty JSON to `path`.
// Not every test file that shares this module writes results.
#[allow(dead_code)]
pub fn write_json(path: &std::path::Path, value: &impl serde::Serialize) -> std::io::Result<()> {
    std::fs::write(path, serde_json::to_vec_pretty(value)?)
}
