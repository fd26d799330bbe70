//! `camera-localizer`: robot poses over Zenoh. `sim` is the simulated camera of the live stack.

use camera_localizer::config::CameraConfig;
use camera_localizer::frame::{expand, Files, FrameSource, Raw};
use camera_localizer::pipeline::ImageClock;
use camera_localizer::rendered::RenderedCamera;
use camera_localizer::schedule::{Next, Schedule};
use camera_localizer::sim::SimCamera;
use clap::{Parser, Subcommand};
use interfaces::cli::NetArgs;
use interfaces::clock::Clock;
use interfaces::codec;
use interfaces::config::Scenario;
use interfaces::keys::Stream;
use interfaces::launch::CameraSim;
use interfaces::msg::{CameraEvent, CameraImage, FaultEvent, Pose, PoseFrame};
use interfaces::telemetry::{counters, ComponentState, Sequences, Telemetry};
use interfaces::{Component, RobotId, Stamp};
use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{channel, RecvTimeoutError};
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::Wait;

mod tools;

#[derive(Parser, Debug)]
#[command(
    name = "camera-localizer",
    version,
    about = "Robot poses for the controllers: AprilTags seen by an overhead camera calibrated to the floor, or the simulated camera",
    long_about = "Robot poses for the controllers, one `pose` per robot and frame on <ns>/robot/<id>/pose.\n\nA real camera: write camera.toml (intrinsics YAML, floor.toml with the reference tags, the robots' tags), run `calibrate` on frames of the floor, then `run`. `locate` runs the same pipeline offline and prints JSON lines; `render` draws synthetic frames through the same camera model; `bench` times the pipeline. `sim` is the simulated camera of the live stack (with --rendered, through rendered frames and the real detector)."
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
    /// The simulated camera: subscribes the simulated bases' `<ns>/robot/*/truth` and publishes
    /// each robot's `<ns>/robot/<id>/pose` with the frame number k, one frame per Ts, with the
    /// noise, quantisation, latency and dropout of the scenario's [camera] table. With the
    /// stepped clock frame k is published when every robot's truth of frame k is in (latency
    /// does not apply). Declares `<ns>/alive/0/camera-localizer`; stops on SIGINT / SIGTERM.
    Sim {
        #[command(flatten)]
        launch: CameraSim,
        #[command(flatten)]
        net: NetArgs,
    },
    /// The camera localiser: frames from files, raw grey frames on stdin, or a V4L2 camera
    /// through detection, the floor calibration and the height correction to one `pose` per
    /// robot and frame; events for a robot not seen, a duplicate tag or a jump
    /// (`<ns>/robot/<id>/camera/event`); a downscaled image with the detections on
    /// `<ns>/camera/<id>/image` every [publish] image_period; heartbeat and status.
    /// Declares `<ns>/alive/0/camera-localizer`; stops on SIGINT / SIGTERM or at the end of
    /// the frames.
    Run {
        /// Camera config (TOML).
        #[arg(long)]
        config: PathBuf,
        #[command(flatten)]
        source: SourceArgs,
        /// Frames per second to pace file and stdin frames at, and their capture rate (frame n
        /// taken at n / RATE s, for the jump check). Default: as fast as they are processed,
        /// with no jump check (their capture times are unknown); a camera runs at its own rate
        /// and its frames' stamps are used.
        #[arg(long)]
        rate: Option<f64>,
        #[command(flatten)]
        net: NetArgs,
    },
    /// The same pipeline offline: one JSON line per frame on stdout ({"frame", "file",
    /// "robots": [{"id", "x", "y", "theta", "quality"}], "findings", "tags"}). No Zenoh.
    Locate {
        /// Camera config (TOML).
        #[arg(long)]
        config: PathBuf,
        #[command(flatten)]
        source: SourceArgs,
        /// The frames' capture rate: frame n was taken at n / FPS s, and poses that jump
        /// further than a robot can move in that time are held back. Without it the capture
        /// times are unknown and no pose is held back.
        #[arg(long)]
        fps: Option<f64>,
    },
    /// The camera's pose over the floor from frames that show the floor's reference tags
    /// (at least 4): writes the config's `extrinsics` file (or --out) and prints each tag's
    /// reprojection error; refuses (exit 1) when a tag's RMS error is above
    /// max_reprojection_px, naming the tag.
    Calibrate {
        /// Camera config (TOML).
        #[arg(long)]
        config: PathBuf,
        /// Image files or folders of them.
        #[arg(long, num_args = 1.., required = true)]
        frames: Vec<PathBuf>,
        /// Where to write the camera pose (default: the config's `extrinsics`).
        #[arg(long)]
        out: Option<PathBuf>,
        /// The floor's reference tags (default: the config's `floor`).
        #[arg(long)]
        floor: Option<PathBuf>,
    },
    /// Synthetic frames through the config's camera ([mount] pose, intrinsics, distortion,
    /// [look] blur, noise and exposure): the floor tags and the robots at the given poses.
    Render {
        /// Camera config (TOML).
        #[arg(long)]
        config: PathBuf,
        /// A robot's true pose, ID:X,Y,THETA (m, m, rad); repeat for more robots.
        #[arg(long, value_name = "ID:X,Y,THETA")]
        pose: Vec<String>,
        /// Output PNG (or .pgm).
        #[arg(long)]
        out: PathBuf,
        /// Seed of the noise.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Milliseconds per frame of detection and localisation on rendered frames (4 robots and
    /// the config's floor tags), clean and at two noise levels, with the config's [detector]
    /// settings (threads included).
    Bench {
        /// Camera config (TOML); its robots are placed on a circle in view.
        #[arg(long)]
        config: PathBuf,
        /// Frames per case.
        #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u32).range(1..))]
        frames: u32,
    },
}

#[derive(clap::Args, Debug, Clone)]
struct SourceArgs {
    /// Image files (PNG, PGM) or folders of them, in name order.
    #[arg(long, num_args = 1.., conflicts_with_all = ["raw", "device"])]
    frames: Vec<PathBuf>,
    /// Raw 8-bit grey frames of WIDTHxHEIGHT on stdin (`ffmpeg -i in.mp4 -f rawvideo -pix_fmt
    /// gray -`).
    #[arg(long, value_name = "WIDTHxHEIGHT", conflicts_with = "device")]
    raw: Option<String>,
    /// A V4L2 camera, e.g. /dev/video0 (built with `--features v4l2`).
    #[arg(long)]
    device: Option<PathBuf>,
}

impl SourceArgs {
    fn open(&self) -> anyhow::Result<Box<dyn FrameSource + Send>> {
        if let Some(r) = &self.raw {
            let (w, h) = r
                .split_once(['x', 'X'])
                .and_then(|(w, h)| Some((w.parse::<u32>().ok()?, h.parse::<u32>().ok()?)))
                .filter(|(w, h)| *w > 0 && *h > 0)
                .ok_or_else(|| anyhow::anyhow!("--raw {r}: expected WIDTHxHEIGHT, e.g. 640x480"))?;
            return Ok(Box::new(Raw::new(std::io::stdin(), w, h)));
        }
        if let Some(d) = &self.device {
            return open_device(d);
        }
        if self.frames.is_empty() {
            anyhow::bail!("no frames: give --frames FILES..., --raw WxH (stdin) or --device");
        }
        Ok(Box::new(Files::new(expand(&self.frames)?)))
    }
}

#[cfg(feature = "v4l2")]
fn open_device(d: &std::path::Path) -> anyhow::Result<Box<dyn FrameSource + Send>> {
    Ok(Box::new(camera_localizer::v4l2::Camera::open(d)?))
}

#[cfg(not(feature = "v4l2"))]
fn open_device(d: &std::path::Path) -> anyhow::Result<Box<dyn FrameSource + Send>> {
    anyhow::bail!(
        "--device {}: this build has no V4L2 support; rebuild with `cargo build --release -p camera-localizer --features v4l2`",
        d.display()
    )
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    node::log::init("camera-localizer", cli.log_format);
    let (scenario, clock, steps, wait_start, rendered, net) = match cli.command {
        Command::Sim {
            launch:
                CameraSim {
                    scenario,
                    clock,
                    steps,
                    wait_start,
                    rendered,
                },
            net,
        } => (scenario, clock, steps, wait_start, rendered, net),
        other => {
            return match tools::run(other) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    tracing::error!("{e:#}");
                    ExitCode::from(1)
                }
            }
        }
    };
    let s = match Scenario::from_file(&scenario) {
        Ok(s) => s,
        Err(e) => {
            tracing::error!("{e}");
            return ExitCode::from(2);
        }
    };
    if let Some(why) = refuse(&s, clock) {
        tracing::error!("{}: {why}", scenario.display());
        return ExitCode::from(2);
    }
    let eye = match rendered {
        None => Eye::Sim(Box::new(SimCamera::new(&s))),
        Some(c) => match rendered_camera(&c, &s) {
            Ok(r) => Eye::Rendered(Box::new(r)),
            Err(e) => {
                tracing::error!("{e:#}");
                return ExitCode::from(2);
            }
        },
    };
    let run = SimRun {
        clock,
        steps: steps.unwrap_or(u64::from(s.steps)),
        wait_start,
    };
    match sim(&s, run, &net, eye) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e:#}");
            ExitCode::from(1)
        }
    }
}

use interfaces::clock::system_stamp;

enum Input {
    /// A message on (key, payload).
    Truth(String, Vec<u8>),
    Start(String, Vec<u8>),
    Alive(String, bool),
}

/// Why the simulated camera refuses to run.
fn refuse(s: &Scenario, clock: Clock) -> Option<String> {
    if clock != Clock::Stepped {
        return None;
    }
    if s.camera.dropout.get() > 0.0 {
        return Some("camera.dropout must be 0 with the stepped clock: a lost pose means no command, and the next frame would wait for it forever".to_owned());
    }
    (!s.faults.is_empty()).then(|| interfaces::faults::STEPPED_REFUSAL.to_owned())
}

/// The stop flag that SIGINT / SIGTERM set, and the Zenoh session of `net` (`sim` and `run`).
fn open_session(net: &NetArgs) -> anyhow::Result<(Arc<AtomicBool>, zenoh::Session)> {
    let stop = node::stop_flag()?;
    let settings = net
        .settings_as(Component::CameraLocalizer, 0)
        .map_err(anyhow::Error::msg)?;
    Ok((stop, node::open(&settings)?))
}

/// Where the simulated camera's poses come from.
enum Eye {
    /// True poses with the scenario's [camera] noise.
    Sim(Box<SimCamera>),
    /// Rendered frames through the AprilTag pipeline.
    Rendered(Box<RenderedCamera>),
}

/// What a frame of the simulated camera gave.
#[derive(Default)]
struct Seen {
    poses: Vec<Pose>,
    /// Why robots had no pose (rendered camera).
    findings: Vec<String>,
    lost: u64,
    events: Vec<CameraEvent>,
    image: Option<CameraImage>,
}

impl Eye {
    fn latency(&self) -> f64 {
        match self {
            Eye::Sim(c) => c.latency(),
            Eye::Rendered(_) => 0.0,
        }
    }

    /// Frame `k` of the robots' truths (None: no truth yet).
    fn frame(
        &mut self,
        k: u64,
        stamp: Stamp,
        truths: &[(RobotId, Option<[f64; 3]>)],
        images: &mut ImageClock,
    ) -> anyhow::Result<Seen> {
        let mut seen = Seen::default();
        match self {
            Eye::Sim(camera) => {
                for (id, t) in truths {
                    match t.and_then(|t| camera.observe(*id, k, stamp, t)) {
                        Some(p) => seen.poses.push(p),
                        None => seen.lost += 1,
                    }
                }
            }
            Eye::Rendered(r) => {
                let poses: Vec<(u16, [f64; 3])> = truths
                    .iter()
                    .filter_map(|(id, t)| Some((id.0, (*t)?)))
                    .collect();
                let (g, out) = r
                    .frame(k, stamp.as_secs(), &poses)
                    .map_err(anyhow::Error::msg)?;
                seen.poses = out.pose_messages(k, stamp);
                seen.lost = (truths.len() - seen.poses.len()) as u64;
                seen.events = out.event_messages(k, stamp);
                let p = &r.config().config.publish;
                if images.due(stamp.as_secs()) {
                    // A frame without its image is still a frame: say why and go on.
                    match r
                        .pipeline
                        .image_message(&g, &out, k, stamp, p.camera, p.image_downscale)
                    {
                        Ok(i) => seen.image = Some(i),
                        Err(e) => tracing::info!("image of frame {k}: {e}"),
                    }
                }
                seen.findings = out.findings.iter().map(|f| f.describe()).collect();
            }
        }
        Ok(seen)
    }
}

/// The rendered camera of `--rendered`, checked against the scenario's robots.
fn rendered_camera(file: &std::path::Path, s: &Scenario) -> anyhow::Result<RenderedCamera> {
    let loaded = CameraConfig::load(file)?;
    for r in &s.robots {
        if !loaded.config.robots.iter().any(|c| c.id == r.id.0) {
            anyhow::bail!(
                "{}: no [[robot]] with id {} (the scenario's robot): every simulated robot needs a tag",
                file.display(),
                r.id
            );
        }
    }
    let cam = RenderedCamera::new(loaded, s.seed)
        .map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?;
    tracing::info!(
        "rendered camera {} calibrated from the bare floor, {:.3} px RMS",
        file.display(),
        cam.calibration_rms_px
    );
    Ok(cam)
}

/// What the real-time camera holds back for its latency.
enum Out {
    Pose(Pose),
    Frame(PoseFrame),
}

/// How the simulated camera runs: its clock, its frames, whether frame 0 waits for the start.
#[derive(Debug, Clone, Copy)]
struct SimRun {
    clock: Clock,
    steps: u64,
    wait_start: bool,
}

fn sim(s: &Scenario, run: SimRun, net: &NetArgs, eye: Eye) -> anyhow::Result<()> {
    let SimRun {
        clock,
        steps,
        wait_start,
    } = run;
    let (stop, session) = open_session(net)?;
    let keys = net.keys();
    let (tx, rx) = channel::<Input>();
    let _subs = [
        node::subscribe_into(
            &session,
            &keys.all_robots(Stream::Truth),
            tx.clone(),
            |k, b| Some(Input::Truth(k.to_owned(), b)),
        )?,
        node::subscribe_into(
            &session,
            &keys.orders_of(interfaces::orders::OrderKind::Start),
            tx.clone(),
            |k, b| Some(Input::Start(k.to_owned(), b)),
        )?,
        node::liveliness_into(&session, &keys.liveliness_all(), tx, |k, up| {
            Some(Input::Alive(k.to_owned(), up))
        })?,
    ];
    let token = node::token(&session, &keys.liveliness(0, Component::CameraLocalizer))?;
    let mut cam = SimCam::new(s, run, net, eye, &session, &keys)?;
    tracing::info!(
        "simulated camera for {} robots, {clock} clock, {steps} frames{}",
        s.robots.len(),
        if wait_start {
            ", waiting for the start signal"
        } else {
            ""
        }
    );
    while !stop.load(Ordering::Relaxed) {
        cam.telemetry(cam.state());
        if !cam.wait(&rx) {
            break;
        }
        for m in cam.sched.due(Instant::now()) {
            cam.out.send(m);
        }
        // Frame 0 waits for every component it publishes to (--wait-for).
        let listening = cam.wanted.iter().all(|w| cam.present.contains(w));
        let k = cam.sched.frame();
        match cam.sched.next(Instant::now(), listening) {
            Next::Idle => {}
            Next::Waiting { missing, tell } => {
                if tell {
                    let m: Vec<String> = missing.iter().map(|id| id.to_string()).collect();
                    tracing::info!(
                        "frame {k} waits for the true pose of robot(s) {} (no command of step {} reached their base: its controller or base is late)",
                        m.join(", "),
                        k.saturating_sub(1)
                    );
                }
            }
            Next::Take { k, truths } => cam.take(k, &truths)?,
        }
    }
    let k = cam.sched.frame();
    cam.telemetry((ComponentState::Poweroff, "stopping".into()));
    let _ = token.undeclare().wait();
    let _ = session.close().wait();
    tracing::info!("stopped after {k} frames");
    Ok(())
}

/// The simulated camera service between its wake-ups: the frame schedule, what it sees and
/// publishes, and its telemetry.
struct SimCam<'a> {
    session: &'a zenoh::Session,
    keys: &'a interfaces::keys::Keys,
    clock: Clock,
    ts: f64,
    steps: u64,
    robots: usize,
    sched: Schedule<Out>,
    guard: camera_localizer::guard::Guard,
    /// The liveliness tokens present, and those frame 0 waits for (--wait-for).
    present: std::collections::BTreeSet<String>,
    wanted: Vec<String>,
    eye: Eye,
    images: ImageClock,
    /// The scenario's camera faults (events).
    faults: SimCamera,
    out: SimOut<'a>,
    tel: Telemetry,
    up: Instant,
    detections: u64,
    dropouts: u64,
    /// The frames of the last second, for the frame rate.
    recent: VecDeque<Instant>,
}

impl<'a> SimCam<'a> {
    fn new(
        s: &Scenario,
        run: SimRun,
        net: &NetArgs,
        eye: Eye,
        session: &'a zenoh::Session,
        keys: &'a interfaces::keys::Keys,
    ) -> anyhow::Result<SimCam<'a>> {
        let SimRun {
            clock,
            steps,
            wait_start,
        } = run;
        let ids: Vec<RobotId> = s.robots.iter().map(|r| r.id).collect();
        let ts = s.sampling_period.get();
        let (image_period, image_key) = match &eye {
            Eye::Sim(_) => (0.0, String::new()),
            Eye::Rendered(r) => (
                r.config().config.publish.image_period,
                keys.camera_image(r.config().config.publish.camera),
            ),
        };
        // The stepped camera has no latency: a frame is a step.
        let latency = match clock {
            Clock::Stepped => Duration::ZERO,
            Clock::Realtime => Duration::from_secs_f64(eye.latency()),
        };
        Ok(SimCam {
            session,
            keys,
            clock,
            ts,
            steps,
            robots: ids.len(),
            sched: Schedule::new(clock, ts, steps, ids, latency, !wait_start),
            guard: camera_localizer::guard::Guard::new(
                keys.clone(),
                net.authority().map_err(anyhow::Error::msg)?,
            ),
            present: Default::default(),
            wanted: net.wait_for_keys().map_err(anyhow::Error::msg)?,
            eye,
            images: ImageClock::new(image_period),
            faults: SimCamera::new(s),
            out: SimOut::new(session, keys, s.safety.filter, image_key),
            tel: Telemetry::new(
                interfaces::Sender {
                    system: 0,
                    component: Component::CameraLocalizer,
                },
                0.0,
            ),
            up: Instant::now(),
            detections: 0,
            dropouts: 0,
            recent: VecDeque::new(),
        })
    }

    /// The state the heartbeat says.
    fn state(&self) -> (ComponentState, String) {
        if !self.sched.started() {
            (
                ComponentState::Standby,
                "waiting for the start signal".to_owned(),
            )
        } else if self.sched.done() {
            (
                ComponentState::Standby,
                format!("all {} frames published", self.steps),
            )
        } else {
            (ComponentState::Active, "publishing frames".to_owned())
        }
    }

    /// Heartbeat and status when due.
    fn telemetry(&mut self, state: (ComponentState, String)) {
        while self
            .recent
            .front()
            .is_some_and(|t| t.elapsed() > Duration::from_secs(1))
        {
            self.recent.pop_front();
        }
        let (frames, rate) = (self.sched.frame(), self.recent.len() as f64);
        let (detections, dropouts) = (self.detections, self.dropouts);
        let guard = &self.guard;
        let update = self.tel.update(
            self.up.elapsed().as_secs_f64(),
            system_stamp(),
            state.0,
            state.1,
            || {
                counters([
                    ("frames", frames as f64),
                    ("frame_rate", rate),
                    ("detections", detections as f64),
                    ("dropouts", dropouts as f64),
                    ("mismatched", guard.mismatched as f64),
                    ("orders_refused", guard.refused() as f64),
                ])
            },
        );
        node::publish_telemetry(self.session, self.keys, &self.tel, update);
    }

    fn absorb(&mut self, i: Input) {
        use camera_localizer::guard::StartVerdict;
        match i {
            Input::Start(key, b) => match self.guard.start(&key, &b) {
                StartVerdict::Start => self.sched.start(),
                StartVerdict::Repeat => {}
                StartVerdict::Refused(why) => tracing::info!("{why}"),
            },
            Input::Alive(key, up) => {
                if up {
                    self.present.insert(key);
                } else {
                    self.present.remove(&key);
                }
            }
            Input::Truth(key, b) => {
                // Filed under the robot its key names, and only if the body agrees.
                if let Some(t) = self.guard.truth(&key, &b) {
                    self.sched.truth(t.robot, t.frame, [t.x, t.y, t.theta]);
                }
            }
        }
    }

    /// Waits for the start signal, the next frame's truths (stepped), or the next frame time
    /// or delayed pose (real time), and takes every input that came (false: the inputs are
    /// gone).
    fn wait(&mut self, rx: &std::sync::mpsc::Receiver<Input>) -> bool {
        let now = Instant::now();
        let wake = self.sched.wake(now);
        if wake > now {
            match rx.recv_timeout(wake - now) {
                Ok(i) => self.absorb(i),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => return false,
            }
        }
        while let Ok(i) = rx.try_recv() {
            self.absorb(i);
        }
        true
    }

    /// Frame k of the true poses: seen by the eye, each pose (and the frame of every pose,
    /// for the safety filters) published after the latency, the camera's extras.
    fn take(&mut self, k: u64, truths: &[(RobotId, Option<[f64; 3]>)]) -> anyhow::Result<()> {
        let stamp = match self.clock {
            Clock::Stepped => Stamp::of_step(k, self.ts),
            Clock::Realtime => system_stamp(),
        };
        self.out.fault_events(&self.faults, k, stamp);
        let seen = self.eye.frame(k, stamp, truths, &mut self.images)?;
        let now = Instant::now();
        for p in &seen.poses {
            self.detections += 1;
            if let Some(m) = self.sched.publish(now, Out::Pose(p.clone())) {
                self.out.send(m);
            }
        }
        if self.out.filtering {
            let f = PoseFrame::of(camera_header(k, stamp), k, &seen.poses);
            if let Some(m) = self.sched.publish(now, Out::Frame(f)) {
                self.out.send(m);
            }
        }
        self.dropouts += seen.lost;
        self.out.extras(&seen);
        if self.clock == Clock::Stepped && seen.lost > 0 {
            // With the stepped clock a missing pose stops the fleet (its controller waits for
            // it, and frame k + 1 for its base): end with the reason rather than hang.
            anyhow::bail!(
                "frame {k}: the rendered camera localised {} of {} robots ({}); the stepped clock needs every robot in every frame",
                seen.poses.len(),
                self.robots,
                seen.findings.join("; ")
            );
        }
        self.recent.push_back(Instant::now());
        self.sched.taken();
        if self.sched.done() {
            tracing::info!("published {} frames", self.steps);
        }
        Ok(())
    }
}

/// The camera's header of frame k's messages (its frame events and frames of poses).
fn camera_header(k: u64, stamp: Stamp) -> interfaces::Header {
    interfaces::Header {
        stamp,
        seq: k,
        sender: interfaces::Sender {
            system: 0,
            component: Component::CameraLocalizer,
        },
    }
}

/// What the simulated camera publishes: each robot's poses (numbered per robot, so that its
/// controller counts lost and reordered poses), the frame of every pose (for the controllers'
/// safety filters, sent only when they filter), frame events, images and fault events.
struct SimOut<'a> {
    session: &'a zenoh::Session,
    keys: &'a interfaces::keys::Keys,
    filtering: bool,
    image_key: String,
    seqs: BTreeMap<RobotId, Sequences>,
}

impl<'a> SimOut<'a> {
    fn new(
        session: &'a zenoh::Session,
        keys: &'a interfaces::keys::Keys,
        filtering: bool,
        image_key: String,
    ) -> SimOut<'a> {
        SimOut {
            session,
            keys,
            filtering,
            image_key,
            seqs: BTreeMap::new(),
        }
    }

    fn put(&self, key: String, b: Vec<u8>) {
        let _ = node::put_json(self.session, key, b);
    }

    fn send(&mut self, m: Out) {
        match m {
            Out::Pose(mut p) => {
                p.header.seq = self.seqs.entry(p.robot).or_default().next(Stream::Pose);
                if let Ok(b) = codec::encode(&p) {
                    self.put(self.keys.robot(p.robot, Stream::Pose), b);
                }
            }
            Out::Frame(f) => {
                if let Ok(b) = codec::encode(&f) {
                    self.put(self.keys.robot(RobotId(0), Stream::Poses), b);
                }
            }
        }
    }

    /// A frame's events and image.
    fn extras(&self, seen: &Seen) {
        for ev in &seen.events {
            tracing::info!("frame {}: {}", ev.frame, ev.detail);
            if let Ok(b) = codec::encode(ev) {
                self.put(self.keys.robot(ev.robot, Stream::CameraEvent), b);
            }
        }
        if let Some(b) = seen.image.as_ref().and_then(|i| codec::encode(i).ok()) {
            self.put(self.image_key.clone(), b);
        }
    }

    /// The dropout bursts of [faults], announced where they act.
    fn fault_events(&self, faults: &SimCamera, k: u64, stamp: Stamp) {
        for f in faults.fault_events(k) {
            let ev = FaultEvent::new(camera_header(k, stamp), f.robot, f.kind, f.step, f.detail);
            tracing::info!("fault: {}", ev.detail);
            if let Ok(b) = codec::encode(&ev) {
                self.put(self.keys.robot(f.robot, Stream::Fault), b);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use interfaces::launch::CameraDevice;

    #[test]
    fn the_launchers_command_lines_parse_into_the_same_options() {
        let sim = CameraSim {
            scenario: "runs/s.toml".into(),
            clock: Clock::Stepped,
            steps: Some(120),
            wait_start: true,
            rendered: Some("scenarios/camera/lab.toml".into()),
        };
        let argv: Vec<String> = std::iter::once("camera-localizer".to_owned())
            .chain(sim.argv())
            .collect();
        let Command::Sim { launch, .. } = Cli::try_parse_from(&argv).unwrap().command else {
            panic!("{argv:?} is not `sim`");
        };
        assert_eq!(launch, sim);
        let device = CameraDevice {
            config: "camera.toml".into(),
            device: "/dev/video2".into(),
        };
        let argv: Vec<String> = std::iter::once("camera-localizer".to_owned())
            .chain(device.argv())
            .collect();
        let Command::Run { config, source, .. } = Cli::try_parse_from(&argv).unwrap().command
        else {
            panic!("{argv:?} is not `run`");
        };
        assert_eq!(config, device.config);
        assert_eq!(source.device.as_ref(), Some(&device.device));
        assert!(source.frames.is_empty() && source.raw.is_none());
    }
}
