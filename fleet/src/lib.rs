//! The launcher and experiment runner: a lockstep world that runs the controllers, the plant and
//! the virtual robots on a simulated clock, the Table II metrics, and the figures of Section IV.

pub mod bench;
pub mod experiment;
pub mod metrics;
pub mod plot;
pub mod world;
