//! A linear extended state observer (ESO) for CM3 and CM5: output injection on the measured
//! error states and an extended state for f_d on the heading channel, with both poles of the
//! heading channel at 1 - omega_o T_s (a documented scenario parameter, `online.eso_bandwidth`).

use super::{Model5, V2, V3};
use nalgebra::Vector3;

#[derive(Debug, Clone)]
pub struct Eso {
    pub phi_hat: Vector3<f64>,
    pub f_hat: f64,
    beta1: f64,
    beta2: f64,
}

impl Eso {
    /// Gains beta1 = 2 omega_o T_s and beta2 = omega_o^2 T_s place the heading channel's poles
    /// (theta_e(k+1) = theta_e + T_s u_e2 - T_s f_d) at the double root 1 - omega_o T_s.
    pub fn new(ts: f64, bandwidth: f64, phi_hat0: V3, f_hat0: f64) -> Eso {
        Eso {
            phi_hat: Vector3::from(phi_hat0),
            f_hat: f_hat0,
            beta1: 2.0 * bandwidth * ts,
            beta2: bandwidth * bandwidth * ts,
        }
    }

    /// The output injection beta1 (y_e(k) - phi_hat(k)) the next update adds to phi_hat.
    pub fn correction(&self, y: V3) -> Vector3<f64> {
        self.beta1 * (Vector3::from(y) - self.phi_hat)
    }

    /// One step with the measured y_e(k) and the applied u_e(k).
    pub fn update(&mut self, m: &Model5, y: V3, u_e: V2) {
        let innov = Vector3::from(y) - self.phi_hat;
        let pred = m.step(&self.phi_hat, u_e, &(self.f_hat * m.b_f));
        self.phi_hat = pred + self.correction(y);
        self.f_hat -= self.beta2 * innov[2];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ErrorModel;
    use std::f64::consts::PI;

    #[test]
    fn estimates_a_constant_disturbance() {
        let m = Model5::of(&ErrorModel::eq5(0.05, 4.0 * PI / 25.0, 2.0 * PI / 25.0));
        let mut eso = Eso::new(0.05, 5.0, [0.0; 3], 0.0);
        let mut phi = Vector3::new(0.05, 0.0, 0.1);
        for _ in 0..400 {
            let u = [-2.0 * phi[0], -2.0 * phi[2]];
            eso.update(&m, phi.into(), u);
            phi = m.step(&phi, u, &Vector3::new(0.0, 0.0, -0.05 * 0.3));
        }
        assert!((eso.f_hat - 0.3).abs() < 1e-6, "f_hat = {}", eso.f_hat);
    }
}
