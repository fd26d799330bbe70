//! The `fleet experiment` command: results.json's shape, the figures, and bad input.

use std::path::PathBuf;
use std::process::Command;

fn scenario() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper.toml")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("adrfc-fleet-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn experiment_writes_results_and_figures() {
    let out = tmp("ok");
    let o = Command::new(env!("CARGO_BIN_EXE_fleet"))
        .args([
            "experiment",
            scenario().to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .args(["--methods", "ADRFC,CM2", "--steps", "80", "--quiet"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        stdout.contains("ADRFC") && stdout.contains("CM2"),
        "{stdout}"
    );
    let r: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("results.json")).unwrap()).unwrap();
    for m in ["ADRFC", "CM2"] {
        let metrics = &r["methods"][m]["metrics"];
        for key in [
            "convergence_step",
            "transient_peak",
            "steady_state_peak",
            "rms_position_error",
            "rms_heading_error",
            "max_disturbance_error",
            "mean_step_ms",
            "max_step_ms",
            "mean_nash_rounds",
            "fallbacks",
        ] {
            assert!(metrics.get(key).is_some(), "{m} lacks metric {key}");
        }
        let series = &r["methods"][m]["series"];
        assert_eq!(series["E_f"].as_array().unwrap().len(), 80);
        let robots = series["robots"].as_array().unwrap();
        assert_eq!(robots.len(), 4);
        for key in [
            "x",
            "y",
            "theta",
            "x_ref",
            "y_ref",
            "theta_ref",
            "v",
            "w",
            "u_e1",
            "u_e2",
            "f_d",
            "f_hat",
            "solver_status",
            "step_ms",
        ] {
            assert_eq!(
                robots[0][key].as_array().map(|a| a.len()),
                Some(80),
                "robot series {key}"
            );
        }
    }
    for f in [
        "fig4_trajectories.svg",
        "fig5_heading_error.svg",
        "fig6_disturbance.svg",
        "fig7_velocities.svg",
        "fig8_formation_error.svg",
        "fig9_estimation_error.svg",
        "fig10_theta_a1.svg",
        "fig11_iteration_time.svg",
    ] {
        let text = std::fs::read_to_string(out.join(f)).unwrap();
        assert!(text.starts_with("<svg") && text.contains("<path"), "{f}");
    }
}

#[test]
fn unknown_methods_and_bad_files_exit_2() {
    let o = Command::new(env!("CARGO_BIN_EXE_fleet"))
        .args([
            "experiment",
            scenario().to_str().unwrap(),
            "--methods",
            "ADRFC,CM9",
            "--quiet",
        ])
        .args(["--out", tmp("bad").to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("CM9"));
    let o = Command::new(env!("CARGO_BIN_EXE_fleet"))
        .args(["experiment", "/nonexistent.toml", "--quiet"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
}

/// `fleet ... | head`: a reader that has gone ends the output quietly, with success, instead of
/// a panic on the broken pipe.
#[test]
fn a_closed_standard_output_ends_the_output_quietly() {
    let (reader, writer) = std::io::pipe().unwrap();
    // Closed before the program starts: its first write meets a broken pipe.
    drop(reader);
    let o = Command::new(env!("CARGO_BIN_EXE_fleet"))
        .args(["scenario", "circle", "--robots", "4"])
        .stdout(writer)
        .stderr(std::process::Stdio::piped())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{:?}: {stderr}", o.status);
    assert!(!stderr.contains("panicked"), "{stderr}");
}

/// Methods are typed: an unknown one is refused by the parser, which lists the known ones, and
/// case does not matter.
#[test]
fn methods_are_a_closed_list() {
    let o = Command::new(env!("CARGO_BIN_EXE_fleet"))
        .args(["anatomy", scenario().to_str().unwrap(), "--method", "CM7"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("CM7") && err.contains("ADRFC") && err.contains("CM6"),
        "{err}"
    );
}

/// `--log-format json` writes each diagnostic as one JSON object per line.
#[test]
fn diagnostics_can_be_json_lines() {
    let o = Command::new(env!("CARGO_BIN_EXE_fleet"))
        .args(["--log-format", "json", "report", "/nonexistent/run.mcap"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    let line = err.lines().next().expect("an error line");
    let v: serde_json::Value = serde_json::from_str(line).unwrap_or_else(|e| panic!("{e}: {err}"));
    assert_eq!(v["level"], "ERROR", "{v}");
    assert_eq!(v["component"], "fleet report", "{v}");
    assert!(
        v["message"]
            .as_str()
            .unwrap()
            .contains("/nonexistent/run.mcap"),
        "{v}"
    );
}
