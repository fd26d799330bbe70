//! The live controller of one robot over Zenoh: the driver around [`RobotController`]. It runs
//! step k when its pose for camera frame k arrives, exchanges each Nash round's plan with its
//! neighbours (`<ns>/robot/<id>/plan`), and publishes `cmd` (valid for a few samples), `state`,
//! `trace` and `controller/event`. With the stepped clock it waits for every neighbour's plan;
//! in real time a step has a deadline after its frame's stamp, a late plan is replaced by the
//! neighbour's last one, and a neighbour whose liveliness token went away is dropped.

use crate::certified::Certified;
use crate::online::nash::PlanBook;
use crate::online::node::{RobotController, StepOutput};
use crate::online::safety::Filtered;
use crate::watch::{
    late_by, latency_after, step_deadline, Awaiting, Change, Delayed, Iteration, LateNotice,
    Neighbours, Next, PoseWatch,
};
use interfaces::clock::Clock;
use interfaces::codec;
use interfaces::config::{FaultStream, Method, Scenario};
use interfaces::faults::{Delivery, Injector, MessageId};
use interfaces::keys::{Keys, Stream};
use interfaces::msg::{
    Command, ControllerEvent, ControllerEventKind, FaultEvent, FaultKind, FramePose, HasHeader,
    Plan, Pose, PoseFrame, SafetyAction, StepTrace, TraceRound,
};
use interfaces::net::NetSettings;
use interfaces::telemetry::{counters, ComponentState, Telemetry};
use interfaces::{Component, Header, RobotId, Sender, Stamp};
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError};
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// How the service runs.
#[derive(Debug, Clone)]
pub struct ServiceConfig {
    pub robot: RobotId,
    pub method: Method,
    pub clock: Clock,
    pub keys: Keys,
    pub net: NetSettings,
    /// Real time: a step's deadline, as a fraction of Ts after its frame's stamp.
    pub deadline: f64,
    /// A command stays valid for this many samples after its frame's stamp.
    pub validity: f64,
    /// Stepped clock: how long to wait for a neighbour before treating its plan as late and
    /// saying so (a stepped run is only deterministic while nobody is late).
    pub stepped_timeout: Duration,
    /// Liveliness keys that must be visible before the first step (`--wait-for`).
    pub wait_for: Vec<String>,
    /// Real time: the failsafe holds zero after this many sampling periods without a pose.
    pub pose_timeout: f64,
}

/// Nanoseconds since the UNIX epoch: the real-time clock of the stack.
pub use interfaces::clock::system_stamp;

/// Why the service could not run.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error("robot {robot} is not in scenario `{scenario}`")]
    UnknownRobot { robot: RobotId, scenario: String },
    #[error("building robot {robot}'s controller: {source}")]
    Build {
        robot: RobotId,
        #[source]
        source: crate::online::mpc::MpcError,
    },
    #[error("Zenoh: {0}")]
    Zenoh(String),
}

fn open_session(net: &NetSettings) -> Result<zenoh::Session, ServiceError> {
    node::open(net).map_err(|e| ServiceError::Zenoh(e.to_string()))
}

enum Input {
    Pose(Vec<u8>),
    /// A plan, and the robot whose key it came on.
    Plan(RobotId, Vec<u8>),
    Alive(String, bool),
    /// The camera's frame of every robot's pose (safety filter).
    Frame(Vec<u8>),
}

/// Frames of poses kept for the safety filter (the newest).
const FRAMES_KEPT: usize = 8;
/// The oldest frame of poses the filter uses in real time, in frames before the step's.
const FRAME_AGE: u64 = 2;

/// The largest jump in frame number a pose may make (10^6 frames: 14 hours at 20 Hz).
const MAX_FRAME_JUMP: u64 = 1_000_000;

/// What the service counted, printed when it stops.
#[derive(Debug, Default, Clone, Serialize)]
pub struct Summary {
    pub steps: u64,
    pub late_plans: u64,
    /// Late plans by neighbour.
    pub late_by_neighbour: BTreeMap<u16, u64>,
    pub late_steps: u64,
    pub skipped_frames: u64,
    pub undecodable: u64,
    /// Poses and plans whose body disagrees with their key (another robot, another sender).
    pub mismatched: u64,
    /// Neighbour plans late with nothing to replace them (no earlier plan of that neighbour).
    pub missing_plans: u64,
    /// Pose timeouts (failsafe entries).
    pub pose_timeouts: u64,
    /// Poses of frames already stepped past (not used).
    pub stale_poses: u64,
    pub nash_rounds: u64,
    /// Steps whose Nash iteration ended early because another round would not have fitted
    /// before the deadline (real time, `online.adaptive_deadline`).
    pub rounds_cut: u64,
    /// The step of an injected crash (`[faults] crashes`): the service stopped there as if
    /// killed, without a goodbye.
    pub crashed: Option<u64>,
    /// Steps whose command the safety filter changed.
    pub filter_adjusted: u64,
    /// Steps at which the safety filter stopped the robot (no safe command).
    pub filter_stops: u64,
    /// Steps that ran with the safety filter but no recent frame of poses (real time): the
    /// robot was stopped.
    pub frameless_steps: u64,
}

/// The exit status of a controller stopped by an injected crash (EX_TEMPFAIL): `fleet up`
/// restarts it when the crash has a `restart_after`.
pub const CRASH_EXIT: u8 = 75;

struct Live<'a> {
    cfg: &'a ServiceConfig,
    ts: f64,
    rx: Receiver<Input>,
    stop: Arc<AtomicBool>,
    /// The neighbours and their controllers' liveliness.
    peers: Neighbours,
    book: PlanBook,
    /// Every liveliness token present.
    present: BTreeSet<String>,
    poses: VecDeque<Pose>,
    /// The camera's newest frames of every robot's pose, by frame (safety filter).
    frames: BTreeMap<u64, Vec<FramePose>>,
    /// A frame with more poses than the scenario has robots is refused (mismatched).
    max_poses: usize,
    /// The safety filter stopped the last step (its events say when that changes).
    safety_stopped: bool,
    last_frame: Option<u64>,
    session: &'a zenoh::Session,
    summary: Summary,
    last_step: u64,
    tel: Telemetry,
    started: Instant,
    /// The commands' session (`Command::session`): the system clock at start, so that a
    /// restarted controller's numbering is newer than the one before it.
    cmd_session: u64,
    /// The measured pose-to-command latency (s, a running average; real time).
    latency: Option<f64>,
    /// Algorithm 1's iteration of a step, with the adaptive deadline's estimates.
    iteration: Iteration,
    /// The pose-timeout failsafe.
    pose_watch: PoseWatch,
    /// The last second's steps: (end, solve time s, Nash rounds).
    recent: VecDeque<(Instant, f64, u32)>,
    fallbacks: u64,
    /// The scenario's `[faults]`, applied to what arrives (the injection layer of the live
    /// stack: real processes see the faults a lockstep run would).
    inj: Injector,
    /// Delayed messages and when they arrive.
    held: Delayed<Held>,
    /// Message faults since the last step's events: (stream, sender, kind) -> count.
    injected: BTreeMap<(FaultStream, Option<RobotId>, FaultKind), u32>,
    /// The late-plan events' throttle.
    late_notice: LateNotice,
}

/// A delayed message.
enum Held {
    Pose(Pose),
    Plan(Plan),
}

impl<'a> Live<'a> {
    fn new(
        cfg: &'a ServiceConfig,
        s: &Scenario,
        rx: Receiver<Input>,
        stop: Arc<AtomicBool>,
        neighbours: Vec<RobotId>,
        session: &'a zenoh::Session,
    ) -> Live<'a> {
        let ts = s.sampling_period.get();
        Live {
            cfg,
            ts,
            rx,
            stop,
            peers: Neighbours::new(neighbours),
            book: PlanBook::new(),
            present: BTreeSet::new(),
            poses: VecDeque::new(),
            frames: BTreeMap::new(),
            max_poses: s.n_robots(),
            safety_stopped: false,
            last_frame: None,
            session,
            summary: Summary::default(),
            last_step: 0,
            tel: Telemetry::new(
                Sender {
                    system: cfg.robot.0,
                    component: Component::Controller,
                },
                0.0,
            ),
            started: Instant::now(),
            cmd_session: system_stamp().0,
            latency: None,
            iteration: Iteration::default(),
            pose_watch: PoseWatch::new(
                Duration::from_secs_f64(cfg.pose_timeout * ts),
                Duration::from_secs_f64(ts),
            ),
            recent: VecDeque::new(),
            fallbacks: 0,
            inj: Injector::of(s),
            held: Delayed::default(),
            injected: BTreeMap::new(),
            late_notice: LateNotice::default(),
        }
    }

    fn header(&mut self, stamp: Stamp) -> Header {
        Header {
            stamp,
            seq: 0,
            sender: self.tel.sender(),
        }
    }

    /// Publishes a copy of `msg`, numbered per stream (the core numbers its own messages; the
    /// wire carries the service's per-stream sequence, for the receivers' link statistics).
    fn put<T: Serialize + HasHeader + Clone>(&mut self, stream: Stream, msg: &T) {
        let mut m = msg.clone();
        self.tel.number(stream, &mut m);
        self.send(stream, &m);
    }

    /// Publishes an already numbered message.
    fn send<T: Serialize>(&self, stream: Stream, msg: &T) {
        match codec::encode(msg) {
            Ok(bytes) => {
                let key = self.cfg.keys.sent_by(self.tel.sender(), stream);
                let _ = node::put_json(self.session, key, bytes);
            }
            Err(e) => tracing::info!("not sent on {}: {e}", stream.as_str()),
        }
    }

    fn now(&self) -> Stamp {
        match self.cfg.clock {
            Clock::Stepped => Stamp::of_step(self.last_step, self.ts),
            Clock::Realtime => system_stamp(),
        }
    }

    fn event(&mut self, kind: ControllerEventKind, neighbour: Option<RobotId>, detail: String) {
        tracing::info!("{kind:?}: {detail}");
        let stamp = self.now();
        let ev = ControllerEvent {
            header: self.header(stamp),
            robot: self.cfg.robot,
            kind,
            step: self.last_step,
            neighbour,
            detail,
        };
        self.put(Stream::ControllerEvent, &ev);
    }

    /// Moves the state machine; `announce` publishes a change of reason in the same state.
    fn set_state(&mut self, state: ComponentState, reason: String, announce: bool) {
        let stamp = self.now();
        if let Some(c) = self.tel.set(stamp, state, reason, announce) {
            self.send(Stream::StateChange, &c);
        }
    }

    /// Why the controller is active: tracking, with the neighbours it iterates without.
    fn active_reason(&self) -> String {
        let lost: Vec<String> = self.peers.lost().iter().map(|j| j.to_string()).collect();
        if lost.is_empty() {
            "tracking".into()
        } else {
            format!("tracking without robot(s) {} (lost)", lost.join(", "))
        }
    }

    /// Called from every wait of the loop (at least every 50 ms): the pose-timeout failsafe and
    /// the heartbeat. A loop stuck in a solve does neither, and its heartbeat stops.
    fn tick(&mut self) {
        if self.cfg.clock == Clock::Realtime {
            let f = self.pose_watch.tick(Instant::now());
            if f.enter {
                self.summary.pose_timeouts += 1;
                let camera = self.cfg.keys.liveliness(0, Component::CameraLocalizer);
                let why = if self.present.contains(&camera) {
                    "the camera-localizer is up"
                } else {
                    "the camera-localizer is gone"
                };
                let reason = format!(
                    "no pose for {} frames ({why}): holding zero",
                    self.cfg.pose_timeout
                );
                self.set_state(ComponentState::Critical, reason.clone(), false);
                self.event(ControllerEventKind::PoseTimeout, None, reason);
            }
            if f.hold_zero {
                self.hold_zero();
            }
        }
        self.beat();
    }

    /// The failsafe's command: zero, valid for the usual number of samples from now.
    fn hold_zero(&mut self) {
        let stamp = system_stamp();
        let cmd = Command {
            header: self.header(stamp),
            robot: self.cfg.robot,
            step: self.last_step,
            v: 0.0,
            w: 0.0,
            valid_until: Stamp(
                stamp
                    .0
                    .saturating_add(Stamp::from_secs(self.cfg.validity * self.ts).0),
            ),
            session: self.cmd_session,
        };
        self.put(Stream::Cmd, &cmd);
    }

    /// Heartbeat and status when due. Solve times and Nash rounds are over the last second.
    fn beat(&mut self) {
        // Called from every wait: the counters are gathered only when a beat is due.
        if !self.tel.is_due(self.started.elapsed().as_secs_f64()) {
            return;
        }
        let now = Instant::now();
        while self
            .recent
            .front()
            .is_some_and(|(t, _, _)| now.duration_since(*t) > Duration::from_secs(1))
        {
            self.recent.pop_front();
        }
        let mut solve: Vec<f64> = self.recent.iter().map(|r| r.1).collect();
        solve.sort_by(f64::total_cmp);
        let p50 = solve.get(solve.len() / 2).copied().unwrap_or(0.0);
        let max = solve.last().copied().unwrap_or(0.0);
        let rounds = if self.recent.is_empty() {
            0.0
        } else {
            self.recent.iter().map(|r| f64::from(r.2)).sum::<f64>() / self.recent.len() as f64
        };
        let lost = self.peers.lost().len() as f64;
        let s = self.summary.clone();
        let fallbacks = self.fallbacks as f64;
        let steps_last_second = self.recent.len() as f64;
        let latency_ms = self.latency.unwrap_or(0.0) * 1e3;
        let stamp = self.now();
        self.tel.note_wall_clock(system_stamp());
        let beat = self
            .tel
            .beat(self.started.elapsed().as_secs_f64(), stamp, || {
                counters([
                    ("steps", s.steps as f64),
                    ("steps_last_second", steps_last_second),
                    ("solve_ms_p50", p50 * 1e3),
                    ("solve_ms_max", max * 1e3),
                    ("nash_rounds_mean", rounds),
                    ("nash_rounds", s.nash_rounds as f64),
                    ("fallbacks", fallbacks),
                    ("late_plans", s.late_plans as f64),
                    ("missing_plans", s.missing_plans as f64),
                    ("late_steps", s.late_steps as f64),
                    ("lost_neighbours", lost),
                    ("pose_timeouts", s.pose_timeouts as f64),
                    ("stale_poses", s.stale_poses as f64),
                    ("skipped_frames", s.skipped_frames as f64),
                    ("undecodable", s.undecodable as f64),
                    ("mismatched", s.mismatched as f64),
                    ("rounds_cut", s.rounds_cut as f64),
                    ("filter_adjusted", s.filter_adjusted as f64),
                    ("filter_stops", s.filter_stops as f64),
                    ("latency_ms", latency_ms),
                ])
            });
        if let Some((hb, st)) = beat {
            self.send(Stream::Heartbeat, &hb);
            self.send(Stream::Status, &st);
        }
    }

    /// A pose of this robot, after the injection layer: a frame already stepped past is not
    /// used (late, repeated, or a restarted camera counting from 0 again).
    fn take_pose(&mut self, p: Pose) {
        if self.last_frame.is_some_and(|f| p.frame <= f)
            || self.poses.back().is_some_and(|q| p.frame <= q.frame)
        {
            self.summary.stale_poses += 1;
            return;
        }
        // A frame number far beyond the last one is not a camera's next frame (the virtual
        // robot would step there one sample at a time).
        let from = self.last_frame.unwrap_or(0);
        if p.frame.saturating_sub(from) > MAX_FRAME_JUMP {
            self.summary.undecodable += 1;
            return;
        }
        self.pose_watch.pose(Instant::now());
        self.poses.push_back(p);
    }

    /// What the `[faults]` table does to message `m` (None: nothing, take it as it is).
    fn inject(&mut self, m: MessageId, from: Option<RobotId>) -> Option<Delivery> {
        let d = self.inj.deliver(&m);
        if !d.faulted() {
            return None;
        }
        for kind in d.kinds() {
            *self.injected.entry((m.stream, from, kind)).or_default() += 1;
        }
        Some(d)
    }

    /// A message through the injection layer arrives after `delay` seconds (at once for 0).
    fn arrive(&mut self, delay: f64, h: Held) {
        if delay <= 0.0 {
            self.release(h);
        } else {
            self.held
                .hold(Instant::now() + Duration::from_secs_f64(delay), h);
        }
    }

    fn release(&mut self, h: Held) {
        match h {
            Held::Pose(p) => self.take_pose(p),
            Held::Plan(p) => {
                self.book.insert(p);
            }
        }
    }

    /// Delayed messages whose time has come.
    fn release_due(&mut self) {
        for h in self.held.due(Instant::now()) {
            self.release(h);
        }
    }

    /// A scheduled fault of this robot at step k, on its `fault/event`.
    fn fault(&mut self, kind: FaultKind, k: u64, detail: String) {
        let stamp = self.now();
        let ev = FaultEvent::new(self.header(stamp), self.cfg.robot, kind, k, detail);
        self.put(Stream::Fault, &ev);
    }

    /// The step's injected faults as events on this robot's `fault/event`: the scheduled ones
    /// that concern the controller here (its partitions; crash and restart are said where they
    /// happen) between the last step and k,
    /// and the message faults counted since the last step.
    fn fault_events(&mut self, after: Option<u64>, k: u64) {
        if self.inj.is_empty() {
            return;
        }
        let stamp = self.now();
        // A controller started into a running fleet announces only what happens from its first
        // step on.
        let lo = after.map_or(k, |a| a.saturating_add(1));
        let mine: Vec<_> = self
            .inj
            .scheduled_in(lo, k)
            .into_iter()
            .filter(|f| {
                f.robot == self.cfg.robot
                    && matches!(f.kind, FaultKind::PartitionStart | FaultKind::PartitionEnd)
            })
            .collect();
        for f in mine {
            self.fault(f.kind, f.step, f.detail);
        }
        for ((stream, from, kind), count) in std::mem::take(&mut self.injected) {
            let src = from.map_or(String::new(), |f| format!(" from robot {f}"));
            let detail = format!(
                "{count} {} message(s){src} {kind:?} before step {k}",
                stream.as_str()
            );
            let ev = FaultEvent::new(self.header(stamp), self.cfg.robot, kind, k, detail)
                .of_messages(stream.as_str(), from, count);
            self.put(Stream::Fault, &ev);
        }
    }

    fn absorb(&mut self, input: Input) {
        match input {
            // A pose counts only from the camera, for this robot (its key says so, and only
            // the camera may publish it): a body that disagrees is counted as mismatched.
            Input::Pose(bytes) => match codec::decode::<Pose>(&bytes) {
                Ok(p)
                    if p.robot == self.cfg.robot
                        && Some(p.header.sender) == Stream::Pose.sender_of(self.cfg.robot) =>
                {
                    self.tel.links.observe(&p.header, Stream::Pose);
                    let m = MessageId::pose(self.cfg.robot, p.frame);
                    if let Some(d) = self.inject(m, None) {
                        for delay in d.copies {
                            self.arrive(delay, Held::Pose(p.clone()));
                        }
                    } else {
                        self.take_pose(p);
                    }
                }
                Ok(_) => self.summary.mismatched += 1,
                Err(_) => self.summary.undecodable += 1,
            },
            // A frame counts only from the camera (its key is the camera's alone).
            Input::Frame(bytes) => match codec::decode::<PoseFrame>(&bytes) {
                Ok(f)
                    if Some(f.header.sender) == Stream::Poses.sender_of(RobotId(0))
                        && f.poses.len() <= self.max_poses =>
                {
                    self.frames.insert(f.frame, f.poses);
                    while self.frames.len() > FRAMES_KEPT {
                        self.frames.pop_first();
                    }
                }
                Ok(_) => self.summary.mismatched += 1,
                Err(_) => self.summary.undecodable += 1,
            },
            // A plan counts only on its sender's own key.
            Input::Plan(from, bytes) => match codec::decode::<Plan>(&bytes) {
                Ok(p)
                    if p.robot == from
                        && self.peers.contains(p.robot)
                        && Some(p.header.sender) == Stream::Plan.sender_of(from) =>
                {
                    self.tel.links.observe(&p.header, Stream::Plan);
                    let m = MessageId::plan(p.robot, self.cfg.robot, p.step, p.round, p.done);
                    if let Some(d) = self.inject(m, Some(p.robot)) {
                        for delay in d.copies {
                            self.arrive(delay, Held::Plan(p.clone()));
                        }
                    } else {
                        // Filed once: a duplicate (step, round, final mark) is refused.
                        self.book.insert(p);
                    }
                }
                Ok(_) => self.summary.mismatched += 1,
                Err(_) => self.summary.undecodable += 1,
            },
            Input::Alive(key, up) => {
                if up {
                    self.present.insert(key.clone());
                } else {
                    self.present.remove(&key);
                }
                let Some((system, "controller")) = self.cfg.keys.parse_liveliness(&key) else {
                    return;
                };
                match self.peers.token(RobotId(system), up) {
                    Some(Change::Lost(id)) => self.event(
                        ControllerEventKind::NeighbourLost,
                        Some(id),
                        format!("robot {id}'s controller is gone: dropped from the iteration"),
                    ),
                    Some(Change::Back(id)) => self.event(
                        ControllerEventKind::NeighbourBack,
                        Some(id),
                        format!("robot {id}'s controller is back"),
                    ),
                    None => return,
                }
                // A named transition of the active state (the iteration goes on without it).
                if self.tel.state().0 == ComponentState::Active {
                    let reason = self.active_reason();
                    self.set_state(ComponentState::Active, reason, true);
                }
            }
        }
    }

    /// The safety filter's frame for step k: with the stepped clock this frame's (the camera
    /// sends it with the poses, so it is waited for, as lockstep has it); in real time the
    /// newest not older than FRAME_AGE frames and not ahead of this one (Some(None): none, the
    /// robot is to stop). None when a stop was requested while waiting.
    fn frame_for(&mut self, k: u64) -> Option<Option<Vec<FramePose>>> {
        if self.cfg.clock == Clock::Stepped {
            let far = Instant::now() + Duration::from_secs(3600);
            if !self.wait_until(far, |l| l.frames.contains_key(&k)) {
                tracing::info!("stopped while waiting for the camera's frame of poses {k}");
                return None;
            }
            return Some(self.frames.get(&k).cloned());
        }
        Some(
            self.frames
                .range(k.saturating_sub(FRAME_AGE)..=k)
                .next_back()
                .map(|(_, f)| f.clone()),
        )
    }

    /// Counts what the safety filter did at step k, and says when it stops or resumes.
    fn note_safety(&mut self, k: u64, f: &Filtered) {
        match f.action {
            SafetyAction::Adjusted => self.summary.filter_adjusted += 1,
            SafetyAction::Stopped => self.summary.filter_stops += 1,
            _ => {}
        }
        let stopped = f.action == SafetyAction::Stopped;
        if stopped == self.safety_stopped {
            return;
        }
        self.safety_stopped = stopped;
        let blind = stopped && f.around.is_empty() && f.nearest.is_none();
        let (kind, what) = if blind {
            (
                ControllerEventKind::SafetyStop,
                "no recent frame of the robots' poses for the safety filter: stopping",
            )
        } else if stopped {
            (
                ControllerEventKind::SafetyStop,
                "no command keeps every barrier condition: stopping",
            )
        } else {
            (
                ControllerEventKind::SafetyResumed,
                "a command keeps every barrier condition again",
            )
        };
        let nearest = f.nearest.map_or("no robot".to_owned(), |(j, sep)| {
            format!("robot {j} nearest, bodies {sep:.3} m apart")
        });
        let ids: Vec<u16> = f.around.iter().map(|p| p.robot.0).collect();
        self.event(
            kind,
            f.nearest.map(|n| n.0),
            format!("step {k}: {what} (robots around: {ids:?}; {nearest})"),
        );
    }

    /// Takes inputs until `done(self)` holds (true), the deadline passes or a stop is requested
    /// (false).
    fn wait_until(&mut self, deadline: Instant, done: impl Fn(&Self) -> bool) -> bool {
        loop {
            while let Ok(i) = self.rx.try_recv() {
                self.absorb(i);
            }
            self.release_due();
            self.tick();
            if done(self) {
                return true;
            }
            if self.stop.load(Ordering::Relaxed) {
                return false;
            }
            let now = Instant::now();
            if now >= deadline {
                return false;
            }
            let mut slice = (deadline - now).min(Duration::from_millis(50));
            if let Some(t) = self.held.next() {
                slice = slice.min(t.saturating_duration_since(now));
            }
            match self.rx.recv_timeout(slice) {
                Ok(i) => self.absorb(i),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => return false,
            }
        }
    }

    /// Neighbours whose plans a step waits for: all of them with the stepped clock; in real time
    /// those whose liveliness token is present.
    fn awaited(&self) -> Vec<RobotId> {
        self.peers.awaited(self.cfg.clock)
    }

    /// The next pose: the oldest waiting with the stepped clock, the newest in real time (the
    /// ones it replaces are counted as skipped).
    fn next_pose(&mut self) -> Option<Pose> {
        let far = Instant::now() + Duration::from_secs(3600);
        if !self.wait_until(far, |l| !l.poses.is_empty()) {
            return None;
        }
        match self.cfg.clock {
            Clock::Stepped => self.poses.pop_front(),
            Clock::Realtime => {
                let skipped = self.poses.len() as u64 - 1;
                let p = self.poses.pop_back();
                self.poses.clear();
                if skipped > 0 {
                    self.summary.skipped_frames += skipped;
                    self.event(
                        ControllerEventKind::SkippedFrames,
                        None,
                        format!(
                            "{skipped} frame(s) arrived during the last step; using the newest"
                        ),
                    );
                }
                p
            }
        }
    }

    /// The step's deadline ([`step_deadline`]).
    fn deadline_of(&self, stamp: Stamp) -> Instant {
        let c = self.cfg;
        let now = Instant::now();
        step_deadline(
            c.clock,
            stamp,
            c.deadline,
            self.ts,
            c.stepped_timeout,
            now,
            system_stamp(),
        )
    }

    /// A step's start on the pose of frame k: an injected crash due (true: the service stops
    /// as if killed, no goodbye; the token goes with the session), the rejoin of a restarted
    /// controller, the faults since the last step, the failsafe's end, the active state.
    fn begin(&mut self, s: &Scenario, first: u64, k: u64) -> bool {
        let me = self.cfg.robot;
        let crash = s.faults.crashes.iter();
        if let Some(c) = crash
            .clone()
            .find(|c| c.robot == me && first < c.at_step && k >= c.at_step)
        {
            let detail = format!(
                "robot {me}'s controller crashes at step {} (injected){}",
                c.at_step,
                c.restart_after
                    .map_or(String::new(), |r| format!(": restart after {r} steps"))
            );
            tracing::info!("{detail}");
            self.fault(FaultKind::Crash, k, detail);
            self.summary.crashed = Some(k);
            return true;
        }
        if self.summary.steps == 0 && k > 0 {
            // Started into a running fleet (a restart): nothing of the old process is kept.
            let restart = crash
                .clone()
                .any(|c| c.robot == me && c.restart_step().is_some_and(|r| r <= k));
            let detail = format!(
                "joined at step {k}: estimator from the scenario's estimator_start, neighbours' current plans"
            );
            if restart {
                self.fault(FaultKind::Restart, k, detail.clone());
            }
            self.event(ControllerEventKind::Rejoined, None, detail);
        }
        self.fault_events(self.last_frame, k);
        if self.pose_watch.stepped() {
            self.event(
                ControllerEventKind::PosesBack,
                None,
                format!("pose of frame {k} arrived: stepping again"),
            );
        }
        if self.tel.state().0 != ComponentState::Active {
            let reason = self.active_reason();
            self.set_state(ComponentState::Active, reason, false);
        }
        self.last_frame = Some(k);
        self.last_step = k;
        self.book.prune(k);
        false
    }

    /// Algorithm 1's iteration of step k over the network, driven as [`Iteration`] says: the
    /// waits take inputs, round q solves on the neighbours' plans that came (late ones
    /// replaced, [`PlanBook::round_inputs`]), the decision on their answers
    /// ([`PlanBook::decision_inputs`]).
    fn iterate(
        &mut self,
        core: &mut RobotController,
        k: u64,
        deadline: Instant,
        adaptive: bool,
    ) -> Iterated {
        let mut it = Iterated::default();
        let mut change = 0.0;
        let mut next = self
            .iteration
            .begin(core.q_max(), deadline, adaptive, Instant::now());
        loop {
            next = match next {
                Next::Wait { what, until } => {
                    let ready = self.wait_until(until, |l| {
                        l.awaited().iter().all(|&j| match what {
                            Awaiting::Round(q) => l.book.input_for_round(j, k, q).is_some(),
                            Awaiting::Decision(q) => l.book.for_decision(j, k, q).is_some(),
                        })
                    });
                    self.iteration.waited(ready, Instant::now())
                }
                Next::Solve(q) => {
                    let g = self
                        .book
                        .round_inputs(self.peers.ids(), &self.awaited(), k, q);
                    self.summary.missing_plans += g.missing;
                    it.late.extend(g.late);
                    let t0 = Instant::now();
                    let r = core.nash_round(q, &g.plans);
                    it.solve_time += t0.elapsed().as_secs_f64();
                    self.put(Stream::Plan, &r.plan);
                    change = r.change;
                    it.rounds.push(TraceRound {
                        q,
                        neighbours: g.plans,
                        plan: r.plan,
                        change: r.change,
                    });
                    self.iteration.solved(t0, Instant::now())
                }
                Next::Decide(q) => {
                    let d = self
                        .book
                        .decision_inputs(self.peers.ids(), &self.awaited(), k, q);
                    it.late.extend(d.late);
                    let stops = core.stops_after(q, change, &d.plans);
                    self.iteration.decided(stops, Instant::now())
                }
                Next::Done => break,
            };
        }
        self.summary.rounds_cut = self.iteration.rounds_cut;
        it.late.sort();
        it.late.dedup();
        it
    }

    /// Counts the step's late neighbours, with an event for each (at most one per neighbour
    /// and second, [`LateNotice`]).
    fn count_late(&mut self, core: &mut RobotController, k: u64, late: &[RobotId]) {
        if late.is_empty() {
            return;
        }
        core.count_late_plans(late.len() as u64);
        self.summary.late_plans += late.len() as u64;
        for &j in late {
            *self.summary.late_by_neighbour.entry(j.0).or_default() += 1;
            if self.late_notice.tell(j, Instant::now()) {
                self.event(
                    ControllerEventKind::LatePlan,
                    Some(j),
                    format!(
                        "robot {j}'s plan of step {k} missed the deadline: its last plan is used"
                    ),
                );
            }
        }
    }

    /// The step's output after its iteration: through the safety filter among the robots
    /// around when it has one (None: stopped while waiting for the frame).
    fn finish(
        &mut self,
        core: &mut RobotController,
        k: u64,
        measured: [f64; 3],
        solve_time: f64,
    ) -> Option<StepOutput> {
        if !core.has_safety_filter() {
            return Some(core.finish_step(solve_time));
        }
        let out = match self.frame_for(k)? {
            Some(f) => core.finish_step_among(solve_time, Some((measured, &f))),
            None => {
                self.summary.frameless_steps += 1;
                core.finish_step_blind(solve_time)
            }
        };
        if let Some(f) = &out.safety {
            self.note_safety(k, f);
        }
        Some(out)
    }

    /// The step's command, valid for `validity` samples after its frame's stamp; in real time
    /// the pose-to-command latency it had, for the next step's prediction.
    fn command(&mut self, k: u64, stamp: Stamp, out: &StepOutput) {
        let cmd = Command {
            header: self.header(stamp),
            robot: self.cfg.robot,
            step: k,
            v: out.v,
            w: out.w,
            valid_until: Stamp(
                stamp
                    .0
                    .saturating_add(Stamp::from_secs(self.cfg.validity * self.ts).0),
            ),
            session: self.cmd_session,
        };
        self.put(Stream::Cmd, &cmd);
        if self.cfg.clock == Clock::Realtime {
            self.latency = latency_after(self.latency, stamp, system_stamp());
        }
    }

    /// The step's state and trace out, its counts, and a late-step event when the command
    /// went out after the deadline (real time).
    fn close_step(&mut self, trace: StepTrace, out: &StepOutput, deadline: Instant) {
        self.put(Stream::State, &out.state);
        self.put(Stream::Trace, &trace);
        self.summary.steps += 1;
        self.summary.nash_rounds += u64::from(out.state.nash_rounds);
        self.fallbacks = out.state.fallbacks;
        self.recent
            .push_back((Instant::now(), out.state.solve_time, out.state.nash_rounds));
        self.tick();
        if self.cfg.clock != Clock::Realtime {
            return;
        }
        if let Some(by) = late_by(deadline, Instant::now()) {
            self.summary.late_steps += 1;
            self.event(
                ControllerEventKind::LateStep,
                None,
                format!(
                    "step {}'s command went out {:.1} ms after its deadline",
                    trace.step,
                    by.as_secs_f64() * 1e3
                ),
            );
        }
    }

    /// The goodbye: the stopped event and the power-off state.
    fn stopped(&mut self) {
        let s = &self.summary;
        let detail = format!(
            "after {} steps ({} late plans, {} late steps, {} skipped frames)",
            s.steps, s.late_plans, s.late_steps, s.skipped_frames
        );
        self.event(ControllerEventKind::Stopped, None, detail);
        self.set_state(ComponentState::Poweroff, "stopping".into(), false);
        self.beat();
    }
}

/// What one step's Nash iteration gave.
#[derive(Default)]
struct Iterated {
    rounds: Vec<TraceRound>,
    /// Neighbours late for a round or a decision, each once.
    late: Vec<RobotId>,
    /// Time in the solves (s), the waits for neighbours excluded.
    solve_time: f64,
}

/// The controller's inputs, into `tx`: its own pose, the camera's frames of every pose (when it
/// filters), each neighbour's plans on that neighbour's key, and every liveliness token (with
/// those already there).
fn subscribe(
    session: &zenoh::Session,
    cfg: &ServiceConfig,
    neighbours: &[RobotId],
    frames: bool,
    tx: std::sync::mpsc::Sender<Input>,
) -> Result<Vec<zenoh::pubsub::Subscriber<()>>, ServiceError> {
    let z = |e: node::NodeError| ServiceError::Zenoh(e.to_string());
    let mut subs = vec![node::subscribe_into(
        session,
        &cfg.keys.robot(cfg.robot, Stream::Pose),
        tx.clone(),
        |_, b| Some(Input::Pose(b)),
    )
    .map_err(z)?];
    // The safety filter needs the robots around, from the camera's frames.
    if frames {
        subs.push(
            node::subscribe_into(
                session,
                &cfg.keys.robot(RobotId(0), Stream::Poses),
                tx.clone(),
                |_, b| Some(Input::Frame(b)),
            )
            .map_err(z)?,
        );
    }
    for &j in neighbours {
        subs.push(
            node::subscribe_into(
                session,
                &cfg.keys.robot(j, Stream::Plan),
                tx.clone(),
                move |_, b| Some(Input::Plan(j, b)),
            )
            .map_err(z)?,
        );
    }
    subs.push(
        node::liveliness_into(session, &cfg.keys.liveliness_all(), tx, |k, up| {
            Some(Input::Alive(k.to_owned(), up))
        })
        .map_err(z)?,
    );
    Ok(subs)
}

/// Runs robot `cfg.robot`'s controller until `stop` is set.
pub fn run(
    cfg: &ServiceConfig,
    s: &Scenario,
    d: &Certified,
    stop: Arc<AtomicBool>,
) -> Result<Summary, ServiceError> {
    let index = s
        .index_of(cfg.robot)
        .ok_or_else(|| ServiceError::UnknownRobot {
            robot: cfg.robot,
            scenario: s.name.clone(),
        })?;
    let mut core =
        RobotController::new(s, d, cfg.method, index).map_err(|source| ServiceError::Build {
            robot: cfg.robot,
            source,
        })?;
    let neighbours: Vec<RobotId> = core.neighbours().iter().map(|n| n.id).collect();
    let session = open_session(&cfg.net)?;
    let z = |e: node::NodeError| ServiceError::Zenoh(e.to_string());
    let (tx, rx) = channel::<Input>();
    let subs = subscribe(&session, cfg, &neighbours, core.has_safety_filter(), tx)?;
    let token = node::token(
        &session,
        &cfg.keys.liveliness(cfg.robot.0, Component::Controller),
    )
    .map_err(z)?;
    let mut live = Live::new(cfg, s, rx, stop, neighbours.clone(), &session);
    live.beat();
    live.event(
        ControllerEventKind::Started,
        None,
        format!(
            "{} for robot {} of `{}`, {} clock, neighbours {:?}",
            cfg.method.name(),
            cfg.robot,
            s.name,
            cfg.clock,
            neighbours.iter().map(|n| n.0).collect::<Vec<_>>()
        ),
    );
    // The components this one publishes to must see its messages from the first step on; the
    // readiness token says that they do.
    if !cfg.wait_for.is_empty() {
        let far = Instant::now() + Duration::from_secs(3600);
        let wanted = cfg.wait_for.clone();
        if !live.wait_until(far, |l| wanted.iter().all(|k| l.present.contains(k))) {
            return Ok(live.summary.clone());
        }
    }
    let ready = node::token(
        &session,
        &cfg.keys.ready(cfg.robot.0, Component::Controller),
    )
    .map_err(z)?;
    live.set_state(
        ComponentState::Standby,
        "waiting for the first pose".into(),
        false,
    );
    let adaptive = cfg.clock == Clock::Realtime && s.online.adaptive_deadline;
    let mut first_frame: Option<u64> = None;
    while let Some(pose) = live.next_pose() {
        let k = pose.frame;
        if live.begin(s, *first_frame.get_or_insert(k), k) {
            return Ok(live.summary.clone());
        }
        let stamp = match cfg.clock {
            Clock::Stepped => Stamp::of_step(k, live.ts),
            Clock::Realtime => pose.header.stamp,
        };
        let deadline = live.deadline_of(stamp);
        let measured = [pose.x, pose.y, pose.theta];
        // Delay compensation (real time): the command acts the measured pose-to-command
        // latency plus the actuation delay after the frame was captured.
        let ahead = match (cfg.clock, s.online.delay_compensation) {
            (Clock::Realtime, true) => live.latency.unwrap_or(0.0) + s.online.actuation_delay.get(),
            _ => 0.0,
        };
        let (y_e, warm_start) = core.begin_step_ahead(k, stamp, measured, ahead);
        let reference = core.reference_at(k);
        live.put(Stream::Plan, &warm_start);
        let it = live.iterate(&mut core, k, deadline, adaptive);
        live.count_late(&mut core, k, &it.late);
        let done = core.final_plan();
        live.put(Stream::Plan, &done);
        let Some(out) = live.finish(&mut core, k, measured, it.solve_time) else {
            break;
        };
        live.command(k, stamp, &out);
        let trace = StepTrace {
            header: out.state.header,
            robot: cfg.robot,
            step: k,
            stamp,
            y_e,
            lead: core.lead().0,
            latency: core.lead().1,
            pose: measured,
            reference,
            warm_start,
            rounds: it.rounds,
            done,
            late: it.late,
            v: out.v,
            w: out.w,
            u_e: out.u_e,
            state: out.state.clone(),
            around: out
                .safety
                .as_ref()
                .map(|f| f.around.clone())
                .unwrap_or_default(),
        };
        live.close_step(trace, &out, deadline);
    }
    live.stopped();
    let summary = live.summary.clone();
    drop(live);
    drop(subs);
    let _ = ready.undeclare().wait();
    let _ = token.undeclare().wait();
    let _ = session.close().wait();
    Ok(summary)
}
