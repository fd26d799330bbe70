//! `controller`: the per-robot controller service and its offline design tool.

use anyhow::Context as _;
use clap::{Parser, Subcommand};
use interfaces::config::Scenario;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Parser, Debug)]
#[command(
    name = "controller",
    version,
    about = "ADRFC controller: offline design (Algorithm 1, step 2) and, later, the online controller service"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Solve the offline design of Algorithm 1 (K, H, E_tcs, P4) for a scenario: every printed
    /// problem as printed, then the corrections the scenario selects, then certificates. Prints
    /// a report and writes <OUT>/design.json. Exit code 0: design accepted; 1: a certificate
    /// fails or a problem cannot be solved; 2: the scenario file is invalid.
    Design {
        /// Scenario file (TOML), e.g. scenarios/paper.toml.
        scenario: PathBuf,
        /// Output directory for design.json (created if missing).
        #[arg(long, default_value = "out/design")]
        out: PathBuf,
        /// Print only the JSON path and the verdict, not the full report.
        #[arg(long)]
        quiet: bool,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Design {
            scenario,
            out,
            quiet,
        } => {
            let s = match Scenario::from_file(&scenario) {
                Ok(s) => s,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            };
            match design(&s, &scenario, &out, quiet) {
                Ok(true) => ExitCode::SUCCESS,
                Ok(false) => ExitCode::from(1),
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::from(1)
                }
            }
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
    let d = controller::design::run(s).with_context(|| format!("design of {}", file.display()))?;
    let seconds = start.elapsed().as_secs_f64();
    if !quiet {
        print!("{}", d.text_report());
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let path = out.join("design.json");
    let json = serde_json::to_string_pretty(&d.to_json(&s.name, seconds))?;
    std::fs::write(&path, json).with_context(|| format!("writing {}", path.display()))?;
    println!(
        "design of scenario `{}` took {seconds:.2} s (OpenBLAS kernel {}); wrote {}",
        s.name,
        d.blas_core,
        path.display()
    );
    if !d.all_certificates_pass() {
        eprintln!("error: some certificates fail; see the report");
    }
    Ok(d.all_certificates_pass())
}
