//! The stack across machines, as docs/src/guide/lan.md, "Deploying on a LAN" describes it: Linux network
//! namespaces stand in for the hosts (a ground host, one per robot, and an intruder), joined by
//! veth pairs on a private bridge. Certificates come from `fleet certs`, each host runs
//! `fleet up --manifest lab.toml --host NAME`, security is on (TLS with mutual authentication
//! and the router's access-control policy). The stepped run equals the lockstep run bit for
//! bit (robot 4's bridge and controller started by hand with only `--manifest`); an intruder
//! with a self-signed certificate cannot join; one with another component's
//! certificate joins but neither moves a base nor reads a plan; a component given another
//! role's certificate refuses to start, and `fleet doctor` says why. The same hosts with the
//! peers topology, unsecured, also give the lockstep run bit for bit.
//!
//! Needs root and iproute2 (`ip netns`): where namespaces cannot be made the test says so and
//! passes without running.

use e2e_tests::{bin, lan_or_skip, read, scenario_path, tmp, wait_exit, Lan, Proc};
use interfaces::config::{Method, Scenario};
use interfaces::telemetry::Status;
use std::collections::BTreeMap;
use std::io::Read as _;
use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

const STEPS: u64 = 300;
const ROBOTS: [(&str, &str); 4] = [
    ("robot1", "10.77.0.11"),
    ("robot2", "10.77.0.12"),
    ("robot3", "10.77.0.13"),
    ("robot4", "10.77.0.14"),
];
const GROUND: &str = "10.77.0.1";
const INTRUDER: &str = "10.77.0.66";

fn manifest_text(scenario: &Path, namespace: &str, certs: &str) -> String {
    secured_or_not(scenario, namespace, Some(certs))
}

/// The test manifest: with `certs`, the router topology and security on; without, the peers
/// topology, unsecured.
fn secured_or_not(scenario: &Path, namespace: &str, certs: Option<&str>) -> String {
    let (topology, security) = match certs {
        Some(c) => ("router", format!("enabled = true\ncerts = \"{c}\"")),
        None => ("peers", "enabled = false".to_owned()),
    };
    let mut t = format!(
        r#"name = "lan-test"
scenario = "{}"
design = "design.json"
method = "ADRFC"
clock = "stepped"
steps = {STEPS}
namespace = "{namespace}"
ground = "ground"

[zenoh]
topology = "{topology}"
port = 7447
connect_timeout = 30

[security]
{security}

[[hosts]]
name = "ground"
address = "{GROUND}"
components = [
    {{ kind = "camera-localizer", source = "sim" }},
    {{ kind = "recorder", rrd = false }},
]
"#,
        scenario.display()
    );
    for (i, (h, a)) in ROBOTS.iter().enumerate() {
        let r = i + 1;
        t.push_str(&format!(
            r#"
[[hosts]]
name = "{h}"
address = "{a}"
components = [
    {{ kind = "robot-bridge", robot = {r} }},
    {{ kind = "controller", robot = {r} }},
]
"#
        ));
    }
    t
}

/// `fleet up --manifest M --host H` in host H's namespace, its output in `<dir>/<H>.log` and its
/// own in `<dir>/<H>/`.
fn fleet_up_on(lan: &Lan, dir: &Path, manifest: &str, host: &str, extra: &[&str]) -> Proc {
    let log = std::fs::File::create(dir.join(format!("{host}.log"))).unwrap();
    lan.command(host, &bin("fleet"))
        .args(["up", "--manifest", manifest, "--host", host])
        .args(extra)
        .arg("--out")
        .arg(dir.join(host))
        .stdin(Stdio::null())
        .stdout(log.try_clone().unwrap())
        .stderr(log)
        .spawn()
        .map(Proc)
        .unwrap()
}

/// The folder `<dir>/hosts/<name>/` of host `host`: the manifest, the design and `certs/<host>/`
/// (the host's own bundle) copied from `dir`, as a lab copies each robot computer only its own
/// files. Returns its manifest's path.
fn host_folder(dir: &Path, manifest: &Path, host: &str, name: &str) -> String {
    let to = dir.join("hosts").join(name);
    let bundle = to.join("certs").join(host);
    std::fs::create_dir_all(&bundle).unwrap();
    std::fs::copy(dir.join("design.json"), to.join("design.json")).unwrap();
    let m = to.join("lab.toml");
    std::fs::copy(manifest, &m).unwrap();
    let from = dir.join("certs").join(host);
    if let Ok(entries) = std::fs::read_dir(&from) {
        for e in entries.flatten() {
            std::fs::copy(e.path(), bundle.join(e.file_name())).unwrap();
        }
    }
    m.display().to_string()
}

/// The paper scenario, its path, and its design, written to `<dir>/design.json` (the test
/// manifests' `design`).
fn design_into(dir: &Path) -> (Scenario, std::path::PathBuf, design::Design) {
    let s = Scenario::from_file(scenario_path()).unwrap();
    let scenario = std::fs::canonicalize(scenario_path()).unwrap();
    let d = design::run(&s).unwrap();
    std::fs::write(
        dir.join("design.json"),
        serde_json::to_string_pretty(&d.to_json(&s, 0.0)).unwrap(),
    )
    .unwrap();
    (s, scenario, d)
}

/// Waits for the launcher, then for every host agent, and asserts that each exited 0; returns
/// the launcher's log.
fn all_hosts_end_well(
    dir: &Path,
    ground: &mut Proc,
    ground_log: &Path,
    agents: &mut [(String, Proc)],
) -> String {
    let st = wait_exit(ground, Duration::from_secs(600));
    let glog = read(ground_log);
    assert!(st.is_some_and(|s| s.success()), "{glog}");
    for (h, c) in agents.iter_mut() {
        let st = wait_exit(c, Duration::from_secs(60));
        assert!(
            st.is_some_and(|s| s.success()),
            "{h}: {}",
            read(&dir.join(format!("{h}.log")))
        );
    }
    glog
}

/// Each test starts a fleet of processes: one at a time on a small machine.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn a_secured_stepped_run_across_hosts_is_the_lockstep_run_and_intruders_get_nothing() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let mut hosts = vec![("ground", GROUND)];
    hosts.extend(ROBOTS);
    hosts.push(("intruder", INTRUDER));
    let Some(lan) = lan_or_skip("s", &hosts) else {
        return;
    };
    let dir = tmp("lan");
    let (s, scenario, d) = design_into(&dir);
    let ns = format!("lan{}", std::process::id());
    let manifest = dir.join("lab.toml");
    std::fs::write(&manifest, manifest_text(&scenario, &ns, "certs")).unwrap();
    let m = manifest.to_str().unwrap();

    // Certificates, as docs/src/guide/lan.md says.
    let o = std::process::Command::new(bin("fleet"))
        .args(["certs", "--manifest", m])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let certs = dir.join("certs");
    for f in [
        "ground/ca.pem",
        "robot3/controller-3.pem",
        "robot3/robot-bridge-3.key",
        "ground/fleet-ground.pem",
    ] {
        assert!(certs.join(f).exists(), "{f}");
    }
    assert!(dir.join("certs-ca/ca.key").exists() && !certs.join("ca.key").exists());
    // Each host gets its own folder: the manifest, the design and its own bundle only.
    let host_manifest = |h: &str| host_folder(&dir, &manifest, h, h);
    let m_of: std::collections::BTreeMap<String, String> =
        ["ground", "robot1", "robot2", "robot3", "robot4"]
            .iter()
            .map(|h| ((*h).to_owned(), host_manifest(h)))
            .collect();

    // A component given another role's certificate refuses to start, and the doctor says why.
    let manifest2 =
        std::path::PathBuf::from(host_folder(&dir, &manifest, "robot2", "robot2-swapped"));
    let swapped = manifest2.parent().unwrap().join("certs/robot2");
    for ext in ["pem", "key"] {
        std::fs::copy(
            swapped.join(format!("controller-2.{ext}")),
            swapped.join(format!("robot-bridge-2.{ext}")),
        )
        .unwrap();
    }
    let o = lan
        .command("robot2", &bin("robot-bridge"))
        .args([
            "run",
            "--robot",
            "2",
            "--sim",
            "--clock",
            "stepped",
            "--scenario",
        ])
        .arg(&scenario)
        .args(["--manifest", manifest2.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(
        err.contains("refusing to start robot 2's bridge") && err.contains("`controller-2`"),
        "{err}"
    );
    let o = lan
        .command("robot2", &bin("fleet"))
        .args([
            "doctor",
            "--manifest",
            manifest2.to_str().unwrap(),
            "--host",
            "robot2",
            "--window",
            "0.5",
        ])
        .output()
        .unwrap();
    let doc = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(1), "{doc}");
    assert!(
        doc.contains("robot 2's bridge cannot join") && doc.contains("`controller-2`"),
        "{doc}"
    );
    // Nothing runs yet: after the certificate, the doctor names the router as unreachable.
    let first = doc
        .lines()
        .find(|l| l.starts_with("first failure"))
        .unwrap_or("");
    assert!(first.contains("robot 2's bridge cannot join"), "{doc}");
    assert!(
        doc.contains(&format!("the router (`fleet up` on host ground) is not reachable at tls/{GROUND}:7447: connection refused")),
        "{doc}"
    );

    // One `fleet up` per host: robots 1 to 3 first (they wait for the router), then the
    // ground; robot 4 only after the doctor has looked.
    let agent = |h: &str| (h.to_owned(), fleet_up_on(&lan, &dir, &m_of[h], h, &[]));
    let mut agents: Vec<(String, Proc)> = ROBOTS[..3].iter().map(|(h, _)| agent(h)).collect();
    let ground_log = dir.join("ground.log");
    let mut ground = fleet_up_on(
        &lan,
        &dir,
        &m_of["ground"],
        "ground",
        &["--no-rrd", "--go-timeout", "300"],
    );

    // An intruder with a self-signed certificate (and a controller's name) cannot join.
    let now = interfaces::manifest::unix_now();
    let own =
        ops::certs::make_leaf("controller-1", ops::certs::Use::Client, &[], None, now, 30).unwrap();
    std::fs::write(dir.join("intruder.pem"), &own.cert).unwrap();
    std::fs::write(dir.join("intruder.key"), &own.key).unwrap();
    let router = format!("tls/{GROUND}:7447");
    let ca = certs.join("ground/ca.pem");
    let o = lan
        .command("intruder", &bin("intruder"))
        .args([router.as_str(), ca.to_str().unwrap()])
        .arg(dir.join("intruder.pem"))
        .arg(dir.join("intruder.key"))
        .args([ns.as_str(), "1"])
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(3), "{said}");
    assert!(said.starts_with("refused:"), "{said}");

    // Another with robot 2's bridge certificate (signed by the CA, stolen from robot2) joins,
    // and tries to drive robot 1 and to read every plan while the run goes on.
    let mut thief = lan
        .command("intruder", &bin("intruder"))
        .args([router.as_str(), ca.to_str().unwrap()])
        .arg(certs.join("robot2/robot-bridge-2.pem"))
        .arg(certs.join("robot2/robot-bridge-2.key"))
        .args([ns.as_str(), "1"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .map(Proc)
        .unwrap();

    // The doctor, from robot 1's host, while the launcher waits for robot 4's host: robot 4's
    // components are named as missing, everything else is up.
    let until = Instant::now() + Duration::from_secs(120);
    let doc = loop {
        assert!(
            Instant::now() < until && ground.try_wait().unwrap().is_none(),
            "the doctor never saw robots 1 to 3 up: {}",
            read(&ground_log)
        );
        let o = lan
            .command("robot1", &bin("fleet"))
            .args([
                "doctor",
                "--manifest",
                &m_of["robot1"],
                "--host",
                "robot1",
                "--window",
                "2",
            ])
            .output()
            .unwrap();
        let doc = String::from_utf8_lossy(&o.stdout).into_owned();
        let up = doc
            .lines()
            .filter(|l| {
                l.starts_with("  ok  token") && (l.ends_with(" is up") || l.contains(" is up: "))
            })
            .count();
        // The launcher and the 8 components of the ground host and robots 1 to 3.
        if up == 9 {
            assert_eq!(o.status.code(), Some(1), "{doc}");
            break doc;
        }
    };
    eprintln!("{doc}");
    assert!(
        doc.contains(&format!(
            "ok  endpoint    the router (`fleet up` on host ground) answers at tls/{GROUND}:7447"
        )),
        "{doc}"
    );
    let first = doc
        .lines()
        .find(|l| l.starts_with("first failure"))
        .unwrap_or("");
    assert!(
        first.contains(&format!("robot 4's bridge on host robot4 has no liveliness token: it is not running, or it cannot reach the router at tls/{GROUND}:7447")),
        "{doc}"
    );
    assert!(
        doc.contains(
            "FAIL  token       robot 4's controller on host robot4 has no liveliness token"
        ),
        "{doc}"
    );
    for h in ["ground", "robot2", "robot3"] {
        assert!(doc.contains(&format!("host {h}'s clock is")), "{h}: {doc}");
    }
    assert!(doc.contains("host robot4: no heartbeat"), "{doc}");
    // Robot 4's components are started by hand, with nothing but the manifest (docs/src/guide/lan.md: "A
    // component started by hand takes its settings from the manifest").
    let by_hand: Vec<(String, Proc)> = ["controller", "robot-bridge"]
        .iter()
        .map(|b| {
            let log = std::fs::File::create(dir.join(format!("robot4-{b}.log"))).unwrap();
            let c = lan
                .command("robot4", &bin(b))
                .args(["run", "--robot", "4", "--manifest", &m_of["robot4"]])
                .stdin(Stdio::null())
                .stdout(log.try_clone().unwrap())
                .stderr(log)
                .spawn()
                .map(Proc)
                .unwrap();
            ((*b).to_owned(), c)
        })
        .collect();

    let glog = all_hosts_end_well(&dir, &mut ground, &ground_log, &mut agents);
    for (b, mut c) in by_hand {
        let _ = nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(c.id() as i32),
            nix::sys::signal::Signal::SIGINT,
        );
        let st = wait_exit(&mut c, Duration::from_secs(30));
        assert!(
            st.is_some(),
            "robot 4's {b} did not stop: {}",
            read(&dir.join(format!("robot4-{b}.log")))
        );
    }
    let _ = thief.kill();
    let _ = thief.wait();
    let mut said = String::new();
    thief
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut said)
        .unwrap();
    assert!(said.starts_with("opened"), "{said}");
    assert!(said.contains("sent 20"), "the thief kept sending: {said}");
    assert!(!said.contains("plan "), "the thief read plans: {said}");

    // The run equals the lockstep run bit for bit.
    let rec = equals_lockstep(&s, &d, &dir.join("ground"), &glog);
    // Robot 1's bridge never saw a command it did not apply (the thief's never arrived).
    let mut statuses = 0;
    for r in rec.topic(&format!("{ns}/robot/1/telemetry/status/robot-bridge")) {
        let st: Status = interfaces::codec::decode(&r.data).unwrap();
        if st.header.sender.component != interfaces::Component::RobotBridge {
            continue;
        }
        statuses += 1;
        for c in [
            "commands_refused",
            "commands_out_of_range",
            "commands_disarmed",
        ] {
            assert_eq!(
                st.counters.get(c).copied(),
                Some(0.0),
                "{c}: {:?}",
                st.counters
            );
        }
    }
    assert!(statuses > 0, "robot 1's bridge status was recorded");
}

/// The recording in `out` has every step of the lockstep run of `s`, bit for bit (x, y, theta,
/// v, w of every robot at every step, and E_f); returns it.
fn equals_lockstep(
    s: &Scenario,
    d: &design::Design,
    out: &Path,
    log: &str,
) -> recorder::read::Recording {
    let (live, rec) = e2e_tests::load_run(&scenario_path(), out);
    assert_eq!(live.complete_steps, STEPS, "{log}");
    let lockstep =
        lab::world::run_method(s, &d.certified(s), Method::Adrfc, STEPS, |_, _| {}).unwrap();
    e2e_tests::assert_bit_for_bit(&live.series, &lockstep);
    rec
}

#[test]
fn an_unsecured_stepped_run_of_peers_across_hosts_is_the_lockstep_run() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let mut hosts = vec![("ground", GROUND)];
    hosts.extend(ROBOTS);
    let Some(lan) = lan_or_skip("p", &hosts) else {
        return;
    };
    let dir = tmp("lan-peers");
    let (s, scenario, d) = design_into(&dir);
    let ns = format!("peers{}", std::process::id());
    let manifest = dir.join("lab.toml");
    std::fs::write(&manifest, secured_or_not(&scenario, &ns, None)).unwrap();
    let m = manifest.to_str().unwrap();
    let mut agents: Vec<(String, Proc)> = ROBOTS
        .iter()
        .map(|(h, _)| ((*h).to_owned(), fleet_up_on(&lan, &dir, m, h, &[])))
        .collect();
    let ground_log = dir.join("ground.log");
    let mut ground = fleet_up_on(&lan, &dir, m, "ground", &["--no-rrd"]);
    let glog = all_hosts_end_well(&dir, &mut ground, &ground_log, &mut agents);
    equals_lockstep(&s, &d, &dir.join("ground"), &glog);
}

#[test]
fn the_secured_manifest_runs_on_one_machine_without_a_host() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("lan-one");
    let (s, scenario, d) = design_into(&dir);
    // The test LAN's manifest, on a port of this test's own on loopback.
    let port = e2e_tests::Net::new("lan-one").port;
    let ns = format!("one{}", std::process::id());
    let manifest = dir.join("lab.toml");
    std::fs::write(
        &manifest,
        manifest_text(&scenario, &ns, "certs").replace("port = 7447", &format!("port = {port}")),
    )
    .unwrap();
    let m = manifest.to_str().unwrap();
    let o = std::process::Command::new(bin("fleet"))
        .args(["certs", "--manifest", m])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = std::process::Command::new(bin("fleet"))
        .args(["up", "--manifest", m, "--no-rrd", "--out"])
        .arg(dir.join("out"))
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{log}");
    equals_lockstep(&s, &d, &dir.join("out"), &log);
}

/// `zclient` in `host`'s namespace with a certificate `(ca, cert, key)`; (exit code, stdout).
fn zclient(
    lan: &Lan,
    host: &str,
    connect: &str,
    tls: (&Path, &Path, &Path),
    ns: &str,
    args: &[&str],
) -> (Option<i32>, String) {
    let o = lan
        .command(host, &bin("zclient"))
        .args(["--connect", connect, "--tls"])
        .args([tls.0, tls.1, tls.2])
        .args(["--ns", ns])
        .args(args)
        .output()
        .unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
    )
}

/// What `zclient watch` saw of each robot.
fn watched(out: &str) -> BTreeMap<u16, serde_json::Value> {
    let v: BTreeMap<String, serde_json::Value> =
        serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("zclient watch: {e}: {out}"));
    v.into_iter()
        .map(|(k, v)| (k.parse().unwrap(), v))
        .collect()
}

fn all_stopped_and_latched(seen: &BTreeMap<u16, serde_json::Value>, context: &str) {
    for id in 1..=4u16 {
        let s = &seen[&id];
        assert!(
            s["odom"].as_u64().unwrap() > 10,
            "robot {id} ({context}): {s}"
        );
        assert_eq!(s["moving"], 0, "robot {id} moved ({context}): {s}");
        assert_eq!(s["state"], "emergency", "robot {id} ({context}): {s}");
        assert_eq!(s["armed"], false, "robot {id} ({context}): {s}");
    }
}

/// The insiders of the perimeter (docs/src/guide/lan.md, "Security"), in a secured real-time run across
/// hosts: a robot host's identity may engage the e-stop but not release it or arm; robot 2's
/// bridge certificate cannot forge robot 1's pose, another component's heartbeat or the
/// ground's orders; a revoked, an expired and an other-CA certificate are refused at the
/// handshake; an operator certificate may release and arm; and a router presenting the
/// recorder's key, or any certificate but the router's own name, is refused by the clients.
#[test]
fn insiders_get_only_their_role_and_forged_identities_are_not_believed() {
    use std::collections::BTreeMap as Map;
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let mut hosts = vec![("ground", GROUND)];
    hosts.extend(ROBOTS);
    hosts.push(("intruder", INTRUDER));
    let Some(lan) = lan_or_skip("i", &hosts) else {
        return;
    };
    let dir = tmp("lan-insiders");
    let (_, scenario, _) = design_into(&dir);
    let ns = format!("ins{}", std::process::id());
    let manifest = dir.join("lab.toml");
    let text = manifest_text(&scenario, &ns, "certs")
        .replace("clock = \"stepped\"", "clock = \"realtime\"")
        .replace(&format!("steps = {STEPS}"), "steps = 3000")
        .replace(
            "enabled = true",
            "enabled = true\noperators = [\"alice\", \"eve\"]",
        )
        .replace("[security]", "[ros2]\ndomain_id = 5\n\n[security]");
    std::fs::write(&manifest, &text).unwrap();
    let m = manifest.to_str().unwrap();
    let fleet_cmd = |args: &[&str]| {
        let o = std::process::Command::new(bin("fleet"))
            .args(args)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    fleet_cmd(&["certs", "--manifest", m]);
    // Eve's certificate is revoked before the router starts.
    fleet_cmd(&["certs", "--manifest", m, "--revoke", "operator-eve"]);
    let m_of: Map<String, String> = ["ground", "robot1", "robot2", "robot3", "robot4"]
        .iter()
        .map(|h| ((*h).to_owned(), host_folder(&dir, &manifest, h, h)))
        .collect();
    let alice = host_folder(&dir, &manifest, "operator-alice", "alice");
    let certs = dir.join("certs");
    let ca = certs.join("ground/ca.pem");
    let cert = |b: &str, cn: &str| {
        (
            certs.join(b).join(format!("{cn}.pem")),
            certs.join(b).join(format!("{cn}.key")),
        )
    };
    let router = format!("tls/{GROUND}:7447");

    let mut agents: Vec<(String, Proc)> = ROBOTS
        .iter()
        .map(|(h, _)| ((*h).to_owned(), fleet_up_on(&lan, &dir, &m_of[*h], h, &[])))
        .collect();
    let ground_log = dir.join("ground.log");
    let mut ground = fleet_up_on(&lan, &dir, &m_of["ground"], "ground", &["--no-rrd"]);
    // What the bases do, read with robot 1's host identity.
    let (r1c, r1k) = cert("robot1", "fleet-robot1");
    let watch = |secs: &str| {
        let (code, out) = zclient(
            &lan,
            "robot1",
            &router,
            (&ca, &r1c, &r1k),
            &ns,
            &["watch", secs],
        );
        assert_eq!(code, Some(0), "{out}");
        watched(&out)
    };
    let until = Instant::now() + Duration::from_secs(180);
    loop {
        assert!(
            ground.try_wait().unwrap().is_none() && Instant::now() < until,
            "the run did not start: {}",
            read(&ground_log)
        );
        let seen = watch("2");
        if (1..=4).all(|i| seen.get(&i).is_some_and(|s| s["moving"].as_u64() > Some(5))) {
            break;
        }
    }
    // A robot host may engage the e-stop...
    let fleet_on = |host: &str, manifest: &str, args: &[&str]| {
        e2e_tests::run_text(
            lan.command(host, &bin("fleet"))
                .args(args)
                .args(["--manifest", manifest]),
        )
    };
    let (ok, out) = fleet_on("robot1", &m_of["robot1"], &["estop", "--host", "robot1"]);
    assert!(ok && out.contains("confirmed by 4 base(s)"), "{out}");
    all_stopped_and_latched(&watch("2"), "e-stop from robot 1's host");
    // ...but not release it: the router does not pass its order.
    let (ok, out) = fleet_on(
        "robot1",
        &m_of["robot1"],
        &["estop", "--release", "--timeout", "3", "--host", "robot1"],
    );
    assert!(!ok && out.contains("NOT confirmed"), "{out}");
    all_stopped_and_latched(&watch("2"), "release from robot 1's host");

    // Robot 2's bridge certificate, stolen: robot 1's truth at (9, 9), robot 1's bridge's
    // heartbeat (armed, released) on robot 2's heartbeat key, and the ground's release (now)
    // and arm (once released).
    let (b2c, b2k) = cert("robot2", "robot-bridge-2");
    let thief = |key: String, body: String| {
        let (code, out) = zclient(
            &lan,
            "intruder",
            &router,
            (&ca, &b2c, &b2k),
            &ns,
            &["put", &key, &body, "40"],
        );
        assert_eq!(code, Some(0), "{out}");
    };
    let now = interfaces::clock::system_stamp().0;
    // On robot 1's own truth key (the router does not pass it), and on robot 2's.
    thief(
        format!("{ns}/robot/1/truth"),
        format!(
            r#"{{"header":{{"stamp":{now},"seq":1,"sender":{{"system":1,"component":"robot-bridge"}}}},"robot":1,"frame":1,"x":9.0,"y":9.0,"theta":0.0,"quality":1.0}}"#
        ),
    );
    thief(
        format!("{ns}/robot/2/truth"),
        format!(
            r#"{{"header":{{"stamp":{now},"seq":1,"sender":{{"system":2,"component":"robot-bridge"}}}},"robot":1,"frame":1,"x":9.0,"y":9.0,"theta":0.0,"quality":1.0}}"#
        ),
    );
    // A release as the ground's, naming the engages that do hold the bases (their
    // heartbeats say which): only the router's policy stops it.
    let seq = now / 1000 + 1_000_000_000;
    let engages = watch("1.5")[&1]["latched_by"].clone();
    assert!(
        engages.as_array().is_some_and(|e| !e.is_empty()),
        "{engages}"
    );
    thief(
        format!("{ns}/fleet/order/fleet-ground/release"),
        format!(
            r#"{{"header":{{"stamp":{now},"seq":{seq},"sender":{{"system":0,"component":"fleet"}}}},"engaged":false,"releases":{engages}}}"#
        ),
    );
    let forged_arm = format!(
        r#"{{"header":{{"stamp":{now},"seq":{},"sender":{{"system":0,"component":"fleet"}}}},"armed":true}}"#,
        seq + 1
    );
    let seen = watch("2");
    all_stopped_and_latched(&seen, "the thief's orders");
    assert!(
        seen[&1]["nearest_to_9_9"].as_f64().unwrap() > 5.0,
        "robot 1's pose went to (9, 9): {}",
        seen[&1]
    );
    // The forged heartbeats come while the ground's status view listens.
    let forged = lan
        .command("intruder", &bin("zclient"))
        .args(["--connect", &router, "--tls"])
        .args([&ca, &b2c, &b2k])
        .args(["--ns", &ns, "put"])
        .arg(format!("{ns}/robot/2/telemetry/heartbeat/robot-bridge"))
        .arg(format!(r#"{{"header":{{"stamp":{now},"seq":1,"sender":{{"system":1,"component":"robot-bridge"}}}},"state":"active","reason":"forged","armed":true,"uptime":1.0,"version":"0"}}"#))
        .arg("100")
        .stdout(Stdio::null())
        .spawn()
        .map(Proc)
        .unwrap();
    let (ok, out) = fleet_on(
        "ground",
        &m_of["ground"],
        &[
            "status", "--once", "--json", "--window", "3", "--host", "ground",
        ],
    );
    drop(forged);
    assert!(ok, "{out}");
    let v: serde_json::Value = serde_json::from_str(&out[out.find('{').unwrap()..]).unwrap();
    assert!(v["mismatched"].as_u64().unwrap() > 0, "{out}");
    for r in v["components"].as_array().unwrap() {
        assert_ne!(
            r["reason"], "forged",
            "a forged heartbeat was believed: {r}"
        );
        if r["component"] == "robot-bridge" {
            assert_eq!(r["state"], "emergency", "{r}");
        }
    }
    let camera = v["components"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["component"] == "camera-localizer")
        .unwrap();
    assert!(
        camera["counters"]["mismatched"].as_f64().unwrap() > 0.0,
        "{camera}"
    );

    // The ROS 2 face (the manifest's `[ros2]`, the recorder's): an operator's certificate, as a
    // ROS 2 tool on the LAN holds, reads it; the thief's puts on its keys (as the face's pose
    // and cmd_vel) reach nobody, and the thief reads nothing of it. The control: the same
    // thief's puts on a key its certificate may publish (robot 2's odometry) do reach the
    // operator's reader.
    let (ac, ak) = cert("operator-alice", "operator-alice");
    let counter = |c: &Path, k: &Path, expr: &str| {
        let mut p = lan
            .command("intruder", &bin("zclient"))
            .args(["--connect", &router, "--tls"])
            .args([&ca, c, k])
            .args(["--ns", &ns, "count", expr, "9", "forged"])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .map(Proc)
            .unwrap();
        let mut out = std::io::BufReader::new(p.stdout.take().unwrap());
        let mut line = String::new();
        std::io::BufRead::read_line(&mut out, &mut line).unwrap();
        assert_eq!(line.trim(), "subscribed", "zclient count {expr}");
        (p, out)
    };
    let reader = counter(&ac, &ak, "5/**");
    let stolen = counter(&b2c, &b2k, "5/**");
    let control = counter(&ac, &ak, &format!("{ns}/robot/2/odom"));
    for key in [
        "5/robot1/pose/geometry_msgs::msg::dds_::PoseStamped_/RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8".to_owned(),
        "5/robot1/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a".to_owned(),
        format!("{ns}/robot/2/odom"),
    ] {
        thief(key, "forged".into());
    }
    let counted = |(mut p, mut out): (Proc, std::io::BufReader<std::process::ChildStdout>)| {
        let mut rest = String::new();
        out.read_to_string(&mut rest).unwrap();
        let _ = p.wait();
        serde_json::from_str::<serde_json::Value>(rest.trim())
            .unwrap_or_else(|e| panic!("zclient count: {e}: {rest}"))
    };
    let (read_ok, read_stolen, control) = (counted(reader), counted(stolen), counted(control));
    assert!(
        control["marked"].as_u64() > Some(10),
        "the control: the thief's allowed puts reach the reader: {control}"
    );
    assert!(read_ok["samples"].as_u64() > Some(10), "{read_ok}");
    assert_eq!(read_ok["attached"], read_ok["samples"], "{read_ok}");
    assert_eq!(
        read_ok["marked"], 0,
        "the thief's put reached a reader: {read_ok}"
    );
    assert!(
        read_ok["keys"]
            .as_array()
            .unwrap()
            .iter()
            .any(|k| k.as_str().is_some_and(|k| k.starts_with("5/robot1/pose/"))),
        "{read_ok}"
    );
    assert_eq!(
        read_stolen["samples"], 0,
        "a bridge's certificate read the face: {read_stolen}"
    );

    // At the handshake: the revoked operator, an expired certificate of the lab's CA, and one
    // of another CA, all with names the policy knows.
    let bad = dir.join("bad");
    std::fs::create_dir_all(&bad).unwrap();
    let (_, lab) = ops::certs::CaDir(dir.join("certs-ca")).issuer().unwrap();
    let (_, other) =
        ops::certs::make_ca("lan-test lab CA", interfaces::manifest::unix_now(), 30).unwrap();
    let t = interfaces::manifest::unix_now();
    use ops::certs::Use;
    for (name, pem) in [
        (
            "expired",
            ops::certs::make_leaf_valid(
                "fleet-robot1",
                Use::Client,
                &[],
                Some(&lab),
                t - 40 * 86_400,
                t - 10 * 86_400,
            )
            .unwrap(),
        ),
        (
            "other-ca",
            ops::certs::make_leaf("fleet-robot1", Use::Client, &[], Some(&other), t, 30).unwrap(),
        ),
    ] {
        std::fs::write(bad.join(format!("{name}.pem")), &pem.cert).unwrap();
        std::fs::write(bad.join(format!("{name}.key")), &pem.key).unwrap();
    }
    let (ec, ek) = cert("operator-eve", "operator-eve");
    for (what, c, k) in [
        ("revoked", ec.clone(), ek.clone()),
        ("expired", bad.join("expired.pem"), bad.join("expired.key")),
        (
            "other CA",
            bad.join("other-ca.pem"),
            bad.join("other-ca.key"),
        ),
    ] {
        let (code, out) = zclient(
            &lan,
            "intruder",
            &router,
            (&ca, &c, &k),
            &ns,
            &["serve", "0.1"],
        );
        assert_eq!(code, Some(3), "{what}: {out}");
        assert!(out.starts_with("refused:"), "{what}: {out}");
    }

    // An operator may release and arm from any host; the bases drive again.
    let (ok, out) = fleet_on(
        "intruder",
        &alice,
        &["estop", "--release", "--operator", "alice"],
    );
    assert!(ok && out.contains("confirmed by 4 base(s)"), "{out}");
    // Released and disarmed: neither the thief's arm (as the ground's) nor robot 1's host's
    // arms them.
    thief(format!("{ns}/fleet/order/fleet-ground/arm"), forged_arm);
    let (ok, out) = fleet_on(
        "robot1",
        &m_of["robot1"],
        &["arm", "--timeout", "3", "--host", "robot1"],
    );
    assert!(!ok && out.contains("NOT confirmed"), "{out}");
    for (id, s) in watch("1.5") {
        assert_eq!(s["moving"], 0, "robot {id}: {s}");
        assert_eq!(s["armed"], false, "robot {id}: {s}");
        assert_ne!(s["state"], "emergency", "robot {id}: {s}");
    }
    let (ok, out) = fleet_on("intruder", &alice, &["arm", "--operator", "alice"]);
    assert!(ok && out.contains("confirmed by 4 base(s)"), "{out}");
    let until = Instant::now() + Duration::from_secs(30);
    while !(1..=4).all(|i| {
        watch("1.5")
            .get(&i)
            .is_some_and(|s| s["moving"].as_u64() > Some(5))
    }) {
        assert!(
            Instant::now() < until,
            "the bases did not drive again after the operator's release and arm"
        );
    }
    // A robot host may disarm: the bases stop.
    let (ok, out) = fleet_on("robot1", &m_of["robot1"], &["disarm", "--host", "robot1"]);
    assert!(ok && out.contains("confirmed by 4 base(s)"), "{out}");
    for (id, s) in watch("1.5") {
        assert_eq!(s["moving"], 0, "robot {id} moved after the disarm: {s}");
        assert_eq!(s["armed"], false, "robot {id}: {s}");
    }

    // The router pinned: a router with the recorder's key, or a lab-signed server certificate
    // of another name, is refused by a client with the fleet's settings (which pin
    // fleet-ground); the same router with a certificate named fleet-ground is accepted.
    let fake = format!("tls/{INTRUDER}:7447");
    let pinned = format!("{fake}#server_common_name=fleet-ground");
    let server = |name: &str, cn: &str| {
        let pem = ops::certs::make_leaf(cn, Use::Router, &[INTRUDER.to_owned()], Some(&lab), t, 30)
            .unwrap();
        std::fs::write(bad.join(format!("{name}.pem")), &pem.cert).unwrap();
        std::fs::write(bad.join(format!("{name}.key")), &pem.key).unwrap();
        (
            bad.join(format!("{name}.pem")),
            bad.join(format!("{name}.key")),
        )
    };
    let (rc, rk) = cert("ground", "recorder-0");
    for (what, (c, k), joins) in [
        ("the recorder's key", (rc, rk), false),
        (
            "a server certificate named recorder-0",
            server("named-recorder", "recorder-0"),
            false,
        ),
        (
            "a server certificate named fleet-ground",
            server("named-ground", "fleet-ground"),
            true,
        ),
    ] {
        let mut fake_router = lan
            .command("intruder", &bin("zclient"))
            .args(["--mode", "router", "--listen", &fake, "--tls"])
            .args([&ca, &c, &k])
            .args(["--ns", &ns, "serve", "30"])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .map(Proc)
            .unwrap();
        let mut line = String::new();
        let _ = std::io::BufRead::read_line(
            &mut std::io::BufReader::new(fake_router.stdout.as_mut().unwrap()),
            &mut line,
        );
        assert_eq!(line.trim(), "serving", "{what}");
        let (code, out) = zclient(
            &lan,
            "robot1",
            &pinned,
            (&ca, &r1c, &r1k),
            &ns,
            &["serve", "0.1"],
        );
        assert_eq!(code == Some(0), joins, "{what}: {out}");
        drop(fake_router);
    }

    let _ = nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(ground.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    );
    assert!(
        wait_exit(&mut ground, Duration::from_secs(60)).is_some(),
        "{}",
        read(&ground_log)
    );
    for (h, c) in agents.iter_mut() {
        assert!(
            wait_exit(c, Duration::from_secs(60)).is_some(),
            "{h}: {}",
            read(&dir.join(format!("{h}.log")))
        );
    }
}
