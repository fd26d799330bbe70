//! `fleet`: the stack's command line. Each command group is a module of [`commands`] that parses
//! its arguments and calls the crate that does the work: the operator's tools (`ops`) and the
//! MAVLink gateway (`mavlink-gateway`) always; the live stack (`launcher`) with feature `live`;
//! the lockstep lab (`lab`) and the benchmarks (`benches`) with feature `ground` (the default,
//! which includes `live`). Built without features it is the operator's safety tool, with no
//! solver, no BLAS and no viewer in its dependency tree.

mod commands;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    name = "fleet",
    version,
    about = "Run the paper's formation control: the live stack on one machine or a LAN, the operator's tools, and (ground build) the lockstep lab that compares the methods of Table I"
)]
struct Cli {
    /// How diagnostics are written to stderr: readable lines or JSON lines for a log collector
    /// (RUST_LOG filters either).
    #[arg(long, value_enum, global = true, default_value = "text")]
    log_format: node::log::LogFormat,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    #[cfg(feature = "live")]
    #[command(flatten)]
    Live(commands::live::Command),
    #[command(flatten)]
    Ops(commands::ops::Command),
    #[command(flatten)]
    Mavlink(commands::mavlink::Command),
    #[cfg(feature = "ground")]
    #[command(flatten)]
    Lab(commands::lab::Command),
    #[cfg(feature = "ground")]
    #[command(flatten)]
    Bench(commands::bench::Command),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // The TLS handshakes a router or client refuses, with the reason, in `fleet up`'s log.
    node::log::init_with(
        &commands::log_name(&cli.command),
        cli.log_format,
        "zenoh_link_tls=warn",
    );
    match cli.command {
        #[cfg(feature = "live")]
        Command::Live(c) => commands::live::run(c),
        Command::Ops(c) => commands::ops::run(c),
        Command::Mavlink(c) => commands::mavlink::run(c),
        #[cfg(feature = "ground")]
        Command::Lab(c) => commands::lab::run(c),
        #[cfg(feature = "ground")]
        Command::Bench(c) => commands::bench::run(c),
    }
}

#[cfg(feature = "live")]
pub(crate) fn load(path: &std::path::Path) -> Result<interfaces::config::Scenario, ExitCode> {
    interfaces::config::Scenario::from_file(path).map_err(|e| {
        tracing::error!("{e}");
        ExitCode::from(2)
    })
}
