//! The design as `design.json` and as a readable text report.

use super::{Design, PaperChecks};
use controller::linalg::to_rows;
use serde::Serialize;
use std::fmt::Write;

type Rows = Vec<Vec<f64>>;

#[derive(Debug, Serialize)]
struct ModelJson {
    #[serde(rename = "A_e")]
    a_e: Rows,
    #[serde(rename = "B_e")]
    b_e: Rows,
    #[serde(rename = "B_f")]
    b_f: Rows,
    ts: f64,
    v_v: f64,
    w_v: f64,
}

#[derive(Debug, Serialize)]
struct LqrJson {
    #[serde(rename = "X")]
    x: Rows,
    iterations: usize,
    relative_residual: f64,
}

#[derive(Debug, Serialize)]
struct Cm1Json {
    #[serde(rename = "P3")]
    p3: Rows,
    #[serde(rename = "P4")]
    p4: Rows,
    level: f64,
}

/// The layout of `design.json`: matrices as row-major nested arrays.
#[derive(Debug, Serialize)]
pub struct DesignJson<'a> {
    pub scenario: &'a str,
    /// `Scenario::digest` of the scenario the design was made from: controllers refuse a
    /// design.json of another scenario.
    pub scenario_digest: String,
    pub software_version: &'a str,
    /// The OpenBLAS kernel the SDPs ran on (the answers depend on it in their last digits).
    pub openblas_core: &'a str,
    model: ModelJson,
    #[serde(rename = "eigenvalues_M")]
    eigenvalues_m: &'a [f64],
    #[serde(rename = "K")]
    k: Rows,
    lqr: LqrJson,
    #[serde(rename = "H")]
    h: Rows,
    #[serde(rename = "P1")]
    p1: Rows,
    #[serde(rename = "P2")]
    p2: Rows,
    #[serde(rename = "W3")]
    w3: Rows,
    #[serde(rename = "P3")]
    p3: Rows,
    #[serde(rename = "W4")]
    w4: Rows,
    #[serde(rename = "P4")]
    p4: Rows,
    #[serde(rename = "Upsilon")]
    upsilon: Rows,
    input_half_widths: [f64; 2],
    input_margins: [f64; 2],
    tolerated_estimation_error: f64,
    cm1: Cm1Json,
    as_printed: &'a super::AsPrinted,
    selected: &'a super::Selected,
    corrections: &'a [super::Correction],
    certificates: &'a [super::certificates::Certificate],
    all_certificates_passed: bool,
    paper: &'a PaperChecks,
    pub design_seconds: f64,
}

impl Design {
    pub fn to_json<'a>(
        &'a self,
        scenario: &'a interfaces::config::Scenario,
        design_seconds: f64,
    ) -> DesignJson<'a> {
        DesignJson {
            scenario: &scenario.name,
            scenario_digest: scenario.digest(),
            software_version: env!("CARGO_PKG_VERSION"),
            openblas_core: &self.blas_core,
            model: ModelJson {
                a_e: to_rows(&self.model.a_e),
                b_e: to_rows(&self.model.b_e),
                b_f: to_rows(&self.model.b_f),
                ts: self.model.ts,
                v_v: self.model.v_v,
                w_v: self.model.w_v,
            },
            eigenvalues_m: &self.eigenvalues_m,
            k: to_rows(&self.lqr.k),
            lqr: LqrJson {
                x: to_rows(&self.lqr.x),
                iterations: self.lqr.iterations,
                relative_residual: self.lqr.relative_residual,
            },
            h: to_rows(&self.h),
            p1: to_rows(&self.p1),
            p2: to_rows(&self.p2),
            w3: to_rows(&self.w3),
            p3: to_rows(&self.p3),
            w4: to_rows(&self.w4),
            p4: to_rows(&self.p4),
            upsilon: to_rows(&self.upsilon),
            input_half_widths: self.half_widths,
            input_margins: self.input_margins,
            tolerated_estimation_error: self.tolerated_estimation_error,
            cm1: Cm1Json {
                p3: to_rows(&self.cm1.p3),
                p4: to_rows(&self.cm1.p4),
                level: self.cm1.level,
            },
            as_printed: &self.as_printed,
            selected: &self.selected,
            corrections: &self.corrections,
            certificates: &self.certificates,
            all_certificates_passed: self.all_certificates_pass(),
            paper: &self.paper,
            design_seconds,
        }
    }

    /// A readable report of the design.
    pub fn text_report(&self) -> String {
        let mut o = String::new();
        let m = |o: &mut String, name: &str, rows: Rows| {
            let _ = writeln!(o, "  {name} =");
            for r in rows {
                let cells: Vec<String> = r.iter().map(|x| format!("{x:>12.5e}")).collect();
                let _ = writeln!(o, "    [{}]", cells.join(" "));
            }
        };
        let _ = writeln!(
            o,
            "Error model (5) at v_v = {:.6} m/s, w_v = {:.6} rad/s, Ts = {} s",
            self.model.v_v, self.model.w_v, self.model.ts
        );
        let ev: Vec<String> = self
            .eigenvalues_m
            .iter()
            .map(|l| format!("{l:.6}"))
            .collect();
        let _ = writeln!(o, "Eigenvalues of M = L + G: [{}]", ev.join(", "));
        let _ = writeln!(o, "\nTerminal gain K (discrete LQR, doubling in {} steps, relative DARE residual {:.1e}):", self.lqr.iterations, self.lqr.relative_residual);
        m(&mut o, "K", to_rows(&self.lqr.k));
        m(&mut o, "K printed", self.paper.printed_k.clone());
        let _ = writeln!(
            o,
            "  max |K - K printed| = {:.4}",
            self.paper.k_max_abs_difference
        );

        let _ = writeln!(o, "\nProblems as printed:");
        for (name, b) in [
            ("(13) min -log det P1", &self.as_printed.die_13),
            ("(16) min -log det W3", &self.as_printed.terminal_set_16),
            (
                "(16) + input-admissibility LMIs",
                &self.as_printed.terminal_set_16_with_input_lmis,
            ),
            ("(18) min -log det W4", &self.as_printed.terminal_penalty_18),
        ] {
            let _ = writeln!(o, "  {name}: {:?}\n    {}", b.verdict, b.evidence);
            for r in &b.runs {
                let room = r
                    .trace_bound
                    .map_or("plain       ".to_string(), |tb| format!("tr X <= {tb:<4e}"));
                let rounds: Vec<String> = r
                    .log_det_by_round
                    .iter()
                    .map(|l| format!("{l:.6}"))
                    .collect();
                let check = match &r.check {
                    super::evidence::RunCheck::Feasible { violation } => {
                        format!("feasible (violation {violation:.1e})")
                    }
                    super::evidence::RunCheck::Infeasible { radius, .. } => {
                        format!("certified infeasible (radius {radius:.1e})")
                    }
                    super::evidence::RunCheck::Unverified { .. } => "unverified".to_string(),
                };
                let _ = writeln!(
                    o,
                    "      {room} {:<22} {:>4} it  log det by round [{}]  {check}",
                    format!("{:?}", r.status),
                    r.iterations,
                    rounds.join(", ")
                );
            }
        }
        let _ = writeln!(o, "\nCorrections applied:");
        if self.corrections.is_empty() {
            let _ = writeln!(o, "  none");
        }
        for c in &self.corrections {
            let _ = writeln!(
                o,
                "  ({}) {}: {}\n    why: {}",
                c.problem, c.name, c.setting, c.why
            );
        }
        let _ = writeln!(o, "\nDesign:");
        m(&mut o, "H = P1^-1 W", to_rows(&self.h));
        m(&mut o, "W3", to_rows(&self.w3));
        m(&mut o, "P3 = W3^-1", to_rows(&self.p3));
        m(&mut o, "P4 = W4^-1", to_rows(&self.p4));
        let _ = writeln!(
            o,
            "  E_tcs stays invariant under (15) for estimation errors ||e_phi|| <= {:.3e}",
            self.tolerated_estimation_error
        );
        let _ = writeln!(
            o,
            "  CM1: level {:.5e} of x'P4x (plain Lyapunov P4)",
            self.cm1.level
        );

        let _ = writeln!(o, "\nPrinted values checked:");
        for c in &self.paper.printed_h_certificates {
            let _ = writeln!(
                o,
                "  printed H: {} = {:.6} ({} {}): {}",
                c.name,
                c.value,
                c.relation,
                c.bound,
                if c.passed { "holds" } else { "VIOLATED" }
            );
        }
        let _ = writeln!(o, "  printed W3: smallest eigenvalue of (16) invariance LMI = {:.4e}, of (16) estimation LMI = {:.4e} (>= 0 to hold)", self.paper.printed_w3_lmi16_invariance_min_eig, self.paper.printed_w3_lmi16_estimation_min_eig);
        let _ = writeln!(o, "  printed W3: max |K_j x| over E_tcs = [{:.4}, {:.4}] against half-widths [{:.4}, {:.4}]", self.paper.printed_w3_input_reach[0], self.paper.printed_w3_input_reach[1], self.paper.input_half_widths[0], self.paper.input_half_widths[1]);

        let _ = writeln!(o, "\nCertificates:");
        for c in &self.certificates {
            let _ = writeln!(
                o,
                "  [{}] {:<58} {:>13.6e} {} {:<8} margin {:>11.4e}",
                if c.passed { " ok " } else { "FAIL" },
                c.name,
                c.value,
                c.relation,
                c.bound,
                c.margin
            );
        }
        let _ = writeln!(
            o,
            "\n{}",
            if self.all_certificates_pass() {
                "All certificates pass."
            } else {
                "SOME CERTIFICATES FAIL: the design is refused."
            }
        );
        o
    }
}
