//! A small modelling layer over Clarabel for the LMI problems of the offline design: affine
//! matrix expressions in scalar decision variables, constraints `expr >= 0` in the PSD cone,
//! and `max log det X` through the exponential cone (the standard conic form: [X, Z; Z',
//! diag(Z)] >= 0 with Z lower triangular and t_i <= log Z_ii).

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use faer::Mat;
use serde::Serialize;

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
        self.map(|m| crate::linalg::scale(s, m))
    }

    pub fn t(&self) -> Affine {
        self.map(crate::linalg::t)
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
            v = &v + &crate::linalg::scale(x[*k], m);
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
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
            self.q[t.start + i] -= 1.0;
            sum = sum.add(&ti);
        }
        sum
    }

    pub fn n_vars(&self) -> usize {
        self.n
    }

    /// Solves with Clarabel.
    pub fn solve(&self, max_iter: u32) -> SdpSolution {
        let mut rows_i = Vec::new();
        let mut cols_j = Vec::new();
        let mut vals = Vec::new();
        let mut b = Vec::new();
        let mut cones = Vec::new();
        // A x + s = b with s = expr(x) = c0 + sum x_k C_k, so b = vec(c0) and A = -[vec(C_k)].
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
        let sqrt2 = std::f64::consts::SQRT_2;
        for cone in &self.cones {
            match cone {
                Cone::Psd(e) => {
                    let n = e.nrows();
                    let mut entries = Vec::new();
                    // Upper triangle, column by column, off-diagonals scaled by sqrt 2.
                    for j in 0..n {
                        for i in 0..=j {
                            let w = if i == j { 1.0 } else { sqrt2 };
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
        let m = b.len();
        let a = CscMatrix::new_from_triplets(m, self.n, rows_i, cols_j, vals);
        let p = CscMatrix::zeros((self.n, self.n));
        let settings = DefaultSettings {
            verbose: false,
            max_iter,
            ..DefaultSettings::default()
        };
        match DefaultSolver::new(&p, &self.q, &a, &b, &cones, settings) {
            Ok(mut solver) => {
                solver.solve();
                let sol = &solver.solution;
                SdpSolution {
                    status: SdpStatus::from_clarabel(sol.status),
                    x: sol.x.clone(),
                    objective: sol.obj_val,
                    iterations: sol.iterations,
                }
            }
            Err(_) => SdpSolution {
                status: SdpStatus::NumericalError,
                x: vec![f64::NAN; self.n],
                objective: f64::NAN,
                iterations: 0,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::{diag, from_rows, max_abs};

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
            let lyap = Affine::sandwich(&crate::linalg::t(&a), &x, &a).sub(&x);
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
    fn unbounded_log_det_is_reported() {
        // max log det X with X >= I only: unbounded.
        let mut p = Sdp::new();
        let x = p.sym(2);
        p.psd(x.sub(&Affine::constant(diag(&[1.0, 1.0]))));
        p.maximize_log_det(&x);
        let sol = p.solve(200);
        // The log-det objective grows so slowly that the solver may stop and call it solved:
        // the size of the answer, not the status, shows the problem is unbounded.
        let size = max_abs(&x.value(&sol.x));
        assert!(
            sol.status.is_unbounded() || size > 1e4,
            "{:?} {size}",
            sol.status
        );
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
