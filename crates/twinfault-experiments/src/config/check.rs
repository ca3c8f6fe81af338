//! The range and consistency checks every value of a configuration meets before an
//! [`Experiment`] exists.

use std::path::Path;

use twinfault_data::Condition;
use twinfault_robot::{ChainSpec, RobotModel};
use twinfault_twin::TwinError;

use super::{ConfigProvenance, Experiment, ExperimentConfig, parse_labels};
use crate::error::ExperimentError;

/// The onset sources that date by a change point of onset observers, as TOML spells them.
const CHANGE_POINT_SOURCES: &str =
    "\"likelihood_change_point\", \"per_observer_change_point\", \"stuck_angle_match\"";

impl ExperimentConfig {
    /// Checks every value and builds the robot model; the first problem names its key.
    pub(super) fn check(self, path: &Path) -> Result<Experiment, ExperimentError> {
        let bad = |key: &str, problem: String| ExperimentError::invalid(path, key, problem);
        if self.name.is_empty()
            || !self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return Err(bad(
                "name",
                format!(
                    "`{}`: expected a non-empty name of letters, digits, `_` and `-`",
                    self.name
                ),
            ));
        }
        if !self.robot.urdf.exists() {
            return Err(bad(
                "robot.urdf",
                format!("{} does not exist", self.robot.urdf.display()),
            ));
        }
        let spec = ChainSpec {
            actuated: self.robot.actuated.clone(),
            end_effector: self.robot.end_effector.clone(),
        };
        let robot = RobotModel::from_urdf_file(&self.robot.urdf, &spec).map_err(|source| {
            ExperimentError::RobotSection {
                path: path.to_path_buf(),
                source: Box::new(source),
            }
        })?;
        let n = robot.dof();
        if self.robot.diagnosed == 0 || self.robot.diagnosed > n {
            return Err(bad(
                "robot.diagnosed",
                format!(
                    "{}: expected 1..={n} (the number of actuated joints)",
                    self.robot.diagnosed
                ),
            ));
        }
        self.twin.check().map_err(|e| match e {
            TwinError::Config { key, problem } => bad(&format!("twin.{key}"), problem),
            other => bad("twin", other.to_string()),
        })?;
        let conditions = parse_labels(&self.dataset.labels, self.robot.diagnosed)
            .map_err(|p| bad("dataset.labels", p))?;
        if !conditions.contains(&Condition::Healthy) {
            return Err(bad(
                "dataset.labels",
                "must include `healthy`: the surrogate and the thresholds are learned from it"
                    .into(),
            ));
        }
        if !(4..=100_000).contains(&self.dataset.per_label) {
            return Err(bad(
                "dataset.per_label",
                format!("{}: expected 4..=100000", self.dataset.per_label),
            ));
        }
        let s = &self.dataset.split;
        for (key, v) in [
            ("dataset.split.train", s.train),
            ("dataset.split.calibration", s.calibration),
            ("dataset.split.test", s.test),
        ] {
            if !(v.is_finite() && v > 0.0 && v < 1.0) {
                return Err(bad(key, format!("{v}: expected a fraction in (0, 1)")));
            }
        }
        let total = s.train + s.calibration + s.test;
        if (total - 1.0).abs() > 1e-9 {
            return Err(bad(
                "dataset.split",
                format!("the fractions sum to {total}; expected 1"),
            ));
        }
        if let Some(real) = &self.real {
            if !real.recordings.is_dir() {
                return Err(bad(
                    "real.recordings",
                    format!("{} is not a directory", real.recordings.display()),
                ));
            }
            if let Some(labels) = &real.labels {
                parse_labels(labels, self.robot.diagnosed).map_err(|p| bad("real.labels", p))?;
            }
            if let Some(fold) = real.fold
                && !(fold.of >= 2 && fold.index < fold.of)
            {
                return Err(bad(
                    "real.fold",
                    format!(
                        "{{ index = {}, of = {} }}: expected at least 2 folds and 0 <= index < of",
                        fold.index, fold.of
                    ),
                ));
            }
            if real.glitches.is_empty() {
                return Err(bad(
                    "real.glitches",
                    "empty; expected at least one of \"drop\", \"group\"".into(),
                ));
            }
            real.layout
                .check()
                .map_err(|e| section(path, "real.layout", e))?;
        }
        self.surrogate
            .check()
            .map_err(|e| section(path, "surrogate", e))?;
        self.classifier
            .model
            .check()
            .map_err(|e| section(path, "classifier.model", e))?;
        if self.classifier.enabled && self.classifier.seeds.is_empty() {
            return Err(bad(
                "classifier.seeds",
                "empty; expected at least one seed".into(),
            ));
        }
        let dims = twinfault_filter::ModelDims {
            state: 3 + self.robot.diagnosed,
            input: self.robot.diagnosed,
            measurement: 3,
        };
        self.bank
            .filter
            .check(dims)
            .map_err(|e| section(path, "bank.filter", e))?;
        self.bank
            .calibration
            .check()
            .map_err(|e| section(path, "bank.calibration", e))?;
        for (key, v, lo, hi) in [
            ("bank.q_scale", self.bank.q_scale, 1e-6, 1e6),
            ("bank.r_scale", self.bank.r_scale, 1e-6, 1e6),
            (
                "bank.measurement_noise_floor",
                self.bank.measurement_noise_floor,
                0.0,
                0.1,
            ),
        ] {
            if !(v.is_finite() && v >= lo && v <= hi) {
                return Err(bad(key, format!("{v}: expected {lo}..={hi}")));
            }
        }
        if self.bank.selection_folds < 2 {
            return Err(bad(
                "bank.selection_folds",
                format!("{}: expected at least 2 folds", self.bank.selection_folds),
            ));
        }
        let share = self.bank.halving_share;
        if !(share > 0.0 && share <= 1.0) {
            return Err(bad(
                "bank.halving_share",
                format!("{share}: expected a share of the calibration runs in (0, 1]"),
            ));
        }
        let rounds = self.bank.halving_rounds;
        if rounds == 0 || (share < 1.0 && share * rounds as f64 >= 1.0) {
            return Err(bad(
                "bank.halving_rounds",
                format!(
                    "{rounds}: expected at least 1 round, with rounds × halving_share ({share}) \
                     below 1 so that the last round has runs left"
                ),
            ));
        }
        let drop_se = self.bank.halving_drop_se;
        if !(drop_se.is_finite() && drop_se > 0.0) {
            return Err(bad(
                "bank.halving_drop_se",
                format!("{drop_se}: expected a positive, finite number of standard errors"),
            ));
        }
        let onset = self.bank.known_onset_s;
        if !(onset.is_finite() && onset >= 0.0) {
            return Err(bad(
                "bank.known_onset_s",
                format!("{onset}: expected a time ≥ 0 s"),
            ));
        }
        // A declared grid: not empty, every value as expected.
        fn grid<T: std::fmt::Debug>(
            (path, key): (&Path, &str),
            values: &[T],
            ok: impl Fn(&T) -> bool,
            expected: &str,
        ) -> Result<(), ExperimentError> {
            if values.is_empty() || !values.iter().all(ok) {
                let problem = format!("{values:?}: expected {expected}");
                return Err(ExperimentError::invalid(path, key, problem));
            }
            Ok(())
        }
        let positive = |v: &f64| v.is_finite() && *v > 0.0;
        let b = &self.bank;
        grid(
            (path, "bank.llr_clip_grid"),
            &b.llr_clip_grid,
            positive,
            "positive, finite clips",
        )?;
        grid(
            (path, "bank.change_point_drift_grid"),
            &b.change_point_drift_grid,
            |v| (0.0..1.0).contains(v),
            "fractions of the clip in [0, 1)",
        )?;
        grid(
            (path, "bank.change_point_onset_grid"),
            &b.change_point_onset_grid,
            |o| o.uses_onset_observers(),
            &format!("{CHANGE_POINT_SOURCES} (any of them)"),
        )?;
        if let Some(o) = b.augmented_onset
            && !o.uses_onset_observers()
        {
            return Err(bad(
                "bank.augmented_onset",
                format!(
                    "{o:?}: expected one of {CHANGE_POINT_SOURCES} (the augmented bank's \
                     detector needs the onset observers)"
                ),
            ));
        }
        grid(
            (path, "bank.trim_grid"),
            &b.trim_grid,
            |v| (0.0..=0.9).contains(v),
            "fractions in [0, 0.9]",
        )?;
        grid(
            (path, "bank.margin_clip_grid"),
            &b.margin_clip_grid,
            positive,
            "positive clips",
        )?;
        for (key, values) in [
            ("bank.q_scale_grid", &b.q_scale_grid),
            ("bank.q_xyz_scale_grid", &b.q_xyz_scale_grid),
            ("physics_bank.q_scale_grid", &self.physics_bank.q_scale_grid),
        ] {
            grid((path, key), values, positive, "positive factors")?;
        }
        for (key, values) in [
            ("bank.paper_q_scale_grid", &b.paper_q_scale_grid),
            ("bank.paper_q_xyz_scale_grid", &b.paper_q_xyz_scale_grid),
        ] {
            if let Some(values) = values {
                grid((path, key), values, positive, "positive factors")?;
            }
        }
        let gate = b.offset_gate_clip;
        if !(gate.is_finite() && gate >= 0.0) {
            return Err(bad(
                "bank.offset_gate_clip",
                format!("{gate}: expected a clip >= 0 (0: no gate)"),
            ));
        }
        if gate > 0.0
            && b.filter.augmented.offset_restart != twinfault_filter::OffsetRestart::Movement
        {
            return Err(bad(
                "bank.offset_gate_clip",
                "the gate judges each movement's offset: it needs \
                 bank.filter.augmented.offset_restart = \"movement\""
                    .into(),
            ));
        }
        if let Some(sd) = b.joint_reading_noise_deg {
            let field = "bank.joint_reading_noise_deg";
            if !(sd.is_finite() && sd > 0.0) {
                return Err(bad(
                    field,
                    format!("{sd}: expected a standard deviation > 0 (degrees)"),
                ));
            }
            if !b.estimate_noise {
                return Err(bad(
                    field,
                    "the joints' R is built with the estimated noise: it needs \
                     bank.estimate_noise = true"
                        .into(),
                ));
            }
            if self.physics_bank.enabled {
                return Err(bad(
                    field,
                    "the physics-twin bank measures the end effector only: it needs \
                     physics_bank.enabled = false"
                        .into(),
                ));
            }
        }
        if b.filter.augmented.offset_settle_steps > 0 && gate == 0.0 {
            return Err(bad(
                "bank.filter.augmented.offset_settle_steps",
                "chooses what the movement gate reads: it needs bank.offset_gate_clip > 0".into(),
            ));
        }
        if b.offset_gate_healthy_spread && gate == 0.0 {
            return Err(bad(
                "bank.offset_gate_healthy_spread",
                "the healthy spread is the movement gate's: it needs bank.offset_gate_clip > 0"
                    .into(),
            ));
        }
        let [lo, hi] = self.twin.faults.offset_units;
        if gate > 0.0 && lo >= hi {
            return Err(bad(
                "bank.offset_gate_clip",
                format!(
                    "the gate's fault magnitude is twin.faults.offset_units, [{lo}, {hi}]: \
                     it needs a range with lo < hi"
                ),
            ));
        }
        if self.physics_bank.enabled && self.physics_bank.max_calibration == 0 {
            return Err(bad(
                "physics_bank.max_calibration",
                "0: expected at least 1 healthy run".into(),
            ));
        }
        if let Some(sweep) = &self.sweep {
            if sweep.xyz_std.is_empty() && !sweep.varies_seeds() {
                return Err(bad(
                    "sweep",
                    "no values; expected xyz_std (m), surrogate_seed or classifier_seed".into(),
                ));
            }
            for &v in &sweep.xyz_std {
                if !(v.is_finite() && (0.0..=0.1).contains(&v)) {
                    return Err(bad("sweep.xyz_std", format!("{v}: expected 0..=0.1 m")));
                }
            }
            if !sweep.classifier_seed.is_empty() && !self.classifier.enabled {
                return Err(bad(
                    "sweep.classifier_seed",
                    "the classifier is disabled (classifier.enabled = false)".into(),
                ));
            }
            let repeated = |values: &[String]| {
                values
                    .iter()
                    .enumerate()
                    .find(|(i, v)| values[..*i].contains(v))
                    .map(|(_, v)| v.clone())
            };
            for (key, values) in [
                (
                    "sweep.xyz_std",
                    sweep
                        .xyz_std
                        .iter()
                        .map(|v| format!("{:.2} mm (to the 0.01 mm of its point's name)", v * 1e3))
                        .collect::<Vec<_>>(),
                ),
                (
                    "sweep.surrogate_seed",
                    sweep.surrogate_seed.iter().map(|v| v.to_string()).collect(),
                ),
                (
                    "sweep.classifier_seed",
                    sweep
                        .classifier_seed
                        .iter()
                        .map(|v| v.to_string())
                        .collect(),
                ),
            ] {
                if let Some(v) = repeated(&values) {
                    return Err(bad(
                        key,
                        format!("{v} is listed twice; expected distinct values"),
                    ));
                }
            }
        }
        Ok(Experiment {
            config: self,
            path: path.to_path_buf(),
            robot,
            conditions,
            provenance: ConfigProvenance::default(),
        })
    }
}

fn section(
    path: &Path,
    section: &'static str,
    source: impl std::error::Error + Send + Sync + 'static,
) -> ExperimentError {
    ExperimentError::Section {
        path: path.to_path_buf(),
        section,
        source: Box::new(source),
    }
}
