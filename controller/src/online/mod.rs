//! The online section of Algorithm 1 (steps 3-7): error transform, observers (DIE and ESO),
//! IDMPC, terminal controller, Nash iteration, and the methods of Table I. Everything here is
//! sans-IO: time and inputs come in as values.

pub mod die;
pub mod eso;
pub mod methods;
pub mod mpc;
pub mod nash;
pub mod node;
#[cfg(test)]
pub(crate) mod oracle;
pub mod safety;
pub mod transform;

use nalgebra::{Matrix2x3, Matrix3, Matrix3x2, Vector2, Vector3};

/// The wire layout of 3- and 2-vectors (plans, states); the maths runs on nalgebra's
/// fixed-size types.
pub type V3 = [f64; 3];
pub type V2 = [f64; 2];

/// The error model (5) on fixed-size types, for the per-step maths of the observers and the
/// node (faer stays for the offline design and the condensed IDMPC matrices).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Model5 {
    pub a_e: Matrix3<f64>,
    pub b_e: Matrix3x2<f64>,
    /// B_f = B_e H1.
    pub b_f: Vector3<f64>,
}

impl Model5 {
    pub fn of(m: &crate::model::ErrorModel) -> Model5 {
        Model5 {
            a_e: fixed3(&m.a_e),
            b_e: Matrix3x2::from_fn(|i, j| m.b_e[(i, j)]),
            b_f: Vector3::from(m.b_f_vec()),
        }
    }

    /// One sample of (5), or of the prediction (19a) with its constant term d:
    /// A_e phi + B_e u + d.
    pub fn step(&self, phi: &Vector3<f64>, u: V2, d: &Vector3<f64>) -> Vector3<f64> {
        self.a_e * phi + self.b_e * Vector2::from(u) + d
    }
}

/// A 3 x 3 faer matrix as a fixed-size one.
pub fn fixed3(m: &faer::Mat<f64>) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| m[(i, j)])
}

/// A 2 x 3 faer matrix (the gain K) as a fixed-size one.
pub fn fixed23(m: &faer::Mat<f64>) -> Matrix2x3<f64> {
    Matrix2x3::from_fn(|i, j| m[(i, j)])
}
