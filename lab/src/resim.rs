//! Re-simulation of a recording: the recorded inputs of every controller step ([`StepTrace`])
//! are fed to fresh controllers and their outputs compared, value for value, with the recorded
//! ones.
//!
//! Named choice: the re-simulation is open loop. The recorded inputs (stamp, y_e, the
//! neighbours' plans of each round) are replayed whatever the new outputs are, so with changed
//! parameters ("what if") it shows how this robot's controller would have answered the same
//! situation, not how the whole formation would have moved.

use controller::certified::Certified;
use controller::online::node::RobotController;
use interfaces::config::{Method, Scenario};
use interfaces::msg::{StepTrace, TraceRound};
use serde::Serialize;
use serde_json::Value;
use std::collections::BTreeMap;

#[derive(Debug, thiserror::Error)]
pub enum ResimError {
    #[error("robot {robot} is recorded but not in the scenario")]
    UnknownRobot { robot: u16 },
    #[error("building the controller of robot {robot}: {source}")]
    Build {
        robot: u16,
        #[source]
        source: controller::online::mpc::MpcError,
    },
    #[error("the recording holds no step traces (topic `<ns>/robot/<id>/trace`)")]
    NoTraces,
}

/// The first place where a re-simulated output differs from the recorded one.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Difference {
    pub robot: u16,
    pub step: u64,
    /// Path of the field inside the step trace, e.g. `rounds[1].plan.u_e[0][1]` or `v`.
    pub field: String,
    pub recorded: String,
    pub resimulated: String,
}

/// Per-robot outcome.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobotReport {
    pub robot: u16,
    pub steps: u64,
    /// Steps whose outputs differ anywhere.
    pub differing_steps: u64,
    pub first: Option<Difference>,
    pub max_abs_dv: f64,
    pub max_abs_dw: f64,
    /// Why the comparison of this robot stopped early (a missing step), if it did.
    pub stopped: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    pub method: String,
    pub robots: Vec<RobotReport>,
}

impl Report {
    /// The earliest difference over all robots (by step, then robot id).
    pub fn first(&self) -> Option<&Difference> {
        self.robots
            .iter()
            .filter_map(|r| r.first.as_ref())
            .min_by_key(|d| (d.step, d.robot))
    }

    pub fn differing_steps(&self) -> u64 {
        self.robots.iter().map(|r| r.differing_steps).sum()
    }
}

/// The report as a table: per robot the steps compared, how many differ, the largest
/// differences of v and w and the first difference; then the first of all.
pub fn text(r: &Report) -> String {
    use std::fmt::Write as _;
    let mut o = String::new();
    let _ = writeln!(
        o,
        "{:>6} {:>7} {:>9} {:>12} {:>12}  first difference",
        "robot", "steps", "differing", "max |dv|", "max |dw|"
    );
    for rr in &r.robots {
        let first = rr.first.as_ref().map_or("none".to_owned(), |d| {
            format!(
                "step {} field {}: recorded {} re-simulated {}",
                d.step, d.field, d.recorded, d.resimulated
            )
        });
        let _ = writeln!(
            o,
            "{:>6} {:>7} {:>9} {:>12.3e} {:>12.3e}  {first}",
            rr.robot, rr.steps, rr.differing_steps, rr.max_abs_dv, rr.max_abs_dw
        );
        if let Some(why) = &rr.stopped {
            let _ = writeln!(o, "       stopped: {why}");
        }
    }
    let _ = match r.first() {
        None => writeln!(o, "no differences"),
        Some(d) => writeln!(
            o,
            "first difference: robot {} step {} field {}",
            d.robot, d.step, d.field
        ),
    };
    o
}

/// Feeds one recorded step to `c` and returns the trace of what it answers (inputs copied from
/// the recording, outputs from `c`).
pub fn replay_step(c: &mut RobotController, t: &StepTrace) -> StepTrace {
    let warm_start = c.begin_step_led(t.step, t.stamp, t.y_e, t.lead, t.latency);
    let rounds = t
        .rounds
        .iter()
        .map(|r| {
            let out = c.nash_round(r.q, &r.neighbours);
            TraceRound {
                q: r.q,
                neighbours: r.neighbours.clone(),
                plan: out.plan,
                change: out.change,
            }
        })
        .collect();
    let done = c.final_plan();
    // The neighbours late at the step are an input of the recording (its network), counted
    // in the state as the run counted them.
    c.count_late_plans(t.late.len() as u64);
    // The solve time is a measurement of the recording run, not an output of the controller.
    // The filter as it ran: with the recorded frame, blind (stopped without a frame), or not.
    use interfaces::msg::SafetyAction;
    let blind = t.state.safety == SafetyAction::Stopped && t.around.is_empty();
    let out = if c.has_safety_filter() && blind {
        c.finish_step_blind(t.state.solve_time)
    } else if c.has_safety_filter() && t.state.safety != SafetyAction::Off {
        c.finish_step_among(t.state.solve_time, Some((t.pose, t.around.as_slice())))
    } else {
        c.finish_step_among(t.state.solve_time, None)
    };
    StepTrace {
        header: out.state.header,
        robot: t.robot,
        step: t.step,
        stamp: t.stamp,
        y_e: t.y_e,
        lead: t.lead,
        latency: t.latency,
        pose: t.pose,
        reference: t.reference,
        warm_start,
        rounds,
        done,
        late: t.late.clone(),
        v: out.v,
        w: out.w,
        u_e: out.u_e,
        state: out.state,
        around: out.safety.map(|f| f.around).unwrap_or_default(),
    }
}

/// The first leaf where two JSON values differ, depth first in field order.
pub fn first_difference(path: &str, a: &Value, b: &Value) -> Option<(String, String, String)> {
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            for (k, va) in x {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                match y.get(k) {
                    Some(vb) => {
                        if let Some(d) = first_difference(&p, va, vb) {
                            return Some(d);
                        }
                    }
                    None => return Some((p, va.to_string(), "(missing)".into())),
                }
            }
            y.keys()
                .find(|k| !x.contains_key(*k))
                .map(|k| (format!("{path}.{k}"), "(missing)".into(), y[k].to_string()))
        }
        (Value::Array(x), Value::Array(y)) => {
            for (i, (va, vb)) in x.iter().zip(y).enumerate() {
                if let Some(d) = first_difference(&format!("{path}[{i}]"), va, vb) {
                    return Some(d);
                }
            }
            (x.len() != y.len()).then(|| {
                (
                    format!("{path}.len()"),
                    x.len().to_string(),
                    y.len().to_string(),
                )
            })
        }
        _ => (a != b).then(|| (path.to_owned(), a.to_string(), b.to_string())),
    }
}

/// Re-simulates `traces` (any order, any robots) with controllers built from `s`, `d` and
/// `method`. Each robot's traces must start at step 0 and follow each other; a gap stops that
/// robot's comparison and is reported.
pub fn run(
    s: &Scenario,
    d: &Certified,
    method: Method,
    traces: &[StepTrace],
) -> Result<Report, ResimError> {
    if traces.is_empty() {
        return Err(ResimError::NoTraces);
    }
    let index = s.robot_index();
    let mut by_robot: BTreeMap<u16, Vec<&StepTrace>> = BTreeMap::new();
    for t in traces {
        by_robot.entry(t.robot.0).or_default().push(t);
    }
    let mut robots = Vec::new();
    for (id, mut ts) in by_robot {
        ts.sort_by_key(|t| t.step);
        let i = *index
            .get(&interfaces::RobotId(id))
            .ok_or(ResimError::UnknownRobot { robot: id })?;
        let mut c = RobotController::new(s, d, method, i)
            .map_err(|source| ResimError::Build { robot: id, source })?;
        let mut rep = RobotReport {
            robot: id,
            steps: 0,
            differing_steps: 0,
            first: None,
            max_abs_dv: 0.0,
            max_abs_dw: 0.0,
            stopped: None,
        };
        for (expected, t) in (0u64..).zip(ts) {
            if t.step != expected {
                rep.stopped = Some(format!(
                    "step {expected} is missing (next recorded: {}); a fresh controller cannot \
                     skip steps",
                    t.step
                ));
                break;
            }
            let again = replay_step(&mut c, t);
            rep.steps += 1;
            rep.max_abs_dv = rep.max_abs_dv.max((again.v - t.v).abs());
            rep.max_abs_dw = rep.max_abs_dw.max((again.w - t.w).abs());
            let (a, b) = (to_value(t), to_value(&again));
            if let Some((field, recorded, resimulated)) = first_difference("", &a, &b) {
                rep.differing_steps += 1;
                rep.first.get_or_insert(Difference {
                    robot: id,
                    step: t.step,
                    field,
                    recorded,
                    resimulated,
                });
            }
        }
        robots.push(rep);
    }
    Ok(Report {
        method: method.name().to_owned(),
        robots,
    })
}

/// The trace as compared: its own header's sequence number is the wire's (numbered per stream
/// by the service), not the controller's, so it is left out; everything the controller computed,
/// headers included, is compared.
fn to_value(t: &StepTrace) -> Value {
    let mut v = serde_json::to_value(t).unwrap_or(Value::Null);
    if let Some(seq) = v.pointer_mut("/header/seq") {
        *seq = Value::Null;
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn first_difference_names_the_leaf() {
        let a = json!({"v": 1.0, "rounds": [{"plan": {"u_e": [[0.0, 1.0]]}}]});
        let b = json!({"v": 1.0, "rounds": [{"plan": {"u_e": [[0.0, 1.5]]}}]});
        let d = first_difference("", &a, &b).unwrap();
        assert_eq!(d.0, "rounds[0].plan.u_e[0][1]");
        assert_eq!((d.1.as_str(), d.2.as_str()), ("1.0", "1.5"));
        assert_eq!(first_difference("", &a, &a), None);
        let c = json!({"v": 1.0, "rounds": []});
        assert_eq!(first_difference("", &a, &c).unwrap().0, "rounds.len()");
    }
}
