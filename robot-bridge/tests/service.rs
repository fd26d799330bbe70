//! The bridge service over Zenoh on loopback: commands move the simulated base, silence stops
//! it within the timeout, and bad commands (NaN, beyond the limits) are refused and reported.

use interfaces::codec;
use interfaces::keys::{Keys, Stream};
use interfaces::msg::{BridgeEvent, BridgeEventKind, Command, Pose};
use interfaces::net::NetSettings;
use interfaces::{Component, Header, RobotId, Sender, Stamp};
use std::process::{Child, Command as Process, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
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

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
}

fn command(v: f64, w: f64, seq: u64) -> Command {
    Command {
        header: Header {
            stamp: Stamp(now_ns()),
            seq,
            sender: Sender {
                system: 7,
                component: Component::Controller,
            },
        },
        robot: RobotId(7),
        step: seq,
        v,
        w,
        valid_until: Stamp(now_ns() + 500_000_000),
        session: 1,
    }
}

#[test]
fn the_bridge_obeys_refuses_clamps_and_stops() {
    let (p_test, p_bridge) = (free_port(), free_port());
    let ns = format!("bridgetest{}", std::process::id());
    let keys = Keys::new(&ns);
    let net = NetSettings {
        listen: vec![format!("tcp/127.0.0.1:{p_test}")],
        connect: vec![],
        ..NetSettings::default()
    };
    let session = robot_bridge::service::open_session(&net).unwrap();
    let _bridge = Reaped(
        Process::new(env!("CARGO_BIN_EXE_robot-bridge"))
            .args([
                "run",
                "--robot",
                "7",
                "--sim",
                "--armed",
                "--namespace",
                &ns,
            ])
            .args(["--listen", &format!("tcp/127.0.0.1:{p_bridge}")])
            .args(["--connect", &format!("tcp/127.0.0.1:{p_test}")])
            .args(["--cmd-timeout", "0.2", "--duration", "30"])
            .arg("--state-dir")
            .arg(std::env::temp_dir().join(&ns))
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let truth: Arc<Mutex<Vec<(Instant, Pose)>>> = Arc::default();
    let events: Arc<Mutex<Vec<BridgeEvent>>> = Arc::default();
    let t2 = truth.clone();
    let _ts = session
        .declare_subscriber(keys.robot(RobotId(7), Stream::Truth))
        .callback(move |s| {
            if let Ok(p) = codec::decode::<Pose>(&s.payload().to_bytes()) {
                t2.lock().unwrap().push((Instant::now(), p));
            }
        })
        .wait()
        .unwrap();
    let e2 = events.clone();
    let _es = session
        .declare_subscriber(keys.robot(RobotId(7), Stream::Event))
        .callback(move |s| {
            if let Ok(e) = codec::decode::<BridgeEvent>(&s.payload().to_bytes()) {
                e2.lock().unwrap().push(e);
            }
        })
        .wait()
        .unwrap();
    wait_until("the bridge's first truth", || {
        !truth.lock().unwrap().is_empty()
    });
    let put = |bytes: Vec<u8>| {
        session
            .put(keys.robot(RobotId(7), Stream::Cmd), bytes)
            .wait()
            .unwrap();
    };
    let x_now = || truth.lock().unwrap().last().map(|(_, p)| p.x).unwrap();
    // Drive at 0.3 m/s for 1 s.
    let x0 = x_now();
    for seq in 0..20 {
        put(codec::encode(&command(0.3, 0.0, seq)).unwrap());
        std::thread::sleep(Duration::from_millis(50));
    }
    let x1 = x_now();
    assert!((x1 - x0 - 0.3).abs() < 0.06, "moved {}", x1 - x0);
    // Silence: the watchdog stops the base (within the timeout: 0.2 s plus one cycle and the
    // network, so it coasts less than 0.35 s at 0.3 m/s), and it then stays where it is.
    let silent = Instant::now();
    let has = |kind: BridgeEventKind| events.lock().unwrap().iter().any(|e| e.kind == kind);
    wait_until("the watchdog's stop", || has(BridgeEventKind::WatchdogStop));
    let stopped_after = silent.elapsed();
    // The truth samples after the stop (the simulated base's, at its loop rate): the pose of
    // the first after the stop is the pose of the twentieth.
    let n = truth.lock().unwrap().len();
    wait_until("a truth sample after the stop", || {
        truth.lock().unwrap().len() > n
    });
    let x2 = x_now();
    wait_until("twenty more truth samples", || {
        truth.lock().unwrap().len() > n + 20
    });
    assert_eq!(x_now(), x2, "still moving after the command stream stopped");
    assert!(
        x2 - x1 < 0.3 * 0.35,
        "coasted {} m (stopped after {stopped_after:?})",
        x2 - x1
    );
    // A NaN (null on the wire) is refused; so is an over-limit command.
    let mut nan = serde_json::to_value(command(0.3, 0.0, 100)).unwrap();
    nan["v"] = serde_json::Value::Null;
    put(serde_json::to_vec(&nan).unwrap());
    let fast = command(5.0, 0.0, 101);
    for seq in 0..10 {
        put(codec::encode(&Command {
            step: 101 + seq,
            ..fast.clone()
        })
        .unwrap());
        std::thread::sleep(Duration::from_millis(50));
    }
    let x3 = x_now();
    wait_until("both refusals", || {
        has(BridgeEventKind::RejectedNotFinite) && has(BridgeEventKind::RejectedOutOfRange)
    });
    let kinds: Vec<BridgeEventKind> = events.lock().unwrap().iter().map(|e| e.kind).collect();
    assert!(
        kinds.contains(&BridgeEventKind::RejectedNotFinite),
        "{kinds:?}"
    );
    assert!(
        kinds.contains(&BridgeEventKind::RejectedOutOfRange),
        "{kinds:?}"
    );
    // 0.5 s of commands at 5 m/s move the base no further than the limit would.
    assert!(x3 - x2 < 0.7 * 0.5 + 0.1, "moved {} m", x3 - x2);
    let _ = session.close().wait();
}

/// Waits until `done` holds (polling, at most 15 s): a condition, never a fixed time.
fn wait_until(what: &str, mut done: impl FnMut() -> bool) {
    let until = Instant::now() + Duration::from_secs(15);
    while !done() {
        assert!(Instant::now() < until, "still waiting for {what}");
        std::thread::sleep(Duration::from_millis(10));
    }
}
