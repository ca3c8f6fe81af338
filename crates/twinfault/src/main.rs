//! `twinfault`: the command line of the workbench. Parses arguments and calls the libraries.

mod cli;

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Parser;
use cli::{Cli, Command, LogArg};
use twinfault_data::{Dataset, Summary};
use twinfault_experiments::tools::{self, bench, run_report::RunReport};
use twinfault_experiments::{ExperimentConfig, RunOptions, Shard};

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
        } => {
            let generated = tools::generate::run(&tools::generate::GenerateOptions {
                config,
                set,
                out,
                shard,
                quiet,
            })?;
            if !quiet {
                print!("{generated}");
            }
            Ok(())
        }
        Command::Inspect { dir } => {
            let data = Dataset::read(&dir)?;
            print!("{}", Summary::of(&data));
            Ok(())
        }
        Command::PlotDataset { dir, out } => {
            print_paths(&twinfault_plot::plot_dataset(&dir, &out)?);
            Ok(())
        }
        Command::ImportArmpi {
            recordings,
            out,
            glitches,
            config,
            urdf,
        } => {
            let imported = tools::import::run(&tools::import::ImportOptions {
                recordings,
                out,
                glitches,
                config,
                urdf,
            })?;
            print!("{imported}");
            Ok(())
        }
        Command::Pool { folds, out } => {
            let pooled = twinfault_experiments::pool::pool(&folds)?;
            pooled.write(&out)?;
            print!("{pooled}");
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
            trace,
            trace_dir,
        } => {
            let choice = bank.map(Into::into).unwrap_or_default();
            let request = trace_dir.map(|dir| tools::diagnose::TraceRequest { ids: trace, dir });
            let diagnosed = tools::diagnose::run(&models, &dataset, choice, out, request.as_ref())?;
            print!("{diagnosed}");
            if let Some(request) = &request {
                print_paths(&twinfault_plot::plot_observer_traces(&request.dir)?);
            }
            Ok(())
        }
        Command::Fidelity { config, out } => {
            let fidelity = tools::fidelity::run(&config, out)?;
            let figures = twinfault_plot::plot_fidelity(&fidelity.out)?;
            print!("{fidelity}");
            print_paths(&figures);
            Ok(())
        }
        Command::FitServo {
            config,
            delays,
            deadbands,
            out,
        } => {
            print!(
                "{}",
                tools::servo_fit::run(&config, &delays, &deadbands, out)?
            );
            Ok(())
        }
        Command::Plot { results } => {
            print_paths(&twinfault_plot::plot_results(&results)?);
            Ok(())
        }
        Command::BenchTwin { config, per_label } => {
            let bench = bench::TwinBench::load(&config, per_label)?;
            println!("{bench}");
            print!("{}", bench.run());
            Ok(())
        }
        Command::BenchBank {
            config,
            runs_dir,
            trajectories,
            rounds,
        } => {
            let opts = bench::BankBenchOptions {
                config,
                runs_dir,
                trajectories,
                rounds,
            };
            print!("{}", bench::bench_bank(&opts)?);
            Ok(())
        }
    }
}

/// One path a line.
fn print_paths(paths: &[PathBuf]) {
    for p in paths {
        println!("{}", p.display());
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
        let report = RunReport {
            summary: &summary,
            figure_seconds: figure_s,
            figures: figures.len(),
            total_seconds: start.elapsed().as_secs_f64(),
        };
        print!("{report}");
    }
    Ok(())
}
