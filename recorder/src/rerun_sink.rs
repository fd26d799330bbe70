//! Rerun output: the shapes of [`crate::visual`] as archetypes, on the `step` and `time`
//! timelines, to a `.rrd` file, a running viewer (`--rerun-connect`) or a spawned one
//! (`--rerun-spawn`), with a blueprint sent from code.

use crate::sink::liveliness_payload;
use crate::visual::{Entry, Frame, Level, Mapper, PathShape, Shape};
use interfaces::config::Scenario;
use interfaces::keys::{Keys, Stream};
use interfaces::RobotId;
use rerun::blueprint::components::{PanelState, PlayState};
use rerun::blueprint::{
    Blueprint, BlueprintActivation, BlueprintPanel, ContainerLike, Horizontal, SelectionPanel,
    Spatial2DView, Tabs, TextLogView, TimePanel, TimeSeriesView, Vertical,
};
use rerun::datatypes::{TimeInt, TimeRange, TimeRangeBoundary, VisibleTimeRange};
use rerun::external::re_sdk_types::blueprint::archetypes::VisibleTimeRanges;
use rerun::log::{ChunkBatcherConfig, LogMsg};
use rerun::{RecordingStream, RecordingStreamBuilder};
use std::path::Path;

/// The application id the viewer groups recordings under.
pub const APP_ID: &str = "adrfc";

#[derive(Debug, thiserror::Error)]
pub enum RerunError {
    #[error("Rerun: {0}")]
    Stream(#[from] rerun::RecordingStreamError),
    #[error("Rerun file {path}: {source}")]
    File {
        path: String,
        #[source]
        source: rerun::sink::FileSinkError,
    },
    #[error("Rerun flush: {0}")]
    Flush(String),
}

/// Where Rerun data goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Target {
    File(std::path::PathBuf),
    /// A viewer's gRPC proxy, e.g. `rerun+http://127.0.0.1:9876/proxy`.
    Connect(String),
    /// Start the `rerun` viewer (on PATH) and connect to it.
    Spawn,
    /// Serve a gRPC stream that viewers connect to (the web viewer's page among them),
    /// keeping at most `memory_limit` bytes of history for viewers that join late.
    Serve {
        bind_ip: String,
        port: u16,
        memory_limit: u64,
        /// Browser origins allowed besides localhost (`http://host:*`).
        origins: Vec<String>,
    },
}

/// How much of the past a live view's plots show: the last minute before the time cursor.
/// A plot of the whole run costs the viewer more with every frame; a file's view keeps the
/// whole run.
pub const LIVE_WINDOW_S: f64 = 60.0;

/// The step (s) the window's `step` range assumes when no scenario names one: the camera's
/// 20 Hz of the shipped scenarios.
const WINDOW_TS_WITHOUT_SCENARIO: f64 = 0.05;

/// How long a served stream gathers rows into chunks before it sends them (the SDK's default
/// for a live stream is 8 ms: a chunk per row, about a thousand a second here). The web viewer
/// ingests whole chunks, and one a second per entity is what a viewer without a GPU kept up
/// with; the view lags by up to this much.
pub const LIVE_FLUSH_S: f64 = 1.0;

/// A live view's trails and reference paths: the last minute of poses at the camera's 20 Hz
/// (as the plots' LIVE_WINDOW_S), shown again once a second. Each showing carries the whole
/// path and stays in the stream's history for viewers that join late: a file's paths, 4000
/// points twice a second, are 512 kB a second for the four robots' trails and references.
pub const LIVE_PATHS: PathShape = PathShape {
    points: 1200,
    every: 20,
};

fn live_batches() -> ChunkBatcherConfig {
    ChunkBatcherConfig {
        flush_tick: std::time::Duration::from_secs_f64(LIVE_FLUSH_S),
        ..ChunkBatcherConfig::LOW_LATENCY
    }
}

/// The viewer layout: the floor on the left (the camera's images in a second tab); E_f, the
/// per-quantity plots and the events on the right. The floor view's origin is the root, so that
/// the mirror logged at `world` (the floor's y axis is up, a 2D view's is down) applies; the
/// blueprint and selection panels start collapsed, and the time cursor follows the data to its
/// end. Also the blueprint paths of the plots (`view/<id>`), for their visible time ranges.
pub fn blueprint() -> (Blueprint, Vec<String>) {
    let mut plot_paths = Vec::new();
    let mut plots = |name: &str, origin: &str| {
        let view: ContainerLike = TimeSeriesView::new(name).with_origin(origin).into();
        if let ContainerLike::View(v) = &view {
            plot_paths.push(v.blueprint_path().to_string());
        }
        view
    };
    let formation = plots("formation error E_f", "/plots/formation");
    let tabs = [
        plots("tracking errors", "/plots/error"),
        plots("disturbance f_d and estimate", "/plots/disturbance"),
        plots("inputs v_a, w_a and limits", "/plots/input"),
        plots("solver", "/plots/solver"),
    ];
    let bp = Blueprint::new(Horizontal::new([
        // The camera's images (pixels, y down) with the detected tags, in a tab of their own.
        Tabs::new([
            Spatial2DView::new("floor (x right, y up)")
                .with_origin("/")
                .with_contents(["+ /world/**"])
                .into(),
            Spatial2DView::new("camera").with_origin("/camera").into(),
        ])
        .into(),
        Vertical::new([
            formation,
            Tabs::new(tabs).into(),
            TextLogView::new("events").with_origin("/events").into(),
        ])
        .into(),
    ]))
    .with_blueprint_panel(BlueprintPanel::new().with_state(PanelState::Collapsed))
    .with_selection_panel(SelectionPanel::new().with_state(PanelState::Collapsed))
    .with_time_panel(
        TimePanel::new()
            .with_timeline("step")
            .with_play_state(PlayState::Following),
    );
    (bp, plot_paths)
}

/// The visible time range of a plot showing the last `window` seconds before the cursor, on
/// both timelines (`step` of `ts` seconds, `time` in nanoseconds).
fn last_seconds(window: f64, ts: f64) -> VisibleTimeRanges {
    let range = |timeline: &str, back: i64| VisibleTimeRange {
        timeline: timeline.into(),
        range: TimeRange {
            start: TimeRangeBoundary::CursorRelative(TimeInt(-back)),
            end: TimeRangeBoundary::AT_CURSOR,
        },
    };
    VisibleTimeRanges::new([
        range("step", (window / ts).ceil() as i64),
        range("time", (window * 1e9) as i64),
    ])
}

/// Sends the blueprint to `rec`. With `window` (s), the plots show only that much of the past
/// (`last_seconds`, with the step of `ts` seconds).
///
/// The SDK's blueprint builder sets no view property but a graph's, so its messages are
/// captured in memory and the plots' ranges are added to the same blueprint store before it is
/// sent and activated.
fn send_blueprint(rec: &RecordingStream, window: Option<f64>, ts: f64) -> Result<(), RerunError> {
    let (bp, plot_paths) = blueprint();
    let (mem, storage) = RecordingStreamBuilder::new(APP_ID).memory()?;
    bp.send(&mem, BlueprintActivation::default())?;
    let mut msgs = Vec::new();
    let mut activation = None;
    for m in storage.take() {
        match m {
            LogMsg::BlueprintActivationCommand(c) => activation = Some(c),
            m if m.store_id().is_blueprint() => msgs.push(m),
            _ => {}
        }
    }
    let Some(activation) = activation else {
        return Err(RerunError::Flush("the blueprint was not captured".into()));
    };
    if let Some(window) = window {
        let id = activation.blueprint_id.clone();
        let (extra, storage) = RecordingStreamBuilder::new(id.application_id().clone())
            .recording_id(id.recording_id().clone())
            .blueprint()
            .memory()?;
        // The blueprint's own time, as the SDK's builder sets it.
        extra.set_time_sequence("blueprint", 0);
        for p in &plot_paths {
            extra.log(format!("{p}/VisibleTimeRanges"), &last_seconds(window, ts))?;
        }
        msgs.extend(
            storage
                .take()
                .into_iter()
                .filter(|m| matches!(m, LogMsg::ArrowMsg(store, _) if *store == id)),
        );
    }
    rec.send_blueprint(msgs, activation);
    Ok(())
}

/// Logs the floor's static frame: y mirrored once at the root of the world (a 2D view draws y
/// down), and the arena outline that the view frames.
fn log_floor(rec: &RecordingStream, mapper: &Mapper) -> rerun::RecordingStreamResult<()> {
    rec.log_static("world", &rerun::Transform3D::from_scale([1.0, -1.0, 1.0]))?;
    if let Some(strips) = mapper.arena() {
        rec.log_static(
            "world/arena",
            &rerun::LineStrips2D::new(strips)
                .with_colors([rerun::Color::from_unmultiplied_rgba(160, 160, 160, 255)])
                .with_radii([0.01]),
        )?;
    }
    Ok(())
}

fn color(c: [u8; 4]) -> rerun::Color {
    rerun::Color::from_unmultiplied_rgba(c[0], c[1], c[2], c[3])
}

/// Whether `en` shows the present of the floor (a robot, a path, a plan, an image) rather
/// than a history (a plot's sample, a text event).
fn is_present(en: &Entry) -> bool {
    !matches!(en.shape, Shape::Text { .. } | Shape::Scalar(_))
        && (en.path.starts_with("world/") || en.path.starts_with("camera/"))
}

/// Logs one entry; the stream's timeline cursor is already set. With `as_static`, the entry
/// replaces the entity's last one instead of adding to its history.
fn log_entry(
    rec: &RecordingStream,
    en: &Entry,
    as_static: bool,
) -> rerun::RecordingStreamResult<()> {
    let path = en.path.as_str();
    let put = |a: &dyn rerun::AsComponents| {
        if as_static {
            rec.log_static(path, a)
        } else {
            rec.log(path, a)
        }
    };
    match &en.shape {
        Shape::Points {
            positions,
            radius,
            color: c,
            label,
        } => {
            let mut p = rerun::Points2D::new(positions.iter().copied())
                .with_radii([*radius])
                .with_colors([color(*c)]);
            if let Some(l) = label {
                p = p.with_labels([l.as_str()]);
            }
            put(&p)
        }
        Shape::Arrows {
            origins,
            vectors,
            color: c,
        } => put(&rerun::Arrows2D::from_vectors(vectors.iter().copied())
            .with_origins(origins.iter().copied())
            .with_colors([color(*c)])),
        Shape::Lines {
            strips,
            colors,
            radius,
        } => put(
            &rerun::LineStrips2D::new(strips.iter().map(|s| s.iter().copied()))
                .with_colors(colors.iter().map(|c| color(*c)))
                .with_radii([*radius]),
        ),
        Shape::Scalar(v) => put(&rerun::Scalars::single(*v)),
        Shape::Text { level, text } => {
            let l = match level {
                Level::Info => rerun::TextLogLevel::INFO,
                Level::Warn => rerun::TextLogLevel::WARN,
                Level::Error => rerun::TextLogLevel::ERROR,
            };
            put(&rerun::TextLog::new(text.as_str()).with_level(l))
        }
        Shape::Image { bytes, media_type } => {
            put(&rerun::EncodedImage::from_file_contents(bytes.clone())
                .with_media_type(*media_type))
        }
        Shape::SeriesStyle { name, color: c } => rec.log_static(
            path,
            &rerun::SeriesLines::new()
                .with_names([name.as_str()])
                .with_colors([color(*c)]),
        ),
    }
}

/// The mapping and the streams it feeds (one per target).
/// An entity's newest entry and the step and time it was logged at.
type Latest = (Option<u64>, f64, Entry);

pub struct RerunSink {
    mapper: Mapper,
    streams: Vec<RecordingStream>,
    /// Entries logged.
    pub logged: u64,
    /// With `keeping_latest`: the newest entry of every entity but the text events, and the
    /// step and time it was logged at, for `snapshot`.
    latest: Option<std::collections::BTreeMap<String, Latest>>,
    /// With `at_most_hz`: the shortest gap (s, data time) between two entries of one entity,
    /// and when each was last logged.
    min_gap: Option<(f64, std::collections::HashMap<String, f64>)>,
    /// With `present_floor`: the floor's entities are logged static.
    present: bool,
}

impl std::fmt::Debug for RerunSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RerunSink")
            .field("streams", &self.streams.len())
            .field("logged", &self.logged)
            .finish_non_exhaustive()
    }
}

impl RerunSink {
    /// Opens every target and sends the blueprint and the static styling to each.
    pub fn open(
        targets: &[Target],
        recording_name: &str,
        scenario: Option<Scenario>,
    ) -> Result<RerunSink, RerunError> {
        let mut streams = Vec::new();
        for t in targets {
            let b = RecordingStreamBuilder::new(APP_ID).recording_name(recording_name);
            let rec = match t {
                Target::File(p) => b.save(p).map_err(|e| match e {
                    rerun::RecordingStreamError::FileSink(source) => RerunError::File {
                        path: p.display().to_string(),
                        source,
                    },
                    other => RerunError::Stream(other),
                })?,
                Target::Connect(url) => b.connect_grpc_opts(url.clone())?,
                Target::Spawn => b.spawn()?,
                Target::Serve {
                    bind_ip,
                    port,
                    memory_limit,
                    origins,
                } => b.batcher_config(live_batches()).serve_grpc_opts(
                    bind_ip,
                    *port,
                    rerun::ServerOptions {
                        memory_limit: rerun::MemoryLimit::from_bytes(*memory_limit),
                        cors_allowed_origins: origins.clone(),
                        ..Default::default()
                    },
                )?,
            };
            // A file keeps the whole run in its plots; a served stream's viewer sees the last
            // minute (LIVE_WINDOW_S).
            let window = matches!(t, Target::Serve { .. }).then_some(LIVE_WINDOW_S);
            let ts = scenario
                .as_ref()
                .map_or(WINDOW_TS_WITHOUT_SCENARIO, |s| s.sampling_period.get());
            send_blueprint(&rec, window, ts)?;
            streams.push(rec);
        }
        let mut sink = RerunSink {
            mapper: Mapper::new(scenario),
            streams,
            logged: 0,
            latest: None,
            min_gap: None,
            present: false,
        };
        sink.logged += sink.log_statics()? as u64;
        Ok(sink)
    }

    /// Logs the floor's frame and the plots' styles to every stream; the number of styles.
    fn log_statics(&self) -> Result<usize, RerunError> {
        let statics = self.mapper.statics();
        for rec in &self.streams {
            log_floor(rec, &self.mapper)?;
            for en in &statics {
                log_entry(rec, en, false)?;
            }
        }
        Ok(statics.len())
    }

    /// A sink writing one `.rrd` file.
    pub fn file(
        path: &Path,
        recording_name: &str,
        scenario: Option<Scenario>,
    ) -> Result<RerunSink, RerunError> {
        RerunSink::open(&[Target::File(path.into())], recording_name, scenario)
    }

    /// Keeps the newest entry of every entity, so that `snapshot` can log them again.
    pub fn keeping_latest(mut self) -> RerunSink {
        self.latest = Some(Default::default());
        self
    }

    /// Logs the floor's frame, the plots' styles and the newest entry of every entity again,
    /// at the step and time it had (the text events are history, not state, and are not
    /// repeated).
    pub fn snapshot(&mut self) -> Result<(), RerunError> {
        let Some(latest) = &self.latest else {
            return Ok(());
        };
        self.log_statics()?;
        for (step, time, en) in latest.values() {
            for rec in &self.streams {
                rec.reset_time();
                if let Some(k) = step {
                    rec.set_time_sequence("step", *k as i64);
                }
                rec.set_duration_secs("time", *time);
                log_entry(rec, en, self.present && is_present(en))?;
            }
        }
        Ok(())
    }

    /// Logs the floor's entities (`world/`, `camera/`: robots, paths, plans, images) static, so
    /// that each entry replaces the last: a live view holds the present of the floor, not its
    /// history, and its viewer's memory does not grow with them. The plots and the text events
    /// keep their history.
    ///
    /// CHOICE: a live view's floor cannot be scrubbed back; the `.rrd` file and the MCAP
    /// recording keep it all. The viewer's own drop at its memory limit did not free memory
    /// on this stream (the guide's "Memory"), so what it holds is bounded at the source.
    pub fn present_floor(mut self) -> RerunSink {
        self.present = true;
        self.mapper = self.mapper.with_paths(LIVE_PATHS);
        self
    }

    /// Logs each entity at most `hz` times a second of data time (0: every entry); the text
    /// events are all logged. For a live view whose viewer must keep up with the stream.
    pub fn at_most_hz(mut self, hz: f64) -> RerunSink {
        self.min_gap = (hz > 0.0 && hz.is_finite()).then(|| (1.0 / hz, Default::default()));
        self
    }

    fn log_frame(&mut self, f: &Frame) -> Result<(), RerunError> {
        if let Some(latest) = self.latest.as_mut() {
            for en in &f.entries {
                if !matches!(en.shape, Shape::Text { .. }) {
                    latest.insert(en.path.clone(), (f.step, f.time, en.clone()));
                }
            }
        }
        let due: Vec<&Entry> = match self.min_gap.as_mut() {
            None => f.entries.iter().collect(),
            Some((gap, last)) => f
                .entries
                .iter()
                .filter(|en| {
                    if matches!(en.shape, Shape::Text { .. }) {
                        return true;
                    }
                    // Due after the gap (to a microsecond: times are sums of samples), or
                    // when time went back (a replay's loop).
                    let due = last
                        .get(&en.path)
                        .is_none_or(|t| f.time >= t + *gap - 1e-6 || f.time < *t);
                    if due {
                        last.insert(en.path.clone(), f.time);
                    }
                    due
                })
                .collect(),
        };
        for rec in &self.streams {
            rec.reset_time();
            if let Some(k) = f.step {
                rec.set_time_sequence("step", k as i64);
            }
            rec.set_duration_secs("time", f.time);
            for en in &due {
                log_entry(rec, en, self.present && is_present(en))?;
            }
        }
        self.logged += due.len() as u64;
        Ok(())
    }

    /// Maps and logs one message.
    pub fn ingest(
        &mut self,
        robot: RobotId,
        stream: Stream,
        payload: &[u8],
    ) -> Result<(), RerunError> {
        match self.mapper.ingest(robot, stream, payload) {
            Some(f) => self.log_frame(&f),
            None => Ok(()),
        }
    }

    /// Maps and logs one message received on `key` at `t` (ns): robot streams through the
    /// mapping, a liveliness token that went away as a lost peer. False for other keys.
    pub fn ingest_key(
        &mut self,
        keys: &Keys,
        key: &str,
        payload: &[u8],
        t: u64,
    ) -> Result<bool, RerunError> {
        if let Some(o) = keys.parse_origin(key) {
            // The view shows a message only on its sender's own key (the MCAP file keeps
            // everything, as it came).
            if !o.disagrees(payload) {
                self.ingest(o.robot, o.stream, payload)?;
            }
            return Ok(true);
        }
        if let Some(camera) = keys.parse_camera_image(key) {
            let f = self.mapper.camera_image(camera, payload);
            self.log_frame(&f)?;
            return Ok(true);
        }
        let Some((system, component)) = keys.parse_liveliness(key) else {
            return Ok(false);
        };
        if payload == liveliness_payload(false) {
            let who = format!("{component} of system {system}");
            self.peer_lost(RobotId(system), &who, t)?;
        }
        Ok(true)
    }

    /// A lost peer as a text event.
    pub fn peer_lost(&mut self, robot: RobotId, who: &str, stamp: u64) -> Result<(), RerunError> {
        let f = self.mapper.peer_lost(robot, who, stamp);
        self.log_frame(&f)
    }

    /// Flushes every stream (the file is complete and readable afterwards).
    pub fn finish(self) -> Result<u64, RerunError> {
        for rec in &self.streams {
            rec.flush_blocking()
                .map_err(|e| RerunError::Flush(e.to_string()))?;
        }
        Ok(self.logged)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(path: &str, shape: Shape) -> Entry {
        Entry {
            path: path.into(),
            shape,
        }
    }

    #[test]
    fn the_floor_is_served_as_its_present_and_the_plots_and_events_as_history() {
        let point = || Shape::Points {
            positions: vec![[0.0, 0.0]],
            radius: 0.1,
            color: [0, 0, 0, 255],
            label: None,
        };
        let text = || Shape::Text {
            level: Level::Info,
            text: "x".into(),
        };
        assert!(is_present(&entry("world/robots/1", point())));
        assert!(is_present(&entry(
            "camera/0/image",
            Shape::Image {
                bytes: vec![1, 2],
                media_type: "image/png",
            }
        )));
        assert!(!is_present(&entry(
            "plots/formation/E_f",
            Shape::Scalar(1.0)
        )));
        assert!(!is_present(&entry("events/1", text())));
        // A camera's log is events, even under `camera/`.
        assert!(!is_present(&entry("camera/0/log", text())));
        // Only the floor's and the camera's entities.
        assert!(!is_present(&entry("worlds/1", point())));
    }
}
