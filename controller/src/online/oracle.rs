//! Test oracles for the online core, written from the paper's equations on plain arrays and
//! independent of the condensed matrices of `mpc.rs`: the error model (5) stepped one sample at
//! a time, the cost (14) summed along that simulation, the discrete Riccati equation solved by
//! value iteration, and a hand-made certified design on the paper scenario.

use crate::certified::Certified;
use crate::linalg::{diag, from_rows};
use faer::Mat;
use interfaces::config::Scenario;

pub type M3 = [[f64; 3]; 3];

/// The paper scenario (Section IV).
pub fn paper() -> Scenario {
    Scenario::from_file(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/paper.toml"
    ))
    .expect("scenarios/paper.toml")
}

/// A (5) and B_e of (5), written out from the equation.
pub fn model(ts: f64, v_v: f64, w_v: f64) -> (M3, [[f64; 2]; 3]) {
    (
        [
            [1.0, ts * w_v, 0.0],
            [-ts * w_v, 1.0, ts * v_v],
            [0.0, 0.0, 1.0],
        ],
        [[ts, 0.0], [0.0, 0.0], [0.0, ts]],
    )
}

/// One sample of (5) with a constant term d: A phi + B u + d.
pub fn step(a: &M3, b: &[[f64; 2]; 3], phi: [f64; 3], u: [f64; 2], d: [f64; 3]) -> [f64; 3] {
    let mut o = [0.0; 3];
    for i in 0..3 {
        o[i] =
            (0..3).map(|j| a[i][j] * phi[j]).sum::<f64>() + b[i][0] * u[0] + b[i][1] * u[1] + d[i];
    }
    o
}

pub fn quad3(m: &M3, x: [f64; 3]) -> f64 {
    (0..3)
        .map(|i| (0..3).map(|j| x[i] * m[i][j] * x[j]).sum::<f64>())
        .sum()
}

/// The decision-dependent part of (14) by simulation of (5): sum_{l=1}^{P-1} (|phi|_Q^2 +
/// (s_l - m_ii theta(k+l))^2) + |phi(k+P)|_P4^2 + sum_{l=0}^{P-1} |u|_R^2.
#[allow(clippy::too_many_arguments)]
pub fn cost(
    a: &M3,
    b: &[[f64; 2]; 3],
    q: &M3,
    r: [f64; 2],
    p4: &M3,
    m_ii: f64,
    phi0: [f64; 3],
    drift: [f64; 3],
    s: &[f64],
    u: &[[f64; 2]],
) -> f64 {
    let p = u.len();
    let mut phi = phi0;
    let mut j = 0.0;
    for (l, ul) in u.iter().enumerate() {
        j += r[0] * ul[0] * ul[0] + r[1] * ul[1] * ul[1];
        phi = step(a, b, phi, *ul, drift);
        if l + 1 < p {
            j += quad3(q, phi) + (s[l] - m_ii * phi[2]).powi(2);
        } else {
            j += quad3(p4, phi);
        }
    }
    j
}

fn mul(a: &M3, b: &M3) -> M3 {
    let mut o = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            o[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    o
}

fn tr(a: &M3) -> M3 {
    let mut o = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            o[i][j] = a[j][i];
        }
    }
    o
}

/// The stabilising solution of P = Q + A'PA - A'PB (R + B'PB)^-1 B'PA by value iteration from
/// P = Q, and the gain K = (R + B'PB)^-1 B'PA (u = -K phi).
pub fn dare(a: &M3, b: &[[f64; 2]; 3], q: &M3, r: [f64; 2]) -> (M3, [[f64; 3]; 2]) {
    let mut p = *q;
    let mut k = [[0.0; 3]; 2];
    for _ in 0..200_000 {
        // B'P (2x3), B'PB + R (2x2), B'PA (2x3).
        let mut btp = [[0.0; 3]; 2];
        for i in 0..2 {
            for j in 0..3 {
                btp[i][j] = (0..3).map(|m| b[m][i] * p[m][j]).sum();
            }
        }
        let mut s = [[0.0; 2]; 2];
        for i in 0..2 {
            for j in 0..2 {
                s[i][j] = (0..3).map(|m| btp[i][m] * b[m][j]).sum::<f64>();
            }
            s[i][i] += r[i];
        }
        let det = s[0][0] * s[1][1] - s[0][1] * s[1][0];
        let si = [
            [s[1][1] / det, -s[0][1] / det],
            [-s[1][0] / det, s[0][0] / det],
        ];
        let mut btpa = [[0.0; 3]; 2];
        for i in 0..2 {
            for j in 0..3 {
                btpa[i][j] = (0..3).map(|m| btp[i][m] * a[m][j]).sum();
            }
        }
        for i in 0..2 {
            for j in 0..3 {
                k[i][j] = si[i][0] * btpa[0][j] + si[i][1] * btpa[1][j];
            }
        }
        // Joseph form, P = Q + K'RK + (A - BK)'P(A - BK): it keeps P symmetric positive
        // definite in floating point, where the textbook form drifts off.
        let mut acl = *a;
        for i in 0..3 {
            for j in 0..3 {
                acl[i][j] -= b[i][0] * k[0][j] + b[i][1] * k[1][j];
            }
        }
        let cl = mul(&mul(&tr(&acl), &p), &acl);
        let mut next = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                let krk: f64 = (0..2).map(|m| k[m][i] * r[m] * k[m][j]).sum();
                next[i][j] = q[i][j] + krk + 0.5 * (cl[i][j] + cl[j][i]);
            }
        }
        let diff = (0..9).fold(0.0f64, |d, n| {
            d.max((next[n / 3][n % 3] - p[n / 3][n % 3]).abs())
        });
        p = next;
        if diff <= 1e-12 * (1.0 + p[0][0].abs()) {
            break;
        }
    }
    (p, k)
}

pub fn to_mat(m: &M3) -> Mat<f64> {
    from_rows(&[&m[0], &m[1], &m[2]])
}

/// A certified design for the scenario made by hand: K from the Riccati equation of (Q, R)
/// (the terminal controller (15)), P4 its solution, the DIE gain H = diag(0.32, 0.32, 0.34) and
/// the terminal set E_tcs = {x'P3x <= 1} with P3 = p3 I.
pub fn certified(s: &Scenario, p3: f64) -> (Certified, [[f64; 3]; 2], M3) {
    let (v_v, w_v) = s.reference.velocities();
    let (a, b) = model(s.sampling_period.get(), v_v, w_v);
    let qd = s.design.q.map(|x| x.get());
    let q = [[qd[0], 0.0, 0.0], [0.0, qd[1], 0.0], [0.0, 0.0, qd[2]]];
    let r = s.design.r.map(|x| x.get());
    let (p, k) = dare(&a, &b, &q, r);
    let p3m = diag(&[p3, p3, p3]);
    let c = Certified::new(
        s,
        from_rows(&[&k[0], &k[1]]),
        diag(&[0.32, 0.32, 0.34]),
        p3m.clone(),
        to_mat(&p),
        p3m,
        to_mat(&p),
    );
    (c, k, p)
}
