//! The network half of the runtime.

use interfaces::keys::{Keys, Stream};
use interfaces::net::NetSettings;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, Sender, SyncSender, TrySendError};
use std::sync::Arc;
use zenoh::Wait as _;

pub use interfaces::telemetry::Telemetry;

/// Why the runtime could not set something up.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error("setting {key} = {value}: {reason}")]
    Setting {
        key: String,
        value: String,
        reason: String,
    },
    #[error("opening the session: {0}")]
    Open(String),
    #[error("{what} on {key}: {reason}")]
    Declare {
        what: &'static str,
        key: String,
        reason: String,
    },
    #[error("installing signal handlers: {0}")]
    Signals(std::io::Error),
}

/// The Zenoh configuration of the network settings.
pub fn config(net: &NetSettings) -> Result<zenoh::Config, NodeError> {
    let mut config = zenoh::Config::default();
    for (k, v) in net.config_pairs() {
        config
            .insert_json5(&k, &v)
            .map_err(|e| NodeError::Setting {
                key: k.clone(),
                value: v.clone(),
                reason: e.to_string(),
            })?;
    }
    Ok(config)
}

/// Opens a Zenoh session with the network settings.
pub fn open(net: &NetSettings) -> Result<zenoh::Session, NodeError> {
    open_config(config(net)?)
}

/// Opens a Zenoh session with a configuration (one that a caller adjusted after [`config`]).
pub fn open_config(config: zenoh::Config) -> Result<zenoh::Session, NodeError> {
    zenoh::open(config)
        .wait()
        .map_err(|e| NodeError::Open(e.to_string()))
}

/// A flag raised by SIGINT or SIGTERM: every service's loop polls it and shuts down cleanly
/// (tokens dropped, files closed, bases stopped).
pub fn stop_flag() -> Result<Arc<AtomicBool>, NodeError> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop)).map_err(NodeError::Signals)?;
    }
    Ok(stop)
}

/// Declares a liveliness token on `key` (dropped with the returned value).
pub fn token(
    session: &zenoh::Session,
    key: &str,
) -> Result<zenoh::liveliness::LivelinessToken, NodeError> {
    session
        .liveliness()
        .declare_token(key.to_owned())
        .wait()
        .map_err(|e| declare("liveliness token", key, e))
}

/// Where a subscription's callback puts the service's inputs: it never blocks Zenoh.
pub trait Queue<T>: Send + Sync + 'static {
    /// Queues `x` (or drops it, for a full [`Bounded`] queue).
    fn offer(&self, x: T);
}

impl<T: Send + 'static> Queue<T> for Sender<T> {
    fn offer(&self, x: T) {
        let _ = self.send(x);
    }
}

/// A queue of at most `cap` inputs that drops the newest when full and counts what it dropped:
/// a receiver that falls behind, or a flood, cannot grow the service without bound. Clones
/// share the queue and the count.
#[derive(Debug)]
pub struct Bounded<T> {
    tx: SyncSender<T>,
    dropped: Arc<AtomicU64>,
}

impl<T> Clone for Bounded<T> {
    fn clone(&self) -> Self {
        Bounded {
            tx: self.tx.clone(),
            dropped: Arc::clone(&self.dropped),
        }
    }
}

impl<T> Bounded<T> {
    /// A queue of `cap` (at least 1) and its receiver.
    pub fn new(cap: usize) -> (Bounded<T>, Receiver<T>) {
        let (tx, rx) = std::sync::mpsc::sync_channel(cap.max(1));
        let dropped = Arc::new(AtomicU64::new(0));
        (Bounded { tx, dropped }, rx)
    }

    /// Inputs dropped so far because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// The drop count alone, for a holder that does not send.
    pub fn drops(&self) -> Drops {
        Drops(Arc::clone(&self.dropped))
    }
}

/// A [`Bounded`] queue's drop count.
#[derive(Debug, Clone, Default)]
pub struct Drops(Arc<AtomicU64>);

impl Drops {
    pub fn get(&self) -> u64 {
        self.0.load(Ordering::Relaxed)
    }
}

impl<T: Send + 'static> Queue<T> for Bounded<T> {
    fn offer(&self, x: T) {
        if let Err(TrySendError::Full(_)) = self.tx.try_send(x) {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// Subscribes to the liveliness tokens under `key_expr`, the ones already there included:
/// `f(key, alive)` turns each appearance (`true`) or disappearance (`false`) into the service's
/// input, sent into `tx` (a token `f` is not interested in, `None`, is dropped).
pub fn liveliness_into<T: Send + 'static>(
    session: &zenoh::Session,
    key_expr: &str,
    tx: impl Queue<T>,
    f: impl Fn(&str, bool) -> Option<T> + Send + Sync + 'static,
) -> Result<zenoh::pubsub::Subscriber<()>, NodeError> {
    session
        .liveliness()
        .declare_subscriber(key_expr.to_owned())
        .history(true)
        .callback(move |s| {
            let alive = s.kind() == zenoh::sample::SampleKind::Put;
            if let Some(x) = f(s.key_expr().as_str(), alive) {
                tx.offer(x);
            }
        })
        .wait()
        .map_err(|e| declare("liveliness subscriber", key_expr, e))
}

/// Subscribes to the data under `key_expr`: `f(key, payload)` turns each sample into the
/// service's input, sent into `tx` (a sample `f` refuses, `None`, is dropped).
pub fn subscribe_into<T: Send + 'static>(
    session: &zenoh::Session,
    key_expr: &str,
    tx: impl Queue<T>,
    f: impl Fn(&str, Vec<u8>) -> Option<T> + Send + Sync + 'static,
) -> Result<zenoh::pubsub::Subscriber<()>, NodeError> {
    session
        .declare_subscriber(key_expr.to_owned())
        .callback(move |s| {
            if let Some(x) = f(s.key_expr().as_str(), s.payload().to_bytes().into_owned()) {
                tx.offer(x);
            }
        })
        .wait()
        .map_err(|e| declare("subscriber", key_expr, e))
}

/// As [`subscribe_into`], into a [`Bounded`] queue of its own of at most `cap` messages.
#[allow(clippy::type_complexity)]
pub fn subscribe_bounded<T: Send + 'static>(
    session: &zenoh::Session,
    key_expr: &str,
    cap: usize,
    f: impl Fn(&str, Vec<u8>) -> Option<T> + Send + Sync + 'static,
) -> Result<(zenoh::pubsub::Subscriber<()>, Receiver<T>, Bounded<T>), NodeError> {
    let (q, rx) = Bounded::new(cap);
    let sub = subscribe_into(session, key_expr, q.clone(), f)?;
    Ok((sub, rx, q))
}

/// Puts `bytes` on `key` as JSON (the encoding every stream of the contract has).
pub fn put_json(
    session: &zenoh::Session,
    key: impl Into<String>,
    bytes: Vec<u8>,
) -> zenoh::Result<()> {
    session
        .put(key.into(), bytes)
        .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
        .wait()
}

/// Puts a component's telemetry output (what [`Telemetry::update`] returns) on the keys of its
/// streams, as JSON. A put that fails is dropped: telemetry is best effort, the next beat
/// follows within a second.
pub fn publish_telemetry(
    session: &zenoh::Session,
    keys: &Keys,
    tel: &Telemetry,
    out: Vec<(Stream, Vec<u8>)>,
) {
    for (stream, b) in out {
        let _ = put_json(session, keys.sent_by(tel.sender(), stream), b);
    }
}

fn declare(what: &'static str, key: &str, e: zenoh::Error) -> NodeError {
    NodeError::Declare {
        what,
        key: key.to_owned(),
        reason: e.to_string(),
    }
}
