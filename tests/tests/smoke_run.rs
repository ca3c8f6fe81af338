//! `experiments/smoke.toml` through every stage into a temporary directory: the metrics follow
//! the contract, the confusion matrices sum to n, the figures are valid PNGs, a rerun is served
//! from the cache, and `diagnose` works on the saved models.

use std::path::Path;

use serde_json::Value;
use twinfault_experiments::diagnose::BankChoice;
use twinfault_experiments::{ExperimentConfig, RunOptions};

fn png_size(path: &Path) -> (u32, u32) {
    let bytes = std::fs::read(path).unwrap();
    assert!(bytes.len() > 24, "{} is too short", path.display());
    assert_eq!(
        &bytes[..8],
        b"\x89PNG\r\n\x1a\n",
        "{} is not a PNG",
        path.display()
    );
    assert_eq!(&bytes[12..16], b"IHDR");
    let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
    let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
    (w, h)
}

/// `experiments/smoke.toml` with `overrides` (`key=value`) run into a new temporary directory.
fn run_smoke(
    overrides: &[&str],
) -> (
    tempfile::TempDir,
    twinfault_experiments::Experiment,
    RunOptions,
    twinfault_experiments::RunSummary,
) {
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments/smoke.toml");
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    let exp = ExperimentConfig::load_with(&config, &overrides).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let opts = RunOptions {
        results_dir: tmp.path().join("results"),
        runs_dir: tmp.path().join("runs"),
        force: Vec::new(),
        quiet: true,
    };
    let summary = twinfault_experiments::run(&exp, &opts).unwrap();
    (tmp, exp, opts, summary)
}

#[test]
fn smoke_experiment_runs_every_stage_and_writes_the_contract() {
    let (tmp, exp, opts, summary) = run_smoke(&[]);
    let figures = twinfault_plot::plot_results(&summary.results).unwrap();

    // metrics.json follows the contract.
    let text = std::fs::read_to_string(summary.results.join("metrics.json")).unwrap();
    let m: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(m["experiment"], "smoke");
    // A first run computes every stage, and says so.
    for stage in twinfault_experiments::Stage::NAMES {
        assert_eq!(
            m["stage_cached"][stage], false,
            "{stage}: {}",
            m["stage_cached"]
        );
    }
    let sets = m["test_sets"].as_object().unwrap();
    for set in ["twin_test", "real_2024_10_03"] {
        let s = &sets[set];
        let n = s["n"].as_u64().unwrap() as usize;
        let labels = s["labels"].as_array().unwrap();
        assert_eq!(labels.len(), 5, "{set}");
        if set == "real_2024_10_03" {
            assert_eq!(n, 50);
        }
        for method in ["mekf_surrogate", "mekf_physics", "lstm_classifier"] {
            let mm = &s["methods"][method];
            let acc = mm["accuracy"]
                .as_f64()
                .unwrap_or_else(|| panic!("{set}/{method}: {mm}"));
            let correct = mm["correct"].as_u64().unwrap() as usize;
            let confusion: Vec<Vec<u64>> = serde_json::from_value(mm["confusion"].clone()).unwrap();
            assert_eq!(confusion.len(), labels.len());
            assert!(confusion.iter().all(|r| r.len() == labels.len()));
            let total: u64 = confusion.iter().flatten().sum();
            let diag: u64 = (0..labels.len()).map(|i| confusion[i][i]).sum();
            // The physics bank may evaluate a subset of the twin test set.
            let evaluated = mm["extra"]["evaluated_trajectories"]
                .as_u64()
                .map_or(n, |v| v as usize);
            assert_eq!(
                total as usize, evaluated,
                "{set}/{method}: confusion sums to n"
            );
            assert_eq!(diag as usize, correct);
            assert!((acc - correct as f64 / evaluated as f64).abs() < 1e-12);
            assert!(mm["seconds_per_trajectory"].as_f64().unwrap() > 0.0);
        }
        // The paper's bank dates every run (its onset is a change point of the whole run, not
        // an alarm), reports both decision protocols, and its known-onset variant holds from the
        // true onset.
        let paper = &s["methods"]["mekf_surrogate"]["extra"];
        assert_eq!(
            paper["onset"]["dated"], paper["onset"]["faulty"],
            "{set}: {paper}"
        );
        let protocols = &paper["protocols"];
        for key in ["detect_then_isolate", "argmin_all"] {
            assert!(
                protocols[key].as_u64().unwrap() as usize <= n,
                "{set}: {protocols}"
            );
        }
        let known = &s["methods"]["mekf_surrogate_known_onset"]["extra"]["onset"];
        assert!(
            known["median_onset_error_s"].as_f64().unwrap() < 1e-9,
            "{set}: {known}"
        );
        // The online bank, fed one sample at a time, ends with the batch bank's diagnosis (the
        // augmented bank: the online bank starts stuck observers at its alarm).
        let sur = &s["methods"]["mekf_surrogate_augmented"];
        let online = &sur["extra"]["online"];
        let count = |key: &str| {
            online[key]
                .as_u64()
                .unwrap_or_else(|| panic!("{set}: online.{key} in {online}"))
        };
        assert_eq!((count("faulty") + count("healthy")) as usize, n);
        assert!(count("detected") <= count("faulty"));
        assert!(count("isolated_early_correct") <= count("isolated_early"));
        assert!(count("isolated_early") <= count("faulty"));
        assert!(count("healthy_alarms") <= count("healthy"));
        assert_eq!(count("final_correct"), sur["correct"].as_u64().unwrap());
        let seeds = s["methods"]["lstm_classifier"]["extra"]["seeds"]
            .as_array()
            .unwrap();
        assert_eq!(seeds.len(), 2, "one accuracy per classifier seed");
    }
    assert!(m["surrogate"]["one_step_rmse_mm"]["twin"].as_f64().unwrap() > 0.0);
    assert!(
        m["surrogate"]["free_run_rmse_mm"]["real_healthy"]
            .as_f64()
            .unwrap()
            > 0.0
    );
    assert!(m["surrogate"]["step_us"].as_f64().unwrap() > 0.0);
    assert!(m["surrogate"]["step_burn_us"].as_f64().unwrap() > 0.0);

    // The other result files.
    for f in [
        "predictions.csv",
        "timing.csv",
        "report.md",
        "config.resolved.toml",
        "traces.json",
        "fidelity.csv",
    ] {
        let p = summary.results.join(f);
        assert!(
            std::fs::metadata(&p).map(|m| m.len() > 0).unwrap_or(false),
            "{f} missing or empty"
        );
    }
    let predictions = std::fs::read_to_string(summary.results.join("predictions.csv")).unwrap();
    let rows = predictions.lines().count() - 1;
    assert!(rows >= 3 * 50, "one row per trajectory and method: {rows}");

    // Figures exist and are valid PNGs.
    assert!(figures.len() >= 6, "{figures:?}");
    for name in ["accuracy.png", "timing.png"] {
        assert!(
            figures.iter().any(|f| f.ends_with(name)),
            "{name} in {figures:?}"
        );
    }
    for f in &figures {
        let (w, h) = png_size(f);
        assert!(w >= 400 && h >= 300, "{}: {w}x{h}", f.display());
    }

    // A rerun comes from the cache, and keeps the hand-written notes of the results folder.
    let notes = summary.results.join("NOTES.md");
    std::fs::write(&notes, "# what we learnt\n").unwrap();
    let again = twinfault_experiments::run(&exp, &opts).unwrap();
    assert_eq!(
        std::fs::read_to_string(&notes).unwrap(),
        "# what we learnt\n"
    );
    for (stage, _, outcome) in &again.stages {
        assert_eq!(
            *outcome,
            twinfault_experiments::cache::StageOutcome::Cached,
            "{stage} recomputed"
        );
    }
    assert_eq!(
        again.metrics.test_sets["real_2024_10_03"].methods["mekf_surrogate"].correct,
        summary.metrics.test_sets["real_2024_10_03"].methods["mekf_surrogate"].correct
    );
    // ... and its metrics say so: they describe the run that wrote them, not the cached one.
    for stage in twinfault_experiments::Stage::NAMES {
        assert_eq!(
            again.metrics.stage_cached.get(stage),
            Some(&true),
            "{stage}: {:?}",
            again.metrics.stage_cached
        );
    }
    let report = std::fs::read_to_string(summary.results.join("report.md")).unwrap();
    assert!(
        report.contains("- surrogate: 0.0 (from the cache)"),
        "{report}"
    );

    // Each bank's selection: one kept row, within one standard error of the best criterion, and
    // no row within it that is simpler (detect-then-isolate first, then smaller factors and trim).
    let selection = m["calibration"]["selection_on_twin_calibration_split"]
        .as_array()
        .unwrap();
    for bank in ["mekf_surrogate", "mekf_surrogate_augmented", "mekf_physics"] {
        let all: Vec<&Value> = selection.iter().filter(|r| r["bank"] == bank).collect();
        assert!(!all.is_empty(), "{bank} has no selection rows");
        // Points dropped by the halving were scored on fewer runs and are no candidates.
        let (dropped, rows): (Vec<&Value>, Vec<&Value>) =
            all.into_iter().partition(|r| r["dropped"] == true);
        let n = rows[0]["n"].as_u64().unwrap();
        assert!(rows.iter().all(|r| r["n"].as_u64() == Some(n)), "{bank}");
        assert!(
            dropped
                .iter()
                .all(|r| r["n"].as_u64().unwrap() < n && r["chosen"] == false),
            "{bank}: {dropped:?}"
        );
        // smoke.toml's halving drops a point in the augmented bank (its runs are fixed), so the
        // drop path runs end to end here. The paper's bank tries its onset profile at every
        // width of smoke.toml's (0 and 10 steps), both from one run per grid point.
        if bank == "mekf_surrogate_augmented" {
            assert!(!dropped.is_empty(), "{bank}: nothing dropped");
        }
        // Each surrogate bank runs on its own grid of smoke.toml's: the paper's bank on
        // `paper_q_*_scale_grid`, the augmented one on the default 3 x 3.
        let factors: std::collections::BTreeSet<(String, String)> = rows
            .iter()
            .chain(&dropped)
            .map(|r| (r["q_scale"].to_string(), r["q_xyz_scale"].to_string()))
            .collect();
        match bank {
            "mekf_surrogate" => assert_eq!(factors.len(), 2, "{bank}: {factors:?}"),
            "mekf_surrogate_augmented" => assert_eq!(factors.len(), 9, "{bank}: {factors:?}"),
            _ => {}
        }
        if bank == "mekf_surrogate" {
            assert!(
                rows.iter().all(|r| r["q_scale"] == 1.0
                    && [0.1, 1.0].contains(&r["q_xyz_scale"].as_f64().unwrap())),
                "{bank}"
            );
            let profiled = rows
                .iter()
                .filter(|r| r["onset_profile_span"] == 10)
                .count();
            assert!(profiled > 0 && 2 * profiled == rows.len(), "{bank}");
            assert!(
                rows.iter()
                    .all(|r| r["onset_profile_span"].is_null() || r["onset_profile_span"] == 10)
            );
        }
        let kept: Vec<&&Value> = rows.iter().filter(|r| r["chosen"] == true).collect();
        assert_eq!(kept.len(), 1, "{bank}");
        let f = |r: &Value, k: &str| r[k].as_f64().unwrap();
        let best = rows
            .iter()
            .map(|r| f(r, "criterion"))
            .fold(f64::MIN, f64::max);
        let best_row = rows.iter().find(|r| f(r, "criterion") == best).unwrap();
        assert!(f(kept[0], "criterion") >= best - f(best_row, "criterion_se") - 1e-12);
        let key = |r: &Value| {
            (
                r["protocol"] != "detect_then_isolate",
                f(r, "q_scale"),
                f(r, "q_xyz_scale"),
                f(r, "trim_fraction"),
            )
        };
        for r in rows.iter().filter(|r| r["within_one_se"] == true) {
            let (a, b) = (key(r), key(kept[0]));
            assert!(
                (a.0, a.1, a.2, a.3) >= (b.0, b.1, b.2, b.3) || a.partial_cmp(&b).is_none(),
                "{bank}: {r} is simpler than the kept {}",
                kept[0]
            );
        }
    }

    // The detector's clip was chosen on the twin calibration split: one row per candidate of
    // smoke.toml, one kept, ranked first by (correct, alarms); the saved bank uses it.
    let rows = m["calibration"]["detector_selection_on_twin_calibration_split"]
        .as_array()
        .unwrap();
    assert_eq!(rows.len(), 2, "{rows:?}");
    let kept: Vec<&Value> = rows.iter().filter(|r| r["chosen"] == true).collect();
    assert_eq!(kept.len(), 1);
    let rank = |r: &Value| {
        (
            r["correct"].as_u64().unwrap(),
            r["detected"].as_u64().unwrap(),
        )
    };
    for r in rows {
        assert!(
            rank(r) <= rank(kept[0]),
            "{r} outranks the kept {}",
            kept[0]
        );
        assert!(r["detected"].as_u64() <= r["faulty"].as_u64());
        assert!(
            r["threshold"]
                .as_f64()
                .is_some_and(|t| t.is_finite() && t > 0.0)
        );
    }
    let bank: Value =
        serde_json::from_str(&std::fs::read_to_string(summary.models.join("bank.json")).unwrap())
            .unwrap();
    assert_eq!(
        bank["augmented"]["detection"]["llr_clip"], kept[0]["llr_clip"],
        "the saved augmented bank carries the kept clip"
    );

    // The saved models diagnose any dataset in our format.
    let cache_ds = std::fs::read_dir(tmp.path().join("runs/cache"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("import-drop")
        })
        .unwrap()
        .join("dataset");
    // Each bank gives the labels the evaluation predicted on the same real runs.
    let predictions = std::fs::read_to_string(summary.results.join("predictions.csv")).unwrap();
    // The default is the augmented bank when the models have one.
    for (choice, method) in [
        (BankChoice::Standard, "mekf_surrogate"),
        (BankChoice::Augmented, "mekf_surrogate_augmented"),
        (BankChoice::Recommended, "mekf_surrogate_augmented"),
    ] {
        let (observers, rows) =
            twinfault_experiments::diagnose::diagnose(&summary.models, &cache_ds, choice).unwrap();
        assert_eq!(observers.len(), 5);
        assert_eq!(rows.len(), 50);
        let csv = twinfault_experiments::diagnose::diagnosis_csv(&observers, &rows);
        assert!(
            csv.lines()
                .next()
                .unwrap()
                .starts_with("trajectory,true_label,predicted_label,rmse_mm_healthy")
        );
        let evaluated: Vec<(u32, &str)> = predictions
            .lines()
            .map(|l| l.split(',').collect::<Vec<_>>())
            .filter(|f| f[0] == "real_2024_10_03" && f[1] == method)
            .map(|f| (f[2].parse().unwrap(), f[4]))
            .collect();
        let diagnosed: Vec<(u32, &str)> = rows
            .iter()
            .map(|r| (r.trajectory, r.predicted_label.as_str()))
            .collect();
        assert_eq!(diagnosed, evaluated, "{method}");
    }

    // Traced trajectories: their observers step by step, with the diagnosis they had untraced.
    use twinfault_experiments::tools::diagnose::{TraceRequest, run as diagnose_run};
    // The standard bank on the real runs, two of them traced (the eighth before the first).
    let trace_into = |ids: Vec<u32>, folder: &str| {
        let request = TraceRequest {
            ids,
            dir: tmp.path().join(folder),
        };
        let done = diagnose_run(
            &summary.models,
            &cache_ds,
            BankChoice::Standard,
            None,
            Some(&request),
        );
        (request, done)
    };
    let real_ids: Vec<u32> = predictions
        .lines()
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|f| f[0] == "real_2024_10_03" && f[1] == "mekf_surrogate")
        .map(|f| f[2].parse().unwrap())
        .collect();
    let ids = vec![real_ids[7], real_ids[0]];
    let (request, done) = trace_into(ids.clone(), "traced");
    let done = done.unwrap();
    assert!(done.to_string().contains("2 trajectories traced"), "{done}");
    let traces: twinfault_experiments::results::Traces =
        serde_json::from_str(&std::fs::read_to_string(request.dir.join("traces.json")).unwrap())
            .unwrap();
    let traced: Vec<u32> = traces.observers.iter().map(|t| t.trajectory).collect();
    assert_eq!(traced, ids, "in the order asked for");
    for t in &traces.observers {
        let row = done
            .rows
            .iter()
            .find(|r| r.trajectory == t.trajectory)
            .unwrap();
        assert_eq!(t.rmse, row.rmse, "tracing changes no score");
        assert_eq!(t.predicted_label, row.predicted_label);
        assert_eq!(t.observers.len(), 5);
        for p in &t.predicted {
            assert_eq!(p.len(), t.t.len());
            assert!(p.iter().all(|z| z.iter().all(|v| v.is_finite())));
        }
    }
    let figures = twinfault_plot::plot_observer_traces(&request.dir).unwrap();
    assert_eq!(figures.len(), 2);
    assert!(figures.iter().all(|f| f.exists()));
    // An id the dataset lacks is refused before anything is written.
    let (missing, refused) = trace_into(vec![ids[0], 999_999], "traced_missing");
    let err = refused.unwrap_err().to_string();
    assert!(
        err.contains("999999") && err.contains(&cache_ds.display().to_string()),
        "{err}"
    );
    assert!(!missing.dir.exists());

    // bench-bank times the saved banks on the real runs and says what a trajectory's time is
    // made of.
    let bench = twinfault_experiments::tools::bench::bench_bank(
        &twinfault_experiments::tools::bench::BankBenchOptions {
            config: Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments/smoke.toml"),
            runs_dir: opts.runs_dir.clone(),
            trajectories: 2,
            rounds: 1,
        },
    )
    .unwrap();
    assert_eq!(bench.trajectories, 2);
    let s = &bench.surrogate;
    assert!(s.seconds.0 > 0.0 && s.seconds.0.is_finite());
    // Every step of a 1000-step run is at least the nominal observer's, each a model call.
    let steps = s.model.jacobian_steps() as f64 / 2.0;
    assert!(steps >= 1000.0, "{steps} observer steps per trajectory");
    let physics = bench
        .physics
        .as_ref()
        .expect("smoke.toml has a physics bank");
    assert!(physics.model.transitions > 0);
    let text = bench.to_string();
    assert!(
        text.contains(&format!("{steps:.0} observer steps per trajectory")),
        "{text}"
    );
}

/// Successive halving over two rounds, end to end: smoke.toml's calibration split (2 runs per
/// label) with rounds of 0.3 is judged after 5 runs, then after all 10, and every dropped row
/// says after how many; the kept rows ran on every run.
#[test]
fn halving_in_rounds_drops_points_round_by_round_and_keeps_a_full_candidate() {
    let (_tmp, exp, _, summary) = run_smoke(&["bank.halving_share=0.3", "bank.halving_rounds=2"]);
    assert_eq!(exp.config.bank.halving_rounds, 2);
    let text = std::fs::read_to_string(summary.results.join("metrics.json")).unwrap();
    let m: Value = serde_json::from_str(&text).unwrap();
    let selection = m["calibration"]["selection_on_twin_calibration_split"]
        .as_array()
        .unwrap();
    let mut dropped_after = std::collections::BTreeSet::new();
    for bank in ["mekf_surrogate", "mekf_surrogate_augmented"] {
        let rows: Vec<&Value> = selection.iter().filter(|r| r["bank"] == bank).collect();
        let kept: Vec<&&Value> = rows.iter().filter(|r| r["chosen"] == true).collect();
        assert_eq!(kept.len(), 1, "{bank}");
        for r in &rows {
            let n = r["n"].as_u64().unwrap();
            if r["dropped"] == true {
                assert!([5, 10].contains(&n), "{bank}: {r}");
                assert_eq!(r["chosen"], false);
                dropped_after.insert(n);
            } else {
                assert_eq!(n, 10, "{bank}: {r}");
            }
        }
    }
    // The augmented bank's hopeless point of smoke.toml's own halving goes in the first round.
    assert!(dropped_after.contains(&5), "{dropped_after:?}");
    let report = std::fs::read_to_string(summary.results.join("report.md")).unwrap();
    assert!(report.contains("dropped after 5 runs"), "{report}");
}
