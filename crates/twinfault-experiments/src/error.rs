//! Errors of the experiment runner.

use std::path::PathBuf;

/// What can go wrong while loading a configuration or running an experiment.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExperimentError {
    /// A file could not be read or written.
    #[error("{path}: {action}")]
    Io {
        /// The path.
        path: PathBuf,
        /// What was being done.
        action: &'static str,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The TOML does not parse or has unknown or mistyped keys (the source names line and key).
    #[error("{path}: invalid experiment configuration{hint}")]
    Parse {
        /// The configuration file.
        path: PathBuf,
        /// For a misspelt key, ` (did you mean `…`?)` with the closest allowed key; else empty.
        hint: String,
        /// The TOML error, with line, column and key.
        #[source]
        source: Box<toml::de::Error>,
    },
    /// A value is out of range or inconsistent with another.
    #[error("{path}: `{key}`: {problem}")]
    Invalid {
        /// The configuration file.
        path: PathBuf,
        /// The dotted key.
        key: String,
        /// What is wrong and what is allowed.
        problem: String,
    },
    /// The `[robot]` section names a URDF or joints that do not load.
    #[error("{path}: `robot`: the robot described by this section does not load")]
    RobotSection {
        /// The configuration file.
        path: PathBuf,
        /// The URDF's error (which names the URDF, the element and what was expected).
        #[source]
        source: Box<twinfault_robot::RobotError>,
    },
    /// A learning or filter section has an invalid value (the source names the field).
    #[error("{path}: `[{section}]`: invalid value")]
    Section {
        /// The configuration file.
        path: PathBuf,
        /// The TOML section.
        section: &'static str,
        /// The section's own validation error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// Loading the robot failed.
    #[error(transparent)]
    Robot(Box<twinfault_robot::RobotError>),
    /// Reading, writing or importing data failed.
    #[error(transparent)]
    Data(Box<twinfault_data::DataError>),
    /// Training or loading a learned model failed.
    #[error(transparent)]
    Learn(Box<twinfault_learn::LearnError>),
    /// The filter bank failed.
    #[error(transparent)]
    Filter(Box<twinfault_filter::FilterError>),
    /// A results or model file is not what this version writes.
    #[error("{path}: {problem}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// A results file could not be read or written.
    #[error(transparent)]
    Results(#[from] twinfault_results::ResultsError),
    /// `collect` needs a stage that no shard has computed.
    #[error("{what}: not computed yet (no complete {dir}); {hint}")]
    NotComputed {
        /// The work unit and stage (`sweep point noise_0.50mm: evaluate`).
        what: String,
        /// The cache folder that is missing.
        dir: PathBuf,
        /// What to run first.
        hint: String,
    },
    /// A command's option is out of range (`fit-servo --delays`, `bench-bank --trajectories`).
    #[error("{option}: {problem}")]
    Option {
        /// The option as given (`--delays`, `--trajectories 0`).
        option: String,
        /// What is wrong and what is allowed.
        problem: String,
    },
    /// The configuration has no `[real]` section, which the command needs.
    #[error("{path}: has no [real] section {purpose}")]
    NoRealSection {
        /// The configuration file.
        path: PathBuf,
        /// What the section was needed for (`naming the recordings`).
        purpose: &'static str,
    },
    /// The command needs the models of a finished `run` of the configuration.
    #[error("run `twinfault run {config}` first")]
    NotRun {
        /// The configuration file.
        config: PathBuf,
        /// Why the models did not load.
        #[source]
        source: Box<ExperimentError>,
    },
    /// A thread pool (the one-core pool the benchmarks time on) did not start.
    #[error(transparent)]
    ThreadPool(#[from] rayon::ThreadPoolBuildError),
    /// JSON (de)serialization of results or models failed.
    #[error("{path}: invalid JSON")]
    Json {
        /// The file.
        path: PathBuf,
        /// The JSON error (line and column).
        #[source]
        source: serde_json::Error,
    },
}

impl ExperimentError {
    pub(crate) fn io(
        path: impl Into<PathBuf>,
        action: &'static str,
        source: std::io::Error,
    ) -> Self {
        ExperimentError::Io {
            path: path.into(),
            action,
            source,
        }
    }

    pub(crate) fn invalid(
        path: &std::path::Path,
        key: impl Into<String>,
        problem: impl Into<String>,
    ) -> Self {
        ExperimentError::Invalid {
            path: path.to_path_buf(),
            key: key.into(),
            problem: problem.into(),
        }
    }
}

macro_rules! boxed_from {
    ($($variant:ident: $ty:ty),*) => {$(
        impl From<$ty> for ExperimentError {
            fn from(e: $ty) -> Self {
                ExperimentError::$variant(Box::new(e))
            }
        }
    )*};
}

boxed_from!(
    Robot: twinfault_robot::RobotError,
    Data: twinfault_data::DataError,
    Learn: twinfault_learn::LearnError,
    Filter: twinfault_filter::FilterError
);
