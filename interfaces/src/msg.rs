//! Message types exchanged between services. Units are SI; angles are radians in (-pi, pi].

use crate::ids::{Header, RobotId, Stamp};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// A robot's planar pose from the localiser (camera -> controller). `frame` is the camera frame
/// number k, the fleet's tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Pose {
    pub header: Header,
    pub robot: RobotId,
    pub frame: u64,
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    /// Detection quality in [0, 1] (1 for simulated poses).
    pub quality: f64,
}

/// Every robot's pose of one camera frame, in one message (camera -> controllers' safety
/// filters, which need the robots around them, not only their own pose).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PoseFrame {
    pub header: Header,
    pub frame: u64,
    /// The robots the camera saw in the frame, as in their `pose` messages.
    pub poses: Vec<FramePose>,
}

/// One robot's pose in a [`PoseFrame`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct FramePose {
    pub robot: RobotId,
    pub x: f64,
    pub y: f64,
    pub theta: f64,
}

impl PoseFrame {
    /// The frame of a set of pose messages (the camera's one frame).
    pub fn of(header: Header, frame: u64, poses: &[Pose]) -> PoseFrame {
        PoseFrame {
            header,
            frame,
            poses: poses
                .iter()
                .map(|p| FramePose {
                    robot: p.robot,
                    x: p.x,
                    y: p.y,
                    theta: p.theta,
                })
                .collect(),
        }
    }
}

/// What the safety filter did to a step's command.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SafetyAction {
    /// No filter (`[safety] filter = false`; absent in older recordings).
    #[default]
    Off,
    /// Every barrier condition held (or no robot was within the sensing radius): the MPC's
    /// command went out unchanged, bit for bit.
    Clear,
    /// The command was changed as little as possible to keep the barrier conditions.
    Adjusted,
    /// No command keeps them all (the robot is boxed in), or, in real time, no recent frame of
    /// the robots around: it stops.
    Stopped,
}

/// A velocity command (controller -> bridge), valid until `valid_until`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Command {
    pub header: Header,
    pub robot: RobotId,
    /// Control step k the command was computed for.
    pub step: u64,
    /// Linear velocity v_a (m/s).
    pub v: f64,
    /// Angular velocity w_a (rad/s).
    pub w: f64,
    /// The bridge must not apply this command after this time.
    pub valid_until: Stamp,
    /// The sender's session: when its controller started (ns, its clock). Sequence numbers
    /// (`header.seq`) increase within a session; a bridge refuses a command that does not
    /// increase them, and one from an older session (absent in older recordings: 0).
    #[serde(default)]
    pub session: u64,
}

/// A Nash iterate (controller -> neighbours): the predicted trajectory of round q at step k.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Plan {
    pub header: Header,
    pub robot: RobotId,
    pub step: u64,
    /// Nash round q: 0 for the warm start (the previous plan shifted), then 1, 2, ...
    pub round: u32,
    /// Measured output y_e(k) = C_e phi_e(k) of the sender, for the DIE correction Y of (10).
    pub y_e: [f64; 3],
    /// The sender's output estimate y_hat(k) = C_e phi_hat(k).
    pub y_hat: [f64; 3],
    /// Predicted estimated error states phi_hat(k+l|k), l = 0..P.
    pub phi_hat: Vec<[f64; 3]>,
    /// Planned inputs u_e(k+l|k), l = 0..P-1.
    pub u_e: Vec<[f64; 2]>,
    /// The sender's ||u^q(k) - u^{q-1}(k)|| of Algorithm 1 step 6 for this round (0 in round 0
    /// and in a final plan).
    #[serde(default)]
    pub change: f64,
    /// The sender has stopped iterating at this step: this is its final plan, the one its
    /// neighbours use for every further round (see docs/src/guide/live-stack.md, "Nash iteration").
    #[serde(default)]
    pub done: bool,
}

/// How a controller chose its input at a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ControlMode {
    /// Terminal controller (15): the estimate was inside E_tcs.
    Terminal,
    /// The SOCP of (24) was solved.
    Mpc,
    /// The SOCP failed; a documented fallback input was used.
    Fallback,
    /// State feedback (the FB methods of Table I).
    Feedback,
}

/// Outcome of one solver call, as reported to others.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SolveStatus {
    Solved,
    AlmostSolved,
    Infeasible,
    Unbounded,
    MaxIterations,
    NumericalError,
    NotRun,
}

/// A controller's estimates and solver health at one step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ControllerState {
    pub header: Header,
    pub robot: RobotId,
    pub step: u64,
    /// Measured tracking error phi_e of (3).
    pub phi_e: [f64; 3],
    /// DIE estimate phi_hat.
    pub phi_hat: [f64; 3],
    /// Disturbance estimate f_hat.
    pub f_hat: f64,
    /// Applied u_e (before the inverse map).
    pub u_e: [f64; 2],
    /// Applied (v_a, w_a) after the inverse map and the actuator limits.
    pub v: f64,
    pub w: f64,
    pub mode: ControlMode,
    pub solver_status: SolveStatus,
    /// Time spent in the step's Nash rounds, the solves with their DIE corrections (seconds;
    /// measured by the driver, waits for neighbours excluded).
    pub solve_time: f64,
    /// The actuator limits |v_a| <= v_max, |w_a| <= w_max cut the command of step 7 (absent in
    /// older recordings: false).
    #[serde(default)]
    pub saturated: bool,
    pub nash_rounds: u32,
    /// What the safety filter did to the command (its `v`, `w` are the filtered ones).
    #[serde(default, skip_serializing_if = "is_off")]
    pub safety: SafetyAction,
    /// Fallbacks since start.
    pub fallbacks: u64,
    /// Neighbour plans replaced by an older one because they missed the step's deadline,
    /// since start (always 0 in lockstep and with the stepped clock).
    pub late_plans: u64,
}

fn is_off(a: &SafetyAction) -> bool {
    *a == SafetyAction::Off
}

/// Odometry and base sensors from a bridge.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Odom {
    pub header: Header,
    pub robot: RobotId,
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    pub v: f64,
    pub w: f64,
    /// Battery voltage (V).
    pub battery: f64,
    /// Bumper bits: 1 right, 2 centre, 4 left.
    pub bumpers: u8,
    /// Wheel-drop bits: 1 right, 2 left.
    pub wheel_drops: u8,
    /// Cliff bits: 1 right, 2 centre, 4 left.
    pub cliffs: u8,
}

/// Something a bridge did about its commands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum BridgeEventKind {
    /// A command beyond the limits was clamped (earlier bridges; kept so that their recordings
    /// decode).
    Clamped,
    /// A command beyond the robot's limits was refused.
    RejectedOutOfRange,
    /// A command with a non-finite field was refused.
    RejectedNotFinite,
    /// A command past its validity was refused.
    RejectedStale,
    /// A command that could not be decoded was refused.
    RejectedMalformed,
    /// No valid command within the timeout: the base was stopped.
    WatchdogStop,
    /// The bridge stopped the base on shutdown.
    ShutdownStop,
    /// The base link came up or went down.
    LinkUp,
    LinkDown,
    /// Armed: the base moves with valid commands.
    Armed,
    /// Disarmed: the base stopped and ignores commands.
    Disarmed,
    /// Arming refused (the e-stop is latched).
    ArmRefused,
    /// The e-stop was engaged: the base stopped and stays stopped.
    EstopStop,
    /// The e-stop was released (the base stays disarmed).
    EstopReleased,
    /// A command whose sequence number did not increase for its sender's session (a replay
    /// or a duplicate), or from an older session, was refused.
    RejectedReplay,
    /// A command valid further ahead than the bridge allows was refused.
    RejectedTooFarAhead,
    /// A fleet order was refused (role, replay, a body that disagrees with its key) or left
    /// the latch to engages it had not seen.
    OrderRefused,
    /// The latch could not be written to the state file (the base is stopped all the same).
    StateNotSaved,
}

/// A bridge event, with a human-readable detail.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct BridgeEvent {
    pub header: Header,
    pub robot: RobotId,
    pub kind: BridgeEventKind,
    pub detail: String,
}

/// One Nash round as a controller saw it: the neighbours' plans it was given and what it answered.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TraceRound {
    pub q: u32,
    pub neighbours: Vec<Plan>,
    pub plan: Plan,
    /// ||u^{q+1}(k) - u^q(k)|| of Algorithm 1 step 6.
    pub change: f64,
}

/// Everything that went into and came out of one controller step, so that a fresh controller fed
/// the same inputs can be checked against the recorded outputs (re-simulation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StepTrace {
    pub header: Header,
    pub robot: RobotId,
    pub step: u64,
    /// Input of the step: the stamp the step ran for.
    pub stamp: Stamp,
    /// Input of the step: the measured tracking error (3).
    pub y_e: [f64; 3],
    /// Input of the step: the delay compensation's lead, how far the error was predicted to
    /// move before the command acts (plans start from phi_hat + lead; zero without it).
    #[serde(default)]
    pub lead: [f64; 3],
    /// Input of the step: the pose-to-command latency (s) the lead was predicted over.
    #[serde(default)]
    pub latency: f64,
    /// The measured pose and the virtual robot's pose y_e was taken from (context for viewers;
    /// re-simulation uses `y_e`).
    pub pose: [f64; 3],
    pub reference: [f64; 3],
    /// Output: the warm-start plan published before the first round.
    pub warm_start: Plan,
    /// Inputs and outputs of each Nash round.
    pub rounds: Vec<TraceRound>,
    /// Output: the final plan, published with `done` when the robot stopped iterating.
    pub done: Plan,
    /// Neighbours whose plan missed this step's deadline and was replaced (live, real time).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub late: Vec<RobotId>,
    /// Outputs of the step.
    pub v: f64,
    pub w: f64,
    pub u_e: [f64; 2],
    pub state: ControllerState,
    /// Input of the step with the safety filter: the other robots' poses it filtered against
    /// (those of the camera's frame within its sensing radius).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub around: Vec<FramePose>,
}

/// Something a controller noticed about its own run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ControllerEventKind {
    /// The service is up and waiting for its first pose.
    Started,
    /// A neighbour's liveliness token went away: it is dropped from the iteration.
    NeighbourLost,
    /// A lost neighbour is back.
    NeighbourBack,
    /// A neighbour's plan missed the step's deadline and was replaced by its last one.
    LatePlan,
    /// The step's command went out after its deadline.
    LateStep,
    /// Frames that arrived while a step was running were skipped (real time: only the newest
    /// pose is used).
    SkippedFrames,
    /// Failsafe: no pose for more than the pose timeout (real time); the controller commands
    /// zero and goes critical.
    PoseTimeout,
    /// Poses are back after a pose timeout: the controller steps again.
    PosesBack,
    /// The service stopped (SIGINT / SIGTERM).
    Stopped,
    /// The first step of a controller started into a running fleet (after a crash): its
    /// estimator starts from the scenario, its neighbours' plans are the current ones.
    Rejoined,
    /// The safety filter found no command that keeps every barrier condition: the robot
    /// stops (the detail names the robots around it).
    SafetyStop,
    /// A command keeps every barrier condition again after a safety stop.
    SafetyResumed,
}

/// A controller event, with a human-readable detail.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ControllerEvent {
    pub header: Header,
    pub robot: RobotId,
    pub kind: ControllerEventKind,
    /// The step it happened at (the last step run, for `started`/`stopped`: 0 before any).
    pub step: u64,
    /// The neighbour concerned, if any (absent otherwise: the codec sends no nulls).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub neighbour: Option<RobotId>,
    pub detail: String,
}

/// What a fault injector did (see `interfaces::faults`).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// A message lost by a link rule.
    Lost,
    /// A message lost to a partition.
    Partitioned,
    Delayed,
    Duplicated,
    Reordered,
    PartitionStart,
    PartitionEnd,
    CameraDropoutStart,
    CameraDropoutEnd,
    /// A controller stops (killed) at the step.
    Crash,
    /// A crashed controller starts again.
    Restart,
    BaseLinkDown,
    BaseLinkUp,
}

/// A fault injected on purpose, at the robot it acts on: scheduled faults when they start and
/// end, message faults counted per step, stream, sending robot and kind.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct FaultEvent {
    pub header: Header,
    pub robot: RobotId,
    pub kind: FaultKind,
    pub step: u64,
    /// The stream of a message fault (`plan`, `pose`, `cmd`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stream: Option<String>,
    /// The sending robot of a message fault.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub from: Option<RobotId>,
    /// How many messages it concerns (1 for a scheduled fault).
    pub count: u32,
    pub detail: String,
}

impl FaultEvent {
    /// A scheduled fault (no stream, no sender, one occurrence).
    pub fn new(header: Header, robot: RobotId, kind: FaultKind, step: u64, detail: String) -> Self {
        FaultEvent {
            header,
            robot,
            kind,
            step,
            stream: None,
            from: None,
            count: 1,
            detail,
        }
    }

    /// The same as a message fault: `count` messages of `stream` (from robot `from`).
    pub fn of_messages(self, stream: &str, from: Option<RobotId>, count: u32) -> Self {
        FaultEvent {
            stream: Some(stream.to_owned()),
            from,
            count,
            ..self
        }
    }
}

/// Every message carries a [`Header`]; senders number each stream on its own (per-stream
/// sequence numbers, see `telemetry::LinkStats`).
pub trait HasHeader {
    fn header(&self) -> &Header;
    fn header_mut(&mut self) -> &mut Header;
}

macro_rules! has_header {
    ($($t:ty),*) => {
        $(impl HasHeader for $t {
            fn header(&self) -> &Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut Header {
                &mut self.header
            }
        })*
    };
}

has_header!(
    Pose,
    Command,
    Plan,
    ControllerState,
    Odom,
    BridgeEvent,
    StepTrace,
    ControllerEvent,
    FaultEvent,
    crate::telemetry::Heartbeat,
    crate::telemetry::Status,
    crate::telemetry::StateChange,
    crate::telemetry::ArmCommand,
    crate::telemetry::Estop,
    crate::telemetry::Start
);

/// What the camera localiser noticed about a robot in a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum CameraEventKind {
    /// The robot's tag is not in the frame (sent when it goes missing, not every frame).
    NotSeen,
    /// The robot's tag is back in the frame.
    Seen,
    /// The robot's tag is in the frame more than once: no pose.
    Duplicate,
    /// The tag maps to a quad that is not a square of its size: no pose.
    NotSquare,
    /// The pose jumped further than the robot can move: held back until it repeats.
    Jump,
}

/// A camera localiser event about one robot, on `<ns>/robot/<id>/camera/event`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CameraEvent {
    pub header: Header,
    pub robot: RobotId,
    pub kind: CameraEventKind,
    pub frame: u64,
    pub detail: String,
}

/// `foxglove.Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct FoxgloveTime {
    pub sec: u64,
    pub nsec: u32,
}

impl From<Stamp> for FoxgloveTime {
    fn from(s: Stamp) -> Self {
        FoxgloveTime {
            sec: s.0 / 1_000_000_000,
            nsec: (s.0 % 1_000_000_000) as u32,
        }
    }
}

/// A detected tag drawn over a camera image: corners in the image's own pixels (after its
/// downscale), in the detector's order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TagOutline {
    pub id: u32,
    /// The robot it belongs to (absent for floor tags and unknown ids).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot: Option<RobotId>,
    pub corners: [[f64; 2]; 4],
}

/// A downscaled camera frame with its detections, on `<ns>/camera/<id>/image`. Its
/// `timestamp`, `frame_id`, `format` and `data` (base64) are those of `foxglove.CompressedImage`,
/// the schema name the recorder gives it, so Foxglove shows it as it is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CameraImage {
    pub header: Header,
    pub timestamp: FoxgloveTime,
    pub frame_id: String,
    /// "png".
    pub format: String,
    /// The encoded image, base64 (the schema says so, as Foxglove needs for binary fields).
    #[schemars(extend("contentEncoding" = "base64"))]
    pub data: String,
    pub frame: u64,
    pub width: u32,
    pub height: u32,
    /// The camera frame's pixels per image pixel.
    pub downscale: u32,
    pub tags: Vec<TagOutline>,
}

impl CameraImage {
    /// `data` of encoded image bytes.
    pub fn encode_data(bytes: &[u8]) -> String {
        use base64::Engine as _;
        base64::engine::general_purpose::STANDARD.encode(bytes)
    }

    /// The encoded image bytes of `data`.
    pub fn image_bytes(&self) -> Result<Vec<u8>, String> {
        use base64::Engine as _;
        base64::engine::general_purpose::STANDARD
            .decode(&self.data)
            .map_err(|e| format!("camera image data is not base64: {e}"))
    }
}
