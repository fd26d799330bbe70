//! Reading a recording back: channels, schemas, message counts and time span. A file cut short
//! (a killed recorder) is read up to its last complete chunk.

use std::collections::BTreeMap;

#[derive(Debug, Clone, Default, PartialEq)]
pub struct ChannelInfo {
    pub schema: Option<String>,
    pub messages: u64,
    pub first_log_time: u64,
    pub last_log_time: u64,
    /// publish_time never went backwards on this channel.
    pub monotonic: bool,
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct Info {
    pub channels: BTreeMap<String, ChannelInfo>,
    /// The reading stopped early: the file is incomplete after this point.
    pub truncated: Option<String>,
}

/// Reads every message of an MCAP file held in memory.
pub fn read(bytes: &[u8]) -> Info {
    let mut info = Info::default();
    let mut last_publish: BTreeMap<String, u64> = BTreeMap::new();
    let channels = &mut info.channels;
    info.truncated = crate::read::scan(
        bytes,
        |_| {},
        |m| {
            let c = channels
                .entry(m.topic.clone())
                .or_insert_with(|| ChannelInfo {
                    schema: m.schema.clone(),
                    first_log_time: m.log_time,
                    monotonic: true,
                    ..ChannelInfo::default()
                });
            c.messages += 1;
            c.last_log_time = m.log_time;
            let last = last_publish.entry(m.topic).or_insert(0);
            if m.publish_time < *last {
                c.monotonic = false;
            }
            *last = m.publish_time;
        },
    );
    info
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sink::McapSink;
    use interfaces::keys::{Keys, Stream};
    use interfaces::msg::Pose;
    use interfaces::{Component, Header, RobotId, Sender, Stamp};

    fn pose(k: u64) -> Vec<u8> {
        interfaces::codec::encode(&Pose {
            header: Header {
                stamp: Stamp(k * 50_000_000),
                seq: k,
                sender: Sender {
                    system: 0,
                    component: Component::CameraLocalizer,
                },
            },
            robot: RobotId(1),
            frame: k,
            x: k as f64,
            y: 0.0,
            theta: 0.1,
            quality: 1.0,
        })
        .unwrap()
    }

    #[test]
    fn written_channels_read_back_with_schemas_counts_and_order() {
        let dir = std::env::temp_dir().join(format!("adrfc-rec-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.mcap");
        let keys = Keys::new("t");
        let key = keys.robot(RobotId(1), Stream::Pose);
        let mut sink = McapSink::create(&path, keys.clone(), Default::default()).unwrap();
        for k in 0..100 {
            sink.record(&key, &pose(k), 1_000 + k).unwrap();
        }
        sink.record("t/robot/1/telemetry/heartbeat/controller", b"{}", 5_000)
            .unwrap();
        sink.record("t/robot/1/unknown", b"{}", 5_001).unwrap();
        let counts = sink.finish().unwrap();
        assert_eq!(counts.messages[&key], 100);
        let info = read(&std::fs::read(&path).unwrap());
        assert!(info.truncated.is_none(), "{:?}", info.truncated);
        let c = &info.channels[&key];
        assert_eq!(
            (c.messages, c.schema.as_deref(), c.monotonic),
            (100, Some("adrfc.Pose"), true)
        );
        let f = &info.channels[&format!("{key}/foxglove")];
        assert_eq!(
            (f.messages, f.schema.as_deref()),
            (100, Some("foxglove.PoseInFrame"))
        );
        assert_eq!(
            info.channels["t/robot/1/telemetry/heartbeat/controller"]
                .schema
                .as_deref(),
            Some("adrfc.Heartbeat")
        );
        assert_eq!(info.channels["t/robot/1/unknown"].schema, None);
    }

    #[test]
    fn a_file_cut_after_a_flush_keeps_every_flushed_message() {
        let dir = std::env::temp_dir().join(format!("adrfc-rec-cut-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("b.mcap");
        let keys = Keys::new("t");
        let key = keys.robot(RobotId(1), Stream::Pose);
        let mut sink = McapSink::create(&path, keys, Default::default()).unwrap();
        for k in 0..60 {
            sink.record(&key, &pose(k), k).unwrap();
            if k % 20 == 19 {
                sink.flush().unwrap();
            }
        }
        let flushed_len = std::fs::metadata(&path).unwrap().len() as usize;
        for k in 60..70 {
            sink.record(&key, &pose(k), k).unwrap();
        }
        // As if killed here: the file ends after the last flushed chunk, plus a partial write.
        let mut bytes = std::fs::read(&path).unwrap();
        bytes.truncate(flushed_len);
        bytes.extend_from_slice(&[0x06, 0x12, 0x00]);
        let info = read(&bytes);
        assert_eq!(info.channels[&key].messages, 60);
        assert!(info.truncated.is_some());
        drop(sink);
    }

    /// A damaged file (bytes flipped, cut, repeated) never panics or aborts the readers: they
    /// return what they can and say where they stopped.
    #[test]
    fn mutated_recordings_never_panic_the_readers() {
        use interfaces::fuzz::{mutate, Rng};
        let dir = std::env::temp_dir().join(format!("adrfc-rec-fuzz-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let valid = crate::read::sample_recording(&dir.join("f.mcap")).unwrap();
        assert!(crate::read::parse(&valid).unwrap().truncated.is_none());
        let mut rng = Rng::new(13);
        let (mut whole, mut cut) = (0, 0);
        for _ in 0..3_000 {
            let m = mutate(&mut rng, &valid);
            let _ = read(&m);
            match crate::read::parse(&m) {
                Ok(r) if r.truncated.is_none() => whole += 1,
                Ok(_) => cut += 1,
                Err(_) => {}
            }
        }
        // Mutations of padding or the summary leave the file whole; most cut it.
        assert!(whole > 0 && cut > 0, "{whole} whole, {cut} cut");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
