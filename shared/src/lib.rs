//! The cdhrm message contract: every sample that crosses a process boundary, the
//! capacities that size them, the service names they travel under, and the arm's
//! configuration. Every other crate depends on this one and on nothing of each other's
//! wire types, so a payload is defined exactly once (iceoryx2 refuses to connect two
//! binaries whose payload types differ).

pub mod calibration;
pub mod clock;
pub mod config;
pub mod dataflow;
pub mod exit;
pub mod faults;
pub mod health;
pub mod hosts;
pub mod insertion;
pub mod lockstep;
pub mod messages;
pub mod scene;
pub mod services;
pub mod transport;

pub use config::{ArmConfig, Config, ConfigError, FieldError, JointLimits};
pub use exit::Exit;
pub use health::*;
pub use messages::*;
