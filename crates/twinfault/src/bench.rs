//! `bench-twin` and `bench-bank`: how fast the twin generates data and how fast each bank
//! diagnoses, each against its baseline measured in the same run.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use twinfault_data::GlitchPolicy;
use twinfault_experiments::ExperimentConfig;
use twinfault_filter::{ModelProfile, ProfiledModel};

pub(crate) fn bench_twin(config: &Path, per_label: Option<usize>) -> Result<()> {
    let mut exp = ExperimentConfig::load(config)?;
    if let Some(n) = per_label {
        exp.config.dataset.per_label = n;
    }
    let n = exp.conditions.len() * exp.config.dataset.per_label;
    let threads = rayon::current_num_threads();
    println!(
        "generating {n} trajectories ({} labels x {}) on {threads} threads ...",
        exp.conditions.len(),
        exp.config.dataset.per_label
    );
    let start = Instant::now();
    let data = twinfault_experiments::datasets::generate(&exp, &|| {});
    let wall = start.elapsed().as_secs_f64();
    let simulated = data.trajectories.len() as f64
        * exp.config.twin.commands.steps() as f64
        * exp.config.twin.dt;
    let simulink = 8.0 * 3600.0 / 3600.0 * n as f64;
    println!(
        "simulated {simulated:.0} s in {wall:.2} s wall: real-time factor {:.0}x",
        simulated / wall
    );
    println!(
        "single-core time per trajectory {:.1} ms; the group's Simulink twin: 8.0 s per trajectory ({simulink:.0} s for this set), {:.0}x slower",
        wall * threads as f64 / n as f64 * 1e3,
        simulink / wall
    );
    Ok(())
}

/// Prints how many model calls a bank made per trajectory and their share of its time; returns
/// the model's seconds per trajectory. `bank_seconds` is the bank's own time per trajectory,
/// measured without the profiler.
fn print_model_share(what: &str, p: &ModelProfile, trajectories: usize, bank_seconds: f64) -> f64 {
    let per = |v: u64| v as f64 / trajectories as f64;
    let seconds = p.seconds / trajectories as f64;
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
    println!(
        "  of which {what}: {:.2} ms ({:.0} %), {} per trajectory",
        seconds * 1e3,
        100.0 * seconds / bank_seconds,
        calls.join(", ")
    );
    seconds
}

pub(crate) fn bench_bank(config: &Path, runs_dir: &Path, count: usize, rounds: u32) -> Result<()> {
    use twinfault_experiments::artifacts::{BANK_FILE, BankModels, SURROGATE_DIR};
    use twinfault_experiments::evaluate::{PhysicsInput, SurrogateInput, run_bank};
    use twinfault_experiments::models::{PhysicsModel, SurrogateModel};

    let exp = ExperimentConfig::load(config)?;
    let models = runs_dir.join(&exp.config.name).join("models");
    let bank: BankModels = twinfault_experiments::results::read_json(&models.join(BANK_FILE))
        .with_context(|| format!("run `twinfault run {}` first", config.display()))?;
    let surrogate = twinfault_learn::Surrogate::load(&models.join(SURROGATE_DIR))?;
    let policy = exp
        .config
        .real
        .as_ref()
        .map_or(GlitchPolicy::Drop, |r| r.glitches[0]);
    let Some(real) = twinfault_experiments::datasets::import_real(&exp, policy)? else {
        bail!(
            "{}: has no [real] section to time the banks on",
            config.display()
        );
    };
    if count == 0 || real.trajectories.is_empty() {
        bail!(
            "--trajectories {count}: expected at least 1 real run to time ({} imported)",
            real.trajectories.len()
        );
    }
    let m = exp.diagnosed();
    let step = (real.trajectories.len() / count).max(1);
    let chosen: Vec<&twinfault_data::Trajectory> =
        real.trajectories.iter().step_by(step).take(count).collect();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    // Seconds per trajectory: the median round (numpy's convention, `stats::median`), the
    // fastest and the slowest.
    let of_rounds = if rounds == 1 {
        "1 round".to_string()
    } else {
        format!("median of {rounds} rounds")
    };
    let time = |f: &dyn Fn() -> Result<()>| -> Result<(f64, f64, f64)> {
        let per_round = (0..rounds)
            .map(|_| {
                let start = Instant::now();
                f()?;
                Ok(start.elapsed().as_secs_f64() / chosen.len() as f64)
            })
            .collect::<Result<Vec<f64>>>()?;
        let median = twinfault_experiments::stats::median(&per_round).unwrap_or(f64::NAN);
        let low = per_round.iter().copied().fold(f64::INFINITY, f64::min);
        let high = per_round.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        Ok((median, low, high))
    };
    let model = SurrogateModel::new(surrogate.to_step::<f32>());
    let input = SurrogateInput { diagnosed: m };
    let (surrogate_s, low, high) = pool.install(|| {
        time(&|| {
            run_bank(&model, &input, &bank.standard, m, &chosen, &|| {})?;
            Ok(())
        })
    })?;
    let onset_observers = if bank.standard.onset.uses_onset_observers() {
        let stuck = bank
            .standard
            .modes
            .iter()
            .filter(|m| matches!(m, twinfault_filter::Mode::Stuck { .. }))
            .count();
        format!(" and {stuck} onset observers")
    } else {
        String::new()
    };
    println!(
        "surrogate bank ({} observers{onset_observers}): {:.2} ms per 1000-step trajectory on \
         one core ({of_rounds}, {:.2}-{:.2})",
        bank.standard.modes.len(),
        surrogate_s * 1e3,
        low * 1e3,
        high * 1e3
    );
    // Again with the model's calls timed: the part of the bank that is the model itself.
    let profiled = ProfiledModel::new(model);
    let surrogate_model_s = pool.install(|| {
        run_bank(&profiled, &input, &bank.standard, m, &chosen, &|| {})?;
        anyhow::Ok(print_model_share(
            "the surrogate step + Jacobian",
            &profiled.profile(),
            chosen.len(),
            surrogate_s,
        ))
    })?;
    if let Some(cfg) = &bank.physics {
        let physics = PhysicsModel::new(&exp.robot, &exp.config.twin, m);
        let input = PhysicsInput { diagnosed: m };
        let (physics_s, low, high) = pool.install(|| {
            time(&|| {
                run_bank(&physics, &input, cfg, m, &chosen, &|| {})?;
                Ok(())
            })
        })?;
        println!(
            "physics-twin bank ({} observers): {:.1} ms per trajectory on one core \
             ({of_rounds}, {:.1}-{:.1})",
            cfg.modes.len(),
            physics_s * 1e3,
            low * 1e3,
            high * 1e3
        );
        let profiled = ProfiledModel::new(physics);
        pool.install(|| {
            run_bank(&profiled, &input, cfg, m, &chosen, &|| {})?;
            let p = profiled.profile();
            print_model_share("the twin's transitions", &p, chosen.len(), physics_s);
            anyhow::Ok(())
        })?;
        println!("ratio physics / surrogate: {:.0}x", physics_s / surrogate_s);
        println!(
            "ratio physics bank / the surrogate's calls alone: {:.0}x (the most any speed-up of \
             the filters around the surrogate could give)",
            physics_s / surrogate_model_s
        );
    }
    Ok(())
}
