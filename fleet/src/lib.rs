//! The launcher and experiment runner: a lockstep world that runs the controllers, the plant and
//! the virtual robots on a simulated clock, the Table II metrics, the figures of Section IV,
//! recordings of lockstep runs and re-simulation of recordings.

pub mod anatomy;
pub mod bench;
pub mod bench_estop;
pub mod bench_live;
pub mod bench_robust;
pub mod bench_scale;
pub mod certs;
pub mod doctor;
pub mod experiment;
pub mod fuzz_bench;
pub mod generate;
pub mod mavlink_gw;
pub mod mavlink_sign;
pub mod metrics;
pub mod ops;
pub mod plot;
pub mod record;
pub mod report;
pub mod resim;
pub mod status;
pub mod study;
pub mod sweep;
pub mod up;
pub mod world;
