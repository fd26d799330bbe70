//! The offline design on the paper's scenario: what the printed problems are, and that the
//! corrected design is certified.

use controller::linalg::{dlyap, eye, inv, max_abs, max_eig, scale, sqrt_psd, t};
use design::evidence::{distance_tolerance, RunCheck, Verdict};
use interfaces::config::{DieNormalisation, EstimationLmi, Scenario};

fn paper() -> Scenario {
    Scenario::from_file(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/paper.toml"
    ))
    .unwrap()
}

#[test]
fn printed_problems_are_detected_and_the_default_design_is_certified() {
    let d = design::run(&paper()).unwrap();
    let ap = &d.as_printed;
    for (name, b, expected) in [
        ("(13)", &ap.die_13, Verdict::Bounded),
        ("(16)", &ap.terminal_set_16, Verdict::Unbounded),
        (
            "(16) + input LMIs",
            &ap.terminal_set_16_with_input_lmis,
            Verdict::Infeasible,
        ),
        ("(18)", &ap.terminal_penalty_18, Verdict::Infeasible),
    ] {
        assert_eq!(b.verdict, expected, "{name}: {}", b.evidence);
        // Each verdict rests on a closed-form argument that the runs do not contradict.
        let arg = b
            .argument
            .as_ref()
            .unwrap_or_else(|| panic!("{name}: no argument"));
        assert_eq!(arg.claim, expected, "{name}");
        assert!(!b.evidence.contains("conflicts"), "{name}: {}", b.evidence);
    }
    // (13) as printed is bounded but badly scaled: the plain solve stops short of the optimum
    // and the re-balanced solve reaches it.
    let plain = &ap.die_13.runs[0];
    assert!(
        matches!(plain.check, RunCheck::Feasible { .. }),
        "{plain:?}"
    );
    assert!(plain.log_det_by_round.len() >= 2, "{plain:?}");
    assert!(
        max_eig(&d.p1) > 1e7,
        "largest eigenvalue of P1: {}",
        max_eig(&d.p1)
    );
    for c in &d.certificates {
        assert!(c.passed, "{} = {} against {}", c.name, c.value, c.bound);
    }
    let names: Vec<&str> = d.certificates.iter().map(|c| c.name.as_str()).collect();
    for expected in [
        "closed_loop_spectral_radius",
        "terminal_set_invariance",
        "terminal_set_input_admissibility[u_e1]",
        "terminal_set_input_admissibility[u_e2]",
        "decrease_17",
    ] {
        assert!(names.contains(&expected), "missing {expected}: {names:?}");
    }
    assert_eq!(
        names
            .iter()
            .filter(|n| n.starts_with("die_spectral_radius"))
            .count(),
        4
    );
    // (16): input LMIs, estimation LMI dropped; (18): estimation LMI dropped.
    assert_eq!(d.corrections.len(), 3, "{:?}", d.corrections);
}

#[test]
fn the_printed_h_is_flagged_unstable() {
    let d = design::run(&paper()).unwrap();
    assert_eq!(d.paper.printed_h_certificates.len(), 4);
    for c in &d.paper.printed_h_certificates {
        assert!(!c.passed && c.value > 1.0, "{} = {}", c.name, c.value);
    }
    // The printed W3 violates (16) and is not input admissible.
    assert!(d.paper.printed_w3_lmi16_invariance_min_eig < 0.0);
    assert!(d.paper.printed_w3_lmi16_estimation_min_eig < 0.0);
    assert!(d.paper.printed_w3_input_reach[0] > d.paper.input_half_widths[0]);
    // The printed K is near the LQR gain but not equal to it.
    assert!(d.paper.k_max_abs_difference > 1e-3 && d.paper.k_max_abs_difference < 1.0);
}

#[test]
fn certificates_refuse_a_terminal_set_that_is_too_large() {
    use design::certificates::{certify, Candidate, Context};
    let d = design::run(&paper()).unwrap();
    let ctx = Context {
        model: &d.model,
        die: &d.die,
        m: &d.topology.m(),
        lambdas: &d.eigenvalues_m,
        q: &d.q,
        r: &d.r,
        half_widths: d.half_widths,
        input_margins: d.input_margins,
    };
    // Doubling W3 keeps invariance (homogeneous) but leaves U.
    let p3_big = scale(0.5, &d.p3);
    let certs = certify(
        &ctx,
        Candidate {
            k: d.k(),
            h: &d.h,
            p3: &p3_big,
            p4: &d.p4,
        },
        "",
    );
    let by = |n: &str| certs.iter().find(|c| c.name == n).unwrap().passed;
    assert!(by("terminal_set_invariance"));
    assert!(!by("terminal_set_input_admissibility[u_e1]"));
    // A too-small terminal penalty breaks the decrease condition (17).
    let p4_small = scale(0.1, &d.p4);
    let certs = certify(
        &ctx,
        Candidate {
            k: d.k(),
            h: &d.h,
            p3: &d.p3,
            p4: &p4_small,
        },
        "",
    );
    assert!(
        !certs
            .iter()
            .find(|c| c.name == "decrease_17")
            .unwrap()
            .passed
    );
}

/// |B^-1/2 (A - B) B^-1/2|_F: the distance of two positive definite matrices in the coordinates
/// balanced at B, where the solver's tolerances apply.
fn balanced_distance(a: &faer::Mat<f64>, b: &faer::Mat<f64>) -> f64 {
    let r = inv(&sqrt_psd(b));
    (&(&r * &(a - b)) * &r).norm_l2()
}

#[test]
fn corrected_18_reaches_its_closed_form() {
    // Without the estimation LMI, (18) is P4 >= X with X the Lyapunov solution of
    // (A_K / h^(1/4), Upsilon^2); max log det W4 therefore gives W4 = X^-1.
    let s = paper();
    let d = design::run(&s).unwrap();
    let h = s.design.h.get();
    let a_k = &d.model.a_e - &(&d.model.b_e * d.k());
    let x = dlyap(&scale(h.powf(-0.25), &a_k), &(&d.upsilon * &d.upsilon));
    let run = &d.selected.terminal_penalty_18.runs[0];
    assert!(run.converged, "{run:?}");
    let dist = balanced_distance(&d.w4, &inv(&x));
    let tol = distance_tolerance(run.status);
    assert!(dist < tol, "W4 is {dist:e} from X^-1 (allowed {tol:e})");
    // W3 touches U: the input LMIs are active at the optimum, and hold exactly after the
    // design scales W3 down by the solver's residual.
    let tol16 = distance_tolerance(d.selected.terminal_set_16.runs[0].status);
    for j in 0..2 {
        let kj = faer::Mat::from_fn(1, 3, |_, c| d.k()[(j, c)]);
        let reach = (&(&kj * &d.w3) * &t(&kj))[(0, 0)].sqrt();
        let bound = d.half_widths[j] - d.input_margins[j];
        assert!(reach <= bound, "u_e{}: {reach} > {bound}", j + 1);
        assert!(
            reach >= bound * (1.0 - tol16),
            "u_e{}: {reach} well inside {bound}",
            j + 1
        );
    }
    assert!(max_abs(&(&(&d.p3 * &d.w3) - &eye(3))) < 1e-8);
    assert!(max_abs(&(&inv(&d.p4) - &d.w4)) / max_abs(&d.w4) < 1e-8);
}

#[test]
fn a_normalisation_above_the_printed_optimum_changes_nothing() {
    let mut s = paper();
    let printed = design::run(&s).unwrap();
    // The printed optimum has P1 <= 6.4e7 I, so P1 <= 1e9 I is inactive: the same optimum.
    s.design.corrections.die_normalisation = DieNormalisation::P1UpperBound { c: 1e9.into() };
    let loose = design::run(&s).unwrap();
    // Two log-det optima, each within distance_tolerance of the optimum in balanced coordinates.
    let tol = distance_tolerance(loose.selected.die_13.runs[0].status)
        + distance_tolerance(printed.selected.die_13.runs[0].status);
    let p1 = balanced_distance(&loose.p1, &printed.p1);
    assert!(p1 < tol, "P1 moves by {p1:e} (allowed {tol:e})");
    let h = max_abs(&(&loose.h - &printed.h)) / max_abs(&printed.h);
    assert!(h < design::H_TOLERANCE, "H moves by {h:e}");
    // P1 <= I is active: P1 is of order one instead of up to 6.4e7, and H another gain.
    s.design.corrections.die_normalisation = DieNormalisation::P1UpperBound { c: 1.0.into() };
    let tight = design::run(&s).unwrap();
    assert!(tight.all_certificates_pass());
    let tol1 = distance_tolerance(tight.selected.die_13.runs[0].status);
    assert!(max_eig(&tight.p1) <= 1.0 + tol1 && max_eig(&printed.p1) > 1e7);
}

#[test]
fn a_selection_that_leaves_a_problem_ill_posed_is_refused() {
    // One robot: M has a single eigenvalue, and (13) as printed has a direction of recession.
    let mut s = paper();
    s.robots.truncate(1);
    s.fleet.edges.clear();
    let e = design::run(&s).unwrap_err().to_string();
    assert!(e.contains("(13)") && e.contains("is Unbounded:"), "{e}");
    s.design.corrections.die_normalisation = DieNormalisation::P1UpperBound { c: 1.0.into() };
    assert!(design::run(&s).unwrap().all_certificates_pass());

    let mut s = paper();
    s.design.corrections.terminal_set_input_lmis = false;
    s.design.corrections.terminal_set_estimation_lmi = EstimationLmi::Drop;
    let e = design::run(&s).unwrap_err().to_string();
    assert!(e.contains("(16)") && e.contains("is Unbounded:"), "{e}");

    let mut s = paper();
    s.design.corrections.terminal_penalty_estimation_lmi = EstimationLmi::Keep;
    let e = design::run(&s).unwrap_err().to_string();
    assert!(e.contains("(18)") && e.contains("is Infeasible:"), "{e}");
}

/// The paper scenario with every pinning gain g: M = L + g I on the line 1-2-3-4 has the spread
/// (3.414 + g) / g.
fn pinned(g: f64) -> Scenario {
    let mut s = paper();
    for r in &mut s.robots {
        r.pinning = interfaces::expr::Num(g);
    }
    s
}

#[test]
fn thirteen_holds_up_to_the_measured_spread_and_says_why_beyond() {
    let lmax_l = 2.0 + 2f64.sqrt();
    // Spread 8: designs and certifies (the generator keeps every formation at most there).
    let d = design::run(&pinned(lmax_l / 7.0)).unwrap();
    assert!(d.all_certificates_pass());
    let e = d.eigenvalues_m.last().unwrap() / d.eigenvalues_m.first().unwrap();
    assert!((e - 8.0).abs() < 1e-9, "spread {e}");
    // Spread 14: no gain H, and the error names the spread.
    let err = design::run(&pinned(lmax_l / 13.0)).unwrap_err().to_string();
    assert!(err.contains("problem (13)"), "{err}");
    assert!(err.contains("a spread of 14.0"), "{err}");
}
