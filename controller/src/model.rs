//! The tracking-error model (5) of the paper, linearised at the reference velocities.

use crate::linalg::from_rows;
use faer::Mat;

/// Matrices of (5): phi_e(k+1) = A_e phi_e(k) + B_e u_e(k) + B_f f_d(k), y_e = C_e phi_e, with
/// B_f = B_e H1, and H2 = [0 0 1] selecting the heading error in the cost (14).
#[derive(Debug, Clone)]
pub struct ErrorModel {
    pub ts: f64,
    pub v_v: f64,
    pub w_v: f64,
    pub a_e: Mat<f64>,
    pub b_e: Mat<f64>,
    pub h1: Mat<f64>,
    pub b_f: Mat<f64>,
    pub c_e: Mat<f64>,
    pub h2: Mat<f64>,
}

impl ErrorModel {
    /// B_f = B_e H1 as a 3-vector ([0, 0, -Ts] for (5)): the one place the online code takes it
    /// from.
    pub fn b_f_vec(&self) -> [f64; 3] {
        [self.b_f[(0, 0)], self.b_f[(1, 0)], self.b_f[(2, 0)]]
    }

    /// Eq. (5): A_e = [1, Ts w_v, 0; -Ts w_v, 1, Ts v_v; 0, 0, 1], B_e = [Ts, 0; 0, 0; 0, Ts],
    /// H1 = [0; -1], B_f = B_e H1, C_e = I.
    pub fn eq5(ts: f64, v_v: f64, w_v: f64) -> ErrorModel {
        let a_e = from_rows(&[
            &[1.0, ts * w_v, 0.0],
            &[-ts * w_v, 1.0, ts * v_v],
            &[0.0, 0.0, 1.0],
        ]);
        let b_e = from_rows(&[&[ts, 0.0], &[0.0, 0.0], &[0.0, ts]]);
        let h1 = from_rows(&[&[0.0], &[-1.0]]);
        let b_f = &b_e * &h1;
        ErrorModel {
            ts,
            v_v,
            w_v,
            a_e,
            b_e,
            h1,
            b_f,
            c_e: Mat::identity(3, 3),
            h2: from_rows(&[&[0.0, 0.0, 1.0]]),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn paper_matrices_by_hand() {
        // Ts = 0.05, v_v = 4 pi / 25, w_v = 2 pi / 25.
        let m = ErrorModel::eq5(0.05, 4.0 * PI / 25.0, 2.0 * PI / 25.0);
        let tw = 0.05 * 2.0 * PI / 25.0; // 0.012566...
        let tv = 0.05 * 4.0 * PI / 25.0; // 0.025132...
        assert!((tw - 0.012_566_370_614_359_172).abs() < 1e-15);
        let close = |a: f64, b: f64| (a - b).abs() < 1e-16;
        assert!(close(m.a_e[(0, 1)], tw));
        assert!(close(m.a_e[(1, 0)], -tw));
        assert!(close(m.a_e[(1, 2)], tv));
        assert_eq!(m.a_e[(2, 2)], 1.0);
        assert_eq!(m.a_e[(2, 0)], 0.0);
        assert_eq!(m.b_e[(0, 0)], 0.05);
        assert_eq!(m.b_e[(2, 1)], 0.05);
        assert_eq!(m.b_e[(1, 0)], 0.0);
        // B_f = B_e H1 = [0, 0, -Ts]'.
        assert_eq!(
            (m.b_f[(0, 0)], m.b_f[(1, 0)], m.b_f[(2, 0)]),
            (0.0, 0.0, -0.05)
        );
        assert_eq!(m.c_e[(1, 1)], 1.0);
    }
}
