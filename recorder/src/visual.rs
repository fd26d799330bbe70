//! The pure mapping from the stack's messages to what the Rerun viewer shows. No I/O and no
//! Rerun types: [`Mapper::ingest`] turns one message into [`Entry`]s (an entity path and a
//! [`Shape`]); `rerun_sink` turns shapes into archetypes and logs them. The live sink, the file
//! sink and `recorder convert` all go through this one mapping.
//!
//! Entity layout (the blueprint of `rerun_sink` lays these out):
//! - `world/robots/<id>` position and label, `.../heading` arrow, `.../trail` path;
//!   `world/vmr/<id>` virtual robot, `world/reference/<id>` its path; `world/truth/<id>` the
//!   simulated base's true pose; `world/formation` the edges coloured by their heading error;
//! - `plots/formation/E_f`; `plots/error/<id>/{x_e,y_e,theta_e,theta_e_hat}`;
//!   `plots/disturbance/<id>/{f_d,f_hat}`; `plots/input/<id>/{v_a,v_max,v_min,w_a,w_max,w_min}`;
//!   `plots/solver/<id>/{solve_time_ms,nash_rounds,fallbacks,saturated}`;
//! - `world/plans/<id>` the final plan of each step: the poses it predicts (with a scenario);
//! - `events/<id>` text: bridge events, infeasible solves, fallbacks, lost peers.
//!
//! Timelines: `step`, the formation step (a pose's frame, a command's, state's or trace's
//! step); a base's own samples, which come at the base's rate (the true pose on the
//! real-time clock, the odometry), go with the newest step seen (`base_step`). `time`: seconds
//! since the first message's stamp.

use interfaces::angle::wrap;
use interfaces::codec;
use interfaces::config::Scenario;
use interfaces::keys::Stream;
use interfaces::msg::{
    BridgeEvent, BridgeEventKind, CameraEvent, CameraEventKind, CameraImage, Command, ControlMode,
    ControllerEvent, ControllerEventKind, ControllerState, FaultEvent, Odom, Plan, Pose,
    SolveStatus, StepTrace, TagOutline,
};
use interfaces::telemetry::{ComponentState, Heartbeat, StateChange};
use interfaces::{RobotId, Stamp};
use std::collections::{BTreeMap, BTreeSet};

/// Longest trail and reference path kept per robot (points).
pub const TRAIL_POINTS: usize = 4000;
/// A trail (and a reference path) is shown again every this many points. CHOICE: each showing
/// carries the whole path, so showing it at every pose sent the square of the run's length
/// until the cap; every 10th sends a tenth of that, and at 20 poses a second the trail follows
/// its robot within half a second (the last showing of a run may miss its last 9 points).
pub const TRAIL_EVERY: usize = 10;

/// How long a path is and how often it is shown again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PathShape {
    /// The most points kept (a quarter of them go at once when it is full).
    pub points: usize,
    /// Shown with the first point, then every this many.
    pub every: usize,
}

impl Default for PathShape {
    fn default() -> PathShape {
        PathShape {
            points: TRAIL_POINTS,
            every: TRAIL_EVERY,
        }
    }
}

/// RGBA.
pub type Rgba = [u8; 4];

/// Severity of a text event.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    Info,
    Warn,
    Error,
}

/// What one entity shows at one time.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    Points {
        positions: Vec<[f32; 2]>,
        radius: f32,
        color: Rgba,
        label: Option<String>,
    },
    Arrows {
        origins: Vec<[f32; 2]>,
        vectors: Vec<[f32; 2]>,
        color: Rgba,
    },
    Lines {
        strips: Vec<Vec<[f32; 2]>>,
        colors: Vec<Rgba>,
        radius: f32,
    },
    Scalar(f64),
    Text {
        level: Level,
        text: String,
    },
    /// An encoded image (PNG), shown as it is.
    Image {
        bytes: Vec<u8>,
        media_type: &'static str,
    },
    /// Static styling of a time series: its name and colour.
    SeriesStyle {
        name: String,
        color: Rgba,
    },
}

#[derive(Debug, Clone, PartialEq)]
pub struct Entry {
    pub path: String,
    pub shape: Shape,
}

/// The entries of one message, with its place on the `step` and `time` timelines.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Frame {
    pub step: Option<u64>,
    /// Seconds since the first stamp the mapper saw (named choice: live stamps are wall-clock
    /// nanoseconds, lockstep ones start at zero; relative time reads the same for both).
    pub time: f64,
    pub entries: Vec<Entry>,
}

/// A colour per robot, cycling.
pub fn robot_color(id: RobotId) -> Rgba {
    const P: [Rgba; 6] = [
        [31, 119, 180, 255],
        [255, 127, 14, 255],
        [44, 160, 44, 255],
        [214, 39, 40, 255],
        [148, 103, 189, 255],
        [140, 86, 75, 255],
    ];
    P[usize::from(id.0) % P.len()]
}

/// Green at zero heading error, red from `full` radians on.
pub fn error_color(err: f64, full: f64) -> Rgba {
    let t = (err.abs() / full).clamp(0.0, 1.0);
    [
        (40.0 + 200.0 * t) as u8,
        (180.0 * (1.0 - t) + 30.0) as u8,
        40,
        255,
    ]
}

const GREY: Rgba = [150, 150, 150, 255];
const FORMATION_RED_AT: f64 = 0.5;

/// The stateful mapping (trails, the latest pose of every robot, the time origin).
#[derive(Debug, Clone, Default)]
pub struct Mapper {
    scenario: Option<Scenario>,
    t0: Option<u64>,
    poses: BTreeMap<RobotId, (u64, [f64; 3])>,
    trails: BTreeMap<RobotId, Trail>,
    paths: BTreeMap<RobotId, Trail>,
    last_ef_step: Option<u64>,
    /// Robots whose body touches another's at their latest pose.
    touching: BTreeSet<RobotId>,
    plans: PlanPoses,
    /// Trails and reference paths are left out (`without_paths`).
    no_paths: bool,
    /// The trails' and reference paths' length and rate (`with_paths`).
    path_shape: PathShape,
    /// The formation step of the newest pose, command, state or trace: where a base's own
    /// samples (true pose, odometry), which count at their own rate, go on the `step` timeline.
    newest_step: Option<u64>,
}

/// Gaps up to this many steps are stepped sample by sample, as the controllers' virtual robots
/// are; longer ones in one step of eq. (1).
const MAX_STEPPED: u64 = 10_000;

/// The world poses plans predict: each robot's virtual robot, stepped to the plan's step (plans
/// come in step order), and `ros2::face::predicted_poses`.
#[derive(Debug, Clone, Default)]
pub struct PlanPoses {
    vmrs: BTreeMap<RobotId, (u64, plant::VirtualRobot)>,
}

impl PlanPoses {
    /// The poses of `m`, l = 0..=P; None for a robot `s` does not have.
    pub fn of(&mut self, s: &Scenario, m: &Plan) -> Option<Vec<[f64; 3]>> {
        let index = s.robots.iter().position(|r| r.id == m.robot)?;
        let ts = s.sampling_period.get();
        let (at, vmr) = self
            .vmrs
            .entry(m.robot)
            .or_insert_with(|| (0, plant::VirtualRobot::of_scenario(s, index)));
        if m.step < *at {
            // A step before the cached one (a restarted controller): from step 0 again.
            *at = 0;
            *vmr = plant::VirtualRobot::of_scenario(s, index);
        }
        let n = m.step - *at;
        if n > MAX_STEPPED {
            // Eq. (1) over the whole gap at once: a plan far ahead (a recorder started late, or a
            // step number off the wire) costs one step, not a loop as long as its number.
            vmr.pose = plant::unicycle_step(vmr.pose, vmr.v, vmr.w, n as f64 * ts);
            *at = m.step;
        }
        while *at < m.step {
            vmr.step(ts);
            *at += 1;
        }
        Some(ros2::face::predicted_poses(vmr.clone(), ts, &m.phi_hat))
    }
}

/// The colour of a body in contact.
const CONTACT_RED: Rgba = [230, 30, 30, 255];

/// A closed polyline of the disc of radius `r` around `c`.
fn disc(c: [f64; 2], r: f64) -> Vec<[f32; 2]> {
    (0..=24)
        .map(|k| {
            let a = k as f64 * std::f64::consts::TAU / 24.0;
            p2(c[0] + r * a.cos(), c[1] + r * a.sin())
        })
        .collect()
}

/// A path of at most `shape.points` and the points added to it.
#[derive(Debug, Clone, Default)]
struct Trail {
    points: Vec<[f32; 2]>,
    added: usize,
}

impl Trail {
    /// Adds `p`; the path to show when it is due (the first point, then every
    /// `shape.every`th).
    fn push(&mut self, p: [f32; 2], shape: PathShape) -> Option<Vec<[f32; 2]>> {
        if self.points.len() >= shape.points {
            self.points.drain(..shape.points.div_ceil(4));
        }
        self.points.push(p);
        self.added += 1;
        (self.added - 1)
            .is_multiple_of(shape.every)
            .then(|| self.points.clone())
    }
}

fn p2(x: f64, y: f64) -> [f32; 2] {
    [x as f32, y as f32]
}

fn e(path: String, shape: Shape) -> Entry {
    Entry { path, shape }
}

fn scalar(path: String, v: f64) -> Entry {
    e(path, Shape::Scalar(v))
}

fn text(id: RobotId, level: Level, t: String) -> Entry {
    e(format!("events/{}", id.0), Shape::Text { level, text: t })
}

impl Mapper {
    /// `scenario` (from the recording's metadata or the command line) adds what messages do
    /// not carry: the formation edges and E_f, the input limits, the simulated disturbance f_d.
    pub fn new(scenario: Option<Scenario>) -> Mapper {
        Mapper {
            scenario,
            ..Mapper::default()
        }
    }

    /// The same mapping without the trails and reference paths (for a view that draws them
    /// its own way: `scene`).
    pub fn without_paths(mut self) -> Mapper {
        self.no_paths = true;
        self
    }

    /// Trails and reference paths of another length and rate than [`TRAIL_POINTS`] and
    /// [`TRAIL_EVERY`] (at least one point, shown at least every point).
    pub fn with_paths(mut self, shape: PathShape) -> Mapper {
        self.path_shape = PathShape {
            points: shape.points.max(1),
            every: shape.every.max(1),
        };
        self
    }

    /// The floor's frame for the world view: the reference circle, and a box around it with a
    /// margin of 0.8 m (robots start within 0.4 m of their VMRs), so that the view opens on the
    /// whole arena. None without a scenario.
    pub fn arena(&self) -> Option<Vec<Vec<[f32; 2]>>> {
        let s = self.scenario.as_ref()?;
        let interfaces::config::Reference::Circle { centre, radius, .. } = &s.reference;
        let (cx, cy, r) = (centre[0].get(), centre[1].get(), radius.get());
        let circle: Vec<[f32; 2]> = (0..=180)
            .map(|k| {
                let a = std::f64::consts::TAU * f64::from(k) / 180.0;
                p2(cx + r * a.cos(), cy + r * a.sin())
            })
            .collect();
        let m = r + 0.8;
        let frame = vec![
            p2(cx - m, cy - m),
            p2(cx + m, cy - m),
            p2(cx + m, cy + m),
            p2(cx - m, cy + m),
            p2(cx - m, cy - m),
        ];
        Some(vec![circle, frame])
    }

    /// Static entries: names and colours of the time series. Logged once, before anything else.
    pub fn statics(&self) -> Vec<Entry> {
        let mut out = vec![e(
            "plots/formation/E_f".into(),
            Shape::SeriesStyle {
                name: "E_f".into(),
                // Light: the viewer's background is dark.
                color: [235, 235, 235, 255],
            },
        )];
        let Some(s) = &self.scenario else {
            return out;
        };
        for r in &s.robots {
            let id = r.id.0;
            let c = robot_color(r.id);
            let mut style = |path: String, name: &str, color: Rgba| {
                out.push(e(
                    path,
                    Shape::SeriesStyle {
                        name: format!("{name} {id}"),
                        color,
                    },
                ))
            };
            for q in ["x_e", "y_e", "theta_e", "theta_e_hat"] {
                style(format!("plots/error/{id}/{q}"), q, c);
            }
            style(format!("plots/disturbance/{id}/f_d"), "f_d", c);
            style(format!("plots/disturbance/{id}/f_hat"), "f_hat", GREY);
            for q in ["v_a", "w_a"] {
                style(format!("plots/input/{id}/{q}"), q, c);
            }
            for q in ["v_max", "v_min", "w_max", "w_min"] {
                style(format!("plots/input/{id}/{q}"), q, GREY);
            }
            for q in ["solve_time_ms", "nash_rounds", "fallbacks", "saturated"] {
                style(format!("plots/solver/{id}/{q}"), q, c);
            }
        }
        out
    }

    fn time(&mut self, stamp: u64) -> f64 {
        let t0 = *self.t0.get_or_insert(stamp);
        stamp.saturating_sub(t0) as f64 * 1e-9
    }

    /// Maps one message received on `stream` of `robot`. Payloads that do not decode as their
    /// stream's type map to one warning event (nothing is dropped silently).
    pub fn ingest(&mut self, robot: RobotId, stream: Stream, payload: &[u8]) -> Option<Frame> {
        let bad = |what: &str, err: String| Frame {
            entries: vec![text(
                robot,
                Level::Warn,
                format!("undecodable {what} message: {err}"),
            )],
            ..Frame::default()
        };
        macro_rules! decode {
            ($t:ty, $what:expr) => {
                match codec::decode::<$t>(payload) {
                    Ok(m) => m,
                    Err(err) => return Some(bad($what, err.to_string())),
                }
            };
        }
        let frame = match stream {
            Stream::Pose => Some(self.pose(decode!(Pose, "pose"))),
            Stream::Truth => Some(self.truth(decode!(Pose, "truth"))),
            Stream::Cmd => Some(self.command(decode!(Command, "cmd"))),
            Stream::State => Some(self.state(decode!(ControllerState, "state"))),
            Stream::Trace => Some(self.trace(decode!(StepTrace, "trace"))),
            Stream::Event => Some(self.event(decode!(BridgeEvent, "event"))),
            Stream::ControllerEvent => {
                Some(self.controller_event(decode!(ControllerEvent, "controller event")))
            }
            Stream::Odom => Some(self.odom(decode!(Odom, "odom"))),
            Stream::Fault => Some(self.fault(decode!(FaultEvent, "fault event"))),
            Stream::CameraEvent => Some(self.camera_event(decode!(CameraEvent, "camera event"))),
            // Plans are exchanged between neighbours; their content is in the trace and the
            // state. Telemetry has no shapes yet. A frame of poses repeats the poses.
            Stream::Heartbeat => Some(self.heartbeat(decode!(Heartbeat, "heartbeat"))),
            Stream::StateChange => Some(self.state_change(decode!(StateChange, "state change"))),
            // The final plan of a step (the one the robot acts on), placed through the
            // scenario's virtual robots.
            Stream::Plan if self.scenario.is_some() => {
                let m = decode!(Plan, "plan");
                m.done.then(|| self.plan(m))
            }
            Stream::Plan | Stream::Status | Stream::Poses => None,
        };
        if matches!(
            stream,
            Stream::Pose | Stream::Cmd | Stream::State | Stream::Trace
        ) {
            if let Some(k) = frame.as_ref().and_then(|f| f.step) {
                // The newest that arrived, not the largest: a restarted controller counts
                // from 0 again.
                self.newest_step = Some(k);
            }
        }
        frame
    }

    /// The `step` of a base's true pose, frame `frame` stamped `stamp`: on the stepped clock
    /// (its stamp is `Stamp::of_step(frame, Ts)` of the scenario) the base steps with the
    /// formation, and the frame is the step; on the real-time clock it samples at its own rate
    /// (the simulated base at its pacer's), and the sample goes with the newest formation step.
    fn base_step(&self, frame: u64, stamp: Stamp) -> Option<u64> {
        let stepped = self
            .scenario
            .as_ref()
            .is_some_and(|s| Stamp::of_step(frame, s.sampling_period.get()) == stamp);
        if stepped {
            Some(frame)
        } else {
            self.newest_step
        }
    }

    /// A peer's liveliness token went away.
    pub fn peer_lost(&mut self, robot: RobotId, who: &str, stamp: u64) -> Frame {
        Frame {
            step: None,
            time: self.time(stamp),
            entries: vec![text(robot, Level::Error, format!("lost peer {who}"))],
        }
    }

    fn pose(&mut self, p: Pose) -> Frame {
        let id = p.robot;
        let time = self.time(p.header.stamp.0);
        let c = robot_color(id);
        let at = p2(p.x, p.y);
        let trail = if self.no_paths {
            None
        } else {
            self.trails.entry(id).or_default().push(at, self.path_shape)
        };
        let mut entries = vec![
            e(
                format!("world/robots/{}", id.0),
                Shape::Points {
                    positions: vec![at],
                    radius: 0.06,
                    color: c,
                    label: Some(format!("robot {}", id.0)),
                },
            ),
            e(
                format!("world/robots/{}/heading", id.0),
                Shape::Arrows {
                    origins: vec![at],
                    vectors: vec![p2(0.25 * p.theta.cos(), 0.25 * p.theta.sin())],
                    color: c,
                },
            ),
        ];
        if let Some(strip) = trail {
            entries.push(e(
                format!("world/robots/{}/trail", id.0),
                Shape::Lines {
                    strips: vec![strip],
                    colors: vec![c],
                    radius: 0.01,
                },
            ));
        }
        self.poses.insert(id, (p.frame, [p.x, p.y, p.theta]));
        // The body, red while it overlaps another robot's at the same frame (the figure of
        // interfaces::body: centre distance below two radii).
        let r = self
            .scenario
            .as_ref()
            .map_or(interfaces::config::TURTLEBOT2_RADIUS, |s| {
                s.robot_body.radius.get()
            });
        let touching: Vec<(RobotId, f64)> = self
            .poses
            .iter()
            .filter(|(j, (f, _))| **j != id && *f == p.frame)
            .map(|(j, (_, q))| {
                (
                    *j,
                    interfaces::body::separation([p.x, p.y], [q[0], q[1]], r),
                )
            })
            .filter(|(_, sep)| *sep < 0.0)
            .collect();
        let in_contact = !touching.is_empty();
        entries.push(e(
            format!("world/robots/{}/body", id.0),
            Shape::Lines {
                strips: vec![disc([p.x, p.y], r)],
                colors: vec![if in_contact { CONTACT_RED } else { c }],
                radius: if in_contact { 0.02 } else { 0.008 },
            },
        ));
        // The other body of each contact turns red too (its pose of this frame came first).
        for (j, _) in &touching {
            if let Some((_, q)) = self.poses.get(j) {
                entries.push(e(
                    format!("world/robots/{}/body", j.0),
                    Shape::Lines {
                        strips: vec![disc([q[0], q[1]], r)],
                        colors: vec![CONTACT_RED],
                        radius: 0.02,
                    },
                ));
            }
        }
        if in_contact && self.touching.insert(id) {
            let names: Vec<String> = touching
                .iter()
                .map(|(j, sep)| format!("robot {j} ({:.3} m)", -sep))
                .collect();
            entries.push(text(
                id,
                Level::Warn,
                format!(
                    "frame {}: body in contact: overlaps {}",
                    p.frame,
                    names.join(", ")
                ),
            ));
        } else if !in_contact {
            self.touching.remove(&id);
        }
        entries.extend(self.formation(p.frame));
        Frame {
            step: Some(p.frame),
            time,
            entries,
        }
    }

    /// A final plan: the poses it predicts (`PlanPoses`), as a line.
    fn plan(&mut self, m: Plan) -> Frame {
        let time = self.time(m.header.stamp.0);
        let poses = match &self.scenario {
            Some(s) => self.plans.of(s, &m).unwrap_or_default(),
            None => Vec::new(),
        };
        let c = robot_color(m.robot);
        Frame {
            step: Some(m.step),
            time,
            entries: vec![e(
                format!("world/plans/{}", m.robot.0),
                Shape::Lines {
                    strips: vec![poses.iter().map(|q| p2(q[0], q[1])).collect()],
                    colors: vec![[c[0], c[1], c[2], 200]],
                    radius: 0.012,
                },
            )],
        }
    }

    /// Formation edges and E_f of Section IV-B, once every robot of the scenario has a pose of
    /// step `k`.
    fn formation(&mut self, k: u64) -> Vec<Entry> {
        let Some(s) = &self.scenario else {
            return Vec::new();
        };
        if self.last_ef_step == Some(k)
            || !s
                .robots
                .iter()
                .all(|r| self.poses.get(&r.id).is_some_and(|(f, _)| *f == k))
        {
            return Vec::new();
        }
        self.last_ef_step = Some(k);
        let (mut strips, mut colors) = (Vec::new(), Vec::new());
        for edge in &s.fleet.edges {
            let (a, b) = (self.poses[&edge.i].1, self.poses[&edge.j].1);
            let err = wrap(a[2] - b[2] - edge.theta_r.get()).abs();
            strips.push(vec![p2(a[0], a[1]), p2(b[0], b[1])]);
            colors.push(error_color(err, FORMATION_RED_AT));
        }
        let e_f = formation_error(s, |id| self.poses.get(&id).map(|(_, p)| p[2]));
        vec![
            e(
                "world/formation".into(),
                Shape::Lines {
                    strips,
                    colors,
                    radius: 0.015,
                },
            ),
            scalar("plots/formation/E_f".into(), e_f),
        ]
    }

    fn truth(&mut self, p: Pose) -> Frame {
        Frame {
            step: self.base_step(p.frame, p.header.stamp),
            time: self.time(p.header.stamp.0),
            entries: vec![e(
                format!("world/truth/{}", p.robot.0),
                Shape::Points {
                    positions: vec![p2(p.x, p.y)],
                    radius: 0.03,
                    color: GREY,
                    label: None,
                },
            )],
        }
    }

    fn command(&mut self, c: Command) -> Frame {
        let id = c.robot.0;
        let mut entries = vec![
            scalar(format!("plots/input/{id}/v_a"), c.v),
            scalar(format!("plots/input/{id}/w_a"), c.w),
        ];
        if let Some(s) = &self.scenario {
            let (v, w) = (s.limits.v_max.get(), s.limits.w_max.get());
            entries.extend([
                scalar(format!("plots/input/{id}/v_max"), v),
                scalar(format!("plots/input/{id}/v_min"), -v),
                scalar(format!("plots/input/{id}/w_max"), w),
                scalar(format!("plots/input/{id}/w_min"), -w),
            ]);
        }
        Frame {
            step: Some(c.step),
            time: self.time(c.header.stamp.0),
            entries,
        }
    }

    fn state(&mut self, st: ControllerState) -> Frame {
        let id = st.robot;
        let n = id.0;
        let mut entries = vec![
            scalar(format!("plots/error/{n}/x_e"), st.phi_e[0]),
            scalar(format!("plots/error/{n}/y_e"), st.phi_e[1]),
            scalar(format!("plots/error/{n}/theta_e"), st.phi_e[2]),
            scalar(format!("plots/error/{n}/theta_e_hat"), st.phi_hat[2]),
            scalar(format!("plots/disturbance/{n}/f_hat"), st.f_hat),
            scalar(
                format!("plots/solver/{n}/solve_time_ms"),
                st.solve_time * 1e3,
            ),
            scalar(
                format!("plots/solver/{n}/nash_rounds"),
                f64::from(st.nash_rounds),
            ),
            scalar(format!("plots/solver/{n}/fallbacks"), st.fallbacks as f64),
            // 1 where the actuator limits cut the command of step 7.
            scalar(
                format!("plots/solver/{n}/saturated"),
                f64::from(u8::from(st.saturated)),
            ),
        ];
        if let Some(s) = &self.scenario {
            if let Some(r) = s.robots.iter().find(|r| r.id == id) {
                entries.push(scalar(
                    format!("plots/disturbance/{n}/f_d"),
                    r.disturbance.at(st.step),
                ));
            }
        }
        if matches!(
            st.solver_status,
            SolveStatus::Infeasible | SolveStatus::NumericalError | SolveStatus::Unbounded
        ) {
            entries.push(text(
                id,
                Level::Warn,
                format!("step {}: IDMPC solve {:?}", st.step, st.solver_status),
            ));
        }
        if st.mode == ControlMode::Fallback {
            entries.push(text(
                id,
                Level::Warn,
                format!(
                    "step {}: fallback control (fallbacks so far: {})",
                    st.step, st.fallbacks
                ),
            ));
        }
        Frame {
            step: Some(st.step),
            time: self.time(st.header.stamp.0),
            entries,
        }
    }

    fn trace(&mut self, t: StepTrace) -> Frame {
        let id = t.robot;
        let time = self.time(t.stamp.0);
        let at = p2(t.reference[0], t.reference[1]);
        let path = if self.no_paths {
            None
        } else {
            self.paths.entry(id).or_default().push(at, self.path_shape)
        };
        let c = robot_color(id);
        let faded = [c[0], c[1], c[2], 110];
        let mut entries = vec![e(
            format!("world/vmr/{}", id.0),
            Shape::Points {
                positions: vec![at],
                radius: 0.04,
                color: faded,
                label: Some(format!("VMR {}", id.0)),
            },
        )];
        if let Some(strip) = path {
            entries.push(e(
                format!("world/reference/{}", id.0),
                Shape::Lines {
                    strips: vec![strip],
                    colors: vec![faded],
                    radius: 0.005,
                },
            ));
        }
        Frame {
            step: Some(t.step),
            time,
            entries,
        }
    }

    fn event(&mut self, ev: BridgeEvent) -> Frame {
        let level = match ev.kind {
            BridgeEventKind::LinkUp | BridgeEventKind::Clamped => Level::Info,
            BridgeEventKind::LinkDown => Level::Error,
            _ => Level::Warn,
        };
        let kind = codec::variant_name(&ev.kind);
        Frame {
            step: None,
            time: self.time(ev.header.stamp.0),
            entries: vec![text(ev.robot, level, format!("{kind}: {}", ev.detail))],
        }
    }

    /// Component states over time: one series per component (MAV_STATE values: 1 boot,
    /// 3 standby, 4 active, 5 critical, 6 emergency, 7 poweroff).
    fn heartbeat(&mut self, hb: Heartbeat) -> Frame {
        let who = format!(
            "{}-{}",
            hb.header.sender.component.as_str(),
            hb.header.sender.system
        );
        Frame {
            step: None,
            time: self.time(hb.header.stamp.0),
            entries: vec![e(
                format!("plots/components/{who}"),
                Shape::Scalar(f64::from(hb.state.mav_state())),
            )],
        }
    }

    /// A failsafe or a command moved a component to another state: marked on the timeline.
    fn state_change(&mut self, c: StateChange) -> Frame {
        let level = match c.to {
            ComponentState::Critical | ComponentState::Emergency => Level::Error,
            _ => Level::Info,
        };
        Frame {
            step: None,
            time: self.time(c.header.stamp.0),
            entries: vec![text(
                RobotId(c.header.sender.system),
                level,
                format!(
                    "{} {:?} -> {:?}: {}",
                    c.header.sender.component.as_str(),
                    c.from,
                    c.to,
                    c.reason
                ),
            )],
        }
    }

    fn controller_event(&mut self, ev: ControllerEvent) -> Frame {
        let level = match ev.kind {
            ControllerEventKind::Started | ControllerEventKind::NeighbourBack => Level::Info,
            ControllerEventKind::NeighbourLost => Level::Error,
            _ => Level::Warn,
        };
        let kind = codec::variant_name(&ev.kind);
        Frame {
            step: Some(ev.step),
            time: self.time(ev.header.stamp.0),
            entries: vec![text(
                ev.robot,
                level,
                format!("controller {kind}: {}", ev.detail),
            )],
        }
    }

    fn camera_event(&mut self, ev: CameraEvent) -> Frame {
        let level = match ev.kind {
            CameraEventKind::Seen => Level::Info,
            _ => Level::Warn,
        };
        let kind = codec::variant_name(&ev.kind);
        Frame {
            step: Some(ev.frame),
            time: self.time(ev.header.stamp.0),
            entries: vec![text(
                ev.robot,
                level,
                format!("camera {kind}: {}", ev.detail),
            )],
        }
    }

    /// A camera's image (`<ns>/camera/<id>/image`) with the outlines and ids of its tags drawn
    /// over it in the image's pixels.
    pub fn camera_image(&mut self, camera: u16, payload: &[u8]) -> Frame {
        let bad = |err: String| Frame {
            entries: vec![e(
                format!("camera/{camera}/log"),
                Shape::Text {
                    level: Level::Warn,
                    text: format!("undecodable camera image: {err}"),
                },
            )],
            ..Frame::default()
        };
        let img = match codec::decode::<CameraImage>(payload) {
            Ok(m) => m,
            Err(err) => return bad(err.to_string()),
        };
        let bytes = match img.image_bytes() {
            Ok(b) => b,
            Err(err) => return bad(err),
        };
        let base = format!("camera/{camera}/image");
        let mut entries = vec![e(
            base.clone(),
            Shape::Image {
                bytes,
                media_type: "image/png",
            },
        )];
        let grey = [200, 200, 200, 255];
        let color = |t: &TagOutline| t.robot.map_or(grey, robot_color);
        // The outlines' pixel centres are at integers (OpenCV's convention); Rerun's first
        // pixel spans 0..1, its centre at 0.5.
        let px = |x: f64, y: f64| [(x + 0.5) as f32, (y + 0.5) as f32];
        entries.push(e(
            format!("{base}/outlines"),
            Shape::Lines {
                strips: img
                    .tags
                    .iter()
                    .map(|t| {
                        let mut s: Vec<[f32; 2]> =
                            t.corners.iter().map(|c| px(c[0], c[1])).collect();
                        s.push(s[0]);
                        s
                    })
                    .collect(),
                colors: img.tags.iter().map(color).collect(),
                radius: 1.0,
            },
        ));
        for t in &img.tags {
            let n = t.corners.len() as f64;
            let cx = t.corners.iter().map(|c| c[0]).sum::<f64>() / n;
            let cy = t.corners.iter().map(|c| c[1]).sum::<f64>() / n;
            entries.push(e(
                format!("{base}/tags/{}", t.id),
                Shape::Points {
                    positions: vec![px(cx, cy)],
                    radius: 1.5,
                    color: color(t),
                    label: Some(match t.robot {
                        Some(r) => format!("tag {} (robot {})", t.id, r.0),
                        None => format!("tag {}", t.id),
                    }),
                },
            ));
        }
        Frame {
            step: Some(img.frame),
            time: self.time(img.header.stamp.0),
            entries,
        }
    }

    /// An injected fault: a warning in the robot's log, at the step it acts on.
    fn fault(&mut self, ev: FaultEvent) -> Frame {
        let kind = codec::variant_name(&ev.kind);
        Frame {
            step: Some(ev.step),
            time: self.time(ev.header.stamp.0),
            entries: vec![text(
                ev.robot,
                Level::Warn,
                format!("fault {kind}: {}", ev.detail),
            )],
        }
    }

    fn odom(&mut self, o: Odom) -> Frame {
        Frame {
            // Odometry has no frame; it comes at the base's own rate (real-time clock only).
            step: self.newest_step,
            time: self.time(o.header.stamp.0),
            entries: vec![e(
                format!("world/odom/{}", o.robot.0),
                Shape::Points {
                    positions: vec![p2(o.x, o.y)],
                    radius: 0.02,
                    color: robot_color(o.robot),
                    label: None,
                },
            )],
        }
    }
}

/// E_f of Section IV-B from each robot's heading (`theta(id)`; an edge with a robot without
/// one counts nothing): each robot's sum of |theta_i - theta_j - theta^r_ij| over its edges,
/// then the root of the sum of squares over robots.
pub fn formation_error(s: &Scenario, theta: impl Fn(RobotId) -> Option<f64>) -> f64 {
    let mut sums: BTreeMap<RobotId, f64> = BTreeMap::new();
    for edge in &s.fleet.edges {
        let (Some(a), Some(b)) = (theta(edge.i), theta(edge.j)) else {
            continue;
        };
        let err = wrap(a - b - edge.theta_r.get()).abs();
        *sums.entry(edge.i).or_default() += err;
        *sums.entry(edge.j).or_default() += err;
    }
    sums.values().map(|x| x * x).sum::<f64>().sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use interfaces::{Component, Header, Sender, Stamp};

    #[test]
    fn each_body_is_drawn_and_turns_red_with_an_event_while_it_touches_another() {
        let pose = |robot: u16, frame: u64, x: f64| Pose {
            header: Header {
                stamp: Stamp(1_000_000_000 + frame),
                seq: frame,
                sender: Sender {
                    system: 0,
                    component: Component::CameraLocalizer,
                },
            },
            robot: RobotId(robot),
            frame,
            x,
            y: 0.0,
            theta: 0.0,
            quality: 1.0,
        };
        let body = |f: &Frame| {
            f.entries
                .iter()
                .find(|e| e.path.ends_with("/body"))
                .map(|e| match &e.shape {
                    Shape::Lines { strips, colors, .. } => (strips[0].clone(), colors[0]),
                    other => panic!("{other:?}"),
                })
                .unwrap()
        };
        let warns = |f: &Frame| {
            f.entries
                .iter()
                .filter(|e| {
                    matches!(
                        &e.shape,
                        Shape::Text {
                            level: Level::Warn,
                            ..
                        }
                    )
                })
                .count()
        };
        let mut m = Mapper::new(None);
        let a = m.pose(pose(1, 0, 0.0));
        let (strip, colour) = body(&a);
        // A TurtleBot 2's disc: every point 0.177 m from the centre.
        assert!(strip
            .iter()
            .all(|p| (f64::from(p[0]).hypot(f64::from(p[1])) - 0.177).abs() < 1e-6));
        assert_eq!(colour, robot_color(RobotId(1)));
        // Robot 2 at 0.30 m: the bodies (0.354 m across two radii) overlap.
        let b = m.pose(pose(2, 0, 0.30));
        assert_eq!((body(&b).1, warns(&b)), (CONTACT_RED, 1));
        // Robot 1's body, whose pose came first, is flagged with it.
        assert!(b.entries.iter().any(|e| e.path == "world/robots/1/body"
            && matches!(&e.shape, Shape::Lines { colors, .. } if colors[0] == CONTACT_RED)));
        // Still touching at the next frame: red, but one event per contact.
        m.pose(pose(1, 1, 0.0));
        let b = m.pose(pose(2, 1, 0.30));
        assert_eq!((body(&b).1, warns(&b)), (CONTACT_RED, 0));
        // Apart (0.40 m): the robot's own colour again.
        m.pose(pose(1, 2, 0.0));
        let b = m.pose(pose(2, 2, 0.40));
        assert_eq!((body(&b).1, warns(&b)), (robot_color(RobotId(2)), 0));
    }

    #[test]
    fn a_camera_image_maps_to_an_image_with_tag_outlines_and_ids() {
        let png = b"\x89PNG\r\n\x1a\nnot really".to_vec();
        let img = CameraImage {
            header: Header {
                stamp: Stamp(2_000_000_000),
                seq: 1,
                sender: Sender {
                    system: 0,
                    component: Component::CameraLocalizer,
                },
            },
            timestamp: Stamp(2_000_000_000).into(),
            frame_id: "camera/0".into(),
            format: "png".into(),
            data: CameraImage::encode_data(&png),
            frame: 40,
            width: 320,
            height: 240,
            downscale: 4,
            tags: vec![
                TagOutline {
                    id: 1,
                    robot: Some(RobotId(1)),
                    corners: [[10.0, 20.0], [30.0, 20.0], [30.0, 0.0], [10.0, 0.0]],
                },
                TagOutline {
                    id: 100,
                    robot: None,
                    corners: [[100.0, 100.0], [110.0, 100.0], [110.0, 90.0], [100.0, 90.0]],
                },
            ],
        };
        let mut m = Mapper::new(None);
        let f = m.camera_image(0, &codec::encode(&img).unwrap());
        assert_eq!(f.step, Some(40));
        assert_eq!(f.entries[0].path, "camera/0/image");
        assert!(
            matches!(&f.entries[0].shape, Shape::Image { bytes, media_type: "image/png" } if *bytes == png)
        );
        let Shape::Lines { strips, colors, .. } = &f.entries[1].shape else {
            panic!("{:?}", f.entries[1]);
        };
        assert_eq!(strips.len(), 2);
        assert_eq!(
            (strips[0].len(), strips[0][0], strips[0][4]),
            (5, [10.5, 20.5], [10.5, 20.5])
        );
        assert_eq!(colors[0], robot_color(RobotId(1)));
        let labels: Vec<(String, Option<String>, [f32; 2])> = f.entries[2..]
            .iter()
            .map(|e| match &e.shape {
                Shape::Points {
                    positions, label, ..
                } => (e.path.clone(), label.clone(), positions[0]),
                other => panic!("{other:?}"),
            })
            .collect();
        assert_eq!(
            labels,
            vec![
                (
                    "camera/0/image/tags/1".into(),
                    Some("tag 1 (robot 1)".into()),
                    [20.5, 10.5]
                ),
                (
                    "camera/0/image/tags/100".into(),
                    Some("tag 100".into()),
                    [105.5, 95.5]
                ),
            ]
        );
        // Foxglove reads `data` as binary only when the schema says base64.
        let schema = codec::schema_text::<CameraImage>();
        assert!(schema.contains(r#""contentEncoding":"base64""#), "{schema}");
        // A broken payload is one warning, not a panic.
        let f = m.camera_image(0, b"{not json");
        assert!(matches!(
            &f.entries[0].shape,
            Shape::Text {
                level: Level::Warn,
                ..
            }
        ));
    }

    fn scenario() -> Scenario {
        Scenario::from_file(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenarios/paper.toml"
        ))
        .unwrap()
    }

    fn pose(id: u16, k: u64, theta: f64) -> Vec<u8> {
        codec::encode(&Pose {
            header: Header {
                stamp: Stamp(5_000_000_000 + k * 50_000_000),
                seq: k,
                sender: Sender {
                    system: 0,
                    component: Component::CameraLocalizer,
                },
            },
            robot: RobotId(id),
            frame: k,
            x: f64::from(id),
            y: 0.0,
            theta,
            quality: 1.0,
        })
        .unwrap()
    }

    /// Robot 1's true pose of frame `frame` from its base, stamped `stamp`.
    fn truth(frame: u64, stamp: Stamp) -> Vec<u8> {
        codec::encode(&Pose {
            header: Header {
                stamp,
                seq: frame,
                sender: Sender {
                    system: 1,
                    component: Component::RobotBridge,
                },
            },
            robot: RobotId(1),
            frame,
            x: 1.0,
            y: 0.0,
            theta: 0.0,
            quality: 1.0,
        })
        .unwrap()
    }

    #[test]
    fn a_base_sample_goes_on_the_formation_step() {
        let mut m = Mapper::new(Some(scenario()));
        // Before any formation step, a real-time sample has no step.
        let at = |m: &mut Mapper, frame: u64, stamp: u64| {
            m.ingest(RobotId(1), Stream::Truth, &truth(frame, Stamp(stamp)))
                .unwrap()
                .step
        };
        assert_eq!(at(&mut m, 5, 1_700_000_000_000_000_000), None);
        m.ingest(RobotId(1), Stream::Pose, &pose(1, 40, 0.0))
            .unwrap();
        m.ingest(RobotId(2), Stream::Pose, &pose(2, 41, 0.0))
            .unwrap();
        // The simulated base in real time counts its frames at its own rate (3 per step):
        // its frame 123 goes with the newest step, not at step 123.
        assert_eq!(at(&mut m, 123, 1_700_000_000_050_000_000), Some(41));
        // On the stepped clock, frame k is stamped k Ts (50 ms here) and is step k.
        assert_eq!(at(&mut m, 7, 350_000_000), Some(7));
        // Odometry has no frame: with the newest step.
        let odom = codec::encode(&Odom {
            header: Header {
                stamp: Stamp(1_700_000_000_060_000_000),
                seq: 0,
                sender: Sender {
                    system: 1,
                    component: Component::RobotBridge,
                },
            },
            robot: RobotId(1),
            x: 0.0,
            y: 0.0,
            theta: 0.0,
            v: 0.0,
            w: 0.0,
            battery: 16.7,
            bumpers: 0,
            wheel_drops: 0,
            cliffs: 0,
        })
        .unwrap();
        let f = m.ingest(RobotId(1), Stream::Odom, &odom).unwrap();
        assert_eq!(f.step, Some(41));
    }

    fn find<'a>(f: &'a Frame, path: &str) -> Option<&'a Shape> {
        f.entries.iter().find(|e| e.path == path).map(|e| &e.shape)
    }

    #[test]
    fn formation_error_once_every_robot_has_a_pose_of_the_step() {
        let mut m = Mapper::new(Some(scenario()));
        let q = std::f64::consts::FRAC_PI_4;
        // Headings 3q, 2q, q, 0.1: edges 1-2 and 2-3 are exact, 3-4 is off by 0.1 rad.
        let thetas = [3.0 * q, 2.0 * q, q, 0.1];
        for (i, th) in thetas.iter().enumerate() {
            let f = m
                .ingest(
                    RobotId(i as u16 + 1),
                    Stream::Pose,
                    &pose(i as u16 + 1, 7, *th),
                )
                .unwrap();
            assert_eq!(f.step, Some(7));
            assert!(find(&f, &format!("world/robots/{}", i + 1)).is_some());
            let ef = find(&f, "plots/formation/E_f");
            if i < 3 {
                assert!(ef.is_none(), "E_f before robot 4's pose of step 7");
            } else {
                // Robot 3 and robot 4 each see 0.1: sqrt(0.1^2 + 0.1^2).
                let Some(Shape::Scalar(v)) = ef else {
                    panic!("{ef:?}")
                };
                assert!((v - (0.02f64).sqrt()).abs() < 1e-12, "{v}");
                let Some(Shape::Lines { strips, colors, .. }) = find(&f, "world/formation") else {
                    panic!()
                };
                assert_eq!(strips.len(), 3);
                assert_eq!(colors[0], error_color(0.0, FORMATION_RED_AT));
                assert_ne!(colors[2], colors[0]);
            }
        }
        // Time runs from the first stamp.
        let f = m
            .ingest(RobotId(1), Stream::Pose, &pose(1, 8, 0.0))
            .unwrap();
        assert!((f.time - 0.05).abs() < 1e-12);
        // The trail is shown with the first pose and then every TRAIL_EVERY poses, each time
        // whole.
        assert!(find(&f, "world/robots/1/trail").is_none());
        for k in 9..7 + TRAIL_EVERY as u64 {
            let f = m
                .ingest(RobotId(1), Stream::Pose, &pose(1, k, 0.0))
                .unwrap();
            assert!(find(&f, "world/robots/1/trail").is_none(), "pose {k}");
        }
        let f = m
            .ingest(
                RobotId(1),
                Stream::Pose,
                &pose(1, 7 + TRAIL_EVERY as u64, 0.0),
            )
            .unwrap();
        let Some(Shape::Lines { strips, .. }) = find(&f, "world/robots/1/trail") else {
            panic!()
        };
        assert_eq!(strips[0].len(), TRAIL_EVERY + 1);
    }

    #[test]
    fn a_path_of_another_shape_is_shown_at_its_rate_and_kept_to_its_length() {
        let mut m = Mapper::new(None).with_paths(PathShape {
            points: 8,
            every: 3,
        });
        // Pose k (from 0) is at x = k: what a showing holds is read off its points.
        let at_x = |k: u64| {
            let mut p: Pose = codec::decode(&pose(1, k, 0.0)).unwrap();
            p.x = k as f64;
            codec::encode(&p).unwrap()
        };
        let mut shown = Vec::new();
        for k in 0..20u64 {
            let f = m.ingest(RobotId(1), Stream::Pose, &at_x(k)).unwrap();
            if let Some(Shape::Lines { strips, .. }) = find(&f, "world/robots/1/trail") {
                let xs: Vec<f32> = strips[0].iter().map(|p| p[0]).collect();
                shown.push((k, xs));
            }
        }
        let at: Vec<u64> = shown.iter().map(|(k, _)| *k).collect();
        assert_eq!(at, [0, 3, 6, 9, 12, 15, 18]);
        // Full at 8 points, it drops the oldest 2 (a quarter) before it adds the next: pose 18
        // found 10 to 17 and kept 12 to 17.
        for (k, xs) in &shown {
            assert!(xs.len() <= 8, "pose {k}: {xs:?}");
            assert_eq!(*xs.last().unwrap(), *k as f32, "pose {k}");
            assert!(
                xs.windows(2).all(|w| w[1] == w[0] + 1.0),
                "pose {k}: {xs:?}"
            );
        }
        assert_eq!(shown[6].1, [12.0, 13.0, 14.0, 15.0, 16.0, 17.0, 18.0]);
        // Under four points a full path still drops one (a quarter rounded down would be
        // none, and the path would grow without end).
        let mut m = Mapper::new(None).with_paths(PathShape {
            points: 2,
            every: 1,
        });
        for k in 0..6u64 {
            let f = m.ingest(RobotId(1), Stream::Pose, &at_x(k)).unwrap();
            let Some(Shape::Lines { strips, .. }) = find(&f, "world/robots/1/trail") else {
                panic!("pose {k}: no trail")
            };
            let xs: Vec<f32> = strips[0].iter().map(|p| p[0]).collect();
            let want: Vec<f32> = (k.saturating_sub(1)..=k).map(|j| j as f32).collect();
            assert_eq!(xs, want, "pose {k}");
        }
    }

    #[test]
    fn limits_need_the_scenario_and_bad_payloads_become_warnings() {
        let cmd = codec::encode(&Command {
            header: Header {
                stamp: Stamp(0),
                seq: 1,
                sender: Sender {
                    system: 1,
                    component: Component::Controller,
                },
            },
            robot: RobotId(1),
            step: 3,
            v: 0.2,
            w: -0.1,
            valid_until: Stamp(1),
            session: 1,
        })
        .unwrap();
        let s = scenario();
        let w_max = s.limits.w_max.get();
        let with = Mapper::new(Some(s))
            .ingest(RobotId(1), Stream::Cmd, &cmd)
            .unwrap();
        assert_eq!(
            find(&with, "plots/input/1/w_min"),
            Some(&Shape::Scalar(-w_max))
        );
        let without = Mapper::new(None)
            .ingest(RobotId(1), Stream::Cmd, &cmd)
            .unwrap();
        assert_eq!(
            find(&without, "plots/input/1/v_a"),
            Some(&Shape::Scalar(0.2))
        );
        assert!(find(&without, "plots/input/1/v_max").is_none());
        let bad = Mapper::new(None)
            .ingest(RobotId(1), Stream::State, b"{\"not\": 1}")
            .unwrap();
        assert!(matches!(
            find(&bad, "events/1"),
            Some(Shape::Text { level: Level::Warn, text }) if text.contains("undecodable state")
        ));
        assert!(Mapper::new(None)
            .ingest(RobotId(1), Stream::Plan, b"{}")
            .is_none());
    }

    #[test]
    fn component_states_are_plotted_and_failsafes_marked() {
        use interfaces::telemetry::{ComponentState, Heartbeat, StateChange};
        let header = Header {
            stamp: Stamp(7_000_000_000),
            seq: 1,
            sender: Sender {
                system: 3,
                component: Component::Controller,
            },
        };
        let hb = codec::encode(&Heartbeat {
            header,
            state: ComponentState::Critical,
            reason: "no pose".into(),
            armed: false,
            uptime: 1.0,
            version: "0".into(),
            sent: None,
            latched_by: Vec::new(),
        })
        .unwrap();
        let mut m = Mapper::new(None);
        let f = m.ingest(RobotId(3), Stream::Heartbeat, &hb).unwrap();
        assert!(matches!(
            find(&f, "plots/components/controller-3"),
            Some(Shape::Scalar(v)) if *v == 5.0
        ));
        let c = codec::encode(&StateChange {
            header,
            from: ComponentState::Active,
            to: ComponentState::Critical,
            reason: "no pose for 4 frames".into(),
        })
        .unwrap();
        let f = m.ingest(RobotId(3), Stream::StateChange, &c).unwrap();
        assert!(matches!(
            find(&f, "events/3"),
            Some(Shape::Text { level: Level::Error, text }) if text.contains("Active -> Critical")
        ));
    }
}
