//! The live stack with the real binaries over Zenoh on loopback, started by `fleet up`: the
//! stepped clock gives the lockstep run bit for bit, a real-time run converges, and a killed
//! controller is noticed by its base and its neighbours. The tests run one at a time (each
//! starts ten processes on a two-core machine, and the real-time ones have deadlines).

use e2e_tests::{bin, pids_with, scenario_path, tmp, Net};
use interfaces::config::{Method, Scenario};
use interfaces::keys::{Keys, Stream};
use interfaces::msg::{
    BridgeEvent, BridgeEventKind, Command, ControllerEvent, ControllerEventKind,
};
use std::process::{Command as Process, Output};
use std::sync::Mutex;
use std::time::Duration;
use zenoh::Wait;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn fleet_up(net: &Net, out: &std::path::Path, extra: &[&str]) -> Output {
    fleet_up_of(&scenario_path(), net, out, extra)
}

fn fleet_up_of(
    scenario: &std::path::Path,
    net: &Net,
    out: &std::path::Path,
    extra: &[&str],
) -> Output {
    Process::new(bin("fleet"))
        .arg("up")
        .arg(scenario)
        .args(["--out", out.to_str().unwrap(), "--no-rrd"])
        .args(extra)
        .args(net.args())
        .output()
        .unwrap()
}

/// A real-time `fleet up` of `steps` frames in the background.
fn spawn_up(net: &Net, out: &std::path::Path, steps: u64) -> std::process::Child {
    Process::new(bin("fleet"))
        .arg("up")
        .arg(scenario_path())
        .args([
            "--out",
            out.to_str().unwrap(),
            "--no-rrd",
            "--clock",
            "realtime",
        ])
        .args(["--steps", &steps.to_string()])
        .args(net.args())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap()
}

/// Waits (a minute at most) for a command of step `k` or later on `sub`.
fn wait_for_step(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    k: u64,
) {
    loop {
        let sample = sub
            .recv_timeout(Duration::from_secs(60))
            .unwrap()
            .expect("commands within a minute");
        let cmd: Command = interfaces::codec::decode(&sample.payload().to_bytes()).unwrap();
        if cmd.step >= k {
            return;
        }
    }
}

fn scenario() -> Scenario {
    Scenario::from_file(scenario_path()).unwrap()
}

fn report(out: &std::path::Path) -> (lab::report::RunReport, recorder::read::Recording) {
    e2e_tests::load_run(&scenario_path(), out)
}

#[test]
fn a_stepped_live_run_is_the_lockstep_run_bit_for_bit() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let steps = 150u64;
    let net = Net::new("stepped");
    let out = tmp("stepped");
    let o = fleet_up(
        &net,
        &out,
        &["--clock", "stepped", "--steps", &steps.to_string()],
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.success(),
        "{stderr}\n{}",
        String::from_utf8_lossy(&o.stdout)
    );
    let (live, _) = report(&out);
    assert_eq!(live.complete_steps, steps, "{stderr}");
    assert_eq!(live.steps, (0..steps).collect::<Vec<_>>());
    // The same scenario in the lockstep world, with the design made here (same kernel).
    let s = scenario();
    let d = design::run(&s).unwrap().certified(&s);
    let lockstep = lab::world::run_method(&s, &d, Method::Adrfc, steps, |_, _| {}).unwrap();
    e2e_tests::assert_bit_for_bit(&live.series, &lockstep);
    // The live recording re-simulates exactly, like a lockstep one.
    let o = Process::new(bin("fleet"))
        .arg("resim")
        .arg(out.join("run.mcap"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success() && stdout.contains("no differences"),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn a_stepped_live_run_whose_safety_filter_acts_is_its_lockstep_run_bit_for_bit() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // Two robots that must pass each other: their filters act from step 9 to 19.
    let steps = 60u64;
    let path = scenario_path().with_file_name("swap.toml");
    let net = Net::new("swap");
    let out = tmp("swap");
    let o = fleet_up_of(
        &path,
        &net,
        &out,
        &["--clock", "stepped", "--steps", &steps.to_string()],
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    // Too short for the convergence rule: exit status 1 says only that.
    assert!(
        o.status.success() || o.status.code() == Some(1) && !stderr.contains("exited"),
        "{stderr}\n{}",
        String::from_utf8_lossy(&o.stdout)
    );
    let (live, _) = e2e_tests::load_run(&path, &out);
    assert_eq!(live.complete_steps, steps, "{stderr}");
    assert!(live.metrics.filter_adjusted > 0, "{:?}", live.metrics);
    assert_eq!(live.metrics.contact_robot_steps, 0);
    let s = Scenario::from_file(&path).unwrap();
    let d = design::run(&s).unwrap().certified(&s);
    let lockstep = lab::world::run_method(&s, &d, Method::Adrfc, steps, |_, _| {}).unwrap();
    e2e_tests::assert_bit_for_bit(&live.series, &lockstep);
    // The traces carry the poses the filter used: the recording re-simulates exactly.
    let o = Process::new(bin("fleet"))
        .arg("resim")
        .arg(out.join("run.mcap"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success() && stdout.contains("no differences"),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Steps of the real-time run (nine runs on 2026-12-15 stayed below the threshold from steps 109
/// to 210 to the end; the late runs since are in docs/src/guide/live-stack.md, "Real time and latency").
const REALTIME_STEPS: u64 = 400;

#[test]
fn a_real_time_live_run_gathers_and_holds_the_formation() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // What holds on any machine (`e2e_tests::assert_gathers_and_holds`): every component runs
    // every step, the formation gathers and it is held. The stepped test checks the convergence
    // exactly, against the lockstep run. One run, no second chance.
    let net = Net::new("realtime");
    let out = tmp("realtime");
    let steps = REALTIME_STEPS.to_string();
    let o = fleet_up(&net, &out, &["--clock", "realtime", "--steps", &steps]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    let stderr = String::from_utf8_lossy(&o.stderr);
    let (r, _) = report(&out);
    assert!(
        r.complete_steps >= REALTIME_STEPS - 10,
        "{} complete steps\n{stderr}",
        r.complete_steps
    );
    let output = format!("{stdout}{stderr}");
    assert!(
        e2e_tests::ran_to_the_end(o.status.success(), &output),
        "{stderr}\n{stdout}"
    );
    let figures = e2e_tests::assert_gathers_and_holds(&r, &stdout);
    eprintln!("real time: {figures}");
}

#[test]
fn a_killed_controller_stops_its_base_and_is_reported_by_its_neighbours() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let net = Net::new("kill");
    let out = tmp("kill");
    let child = spawn_up(&net, &out, 300);
    // Wait for robot 3's command of step 100, then kill its controller.
    let session = net.session();
    let keys = Keys::new(net.namespace.clone());
    let sub = session
        .declare_subscriber(keys.robot(interfaces::RobotId(3), Stream::Cmd))
        .wait()
        .unwrap();
    let kill_step = 100;
    wait_for_step(&sub, kill_step);
    let pids = pids_with(&["controller", "run", "--robot", "3", &net.namespace]);
    assert_eq!(pids.len(), 1, "robot 3's controller: {pids:?}");
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(pids[0]),
        nix::sys::signal::Signal::SIGKILL,
    )
    .unwrap();
    let killed = std::time::Instant::now();
    // The ground-station view reflects it at once: a snapshot taken now shows robot 3's
    // controller without its token and silent, next to its live bridge.
    let o = Process::new(bin("fleet"))
        .args(["status", "--once", "--json"])
        .args(net.args())
        .output()
        .unwrap();
    eprintln!(
        "fleet status --once --json done {:.2} s after the kill",
        killed.elapsed().as_secs_f64()
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap_or_else(|e| {
        panic!("{e}: {}", String::from_utf8_lossy(&o.stderr));
    });
    let row = |comp: &str| {
        v["components"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["system"] == 3 && r["component"] == comp)
            .cloned()
            .unwrap_or_else(|| panic!("no row for robot 3's {comp}: {v}"))
    };
    let c = row("controller");
    assert_eq!(
        (c["alive"].as_bool(), c["stale"].as_bool()),
        (Some(false), Some(true)),
        "{c}"
    );
    assert!(
        matches!(c["state"].as_str(), Some("missing" | "gone")),
        "{c}"
    );
    let b = row("robot-bridge");
    assert_eq!(
        (b["alive"].as_bool(), b["stale"].as_bool()),
        (Some(true), Some(false)),
        "{b}"
    );
    drop(sub);
    let _ = session.close().wait();
    let o = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "fleet up must fail:\n{stderr}");
    assert!(
        stderr.contains("controller-3"),
        "the dead controller is named:\n{stderr}"
    );

    // From the recording (receive times, one clock): the base stopped within 0.2 s of the last
    // command, the neighbours reported the loss within 1 s, and kept running.
    let (r, rec) = report(&out);
    let ns = &net.namespace;
    let last_cmd = rec
        .messages
        .iter()
        .filter(|m| m.topic == format!("{ns}/robot/3/cmd"))
        .map(|m| m.log_time)
        .max()
        .unwrap();
    let stop = rec
        .messages
        .iter()
        .filter(|m| m.topic == format!("{ns}/robot/3/event") && m.log_time >= last_cmd)
        .find(|m| {
            interfaces::codec::decode::<BridgeEvent>(&m.data)
                .is_ok_and(|e| e.kind == BridgeEventKind::WatchdogStop)
        })
        .expect("robot 3's watchdog stopped its base");
    let dt = (stop.log_time - last_cmd) as f64 * 1e-9;
    eprintln!("robot 3's base stopped {dt:.3} s after its last command");
    assert!(
        dt <= 0.2,
        "robot 3's base stopped {dt:.3} s after its last command"
    );
    for n in [2u16, 4] {
        let lost = rec
            .messages
            .iter()
            .filter(|m| m.topic == format!("{ns}/robot/{n}/controller/event"))
            .find(|m| {
                interfaces::codec::decode::<ControllerEvent>(&m.data).is_ok_and(|e| {
                    e.kind == ControllerEventKind::NeighbourLost
                        && e.neighbour == Some(interfaces::RobotId(3))
                })
            })
            .unwrap_or_else(|| panic!("robot {n} did not report robot 3 lost"));
        let dt = (lost.log_time - last_cmd) as f64 * 1e-9;
        eprintln!("robot {n} reported robot 3 lost {dt:.3} s after its last command");
        assert!(
            dt <= 1.0,
            "robot {n} reported robot 3 lost {dt:.3} s after its last command"
        );
        let steps = r.steps_per_robot[&n];
        assert!(
            steps >= 290,
            "robot {n} ran only {steps} steps after its neighbour died"
        );
    }
}

#[test]
fn when_the_camera_stops_every_controller_goes_critical_and_holds_zero() {
    use interfaces::telemetry::{ComponentState, StateChange};
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let net = Net::new("camera");
    let out = tmp("camera");
    let child = spawn_up(&net, &out, 200);
    let session = net.session();
    let keys = Keys::new(net.namespace.clone());
    let cmds = session
        .declare_subscriber(keys.all_robots(Stream::Cmd))
        .wait()
        .unwrap();
    let changes = session
        .declare_subscriber(keys.all_robots(Stream::StateChange))
        .wait()
        .unwrap();
    wait_for_step(&cmds, 60);
    let killed_at = interfaces::Stamp(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos() as u64,
    );
    let pids = pids_with(&["camera-localizer", "sim", &net.namespace]);
    assert_eq!(pids.len(), 1, "the camera: {pids:?}");
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(pids[0]),
        nix::sys::signal::Signal::SIGKILL,
    )
    .unwrap();
    // Every controller announces the failsafe, then commands zero (commands stamped after the
    // announcement, on the controller's clock; earlier ones may still be queued here).
    let mut critical = std::collections::BTreeMap::new();
    let mut zero_after = std::collections::BTreeSet::new();
    let end = std::time::Instant::now() + Duration::from_secs(10);
    while (critical.len() < 4 || zero_after.len() < 4) && std::time::Instant::now() < end {
        while let Ok(Some(s)) = changes.try_recv() {
            let c: StateChange = interfaces::codec::decode(&s.payload().to_bytes()).unwrap();
            // Only the failsafes after the kill (a loaded machine may have had one before).
            if c.header.sender.component == interfaces::Component::Controller
                && c.to == ComponentState::Critical
                && c.header.stamp >= killed_at
            {
                assert!(c.reason.contains("no pose"), "{c:?}");
                critical.insert(c.header.sender.system, c.header.stamp);
            }
        }
        if let Ok(Some(s)) = cmds.recv_timeout(Duration::from_millis(50)) {
            let c: Command = interfaces::codec::decode(&s.payload().to_bytes()).unwrap();
            if critical
                .get(&c.robot.0)
                .is_some_and(|t| c.header.stamp >= *t)
            {
                assert_eq!(
                    (c.v, c.w),
                    (0.0, 0.0),
                    "robot {} after its failsafe",
                    c.robot
                );
                zero_after.insert(c.robot.0);
            }
        }
    }
    assert_eq!(critical.len(), 4, "critical: {critical:?}");
    assert_eq!(
        zero_after.len(),
        4,
        "zero commands after the failsafe: {zero_after:?}"
    );
    drop((cmds, changes));
    let _ = session.close().wait();
    let o = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "fleet up must fail:\n{stderr}");
    assert!(stderr.contains("camera-localizer"), "{stderr}");
}

#[test]
fn ctrl_c_of_fleet_up_is_an_e_stop() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let net = Net::new("ctrlc");
    let out = tmp("ctrlc");
    let child = spawn_up(&net, &out, 400);
    let session = net.session();
    let keys = Keys::new(net.namespace.clone());
    let cmds = session
        .declare_subscriber(keys.all_robots(Stream::Cmd))
        .wait()
        .unwrap();
    wait_for_step(&cmds, 40);
    drop(cmds);
    let _ = session.close().wait();
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(child.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .unwrap();
    let o = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("e-stop latched at 4 bases"), "{stderr}");
    // Every base's e-stop comes before its shutdown stop (the recorder stops after the bases).
    let (_, rec) = report(&out);
    let ns = &net.namespace;
    for id in 1..=4 {
        let kinds: Vec<BridgeEventKind> = rec
            .messages
            .iter()
            .filter(|m| m.topic == format!("{ns}/robot/{id}/event"))
            .filter_map(|m| interfaces::codec::decode::<BridgeEvent>(&m.data).ok())
            .map(|e| e.kind)
            .collect();
        let estop = kinds.iter().position(|k| *k == BridgeEventKind::EstopStop);
        let shutdown = kinds
            .iter()
            .position(|k| *k == BridgeEventKind::ShutdownStop);
        assert!(
            estop.is_some() && shutdown.is_some() && estop < shutdown,
            "robot {id}: {kinds:?}"
        );
    }
}
