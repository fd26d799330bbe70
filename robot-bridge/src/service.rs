//! The bridge service: subscribes its robot's `cmd`, drives the base (a serial Kobuki, or the
//! plant directly with `--sim`), publishes `odom` (and `truth` in simulation) and reports every
//! refused, clamped or watchdog event on `event`. Runs on Zenoh's synchronous API from a plain
//! thread at 50 Hz, or, with the stepped clock ([`run_stepped`]), one sample per command.

use crate::bridge::{BridgeConfig, BridgeCore, Report};
use crate::serial::{LinkEvent, SerialHost};
use interfaces::codec;
use interfaces::keys::{Keys, Stream};
use interfaces::msg::Command;
use interfaces::msg::{BridgeEvent, BridgeEventKind, Odom, Pose};
use interfaces::net::NetSettings;
use interfaces::{Component, Header, Sender, Stamp};
use plant::{Pose2, SimRobot};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use zenoh::Wait;

/// The base the bridge drives.
#[derive(Debug)]
pub enum Base {
    /// The plant of (2), with the disturbance f_d(k) of the step being commanded (while the
    /// base moves: a stopped base does not turn).
    Sim(SimRobot),
    Serial(Box<SerialHost>),
}

#[derive(Debug, Clone)]
pub struct ServiceConfig {
    pub bridge: BridgeConfig,
    pub keys: Keys,
    pub net: NetSettings,
    /// Stop after this long (None: until SIGINT / SIGTERM).
    pub duration: Option<Duration>,
}

/// The bridge's clock: nanoseconds since the UNIX epoch (command validity is compared with it).
pub fn now_stamp() -> Stamp {
    Stamp(
        SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64),
    )
}

pub fn open_session(net: &NetSettings) -> zenoh::Result<zenoh::Session> {
    let mut config = zenoh::Config::default();
    for (k, v) in net.config_pairs() {
        config.insert_json5(&k, &v)?;
    }
    zenoh::open(config).wait()
}

/// Runs the service until `stop` is set (or the duration ends). Returns the number of events.
pub fn run(cfg: ServiceConfig, mut base: Base, stop: Arc<AtomicBool>) -> anyhow::Result<u64> {
    let robot = cfg.bridge.robot;
    let session =
        open_session(&cfg.net).map_err(|e| anyhow::anyhow!("opening the Zenoh session: {e}"))?;
    let sub = session
        .declare_subscriber(cfg.keys.robot(robot, Stream::Cmd))
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let token = session
        .liveliness()
        .declare_token(cfg.keys.liveliness(robot.0, Component::RobotBridge))
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let sender = Sender {
        system: robot.0,
        component: Component::RobotBridge,
    };
    let mut core = BridgeCore::new(cfg.bridge);
    let mut seq = 0u64;
    let mut events = 0u64;
    let mut publish = |stream: Stream, bytes: Vec<u8>| {
        let _ = session
            .put(cfg.keys.robot(robot, stream), bytes)
            .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
            .wait();
    };
    let header = |seq: &mut u64| {
        *seq += 1;
        Header {
            stamp: now_stamp(),
            seq: *seq,
            sender,
        }
    };
    let report = |r: Report, seq: &mut u64, publish: &mut dyn FnMut(Stream, Vec<u8>)| {
        eprintln!("robot-bridge[{robot}]: {:?}: {}", r.0, r.1);
        let ev = BridgeEvent {
            header: header(seq),
            robot,
            kind: r.0,
            detail: r.1,
        };
        if let Ok(b) = codec::encode(&ev) {
            publish(Stream::Event, b);
        }
    };
    let start = Instant::now();
    let mut pacer = crate::pace::Pacer::new(Duration::from_millis(20));
    let mut last = Instant::now();
    while !stop.load(Ordering::Relaxed) && cfg.duration.is_none_or(|d| start.elapsed() < d) {
        while let Ok(Some(sample)) = sub.try_recv() {
            let payload = sample.payload().to_bytes();
            for r in core.on_command(now_stamp(), &payload) {
                events += 1;
                report(r, &mut seq, &mut publish);
            }
        }
        let ((v, w), r) = core.tick(now_stamp());
        if let Some(r) = r {
            events += 1;
            report(r, &mut seq, &mut publish);
        }
        let dt = last.elapsed().as_secs_f64();
        last = Instant::now();
        match &mut base {
            Base::Sim(plant) => {
                let f_d = match core.step() {
                    Some(k) if v != 0.0 || w != 0.0 => plant.f_d(k),
                    _ => 0.0,
                };
                plant.advance(dt, v, w, f_d);
                let p = plant.pose();
                let odom = Odom {
                    header: header(&mut seq),
                    robot,
                    x: p.x,
                    y: p.y,
                    theta: p.theta,
                    v,
                    w: w + f_d,
                    battery: 16.7,
                    bumpers: 0,
                    wheel_drops: 0,
                    cliffs: 0,
                };
                if let Ok(b) = codec::encode(&odom) {
                    publish(Stream::Odom, b);
                }
                let truth = Pose {
                    header: header(&mut seq),
                    robot,
                    frame: seq,
                    x: p.x,
                    y: p.y,
                    theta: p.theta,
                    quality: 1.0,
                };
                if let Ok(b) = codec::encode(&truth) {
                    publish(Stream::Truth, b);
                }
            }
            Base::Serial(host) => {
                host.core.set_velocity(v, w);
                let until = Instant::now() + pacer.period();
                while Instant::now() < until {
                    for e in host.poll() {
                        let r = match e {
                            LinkEvent::Opened => {
                                Some((BridgeEventKind::LinkUp, "serial port opened".to_owned()))
                            }
                            LinkEvent::Closed(m) => Some((BridgeEventKind::LinkDown, m)),
                            LinkEvent::Host(crate::host::HostEvent::Incompatible(v)) => Some((
                                BridgeEventKind::LinkDown,
                                format!("firmware {v} refused (major version must be 1)"),
                            )),
                            _ => None,
                        };
                        if let Some(r) = r {
                            events += 1;
                            report(r, &mut seq, &mut publish);
                        }
                    }
                }
                if let (Some(o), Some(s)) = (host.core.odometry(), host.core.sensors()) {
                    let odom = Odom {
                        header: header(&mut seq),
                        robot,
                        x: o.x,
                        y: o.y,
                        theta: o.theta,
                        v: o.v,
                        w: o.w,
                        battery: f64::from(s.battery) / 10.0,
                        bumpers: s.bumper,
                        wheel_drops: s.wheel_drop,
                        cliffs: s.cliff,
                    };
                    if let Ok(b) = codec::encode(&odom) {
                        publish(Stream::Odom, b);
                    }
                }
            }
        }
        pacer.wait();
    }
    // Shutdown: stop the base and say so.
    let r = core.shutdown();
    events += 1;
    report(r, &mut seq, &mut publish);
    if let Base::Serial(host) = &mut base {
        host.stop_now();
    }
    drop(sub);
    let _ = token.undeclare().wait();
    let _ = session.close().wait();
    Ok(events)
}

/// A simulated base at the origin with a constant angular-velocity disturbance (rad/s) and
/// samples of 0.05 s.
pub fn sim_base(robot: interfaces::RobotId, disturbance: f64) -> Base {
    Base::Sim(SimRobot::new(
        robot,
        Pose2 {
            x: 0.0,
            y: 0.0,
            theta: 0.0,
        },
        interfaces::config::Disturbance::Step {
            amplitude: disturbance.into(),
            after_step: -1,
        },
        0.05,
    ))
}

/// The stepped clock: the simulated base integrates exactly one sample per command. It starts at
/// step 0 and publishes its true pose for frame 0 (again every 0.1 s until the first command,
/// for a camera that subscribes late); a command for the current step k is checked like any
/// other (on the simulated clock, Stamp::of_step(k)), applied for one Ts with f_d(k), and the
/// pose of frame k + 1 is published. Commands of other steps are counted and ignored. Returns
/// the number of events.
pub fn run_stepped(
    cfg: ServiceConfig,
    mut plant: SimRobot,
    stop: Arc<AtomicBool>,
) -> anyhow::Result<u64> {
    let robot = cfg.bridge.robot;
    let session =
        open_session(&cfg.net).map_err(|e| anyhow::anyhow!("opening the Zenoh session: {e}"))?;
    let sub = session
        .declare_subscriber(cfg.keys.robot(robot, Stream::Cmd))
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let token = session
        .liveliness()
        .declare_token(cfg.keys.liveliness(robot.0, Component::RobotBridge))
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let sender = Sender {
        system: robot.0,
        component: Component::RobotBridge,
    };
    let ts = plant.ts();
    let mut core = BridgeCore::new(cfg.bridge);
    let (mut seq, mut events, mut k, mut ignored) = (0u64, 0u64, 0u64, 0u64);
    let put = |stream: Stream, bytes: Vec<u8>| {
        let _ = session
            .put(cfg.keys.robot(robot, stream), bytes)
            .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
            .wait();
    };
    let truth = |k: u64, seq: &mut u64, plant: &SimRobot| {
        *seq += 1;
        let p = plant.pose();
        codec::encode(&Pose {
            header: Header {
                stamp: Stamp::of_step(k, ts),
                seq: *seq,
                sender,
            },
            robot,
            frame: k,
            x: p.x,
            y: p.y,
            theta: p.theta,
            quality: 1.0,
        })
    };
    if let Ok(b) = truth(0, &mut seq, &plant) {
        put(Stream::Truth, b);
    }
    let mut last_truth = Instant::now();
    let start = Instant::now();
    while !stop.load(Ordering::Relaxed) && cfg.duration.is_none_or(|d| start.elapsed() < d) {
        let sample = match sub.recv_timeout(Duration::from_millis(50)) {
            Ok(Some(s)) => s,
            Ok(None) => {
                if k == 0 && last_truth.elapsed() >= Duration::from_millis(100) {
                    if let Ok(b) = truth(0, &mut seq, &plant) {
                        put(Stream::Truth, b);
                    }
                    last_truth = Instant::now();
                }
                continue;
            }
            Err(_) => break,
        };
        let payload = sample.payload().to_bytes();
        let step = codec::decode::<Command>(&payload).map(|c| c.step);
        if matches!(step, Ok(s) if s != k) {
            ignored += 1;
            continue;
        }
        let now = Stamp::of_step(k, ts);
        let reports = core.on_command(now, &payload);
        for r in &reports {
            events += 1;
            eprintln!("robot-bridge[{robot}]: {:?}: {}", r.0, r.1);
            seq += 1;
            let ev = BridgeEvent {
                header: Header {
                    stamp: now,
                    seq,
                    sender,
                },
                robot,
                kind: r.0,
                detail: r.1.clone(),
            };
            if let Ok(b) = codec::encode(&ev) {
                put(Stream::Event, b);
            }
        }
        if core.step() != Some(k) {
            // Refused: the base waits for a valid command of this step.
            continue;
        }
        let ((v, w), _) = core.tick(now);
        plant.step(k, v, w);
        k += 1;
        if let Ok(b) = truth(k, &mut seq, &plant) {
            put(Stream::Truth, b);
        }
    }
    eprintln!("robot-bridge[{robot}]: stepped through {k} samples ({ignored} commands of other steps ignored)");
    drop(sub);
    let _ = token.undeclare().wait();
    let _ = session.close().wait();
    Ok(events)
}
