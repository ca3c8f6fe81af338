//! Robot description for twinfault: a URDF (read with `urdf-rs`) reduced to a validated serial
//! chain of actuated revolute joints with composite rigid bodies, its forward kinematics, and the
//! servo-unit encoding of its motors.
//!
//! ```
//! use twinfault_robot::{ChainSpec, RobotModel};
//! let urdf = r#"<robot name="r">
//!   <link name="base"/>
//!   <link name="arm"><inertial><mass value="0.1"/>
//!     <inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial></link>
//!   <link name="tip"/>
//!   <joint name="j1" type="revolute"><parent link="base"/><child link="arm"/>
//!     <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
//!   <joint name="tool" type="fixed"><parent link="arm"/><child link="tip"/>
//!     <origin xyz="0.2 0 0"/></joint>
//! </robot>"#;
//! let spec = ChainSpec { actuated: vec!["j1".into()], end_effector: "tip".into() };
//! let robot = RobotModel::from_urdf_str(urdf, "r.urdf".as_ref(), &spec)?;
//! let p = robot.end_effector(&[std::f64::consts::FRAC_PI_2]);
//! assert!((p.y - 0.2).abs() < 1e-12);
//! # Ok::<(), twinfault_robot::RobotError>(())
//! ```
#![warn(missing_docs)]

mod error;
mod model;
mod servo;
mod xml_depth;

pub use error::RobotError;
pub use model::{ActuatedJoint, Body, ChainSpec, RobotModel};
pub use servo::ServoEncoding;
