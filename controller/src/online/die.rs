//! The distributed intermediate estimator (DIE) of (9)-(10).

use super::{add3, b_e_u, mat_vec3, scale3, sub3, V2, V3};
use crate::model::ErrorModel;
use faer::Mat;

/// One robot's DIE state: phi_hat(k) and delta_hat(k); f_hat(k) follows from them.
#[derive(Debug, Clone)]
pub struct Die {
    pub phi_hat: V3,
    pub delta_hat: f64,
    varpi: f64,
    /// B_f as a vector.
    b_f: V3,
}

/// A neighbour's contribution to the output correction: a_ij, y_ej(k) and y_hat_ej(k).
#[derive(Debug, Clone, Copy)]
pub struct NeighbourOutput {
    pub a_ij: f64,
    pub y: V3,
    pub y_hat: V3,
}

fn dot3(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl Die {
    /// Starts from phi_hat(0) and f_hat(0): delta_hat(0) = f_hat(0) - varpi B_f' phi_hat(0) by (9).
    pub fn new(m: &ErrorModel, varpi: f64, phi_hat0: V3, f_hat0: f64) -> Die {
        let b_f = m.b_f_vec();
        Die {
            phi_hat: phi_hat0,
            delta_hat: f_hat0 - varpi * dot3(b_f, phi_hat0),
            varpi,
            b_f,
        }
    }

    /// Third line of (10): f_hat = delta_hat + varpi B_f' phi_hat.
    pub fn f_hat(&self) -> f64 {
        self.delta_hat + self.varpi * dot3(self.b_f, self.phi_hat)
    }

    /// y_hat = C_e phi_hat (C_e = I).
    pub fn y_hat(&self) -> V3 {
        self.phi_hat
    }

    /// The output correction of (10):
    /// Y_ei = sum_j a_ij ((y_i - y_hat_i) - (y_j - y_hat_j)) + g_i (y_i - y_hat_i).
    pub fn correction(y: V3, y_hat: V3, g_i: f64, neighbours: &[NeighbourOutput]) -> V3 {
        let own = sub3(y, y_hat);
        let mut c = scale3(g_i, own);
        for n in neighbours {
            c = add3(c, scale3(n.a_ij, sub3(own, sub3(n.y, n.y_hat))));
        }
        c
    }

    /// One step of (10) with the applied u_e(k) and the correction Y_ei(k):
    /// phi_hat(k+1) = A_e phi_hat + B_e u_e + B_f f_hat + H Y,
    /// delta_hat(k+1) = f_hat - varpi B_f'A_e phi_hat - varpi B_f'B_e u_e - varpi B_f'B_f f_hat.
    pub fn update(&mut self, m: &ErrorModel, h: &Mat<f64>, u_e: V2, y_corr: V3) {
        let f_hat = self.f_hat();
        let a_phi = mat_vec3(&m.a_e, &self.phi_hat);
        let b_u = b_e_u(m, u_e);
        let b_f_f = scale3(f_hat, self.b_f);
        let hy = mat_vec3(h, &y_corr);
        let w = self.varpi;
        let bf = self.b_f;
        self.delta_hat = f_hat - w * dot3(bf, a_phi) - w * dot3(bf, b_u) - w * dot3(bf, bf) * f_hat;
        self.phi_hat = add3(add3(a_phi, b_u), add3(b_f_f, hy));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn tracks_a_constant_disturbance_on_the_linear_model() {
        // One robot, g = 1, no neighbours, driven by the linear model (5) with f_d = 0.2.
        let m = ErrorModel::eq5(0.05, 4.0 * PI / 25.0, 2.0 * PI / 25.0);
        let h = crate::linalg::diag(&[0.32, 0.32, 0.34]);
        let mut die = Die::new(&m, 70.0, [0.0; 3], 0.0);
        let mut phi = [0.1, -0.05, 0.2];
        for _ in 0..400 {
            let u = [-2.0 * phi[0], -2.0 * phi[2]];
            let y_corr = Die::correction(phi, die.y_hat(), 1.0, &[]);
            die.update(&m, &h, u, y_corr);
            phi = add3(
                add3(mat_vec3(&m.a_e, &phi), b_e_u(&m, u)),
                scale3(0.2, [0.0, 0.0, -0.05]),
            );
        }
        assert!((die.f_hat() - 0.2).abs() < 1e-6, "f_hat = {}", die.f_hat());
        assert!(sub3(die.phi_hat, phi).iter().all(|e| e.abs() < 1e-6));
    }
}
