//! `recorder record` over Zenoh on loopback: what was published is in the file, with schemas,
//! counts and monotonic stamps; SIGTERM closes the file, SIGKILL loses only the open chunk.

use interfaces::codec;
use interfaces::keys::{Keys, Stream};
use interfaces::msg::{Command, Pose};
use interfaces::net::NetSettings;
use interfaces::{Component, Header, RobotId, Sender, Stamp};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command as Process, Stdio};
use std::time::Duration;
use zenoh::Wait;

struct Reaped(Child);
impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn header(k: u64) -> Header {
    Header {
        stamp: Stamp(1_000_000_000 + k * 50_000_000),
        seq: k,
        sender: Sender {
            system: 2,
            component: Component::Controller,
        },
    }
}

/// Starts a recorder connected to a fresh test session; returns both once it is recording, with
/// the test session's port. `{dir}` in `extra` stands for the recording's directory.
fn start(name: &str, extra: &[&str]) -> (zenoh::Session, Keys, Reaped, PathBuf, u16) {
    let (p_test, p_rec) = (free_port(), free_port());
    let ns = format!("rec{}{name}", std::process::id());
    let dir = std::env::temp_dir().join(&ns);
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("run.mcap");
    let mut config = zenoh::Config::default();
    let net = NetSettings {
        listen: vec![format!("tcp/127.0.0.1:{p_test}")],
        connect: vec![],
        ..NetSettings::default()
    };
    for (k, v) in net.config_pairs() {
        config.insert_json5(&k, &v).unwrap();
    }
    let session = zenoh::open(config).wait().unwrap();
    let mut child = Process::new(env!("CARGO_BIN_EXE_recorder"))
        .args(["record", "--out", out.to_str().unwrap(), "--namespace", &ns])
        .args([
            "--listen",
            &format!("tcp/127.0.0.1:{p_rec}"),
            "--connect",
            &format!("tcp/127.0.0.1:{p_test}"),
        ])
        .args(
            extra
                .iter()
                .map(|a| a.replace("{dir}", dir.to_str().unwrap())),
        )
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    assert!(lines.next().unwrap().unwrap().contains("recording"));
    // Keep draining stderr, so that the recorder's last words do not hit a closed pipe.
    std::thread::spawn(move || for _ in lines {});
    // The recorder declares its token once its file and subscriptions are ready; declarations
    // arrive in order, so once the token is here its subscription is too.
    let keys = Keys::new(ns);
    let alive = session
        .liveliness()
        .declare_subscriber(keys.liveliness(0, Component::Recorder))
        .history(true)
        .wait()
        .unwrap();
    alive
        .recv_timeout(Duration::from_secs(20))
        .unwrap()
        .expect("the recorder's liveliness token within 20 s");
    (session, keys, Reaped(child), out, p_test)
}

/// Waits until `done` holds (polling, at most 20 s): a condition, never a fixed time.
fn wait_until(what: &str, mut done: impl FnMut() -> bool) {
    let until = std::time::Instant::now() + Duration::from_secs(20);
    while !done() {
        assert!(
            std::time::Instant::now() < until,
            "still waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The messages on `topic` in the recording so far (its flushed chunks).
fn count(path: &Path, topic: &str) -> u64 {
    std::fs::read(path)
        .map(|b| total(&recorder::info::read(&b), topic))
        .unwrap_or(0)
}

fn publish(session: &zenoh::Session, keys: &Keys, poses: u64, commands: u64) {
    for k in 0..poses.max(commands) {
        if k < poses {
            publish_pose(session, keys, k);
        }
        if k < commands {
            let c = Command {
                header: header(k),
                robot: RobotId(2),
                step: k,
                v: 0.1,
                w: 0.0,
                valid_until: Stamp(0),
                session: 1,
            };
            session
                .put(
                    keys.robot(RobotId(2), Stream::Cmd),
                    codec::encode(&c).unwrap(),
                )
                .wait()
                .unwrap();
        }
        // A publisher's pace (200 Hz), so that flushes and splits fall between messages: the
        // input's timing, not a wait for the recorder.
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn signal(child: &Child, sig: &str) {
    let ok = Process::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok);
}

fn read(path: &Path) -> recorder::info::Info {
    recorder::info::read(&std::fs::read(path).unwrap())
}

#[test]
fn what_was_published_is_recorded() {
    let (session, keys, mut rec, out, _) = start("term", &[]);
    let token = session
        .liveliness()
        .declare_token(keys.liveliness(5, Component::RobotBridge))
        .wait()
        .unwrap();
    publish(&session, &keys, 50, 30);
    token.undeclare().wait().unwrap();
    let alive_key = keys.liveliness(5, Component::RobotBridge);
    wait_until("every message in the file", || {
        count(&out, &keys.robot(RobotId(2), Stream::Pose)) == 50
            && count(&out, &keys.robot(RobotId(2), Stream::Cmd)) == 30
            && count(&out, &alive_key) == 2
    });
    signal(&rec.0, "-TERM");
    assert!(rec.0.wait().unwrap().success());
    let info = read(&out);
    assert!(info.truncated.is_none(), "{:?}", info.truncated);
    let pose = &info.channels[&keys.robot(RobotId(2), Stream::Pose)];
    let cmd = &info.channels[&keys.robot(RobotId(2), Stream::Cmd)];
    let fox = &info.channels[&format!("{}/foxglove", keys.robot(RobotId(2), Stream::Pose))];
    assert_eq!((pose.messages, cmd.messages, fox.messages), (50, 30, 50));
    assert_eq!(pose.schema.as_deref(), Some("adrfc.Pose"));
    assert_eq!(cmd.schema.as_deref(), Some("adrfc.Command"));
    assert_eq!(fox.schema.as_deref(), Some("foxglove.PoseInFrame"));
    assert!(pose.monotonic && cmd.monotonic && fox.monotonic);
    // The token appeared and went away: both recorded on its key.
    let alive = &info.channels[&keys.liveliness(5, Component::RobotBridge)];
    assert_eq!(alive.messages, 2);
    assert_eq!(alive.schema.as_deref(), Some("adrfc.Liveliness"));
    let rec = recorder::read::load(&out).unwrap();
    let alive_key = keys.liveliness(5, Component::RobotBridge);
    let states: Vec<&[u8]> = rec.topic(&alive_key).map(|m| m.data.as_slice()).collect();
    assert_eq!(
        states,
        [&b"{\"alive\":true}"[..], &b"{\"alive\":false}"[..]]
    );
    let _ = session.close().wait();
}

#[test]
fn a_killed_recorder_leaves_its_flushed_chunks_readable() {
    let (session, keys, mut rec, out, _) = start("kill", &["--flush-every", "0.2"]);
    publish(&session, &keys, 40, 0);
    let pose = keys.robot(RobotId(2), Stream::Pose);
    wait_until("the 40 poses in flushed chunks", || {
        count(&out, &pose) == 40
    });
    signal(&rec.0, "-KILL");
    let _ = rec.0.wait();
    let info = read(&out);
    assert_eq!(
        info.channels[&keys.robot(RobotId(2), Stream::Pose)].messages,
        40
    );
    assert!(
        info.truncated.is_some(),
        "a killed recorder writes no summary"
    );
    let _ = session.close().wait();
}

fn total(info: &recorder::info::Info, topic: &str) -> u64 {
    info.channels.get(topic).map_or(0, |c| c.messages)
}

#[test]
fn live_rerun_file_and_split_files_hold_everything() {
    let (session, keys, mut rec, out, _) = start(
        "split",
        &[
            "--split-size",
            "4k",
            "--flush-every",
            "0.05",
            "--rrd",
            "{dir}/live.rrd",
        ],
    );
    publish(&session, &keys, 120, 120);
    let dir = out.parent().unwrap().to_owned();
    let files = || {
        let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.file_name().unwrap().to_string_lossy().starts_with("run-"))
            .collect();
        files.sort();
        files
    };
    let (pose, cmd) = (
        keys.robot(RobotId(2), Stream::Pose),
        keys.robot(RobotId(2), Stream::Cmd),
    );
    wait_until("every message in the split files", || {
        let f = files();
        f.iter().map(|f| count(f, &pose)).sum::<u64>() == 120
            && f.iter().map(|f| count(f, &cmd)).sum::<u64>() == 120
    });
    signal(&rec.0, "-INT");
    assert!(rec.0.wait().unwrap().success());
    let files = files();
    assert!(files.len() >= 2, "split into {files:?}");
    let (mut poses, mut cmds) = (0, 0);
    for f in &files {
        let info = read(f);
        assert!(info.truncated.is_none(), "{f:?}: {:?}", info.truncated);
        poses += total(&info, &pose);
        cmds += total(&info, &cmd);
    }
    assert_eq!((poses, cmds), (120, 120));
    // The live Rerun file sink decodes.
    let rrd = std::fs::File::open(dir.join("live.rrd")).unwrap();
    let n = re_log_encoding::DecoderApp::decode_lazy(BufReader::new(rrd))
        .collect::<Result<Vec<_>, _>>()
        .unwrap()
        .len();
    assert!(n > 2, "{n} Rerun messages");
    let _ = session.close().wait();
}

#[test]
fn low_disk_space_stops_the_recording_cleanly() {
    let (session, keys, mut rec, out, _) = start(
        "disk",
        &["--min-free-mb", "999999999", "--flush-every", "0.1"],
    );
    publish(&session, &keys, 5, 0);
    let status = rec.0.wait().unwrap();
    assert_eq!(status.code(), Some(3));
    // The file is closed with its summary.
    let info = read(&out);
    assert!(info.truncated.is_none(), "{:?}", info.truncated);
    let _ = session.close().wait();
}

#[test]
fn replay_republishes_with_the_recorded_spacing() {
    let (session, keys, mut rec, out, port) = start("replay", &[]);
    publish(&session, &keys, 30, 10);
    wait_until("every message in the file", || {
        count(&out, &keys.robot(RobotId(2), Stream::Pose)) == 30
            && count(&out, &keys.robot(RobotId(2), Stream::Cmd)) == 10
    });
    signal(&rec.0, "-TERM");
    assert!(rec.0.wait().unwrap().success());
    // Replay into the test session, at double speed, and count what arrives.
    let sub = session
        .declare_subscriber(format!("{}/**", keys.namespace()))
        .wait()
        .unwrap();
    let o = Process::new(env!("CARGO_BIN_EXE_recorder"))
        .args(["replay", out.to_str().unwrap(), "--speed", "2"])
        .args(["--listen", &format!("tcp/127.0.0.1:{}", free_port())])
        .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // Receive until the replayed poses and commands are all here (or 20 s have passed).
    let (pose, cmd) = (
        keys.robot(RobotId(2), Stream::Pose),
        keys.robot(RobotId(2), Stream::Cmd),
    );
    let mut got = std::collections::BTreeMap::<String, u64>::new();
    let until = std::time::Instant::now() + Duration::from_secs(20);
    while got.get(&pose) < Some(&30) || got.get(&cmd) < Some(&10) {
        let left = until.saturating_duration_since(std::time::Instant::now());
        match sub.recv_timeout(left) {
            Ok(Some(s)) => *got.entry(s.key_expr().as_str().to_owned()).or_insert(0) += 1,
            _ => break,
        }
    }
    // Anything that came with them (no twins must be among it).
    while let Ok(Some(s)) = sub.try_recv() {
        *got.entry(s.key_expr().as_str().to_owned()).or_insert(0) += 1;
    }
    assert_eq!(
        got.get(&keys.robot(RobotId(2), Stream::Pose)),
        Some(&30),
        "{got:?}"
    );
    assert_eq!(got.get(&keys.robot(RobotId(2), Stream::Cmd)), Some(&10));
    assert!(
        got.keys().all(|k| !k.ends_with("/foxglove")),
        "twins are not republished"
    );
    let _ = session.close().wait();
}

/// The x of a `geometry_msgs/msg/PoseStamped` in CDR: after the encapsulation header, the
/// stamp (2 x 4 bytes) and the frame id (a 4-byte length, "world" and its NUL), aligned to 8
/// from the end of the header.
fn pose_stamped_x(cdr: &[u8]) -> f64 {
    assert_eq!(&cdr[..4], &[0, 1, 0, 0], "CDR little endian");
    assert_eq!(&cdr[12..22], b"\x06\0\0\0world\0");
    f64::from_le_bytes(cdr[28..36].try_into().unwrap())
}

#[test]
fn the_ros2_face_goes_live_and_the_ros2_profile_is_recorded() {
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/paper.toml");
    let (session, keys, mut rec, out, _) = start(
        "ros2",
        &["--scenario", scenario, "--ros2", "9", "--profile", "ros2"],
    );
    // The node's token and robot 2's pose publisher's, as rmw_zenoh's graph cache reads them.
    let tokens = session
        .liveliness()
        .declare_subscriber("@ros2_lv/9/**")
        .history(true)
        .wait()
        .unwrap();
    let data = session.declare_subscriber("9/**").wait().unwrap();
    let pose_key = "9/robot2/pose/geometry_msgs::msg::dds_::PoseStamped_/RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8";
    let mut names = Vec::new();
    wait_until("the face's tokens", || {
        while let Ok(Some(s)) = tokens.try_recv() {
            names.push(s.key_expr().as_str().to_owned());
        }
        names.iter().any(|t| t.ends_with("/NN/%/%/adrfc"))
            && names.iter().any(|t| {
                t.contains("/MP/%/%/adrfc/%robot2%pose/geometry_msgs::msg::dds_::PoseStamped_/")
            })
    });
    // Poses until the face's subscription route is up and the first CDR pose arrives.
    let mut got = Vec::new();
    let mut k = 0;
    wait_until("CDR poses on the ROS 2 key", || {
        publish_pose(&session, &keys, k);
        k += 1;
        while let Ok(Some(s)) = data.try_recv() {
            if s.key_expr().as_str() == pose_key {
                let a = s
                    .attachment()
                    .expect("rmw_zenoh drops a sample without one");
                got.push((s.payload().to_bytes().to_vec(), a.to_bytes().to_vec()));
            }
        }
        got.len() >= 3
    });
    for (cdr, a) in &got {
        assert_eq!(a.len(), 33, "sequence, source timestamp, GID");
        let source_ns = i64::from_le_bytes(a[8..16].try_into().unwrap());
        assert!(
            source_ns > 1_600_000_000_000_000_000,
            "a system time: {source_ns}"
        );
        assert_eq!(a[16], 16, "a GID of 16 bytes");
        assert_eq!(&a[17..], &got[0].1[17..], "one publisher, one GID");
        let x = pose_stamped_x(cdr);
        assert!(
            x >= 0.0 && (x * 10.0 - (x * 10.0).round()).abs() < 1e-9,
            "{x}"
        );
    }
    let seqs: Vec<i64> = got
        .iter()
        .map(|(_, a)| i64::from_le_bytes(a[..8].try_into().unwrap()))
        .collect();
    assert!(seqs.windows(2).all(|w| w[1] == w[0] + 1), "{seqs:?}");
    signal(&rec.0, "-TERM");
    assert!(rec.0.wait().unwrap().success());
    // The file is of the ros2 profile: the same poses as CDR, with their ros2msg schema.
    let bytes = std::fs::read(&out).unwrap();
    let profile = mcap::read::LinearReader::new(&bytes)
        .unwrap()
        .find_map(|r| match r.unwrap() {
            mcap::records::Record::Header(h) => Some(h.profile),
            _ => None,
        });
    assert_eq!(profile.as_deref(), Some("ros2"));
    let xs: Vec<f64> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == "/robot2/pose")
        .map(|m| {
            let s = m.channel.schema.as_ref().unwrap();
            assert_eq!(
                (
                    s.name.as_str(),
                    s.encoding.as_str(),
                    m.channel.message_encoding.as_str()
                ),
                ("geometry_msgs/msg/PoseStamped", "ros2msg", "cdr")
            );
            pose_stamped_x(&m.data)
        })
        .collect();
    assert_eq!(xs.len() as u64, k, "every pose published");
    for (n, x) in xs.iter().enumerate() {
        assert!((x - 0.1 * n as f64).abs() < 1e-12, "{n}: {x}");
    }
    let _ = session.close().wait();
}

fn publish_pose(session: &zenoh::Session, keys: &Keys, k: u64) {
    let p = Pose {
        header: header(k),
        robot: RobotId(2),
        frame: k,
        x: 0.1 * k as f64,
        y: 0.0,
        theta: 0.2,
        quality: 1.0,
    };
    session
        .put(
            keys.robot(RobotId(2), Stream::Pose),
            codec::encode(&p).unwrap(),
        )
        .wait()
        .unwrap();
}
