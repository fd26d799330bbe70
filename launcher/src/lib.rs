//! `fleet up`: the live stack of a scenario on one machine, as separate OS processes on the
//! one-machine rendezvous: a simulated bridge and a controller per robot, the simulated camera
//! and the recorder. Go/no-go before the first frame (every liveliness token present), a live
//! table while it runs, and an orderly stop: the bases first, then the recorder, then the rest.

use interfaces::cli::NetArgs;
use interfaces::clock::Clock;
use interfaces::config::{Method, Scenario};
use interfaces::keys::Stream;
use interfaces::launch::{BridgeRun, CameraDevice, CameraSim, ControllerRun, RecorderRecord};
use interfaces::manifest::{CameraSource, ComponentSpec, Manifest};
use interfaces::Component;
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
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

pub mod supervise;
pub mod table;

use supervise::{Death, ExitVerdict, GoNoGo, Member, Supervisor};
use table::LiveView;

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
    /// The ROS 2 face the recorder publishes (`fleet up --ros2`, the manifest's or the
    /// scenario's `[ros2]`); None: off.
    pub ros2: Option<interfaces::config::Ros2Params>,
    /// The browser views the recorder serves (`fleet up --web`, `--foxglove`; with a manifest
    /// these win over its recorder entry's).
    pub views: Views,
}

/// The views the recorder serves: `fleet up`'s, else the manifest's recorder entry's.
fn recorder_views(cfg: &UpConfig) -> Views {
    let entry = cfg.manifest.as_ref().and_then(|m| {
        m.components()
            .into_iter()
            .find_map(|(_, c)| c.recorder_views())
    });
    cfg.views.or(entry.unwrap_or_default())
}

pub use interfaces::launch::ViewArgs as Views;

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
            ros2: None,
            views: Views::default(),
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
    let p = Planner { cfg, s };
    let Some(m) = &cfg.manifest else {
        let mut out = vec![p.recorder(cfg.rrd, &cfg.views, None)];
        for r in &s.robots {
            out.push(p.bridge(r.id.0, None, cfg.cmd_timeout, None));
            out.push(p.controller(r.id.0, cfg.deadline, None));
        }
        out.push(p.camera(p.sim_camera(cfg.rendered_camera.as_deref()), None));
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
    specs
        .into_iter()
        .map(|(h, c)| {
            let host = Some(h.name.clone());
            let id = c.system();
            match c {
                ComponentSpec::Recorder { rrd, .. } => {
                    p.recorder(*rrd && cfg.rrd, &recorder_views(cfg), host)
                }
                ComponentSpec::RobotBridge {
                    serial,
                    cmd_timeout,
                    ..
                } => p.bridge(
                    id,
                    serial.as_deref(),
                    cmd_timeout.unwrap_or(cfg.cmd_timeout),
                    host,
                ),
                ComponentSpec::Controller { deadline, .. } => {
                    p.controller(id, deadline.unwrap_or(cfg.deadline), host)
                }
                ComponentSpec::CameraLocalizer {
                    source,
                    config,
                    device,
                } => {
                    let args = match source {
                        CameraSource::Sim => p.sim_camera(None),
                        CameraSource::Rendered => p.sim_camera(config.as_deref()),
                        CameraSource::Device => CameraDevice {
                            config: config.clone().unwrap_or_default(),
                            device: device.clone().unwrap_or_default().into(),
                        }
                        .argv(),
                    };
                    p.camera(args, host)
                }
            }
        })
        .collect()
}

/// Each component's command line (typed options shared with its binary,
/// `interfaces::launch`) and the tokens it waits for.
struct Planner<'a> {
    cfg: &'a UpConfig,
    s: &'a Scenario,
}

impl Planner<'_> {
    fn recorder(&self, rrd: bool, views: &Views, host: Option<String>) -> Planned {
        let cfg = self.cfg;
        Planned {
            name: "recorder".into(),
            bin: "recorder",
            args: RecorderRecord {
                out: cfg.out.join("run.mcap"),
                rrd: rrd.then(|| cfg.out.join("run.rrd")),
                rerun_spawn: cfg.rerun_spawn,
                scenario: Some(cfg.scenario_file.clone()),
                design: Some(cfg.design_file.clone()),
                method: Some(cfg.method),
                ros2: cfg.ros2.as_ref().map(|r| r.domain_id),
                ros2_prefix: cfg.ros2.as_ref().map(|r| r.prefix.clone()),
                views: *views,
            }
            .argv(),
            token: (0, Component::Recorder),
            wait_for: Vec::new(),
            host,
        }
    }

    /// Robot `id`'s bridge, on the serial `port` or (none) a simulated base.
    fn bridge(
        &self,
        id: u16,
        port: Option<&str>,
        cmd_timeout: f64,
        host: Option<String>,
    ) -> Planned {
        let cfg = self.cfg;
        let sim = port.is_none();
        Planned {
            name: format!("robot-bridge-{id}"),
            bin: "robot-bridge",
            args: BridgeRun {
                robot: id,
                port: port.map(str::to_owned),
                sim,
                scenario: sim.then(|| cfg.scenario_file.clone()),
                clock: sim.then_some(cfg.clock),
                cmd_timeout: Some(cmd_timeout),
                // Named choice: a simulated base is a new base each run, so its e-stop latch
                // lives in the run's folder (cleared when the run starts); a real base keeps
                // its latch in its host's state directory across runs.
                state_dir: sim.then(|| cfg.out.join(SIM_STATE_DIR)),
            }
            .argv(),
            token: (id, Component::RobotBridge),
            wait_for: Vec::new(),
            host,
        }
    }

    /// Robot `id`'s controller; it waits for what it publishes to: its base, its neighbours,
    /// the recorder.
    fn controller(&self, id: u16, deadline: f64, host: Option<String>) -> Planned {
        let cfg = self.cfg;
        Planned {
            name: format!("controller-{id}"),
            bin: "controller",
            args: ControllerRun {
                robot: id,
                scenario: Some(cfg.scenario_file.clone()),
                design: Some(cfg.design_file.clone()),
                method: Some(cfg.method),
                clock: Some(cfg.clock),
                deadline: Some(deadline),
            }
            .argv(),
            token: (id, Component::Controller),
            wait_for: std::iter::once(format!("{id}/robot-bridge"))
                .chain(
                    self.s
                        .neighbours(id)
                        .into_iter()
                        .map(|j| format!("{j}/controller")),
                )
                .chain(std::iter::once("0/recorder".to_owned()))
                .collect(),
            host,
        }
    }

    /// The simulated camera's command line (rendered through `rendered` if given).
    fn sim_camera(&self, rendered: Option<&Path>) -> Vec<String> {
        let cfg = self.cfg;
        CameraSim {
            scenario: cfg.scenario_file.clone(),
            clock: cfg.clock,
            steps: Some(cfg.steps),
            wait_start: true,
            rendered: rendered.map(Path::to_path_buf),
        }
        .argv()
    }

    /// The camera; it waits for every controller and the recorder.
    fn camera(&self, args: Vec<String>, host: Option<String>) -> Planned {
        Planned {
            name: "camera-localizer".into(),
            bin: "camera-localizer",
            args,
            token: (0, Component::CameraLocalizer),
            wait_for: self
                .s
                .robots
                .iter()
                .map(|r| format!("{}/controller", r.id.0))
                .chain(std::iter::once("0/recorder".to_owned()))
                .collect(),
            host,
        }
    }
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

/// What `fleet up` refuses before it starts anything: timeouts and the deadline that are not
/// positive, camera dropout with the stepped clock (a lost pose means no command, and the next
/// frame would wait for it forever), and the lockstep-only fleet-wide Nash stop.
pub fn check(
    s: &Scenario,
    file: &Path,
    clock: Clock,
    go_timeout: f64,
    cmd_timeout: f64,
    deadline: f64,
) -> Result<(), UpError> {
    for (flag, x) in [
        ("--go-timeout", go_timeout),
        ("--cmd-timeout", cmd_timeout),
        ("--deadline", deadline),
    ] {
        if !(x.is_finite() && x > 0.0) {
            return Err(UpError::Refused(format!(
                "{flag} must be a positive number of seconds (or fraction of Ts), not {x}"
            )));
        }
    }
    if clock == Clock::Stepped && s.camera.dropout.get() > 0.0 {
        return Err(UpError::Refused(format!("{}: camera.dropout must be 0 with the stepped clock (a lost pose means no command, and the next frame would wait for it forever)", file.display())));
    }
    if s.online.nash_stop == interfaces::config::NashStop::Fleet {
        return Err(UpError::Refused(format!("{}: online.nash_stop = \"fleet\" is a lockstep option; the live stack stops by neighbourhood", file.display())));
    }
    Ok(())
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
    // Fleet's own session: it watches everything and sends the start signal; with a manifest's
    // router topology it is the router, holding the access-control policy.
    let settings = match &cfg.manifest {
        Some(m) => m
            .launcher_settings(cfg.net.on_one_machine, interfaces::manifest::unix_now())
            .map_err(UpError::Refused)?,
        None => cfg.net.settings(),
    };
    let z = |e: node::NodeError| UpError::Zenoh(e.to_string());
    let session = node::open(&settings).map_err(z)?;
    // Its own token, like every component's (`fleet status` shows a component without one as
    // gone).
    let _token = node::token(&session, &keys.liveliness(0, Component::Fleet)).map_err(z)?;
    let (tx, rx) = channel::<Input>();
    let _watching = watch(&session, &keys, tx).map_err(z)?;
    let mut run = Run {
        comps: start_all(cfg, s)?,
        sup: Supervisor::new(keys.clone(), Vec::new(), Instant::now(), cfg.go_timeout),
        view: LiveView::new(keys.clone(), s),
        dead: Vec::new(),
        rendered: 0,
        rx,
    };
    run.sup = Supervisor::new(
        keys.clone(),
        run.comps.iter().map(|c| member(c, s)).collect(),
        Instant::now(),
        cfg.go_timeout,
    );
    tracing::info!(
        "{} components started (logs in {}); waiting for their liveliness tokens",
        run.comps.len(),
        cfg.out.join("logs").display()
    );
    if let Err(e) = run.go_no_go(cfg, &stop_flag) {
        run.stop_all();
        return Err(e);
    }
    let recording = cfg.out.join("run.mcap");
    tracing::info!(
        "go after {:.1} s: {} robots, {} clock, {}, {} steps; recording {}",
        run.sup.since_start(Instant::now()),
        run.view.ids().len(),
        cfg.clock,
        cfg.method.name(),
        cfg.steps,
        recording.display()
    );
    let views = recorder_views(cfg);
    if let Some(w) = views.web {
        let port = views
            .web_grpc_port
            .unwrap_or(interfaces::launch::DEFAULT_WEB_GRPC_PORT);
        tracing::info!(
            "Rerun web viewer (read-only): {}",
            interfaces::launch::web_url(w, port)
        );
    }
    if let Some(f) = views.foxglove {
        tracing::info!(
            "Foxglove (read-only): ws://{}:{} (Foxglove: Open connection, Foxglove WebSocket)",
            interfaces::launch::view_host(f),
            f.port()
        );
    }
    if let Some(r) = &cfg.ros2 {
        tracing::info!(
            "ROS 2 face on domain {0}: ROS_DOMAIN_ID={0} RMW_IMPLEMENTATION=rmw_zenoh_cpp ros2 topic list (topics /{1}<i>/pose, odom, cmd_vel, plan, /tf, /formation_error, /diagnostics, /camera/image/compressed)",
            r.domain_id,
            r.prefix
        );
    }
    if let Err(e) = arm(&session, &keys, &issuer, run.view.ids(), &run.sup) {
        run.stop_all();
        return Err(e);
    }
    let (interrupted, run_seconds) = run.supervise(cfg, s, &session, &issuer, &stop_flag)?;
    let completed_steps = run.view.completed_steps();
    run.shutdown(&session, &issuer);
    let _ = session.close().wait();
    Ok(UpOutcome {
        dead: run.dead,
        completed_steps,
        interrupted,
        recording,
        run_seconds,
    })
}

/// The launcher's subscriptions, delivering into `tx`: every liveliness and readiness token
/// (with those already there), and the streams the live table shows (plans and traces, the
/// bulk of the traffic, are the recorder's).
fn watch(
    session: &zenoh::Session,
    keys: &interfaces::keys::Keys,
    tx: std::sync::mpsc::Sender<Input>,
) -> Result<Vec<zenoh::pubsub::Subscriber<()>>, node::NodeError> {
    let alive = |k: &str, up: bool| Some(Input::Alive(k.to_owned(), up));
    let mut subs = vec![
        node::liveliness_into(session, &keys.liveliness_all(), tx.clone(), alive)?,
        node::liveliness_into(session, &keys.ready_all(), tx.clone(), alive)?,
    ];
    for stream in [
        Stream::Pose,
        Stream::State,
        Stream::Cmd,
        Stream::Trace,
        Stream::Event,
        Stream::ControllerEvent,
    ] {
        subs.push(node::subscribe_into(
            session,
            &keys.all_robots(stream),
            tx.clone(),
            |k, data| Some(Input::Message(k.to_owned(), data)),
        )?);
    }
    Ok(subs)
}

/// Starts this host's components of the plan (the others are placeholders, watched by their
/// tokens); on a failure, stops the ones started.
fn start_all(cfg: &UpConfig, s: &Scenario) -> Result<Vec<Component_>, UpError> {
    let mut comps: Vec<Component_> = Vec::new();
    // The simulated bases of this run are new bases: no latch of an earlier run in this folder.
    let _ = std::fs::remove_dir_all(cfg.out.join(SIM_STATE_DIR));
    for p in plan(cfg, s) {
        let here = match (&cfg.host, &p.host) {
            (Some(mine), Some(theirs)) => mine == theirs,
            _ => true,
        };
        if !here {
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
            continue;
        }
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
    Ok(comps)
}

/// The supervisor's view of a component: its token, and for a controller the restart delay
/// of each of its robot's injected crashes, in step order.
fn member(c: &Component_, s: &Scenario) -> Member {
    let mut crashes: Vec<&interfaces::config::Crash> = s
        .faults
        .crashes
        .iter()
        .filter(|x| c.token.1 == Component::Controller && x.robot.0 == c.token.0)
        .collect();
    crashes.sort_by_key(|x| x.at_step);
    let ts = s.sampling_period.get();
    Member {
        name: c.name.clone(),
        token: c.token,
        remote: c.remote.clone(),
        crashes: crashes
            .iter()
            .map(|x| {
                x.restart_after
                    .map(|r| Duration::from_secs_f64(r as f64 * ts))
            })
            .collect(),
    }
}

/// Bases start disarmed: arms them, and refuses to go unless every one confirms.
fn arm(
    session: &zenoh::Session,
    keys: &interfaces::keys::Keys,
    issuer: &str,
    ids: &[u16],
    sup: &Supervisor,
) -> Result<(), UpError> {
    let armed = ops::orders::send(
        session,
        keys,
        issuer,
        ops::orders::Order::Arm(None),
        ids,
        Duration::from_secs(5),
    )
    .map_err(|e| UpError::Zenoh(e.to_string()))?;
    if !armed.missing.is_empty() {
        return Err(UpError::NoGo {
            seconds: sup.since_start(Instant::now()),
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
    Ok(())
}

/// A run under way: the processes (this driver's), the supervisor and the live view (cores),
/// the deaths as the user reads them, and the launcher's inputs.
struct Run {
    comps: Vec<Component_>,
    sup: Supervisor,
    view: LiveView,
    dead: Vec<String>,
    /// The supervisor's deaths already in `dead`.
    rendered: usize,
    rx: Receiver<Input>,
}

impl Run {
    /// Takes the inputs that arrived (waiting at most 50 ms for the first).
    fn drain(&mut self) {
        let first = self.rx.recv_timeout(Duration::from_millis(50)).ok();
        let rest: Vec<Input> = self.rx.try_iter().collect();
        for i in first.into_iter().chain(rest) {
            match i {
                Input::Alive(key, up) => self.sup.token(key, up),
                // Stamped as it is taken, as the command ages of the table need.
                Input::Message(key, data) => self.view.absorb(&key, &data, Instant::now()),
            }
        }
    }

    /// Passes every local process that exited to the supervisor, and says what it decided.
    fn check_exits(&mut self) {
        let now = Instant::now();
        for i in 0..self.comps.len() {
            let c = &mut self.comps[i];
            if c.exited.is_some() {
                continue;
            }
            let Some(Ok(Some(st))) = c.child.as_mut().map(Child::try_wait) else {
                continue;
            };
            c.exited = Some(st.to_string());
            match self.sup.exited(i, st.code(), st.to_string(), now) {
                ExitVerdict::RestartAt(t) => tracing::info!(
                    "{} crashed (injected by [faults]); restarting it in {:.2} s",
                    c.name,
                    t.saturating_duration_since(now).as_secs_f64()
                ),
                ExitVerdict::StaysDown => {
                    tracing::info!("{} crashed (injected by [faults]); it stays down", c.name)
                }
                ExitVerdict::Died => {}
            }
        }
        self.render_deaths();
    }

    /// The supervisor's new deaths, in the user's words (with the end of the log when it is
    /// here).
    fn render_deaths(&mut self) {
        let deaths: Vec<Death> = self.sup.deaths()[self.rendered..].to_vec();
        self.rendered = self.sup.deaths().len();
        for d in deaths {
            let text = match d {
                Death::Exited { member, status } => {
                    let c = &self.comps[member];
                    format!(
                        "{} exited ({status}); its log {} ends:\n    {}",
                        c.name,
                        c.log.display(),
                        tail(&c.log, 5)
                    )
                }
                Death::TokenGone { member } => {
                    let c = &self.comps[member];
                    match &c.remote {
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
                    }
                }
                Death::RestartFailed { member, why } => {
                    format!("restarting {}: {why}", self.comps[member].name)
                }
            };
            self.dead.push(text);
        }
    }

    /// A failure the supervisor does not decide (the run's own), after its deaths so far.
    fn fail(&mut self, why: String) {
        self.render_deaths();
        self.dead.push(why);
    }

    fn stop_all(&mut self) {
        for c in self.comps.iter_mut().rev() {
            stop(c, Duration::from_secs(2));
        }
    }

    /// Go/no-go: waits until every component's token is present and every controller ready;
    /// no-go when one dies first, at the timeout or when the operator stops.
    fn go_no_go(&mut self, cfg: &UpConfig, stop_flag: &AtomicBool) -> Result<(), UpError> {
        loop {
            self.drain();
            self.check_exits();
            let now = Instant::now();
            match self.sup.go_no_go(now, stop_flag.load(Ordering::Relaxed)) {
                GoNoGo::Wait => {}
                GoNoGo::Go => return Ok(()),
                GoNoGo::Died => {
                    return Err(UpError::NoGo {
                        seconds: self.sup.since_start(now),
                        missing: self.dead.join("\n"),
                    })
                }
                GoNoGo::Missing(missing) => {
                    return Err(UpError::NoGo {
                        seconds: self.sup.since_start(now),
                        missing: self.why_missing(cfg, &missing),
                    })
                }
            }
        }
    }

    /// Why go/no-go found these components missing: where each runs and the end of its log.
    fn why_missing(&self, cfg: &UpConfig, missing: &[(usize, String)]) -> String {
        let manifest = cfg
            .net
            .manifest
            .as_deref()
            .unwrap_or(Path::new("?"))
            .display();
        let logs: Vec<String> = missing
            .iter()
            .map(|&(i, _)| {
                let c = &self.comps[i];
                match &c.remote {
                    Some(h) => format!(
                        "{} runs on host {h}: is `fleet up --manifest {manifest} --host {h}` running there? Its log is there; `fleet doctor --manifest {manifest}` explains what it sees",
                        c.name,
                    ),
                    None => format!("{} ends:\n    {}", c.log.display(), tail(&c.log, 3)),
                }
            })
            .collect();
        let names: Vec<&str> = missing.iter().map(|(_, n)| n.as_str()).collect();
        format!(
            "no liveliness token from {}; {}",
            names.join(", "),
            logs.join("\n")
        )
    }

    /// Restarts the crashed components whose delay is over.
    fn restart_due(&mut self, cfg: &UpConfig) {
        for i in self.sup.due_restarts(Instant::now()) {
            let c = &mut self.comps[i];
            match respawn(cfg, c) {
                Ok(()) => tracing::info!("{} started again (log {})", c.name, c.log.display()),
                Err(e) => self.sup.restart_failed(i, e.to_string()),
            }
        }
        self.render_deaths();
    }

    /// The run: the start signal until the camera's first frame, the launcher's telemetry,
    /// restarts, lost tokens, the live table, until every controller has traced the last step
    /// (or real time is over), every controller is gone, the run stalls, or Ctrl-C (an
    /// e-stop). Returns whether it was interrupted and the seconds from the start signal.
    fn supervise(
        &mut self,
        cfg: &UpConfig,
        s: &Scenario,
        session: &zenoh::Session,
        issuer: &str,
        stop_flag: &AtomicBool,
    ) -> Result<(bool, f64), UpError> {
        let keys = cfg.net.keys();
        let start = Starter::new(&keys, issuer)?;
        let run_start = Instant::now();
        let mut beat = Beat::new(run_start);
        let mut table = TableOut::new();
        let ts = s.sampling_period.get();
        let mut end =
            supervise::RunEnd::new(cfg.clock == Clock::Realtime, cfg.steps, ts, run_start);
        let last_step = cfg.steps.saturating_sub(1);
        let mut interrupted = false;
        loop {
            let frame = self.view.frame();
            beat.send(
                session,
                &keys,
                interfaces::telemetry::ComponentState::Active,
                format!("running `{}` ({} clock)", s.name, cfg.clock),
                [
                    ("robots", self.view.ids().len() as f64),
                    ("frame", frame as f64),
                    ("dead_components", self.dead.len() as f64),
                ],
            );
            if self.view.before_first_pose() {
                start.maybe_send(session);
            }
            self.drain();
            self.check_exits();
            self.restart_due(cfg);
            self.sup.lost(Instant::now());
            self.render_deaths();
            let live = self.sup.live_controllers();
            // Done when every live controller's last trace is out (it follows the command and
            // the state, so the recorder has the whole step too), or as [`RunEnd`] says.
            let traced = self.view.traced_through(&live, last_step);
            let ending = end.check(Instant::now(), frame, live.len(), traced);
            let finished = ending == Some(supervise::Ending::Finished);
            table.show(&self.view, finished);
            if finished {
                break;
            }
            if ending == Some(supervise::Ending::NoController) {
                self.fail("every controller is gone".into());
                break;
            }
            if stop_flag.load(Ordering::Relaxed) {
                interrupted = true;
                estop(session, &keys, issuer, self.view.ids());
                break;
            }
            if let Some(supervise::Ending::Stalled { seconds, frame }) = ending {
                self.fail(format!(
                    "the run made no step for {seconds:.0} s (stalled at step {frame} of {})",
                    cfg.steps
                ));
                break;
            }
        }
        beat.send(
            session,
            &keys,
            interfaces::telemetry::ComponentState::Poweroff,
            "stopping the stack".into(),
            [
                ("robots", self.view.ids().len() as f64),
                ("frame", 0.0),
                ("dead_components", self.dead.len() as f64),
            ],
        );
        Ok((interrupted, run_start.elapsed().as_secs_f64()))
    }

    /// The end of a run: the bases on other hosts disarmed first (their host agents stop them
    /// once this session is gone), then the orderly stop: the bases (they stop the robots),
    /// the recorder (it closes the file with what it has), the controllers and the camera.
    fn shutdown(&mut self, session: &zenoh::Session, issuer: &str) {
        let remote_bases: Vec<u16> = self
            .comps
            .iter()
            .filter(|c| c.remote.is_some() && c.token.1 == Component::RobotBridge)
            .map(|c| c.token.0)
            .collect();
        if !remote_bases.is_empty() {
            let keys = self.sup.keys().clone();
            match ops::orders::send(
                session,
                &keys,
                issuer,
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
        for kind in [
            Component::RobotBridge,
            Component::Recorder,
            Component::Controller,
            Component::CameraLocalizer,
        ] {
            for c in self.comps.iter_mut().filter(|c| c.token.1 == kind) {
                stop(c, Duration::from_secs(10));
            }
        }
    }
}

/// Ctrl-C is an e-stop: latched at every base before anything is stopped.
fn estop(session: &zenoh::Session, keys: &interfaces::keys::Keys, issuer: &str, ids: &[u16]) {
    match ops::orders::send(
        session,
        keys,
        issuer,
        ops::orders::Order::Estop,
        ids,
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
}

/// The start signal: the same order (one number), repeated every 0.5 s until the first pose
/// shows the camera has it.
struct Starter {
    key: String,
    order: Vec<u8>,
    last: std::cell::Cell<Option<Instant>>,
}

impl Starter {
    fn new(keys: &interfaces::keys::Keys, issuer: &str) -> Result<Starter, UpError> {
        let order = interfaces::codec::encode(&interfaces::telemetry::Start {
            header: interfaces::telemetry::order_header(
                ops::orders::now(),
                interfaces::orders::next_seq(ops::orders::now().0, None),
            ),
        })
        .map_err(|e| UpError::Zenoh(e.to_string()))?;
        Ok(Starter {
            key: keys.order(issuer, interfaces::orders::OrderKind::Start),
            order,
            last: std::cell::Cell::new(None),
        })
    }

    fn maybe_send(&self, session: &zenoh::Session) {
        if supervise::resend_due(self.last.get(), Instant::now()) {
            let _ = node::put_json(session, self.key.as_str(), self.order.clone());
            self.last.set(Some(Instant::now()));
        }
    }
}

/// The launcher's own telemetry (system 0, component fleet), from its loop.
struct Beat {
    tel: interfaces::telemetry::Telemetry,
    started: Instant,
}

impl Beat {
    fn new(started: Instant) -> Beat {
        Beat {
            tel: interfaces::telemetry::Telemetry::new(
                interfaces::Sender {
                    system: 0,
                    component: Component::Fleet,
                },
                0.0,
            ),
            started,
        }
    }

    fn send(
        &mut self,
        session: &zenoh::Session,
        keys: &interfaces::keys::Keys,
        state: interfaces::telemetry::ComponentState,
        reason: String,
        c: [(&str, f64); 3],
    ) {
        let now = self.started.elapsed().as_secs_f64();
        let out = self.tel.update(now, ops::orders::now(), state, reason, || {
            interfaces::telemetry::counters(c)
        });
        node::publish_telemetry(session, keys, &self.tel, out);
    }
}

/// The live table on stderr: redrawn in place on a terminal (4 Hz), a new table every 2 s
/// otherwise (a log file).
struct TableOut {
    tty: bool,
    last: Instant,
    lines: usize,
}

impl TableOut {
    fn new() -> TableOut {
        TableOut {
            tty: std::io::stderr().is_terminal(),
            last: Instant::now(),
            lines: 0,
        }
    }

    fn show(&mut self, view: &LiveView, force: bool) {
        let every = Duration::from_millis(if self.tty { 250 } else { 2000 });
        if !force && self.last.elapsed() <= every {
            return;
        }
        use std::io::Write as _;
        let table = view.render(Instant::now());
        let mut err = std::io::stderr().lock();
        // A closed stderr (a log collector gone) ends the table, not the run.
        if self.tty && self.lines > 0 {
            let _ = write!(err, "\x1b[{}A", self.lines);
        }
        let _ = err.write_all(table.as_bytes());
        self.lines = table.lines().count();
        self.last = Instant::now();
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> Scenario {
        let text = include_str!("../../scenarios/paper.toml");
        Scenario::from_toml_str(text, "paper.toml").unwrap()
    }

    #[test]
    fn up_refuses_bad_timeouts_dropout_when_stepped_and_the_fleet_wide_stop() {
        let s = paper();
        let f = Path::new("paper.toml");
        assert!(check(&s, f, Clock::Realtime, 30.0, 0.2, 0.8).is_ok());
        for (go, cmd, deadline, flag) in [
            (0.0, 0.2, 0.8, "--go-timeout"),
            (30.0, f64::NAN, 0.8, "--cmd-timeout"),
            (30.0, 0.2, -1.0, "--deadline"),
        ] {
            let e = check(&s, f, Clock::Realtime, go, cmd, deadline).unwrap_err();
            assert!(e.to_string().starts_with(flag), "{e}");
        }
        let mut lossy = paper();
        lossy.camera.dropout = serde_json::from_str("0.1").unwrap();
        assert!(check(&lossy, f, Clock::Realtime, 30.0, 0.2, 0.8).is_ok());
        let e = check(&lossy, f, Clock::Stepped, 30.0, 0.2, 0.8).unwrap_err();
        assert!(e.to_string().contains("camera.dropout"), "{e}");
        let mut fleet = paper();
        fleet.online.nash_stop = interfaces::config::NashStop::Fleet;
        let e = check(&fleet, f, Clock::Realtime, 30.0, 0.2, 0.8).unwrap_err();
        assert!(e.to_string().contains("nash_stop"), "{e}");
    }
}
