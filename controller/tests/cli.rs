//! `controller run` refuses what it must not run, with errors that name the problem.

use std::path::PathBuf;
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("adrfc-controller-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A design.json as `design` writes it, reduced to what `controller run` checks first.
fn design_of(digest: &str, name: &str) -> String {
    format!(
        r#"{{"scenario": "{name}", "scenario_digest": "{digest}", "all_certificates_passed": true, "certificates": []}}"#
    )
}

fn run(args: &[&str]) -> (Option<i32>, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_controller"))
        .args(args)
        .output()
        .unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn a_design_of_another_scenario_is_refused_naming_both() {
    let dir = tmp("other");
    let design = dir.join("design.json");
    std::fs::write(&design, design_of("0123456789abcdef", "elsewhere")).unwrap();
    let scenario = root().join("scenarios/paper.toml");
    let (code, err) = run(&[
        "run",
        "--robot",
        "1",
        "--scenario",
        scenario.to_str().unwrap(),
        "--design",
        design.to_str().unwrap(),
    ]);
    assert_eq!(code, Some(2), "{err}");
    let digest = interfaces::config::Scenario::from_file(&scenario)
        .unwrap()
        .digest();
    for part in [
        "`elsewhere`",
        "0123456789abcdef",
        "`paper`",
        digest.as_str(),
    ] {
        assert!(err.contains(part), "`{part}` missing from: {err}");
    }
}

#[test]
fn an_unknown_robot_and_an_uncertified_design_are_refused() {
    let scenario = root().join("scenarios/paper.toml");
    let s = interfaces::config::Scenario::from_file(&scenario).unwrap();
    let dir = tmp("robot");
    let design = dir.join("design.json");
    std::fs::write(&design, design_of(&s.digest(), "paper")).unwrap();
    let (code, err) = run(&[
        "run",
        "--robot",
        "9",
        "--scenario",
        scenario.to_str().unwrap(),
        "--design",
        design.to_str().unwrap(),
    ]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("--robot 9") && err.contains("1, 2, 3, 4"),
        "{err}"
    );
    // The right scenario, but a certificate failed.
    let text = format!(
        r#"{{"scenario": "paper", "scenario_digest": "{}", "all_certificates_passed": false, "certificates": [{{"name": "decrease_17", "passed": false}}]}}"#,
        s.digest()
    );
    std::fs::write(&design, text).unwrap();
    let (code, err) = run(&[
        "run",
        "--robot",
        "1",
        "--scenario",
        scenario.to_str().unwrap(),
        "--design",
        design.to_str().unwrap(),
    ]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("not certified") && err.contains("decrease_17"),
        "{err}"
    );
}
