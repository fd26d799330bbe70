//! Studies over many lockstep runs: a sensitivity grid over scenario parameters (`fleet sweep
//! --set PATH=V1,V2,...`) and a Monte Carlo study over seeded random start offsets and,
//! optionally, disturbance amplitudes and phases (`fleet sweep --monte-carlo N`). Runs are
//! spread over a pool of threads; each run is deterministic, and results are kept in case
//! order whatever the threads do, so a study gives the same numbers on one thread or two.

use crate::metrics::{self, Metrics, Rule};
use crate::plot::{Figure, Line, Panel, PALETTE};
use crate::world::{self, RunError};
use controller::certified::Certified;
use interfaces::config::{ConfigError, Disturbance, Method, Scenario};
use interfaces::expr::Num;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write;

/// What one run gave, for the study tables.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    pub method: String,
    pub convergence_step: Option<usize>,
    pub below_from: Option<usize>,
    pub transient_peak: f64,
    pub steady_state_peak: Option<f64>,
    pub rms_position_error: f64,
    pub rms_heading_error: f64,
    pub mean_nash_rounds: f64,
    pub fallbacks: u64,
    /// The smallest separation of two bodies over the run (m; negative: overlap).
    pub min_separation: Option<f64>,
    /// Robot-steps in contact.
    pub contact_robot_steps: u64,
    /// Robot-steps whose command the safety filter changed or stopped.
    pub filter_steps: u64,
}

impl RunSummary {
    fn of(method: Method, m: &Metrics) -> RunSummary {
        RunSummary {
            method: method.name().to_owned(),
            convergence_step: m.convergence_step,
            below_from: m.below_from,
            transient_peak: m.transient_peak,
            steady_state_peak: m.steady_state_peak,
            rms_position_error: m.rms_position_error,
            rms_heading_error: m.rms_heading_error,
            mean_nash_rounds: m.mean_nash_rounds,
            fallbacks: m.fallbacks,
            min_separation: m.min_separation,
            contact_robot_steps: m.contact_robot_steps,
            filter_steps: m.filter_adjusted + m.filter_stops,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    #[error(transparent)]
    Setting(#[from] ConfigError),
    #[error("--set `{0}`: expected PATH=V1,V2,... (e.g. online.eso_bandwidth=2,5,10)")]
    Axis(String),
    #[error("--monte-carlo needs at least 2 draws")]
    Draws,
    #[error("give --set PATH=V1,V2,... (a sensitivity grid) or --monte-carlo N")]
    Nothing,
    #[error("--set and --monte-carlo do not go together")]
    Both,
    #[error(
        "--position-range and --heading-range must be at least 0, --amplitude-range in [0, 1)"
    )]
    Ranges,
    #[error(transparent)]
    Run(#[from] RunError),
    #[error("the design of the scenario fails: {0}")]
    Design(String),
}

/// Runs `f` on every job on `threads` threads; `progress(done, total, result)` on the calling
/// thread as results come in. The results are in job order.
pub fn parallel<J: Sync, R: Send>(
    jobs: &[J],
    threads: usize,
    f: impl Fn(&J) -> R + Sync,
    mut progress: impl FnMut(usize, usize, &R),
) -> Vec<R> {
    let n = jobs.len();
    let mut out: Vec<Option<R>> = (0..n).map(|_| None).collect();
    let workers = threads.clamp(1, n.max(1));
    // A pool that cannot be built (no threads left) runs the jobs here, in order.
    let Ok(pool) = rayon::ThreadPoolBuilder::new().num_threads(workers).build() else {
        for (i, j) in jobs.iter().enumerate() {
            let r = f(j);
            progress(i + 1, n, &r);
            out[i] = Some(r);
        }
        return out.into_iter().flatten().collect();
    };
    let (tx, rx) = std::sync::mpsc::channel::<(usize, R)>();
    pool.in_place_scope(|scope| {
        for (i, j) in jobs.iter().enumerate() {
            let (tx, f) = (tx.clone(), &f);
            scope.spawn(move |_| {
                let _ = tx.send((i, f(j)));
            });
        }
        drop(tx);
        for (done, (i, r)) in rx.iter().enumerate() {
            progress(done + 1, n, &r);
            out[i] = Some(r);
        }
    });
    // Every index was sent once (a job that panics takes the scope down with it).
    out.into_iter().flatten().collect()
}

/// The certified design of a scenario, or why there is none.
pub fn design_of(s: &Scenario) -> Result<Certified, String> {
    design::run_certified(s)
        .map(|d| d.certified(s))
        .map_err(|e| e.to_string())
}

/// One case of a study, on one thread (the study runs its cases in parallel).
fn run_one(s: &Scenario, d: &Certified, m: Method, steps: u64) -> Result<RunSummary, RunError> {
    let series = world::run_method_on(s, d, m, steps, &mut world::NoWatch, 1)?;
    Ok(RunSummary::of(m, &metrics::compute(&series, Rule::of(s))))
}

// ---------------------------------------------------------------------------------------------
// Sensitivity

/// One parameter of the grid and its values.
#[derive(Debug, Clone, Serialize)]
pub struct Axis {
    pub path: String,
    pub values: Vec<String>,
}

impl Axis {
    /// `PATH=V1,V2,...`.
    pub fn parse(text: &str) -> Result<Axis, StudyError> {
        let (path, values) = text
            .split_once('=')
            .ok_or_else(|| StudyError::Axis(text.into()))?;
        let values: Vec<String> = values
            .split(',')
            .map(|v| v.trim().to_owned())
            .filter(|v| !v.is_empty())
            .collect();
        if path.trim().is_empty() || values.is_empty() {
            return Err(StudyError::Axis(text.into()));
        }
        Ok(Axis {
            path: path.trim().to_owned(),
            values,
        })
    }
}

/// One point of the grid.
#[derive(Debug, Clone, Serialize)]
pub struct GridCase {
    /// (path, value) per axis.
    pub settings: Vec<(String, String)>,
    /// Why this point has no runs (its design failed), if so.
    pub design_error: Option<String>,
    /// One per method, in the study's method order (empty when the design failed).
    pub runs: Vec<RunSummary>,
}

impl GridCase {
    pub fn label(&self) -> String {
        self.settings
            .iter()
            .map(|(p, v)| format!("{}={v}", p.rsplit('.').next().unwrap_or(p)))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct SensitivityResults {
    pub scenario: String,
    pub steps: u64,
    pub rule: Rule,
    pub axes: Vec<Axis>,
    pub methods: Vec<String>,
    pub cases: Vec<GridCase>,
}

/// The grid's points: every combination of the axes' values, the first axis varying slowest.
pub fn grid(axes: &[Axis]) -> Vec<Vec<(String, String)>> {
    let mut points: Vec<Vec<(String, String)>> = vec![Vec::new()];
    for a in axes {
        points = points
            .into_iter()
            .flat_map(|p| {
                a.values.iter().map(move |v| {
                    let mut q = p.clone();
                    q.push((a.path.clone(), v.clone()));
                    q
                })
            })
            .collect();
    }
    points
}

/// Runs every method at every grid point. Designs are made once per distinct design digest
/// (on the calling thread), runs on `threads` threads. `progress(done, total)`.
pub fn sensitivity(
    s: &Scenario,
    axes: &[Axis],
    methods: &[Method],
    steps: u64,
    threads: usize,
    mut progress: impl FnMut(&str, usize, usize),
) -> Result<SensitivityResults, StudyError> {
    let points = grid(axes);
    let mut scenarios = Vec::with_capacity(points.len());
    for p in &points {
        let mut t = s.clone();
        for (path, v) in p {
            t = t.with_setting(path, v, &format!("--set {path}={v}"))?;
        }
        scenarios.push(t);
    }
    let mut designs: BTreeMap<String, Result<Certified, String>> = BTreeMap::new();
    for (i, t) in scenarios.iter().enumerate() {
        designs.entry(t.digest()).or_insert_with(|| design_of(t));
        progress("designs", i + 1, scenarios.len());
    }
    let jobs: Vec<(usize, Method)> = (0..points.len())
        .filter(|&i| designs[&scenarios[i].digest()].is_ok())
        .flat_map(|i| methods.iter().map(move |&m| (i, m)))
        .collect();
    let runs = parallel(
        &jobs,
        threads,
        |&(i, m)| {
            let t = &scenarios[i];
            let d = designs[&t.digest()].as_ref().expect("filtered");
            run_one(t, d, m, steps)
        },
        |done, total, _| progress("runs", done, total),
    );
    let mut by_case: Vec<Vec<RunSummary>> = vec![Vec::new(); points.len()];
    for (&(i, _), r) in jobs.iter().zip(runs) {
        by_case[i].push(r?);
    }
    let cases = points
        .into_iter()
        .zip(by_case)
        .zip(&scenarios)
        .map(|((settings, runs), t)| GridCase {
            settings,
            design_error: designs[&t.digest()].as_ref().err().cloned(),
            runs,
        })
        .collect();
    Ok(SensitivityResults {
        scenario: s.name.clone(),
        steps,
        rule: Rule::of(s),
        axes: axes.to_vec(),
        methods: methods.iter().map(|m| m.name().to_owned()).collect(),
        cases,
    })
}

/// A metric of the study tables: name, unit, how to read it from a run (None: no value, e.g.
/// the steady peak of a run that did not converge), digits.
#[derive(Debug)]
pub struct MetricDef {
    pub name: &'static str,
    pub file: &'static str,
    pub unit: &'static str,
    pub get: fn(&RunSummary) -> Option<f64>,
    pub digits: usize,
}

pub const METRICS: [MetricDef; 8] = [
    MetricDef {
        name: "convergence step",
        file: "convergence_step",
        unit: "step",
        get: |r| r.convergence_step.map(|k| k as f64),
        digits: 0,
    },
    MetricDef {
        name: "transient peak of E_f",
        file: "transient_peak",
        unit: "rad",
        get: |r| Some(r.transient_peak),
        digits: 3,
    },
    MetricDef {
        name: "steady peak of E_f",
        file: "steady_peak",
        unit: "rad",
        get: |r| r.steady_state_peak,
        digits: 4,
    },
    MetricDef {
        name: "RMS position error",
        file: "rms_position",
        unit: "m",
        get: |r| Some(r.rms_position_error),
        digits: 4,
    },
    MetricDef {
        name: "RMS heading error",
        file: "rms_heading",
        unit: "rad",
        get: |r| Some(r.rms_heading_error),
        digits: 4,
    },
    MetricDef {
        name: "mean Nash rounds",
        file: "nash_rounds",
        unit: "rounds",
        get: |r| Some(r.mean_nash_rounds),
        digits: 2,
    },
    MetricDef {
        name: "min separation of two bodies",
        file: "min_separation",
        unit: "m",
        get: |r| r.min_separation,
        digits: 3,
    },
    MetricDef {
        name: "robot-steps in contact",
        file: "contacts",
        unit: "robot-steps",
        get: |r| Some(r.contact_robot_steps as f64),
        digits: 0,
    },
];

fn cell(m: &MetricDef, r: &RunSummary) -> String {
    match ((m.get)(r), r.convergence_step) {
        (Some(v), _) => format!("{v:.*}", m.digits),
        (None, None) => "not conv.".into(),
        (None, Some(_)) => "-".into(),
    }
}

/// The sensitivity tables as Markdown, one per metric.
pub fn sensitivity_table(r: &SensitivityResults) -> String {
    let mut o = String::new();
    let _ = writeln!(
        o,
        "Scenario `{}`, {} steps; convergence: E_f below {} from that step to the end with at \
         least {} steps left, else `not conv.` (and no steady peak).\n",
        r.scenario, r.steps, r.rule.threshold, r.rule.hold
    );
    for m in &METRICS {
        let _ = writeln!(o, "**{} ({})**\n", m.name, m.unit);
        let _ = writeln!(o, "| setting | {} |", r.methods.join(" | "));
        let _ = writeln!(o, "|---|{}", "---|".repeat(r.methods.len()));
        for c in &r.cases {
            let cells: Vec<String> = match &c.design_error {
                Some(e) => vec![format!("design fails: {e}"); r.methods.len()],
                None => c.runs.iter().map(|run| cell(m, run)).collect(),
            };
            let _ = writeln!(o, "| {} | {} |", c.label(), cells.join(" | "));
        }
        o.push('\n');
    }
    o
}

fn value_of(v: &str) -> f64 {
    interfaces::expr::eval(v).unwrap_or(f64::NAN)
}

/// One figure per metric: the first axis along x, one panel per combination of the others,
/// one line per method (runs without a value are left out of the line).
pub fn sensitivity_figures(r: &SensitivityResults) -> Vec<(String, String)> {
    let Some(first) = r.axes.first() else {
        return Vec::new();
    };
    let rest = grid(&r.axes[1..]);
    METRICS
        .iter()
        .map(|m| {
            let panels = rest
                .iter()
                .map(|others| {
                    let cases: Vec<&GridCase> = r
                        .cases
                        .iter()
                        .filter(|c| c.settings[1..] == others[..])
                        .collect();
                    let lines = r
                        .methods
                        .iter()
                        .enumerate()
                        .map(|(k, name)| {
                            let points = cases
                                .iter()
                                .filter_map(|c| {
                                    let run = c.runs.iter().find(|x| &x.method == name)?;
                                    Some((value_of(&c.settings[0].1), (m.get)(run)?))
                                })
                                .collect();
                            Line::new(name.clone(), points, PALETTE[k % PALETTE.len()])
                        })
                        .collect();
                    Panel {
                        title: if others.is_empty() {
                            "all methods".into()
                        } else {
                            others
                                .iter()
                                .map(|(p, v)| format!("{p} = {v}"))
                                .collect::<Vec<_>>()
                                .join(", ")
                        },
                        xlabel: first.path.clone(),
                        ylabel: format!("{} ({})", m.name, m.unit),
                        lines,
                        equal_aspect: false,
                        log_y: false,
                    }
                })
                .collect();
            (
                format!("sensitivity_{}.svg", m.file),
                Figure {
                    title: format!("{} against {}", m.name, first.path),
                    columns: 1.max(rest.len().min(3)),
                    panels,
                }
                .to_svg(),
            )
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Monte Carlo

/// The documented ranges of the random draws.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Ranges {
    /// Each robot's start offset (dx, dy) from its VMR's start, uniform in [-r, r] m each.
    pub position: f64,
    /// Its heading offset, uniform in [-r, r] rad.
    pub heading: f64,
    /// With `vary_disturbances`: every amplitude scaled by a factor uniform in [1 - r, 1 + r],
    /// and every sinusoid's phase uniform in [0, 2 pi).
    pub amplitude: f64,
    pub vary_disturbances: bool,
}

impl Default for Ranges {
    fn default() -> Ranges {
        // The paper scenario's own offsets are within 0.30 m and 0.30 rad.
        Ranges {
            position: 0.4,
            heading: 0.4,
            amplitude: 0.25,
            vary_disturbances: false,
        }
    }
}

impl Ranges {
    /// Offsets at least 0, the amplitude's range in [0, 1).
    pub fn check(&self) -> Result<(), StudyError> {
        if self.position >= 0.0 && self.heading >= 0.0 && (0.0..1.0).contains(&self.amplitude) {
            Ok(())
        } else {
            Err(StudyError::Ranges)
        }
    }
}

/// What `fleet sweep` runs: a sensitivity grid or a Monte Carlo.
#[derive(Debug, Clone)]
pub enum Study {
    /// Every combination of the axes' values.
    Grid(Vec<Axis>),
    /// This many seeded draws (at least 2).
    MonteCarlo(u64),
}

impl Study {
    /// The study of `--set` axes (`PATH=V1,V2,...`) or of `--monte-carlo N`, one of the two.
    pub fn of(set: &[String], monte_carlo: Option<u64>) -> Result<Study, StudyError> {
        match (set.is_empty(), monte_carlo) {
            (false, None) => set
                .iter()
                .map(|a| Axis::parse(a.as_str()))
                .collect::<Result<Vec<_>, _>>()
                .map(Study::Grid),
            (true, Some(n)) if n >= 2 => Ok(Study::MonteCarlo(n)),
            (true, Some(_)) => Err(StudyError::Draws),
            (true, None) => Err(StudyError::Nothing),
            (false, Some(_)) => Err(StudyError::Both),
        }
    }
}

/// The study's generator: the stack's SplitMix64, seeded per draw by (seed, draw index).
#[derive(Debug, Clone)]
pub struct Rng(interfaces::rng::SplitMix64);

impl Rng {
    pub fn new(seed: u64, stream: u64) -> Rng {
        let mut r = Rng(interfaces::rng::SplitMix64::new(
            seed ^ stream.wrapping_mul(0xd1b5_4a32_d192_ed03),
        ));
        r.next_u64();
        r
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        self.0.uniform()
    }

    /// Uniform in [-r, r).
    pub fn sym(&mut self, r: f64) -> f64 {
        r * (2.0 * self.unit() - 1.0)
    }
}

/// Draw `i` of the study: the scenario with its robots' start offsets (and disturbances)
/// replaced by draws from `ranges`, from the generator seeded by (seed, i). A robot's offset is
/// drawn again (up to [`REDRAWS`] times) while its body would start overlapping an earlier
/// robot's: no draw starts with bodies inside each other.
pub fn draw(s: &Scenario, ranges: &Ranges, seed: u64, i: u64) -> Scenario {
    let mut rng = Rng::new(seed, i);
    let mut t = s.clone();
    let reach = 2.0 * s.robot_body.radius.get();
    let mut starts: Vec<[f64; 2]> = Vec::new();
    for r in &mut t.robots {
        let at = r.vmr_start.map(Num::get);
        for _ in 0..REDRAWS {
            r.start_offset = [
                Num(rng.sym(ranges.position)),
                Num(rng.sym(ranges.position)),
                Num(rng.sym(ranges.heading)),
            ];
            let p = [
                at[0] + r.start_offset[0].get(),
                at[1] + r.start_offset[1].get(),
            ];
            if starts
                .iter()
                .all(|q| (p[0] - q[0]).hypot(p[1] - q[1]) >= reach)
            {
                break;
            }
        }
        starts.push([
            at[0] + r.start_offset[0].get(),
            at[1] + r.start_offset[1].get(),
        ]);
        if ranges.vary_disturbances {
            let scale = 1.0 + rng.sym(ranges.amplitude);
            let turn = 2.0 * std::f64::consts::PI * rng.unit();
            match &mut r.disturbance {
                Disturbance::None => {}
                Disturbance::Step { amplitude, .. } => *amplitude = Num(amplitude.get() * scale),
                Disturbance::Sine {
                    amplitude, phase, ..
                }
                | Disturbance::Cosine {
                    amplitude, phase, ..
                } => {
                    *amplitude = Num(amplitude.get() * scale);
                    *phase = Num(turn);
                }
            }
        }
    }
    t
}

/// How often a Monte Carlo draw tries again for a start that does not overlap.
pub const REDRAWS: usize = 100;

/// One draw: its start offsets and every method's run.
#[derive(Debug, Clone, Serialize)]
pub struct Draw {
    pub index: u64,
    /// Per robot (dx, dy, dtheta).
    pub start_offsets: Vec<[f64; 3]>,
    pub runs: Vec<RunSummary>,
}

/// Median and quartiles of a sample (linear interpolation between order statistics).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Quartiles {
    pub n: usize,
    pub q1: f64,
    pub median: f64,
    pub q3: f64,
}

pub fn quartiles(mut v: Vec<f64>) -> Option<Quartiles> {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let at = |q: f64| {
        let x = q * (v.len() - 1) as f64;
        let (lo, hi) = (x.floor() as usize, x.ceil() as usize);
        v[lo] + (v[hi] - v[lo]) * (x - lo as f64)
    };
    Some(Quartiles {
        n: v.len(),
        q1: at(0.25),
        median: at(0.5),
        q3: at(0.75),
    })
}

/// The mean of paired differences with a 95 % confidence interval (the paired bootstrap:
/// [`BOOTSTRAP_RESAMPLES`] resamples of the pairs with replacement, seeded, the 2.5 % and 97.5 %
/// points of the resampled means), and the share of pairs where the first is smaller.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Paired {
    pub n: usize,
    pub mean: f64,
    pub ci_low: f64,
    pub ci_high: f64,
    pub first_smaller: f64,
}

pub fn paired(pairs: &[(f64, f64)]) -> Option<Paired> {
    let d: Vec<f64> = pairs.iter().map(|(a, b)| a - b).collect();
    let n = d.len();
    if n < 2 {
        return None;
    }
    let mean = d.iter().sum::<f64>() / n as f64;
    let (ci_low, ci_high) = bootstrap_mean_ci(&d, BOOTSTRAP_SEED);
    Some(Paired {
        n,
        mean,
        ci_low,
        ci_high,
        first_smaller: d.iter().filter(|x| **x < 0.0).count() as f64 / n as f64,
    })
}

/// Resamples of the bootstrap confidence intervals.
pub const BOOTSTRAP_RESAMPLES: usize = 10_000;
/// Their seed (the same intervals on every machine and run).
pub const BOOTSTRAP_SEED: u64 = 0x5eed_b007;

/// The 95 % bootstrap interval of the mean of `x`: the 2.5 % and 97.5 % points (nearest rank)
/// of the means of [`BOOTSTRAP_RESAMPLES`] resamples with replacement, drawn from `seed`.
pub fn bootstrap_mean_ci(x: &[f64], seed: u64) -> (f64, f64) {
    let n = x.len();
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    let mut rng = Rng::new(seed, n as u64);
    let mut means: Vec<f64> = (0..BOOTSTRAP_RESAMPLES)
        .map(|_| {
            (0..n)
                .map(|_| x[(rng.next_u64() % n as u64) as usize])
                .sum::<f64>()
                / n as f64
        })
        .collect();
    means.sort_by(f64::total_cmp);
    let at =
        |q: f64| means[((q * BOOTSTRAP_RESAMPLES as f64) as usize).min(BOOTSTRAP_RESAMPLES - 1)];
    (at(0.025), at(0.975))
}

/// Per method: the share of draws that converge and the distributions of the metrics.
#[derive(Debug, Clone, Serialize)]
pub struct MethodStats {
    pub method: String,
    pub converged: f64,
    /// The 95 % bootstrap interval of the share that converged.
    pub converged_ci: (f64, f64),
    pub convergence_step: Option<Quartiles>,
    pub transient_peak: Option<Quartiles>,
    pub steady_state_peak: Option<Quartiles>,
    pub rms_position_error: Option<Quartiles>,
    /// Draws in which two bodies touched at some step.
    pub draws_with_contact: u64,
    /// Robot-steps in contact, over all draws.
    pub contact_robot_steps: u64,
    pub min_separation: Option<Quartiles>,
    /// The smallest separation of any draw (m).
    pub worst_separation: Option<f64>,
    /// Robot-steps whose command the safety filter changed or stopped, over all draws.
    pub filter_steps: u64,
}

#[derive(Debug, Clone, Serialize)]
pub struct MonteCarloResults {
    pub scenario: String,
    pub steps: u64,
    pub seed: u64,
    pub rule: Rule,
    pub ranges: Ranges,
    pub methods: Vec<String>,
    pub stats: Vec<MethodStats>,
    /// The two methods compared pair by pair (first minus second).
    pub pair: (String, String),
    /// Paired differences: convergence step (draws where both converge), transient peak (all
    /// draws), steady peak (both converge).
    pub paired: BTreeMap<String, Option<Paired>>,
    pub draws: Vec<Draw>,
}

/// Runs `n` draws of every method on `threads` threads. `pair` names the two methods whose
/// paired differences are reported (both must be among `methods`).
#[allow(clippy::too_many_arguments)]
pub fn monte_carlo(
    s: &Scenario,
    d: &Certified,
    methods: &[Method],
    n: u64,
    seed: u64,
    ranges: &Ranges,
    steps: u64,
    threads: usize,
    pair: (Method, Method),
    progress: impl FnMut(usize, usize, &Result<RunSummary, RunError>),
) -> Result<MonteCarloResults, StudyError> {
    // The offline design reads neither start offsets nor disturbances (the digest records
    // them, but no design input depends on them): the drawn scenarios share the design.
    let scenarios: Vec<Scenario> = (0..n).map(|i| draw(s, ranges, seed, i)).collect();
    let jobs: Vec<(usize, Method)> = (0..scenarios.len())
        .flat_map(|i| methods.iter().map(move |&m| (i, m)))
        .collect();
    let runs = parallel(
        &jobs,
        threads,
        |&(i, m)| run_one(&scenarios[i], d, m, steps),
        progress,
    );
    let mut draws: Vec<Draw> = scenarios
        .iter()
        .enumerate()
        .map(|(i, t)| Draw {
            index: i as u64,
            start_offsets: t
                .robots
                .iter()
                .map(|r| r.start_offset.map(|x| x.get()))
                .collect(),
            runs: Vec::new(),
        })
        .collect();
    for (&(i, _), r) in jobs.iter().zip(runs) {
        draws[i].runs.push(r?);
    }
    let of = |name: &str| -> Vec<&RunSummary> {
        draws
            .iter()
            .filter_map(|d| d.runs.iter().find(|r| r.method == name))
            .collect()
    };
    let stats = methods
        .iter()
        .map(|m| {
            let rs = of(m.name());
            let col = |f: &dyn Fn(&RunSummary) -> Option<f64>| {
                quartiles(rs.iter().filter_map(|r| f(r)).collect())
            };
            MethodStats {
                method: m.name().to_owned(),
                converged: rs.iter().filter(|r| r.convergence_step.is_some()).count() as f64
                    / rs.len().max(1) as f64,
                converged_ci: bootstrap_mean_ci(
                    &rs.iter()
                        .map(|r| f64::from(u8::from(r.convergence_step.is_some())))
                        .collect::<Vec<_>>(),
                    BOOTSTRAP_SEED,
                ),
                convergence_step: col(&|r| r.convergence_step.map(|k| k as f64)),
                transient_peak: col(&|r| Some(r.transient_peak)),
                steady_state_peak: col(&|r| r.steady_state_peak),
                rms_position_error: col(&|r| Some(r.rms_position_error)),
                draws_with_contact: rs.iter().filter(|r| r.contact_robot_steps > 0).count() as u64,
                contact_robot_steps: rs.iter().map(|r| r.contact_robot_steps).sum(),
                min_separation: col(&|r| r.min_separation),
                worst_separation: rs
                    .iter()
                    .filter_map(|r| r.min_separation)
                    .min_by(f64::total_cmp),
                filter_steps: rs.iter().map(|r| r.filter_steps).sum(),
            }
        })
        .collect();
    let (a, b) = (of(pair.0.name()), of(pair.1.name()));
    let pairs = |f: &dyn Fn(&RunSummary) -> Option<f64>| -> Option<Paired> {
        let v: Vec<(f64, f64)> = a
            .iter()
            .zip(&b)
            .filter_map(|(x, y)| Some((f(x)?, f(y)?)))
            .collect();
        paired(&v)
    };
    let mut pd = BTreeMap::new();
    // Converged or not, draw by draw (1 or 0): the difference of the shares, paired.
    pd.insert(
        "converged".into(),
        pairs(&|r| Some(f64::from(u8::from(r.convergence_step.is_some())))),
    );
    pd.insert(
        "convergence_step".into(),
        pairs(&|r| r.convergence_step.map(|k| k as f64)),
    );
    pd.insert("transient_peak".into(), pairs(&|r| Some(r.transient_peak)));
    pd.insert("steady_state_peak".into(), pairs(&|r| r.steady_state_peak));
    pd.insert(
        "rms_position_error".into(),
        pairs(&|r| Some(r.rms_position_error)),
    );
    Ok(MonteCarloResults {
        scenario: s.name.clone(),
        steps,
        seed,
        rule: Rule::of(s),
        ranges: *ranges,
        methods: methods.iter().map(|m| m.name().to_owned()).collect(),
        stats,
        pair: (pair.0.name().to_owned(), pair.1.name().to_owned()),
        paired: pd,
        draws,
    })
}

fn q_text(q: &Option<Quartiles>, digits: usize) -> String {
    q.map_or("-".into(), |q| {
        format!(
            "{:.*} [{:.*}, {:.*}]",
            digits, q.median, digits, q.q1, digits, q.q3
        )
    })
}

/// The Monte Carlo tables as Markdown.
pub fn monte_carlo_table(r: &MonteCarloResults) -> String {
    let mut o = String::new();
    let rg = &r.ranges;
    let _ = writeln!(
        o,
        "Scenario `{}`, {} draws of {} steps, seed {}: start offsets dx, dy uniform in +-{} m, \
         dtheta in +-{} rad per robot{}. Convergence: E_f below {} from that step to the end \
         with at least {} steps left. Cells: median [first quartile, third quartile]; the \
         convergence step and the steady peak are conditional: over the draws that converge \
         only. Intervals: 95 %, paired bootstrap ({} resamples, seeded).\n",
        r.scenario,
        r.draws.len(),
        r.steps,
        r.seed,
        rg.position,
        rg.heading,
        if rg.vary_disturbances {
            format!(
                "; disturbance amplitudes scaled by 1 +- {}, sinusoid phases uniform in [0, 2 pi)",
                rg.amplitude
            )
        } else {
            String::new()
        },
        r.rule.threshold,
        r.rule.hold,
        BOOTSTRAP_RESAMPLES
    );
    let _ = writeln!(
        o,
        "| method | converged (95 % CI) | convergence step (if converged) | transient peak | steady peak (if converged) | RMS pos (m) |"
    );
    let _ = writeln!(o, "|---|---|---|---|---|---|");
    for st in &r.stats {
        let _ = writeln!(
            o,
            "| {} | {:.1} % [{:.1}, {:.1}] | {} | {} | {} | {} |",
            st.method,
            100.0 * st.converged,
            100.0 * st.converged_ci.0,
            100.0 * st.converged_ci.1,
            q_text(&st.convergence_step, 0),
            q_text(&st.transient_peak, 3),
            q_text(&st.steady_state_peak, 4),
            q_text(&st.rms_position_error, 4)
        );
    }
    let _ = writeln!(
        o,
        "\nBodies (radius {} m): separation = centre distance minus two radii; a contact is a \
         robot-step whose body overlaps another's.\n",
        r.rule.body_radius
    );
    let _ = writeln!(
        o,
        "| method | draws with a contact | robot-steps in contact | min separation (m) | worst (m) | filter steps |"
    );
    let _ = writeln!(o, "|---|---|---|---|---|---|");
    for st in &r.stats {
        let _ = writeln!(
            o,
            "| {} | {} of {} | {} | {} | {} | {} |",
            st.method,
            st.draws_with_contact,
            r.draws.len(),
            st.contact_robot_steps,
            q_text(&st.min_separation, 3),
            st.worst_separation
                .map_or("-".into(), |x| format!("{x:.3}")),
            st.filter_steps
        );
    }
    let _ = writeln!(
        o,
        "\nPaired differences {} minus {} (mean, 95 % confidence interval, share of draws where {} \
         is smaller):\n",
        r.pair.0, r.pair.1, r.pair.0
    );
    let _ = writeln!(
        o,
        "| metric | pairs | mean difference | 95 % CI | {} smaller |",
        r.pair.0
    );
    let _ = writeln!(o, "|---|---|---|---|---|");
    for (name, p) in &r.paired {
        match p {
            Some(p) => {
                let _ = writeln!(
                    o,
                    "| {name} | {} | {:.5} | [{:.5}, {:.5}] | {:.1} % |",
                    p.n,
                    p.mean,
                    p.ci_low,
                    p.ci_high,
                    100.0 * p.first_smaller
                );
            }
            None => {
                let _ = writeln!(o, "| {name} | fewer than 2 | - | - | - |");
            }
        }
    }
    o
}

/// Empirical distribution functions per method of the convergence step, the transient peak and
/// the steady peak: a method whose curve ends below 1 did not converge in the rest.
pub fn monte_carlo_figure(r: &MonteCarloResults) -> String {
    let n = r.draws.len().max(1) as f64;
    let cdf = |name: &str, f: &dyn Fn(&RunSummary) -> Option<f64>| -> Vec<(f64, f64)> {
        let mut v: Vec<f64> = r
            .draws
            .iter()
            .filter_map(|d| d.runs.iter().find(|x| x.method == name).and_then(f))
            .collect();
        v.sort_by(f64::total_cmp);
        v.iter()
            .enumerate()
            .map(|(i, x)| (*x, (i + 1) as f64 / n))
            .collect()
    };
    let panel = |title: &str, xlabel: &str, f: &dyn Fn(&RunSummary) -> Option<f64>| Panel {
        title: title.into(),
        xlabel: xlabel.into(),
        ylabel: "share of draws at or below".into(),
        lines: r
            .methods
            .iter()
            .enumerate()
            .map(|(k, m)| Line::new(m.clone(), cdf(m, f), PALETTE[k % PALETTE.len()]))
            .collect(),
        equal_aspect: false,
        log_y: false,
    };
    Figure {
        title: format!(
            "Monte Carlo: {} draws of scenario {} (distribution functions)",
            r.draws.len(),
            r.scenario
        ),
        columns: 3,
        panels: vec![
            panel("convergence step", "step", &|x| {
                x.convergence_step.map(|k| k as f64)
            }),
            panel("transient peak of E_f", "rad", &|x| Some(x.transient_peak)),
            panel("steady peak of E_f", "rad", &|x| x.steady_state_peak),
        ],
    }
    .to_svg()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quartiles_and_paired_differences_by_hand() {
        let q = quartiles(vec![4.0, 1.0, 3.0, 2.0, 5.0, f64::NAN]).unwrap();
        assert_eq!((q.n, q.q1, q.median, q.q3), (5, 2.0, 3.0, 4.0));
        let q = quartiles(vec![1.0, 2.0]).unwrap();
        assert_eq!((q.q1, q.median, q.q3), (1.25, 1.5, 1.75));
        assert!(quartiles(Vec::new()).is_none());
        // Differences -1, -1, 2: mean 0, s = sqrt(3), half width 1.96 sqrt(3)/sqrt(3) = 1.96.
        let p = paired(&[(1.0, 2.0), (2.0, 3.0), (5.0, 3.0)]).unwrap();
        assert!(p.mean.abs() < 1e-15);
        // The bootstrap interval, against the exact distribution of the resampled mean of
        // [-1, -1, 2]: P(mean = -1) = 8/27, so the 2.5 % point is -1; P(mean <= 1) = 26/27 <
        // 0.975, so the 97.5 % point is 2.
        assert_eq!((p.ci_low, p.ci_high), (-1.0, 2.0));
        assert!((p.first_smaller - 2.0 / 3.0).abs() < 1e-15);
        // On a large sample it agrees with the normal approximation.
        let mut rng = Rng::new(3, 0);
        let big: Vec<(f64, f64)> = (0..400).map(|_| (rng.unit(), 0.0)).collect();
        let p = paired(&big).unwrap();
        let sd = (1.0f64 / 12.0).sqrt() / 20.0;
        assert!(
            ((p.ci_high - p.ci_low) / (2.0 * 1.96 * sd) - 1.0).abs() < 0.1,
            "{p:?}"
        );
        assert!(paired(&[(1.0, 2.0)]).is_none());
    }

    #[test]
    fn the_grid_is_every_combination_and_axes_parse() {
        let a = Axis::parse("design.corrections.terminal_set_f_hat_margin=0,0.1, 0.2").unwrap();
        assert_eq!(a.values, ["0", "0.1", "0.2"]);
        let b = Axis::parse("online.eso_bandwidth=2,5").unwrap();
        let g = grid(&[a, b]);
        assert_eq!(g.len(), 6);
        assert_eq!(g[1][0].1, "0");
        assert_eq!(g[1][1].1, "5");
        assert_eq!(g[2][0].1, "0.1");
        assert!(Axis::parse("online.eso_bandwidth").is_err());
        assert!(Axis::parse("=1,2").is_err());
        assert!(Axis::parse("x=").is_err());
    }

    #[test]
    fn the_pool_keeps_job_order_and_draws_are_seeded() {
        let jobs: Vec<u64> = (0..100).collect();
        let mut seen = 0;
        let out = parallel(
            &jobs,
            2,
            |x| x * x,
            |done, total, _| {
                seen = done;
                assert_eq!(total, 100);
            },
        );
        assert_eq!(seen, 100);
        assert_eq!(out, jobs.iter().map(|x| x * x).collect::<Vec<_>>());
        let (mut a, mut b) = (Rng::new(7, 3), Rng::new(7, 3));
        let xs: Vec<f64> = (0..1000).map(|_| a.sym(0.4)).collect();
        assert!(xs.iter().all(|x| (-0.4..0.4).contains(x)));
        assert_eq!(xs, (0..1000).map(|_| b.sym(0.4)).collect::<Vec<_>>());
        let mean = xs.iter().sum::<f64>() / 1000.0;
        assert!(mean.abs() < 0.04, "{mean}");
        assert_ne!(Rng::new(7, 4).next_u64(), Rng::new(7, 3).next_u64());
    }

    #[test]
    fn a_study_is_a_grid_or_a_monte_carlo_never_both() {
        let grid = Study::of(&["online.eso_bandwidth=2,5".into()], None).unwrap();
        assert!(matches!(&grid, Study::Grid(axes) if axes.len() == 1));
        assert!(matches!(Study::of(&[], Some(2)), Ok(Study::MonteCarlo(2))));
        for (set, mc, says) in [
            (vec![], Some(1), "at least 2 draws"),
            (vec![], None, "give --set"),
            (
                vec!["online.eso_bandwidth=2".to_owned()],
                Some(5),
                "do not go together",
            ),
            (
                vec!["no_equals_sign".to_owned()],
                None,
                "--set `no_equals_sign`",
            ),
        ] {
            let e = Study::of(&set, mc).unwrap_err().to_string();
            assert!(e.contains(says), "{e}");
        }
        assert!(Ranges::default().check().is_ok());
        let bad = Ranges {
            amplitude: 1.0,
            ..Ranges::default()
        };
        assert!(bad.check().is_err());
    }
}
