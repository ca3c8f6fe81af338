//! `bench-twin` and `bench-bank`: how fast the twin generates data and how fast each bank
//! diagnoses, each against its baseline measured in the same run.

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Instant;

use twinfault_data::Trajectory;
use twinfault_filter::{DynamicsModel, Mode, ModelProfile, ProfiledModel};

use crate::artifacts::{BANK_FILE, BankModels, SURROGATE_DIR};
use crate::config::{Experiment, ExperimentConfig};
use crate::error::ExperimentError;
use crate::evaluate::{BankInput, PhysicsInput, run_bank};
use crate::models::PhysicsModel;

/// `bench-twin` before it runs: the experiment whose dataset is timed; prints what is about to
/// be generated.
#[derive(Debug)]
pub struct TwinBench {
    exp: Experiment,
    threads: usize,
}

/// `bench-twin`'s measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct TwinTiming {
    /// Trajectories generated.
    pub trajectories: usize,
    /// Threads they were generated on.
    pub threads: usize,
    /// Simulated seconds.
    pub simulated: f64,
    /// Wall-clock seconds.
    pub wall: f64,
}

impl TwinBench {
    /// Loads `config`, with `per_label` trajectories per label (default: the configuration's).
    pub fn load(config: &Path, per_label: Option<usize>) -> Result<TwinBench, ExperimentError> {
        let mut exp = ExperimentConfig::load(config)?;
        if let Some(n) = per_label {
            exp.config.dataset.per_label = n;
        }
        Ok(TwinBench {
            exp,
            threads: rayon::current_num_threads(),
        })
    }

    fn trajectories(&self) -> usize {
        self.exp.conditions.len() * self.exp.config.dataset.per_label
    }

    /// Generates the dataset in memory and times it.
    pub fn run(&self) -> TwinTiming {
        let exp = &self.exp;
        let start = Instant::now();
        let data = crate::datasets::generate(exp, &|| {});
        let wall = start.elapsed().as_secs_f64();
        TwinTiming {
            trajectories: self.trajectories(),
            threads: self.threads,
            simulated: data.trajectories.len() as f64
                * exp.config.twin.commands.steps() as f64
                * exp.config.twin.dt,
            wall,
        }
    }
}

impl fmt::Display for TwinBench {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "generating {} trajectories ({} labels x {}) on {} threads ...",
            self.trajectories(),
            self.exp.conditions.len(),
            self.exp.config.dataset.per_label,
            self.threads
        )
    }
}

impl fmt::Display for TwinTiming {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (n, wall, simulated) = (self.trajectories, self.wall, self.simulated);
        // The group's Simulink twin: 8 s per trajectory.
        let simulink = 8.0 * n as f64;
        writeln!(
            f,
            "simulated {simulated:.0} s in {wall:.2} s wall: real-time factor {:.0}x",
            simulated / wall
        )?;
        writeln!(
            f,
            "single-core time per trajectory {:.1} ms; the group's Simulink twin: 8.0 s per trajectory ({simulink:.0} s for this set), {:.0}x slower",
            wall * self.threads as f64 / n as f64 * 1e3,
            simulink / wall
        )
    }
}

/// How `bench-bank` is asked for.
#[derive(Debug, Clone)]
pub struct BankBenchOptions {
    /// The experiment whose models and real recordings are used.
    pub config: PathBuf,
    /// Where `run` kept the models (`RUNS/NAME/models`).
    pub runs_dir: PathBuf,
    /// Real runs to time, spread over the labels.
    pub trajectories: usize,
    /// Times each bank is run over them (at least 1).
    pub rounds: u32,
}

/// One bank's time per trajectory on one core, and its model's share.
#[derive(Debug, Clone, PartialEq)]
pub struct BankTiming {
    /// Observers of the bank.
    pub observers: usize,
    /// Onset observers beside them (`None` when the bank does not use them).
    pub onset_observers: Option<usize>,
    /// Seconds per trajectory: the median round (`stats::median`), the fastest and the slowest.
    pub seconds: (f64, f64, f64),
    /// The model's calls in one more, profiled, round.
    pub model: ModelProfile,
}

/// `bench-bank`'s measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct BankBench {
    /// Rounds timed.
    pub rounds: u32,
    /// Real runs timed.
    pub trajectories: usize,
    /// The surrogate bank.
    pub surrogate: BankTiming,
    /// The physics-twin bank, when the models have one.
    pub physics: Option<BankTiming>,
}

/// Times the banks of a finished `run` of `opts.config` on one core over real runs spread over
/// the labels.
pub fn bench_bank(opts: &BankBenchOptions) -> Result<BankBench, ExperimentError> {
    let config = &opts.config;
    let exp = ExperimentConfig::load(config)?;
    let models = opts.runs_dir.join(&exp.config.name).join("models");
    let bank: BankModels = crate::results::read_json(&models.join(BANK_FILE)).map_err(|e| {
        ExperimentError::NotRun {
            config: config.clone(),
            source: Box::new(e),
        }
    })?;
    let surrogate = twinfault_learn::Surrogate::load(&models.join(SURROGATE_DIR))?;
    let policy = exp
        .config
        .real
        .as_ref()
        .map_or(twinfault_data::GlitchPolicy::Drop, |r| r.glitches[0]);
    let Some(real) = crate::datasets::import_real(&exp, policy)? else {
        return Err(ExperimentError::NoRealSection {
            path: config.clone(),
            purpose: "to time the banks on",
        });
    };
    let count = opts.trajectories;
    if count == 0 || real.trajectories.is_empty() {
        return Err(ExperimentError::Option {
            option: format!("--trajectories {count}"),
            problem: format!(
                "expected at least 1 real run to time ({} imported)",
                real.trajectories.len()
            ),
        });
    }
    let m = exp.diagnosed();
    let step = (real.trajectories.len() / count).max(1);
    let chosen: Vec<&Trajectory> = real.trajectories.iter().step_by(step).take(count).collect();
    let timer = Timer {
        pool: rayon::ThreadPoolBuilder::new().num_threads(1).build()?,
        rounds: opts.rounds,
        chosen: &chosen,
        diagnosed: m,
    };
    let (model, input) = bank.surrogate(surrogate.to_step::<f32>());
    let cfg = &bank.standard;
    let onset_observers = cfg.onset.uses_onset_observers().then(|| {
        cfg.modes
            .iter()
            .filter(|m| matches!(m, Mode::Stuck { .. }))
            .count()
    });
    let surrogate = BankTiming {
        onset_observers,
        ..timer.time(model, &input, cfg)?
    };
    let physics = match &bank.physics {
        Some(cfg) => {
            let physics = PhysicsModel::new(&exp.robot, &exp.config.twin, m);
            Some(timer.time(physics, &PhysicsInput { diagnosed: m }, cfg)?)
        }
        None => None,
    };
    Ok(BankBench {
        rounds: opts.rounds,
        trajectories: chosen.len(),
        surrogate,
        physics,
    })
}

/// Runs a bank over the chosen runs on one core.
struct Timer<'a> {
    pool: rayon::ThreadPool,
    rounds: u32,
    chosen: &'a [&'a Trajectory],
    diagnosed: usize,
}

impl Timer<'_> {
    /// The bank's rounds timed, then one more round with the model's calls profiled.
    fn time<M, I>(
        &self,
        model: M,
        input: &I,
        cfg: &twinfault_filter::BankConfig,
    ) -> Result<BankTiming, ExperimentError>
    where
        M: DynamicsModel + Clone + Send + Sync,
        I: BankInput + Sync,
    {
        let (m, chosen) = (self.diagnosed, self.chosen);
        let per_round = self.pool.install(|| {
            (0..self.rounds)
                .map(|_| {
                    let start = Instant::now();
                    run_bank(&model, input, cfg, m, chosen, &|| {})?;
                    Ok(start.elapsed().as_secs_f64() / chosen.len() as f64)
                })
                .collect::<Result<Vec<f64>, ExperimentError>>()
        })?;
        let median = crate::stats::median(&per_round).unwrap_or(f64::NAN);
        let low = per_round.iter().copied().fold(f64::INFINITY, f64::min);
        let high = per_round.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let profiled = ProfiledModel::new(model);
        self.pool
            .install(|| run_bank(&profiled, input, cfg, m, chosen, &|| {}))?;
        Ok(BankTiming {
            observers: cfg.modes.len(),
            onset_observers: None,
            seconds: (median, low, high),
            model: profiled.profile(),
        })
    }
}

impl BankBench {
    /// Writes how many model calls a bank made per trajectory and their share of its time
    /// (`bank_seconds`: the bank's own time per trajectory, measured without the profiler).
    fn model_share(
        &self,
        f: &mut fmt::Formatter<'_>,
        what: &str,
        p: &ModelProfile,
        bank_seconds: f64,
    ) -> fmt::Result {
        let per = |v: u64| v as f64 / self.trajectories as f64;
        let seconds = p.seconds / self.trajectories as f64;
        let mut calls = Vec::new();
        if p.jacobians > 0 {
            calls.push(format!("{:.0} single calls", per(p.jacobians)));
        }
        if p.batches > 0 {
            calls.push(format!(
                "{:.0} batches of {:.1}",
                per(p.batches),
                p.batched_requests as f64 / p.batches as f64
            ));
        }
        if p.transitions > 0 {
            calls.push(format!(
                "{:.0} transitions (finite differences included)",
                per(p.transitions)
            ));
        }
        writeln!(
            f,
            "  of which {what}: {:.2} ms ({:.0} %), {} per trajectory",
            seconds * 1e3,
            100.0 * seconds / bank_seconds,
            calls.join(", ")
        )
    }
}

impl fmt::Display for BankBench {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let of_rounds = if self.rounds == 1 {
            "1 round".to_string()
        } else {
            format!("median of {} rounds", self.rounds)
        };
        let s = &self.surrogate;
        let (surrogate_s, low, high) = s.seconds;
        let onset = s
            .onset_observers
            .map_or(String::new(), |n| format!(" and {n} onset observers"));
        writeln!(
            f,
            "surrogate bank ({} observers{onset}): {:.2} ms per 1000-step trajectory on \
             one core ({of_rounds}, {:.2}-{:.2})",
            s.observers,
            surrogate_s * 1e3,
            low * 1e3,
            high * 1e3
        )?;
        let what = "the surrogate step + Jacobian";
        self.model_share(f, what, &s.model, surrogate_s)?;
        // What a trajectory's time is made of: observer steps, each a model call and a filter
        // step (the onset profile's candidates included).
        let steps = s.model.jacobian_steps();
        if steps > 0 {
            let per_trajectory = steps as f64 / self.trajectories as f64;
            writeln!(
                f,
                "  {per_trajectory:.0} observer steps per trajectory: {:.2} µs each, {:.2} µs of \
                 them in the surrogate's step + Jacobian",
                surrogate_s / per_trajectory * 1e6,
                s.model.seconds / steps as f64 * 1e6
            )?;
        }
        let Some(p) = &self.physics else {
            return Ok(());
        };
        let (physics_s, low, high) = p.seconds;
        writeln!(
            f,
            "physics-twin bank ({} observers): {:.1} ms per trajectory on one core \
             ({of_rounds}, {:.1}-{:.1})",
            p.observers,
            physics_s * 1e3,
            low * 1e3,
            high * 1e3
        )?;
        self.model_share(f, "the twin's transitions", &p.model, physics_s)?;
        writeln!(
            f,
            "ratio physics / surrogate: {:.0}x",
            physics_s / surrogate_s
        )?;
        let surrogate_model_s = s.model.seconds / self.trajectories as f64;
        writeln!(
            f,
            "ratio physics bank / the surrogate's calls alone: {:.0}x (the most any speed-up of \
             the filters around the surrogate could give)",
            physics_s / surrogate_model_s
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn timing(observers: usize, seconds: f64, model: ModelProfile) -> BankTiming {
        BankTiming {
            observers,
            onset_observers: None,
            seconds: (seconds, seconds, seconds),
            model,
        }
    }

    #[test]
    fn the_report_breaks_a_trajectory_into_observer_steps() {
        // Two trajectories, 20 000 observer steps (2000 single calls and 4500 batches of 4):
        // 10 000 per trajectory, 5 µs each at 50 ms per trajectory, 2 µs of them the model's.
        let surrogate = ModelProfile {
            jacobians: 2000,
            batches: 4500,
            batched_requests: 18_000,
            seconds: 0.04,
            ..ModelProfile::default()
        };
        let physics = ModelProfile {
            transitions: 60_000,
            seconds: 0.8,
            ..ModelProfile::default()
        };
        let bench = BankBench {
            rounds: 3,
            trajectories: 2,
            surrogate: BankTiming {
                onset_observers: Some(4),
                ..timing(5, 0.05, surrogate)
            },
            physics: Some(timing(5, 0.5, physics)),
        };
        let text = bench.to_string();
        assert!(text.contains("surrogate bank (5 observers and 4 onset observers): 50.00 ms"));
        assert!(
            text.contains(
                "10000 observer steps per trajectory: 5.00 µs each, 2.00 µs of them in the \
                 surrogate's step + Jacobian"
            ),
            "{text}"
        );
        assert!(text.contains("ratio physics / surrogate: 10x"), "{text}");
        // The physics bank's finite differences are no observer steps of the surrogate kind.
        assert_eq!(text.matches("observer steps").count(), 1);
    }
}
