//! The offline design on the paper's scenario: what the printed problems are, and that the
//! corrected design is certified.

use controller::design::{self, problems::Verdict};
use controller::linalg::{dlyap, eye, inv, max_abs, scale, t};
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
    assert_eq!(
        d.as_printed.die_13.verdict,
        Verdict::Unbounded,
        "{}",
        d.as_printed.die_13.evidence
    );
    assert_eq!(
        d.as_printed.terminal_set_16.verdict,
        Verdict::Unbounded,
        "{}",
        d.as_printed.terminal_set_16.evidence
    );
    assert_eq!(
        d.as_printed.terminal_set_16_with_input_lmis.verdict,
        Verdict::Infeasible
    );
    assert_eq!(
        d.as_printed.terminal_penalty_18.verdict,
        Verdict::Infeasible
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
    assert_eq!(d.corrections.len(), 4);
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
    use controller::design::certificates::{certify, Candidate, Context};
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

#[test]
fn corrected_18_reaches_its_closed_form() {
    // Without the estimation LMI, (18) is P4 >= X with X the Lyapunov solution of
    // (A_K / h^(1/4), Upsilon^2); max log det W4 therefore gives P4 = X.
    let s = paper();
    let d = design::run(&s).unwrap();
    let h = s.design.h.get();
    let a_k = &d.model.a_e - &(&d.model.b_e * d.k());
    let x = dlyap(&scale(h.powf(-0.25), &a_k), &(&d.upsilon * &d.upsilon));
    let rel = max_abs(&(&d.p4 - &x)) / max_abs(&x);
    assert!(rel < 1e-5, "relative difference {rel}");
    // W3 touches U: the input LMIs are active at the optimum.
    for j in 0..2 {
        let kj = faer::Mat::from_fn(1, 3, |_, c| d.k()[(j, c)]);
        let reach = (&(&kj * &d.w3) * &t(&kj))[(0, 0)].sqrt() + d.input_margins[j];
        assert!(
            (reach - d.half_widths[j]).abs() < 1e-6,
            "u_e{}: {reach}",
            j + 1
        );
    }
    assert!(max_abs(&(&(&d.p3 * &d.w3) - &eye(3))) < 1e-8);
    assert!(max_abs(&(&inv(&d.p4) - &d.w4)) / max_abs(&d.w4) < 1e-8);
}

#[test]
fn h_hardly_depends_on_the_normalisation_constant() {
    let mut s = paper();
    let h1 = design::run(&s).unwrap().h;
    for c in [0.1, 10.0, 100.0] {
        s.design.corrections.die_normalisation = DieNormalisation::P1UpperBound { c: c.into() };
        let hc = design::run(&s).unwrap().h;
        let rel = max_abs(&(&h1 - &hc)) / max_abs(&h1);
        eprintln!("c = {c}: max |H_c - H_1| / max |H_1| = {rel:.4}");
        assert!(rel < 0.1, "H changes by {rel} between c = 1 and c = {c}");
    }
}

#[test]
fn a_selection_that_leaves_a_problem_ill_posed_is_refused() {
    let mut s = paper();
    s.design.corrections.die_normalisation = DieNormalisation::None;
    let e = design::run(&s).unwrap_err().to_string();
    assert!(e.contains("(13)") && e.contains("Unbounded"), "{e}");

    let mut s = paper();
    s.design.corrections.terminal_set_input_lmis = false;
    s.design.corrections.terminal_set_estimation_lmi = EstimationLmi::Drop;
    let e = design::run(&s).unwrap_err().to_string();
    assert!(e.contains("(16)"), "{e}");

    let mut s = paper();
    s.design.corrections.terminal_penalty_estimation_lmi = EstimationLmi::Keep;
    let e = design::run(&s).unwrap_err().to_string();
    assert!(e.contains("(18)") && e.contains("Infeasible"), "{e}");
}
