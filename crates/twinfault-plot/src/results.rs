//! [`plot_results`]: every figure of a results folder, from the saved files only.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use twinfault_results::{
    Fidelity, Metrics, ObserverTrace, Traces, files, parse_predictions_csv, parse_timing_csv,
};

use crate::error::PlotError;
use crate::figures::{accuracy, confusion, onset, residuals, sag, series, sweep, timing};
use crate::names::file_part;

/// Reads `path` as text; `None` if it does not exist (any other I/O error is an error).
fn read_optional(path: &Path) -> Result<Option<String>, PlotError> {
    match std::fs::read_to_string(path) {
        Ok(text) => Ok(Some(text)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(source) => Err(PlotError::Io {
            path: path.to_path_buf(),
            action: "cannot read",
            source,
        }),
    }
}

fn parse_json<T: serde::de::DeserializeOwned>(text: &str, path: &Path) -> Result<T, PlotError> {
    serde_json::from_str(text).map_err(|source| PlotError::Json {
        path: path.to_path_buf(),
        source,
    })
}

/// Draws every figure of the results folder `dir` (as written by `twinfault run`) into
/// `dir/figures/` and returns the PNG paths written, in drawing order; each has an `.svg` and a
/// `.pdf` of the same drawing beside it.
///
/// `metrics.json` is required; `predictions.csv`, `timing.csv` and `traces.json` are optional
/// and their figures are skipped when they are absent. A figure without any finite data to show
/// (an empty trace, all values NaN) is skipped as well. A seed study (a sweep over seeds) draws
/// only its traces' figures: its result is the spread over the seeds, a table in report.md.
/// Figures, each written atomically:
///
/// - `observers_<set>_<trajectory>.png` (traces): each observer's residual, the distance of its
///   one-step prediction from the observed position (mm), one panel per observer on a shared
///   scale, with its RMSE — the paper's Figs. 3–4;
/// - `confusion_<set>_<method>.png` (metrics): the confusion matrix with counts, shaded by the
///   share of each true label, titled with the accuracy;
/// - `accuracy.png` (metrics): accuracy (0–100 %) per test set and method with Wilson 95 %
///   intervals, each bar's n its own (a method may see part of a set), and the paper's 94 %
///   (bank) and 61 % (LSTM) as reference lines;
/// - `timing.png` (timing): a dot plot of seconds per trajectory on a log axis, a row per
///   method and a marker per test set, with the twin generation and the research group's
///   Simulink twin (8 s per trajectory);
/// - `residuals.png` (predictions): per test set, box plots and points of each observer's
///   residual RMSE (mm, log scale) of the `mekf_surrogate` bank, grouped by true label;
/// - `surrogate_free_run_<source>.png` (traces; `_<trajectory>` appended when a source has
///   several): x, y, z truth against the free-running surrogate;
/// - `fidelity.png` (traces, if measured): a real run against its replay in the twin, joints
///   (degrees, with the command) and x, y, z (mm);
/// - `sag.png` (traces, if measured): per motor, the healthy real runs' end-of-move errors
///   against the joint's gravity torque, measured and replayed;
/// - `sweep.png` (traces, noise sweeps): accuracy against the xyz noise standard deviation,
///   with Wilson 95 % intervals from the saved counts.
///
/// Methods and test sets appear under readable names (`paper's bank (surrogate)`,
/// `real (drop)`); file names keep the identifiers of the results.
pub fn plot_results(dir: &Path) -> Result<Vec<PathBuf>, PlotError> {
    let metrics_path = dir.join(files::METRICS);
    let Some(text) = read_optional(&metrics_path)? else {
        return Err(PlotError::Missing {
            path: metrics_path,
            needed_for: "every results figure",
        });
    };
    let metrics: Metrics = parse_json(&text, &metrics_path)?;
    let pred_path = dir.join(files::PREDICTIONS);
    let predictions = match read_optional(&pred_path)? {
        Some(text) => Some(parse_predictions_csv(&text, &pred_path)?),
        None => None,
    };
    let timing_path = dir.join(files::TIMING);
    let timing_rows = match read_optional(&timing_path)? {
        Some(text) => Some(parse_timing_csv(&text, &timing_path)?),
        None => None,
    };
    let traces = read_traces(dir)?;

    let out = dir.join(files::FIGURES);
    let mut written = Vec::new();
    let mut keep = |p: Option<PathBuf>| written.extend(p);

    if let Some(tr) = &traces {
        observer_figures(&out, &tr.observers)?
            .into_iter()
            .for_each(|p| keep(Some(p)));
        for d in &tr.detections {
            keep(series::detection(&out, d)?);
        }
    }
    // A seed study's points (`SET@TAG`) differ by a seed only: its result is the spread over
    // the seeds, report.md's table, not a figure per point and set (9 points x 3 sets make the
    // per-set figures unreadable).
    let seed_study = traces.as_ref().is_some_and(|tr| {
        tr.sweep
            .iter()
            .any(|p| p.surrogate_seed.is_some() || p.classifier_seed.is_some())
    });
    if !seed_study {
        for (set, t) in &metrics.test_sets {
            for (method, m) in &t.methods {
                keep(confusion::confusion(&out, set, t.n, &t.labels, method, m)?);
            }
        }
        keep(accuracy::accuracy(&out, &metrics)?);
        keep(onset::onset(&out, &metrics)?);
        if let Some(rows) = &timing_rows {
            keep(timing::timing(&out, rows)?);
        }
        if let Some(rows) = &predictions {
            keep(residuals::residuals(&out, rows, Some(&metrics))?);
        }
    }
    if let Some(tr) = &traces {
        let mut per_source: BTreeMap<&str, usize> = BTreeMap::new();
        for f in &tr.free_runs {
            *per_source.entry(f.source.as_str()).or_default() += 1;
        }
        for f in &tr.free_runs {
            let name = if per_source[f.source.as_str()] > 1 {
                format!(
                    "surrogate_free_run_{}_{}.png",
                    file_part(&f.source),
                    f.trajectory
                )
            } else {
                format!("surrogate_free_run_{}.png", file_part(&f.source))
            };
            keep(series::free_run(&out, f, &name)?);
        }
        if let Some(f) = &tr.fidelity {
            for figure in fidelity_figures(&out, f)? {
                keep(Some(figure));
            }
        }
        // Accuracy against noise; a seed study's spread is a table in report.md.
        let noise: Vec<_> = tr
            .sweep
            .iter()
            .filter(|p| p.surrogate_seed.is_none() && p.classifier_seed.is_none())
            .cloned()
            .collect();
        if !noise.is_empty() {
            keep(sweep::sweep(&out, &noise)?);
        }
    }
    Ok(written)
}

/// `traces.json` of `dir`, if there is one.
fn read_traces(dir: &Path) -> Result<Option<Traces>, PlotError> {
    let path = dir.join(files::TRACES);
    match read_optional(&path)? {
        Some(text) => Ok(Some(parse_json(&text, &path)?)),
        None => Ok(None),
    }
}

/// `fidelity.png` and `sag.png` of a fidelity measurement.
fn fidelity_figures(out: &Path, f: &Fidelity) -> Result<Vec<PathBuf>, PlotError> {
    let mut written: Vec<PathBuf> = series::fidelity(out, f)?.into_iter().collect();
    written.extend(sag::sag(out, &f.sag, &f.sag_points)?);
    Ok(written)
}

/// The figures of a `twinfault diagnose --trace` folder (`traces.json` with observer traces, no
/// `metrics.json`): one `observers_<set>_<trajectory>.png` per trace in `dir/figures/`.
pub fn plot_observer_traces(dir: &Path) -> Result<Vec<PathBuf>, PlotError> {
    let Some(traces) = read_traces(dir)? else {
        return Err(PlotError::Missing {
            path: dir.join(files::TRACES),
            needed_for: "the observer figures",
        });
    };
    observer_figures(&dir.join(files::FIGURES), &traces.observers)
}

/// `observers_<set>_<trajectory>.png` of each trace into `out` (a trace with nothing finite to
/// show is skipped); the PNG paths written, in order.
fn observer_figures(out: &Path, traces: &[ObserverTrace]) -> Result<Vec<PathBuf>, PlotError> {
    let mut written = Vec::new();
    for o in traces {
        written.extend(series::observers(out, o)?);
    }
    Ok(written)
}

/// The figures of a fidelity measurement alone (`twinfault fidelity`'s folder: `traces.json`
/// with its `fidelity`, no `metrics.json`): `fidelity.png` and `sag.png`. Nothing when the
/// traces hold no fidelity.
pub fn plot_fidelity(dir: &Path) -> Result<Vec<PathBuf>, PlotError> {
    let Some(traces) = read_traces(dir)? else {
        return Err(PlotError::Missing {
            path: dir.join(files::TRACES),
            needed_for: "the fidelity figures",
        });
    };
    match &traces.fidelity {
        Some(f) => fidelity_figures(&dir.join(files::FIGURES), f),
        None => Ok(Vec::new()),
    }
}
