//! `fleet up --ros2` seen as a ROS 2 tool sees it, by a plain Zenoh session that knows
//! nothing of the stack's `ros2` crate: it parses rmw_zenoh's liveliness tokens, checks every
//! sample's attachment, decodes the CDR of poses and commands by the rules, and finds in them
//! the JSON poses and commands of the run's recording.

use e2e_tests::{bin, scenario_path, tmp, Net};
use interfaces::keys::{Keys, Stream};
use interfaces::msg::{Command, Odom, Pose};
use std::collections::BTreeMap;
use std::process::Command as Process;
use std::sync::{Arc, Mutex};
use zenoh::Wait;

const DOMAIN: u32 = 42;
/// The type hashes Jazzy publishes for these types (REP-2016), written out here.
const POSE_STAMPED: &str = "geometry_msgs::msg::dds_::PoseStamped_/RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8";
const TWIST: &str = "geometry_msgs::msg::dds_::Twist_/RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a";

/// A token, split as rmw_zenoh's docs/design.md lays it out:
/// `@ros2_lv/<domain>/<zid>/<nid>/<eid>/<kind>/<enclave>/<namespace>/<node>[/<topic>/<type>/<hash>/<qos>]`.
#[derive(Debug, Clone)]
struct Token {
    /// The whole key (its XXH3-128 is the publisher's GID).
    key: String,
    zid: String,
    kind: String,
    node: String,
    /// Demangled (`%` back to `/`), with its type and hash as a data key holds them.
    topic: Option<(String, String, String)>,
}

fn parse_token(key: &str) -> Token {
    let c: Vec<&str> = key.split('/').collect();
    assert_eq!(c[0], "@ros2_lv", "{key}");
    assert_eq!(c[1], DOMAIN.to_string(), "{key}");
    assert!(c.len() == 9 || c.len() == 13, "{key}: {} chunks", c.len());
    assert_eq!(
        (c[6], c[7]),
        ("%", "%"),
        "the root enclave and namespace: {key}"
    );
    Token {
        key: key.to_owned(),
        zid: c[2].to_owned(),
        kind: c[5].to_owned(),
        node: c[8].to_owned(),
        topic: (c.len() == 13)
            .then(|| (c[9].replace('%', "/"), c[10].to_owned(), c[11].to_owned())),
    }
}

/// Little-endian CDR after its 4-byte encapsulation header, each primitive aligned to its size
/// from the end of the header.
struct Cdr<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Cdr<'a> {
    fn new(b: &'a [u8]) -> Cdr<'a> {
        assert_eq!(&b[..4], &[0, 1, 0, 0], "CDR_LE, no options");
        Cdr { b, at: 4 }
    }
    fn take<const N: usize>(&mut self) -> [u8; N] {
        while !(self.at - 4).is_multiple_of(N) {
            self.at += 1;
        }
        let v = self.b[self.at..self.at + N].try_into().unwrap();
        self.at += N;
        v
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take::<4>())
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.take::<8>())
    }
    fn string(&mut self) -> String {
        let n = self.u32() as usize;
        let s = String::from_utf8(self.b[self.at..self.at + n - 1].to_vec()).unwrap();
        assert_eq!(self.b[self.at + n - 1], 0);
        self.at += n;
        s
    }
}

/// (key, payload, attachment) of every sample on the domain's keys, in arrival order.
type Samples = Arc<Mutex<Vec<(String, Vec<u8>, Option<Vec<u8>>)>>>;

#[test]
fn ros2_tools_see_the_poses_and_commands_of_the_json_streams() {
    let net = Net::new("ros2");
    let out = tmp("ros2");
    // Real time: the simulated bases publish odometry only then.
    let steps = 60u64;
    let up = Process::new(bin("fleet"))
        .arg("up")
        .arg(scenario_path())
        .args(["--out", out.to_str().unwrap(), "--no-rrd"])
        .args(["--clock", "realtime", "--steps", &steps.to_string()])
        .args(["--ros2", &DOMAIN.to_string()])
        .args(net.args())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let session = net.session();
    let samples: Samples = Arc::default();
    let s2 = samples.clone();
    let _data = session
        .declare_subscriber(format!("{DOMAIN}/**"))
        .callback(move |s| {
            s2.lock().unwrap().push((
                s.key_expr().as_str().to_owned(),
                s.payload().to_bytes().to_vec(),
                s.attachment().map(|a| a.to_bytes().to_vec()),
            ))
        })
        .wait()
        .unwrap();
    let tokens: Arc<Mutex<Vec<String>>> = Arc::default();
    let t2 = tokens.clone();
    let _tokens = session
        .liveliness()
        .declare_subscriber(format!("@ros2_lv/{DOMAIN}/**"))
        .history(true)
        .callback(move |s| {
            if s.kind() == zenoh::sample::SampleKind::Put {
                t2.lock().unwrap().push(s.key_expr().as_str().to_owned());
            }
        })
        .wait()
        .unwrap();
    let o = up.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    let all = format!("{}{stderr}", String::from_utf8_lossy(&o.stdout));
    // 60 steps are too few to converge: the run must end, not succeed.
    assert!(e2e_tests::ran_to_the_end(o.status.success(), &all), "{all}");
    assert!(
        stderr.contains(&format!("ROS 2 face on domain {DOMAIN}")),
        "fleet up says where to look: {stderr}"
    );

    // The graph: one node `adrfc`, and a publisher token for every key data came on, of the
    // same session.
    let tokens: Vec<Token> = tokens
        .lock()
        .unwrap()
        .iter()
        .map(|k| parse_token(k))
        .collect();
    let nodes: Vec<&Token> = tokens.iter().filter(|t| t.kind == "NN").collect();
    assert_eq!(nodes.len(), 1, "{tokens:?}");
    assert_eq!(nodes[0].node, "adrfc");
    let publishers: BTreeMap<String, &Token> = tokens
        .iter()
        .filter(|t| t.kind == "MP")
        .map(|t| {
            assert_eq!(t.zid, nodes[0].zid, "one session: {t:?}");
            let (topic, ty, hash) = t.topic.clone().unwrap();
            (format!("{DOMAIN}{topic}/{ty}/{hash}"), t)
        })
        .collect();
    let samples = samples.lock().unwrap();
    assert!(!samples.is_empty(), "no sample on {DOMAIN}/**: {stderr}");
    let mut per_key: BTreeMap<&str, Vec<(i64, [u8; 16])>> = BTreeMap::new();
    for (key, _, a) in samples.iter() {
        assert!(
            publishers.contains_key(key),
            "{key} has no publisher token (ros2 topic list would not show it)"
        );
        let a = a.as_ref().unwrap_or_else(|| panic!("{key}: no attachment"));
        assert_eq!(a.len(), 33, "{key}: sequence, timestamp, GID length, GID");
        assert_eq!(a[16], 16, "{key}");
        per_key.entry(key).or_default().push((
            i64::from_le_bytes(a[..8].try_into().unwrap()),
            a[17..33].try_into().unwrap(),
        ));
    }
    let mut gids = std::collections::BTreeSet::new();
    for (key, seen) in &per_key {
        // Numbered 1, 2, ... by its publisher from its first sample: none lost or reordered
        // once this subscriber was in place.
        assert!(
            seen.windows(2).all(|w| w[1].0 == w[0].0 + 1),
            "{key}: {:?}",
            seen.iter().map(|s| s.0).collect::<Vec<_>>()
        );
        assert!(seen.iter().all(|s| s.1 == seen[0].1), "{key}: one GID");
        assert!(gids.insert(seen[0].1), "{key}: a GID of its own");
        // rmw_zenoh's GID: XXH3-128 of the publisher's token, low 64 bits first.
        let token = &publishers[*key].key;
        assert_eq!(
            seen[0].1,
            xxhash_rust::xxh3::xxh3_128(token.as_bytes()).to_le_bytes(),
            "{key}: the GID of {token}"
        );
    }
    for i in 1..=4 {
        for t in ["pose", "odom", "cmd_vel", "plan"] {
            assert!(
                per_key
                    .keys()
                    .any(|k| k.starts_with(&format!("{DOMAIN}/robot{i}/{t}/"))),
                "/robot{i}/{t}: {:?}",
                per_key.keys().collect::<Vec<_>>()
            );
        }
    }
    for t in ["tf", "formation_error", "diagnostics"] {
        assert!(
            per_key
                .keys()
                .any(|k| k.starts_with(&format!("{DOMAIN}/{t}/"))),
            "/{t}"
        );
    }

    // The run's JSON streams, as recorded.
    let rec = recorder::read::load(&out.join("run.mcap")).unwrap();
    let keys = Keys::new(net.namespace.clone());
    for i in 1..=4u16 {
        let id = interfaces::RobotId(i);
        let poses: Vec<Pose> = rec
            .topic(&keys.robot(id, Stream::Pose))
            .map(|m| interfaces::codec::decode(&m.data).unwrap())
            .collect();
        let live: Vec<(u64, f64, f64, f64)> = samples
            .iter()
            .filter(|(k, _, _)| *k == format!("{DOMAIN}/robot{i}/pose/{POSE_STAMPED}"))
            .map(|(_, b, _)| {
                let mut c = Cdr::new(b);
                let ns = u64::from(c.u32()) * 1_000_000_000 + u64::from(c.u32());
                assert_eq!(c.string(), "world");
                let (x, y, z) = (c.f64(), c.f64(), c.f64());
                let (qx, qy, qz, qw) = (c.f64(), c.f64(), c.f64(), c.f64());
                assert_eq!(c.at, b.len());
                assert_eq!((z, qx, qy), (0.0, 0.0, 0.0));
                (ns, x, y, 2.0 * qz.atan2(qw))
            })
            .collect();
        assert!(
            !live.is_empty(),
            "robot {i}: no pose on its PoseStamped key"
        );
        // Every pose of the JSON stream from the first one seen, in order, the same numbers.
        let from = poses
            .iter()
            .position(|p| p.header.stamp.0 == live[0].0)
            .expect("the first live pose is one of the recording's");
        assert_eq!(live.len(), poses.len() - from, "robot {i}");
        for (p, (ns, x, y, th)) in poses[from..].iter().zip(&live) {
            assert_eq!((p.header.stamp.0, p.x, p.y), (*ns, *x, *y), "robot {i}");
            assert!(
                (interfaces::angle::wrap(p.theta - th)).abs() < 1e-12,
                "robot {i}"
            );
        }
        // The bridge's odometry, as Odometry.
        let odoms: Vec<Odom> = rec
            .topic(&keys.robot(id, Stream::Odom))
            .map(|m| interfaces::codec::decode(&m.data).unwrap())
            .collect();
        let live: Vec<(u64, [f64; 5])> = samples
            .iter()
            .filter(|(k, _, _)| {
                k.starts_with(&format!(
                    "{DOMAIN}/robot{i}/odom/nav_msgs::msg::dds_::Odometry_/"
                ))
            })
            .map(|(_, b, _)| {
                let mut c = Cdr::new(b);
                let ns = u64::from(c.u32()) * 1_000_000_000 + u64::from(c.u32());
                assert_eq!(c.string(), format!("robot{i}/odom"));
                assert_eq!(c.string(), format!("robot{i}/base_link"));
                let (x, y, _z) = (c.f64(), c.f64(), c.f64());
                let (_, _, qz, qw) = (c.f64(), c.f64(), c.f64(), c.f64());
                let _covariance: Vec<f64> = (0..36).map(|_| c.f64()).collect();
                let (v, _, _, _, _, w) = (c.f64(), c.f64(), c.f64(), c.f64(), c.f64(), c.f64());
                let _covariance: Vec<f64> = (0..36).map(|_| c.f64()).collect();
                assert_eq!(c.at, b.len());
                (ns, [x, y, 2.0 * qz.atan2(qw), v, w])
            })
            .collect();
        assert!(!live.is_empty(), "robot {i}: no odometry");
        let from = odoms
            .iter()
            .position(|o| o.header.stamp.0 == live[0].0)
            .expect("the first live odometry is one of the recording's");
        assert_eq!(live.len(), odoms.len() - from, "robot {i}");
        for (o, (ns, [x, y, th, v, w])) in odoms[from..].iter().zip(&live) {
            assert_eq!(
                (o.header.stamp.0, o.x, o.y, o.v, o.w),
                (*ns, *x, *y, *v, *w),
                "robot {i}"
            );
            assert!(
                interfaces::angle::wrap(o.theta - th).abs() < 1e-12,
                "robot {i}"
            );
        }
        // The commands the controller sent, as Twists.
        let cmds: Vec<Command> = rec
            .topic(&keys.robot(id, Stream::Cmd))
            .map(|m| interfaces::codec::decode(&m.data).unwrap())
            .collect();
        let twists: Vec<(f64, f64)> = samples
            .iter()
            .filter(|(k, _, _)| *k == format!("{DOMAIN}/robot{i}/cmd_vel/{TWIST}"))
            .map(|(_, b, _)| {
                let mut c = Cdr::new(b);
                let v: Vec<f64> = (0..6).map(|_| c.f64()).collect();
                assert_eq!(c.at, b.len());
                assert_eq!((v[1], v[2], v[3], v[4]), (0.0, 0.0, 0.0, 0.0));
                (v[0], v[5])
            })
            .collect();
        assert!(
            twists.len() as u64 >= steps / 2,
            "robot {i}: {} twists",
            twists.len()
        );
        let tail: Vec<(f64, f64)> = cmds[cmds.len() - twists.len()..]
            .iter()
            .map(|c| (c.v, c.w))
            .collect();
        assert_eq!(twists, tail, "robot {i}: cmd_vel is the commands sent");
    }
    let _ = session.close().wait();
    std::fs::remove_dir_all(&out).ok();
}
