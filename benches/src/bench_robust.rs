//! `fleet bench-robust`: how robust the live stack is in real time. For each pose delay (a
//! `[faults]` link rule on the camera's poses, injected by the controllers), `runs` real-time
//! `fleet up` runs of the scenario, each judged from its recording by the report's convergence
//! rule: the share that converge, and the median and worst convergence step. The lockstep
//! Monte Carlo half of the robustness figures is `fleet sweep --monte-carlo`.

use serde::Serialize;
use std::path::Path;

/// One delay's runs.
#[derive(Debug, Clone, Serialize)]
pub struct DelayRow {
    /// The injected pose delay (s).
    pub delay: f64,
    pub runs: usize,
    pub converged: usize,
    /// Of the runs that converge: the median and the worst convergence step.
    pub median_step: Option<f64>,
    pub worst_step: Option<u64>,
    /// Per run: the convergence step (None: did not converge), the median E_f over its last
    /// quarter, and the components that died.
    pub steps: Vec<Option<u64>>,
    pub tail_median_e_f: Vec<f64>,
    pub failures: Vec<String>,
}

/// The scenario text with a pose delay of `delay` s on every robot (none for 0).
pub fn with_pose_delay(text: &str, delay: f64) -> String {
    if delay <= 0.0 {
        return text.to_owned();
    }
    format!(
        "{}\n\n# fleet bench-robust: every pose delayed by {delay} s.\n[[faults.links]]\nstream = \"pose\"\ndelay = {delay}\n",
        text.trim_end()
    )
}

/// Summarises the runs of one delay.
pub fn row(delay: f64, results: Vec<(Option<u64>, f64, Vec<String>)>) -> DelayRow {
    let mut conv: Vec<f64> = results
        .iter()
        .filter_map(|(k, _, _)| k.map(|k| k as f64))
        .collect();
    conv.sort_by(f64::total_cmp);
    DelayRow {
        delay,
        runs: results.len(),
        converged: conv.len(),
        median_step: crate::bench::quantile(&conv, 0.5),
        worst_step: conv.last().map(|k| *k as u64),
        steps: results.iter().map(|r| r.0).collect(),
        tail_median_e_f: results.iter().map(|r| r.1).collect(),
        failures: results.iter().flat_map(|r| r.2.clone()).collect(),
    }
}

/// The rows as a Markdown table.
pub fn table(rows: &[DelayRow], scenario: &str, steps: u64) -> String {
    let mut o = format!(
        "Real-time `fleet up` runs of `{scenario}` ({steps} steps each), every pose delayed by the camera link's `[faults]` rule; convergence by the report's rule (the scenario's threshold and hold).\n\n| pose delay | runs | converged | convergence step, median | worst | components that died |\n|---|---|---|---|---|---|\n"
    );
    for r in rows {
        o.push_str(&format!(
            "| {:.0} ms | {} | {} | {} | {} | {} |\n",
            r.delay * 1e3,
            r.runs,
            r.converged,
            r.median_step.map_or("-".into(), |m| format!("{m:.0}")),
            r.worst_step.map_or("-".into(), |w| w.to_string()),
            r.failures.len()
        ));
    }
    o
}

/// Writes a scenario copy with the delay next to the runs (the components read it).
pub fn write_scenario(dir: &Path, text: &str, delay: f64) -> std::io::Result<std::path::PathBuf> {
    std::fs::create_dir_all(dir)?;
    let p = dir.join("scenario.toml");
    std::fs::write(&p, with_pose_delay(text, delay))?;
    Ok(p)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_delayed_scenario_validates_and_injects_the_delay() {
        let text = include_str!("../../scenarios/paper.toml");
        let s = interfaces::config::Scenario::from_toml_str(&with_pose_delay(text, 0.02), "x.toml")
            .unwrap();
        assert_eq!(s.faults.links.len(), 1);
        assert_eq!(s.faults.links[0].delay.get(), 0.02);
        assert_eq!(with_pose_delay(text, 0.0), text);
        let r = row(
            0.02,
            vec![
                (Some(120), 0.01, vec![]),
                (None, 0.2, vec![]),
                (Some(100), 0.01, vec![]),
            ],
        );
        assert_eq!((r.runs, r.converged, r.worst_step), (3, 2, Some(120)));
    }
}
