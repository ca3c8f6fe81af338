//! The calibrate stage: the surrogate's and the physics twin's process noise estimated on
//! healthy twin runs, then every bank selected and calibrated on the twin calibration split
//! (see [`crate::selection`]); the result is `runs/NAME/models/bank.json`.

use twinfault_data::{Condition, Trajectory};
use twinfault_filter::{BankConfig, Calibration, ObserverBank};
use twinfault_learn::Surrogate;

use crate::artifacts::{BankModels, DetectorRow};
use crate::config::Experiment;
use crate::datasets::spread;
use crate::error::ExperimentError;
use crate::evaluate::{
    BankVerdict, PhysicsInput, SurrogateInput, bank_modes, bank_predictions, each_trajectory,
    one_step_error_variance, onset_stats, surrogate_hold_values,
};
use crate::models::{PhysicsModel, SurrogateModel};
use crate::results::method;
use crate::selection::{BankGrid, GridPoint, SelectionContext, SelectionTables, select_bank};
use crate::stage::Steps;

/// What the detector search runs on: the bank's model and inputs, the false-alarm rate, and
/// the calibration runs (twin data only).
struct DetectorSearch<'a, M, I> {
    model: &'a M,
    input: &'a I,
    calibration: &'a twinfault_filter::CalibrationConfig,
    labels: &'a [u8],
    dt: f64,
    m: usize,
    healthy: &'a [&'a Trajectory],
    all: &'a [&'a Trajectory],
}

/// Keeps the likelihood-ratio clip of `clips` that detects the most faulty runs of `all` at the
/// alarm level calibrated on `healthy` (ties: the shorter median delay, then the earlier clip),
/// after the rest of `cfg` was chosen; returns the bank with that clip and its calibration. The
/// decision is scored too, and ranks first, since a clip changes it under the threshold rule.
fn select_detector<M, I>(
    search: &DetectorSearch<'_, M, I>,
    cfg: &BankConfig,
    clips: &[f64],
    table: &mut Vec<DetectorRow>,
    say: &(dyn Fn(&str) + Sync),
) -> Result<(BankConfig, Calibration), ExperimentError>
where
    M: twinfault_filter::DynamicsModel + Clone + Send + Sync,
    I: crate::evaluate::BankInput + Sync,
{
    let &DetectorSearch {
        labels, dt, m, all, ..
    } = search;
    /// (correct, detected, minus the median delay in ms).
    type Score = (usize, usize, i64);
    let names = twinfault_data::label_names(m);
    let name = |l: u8| {
        names
            .get(&l)
            .cloned()
            .unwrap_or_else(|| format!("label_{l}"))
    };
    let healthy_name = name(Condition::Healthy.id(m));
    // Every clip's level from the healthy runs, then every clip's verdicts on all runs; the
    // observers run once per run, the detector once per clip on their records.
    say(&format!(
        "{}: likelihood-ratio clips {clips:?} (the observers once per run, the detector once \
         per clip)",
        method::MEKF_SURROGATE_AUGMENTED,
    ));
    let mut configs: Vec<BankConfig> = clips
        .iter()
        .map(|&clip| {
            let mut c = cfg.clone();
            c.detection.llr_clip = clip;
            c
        })
        .collect();
    // As `calibrate_bank` of each on the healthy runs, then `run_bank` of each on all.
    let statistics = each_detection(
        search,
        &configs,
        search.healthy,
        |bank, x0, u, z| bank.nominal_statistics(x0, u, z),
        |bank, c, _, _| bank.renominal_statistics(&c.detection),
    )?;
    let calibrations = statistics
        .into_iter()
        .map(|each| {
            let stats: Vec<_> = each.into_iter().map(|(s, _)| s).collect();
            twinfault_filter::calibrate(&stats, search.calibration)
        })
        .collect::<Result<Vec<_>, _>>()?;
    for (c, cal) in configs.iter_mut().zip(&calibrations) {
        cal.apply(&mut c.detection)?;
    }
    let mut each = each_detection(
        search,
        &configs,
        all,
        |bank, x0, u, z| bank.diagnose(x0, u, z),
        |bank, c, u, z| bank.rediagnose_with_detection(&c.detection, u, z),
    )?;
    let mut best: Option<(Score, usize, BankConfig, Calibration)> = None;
    for (i, ((&clip, c), cal)) in clips.iter().zip(configs).zip(calibrations).enumerate() {
        let verdicts: Vec<BankVerdict> = std::mem::take(&mut each[i])
            .into_iter()
            .map(|(diagnosis, seconds)| BankVerdict { diagnosis, seconds })
            .collect();
        // The evaluation's own bookkeeping: prediction rows, their onset statistics.
        let (pairs, rows) =
            bank_predictions("calibration", "", labels, &name, m, dt, all, &verdicts);
        let correct = pairs.iter().filter(|(t, p)| t == p).count();
        let onset = onset_stats(&rows);
        let (detected, faulty) = (onset.detected, onset.faulty);
        let median_delay_s = onset.median_detection_delay_s;
        let alarms = rows
            .iter()
            .filter(|r| r.true_label == healthy_name && r.detection_s.is_some())
            .count();
        let threshold = cal.likelihood_threshold.unwrap_or(f64::NAN);
        table.push(DetectorRow {
            llr_clip: clip,
            threshold,
            detected,
            faulty,
            healthy_alarms: alarms,
            healthy: all.len() - faulty,
            median_delay_s,
            correct,
            chosen: false,
        });
        let delay_ms = median_delay_s.map_or(i64::MIN, |s| -(s * 1e3).round() as i64);
        let score = (correct, detected, delay_ms);
        if best.as_ref().is_none_or(|(b, _, _, _)| score > *b) {
            best = Some((score, table.len() - 1, c, cal));
        }
    }
    let (_, row, cfg, cal) = best.expect("the clip grid is not empty");
    table[row].chosen = true;
    Ok((cfg, cal))
}

/// What each of `configs` (alike but for their detectors) gives on every run of `runs`, per
/// configuration and run, with its run's seconds: the observers run once per run (`first`, by
/// `configs[0]`'s bank), the detector once per further configuration on their records
/// (`again`: [`ObserverBank::renominal_statistics`], [`ObserverBank::rediagnose_with_detection`]).
fn each_detection<M, I, T>(
    search: &DetectorSearch<'_, M, I>,
    configs: &[BankConfig],
    runs: &[&Trajectory],
    first: impl Fn(&mut ObserverBank<M>, &[f64], &[&[f64]], &[&[f64]]) -> FilterResult<T> + Sync,
    again: impl Fn(&mut ObserverBank<M>, &BankConfig, &[&[f64]], &[&[f64]]) -> FilterResult<T> + Sync,
) -> Result<Vec<Vec<(T, f64)>>, ExperimentError>
where
    M: twinfault_filter::DynamicsModel + Clone + Send + Sync,
    I: crate::evaluate::BankInput + Sync,
    T: Send,
{
    let each =
        |bank: &mut ObserverBank<M>, _: &Trajectory, x0: &[f64], u: &[&[f64]], z: &[&[f64]]| {
            let mut each = vec![first(bank, x0, u, z)?];
            for c in &configs[1..] {
                each.push(again(bank, c, u, z)?);
            }
            Ok(each)
        };
    let done = each_trajectory(
        search.model,
        search.input,
        &configs[0],
        search.m,
        runs,
        each,
        &|| {},
    )?;
    let mut by_config: Vec<Vec<(T, f64)>> = configs.iter().map(|_| Vec::new()).collect();
    for (each, seconds) in done {
        for (v, t) in by_config.iter_mut().zip(each) {
            v.push((t, seconds));
        }
    }
    Ok(by_config)
}

type FilterResult<T> = Result<T, twinfault_filter::FilterError>;

/// The offset observers' movement gate of `[bank] offset_gate_clip` (`None` at 0): the fault's
/// magnitude is the twin's, `faults.offset_units` in radians.
fn offset_gate(
    clip: f64,
    faults: &twinfault_twin::FaultConfig,
) -> Option<twinfault_filter::OffsetGate> {
    (clip > 0.0).then(|| {
        let unit = twinfault_robot::ServoEncoding::HIWONDER_BUS.rad_per_unit();
        let [a, b] = faults.offset_units;
        twinfault_filter::OffsetGate {
            magnitude: [a * unit, b * unit],
            clip,
            healthy_variance: Vec::new(),
        }
    })
}

/// Estimates the surrogate's process noise and the measurement noise from twin data, then
/// calibrates and selects every bank on the twin calibration split (thresholds on its healthy
/// runs, process-noise factor and decision rule on all of it).
pub(crate) fn calibrate_all(
    exp: &Experiment,
    surrogate: &Surrogate,
    healthy: &[&Trajectory],
    all: &[&Trajectory],
    steps: &Steps<'_>,
) -> Result<BankModels, ExperimentError> {
    let c = &exp.config;
    let m = exp.diagnosed();
    let section = &c.bank;
    let reads_joints = section.joint_reading_noise_deg.is_some();
    let model = SurrogateModel::new(surrogate.to_step::<f32>()).reading_joints(reads_joints);
    let input = SurrogateInput { diagnosed: m };
    let surrogate_q = one_step_error_variance(
        &model,
        &input,
        |tr, k| {
            let mut x = tr.xyz[k].to_vec();
            x.extend_from_slice(&tr.pos_at(k)[..m]);
            x
        },
        m,
        healthy,
    );
    let mut base = section.filter.clone();
    if let Some(gate) = offset_gate(section.offset_gate_clip, &c.twin.faults) {
        base.augmented.offset_gate = Some(gate);
    }
    let mut q = surrogate_q.clone();
    if section.estimate_noise {
        let r = c.twin.noise.xyz_std.powi(2) + section.measurement_noise_floor.powi(2);
        base.ekf.measurement_noise = match section.joint_reading_noise_deg {
            None => twinfault_filter::Covariance::Isotropic(r * section.r_scale),
            // The variant that reads the joints: their readings' own variance after x, y, z.
            Some(sd) => twinfault_filter::Covariance::Diagonal(
                std::iter::repeat_n(r * section.r_scale, 3)
                    .chain(std::iter::repeat_n(sd.to_radians().powi(2), m))
                    .collect(),
            ),
        };
        q.iter_mut().for_each(|v| *v *= section.q_scale);
    } else {
        q = process_variances(&base.ekf.process_noise, q.len());
    }
    let offsets = exp
        .conditions
        .iter()
        .any(|c| matches!(c, Condition::SteadyStateError { .. }));
    base.modes = bank_modes(m, false, offsets);
    base.hold_values = surrogate_hold_values(m, section.hold_from_estimate);
    let trims = if section.select_on_twin {
        section.trim_grid.clone()
    } else {
        vec![base.score.trim_fraction]
    };
    let point = |q_scale, q_xyz_scale| GridPoint {
        q_scale,
        q_xyz_scale,
        change_point_drift: None,
        onset: None,
        onset_profile: None,
    };
    let cross = |joint: &[f64], xyz: &[f64]| -> Vec<GridPoint> {
        if section.select_on_twin {
            joint
                .iter()
                .flat_map(|&j| xyz.iter().map(move |&x| point(j, x)))
                .collect()
        } else {
            vec![point(1.0, 1.0)]
        }
    };
    let grid = cross(&section.q_scale_grid, &section.q_xyz_scale_grid);
    let paper_factors = cross(
        section
            .paper_q_scale_grid
            .as_deref()
            .unwrap_or(&section.q_scale_grid),
        section
            .paper_q_xyz_scale_grid
            .as_deref()
            .unwrap_or(&section.q_xyz_scale_grid),
    );
    let margin_clips = if section.select_on_twin {
        section.margin_clip_grid.clone()
    } else {
        vec![crate::selection::MARGIN_CLIP]
    };
    let halving = (section.select_on_twin && section.halving_share < 1.0).then_some(
        crate::selection::Halving {
            share: section.halving_share,
            rounds: section.halving_rounds,
            drop_se: section.halving_drop_se,
        },
    );
    let ctx = SelectionContext {
        model: &model,
        input: &input,
        calibration: &section.calibration,
        diagnosed: m,
        runs: all,
        trims: &trims,
        folds: section.selection_folds,
        margin_clips: &margin_clips,
        halving,
        gate_healthy_spread: section.offset_gate_healthy_spread,
    };
    // The paper's bank's change-point drift, onset and onset profile are further axes of its
    // grid; the profile's, every width up to the configured one in its steps (0: the estimate
    // alone), which all share one run per candidate onset.
    let (drifts, onsets, profiles) = if section.select_on_twin {
        let widest = base.onset_profile;
        (
            section.change_point_drift_grid.clone(),
            section.change_point_onset_grid.clone(),
            (0..=widest.span)
                .step_by(widest.step.max(1))
                .map(|span| twinfault_filter::OnsetProfile { span, ..widest })
                .collect(),
        )
    } else {
        (
            vec![0.0],
            vec![twinfault_filter::OnsetSource::LikelihoodChangePoint],
            vec![base.onset_profile],
        )
    };
    let mut paper_grid =
        Vec::with_capacity(paper_factors.len() * drifts.len() * onsets.len() * profiles.len());
    for p in &paper_factors {
        for &d in &drifts {
            for &o in &onsets {
                for &profile in &profiles {
                    paper_grid.push(GridPoint {
                        change_point_drift: Some(d),
                        onset: Some(o),
                        onset_profile: Some(profile),
                        ..*p
                    });
                }
            }
        }
    }
    let physics_grid: Vec<GridPoint> = if section.select_on_twin {
        c.physics_bank
            .q_scale_grid
            .iter()
            .map(|&f| point(f, 1.0))
            .collect()
    } else {
        vec![point(1.0, 1.0)]
    };
    let select_clip = section.select_on_twin
        && section.augmented_detection == twinfault_filter::DetectionStatistic::LikelihoodRatio;
    // The bar's steps: one bank run over the calibration split each (with halving, one per
    // grid point and round: its run on the round's runs, or its drop; a dropped point skips
    // its later rounds), and one for the clip search.
    let rounds = halving.map_or(1, |h| h.rounds + 1);
    steps.expect(
        rounds * paper_grid.len()
            + if section.augmented {
                rounds * grid.len() + usize::from(select_clip)
            } else {
                0
            }
            + if c.physics_bank.enabled {
                rounds * physics_grid.len()
            } else {
                0
            },
    );
    let say = &|msg: &str| steps.step(msg);
    let mut tables = SelectionTables::default();
    let mut detector_selection = Vec::new();

    let (augmented, augmented_calibration) = if section.augmented {
        let mut aug = base.clone();
        if let Some(onset) = section.augmented_onset {
            // Each (plain, as in `base`) stuck observer is the nominal one until the change
            // point (dated by onset observers that estimate the stuck angle from the first step)
            // and from there estimates the angle it holds, starting at that joint's estimate.
            aug.hold_values = surrogate_hold_values(m, true);
            aug.onset = onset;
            aug.augmented.estimate_held_value = true;
        } else {
            aug.modes = bank_modes(m, true, offsets);
        }
        // The onset profile is the paper's bank's (its stuck observers hold from an onset).
        aug.onset_profile = twinfault_filter::OnsetProfile::default();
        aug.detection.statistic = section.augmented_detection;
        let (cfg, cal) = select_bank(
            &ctx,
            &BankGrid {
                name: method::MEKF_SURROGATE_AUGMENTED,
                base: &aug,
                q: &q,
                xyz_states: 3,
                grid: &grid,
                statistic: section.augmented_detection,
            },
            &mut tables,
            say,
        )?;
        let (cfg, cal) = if select_clip {
            let labels: Vec<u8> = exp.conditions.iter().map(|c| c.id(m)).collect();
            let search = DetectorSearch {
                model: &model,
                input: &input,
                calibration: &section.calibration,
                labels: &labels,
                dt: c.twin.dt,
                m,
                healthy,
                all,
            };
            select_detector(
                &search,
                &cfg,
                &section.llr_clip_grid,
                &mut detector_selection,
                say,
            )?
        } else {
            (cfg, cal)
        };
        (Some(cfg), Some(cal))
    } else {
        (None, None)
    };

    // The paper's bank: the nominal observer over the whole run, a fault declared when its
    // whole-trajectory RMSE passes the level calibrated on healthy twin runs, then the stuck
    // observer with the lowest score; each stuck observer holds its motor's last command
    // before the onset, dated by the likelihood change point of one onset observer per motor
    // (with the augmented bank's likelihood-ratio clip when it has one).
    let mut paper = base.clone();
    paper.modes = bank_modes(m, false, offsets);
    paper.hold_values = surrogate_hold_values(m, false);
    paper.onset = twinfault_filter::OnsetSource::LikelihoodChangePoint;
    if let Some(aug) = &augmented {
        paper.detection.llr_clip = aug.detection.llr_clip;
        paper.detection.llr_drift = aug.detection.llr_drift;
    }
    let (standard, calibration) = select_bank(
        &ctx,
        &BankGrid {
            name: method::MEKF_SURROGATE,
            base: &paper,
            q: &q,
            xyz_states: 3,
            grid: &paper_grid,
            statistic: twinfault_filter::DetectionStatistic::TrajectoryRmse,
        },
        &mut tables,
        say,
    )?;

    let (physics, physics_calibration) = if c.physics_bank.enabled {
        let model = PhysicsModel::new(&exp.robot, &c.twin, m);
        let input = PhysicsInput { diagnosed: m };
        let dt = c.twin.dt;
        let few = &healthy[..healthy.len().min(c.physics_bank.max_calibration)];
        let q = one_step_error_variance(
            &model,
            &input,
            |tr, k| {
                let mut x = tr.pos_at(k)[..m].to_vec();
                let prev = tr.pos_at(k.saturating_sub(1));
                x.extend((0..m).map(|j| (tr.pos_at(k)[j] - prev[j]) / dt));
                x
            },
            m,
            few,
        );
        let mut cfg = base.clone();
        cfg.onset_profile = twinfault_filter::OnsetProfile::default();
        cfg.ekf.initial_covariance = twinfault_filter::Covariance::Isotropic(1e-4);
        cfg.ekf.jacobian = section.physics_jacobian.clone();
        cfg.hold_values = if section.hold_from_estimate {
            (0..m).map(twinfault_filter::HoldValue::Estimate).collect()
        } else {
            vec![twinfault_filter::HoldValue::Command; m]
        };
        let labels: Vec<u8> = exp.conditions.iter().map(|c| c.id(m)).collect();
        // Its calibration runs: evenly over the labels, plus healthy runs for the level.
        let mut runs = spread(all, &labels, c.physics_bank.max_calibration);
        for tr in few {
            if !runs.iter().any(|r| r.id == tr.id) {
                runs.push(tr);
            }
        }
        let q: Vec<f64> = q.iter().map(|v| v * section.q_scale).collect();
        // No end-effector states: the grid's second factor is unused.
        // The paper's protocol with the physics twin as the model; its onset is the CUSUM of
        // the nominal residuals at the end of the run (no onset observers: the timing baseline
        // keeps its five observers).
        cfg.onset = twinfault_filter::OnsetSource::EndOfRun;
        let pctx = SelectionContext {
            model: &model,
            input: &input,
            calibration: &section.calibration,
            diagnosed: m,
            runs: &runs,
            trims: &trims,
            folds: section.selection_folds,
            margin_clips: &margin_clips,
            halving,
            gate_healthy_spread: section.offset_gate_healthy_spread,
        };
        let (cfg, cal) = select_bank(
            &pctx,
            &BankGrid {
                name: method::MEKF_PHYSICS,
                base: &cfg,
                q: &q,
                xyz_states: 0,
                grid: &physics_grid,
                statistic: twinfault_filter::DetectionStatistic::TrajectoryRmse,
            },
            &mut tables,
            say,
        )?;
        (Some(cfg), Some(cal))
    } else {
        (None, None)
    };

    Ok(BankModels {
        diagnosed: m,
        labels: twinfault_data::label_names(m),
        standard,
        augmented,
        calibration,
        augmented_calibration,
        physics,
        physics_calibration,
        surrogate_q,
        selection: tables.rows,
        detector_selection,
        margin_clips: tables.clips,
        reads_joints,
    })
}

/// The diagonal of a configured covariance (the process noise the user set by hand).
fn process_variances(cov: &twinfault_filter::Covariance, n: usize) -> Vec<f64> {
    match cov {
        twinfault_filter::Covariance::Isotropic(v) => vec![*v; n],
        twinfault_filter::Covariance::Diagonal(d) => d.clone(),
        twinfault_filter::Covariance::Full(rows) => (0..n).map(|i| rows[i][i]).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The group's 10–50 servo units of 0.24° are 0.0419–0.2094 rad; a clip of 0 is no gate.
    #[test]
    fn the_gate_takes_the_twins_fault_magnitude_in_radians() {
        let faults = twinfault_twin::FaultConfig::default();
        assert_eq!(faults.offset_units, [10.0, 50.0]);
        let gate = offset_gate(5.0, &faults).unwrap();
        assert!((gate.magnitude[0] - 0.041888).abs() < 1e-6, "{gate:?}");
        assert!((gate.magnitude[1] - 0.209440).abs() < 1e-6, "{gate:?}");
        assert_eq!(gate.clip, 5.0);
        assert!(offset_gate(0.0, &faults).is_none());
    }
}
