//! The stack across machines, as the README's "Deploying on a LAN" describes it: Linux network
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

use e2e_tests::{bin, scenario_path, tmp, Lan};
use interfaces::config::{Method, Scenario};
use interfaces::telemetry::Status;
use std::io::Read as _;
use std::path::Path;
use std::process::{Child, Stdio};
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

/// A process of the test, stopped when the test ends early (an assertion failed): SIGINT
/// first, so that a `fleet up` stops what it started, then SIGKILL after 10 s.
struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = nix::sys::signal::kill(
                nix::unistd::Pid::from_raw(self.0.id() as i32),
                nix::sys::signal::Signal::SIGINT,
            );
            if wait_exit(&mut self.0, Duration::from_secs(10)).is_none() {
                let _ = self.0.kill();
            }
        }
        let _ = self.0.wait();
    }
}

impl std::ops::Deref for Proc {
    type Target = Child;
    fn deref(&self) -> &Child {
        &self.0
    }
}

impl std::ops::DerefMut for Proc {
    fn deref_mut(&mut self) -> &mut Child {
        &mut self.0
    }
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

/// The test LAN, or None (said) where namespaces cannot be made.
fn lan_or_skip(tag: &str, hosts: &[(&str, &str)]) -> Option<Lan> {
    match Lan::new(tag, hosts) {
        Ok(l) => Some(l),
        Err(e2e_tests::LanError::Unavailable(e)) => {
            eprintln!("SKIPPED: network namespaces cannot be made here (the test needs root and iproute2): {e}");
            None
        }
        Err(e2e_tests::LanError::Failed(e)) => panic!("making the test LAN: {e}"),
    }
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

fn wait_exit(c: &mut Child, within: Duration) -> Option<std::process::ExitStatus> {
    let until = Instant::now() + within;
    while Instant::now() < until {
        if let Ok(Some(st)) = c.try_wait() {
            return Some(st);
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    None
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_default()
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

    // Certificates, as the README says.
    let o = std::process::Command::new(bin("fleet"))
        .args(["certs", "--manifest", m])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let certs = dir.join("certs");
    for f in [
        "ca.pem",
        "ca.key",
        "controller-3.pem",
        "robot-bridge-3.key",
        "fleet-ground.pem",
    ] {
        assert!(certs.join(f).exists(), "{f}");
    }

    // A component given another role's certificate refuses to start, and the doctor says why.
    let swapped = dir.join("certs-swapped");
    std::fs::create_dir_all(&swapped).unwrap();
    for e in std::fs::read_dir(&certs).unwrap().flatten() {
        std::fs::copy(e.path(), swapped.join(e.file_name())).unwrap();
    }
    for ext in ["pem", "key"] {
        std::fs::copy(
            certs.join(format!("controller-2.{ext}")),
            swapped.join(format!("robot-bridge-2.{ext}")),
        )
        .unwrap();
    }
    let manifest2 = dir.join("lab-swapped.toml");
    std::fs::write(&manifest2, manifest_text(&scenario, &ns, "certs-swapped")).unwrap();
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
    let agent = |h: &str| (h.to_owned(), fleet_up_on(&lan, &dir, m, h, &[]));
    let mut agents: Vec<(String, Proc)> = ROBOTS[..3].iter().map(|(h, _)| agent(h)).collect();
    let ground_log = dir.join("ground.log");
    let mut ground = fleet_up_on(
        &lan,
        &dir,
        m,
        "ground",
        &["--no-rrd", "--go-timeout", "300"],
    );

    // An intruder with a self-signed certificate (and a controller's name) cannot join.
    let now = interfaces::manifest::unix_now();
    let own = fleet::certs::make_leaf("controller-1", &[INTRUDER.into()], None, now, 30).unwrap();
    std::fs::write(dir.join("intruder.pem"), &own.cert).unwrap();
    std::fs::write(dir.join("intruder.key"), &own.key).unwrap();
    let router = format!("tls/{GROUND}:7447");
    let ca = certs.join("ca.pem");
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
        .arg(certs.join("robot-bridge-2.pem"))
        .arg(certs.join("robot-bridge-2.key"))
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
                m,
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
    // Robot 4's components are started by hand, with nothing but the manifest (README: "A
    // component started by hand takes its settings from the manifest").
    let by_hand: Vec<(String, Proc)> = ["controller", "robot-bridge"]
        .iter()
        .map(|b| {
            let log = std::fs::File::create(dir.join(format!("robot4-{b}.log"))).unwrap();
            let c = lan
                .command("robot4", &bin(b))
                .args(["run", "--robot", "4", "--manifest", m])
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
    for r in rec.topic(&format!("{ns}/robot/1/telemetry/status")) {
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
        fleet::world::run_method(s, &d.certified(s), Method::Adrfc, STEPS, |_, _| {}).unwrap();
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
