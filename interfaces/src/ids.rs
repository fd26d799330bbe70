//! Identifiers and stamps carried by every message.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use std::fmt;

/// A robot's id (the paper's index i, from 1). Also the MAVLink-style system id.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
#[serde(transparent)]
pub struct RobotId(pub u16);

impl fmt::Display for RobotId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// The kind of service that sent a message (the MAVLink-style component id).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum Component {
    CameraLocalizer,
    Controller,
    RobotBridge,
    Recorder,
    Fleet,
}

impl Component {
    pub const ALL: [Component; 5] = [
        Component::CameraLocalizer,
        Component::Controller,
        Component::RobotBridge,
        Component::Recorder,
        Component::Fleet,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Component::CameraLocalizer => "camera-localizer",
            Component::Controller => "controller",
            Component::RobotBridge => "robot-bridge",
            Component::Recorder => "recorder",
            Component::Fleet => "fleet",
        }
    }
}

/// Who sent a message: the system (a robot, or 0 for fleet-level services) and the component.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
pub struct Sender {
    pub system: u16,
    pub component: Component,
}

/// A point in time in nanoseconds: simulated time in lockstep runs, the sender's clock otherwise.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    Default,
    Serialize,
    Deserialize,
    JsonSchema,
)]
#[serde(transparent)]
pub struct Stamp(pub u64);

impl Stamp {
    pub fn from_secs(s: f64) -> Stamp {
        Stamp((s.max(0.0) * 1e9).round() as u64)
    }
    pub fn as_secs(self) -> f64 {
        self.0 as f64 * 1e-9
    }
    /// The stamp of control step k for a sampling period `ts` seconds.
    pub fn of_step(k: u64, ts: f64) -> Stamp {
        Stamp::from_secs(k as f64 * ts)
    }
}

/// Carried by every message: when the content was valid, a per-sender sequence number, and who
/// sent it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Header {
    pub stamp: Stamp,
    pub seq: u64,
    pub sender: Sender,
}
