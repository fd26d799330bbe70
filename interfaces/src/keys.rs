//! Key expressions: `<namespace>/robot/<id>/<stream>`. Every key is built here and nowhere else.

use crate::ids::{Component, RobotId};

/// The namespace used when none is configured.
pub const DEFAULT_NAMESPACE: &str = "adrfc";

/// The per-robot streams.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Stream {
    /// camera -> controller
    Pose,
    /// controller -> bridge
    Cmd,
    /// bridge -> anyone
    Odom,
    /// controller -> neighbours (Nash iterates)
    Plan,
    /// controller -> anyone (estimates, solver health)
    State,
    /// simulated base only: the true pose
    Truth,
    /// bridge events (refused commands, watchdog stops, base link)
    Event,
    /// controller events (lost neighbours, late plans and steps)
    ControllerEvent,
    /// controller -> recorder: each step's inputs and outputs (re-simulation)
    Trace,
    /// 1 Hz heartbeat of every component
    Heartbeat,
    /// status of every component
    Status,
    /// state changes of every component (failsafes, arming, e-stop)
    StateChange,
    /// faults injected on purpose (`[faults]` of the scenario), at the robot they act on
    Fault,
    /// camera localiser events about a robot (not seen, duplicate, jump)
    CameraEvent,
    /// camera -> controllers: every robot's pose of a frame (under system 0)
    Poses,
}

impl Stream {
    pub const ALL: [Stream; 15] = [
        Stream::Pose,
        Stream::Cmd,
        Stream::Odom,
        Stream::Plan,
        Stream::State,
        Stream::Truth,
        Stream::Event,
        Stream::ControllerEvent,
        Stream::Trace,
        Stream::Heartbeat,
        Stream::Status,
        Stream::StateChange,
        Stream::Fault,
        Stream::CameraEvent,
        Stream::Poses,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Stream::Pose => "pose",
            Stream::Cmd => "cmd",
            Stream::Odom => "odom",
            Stream::Plan => "plan",
            Stream::State => "state",
            Stream::Truth => "truth",
            Stream::Event => "event",
            Stream::ControllerEvent => "controller/event",
            Stream::Trace => "trace",
            Stream::Heartbeat => "telemetry/heartbeat",
            Stream::Status => "telemetry/status",
            Stream::StateChange => "telemetry/state",
            Stream::Fault => "fault/event",
            Stream::CameraEvent => "camera/event",
            Stream::Poses => "poses",
        }
    }

    pub fn parse(s: &str) -> Option<Stream> {
        Stream::ALL.into_iter().find(|st| st.as_str() == s)
    }

    /// Heartbeats, status and state changes: every component sends them, and their keys name
    /// the component ([`Keys::telemetry`]).
    pub fn is_telemetry(self) -> bool {
        matches!(
            self,
            Stream::Heartbeat | Stream::Status | Stream::StateChange
        )
    }

    /// Who alone may send this stream of robot `robot` (the access-control policy gives its
    /// key to that identity only): the robot's controller, its bridge, or the camera. `None`
    /// where several may (telemetry: the key's component says; injected faults).
    pub fn sender_of(self, robot: RobotId) -> Option<crate::ids::Sender> {
        use crate::ids::Sender;
        let of = |component| {
            Some(Sender {
                system: robot.0,
                component,
            })
        };
        match self {
            Stream::Cmd
            | Stream::Plan
            | Stream::State
            | Stream::ControllerEvent
            | Stream::Trace => of(Component::Controller),
            Stream::Odom | Stream::Truth | Stream::Event => of(Component::RobotBridge),
            Stream::Pose | Stream::CameraEvent | Stream::Poses => Some(Sender {
                system: 0,
                component: Component::CameraLocalizer,
            }),
            Stream::Heartbeat | Stream::Status | Stream::StateChange | Stream::Fault => None,
        }
    }
}

/// Where a key says a message comes from ([`Keys::parse_origin`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Origin {
    pub robot: RobotId,
    pub stream: Stream,
    /// The sending component of a telemetry key.
    pub component: Option<Component>,
}

impl Origin {
    /// The sender the key proves (where the policy binds the key to one identity): the
    /// telemetry key's component of the robot's system, or the stream's only sender.
    pub fn sender(&self) -> Option<crate::ids::Sender> {
        match self.component {
            Some(component) => Some(crate::ids::Sender {
                system: self.robot.0,
                component,
            }),
            None => self.stream.sender_of(self.robot),
        }
    }

    /// Whether a message's header sender (and, where the message names one, its robot) agrees
    /// with its key. A payload whose body disagrees is dropped and counted as `mismatched`:
    /// identity comes from the key, never from the body.
    pub fn agrees(&self, sender: crate::ids::Sender, robot: Option<RobotId>) -> bool {
        self.sender().is_none_or(|s| s == sender) && robot.is_none_or(|r| r == self.robot)
    }

    /// Whether a payload names another sender (or robot) than its key: a message of the
    /// contract whose `header.sender` or `robot` disagrees. A payload that does not decode as
    /// one is not this (its reader reports it as undecodable).
    pub fn disagrees(&self, payload: &[u8]) -> bool {
        #[derive(serde::Deserialize)]
        // Only that a header with a sender decodes matters here.
        struct H {
            #[allow(dead_code)]
            sender: crate::ids::Sender,
        }
        #[derive(serde::Deserialize)]
        struct Body {
            #[allow(dead_code)]
            header: H,
        }
        crate::codec::decode::<Body>(payload).is_ok() && !self.agrees_with(payload)
    }

    /// [`Origin::agrees`] for any message of the contract on a robot key, read from its JSON
    /// (`header.sender` and, where it has one, `robot`); false for a payload without a header.
    pub fn agrees_with(&self, payload: &[u8]) -> bool {
        #[derive(serde::Deserialize)]
        struct H {
            sender: crate::ids::Sender,
        }
        #[derive(serde::Deserialize)]
        struct Body {
            header: H,
            #[serde(default)]
            robot: Option<RobotId>,
        }
        crate::codec::decode::<Body>(payload).is_ok_and(|b| self.agrees(b.header.sender, b.robot))
    }
}

/// Builds the key expressions of one namespace.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    namespace: String,
}

impl Default for Keys {
    fn default() -> Self {
        Keys::new(DEFAULT_NAMESPACE)
    }
}

impl Keys {
    pub fn new(namespace: impl Into<String>) -> Keys {
        Keys {
            namespace: namespace.into().trim_matches('/').to_owned(),
        }
    }

    pub fn namespace(&self) -> &str {
        &self.namespace
    }

    /// `<ns>/robot/<id>/<stream>` (telemetry streams: see [`Keys::telemetry`], which adds the
    /// sending component).
    pub fn robot(&self, id: RobotId, stream: Stream) -> String {
        format!("{}/robot/{}/{}", self.namespace, id, stream.as_str())
    }

    /// `<ns>/robot/<system>/<stream>/<component>` for the telemetry streams (heartbeat, status,
    /// state changes): several components of one system beat, and the key, bound to one
    /// certificate by the access-control policy, says which one sent it.
    pub fn telemetry(&self, system: u16, component: Component, stream: Stream) -> String {
        format!(
            "{}/robot/{}/{}/{}",
            self.namespace,
            system,
            stream.as_str(),
            component.as_str()
        )
    }

    /// The key `sender` publishes `stream` on: [`Keys::telemetry`] for telemetry streams, its
    /// system's [`Keys::robot`] key otherwise.
    pub fn sent_by(&self, sender: crate::ids::Sender, stream: Stream) -> String {
        if stream.is_telemetry() {
            self.telemetry(sender.system, sender.component, stream)
        } else {
            self.robot(RobotId(sender.system), stream)
        }
    }

    /// `<ns>/robot/*/<stream>`: one stream of every robot (of every component, for telemetry).
    pub fn all_robots(&self, stream: Stream) -> String {
        if stream.is_telemetry() {
            format!("{}/robot/*/{}/*", self.namespace, stream.as_str())
        } else {
            format!("{}/robot/*/{}", self.namespace, stream.as_str())
        }
    }

    /// `<ns>/camera/<id>/image`: a camera's downscaled frames with their detections.
    pub fn camera_image(&self, camera: u16) -> String {
        format!("{}/camera/{}/image", self.namespace, camera)
    }

    /// The camera id of an image key; `None` for other keys.
    pub fn parse_camera_image(&self, key: &str) -> Option<u16> {
        let rest = key
            .strip_prefix(&self.namespace)?
            .strip_prefix("/camera/")?;
        rest.strip_suffix("/image")?.parse().ok()
    }

    /// `<ns>/fleet/order/<issuer>/<kind>`: a fleet order (e-stop engage or release, arm,
    /// disarm, the start signal) issued by `issuer`, the common name of the identity that sent
    /// it (`fleet-<host>`, `operator-<name>`). The issuer is in the key, not the body, so that
    /// the router's access-control policy binds it to the certificate: each identity may
    /// publish under its own name only, and only the kinds its role allows.
    pub fn order(&self, issuer: &str, kind: crate::orders::OrderKind) -> String {
        format!(
            "{}/fleet/order/{}/{}",
            self.namespace,
            issuer,
            kind.as_str()
        )
    }

    /// `<ns>/fleet/order/**`: every order.
    pub fn orders(&self) -> String {
        format!("{}/fleet/order/**", self.namespace)
    }

    /// `<ns>/fleet/order/*/<kind>`: one kind of order from every issuer.
    pub fn orders_of(&self, kind: crate::orders::OrderKind) -> String {
        format!("{}/fleet/order/*/{}", self.namespace, kind.as_str())
    }

    /// Splits an order key back into (issuer, kind); `None` for other keys.
    pub fn parse_order<'a>(&self, key: &'a str) -> Option<(&'a str, crate::orders::OrderKind)> {
        let rest = key
            .strip_prefix(&self.namespace)?
            .strip_prefix("/fleet/order/")?;
        let (issuer, kind) = rest.split_once('/')?;
        if !crate::orders::valid_issuer(issuer) {
            return None;
        }
        Some((issuer, crate::orders::OrderKind::parse(kind)?))
    }

    /// `<ns>/**`: everything in the namespace.
    pub fn everything(&self) -> String {
        format!("{}/**", self.namespace)
    }

    /// Liveliness token of a running component: `<ns>/alive/<system>/<component>`.
    pub fn liveliness(&self, system: u16, component: Component) -> String {
        format!("{}/alive/{}/{}", self.namespace, system, component.as_str())
    }

    /// Readiness token of a component that waited for the ones it publishes to (`--wait-for`):
    /// `<ns>/ready/<system>/<component>`.
    pub fn ready(&self, system: u16, component: Component) -> String {
        format!("{}/ready/{}/{}", self.namespace, system, component.as_str())
    }

    /// Every readiness token of the namespace.
    pub fn ready_all(&self) -> String {
        format!("{}/ready/**", self.namespace)
    }

    /// Every liveliness token of the namespace.
    pub fn liveliness_all(&self) -> String {
        format!("{}/alive/**", self.namespace)
    }

    /// Splits a liveliness key back into (system, component name); `None` for other keys.
    pub fn parse_liveliness<'a>(&self, key: &'a str) -> Option<(u16, &'a str)> {
        let rest = key.strip_prefix(&self.namespace)?.strip_prefix("/alive/")?;
        let (system, component) = rest.split_once('/')?;
        Some((system.parse().ok()?, component))
    }

    /// Splits a robot key back into (id, stream); `None` for other keys.
    pub fn parse_robot(&self, key: &str) -> Option<(RobotId, Stream)> {
        self.parse_origin(key).map(|o| (o.robot, o.stream))
    }

    /// Splits a robot key back into where it says the message comes from: the robot (the
    /// system), the stream, and for telemetry the sending component. `None` for other keys.
    pub fn parse_origin(&self, key: &str) -> Option<Origin> {
        let rest = key.strip_prefix(&self.namespace)?.strip_prefix("/robot/")?;
        let (id, stream) = rest.split_once('/')?;
        let robot = RobotId(id.parse().ok()?);
        if let Some(st) = Stream::parse(stream) {
            return (!st.is_telemetry()).then_some(Origin {
                robot,
                stream: st,
                component: None,
            });
        }
        let (st, component) = stream.rsplit_once('/')?;
        let st = Stream::parse(st).filter(|s| s.is_telemetry())?;
        let component = Component::ALL
            .into_iter()
            .find(|c| c.as_str() == component)?;
        Some(Origin {
            robot,
            stream: st,
            component: Some(component),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builds_and_parses_robot_keys() {
        let k = Keys::new("lab/");
        assert_eq!(k.robot(RobotId(3), Stream::Pose), "lab/robot/3/pose");
        assert_eq!(
            k.telemetry(1, Component::RobotBridge, Stream::Heartbeat),
            "lab/robot/1/telemetry/heartbeat/robot-bridge"
        );
        assert_eq!(k.all_robots(Stream::Plan), "lab/robot/*/plan");
        for s in Stream::ALL {
            let sender = crate::ids::Sender {
                system: 12,
                component: Component::Controller,
            };
            assert_eq!(k.parse_robot(&k.sent_by(sender, s)), Some((RobotId(12), s)));
        }
        assert_eq!(k.parse_robot("lab/robot/x/pose"), None);
        assert_eq!(k.parse_robot("other/robot/1/pose"), None);
        assert_eq!(k.parse_robot("lab/robot/1/nothing"), None);
        assert_eq!(k.camera_image(2), "lab/camera/2/image");
        assert_eq!(k.parse_camera_image("lab/camera/2/image"), Some(2));
        assert_eq!(k.parse_camera_image("lab/camera/x/image"), None);
        assert_eq!(
            k.liveliness(2, Component::RobotBridge),
            "lab/alive/2/robot-bridge"
        );
    }

    #[test]
    fn telemetry_keys_name_the_component_and_order_keys_the_issuer() {
        use crate::orders::OrderKind;
        let k = Keys::new("lab");
        let hb = k.telemetry(3, Component::Controller, Stream::Heartbeat);
        assert_eq!(hb, "lab/robot/3/telemetry/heartbeat/controller");
        assert_eq!(
            k.all_robots(Stream::Status),
            "lab/robot/*/telemetry/status/*"
        );
        let o = k.parse_origin(&hb).unwrap();
        assert_eq!(
            (o.robot, o.stream, o.component),
            (RobotId(3), Stream::Heartbeat, Some(Component::Controller))
        );
        let bridge3 = crate::ids::Sender {
            system: 3,
            component: Component::RobotBridge,
        };
        assert!(
            !o.agrees(bridge3, None),
            "a bridge's body on the controller's key"
        );
        assert_eq!(
            k.sent_by(bridge3, Stream::StateChange),
            "lab/robot/3/telemetry/state/robot-bridge"
        );
        assert_eq!(k.sent_by(bridge3, Stream::Odom), "lab/robot/3/odom");
        // A telemetry stream without its component, or an unknown component: not a key.
        assert_eq!(k.parse_origin("lab/robot/3/telemetry/heartbeat"), None);
        assert_eq!(k.parse_origin("lab/robot/3/telemetry/heartbeat/x"), None);
        // Truth of robot 1 on robot 2's key: the body disagrees.
        let t = k.parse_origin(&k.robot(RobotId(2), Stream::Truth)).unwrap();
        assert!(t.agrees(
            crate::ids::Sender {
                system: 2,
                component: Component::RobotBridge
            },
            Some(RobotId(2))
        ));
        assert!(!t.agrees(
            crate::ids::Sender {
                system: 2,
                component: Component::RobotBridge
            },
            Some(RobotId(1))
        ));
        // The same, from the JSON of any message.
        let odom = r#"{"header":{"stamp":1,"seq":1,"sender":{"system":2,"component":"robot-bridge"}},"robot":1}"#;
        assert!(!t.agrees_with(odom.as_bytes()));
        assert!(t.agrees_with(odom.replace("\"robot\":1", "\"robot\":2").as_bytes()));
        assert!(!t.agrees_with(b"{}"));
        assert!(t.disagrees(odom.as_bytes()) && !t.disagrees(b"{}"));
        let ok = k.order("fleet-ground", OrderKind::Release);
        assert_eq!(ok, "lab/fleet/order/fleet-ground/release");
        assert_eq!(
            k.parse_order(&ok),
            Some(("fleet-ground", OrderKind::Release))
        );
        assert_eq!(k.parse_order("lab/fleet/order/fleet-ground/fly"), None);
        assert_eq!(k.parse_order("lab/fleet/order/a*b/arm"), None);
    }
}
