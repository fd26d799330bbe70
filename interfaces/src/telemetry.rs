//! Telemetry, MAVLink-style: every component's heartbeat and status, the sequence numbers that
//! make link statistics possible (one counter per sender and stream), and the receiver's count
//! of lost, reordered and duplicated messages. Sans-IO: time comes in as seconds.

use crate::ids::{Component, Header, Sender};
use crate::keys::Stream;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// A component's state, in MAVLink's terms (MAV_STATE).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum ComponentState {
    /// Starting up: not yet connected to what it needs.
    Boot,
    /// Ready, not acting (a disarmed base; a controller waiting for its first pose).
    Standby,
    /// Doing its work.
    Active,
    /// A failsafe holds it (no poses, no commands): safe, not working.
    Critical,
    /// The e-stop is latched.
    Emergency,
    /// Shutting down.
    Poweroff,
}

impl ComponentState {
    /// The state's name, as the JSON writes it.
    pub fn as_str(self) -> &'static str {
        match self {
            ComponentState::Boot => "boot",
            ComponentState::Standby => "standby",
            ComponentState::Active => "active",
            ComponentState::Critical => "critical",
            ComponentState::Emergency => "emergency",
            ComponentState::Poweroff => "poweroff",
        }
    }

    /// MAVLink's MAV_STATE value.
    pub fn mav_state(self) -> u8 {
        match self {
            ComponentState::Boot => 1,
            ComponentState::Standby => 3,
            ComponentState::Active => 4,
            ComponentState::Critical => 5,
            ComponentState::Emergency => 6,
            ComponentState::Poweroff => 7,
        }
    }
}

/// 1 Hz from the loop that does the component's work: a stalled loop stops beating.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Heartbeat {
    pub header: Header,
    pub state: ComponentState,
    /// Why it is in this state, in words.
    pub reason: String,
    /// Whether the component may move a robot (bases: armed; others: false).
    pub armed: bool,
    /// Seconds since the component started.
    pub uptime: f64,
    pub version: String,
    /// The sender's system clock when it sent this heartbeat, where its stamps are simulated
    /// time (the stepped clock): `fleet doctor` reads the clock offsets between hosts from it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sent: Option<crate::ids::Stamp>,
    /// A bridge's e-stop latch: the engages that hold it (empty when released). A release
    /// names the ones it has seen here, and undoes those only.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub latched_by: Vec<crate::orders::LatchRef>,
}

impl Heartbeat {
    /// `sender`'s heartbeat in `state`, stamped 0, number 0, disarmed, no reason, latch or
    /// version (a sample for tools and tests; a component's come from [`Telemetry::beat`]).
    pub fn new(sender: Sender, state: ComponentState) -> Heartbeat {
        Heartbeat {
            header: Header {
                stamp: crate::ids::Stamp(0),
                seq: 0,
                sender,
            },
            state,
            reason: String::new(),
            armed: false,
            uptime: 0.0,
            version: String::new(),
            sent: None,
            latched_by: Vec::new(),
        }
    }
}

/// Messages one receiver got from one sender on one stream.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LinkStat {
    pub system: u16,
    pub component: String,
    pub stream: String,
    pub received: u64,
    /// Sequence numbers skipped (never seen since).
    pub lost: u64,
    /// Messages older than one already received.
    pub reordered: u64,
    pub duplicates: u64,
    /// Jumps beyond the reorder window (a restarted sender, a wild number): counted afresh.
    #[serde(default)]
    pub resyncs: u64,
}

/// 1 Hz: a component's counters (named per component, see the book, docs/) and what it receives.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Status {
    pub header: Header,
    pub counters: BTreeMap<String, f64>,
    pub links: Vec<LinkStat>,
}

/// An event of a component's state machine: a failsafe or a command (arm, e-stop).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StateChange {
    pub header: Header,
    pub from: ComponentState,
    pub to: ComponentState,
    pub reason: String,
}

/// Arm or disarm bases (`<ns>/fleet/order/<issuer>/arm` or `disarm`): one robot, or all of
/// them. `armed` must agree with the key's kind.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ArmCommand {
    pub header: Header,
    /// The robot, or every robot when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot: Option<crate::ids::RobotId>,
    pub armed: bool,
}

/// Engage (latched at every bridge) or release the fleet's e-stop
/// (`<ns>/fleet/order/<issuer>/engage` or `release`); `engaged` must agree with the key's kind.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Estop {
    pub header: Header,
    pub engaged: bool,
    /// A release: the engages it undoes (seen in the bridges' heartbeats). A bridge latched by
    /// an engage not named here stays latched.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub releases: Vec<crate::orders::LatchRef>,
}

/// The start signal of a run (`<ns>/fleet/order/<issuer>/start`): the camera's first frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Start {
    pub header: Header,
}

/// Per-stream sequence numbers of one sender: each stream counts from 1.
#[derive(Debug, Clone, Default)]
pub struct Sequences {
    next: BTreeMap<&'static str, u64>,
}

impl Sequences {
    pub fn next(&mut self, stream: Stream) -> u64 {
        let n = self.next.entry(stream.as_str()).or_insert(0);
        *n += 1;
        *n
    }
}

#[derive(Debug, Clone, Default)]
struct Counter {
    stat: LinkStat,
    /// Highest sequence number seen, and the ones below it still missing.
    high: u64,
    missing: std::collections::BTreeSet<u64>,
    /// Gaps no longer tracked (before a restart, or beyond the reorder window).
    lost_for_good: u64,
}

/// A receiver's link statistics, per (sender, stream), from the per-stream sequence numbers.
#[derive(Debug, Clone, Default)]
pub struct LinkStats {
    links: BTreeMap<(u16, &'static str, String), Counter>,
}

/// Gaps further back than this are counted lost for good (bounds the memory of a lossy link).
const REORDER_WINDOW: u64 = 1024;

impl LinkStats {
    /// Counts one message of `stream` from the sender in `h`. A sender that restarts (its
    /// sequence drops back to 1) starts a new count.
    pub fn observe(&mut self, h: &Header, stream: Stream) {
        self.observe_named(h, stream.as_str());
    }

    /// Counts one message of a named stream: a receiver of several robots' keys (the recorder)
    /// names each key's stream apart (`2/pose`), since a sender numbers each key on its own.
    pub fn observe_named(&mut self, h: &Header, stream: &str) {
        let key = (
            h.sender.system,
            h.sender.component.as_str(),
            stream.to_owned(),
        );
        let c = self.links.entry(key).or_insert_with(|| Counter {
            stat: LinkStat {
                system: h.sender.system,
                component: h.sender.component.as_str().to_owned(),
                stream: stream.to_owned(),
                ..LinkStat::default()
            },
            ..Counter::default()
        });
        let s = h.seq;
        c.stat.received += 1;
        // A jump beyond the reorder window, either way, is not loss but a new count: the sender
        // restarted (its first messages may have gone before the routes were up), or a wild
        // number came in. Its open gaps stay lost.
        let resync = c.high == 0
            || (s == 1 && c.high > 1)
            || s > c.high.saturating_add(REORDER_WINDOW)
            || s.saturating_add(REORDER_WINDOW) < c.high;
        if resync {
            c.lost_for_good = c.lost_for_good.saturating_add(c.missing.len() as u64);
            c.missing.clear();
            c.high = s;
            if c.stat.received > 1 {
                c.stat.resyncs += 1;
            }
            return;
        }
        if s > c.high {
            for m in c.high + 1..s {
                c.missing.insert(m);
            }
            c.high = s;
            while c.missing.len() as u64 > REORDER_WINDOW {
                c.missing.pop_first();
                c.lost_for_good = c.lost_for_good.saturating_add(1);
            }
        } else if c.missing.remove(&s) {
            c.stat.reordered += 1;
        } else {
            c.stat.duplicates += 1;
        }
    }

    /// The statistics so far. A gap counts as lost once a later message arrived.
    pub fn snapshot(&self) -> Vec<LinkStat> {
        self.links
            .values()
            .map(|c| LinkStat {
                lost: c.lost_for_good.saturating_add(c.missing.len() as u64),
                ..c.stat.clone()
            })
            .collect()
    }
}

/// When the next heartbeat is due (period 1 s), and whether a state change forces one now.
#[derive(Debug, Clone)]
pub struct BeatClock {
    period: f64,
    last: Option<f64>,
}

impl Default for BeatClock {
    fn default() -> Self {
        BeatClock {
            period: 1.0,
            last: None,
        }
    }
}

impl BeatClock {
    /// Whether a beat is due at `now` seconds (without restarting the clock).
    pub fn is_due(&self, now: f64) -> bool {
        self.last.is_none_or(|t| now - t >= self.period)
    }

    /// True (and the clock restarts) when a beat is due at `now` seconds.
    pub fn due(&mut self, now: f64) -> bool {
        if self.is_due(now) {
            self.last = Some(now);
            true
        } else {
            false
        }
    }
}

/// A component's telemetry, sans-IO: its state machine, per-stream sequence numbers, the link
/// statistics of what it receives, and when its heartbeat and status are due. The service calls
/// [`Telemetry::beat`] from the loop that does its work, so a stalled loop stops beating.
#[derive(Debug, Clone)]
pub struct Telemetry {
    sender: Sender,
    started: f64,
    clock: BeatClock,
    state: ComponentState,
    reason: String,
    armed: bool,
    seqs: Sequences,
    pub links: LinkStats,
    /// The system clock read by the driver for the next heartbeat (`Heartbeat::sent`).
    wall: Option<crate::ids::Stamp>,
    latched_by: Vec<crate::orders::LatchRef>,
}

impl Telemetry {
    /// Starts in `Boot` at `now` seconds (of any monotonic clock).
    pub fn new(sender: Sender, now: f64) -> Telemetry {
        Telemetry {
            sender,
            started: now,
            clock: BeatClock::default(),
            state: ComponentState::Boot,
            reason: "starting".into(),
            armed: false,
            seqs: Sequences::default(),
            links: LinkStats::default(),
            wall: None,
            latched_by: Vec::new(),
        }
    }

    /// The engages that hold a bridge's e-stop latch, for its heartbeats.
    pub fn set_latched_by(&mut self, latched_by: Vec<crate::orders::LatchRef>) {
        self.latched_by = latched_by;
    }

    /// The system clock now, for the next heartbeat's `sent` (drivers whose stamps are
    /// simulated time call it before each update).
    pub fn note_wall_clock(&mut self, wall: crate::ids::Stamp) {
        self.wall = Some(wall);
    }

    pub fn sender(&self) -> Sender {
        self.sender
    }

    pub fn state(&self) -> (ComponentState, &str) {
        (self.state, &self.reason)
    }

    /// A header of this sender, numbered on `stream`.
    pub fn header(&mut self, stream: Stream, stamp: crate::ids::Stamp) -> Header {
        Header {
            stamp,
            seq: self.seqs.next(stream),
            sender: self.sender,
        }
    }

    /// Numbers a message for `stream` (its header's sequence and sender).
    pub fn number<T: crate::msg::HasHeader>(&mut self, stream: Stream, msg: &mut T) {
        let h = msg.header_mut();
        h.seq = self.seqs.next(stream);
        h.sender = self.sender;
    }

    pub fn set_armed(&mut self, armed: bool) {
        self.armed = armed;
    }

    /// Moves the state machine. A new state (or, with `announce`, a new reason in the same state:
    /// a named transition such as a lost neighbour) gives a [`StateChange`] to publish, and makes
    /// the next heartbeat due at once.
    pub fn set(
        &mut self,
        stamp: crate::ids::Stamp,
        state: ComponentState,
        reason: impl Into<String>,
        announce: bool,
    ) -> Option<StateChange> {
        let reason = reason.into();
        let moved = state != self.state || (announce && reason != self.reason);
        let from = self.state;
        self.state = state;
        self.reason = reason;
        if !moved {
            return None;
        }
        self.clock.last = None;
        Some(StateChange {
            header: self.header(Stream::StateChange, stamp),
            from,
            to: state,
            reason: self.reason.clone(),
        })
    }

    /// The heartbeat and status when they are due at `now` (1 Hz, or at once after a state
    /// change); `counters` is only asked for then.
    pub fn beat(
        &mut self,
        now: f64,
        stamp: crate::ids::Stamp,
        counters: impl FnOnce() -> BTreeMap<String, f64>,
    ) -> Option<(Heartbeat, Status)> {
        if !self.clock.due(now) {
            return None;
        }
        let hb = Heartbeat {
            header: self.header(Stream::Heartbeat, stamp),
            state: self.state,
            reason: self.reason.clone(),
            armed: self.armed,
            uptime: (now - self.started).max(0.0),
            version: env!("CARGO_PKG_VERSION").into(),
            sent: self.wall.take(),
            latched_by: self.latched_by.clone(),
        };
        let st = Status {
            header: self.header(Stream::Status, stamp),
            counters: counters(),
            links: self.links.snapshot(),
        };
        Some((hb, st))
    }
}

impl Telemetry {
    /// Whether the next heartbeat is due at `now` (so that a caller can skip gathering its
    /// counters otherwise).
    pub fn is_due(&self, now: f64) -> bool {
        self.clock.is_due(now)
    }

    /// One pass of a component's loop: moves the state machine to `state` and returns what to
    /// publish, encoded, by stream: the state change if the state moved, then the heartbeat and
    /// status if due (`counters` is only asked for then).
    pub fn update(
        &mut self,
        now: f64,
        stamp: crate::ids::Stamp,
        state: ComponentState,
        reason: impl Into<String>,
        counters: impl FnOnce() -> BTreeMap<String, f64>,
    ) -> Vec<(Stream, Vec<u8>)> {
        let mut out = Vec::new();
        if let Some(c) = self.set(stamp, state, reason, false) {
            out.extend(
                crate::codec::encode(&c)
                    .ok()
                    .map(|b| (Stream::StateChange, b)),
            );
        }
        if let Some((hb, st)) = self.beat(now, stamp, counters) {
            out.extend(
                crate::codec::encode(&hb)
                    .ok()
                    .map(|b| (Stream::Heartbeat, b)),
            );
            out.extend(crate::codec::encode(&st).ok().map(|b| (Stream::Status, b)));
        }
        out
    }
}

/// Counters from (name, value) pairs.
pub fn counters<'a>(pairs: impl IntoIterator<Item = (&'a str, f64)>) -> BTreeMap<String, f64> {
    pairs.into_iter().map(|(k, v)| (k.to_owned(), v)).collect()
}

/// The header of a fleet order (`ArmCommand`, `Estop`, `Start`) issued at `stamp` with the
/// issuer's sequence number `seq` ([`crate::orders::next_seq`]); the sender is (0, fleet), and
/// the issuer is the order's key, not the header. An order is one message, repeated (same
/// bytes) until confirmed.
pub fn order_header(stamp: crate::ids::Stamp, seq: u64) -> Header {
    Header {
        stamp,
        seq,
        sender: sender(0, Component::Fleet),
    }
}

/// A sender of telemetry, for messages' headers.
pub fn sender(system: u16, component: Component) -> Sender {
    Sender { system, component }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ids::Stamp;

    fn h(seq: u64) -> Header {
        Header {
            stamp: Stamp(0),
            seq,
            sender: sender(2, Component::Controller),
        }
    }

    #[test]
    fn gaps_reorders_and_duplicates_are_counted() {
        let mut l = LinkStats::default();
        for s in [1, 2, 3, 5, 6, 4, 4, 9] {
            l.observe(&h(s), Stream::Plan);
        }
        let st = &l.snapshot()[0];
        assert_eq!(st.received, 8);
        // 4 came late (reordered), then again (duplicate); 7 and 8 are missing.
        assert_eq!((st.reordered, st.duplicates, st.lost), (1, 1, 2));
        // A restart of the sender starts over; its earlier gaps stay lost.
        l.observe(&h(1), Stream::Plan);
        l.observe(&h(3), Stream::Plan);
        assert_eq!(l.snapshot()[0].lost, 3);
        // A wild sequence number is a new count, not a gap (nor a loop over one); the normal
        // numbers after it are one again.
        l.observe(&h(u64::MAX), Stream::Plan);
        l.observe(&h(4), Stream::Plan);
        l.observe(&h(5), Stream::Plan);
        let st = &l.snapshot()[0];
        assert_eq!((st.lost, st.resyncs, st.duplicates), (3, 3, 1));
        // Streams are counted apart.
        l.observe(&h(7), Stream::State);
        assert_eq!(l.snapshot().len(), 2);
    }

    #[test]
    fn sequences_count_per_stream_and_beats_once_a_second() {
        let mut s = Sequences::default();
        assert_eq!(
            (
                s.next(Stream::Plan),
                s.next(Stream::Plan),
                s.next(Stream::Cmd)
            ),
            (1, 2, 1)
        );
        let mut b = BeatClock::default();
        assert!(b.due(0.0));
        assert!(!b.due(0.5));
        assert!(b.due(1.0));
    }

    #[test]
    fn a_state_change_is_announced_and_beats_at_once() {
        let mut t = Telemetry::new(sender(3, Component::RobotBridge), 10.0);
        let (hb, st) = t.beat(10.0, Stamp(1), || counters([("a", 1.0)])).unwrap();
        assert_eq!(
            (hb.state, hb.header.seq, st.header.seq),
            (ComponentState::Boot, 1, 1)
        );
        assert!(t.beat(10.5, Stamp(2), BTreeMap::new).is_none());
        let c = t
            .set(Stamp(3), ComponentState::Critical, "no pose", false)
            .unwrap();
        assert_eq!(
            (c.from, c.to, c.header.seq),
            (ComponentState::Boot, ComponentState::Critical, 1)
        );
        // Same state, new reason: silent unless announced.
        assert!(t
            .set(Stamp(4), ComponentState::Critical, "still no pose", false)
            .is_none());
        assert!(t
            .set(Stamp(4), ComponentState::Critical, "neighbour lost", true)
            .is_some());
        let (hb, _) = t.beat(10.6, Stamp(5), BTreeMap::new).unwrap();
        assert_eq!((hb.header.seq, hb.reason.as_str()), (2, "neighbour lost"));
        assert!((hb.uptime - 0.6).abs() < 1e-12);
    }
}
