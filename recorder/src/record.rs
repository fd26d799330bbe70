//! The recording loop: everything under the namespace on Zenoh into the MCAP sink (and the Rerun
//! targets), with the current chunk closed every `flush_every` so that a killed recorder loses
//! at most that much, files rolled over by size or duration, and a free-disk guard.
//!
//! Messages go from Zenoh's callback into a bounded queue that the writer drains. Named choice:
//! when the queue is full the message is dropped and counted (Zenoh's own reception is never
//! blocked by a slow disk), and the count is reported at the end and on every file roll-over.

use crate::rerun_sink::{RerunError, RerunSink, Target};
use crate::ros2_face::{Bag, Feed, Live, Ros2Error};
use crate::sink::{Counts, McapSink, SinkError};
use interfaces::config::{Ros2Params, Scenario};
use interfaces::keys::Keys;
use interfaces::net::NetSettings;
use interfaces::telemetry::{counters, ComponentState, Telemetry};
use interfaces::{Component, Sender, Stamp};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::RecvTimeoutError;
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::Wait;

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error(transparent)]
    Sink(#[from] SinkError),
    #[error(transparent)]
    Rerun(#[from] RerunError),
    #[error("ROS 2: {0}")]
    Ros2(#[from] Ros2Error),
    #[error(transparent)]
    View(#[from] crate::views::ViewError),
    #[error("the ROS 2 face and the ros2 profile need the scenario (--scenario)")]
    NoScenario,
    #[error("Zenoh: {0}")]
    Zenoh(String),
}

/// What a recording file holds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Profile {
    /// The stack's JSON messages on their keys, with their JSON Schemas (what `fleet report`,
    /// `fleet resim`, `convert` and `replay` read).
    #[default]
    Json,
    /// The ros2 profile: the ROS 2 face's CDR messages with ros2msg schemas, as rosbag2
    /// writes them (`ros2 bag play` plays it).
    Ros2,
}

/// When to roll over to the next numbered file.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Split {
    /// Bytes on disk of the current file.
    pub size: Option<u64>,
    pub duration: Option<Duration>,
}

impl Split {
    pub fn active(&self) -> bool {
        self.size.is_some() || self.duration.is_some()
    }
}

/// Everything `record` needs besides the network.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    pub out: PathBuf,
    pub keys: Keys,
    pub flush_every: Duration,
    /// Stop after this long (None: until `stop`).
    pub duration: Option<Duration>,
    pub split: Split,
    /// Stop cleanly when the free space of the output's file system falls below this (bytes).
    pub min_free: u64,
    /// Metadata record of every file (see [`crate::sink::metadata`]).
    pub metadata: BTreeMap<String, String>,
    pub rerun: Vec<Target>,
    /// Scenario for the Rerun mapping (edges, limits, f_d).
    pub scenario: Option<Scenario>,
    /// Capacity of the queue between Zenoh and the writer (messages).
    pub queue: usize,
    /// What the files hold.
    pub profile: Profile,
    /// The ROS 2 face to publish live, if any.
    pub ros2: Option<Ros2Params>,
    /// The Rerun web viewer to serve, if any.
    pub web: Option<crate::views::WebSettings>,
    /// The Foxglove WebSocket server, if any.
    pub foxglove: Option<crate::views::FoxgloveSettings>,
}

/// What a recording did.
#[derive(Debug, Clone, Default)]
pub struct RecordReport {
    /// Messages per channel over all files.
    pub counts: Counts,
    pub files: Vec<PathBuf>,
    /// Messages dropped because the queue was full.
    pub dropped: u64,
    /// Why recording stopped before `stop` or `duration`, if it did (low disk space).
    pub stopped: Option<String>,
    /// Entries logged to Rerun.
    pub rerun_entries: u64,
    /// Samples the live ROS 2 face put, and those whose put failed.
    pub ros2_sent: u64,
    pub ros2_failed: u64,
    /// What the browser views dropped.
    pub views: crate::views::ViewReport,
}

fn now_ns() -> u64 {
    interfaces::clock::system_stamp().0
}

/// `<stem>-<n>.mcap` beside `out` (three digits, so that the files sort).
pub fn numbered(out: &Path, n: usize) -> PathBuf {
    let stem = out
        .file_stem()
        .map_or_else(|| "recording".into(), |s| s.to_string_lossy().into_owned());
    let ext = out
        .extension()
        .map_or_else(|| "mcap".into(), |s| s.to_string_lossy().into_owned());
    out.with_file_name(format!("{stem}-{n:03}.{ext}"))
}

/// Free bytes for unprivileged users on the file system holding `path` (its directory).
pub fn free_bytes(path: &Path) -> Option<u64> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let st = nix::sys::statvfs::statvfs(dir).ok()?;
    Some(st.blocks_available() as u64 * st.fragment_size() as u64)
}

/// One file being written, in either profile.
enum FileSink {
    Json(McapSink),
    Ros2(Bag),
}

impl FileSink {
    fn create(opts: &RecordOptions, path: &Path) -> Result<FileSink, RecordError> {
        Ok(match opts.profile {
            Profile::Json => FileSink::Json(
                McapSink::create(path, opts.keys.clone(), opts.metadata.clone())?.with_scene(
                    crate::scene::Scene::new(opts.keys.clone(), opts.scenario.clone()),
                ),
            ),
            Profile::Ros2 => FileSink::Ros2(Bag::create(path, opts.metadata.clone())?),
        })
    }

    fn flush(&mut self) -> Result<(), RecordError> {
        match self {
            FileSink::Json(s) => s.flush()?,
            FileSink::Ros2(b) => b.flush()?,
        }
        Ok(())
    }

    fn finish(self) -> Result<Counts, RecordError> {
        Ok(match self {
            FileSink::Json(s) => s.finish()?,
            FileSink::Ros2(b) => Counts {
                messages: b.finish()?,
            },
        })
    }
}

struct Rolling {
    opts: RecordOptions,
    sink: Option<FileSink>,
    /// The ros2 profile's face (its state outlives each file).
    feed: Option<Feed>,
    path: PathBuf,
    opened: Instant,
    index: usize,
    report: RecordReport,
}

impl Rolling {
    fn open(opts: RecordOptions) -> Result<Rolling, RecordError> {
        let path = if opts.split.active() {
            numbered(&opts.out, 0)
        } else {
            opts.out.clone()
        };
        let feed = match opts.profile {
            Profile::Json => None,
            Profile::Ros2 => {
                let s = opts.scenario.clone().ok_or(RecordError::NoScenario)?;
                let (domain, prefix) = opts
                    .ros2
                    .as_ref()
                    .map_or((0, interfaces::config::DEFAULT_ROS2_PREFIX), |r| {
                        (r.domain_id, r.prefix.as_str())
                    });
                // A file carries no tokens or GIDs: no session id enters it.
                Some(Feed::new(s, opts.keys.clone(), domain, prefix, "0"))
            }
        };
        let sink = FileSink::create(&opts, &path)?;
        let mut report = RecordReport::default();
        report.files.push(path.clone());
        Ok(Rolling {
            opts,
            sink: Some(sink),
            feed,
            path,
            opened: Instant::now(),
            index: 0,
            report,
        })
    }

    fn sink(&mut self) -> &mut FileSink {
        self.sink.as_mut().expect("a sink is open until finish")
    }

    /// Records one message received at `t` (ns).
    fn record(&mut self, key: &str, payload: &[u8], t: u64) -> Result<(), RecordError> {
        match self.sink.as_mut().expect("a sink is open until finish") {
            FileSink::Json(s) => s.record(key, payload, t)?,
            FileSink::Ros2(b) => {
                if let Some(f) = self.feed.as_mut() {
                    for s in f.take(key, payload, t as i64) {
                        b.write(&s, t, t)?;
                    }
                }
            }
        }
        Ok(())
    }

    fn close_current(&mut self) -> Result<(), RecordError> {
        if let Some(s) = self.sink.take() {
            for (k, v) in s.finish()?.messages {
                *self.report.counts.messages.entry(k).or_insert(0) += v;
            }
        }
        Ok(())
    }

    /// Closes the current chunk, reads the free disk space into `free_mb`, and says why
    /// recording must stop when it fell below `min_free`; else rolls over when due.
    fn flush_and_check(
        &mut self,
        min_free: u64,
        dropped: u64,
        free_mb: &mut f64,
    ) -> Result<Option<String>, RecordError> {
        self.sink().flush()?;
        if let Some(free) = free_bytes(&self.path) {
            *free_mb = (free >> 20) as f64;
            if free < min_free {
                return Ok(Some(format!(
                    "free disk space on the file system of {} fell to {} MiB, below the \
                     --min-free-mb limit of {} MiB; recording stopped",
                    self.path.display(),
                    free >> 20,
                    min_free >> 20
                )));
            }
        }
        self.maybe_roll(dropped)?;
        Ok(None)
    }

    /// Rolls over when the current file is past its size or age.
    fn maybe_roll(&mut self, dropped: u64) -> Result<(), RecordError> {
        let split = self.opts.split;
        let big = split
            .size
            .is_some_and(|max| std::fs::metadata(&self.path).is_ok_and(|m| m.len() >= max));
        let old = split.duration.is_some_and(|d| self.opened.elapsed() >= d);
        if !(big || old) {
            return Ok(());
        }
        self.close_current()?;
        self.index += 1;
        self.path = numbered(&self.opts.out, self.index);
        self.sink = Some(FileSink::create(&self.opts, &self.path)?);
        self.opened = Instant::now();
        self.report.files.push(self.path.clone());
        tracing::info!(
            "now writing {} ({dropped} dropped so far)",
            self.path.display()
        );
        Ok(())
    }
}

/// Opens a Zenoh session with the given network settings (record and replay).
pub fn open_session(net: &NetSettings) -> Result<zenoh::Session, RecordError> {
    node::open(net).map_err(|e| RecordError::Zenoh(e.to_string()))
}

/// Shows one received message in Rerun, when there is a Rerun sink.
fn show(
    rerun: Option<&mut RerunSink>,
    keys: &Keys,
    key: &str,
    payload: &[u8],
    t: u64,
) -> Result<(), RerunError> {
    match rerun {
        Some(r) => r.ingest_key(keys, key, payload, t).map(|_| ()),
        None => Ok(()),
    }
}

/// (key, payload, receive time in ns).
type Item = (String, Vec<u8>, u64);

/// The recorder's status counters.
fn status_counters(
    messages: u64,
    dropped: u64,
    bytes: u64,
    free_mb: f64,
) -> [(&'static str, f64); 4] {
    [
        ("messages", messages as f64),
        ("dropped", dropped as f64),
        ("bytes", bytes as f64),
        ("free_disk_mb", free_mb),
    ]
}

/// Any message's header (every message has one).
#[derive(serde::Deserialize)]
struct HeaderOnly {
    header: interfaces::Header,
}

/// The recorder's telemetry: published from the recording loop (system 0).
struct Beat<'a> {
    session: &'a zenoh::Session,
    keys: &'a Keys,
    tel: Telemetry,
    up: Instant,
}

impl Beat<'_> {
    fn tick(&mut self, state: ComponentState, reason: String, c: [(&str, f64); 4]) {
        let now = self.up.elapsed().as_secs_f64();
        let out = self
            .tel
            .update(now, Stamp(now_ns()), state, reason, || counters(c));
        node::publish_telemetry(self.session, self.keys, &self.tel, out);
    }
}

/// The live ROS 2 face `opts` ask for, declared on `session`.
fn live_face(opts: &RecordOptions, session: &zenoh::Session) -> Result<Option<Live>, RecordError> {
    let Some(r) = &opts.ros2 else {
        return Ok(None);
    };
    let s = opts.scenario.clone().ok_or(RecordError::NoScenario)?;
    Ok(Some(Live::declare(
        session,
        s,
        opts.keys.clone(),
        r.domain_id,
        &r.prefix,
    )?))
}

/// Records until `stop` is set, `opts.duration` has passed or free disk space runs low.
pub fn record(
    opts: RecordOptions,
    net: &NetSettings,
    stop: Arc<AtomicBool>,
) -> Result<RecordReport, RecordError> {
    let recording_name = opts
        .out
        .file_stem()
        .map_or_else(|| "recording".into(), |s| s.to_string_lossy().into_owned());
    let mut rerun = (!opts.rerun.is_empty())
        .then(|| RerunSink::open(&opts.rerun, &recording_name, opts.scenario.clone()))
        .transpose()?;
    let session = open_session(net)?;
    let (queue, rx) = node::Bounded::<Item>::new(opts.queue);
    let zn = |e: node::NodeError| RecordError::Zenoh(e.to_string());
    let sub = node::subscribe_into(&session, &opts.keys.everything(), queue.clone(), |k, b| {
        Some((k.to_owned(), b, now_ns()))
    })
    .map_err(zn)?;
    // Liveliness tokens (present ones first): recorded on their keys, lost peers shown in Rerun.
    let alive = node::liveliness_into(
        &session,
        &opts.keys.liveliness_all(),
        queue.clone(),
        |k, up| {
            Some((
                k.to_owned(),
                crate::sink::liveliness_payload(up).to_vec(),
                now_ns(),
            ))
        },
    )
    .map_err(zn)?;
    let keys = opts.keys.clone();
    let (flush_every, duration, min_free) = (opts.flush_every, opts.duration, opts.min_free);
    let mut face = live_face(&opts, &session)?;
    let face_of = opts.ros2.clone();
    // Bound before the token: once the recorder is announced, its views are listening.
    let mut views = crate::views::Views::start(
        opts.web.clone(),
        opts.foxglove.clone(),
        &keys,
        &recording_name,
        opts.scenario.clone(),
    )?;
    let mut files = Rolling::open(opts)?;
    // Announced once the file is open and every subscription is in place: a launcher waiting
    // for it knows that from now on everything is recorded.
    let token = node::token(
        &session,
        &keys.liveliness(0, interfaces::Component::Recorder),
    )
    .map_err(|e| RecordError::Zenoh(e.to_string()))?;
    tracing::info!("recording into {}", files.path.display());
    views.announce();
    if let Some(r) = face_of {
        tracing::info!(
            "ROS 2 face on domain {}: a node adrfc, robot i's topics under /{}<i>",
            r.domain_id,
            r.prefix
        );
    }
    let start = Instant::now();
    let mut last_flush = Instant::now();
    let mut stopped = None;
    let mut beat = Beat {
        session: &session,
        keys: &keys,
        tel: Telemetry::new(
            Sender {
                system: 0,
                component: Component::Recorder,
            },
            0.0,
        ),
        up: Instant::now(),
    };
    let (mut messages, mut bytes) = (0u64, 0u64);
    let mut free_mb = free_bytes(&files.path).map_or(-1.0, |b| (b >> 20) as f64);
    while !stop.load(Ordering::Relaxed) && duration.is_none_or(|d| start.elapsed() < d) {
        let reason = format!("recording into {}", files.path.display());
        let c = status_counters(messages, queue.dropped(), bytes, free_mb);
        beat.tick(ComponentState::Active, reason, c);
        match rx.recv_timeout(Duration::from_millis(20)) {
            Ok(first) => {
                // Take whatever else is already queued before checking the clock again.
                for (key, payload, t) in std::iter::once(first).chain(rx.try_iter()) {
                    messages += 1;
                    bytes += payload.len() as u64;
                    // The recorder hears everything: it counts every sender's link per stream.
                    if let Some((robot, stream)) = keys.parse_robot(&key) {
                        if let Ok(h) = serde_json::from_slice::<HeaderOnly>(&payload) {
                            let name = format!("{robot}/{}", stream.as_str());
                            beat.tel.links.observe_named(&h.header, &name);
                        }
                    }
                    files.record(&key, &payload, t)?;
                    show(rerun.as_mut(), &keys, &key, &payload, t)?;
                    if let Some(f) = face.as_mut() {
                        f.take(&key, &payload, t as i64);
                    }
                    views.offer(&keys, &key, &payload, t);
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        if last_flush.elapsed() >= flush_every {
            last_flush = Instant::now();
            stopped = files.flush_and_check(min_free, queue.dropped(), &mut free_mb)?;
            if stopped.is_some() {
                break;
            }
        }
    }
    let reason = stopped.clone().unwrap_or_else(|| "stopping".into());
    let c = status_counters(messages, queue.dropped(), bytes, free_mb);
    beat.tick(ComponentState::Poweroff, reason, c);
    drop(beat);
    let (ros2_sent, ros2_failed) = face.as_ref().map_or((0, 0), |f| (f.sent, f.failed));
    drop(face);
    let _ = token.undeclare().wait();
    drop(sub);
    drop(alive);
    let _ = session.close().wait();
    // What was queued before the subscriber went away is still recorded.
    for (key, payload, t) in rx.try_iter() {
        files.record(&key, &payload, t)?;
        show(rerun.as_mut(), &keys, &key, &payload, t)?;
    }
    files.close_current()?;
    // After the file is closed: a view that fell behind cannot cost the recording its end.
    let view_report = views.finish();
    let mut report = files.report;
    report.dropped = queue.dropped();
    report.stopped = stopped;
    report.ros2_sent = ros2_sent;
    report.ros2_failed = ros2_failed;
    report.views = view_report;
    if let Some(r) = rerun {
        report.rerun_entries = r.finish()?;
    }
    Ok(report)
}
