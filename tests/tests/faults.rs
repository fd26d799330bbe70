//! Faults on purpose with the real binaries (real time, `fleet up`): the injection layers of
//! the controllers and the bridges act on what real processes receive, the formation still
//! gathers with plan loss and delay, and a bridge whose base link drops for a second recovers
//! without a restart. Every injected fault is in the recording as an event at its step. The
//! tests run one at a time (each starts ten processes on a two-core machine).

use e2e_tests::{bin, tmp, Net};
use interfaces::codec;
use interfaces::config::Scenario;
use interfaces::keys::Stream;
use interfaces::msg::{BridgeEvent, BridgeEventKind, Command, FaultEvent, FaultKind, Odom};
use interfaces::telemetry::{ComponentState, Heartbeat, StateChange};
use interfaces::{Component, RobotId};
use std::path::{Path, PathBuf};
use std::process::Command as Process;
use std::sync::Mutex;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// The paper scenario with a `[faults]` table appended, written to `dir`.
fn faulted(dir: &Path, faults: &str) -> PathBuf {
    let text = std::fs::read_to_string(e2e_tests::scenario_path()).unwrap();
    let path = dir.join("faulted.toml");
    std::fs::write(&path, format!("{text}\n{faults}")).unwrap();
    // It must be valid, or the test would test the refusal.
    Scenario::from_file(&path).unwrap();
    path
}

/// A real-time `fleet up` of `steps` frames; panics with its output unless it ran to its end
/// (`e2e_tests::ran_to_the_end`: whether E_f is below the threshold at the last step is not
/// asked of a real-time run).
fn fleet_up(net: &Net, scenario: &Path, out: &Path, steps: u64, extra: &[&str]) -> String {
    let (ok, stderr) = fleet_up_status(net, scenario, out, steps, extra);
    assert!(e2e_tests::ran_to_the_end(ok, &stderr), "{stderr}");
    stderr
}

/// A real-time `fleet up`: whether it succeeded, and its output.
fn fleet_up_status(
    net: &Net,
    scenario: &Path,
    out: &Path,
    steps: u64,
    extra: &[&str],
) -> (bool, String) {
    let o = Process::new(bin("fleet"))
        .arg("up")
        .arg(scenario)
        .args(["--out", out.to_str().unwrap(), "--no-rrd"])
        .args(["--clock", "realtime", "--steps", &steps.to_string()])
        .args(extra)
        .args(net.args())
        .output()
        .unwrap();
    let text = format!(
        "{}\n{}",
        String::from_utf8_lossy(&o.stderr),
        String::from_utf8_lossy(&o.stdout)
    );
    (o.status.success(), text)
}

/// The recorded payloads of one robot's stream.
fn payloads(rec: &recorder::read::Recording, robot: u16, stream: Stream) -> Vec<&[u8]> {
    let keys = recorder::convert::keys_of(rec);
    rec.messages
        .iter()
        .filter(|m| keys.parse_robot(&m.topic) == Some((RobotId(robot), stream)))
        .map(|m| m.data.as_slice())
        .collect()
}

macro_rules! messages {
    ($t:ty, $rec:expr, $robot:expr, $stream:expr) => {
        payloads($rec, $robot, $stream)
            .into_iter()
            .filter_map(|d| codec::decode::<$t>(d).ok())
            .collect::<Vec<$t>>()
    };
}

#[test]
fn a_real_time_run_with_ten_percent_plan_loss_and_20_ms_delay_gathers() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let net = Net::new("faults-loss");
    let out = tmp("faults-loss");
    let scenario = faulted(
        &out,
        "[faults]\nseed = 11\n[[faults.links]]\nstream = \"plan\"\nloss = 0.1\ndelay = 0.02\n",
    );
    // A round trip of plans takes 40 ms, most of a 50 ms step. With the default deadline (0.8
    // Ts) and the adaptive one (`[online] adaptive_deadline`), a robot stops waiting for a round
    // whose measured round trip no longer fits, so its command still goes out early (docs/src/results/faults.md,
    // "How much loss and delay the formation tolerates").
    let steps = 400;
    let (ok, stderr) = fleet_up_status(&net, &scenario, &out, steps, &[]);
    let (r, rec) = e2e_tests::load_run(&scenario, &out);
    assert!(e2e_tests::ran_to_the_end(ok, &stderr), "{stderr}");
    assert!(
        r.complete_steps >= steps - 10,
        "{} complete steps\n{stderr}",
        r.complete_steps
    );
    // 400 steps are shorter than the convergence rule's hold (600): the claim checked is the
    // real-time test's, the formation gathers and stays near it.
    let figures = e2e_tests::assert_gathers_and_holds(&r, &stderr);
    eprintln!("10 % plan loss, 20 ms delay: {figures}");
    // The adaptive deadline acted: robot 2's controller cut rounds whose answers could not
    // arrive before its deadline (its last status has the run's count).
    let topic = format!("{}/robot/2/telemetry/status/controller", net.namespace);
    let cut = rec
        .topic(&topic)
        .filter_map(|m| codec::decode::<interfaces::telemetry::Status>(&m.data).ok())
        .filter_map(|st| st.counters.get("rounds_cut").copied())
        .fold(0.0, f64::max);
    assert!(cut > 0.0, "no Nash round was cut on {topic}");
    eprintln!("rounds cut by robot 2's adaptive deadline: {cut}");
    // The injection acted where the plans arrive: each controller reports what it did to the
    // plans of its neighbours, by step.
    let ev = messages!(FaultEvent, &rec, 2, Stream::Fault);
    let count =
        |kind: FaultKind| -> u32 { ev.iter().filter(|e| e.kind == kind).map(|e| e.count).sum() };
    let (lost, delayed) = (count(FaultKind::Lost), count(FaultKind::Delayed));
    assert!(
        lost > 0 && delayed > 5 * lost,
        "lost {lost}, delayed {delayed}"
    );
    assert!(ev
        .iter()
        .all(|e| e.robot == RobotId(2) && matches!(e.from, Some(RobotId(1) | RobotId(3)))));
    // About a tenth of what was received was lost (lost / (lost + delayed)).
    let share = f64::from(lost) / f64::from(lost + delayed);
    assert!((0.05..0.16).contains(&share), "lost share {share}");
}

#[test]
fn a_bridge_whose_base_link_drops_for_a_second_recovers_without_a_restart() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let net = Net::new("faults-link");
    let out = tmp("faults-link");
    let (from, len) = (100u64, 20u64);
    let scenario = faulted(
        &out,
        &format!("[faults]\n[[faults.base_links]]\nrobot = 1\nfrom_step = {from}\nsteps = {len}\n"),
    );
    let steps = 250;
    let stderr = fleet_up(&net, &scenario, &out, steps, &[]);
    let (r, rec) = e2e_tests::load_run(&scenario, &out);
    assert!(
        r.complete_steps >= steps - 10,
        "{} complete steps\n{stderr}",
        r.complete_steps
    );
    // The bridge said when the link went and came back, at the steps of the table.
    let ev = messages!(FaultEvent, &rec, 1, Stream::Fault);
    let step_of = |kind: FaultKind| ev.iter().find(|e| e.kind == kind).map(|e| e.step);
    // The bridge counts steps by the commands it receives: the step it notices a window at is
    // the window's first, or a few later if commands were skipped.
    let down = step_of(FaultKind::BaseLinkDown).expect("a base-link-down event");
    let up = step_of(FaultKind::BaseLinkUp).expect("a base-link-up event");
    assert!((from..from + 5).contains(&down), "{ev:?}");
    assert!((from + len..from + len + 5).contains(&up), "{ev:?}");
    let bridge = messages!(BridgeEvent, &rec, 1, Stream::Event);
    let kinds: Vec<BridgeEventKind> = bridge.iter().map(|e| e.kind).collect();
    let down = kinds
        .iter()
        .position(|k| *k == BridgeEventKind::LinkDown)
        .expect("link down");
    assert!(
        kinds[down..].contains(&BridgeEventKind::LinkUp),
        "{kinds:?}"
    );
    // Its state went critical and back to active, within one process: the heartbeat's uptime
    // never starts again.
    let changes: Vec<StateChange> = messages!(StateChange, &rec, 1, Stream::StateChange)
        .into_iter()
        .filter(|c| c.header.sender.component == Component::RobotBridge)
        .collect();
    let critical = changes
        .iter()
        .position(|c| c.to == ComponentState::Critical && c.reason.contains("base link"))
        .unwrap_or_else(|| panic!("{changes:?}"));
    assert!(changes[critical..]
        .iter()
        .any(|c| c.to == ComponentState::Active));
    let beats: Vec<Heartbeat> = messages!(Heartbeat, &rec, 1, Stream::Heartbeat)
        .into_iter()
        .filter(|h| h.header.sender.component == Component::RobotBridge)
        .collect();
    assert!(beats.len() > 5);
    assert!(
        beats.windows(2).all(|w| w[1].uptime >= w[0].uptime),
        "a restart"
    );
    assert!(r.faults.iter().any(|f| f.kind == FaultKind::BaseLinkDown));
    // Odometry stops while the link is down and comes back after it, and the base drives on
    // the commands it receives again: after the window each speed in its odometry is one of
    // robot 1's commands from the window's end on (or zero, stopped by its watchdog), and it
    // changes with them. A base that kept the command of the window's start would show that
    // one speed.
    let (down_at, up_at) = (
        bridge[down].header.stamp,
        bridge[down..]
            .iter()
            .find(|e| e.kind == BridgeEventKind::LinkUp)
            .map(|e| e.header.stamp)
            .expect("link up"),
    );
    let odom = messages!(Odom, &rec, 1, Stream::Odom);
    assert!(
        !odom
            .iter()
            .any(|o| o.header.stamp > down_at && o.header.stamp < up_at),
        "odometry while the link was down"
    );
    let after: Vec<f64> = odom
        .iter()
        .filter(|o| o.header.stamp >= up_at)
        .map(|o| o.v)
        .collect();
    let commanded: Vec<f64> = messages!(Command, &rec, 1, Stream::Cmd)
        .iter()
        .filter(|c| c.step + 1 >= up)
        .map(|c| c.v)
        .collect();
    let strange: Vec<f64> = after
        .iter()
        .copied()
        .filter(|v| *v != 0.0 && !commanded.contains(v))
        .collect();
    let changes = after.windows(2).filter(|w| w[0] != w[1]).count();
    assert!(
        strange.is_empty() && changes >= 50,
        "after the window: {} odometry messages, {changes} changes of speed, {} speeds not \
         commanded, the first {:?}",
        after.len(),
        strange.len(),
        strange.first()
    );
    // The formation is held through the second without the base and after it, as a real-time
    // run must on any machine. The last 100 steps are all after the window.
    assert!(steps - 100 > from + len);
    let figures = e2e_tests::assert_gathers_and_holds(&r, &stderr);
    eprintln!(
        "base link down for {len} steps from step {from}: {figures}; after it {} odometry \
         messages, {changes} changes of speed, each to a command's",
        after.len()
    );
}

#[test]
fn a_crashed_controller_is_restarted_by_fleet_up_and_rejoins_without_the_others_restarting() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let net = Net::new("faults-crash");
    let out = tmp("faults-crash");
    let (at, after) = (100u64, 20u64);
    let scenario = faulted(
        &out,
        &format!(
            "[faults]\n[[faults.crashes]]\nrobot = 3\nat_step = {at}\nrestart_after = {after}\n"
        ),
    );
    // Robot 3's base stops while its controller is down and the formation has to gather again
    // after it. It does not always (see the book, docs/: robots 2 and 3 can stay in the fallback far
    // behind their virtual robots), so `fleet up` may exit 1 for that reason alone; every other
    // failure fails the test.
    let steps = 500;
    let (ok, stderr) = fleet_up_status(&net, &scenario, &out, steps, &[]);
    assert!(e2e_tests::ran_to_the_end(ok, &stderr), "{stderr}");
    assert!(stderr.contains("controller-3 started again"), "{stderr}");
    let (r, rec) = e2e_tests::load_run(&scenario, &out);
    eprintln!(
        "after the crash E_f is below the threshold from step {:?}",
        r.below_from_at
    );
    // The crash and the restart, as the controller said them, and in the report.
    let ev = messages!(FaultEvent, &rec, 3, Stream::Fault);
    let crash = ev
        .iter()
        .find(|e| e.kind == FaultKind::Crash)
        .expect("a crash event");
    assert!((at..at + 5).contains(&crash.step), "{crash:?}");
    let back = ev
        .iter()
        .find(|e| e.kind == FaultKind::Restart)
        .expect("a restart event");
    assert!(
        back.step >= at + after && back.step < at + after + 40,
        "{back:?}"
    );
    assert!(r.faults.iter().any(|f| f.kind == FaultKind::Restart));
    let rejoined = messages!(
        interfaces::msg::ControllerEvent,
        &rec,
        3,
        Stream::ControllerEvent
    )
    .into_iter()
    .find(|e| e.kind == interfaces::msg::ControllerEventKind::Rejoined)
    .expect("a rejoined event");
    assert!(rejoined.detail.contains("estimator_start"), "{rejoined:?}");
    // Robot 3 steps again after its restart, to the end of the run.
    assert!(
        r.steps_per_robot[&3] >= steps - (back.step - at) - 20,
        "{:?}",
        r.steps_per_robot
    );
    // Its neighbours never restarted: each controller process of theirs beat with one clock.
    for id in [2u16, 4] {
        let beats: Vec<Heartbeat> = messages!(Heartbeat, &rec, id, Stream::Heartbeat)
            .into_iter()
            .filter(|h| h.header.sender.component == Component::Controller)
            .collect();
        assert!(beats.len() > 5);
        assert!(
            beats.windows(2).all(|w| w[1].uptime >= w[0].uptime),
            "robot {id} restarted"
        );
    }
}
