//! The safety perimeter, tried as an attacker would, across network namespaces with the real
//! binaries (docs/src/guide/lan.md, "Security"). Each case asserts on what the bases do (their odometry and
//! armed state, read by an independent Zenoh client), not only on logs.
//!
//! MAVLink: a ground station (`gcs`, the tests' own MAVLink writer) on its own host, the
//! gateway and two simulated bases on the ground host, and an intruder host with no key. The
//! intruder's release, arm and disarm (signed with a wrong key, unsigned, MAVLink 1; from its
//! own address and from the ground station's, spoofed) are refused and counted; a captured,
//! correctly signed release replayed after a new engage is refused; a bridge restarted while
//! latched comes back latched; commands valid far ahead or with a repeated sequence number do
//! not move a base.
//!
//! Needs root and iproute2 (`ip netns`): where namespaces cannot be made the test says so and
//! passes without running.

use e2e_tests::{bin, lan_or_skip, read, tmp, wait_exit, Lan, Proc};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

/// Each test starts a fleet of processes: one at a time on a small machine.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

const GROUND: &str = "10.79.0.1";
const GCS: &str = "10.79.0.2";
const INTRUDER: &str = "10.79.0.66";

/// What `zclient watch` saw of one robot.
#[derive(Debug, Default, serde::Deserialize)]
struct Seen {
    odom: u64,
    moving: u64,
    state: Option<String>,
    armed: Option<bool>,
    #[serde(default)]
    latched_by: Vec<serde_json::Value>,
}

/// The unsecured Zenoh network of the ground host (loopback inside its namespace).
struct Ground<'a> {
    lan: &'a Lan,
    ns: String,
    dir: PathBuf,
}

impl Ground<'_> {
    fn zenoh_args(&self) -> Vec<String> {
        [
            "--namespace",
            &self.ns,
            "--listen",
            "tcp/127.0.0.1:7450",
            "--listen",
            "tcp/127.0.0.1:0",
            "--connect",
            "tcp/127.0.0.1:7450",
        ]
        .iter()
        .map(|s| (*s).to_owned())
        .collect()
    }

    fn spawn(&self, name: &str, program: &str, args: &[String]) -> Proc {
        let log = std::fs::File::create(self.dir.join(format!("{name}.log"))).unwrap();
        self.lan
            .command("ground", &bin(program))
            .args(args)
            .stdin(Stdio::null())
            .stdout(log.try_clone().unwrap())
            .stderr(log)
            .spawn()
            .map(Proc)
            .unwrap()
    }

    fn bridge(&self, id: u16) -> Proc {
        let mut a: Vec<String> = [
            "run",
            "--sim",
            "--robot",
            &id.to_string(),
            "--cmd-timeout",
            "0.3",
            "--state-dir",
        ]
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
        a.push(self.dir.join("state").display().to_string());
        a.extend(self.zenoh_args());
        self.spawn(&format!("robot-bridge-{id}"), "robot-bridge", &a)
    }

    fn zclient(&self, args: &[&str]) -> std::process::Command {
        let mut c = self.lan.command("ground", &bin("zclient"));
        c.args([
            "--mode",
            "peer",
            "--connect",
            "tcp/127.0.0.1:7450",
            "--ns",
            &self.ns,
        ])
        .args(args);
        c
    }

    /// What both bases do over `secs` seconds.
    fn watch(&self, secs: f64) -> BTreeMap<u16, Seen> {
        let o = self
            .zclient(&["watch", &secs.to_string()])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&o.stdout);
        serde_json::from_str(text.trim()).unwrap_or_else(|e| panic!("zclient watch: {e}: {text}"))
    }

    /// The engages that latch robot 1's base, from its heartbeat.
    fn latched_by(&self) -> Vec<serde_json::Value> {
        self.watch(1.5)
            .remove(&1)
            .map(|s| s.latched_by)
            .unwrap_or_default()
    }

    /// Commands for robots 1 and 2 for `secs`, in the background.
    fn drive(&self, secs: f64, extra: &[&str]) -> Proc {
        let secs = secs.to_string();
        let mut args = vec!["drive", "1,2", secs.as_str()];
        args.extend(extra);
        self.zclient(&args)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .map(Proc)
            .unwrap()
    }

    /// `fleet ARGS` on the ground host's network; (success, output).
    fn fleet(&self, args: &[&str]) -> (bool, String) {
        e2e_tests::run_text(
            self.lan
                .command("ground", &bin("fleet"))
                .args(args)
                .args(self.zenoh_args()),
        )
    }

    /// `fleet status --once --json`: (system, component) -> row.
    fn status(&self) -> BTreeMap<(u64, String), serde_json::Value> {
        let (ok, text) = self.fleet(&["status", "--once", "--json", "--window", "1.5"]);
        assert!(ok, "{text}");
        let start = text.find('{').unwrap_or(0);
        let v: serde_json::Value = serde_json::Deserializer::from_str(&text[start..])
            .into_iter::<serde_json::Value>()
            .next()
            .and_then(Result::ok)
            .unwrap_or_else(|| panic!("{text}"));
        e2e_tests::status_rows(&v)
    }
}

/// The vehicle sockets the gateway names in its log (`robot N is vehicle N ... from ADDR`).
fn vehicle_ports(log: &Path, n: usize) -> String {
    let until = Instant::now() + Duration::from_secs(20);
    loop {
        let text = read(log);
        let ports: Vec<String> = text
            .lines()
            .filter(|l| l.contains(" is vehicle "))
            .filter_map(|l| l.rsplit(" from ").next().map(str::to_owned))
            .collect();
        if ports.len() >= n {
            return ports.join(",");
        }
        assert!(
            Instant::now() < until,
            "no vehicles in the gateway's log: {text}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The refusals the gateway printed when it stopped (`stopped; refused: a 1, b 2`).
fn final_refusals(log: &Path) -> BTreeMap<String, u64> {
    let text = read(log);
    let line = text
        .lines()
        .find_map(|l| l.strip_prefix("fleet mavlink: stopped; refused: "))
        .unwrap_or_else(|| panic!("the gateway did not say what it refused: {text}"));
    line.split(", ")
        .filter_map(|p| {
            let (k, v) = p.rsplit_once(' ')?;
            Some((k.to_owned(), v.parse().ok()?))
        })
        .collect()
}

/// `gcs` from `host` bound to `bind`: (acks as (system, command, result), frames signed by the
/// key, other frames).
fn gcs(lan: &Lan, host: &str, args: &[&str]) -> (Vec<(u8, u16, u8)>, u64, u64) {
    let o = lan.command(host, &bin("gcs")).args(args).output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "gcs {args:?}: {text}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let mut acks = Vec::new();
    let (mut good, mut other) = (0, 0);
    for l in text.lines() {
        let w: Vec<&str> = l.split_whitespace().collect();
        match w.as_slice() {
            ["ack", s, c, r] => {
                acks.push((s.parse().unwrap(), c.parse().unwrap(), r.parse().unwrap()))
            }
            ["frames", _, "signed-by-key", g, "other", x] => {
                good = g.parse().unwrap();
                other = x.parse().unwrap();
            }
            _ => {}
        }
    }
    acks.sort();
    (acks, good, other)
}

fn stopped_and_latched(seen: &BTreeMap<u16, Seen>, context: &str) {
    for id in [1u16, 2] {
        let s = &seen[&id];
        assert!(s.odom > 10, "robot {id}: no odometry ({context})");
        assert_eq!(s.moving, 0, "robot {id} moved ({context}): {s:?}");
        assert_eq!(
            s.state.as_deref(),
            Some("emergency"),
            "robot {id} ({context}): {s:?}"
        );
        assert_eq!(s.armed, Some(false), "robot {id} ({context}): {s:?}");
    }
}

fn both_move(seen: &BTreeMap<u16, Seen>, context: &str) {
    for id in [1u16, 2] {
        let s = &seen[&id];
        assert!(s.moving > 5, "robot {id} does not move ({context}): {s:?}");
    }
}

#[test]
fn a_ground_station_without_the_key_can_neither_release_nor_arm_and_replays_fail() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let hosts = [("ground", GROUND), ("gcs", GCS), ("intruder", INTRUDER)];
    let Some(lan) = lan_or_skip("m", &hosts) else {
        return;
    };
    let dir = tmp("perimeter-mavlink");
    let g = Ground {
        lan: &lan,
        ns: format!("mav{}", std::process::id()),
        dir: dir.clone(),
    };
    // The lab's key, as docs/src/guide/lan.md makes it.
    let key = dir.join("mavlink.key");
    let (ok, text) = g.fleet(&["mavlink", "--keygen", key.to_str().unwrap()]);
    assert!(ok, "{text}");
    let key = key.to_str().unwrap().to_owned();
    let mut bridges: Vec<Proc> = [1, 2].iter().map(|id| g.bridge(*id)).collect();
    // The gateway: the ground station's URL, the key; here a ground station may also release
    // and arm (so that a correctly signed release exists to be replayed).
    let url = format!("udpout:{GCS}:14550");
    let mut gw_args: Vec<String> = [
        "mavlink",
        "--url",
        &url,
        "--key",
        &key,
        "--allow-release-and-arm",
    ]
    .iter()
    .map(|s| (*s).to_owned())
    .collect();
    gw_args.extend(g.zenoh_args());
    let mut gateway = g.spawn("gateway", "fleet", &gw_args);
    let gw_log = dir.join("gateway.log");
    let ports = vehicle_ports(&gw_log, 2);
    assert!(
        read(&gw_log).contains(&format!("from {GROUND}")) && !ports.contains("0.0.0.0"),
        "the gateway binds the ground station's link only: {}",
        read(&gw_log)
    );
    let driver = g.drive(600.0, &[]);
    let (ok, text) = g.fleet(&["arm", "--timeout", "10"]);
    assert!(ok, "{text}");
    both_move(&g.watch(1.5), "armed");

    let gcs_bind = format!("{GCS}:14550");
    let legit = |command: &str, p1: &str, save: Option<&Path>| {
        let mut a = vec![
            gcs_bind.as_str(),
            "signed",
            key.as_str(),
            ports.as_str(),
            "0",
            command,
            p1,
            "3",
        ];
        let s = save.map(|p| p.display().to_string());
        if let Some(s) = &s {
            a.push(s);
        }
        gcs(&lan, "gcs", &a)
    };
    // The ground station's e-stop: accepted by both vehicles, the bases stop and latch; every
    // frame it got was signed with the lab's key.
    let (acks, good, other) = legit("185", "1", None);
    assert_eq!(acks, [(1, 185, 0), (2, 185, 0)]);
    assert!(
        good > 0 && other == 0,
        "{good} signed frames, {other} others"
    );
    stopped_and_latched(&g.watch(1.5), "after the ground station's e-stop");
    // Its release (captured) and arm: the bases move again.
    let captured = dir.join("release.bin");
    let (acks, _, _) = legit("185", "0", Some(&captured));
    assert_eq!(acks, [(1, 185, 0), (2, 185, 0)]);
    let (acks, _, _) = legit("400", "1", None);
    assert_eq!(acks, [(1, 400, 0), (2, 400, 0)]);
    both_move(&g.watch(1.5), "released and armed by the ground station");
    // A new e-stop, then the captured release replayed from the ground station's own address:
    // refused, the bases stay latched.
    let (acks, _, _) = legit("185", "1", None);
    assert_eq!(acks, [(1, 185, 0), (2, 185, 0)]);
    let (acks, _, _) = gcs(
        &lan,
        "gcs",
        &[
            &gcs_bind,
            "replay",
            &key,
            &ports,
            captured.to_str().unwrap(),
            "2",
        ],
    );
    assert!(acks.is_empty(), "a replay was answered: {acks:?}");
    stopped_and_latched(&g.watch(1.5), "after the replayed release");

    // The intruder, from its own address and from the ground station's (spoofed), signed with
    // a wrong key, unsigned and as MAVLink 1: a release while the bases are latched, an arm
    // once they are released (disarmed), a disarm once they are armed and driving. None of it
    // changes what the bases do.
    let own = format!("{INTRUDER}:14550");
    let ns = lan.ns("intruder");
    let dev = String::from_utf8_lossy(
        &std::process::Command::new("ip")
            .args(["-n", &ns, "-o", "link", "show", "type", "veth"])
            .output()
            .unwrap()
            .stdout,
    )
    .split(':')
    .nth(1)
    .map(|d| d.trim().split('@').next().unwrap_or("").to_owned())
    .unwrap();
    let o = std::process::Command::new("ip")
        .args([
            "-n",
            &ns,
            "addr",
            "add",
            &format!("{GCS}/32"),
            "dev",
            &dev,
            "nodad",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let intrude = |command: &str, p1: &str| {
        for bind in [own.as_str(), gcs_bind.as_str()] {
            for kind in ["wrong-key", "unsigned", "v1"] {
                let (acks, _, _) = gcs(
                    &lan,
                    "intruder",
                    &[bind, kind, "/dev/null", &ports, "0", command, p1, "0.3"],
                );
                assert!(acks.is_empty(), "{bind} {kind} {command} {p1}: {acks:?}");
            }
        }
    };
    intrude("185", "0");
    stopped_and_latched(&g.watch(1.5), "after the intruder's releases");
    // The receivers check roles too: a correct release from a robot host's identity, or from a
    // name that is no fleet identity, published straight on Zenoh (no router here to stop it),
    // is refused by the bridges and counted.
    let latched: Vec<String> = g
        .status()
        .get(&(1, "robot-bridge".to_owned()))
        .map(|r| r["counters"]["orders_refused"].to_string())
        .into_iter()
        .collect();
    assert_eq!(latched, ["0.0"], "no order refused yet");
    let engages = g.latched_by();
    for issuer in ["fleet-robot1", "intruder-0"] {
        let body = serde_json::json!({
            "header": {"stamp": 1, "seq": u64::MAX / 2, "sender": {"system": 0, "component": "fleet"}},
            "engaged": false,
            "releases": engages,
        });
        let (code, out) = {
            let o = g
                .zclient(&[
                    "put",
                    &format!("{}/fleet/order/{issuer}/release", g.ns),
                    &body.to_string(),
                    "5",
                ])
                .output()
                .unwrap();
            (
                o.status.code(),
                String::from_utf8_lossy(&o.stdout).into_owned(),
            )
        };
        assert_eq!(code, Some(0), "{out}");
    }
    stopped_and_latched(
        &g.watch(1.5),
        "after releases from a robot host and a stranger",
    );
    let rows = g.status();
    for id in [1u64, 2] {
        let c = &rows[&(id, "robot-bridge".to_owned())]["counters"];
        assert_eq!(c["orders_refused"], 2.0, "{c}");
    }
    // Released from the ground's command line: disarmed; the intruder's arm does not arm them.
    let (ok, text) = g.fleet(&["estop", "--release", "--timeout", "10"]);
    assert!(ok, "{text}");
    intrude("400", "1");
    for (id, s) in g.watch(1.5) {
        assert_eq!((s.moving, s.armed), (0, Some(false)), "robot {id}: {s:?}");
    }
    // Armed from the ground's command line: the intruder's disarm does not stop them.
    let (ok, text) = g.fleet(&["arm", "--timeout", "10"]);
    assert!(ok, "{text}");
    intrude("400", "0");
    let seen = g.watch(1.5);
    both_move(&seen, "after the intruder's disarms");
    for (id, s) in seen {
        assert_eq!(s.armed, Some(true), "robot {id}: {s:?}");
    }
    // Latched again, for what follows.
    let (ok, text) = g.fleet(&["estop", "--timeout", "10"]);
    assert!(ok, "{text}");
    stopped_and_latched(&g.watch(1.5), "e-stop from the ground's command line");

    // A bridge restarted while latched comes back latched.
    let before = g.status()[&(1, "robot-bridge".to_owned())]["uptime"]
        .as_f64()
        .unwrap();
    let _ = bridges[0].kill();
    let _ = bridges[0].wait();
    bridges[0] = g.bridge(1);
    let until = Instant::now() + Duration::from_secs(20);
    loop {
        let rows = g.status();
        if let Some(r) = rows.get(&(1, "robot-bridge".to_owned())) {
            // The restarted bridge's heartbeat (it has been up for less time than the old one).
            if r["uptime"].as_f64().is_some_and(|u| u < before) && r["alive"] == true {
                assert_eq!(r["state"], "emergency", "{r}");
                assert_eq!(r["armed"], false, "{r}");
                assert_eq!(r["counters"]["latched"], 1.0, "{r}");
                break;
            }
        }
        assert!(
            Instant::now() < until,
            "robot 1's bridge did not come back: {rows:?}"
        );
    }
    stopped_and_latched(&g.watch(1.5), "after robot 1's bridge restarted");

    // The gateway's count, when it stops: the intruder's 9 frames to 2 ports from its own
    // address (not read), the spoofed ones by what is wrong with them, the replay on both
    // ports.
    let _ = nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(gateway.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    );
    assert!(wait_exit(&mut gateway, Duration::from_secs(10)).is_some());
    let refused = final_refusals(&gw_log);
    let want: BTreeMap<String, u64> = [
        ("sender", 18),
        ("bad_signature", 6),
        ("unsigned", 6),
        ("mavlink1", 6),
        ("replay", 2),
    ]
    .iter()
    .map(|(k, v)| ((*k).to_owned(), *v))
    .collect();
    assert_eq!(refused, want, "{}", read(&gw_log));

    // Fresh commands only: with the e-stop released and the bases armed (from the ground's
    // command line), commands valid an hour ahead, or repeating numbers already taken, do not
    // move them; new ones do.
    drop(driver);
    let (ok, text) = g.fleet(&["estop", "--release", "--timeout", "10"]);
    assert!(ok, "{text}");
    let (ok, text) = g.fleet(&["arm", "--timeout", "10"]);
    assert!(ok, "{text}");
    let far = g.drive(2.5, &["3600"]);
    let seen = g.watch(2.0);
    drop(far);
    for id in [1u16, 2] {
        assert_eq!(
            seen[&id].moving, 0,
            "robot {id} moved on far-future commands"
        );
        assert_eq!(seen[&id].armed, Some(true));
    }
    let session = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos()
        .to_string();
    // The same session and numbers again, for less time than the first run: every one of
    // them was taken already.
    let mut first = g.drive(3.0, &["0.5", &session, "1"]);
    both_move(&g.watch(1.2), "fresh commands");
    assert!(wait_exit(&mut first, Duration::from_secs(10)).is_some());
    std::thread::sleep(Duration::from_millis(500));
    let again = g.drive(2.0, &["0.5", &session, "1"]);
    let seen = g.watch(1.5);
    drop(again);
    for id in [1u16, 2] {
        assert_eq!(seen[&id].moving, 0, "robot {id} moved on replayed commands");
    }
    let rows = g.status();
    for id in [1u64, 2] {
        let c = &rows[&(id, "robot-bridge".to_owned())]["counters"];
        assert!(c["commands_replayed"].as_f64().unwrap() > 10.0, "{c}");
        assert!(c["commands_refused"].as_f64().unwrap() > 20.0, "{c}");
    }
    drop(bridges);
}
