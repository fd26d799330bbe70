//! The bridge service: subscribes its robot's `cmd`, drives the base (a serial Kobuki, or the
//! plant directly with `--sim`), publishes `odom` (and `truth` in simulation) and reports every
//! refused, clamped or watchdog event on `event`. Runs on Zenoh's synchronous API from a plain
//! thread at 50 Hz.

use crate::bridge::{BridgeConfig, BridgeCore, Report};
use crate::serial::{LinkEvent, SerialHost};
use interfaces::codec;
use interfaces::keys::{Keys, Stream};
use interfaces::msg::{BridgeEvent, BridgeEventKind, Odom, Pose};
use interfaces::net::NetSettings;
use interfaces::{Component, Header, Sender, Stamp};
use plant::{Pose2, Unicycle};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use zenoh::Wait;

/// The base the bridge drives.
#[derive(Debug)]
pub enum Base {
    /// The unicycle plant, with a constant angular-velocity disturbance (rad/s).
    Sim {
        plant: Unicycle,
        disturbance: f64,
    },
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
            Base::Sim { plant, disturbance } => {
                let f_d = if v != 0.0 || w != 0.0 {
                    *disturbance
                } else {
                    0.0
                };
                plant.step(v, w, f_d, dt);
                let p = plant.pose;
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

/// A simulated base at the origin.
pub fn sim_base(disturbance: f64) -> Base {
    Base::Sim {
        plant: Unicycle::new(Pose2 {
            x: 0.0,
            y: 0.0,
            theta: 0.0,
        }),
        disturbance,
    }
}
