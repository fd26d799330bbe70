//! The IDMPC problem of one robot: prediction (20), cost (14), input box (19c) on u_e over the
//! whole horizon, terminal constraint (19d), as the SOCP (24) or as the same problem with a
//! quadratic objective. Each conic problem is built once; between solves only its data vectors
//! (b, and q for the quadratic form) change.

use super::{V2, V3};
use crate::linalg::{sqrt_psd, t};
use crate::model::ErrorModel;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use faer::Mat;
use interfaces::config::MpcForm;
use interfaces::msg::SolveStatus;

/// Why an IDMPC problem could not be built.
#[derive(Debug, Clone, thiserror::Error)]
pub enum MpcError {
    #[error("the prediction horizon must be at least 1")]
    Horizon,
    #[error("Clarabel rejected the IDMPC problem data: {0}")]
    Rejected(String),
}

/// The fixed data of one robot's problem.
#[derive(Debug, Clone)]
pub struct MpcSetup {
    pub horizon: usize,
    pub q: Mat<f64>,
    pub r: Mat<f64>,
    /// Terminal penalty P4 of (14).
    pub p4: Mat<f64>,
    /// Terminal set E_tcs = {x : x'P3x <= 1} of (19d).
    pub p3: Mat<f64>,
    pub u_min: V2,
    pub u_max: V2,
    /// m_ii = sum_j a_ij + g_i, the weight of the robot's own heading in psi of (14).
    pub m_ii: f64,
    pub form: MpcForm,
    /// Try the exact fast path ([`Mpc::solve`]) before the conic solver.
    pub fast_path: bool,
    /// Clarabel's iteration limit.
    pub max_iter: u32,
}

/// The iteration limit the controller gives Clarabel (its own default is 200; the IDMPC
/// problems take 8 to 20).
pub const MAX_ITER: u32 = 100;

/// The data that changes from solve to solve.
#[derive(Debug, Clone)]
pub struct MpcData {
    /// phi_hat(k|k).
    pub phi_hat: V3,
    /// The term held constant over the horizon in (19a): B_f f_hat(k) + H Y(k) (integrated
    /// designs), H Y(k) (nominal prediction with DIE) or zero.
    pub drift: V3,
    /// s_l = sum_j a_ij H2 phi_hat_j(k+l|k) for l = 1..P-1, from the neighbours' plans.
    pub neighbour_heading: Vec<f64>,
}

/// A solve's outcome.
#[derive(Debug, Clone)]
pub struct MpcSolution {
    pub status: SolveStatus,
    /// u_e(k+l|k), l = 0..P-1 (clipped into U against solver rounding).
    pub u: Vec<V2>,
    /// phi_hat(k+l|k), l = 0..P.
    pub phi: Vec<V3>,
    pub iterations: u32,
    /// Cost (14) without its constant l = 0 terms.
    pub cost: f64,
    /// Largest amount by which the solver's own answer left U (before the clip to U).
    pub box_violation: f64,
    /// The objective as the solver saw it (SOCP: the epigraph gamma of the whole cost;
    /// quadratic form: the cost less its constant part), to which its duality gap applies; on
    /// the exact fast path, the cost itself (no gap).
    pub objective: f64,
    /// max(1, |b| + |x| + |s|) (infinity norms) of the solver's answer: Clarabel stops when its
    /// primal residual, and so the box violation, is at most 1e-8 of this (in its equilibrated
    /// coordinates). 1 on the exact fast path, whose answer is in U exactly.
    pub residual_scale: f64,
    /// The answer came from the exact fast path (or its infeasibility certificate): no conic
    /// solve ran.
    pub fast: bool,
    /// Which way the answer was found.
    pub path: SolvePath,
}

/// How a solve was answered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SolvePath {
    /// The unconstrained minimiser (in U, meeting (19d)).
    Unconstrained,
    /// The box-constrained minimiser (U binds; meeting (19d)).
    Box,
    /// The minimiser on the terminal ellipsoid ((19d) binds; in U).
    Ellipsoid,
    /// Clarabel.
    #[default]
    Conic,
    /// (19d) proved unreachable under U by a lower bound (no conic solve).
    Certificate,
}

fn status_of(s: SolverStatus) -> SolveStatus {
    match s {
        SolverStatus::Solved => SolveStatus::Solved,
        SolverStatus::AlmostSolved => SolveStatus::AlmostSolved,
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
            SolveStatus::Infeasible
        }
        SolverStatus::DualInfeasible | SolverStatus::AlmostDualInfeasible => SolveStatus::Unbounded,
        SolverStatus::MaxIterations | SolverStatus::MaxTime => SolveStatus::MaxIterations,
        _ => SolveStatus::NumericalError,
    }
}

/// Dense-to-CSC with explicit zeros kept, so that data updates stay allowed.
fn csc(m: &Mat<f64>, upper_only: bool) -> CscMatrix<f64> {
    let (mut ri, mut cj, mut v) = (Vec::new(), Vec::new(), Vec::new());
    for j in 0..m.ncols() {
        for i in 0..m.nrows() {
            if upper_only && i > j {
                continue;
            }
            if m[(i, j)] != 0.0 || upper_only {
                ri.push(i);
                cj.push(j);
                v.push(m[(i, j)]);
            }
        }
    }
    CscMatrix::new_from_triplets(m.nrows(), m.ncols(), ri, cj, v)
}

/// One robot's IDMPC problem, built once.
pub struct Mpc {
    pub setup: MpcSetup,
    n_u: usize,
    /// Prediction (20): Phi = A_bar phi_hat + B_bar U + D_bar d (3P rows).
    a_bar: Mat<f64>,
    b_bar: Mat<f64>,
    d_bar: Mat<f64>,
    /// Q_tilde^1/2 = blockdiag(Q^1/2, ..., Q^1/2, P4^1/2) and P3^1/2.
    q_half: Mat<f64>,
    p3_half: Mat<f64>,
    /// S_psi: rows l = 1..P-1 pick m_ii H2 phi(k+l).
    s_psi: Mat<f64>,
    /// Q_tilde (3P x 3P) and B_bar' Q_tilde, B_bar' S' for the quadratic form.
    q_tilde: Mat<f64>,
    /// H^-1 B_bar', H = B_bar' Q_tilde B_bar + R_tilde + (S B_bar)' S B_bar: the unconstrained
    /// minimiser is -H^-1 B_bar' w for the linear term B_bar' w of the cost.
    h_inv_bt: Mat<f64>,
    /// H itself, for the box-constrained fast path.
    hess: Mat<f64>,
    /// The terminal constraint in U: |M U + c| <= 1 with M = P3^1/2 B_P (B_P: the rows of
    /// phi(k+P) in B_bar) and c = P3^1/2 F_P. Kept: M, H^-1 M', and the eigen-decomposition
    /// V diag(s) V' of S = M H^-1 M' (3 x 3).
    m_term: Mat<f64>,
    h_inv_mt: Mat<f64>,
    s_vecs: Mat<f64>,
    s_vals: [f64; 3],
    main: DefaultSolver<f64>,
    relaxed: DefaultSolver<f64>,
}

impl std::fmt::Debug for Mpc {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Mpc")
            .field("setup", &self.setup)
            .finish_non_exhaustive()
    }
}

/// Which problem to solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variant {
    /// With the terminal constraint (19d).
    Full,
    /// Without (19d): the first fallback when (19d) cannot be met.
    Relaxed,
}

impl Mpc {
    pub fn new(model: &ErrorModel, setup: MpcSetup) -> Result<Mpc, MpcError> {
        if setup.horizon == 0 {
            return Err(MpcError::Horizon);
        }
        let p = setup.horizon;
        let n_u = 2 * p;
        let a = &model.a_e;
        let b = &model.b_e;
        // Powers A^l, l = 0..P.
        let mut pow = vec![Mat::<f64>::identity(3, 3)];
        for l in 1..=p {
            pow.push(a * &pow[l - 1]);
        }
        let mut a_bar = Mat::zeros(3 * p, 3);
        let mut b_bar = Mat::zeros(3 * p, n_u);
        let mut d_bar = Mat::zeros(3 * p, 3);
        for l in 1..=p {
            let mut dsum = Mat::<f64>::zeros(3, 3);
            for j in 0..l {
                dsum = &dsum + &pow[j];
            }
            for r in 0..3 {
                for c in 0..3 {
                    a_bar[(3 * (l - 1) + r, c)] = pow[l][(r, c)];
                    d_bar[(3 * (l - 1) + r, c)] = dsum[(r, c)];
                }
                // phi(k+l) depends on u(k+j), j < l, through A^(l-1-j) B_e.
                for j in 0..l {
                    let ab = &pow[l - 1 - j] * b;
                    for c in 0..2 {
                        b_bar[(3 * (l - 1) + r, 2 * j + c)] = ab[(r, c)];
                    }
                }
            }
        }
        let qh = sqrt_psd(&setup.q);
        let p4h = sqrt_psd(&setup.p4);
        let mut q_half = Mat::zeros(3 * p, 3 * p);
        let mut q_tilde = Mat::zeros(3 * p, 3 * p);
        for l in 0..p {
            let (blk, full) = if l + 1 == p {
                (&p4h, &setup.p4)
            } else {
                (&qh, &setup.q)
            };
            for r in 0..3 {
                for c in 0..3 {
                    q_half[(3 * l + r, 3 * l + c)] = blk[(r, c)];
                    q_tilde[(3 * l + r, 3 * l + c)] = full[(r, c)];
                }
            }
        }
        let mut s_psi = Mat::zeros(p.saturating_sub(1), 3 * p);
        for l in 1..p {
            s_psi[(l - 1, 3 * (l - 1) + 2)] = setup.m_ii;
        }
        let p3_half = sqrt_psd(&setup.p3);
        let r_half = sqrt_psd(&setup.r);
        let hess = hessian(&setup, &b_bar, &q_tilde, &s_psi);
        let h_inv = crate::linalg::inv(&hess);
        let h_inv_bt = &h_inv * t(&b_bar);
        let b_p = Mat::from_fn(3, n_u, |r, c| b_bar[(3 * (p - 1) + r, c)]);
        let m_term = &p3_half * &b_p;
        let h_inv_mt = &h_inv * t(&m_term);
        let s_mat = crate::linalg::sym(&(&m_term * &h_inv_mt));
        let (s_vecs, s_vals) = match s_mat.self_adjoint_eigen(faer::Side::Lower) {
            Ok(e) => {
                let d = e.S().column_vector();
                (e.U().to_owned(), [d[0], d[1], d[2]])
            }
            Err(_) => (Mat::zeros(3, 3), [f64::NAN; 3]),
        };
        let build = |terminal: bool| {
            build_solver(
                &setup, &b_bar, &hess, &q_half, &r_half, &s_psi, &p3_half, terminal,
            )
        };
        let main = build(true)?;
        let relaxed = build(false)?;
        Ok(Mpc {
            setup,
            n_u,
            a_bar,
            b_bar,
            d_bar,
            q_half,
            p3_half,
            s_psi,
            q_tilde,
            h_inv_bt,
            hess: hess.clone(),
            m_term,
            h_inv_mt,
            s_vecs,
            s_vals,
            main,
            relaxed,
        })
    }

    /// F = A_bar phi_hat + D_bar d: the prediction (20) with U = 0.
    fn free_response(&self, data: &MpcData) -> Vec<f64> {
        let n = self.a_bar.nrows();
        (0..n)
            .map(|i| {
                (0..3)
                    .map(|c| {
                        self.a_bar[(i, c)] * data.phi_hat[c] + self.d_bar[(i, c)] * data.drift[c]
                    })
                    .sum()
            })
            .collect()
    }

    fn mat_vec(m: &Mat<f64>, v: &[f64]) -> Vec<f64> {
        (0..m.nrows())
            .map(|i| (0..m.ncols()).map(|j| m[(i, j)] * v[j]).sum())
            .collect()
    }

    /// w = Q_tilde F - S' (s - S F): the cost (14) in U is U'HU + 2 (B_bar' w)'U + const.
    fn linear_term(&self, f: &[f64], resid: &[f64]) -> Vec<f64> {
        let p = self.setup.horizon;
        let qtf = Self::mat_vec(&self.q_tilde, f);
        (0..3 * p)
            .map(|i| {
                qtf[i]
                    - (0..resid.len())
                        .map(|l| self.s_psi[(l, i)] * resid[l])
                        .sum::<f64>()
            })
            .collect()
    }

    /// s - S F: the psi residual of (14) at U = 0.
    fn psi_residual(&self, data: &MpcData, f: &[f64]) -> Vec<f64> {
        let p = self.setup.horizon;
        let sf = Self::mat_vec(&self.s_psi, f);
        (0..p.saturating_sub(1))
            .map(|l| data.neighbour_heading.get(l).copied().unwrap_or(0.0) - sf[l])
            .collect()
    }

    /// The exact fast path: the unconstrained minimiser U* = -H^-1 B_bar' w of the strictly
    /// convex cost (14). If it lies in U (19c) and, for the full problem, meets (19d), it is
    /// the optimum of the constrained problem too (a feasible global minimiser of the
    /// objective), in either conic form. If U binds, the box-constrained minimiser (an
    /// active-set method that stops only where the KKT conditions hold) is the optimum when it
    /// meets (19d). If only (19d) binds, the minimiser on the terminal ellipsoid (a scalar root
    /// of the KKT conditions) is the optimum when it lies in U. Otherwise (both bind, or the
    /// active-set method does not settle) None, and the conic solver runs.
    pub fn exact_fast_path(&self, data: &MpcData, terminal: bool) -> Option<MpcSolution> {
        let f = self.free_response(data);
        let resid = self.psi_residual(data, &f);
        let w = self.linear_term(&f, &resid);
        let x: Vec<f64> = Self::mat_vec(&self.h_inv_bt, &w)
            .into_iter()
            .map(|v| -v)
            .collect();
        let in_box = |x: &[f64]| {
            x.iter().enumerate().all(|(j, &v)| {
                v.is_finite() && self.setup.u_min[j % 2] <= v && v <= self.setup.u_max[j % 2]
            })
        };
        let level = |phi: &[V3]| -> f64 {
            let end = phi[self.setup.horizon];
            (0..3)
                .map(|i| {
                    (0..3)
                        .map(|j| end[i] * self.setup.p3[(i, j)] * end[j])
                        .sum::<f64>()
                })
                .sum()
        };
        let done = |u: Vec<V2>, phi: Vec<V3>, path: SolvePath| {
            let cost = self.cost(data, &u, &phi);
            Some(MpcSolution {
                status: SolveStatus::Solved,
                u,
                phi,
                iterations: 0,
                cost,
                box_violation: 0.0,
                objective: cost,
                residual_scale: 1.0,
                fast: true,
                path,
            })
        };
        let chunks = |x: &[f64]| -> Vec<V2> { x.chunks(2).map(|c| [c[0], c[1]]).collect() };
        let u = chunks(&x);
        let phi = self.rollout(data, &u);
        let free_level = if terminal { level(&phi) } else { 0.0 };
        if in_box(&x) && free_level <= 1.0 {
            return done(u, phi, SolvePath::Unconstrained);
        }
        if !in_box(&x) {
            // U binds: the box-constrained minimiser, then (19d) checked at it.
            let g: Vec<f64> = (0..self.n_u)
                .map(|j| (0..w.len()).map(|i| self.b_bar[(i, j)] * w[i]).sum())
                .collect();
            let xb = box_qp(&self.hess, &g, &x, self.setup.u_min, self.setup.u_max)?;
            let u = chunks(&xb);
            let phi = self.rollout(data, &u);
            if terminal && !level(&phi).le(&1.0) {
                return None;
            }
            return done(u, phi, SolvePath::Box);
        }
        if !terminal || free_level.is_nan() || free_level <= 1.0 {
            return None;
        }
        // (19d) binds: the minimiser on the ellipsoid |M U + c| = 1 from the KKT conditions
        // (H + lambda M'M) U = -(g + lambda M'c), lambda > 0. With z = M U + c it is
        // z = (I + lambda S)^-1 z0, z0 = M U* + c, U = U* - lambda H^-1 M' z; |z(lambda)| falls
        // monotonically, and Newton's method from lambda = 0 finds |z| = 1 from below in
        // lambda. If that U is in U (19c), the box's multipliers are zero and the KKT
        // conditions of the whole convex problem hold: it is the optimum.
        if !self.s_vals.iter().all(|v| *v > 0.0) {
            return None;
        }
        let fp = &f[3 * (self.setup.horizon - 1)..];
        let z0: Vec<f64> = (0..3)
            .map(|r| {
                (0..3).map(|c| self.p3_half[(r, c)] * fp[c]).sum::<f64>()
                    + (0..self.n_u)
                        .map(|j| self.m_term[(r, j)] * x[j])
                        .sum::<f64>()
            })
            .collect();
        let w: Vec<f64> = (0..3)
            .map(|i| (0..3).map(|r| self.s_vecs[(r, i)] * z0[r]).sum())
            .collect();
        // phi(lambda) = sum_i w_i^2 / (1 + lambda s_i)^2 - 1, convex and decreasing.
        let mut lambda = 0.0f64;
        for _ in 0..100 {
            let (mut g, mut dg) = (-1.0, 0.0);
            for i in 0..3 {
                let d = 1.0 + lambda * self.s_vals[i];
                g += w[i] * w[i] / (d * d);
                dg -= 2.0 * w[i] * w[i] * self.s_vals[i] / (d * d * d);
            }
            if !(g.is_finite() && dg < 0.0) {
                return None;
            }
            let step = g / dg;
            lambda -= step;
            if step.abs() <= 1e-14 * lambda.max(1e-300) {
                break;
            }
        }
        let zl: Vec<f64> = (0..3)
            .map(|r| {
                (0..3)
                    .map(|i| self.s_vecs[(r, i)] * w[i] / (1.0 + lambda * self.s_vals[i]))
                    .sum()
            })
            .collect();
        let xl: Vec<f64> = (0..self.n_u)
            .map(|j| x[j] - lambda * (0..3).map(|r| self.h_inv_mt[(j, r)] * zl[r]).sum::<f64>())
            .collect();
        if !(lambda > 0.0 && in_box(&xl)) {
            return None;
        }
        let u = chunks(&xl);
        let phi = self.rollout(data, &u);
        // On the boundary to rounding; Clarabel's answers are held to 1e-8 of it too.
        if !level(&phi).le(&(1.0 + 1e-9)) {
            return None;
        }
        done(u, phi, SolvePath::Ellipsoid)
    }

    /// An exact certificate that (19d) cannot be met by any U in the box: for every y,
    /// |M U + c|^2 >= 2 y'(M U + c) - |y|^2, and the right side's minimum over the box is
    /// 2 y'c - |y|^2 + 2 sum_j min(l_j (M'y)_j, u_j (M'y)_j). If that exceeds 1 for some y, the
    /// full problem is infeasible. y is the residual M U + c after a few projected-gradient
    /// steps on |M U + c|^2 over the box (any y gives a valid bound; a good one a tight bound).
    /// False means only "not proved": Clarabel decides.
    pub fn terminal_unreachable(&self, data: &MpcData) -> bool {
        let p = self.setup.horizon;
        let f = self.free_response(data);
        let fp = &f[3 * (p - 1)..];
        let c: Vec<f64> = (0..3)
            .map(|r| (0..3).map(|k| self.p3_half[(r, k)] * fp[k]).sum())
            .collect();
        let (lo, hi) = (
            |j: usize| self.setup.u_min[j % 2],
            |j: usize| self.setup.u_max[j % 2],
        );
        let resid = |u: &[f64]| -> Vec<f64> {
            (0..3)
                .map(|r| {
                    c[r] + (0..self.n_u)
                        .map(|j| self.m_term[(r, j)] * u[j])
                        .sum::<f64>()
                })
                .collect()
        };
        // Step 1 / |M|_F^2 keeps the projected gradient steps stable (|M|_2 <= |M|_F).
        let norm2: f64 = (0..3)
            .flat_map(|r| (0..self.n_u).map(move |j| (r, j)))
            .map(|(r, j)| self.m_term[(r, j)].powi(2))
            .sum();
        if !(norm2.is_finite() && norm2 > 0.0) {
            return false;
        }
        let mut u: Vec<f64> = (0..self.n_u).map(|j| 0.0f64.clamp(lo(j), hi(j))).collect();
        for _ in 0..30 {
            let z = resid(&u);
            for (j, uj) in u.iter_mut().enumerate() {
                let g: f64 = (0..3).map(|r| self.m_term[(r, j)] * z[r]).sum();
                *uj = (*uj - g / norm2).clamp(lo(j), hi(j));
            }
        }
        let y = resid(&u);
        let bound = 2.0 * (0..3).map(|r| y[r] * c[r]).sum::<f64>()
            - (0..3).map(|r| y[r] * y[r]).sum::<f64>()
            + 2.0
                * (0..self.n_u)
                    .map(|j| {
                        let mty: f64 = (0..3).map(|r| self.m_term[(r, j)] * y[r]).sum();
                        (lo(j) * mty).min(hi(j) * mty)
                    })
                    .sum::<f64>();
        // A margin against rounding in the bound, and above the 1e-8 to which Clarabel meets
        // (19d) when it solves a problem at the edge.
        bound.is_finite() && bound > 1.0 + 1e-6
    }

    /// The b vector (and, in the quadratic form, q) for the current data.
    fn vectors(&self, data: &MpcData, terminal: bool) -> (Vec<f64>, Option<Vec<f64>>) {
        let p = self.setup.horizon;
        let f = self.free_response(data);
        let resid = self.psi_residual(data, &f);
        let mut b = Vec::new();
        let mut q = None;
        match self.setup.form {
            MpcForm::Socp => {
                let qf = Self::mat_vec(&self.q_half, &f);
                b.push(1.0);
                b.extend(qf.iter().map(|x| 2.0 * x));
                b.extend(std::iter::repeat_n(0.0, self.n_u));
                b.extend(resid.iter().map(|x| 2.0 * x));
                b.push(1.0);
            }
            MpcForm::Quadratic => {
                // q = 2 B_bar' w
                let w = self.linear_term(&f, &resid);
                q = Some(
                    (0..self.n_u)
                        .map(|j| 2.0 * (0..3 * p).map(|i| self.b_bar[(i, j)] * w[i]).sum::<f64>())
                        .collect(),
                );
            }
        }
        if terminal {
            let fp = &f[3 * (p - 1)..3 * p];
            b.push(1.0);
            for r in 0..3 {
                b.push((0..3).map(|c| self.p3_half[(r, c)] * fp[c]).sum());
            }
        }
        for j in 0..self.n_u {
            b.push(self.setup.u_max[j % 2]);
        }
        for j in 0..self.n_u {
            b.push(-self.setup.u_min[j % 2]);
        }
        (b, q)
    }

    /// Solves the problem for the given data: the exact fast path first (when enabled), then
    /// Clarabel.
    pub fn solve(&mut self, data: &MpcData, variant: Variant) -> MpcSolution {
        let terminal = variant == Variant::Full;
        if self.setup.fast_path {
            if let Some(sol) = self.exact_fast_path(data, terminal) {
                return sol;
            }
            if terminal && self.terminal_unreachable(data) {
                return MpcSolution {
                    status: SolveStatus::Infeasible,
                    path: SolvePath::Certificate,
                    fast: true,
                    ..self.failed(data)
                };
            }
        }
        let (b, q) = self.vectors(data, terminal);
        let solver = if terminal {
            &mut self.main
        } else {
            &mut self.relaxed
        };
        let updated =
            solver.update_b(&b).is_ok() && q.as_ref().is_none_or(|q| solver.update_q(q).is_ok());
        if !updated {
            return self.failed(data);
        }
        solver.solve();
        let sol = &solver.solution;
        let status = status_of(sol.status);
        let iterations = sol.iterations;
        if !matches!(status, SolveStatus::Solved | SolveStatus::AlmostSolved) {
            return MpcSolution {
                status,
                iterations,
                ..self.failed(data)
            };
        }
        let box_violation = (0..self.n_u)
            .map(|j| {
                let (lo, hi) = (self.setup.u_min[j % 2], self.setup.u_max[j % 2]);
                (lo - sol.x[j]).max(sol.x[j] - hi).max(0.0)
            })
            .fold(0.0, f64::max);
        let u: Vec<V2> = (0..self.setup.horizon)
            .map(|l| {
                [
                    sol.x[2 * l].clamp(self.setup.u_min[0], self.setup.u_max[0]),
                    sol.x[2 * l + 1].clamp(self.setup.u_min[1], self.setup.u_max[1]),
                ]
            })
            .collect();
        let inf = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let residual_scale = (inf(&b) + inf(&sol.x) + inf(&sol.s)).max(1.0);
        let objective = sol.obj_val;
        let phi = self.rollout(data, &u);
        let cost = self.cost(data, &u, &phi);
        MpcSolution {
            status,
            u,
            phi,
            iterations,
            cost,
            box_violation,
            objective,
            residual_scale,
            fast: false,
            path: SolvePath::Conic,
        }
    }

    fn failed(&self, data: &MpcData) -> MpcSolution {
        MpcSolution {
            status: SolveStatus::NumericalError,
            u: Vec::new(),
            phi: vec![data.phi_hat],
            iterations: 0,
            cost: f64::NAN,
            box_violation: 0.0,
            objective: f64::NAN,
            residual_scale: f64::NAN,
            fast: false,
            path: SolvePath::Conic,
        }
    }

    /// phi(k+l|k), l = 0..P, from (19a) with the drift held constant.
    pub fn rollout(&self, data: &MpcData, u: &[V2]) -> Vec<V3> {
        let mut uu = vec![0.0; self.n_u];
        for (l, ul) in u.iter().enumerate().take(self.setup.horizon) {
            uu[2 * l] = ul[0];
            uu[2 * l + 1] = ul[1];
        }
        let f = self.free_response(data);
        let bu = Self::mat_vec(&self.b_bar, &uu);
        let mut phi = vec![data.phi_hat];
        for l in 0..self.setup.horizon {
            phi.push([
                f[3 * l] + bu[3 * l],
                f[3 * l + 1] + bu[3 * l + 1],
                f[3 * l + 2] + bu[3 * l + 2],
            ]);
        }
        phi
    }

    /// The decision-dependent part of (14): sum_{l=1}^{P-1} (|phi|_Q^2 + psi^2) +
    /// sum_{l=0}^{P-1} |u|_R^2 + |phi(k+P)|_P4^2.
    pub fn cost(&self, data: &MpcData, u: &[V2], phi: &[V3]) -> f64 {
        let p = self.setup.horizon;
        let quad = |m: &Mat<f64>, x: &[f64]| -> f64 {
            (0..x.len())
                .map(|i| (0..x.len()).map(|j| x[i] * m[(i, j)] * x[j]).sum::<f64>())
                .sum()
        };
        let mut j = 0.0;
        for l in 1..=p {
            let m = if l == p {
                &self.setup.p4
            } else {
                &self.setup.q
            };
            j += quad(m, &phi[l]);
            if l < p {
                let s = data.neighbour_heading.get(l - 1).copied().unwrap_or(0.0);
                j += (s - self.setup.m_ii * phi[l][2]).powi(2);
            }
        }
        for ul in u {
            j += quad(&self.setup.r, ul);
        }
        j
    }
}

/// min U'HU + 2 g'U over the box lo <= U <= hi (lo, hi per input, repeated along the horizon)
/// by a primal-dual active-set method, started from the unconstrained minimiser `x0`. It
/// returns only a point that meets the problem's KKT conditions (in the box, zero gradient on
/// the free inputs, and on the bound ones a gradient pointing out of the box), which for a
/// strictly convex H is the minimiser; None if the active set does not settle.
fn box_qp(h: &Mat<f64>, g: &[f64], x0: &[f64], lo: V2, hi: V2) -> Option<Vec<f64>> {
    #[derive(Clone, Copy, PartialEq)]
    enum At {
        Free,
        Lo,
        Hi,
    }
    let n = g.len();
    let (l, u) = (|j: usize| lo[j % 2], |j: usize| hi[j % 2]);
    let mut at: Vec<At> = (0..n)
        .map(|j| {
            if x0[j] < l(j) {
                At::Lo
            } else if x0[j] > u(j) {
                At::Hi
            } else {
                At::Free
            }
        })
        .collect();
    let scale = 1.0 + g.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    for _ in 0..4 * n {
        let mut x: Vec<f64> = (0..n)
            .map(|j| match at[j] {
                At::Lo => l(j),
                At::Hi => u(j),
                At::Free => 0.0,
            })
            .collect();
        let free: Vec<usize> = (0..n).filter(|&j| at[j] == At::Free).collect();
        // H_FF x_F = -(g_F + H_FA x_A)
        let rhs: Vec<f64> = free
            .iter()
            .map(|&i| {
                -(g[i]
                    + (0..n)
                        .filter(|&j| at[j] != At::Free)
                        .map(|j| h[(i, j)] * x[j])
                        .sum::<f64>())
            })
            .collect();
        let sub: Vec<f64> = free
            .iter()
            .flat_map(|&i| free.iter().map(move |&j| h[(i, j)]))
            .collect();
        let xf = chol_solve(&sub, &rhs)?;
        for (k, &j) in free.iter().enumerate() {
            x[j] = xf[k];
        }
        // Half the gradient, Hx + g; the bound inputs' multipliers follow from it.
        let grad: Vec<f64> = (0..n)
            .map(|i| g[i] + (0..n).map(|j| h[(i, j)] * x[j]).sum::<f64>())
            .collect();
        let tol = 1e-12 * scale;
        let mut next = at.clone();
        for j in 0..n {
            next[j] = match at[j] {
                At::Free if x[j] > u(j) => At::Hi,
                At::Free if x[j] < l(j) => At::Lo,
                // At the upper bound the cost must fall going up (gradient <= 0), at the
                // lower bound going down.
                At::Hi if grad[j] > tol => At::Free,
                At::Lo if grad[j] < -tol => At::Free,
                s => s,
            };
        }
        if next == at {
            return x.iter().all(|v| v.is_finite()).then_some(x);
        }
        at = next;
    }
    None
}

/// Solves A x = b for a symmetric positive definite A (row-major, n x n) by Cholesky; None if
/// A is not positive definite to rounding.
fn chol_solve(a: &[f64], b: &[f64]) -> Option<Vec<f64>> {
    let n = b.len();
    let mut lf = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let s = a[i * n + j] - (0..j).map(|k| lf[i * n + k] * lf[j * n + k]).sum::<f64>();
            if i == j {
                if !s.gt(&0.0) {
                    return None;
                }
                lf[i * n + i] = s.sqrt();
            } else {
                lf[i * n + j] = s / lf[j * n + j];
            }
        }
    }
    let mut y = vec![0.0; n];
    for i in 0..n {
        y[i] = (b[i] - (0..i).map(|k| lf[i * n + k] * y[k]).sum::<f64>()) / lf[i * n + i];
    }
    let mut x = vec![0.0; n];
    for i in (0..n).rev() {
        x[i] = (y[i] - (i + 1..n).map(|k| lf[k * n + i] * x[k]).sum::<f64>()) / lf[i * n + i];
    }
    Some(x)
}

/// H = B_bar' Q_tilde B_bar + R_tilde + (S B_bar)' S B_bar (symmetrised): the cost (14) is
/// U'HU + 2 (B_bar' w)'U + const.
fn hessian(setup: &MpcSetup, b_bar: &Mat<f64>, q_tilde: &Mat<f64>, s_psi: &Mat<f64>) -> Mat<f64> {
    let p = setup.horizon;
    let n_u = 2 * p;
    let sb = s_psi * b_bar;
    let mut r_tilde = Mat::zeros(n_u, n_u);
    for l in 0..p {
        for r in 0..2 {
            for c in 0..2 {
                r_tilde[(2 * l + r, 2 * l + c)] = setup.r[(r, c)];
            }
        }
    }
    let h = &(&(&t(b_bar) * q_tilde) * b_bar) + &(&r_tilde + &(&t(&sb) * &sb));
    crate::linalg::sym(&h)
}

/// Builds one Clarabel solver (A, P, cones fixed; b and q set at each solve).
#[allow(clippy::too_many_arguments)]
fn build_solver(
    setup: &MpcSetup,
    b_bar: &Mat<f64>,
    hess: &Mat<f64>,
    q_half: &Mat<f64>,
    r_half: &Mat<f64>,
    s_psi: &Mat<f64>,
    p3_half: &Mat<f64>,
    terminal: bool,
) -> Result<DefaultSolver<f64>, MpcError> {
    let p = setup.horizon;
    let n_u = 2 * p;
    let socp = setup.form == MpcForm::Socp;
    let n = if socp { n_u + 1 } else { n_u };
    let mut rows: Vec<Vec<f64>> = Vec::new();
    let mut cones = Vec::new();
    let row = |coef_u: &[f64], coef_g: f64| -> Vec<f64> {
        let mut r = coef_u.to_vec();
        if socp {
            r.push(coef_g);
        }
        r
    };
    if socp {
        // || [2 Q^1/2 Phi; 2 R^1/2 U; 2 Psi; 1 - gamma] || <= 1 + gamma, s = b - A x.
        rows.push(row(&vec![0.0; n_u], -1.0));
        let qb = q_half * b_bar;
        for i in 0..qb.nrows() {
            let c: Vec<f64> = (0..n_u).map(|j| -2.0 * qb[(i, j)]).collect();
            rows.push(row(&c, 0.0));
        }
        for l in 0..p {
            for r in 0..2 {
                let mut c = vec![0.0; n_u];
                for cc in 0..2 {
                    c[2 * l + cc] = -2.0 * r_half[(r, cc)];
                }
                rows.push(row(&c, 0.0));
            }
        }
        // Psi = s - S (B U + F): the U coefficient in s - A x form is +2 S B.
        let sb = s_psi * b_bar;
        for i in 0..sb.nrows() {
            let c: Vec<f64> = (0..n_u).map(|j| 2.0 * sb[(i, j)]).collect();
            rows.push(row(&c, 0.0));
        }
        rows.push(row(&vec![0.0; n_u], 1.0));
        cones.push(SupportedConeT::SecondOrderConeT(
            1 + 3 * p + n_u + p.saturating_sub(1) + 1,
        ));
    }
    if terminal {
        rows.push(row(&vec![0.0; n_u], 0.0));
        let pb: Vec<Vec<f64>> = (0..3)
            .map(|r| {
                (0..n_u)
                    .map(|j| {
                        -(0..3)
                            .map(|c| p3_half[(r, c)] * b_bar[(3 * (p - 1) + c, j)])
                            .sum::<f64>()
                    })
                    .collect()
            })
            .collect();
        for c in pb {
            rows.push(row(&c, 0.0));
        }
        cones.push(SupportedConeT::SecondOrderConeT(4));
    }
    // Box (19c) on u_e over the whole horizon: u <= u_max, -u <= -u_min.
    for j in 0..n_u {
        let mut c = vec![0.0; n_u];
        c[j] = 1.0;
        rows.push(row(&c, 0.0));
    }
    for j in 0..n_u {
        let mut c = vec![0.0; n_u];
        c[j] = -1.0;
        rows.push(row(&c, 0.0));
    }
    cones.push(SupportedConeT::NonnegativeConeT(2 * n_u));
    let a = Mat::from_fn(rows.len(), n, |i, j| rows[i][j]);
    let (pm, q) = if socp {
        let mut q = vec![0.0; n];
        q[n_u] = 1.0;
        (Mat::zeros(n, n), q)
    } else {
        // P = 2 H
        (crate::linalg::scale(2.0, hess), vec![0.0; n])
    };
    let b = vec![0.0; rows.len()];
    // (Chordal decomposition, a field only with Clarabel's `sdp` feature, acts on PSD cones,
    // which this problem has none of.)
    // Clarabel's defaults otherwise. Measured on the recorded problems of the paper run (`fleet
    // bench`, development machine): iterative refinement off cuts the median solve from 134
    // to 92 us (quadratic form) and 421 to 268 us (SOCP), but some solves then end
    // AlmostSolved or NumericalError (other BLAS kernels' designs, or the SOCP form), and the
    // forms no longer agree to their duality gap; smaller static regularisation, looser
    // tolerances, equilibration off and objective scaling gain nothing worth their loss. The
    // exact fast path is the speed-up kept (docs/src/results/speed.md, "Speed").
    let settings = DefaultSettings {
        verbose: false,
        presolve_enable: false,
        input_sparse_dropzeros: false,
        max_iter: setup.max_iter,
        ..DefaultSettings::default()
    };
    let pcsc = if socp {
        CscMatrix::zeros((n, n))
    } else {
        csc(&pm, true)
    };
    DefaultSolver::new(&pcsc, &q, &csc(&a, false), &b, &cones, settings)
        .map_err(|e| MpcError::Rejected(format!("{e:?}")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::diag;
    use crate::online::oracle::{self, M3};
    use std::f64::consts::PI;

    const TS: f64 = 0.05;
    const VV: f64 = 4.0 * PI / 25.0;
    const WV: f64 = 2.0 * PI / 25.0;
    const Q: [f64; 3] = [5000.0, 5000.0, 100.0];
    const R: [f64; 2] = [20.0, 20.0];
    const M_II: f64 = 2.0;

    fn qm() -> M3 {
        [[Q[0], 0.0, 0.0], [0.0, Q[1], 0.0], [0.0, 0.0, Q[2]]]
    }

    /// An MPC of the paper's model with P = 8, the given P4, P3 = p3 I and box [lo, hi].
    fn mpc(p4: &M3, p3: f64, lo: V2, hi: V2, form: MpcForm, fast_path: bool) -> Mpc {
        Mpc::new(
            &ErrorModel::eq5(TS, VV, WV),
            MpcSetup {
                horizon: 8,
                q: diag(&Q),
                r: diag(&R),
                p4: oracle::to_mat(p4),
                p3: diag(&[p3; 3]),
                u_min: lo,
                u_max: hi,
                m_ii: M_II,
                form,
                fast_path,
                max_iter: MAX_ITER,
            },
        )
        .unwrap()
    }

    fn data(phi_hat: V3, drift: V3, s: Vec<f64>) -> MpcData {
        MpcData {
            phi_hat,
            drift,
            neighbour_heading: s,
        }
    }

    fn oracle_cost(m: &Mpc, d: &MpcData, u: &[V2]) -> f64 {
        let (a, b) = oracle::model(TS, VV, WV);
        let p4 = m.setup.p4.clone();
        let p4 = std::array::from_fn(|i| std::array::from_fn(|j| p4[(i, j)]));
        oracle::cost(
            &a,
            &b,
            &qm(),
            R,
            &p4,
            M_II,
            d.phi_hat,
            d.drift,
            &d.neighbour_heading,
            u,
        )
    }

    fn solved(s: SolveStatus) -> bool {
        matches!(s, SolveStatus::Solved | SolveStatus::AlmostSolved)
    }

    fn wide() -> (V2, V2) {
        ([-20.0, -20.0], [20.0, 20.0])
    }

    fn some_u() -> Vec<V2> {
        (0..8)
            .map(|l| {
                let x = l as f64;
                [0.3 * (0.7 * x).sin() - 0.1, 0.2 * (1.3 * x).cos()]
            })
            .collect()
    }

    #[test]
    fn the_condensed_prediction_is_the_model_stepped_sample_by_sample() {
        let (lo, hi) = wide();
        let m = mpc(&qm(), 1.0, lo, hi, MpcForm::Quadratic, true);
        let (a, b) = oracle::model(TS, VV, WV);
        let d = data([0.4, -0.2, 0.3], [0.001, -0.002, -0.01], vec![0.1; 7]);
        let u = some_u();
        let phi = m.rollout(&d, &u);
        let mut x = d.phi_hat;
        assert_eq!(phi[0], x);
        for l in 0..8 {
            x = oracle::step(&a, &b, x, u[l], d.drift);
            for i in 0..3 {
                assert!((phi[l + 1][i] - x[i]).abs() < 1e-12, "l = {l}: {phi:?}");
            }
        }
        // The cost (14) of the core is the cost summed along the simulation.
        let c = m.cost(&d, &u, &phi);
        assert!((c - oracle_cost(&m, &d, &u)).abs() < 1e-9 * c.abs());
    }

    /// With U and (19d) inactive, no neighbour term and P4 the Riccati solution of the stage
    /// weight, the finite-horizon optimum is the LQR law at every step: u(k) = -K phi(k).
    #[test]
    fn unconstrained_with_the_riccati_penalty_the_first_input_is_minus_k_phi() {
        let (a, b) = oracle::model(TS, VV, WV);
        // The formation term (s - m_ii theta)^2 with s = 0 weighs theta by m_ii^2 more.
        let mut q_eff = qm();
        q_eff[2][2] += M_II * M_II;
        let (p, k) = oracle::dare(&a, &b, &q_eff, R);
        let (lo, hi) = wide();
        let phi = [0.3, -0.2, 0.25];
        let d = data(phi, [0.0; 3], vec![0.0; 7]);
        let want = [
            -(0..3).map(|j| k[0][j] * phi[j]).sum::<f64>(),
            -(0..3).map(|j| k[1][j] * phi[j]).sum::<f64>(),
        ];
        for form in [MpcForm::Quadratic, MpcForm::Socp] {
            for fast in [true, false] {
                let mut m = mpc(&p, 1e-3, lo, hi, form, fast);
                let sol = m.solve(&d, Variant::Full);
                assert!(solved(sol.status), "{form:?} fast {fast}: {:?}", sol.status);
                assert_eq!(sol.fast, fast);
                let tol = if fast { 1e-9 } else { 1e-5 };
                for i in 0..2 {
                    assert!(
                        (sol.u[0][i] - want[i]).abs() < tol * (1.0 + want[i].abs()),
                        "{form:?} fast {fast}: u0 = {:?}, -K phi = {want:?}",
                        sol.u[0]
                    );
                }
            }
        }
    }

    /// d J / d u_j by central differences of the oracle cost (exact for a quadratic, up to
    /// rounding).
    fn gradient(m: &Mpc, d: &MpcData, u: &[V2]) -> Vec<f64> {
        let h = 1e-4;
        (0..2 * u.len())
            .map(|j| {
                let mut up = u.to_vec();
                let mut dn = u.to_vec();
                up[j / 2][j % 2] += h;
                dn[j / 2][j % 2] -= h;
                (oracle_cost(m, d, &up) - oracle_cost(m, d, &dn)) / (2.0 * h)
            })
            .collect()
    }

    #[test]
    fn with_active_box_constraints_the_kkt_conditions_hold() {
        let (lo, hi) = ([-0.5487, -0.4743], [0.6513, 0.6257]);
        let d = data([1.2, -0.8, 0.9], [0.0, 0.0, -0.01], vec![0.3; 7]);
        for form in [MpcForm::Quadratic, MpcForm::Socp] {
            for fast in [false, true] {
                let mut m = mpc(&qm(), 1e-3, lo, hi, form, fast);
                let sol = m.solve(&d, Variant::Relaxed);
                assert!(solved(sol.status), "{form:?}: {:?}", sol.status);
                // With the fast path, the active-set method answers (the box binds).
                assert_eq!(sol.fast, fast);
                let g = gradient(&m, &d, &sol.u);
                let scale = g.iter().fold(1.0f64, |a, x| a.max(x.abs()));
                // The SOCP form stops on the epigraph gamma of the whole cost, and its inputs are
                // only as exact as the square root of its gap (see the forms' agreement test).
                let tol = scale
                    * match form {
                        MpcForm::Quadratic => 1e-6,
                        MpcForm::Socp => 1e-4,
                    };
                let mut active = 0;
                for (j, gj) in g.iter().enumerate() {
                    let (u, l, h) = (sol.u[j / 2][j % 2], lo[j % 2], hi[j % 2]);
                    // Stationarity with the multipliers' signs: at the upper bound the cost may only
                    // fall going up (g <= 0), at the lower bound only going down (g >= 0).
                    // (The SOCP form's interior point stops about 1e-6 inside a bound.)
                    if (u - h).abs() < 1e-5 {
                        active += 1;
                        assert!(
                            *gj <= tol,
                            "{form:?} u_{j} at its upper bound, gradient {gj}"
                        );
                    } else if (u - l).abs() < 1e-5 {
                        active += 1;
                        assert!(
                            *gj >= -tol,
                            "{form:?} u_{j} at its lower bound, gradient {gj}"
                        );
                    } else {
                        assert!(
                            gj.abs() <= tol,
                            "{form:?} u_{j} = {u} inside, gradient {gj}"
                        );
                    }
                }
                assert!(active >= 2, "{form:?}: only {active} bounds active");
            }
        }
    }

    #[test]
    fn the_terminal_constraint_binds_exactly_when_the_free_optimum_leaves_the_set() {
        let (lo, hi) = wide();
        let d = data([0.4, -0.3, 0.2], [0.0; 3], vec![0.0; 7]);
        // The free optimum's terminal state, and P3 = p3 I scaled so that its level is 4
        // (outside E_tcs) or 1/4 (inside).
        let free = mpc(&qm(), 1e-3, lo, hi, MpcForm::Quadratic, true).solve(&d, Variant::Relaxed);
        assert!(free.fast);
        let end = free.phi[8];
        let n2 = end.iter().map(|x| x * x).sum::<f64>();
        for form in [MpcForm::Quadratic, MpcForm::Socp] {
            let mut out = mpc(&qm(), 4.0 / n2, lo, hi, form, true);
            let sol = out.solve(&d, Variant::Full);
            assert!(solved(sol.status), "{form:?}: {:?}", sol.status);
            let level = 4.0 / n2 * sol.phi[8].iter().map(|x| x * x).sum::<f64>();
            assert!(
                (level - 1.0).abs() < 1e-5,
                "{form:?}: active, level {level}"
            );
            assert!(sol.cost > free.cost * (1.0 + 1e-6));
            // The fast path's minimiser on the ellipsoid is Clarabel's.
            assert!(
                sol.fast,
                "{form:?}: the box is wide, the ellipsoid path applies"
            );
            let mut conic = mpc(&qm(), 4.0 / n2, lo, hi, form, false);
            let c = conic.solve(&d, Variant::Full);
            assert!(solved(c.status) && !c.fast);
            for l in 0..8 {
                for i in 0..2 {
                    assert!(
                        (sol.u[l][i] - c.u[l][i]).abs() < 1e-5 * (1.0 + c.u[l][i].abs()),
                        "{form:?} l = {l}: fast {:?} conic {:?}",
                        sol.u[l],
                        c.u[l]
                    );
                }
            }
            assert!((sol.cost - c.cost).abs() <= 1e-7 * c.cost);
            let mut inside = mpc(&qm(), 0.25 / n2, lo, hi, form, false);
            let sol = inside.solve(&d, Variant::Full);
            let level = 0.25 / n2 * sol.phi[8].iter().map(|x| x * x).sum::<f64>();
            assert!(level < 0.99, "{form:?}: inactive, level {level}");
            for l in 0..8 {
                for i in 0..2 {
                    assert!((sol.u[l][i] - free.u[l][i]).abs() < 1e-5, "{form:?}");
                }
            }
        }
    }

    #[test]
    fn the_fast_path_is_taken_only_when_exact() {
        let (lo, hi) = ([-0.5487, -0.4743], [0.6513, 0.6257]);
        let small = data([0.02, -0.01, 0.03], [0.0, 0.0, -0.005], vec![0.01; 7]);
        let large = data([1.2, -0.8, 0.9], [0.0; 3], vec![0.0; 7]);
        for form in [MpcForm::Quadratic, MpcForm::Socp] {
            let mut fast = mpc(&qm(), 1.0, lo, hi, form, true);
            let mut slow = mpc(&qm(), 1.0, lo, hi, form, false);
            let a = fast.solve(&small, Variant::Full);
            let b = slow.solve(&small, Variant::Full);
            assert!(a.fast && !b.fast && b.iterations > 0);
            for l in 0..8 {
                for i in 0..2 {
                    assert!((a.u[l][i] - b.u[l][i]).abs() < 1e-6, "{form:?} {a:?} {b:?}");
                }
            }
            // Far out, U binds: the active-set answer is the conic one (the quadratic form's
            // Clarabel answer; the SOCP form's stops at AlmostSolved here), and never costs
            // more than either.
            let a = fast.solve(&large, Variant::Relaxed);
            let b = slow.solve(&large, Variant::Relaxed);
            let q =
                mpc(&qm(), 1.0, lo, hi, MpcForm::Quadratic, false).solve(&large, Variant::Relaxed);
            assert!(a.path == SolvePath::Box && !b.fast && solved(b.status));
            assert_eq!(q.status, SolveStatus::Solved);
            assert!(
                a.cost <= b.cost.min(q.cost) * (1.0 + 1e-12),
                "{} {} {}",
                a.cost,
                b.cost,
                q.cost
            );
            assert!(
                (a.cost - q.cost).abs() <= 1e-8 * q.cost,
                "{} {}",
                a.cost,
                q.cost
            );
            for l in 0..8 {
                for i in 0..2 {
                    assert!((a.u[l][i] - q.u[l][i]).abs() < 1e-5, "{form:?} {a:?} {q:?}");
                }
            }
            // A tiny terminal set far out: no fast answer; the certificate proves (19d)
            // unreachable, and Clarabel, asked itself, agrees.
            let mut tiny = mpc(&qm(), 1e4, lo, hi, form, true);
            assert!(tiny.exact_fast_path(&large, true).is_none());
            let cert = tiny.solve(&large, Variant::Full);
            assert_eq!(
                (cert.status, cert.path),
                (SolveStatus::Infeasible, SolvePath::Certificate)
            );
            let mut conic = mpc(&qm(), 1e4, lo, hi, form, false);
            assert_eq!(
                conic.solve(&large, Variant::Full).status,
                SolveStatus::Infeasible
            );
            // Sound everywhere: wherever it claims (19d) unreachable, Clarabel finds the full
            // problem infeasible; and where Clarabel solves it, nothing is claimed.
            let (mut claims, mut solvable) = (0, 0);
            for scale in [0.05, 0.2, 0.5, 1.0, 1.5] {
                for p3 in [1.0, 1e2, 1e4] {
                    let d = data(
                        [1.2 * scale, -0.8 * scale, 0.9 * scale],
                        [0.0; 3],
                        vec![0.0; 7],
                    );
                    let cert = mpc(&qm(), p3, lo, hi, form, true).terminal_unreachable(&d);
                    let st = mpc(&qm(), p3, lo, hi, form, false)
                        .solve(&d, Variant::Full)
                        .status;
                    if cert {
                        claims += 1;
                        assert_eq!(st, SolveStatus::Infeasible, "{form:?} {scale} {p3}");
                    }
                    if solved(st) {
                        solvable += 1;
                        assert!(!cert);
                    }
                }
            }
            assert!(
                claims >= 3 && solvable >= 3,
                "{claims} claims, {solvable} solvable"
            );
            let near = data([0.01, 0.0, 0.0], [0.0; 3], vec![0.0; 7]);
            assert!(!tiny.terminal_unreachable(&near));
            assert!(solved(conic.solve(&near, Variant::Full).status));
        }
    }
}
