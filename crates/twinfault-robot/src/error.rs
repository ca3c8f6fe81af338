//! Errors of the robot description crate.

use std::path::PathBuf;

/// What can go wrong while loading or validating a robot description.
///
/// Every variant names the file (`source` is the URDF path, or `<string>` when the URDF came from
/// memory) and the element at fault, so that a user can go straight to the line to fix.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RobotError {
    /// The file could not be read.
    #[error("{path}: cannot read the URDF file")]
    Io {
        /// The URDF path.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The path is not a regular file of a size a URDF can have (a device, a directory, a FIFO).
    #[error("{path}: cannot be read as a URDF: {problem}")]
    NotAUrdfFile {
        /// The URDF path.
        path: PathBuf,
        /// What it is instead.
        problem: String,
    },
    /// The XML is not a URDF `urdf-rs` can parse.
    #[error("{path}: not a valid URDF document (broken XML or a malformed element)")]
    Parse {
        /// The URDF path.
        path: PathBuf,
        /// The parser's error, with its position where it gives one.
        #[source]
        source: urdf_rs::UrdfError,
    },
    /// Elements nest deeper than a URDF ever needs (refused before parsing, which would recurse
    /// once per level and could overflow the stack).
    #[error("{path}:{line}: elements nest more than {limit} levels deep; a URDF needs about six")]
    TooDeep {
        /// The URDF path.
        path: PathBuf,
        /// 1-based line of the first element past the limit.
        line: usize,
        /// The deepest nesting accepted.
        limit: usize,
    },
    /// A joint names a parent or child link that the file does not define.
    #[error(
        "{path}: joint `{joint}` names {role} link `{link}`, but no <link name=\"{link}\"> exists"
    )]
    MissingLink {
        /// The URDF path.
        path: PathBuf,
        /// The joint's name.
        joint: String,
        /// `parent` or `child`.
        role: &'static str,
        /// The missing link's name.
        link: String,
    },
    /// Two elements share a name.
    #[error("{path}: two <{element}> elements are named `{name}`; names must be unique")]
    DuplicateName {
        /// The URDF path.
        path: PathBuf,
        /// `link` or `joint`.
        element: &'static str,
        /// The repeated name.
        name: String,
    },
    /// The links do not form a tree (a link with two parents, a loop, or no single root).
    #[error("{path}: the links do not form a tree: {detail}")]
    NotATree {
        /// The URDF path.
        path: PathBuf,
        /// What is wrong, naming the links or joints involved.
        detail: String,
    },
    /// A joint named in the configuration does not exist in the URDF.
    #[error(
        "{path}: actuated joint `{joint}` (from the configuration) is not a <joint> of the URDF; it has {available}"
    )]
    UnknownJoint {
        /// The URDF path.
        path: PathBuf,
        /// The requested joint name.
        joint: String,
        /// The joint names that do exist.
        available: String,
    },
    /// A joint named as actuated is not a revolute (or continuous) joint.
    #[error(
        "{path}: actuated joint `{joint}` has type `{kind}`; expected `revolute` or `continuous`"
    )]
    NotRevolute {
        /// The URDF path.
        path: PathBuf,
        /// The joint's name.
        joint: String,
        /// Its URDF type.
        kind: String,
    },
    /// The end-effector link is not defined.
    #[error(
        "{path}: end-effector link `{link}` (from the configuration) is not a <link> of the URDF"
    )]
    UnknownLink {
        /// The URDF path.
        path: PathBuf,
        /// The requested link name.
        link: String,
    },
    /// An actuated joint is not on the chain from the root to the end-effector.
    #[error(
        "{path}: actuated joint `{joint}` is not on the kinematic chain from `{root}` to the end-effector `{end_effector}`"
    )]
    OffChain {
        /// The URDF path.
        path: PathBuf,
        /// The joint's name.
        joint: String,
        /// The root link.
        root: String,
        /// The end-effector link.
        end_effector: String,
    },
    /// The actuated joints are listed in another order than they appear from root to tip.
    #[error(
        "{path}: actuated joints must be listed from the root outwards; `{joint}` comes before `{previous}` on the chain"
    )]
    ChainOrder {
        /// The URDF path.
        path: PathBuf,
        /// The joint listed too late.
        joint: String,
        /// The joint listed before it.
        previous: String,
    },
    /// A mass, inertia, axis or origin value is negative, not finite or degenerate.
    #[error("{path}: <{element}> of `{owner}`: {field} = {value:?} but expected {expected}")]
    BadValue {
        /// The URDF path.
        path: PathBuf,
        /// The element (`inertial`, `axis`, `origin`, `limit`).
        element: &'static str,
        /// The link or joint that owns the element.
        owner: String,
        /// The attribute.
        field: &'static str,
        /// The offending value.
        value: f64,
        /// What would have been accepted.
        expected: &'static str,
    },
    /// A moving body of the chain has no mass, so it cannot be simulated.
    #[error(
        "{path}: the links moved by joint `{joint}` have zero total mass; the twin needs an <inertial> on at least one of them"
    )]
    MasslessBody {
        /// The URDF path.
        path: PathBuf,
        /// The actuated joint.
        joint: String,
    },
    /// No actuated joints were requested.
    #[error("{path}: the configuration names no actuated joints")]
    NoActuatedJoints {
        /// The URDF path.
        path: PathBuf,
    },
}
