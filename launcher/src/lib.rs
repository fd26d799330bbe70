//! `fleet up`: the live stack of a scenario on one machine, as separate OS processes on the
//! one-machine rendezvous: a simulated bridge and a controller per robot, the simulated camera
//! and the recorder. Go/no-go before the first frame (every liveliness token present), a live
//! table while it runs, and an orderly stop: the bases first, then the recorder, then the rest.

use interfaces::cli::NetArgs;
use interfaces::clock::Clock;
use interfaces::codec;
use interfaces::config::{Method, Scenario};
use interfaces::keys::Stream;
use interfaces::manifest::{CameraSource, ComponentSpec, Manifest};
use interfaces::msg::{
    BridgeEvent, BridgeEventKind, Command, ControlMode, ControllerEvent, ControllerEventKind,
    ControllerState, Pose, SafetyAction,
};
use interfaces::Component;
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::fs::File;
use std::io::IsTerminal;
use std::os::unix::process::CommandExt as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command as Process, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{channel, Receiver};
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// What `fleet up` runs.
#[derive(Debug, Clone)]
pub struct UpConfig {
    pub scenario_file: PathBuf,
    pub design_file: PathBuf,
    pub out: PathBuf,
    pub clock: Clock,
    pub method: Method,
    pub steps: u64,
    pub rrd: bool,
    pub rerun_spawn: bool,
    pub net: NetArgs,
    /// How long go/no-go waits for every component.
    pub go_timeout: Duration,
    /// The bridges' watchdog: a base stops when no valid command arrived for this long (s).
    pub cmd_timeout: f64,
    /// The controllers' step deadline, as a fraction of Ts (real time).
    pub deadline: f64,
    /// Where the component binaries are.
    pub bin_dir: PathBuf,
    /// A camera config: the camera renders the true poses through it and localises them with
    /// the AprilTag pipeline (`camera-localizer sim --rendered`).
    pub rendered_camera: Option<PathBuf>,
    /// A fleet manifest: the components, their hosts and options, and the network come from
    /// it (`net.manifest` names its file, `net.on_one_machine` says whether every host is this
    /// machine).
    pub manifest: Option<Manifest>,
    /// With a manifest: start only this host's components (the ground host's launcher also
    /// holds the router and waits for every component, wherever it runs); None: all of them.
    pub host: Option<String>,
}

impl UpConfig {
    /// A benchmark's run on this machine: ADRFC, no Rerun file, the default go timeout,
    /// command timeout and deadline, the binaries beside this one, no manifest.
    pub fn bench(
        scenario_file: PathBuf,
        design_file: PathBuf,
        out: PathBuf,
        clock: Clock,
        steps: u64,
        net: NetArgs,
    ) -> UpConfig {
        UpConfig {
            scenario_file,
            design_file,
            out,
            clock,
            method: Method::Adrfc,
            steps,
            rrd: false,
            rerun_spawn: false,
            net,
            go_timeout: Duration::from_secs(30),
            cmd_timeout: 0.12,
            deadline: 0.8,
            bin_dir: bin_dir(),
            rendered_camera: None,
            manifest: None,
            host: None,
        }
    }
}

/// How a run ended.
#[derive(Debug, Clone, Default)]
pub struct UpOutcome {
    /// Components that died or lost their token, with why.
    pub dead: Vec<String>,
    /// The last step every controller sent a command for.
    pub completed_steps: u64,
    pub interrupted: bool,
    pub recording: PathBuf,
    /// Seconds from the start signal to the last step's commands.
    pub run_seconds: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum UpError {
    #[error("{0} not found next to fleet ({1}); build the workspace (cargo build --release) so that every binary is in the same folder")]
    NoBinary(String, String),
    #[error("starting {0}: {1}")]
    Spawn(String, std::io::Error),
    #[error("{0}")]
    Io(String),
    #[error("Zenoh: {0}")]
    Zenoh(String),
    #[error("no-go after {seconds:.0} s: {missing}")]
    NoGo { seconds: f64, missing: String },
    #[error("{0}")]
    Refused(String),
}

struct Component_ {
    name: String,
    /// The liveliness token it declares: (system, component).
    token: (u16, Component),
    /// None for a component another host runs.
    child: Option<Child>,
    /// The host that runs it, when it is not this one.
    remote: Option<String>,
    log: PathBuf,
    exited: Option<String>,
    /// How it was started (for the restart after an injected crash).
    bin: String,
    args: Vec<String>,
    restarts: u32,
}

/// A component to start: on this machine, or (`host`) on the host the manifest puts it on.
struct Planned {
    name: String,
    bin: &'static str,
    args: Vec<String>,
    /// The liveliness token it declares: (system, component).
    token: (u16, Component),
    /// What it waits for before its first step or frame (SYSTEM/COMPONENT).
    wait_for: Vec<String>,
    /// The manifest's host of it (None: no manifest).
    host: Option<String>,
}

/// The folder of the run (`--out`) where simulated bases keep their e-stop latch.
pub const SIM_STATE_DIR: &str = "state";

/// Every component of the run, in start order: the recorder first, then per robot its bridge
/// and controller, then the camera (it starts the run once every controller is ready).
fn plan(cfg: &UpConfig, s: &Scenario) -> Vec<Planned> {
    let scenario = cfg.scenario_file.display().to_string();
    let design = cfg.design_file.display().to_string();
    let clock = cfg.clock.to_string();
    let recording = cfg.out.join("run.mcap");
    let recorder = |rrd: bool| {
        let mut a = vec![
            "record".to_owned(),
            "--out".to_owned(),
            recording.display().to_string(),
            "--scenario".to_owned(),
            scenario.clone(),
            "--design".to_owned(),
            design.clone(),
            "--method".to_owned(),
            cfg.method.name().to_owned(),
        ];
        if rrd {
            a.extend([
                "--rrd".to_owned(),
                cfg.out.join("run.rrd").display().to_string(),
            ]);
        }
        if cfg.rerun_spawn {
            a.push("--rerun-spawn".to_owned());
        }
        a
    };
    let bridge = |id: u16, port: Option<&str>, cmd_timeout: f64| {
        let mut a = vec!["run".to_owned(), "--robot".into(), id.to_string()];
        match port {
            Some(p) => a.extend(["--port".to_owned(), p.to_owned()]),
            None => a.extend([
                "--sim".to_owned(),
                "--scenario".into(),
                scenario.clone(),
                "--clock".into(),
                clock.clone(),
            ]),
        }
        a.extend(["--cmd-timeout".to_owned(), cmd_timeout.to_string()]);
        if port.is_none() {
            // Named choice: a simulated base is a new base each run, so its e-stop latch
            // lives in the run's folder (cleared when the run starts); a real base keeps its
            // latch in its host's state directory across runs.
            a.extend([
                "--state-dir".to_owned(),
                cfg.out.join(SIM_STATE_DIR).display().to_string(),
            ]);
        }
        a
    };
    let controller = |id: u16, deadline: f64| {
        vec![
            "run".to_owned(),
            "--robot".into(),
            id.to_string(),
            "--scenario".into(),
            scenario.clone(),
            "--design".into(),
            design.clone(),
            "--method".into(),
            cfg.method.name().into(),
            "--clock".into(),
            clock.clone(),
            "--deadline".into(),
            deadline.to_string(),
        ]
    };
    // What a controller publishes to: its base, its neighbours, the recorder.
    let controller_waits = |id: u16| -> Vec<String> {
        std::iter::once(format!("{id}/robot-bridge"))
            .chain(
                s.neighbours(id)
                    .into_iter()
                    .map(|j| format!("{j}/controller")),
            )
            .chain(std::iter::once("0/recorder".to_owned()))
            .collect()
    };
    let camera_waits: Vec<String> = s
        .robots
        .iter()
        .map(|r| format!("{}/controller", r.id.0))
        .chain(std::iter::once("0/recorder".to_owned()))
        .collect();
    let sim_camera = |rendered: Option<&Path>| -> Vec<String> {
        vec![
            "sim".to_owned(),
            "--scenario".into(),
            scenario.clone(),
            "--clock".into(),
            clock.clone(),
            "--steps".into(),
            cfg.steps.to_string(),
            "--wait-start".into(),
        ]
        .into_iter()
        .chain(
            rendered
                .iter()
                .flat_map(|c| ["--rendered".to_owned(), c.display().to_string()]),
        )
        .collect()
    };
    let mut out = Vec::new();
    let Some(m) = &cfg.manifest else {
        out.push(Planned {
            name: "recorder".into(),
            bin: "recorder",
            args: recorder(cfg.rrd),
            token: (0, Component::Recorder),
            wait_for: Vec::new(),
            host: None,
        });
        for r in &s.robots {
            let id = r.id.0;
            out.push(Planned {
                name: format!("robot-bridge-{id}"),
                bin: "robot-bridge",
                args: bridge(id, None, cfg.cmd_timeout),
                token: (id, Component::RobotBridge),
                wait_for: Vec::new(),
                host: None,
            });
            out.push(Planned {
                name: format!("controller-{id}"),
                bin: "controller",
                args: controller(id, cfg.deadline),
                token: (id, Component::Controller),
                wait_for: controller_waits(id),
                host: None,
            });
        }
        out.push(Planned {
            name: "camera-localizer".into(),
            bin: "camera-localizer",
            args: sim_camera(cfg.rendered_camera.as_deref()),
            token: (0, Component::CameraLocalizer),
            wait_for: camera_waits,
            host: None,
        });
        return out;
    };
    let rank = |c: &ComponentSpec| match c {
        ComponentSpec::Recorder { .. } => 0,
        ComponentSpec::RobotBridge { .. } => 1,
        ComponentSpec::Controller { .. } => 2,
        ComponentSpec::CameraLocalizer { .. } => 3,
    };
    let mut specs = m.components();
    specs.sort_by_key(|(_, c)| (rank(c), c.system()));
    for (h, c) in specs {
        let host = Some(h.name.clone());
        let id = c.system();
        out.push(match c {
            ComponentSpec::Recorder { rrd } => Planned {
                name: "recorder".into(),
                bin: "recorder",
                args: recorder(*rrd && cfg.rrd),
                token: (0, Component::Recorder),
                wait_for: Vec::new(),
                host,
            },
            ComponentSpec::RobotBridge {
                serial,
                cmd_timeout,
                ..
            } => Planned {
                name: format!("robot-bridge-{id}"),
                bin: "robot-bridge",
                args: bridge(
                    id,
                    serial.as_deref(),
                    cmd_timeout.unwrap_or(cfg.cmd_timeout),
                ),
                token: (id, Component::RobotBridge),
                wait_for: Vec::new(),
                host,
            },
            ComponentSpec::Controller { deadline, .. } => Planned {
                name: format!("controller-{id}"),
                bin: "controller",
                args: controller(id, deadline.unwrap_or(cfg.deadline)),
                token: (id, Component::Controller),
                wait_for: controller_waits(id),
                host,
            },
            ComponentSpec::CameraLocalizer {
                source,
                config,
                device,
            } => Planned {
                name: "camera-localizer".into(),
                bin: "camera-localizer",
                args: match source {
                    CameraSource::Sim => sim_camera(None),
                    CameraSource::Rendered => sim_camera(config.as_deref()),
                    CameraSource::Device => vec![
                        "run".to_owned(),
                        "--config".into(),
                        config
                            .as_deref()
                            .map(|p| p.display().to_string())
                            .unwrap_or_default(),
                        "--device".into(),
                        device.clone().unwrap_or_default(),
                    ],
                },
                token: (0, Component::CameraLocalizer),
                wait_for: camera_waits.clone(),
                host,
            },
        });
    }
    out
}

fn spawn(cfg: &UpConfig, p: Planned) -> Result<Component_, UpError> {
    let mut args = p.args;
    if p.bin == "recorder" {
        // The recorder takes --namespace, --listen and --connect (not --mode or --multicast),
        // or --manifest.
        match &cfg.net.manifest {
            Some(m) => {
                args.extend(["--manifest".to_owned(), m.display().to_string()]);
                if cfg.net.on_one_machine {
                    args.push("--on-one-machine".to_owned());
                }
            }
            None => {
                args.extend(["--namespace".to_owned(), cfg.net.namespace.clone()]);
                for l in &cfg.net.listen {
                    args.extend(["--listen".to_owned(), l.clone()]);
                }
                for c in &cfg.net.connect {
                    args.extend(["--connect".to_owned(), c.clone()]);
                }
            }
        }
    } else {
        let net = NetArgs {
            wait_for: cfg.net.wait_for.iter().cloned().chain(p.wait_for).collect(),
            // Components know their host from their entry.
            host: None,
            operator: None,
            ..cfg.net.clone()
        };
        args.extend(net.to_args());
    }
    let mut c = spawn_raw(cfg, &p.name, p.bin, args)?;
    c.token = p.token;
    Ok(c)
}

fn tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let v: Vec<&str> = text.lines().collect();
    v[v.len().saturating_sub(lines)..].join("\n    ")
}

enum Input {
    Alive(String, bool),
    Message(String, Vec<u8>),
}

#[derive(Debug, Default, Clone)]
struct RobotView {
    frame: Option<u64>,
    mode: Option<ControlMode>,
    rounds: u32,
    solve_ms: f64,
    late_plans: u64,
    last_cmd: Option<Instant>,
    last_cmd_step: Option<u64>,
    /// The last step whose trace (published after the command and the state) was seen.
    last_trace_step: Option<u64>,
    watchdog_stops: u64,
    lost_neighbours: BTreeSet<u16>,
    /// Steps whose command the safety filter changed or stopped.
    filtered: u64,
}

/// Stops a component with SIGINT and waits for it (SIGKILL after `grace`).
fn stop(c: &mut Component_, grace: Duration) {
    if c.exited.is_some() {
        return;
    }
    let Some(child) = c.child.as_mut() else {
        return;
    };
    let _ = kill(Pid::from_raw(child.id() as i32), Signal::SIGINT);
    let until = Instant::now() + grace;
    loop {
        match child.try_wait() {
            Ok(Some(st)) => {
                c.exited = Some(st.to_string());
                return;
            }
            Ok(None) if Instant::now() < until => std::thread::sleep(Duration::from_millis(20)),
            _ => {
                let _ = child.kill();
                let _ = child.wait();
                c.exited = Some("killed after not stopping".into());
                return;
            }
        }
    }
}

/// Runs the stack until the run completes, a stop is requested, or go/no-go fails.
pub fn run(cfg: &UpConfig, s: &Scenario, stop_flag: Arc<AtomicBool>) -> Result<UpOutcome, UpError> {
    if cfg.clock == Clock::Stepped && !s.faults.is_empty() {
        return Err(UpError::Refused(format!(
            "{}: {}",
            cfg.scenario_file.display(),
            interfaces::faults::STEPPED_REFUSAL
        )));
    }
    let keys = cfg.net.keys();
    // The launcher's orders are the ground's (`fleet-<ground>`, or `fleet-local` without a
    // manifest): they arm, start and stop the run.
    let issuer = match &cfg.manifest {
        Some(m) => interfaces::manifest::Identity::fleet(&m.ground).common_name(),
        None => {
            interfaces::manifest::Identity::fleet(interfaces::orders::LOCAL_GROUND).common_name()
        }
    };
    let recording = cfg.out.join("run.mcap");
    // Fleet's own session: it watches everything and sends the start signal; with a manifest's
    // router topology it is the router, holding the access-control policy.
    let settings = match &cfg.manifest {
        Some(m) => m
            .launcher_settings(cfg.net.on_one_machine, interfaces::manifest::unix_now())
            .map_err(UpError::Refused)?,
        None => cfg.net.settings(),
    };
    let session = node::open(&settings).map_err(|e| UpError::Zenoh(e.to_string()))?;
    // Its own token, like every component's (`fleet status` shows a component without one as
    // gone).
    let _token = session
        .liveliness()
        .declare_token(keys.liveliness(0, Component::Fleet))
        .wait()
        .map_err(|e| UpError::Zenoh(e.to_string()))?;
    let (tx, rx) = channel::<Input>();
    let tx2 = tx.clone();
    let _alive = session
        .liveliness()
        .declare_subscriber(keys.liveliness_all())
        .history(true)
        .callback(move |sample| {
            let up = sample.kind() == zenoh::sample::SampleKind::Put;
            let _ = tx.send(Input::Alive(sample.key_expr().as_str().to_owned(), up));
        })
        .wait()
        .map_err(|e| UpError::Zenoh(e.to_string()))?;
    let tx3 = tx2.clone();
    let _ready = session
        .liveliness()
        .declare_subscriber(keys.ready_all())
        .history(true)
        .callback(move |sample| {
            let up = sample.kind() == zenoh::sample::SampleKind::Put;
            let _ = tx3.send(Input::Alive(sample.key_expr().as_str().to_owned(), up));
        })
        .wait()
        .map_err(|e| UpError::Zenoh(e.to_string()))?;
    // Only what the live table shows (plans and traces, the bulk of the traffic, are the
    // recorder's).
    let mut watched = Vec::new();
    for stream in [
        Stream::Pose,
        Stream::State,
        Stream::Cmd,
        Stream::Trace,
        Stream::Event,
        Stream::ControllerEvent,
    ] {
        let tx = tx2.clone();
        watched.push(
            session
                .declare_subscriber(keys.all_robots(stream))
                .callback(move |sample| {
                    let _ = tx.send(Input::Message(
                        sample.key_expr().as_str().to_owned(),
                        sample.payload().to_bytes().into_owned(),
                    ));
                })
                .wait()
                .map_err(|e| UpError::Zenoh(e.to_string()))?,
        );
    }
    let mut comps: Vec<Component_> = Vec::new();
    // The simulated bases of this run are new bases: no latch of an earlier run in this folder.
    let _ = std::fs::remove_dir_all(cfg.out.join(SIM_STATE_DIR));
    let started = (|| -> Result<(), UpError> {
        for p in plan(cfg, s) {
            let here = match (&cfg.host, &p.host) {
                (Some(mine), Some(theirs)) => mine == theirs,
                _ => true,
            };
            if here {
                comps.push(spawn(cfg, p)?);
            } else {
                comps.push(Component_ {
                    name: p.name,
                    token: p.token,
                    child: None,
                    remote: p.host,
                    log: PathBuf::new(),
                    exited: None,
                    bin: p.bin.into(),
                    args: p.args,
                    restarts: 0,
                });
            }
        }
        Ok(())
    })();
    if let Err(e) = started {
        for c in comps.iter_mut().rev() {
            stop(c, Duration::from_secs(2));
        }
        return Err(e);
    }

    // Go/no-go: every component's token present, none exited.
    let mut alive: BTreeMap<String, bool> = BTreeMap::new();
    let expected: Vec<String> = comps
        .iter()
        .map(|c| keys.liveliness(c.token.0, c.token.1))
        .collect();
    let go_start = Instant::now();
    tracing::info!(
        "{} components started (logs in {}); waiting for their liveliness tokens",
        comps.len(),
        cfg.out.join("logs").display()
    );
    let mut views: BTreeMap<u16, RobotView> = BTreeMap::new();
    let mut poses: BTreeMap<u64, BTreeMap<u16, [f64; 3]>> = BTreeMap::new();
    let mut e_f: BTreeMap<u64, f64> = BTreeMap::new();
    // The bodies' separation over the frames seen whole, as the report computes it.
    let mut sep = interfaces::body::Tally::new(s.robot_body.radius.get());
    let topology = controller::graph::Topology::from_scenario(s);
    let ids: Vec<u16> = s.robots.iter().map(|r| r.id.0).collect();
    let mut dead: Vec<String> = Vec::new();
    let absorb = |i: Input,
                  alive: &mut BTreeMap<String, bool>,
                  views: &mut BTreeMap<u16, RobotView>,
                  poses: &mut BTreeMap<u64, BTreeMap<u16, [f64; 3]>>,
                  e_f: &mut BTreeMap<u64, f64>,
                  sep: &mut interfaces::body::Tally| match i {
        Input::Alive(key, up) => {
            alive.insert(key, up);
        }
        Input::Message(key, data) => {
            // The live table believes a message only on its sender's own key.
            let Some(origin) = keys.parse_origin(&key).filter(|o| o.agrees_with(&data)) else {
                return;
            };
            let (id, stream) = (origin.robot, origin.stream);
            let v = views.entry(id.0).or_default();
            match stream {
                Stream::Pose => {
                    if let Ok(p) = codec::decode::<Pose>(&data) {
                        if p.robot != id || !ids.contains(&id.0) {
                            return;
                        }
                        v.frame = Some(p.frame);
                        let f = poses.entry(p.frame).or_default();
                        f.insert(id.0, [p.x, p.y, p.theta]);
                        let th: Vec<f64> =
                            ids.iter().filter_map(|i| f.get(i).map(|q| q[2])).collect();
                        if th.len() == ids.len() {
                            let first = e_f
                                .insert(p.frame, controller::graph::formation_error(&topology, &th))
                                .is_none();
                            if first {
                                let xy: Vec<[f64; 2]> = ids
                                    .iter()
                                    .filter_map(|i| f.get(i).map(|q| [q[0], q[1]]))
                                    .collect();
                                sep.add(&xy);
                            }
                            let keep = p.frame;
                            poses.retain(|k, _| k.saturating_add(50) > keep);
                        }
                    }
                }
                Stream::State => {
                    if let Ok(st) = codec::decode::<ControllerState>(&data) {
                        v.mode = Some(st.mode);
                        v.rounds = st.nash_rounds;
                        v.solve_ms = st.solve_time * 1e3;
                        v.late_plans = st.late_plans;
                        if matches!(st.safety, SafetyAction::Adjusted | SafetyAction::Stopped) {
                            v.filtered += 1;
                        }
                    }
                }
                Stream::Cmd => {
                    if let Ok(c) = codec::decode::<Command>(&data) {
                        v.last_cmd = Some(Instant::now());
                        v.last_cmd_step = Some(c.step);
                    }
                }
                Stream::Trace => {
                    // Only the step: the rest of the trace is the recorder's.
                    #[derive(serde::Deserialize)]
                    struct StepOf {
                        step: u64,
                    }
                    if let Ok(t) = serde_json::from_slice::<StepOf>(&data) {
                        v.last_trace_step = Some(t.step);
                    }
                }
                Stream::Event => {
                    if let Ok(e) = codec::decode::<BridgeEvent>(&data) {
                        if e.kind == BridgeEventKind::WatchdogStop {
                            v.watchdog_stops += 1;
                        }
                    }
                }
                Stream::ControllerEvent => {
                    if let Ok(e) = codec::decode::<ControllerEvent>(&data) {
                        match (e.kind, e.neighbour) {
                            (ControllerEventKind::NeighbourLost, Some(n)) => {
                                v.lost_neighbours.insert(n.0);
                            }
                            (ControllerEventKind::NeighbourBack, Some(n)) => {
                                v.lost_neighbours.remove(&n.0);
                            }
                            _ => {}
                        }
                    }
                }
                _ => {}
            }
        }
    };
    // A controller that exits with the crash status of `[faults]` is not a failure: it is
    // started again after its `restart_after`, or stays down.
    // The n-th crash of a robot (in step order) is its n-th exit with the crash status.
    let crash_of = |c: &Component_| {
        let mut mine: Vec<&interfaces::config::Crash> = s
            .faults
            .crashes
            .iter()
            .filter(|x| x.robot.0 == c.token.0)
            .collect();
        mine.sort_by_key(|x| x.at_step);
        mine.get(c.restarts as usize).map(|x| x.restart_after)
    };
    let check_exits = |comps: &mut Vec<Component_>,
                       dead: &mut Vec<String>,
                       restarts: &mut Vec<(Instant, usize)>,
                       crashed: &mut BTreeSet<String>| {
        for (i, c) in comps.iter_mut().enumerate() {
            if c.exited.is_none() {
                if let Some(Ok(Some(st))) = c.child.as_mut().map(Child::try_wait) {
                    c.exited = Some(st.to_string());
                    let injected = c.token.1 == Component::Controller
                        && st.code() == Some(i32::from(controller::service::CRASH_EXIT));
                    if let (true, Some(after)) = (injected, crash_of(c)) {
                        crashed.insert(c.name.clone());
                        match after {
                            Some(r) => {
                                let wait =
                                    Duration::from_secs_f64(r as f64 * s.sampling_period.get());
                                tracing::info!(
                                    "{} crashed (injected by [faults]); restarting it in {:.2} s",
                                    c.name,
                                    wait.as_secs_f64()
                                );
                                restarts.push((Instant::now() + wait, i));
                            }
                            None => tracing::info!(
                                "{} crashed (injected by [faults]); it stays down",
                                c.name
                            ),
                        }
                        continue;
                    }
                    dead.push(format!(
                        "{} exited ({st}); its log {} ends:\n    {}",
                        c.name,
                        c.log.display(),
                        tail(&c.log, 5)
                    ));
                }
            }
        }
    };
    let drain = |rx: &Receiver<Input>,
                 alive: &mut BTreeMap<String, bool>,
                 views: &mut BTreeMap<u16, RobotView>,
                 poses: &mut BTreeMap<u64, BTreeMap<u16, [f64; 3]>>,
                 e_f: &mut BTreeMap<u64, f64>,
                 sep: &mut interfaces::body::Tally| {
        if let Ok(i) = rx.recv_timeout(Duration::from_millis(50)) {
            absorb(i, alive, views, poses, e_f, sep);
        }
        while let Ok(i) = rx.try_recv() {
            absorb(i, alive, views, poses, e_f, sep);
        }
    };
    let mut restarts: Vec<(Instant, usize)> = Vec::new();
    let mut crashed: BTreeSet<String> = BTreeSet::new();
    loop {
        drain(&rx, &mut alive, &mut views, &mut poses, &mut e_f, &mut sep);
        check_exits(&mut comps, &mut dead, &mut restarts, &mut crashed);
        // Every component alive, and every controller ready (it sees the components it
        // publishes to).
        let missing: Vec<String> = comps
            .iter()
            .zip(&expected)
            .filter_map(|(c, k)| {
                if alive.get(k) != Some(&true) {
                    Some(c.name.clone())
                } else if c.token.1 == Component::Controller
                    && alive.get(&keys.ready(c.token.0, c.token.1)) != Some(&true)
                {
                    Some(format!(
                        "{} (not ready: it does not see its base, neighbours and recorder yet)",
                        c.name
                    ))
                } else {
                    None
                }
            })
            .collect();
        if !dead.is_empty() {
            for c in comps.iter_mut().rev() {
                stop(c, Duration::from_secs(2));
            }
            return Err(UpError::NoGo {
                seconds: go_start.elapsed().as_secs_f64(),
                missing: dead.join("\n"),
            });
        }
        if missing.is_empty() {
            break;
        }
        if stop_flag.load(Ordering::Relaxed) || go_start.elapsed() > cfg.go_timeout {
            let logs: Vec<String> = comps
                .iter()
                .filter(|c| missing.iter().any(|m| m.starts_with(&c.name)))
                .map(|c| match &c.remote {
                    Some(h) => format!(
                        "{} runs on host {h}: is `fleet up --manifest {} --host {h}` running there? Its log is there; `fleet doctor --manifest {}` explains what it sees",
                        c.name,
                        cfg.net.manifest.as_deref().unwrap_or(Path::new("?")).display(),
                        cfg.net.manifest.as_deref().unwrap_or(Path::new("?")).display(),
                    ),
                    None => format!("{} ends:\n    {}", c.log.display(), tail(&c.log, 3)),
                })
                .collect();
            let why = format!(
                "no liveliness token from {}; {}",
                missing.join(", "),
                logs.join("\n")
            );
            for c in comps.iter_mut().rev() {
                stop(c, Duration::from_secs(2));
            }
            return Err(UpError::NoGo {
                seconds: go_start.elapsed().as_secs_f64(),
                missing: why,
            });
        }
    }
    tracing::info!(
        "go after {:.1} s: {} robots, {} clock, {}, {} steps; recording {}",
        go_start.elapsed().as_secs_f64(),
        ids.len(),
        cfg.clock,
        cfg.method.name(),
        cfg.steps,
        recording.display()
    );

    // Bases start disarmed: arm them now, and go only once every one says so.
    let armed = ops::orders::send(
        &session,
        &keys,
        &issuer,
        ops::orders::Order::Arm(None),
        &ids,
        Duration::from_secs(5),
    )
    .map_err(|e| UpError::Zenoh(e.to_string()))?;
    if !armed.missing.is_empty() {
        for c in comps.iter_mut().rev() {
            stop(c, Duration::from_secs(2));
        }
        return Err(UpError::NoGo {
            seconds: go_start.elapsed().as_secs_f64(),
            missing: format!(
                "the bases of robot(s) {:?} did not confirm arming within 5 s",
                armed.missing
            ),
        });
    }
    tracing::info!(
        "{} bases armed in {:.0} ms",
        armed.confirmed.len(),
        armed.seconds * 1e3
    );

    // Start: repeated (the same order, one number) until the first pose shows the camera has it.
    let start_key = keys.order(&issuer, interfaces::orders::OrderKind::Start);
    let start_order = interfaces::codec::encode(&interfaces::telemetry::Start {
        header: interfaces::telemetry::order_header(
            ops::orders::now(),
            interfaces::orders::next_seq(ops::orders::now().0, None),
        ),
    })
    .map_err(|e| UpError::Zenoh(e.to_string()))?;
    let run_start = Instant::now();
    let mut last_start: Option<Instant> = None;
    let tty = std::io::stderr().is_terminal();
    let mut last_table = Instant::now();
    let mut table_lines = 0usize;
    let mut reported_lost: BTreeSet<String> = BTreeSet::new();
    let mut gone_since: BTreeMap<String, Instant> = BTreeMap::new();
    let ts = s.sampling_period.get();
    // Real time ends by the clock (`finished`). A stepped run has no pace of its own (a
    // rendered camera in a debug build takes 0.4 s a step): it fails only when no step is made
    // for longer than the controllers' default --stepped-timeout (30 s), so that a silent
    // neighbour is first reported by them.
    let stall_limit = Duration::from_secs(45);
    let mut progress = (0u64, Instant::now());
    let last_step = cfg.steps.saturating_sub(1);
    let mut interrupted = false;
    // The launcher's own telemetry (system 0, component fleet), from its loop.
    let mut tel = interfaces::telemetry::Telemetry::new(
        interfaces::Sender {
            system: 0,
            component: Component::Fleet,
        },
        0.0,
    );
    let beat = |tel: &mut interfaces::telemetry::Telemetry,
                state: interfaces::telemetry::ComponentState,
                reason: String,
                c: [(&str, f64); 3]| {
        let now = run_start.elapsed().as_secs_f64();
        let out = tel.update(now, ops::orders::now(), state, reason, || {
            interfaces::telemetry::counters(c)
        });
        for (stream, b) in out {
            let _ = session
                .put(keys.sent_by(tel.sender(), stream), b)
                .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
                .wait();
        }
    };
    loop {
        let frame = views.values().filter_map(|v| v.frame).min().unwrap_or(0);
        beat(
            &mut tel,
            interfaces::telemetry::ComponentState::Active,
            format!("running `{}` ({} clock)", s.name, cfg.clock),
            [
                ("robots", ids.len() as f64),
                ("frame", frame as f64),
                ("dead_components", dead.len() as f64),
            ],
        );
        if views.values().all(|v| v.frame.is_none())
            && last_start.is_none_or(|t| t.elapsed() > Duration::from_millis(500))
        {
            let _ = session.put(&start_key, start_order.clone()).wait();
            last_start = Some(Instant::now());
        }
        drain(&rx, &mut alive, &mut views, &mut poses, &mut e_f, &mut sep);
        check_exits(&mut comps, &mut dead, &mut restarts, &mut crashed);
        let now = Instant::now();
        let due: Vec<usize> = restarts
            .iter()
            .filter(|(t, _)| *t <= now)
            .map(|(_, i)| *i)
            .collect();
        restarts.retain(|(t, _)| *t > now);
        for i in due {
            let c = &mut comps[i];
            match respawn(cfg, c) {
                Ok(()) => tracing::info!("{} started again (log {})", c.name, c.log.display()),
                Err(e) => dead.push(format!("restarting {}: {e}", c.name)),
            }
        }
        for (c, k) in comps.iter().zip(&expected) {
            if crashed.contains(&c.name) {
                continue;
            }
            if alive.get(k) != Some(&false) {
                gone_since.remove(&c.name);
                continue;
            }
            // A controller's token can go a moment before its exit is seen, and its exit status
            // says whether it was an injected crash: it is lost after a second without either.
            let since = *gone_since
                .entry(c.name.clone())
                .or_insert_with(Instant::now);
            if c.token.1 == Component::Controller && since.elapsed() < Duration::from_secs(1) {
                continue;
            }
            if reported_lost.insert(c.name.clone()) {
                dead.push(match &c.remote {
                    Some(h) => format!(
                        "{}'s liveliness token went away; it runs on host {h}, its log is there",
                        c.name
                    ),
                    None => format!(
                        "{}'s liveliness token went away; its log {} ends:\n    {}",
                        c.name,
                        c.log.display(),
                        tail(&c.log, 5)
                    ),
                });
            }
        }
        let live_controllers: Vec<u16> = comps
            .iter()
            .zip(&expected)
            .filter(|(c, k)| c.token.1 == Component::Controller && alive.get(*k) == Some(&true))
            .map(|(c, _)| c.token.0)
            .collect();
        // Done when every live controller's last trace is out (it follows the command and the
        // state, so the recorder has the whole step too); in real time also once the camera's
        // last frame is a second old (a dropped pose means no command for that frame).
        let finished = !live_controllers.is_empty()
            && (live_controllers.iter().all(|id| {
                views
                    .get(id)
                    .and_then(|v| v.last_trace_step)
                    .is_some_and(|k| k >= last_step)
            }) || (cfg.clock == Clock::Realtime
                && run_start.elapsed().as_secs_f64() > cfg.steps as f64 * ts + 1.0));
        if last_table.elapsed() > Duration::from_millis(if tty { 250 } else { 2000 }) || finished {
            let table = live_table(&views, &e_f, &sep.result(), &ids);
            if tty && table_lines > 0 {
                eprint!("\x1b[{table_lines}A");
            }
            eprint!("{table}");
            table_lines = table.lines().count();
            last_table = Instant::now();
        }
        if finished {
            break;
        }
        if live_controllers.is_empty() && run_start.elapsed() > Duration::from_secs(2) {
            dead.push("every controller is gone".into());
            break;
        }
        if stop_flag.load(Ordering::Relaxed) {
            interrupted = true;
            // Ctrl-C is an e-stop: latched at every base before anything is stopped.
            match ops::orders::send(
                &session,
                &keys,
                &issuer,
                ops::orders::Order::Estop,
                &ids,
                Duration::from_secs(2),
            ) {
                Ok(o) if o.missing.is_empty() => tracing::info!(
                    "interrupted: e-stop latched at {} bases in {:.0} ms",
                    o.confirmed.len(),
                    o.seconds * 1e3
                ),
                Ok(o) => tracing::info!(
                    "interrupted: e-stop NOT confirmed by robot(s) {:?} (their bridges are stopped next)",
                    o.missing
                ),
                Err(e) => tracing::info!("interrupted: e-stop not sent: {e}"),
            }
            break;
        }
        if frame > progress.0 {
            progress = (frame, Instant::now());
        }
        if cfg.clock == Clock::Stepped && progress.1.elapsed() > stall_limit {
            dead.push(format!(
                "the run made no step for {:.0} s (stalled at step {frame} of {})",
                stall_limit.as_secs_f64(),
                cfg.steps
            ));
            break;
        }
    }
    beat(
        &mut tel,
        interfaces::telemetry::ComponentState::Poweroff,
        "stopping the stack".into(),
        [
            ("robots", ids.len() as f64),
            ("frame", 0.0),
            ("dead_components", dead.len() as f64),
        ],
    );
    let run_seconds = run_start.elapsed().as_secs_f64();
    let completed = ids
        .iter()
        .filter_map(|id| views.get(id).and_then(|v| v.last_cmd_step))
        .min()
        .map_or(0, |k| k + 1);
    // Bases on other hosts are disarmed first (their host agents stop them once this session
    // is gone).
    let remote_bases: Vec<u16> = comps
        .iter()
        .filter(|c| c.remote.is_some() && c.token.1 == Component::RobotBridge)
        .map(|c| c.token.0)
        .collect();
    if !remote_bases.is_empty() {
        match ops::orders::send(
            &session,
            &keys,
            &issuer,
            ops::orders::Order::Disarm(None),
            &remote_bases,
            Duration::from_secs(2),
        ) {
            Ok(o) if o.missing.is_empty() => {}
            Ok(o) => tracing::info!(
                "the bases of robot(s) {:?} did not confirm disarming",
                o.missing
            ),
            Err(e) => tracing::info!("disarming the other hosts' bases: {e}"),
        }
    }
    // Orderly stop: the bases first (they stop the robots), then the recorder (it closes the
    // file with what it has), then the controllers and the camera.
    let order = [
        Component::RobotBridge,
        Component::Recorder,
        Component::Controller,
        Component::CameraLocalizer,
    ];
    for kind in order {
        for c in comps.iter_mut().filter(|c| c.token.1 == kind) {
            stop(c, Duration::from_secs(10));
        }
    }
    let _ = session.close().wait();
    Ok(UpOutcome {
        dead,
        completed_steps: completed,
        interrupted,
        recording,
        run_seconds,
    })
}

fn spawn_raw(
    cfg: &UpConfig,
    name: &str,
    bin: &str,
    args: Vec<String>,
) -> Result<Component_, UpError> {
    let path = cfg.bin_dir.join(bin);
    if !path.exists() {
        return Err(UpError::NoBinary(
            bin.into(),
            cfg.bin_dir.display().to_string(),
        ));
    }
    let logs = cfg.out.join("logs");
    std::fs::create_dir_all(&logs).map_err(|e| UpError::Io(format!("{}: {e}", logs.display())))?;
    let log = logs.join(format!("{name}.log"));
    let file = File::create(&log).map_err(|e| UpError::Io(format!("{}: {e}", log.display())))?;
    let err = file
        .try_clone()
        .map_err(|e| UpError::Io(format!("{}: {e}", log.display())))?;
    let child = Process::new(&path)
        .args(&args)
        .stdin(Stdio::null())
        .stdout(file)
        .stderr(err)
        .process_group(0)
        .spawn()
        .map_err(|e| UpError::Spawn(name.into(), e))?;
    Ok(Component_ {
        name: name.into(),
        token: (0, Component::Recorder),
        child: Some(child),
        remote: None,
        log,
        exited: None,
        bin: bin.into(),
        args,
        restarts: 0,
    })
}

/// Starts a controller again after an injected crash, with the same options; its log goes to
/// `<name>.restart-<n>.log`.
fn respawn(cfg: &UpConfig, c: &mut Component_) -> Result<(), UpError> {
    c.restarts += 1;
    let name = format!("{}.restart-{}", c.name, c.restarts);
    let fresh = spawn_raw(cfg, &name, &c.bin, c.args.clone())?;
    c.child = fresh.child;
    c.log = fresh.log;
    c.exited = None;
    Ok(())
}

fn live_table(
    views: &BTreeMap<u16, RobotView>,
    e_f: &BTreeMap<u64, f64>,
    sep: &interfaces::body::Separation,
    ids: &[u16],
) -> String {
    let mut o = String::new();
    let latest = e_f.iter().next_back();
    let _ = writeln!(
        o,
        "frame {:>5}  E_f {:>8}  min separation {:>7} m  robot-steps in contact {}",
        latest.map_or("-".into(), |(k, _)| k.to_string()),
        latest.map_or("-".into(), |(_, e)| format!("{e:.4}")),
        sep.min.map_or("-".into(), |m| format!("{m:.3}")),
        sep.contact_robot_steps
    );
    let _ = writeln!(
        o,
        "{:>5} {:>6} {:>9} {:>6} {:>9} {:>6} {:>10} {:>9} {:>5} {:>7}",
        "robot",
        "frame",
        "mode",
        "rounds",
        "solve ms",
        "late",
        "cmd age ms",
        "watchdog",
        "lost",
        "filter"
    );
    for id in ids {
        let v = views.get(id).cloned().unwrap_or_default();
        let mode = v
            .mode
            .map_or("-".into(), |m| interfaces::codec::variant_name(&m));
        let _ = writeln!(
            o,
            "{:>5} {:>6} {:>9} {:>6} {:>9.3} {:>6} {:>10} {:>9} {:>5} {:>7}",
            id,
            v.frame.map_or("-".into(), |f| f.to_string()),
            mode,
            v.rounds,
            v.solve_ms,
            v.late_plans,
            v.last_cmd.map_or("-".into(), |t| format!(
                "{:.0}",
                t.elapsed().as_secs_f64() * 1e3
            )),
            v.watchdog_stops,
            if v.lost_neighbours.is_empty() {
                "-".to_owned()
            } else {
                v.lost_neighbours
                    .iter()
                    .map(|n| n.to_string())
                    .collect::<Vec<_>>()
                    .join(",")
            },
            v.filtered
        );
    }
    o
}

/// Where the other binaries are: next to this one.
pub fn bin_dir() -> PathBuf {
    std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf))
        .unwrap_or_else(|| PathBuf::from("."))
}

/// `fleet up --manifest M --host H` on a host other than the ground host: starts H's
/// components and keeps them running until the launcher (`fleet up --host <ground>`) has been
/// seen and is gone, one of them exits, or SIGINT / SIGTERM; then stops them, the bases first.
/// Returns what went wrong (empty: a clean end).
pub fn host_agent(
    cfg: &UpConfig,
    s: &Scenario,
    stop_flag: Arc<AtomicBool>,
) -> Result<Vec<String>, UpError> {
    let (Some(m), Some(host)) = (&cfg.manifest, &cfg.host) else {
        return Err(UpError::Refused(
            "a host agent needs a manifest and --host".into(),
        ));
    };
    // The session's settings first: nothing is started when they are wrong.
    let settings = cfg.net.fleet_settings().map_err(UpError::Refused)?;
    let config = node::config(&settings).map_err(|e| UpError::Zenoh(e.to_string()))?;
    let mut comps = Vec::new();
    let _ = std::fs::remove_dir_all(cfg.out.join(SIM_STATE_DIR));
    for p in plan(cfg, s) {
        if p.host.as_ref() == Some(host) {
            match spawn(cfg, p) {
                Ok(c) => comps.push(c),
                Err(e) => {
                    for c in comps.iter_mut().rev() {
                        stop(c, Duration::from_secs(2));
                    }
                    return Err(e);
                }
            }
        }
    }
    let names: Vec<&str> = comps.iter().map(|c| c.name.as_str()).collect();
    tracing::info!(
        "host {host}: started {} (logs in {}); waiting for the launcher on host {}",
        if names.is_empty() {
            "nothing".to_owned()
        } else {
            names.join(", ")
        },
        cfg.out.join("logs").display(),
        m.ground
    );
    let (tx, rx) = channel::<bool>();
    let opened = node::open_config(config);
    let mut dead = Vec::new();
    let session = match opened {
        Ok(session) => Some(session),
        Err(e) => {
            dead.push(format!(
                "host {host} cannot reach the launcher's network: {e}"
            ));
            None
        }
    };
    let keys = cfg.net.keys();
    let launcher = keys.liveliness(0, Component::Fleet);
    let _sub = match &session {
        Some(session) => match session
            .liveliness()
            .declare_subscriber(&launcher)
            .history(true)
            .callback(move |sample| {
                let _ = tx.send(sample.kind() == zenoh::sample::SampleKind::Put);
            })
            .wait()
        {
            Ok(sub) => Some(sub),
            Err(e) => {
                dead.push(format!("watching the launcher's token: {e}"));
                None
            }
        },
        None => None,
    };
    let mut seen = false;
    while dead.is_empty() {
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(true) if !seen => {
                seen = true;
                tracing::info!("host {host}: the launcher is up");
            }
            Ok(false) if seen => {
                tracing::info!("host {host}: the launcher is gone: stopping");
                break;
            }
            _ => {}
        }
        for c in comps.iter_mut() {
            if c.exited.is_none() {
                if let Some(Ok(Some(st))) = c.child.as_mut().map(Child::try_wait) {
                    c.exited = Some(st.to_string());
                    dead.push(format!(
                        "{} exited ({st}); its log {} ends:\n    {}",
                        c.name,
                        c.log.display(),
                        tail(&c.log, 5)
                    ));
                }
            }
        }
        if stop_flag.load(Ordering::Relaxed) {
            tracing::info!("host {host}: interrupted: stopping");
            break;
        }
    }
    for kind in [
        Component::RobotBridge,
        Component::Recorder,
        Component::Controller,
        Component::CameraLocalizer,
    ] {
        for c in comps.iter_mut().filter(|c| c.token.1 == kind) {
            stop(c, Duration::from_secs(10));
        }
    }
    if let Some(s) = session {
        let _ = s.close().wait();
    }
    Ok(dead)
}
