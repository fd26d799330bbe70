//! The `design` command: exit codes, report and design.json.

use std::path::PathBuf;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_design"))
}

fn scenario() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper.toml")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("adrfc-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn design_writes_the_documented_keys() {
    let out = tmp("ok");
    let o = bin()
        .args([scenario().to_str().unwrap(), "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(stdout.contains("All certificates pass."), "{stdout}");
    assert!(
        stdout.contains("Unbounded") && stdout.contains("Infeasible"),
        "{stdout}"
    );
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("design.json")).unwrap()).unwrap();
    for key in [
        "K",
        "H",
        "W3",
        "P3",
        "P4",
        "eigenvalues_M",
        "cm1",
        "as_printed",
        "corrections",
        "certificates",
    ] {
        assert!(json.get(key).is_some(), "design.json lacks {key}");
    }
    assert_eq!(json["K"].as_array().unwrap().len(), 2);
    assert_eq!(json["K"][0].as_array().unwrap().len(), 3);
    assert_eq!(json["H"].as_array().unwrap().len(), 3);
    for key in ["P3", "P4", "level"] {
        assert!(json["cm1"].get(key).is_some(), "cm1 lacks {key}");
    }
    assert_eq!(
        json["as_printed"]["terminal_set_16"]["verdict"],
        "unbounded"
    );
    assert_eq!(
        json["as_printed"]["terminal_penalty_18"]["verdict"],
        "infeasible"
    );
    for c in json["certificates"].as_array().unwrap() {
        for key in ["name", "value", "bound", "passed"] {
            assert!(c.get(key).is_some(), "certificate lacks {key}: {c}");
        }
        assert_eq!(c["passed"], true, "{c}");
    }
}

#[test]
fn a_bad_scenario_exits_2_and_names_the_field() {
    let dir = tmp("bad");
    let text = std::fs::read_to_string(scenario())
        .unwrap()
        .replace("h = 0.99", "h = 1.2");
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, text).unwrap();
    let o = bin()
        .args([bad.to_str().unwrap(), "--out", dir.to_str().unwrap()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("bad.toml") && stderr.contains("design.h"),
        "{stderr}"
    );
    assert!(!dir.join("design.json").exists());

    let o = bin().args(["/nonexistent.toml"]).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
}
