//! The paper's experiment in lockstep simulation: what must hold for ADRFC and its comparison.

use controller::certified::Certified;
use controller::online::mpc::{Mpc, MpcData, Variant};
use interfaces::config::{Method, MpcForm, Scenario};
use interfaces::msg::{ControlMode, SolveStatus};
use lab::metrics;
use lab::world::{run_method, Series};
use std::sync::OnceLock;

fn scenario() -> Scenario {
    Scenario::from_file(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/paper.toml"
    ))
    .unwrap()
}

fn design() -> &'static (Scenario, Certified) {
    static D: OnceLock<(Scenario, Certified)> = OnceLock::new();
    D.get_or_init(|| {
        let s = scenario();
        let d = design::run(&s).unwrap().certified(&s);
        (s, d)
    })
}

fn adrfc() -> &'static Series {
    static R: OnceLock<Series> = OnceLock::new();
    R.get_or_init(|| {
        let (s, d) = design();
        run_method(s, d, Method::Adrfc, u64::from(s.steps), |_, _| {}).unwrap()
    })
}

#[test]
fn adrfc_reaches_and_keeps_the_formation() {
    let r = adrfc();
    let below = r.e_f.iter().rposition(|&e| e >= 0.1).map_or(0, |k| k + 1);
    assert!(below < 200, "E_f stays below 0.1 only from step {below}");
    assert!(r.e_f[below..].iter().all(|&e| e < 0.1));
    let m = metrics::compute(r, metrics::Rule::of(&design().0));
    assert!(m.convergence_step.is_some(), "{m:?}");
}

#[test]
fn commands_respect_the_robot_limits_and_inputs_respect_u() {
    let (s, _) = design();
    let (vm, wm) = (s.limits.v_max.get(), s.limits.w_max.get());
    let (lo, hi) = (
        s.limits.u_e_min.map(|x| x.get()),
        s.limits.u_e_max.map(|x| x.get()),
    );
    for rb in &adrfc().robots {
        for k in 0..rb.v.len() {
            assert!(
                rb.v[k].abs() <= vm && rb.w[k].abs() <= wm,
                "robot {} step {k}",
                rb.id
            );
            assert!(
                rb.u_e1[k] >= lo[0] && rb.u_e1[k] <= hi[0],
                "robot {} step {k}",
                rb.id
            );
            assert!(
                rb.u_e2[k] >= lo[1] && rb.u_e2[k] <= hi[1],
                "robot {} step {k}",
                rb.id
            );
        }
    }
}

#[test]
fn the_die_tracks_the_disturbances_once_settled() {
    let (s, _) = design();
    let r = adrfc();
    let late = |i: usize| {
        let rb = &r.robots[i];
        let n = rb.f_d.len();
        (n - 200..n)
            .map(|k| (rb.f_d[k] - rb.f_hat[k]).abs())
            .fold(0.0, f64::max)
    };
    // Robots 1 and 2: constant disturbances 0.2 and -0.3.
    assert!(late(0) < 0.005, "robot 1: {}", late(0));
    assert!(late(1) < 0.005, "robot 2: {}", late(1));
    // Robots 3 and 4: sinusoids; the steady error stays under a third of the amplitude.
    for i in [2, 3] {
        let amp = s.robots[i].disturbance.bound();
        assert!(
            late(i) < amp / 3.0,
            "robot {}: {} against {}",
            i + 1,
            late(i),
            amp / 3.0
        );
    }
}

#[test]
fn without_disturbance_rejection_the_steady_formation_error_is_larger() {
    let (s, d) = design();
    let cm6 = run_method(s, d, Method::Cm6, u64::from(s.steps), |_, _| {}).unwrap();
    // Compare over the last 300 steps, when every disturbance is acting.
    let late_max = |r: &Series| r.e_f[300..].iter().copied().fold(0.0, f64::max);
    assert!(
        late_max(&cm6) > late_max(adrfc()),
        "CM6 {} against ADRFC {}",
        late_max(&cm6),
        late_max(adrfc())
    );
}

#[test]
fn two_runs_are_identical() {
    let (s, d) = design();
    let a = run_method(s, d, Method::Adrfc, 150, |_, _| {}).unwrap();
    let b = run_method(s, d, Method::Adrfc, 150, |_, _| {}).unwrap();
    let strip = |r: &Series| {
        let mut v = serde_json::to_value(r).unwrap();
        for rb in v["robots"].as_array_mut().unwrap() {
            rb.as_object_mut().unwrap().remove("step_ms");
        }
        v
    };
    assert_eq!(strip(&a), strip(&b));
}

#[test]
fn socp_and_quadratic_forms_give_the_same_first_input() {
    let (s, d) = design();
    // Record the IDMPC problems solved during the first 120 steps of ADRFC.
    let mut recorded: Vec<(usize, MpcData)> = Vec::new();
    run_method(s, d, Method::Adrfc, 120, |_, ctrls| {
        for (i, c) in ctrls.iter().enumerate() {
            if let (ControlMode::Mpc, Some(data)) = (c.mode(), c.last_mpc_data()) {
                recorded.push((i, data.clone()));
            }
        }
    })
    .unwrap();
    assert!(
        recorded.len() > 20,
        "only {} problems recorded",
        recorded.len()
    );
    let setup = |i: usize, form: MpcForm| {
        let c = controller::online::node::RobotController::new(s, d, Method::Adrfc, i).unwrap();
        let mut st = c.mpc_setup().unwrap().clone();
        st.form = form;
        // Clarabel in both forms: the fast path would answer most problems the same way in
        // both, and compare itself with itself.
        st.fast_path = false;
        Mpc::new(&d.model, st).unwrap()
    };
    // The input curvature: the cost (14) is at least as convex in U as sum_l u_l'R u_l.
    let r_min = s
        .design
        .r
        .iter()
        .map(|x| x.get())
        .fold(f64::INFINITY, f64::min);
    let mut worst = 0.0f64;
    let mut worst_ratio = 0.0f64;
    let (mut viol_socp, mut viol_quad) = (0.0f64, 0.0f64);
    for i in 0..s.n_robots() {
        let mut socp = setup(i, MpcForm::Socp);
        let mut quad = setup(i, MpcForm::Quadratic);
        for (_, data) in recorded.iter().filter(|(j, _)| *j == i) {
            let a = socp.solve(data, Variant::Full);
            let b = quad.solve(data, Variant::Full);
            assert_eq!(a.status, SolveStatus::Solved);
            assert_eq!(b.status, SolveStatus::Solved);
            // The solver's own answers respect U (19c) to its feasibility tolerance, 1e-8 of
            // the size of its vectors.
            for x in [&a, &b] {
                assert!(
                    x.box_violation <= 1e-8 * x.residual_scale,
                    "box violation {} against {}",
                    x.box_violation,
                    1e-8 * x.residual_scale
                );
            }
            viol_socp = viol_socp.max(a.box_violation);
            viol_quad = viol_quad.max(b.box_violation);
            // Same cost to solver tolerance (and the clip into U), relative to its size.
            assert!(
                (a.cost - b.cost).abs() <= 1e-5 * a.cost.abs().max(1.0),
                "{} vs {}",
                a.cost,
                b.cost
            );
            // Clarabel stops at a duality gap of 1e-8 (1 + |objective|) of the objective it
            // sees, so each answer's cost is that close to the minimum; with curvature at least
            // 2 r_min in U that puts each minimiser within sqrt(gap / r_min) of the true one.
            let within = |x: &controller::online::mpc::MpcSolution| {
                (1e-8 * (1.0 + x.objective.abs()) / r_min).sqrt()
            };
            let allowed = within(&a) + within(&b);
            let du = (a.u[0][0] - b.u[0][0]).hypot(a.u[0][1] - b.u[0][1]);
            assert!(
                du <= allowed,
                "first inputs differ by {du} (allowed {allowed})"
            );
            worst = worst.max(du);
            worst_ratio = worst_ratio.max(du / allowed);
        }
    }
    eprintln!(
        "{} problems, first inputs differ by at most {worst:.2e} ({:.0} % of the allowed); box violations {viol_socp:.1e} (SOCP), {viol_quad:.1e} (quadratic)",
        recorded.len(),
        100.0 * worst_ratio
    );
}

/// The exact fast path is the solver's answer: with `[online] fast_path = false` (Clarabel on
/// every solve) the paper scenario's ADRFC run follows the same trajectory, every pose within
/// 1e-4 (m, rad) and every command within 2e-3 at every step, the same modes, and the same
/// convergence step. Why these bounds: Clarabel stops at a duality gap of 1e-8 (1 + |J|), which
/// puts its minimiser within sqrt(gap / r_min) of the exact one, about 1.7e-3 on these problems
/// (the allowance `socp_and_quadratic_forms_give_the_same_first_input` derives per problem);
/// a command that far off moves a pose by at most ts times that, and the run is contracting, so
/// differences do not grow. Measured 2026-12-24: poses 1.9e-5, commands 3.8e-4 apart.
#[test]
fn the_fast_path_and_clarabel_on_every_solve_give_the_same_run() {
    let (s, d) = design();
    let slow = s
        .clone()
        .with_setting("online.fast_path", "false", "test")
        .unwrap();
    assert!(!slow.online.fast_path);
    let fast = adrfc();
    let clarabel = run_method(&slow, d, Method::Adrfc, u64::from(s.steps), |_, _| {}).unwrap();
    let mut worst_pose = 0.0f64;
    let mut worst_cmd = 0.0f64;
    for (a, b) in fast.robots.iter().zip(&clarabel.robots) {
        assert_eq!(a.mode, b.mode, "robot {}: the modes differ", a.id);
        for k in 0..a.x.len() {
            worst_pose = worst_pose
                .max((a.x[k] - b.x[k]).abs())
                .max((a.y[k] - b.y[k]).abs())
                .max((a.theta[k] - b.theta[k]).abs());
            worst_cmd = worst_cmd
                .max((a.v[k] - b.v[k]).abs())
                .max((a.w[k] - b.w[k]).abs());
        }
    }
    assert!(
        worst_pose < 1e-4 && worst_cmd < 2e-3,
        "pose {worst_pose}, command {worst_cmd}"
    );
    let rule = metrics::Rule::of(s);
    assert_eq!(
        metrics::compute(fast, rule).convergence_step,
        metrics::compute(&clarabel, rule).convergence_step
    );
}
