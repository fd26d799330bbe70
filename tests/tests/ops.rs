//! Operations with the real binaries over Zenoh on loopback: bases start disarmed, `fleet arm`,
//! `fleet estop` (latched until `--release`), `fleet status --once --json`, and the MAVLink
//! gateway seen by a ground station that is this test: it reads the frames with its own parser
//! and CRC (written from the MAVLink v2 spec, not the crate the gateway uses) and disarms a
//! robot with a COMMAND_LONG over UDP.

use e2e_tests::gcs::{ack_of, command_long, key_of, parse, timestamp_now, Frame, Signing};
use e2e_tests::{bin, Net};
use interfaces::keys::{Keys, Stream};
use interfaces::telemetry::Heartbeat;
use interfaces::Component;
use std::collections::BTreeMap;
use std::net::{SocketAddr, UdpSocket};
use std::process::{Child, Command as Process, Stdio};
use std::time::{Duration, Instant};
use zenoh::Wait;

struct Kill(Vec<Child>);

impl Drop for Kill {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn fleet(net: &Net, args: &[&str]) -> (bool, String) {
    e2e_tests::run_text(Process::new(bin("fleet")).args(args).args(net.args()))
}

/// `fleet status --once --json`: (system, component) -> row.
fn status(net: &Net) -> BTreeMap<(u64, String), serde_json::Value> {
    let o = Process::new(bin("fleet"))
        .args(["status", "--once", "--json"])
        .args(net.args())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    e2e_tests::status_rows(&v)
}

/// Reads frames until `want` returns true for one (or panics after `secs`), remembering where
/// each vehicle's frames come from.
fn until(
    gcs: &UdpSocket,
    key: &[u8; 32],
    from: &mut BTreeMap<u8, SocketAddr>,
    secs: u64,
    what: &str,
    mut want: impl FnMut(&Frame) -> bool,
) -> Frame {
    let end = Instant::now() + Duration::from_secs(secs);
    let mut buf = [0u8; 512];
    while Instant::now() < end {
        if let Ok((n, addr)) = gcs.recv_from(&mut buf) {
            if let Some(f) = parse(&buf[..n], Some(key)) {
                // Telemetry out is signed with the lab's key.
                assert_eq!(
                    f.signature_ok,
                    Some(true),
                    "an unsigned or forged frame: {f:?}"
                );
                from.insert(f.sys, addr);
                if want(&f) {
                    return f;
                }
            }
        }
    }
    panic!("no {what} within {secs} s");
}

/// The controllers' stand-in: forward at 0.2 m/s for robots 1 and 2, every 50 ms, each
/// command valid for 0.5 s, until `stop`.
fn commands(
    net: &Net,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> std::thread::JoinHandle<()> {
    let session = net.session();
    let keys = Keys::new(net.namespace.clone());
    std::thread::spawn(move || {
        let mut step = 0u64;
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            for id in [1u16, 2] {
                let now = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .unwrap()
                    .as_nanos() as u64;
                let c = interfaces::msg::Command {
                    header: interfaces::Header {
                        stamp: interfaces::Stamp(now),
                        seq: step + 1,
                        sender: interfaces::Sender {
                            system: id,
                            component: Component::Controller,
                        },
                    },
                    robot: interfaces::RobotId(id),
                    step,
                    v: 0.2,
                    w: 0.0,
                    valid_until: interfaces::Stamp(now + 500_000_000),
                    session: 1,
                };
                let b = interfaces::codec::encode(&c).unwrap();
                let _ = session
                    .put(keys.robot(interfaces::RobotId(id), Stream::Cmd), b)
                    .wait();
            }
            step += 1;
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = session.close().wait();
    })
}

#[test]
fn bases_start_disarmed_and_obey_arm_estop_and_a_ground_station() {
    let net = Net::new("ops");
    let mut procs = Kill(Vec::new());
    for id in ["1", "2"] {
        procs.0.push(
            Process::new(bin("robot-bridge"))
                .args(["run", "--sim", "--robot", id])
                .args(net.args())
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap(),
        );
    }
    let gcs = UdpSocket::bind("127.0.0.1:0").unwrap();
    gcs.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let url = format!("udpout:{}", gcs.local_addr().unwrap());
    // The lab's signing key, as docs/src/guide/lan.md makes it; the ground station takes its passphrase.
    let dir = e2e_tests::tmp("ops-mavlink");
    let key_file = dir.join("mavlink.key");
    let (ok, text) = fleet(&net, &["mavlink", "--keygen", key_file.to_str().unwrap()]);
    assert!(ok, "{text}");
    let key = key_of(&std::fs::read_to_string(&key_file).unwrap());
    let mut ts = timestamp_now();
    let mut signed = |seq: u8, target: u8, command: u16, p1: f32| {
        ts += 1;
        command_long(
            seq,
            target,
            command,
            p1,
            Signing::Signed {
                key: &key,
                link: 1,
                ts,
            },
        )
    };
    let gateway_log = dir.join("gateway.log");
    procs.0.push(
        Process::new(bin("fleet"))
            .args(["mavlink", "--url", &url, "--heading", "90", "--key"])
            .arg(&key_file)
            .args(net.args())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&gateway_log).unwrap())
            .spawn()
            .unwrap(),
    );
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let publisher = commands(&net, std::sync::Arc::clone(&stop));
    // Zenoh's view: the bridges' heartbeats and odometry.
    let session = net.session();
    let keys = Keys::new(net.namespace.clone());
    // Unbounded channels: a bounded subscriber queue that fills up would hold up the session.
    let (beat_tx, beats) = std::sync::mpsc::channel::<Heartbeat>();
    let (odom_tx, odom) = std::sync::mpsc::channel::<interfaces::msg::Odom>();
    let _beats = session
        .declare_subscriber(keys.all_robots(Stream::Heartbeat))
        .callback(move |s| {
            if let Ok(h) = interfaces::codec::decode::<Heartbeat>(&s.payload().to_bytes()) {
                let _ = beat_tx.send(h);
            }
        })
        .wait()
        .unwrap();
    let _odom = session
        .declare_subscriber(keys.all_robots(Stream::Odom))
        .callback(move |s| {
            if let Ok(o) =
                interfaces::codec::decode::<interfaces::msg::Odom>(&s.payload().to_bytes())
            {
                let _ = odom_tx.send(o);
            }
        })
        .wait()
        .unwrap();
    // The next heartbeat of robot's bridge (older ones still queued are skipped).
    let next_beat = |robot: u16| {
        while beats.try_recv().is_ok() {}
        let end = Instant::now() + Duration::from_secs(10);
        while Instant::now() < end {
            if let Ok(h) = beats.recv_timeout(Duration::from_millis(100)) {
                if h.header.sender.system == robot
                    && h.header.sender.component == Component::RobotBridge
                {
                    return h;
                }
            }
        }
        panic!("robot {robot}'s bridge does not beat");
    };
    // The speed of robot's base in its next odometry after `settle` (older ones skipped).
    // The speed of robot's base in an odometry it stamped after this call. Every order is
    // confirmed before this is asked (the bridge applies an order, then publishes odometry and
    // its confirming heartbeat in the same loop), so that odometry shows the order's effect.
    let speed = |robot: u16| {
        let since = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos() as u64;
        let end = Instant::now() + Duration::from_secs(10);
        while Instant::now() < end {
            if let Ok(o) = odom.recv_timeout(Duration::from_millis(100)) {
                if o.robot.0 == robot && o.header.stamp.0 >= since {
                    return o.v;
                }
            }
        }
        panic!("no odometry of robot {robot}");
    };
    // An armed base moves with the next command (they come every 50 ms): wait for it.
    let moves = |robot: u16| {
        let end = Instant::now() + Duration::from_secs(10);
        while Instant::now() < end {
            if speed(robot) == 0.2 {
                return true;
            }
        }
        false
    };
    let h = next_beat(1);
    assert!(!h.armed, "a base starts disarmed: {h:?}");
    assert_eq!((speed(1), speed(2)), (0.0, 0.0), "disarmed bases stay");
    // ...although the commands reached them (counted as arriving while disarmed).
    let rows = status(&net);
    for id in [1u64, 2] {
        let r = &rows[&(id, "robot-bridge".to_owned())];
        assert!(
            r["counters"]["commands_disarmed"].as_f64().unwrap() > 0.0,
            "{r}"
        );
    }

    let (ok, text) = fleet(&net, &["arm", "--timeout", "10"]);
    assert!(ok && text.contains("confirmed by 2 base(s)"), "{text}");
    assert!(moves(1) && moves(2), "armed bases move");

    // The ground station sees two armed ground rovers (component 1), on the map near the origin,
    // with a battery.
    let mut from = BTreeMap::new();
    for sys in [1u8, 2] {
        let hb = until(&gcs, &key, &mut from, 10, "armed heartbeat", |f| {
            f.msgid == 0 && f.sys == sys && f.payload[6] & 128 != 0
        });
        assert_eq!(
            (hb.comp, hb.payload[4], hb.payload[5]),
            (1, 10, 0),
            "rover, generic"
        );
        let g = until(&gcs, &key, &mut from, 10, "GLOBAL_POSITION_INT", |f| {
            f.msgid == 33 && f.sys == sys
        });
        let lat = i32::from_le_bytes(g.payload[4..8].try_into().unwrap()) as f64 * 1e-7;
        let lon = i32::from_le_bytes(g.payload[8..12].try_into().unwrap()) as f64 * 1e-7;
        // The simulated bases start at the floor's origin facing x, and x points east (heading
        // 90): they are on the origin's latitude, east of it by the few seconds they moved at
        // 0.2 m/s (under 3 m: 4e-5 degrees of longitude there).
        assert!((lat - 47.397742).abs() < 1e-6, "{lat}");
        assert!(lon >= 8.545594 - 1e-7 && lon - 8.545594 < 4e-5, "{lon}");
        let b = until(&gcs, &key, &mut from, 10, "BATTERY_STATUS", |f| {
            f.msgid == 147 && f.sys == sys
        });
        // voltages[0] after current_consumed i32, energy_consumed i32, temperature i16.
        let mv = u16::from_le_bytes(b.payload[10..12].try_into().unwrap());
        assert_eq!(mv, 16_700, "the simulated base's 16.7 V");
    }

    // An unsigned disarm is refused: robot 2 stays armed.
    gcs.send_to(&command_long(0, 2, 400, 0.0, Signing::Unsigned), from[&2])
        .unwrap();
    let end = Instant::now() + Duration::from_secs(10);
    while !std::fs::read_to_string(&gateway_log)
        .unwrap_or_default()
        .contains("refused: unsigned 1")
    {
        assert!(
            Instant::now() < end,
            "the gateway did not count the unsigned frame"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(next_beat(2).armed, "an unsigned disarm was obeyed");
    // Disarm robot 2 from the ground station: acknowledged once its bridge is disarmed; its
    // base stops, robot 1's goes on.
    gcs.send_to(&signed(0, 2, 400, 0.0), from[&2]).unwrap();
    let ack = until(&gcs, &key, &mut from, 10, "COMMAND_ACK", |f| {
        f.msgid == 77 && f.sys == 2
    });
    assert_eq!(
        ack_of(&ack),
        (400, 0),
        "MAV_CMD_COMPONENT_ARM_DISARM accepted"
    );
    assert!(!next_beat(2).armed);
    assert!(next_beat(1).armed, "robot 1 stays armed");
    assert_eq!(speed(2), 0.0);
    assert!(moves(1), "robot 1 goes on");
    // A ground station's probe is answered as unsupported.
    gcs.send_to(&signed(1, 1, 512, 148.0), from[&1]).unwrap();
    let ack = until(&gcs, &key, &mut from, 10, "COMMAND_ACK", |f| {
        f.msgid == 77 && f.sys == 1
    });
    assert_eq!(ack_of(&ack), (512, 3));

    // The fleet e-stop from the ground station (flight termination, to every vehicle): both
    // vehicles acknowledge, every base stops and latches.
    gcs.send_to(&signed(2, 0, 185, 1.0), from[&1]).unwrap();
    let mut acked = std::collections::BTreeSet::new();
    while acked.len() < 2 {
        let a = until(&gcs, &key, &mut from, 10, "COMMAND_ACK", |f| f.msgid == 77);
        assert_eq!(ack_of(&a), (185, 0));
        acked.insert(a.sys);
    }
    assert_eq!((speed(1), speed(2)), (0.0, 0.0));
    let rows = status(&net);
    for id in [1u64, 2] {
        let r = &rows[&(id, "robot-bridge".to_owned())];
        assert_eq!(r["state"], "emergency", "{r}");
        assert_eq!(r["armed"], false, "{r}");
    }
    // Releasing over MAVLink is denied by default (a ground station may stop, not start).
    gcs.send_to(&signed(3, 0, 185, 0.0), from[&1]).unwrap();
    let a = until(&gcs, &key, &mut from, 10, "COMMAND_ACK", |f| f.msgid == 77);
    assert_eq!(ack_of(&a), (185, 2), "MAV_RESULT_DENIED");
    // Latched: arming is refused until the release, which leaves the bases disarmed.
    let (ok, text) = fleet(&net, &["arm", "--timeout", "2"]);
    assert!(!ok && text.contains("NOT confirmed"), "{text}");
    let (ok, text) = fleet(&net, &["estop", "--release"]);
    assert!(ok, "{text}");
    let rows = status(&net);
    assert_eq!(rows[&(1, "robot-bridge".to_owned())]["state"], "standby");
    assert_eq!(speed(1), 0.0, "released, still disarmed");

    // The command-line e-stop stops moving bases too.
    let (ok, text) = fleet(&net, &["arm"]);
    assert!(ok, "{text}");
    assert!(moves(1));
    let (ok, text) = fleet(&net, &["estop"]);
    assert!(ok && text.contains("confirmed by 2 base(s)"), "{text}");
    assert_eq!((speed(1), speed(2)), (0.0, 0.0));

    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    publisher.join().unwrap();
    let _ = session.close().wait();
}
