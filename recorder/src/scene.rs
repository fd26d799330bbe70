//! Foxglove's picture of a run: the world of the Rerun view (`visual::Mapper`'s entities under
//! `world/`) as `foxglove.SceneUpdate` on [`SCENE_TOPIC`], and its text events as `foxglove.Log`
//! on [`LOG_TOPIC`]. Pure: [`Scene::take`] turns one recorded message into the derived messages
//! (JSON, with the JSON Schemas of [`schema_of`]); the MCAP file and the Foxglove server both
//! write them, so a live view and a recording show the same.
//!
//! Named choices: a robot's trail and a virtual robot's reference path are left out (they grow
//! to thousands of points and every pose would resend them; Foxglove's 3D panel keeps its own
//! history of a pose topic); everything sits on the floor (z = 0) in frame `world`.

use crate::visual::{Entry, Frame, Level, Mapper, Rgba, Shape};
use interfaces::config::Scenario;
use interfaces::keys::Keys;
use interfaces::RobotId;
use schemars::JsonSchema;
use serde::Serialize;

/// The scene's topic (not a Zenoh key: a key cannot begin with `/`).
pub const SCENE_TOPIC: &str = "/foxglove/scene";
/// The text events' topic.
pub const LOG_TOPIC: &str = "/foxglove/log";

/// Whether a recorded topic is derived from others (a pose's `foxglove.PoseInFrame` twin, the
/// scene or the log): replaying or converting a file skips it, since it is made again from
/// what it came from.
pub fn is_derived(topic: &str) -> bool {
    topic.starts_with('/') || topic.ends_with("/foxglove")
}

/// (schema name, JSON Schema text) of a derived topic.
pub fn schema_of(topic: &str) -> Option<(String, String)> {
    match topic {
        SCENE_TOPIC => Some((
            "foxglove.SceneUpdate".into(),
            interfaces::codec::schema_text::<SceneUpdate>(),
        )),
        LOG_TOPIC => Some((
            "foxglove.Log".into(),
            interfaces::codec::schema_text::<Log>(),
        )),
        _ => None,
    }
}

/// One derived message.
#[derive(Debug, Clone, PartialEq)]
pub struct Derived {
    pub topic: &'static str,
    pub payload: Vec<u8>,
}

/// The mapping's state (the Rerun mapping's: bodies in contact, plans' virtual robots).
#[derive(Debug, Clone)]
pub struct Scene {
    mapper: Mapper,
    keys: Keys,
    /// The floor's outline (with a scenario), sent with the first update and then every
    /// [`ARENA_EVERY`] (Foxglove keeps no history for a client that joins late).
    arena: Option<Vec<Vec<[f32; 2]>>>,
    updates: u64,
}

/// Scene updates between two showings of the arena.
pub const ARENA_EVERY: u64 = 1000;

impl Scene {
    /// `scenario` adds what messages do not carry (formation edges, plans' poses, body radius).
    pub fn new(keys: Keys, scenario: Option<Scenario>) -> Scene {
        let mapper = Mapper::new(scenario).without_paths();
        let arena = mapper.arena();
        Scene {
            mapper,
            keys,
            arena,
            updates: 0,
        }
    }

    /// The derived messages of one message received on `key` at `t` (ns): a scene update when
    /// it moves something in the world, a log line per text event.
    pub fn take(&mut self, key: &str, payload: &[u8], t: u64) -> Vec<Derived> {
        let frame = if let Some(o) = self.keys.parse_origin(key) {
            // As in the Rerun view: a message only on its sender's own key.
            if o.disagrees(payload) {
                return Vec::new();
            }
            self.mapper.ingest(o.robot, o.stream, payload)
        } else if let Some((system, component)) = self.keys.parse_liveliness(key) {
            (payload == crate::sink::liveliness_payload(false)).then(|| {
                let who = format!("{component} of system {system}");
                self.mapper.peer_lost(RobotId(system), &who, t)
            })
        } else {
            None
        };
        let Some(frame) = frame else {
            return Vec::new();
        };
        let stamp = crate::sink::stamp_of(payload).unwrap_or(t);
        let mut out = derive(&frame, stamp);
        if out.first().is_some_and(|d| d.topic == SCENE_TOPIC) {
            if self.updates.is_multiple_of(ARENA_EVERY) {
                if let Some(strips) = &self.arena {
                    let lines = Shape::Lines {
                        strips: strips.clone(),
                        colors: vec![[150, 150, 150, 255]],
                        radius: 0.005,
                    };
                    let arena = Frame {
                        entries: vec![Entry {
                            path: "world/arena".into(),
                            shape: lines,
                        }],
                        ..Frame::default()
                    };
                    out.extend(derive(&arena, stamp));
                }
            }
            self.updates += 1;
        }
        out
    }
}

/// The scene update and log lines of one mapped frame stamped `stamp` (ns).
fn derive(frame: &Frame, stamp: u64) -> Vec<Derived> {
    let timestamp = Time::of(stamp);
    let mut out = Vec::new();
    let mut entities = Vec::new();
    for Entry { path, shape } in &frame.entries {
        if let Shape::Text { level, text } = shape {
            let log = Log {
                timestamp,
                level: match level {
                    Level::Info => 2,
                    Level::Warn => 3,
                    Level::Error => 4,
                },
                message: text.clone(),
                name: path.clone(),
                file: String::new(),
                line: 0,
            };
            out.push(Derived {
                topic: LOG_TOPIC,
                payload: to_json(&log),
            });
        } else if shown(path) {
            if let Some(entity) = entity(path, shape, timestamp) {
                entities.push(entity);
            }
        }
    }
    if !entities.is_empty() {
        let update = SceneUpdate {
            deletions: Vec::new(),
            entities,
        };
        out.insert(
            0,
            Derived {
                topic: SCENE_TOPIC,
                payload: to_json(&update),
            },
        );
    }
    out
}

/// The world's entities, but not the growing paths (see the module's choices).
fn shown(path: &str) -> bool {
    path.starts_with("world/") && !path.ends_with("/trail") && !path.starts_with("world/reference/")
}

fn to_json(v: &impl Serialize) -> Vec<u8> {
    // Finite by construction: the shapes come from messages the codec decoded (no NaN).
    serde_json::to_vec(v).unwrap_or_default()
}

/// One entity of the Rerun mapping as a Foxglove entity: points as spheres (and their labels
/// as text), arrows as arrows, line strips as line strips.
fn entity(path: &str, shape: &Shape, timestamp: Time) -> Option<SceneEntity> {
    let mut e = SceneEntity {
        timestamp,
        frame_id: "world".into(),
        id: path.to_owned(),
        lifetime: Time::default(),
        frame_locked: false,
        metadata: Vec::new(),
        arrows: Vec::new(),
        cubes: Vec::new(),
        spheres: Vec::new(),
        cylinders: Vec::new(),
        lines: Vec::new(),
        triangles: Vec::new(),
        texts: Vec::new(),
        models: Vec::new(),
    };
    match shape {
        Shape::Points {
            positions,
            radius,
            color,
            label,
        } => {
            for p in positions {
                let d = 2.0 * f64::from(*radius);
                e.spheres.push(Sphere {
                    pose: FoxPose::at(p, 0.0),
                    size: Vec3 { x: d, y: d, z: d },
                    color: Color::of(*color),
                });
                if let Some(text) = label {
                    e.texts.push(Text {
                        pose: FoxPose::at(&[p[0], p[1] + 1.5 * radius], 0.0),
                        billboard: true,
                        font_size: 14.0,
                        scale_invariant: true,
                        color: Color::of(*color),
                        text: text.clone(),
                    });
                }
            }
        }
        Shape::Arrows {
            origins,
            vectors,
            color,
        } => {
            for (o, v) in origins.iter().zip(vectors) {
                let len = f64::from(v[0]).hypot(f64::from(v[1]));
                let yaw = f64::from(v[1]).atan2(f64::from(v[0]));
                e.arrows.push(Arrow {
                    pose: FoxPose::at(o, yaw),
                    shaft_length: 0.75 * len,
                    shaft_diameter: 0.02,
                    head_length: 0.25 * len,
                    head_diameter: 0.05,
                    color: Color::of(*color),
                });
            }
        }
        Shape::Lines {
            strips,
            colors,
            radius,
        } => {
            for (i, strip) in strips.iter().enumerate() {
                let c = colors
                    .get(i)
                    .or(colors.first())
                    .copied()
                    .unwrap_or([255; 4]);
                e.lines.push(Line {
                    r#type: 0,
                    pose: FoxPose::at(&[0.0, 0.0], 0.0),
                    thickness: 2.0 * f64::from(*radius),
                    scale_invariant: false,
                    points: strip
                        .iter()
                        .map(|p| Vec3 {
                            x: f64::from(p[0]),
                            y: f64::from(p[1]),
                            z: 0.0,
                        })
                        .collect(),
                    color: Color::of(c),
                    colors: Vec::new(),
                    indices: Vec::new(),
                });
            }
        }
        _ => return None,
    }
    Some(e)
}

// The message types, with Foxglove's field names (foxglove/schemas, `foxglove.SceneUpdate`
// and `foxglove.Log`); every array is written, empty or not, as Foxglove reads them.

#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, JsonSchema)]
pub struct Time {
    pub sec: u64,
    pub nsec: u64,
}

impl Time {
    fn of(ns: u64) -> Time {
        Time {
            sec: ns / 1_000_000_000,
            nsec: ns % 1_000_000_000,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
pub struct Vec3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
pub struct FoxPose {
    pub position: Vec3,
    pub orientation: Quaternion,
}

impl FoxPose {
    /// On the floor at `p`, turned by `yaw` about z.
    fn at(p: &[f32; 2], yaw: f64) -> FoxPose {
        let (s, c) = (0.5 * yaw).sin_cos();
        FoxPose {
            position: Vec3 {
                x: f64::from(p[0]),
                y: f64::from(p[1]),
                z: 0.0,
            },
            orientation: Quaternion {
                x: 0.0,
                y: 0.0,
                z: s,
                w: c,
            },
        }
    }
}

/// RGBA in 0..=1.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
pub struct Color {
    pub r: f64,
    pub g: f64,
    pub b: f64,
    pub a: f64,
}

impl Color {
    fn of(c: Rgba) -> Color {
        let f = |x: u8| f64::from(x) / 255.0;
        Color {
            r: f(c[0]),
            g: f(c[1]),
            b: f(c[2]),
            a: f(c[3]),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct Arrow {
    pub pose: FoxPose,
    pub shaft_length: f64,
    pub shaft_diameter: f64,
    pub head_length: f64,
    pub head_diameter: f64,
    pub color: Color,
}

#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct Sphere {
    pub pose: FoxPose,
    pub size: Vec3,
    pub color: Color,
}

/// `foxglove.LinePrimitive`; `type` 0 is a line strip.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct Line {
    pub r#type: u8,
    pub pose: FoxPose,
    pub thickness: f64,
    pub scale_invariant: bool,
    pub points: Vec<Vec3>,
    pub color: Color,
    pub colors: Vec<Color>,
    pub indices: Vec<u32>,
}

#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct Text {
    pub pose: FoxPose,
    pub billboard: bool,
    pub font_size: f64,
    pub scale_invariant: bool,
    pub color: Color,
    pub text: String,
}

/// Kinds this scene never draws (cubes, cylinders, triangles, models, metadata): written as
/// empty arrays.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct Unused {}

#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct SceneEntity {
    pub timestamp: Time,
    pub frame_id: String,
    pub id: String,
    /// Zero: until replaced.
    pub lifetime: Time,
    pub frame_locked: bool,
    pub metadata: Vec<Unused>,
    pub arrows: Vec<Arrow>,
    pub cubes: Vec<Unused>,
    pub spheres: Vec<Sphere>,
    pub cylinders: Vec<Unused>,
    pub lines: Vec<Line>,
    pub triangles: Vec<Unused>,
    pub texts: Vec<Text>,
    pub models: Vec<Unused>,
}

#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct SceneUpdate {
    pub deletions: Vec<Unused>,
    pub entities: Vec<SceneEntity>,
}

/// `foxglove.Log`; `level` 2 info, 3 warning, 4 error.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct Log {
    pub timestamp: Time,
    pub level: u8,
    pub message: String,
    pub name: String,
    pub file: String,
    pub line: u32,
}

#[cfg(test)]
mod tests {
    use super::*;
    use interfaces::codec;
    use interfaces::keys::Stream;
    use interfaces::msg::{BridgeEvent, BridgeEventKind, Plan, Pose};
    use interfaces::{Component, Header, Sender, Stamp};

    fn scenario() -> Scenario {
        Scenario::from_file(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenarios/paper.toml"
        ))
        .unwrap()
    }

    fn header(stamp: u64, component: Component) -> Header {
        Header {
            stamp: Stamp(stamp),
            seq: 1,
            sender: Sender {
                // The camera speaks for the ground (system 0), the others for their robot.
                system: u16::from(component != Component::CameraLocalizer),
                component,
            },
        }
    }

    fn json(d: &Derived) -> serde_json::Value {
        serde_json::from_slice(&d.payload).unwrap()
    }

    #[test]
    fn a_pose_becomes_its_robots_entities_on_the_floor() {
        let keys = Keys::default();
        let mut scene = Scene::new(keys.clone(), Some(scenario()));
        let pose = Pose {
            header: header(2_500_000_000, Component::CameraLocalizer),
            robot: RobotId(1),
            frame: 1,
            x: 1.0,
            y: 2.0,
            theta: std::f64::consts::FRAC_PI_2,
            quality: 1.0,
        };
        let out = scene.take(
            &keys.robot(RobotId(1), Stream::Pose),
            &codec::encode(&pose).unwrap(),
            7,
        );
        // The robot's update, then the arena with the first update.
        assert_eq!(out.len(), 2);
        assert_eq!(out[0].topic, SCENE_TOPIC);
        let arena = json(&out[1]);
        assert_eq!(arena["entities"][0]["id"], "world/arena");
        let interfaces::config::Reference::Circle { centre, radius, .. } = &scenario().reference;
        let (cx, cy, rr) = (centre[0].get(), centre[1].get(), radius.get());
        let circle = arena["entities"][0]["lines"][0]["points"]
            .as_array()
            .unwrap();
        assert!(circle.len() > 90);
        for p in circle {
            let (x, y) = (p["x"].as_f64().unwrap(), p["y"].as_f64().unwrap());
            assert!(((x - cx).hypot(y - cy) - rr).abs() < 1e-4, "{p}");
        }
        let v = json(&out[0]);
        let entities = v["entities"].as_array().unwrap();
        let by_id = |id: &str| entities.iter().find(|e| e["id"] == id).unwrap();
        let robot = by_id("world/robots/1");
        assert_eq!(robot["frame_id"], "world");
        assert_eq!(robot["timestamp"]["sec"], 2);
        assert_eq!(robot["timestamp"]["nsec"], 500_000_000);
        assert_eq!(robot["spheres"][0]["pose"]["position"]["x"], 1.0);
        assert_eq!(robot["spheres"][0]["pose"]["position"]["y"], 2.0);
        assert_eq!(robot["texts"][0]["text"], "robot 1");
        // Heading pi/2: the arrow turned a quarter about z.
        let q = &by_id("world/robots/1/heading")["arrows"][0]["pose"]["orientation"];
        let half = std::f64::consts::FRAC_PI_4;
        assert!((q["z"].as_f64().unwrap() - half.sin()).abs() < 1e-6);
        assert!((q["w"].as_f64().unwrap() - half.cos()).abs() < 1e-6);
        // The body: a closed strip at the scenario's radius around the centre.
        let r = scenario().robot_body.radius.get();
        let pts = by_id("world/robots/1/body")["lines"][0]["points"]
            .as_array()
            .unwrap()
            .clone();
        assert!(pts.len() > 8);
        for p in &pts {
            let (x, y) = (p["x"].as_f64().unwrap(), p["y"].as_f64().unwrap());
            assert!(((x - 1.0).hypot(y - 2.0) - r).abs() < 1e-5, "{p}");
        }
        // The trail is left out; every array Foxglove reads is there.
        assert!(entities
            .iter()
            .all(|e| !e["id"].as_str().unwrap().ends_with("/trail")));
        for k in [
            "arrows",
            "cubes",
            "spheres",
            "cylinders",
            "lines",
            "triangles",
            "texts",
            "models",
            "metadata",
        ] {
            assert!(robot[k].is_array(), "{k}");
        }
        // The next update has no arena (it comes again after ARENA_EVERY updates).
        let next = scene.take(
            &keys.robot(RobotId(1), Stream::Pose),
            &codec::encode(&pose).unwrap(),
            8,
        );
        assert_eq!(next.len(), 1);
        // The message on another robot's key is not shown (as in the Rerun view).
        let other = scene.take(
            &keys.robot(RobotId(2), Stream::Pose),
            &codec::encode(&pose).unwrap(),
            7,
        );
        assert!(other.is_empty());
    }

    #[test]
    fn a_final_plan_is_drawn_where_the_virtual_robot_goes() {
        let s = scenario();
        let keys = Keys::default();
        let mut scene = Scene::new(keys.clone(), Some(s.clone()));
        let p_len = 8;
        let plan = |done| Plan {
            header: header(1_000_000_000, Component::Controller),
            robot: RobotId(1),
            step: 3,
            round: 1,
            y_e: [0.0; 3],
            y_hat: [0.0; 3],
            // No error: the plan's poses are the virtual robot's.
            phi_hat: vec![[0.0; 3]; p_len + 1],
            u_e: vec![[0.0; 2]; p_len],
            change: 0.0,
            done,
        };
        let key = keys.robot(RobotId(1), Stream::Plan);
        assert!(scene
            .take(&key, &codec::encode(&plan(false)).unwrap(), 1)
            .is_empty());
        let out = scene.take(&key, &codec::encode(&plan(true)).unwrap(), 1);
        let v = json(&out[0]);
        let e = &v["entities"][0];
        assert_eq!(e["id"], "world/plans/1");
        let pts = e["lines"][0]["points"].as_array().unwrap();
        assert_eq!(pts.len(), p_len + 1);
        // Closed form of eq. (1) with constant (v, w): an arc of radius v / w about c.
        let (vv, w) = s.reference.velocities();
        let ts = s.sampling_period.get();
        let [x0, y0, th0] = s.robots[0].vmr_start.map(|x| x.get());
        let rho = vv / w;
        let (cx, cy) = (x0 - rho * th0.sin(), y0 + rho * th0.cos());
        for (l, p) in pts.iter().enumerate() {
            let th = th0 + w * ts * (3 + l) as f64;
            let (x, y) = (cx + rho * th.sin(), cy - rho * th.cos());
            assert!((p["x"].as_f64().unwrap() - x).abs() < 1e-5, "l = {l}");
            assert!((p["y"].as_f64().unwrap() - y).abs() < 1e-5, "l = {l}");
        }
    }

    #[test]
    fn events_and_lost_peers_are_log_lines() {
        let keys = Keys::default();
        let mut scene = Scene::new(keys.clone(), None);
        let ev = BridgeEvent {
            header: header(3_000_000_000, Component::RobotBridge),
            robot: RobotId(1),
            kind: BridgeEventKind::LinkDown,
            detail: "serial port gone".into(),
        };
        let out = scene.take(
            &keys.robot(RobotId(1), Stream::Event),
            &codec::encode(&ev).unwrap(),
            1,
        );
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].topic, LOG_TOPIC);
        let v = json(&out[0]);
        assert_eq!(v["level"], 4);
        assert_eq!(v["name"], "events/1");
        assert!(
            v["message"].as_str().unwrap().contains("serial port gone"),
            "{v}"
        );
        assert_eq!(v["timestamp"]["sec"], 3);
        let lost = scene.take(
            &keys.liveliness(2, Component::Controller),
            crate::sink::liveliness_payload(false),
            4_000_000_000,
        );
        let v = json(&lost[0]);
        assert_eq!(v["level"], 4);
        assert!(v["message"].as_str().unwrap().contains("lost peer"), "{v}");
        assert!(scene
            .take(
                &keys.liveliness(2, Component::Controller),
                crate::sink::liveliness_payload(true),
                1
            )
            .is_empty());
    }

    #[test]
    fn derived_topics_are_told_apart_from_keys() {
        assert!(is_derived(SCENE_TOPIC) && is_derived(LOG_TOPIC));
        assert!(is_derived("adrfc/robot/1/pose/foxglove"));
        assert!(!is_derived("adrfc/robot/1/pose"));
        for t in [SCENE_TOPIC, LOG_TOPIC] {
            let (name, text) = schema_of(t).unwrap();
            assert!(name.starts_with("foxglove."));
            let v: serde_json::Value = serde_json::from_str(&text).unwrap();
            assert_eq!(v["type"], "object");
        }
    }
}
