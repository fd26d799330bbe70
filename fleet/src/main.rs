//! `fleet`: the launcher and experiment runner.

use anyhow::Context as _;
use clap::{Parser, Subcommand};
use fleet::bench::cell;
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

/// Which bases `fleet arm` / `fleet disarm` address.
#[derive(clap::Args, Debug)]
struct ArmArgs {
    /// Only this robot's base.
    #[arg(long)]
    robot: Option<u16>,
    /// Seconds to wait for the bridges' confirmation.
    #[arg(long, default_value_t = 5.0)]
    timeout: f64,
    #[command(flatten)]
    net: interfaces::cli::NetArgs,
}

/// The options of `fleet mavlink`.
#[derive(clap::Args, Debug)]
struct MavlinkArgs {
    /// Where the ground station listens (udpout:HOST:PORT; 14550 is QGroundControl's).
    #[arg(long, default_value = "udpout:127.0.0.1:14550")]
    url: String,
    /// The address the vehicle sockets bind; default this machine's address towards the
    /// ground station (127.0.0.1 for the default URL).
    #[arg(long)]
    bind: Option<std::net::IpAddr>,
    /// Ground-station address(es) frames are taken from (ADDR:PORT, repeatable); default
    /// the --url's.
    #[arg(long)]
    gcs: Vec<std::net::SocketAddr>,
    /// The signing passphrase file; default the manifest's [mavlink] key (the ground
    /// host's bundle's mavlink.key, made by `fleet certs`).
    #[arg(long)]
    key: Option<PathBuf>,
    /// Write a new random passphrase to this file (readable by its owner only), say how
    /// to give it to the ground stations, and exit.
    #[arg(long, value_name = "FILE")]
    keygen: Option<PathBuf>,
    /// With --keygen: replace an existing key file.
    #[arg(long, requires = "keygen")]
    force: bool,
    /// Run without signing: frames in need no signature and frames out carry none. Only on
    /// loopback (--bind 127.0.0.1).
    #[arg(long, conflicts_with = "key")]
    insecure: bool,
    /// Let the ground station release the e-stop and arm bases (without a manifest only;
    /// with one, its [mavlink] allow_release_and_arm decides).
    #[arg(long)]
    allow_release_and_arm: bool,
    /// The link id of the gateway's signatures.
    #[arg(long, default_value_t = 0)]
    link_id: u8,
    /// Where the gateway keeps the last signing timestamp of each ground-station stream
    /// (`<namespace>-mavlink.json`), so that after a restart it still refuses replays of
    /// the commands it took. Default $XDG_STATE_HOME/adrfc-stack.
    #[arg(long)]
    state_dir: Option<PathBuf>,
    /// Latitude of the floor's origin (degrees).
    #[arg(long, default_value_t = 47.397742, allow_hyphen_values = true)]
    lat: f64,
    /// Longitude of the floor's origin (degrees).
    #[arg(long, default_value_t = 8.545594, allow_hyphen_values = true)]
    lon: f64,
    /// Altitude of the floor above mean sea level (m).
    #[arg(long, default_value_t = 488.0, allow_hyphen_values = true)]
    alt: f64,
    /// Compass heading of the floor's x axis (degrees clockwise from north).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    heading: f64,
    #[command(flatten)]
    net: interfaces::cli::NetArgs,
}

/// The scenario generators of `fleet scenario`.
#[derive(Subcommand, Debug)]
enum ScenarioKind {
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
        topology: fleet::generate::Topology,
        /// Which robots hear the virtual leader: all (G = I, or G = g I with g = N/7 for stars and
        /// complete graphs of more than 7 robots, which (13) needs), or first (g_1 = 1 only:
        /// with the paper's model only 2 robots then design).
        #[arg(long, value_enum, default_value = "all")]
        pinning: fleet::generate::Pinning,
        /// Seed of the start offsets (and the scenario's `seed`).
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
}

#[derive(Subcommand, Debug)]
enum Command {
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
        #[arg(long, conflicts_with = "manifest")]
        method: Option<String>,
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
        #[arg(long, default_value = "sim", value_parser = ["sim", "rendered"])]
        camera: String,
        /// The camera config of --camera rendered.
        #[arg(long, default_value = "scenarios/camera/paper.toml")]
        camera_config: PathBuf,
        #[command(flatten)]
        net: interfaces::cli::NetArgs,
    },
    /// Arm the bases (every robot's, or --robot's): from now on they apply motion commands.
    /// Bases start disarmed; `fleet up` arms them after go/no-go. Waits until each bridge's
    /// heartbeat says armed; exit status 1 when one did not confirm within --timeout.
    Arm(ArmArgs),
    /// Disarm the bases (every robot's, or --robot's): they stop now and ignore motion
    /// commands until armed again.
    Disarm(ArmArgs),
    /// E-stop: every bridge stops its base now and latches (arming is refused) until
    /// `fleet estop --release`, which leaves the bases disarmed. Prints the time from the first
    /// publication to the last bridge's confirming heartbeat.
    Estop {
        /// Release the latch instead.
        #[arg(long)]
        release: bool,
        #[arg(long, default_value_t = 5.0)]
        timeout: f64,
        #[command(flatten)]
        net: interfaces::cli::NetArgs,
    },
    /// A lab CA and one certificate per component of a manifest, for its TLS with mutual
    /// authentication: ca.pem / ca.key, and <component>-<system>.pem / .key (controller-3,
    /// robot-bridge-3, camera-localizer-0, recorder-0, fleet-<host>), each naming its host's
    /// address. Keep ca.key off the robots: only the CA signs.
    Certs {
        /// The fleet manifest.
        #[arg(long)]
        manifest: PathBuf,
        /// Where to write the bundles (<out>/<host>/ and <out>/operator-<name>/); default the
        /// manifest's security.certs folder.
        #[arg(long)]
        out: Option<PathBuf>,
        /// The CA's folder (ca.pem, ca.key, revoked.toml): never among the bundles, never on
        /// a robot. Default `<certs>-ca/` beside the manifest's certificate folder.
        #[arg(long)]
        ca_dir: Option<PathBuf>,
        /// Days the certificates are valid.
        #[arg(long, default_value_t = 30)]
        days: u32,
        /// Replace a CA already there (every host then needs its new bundle).
        #[arg(long)]
        force: bool,
        /// New certificates for every identity, signed by the existing CA (the deny list and
        /// the MAVLink passphrase kept).
        #[arg(long, conflicts_with_all = ["force", "revoke"])]
        renew: bool,
        /// Revoke the certificate of this common name (e.g. robot-bridge-2, operator-alice):
        /// its serial goes to the deny list every bundle gets, which the router refuses at the
        /// handshake once restarted with it.
        #[arg(long, value_name = "NAME")]
        revoke: Option<String>,
    },
    /// From any host of a manifest: which endpoints answer, which components' liveliness
    /// tokens are visible, the clock offsets between hosts (from heartbeat stamps), whether the
    /// certificates here are valid and made for their component, and the first reason for a
    /// failure in words. Exit status 1 when something failed.
    Doctor {
        /// How long to listen for liveliness tokens and heartbeats (s).
        #[arg(long, default_value_t = 3.0)]
        window: f64,
        #[command(flatten)]
        net: interfaces::cli::NetArgs,
    },
    /// The ground-station view: one row per component (system, component, state and reason,
    /// heartbeat age, armed, key counters, link loss per stream), refreshed in place; rows
    /// are red when their heartbeat is older than 3 s. A robot's controller and bridge go
    /// together: when one is seen, a missing other is shown as `missing`.
    Status {
        /// Print one snapshot (after listening for --window seconds) and exit.
        #[arg(long)]
        once: bool,
        /// The snapshot as JSON (with every counter and link), for scripts.
        #[arg(long)]
        json: bool,
        /// Seconds a snapshot listens for heartbeats (they come at 1 Hz).
        #[arg(long, default_value_t = 1.5)]
        window: f64,
        #[command(flatten)]
        net: interfaces::cli::NetArgs,
    },
    /// MAVLink v2 gateway for QGroundControl, MAVProxy or pymavlink: each robot is a ground
    /// rover (system id = robot id, component 1, its own UDP socket and sequence) with
    /// HEARTBEAT, SYS_STATUS, BATTERY_STATUS, ATTITUDE, LOCAL_POSITION_NED and
    /// GLOBAL_POSITION_INT (from --lat/--lon/--heading), STATUSTEXT for events.
    /// COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM param1 = 0 disarms that robot's base;
    /// MAV_CMD_DO_FLIGHTTERMINATION (185) with param1 = 1 is the fleet e-stop. Arming and the
    /// release (param1 = 0) are DENIED unless the manifest's [mavlink] allow_release_and_arm
    /// (without a manifest: --allow-release-and-arm) says otherwise. Every command gets a COMMAND_ACK
    /// (UNSUPPORTED for the others). Every frame in must be MAVLink 2 signed with the lab's key
    /// (--key; the ground station takes the passphrase in the key file: QGroundControl and
    /// MAVProxy as it is, pymavlink its SHA-256) from the ground station's address; frames out
    /// are signed. --insecure runs unsigned, on loopback only.
    Mavlink(MavlinkArgs),
    /// Take a lockstep run apart, step by step and robot by robot: the mode, the terminal level
    /// x'P3x of phi_hat(k) and of the plan's phi_hat(k+P|k), the bounds of U the plan holds, the
    /// first input planned and applied, the speed asked and given, f_hat. Writes
    /// <OUT>/anatomy.csv, <OUT>/summary.md and <OUT>/anatomy.svg (the robot with the most
    /// fallback steps beside the one with the fewest). With --draw: the Monte Carlo draw of
    /// `fleet sweep --monte-carlo` (same --seed and ranges).
    Anatomy {
        scenario: PathBuf,
        #[arg(long, default_value = "ADRFC")]
        method: String,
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
    /// Write the JSON Schema of every message type (the ones the recorder puts in MCAP files)
    /// to <OUT>/<type>.json.
    Schema {
        #[arg(long, default_value = "out/schema")]
        out: PathBuf,
    },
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
        /// Also record each method's run as the live stack would: <OUT>/<METHOD>.mcap (with the
        /// step traces `fleet resim` replays) and <OUT>/<METHOD>.rrd for the Rerun viewer.
        #[arg(long)]
        record: bool,
        /// With --record: no .rrd files.
        #[arg(long, requires = "record")]
        no_rrd: bool,
    },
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
        #[arg(long, value_delimiter = ',')]
        methods: Option<Vec<String>>,
        /// Number of steps; default: the scenario's `steps`.
        #[arg(long)]
        steps: Option<u64>,
        /// No progress lines.
        #[arg(long)]
        quiet: bool,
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
    Sweep {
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
        #[arg(long, value_delimiter = ',', default_value = "ADRFC,CM4")]
        pair: Vec<String>,
        /// Comma-separated methods (default: the scenario's [experiment] methods).
        #[arg(long, value_delimiter = ',')]
        methods: Option<Vec<String>>,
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
        #[arg(long)]
        method: Option<String>,
        /// Write the report as JSON here.
        #[arg(long)]
        out: Option<PathBuf>,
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
        topologies: Vec<fleet::generate::Topology>,
        /// Steps per run (the wall times are those of the first 600; convergence needs 1200:
        /// 600 steps below the threshold after the convergence step).
        #[arg(long, default_value_t = 1200)]
        steps: u64,
        /// Method of Table I.
        #[arg(long, default_value = "ADRFC")]
        method: String,
        /// Threads of the parallel run; default: every core.
        #[arg(long)]
        threads: Option<usize>,
        #[arg(long, default_value = "out/bench-scale")]
        out: PathBuf,
    },
    /// Generate a scenario and print it as TOML (`fleet scenario circle --robots 16 > c16.toml`).
    #[command(subcommand)]
    Scenario(ScenarioKind),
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
}

fn main() -> ExitCode {
    // Zenoh's own log, when RUST_LOG asks for it (e.g. RUST_LOG=zenoh=debug).
    zenoh::try_init_log_from_env();
    let cli = Cli::parse();
    match cli.command {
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
            mut net,
        } => {
            let manifest = match net.manifest() {
                Ok(m) => m,
                Err(e) => {
                    eprintln!("error: {e}");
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
                        eprintln!(
                            "error: --host {h}: {} has no such host (hosts: {})",
                            m.file.display(),
                            m.host_names()
                        );
                        return ExitCode::from(2);
                    }
                    Some(_) => {}
                }
                if camera != "sim" {
                    eprintln!("error: --camera: with --manifest the camera is the manifest's (its camera-localizer entry's `source`)");
                    return ExitCode::from(2);
                }
            }
            let clock = clock
                .or(manifest.as_ref().map(|m| m.clock))
                .unwrap_or(interfaces::clock::Clock::Realtime);
            let method = method
                .or(manifest.as_ref().map(|m| m.method.name().to_owned()))
                .unwrap_or_else(|| "ADRFC".to_owned());
            let out = out
                .or(manifest.as_ref().map(|m| m.out.clone()))
                .unwrap_or_else(|| PathBuf::from("out/up"));
            let design = design.or(manifest.as_ref().and_then(|m| m.design.clone()));
            let steps = steps.or(manifest.as_ref().and_then(|m| m.steps));
            let rendered = (camera == "rendered").then_some(camera_config);
            match up(
                &s,
                &scenario,
                clock,
                &method,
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
            ) {
                Ok(code) => code,
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::from(2)
                }
            }
        }
        Command::Arm(a) => order(
            fleet::ops::Order::Arm(a.robot.map(interfaces::RobotId)),
            a.timeout,
            &a.net,
        ),
        Command::Disarm(a) => order(
            fleet::ops::Order::Disarm(a.robot.map(interfaces::RobotId)),
            a.timeout,
            &a.net,
        ),
        Command::Estop {
            release,
            timeout,
            net,
        } => order(
            if release {
                fleet::ops::Order::Release
            } else {
                fleet::ops::Order::Estop
            },
            timeout,
            &net,
        ),
        Command::Certs {
            manifest,
            out,
            ca_dir,
            days,
            force,
            renew,
            revoke,
        } => {
            let run = || -> anyhow::Result<()> {
                let m = interfaces::manifest::Manifest::from_file(&manifest)?;
                let out = out.unwrap_or_else(|| m.security.certs.clone());
                let ca =
                    fleet::certs::CaDir(ca_dir.unwrap_or_else(|| fleet::certs::default_ca_dir(&m)));
                let now = interfaces::manifest::unix_now();
                if days == 0 {
                    anyhow::bail!("--days must be at least 1");
                }
                if let Some(name) = revoke {
                    let serials = fleet::certs::revoke(&m, &out, &ca, &name, now)?.join(", ");
                    eprintln!(
                        "fleet certs: {name} (serial(s) {serials}) revoked: the deny list in every bundle under {} names it; copy each host its bundle's revoked.pem and restart the router (`fleet up` on {}), which then refuses it at the handshake",
                        out.display(),
                        m.ground
                    );
                    return Ok(());
                }
                let action = if renew {
                    fleet::certs::Action::Renew
                } else {
                    fleet::certs::Action::Create { force }
                };
                let files = fleet::certs::write_all(&m, &out, &ca, now, days, action)?;
                eprintln!(
                    "fleet certs: {} files: a bundle per host in {}/<host>/ (valid {days} days){}; copy each host only its own bundle; the CA's key stays in {}",
                    files.len(),
                    out.display(),
                    if renew { ", signed by the existing CA" } else { "" },
                    ca.0.display()
                );
                Ok(())
            };
            match run() {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::from(2)
                }
            }
        }
        Command::Doctor { window, net } => {
            let run = || -> anyhow::Result<bool> {
                if !(window.is_finite() && window > 0.0 && window <= 600.0) {
                    anyhow::bail!(
                        "--window must be a positive number of seconds up to 600, not {window}"
                    );
                }
                let m = net
                    .manifest()
                    .map_err(anyhow::Error::msg)?
                    .context("fleet doctor needs --manifest")?;
                let o = fleet::doctor::DoctorOptions {
                    host: net.host.clone().unwrap_or_else(|| m.ground.clone()),
                    one_machine: net.on_one_machine,
                    listen: std::time::Duration::from_secs_f64(window),
                    connect_timeout: std::time::Duration::from_secs(2),
                    now: interfaces::manifest::unix_now(),
                };
                let f = fleet::doctor::run(&m, &o);
                print!("{}", fleet::doctor::render(&f));
                Ok(f.iter().all(|x| x.level != fleet::doctor::Level::Fail))
            };
            match run() {
                Ok(true) => ExitCode::SUCCESS,
                Ok(false) => ExitCode::FAILURE,
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::from(2)
                }
            }
        }
        Command::Status {
            once,
            json,
            window,
            net,
        } => match status(once, json, window, &net) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::from(2)
            }
        },
        Command::Mavlink(a) => match mavlink(a) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::from(2)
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
            &method,
            draw,
            seed,
            vary_disturbances,
            steps,
            &out,
            against.as_deref(),
        ) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::from(2)
            }
        },
        Command::Report {
            file,
            scenario,
            out,
        } => match report(&file, scenario.as_deref(), out.as_deref()) {
            Ok(code) => code,
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::from(2)
            }
        },
        Command::BenchRobust {
            scenario,
            runs,
            delays,
            steps,
            out,
            net,
        } => match bench_robust(&scenario, runs, &delays, steps, &out, net) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::from(1)
            }
        },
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
                Ok(code) => code,
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::from(1)
                }
            }
        }
        Command::BenchEstop {
            robots,
            repetitions,
            out,
            json,
            net,
        } => {
            if robots == 0 || repetitions == 0 {
                eprintln!("error: --robots and --repetitions must be at least 1");
                return ExitCode::from(2);
            }
            match fleet::bench_estop::run(robots, repetitions, &out, &net) {
                Ok(r) => {
                    println!(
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
                            eprintln!("error: writing {}: {e}", p.display());
                            return ExitCode::from(2);
                        }
                    }
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: {e}");
                    ExitCode::from(1)
                }
            }
        }
        Command::Schema { out } => match schema(&out) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::from(1)
            }
        },
        Command::BenchScale {
            robots,
            topologies,
            steps,
            method,
            threads,
            out,
        } => match bench_scale(&robots, &topologies, steps, &method, threads, &out) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::from(1)
            }
        },
        Command::Scenario(ScenarioKind::Circle {
            robots,
            topology,
            pinning,
            seed,
        }) => match fleet::generate::circle(fleet::generate::Circle {
            robots,
            topology,
            pinning,
            seed,
        }) {
            Ok(text) => {
                print!("{text}");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(2)
            }
        },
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
                    eprintln!("error: {e:#}");
                    ExitCode::from(1)
                }
            }
        }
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
            let methods = match parse_methods(methods, &s) {
                Ok(m) => m,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            };
            let rec = record.then_some(!no_rrd);
            match run_experiment(&s, &scenario, &out, &methods, steps, quiet, rec) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::from(1)
                }
            }
        }
        Command::Sweep {
            scenario,
            set,
            monte_carlo,
            vary_disturbances,
            position_range,
            heading_range,
            amplitude_range,
            seed,
            pair,
            methods,
            steps,
            threads,
            out,
            quiet,
        } => {
            let s = match load(&scenario) {
                Ok(s) => s,
                Err(code) => return code,
            };
            let bad = |e: String| {
                eprintln!("error: {e}");
                ExitCode::from(2)
            };
            let methods = match parse_methods(methods, &s) {
                Ok(m) => m,
                Err(e) => return bad(e),
            };
            let pair = match parse_methods(Some(pair), &s) {
                Ok(p) if p.len() == 2 => (p[0], p[1]),
                Ok(_) => return bad("--pair takes two methods, e.g. ADRFC,CM4".into()),
                Err(e) => return bad(e.replace("--methods", "--pair")),
            };
            let ranges = fleet::study::Ranges {
                position: position_range,
                heading: heading_range,
                amplitude: amplitude_range,
                vary_disturbances,
            };
            if !(ranges.position >= 0.0
                && ranges.heading >= 0.0
                && (0.0..1.0).contains(&ranges.amplitude))
            {
                return bad("--position-range and --heading-range must be at least 0, --amplitude-range in [0, 1)".into());
            }
            let threads = threads.unwrap_or_else(fleet::world::cores).max(1);
            let steps = steps.unwrap_or(u64::from(s.steps));
            let study = match (set.is_empty(), monte_carlo) {
                (false, None) => {
                    let mut axes = Vec::new();
                    for a in &set {
                        match fleet::study::Axis::parse(a) {
                            Ok(a) => axes.push(a),
                            Err(e) => return bad(format!("--set {e}")),
                        }
                    }
                    Study::Grid(axes)
                }
                (true, Some(n)) if n >= 2 => Study::MonteCarlo(n),
                (true, Some(_)) => return bad("--monte-carlo needs at least 2 draws".into()),
                (true, None) => {
                    return bad(
                        "give --set PATH=V1,V2,... (a sensitivity grid) or --monte-carlo N".into(),
                    )
                }
                (false, Some(_)) => return bad("--set and --monte-carlo do not go together".into()),
            };
            let opts = SweepOpts {
                methods,
                steps,
                threads,
                out,
                quiet,
                seed: seed.unwrap_or(s.seed),
                ranges,
                pair,
            };
            match run_study(&s, &scenario, &study, &opts) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("error: {e:#}");
                    if e.downcast_ref::<fleet::study::StudyError>()
                        .is_some_and(|e| matches!(e, fleet::study::StudyError::Setting(_)))
                    {
                        ExitCode::from(2)
                    } else {
                        ExitCode::from(1)
                    }
                }
            }
        }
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
            let methods = match methods {
                None => vec![Method::Adrfc, Method::Cm4],
                Some(m) => match parse_methods(Some(m), &s) {
                    Ok(m) => m,
                    Err(e) => {
                        eprintln!("error: {e}");
                        return ExitCode::from(2);
                    }
                },
            };
            match run_sweep(&s, &scenario, &out, methods, steps, quiet) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::from(1)
                }
            }
        }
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
                    eprintln!("error: {e:#}");
                    ExitCode::from(1)
                }
            }
        }
        Command::Resim {
            file,
            scenario,
            method,
            out,
        } => match resim(
            &file,
            scenario.as_deref(),
            method.as_deref(),
            out.as_deref(),
        ) {
            Ok(code) => code,
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::from(1)
            }
        },
    }
}

fn resim(
    file: &Path,
    scenario: Option<&Path>,
    method: Option<&str>,
    out: Option<&Path>,
) -> anyhow::Result<ExitCode> {
    let rec = recorder::read::load(file)?;
    if let Some(cut) = &rec.truncated {
        eprintln!(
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
    let name = match method {
        Some(m) => m.to_owned(),
        None => rec
            .metadata
            .get(recorder::sink::meta::METHOD)
            .cloned()
            .with_context(|| {
                format!("{} names no method; give one with --method", file.display())
            })?,
    };
    let method = Method::ALL
        .into_iter()
        .find(|m| m.name().eq_ignore_ascii_case(&name))
        .with_context(|| format!("unknown method `{name}` (known: ADRFC, CM1..CM6)"))?;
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
    eprintln!(
        "re-simulating {} step traces of {} with {} controllers from {origin}",
        traces.len(),
        file.display(),
        method.name()
    );
    let r = fleet::resim::run(&s, &d, method, &traces)?;
    println!(
        "{:>6} {:>7} {:>9} {:>12} {:>12}  first difference",
        "robot", "steps", "differing", "max |dv|", "max |dw|"
    );
    for rr in &r.robots {
        let first = rr.first.as_ref().map_or("none".to_owned(), |d| {
            format!(
                "step {} field {}: recorded {} re-simulated {}",
                d.step, d.field, d.recorded, d.resimulated
            )
        });
        println!(
            "{:>6} {:>7} {:>9} {:>12.3e} {:>12.3e}  {first}",
            rr.robot, rr.steps, rr.differing_steps, rr.max_abs_dv, rr.max_abs_dw
        );
        if let Some(why) = &rr.stopped {
            println!("       stopped: {why}");
        }
    }
    match r.first() {
        None => println!("no differences"),
        Some(d) => println!(
            "first difference: robot {} step {} field {}",
            d.robot, d.step, d.field
        ),
    }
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
fn anatomy(
    file: &Path,
    method: &str,
    draw: Option<u64>,
    seed: Option<u64>,
    vary_disturbances: bool,
    steps: Option<u64>,
    out: &Path,
    against: Option<&Path>,
) -> anyhow::Result<()> {
    let method = Method::ALL
        .into_iter()
        .find(|m| m.name().eq_ignore_ascii_case(method))
        .with_context(|| format!("unknown method `{method}` (known: ADRFC, CM1..CM6)"))?;
    let take_apart = |file: &Path| -> anyhow::Result<(Scenario, fleet::anatomy::Anatomy)> {
        let s = Scenario::from_file(file)?;
        let s = match draw {
            Some(i) => fleet::study::draw(
                &s,
                &fleet::study::Ranges {
                    vary_disturbances,
                    ..fleet::study::Ranges::default()
                },
                seed.unwrap_or(s.seed),
                i,
            ),
            None => s,
        };
        let d = fleet::study::design_of(&s).map_err(anyhow::Error::msg)?;
        let a = fleet::anatomy::run(&s, &d, method, steps.unwrap_or(u64::from(s.steps)))?;
        Ok((s, a))
    };
    let (s, a) = take_apart(file)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    std::fs::write(out.join("anatomy.csv"), fleet::anatomy::csv(&a))?;
    let mut table = format!(
        "`{}`: {}",
        file.display(),
        fleet::anatomy::summary_table(&a)
    );
    let most = a
        .robots
        .iter()
        .max_by_key(|r| r.fallback_steps)
        .context("no robot")?;
    let until = most.last_fallback.map_or(200, |k| (k + 50).max(200));
    let svg = match against {
        Some(other) => {
            let (t, b) = take_apart(other)?;
            std::fs::write(out.join("anatomy-against.csv"), fleet::anatomy::csv(&b))?;
            table.push_str(&format!(
                "\n`{}`: {}",
                other.display(),
                fleet::anatomy::summary_table(&b)
            ));
            fleet::anatomy::figure(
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
            fleet::anatomy::figure(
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
    print!("{table}");
    eprintln!("fleet anatomy: {} rows in {}", a.rows.len(), out.display());
    Ok(())
}

fn load(path: &Path) -> Result<Scenario, ExitCode> {
    Scenario::from_file(path).map_err(|e| {
        eprintln!("error: {e}");
        ExitCode::from(2)
    })
}

fn bench(s: &Scenario, file: &Path, repeats: usize, out: Option<&Path>) -> anyhow::Result<()> {
    let d = design::run(s)
        .with_context(|| format!("design of {}", file.display()))?
        .certified(s);
    eprintln!("benchmarking (ADRFC run, {repeats} solves per recorded problem and form, then every method)...");
    let r = fleet::bench::run(s, &d, repeats)?;
    let row = |name: &str, st: &fleet::bench::Stats| {
        println!(
            "{name:<34} {:>7} {} {} {} {}",
            st.samples,
            cell(st.median_us, 10, 1),
            cell(st.p90_us, 10, 1),
            cell(st.mean_us, 10, 1),
            cell(st.max_us, 10, 1)
        );
    };
    println!(
        "{:<34} {:>7} {:>10} {:>10} {:>10} {:>10}",
        "us", "n", "median", "p90", "mean", "max"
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
    let paths = |name: &str, p: &fleet::bench::Paths| {
        println!(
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
    println!(
        "the ADRFC run: {} of all {} solves (full and relaxed) by the fast path",
        r.fast_path_solves.0, r.fast_path_solves.1
    );
    println!(
        "experiment: {} methods x {} steps in {:.2} s",
        r.experiment_methods, r.experiment_steps, r.experiment_seconds
    );
    if let Some(p) = out {
        std::fs::write(p, serde_json::to_vec_pretty(&r)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

fn bench_scale(
    robots: &[usize],
    topologies: &[fleet::generate::Topology],
    steps: u64,
    method: &str,
    threads: Option<usize>,
    out: &Path,
) -> anyhow::Result<()> {
    let method = Method::ALL
        .into_iter()
        .find(|m| m.name().eq_ignore_ascii_case(method.trim()))
        .ok_or_else(|| {
            anyhow::anyhow!(
                "--method: unknown method `{method}` (known: ADRFC, CM1, CM2, CM3, CM4, CM5, CM6)"
            )
        })?;
    let threads = threads.unwrap_or_else(fleet::world::cores);
    anyhow::ensure!(threads >= 1, "--threads must be at least 1");
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    eprintln!(
        "bench-scale: {} cases of {steps} steps of {}, each on 1 and {threads} threads",
        robots.len() * topologies.len(),
        method.name()
    );
    let r = fleet::bench_scale::run(topologies, robots, steps, method, threads, |c| {
        eprintln!(
            "  {} {:>3} robots: design {:.2} s, {} steps in {:.2} s on 1 thread, {:.2} s on {threads}; {}",
            c.topology,
            c.robots,
            c.design_s,
            c.steps.min(fleet::bench_scale::TIMED_STEPS),
            c.wall_1_s,
            c.wall_n_s,
            c.convergence_step
                .map_or("not converged".to_owned(), |s| format!("converged at {s}"))
        )
    })?;
    let md = fleet::bench_scale::markdown(&r);
    print!("{md}");
    let p = out.join("scale.md");
    std::fs::write(&p, &md).with_context(|| format!("writing {}", p.display()))?;
    let p = out.join("results.json");
    std::fs::write(&p, serde_json::to_vec_pretty(&r)?)
        .with_context(|| format!("writing {}", p.display()))?;
    eprintln!(
        "wrote {} and {}",
        out.join("scale.md").display(),
        p.display()
    );
    Ok(())
}

/// Milliseconds of an optional number of seconds, `-` when there is none.
fn ms(s: Option<f64>) -> String {
    cell(s.map(|s| s * 1e3), 0, 1)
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

fn fuzz_bench(
    s: &Scenario,
    inputs: u64,
    only: Option<&str>,
    seed: u64,
    threads: usize,
    out: Option<&Path>,
) -> anyhow::Result<bool> {
    use fleet::fuzz_bench::{run_target, targets, Row};
    let scratch = std::env::temp_dir().join(format!("adrfc-fuzz-{}", std::process::id()));
    let names: Vec<String> = targets(s, &scratch)?
        .into_iter()
        .map(|t| t.name)
        .filter(|n| only.is_none_or(|o| n.contains(o)))
        .collect();
    if names.is_empty() {
        anyhow::bail!("--only {}: no decoder of that name", only.unwrap_or(""));
    }
    eprintln!(
        "fuzz-bench: {} decoders x {inputs} inputs on {threads} thread(s), seed {seed}",
        names.len()
    );
    // A caught panic is counted, not printed.
    std::panic::set_hook(Box::new(|_| {}));
    let t0 = Instant::now();
    let threads = threads.clamp(1, names.len());
    let mut rows: Vec<Row> = std::thread::scope(|scope| -> anyhow::Result<Vec<Row>> {
        let handles: Vec<_> = (0..threads)
            .map(|w| {
                let names = &names;
                let scratch = scratch.join(w.to_string());
                scope.spawn(move || -> anyhow::Result<Vec<Row>> {
                    // Each thread builds its own decoders (they hold state and are not Send).
                    let mut mine = Vec::new();
                    for (i, mut t) in targets(s, &scratch)?
                        .into_iter()
                        .filter(|t| names.contains(&t.name))
                        .enumerate()
                    {
                        if i % threads != w {
                            continue;
                        }
                        let started = Instant::now();
                        let name = t.name.clone();
                        let row = run_target(&mut t, inputs, seed, |done| {
                            if done % 5_000_000 == 0 && done < inputs {
                                eprintln!(
                                    "  {name:<22} {done}/{inputs} ({:.0} s)",
                                    started.elapsed().as_secs_f64()
                                );
                            }
                        });
                        eprintln!(
                            "  {:<22} {} inputs, {} panics, {} broken, {:.0} inputs/s",
                            row.name, row.inputs, row.panics, row.violations, row.inputs_per_second
                        );
                        mine.push(row);
                    }
                    Ok(mine)
                })
            })
            .collect();
        let mut all = Vec::new();
        for h in handles {
            all.extend(
                h.join()
                    .map_err(|_| anyhow::anyhow!("a bench thread died"))??,
            );
        }
        Ok(all)
    })?;
    let _ = std::panic::take_hook();
    rows.sort_by_key(|r| names.iter().position(|n| *n == r.name));
    let _ = std::fs::remove_dir_all(&scratch);
    print!("{}", fleet::fuzz_bench::table(&rows));
    let bad: Vec<&Row> = rows
        .iter()
        .filter(|r| r.panics + r.violations > 0)
        .collect();
    for r in &bad {
        println!(
            "{}: {} panics, {} broken invariants; first: {}",
            r.name,
            r.panics,
            r.violations,
            r.first_failure.as_deref().unwrap_or("?")
        );
    }
    println!(
        "{} inputs in {:.0} s (wall), peak memory {} MB",
        rows.iter().map(|r| r.inputs).sum::<u64>(),
        t0.elapsed().as_secs_f64(),
        fleet::fuzz_bench::peak_rss_kb()
            .map_or("?".into(), |k| format!("{:.0}", k as f64 / 1024.0))
    );
    if let Some(p) = out {
        std::fs::write(p, serde_json::to_vec_pretty(&rows)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(bad.is_empty())
}

/// The scenario's offline design, refused unless every certificate passes.
fn certified_design(
    s: &Scenario,
    file: &Path,
) -> anyhow::Result<(design::Design, controller::certified::Certified)> {
    let full = design::run(s).with_context(|| format!("design of {}", file.display()))?;
    if !full.all_certificates_pass() {
        anyhow::bail!(
            "the design of {} fails its certificates; run `design {}` for the report",
            file.display(),
            file.display()
        );
    }
    let d = full.certified(s);
    Ok((full, d))
}

enum Study {
    Grid(Vec<fleet::study::Axis>),
    MonteCarlo(u64),
}

struct SweepOpts {
    methods: Vec<Method>,
    steps: u64,
    threads: usize,
    out: PathBuf,
    quiet: bool,
    seed: u64,
    ranges: fleet::study::Ranges,
    pair: (Method, Method),
}

fn study_bar(quiet: bool) -> ProgressBar {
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

fn run_study(s: &Scenario, file: &Path, study: &Study, o: &SweepOpts) -> anyhow::Result<()> {
    use fleet::study;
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
    print!("{table}");
    for (name, bytes) in files {
        let p = o.out.join(&name);
        std::fs::write(&p, bytes).with_context(|| format!("writing {}", p.display()))?;
    }
    eprintln!(
        "{runs} runs of {} steps on {} thread(s) in {:.1} s; wrote {}",
        o.steps,
        o.threads,
        t0.elapsed().as_secs_f64(),
        o.out.display()
    );
    Ok(())
}

fn run_sweep(
    s: &Scenario,
    file: &Path,
    out: &Path,
    methods: Vec<Method>,
    steps: Option<u64>,
    quiet: bool,
) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let (_, d) = certified_design(s, file)?;
    let plan = fleet::sweep::SweepPlan {
        methods,
        ..fleet::sweep::SweepPlan::standard(steps.unwrap_or(u64::from(s.steps)))
    };
    let results = fleet::sweep::run(s, &d, &plan, |i, n, r| {
        if !quiet {
            eprintln!(
                "[{i:>2}/{n}] {:<5} {:<28} {}",
                r.method,
                r.case.label(),
                r.metrics
                    .convergence_step
                    .map_or("not converged".into(), |k| format!("converged at step {k}"))
            );
        }
    })?;
    let table = fleet::sweep::table(&results);
    print!("{table}");
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    for (name, bytes) in [
        ("table.md", table.into_bytes()),
        ("results.json", serde_json::to_vec(&results)?),
        ("sweep.svg", fleet::sweep::figure(&results).into_bytes()),
    ] {
        let p = out.join(name);
        std::fs::write(&p, bytes).with_context(|| format!("writing {}", p.display()))?;
    }
    eprintln!(
        "{} cases in {:.1} s; wrote {}/table.md, results.json, sweep.svg",
        plan.cases().len(),
        t0.elapsed().as_secs_f64(),
        out.display()
    );
    Ok(())
}

fn run_experiment(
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
    if let Some(rrd) = record {
        let names: Vec<&str> = methods.iter().map(|m| m.name()).collect();
        println!(
            "recorded {}/{{{}}}.mcap{}",
            out.display(),
            names.join(","),
            if rrd { " and .rrd" } else { "" }
        );
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn up(
    s: &Scenario,
    file: &Path,
    clock: interfaces::clock::Clock,
    method: &str,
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
) -> anyhow::Result<ExitCode> {
    use std::sync::atomic::AtomicBool;
    for (flag, x) in [
        ("--go-timeout", go_timeout),
        ("--cmd-timeout", cmd_timeout),
        ("--deadline", deadline),
    ] {
        if !(x.is_finite() && x > 0.0) {
            anyhow::bail!(
                "{flag} must be a positive number of seconds (or fraction of Ts), not {x}"
            );
        }
    }
    if clock == interfaces::clock::Clock::Stepped && s.camera.dropout.get() > 0.0 {
        anyhow::bail!("{}: camera.dropout must be 0 with the stepped clock (a lost pose means no command, and the next frame would wait for it forever)", file.display());
    }
    use std::sync::Arc;
    let method = Method::ALL
        .into_iter()
        .find(|m| m.name().eq_ignore_ascii_case(method))
        .with_context(|| format!("--method: unknown method `{method}` (known: ADRFC, CM1..CM6)"))?;
    if s.online.nash_stop == interfaces::config::NashStop::Fleet {
        anyhow::bail!("{}: online.nash_stop = \"fleet\" is a lockstep option; the live stack stops by neighbourhood", file.display());
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    // The design: made here, or given and checked against the scenario like a controller would.
    let design_path = match design_file {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            controller::certified::Certified::from_design_json(s, &text, &p.display().to_string())?;
            p.to_path_buf()
        }
        None => {
            let t0 = Instant::now();
            let d = design::run(s).with_context(|| format!("design of {}", file.display()))?;
            if !d.all_certificates_pass() {
                anyhow::bail!(
                    "the design of {} fails its certificates; run `design {}` for the report",
                    file.display(),
                    file.display()
                );
            }
            let p = out.join("design.json");
            std::fs::write(
                &p,
                serde_json::to_string_pretty(&d.to_json(s, t0.elapsed().as_secs_f64()))?,
            )
            .with_context(|| format!("writing {}", p.display()))?;
            eprintln!(
                "fleet up: designed {} in {:.2} s, every certificate passes: {}",
                s.name,
                t0.elapsed().as_secs_f64(),
                p.display()
            );
            p
        }
    };
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("installing signal handlers")?;
    }
    let net_host = net.host.clone();
    if manifest.as_ref().is_some_and(|m| m.security.enabled) {
        // The TLS handshakes the router (or a client) refuses, with the reason, in this log
        // (RUST_LOG, when set, was applied at the start and wins).
        zenoh::init_log_from_env_or("zenoh_link_tls=warn");
    }
    let cfg = fleet::up::UpConfig {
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
        bin_dir: fleet::up::bin_dir(),
        rendered_camera: rendered,
        host: net_host.clone(),
        manifest,
    };
    if let (Some(m), Some(h)) = (&cfg.manifest, &net_host) {
        if *h != m.ground {
            let dead = fleet::up::host_agent(&cfg, s, stop)?;
            for d in &dead {
                eprintln!("fleet up: {d}");
            }
            return Ok(if dead.is_empty() {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            });
        }
    }
    let outcome = match fleet::up::run(&cfg, s, stop) {
        Ok(o) => o,
        Err(e @ fleet::up::UpError::NoGo { .. }) => {
            eprintln!("fleet up: {e}");
            return Ok(ExitCode::from(3));
        }
        Err(e) => return Err(e.into()),
    };
    eprintln!(
        "fleet up: stopped after {} complete steps ({:.2} s from the start signal); recording {}",
        outcome.completed_steps,
        outcome.run_seconds,
        outcome.recording.display()
    );
    let mut failed = false;
    for d in &outcome.dead {
        eprintln!("fleet up: {d}");
        failed = true;
    }
    let code = report(&outcome.recording, Some(file), None)?;
    if code != ExitCode::SUCCESS {
        failed = true;
    }
    Ok(if failed && !outcome.interrupted {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

fn report(file: &Path, scenario: Option<&Path>, out: Option<&Path>) -> anyhow::Result<ExitCode> {
    let rec = recorder::read::load(file)?;
    if let Some(cut) = &rec.truncated {
        eprintln!(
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
    let r = fleet::report::of_recording(&s, &rec);
    let method = rec
        .metadata
        .get(recorder::sink::meta::METHOD)
        .cloned()
        .unwrap_or_else(|| "run".to_owned());
    let results = experiment::Results {
        scenario: s.name.clone(),
        steps: r.complete_steps,
        rule: fleet::metrics::Rule::of(&s),
        methods: [(
            method.clone(),
            experiment::MethodResult {
                metrics: r.metrics.clone(),
                series: r.series.clone(),
            },
        )]
        .into_iter()
        .collect(),
        order: vec![method],
    };
    print!("{}", experiment::table(&results));
    let per: Vec<String> = r
        .steps_per_robot
        .iter()
        .map(|(id, n)| format!("robot {id}: {n}"))
        .collect();
    let span = match (r.steps.first(), r.steps.last()) {
        (Some(a), Some(b)) if r.steps.len() as u64 != b - a + 1 || *a != 0 => format!(
            " between steps {a} and {b} (the convergence step counts from step {a}: step {})",
            r.convergence_at.map_or("-".into(), |k| k.to_string())
        ),
        _ => String::new(),
    };
    println!(
        "{}: {} complete steps{span} (step traces per robot: {}){}",
        file.display(),
        r.complete_steps,
        per.join(", "),
        if r.undecodable > 0 {
            format!(", {} undecodable traces", r.undecodable)
        } else {
            String::new()
        }
    );
    if r.mismatched > 0 {
        println!(
            "{} step trace(s) not used: their body names another robot or sender than their key",
            r.mismatched
        );
    }
    if !r.faults.is_empty() {
        println!(
            "injected faults ([faults] of the scenario):\n{}",
            r.faults_text().trim_end()
        );
    }
    if let Some(p) = out {
        std::fs::write(p, serde_json::to_vec(&r)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    let rule = r.metrics.rule;
    Ok(match (r.metrics.convergence_step, r.metrics.below_from) {
        (Some(_), _) if r.complete_steps > 0 => ExitCode::SUCCESS,
        // E_f below the threshold at the end of a run shorter than the paper scenarios' length
        // (twice the hold): the rule cannot decide yet; said, and not a failure.
        (None, Some(_)) if r.complete_steps < 2 * u64::from(rule.hold) => {
            println!(
                "convergence not judged: E_f stays below {} from step {} to the end of {} complete \
                 steps, fewer than the {} the rule needs below it (experiment.convergence_hold); \
                 run at least {} steps to judge",
                rule.threshold,
                r.below_from_at.unwrap_or(0),
                r.complete_steps,
                rule.hold,
                2 * u64::from(rule.hold)
            );
            ExitCode::SUCCESS
        }
        _ => {
            println!(
                "the run did not converge: E_f does not stay below {} for the last {} of its {} \
                 complete steps",
                rule.threshold, rule.hold, r.complete_steps
            );
            ExitCode::from(1)
        }
    })
}

fn schema(out: &Path) -> anyhow::Result<()> {
    use interfaces::codec::{schema_name, schema_text};
    use interfaces::msg::*;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let all = [
        (schema_name::<Pose>(), schema_text::<Pose>()),
        (schema_name::<Command>(), schema_text::<Command>()),
        (schema_name::<Plan>(), schema_text::<Plan>()),
        (
            schema_name::<ControllerState>(),
            schema_text::<ControllerState>(),
        ),
        (schema_name::<Odom>(), schema_text::<Odom>()),
        (schema_name::<BridgeEvent>(), schema_text::<BridgeEvent>()),
        (
            schema_name::<ControllerEvent>(),
            schema_text::<ControllerEvent>(),
        ),
        (schema_name::<StepTrace>(), schema_text::<StepTrace>()),
    ];
    for (name, text) in &all {
        let p = out.join(format!("{name}.json"));
        std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))?;
    }
    println!("wrote {} schemas to {}", all.len(), out.display());
    Ok(())
}

fn bench_robust(
    file: &Path,
    runs: usize,
    delays: &[f64],
    steps: Option<u64>,
    out: &Path,
    net: interfaces::cli::NetArgs,
) -> anyhow::Result<()> {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    if delays
        .iter()
        .any(|d| !(d.is_finite() && *d >= 0.0 && *d < 1.0))
        || runs == 0
    {
        anyhow::bail!("--delays must be in [0, 1) s and --runs at least 1");
    }
    let text =
        std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
    let s = Scenario::from_file(file)?;
    let steps = steps.unwrap_or(u64::from(s.steps));
    // A run converges only with the rule's hold left after its convergence step, so a shorter
    // run could never count as converged.
    let needed = 2 * u64::from(s.experiment.convergence_hold);
    if steps < needed {
        anyhow::bail!(
            "--steps {steps} cannot show convergence: the rule needs E_f below the threshold for {} steps (experiment.convergence_hold of {}) after the convergence step; give at least {needed}",
            s.experiment.convergence_hold,
            file.display()
        );
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let d = design::run(&s).with_context(|| format!("design of {}", file.display()))?;
    if !d.all_certificates_pass() {
        anyhow::bail!("the design of {} fails its certificates", file.display());
    }
    let design_file = out.join("design.json");
    std::fs::write(&design_file, serde_json::to_string(&d.to_json(&s, 0.0))?)?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))?;
    }
    let mut rows = Vec::new();
    for &delay in delays {
        let dir = out.join(format!("delay-{:.0}ms", delay * 1e3));
        let scenario = fleet::bench_robust::write_scenario(&dir, &text, delay)?;
        let sd = Scenario::from_file(&scenario)?;
        let mut results = Vec::new();
        for run in 0..runs {
            if stop.load(Ordering::Relaxed) {
                anyhow::bail!("interrupted");
            }
            let cfg = fleet::up::UpConfig::bench(
                scenario.clone(),
                design_file.clone(),
                dir.join(format!("run{run}")),
                interfaces::clock::Clock::Realtime,
                steps,
                net.clone(),
            );
            let o = fleet::up::run(&cfg, &sd, Arc::clone(&stop))?;
            let rec = recorder::read::load(&o.recording)?;
            let r = fleet::report::of_recording(&sd, &rec);
            let e = &r.series.e_f;
            let mut tail = e[e.len() * 3 / 4..].to_vec();
            tail.sort_by(f64::total_cmp);
            let tail_median = tail.get(tail.len() / 2).copied().unwrap_or(f64::NAN);
            eprintln!(
                "bench-robust: pose delay {:.0} ms, run {}/{runs}: {}, E_f over the last quarter {tail_median:.4} (median){}",
                delay * 1e3,
                run + 1,
                r.convergence_at
                    .map_or("did not converge".into(), |k| format!("converged at step {k}")),
                if o.dead.is_empty() {
                    String::new()
                } else {
                    format!("; {}", o.dead.join("; "))
                }
            );
            results.push((r.convergence_at, tail_median, o.dead));
        }
        rows.push(fleet::bench_robust::row(delay, results));
    }
    let table = fleet::bench_robust::table(&rows, &s.name, steps);
    print!("{table}");
    std::fs::write(out.join("robust.md"), &table)?;
    std::fs::write(
        out.join("robust.json"),
        serde_json::to_string_pretty(&rows)?,
    )?;
    Ok(())
}

fn bench_live(
    s: &Scenario,
    file: &Path,
    steps: Option<u64>,
    out: &Path,
    json: Option<&Path>,
    net: interfaces::cli::NetArgs,
) -> anyhow::Result<ExitCode> {
    use interfaces::clock::Clock;
    use std::sync::atomic::AtomicBool;
    use std::sync::Arc;
    let steps = steps.unwrap_or(u64::from(s.steps));
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let d = design::run(s).with_context(|| format!("design of {}", file.display()))?;
    if !d.all_certificates_pass() {
        anyhow::bail!(
            "the design of {} fails its certificates; run `design {}` for the report",
            file.display(),
            file.display()
        );
    }
    let design_file = out.join("design.json");
    std::fs::write(&design_file, serde_json::to_string(&d.to_json(s, 0.0))?)
        .with_context(|| format!("writing {}", design_file.display()))?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("installing signal handlers")?;
    }
    let cfg = |clock: Clock, dir: &str| {
        fleet::up::UpConfig::bench(
            file.to_path_buf(),
            design_file.clone(),
            out.join(dir),
            clock,
            steps,
            net.clone(),
        )
    };
    let mut failed = false;
    eprintln!("bench-live: real-time run, {steps} steps");
    let rt = fleet::up::run(&cfg(Clock::Realtime, "realtime"), s, Arc::clone(&stop))?;
    for dd in &rt.dead {
        eprintln!("bench-live: {dd}");
        failed = true;
    }
    let rec = recorder::read::load(&rt.recording)?;
    let keys = recorder::convert::keys_of(&rec);
    let live = fleet::bench_live::analyse(
        &keys,
        rec.messages
            .iter()
            .map(|m| (m.topic.as_str(), m.log_time, m.data.as_slice())),
    );
    eprintln!("bench-live: stepped run, {steps} steps");
    let st = fleet::up::run(&cfg(Clock::Stepped, "stepped"), s, Arc::clone(&stop))?;
    for dd in &st.dead {
        eprintln!("bench-live: {dd}");
        failed = true;
    }
    let certified = d.certified(s);
    let t0 = Instant::now();
    fleet::world::run_method(s, &certified, Method::Adrfc, steps, |_, _| {})?;
    let lockstep = t0.elapsed().as_secs_f64();
    let q = |name: &str, x: &fleet::bench_live::Quantiles| {
        println!(
            "{name:<34} {:>7} {} {} {}",
            x.samples,
            cell(x.p50_ms, 9, 3),
            cell(x.p99_ms, 9, 3),
            cell(x.max_ms, 9, 3)
        );
    };
    println!(
        "{:<34} {:>7} {:>9} {:>9} {:>9}",
        "ms", "n", "p50", "p99", "max"
    );
    q("pose to command (real time)", &live.pose_to_command);
    q("Nash round (real time)", &live.nash_round);
    println!(
        "real time: {} commands, {} rounds per step, {} late plans, {} late steps",
        live.steps,
        cell(live.mean_rounds_per_step, 0, 2),
        live.late_plans,
        live.late_steps
    );
    println!(
        "stepped run {:.2} s, lockstep run {:.2} s: {:.1} times slower",
        st.run_seconds,
        lockstep,
        st.run_seconds / lockstep
    );
    if let Some(p) = json {
        let report = serde_json::json!({
            "steps": steps,
            "realtime": live,
            "stepped_seconds": st.run_seconds,
            "lockstep_seconds": lockstep,
        });
        std::fs::write(p, serde_json::to_vec_pretty(&report)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(if failed {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

/// `fleet arm | disarm | estop`: exit 0 when every bridge confirmed, 1 otherwise, 2 for errors.
fn order(o: fleet::ops::Order, timeout: f64, net: &interfaces::cli::NetArgs) -> ExitCode {
    if !(timeout.is_finite() && timeout > 0.0 && timeout <= 3600.0) {
        eprintln!(
            "error: --timeout must be a positive number of seconds up to 3600, not {timeout}"
        );
        return ExitCode::from(2);
    }
    let run = || -> anyhow::Result<fleet::ops::OrderOutcome> {
        let session = fleet::ops::open(&net.fleet_settings().map_err(anyhow::Error::msg)?)?;
        let issuer = net.issuer().map_err(anyhow::Error::msg)?;
        let out = fleet::ops::send(
            &session,
            &net.keys(),
            &issuer,
            o,
            &[],
            std::time::Duration::from_secs_f64(timeout),
        )?;
        let _ = zenoh::Wait::wait(session.close());
        Ok(out)
    };
    match run() {
        Ok(out) if out.missing.is_empty() && !out.confirmed.is_empty() => {
            println!(
                "fleet: {}: confirmed by {} base(s) {:?} in {:.0} ms",
                o.describe(),
                out.confirmed.len(),
                out.confirmed,
                out.seconds * 1e3
            );
            ExitCode::SUCCESS
        }
        Ok(out) if out.confirmed.is_empty() && out.missing.is_empty() => {
            let which = match o {
                fleet::ops::Order::Arm(Some(r)) | fleet::ops::Order::Disarm(Some(r)) => {
                    format!("robot {r}'s bridge is not")
                }
                _ => "no bridge is".to_owned(),
            };
            eprintln!(
                "fleet: {}: {which} up in namespace `{}` (no liveliness token seen)",
                o.describe(),
                net.namespace
            );
            ExitCode::from(1)
        }
        Ok(out) => {
            let still = if out.still_latched.is_empty() {
                String::new()
            } else {
                format!(
                    "; still latched by {} (engages this release had not seen: release again to undo them)",
                    out.still_latched
                        .iter()
                        .map(|r| r.to_string())
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            };
            eprintln!(
                "fleet: {}: NOT confirmed by robot(s) {:?} within {timeout} s (confirmed: {:?}){still}; refused orders are named in the bridges' events (`fleet status`)",
                o.describe(),
                out.missing,
                out.confirmed
            );
            ExitCode::from(1)
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn status(
    once: bool,
    json: bool,
    window: f64,
    net: &interfaces::cli::NetArgs,
) -> anyhow::Result<()> {
    use std::io::IsTerminal as _;
    use std::time::Duration;
    if json && !once {
        anyhow::bail!("--json prints one snapshot: use it with --once");
    }
    if !(window.is_finite() && window > 0.0 && window <= 3600.0) {
        anyhow::bail!("--window must be a positive number of seconds up to 3600, not {window}");
    }
    let session = fleet::ops::open(&net.fleet_settings().map_err(anyhow::Error::msg)?)?;
    let (rx, _subs) =
        fleet::status::subscribe(&session, &net.keys()).map_err(anyhow::Error::msg)?;
    let mut view = fleet::status::View::default();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, std::sync::Arc::clone(&stop))?;
    }
    let tty = std::io::stdout().is_terminal();
    let start = Instant::now();
    let mut last = None::<Instant>;
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        if let Ok(i) = rx.recv_timeout(Duration::from_millis(50)) {
            view.absorb(i, Instant::now());
        }
        while let Ok(i) = rx.try_recv() {
            view.absorb(i, Instant::now());
        }
        if once {
            if start.elapsed().as_secs_f64() >= window {
                let rows = view.rows(Instant::now());
                if json {
                    println!(
                        "{}",
                        serde_json::to_string_pretty(
                            &serde_json::json!({ "components": rows, "mismatched": view.mismatched })
                        )?
                    );
                } else {
                    print!("{}", fleet::status::render(&rows, tty));
                    if view.mismatched > 0 {
                        println!(
                            "{} heartbeat(s) or status(es) not believed: their body disagrees with their key",
                            view.mismatched
                        );
                    }
                }
                break;
            }
        } else if last.is_none_or(|t| t.elapsed() >= Duration::from_millis(500)) {
            last = Some(Instant::now());
            let table = fleet::status::render(&view.rows(Instant::now()), tty);
            if tty {
                // Home and clear: the table refreshes in place.
                print!("\x1b[H\x1b[2J{table}");
            } else {
                println!("{table}");
            }
            use std::io::Write as _;
            let _ = std::io::stdout().flush();
        }
    }
    let _ = zenoh::Wait::wait(session.close());
    Ok(())
}

fn mavlink(a: MavlinkArgs) -> anyhow::Result<()> {
    let net = &a.net;
    if let Some(file) = &a.keygen {
        let pass = fleet::mavlink_sign::write_new_key(file, a.force)?;
        println!(
            "fleet mavlink: wrote a new signing passphrase to {} (mode 600).\n  QGroundControl: Application Settings > MAVLink > signing key: {pass}\n  MAVProxy: signing setup {pass}\n  pymavlink: mav.setup_signing(hashlib.sha256(b\"{pass}\").digest(), sign_outgoing=True)\n  the gateway: fleet mavlink --key {}",
            file.display(),
            file.display()
        );
        return Ok(());
    }
    let (lat, lon, alt, heading) = (a.lat, a.lon, a.alt, a.heading);
    if !(lat.abs() < 89.0 && lon.abs() <= 180.0 && alt.is_finite() && heading.is_finite()) {
        anyhow::bail!("--lat must be within (-89, 89) degrees and --lon within [-180, 180] (got {lat}, {lon}); --alt and --heading finite");
    }
    let target = fleet::mavlink_gw::parse_url(&a.url)?;
    let manifest = net.manifest().map_err(anyhow::Error::msg)?;
    let key = if a.insecure {
        None
    } else {
        let file = a
            .key
            .clone()
            .or_else(|| manifest.as_ref().map(|m| m.mavlink_key()))
            .context("a signing key is needed: --key FILE (make one with `fleet mavlink --keygen FILE`, or `fleet certs` with a manifest), or --insecure to run unsigned on loopback")?;
        Some(
            fleet::mavlink_sign::read_key(&file)
                .with_context(|| format!("reading the signing key {}", file.display()))?,
        )
    };
    let bind = match a.bind {
        Some(b) => b,
        None => fleet::mavlink_gw::local_address_towards(target)?,
    };
    let gcs = if a.gcs.is_empty() {
        vec![target]
    } else {
        a.gcs.clone()
    };
    if a.allow_release_and_arm && manifest.is_some() {
        anyhow::bail!("--allow-release-and-arm is for a gateway without a manifest: with --manifest, its [mavlink] allow_release_and_arm decides (every host reads the same file)");
    }
    let policy = fleet::mavlink_gw::Policy {
        allow_release_and_arm: a.allow_release_and_arm
            || manifest
                .as_ref()
                .is_some_and(|m| m.mavlink.allow_release_and_arm),
    };
    let state_file = a
        .state_dir
        .clone()
        .or_else(interfaces::cli::default_state_dir)
        .map(|d| d.join(format!("{}-mavlink.json", net.keys().namespace())));
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, std::sync::Arc::clone(&stop))?;
    }
    let cfg = fleet::mavlink_gw::GatewayConfig {
        url: a.url,
        bind,
        gcs,
        key,
        link_id: a.link_id,
        policy,
        origin: fleet::mavlink_gw::GeoOrigin {
            lat_deg: lat,
            lon_deg: lon,
            alt_m: alt,
            heading_deg: heading,
        },
        keys: net.keys(),
        issuer: net.issuer().map_err(anyhow::Error::msg)?,
        state_file,
        net: net.fleet_settings().map_err(anyhow::Error::msg)?,
    };
    fleet::mavlink_gw::check_config(&cfg)?;
    fleet::mavlink_gw::run(&cfg, stop)?;
    Ok(())
}
