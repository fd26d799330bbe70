//! `fleet anatomy`: what each robot's controller did at every step of a lockstep run, read from
//! its step traces (the same messages a live run records): the mode and solver status, the
//! terminal level V(x) = x'P3x of phi_hat(k) and of the final plan's phi_hat(k+P|k) (E_tcs is
//! V <= 1), the plan's terminal cost x_P'P4x_P, the box constraints of U the plan holds active,
//! the planned first input against the applied one and against the speed the base was told
//! (after the actuator limits), and the disturbance estimate. Used to take the fallback apart
//! (docs/src/results/trap.md, "The fallback trap").

use crate::world::{RunError, Watch};
use controller::certified::Certified;
use controller::online::node::RobotController;
use interfaces::codec;
use interfaces::config::{Method, Scenario};
use interfaces::keys::Stream;
use interfaces::msg::{ControlMode, StepTrace};
use interfaces::RobotId;
use serde::Serialize;
use std::collections::BTreeMap;

/// One robot at one step.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub k: u64,
    pub robot: u16,
    pub mode: ControlMode,
    /// phi_hat(k)'P3 phi_hat(k).
    pub level_now: f64,
    /// phi_hat(k+P|k)'P3 phi_hat(k+P|k) of the final plan.
    pub level_plan: f64,
    /// phi_hat(k+P|k)'P4 phi_hat(k+P|k).
    pub terminal_cost: f64,
    /// Inputs of the final plan (out of P) at each bound of U: u_e1 at its minimum and
    /// maximum, u_e2 at its minimum and maximum.
    pub at_bounds: [u32; 4],
    /// The plan's first input, and the u_e applied (after the compensation and U).
    pub u_planned: [f64; 2],
    pub u_applied: [f64; 2],
    /// The speed u_applied asks for, v_v cos(theta_e_hat) - u_e1, and the one the base was
    /// given (after |v_a| <= v_max).
    pub v_asked: f64,
    pub v_given: f64,
    pub f_hat: f64,
    pub phi_e: [f64; 3],
    pub phi_hat: [f64; 3],
}

/// Per robot, over the run.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RobotSummary {
    pub robot: u16,
    pub fallback_steps: u64,
    pub mpc_steps: u64,
    pub terminal_steps: u64,
    /// The last step in the fallback (None: never).
    pub last_fallback: Option<u64>,
    /// Over the fallback steps: the median terminal level of the plan, the share whose first
    /// input holds u_e1 at its minimum, the share whose command the actuator limits cut, and
    /// the mean speed asked beyond the speed given.
    pub fallback_median_level_plan: Option<f64>,
    pub fallback_share_u1_min: Option<f64>,
    pub fallback_share_speed_cut: Option<f64>,
    pub fallback_mean_speed_shortfall: Option<f64>,
    /// The share of fallback steps whose applied u_e jumps from one bound of U to the opposite
    /// one since the step before, on either input: the relaxed problem's answer flipping
    /// between corners (a period-2 cycle).
    pub fallback_share_flips: Option<f64>,
}

fn quad(m: &faer::Mat<f64>, x: [f64; 3]) -> f64 {
    (0..3)
        .map(|i| (0..3).map(|j| x[i] * m[(i, j)] * x[j]).sum::<f64>())
        .sum()
}

/// The watch that turns step traces into rows.
struct Collect {
    p3: faer::Mat<f64>,
    p4: faer::Mat<f64>,
    u_min: [f64; 2],
    u_max: [f64; 2],
    v_v: f64,
    rows: Vec<Row>,
}

impl Watch for Collect {
    fn step(&mut self, _k: u64, _ctrls: &[RobotController]) {}
    fn wants_messages(&self) -> bool {
        true
    }
    fn message(&mut self, _robot: RobotId, stream: Stream, payload: &[u8], _time_ns: u64) {
        if stream != Stream::Trace {
            return;
        }
        let Ok(t) = codec::decode::<StepTrace>(payload) else {
            return;
        };
        let last = t.done.phi_hat.last().copied().unwrap_or([0.0; 3]);
        let tol = 1e-6;
        let mut at = [0u32; 4];
        for u in &t.done.u_e {
            at[0] += u32::from(u[0] <= self.u_min[0] + tol);
            at[1] += u32::from(u[0] >= self.u_max[0] - tol);
            at[2] += u32::from(u[1] <= self.u_min[1] + tol);
            at[3] += u32::from(u[1] >= self.u_max[1] - tol);
        }
        let phi_hat = t.state.phi_hat;
        self.rows.push(Row {
            k: t.step,
            robot: t.robot.0,
            mode: t.state.mode,
            level_now: quad(&self.p3, phi_hat),
            level_plan: quad(&self.p3, last),
            terminal_cost: quad(&self.p4, last),
            at_bounds: at,
            u_planned: t.done.u_e.first().copied().unwrap_or([0.0; 2]),
            u_applied: t.u_e,
            v_asked: self.v_v * phi_hat[2].cos() - t.u_e[0],
            v_given: t.v,
            f_hat: t.state.f_hat,
            phi_e: t.y_e,
            phi_hat,
        });
    }
}

/// A run taken apart.
#[derive(Debug, Clone, Serialize)]
pub struct Anatomy {
    pub method: String,
    pub rows: Vec<Row>,
    pub robots: Vec<RobotSummary>,
    /// The formation error E_f per step.
    pub e_f: Vec<f64>,
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

/// Runs `method` on `s` for `steps` steps in lockstep and takes it apart.
pub fn run(s: &Scenario, d: &Certified, method: Method, steps: u64) -> Result<Anatomy, RunError> {
    let designed = !matches!(method, Method::Cm1);
    let mut c = Collect {
        p3: if designed {
            d.p3.clone()
        } else {
            d.cm1_p3.clone()
        },
        p4: if designed {
            d.p4.clone()
        } else {
            d.cm1_p4.clone()
        },
        u_min: s.limits.u_e_min.map(|x| x.get()),
        u_max: s.limits.u_e_max.map(|x| x.get()),
        v_v: d.model.v_v,
        rows: Vec::new(),
    };
    let series = crate::world::run_method_with(s, d, method, steps, &mut c)?;
    let mut by_robot: BTreeMap<u16, Vec<&Row>> = BTreeMap::new();
    for r in &c.rows {
        by_robot.entry(r.robot).or_default().push(r);
    }
    let robots = by_robot
        .iter()
        .map(|(&robot, rows)| {
            let fb: Vec<&&Row> = rows
                .iter()
                .filter(|r| r.mode == ControlMode::Fallback)
                .collect();
            let n = fb.len() as f64;
            let share = |f: &dyn Fn(&Row) -> bool| {
                (!fb.is_empty()).then(|| fb.iter().filter(|r| f(r)).count() as f64 / n)
            };
            RobotSummary {
                robot,
                fallback_steps: fb.len() as u64,
                mpc_steps: rows.iter().filter(|r| r.mode == ControlMode::Mpc).count() as u64,
                terminal_steps: rows
                    .iter()
                    .filter(|r| r.mode == ControlMode::Terminal)
                    .count() as u64,
                last_fallback: fb.last().map(|r| r.k),
                fallback_median_level_plan: median(fb.iter().map(|r| r.level_plan).collect()),
                fallback_share_u1_min: share(&|r| {
                    r.at_bounds[0] > 0 && r.u_planned[0] <= c.u_min[0] + 1e-6
                }),
                fallback_share_speed_cut: share(&|r| (r.v_asked - r.v_given).abs() > 1e-9),
                fallback_mean_speed_shortfall: (!fb.is_empty())
                    .then(|| fb.iter().map(|r| r.v_asked - r.v_given).sum::<f64>() / n),
                fallback_share_flips: (!fb.is_empty()).then(|| {
                    let at = |u: f64, j: usize| -> i8 {
                        if u <= c.u_min[j] + 1e-6 {
                            -1
                        } else if u >= c.u_max[j] - 1e-6 {
                            1
                        } else {
                            0
                        }
                    };
                    let flips = rows
                        .windows(2)
                        .filter(|w| w[1].mode == ControlMode::Fallback)
                        .filter(|w| {
                            (0..2).any(|j| {
                                let (a, b) = (at(w[0].u_applied[j], j), at(w[1].u_applied[j], j));
                                a != 0 && b == -a
                            })
                        })
                        .count();
                    flips as f64 / n
                }),
            }
        })
        .collect();
    Ok(Anatomy {
        method: method.name().to_owned(),
        rows: c.rows,
        robots,
        e_f: series.e_f,
    })
}

/// The rows as CSV (one line per robot and step).
pub fn csv(a: &Anatomy) -> String {
    let mut o = String::from(
        "k,robot,mode,level_now,level_plan,terminal_cost,u1_at_min,u1_at_max,u2_at_min,u2_at_max,u1_planned,u2_planned,u1_applied,u2_applied,v_asked,v_given,f_hat,x_e,y_e,theta_e,x_hat,y_hat,theta_hat\n",
    );
    for r in &a.rows {
        let mode = codec::variant_name(&r.mode);
        o.push_str(&format!(
            "{},{},{mode},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.k,
            r.robot,
            r.level_now,
            r.level_plan,
            r.terminal_cost,
            r.at_bounds[0],
            r.at_bounds[1],
            r.at_bounds[2],
            r.at_bounds[3],
            r.u_planned[0],
            r.u_planned[1],
            r.u_applied[0],
            r.u_applied[1],
            r.v_asked,
            r.v_given,
            r.f_hat,
            r.phi_e[0],
            r.phi_e[1],
            r.phi_e[2],
            r.phi_hat[0],
            r.phi_hat[1],
            r.phi_hat[2]
        ));
    }
    o
}

/// The per-robot summary as a Markdown table.
pub fn summary_table(a: &Anatomy) -> String {
    let f = |x: Option<f64>, d: usize| x.map_or("-".to_owned(), |v| format!("{v:.d$}"));
    let mut o = format!(
        "{}: per robot, the steps in each mode and, over its fallback steps, the median terminal level of the plan (E_tcs: <= 1), the share whose first input holds u_e1 at its minimum, the share whose speed the actuator limit cut, the mean speed asked beyond the speed given, and the share whose input jumped from one bound of U to the opposite one since the step before\n\n| robot | fallback | mpc | terminal | last fallback | level of the plan | u_e1 at min | speed cut | shortfall (m/s) | corner flips |\n|---|---|---|---|---|---|---|---|---|---|\n",
        a.method
    );
    for r in &a.robots {
        o.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            r.robot,
            r.fallback_steps,
            r.mpc_steps,
            r.terminal_steps,
            r.last_fallback.map_or("-".to_owned(), |k| k.to_string()),
            f(r.fallback_median_level_plan, 2),
            f(r.fallback_share_u1_min, 3),
            f(r.fallback_share_speed_cut, 3),
            f(r.fallback_mean_speed_shortfall, 3),
            f(r.fallback_share_flips, 3),
        ));
    }
    o
}

/// Robots of runs side by side over the first `until` steps (one row each): terminal levels
/// (log scale) with the fallback steps marked, and the speed asked and given.
pub fn figure(cases: &[(&Anatomy, u16, &str)], until: u64, title: &str) -> String {
    use crate::plot::{Figure, Line, Panel, PALETTE};
    let mut panels = Vec::new();
    for (n, (a, robot, label)) in cases.iter().enumerate() {
        let rows: Vec<&Row> = a
            .rows
            .iter()
            .filter(|r| r.robot == *robot && r.k < until)
            .collect();
        let pts = |f: &dyn Fn(&Row) -> f64| -> Vec<(f64, f64)> {
            rows.iter().map(|r| (r.k as f64, f(r))).collect()
        };
        let fb: Vec<(f64, f64)> = rows
            .iter()
            .filter(|r| r.mode == ControlMode::Fallback)
            .map(|r| (r.k as f64, r.level_plan.max(1e-6)))
            .collect();
        panels.push(Panel {
            title: format!("{label}: robot {robot}, terminal level V = x'P3x"),
            xlabel: "step k".into(),
            ylabel: "V".into(),
            lines: vec![
                Line::new("V(phi_hat(k))", pts(&|r| r.level_now.max(1e-6)), PALETTE[0]),
                Line::new("V(phi_hat(k+P|k)), fallback", fb, PALETTE[3]).markers(),
                Line::new(
                    "E_tcs: V = 1",
                    vec![(0.0, 1.0), (until as f64, 1.0)],
                    "#888888",
                )
                .dashed(),
            ],
            equal_aspect: false,
            log_y: true,
        });
        panels.push(Panel {
            title: format!("{label}: robot {robot}, speed"),
            xlabel: "step k".into(),
            ylabel: "m/s".into(),
            lines: vec![
                Line::new("v_a asked", pts(&|r| r.v_asked), PALETTE[1 + n % 6]),
                Line::new("v_a given (|v| <= v_max)", pts(&|r| r.v_given), PALETTE[0]).dashed(),
            ],
            equal_aspect: false,
            log_y: false,
        });
    }
    Figure {
        title: title.to_owned(),
        panels,
        columns: 2,
    }
    .to_svg()
}
