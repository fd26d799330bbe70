//! What a log-det problem of the design is: bounded, unbounded or infeasible, decided from
//! evidence that does not depend on the solver's path (the BLAS kernel, the iteration it stops
//! at):
//!
//! - every solver answer is checked against the constraint expressions themselves
//!   ([`Sdp::violation`]); every infeasibility status against the problem data, by moving the
//!   solver's ray into the dual cone and measuring how far it is from a Farkas certificate
//!   ([`Sdp::infeasibility_radius`]). Runs that pass neither check count for nothing;
//! - a problem is solved in balanced coordinates, re-balanced at each answer until log det
//!   stops moving ([`solve_balanced`]), so a badly scaled optimum is reached rather than
//!   mistaken for a bound the solver hit;
//! - where the problem has a closed-form argument ([`super::analytic`]), the argument is the
//!   verdict and the runs must agree with it; a disagreement is reported as `undetermined`, with
//!   the runs that disagree named.

use super::problems::Built;
use super::sdp::{Sdp, SdpStatus};
use controller::linalg::{max_abs, min_eig, sqrt_psd, sym_eigvals};
use faer::Mat;
use serde::Serialize;

/// What the evidence shows about a problem.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    Bounded,
    Unbounded,
    Infeasible,
    Undetermined,
}

/// The independent check of one run's answer.
#[derive(Debug, Clone, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum RunCheck {
    /// The answer satisfies every constraint to `violation` (relative, see [`Sdp::violation`]).
    Feasible { violation: f64 },
    /// The solver's ray, moved into the dual cone, rules out every point with all variables
    /// below `radius` in magnitude.
    Infeasible {
        radius: f64,
        b_dot_y: f64,
        residual: f64,
    },
    /// Nothing in the run could be checked.
    Unverified { reason: String },
}

/// One solve of a problem (with its re-balancing rounds), summarised.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    /// The added bound tr X <= T (None: the problem itself).
    pub trace_bound: Option<f64>,
    /// Clarabel's status in the last round.
    pub status: SdpStatus,
    /// Interior-point iterations over all rounds.
    pub iterations: u32,
    /// log det X after each round (the first in the starting coordinates).
    pub log_det_by_round: Vec<f64>,
    /// log det X at the answer (NaN when not solved).
    pub log_det: f64,
    /// The last two rounds agree to the re-balancing tolerance (the answer is balanced).
    pub converged: bool,
    pub trace: f64,
    pub max_entry: f64,
    pub check: RunCheck,
}

impl RunSummary {
    fn feasible(&self) -> bool {
        matches!(self.check, RunCheck::Feasible { .. })
    }

    fn infeasible(&self) -> bool {
        matches!(self.check, RunCheck::Infeasible { .. })
    }

    fn room(&self) -> f64 {
        self.trace_bound.unwrap_or(f64::INFINITY)
    }

    fn label(&self) -> String {
        match self.trace_bound {
            Some(tb) => format!("the run with tr X <= {tb:e}"),
            None => "the plain run".into(),
        }
    }
}

/// A closed-form argument about a problem, evaluated on its data.
#[derive(Debug, Clone, Serialize)]
pub struct Argument {
    pub claim: Verdict,
    /// The argument in words, with the numbers it rests on.
    pub statement: String,
    /// The claim holds only if the problem is feasible, which the argument does not show: a
    /// verified feasible point from some run must back it.
    pub needs_feasible_point: bool,
}

/// The evidence on one problem: the verdict, why, the closed-form argument (when there is one)
/// and every solver run.
#[derive(Debug, Clone, Serialize)]
pub struct Boundedness {
    pub verdict: Verdict,
    pub evidence: String,
    pub argument: Option<Argument>,
    pub runs: Vec<RunSummary>,
}

/// Builds a problem in given coordinates (the basis), with an optional bound tr X <= T.
pub type Builder<'a> = &'a dyn Fn(&[Mat<f64>], Option<f64>) -> Built;

/// A log-det problem: how to build it in given coordinates, and the coordinates to start in.
pub struct Problem<'a> {
    pub build: Builder<'a>,
    pub basis: Vec<Mat<f64>>,
}

impl std::fmt::Debug for Problem<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Problem")
            .field("basis", &self.basis.len())
            .finish()
    }
}

const MAX_ITER: u32 = 500;
/// The duality gap (absolute and relative) at which Clarabel stops with `Solved`; set
/// explicitly in [`Sdp::solve`] so that tolerances derived from it stay true.
pub const GAP_TOL: f64 = 1e-8;
/// Starting coordinates plus up to three re-balancings.
const MAX_ROUNDS: usize = 4;
/// Re-balancing stops once log det moves by less than this, relative to 1 + |log det|.
const ROUND_TOL: f64 = 1e-7;
/// Clarabel's reduced duality-gap tolerance, at which it stops with `AlmostSolved`.
pub const REDUCED_GAP_TOL: f64 = 5e-5;

/// How far a log-det answer may be from the optimum in coordinates balanced at it (X = T X^ T',
/// X^ near I), in the Frobenius norm: log det is strongly concave there,
/// f* - f(X^) >= |X^ - X^*|_F^2 / (2 (1 + d)^2) for |X^ - I| <= d, and Clarabel stops at a
/// duality gap of GAP_TOL (solved) or REDUCED_GAP_TOL (almost solved) times 1 + |f|, f near 0.
/// The factor 2 covers d and a basis balanced at the answer rather than the optimum.
pub fn distance_tolerance(status: SdpStatus) -> f64 {
    let gap = if status == SdpStatus::Solved {
        GAP_TOL
    } else {
        REDUCED_GAP_TOL
    };
    2.0 * (2.0 * gap).sqrt()
}

/// A solver answer counts as feasible when no constraint is violated by more than this, relative
/// to the constraint's size. Clarabel stops at primal residuals of 1e-8 (solved) and 1e-4
/// (almost solved) of its own equilibrated norms; in the balanced coordinates every constraint
/// is of order one, so 1e-6 accepts what it calls solved and refuses what is far from it.
pub const VIOLATION_TOL: f64 = 1e-6;
/// A ray counts as a certificate of infeasibility when it rules out every point with all
/// variables below this in magnitude. In balanced coordinates the variables of a solution are of
/// order one (log-det auxiliaries of order log det), so 1e6 leaves no room for a solution.
pub const RADIUS_MIN: f64 = 1e6;

fn summarise_x(x: &Mat<f64>) -> (f64, f64, f64) {
    let trace: f64 = (0..x.nrows()).map(|i| x[(i, i)]).sum();
    let ev = sym_eigvals(x);
    let log_det = if ev.iter().all(|l| *l > 0.0) {
        ev.iter().map(|l| l.ln()).sum()
    } else {
        f64::NAN
    };
    (log_det, trace, max_abs(x))
}

/// Solves a problem, then re-solves it in the coordinates balanced at the answer (X = T X^ T'
/// with T = X^1/2, so the solver's X^ is near I) until log det stops moving. Returns the run and,
/// when its answer is verified feasible, the handles' values.
pub fn solve_balanced(
    p: &Problem,
    start: &[Mat<f64>],
    trace_bound: Option<f64>,
) -> (RunSummary, Option<Answer>) {
    let mut basis = start.to_vec();
    let mut iterations = 0;
    let mut by_round = Vec::new();
    let mut best: Option<(RunSummary, Answer)> = None;
    for round in 0..MAX_ROUNDS {
        let built = (p.build)(&basis, trace_bound);
        let sol = built.sdp.solve(MAX_ITER);
        iterations += sol.iterations;
        if !sol.status.is_solved() {
            by_round.push(f64::NAN);
            if round == 0 {
                let check = unsolved_check(&built.sdp, sol.status, &sol.z);
                let x = built.x.value(&sol.x);
                return (
                    RunSummary {
                        trace_bound,
                        status: sol.status,
                        iterations,
                        log_det_by_round: by_round,
                        log_det: f64::NAN,
                        converged: false,
                        trace: (0..x.nrows()).map(|i| x[(i, i)]).sum(),
                        max_entry: max_abs(&x),
                        check,
                    },
                    None,
                );
            }
            // A re-balanced solve that fails leaves the last verified answer standing.
            break;
        }
        let x = built.x.value(&sol.x);
        let (log_det, trace, max_entry) = summarise_x(&x);
        by_round.push(log_det);
        let violation = built.sdp.violation(&sol.x);
        let check = if violation <= VIOLATION_TOL {
            RunCheck::Feasible { violation }
        } else {
            RunCheck::Unverified {
                reason: format!(
                    "status {:?}, but the answer violates a constraint by {violation:.1e} of its size (more than {VIOLATION_TOL:e})",
                    sol.status
                ),
            }
        };
        let verified = matches!(check, RunCheck::Feasible { .. });
        let values: Vec<Mat<f64>> = built.handles.iter().map(|h| h.value(&sol.x)).collect();
        let next: Vec<Mat<f64>> = built
            .basis_from
            .iter()
            .map(|&h| sqrt_psd(&values[h]))
            .collect();
        let previous = best.as_ref().map(|(r, _)| r.log_det);
        // An unverified answer in a later round does not replace a verified one.
        if verified || best.is_none() {
            best = Some((
                RunSummary {
                    trace_bound,
                    status: sol.status,
                    iterations,
                    log_det_by_round: Vec::new(),
                    log_det,
                    converged: false,
                    trace,
                    max_entry,
                    check,
                },
                Answer {
                    values,
                    basis: next.clone(),
                },
            ));
        }
        if !verified {
            break;
        }
        if previous.is_some_and(|prev| (log_det - prev).abs() <= ROUND_TOL * (1.0 + log_det.abs()))
        {
            if let Some((r, _)) = best.as_mut() {
                r.converged = true;
            }
            break;
        }
        if next
            .iter()
            .any(|b| min_eig(b).is_nan() || min_eig(b) <= 1e-12 * max_abs(b).max(f64::MIN_POSITIVE))
        {
            break;
        }
        basis = next;
    }
    let (mut run, answer) = best.expect("round 0 either returns or sets an answer");
    run.iterations = iterations;
    run.log_det_by_round = by_round;
    let verified = run.feasible();
    (run, verified.then_some(answer))
}

/// The answer [`check`] gives for a problem: the plain run's, or, when it failed, that of a run
/// whose trace bound is inactive.
#[derive(Debug, Clone)]
pub struct Solution {
    pub values: Vec<Mat<f64>>,
    pub log_det: f64,
    pub status: SdpStatus,
    /// The trace bound of the run it comes from (None: the plain run).
    pub from: Option<f64>,
}

/// A verified answer: the handles' values, and the coordinates balanced at it.
#[derive(Debug, Clone)]
pub struct Answer {
    pub values: Vec<Mat<f64>>,
    pub basis: Vec<Mat<f64>>,
}

fn unsolved_check(sdp: &Sdp, status: SdpStatus, z: &[f64]) -> RunCheck {
    if !status.is_infeasible() {
        return RunCheck::Unverified {
            reason: format!("status {status:?} gives neither a point nor a certificate"),
        };
    }
    let ray = sdp.infeasibility_radius(z);
    if ray.radius >= RADIUS_MIN {
        RunCheck::Infeasible {
            radius: ray.radius,
            b_dot_y: ray.b_dot_y,
            residual: ray.residual,
        }
    } else {
        RunCheck::Unverified {
            reason: format!(
                "status {status:?}, but its ray only rules out points below {:.1e} (b'y = {:.2e}, ||A'y||_1 = {:.2e}; at least {RADIUS_MIN:e} needed)",
                ray.radius, ray.b_dot_y, ray.residual
            ),
        }
    }
}

/// What the runs alone say.
enum Numeric {
    Says(Verdict, String),
    Conflict(String),
    Inconclusive(String),
}

fn numeric(runs: &[RunSummary]) -> Numeric {
    // A bound on tr X only removes points: a feasible point with less room is feasible with
    // more, and a problem infeasible with more room is infeasible with less.
    for f in runs.iter().filter(|r| r.feasible()) {
        if let Some(i) = runs.iter().find(|r| r.infeasible() && r.room() >= f.room()) {
            return Numeric::Conflict(format!(
                "{} found a verified feasible point, but {} returned a verified certificate of infeasibility",
                f.label(),
                i.label()
            ));
        }
    }
    // Only the plain run speaks for the problem itself: a level with a trace bound can be
    // infeasible while the problem is not.
    if let RunCheck::Infeasible { radius, .. } = runs[0].check {
        let levels = runs[1..].iter().filter(|r| r.infeasible()).count();
        return Numeric::Says(
            Verdict::Infeasible,
            format!(
                "the plain run returns a certificate of infeasibility that checks against the problem data (it rules out every point with all variables below {radius:.1e}), and so do {levels} of the {} runs with a trace bound",
                runs.len() - 1
            ),
        );
    }
    let active = |r: &RunSummary| r.trace_bound.is_some_and(|tb| r.trace >= 0.99 * tb);
    // Levels in increasing room: the bounded runs, then the plain run.
    let mut levels: Vec<&RunSummary> = runs[1..].iter().collect();
    levels.push(&runs[0]);
    let pairs: Vec<(&RunSummary, &RunSummary)> = levels
        .windows(2)
        .filter(|w| w[0].feasible() && w[1].feasible())
        .map(|w| (w[0], w[1]))
        .collect();
    if let Some((a, b)) = pairs.iter().find(|(a, b)| {
        !active(a) && (b.log_det - a.log_det).abs() <= 1e-4 * (1.0 + a.log_det.abs())
    }) {
        return Numeric::Says(
            Verdict::Bounded,
            format!(
                "with tr X <= {:e} the optimum has tr X = {:.4e} (the bound is inactive) and more room leaves log det X at {:.6} (then {:.6})",
                a.trace_bound.unwrap_or(f64::INFINITY),
                a.trace,
                a.log_det,
                b.log_det
            ),
        );
    }
    // Unbounded: at the largest level (tr X <= 1e8) the bound is active, and it was active one
    // level below with 100 times less room and a log det lower by at least half of log 100.
    let top = runs.last().filter(|r| r.feasible());
    if let Some((a, b)) = top.filter(|t| active(t)).and_then(|top| {
        pairs
            .iter()
            .find(|(a, b)| std::ptr::eq(*b, top) && active(a))
            .filter(|(a, b)| b.log_det - a.log_det >= 0.5 * 100f64.ln())
    }) {
        return Numeric::Says(
            Verdict::Unbounded,
            format!(
                "the added bound tr X <= {:e} is active and 100 times more room raises log det X from {:.3} to {:.3}: the answer follows the bound",
                a.trace_bound.unwrap_or(f64::NAN),
                a.log_det,
                b.log_det
            ),
        );
    }
    let described: Vec<String> = runs
        .iter()
        .map(|r| {
            format!(
                "{}: {}",
                r.label(),
                match &r.check {
                    RunCheck::Feasible { .. } => format!("feasible, log det {:.4}", r.log_det),
                    RunCheck::Infeasible { .. } => "certified infeasible".into(),
                    RunCheck::Unverified { reason } => reason.clone(),
                }
            )
        })
        .collect();
    Numeric::Inconclusive(described.join("; "))
}

/// Solves a log-det problem with the added bounds tr X <= 10^2, 10^4, 10^6, 10^8 and as given,
/// each in balanced coordinates, and decides what it is. With a closed-form `argument`, the
/// argument decides and the runs must not contradict it; without one, the verified runs decide.
/// Returns the evidence and the verified answer, if any (see [`Solution`]).
pub fn check(p: &Problem, argument: Option<Argument>) -> (Boundedness, Option<Solution>) {
    // A continuation: the levels in increasing room, then the plain problem, each started in
    // the coordinates balanced at the last verified answer (the given ones until there is one).
    // A start that gives no verified answer is retried from the problem's own coordinates.
    let run_from = |start: &[Mat<f64>], tb: Option<f64>| {
        let first = solve_balanced(p, start, tb);
        if first.1.is_some() || start == p.basis.as_slice() {
            return first;
        }
        let again = solve_balanced(p, &p.basis, tb);
        if again.1.is_some() {
            again
        } else {
            first
        }
    };
    let mut start = p.basis.clone();
    let mut bounded_runs = Vec::new();
    let mut inactive_answer = None;
    for e in [2, 4, 6, 8] {
        let tb = 10f64.powi(e);
        let (run, answer) = run_from(&start, Some(tb));
        if let Some(a) = answer {
            start = a.basis.clone();
            // With the bound inactive this answer is the problem's own optimum (the objective
            // is concave): it stands in when the plain run fails.
            if run.converged && run.trace < 0.99 * tb {
                inactive_answer = Some(Solution {
                    values: a.values,
                    log_det: run.log_det,
                    status: run.status,
                    from: run.trace_bound,
                });
            }
        }
        bounded_runs.push(run);
    }
    let (plain, answer) = run_from(&start, None);
    let values = answer
        .map(|a| Solution {
            values: a.values,
            log_det: plain.log_det,
            status: plain.status,
            from: None,
        })
        .or(inactive_answer);
    let mut runs = vec![plain];
    runs.extend(bounded_runs);
    let any_feasible = runs.iter().any(|r| r.feasible());
    let (verdict, evidence) = match (&argument, numeric(&runs)) {
        (Some(a), _) if a.needs_feasible_point && !any_feasible => (
            Verdict::Undetermined,
            format!(
                "{} if the problem is feasible, but no run found a verified feasible point",
                a.statement
            ),
        ),
        (Some(a), Numeric::Says(v, why)) if v == a.claim => (
            a.claim,
            format!("{}; the solver agrees: {why}", a.statement),
        ),
        (Some(a), Numeric::Says(v, why)) => (
            Verdict::Undetermined,
            format!(
                "the evidence conflicts: {} (so {:?}), but the runs say {v:?}: {why}",
                a.statement, a.claim
            ),
        ),
        (Some(a), Numeric::Conflict(why)) => (
            Verdict::Undetermined,
            format!(
                "the evidence conflicts: {} (so {:?}), and the runs disagree: {why}",
                a.statement, a.claim
            ),
        ),
        (Some(a), Numeric::Inconclusive(why)) => (
            a.claim,
            format!("{}; the solver runs are inconclusive ({why})", a.statement),
        ),
        (None, Numeric::Says(v, why)) => (v, why),
        (None, Numeric::Conflict(why)) => {
            (Verdict::Undetermined, format!("the runs disagree: {why}"))
        }
        (None, Numeric::Inconclusive(why)) => (
            Verdict::Undetermined,
            format!("no conclusive evidence: {why}"),
        ),
    };
    (
        Boundedness {
            verdict,
            evidence,
            argument,
            runs,
        },
        values,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sdp::Affine;
    use controller::linalg::{diag, eye, scale, t};

    /// max log det X s.t. X >= I (and tr X <= T), X 2x2, in coordinates X = B X^ B'.
    fn above_identity(basis: &[Mat<f64>], tb: Option<f64>) -> Built {
        let b = &basis[0];
        let mut sdp = Sdp::new();
        let x_hat = sdp.sym(2);
        let x = Affine::sandwich(b, &x_hat, &t(b));
        sdp.psd(x.sub(&Affine::constant(eye(2))));
        if let Some(tb) = tb {
            sdp.nonneg(Affine::constant(scale(tb, &eye(1))).sub(&x.trace()));
        }
        let log_det = sdp.maximize_log_det(&x_hat);
        Built {
            sdp,
            x: x.clone(),
            log_det,
            handles: vec![x],
            basis_from: vec![0],
        }
    }

    #[test]
    fn an_unbounded_problem_follows_its_bound_exactly() {
        let p = Problem {
            build: &above_identity,
            basis: vec![eye(2)],
        };
        let (b, _) = check(&p, None);
        assert_eq!(b.verdict, Verdict::Unbounded, "{}", b.evidence);
        // With tr X <= T the optimum is X = T/2 I: log det = 2 log(T/2).
        for r in &b.runs[1..] {
            let tb = r.trace_bound.unwrap();
            let exact = 2.0 * (tb / 2.0).ln();
            assert!(matches!(r.check, RunCheck::Feasible { .. }), "{r:?}");
            assert!(
                (r.log_det - exact).abs() < 1e-5,
                "{tb}: {} against {exact}",
                r.log_det
            );
        }
    }

    #[test]
    fn a_bounded_problem_reaches_its_optimum() {
        // max log det X s.t. X <= diag(2, 3): X = diag(2, 3).
        let build = |basis: &[Mat<f64>], tb: Option<f64>| {
            let b = &basis[0];
            let mut sdp = Sdp::new();
            let x_hat = sdp.sym(2);
            let x = Affine::sandwich(b, &x_hat, &t(b));
            sdp.psd(Affine::constant(diag(&[2.0, 3.0])).sub(&x));
            if let Some(tb) = tb {
                sdp.nonneg(Affine::constant(scale(tb, &eye(1))).sub(&x.trace()));
            }
            let log_det = sdp.maximize_log_det(&x_hat);
            Built {
                sdp,
                x: x.clone(),
                log_det,
                handles: vec![x],
                basis_from: vec![0],
            }
        };
        let (b, values) = check(
            &Problem {
                build: &build,
                basis: vec![eye(2)],
            },
            None,
        );
        assert_eq!(b.verdict, Verdict::Bounded, "{}", b.evidence);
        let x = &values.unwrap().values[0];
        assert!(max_abs(&(x - &diag(&[2.0, 3.0]))) < 1e-6);
    }

    #[test]
    fn infeasibility_is_certified_and_a_contradicting_argument_is_reported() {
        // X >= 2 I and X <= I: infeasible.
        let build = |basis: &[Mat<f64>], tb: Option<f64>| {
            let b = &basis[0];
            let mut sdp = Sdp::new();
            let x_hat = sdp.sym(2);
            let x = Affine::sandwich(b, &x_hat, &t(b));
            sdp.psd(x.sub(&Affine::constant(scale(2.0, &eye(2)))));
            sdp.psd(Affine::constant(eye(2)).sub(&x));
            if let Some(tb) = tb {
                sdp.nonneg(Affine::constant(scale(tb, &eye(1))).sub(&x.trace()));
            }
            let log_det = sdp.maximize_log_det(&x_hat);
            Built {
                sdp,
                x: x.clone(),
                log_det,
                handles: vec![x],
                basis_from: vec![0],
            }
        };
        let p = Problem {
            build: &build,
            basis: vec![eye(2)],
        };
        let (b, values) = check(&p, None);
        assert_eq!(b.verdict, Verdict::Infeasible, "{}", b.evidence);
        assert!(values.is_none());
        for r in &b.runs {
            match r.check {
                RunCheck::Infeasible { radius, .. } => assert!(radius >= RADIUS_MIN),
                ref other => panic!("{other:?}"),
            }
        }
        // A (wrong) argument that the problem is bounded is not taken on trust.
        let wrong = Argument {
            claim: Verdict::Bounded,
            statement: "claimed".into(),
            needs_feasible_point: false,
        };
        let (b, _) = check(&p, Some(wrong));
        assert_eq!(b.verdict, Verdict::Undetermined);
        assert!(b.evidence.contains("conflicts"), "{}", b.evidence);
    }

    #[test]
    fn an_off_diagonal_certificate_checks() {
        // [x, 1; 1, -x] >= 0 has determinant -x^2 - 1 < 0: infeasible, and the certificate lives
        // on the off-diagonal entry (stored times sqrt 2).
        let mut sdp = Sdp::new();
        let x = sdp.sym(1);
        let m = Affine::sym_blocks(&[
            vec![Some(x.clone()), Some(Affine::constant(eye(1)))],
            vec![None, Some(x.scale(-1.0))],
        ]);
        sdp.psd(m);
        let sol = sdp.solve(100);
        assert!(sol.status.is_infeasible(), "{:?}", sol.status);
        let ray = sdp.infeasibility_radius(&sol.z);
        assert!(ray.radius >= RADIUS_MIN, "{ray:?}");
        // The same ray without its off-diagonal part proves nothing.
        let mut z = sol.z.clone();
        z[1] = 0.0;
        assert!(sdp.infeasibility_radius(&z).radius < 1.0);
    }

    #[test]
    fn a_ray_that_is_not_a_certificate_is_refused() {
        // X >= I alone is feasible (X = I): a ray can only rule out points smaller than that.
        let mut sdp = Sdp::new();
        let x = sdp.sym(2);
        sdp.psd(x.sub(&Affine::constant(eye(2))));
        let ray = sdp.infeasibility_radius(&[1.0, 0.0, 1.0]);
        assert!(ray.radius <= 1.0, "{ray:?}");
        let ray = sdp.infeasibility_radius(&[-1.0, 0.0, 1.0]);
        assert!(ray.radius <= 1.0, "{ray:?}");
        let ray = sdp.infeasibility_radius(&[-1.0, 0.0, -1.0]);
        assert_eq!(ray.radius, 0.0, "{ray:?}");
        // And the violation of a point is measured from the constraint itself.
        assert!(sdp.violation(&[2.0, 0.0, 2.0]) <= 0.0);
        assert!(sdp.violation(&[0.5, 0.0, 2.0]) > 0.0);
    }
}
