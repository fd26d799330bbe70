//! A recording converted to the `ros2` profile and read back with the `mcap` crate: the header's
//! profile, a `ros2msg` schema per type, `cdr` channels with their type hashes, and the poses
//! decoded by a CDR reader written here from the rules (not the crate's encoder), equal to the
//! JSON poses recorded.

use interfaces::codec;
use interfaces::keys::{Keys, Stream};
use interfaces::msg::{Command, Pose};
use interfaces::{Component, Header, RobotId, Sender, Stamp};
use recorder::sink::{metadata, McapSink};
use std::collections::BTreeMap;

const STEPS: u64 = 10;

fn header(k: u64, system: u16, c: Component) -> Header {
    Header {
        stamp: Stamp(1_000_000_000 + k * 50_000_000),
        seq: k,
        sender: Sender {
            system,
            component: c,
        },
    }
}

/// A CDR reader from the rules: offsets from the end of the 4-byte header, each primitive
/// aligned to its size.
struct Cdr<'a> {
    b: &'a [u8],
    at: usize,
}

impl Cdr<'_> {
    fn align(&mut self, n: usize) {
        while !(self.at - 4).is_multiple_of(n) {
            self.at += 1;
        }
    }
    fn u32(&mut self) -> u32 {
        self.align(4);
        let v = u32::from_le_bytes(self.b[self.at..self.at + 4].try_into().unwrap());
        self.at += 4;
        v
    }
    fn f64(&mut self) -> f64 {
        self.align(8);
        let v = f64::from_le_bytes(self.b[self.at..self.at + 8].try_into().unwrap());
        self.at += 8;
        v
    }
    fn string(&mut self) -> String {
        let n = self.u32() as usize;
        let s = std::str::from_utf8(&self.b[self.at..self.at + n - 1])
            .unwrap()
            .to_owned();
        assert_eq!(self.b[self.at + n - 1], 0, "NUL-terminated");
        self.at += n;
        s
    }
}

#[test]
fn a_recording_converts_to_the_ros2_profile() {
    let dir = std::env::temp_dir().join(format!("ros2-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (mcap_in, mcap_out) = (dir.join("run.mcap"), dir.join("run-ros2.mcap"));
    let text = include_str!("../../scenarios/paper.toml");
    let keys = Keys::default();
    let mut sink = McapSink::create(
        &mcap_in,
        keys.clone(),
        metadata(keys.namespace(), Some(("paper.toml", text)), None, None),
    )
    .unwrap();
    let mut poses = Vec::new();
    for k in 0..STEPS {
        for r in 1..=4u16 {
            let id = RobotId(r);
            let pose = Pose {
                header: header(k, 0, Component::CameraLocalizer),
                robot: id,
                frame: k,
                x: f64::from(r) + 0.01 * k as f64,
                y: -0.5,
                theta: 0.1 * f64::from(r),
                quality: 1.0,
            };
            let t = 1_000_000_000 + k * 50_000_000;
            sink.record(
                &keys.robot(id, Stream::Pose),
                &codec::encode(&pose).unwrap(),
                t,
            )
            .unwrap();
            poses.push(pose);
            let cmd = Command {
                header: header(k, r, Component::Controller),
                robot: id,
                step: k,
                v: 0.3,
                w: -0.1,
                valid_until: Stamp(t + 50_000_000),
                session: 1,
            };
            sink.record(
                &keys.robot(id, Stream::Cmd),
                &codec::encode(&cmd).unwrap(),
                t,
            )
            .unwrap();
        }
    }
    sink.finish().unwrap();

    let rec = recorder::read::load(&mcap_in).unwrap();
    let report = recorder::ros2_face::to_ros2(&rec, &mcap_out, None, None).unwrap();
    // The poses' Foxglove twins are read too, and make nothing.
    assert_eq!(report.messages, rec.messages.len() as u64);
    assert_eq!(report.messages, STEPS * 4 * 3);
    assert_eq!(report.written["/robot1/pose"], STEPS);
    assert_eq!(report.written["/robot4/cmd_vel"], STEPS);
    assert_eq!(report.written["/tf"], STEPS * 4);
    assert_eq!(
        report.written["/formation_error"], STEPS,
        "one E_f per complete frame"
    );

    let bytes = std::fs::read(&mcap_out).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    // The header record's profile.
    let profile = mcap::read::LinearReader::new(&bytes)
        .unwrap()
        .find_map(|r| match r.unwrap() {
            mcap::records::Record::Header(h) => Some(h.profile),
            _ => None,
        });
    assert_eq!(profile.as_deref(), Some("ros2"));
    let mut by_topic = BTreeMap::new();
    for ch in summary.channels.values() {
        let schema = ch.schema.as_ref().unwrap();
        assert_eq!(ch.message_encoding, "cdr", "{}", ch.topic);
        assert_eq!(schema.encoding, "ros2msg");
        by_topic.insert(ch.topic.clone(), (schema.name.clone(), ch.metadata.clone()));
    }
    let (ty, meta) = &by_topic["/robot2/pose"];
    assert_eq!(ty, "geometry_msgs/msg/PoseStamped");
    assert_eq!(
        meta["topic_type_hash"],
        "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
    );
    assert!(meta["offered_qos_profiles"].contains("reliability: reliable"));
    assert_eq!(by_topic["/tf"].0, "tf2_msgs/msg/TFMessage");
    assert_eq!(by_topic["/robot1/cmd_vel"].0, "geometry_msgs/msg/Twist");

    // Every pose decoded from its CDR equals the JSON pose recorded.
    let mut seen = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let Some(r) = m
            .channel
            .topic
            .strip_prefix("/robot")
            .and_then(|t| t.strip_suffix("/pose"))
        else {
            continue;
        };
        let robot: u16 = r.parse().unwrap();
        assert_eq!(&m.data[..4], &[0, 1, 0, 0], "CDR_LE");
        let mut c = Cdr { b: &m.data, at: 4 };
        let (sec, nanosec) = (c.u32(), c.u32());
        let frame_id = c.string();
        let (x, y, z) = (c.f64(), c.f64(), c.f64());
        let (qx, qy, qz, qw) = (c.f64(), c.f64(), c.f64(), c.f64());
        assert_eq!(c.at, m.data.len(), "nothing after the pose");
        let ns = u64::from(sec) * 1_000_000_000 + u64::from(nanosec);
        let p = poses
            .iter()
            .find(|p| p.robot.0 == robot && p.header.stamp.0 == ns)
            .expect("a recorded pose of that robot and stamp");
        assert_eq!(frame_id, "world");
        assert_eq!((x, y, z), (p.x, p.y, 0.0));
        assert_eq!((qx, qy), (0.0, 0.0));
        assert!((2.0 * qz.atan2(qw) - p.theta).abs() < 1e-12);
        seen += 1;
    }
    assert_eq!(seen, STEPS * 4);
    // Another prefix names every robot topic and TF frame after it.
    let tb = dir.join("run-tb.mcap");
    let report = recorder::ros2_face::to_ros2(&rec, &tb, None, Some("tb")).unwrap();
    assert_eq!(report.written["/tb1/pose"], STEPS);
    assert!(!report.written.keys().any(|t| t.starts_with("/robot")));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_plan_far_ahead_is_placed_in_one_step_of_eq_1() {
    let s = interfaces::config::Scenario::from_toml_str(
        include_str!("../../scenarios/paper.toml"),
        "paper.toml",
    )
    .unwrap();
    let keys = Keys::default();
    let mut feed = recorder::ros2_face::Feed::new(s.clone(), keys.clone(), 0, "robot", "0");
    let plan = |step: u64| interfaces::msg::Plan {
        header: header(0, 1, Component::Controller),
        robot: RobotId(1),
        step,
        round: 1,
        y_e: [0.0; 3],
        y_hat: [0.0; 3],
        phi_hat: vec![[0.0; 3]; 3],
        u_e: vec![[0.0; 2]; 2],
        change: 0.0,
        done: true,
    };
    let key = keys.robot(RobotId(1), Stream::Plan);
    // A step number off the wire as large as it gets: one step, not u64::MAX of them.
    let out = feed.take(&key, &codec::encode(&plan(u64::MAX)).unwrap(), 0);
    assert_eq!(out.len(), 1);
    // A plan 20 000 steps on lies where the virtual robot stepped one sample at a time does.
    let out = feed.take(&key, &codec::encode(&plan(20_000)).unwrap(), 0);
    let mut vmr = plant::VirtualRobot::of_scenario(&s, 0);
    for _ in 0..20_000 {
        vmr.step(s.sampling_period.get());
    }
    let p = &out[0].payload;
    // nav_msgs/Path: header (stamp, "world"), then the poses' count and the first PoseStamped.
    let mut off = 4 + 8 + 4 + 6; // after "world\0"
    off += (4 - (off - 4) % 4) % 4;
    let n = u32::from_le_bytes(p[off..off + 4].try_into().unwrap());
    assert_eq!(n, 3, "one pose per phi_hat");
    off += 4;
    // The first pose's header: stamp and "world\0", then its position, 8-aligned.
    off += 8 + 4 + 6;
    off += (8 - (off - 4) % 8) % 8;
    let x = f64::from_le_bytes(p[off..off + 8].try_into().unwrap());
    let y = f64::from_le_bytes(p[off + 8..off + 16].try_into().unwrap());
    // phi_hat = 0: the robot is where its virtual robot is.
    assert!(
        (x - vmr.pose.x).abs() < 1e-9 && (y - vmr.pose.y).abs() < 1e-9,
        "{x} {y} vs {:?}",
        vmr.pose
    );
}
