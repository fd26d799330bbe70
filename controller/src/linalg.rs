//! Small dense linear-algebra helpers on `faer::Mat<f64>`.

use faer::linalg::solvers::DenseSolveCore;
use faer::{Mat, Side};

/// Builds a matrix from rows.
pub fn from_rows(rows: &[&[f64]]) -> Mat<f64> {
    let r = rows.len();
    let c = rows.first().map_or(0, |x| x.len());
    Mat::from_fn(r, c, |i, j| rows[i][j])
}

/// Row-major nested vectors (the JSON layout of design.json).
pub fn to_rows(m: &Mat<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows())
        .map(|i| (0..m.ncols()).map(|j| m[(i, j)]).collect())
        .collect()
}

pub fn eye(n: usize) -> Mat<f64> {
    Mat::identity(n, n)
}

pub fn diag(d: &[f64]) -> Mat<f64> {
    Mat::from_fn(d.len(), d.len(), |i, j| if i == j { d[i] } else { 0.0 })
}

pub fn t(a: &Mat<f64>) -> Mat<f64> {
    a.transpose().to_owned()
}

pub fn scale(s: f64, a: &Mat<f64>) -> Mat<f64> {
    Mat::from_fn(a.nrows(), a.ncols(), |i, j| s * a[(i, j)])
}

/// (a + a') / 2
pub fn sym(a: &Mat<f64>) -> Mat<f64> {
    Mat::from_fn(a.nrows(), a.ncols(), |i, j| 0.5 * (a[(i, j)] + a[(j, i)]))
}

/// Kronecker product a (x) b.
pub fn kron(a: &Mat<f64>, b: &Mat<f64>) -> Mat<f64> {
    let (br, bc) = (b.nrows(), b.ncols());
    Mat::from_fn(a.nrows() * br, a.ncols() * bc, |i, j| {
        a[(i / br, j / bc)] * b[(i % br, j % bc)]
    })
}

/// Inverse through an LU factorisation with partial pivoting.
pub fn inv(a: &Mat<f64>) -> Mat<f64> {
    a.partial_piv_lu().inverse()
}

/// Largest absolute entry.
pub fn max_abs(a: &Mat<f64>) -> f64 {
    let mut m = 0.0f64;
    for j in 0..a.ncols() {
        for i in 0..a.nrows() {
            m = m.max(a[(i, j)].abs());
        }
    }
    m
}

/// Eigenvalues of the symmetric part of `a`, ascending. NaN entries give NaN eigenvalues.
pub fn sym_eigvals(a: &Mat<f64>) -> Vec<f64> {
    if a.nrows() == 0 {
        return Vec::new();
    }
    if max_abs(a).is_nan() {
        return vec![f64::NAN; a.nrows()];
    }
    sym(a)
        .self_adjoint_eigenvalues(Side::Lower)
        .unwrap_or_else(|_| vec![f64::NAN; a.nrows()])
}

pub fn max_eig(a: &Mat<f64>) -> f64 {
    sym_eigvals(a).last().copied().unwrap_or(f64::NAN)
}

pub fn min_eig(a: &Mat<f64>) -> f64 {
    sym_eigvals(a).first().copied().unwrap_or(f64::NAN)
}

/// Spectral radius max |eig(a)| of a square matrix.
pub fn spectral_radius(a: &Mat<f64>) -> f64 {
    if max_abs(a).is_nan() {
        return f64::NAN;
    }
    match a.eigenvalues() {
        Ok(ev) => ev.iter().map(|z| z.norm()).fold(0.0, f64::max),
        Err(_) => f64::NAN,
    }
}

/// Symmetric square root of a positive semidefinite matrix (negative eigenvalues from rounding
/// are clipped to zero).
pub fn sqrt_psd(a: &Mat<f64>) -> Mat<f64> {
    let n = a.nrows();
    match sym(a).self_adjoint_eigen(Side::Lower) {
        Ok(e) => {
            let u = e.U();
            let s = e.S().column_vector();
            Mat::from_fn(n, n, |i, j| {
                (0..n)
                    .map(|k| u[(i, k)] * s[k].max(0.0).sqrt() * u[(j, k)])
                    .sum()
            })
        }
        Err(_) => Mat::from_fn(n, n, |_, _| f64::NAN),
    }
}

/// The positive semidefinite part of a symmetric matrix: its eigen-decomposition with the
/// negative eigenvalues set to zero.
pub fn psd_part(a: &Mat<f64>) -> Mat<f64> {
    let n = a.nrows();
    match sym(a).self_adjoint_eigen(Side::Lower) {
        Ok(e) => {
            let u = e.U();
            let s = e.S().column_vector();
            Mat::from_fn(n, n, |i, j| {
                (0..n).map(|k| u[(i, k)] * s[k].max(0.0) * u[(j, k)]).sum()
            })
        }
        Err(_) => Mat::from_fn(n, n, |_, _| f64::NAN),
    }
}

/// Solves the discrete Lyapunov equation A' X A - X + Q = 0 exactly, through the Kronecker form
/// (I - A' (x) A') vec(X) = vec(Q). Meant for the 3x3 systems of this crate.
pub fn dlyap(a: &Mat<f64>, q: &Mat<f64>) -> Mat<f64> {
    let n = a.nrows();
    let at = t(a);
    let lhs = &eye(n * n) - &kron(&at, &at);
    // Column-major vec: vec(A' X A) = (A' (x) A') vec(X).
    let rhs = Mat::from_fn(n * n, 1, |k, _| q[(k % n, k / n)]);
    let x = lhs.partial_piv_lu().inverse() * rhs;
    sym(&Mat::from_fn(n, n, |i, j| x[(i + j * n, 0)]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kron_and_lyapunov() {
        let a = from_rows(&[&[0.5, 0.1], &[0.0, 0.8]]);
        let q = from_rows(&[&[2.0, 0.3], &[0.3, 1.0]]);
        let x = dlyap(&a, &q);
        let res = &(&(&t(&a) * &x) * &a) - &x;
        let res = &res + &q;
        assert!(max_abs(&res) < 1e-12);
        let k = kron(&eye(2), &a);
        assert_eq!(k[(2, 2)], 0.5);
        assert_eq!(k[(3, 3)], 0.8);
        assert_eq!(k[(0, 2)], 0.0);
        assert!((spectral_radius(&a) - 0.8).abs() < 1e-12);
        let s = sqrt_psd(&q);
        assert!(max_abs(&(&(&s * &s) - &q)) < 1e-12);
    }
}
