//! Eq. (3), the tracking error in the robot frame, and the inverse map of Algorithm 1 step 7.

use super::{V2, V3};
use interfaces::angle::wrap;

/// Eq. (3): phi_e = R(theta_a) (V - A), with theta_e wrapped to (-pi, pi].
pub fn tracking_error(vmr: V3, robot: V3) -> V3 {
    let (dx, dy) = (vmr[0] - robot[0], vmr[1] - robot[1]);
    let (s, c) = robot[2].sin_cos();
    [c * dx + s * dy, -s * dx + c * dy, wrap(vmr[2] - robot[2])]
}

/// The robot's actuator limits |v_a| <= v_max, |w_a| <= w_max.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActuatorLimits {
    pub v_max: f64,
    pub w_max: f64,
}

/// Result of the inverse map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Actuation {
    pub v: f64,
    pub w: f64,
    /// The actuator limits cut the command (docs/src/paper/experiment.md, item 8: U allows v_a above 0.7 m/s).
    pub saturated: bool,
}

/// Algorithm 1 step 7: u_e = [v_v cos(theta_e_hat) - v_a, w_v - w_a], solved for (v_a, w_a),
/// then the actuator limits applied. A non-finite u_e gives a stop (0, 0), never a NaN command.
pub fn inverse_map(
    u_e: V2,
    v_v: f64,
    w_v: f64,
    theta_e_hat: f64,
    lim: ActuatorLimits,
) -> Actuation {
    let v = v_v * theta_e_hat.cos() - u_e[0];
    let w = w_v - u_e[1];
    if !(v.is_finite() && w.is_finite()) {
        return Actuation {
            v: 0.0,
            w: 0.0,
            saturated: true,
        };
    }
    let vc = v.clamp(-lim.v_max, lim.v_max);
    let wc = w.clamp(-lim.w_max, lim.w_max);
    Actuation {
        v: vc,
        w: wc,
        saturated: vc != v || wc != w,
    }
}

/// The u_e that an applied (v_a, w_a) realises, used to propagate the observers with what the
/// robot was actually told to do.
pub fn realised_u_e(v_a: f64, w_a: f64, v_v: f64, w_v: f64, theta_e_hat: f64) -> V2 {
    [v_v * theta_e_hat.cos() - v_a, w_v - w_a]
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn error_in_the_robot_frame() {
        // Robot at the origin facing +y; VMR 1 m ahead of it: x_e = 1, y_e = 0.
        let e = tracking_error([0.0, 1.0, PI / 2.0], [0.0, 0.0, PI / 2.0]);
        assert!((e[0] - 1.0).abs() < 1e-15 && e[1].abs() < 1e-15 && e[2] == 0.0);
        // VMR to the robot's left: y_e > 0.
        let e = tracking_error([-1.0, 0.0, 0.0], [0.0, 0.0, PI / 2.0]);
        assert!(e[0].abs() < 1e-15 && (e[1] - 1.0).abs() < 1e-15);
        // Heading difference wraps.
        let e = tracking_error([0.0, 0.0, 3.0], [0.0, 0.0, -3.0]);
        assert!((e[2] - (6.0 - 2.0 * PI)).abs() < 1e-12);
    }

    #[test]
    fn inverse_map_and_limits() {
        let lim = ActuatorLimits {
            v_max: 0.7,
            w_max: 3.0,
        };
        let a = inverse_map([0.1, -0.2], 0.5, 0.25, 0.0, lim);
        assert!((a.v - 0.4).abs() < 1e-15 && (a.w - 0.45).abs() < 1e-15 && !a.saturated);
        let u = realised_u_e(a.v, a.w, 0.5, 0.25, 0.0);
        assert!((u[0] - 0.1).abs() < 1e-15 && (u[1] + 0.2).abs() < 1e-15);
        // u_e1 = -0.5487 (inside U) asks for v_a = 1.05 m/s: the limit applies.
        let a = inverse_map([-0.5487, 0.0], 0.5027, 0.25, 0.0, lim);
        assert!(a.saturated && a.v == 0.7);
        let a = inverse_map([f64::NAN, 0.0], 0.5, 0.25, 0.0, lim);
        assert_eq!((a.v, a.w), (0.0, 0.0));
    }
}
