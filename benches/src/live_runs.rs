//! The two benchmarks that run the live stack (`fleet up`) as the launcher does: `bench-live`
//! (a real-time run measured from its recording, then a stepped run against the lockstep
//! world) and `bench-robust` (real-time runs per pose delay, judged by the report's rule).
//! They write their design and runs under `out`; the caller prints what they return.

use crate::bench::cell;
use crate::bench_live::{self, LiveStats, Quantiles};
use crate::bench_robust::{self, DelayRow};
use interfaces::clock::Clock;
use interfaces::config::{Method, Scenario};
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// Why a live benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum LiveBenchError {
    #[error("{0}")]
    Input(String),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Scenario(#[from] interfaces::config::ConfigError),
    #[error("design of {file}: {source}")]
    Design {
        file: PathBuf,
        #[source]
        source: design::DesignError,
    },
    #[error(transparent)]
    Up(#[from] launcher::UpError),
    #[error(transparent)]
    Recording(#[from] recorder::read::ReadError),
    #[error(transparent)]
    Lockstep(#[from] lab::world::RunError),
    #[error("interrupted")]
    Interrupted,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> LiveBenchError + '_ {
    move |source| LiveBenchError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The scenario's certified design, written to `<out>/design.json` for the components.
fn design_file(
    s: &Scenario,
    file: &Path,
    out: &Path,
) -> Result<(PathBuf, design::Design), LiveBenchError> {
    std::fs::create_dir_all(out).map_err(io(out))?;
    let d = design::run_certified(s).map_err(|source| LiveBenchError::Design {
        file: file.to_path_buf(),
        source,
    })?;
    let p = out.join("design.json");
    let json = serde_json::to_string(&d.to_json(s, 0.0)).map_err(|e| LiveBenchError::Io {
        path: p.clone(),
        source: e.into(),
    })?;
    std::fs::write(&p, json).map_err(io(&p))?;
    Ok((p, d))
}

/// What `bench-live` measured.
#[derive(Debug, Clone, Serialize)]
pub struct LiveReport {
    pub steps: u64,
    pub realtime: LiveStats,
    pub stepped_seconds: f64,
    pub lockstep_seconds: f64,
    /// Components that died in either run, with why.
    #[serde(skip)]
    pub dead: Vec<String>,
}

impl LiveReport {
    /// The table `fleet bench-live` prints.
    pub fn text(&self) -> String {
        let mut o = String::new();
        let mut q = |name: &str, x: &Quantiles| {
            let _ = writeln!(
                o,
                "{name:<34} {:>7} {} {} {}",
                x.samples,
                cell(x.p50_ms, 9, 3),
                cell(x.p99_ms, 9, 3),
                cell(x.max_ms, 9, 3)
            );
        };
        q(
            "pose to command (real time)",
            &self.realtime.pose_to_command,
        );
        q("Nash round (real time)", &self.realtime.nash_round);
        let live = &self.realtime;
        let head = format!(
            "{:<34} {:>7} {:>9} {:>9} {:>9}\n",
            "ms", "n", "p50", "p99", "max"
        );
        let _ = writeln!(
            o,
            "real time: {} commands, {} rounds per step, {} late plans, {} late steps",
            live.steps,
            cell(live.mean_rounds_per_step, 0, 2),
            live.late_plans,
            live.late_steps
        );
        let _ = writeln!(
            o,
            "stepped run {:.2} s, lockstep run {:.2} s: {:.1} times slower",
            self.stepped_seconds,
            self.lockstep_seconds,
            self.stepped_seconds / self.lockstep_seconds
        );
        head + &o
    }
}

/// `bench-live`: a real-time `fleet up` of the scenario measured from its recording, then a
/// stepped one timed against the lockstep world's run of the same steps.
pub fn live(
    s: &Scenario,
    file: &Path,
    steps: Option<u64>,
    out: &Path,
    net: interfaces::cli::NetArgs,
    stop: &Arc<AtomicBool>,
) -> Result<LiveReport, LiveBenchError> {
    let steps = steps.unwrap_or(u64::from(s.steps));
    let (design, d) = design_file(s, file, out)?;
    let cfg = |clock: Clock, dir: &str| {
        launcher::UpConfig::bench(
            file.to_path_buf(),
            design.clone(),
            out.join(dir),
            clock,
            steps,
            net.clone(),
        )
    };
    let mut dead = Vec::new();
    tracing::info!("real-time run, {steps} steps");
    let rt = launcher::run(&cfg(Clock::Realtime, "realtime"), s, Arc::clone(stop))?;
    dead.extend(rt.dead);
    let rec = recorder::read::load(&rt.recording)?;
    let keys = recorder::convert::keys_of(&rec);
    let realtime = bench_live::analyse(
        &keys,
        rec.messages
            .iter()
            .map(|m| (m.topic.as_str(), m.log_time, m.data.as_slice())),
    );
    tracing::info!("stepped run, {steps} steps");
    let st = launcher::run(&cfg(Clock::Stepped, "stepped"), s, Arc::clone(stop))?;
    dead.extend(st.dead);
    let certified = d.certified(s);
    let t0 = Instant::now();
    lab::world::run_method(s, &certified, Method::Adrfc, steps, |_, _| {})?;
    Ok(LiveReport {
        steps,
        realtime,
        stepped_seconds: st.run_seconds,
        lockstep_seconds: t0.elapsed().as_secs_f64(),
        dead,
    })
}

/// `bench-robust`: for each pose delay, `runs` real-time `fleet up` runs of the scenario in
/// `file`, judged by the report's convergence rule; writes `<out>/robust.md` and
/// `<out>/robust.json` and returns the table.
pub fn robust(
    file: &Path,
    runs: usize,
    delays: &[f64],
    steps: Option<u64>,
    out: &Path,
    net: interfaces::cli::NetArgs,
    stop: &Arc<AtomicBool>,
) -> Result<String, LiveBenchError> {
    if delays
        .iter()
        .any(|d| !(d.is_finite() && *d >= 0.0 && *d < 1.0))
        || runs == 0
    {
        return Err(LiveBenchError::Input(
            "--delays must be in [0, 1) s and --runs at least 1".into(),
        ));
    }
    let text = std::fs::read_to_string(file).map_err(io(file))?;
    let s = Scenario::from_file(file)?;
    let steps = steps.unwrap_or(u64::from(s.steps));
    // A run converges only with the rule's hold left after its convergence step, so a shorter
    // run could never count as converged.
    let needed = 2 * u64::from(s.experiment.convergence_hold);
    if steps < needed {
        return Err(LiveBenchError::Input(format!(
            "--steps {steps} cannot show convergence: the rule needs E_f below the threshold for {} steps (experiment.convergence_hold of {}) after the convergence step; give at least {needed}",
            s.experiment.convergence_hold,
            file.display()
        )));
    }
    let (design, _) = design_file(&s, file, out)?;
    let mut rows: Vec<DelayRow> = Vec::new();
    for &delay in delays {
        let dir = out.join(format!("delay-{:.0}ms", delay * 1e3));
        let scenario = bench_robust::write_scenario(&dir, &text, delay).map_err(io(&dir))?;
        let sd = Scenario::from_file(&scenario)?;
        let mut results = Vec::new();
        for run in 0..runs {
            if stop.load(Ordering::Relaxed) {
                return Err(LiveBenchError::Interrupted);
            }
            let cfg = launcher::UpConfig::bench(
                scenario.clone(),
                design.clone(),
                dir.join(format!("run{run}")),
                Clock::Realtime,
                steps,
                net.clone(),
            );
            let o = launcher::run(&cfg, &sd, Arc::clone(stop))?;
            let rec = recorder::read::load(&o.recording)?;
            let r = lab::report::of_recording(&sd, &rec);
            let e = &r.series.e_f;
            let mut tail = e[e.len() * 3 / 4..].to_vec();
            tail.sort_by(f64::total_cmp);
            let tail_median = tail.get(tail.len() / 2).copied().unwrap_or(f64::NAN);
            tracing::info!(
                "pose delay {:.0} ms, run {}/{runs}: {}, E_f over the last quarter {tail_median:.4} (median){}",
                delay * 1e3,
                run + 1,
                r.convergence_at
                    .map_or("did not converge".into(), |k| format!("converged at step {k}")),
                if o.dead.is_empty() {
                    String::new()
                } else {
                    format!("; {}", o.dead.join("; "))
                }
            );
            results.push((r.convergence_at, tail_median, o.dead));
        }
        rows.push(bench_robust::row(delay, results));
    }
    let table = bench_robust::table(&rows, &s.name, steps);
    let md = out.join("robust.md");
    std::fs::write(&md, &table).map_err(io(&md))?;
    let json = out.join("robust.json");
    let body = serde_json::to_string_pretty(&rows).map_err(|e| LiveBenchError::Io {
        path: json.clone(),
        source: e.into(),
    })?;
    std::fs::write(&json, body).map_err(io(&json))?;
    Ok(table)
}
