//! The stack's messages through the ROS 2 face (`ros2::face`): [`Feed`] decodes each message on
//! its key and returns the ROS 2 samples it makes (the E_f of a frame once every robot's pose
//! of it came, a plan's predicted poses from the scenario's virtual robots); [`to_ros2`]
//! writes a recording as an MCAP of the `ros2` profile that ROS 2 tools play.

use crate::read::Recording;
use interfaces::codec;
use interfaces::config::Scenario;
use interfaces::keys::{Keys, Stream};
use interfaces::msg::{CameraImage, Command, Odom, Plan, Pose};
use interfaces::telemetry::{Heartbeat, Status};
use interfaces::RobotId;
use ros2::face::{Face, FaceSettings, Sample};
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::Path;

/// The ROS 2 face's input side: the stack's messages by key, into samples.
#[derive(Debug)]
pub struct Feed {
    face: Face,
    keys: Keys,
    scenario: Scenario,
    plans: crate::visual::PlanPoses,
    /// Each robot's last pose: (frame, theta).
    poses: BTreeMap<RobotId, (u64, f64)>,
    last_e_f: Option<u64>,
}

impl Feed {
    /// The face of `scenario`'s robots in `domain`, their topics under `/<prefix><i>`, for a
    /// session whose Zenoh id displays as `zid`.
    pub fn new(scenario: Scenario, keys: Keys, domain: u32, prefix: &str, zid: &str) -> Feed {
        let robots = scenario.robots.iter().map(|r| r.id).collect();
        let settings = FaceSettings {
            domain,
            prefix: prefix.to_owned(),
            robots,
        };
        Feed {
            face: Face::new(settings, zid),
            keys,
            scenario,
            plans: Default::default(),
            poses: BTreeMap::new(),
            last_e_f: None,
        }
    }

    /// The liveliness tokens of the node and its publishers.
    pub fn tokens(&self) -> Vec<String> {
        self.face.tokens()
    }

    /// The samples of one message on `key` (none for a key or payload the face does not show).
    pub fn take(&mut self, key: &str, payload: &[u8], now_ns: i64) -> Vec<Sample> {
        if self.keys.parse_camera_image(key).is_some() {
            return codec::decode::<CameraImage>(payload)
                .ok()
                .and_then(|i| {
                    let bytes = i.image_bytes().ok()?;
                    self.face
                        .image(i.header.stamp, &i.frame_id, &i.format, bytes, now_ns)
                })
                .into_iter()
                .collect();
        }
        let Some(o) = self.keys.parse_origin(key) else {
            return Vec::new();
        };
        match o.stream {
            Stream::Pose => match codec::decode::<Pose>(payload) {
                Ok(p) if p.robot == o.robot => {
                    let mut out = self.face.pose(&p, now_ns);
                    out.extend(self.e_f(&p, now_ns));
                    out
                }
                _ => Vec::new(),
            },
            Stream::Odom => one(codec::decode::<Odom>(payload)
                .ok()
                .filter(|m| m.robot == o.robot)
                .and_then(|m| self.face.odom(&m, now_ns))),
            Stream::Cmd => one(codec::decode::<Command>(payload)
                .ok()
                .filter(|m| m.robot == o.robot)
                .and_then(|m| self.face.command(&m, now_ns))),
            // The final plan of a step: the one the robot acts on.
            Stream::Plan => one(codec::decode::<Plan>(payload)
                .ok()
                .filter(|m| m.robot == o.robot && m.done)
                .and_then(|m| self.plan(&m, now_ns))),
            Stream::Heartbeat => one(codec::decode::<Heartbeat>(payload)
                .ok()
                .and_then(|h| self.face.heartbeat(&h, now_ns))),
            Stream::Status => {
                if let Ok(s) = codec::decode::<Status>(payload) {
                    self.face.status(&s);
                }
                Vec::new()
            }
            _ => Vec::new(),
        }
    }

    fn plan(&mut self, m: &Plan, now_ns: i64) -> Option<Sample> {
        let poses = self.plans.of(&self.scenario, m)?;
        self.face.plan(m.robot, m.header.stamp, &poses, now_ns)
    }

    /// E_f of Section IV-B once every robot has a pose of the frame.
    fn e_f(&mut self, p: &Pose, now_ns: i64) -> Option<Sample> {
        self.poses.insert(p.robot, (p.frame, p.theta));
        let k = p.frame;
        if self.last_e_f == Some(k)
            || !self
                .scenario
                .robots
                .iter()
                .all(|r| self.poses.get(&r.id).is_some_and(|(f, _)| *f == k))
        {
            return None;
        }
        self.last_e_f = Some(k);
        let e_f = crate::visual::formation_error(&self.scenario, |id| {
            self.poses.get(&id).map(|(_, th)| *th)
        });
        self.face.formation_error(e_f, now_ns)
    }
}

fn one(s: Option<Sample>) -> Vec<Sample> {
    s.into_iter().collect()
}

#[derive(Debug, thiserror::Error)]
pub enum Ros2Error {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    Mcap(#[from] mcap::McapError),
    #[error("the recording holds no scenario: give one with --scenario")]
    NoScenario,
    #[error("the scenario in the recording's metadata: {0}")]
    Scenario(#[from] interfaces::config::ConfigError),
    #[error("Zenoh: {0}")]
    Zenoh(String),
}

/// What a conversion to the `ros2` profile wrote.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Ros2Report {
    /// Messages read from the recording.
    pub messages: u64,
    /// ROS 2 messages written, per topic.
    pub written: BTreeMap<String, u64>,
}

/// `offered_qos_profiles` of a reliable, volatile keep-last publisher of `depth`, as rosbag2
/// writes it (the QoS's version 9 form: strings for the policies).
fn qos_yaml(reliable: bool, depth: u32) -> String {
    format!(
        "- history: keep_last\n  depth: {depth}\n  reliability: {}\n  durability: volatile\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: automatic\n  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false",
        if reliable { "reliable" } else { "best_effort" }
    )
}

/// An MCAP of the `ros2` profile being written: a `ros2msg` schema per type and a `cdr`
/// channel per topic (with its QoS and type hash), as rosbag2 writes one.
pub struct Bag {
    w: mcap::Writer<BufWriter<std::fs::File>>,
    schemas: BTreeMap<&'static str, u16>,
    /// Per topic: channel id, sequence.
    channels: BTreeMap<String, (u16, u32)>,
}

impl std::fmt::Debug for Bag {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bag")
            .field("channels", &self.channels.len())
            .finish_non_exhaustive()
    }
}

impl Bag {
    /// Creates `out` (zstd chunks of at most 1 MiB), with `metadata` as the stack's metadata
    /// record (rosbag2 reads only its own, `rosbag2`, and skips others).
    pub fn create(out: &Path, metadata: BTreeMap<String, String>) -> Result<Bag, Ros2Error> {
        let file = std::fs::File::create(out).map_err(|source| Ros2Error::Io {
            path: out.display().to_string(),
            source,
        })?;
        let mut w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(1 << 20))
            .profile("ros2")
            .create(BufWriter::new(file))?;
        if !metadata.is_empty() {
            w.write_metadata(&mcap::records::Metadata {
                name: "adrfc".into(),
                metadata,
            })?;
        }
        Ok(Bag {
            w,
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
        })
    }

    /// Writes one sample, received at `log_time` and published at `publish_time` (ns).
    pub fn write(&mut self, s: &Sample, log_time: u64, publish_time: u64) -> Result<(), Ros2Error> {
        let schema = match self.schemas.get(s.ty.name) {
            Some(&id) => id,
            None => {
                let id =
                    self.w
                        .add_schema(s.ty.name, "ros2msg", s.ty.ros2msg_schema().as_bytes())?;
                self.schemas.insert(s.ty.name, id);
                id
            }
        };
        if !self.channels.contains_key(&s.topic) {
            let qos = s.qos;
            let meta = BTreeMap::from([
                (
                    "offered_qos_profiles".to_owned(),
                    qos_yaml(qos.reliable, qos.depth),
                ),
                ("topic_type_hash".to_owned(), s.ty.hash()),
            ]);
            let id = self.w.add_channel(schema, &s.topic, "cdr", &meta)?;
            self.channels.insert(s.topic.clone(), (id, 0));
        }
        let Some(c) = self.channels.get_mut(&s.topic) else {
            return Ok(());
        };
        c.1 += 1;
        let header = mcap::records::MessageHeader {
            channel_id: c.0,
            sequence: c.1,
            log_time,
            publish_time,
        };
        self.w.write_to_known_channel(&header, &s.payload)?;
        Ok(())
    }

    /// Messages written so far, per topic.
    pub fn counts(&self) -> BTreeMap<String, u64> {
        self.channels
            .iter()
            .map(|(t, (_, n))| (t.clone(), u64::from(*n)))
            .collect()
    }

    /// Closes the current chunk and flushes it to disk.
    pub fn flush(&mut self) -> Result<(), Ros2Error> {
        Ok(self.w.flush()?)
    }

    /// Writes the summary and closes the file.
    pub fn finish(mut self) -> Result<BTreeMap<String, u64>, Ros2Error> {
        self.w.finish()?;
        Ok(self.counts())
    }
}

/// Writes the ROS 2 messages of `rec` to `out`: an MCAP of the `ros2` profile ([`Bag`]), each
/// message at its recorded times. `scenario` overrides the recording's; robot i's topics are
/// under `/<prefix><i>`, `prefix` else the scenario's `[ros2] prefix`, else `robot`.
pub fn to_ros2(
    rec: &Recording,
    out: &Path,
    scenario: Option<Scenario>,
    prefix: Option<&str>,
) -> Result<Ros2Report, Ros2Error> {
    let scenario = match scenario {
        Some(s) => s,
        None => crate::convert::scenario_of(rec)?.ok_or(Ros2Error::NoScenario)?,
    };
    let keys = crate::convert::keys_of(rec);
    let prefix = prefix.map(str::to_owned).unwrap_or_else(|| {
        scenario.ros2.as_ref().map_or_else(
            || interfaces::config::DEFAULT_ROS2_PREFIX.to_owned(),
            |r| r.prefix.clone(),
        )
    });
    // No session: the id only enters the tokens and the GIDs, which a file does not carry.
    let mut feed = Feed::new(scenario, keys, 0, &prefix, "0");
    let mut bag = Bag::create(out, BTreeMap::new())?;
    let mut report = Ros2Report::default();
    for m in &rec.messages {
        report.messages += 1;
        for s in feed.take(&m.topic, &m.data, m.log_time as i64) {
            bag.write(&s, m.log_time, m.publish_time)?;
        }
    }
    report.written = bag.finish()?;
    Ok(report)
}

/// The ROS 2 face on a live Zenoh session (`recorder record --ros2`): the node's and its
/// publishers' liveliness tokens (what `ros2 topic list` and rmw_zenoh's subscribers look
/// for), and every sample put on its key with its attachment.
///
/// CHOICE: every publisher drops rather than blocks when a link is congested (rmw_zenoh does
/// the same for keep-last publishers): a slow ROS 2 subscriber must never hold up the
/// recording loop that feeds the face.
pub struct Live {
    feed: Feed,
    session: zenoh::Session,
    publishers: BTreeMap<String, zenoh::pubsub::Publisher<'static>>,
    _tokens: Vec<zenoh::liveliness::LivelinessToken>,
    /// Samples handed to Zenoh (what its queues drop under congestion is not counted here).
    pub sent: u64,
    /// Samples whose put failed.
    pub failed: u64,
}

impl std::fmt::Debug for Live {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Live")
            .field("publishers", &self.publishers.len())
            .field("sent", &self.sent)
            .finish_non_exhaustive()
    }
}

impl Live {
    /// Declares the node `adrfc` of `domain` and its publishers on `session`.
    pub fn declare(
        session: &zenoh::Session,
        scenario: Scenario,
        keys: Keys,
        domain: u32,
        prefix: &str,
    ) -> Result<Live, Ros2Error> {
        let zid = session.zid().to_string();
        let feed = Feed::new(scenario, keys, domain, prefix, &zid);
        let tokens = feed
            .tokens()
            .iter()
            .map(|t| node::token(session, t).map_err(|e| Ros2Error::Zenoh(e.to_string())))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Live {
            feed,
            session: session.clone(),
            publishers: BTreeMap::new(),
            _tokens: tokens,
            sent: 0,
            failed: 0,
        })
    }

    /// Puts the samples of one message of the stack received at `now_ns`.
    pub fn take(&mut self, key: &str, payload: &[u8], now_ns: i64) {
        use zenoh::Wait;
        for s in self.feed.take(key, payload, now_ns) {
            if !self.publishers.contains_key(&s.key) {
                match self
                    .session
                    .declare_publisher(s.key.clone())
                    .congestion_control(zenoh::qos::CongestionControl::Drop)
                    .wait()
                {
                    Ok(p) => {
                        self.publishers.insert(s.key.clone(), p);
                    }
                    Err(e) => {
                        tracing::warn!("ROS 2 face: declaring a publisher on {}: {e}", s.key);
                        self.failed += 1;
                        continue;
                    }
                }
            }
            let Some(p) = self.publishers.get(&s.key) else {
                continue;
            };
            match p.put(s.payload).attachment(s.attachment.to_vec()).wait() {
                Ok(()) => self.sent += 1,
                Err(e) => {
                    self.failed += 1;
                    tracing::debug!("ROS 2 face: put on {}: {e}", s.key);
                }
            }
        }
    }
}
