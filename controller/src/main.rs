//! `controller`: the per-robot controller service (robot side; reads a certified design.json,
//! needs no BLAS).

use anyhow::{bail, Context as _};
use clap::{Parser, Subcommand};
use controller::certified::Certified;
use controller::service::{self, ServiceConfig};
use interfaces::cli::NetArgs;
use interfaces::clock::Clock;
use interfaces::config::{Method, NashStop, Scenario};
use interfaces::launch::ControllerRun;
use interfaces::RobotId;
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(
    name = "controller",
    version,
    about = "ADRFC controller of one robot over Zenoh: DIE + IDMPC + Nash iteration with its neighbours"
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
    /// Run robot ID's controller: step k starts when its pose for camera frame k arrives on
    /// `<ns>/robot/<id>/pose`; each Nash round's plan goes to `<ns>/robot/<id>/plan` and the
    /// neighbours' come from theirs; the command goes to `cmd` (valid --validity samples), the
    /// estimates to `state`, each step's inputs and outputs to `trace`, and lost neighbours and
    /// late plans or steps to `controller/event`. Declares the liveliness token
    /// `<ns>/alive/<id>/controller`. Stops on SIGINT / SIGTERM.
    Run {
        #[command(flatten)]
        launch: ControllerRun,
        /// A command is valid for this many samples after its frame's stamp.
        #[arg(long, default_value_t = 2.0)]
        validity: f64,
        /// Stepped clock: seconds to wait for a neighbour's plan before treating it as late.
        #[arg(long, default_value_t = 30.0)]
        stepped_timeout: f64,
        /// Real time: after this many sampling periods without a pose the failsafe commands
        /// zero and the controller goes critical, until poses come back.
        #[arg(long, default_value_t = 4.0)]
        pose_timeout: f64,
        #[command(flatten)]
        net: NetArgs,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let name = match &cli.command {
        Command::Run { launch, .. } => format!("controller[{}]", launch.robot),
        #[allow(unreachable_patterns)]
        _ => "controller".to_owned(),
    };
    node::log::init(&name, cli.log_format);
    match cli.command {
        Command::Run {
            launch:
                ControllerRun {
                    robot,
                    scenario,
                    design,
                    method,
                    clock,
                    deadline,
                },
            validity,
            stepped_timeout,
            pose_timeout,
            net,
        } => {
            // What the command line does not give comes from the manifest (if any).
            let manifest = match net.manifest() {
                Ok(m) => m,
                Err(e) => {
                    tracing::error!("{e}");
                    return ExitCode::from(2);
                }
            };
            let entry = manifest.as_ref().and_then(|m| {
                m.find(&interfaces::manifest::Identity {
                    component: interfaces::Component::Controller,
                    system: robot.to_string(),
                })
                .map(|(_, c)| c.clone())
            });
            let (scenario, design) = match (scenario, design, &manifest) {
                (Some(s), Some(d), _) => (s, d),
                (s, d, Some(m)) => match d.or(m.design.clone()) {
                    Some(d) => (s.unwrap_or(m.scenario_file.clone()), d),
                    None => {
                        tracing::error!("{}: no `design`: give --design", m.file.display());
                        return ExitCode::from(2);
                    }
                },
                _ => unreachable!("clap requires --scenario and --design without --manifest"),
            };
            let method = method
                .or(manifest.as_ref().map(|m| m.method))
                .unwrap_or(Method::Adrfc);
            let clock = clock
                .or(manifest.as_ref().map(|m| m.clock))
                .unwrap_or(Clock::Realtime);
            let deadline = deadline
                .or(match entry {
                    Some(interfaces::manifest::ComponentSpec::Controller { deadline, .. }) => {
                        deadline
                    }
                    _ => None,
                })
                .unwrap_or(0.8);
            let s = match Scenario::from_file(&scenario) {
                Ok(s) => s,
                Err(e) => {
                    tracing::error!("{e}");
                    return ExitCode::from(2);
                }
            };
            match run(
                &s,
                &design,
                RobotId(robot),
                method,
                clock,
                deadline,
                validity,
                stepped_timeout,
                pose_timeout,
                net,
            ) {
                Ok(None) => ExitCode::SUCCESS,
                Ok(Some(k)) => {
                    tracing::info!("crashed at step {k} (injected by [faults])");
                    ExitCode::from(service::CRASH_EXIT)
                }
                Err(e) => {
                    tracing::error!("{e:#}");
                    ExitCode::from(2)
                }
            }
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn run(
    s: &Scenario,
    design: &std::path::Path,
    robot: RobotId,
    method: Method,
    clock: Clock,
    deadline: f64,
    validity: f64,
    stepped_timeout: f64,
    pose_timeout: f64,
    net: NetArgs,
) -> anyhow::Result<Option<u64>> {
    if s.index_of(robot).is_none() {
        let ids: Vec<String> = s.robots.iter().map(|r| r.id.to_string()).collect();
        bail!(
            "--robot {robot}: scenario `{}` has robots {}",
            s.name,
            ids.join(", ")
        );
    }
    if s.online.nash_stop == NashStop::Fleet {
        bail!("online.nash_stop = \"fleet\" needs every robot's change at once; the live stack stops by neighbourhood (set \"neighbourhood\")");
    }
    if clock == Clock::Stepped && !s.faults.is_empty() {
        bail!("{}", interfaces::faults::STEPPED_REFUSAL);
    }
    for (flag, x) in [
        ("--deadline", deadline),
        ("--validity", validity),
        ("--stepped-timeout", stepped_timeout),
        ("--pose-timeout", pose_timeout),
    ] {
        // 1e6 (samples, or seconds) is far beyond any use and keeps durations representable.
        if !(x.is_finite() && x > 0.0 && x <= 1e6) {
            bail!("{flag} must be a positive number up to 1e6, not {x}");
        }
    }
    let text =
        std::fs::read_to_string(design).with_context(|| format!("reading {}", design.display()))?;
    let d = Certified::from_design_json(s, &text, &design.display().to_string())?;
    let stop = node::stop_flag()?;
    let wait_for = net.wait_for_keys().map_err(anyhow::Error::msg)?;
    let cfg = ServiceConfig {
        wait_for,
        robot,
        method,
        clock,
        keys: net.keys(),
        net: net
            .settings_as(interfaces::Component::Controller, robot.0)
            .map_err(anyhow::Error::msg)?,
        deadline,
        validity,
        stepped_timeout: Duration::from_secs_f64(stepped_timeout),
        pose_timeout,
    };
    let summary = service::run(&cfg, s, &d, stop)?;
    let by: Vec<String> = summary
        .late_by_neighbour
        .iter()
        .map(|(j, n)| format!("{n} from robot {j}"))
        .collect();
    tracing::info!(
        "stopped after {} steps; {} late plans{}, {} late steps, {} skipped frames, {} pose timeouts, {} undecodable messages",
        summary.steps,
        summary.late_plans,
        if by.is_empty() { String::new() } else { format!(" ({})", by.join(", ")) },
        summary.late_steps,
        summary.skipped_frames,
        summary.pose_timeouts,
        summary.undecodable
    );
    Ok(summary.crashed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_launchers_command_line_parses_into_the_same_options() {
        let full = ControllerRun {
            robot: 3,
            scenario: Some("runs/s.toml".into()),
            design: Some("runs/design.json".into()),
            method: Some(Method::Cm4),
            clock: Some(Clock::Stepped),
            deadline: Some(0.65),
        };
        let bare = ControllerRun {
            robot: 1,
            scenario: None,
            design: None,
            method: None,
            clock: None,
            deadline: None,
        };
        for launch in [full, bare] {
            let mut argv = vec!["controller".to_owned()];
            argv.extend(launch.argv());
            if launch.scenario.is_none() {
                argv.extend(["--manifest".to_owned(), "lab.toml".to_owned()]);
            }
            let cli = Cli::try_parse_from(&argv).unwrap_or_else(|e| panic!("{argv:?}: {e}"));
            let Command::Run { launch: got, .. } = cli.command;
            assert_eq!(got, launch);
        }
    }
}
