//! Table II of any recording, live or lockstep: the series are rebuilt from the step traces
//! (each robot's measured pose, reference, command, inputs and estimates of every step) and the
//! scenario, then scored by the same code as `fleet experiment`.

use crate::metrics::{self, Metrics};
use crate::world::{formation_error, RobotSeries, Series};
use controller::graph::Topology;
use interfaces::codec;
use interfaces::config::Scenario;
use interfaces::keys::{Keys, Stream};
use interfaces::msg::{FaultEvent, StepTrace};
use serde::Serialize;
use std::collections::BTreeMap;

/// What a recording holds of a run.
#[derive(Debug, Clone, Serialize)]
pub struct RunReport {
    pub metrics: Metrics,
    pub series: Series,
    /// Steps at which every robot has a trace: the series cover these, in order. A live run
    /// can miss a robot's first frames (or, in real time, frames it skipped).
    pub complete_steps: u64,
    /// The step of each entry of the series.
    pub steps: Vec<u64>,
    /// The convergence step as a step number (the metrics count entries of the series).
    pub convergence_at: Option<u64>,
    /// The step from which E_f stays below the threshold to the end, as a step number, whether
    /// or not the run is long enough for the convergence rule.
    pub below_from_at: Option<u64>,
    /// Per robot, the number of steps it has traces of.
    pub steps_per_robot: BTreeMap<u16, u64>,
    /// Traces that did not decode.
    pub undecodable: u64,
    /// Traces whose body names another robot or sender than their key (not used).
    pub mismatched: u64,
    /// Every injected fault recorded (`[faults]`), in recording order.
    pub faults: Vec<FaultEvent>,
}

impl RunReport {
    /// The faults as text: each scheduled fault at its step, and the message faults summed per
    /// robot, stream, sender and kind with the steps they span.
    pub fn faults_text(&self) -> String {
        use std::fmt::Write;
        let mut o = String::new();
        // (robot, stream, sender, kind) -> (count, first step, last step)
        type Key = (u16, String, Option<u16>, String);
        let mut sums: BTreeMap<Key, (u64, u64, u64)> = BTreeMap::new();
        for f in &self.faults {
            let kind = codec::variant_name(&f.kind);
            match &f.stream {
                None => {
                    let _ = writeln!(
                        o,
                        "  step {:>5}  robot {}  {kind}: {}",
                        f.step, f.robot, f.detail
                    );
                }
                Some(stream) => {
                    let e = sums
                        .entry((f.robot.0, stream.clone(), f.from.map(|r| r.0), kind))
                        .or_insert((0, f.step, f.step));
                    e.0 += u64::from(f.count);
                    e.1 = e.1.min(f.step);
                    e.2 = e.2.max(f.step);
                }
            }
        }
        for ((robot, stream, from, kind), (n, a, b)) in sums {
            let src = from.map_or(String::new(), |f| format!(" from robot {f}"));
            let _ = writeln!(
                o,
                "  steps {a}-{b}  robot {robot}  {n} {stream} message(s){src} {kind}"
            );
        }
        o
    }
}

/// Rebuilds the series of a run from its recorded messages `(topic, payload)` (any order).
/// The report of a recording read whole (its channels' keys taken from the recording).
pub fn of_recording(s: &Scenario, rec: &recorder::read::Recording) -> RunReport {
    let keys = recorder::convert::keys_of(rec);
    from_messages(
        s,
        &keys,
        rec.messages
            .iter()
            .map(|m| (m.topic.as_str(), m.data.as_slice())),
    )
}

pub fn from_messages<'a>(
    s: &Scenario,
    keys: &Keys,
    messages: impl IntoIterator<Item = (&'a str, &'a [u8])>,
) -> RunReport {
    let mut traces: BTreeMap<u16, BTreeMap<u64, StepTrace>> = BTreeMap::new();
    let mut undecodable = 0;
    let mut mismatched = 0;
    let mut faults = Vec::new();
    for (topic, data) in messages {
        if let Some((_, Stream::Fault)) = keys.parse_robot(topic) {
            if let Ok(f) = codec::decode::<FaultEvent>(data) {
                faults.push(f);
            }
        }
        if let Some(o) = keys
            .parse_origin(topic)
            .filter(|o| o.stream == Stream::Trace)
        {
            match codec::decode::<StepTrace>(data) {
                // Filed under the robot of its key, and only when its body agrees.
                Ok(t) if o.agrees(t.header.sender, Some(t.robot)) => {
                    traces.entry(o.robot.0).or_default().insert(t.step, t);
                }
                Ok(_) => mismatched += 1,
                Err(_) => undecodable += 1,
            }
        }
    }
    let ids: Vec<u16> = s.robots.iter().map(|r| r.id.0).collect();
    let steps: Vec<u64> = traces
        .get(&ids[0])
        .map(|t| {
            t.keys()
                .copied()
                .filter(|k| {
                    ids.iter()
                        .all(|id| traces.get(id).is_some_and(|t| t.contains_key(k)))
                })
                .collect()
        })
        .unwrap_or_default();
    let topology = Topology::from_scenario(s);
    let mut e_f = Vec::with_capacity(steps.len());
    let mut robots: Vec<RobotSeries> = ids
        .iter()
        .map(|&id| RobotSeries {
            id,
            ..RobotSeries::default()
        })
        .collect();
    for &k in &steps {
        let mut thetas = Vec::with_capacity(ids.len());
        for (n, id) in ids.iter().enumerate() {
            let t = &traces[id][&k];
            let st = &t.state;
            let rs = &mut robots[n];
            thetas.push(t.pose[2]);
            rs.x.push(t.pose[0]);
            rs.y.push(t.pose[1]);
            rs.theta.push(t.pose[2]);
            rs.x_ref.push(t.reference[0]);
            rs.y_ref.push(t.reference[1]);
            rs.theta_ref.push(t.reference[2]);
            rs.v.push(t.v);
            rs.w.push(t.w);
            rs.f_d.push(s.robots[n].disturbance.at(k));
            rs.push_step(t.u_e, st);
            // The time in the step's Nash rounds, as the controller measured it (recordings made
            // before `solve_time` meant that hold the whole step's compute time here).
            rs.step_ms.push(st.solve_time * 1e3);
            rs.late_plans.push(t.late.len() as u32);
            rs.stepped.push(true);
        }
        e_f.push(formation_error(&topology, &thetas));
    }
    let series = Series { e_f, robots };
    let metrics = metrics::compute(&series, metrics::Rule::of(s));
    RunReport {
        convergence_at: metrics.convergence_step.and_then(|i| steps.get(i).copied()),
        below_from_at: metrics.below_from.and_then(|i| steps.get(i).copied()),
        metrics,
        series,
        complete_steps: steps.len() as u64,
        steps,
        steps_per_robot: traces.iter().map(|(id, t)| (*id, t.len() as u64)).collect(),
        undecodable,
        mismatched,
        faults,
    }
}

/// What `fleet report` prints of a recording (`file` names it): Table II of the run, the span
/// of its steps and traces per robot, the traces not used, and the injected faults.
pub fn text(file: &str, s: &Scenario, method: &str, r: &RunReport) -> String {
    use std::fmt::Write as _;
    let results = crate::experiment::Results {
        scenario: s.name.clone(),
        steps: r.complete_steps,
        rule: metrics::Rule::of(s),
        methods: [(
            method.to_owned(),
            crate::experiment::MethodResult {
                metrics: r.metrics.clone(),
                series: r.series.clone(),
            },
        )]
        .into_iter()
        .collect(),
        order: vec![method.to_owned()],
    };
    let mut o = crate::experiment::table(&results);
    let per: Vec<String> = r
        .steps_per_robot
        .iter()
        .map(|(id, n)| format!("robot {id}: {n}"))
        .collect();
    let span = match (r.steps.first(), r.steps.last()) {
        (Some(a), Some(b)) if r.steps.len() as u64 != b - a + 1 || *a != 0 => format!(
            " between steps {a} and {b} (the convergence step counts from step {a}: step {})",
            r.convergence_at.map_or("-".into(), |k| k.to_string())
        ),
        _ => String::new(),
    };
    let _ = writeln!(
        o,
        "{file}: {} complete steps{span} (step traces per robot: {}){}",
        r.complete_steps,
        per.join(", "),
        if r.undecodable > 0 {
            format!(", {} undecodable traces", r.undecodable)
        } else {
            String::new()
        }
    );
    if r.mismatched > 0 {
        let _ = writeln!(
            o,
            "{} step trace(s) not used: their body names another robot or sender than their key",
            r.mismatched
        );
    }
    if !r.faults.is_empty() {
        let _ = writeln!(
            o,
            "injected faults ([faults] of the scenario):\n{}",
            r.faults_text().trim_end()
        );
    }
    o
}

/// A recorded run by the convergence rule.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Verdict {
    Converged,
    /// E_f below the threshold at the end of a run too short for the rule to decide (fewer
    /// than twice its hold): said, not a failure.
    NotJudged(String),
    NotConverged(String),
}

/// The run's verdict, with the sentence `fleet report` prints for it.
pub fn verdict(r: &RunReport) -> Verdict {
    let rule = r.metrics.rule;
    match (r.metrics.convergence_step, r.metrics.below_from) {
        (Some(_), _) if r.complete_steps > 0 => Verdict::Converged,
        (None, Some(_)) if r.complete_steps < 2 * u64::from(rule.hold) => {
            Verdict::NotJudged(format!(
            "convergence not judged: E_f stays below {} from step {} to the end of {} complete \
             steps, fewer than the {} the rule needs below it (experiment.convergence_hold); \
             run at least {} steps to judge",
            rule.threshold,
            r.below_from_at.unwrap_or(0),
            r.complete_steps,
            rule.hold,
            2 * u64::from(rule.hold)
        ))
        }
        _ => Verdict::NotConverged(format!(
            "the run did not converge: E_f does not stay below {} for the last {} of its {} \
             complete steps",
            rule.threshold, rule.hold, r.complete_steps
        )),
    }
}
