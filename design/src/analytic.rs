//! Closed-form arguments about the log-det problems (13), (16) and (18): each states what the
//! problem is (bounded, unbounded, infeasible) from its data alone, with the numbers the
//! argument rests on, computed with plain matrix algebra (faer), never by the SDP solver. An
//! argument is returned only when its premises hold on the data; otherwise the solver runs
//! decide alone (see [`super::evidence`]).

use super::evidence::{Argument, Verdict};
use super::problems::{theta_13, DieMatrices, Options16};
use controller::linalg::{
    dlyap, eye, inv, max_abs, max_eig, min_eig, scale, spectral_radius, sym_eigvals, t,
};
use controller::model::ErrorModel;
use faer::Mat;

/// A matrix counts as of full column rank when its smallest singular value is at least this
/// fraction of its largest (eigenvalues of M'M are accurate to about 1e-16 of the largest, so
/// singular-value ratios down to 1e-8 are resolved).
const RANK_TOL: f64 = 1e-6;

/// sigma_min / sigma_max of a matrix with at least as many rows as columns.
fn singular_ratio(m: &Mat<f64>) -> f64 {
    let ev = sym_eigvals(&(&t(m) * m));
    let (lo, hi) = (ev.first().copied(), ev.last().copied());
    match (lo, hi) {
        (Some(lo), Some(hi)) if hi > 0.0 => (lo.max(0.0) / hi).sqrt(),
        _ => 0.0,
    }
}

fn stack(blocks: &[Mat<f64>]) -> Mat<f64> {
    let cols = blocks[0].ncols();
    let rows: usize = blocks.iter().map(|b| b.nrows()).sum();
    let mut out = Mat::zeros(rows, cols);
    let mut o = 0;
    for b in blocks {
        for i in 0..b.nrows() {
            for j in 0..cols {
                out[(o + i, j)] = b[(i, j)];
            }
        }
        o += b.nrows();
    }
    out
}

fn side_by_side(blocks: &[Mat<f64>]) -> Mat<f64> {
    t(&stack(&blocks.iter().map(t).collect::<Vec<_>>()))
}

/// Problem (13): max log det P1 s.t. Theta^i <= -tau I for every eigenvalue lambda_i of M.
///
/// Theta^i is affine in (P1, P2, W), so a direction d = (D, P2_d, W_d) along which the feasible
/// set is unbounded has Theta^i_lin(d) <= 0 for every i. The -eps I blocks are constant, so
/// their off-diagonal blocks A2'P2_d and A3'P2_d vanish: P2_d = 0 (A3 != 0). Th22 then reads
/// B_f'D B_f <= 0 with D >= 0 (-Th33 = D), so D B_f = 0, and Th12 = 0 gives C'W_d'B_f = 0. The
/// block [-D, A1'D - lambda_i C'W_d'; *, -D] <= 0 needs A1'D - lambda_i C'W_d' to vanish on the
/// null space of D and map into the range of D; for two distinct eigenvalues this makes the
/// range of D A1'-invariant, so the null space of D is A1-invariant. It contains B_f, so with
/// (A1, B_f) controllable it is everything: D = 0, and then W_d = 0. The feasible set is
/// compact and the optimum finite.
///
/// With a single distinct eigenvalue lambda the same analysis leaves a direction:
/// D = I - B_f B_f'/|B_f|^2, P2_d = 0, W_d = D A1 C^-1 / lambda has Theta_lin(d) <= 0, and
/// log det (P1 + s D) grows without bound: the problem is unbounded once it is feasible.
pub fn die_13(
    m: &ErrorModel,
    d: &DieMatrices,
    lambdas: &[f64],
    p1_bound: Option<f64>,
) -> Option<Argument> {
    if let Some(c) = p1_bound {
        return Some(Argument {
            claim: Verdict::Bounded,
            needs_feasible_point: true,
            statement: format!(
                "P1 <= {c} I bounds log det P1 by 3 log {c} = {:.4}",
                3.0 * c.ln()
            ),
        });
    }
    let a3 = d.a3[(0, 0)];
    let c_ratio = singular_ratio(&m.c_e);
    if a3.abs() <= 1e-9 || c_ratio < RANK_TOL || lambdas.is_empty() {
        return None;
    }
    let lo = lambdas.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = lambdas.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let distinct = hi - lo > 1e-6 * hi.abs();
    let bf = &m.b_f;
    if distinct {
        let a1bf = &d.a1 * bf;
        let a1a1bf = &d.a1 * &a1bf;
        let ctrb = side_by_side(&[bf.clone(), a1bf, a1a1bf]);
        let ratio = singular_ratio(&ctrb);
        if ratio < RANK_TOL {
            return None;
        }
        return Some(Argument {
            claim: Verdict::Bounded,
            needs_feasible_point: true,
            statement: format!(
                "the feasible set is compact: a direction of recession would need P2_d = 0 (A3 = {a3:.4} != 0), P1_d B_f = 0 and an A1-invariant null space of P1_d containing B_f (M has distinct eigenvalues {lo:.4} and {hi:.4}), impossible since (A1, B_f) is controllable (sigma_min / sigma_max of [B_f, A1 B_f, A1^2 B_f] = {ratio:.3e}); so the optimum is finite"
            ),
        });
    }
    // One distinct eigenvalue: check the direction of recession directly.
    let lambda = lo;
    let nb = (&t(bf) * bf)[(0, 0)];
    if nb <= 0.0 {
        return None;
    }
    let dd = &eye(3) - &scale(1.0 / nb, &(bf * &t(bf)));
    let w_d = scale(1.0 / lambda, &(&(&dd * &d.a1) * &inv(&m.c_e)));
    let lin = theta_13(m, d, lambda, 0.0, &dd, &Mat::zeros(1, 1), &w_d);
    let top = max_eig(&lin);
    let size = max_abs(&lin).max(1.0);
    if top.is_nan() || top > 1e-12 * size {
        return None;
    }
    Some(Argument {
        claim: Verdict::Unbounded,
        needs_feasible_point: true,
        statement: format!(
            "M has the single eigenvalue {lambda:.4}, so d = (P1_d = I - B_f B_f'/|B_f|^2, P2_d = 0, W_d = P1_d A1 C^-1 / lambda) has Theta_lin(d) <= 0 (largest eigenvalue {top:.1e}): with any feasible point, every point along d is feasible and log det P1 grows without bound"
        ),
    })
}

/// Problem (16) with the options selected.
///
/// - Estimation LMI and input LMIs together: the second LMI puts W3 >= HC (HC)'/c, so
///   K_j W3 K_j' >= |(HC)' K_j'|^2 / c, which must not exceed u_j^2.
/// - Input LMIs: the first LMI makes E = {x'W3^-1 x <= 1} A_K-invariant (A_K E within sqrt(h)
///   E) and the input LMIs put it within |K_j x| <= u_j, so E lies in the maximal output-
///   admissible set {x : |K_j A_K^k x| <= u_j for all k}, which is bounded when (A_K, K) is
///   observable: |x| <= sqrt(3 sum u_j^2) / sigma_min(O), O = [K; K A_K; K A_K^2].
/// - No input LMIs: with rho(A_K) < sqrt(h), W = s P^-1 (P the Lyapunov solution of
///   (A_K / sqrt h, I), s large enough for the estimation LMI) is feasible, and so is t W for
///   every t >= 1 (the first LMI is homogeneous, the second grows with W3): unbounded.
pub fn terminal_set_16(
    m: &ErrorModel,
    k: &Mat<f64>,
    h_gain: &Mat<f64>,
    h: f64,
    opts: Options16,
) -> Option<Argument> {
    let a_k = &m.a_e - &(&m.b_e * k);
    let hc = h_gain * &m.c_e;
    if let Some(u) = opts.input_bounds {
        if let Some(c) = opts.estimation {
            let ratios: Vec<f64> = (0..2)
                .map(|j| {
                    let kj = Mat::from_fn(1, 3, |_, col| k[(j, col)]);
                    let v = &kj * &hc;
                    (&v * &t(&v))[(0, 0)] / (c * u[j] * u[j])
                })
                .collect();
            let (j, worst) = ratios
                .iter()
                .copied()
                .enumerate()
                .fold((0, f64::NEG_INFINITY), |a, b| if b.1 > a.1 { b } else { a });
            if worst > 1.0 + 1e-9 {
                return Some(Argument {
                    claim: Verdict::Infeasible,
                    needs_feasible_point: false,
                    statement: format!(
                        "the estimation LMI puts W3 >= HC (HC)'/c with c = {c:.3e}, so K_{j1} W3 K_{j1}' >= |(HC)' K_{j1}'|^2 / c = {:.3e}, while the input LMI allows at most u_{j1}^2 = {:.3e}: {worst:.3e} times too much",
                        worst * u[j] * u[j],
                        u[j] * u[j],
                        j1 = j + 1
                    ),
                });
            }
        }
        // A_K E within sqrt(h) E makes E invariant only for h <= 1.
        if !(h > 0.0 && h <= 1.0) {
            return None;
        }
        let obs = stack(&[k.clone(), k * &a_k, &(k * &a_k) * &a_k]);
        let ratio = singular_ratio(&obs);
        if ratio < RANK_TOL {
            return None;
        }
        let smin = sym_eigvals(&(&t(&obs) * &obs))
            .first()
            .copied()
            .unwrap_or(0.0)
            .max(0.0)
            .sqrt();
        let radius = (3.0 * (u[0] * u[0] + u[1] * u[1])).sqrt() / smin;
        return Some(Argument {
            claim: Verdict::Bounded,
            needs_feasible_point: true,
            statement: format!(
                "the first LMI makes {{x'W3^-1 x <= 1}} A_K-invariant and the input LMIs keep it within |K_j x| <= u_j, so it lies in {{x : |K_j A_K^k x| <= u_j for all k}}, bounded because (A_K, K) is observable (sigma_min / sigma_max of [K; K A_K; K A_K^2] = {ratio:.3e}): lambda_max(W3) <= {:.3e}",
                radius * radius
            ),
        });
    }
    let rho = spectral_radius(&a_k);
    // NaN (a failed eigenvalue solve) also ends here.
    if rho.is_nan() || rho >= h.sqrt() {
        return None;
    }
    let p = dlyap(&scale(1.0 / h.sqrt(), &a_k), &eye(3));
    let w0 = inv(&p);
    let s = match opts.estimation {
        Some(c) => {
            let sp = controller::linalg::sqrt_psd(&p);
            let need = max_eig(&(&(&(&sp * &hc) * &t(&hc)) * &sp)) / c;
            (1.01 * need).max(1.0)
        }
        None => 1.0,
    };
    let w3 = scale(s, &w0);
    let inv_min = min_eig(&invariance_16(&a_k, &w3, h));
    let est_min = opts
        .estimation
        .map(|c| min_eig(&estimation_lmi(&hc, &w3, c)));
    if !(inv_min >= 0.0 && est_min.is_none_or(|e| e >= 0.0)) {
        return None;
    }
    Some(Argument {
        claim: Verdict::Unbounded,
        needs_feasible_point: false,
        statement: format!(
            "W3 = {s:.3e} P^-1, P the Lyapunov solution of (A_K / sqrt h, I) (rho(A_K) = {rho:.4} < sqrt h), satisfies the LMIs (smallest eigenvalues {inv_min:.3e}{}), and so does t W3 for every t >= 1 (the first LMI is homogeneous in W3, the second grows with it): log det W3 is unbounded",
            est_min.map_or(String::new(), |e| format!(" and {e:.3e}"))
        ),
    })
}

/// Problem (18). Its first LMI is, by the Schur complement, P4 >= A~'P4 A~ + Upsilon^2 with
/// A~ = A_K / h^(1/4) and P4 = W4^-1; with rho(A~) < 1 this gives P4 >= X, X the Lyapunov
/// solution of (A~, Upsilon^2), so W4 <= X^-1 and log det W4 <= -log det X, with equality at
/// W4 = X^-1. The estimation LMI needs W4 >= HC (HC)'/c, possible only when
/// lambda_max((HC)' X (HC)) <= c.
pub fn terminal_penalty_18(
    m: &ErrorModel,
    k: &Mat<f64>,
    h_gain: &Mat<f64>,
    upsilon: &Mat<f64>,
    h: f64,
    estimation: Option<f64>,
) -> Option<Argument> {
    let a_k = &m.a_e - &(&m.b_e * k);
    let a_t = scale(h.powf(-0.25), &a_k);
    let rho = spectral_radius(&a_t);
    if rho.is_nan() || rho >= 1.0 {
        return None;
    }
    let x = dlyap(&a_t, &(&t(upsilon) * upsilon));
    let ev = sym_eigvals(&x);
    if !ev.iter().all(|l| *l > 0.0) {
        return None;
    }
    let log_det_x: f64 = ev.iter().map(|l| l.ln()).sum();
    let hc = h_gain * &m.c_e;
    if let Some(c) = estimation {
        let need = max_eig(&(&(&t(&hc) * &x) * &hc));
        if need > c * (1.0 + 1e-9) {
            return Some(Argument {
                claim: Verdict::Infeasible,
                needs_feasible_point: false,
                statement: format!(
                    "the first LMI forces P4 >= X, the Lyapunov solution of (A_K / h^(1/4), Upsilon^2) (rho = {rho:.4}), so W4 <= X^-1; the estimation LMI needs W4 >= HC (HC)'/c, possible only if lambda_max((HC)' X (HC)) = {need:.3e} <= c = {c:.3e}: {:.3e} times too much",
                    need / c
                ),
            });
        }
    }
    // W4 = X^-1 is feasible (with the estimation LMI too, since lambda_max((HC)'X(HC)) <= c).
    Some(Argument {
        claim: Verdict::Bounded,
        needs_feasible_point: false,
        statement: format!(
            "the first LMI forces P4 >= X, the Lyapunov solution of (A_K / h^(1/4), Upsilon^2) (rho = {rho:.4}), so log det W4 <= -log det X = {:.6}{}",
            -log_det_x,
            ", attained at W4 = X^-1"
        ),
    })
}

/// [h W3, W3 A_K'; A_K W3, W3], the first LMI of (16).
pub fn invariance_16(a_k: &Mat<f64>, w3: &Mat<f64>, h: f64) -> Mat<f64> {
    let tl = scale(h, w3);
    let bl = a_k * w3;
    Mat::from_fn(6, 6, |i, j| match (i < 3, j < 3) {
        (true, true) => tl[(i, j)],
        (false, true) => bl[(i - 3, j)],
        (true, false) => bl[(j - 3, i)],
        (false, false) => w3[(i - 3, j - 3)],
    })
}

/// [c I, (HC)'; HC, W], the estimation-error LMI of (16) and (18).
pub fn estimation_lmi(hc: &Mat<f64>, w: &Mat<f64>, c: f64) -> Mat<f64> {
    Mat::from_fn(6, 6, |i, j| match (i < 3, j < 3) {
        (true, true) => {
            if i == j {
                c
            } else {
                0.0
            }
        }
        (false, true) => hc[(i - 3, j)],
        (true, false) => hc[(j - 3, i)],
        (false, false) => w[(i - 3, j - 3)],
    })
}
