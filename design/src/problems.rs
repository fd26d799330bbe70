//! The LMI problems (13), (16) and (18) of Theorems 1-3, written with the notation of the paper;
//! `evidence` decides what each is (bounded, unbounded or infeasible).

use super::sdp::{Affine, Sdp};
use controller::linalg::{eye, scale, t};
use controller::model::ErrorModel;
use faer::Mat;

/// A built problem: the SDP, the matrix X whose log det it maximises (in the problem's own
/// coordinates), and the handles needed to read the answer.
#[derive(Debug)]
pub struct Built {
    pub sdp: Sdp,
    pub x: Affine,
    pub log_det: Affine,
    pub handles: Vec<Affine>,
    /// For each element of the basis the builder takes, the handle whose symmetric square root
    /// is the balanced basis at a solution (see [`solve_balanced`]).
    pub basis_from: Vec<usize>,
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

/// The eigenvalues of M at which (13) is imposed: the smallest and the largest (one when they
/// are equal). CHOICE (the paper imposes (13) for every lambda_i): Theta^i is affine in lambda_i
/// (lambda_i enters Th12 and Th13 only, multiplying W). For fixed P1, P2, W and any
/// lambda = s lambda_min + (1 - s) lambda_max with s in [0, 1], Theta(lambda) equals
/// s Theta(lambda_min) + (1 - s) Theta(lambda_max), which is <= -tau I whenever both ends are.
/// The two LMIs therefore have exactly the feasible set of all N, and the problem's size no
/// longer grows with N. `certificates::die_stability` still checks every eigenvalue.
pub fn extreme_eigenvalues(sorted: &[f64]) -> Vec<f64> {
    match (sorted.first(), sorted.last()) {
        (Some(&lo), Some(&hi)) if hi != lo => vec![lo, hi],
        (Some(&lo), _) => vec![lo],
        _ => Vec::new(),
    }
}

/// The blocks of Theta^i of Theorem 1 (13) as affine expressions in P1, P2 and W, for one
/// eigenvalue lambda_i; `eps` is the constant -epsilon I block.
fn theta_13_blocks(
    m: &ErrorModel,
    d: &DieMatrices,
    lambda: f64,
    p1: &Affine,
    p2: &Affine,
    w: &Affine,
    eps: Affine,
) -> Affine {
    let c = &m.c_e;
    let bf = &m.b_f;
    let th11 = Affine::sandwich(&t(&d.a2), p2, &d.a2).sub(p1);
    let th12 = Affine::sandwich(&t(&d.a1), p1, bf)
        .sub(&Affine::sandwich(&t(c), &w.t(), bf).scale(lambda))
        .add(&Affine::sandwich(&t(&d.a2), p2, &d.a3));
    let th13 = Affine::lmul(&t(&d.a1), p1).sub(&Affine::lmul(&t(c), &w.t()).scale(lambda));
    let th14 = Affine::lmul(&t(&d.a2), p2);
    let th22 = Affine::sandwich(&t(bf), p1, bf)
        .add(&Affine::sandwich(&t(&d.a3), p2, &d.a3))
        .sub(p2);
    let th25 = Affine::lmul(&t(&d.a3), p2);
    let th33 = p1.scale(-1.0);
    Affine::sym_blocks(&[
        vec![Some(th11), Some(th12), Some(th13), Some(th14), None],
        vec![None, Some(th22), None, None, Some(th25)],
        vec![None, None, Some(th33), None, None],
        vec![None, None, None, Some(eps.clone()), None],
        vec![None, None, None, None, Some(eps)],
    ])
}

/// Theta^i of (13) evaluated at given P1, P2, W with plain matrix algebra (no solver): used to
/// check answers and directions independently of the solver's assembly. `epsilon = 0` gives
/// the homogeneous (linear) part.
pub fn theta_13(
    m: &ErrorModel,
    d: &DieMatrices,
    lambda: f64,
    epsilon: f64,
    p1: &Mat<f64>,
    p2: &Mat<f64>,
    w: &Mat<f64>,
) -> Mat<f64> {
    theta_13_blocks(
        m,
        d,
        lambda,
        &Affine::constant(p1.clone()),
        &Affine::constant(p2.clone()),
        &Affine::constant(w.clone()),
        Affine::constant(scale(-epsilon, &eye(1))),
    )
    .value(&[])
}

/// Theorem 1, LMI (13): for every eigenvalue lambda_i of M,
/// Theta^i = [Th11 Th12 Th13 Th14 0; * Th22 0 0 Th25; * * -P1 0 0; * * * -eps I 0; * * * * -eps I]
/// <= -tau I, with the objective min -log det P1. `p1_bound` adds the normalisation P1 <= c I;
/// `trace_bound` adds tr P1 <= T (used only by the boundedness check). Handles: P1, P2, W.
///
/// The solver works in the coordinates P1 = T P1^ T', W = T W^ T', P2 = s P2^ s given by
/// `basis` = [T, s] ([I, 1]: as printed), each LMI transformed by the congruence
/// diag(T^-T, 1/s, T^-T, 1, 1) that keeps it equivalent. The optimum of (13) has P1 with
/// eigenvalues from about 10 to 10^8, which the solver does not reach in the printed coordinates.
#[allow(clippy::too_many_arguments)]
pub fn lmi_13(
    m: &ErrorModel,
    d: &DieMatrices,
    lambdas: &[f64],
    epsilon: f64,
    tau: f64,
    p1_bound: Option<f64>,
    trace_bound: Option<f64>,
    basis: &[Mat<f64>],
) -> Built {
    let mut v = Vars13::new(m, d, lambdas, epsilon, tau, p1_bound, basis);
    if let Some(tb) = trace_bound {
        v.sdp
            .nonneg(Affine::constant(scale(tb, &eye(1))).sub(&v.p1.trace()));
    }
    let log_det = v.sdp.maximize_log_det(&v.p1_hat);
    Built {
        sdp: v.sdp,
        x: v.p1.clone(),
        log_det,
        handles: vec![v.p1, v.p2, v.w],
        basis_from: vec![0, 1],
    }
}

/// The variables and LMIs of (13) in the coordinates `basis` = [T, s].
struct Vars13 {
    sdp: Sdp,
    p1_hat: Affine,
    p1: Affine,
    p2: Affine,
    w: Affine,
}

impl Vars13 {
    fn new(
        m: &ErrorModel,
        d: &DieMatrices,
        lambdas: &[f64],
        epsilon: f64,
        tau: f64,
        p1_bound: Option<f64>,
        basis: &[Mat<f64>],
    ) -> Vars13 {
        let (tm, s2) = (&basis[0], &basis[1]);
        let mut sdp = Sdp::new();
        let p1_hat = sdp.sym(3);
        let p2_hat = sdp.sym(1);
        let w_hat = sdp.full(3, 3);
        let p1 = Affine::sandwich(tm, &p1_hat, &t(tm));
        let p2 = Affine::sandwich(s2, &p2_hat, &t(s2));
        let w = Affine::sandwich(tm, &w_hat, &t(tm));
        let ti = t(&controller::linalg::inv(tm));
        let si = controller::linalg::inv(s2);
        let cc = block_diag(&[&ti, &si, &ti, &eye(1), &eye(1)]);
        let mut lmis = Vec::new();
        for &lambda in lambdas {
            let eps = Affine::constant(scale(-epsilon, &eye(1)));
            let theta = theta_13_blocks(m, d, lambda, &p1, &p2, &w, eps);
            // -Theta - tau I >= 0
            let lmi = theta
                .scale(-1.0)
                .plus_const(&scale(-tau, &eye(theta.nrows())));
            lmis.push(Affine::sandwich(&t(&cc), &lmi, &cc));
        }
        if let Some(cb) = p1_bound {
            let lmi = Affine::constant(scale(cb, &eye(3))).sub(&p1);
            lmis.push(Affine::sandwich(&t(&ti), &lmi, &ti));
        }
        for l in &lmis {
            sdp.psd(l.clone());
        }
        Vars13 {
            sdp,
            p1_hat,
            p1,
            p2,
            w,
        }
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
///
/// The solver works in the coordinates W3 = T W^ T' given by `basis` = [T], each LMI
/// transformed by the congruence that keeps it equivalent: Clarabel's tolerances are absolute,
/// so entries of 1e-5 would otherwise carry relative errors of 1e-3. Handle: W3.
#[allow(clippy::too_many_arguments)]
pub fn problem_16(
    m: &ErrorModel,
    k: &Mat<f64>,
    h_gain: &Mat<f64>,
    h: f64,
    opts: Options16,
    trace_bound: Option<f64>,
    basis: &[Mat<f64>],
) -> Built {
    let tm = &basis[0];
    let ti = t(&controller::linalg::inv(tm));
    let mut sdp = Sdp::new();
    let w_hat = sdp.sym(3);
    let w3 = Affine::sandwich(tm, &w_hat, &t(tm));
    let a_k = &m.a_e - &(&m.b_e * k);
    let lmi = Affine::sym_blocks(&[
        vec![Some(w3.scale(h)), Some(w3.rmul(&t(&a_k)))],
        vec![None, Some(w3.clone())],
    ]);
    let cc = block_diag(&[&ti, &ti]);
    sdp.psd(Affine::sandwich(&t(&cc), &lmi, &cc));
    if let Some(c) = opts.estimation {
        let hc = h_gain * &m.c_e;
        let lmi = Affine::sym_blocks(&[
            vec![
                Some(Affine::constant(scale(c, &eye(3)))),
                Some(Affine::constant(t(&hc))),
            ],
            vec![None, Some(w3.clone())],
        ]);
        let cc = block_diag(&[&eye(3), &ti]);
        sdp.psd(Affine::sandwich(&t(&cc), &lmi, &cc));
    }
    if let Some(u) = opts.input_bounds {
        for (j, uj) in u.iter().enumerate() {
            let kj = Mat::from_fn(1, 3, |_, c| k[(j, c)]);
            let lmi = Affine::sym_blocks(&[
                vec![
                    Some(Affine::constant(scale(uj * uj, &eye(1)))),
                    Some(Affine::lmul(&kj, &w3)),
                ],
                vec![None, Some(w3.clone())],
            ]);
            let cc = block_diag(&[&eye(1), &ti]);
            sdp.psd(Affine::sandwich(&t(&cc), &lmi, &cc));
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
        basis_from: vec![0],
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
    let sigma = controller::linalg::max_eig(&(&(&t(&m.h1) * r) * &m.h1));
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
/// The solver works in the coordinates W4 = T W T' given by `basis` = [T] (T = I: as printed), with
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
    basis: &[Mat<f64>],
) -> Built {
    let basis = &basis[0];
    let mut sdp = Sdp::new();
    let w_hat = sdp.sym(3);
    let w4 = Affine::sandwich(basis, &w_hat, &t(basis));
    // C = T^-T, so that T^-1 W4 T^-T = W.
    let c = t(&controller::linalg::inv(basis));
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
        basis_from: vec![0],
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
