//! `fleet mavlink`: a MAVLink v2 gateway (common dialect) between Zenoh and UDP, so that
//! QGroundControl, MAVProxy or pymavlink show the fleet and can disarm or stop it.
//!
//! Each robot is its own vehicle: system id = robot id, component 1 (MAV_COMP_ID_AUTOPILOT1,
//! the only one QGroundControl makes a vehicle of), its own UDP socket and its own sequence
//! numbers. Frames are written by the `mavlink` crate; the [`Gateway`] is sans-IO (time and
//! inputs as values), [`run`] is the driver.
//!
//! Named choices where MAVLink leaves room:
//! - position: the camera's pose (`pose`) in the floor frame, mapped to NED by the origin's
//!   heading (the compass direction of the floor's x axis) and to latitude/longitude by a
//!   local tangent plane at the origin (spherical earth, R = 6 378 137 m: errors of millimetres
//!   over a lab floor);
//! - e-stop: MAV_CMD_DO_FLIGHTTERMINATION (185), param1 = 1 engages the fleet's latched e-stop,
//!   param1 = 0 releases it (bases stay disarmed); sent to any robot or to system 0;
//! - the perimeter: the gateway binds the ground-station link's address only and takes frames
//!   only from the configured ground station's address; every frame in must be MAVLink 2,
//!   signed with the lab's key ([`crate::sign`]), with a timestamp after its stream's
//!   last (replays refused); frames out are signed. A ground station may engage the e-stop and
//!   disarm; releasing the e-stop and arming are DENIED unless the policy allows them
//!   (`[mavlink] allow_release_and_arm`). A release names the engages the bridges' heartbeats
//!   show (it undoes those only). Orders go out under the gateway session's identity
//!   (`fleet-<host>`), numbered ([`interfaces::orders::next_seq`]);
//! - the duplicate filter (a ground station that writes a frame to every vehicle socket) keeps
//!   the bytes of frames that passed, so a frame from anyone else cannot hide a real one;
//! - arming and the e-stop are answered when the robot's bridge confirms: ACCEPTED once a
//!   heartbeat received after the command shows the ordered state, FAILED after 2.5 s (the
//!   order is repeated every 100 ms meanwhile); arming while the e-stop is latched is
//!   TEMPORARILY_REJECTED; every other COMMAND_LONG or COMMAND_INT (MAV_CMD_REQUEST_MESSAGE
//!   probes included) is UNSUPPORTED; a command to an unknown system gets no answer (there is
//!   no vehicle to answer as), but an e-stop to system 0 is published even before any vehicle
//!   is known;
//! - a vehicle silent for 3 s (bridge and controller) gets no more messages at all; one whose
//!   bridge is silent while its controller beats is shown CRITICAL;
//! - parameters: none. PARAM_REQUEST_LIST is answered with one PARAM_VALUE of param_count 0
//!   (index 65535, empty id); missions: MISSION_COUNT 0;
//! - battery: the bridge's voltage; percentage as the Kobuki driver computes it (95 (V - 13.2) /
//!   (16.5 - 13.2) + 5, clamped);
//! - system status: the worse of the robot's bridge and controller states.

pub mod sign;

use crate::sign::{Refusal, Signer};
use interfaces::codec;
use interfaces::keys::{Keys, Origin, Stream};
use interfaces::msg::{BridgeEvent, ControllerEvent, Odom, Pose};
use interfaces::orders::{LatchRef, OrderKind};
use interfaces::telemetry::{ArmCommand, ComponentState, Estop, Heartbeat, StateChange, Status};
use interfaces::{Component, RobotId, Stamp};
use mavlink::dialects::common::{
    MavAutopilot, MavBatteryFunction, MavBatteryType, MavCmd, MavMessage, MavModeFlag,
    MavParamType, MavResult, MavSeverity, MavState, MavSysStatusSensor, MavType, ATTITUDE_DATA,
    BATTERY_STATUS_DATA, COMMAND_ACK_DATA, GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA,
    LOCAL_POSITION_NED_DATA, MISSION_COUNT_DATA, PARAM_VALUE_DATA, STATUSTEXT_DATA,
    SYS_STATUS_DATA,
};
use mavlink::{MavHeader, Message as _};
use std::collections::BTreeMap;
use std::f64::consts::PI;

/// Where the floor is on the earth: its origin and the compass heading of its x axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GeoOrigin {
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Altitude of the floor above mean sea level (m).
    pub alt_m: f64,
    /// Heading of the floor's x axis, degrees clockwise from north.
    pub heading_deg: f64,
}

const EARTH_RADIUS: f64 = 6_378_137.0;

impl GeoOrigin {
    /// (north, east) of a floor point (x, y) (y is 90 degrees counter-clockwise from x, seen
    /// from above), and the NED yaw (clockwise from north) of a floor heading theta.
    pub fn ned(&self, x: f64, y: f64, theta: f64) -> (f64, f64, f64) {
        let psi = self.heading_deg.to_radians();
        let n = x * psi.cos() + y * psi.sin();
        let e = x * psi.sin() - y * psi.cos();
        (n, e, wrap(psi - theta))
    }

    /// Latitude and longitude (degrees) of a point `north`, `east` metres from the origin.
    pub fn global(&self, north: f64, east: f64) -> (f64, f64) {
        let lat = self.lat_deg + (north / EARTH_RADIUS).to_degrees();
        let lon =
            self.lon_deg + (east / (EARTH_RADIUS * self.lat_deg.to_radians().cos())).to_degrees();
        (lat, lon)
    }
}

fn wrap(a: f64) -> f64 {
    let mut a = a % (2.0 * PI);
    if a > PI {
        a -= 2.0 * PI;
    } else if a <= -PI {
        a += 2.0 * PI;
    }
    a
}

/// Kobuki battery percentage (KC src/driver/battery.cpp with its default capacity 16.5 V).
pub fn battery_percent(volts: f64) -> i8 {
    (95.0 * (volts - 13.2) / (16.5 - 13.2) + 5.0)
        .clamp(0.0, 100.0)
        .round() as i8
}

/// What the gateway asks of the fleet on Zenoh. The stamp and the number are the order's:
/// repeats carry the same ones, so that a bridge can tell a repeat from a newer order.
#[derive(Debug, Clone, PartialEq)]
pub enum Order {
    Arm {
        robot: RobotId,
        armed: bool,
        stamp: Stamp,
        seq: u64,
    },
    Estop {
        engaged: bool,
        stamp: Stamp,
        seq: u64,
        /// A release: the engages it undoes.
        releases: Vec<LatchRef>,
    },
}

/// What a ground station may ask over MAVLink.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Policy {
    /// Release the e-stop and arm bases (off by default: engage and disarm only).
    pub allow_release_and_arm: bool,
}

/// A command waiting for the bridge's heartbeat to confirm it (then ACCEPTED), or its deadline
/// (then FAILED); its order is repeated every [`REPEAT_MS`] meanwhile.
#[derive(Debug, Clone)]
struct Pending {
    robot: u16,
    command: MavCmd,
    order: Order,
    created_ms: u64,
    deadline_ms: u64,
    sent_ms: u64,
}

/// A command's order is repeated this often until confirmed.
pub const REPEAT_MS: u64 = 100;
/// A command not confirmed within this long is answered FAILED (QGroundControl retries after 3 s).
pub const CONFIRM_MS: u64 = 2500;
/// A vehicle whose bridge and controller are silent this long gets no more HEARTBEATs (so that
/// the ground station declares it lost).
pub const SILENT_MS: u64 = 3000;

impl Vehicle {
    /// A heartbeat of its bridge or controller (not powered off) within `ms`.
    fn heard_within(&self, now_ms: u64, ms: u64) -> bool {
        [&self.bridge, &self.controller].iter().any(|h| {
            h.as_ref().is_some_and(|(t, h)| {
                now_ms.saturating_sub(*t) <= ms && h.state != ComponentState::Poweroff
            })
        })
    }
}

#[derive(Debug, Default, Clone)]
struct Vehicle {
    seq: u8,
    /// The last heartbeats, with when they came (gateway ms).
    bridge: Option<(u64, Heartbeat)>,
    controller: Option<(u64, Heartbeat)>,
    battery: Option<f64>,
    /// Camera pose (x, y, theta), else the odometry's.
    pose: Option<[f64; 3]>,
    odom: Option<Odom>,
    /// (lost, received) poses at the controller.
    pose_link: (u64, u64),
}

/// The gateway's state: what it knows of each robot, and each vehicle's sequence number.
#[derive(Debug, Clone)]
pub struct Gateway {
    origin: GeoOrigin,
    vehicles: BTreeMap<u16, Vehicle>,
    pending: Vec<Pending>,
    /// Commands refused for a parameter that is not a finite number.
    pub refused: u64,
    /// Frames and messages refused, by reason.
    pub refusals: BTreeMap<Refusal, u64>,
    policy: Policy,
    /// None: unsigned (`--insecure`, loopback only).
    signer: Option<Signer>,
    /// Frames that passed within the last second (their bytes), to drop copies of them.
    seen: std::collections::VecDeque<(u64, Vec<u8>)>,
    /// The number of the gateway's last order.
    last_seq: Option<u64>,
    /// A command passed since the signing streams were last taken ([`Gateway::streams_to_save`]).
    streams_moved: bool,
}

/// MAVLink's component id of an autopilot: the one ground stations make a vehicle of.
pub const COMPONENT: u8 = 1;

fn severity(to: ComponentState) -> MavSeverity {
    match to {
        ComponentState::Emergency => MavSeverity::MAV_SEVERITY_EMERGENCY,
        ComponentState::Critical => MavSeverity::MAV_SEVERITY_CRITICAL,
        ComponentState::Poweroff => MavSeverity::MAV_SEVERITY_WARNING,
        _ => MavSeverity::MAV_SEVERITY_INFO,
    }
}

fn mav_state(s: ComponentState) -> MavState {
    match s {
        ComponentState::Boot => MavState::MAV_STATE_BOOT,
        ComponentState::Standby => MavState::MAV_STATE_STANDBY,
        ComponentState::Active => MavState::MAV_STATE_ACTIVE,
        ComponentState::Critical => MavState::MAV_STATE_CRITICAL,
        ComponentState::Emergency => MavState::MAV_STATE_EMERGENCY,
        ComponentState::Poweroff => MavState::MAV_STATE_POWEROFF,
    }
}

/// A STATUSTEXT (50 characters at most: longer texts are cut).
pub fn statustext(sev: MavSeverity, text: &str) -> MavMessage {
    let mut t: String = String::new();
    for c in text.chars() {
        if t.len() + c.len_utf8() > 50 {
            break;
        }
        t.push(c);
    }
    MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity: sev,
        text: t.as_str().into(),
    })
}

impl Gateway {
    /// A gateway for the floor at `origin`, with the ground station's `policy`; `signer`: the
    /// lab's key (None: unsigned frames in and out).
    pub fn new(origin: GeoOrigin, policy: Policy, signer: Option<Signer>) -> Gateway {
        Gateway {
            origin,
            vehicles: BTreeMap::new(),
            pending: Vec::new(),
            refused: 0,
            refusals: BTreeMap::new(),
            policy,
            signer,
            seen: Default::default(),
            last_seq: None,
            streams_moved: false,
        }
    }

    /// Takes back the signing streams a gateway saved before it stopped.
    pub fn restore_streams(&mut self, streams: &[crate::sign::Stream]) {
        if let Some(s) = &mut self.signer {
            s.restore(streams);
        }
    }

    /// The signing streams to save, once a command passed since they were last taken: a
    /// restarted gateway that reads them back refuses replays of the commands it took.
    pub fn streams_to_save(&mut self) -> Option<Vec<crate::sign::Stream>> {
        let moved = std::mem::take(&mut self.streams_moved);
        self.signer.as_ref().filter(|_| moved).map(Signer::streams)
    }

    /// Counts a refusal.
    pub fn refuse(&mut self, why: Refusal) {
        *self.refusals.entry(why).or_default() += 1;
    }

    /// The refusals so far, in words (`unsigned 2, replay 1`), empty when none.
    pub fn refusals_text(&self) -> String {
        self.refusals
            .iter()
            .map(|(r, n)| format!("{} {n}", r.as_str()))
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// A datagram from the ground station at `now_ms` (`stamp`: the order clock; `sign_now`:
    /// the signing clock, [`crate::sign::timestamp`]): each frame in it checked
    /// (MAVLink 2, signed, fresh; a copy of a frame that passed within a second is dropped),
    /// then answered as [`Gateway::on_mavlink`] does.
    pub fn on_datagram(
        &mut self,
        now_ms: u64,
        stamp: Stamp,
        sign_now: u64,
        datagram: &[u8],
    ) -> (Vec<(u16, MavMessage)>, Vec<Order>) {
        use mavlink::MAVLinkMessageRaw;
        let mut replies = Vec::new();
        let mut orders = Vec::new();
        self.seen.retain(|(t, _)| now_ms.saturating_sub(*t) < 1000);
        let mut r = mavlink::MavlinkReader::new(datagram);
        while let Ok(raw) = r.read_any_raw_message::<MavMessage>() {
            let (from, msg) = match &raw {
                MAVLinkMessageRaw::V1(m) => {
                    if self.signer.is_some() {
                        self.refuse(Refusal::V1);
                        continue;
                    }
                    let Ok(msg) = MavMessage::parse(
                        mavlink::MavlinkVersion::V1,
                        u32::from(m.message_id()),
                        m.payload(),
                    ) else {
                        continue;
                    };
                    ((m.system_id(), m.component_id()), msg)
                }
                MAVLinkMessageRaw::V2(m) => {
                    let bytes = m.raw_bytes().to_vec();
                    if self.seen.iter().any(|(_, b)| *b == bytes) {
                        continue;
                    }
                    if let Some(s) = &mut self.signer {
                        if let Err(why) = s.verify(m, sign_now) {
                            self.refuse(why);
                            continue;
                        }
                    }
                    self.seen.push_back((now_ms, bytes));
                    // COMMAND_INT, COMMAND_LONG: what a replay would be worth saving against.
                    self.streams_moved |= matches!(m.message_id(), 75 | 76);
                    let Ok(msg) =
                        MavMessage::parse(mavlink::MavlinkVersion::V2, m.message_id(), m.payload())
                    else {
                        continue;
                    };
                    (
                        (
                            u8::try_from(m.system_id()).unwrap_or(u8::MAX),
                            m.component_id(),
                        ),
                        msg,
                    )
                }
            };
            let (rp, o) = self.on_mavlink(now_ms, stamp, from, &msg);
            replies.extend(rp);
            orders.extend(o);
        }
        (replies, orders)
    }

    /// The next order's number at `stamp`.
    fn next_seq(&mut self, stamp: Stamp) -> u64 {
        let seq = interfaces::orders::next_seq(stamp.0, self.last_seq);
        self.last_seq = Some(seq);
        seq
    }

    /// The engages that latch the known bridges (a release names them).
    fn latches(&self) -> Vec<LatchRef> {
        let mut v: Vec<LatchRef> = self
            .vehicles
            .values()
            .filter_map(|v| v.bridge.as_ref())
            .flat_map(|(_, h)| h.latched_by.iter().cloned())
            .collect();
        v.sort();
        v.dedup();
        v
    }

    /// The robots seen so far (from their bridge's or controller's heartbeat).
    pub fn robots(&self) -> Vec<u16> {
        self.vehicles.keys().copied().collect()
    }

    fn vehicle(&mut self, system: u16) -> Option<&mut Vehicle> {
        (system > 0 && system <= 255).then(|| self.vehicles.entry(system).or_default())
    }

    /// A Zenoh message on a key that says where it comes from (`origin`: robot, stream, and
    /// for telemetry the component). A body that disagrees with its key is dropped and
    /// counted (identity comes from the key). Returns STATUSTEXTs to send now.
    pub fn on_zenoh(
        &mut self,
        now_ms: u64,
        origin: Origin,
        payload: &[u8],
    ) -> Vec<(u16, MavMessage)> {
        let robot = origin.robot;
        let agrees = |s: interfaces::Sender, r: Option<RobotId>| origin.agrees(s, r);
        let body = match origin.stream {
            Stream::Heartbeat => codec::decode::<Heartbeat>(payload)
                .map(|h| agrees(h.header.sender, None))
                .ok(),
            Stream::Status => codec::decode::<Status>(payload)
                .map(|h| agrees(h.header.sender, None))
                .ok(),
            Stream::StateChange => codec::decode::<StateChange>(payload)
                .map(|h| agrees(h.header.sender, None))
                .ok(),
            Stream::Pose => codec::decode::<Pose>(payload)
                .map(|p| agrees(p.header.sender, Some(p.robot)))
                .ok(),
            Stream::Odom => codec::decode::<Odom>(payload)
                .map(|p| agrees(p.header.sender, Some(p.robot)))
                .ok(),
            Stream::Event => codec::decode::<BridgeEvent>(payload)
                .map(|p| agrees(p.header.sender, Some(p.robot)))
                .ok(),
            Stream::ControllerEvent => codec::decode::<ControllerEvent>(payload)
                .map(|p| agrees(p.header.sender, Some(p.robot)))
                .ok(),
            _ => None,
        };
        if body == Some(false) {
            self.refuse(Refusal::Mismatched);
            return Vec::new();
        }
        let stream = origin.stream;
        let mut out = Vec::new();
        match stream {
            Stream::Heartbeat => {
                if let Ok(h) = codec::decode::<Heartbeat>(payload) {
                    let c = h.header.sender.component;
                    if let Some(v) = self.vehicle(h.header.sender.system) {
                        match c {
                            Component::RobotBridge => v.bridge = Some((now_ms, h)),
                            Component::Controller => v.controller = Some((now_ms, h)),
                            _ => {}
                        }
                    }
                }
            }
            Stream::Status => {
                if let Ok(s) = codec::decode::<Status>(payload) {
                    let c = s.header.sender.component;
                    if let Some(v) = self.vehicle(s.header.sender.system) {
                        if c == Component::RobotBridge {
                            if let Some(b) = s.counters.get("battery") {
                                v.battery = Some(*b);
                            }
                        }
                        if c == Component::Controller {
                            let pose = s.links.iter().filter(|l| l.stream == Stream::Pose.as_str());
                            v.pose_link = pose.fold((0u64, 0u64), |a, l| {
                                (a.0.saturating_add(l.lost), a.1.saturating_add(l.received))
                            });
                        }
                    }
                }
            }
            Stream::Pose => {
                if let Ok(p) = codec::decode::<Pose>(payload) {
                    if p.robot == robot {
                        if let Some(v) = self.vehicle(robot.0) {
                            v.pose = Some([p.x, p.y, p.theta]);
                        }
                    }
                }
            }
            Stream::Odom => {
                if let Ok(o) = codec::decode::<Odom>(payload) {
                    if o.robot == robot {
                        if let Some(v) = self.vehicle(robot.0) {
                            v.battery = Some(o.battery);
                            v.odom = Some(o);
                        }
                    }
                }
            }
            Stream::StateChange => {
                if let Ok(c) = codec::decode::<StateChange>(payload) {
                    let who = c.header.sender;
                    if who.system > 0 && self.vehicles.contains_key(&who.system) {
                        let text = format!("{}: {}", who.component.as_str(), c.reason);
                        out.push((who.system, statustext(severity(c.to), &text)));
                    }
                }
            }
            Stream::Event => {
                if let Ok(e) = codec::decode::<BridgeEvent>(payload) {
                    if self.vehicles.contains_key(&e.robot.0) {
                        out.push((
                            e.robot.0,
                            statustext(
                                MavSeverity::MAV_SEVERITY_NOTICE,
                                &format!("bridge: {}", e.detail),
                            ),
                        ));
                    }
                }
            }
            Stream::ControllerEvent => {
                if let Ok(e) = codec::decode::<ControllerEvent>(payload) {
                    if self.vehicles.contains_key(&e.robot.0) {
                        out.push((
                            e.robot.0,
                            statustext(
                                MavSeverity::MAV_SEVERITY_NOTICE,
                                &format!("controller: {}", e.detail),
                            ),
                        ));
                    }
                }
            }
            _ => {}
        }
        out
    }

    /// Every vehicle's 1 Hz messages: HEARTBEAT, SYS_STATUS, BATTERY_STATUS, for the vehicles
    /// heard from within [`SILENT_MS`] (a silent or powered-off robot stops beating, and the
    /// ground station declares it lost).
    pub fn slow(&self, now_ms: u64) -> Vec<(u16, MavMessage)> {
        let mut out = Vec::new();
        for (&id, v) in &self.vehicles {
            let fresh = |h: &Option<(u64, Heartbeat)>| {
                h.as_ref()
                    .filter(|(t, h)| {
                        now_ms.saturating_sub(*t) <= SILENT_MS
                            && h.state != ComponentState::Poweroff
                    })
                    .map(|(_, h)| h.clone())
            };
            let (bridge, controller) = (fresh(&v.bridge), fresh(&v.controller));
            if bridge.is_none() && controller.is_none() {
                continue;
            }
            let armed = bridge.as_ref().is_some_and(|h| h.armed);
            // A base nobody hears from is a critical vehicle, whatever its controller says.
            let worst = if bridge.is_none() {
                ComponentState::Critical
            } else {
                [&bridge, &controller]
                    .iter()
                    .filter_map(|h| h.as_ref().map(|h| h.state))
                    .max_by_key(|s| severity_rank(*s))
                    .unwrap_or(ComponentState::Boot)
            };
            let mut mode = MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED;
            if armed {
                mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
            }
            out.push((
                id,
                MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    custom_mode: 0,
                    mavtype: MavType::MAV_TYPE_GROUND_ROVER,
                    autopilot: MavAutopilot::MAV_AUTOPILOT_GENERIC,
                    base_mode: mode,
                    system_status: mav_state(worst),
                    mavlink_version: 3,
                }),
            ));
            let volts = v.battery;
            let (lost, received) = v.pose_link;
            let drop = (u128::from(lost) * 10_000)
                .checked_div(u128::from(lost) + u128::from(received))
                .unwrap_or(0) as u16;
            out.push((
                id,
                MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                    onboard_control_sensors_present: MavSysStatusSensor::empty(),
                    onboard_control_sensors_enabled: MavSysStatusSensor::empty(),
                    onboard_control_sensors_health: MavSysStatusSensor::empty(),
                    load: 0,
                    voltage_battery: volts.map_or(u16::MAX, |x| (x * 1000.0).round() as u16),
                    current_battery: -1,
                    battery_remaining: volts.map_or(-1, battery_percent),
                    drop_rate_comm: drop,
                    errors_comm: lost.min(u64::from(u16::MAX)) as u16,
                    errors_count1: 0,
                    errors_count2: 0,
                    errors_count3: 0,
                    errors_count4: 0,
                }),
            ));
            if let Some(x) = volts {
                let mut voltages = [u16::MAX; 10];
                voltages[0] = (x * 1000.0).round() as u16;
                out.push((
                    id,
                    MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
                        current_consumed: -1,
                        energy_consumed: -1,
                        temperature: i16::MAX,
                        voltages,
                        current_battery: -1,
                        id: 0,
                        battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
                        mavtype: MavBatteryType::MAV_BATTERY_TYPE_LION,
                        battery_remaining: battery_percent(x),
                    }),
                ));
            }
        }
        out
    }

    /// Every vehicle's position messages (5 Hz): ATTITUDE, LOCAL_POSITION_NED,
    /// GLOBAL_POSITION_INT.
    pub fn fast(&self, now_ms: u64) -> Vec<(u16, MavMessage)> {
        let time_boot_ms = now_ms as u32;
        let mut out = Vec::new();
        for (&id, v) in &self.vehicles {
            if !v.heard_within(now_ms, SILENT_MS) {
                continue;
            }
            let Some([x, y, theta]) = v.pose.or(v.odom.as_ref().map(|o| [o.x, o.y, o.theta]))
            else {
                continue;
            };
            let (speed, rate) = v.odom.as_ref().map_or((0.0, 0.0), |o| (o.v, o.w));
            let (n, e, yaw) = self.origin.ned(x, y, theta);
            let (vn, ve, _) = self
                .origin
                .ned(speed * theta.cos(), speed * theta.sin(), 0.0);
            out.push((
                id,
                MavMessage::ATTITUDE(ATTITUDE_DATA {
                    time_boot_ms,
                    roll: 0.0,
                    pitch: 0.0,
                    yaw: yaw as f32,
                    rollspeed: 0.0,
                    pitchspeed: 0.0,
                    // Counter-clockwise on the floor is clockwise-negative in NED.
                    yawspeed: -rate as f32,
                }),
            ));
            out.push((
                id,
                MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                    time_boot_ms,
                    x: n as f32,
                    y: e as f32,
                    z: 0.0,
                    vx: vn as f32,
                    vy: ve as f32,
                    vz: 0.0,
                }),
            ));
            let (lat, lon) = self.origin.global(n, e);
            let hdg = yaw.to_degrees().rem_euclid(360.0);
            out.push((
                id,
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms,
                    lat: (lat * 1e7).round() as i32,
                    lon: (lon * 1e7).round() as i32,
                    alt: (self.origin.alt_m * 1e3).round() as i32,
                    relative_alt: 0,
                    vx: (vn * 100.0).round() as i16,
                    vy: (ve * 100.0).round() as i16,
                    vz: 0,
                    hdg: ((hdg * 100.0).round() as u16) % 36_000,
                }),
            ));
        }
        out
    }

    /// A message from a ground station (system `from`, component `from_comp`) at `now_ms`.
    /// Returns the replies (by vehicle) and the orders to publish now; arming and the e-stop are
    /// answered later, by [`Gateway::poll`], once the bridges confirm.
    pub fn on_mavlink(
        &mut self,
        now_ms: u64,
        stamp: Stamp,
        (from, from_comp): (u8, u8),
        msg: &MavMessage,
    ) -> (Vec<(u16, MavMessage)>, Vec<Order>) {
        let mut replies = Vec::new();
        let mut orders = Vec::new();
        let ack = |t: u16, command: MavCmd, result: MavResult| {
            (
                t,
                MavMessage::COMMAND_ACK(COMMAND_ACK_DATA { command, result }),
            )
        };
        match msg {
            MavMessage::COMMAND_LONG(c)
                if matches!(
                    c.command,
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM | MavCmd::MAV_CMD_DO_FLIGHTTERMINATION
                ) && !c.param1.is_finite() =>
            {
                // A NaN or an infinity says nothing: refused, never read as 0 (a NaN would
                // compare false, disarm the base or release the e-stop).
                self.refused += 1;
                for t in self.addressed(c.target_system) {
                    replies.push(ack(t, c.command, MavResult::MAV_RESULT_DENIED));
                }
            }
            MavMessage::COMMAND_LONG(c)
                if !self.policy.allow_release_and_arm
                    && matches!(
                        c.command,
                        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM | MavCmd::MAV_CMD_DO_FLIGHTTERMINATION
                    )
                    && (c.param1 >= 0.5) == (c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM) =>
            {
                // Arming, or releasing the e-stop: not over MAVLink unless the manifest says so.
                self.refuse(Refusal::Denied);
                for t in self.addressed(c.target_system) {
                    replies.push(ack(t, c.command, MavResult::MAV_RESULT_DENIED));
                }
            }
            MavMessage::COMMAND_LONG(c) => {
                self.on_command(now_ms, stamp, c, &mut replies, &mut orders)
            }
            MavMessage::COMMAND_INT(c) => {
                for t in self.addressed(c.target_system) {
                    replies.push(ack(t, c.command, MavResult::MAV_RESULT_UNSUPPORTED));
                }
            }
            MavMessage::PARAM_REQUEST_LIST(p) => {
                for t in self.addressed(p.target_system) {
                    replies.push((
                        t,
                        MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
                            param_value: 0.0,
                            param_count: 0,
                            param_index: u16::MAX,
                            param_id: "".into(),
                            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
                        }),
                    ));
                }
            }
            MavMessage::MISSION_REQUEST_LIST(m) => {
                for t in self.addressed(m.target_system) {
                    replies.push((
                        t,
                        MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                            count: 0,
                            target_system: from,
                            target_component: from_comp,
                        }),
                    ));
                }
            }
            _ => {}
        }
        (replies, orders)
    }

    /// Vehicle `t`'s `command`, answered once its bridge confirms `order` (or at the deadline).
    fn await_confirmation(&mut self, t: u16, command: MavCmd, order: Order, now_ms: u64) {
        self.pending.push(Pending {
            robot: t,
            command,
            order,
            created_ms: now_ms,
            deadline_ms: now_ms + CONFIRM_MS,
            sent_ms: now_ms,
        });
    }

    /// An accepted COMMAND_LONG: arming or disarming each vehicle addressed (arming refused
    /// while its bridge is latched), or the e-stop's engage or release (one order for every
    /// vehicle, out even before any vehicle is known); other commands are unsupported.
    fn on_command(
        &mut self,
        now_ms: u64,
        stamp: Stamp,
        c: &mavlink::dialects::common::COMMAND_LONG_DATA,
        replies: &mut Vec<(u16, MavMessage)>,
        orders: &mut Vec<Order>,
    ) {
        let ack = |t: u16, command: MavCmd, result: MavResult| {
            (
                t,
                MavMessage::COMMAND_ACK(COMMAND_ACK_DATA { command, result }),
            )
        };
        let mut estop: Option<Order> = None;
        let orders_something = matches!(
            c.command,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM | MavCmd::MAV_CMD_DO_FLIGHTTERMINATION
        );
        let seq = if orders_something {
            self.next_seq(stamp)
        } else {
            0
        };
        let releases = if c.command == MavCmd::MAV_CMD_DO_FLIGHTTERMINATION && c.param1 < 0.5 {
            self.latches()
        } else {
            Vec::new()
        };
        for t in self.addressed(c.target_system) {
            match c.command {
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                    let arm = c.param1 >= 0.5;
                    let latched = self.vehicles[&t]
                        .bridge
                        .as_ref()
                        .is_some_and(|(_, h)| h.state == ComponentState::Emergency);
                    if arm && latched {
                        replies.push(ack(
                            t,
                            c.command,
                            MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                        ));
                        continue;
                    }
                    let order = Order::Arm {
                        robot: RobotId(t),
                        armed: arm,
                        stamp,
                        seq,
                    };
                    orders.push(order.clone());
                    self.await_confirmation(t, c.command, order, now_ms);
                }
                MavCmd::MAV_CMD_DO_FLIGHTTERMINATION => {
                    let order = estop
                        .get_or_insert(Order::Estop {
                            engaged: c.param1 >= 0.5,
                            stamp,
                            seq,
                            releases: releases.clone(),
                        })
                        .clone();
                    self.await_confirmation(t, c.command, order, now_ms);
                }
                _ => replies.push(ack(t, c.command, MavResult::MAV_RESULT_UNSUPPORTED)),
            }
        }
        // An e-stop for everyone goes out even before any vehicle is known.
        if estop.is_none()
            && c.command == MavCmd::MAV_CMD_DO_FLIGHTTERMINATION
            && c.target_system == 0
        {
            estop = Some(Order::Estop {
                engaged: c.param1 >= 0.5,
                stamp,
                seq,
                releases,
            });
        }
        orders.extend(estop);
    }

    /// Pending commands at `now_ms`: ACCEPTED once the robot's bridge beats in the ordered
    /// state, FAILED at the deadline; the orders still waiting are due again every
    /// [`REPEAT_MS`] (an e-stop for several robots once).
    pub fn poll(&mut self, now_ms: u64) -> (Vec<(u16, MavMessage)>, Vec<Order>) {
        let mut acks = Vec::new();
        let mut again: Vec<Order> = Vec::new();
        let vehicles = &self.vehicles;
        self.pending.retain_mut(|p| {
            // Only a heartbeat received since the command counts as its answer.
            let beat = vehicles
                .get(&p.robot)
                .and_then(|v| v.bridge.as_ref())
                .filter(|(t, _)| *t >= p.created_ms)
                .map(|(_, h)| h);
            let done = beat.is_some_and(|h| match p.order {
                Order::Arm { armed, .. } => h.armed == armed,
                Order::Estop { engaged, .. } => (h.state == ComponentState::Emergency) == engaged,
            });
            let result = if done {
                MavResult::MAV_RESULT_ACCEPTED
            } else if now_ms >= p.deadline_ms {
                MavResult::MAV_RESULT_FAILED
            } else {
                if now_ms.saturating_sub(p.sent_ms) >= REPEAT_MS {
                    p.sent_ms = now_ms;
                    if !again.contains(&p.order) {
                        again.push(p.order.clone());
                    }
                }
                return true;
            };
            acks.push((
                p.robot,
                MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    command: p.command,
                    result,
                }),
            ));
            false
        });
        (acks, again)
    }

    fn addressed(&self, target: u8) -> Vec<u16> {
        if target == 0 {
            self.robots()
        } else if self.vehicles.contains_key(&u16::from(target)) {
            vec![u16::from(target)]
        } else {
            Vec::new()
        }
    }

    /// The frame of `msg` from vehicle `robot`, numbered with that vehicle's own sequence,
    /// signed at signing time `sign_now` when the gateway has the key.
    pub fn frame_at(&mut self, robot: u16, msg: &MavMessage, sign_now: u64) -> Vec<u8> {
        let v = self.vehicles.entry(robot).or_default();
        let header = MavHeader {
            system_id: u32::from(robot),
            component_id: COMPONENT,
            sequence: v.seq,
        };
        v.seq = v.seq.wrapping_add(1);
        if let Some(s) = &mut self.signer {
            return s.sign(header, msg, sign_now);
        }
        let mut buf = Vec::with_capacity(300);
        // Writing into a Vec cannot fail.
        let _ = mavlink::write_v2_msg(&mut buf, header, msg);
        buf
    }

    /// [`Gateway::frame_at`] at signing time 0 (unsigned gateways, tests).
    pub fn frame(&mut self, robot: u16, msg: &MavMessage) -> Vec<u8> {
        self.frame_at(robot, msg, 0)
    }
}

/// Worse states rank higher (for a vehicle's system status).
fn severity_rank(s: ComponentState) -> u8 {
    match s {
        ComponentState::Active => 0,
        ComponentState::Standby => 1,
        ComponentState::Boot => 2,
        ComponentState::Poweroff => 3,
        ComponentState::Critical => 4,
        ComponentState::Emergency => 5,
    }
}

/// The Zenoh message of an order issued by `issuer` (the gateway session's identity).
pub fn order_message(
    keys: &Keys,
    issuer: &str,
    order: &Order,
) -> (String, Result<Vec<u8>, codec::CodecError>) {
    let (stamp, seq) = match order {
        Order::Arm { stamp, seq, .. } | Order::Estop { stamp, seq, .. } => (*stamp, *seq),
    };
    let header = interfaces::telemetry::order_header(stamp, seq);
    match order {
        Order::Arm { robot, armed, .. } => (
            keys.order(
                issuer,
                if *armed {
                    OrderKind::Arm
                } else {
                    OrderKind::Disarm
                },
            ),
            codec::encode(&ArmCommand {
                header,
                robot: Some(*robot),
                armed: *armed,
            }),
        ),
        Order::Estop {
            engaged, releases, ..
        } => (
            keys.order(
                issuer,
                if *engaged {
                    OrderKind::Engage
                } else {
                    OrderKind::Release
                },
            ),
            codec::encode(&Estop {
                header,
                engaged: *engaged,
                releases: releases.clone(),
            }),
        ),
    }
}

/// How the gateway runs.
#[derive(Debug, Clone)]
pub struct GatewayConfig {
    /// `udpout:HOST:PORT`: where the ground station listens.
    pub url: String,
    /// The address the vehicle sockets bind (the ground-station link's own).
    pub bind: std::net::IpAddr,
    /// The only addresses frames are taken from (the ground station's).
    pub gcs: Vec<std::net::SocketAddr>,
    /// The signing key (None: unsigned, loopback only).
    pub key: Option<[u8; 32]>,
    /// The gateway's link id in the signatures it writes.
    pub link_id: u8,
    pub policy: Policy,
    pub origin: GeoOrigin,
    pub keys: Keys,
    /// The identity its orders are issued under (its session's).
    pub issuer: String,
    /// Where the signing streams are saved, so that a restart still refuses replays.
    pub state_file: Option<std::path::PathBuf>,
    pub net: interfaces::net::NetSettings,
}

/// Why the gateway could not run.
#[derive(Debug, thiserror::Error)]
pub enum GatewayError {
    #[error("--url `{0}`: expected udpout:HOST:PORT (the ground station's address; one socket per vehicle sends to it and reads its replies)")]
    Url(String),
    #[error("UDP: {0}")]
    Udp(#[from] std::io::Error),
    #[error("Zenoh: {0}")]
    Zenoh(String),
    #[error("{0}")]
    Refused(String),
}

/// Parses `udpout:HOST:PORT`.
pub fn parse_url(url: &str) -> Result<std::net::SocketAddr, GatewayError> {
    use std::net::ToSocketAddrs;
    let rest = url
        .strip_prefix("udpout:")
        .ok_or_else(|| GatewayError::Url(url.into()))?;
    rest.to_socket_addrs()
        .ok()
        .and_then(|mut a| a.next())
        .ok_or_else(|| GatewayError::Url(url.into()))
}

/// The address of this machine's interface towards `target` (the route's source; no packet
/// is sent): what the vehicle sockets bind by default.
pub fn local_address_towards(
    target: std::net::SocketAddr,
) -> Result<std::net::IpAddr, GatewayError> {
    if target.ip().is_loopback() {
        return Ok(target.ip());
    }
    let any = if target.is_ipv4() {
        "0.0.0.0:0"
    } else {
        "[::]:0"
    };
    let s = std::net::UdpSocket::bind(any)?;
    s.connect(target)?;
    Ok(s.local_addr()?.ip())
}

/// The refusals of an unsigned gateway on another address than loopback, and of a signed one
/// without its key: the settings `run` accepts.
pub fn check_config(cfg: &GatewayConfig) -> Result<(), GatewayError> {
    if cfg.key.is_none() && !cfg.bind.is_loopback() {
        return Err(GatewayError::Refused(format!(
            "an unsigned gateway (--insecure) binds loopback only, not {}: anyone on that network could stop or arm the fleet; give it the signing key (--key, or the manifest's [mavlink] key)",
            cfg.bind
        )));
    }
    if cfg.gcs.is_empty() {
        return Err(GatewayError::Refused(
            "no ground-station address to take commands from (--gcs)".into(),
        ));
    }
    Ok(())
}

/// The signing clock now (10 us since 2015).
fn sign_now() -> u64 {
    crate::sign::timestamp(ops::orders::now().0)
}

/// Runs the gateway until `stop` is set. Prints one line per vehicle that appears, per command
/// answered, and the refusals when they change (at most once a second).
pub fn run(
    cfg: &GatewayConfig,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> Result<(), GatewayError> {
    use std::net::UdpSocket;
    use std::sync::atomic::Ordering;
    use std::time::{Duration, Instant};
    use zenoh::Wait;
    let target = parse_url(&cfg.url)?;
    check_config(cfg)?;
    let session = node::open(&cfg.net).map_err(|e| GatewayError::Zenoh(e.to_string()))?;
    let (tx, rx) = std::sync::mpsc::channel::<(Origin, Vec<u8>)>();
    let keys = cfg.keys.clone();
    let subs = subscribe(&session, &keys, tx)?;
    let mut gw = Gateway::new(
        cfg.origin,
        cfg.policy,
        cfg.key.map(|k| Signer::new(k, cfg.link_id)),
    );
    if let (Some(f), Some(_)) = (&cfg.state_file, cfg.key) {
        gw.restore_streams(&crate::sign::load_streams(f).map_err(GatewayError::Refused)?);
    }
    let mut sockets: BTreeMap<u16, UdpSocket> = BTreeMap::new();
    let bind = std::net::SocketAddr::new(cfg.bind, 0);
    let started = Instant::now();
    let (mut last_slow, mut last_fast) = (None::<Instant>, None::<Instant>);
    announce(cfg, target);
    let mut buf = [0u8; 2048];
    let mut told = String::new();
    let mut last_told: Option<Instant> = None;
    while !stop.load(Ordering::Relaxed) {
        let now_ms = started.elapsed().as_millis() as u64;
        let mut send: Vec<(u16, MavMessage)> = Vec::new();
        while let Ok((origin, payload)) = rx.try_recv() {
            send.extend(gw.on_zenoh(now_ms, origin, &payload));
        }
        for id in gw.robots() {
            if let std::collections::btree_map::Entry::Vacant(e) = sockets.entry(id) {
                let s = UdpSocket::bind(bind)?;
                s.set_nonblocking(true)?;
                tracing::info!(
                    "robot {id} is vehicle {id} (component 1) from {}",
                    s.local_addr()?
                );
                e.insert(s);
            }
        }
        if last_slow.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
            last_slow = Some(Instant::now());
            send.extend(gw.slow(now_ms));
        }
        if last_fast.is_none_or(|t| t.elapsed() >= Duration::from_millis(200)) {
            last_fast = Some(Instant::now());
            send.extend(gw.fast(now_ms));
        }
        // Commands may come on any vehicle's socket (a ground station answers the last sender),
        // or on all of them (pymavlink's udpin writes to every client it has heard): the core
        // drops copies of a frame that passed. Datagrams from anyone but the ground station
        // are not read.
        let mut orders = Vec::new();
        for s in sockets.values() {
            while let Ok((n, from)) = s.recv_from(&mut buf) {
                if !cfg.gcs.contains(&from) {
                    gw.refuse(Refusal::Sender);
                    continue;
                }
                let (replies, o) =
                    gw.on_datagram(now_ms, ops::orders::now(), sign_now(), &buf[..n]);
                send.extend(replies);
                orders.extend(o);
            }
        }
        // Saved before the orders go out: a restart never takes their frames again.
        if let (Some(f), Some(streams)) = (&cfg.state_file, gw.streams_to_save()) {
            if let Err(e) = crate::sign::save_streams(f, &streams) {
                tracing::info!("the signing streams could not be saved ({e}): a restart would take a replay of the last minute's commands");
            }
        }
        let (acks, again) = gw.poll(now_ms);
        send.extend(acks);
        orders.extend(again);
        publish_orders(&session, &keys, &cfg.issuer, &orders);
        for (t, r) in &send {
            if let MavMessage::COMMAND_ACK(a) = r {
                tracing::info!("vehicle {t}: {:?} -> {:?}", a.command, a.result);
            }
        }
        let refused = gw.refusals_text();
        if refused != told && last_told.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
            tracing::info!("refused: {refused}");
            told = refused;
            last_told = Some(Instant::now());
        }
        for (id, m) in send {
            if let Some(s) = sockets.get(&id) {
                let frame = gw.frame_at(id, &m, sign_now());
                // A ground station that is not there yet refuses the datagram: not an error.
                let _ = s.send_to(&frame, target);
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let refused = gw.refusals_text();
    tracing::info!(
        "stopped; refused: {}",
        if refused.is_empty() { "none" } else { &refused }
    );
    drop(subs);
    let _ = session.close().wait();
    Ok(())
}

/// The streams the gateway subscribes to (and its fuzz target feeds).
const GATEWAY_STREAMS: [Stream; 7] = [
    Stream::Heartbeat,
    Stream::Status,
    Stream::Pose,
    Stream::Odom,
    Stream::StateChange,
    Stream::Event,
    Stream::ControllerEvent,
];

/// The robots' telemetry, poses, odometry and events, with the origin their key names.
fn subscribe(
    session: &zenoh::Session,
    keys: &Keys,
    tx: std::sync::mpsc::Sender<(Origin, Vec<u8>)>,
) -> Result<Vec<zenoh::pubsub::Subscriber<()>>, GatewayError> {
    GATEWAY_STREAMS
        .into_iter()
        .map(|stream| {
            let k = keys.clone();
            node::subscribe_into(
                session,
                &keys.all_robots(stream),
                tx.clone(),
                move |key, b| k.parse_origin(key).map(|o| (o, b)),
            )
            .map_err(|e| GatewayError::Zenoh(e.to_string()))
        })
        .collect()
}

/// What the gateway sends where, and what a ground station may do.
fn announce(cfg: &GatewayConfig, target: std::net::SocketAddr) {
    tracing::info!(
        "sending to {target} (udpout) from {}, {}; taking commands from {} only; a ground station may {}; vehicles appear with their robots' heartbeats",
        cfg.bind,
        if cfg.key.is_some() {
            "signed (MAVLink 2 signing)"
        } else {
            "UNSIGNED (--insecure)"
        },
        cfg.gcs
            .iter()
            .map(|a| a.to_string())
            .collect::<Vec<_>>()
            .join(", "),
        if cfg.policy.allow_release_and_arm {
            "engage and release the e-stop, arm and disarm"
        } else {
            "engage the e-stop and disarm (releasing and arming: DENIED)"
        }
    );
}

/// The orders the core gave, each on its key as `issuer`.
fn publish_orders(session: &zenoh::Session, keys: &Keys, issuer: &str, orders: &[Order]) {
    for o in orders {
        let (key, payload) = order_message(keys, issuer, o);
        if let Ok(p) = payload {
            let _ = node::put_json(session, key, p);
        }
    }
}

/// A COMMAND_LONG to `target` with the first two parameters given, the others 0.
fn command_long(command: MavCmd, param1: f32, param2: f32, target: u8) -> MavMessage {
    MavMessage::COMMAND_LONG(mavlink::dialects::common::COMMAND_LONG_DATA {
        param1,
        param2,
        param3: 0.0,
        param4: 0.0,
        param5: 0.0,
        param6: 0.0,
        param7: 0.0,
        command,
        target_system: target,
        target_component: 1,
        confirmation: 0,
    })
}

/// The gateway the fuzz targets drive: robot 1's bridge known, active and armed.
fn fuzz_gateway() -> Gateway {
    let mut gw = Gateway::new(
        GeoOrigin {
            lat_deg: 47.3977,
            lon_deg: 8.5456,
            alt_m: 488.0,
            heading_deg: 90.0,
        },
        Policy {
            allow_release_and_arm: true,
        },
        None,
    );
    let beat = interfaces::telemetry::Heartbeat {
        header: interfaces::Header {
            stamp: Stamp(1),
            seq: 1,
            sender: interfaces::Sender {
                system: 1,
                component: interfaces::Component::RobotBridge,
            },
        },
        state: ComponentState::Active,
        reason: "armed".into(),
        armed: true,
        uptime: 1.0,
        version: "0".into(),
        sent: None,
        latched_by: Vec::new(),
    };
    let _ = gw.on_zenoh(
        0,
        Origin {
            robot: RobotId(1),
            stream: Stream::Heartbeat,
            component: Some(Component::RobotBridge),
        },
        &interfaces::codec::encode(&beat).unwrap_or_default(),
    );
    gw
}

/// Typed ground-station commands with extreme parameters (NaN, infinities, huge, negative),
/// drawn from the input bytes, straight into a gateway: a command whose parameter is not a
/// finite number is refused and never becomes an order.
pub fn command_target() -> interfaces::fuzz::Target {
    let mut gw = fuzz_gateway();
    const PARAMS: [f32; 9] = [
        f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        0.0,
        0.5,
        1.0,
        -1.0,
        1e30,
        f32::MIN_POSITIVE,
    ];
    let mut now = 0u64;
    interfaces::fuzz::Target::new("MAVLink commands", vec![vec![0, 4, 1, 1]], move |b| {
        now += 1;
        let at = |i: usize| b.get(i).copied().unwrap_or(0);
        let param1 = PARAMS[usize::from(at(0)) % PARAMS.len()];
        let command = match at(1) % 4 {
            0 => MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            1 => MavCmd::MAV_CMD_DO_FLIGHTTERMINATION,
            2 => MavCmd::MAV_CMD_NAV_LAND,
            _ => MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        };
        let param2 = PARAMS[usize::from(at(2)) % PARAMS.len()];
        let m = command_long(command, param1, param2, at(3) % 3);
        let before = gw.refused;
        let (_, orders) = gw.on_mavlink(now, Stamp(now), (255, 190), &m);
        if !param1.is_finite() && !orders.is_empty() {
            return Err(format!(
                "{command:?} with param1 {param1} became {orders:?}"
            ));
        }
        Ok(gw.refused == before)
    })
}

/// The gateway's MAVLink side as a fuzz target (`interfaces::fuzz`): datagrams through the
/// crate's v2 reader and every parsed message into one long-lived gateway (with one vehicle
/// known), as a ground station's packets would arrive.
pub fn fuzz_target() -> interfaces::fuzz::Target {
    let mut gw = fuzz_gateway();
    let seeds: Vec<Vec<u8>> = [
        command_long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0, 1),
        MavMessage::PARAM_REQUEST_LIST(mavlink::dialects::common::PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
        }),
    ]
    .iter()
    .map(|m| gw.frame(1, m))
    .collect();
    let mut now = 0u64;
    interfaces::fuzz::Target::new("MAVLink", seeds, move |b| {
        now += 1;
        let parsed = mavlink::MavlinkReader::new(b)
            .read_any_message::<MavMessage>()
            .is_ok();
        let _ = gw.on_datagram(now, Stamp(now), now, b);
        let _ = gw.poll(now);
        Ok(parsed)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use interfaces::Sender;

    /// CRC-16/MCRF4XX (MAVLink's X.25 checksum), written from the MAVLink spec, not the crate.
    fn x25(bytes: &[u8]) -> u16 {
        let mut crc: u16 = 0xFFFF;
        for &b in bytes {
            let mut tmp = b ^ (crc & 0xFF) as u8;
            tmp ^= tmp << 4;
            crc =
                (crc >> 8) ^ (u16::from(tmp) << 8) ^ (u16::from(tmp) << 3) ^ (u16::from(tmp) >> 4);
        }
        crc
    }

    /// A MAVLink v2 frame, laid out by hand: STX, len, incompat, compat, seq, sys, comp, msgid
    /// (3 bytes LE), payload (trailing zeros truncated), CRC over everything after STX plus the
    /// message's CRC_EXTRA.
    fn frame_by_hand(
        seq: u8,
        sys: u8,
        comp: u8,
        msgid: u32,
        payload: &[u8],
        crc_extra: u8,
    ) -> Vec<u8> {
        let mut p = payload.to_vec();
        while p.len() > 1 && p.last() == Some(&0) {
            p.pop();
        }
        let mut f = vec![0xFD, p.len() as u8, 0, 0, seq, sys, comp];
        f.extend_from_slice(&msgid.to_le_bytes()[..3]);
        f.extend_from_slice(&p);
        let mut c = f[1..].to_vec();
        c.push(crc_extra);
        f.extend_from_slice(&x25(&c).to_le_bytes());
        f
    }

    const ALLOW_ALL: Policy = Policy {
        allow_release_and_arm: true,
    };

    /// Robot `robot`'s bridge's heartbeat key, parsed.
    fn bridge_key(robot: u16) -> Origin {
        Origin {
            robot: RobotId(robot),
            stream: Stream::Heartbeat,
            component: Some(Component::RobotBridge),
        }
    }

    fn origin() -> GeoOrigin {
        GeoOrigin {
            lat_deg: 47.3977,
            lon_deg: 8.5456,
            alt_m: 488.0,
            heading_deg: 90.0,
        }
    }

    #[test]
    fn the_crc_is_mavlinks() {
        // The check value of CRC-16/MCRF4XX.
        assert_eq!(x25(b"123456789"), 0x6F91);
    }

    #[test]
    fn heartbeat_frames_are_mavlink_v2_byte_for_byte() {
        let mut gw = Gateway::new(origin(), ALLOW_ALL, None);
        let hb = HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_GROUND_ROVER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_GENERIC,
            base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                | MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        };
        let m = MavMessage::HEARTBEAT(hb);
        // HEARTBEAT (id 0, CRC_EXTRA 50): custom_mode u32, type, autopilot, base_mode,
        // system_status, mavlink_version.
        let payload = [0, 0, 0, 0, 10, 0, 128 | 4, 4, 3];
        assert_eq!(gw.frame(3, &m), frame_by_hand(0, 3, 1, 0, &payload, 50));
        // Each vehicle numbers its own frames.
        assert_eq!(gw.frame(3, &m), frame_by_hand(1, 3, 1, 0, &payload, 50));
        assert_eq!(gw.frame(4, &m), frame_by_hand(0, 4, 1, 0, &payload, 50));
    }

    #[test]
    fn command_ack_and_global_position_frames_match_the_layout() {
        let mut gw = Gateway::new(origin(), ALLOW_ALL, None);
        let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
            result: MavResult::MAV_RESULT_UNSUPPORTED,
        });
        // COMMAND_ACK (id 77, CRC_EXTRA 143): command u16 = 512, result u8 = 3.
        assert_eq!(
            gw.frame(2, &ack),
            frame_by_hand(0, 2, 1, 77, &[0x00, 0x02, 3], 143)
        );
        let g = GLOBAL_POSITION_INT_DATA {
            time_boot_ms: 1000,
            lat: 473_977_000,
            lon: 85_456_000,
            alt: 488_000,
            relative_alt: 0,
            vx: -5,
            vy: 7,
            vz: 0,
            hdg: 9000,
        };
        // GLOBAL_POSITION_INT (id 33, CRC_EXTRA 104): u32, i32 x4, i16 x3, u16.
        let mut p = Vec::new();
        p.extend_from_slice(&1000u32.to_le_bytes());
        for x in [473_977_000i32, 85_456_000, 488_000, 0] {
            p.extend_from_slice(&x.to_le_bytes());
        }
        for x in [-5i16, 7, 0] {
            p.extend_from_slice(&x.to_le_bytes());
        }
        p.extend_from_slice(&9000u16.to_le_bytes());
        assert_eq!(
            gw.frame(2, &MavMessage::GLOBAL_POSITION_INT(g)),
            frame_by_hand(1, 2, 1, 33, &p, 104)
        );
    }

    #[test]
    fn floor_to_ned_and_the_map() {
        // x points east (heading 90): floor x -> east, floor y -> north.
        let o = origin();
        let (n, e, yaw) = o.ned(2.0, 1.0, 0.0);
        assert!((n - 1.0).abs() < 1e-12 && (e - 2.0).abs() < 1e-12);
        assert!(
            (yaw - PI / 2.0).abs() < 1e-12,
            "facing floor x is facing east"
        );
        let (_, _, yaw) = o.ned(0.0, 0.0, PI / 2.0);
        assert!(yaw.abs() < 1e-12, "facing floor y is facing north");
        // 1 m north is 1/R rad of latitude; 1 m east 1/(R cos lat) of longitude.
        let (lat, lon) = o.global(1.0, 1.0);
        assert!(((lat - o.lat_deg).to_radians() * EARTH_RADIUS - 1.0).abs() < 1e-9);
        let east = (lon - o.lon_deg).to_radians() * EARTH_RADIUS * o.lat_deg.to_radians().cos();
        assert!((east - 1.0).abs() < 1e-9);
        assert_eq!((battery_percent(16.0), battery_percent(14.0)), (86, 28));
    }

    fn bridge_beat(system: u16, state: ComponentState, armed: bool) -> Vec<u8> {
        let sender = Sender {
            system,
            component: Component::RobotBridge,
        };
        codec::encode(&Heartbeat {
            armed,
            ..Heartbeat::new(sender, state)
        })
        .unwrap()
    }

    #[test]
    fn commands_are_answered_once_the_bridges_confirm() {
        let mut gw = Gateway::new(origin(), ALLOW_ALL, None);
        for id in [1, 2] {
            gw.on_zenoh(
                0,
                bridge_key(id),
                &bridge_beat(id, ComponentState::Active, true),
            );
        }
        let cmd = |target: u8, command: MavCmd, p1: f32| {
            MavMessage::COMMAND_LONG(mavlink::dialects::common::COMMAND_LONG_DATA {
                param1: p1,
                param2: 0.0,
                param3: 0.0,
                param4: 0.0,
                param5: 0.0,
                param6: 0.0,
                param7: 0.0,
                command,
                target_system: target,
                target_component: 1,
                confirmation: 0,
            })
        };
        let gcs = (255, 190);
        let acks = |r: &[(u16, MavMessage)]| -> Vec<(u16, MavResult)> {
            r.iter()
                .filter_map(|(t, m)| match m {
                    MavMessage::COMMAND_ACK(a) => Some((*t, a.result)),
                    _ => None,
                })
                .collect()
        };
        // Disarm robot 2: the order now, the answer when its bridge says so.
        let disarm = cmd(2, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 0.0);
        let (r, o) = gw.on_mavlink(10, Stamp(5), gcs, &disarm);
        let order = Order::Arm {
            robot: RobotId(2),
            armed: false,
            stamp: Stamp(5),
            seq: 0,
        };
        assert_eq!((r.len(), o), (0, vec![order.clone()]));
        assert_eq!(gw.poll(50), (vec![], vec![]));
        assert_eq!(gw.poll(120).1, vec![order], "repeated, same stamp");
        gw.on_zenoh(
            130,
            bridge_key(2),
            &bridge_beat(2, ComponentState::Standby, false),
        );
        assert_eq!(acks(&gw.poll(140).0), [(2, MavResult::MAV_RESULT_ACCEPTED)]);
        assert_eq!(gw.poll(300), (vec![], vec![]), "answered once");
        // A ground station's probe: unsupported at once.
        let (r, o) = gw.on_mavlink(
            200,
            Stamp(6),
            gcs,
            &cmd(1, MavCmd::MAV_CMD_REQUEST_MESSAGE, 148.0),
        );
        assert_eq!(
            (acks(&r), o.len()),
            (vec![(1, MavResult::MAV_RESULT_UNSUPPORTED)], 0)
        );
        // The e-stop to everyone: one order; robot 1 confirms, robot 2 does not (FAILED).
        let (_, o) = gw.on_mavlink(
            300,
            Stamp(7),
            gcs,
            &cmd(0, MavCmd::MAV_CMD_DO_FLIGHTTERMINATION, 1.0),
        );
        assert_eq!(
            o,
            [Order::Estop {
                engaged: true,
                stamp: Stamp(7),
                seq: 1,
                releases: Vec::new(),
            }]
        );
        gw.on_zenoh(
            350,
            bridge_key(1),
            &bridge_beat(1, ComponentState::Emergency, false),
        );
        assert_eq!(acks(&gw.poll(360).0), [(1, MavResult::MAV_RESULT_ACCEPTED)]);
        assert_eq!(gw.poll(380).1.len(), 0);
        assert_eq!(gw.poll(410).1.len(), 1, "repeated for robot 2");
        assert_eq!(
            acks(&gw.poll(300 + CONFIRM_MS).0),
            [(2, MavResult::MAV_RESULT_FAILED)]
        );
        // Arming a latched base is refused before it reaches the bridge.
        let (r, o) = gw.on_mavlink(
            4000,
            Stamp(8),
            gcs,
            &cmd(1, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0),
        );
        assert_eq!(
            (acks(&r), o.len()),
            (vec![(1, MavResult::MAV_RESULT_TEMPORARILY_REJECTED)], 0)
        );
        // Unknown vehicles get nothing: there is no vehicle to answer as.
        assert!(gw
            .on_mavlink(
                4000,
                Stamp(9),
                gcs,
                &cmd(9, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
            )
            .0
            .is_empty());
        // Heartbeats: the armed flag and the worse state; a silent vehicle stops beating.
        let beats = |gw: &Gateway, now: u64| -> BTreeMap<u16, HEARTBEAT_DATA> {
            gw.slow(now)
                .into_iter()
                .filter_map(|(id, m)| match m {
                    MavMessage::HEARTBEAT(h) => Some((id, h)),
                    _ => None,
                })
                .collect()
        };
        let hb = beats(&gw, 400);
        assert_eq!(hb[&1].system_status, MavState::MAV_STATE_EMERGENCY);
        assert!(!hb[&1]
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
        let hb = beats(&gw, 130 + SILENT_MS + 1);
        assert_eq!(
            hb.keys().copied().collect::<Vec<_>>(),
            [1],
            "robot 2 went silent"
        );
        // MISSION_COUNT goes back to whoever asked.
        let (r, _) = gw.on_mavlink(
            4000,
            Stamp(10),
            (42, 7),
            &MavMessage::MISSION_REQUEST_LIST(
                mavlink::dialects::common::MISSION_REQUEST_LIST_DATA {
                    target_system: 1,
                    target_component: 1,
                },
            ),
        );
        assert!(
            matches!(&r[..], [(1, MavMessage::MISSION_COUNT(m))] if m.count == 0 && m.target_system == 42 && m.target_component == 7)
        );
    }

    /// Wire input never panics the gateway: random datagrams, and valid frames with bytes
    /// flipped, cut or appended, through the crate's reader and the gateway; random and mutated
    /// JSON through its Zenoh side. Seeded, so a failure is reproducible.
    #[test]
    fn random_and_mutated_input_never_panics() {
        let mut rng = interfaces::fuzz::Rng::new(14);
        let mut rnd = move || rng.next_u64();
        let mut gw = Gateway::new(origin(), ALLOW_ALL, None);
        gw.on_zenoh(
            0,
            bridge_key(1),
            &bridge_beat(1, ComponentState::Active, true),
        );
        let long = MavMessage::COMMAND_LONG(mavlink::dialects::common::COMMAND_LONG_DATA {
            param1: 1.0,
            param2: 0.0,
            param3: 0.0,
            param4: 0.0,
            param5: 0.0,
            param6: 0.0,
            param7: 0.0,
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            target_system: 1,
            target_component: 1,
            confirmation: 0,
        });
        let valid = gw.frame(1, &long);
        let mut parsed = 0;
        for n in 0..100_000u64 {
            let mut d = if n % 2 == 0 {
                (0..(rnd() % 300)).map(|_| rnd() as u8).collect::<Vec<u8>>()
            } else {
                valid.clone()
            };
            if n % 2 == 1 {
                for _ in 0..(1 + rnd() % 4) {
                    let at = (rnd() as usize) % d.len();
                    d[at] = rnd() as u8;
                }
                match rnd() % 3 {
                    0 => d.truncate((rnd() as usize) % d.len()),
                    1 => d.extend((0..(rnd() % 40)).map(|_| rnd() as u8)),
                    _ => {}
                }
            }
            if n % 5 == 0 {
                // Random bytes after a valid start of frame.
                d.insert(0, 0xFD);
            }
            let mut r = mavlink::MavlinkReader::new(&d[..]);
            while let Ok((h, m)) = r.read_any_message::<MavMessage>() {
                parsed += 1;
                let _ = gw.on_mavlink(n, Stamp(n), (h.system_id as u8, h.component_id), &m);
            }
            let _ = gw.poll(n);
        }
        assert!(
            parsed > 0,
            "some mutated frames still parse (the CRC does not catch them all)"
        );
        let hb = bridge_beat(1, ComponentState::Active, true);
        for n in 0..20_000u64 {
            let mut d = hb.clone();
            for _ in 0..(1 + rnd() % 3) {
                let at = (rnd() as usize) % d.len();
                d[at] = rnd() as u8;
            }
            if n % 3 == 0 {
                d.truncate((rnd() as usize) % d.len());
            }
            for st in GATEWAY_STREAMS {
                let origin = Origin {
                    robot: RobotId((rnd() % 300) as u16),
                    stream: st,
                    component: st.is_telemetry().then_some(Component::RobotBridge),
                };
                let _ = gw.on_zenoh(n, origin, &d);
            }
        }
        let _ = (gw.slow(1_000_000), gw.fast(1_000_000));
    }
}
