//! The benchmarks of the stack. Timing lives here, never in test assertions: each function runs
//! a workload and returns what it measured for the `fleet bench*` commands to print.

pub mod bench;
pub mod bench_estop;
pub mod bench_live;
pub mod bench_robust;
pub mod bench_scale;
pub mod fuzz_bench;
pub mod live_runs;
