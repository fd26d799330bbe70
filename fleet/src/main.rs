//! `fleet`: the launcher and experiment runner.

use anyhow::Context as _;
use clap::{Parser, Subcommand};
use fleet::experiment;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use interfaces::config::{Method, Scenario};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

#[derive(Parser, Debug)]
#[command(
    name = "fleet",
    version,
    about = "Run the paper's experiment in a lockstep simulation and compare the methods of Table I"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run the selected methods on a scenario (offline design first), print the Table II
    /// comparison, write <OUT>/results.json and the figures of Section IV as SVG files.
    Experiment {
        /// Scenario file (TOML), e.g. scenarios/paper.toml.
        scenario: PathBuf,
        /// Output directory (created if missing).
        #[arg(long, default_value = "out/experiment")]
        out: PathBuf,
        /// Comma-separated methods (ADRFC, CM1..CM6); default: the scenario's `experiment.methods`.
        #[arg(long, value_delimiter = ',')]
        methods: Option<Vec<String>>,
        /// Number of steps; default: the scenario's `steps`.
        #[arg(long)]
        steps: Option<u64>,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Experiment {
            scenario,
            out,
            methods,
            steps,
            quiet,
        } => {
            let s = match Scenario::from_file(&scenario) {
                Ok(s) => s,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            };
            let methods = match parse_methods(methods, &s) {
                Ok(m) => m,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            };
            match run_experiment(&s, &scenario, &out, &methods, steps, quiet) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::from(1)
                }
            }
        }
    }
}

fn parse_methods(arg: Option<Vec<String>>, s: &Scenario) -> Result<Vec<Method>, String> {
    match arg {
        None => Ok(s.experiment.methods.clone()),
        Some(names) => names
            .iter()
            .map(|n| {
                Method::ALL
                    .into_iter()
                    .find(|m| m.name().eq_ignore_ascii_case(n.trim()))
                    .ok_or_else(|| format!("--methods: unknown method `{n}` (known: ADRFC, CM1, CM2, CM3, CM4, CM5, CM6)"))
            })
            .collect(),
    }
}

fn run_experiment(
    s: &Scenario,
    file: &Path,
    out: &Path,
    methods: &[Method],
    steps: Option<u64>,
    quiet: bool,
) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let d = controller::design::run(s).with_context(|| format!("design of {}", file.display()))?;
    if !d.all_certificates_pass() {
        anyhow::bail!(
            "the design of {} fails its certificates; run `controller design` for the report",
            file.display()
        );
    }
    let steps = steps.unwrap_or(u64::from(s.steps));
    let bar = ProgressBar::new(steps * methods.len() as u64);
    if quiet {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    bar.set_style(
        ProgressStyle::with_template("{prefix:>6} [{bar:40}] {pos}/{len} steps {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let results = experiment::run(s, &d, methods, steps, |m, _| {
        bar.set_prefix(m.name());
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    let seconds = t0.elapsed().as_secs_f64();
    print!("{}", experiment::table(&results));
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let path = out.join("results.json");
    std::fs::write(&path, serde_json::to_vec(&results)?)
        .with_context(|| format!("writing {}", path.display()))?;
    for (name, svg) in experiment::figures(&results, s) {
        let p = out.join(name);
        std::fs::write(&p, svg).with_context(|| format!("writing {}", p.display()))?;
    }
    println!(
        "{} methods x {steps} steps in {seconds:.1} s (design included); wrote {} and the figures",
        methods.len(),
        path.display()
    );
    Ok(())
}
