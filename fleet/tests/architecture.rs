//! ARCHITECTURE.md's block of dependencies is the workspace's: every crate with exactly the
//! workspace crates its Cargo.toml depends on (normal dependencies), as `cargo metadata` says,
//! and no arrow points up its table of layers.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap()
}

/// The drawn block: `crate -> a, b, c` per line between the ```text fence after the heading.
fn drawn() -> BTreeMap<String, BTreeSet<String>> {
    let text = std::fs::read_to_string(root().join("ARCHITECTURE.md")).unwrap();
    let start = text
        .find("## The crates and what each may not depend on")
        .expect("ARCHITECTURE.md has the crates' section");
    let block = &text[start..];
    let open = block.find("```text\n").unwrap() + "```text\n".len();
    let close = open + block[open..].find("```").unwrap();
    block[open..close]
        .lines()
        .map(|l| {
            let (name, deps) = l.split_once("->").expect("`crate -> deps`");
            let deps = deps
                .split(',')
                .map(str::trim)
                .filter(|d| !d.is_empty())
                .map(str::to_owned)
                .collect();
            (name.trim().to_owned(), deps)
        })
        .collect()
}

/// The workspace's crates and their normal dependencies on each other.
fn actual() -> BTreeMap<String, BTreeSet<String>> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = std::process::Command::new(cargo)
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .current_dir(root())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let m: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let packages = m["packages"].as_array().unwrap();
    let names: BTreeSet<String> = packages
        .iter()
        .map(|p| p["name"].as_str().unwrap().to_owned())
        .collect();
    packages
        .iter()
        .map(|p| {
            let deps = p["dependencies"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|d| d["kind"].is_null())
                .map(|d| d["name"].as_str().unwrap().to_owned())
                .filter(|d| names.contains(d))
                .collect();
            (p["name"].as_str().unwrap().to_owned(), deps)
        })
        .filter(|(n, _)| n != "e2e-tests")
        .collect()
}

#[test]
fn the_drawn_dependencies_are_the_workspaces() {
    assert_eq!(drawn(), actual());
}

#[test]
fn no_arrow_points_up() {
    // The order of the block, top to bottom, is a topological order: a crate depends only on
    // crates drawn below it.
    let text = std::fs::read_to_string(root().join("ARCHITECTURE.md")).unwrap();
    let d = drawn();
    let order: Vec<&str> = text
        .lines()
        .filter_map(|l| l.split_once("->").map(|(n, _)| n.trim()))
        .filter(|n| d.contains_key(*n))
        .collect();
    for (i, name) in order.iter().enumerate() {
        for dep in &d[*name] {
            let j = order.iter().position(|n| n == dep).unwrap();
            assert!(j > i, "{name} -> {dep} points up the drawing");
        }
    }
}

#[test]
fn the_safety_tool_and_the_robot_build_link_no_design_blas_or_viewer() {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let tree = |features: &[&str]| {
        let out = std::process::Command::new(&cargo)
            .args([
                "tree",
                "-p",
                "fleet",
                "--no-default-features",
                "-e",
                "normal",
                "--offline",
            ])
            .args(features)
            .args(["--prefix", "none", "--format", "{p} {f}"])
            .current_dir(root())
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8(out.stdout).unwrap()
    };
    let ops = tree(&[]);
    for banned in [
        "clarabel",
        "openblas",
        "rerun",
        "design ",
        "lab ",
        "recorder ",
    ] {
        assert!(
            !ops.lines().any(|l| l.starts_with(banned)),
            "`fleet estop`'s build has {banned}:\n{ops}"
        );
    }
    let robot = tree(&["--features", "live"]);
    assert!(robot.lines().any(|l| l.starts_with("controller ")));
    for banned in [
        "openblas",
        "rerun",
        "design ",
        "lab ",
        "recorder ",
        "blas-src",
        "lapack-src",
    ] {
        assert!(
            !robot.lines().any(|l| l.starts_with(banned)),
            "the robot build has {banned}:\n{robot}"
        );
    }
    let clarabel = robot
        .lines()
        .find(|l| l.starts_with("clarabel "))
        .expect("the controller's SOCP solver");
    assert!(!clarabel.contains("sdp"), "{clarabel}");
}
