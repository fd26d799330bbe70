//! The stack's ROS 2 face as a sans-IO core: from the stack's messages to the ROS 2 samples a
//! node `adrfc` publishes, each with its rmw_zenoh key and attachment, and the liveliness
//! tokens that make the node and its publishers visible to `ros2 topic list`. Per robot i,
//! under `/<prefix><i>`: `pose` (the camera's pose, frame `world`), `odom` (the bridge's
//! odometry), `cmd_vel` (the command its controller sent) and `plan` (the predicted poses of
//! the MPC's final plan); fleet-wide: `/tf` (`world` -> `<prefix><i>/base_link`),
//! `/formation_error`, `/diagnostics` (one status per component, from its heartbeats and
//! its last status) and `/camera/image/compressed`.

use crate::msg::{self, Message};
use crate::types::{self, TypeDescription};
use crate::wire::{Node, Publisher, Qos};
use interfaces::msg::{Command, Odom, Pose};
use interfaces::telemetry::{ComponentState, Heartbeat, Status};
use interfaces::{RobotId, Stamp};
use std::collections::BTreeMap;

/// Where the face publishes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FaceSettings {
    /// ROS_DOMAIN_ID.
    pub domain: u32,
    /// Robot i's topics are under `/<prefix><i>`; its TF frame is `<prefix><i>/base_link`.
    pub prefix: String,
    /// The robots of the fleet.
    pub robots: Vec<RobotId>,
}

/// A robot's topics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum RobotTopic {
    Pose,
    Odom,
    CmdVel,
    Plan,
}

impl RobotTopic {
    const ALL: [RobotTopic; 4] = [
        RobotTopic::Pose,
        RobotTopic::Odom,
        RobotTopic::CmdVel,
        RobotTopic::Plan,
    ];

    fn name(self) -> &'static str {
        match self {
            RobotTopic::Pose => "pose",
            RobotTopic::Odom => "odom",
            RobotTopic::CmdVel => "cmd_vel",
            RobotTopic::Plan => "plan",
        }
    }

    fn ty(self) -> &'static TypeDescription {
        match self {
            RobotTopic::Pose => &types::POSE_STAMPED,
            RobotTopic::Odom => &types::ODOMETRY,
            RobotTopic::CmdVel => &types::TWIST,
            RobotTopic::Plan => &types::PATH,
        }
    }
}

/// The fleet-wide topics: (name, type, QoS depth).
const TF: &str = "/tf";
const FORMATION_ERROR: &str = "/formation_error";
const DIAGNOSTICS: &str = "/diagnostics";
const IMAGE: &str = "/camera/image/compressed";

/// The fixed frame of poses and TF.
pub const WORLD: &str = "world";

/// One sample to put: its topic and type, its key, its CDR payload and its attachment.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Sample {
    /// The fully qualified topic (`/robot1/pose`).
    pub topic: String,
    pub ty: &'static TypeDescription,
    pub key: String,
    pub payload: Vec<u8>,
    pub attachment: [u8; 33],
    /// Its publisher's QoS (reliable ones are never dropped by the sender's queue).
    pub qos: Qos,
}

/// The face's state: the node, its publishers (entity ids in a fixed order: the node 0,
/// then per robot pose, odom, cmd_vel, plan, then /tf, /formation_error, /diagnostics and
/// the image), and the components' last counters for the diagnostics.
#[derive(Debug, Clone)]
pub struct Face {
    settings: FaceSettings,
    node: Node,
    robots: BTreeMap<(RobotId, RobotTopic), Publisher>,
    fleet: BTreeMap<&'static str, Publisher>,
    counters: BTreeMap<(u16, &'static str), BTreeMap<String, f64>>,
}

impl Face {
    /// The face of a session whose Zenoh id displays as `zid`.
    pub fn new(settings: FaceSettings, zid: &str) -> Face {
        let node = Node {
            domain: settings.domain,
            zid: zid.to_owned(),
            id: 0,
            enclave: "/".into(),
            namespace: "/".into(),
            name: "adrfc".into(),
        };
        let mut id = 0;
        let mut next = || {
            id += 1;
            id
        };
        let mut robots = BTreeMap::new();
        for &r in &settings.robots {
            for t in RobotTopic::ALL {
                let topic = robot_topic(&settings.prefix, r, t);
                let p = Publisher::new(&node, next(), &topic, t.ty(), Qos::default());
                robots.insert((r, t), p);
            }
        }
        let mut fleet = BTreeMap::new();
        let sensor = Qos {
            reliable: false,
            transient_local: false,
            depth: 1,
        };
        for (topic, ty, qos) in [
            (TF, &types::TF_MESSAGE, Qos::default()),
            (FORMATION_ERROR, &types::FLOAT64, Qos::default()),
            (DIAGNOSTICS, &types::DIAGNOSTIC_ARRAY, Qos::default()),
            (IMAGE, &types::COMPRESSED_IMAGE, sensor),
        ] {
            fleet.insert(topic, Publisher::new(&node, next(), topic, ty, qos));
        }
        Face {
            settings,
            node,
            robots,
            fleet,
            counters: BTreeMap::new(),
        }
    }

    /// The liveliness tokens to declare: the node's, then every publisher's.
    pub fn tokens(&self) -> Vec<String> {
        let mut t = vec![self.node.token()];
        t.extend(self.robots.values().map(|p| p.token.clone()));
        t.extend(self.fleet.values().map(|p| p.token.clone()));
        t
    }

    /// Every data key the face publishes on (for the access-control policy).
    pub fn keys(&self) -> Vec<String> {
        self.robots
            .values()
            .chain(self.fleet.values())
            .map(|p| p.key.clone())
            .collect()
    }

    fn sample<M: Message>(p: &mut Publisher, m: &M, now_ns: i64) -> Sample {
        Sample {
            topic: p.topic.clone(),
            ty: M::TYPE,
            key: p.key.clone(),
            payload: m.to_cdr(),
            attachment: p.next_attachment(now_ns),
            qos: p.qos,
        }
    }

    fn robot_sample(
        &mut self,
        r: RobotId,
        t: RobotTopic,
        m: &impl Message,
        now_ns: i64,
    ) -> Option<Sample> {
        let p = self.robots.get_mut(&(r, t))?;
        Some(Self::sample(p, m, now_ns))
    }

    fn fleet_sample(&mut self, topic: &str, m: &impl Message, now_ns: i64) -> Option<Sample> {
        let p = self.fleet.get_mut(topic)?;
        Some(Self::sample(p, m, now_ns))
    }

    /// Robot i's base frame in TF.
    pub fn base_link(&self, r: RobotId) -> String {
        format!("{}{}/base_link", self.settings.prefix, r.0)
    }

    /// A camera pose: the robot's `pose` and its transform on `/tf` (none for a robot not of
    /// the fleet).
    pub fn pose(&mut self, p: &Pose, now_ns: i64) -> Vec<Sample> {
        let header = header(p.header.stamp, WORLD);
        let ps = msg::PoseStamped {
            header: header.clone(),
            pose: msg::Pose::planar(p.x, p.y, p.theta),
        };
        let mut out: Vec<Sample> = self
            .robot_sample(p.robot, RobotTopic::Pose, &ps, now_ns)
            .into_iter()
            .collect();
        if out.is_empty() {
            return out;
        }
        let tf = msg::TfMessage {
            transforms: vec![msg::TransformStamped {
                header,
                child_frame_id: self.base_link(p.robot),
                translation: msg::Vector3 {
                    x: p.x,
                    y: p.y,
                    z: 0.0,
                },
                rotation: msg::Quaternion::from_yaw(p.theta),
            }],
        };
        out.extend(self.fleet_sample(TF, &tf, now_ns));
        out
    }

    /// A bridge's odometry, in the frame `<prefix><i>/odom` (not in TF: `world` is the fixed
    /// frame, the camera's), covariances unknown (zero).
    pub fn odom(&mut self, o: &Odom, now_ns: i64) -> Option<Sample> {
        let prefix = format!("{}{}", self.settings.prefix, o.robot.0);
        let m = msg::Odometry {
            header: header(o.header.stamp, &format!("{prefix}/odom")),
            child_frame_id: format!("{prefix}/base_link"),
            pose: msg::Pose::planar(o.x, o.y, o.theta),
            pose_covariance: [0.0; 36],
            twist: msg::Twist::unicycle(o.v, o.w),
            twist_covariance: [0.0; 36],
        };
        self.robot_sample(o.robot, RobotTopic::Odom, &m, now_ns)
    }

    /// The command a controller sent (published for viewing, never subscribed).
    pub fn command(&mut self, c: &Command, now_ns: i64) -> Option<Sample> {
        self.robot_sample(
            c.robot,
            RobotTopic::CmdVel,
            &msg::Twist::unicycle(c.v, c.w),
            now_ns,
        )
    }

    /// A plan's predicted poses (x, y, theta), frame `world`, stamped with the step's frame.
    pub fn plan(
        &mut self,
        r: RobotId,
        stamp: Stamp,
        poses: &[[f64; 3]],
        now_ns: i64,
    ) -> Option<Sample> {
        let h = header(stamp, WORLD);
        let m = msg::Path {
            header: h.clone(),
            poses: poses
                .iter()
                .map(|p| msg::PoseStamped {
                    header: h.clone(),
                    pose: msg::Pose::planar(p[0], p[1], p[2]),
                })
                .collect(),
        };
        self.robot_sample(r, RobotTopic::Plan, &m, now_ns)
    }

    /// The formation error E_f of a frame.
    pub fn formation_error(&mut self, e_f: f64, now_ns: i64) -> Option<Sample> {
        self.fleet_sample(FORMATION_ERROR, &msg::Float64 { data: e_f }, now_ns)
    }

    /// A component's counters, for its next diagnostic status.
    pub fn status(&mut self, s: &Status) {
        let who = s.header.sender;
        self.counters
            .insert((who.system, who.component.as_str()), s.counters.clone());
    }

    /// A heartbeat as a diagnostic status: the component's name and system, its state as
    /// the level (active, standby and boot OK; critical WARN; emergency ERROR; power-off
    /// STALE), its reason, and its armed flag, uptime and last counters as values.
    pub fn heartbeat(&mut self, hb: &Heartbeat, now_ns: i64) -> Option<Sample> {
        let who = hb.header.sender;
        let level = match hb.state {
            ComponentState::Boot | ComponentState::Standby | ComponentState::Active => {
                msg::Level::Ok
            }
            ComponentState::Critical => msg::Level::Warn,
            ComponentState::Emergency => msg::Level::Error,
            ComponentState::Poweroff => msg::Level::Stale,
        };
        let mut values = vec![
            ("armed".to_owned(), hb.armed.to_string()),
            ("uptime".to_owned(), format!("{:.1}", hb.uptime)),
        ];
        if let Some(c) = self.counters.get(&(who.system, who.component.as_str())) {
            values.extend(c.iter().map(|(k, v)| (k.clone(), v.to_string())));
        }
        let hardware_id = if who.system == 0 {
            "ground".to_owned()
        } else {
            format!("{}{}", self.settings.prefix, who.system)
        };
        let m = msg::DiagnosticArray {
            header: header(hb.header.stamp, ""),
            status: vec![msg::DiagnosticStatus {
                level,
                name: format!("{}-{}", who.component.as_str(), who.system),
                message: format!("{}: {}", hb.state.as_str(), hb.reason),
                hardware_id,
                values,
            }],
        };
        self.fleet_sample(DIAGNOSTICS, &m, now_ns)
    }

    /// A camera image: its encoded bytes, in its format (`png`), in its frame.
    pub fn image(
        &mut self,
        stamp: Stamp,
        frame_id: &str,
        format: &str,
        data: Vec<u8>,
        now_ns: i64,
    ) -> Option<Sample> {
        let m = msg::CompressedImage {
            header: header(stamp, frame_id),
            format: format.to_owned(),
            data,
        };
        self.fleet_sample(IMAGE, &m, now_ns)
    }
}

/// A plan's predicted poses in the world: for l = 0..=P, the virtual robot at step k + l
/// (`vmr` at step k, stepped by eq. (1)) and the plan's estimated error phi_hat(k+l|k) mapped
/// back through eq. (3), phi_e = R(theta_a) (V - A) with theta_e = theta_v - theta_a:
/// theta_a = theta_v - theta_e, A = V - R(theta_a)^T (x_e, y_e). Named choice: the estimated
/// error the MPC plans on, not the measured one (which exists only for l = 0).
pub fn predicted_poses(
    mut vmr: plant::VirtualRobot,
    ts: f64,
    phi_hat: &[[f64; 3]],
) -> Vec<[f64; 3]> {
    phi_hat
        .iter()
        .map(|phi| {
            let v = vmr.pose;
            vmr.step(ts);
            let theta = interfaces::angle::wrap(v.theta - phi[2]);
            let (sn, c) = theta.sin_cos();
            [
                v.x - (c * phi[0] - sn * phi[1]),
                v.y - (sn * phi[0] + c * phi[1]),
                theta,
            ]
        })
        .collect()
}

/// Robot r's topic t: `/<prefix><r>/<t>`.
pub fn robot_topic(prefix: &str, r: RobotId, t: RobotTopic) -> String {
    format!("/{prefix}{}/{}", r.0, t.name())
}

fn header(stamp: Stamp, frame: &str) -> msg::Header {
    msg::Header {
        stamp: msg::Time::from_nanos(stamp.0),
        frame_id: frame.into(),
    }
}
