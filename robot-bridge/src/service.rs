//! The bridge service: subscribes its robot's `cmd`, drives the base (a serial Kobuki, or the
//! plant directly with `--sim`), publishes `odom` (and `truth` in simulation) and reports every
//! refused or watchdog event on `event`. Bases start disarmed; fleet orders
//! (`<ns>/fleet/order/<issuer>/<kind>`) arm, disarm, engage and release the e-stop, through the
//! [`OrderGate`] of `interfaces::orders` (roles, replays, the latch as the set of engages that
//! hold it). The gate's state is written to the state file before a stop is confirmed, and read
//! back at start: a restarted bridge comes back latched. A heartbeat and a status every second, and
//! a state change whenever the state machine moves, all from the loop that drives the base. Runs
//! on Zenoh's synchronous API from a plain thread at 50 Hz (a simulated base: a whole number of
//! ticks per sample, [`sim_tick`]), or, with the stepped clock ([`run_stepped`]), one sample per
//! command.

use crate::bridge::{BridgeConfig, BridgeCore, Report};
use crate::serial::{LinkEvent, SerialHost};
use interfaces::codec;
use interfaces::faults::{Injector, MessageId};
use interfaces::keys::{Keys, Stream};
use interfaces::msg::{
    BridgeEvent, BridgeEventKind, Command, FaultEvent, FaultKind, HasHeader, Odom, Pose,
};
use interfaces::net::NetSettings;
use interfaces::orders::{Authority, GateState, LatchRef, OrderGate, OrderKind, Verdict};
use interfaces::telemetry::{counters, ArmCommand, ComponentState, Estop, Telemetry};
use interfaces::{Component, Header, RobotId, Sender, Stamp};
use plant::{Pose2, SimRobot};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::pubsub::Subscriber;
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
    /// Who may give which order.
    pub authority: Authority,
    /// The gate's state file (the e-stop latch and each issuer's last order).
    pub state_file: PathBuf,
    pub net: NetSettings,
    /// Stop after this long (None: until SIGINT / SIGTERM).
    pub duration: Option<Duration>,
    /// The scenario's `[faults]` (with `--scenario`): faults of the `cmd` link and of the base
    /// link, applied here (real time, simulated base).
    pub faults: Option<Injector>,
}

/// Why the service could not run.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error("Zenoh: {0}")]
    Zenoh(String),
}

/// The gate's state saved in `file` (absent: a bridge that never took an order). A file that
/// cannot be read as one comes back latched, by an engage named `state-file#0` that a release
/// from the ground must name like any other: a bridge that does not know whether it was
/// stopped stays stopped.
pub fn load_state(file: &Path) -> GateState {
    match std::fs::read_to_string(file) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => GateState::default(),
        Ok(text) => serde_json::from_str(&text).unwrap_or_else(|e| {
            tracing::info!(
                "{}: not a state file ({e}): starting latched",
                file.display()
            );
            unreadable_state()
        }),
        Err(e) => {
            tracing::info!("{}: {e}: starting latched", file.display());
            unreadable_state()
        }
    }
}

fn unreadable_state() -> GateState {
    let mut g = GateState::default();
    g.latched_by.insert(LatchRef {
        issuer: "state-file".into(),
        seq: 0,
    });
    g
}

/// Writes the gate's state: to a temporary file, synced, then renamed over the old one, so
/// that a crash leaves the old state or the new one, never half of one.
pub fn save_state(file: &Path, state: &GateState) -> Result<(), String> {
    use std::io::Write as _;
    if let Some(dir) = file.parent() {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    let tmp = file.with_extension("json.tmp");
    let text = serde_json::to_string_pretty(state).map_err(|e| e.to_string())?;
    let mut f = std::fs::File::create(&tmp).map_err(|e| format!("{}: {e}", tmp.display()))?;
    f.write_all(text.as_bytes())
        .and_then(|_| f.sync_all())
        .map_err(|e| format!("{}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, file).map_err(|e| format!("{}: {e}", file.display()))?;
    // The rename itself is durable once the folder is synced.
    if let Some(dir) = file.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::File::open(dir)
            .and_then(|d| d.sync_all())
            .map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    Ok(())
}

/// The bridge's clock: nanoseconds since the UNIX epoch (command validity is compared with it).
pub use interfaces::clock::system_stamp as now_stamp;

/// Commands and orders waiting to be taken, at most (the bridge takes them every loop).
const QUEUE: usize = 256;

pub fn open_session(net: &NetSettings) -> Result<zenoh::Session, node::NodeError> {
    node::open(net)
}

/// The service's side of Zenoh: subscriptions, events, telemetry.
struct Io<'a> {
    session: &'a zenoh::Session,
    keys: &'a Keys,
    robot: RobotId,
    /// This robot's commands, and the fleet's orders with their keys.
    cmd: Receiver<Vec<u8>>,
    orders: Receiver<(String, Vec<u8>)>,
    _subs: [Subscriber<()>; 2],
    /// The two queues' drop counts (a flood beyond QUEUE waiting).
    dropped: [node::Drops; 2],
    tel: Telemetry,
    started: Instant,
    events: u64,
    gate: OrderGate,
    state_file: PathBuf,
    /// The last refused order (issuer, sequence), reported once (senders repeat orders until
    /// confirmed).
    last_refused: Option<(String, u64)>,
    /// Orders whose body disagrees with their key, or that do not decode.
    orders_mismatched: u64,
    /// The state file could not be written (reported once per failure streak).
    save_failed: bool,
    faults: Option<Injector>,
    /// Commands the injection layer delays, and when they arrive.
    held: Vec<(Instant, Vec<u8>)>,
    /// Why the base link is down (an injected outage), if it is.
    link_down: Option<String>,
}

impl<'a> Io<'a> {
    fn open(
        session: &'a zenoh::Session,
        cfg: &'a ServiceConfig,
        core: &mut BridgeCore,
    ) -> Result<Io<'a>, ServiceError> {
        let z = |e: node::NodeError| ServiceError::Zenoh(e.to_string());
        let (keys, robot) = (&cfg.keys, cfg.bridge.robot);
        // Bounded: a flood of commands or orders cannot grow the bridge without limit (the
        // newest are dropped once QUEUE are waiting; commands come at 1/Ts).
        let (cmd_sub, cmd, cmd_q) =
            node::subscribe_bounded(session, &keys.robot(robot, Stream::Cmd), QUEUE, |_, b| {
                Some(b)
            })
            .map_err(z)?;
        let (orders_sub, orders, orders_q) =
            node::subscribe_bounded(session, &keys.orders(), QUEUE, |k, b| {
                Some((k.to_owned(), b))
            })
            .map_err(z)?;
        let subs = [cmd_sub, orders_sub];
        let gate = OrderGate::new(cfg.authority.clone(), load_state(&cfg.state_file));
        if gate.latched() {
            // A restarted bridge comes back latched.
            core.estop(true);
            tracing::info!(
                "e-stop latched (restored from {}: {})",
                cfg.state_file.display(),
                gate.latched_by()
                    .iter()
                    .map(|r| r.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
        Ok(Io {
            session,
            keys,
            robot,
            cmd,
            orders,
            _subs: subs,
            dropped: [cmd_q.drops(), orders_q.drops()],
            tel: Telemetry::new(
                Sender {
                    system: robot.0,
                    component: Component::RobotBridge,
                },
                0.0,
            ),
            started: Instant::now(),
            events: 0,
            gate,
            state_file: cfg.state_file.clone(),
            last_refused: None,
            orders_mismatched: 0,
            save_failed: false,
            faults: None,
            held: Vec::new(),
            link_down: None,
        })
    }

    fn header(&self, stamp: Stamp) -> Header {
        Header {
            stamp,
            seq: 0,
            sender: self.tel.sender(),
        }
    }

    /// Publishes `msg` on the robot's `stream`, numbered per stream.
    fn put<T: Serialize + HasHeader>(&mut self, stream: Stream, mut msg: T) {
        self.tel.number(stream, &mut msg);
        self.send(stream, &msg);
    }

    /// Publishes an already numbered message.
    fn send<T: Serialize>(&self, stream: Stream, msg: &T) {
        if let Ok(b) = codec::encode(msg) {
            let _ = node::put_json(self.session, self.keys.robot(self.robot, stream), b);
        }
    }

    fn report(&mut self, r: Report, stamp: Stamp) {
        tracing::info!("{:?}: {}", r.0, r.1);
        self.events += 1;
        let ev = BridgeEvent {
            header: self.header(stamp),
            robot: self.robot,
            kind: r.0,
            detail: r.1,
        };
        self.put(Stream::Event, ev);
    }

    /// Commands received, in order, with the link statistics counted, through the injection
    /// layer of `[faults]` (lost, delayed or duplicated commands of the `cmd` link).
    fn commands(&mut self) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        let now = Instant::now();
        let (due, later): (Vec<_>, Vec<_>) = std::mem::take(&mut self.held)
            .into_iter()
            .partition(|(t, _)| *t <= now);
        self.held = later;
        out.extend(due.into_iter().map(|(_, b)| b));
        while let Ok(payload) = self.cmd.try_recv() {
            let payload = self.observe(payload);
            let step = codec::decode::<Command>(&payload).ok().map(|c| c.step);
            match (&self.faults, step) {
                (Some(f), Some(k)) => {
                    let d = f.deliver(&MessageId::cmd(self.robot, k));
                    if d.faulted() {
                        let kinds: Vec<String> =
                            d.kinds().iter().map(|k| format!("{k:?}")).collect();
                        let detail = format!("command of step {k}: {}", kinds.join(", "));
                        let header = self.header(now_stamp());
                        let ev = FaultEvent::new(header, self.robot, d.kinds()[0], k, detail)
                            .of_messages("cmd", None, 1);
                        self.put(Stream::Fault, ev);
                    }
                    for delay in d.copies {
                        if delay <= 0.0 {
                            out.push(payload.clone());
                        } else {
                            self.held
                                .push((now + Duration::from_secs_f64(delay), payload.clone()));
                        }
                    }
                }
                _ => out.push(payload),
            }
        }
        out
    }

    /// An injected base-link outage starts or ends (`[faults] base_links`), at step k.
    fn base_link(&mut self, down: bool, k: u64) {
        if down == self.link_down.is_some() {
            return;
        }
        let (kind, fault, detail) = if down {
            (
                BridgeEventKind::LinkDown,
                FaultKind::BaseLinkDown,
                format!("base link lost at step {k} (injected by [faults]): the base keeps its last wheel command"),
            )
        } else {
            (
                BridgeEventKind::LinkUp,
                FaultKind::BaseLinkUp,
                format!("base link back at step {k}"),
            )
        };
        self.link_down =
            down.then(|| "base link lost (injected): commands do not reach the base".into());
        let stamp = now_stamp();
        let ev = FaultEvent::new(self.header(stamp), self.robot, fault, k, detail.clone());
        self.put(Stream::Fault, ev);
        self.report((kind, detail), stamp);
    }

    fn observe(&mut self, payload: Vec<u8>) -> Vec<u8> {
        if let Ok(c) = codec::decode::<Command>(&payload) {
            self.tel.links.observe(c.header(), Stream::Cmd);
        }
        payload
    }

    /// Applies the fleet's orders through the [`OrderGate`]: the issuer and the kind come from
    /// the key, a body that disagrees with them is dropped (counted), an order for another
    /// base is not this bridge's. The gate's state is saved before the order takes effect, so
    /// a stop is on disk before its heartbeat confirms it. A refusal is reported once per
    /// order (senders repeat orders until confirmed).
    fn fleet(&mut self, core: &mut BridgeCore, stamp: Stamp) {
        while let Ok((key, payload)) = self.orders.try_recv() {
            let Some((issuer, kind)) = self.keys.parse_order(&key) else {
                continue;
            };
            let issuer = issuer.to_owned();
            let order = match kind {
                OrderKind::Engage | OrderKind::Release => codec::decode::<Estop>(&payload)
                    .ok()
                    .filter(|e| e.engaged == (kind == OrderKind::Engage))
                    .map(|e| (e.header.seq, None, e.releases)),
                OrderKind::Arm | OrderKind::Disarm => codec::decode::<ArmCommand>(&payload)
                    .ok()
                    .filter(|a| a.armed == (kind == OrderKind::Arm))
                    .map(|a| (a.header.seq, a.robot, Vec::new())),
                OrderKind::Start => continue,
            };
            let Some((seq, target, releases)) = order else {
                self.orders_mismatched += 1;
                continue;
            };
            if target.is_some_and(|r| r != self.robot) {
                continue;
            }
            let before = self.gate.state().clone();
            let verdict = self.gate.admit(&issuer, kind, seq, &releases);
            if self.gate.state() != &before {
                self.save(stamp);
            }
            let r = match verdict {
                Verdict::Apply => match kind {
                    OrderKind::Engage => core.estop(true),
                    OrderKind::Release => core.estop(false),
                    OrderKind::Arm => core.arm(true),
                    OrderKind::Disarm => core.arm(false),
                    OrderKind::Start => None,
                },
                Verdict::Repeat => None,
                Verdict::StillLatched(rest) => Some((
                    BridgeEventKind::OrderRefused,
                    format!(
                        "release #{seq} from {issuer} undid what it named; still latched by {}",
                        rest.iter()
                            .map(|r| r.to_string())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                )),
                Verdict::Refused(why) => Some((BridgeEventKind::OrderRefused, why)),
            };
            let refused = r.as_ref().is_some_and(|r| {
                matches!(
                    r.0,
                    BridgeEventKind::OrderRefused | BridgeEventKind::ArmRefused
                )
            });
            let id = (issuer, seq);
            if refused && self.last_refused.as_ref() == Some(&id) {
                continue;
            }
            if refused {
                self.last_refused = Some(id);
            }
            if let Some(r) = r {
                self.report(r, stamp);
            }
        }
        self.tel.set_latched_by(self.gate.latched_by());
    }

    /// Saves the gate's state; a failure is reported (the base stops all the same).
    fn save(&mut self, stamp: Stamp) {
        match save_state(&self.state_file, self.gate.state()) {
            Ok(()) => self.save_failed = false,
            Err(e) => {
                if !self.save_failed {
                    self.report(
                        (
                            BridgeEventKind::StateNotSaved,
                            format!("the e-stop latch could not be saved: {e}"),
                        ),
                        stamp,
                    );
                }
                self.save_failed = true;
            }
        }
    }

    /// A state change is published at once (with a heartbeat); heartbeat and status every second.
    fn telemetry(&mut self, core: &BridgeCore, stamp: Stamp, extra: &[(&str, f64)]) {
        let (mut state, mut reason) = core.state();
        if let (ComponentState::Active, Some(why)) = (state, &self.link_down) {
            (state, reason) = (ComponentState::Critical, why.clone());
        }
        if state == ComponentState::Emergency && self.save_failed {
            reason = format!(
                "{reason} (NOT saved to {}: a restart would forget it)",
                self.state_file.display()
            );
        }
        self.tel.set_armed(core.armed());
        self.publish(core, stamp, state, reason, extra);
    }

    /// The state machine moved to `state`; its change, heartbeat and status as they are due.
    fn publish(
        &mut self,
        core: &BridgeCore,
        stamp: Stamp,
        state: ComponentState,
        reason: String,
        extra: &[(&str, f64)],
    ) {
        let c = core.counters();
        let dropped: u64 = self.dropped.iter().map(node::Drops::get).sum();
        let now = self.started.elapsed().as_secs_f64();
        self.tel.note_wall_clock(interfaces::clock::system_stamp());
        let out = self.tel.update(now, stamp, state, reason, || {
            counters(
                [
                    ("commands_applied", c.applied as f64),
                    ("commands_out_of_range", c.out_of_range as f64),
                    ("commands_refused", c.refused as f64),
                    ("commands_disarmed", c.disarmed as f64),
                    ("commands_replayed", c.replayed as f64),
                    ("watchdog_stops", c.watchdog_stops as f64),
                    ("mismatched", (c.mismatched + self.orders_mismatched) as f64),
                    ("orders_refused", self.gate.refused as f64),
                    ("inputs_dropped", dropped as f64),
                    ("latched", if self.gate.latched() { 1.0 } else { 0.0 }),
                ]
                .into_iter()
                .chain(extra.iter().copied()),
            )
        });
        node::publish_telemetry(self.session, self.keys, &self.tel, out);
    }

    /// The last state change, with a heartbeat and the final counters (so that every view and
    /// the recording see the poweroff).
    fn poweroff(&mut self, core: &BridgeCore, stamp: Stamp) {
        self.tel.set_armed(false);
        self.publish(
            core,
            stamp,
            ComponentState::Poweroff,
            "shutting down".into(),
            &[],
        );
    }
}

/// Runs the service until `stop` is set (or the duration ends). Returns the number of events.
pub fn run(cfg: ServiceConfig, mut base: Base, stop: Arc<AtomicBool>) -> Result<u64, ServiceError> {
    let robot = cfg.bridge.robot;
    let session = open_session(&cfg.net).map_err(|e| ServiceError::Zenoh(e.to_string()))?;
    let mut core = BridgeCore::new(cfg.bridge);
    let mut io = Io::open(&session, &cfg, &mut core)?;
    io.faults = cfg.faults.clone();
    // What the base runs while its link is down (the firmware keeps the last wheel command
    // until its own timeout), and since when.
    let mut wheels = (0.0, 0.0);
    let mut outage: Option<Instant> = None;
    let token = node::token(
        &session,
        &cfg.keys.liveliness(robot.0, Component::RobotBridge),
    )
    .map_err(|e| ServiceError::Zenoh(e.to_string()))?;
    let start = Instant::now();
    let mut pacer = crate::pace::Pacer::new(match &base {
        Base::Sim(plant) => sim_tick(plant.ts()),
        Base::Serial(_) => SERIAL_TICK,
    });
    let mut last = Instant::now();
    let mut frame = 0u64;
    // What the simulated base's wheels run since `last`.
    let mut applied = (0.0, 0.0);
    let sim_link = |core: &BridgeCore| match (&cfg.faults, core.step()) {
        (Some(f), Some(k)) => f.base_link_down(robot, k),
        _ => false,
    };
    while !stop.load(Ordering::Relaxed) && cfg.duration.is_none_or(|d| start.elapsed() < d) {
        let is_sim = matches!(base, Base::Sim(_));
        let (v, w, down) = drive(&mut io, &mut core, &mut wheels, &mut outage, |c| {
            is_sim && sim_link(c)
        });
        let mut extra: Vec<(&str, f64)> = Vec::new();
        match &mut base {
            Base::Sim(plant) => {
                // Named choice: a command drives the simulated base from the moment it arrives
                // (to within SIM_POLL, the loop below), as the Kobuki's firmware applies a
                // Base Control within its 20 ms cycle; the plant advanced to now with what ran
                // before it. (Until 2026-12-24 the command read at a tick drove the tick just
                // ended, so a command acted up to a tick before it arrived and the delay the
                // controller compensates was not the one the base had.)
                let f_d = sim_f_d(plant, &core, applied);
                plant.advance(last.elapsed().as_secs_f64(), applied.0, applied.1, f_d);
                last = Instant::now();
                applied = (v, w);
                let p = plant.pose();
                let f_d = sim_f_d(plant, &core, applied);
                let odom = (!down).then(|| Odom {
                    header: io.header(now_stamp()),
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
                });
                // No odometry without the link; the camera still sees where the robot is.
                if let Some(odom) = odom {
                    io.put(Stream::Odom, odom);
                }
                frame += 1;
                let truth = Pose {
                    header: io.header(now_stamp()),
                    robot,
                    frame,
                    x: p.x,
                    y: p.y,
                    theta: p.theta,
                    quality: 1.0,
                };
                io.put(Stream::Truth, truth);
                extra.extend([("link_up", if down { 0.0 } else { 1.0 }), ("battery", 16.7)]);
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
                            io.report(r, now_stamp());
                        }
                    }
                }
                let alive = host.core.is_alive(host.now());
                extra.push(("link_up", if alive { 1.0 } else { 0.0 }));
                if let (Some(o), Some(s)) = (host.core.odometry(), host.core.sensors()) {
                    extra.push(("battery", f64::from(s.battery) / 10.0));
                    let odom = Odom {
                        header: io.header(now_stamp()),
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
                    io.put(Stream::Odom, odom);
                }
            }
        }
        io.telemetry(&core, now_stamp(), &extra);
        if let Base::Sim(plant) = &mut base {
            // Commands act as they arrive until the next tick's truth.
            while pacer.remaining() > SIM_POLL && !stop.load(Ordering::Relaxed) {
                std::thread::sleep(SIM_POLL);
                let (v, w, _) = drive(&mut io, &mut core, &mut wheels, &mut outage, sim_link);
                if (v, w) != applied {
                    let f_d = sim_f_d(plant, &core, applied);
                    plant.advance(last.elapsed().as_secs_f64(), applied.0, applied.1, f_d);
                    last = Instant::now();
                    applied = (v, w);
                }
            }
        }
        pacer.wait();
    }
    // Shutdown: stop the base and say so.
    let r = core.shutdown();
    io.report(r, now_stamp());
    io.poweroff(&core, now_stamp());
    if let Base::Serial(host) = &mut base {
        host.stop_now();
    }
    let events = io.events;
    drop(io);
    let _ = token.undeclare().wait();
    let _ = session.close().wait();
    Ok(events)
}

/// One pass of the bridge's input side: orders, commands, the watchdog and the base link
/// (`link_down` says whether `[faults]` holds the simulated base's link down now). Returns the
/// wheel command the base runs and whether its link is down: with the link down the base keeps
/// its last wheel command until the firmware's own timeout.
fn drive(
    io: &mut Io,
    core: &mut BridgeCore,
    wheels: &mut (f64, f64),
    outage: &mut Option<Instant>,
    link_down: impl Fn(&BridgeCore) -> bool,
) -> (f64, f64, bool) {
    io.fleet(core, now_stamp());
    for payload in io.commands() {
        for r in core.on_command(now_stamp(), &payload) {
            io.report(r, now_stamp());
        }
    }
    let ((v, w), r) = core.tick(now_stamp());
    if let Some(r) = r {
        io.report(r, now_stamp());
    }
    let down = link_down(core);
    if let Some(k) = core.step() {
        io.base_link(down, k);
    }
    if down {
        let since = *outage.get_or_insert_with(Instant::now);
        if since.elapsed() > Duration::from_secs_f64(FIRMWARE_TIMEOUT) {
            *wheels = (0.0, 0.0);
        }
    } else {
        *outage = None;
        *wheels = (v, w);
    }
    (wheels.0, wheels.1, down)
}

/// The disturbance f_d(k) of the simulated base's current step while its wheels turn. k is the
/// step of the newest command, also over the part of the sample the previous command still
/// drives: as in lockstep, f_d(k) acts over sample k, from frame k on, whichever command runs.
fn sim_f_d(plant: &SimRobot, core: &BridgeCore, (v, w): (f64, f64)) -> f64 {
    match core.step() {
        Some(k) if v != 0.0 || w != 0.0 => plant.f_d(k),
        _ => 0.0,
    }
}

/// How often the simulated base looks for a command between its ticks.
const SIM_POLL: Duration = Duration::from_millis(1);

/// The Kobuki firmware stops the wheels this long after the last Base Control (s).
const FIRMWARE_TIMEOUT: f64 = 5.0;

/// The serial loop's period: the Kobuki's 50 Hz feedback.
const SERIAL_TICK: Duration = Duration::from_millis(20);

/// The simulated base's loop period in real time: the whole fraction of Ts nearest to the
/// Kobuki's 20 ms from below (Ts / 3 = 16.7 ms for Ts = 0.05 s). A named choice: at 20 ms
/// against 20 frames a second (2.5 ticks a frame) a command was held alternately for two and
/// three ticks (40 and 60 ms) and the camera's truth alternated between two ages, a
/// period-2 excitation that locked neighbouring robots into a chattering cycle (speed at
/// v_max every other step) in some real-time runs (docs/src/guide/live-stack.md, "The live stack"). With whole
/// ticks per sample, commands that arrive at the same point of their samples are each held for
/// Ts, and every truth has the same age.
pub fn sim_tick(ts: f64) -> Duration {
    // The tolerance keeps whole multiples of 20 ms whole (0.14 / 0.02 = 7.000000000000001).
    let ticks = (ts / SERIAL_TICK.as_secs_f64() - 1e-9).ceil().max(1.0);
    Duration::from_secs_f64(ts / ticks)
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
/// pose of frame k + 1 is published. Commands of other steps are counted and ignored; while the
/// base is disarmed or e-stopped it does not step. Returns the number of events.
pub fn run_stepped(
    cfg: ServiceConfig,
    mut plant: SimRobot,
    stop: Arc<AtomicBool>,
) -> Result<u64, ServiceError> {
    let robot = cfg.bridge.robot;
    let session = open_session(&cfg.net).map_err(|e| ServiceError::Zenoh(e.to_string()))?;
    let mut core = BridgeCore::new(cfg.bridge);
    let mut io = Io::open(&session, &cfg, &mut core)?;
    let token = node::token(
        &session,
        &cfg.keys.liveliness(robot.0, Component::RobotBridge),
    )
    .map_err(|e| ServiceError::Zenoh(e.to_string()))?;
    let ts = plant.ts();
    let (mut k, mut ignored) = (0u64, 0u64);
    let truth = |k: u64, io: &mut Io, plant: &SimRobot| {
        let p = plant.pose();
        let msg = Pose {
            header: io.header(Stamp::of_step(k, ts)),
            robot,
            frame: k,
            x: p.x,
            y: p.y,
            theta: p.theta,
            quality: 1.0,
        };
        io.put(Stream::Truth, msg);
    };
    truth(0, &mut io, &plant);
    let mut last_truth = Instant::now();
    let start = Instant::now();
    let sim = [("link_up", 1.0), ("battery", 16.7)];
    while !stop.load(Ordering::Relaxed) && cfg.duration.is_none_or(|d| start.elapsed() < d) {
        let now = Stamp::of_step(k, ts);
        io.fleet(&mut core, now);
        io.telemetry(&core, now, &sim);
        let payloads = match io.cmd.recv_timeout(Duration::from_millis(50)) {
            Ok(p) => {
                let mut all = vec![io.observe(p)];
                all.extend(io.commands());
                all
            }
            Err(RecvTimeoutError::Timeout) => {
                if k == 0 && last_truth.elapsed() >= Duration::from_millis(100) {
                    truth(0, &mut io, &plant);
                    last_truth = Instant::now();
                }
                continue;
            }
            Err(_) => break,
        };
        for payload in payloads {
            let step = codec::decode::<Command>(&payload).map(|c| c.step);
            if matches!(step, Ok(s) if s != k) {
                ignored += 1;
                continue;
            }
            let now = Stamp::of_step(k, ts);
            for r in core.on_command(now, &payload) {
                io.report(r, now);
            }
            if core.step() != Some(k) || !core.armed() {
                // Refused, or not armed: the base waits for a valid command of this step.
                continue;
            }
            let ((v, w), _) = core.tick(now);
            plant.step(k, v, w);
            k += 1;
            truth(k, &mut io, &plant);
        }
    }
    tracing::info!("stepped through {k} samples ({ignored} commands of other steps ignored)");
    io.poweroff(&core, Stamp::of_step(k, ts));
    let events = io.events;
    drop(io);
    let _ = token.undeclare().wait();
    let _ = session.close().wait();
    Ok(events)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_simulated_tick_is_the_largest_whole_fraction_of_ts_within_the_kobukis_20_ms() {
        for ts in [0.01, 0.02, 0.025, 0.04, 0.05, 0.06, 0.1, 0.14, 0.28, 0.333] {
            // Brute force: the fewest ticks per sample that are no longer than 20 ms.
            let n = (1..1000).find(|n| ts / *n as f64 <= 0.02 + 1e-12).unwrap();
            let tick = sim_tick(ts).as_secs_f64();
            assert!((tick - ts / n as f64).abs() < 1e-9, "Ts {ts}: {tick} s");
            assert!(((ts / tick) - (ts / tick).round()).abs() < 1e-6, "Ts {ts}");
        }
        assert_eq!(sim_tick(0.05).as_micros(), 16_666);
    }
}
