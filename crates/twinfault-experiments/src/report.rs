//! `report.md`: the tables of an experiment, with counts and Wilson 95 % intervals.

use std::fmt::Write;

use std::collections::BTreeMap;

use twinfault_filter::DecisionRule;

use crate::config::Experiment;
use crate::results::{Metrics, SweepPoint, Traces};
use crate::selection::serialized_name;
use crate::stats::mean_and_sd;

/// Published numbers on the paper's robot, for the comparison column.
pub fn paper_reference(method: &str, set: &str) -> Option<&'static str> {
    if !set.starts_with("real") {
        return None;
    }
    match method {
        "mekf_surrogate" | "mekf_surrogate_known_onset" => Some("94 % (paper, 50 runs)"),
        "lstm_classifier" => Some("61 % (paper); 59.6 ± 1.9 % on 9 classes (Court et al. 2024)"),
        _ => None,
    }
}

/// For a sweep over seeds: each method's accuracy over the seeds, per test set (and noise
/// level), as mean ± sample standard deviation with every point's count.
fn seed_study(s: &mut String, points: &[SweepPoint]) {
    if !points
        .iter()
        .any(|p| p.surrogate_seed.is_some() || p.classifier_seed.is_some())
    {
        return;
    }
    // A method depends on one of the seeds only: the surrogate banks on the surrogate's, the
    // classifier on its own, the physics bank on neither. Points that differ only in a seed
    // the method does not use are the same run of it, counted once.
    let uses = |method: &str| -> (bool, bool) {
        if method == crate::results::method::LSTM_CLASSIFIER {
            (false, true)
        } else if method.starts_with(crate::results::method::MEKF_SURROGATE) {
            (true, false)
        } else {
            (false, false)
        }
    };
    let mut groups: BTreeMap<(String, String, String), Vec<SweepPoint>> = BTreeMap::new();
    for p in points {
        let noise = format!("{:.2} mm", p.xyz_std * 1e3);
        let (surrogate, classifier) = uses(&p.method);
        let run = SweepPoint {
            surrogate_seed: p.surrogate_seed.filter(|_| surrogate),
            classifier_seed: p.classifier_seed.filter(|_| classifier),
            ..p.clone()
        };
        let group = groups
            .entry((p.set.clone(), noise, p.method.clone()))
            .or_default();
        if !group.iter().any(|q| {
            (q.surrogate_seed, q.classifier_seed) == (run.surrogate_seed, run.classifier_seed)
        }) {
            group.push(run);
        }
    }
    let _ = writeln!(s, "## Over the seeds\n");
    let _ = writeln!(
        s,
        "Each point is the whole experiment with its own seeds; a method is counted once per seed it depends on (the surrogate banks on the surrogate seed s, the classifier on its seed c, the physics bank on neither). Mean ± sample standard deviation over those runs.\n"
    );
    let _ = writeln!(
        s,
        "| test set | xyz noise | method | runs | mean ± sd | min–max | per run |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for ((set, noise, method), pts) in &groups {
        let acc: Vec<f64> = pts.iter().map(|p| p.accuracy).collect();
        let (mean, sd) = mean_and_sd(&acc);
        let lo = acc.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = acc.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let each: Vec<String> = pts
            .iter()
            .map(|p| {
                let mut tag = Vec::new();
                if let Some(seed) = p.surrogate_seed {
                    tag.push(format!("s{seed}"));
                }
                if let Some(seed) = p.classifier_seed {
                    tag.push(format!("c{seed}"));
                }
                let tag = if tag.is_empty() {
                    "all".into()
                } else {
                    tag.join("")
                };
                format!("{tag} {}/{}", p.correct, p.n)
            })
            .collect();
        let _ = writeln!(
            s,
            "| {set} | {noise} | {method} | {} | {} ± {} | {}–{} | {} |",
            pts.len(),
            pct(mean),
            pct(sd),
            pct(lo),
            pct(hi),
            each.join(", ")
        );
    }
    let _ = writeln!(s);
}

fn pct(v: f64) -> String {
    format!("{:.1} %", 100.0 * v)
}

/// The markdown report.
pub fn report(exp: &Experiment, metrics: &Metrics, traces: &Traces) -> String {
    let mut s = String::new();
    let c = &exp.config;
    let _ = writeln!(s, "# {}\n", c.name);
    if !c.description.is_empty() {
        let _ = writeln!(s, "{}\n", c.description);
    }
    let _ = writeln!(
        s,
        "Trained and calibrated on twin data only; real recordings are test data. Accuracies with the count behind them and Wilson 95 % intervals; time per trajectory on one core.\n"
    );
    for (set, m) in &metrics.test_sets {
        let _ = writeln!(s, "## {set} ({} trajectories)\n", m.n);
        let _ = writeln!(
            s,
            "| method | accuracy | correct | 95 % CI | s / trajectory | published |"
        );
        let _ = writeln!(s, "|---|---|---|---|---|---|");
        for (name, mm) in &m.methods {
            let n_eval = mm.confusion.iter().flatten().sum::<usize>().max(mm.correct);
            let n = mm.extra.evaluated_trajectories.unwrap_or(m.n).max(n_eval);
            let _ = writeln!(
                s,
                "| {name} | {} | {}/{} | {}–{} | {:.2e} | {} |",
                pct(mm.accuracy),
                mm.correct,
                n,
                pct(mm.accuracy_ci95[0]),
                pct(mm.accuracy_ci95[1]),
                mm.seconds_per_trajectory,
                paper_reference(name, set).unwrap_or("")
            );
        }
        let _ = writeln!(s);
        detection_table(&mut s, m);
        for (name, mm) in &m.methods {
            if let (Some(det), Some(iso)) = (mm.detection_correct, &mm.isolation) {
                let _ = writeln!(
                    s,
                    "- {name}: detection (healthy vs faulty) {det}/{}; isolation among detected faults {}/{}",
                    mm.confusion.iter().flatten().sum::<usize>(),
                    iso.correct,
                    iso.detected
                );
            }
            if let Some(online) = &mm.extra.online {
                let online = serde_json::to_string(online).unwrap_or_default();
                let _ = writeln!(s, "  - online (one sample at a time): {online}");
            }
            if let (Some(mean), Some(sd), Some(counts)) = (
                mm.extra.accuracy_mean,
                mm.extra.accuracy_sd,
                &mm.extra.seed_counts,
            ) {
                let counts = serde_json::to_string(counts).unwrap_or_default();
                let _ = writeln!(s, "  - over seeds: {} ± {} ({counts})", pct(mean), pct(sd));
            }
        }
        let _ = writeln!(s);
        for (name, mm) in &m.methods {
            let _ = writeln!(s, "Confusion of {name} (rows true, columns predicted):\n");
            let _ = writeln!(s, "| true \\ predicted | {} |", m.labels.join(" | "));
            let _ = writeln!(s, "|---|{}", "---|".repeat(m.labels.len()));
            for (label, row) in m.labels.iter().zip(&mm.confusion) {
                let cells: Vec<String> = row.iter().map(|v| v.to_string()).collect();
                let _ = writeln!(s, "| {label} | {} |", cells.join(" | "));
            }
            let _ = writeln!(s);
        }
    }
    seed_study(&mut s, &traces.sweep);
    let _ = writeln!(
        s,
        "## Surrogate\n\n```json\n{}\n```\n",
        serde_json::to_string_pretty(&metrics.surrogate).unwrap_or_default()
    );
    let _ = writeln!(
        s,
        "## Twin\n\n```json\n{}\n```\n",
        serde_json::to_string_pretty(&metrics.twin).unwrap_or_default()
    );
    if let Some(f) = &traces.fidelity {
        let _ = writeln!(
            s,
            "## Twin fidelity (healthy real runs replayed in the twin)\n"
        );
        let _ = writeln!(
            s,
            "| run | {} | xyz (mm) |",
            (1..=f.joint_rmse_deg.len())
                .map(|j| format!("joint {j} (deg)"))
                .collect::<Vec<_>>()
                .join(" | ")
        );
        let _ = writeln!(s, "|---|{}---|", "---|".repeat(f.joint_rmse_deg.len()));
        for r in &f.runs {
            let _ = writeln!(
                s,
                "| {} | {} | {:.1} |",
                r.trajectory,
                r.joint_rmse_deg
                    .iter()
                    .map(|v| format!("{v:.2}"))
                    .collect::<Vec<_>>()
                    .join(" | "),
                r.xyz_rmse_mm
            );
        }
        let _ = writeln!(
            s,
            "| all | {} | {:.1} |\n",
            f.joint_rmse_deg
                .iter()
                .map(|v| format!("{v:.2}"))
                .collect::<Vec<_>>()
                .join(" | "),
            f.xyz_rmse_mm
        );
        s.push_str(&f.sag_markdown());
    }
    selection_summary(&mut s, metrics);
    let _ = writeln!(
        s,
        "## Calibration\n\n```json\n{}\n```\n",
        serde_json::to_string_pretty(&metrics.calibration).unwrap_or_default()
    );
    let _ = writeln!(s, "## Stage times (s)\n");
    for (k, v) in &metrics.stage_seconds {
        let cached = if metrics.stage_cached.get(k) == Some(&true) {
            " (from the cache)"
        } else {
            ""
        };
        let _ = writeln!(s, "- {k}: {v:.1}{cached}");
    }
    s
}

fn seconds(v: Option<f64>) -> String {
    v.map_or("–".into(), |v| format!("{v:.2} s"))
}

/// Per bank: detections, false alarms, onset error and delay, and both decision protocols.
fn detection_table(s: &mut String, m: &crate::results::TestSetMetrics) {
    let rows: Vec<_> = m
        .methods
        .iter()
        .filter_map(|(name, mm)| {
            let onset = mm.extra.onset.as_ref()?;
            Some((name, onset, mm.extra.protocols.as_ref()))
        })
        .collect();
    if rows.is_empty() {
        return;
    }
    let _ = writeln!(
        s,
        "| method | faulty runs alarmed | healthy runs alarmed | median detection delay | faulty runs dated | median onset error | detect-then-isolate | lowest score over all | lowest priced score | kept |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|");
    for (name, o, protocols) in rows {
        let (dti, argmin, priced, n, kept) = match protocols {
            Some(p) => (
                p.detect_then_isolate.to_string(),
                p.argmin_all.to_string(),
                p.priced_argmin
                    .map_or("–".to_string(), |c| format!("{c}/{}", p.n)),
                p.n.to_string(),
                match p.kept {
                    DecisionRule::Threshold => "detect-then-isolate".to_string(),
                    DecisionRule::ArgminAll => "lowest score".to_string(),
                    DecisionRule::PricedArgmin => "lowest priced score".to_string(),
                    other => serialized_name(&other),
                },
            ),
            None => (
                "–".into(),
                "–".into(),
                "–".into(),
                "–".into(),
                String::new(),
            ),
        };
        let _ = writeln!(
            s,
            "| {name} | {}/{} | {}/{} | {} | {}/{} | {} | {dti}/{n} | {argmin}/{n} | {priced} | {kept} |",
            o.detected,
            o.faulty,
            o.healthy_alarms,
            o.healthy,
            seconds(o.median_detection_delay_s),
            o.dated,
            o.faulty,
            seconds(o.median_onset_error_s),
        );
    }
    let _ = writeln!(s);
}

/// The kept candidate of each bank's selection on the twin calibration split.
fn selection_summary(s: &mut String, metrics: &Metrics) {
    let Some(cal) = &metrics.calibration else {
        return;
    };
    let rows = &cal.selection_on_twin_calibration_split;
    let _ = writeln!(
        s,
        "## Selection on the twin calibration split (k-fold, criterion: mean clipped log margin; its clip by nested k-fold)\n"
    );
    let _ = writeln!(
        s,
        "| bank | candidates | clip (nested CV: right on held folds) | within 1 SE of the best | best criterion | kept: joint factor | end-effector factor | trim | change-point drift | onset | protocol | criterion ± SE | correct (out of fold) | healthy alarms |"
    );
    let _ = writeln!(
        s,
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    let mut banks: Vec<&str> = rows.iter().map(|r| r.bank.as_str()).collect();
    banks.dedup();
    for bank in banks {
        let of: Vec<_> = rows
            .iter()
            .filter(|r| r.bank == bank && !r.dropped)
            .collect();
        let dropped: Vec<_> = rows
            .iter()
            .filter(|r| r.bank == bank && r.dropped)
            .collect();
        let mut after = std::collections::BTreeMap::<usize, usize>::new();
        for d in &dropped {
            *after.entry(d.n).or_insert(0) += 1;
        }
        let candidates = if after.is_empty() {
            of.len().to_string()
        } else {
            let when: Vec<String> = after
                .iter()
                .map(|(n, count)| format!("{count} dropped after {n} runs"))
                .collect();
            format!("{} (+ {})", of.len(), when.join(", "))
        };
        let within = of.iter().filter(|r| r.within_one_se).count();
        let best = of
            .iter()
            .map(|r| r.criterion)
            .fold(f64::NEG_INFINITY, f64::max);
        let Some(kept) = of.iter().find(|r| r.chosen) else {
            continue;
        };
        let clip = cal
            .margin_clip_selection_on_twin_calibration_split
            .iter()
            .find(|r| r.bank == bank && r.chosen)
            .map_or("–".to_string(), |r| {
                format!("{} ({}/{})", r.margin_clip, r.nested_correct, r.n)
            });
        let drift = kept
            .change_point_drift
            .map_or("–".to_string(), |d| d.to_string());
        let onset = kept.onset.map_or("–".to_string(), |o| serialized_name(&o));
        let onset = match kept.onset_profile_span {
            Some(span) => format!("{onset} ± {span} steps"),
            None => onset,
        };
        let _ = writeln!(
            s,
            "| {bank} | {candidates} | {clip} | {within} | {best:.4} | {} | {} | {} | {drift} | {onset} | {} | {:.4} ± {:.4} | {}/{} | {}/{} |",
            kept.q_scale,
            kept.q_xyz_scale,
            kept.trim_fraction,
            serialized_name(&kept.protocol),
            kept.criterion,
            kept.criterion_se,
            kept.correct,
            kept.n,
            kept.healthy_alarms,
            kept.healthy,
        );
    }
    let _ = writeln!(s);
}
