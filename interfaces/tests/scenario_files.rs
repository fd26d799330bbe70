//! The shipped scenario files parse and validate, and bad files give errors that name the field.

use interfaces::config::{ConfigError, Disturbance, Scenario};
use std::path::PathBuf;

fn scenario_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../scenarios")
        .join(name)
}

fn paper_text() -> String {
    std::fs::read_to_string(scenario_path("paper.toml")).unwrap()
}

#[test]
fn paper_scenario_matches_section_iv() {
    let s = Scenario::from_file(scenario_path("paper.toml")).unwrap();
    assert_eq!(s.n_robots(), 4);
    // Twice the paper's 30 s, for the convergence rule's hold of 600 steps.
    assert_eq!((s.steps, s.experiment.convergence_hold), (1200, 600));
    assert_eq!(s.sampling_period.get(), 0.05);
    let (v, w) = s.reference.velocities();
    assert!((v - 4.0 * std::f64::consts::PI / 25.0).abs() < 1e-15);
    assert!((w - 2.0 * std::f64::consts::PI / 25.0).abs() < 1e-15);
    assert_eq!(s.fleet.edges.len(), 3);
    // f_d1 = 0.2 for k > 50; f_d3 = 0.25 sin(pi k / 75) for k > 75.
    let r = &s.robots;
    assert_eq!(r[0].disturbance.at(50), 0.0);
    assert_eq!(r[0].disturbance.at(51), 0.2);
    assert_eq!(r[2].disturbance.at(75), 0.0);
    let k = 100.0;
    assert!(
        (r[2].disturbance.at(100) - 0.25 * (std::f64::consts::PI * k / 75.0).sin()).abs() < 1e-15
    );
    assert!(matches!(r[3].disturbance, Disturbance::Cosine { .. }));
    assert_eq!(r[0].start_offset.map(|x| x.get()), [0.30, -0.25, -0.25]);
}

fn expect_invalid(text: &str, field: &str) -> String {
    match Scenario::from_toml_str(text, "bad.toml") {
        Err(e @ ConfigError::Invalid { .. }) => {
            assert!(e.fields().contains(&field), "{e}");
            let msg = e.to_string();
            assert!(msg.starts_with("bad.toml:"), "{msg}");
            msg
        }
        Err(e) => panic!("expected a validation error naming {field}, got: {e}"),
        Ok(_) => panic!("expected a validation error naming {field}"),
    }
}

#[test]
fn out_of_range_fields_are_named_with_their_range() {
    let msg = expect_invalid(&paper_text().replace("h = 0.99", "h = 1.5"), "design.h");
    assert!(msg.contains("(0, 1)"), "{msg}");
    expect_invalid(
        &paper_text().replace("horizon = 8", "horizon = 0"),
        "design.horizon",
    );
    expect_invalid(
        &paper_text().replace(
            "pinning = 1.0\nvmr_start = [1.0, 3.0",
            "pinning = -1.0\nvmr_start = [1.0, 3.0",
        ),
        "robots[1].pinning",
    );
    expect_invalid(
        &paper_text().replace("{ i = 3, j = 4,", "{ i = 3, j = 9,"),
        "fleet.edges[2].j",
    );
    expect_invalid(
        &paper_text().replace(
            "vmr_start = [3.0, 1.0, \"pi/2\"]",
            "vmr_start = [3.0, 1.5, \"pi/2\"]",
        ),
        "robots[3].vmr_start",
    );
    let text = paper_text();
    let bad = text.replace(
        "u_e_min = [\"4*pi/25 - 0.7\", -0.4743]",
        "u_e_min = [0.1, -0.4743]",
    );
    assert_ne!(bad, text, "the paper scenario's u_e_min line changed");
    expect_invalid(&bad, "limits.u_e_min[0]");
}

#[test]
fn a_disconnected_unpinned_robot_is_refused() {
    let text = paper_text()
        .replace("    { i = 3, j = 4, theta_r = \"pi/4\" },\n", "")
        .replace(
            "pinning = 1.0\nvmr_start = [3.0",
            "pinning = 0.0\nvmr_start = [3.0",
        );
    expect_invalid(&text, "robots[].pinning");
}

#[test]
fn unknown_or_mistyped_fields_are_named() {
    let e = Scenario::from_toml_str(
        &paper_text().replace("kappa = 0.01", "kapa = 0.01"),
        "bad.toml",
    )
    .unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, ConfigError::Parse { .. }));
    assert!(
        msg.starts_with("bad.toml:") && msg.contains("kapa"),
        "{msg}"
    );

    let e = Scenario::from_toml_str(
        &paper_text().replace("w = \"2*pi/25\"", "w = \"2*pie/25\""),
        "bad.toml",
    )
    .unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("pie") && msg.contains("w"), "{msg}");

    let e = Scenario::from_toml_str(
        &paper_text().replace("steps = 1200", "steps = \"many\""),
        "bad.toml",
    )
    .unwrap_err();
    assert!(e.to_string().contains("steps"), "{e}");

    // A convergence hold shorter than a disturbance's period (robot 4's cosine: 200 steps).
    let e = Scenario::from_toml_str(
        &paper_text().replace("convergence_hold = 600", "convergence_hold = 150"),
        "bad.toml",
    )
    .unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("experiment.convergence_hold")
            && msg.contains("robot 4")
            && msg.contains("200"),
        "{msg}"
    );
    assert!(
        !msg.contains("robot 3"),
        "robot 3's period is 150 steps: {msg}"
    );
}

#[test]
fn a_missing_file_is_named() {
    let e = Scenario::from_file("/nonexistent/scenario.toml").unwrap_err();
    assert!(e.to_string().contains("/nonexistent/scenario.toml"), "{e}");
}

#[test]
fn a_setting_changes_one_field_and_is_validated() {
    let s = Scenario::from_file(scenario_path("paper.toml")).unwrap();
    let t = s
        .with_setting("online.eso_bandwidth", "10", "--set")
        .unwrap();
    assert_eq!(t.online.eso_bandwidth.get(), 10.0);
    // A table that holds its defaults (and so is not serialised) can be set.
    let t = s.with_setting("safety.filter", "false", "--set").unwrap();
    assert!(!t.safety.filter && s.safety.filter);
    assert_eq!(t.digest(), s.digest(), "the design does not depend on it");
    let t = s
        .with_setting(
            "design.corrections.terminal_set_f_hat_margin",
            "0.1",
            "--set",
        )
        .unwrap();
    assert_eq!(t.design.corrections.terminal_set_f_hat_margin.get(), 0.1);
    let t = s
        .with_setting("robots.2.start_offset.0", "pi/10", "--set")
        .unwrap();
    assert!((t.robots[2].start_offset[0].get() - std::f64::consts::PI / 10.0).abs() < 1e-15);
    assert_eq!(s.with_setting("steps", "300", "--set").unwrap().steps, 300);
    // Unknown fields, indices and out-of-range values are named.
    let e = s
        .with_setting("online.eso_bandwith", "10", "--set")
        .unwrap_err();
    assert!(e.to_string().contains("online.eso_bandwith"), "{e}");
    let e = s
        .with_setting("robots.9.pinning", "1", "--set")
        .unwrap_err();
    assert!(e.to_string().contains("robots.9"), "{e}");
    let e = s
        .with_setting("online.eso_bandwidth", "1000", "--set")
        .unwrap_err();
    assert!(e.fields().contains(&"online.eso_bandwidth"), "{e}");
    let e = s.with_setting("online", "1", "--set").unwrap_err();
    assert!(e.to_string().contains("table"), "{e}");
}

#[test]
fn a_formation_whose_bodies_do_not_fit_is_refused_naming_the_robots_and_the_distance() {
    // Discs of 0.8 m around VMRs 1.531 m apart (the paper's neighbours on its 2 m circle).
    let msg = expect_invalid(
        &format!("{}\n[robot_body]\nradius = 0.8\n", paper_text()),
        "robots[1].vmr_start",
    );
    assert!(
        msg.contains("robots 1 and 2 are 1.531 m apart in the formation"),
        "{msg}"
    );
    // The starts overlap too, and are named as such.
    assert!(msg.contains("start") && msg.contains("overlap by"), "{msg}");
    // The paper's bodies fit with the default margin.
    let s = Scenario::from_toml_str(&paper_text(), "paper.toml").unwrap();
    assert_eq!(
        (s.robot_body.radius.get(), s.safety.filter),
        (interfaces::config::TURTLEBOT2_RADIUS, true)
    );
}

#[test]
fn the_safety_filter_must_see_far_enough_and_leave_the_formation_alone() {
    let msg = expect_invalid(
        &format!("{}\n[safety]\nsensing_radius = 0.3\n", paper_text()),
        "safety.sensing_radius",
    );
    assert!(msg.contains("can still bind"), "{msg}");
    // Bodies of 0.68 m fit the formation (0.171 m apart, margin 0.05) but the filter would
    // hold neighbours apart on the reference itself; without the filter that is accepted.
    let big = paper_text()
        .replace(
            "start_offset = [0.30, -0.25, -0.25]",
            "start_offset = [0.0, 0.0, 0.0]",
        )
        .replace(
            "start_offset = [-0.25, -0.30, 0.20]",
            "start_offset = [0.0, 0.0, 0.0]",
        )
        .replace(
            "start_offset = [0.25, 0.30, -0.20]",
            "start_offset = [0.0, 0.0, 0.0]",
        )
        .replace(
            "start_offset = [-0.30, 0.25, 0.30]",
            "start_offset = [0.0, 0.0, 0.0]",
        );
    let text = format!("{big}\n[robot_body]\nradius = 0.68\n\n[safety]\nsensing_radius = 3.0\n");
    let msg = expect_invalid(&text, "robots[1].vmr_start");
    assert!(msg.contains("the safety filter would act"), "{msg}");
    let off = text.replace("[safety]\n", "[safety]\nfilter = false\n");
    Scenario::from_toml_str(&off, "off.toml").unwrap();
}
