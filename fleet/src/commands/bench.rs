//! The benchmarks' commands.

use crate::load;
use anyhow::Context as _;
use interfaces::config::{Method, Scenario};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use benches::bench::cell;
use benches::live_runs;

#[derive(clap::Subcommand, Debug)]
pub enum Command {
    /// Benchmark the online controller on a scenario: one IDMPC solve in each conic form on the
    /// problems ADRFC solves, one robot's control step, and the whole experiment of every method.
    /// Prints a table and writes the numbers as JSON to <OUT> if given.
    Bench {
        scenario: PathBuf,
        /// Solves of every recorded problem per form.
        #[arg(long, default_value_t = 20)]
        repeats: usize,
        /// Write the report as JSON here.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Benchmark the live stack: a real-time `fleet up` (4 controller processes at 1/Ts for the
    /// scenario's steps) measured from its recording (pose-to-command and Nash-round latency,
    /// rounds per step, late plans and steps), then a stepped `fleet up` timed against the
    /// lockstep world. Prints a table; writes JSON to --json if given.
    BenchLive {
        scenario: PathBuf,
        /// Steps of each run; default: the scenario's.
        #[arg(long)]
        steps: Option<u64>,
        /// Output directory of the two runs.
        #[arg(long, default_value = "out/bench-live")]
        out: PathBuf,
        /// Write the report as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        #[command(flatten)]
        net: interfaces::cli::NetArgs,
    },
    /// Robustness in real time: for each pose delay (a `[faults]` rule on the camera's poses),
    /// --runs real-time `fleet up` runs of the scenario, each judged by the report's convergence
    /// rule; prints the share that converge and the median and worst convergence step, writes
    /// <OUT>/robust.md and <OUT>/robust.json. (The lockstep half: `fleet sweep --monte-carlo`.)
    BenchRobust {
        scenario: PathBuf,
        #[arg(long, default_value_t = 20)]
        runs: usize,
        /// Pose delays (s), comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "0,0.01,0.02,0.04")]
        delays: Vec<f64>,
        /// Steps of each run; default: the scenario's.
        #[arg(long)]
        steps: Option<u64>,
        #[arg(long, default_value = "out/bench-robust")]
        out: PathBuf,
        #[command(flatten)]
        net: interfaces::cli::NetArgs,
    },
    /// Benchmark the e-stop: simulated Kobuki firmwares on pseudo-terminals behind real
    /// bridges, commands at 20 Hz; per repetition arm, wait until every base moves, e-stop, and
    /// time until every base's odometry shows zero speed: half the repetitions from this
    /// process's open session (from the order), half by running `fleet estop` (from its start). Prints each repetition and p50/max; writes JSON to --json if given.
    BenchEstop {
        /// Bases.
        #[arg(long, default_value_t = 4)]
        robots: u16,
        /// E-stops (half of them through `fleet estop` processes).
        #[arg(long, default_value_t = 20)]
        repetitions: usize,
        /// Folder of the device links and logs.
        #[arg(long, default_value = "out/bench-estop")]
        out: PathBuf,
        #[arg(long)]
        json: Option<PathBuf>,
        #[command(flatten)]
        net: interfaces::cli::NetArgs,
    },
    /// The cost against the formation's size: generated circle scenarios (`fleet scenario
    /// circle`) of each size and topology are designed and run (one method, one thread and
    /// then --threads threads); prints the table (design time, per-robot step mean and p99,
    /// Nash rounds, wall times, whether the runs are identical and converged) and the fitted
    /// growth exponents, and writes <OUT>/scale.md and <OUT>/results.json.
    BenchScale {
        /// Formation sizes.
        #[arg(long, value_delimiter = ',', default_value = "4,8,16,32,64,128")]
        robots: Vec<usize>,
        /// Topologies.
        #[arg(long, value_enum, value_delimiter = ',', default_value = "line,ring")]
        topologies: Vec<lab::generate::Topology>,
        /// Steps per run (the wall times are those of the first 600; convergence needs 1200:
        /// 600 steps below the threshold after the convergence step).
        #[arg(long, default_value_t = 1200)]
        steps: u64,
        /// Method of Table I.
        #[arg(long, value_enum, ignore_case = true, default_value = "ADRFC")]
        method: Method,
        /// Threads of the parallel run; default: every core.
        #[arg(long)]
        threads: Option<usize>,
        #[arg(long, default_value = "out/bench-scale")]
        out: PathBuf,
    },
    /// Push random and mutated inputs through every decoder of outside input (the JSON codec of
    /// each message type, the scenario and design readers, MCAP reading, the Kobuki stream and
    /// sub-payloads, the bridge's command checks, the MAVLink gateway) and report throughput,
    /// and panics and broken invariants (exit status 1 if there is any). Runs the decoders on
    /// two threads.
    FuzzBench {
        /// Inputs per decoder.
        #[arg(long, default_value_t = 10_000_000)]
        inputs: u64,
        /// Only decoders whose name contains this.
        #[arg(long)]
        only: Option<String>,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The scenario whose design the design reader gets.
        #[arg(long, default_value = "scenarios/paper.toml")]
        scenario: PathBuf,
        /// Threads (decoders are shared out between them).
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// Write the rows as JSON here.
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

impl Command {
    /// The command's name, as typed.
    pub fn name(&self) -> &'static str {
        match self {
            Command::Bench { .. } => "bench",
            Command::BenchLive { .. } => "bench-live",
            Command::BenchRobust { .. } => "bench-robust",
            Command::BenchEstop { .. } => "bench-estop",
            Command::BenchScale { .. } => "bench-scale",
            Command::FuzzBench { .. } => "fuzz-bench",
        }
    }
}

pub fn run(command: Command) -> ExitCode {
    match command {
        Command::Bench {
            scenario,
            repeats,
            out,
        } => {
            let s = match load(&scenario) {
                Ok(s) => s,
                Err(code) => return code,
            };
            match bench(&s, &scenario, repeats, out.as_deref()) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    tracing::error!("{e:#}");
                    ExitCode::from(1)
                }
            }
        }
        Command::BenchLive {
            scenario,
            steps,
            out,
            json,
            net,
        } => {
            let s = match load(&scenario) {
                Ok(s) => s,
                Err(code) => return code,
            };
            match bench_live(&s, &scenario, steps, &out, json.as_deref(), net) {
                Ok(true) => ExitCode::SUCCESS,
                Ok(false) => ExitCode::from(1),
                Err(e) => {
                    tracing::error!("{e:#}");
                    ExitCode::from(1)
                }
            }
        }
        Command::BenchRobust {
            scenario,
            runs,
            delays,
            steps,
            out,
            net,
        } => match node::stop_flag()
            .map_err(anyhow::Error::from)
            .and_then(|stop| {
                let table = live_runs::robust(&scenario, runs, &delays, steps, &out, net, &stop)?;
                node::out!("{table}");
                Ok(())
            }) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                tracing::error!("{e:#}");
                ExitCode::from(1)
            }
        },
        Command::BenchEstop {
            robots,
            repetitions,
            out,
            json,
            net,
        } => {
            if robots == 0 || repetitions == 0 {
                tracing::error!("--robots and --repetitions must be at least 1");
                return ExitCode::from(2);
            }
            match benches::bench_estop::run(robots, repetitions, &out, &net) {
                Ok(r) => {
                    node::outln!(
                        "e-stop to every base at zero speed ({} bases): from an open session's order p50 {} ms, max {} ms ({} e-stops); from starting `fleet estop` p50 {} ms, max {} ms ({} e-stops)",
                        r.robots,
                        ms(r.p50),
                        ms(r.max),
                        r.all_stopped.len(),
                        ms(r.cli_p50),
                        ms(r.cli_max),
                        r.cli_stopped.len()
                    );
                    if let Some(p) = json {
                        if let Err(e) =
                            std::fs::write(&p, serde_json::to_vec_pretty(&r).unwrap_or_default())
                        {
                            tracing::error!("writing {}: {e}", p.display());
                            return ExitCode::from(2);
                        }
                    }
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    tracing::error!("{e}");
                    ExitCode::from(1)
                }
            }
        }
        Command::BenchScale {
            robots,
            topologies,
            steps,
            method,
            threads,
            out,
        } => match bench_scale(&robots, &topologies, steps, method, threads, &out) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                tracing::error!("{e:#}");
                ExitCode::from(1)
            }
        },
        Command::FuzzBench {
            inputs,
            only,
            seed,
            scenario,
            threads,
            out,
        } => {
            let s = match load(&scenario) {
                Ok(s) => s,
                Err(code) => return code,
            };
            match fuzz_bench(&s, inputs, only.as_deref(), seed, threads, out.as_deref()) {
                Ok(true) => ExitCode::SUCCESS,
                Ok(false) => ExitCode::from(1),
                Err(e) => {
                    tracing::error!("{e:#}");
                    ExitCode::from(1)
                }
            }
        }
    }
}

pub(crate) fn bench(
    s: &Scenario,
    file: &Path,
    repeats: usize,
    out: Option<&Path>,
) -> anyhow::Result<()> {
    let d = design::run(s)
        .with_context(|| format!("design of {}", file.display()))?
        .certified(s);
    tracing::info!("benchmarking (ADRFC run, {repeats} solves per recorded problem and form, then every method)...");
    let r = benches::bench::run(s, &d, repeats)?;
    let row = |name: &str, st: &benches::bench::Stats| {
        node::outln!(
            "{name:<34} {:>7} {} {} {} {}",
            st.samples,
            cell(st.median_us, 10, 1),
            cell(st.p90_us, 10, 1),
            cell(st.mean_us, 10, 1),
            cell(st.max_us, 10, 1)
        );
    };
    node::outln!(
        "{:<34} {:>7} {:>10} {:>10} {:>10} {:>10}",
        "us",
        "n",
        "median",
        "p90",
        "mean",
        "max"
    );
    let (n_mpc, n_all) = r.problems;
    row(
        &format!("MPC-mode solve, SOCP ({n_mpc})"),
        &r.mpc_socp.as_run,
    );
    row("  Clarabel only", &r.mpc_socp.clarabel_only);
    row(
        &format!("MPC-mode solve, quadratic ({n_mpc})"),
        &r.mpc_quadratic.as_run,
    );
    row("  Clarabel only", &r.mpc_quadratic.clarabel_only);
    row(
        &format!("every solving step, SOCP ({n_all})"),
        &r.all_socp.as_run,
    );
    row("  Clarabel only", &r.all_socp.clarabel_only);
    row(
        &format!("every solving step, quad. ({n_all})"),
        &r.all_quadratic.as_run,
    );
    row("  Clarabel only", &r.all_quadratic.clarabel_only);
    row("control step, one robot (all)", &r.control_step);
    row("control step, one robot (MPC mode)", &r.control_step_mpc);
    row("control step, one robot (solving)", &r.control_step_solving);
    if let (Some(all), Some(qp)) = (&r.safety_filter, &r.safety_filter_adjusting) {
        row("safety filter, the run's commands", all);
        row("  full speed ahead, changed (QP)", qp);
    }
    let paths = |name: &str, p: &benches::bench::Paths| {
        node::outln!(
            "{name}: {} of {} without Clarabel (unconstrained {}, box {}, ellipsoid {}, \
             proved infeasible {}), {} by Clarabel",
            p.fast(),
            p.total(),
            p.unconstrained,
            p.box_constrained,
            p.ellipsoid,
            p.certificate,
            p.conic
        );
    };
    paths("MPC-mode problems", &r.paths_mpc);
    paths("every solving step's full problem", &r.paths_all);
    node::outln!(
        "the ADRFC run: {} of all {} solves (full and relaxed) by the fast path",
        r.fast_path_solves.0,
        r.fast_path_solves.1
    );
    node::outln!(
        "experiment: {} methods x {} steps in {:.2} s",
        r.experiment_methods,
        r.experiment_steps,
        r.experiment_seconds
    );
    if let Some(p) = out {
        std::fs::write(p, serde_json::to_vec_pretty(&r)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

pub(crate) fn bench_scale(
    robots: &[usize],
    topologies: &[lab::generate::Topology],
    steps: u64,
    method: Method,
    threads: Option<usize>,
    out: &Path,
) -> anyhow::Result<()> {
    let threads = threads.unwrap_or_else(lab::world::cores);
    anyhow::ensure!(threads >= 1, "--threads must be at least 1");
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    tracing::info!(
        "{} cases of {steps} steps of {}, each on 1 and {threads} threads",
        robots.len() * topologies.len(),
        method.name()
    );
    let r = benches::bench_scale::run(topologies, robots, steps, method, threads, |c| {
        tracing::info!(
            "  {} {:>3} robots: design {:.2} s, {} steps in {:.2} s on 1 thread, {:.2} s on {threads}; {}",
            c.topology,
            c.robots,
            c.design_s,
            c.steps.min(benches::bench_scale::TIMED_STEPS),
            c.wall_1_s,
            c.wall_n_s,
            c.convergence_step
                .map_or("not converged".to_owned(), |s| format!("converged at {s}"))
        )
    })?;
    let md = benches::bench_scale::markdown(&r);
    node::out!("{md}");
    let p = out.join("scale.md");
    std::fs::write(&p, &md).with_context(|| format!("writing {}", p.display()))?;
    let p = out.join("results.json");
    std::fs::write(&p, serde_json::to_vec_pretty(&r)?)
        .with_context(|| format!("writing {}", p.display()))?;
    tracing::info!(
        "wrote {} and {}",
        out.join("scale.md").display(),
        p.display()
    );
    Ok(())
}

/// Milliseconds of an optional number of seconds, `-` when there is none.
pub(crate) fn ms(s: Option<f64>) -> String {
    cell(s.map(|s| s * 1e3), 0, 1)
}

pub(crate) fn fuzz_bench(
    s: &Scenario,
    inputs: u64,
    only: Option<&str>,
    seed: u64,
    threads: usize,
    out: Option<&Path>,
) -> anyhow::Result<bool> {
    use benches::fuzz_bench::{targets, Row};
    let scratch = std::env::temp_dir().join(format!("adrfc-fuzz-{}", std::process::id()));
    let names: Vec<String> = targets(s, &scratch)?
        .into_iter()
        .map(|t| t.name)
        .filter(|n| only.is_none_or(|o| n.contains(o)))
        .collect();
    if names.is_empty() {
        anyhow::bail!("--only {}: no decoder of that name", only.unwrap_or(""));
    }
    tracing::info!(
        "{} decoders x {inputs} inputs on {threads} thread(s), seed {seed}",
        names.len()
    );
    // A caught panic is counted, not printed.
    std::panic::set_hook(Box::new(|_| {}));
    let t0 = Instant::now();
    let threads = threads.clamp(1, names.len());
    let mut rows = benches::fuzz_bench::campaign(s, &names, inputs, seed, threads, &scratch)
        .map_err(anyhow::Error::msg)?;
    let _ = std::panic::take_hook();
    rows.sort_by_key(|r| names.iter().position(|n| *n == r.name));
    let _ = std::fs::remove_dir_all(&scratch);
    node::out!("{}", benches::fuzz_bench::table(&rows));
    let bad: Vec<&Row> = rows
        .iter()
        .filter(|r| r.panics + r.violations > 0)
        .collect();
    for r in &bad {
        node::outln!(
            "{}: {} panics, {} broken invariants; first: {}",
            r.name,
            r.panics,
            r.violations,
            r.first_failure.as_deref().unwrap_or("?")
        );
    }
    node::outln!(
        "{} inputs in {:.0} s (wall), peak memory {} MB",
        rows.iter().map(|r| r.inputs).sum::<u64>(),
        t0.elapsed().as_secs_f64(),
        benches::fuzz_bench::peak_rss_kb()
            .map_or("?".into(), |k| format!("{:.0}", k as f64 / 1024.0))
    );
    if let Some(p) = out {
        std::fs::write(p, serde_json::to_vec_pretty(&rows)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(bad.is_empty())
}

/// `bench-live`: the benchmark's table on stdout, its JSON to `json`; false when a component
/// died.
fn bench_live(
    s: &Scenario,
    file: &Path,
    steps: Option<u64>,
    out: &Path,
    json: Option<&Path>,
    net: interfaces::cli::NetArgs,
) -> anyhow::Result<bool> {
    let stop = node::stop_flag()?;
    let r = live_runs::live(s, file, steps, out, net, &stop)?;
    for d in &r.dead {
        tracing::info!("{d}");
    }
    node::out!("{}", r.text());
    if let Some(p) = json {
        std::fs::write(p, serde_json::to_vec_pretty(&r)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(r.dead.is_empty())
}
