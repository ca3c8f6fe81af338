//! `twinfault`: the command line of the workbench. Parses arguments and calls the libraries.

mod bench;

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};
use twinfault_data::{Dataset, GlitchPolicy, RecordingLayout, Summary, import_armpi};
use twinfault_experiments::cache::StageOutcome;
use twinfault_experiments::diagnose::BankChoice;
use twinfault_experiments::{ExperimentConfig, RunOptions, Shard, Stage};
use twinfault_robot::{ChainSpec, RobotModel};

/// Model-based failure diagnosis of robot arms: a digital failure twin (rapier), an LSTM
/// surrogate (burn) and a bank of extended Kalman filters, with the paper's experiment on the
/// Hiwonder ArmPi FPV and its real recordings.
#[derive(Parser)]
#[command(name = "twinfault", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Worker threads for the banks, the twin and training (default: one per core).
    #[arg(long, global = true, value_name = "N")]
    threads: Option<usize>,
    /// How progress lines on stderr are written: `text`, or `json` (one JSON object per line:
    /// `event`, `message`, `unix_s` and the event's fields) for batch logs.
    #[arg(long, global = true, value_enum, default_value_t = LogArg::Text)]
    log_format: LogArg,
}

/// `--log-format`.
#[derive(Clone, Copy, ValueEnum)]
enum LogArg {
    Text,
    Json,
}

/// `diagnose --bank`.
#[derive(Clone, Copy, ValueEnum)]
enum BankArg {
    Standard,
    Augmented,
}

/// Where `run` and `collect` keep their outputs.
#[derive(clap::Args)]
struct RunDirs {
    /// Where `NAME/` results are written.
    #[arg(long, default_value = "results")]
    results_dir: PathBuf,
    /// Where caches and trained models are kept (`NAME/models/` for `diagnose`); shards of one
    /// run share it.
    #[arg(long, default_value = "runs")]
    runs_dir: PathBuf,
    /// No progress bars or summary.
    #[arg(short, long)]
    quiet: bool,
}

#[derive(Subcommand)]
enum Command {
    /// Run an experiment end to end: generate → import → train → calibrate → evaluate → figures.
    Run {
        /// The experiment configuration.
        #[arg(default_value = "experiments/paper.toml")]
        config: PathBuf,
        /// Redo a stage (and the ones after it) even if cached: generate, import, surrogate,
        /// classifier, calibrate, evaluate. May be repeated.
        #[arg(long, value_name = "STAGE", value_parser = parse_stage)]
        force: Vec<Stage>,
        /// Override a configuration value before it is checked, in TOML syntax (a bare word is a
        /// string), e.g. `--set bank.q_scale=2.0 --set classifier.seeds=[1,2]`. May be repeated.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        #[command(flatten)]
        dirs: RunDirs,
        /// Compute only shard I of N of the work (a sweep's points I, I+N, ...; for a single
        /// experiment, its range of the twin trajectories) into the shared runs folder, and
        /// write no results: `collect` does, once every shard is done.
        #[arg(long, value_name = "I/N")]
        shard: Option<Shard>,
    },
    /// Write the results of an experiment whose work was done by `run --shard I/N` processes
    /// (the same results a single `run` writes, timings aside).
    Collect {
        /// The experiment configuration the shards ran.
        #[arg(default_value = "experiments/paper.toml")]
        config: PathBuf,
        /// The overrides the shards ran with (see `run --set`).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// The folders the shards shared.
        #[command(flatten)]
        dirs: RunDirs,
    },
    /// Generate the twin dataset of an experiment configuration.
    Generate {
        /// The experiment configuration.
        config: PathBuf,
        /// Output dataset directory (default: `data/NAME`).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Override a configuration value before it is checked (see `run --set`).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Generate only part I of N (the I-th of N equal ranges of trajectory ids) as
        /// `OUT/trajectories/part-IIIII-of-NNNNN.parquet`; once all N are there, the folder is
        /// one dataset (for twinfault and any Parquet dataset reader).
        #[arg(long, value_name = "I/N")]
        shard: Option<Shard>,
        /// No progress bar.
        #[arg(short, long)]
        quiet: bool,
    },
    /// Print a summary of a dataset: counts per label, value ranges, fault onsets.
    Inspect {
        /// A dataset directory (manifest.json + trajectories.parquet).
        dir: PathBuf,
    },
    /// Draw one figure per label of a dataset (commands vs joint positions, and x/y/z).
    PlotDataset {
        /// A dataset directory.
        dir: PathBuf,
        /// Folder for the figures.
        #[arg(long)]
        out: PathBuf,
    },
    /// Import the ArmPi FPV real recordings with the research group's protocol.
    ImportArmpi {
        /// The recording session (with label_0 .. label_8 folders).
        recordings: PathBuf,
        /// Output dataset directory.
        #[arg(long)]
        out: PathBuf,
        /// Glitch readings: `drop` them before interpolating, or `group` (the group's processing).
        #[arg(long, default_value = "drop")]
        glitches: GlitchPolicy,
        /// The robot's URDF [default: robots/armpi_fpv/armpi_fpv.urdf, under the working
        /// directory, else under the source tree this binary was built from].
        #[arg(long)]
        urdf: Option<PathBuf>,
    },
    /// Diagnose every trajectory of a dataset with trained models.
    Diagnose {
        /// Models folder written by `run` (`runs/NAME/models`).
        #[arg(long)]
        models: PathBuf,
        /// A dataset directory in twinfault's format.
        dataset: PathBuf,
        /// Write the table to this CSV file instead of the terminal.
        #[arg(long)]
        out: Option<PathBuf>,
        /// The bank: `augmented` (stuck angle as a filter state; the most accurate in the README's
        /// results, the default when the models have it) or `standard` (the paper's: stuck
        /// observers holding the last command from an onset estimate).
        #[arg(long, value_enum)]
        bank: Option<BankArg>,
    },
    /// Compare two results directories method by method on the same trajectories: counts, the
    /// difference and McNemar's exact test on the paired decisions.
    Compare {
        /// The first results directory (A), e.g. `results/paper`.
        a: PathBuf,
        /// The second results directory (B).
        b: PathBuf,
        /// Also write the table as Markdown to this file.
        #[arg(long)]
        markdown: Option<PathBuf>,
    },
    /// Replay the healthy real runs' commands in the twin and measure the sim-to-real gap.
    Fidelity {
        /// The experiment configuration (its `[real]` section names the recordings).
        config: PathBuf,
        /// Output folder (default: `results/NAME-fidelity`).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Fit the servo's transport delay and deadband on the real runs the experiment does not
    /// test on (e.g. paper.toml's labels 5-8), by replaying their commands in the twin.
    FitServo {
        /// The experiment configuration (its `[real]` section names the recordings and the
        /// tested labels; only the other labels are used).
        config: PathBuf,
        /// Transport delays to try (s).
        #[arg(long, value_delimiter = ',', default_values_t = [0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07, 0.08, 0.1])]
        delays: Vec<f64>,
        /// Deadbands to try (degrees).
        #[arg(long, value_delimiter = ',', default_values_t = [0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0, 2.5])]
        deadbands: Vec<f64>,
        /// Output folder (default: `results/NAME-servo-fit`).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Redraw every figure of a results folder from its saved files.
    Plot {
        /// `results/NAME`.
        results: PathBuf,
    },
    /// Benchmark the banks on one core: the surrogate bank against the physics-twin bank on the
    /// same real runs, with the models of a finished `run`.
    BenchBank {
        /// The experiment whose `runs/NAME/models` and real recordings are used.
        #[arg(default_value = "experiments/paper.toml")]
        config: PathBuf,
        /// Where `run` kept the models.
        #[arg(long, default_value = "runs")]
        runs_dir: PathBuf,
        /// Real runs to time (spread over the labels).
        #[arg(long, default_value_t = 10)]
        trajectories: usize,
        /// Times each bank is run over them; the median of the rounds is reported, with the
        /// range.
        #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..))]
        rounds: u32,
    },
    /// Benchmark the twin: generate a dataset in memory and print the real-time factor.
    BenchTwin {
        /// The experiment configuration whose twin is timed.
        #[arg(default_value = "experiments/nine_class.toml")]
        config: PathBuf,
        /// Trajectories per label (default: the configuration's).
        #[arg(long)]
        per_label: Option<usize>,
    },
}

/// Exit status after Ctrl-C or SIGTERM: 128 + SIGINT, as shells report an interrupted command.
const INTERRUPTED: i32 = 130;

fn main() {
    // Ctrl-C (and SIGTERM, what `kill` and a batch scheduler send) ends the run at once: the
    // stages and files already finished stay, the ones being written are removed, and a rerun
    // resumes from the last complete stage.
    let handler = ctrlc::set_handler(|| {
        let removed = twinfault_data::abandon_staged();
        twinfault_data::log::event(
            "interrupted",
            &format!(
                "interrupted: stopped; finished stages are kept, {removed} unfinished output(s) \
                 removed; rerun the same command to resume from the last complete stage"
            ),
            &[("removed", serde_json::Value::from(removed))],
        );
        std::process::exit(INTERRUPTED);
    });
    if let Err(e) = handler {
        eprintln!(
            "warning: cannot catch Ctrl-C ({e}); an interrupted run may leave unfinished outputs behind (a rerun ignores and removes them)"
        );
    }
    if let Err(e) = real_main() {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn real_main() -> Result<()> {
    let cli = Cli::parse();
    twinfault_data::log::set_format(match cli.log_format {
        LogArg::Text => twinfault_data::log::LogFormat::Text,
        LogArg::Json => twinfault_data::log::LogFormat::Json,
    });
    if let Some(n) = cli.threads {
        if n == 0 {
            bail!("--threads 0: expected at least 1 thread");
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .context("--threads: cannot start the thread pool")?;
    }
    match cli.command {
        Command::Run {
            config,
            force,
            set,
            dirs,
            shard,
        } => {
            let opts = RunOptions {
                results_dir: dirs.results_dir,
                runs_dir: dirs.runs_dir,
                force,
                quiet: dirs.quiet,
            };
            match shard {
                None => run(&config, &set, &opts, Work::All),
                Some(shard) => run(&config, &set, &opts, Work::Shard(shard)),
            }
        }
        Command::Collect { config, set, dirs } => {
            let opts = RunOptions {
                results_dir: dirs.results_dir,
                runs_dir: dirs.runs_dir,
                force: Vec::new(),
                quiet: dirs.quiet,
            };
            run(&config, &set, &opts, Work::Collect)
        }
        Command::Generate {
            config,
            out,
            set,
            quiet,
            shard,
        } => generate(&config, out, &set, quiet, shard),
        Command::Inspect { dir } => {
            let data = Dataset::read(&dir)?;
            print!("{}", Summary::of(&data));
            Ok(())
        }
        Command::PlotDataset { dir, out } => {
            let files = twinfault_plot::plot_dataset(&dir, &out)?;
            for f in files {
                println!("{}", f.display());
            }
            Ok(())
        }
        Command::ImportArmpi {
            recordings,
            out,
            glitches,
            urdf,
        } => {
            let spec = ChainSpec {
                actuated: (1..=5).map(|j| format!("joint{j}")).collect(),
                end_effector: "gripper_base".into(),
            };
            let urdf = urdf.unwrap_or_else(default_armpi_urdf);
            let robot = RobotModel::from_urdf_file(&urdf, &spec)?;
            let data = import_armpi(&recordings, &robot, &RecordingLayout::default(), glitches)?;
            data.write(&out)?;
            print!("{}", Summary::of(&data));
            println!("\nwritten to {}", out.display());
            Ok(())
        }
        Command::Compare { a, b, markdown } => {
            let comparison = twinfault_experiments::compare::compare(&a, &b)?;
            print!("{comparison}");
            if let Some(path) = markdown {
                twinfault_data::write_file_atomic(&path, comparison.markdown().as_bytes())
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            Ok(())
        }
        Command::Diagnose {
            models,
            dataset,
            out,
            bank,
        } => {
            let choice = match bank {
                None => BankChoice::Recommended,
                Some(BankArg::Standard) => BankChoice::Standard,
                Some(BankArg::Augmented) => BankChoice::Augmented,
            };
            let (observers, rows) =
                twinfault_experiments::diagnose::diagnose(&models, &dataset, choice)?;
            let csv = twinfault_experiments::diagnose::diagnosis_csv(&observers, &rows);
            match out {
                Some(path) => {
                    twinfault_data::write_file_atomic(&path, csv.as_bytes())?;
                    let labelled: Vec<_> = rows.iter().filter(|r| r.true_label.is_some()).collect();
                    let correct = labelled
                        .iter()
                        .filter(|r| r.true_label.as_deref() == Some(r.predicted_label.as_str()))
                        .count();
                    println!(
                        "{} trajectories diagnosed, written to {}",
                        rows.len(),
                        path.display()
                    );
                    if !labelled.is_empty() {
                        println!("accuracy {correct}/{}", labelled.len());
                    }
                }
                None => print!("{csv}"),
            }
            Ok(())
        }
        Command::Fidelity { config, out } => fidelity(&config, out),
        Command::FitServo {
            config,
            delays,
            deadbands,
            out,
        } => fit_servo(&config, &delays, &deadbands, out),
        Command::Plot { results } => {
            let files = twinfault_plot::plot_results(&results)?;
            for f in files {
                println!("{}", f.display());
            }
            Ok(())
        }
        Command::BenchTwin { config, per_label } => bench::bench_twin(&config, per_label),
        Command::BenchBank {
            config,
            runs_dir,
            trajectories,
            rounds,
        } => bench::bench_bank(&config, &runs_dir, trajectories, rounds),
    }
}

/// `--force`'s stage names.
fn parse_stage(name: &str) -> Result<Stage, String> {
    Stage::from_name(name).ok_or_else(|| {
        format!(
            "unknown stage `{name}`; expected one of {}",
            Stage::NAMES.join(", ")
        )
    })
}

/// The ArmPi FPV URDF shipped in `robots/`: under the working directory when run from the
/// repository, else in the source tree the binary was built from (so `import-armpi` works from
/// anywhere on the machine that built it).
fn default_armpi_urdf() -> PathBuf {
    let relative = Path::new("robots/armpi_fpv/armpi_fpv.urdf");
    if relative.exists() {
        return relative.to_path_buf();
    }
    let built_from = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(relative);
    if built_from.exists() {
        built_from
    } else {
        // Neither exists: the error names the path a user would expect.
        relative.to_path_buf()
    }
}

/// What `run` or `collect` does.
enum Work {
    All,
    Shard(Shard),
    Collect,
}

fn run(config: &Path, set: &[String], opts: &RunOptions, work: Work) -> Result<()> {
    let exp = ExperimentConfig::load_with(config, set)?;
    let quiet = opts.quiet;
    let start = Instant::now();
    let summary = match work {
        Work::All => twinfault_experiments::run(&exp, opts)?,
        Work::Collect => twinfault_experiments::collect(&exp, opts)?,
        Work::Shard(shard) => {
            let summary = twinfault_experiments::run_shard(&exp, opts, shard)?;
            if !quiet {
                println!("{summary}");
            }
            return Ok(());
        }
    };
    let t0 = Instant::now();
    let figures = twinfault_plot::plot_results(&summary.results)
        .with_context(|| format!("drawing the figures of {}", summary.results.display()))?;
    let figure_s = t0.elapsed().as_secs_f64();
    if !quiet {
        println!("\n{}", summary_table(&summary.metrics));
        println!("stage times:");
        for (name, secs, outcome) in &summary.stages {
            let how = if *outcome == StageOutcome::Cached {
                " (cached)"
            } else {
                ""
            };
            println!("  {name:<28} {secs:>8.1} s{how}");
        }
        println!(
            "  {:<28} {figure_s:>8.1} s ({} files)",
            "figures",
            figures.len()
        );
        println!("  {:<28} {:>8.1} s", "total", start.elapsed().as_secs_f64());
        println!(
            "\nresults: {}\nmodels:  {}",
            summary.results.display(),
            summary.models.display()
        );
    }
    Ok(())
}

fn summary_table(metrics: &twinfault_experiments::results::Metrics) -> String {
    let mut s = format!(
        "{:<34} {:<26} {:>9} {:>9} {:>12}\n",
        "test set", "method", "accuracy", "correct", "s/traj"
    );
    for (set, m) in &metrics.test_sets {
        for (name, mm) in &m.methods {
            let n: usize = mm.confusion.iter().flatten().sum::<usize>().max(mm.correct);
            s.push_str(&format!(
                "{set:<34} {name:<26} {:>8.1}% {:>9} {:>12.2e}\n",
                100.0 * mm.accuracy,
                format!("{}/{}", mm.correct, n),
                mm.seconds_per_trajectory
            ));
        }
    }
    s
}

fn generate(
    config: &Path,
    out: Option<PathBuf>,
    set: &[String],
    quiet: bool,
    shard: Option<Shard>,
) -> Result<()> {
    let exp = ExperimentConfig::load_with(config, set)?;
    let out = out.unwrap_or_else(|| PathBuf::from("data").join(&exp.config.name));
    if let Some(shard) = shard {
        let n = exp.conditions.len() * exp.config.dataset.per_label;
        let range = twinfault_experiments::datasets::part_range(n, shard.index, shard.count);
        let start = Instant::now();
        let data =
            twinfault_experiments::datasets::generate_part(&exp, shard.index, shard.count, &|| {});
        data.write_part(&out, shard.index, shard.count)?;
        if !quiet {
            println!(
                "part {shard}: trajectories {}..{} of {n} in {:.1} s, written to {}",
                range.start,
                range.end,
                start.elapsed().as_secs_f64(),
                out.join(twinfault_data::PARTS_DIR)
                    .join(twinfault_data::part_file_name(shard.index, shard.count))
                    .display()
            );
        }
        return Ok(());
    }
    let n = exp.conditions.len() * exp.config.dataset.per_label;
    let bar = if quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(n as u64)
    };
    let start = Instant::now();
    let data = twinfault_experiments::datasets::generate(&exp, &|| bar.inc(1));
    bar.finish_and_clear();
    let wall = start.elapsed().as_secs_f64();
    data.write(&out)?;
    if !quiet {
        print!("{}", Summary::of(&data));
        let simulated = n as f64 * exp.config.twin.commands.steps() as f64 * exp.config.twin.dt;
        println!(
            "\n{n} trajectories ({simulated:.0} simulated s) in {wall:.1} s: {:.0}x real time; written to {}",
            simulated / wall,
            out.display()
        );
    }
    Ok(())
}

fn fit_servo(config: &Path, delays: &[f64], deadbands: &[f64], out: Option<PathBuf>) -> Result<()> {
    use twinfault_twin::ServoConfig;
    // The twin's own limits, checked here to name the flag.
    for (flag, grid, hi, unit) in [
        ("--delays", delays, ServoConfig::MAX_DELAY_S, "s"),
        (
            "--deadbands",
            deadbands,
            ServoConfig::MAX_DEADBAND_DEG,
            "degrees",
        ),
    ] {
        if let Some(v) = grid.iter().find(|v| !(0.0..=hi).contains(*v)) {
            bail!("{flag}: {v} is outside [0, {hi}] {unit}");
        }
    }
    let exp = ExperimentConfig::load(config)?;
    let Some(real) = exp.config.real.as_ref() else {
        bail!(
            "{}: has no [real] section naming the recordings",
            config.display()
        );
    };
    let out = out
        .unwrap_or_else(|| PathBuf::from("results").join(format!("{}-servo-fit", exp.config.name)));
    let recordings = twinfault_experiments::datasets::import_recordings(&exp, real.glitches[0])?
        .expect("checked above");
    let fit = twinfault_experiments::servo_fit::fit_servo(
        &exp,
        &recordings.trajectories,
        delays,
        deadbands,
    )?;
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    twinfault_data::write_file_atomic(&out.join("servo_fit.csv"), fit.to_csv().as_bytes())?;
    twinfault_experiments::results::write_json(&out.join("servo_fit.json"), &fit)?;
    println!(
        "{} held-out runs; motor-runs per motor {:?}",
        fit.runs.len(),
        fit.motor_runs
    );
    let show = |what: &str, i: usize| {
        let r = &fit.rows[i];
        println!(
            "{what}: delay {} s, deadband {} deg: per motor {:?} deg, all {:.4} deg",
            r.delay_s,
            r.deadband_deg,
            r.motor_deg
                .iter()
                .map(|v| format!("{v:.3}"))
                .collect::<Vec<_>>(),
            r.all_deg
        );
    };
    show("best over all motors", fit.best);
    for (j, best) in fit.best_per_motor.iter().enumerate() {
        match best {
            Some(i) => show(&format!("best for motor {}", j + 1), *i),
            None => println!("motor {}: faulty in every held-out run", j + 1),
        }
    }
    println!("{}", out.join("servo_fit.csv").display());
    Ok(())
}

fn fidelity(config: &Path, out: Option<PathBuf>) -> Result<()> {
    let exp = ExperimentConfig::load(config)?;
    if exp.config.real.is_none() {
        bail!(
            "{}: has no [real] section naming the recordings",
            config.display()
        );
    }
    let out = out
        .unwrap_or_else(|| PathBuf::from("results").join(format!("{}-fidelity", exp.config.name)));
    let policy = exp
        .config
        .real
        .as_ref()
        .map_or(GlitchPolicy::Drop, |r| r.glitches[0]);
    let real = twinfault_experiments::datasets::import_real(&exp, policy)?.expect("checked above");
    let f = twinfault_experiments::fidelity::fidelity(&exp, &real);
    let traces = twinfault_experiments::results::Traces {
        fidelity: Some(f.clone()),
        ..Default::default()
    };
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    twinfault_data::write_file_atomic(&out.join("fidelity.csv"), f.to_csv().as_bytes())?;
    twinfault_experiments::results::write_json(&out.join("traces.json"), &traces)?;
    let figures = twinfault_plot::plot_results(&out)?;
    print!("{}", f.to_csv());
    for p in figures {
        println!("{}", p.display());
    }
    Ok(())
}
