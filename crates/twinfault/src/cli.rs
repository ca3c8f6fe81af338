//! The command line's arguments: what each subcommand accepts, with its defaults.

use std::path::PathBuf;

use clap::{Parser, Subcommand, ValueEnum};
use twinfault_data::GlitchPolicy;
use twinfault_experiments::diagnose::BankChoice;
use twinfault_experiments::{Shard, Stage};

/// Model-based failure diagnosis of robot arms: a digital failure twin (rapier), an LSTM
/// surrogate (burn) and a bank of extended Kalman filters, with the paper's experiment on the
/// Hiwonder ArmPi FPV and its real recordings.
#[derive(Parser)]
#[command(name = "twinfault", version, about, long_about = None)]
pub(crate) struct Cli {
    #[command(subcommand)]
    pub(crate) command: Command,
    /// Worker threads for the banks, the twin and the networks' tensor kernels (default: one per
    /// core). The surrogate's training threads are `surrogate.train_threads` in the
    /// configuration, since the trained model depends on them.
    #[arg(long, global = true, value_name = "N")]
    pub(crate) threads: Option<usize>,
    /// How progress lines on stderr are written: `text`, or `json` (one JSON object per line:
    /// `event`, `message`, `unix_s` and the event's fields) for batch logs.
    #[arg(long, global = true, value_enum, default_value_t = LogArg::Text)]
    pub(crate) log_format: LogArg,
}

/// `--log-format`.
#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum LogArg {
    Text,
    Json,
}

/// `diagnose --bank`.
#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum BankArg {
    Standard,
    Augmented,
}

/// Where `run` and `collect` keep their outputs.
#[derive(clap::Args)]
pub(crate) struct RunDirs {
    /// Where `NAME/` results are written.
    #[arg(long, default_value = "results")]
    pub(crate) results_dir: PathBuf,
    /// Where caches and trained models are kept (`NAME/models/` for `diagnose`); shards of one
    /// run share it.
    #[arg(long, default_value = "runs")]
    pub(crate) runs_dir: PathBuf,
    /// No progress bars or summary.
    #[arg(short, long)]
    pub(crate) quiet: bool,
}

#[derive(Subcommand)]
pub(crate) enum Command {
    /// Run an experiment end to end: generate → import → train → calibrate → evaluate → figures.
    Run {
        /// The experiment configuration.
        #[arg(default_value = "experiments/paper.toml")]
        config: PathBuf,
        /// Redo a stage (and the ones after it) even if cached: generate, import, surrogate,
        /// classifier, calibrate, evaluate. May be repeated.
        #[arg(long, value_name = "STAGE")]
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
        /// The experiment whose `[robot]` (URDF, joints, end effector) and `[real]` recording
        /// layout are used; its paths resolve against its own folder [default:
        /// experiments/paper.toml, under the working directory, else under the source tree this
        /// binary was built from].
        #[arg(long)]
        config: Option<PathBuf>,
        /// A URDF to use instead of the configuration's, with the configuration's joints
        /// [default: the configuration's `robot.urdf`].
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
        /// The bank: `augmented` (stuck angle as a filter state, no onset estimate; about 3x
        /// faster; the default when the models have it) or `standard` (the paper's: stuck
        /// observers holding the last command from an onset estimate). Which is more accurate
        /// depends on the experiment: the README's results table has both.
        #[arg(long, value_enum)]
        bank: Option<BankArg>,
        /// Trace the observers of these trajectories (ids, comma-separated): every observer's
        /// one-step prediction against the observed end effector, step by step, saved as
        /// `traces.json` in `--trace-dir` with one figure per trajectory in its `figures/`.
        #[arg(long, value_delimiter = ',', requires = "trace_dir")]
        trace: Vec<u32>,
        /// The folder for `--trace`'s traces and figures.
        #[arg(long, requires = "trace")]
        trace_dir: Option<PathBuf>,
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
    /// Pool the folds of a cross-fitted experiment (each tested on its own `real.fold`) into one
    /// out-of-fold result: summed counts, confusion matrices and Wilson intervals.
    Pool {
        /// The folds' results directories, e.g. `results/nine_class_fold0 results/nine_class_fold1`.
        #[arg(required = true, num_args = 2..)]
        folds: Vec<PathBuf>,
        /// Where `pooled.json` and `report.md` are written.
        #[arg(long)]
        out: PathBuf,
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
    /// test on (e.g. paper.toml's labels 5-8, or the other folds of a `real.fold`), by
    /// replaying their commands in the twin: by the tracking error, by the ends of moves, and
    /// the steady-state error's magnitude where such runs are held out; also measures how often
    /// and how late those runs carry out a movement after its logged time.
    FitServo {
        /// The experiment configuration (its `[real]` section names the recordings, the tested
        /// labels and fold; only the other runs are used).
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

impl From<BankArg> for BankChoice {
    fn from(bank: BankArg) -> BankChoice {
        match bank {
            BankArg::Standard => BankChoice::Standard,
            BankArg::Augmented => BankChoice::Augmented,
        }
    }
}
