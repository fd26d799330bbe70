//! The distributed intermediate estimator (DIE) of (9)-(10).

use super::{Model5, V2, V3};
use nalgebra::{Matrix3, Vector3};

/// One robot's DIE state: phi_hat(k) and delta_hat(k); f_hat(k) follows from them.
#[derive(Debug, Clone)]
pub struct Die {
    pub phi_hat: Vector3<f64>,
    pub delta_hat: f64,
    varpi: f64,
    b_f: Vector3<f64>,
}

/// A neighbour's contribution to the output correction: a_ij, y_ej(k) and y_hat_ej(k).
#[derive(Debug, Clone, Copy)]
pub struct NeighbourOutput {
    pub a_ij: f64,
    pub y: V3,
    pub y_hat: V3,
}

impl Die {
    /// Starts from phi_hat(0) and f_hat(0): delta_hat(0) = f_hat(0) - varpi B_f' phi_hat(0) by (9).
    pub fn new(m: &Model5, varpi: f64, phi_hat0: V3, f_hat0: f64) -> Die {
        let phi_hat = Vector3::from(phi_hat0);
        Die {
            phi_hat,
            delta_hat: f_hat0 - varpi * m.b_f.dot(&phi_hat),
            varpi,
            b_f: m.b_f,
        }
    }

    /// Third line of (10): f_hat = delta_hat + varpi B_f' phi_hat.
    pub fn f_hat(&self) -> f64 {
        self.delta_hat + self.varpi * self.b_f.dot(&self.phi_hat)
    }

    /// y_hat = C_e phi_hat (C_e = I).
    pub fn y_hat(&self) -> V3 {
        self.phi_hat.into()
    }

    /// The output correction of (10):
    /// Y_ei = sum_j a_ij ((y_i - y_hat_i) - (y_j - y_hat_j)) + g_i (y_i - y_hat_i).
    pub fn correction(y: V3, y_hat: V3, g_i: f64, neighbours: &[NeighbourOutput]) -> V3 {
        let own = Vector3::from(y) - Vector3::from(y_hat);
        let mut c = g_i * own;
        for n in neighbours {
            c += n.a_ij * (own - (Vector3::from(n.y) - Vector3::from(n.y_hat)));
        }
        c.into()
    }

    /// One step of (10) with the applied u_e(k) and the correction Y_ei(k):
    /// phi_hat(k+1) = A_e phi_hat + B_e u_e + B_f f_hat + H Y,
    /// delta_hat(k+1) = f_hat - varpi B_f'A_e phi_hat - varpi B_f'B_e u_e - varpi B_f'B_f f_hat.
    pub fn update(&mut self, m: &Model5, h: &Matrix3<f64>, u_e: V2, y_corr: V3) {
        let f_hat = self.f_hat();
        let a_phi = m.a_e * self.phi_hat;
        let b_u = m.b_e * nalgebra::Vector2::from(u_e);
        let hy = h * Vector3::from(y_corr);
        let (w, bf) = (self.varpi, self.b_f);
        self.delta_hat = f_hat - w * bf.dot(&a_phi) - w * bf.dot(&b_u) - w * bf.dot(&bf) * f_hat;
        self.phi_hat = (a_phi + b_u) + (f_hat * bf + hy);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ErrorModel;
    use std::f64::consts::PI;

    #[test]
    fn tracks_a_constant_disturbance_on_the_linear_model() {
        // One robot, g = 1, no neighbours, driven by the linear model (5) with f_d = 0.2.
        let m = Model5::of(&ErrorModel::eq5(0.05, 4.0 * PI / 25.0, 2.0 * PI / 25.0));
        let h = Matrix3::from_diagonal(&Vector3::new(0.32, 0.32, 0.34));
        let mut die = Die::new(&m, 70.0, [0.0; 3], 0.0);
        let mut phi = Vector3::new(0.1, -0.05, 0.2);
        for _ in 0..400 {
            let u = [-2.0 * phi[0], -2.0 * phi[2]];
            let y_corr = Die::correction(phi.into(), die.y_hat(), 1.0, &[]);
            die.update(&m, &h, u, y_corr);
            phi = m.step(&phi, u, &(0.2 * Vector3::new(0.0, 0.0, -0.05)));
        }
        assert!((die.f_hat() - 0.2).abs() < 1e-6, "f_hat = {}", die.f_hat());
        assert!((die.phi_hat - phi).iter().all(|e| e.abs() < 1e-6));
    }
}
