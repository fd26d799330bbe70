//! `robot-bridge`: the simulated Kobuki on a pseudo-terminal, and host diagnostics.

use anyhow::{bail, Context as _};
use clap::{Parser, Subcommand};
use interfaces::clock::Clock;
use interfaces::launch::BridgeRun;
use robot_bridge::host::HostEvent;
use robot_bridge::kobuki::feedback::Version;
use robot_bridge::serial::{LinkEvent, SerialHost};
use robot_bridge::sim::{SimConfig, SimKobuki};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// The TurtleBot 2 limit as the paper states it: 3.14 rad/s, a rated figure, not pi.
#[allow(clippy::approx_constant)]
const W_MAX: f64 = 3.14;

#[derive(Parser, Debug)]
#[command(
    name = "robot-bridge",
    version,
    about = "Kobuki (TurtleBot 2) bridge: simulated base on a pseudo-terminal and host diagnostics"
)]
struct Cli {
    /// How diagnostics are written to stderr: readable lines or JSON lines for a log collector
    /// (RUST_LOG filters either).
    #[arg(long, value_enum, global = true, default_value = "text")]
    log_format: node::log::LogFormat,
    #[command(subcommand)]
    command: Command,
}

// Parsed once at start: the size of the largest variant does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand, Debug)]
enum Command {
    /// Run a simulated Kobuki firmware on a pseudo-terminal whose device end is linked at
    /// <LINK>: 50 Hz feedback, version and gain replies, the unicycle plant driven by the
    /// commanded wheel speeds, and a firmware command timeout.
    SimKobuki {
        /// Path of the device link to create (replaced if it exists), e.g. /tmp/kobuki.
        #[arg(long)]
        link: PathBuf,
        /// The firmware stops the wheels this long after the last Base Control (s).
        #[arg(long, default_value_t = 5.0)]
        cmd_timeout: f64,
        /// Angular-velocity disturbance on the moving base (rad/s).
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        disturbance: f64,
        /// Firmware version to report, e.g. 1.2.0.
        #[arg(long, default_value = "1.2.0")]
        firmware: String,
        /// Print the true state as a JSON line this often (s); 0: never.
        #[arg(long, default_value_t = 0.0)]
        status_every: f64,
        /// Stop after this many seconds (0: run until killed).
        #[arg(long, default_value_t = 0.0)]
        duration: f64,
    },
    /// The bridge service over Zenoh: subscribes `<ns>/robot/<id>/cmd`, drives the base, publishes
    /// `odom` (and `truth` with --sim) and reports refused and watchdog events on
    /// `event`. Stops the base when no valid command arrived within --cmd-timeout, and on
    /// SIGINT / SIGTERM. With no network flags it works on one machine.
    Run(Box<RunArgs>),
    /// Benchmark the streaming decoder on the default 77-byte-payload feedback frame: frames per
    /// second for framing alone and for framing plus decoding every sub-payload.
    BenchDecoder {
        /// Frames in the stream.
        #[arg(long, default_value_t = 200_000)]
        frames: usize,
        /// Bytes per read.
        #[arg(long, default_value_t = 4096)]
        chunk: usize,
    },
    /// Open a Kobuki serial port, print the base's versions, drive with (v, w) for a while
    /// printing odometry as JSON lines, then stop the base.
    Drive {
        /// Serial device, e.g. /dev/kobuki or a sim-kobuki link.
        #[arg(long)]
        port: String,
        /// Linear velocity (m/s).
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        v: f64,
        /// Angular velocity (rad/s).
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        w: f64,
        /// How long to drive (s).
        #[arg(long = "for", default_value_t = 1.0)]
        duration: f64,
        /// Integrate the wheel heading instead of taking the gyro's.
        #[arg(long)]
        wheel_heading: bool,
    },
}

/// `run`'s options: the launcher's part ([`BridgeRun`]) and the bridge's own.
#[derive(clap::Args, Debug)]
struct RunArgs {
    #[command(flatten)]
    launch: BridgeRun,
    /// Angular-velocity disturbance of the simulated plant without a scenario (rad/s).
    #[arg(
        long,
        default_value_t = 0.0,
        allow_hyphen_values = true,
        conflicts_with = "scenario"
    )]
    disturbance: f64,
    #[command(flatten)]
    net: interfaces::cli::NetArgs,
    /// Linear velocity limit (m/s); default 0.7, or the scenario's.
    #[arg(long)]
    v_max: Option<f64>,
    /// Angular velocity limit (rad/s); default pi, or the scenario's.
    #[arg(long)]
    w_max: Option<f64>,
    /// Start armed. Without it the base moves only after `fleet arm` (or `fleet up`).
    #[arg(long)]
    armed: bool,
    /// Integrate the wheel heading instead of the gyro's (serial base).
    #[arg(long)]
    wheel_heading: bool,
    /// Stop after this many seconds (0: run until SIGINT / SIGTERM).
    #[arg(long, default_value_t = 0.0)]
    duration: f64,
    /// Refuse commands valid further ahead of this bridge's clock than this (s); default
    /// the manifest's command_horizon + max_clock_offset, or 1.1.
    #[arg(long)]
    max_ahead: Option<f64>,
}

fn parse_version(s: &str) -> anyhow::Result<Version> {
    let parts: Vec<&str> = s.split('.').collect();
    if parts.len() != 3 {
        bail!("--firmware `{s}`: expected major.minor.patch");
    }
    let n = |p: &str| {
        p.parse::<u8>()
            .with_context(|| format!("--firmware `{s}`: `{p}` is not 0..255"))
    };
    Ok(Version {
        major: n(parts[0])?,
        minor: n(parts[1])?,
        patch: n(parts[2])?,
    })
}

/// The prefix of the log lines: the robot of `run`, the simulated firmware of `sim-kobuki`.
fn log_name(c: &Command) -> String {
    match c {
        Command::Run(a) => format!("robot-bridge[{}]", a.launch.robot),
        Command::SimKobuki { .. } => "sim-kobuki".to_owned(),
        _ => "robot-bridge".to_owned(),
    }
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    node::log::init(&log_name(&cli.command), cli.log_format);
    match run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e:#}");
            std::process::ExitCode::from(1)
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::SimKobuki {
            link,
            cmd_timeout,
            disturbance,
            firmware,
            status_every,
            duration,
        } => {
            let cfg = SimConfig {
                command_timeout: cmd_timeout,
                disturbance,
                firmware: parse_version(&firmware)?,
                ..SimConfig::default()
            };
            let mut pty = robot_bridge::pty::Pty::open(&link)
                .with_context(|| format!("creating {}", link.display()))?;
            tracing::info!("device linked at {}", link.display());
            let mut sim = SimKobuki::new(cfg);
            let start = Instant::now();
            let every = (status_every > 0.0).then(|| Duration::from_secs_f64(status_every));
            robot_bridge::pty::run(
                &mut pty,
                &mut sim,
                every,
                |s| {
                    node::outln!(
                        "{}",
                        serde_json::json!({"t": s.t, "x": s.pose.x, "y": s.pose.y, "theta": s.pose.theta,
                            "v": s.v, "w": s.w, "battery": s.battery, "commands": s.commands, "timed_out": s.timed_out})
                    );
                },
                || duration > 0.0 && start.elapsed().as_secs_f64() >= duration,
            );
            Ok(())
        }
        Command::Drive {
            port,
            v,
            w,
            duration,
            wheel_heading,
        } => drive(&port, v, w, duration, wheel_heading),
        Command::Run(a) => serve(*a),
        Command::BenchDecoder { frames, chunk } => {
            bench_decoder(frames, chunk.max(1));
            Ok(())
        }
    }
}

/// Where a bridge's base is and how it runs, the command line completed from the manifest.
struct Resolved {
    port: Option<String>,
    sim: bool,
    scenario: Option<interfaces::config::Scenario>,
    clock: Clock,
    cmd_timeout: f64,
}

/// What the command line does not give comes from the manifest's entry of this bridge (if
/// any): its serial port, else a simulated base in the manifest's scenario and clock, and its
/// command timeout.
fn resolve(
    launch: BridgeRun,
    manifest: Option<&interfaces::manifest::Manifest>,
) -> anyhow::Result<Resolved> {
    let BridgeRun {
        robot,
        port,
        sim,
        scenario,
        clock,
        cmd_timeout,
        ..
    } = launch;
    let (serial, entry_timeout) = match manifest.and_then(|m| {
        m.find(&interfaces::manifest::Identity {
            component: interfaces::Component::RobotBridge,
            system: robot.to_string(),
        })
    }) {
        Some((
            _,
            interfaces::manifest::ComponentSpec::RobotBridge {
                serial,
                cmd_timeout,
                ..
            },
        )) => (serial.clone(), *cmd_timeout),
        _ => (None, None),
    };
    let (port, sim, scenario, clock) = match (manifest, port.is_none() && !sim) {
        (Some(_), true) if serial.is_some() => (serial, false, None, None),
        (Some(m), true) => (
            None,
            true,
            scenario.or(Some(m.scenario_file.clone())),
            clock.or(Some(m.clock)),
        ),
        _ => (port, sim, scenario, clock),
    };
    let scenario = scenario
        .map(|p| interfaces::config::Scenario::from_file(&p).map_err(|e| anyhow::anyhow!("{e}")))
        .transpose()?;
    Ok(Resolved {
        port,
        sim,
        scenario,
        clock: clock.unwrap_or(Clock::Realtime),
        cmd_timeout: cmd_timeout.or(entry_timeout).unwrap_or(0.2),
    })
}

/// `run`: the bridge service until SIGINT / SIGTERM (or --duration).
fn serve(a: RunArgs) -> anyhow::Result<()> {
    use robot_bridge::service;

    let robot = a.launch.robot;
    let id = interfaces::RobotId(robot);
    let state_dir = a.launch.state_dir.clone();
    let manifest = a.net.manifest().map_err(anyhow::Error::msg)?;
    let Resolved {
        port,
        sim,
        scenario,
        clock,
        cmd_timeout,
    } = resolve(a.launch, manifest.as_ref())?;
    let (v_max, w_max) = match &scenario {
        Some(s) => (
            a.v_max.unwrap_or(s.limits.v_max.get()),
            a.w_max.unwrap_or(s.limits.w_max.get()),
        ),
        None => (a.v_max.unwrap_or(0.7), a.w_max.unwrap_or(W_MAX)),
    };
    let max_ahead = a
        .max_ahead
        .or(manifest.as_ref().map(|m| m.security.max_command_ahead()))
        .unwrap_or(robot_bridge::bridge::DEFAULT_MAX_AHEAD);
    if !(v_max > 0.0 && w_max > 0.0 && cmd_timeout > 0.0 && max_ahead > 0.0) {
        bail!("--v-max, --w-max, --cmd-timeout and --max-ahead must be positive");
    }
    let keys = a.net.keys();
    let state_file = state_dir
        .or_else(interfaces::cli::default_state_dir)
        .context("no --state-dir, and neither XDG_STATE_HOME nor HOME is set")?
        .join(format!("{}-robot-bridge-{robot}.json", keys.namespace()));
    let stop = node::stop_flag()?;
    let plant = match &scenario {
        Some(s) => {
            let i = s.index_of(id).with_context(|| {
                format!("--robot {robot}: not a robot of scenario `{}`", s.name)
            })?;
            Some(plant::SimRobot::of_scenario(s, i))
        }
        None => None,
    };
    let cfg = service::ServiceConfig {
        bridge: robot_bridge::bridge::BridgeConfig {
            robot: id,
            v_max,
            w_max,
            command_timeout: cmd_timeout,
            start_armed: a.armed,
            max_ahead,
        },
        keys,
        authority: a.net.authority().map_err(anyhow::Error::msg)?,
        state_file,
        net: a
            .net
            .settings_as(interfaces::Component::RobotBridge, robot)
            .map_err(anyhow::Error::msg)?,
        duration: (a.duration > 0.0).then(|| Duration::from_secs_f64(a.duration)),
        faults: scenario.as_ref().map(interfaces::faults::Injector::of),
    };
    if clock == Clock::Stepped && scenario.as_ref().is_some_and(|s| !s.faults.is_empty()) {
        anyhow::bail!("{}", interfaces::faults::STEPPED_REFUSAL);
    }
    let events = match (sim, clock) {
        (true, Clock::Stepped) => {
            let plant = plant.context("--clock stepped needs --scenario")?;
            tracing::info!("running (simulated base, stepped clock)");
            service::run_stepped(cfg, plant, stop)?
        }
        (true, Clock::Realtime) => {
            let base = match plant {
                Some(p) => service::Base::Sim(p),
                None => service::sim_base(id, a.disturbance),
            };
            tracing::info!("running (simulated base)");
            service::run(cfg, base, stop)?
        }
        (false, _) => {
            let p = port.context("give --port <device> or --sim")?;
            tracing::info!("running (serial base)");
            service::run(
                cfg,
                service::Base::Serial(Box::new(SerialHost::new(&p, !a.wheel_heading))),
                stop,
            )?
        }
    };
    tracing::info!("stopped after {events} events");
    Ok(())
}

fn bench_decoder(frames: usize, chunk: usize) {
    use robot_bridge::kobuki::feedback::decode_feedback;
    use robot_bridge::kobuki::frame::FrameDecoder;
    let mut sim = SimKobuki::new(SimConfig::default());
    let frame = sim.tick(0.0);
    let stream: Vec<u8> = frame
        .iter()
        .copied()
        .cycle()
        .take(frame.len() * frames)
        .collect();
    for full in [false, true] {
        let mut best = f64::INFINITY;
        let mut decoded = 0u64;
        for _ in 0..5 {
            let mut d = FrameDecoder::new();
            let mut items = 0usize;
            let t0 = Instant::now();
            for c in stream.chunks(chunk) {
                d.push(c, |p| {
                    if full {
                        items += decode_feedback(p).items.len();
                    }
                });
            }
            best = best.min(t0.elapsed().as_secs_f64());
            decoded = d.stats().frames;
            std::hint::black_box(items);
        }
        node::outln!(
            "{}: {} frames of {} bytes in {:.3} s (best of 5): {:.2} M frames/s, {:.0} MB/s",
            if full {
                "framing + sub-payloads"
            } else {
                "framing only"
            },
            decoded,
            frame.len(),
            best,
            decoded as f64 / best / 1e6,
            stream.len() as f64 / best / 1e6
        );
    }
}

fn drive(port: &str, v: f64, w: f64, duration: f64, wheel_heading: bool) -> anyhow::Result<()> {
    let mut host = SerialHost::new(port, !wheel_heading);
    // Versions first.
    let deadline = Instant::now() + Duration::from_secs(3);
    loop {
        for e in host.poll() {
            match e {
                LinkEvent::OpenFailed(msg) => bail!("cannot open {msg}"),
                LinkEvent::Host(HostEvent::Incompatible(v)) => {
                    bail!("{port}: firmware {v} is not supported (major version must be 1)")
                }
                LinkEvent::Host(HostEvent::Versions {
                    hardware,
                    firmware,
                    udid,
                }) => {
                    node::outln!(
                        "{}",
                        serde_json::json!({"hardware": hardware.to_string(), "firmware": firmware.to_string(),
                            "udid": format!("{}-{}-{}", udid[0], udid[1], udid[2])})
                    );
                }
                _ => {}
            }
        }
        if host.core.versions().is_some() {
            break;
        }
        if Instant::now() > deadline {
            bail!("{port}: no version reply within 3 s (is a Kobuki there?)");
        }
    }
    host.core.set_velocity(v, w);
    let t0 = host.now();
    let mut last_ts = None;
    let mut print_new_odometry = |host: &SerialHost| {
        if let Some(o) = host.core.odometry() {
            if last_ts != Some(o.timestamp) {
                last_ts = Some(o.timestamp);
                node::outln!(
                    "{}",
                    serde_json::json!({"time": host.now() - t0, "x": o.x, "y": o.y, "theta": o.theta,
                        "v": o.v, "w": o.w, "left_encoder": o.left_encoder, "right_encoder": o.right_encoder})
                );
            }
        }
    };
    while host.now() - t0 < duration {
        host.poll();
        print_new_odometry(&host);
        if !host.core.is_alive(host.now()) && host.now() - t0 > 0.5 {
            tracing::warn!("{port}: no valid frame for more than 0.1 s");
        }
    }
    // Stop: the next frames carry (0, 0). Keep answering, and reporting odometry, until the base
    // has come to rest: the stop takes effect with the same latency as the start did, so the
    // resting pose is the one the command produced.
    host.stop_now();
    let t1 = host.now();
    while host.now() - t1 < 0.2 {
        host.poll();
        print_new_odometry(&host);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_launchers_command_line_parses_into_the_same_options() {
        let sim = BridgeRun {
            robot: 2,
            port: None,
            sim: true,
            scenario: Some("runs/s.toml".into()),
            clock: Some(Clock::Stepped),
            cmd_timeout: Some(0.35),
            state_dir: Some("runs/state".into()),
        };
        let serial = BridgeRun {
            robot: 4,
            port: Some("/dev/kobuki".into()),
            sim: false,
            scenario: None,
            clock: None,
            cmd_timeout: Some(0.2),
            state_dir: None,
        };
        for launch in [sim, serial] {
            let mut argv = vec!["robot-bridge".to_owned()];
            argv.extend(launch.argv());
            let cli = Cli::try_parse_from(&argv).unwrap_or_else(|e| panic!("{argv:?}: {e}"));
            let Command::Run(got) = cli.command else {
                panic!("{argv:?} is not `run`");
            };
            assert_eq!(got.launch, launch);
        }
    }
}
