//! The Table II comparison metrics, computed from a run's series.

use crate::world::Series;
use interfaces::msg::ControlMode;
use serde::Serialize;

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Metrics {
    /// First step after which E_f stays below the threshold (None if never).
    pub convergence_step: Option<usize>,
    /// max E_f before the convergence step (over the whole run if it never converges).
    pub transient_peak: f64,
    /// max E_f from the convergence step on (NaN if it never converges).
    pub steady_state_peak: f64,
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
}

/// Computes the metrics; `threshold` is the convergence threshold on E_f.
pub fn compute(series: &Series, threshold: f64) -> Metrics {
    let e = &series.e_f;
    // Last step at or above the threshold; convergence is the step after it.
    let convergence_step = match e.iter().rposition(|&x| x.is_nan() || x >= threshold) {
        None => Some(0),
        Some(last) if last + 1 < e.len() => Some(last + 1),
        Some(_) => None,
    };
    let max = |s: &[f64]| s.iter().copied().fold(f64::NAN, f64::max);
    let (transient_peak, steady_state_peak) = match convergence_step {
        Some(c) => (if c == 0 { 0.0 } else { max(&e[..c]) }, max(&e[c..])),
        None => (max(e), f64::NAN),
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
    Metrics {
        convergence_step,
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

    #[test]
    fn convergence_step_and_peaks() {
        let m = compute(
            &series(vec![1.0, 1.4, 0.2, 0.04, 0.06, 0.03, 0.02, 0.01]),
            0.05,
        );
        assert_eq!(m.convergence_step, Some(5));
        assert_eq!(m.transient_peak, 1.4);
        assert_eq!(m.steady_state_peak, 0.03);
        let m = compute(&series(vec![1.0, 0.5, 0.2]), 0.05);
        assert_eq!(m.convergence_step, None);
        assert_eq!(m.transient_peak, 1.0);
        assert!(m.steady_state_peak.is_nan());
        let m = compute(&series(vec![0.01, 0.02]), 0.05);
        assert_eq!(m.convergence_step, Some(0));
    }
}
