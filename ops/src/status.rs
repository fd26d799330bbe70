//! `fleet status`: the ground-station view in a terminal. Every component's heartbeat and status
//! (`<ns>/robot/*/telemetry/*`) and liveliness token, one row per component. A robot's controller
//! and bridge go together: when one of them is seen, the other is expected, so a killed one shows
//! as `missing` even in a snapshot taken after it died.

use interfaces::codec;
use interfaces::keys::{Keys, Stream};
use interfaces::telemetry::{ComponentState, Heartbeat, LinkStat, Status};
use interfaces::Component;
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::mpsc::Receiver;
use std::time::Instant;
use zenoh::Wait;

/// A heartbeat older than this makes a row red (three missed beats).
pub const STALE_SECONDS: f64 = 3.0;

/// One component as the view knows it.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub system: u16,
    pub component: String,
    /// The last heartbeat's state while it is fresh and the token is there; otherwise
    /// `missing` (expected, never heard), `no heartbeat` (token, no heartbeat yet), `silent`
    /// (token, heartbeat older than [`STALE_SECONDS`]), `gone` (token lost), or `poweroff` (token
    /// lost after a poweroff heartbeat).
    pub state: String,
    pub reason: String,
    pub armed: bool,
    /// Seconds since its last heartbeat (None: none received).
    pub heartbeat_age: Option<f64>,
    /// Its liveliness token is present.
    pub alive: bool,
    /// Red: no heartbeat for more than [`STALE_SECONDS`], or no token.
    pub stale: bool,
    pub uptime: Option<f64>,
    pub counters: BTreeMap<String, f64>,
    pub links: Vec<LinkStat>,
}

#[derive(Debug, Default)]
struct Known {
    beat: Option<(Instant, Heartbeat)>,
    status: Option<Status>,
    alive: bool,
}

/// What `fleet status` receives.
#[derive(Debug)]
pub enum Input {
    Beat(Heartbeat),
    Status(Status),
    Alive(u16, String, bool),
    /// A heartbeat or status whose body disagrees with its key, or that does not decode.
    Mismatched,
}

/// The view's state: fed with inputs, rendered as rows.
#[derive(Debug, Default)]
pub struct View {
    known: BTreeMap<(u16, String), Known>,
    /// Heartbeats and statuses not believed (their body disagrees with their key).
    pub mismatched: u64,
}

impl View {
    pub fn absorb(&mut self, i: Input, now: Instant) {
        match i {
            Input::Beat(h) => {
                let k = (
                    h.header.sender.system,
                    h.header.sender.component.as_str().to_owned(),
                );
                self.known.entry(k).or_default().beat = Some((now, h));
            }
            Input::Status(s) => {
                let k = (
                    s.header.sender.system,
                    s.header.sender.component.as_str().to_owned(),
                );
                self.known.entry(k).or_default().status = Some(s);
            }
            Input::Alive(system, comp, up) => {
                self.known.entry((system, comp)).or_default().alive = up;
            }
            Input::Mismatched => self.mismatched += 1,
        }
    }

    /// The rows at `now`, by system then component.
    pub fn rows(&self, now: Instant) -> Vec<Row> {
        let mut keys: Vec<(u16, String)> = self.known.keys().cloned().collect();
        // A robot's controller and bridge go together.
        for (system, comp) in self.known.keys() {
            let pair = match comp.as_str() {
                "controller" => "robot-bridge",
                "robot-bridge" => "controller",
                _ => continue,
            };
            if *system > 0 {
                keys.push((*system, pair.to_owned()));
            }
        }
        keys.sort();
        keys.dedup();
        keys.into_iter()
            .map(|k| {
                let empty = Known::default();
                let kn = self.known.get(&k).unwrap_or(&empty);
                let age = kn
                    .beat
                    .as_ref()
                    .map(|(t, _)| now.duration_since(*t).as_secs_f64());
                // A lost token is as bad as a silent heartbeat (and known at once).
                let stale = age.is_none_or(|a| a > STALE_SECONDS) || !kn.alive;
                let (state, reason, armed, uptime) = match &kn.beat {
                    Some((_, h)) if h.state == ComponentState::Poweroff && !kn.alive => (
                        "poweroff".to_owned(),
                        h.reason.clone(),
                        false,
                        Some(h.uptime),
                    ),
                    Some((_, h)) if !stale => (
                        state_name(h.state).to_owned(),
                        h.reason.clone(),
                        h.armed,
                        Some(h.uptime),
                    ),
                    Some((_, h)) => (
                        if kn.alive { "silent" } else { "gone" }.to_owned(),
                        format!("last heard as {}: {}", state_name(h.state), h.reason),
                        h.armed,
                        Some(h.uptime),
                    ),
                    None if kn.alive => (
                        "no heartbeat".to_owned(),
                        "token present, no heartbeat yet".to_owned(),
                        false,
                        None,
                    ),
                    None => (
                        "missing".to_owned(),
                        "never heard (its pair is up)".to_owned(),
                        false,
                        None,
                    ),
                };
                Row {
                    system: k.0,
                    component: k.1,
                    state,
                    reason,
                    armed,
                    heartbeat_age: age,
                    alive: kn.alive,
                    stale,
                    uptime,
                    counters: kn
                        .status
                        .as_ref()
                        .map(|s| s.counters.clone())
                        .unwrap_or_default(),
                    links: kn
                        .status
                        .as_ref()
                        .map(|s| s.links.clone())
                        .unwrap_or_default(),
                }
            })
            .collect()
    }
}

pub fn state_name(s: ComponentState) -> &'static str {
    s.as_str()
}

/// The counters a row shows, per component (all of them are in `--json`).
fn key_counters(component: &str) -> &'static [(&'static str, &'static str)] {
    match component {
        "controller" => &[
            ("steps", "steps"),
            ("solve_ms_p50", "p50 ms"),
            ("solve_ms_max", "max ms"),
            ("nash_rounds_mean", "rounds"),
            ("late_plans", "late"),
            ("pose_timeouts", "pose t/o"),
        ],
        "robot-bridge" => &[
            ("battery", "V"),
            ("commands_applied", "applied"),
            ("commands_refused", "refused"),
            ("watchdog_stops", "watchdog"),
        ],
        "camera-localizer" => &[
            ("frame_rate", "fps"),
            ("detections", "detections"),
            ("dropouts", "dropouts"),
        ],
        "recorder" => &[
            ("messages", "messages"),
            ("dropped", "dropped"),
            ("free_disk_mb", "free MiB"),
        ],
        "fleet" => &[("frame", "frame"), ("dead_components", "dead")],
        _ => &[],
    }
}

fn number(x: f64) -> String {
    if x.fract() == 0.0 && x.abs() < 1e12 {
        format!("{x:.0}")
    } else {
        format!("{x:.2}")
    }
}

/// The table, with ANSI red for stale rows when `color`.
pub fn render(rows: &[Row], color: bool) -> String {
    let mut out = format!(
        "{:>3} {:<16} {:<12} {:>6} {:<5} {:<44} {:<40} {}\n",
        "SYS", "COMPONENT", "STATE", "AGE s", "ARMED", "REASON", "COUNTERS", "LINK LOSS"
    );
    for r in rows {
        let counters: Vec<String> = key_counters(&r.component)
            .iter()
            .filter_map(|(k, label)| {
                r.counters
                    .get(*k)
                    .map(|v| format!("{label} {}", number(*v)))
            })
            .collect();
        // The links with a loss or a reorder (the recorder hears every stream of every sender).
        let mut links: Vec<String> = r
            .links
            .iter()
            .filter(|l| l.lost > 0 || l.reordered > 0)
            .map(|l| {
                format!(
                    "{}<-{}/{}: {} lost of {}{}",
                    l.stream,
                    l.system,
                    l.component,
                    l.lost,
                    l.received.saturating_add(l.lost),
                    if l.reordered > 0 {
                        format!(", {} reordered", l.reordered)
                    } else {
                        String::new()
                    }
                )
            })
            .collect();
        if links.is_empty() && !r.links.is_empty() {
            links.push(format!("none ({} links)", r.links.len()));
        }
        let mut reason = r.reason.clone();
        if reason.chars().count() > 44 {
            reason = reason.chars().take(43).collect::<String>() + "~";
        }
        let line = format!(
            "{:>3} {:<16} {:<12} {:>6} {:<5} {:<44} {:<40} {}",
            r.system,
            r.component,
            r.state,
            r.heartbeat_age.map_or("-".into(), |a| format!("{a:.1}")),
            if r.armed { "yes" } else { "no" },
            reason,
            counters.join(", "),
            links.join(", ")
        );
        if color && r.stale {
            out.push_str(&format!("\x1b[31m{line}\x1b[0m\n"));
        } else {
            out.push_str(&line);
            out.push('\n');
        }
    }
    out
}

/// The subscriptions behind the view's channel (dropping them ends it).
pub type Handles = Vec<Box<dyn std::any::Any>>;

/// Subscribes what the view needs; inputs arrive on the returned channel while the handles live.
pub fn subscribe(
    session: &zenoh::Session,
    keys: &Keys,
) -> Result<(Receiver<Input>, Handles), String> {
    let (tx, rx) = std::sync::mpsc::channel();
    let (t1, t2) = (tx.clone(), tx.clone());
    // A heartbeat or status counts only on its sender's own key (identity from the key).
    let (k1, k2) = (keys.clone(), keys.clone());
    let beats = session
        .declare_subscriber(keys.all_robots(Stream::Heartbeat))
        .callback(move |s| {
            let origin = k1.parse_origin(s.key_expr().as_str());
            let _ = t1.send(match codec::decode::<Heartbeat>(&s.payload().to_bytes()) {
                Ok(h) if origin.is_some_and(|o| o.agrees(h.header.sender, None)) => Input::Beat(h),
                _ => Input::Mismatched,
            });
        })
        .wait()
        .map_err(|e| e.to_string())?;
    let statuses = session
        .declare_subscriber(keys.all_robots(Stream::Status))
        .callback(move |s| {
            let origin = k2.parse_origin(s.key_expr().as_str());
            let _ = t2.send(match codec::decode::<Status>(&s.payload().to_bytes()) {
                Ok(st) if origin.is_some_and(|o| o.agrees(st.header.sender, None)) => {
                    Input::Status(st)
                }
                _ => Input::Mismatched,
            });
        })
        .wait()
        .map_err(|e| e.to_string())?;
    let k = keys.clone();
    let alive = session
        .liveliness()
        .declare_subscriber(keys.liveliness_all())
        .history(true)
        .callback(move |s| {
            if let Some((system, comp)) = k.parse_liveliness(s.key_expr().as_str()) {
                // Only the components' own tokens (not `fleet up`'s readiness keys).
                if Component::ALL.iter().any(|c| c.as_str() == comp) {
                    let up = s.kind() == zenoh::sample::SampleKind::Put;
                    let _ = tx.send(Input::Alive(system, comp.to_owned(), up));
                }
            }
        })
        .wait()
        .map_err(|e| e.to_string())?;
    Ok((
        rx,
        vec![Box::new(beats), Box::new(statuses), Box::new(alive)],
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use interfaces::Sender;
    use std::time::Duration;

    fn beat(system: u16, c: Component, state: ComponentState) -> Heartbeat {
        let sender = Sender {
            system,
            component: c,
        };
        Heartbeat {
            reason: "r".into(),
            uptime: 1.0,
            ..Heartbeat::new(sender, state)
        }
    }

    #[test]
    fn stale_rows_turn_red_and_a_lone_half_of_a_robot_shows_its_missing_pair() {
        let t0 = Instant::now();
        let mut v = View::default();
        v.absorb(
            Input::Beat(beat(2, Component::RobotBridge, ComponentState::Active)),
            t0,
        );
        v.absorb(Input::Alive(2, "robot-bridge".into(), true), t0);
        v.absorb(
            Input::Beat(beat(0, Component::CameraLocalizer, ComponentState::Active)),
            t0,
        );
        v.absorb(Input::Alive(0, "camera-localizer".into(), true), t0);
        let rows = v.rows(t0 + Duration::from_secs(1));
        let names: Vec<(u16, &str, &str)> = rows
            .iter()
            .map(|r| (r.system, r.component.as_str(), r.state.as_str()))
            .collect();
        assert_eq!(
            names,
            [
                (0, "camera-localizer", "active"),
                (2, "controller", "missing"),
                (2, "robot-bridge", "active")
            ]
        );
        assert!(rows[1].stale && !rows[2].stale);
        // The camera's token goes: gone and red at once, its fresh heartbeat notwithstanding.
        v.absorb(Input::Alive(0, "camera-localizer".into(), false), t0);
        let rows = v.rows(t0 + Duration::from_secs(1));
        assert_eq!((rows[0].state.as_str(), rows[0].stale), ("gone", true));
        // 3.5 s without a heartbeat: the bridge (token still there) is silent; all three red.
        let rows = v.rows(t0 + Duration::from_millis(3500));
        assert_eq!(rows[2].state.as_str(), "silent");
        let table = render(&rows, true);
        assert_eq!(table.matches("\x1b[31m").count(), 3, "{table}");
    }
}
