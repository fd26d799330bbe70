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
pub mod transform;

/// 3-vector helpers for the per-step maths.
pub type V3 = [f64; 3];
pub type V2 = [f64; 2];

pub(crate) fn mat_vec3(m: &faer::Mat<f64>, v: &V3) -> V3 {
    let mut o = [0.0; 3];
    for (i, oi) in o.iter_mut().enumerate() {
        *oi = (0..3).map(|j| m[(i, j)] * v[j]).sum();
    }
    o
}

pub(crate) fn add3(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

pub(crate) fn sub3(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub(crate) fn scale3(s: f64, a: V3) -> V3 {
    [s * a[0], s * a[1], s * a[2]]
}

/// B_e u for the error model (5): [Ts u1, 0, Ts u2].
pub(crate) fn b_e_u(m: &crate::model::ErrorModel, u: V2) -> V3 {
    let mut o = [0.0; 3];
    for (i, oi) in o.iter_mut().enumerate() {
        *oi = m.b_e[(i, 0)] * u[0] + m.b_e[(i, 1)] * u[1];
    }
    o
}
