//! Trajectory datasets for twinfault: the in-memory [`Trajectory`] and [`Dataset`], the on-disk
//! format (a directory with `manifest.json` and a long-form `trajectories.parquet` that pandas or
//! polars read without our code), atomic writes, dataset summaries, and the import of real-robot
//! recordings ([`import_armpi`]).
#![warn(missing_docs)]

mod armpi;
mod atomic;
mod dataset_dir;
mod error;
pub mod log;
mod parquet_io;
mod summary;
mod trajectory;

pub use armpi::{GlitchPolicy, RecordingLayout, import_armpi};
pub use atomic::{
    StagedDir, TargetLock, abandon_staged, lock_beside, write_atomic_with, write_file_atomic,
};
pub use dataset_dir::{
    MANIFEST_FILE, PARTS_DIR, TRAJECTORIES_FILE, complete_parts, part_file_name,
};
pub use error::DataError;
pub use summary::{LabelSummary, Summary};
pub use trajectory::{
    Condition, Dataset, Manifest, RobotInfo, SCHEMA_VERSION, Source, Trajectory, label_names,
};
