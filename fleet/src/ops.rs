//! Operations on a running fleet from any machine: arm, disarm, e-stop. Each publishes its
//! command on `<ns>/fleet/arm` or `<ns>/fleet/estop` (once a bridge's liveliness token is seen,
//! so that the routes exist) and repeats it every 100 ms until every bridge whose token is
//! visible confirms in its heartbeat (bridges send one at once when their state changes), or a
//! timeout.

use interfaces::codec;
use interfaces::keys::{Keys, Stream};
use interfaces::telemetry::{ArmCommand, ComponentState, Estop, Heartbeat};
use interfaces::{Component, Header, RobotId, Sender, Stamp};
use std::collections::{BTreeMap, BTreeSet};
use std::sync::mpsc::channel;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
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
}

pub fn now() -> Stamp {
    Stamp(
        SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64),
    )
}

enum Input {
    Alive(u16, bool),
    Beat(Heartbeat),
}

/// Why an order could not be sent.
#[derive(Debug, thiserror::Error)]
pub enum OpsError {
    #[error("Zenoh: {0}")]
    Zenoh(String),
}

impl Order {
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
    let mut config = zenoh::Config::default();
    for (k, v) in net.config_pairs() {
        config
            .insert_json5(&k, &v)
            .map_err(|e| OpsError::Zenoh(format!("{k} = {v}: {e}")))?;
    }
    zenoh::open(config)
        .wait()
        .map_err(|e| OpsError::Zenoh(format!("opening the session: {e}")))
}

/// Sends `order` on an open session and waits for the bridges' confirmation (at most `timeout`;
/// `expect` names bridges to wait for even before their tokens are seen).
pub fn send(
    session: &zenoh::Session,
    keys: &Keys,
    order: Order,
    expect: &[u16],
    timeout: Duration,
) -> Result<OrderOutcome, OpsError> {
    let (tx, rx) = channel::<Input>();
    let tx2 = tx.clone();
    let k2 = keys.clone();
    let _alive = session
        .liveliness()
        .declare_subscriber(keys.liveliness_all())
        .history(true)
        .callback(move |s| {
            if let Some((system, "robot-bridge")) = k2.parse_liveliness(s.key_expr().as_str()) {
                let up = s.kind() == zenoh::sample::SampleKind::Put;
                let _ = tx.send(Input::Alive(system, up));
            }
        })
        .wait()
        .map_err(|e| OpsError::Zenoh(e.to_string()))?;
    let _beats = session
        .declare_subscriber(keys.all_robots(Stream::Heartbeat))
        .callback(move |s| {
            if let Ok(h) = codec::decode::<Heartbeat>(&s.payload().to_bytes()) {
                if h.header.sender.component == Component::RobotBridge {
                    let _ = tx2.send(Input::Beat(h));
                }
            }
        })
        .wait()
        .map_err(|e| OpsError::Zenoh(e.to_string()))?;
    let header = Header {
        stamp: now(),
        seq: 0,
        sender: Sender {
            system: 0,
            component: Component::Fleet,
        },
    };
    let (key, payload) = match order {
        Order::Arm(r) | Order::Disarm(r) => (
            keys.arm(),
            codec::encode(&ArmCommand {
                header,
                robot: r,
                armed: matches!(order, Order::Arm(_)),
            }),
        ),
        Order::Estop | Order::Release => (
            keys.estop(),
            codec::encode(&Estop {
                header,
                engaged: order == Order::Estop,
            }),
        ),
    };
    let payload = payload.map_err(|e| OpsError::Zenoh(e.to_string()))?;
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
    loop {
        // A session that has just opened may not reach the bridges yet: the first publication
        // waits (at most a second) until the bridges' tokens are in (they come in a burst, 20 ms
        // of quiet ends it), i.e. until the routes are there.
        let may_put = last_token.is_some_and(|t| t.elapsed() > Duration::from_millis(20))
            || start.elapsed() > Duration::from_secs(1);
        if may_put && last_put.is_none_or(|t| t.elapsed() > Duration::from_millis(100)) {
            session
                .put(&key, payload.clone())
                .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
                .wait()
                .map_err(|e| OpsError::Zenoh(e.to_string()))?;
            last_put = Some(Instant::now());
            first_put.get_or_insert_with(Instant::now);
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
                Input::Beat(h) => {
                    // Only answers to this order: heartbeats sent after it went out.
                    let ok = done(&h) && first_put.is_some();
                    let s = h.header.sender.system;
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
        // Give the tokens a moment to show up before concluding that there are no bridges.
        let settled = start.elapsed() > Duration::from_millis(1500) || !wanted.is_empty();
        // Done once the order went out and every bridge seen confirmed it (a heartbeat from
        // before the first publication does not count as an answer).
        let sent = first_put.is_some();
        if sent && settled && confirmed == wanted || start.elapsed() > timeout {
            let missing = wanted.difference(&confirmed).copied().collect();
            return Ok(OrderOutcome {
                confirmed,
                missing,
                seconds: last_confirm,
                first_put,
            });
        }
    }
}
