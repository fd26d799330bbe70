//! The MCAP sink.

use interfaces::codec;
use interfaces::keys::{Keys, Stream};
use interfaces::msg::{
    BridgeEvent, Command, ControllerEvent, ControllerState, FaultEvent, Odom, Plan, Pose, StepTrace,
};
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

/// Liveliness changes are recorded on their token's key as `{"alive": bool}`.
pub const LIVELINESS_SCHEMA_NAME: &str = "adrfc.Liveliness";
pub const LIVELINESS_SCHEMA: &str = r#"{"title":"adrfc.Liveliness","type":"object","properties":{"alive":{"type":"boolean"}},"required":["alive"]}"#;

/// The payload recorded for a liveliness token appearing (`true`) or going away.
pub fn liveliness_payload(alive: bool) -> &'static [u8] {
    if alive {
        b"{\"alive\":true}"
    } else {
        b"{\"alive\":false}"
    }
}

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
        Stream::ControllerEvent => s::<ControllerEvent>(),
        Stream::Trace => s::<StepTrace>(),
        Stream::Heartbeat => s::<interfaces::telemetry::Heartbeat>(),
        Stream::Status => s::<interfaces::telemetry::Status>(),
        Stream::StateChange => s::<interfaces::telemetry::StateChange>(),
        Stream::Fault => s::<FaultEvent>(),
        Stream::CameraEvent => s::<interfaces::msg::CameraEvent>(),
        Stream::Poses => s::<interfaces::msg::PoseFrame>(),
    }
}

#[derive(serde::Serialize)]
struct FoxTime {
    sec: u64,
    nsec: u64,
}

#[derive(serde::Serialize)]
struct FoxXyz {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(serde::Serialize)]
struct FoxQuat {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

#[derive(serde::Serialize)]
struct FoxPose {
    position: FoxXyz,
    orientation: FoxQuat,
}

#[derive(serde::Serialize)]
struct FoxPoseInFrame {
    timestamp: FoxTime,
    frame_id: &'static str,
    pose: FoxPose,
}

/// `foxglove.PoseInFrame` (JSON) for a pose message: frame `world`, yaw as a quaternion.
pub fn pose_in_frame(p: &Pose) -> Vec<u8> {
    let (s, c) = (0.5 * p.theta).sin_cos();
    let twin = FoxPoseInFrame {
        timestamp: FoxTime {
            sec: p.header.stamp.0 / 1_000_000_000,
            nsec: p.header.stamp.0 % 1_000_000_000,
        },
        frame_id: "world",
        pose: FoxPose {
            position: FoxXyz {
                x: p.x,
                y: p.y,
                z: 0.0,
            },
            orientation: FoxQuat {
                x: 0.0,
                y: 0.0,
                z: s,
                w: c,
            },
        },
    };
    // Finite by construction (the pose decoded through the codec, which refuses NaN).
    serde_json::to_vec(&twin).unwrap_or_default()
}

/// Keys of the `adrfc` metadata record.
pub mod meta {
    pub const SOFTWARE_VERSION: &str = "software_version";
    pub const NAMESPACE: &str = "namespace";
    /// The scenario's TOML text, and the file it came from.
    pub const SCENARIO: &str = "scenario";
    pub const SCENARIO_FILE: &str = "scenario_file";
    /// `design.json` of `design`.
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

/// The `header.stamp` of a JSON message: a scan that stops at the stamp (the codec writes keys
/// in sorted order, so the header comes before any large field), with a full parse as fallback
/// for layouts the scan does not follow.
pub fn stamp_of(payload: &[u8]) -> Option<u64> {
    scan_stamp(payload).or_else(|| {
        serde_json::from_slice::<Stamped>(payload)
            .ok()
            .and_then(|s| Some(s.header?.stamp))
    })
}

fn skip_ws(p: &[u8], mut j: usize) -> usize {
    while j < p.len() && p[j].is_ascii_whitespace() {
        j += 1;
    }
    j
}

/// Walks the top-level object to key `header`, then its object to key `stamp`, and reads the
/// integer there. No allocation; None for anything unexpected.
fn scan_stamp(p: &[u8]) -> Option<u64> {
    let (mut i, mut depth, mut in_header) = (0usize, 0i32, false);
    while i < p.len() {
        match p[i] {
            b'"' => {
                let start = i + 1;
                i = start;
                while i < p.len() && p[i] != b'"' {
                    i += if p[i] == b'\\' { 2 } else { 1 };
                }
                let key = p.get(start..i)?;
                i += 1;
                let j = skip_ws(p, i);
                if p.get(j) != Some(&b':') {
                    continue;
                }
                let j = skip_ws(p, j + 1);
                if depth == 1 && key == b"header" {
                    if p.get(j) != Some(&b'{') {
                        return None;
                    }
                    in_header = true;
                    depth += 1;
                    i = j + 1;
                } else if depth == 2 && in_header && key == b"stamp" {
                    let digits = p[j..].iter().take_while(|b| b.is_ascii_digit()).count();
                    let end = skip_ws(p, j + digits);
                    if !matches!(p.get(end), Some(b',' | b'}')) {
                        return None;
                    }
                    let text = std::str::from_utf8(&p[j..j + digits]).ok()?;
                    return text.parse().ok();
                } else {
                    i = j;
                }
            }
            b'{' | b'[' => {
                depth += 1;
                i += 1;
            }
            b'}' | b']' => {
                depth -= 1;
                if in_header && depth < 2 {
                    return None;
                }
                i += 1;
            }
            _ => i += 1,
        }
    }
    None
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

/// One channel: its id and the messages written (the MCAP sequence), and for poses the
/// channel of the Foxglove twin.
#[derive(Debug)]
struct Chan {
    id: u16,
    seq: u32,
    twin: Option<Twin>,
}

#[derive(Debug)]
struct Twin {
    topic: String,
    id: u16,
    seq: u32,
}

/// What the channel of a key carries: its schema (name, JSON Schema), if it has one, and
/// whether a `<key>/foxglove` twin of it carries `foxglove.PoseInFrame` (poses and truths).
/// The MCAP file and the Foxglove server make the same channels from it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelOf {
    pub schema: Option<(String, String)>,
    pub twin: bool,
}

/// The channel of `key` (see [`ChannelOf`]).
pub fn channel_of(keys: &Keys, key: &str) -> ChannelOf {
    let stream = keys.parse_robot(key).map(|(_, s)| s);
    let schema = match stream {
        Some(s) => schema_of(s),
        None if keys.parse_liveliness(key).is_some() => Some((
            LIVELINESS_SCHEMA_NAME.to_owned(),
            LIVELINESS_SCHEMA.to_owned(),
        )),
        // Camera images carry foxglove.CompressedImage's fields: Foxglove shows them by
        // this name.
        None if keys.parse_camera_image(key).is_some() => Some((
            "foxglove.CompressedImage".to_owned(),
            codec::schema_text::<interfaces::msg::CameraImage>(),
        )),
        None => None,
    };
    ChannelOf {
        schema,
        twin: matches!(stream, Some(Stream::Pose | Stream::Truth)),
    }
}

/// The header of a channel's next message: its sequence counted on.
fn next_header(
    channel_id: u16,
    seq: &mut u32,
    log_time: u64,
    publish_time: u64,
) -> mcap::records::MessageHeader {
    *seq += 1;
    mcap::records::MessageHeader {
        channel_id,
        sequence: *seq,
        log_time,
        publish_time,
    }
}

pub struct McapSink {
    writer: mcap::Writer<BufWriter<File>>,
    keys: Keys,
    channels: HashMap<String, Chan>,
    /// With a scene: its derived topics (`crate::scene`) are recorded too (boxed: the mapping's
    /// state is large beside the writer's).
    scene: Option<Box<crate::scene::Scene>>,
}

impl std::fmt::Debug for McapSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapSink")
            .field("channels", &self.channels.len())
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
            scene: None,
        })
    }

    /// Records the Foxglove scene and log derived from what is recorded (`crate::scene`).
    pub fn with_scene(mut self, scene: crate::scene::Scene) -> McapSink {
        self.scene = Some(Box::new(scene));
        self
    }

    fn add_channel(
        &mut self,
        topic: &str,
        schema: Option<(String, String)>,
    ) -> Result<u16, SinkError> {
        let schema_id = match schema {
            Some((name, text)) => {
                self.writer
                    .add_schema(&name, codec::MCAP_SCHEMA_ENCODING, text.as_bytes())?
            }
            None => 0,
        };
        Ok(self.writer.add_channel(
            schema_id,
            topic,
            codec::MCAP_MESSAGE_ENCODING,
            &BTreeMap::new(),
        )?)
    }

    /// Creates the channel of `key` (and of its Foxglove twin for poses).
    fn new_channel(&mut self, key: &str) -> Result<(), SinkError> {
        let ChannelOf { schema, twin } = channel_of(&self.keys, key);
        let id = self.add_channel(key, schema)?;
        let twin = if twin {
            let topic = format!("{key}/foxglove");
            let schema = (
                "foxglove.PoseInFrame".to_owned(),
                POSE_IN_FRAME_SCHEMA.to_owned(),
            );
            let tid = self.add_channel(&topic, Some(schema))?;
            Some(Twin {
                topic,
                id: tid,
                seq: 0,
            })
        } else {
            None
        };
        self.channels
            .insert(key.to_owned(), Chan { id, seq: 0, twin });
        Ok(())
    }

    /// Records one message received on `key` at `log_time` (ns). `publish_time` is the
    /// message's own stamp when it has one, else the receive time.
    pub fn record(&mut self, key: &str, payload: &[u8], log_time: u64) -> Result<(), SinkError> {
        let publish_time = stamp_of(payload).unwrap_or(log_time);
        if !self.channels.contains_key(key) {
            self.new_channel(key)?;
        }
        let Some(c) = self.channels.get_mut(key) else {
            return Ok(());
        };
        let header = next_header(c.id, &mut c.seq, log_time, publish_time);
        let twin = c.twin.as_mut().and_then(|t| {
            let p = codec::decode::<Pose>(payload).ok()?;
            Some((
                next_header(t.id, &mut t.seq, log_time, publish_time),
                pose_in_frame(&p),
            ))
        });
        self.writer.write_to_known_channel(&header, payload)?;
        if let Some((h, data)) = twin {
            self.writer.write_to_known_channel(&h, &data)?;
        }
        let derived = match self.scene.as_mut() {
            Some(scene) => scene.take(key, payload, log_time),
            None => Vec::new(),
        };
        for d in derived {
            self.record_derived(&d, log_time, publish_time)?;
        }
        Ok(())
    }

    fn record_derived(
        &mut self,
        d: &crate::scene::Derived,
        log_time: u64,
        publish_time: u64,
    ) -> Result<(), SinkError> {
        if !self.channels.contains_key(d.topic) {
            let id = self.add_channel(d.topic, crate::scene::schema_of(d.topic))?;
            self.channels.insert(
                d.topic.to_owned(),
                Chan {
                    id,
                    seq: 0,
                    twin: None,
                },
            );
        }
        let Some(c) = self.channels.get_mut(d.topic) else {
            return Ok(());
        };
        let header = next_header(c.id, &mut c.seq, log_time, publish_time);
        self.writer.write_to_known_channel(&header, &d.payload)?;
        Ok(())
    }

    /// Messages recorded so far, per channel.
    pub fn counts(&self) -> Counts {
        Counts {
            messages: self
                .channels
                .iter()
                .flat_map(|(k, c)| {
                    let twin = c.twin.as_ref().map(|t| (t.topic.clone(), u64::from(t.seq)));
                    std::iter::once((k.clone(), u64::from(c.seq))).chain(twin)
                })
                .collect(),
        }
    }

    /// Closes the current chunk and flushes it to disk: everything recorded so far survives a
    /// crash from here on.
    pub fn flush(&mut self) -> Result<(), SinkError> {
        Ok(self.writer.flush()?)
    }

    /// Writes the summary and closes the file.
    pub fn finish(mut self) -> Result<Counts, SinkError> {
        self.writer.finish()?;
        Ok(self.counts())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps_are_read_off_the_front_or_parsed() {
        assert_eq!(
            stamp_of(br#"{"header":{"stamp":123,"seq":1},"x":1}"#),
            Some(123)
        );
        // Another field order, whitespace: the slow path.
        assert_eq!(
            stamp_of(br#"{ "x": 1, "header": { "seq": 1, "stamp": 77 } }"#),
            Some(77)
        );
        // The codec's own layout: sorted keys, nested objects before the stamp.
        assert_eq!(
            stamp_of(br#"{"frame":3,"header":{"sender":{"component":"x","system":0},"seq":4,"stamp":55},"x":{"stamp":1}}"#),
            Some(55)
        );
        assert_eq!(
            scan_stamp(br#"{"a":{"header":{"stamp":5}},"header":{"stamp":6}}"#),
            Some(6)
        );
        assert_eq!(
            scan_stamp(br#"{"d":"\"header\":{","header":{"stamp":7}}"#),
            Some(7)
        );
        assert_eq!(stamp_of(br#"{"header":{"stamp":12a}}"#), None);
        assert_eq!(stamp_of(br#"{"x":1}"#), None);
        assert_eq!(stamp_of(b"not json"), None);
        assert_eq!(
            stamp_of(br#"{"header":{"stamp":99999999999999999999999}}"#),
            None
        );
    }

    #[test]
    fn the_pose_twin_has_foxgloves_fields() {
        let p: Pose = codec::decode(
            br#"{"header":{"stamp":1500000000,"seq":1,"sender":{"system":0,"component":"camera-localizer"}},"robot":1,"frame":3,"x":1.0,"y":2.0,"theta":0.0,"quality":1.0}"#,
        )
        .unwrap();
        let v: serde_json::Value = serde_json::from_slice(&pose_in_frame(&p)).unwrap();
        assert_eq!(v["timestamp"]["sec"], 1);
        assert_eq!(v["timestamp"]["nsec"], 500_000_000);
        assert_eq!(v["frame_id"], "world");
        assert_eq!(v["pose"]["position"]["y"], 2.0);
        assert_eq!(v["pose"]["orientation"]["w"], 1.0);
    }
}
