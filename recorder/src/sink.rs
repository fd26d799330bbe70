//! The MCAP sink.

use interfaces::codec;
use interfaces::keys::{Keys, Stream};
use interfaces::msg::{BridgeEvent, Command, ControllerState, Odom, Plan, Pose, StepTrace};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum SinkError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("MCAP: {0}")]
    Mcap(#[from] mcap::McapError),
}

/// The JSON Schema Foxglove recognises by name for planar poses.
pub const POSE_IN_FRAME_SCHEMA: &str = r#"{"title":"foxglove.PoseInFrame","type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}}},"frame_id":{"type":"string"},"pose":{"type":"object","properties":{"position":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}},"orientation":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}}}}}"#;

/// (schema name, JSON Schema text) of the message type a stream carries.
pub fn schema_of(stream: Stream) -> Option<(String, String)> {
    fn s<T: schemars::JsonSchema>() -> Option<(String, String)> {
        Some((codec::schema_name::<T>(), codec::schema_text::<T>()))
    }
    match stream {
        Stream::Pose | Stream::Truth => s::<Pose>(),
        Stream::Cmd => s::<Command>(),
        Stream::Odom => s::<Odom>(),
        Stream::Plan => s::<Plan>(),
        Stream::State => s::<ControllerState>(),
        Stream::Event => s::<BridgeEvent>(),
        Stream::Trace => s::<StepTrace>(),
        Stream::Heartbeat | Stream::Status => None,
    }
}

/// `foxglove.PoseInFrame` for a pose message (frame `world`, yaw as a quaternion).
pub fn pose_in_frame(p: &Pose) -> serde_json::Value {
    let (s, c) = (0.5 * p.theta).sin_cos();
    serde_json::json!({
        "timestamp": {"sec": p.header.stamp.0 / 1_000_000_000, "nsec": p.header.stamp.0 % 1_000_000_000},
        "frame_id": "world",
        "pose": {"position": {"x": p.x, "y": p.y, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": s, "w": c}},
    })
}

/// Keys of the `adrfc` metadata record.
pub mod meta {
    pub const SOFTWARE_VERSION: &str = "software_version";
    pub const NAMESPACE: &str = "namespace";
    /// The scenario's TOML text, and the file it came from.
    pub const SCENARIO: &str = "scenario";
    pub const SCENARIO_FILE: &str = "scenario_file";
    /// `design.json` of `controller design`.
    pub const DESIGN: &str = "design";
    /// The method of Table I the controllers ran (lockstep recordings).
    pub const METHOD: &str = "method";
}

/// The metadata record: software version and namespace, plus what is known of the run.
pub fn metadata(
    namespace: &str,
    scenario: Option<(&str, &str)>,
    design: Option<&str>,
    method: Option<&str>,
) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    m.insert(
        meta::SOFTWARE_VERSION.to_owned(),
        env!("CARGO_PKG_VERSION").to_owned(),
    );
    m.insert(meta::NAMESPACE.to_owned(), namespace.to_owned());
    if let Some((file, text)) = scenario {
        m.insert(meta::SCENARIO_FILE.to_owned(), file.to_owned());
        m.insert(meta::SCENARIO.to_owned(), text.to_owned());
    }
    if let Some(d) = design {
        m.insert(meta::DESIGN.to_owned(), d.to_owned());
    }
    if let Some(x) = method {
        m.insert(meta::METHOD.to_owned(), x.to_owned());
    }
    m
}

/// Per-channel counters.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Counts {
    pub messages: BTreeMap<String, u64>,
}

/// Just the stamp of a message (the other fields are skipped, not built).
#[derive(serde::Deserialize)]
struct Stamped {
    header: Option<StampOnly>,
}

#[derive(serde::Deserialize)]
struct StampOnly {
    stamp: u64,
}

pub struct McapSink {
    writer: mcap::Writer<BufWriter<File>>,
    keys: Keys,
    channels: HashMap<String, u16>,
    seq: HashMap<u16, u32>,
    pub counts: Counts,
}

impl std::fmt::Debug for McapSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapSink")
            .field("counts", &self.counts)
            .finish_non_exhaustive()
    }
}

impl McapSink {
    /// Creates the file, with zstd chunks of at most 1 MiB and a metadata record.
    pub fn create(
        path: &Path,
        keys: Keys,
        metadata: BTreeMap<String, String>,
    ) -> Result<McapSink, SinkError> {
        let file = File::create(path).map_err(|source| SinkError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(1 << 20))
            .profile("")
            .create(BufWriter::new(file))?;
        writer.write_metadata(&mcap::records::Metadata {
            name: "adrfc".into(),
            metadata,
        })?;
        Ok(McapSink {
            writer,
            keys,
            channels: HashMap::new(),
            seq: HashMap::new(),
            counts: Counts::default(),
        })
    }

    fn channel(&mut self, topic: &str, schema: Option<(String, String)>) -> Result<u16, SinkError> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let schema_id = match schema {
            Some((name, text)) => {
                self.writer
                    .add_schema(&name, codec::MCAP_SCHEMA_ENCODING, text.as_bytes())?
            }
            None => 0,
        };
        let id = self.writer.add_channel(
            schema_id,
            topic,
            codec::MCAP_MESSAGE_ENCODING,
            &BTreeMap::new(),
        )?;
        self.channels.insert(topic.to_owned(), id);
        Ok(id)
    }

    fn put(
        &mut self,
        topic: &str,
        schema: Option<(String, String)>,
        data: &[u8],
        log_time: u64,
        publish_time: u64,
    ) -> Result<(), SinkError> {
        let channel_id = self.channel(topic, schema)?;
        let seq = self.seq.entry(channel_id).or_insert(0);
        *seq += 1;
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id,
                sequence: *seq,
                log_time,
                publish_time,
            },
            data,
        )?;
        *self.counts.messages.entry(topic.to_owned()).or_insert(0) += 1;
        Ok(())
    }

    /// Records one message received on `key` at `log_time` (ns). `publish_time` is the
    /// message's own stamp when it has one, else the receive time.
    pub fn record(&mut self, key: &str, payload: &[u8], log_time: u64) -> Result<(), SinkError> {
        let stream = self.keys.parse_robot(key).map(|(_, s)| s);
        let stamp = serde_json::from_slice::<Stamped>(payload)
            .ok()
            .and_then(|s| Some(s.header?.stamp));
        let publish_time = stamp.unwrap_or(log_time);
        self.put(
            key,
            stream.and_then(schema_of),
            payload,
            log_time,
            publish_time,
        )?;
        if matches!(stream, Some(Stream::Pose | Stream::Truth)) {
            if let Ok(p) = codec::decode::<Pose>(payload) {
                let twin = serde_json::to_vec(&pose_in_frame(&p)).unwrap_or_default();
                let schema = Some((
                    "foxglove.PoseInFrame".to_owned(),
                    POSE_IN_FRAME_SCHEMA.to_owned(),
                ));
                self.put(
                    &format!("{key}/foxglove"),
                    schema,
                    &twin,
                    log_time,
                    publish_time,
                )?;
            }
        }
        Ok(())
    }

    /// Closes the current chunk and flushes it to disk: everything recorded so far survives a
    /// crash from here on.
    pub fn flush(&mut self) -> Result<(), SinkError> {
        Ok(self.writer.flush()?)
    }

    /// Writes the summary and closes the file.
    pub fn finish(mut self) -> Result<Counts, SinkError> {
        self.writer.finish()?;
        Ok(self.counts)
    }
}
