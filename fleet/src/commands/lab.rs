//! The lockstep lab's commands: experiment, report, studies, fault sweeps, re-simulation, anatomy, generated scenarios.

use crate::load;
use anyhow::Context as _;
use interfaces::config::{Method, Scenario};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use lab::experiment;
use lab::study::Study;

#[derive(clap::Subcommand, Debug)]
pub enum Command {
    /// Run the selected methods on a scenario (offline design first), print the Table II
    /// comparison, write <OUT>/results.json and the figures of Section IV as SVG files.
    Experiment {
        /// Scenario file (TOML), e.g. scenarios/paper.toml.
        scenario: PathBuf,
        /// Output directory (created if missing).
        #[arg(long, default_value = "out/experiment")]
        out: PathBuf,
        /// Comma-separated methods (ADRFC, CM1..CM6); default: the scenario's `experiment.methods`.
        #[arg(long, value_enum, ignore_case = true, value_delimiter = ',')]
        methods: Option<Vec<Method>>,
        /// Number of steps; default: the scenario's `steps`.
        #[arg(long)]
        steps: Option<u64>,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        /// Also record each method's run as the live stack would: <OUT>/<METHOD>.mcap (with the
        /// step traces `fleet resim` replays) and <OUT>/<METHOD>.rrd for the Rerun viewer.
        #[arg(long)]
        record: bool,
        /// With --record: no .rrd files.
        #[arg(long, requires = "record")]
        no_rrd: bool,
    },
    /// Table II of a recording, live (`fleet up`) or lockstep (`fleet experiment --record`),
    /// rebuilt from its step traces by the same code as `fleet experiment`.
    Report {
        /// The .mcap recording.
        file: PathBuf,
        /// Scenario (TOML) instead of the one in the recording's metadata.
        #[arg(long)]
        scenario: Option<PathBuf>,
        /// Write the metrics and series as JSON here.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Studies over many lockstep runs, on a pool of threads. With `--set PATH=V1,V2,...`
    /// (repeatable): a sensitivity grid, every combination of the values, each design made
    /// once; writes <OUT>/sensitivity.md, <OUT>/results.json and one
    /// <OUT>/sensitivity_<metric>.svg per metric. With `--monte-carlo N`: N seeded draws of
    /// the robots' start offsets (and, with --vary-disturbances, of the disturbances'
    /// amplitudes and phases); writes <OUT>/monte_carlo.md (per method the share of draws that
    /// converge and the median and quartiles of each metric, and paired differences of
    /// --pair), <OUT>/results.json and <OUT>/monte_carlo.svg. Every method of the scenario's
    /// [experiment] unless --methods.
    Sweep(Box<SweepArgs>),
    /// The robustness table: the scenario's lockstep run with plan loss 0/10/20/40 % crossed
    /// with plan delay 0/1/2 Ts, and with pose loss (camera dropout) 0/10/20/40 %, for ADRFC and
    /// CM4 (each case adds one link rule to the scenario's own [faults], seeded by it). Prints
    /// the tables as Markdown and writes <OUT>/table.md, <OUT>/results.json and
    /// <OUT>/sweep.svg.
    SweepFaults {
        /// Scenario file (TOML), e.g. scenarios/paper.toml.
        scenario: PathBuf,
        #[arg(long, default_value = "out/sweep-faults")]
        out: PathBuf,
        /// Comma-separated methods (default: ADRFC,CM4).
        #[arg(long, value_enum, ignore_case = true, value_delimiter = ',')]
        methods: Option<Vec<Method>>,
        /// Number of steps; default: the scenario's `steps`.
        #[arg(long)]
        steps: Option<u64>,
        /// No progress lines.
        #[arg(long)]
        quiet: bool,
    },
    /// Re-simulate a recording: feed each controller step's recorded inputs to fresh controllers
    /// and report the first step and field where the outputs differ (none for a lockstep
    /// recording made by this version). With --scenario, "what if": the controllers are built
    /// from that scenario instead of the recorded one (open loop: the recorded inputs are
    /// replayed whatever the new outputs). Exit status 3 when outputs differ.
    Resim {
        /// The .mcap recording (e.g. out/experiment/ADRFC.mcap).
        file: PathBuf,
        /// Scenario (TOML) to build the controllers from instead of the recording's.
        #[arg(long)]
        scenario: Option<PathBuf>,
        /// Method of Table I, if the recording does not name one.
        #[arg(long, value_enum, ignore_case = true)]
        method: Option<Method>,
        /// Write the report as JSON here.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Take a lockstep run apart, step by step and robot by robot: the mode, the terminal level
    /// x'P3x of phi_hat(k) and of the plan's phi_hat(k+P|k), the bounds of U the plan holds, the
    /// first input planned and applied, the speed asked and given, f_hat. Writes
    /// <OUT>/anatomy.csv, <OUT>/summary.md and <OUT>/anatomy.svg (the robot with the most
    /// fallback steps beside the one with the fewest). With --draw: the Monte Carlo draw of
    /// `fleet sweep --monte-carlo` (same --seed and ranges).
    Anatomy {
        scenario: PathBuf,
        #[arg(long, value_enum, ignore_case = true, default_value = "ADRFC")]
        method: Method,
        /// The Monte Carlo draw to run instead of the scenario's own start.
        #[arg(long)]
        draw: Option<u64>,
        /// Seed of the draws (default: the scenario's seed).
        #[arg(long)]
        seed: Option<u64>,
        #[arg(long)]
        vary_disturbances: bool,
        /// Steps; default the scenario's.
        #[arg(long)]
        steps: Option<u64>,
        #[arg(long, default_value = "out/anatomy")]
        out: PathBuf,
        /// A second scenario (the same draw): the figure shows the first run's robot with the
        /// most fallback steps in both runs, and summary.md has both tables.
        #[arg(long)]
        against: Option<PathBuf>,
    },
    /// Generate a scenario and print it as TOML (`fleet scenario circle --robots 16 > c16.toml`).
    #[command(subcommand)]
    Scenario(ScenarioKind),
}

impl Command {
    /// The command's name, as typed.
    pub fn name(&self) -> &'static str {
        match self {
            Command::Experiment { .. } => "experiment",
            Command::Report { .. } => "report",
            Command::Sweep { .. } => "sweep",
            Command::SweepFaults { .. } => "sweep-faults",
            Command::Resim { .. } => "resim",
            Command::Anatomy { .. } => "anatomy",
            Command::Scenario { .. } => "scenario",
        }
    }
}

/// `fleet sweep`'s options.
#[derive(clap::Args, Debug)]
pub struct SweepArgs {
    /// Scenario file (TOML), e.g. scenarios/paper.toml.
    scenario: PathBuf,
    /// A grid axis: a dotted scenario field and its values, e.g.
    /// design.corrections.terminal_set_f_hat_margin=0,0.1,0.2,0.3 or
    /// online.eso_bandwidth=2,5,10.
    #[arg(long = "set", value_name = "PATH=V1,V2,...")]
    set: Vec<String>,
    /// Monte Carlo draws instead of a grid.
    #[arg(long, value_name = "N")]
    monte_carlo: Option<u64>,
    /// Also draw disturbance amplitudes (scaled by 1 +- --amplitude-range) and sinusoid
    /// phases (uniform in [0, 2 pi)).
    #[arg(long)]
    vary_disturbances: bool,
    /// Start offsets dx, dy uniform in +-this (m).
    #[arg(long, default_value_t = 0.4)]
    position_range: f64,
    /// Start heading offsets uniform in +-this (rad).
    #[arg(long, default_value_t = 0.4)]
    heading_range: f64,
    /// Relative amplitude range for --vary-disturbances.
    #[arg(long, default_value_t = 0.25)]
    amplitude_range: f64,
    /// Seed of the draws (default: the scenario's seed).
    #[arg(long)]
    seed: Option<u64>,
    /// The two methods whose paired differences (first minus second) are reported.
    #[arg(
        long,
        value_enum,
        ignore_case = true,
        value_delimiter = ',',
        default_value = "ADRFC,CM4"
    )]
    pair: Vec<Method>,
    /// Comma-separated methods (default: the scenario's [experiment] methods).
    #[arg(long, value_enum, ignore_case = true, value_delimiter = ',')]
    methods: Option<Vec<Method>>,
    /// Number of steps; default: the scenario's `steps`.
    #[arg(long)]
    steps: Option<u64>,
    /// Threads for the runs (default: every core).
    #[arg(long)]
    threads: Option<usize>,
    #[arg(long, default_value = "out/sweep")]
    out: PathBuf,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

pub fn run(command: Command) -> ExitCode {
    match command {
        Command::Experiment {
            scenario,
            out,
            methods,
            steps,
            quiet,
            record,
            no_rrd,
        } => {
            let s = match load(&scenario) {
                Ok(s) => s,
                Err(code) => return code,
            };
            let methods = methods_or_scenarios(methods, &s);
            let rec = record.then_some(!no_rrd);
            match run_experiment(&s, &scenario, &out, &methods, steps, quiet, rec) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    tracing::error!("{e:#}");
                    ExitCode::from(1)
                }
            }
        }
        Command::Report {
            file,
            scenario,
            out,
        } => match report(&file, scenario.as_deref(), out.as_deref()) {
            Ok(code) => code,
            Err(e) => {
                tracing::error!("{e:#}");
                ExitCode::from(2)
            }
        },
        Command::Sweep(a) => sweep(*a),
        Command::SweepFaults {
            scenario,
            out,
            methods,
            steps,
            quiet,
        } => {
            let s = match load(&scenario) {
                Ok(s) => s,
                Err(code) => return code,
            };
            let methods = methods.unwrap_or_else(|| vec![Method::Adrfc, Method::Cm4]);
            match run_sweep(&s, &scenario, &out, methods, steps, quiet) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    tracing::error!("{e:#}");
                    ExitCode::from(1)
                }
            }
        }
        Command::Resim {
            file,
            scenario,
            method,
            out,
        } => match resim(&file, scenario.as_deref(), method, out.as_deref()) {
            Ok(code) => code,
            Err(e) => {
                tracing::error!("{e:#}");
                ExitCode::from(1)
            }
        },
        Command::Anatomy {
            scenario,
            method,
            draw,
            seed,
            vary_disturbances,
            steps,
            out,
            against,
        } => match anatomy(
            &scenario,
            method,
            draw,
            seed,
            vary_disturbances,
            steps,
            &out,
            against.as_deref(),
        ) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                tracing::error!("{e:#}");
                ExitCode::from(2)
            }
        },
        Command::Scenario(ScenarioKind::Circle {
            robots,
            topology,
            pinning,
            seed,
        }) => match lab::generate::circle(lab::generate::Circle {
            robots,
            topology,
            pinning,
            seed,
        }) {
            Ok(text) => {
                node::out!("{text}");
                ExitCode::SUCCESS
            }
            Err(e) => {
                tracing::error!("{e}");
                ExitCode::from(2)
            }
        },
    }
}

/// `fleet sweep`: a sensitivity grid or a Monte Carlo (exit status 2 for bad input).
fn sweep(a: SweepArgs) -> ExitCode {
    let s = match load(&a.scenario) {
        Ok(s) => s,
        Err(code) => return code,
    };
    let bad = |e: String| {
        tracing::error!("{e}");
        ExitCode::from(2)
    };
    let pair = match a.pair[..] {
        [x, y] => (x, y),
        _ => return bad("--pair takes two methods, e.g. ADRFC,CM4".into()),
    };
    let ranges = lab::study::Ranges {
        position: a.position_range,
        heading: a.heading_range,
        amplitude: a.amplitude_range,
        vary_disturbances: a.vary_disturbances,
    };
    if let Err(e) = ranges.check() {
        return bad(e.to_string());
    }
    let study = match Study::of(&a.set, a.monte_carlo) {
        Ok(study) => study,
        Err(e) => return bad(e.to_string()),
    };
    let opts = SweepOpts {
        methods: methods_or_scenarios(a.methods, &s),
        steps: a.steps.unwrap_or(u64::from(s.steps)),
        threads: a.threads.unwrap_or_else(lab::world::cores).max(1),
        out: a.out,
        quiet: a.quiet,
        seed: a.seed.unwrap_or(s.seed),
        ranges,
        pair,
    };
    match run_study(&s, &a.scenario, &study, &opts) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e:#}");
            let setting = e
                .downcast_ref::<lab::study::StudyError>()
                .is_some_and(|e| matches!(e, lab::study::StudyError::Setting(_)));
            ExitCode::from(if setting { 2 } else { 1 })
        }
    }
}

/// The scenario generators of `fleet scenario`.
#[derive(clap::Subcommand, Debug)]
pub enum ScenarioKind {
    /// N robots with VMRs evenly spaced on the paper's reference circle, the paper's design
    /// and disturbance profiles (cycled), seeded start offsets within +-0.3 m and +-0.3 rad;
    /// u_e1 bounded by v_v - v_max (a speed the base has), the pinning gain and threshold
    /// scaled with the graph (see the file's comments). The output validates and runs as it is.
    Circle {
        /// Number of robots (2 to 250).
        #[arg(long)]
        robots: usize,
        /// Communication graph.
        #[arg(long, value_enum, default_value = "line")]
        topology: lab::generate::Topology,
        /// Which robots hear the virtual leader: all (G = I, or G = g I with g = N/7 for stars and
        /// complete graphs of more than 7 robots, which (13) needs), or first (g_1 = 1 only:
        /// with the paper's model only 2 robots then design).
        #[arg(long, value_enum, default_value = "all")]
        pinning: lab::generate::Pinning,
        /// Seed of the start offsets (and the scenario's `seed`).
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
}

pub(crate) fn resim(
    file: &Path,
    scenario: Option<&Path>,
    method: Option<Method>,
    out: Option<&Path>,
) -> anyhow::Result<ExitCode> {
    let rec = recorder::read::load(file)?;
    if let Some(cut) = &rec.truncated {
        tracing::info!(
            "{} is incomplete ({cut}); re-simulating what it holds",
            file.display()
        );
    }
    let (s, origin) = match scenario {
        Some(p) => (Scenario::from_file(p)?, p.display().to_string()),
        None => (
            recorder::convert::scenario_of(&rec)?.with_context(|| {
                format!(
                    "{} holds no scenario in its metadata; give one with --scenario",
                    file.display()
                )
            })?,
            format!("the scenario recorded in {}", file.display()),
        ),
    };
    let method = match method {
        Some(m) => m,
        None => {
            let name = rec
                .metadata
                .get(recorder::sink::meta::METHOD)
                .cloned()
                .with_context(|| {
                    format!("{} names no method; give one with --method", file.display())
                })?;
            Method::ALL
                .into_iter()
                .find(|m| m.name() == name)
                .with_context(|| {
                    format!(
                        "{}: unknown method `{name}` in its metadata (known: ADRFC, CM1..CM6)",
                        file.display()
                    )
                })?
        }
    };
    let keys = recorder::convert::keys_of(&rec);
    let mut traces = Vec::new();
    for m in &rec.messages {
        if let Some((_, interfaces::keys::Stream::Trace)) = keys.parse_robot(&m.topic) {
            let t = interfaces::codec::decode::<interfaces::msg::StepTrace>(&m.data)
                .with_context(|| format!("{}: a message on {}", file.display(), m.topic))?;
            traces.push(t);
        }
    }
    let d = design::run(&s)
        .with_context(|| format!("design of {origin}"))?
        .certified(&s);
    tracing::info!(
        "re-simulating {} step traces of {} with {} controllers from {origin}",
        traces.len(),
        file.display(),
        method.name()
    );
    let r = lab::resim::run(&s, &d, method, &traces)?;
    node::out!("{}", lab::resim::text(&r));
    if let Some(p) = out {
        std::fs::write(p, serde_json::to_vec_pretty(&r)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(if r.first().is_none() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(3)
    })
}

/// Reads a scenario; an invalid one is reported and gives exit code 2.
#[allow(clippy::too_many_arguments)]
pub(crate) fn anatomy(
    file: &Path,
    method: Method,
    draw: Option<u64>,
    seed: Option<u64>,
    vary_disturbances: bool,
    steps: Option<u64>,
    out: &Path,
    against: Option<&Path>,
) -> anyhow::Result<()> {
    let take_apart = |file: &Path| -> anyhow::Result<(Scenario, lab::anatomy::Anatomy)> {
        let s = Scenario::from_file(file)?;
        let s = match draw {
            Some(i) => lab::study::draw(
                &s,
                &lab::study::Ranges {
                    vary_disturbances,
                    ..lab::study::Ranges::default()
                },
                seed.unwrap_or(s.seed),
                i,
            ),
            None => s,
        };
        let d = lab::study::design_of(&s).map_err(anyhow::Error::msg)?;
        let a = lab::anatomy::run(&s, &d, method, steps.unwrap_or(u64::from(s.steps)))?;
        Ok((s, a))
    };
    let (s, a) = take_apart(file)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    std::fs::write(out.join("anatomy.csv"), lab::anatomy::csv(&a))?;
    let mut table = format!("`{}`: {}", file.display(), lab::anatomy::summary_table(&a));
    let most = a
        .robots
        .iter()
        .max_by_key(|r| r.fallback_steps)
        .context("no robot")?;
    let until = most.last_fallback.map_or(200, |k| (k + 50).max(200));
    let svg = match against {
        Some(other) => {
            let (t, b) = take_apart(other)?;
            std::fs::write(out.join("anatomy-against.csv"), lab::anatomy::csv(&b))?;
            table.push_str(&format!(
                "\n`{}`: {}",
                other.display(),
                lab::anatomy::summary_table(&b)
            ));
            lab::anatomy::figure(
                &[(&a, most.robot, &s.name), (&b, most.robot, &t.name)],
                until,
                &format!(
                    "{} on {}: {} against {}",
                    a.method,
                    draw.map_or("the scenario's start".to_owned(), |d| format!("draw {d}")),
                    s.name,
                    t.name
                ),
            )
        }
        None => {
            let least = a
                .robots
                .iter()
                .min_by_key(|r| r.fallback_steps)
                .context("no robot")?;
            lab::anatomy::figure(
                &[
                    (&a, most.robot, "most fallback steps"),
                    (&a, least.robot, "fewest"),
                ],
                until,
                &format!("{} on {}", a.method, s.name),
            )
        }
    };
    std::fs::write(out.join("anatomy.svg"), svg)?;
    std::fs::write(out.join("summary.md"), &table)?;
    node::out!("{table}");
    tracing::info!("{} rows in {}", a.rows.len(), out.display());
    Ok(())
}

pub(crate) fn methods_or_scenarios(arg: Option<Vec<Method>>, s: &Scenario) -> Vec<Method> {
    arg.unwrap_or_else(|| s.experiment.methods.clone())
}

/// The scenario's offline design, refused unless every certificate passes.
pub(crate) fn certified_design(
    s: &Scenario,
    file: &Path,
) -> anyhow::Result<(design::Design, controller::certified::Certified)> {
    let full = design::run_certified(s).with_context(|| format!("design of {}", file.display()))?;
    let d = full.certified(s);
    Ok((full, d))
}

pub(crate) struct SweepOpts {
    methods: Vec<Method>,
    steps: u64,
    threads: usize,
    out: PathBuf,
    quiet: bool,
    seed: u64,
    ranges: lab::study::Ranges,
    pair: (Method, Method),
}

pub(crate) fn study_bar(quiet: bool) -> ProgressBar {
    let bar = ProgressBar::new(0);
    if quiet {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    bar.set_style(
        ProgressStyle::with_template("{prefix:>8} [{bar:40}] {pos}/{len} {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar
}

pub(crate) fn run_study(
    s: &Scenario,
    file: &Path,
    study: &Study,
    o: &SweepOpts,
) -> anyhow::Result<()> {
    use lab::study;
    let t0 = Instant::now();
    std::fs::create_dir_all(&o.out).with_context(|| format!("creating {}", o.out.display()))?;
    let bar = study_bar(o.quiet);
    let mut files: Vec<(String, Vec<u8>)> = Vec::new();
    let (table, runs) = match study {
        Study::Grid(axes) => {
            let r = study::sensitivity(s, axes, &o.methods, o.steps, o.threads, |what, i, n| {
                bar.set_prefix(what.to_owned());
                bar.set_length(n as u64);
                bar.set_position(i as u64);
            })?;
            bar.finish_and_clear();
            let table = study::sensitivity_table(&r);
            files.push(("sensitivity.md".into(), table.clone().into_bytes()));
            files.push(("results.json".into(), serde_json::to_vec(&r)?));
            for (name, svg) in study::sensitivity_figures(&r) {
                files.push((name, svg.into_bytes()));
            }
            let runs: usize = r.cases.iter().map(|c| c.runs.len()).sum();
            (table, runs)
        }
        Study::MonteCarlo(n) => {
            let (_, d) = certified_design(s, file)?;
            bar.set_prefix("runs");
            let r = study::monte_carlo(
                s,
                &d,
                &o.methods,
                *n,
                o.seed,
                &o.ranges,
                o.steps,
                o.threads,
                o.pair,
                |i, total, _| {
                    bar.set_length(total as u64);
                    bar.set_position(i as u64);
                },
            )?;
            bar.finish_and_clear();
            let table = study::monte_carlo_table(&r);
            files.push(("monte_carlo.md".into(), table.clone().into_bytes()));
            files.push(("results.json".into(), serde_json::to_vec(&r)?));
            files.push((
                "monte_carlo.svg".into(),
                study::monte_carlo_figure(&r).into_bytes(),
            ));
            (table, r.draws.len() * o.methods.len())
        }
    };
    node::out!("{table}");
    for (name, bytes) in files {
        let p = o.out.join(&name);
        std::fs::write(&p, bytes).with_context(|| format!("writing {}", p.display()))?;
    }
    tracing::info!(
        "{runs} runs of {} steps on {} thread(s) in {:.1} s; wrote {}",
        o.steps,
        o.threads,
        t0.elapsed().as_secs_f64(),
        o.out.display()
    );
    Ok(())
}

pub(crate) fn run_sweep(
    s: &Scenario,
    file: &Path,
    out: &Path,
    methods: Vec<Method>,
    steps: Option<u64>,
    quiet: bool,
) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let (_, d) = certified_design(s, file)?;
    let plan = lab::faults::SweepPlan {
        methods,
        ..lab::faults::SweepPlan::standard(steps.unwrap_or(u64::from(s.steps)))
    };
    let results = lab::faults::run(s, &d, &plan, |i, n, r| {
        if !quiet {
            tracing::info!(
                "[{i:>2}/{n}] {:<5} {:<28} {}",
                r.method,
                r.case.label(),
                r.metrics
                    .convergence_step
                    .map_or("not converged".into(), |k| format!("converged at step {k}"))
            );
        }
    })?;
    let table = lab::faults::table(&results);
    node::out!("{table}");
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    for (name, bytes) in [
        ("table.md", table.into_bytes()),
        ("results.json", serde_json::to_vec(&results)?),
        ("sweep.svg", lab::faults::figure(&results).into_bytes()),
    ] {
        let p = out.join(name);
        std::fs::write(&p, bytes).with_context(|| format!("writing {}", p.display()))?;
    }
    tracing::info!(
        "{} cases in {:.1} s; wrote {}/table.md, results.json, sweep.svg",
        plan.cases().len(),
        t0.elapsed().as_secs_f64(),
        out.display()
    );
    Ok(())
}

pub(crate) fn run_experiment(
    s: &Scenario,
    file: &Path,
    out: &Path,
    methods: &[Method],
    steps: Option<u64>,
    quiet: bool,
    record: Option<bool>,
) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let (full, d) = certified_design(s, file)?;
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
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let scenario_text =
        std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
    let design_json = serde_json::to_string(&full.to_json(s, 0.0))?;
    let file_name = file.display().to_string();
    let to = record.map(|rrd| experiment::RecordTo {
        dir: out,
        scenario_file: &file_name,
        scenario_text: &scenario_text,
        design_json: &design_json,
        rrd,
    });
    let results = experiment::run(
        s,
        &d,
        methods,
        steps,
        |m, _| {
            bar.set_prefix(m.name());
            bar.inc(1);
        },
        to.as_ref(),
    )?;
    bar.finish_and_clear();
    let seconds = t0.elapsed().as_secs_f64();
    node::out!("{}", experiment::table(&results));
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let path = out.join("results.json");
    std::fs::write(&path, serde_json::to_vec(&results)?)
        .with_context(|| format!("writing {}", path.display()))?;
    for (name, svg) in experiment::figures(&results, s) {
        let p = out.join(name);
        std::fs::write(&p, svg).with_context(|| format!("writing {}", p.display()))?;
    }
    node::outln!(
        "{} methods x {steps} steps in {seconds:.1} s (design included); wrote {} and the figures",
        methods.len(),
        path.display()
    );
    if let Some(rrd) = record {
        let names: Vec<&str> = methods.iter().map(|m| m.name()).collect();
        node::outln!(
            "recorded {}/{{{}}}.mcap{}",
            out.display(),
            names.join(","),
            if rrd { " and .rrd" } else { "" }
        );
    }
    Ok(())
}

pub(crate) fn report(
    file: &Path,
    scenario: Option<&Path>,
    out: Option<&Path>,
) -> anyhow::Result<ExitCode> {
    let rec = recorder::read::load(file)?;
    if let Some(cut) = &rec.truncated {
        tracing::warn!(
            "{} is incomplete ({cut}); reporting what it holds",
            file.display()
        );
    }
    let s = match scenario {
        Some(p) => Scenario::from_file(p)?,
        None => recorder::convert::scenario_of(&rec)?.with_context(|| {
            format!(
                "{} holds no scenario in its metadata; give one with --scenario",
                file.display()
            )
        })?,
    };
    let r = lab::report::of_recording(&s, &rec);
    let method = rec
        .metadata
        .get(recorder::sink::meta::METHOD)
        .cloned()
        .unwrap_or_else(|| "run".to_owned());
    node::out!(
        "{}",
        lab::report::text(&file.display().to_string(), &s, &method, &r)
    );
    if let Some(p) = out {
        std::fs::write(p, serde_json::to_vec(&r)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(match lab::report::verdict(&r) {
        lab::report::Verdict::Converged => ExitCode::SUCCESS,
        lab::report::Verdict::NotJudged(why) => {
            node::outln!("{why}");
            ExitCode::SUCCESS
        }
        lab::report::Verdict::NotConverged(why) => {
            node::outln!("{why}");
            ExitCode::from(1)
        }
    })
}
