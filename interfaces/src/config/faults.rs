//! The `[faults]` table of a scenario: faults injected on purpose, seeded, so that a faulted run
//! can be repeated and understood. None by default. The same table drives the lockstep world and
//! the injection layer of the live drivers (see `interfaces::faults`).

use crate::expr::Num;
use crate::ids::RobotId;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Every fault of a run. Steps are control steps k (camera frames in the live stack).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Faults {
    /// Seed of every random fault decision; absent: the scenario's `seed`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Message faults per stream and link (sender -> receiver).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub links: Vec<LinkFault>,
    /// Sets of robots cut off from the others (their plans are lost both ways) for a window.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub partitions: Vec<Partition>,
    /// The camera does not see a robot for a window (no pose of those frames).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub camera_dropouts: Vec<Window>,
    /// A robot's controller dies at a step, and optionally comes back.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub crashes: Vec<Crash>,
    /// A bridge loses its serial link to the base for a window (bytes lost both ways).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub base_links: Vec<Window>,
}

impl Faults {
    /// No fault at all.
    pub fn is_empty(&self) -> bool {
        self.links.is_empty()
            && self.partitions.is_empty()
            && self.camera_dropouts.is_empty()
            && self.crashes.is_empty()
            && self.base_links.is_empty()
    }
}

/// The streams whose messages can be lost, delayed, duplicated or reordered.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum FaultStream {
    /// controller -> neighbour controllers (the Nash iterates).
    Plan,
    /// camera -> controller.
    Pose,
    /// controller -> its bridge.
    Cmd,
}

impl FaultStream {
    pub fn as_str(self) -> &'static str {
        match self {
            FaultStream::Plan => "plan",
            FaultStream::Pose => "pose",
            FaultStream::Cmd => "cmd",
        }
    }
}

/// Faults of the messages of one stream, on every link or on one (`from`, `to`), during a step
/// window. Each rule decides on its own: two rules matching a message both apply.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LinkFault {
    pub stream: FaultStream,
    /// Plan stream only: the sending robot (absent: any).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub from: Option<RobotId>,
    /// The receiving robot (its controller for `plan` and `pose`, its bridge for `cmd`; absent:
    /// any).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub to: Option<RobotId>,
    /// Probability that a message is lost.
    #[serde(default)]
    pub loss: Num,
    /// Fixed delay of every message (s).
    #[serde(default)]
    pub delay: Num,
    /// Random extra delay, uniform in [0, jitter] (s).
    #[serde(default)]
    pub jitter: Num,
    /// Probability that a message arrives twice.
    #[serde(default)]
    pub duplicate: Num,
    /// Probability that a message is held back one sampling period, so that later ones
    /// overtake it.
    #[serde(default)]
    pub reorder: Num,
    /// First step the rule acts on.
    #[serde(default)]
    pub from_step: u64,
    /// Number of steps it acts on (absent: to the end).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steps: Option<u64>,
}

impl LinkFault {
    /// A rule of `stream` on every link and step that does nothing yet.
    pub fn new(stream: FaultStream) -> LinkFault {
        LinkFault {
            stream,
            from: None,
            to: None,
            loss: Num(0.0),
            delay: Num(0.0),
            jitter: Num(0.0),
            duplicate: Num(0.0),
            reorder: Num(0.0),
            from_step: 0,
            steps: None,
        }
    }

    /// Whether the rule acts at step k.
    pub fn active_at(&self, k: u64) -> bool {
        k >= self.from_step && self.steps.is_none_or(|n| k - self.from_step < n)
    }
}

/// A set of robots cut off from the others: plans between the two sides are lost, in both
/// directions. CHOICE: a partition cuts the links between controllers only; a robot that also
/// loses the camera is a `camera_dropouts` entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Partition {
    pub robots: Vec<RobotId>,
    pub from_step: u64,
    pub steps: u64,
}

impl Partition {
    pub fn active_at(&self, k: u64) -> bool {
        k >= self.from_step && k - self.from_step < self.steps
    }

    /// Whether the partition separates a and b at step k.
    pub fn separates(&self, a: RobotId, b: RobotId, k: u64) -> bool {
        self.active_at(k) && (self.robots.contains(&a) != self.robots.contains(&b))
    }
}

/// One robot, a window of steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Window {
    pub robot: RobotId,
    pub from_step: u64,
    pub steps: u64,
}

impl Window {
    pub fn active_at(&self, k: u64) -> bool {
        k >= self.from_step && k - self.from_step < self.steps
    }
}

/// A controller crash at a step, and its restart after `restart_after` steps (absent: it stays
/// down).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Crash {
    pub robot: RobotId,
    pub at_step: u64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub restart_after: Option<u64>,
}

impl Crash {
    /// Whether the controller is down at step k.
    pub fn down_at(&self, k: u64) -> bool {
        k >= self.at_step && self.restart_after.is_none_or(|r| k - self.at_step < r)
    }

    /// The step it runs again, if it does.
    pub fn restart_step(&self) -> Option<u64> {
        self.restart_after.map(|r| self.at_step.saturating_add(r))
    }
}
