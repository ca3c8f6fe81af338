//! `twinfault import-armpi`: real ArmPi FPV recordings read into a dataset folder, with the robot
//! (URDF and chain) and the recordings' layout of an experiment configuration.

use std::fmt;
use std::path::{Path, PathBuf};

use twinfault_data::{GlitchPolicy, Summary};
use twinfault_robot::{ChainSpec, RobotModel};

use crate::config::ExperimentConfig;
use crate::error::ExperimentError;

/// The configuration `import-armpi` takes the robot and the layout from when none is named.
pub const DEFAULT_CONFIG: &str = "experiments/paper.toml";

/// How `import-armpi` is asked for.
#[derive(Debug, Clone)]
pub struct ImportOptions {
    /// The recording session (with the label folders).
    pub recordings: PathBuf,
    /// Output dataset directory.
    pub out: PathBuf,
    /// What to do with glitch readings.
    pub glitches: GlitchPolicy,
    /// The experiment whose `[robot]` (URDF, actuated joints, end effector) and `[real].layout`
    /// are used; its relative paths resolve against its own folder (default: the shipped
    /// [`DEFAULT_CONFIG`], found by [`shipped`](super::shipped)).
    pub config: Option<PathBuf>,
    /// A URDF used instead of the configuration's, with the configuration's chain (default: the
    /// configuration's `robot.urdf`).
    pub urdf: Option<PathBuf>,
}

/// What `import-armpi` wrote; prints the dataset's summary and where it went.
#[derive(Debug, Clone)]
pub struct Imported {
    /// The dataset's summary.
    pub summary: Summary,
    /// The dataset directory.
    pub out: PathBuf,
}

impl fmt::Display for Imported {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.summary)?;
        writeln!(f, "\nwritten to {}", self.out.display())
    }
}

/// Imports the recordings with the configuration's robot and layout and writes the dataset.
pub fn run(opts: &ImportOptions) -> Result<Imported, ExperimentError> {
    let config = opts
        .config
        .clone()
        .unwrap_or_else(|| super::shipped(Path::new(DEFAULT_CONFIG)));
    let exp = ExperimentConfig::load(&config)?;
    let layout = exp
        .config
        .real
        .as_ref()
        .map(|r| r.layout.clone())
        .unwrap_or_default();
    let urdf_robot;
    let robot = match &opts.urdf {
        None => &exp.robot,
        Some(urdf) => {
            let spec = ChainSpec {
                actuated: exp.config.robot.actuated.clone(),
                end_effector: exp.config.robot.end_effector.clone(),
            };
            urdf_robot = RobotModel::from_urdf_file(urdf, &spec)?;
            &urdf_robot
        }
    };
    let data = twinfault_data::import_armpi(&opts.recordings, robot, &layout, opts.glitches)?;
    data.write(&opts.out)?;
    Ok(Imported {
        summary: Summary::of(&data),
        out: opts.out.clone(),
    })
}
