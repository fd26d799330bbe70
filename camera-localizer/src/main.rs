//! `camera-localizer`: robot poses over Zenoh. `sim` is the simulated camera of the live stack.

use anyhow::Context as _;
use camera_localizer::sim::SimCamera;
use clap::{Parser, Subcommand};
use interfaces::cli::NetArgs;
use interfaces::clock::Clock;
use interfaces::codec;
use interfaces::config::Scenario;
use interfaces::keys::Stream;
use interfaces::msg::{FaultEvent, Pose};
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

#[derive(Parser, Debug)]
#[command(
    name = "camera-localizer",
    version,
    about = "Robot poses for the controllers: the simulated camera"
)]
struct Cli {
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
        /// Scenario file (TOML).
        #[arg(long)]
        scenario: PathBuf,
        /// stepped or realtime.
        #[arg(long, default_value = "realtime")]
        clock: Clock,
        /// Frames to publish (default: the scenario's steps); then the camera idles.
        #[arg(long)]
        steps: Option<u64>,
        /// Wait for the start signal on `<ns>/fleet/start` (what `fleet up` sends once every
        /// component is up) before frame 0.
        #[arg(long)]
        wait_start: bool,
        #[command(flatten)]
        net: NetArgs,
    },
}

fn main() -> ExitCode {
    let Command::Sim {
        scenario,
        clock,
        steps,
        wait_start,
        net,
    } = Cli::parse().command;
    let s = match Scenario::from_file(&scenario) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    if let Some(why) = refuse(&s, clock) {
        eprintln!("error: {}: {why}", scenario.display());
        return ExitCode::from(2);
    }
    match sim(
        &s,
        clock,
        steps.unwrap_or(u64::from(s.steps)),
        wait_start,
        &net,
    ) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(1)
        }
    }
}

use interfaces::clock::system_stamp;

enum Input {
    Truth(Vec<u8>),
    Start,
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

fn sim(
    s: &Scenario,
    clock: Clock,
    steps: u64,
    wait_start: bool,
    net: &NetArgs,
) -> anyhow::Result<()> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("installing signal handlers")?;
    }
    let keys = net.keys();
    let mut config = zenoh::Config::default();
    for (k, v) in net.settings().config_pairs() {
        config
            .insert_json5(&k, &v)
            .map_err(|e| anyhow::anyhow!("Zenoh setting {k} = {v}: {e}"))?;
    }
    let session = zenoh::open(config)
        .wait()
        .map_err(|e| anyhow::anyhow!("opening the Zenoh session: {e}"))?;
    let z = |e: zenoh::Error| anyhow::anyhow!("{e}");
    let (tx, rx) = channel::<Input>();
    let tx2 = tx.clone();
    let tx3 = tx.clone();
    let _truths = session
        .declare_subscriber(keys.all_robots(Stream::Truth))
        .callback(move |sample| {
            let _ = tx.send(Input::Truth(sample.payload().to_bytes().into_owned()));
        })
        .wait()
        .map_err(z)?;
    let _start = session
        .declare_subscriber(keys.fleet("start"))
        .callback(move |_| {
            let _ = tx2.send(Input::Start);
        })
        .wait()
        .map_err(z)?;
    let _alive = session
        .liveliness()
        .declare_subscriber(keys.liveliness_all())
        .history(true)
        .callback(move |sample| {
            let up = sample.kind() == zenoh::sample::SampleKind::Put;
            let _ = tx3.send(Input::Alive(sample.key_expr().as_str().to_owned(), up));
        })
        .wait()
        .map_err(z)?;
    let wanted = net.wait_for_keys().map_err(anyhow::Error::msg)?;
    let mut present: std::collections::BTreeSet<String> = Default::default();
    let token = session
        .liveliness()
        .declare_token(keys.liveliness(0, Component::CameraLocalizer))
        .wait()
        .map_err(z)?;
    let ids: Vec<RobotId> = s.robots.iter().map(|r| r.id).collect();
    let ts = s.sampling_period.get();
    let mut camera = SimCamera::new(s);
    // Truths by robot: with the stepped clock every frame waiting; in real time the newest.
    let mut truths: BTreeMap<RobotId, BTreeMap<u64, [f64; 3]>> = BTreeMap::new();
    let mut started = !wait_start;
    // Each robot's pose key is its own stream: numbered apart, so that its controller counts
    // lost and reordered poses.
    let mut seqs: BTreeMap<RobotId, Sequences> = BTreeMap::new();
    let send = |key: String, b: Vec<u8>| {
        let _ = session
            .put(key, b)
            .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
            .wait();
    };
    let mut publish = |p: &Pose| {
        let mut p = p.clone();
        p.header.seq = seqs.entry(p.robot).or_default().next(Stream::Pose);
        if let Ok(b) = codec::encode(&p) {
            send(keys.robot(p.robot, Stream::Pose), b);
        }
    };
    // The dropout bursts of [faults], announced where they act.
    let fault_events = |camera: &SimCamera, k: u64, stamp: Stamp| {
        for f in camera.fault_events(k) {
            let header = interfaces::Header {
                stamp,
                seq: k,
                sender: interfaces::Sender {
                    system: 0,
                    component: Component::CameraLocalizer,
                },
            };
            let ev = FaultEvent::new(header, f.robot, f.kind, f.step, f.detail);
            eprintln!("camera-localizer: fault: {}", ev.detail);
            if let Ok(b) = codec::encode(&ev) {
                send(keys.robot(f.robot, Stream::Fault), b);
            }
        }
    };
    let mut tel = Telemetry::new(
        interfaces::Sender {
            system: 0,
            component: Component::CameraLocalizer,
        },
        0.0,
    );
    let up = Instant::now();
    let (mut detections, mut dropouts) = (0u64, 0u64);
    let mut recent: VecDeque<Instant> = VecDeque::new();
    let telemetry = |tel: &mut Telemetry,
                     state: (ComponentState, String),
                     frames: u64,
                     detections: u64,
                     dropouts: u64,
                     recent: &mut VecDeque<Instant>| {
        while recent
            .front()
            .is_some_and(|t| t.elapsed() > Duration::from_secs(1))
        {
            recent.pop_front();
        }
        let rate = recent.len() as f64;
        let out = tel.update(
            up.elapsed().as_secs_f64(),
            system_stamp(),
            state.0,
            state.1,
            || {
                counters([
                    ("frames", frames as f64),
                    ("frame_rate", rate),
                    ("detections", detections as f64),
                    ("dropouts", dropouts as f64),
                ])
            },
        );
        for (stream, b) in out {
            send(keys.robot(RobotId(0), stream), b);
        }
    };
    let absorb = |i: Input,
                  truths: &mut BTreeMap<RobotId, BTreeMap<u64, [f64; 3]>>,
                  started: &mut bool,
                  present: &mut std::collections::BTreeSet<String>| match i {
        Input::Start => *started = true,
        Input::Alive(key, up) => {
            if up {
                present.insert(key);
            } else {
                present.remove(&key);
            }
        }
        Input::Truth(b) => {
            if let Ok(t) = codec::decode::<Pose>(&b) {
                let frames = truths.entry(t.robot).or_default();
                if clock == Clock::Realtime {
                    frames.clear();
                }
                frames.insert(t.frame, [t.x, t.y, t.theta]);
            }
        }
    };
    eprintln!(
        "camera-localizer: simulated camera for {} robots, {clock} clock, {steps} frames{}",
        ids.len(),
        if wait_start {
            ", waiting for the start signal"
        } else {
            ""
        }
    );
    let mut k = 0u64;
    let mut t0: Option<Instant> = None;
    let mut delayed: VecDeque<(Instant, Pose)> = VecDeque::new();
    let mut waiting_since: Option<Instant> = None;
    let mut told = false;
    let latency = Duration::from_secs_f64(camera.latency());
    while !stop.load(Ordering::Relaxed) {
        let state = if !started {
            (
                ComponentState::Standby,
                "waiting for the start signal".to_owned(),
            )
        } else if k >= steps {
            (
                ComponentState::Standby,
                format!("all {steps} frames published"),
            )
        } else {
            (ComponentState::Active, "publishing frames".to_owned())
        };
        telemetry(&mut tel, state, k, detections, dropouts, &mut recent);
        // What to wait for next: the start signal, the next frame's truths (stepped), or the
        // next frame time or delayed pose (real time).
        let wake = match (started, clock) {
            (false, _) | (true, Clock::Stepped) => Instant::now() + Duration::from_millis(50),
            // Every frame is out: only the delayed poses and the heartbeat are left.
            (true, Clock::Realtime) if k >= steps => {
                let beat = Instant::now() + Duration::from_millis(50);
                delayed.front().map_or(beat, |(t, _)| (*t).min(beat))
            }
            (true, Clock::Realtime) => {
                let next = t0.map_or(Instant::now(), |t| {
                    t + Duration::from_secs_f64(k as f64 * ts)
                });
                let due = delayed.front().map(|(t, _)| *t);
                due.map_or(next, |d| d.min(next))
            }
        };
        let now = Instant::now();
        if wake > now {
            match rx.recv_timeout(wake - now) {
                Ok(i) => absorb(i, &mut truths, &mut started, &mut present),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
        }
        while let Ok(i) = rx.try_recv() {
            absorb(i, &mut truths, &mut started, &mut present);
        }
        while delayed.front().is_some_and(|(t, _)| *t <= Instant::now()) {
            if let Some((_, p)) = delayed.pop_front() {
                publish(&p);
            }
        }
        // Frame 0 waits for every component it publishes to (--wait-for).
        if !started || k >= steps || (k == 0 && !wanted.iter().all(|w| present.contains(w))) {
            continue;
        }
        match clock {
            Clock::Stepped => {
                let missing: Vec<String> = ids
                    .iter()
                    .filter(|id| !truths.get(id).is_some_and(|f| f.contains_key(&k)))
                    .map(|id| id.to_string())
                    .collect();
                if !missing.is_empty() {
                    // Frame k waits for every base; say who keeps it waiting.
                    let since = *waiting_since.get_or_insert_with(Instant::now);
                    if since.elapsed() > Duration::from_secs(10) && !told {
                        told = true;
                        eprintln!(
                            "camera-localizer: frame {k} waits for the true pose of robot(s) {} (no command of step {} reached their base: its controller or base is late)",
                            missing.join(", "),
                            k.saturating_sub(1)
                        );
                    }
                    continue;
                }
                waiting_since = None;
                told = false;
                let stamp = Stamp::of_step(k, ts);
                fault_events(&camera, k, stamp);
                for id in &ids {
                    let truth = truths.get_mut(id).and_then(|f| f.remove(&k));
                    match truth.and_then(|t| camera.observe(*id, k, stamp, t)) {
                        Some(p) => {
                            detections += 1;
                            publish(&p);
                        }
                        None => dropouts += 1,
                    }
                }
                recent.push_back(Instant::now());
                for f in truths.values_mut() {
                    f.retain(|frame, _| *frame > k);
                }
                k += 1;
            }
            Clock::Realtime => {
                let start = *t0.get_or_insert_with(Instant::now);
                if Instant::now() < start + Duration::from_secs_f64(k as f64 * ts) {
                    continue;
                }
                let stamp = system_stamp();
                fault_events(&camera, k, stamp);
                for id in &ids {
                    let truth = truths.get(id).and_then(|f| f.values().next_back().copied());
                    match truth.and_then(|t| camera.observe(*id, k, stamp, t)) {
                        Some(p) => {
                            detections += 1;
                            if latency.is_zero() {
                                publish(&p);
                            } else {
                                delayed.push_back((Instant::now() + latency, p));
                            }
                        }
                        None => dropouts += 1,
                    }
                }
                recent.push_back(Instant::now());
                k += 1;
            }
        }
        if k == steps {
            eprintln!("camera-localizer: published {steps} frames");
        }
    }
    telemetry(
        &mut tel,
        (ComponentState::Poweroff, "stopping".into()),
        k,
        detections,
        dropouts,
        &mut recent,
    );
    let _ = token.undeclare().wait();
    let _ = session.close().wait();
    eprintln!("camera-localizer: stopped after {k} frames");
    Ok(())
}
