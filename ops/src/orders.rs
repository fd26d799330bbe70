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
use zenoh::Wait;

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

enum Input {
    Alive(u16, bool),
    Beat(Heartbeat),
    Mismatched,
}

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
    let (tx, rx) = channel::<Input>();
    let z = |e: node::NodeError| OpsError::Zenoh(e.to_string());
    let k2 = keys.clone();
    let _alive = node::liveliness_into(
        session,
        &keys.liveliness_all(),
        tx.clone(),
        move |k, up| match k2.parse_liveliness(k) {
            Some((system, "robot-bridge")) => Some(Input::Alive(system, up)),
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
                Ok(h) if o.agrees(h.header.sender, None) => Input::Beat(h),
                _ => Input::Mismatched,
            })
        },
    )
    .map_err(z)?;
    // The order's stamp and number are taken at its first publication; repeats carry the
    // same bytes, so a bridge tells a repeat from a newer order (`interfaces::orders`).
    let encode = |stamp: Stamp, releases: Vec<LatchRef>| {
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
    };
    let key = keys.order(issuer, order.kind());
    let mut payload: Option<Vec<u8>> = None;
    let target = match order {
        Order::Arm(r) | Order::Disarm(r) => r.map(|r| r.0),
        _ => None,
    };
    let done = |h: &Heartbeat| match order {
        Order::Arm(_) => h.armed,
        Order::Disarm(_) => !h.armed,
        Order::Estop => h.state == ComponentState::Emergency,
        Order::Release => h.state != ComponentState::Emergency,
    };
    let mut bridges: BTreeSet<u16> = expect.iter().copied().collect();
    let mut state: BTreeMap<u16, bool> = BTreeMap::new();
    let start = Instant::now();
    let mut first_put: Option<Instant> = None;
    let mut last_put: Option<Instant> = None;
    let mut last_confirm = 0.0;
    let mut last_token: Option<Instant> = None;
    let mut put_after_burst = false;
    let mut mismatched = 0u64;
    // A release first reads what latches each bridge (their heartbeats, 1 Hz).
    let mut latches: BTreeMap<u16, Vec<LatchRef>> = BTreeMap::new();
    let mut still: BTreeMap<u16, Vec<LatchRef>> = BTreeMap::new();
    let mut released: Vec<LatchRef> = Vec::new();
    loop {
        let learnt = order != Order::Release
            || payload.is_some()
            || (last_token.is_some_and(|t| t.elapsed() > Duration::from_millis(200))
                && bridges.iter().all(|b| latches.contains_key(b)))
            || start.elapsed() > Duration::from_millis(2500);
        // Published at once (a session that has just opened may not reach every bridge yet),
        // again as soon as the bridges' tokens are in (they come in a burst: 20 ms of quiet ends
        // it, and then the routes are there), and every 100 ms until confirmed.
        let burst_over = last_token.is_some_and(|t| t.elapsed() > Duration::from_millis(20));
        let after_burst = burst_over && !put_after_burst;
        if learnt
            && (after_burst || last_put.is_none_or(|t| t.elapsed() > Duration::from_millis(100)))
        {
            put_after_burst |= burst_over;
            let bytes = match &payload {
                Some(b) => b.clone(),
                None => {
                    let mut all: Vec<LatchRef> = latches.values().flatten().cloned().collect();
                    all.sort();
                    all.dedup();
                    released = all.clone();
                    let b = encode(now(), all)?;
                    payload = Some(b.clone());
                    first_put = Some(Instant::now());
                    b
                }
            };
            session
                .put(&key, bytes)
                .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
                .wait()
                .map_err(|e| OpsError::Zenoh(e.to_string()))?;
            last_put = Some(Instant::now());
        }
        if let Ok(i) = rx.recv_timeout(Duration::from_millis(10)) {
            match i {
                Input::Alive(s, true) => {
                    last_token = Some(Instant::now());
                    bridges.insert(s);
                }
                Input::Alive(s, false) => {
                    bridges.remove(&s);
                }
                Input::Mismatched => mismatched += 1,
                Input::Beat(h) => {
                    // Heartbeats received after the first publication (one already in flight
                    // then counts: it shows the state asked for all the same).
                    let ok = done(&h) && first_put.is_some();
                    let s = h.header.sender.system;
                    if first_put.is_none() {
                        latches.insert(s, h.latched_by.clone());
                    } else if h.state == ComponentState::Emergency {
                        still.insert(s, h.latched_by.clone());
                    } else {
                        still.remove(&s);
                    }
                    if ok && state.get(&s) != Some(&true) {
                        last_confirm = first_put.map_or(0.0, |t| t.elapsed().as_secs_f64());
                    }
                    state.insert(s, ok);
                }
            }
        }
        let wanted: BTreeSet<u16> = bridges
            .iter()
            .copied()
            .filter(|b| target.is_none_or(|t| t == *b))
            .collect();
        let confirmed: BTreeSet<u16> = wanted
            .iter()
            .copied()
            .filter(|b| state.get(b) == Some(&true))
            .collect();
        // The set of bridges is known once their tokens stopped coming for 200 ms (or after
        // 1.5 s without any): a bridge whose token comes later is still waited for until then.
        let settled = last_token.is_some_and(|t| t.elapsed() > Duration::from_millis(200))
            || start.elapsed() > Duration::from_millis(1500);
        if settled && confirmed == wanted || start.elapsed() > timeout {
            let missing = wanted.difference(&confirmed).copied().collect();
            let mut still_latched: Vec<LatchRef> = still
                .iter()
                .filter(|(b, _)| wanted.contains(b) && order == Order::Release)
                .flat_map(|(_, l)| l.iter().cloned())
                .collect();
            still_latched.sort();
            still_latched.dedup();
            return Ok(OrderOutcome {
                confirmed,
                missing,
                seconds: last_confirm,
                first_put,
                mismatched,
                released,
                still_latched,
            });
        }
    }
}
