//! The contract of the stack: messages, key expressions, codec, scenario configuration, ids and
//! stamps. This crate does no I/O except reading a configuration file (or a certificate) on request.

pub mod angle;
pub mod body;
pub mod cli;
pub mod clock;
pub mod codec;
pub mod config;
pub mod expr;
pub mod faults;
pub mod fuzz;
pub mod ids;
pub mod keys;
pub mod launch;
pub mod manifest;
pub mod msg;
pub mod net;
pub mod orders;
pub mod rng;
pub mod telemetry;

pub use ids::{Component, Header, RobotId, Sender, Stamp};
