//! The Table II comparison metrics, computed from a run's series.
//!
//! The convergence rule: a run converges at step c when E_f is below the threshold at every
//! step from c to the end and at least `hold` steps remain from c (`experiment.
//! convergence_hold`). The validator requires the hold to cover the slowest disturbance's
//! period (each disturbance goes through all its phases below the threshold), not the joint
//! period of all of them; the paper scenario's 600 is that joint period (its sinusoids' 150
//! and 200 steps), so there every combination of their phases is seen. Otherwise a run has
//! not converged, even if its last steps happen to be small: a lull between disturbance peaks
//! is not convergence.

use crate::world::Series;
use interfaces::config::Scenario;
use interfaces::msg::{ControlMode, SafetyAction};
use serde::Serialize;

/// The convergence rule's parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Rule {
    /// E_f threshold (rad).
    pub threshold: f64,
    /// Steps that must remain below it after the convergence step.
    pub hold: u32,
    /// The robots' body radius (m), for the separation figures.
    pub body_radius: f64,
}

impl Rule {
    pub fn of(s: &Scenario) -> Rule {
        Rule {
            threshold: s.experiment.convergence_threshold.get(),
            hold: s.experiment.convergence_hold,
            body_radius: s.robot_body.radius.get(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Metrics {
    /// Whether the run converged under the rule (the same as `convergence_step.is_some()`,
    /// spelled out for readers of the JSON).
    pub converged: bool,
    /// The rule's convergence step (None: not converged).
    pub convergence_step: Option<usize>,
    /// The first step from which E_f stays below the threshold to the end of the run, whether
    /// or not enough steps remain for the rule (None if the last step is above it).
    pub below_from: Option<usize>,
    pub rule: Rule,
    /// max E_f before the convergence step (over the whole run if it does not converge).
    pub transient_peak: f64,
    /// max E_f from the convergence step on (None if it does not converge).
    pub steady_state_peak: Option<f64>,
    /// sqrt(mean over robots and steps of x_e^2 + y_e^2).
    pub rms_position_error: f64,
    /// sqrt(mean over robots and steps of theta_e^2).
    pub rms_heading_error: f64,
    /// max over robots and steps of |f_d(k) - f_hat(k)|.
    pub max_disturbance_error: f64,
    /// The same over the last quarter of the run, after the onsets' transients.
    pub max_disturbance_error_last_quarter: f64,
    pub mean_step_ms: f64,
    pub max_step_ms: f64,
    /// Mean number of Nash rounds per step.
    pub mean_nash_rounds: f64,
    /// Steps at which a robot's SOCP failed and a fallback input was used, summed over robots.
    pub fallbacks: u64,
    /// Steps at which a robot used the terminal controller (15), summed over robots.
    pub terminal_steps: u64,
    /// The smallest separation (centre distance minus two radii, m) between two robots over
    /// the run, from the poses of every step (None with one robot); negative: a contact.
    pub min_separation: Option<f64>,
    /// Where it was: (step index, robot id, robot id).
    pub closest: Option<(usize, u16, u16)>,
    /// Robot-steps in contact: summed over steps, the robots whose body overlaps another's.
    pub contact_robot_steps: u64,
    /// Robot-steps whose command the safety filter changed.
    pub filter_adjusted: u64,
    /// Robot-steps at which the safety filter stopped the robot (no safe command).
    pub filter_stops: u64,
}

/// Computes the metrics under the convergence rule.
pub fn compute(series: &Series, rule: Rule) -> Metrics {
    let e = &series.e_f;
    // Last step at or above the threshold (a NaN counts as above); E_f is below from the step
    // after it.
    let below_from = match e.iter().rposition(|&x| x.is_nan() || x >= rule.threshold) {
        None if !e.is_empty() => Some(0),
        None => None,
        Some(last) if last + 1 < e.len() => Some(last + 1),
        Some(_) => None,
    };
    let convergence_step = below_from.filter(|&c| e.len() - c >= rule.hold as usize);
    let max = |s: &[f64]| {
        s.iter()
            .copied()
            .filter(|x| !x.is_nan())
            .fold(0.0, f64::max)
    };
    let (transient_peak, steady_state_peak) = match convergence_step {
        Some(c) => (max(&e[..c]), Some(max(&e[c..]))),
        None => (max(e), None),
    };
    let mut pos = 0.0;
    let mut head = 0.0;
    let mut count = 0usize;
    let mut dmax = 0.0f64;
    let mut dmax_late = 0.0f64;
    let mut ms_sum = 0.0;
    let mut ms_max = 0.0f64;
    let mut rounds = 0.0;
    let mut fallbacks = 0;
    let mut terminal = 0;
    for r in &series.robots {
        let n = r.x_e.len();
        for k in 0..n {
            pos += r.x_e[k].powi(2) + r.y_e[k].powi(2);
            head += r.theta_e[k].powi(2);
            let de = (r.f_d[k] - r.f_hat[k]).abs();
            dmax = dmax.max(de);
            if 4 * k >= 3 * n {
                dmax_late = dmax_late.max(de);
            }
            ms_sum += r.step_ms[k];
            ms_max = ms_max.max(r.step_ms[k]);
            rounds += f64::from(r.nash_rounds[k]);
            fallbacks += u64::from(r.mode[k] == ControlMode::Fallback);
            terminal += u64::from(r.mode[k] == ControlMode::Terminal);
        }
        count += n;
    }
    let c = count.max(1) as f64;
    let xs: Vec<&[f64]> = series.robots.iter().map(|r| r.x.as_slice()).collect();
    let ys: Vec<&[f64]> = series.robots.iter().map(|r| r.y.as_slice()).collect();
    let sep = interfaces::body::of_series(&xs, &ys, rule.body_radius);
    let count_safety = |a: SafetyAction| {
        series
            .robots
            .iter()
            .map(|r| r.safety.iter().filter(|x| **x == a).count() as u64)
            .sum()
    };
    Metrics {
        converged: convergence_step.is_some(),
        convergence_step,
        below_from,
        rule,
        transient_peak,
        steady_state_peak,
        rms_position_error: (pos / c).sqrt(),
        rms_heading_error: (head / c).sqrt(),
        max_disturbance_error: dmax,
        max_disturbance_error_last_quarter: dmax_late,
        mean_step_ms: ms_sum / c,
        max_step_ms: ms_max,
        mean_nash_rounds: rounds / c,
        fallbacks,
        terminal_steps: terminal,
        min_separation: sep.min,
        closest: sep
            .at
            .map(|(k, a, b)| (k, series.robots[a].id, series.robots[b].id)),
        contact_robot_steps: sep.contact_robot_steps,
        filter_adjusted: count_safety(SafetyAction::Adjusted),
        filter_stops: count_safety(SafetyAction::Stopped),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn series(e_f: Vec<f64>) -> Series {
        Series {
            e_f,
            robots: Vec::new(),
        }
    }

    fn rule(hold: u32) -> Rule {
        Rule {
            threshold: 0.05,
            hold,
            body_radius: 0.177,
        }
    }

    #[test]
    fn convergence_step_and_peaks() {
        let e = vec![1.0, 1.4, 0.2, 0.04, 0.06, 0.03, 0.02, 0.01];
        let m = compute(&series(e.clone()), rule(3));
        assert_eq!((m.convergence_step, m.below_from), (Some(5), Some(5)));
        assert_eq!(m.transient_peak, 1.4);
        assert_eq!(m.steady_state_peak, Some(0.03));
        // Three steps below the threshold at the end are not enough for a hold of four.
        let m = compute(&series(e), rule(4));
        assert_eq!((m.convergence_step, m.below_from), (None, Some(5)));
        assert_eq!((m.transient_peak, m.steady_state_peak), (1.4, None));
        let m = compute(&series(vec![1.0, 0.5, 0.2]), rule(1));
        assert_eq!((m.convergence_step, m.below_from), (None, None));
        assert_eq!(m.transient_peak, 1.0);
        assert!(m.steady_state_peak.is_none());
        let m = compute(&series(vec![0.01, 0.02]), rule(2));
        assert_eq!(m.convergence_step, Some(0));
        assert_eq!(m.transient_peak, 0.0);
        // A NaN is never below the threshold and never a peak.
        let m = compute(&series(vec![f64::NAN, 0.3, 0.01, 0.01]), rule(2));
        assert_eq!(m.convergence_step, Some(2));
        assert_eq!(m.transient_peak, 0.3);
        assert_eq!(compute(&series(Vec::new()), rule(1)).convergence_step, None);
    }

    /// The artefact the rule removes: E_f that dips below the threshold only for the last
    /// steps of a run that is still oscillating.
    #[test]
    fn a_late_lull_is_not_convergence() {
        let e: Vec<f64> = (0..600)
            .map(|k| {
                if k < 570 {
                    0.06 + 0.01 * (k as f64 * 0.1).sin()
                } else {
                    0.04
                }
            })
            .collect();
        let m = compute(&series(e), rule(600));
        assert_eq!((m.convergence_step, m.below_from), (None, Some(570)));
    }
}
