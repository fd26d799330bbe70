//! `robot-bridge`: the simulated Kobuki on a pseudo-terminal, and host diagnostics.

use anyhow::{bail, Context as _};
use clap::{Parser, Subcommand};
use interfaces::clock::Clock;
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
    Run {
        /// Robot id.
        #[arg(long)]
        robot: u16,
        /// Serial device of the Kobuki (e.g. /dev/kobuki, or a sim-kobuki link). With
        /// --manifest and neither --port nor --sim: the entry's `serial`, or a simulated base
        /// in the manifest's scenario and clock.
        #[arg(long, conflicts_with = "sim", required_unless_present_any = ["sim", "manifest"])]
        port: Option<String>,
        /// Drive the simulated plant directly instead of a serial base.
        #[arg(long)]
        sim: bool,
        /// With --sim: the scenario the robot is in. The plant starts at its start pose, turns
        /// with its disturbance profile f_d(k) (k: the commanded step), and the limits come
        /// from the scenario.
        #[arg(long, requires = "sim")]
        scenario: Option<PathBuf>,
        /// With --sim: stepped (one sample of Ts per command, for `fleet up --clock stepped`)
        /// or realtime (the default).
        #[arg(long, requires = "sim")]
        clock: Option<Clock>,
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
        /// Stop the base when no valid command arrived for this long (s); default 0.2, or the
        /// manifest entry's `cmd_timeout`.
        #[arg(long)]
        cmd_timeout: Option<f64>,
        /// Start armed. Without it the base moves only after `fleet arm` (or `fleet up`).
        #[arg(long)]
        armed: bool,
        /// Integrate the wheel heading instead of the gyro's (serial base).
        #[arg(long)]
        wheel_heading: bool,
        /// Stop after this many seconds (0: run until SIGINT / SIGTERM).
        #[arg(long, default_value_t = 0.0)]
        duration: f64,
        /// Where the bridge keeps its e-stop latch and the last order of each issuer
        /// (`<namespace>-robot-bridge-<id>.json`), written before a stop is confirmed, so that
        /// a restarted bridge comes back latched. Default $XDG_STATE_HOME/adrfc-stack (or
        /// ~/.local/state/adrfc-stack); `fleet up` gives simulated bases the run's folder.
        #[arg(long)]
        state_dir: Option<PathBuf>,
        /// Refuse commands valid further ahead of this bridge's clock than this (s); default
        /// the manifest's command_horizon + max_clock_offset, or 1.1.
        #[arg(long)]
        max_ahead: Option<f64>,
    },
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
        Command::Run { robot, .. } => format!("robot-bridge[{robot}]"),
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
        Command::Run {
            robot,
            port,
            sim,
            scenario,
            clock,
            disturbance,
            net,
            v_max,
            w_max,
            cmd_timeout,
            armed,
            wheel_heading,
            duration,
            state_dir,
            max_ahead,
        } => {
            use robot_bridge::service;

            let id = interfaces::RobotId(robot);
            // What the command line does not give comes from the manifest (if any).
            let manifest = net.manifest().map_err(anyhow::Error::msg)?;
            let (serial, entry_timeout) = match manifest.as_ref().and_then(|m| {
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
            let (port, sim, scenario, clock) = match (&manifest, port.is_none() && !sim) {
                (Some(_), true) if serial.is_some() => (serial, false, None, None),
                (Some(m), true) => (
                    None,
                    true,
                    scenario.or(Some(m.scenario_file.clone())),
                    clock.or(Some(m.clock)),
                ),
                _ => (port, sim, scenario, clock),
            };
            let clock = clock.unwrap_or(Clock::Realtime);
            let cmd_timeout = cmd_timeout.or(entry_timeout).unwrap_or(0.2);
            let scenario = scenario
                .map(|p| {
                    interfaces::config::Scenario::from_file(&p).map_err(|e| anyhow::anyhow!("{e}"))
                })
                .transpose()?;
            let (v_max, w_max) = match &scenario {
                Some(s) => (
                    v_max.unwrap_or(s.limits.v_max.get()),
                    w_max.unwrap_or(s.limits.w_max.get()),
                ),
                None => (v_max.unwrap_or(0.7), w_max.unwrap_or(W_MAX)),
            };
            let max_ahead = max_ahead
                .or(manifest.as_ref().map(|m| m.security.max_command_ahead()))
                .unwrap_or(robot_bridge::bridge::DEFAULT_MAX_AHEAD);
            if !(v_max > 0.0 && w_max > 0.0 && cmd_timeout > 0.0 && max_ahead > 0.0) {
                bail!("--v-max, --w-max, --cmd-timeout and --max-ahead must be positive");
            }
            let keys = net.keys();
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
                    start_armed: armed,
                    max_ahead,
                },
                keys,
                authority: net.authority().map_err(anyhow::Error::msg)?,
                state_file,
                net: net
                    .settings_as(interfaces::Component::RobotBridge, robot)
                    .map_err(anyhow::Error::msg)?,
                duration: (duration > 0.0).then(|| Duration::from_secs_f64(duration)),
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
                        None => service::sim_base(id, disturbance),
                    };
                    tracing::info!("running (simulated base)");
                    service::run(cfg, base, stop)?
                }
                (false, _) => {
                    let p = port.context("give --port <device> or --sim")?;
                    tracing::info!("running (serial base)");
                    service::run(
                        cfg,
                        service::Base::Serial(Box::new(SerialHost::new(&p, !wheel_heading))),
                        stop,
                    )?
                }
            };
            tracing::info!("stopped after {events} events");
            Ok(())
        }
        Command::BenchDecoder { frames, chunk } => {
            bench_decoder(frames, chunk.max(1));
            Ok(())
        }
    }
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
