//! `fleet up --web --foxglove` on loopback, watched as a browser and a Foxglove client would:
//! the Rerun web viewer's page (a bare `/` sent on to the stream) and its wasm over HTTP, and a
//! Foxglove WebSocket client written here from the ws-protocol spec (`foxglove.sdk.v1`:
//! serverInfo, advertise, subscribe, binary message data) that receives robot 1's poses and
//! the scene that draws them while the run goes on. A second client subscribes to everything
//! and never reads: it is throttled (its backlog loses messages, which the recorder counts),
//! and the run keeps its deadlines. `recorder replay --web --foxglove` serves a recording the
//! same way.

use e2e_tests::{bin, scenario_path, tmp, Net};
use interfaces::keys::{Keys, Stream};
use interfaces::msg::{ControllerEvent, ControllerEventKind, Pose};
use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::process::{Command as Process, Stdio};
use std::time::{Duration, Instant};
use tungstenite::client::IntoClientRequest;
use tungstenite::Message;
use zenoh::Wait;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// GET `path` from 127.0.0.1:`port`: (status, head, body).
fn get(port: u16, path: &str) -> (u16, String, Vec<u8>) {
    get_from(
        ([127, 0, 0, 1], port).into(),
        &format!("127.0.0.1:{port}"),
        path,
    )
}

/// GET `path` from `addr`, naming it `host` (the `Host` header a browser sends).
fn get_from(addr: SocketAddr, host: &str, path: &str) -> (u16, String, Vec<u8>) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).unwrap();
    let end = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("an HTTP response");
    let head = String::from_utf8_lossy(&raw[..end]).into_owned();
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let mut body = raw[end + 4..].to_vec();
    if head
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
        body = dechunk(&body);
    }
    (status, head, body)
}

/// POST a gRPC-web request of an empty message to `path` on 127.0.0.1:`port`: the status
/// and the first bytes of the answer (a stream's answer does not end: only its start is read).
fn grpc_web_post(port: u16, path: &str) -> (u16, Vec<u8>) {
    grpc_web_post_to(([127, 0, 0, 1], port).into(), "", path)
}

/// The same to `addr`, with the extra header lines `headers` (each ending in CRLF).
fn grpc_web_post_to(addr: SocketAddr, headers: &str, path: &str) -> (u16, Vec<u8>) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    write!(
        s,
        "POST {path} HTTP/1.1\r\nHost: {addr}\r\n{headers}content-type: application/grpc-web+proto\r\nx-grpc-web: 1\r\nContent-Length: 5\r\n\r\n"
    )
    .unwrap();
    s.write_all(&[0, 0, 0, 0, 0]).unwrap();
    let mut got = Vec::new();
    let mut buf = [0u8; 4096];
    while !got.windows(4).any(|w| w == b"\r\n\r\n") {
        match s.read(&mut buf) {
            Ok(0) | Err(_) => break,
            Ok(n) => got.extend_from_slice(&buf[..n]),
        }
    }
    let status = String::from_utf8_lossy(&got)
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    (status, got)
}

/// A chunked body's bytes (RFC 9112 7.1: hex size, CRLF, data, CRLF; a zero size ends it).
fn dechunk(mut b: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let line = b
            .windows(2)
            .position(|w| w == b"\r\n")
            .expect("a chunk size");
        let size = std::str::from_utf8(&b[..line]).unwrap();
        let size = usize::from_str_radix(size.split(';').next().unwrap().trim(), 16).unwrap();
        if size == 0 {
            return out;
        }
        out.extend_from_slice(&b[line + 2..line + 2 + size]);
        b = &b[line + 2 + size + 2..];
    }
}

type Ws = tungstenite::WebSocket<TcpStream>;

/// A Foxglove client on `port` (`foxglove.sdk.v1`), its socket's receive buffer `rcvbuf`
/// bytes when given (set before it connects).
fn foxglove_client(port: u16, rcvbuf: Option<usize>) -> Ws {
    use nix::sys::socket::{self, sockopt, AddressFamily, SockFlag, SockType, SockaddrIn};
    let fd = socket::socket(
        AddressFamily::Inet,
        SockType::Stream,
        SockFlag::empty(),
        None,
    )
    .unwrap();
    if let Some(n) = rcvbuf {
        socket::setsockopt(&fd, sockopt::RcvBuf, &n).unwrap();
    }
    socket::connect(
        std::os::fd::AsRawFd::as_raw_fd(&fd),
        &SockaddrIn::new(127, 0, 0, 1, port),
    )
    .unwrap();
    let stream = TcpStream::from(fd);
    stream
        .set_read_timeout(Some(Duration::from_secs(30)))
        .unwrap();
    let mut req = format!("ws://127.0.0.1:{port}")
        .into_client_request()
        .unwrap();
    req.headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let (ws, resp) = tungstenite::client::client(req, stream).unwrap();
    assert_eq!(
        resp.headers()
            .get("Sec-WebSocket-Protocol")
            .and_then(|v| v.to_str().ok()),
        Some("foxglove.sdk.v1")
    );
    ws
}

/// Reads until the server has advertised every topic `wanted` accepts `n` of: topic -> channel id.
fn advertised(ws: &mut Ws, n: usize, wanted: impl Fn(&str) -> bool) -> BTreeMap<String, u64> {
    let mut channels = BTreeMap::new();
    let until = Instant::now() + Duration::from_secs(60);
    while channels.values().count() < n {
        assert!(Instant::now() < until, "advertised so far: {channels:?}");
        let Message::Text(t) = ws.read().unwrap() else {
            continue;
        };
        let v: serde_json::Value = serde_json::from_str(&t).unwrap();
        if v["op"] == "advertise" {
            for c in v["channels"].as_array().unwrap() {
                let topic = c["topic"].as_str().unwrap();
                if wanted(topic) {
                    assert_eq!(c["encoding"], "json", "{c}");
                    assert!(c["schemaName"].is_string(), "{c}");
                    channels.insert(topic.to_owned(), c["id"].as_u64().unwrap());
                }
            }
        }
    }
    channels
}

fn subscribe(ws: &mut Ws, channels: &[(u64, u64)]) {
    let subs: Vec<serde_json::Value> = channels
        .iter()
        .map(|(sub, ch)| serde_json::json!({"id": sub, "channelId": ch}))
        .collect();
    ws.send(Message::Text(
        serde_json::json!({"op": "subscribe", "subscriptions": subs})
            .to_string()
            .into(),
    ))
    .unwrap();
}

/// Subscribes `ws` to robot 1's poses (`pose1`) and Foxglove's scene, and reads until it has
/// `n` poses and 20 scene updates of robot 1; checks that each drawn robot stands where its
/// pose of the same stamp put it. The poses' frames, in arrival order.
fn watch_robot_1(ws: &mut Ws, pose1: &str, n: usize) -> Vec<u64> {
    let scene = recorder::scene::SCENE_TOPIC;
    let chs = advertised(ws, 2, |t| t == pose1 || t == scene);
    subscribe(ws, &[(7, chs[pose1]), (8, chs[scene])]);
    let mut frames = Vec::new();
    // Robot 1's drawn position per stamp, and its pose's.
    let (mut drawn, mut posed) = (BTreeMap::new(), BTreeMap::new());
    let until = Instant::now() + Duration::from_secs(60);
    while frames.len() < n || drawn.len() < 20 {
        assert!(
            Instant::now() < until,
            "{} poses, {} drawn",
            frames.len(),
            drawn.len()
        );
        let Message::Binary(b) = ws.read().unwrap() else {
            continue;
        };
        // Message Data: opcode 0x01, subscription id (u32 LE), log time (u64 LE), payload.
        assert_eq!(b[0], 0x01);
        let sub = u32::from_le_bytes(b[1..5].try_into().unwrap());
        let t = u64::from_le_bytes(b[5..13].try_into().unwrap());
        assert!(t > 0, "a log time");
        if sub == 8 {
            let v: serde_json::Value = serde_json::from_slice(&b[13..]).unwrap();
            for e in v["entities"].as_array().unwrap() {
                if e["id"] == "world/robots/1" {
                    let ts = &e["timestamp"];
                    let stamp =
                        ts["sec"].as_u64().unwrap() * 1_000_000_000 + ts["nsec"].as_u64().unwrap();
                    let at = &e["spheres"][0]["pose"]["position"];
                    drawn.insert(
                        stamp,
                        (at["x"].as_f64().unwrap(), at["y"].as_f64().unwrap()),
                    );
                }
            }
            continue;
        }
        assert_eq!(sub, 7);
        let p: Pose = interfaces::codec::decode(&b[13..]).unwrap();
        assert_eq!(p.robot.0, 1);
        posed.insert(p.header.stamp.0, (p.x, p.y));
        frames.push(p.frame);
    }
    // To f32, as drawn.
    let matched: Vec<_> = drawn
        .iter()
        .filter_map(|(s, d)| posed.get(s).map(|p| (d, p)))
        .collect();
    assert!(
        matched.len() >= 10,
        "{} of {} drawn",
        matched.len(),
        drawn.len()
    );
    for ((dx, dy), (px, py)) in matched {
        assert!((dx - px).abs() < 1e-5 && (dy - py).abs() < 1e-5);
    }
    frames
}

/// The page at `/` is sent on to the stream on `grpc`; the page it is sent to seeds the
/// viewer's memory limit of `viewer_mib`.
fn check_page(web: u16, grpc: u16, viewer_mib: u64) {
    let (status, head, _) = get(web, "/");
    assert_eq!(status, 302, "{head}");
    let location = head
        .lines()
        .find_map(|l| l.strip_prefix("Location: "))
        .unwrap_or_else(|| panic!("no Location in {head}"));
    assert_eq!(
        location,
        format!("/?url=rerun%2Bhttp://127.0.0.1:{grpc}/proxy")
    );
    let (status, _, page) = get(web, location);
    let page = String::from_utf8_lossy(&page);
    assert_eq!(status, 200, "{page}");
    assert!(page.contains("re_viewer"), "{page}");
    assert!(
        page.contains(&format!("memory_limit:Some({})", viewer_mib << 20)),
        "the viewer memory limit is seeded"
    );
}

#[test]
fn a_browser_and_foxglove_clients_watch_a_run_and_a_stalled_one_does_not_slow_it() {
    let net = Net::new("web");
    let out = tmp("web");
    let (web, grpc, fox) = (free_port(), free_port(), free_port());
    let steps = 600u64;
    let session = net.session();
    let keys = Keys::new(net.namespace.clone());
    let recorder_up = session
        .liveliness()
        .declare_subscriber(keys.liveliness(0, interfaces::Component::Recorder))
        .history(true)
        .wait()
        .unwrap();
    let up = Process::new(bin("fleet"))
        .arg("up")
        .arg(scenario_path())
        .args(["--out", out.to_str().unwrap(), "--no-rrd"])
        .args(["--clock", "realtime", "--steps", &steps.to_string()])
        .args(["--web", &format!("127.0.0.1:{web}")])
        .args(["--web-grpc-port", &grpc.to_string()])
        .args(["--foxglove", &format!("127.0.0.1:{fox}")])
        .args(net.args())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The recorder announces itself once its views listen.
    recorder_up
        .recv_timeout(Duration::from_secs(120))
        .unwrap()
        .expect("the recorder's token");

    // The page and its wasm, as a browser fetches them: a bare address is sent on to the
    // page told where the stream is, at the host the browser used.
    check_page(web, grpc, interfaces::launch::DEFAULT_WEB_VIEWER_MEMORY_MB);
    // The stream lets the page read and no one write.
    let proxy = "/rerun.sdk_comms.v1alpha1.MessageProxyService";
    let (status, head) = grpc_web_post(grpc, &format!("{proxy}/ReadMessages"));
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&head));
    assert!(
        String::from_utf8_lossy(&head)
            .to_ascii_lowercase()
            .contains("application/grpc-web"),
        "{}",
        String::from_utf8_lossy(&head)
    );
    for write in ["WriteMessages", "WriteTable"] {
        let (status, head) = grpc_web_post(grpc, &format!("{proxy}/{write}"));
        assert_eq!(status, 403, "{write}: {}", String::from_utf8_lossy(&head));
    }
    let (status, _, wasm) = get(web, "/re_viewer_bg.wasm");
    assert_eq!(status, 200);
    assert!(wasm.len() > 1_000_000, "{} bytes", wasm.len());
    assert_eq!(&wasm[..4], b"\0asm", "a wasm module");

    let pose1 = keys.robot(interfaces::RobotId(1), Stream::Pose);
    // A client that reads: robot 1's poses, as they come, and the scene that draws them.
    let mut ws = foxglove_client(fox, None);
    let frames = watch_robot_1(&mut ws, &pose1, 100);
    assert!(frames.windows(2).all(|w| w[1] > w[0]), "{frames:?}");
    drop(ws);

    // A client that never reads, with a small socket buffer: once the run goes, it subscribes
    // to every channel of the stack (each robot's traces and plans among them) and stalls.
    let mut stalled = foxglove_client(fox, Some(4096));
    let all = advertised(&mut stalled, 40, |t| t.starts_with(keys.namespace()));
    let subs: Vec<(u64, u64)> = all
        .values()
        .enumerate()
        .map(|(i, c)| (i as u64, *c))
        .collect();
    subscribe(&mut stalled, &subs);
    let subscribed_at = interfaces::clock::system_stamp().0;

    // The stalled client stalls 12 s in all, then reads while the run goes on. The server drops
    // the oldest of its backlog: past what its socket held from the start, what it reads next
    // is from just before it began to read, not from when its backlog filled.
    let stall_end = Instant::now()
        + Duration::from_secs(12).saturating_sub(Duration::from_nanos(
            interfaces::clock::system_stamp()
                .0
                .saturating_sub(subscribed_at),
        ));
    std::thread::sleep(stall_end.saturating_duration_since(Instant::now()));
    let resumed_at = interfaces::clock::system_stamp().0;
    stalled
        .get_mut()
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let mut times = Vec::new();
    let until = Instant::now() + Duration::from_secs(30);
    while Instant::now() < until && times.last().is_none_or(|t| *t < resumed_at) {
        let Ok(m) = stalled.read() else {
            break;
        };
        if let Message::Binary(b) = m {
            times.push(u64::from_le_bytes(b[5..13].try_into().unwrap()));
        }
    }
    // The first jump of more than 2 s: what the socket held, then the backlog's newest.
    let rel = |t: u64| t.saturating_sub(subscribed_at) as f64 * 1e-9;
    eprintln!(
        "the stalled client read {} messages from {:.1} s to {:.1} s after it subscribed, resumed at {:.1} s; largest gap {:.1} s",
        times.len(),
        times.first().map_or(0.0, |t| rel(*t)),
        times.last().map_or(0.0, |t| rel(*t)),
        rel(resumed_at),
        times.windows(2).map(|w| w[1].saturating_sub(w[0])).max().unwrap_or(0) as f64 * 1e-9
    );
    let jump = times
        .windows(2)
        .position(|w| w[1] > w[0] + 2_000_000_000)
        .unwrap_or_else(|| {
            panic!(
                "no gap in what the stalled client got: {} messages",
                times.len()
            )
        });
    let after = times[jump + 1];
    assert!(
        after + 3_000_000_000 > resumed_at,
        "after the gap came a message {:.1} s older than the resumption: the newest were dropped",
        (resumed_at - after) as f64 * 1e-9
    );
    let mut got = times.len();

    let o = up.wait_with_output().unwrap();
    let all_out = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        e2e_tests::ran_to_the_end(o.status.success(), &all_out),
        "{all_out}"
    );
    assert!(
        all_out.contains(&format!(
            "http://127.0.0.1:{web}/?url=rerun%2Bhttp://127.0.0.1:{grpc}/proxy"
        )),
        "{all_out}"
    );

    // The stalled client got less than the run published on its channels: the server
    // dropped for it. The run kept its deadlines all the same.
    let rec = recorder::read::load(&out.join("run.mcap")).unwrap();
    // What the recorder received on those channels after the stalled client subscribed (the
    // server is sent each message as it is received).
    let published: usize = all
        .keys()
        .map(|t| rec.topic(t).filter(|m| m.log_time > subscribed_at).count())
        .sum();
    stalled
        .get_mut()
        .set_read_timeout(Some(Duration::from_secs(2)))
        .unwrap();
    while let Ok(m) = stalled.read() {
        got += usize::from(m.is_binary());
    }
    eprintln!("the stalled client received {got} of {published} messages");
    assert!(published > 1000, "{published}");
    assert!(got < published, "{got} of {published}");
    // The recorder counted what its server dropped for that client.
    let log = std::fs::read_dir(out.join("logs"))
        .unwrap()
        .filter_map(|e| e.ok())
        .find(|e| e.file_name().to_string_lossy().starts_with("recorder"))
        .map(|e| std::fs::read_to_string(e.path()).unwrap())
        .expect("the recorder's log");
    let dropped: u64 = log
        .lines()
        .find_map(|l| {
            let (head, _) = l.split_once(" messages dropped by the Foxglove server")?;
            head.rsplit(' ').next()?.parse().ok()
        })
        .unwrap_or_else(|| panic!("no count of the server's drops in\n{log}"));
    eprintln!("the recorder counted {dropped} messages dropped for slow clients");
    assert!(dropped > 0);
    let late = rec
        .messages
        .iter()
        .filter(|m| {
            keys.parse_robot(&m.topic)
                .is_some_and(|(_, s)| s == Stream::ControllerEvent)
        })
        .filter(|m| {
            interfaces::codec::decode::<ControllerEvent>(&m.data)
                .is_ok_and(|e| e.kind == ControllerEventKind::LateStep)
        })
        .count();
    assert_eq!(late, 0, "late steps with a stalled client");
    let _ = session.close().wait();
    std::fs::remove_dir_all(&out).ok();
}

/// Waits (at most 60 s) for a line of `child`'s stderr that contains `what`; the rest of its
/// stderr is read on and dropped, so that the child never blocks on it.
fn wait_for_line(child: &mut std::process::Child, what: &str) {
    let stderr = std::io::BufReader::new(child.stderr.take().unwrap());
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        use std::io::BufRead;
        for line in stderr.lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let until = Instant::now() + Duration::from_secs(60);
    loop {
        let line = rx
            .recv_timeout(until.saturating_duration_since(Instant::now()))
            .unwrap_or_else(|_| panic!("no {what:?} within 60 s"));
        if line.contains(what) {
            return;
        }
    }
}

/// A recording of 400 frames of four robots' poses (with the scene), in `out`: the file and
/// the keys it was recorded under.
fn recording(out: &std::path::Path, ns: &str) -> (std::path::PathBuf, Keys) {
    use recorder::sink::McapSink;
    std::fs::create_dir_all(out).unwrap();
    let file = out.join("run.mcap");
    let keys = Keys::new(ns.to_owned());
    let scenario_text = std::fs::read_to_string(scenario_path()).unwrap();
    let scenario = interfaces::config::Scenario::from_file(scenario_path()).unwrap();
    let meta = recorder::sink::metadata(ns, Some(("paper.toml", &scenario_text)), None, None);
    let mut sink = McapSink::create(&file, keys.clone(), meta)
        .unwrap()
        .with_scene(recorder::scene::Scene::new(keys.clone(), Some(scenario)));
    for k in 0..400u64 {
        for id in 1..=4u16 {
            let t = 1_000_000_000 + k * 50_000_000;
            let p = Pose {
                header: interfaces::Header {
                    stamp: interfaces::Stamp(t),
                    seq: k,
                    sender: interfaces::Sender {
                        system: 0,
                        component: interfaces::Component::CameraLocalizer,
                    },
                },
                robot: interfaces::RobotId(id),
                frame: k,
                x: f64::from(id) + 0.01 * k as f64,
                y: -0.5,
                theta: 0.1,
                quality: 1.0,
            };
            let key = keys.robot(interfaces::RobotId(id), Stream::Pose);
            sink.record(&key, &interfaces::codec::encode(&p).unwrap(), t)
                .unwrap();
        }
    }
    let counts = sink.finish().unwrap();
    // The file has the scene too (drawn again, not replayed, by the views).
    // A robot's update per pose, and the arena with the first and every ARENA_EVERY-th.
    assert_eq!(
        counts.messages[recorder::scene::SCENE_TOPIC],
        1600 + 1600u64.div_ceil(recorder::scene::ARENA_EVERY)
    );

    (file, keys)
}

#[test]
fn a_replayed_recording_is_served_to_a_browser_and_to_foxglove() {
    let out = tmp("web-replay");
    let (file, keys) = recording(&out, &format!("replay{}", std::process::id()));
    let (web, grpc, fox) = (free_port(), free_port(), free_port());
    let mut replay = Process::new(bin("recorder"))
        .args(["replay", file.to_str().unwrap(), "--loop", "--speed", "2"])
        .args(["--listen", &format!("tcp/127.0.0.1:{}", free_port())])
        .args(["--web", &format!("127.0.0.1:{web}")])
        .args(["--web-grpc-port", &grpc.to_string()])
        .args(["--web-viewer-memory-mb", "300"])
        .args(["--foxglove", &format!("127.0.0.1:{fox}")])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The views are announced once they listen.
    wait_for_line(&mut replay, "Foxglove WebSocket server");
    check_page(web, grpc, 300);
    let mut ws = foxglove_client(fox, None);
    let pose1 = keys.robot(interfaces::RobotId(1), Stream::Pose);
    let frames = watch_robot_1(&mut ws, &pose1, 50);
    assert!(frames.iter().all(|f| *f < 400), "{frames:?}");
    drop(ws);
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(replay.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    )
    .unwrap();
    assert!(replay.wait().unwrap().success());
    std::fs::remove_dir_all(&out).ok();
}

/// Runs `f` on a thread inside the network namespace `ns` (its sockets are that host's).
fn on_host<T: Send + 'static>(ns: &str, f: impl FnOnce() -> T + Send + 'static) -> T {
    let path = format!("/run/netns/{ns}");
    std::thread::spawn(move || {
        let fd = std::fs::File::open(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
        nix::sched::setns(&fd, nix::sched::CloneFlags::CLONE_NEWNET).unwrap();
        f()
    })
    .join()
    .unwrap()
}

/// The TCP ports listening on an address other than loopback, in the calling thread's
/// network namespace (`/proc/thread-self/net/tcp` and `tcp6`, state 0A).
fn ports_open_beyond_loopback() -> std::collections::BTreeSet<u16> {
    let mut ports = std::collections::BTreeSet::new();
    for table in ["tcp", "tcp6"] {
        let text = std::fs::read_to_string(format!("/proc/thread-self/net/{table}")).unwrap();
        for line in text.lines().skip(1) {
            let f: Vec<&str> = line.split_whitespace().collect();
            let (Some(local), Some(state)) = (f.get(1), f.get(3)) else {
                continue;
            };
            let Some((ip, port)) = local.split_once(':') else {
                continue;
            };
            // 127.0.0.1 is 0100007F (little-endian words); ::1 is 0...01000000.
            let loopback = ip == "0100007F" || ip == "00000000000000000000000001000000";
            if *state == "0A" && !loopback {
                ports.insert(u16::from_str_radix(port, 16).unwrap());
            }
        }
    }
    ports
}

/// The served views across hosts (network namespaces): a laptop opens `http://ground:9090`
/// as a browser would. The page sends it on to the stream at `ground`, the name the browser
/// used, and the stream answers the page's origin. From the laptop the stream can be read
/// and not written, and the ground host listens beyond loopback on the page's port and the
/// gate's only (Rerun's own server, which takes writes, is on loopback).
#[test]
fn a_laptop_on_the_lan_opens_the_view_by_the_ground_name_and_cannot_write_to_it() {
    let (ground, laptop) = ("10.78.0.1", "10.78.0.2");
    let Some(lan) = e2e_tests::lan_or_skip("w", &[("ground", ground), ("laptop", laptop)]) else {
        return;
    };
    let out = tmp("web-lan");
    let (file, _) = recording(&out, &format!("weblan{}", std::process::id()));
    // Each host has its own ports: the defaults.
    let mut replay = e2e_tests::Proc(
        lan.command("ground", &bin("recorder"))
            .args(["replay", file.to_str().unwrap(), "--loop"])
            .args(["--listen", "tcp/127.0.0.1:7447"])
            .args(["--web", "0.0.0.0:9090"])
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    wait_for_line(&mut replay, "Rerun web viewer");

    let page: SocketAddr = format!("{ground}:9090").parse().unwrap();
    let stream: SocketAddr = format!("{ground}:9876").parse().unwrap();
    on_host(&lan.ns("laptop"), move || {
        // The browser asks for ground:9090 and is sent on to the stream on ground.
        let (status, head, _) = get_from(page, "ground:9090", "/");
        assert_eq!(status, 302, "{head}");
        let location = head
            .lines()
            .find_map(|l| l.strip_prefix("Location: "))
            .unwrap_or_else(|| panic!("no Location in {head}"));
        assert_eq!(location, "/?url=rerun%2Bhttp://ground:9876/proxy");
        let (status, _, body) = get_from(page, "ground:9090", location);
        assert_eq!(status, 200);
        assert!(String::from_utf8_lossy(&body).contains("re_viewer"));

        // The page's origin is http://ground:9090, not the stream's: its preflight and its
        // read are allowed by CORS.
        let proxy = "/rerun.sdk_comms.v1alpha1.MessageProxyService";
        let origin = "Origin: http://ground:9090\r\n";
        let mut s = TcpStream::connect(stream).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
        write!(
            s,
            "OPTIONS {proxy}/ReadMessages HTTP/1.1\r\nHost: ground:9876\r\n{origin}Access-Control-Request-Method: POST\r\nAccess-Control-Request-Headers: content-type,x-grpc-web\r\nConnection: close\r\n\r\n"
        )
        .unwrap();
        let mut pre = Vec::new();
        let _ = s.read_to_end(&mut pre);
        let pre = String::from_utf8_lossy(&pre).to_ascii_lowercase();
        assert!(pre.starts_with("http/1.1 200"), "{pre}");
        assert!(pre.contains("access-control-allow-origin"), "{pre}");
        let (status, head) = grpc_web_post_to(stream, origin, &format!("{proxy}/ReadMessages"));
        let head = String::from_utf8_lossy(&head).to_ascii_lowercase();
        assert_eq!(status, 200, "{head}");
        assert!(head.contains("application/grpc-web"), "{head}");
        assert!(head.contains("access-control-allow-origin"), "{head}");
        // A host on the LAN cannot write into what every viewer is shown.
        for write in ["WriteMessages", "WriteTable"] {
            let (status, head) = grpc_web_post_to(stream, origin, &format!("{proxy}/{write}"));
            assert_eq!(status, 403, "{write}: {}", String::from_utf8_lossy(&head));
        }
    });
    let open = on_host(&lan.ns("ground"), ports_open_beyond_loopback);
    assert_eq!(
        open,
        [9090, 9876].into_iter().collect(),
        "listening beyond loopback"
    );
    drop(replay);
    std::fs::remove_dir_all(&out).ok();
}
