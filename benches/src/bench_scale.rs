//! `fleet bench-scale`: the cost of generated formations against their size N. For each
//! topology and N: the design time, the per-robot step time (mean, p99), the mean Nash rounds,
//! the wall time of the lockstep run on one thread and on several, whether it converged, and the
//! growth exponent of the cost per step fitted over N. Timings are reported, never asserted.

use interfaces::config::{Method, Scenario};
use lab::generate::{self, Circle, Pinning, Topology};
use lab::metrics;
use lab::world::{self, RunError};
use serde::Serialize;
use std::fmt::Write as _;
use std::time::Instant;

#[derive(Debug, thiserror::Error)]
pub enum ScaleError {
    #[error("generating {robots} robots: {source}")]
    Generate {
        robots: usize,
        #[source]
        source: generate::GenerateError,
    },
    #[error("the generated scenario of {robots} robots does not load: {message}")]
    Load { robots: usize, message: String },
    #[error("design of {name}: {message}")]
    Design { name: String, message: String },
    #[error("run of {name}: {source}")]
    Run {
        name: String,
        #[source]
        source: RunError,
    },
}

/// One (topology, N) case.
#[derive(Debug, Clone, Serialize)]
pub struct Case {
    pub topology: String,
    pub robots: usize,
    pub steps: u64,
    pub design_s: f64,
    /// Per robot and step, on one thread (ms).
    pub step_mean_ms: f64,
    pub step_p99_ms: f64,
    pub mean_nash_rounds: f64,
    /// Per robot, step and Nash round (ms): the cost the rounds do not explain.
    pub round_mean_ms: f64,
    /// The first min(steps, TIMED_STEPS) steps (controllers built), one thread and `threads`
    /// threads (s).
    pub wall_1_s: f64,
    pub wall_n_s: f64,
    pub threads: usize,
    /// Whether the two runs gave the same series bit for bit.
    pub identical: bool,
    pub converged: bool,
    pub convergence_step: Option<usize>,
    pub fallbacks: u64,
    /// The smallest separation of two bodies (m) and the robot-steps in contact.
    pub min_separation: Option<f64>,
    pub contact_robot_steps: u64,
    /// Robot-steps whose command the safety filter changed or stopped.
    pub filter_steps: u64,
}

/// The fitted growth of a cost in N: cost ~ N^exponent (least squares in log-log).
#[derive(Debug, Clone, Serialize)]
pub struct Fit {
    pub topology: String,
    /// Wall time per step on one thread.
    pub step_cost_exponent: f64,
    /// Per-robot step time.
    pub per_robot_exponent: f64,
    /// Mean Nash rounds.
    pub nash_rounds_exponent: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct ScaleResults {
    pub method: String,
    pub cases: Vec<Case>,
    pub fits: Vec<Fit>,
}

/// The steps whose wall time the table reports (30 s of the paper's sampling period).
pub const TIMED_STEPS: u64 = 600;

/// Notes the wall time when the run has done [`TIMED_STEPS`] steps.
#[derive(Debug)]
struct Lap {
    start: Instant,
    at: Option<f64>,
}

impl world::Watch for Lap {
    fn step(&mut self, k: u64, _: &[controller::online::node::RobotController]) {
        if k + 1 == TIMED_STEPS {
            self.at = Some(self.start.elapsed().as_secs_f64());
        }
    }
}

fn timed(
    s: &Scenario,
    d: &controller::certified::Certified,
    method: Method,
    steps: u64,
    threads: usize,
) -> Result<(world::Series, f64), RunError> {
    let mut lap = Lap {
        start: Instant::now(),
        at: None,
    };
    let series = world::run_method_on(s, d, method, steps, &mut lap, threads)?;
    let total = lap.start.elapsed().as_secs_f64();
    Ok((series, lap.at.unwrap_or(total)))
}

fn p99(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    crate::bench::quantile(&v, 0.99).unwrap_or(0.0)
}

/// Least-squares slope of log y against log x.
pub fn log_log_slope(points: &[(f64, f64)]) -> f64 {
    let pts: Vec<(f64, f64)> = points
        .iter()
        .filter(|(x, y)| *x > 0.0 && *y > 0.0)
        .map(|(x, y)| (x.ln(), y.ln()))
        .collect();
    let n = pts.len() as f64;
    if pts.len() < 2 {
        return 0.0;
    }
    let (mx, my) = (
        pts.iter().map(|p| p.0).sum::<f64>() / n,
        pts.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let sxy: f64 = pts.iter().map(|(x, y)| (x - mx) * (y - my)).sum();
    let sxx: f64 = pts.iter().map(|(x, _)| (x - mx).powi(2)).sum();
    if sxx == 0.0 {
        0.0
    } else {
        sxy / sxx
    }
}

/// Runs every case; `progress(case)` after each.
pub fn run(
    topologies: &[Topology],
    sizes: &[usize],
    steps: u64,
    method: Method,
    threads: usize,
    mut progress: impl FnMut(&Case),
) -> Result<ScaleResults, ScaleError> {
    let mut cases = Vec::new();
    let mut fits = Vec::new();
    for &topology in topologies {
        let mut mine = Vec::new();
        for &robots in sizes {
            let text = generate::circle(Circle {
                robots,
                topology,
                pinning: Pinning::All,
                seed: 1,
            })
            .map_err(|source| ScaleError::Generate { robots, source })?;
            let s =
                Scenario::from_toml_str(&text, format!("circle-{robots}.toml")).map_err(|e| {
                    ScaleError::Load {
                        robots,
                        message: e.to_string(),
                    }
                })?;
            let t0 = Instant::now();
            let d = lab::study::design_of(&s).map_err(|message| ScaleError::Design {
                name: s.name.clone(),
                message,
            })?;
            let design_s = t0.elapsed().as_secs_f64();
            let run_err = |source| ScaleError::Run {
                name: s.name.clone(),
                source,
            };
            let (one, wall_1_s) = timed(&s, &d, method, steps, 1).map_err(run_err)?;
            let (many, wall_n_s) = timed(&s, &d, method, steps, threads).map_err(run_err)?;
            let m = metrics::compute(&one, metrics::Rule::of(&s));
            let all_ms: Vec<f64> = one
                .robots
                .iter()
                .flat_map(|r| r.step_ms.iter().copied())
                .collect();
            let step_mean_ms = all_ms.iter().sum::<f64>() / all_ms.len().max(1) as f64;
            let case = Case {
                topology: format!("{topology:?}").to_lowercase(),
                robots,
                steps,
                design_s,
                step_mean_ms,
                step_p99_ms: p99(all_ms),
                mean_nash_rounds: m.mean_nash_rounds,
                round_mean_ms: step_mean_ms / m.mean_nash_rounds.max(1.0),
                wall_1_s,
                wall_n_s,
                threads,
                identical: one.bits() == many.bits(),
                converged: m.converged,
                convergence_step: m.convergence_step,
                fallbacks: m.fallbacks,
                min_separation: m.min_separation,
                contact_robot_steps: m.contact_robot_steps,
                filter_steps: m.filter_adjusted + m.filter_stops,
            };
            progress(&case);
            mine.push(case);
        }
        let fit = |f: &dyn Fn(&Case) -> f64| {
            log_log_slope(
                &mine
                    .iter()
                    .map(|c| (c.robots as f64, f(c)))
                    .collect::<Vec<_>>(),
            )
        };
        fits.push(Fit {
            topology: format!("{topology:?}").to_lowercase(),
            step_cost_exponent: fit(&|c| c.wall_1_s),
            per_robot_exponent: fit(&|c| c.step_mean_ms),
            nash_rounds_exponent: fit(&|c| c.mean_nash_rounds),
        });
        cases.extend(mine);
    }
    Ok(ScaleResults {
        method: method.name().to_owned(),
        cases,
        fits,
    })
}

/// The results as a Markdown table and the fitted exponents.
pub fn markdown(r: &ScaleResults) -> String {
    let threads = r.cases.first().map_or(2, |c| c.threads);
    let steps = r.cases.first().map_or(0, |c| c.steps);
    let timed = steps.min(TIMED_STEPS);
    let mut t = String::new();
    let _ = writeln!(
        t,
        "| topology | N | design (s) | step per robot, mean / p99 (ms) | Nash rounds | per robot and round (ms) | {timed} steps, 1 thread (s) | {threads} threads (s) | same bits | converged ({steps} steps) | robot-steps in fallback | radius of the circle (m) | min separation (m) | contacts | filtered |"
    );
    let _ = writeln!(
        t,
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    for c in &r.cases {
        let _ = writeln!(
            t,
            "| {} | {} | {:.2} | {:.3} / {:.3} | {:.2} | {:.3} | {:.2} | {:.2} | {} | {} | {:.1} % | {:.2} | {} | {} | {} |",
            c.topology,
            c.robots,
            c.design_s,
            c.step_mean_ms,
            c.step_p99_ms,
            c.mean_nash_rounds,
            c.round_mean_ms,
            c.wall_1_s,
            c.wall_n_s,
            if c.identical { "yes" } else { "NO" },
            c.convergence_step
                .map_or("not converged".to_owned(), |s| format!("at {s}")),
            100.0 * c.fallbacks as f64 / (c.robots as f64 * c.steps as f64).max(1.0),
            lab::generate::radius_for(c.robots),
            c.min_separation.map_or("-".into(), |x| format!("{x:.3}")),
            c.contact_robot_steps,
            c.filter_steps
        );
    }
    let _ = writeln!(
        t,
        "\nFitted growth in N (least squares in log-log, cost ~ N^e):\n"
    );
    let _ = writeln!(
        t,
        "| topology | wall time per step | per-robot step | Nash rounds |"
    );
    let _ = writeln!(t, "|---|---|---|---|");
    for f in &r.fits {
        let _ = writeln!(
            t,
            "| {} | {:.2} | {:.2} | {:.2} |",
            f.topology, f.step_cost_exponent, f.per_robot_exponent, f.nash_rounds_exponent
        );
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_slope_of_a_power_law_is_its_exponent() {
        let pts: Vec<(f64, f64)> = [4.0, 8.0, 16.0, 64.0]
            .iter()
            .map(|&n: &f64| (n, 3.0 * n.powf(1.5)))
            .collect();
        assert!((log_log_slope(&pts) - 1.5).abs() < 1e-12);
        assert_eq!(log_log_slope(&[(4.0, 1.0)]), 0.0);
    }
}
