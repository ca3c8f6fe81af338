//! The digital failure twin: a rapier3d multibody (reduced coordinates) built from a
//! [`twinfault_robot::RobotModel`], one position servo per actuated joint, the research group's
//! command generator, injected faults (physically stuck motor, post-hoc freeze, steady-state
//! error), servo quantization, sensor noise and per-trajectory randomization.
//!
//! This is the only crate that sees rapier; everything it returns is plain `f64` data.
#![warn(missing_docs)]

mod commands;
mod config;
mod error;
mod generate;
pub mod sensor;
mod sim;

pub use commands::{delayed_execution, generate_commands, missed_movements, start_pose};
pub use config::{
    CommandConfig, FaultConfig, NoiseConfig, Onset, RandomizationConfig, ServoConfig,
    StuckMechanism, TwinConfig,
};
pub use error::TwinError;
pub use generate::{
    TrajectorySpec, plan, randomized_params, replay, simulate, simulate_all, spread_servo_timing,
    trajectory_seed,
};
pub use sim::{ArmSim, JointState, ServoMemory, SimParams};
