//! The experiment of Section IV: every selected method on the same scenario, the Table II
//! comparison, `results.json` and the figures.

use crate::metrics::{self, Metrics};
use crate::plot::{Figure, Line, Panel, PALETTE};
use crate::world::{self, RunError, Series};
use controller::certified::Certified;
use interfaces::config::{Method, Scenario};
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write;

#[derive(Debug, Clone, Serialize)]
pub struct MethodResult {
    pub metrics: Metrics,
    pub series: Series,
}

#[derive(Debug, Clone, Serialize)]
pub struct Results {
    pub scenario: String,
    pub steps: u64,
    pub rule: metrics::Rule,
    pub methods: BTreeMap<String, MethodResult>,
    /// Method names in the order they ran.
    pub order: Vec<String>,
}

/// Where and what `run` records: `<dir>/<METHOD>.mcap`, and `.rrd` when `rrd`.
#[derive(Debug, Clone)]
pub struct RecordTo<'a> {
    pub dir: &'a std::path::Path,
    /// The scenario file's name and its text, and `design.json`, for the metadata.
    pub scenario_file: &'a str,
    pub scenario_text: &'a str,
    pub design_json: &'a str,
    pub rrd: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    #[error(transparent)]
    Run(#[from] RunError),
    #[error("recording {method}: {source}")]
    Record {
        method: String,
        #[source]
        source: crate::record::RecordError,
    },
}

/// Runs the methods in order; `progress(method, k)` after each step; recorded when `record`.
pub fn run(
    s: &Scenario,
    d: &Certified,
    methods: &[Method],
    steps: u64,
    mut progress: impl FnMut(Method, u64),
    record: Option<&RecordTo<'_>>,
) -> Result<Results, ExperimentError> {
    let rule = metrics::Rule::of(s);
    let mut out = BTreeMap::new();
    let mut order = Vec::new();
    for &m in methods {
        let series = match record {
            None => world::run_method(s, d, m, steps, |k, _| progress(m, k))?,
            Some(r) => {
                let rec_err = |source| ExperimentError::Record {
                    method: m.name().to_owned(),
                    source,
                };
                let meta = recorder::sink::metadata(
                    interfaces::keys::DEFAULT_NAMESPACE,
                    Some((r.scenario_file, r.scenario_text)),
                    Some(r.design_json),
                    Some(m.name()),
                );
                let mut rec =
                    crate::record::Recording::create(r.dir, m.name(), meta, s, r.rrd, |k| {
                        progress(m, k)
                    })
                    .map_err(rec_err)?;
                let series = world::run_method_with(s, d, m, steps, &mut rec)?;
                rec.finish().map_err(rec_err)?;
                series
            }
        };
        let metrics = metrics::compute(&series, rule);
        out.insert(m.name().to_owned(), MethodResult { metrics, series });
        order.push(m.name().to_owned());
    }
    Ok(Results {
        scenario: s.name.clone(),
        steps,
        rule,
        methods: out,
        order,
    })
}

/// A convergence step, or `not conv.`.
pub fn conv_text(v: Option<usize>) -> String {
    v.map_or("not conv.".into(), |x| x.to_string())
}

/// A value that exists only for a converged run (the steady peak), or `-`.
pub fn opt_text(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".into(), |x| format!("{x:.digits$}"))
}

/// The Table II comparison as text.
pub fn table(r: &Results) -> String {
    let mut o = String::new();
    let _ = writeln!(
        o,
        "{:<6} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>8} {:>8} {:>6} {:>6} {:>8} {:>7} {:>7}",
        "method",
        "conv.",
        "trans.",
        "steady",
        "rms pos",
        "rms head",
        "max e_f",
        "late e_f",
        "mean ms",
        "max ms",
        "nash",
        "fallb.",
        "min sep",
        "contact",
        "filter"
    );
    for name in &r.order {
        let m = &r.methods[name].metrics;
        let _ = writeln!(
            o,
            "{:<6} {:>9} {:>9.4} {:>9} {:>9.4} {:>9.4} {:>9.4} {:>9.4} {:>8.3} {:>8.3} {:>6.2} {:>6} {:>8} {:>7} {:>7}",
            name,
            conv_text(m.convergence_step),
            m.transient_peak,
            opt_text(m.steady_state_peak, 4),
            m.rms_position_error,
            m.rms_heading_error,
            m.max_disturbance_error,
            m.max_disturbance_error_last_quarter,
            m.mean_step_ms,
            m.max_step_ms,
            m.mean_nash_rounds,
            m.fallbacks,
            opt_text(m.min_separation, 3),
            m.contact_robot_steps,
            m.filter_adjusted + m.filter_stops
        );
    }
    let _ = writeln!(
        o,
        "conv.: the step from which E_f stays below {} to the end, with at least {} steps left (else\n\
         not conv.); trans./steady: max E_f before/after it; max e_f: max |f_d - f_hat|, late e_f:\n\
         the same over the last quarter; ms: per robot and step; min sep: the smallest distance\n\
         between two bodies (radius {} m; negative: overlap), contact: robot-steps in contact,\n\
         filter: robot-steps whose command the safety filter changed or stopped.",
        r.rule.threshold, r.rule.hold, r.rule.body_radius
    );
    o
}

/// Steps of the approach that Fig. 4 draws.
const APPROACH: usize = 250;

/// The steps at which Fig. 4 shows the formation: the start, two during the approach, the end
/// of the approach (or of a shorter run).
fn snapshot_steps(n: usize) -> Vec<usize> {
    if n == 0 {
        return Vec::new();
    }
    let mut k: Vec<usize> = [0, 60, 150, APPROACH.min(n - 1)]
        .into_iter()
        .filter(|&k| k < n)
        .collect();
    k.dedup();
    k
}

/// The figures of Section IV, as (file name, SVG text): of the main method (ADRFC, else the
/// first), and of every method where they compare.
pub fn figures(r: &Results, s: &Scenario) -> Vec<(String, String)> {
    let main = r.order.iter().find(|n| *n == "ADRFC").or(r.order.first());
    let Some(main) = main else {
        return Vec::new();
    };
    let robots = &r.methods[main].series.robots;
    let mut figs = vec![fig4(s, main, robots)];
    figs.extend(bodies_figure(r, s, main));
    figs.extend(per_robot_figures(s, main, robots));
    figs.extend(comparisons(r, robots));
    figs
}

/// A panel over the steps.
fn panel(title: String, ylabel: &str, lines: Vec<Line>) -> Panel {
    Panel {
        title,
        xlabel: "step k".into(),
        ylabel: ylabel.into(),
        lines,
        equal_aspect: false,
        log_y: false,
    }
}

/// Fig. 4: the approach (every robot goes round the same circle afterwards, so the whole run
/// would draw four paths on one circle): paths over the first APPROACH steps, the reference
/// circle once, where each robot started, and the formation (robots joined along the
/// topology's edges) at a few steps.
fn fig4(s: &Scenario, main: &str, robots: &[world::RobotSeries]) -> (String, String) {
    let window = |v: &[f64]| v.iter().take(APPROACH + 1).copied().collect::<Vec<f64>>();
    let mut lines = Vec::new();
    for (i, rb) in robots.iter().enumerate() {
        let c = PALETTE[i % PALETTE.len()];
        lines.push(Line::new(
            format!("MR{}", rb.id),
            window(&rb.x).into_iter().zip(window(&rb.y)).collect(),
            c,
        ));
    }
    if let Some(rb) = robots.first() {
        lines.push(
            Line::new(
                "reference circle",
                rb.x_ref
                    .iter()
                    .copied()
                    .zip(rb.y_ref.iter().copied())
                    .collect(),
                "#999999",
            )
            .dashed(),
        );
    }
    for (i, rb) in robots.iter().enumerate() {
        if let (Some(&x), Some(&y)) = (rb.x.first(), rb.y.first()) {
            let label = if i == 0 { "starts" } else { "" };
            lines.push(Line::new(label, vec![(x, y)], PALETTE[i % PALETTE.len()]).markers());
        }
    }
    let n_steps = robots.first().map_or(0, |rb| rb.x.len());
    let index: BTreeMap<_, usize> = robots.iter().enumerate().map(|(i, r)| (r.id, i)).collect();
    for (n, k) in snapshot_steps(n_steps).into_iter().enumerate() {
        let mut pts = Vec::new();
        for e in &s.fleet.edges {
            if let (Some(&a), Some(&b)) = (index.get(&e.i.0), index.get(&e.j.0)) {
                pts.push((robots[a].x[k], robots[a].y[k]));
                pts.push((robots[b].x[k], robots[b].y[k]));
                pts.push((f64::NAN, f64::NAN));
            }
        }
        let grey = ["#000000", "#444444", "#777777", "#aaaaaa"][n % 4];
        lines.push(Line::new(format!("formation, k = {k}"), pts, grey).faint());
    }
    (
        "fig4_trajectories.svg".into(),
        Figure {
            title: format!("Fig. 4: trajectories ({main})"),
            columns: 1,
            panels: vec![Panel {
                title: format!("the first {APPROACH} steps: robots, starts (circles), formations"),
                xlabel: "x (m)".into(),
                ylabel: "y (m)".into(),
                lines,
                equal_aspect: true,
                log_y: false,
            }],
        }
        .to_svg(),
    )
}

/// Figs. 5 to 7, a panel per robot of the main method: heading error, disturbance and
/// velocities, each with its estimate or limits.
fn per_robot_figures(
    s: &Scenario,
    main: &str,
    robots: &[world::RobotSeries],
) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let per_robot =
        |title: &str, ylabel: &str, f: &dyn Fn(&world::RobotSeries) -> Vec<Line>| Figure {
            title: format!("{title} ({main})"),
            columns: 2,
            panels: robots
                .iter()
                .map(|rb| panel(format!("robot {}", rb.id), ylabel, f(rb)))
                .collect(),
        };
    out.push((
        "fig5_heading_error.svg".into(),
        per_robot("Fig. 5: heading error and its estimate", "rad", &|rb| {
            vec![
                Line::steps("theta_e", &rb.theta_e, PALETTE[0]),
                Line::steps("estimate", &rb.theta_e_hat, PALETTE[1]).dashed(),
            ]
        })
        .to_svg(),
    ));
    out.push((
        "fig6_disturbance.svg".into(),
        per_robot("Fig. 6: disturbance and its estimate", "rad/s", &|rb| {
            vec![
                Line::steps("f_d", &rb.f_d, PALETTE[0]),
                Line::steps("f_hat", &rb.f_hat, PALETTE[1]).dashed(),
            ]
        })
        .to_svg(),
    ));
    let (vm, wm) = (s.limits.v_max.get(), s.limits.w_max.get());
    out.push((
        "fig7_velocities.svg".into(),
        per_robot("Fig. 7: velocities and limits", "m/s, rad/s", &|rb| {
            let n = rb.v.len();
            let flat = |v: f64| vec![(0.0, v), (n as f64, v)];
            vec![
                Line::steps("v_a", &rb.v, PALETTE[0]),
                Line::steps("w_a", &rb.w, PALETTE[1]),
                Line::new("v limits", flat(vm), PALETTE[0]).dashed(),
                Line::new("", flat(-vm), PALETTE[0]).dashed(),
                Line::new("w limits", flat(wm), PALETTE[1]).dashed(),
                Line::new("", flat(-wm), PALETTE[1]).dashed(),
            ]
        })
        .to_svg(),
    ));
    out
}

/// Figs. 8 to 11, every method: the formation error, the estimation errors, robot 1's heading
/// and the compute time.
fn comparisons(r: &Results, robots: &[world::RobotSeries]) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let all = |f: &dyn Fn(&MethodResult) -> &[f64]| -> Vec<Line> {
        r.order
            .iter()
            .enumerate()
            .map(|(i, n)| Line::steps(n.clone(), f(&r.methods[n]), PALETTE[i % PALETTE.len()]))
            .collect()
    };
    let threshold = |lines: &mut Vec<Line>| {
        let n = r
            .methods
            .values()
            .map(|m| m.series.e_f.len())
            .max()
            .unwrap_or(0);
        lines.push(
            Line::new(
                format!("threshold {}", r.rule.threshold),
                vec![(0.0, r.rule.threshold), (n as f64, r.rule.threshold)],
                "#000000",
            )
            .dashed(),
        );
    };
    // The legend says whether each run converged, so a figure never shows a run that did not
    // as if it had.
    let e_f_lines = || -> Vec<Line> {
        r.order
            .iter()
            .enumerate()
            .map(|(i, n)| {
                let m = &r.methods[n];
                let label = match m.metrics.convergence_step {
                    Some(c) => format!("{n} (conv. {c})"),
                    None => format!("{n} (not converged)"),
                };
                Line::steps(label, &m.series.e_f, PALETTE[i % PALETTE.len()])
            })
            .collect()
    };
    let mut linear = e_f_lines();
    threshold(&mut linear);
    let mut log = e_f_lines();
    threshold(&mut log);
    out.push((
        "fig8_formation_error.svg".into(),
        Figure {
            title: "Fig. 8: formation error E_f".into(),
            columns: 1,
            panels: vec![
                panel("all methods".into(), "E_f (rad)", linear),
                Panel {
                    log_y: true,
                    ..panel(
                        "all methods, logarithmic: the settled error".into(),
                        "E_f (rad)",
                        log,
                    )
                },
            ],
        }
        .to_svg(),
    ));
    // Fig. 9: estimation errors of every method's observer, per robot.
    let err_panels = (0..robots.len())
        .map(|i| {
            let lines = r
                .order
                .iter()
                .enumerate()
                .map(|(c, n)| {
                    let rb = &r.methods[n].series.robots[i];
                    let e: Vec<f64> = rb.f_d.iter().zip(&rb.f_hat).map(|(a, b)| a - b).collect();
                    Line::steps(n.clone(), &e, PALETTE[c % PALETTE.len()])
                })
                .collect();
            panel(
                format!("robot {}", robots[i].id),
                "f_d - f_hat (rad/s)",
                lines,
            )
        })
        .collect();
    out.push((
        "fig9_estimation_error.svg".into(),
        Figure {
            title: "Fig. 9: disturbance estimation error".into(),
            columns: 2,
            panels: err_panels,
        }
        .to_svg(),
    ));
    out.push((
        "fig10_theta_a1.svg".into(),
        Figure {
            title: "Fig. 10: heading of robot 1".into(),
            columns: 1,
            panels: vec![panel(
                "theta_a1, all methods".into(),
                "rad",
                all(&|m| m.series.robots.first().map_or(&[][..], |rb| &rb.theta)),
            )],
        }
        .to_svg(),
    ));
    let timing: Vec<Line> = r
        .order
        .iter()
        .enumerate()
        .filter(|(_, n)| *n == "ADRFC" || *n == "CM4")
        .map(|(i, n)| {
            let rbs = &r.methods[n].series.robots;
            let steps = rbs.first().map_or(0, |rb| rb.step_ms.len());
            let mean: Vec<f64> = (0..steps)
                .map(|k| rbs.iter().map(|rb| rb.step_ms[k]).sum::<f64>() / rbs.len() as f64)
                .collect();
            Line::steps(n.clone(), &mean, PALETTE[i % PALETTE.len()])
        })
        .collect();
    out.push((
        "fig11_iteration_time.svg".into(),
        Figure {
            title: "Fig. 11: compute time per robot and step".into(),
            columns: 1,
            panels: vec![panel(
                "ADRFC and CM4 (mean over robots)".into(),
                "ms",
                timing,
            )],
        }
        .to_svg(),
    ));
    out
}

/// Fig. 12 (the project's): bodies. Where the two closest robots were at their closest, each
/// robot's disc at that step over its path, and the smallest separation of any two bodies at
/// every step against the margin and contact (None with one robot).
fn bodies_figure(r: &Results, s: &Scenario, main: &str) -> Option<(String, String)> {
    let run = &r.methods[main].series;
    let robots = &run.robots;
    let n_steps = robots.first().map_or(0, |rb| rb.x.len());
    let radius = s.robot_body.radius.get();
    let metrics = &r.methods[main].metrics;
    let (k_min, _, _) = metrics.closest?;
    let disc = |x: f64, y: f64| -> Vec<(f64, f64)> {
        (0..=36)
            .map(|j| {
                let a = j as f64 * std::f64::consts::TAU / 36.0;
                (x + radius * a.cos(), y + radius * a.sin())
            })
            .collect()
    };
    let mut lines = Vec::new();
    let from = k_min.saturating_sub(APPROACH / 2);
    for (i, rb) in robots.iter().enumerate() {
        let c = PALETTE[i % PALETTE.len()];
        let to = (k_min + APPROACH / 2).min(rb.x.len());
        lines.push(Line::new(
            format!("MR{}", rb.id),
            (from..to).map(|k| (rb.x[k], rb.y[k])).collect(),
            c,
        ));
        lines.push(Line::new("", disc(rb.x[k_min], rb.y[k_min]), c));
    }
    let sep: Vec<f64> = (0..n_steps)
        .map(|k| {
            let p: Vec<[f64; 2]> = robots.iter().map(|rb| [rb.x[k], rb.y[k]]).collect();
            interfaces::body::closest(&p, radius, &mut Vec::new()).map_or(f64::NAN, |c| c.0)
        })
        .collect();
    let flat = |label: &str, y: f64, c: &str| {
        Line::new(label, vec![(0.0, y), (n_steps as f64, y)], c).dashed()
    };
    Some((
        "fig12_bodies.svg".into(),
        Figure {
            title: format!(
                "Fig. 12: bodies ({main}; radius {radius} m; safety filter {})",
                if s.safety.filter { "on" } else { "off" }
            ),
            columns: 2,
            panels: vec![
                Panel {
                    title: format!(
                        "every body at step {k_min}, the closest approach ({:.3} m)",
                        metrics.min_separation.unwrap_or(f64::NAN)
                    ),
                    xlabel: "x (m)".into(),
                    ylabel: "y (m)".into(),
                    lines,
                    equal_aspect: true,
                    log_y: false,
                },
                Panel {
                    title: "smallest separation of two bodies".into(),
                    xlabel: "step k".into(),
                    ylabel: "m".into(),
                    lines: vec![
                        Line::steps("separation", &sep, PALETTE[0]),
                        flat("margin", s.robot_body.margin.get(), "#2ca02c"),
                        flat("contact", 0.0, "#d62728"),
                    ],
                    equal_aspect: false,
                    log_y: false,
                },
            ],
        }
        .to_svg(),
    ))
}
