//! `fleet up`: the live stack on this machine or the ground of a LAN, and the host agent on a robot computer.

use crate::load;
use anyhow::Context as _;
use interfaces::config::{Method, Scenario};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// The camera of `fleet up` on one machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum CameraKind {
    /// The simulated camera: the scenario's [camera] noise on the true poses.
    Sim,
    /// The true poses rendered through a camera and localised by the AprilTag pipeline.
    Rendered,
}

#[derive(clap::Subcommand, Debug)]
pub enum Command {
    /// Run the live stack of a scenario on this machine, each component its own OS process on
    /// the one-machine rendezvous: a simulated bridge and a controller per robot, the
    /// simulated camera and the recorder (<OUT>/run.mcap, <OUT>/run.rrd). Designs the scenario
    /// first (or takes --design), checks go/no-go (every component's liveliness token) before
    /// the first frame, shows a live table, stops the bases first on completion or Ctrl-C, then
    /// prints Table II of the run from the recording. Exit status 1 when a component died or the
    /// run did not converge; 2 for bad input; 3 for no-go.
    Up {
        /// Scenario file (TOML), e.g. scenarios/paper.toml (not with --manifest: the manifest
        /// names it).
        #[arg(required_unless_present = "manifest", conflicts_with = "manifest")]
        scenario: Option<PathBuf>,
        /// stepped: simulated time over the network, the same series as `fleet experiment`
        /// bit for bit; realtime: the system clock, 1/Ts frames, deadlines. Default realtime
        /// (with --manifest: the manifest's, so that every host runs the same).
        #[arg(long, conflicts_with = "manifest")]
        clock: Option<interfaces::clock::Clock>,
        /// Method of Table I. Default ADRFC (with --manifest: the manifest's).
        #[arg(long, value_enum, ignore_case = true, conflicts_with = "manifest")]
        method: Option<Method>,
        /// Steps (camera frames); default: the scenario's (with --manifest: the manifest's,
        /// or its scenario's).
        #[arg(long, conflicts_with = "manifest")]
        steps: Option<u64>,
        /// Output directory: design.json, run.mcap, run.rrd, logs/. Default out/up, or the
        /// manifest's `out`.
        #[arg(long)]
        out: Option<PathBuf>,
        /// A design.json made by `design` for this scenario, instead of designing here (with
        /// --manifest: the manifest's `design`).
        #[arg(long, conflicts_with = "manifest")]
        design: Option<PathBuf>,
        /// No .rrd recording.
        #[arg(long)]
        no_rrd: bool,
        /// Also start a Rerun viewer (the `rerun` program on PATH) and stream to it.
        #[arg(long)]
        rerun_spawn: bool,
        /// Seconds go/no-go waits for every component's liveliness token.
        #[arg(long, default_value_t = 30.0)]
        go_timeout: f64,
        /// The bridges' watchdog (s): a base stops when no valid command arrived for this long.
        /// With the bridges' loop (50 Hz, a simulated base three ticks per Ts) a dead
        /// controller's base stops within it plus 20 ms;
        /// commands come every Ts = 0.05 s, so 0.12 s is two missed in a row.
        #[arg(long, default_value_t = 0.12)]
        cmd_timeout: f64,
        /// The controllers' step deadline in real time, as a fraction of Ts after the frame.
        #[arg(long, default_value_t = 0.8)]
        deadline: f64,
        /// sim: the simulated camera adds the scenario's [camera] noise to the true poses;
        /// rendered: the true poses are rendered through --camera-config's camera and
        /// localised by the AprilTag detector (the real localiser's pipeline).
        #[arg(long, value_enum, default_value = "sim")]
        camera: CameraKind,
        /// The camera config of --camera rendered.
        #[arg(long, default_value = "scenarios/camera/paper.toml")]
        camera_config: PathBuf,
        /// Show the fleet to ROS 2 tools: the recorder publishes poses, odometry, commands,
        /// plans, TF, E_f and diagnostics as a ROS 2 node `adrfc` through rmw_zenoh's wire
        /// format on this ROS_DOMAIN_ID (default 0; see docs/src/guide/ros2.md). Default: the
        /// manifest's or the scenario's `[ros2]`, else off.
        #[arg(long, value_name = "DOMAIN", num_args = 0..=1, default_missing_value = "0",
              value_parser = clap::value_parser!(u32).range(0..=i64::from(interfaces::config::MAX_ROS2_DOMAIN)))]
        ros2: Option<u32>,
        /// With --ros2: robot i's topics are under /<PREFIX><i> (default robot).
        #[arg(long, value_name = "PREFIX", requires = "ros2")]
        ros2_prefix: Option<String>,
        /// The recorder's browser views (fleet up prints their URLs).
        #[command(flatten)]
        views: interfaces::launch::ViewArgs,
        #[command(flatten)]
        net: interfaces::cli::NetArgs,
    },
}

pub fn run(command: Command) -> ExitCode {
    match command {
        Command::Up {
            scenario,
            clock,
            method,
            steps,
            out,
            design,
            no_rrd,
            rerun_spawn,
            go_timeout,
            cmd_timeout,
            deadline,
            camera,
            camera_config,
            ros2,
            ros2_prefix,
            views,
            mut net,
        } => {
            let mut manifest = match net.manifest() {
                Ok(m) => m,
                Err(e) => {
                    tracing::error!("{e}");
                    return ExitCode::from(2);
                }
            };
            let (s, scenario) = match (&manifest, scenario) {
                (Some(m), _) => (m.scenario.clone(), m.scenario_file.clone()),
                (None, Some(p)) => match load(&p) {
                    Ok(s) => (s, p),
                    Err(code) => return code,
                },
                (None, None) => unreachable!("clap requires a scenario or --manifest"),
            };
            if let Some(m) = &manifest {
                match &net.host {
                    None => net.on_one_machine = true,
                    Some(h) if m.host(h).is_none() => {
                        tracing::error!(
                            "--host {h}: {} has no such host (hosts: {})",
                            m.file.display(),
                            m.host_names()
                        );
                        return ExitCode::from(2);
                    }
                    Some(_) => {}
                }
                if camera != CameraKind::Sim {
                    tracing::error!("--camera: with --manifest the camera is the manifest's (its camera-localizer entry's `source`)");
                    return ExitCode::from(2);
                }
            }
            let clock = clock
                .or(manifest.as_ref().map(|m| m.clock))
                .unwrap_or(interfaces::clock::Clock::Realtime);
            let method = method
                .or(manifest.as_ref().map(|m| m.method))
                .unwrap_or(Method::Adrfc);
            let out = out
                .or(manifest.as_ref().map(|m| m.out.clone()))
                .unwrap_or_else(|| PathBuf::from("out/up"));
            let design = design.or(manifest.as_ref().and_then(|m| m.design.clone()));
            let steps = steps.or(manifest.as_ref().and_then(|m| m.steps));
            let rendered = (camera == CameraKind::Rendered).then_some(camera_config);
            // --ros2, else the manifest's (which falls back on its scenario's), else the
            // scenario's. With a manifest the router's policy is made from it: it must hold
            // the face that runs.
            let ros2 = match ros2 {
                Some(domain_id) => Some(interfaces::config::Ros2Params {
                    domain_id,
                    prefix: ros2_prefix
                        .unwrap_or_else(|| interfaces::config::DEFAULT_ROS2_PREFIX.into()),
                }),
                None => manifest
                    .as_ref()
                    .map_or_else(|| s.ros2.clone(), |m| m.ros2.clone()),
            };
            if let Some(r) = &ros2 {
                if let Some((field, why)) = r.problems().into_iter().next() {
                    tracing::error!("--ros2-prefix ({field}): {why}");
                    return ExitCode::from(2);
                }
                let ns = manifest.as_ref().map_or_else(
                    || net.keys().namespace().to_owned(),
                    |m| m.namespace.clone(),
                );
                if let Some(why) = r.clash_with(&ns) {
                    tracing::error!("--ros2 {}: {why}", r.domain_id);
                    return ExitCode::from(2);
                }
            }
            if let Some(m) = manifest.as_mut() {
                m.ros2 = ros2.clone();
            }
            match up(
                &s,
                &scenario,
                clock,
                method,
                steps,
                &out,
                design.as_deref(),
                !no_rrd,
                rerun_spawn,
                go_timeout,
                cmd_timeout,
                deadline,
                rendered,
                net,
                manifest,
                ros2,
                views,
            ) {
                Ok(code) => code,
                Err(e) => {
                    tracing::error!("{e:#}");
                    ExitCode::from(2)
                }
            }
        }
    }
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn up(
    s: &Scenario,
    file: &Path,
    clock: interfaces::clock::Clock,
    method: Method,
    steps: Option<u64>,
    out: &Path,
    design_file: Option<&Path>,
    rrd: bool,
    rerun_spawn: bool,
    go_timeout: f64,
    cmd_timeout: f64,
    deadline: f64,
    rendered: Option<PathBuf>,
    net: interfaces::cli::NetArgs,
    manifest: Option<interfaces::manifest::Manifest>,
    ros2: Option<interfaces::config::Ros2Params>,
    views: launcher::Views,
) -> anyhow::Result<ExitCode> {
    launcher::check(s, file, clock, go_timeout, cmd_timeout, deadline)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let design_path = design_for(s, file, out, design_file)?;
    let stop = node::stop_flag()?;
    let net_host = net.host.clone();
    let cfg = launcher::UpConfig {
        scenario_file: file.to_path_buf(),
        design_file: design_path,
        out: out.to_path_buf(),
        clock,
        method,
        steps: steps.unwrap_or(u64::from(s.steps)),
        rrd,
        rerun_spawn,
        net,
        go_timeout: std::time::Duration::from_secs_f64(go_timeout),
        cmd_timeout,
        deadline,
        bin_dir: launcher::bin_dir(),
        rendered_camera: rendered,
        host: net_host.clone(),
        manifest,
        ros2,
        views,
    };
    if let (Some(m), Some(h)) = (&cfg.manifest, &net_host) {
        if *h != m.ground {
            let dead = launcher::host_agent(&cfg, s, stop)?;
            for d in &dead {
                tracing::info!("{d}");
            }
            return Ok(if dead.is_empty() {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            });
        }
    }
    let outcome = match launcher::run(&cfg, s, stop) {
        Ok(o) => o,
        Err(e @ launcher::UpError::NoGo { .. }) => {
            tracing::info!("{e}");
            return Ok(ExitCode::from(3));
        }
        Err(e) => return Err(e.into()),
    };
    tracing::info!(
        "stopped after {} complete steps ({:.2} s from the start signal); recording {}",
        outcome.completed_steps,
        outcome.run_seconds,
        outcome.recording.display()
    );
    let mut failed = false;
    for d in &outcome.dead {
        tracing::info!("{d}");
        failed = true;
    }
    if !report(&outcome.recording, file)? {
        failed = true;
    }
    Ok(if failed && !outcome.interrupted {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

/// The design: given and checked against the scenario like a controller would, or (ground
/// build) made here into `<out>/design.json`.
fn design_for(
    s: &Scenario,
    file: &Path,
    out: &Path,
    design_file: Option<&Path>,
) -> anyhow::Result<PathBuf> {
    if let Some(p) = design_file {
        let text =
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
        controller::certified::Certified::from_design_json(s, &text, &p.display().to_string())?;
        return Ok(p.to_path_buf());
    }
    design_here(s, file, out)
}

#[cfg(feature = "ground")]
fn design_here(s: &Scenario, file: &Path, out: &Path) -> anyhow::Result<PathBuf> {
    let t0 = std::time::Instant::now();
    let d = design::run_certified(s).with_context(|| format!("design of {}", file.display()))?;
    let p = out.join("design.json");
    std::fs::write(
        &p,
        serde_json::to_string_pretty(&d.to_json(s, t0.elapsed().as_secs_f64()))?,
    )
    .with_context(|| format!("writing {}", p.display()))?;
    tracing::info!(
        "designed {} in {:.2} s, every certificate passes: {}",
        s.name,
        t0.elapsed().as_secs_f64(),
        p.display()
    );
    Ok(p)
}

#[cfg(not(feature = "ground"))]
fn design_here(_: &Scenario, file: &Path, _: &Path) -> anyhow::Result<PathBuf> {
    anyhow::bail!(
        "{}: this is the robot build of `fleet`, which does not design: give the ground's design.json (the manifest's `design`, or --design)",
        file.display()
    )
}

/// Table II of the run from its recording (ground build); whether it converged and holds.
#[cfg(feature = "ground")]
fn report(recording: &Path, scenario: &Path) -> anyhow::Result<bool> {
    Ok(crate::commands::lab::report(recording, Some(scenario), None)? == ExitCode::SUCCESS)
}

#[cfg(not(feature = "ground"))]
fn report(recording: &Path, _: &Path) -> anyhow::Result<bool> {
    tracing::info!(
        "the report of {} is the ground build's (`fleet report`)",
        recording.display()
    );
    Ok(true)
}
