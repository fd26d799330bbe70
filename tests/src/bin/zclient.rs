//! A Zenoh client for the perimeter tests: plain Zenoh and the contract's message types, none
//! of the services' code. It joins with the endpoints (and, with `--tls`, the certificate) it
//! is given, does one thing, prints what it saw on stdout and exits: 3 when it cannot join
//! (`refused: <why>`).
//!
//! zclient [--connect EP]... [--listen EP]... [--mode client|peer|router]
//!         [--tls CA CERT KEY] --ns NS COMMAND
//!
//! COMMAND:
//! - `watch SECONDS`: odometry, poses and bridge heartbeats of every robot; prints one JSON
//!   object: per robot the odometry count, how many showed |v| > 0.02, the last pose and the
//!   nearest any pose came to (9, 9), the last bridge state, armed flag and latch;
//! - `drive ROBOTS SECONDS [AHEAD] [SESSION] [FIRST_SEQ]`: commands (v = 0.2) to each robot of
//!   ROBOTS (`1,2`) every 50 ms, valid AHEAD s (default 0.5), numbered from FIRST_SEQ (default
//!   1) in SESSION (default now);
//! - `put KEY JSON COUNT`: publishes JSON on KEY COUNT times, 50 ms apart;
//! - `count KEYEXPR SECONDS MARKER`: subscribes to KEYEXPR and prints `subscribed`; then, after
//!   SECONDS, one JSON object: the samples, those with an attachment, those whose payload is
//!   MARKER, and the keys;
//! - `serve SECONDS`: only holds the session (a router with `--mode router --listen`).

use std::collections::BTreeMap;
use std::time::{Duration, Instant};
use zenoh::Wait;

fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default()
        .as_nanos() as u64
}

#[derive(Default, serde::Serialize)]
struct Seen {
    odom: u64,
    moving: u64,
    pose: Option<[f64; 2]>,
    nearest_to_9_9: Option<f64>,
    state: Option<String>,
    armed: Option<bool>,
    /// The engages that latch the base (its bridge's last heartbeat).
    latched_by: Vec<interfaces::orders::LatchRef>,
}

fn main() {
    let mut a: Vec<String> = std::env::args().skip(1).collect();
    let mut take = |flag: &str, n: usize| -> Vec<Vec<String>> {
        let mut out = Vec::new();
        while let Some(i) = a.iter().position(|x| x == flag) {
            out.push(a.drain(i..i + 1 + n).skip(1).collect());
        }
        out
    };
    let connect: Vec<String> = take("--connect", 1).into_iter().flatten().collect();
    let listen: Vec<String> = take("--listen", 1).into_iter().flatten().collect();
    let mode = take("--mode", 1)
        .into_iter()
        .flatten()
        .next()
        .unwrap_or_else(|| "client".into());
    let tls = take("--tls", 3).into_iter().next();
    let ns = take("--ns", 1)
        .into_iter()
        .flatten()
        .next()
        .unwrap_or_else(|| "adrfc".into());
    let q = |s: &str| serde_json::Value::String(s.to_owned()).to_string();
    let list = |v: &[String]| format!("[{}]", v.iter().map(|s| q(s)).collect::<Vec<_>>().join(","));
    let mut c = zenoh::Config::default();
    let mut pairs = vec![
        ("mode".to_owned(), q(&mode)),
        ("connect/endpoints".to_owned(), list(&connect)),
        ("listen/endpoints".to_owned(), list(&listen)),
        ("connect/timeout_ms".to_owned(), "5000".to_owned()),
        ("scouting/multicast/enabled".to_owned(), "false".to_owned()),
    ];
    if let Some(t) = &tls {
        let side = if mode == "router" {
            "listen"
        } else {
            "connect"
        };
        pairs.extend([
            (
                "transport/link/tls/root_ca_certificate".to_owned(),
                q(&t[0]),
            ),
            (
                "transport/link/tls/enable_mtls".to_owned(),
                "true".to_owned(),
            ),
            (format!("transport/link/tls/{side}_certificate"), q(&t[1])),
            (format!("transport/link/tls/{side}_private_key"), q(&t[2])),
        ]);
    }
    for (k, v) in &pairs {
        if let Err(e) = c.insert_json5(k, v) {
            eprintln!("zclient: {k} = {v}: {e}");
            std::process::exit(2);
        }
    }
    let session = match zenoh::open(c).wait() {
        Ok(s) => s,
        Err(e) => {
            println!("refused: {e}");
            std::process::exit(3);
        }
    };
    let secs =
        |s: Option<&String>| Duration::from_secs_f64(s.and_then(|x| x.parse().ok()).unwrap_or(1.0));
    match a.first().map(String::as_str) {
        Some("watch") => {
            let (tx, rx) = std::sync::mpsc::channel::<(String, Vec<u8>)>();
            let mut subs = Vec::new();
            for k in [
                format!("{ns}/robot/*/odom"),
                format!("{ns}/robot/*/pose"),
                format!("{ns}/robot/*/telemetry/heartbeat/robot-bridge"),
            ] {
                let tx = tx.clone();
                subs.push(
                    session
                        .declare_subscriber(k)
                        .callback(move |s| {
                            let _ = tx.send((
                                s.key_expr().as_str().to_owned(),
                                s.payload().to_bytes().into_owned(),
                            ));
                        })
                        .wait()
                        .expect("a subscriber"),
                );
            }
            let until = Instant::now() + secs(a.get(1));
            let mut seen: BTreeMap<u16, Seen> = BTreeMap::new();
            while let Some(left) = until.checked_duration_since(Instant::now()) {
                let Ok((key, b)) = rx.recv_timeout(left) else {
                    break;
                };
                let Some(robot) = key
                    .strip_prefix(&format!("{ns}/robot/"))
                    .and_then(|r| r.split('/').next())
                    .and_then(|r| r.parse::<u16>().ok())
                else {
                    continue;
                };
                let e = seen.entry(robot).or_default();
                if key.ends_with("/odom") {
                    if let Ok(o) = interfaces::codec::decode::<interfaces::msg::Odom>(&b) {
                        e.odom += 1;
                        e.moving += u64::from(o.v.abs() > 0.02);
                    }
                } else if key.ends_with("/pose") {
                    if let Ok(p) = interfaces::codec::decode::<interfaces::msg::Pose>(&b) {
                        e.pose = Some([p.x, p.y]);
                        let d = ((p.x - 9.0).powi(2) + (p.y - 9.0).powi(2)).sqrt();
                        e.nearest_to_9_9 = Some(e.nearest_to_9_9.map_or(d, |n: f64| n.min(d)));
                    }
                } else if let Ok(h) =
                    interfaces::codec::decode::<interfaces::telemetry::Heartbeat>(&b)
                {
                    e.state = Some(format!("{:?}", h.state).to_lowercase());
                    e.armed = Some(h.armed);
                    e.latched_by = h.latched_by;
                }
            }
            println!("{}", serde_json::to_string(&seen).unwrap_or_default());
        }
        Some("drive") => {
            let robots: Vec<u16> = a
                .get(1)
                .map(|r| r.split(',').filter_map(|x| x.parse().ok()).collect())
                .unwrap_or_default();
            let until = Instant::now() + secs(a.get(2));
            let ahead: f64 = a.get(3).and_then(|x| x.parse().ok()).unwrap_or(0.5);
            let session_id: u64 = a.get(4).and_then(|x| x.parse().ok()).unwrap_or_else(now_ns);
            let mut seq: u64 = a.get(5).and_then(|x| x.parse().ok()).unwrap_or(1);
            let mut sent = 0u64;
            while Instant::now() < until {
                for &id in &robots {
                    let now = now_ns();
                    let c = interfaces::msg::Command {
                        header: interfaces::Header {
                            stamp: interfaces::Stamp(now),
                            seq,
                            sender: interfaces::Sender {
                                system: id,
                                component: interfaces::Component::Controller,
                            },
                        },
                        robot: interfaces::RobotId(id),
                        step: seq,
                        v: 0.2,
                        w: 0.0,
                        valid_until: interfaces::Stamp(
                            now.saturating_add((ahead * 1e9).min(u64::MAX as f64) as u64),
                        ),
                        session: session_id,
                    };
                    if let Ok(b) = interfaces::codec::encode(&c) {
                        let _ = session.put(format!("{ns}/robot/{id}/cmd"), b).wait();
                        sent += 1;
                    }
                }
                seq += 1;
                std::thread::sleep(Duration::from_millis(50));
            }
            println!("sent {sent}");
        }
        Some("put") => {
            let (Some(key), Some(json)) = (a.get(1), a.get(2)) else {
                eprintln!("zclient put KEY JSON COUNT");
                std::process::exit(2);
            };
            let n: u64 = a.get(3).and_then(|x| x.parse().ok()).unwrap_or(1);
            for _ in 0..n {
                let _ = session.put(key, json.clone()).wait();
                std::thread::sleep(Duration::from_millis(50));
            }
            println!("put {n}");
        }
        Some("count") => {
            let (Some(expr), Some(marker)) = (a.get(1), a.get(3)) else {
                eprintln!("zclient count KEYEXPR SECONDS MARKER");
                std::process::exit(2);
            };
            let (tx, rx) = std::sync::mpsc::channel::<(String, Vec<u8>, bool)>();
            let _sub = session
                .declare_subscriber(expr.clone())
                .callback(move |s| {
                    let _ = tx.send((
                        s.key_expr().as_str().to_owned(),
                        s.payload().to_bytes().into_owned(),
                        s.attachment().is_some(),
                    ));
                })
                .wait()
                .expect("a subscriber");
            // The subscription is declared: a caller may start what it wants counted.
            println!("subscribed");
            let until = Instant::now() + secs(a.get(2));
            let (mut samples, mut attached, mut marked) = (0u64, 0u64, 0u64);
            let mut keys = std::collections::BTreeSet::new();
            while let Some(left) = until.checked_duration_since(Instant::now()) {
                let Ok((key, b, att)) = rx.recv_timeout(left) else {
                    break;
                };
                samples += 1;
                attached += u64::from(att);
                marked += u64::from(b == marker.as_bytes());
                keys.insert(key);
            }
            println!(
                "{}",
                serde_json::json!({"samples": samples, "attached": attached, "marked": marked, "keys": keys})
            );
        }
        Some("serve") => {
            println!("serving");
            std::thread::sleep(secs(a.get(1)));
        }
        _ => {
            eprintln!("zclient: watch | drive | put | count | serve");
            std::process::exit(2);
        }
    }
    let _ = session.close().wait();
}
