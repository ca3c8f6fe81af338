//! The data stages: generating the twin dataset, importing the real recordings, and splitting.

use std::collections::BTreeMap;

use twinfault_data::{
    Condition, Dataset, GlitchPolicy, Manifest, RobotInfo, SCHEMA_VERSION, Source, Trajectory,
    import_armpi, label_names,
};
use twinfault_twin::{plan, simulate_all};

use crate::config::Experiment;
use crate::error::ExperimentError;

/// Simulates the experiment's twin dataset (labels × `per_label`, in label order).
pub fn generate(exp: &Experiment, progress: &(dyn Fn() + Sync)) -> Dataset {
    generate_part(exp, 0, 1, progress)
}

/// The ids of part `index` of `count`: the index-th of `count` near-equal ranges of `n` ids.
pub fn part_range(n: usize, index: usize, count: usize) -> std::ops::Range<usize> {
    index * n / count..(index + 1) * n / count
}

/// Part `index` of `count` of the experiment's twin dataset: the trajectories of
/// [`part_range`], under the manifest of the whole dataset. Each trajectory is drawn from its
/// own seed, so the parts in order are exactly the dataset [`generate`] returns.
pub fn generate_part(
    exp: &Experiment,
    index: usize,
    count: usize,
    progress: &(dyn Fn() + Sync),
) -> Dataset {
    let c = &exp.config;
    let counts: Vec<(Condition, usize)> = exp
        .conditions
        .iter()
        .map(|&cond| (cond, c.dataset.per_label))
        .collect();
    let all = plan(&counts, c.seed);
    let labels = label_names(exp.diagnosed());
    let mut label_counts = BTreeMap::new();
    for spec in &all {
        let id = spec.condition.id(exp.diagnosed());
        let name = labels
            .get(&id)
            .cloned()
            .unwrap_or_else(|| format!("label_{id}"));
        *label_counts.entry(name).or_insert(0) += 1;
    }
    let total = all.len();
    let specs = &all[part_range(total, index, count)];
    // Logging artifacts (late commands, logger pauses) belong to the data the bank is calibrated
    // and tested on, not to what the surrogate learns the servo dynamics from.
    let per_label = c.dataset.per_label;
    let n_train = train_count(per_label, c.dataset.split.train);
    let (train, other): (Vec<_>, Vec<_>) = specs
        .iter()
        .partition(|s| (s.id as usize % per_label) < n_train);
    let mut train_twin = c.twin.clone();
    if !c.dataset.artifacts_in_training {
        train_twin.commands.delay_probability = 0.0;
        train_twin.commands.missed_movement_probability.clear();
        train_twin.noise.logging_pause_probability = 0.0;
    }
    let mut trajectories = simulate_all(&exp.robot, &train_twin, exp.diagnosed(), &train, progress);
    trajectories.extend(simulate_all(
        &exp.robot,
        &c.twin,
        exp.diagnosed(),
        &other,
        progress,
    ));
    trajectories.sort_by_key(|t| t.id);
    Dataset {
        manifest: Manifest {
            schema_version: SCHEMA_VERSION,
            source: Source::Twin,
            robot: robot_info(exp),
            seed: Some(c.seed),
            dt: c.twin.dt,
            steps: c.twin.commands.steps(),
            labels,
            counts: label_counts,
            trajectories: total,
            faults_post_hoc: c.twin.faults.stuck_mechanism
                == twinfault_twin::StuckMechanism::PostHoc,
            config: serde_json::json!({
                "robot": c.robot,
                "twin": c.twin,
                "dataset": { "labels": c.dataset.labels, "per_label": c.dataset.per_label },
                "seed": c.seed,
            }),
            provenance: serde_json::json!({
                "generator": "twinfault digital failure twin (rapier3d multibody)",
            }),
            version: env!("CARGO_PKG_VERSION").to_string(),
        },
        trajectories,
    }
}

/// The robot block of a manifest.
pub fn robot_info(exp: &Experiment) -> RobotInfo {
    RobotInfo {
        name: exp.robot.name.clone(),
        urdf_sha256: exp.robot.urdf_sha256.clone(),
        joints: exp
            .robot
            .joint_names()
            .iter()
            .map(|s| s.to_string())
            .collect(),
        diagnosed: exp.diagnosed(),
        end_effector: exp.robot.end_effector_link.clone(),
    }
}

/// Imports the experiment's real recordings with one glitch policy, keeping the configured labels.
pub fn import_real(
    exp: &Experiment,
    policy: GlitchPolicy,
) -> Result<Option<Dataset>, ExperimentError> {
    let Some(mut data) = import_recordings(exp, policy)? else {
        return Ok(None);
    };
    let tested = tested_runs(exp, &data.trajectories);
    let mut flags = tested.iter();
    data.trajectories
        .retain(|_| *flags.next().expect("one flag per trajectory"));
    data.refresh_counts();
    Ok(Some(data))
}

/// Per trajectory of `recordings` (all labels of the real recordings), whether the experiment
/// tests on it: its label is tested and, with `real.fold`, it lies in that fold (see
/// [`Fold`](crate::config::Fold)). The others are held out, e.g. for `twinfault fit-servo`.
pub fn tested_runs(exp: &Experiment, recordings: &[Trajectory]) -> Vec<bool> {
    let keep: Vec<u8> = real_conditions(exp)
        .iter()
        .map(|c| c.id(exp.diagnosed()))
        .collect();
    let fold = exp.config.real.as_ref().and_then(|r| r.fold);
    recordings
        .iter()
        .map(|t| {
            // Its position among its label's runs, in recording (id) order.
            let position = recordings
                .iter()
                .filter(|o| o.label == t.label && o.id < t.id)
                .count();
            keep.contains(&t.label) && fold.is_none_or(|f| position % f.of == f.index)
        })
        .collect()
}

/// Imports every label of the experiment's real recordings, tested or not (`None` without a
/// `[real]` section).
pub fn import_recordings(
    exp: &Experiment,
    policy: GlitchPolicy,
) -> Result<Option<Dataset>, ExperimentError> {
    let Some(real) = &exp.config.real else {
        return Ok(None);
    };
    Ok(Some(import_armpi(
        &real.recordings,
        &exp.robot,
        &real.layout,
        policy,
    )?))
}

/// The labels tested on the real robot.
pub fn real_conditions(exp: &Experiment) -> Vec<Condition> {
    match exp.config.real.as_ref().and_then(|r| r.labels.as_ref()) {
        Some(labels) => crate::config::parse_labels(labels, exp.diagnosed())
            .expect("validated when the configuration was loaded"),
        None => exp.conditions.clone(),
    }
}

/// The name of a real test set for a glitch policy: the first policy gets the plain name.
pub fn real_set_name(exp: &Experiment, policy: GlitchPolicy) -> Option<String> {
    let real = exp.config.real.as_ref()?;
    let base = real.name.clone().unwrap_or_else(|| {
        let dir = real
            .recordings
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "recordings".into());
        format!("real_{}", dir.replace(['-', '.', ' '], "_"))
    });
    if real.glitches.first() == Some(&policy) {
        Some(base)
    } else {
        Some(format!("{base}_{}", policy.name()))
    }
}

/// How many of a label's `n` trajectories are training trajectories.
pub fn train_count(n: usize, fraction: f64) -> usize {
    ((fraction * n as f64).round() as usize).clamp(1, n)
}

/// Indices of the trajectories in each role, per label in order of appearance.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Splits {
    /// Training (the networks hold out their own validation part of it).
    pub train: Vec<usize>,
    /// Threshold calibration.
    pub calibration: Vec<usize>,
    /// Test.
    pub test: Vec<usize>,
}

/// Splits each label's trajectories by their order: the first `train` fraction, then
/// `calibration`, and the rest is the test set. The twin's trajectories are
/// independent draws, so order is as good as a shuffle and stays reproducible.
pub fn split(trajectories: &[Trajectory], exp: &Experiment) -> Splits {
    let s = &exp.config.dataset.split;
    let mut by_label: BTreeMap<u8, Vec<usize>> = BTreeMap::new();
    for (i, t) in trajectories.iter().enumerate() {
        by_label.entry(t.label).or_default().push(i);
    }
    let mut out = Splits::default();
    for idx in by_label.values() {
        let n = idx.len();
        let a = train_count(n, s.train);
        let c = (a + (s.calibration * n as f64).round() as usize).clamp(a, n);
        out.train.extend(&idx[..a]);
        out.calibration.extend(&idx[a..c]);
        out.test.extend(&idx[c..]);
    }
    out
}

/// At most `max` trajectories, taken evenly over the labels in order.
pub(crate) fn spread<'a>(
    trajectories: &[&'a Trajectory],
    labels: &[u8],
    max: usize,
) -> Vec<&'a Trajectory> {
    if trajectories.len() <= max {
        return trajectories.to_vec();
    }
    let per = (max / labels.len().max(1)).max(1);
    let mut out = Vec::new();
    for &l in labels {
        out.extend(
            trajectories
                .iter()
                .filter(|t| t.label == l)
                .take(per)
                .copied(),
        );
    }
    out
}
