//! Certificates: numbers computed from a design that accept or refuse it, each with its bound
//! and margin.

use super::problems::{die_error_matrix, DieMatrices};
use controller::linalg::{eye, inv, kron, max_abs, max_eig, spectral_radius, sqrt_psd, t};
use controller::model::ErrorModel;
use faer::Mat;
use serde::Serialize;

/// One certificate: `value` compared with `bound`.
#[derive(Debug, Clone, Serialize)]
pub struct Certificate {
    pub name: String,
    /// What is certified, in words.
    pub what: String,
    pub value: f64,
    pub bound: f64,
    /// `<` (strict) or `<=`.
    pub relation: &'static str,
    /// bound - value (positive when it holds).
    pub margin: f64,
    /// Rounding allowance for `<=` certificates that hold with equality in exact arithmetic.
    pub tolerance: f64,
    pub passed: bool,
}

impl Certificate {
    fn strict(name: String, what: String, value: f64, bound: f64) -> Certificate {
        Certificate {
            name,
            what,
            value,
            bound,
            relation: "<",
            margin: bound - value,
            tolerance: 0.0,
            passed: value < bound,
        }
    }

    fn at_most(name: String, what: String, value: f64, bound: f64, tolerance: f64) -> Certificate {
        Certificate {
            name,
            what,
            value,
            bound,
            relation: "<=",
            margin: bound - value,
            tolerance,
            passed: value <= bound + tolerance,
        }
    }
}

/// The pieces a design is certified on.
#[derive(Debug, Clone, Copy)]
pub struct Candidate<'a> {
    pub k: &'a Mat<f64>,
    pub h: &'a Mat<f64>,
    pub p3: &'a Mat<f64>,
    pub p4: &'a Mat<f64>,
}

/// Everything the certificates need besides the candidate.
#[derive(Debug, Clone, Copy)]
pub struct Context<'a> {
    pub model: &'a ErrorModel,
    pub die: &'a DieMatrices,
    pub m: &'a Mat<f64>,
    pub lambdas: &'a [f64],
    pub q: &'a Mat<f64>,
    pub r: &'a Mat<f64>,
    /// Half-widths min(u_max_j, -u_min_j) of U.
    pub half_widths: [f64; 2],
    /// Room left on each input for the compensation term of (15).
    pub input_margins: [f64; 2],
}

/// Spectral radius of the DIE error system (11)-(12) for every lambda_i: each must be < 1.
pub fn die_stability(ctx: &Context, h: &Mat<f64>, prefix: &str) -> Vec<Certificate> {
    ctx.lambdas
        .iter()
        .enumerate()
        .map(|(i, &l)| {
            let rho = spectral_radius(&die_error_matrix(ctx.model, ctx.die, h, l));
            Certificate::strict(
                format!("{prefix}die_spectral_radius[lambda_{}={l:.4}]", i + 1),
                "spectral radius of the DIE estimation-error system (11)-(12)".into(),
                rho,
                1.0,
            )
        })
        .collect()
}

/// All certificates of a design.
pub fn certify(ctx: &Context, c: Candidate, prefix: &str) -> Vec<Certificate> {
    let m = ctx.model;
    let a_k = &m.a_e - &(&m.b_e * c.k);
    let mut out = die_stability(ctx, c.h, prefix);

    out.push(Certificate::strict(
        format!("{prefix}closed_loop_spectral_radius"),
        "spectral radius of A_e - B_e K".into(),
        spectral_radius(&a_k),
        1.0,
    ));

    // Invariance of E_tcs = {x : x'P3x <= 1} under x+ = (A_e - B_e K) x, the nominal closed loop
    // of (15): max over the boundary of x+'P3x+ = lambda_max(P3^-1/2 A_K' P3 A_K P3^-1/2).
    let s = sqrt_psd(c.p3);
    let s_inv = inv(&s);
    let gain = max_eig(&(&(&(&s_inv * &t(&a_k)) * c.p3) * &(&a_k * &s_inv)));
    out.push(Certificate::at_most(
        format!("{prefix}terminal_set_invariance"),
        "max of x+'P3 x+ over x'P3 x = 1 under the terminal controller (15)".into(),
        gain,
        1.0,
        0.0,
    ));

    // Input admissibility: inside E_tcs, |K_j x| <= sqrt(K_j W3 K_j'); with the compensation
    // margin it must stay within the half-width of U.
    let w3 = inv(c.p3);
    let cond = max_eig(c.p3) / controller::linalg::min_eig(c.p3);
    for j in 0..2 {
        let kj = Mat::from_fn(1, 3, |_, col| c.k[(j, col)]);
        let reach = (&(&kj * &w3) * &t(&kj))[(0, 0)].max(0.0).sqrt();
        out.push(Certificate::at_most(
            format!("{prefix}terminal_set_input_admissibility[u_e{}]", j + 1),
            format!(
                "max |K_{} x| over E_tcs plus the compensation margin {}, against the half-width of U",
                j + 1,
                ctx.input_margins[j]
            ),
            reach + ctx.input_margins[j],
            ctx.half_widths[j],
            // Sets built to touch the box (CM1's level set, the LMI optimum scaled onto it)
            // meet it with equality up to the rounding of W3 = P3^-1.
            16.0 * f64::EPSILON * cond * ctx.half_widths[j],
        ));
    }

    // Decrease condition (17) for the fleet under (15) (nominal: e_phi = 0, f_hat = 0):
    // I (x) (A_K'P4A_K - P4 + Q + K'RK) + M'M (x) H2'H2 <= 0.
    let n = ctx.m.nrows();
    let local = &(&(&(&t(&a_k) * c.p4) * &a_k) - c.p4) + &(ctx.q + &(&(&t(c.k) * ctx.r) * c.k));
    let h2h2 = &t(&m.h2) * &m.h2;
    let fleet = &kron(&eye(n), &local) + &kron(&(&t(ctx.m) * ctx.m), &h2h2);
    out.push(Certificate::at_most(
        format!("{prefix}decrease_17"),
        "largest eigenvalue of the fleet's decrease condition (17) under (15)".into(),
        max_eig(&fleet),
        0.0,
        1e-9 * max_abs(c.p4),
    ));
    out
}
