//! A small modelling layer over Clarabel for the LMI problems of the offline design: affine
//! matrix expressions in scalar decision variables, constraints `expr >= 0` in the PSD cone,
//! and `max log det X` through the exponential cone (the standard conic form: [X, Z; Z',
//! diag(Z)] >= 0 with Z lower triangular and t_i <= log Z_ii).

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use faer::Mat;
use serde::Serialize;
use std::f64::consts::SQRT_2;

/// An affine matrix expression C0 + sum_k x_k C_k.
#[derive(Debug, Clone)]
pub struct Affine {
    pub c0: Mat<f64>,
    terms: Vec<(usize, Mat<f64>)>,
}

impl Affine {
    pub fn constant(c0: Mat<f64>) -> Affine {
        Affine {
            c0,
            terms: Vec::new(),
        }
    }

    pub fn zeros(r: usize, c: usize) -> Affine {
        Affine::constant(Mat::zeros(r, c))
    }

    pub fn nrows(&self) -> usize {
        self.c0.nrows()
    }

    pub fn ncols(&self) -> usize {
        self.c0.ncols()
    }

    fn map(&self, f: impl Fn(&Mat<f64>) -> Mat<f64>) -> Affine {
        Affine {
            c0: f(&self.c0),
            terms: self.terms.iter().map(|(k, m)| (*k, f(m))).collect(),
        }
    }

    /// a * self
    pub fn lmul(a: &Mat<f64>, x: &Affine) -> Affine {
        x.map(|m| a * m)
    }

    /// self * a
    pub fn rmul(&self, a: &Mat<f64>) -> Affine {
        self.map(|m| m * a)
    }

    /// a * self * b
    pub fn sandwich(a: &Mat<f64>, x: &Affine, b: &Mat<f64>) -> Affine {
        x.map(|m| &(a * m) * b)
    }

    pub fn scale(&self, s: f64) -> Affine {
        self.map(|m| controller::linalg::scale(s, m))
    }

    pub fn t(&self) -> Affine {
        self.map(controller::linalg::t)
    }

    pub fn add(&self, other: &Affine) -> Affine {
        let mut out = self.clone();
        out.c0 = &out.c0 + &other.c0;
        for (k, m) in &other.terms {
            match out.terms.iter_mut().find(|(j, _)| j == k) {
                Some((_, acc)) => *acc = &*acc + m,
                None => out.terms.push((*k, m.clone())),
            }
        }
        out
    }

    pub fn sub(&self, other: &Affine) -> Affine {
        self.add(&other.scale(-1.0))
    }

    pub fn plus_const(&self, c: &Mat<f64>) -> Affine {
        let mut out = self.clone();
        out.c0 = &out.c0 + c;
        out
    }

    /// The value at a point x.
    pub fn value(&self, x: &[f64]) -> Mat<f64> {
        let mut v = self.c0.clone();
        for (k, m) in &self.terms {
            v = &v + &controller::linalg::scale(x[*k], m);
        }
        v
    }

    /// The trace, as a 1x1 expression.
    pub fn trace(&self) -> Affine {
        let tr = |m: &Mat<f64>| {
            let s: f64 = (0..m.nrows().min(m.ncols())).map(|i| m[(i, i)]).sum();
            Mat::from_fn(1, 1, |_, _| s)
        };
        self.map(tr)
    }

    /// Assembles a symmetric block matrix from its upper block triangle: `upper[r][c]` for
    /// c >= r, `None` meaning a zero block. Diagonal blocks must be present and square.
    pub fn sym_blocks(upper: &[Vec<Option<Affine>>]) -> Affine {
        let sizes: Vec<usize> = (0..upper.len())
            .map(|r| upper[r][r].as_ref().map_or(0, |b| b.nrows()))
            .collect();
        let offsets: Vec<usize> = sizes
            .iter()
            .scan(0, |acc, s| {
                let o = *acc;
                *acc += s;
                Some(o)
            })
            .collect();
        let n: usize = sizes.iter().sum();
        let mut out = Affine::zeros(n, n);
        for r in 0..upper.len() {
            for c in r..upper.len() {
                let Some(block) = upper[r].get(c).and_then(|b| b.as_ref()) else {
                    continue;
                };
                let place = |m: &Mat<f64>, transpose: bool| {
                    Mat::from_fn(n, n, |i, j| {
                        let (bi, bj) = if transpose { (j, i) } else { (i, j) };
                        let (ri, cj) = (offsets[r], offsets[c]);
                        if bi >= ri && bi < ri + sizes[r] && bj >= cj && bj < cj + sizes[c] {
                            m[(bi - ri, bj - cj)]
                        } else {
                            0.0
                        }
                    })
                };
                out = out.add(&block.map(|m| place(m, false)));
                if c != r {
                    out = out.add(&block.map(|m| place(m, true)));
                }
            }
        }
        out
    }
}

/// A scalar decision variable block, addressed by index.
#[derive(Debug, Clone, Copy)]
pub struct VarRange {
    pub start: usize,
    pub len: usize,
}

#[derive(Debug, Clone)]
enum Cone {
    Psd(Affine),
    Exp([Affine; 3]),
    Nonneg(Affine),
}

/// What Clarabel reported, in the crate's own terms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SdpStatus {
    Solved,
    AlmostSolved,
    /// Primal infeasible, with a certificate.
    Infeasible,
    AlmostInfeasible,
    /// Dual infeasible: the objective is unbounded, with a certificate.
    Unbounded,
    AlmostUnbounded,
    MaxIterations,
    NumericalError,
    InsufficientProgress,
    Other,
}

impl SdpStatus {
    fn from_clarabel(s: SolverStatus) -> SdpStatus {
        match s {
            SolverStatus::Solved => SdpStatus::Solved,
            SolverStatus::AlmostSolved => SdpStatus::AlmostSolved,
            SolverStatus::PrimalInfeasible => SdpStatus::Infeasible,
            SolverStatus::AlmostPrimalInfeasible => SdpStatus::AlmostInfeasible,
            SolverStatus::DualInfeasible => SdpStatus::Unbounded,
            SolverStatus::AlmostDualInfeasible => SdpStatus::AlmostUnbounded,
            SolverStatus::MaxIterations | SolverStatus::MaxTime => SdpStatus::MaxIterations,
            SolverStatus::NumericalError => SdpStatus::NumericalError,
            SolverStatus::InsufficientProgress => SdpStatus::InsufficientProgress,
            _ => SdpStatus::Other,
        }
    }

    pub fn is_solved(self) -> bool {
        matches!(self, SdpStatus::Solved | SdpStatus::AlmostSolved)
    }

    pub fn is_infeasible(self) -> bool {
        matches!(self, SdpStatus::Infeasible | SdpStatus::AlmostInfeasible)
    }

    pub fn is_unbounded(self) -> bool {
        matches!(self, SdpStatus::Unbounded | SdpStatus::AlmostUnbounded)
    }
}

/// A solver run.
#[derive(Debug, Clone)]
pub struct SdpSolution {
    pub status: SdpStatus,
    pub x: Vec<f64>,
    /// The dual variables; for an infeasible problem, the certificate ray.
    pub z: Vec<f64>,
    /// Objective of the minimisation as Clarabel reports it.
    pub objective: f64,
    pub iterations: u32,
}

/// A conic problem under construction: minimise q'x subject to the cones.
#[derive(Debug, Clone, Default)]
pub struct Sdp {
    n: usize,
    q: Vec<f64>,
    cones: Vec<Cone>,
}

impl Sdp {
    pub fn new() -> Sdp {
        Sdp::default()
    }

    fn alloc(&mut self, len: usize) -> VarRange {
        let r = VarRange { start: self.n, len };
        self.n += len;
        self.q.resize(self.n, 0.0);
        r
    }

    /// A symmetric n x n matrix variable.
    pub fn sym(&mut self, n: usize) -> Affine {
        let vars = self.alloc(n * (n + 1) / 2);
        let mut terms = Vec::new();
        let mut k = vars.start;
        for j in 0..n {
            for i in 0..=j {
                let m = Mat::from_fn(n, n, |a, b| {
                    if (a == i && b == j) || (a == j && b == i) {
                        1.0
                    } else {
                        0.0
                    }
                });
                terms.push((k, m));
                k += 1;
            }
        }
        Affine {
            c0: Mat::zeros(n, n),
            terms,
        }
    }

    /// A general r x c matrix variable.
    pub fn full(&mut self, r: usize, c: usize) -> Affine {
        let vars = self.alloc(r * c);
        let terms = (0..r * c)
            .map(|k| {
                let (i, j) = (k % r, k / r);
                (
                    vars.start + k,
                    Mat::from_fn(r, c, |a, b| if a == i && b == j { 1.0 } else { 0.0 }),
                )
            })
            .collect();
        Affine {
            c0: Mat::zeros(r, c),
            terms,
        }
    }

    /// expr >= 0 in the PSD cone (expr is symmetrised).
    pub fn psd(&mut self, expr: Affine) {
        assert_eq!(
            expr.nrows(),
            expr.ncols(),
            "a PSD constraint needs a square expression"
        );
        let s = expr.add(&expr.t()).scale(0.5);
        self.cones.push(Cone::Psd(s));
    }

    /// expr >= 0 elementwise (a column).
    pub fn nonneg(&mut self, expr: Affine) {
        self.cones.push(Cone::Nonneg(expr));
    }

    /// Adds `max log det X` to the objective (as `min -sum t_i`) and returns the expression
    /// sum t_i, which equals log det X at the optimum.
    pub fn maximize_log_det(&mut self, x: &Affine) -> Affine {
        let (sum, t) = self.log_det_epigraph(x);
        for i in t.start..t.start + t.len {
            self.q[i] -= 1.0;
        }
        sum
    }

    /// Adds variables t_i with sum t_i <= log det X (X >= 0 included) and returns sum t_i and
    /// the range of the t_i; a constraint on the sum bounds log det X from below.
    pub fn log_det_epigraph(&mut self, x: &Affine) -> (Affine, VarRange) {
        let n = x.nrows();
        // Z lower triangular: variables for i >= j.
        let zvars = self.alloc(n * (n + 1) / 2);
        let mut zterms = Vec::new();
        let mut k = zvars.start;
        // Column j of Z starts with its diagonal entry Z_jj.
        let mut diag_index = Vec::with_capacity(n);
        for j in 0..n {
            diag_index.push(k);
            for i in j..n {
                zterms.push((
                    k,
                    Mat::from_fn(n, n, |a, b| if a == i && b == j { 1.0 } else { 0.0 }),
                ));
                k += 1;
            }
        }
        let z = Affine {
            c0: Mat::zeros(n, n),
            terms: zterms,
        };
        let dz = Affine {
            c0: Mat::zeros(n, n),
            terms: (0..n)
                .map(|i| {
                    (
                        diag_index[i],
                        Mat::from_fn(n, n, |a, b| if a == i && b == i { 1.0 } else { 0.0 }),
                    )
                })
                .collect(),
        };
        self.psd(Affine::sym_blocks(&[
            vec![Some(x.clone()), Some(z)],
            vec![None, Some(dz)],
        ]));
        let t = self.alloc(n);
        let one = Affine::constant(Mat::from_fn(1, 1, |_, _| 1.0));
        let mut sum = Affine::zeros(1, 1);
        for (i, &zi) in diag_index.iter().enumerate() {
            let ti = Affine {
                c0: Mat::zeros(1, 1),
                terms: vec![(t.start + i, Mat::from_fn(1, 1, |_, _| 1.0))],
            };
            let zii = Affine {
                c0: Mat::zeros(1, 1),
                terms: vec![(zi, Mat::from_fn(1, 1, |_, _| 1.0))],
            };
            // (t_i, 1, Z_ii) in K_exp:  exp(t_i) <= Z_ii.
            self.cones.push(Cone::Exp([ti.clone(), one.clone(), zii]));
            sum = sum.add(&ti);
        }
        (sum, t)
    }

    pub fn n_vars(&self) -> usize {
        self.n
    }

    /// Solves with Clarabel at its default tolerances.
    pub fn solve(&self, max_iter: u32) -> SdpSolution {
        let data = self.assemble();
        let p = CscMatrix::zeros((self.n, self.n));
        let settings = DefaultSettings {
            verbose: false,
            max_iter,
            tol_gap_abs: super::evidence::GAP_TOL,
            tol_gap_rel: super::evidence::GAP_TOL,
            ..DefaultSettings::default()
        };
        match DefaultSolver::new(&p, &self.q, &data.a, &data.b, &data.cones, settings) {
            Ok(mut solver) => {
                solver.solve();
                let sol = &solver.solution;
                SdpSolution {
                    status: SdpStatus::from_clarabel(sol.status),
                    x: sol.x.clone(),
                    z: sol.z.clone(),
                    objective: sol.obj_val,
                    iterations: sol.iterations,
                }
            }
            Err(_) => SdpSolution {
                status: SdpStatus::NumericalError,
                x: vec![f64::NAN; self.n],
                z: vec![f64::NAN; data.b.len()],
                objective: f64::NAN,
                iterations: 0,
            },
        }
    }

    /// The problem in Clarabel's form: minimise q'x subject to A x + s = b, s in the cones.
    /// s = expr(x) = c0 + sum x_k C_k, so b = vec(c0) and A = -[vec(C_k)]; PSD cones are
    /// vectorised as Clarabel's upper triangle, column by column, off-diagonals times sqrt 2.
    fn assemble(&self) -> Assembled {
        let mut rows_i = Vec::new();
        let mut cols_j = Vec::new();
        let mut vals = Vec::new();
        let mut b = Vec::new();
        let mut cones = Vec::new();
        let mut push_rows = |entries: Vec<(f64, Vec<(usize, f64)>)>, b: &mut Vec<f64>| {
            for (c0, coefs) in entries {
                let row = b.len();
                b.push(c0);
                for (k, v) in coefs {
                    if v != 0.0 {
                        rows_i.push(row);
                        cols_j.push(k);
                        vals.push(-v);
                    }
                }
            }
        };
        for cone in &self.cones {
            match cone {
                Cone::Psd(e) => {
                    let n = e.nrows();
                    let mut entries = Vec::new();
                    for j in 0..n {
                        for i in 0..=j {
                            let w = if i == j { 1.0 } else { SQRT_2 };
                            entries.push((
                                w * e.c0[(i, j)],
                                e.terms.iter().map(|(k, m)| (*k, w * m[(i, j)])).collect(),
                            ));
                        }
                    }
                    push_rows(entries, &mut b);
                    cones.push(SupportedConeT::PSDTriangleConeT(n));
                }
                Cone::Exp(parts) => {
                    let entries = parts
                        .iter()
                        .map(|p| {
                            (
                                p.c0[(0, 0)],
                                p.terms.iter().map(|(k, m)| (*k, m[(0, 0)])).collect(),
                            )
                        })
                        .collect();
                    push_rows(entries, &mut b);
                    cones.push(SupportedConeT::ExponentialConeT());
                }
                Cone::Nonneg(e) => {
                    let entries = (0..e.nrows())
                        .map(|i| {
                            (
                                e.c0[(i, 0)],
                                e.terms.iter().map(|(k, m)| (*k, m[(i, 0)])).collect(),
                            )
                        })
                        .collect();
                    push_rows(entries, &mut b);
                    cones.push(SupportedConeT::NonnegativeConeT(e.nrows()));
                }
            }
        }
        let a = CscMatrix::new_from_triplets(
            b.len(),
            self.n,
            rows_i.clone(),
            cols_j.clone(),
            vals.clone(),
        );
        Assembled {
            a,
            triplets: rows_i
                .into_iter()
                .zip(cols_j)
                .zip(vals)
                .map(|((i, j), v)| (i, j, v))
                .collect(),
            b,
            cones,
        }
    }

    /// How far a point is from satisfying every constraint, computed from the constraint
    /// expressions themselves (not from the solver's slacks): the largest violation, each
    /// relative to the size of its expression, max(1, max |expr(x)|). PSD constraints are
    /// measured by their smallest eigenvalue, exponential cones by exp(t) - Z, rows by their
    /// value. Zero or less means feasible.
    pub fn violation(&self, x: &[f64]) -> f64 {
        let mut worst = f64::NEG_INFINITY;
        for cone in &self.cones {
            let v = match cone {
                Cone::Psd(e) => {
                    let m = e.value(x);
                    -controller::linalg::min_eig(&m) / controller::linalg::max_abs(&m).max(1.0)
                }
                Cone::Exp([a, b, c]) => {
                    let (t, y, z) = (a.value(x)[(0, 0)], b.value(x)[(0, 0)], c.value(x)[(0, 0)]);
                    // y e^(t/y) <= z, y > 0 (y is the constant 1 here).
                    if y <= 0.0 {
                        f64::INFINITY
                    } else {
                        let lhs = y * (t / y).exp();
                        (lhs - z) / z.abs().max(lhs).max(1.0)
                    }
                }
                Cone::Nonneg(e) => {
                    let m = e.value(x);
                    (0..m.nrows())
                        .map(|i| -m[(i, 0)] / m[(i, 0)].abs().max(1.0))
                        .fold(f64::NEG_INFINITY, f64::max)
                }
            };
            worst = worst.max(if v.is_nan() { f64::INFINITY } else { v });
        }
        worst
    }

    /// Checks a certificate of primal infeasibility (Farkas): y in the dual cone with A'y = 0 and
    /// b'y < 0, for then every feasible x would give 0 <= y's = b'y - (A'y)'x < 0. The solver's
    /// ray z is first moved into the dual cone (PSD blocks: negative eigenvalues set to zero;
    /// exponential blocks: z3 raised to -z1 e^(z2/z1 - 1), or z1 < 0 violated: (0, z2+, z3+);
    /// rows clipped at zero), so y is a dual-cone point by construction; what it does not meet
    /// exactly is A'y = 0. The check returns the radius R = -b'y / ||A'y||_1: no point with
    /// every variable below R in magnitude is feasible.
    pub fn infeasibility_radius(&self, z: &[f64]) -> RayCheck {
        let data = self.assemble();
        if z.len() != data.b.len() || z.iter().any(|v| !v.is_finite()) {
            return RayCheck {
                b_dot_y: f64::NAN,
                residual: f64::NAN,
                radius: 0.0,
            };
        }
        let mut y = z.to_vec();
        let mut at = 0;
        for cone in &data.cones {
            match cone {
                SupportedConeT::PSDTriangleConeT(n) => {
                    let n = *n;
                    let len = n * (n + 1) / 2;
                    let block = &mut y[at..at + len];
                    let mut m = Mat::<f64>::zeros(n, n);
                    let mut k = 0;
                    for j in 0..n {
                        for i in 0..=j {
                            let v = if i == j { block[k] } else { block[k] / SQRT_2 };
                            m[(i, j)] = v;
                            m[(j, i)] = v;
                            k += 1;
                        }
                    }
                    let m = controller::linalg::psd_part(&m);
                    let mut k = 0;
                    for j in 0..n {
                        for i in 0..=j {
                            block[k] = if i == j {
                                m[(i, j)]
                            } else {
                                SQRT_2 * m[(i, j)]
                            };
                            k += 1;
                        }
                    }
                    at += len;
                }
                SupportedConeT::ExponentialConeT() => {
                    let b = &mut y[at..at + 3];
                    if b[0] < 0.0 {
                        b[2] = b[2].max(-b[0] * (b[1] / b[0] - 1.0).exp());
                    } else {
                        b[0] = 0.0;
                        b[1] = b[1].max(0.0);
                        b[2] = b[2].max(0.0);
                    }
                    at += 3;
                }
                SupportedConeT::NonnegativeConeT(n) => {
                    for v in &mut y[at..at + n] {
                        *v = v.max(0.0);
                    }
                    at += n;
                }
                _ => unreachable!("only PSD, exponential and nonnegative cones are built"),
            }
        }
        let mut aty = vec![0.0; self.n];
        for &(i, j, v) in &data.triplets {
            aty[j] += v * y[i];
        }
        let b_dot_y: f64 = data.b.iter().zip(&y).map(|(b, y)| b * y).sum();
        let residual: f64 = aty.iter().map(|v| v.abs()).sum();
        let radius = if b_dot_y < 0.0 {
            if residual > 0.0 {
                -b_dot_y / residual
            } else {
                f64::INFINITY
            }
        } else {
            0.0
        };
        RayCheck {
            b_dot_y,
            residual,
            radius,
        }
    }
}

/// The result of [`Sdp::infeasibility_radius`].
#[derive(Debug, Clone, Copy, Serialize)]
pub struct RayCheck {
    /// b'y of the ray moved into the dual cone (negative for a certificate).
    pub b_dot_y: f64,
    /// ||A'y||_1 (zero for an exact certificate).
    pub residual: f64,
    /// -b'y / ||A'y||_1: no point with all |x_k| below it is feasible (0 when b'y >= 0).
    pub radius: f64,
}

struct Assembled {
    a: CscMatrix<f64>,
    triplets: Vec<(usize, usize, f64)>,
    b: Vec<f64>,
    cones: Vec<SupportedConeT<f64>>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use controller::linalg::{diag, from_rows, max_abs};

    #[test]
    fn log_det_under_a_bound_reaches_the_bound() {
        // max log det X s.t. X <= diag(2, 3): X = diag(2, 3), log det = log 6.
        let mut p = Sdp::new();
        let x = p.sym(2);
        p.psd(Affine::constant(diag(&[2.0, 3.0])).sub(&x));
        let ld = p.maximize_log_det(&x);
        let sol = p.solve(200);
        assert_eq!(sol.status, SdpStatus::Solved);
        assert!(max_abs(&(&x.value(&sol.x) - &diag(&[2.0, 3.0]))) < 1e-6);
        assert!((ld.value(&sol.x)[(0, 0)] - 6f64.ln()).abs() < 1e-6);
    }

    #[test]
    fn lyapunov_lmi_and_statuses() {
        // Find P >= I with A'PA - P <= -I for a stable A: feasible. For an unstable A: infeasible.
        let solve_for = |a: Mat<f64>| {
            let mut p = Sdp::new();
            let x = p.sym(2);
            p.psd(x.sub(&Affine::constant(diag(&[1.0, 1.0]))));
            let lyap = Affine::sandwich(&controller::linalg::t(&a), &x, &a).sub(&x);
            p.psd(lyap.scale(-1.0).plus_const(&diag(&[-1.0, -1.0])));
            p.psd(Affine::constant(diag(&[1e3, 1e3])).sub(&x));
            p.solve(200)
        };
        let ok = solve_for(from_rows(&[&[0.5, 0.2], &[0.0, 0.3]]));
        assert_eq!(ok.status, SdpStatus::Solved);
        let bad = solve_for(from_rows(&[&[1.2, 0.0], &[0.0, 0.3]]));
        assert!(bad.status.is_infeasible(), "{:?}", bad.status);
    }

    #[test]
    fn block_assembly() {
        let a = Affine::constant(from_rows(&[&[1.0]]));
        let b = Affine::constant(from_rows(&[&[2.0, 3.0]]));
        let c = Affine::constant(diag(&[4.0, 5.0]));
        let m = Affine::sym_blocks(&[vec![Some(a), Some(b)], vec![None, Some(c)]]).value(&[]);
        let expected = from_rows(&[&[1.0, 2.0, 3.0], &[2.0, 4.0, 0.0], &[3.0, 0.0, 5.0]]);
        assert!(max_abs(&(&m - &expected)) == 0.0);
    }
}
