//! The studies of `fleet sweep`: Monte Carlo draws give the same results on one thread and two,
//! and the sensitivity grid redesigns where a parameter enters the design and runs every point.

use interfaces::config::{Method, Scenario};
use lab::study::{self, Axis, Ranges};
use std::process::Command;

fn scenario() -> Scenario {
    Scenario::from_file(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/paper.toml"
    ))
    .unwrap()
    // Short runs: the hold must still cover robot 4's disturbance period (200 steps).
    .with_setting("experiment.convergence_hold", "200", "test")
    .unwrap()
}

#[test]
fn monte_carlo_is_the_same_on_one_thread_and_two() {
    let s = scenario();
    let d = study::design_of(&s).unwrap();
    let methods = [Method::Adrfc, Method::Cm4];
    let ranges = Ranges::default();
    let run = |threads| {
        study::monte_carlo(
            &s,
            &d,
            &methods,
            3,
            11,
            &ranges,
            400,
            threads,
            (Method::Adrfc, Method::Cm4),
            |_, _, _| {},
        )
        .unwrap()
    };
    let (one, two) = (run(1), run(2));
    assert_eq!(
        serde_json::to_string(&one).unwrap(),
        serde_json::to_string(&two).unwrap()
    );
    assert_eq!(one.draws.len(), 3);
    for d in &one.draws {
        assert_eq!(d.runs.len(), 2);
        for o in &d.start_offsets {
            assert!(o[0].abs() <= 0.4 && o[1].abs() <= 0.4 && o[2].abs() <= 0.4);
        }
    }
    assert_ne!(one.draws[0].start_offsets, one.draws[1].start_offsets);
    for st in &one.stats {
        assert!((0.0..=1.0).contains(&st.converged));
    }
    let table = study::monte_carlo_table(&one);
    assert!(table.contains("ADRFC minus CM4"), "{table}");
    assert!(!table.contains("NaN"), "{table}");
    assert!(study::monte_carlo_figure(&one).starts_with("<svg"));
}

#[test]
fn the_sensitivity_grid_runs_every_point_and_each_parameter_acts_where_it_should() {
    let s = scenario();
    let axes = [
        Axis::parse("design.corrections.terminal_set_f_hat_margin=0,0.3").unwrap(),
        Axis::parse("online.eso_bandwidth=2,10").unwrap(),
    ];
    let r =
        study::sensitivity(&s, &axes, &[Method::Cm4, Method::Cm5], 400, 2, |_, _, _| {}).unwrap();
    assert_eq!(r.cases.len(), 4);
    assert!(r
        .cases
        .iter()
        .all(|c| c.design_error.is_none() && c.runs.len() == 2));
    let peak = |case: usize, m: usize| r.cases[case].runs[m].transient_peak;
    // Cases: (0, 2), (0, 10), (0.3, 2), (0.3, 10). The ESO bandwidth does not touch CM4 (DIE)...
    assert_eq!(peak(0, 0), peak(1, 0));
    assert_eq!(peak(2, 0), peak(3, 0));
    // ... but moves CM5 (ESO); the margin moves CM4 through its design.
    assert_ne!(peak(0, 1), peak(1, 1));
    assert_ne!(peak(0, 0), peak(2, 0));
    let table = study::sensitivity_table(&r);
    assert!(
        table.contains("terminal_set_f_hat_margin=0.3, eso_bandwidth=10"),
        "{table}"
    );
    assert!(!table.contains("NaN"), "{table}");
    assert_eq!(study::sensitivity_figures(&r).len(), study::METRICS.len());
}

#[test]
fn fleet_sweep_refuses_bad_input_by_name() {
    let file = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/paper.toml");
    let run = |args: &[&str]| {
        let o = Command::new(env!("CARGO_BIN_EXE_fleet"))
            .arg("sweep")
            .arg(file)
            .args(args)
            .args([
                "--out",
                std::env::temp_dir()
                    .join("adrfc-sweep-bad")
                    .to_str()
                    .unwrap(),
            ])
            .output()
            .unwrap();
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    let (code, err) = run(&["--set", "online.eso_bandwith=2,5"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("online.eso_bandwith"), "{err}");
    let (code, err) = run(&[]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--monte-carlo"), "{err}");
    let (code, err) = run(&["--monte-carlo", "5", "--pair", "ADRFC"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--pair"), "{err}");
}
