//! The evaluate stage: every method on every test set, with the predictions, timings, onset
//! statistics and the traces the figures are drawn from.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use twinfault_data::{Trajectory, write_file_atomic};
use twinfault_filter::{BankConfig, DecisionRule};
use twinfault_learn::surrogate_metrics;

use crate::config::Experiment;
use crate::datasets::{real_conditions, split, spread};
use crate::error::ExperimentError;
use crate::evaluate::{
    PhysicsInput, SurrogateInput, UNDECIDED, bank_predictions, count_flags, detection_trace,
    metrics_from_pairs, mode_label, observer_trace, online_stats, onset_stats, onset_step,
    run_bank, run_bank_with_onsets,
};
use crate::fidelity::fidelity;
use crate::models::{PhysicsModel, SurrogateModel};
use crate::prepare::Prepared;
use crate::priced;
use crate::results::{
    CalibrationSummary, DecisionRules, FidelitySummary, FreeRunTrace, Metrics, Prediction,
    ProtocolCounts, SurrogateSummary, TestSetMetrics, Timing, Traces, TwinSummary, files, method,
    parse_predictions_csv, parse_timing_csv, predictions_csv, read_json, timing_csv, write_json,
};
use crate::stage::{Progress, RunOptions};

/// Everything `evaluate` produces before it is written.
pub(crate) struct Output {
    pub(crate) metrics: Metrics,
    pub(crate) predictions: Vec<Prediction>,
    pub(crate) timing: Vec<Timing>,
    pub(crate) traces: Traces,
}

impl Output {
    pub(crate) fn write(&self, dir: &Path, exp: &Experiment) -> Result<(), ExperimentError> {
        write_json(&dir.join(files::METRICS), &self.metrics)?;
        write_file_atomic(
            &dir.join(files::PREDICTIONS),
            predictions_csv(&self.predictions).as_bytes(),
        )?;
        write_file_atomic(
            &dir.join(files::TIMING),
            timing_csv(&self.timing).as_bytes(),
        )?;
        write_json(&dir.join(files::TRACES), &self.traces)?;
        write_file_atomic(&dir.join(files::CONFIG), exp.resolved_toml().as_bytes())?;
        if let Some(f) = &self.traces.fidelity {
            write_file_atomic(&dir.join(files::FIDELITY), f.to_csv().as_bytes())?;
        }
        write_file_atomic(
            &dir.join(files::REPORT),
            crate::report::report(exp, &self.metrics, &self.traces).as_bytes(),
        )?;
        Ok(())
    }

    /// Reads back what [`Output::write`] wrote.
    pub(crate) fn read(dir: &Path) -> Result<Self, ExperimentError> {
        let text = |name: &str| {
            let path = dir.join(name);
            std::fs::read_to_string(&path)
                .map(|t| (t, path.clone()))
                .map_err(|e| ExperimentError::io(&path, "cannot read", e))
        };
        let (predictions, p_path) = text(files::PREDICTIONS)?;
        let (timing, t_path) = text(files::TIMING)?;
        Ok(Output {
            metrics: read_json(&dir.join(files::METRICS))?,
            predictions: parse_predictions_csv(&predictions, &p_path)?,
            timing: parse_timing_csv(&timing, &t_path)?,
            traces: read_json(&dir.join(files::TRACES))?,
        })
    }
}

/// Runs every method on every test set. `keep_set` filters the sets (the sweep keeps all).
pub(crate) fn evaluate_all(
    exp: &Experiment,
    prepared: &Prepared,
    opts: &RunOptions,
    keep_set: &dyn Fn(&str) -> bool,
) -> Result<Output, ExperimentError> {
    let c = &exp.config;
    let m = exp.diagnosed();
    let p = Progress { quiet: opts.quiet };
    let names = |id: u8| prepared.twin.label_name(id);
    let splits = split(&prepared.twin.trajectories, exp);

    let mut sets: Vec<(String, Vec<&Trajectory>, Vec<u8>)> = Vec::new();
    let twin_labels: Vec<u8> = exp.conditions.iter().map(|c| c.id(m)).collect();
    sets.push((
        "twin_test".into(),
        splits
            .test
            .iter()
            .map(|&i| &prepared.twin.trajectories[i])
            .collect(),
        twin_labels,
    ));
    let real_labels: Vec<u8> = real_conditions(exp).iter().map(|c| c.id(m)).collect();
    for (name, _, data) in &prepared.real {
        sets.push((
            name.clone(),
            data.trajectories.iter().collect(),
            real_labels.clone(),
        ));
    }
    sets.retain(|(name, _, _)| keep_set(name));

    let (surrogate, surrogate_input) = prepared.bank.surrogate(prepared.surrogate.to_step::<f32>());
    // The augmented bank's offset observers priced on the healthy twin calibration runs (a
    // bank without offset observers has no price and runs nothing here).
    let with_offsets = |aug: &&BankConfig| aug.modes.iter().any(|m| m.offset_input().is_some());
    let prices = match prepared.bank.augmented.as_ref().filter(with_offsets) {
        Some(aug) => {
            let healthy: Vec<&Trajectory> = splits
                .calibration
                .iter()
                .map(|&i| &prepared.twin.trajectories[i])
                .filter(|t| t.label == twinfault_data::Condition::Healthy.id(m))
                .collect();
            let verdicts = run_bank(&surrogate, &surrogate_input, aug, m, &healthy, &|| {})?;
            let prices = priced::prices_from(&verdicts);
            if let Some(prices) = &prices {
                p.say(format!(
                    "{}: prices of the observers on {} healthy twin calibration runs at {} % false alarms: {prices:.4?}",
                    method::MEKF_SURROGATE_AUGMENTED_PRICED,
                    healthy.len(),
                    100.0 * priced::FALSE_ALARM
                ));
            }
            prices
        }
        None => None,
    };
    let mut test_sets = BTreeMap::new();
    let mut predictions = Vec::new();
    let mut timing = Vec::new();
    let mut traces = Traces::default();

    for (set, trajectories, labels) in &sets {
        let label_names: Vec<String> = labels.iter().map(|&l| names(l)).collect();
        let mut methods = BTreeMap::new();
        let standard = &prepared.bank.standard;
        // With the onset given, the bank needs no onset observers; nothing else changes.
        let known_onset_bank = BankConfig {
            onset: twinfault_filter::OnsetSource::Detection,
            ..standard.clone()
        };
        let mut banks: Vec<(&str, BankConfig, bool)> = vec![
            (method::MEKF_SURROGATE, standard.clone(), false),
            (method::MEKF_SURROGATE_KNOWN_ONSET, known_onset_bank, true),
        ];
        if let Some(aug) = &prepared.bank.augmented {
            banks.push((method::MEKF_SURROGATE_AUGMENTED, aug.clone(), false));
        }
        let dt = c.twin.dt;
        let known_onset =
            |tr: &Trajectory| onset_step(tr.fault_onset_s.unwrap_or(c.bank.known_onset_s), dt);
        for (name, cfg, known) in banks {
            let bar = p.bar(trajectories.len(), name);
            let verdicts = run_bank_with_onsets(
                &surrogate,
                &surrogate_input,
                &cfg,
                m,
                trajectories,
                known.then_some(&known_onset as &(dyn Fn(&Trajectory) -> usize + Sync)),
                &|| bar.inc(1),
            )?;
            bar.finish_and_clear();
            let secs = mean_seconds(&verdicts);
            // Counts, confusion and numerical flags of verdicts reported as `method`.
            let scored = |method: &str, verdicts: &[crate::evaluate::BankVerdict]| {
                let (pairs, rows) = bank_predictions(
                    set,
                    method,
                    labels,
                    &names,
                    m,
                    c.twin.dt,
                    trajectories,
                    verdicts,
                );
                let mut metrics = metrics_from_pairs(&pairs, labels.len(), secs);
                count_flags(&mut metrics, &rows);
                (metrics, rows)
            };
            let (mut metrics, rows) = scored(name, &verdicts);
            metrics.extra.onset = Some(onset_stats(&rows));
            metrics.extra.protocols = Some(protocol_counts(&cfg, trajectories, &verdicts, m));
            // The online bank starts its stuck observers at the alarm (never at a known onset).
            if !known && cfg.onset == twinfault_filter::OnsetSource::Detection {
                let online = online_stats(
                    &surrogate,
                    &surrogate_input,
                    &cfg,
                    m,
                    c.twin.dt,
                    trajectories,
                )?;
                metrics.extra.online = Some(online);
            }
            methods.insert(name.to_string(), metrics);
            timing.push(Timing {
                what: name.into(),
                set: set.clone(),
                seconds_per_trajectory: secs,
                trajectories: trajectories.len(),
            });
            predictions.extend(rows);
            if let (Some(prices), true) = (&prices, name == method::MEKF_SURROGATE_AUGMENTED) {
                let priced_name = method::MEKF_SURROGATE_AUGMENTED_PRICED;
                let (metrics, rows) = scored(priced_name, &priced::priced(&verdicts, prices));
                methods.insert(priced_name.to_string(), metrics);
                predictions.extend(rows);
            }
            // Figures: the standard bank's observers on the real runs, the augmented bank's
            // detector on the real and the twin test runs (drop policy only).
            let observers_here = name == method::MEKF_SURROGATE && set.starts_with("real");
            let detector_here = name == method::MEKF_SURROGATE_AUGMENTED;
            if (observers_here || detector_here) && !set.ends_with("_group") {
                for (tr, v) in
                    traced_verdicts(exp, trajectories, &cfg, &surrogate, &surrogate_input)?
                {
                    if observers_here {
                        traces
                            .observers
                            .extend(observer_trace(set, tr, &v, m, &names));
                    }
                    if detector_here {
                        traces
                            .detections
                            .extend(detection_trace(set, name, tr, &v, &cfg, m, &names));
                    }
                }
            }
        }
        if let (Some(cfg), true) = (&prepared.bank.physics, c.physics_bank.enabled) {
            let model = PhysicsModel::new(&exp.robot, &c.twin, m);
            let chosen = spread(
                trajectories,
                labels,
                if set == "twin_test" {
                    c.physics_bank.max_twin_test
                } else {
                    usize::MAX
                },
            );
            let bar = p.bar(chosen.len(), method::MEKF_PHYSICS);
            let verdicts = run_bank(
                &model,
                &PhysicsInput { diagnosed: m },
                cfg,
                m,
                &chosen,
                &|| bar.inc(1),
            )?;
            bar.finish_and_clear();
            let secs = mean_seconds(&verdicts);
            let (pairs, rows) = bank_predictions(
                set,
                method::MEKF_PHYSICS,
                labels,
                &names,
                m,
                c.twin.dt,
                &chosen,
                &verdicts,
            );
            let mut metrics = metrics_from_pairs(&pairs, labels.len(), secs);
            count_flags(&mut metrics, &rows);
            metrics.extra.evaluated_trajectories = Some(chosen.len());
            metrics.extra.onset = Some(onset_stats(&rows));
            metrics.extra.protocols = Some(protocol_counts(cfg, &chosen, &verdicts, m));
            methods.insert(method::MEKF_PHYSICS.to_string(), metrics);
            timing.push(Timing {
                what: method::MEKF_PHYSICS.into(),
                set: set.clone(),
                seconds_per_trajectory: secs,
                trajectories: chosen.len(),
            });
            predictions.extend(rows);
        }
        if let Some((cls, meta)) = &prepared.classifier {
            let owned: Vec<Trajectory> = trajectories.iter().map(|t| (*t).clone()).collect();
            let start = Instant::now();
            let pred = cls.predict(&owned)?;
            let secs = start.elapsed().as_secs_f64() / owned.len().max(1) as f64;
            let mut pairs = Vec::new();
            let mut rows = Vec::new();
            for (tr, (label, probs)) in owned.iter().zip(&pred) {
                let t = labels
                    .iter()
                    .position(|&l| l == tr.label)
                    .expect("set labels");
                // Non-finite class probabilities carry no decision: `undecided`, counted wrong.
                let undecided = probs.iter().any(|p| !p.is_finite());
                pairs.push((
                    t,
                    labels
                        .iter()
                        .position(|&l| l == *label)
                        .filter(|_| !undecided)
                        .unwrap_or(usize::MAX),
                ));
                rows.push(Prediction {
                    set: set.clone(),
                    method: method::LSTM_CLASSIFIER.into(),
                    trajectory: tr.id,
                    true_label: names(tr.label),
                    predicted_label: if undecided {
                        UNDECIDED.to_string()
                    } else {
                        names(*label)
                    },
                    rmse: Vec::new(),
                    probabilities: probs.clone(),
                    detection_s: None,
                    onset_estimate_s: None,
                    true_onset_s: tr.fault_onset_s,
                    flag: if undecided {
                        format!("{UNDECIDED}: non-finite class probabilities")
                    } else {
                        String::new()
                    },
                });
            }
            let mut metrics = metrics_from_pairs(&pairs, labels.len(), secs);
            count_flags(&mut metrics, &rows);
            predictions.extend(rows);
            let per_seed: Vec<f64> = meta
                .test_counts
                .iter()
                .filter_map(|counts| counts.get(set).map(|&(k, n)| k as f64 / n.max(1) as f64))
                .collect();
            let counts: Vec<String> = meta
                .test_counts
                .iter()
                .filter_map(|counts| counts.get(set).map(|&(k, n)| format!("{k}/{n}")))
                .collect();
            let mean = per_seed.iter().sum::<f64>() / per_seed.len().max(1) as f64;
            let sd = if per_seed.len() > 1 {
                (per_seed.iter().map(|a| (a - mean).powi(2)).sum::<f64>()
                    / (per_seed.len() - 1) as f64)
                    .sqrt()
            } else {
                0.0
            };
            metrics.extra.accuracy_mean = Some(mean);
            metrics.extra.accuracy_sd = Some(sd);
            metrics.extra.seeds = Some(per_seed);
            metrics.extra.seed_values = Some(meta.seeds.clone());
            metrics.extra.seed_counts = Some(counts);
            metrics.extra.kept_seed = Some(meta.kept_seed);
            methods.insert(method::LSTM_CLASSIFIER.to_string(), metrics);
            timing.push(Timing {
                what: method::LSTM_CLASSIFIER.into(),
                set: set.clone(),
                seconds_per_trajectory: secs,
                trajectories: owned.len(),
            });
        }
        test_sets.insert(
            set.clone(),
            TestSetMetrics {
                n: trajectories.len(),
                labels: label_names,
                methods,
            },
        );
    }

    timing.push(Timing {
        what: "twin_generation".into(),
        set: "twin".into(),
        seconds_per_trajectory: prepared.generate_meta.seconds_per_trajectory,
        trajectories: prepared.generate_meta.trajectories,
    });

    // Surrogate quality: `twin` on the clean healthy twin runs it held out for early stopping,
    // `twin_test` on the healthy twin test runs (which carry the logging artifacts when the
    // twin is configured with them), `real_healthy` on the healthy real runs.
    let step = prepared.surrogate.to_step::<f64>();
    let twin_clean: Vec<Trajectory> = prepared
        .twin
        .trajectories
        .iter()
        .filter(|t| prepared.surrogate_validation.contains(&t.id))
        .cloned()
        .collect();
    let twin_healthy: Vec<Trajectory> = splits
        .test
        .iter()
        .map(|&i| prepared.twin.trajectories[i].clone())
        .filter(|t| t.label == 0)
        .collect();
    let horizon = c.twin.commands.steps() as f64 * c.twin.dt;
    let mut one_step = BTreeMap::new();
    let mut free_run = BTreeMap::new();
    for (name, set) in [("twin", &twin_clean), ("twin_test", &twin_healthy)] {
        if set.is_empty() {
            continue;
        }
        let metrics = surrogate_metrics(&step, set, horizon)?;
        one_step.insert(name.into(), metrics.one_step_rmse_mm);
        free_run.insert(name.into(), metrics.free_run_rmse_mm);
    }
    if let Some(t) = twin_clean.first().or(twin_healthy.first()) {
        traces.free_runs.push(free_run_trace("twin", t, &step, m));
    }
    let real_healthy: Option<Vec<Trajectory>> = prepared.real.first().map(|(_, _, d)| {
        d.trajectories
            .iter()
            .filter(|t| t.label == 0)
            .cloned()
            .collect()
    });
    let mut fid = None;
    if let Some(real_healthy) = real_healthy.filter(|v| !v.is_empty()) {
        let rm = surrogate_metrics(&step, &real_healthy, horizon)?;
        one_step.insert("real_healthy".into(), rm.one_step_rmse_mm);
        free_run.insert("real_healthy".into(), rm.free_run_rmse_mm);
        traces
            .free_runs
            .push(free_run_trace("real", &real_healthy[0], &step, m));
        let (_, _, data) = &prepared.real[0];
        fid = Some(fidelity(exp, data));
    }
    // The banks run the f32 step; the f64 one is timed for comparison.
    let timing_step = prepared.surrogate.time_step_us::<f32>();
    let timing_step_f64 = prepared.surrogate.time_step_us::<f64>();
    let surrogate_summary = SurrogateSummary {
        one_step_rmse_mm: one_step,
        free_run_rmse_mm: free_run,
        free_run_horizon_s: horizon,
        step_us: timing_step.step_us,
        step_only_us: timing_step.step_only_us,
        step_burn_us: timing_step.step_burn_us,
        step_precision: "f32".into(),
        step_f64_us: timing_step_f64.step_us,
        step_only_f64_us: timing_step_f64.step_only_us,
        hidden_size: step.hidden_size(),
        layers: step.layers(),
        training: Some(prepared.surrogate_training.clone()),
    };
    let twin_summary = TwinSummary {
        generation: Some(prepared.generate_meta.clone()),
        simulink_seconds_per_trajectory: Some(8.0 * 3600.0 / 3600.0),
        fidelity: fid.as_ref().map(|f| FidelitySummary {
            joint_rmse_deg: f.joint_rmse_deg.clone(),
            xyz_rmse_mm: f.xyz_rmse_mm,
            runs: f.runs.len(),
        }),
        ..TwinSummary::default()
    };
    traces.fidelity = fid;
    let bank = &prepared.bank;
    let calibration = CalibrationSummary {
        mekf_surrogate: bank.calibration,
        mekf_surrogate_augmented: bank.augmented_calibration,
        mekf_physics: bank.physics_calibration,
        surrogate_process_noise_variance: bank.surrogate_q.clone(),
        selection_on_twin_calibration_split: bank.selection.clone(),
        detector_selection_on_twin_calibration_split: bank.detector_selection.clone(),
        margin_clip_selection_on_twin_calibration_split: bank.margin_clips.clone(),
        decision_rules: DecisionRules {
            mekf_surrogate: bank.standard.decision,
            mekf_surrogate_augmented: bank.augmented.as_ref().map(|b| b.decision),
            mekf_physics: bank.physics.as_ref().map(|b| b.decision),
        },
        mekf_surrogate_offset_gate: bank.standard.augmented.offset_gate.clone(),
        mekf_surrogate_augmented_offset_gate: bank
            .augmented
            .as_ref()
            .and_then(|b| b.augmented.offset_gate.clone()),
        cache_keys: prepared.keys.clone(),
    };
    Ok(Output {
        metrics: Metrics {
            experiment: c.name.clone(),
            test_sets,
            surrogate: surrogate_summary,
            twin: twin_summary,
            calibration: Some(calibration),
            stage_seconds: BTreeMap::new(),
            stage_cached: BTreeMap::new(),
            version: env!("CARGO_PKG_VERSION").to_string(),
            provenance: exp.provenance.clone(),
        },
        predictions,
        timing,
        traces,
    })
}

/// Correct decisions of a bank's verdicts under each decision protocol (detect-then-isolate
/// with the calibrated level, the lowest score over all observers, and for a bank with prices
/// the lowest priced score), and the kept one.
fn protocol_counts(
    cfg: &BankConfig,
    trajectories: &[&Trajectory],
    verdicts: &[crate::evaluate::BankVerdict],
    m: usize,
) -> ProtocolCounts {
    let count = |rule: DecisionRule| {
        trajectories
            .iter()
            .zip(verdicts)
            .filter(|(tr, v)| {
                let d = &v.diagnosis;
                d.modes
                    .get(d.decide(rule))
                    .is_some_and(|&mode| mode_label(mode, m) == tr.label)
            })
            .count()
    };
    ProtocolCounts {
        detect_then_isolate: count(DecisionRule::Threshold),
        argmin_all: count(DecisionRule::ArgminAll),
        priced_argmin: (!cfg.prices.is_empty()).then(|| count(DecisionRule::PricedArgmin)),
        n: trajectories.len(),
        kept: cfg.decision,
    }
}

fn mean_seconds(verdicts: &[crate::evaluate::BankVerdict]) -> f64 {
    verdicts.iter().map(|v| v.seconds).sum::<f64>() / verdicts.len().max(1) as f64
}

fn free_run_trace(
    source: &str,
    tr: &Trajectory,
    step: &twinfault_learn::SurrogateStep<f64>,
    m: usize,
) -> FreeRunTrace {
    let n = step.state_dim();
    let mut x0 = tr.xyz[0].to_vec();
    x0.extend_from_slice(&tr.pos_at(0)[..m]);
    let u: Vec<f64> = (1..tr.steps())
        .flat_map(|k| tr.cmd_at(k)[..m].to_vec())
        .collect();
    let run = step.free_run(&x0, &u);
    FreeRunTrace {
        source: source.into(),
        trajectory: tr.id,
        t: tr.t.clone(),
        truth: tr.xyz.clone(),
        free_run: std::iter::once(tr.xyz[0])
            .chain(run.chunks_exact(n).map(|s| [s[0], s[1], s[2]]))
            .collect(),
    }
}

/// A bank's verdicts with traces on the first healthy and the first motor-1-stuck run of a set.
fn traced_verdicts<'a>(
    exp: &Experiment,
    trajectories: &[&'a Trajectory],
    cfg: &BankConfig,
    surrogate: &SurrogateModel,
    surrogate_input: &SurrogateInput,
) -> Result<Vec<(&'a Trajectory, crate::evaluate::BankVerdict)>, ExperimentError> {
    let m = exp.diagnosed();
    let mut cfg = cfg.clone();
    cfg.trace = true;
    let mut out = Vec::new();
    for label in [0u8, 1u8] {
        if let Some(&tr) = trajectories.iter().find(|t| t.label == label) {
            let v = run_bank(surrogate, surrogate_input, &cfg, m, &[tr], &|| {})?;
            out.extend(v.into_iter().map(|v| (tr, v)));
        }
    }
    Ok(out)
}
