//! Benchmarks of the online controller: one IDMPC solve in each conic form on recorded problem
//! data, one robot's control step, and the whole experiment. Timings are reported, never asserted.

use controller::certified::Certified;
use controller::online::mpc::{Mpc, MpcData, MpcError, SolvePath, Variant};
use controller::online::node::RobotController;
use interfaces::config::{Method, MpcForm, Scenario};
use interfaces::msg::{ControlMode, SolveStatus};
use lab::experiment;
use lab::world::{self, RunError};
use serde::Serialize;
use std::time::Instant;

/// Order statistics of a sample, in microseconds (None for an empty sample, never NaN).
#[derive(Debug, Clone, Serialize)]
pub struct Stats {
    pub samples: usize,
    pub median_us: Option<f64>,
    pub p90_us: Option<f64>,
    pub mean_us: Option<f64>,
    pub max_us: Option<f64>,
}

pub fn stats(mut v: Vec<f64>) -> Stats {
    v.retain(|x| x.is_finite());
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let at = |q: f64| quantile(&v, q);
    Stats {
        samples: n,
        median_us: at(0.5),
        p90_us: at(0.9),
        mean_us: (n > 0).then(|| v.iter().sum::<f64>() / n as f64),
        max_us: v.last().copied(),
    }
}

/// The q-quantile of a sorted sample (the nearest rank), None when it is empty.
pub fn quantile(sorted: &[f64], q: f64) -> Option<f64> {
    sorted
        .get(((sorted.len().max(1) - 1) as f64 * q).round() as usize)
        .copied()
}

/// A statistic for a table: `-` where the sample was empty.
pub fn cell(x: Option<f64>, width: usize, precision: usize) -> String {
    x.map_or_else(
        || format!("{:>width$}", "-"),
        |x| format!("{x:>width$.precision$}"),
    )
}

/// How many of a set of solves each way answered.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Paths {
    pub unconstrained: usize,
    pub box_constrained: usize,
    pub ellipsoid: usize,
    /// (19d) proved unreachable without a conic solve.
    pub certificate: usize,
    pub conic: usize,
}

impl Paths {
    fn count(&mut self, p: SolvePath) {
        match p {
            SolvePath::Unconstrained => self.unconstrained += 1,
            SolvePath::Box => self.box_constrained += 1,
            SolvePath::Ellipsoid => self.ellipsoid += 1,
            SolvePath::Certificate => self.certificate += 1,
            SolvePath::Conic => self.conic += 1,
        }
    }

    pub fn fast(&self) -> usize {
        self.unconstrained + self.box_constrained + self.ellipsoid + self.certificate
    }

    pub fn total(&self) -> usize {
        self.fast() + self.conic
    }
}

/// One form's solve times over a set of recorded problems, as the controller runs them (fast
/// path, then Clarabel) and with Clarabel only.
#[derive(Debug, Clone, Serialize)]
pub struct SolveBench {
    pub as_run: Stats,
    pub clarabel_only: Stats,
}

#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// The problems of the steps in MPC mode: one solve of the full problem, per form.
    pub mpc_socp: SolveBench,
    pub mpc_quadratic: SolveBench,
    /// Every step that solved (MPC mode and the fallbacks, mostly while (19d) is infeasible):
    /// the full problem, and the relaxed one when the full one fails, as the node does.
    pub all_socp: SolveBench,
    pub all_quadratic: SolveBench,
    /// How the full problems were answered (quadratic form, fast path on): MPC-mode problems,
    /// and every recorded one.
    pub paths_mpc: Paths,
    pub paths_all: Paths,
    /// Over the whole ADRFC run, every robot: solves the fast path answered, and all solves
    /// (full and relaxed).
    pub fast_path_solves: (u64, u64),
    /// One robot's step (DIE, every Nash round's solve, inverse map), ADRFC, over all steps.
    pub control_step: Stats,
    /// The same over the steps in MPC mode, and over every step that solved (MPC mode and
    /// fallbacks).
    pub control_step_mpc: Stats,
    pub control_step_solving: Stats,
    /// The problems recorded: in MPC mode, and all.
    pub problems: (usize, usize),
    pub experiment_seconds: f64,
    pub experiment_methods: usize,
    pub experiment_steps: u64,
    /// One call of the safety filter on every robot's command and frame of the ADRFC run
    /// (None with `[safety] filter = false`); and, on the same frames, on a command of full
    /// speed ahead (v_max, 0), over the calls that had to change it (the QP's path).
    pub safety_filter: Option<Stats>,
    pub safety_filter_adjusting: Option<Stats>,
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
    // Record the problems ADRFC solves (robot, data, whether the step was in MPC mode), and
    // its per-robot step times.
    let mut recorded: Vec<(usize, MpcData, bool)> = Vec::new();
    let mut solving_steps: Vec<(usize, usize, bool)> = Vec::new();
    let mut fast_path_solves = (0, 0);
    let series = world::run_method(s, d, Method::Adrfc, steps, |k, ctrls| {
        for (i, c) in ctrls.iter().enumerate() {
            let mode = c.mode();
            if let (ControlMode::Mpc | ControlMode::Fallback, Some(data)) =
                (mode, c.last_mpc_data())
            {
                let mpc = mode == ControlMode::Mpc;
                recorded.push((i, data.clone(), mpc));
                solving_steps.push((i, k as usize, mpc));
            }
        }
        fast_path_solves = ctrls.iter().fold((0, 0), |(f, n), c| {
            let (all, fast) = c.solve_counts();
            (f + fast, n + all)
        });
    })?;
    let solved = |st: SolveStatus| matches!(st, SolveStatus::Solved | SolveStatus::AlmostSolved);
    let mut paths = (Paths::default(), Paths::default());
    // Times of the full solve (and the relaxed one after a failed full solve) per recorded
    // problem in `which`.
    let mut solve = |form: MpcForm, fast_path: bool, mpc_only: bool| -> Result<Stats, BenchError> {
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
            for (_, data, mpc_mode) in recorded
                .iter()
                .filter(|(j, _, m)| *j == i && (*m || !mpc_only))
            {
                for r in 0..repeats {
                    let t0 = Instant::now();
                    let sol = mpc.solve(data, Variant::Full);
                    let relaxed = (!solved(sol.status)).then(|| mpc.solve(data, Variant::Relaxed));
                    times.push(t0.elapsed().as_secs_f64() * 1e6);
                    if r == 0 && fast_path && form == MpcForm::Quadratic {
                        if *mpc_mode && mpc_only {
                            paths.0.count(sol.path);
                        }
                        if !mpc_only {
                            paths.1.count(sol.path);
                        }
                    }
                    std::hint::black_box((sol, relaxed));
                }
            }
        }
        Ok(stats(times))
    };
    let mut bench = |form, mpc_only| -> Result<SolveBench, BenchError> {
        Ok(SolveBench {
            as_run: solve(form, true, mpc_only)?,
            clarabel_only: solve(form, false, mpc_only)?,
        })
    };
    let mpc_socp = bench(MpcForm::Socp, true)?;
    let mpc_quadratic = bench(MpcForm::Quadratic, true)?;
    let all_socp = bench(MpcForm::Socp, false)?;
    let all_quadratic = bench(MpcForm::Quadratic, false)?;
    let control_step = stats(
        series
            .robots
            .iter()
            .flat_map(|r| r.step_ms.iter().map(|ms| ms * 1e3))
            .collect(),
    );
    let step_times = |mpc_only: bool| {
        stats(
            solving_steps
                .iter()
                .filter(|(_, _, m)| *m || !mpc_only)
                .map(|&(i, k, _)| series.robots[i].step_ms[k] * 1e3)
                .collect(),
        )
    };
    let control_step_mpc = step_times(true);
    let control_step_solving = step_times(false);
    let filter = controller::online::safety::SafetyFilter::of(s);
    let timed = filter.as_ref().map(|f| time_filter(f, &series, repeats));
    let t0 = Instant::now();
    let all = experiment::run(s, d, &Method::ALL, steps, |_, _| {}, None)?;
    let experiment_seconds = t0.elapsed().as_secs_f64();
    std::hint::black_box(all);
    Ok(BenchReport {
        mpc_socp,
        mpc_quadratic,
        all_socp,
        all_quadratic,
        paths_mpc: paths.0,
        paths_all: paths.1,
        fast_path_solves,
        control_step,
        control_step_mpc,
        control_step_solving,
        problems: (
            recorded.iter().filter(|(_, _, m)| *m).count(),
            recorded.len(),
        ),
        experiment_seconds,
        experiment_methods: Method::ALL.len(),
        experiment_steps: steps,
        safety_filter: timed.as_ref().map(|t| stats(t.0.clone())),
        safety_filter_adjusting: timed.map(|t| stats(t.1)),
    })
}

/// The safety filter on a run's own frames and commands, each call timed alone (us): every
/// call, and the calls that adjust a command (the reference speed straight ahead).
fn time_filter(
    f: &controller::online::safety::SafetyFilter,
    series: &world::Series,
    repeats: usize,
) -> (Vec<f64>, Vec<f64>) {
    let (mut calls, mut adjusting) = (Vec::new(), Vec::new());
    let n = series.robots.len();
    for k in 0..series.e_f.len() {
        let frame: Vec<interfaces::msg::FramePose> = series
            .robots
            .iter()
            .map(|r| interfaces::msg::FramePose {
                robot: interfaces::RobotId(r.id),
                x: r.x[k],
                y: r.y[k],
                theta: r.theta[k],
            })
            .collect();
        for i in 0..n {
            let pose = [frame[i].x, frame[i].y, frame[i].theta];
            let (v, w) = (series.robots[i].v[k], series.robots[i].w[k]);
            for (command, ahead) in [((v, w), false), ((f.v_max, 0.0), true)] {
                for _ in 0..repeats {
                    let t0 = Instant::now();
                    let out = f.filter(frame[i].robot, pose, command.0, command.1, &frame);
                    let us = t0.elapsed().as_secs_f64() * 1e6;
                    if !ahead {
                        calls.push(us);
                    } else if out.action == interfaces::msg::SafetyAction::Adjusted {
                        adjusting.push(us);
                    }
                    std::hint::black_box(out);
                }
            }
        }
    }
    (calls, adjusting)
}
