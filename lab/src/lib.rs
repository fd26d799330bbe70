//! The lockstep lab: a world that runs the controllers, the plant and the virtual robots on a
//! simulated clock, the Table II metrics, the experiments and figures of Section IV, the studies
//! (Monte Carlo, sensitivity grids, fault sweeps), the scenario generator, recordings of lockstep
//! runs and re-simulation of recordings. No network, no processes: everything here is a function
//! of a scenario and a design.

pub mod anatomy;
pub mod experiment;
pub mod faults;
pub mod generate;
pub mod metrics;
pub mod plot;
pub mod record;
pub mod report;
pub mod resim;
pub mod study;
pub mod world;
