//! Live views for any browser: the Rerun web viewer, served over HTTP with a live gRPC stream of
//! the same entities and blueprint as the `.rrd`, and a Foxglove WebSocket server with the same
//! channels and schemas as the MCAP file.
//!
//! Each view runs on a thread of its own, fed from the recording loop through a bounded queue
//! that drops the newest when full and counts it. CHOICE: a slow browser must never hold up
//! the recording. Rerun's gRPC server applies back-pressure to a slow viewer, and that would
//! block `log` calls; the Foxglove server drops the oldest messages of a slow client on its own.

use crate::rerun_sink::{RerunError, RerunSink, Target};
use crate::scene::Scene;
use crate::sink::{channel_of, pose_in_frame, ChannelOf, POSE_IN_FRAME_SCHEMA};
use interfaces::codec;
use interfaces::config::Scenario;
use interfaces::keys::Keys;
use interfaces::msg::Pose;
use node::Queue as _;
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

/// (key, payload, receive time in ns).
type Item = (String, Vec<u8>, u64);

/// Messages queued between the recording loop and each view.
pub const VIEW_QUEUE: usize = 20_000;
/// The web view logs the newest state of every entity again every this many messages (about
/// 10 s of the paper scenario's four robots).
pub const SNAPSHOT_EVERY: u64 = 20_000;
/// Payload bytes queued between the recording loop and each view (camera images are large).
pub const VIEW_QUEUE_BYTES: u64 = 32 << 20;

#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    #[error(transparent)]
    Rerun(#[from] RerunError),
    #[error("the Rerun web viewer on {addr}: {why}")]
    WebViewer { addr: SocketAddr, why: String },
    #[error("the Foxglove server on {addr}: {why}")]
    Foxglove { addr: SocketAddr, why: String },
}

/// `--web`: where the viewer's page and its gRPC stream listen, and the stream's memory.
#[derive(Debug, Clone, PartialEq)]
pub struct WebSettings {
    /// The page (HTTP).
    pub addr: SocketAddr,
    /// The gRPC stream the page connects to (same address, this port).
    pub grpc_port: u16,
    /// What the gRPC server keeps for viewers that join late (bytes): the blueprint and the
    /// arena always, then the newest data that fits.
    pub memory_limit: u64,
    /// What the page keeps before dropping its oldest data (bytes), unless the browser has a
    /// setting of its own.
    pub viewer_memory_limit: u64,
    /// The newest state of every entity is logged again every this many messages.
    pub snapshot_every: u64,
    /// Each entity is sent at most this many times a second (0: every message).
    pub max_hz: f64,
}

impl WebSettings {
    /// The URL to open (`interfaces::launch::web_url`).
    pub fn url(&self) -> String {
        interfaces::launch::web_url(self.addr, self.grpc_port)
    }

    /// The host a browser reaches the page at.
    pub fn host(&self) -> String {
        interfaces::launch::view_host(self.addr)
    }
}

/// `--foxglove`: where the server listens, each client's queue, the images' rate.
#[derive(Debug, Clone, PartialEq)]
pub struct FoxgloveSettings {
    pub addr: SocketAddr,
    /// Messages queued per client; when full, the client's oldest are dropped.
    pub backlog: usize,
    /// At most this many images per second per camera channel (0: no limit).
    pub image_hz: f64,
}

impl FoxgloveSettings {
    /// The URL a Foxglove app connects to.
    pub fn url(&self) -> String {
        format!(
            "ws://{}:{}",
            interfaces::launch::view_host(self.addr),
            self.addr.port()
        )
    }
}

/// The views `args` ask for, with the defaults of `interfaces::launch` for what they leave out.
pub fn settings_of(
    args: &interfaces::launch::ViewArgs,
) -> (Option<WebSettings>, Option<FoxgloveSettings>) {
    use interfaces::launch as l;
    let mib = |m: u64| m.saturating_mul(1 << 20);
    let web = args.web.map(|addr| WebSettings {
        addr,
        grpc_port: args.web_grpc_port.unwrap_or(l::DEFAULT_WEB_GRPC_PORT),
        memory_limit: mib(args.web_memory_mb.unwrap_or(l::DEFAULT_WEB_MEMORY_MB)),
        viewer_memory_limit: mib(args
            .web_viewer_memory_mb
            .unwrap_or(l::DEFAULT_WEB_VIEWER_MEMORY_MB)),
        snapshot_every: SNAPSHOT_EVERY,
        max_hz: args.web_hz.unwrap_or(l::DEFAULT_WEB_HZ).max(0.0),
    });
    let foxglove = args.foxglove.map(|addr| FoxgloveSettings {
        addr,
        backlog: args
            .foxglove_backlog
            .unwrap_or(l::DEFAULT_FOXGLOVE_BACKLOG)
            .max(1) as usize,
        image_hz: args
            .foxglove_image_hz
            .unwrap_or(l::DEFAULT_FOXGLOVE_IMAGE_HZ)
            .max(0.0),
    });
    (web, foxglove)
}

/// A view's thread and its queue (bounded in messages and in bytes).
struct Fed {
    queue: node::Bounded<Item>,
    /// Payload bytes queued and not yet taken.
    bytes: Arc<AtomicU64>,
    /// Messages dropped because [`VIEW_QUEUE_BYTES`] were queued.
    over_bytes: AtomicU64,
    thread: Option<std::thread::JoinHandle<Counted>>,
}

impl Fed {
    fn new(queue: node::Bounded<Item>, bytes: Arc<AtomicU64>, thread: JoinHandle<Counted>) -> Fed {
        Fed {
            queue,
            bytes,
            over_bytes: AtomicU64::new(0),
            thread: Some(thread),
        }
    }

    /// Queues one message unless the queue is full in messages or in bytes (counted).
    fn offer(&self, key: &str, payload: &[u8], t: u64) {
        let n = payload.len() as u64;
        if self.bytes.load(Ordering::Relaxed).saturating_add(n) > VIEW_QUEUE_BYTES {
            self.over_bytes.fetch_add(1, Ordering::Relaxed);
            return;
        }
        let before = self.queue.dropped();
        self.queue.offer((key.to_owned(), payload.to_vec(), t));
        if self.queue.dropped() == before {
            self.bytes.fetch_add(n, Ordering::Relaxed);
        }
    }

    fn dropped(&self) -> u64 {
        self.queue.dropped() + self.over_bytes.load(Ordering::Relaxed)
    }
}

/// What a view's thread counted.
#[derive(Debug, Clone, Copy, Default)]
struct Counted {
    /// Messages the Foxglove server dropped for slow clients.
    client_dropped: u64,
    /// Messages still queued when the view stopped (not shown).
    left: u64,
}

/// The views being served.
pub struct Views {
    web: Option<(Fed, WebSettings)>,
    foxglove: Option<(Fed, FoxgloveSettings)>,
    /// The last camera image queued for Foxglove per key (ns), for its rate limit.
    last_image: HashMap<String, u64>,
    images_throttled: u64,
    web_upstream: Option<SocketAddr>,
    stop: Arc<AtomicBool>,
}

impl std::fmt::Debug for Views {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Views")
            .field("web", &self.web.as_ref().map(|w| &w.1))
            .field("foxglove", &self.foxglove.as_ref().map(|w| &w.1))
            .finish_non_exhaustive()
    }
}

/// What the views did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ViewReport {
    /// Messages the recording loop could not queue for the Rerun web view, and for Foxglove
    /// (the queue full in messages or in bytes).
    pub web_dropped: u64,
    pub foxglove_dropped: u64,
    /// Images the Foxglove rate limit left out.
    pub images_throttled: u64,
    /// Messages the Foxglove server dropped for clients that fell behind (their oldest).
    pub foxglove_client_dropped: u64,
}

impl Views {
    /// Starts the views asked for; the listeners are bound when this returns.
    pub fn start(
        web: Option<WebSettings>,
        foxglove: Option<FoxgloveSettings>,
        keys: &Keys,
        recording_name: &str,
        scenario: Option<Scenario>,
    ) -> Result<Views, ViewError> {
        let stop = Arc::new(AtomicBool::new(false));
        let (web, web_upstream) = match web {
            Some(w) if w.memory_limit.saturating_mul(4) >= w.viewer_memory_limit => {
                // A page that joins, or reloads (`page::reload_at`), takes in the whole
                // history at once and decodes it to several times its size.
                return Err(ViewError::WebViewer {
                    addr: w.addr,
                    why: format!(
                        "--web-memory-mb ({} MiB) must be under a quarter of \
                         --web-viewer-memory-mb ({} MiB): a page that joins or reloads takes \
                         in the whole history at once",
                        w.memory_limit >> 20,
                        w.viewer_memory_limit >> 20
                    ),
                });
            }
            Some(w) => {
                let (fed, up) =
                    start_web(&w, keys, recording_name, scenario.clone(), stop.clone())?;
                (Some((fed, w)), Some(up))
            }
            None => (None, None),
        };
        let foxglove = match foxglove {
            Some(f) => match start_foxglove(&f, keys, scenario, stop.clone()) {
                Ok(fed) => Some((fed, f)),
                Err(e) => {
                    // The web view started already: it stops with this error.
                    stop.store(true, Ordering::Relaxed);
                    return Err(e);
                }
            },
            None => None,
        };
        Ok(Views {
            web,
            foxglove,
            last_image: HashMap::new(),
            images_throttled: 0,
            web_upstream,
            stop,
        })
    }

    /// Logs where each view is served.
    pub fn announce(&self) {
        if let Some(w) = self.web() {
            tracing::info!("Rerun web viewer: {}", w.url());
        }
        if let Some(f) = self.foxglove() {
            tracing::info!("Foxglove WebSocket server: {}", f.url());
        }
    }

    pub fn web(&self) -> Option<&WebSettings> {
        self.web.as_ref().map(|w| &w.1)
    }

    pub fn foxglove(&self) -> Option<&FoxgloveSettings> {
        self.foxglove.as_ref().map(|f| &f.1)
    }

    /// Queues one message for every view (never blocks). Messages derived from others (a
    /// recording's scene, log and pose twins) are not: each view derives its own.
    pub fn offer(&mut self, keys: &Keys, key: &str, payload: &[u8], t: u64) {
        if crate::scene::is_derived(key) {
            return;
        }
        if let Some((fed, _)) = &self.web {
            fed.offer(key, payload, t);
        }
        if let Some((fed, f)) = &self.foxglove {
            // Images over the rate are left out before they are queued.
            if f.image_hz > 0.0 && keys.parse_camera_image(key).is_some() {
                let gap = (1e9 / f.image_hz) as u64;
                let last = self.last_image.get(key).copied();
                if last.is_some_and(|l| t < l.saturating_add(gap)) {
                    self.images_throttled += 1;
                    return;
                }
                self.last_image.insert(key.to_owned(), t);
            }
            fed.offer(key, payload, t);
        }
    }

    /// Stops the views, within [`VIEW_JOIN`] for all of them. What was still queued for a
    /// view is not shown, and is counted with its drops.
    pub fn finish(mut self) -> ViewReport {
        self.stop.store(true, Ordering::Relaxed);
        let until = std::time::Instant::now() + VIEW_JOIN;
        let mut r = ViewReport {
            images_throttled: self.images_throttled,
            ..ViewReport::default()
        };
        if let Some((mut fed, _)) = self.web.take() {
            let c = fed
                .thread
                .take()
                .and_then(|t| join_within(t, "Rerun web", until));
            r.web_dropped = fed.dropped() + c.map_or(0, |c| c.left);
        }
        if let Some((mut fed, _)) = self.foxglove.take() {
            let c = fed
                .thread
                .take()
                .and_then(|t| join_within(t, "Foxglove", until));
            r.foxglove_dropped = fed.dropped() + c.map_or(0, |c| c.left);
            r.foxglove_client_dropped = c.map_or(0, |c| c.client_dropped);
        }
        r
    }

    /// Where Rerun's server listens behind the gate (loopback): for a native client, as tests
    /// use it.
    pub fn web_upstream(&self) -> Option<SocketAddr> {
        self.web_upstream
    }
}

impl Drop for Views {
    /// Views dropped without `finish` (an error in the recording loop) stop too.
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// Takes items until `stop` is set; what is still queued then is left, and counted: a view
/// that fell behind must not hold up the end of the recording.
fn drain(
    rx: &Receiver<Item>,
    stop: &AtomicBool,
    bytes: &AtomicU64,
    mut f: impl FnMut(Item),
) -> u64 {
    while !stop.load(Ordering::Relaxed) {
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(item) => {
                bytes.fetch_sub(item.1.len() as u64, Ordering::Relaxed);
                f(item)
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return 0,
        }
    }
    rx.try_iter().count() as u64
}

/// How long the end of a recording waits for the views' threads, all together (a stalled
/// viewer can hold Rerun's sender); past it a thread is left to the process's exit.
const VIEW_JOIN: Duration = Duration::from_secs(3);

/// Joins `t` by `until`; its result, or None.
fn join_within<T>(t: JoinHandle<T>, what: &str, until: std::time::Instant) -> Option<T> {
    while !t.is_finished() {
        if std::time::Instant::now() >= until {
            tracing::info!("the {what} view did not stop within {VIEW_JOIN:?}: left running");
            return None;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    t.join().ok()
}

fn start_web(
    w: &WebSettings,
    keys: &Keys,
    recording_name: &str,
    scenario: Option<Scenario>,
    stop: Arc<AtomicBool>,
) -> Result<(Fed, SocketAddr), ViewError> {
    let bad = |why: String| ViewError::WebViewer { addr: w.addr, why };
    // Rerun's server, on loopback behind the gate (`crate::gate`): browsers reach the gate,
    // which lets only reads through. Rerun binds on a thread of its own and only logs a
    // failure, so its port is one the system just handed out.
    let upstream = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map_err(|e| bad(format!("no loopback port for the stream: {e}")))?;
    let gate = crate::gate::Gate::serve(
        SocketAddr::new(w.addr.ip(), w.grpc_port),
        upstream,
        stop.clone(),
    )
    .map_err(|e| {
        bad(format!(
            "its gRPC port {} is not free ({e}); give another with --web-grpc-port",
            w.grpc_port
        ))
    })?;
    let target = Target::Serve {
        bind_ip: "127.0.0.1".into(),
        port: upstream.port(),
        memory_limit: w.memory_limit,
        // A page loaded from a LAN name or address has that origin: with a bind beyond
        // loopback every origin may read the stream, which anyone reaching the address can
        // read anyway.
        origins: if w.addr.ip().is_loopback() {
            Vec::new()
        } else {
            vec!["*".into()]
        },
    };
    let mut sink = RerunSink::open(&[target], recording_name, scenario)?
        .keeping_latest()
        .present_floor()
        .at_most_hz(w.max_hz);
    let page = crate::page::Page::serve(w.addr, w.grpc_port, w.viewer_memory_limit, stop.clone())
        .map_err(|e| bad(e.to_string()))?;
    let snapshot_every = w.snapshot_every.max(1);
    let (queue, rx) = node::Bounded::<Item>::new(VIEW_QUEUE);
    let keys = keys.clone();
    let bytes = Arc::new(AtomicU64::new(0));
    let queued = bytes.clone();
    let thread = std::thread::Builder::new()
        .name("rerun-web".into())
        .spawn(move || {
            let (_page, _gate) = (page, gate);
            let mut taken = 0u64;
            let left = drain(&rx, &stop, &queued, |(key, payload, t)| {
                if let Err(e) = sink.ingest_key(&keys, &key, &payload, t) {
                    tracing::debug!("web view: {key}: {e}");
                }
                // The stream's history drops its oldest first, whatever the entity: every so
                // often the newest state of every entity is logged again, so that a viewer
                // that joins late finds all of it in the history.
                taken += 1;
                if taken.is_multiple_of(snapshot_every) {
                    if let Err(e) = sink.snapshot() {
                        tracing::debug!("web view: snapshot: {e}");
                    }
                }
            });
            let _ = sink.finish();
            Counted {
                left,
                ..Counted::default()
            }
        })
        .map_err(|e| bad(e.to_string()))?;
    Ok((Fed::new(queue, bytes, thread), upstream))
}

/// A Foxglove channel of a key, and its pose twin.
struct FoxChannel {
    raw: Arc<foxglove::RawChannel>,
    twin: Option<Arc<foxglove::RawChannel>>,
}

fn start_foxglove(
    f: &FoxgloveSettings,
    keys: &Keys,
    scenario: Option<Scenario>,
    stop: Arc<AtomicBool>,
) -> Result<Fed, ViewError> {
    let bad = |why: String| ViewError::Foxglove { addr: f.addr, why };
    let ctx = foxglove::Context::new();
    let server = foxglove::WebSocketServer::new()
        .name("adrfc")
        .context(&ctx)
        .bind(f.addr.ip().to_string(), f.addr.port())
        .message_backlog_size(f.backlog.max(1))
        .start_blocking()
        .map_err(|e| bad(e.to_string()))?;
    let (queue, rx) = node::Bounded::<Item>::new(VIEW_QUEUE);
    let keys = keys.clone();
    let bytes = Arc::new(AtomicU64::new(0));
    let queued = bytes.clone();
    let thread = std::thread::Builder::new()
        .name("foxglove".into())
        .spawn(move || {
            let mut channels: HashMap<String, Option<FoxChannel>> = HashMap::new();
            let mut derived: HashMap<&'static str, Option<Arc<foxglove::RawChannel>>> =
                HashMap::new();
            let mut scene = Scene::new(keys.clone(), scenario);
            let left = drain(&rx, &stop, &queued, |(key, payload, t)| {
                let meta = foxglove::PartialMetadata::with_log_time(t);
                let ch = channels
                    .entry(key.clone())
                    .or_insert_with(|| fox_channel(&ctx, &keys, &key));
                if let Some(ch) = ch {
                    ch.raw.log_with_meta(&payload, meta);
                    if let Some(twin) = &ch.twin {
                        if let Ok(p) = codec::decode::<Pose>(&payload) {
                            twin.log_with_meta(&pose_in_frame(&p), meta);
                        }
                    }
                }
                for d in scene.take(&key, &payload, t) {
                    let ch = derived.entry(d.topic).or_insert_with(|| {
                        fox_build(&ctx, d.topic, crate::scene::schema_of(d.topic))
                    });
                    if let Some(ch) = ch {
                        ch.log_with_meta(&d.payload, meta);
                    }
                }
            });
            let client_dropped = server.dropped_messages();
            let _ = server.stop();
            Counted {
                client_dropped,
                left,
            }
        })
        .map_err(|e| bad(e.to_string()))?;
    Ok(Fed::new(queue, bytes, thread))
}

/// A JSON channel on `topic` with its JSON Schema (name, text); none when it cannot be made.
fn fox_build(
    ctx: &Arc<foxglove::Context>,
    topic: &str,
    schema: Option<(String, String)>,
) -> Option<Arc<foxglove::RawChannel>> {
    foxglove::ChannelBuilder::new(topic)
        .context(ctx)
        .message_encoding("json")
        .schema(
            schema.map(|(name, text)| foxglove::Schema::new(name, "jsonschema", text.into_bytes())),
        )
        .build_raw()
        .map_err(|e| tracing::warn!("Foxglove channel {topic}: {e}"))
        .ok()
}

/// The channel of `key` as the MCAP file has it (JSON with its JSON Schema, a
/// `foxglove.PoseInFrame` twin for poses); none when it cannot be made.
fn fox_channel(ctx: &Arc<foxglove::Context>, keys: &Keys, key: &str) -> Option<FoxChannel> {
    let ChannelOf { schema, twin } = channel_of(keys, key);
    let raw = fox_build(ctx, key, schema)?;
    let twin = if twin {
        fox_build(
            ctx,
            &format!("{key}/foxglove"),
            Some((
                "foxglove.PoseInFrame".into(),
                POSE_IN_FRAME_SCHEMA.to_owned(),
            )),
        )
    } else {
        None
    };
    Some(FoxChannel { raw, twin })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_history_of_a_quarter_of_the_pages_limit_or_more_is_refused() {
        let web = WebSettings {
            addr: "127.0.0.1:1".parse().unwrap(),
            grpc_port: 1,
            memory_limit: 256 << 20,
            viewer_memory_limit: 1 << 30,
            snapshot_every: SNAPSHOT_EVERY,
            max_hz: 10.0,
        };
        let Err(e) = Views::start(Some(web), None, &Keys::default(), "x", None) else {
            panic!("a page that reloads would take in a history of its whole limit");
        };
        let e = e.to_string();
        assert!(
            e.contains("--web-memory-mb (256 MiB)")
                && e.contains("--web-viewer-memory-mb (1024 MiB)"),
            "{e}"
        );
    }

    #[test]
    fn camera_images_over_the_rate_are_left_out_before_they_are_queued() {
        let addr = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .unwrap();
        let f = FoxgloveSettings {
            addr,
            backlog: 16,
            image_hz: 2.0,
        };
        let keys = Keys::default();
        let mut views = Views::start(None, Some(f), &keys, "t", None).unwrap();
        // 10 images a second for a second, on two cameras, and poses, which are not limited.
        for k in 0..10u64 {
            let t = k * 100_000_000;
            for camera in [0u16, 1] {
                views.offer(&keys, &keys.camera_image(camera), b"{}", t);
            }
            views.offer(
                &keys,
                &keys.robot(interfaces::RobotId(1), interfaces::keys::Stream::Pose),
                b"{}",
                t,
            );
        }
        let r = views.finish();
        // Per camera: sent at 0 and 0.5 s, the other 8 left out.
        assert_eq!(r.images_throttled, 16);
        // Queued: 4 images and 10 poses; what the view had not shown when it stopped is
        // counted as dropped, and no more.
        assert!(r.foxglove_dropped <= 14, "{r:?}");
    }
}
