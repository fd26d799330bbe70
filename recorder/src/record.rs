//! The recording loop: everything under the namespace on Zenoh into the MCAP sink, with the
//! current chunk closed every `flush_every` so that a killed recorder loses at most that much.

use crate::sink::{Counts, McapSink, SinkError};
use interfaces::keys::Keys;
use interfaces::net::NetSettings;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use zenoh::Wait;

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error(transparent)]
    Sink(#[from] SinkError),
    #[error("Zenoh: {0}")]
    Zenoh(String),
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Records until `stop` is set or `duration` has passed; returns the per-channel counts.
pub fn record(
    out: &Path,
    keys: Keys,
    net: &NetSettings,
    flush_every: Duration,
    duration: Option<Duration>,
    stop: Arc<AtomicBool>,
) -> Result<Counts, RecordError> {
    let z = |e: zenoh::Error| RecordError::Zenoh(e.to_string());
    let mut config = zenoh::Config::default();
    for (k, v) in net.config_pairs() {
        config.insert_json5(&k, &v).map_err(z)?;
    }
    let session = zenoh::open(config).wait().map_err(z)?;
    let sub = session
        .declare_subscriber(keys.everything())
        .wait()
        .map_err(z)?;
    let mut meta = BTreeMap::new();
    meta.insert(
        "software_version".to_owned(),
        env!("CARGO_PKG_VERSION").to_owned(),
    );
    meta.insert("namespace".to_owned(), keys.namespace().to_owned());
    let mut sink = McapSink::create(out, keys, meta)?;
    eprintln!("recorder: recording into {}", out.display());
    let start = Instant::now();
    let mut last_flush = Instant::now();
    while !stop.load(Ordering::Relaxed) && duration.is_none_or(|d| start.elapsed() < d) {
        if let Ok(Some(sample)) = sub.recv_timeout(Duration::from_millis(20)) {
            sink.record(
                sample.key_expr().as_str(),
                &sample.payload().to_bytes(),
                now_ns(),
            )?;
            // Take whatever else is already queued before checking the clock again.
            while let Ok(Some(s)) = sub.try_recv() {
                sink.record(s.key_expr().as_str(), &s.payload().to_bytes(), now_ns())?;
            }
        }
        if last_flush.elapsed() >= flush_every {
            sink.flush()?;
            last_flush = Instant::now();
        }
    }
    drop(sub);
    let _ = session.close().wait();
    Ok(sink.finish()?)
}
