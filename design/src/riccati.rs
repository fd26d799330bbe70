//! The terminal gain K of (15): discrete LQR of the error model (5) with weights Q and R.

use controller::linalg::{inv, max_abs, t};
use faer::Mat;

/// Solution of the discrete algebraic Riccati equation
/// X = A'XA - A'XB (R + B'XB)^-1 B'XA + Q, and the gain K = (R + B'XB)^-1 B'XA.
#[derive(Debug, Clone)]
pub struct Lqr {
    pub k: Mat<f64>,
    pub x: Mat<f64>,
    /// Doubling steps until the relative change fell below the tolerance.
    pub iterations: usize,
    /// max |DARE residual| / max |X|.
    pub relative_residual: f64,
}

#[derive(Debug, Clone, thiserror::Error)]
pub enum RiccatiError {
    #[error("the Riccati doubling iteration did not converge in {iterations} steps (relative change {change:e})")]
    NoConvergence { iterations: usize, change: f64 },
    #[error("the Riccati iteration produced a non-finite value (is (A, B) stabilisable?)")]
    NotFinite,
}

/// DARE residual A'XA - X - A'XB (R + B'XB)^-1 B'XA + Q.
pub fn dare_residual(
    a: &Mat<f64>,
    b: &Mat<f64>,
    q: &Mat<f64>,
    r: &Mat<f64>,
    x: &Mat<f64>,
) -> Mat<f64> {
    let at = t(a);
    let bt = t(b);
    let xa = x * a;
    let btxa = &bt * &xa;
    let s = r + &(&(&bt * x) * b);
    let corr = &(&t(&btxa) * &inv(&s)) * &btxa;
    &(&(&(&at * &xa) - x) - &corr) + q
}

/// Discrete LQR through the structure-preserving doubling algorithm (SDA), which converges
/// quadratically to the stabilising solution; the loop ends on a relative-change tolerance, and
/// the residual of the Riccati equation is reported.
pub fn dlqr(a: &Mat<f64>, b: &Mat<f64>, q: &Mat<f64>, r: &Mat<f64>) -> Result<Lqr, RiccatiError> {
    const TOL: f64 = 1e-14;
    const MAX_STEPS: usize = 200;
    let n = a.nrows();
    let eye = Mat::<f64>::identity(n, n);
    let mut ak = a.clone();
    let mut gk = &(b * &inv(r)) * &t(b);
    let mut hk = q.clone();
    let mut change = f64::INFINITY;
    for step in 1..=MAX_STEPS {
        let winv = inv(&(&eye + &(&gk * &hk)));
        let ak_winv = &ak * &winv;
        let a_next = &ak_winv * &ak;
        let g_next = &gk + &(&(&ak_winv * &gk) * &t(&ak));
        let h_next = &hk + &(&(&(&t(&ak) * &hk) * &winv) * &ak);
        change = max_abs(&(&h_next - &hk)) / max_abs(&h_next).max(f64::MIN_POSITIVE);
        ak = a_next;
        gk = g_next;
        hk = h_next;
        if !max_abs(&hk).is_finite() {
            return Err(RiccatiError::NotFinite);
        }
        if change <= TOL {
            let x = controller::linalg::sym(&hk);
            let s = r + &(&(&t(b) * &x) * b);
            let k = &inv(&s) * &(&(&t(b) * &x) * a);
            let relative_residual = max_abs(&dare_residual(a, b, q, r, &x)) / max_abs(&x);
            return Ok(Lqr {
                k,
                x,
                iterations: step,
                relative_residual,
            });
        }
    }
    Err(RiccatiError::NoConvergence {
        iterations: MAX_STEPS,
        change,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use controller::linalg::{diag, from_rows, spectral_radius};
    use controller::model::ErrorModel;
    use std::f64::consts::PI;

    /// Plain value iteration of the Riccati recursion, run until it stops changing.
    fn value_iteration(
        a: &Mat<f64>,
        b: &Mat<f64>,
        q: &Mat<f64>,
        r: &Mat<f64>,
    ) -> (Mat<f64>, usize) {
        let mut x = q.clone();
        for it in 0..100_000 {
            // Symmetrised each step: rounding otherwise feeds an unstable antisymmetric mode.
            let next = controller::linalg::sym(&(&dare_residual(a, b, q, r, &x) + &x));
            let d = max_abs(&(&next - &x)) / max_abs(&next);
            x = next;
            if d < 1e-14 {
                return (x, it);
            }
        }
        panic!("value iteration did not converge");
    }

    #[test]
    fn doubling_matches_value_iteration_on_the_paper_model() {
        let m = ErrorModel::eq5(0.05, 4.0 * PI / 25.0, 2.0 * PI / 25.0);
        let q = diag(&[5000.0, 5000.0, 100.0]);
        let r = diag(&[20.0, 20.0]);
        let lqr = dlqr(&m.a_e, &m.b_e, &q, &r).unwrap();
        let (x_vi, _) = value_iteration(&m.a_e, &m.b_e, &q, &r);
        let rel = max_abs(&(&lqr.x - &x_vi)) / max_abs(&x_vi);
        assert!(rel < 1e-9, "relative difference {rel}");
        assert!(lqr.relative_residual < 1e-12, "{}", lqr.relative_residual);
        assert!(lqr.iterations < 40);
        let s = &r + &(&(&t(&m.b_e) * &x_vi) * &m.b_e);
        let k_vi = &inv(&s) * &(&(&t(&m.b_e) * &x_vi) * &m.a_e);
        assert!(max_abs(&(&lqr.k - &k_vi)) < 1e-7);
        let closed = &m.a_e - &(&m.b_e * &lqr.k);
        assert!(spectral_radius(&closed) < 1.0);
        // The printed K is close to, but not exactly, this gain.
        let printed = from_rows(&[&[10.7664, -1.1841, -0.0906], &[-0.1636, 14.1103, 3.9854]]);
        let diff = max_abs(&(&lqr.k - &printed));
        assert!(
            diff > 1e-3 && diff < 0.3 * max_abs(&printed),
            "diff {diff}, K = {:?}",
            lqr.k
        );
    }

    #[test]
    fn scalar_case_by_hand() {
        // a = 1, b = 1, q = 1, r = 1: x^2 - x - 1 = 0, x = (1 + sqrt 5) / 2, k = x / (1 + x).
        let one = from_rows(&[&[1.0]]);
        let lqr = dlqr(&one, &one, &one, &one).unwrap();
        let x = (1.0 + 5f64.sqrt()) / 2.0;
        assert!((lqr.x[(0, 0)] - x).abs() < 1e-13);
        assert!((lqr.k[(0, 0)] - x / (1.0 + x)).abs() < 1e-13);
    }
}
