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
}

impl Stream {
    pub const ALL: [Stream; 14] = [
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
        }
    }

    pub fn parse(s: &str) -> Option<Stream> {
        Stream::ALL.into_iter().find(|st| st.as_str() == s)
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

    /// `<ns>/robot/<id>/<stream>`
    pub fn robot(&self, id: RobotId, stream: Stream) -> String {
        format!("{}/robot/{}/{}", self.namespace, id, stream.as_str())
    }

    /// `<ns>/robot/*/<stream>`: one stream of every robot.
    pub fn all_robots(&self, stream: Stream) -> String {
        format!("{}/robot/*/{}", self.namespace, stream.as_str())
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

    /// `<ns>/fleet/<topic>`: fleet-level messages (the start signal of `fleet up`).
    pub fn fleet(&self, topic: &str) -> String {
        format!("{}/fleet/{}", self.namespace, topic)
    }

    /// `<ns>/fleet/arm`: arm or disarm bases.
    pub fn arm(&self) -> String {
        self.fleet("arm")
    }

    /// `<ns>/fleet/estop`: engage or release the fleet's e-stop.
    pub fn estop(&self) -> String {
        self.fleet("estop")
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
        let rest = key.strip_prefix(&self.namespace)?.strip_prefix("/robot/")?;
        let (id, stream) = rest.split_once('/')?;
        Some((RobotId(id.parse().ok()?), Stream::parse(stream)?))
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
            k.robot(RobotId(1), Stream::Heartbeat),
            "lab/robot/1/telemetry/heartbeat"
        );
        assert_eq!(k.all_robots(Stream::Plan), "lab/robot/*/plan");
        for s in Stream::ALL {
            assert_eq!(
                k.parse_robot(&k.robot(RobotId(12), s)),
                Some((RobotId(12), s))
            );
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
}
