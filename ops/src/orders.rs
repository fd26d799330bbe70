//! Operations on a running fleet from any machine: arm, disarm, e-stop. Each publishes its
//! order on `<ns>/fleet/order/<issuer>/<kind>` (the issuer is this session's identity, see
//! `interfaces::orders`; once a bridge's liveliness token is seen, so that the routes exist)
//! and repeats it every 100 ms until every bridge whose token is visible confirms in its
//! heartbeat (bridges send one at once when their state changes), or a timeout. A heartbeat
//! counts only on its bridge's own key, with a body that agrees with it. A release names the
//! engages it undoes: those the bridges' heartbeats show, read before it is published.

use interfaces::codec;
use interfaces::keys::{Keys, Stream};
use interfaces::orders::{LatchRef, OrderKind};
use interfaces::telemetry::{ArmCommand, ComponentState, Estop, Heartbeat};
use interfaces::{Component, RobotId, Stamp};
use std::collections::{BTreeMap, BTreeSet};
use std::sync::mpsc::channel;
use std::time::{Duration, Instant};

/// What is asked of the bridges.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Order {
    Arm(Option<RobotId>),
    Disarm(Option<RobotId>),
    Estop,
    Release,
}

/// How an order ended: the bridges that confirmed and the ones that did not, with the time from
/// the first publication to the last confirmation (a heartbeat the bridge sends from its loop as
/// soon as its state changed).
#[derive(Debug, Clone, Default)]
pub struct OrderOutcome {
    pub confirmed: BTreeSet<u16>,
    pub missing: BTreeSet<u16>,
    pub seconds: f64,
    /// When the order was first published (None: never, no bridge was seen in time).
    pub first_put: Option<Instant>,
    /// Heartbeats whose body disagreed with their key (not believed).
    pub mismatched: u64,
    /// A release: the engages it named, and those that still hold a bridge latched after it
    /// (engages it had not seen).
    pub released: Vec<LatchRef>,
    pub still_latched: Vec<LatchRef>,
}

/// The stack's real-time clock (see `interfaces::clock::system_stamp`).
pub use interfaces::clock::system_stamp as now;

/// Why an order could not be sent.
#[derive(Debug, thiserror::Error)]
pub enum OpsError {
    #[error("Zenoh: {0}")]
    Zenoh(String),
}

impl Order {
    /// The order's kind (its key).
    pub fn kind(self) -> OrderKind {
        match self {
            Order::Arm(_) => OrderKind::Arm,
            Order::Disarm(_) => OrderKind::Disarm,
            Order::Estop => OrderKind::Engage,
            Order::Release => OrderKind::Release,
        }
    }

    pub fn describe(self) -> String {
        let who =
            |r: Option<RobotId>| r.map_or("every base".to_owned(), |r| format!("robot {r}'s base"));
        match self {
            Order::Arm(r) => format!("arm {}", who(r)),
            Order::Disarm(r) => format!("disarm {}", who(r)),
            Order::Estop => "e-stop every base".into(),
            Order::Release => "release the e-stop of every base".into(),
        }
    }
}

/// Opens a session with the given settings.
pub fn open(net: &interfaces::net::NetSettings) -> Result<zenoh::Session, OpsError> {
    node::open(net).map_err(|e| OpsError::Zenoh(e.to_string()))
}

/// What one order's sending knows: the bridges (their tokens), what latches each one (read
/// before a release is published), their confirmations, and when it published. Sans-IO: the
/// driver ([`send`]) passes `now` and what arrives, publishes when [`Sending::publish`] says,
/// and stops when [`Sending::outcome`] gives the outcome.
#[derive(Debug, Clone)]
pub struct Sending {
    order: Order,
    timeout: Duration,
    start: Instant,
    bridges: BTreeSet<u16>,
    /// Per bridge: whether its last heartbeat shows the state asked for.
    state: BTreeMap<u16, bool>,
    first_put: Option<Instant>,
    last_put: Option<Instant>,
    last_confirm: f64,
    last_token: Option<Instant>,
    put_after_burst: bool,
    mismatched: u64,
    /// What latched each bridge before the first publication, and after it.
    latches: BTreeMap<u16, Vec<LatchRef>>,
    still: BTreeMap<u16, Vec<LatchRef>>,
    released: Vec<LatchRef>,
}

/// What arrives while an order is sent.
#[derive(Debug, Clone)]
pub enum Heard {
    /// A bridge's liveliness token appeared (true) or went away.
    Alive(u16, bool),
    /// A bridge's heartbeat, on its own key with a body that agrees.
    Beat(Heartbeat),
    /// A heartbeat whose body disagreed with its key.
    Mismatched,
}

impl Sending {
    /// `order` started at `now`, waiting for `expect` (bridges to wait for even before their
    /// tokens are seen) at most `timeout`.
    pub fn new(order: Order, expect: &[u16], timeout: Duration, now: Instant) -> Sending {
        Sending {
            order,
            timeout,
            start: now,
            bridges: expect.iter().copied().collect(),
            state: BTreeMap::new(),
            first_put: None,
            last_put: None,
            last_confirm: 0.0,
            last_token: None,
            put_after_burst: false,
            mismatched: 0,
            latches: BTreeMap::new(),
            still: BTreeMap::new(),
            released: Vec::new(),
        }
    }

    /// Whether to publish at `now`. Published at once (a session that has just opened may
    /// not reach every bridge yet), again as soon as the bridges' tokens are in (they come in
    /// a burst: 20 ms of quiet ends it, and then the routes are there), and every 100 ms until
    /// confirmed. A release first waits to read what latches each bridge (their heartbeats,
    /// 1 Hz): until 200 ms after the last token with every bridge's latches read, or 2.5 s.
    /// The first time, it returns the engages a release names (empty for other orders);
    /// after that, None for "publish the same bytes again".
    pub fn publish(&mut self, now: Instant) -> Option<Option<Vec<LatchRef>>> {
        let since = |t: Instant| now.saturating_duration_since(t);
        let learnt = self.order != Order::Release
            || self.first_put.is_some()
            || (self
                .last_token
                .is_some_and(|t| since(t) > Duration::from_millis(200))
                && self.bridges.iter().all(|b| self.latches.contains_key(b)))
            || since(self.start) > Duration::from_millis(2500);
        let burst_over = self
            .last_token
            .is_some_and(|t| since(t) > Duration::from_millis(20));
        let after_burst = burst_over && !self.put_after_burst;
        let due = after_burst
            || self
                .last_put
                .is_none_or(|t| since(t) > Duration::from_millis(100));
        if !(learnt && due) {
            return None;
        }
        self.put_after_burst |= burst_over;
        self.last_put = Some(now);
        if self.first_put.is_some() {
            return Some(None);
        }
        self.first_put = Some(now);
        let mut all: Vec<LatchRef> = self.latches.values().flatten().cloned().collect();
        all.sort();
        all.dedup();
        self.released = all.clone();
        Some(Some(all))
    }

    /// Whether heartbeat `h` shows the state the order asks for.
    fn done(&self, h: &Heartbeat) -> bool {
        match self.order {
            Order::Arm(_) => h.armed,
            Order::Disarm(_) => !h.armed,
            Order::Estop => h.state == ComponentState::Emergency,
            Order::Release => h.state != ComponentState::Emergency,
        }
    }

    /// What arrived at `now`.
    pub fn heard(&mut self, i: Heard, now: Instant) {
        match i {
            Heard::Alive(s, true) => {
                self.last_token = Some(now);
                self.bridges.insert(s);
            }
            Heard::Alive(s, false) => {
                self.bridges.remove(&s);
            }
            Heard::Mismatched => self.mismatched += 1,
            Heard::Beat(h) => {
                // Heartbeats received after the first publication (one already in flight then
                // counts: it shows the state asked for all the same).
                let ok = self.done(&h) && self.first_put.is_some();
                let s = h.header.sender.system;
                if self.first_put.is_none() {
                    self.latches.insert(s, h.latched_by.clone());
                } else if h.state == ComponentState::Emergency {
                    self.still.insert(s, h.latched_by.clone());
                } else {
                    self.still.remove(&s);
                }
                if ok && self.state.get(&s) != Some(&true) {
                    self.last_confirm = self
                        .first_put
                        .map_or(0.0, |t| now.saturating_duration_since(t).as_secs_f64());
                }
                self.state.insert(s, ok);
            }
        }
    }

    /// The outcome once every bridge asked for confirmed, with the set of bridges settled (no
    /// token for 200 ms, or 1.5 s without any: a bridge whose token comes later is still
    /// waited for until then), or at the timeout; None while it goes on.
    pub fn outcome(&self, now: Instant) -> Option<OrderOutcome> {
        let since = |t: Instant| now.saturating_duration_since(t);
        let target = match self.order {
            Order::Arm(r) | Order::Disarm(r) => r.map(|r| r.0),
            _ => None,
        };
        let wanted: BTreeSet<u16> = self
            .bridges
            .iter()
            .copied()
            .filter(|b| target.is_none_or(|t| t == *b))
            .collect();
        let confirmed: BTreeSet<u16> = wanted
            .iter()
            .copied()
            .filter(|b| self.state.get(b) == Some(&true))
            .collect();
        let settled = self
            .last_token
            .is_some_and(|t| since(t) > Duration::from_millis(200))
            || since(self.start) > Duration::from_millis(1500);
        if !(settled && confirmed == wanted || since(self.start) > self.timeout) {
            return None;
        }
        let missing = wanted.difference(&confirmed).copied().collect();
        let mut still_latched: Vec<LatchRef> = self
            .still
            .iter()
            .filter(|(b, _)| wanted.contains(b) && self.order == Order::Release)
            .flat_map(|(_, l)| l.iter().cloned())
            .collect();
        still_latched.sort();
        still_latched.dedup();
        Some(OrderOutcome {
            confirmed,
            missing,
            seconds: self.last_confirm,
            first_put: self.first_put,
            mismatched: self.mismatched,
            released: self.released.clone(),
            still_latched,
        })
    }
}

/// Sends `order` as `issuer` on an open session and waits for the bridges' confirmation (at
/// most `timeout`; `expect` names bridges to wait for even before their tokens are seen).
pub fn send(
    session: &zenoh::Session,
    keys: &Keys,
    issuer: &str,
    order: Order,
    expect: &[u16],
    timeout: Duration,
) -> Result<OrderOutcome, OpsError> {
    let (tx, rx) = channel::<Heard>();
    let z = |e: node::NodeError| OpsError::Zenoh(e.to_string());
    let k2 = keys.clone();
    let _alive = node::liveliness_into(
        session,
        &keys.liveliness_all(),
        tx.clone(),
        move |k, up| match k2.parse_liveliness(k) {
            Some((system, "robot-bridge")) => Some(Heard::Alive(system, up)),
            _ => None,
        },
    )
    .map_err(z)?;
    let k3 = keys.clone();
    // A bridge's heartbeat, believed only on its own key.
    let _beats = node::subscribe_into(
        session,
        &keys.all_robots(Stream::Heartbeat),
        tx,
        move |k, b| {
            let o = k3.parse_origin(k)?;
            if o.component != Some(Component::RobotBridge) {
                return None;
            }
            Some(match codec::decode::<Heartbeat>(&b) {
                Ok(h) if o.agrees(h.header.sender, None) => Heard::Beat(h),
                _ => Heard::Mismatched,
            })
        },
    )
    .map_err(z)?;
    let key = keys.order(issuer, order.kind());
    let mut sending = Sending::new(order, expect, timeout, Instant::now());
    // The order's stamp and number are taken at its first publication; repeats carry the
    // same bytes, so a bridge tells a repeat from a newer order (`interfaces::orders`).
    let mut payload: Vec<u8> = Vec::new();
    loop {
        if let Some(first) = sending.publish(Instant::now()) {
            if let Some(releases) = first {
                payload = encode(order, now(), releases)?;
            }
            node::put_json(session, key.as_str(), payload.clone())
                .map_err(|e| OpsError::Zenoh(e.to_string()))?;
        }
        if let Ok(i) = rx.recv_timeout(Duration::from_millis(10)) {
            sending.heard(i, Instant::now());
        }
        if let Some(o) = sending.outcome(Instant::now()) {
            return Ok(o);
        }
    }
}

/// The order's message, stamped `stamp` and numbered from it; a release names `releases`.
fn encode(order: Order, stamp: Stamp, releases: Vec<LatchRef>) -> Result<Vec<u8>, OpsError> {
    let header =
        interfaces::telemetry::order_header(stamp, interfaces::orders::next_seq(stamp.0, None));
    match order {
        Order::Arm(r) | Order::Disarm(r) => codec::encode(&ArmCommand {
            header,
            robot: r,
            armed: matches!(order, Order::Arm(_)),
        }),
        Order::Estop | Order::Release => codec::encode(&Estop {
            header,
            engaged: order == Order::Estop,
            releases,
        }),
    }
    .map_err(|e| OpsError::Zenoh(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use interfaces::Sender;

    const MS: Duration = Duration::from_millis(1);

    fn beat(system: u16, state: ComponentState, armed: bool, latched_by: Vec<LatchRef>) -> Heard {
        let sender = Sender {
            system,
            component: Component::RobotBridge,
        };
        Heard::Beat(Heartbeat {
            armed,
            latched_by,
            ..Heartbeat::new(sender, state)
        })
    }

    fn latch(issuer: &str, seq: u64) -> LatchRef {
        LatchRef {
            issuer: issuer.into(),
            seq,
        }
    }

    #[test]
    fn an_e_stop_goes_out_at_once_again_after_the_token_burst_and_every_100_ms() {
        let t0 = Instant::now();
        let mut s = Sending::new(Order::Estop, &[], Duration::from_secs(5), t0);
        assert_eq!(s.publish(t0), Some(Some(vec![])), "at once, naming nothing");
        assert_eq!(s.publish(t0 + 50 * MS), None);
        s.heard(Heard::Alive(1, true), t0 + 60 * MS);
        s.heard(Heard::Alive(2, true), t0 + 65 * MS);
        assert_eq!(s.publish(t0 + 80 * MS), None, "the burst is not over");
        assert_eq!(s.publish(t0 + 86 * MS), Some(None), "after 20 ms of quiet");
        assert_eq!(s.publish(t0 + 150 * MS), None);
        assert_eq!(s.publish(t0 + 187 * MS), Some(None), "100 ms later");
        // Bridge 1 confirms; 2 not yet: not done, even once the set settled.
        s.heard(
            beat(1, ComponentState::Emergency, false, vec![]),
            t0 + 190 * MS,
        );
        assert!(s.outcome(t0 + 300 * MS).is_none());
        s.heard(
            beat(2, ComponentState::Emergency, false, vec![]),
            t0 + 310 * MS,
        );
        let o = s.outcome(t0 + 311 * MS).expect("both confirmed");
        assert_eq!(o.confirmed, [1, 2].into());
        assert!(o.missing.is_empty());
        assert!((o.seconds - 0.310).abs() < 1e-9, "{}", o.seconds);
        assert_eq!(o.first_put, Some(t0));
    }

    #[test]
    fn a_release_names_the_latches_it_read_and_reports_those_still_holding() {
        let t0 = Instant::now();
        let mut s = Sending::new(Order::Release, &[], Duration::from_secs(5), t0);
        assert_eq!(s.publish(t0), None, "a release first reads the latches");
        s.heard(Heard::Alive(1, true), t0 + 10 * MS);
        s.heard(Heard::Alive(2, true), t0 + 10 * MS);
        let held = vec![latch("fleet-ground", 7)];
        s.heard(
            beat(1, ComponentState::Emergency, false, held.clone()),
            t0 + 50 * MS,
        );
        assert_eq!(s.publish(t0 + 300 * MS), None, "bridge 2's latches unread");
        s.heard(
            beat(2, ComponentState::Emergency, false, held.clone()),
            t0 + 400 * MS,
        );
        assert_eq!(s.publish(t0 + 401 * MS), Some(Some(held.clone())));
        // Bridge 1 is released; bridge 2 is latched by an engage the release had not seen.
        s.heard(
            beat(1, ComponentState::Standby, false, vec![]),
            t0 + 450 * MS,
        );
        let newer = vec![latch("operator", 9)];
        s.heard(
            beat(2, ComponentState::Emergency, false, newer.clone()),
            t0 + 460 * MS,
        );
        assert!(s.outcome(t0 + Duration::from_secs(1)).is_none());
        let o = s.outcome(t0 + Duration::from_secs(6)).expect("the timeout");
        assert_eq!(o.confirmed, [1].into());
        assert_eq!(o.missing, [2].into());
        assert_eq!(o.released, held);
        assert_eq!(o.still_latched, newer);
    }

    #[test]
    fn an_arm_of_one_robot_waits_for_that_bridge_only_and_ignores_forged_beats() {
        let t0 = Instant::now();
        let mut s = Sending::new(
            Order::Arm(Some(RobotId(3))),
            &[3],
            Duration::from_secs(5),
            t0,
        );
        assert!(s.publish(t0).is_some());
        s.heard(Heard::Alive(3, true), t0);
        s.heard(Heard::Alive(4, true), t0);
        s.heard(Heard::Mismatched, t0 + MS);
        s.heard(beat(4, ComponentState::Active, true, vec![]), t0 + 2 * MS);
        assert!(
            s.outcome(t0 + 300 * MS).is_none(),
            "robot 3 has not confirmed"
        );
        s.heard(
            beat(3, ComponentState::Standby, true, vec![]),
            t0 + 310 * MS,
        );
        let o = s.outcome(t0 + 311 * MS).unwrap();
        assert_eq!(o.confirmed, [3].into());
        assert_eq!(o.mismatched, 1);
    }

    #[test]
    fn a_bridge_never_seen_is_missing_at_the_timeout() {
        let t0 = Instant::now();
        let mut s = Sending::new(Order::Disarm(None), &[5], Duration::from_secs(2), t0);
        assert!(s.publish(t0).is_some());
        assert!(s.outcome(t0 + Duration::from_millis(1999)).is_none());
        let o = s.outcome(t0 + Duration::from_millis(2001)).unwrap();
        assert_eq!(o.missing, [5].into());
        assert!(o.confirmed.is_empty());
    }
}
