//! Benchmarks of the online controller: one IDMPC solve in each conic form on recorded problem
//! data, one robot's control step, and the whole experiment. Timings are reported, never asserted.

use crate::experiment;
use crate::world::{self, RunError};
use controller::certified::Certified;
use controller::online::mpc::{Mpc, MpcData, MpcError, Variant};
use controller::online::node::RobotController;
use interfaces::config::{Method, MpcForm, Scenario};
use interfaces::msg::ControlMode;
use serde::Serialize;
use std::time::Instant;

/// Order statistics of a sample, in microseconds.
#[derive(Debug, Clone, Serialize)]
pub struct Stats {
    pub samples: usize,
    pub median_us: f64,
    pub p90_us: f64,
    pub mean_us: f64,
    pub max_us: f64,
}

pub fn stats(mut v: Vec<f64>) -> Stats {
    v.retain(|x| x.is_finite());
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let at = |q: f64| {
        if n == 0 {
            f64::NAN
        } else {
            v[((n - 1) as f64 * q).round() as usize]
        }
    };
    Stats {
        samples: n,
        median_us: at(0.5),
        p90_us: at(0.9),
        mean_us: if n == 0 {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / n as f64
        },
        max_us: v.last().copied().unwrap_or(f64::NAN),
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// One IDMPC solve (the full problem, as the controller runs it: the exact fast path, then
    /// Clarabel when it does not apply), per form.
    pub solve_socp: Stats,
    pub solve_quadratic: Stats,
    /// The same problems with the fast path off (Clarabel every time).
    pub solve_socp_clarabel: Stats,
    pub solve_quadratic_clarabel: Stats,
    /// The recorded problems the fast path answered, of all recorded.
    pub fast_path_problems: (usize, usize),
    /// Over the whole ADRFC run, every robot: solves the fast path answered, and all solves
    /// (full and relaxed).
    pub fast_path_solves: (u64, u64),
    /// One robot's step (DIE, every Nash round's solve, inverse map), ADRFC, over all steps.
    pub control_step: Stats,
    /// The same, only over the steps where the robot solved the SOCP.
    pub control_step_mpc: Stats,
    pub experiment_seconds: f64,
    pub experiment_methods: usize,
    pub experiment_steps: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Run(#[from] RunError),
    #[error(transparent)]
    Mpc(#[from] MpcError),
    #[error(transparent)]
    Experiment(#[from] experiment::ExperimentError),
}

/// Runs the benchmarks; `repeats` solves of every recorded problem per form.
pub fn run(s: &Scenario, d: &Certified, repeats: usize) -> Result<BenchReport, BenchError> {
    let steps = u64::from(s.steps);
    // Record the problems ADRFC solves, and its per-robot step times.
    let mut recorded: Vec<(usize, MpcData)> = Vec::new();
    let mut mpc_steps: Vec<(usize, usize)> = Vec::new();
    let mut fast_path_solves = (0, 0);
    let series = world::run_method(s, d, Method::Adrfc, steps, |k, ctrls| {
        for (i, c) in ctrls.iter().enumerate() {
            if let (ControlMode::Mpc, Some(data)) = (c.mode(), c.last_mpc_data()) {
                recorded.push((i, data.clone()));
                mpc_steps.push((i, k as usize));
            }
        }
        fast_path_solves = ctrls.iter().fold((0, 0), |(f, n), c| {
            let (all, fast) = c.solve_counts();
            (f + fast, n + all)
        });
    })?;
    let mut fast_problems = 0;
    let mut solve = |form: MpcForm, fast_path: bool| -> Result<Stats, BenchError> {
        let mut times = Vec::new();
        for i in 0..s.n_robots() {
            let c =
                RobotController::new(s, d, Method::Adrfc, i).map_err(|source| RunError::Build {
                    robot: s.robots[i].id.0,
                    source,
                })?;
            let Some(setup) = c.mpc_setup() else { continue };
            let mut st = setup.clone();
            st.form = form;
            st.fast_path = fast_path;
            let mut mpc = Mpc::new(&d.model, st)?;
            for (_, data) in recorded.iter().filter(|(j, _)| *j == i) {
                for r in 0..repeats {
                    let t0 = Instant::now();
                    let sol = mpc.solve(data, Variant::Full);
                    times.push(t0.elapsed().as_secs_f64() * 1e6);
                    if r == 0 && fast_path && form == MpcForm::Quadratic {
                        fast_problems += usize::from(sol.fast);
                    }
                    std::hint::black_box(sol);
                }
            }
        }
        Ok(stats(times))
    };
    let solve_socp = solve(MpcForm::Socp, true)?;
    let solve_quadratic = solve(MpcForm::Quadratic, true)?;
    let solve_socp_clarabel = solve(MpcForm::Socp, false)?;
    let solve_quadratic_clarabel = solve(MpcForm::Quadratic, false)?;
    let control_step = stats(
        series
            .robots
            .iter()
            .flat_map(|r| r.step_ms.iter().map(|ms| ms * 1e3))
            .collect(),
    );
    let control_step_mpc = stats(
        mpc_steps
            .iter()
            .map(|&(i, k)| series.robots[i].step_ms[k] * 1e3)
            .collect(),
    );
    let t0 = Instant::now();
    let all = experiment::run(s, d, &Method::ALL, steps, |_, _| {}, None)?;
    let experiment_seconds = t0.elapsed().as_secs_f64();
    std::hint::black_box(all);
    Ok(BenchReport {
        solve_socp,
        solve_quadratic,
        solve_socp_clarabel,
        solve_quadratic_clarabel,
        fast_path_problems: (fast_problems, recorded.len()),
        fast_path_solves,
        control_step,
        control_step_mpc,
        experiment_seconds,
        experiment_methods: Method::ALL.len(),
        experiment_steps: steps,
    })
}
