//! `design`: the offline design of Algorithm 1 for a scenario, run on the ground machine; the
//! design.json it writes is what the robot-side controllers read.

use anyhow::Context as _;
use clap::Parser;
use interfaces::config::Scenario;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

/// Solve the offline design of Algorithm 1 (K, H, E_tcs, P4) for a scenario: every printed
/// problem as printed, then the corrections the scenario selects, then certificates. Prints a
/// report and writes <OUT>/design.json, which `controller run` reads. Exit code 0: design
/// accepted; 1: a certificate fails or a problem cannot be solved; 2: the scenario file is
/// invalid.
#[derive(Parser, Debug)]
#[command(name = "design", version)]
struct Cli {
    /// How diagnostics are written to stderr: readable lines or JSON lines for a log collector
    /// (RUST_LOG filters either).
    #[arg(long, value_enum, global = true, default_value = "text")]
    log_format: node::log::LogFormat,
    /// Scenario file (TOML), e.g. scenarios/paper.toml.
    scenario: PathBuf,
    /// Output directory for design.json (created if missing).
    #[arg(long, default_value = "out/design")]
    out: PathBuf,
    /// Print only the JSON path and the verdict, not the full report.
    #[arg(long)]
    quiet: bool,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    node::log::init("design", cli.log_format);
    let s = match Scenario::from_file(&cli.scenario) {
        Ok(s) => s,
        Err(e) => {
            tracing::error!("{e}");
            return ExitCode::from(2);
        }
    };
    match design(&s, &cli.scenario, &cli.out, cli.quiet) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            tracing::error!("{e:#}");
            ExitCode::from(1)
        }
    }
}

fn design(
    s: &Scenario,
    file: &std::path::Path,
    out: &std::path::Path,
    quiet: bool,
) -> anyhow::Result<bool> {
    let start = Instant::now();
    let d = design::run(s).with_context(|| format!("design of {}", file.display()))?;
    let seconds = start.elapsed().as_secs_f64();
    if !quiet {
        node::out!("{}", d.text_report());
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let path = out.join("design.json");
    let json = serde_json::to_string_pretty(&d.to_json(s, seconds))?;
    std::fs::write(&path, json).with_context(|| format!("writing {}", path.display()))?;
    node::outln!(
        "design of scenario `{}` took {seconds:.2} s (OpenBLAS kernel {}); wrote {}",
        s.name,
        d.blas_core,
        path.display()
    );
    if !d.all_certificates_pass() {
        tracing::error!("some certificates fail; see the report");
    }
    Ok(d.all_certificates_pass())
}
