//! `fleet sweep-faults`: the robustness table. The scenario's lockstep run with plan loss
//! crossed with plan delay, and with pose loss (camera dropout), per method; each case's
//! convergence step, steady peak, fallbacks, late plans and Nash rounds, and a figure.

use crate::metrics::{self, Metrics};
use crate::plot::{Figure, Line, Panel, PALETTE};
use crate::world::{self, RunError};
use controller::certified::Certified;
use interfaces::config::{FaultStream, LinkFault, Method, Scenario};
use interfaces::expr::Num;
use serde::Serialize;
use std::fmt::Write;

/// What a sweep runs.
#[derive(Debug, Clone)]
pub struct SweepPlan {
    pub methods: Vec<Method>,
    /// Plan loss probabilities.
    pub plan_loss: Vec<f64>,
    /// Plan delays in sampling periods.
    pub plan_delay: Vec<u32>,
    /// Pose loss probabilities (camera dropout).
    pub pose_loss: Vec<f64>,
    pub steps: u64,
}

impl SweepPlan {
    /// The table of docs/src/results/faults.md: plan loss 0/10/20/40 % x delay 0/1/2 Ts, pose loss 0/10/20/40 %,
    /// for ADRFC and CM4.
    pub fn standard(steps: u64) -> SweepPlan {
        SweepPlan {
            methods: vec![Method::Adrfc, Method::Cm4],
            plan_loss: vec![0.0, 0.1, 0.2, 0.4],
            plan_delay: vec![0, 1, 2],
            pose_loss: vec![0.0, 0.1, 0.2, 0.4],
            steps,
        }
    }

    /// The faulted scenarios in order: (method, case) pairs.
    pub fn cases(&self) -> Vec<(Method, Case)> {
        let mut v = Vec::new();
        for &m in &self.methods {
            for &d in &self.plan_delay {
                for &l in &self.plan_loss {
                    v.push((
                        m,
                        Case::Plan {
                            loss: l,
                            delay_ts: d,
                        },
                    ));
                }
            }
            for &l in &self.pose_loss {
                v.push((m, Case::Pose { loss: l }));
            }
        }
        v
    }
}

/// One faulted scenario.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "fault", rename_all = "snake_case")]
pub enum Case {
    /// Every plan link loses this fraction of messages and delays the rest by `delay_ts` Ts.
    Plan { loss: f64, delay_ts: u32 },
    /// The camera loses this fraction of each robot's poses.
    Pose { loss: f64 },
}

impl Case {
    fn rule(self, ts: f64) -> LinkFault {
        let (stream, loss, delay) = match self {
            Case::Plan { loss, delay_ts } => (FaultStream::Plan, loss, f64::from(delay_ts) * ts),
            Case::Pose { loss } => (FaultStream::Pose, loss, 0.0),
        };
        LinkFault {
            loss: Num(loss),
            delay: Num(delay),
            ..LinkFault::new(stream)
        }
    }

    /// The scenario with this case's link rule added to its own `[faults]`.
    pub fn apply(self, s: &Scenario) -> Scenario {
        let mut f = s.clone();
        f.faults.links.push(self.rule(s.sampling_period.get()));
        f
    }

    pub fn label(self) -> String {
        match self {
            Case::Plan { loss, delay_ts } => {
                format!("plan loss {:.0} %, delay {delay_ts} Ts", loss * 100.0)
            }
            Case::Pose { loss } => format!("pose loss {:.0} %", loss * 100.0),
        }
    }
}

/// One case's outcome.
#[derive(Debug, Clone, Serialize)]
pub struct CaseResult {
    pub method: String,
    pub case: Case,
    pub converged: bool,
    pub metrics: Metrics,
    /// Plans that were late (lost or delayed) when a round needed them, over robots and steps.
    pub late_plans: u64,
    /// Steps a robot did not run (its pose was lost).
    pub missed_steps: u64,
    /// E_f of every step (for the figure).
    pub e_f: Vec<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct SweepResults {
    pub scenario: String,
    pub seed: u64,
    pub steps: u64,
    pub rule: metrics::Rule,
    pub cases: Vec<CaseResult>,
}

/// Runs every case, on every core (each case's run on one thread; the results are in case
/// order and do not depend on the threads); `progress(done, n, result)` as cases finish.
pub fn run(
    s: &Scenario,
    d: &Certified,
    plan: &SweepPlan,
    mut progress: impl FnMut(usize, usize, &CaseResult),
) -> Result<SweepResults, RunError> {
    let rule = metrics::Rule::of(s);
    let cases = plan.cases();
    let threads = world::cores();
    let one = |&(m, case): &(Method, Case)| -> Result<CaseResult, RunError> {
        let faulted = case.apply(s);
        let series = world::run_method_on(&faulted, d, m, plan.steps, &mut world::NoWatch, 1)?;
        let metrics = metrics::compute(&series, rule);
        let late_plans = series
            .robots
            .iter()
            .flat_map(|r| r.late_plans.iter())
            .map(|&x| u64::from(x))
            .sum();
        let missed_steps = series
            .robots
            .iter()
            .flat_map(|r| r.stepped.iter())
            .filter(|x| !**x)
            .count() as u64;
        Ok(CaseResult {
            method: m.name().to_owned(),
            case,
            converged: metrics.convergence_step.is_some(),
            metrics,
            late_plans,
            missed_steps,
            e_f: series.e_f,
        })
    };
    let results = crate::study::parallel(&cases, threads, one, |done, n, r| {
        if let Ok(r) = r {
            progress(done, n, r);
        }
    });
    let out = results.into_iter().collect::<Result<Vec<_>, _>>()?;
    Ok(SweepResults {
        scenario: s.name.clone(),
        seed: s.faults.seed.unwrap_or(s.seed),
        steps: plan.steps,
        rule,
        cases: out,
    })
}

fn conv(r: &CaseResult) -> String {
    r.metrics
        .convergence_step
        .map_or("not converged".into(), |k| k.to_string())
}

fn steady(r: &CaseResult) -> String {
    if let Some(p) = r.metrics.steady_state_peak {
        format!("{p:.4}")
    } else {
        // No steady state to speak of: the largest E_f of the last quarter instead, marked.
        let n = r.e_f.len();
        let late = r.e_f[n - n / 4..].iter().copied().fold(0.0, f64::max);
        format!("({late:.4})")
    }
}

/// The smallest separation of two bodies in a case (a contact is negative).
fn sep(c: &CaseResult) -> String {
    c.metrics
        .min_separation
        .map_or("-".into(), |x| format!("{x:.3}"))
}

/// The tables as Markdown: per method, plan loss down, delay across; then pose loss.
pub fn table(r: &SweepResults) -> String {
    let mut o = String::new();
    let mut methods: Vec<&str> = Vec::new();
    for c in &r.cases {
        if !methods.contains(&c.method.as_str()) {
            methods.push(&c.method);
        }
    }
    let _ = writeln!(
        o,
        "Scenario `{}`, {} steps, fault seed {}. Each cell: convergence step / steady peak of E_f / \
         fallbacks / late plans / min separation of two bodies (m). Converged: E_f stays below {} from that step to the end, and at \
         least {} steps remain; a run that does not shows `not converged` and, in brackets, the \
         largest E_f of its last quarter.\n",
        r.scenario, r.steps, r.seed, r.rule.threshold, r.rule.hold
    );
    for m in &methods {
        let plan: Vec<&CaseResult> = r
            .cases
            .iter()
            .filter(|c| c.method == *m && matches!(c.case, Case::Plan { .. }))
            .collect();
        let mut delays: Vec<u32> = Vec::new();
        let mut losses: Vec<f64> = Vec::new();
        for c in &plan {
            if let Case::Plan { loss, delay_ts } = c.case {
                if !delays.contains(&delay_ts) {
                    delays.push(delay_ts);
                }
                if !losses.contains(&loss) {
                    losses.push(loss);
                }
            }
        }
        if !plan.is_empty() {
            let _ = writeln!(o, "**{m}, plan loss x plan delay**\n");
            let head: Vec<String> = delays.iter().map(|d| format!("delay {d} Ts")).collect();
            let _ = writeln!(o, "| plan loss | {} |", head.join(" | "));
            let _ = writeln!(o, "|---|{}", "---|".repeat(delays.len()));
            for &l in &losses {
                let cells: Vec<String> = delays
                    .iter()
                    .map(|&d| {
                        plan.iter()
                            .find(|c| {
                                c.case
                                    == Case::Plan {
                                        loss: l,
                                        delay_ts: d,
                                    }
                            })
                            .map_or("-".into(), |c| {
                                format!(
                                    "{} / {} / {} / {} / {}",
                                    conv(c),
                                    steady(c),
                                    c.metrics.fallbacks,
                                    c.late_plans,
                                    sep(c)
                                )
                            })
                    })
                    .collect();
                let _ = writeln!(o, "| {:.0} % | {} |", l * 100.0, cells.join(" | "));
            }
            let _ = writeln!(o);
        }
        let pose: Vec<&CaseResult> = r
            .cases
            .iter()
            .filter(|c| c.method == *m && matches!(c.case, Case::Pose { .. }))
            .collect();
        if !pose.is_empty() {
            let _ = writeln!(o, "**{m}, camera dropout (pose loss)**\n");
            let _ = writeln!(
                o,
                "| pose loss | convergence | steady peak | fallbacks | missed steps | late plans | min separation (m) |"
            );
            let _ = writeln!(o, "|---|---|---|---|---|---|---|");
            for c in pose {
                if let Case::Pose { loss } = c.case {
                    let _ = writeln!(
                        o,
                        "| {:.0} % | {} | {} | {} | {} | {} | {} |",
                        loss * 100.0,
                        conv(c),
                        steady(c),
                        c.metrics.fallbacks,
                        c.missed_steps,
                        c.late_plans,
                        sep(c)
                    );
                }
            }
            let _ = writeln!(o);
        }
    }
    o
}

/// The figure: E_f over time for each plan case (one panel per method and delay) and for the
/// pose cases (one panel per method).
pub fn figure(r: &SweepResults) -> String {
    let mut panels: Vec<Panel> = Vec::new();
    let mut keys: Vec<(String, Option<u32>)> = Vec::new();
    for c in &r.cases {
        let key = match c.case {
            Case::Plan { delay_ts, .. } => (c.method.clone(), Some(delay_ts)),
            Case::Pose { .. } => (c.method.clone(), None),
        };
        if !keys.contains(&key) {
            keys.push(key);
        }
    }
    for (m, delay) in keys {
        let lines: Vec<Line> = r
            .cases
            .iter()
            .filter(|c| {
                c.method == m
                    && match (c.case, delay) {
                        (Case::Plan { delay_ts, .. }, Some(d)) => delay_ts == d,
                        (Case::Pose { .. }, None) => true,
                        _ => false,
                    }
            })
            .enumerate()
            .map(|(i, c)| {
                let loss = match c.case {
                    Case::Plan { loss, .. } | Case::Pose { loss } => loss,
                };
                Line::steps(
                    format!(
                        "{:.0} %{}",
                        loss * 100.0,
                        if c.converged { "" } else { " (no)" }
                    ),
                    &c.e_f,
                    PALETTE[i % PALETTE.len()],
                )
            })
            .collect();
        panels.push(Panel {
            title: match delay {
                Some(d) => format!("{m}: plan loss, delay {d} Ts"),
                None => format!("{m}: pose loss"),
            },
            xlabel: "step k".into(),
            ylabel: "E_f (rad)".into(),
            lines,
            equal_aspect: false,
            log_y: false,
        });
    }
    Figure {
        title: format!(
            "Robustness of `{}`: E_f under plan loss and delay, and pose loss ((no): not converged)",
            r.scenario
        ),
        panels,
        columns: 4,
    }
    .to_svg()
}
