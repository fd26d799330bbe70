//! The live table of `fleet up`, sans-IO: what the launcher believes of each robot from the
//! messages it watches (poses, states, commands, traces, events), E_f of every frame seen
//! whole, the bodies' separation, and the table itself. Messages and time come in as values.

use interfaces::codec;
use interfaces::config::Scenario;
use interfaces::keys::{Keys, Stream};
use interfaces::msg::{
    BridgeEvent, BridgeEventKind, Command, ControlMode, ControllerEvent, ControllerEventKind,
    ControllerState, Pose, SafetyAction,
};
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::time::Instant;

/// One robot as the live table sees it.
#[derive(Debug, Default, Clone)]
pub struct RobotView {
    pub frame: Option<u64>,
    pub mode: Option<ControlMode>,
    pub rounds: u32,
    pub solve_ms: f64,
    pub late_plans: u64,
    pub last_cmd: Option<Instant>,
    pub last_cmd_step: Option<u64>,
    /// The last step whose trace (published after the command and the state) was seen.
    pub last_trace_step: Option<u64>,
    pub watchdog_stops: u64,
    pub lost_neighbours: BTreeSet<u16>,
    /// Steps whose command the safety filter changed or stopped.
    pub filtered: u64,
}

/// The launcher's view of the run.
#[derive(Debug)]
pub struct LiveView {
    keys: Keys,
    ids: Vec<u16>,
    topology: controller::graph::Topology,
    pub views: BTreeMap<u16, RobotView>,
    poses: BTreeMap<u64, BTreeMap<u16, [f64; 3]>>,
    /// E_f of every frame seen whole.
    pub e_f: BTreeMap<u64, f64>,
    /// The bodies' separation over the frames seen whole, as the report computes it.
    sep: interfaces::body::Tally,
}

impl LiveView {
    pub fn new(keys: Keys, s: &Scenario) -> LiveView {
        LiveView {
            keys,
            ids: s.robots.iter().map(|r| r.id.0).collect(),
            topology: controller::graph::Topology::from_scenario(s),
            views: BTreeMap::new(),
            poses: BTreeMap::new(),
            e_f: BTreeMap::new(),
            sep: interfaces::body::Tally::new(s.robot_body.radius.get()),
        }
    }

    /// The scenario's robots.
    pub fn ids(&self) -> &[u16] {
        &self.ids
    }

    /// A message on `key`, received at `now`. It is believed only on its sender's own key.
    pub fn absorb(&mut self, key: &str, data: &[u8], now: Instant) {
        let Some(origin) = self.keys.parse_origin(key).filter(|o| o.agrees_with(data)) else {
            return;
        };
        let id = origin.robot;
        match origin.stream {
            Stream::Pose => {
                if let Ok(p) = codec::decode::<Pose>(data) {
                    if p.robot == id && self.ids.contains(&id.0) {
                        self.pose(p);
                    }
                }
            }
            Stream::State => {
                if let Ok(st) = codec::decode::<ControllerState>(data) {
                    let v = self.views.entry(id.0).or_default();
                    v.mode = Some(st.mode);
                    v.rounds = st.nash_rounds;
                    v.solve_ms = st.solve_time * 1e3;
                    v.late_plans = st.late_plans;
                    if matches!(st.safety, SafetyAction::Adjusted | SafetyAction::Stopped) {
                        v.filtered += 1;
                    }
                }
            }
            Stream::Cmd => {
                if let Ok(c) = codec::decode::<Command>(data) {
                    let v = self.views.entry(id.0).or_default();
                    v.last_cmd = Some(now);
                    v.last_cmd_step = Some(c.step);
                }
            }
            Stream::Trace => {
                // Only the step: the rest of the trace is the recorder's.
                #[derive(serde::Deserialize)]
                struct StepOf {
                    step: u64,
                }
                if let Ok(t) = serde_json::from_slice::<StepOf>(data) {
                    self.views.entry(id.0).or_default().last_trace_step = Some(t.step);
                }
            }
            Stream::Event => {
                if let Ok(e) = codec::decode::<BridgeEvent>(data) {
                    if e.kind == BridgeEventKind::WatchdogStop {
                        self.views.entry(id.0).or_default().watchdog_stops += 1;
                    }
                }
            }
            Stream::ControllerEvent => {
                if let Ok(e) = codec::decode::<ControllerEvent>(data) {
                    let v = self.views.entry(id.0).or_default();
                    match (e.kind, e.neighbour) {
                        (ControllerEventKind::NeighbourLost, Some(n)) => {
                            v.lost_neighbours.insert(n.0);
                        }
                        (ControllerEventKind::NeighbourBack, Some(n)) => {
                            v.lost_neighbours.remove(&n.0);
                        }
                        _ => {}
                    }
                }
            }
            _ => {}
        }
    }

    /// A robot's pose: its frame, and E_f and the separation once the frame is whole.
    fn pose(&mut self, p: Pose) {
        self.views.entry(p.robot.0).or_default().frame = Some(p.frame);
        let f = self.poses.entry(p.frame).or_default();
        f.insert(p.robot.0, [p.x, p.y, p.theta]);
        let th: Vec<f64> = self
            .ids
            .iter()
            .filter_map(|i| f.get(i).map(|q| q[2]))
            .collect();
        if th.len() < self.ids.len() {
            return;
        }
        let e = controller::graph::formation_error(&self.topology, &th);
        if self.e_f.insert(p.frame, e).is_none() {
            let xy: Vec<[f64; 2]> = self
                .ids
                .iter()
                .filter_map(|i| f.get(i).map(|q| [q[0], q[1]]))
                .collect();
            self.sep.add(&xy);
        }
        let keep = p.frame;
        self.poses.retain(|k, _| k.saturating_add(50) > keep);
    }

    /// The oldest frame any robot is at (0 before the first pose).
    pub fn frame(&self) -> u64 {
        self.views
            .values()
            .filter_map(|v| v.frame)
            .min()
            .unwrap_or(0)
    }

    /// Whether no pose has been seen yet (the camera has not started).
    pub fn before_first_pose(&self) -> bool {
        self.views.values().all(|v| v.frame.is_none())
    }

    /// Whether every controller of `live` has published the trace of `last_step`.
    pub fn traced_through(&self, live: &[u16], last_step: u64) -> bool {
        live.iter().all(|id| {
            self.views
                .get(id)
                .and_then(|v| v.last_trace_step)
                .is_some_and(|k| k >= last_step)
        })
    }

    /// The steps through the least one commanded (among the robots that sent a command).
    pub fn completed_steps(&self) -> u64 {
        self.ids
            .iter()
            .filter_map(|id| self.views.get(id).and_then(|v| v.last_cmd_step))
            .min()
            .map_or(0, |k| k + 1)
    }

    /// The table at `now`.
    pub fn render(&self, now: Instant) -> String {
        let mut o = String::new();
        let latest = self.e_f.iter().next_back();
        let sep = self.sep.result();
        let _ = writeln!(
            o,
            "frame {:>5}  E_f {:>8}  min separation {:>7} m  robot-steps in contact {}",
            latest.map_or("-".into(), |(k, _)| k.to_string()),
            latest.map_or("-".into(), |(_, e)| format!("{e:.4}")),
            sep.min.map_or("-".into(), |m| format!("{m:.3}")),
            sep.contact_robot_steps
        );
        let _ = writeln!(
            o,
            "{:>5} {:>6} {:>9} {:>6} {:>9} {:>6} {:>10} {:>9} {:>5} {:>7}",
            "robot",
            "frame",
            "mode",
            "rounds",
            "solve ms",
            "late",
            "cmd age ms",
            "watchdog",
            "lost",
            "filter"
        );
        for id in &self.ids {
            let v = self.views.get(id).cloned().unwrap_or_default();
            let mode = v
                .mode
                .map_or("-".into(), |m| interfaces::codec::variant_name(&m));
            let age = v.last_cmd.map_or("-".into(), |t| {
                format!(
                    "{:.0}",
                    now.saturating_duration_since(t).as_secs_f64() * 1e3
                )
            });
            let lost = if v.lost_neighbours.is_empty() {
                "-".to_owned()
            } else {
                let l: Vec<String> = v.lost_neighbours.iter().map(|n| n.to_string()).collect();
                l.join(",")
            };
            let _ = writeln!(
                o,
                "{:>5} {:>6} {:>9} {:>6} {:>9.3} {:>6} {:>10} {:>9} {:>5} {:>7}",
                id,
                v.frame.map_or("-".into(), |f| f.to_string()),
                mode,
                v.rounds,
                v.solve_ms,
                v.late_plans,
                age,
                v.watchdog_stops,
                lost,
                v.filtered
            );
        }
        o
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use interfaces::{Component, Header, RobotId, Sender, Stamp};
    use std::time::Duration;

    fn paper() -> Scenario {
        let p = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/paper.toml");
        Scenario::from_file(std::path::Path::new(p)).unwrap()
    }

    fn header(system: u16, component: Component) -> Header {
        Header {
            stamp: Stamp(1),
            seq: 0,
            sender: Sender { system, component },
        }
    }

    fn pose(robot: u16, frame: u64, theta: f64) -> Vec<u8> {
        codec::encode(&Pose {
            header: header(0, Component::CameraLocalizer),
            robot: RobotId(robot),
            frame,
            x: f64::from(robot),
            y: 0.0,
            theta,
            quality: 1.0,
        })
        .unwrap()
    }

    #[test]
    fn a_frame_counts_once_whole_and_only_messages_on_their_senders_keys_are_believed() {
        let s = paper();
        let keys = Keys::new("t");
        let mut v = LiveView::new(keys.clone(), &s);
        let t0 = Instant::now();
        assert!(v.before_first_pose());
        for id in 1..=3 {
            v.absorb(
                &keys.robot(RobotId(id), Stream::Pose),
                &pose(id, 0, 0.0),
                t0,
            );
        }
        assert!(v.e_f.is_empty(), "three of four robots: not whole");
        // Robot 4's pose on robot 3's key: not believed.
        v.absorb(&keys.robot(RobotId(3), Stream::Pose), &pose(4, 0, 0.0), t0);
        assert!(v.e_f.is_empty());
        v.absorb(&keys.robot(RobotId(4), Stream::Pose), &pose(4, 0, 0.0), t0);
        let thetas = [0.0; 4];
        let topology = controller::graph::Topology::from_scenario(&s);
        assert_eq!(
            v.e_f.get(&0).copied(),
            Some(controller::graph::formation_error(&topology, &thetas))
        );
        assert_eq!(v.frame(), 0);
        assert!(!v.before_first_pose());
        // A command of robot 2's controller, and the table's age of it on a mock clock.
        let cmd = codec::encode(&Command {
            header: header(2, Component::Controller),
            robot: RobotId(2),
            step: 7,
            v: 0.1,
            w: 0.0,
            valid_until: Stamp(0),
            session: 1,
        })
        .unwrap();
        v.absorb(&keys.robot(RobotId(2), Stream::Cmd), &cmd, t0);
        let table = v.render(t0 + Duration::from_millis(250));
        let row: Vec<&str> = table
            .lines()
            .find(|l| l.split_whitespace().next() == Some("2"))
            .unwrap()
            .split_whitespace()
            .collect();
        assert_eq!(row[6], "250", "{table}");
        // Completed steps: through the least step commanded, among the robots that commanded.
        assert_eq!(v.completed_steps(), 8);
        assert!(!v.traced_through(&[2], 7));
    }
}
