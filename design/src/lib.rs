//! The offline design of the ADRFC stack: the offline section of Algorithm 1 (step 2): terminal gain K, DIE gain H, terminal set E_tcs
//! (W3 = P3^-1) and terminal penalty P4, each printed problem solved as printed first, then the
//! named corrections the scenario selects, and certificates that accept the result.

pub mod analytic;
pub mod blas;
pub mod certificates;
pub mod evidence;
pub mod problems;
pub mod riccati;
pub mod sdp;

use certificates::{certify, die_stability, Candidate, Certificate, Context};
use controller::graph::Topology;
use controller::linalg::{diag, dlyap, from_rows, inv, max_abs, min_eig, sqrt_psd, sym, t};
use controller::model::ErrorModel;
use evidence::{Boundedness, Problem, Verdict};
use faer::Mat;
use interfaces::config::{DieNormalisation, EstimationLmi, Scenario};
use problems::DieMatrices;
use serde::Serialize;

/// How much H may differ between two solves of (13) that should agree (other BLAS kernels, an
/// inactive normalisation), relative to max |H|. Measured, not derived: W is not in the objective
/// of (13), and its optimum determines H only in part (H31, x error into the heading estimate,
/// is nearly free), so each solve stops at another point of the optimal set. Over the OpenBLAS
/// kernels Prescott, Haswell, SkylakeX and Zen, H31 moves by 1.1e-3 (2.9e-3 of max |H|), every
/// other entry by at most 5.1e-5 of it, and the DIE's spectral radii by 4e-7 (see docs/src/paper/design.md).
pub const H_TOLERANCE: f64 = 1e-2;

/// The gains printed in Section IV, for comparison.
pub fn printed_k() -> Mat<f64> {
    from_rows(&[&[10.7664, -1.1841, -0.0906], &[-0.1636, 14.1103, 3.9854]])
}

/// The printed H (the extraction merged it into K's matrix; rows 3-5 there).
pub fn printed_h() -> Mat<f64> {
    from_rows(&[
        &[-0.2048, 0.0026, 0.0],
        &[-0.0026, 0.2048, 0.0051],
        &[0.0, 0.0, 0.2238],
    ])
}

/// The printed W3.
pub fn printed_w3() -> Mat<f64> {
    from_rows(&[
        &[1.3878, 0.0545, -0.0543],
        &[0.0545, 0.2894, -0.3853],
        &[-0.0543, -0.3853, 2.4933],
    ])
}

#[derive(Debug, thiserror::Error)]
pub enum DesignError {
    #[error("terminal gain K: {0}")]
    Riccati(#[from] riccati::RiccatiError),
    #[error("M = L + G is not positive definite (smallest eigenvalue {0:e}); every connected component needs a pinned robot")]
    SingularM(f64),
    #[error("problem ({problem}) with the selected corrections was not solved: Clarabel status {status:?} after {iterations} iterations ({check})")]
    Unsolved {
        problem: &'static str,
        status: sdp::SdpStatus,
        iterations: u32,
        check: String,
    },
    #[error("problem ({problem}) with the selected corrections is {verdict:?}: {evidence}. Select a correction in [design.corrections] (see docs/src/paper/design.md)")]
    NotWellPosed {
        problem: &'static str,
        verdict: Verdict,
        evidence: String,
    },
    #[error(
        "the design of {0} fails its certificates; run `design` on the scenario for the report"
    )]
    Uncertified(String),
}

/// One correction of the printed formulation that was applied.
#[derive(Debug, Clone, Serialize)]
pub struct Correction {
    pub problem: &'static str,
    pub name: &'static str,
    pub setting: String,
    pub why: String,
}

/// What solving each printed problem as printed showed.
#[derive(Debug, Clone, Serialize)]
pub struct AsPrinted {
    /// (13) with min -log det P1.
    pub die_13: Boundedness,
    /// (16) with the H of the corrected (13).
    pub terminal_set_16: Boundedness,
    /// (16) plus the input-admissibility LMIs, keeping the estimation-error LMI.
    pub terminal_set_16_with_input_lmis: Boundedness,
    /// (18) with the corrected P3.
    pub terminal_penalty_18: Boundedness,
}

/// What the problems actually solved (with the selected corrections) showed; their plain runs
/// are the design's answers.
#[derive(Debug, Clone, Serialize)]
pub struct Selected {
    pub die_13: Boundedness,
    pub terminal_set_16: Boundedness,
    pub terminal_penalty_18: Boundedness,
}

/// CM1's ingredients: P4 from the plain Lyapunov equation of A_e - B_e K, E_tcs the largest
/// input-admissible level set {x'P4x <= level}, so P3 = P4 / level.
#[derive(Debug, Clone)]
pub struct Cm1 {
    pub p3: Mat<f64>,
    pub p4: Mat<f64>,
    pub level: f64,
}

/// The printed values checked against the problems they should solve.
#[derive(Debug, Clone, Serialize)]
pub struct PaperChecks {
    pub printed_k: Vec<Vec<f64>>,
    /// max |K_lqr - K_printed|
    pub k_max_abs_difference: f64,
    pub printed_h: Vec<Vec<f64>>,
    /// The DIE stability certificates evaluated with the printed H (expected to fail).
    pub printed_h_certificates: Vec<Certificate>,
    pub printed_w3: Vec<Vec<f64>>,
    /// Smallest eigenvalue of the first LMI of (16) at the printed W3 and K (>= 0 when satisfied).
    pub printed_w3_lmi16_invariance_min_eig: f64,
    /// Smallest eigenvalue of the second LMI of (16) at the printed W3 and H.
    pub printed_w3_lmi16_estimation_min_eig: f64,
    /// max |K_j x| over the printed E_tcs, per input, with the printed K.
    pub printed_w3_input_reach: [f64; 2],
    pub input_half_widths: [f64; 2],
}

/// A finished offline design.
#[derive(Debug, Clone)]
pub struct Design {
    pub model: ErrorModel,
    pub q: Mat<f64>,
    pub r: Mat<f64>,
    pub topology: Topology,
    pub eigenvalues_m: Vec<f64>,
    pub lqr: riccati::Lqr,
    pub die: DieMatrices,
    pub p1: Mat<f64>,
    pub p2: Mat<f64>,
    pub h: Mat<f64>,
    pub w3: Mat<f64>,
    pub p3: Mat<f64>,
    pub w4: Mat<f64>,
    pub p4: Mat<f64>,
    pub upsilon: Mat<f64>,
    pub cm1: Cm1,
    /// Largest ||e_phi|| for which E_tcs stays invariant under (15) with the estimation error
    /// term (M (x) HC) e_phi of (32): (1 - sqrt(rho)) / (lambda_max ||P3^1/2 H C||), rho the
    /// invariance certificate's value. Reported in place of the dropped estimation-error LMI.
    pub tolerated_estimation_error: f64,
    pub half_widths: [f64; 2],
    pub input_margins: [f64; 2],
    pub as_printed: AsPrinted,
    /// The problems solved with the selected corrections.
    pub selected: Selected,
    pub corrections: Vec<Correction>,
    pub certificates: Vec<Certificate>,
    pub paper: PaperChecks,
    /// The OpenBLAS kernel the SDPs ran on.
    pub blas_core: String,
}

impl Design {
    /// The terminal gain K of (15).
    pub fn k(&self) -> &Mat<f64> {
        &self.lqr.k
    }

    pub fn all_certificates_pass(&self) -> bool {
        self.certificates.iter().all(|c| c.passed)
    }

    /// What the online controllers take from this design (the same matrices design.json holds).
    pub fn certified(&self, s: &Scenario) -> controller::certified::Certified {
        controller::certified::Certified::new(
            s,
            self.lqr.k.clone(),
            self.h.clone(),
            self.p3.clone(),
            self.p4.clone(),
            self.cm1.p3.clone(),
            self.cm1.p4.clone(),
        )
    }
}

fn require_bounded(problem: &'static str, b: &Boundedness) -> Result<(), DesignError> {
    if b.verdict == Verdict::Bounded {
        Ok(())
    } else {
        Err(DesignError::NotWellPosed {
            problem,
            verdict: b.verdict,
            evidence: b.evidence.clone(),
        })
    }
}

/// A problem's verified answer (see [`evidence::check`]), or why there is none.
fn answer(
    problem: &'static str,
    b: &Boundedness,
    solution: Option<evidence::Solution>,
) -> Result<evidence::Solution, DesignError> {
    solution.ok_or_else(|| {
        let run = &b.runs[0];
        DesignError::Unsolved {
            problem,
            status: run.status,
            iterations: run.iterations,
            check: match &run.check {
                evidence::RunCheck::Unverified { reason } => reason.clone(),
                other => format!("{other:?}"),
            },
        }
    })
}

/// What the scenario fixes before any problem is solved: the model (5), the weights, the
/// topology and the spectrum of M = L + G.
struct Setting {
    model: ErrorModel,
    q: Mat<f64>,
    r: Mat<f64>,
    topology: Topology,
    m: Mat<f64>,
    eigenvalues_m: Vec<f64>,
    /// The eigenvalues at which (13) is imposed: the smallest and the largest (see
    /// [`problems::extreme_eigenvalues`]).
    lmi_lambdas: Vec<f64>,
    lambda_max: f64,
}

fn setting(s: &Scenario) -> Result<Setting, DesignError> {
    let d = &s.design;
    let (v_v, w_v) = s.reference.velocities();
    let model = ErrorModel::eq5(s.sampling_period.get(), v_v, w_v);
    let topology = Topology::from_scenario(s);
    let m = topology.m();
    let eigenvalues_m = topology.eigenvalues_m();
    let lambda_min = eigenvalues_m.first().copied().unwrap_or(f64::NAN);
    if lambda_min.is_nan() || lambda_min <= 1e-9 {
        return Err(DesignError::SingularM(lambda_min));
    }
    let lambda_max = eigenvalues_m.last().copied().unwrap_or(f64::NAN);
    let lmi_lambdas = problems::extreme_eigenvalues(&eigenvalues_m);
    Ok(Setting {
        model,
        q: diag(&d.q.map(|x| x.get())),
        r: diag(&d.r.map(|x| x.get())),
        topology,
        m,
        eigenvalues_m,
        lmi_lambdas,
        lambda_max,
    })
}

/// The largest spread lambda_max / lambda_min of M at which (13) was found solvable with the
/// paper's model and parameters (docs/src/guide/scale.md, "Scale"; 10 solvable, 11 certified infeasible).
pub const MEASURED_MAX_SPREAD_13: f64 = 10.0;

fn spread_hint(lambdas: &[f64]) -> String {
    let (lo, hi) = (
        lambdas.first().copied().unwrap_or(f64::NAN),
        lambdas.last().copied().unwrap_or(f64::NAN),
    );
    format!(
        "M = L + G has eigenvalues from {lo:.4} to {hi:.4}, a spread of {:.1}; (13) asks one gain H for all of them, and with the paper's model it has no solution beyond a spread of about {MEASURED_MAX_SPREAD_13} (raise the pinning gains g_i, or pin more robots; see docs/src/guide/scale.md, \"Scale\")",
        hi / lo
    )
}

/// Theorem 1: the DIE gain H = P1^-1 W from LMI (13), as printed and with the selected
/// normalisation.
struct Theorem1 {
    die: DieMatrices,
    printed: Boundedness,
    selected: Boundedness,
    p1: Mat<f64>,
    p2: Mat<f64>,
    h: Mat<f64>,
}

fn theorem1(
    s: &Scenario,
    st: &Setting,
    corrections: &mut Vec<Correction>,
) -> Result<Theorem1, DesignError> {
    let d = &s.design;
    let c = &d.corrections;
    let (model, eigenvalues_m) = (&st.model, &st.lmi_lambdas);
    let die = problems::die_matrices(model, d.varpi.get());
    let (eps, tau) = (d.epsilon.get(), d.lmi_margin.get());
    let start13 = vec![controller::linalg::eye(3), controller::linalg::eye(1)];
    let die_r = &die;
    let build13 = |bound: Option<f64>| {
        move |basis: &[Mat<f64>], tb: Option<f64>| {
            problems::lmi_13(model, die_r, eigenvalues_m, eps, tau, bound, tb, basis)
        }
    };
    let printed13 = build13(None);
    let (die_13_printed, printed13_answer) = evidence::check(
        &Problem {
            build: &printed13,
            basis: start13.clone(),
        },
        analytic::die_13(model, &die, eigenvalues_m, None),
    );
    let (die_13, answer13) = match c.die_normalisation {
        DieNormalisation::None => (die_13_printed.clone(), printed13_answer),
        DieNormalisation::P1UpperBound { c } => {
            corrections.push(Correction {
                problem: "13",
                name: "die_normalisation",
                setting: format!("p1_upper_bound, c = {}", c.get()),
                why: "optional: P1 <= c I keeps P1 of order c (the printed optimum has P1 up to about 1e8)".into(),
            });
            let normalised = build13(Some(c.get()));
            evidence::check(
                &Problem {
                    build: &normalised,
                    basis: start13.clone(),
                },
                analytic::die_13(model, &die, eigenvalues_m, Some(c.get())),
            )
        }
    };
    // (13) asks one H for every eigenvalue of M: name the spread when it fails, the usual cause
    // in large or dense formations.
    let spread = |e: DesignError| match e {
        DesignError::NotWellPosed {
            problem,
            verdict,
            evidence,
        } => DesignError::NotWellPosed {
            problem,
            verdict,
            evidence: format!("{evidence}; {}", spread_hint(eigenvalues_m)),
        },
        DesignError::Unsolved {
            problem,
            status,
            iterations,
            check,
        } => DesignError::Unsolved {
            problem,
            status,
            iterations,
            check: format!("{check}; {}", spread_hint(eigenvalues_m)),
        },
        other => other,
    };
    require_bounded("13", &die_13).map_err(spread)?;
    let optimum = answer("13", &die_13, answer13).map_err(spread)?;
    let sol = &optimum.values;
    let (p1, p2, w) = (sym(&sol[0]), sym(&sol[1]), sol[2].clone());
    let h = &inv(&p1) * &w;
    Ok(Theorem1 {
        die,
        printed: die_13_printed,
        selected: die_13,
        p1,
        p2,
        h,
    })
}

/// Theorem 2: the terminal set E_tcs = {x'P3x <= 1}, W3 = P3^-1, from problem (16): as printed,
/// with the input-admissibility LMIs added, and with the selected corrections.
struct Theorem2 {
    /// The estimation-error constant (1 - sqrt h)^2 / (eta lambda_max^2) of (16) and (18).
    est_c: f64,
    half_widths: [f64; 2],
    input_margins: [f64; 2],
    input_bounds: [f64; 2],
    printed: Boundedness,
    printed_with_input_lmis: Boundedness,
    selected: Boundedness,
    w3: Mat<f64>,
    p3: Mat<f64>,
}

fn theorem2(
    s: &Scenario,
    st: &Setting,
    k: &Mat<f64>,
    h_gain: &Mat<f64>,
    corrections: &mut Vec<Correction>,
) -> Result<Theorem2, DesignError> {
    let d = &s.design;
    let c = &d.corrections;
    let model = &st.model;
    let (h, eta) = (d.h.get(), d.eta.get());
    let est_c = problems::estimation_constant(h, eta, st.lambda_max);
    let u_min = s.limits.u_e_min.map(|x| x.get());
    let u_max = s.limits.u_e_max.map(|x| x.get());
    let half_widths = [u_max[0].min(-u_min[0]), u_max[1].min(-u_min[1])];
    let f_margin = c.terminal_set_f_hat_margin.get();
    let input_margins = [0.0, f_margin];
    let input_bounds = [
        half_widths[0] - input_margins[0],
        half_widths[1] - input_margins[1],
    ];
    let printed16 = problems::Options16 {
        estimation: Some(est_c),
        input_bounds: None,
    };
    let build16 = |opts: problems::Options16| {
        move |basis: &[Mat<f64>], tb: Option<f64>| {
            problems::problem_16(model, k, h_gain, h, opts, tb, basis)
        }
    };
    let unit = vec![controller::linalg::eye(3)];
    let (terminal_set_16, _) = evidence::check(
        &Problem {
            build: &build16(printed16),
            basis: unit.clone(),
        },
        analytic::terminal_set_16(model, k, h_gain, h, printed16),
    );
    let with_inputs = problems::Options16 {
        estimation: Some(est_c),
        input_bounds: Some(input_bounds),
    };
    let (terminal_set_16_with_input_lmis, _) = evidence::check(
        &Problem {
            build: &build16(with_inputs),
            basis: unit.clone(),
        },
        analytic::terminal_set_16(model, k, h_gain, h, with_inputs),
    );
    let opts16 = problems::Options16 {
        estimation: match c.terminal_set_estimation_lmi {
            EstimationLmi::Keep => Some(est_c),
            EstimationLmi::Drop => None,
        },
        input_bounds: c.terminal_set_input_lmis.then_some(input_bounds),
    };
    if c.terminal_set_input_lmis {
        corrections.push(Correction {
            problem: "16",
            name: "terminal_set_input_lmis",
            setting: format!(
                "[u_j^2, K_j W3; *, W3] >= 0 with u = [{:.4}, {:.4}] (half-widths of U less the f_hat margin {f_margin})",
                input_bounds[0], input_bounds[1]
            ),
            why: "(16) has no input constraint, yet Theorem 4 needs (15) to respect U inside E_tcs; the LMIs also bound W3 from above".into(),
        });
    }
    if c.terminal_set_estimation_lmi == EstimationLmi::Drop {
        corrections.push(Correction {
            problem: "16",
            name: "terminal_set_estimation_lmi",
            setting: "drop".into(),
            why: format!(
                "its constant (1 - sqrt h)^2/(eta lambda^2) = {est_c:.3e} demands W3 >= H H'/{est_c:.1e}, which no input-admissible set meets"
            ),
        });
    }
    // Starting coordinates: the input LMIs bound W3 by about u_j^2 / |K_j|^2.
    let s16 = if c.terminal_set_input_lmis {
        (0..2)
            .map(|j| input_bounds[j].powi(2) / (0..3).map(|c| k[(j, c)].powi(2)).sum::<f64>())
            .fold(f64::INFINITY, f64::min)
    } else {
        1.0
    };
    let (ts16, answer16) = evidence::check(
        &Problem {
            build: &build16(opts16),
            basis: vec![controller::linalg::scale(
                s16.sqrt(),
                &controller::linalg::eye(3),
            )],
        },
        analytic::terminal_set_16(model, k, h_gain, h, opts16),
    );
    require_bounded("16", &ts16)?;
    let mut w3 = sym(&answer("16", &ts16, answer16)?.values[0]);
    if let Some(u) = opts16.input_bounds {
        // The input LMIs are active at the optimum, and the solver meets them only to its
        // tolerance; W3 is scaled down by that residual so that they hold exactly (invariance,
        // the first LMI, is homogeneous in W3 and unaffected).
        let shrink = (0..2)
            .map(|j| {
                let kj = Mat::from_fn(1, 3, |_, col| k[(j, col)]);
                let reach2 = (&(&kj * &w3) * &t(&kj))[(0, 0)];
                (u[j] * u[j] / reach2).min(1.0)
            })
            .fold(1.0, f64::min);
        // 1e-12 more, so that rounding in K_j W3 K_j' cannot put it back above u_j^2.
        w3 = controller::linalg::scale(shrink * (1.0 - 1e-12), &w3);
    }
    let p3 = sym(&inv(&w3));
    Ok(Theorem2 {
        est_c,
        half_widths,
        input_margins,
        input_bounds,
        printed: terminal_set_16,
        printed_with_input_lmis: terminal_set_16_with_input_lmis,
        selected: ts16,
        w3,
        p3,
    })
}

/// Theorem 3: the terminal penalty P4 = W4^-1 from problem (18), as printed and with the
/// selected corrections.
struct Theorem3 {
    upsilon: Mat<f64>,
    printed: Boundedness,
    selected: Boundedness,
    w4: Mat<f64>,
    p4: Mat<f64>,
}

#[allow(clippy::too_many_arguments)]
fn theorem3(
    s: &Scenario,
    st: &Setting,
    k: &Mat<f64>,
    h_gain: &Mat<f64>,
    p3: &Mat<f64>,
    est_c: f64,
    corrections: &mut Vec<Correction>,
) -> Result<Theorem3, DesignError> {
    let d = &s.design;
    let c = &d.corrections;
    let model = &st.model;
    let (h, mu) = (d.h.get(), d.mu.get());
    let upsilon = sqrt_psd(&problems::upsilon_squared(
        model,
        k,
        &st.q,
        &st.r,
        p3,
        h,
        mu,
        st.lambda_max,
    ));
    let upsilon_r = &upsilon;
    let build18 = |est: Option<f64>| {
        move |basis: &[Mat<f64>], tb: Option<f64>| {
            problems::problem_18(model, k, h_gain, upsilon_r, h, est, tb, basis)
        }
    };
    let est18 = match c.terminal_penalty_estimation_lmi {
        EstimationLmi::Keep => Some(est_c),
        EstimationLmi::Drop => {
            corrections.push(Correction {
                problem: "18",
                name: "terminal_penalty_estimation_lmi",
                setting: "drop".into(),
                why: "its first LMI forces P4 above Q while the second forces W4 >= H H'/c, far larger: infeasible together".into(),
            });
            None
        }
    };
    // Starting coordinates: without the estimation LMI the optimum of (18) is the Lyapunov
    // solution X of (A_K / h^(1/4))' X (A_K / h^(1/4)) - X + Upsilon^2 = 0, so W4 is about
    // X^-1; W4 = T W T' with T = L^-T, X = L L', puts the solver's W near I.
    let a_k = &model.a_e - &(&model.b_e * k);
    let x_lyap = dlyap(
        &controller::linalg::scale(h.powf(-0.25), &a_k),
        &(&upsilon * &upsilon),
    );
    let basis18 = match x_lyap.llt(faer::Side::Lower) {
        Ok(llt) => t(&inv(&llt.L().to_owned())),
        Err(_) => controller::linalg::scale(
            1.0 / controller::linalg::max_eig(&x_lyap).sqrt(),
            &controller::linalg::eye(3),
        ),
    };
    let (terminal_penalty_18, _) = evidence::check(
        &Problem {
            build: &build18(Some(est_c)),
            basis: vec![basis18.clone()],
        },
        analytic::terminal_penalty_18(model, k, h_gain, &upsilon, h, Some(est_c)),
    );
    let (tp18, answer18) = evidence::check(
        &Problem {
            build: &build18(est18),
            basis: vec![basis18.clone()],
        },
        analytic::terminal_penalty_18(model, k, h_gain, &upsilon, h, est18),
    );
    require_bounded("18", &tp18)?;
    let w4 = sym(&answer("18", &tp18, answer18)?.values[0]);
    let p4 = sym(&inv(&w4));
    Ok(Theorem3 {
        upsilon,
        printed: terminal_penalty_18,
        selected: tp18,
        w4,
        p4,
    })
}

/// CM1's ingredients: the plain Lyapunov penalty of A_e - B_e K and its largest input-admissible
/// level set.
fn cm1_ingredients(st: &Setting, k: &Mat<f64>, input_bounds: [f64; 2]) -> Cm1 {
    let model = &st.model;
    let a_k = &model.a_e - &(&model.b_e * k);
    let h2h2 = &t(&model.h2) * &model.h2;
    let q_bar = &(&st.q + &(&(&t(k) * &st.r) * k))
        + &controller::linalg::scale(st.lambda_max * st.lambda_max, &h2h2);
    let p4_cm1 = dlyap(&a_k, &q_bar);
    let w4_cm1 = inv(&p4_cm1);
    let level = (0..2)
        .map(|j| {
            let kj = Mat::from_fn(1, 3, |_, col| k[(j, col)]);
            input_bounds[j].powi(2) / (&(&kj * &w4_cm1) * &t(&kj))[(0, 0)]
        })
        .fold(f64::INFINITY, f64::min);
    Cm1 {
        p3: controller::linalg::scale(1.0 / level, &p4_cm1),
        p4: p4_cm1,
        level,
    }
}

/// The printed K, H and W3 checked against the problems they should solve.
fn paper_checks(ctx: &Context, k: &Mat<f64>, h: f64, est_c: f64) -> PaperChecks {
    let model = ctx.model;
    let pk = printed_k();
    let ph = printed_h();
    let pw3 = printed_w3();
    let pa_k = &model.a_e - &(&model.b_e * &pk);
    let lmi_a = analytic::invariance_16(&pa_k, &pw3, h);
    let lmi_b = analytic::estimation_lmi(&(&ph * &model.c_e), &pw3, est_c);
    let reach = [0, 1].map(|j| {
        let kj = Mat::from_fn(1, 3, |_, col| pk[(j, col)]);
        (&(&kj * &pw3) * &t(&kj))[(0, 0)].max(0.0).sqrt()
    });
    PaperChecks {
        printed_k: controller::linalg::to_rows(&pk),
        k_max_abs_difference: max_abs(&(k - &pk)),
        printed_h: controller::linalg::to_rows(&ph),
        printed_h_certificates: die_stability(ctx, &ph, "printed_h."),
        printed_w3: controller::linalg::to_rows(&pw3),
        printed_w3_lmi16_invariance_min_eig: min_eig(&lmi_a),
        printed_w3_lmi16_estimation_min_eig: min_eig(&lmi_b),
        printed_w3_input_reach: reach,
        input_half_widths: ctx.half_widths,
    }
}

/// [`run`], refusing a design whose certificates do not all pass: what every run of the
/// stack needs before a controller may use the design.
pub fn run_certified(s: &Scenario) -> Result<Design, DesignError> {
    let d = run(s)?;
    if d.all_certificates_pass() {
        Ok(d)
    } else {
        Err(DesignError::Uncertified(s.name.clone()))
    }
}

/// Runs the offline section of Algorithm 1 for a scenario: K (the LQR of (5)), then Theorems 1
/// to 3 in order, CM1's ingredients, the certificates and the checks of the printed values.
pub fn run(s: &Scenario) -> Result<Design, DesignError> {
    blas::single_threaded_unless_configured();
    let st = setting(s)?;
    let mut corrections = Vec::new();
    // K: discrete LQR of (5).
    let lqr = riccati::dlqr(&st.model.a_e, &st.model.b_e, &st.q, &st.r)?;
    let k = lqr.k.clone();
    let t1 = theorem1(s, &st, &mut corrections)?;
    let t2 = theorem2(s, &st, &k, &t1.h, &mut corrections)?;
    let t3 = theorem3(s, &st, &k, &t1.h, &t2.p3, t2.est_c, &mut corrections)?;
    let cm1 = cm1_ingredients(&st, &k, t2.input_bounds);

    // Certificates.
    let ctx = Context {
        model: &st.model,
        die: &t1.die,
        m: &st.m,
        lambdas: &st.eigenvalues_m,
        q: &st.q,
        r: &st.r,
        half_widths: t2.half_widths,
        input_margins: t2.input_margins,
    };
    let mut certs = certify(
        &ctx,
        Candidate {
            k: &k,
            h: &t1.h,
            p3: &t2.p3,
            p4: &t3.p4,
        },
        "",
    );
    let cm1_certs = certify(
        &ctx,
        Candidate {
            k: &k,
            h: &t1.h,
            p3: &cm1.p3,
            p4: &cm1.p4,
        },
        "cm1.",
    );
    // The DIE certificates are the same for CM1 (same H); keep only its own ones.
    certs.extend(
        cm1_certs
            .into_iter()
            .filter(|c| !c.name.starts_with("cm1.die_")),
    );
    let paper = paper_checks(&ctx, &k, s.design.h.get(), t2.est_c);

    let rho = certs
        .iter()
        .find(|c| c.name == "terminal_set_invariance")
        .map_or(f64::NAN, |c| c.value);
    let shc = &sqrt_psd(&t2.p3) * &(&t1.h * &st.model.c_e);
    let shc_norm = controller::linalg::max_eig(&(&t(&shc) * &shc))
        .max(0.0)
        .sqrt();
    let tolerated_estimation_error = (1.0 - rho.max(0.0).sqrt()) / (st.lambda_max * shc_norm);

    Ok(Design {
        model: st.model,
        q: st.q,
        r: st.r,
        topology: st.topology,
        eigenvalues_m: st.eigenvalues_m,
        lqr,
        die: t1.die,
        p1: t1.p1,
        p2: t1.p2,
        h: t1.h,
        w3: t2.w3,
        p3: t2.p3,
        w4: t3.w4,
        p4: t3.p4,
        upsilon: t3.upsilon,
        cm1,
        tolerated_estimation_error,
        half_widths: t2.half_widths,
        input_margins: t2.input_margins,
        as_printed: AsPrinted {
            die_13: t1.printed,
            terminal_set_16: t2.printed,
            terminal_set_16_with_input_lmis: t2.printed_with_input_lmis,
            terminal_penalty_18: t3.printed,
        },
        selected: Selected {
            die_13: t1.selected,
            terminal_set_16: t2.selected,
            terminal_penalty_18: t3.selected,
        },
        corrections,
        certificates: certs,
        paper,
        blas_core: blas::core_name(),
    })
}

pub mod report;
