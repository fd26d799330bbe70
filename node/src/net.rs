//! The network half of the runtime.

use interfaces::keys::{Keys, Stream};
use interfaces::net::NetSettings;
use std::sync::atomic::AtomicBool;
use std::sync::mpsc::Sender;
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

/// Subscribes to the liveliness tokens under `key_expr`, the ones already there included:
/// `f(key, alive)` turns each appearance (`true`) or disappearance (`false`) into the service's
/// input, sent into `tx` (a token `f` is not interested in, `None`, is dropped).
pub fn liveliness_into<T: Send + 'static>(
    session: &zenoh::Session,
    key_expr: &str,
    tx: Sender<T>,
    f: impl Fn(&str, bool) -> Option<T> + Send + Sync + 'static,
) -> Result<zenoh::pubsub::Subscriber<()>, NodeError> {
    session
        .liveliness()
        .declare_subscriber(key_expr.to_owned())
        .history(true)
        .callback(move |s| {
            let alive = s.kind() == zenoh::sample::SampleKind::Put;
            if let Some(x) = f(s.key_expr().as_str(), alive) {
                let _ = tx.send(x);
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
    tx: Sender<T>,
    f: impl Fn(&str, Vec<u8>) -> Option<T> + Send + Sync + 'static,
) -> Result<zenoh::pubsub::Subscriber<()>, NodeError> {
    session
        .declare_subscriber(key_expr.to_owned())
        .callback(move |s| {
            if let Some(x) = f(s.key_expr().as_str(), s.payload().to_bytes().into_owned()) {
                let _ = tx.send(x);
            }
        })
        .wait()
        .map_err(|e| declare("subscriber", key_expr, e))
}

/// As [`subscribe_into`], into a queue of its own of at most `cap` messages: when the receiver
/// falls behind, newer messages are dropped rather than queued without bound (the callback
/// never blocks Zenoh).
pub fn subscribe_bounded<T: Send + 'static>(
    session: &zenoh::Session,
    key_expr: &str,
    cap: usize,
    f: impl Fn(&str, Vec<u8>) -> Option<T> + Send + Sync + 'static,
) -> Result<(zenoh::pubsub::Subscriber<()>, std::sync::mpsc::Receiver<T>), NodeError> {
    let (tx, rx) = std::sync::mpsc::sync_channel(cap);
    let sub = session
        .declare_subscriber(key_expr.to_owned())
        .callback(move |s| {
            if let Some(x) = f(s.key_expr().as_str(), s.payload().to_bytes().into_owned()) {
                let _ = tx.try_send(x);
            }
        })
        .wait()
        .map_err(|e| declare("subscriber", key_expr, e))?;
    Ok((sub, rx))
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
        let _ = session
            .put(keys.sent_by(tel.sender(), stream), b)
            .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
            .wait();
    }
}

fn declare(what: &'static str, key: &str, e: zenoh::Error) -> NodeError {
    NodeError::Declare {
        what,
        key: key.to_owned(),
        reason: e.to_string(),
    }
}
