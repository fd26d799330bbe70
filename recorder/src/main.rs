//! `recorder`: MCAP and Rerun recordings of the stack's messages.

use anyhow::Context as _;
use clap::{Parser, Subcommand, ValueEnum};
use interfaces::config::Scenario;
use interfaces::keys::Keys;
use interfaces::launch::RecorderRecord;
use recorder::rerun_sink::Target;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

/// What `convert` writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum ConvertTo {
    /// A Rerun recording.
    Rrd,
    /// An MCAP of the ros2 profile (ros2msg schemas, CDR messages).
    Ros2,
}

#[derive(Parser, Debug)]
#[command(
    name = "recorder",
    version,
    about = "MCAP and Rerun recordings of the stack's messages: record, info, convert, replay, bench"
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
    /// Record everything under the namespace on Zenoh into an MCAP file: one channel per key,
    /// JSON messages with their JSON Schemas, poses also as foxglove.PoseInFrame, zstd chunks
    /// closed every --flush-every seconds; optionally also to Rerun (file, running or spawned
    /// viewer). SIGINT / SIGTERM close the file with its summary. Exit code 3: stopped because
    /// free disk space ran low (the files are closed and complete).
    Record(Box<RecordArgs>),
    /// Print a recording's metadata keys, channels, schemas, message counts and time span. A
    /// file cut short by a crash is read up to its last complete chunk, and the cut is reported.
    Info {
        /// The .mcap file.
        file: PathBuf,
    },
    /// Convert an MCAP recording into a Rerun .rrd file (the mapping of the live viewer), or
    /// with `--to ros2` into an MCAP of the ros2 profile, as rosbag2 writes one (CDR messages of
    /// geometry_msgs, nav_msgs, tf2_msgs, std_msgs, diagnostic_msgs and sensor_msgs on
    /// /robot<i>/{pose,odom,cmd_vel,plan}, /tf, /formation_error, /diagnostics and
    /// /camera/image/compressed). The scenario comes from the recording's metadata unless
    /// --scenario is given.
    Convert {
        /// The .mcap file.
        file: PathBuf,
        /// Output file (or --rrd for a Rerun one).
        out: Option<PathBuf>,
        /// What to write.
        #[arg(long, value_enum, default_value = "rrd")]
        to: ConvertTo,
        /// Output .rrd file (the same as OUT with --to rrd).
        #[arg(long, conflicts_with = "out")]
        rrd: Option<PathBuf>,
        /// Scenario (TOML) to use instead of the recording's.
        #[arg(long)]
        scenario: Option<PathBuf>,
        /// With --to ros2: robot i's topics under /<PREFIX><i> (default: the scenario's [ros2]
        /// prefix, else robot).
        #[arg(long, value_name = "PREFIX")]
        ros2_prefix: Option<String>,
    },
    /// Republish a recording's messages on Zenoh with their original spacing.
    Replay {
        /// The .mcap file.
        file: PathBuf,
        /// Time scale: 2 replays twice as fast.
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// Start again from the beginning at the end, until SIGINT / SIGTERM.
        #[arg(long = "loop")]
        looped: bool,
        /// Zenoh endpoints to listen on (repeatable); default tcp/127.0.0.1:7447.
        #[arg(long)]
        listen: Vec<String>,
        /// Zenoh endpoints to connect to (repeatable); default tcp/127.0.0.1:7447.
        #[arg(long)]
        connect: Vec<String>,
        /// Also serve the replayed messages to browsers, as `record` does.
        #[command(flatten)]
        views: interfaces::launch::ViewArgs,
    },
    /// Benchmark sustained recording throughput: the recorder's MCAP sink against the raw mcap
    /// writer on the same messages (a 4-robot formation's traffic), zstd, 1 MiB chunks.
    Bench {
        /// Steps of 4-robot traffic (20 messages per step).
        #[arg(long, default_value_t = 10_000)]
        steps: u64,
        /// Runs; the best of each is reported.
        #[arg(long, default_value_t = 3)]
        runs: usize,
        /// Scratch directory for the two files.
        #[arg(long, default_value = "out/recorder-bench")]
        dir: PathBuf,
    },
}

/// `record`'s options: what `fleet up` gives ([`RecorderRecord`]) and the recorder's own.
#[derive(clap::Args, Debug)]
struct RecordArgs {
    #[command(flatten)]
    launch: RecorderRecord,
    /// Also stream to a running Rerun viewer, e.g. rerun+http://127.0.0.1:9876/proxy.
    #[arg(long)]
    rerun_connect: Option<String>,
    /// Key namespace.
    #[arg(long, default_value = interfaces::keys::DEFAULT_NAMESPACE)]
    namespace: String,
    /// Zenoh endpoints to listen on (repeatable); default tcp/127.0.0.1:7447.
    #[arg(long)]
    listen: Vec<String>,
    /// Zenoh endpoints to connect to (repeatable); default tcp/127.0.0.1:7447.
    #[arg(long)]
    connect: Vec<String>,
    /// A fleet manifest (e.g. scenarios/lab.toml): the namespace, endpoints and TLS files
    /// come from it, for its recorder (--namespace, --listen and --connect are ignored).
    #[arg(long)]
    manifest: Option<PathBuf>,
    /// With --manifest: the whole fleet runs on this machine (every host is 127.0.0.1).
    #[arg(long, requires = "manifest")]
    on_one_machine: bool,
    /// Close the current chunk this often (s): at most this much is lost if killed.
    #[arg(long, default_value_t = 0.5)]
    flush_every: f64,
    /// Stop after this many seconds (0: until SIGINT / SIGTERM).
    #[arg(long, default_value_t = 0.0)]
    duration: f64,
    /// Roll over to the next numbered file once the current one has this many bytes on disk
    /// (suffixes k, M, G: 500M). Checked at every flush.
    #[arg(long, value_parser = parse_size)]
    split_size: Option<u64>,
    /// Roll over to the next numbered file after this many seconds.
    #[arg(long)]
    split_duration: Option<f64>,
    /// Stop cleanly when the output's file system has less than this many MiB free.
    #[arg(long, default_value_t = 200)]
    min_free_mb: u64,
    /// Messages queued between Zenoh and the writer; beyond, messages are dropped and counted.
    #[arg(long, default_value_t = 100_000)]
    queue: usize,
    /// json: the stack's messages (what fleet report, resim, convert and replay read); ros2:
    /// the ROS 2 face's CDR messages, as rosbag2 writes them (needs the scenario; the prefix of
    /// --ros2-prefix, the manifest's or the scenario's [ros2], else robot).
    #[arg(long, value_enum, default_value = "json")]
    profile: recorder::record::Profile,
}

/// `500M`, `20k`, `1G` or plain bytes.
fn parse_size(s: &str) -> Result<u64, String> {
    let s = s.trim();
    let (num, mult) = match s.char_indices().last() {
        Some((i, 'k' | 'K')) => (&s[..i], 1u64 << 10),
        Some((i, 'm' | 'M')) => (&s[..i], 1 << 20),
        Some((i, 'g' | 'G')) => (&s[..i], 1 << 30),
        _ => (s, 1),
    };
    num.trim()
        .parse::<u64>()
        .ok()
        .and_then(|n| n.checked_mul(mult))
        .filter(|&n| n > 0)
        .ok_or_else(|| format!("`{s}` is not a size (a positive integer, optionally k, M or G)"))
}

fn stop_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let stop = node::stop_flag()?;
    Ok(stop)
}

fn read_text(path: &Path, what: &str) -> anyhow::Result<String> {
    std::fs::read_to_string(path).with_context(|| format!("reading the {what} {}", path.display()))
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    node::log::init("recorder", cli.log_format);
    match run(cli.command) {
        Ok(code) => code,
        Err(e) => {
            tracing::error!("{e:#}");
            ExitCode::from(1)
        }
    }
}

fn run(command: Command) -> anyhow::Result<ExitCode> {
    match command {
        Command::Record(a) => record(*a),
        Command::Info { file } => info(&file),
        Command::Convert {
            file,
            out,
            to,
            rrd,
            scenario,
            ros2_prefix,
        } => {
            let Some(out) = out.or(rrd) else {
                anyhow::bail!("convert: give the output file (OUT, or --rrd for a Rerun file)");
            };
            let rec = recorder::read::load(&file)?;
            if let Some(cut) = &rec.truncated {
                tracing::info!(
                    "{} is incomplete ({cut}); converting what it holds",
                    file.display()
                );
            }
            let scenario = scenario.map(Scenario::from_file).transpose()?;
            let context = || format!("converting {} into {}", file.display(), out.display());
            match to {
                ConvertTo::Rrd => {
                    let r =
                        recorder::convert::to_rrd(&rec, &out, scenario).with_context(context)?;
                    tracing::info!(
                        "{} messages ({} outside the robot streams) -> {} Rerun entries in {}",
                        r.messages,
                        r.unmapped,
                        r.entries,
                        out.display()
                    );
                }
                ConvertTo::Ros2 => {
                    if let Some(p) = &ros2_prefix {
                        let check = interfaces::config::Ros2Params {
                            domain_id: 0,
                            prefix: p.clone(),
                        };
                        if let Some((_, why)) = check.problems().into_iter().next() {
                            anyhow::bail!("--ros2-prefix: {why}");
                        }
                    }
                    let r =
                        recorder::ros2_face::to_ros2(&rec, &out, scenario, ros2_prefix.as_deref())
                            .with_context(context)?;
                    let written: u64 = r.written.values().sum();
                    tracing::info!(
                        "{} messages -> {written} ROS 2 messages on {} topics in {}",
                        r.messages,
                        r.written.len(),
                        out.display()
                    );
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Replay {
            file,
            speed,
            looped,
            listen,
            connect,
            views,
        } => replay(&file, speed, looped, listen, connect, &views),
        Command::Bench { steps, runs, dir } => {
            let r = recorder::bench::run(&dir, steps, runs)?;
            node::outln!(
                "{} messages ({:.1} MB of JSON), best of {runs}:",
                r.messages,
                r.payload_bytes as f64 / 1e6
            );
            node::outln!(
                "  recorder sink  {:>10.0} msg/s  file {:.1} MB (with Foxglove twins and schemas)",
                r.sink_msgs_per_s,
                r.sink_file_bytes as f64 / 1e6
            );
            node::outln!(
                "  raw mcap       {:>10.0} msg/s  file {:.1} MB",
                r.raw_msgs_per_s,
                r.raw_file_bytes as f64 / 1e6
            );
            node::outln!("  sink / raw     {:>10.2}", r.ratio);
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// `replay`: a recording back onto Zenoh (and to the views asked for).
fn replay(
    file: &Path,
    speed: f64,
    looped: bool,
    listen: Vec<String>,
    connect: Vec<String>,
    views: &interfaces::launch::ViewArgs,
) -> anyhow::Result<ExitCode> {
    use zenoh::Wait;
    let rec = recorder::read::load(file)?;
    let (web, foxglove) = recorder::views::settings_of(views);
    let keys = recorder::convert::keys_of(&rec);
    let mut served = recorder::views::Views::start(
        web,
        foxglove,
        &keys,
        &file
            .file_stem()
            .map_or_else(|| "replay".into(), |s| s.to_string_lossy().into_owned()),
        recorder::convert::scenario_of(&rec)?,
    )?;
    served.announce();
    let stop = stop_flag()?;
    let net = interfaces::net::NetSettings::with_endpoints(listen, connect);
    let session = recorder::record::open_session(&net).context("opening the Zenoh session")?;
    let total = rec
        .messages
        .iter()
        .filter(|m| !recorder::scene::is_derived(&m.topic))
        .count();
    tracing::info!(
        "replaying {total} messages of {} at {speed}x{}",
        file.display(),
        if looped { ", looping" } else { "" }
    );
    let sent = recorder::replay::replay(&rec, &session, speed, looped, &stop, |n, m| {
        served.offer(&keys, &m.topic, &m.data, m.log_time);
        if n % 10_000 == 0 {
            tracing::info!("{n} sent");
        }
    })?;
    if served.web().is_some() || served.foxglove().is_some() {
        // The views keep what they were sent: serve them until told to stop.
        tracing::info!(
            "replay done, {sent} messages sent; serving the views until SIGINT / SIGTERM"
        );
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    served.finish();
    let _ = session.close().wait();
    tracing::info!("replay done, {sent} messages sent");
    Ok(ExitCode::SUCCESS)
}

/// Refuses a ROS 2 face whose prefix is no ROS name or whose domain holds `namespace`.
fn check_ros2(r: &interfaces::config::Ros2Params, namespace: &str) -> anyhow::Result<()> {
    if let Some((field, why)) = r.problems().into_iter().next() {
        anyhow::bail!("--ros2-prefix ({field}): {why}");
    }
    if let Some(why) = r.clash_with(namespace) {
        anyhow::bail!("--ros2 {}: {why}", r.domain_id);
    }
    Ok(())
}

/// `record`: everything under the namespace into MCAP (and Rerun) until a stop.
fn record(a: RecordArgs) -> anyhow::Result<ExitCode> {
    let ros2_cli = a.launch.clone();
    let RecordArgs {
        launch:
            RecorderRecord {
                out,
                rrd,
                rerun_spawn,
                scenario,
                design,
                method,
                ros2: _,
                ros2_prefix: _,
                views,
            },
        rerun_connect,
        namespace,
        listen,
        connect,
        manifest,
        on_one_machine,
        flush_every,
        duration,
        split_size,
        split_duration,
        min_free_mb,
        queue,
        profile,
    } = a;
    let (mut manifest_ros2, mut manifest_scenario) = (None, None);
    let (net, namespace) = match manifest {
        Some(m) => {
            let m = interfaces::manifest::Manifest::from_file(&m)?;
            manifest_ros2 = m.ros2.clone();
            manifest_scenario = Some(m.scenario_file.clone());
            let id = interfaces::manifest::Identity {
                component: interfaces::Component::Recorder,
                system: "0".into(),
            };
            let net = m
                .net_settings(&id, on_one_machine, interfaces::manifest::unix_now())
                .map_err(anyhow::Error::msg)?;
            (net, m.namespace)
        }
        None => (
            interfaces::net::NetSettings::with_endpoints(listen, connect),
            namespace,
        ),
    };
    let stop = stop_flag()?;
    // --scenario, else the manifest's.
    let scenario = scenario.or(manifest_scenario);
    let (scenario_text, scenario) = match &scenario {
        Some(p) => {
            let text = read_text(p, "scenario")?;
            let s = Scenario::from_toml_str(&text, p)?;
            (Some((p.display().to_string(), text)), Some(s))
        }
        None => (None, None),
    };
    // --ros2, else the manifest's, else the scenario's.
    let ros2 = if ros2_cli.ros2.is_some() {
        ros2_cli.ros2_face(None)
    } else {
        manifest_ros2.or_else(|| ros2_cli.ros2_face(scenario.as_ref()))
    };
    if (ros2.is_some() || profile == recorder::record::Profile::Ros2) && scenario.is_none() {
        anyhow::bail!("--ros2 and --profile ros2 need --scenario (or --manifest): the face maps the scenario's robots and plans");
    }
    if let Some(r) = &ros2 {
        check_ros2(r, &namespace)?;
    }
    let design_text = design
        .as_deref()
        .map(|p| read_text(p, "design"))
        .transpose()?;
    let metadata = recorder::sink::metadata(
        &namespace,
        scenario_text
            .as_ref()
            .map(|(f, t)| (f.as_str(), t.as_str())),
        design_text.as_deref(),
        method.map(|m| m.name()),
    );
    let mut targets = Vec::new();
    if let Some(p) = rrd {
        targets.push(Target::File(p));
    }
    if let Some(url) = rerun_connect {
        targets.push(Target::Connect(url));
    }
    if rerun_spawn {
        targets.push(Target::Spawn);
    }
    let (web, foxglove) = recorder::views::settings_of(&views);
    let opts = recorder::record::RecordOptions {
        out: out.clone(),
        keys: Keys::new(namespace),
        flush_every: Duration::from_secs_f64(flush_every.max(0.01)),
        duration: (duration > 0.0).then(|| Duration::from_secs_f64(duration)),
        split: recorder::record::Split {
            size: split_size,
            duration: split_duration
                .filter(|d| *d > 0.0)
                .map(Duration::from_secs_f64),
        },
        min_free: min_free_mb << 20,
        metadata,
        rerun: targets,
        scenario,
        queue,
        profile,
        ros2,
        web,
        foxglove,
    };
    let r = recorder::record::record(opts, &net, stop)
        .with_context(|| format!("recording into {}", out.display()))?;
    Ok(log_report(r))
}

/// The recording's summary in the log; exit status 3 when low disk space stopped it.
fn log_report(r: recorder::record::RecordReport) -> ExitCode {
    let total: u64 = r.counts.messages.values().sum();
    let files: Vec<String> = r.files.iter().map(|p| p.display().to_string()).collect();
    tracing::info!(
        "{total} messages on {} channels in {}; {} dropped (queue full){}",
        r.counts.messages.len(),
        files.join(", "),
        r.dropped,
        if r.rerun_entries > 0 {
            format!("; {} Rerun entries", r.rerun_entries)
        } else {
            String::new()
        }
    );
    let v = &r.views;
    if v.web_dropped + v.foxglove_dropped + v.images_throttled + v.foxglove_client_dropped > 0 {
        tracing::info!(
            "views: {} messages dropped for the web viewer, {} for Foxglove (queues full); {} images over Foxglove's rate limit; {} messages dropped by the Foxglove server for slow clients",
            v.web_dropped,
            v.foxglove_dropped,
            v.images_throttled,
            v.foxglove_client_dropped
        );
    }
    if r.ros2_sent + r.ros2_failed > 0 {
        tracing::info!(
            "ROS 2 face: {} samples put, {} failed",
            r.ros2_sent,
            r.ros2_failed
        );
    }
    if let Some(why) = r.stopped {
        tracing::info!("{why}");
        return ExitCode::from(3);
    }
    ExitCode::SUCCESS
}

/// `info`: a recording's metadata, channels and counts.
fn info(file: &Path) -> anyhow::Result<ExitCode> {
    use std::fmt::Write as _;
    let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
    let info = recorder::info::read(&bytes);
    // Built whole, then written once: a closed pipe (`| head`) ends the output quietly.
    let mut o = String::new();
    if let Ok(rec) = recorder::read::parse(&bytes) {
        for (k, v) in &rec.metadata {
            let first = v.lines().next().unwrap_or("");
            let shown: String = first.chars().take(100).collect();
            let more = if shown.len() < v.len() {
                format!(" ... ({} bytes)", v.len())
            } else {
                String::new()
            };
            let _ = writeln!(o, "metadata {k}: {shown}{more}");
        }
    }
    let _ = writeln!(
        o,
        "{:<48} {:<24} {:>9} {:>14} {:>10}",
        "channel", "schema", "messages", "span (s)", "monotonic"
    );
    for (topic, c) in &info.channels {
        let _ = writeln!(
            o,
            "{topic:<48} {:<24} {:>9} {:>14.3} {:>10}",
            c.schema.as_deref().unwrap_or("(none)"),
            c.messages,
            (c.last_log_time.saturating_sub(c.first_log_time)) as f64 * 1e-9,
            c.monotonic
        );
    }
    if let Some(cut) = info.truncated {
        let _ = writeln!(
            o,
            "{}: incomplete after the last complete chunk ({cut})",
            file.display()
        );
    }
    use std::io::Write as _;
    match std::io::stdout().lock().write_all(o.as_bytes()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => {
            Err(e).context("writing to stdout")?
        }
        _ => {}
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_launchers_command_line_parses_into_the_same_options() {
        let launch = RecorderRecord {
            out: "runs/run.mcap".into(),
            rrd: Some("runs/run.rrd".into()),
            rerun_spawn: true,
            scenario: Some("runs/s.toml".into()),
            design: Some("runs/design.json".into()),
            method: Some(interfaces::config::Method::Cm1),
            ros2: Some(3),
            ros2_prefix: Some("tb".into()),
            views: interfaces::launch::ViewArgs {
                web: Some("0.0.0.0:9091".parse().unwrap()),
                web_grpc_port: Some(9877),
                web_memory_mb: Some(32),
                web_hz: Some(4.0),
                web_viewer_memory_mb: Some(300),
                foxglove: Some("127.0.0.1:8766".parse().unwrap()),
                foxglove_backlog: Some(7),
                foxglove_image_hz: Some(0.5),
            },
        };
        let argv: Vec<String> = std::iter::once("recorder".to_owned())
            .chain(launch.argv())
            .collect();
        let Command::Record(got) = Cli::try_parse_from(&argv).unwrap().command else {
            panic!("{argv:?} is not `record`");
        };
        assert_eq!(got.launch, launch);
    }

    #[test]
    fn a_ros2_domain_out_of_range_is_refused_by_name() {
        let e = Cli::try_parse_from(["recorder", "record", "--out", "a.mcap", "--ros2", "233"])
            .unwrap_err()
            .to_string();
        assert!(e.contains("--ros2") && e.contains("233"), "{e}");
    }
}
