//! The LMI problems (13), (16) and (18) of Theorems 1-3, written with the notation of the paper,
//! and the check that tells whether a log-det problem is bounded, unbounded or infeasible.

use super::sdp::{Affine, Sdp, SdpStatus};
use crate::linalg::{eye, max_abs, scale, t};
use crate::model::ErrorModel;
use faer::Mat;
use serde::Serialize;

/// A built problem: the SDP, the matrix X whose log det it maximises, and the handles needed to
/// read the answer.
#[derive(Debug)]
pub struct Built {
    pub sdp: Sdp,
    pub x: Affine,
    pub log_det: Affine,
    pub handles: Vec<Affine>,
}

/// The matrices A1, A2, A3 of the estimation-error system (11)-(12).
#[derive(Debug, Clone)]
pub struct DieMatrices {
    pub a1: Mat<f64>,
    pub a2: Mat<f64>,
    pub a3: Mat<f64>,
}

/// A1 = A_e + varpi B_f B_f', A2 = varpi B_f' (I - A_e - varpi B_f B_f'), A3 = I - varpi B_f' B_f,
/// as defined after (10).
pub fn die_matrices(m: &ErrorModel, varpi: f64) -> DieMatrices {
    let bfbft = &m.b_f * &t(&m.b_f);
    let a1 = &m.a_e + &scale(varpi, &bfbft);
    let inner = &(&eye(3) - &m.a_e) - &scale(varpi, &bfbft);
    let a2 = scale(varpi, &(&t(&m.b_f) * &inner));
    let a3 = &eye(1) - &scale(varpi, &(&t(&m.b_f) * &m.b_f));
    DieMatrices { a1, a2, a3 }
}

/// The estimation-error system matrix of (11)-(12) for one eigenvalue lambda_i of M:
/// [e_phi; e_delta](k+1) = [A1 - lambda_i H C, B_f; A2, A3] [e_phi; e_delta](k).
pub fn die_error_matrix(m: &ErrorModel, d: &DieMatrices, h: &Mat<f64>, lambda: f64) -> Mat<f64> {
    let top_left = &d.a1 - &scale(lambda, &(h * &m.c_e));
    Mat::from_fn(4, 4, |i, j| match (i < 3, j < 3) {
        (true, true) => top_left[(i, j)],
        (true, false) => m.b_f[(i, 0)],
        (false, true) => d.a2[(0, j)],
        (false, false) => d.a3[(0, 0)],
    })
}

/// Theorem 1, LMI (13): for every eigenvalue lambda_i of M,
/// Theta^i = [Th11 Th12 Th13 Th14 0; * Th22 0 0 Th25; * * -P1 0 0; * * * -eps I 0; * * * * -eps I]
/// <= -tau I, with the objective min -log det P1. `p1_bound` adds the normalisation P1 <= c I;
/// `trace_bound` adds tr P1 <= T (used only by the boundedness check). Handles: P1, P2, W.
pub fn lmi_13(
    m: &ErrorModel,
    d: &DieMatrices,
    lambdas: &[f64],
    epsilon: f64,
    tau: f64,
    p1_bound: Option<f64>,
    trace_bound: Option<f64>,
) -> Built {
    let mut sdp = Sdp::new();
    let p1 = sdp.sym(3);
    let p2 = sdp.sym(1);
    let w = sdp.full(3, 3);
    let c = &m.c_e;
    let bf = &m.b_f;
    for &lambda in lambdas {
        let th11 = Affine::sandwich(&t(&d.a2), &p2, &d.a2).sub(&p1);
        let th12 = Affine::sandwich(&t(&d.a1), &p1, bf)
            .sub(&Affine::sandwich(&t(c), &w.t(), bf).scale(lambda))
            .add(&Affine::sandwich(&t(&d.a2), &p2, &d.a3));
        let th13 = Affine::lmul(&t(&d.a1), &p1).sub(&Affine::lmul(&t(c), &w.t()).scale(lambda));
        let th14 = Affine::lmul(&t(&d.a2), &p2);
        let th22 = Affine::sandwich(&t(bf), &p1, bf)
            .add(&Affine::sandwich(&t(&d.a3), &p2, &d.a3))
            .sub(&p2);
        let th25 = Affine::lmul(&t(&d.a3), &p2);
        let th33 = p1.scale(-1.0);
        let eps = Affine::constant(scale(-epsilon, &eye(1)));
        let theta = Affine::sym_blocks(&[
            vec![Some(th11), Some(th12), Some(th13), Some(th14), None],
            vec![None, Some(th22), None, None, Some(th25)],
            vec![None, None, Some(th33), None, None],
            vec![None, None, None, Some(eps.clone()), None],
            vec![None, None, None, None, Some(eps)],
        ]);
        // -Theta - tau I >= 0
        sdp.psd(
            theta
                .scale(-1.0)
                .plus_const(&scale(-tau, &eye(theta.nrows()))),
        );
    }
    if let Some(cb) = p1_bound {
        sdp.psd(Affine::constant(scale(cb, &eye(3))).sub(&p1));
    }
    if let Some(tb) = trace_bound {
        sdp.nonneg(Affine::constant(scale(tb, &eye(1))).sub(&p1.trace()));
    }
    let log_det = sdp.maximize_log_det(&p1);
    Built {
        sdp,
        x: p1.clone(),
        log_det,
        handles: vec![p1, p2, w],
    }
}

/// The constant (1 - sqrt h)^2 / (eta lambda^2) of (16) and (18), lambda = max eig M.
pub fn estimation_constant(h: f64, eta: f64, lambda_max: f64) -> f64 {
    (1.0 - h.sqrt()).powi(2) / (eta * lambda_max * lambda_max)
}

/// Options of (16) beyond the printed problem.
#[derive(Debug, Clone, Copy)]
pub struct Options16 {
    /// Keep the estimation-error LMI with this constant (None: dropped).
    pub estimation: Option<f64>,
    /// Add [u_j^2, K_j W3; *, W3] >= 0 with these bounds u_j (None: not added).
    pub input_bounds: Option<[f64; 2]>,
}

/// Theorem 2, problem (16): min -log det W3 s.t. [h W3, *; (A_e - B_e K) W3, W3] >= 0 and
/// [(1 - sqrt h)^2/(eta lambda^2) I, *; H C, W3] >= 0, plus the selected corrections.
/// Handle: W3.
pub fn problem_16(
    m: &ErrorModel,
    k: &Mat<f64>,
    h_gain: &Mat<f64>,
    h: f64,
    opts: Options16,
    trace_bound: Option<f64>,
    scale_w: f64,
) -> Built {
    let mut sdp = Sdp::new();
    // W3 = scale_w * W with the solver's variable W of order one: Clarabel's tolerances are
    // absolute, so entries of 1e-5 would otherwise carry relative errors of 1e-3.
    let w_hat = sdp.sym(3);
    let w3 = w_hat.scale(scale_w);
    let a_k = &m.a_e - &(&m.b_e * k);
    sdp.psd(Affine::sym_blocks(&[
        vec![Some(w3.scale(h)), Some(w3.rmul(&t(&a_k)))],
        vec![None, Some(w3.clone())],
    ]));
    if let Some(c) = opts.estimation {
        let hc = h_gain * &m.c_e;
        sdp.psd(Affine::sym_blocks(&[
            vec![
                Some(Affine::constant(scale(c, &eye(3)))),
                Some(Affine::constant(t(&hc))),
            ],
            vec![None, Some(w3.clone())],
        ]));
    }
    if let Some(u) = opts.input_bounds {
        for (j, uj) in u.iter().enumerate() {
            let kj = Mat::from_fn(1, 3, |_, c| k[(j, c)]);
            sdp.psd(Affine::sym_blocks(&[
                vec![
                    Some(Affine::constant(scale(uj * uj, &eye(1)))),
                    Some(Affine::lmul(&kj, &w3)),
                ],
                vec![None, Some(w3.clone())],
            ]));
        }
    }
    if let Some(tb) = trace_bound {
        sdp.nonneg(Affine::constant(scale(tb, &eye(1))).sub(&w3.trace()));
    }
    let log_det = sdp.maximize_log_det(&w_hat);
    Built {
        sdp,
        x: w3.clone(),
        log_det,
        handles: vec![w3],
    }
}

/// Upsilon^2 of Theorem 3, re-derived from (37) with delta = 1/sqrt(h) - 1 (the printed
/// expression is garbled): (1 - sqrt h) P3 + Q + lambda^2 H2'H2 + 2 K'RK + 2 mu sigma P3, with
/// sigma = lambda_max(H1' R H1).
#[allow(clippy::too_many_arguments)]
pub fn upsilon_squared(
    m: &ErrorModel,
    k: &Mat<f64>,
    q: &Mat<f64>,
    r: &Mat<f64>,
    p3: &Mat<f64>,
    h: f64,
    mu: f64,
    lambda_max: f64,
) -> Mat<f64> {
    let sigma = crate::linalg::max_eig(&(&(&t(&m.h1) * r) * &m.h1));
    let h2h2 = &t(&m.h2) * &m.h2;
    let krk = &(&t(k) * r) * k;
    let mut u = scale(1.0 - h.sqrt() + 2.0 * mu * sigma, p3);
    u = &u + q;
    u = &u + &scale(lambda_max * lambda_max, &h2h2);
    &u + &scale(2.0, &krk)
}

/// Theorem 3, problem (18): min -log det W4 s.t.
/// [sqrt(h) W4, *, *; (A_e - B_e K) W4, W4, *; Upsilon W4, 0, I/sqrt(h)] >= 0 and
/// [(1 - sqrt h)^2/(eta lambda^2) I, *; H C, W4] >= 0 (kept when `estimation` is given).
///
/// The solver works in the coordinates W4 = T W T' given by `basis` (T = I: as printed), with
/// each LMI transformed by the congruence that keeps it equivalent; this balances a problem
/// whose answer has entries of 1e-6 next to blocks of order one. Handle: W4.
#[allow(clippy::too_many_arguments)]
pub fn problem_18(
    m: &ErrorModel,
    k: &Mat<f64>,
    h_gain: &Mat<f64>,
    upsilon: &Mat<f64>,
    h: f64,
    estimation: Option<f64>,
    trace_bound: Option<f64>,
    basis: &Mat<f64>,
) -> Built {
    let mut sdp = Sdp::new();
    let w_hat = sdp.sym(3);
    let w4 = Affine::sandwich(basis, &w_hat, &t(basis));
    // C = T^-T, so that T^-1 W4 T^-T = W.
    let c = t(&crate::linalg::inv(basis));
    let a_k = &m.a_e - &(&m.b_e * k);
    let sh = h.sqrt();
    let lmi = Affine::sym_blocks(&[
        vec![
            Some(w4.scale(sh)),
            Some(w4.rmul(&t(&a_k))),
            Some(w4.rmul(&t(upsilon))),
        ],
        vec![None, Some(w4.clone()), None],
        vec![None, None, Some(Affine::constant(scale(1.0 / sh, &eye(3))))],
    ]);
    let cc = block_diag(&[&c, &c, &eye(3)]);
    sdp.psd(Affine::sandwich(&t(&cc), &lmi, &cc));
    if let Some(e) = estimation {
        let hc = h_gain * &m.c_e;
        let lmi = Affine::sym_blocks(&[
            vec![
                Some(Affine::constant(scale(e, &eye(3)))),
                Some(Affine::constant(t(&hc))),
            ],
            vec![None, Some(w4.clone())],
        ]);
        let cc = block_diag(&[&eye(3), &c]);
        sdp.psd(Affine::sandwich(&t(&cc), &lmi, &cc));
    }
    if let Some(tb) = trace_bound {
        sdp.nonneg(Affine::constant(scale(tb, &eye(1))).sub(&w4.trace()));
    }
    let log_det = sdp.maximize_log_det(&w_hat);
    Built {
        sdp,
        x: w4.clone(),
        log_det,
        handles: vec![w4],
    }
}

/// Block-diagonal matrix.
pub fn block_diag(blocks: &[&Mat<f64>]) -> Mat<f64> {
    let n: usize = blocks.iter().map(|b| b.nrows()).sum();
    let mut out = Mat::zeros(n, n);
    let mut o = 0;
    for b in blocks {
        for i in 0..b.nrows() {
            for j in 0..b.ncols() {
                out[(o + i, o + j)] = b[(i, j)];
            }
        }
        o += b.nrows();
    }
    out
}

/// What a solve of a problem showed about it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    Bounded,
    Unbounded,
    Infeasible,
    Undetermined,
}

/// One solver run, summarised.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    /// The added bound tr X <= T (None: the problem itself).
    pub trace_bound: Option<f64>,
    pub status: SdpStatus,
    pub iterations: u32,
    /// log det X at the answer (NaN when not solved).
    pub log_det: f64,
    pub trace: f64,
    pub max_entry: f64,
}

/// The evidence on one problem: the plain run and runs with growing trace bounds.
#[derive(Debug, Clone, Serialize)]
pub struct Boundedness {
    pub verdict: Verdict,
    pub evidence: String,
    pub runs: Vec<RunSummary>,
}

const MAX_ITER: u32 = 500;

fn summarise(b: &Built, trace_bound: Option<f64>) -> (RunSummary, Vec<f64>) {
    let sol = b.sdp.solve(MAX_ITER);
    let x = b.x.value(&sol.x);
    let trace: f64 = (0..x.nrows()).map(|i| x[(i, i)]).sum();
    let log_det = if sol.status.is_solved() {
        crate::linalg::sym_eigvals(&x)
            .iter()
            .map(|l| l.max(f64::MIN_POSITIVE).ln())
            .sum()
    } else {
        f64::NAN
    };
    (
        RunSummary {
            trace_bound,
            status: sol.status,
            iterations: sol.iterations,
            log_det,
            trace,
            max_entry: max_abs(&x),
        },
        sol.x,
    )
}

/// Solves a log-det problem as given and with the added bounds tr X <= 10^2, 10^4, 10^6, 10^8.
/// Unbounded: the solver says so, or the bound is active at the two largest feasible levels and
/// log det keeps growing with it (by at least half of log 100 per step). Bounded: the bound is
/// inactive at some level. Infeasible: the solver proves it at every level.
pub fn check_boundedness(build: &dyn Fn(Option<f64>) -> Built) -> Boundedness {
    let (plain, _) = summarise(&build(None), None);
    let mut runs = vec![plain.clone()];
    for e in [2, 4, 6, 8] {
        let tb = 10f64.powi(e);
        runs.push(summarise(&build(Some(tb)), Some(tb)).0);
    }
    let active = |r: &RunSummary| r.trace_bound.is_some_and(|tb| r.trace >= 0.99 * tb);
    if plain.status.is_unbounded() {
        return Boundedness {
            verdict: Verdict::Unbounded,
            evidence: format!(
                "Clarabel returns a certificate of unboundedness (dual infeasible) after {} iterations",
                plain.iterations
            ),
            runs,
        };
    }
    let any_solved = runs.iter().any(|r| r.status.is_solved());
    if !any_solved && runs.iter().all(|r| r.status.is_infeasible()) {
        return Boundedness {
            verdict: Verdict::Infeasible,
            evidence: format!(
                "Clarabel returns a certificate of primal infeasibility after {} iterations, and \
                 the problem stays infeasible under every added trace bound",
                plain.iterations
            ),
            runs,
        };
    }
    // Levels in increasing room: the bounded runs, then the plain run (no bound at all).
    let mut levels: Vec<&RunSummary> = runs[1..].iter().collect();
    levels.push(&runs[0]);
    let pairs: Vec<(&RunSummary, &RunSummary)> = levels
        .windows(2)
        .filter(|w| w[0].status.is_solved() && w[1].status.is_solved())
        .map(|w| (w[0], w[1]))
        .collect();
    // A finite optimum does not move once the added bound stops binding.
    if let Some((a, b)) = pairs.iter().find(|(a, b)| {
        !active(a) && (b.log_det - a.log_det).abs() <= 1e-4 * (1.0 + a.log_det.abs())
    }) {
        return Boundedness {
            verdict: Verdict::Bounded,
            evidence: format!(
                "with tr X <= {:e} the optimum has tr X = {:.4e} (the bound is inactive) and more \
                 room leaves log det X at {:.6} (then {:.6}): the optimum is finite",
                a.trace_bound.unwrap_or(f64::INFINITY),
                a.trace,
                a.log_det,
                b.log_det
            ),
            runs,
        };
    }
    if let Some((a, b)) = pairs
        .iter()
        .rev()
        .find(|(a, b)| active(a) && b.log_det - a.log_det >= 0.5 * 100f64.ln())
    {
        return Boundedness {
            verdict: Verdict::Unbounded,
            evidence: format!(
                "the added bound tr X <= {:e} is active and 100 times more room raises log det X \
                 from {:.3} to {:.3}; the answer follows the bound, not a finite optimum (the plain \
                 solve stops with status {:?} at max |X| = {:.3e}, set by when the solver stops)",
                a.trace_bound.unwrap_or(f64::NAN),
                a.log_det,
                b.log_det,
                plain.status,
                plain.max_entry
            ),
            runs,
        };
    }
    Boundedness {
        verdict: Verdict::Undetermined,
        evidence: format!(
            "no conclusive evidence: plain status {:?}, {} of 5 runs solved",
            plain.status,
            runs.iter().filter(|r| r.status.is_solved()).count()
        ),
        runs,
    }
}

/// Solves a built problem once, returning the values of its handles when solved.
pub fn solve_handles(b: &Built) -> (SdpStatus, u32, Option<Vec<Mat<f64>>>) {
    let sol = b.sdp.solve(MAX_ITER);
    if sol.status.is_solved() {
        let vals = b.handles.iter().map(|h| h.value(&sol.x)).collect();
        (sol.status, sol.iterations, Some(vals))
    } else {
        (sol.status, sol.iterations, None)
    }
}
