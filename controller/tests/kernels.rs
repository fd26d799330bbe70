//! The design under several OpenBLAS kernels: Debian's OpenBLAS picks its kernels by CPU, so a
//! design made on another machine runs through other code. Each kernel is forced with
//! OPENBLAS_CORETYPE in a child process; verdicts, certificates and matrices must agree.

use controller::design::evidence::GAP_TOL;
use controller::design::H_TOLERANCE;
use serde_json::Value;
use std::path::PathBuf;
use std::process::Command;

/// The kernels compared, with the CPU flags each needs (as /proc/cpuinfo names them: SSE3 is
/// "pni") (forcing a kernel the CPU cannot run
/// would stop the child with an illegal instruction).
const KERNELS: [(&str, &[&str]); 4] = [
    ("Prescott", &["pni"]),
    ("Haswell", &["avx2", "fma"]),
    ("SkylakeX", &["avx512f", "avx512dq", "avx512bw", "avx512vl"]),
    ("Zen", &["avx2", "fma"]),
];

fn cpu_flags() -> Vec<String> {
    std::fs::read_to_string("/proc/cpuinfo")
        .unwrap_or_default()
        .lines()
        .find(|l| l.starts_with("flags"))
        .map(|l| l.split_whitespace().skip(2).map(str::to_owned).collect())
        .unwrap_or_default()
}

fn design_with(kernel: &str) -> Value {
    let out = std::env::temp_dir().join(format!("adrfc-kernels-{}-{kernel}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let scenario = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper.toml");
    let o = Command::new(env!("CARGO_BIN_EXE_controller"))
        .args(["design", "--quiet", "--out"])
        .arg(&out)
        .arg(&scenario)
        .env("OPENBLAS_CORETYPE", kernel)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "{kernel}: {}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let json: Value =
        serde_json::from_slice(&std::fs::read(out.join("design.json")).unwrap()).unwrap();
    let _ = std::fs::remove_dir_all(&out);
    json
}

fn matrix(v: &Value, key: &str) -> Vec<f64> {
    v[key]
        .as_array()
        .unwrap_or_else(|| panic!("no {key}"))
        .iter()
        .flat_map(|r| r.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()))
        .collect()
}

/// max |a - b| / max |b|
fn spread(a: &[f64], b: &[f64]) -> f64 {
    let d = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    d / b.iter().map(|y| y.abs()).fold(0.0, f64::max)
}

#[test]
fn every_kernel_gives_the_same_design() {
    let flags = cpu_flags();
    let mut designs = Vec::new();
    for (kernel, needs) in KERNELS {
        if let Some(missing) = needs.iter().find(|f| !flags.iter().any(|g| g == *f)) {
            eprintln!("{kernel}: not run, this CPU lacks {missing}");
            continue;
        }
        let d = design_with(kernel);
        // OpenBLAS really ran that kernel.
        let core = d["openblas_core"].as_str().unwrap().to_lowercase();
        assert_eq!(core, kernel.to_lowercase(), "OPENBLAS_CORETYPE={kernel}");
        designs.push((kernel, d));
    }
    // Prescott runs on every x86-64 CPU with SSE3; any CPU of the last decade adds Haswell.
    assert!(
        designs.len() >= 2,
        "only {} kernel(s) could run",
        designs.len()
    );
    // The balanced-coordinates distance a log-det answer may have from the optimum (see
    // corrected_18_reaches_its_closed_form), doubled: two answers, each that close.
    let log_det_tolerance = 4.0 * (2.0 * GAP_TOL).sqrt();
    let (base_kernel, base) = &designs[0];
    for (kernel, d) in &designs {
        assert_eq!(d["all_certificates_passed"], true, "{kernel}");
        for c in d["certificates"].as_array().unwrap() {
            assert_eq!(c["passed"], true, "{kernel}: {c}");
        }
        for (problem, expected) in [
            ("die_13", "bounded"),
            ("terminal_set_16", "unbounded"),
            ("terminal_set_16_with_input_lmis", "infeasible"),
            ("terminal_penalty_18", "infeasible"),
        ] {
            let b = &d["as_printed"][problem];
            assert_eq!(
                b["verdict"], expected,
                "{kernel} {problem}: {}",
                b["evidence"]
            );
        }
        let mut line = format!("{kernel} against {base_kernel}:");
        for (key, tolerance) in [
            ("H", H_TOLERANCE),
            ("P1", log_det_tolerance),
            ("W3", log_det_tolerance),
            ("P3", log_det_tolerance),
            ("W4", log_det_tolerance),
            ("P4", log_det_tolerance),
        ] {
            let s = spread(&matrix(d, key), &matrix(base, key));
            line += &format!(" {key} {s:.1e}");
            assert!(
                s <= tolerance,
                "{kernel}: {key} moves by {s:e} (> {tolerance:e})"
            );
        }
        // What H is for: the DIE's error dynamics, the same on every kernel.
        for (c, b) in d["certificates"]
            .as_array()
            .unwrap()
            .iter()
            .zip(base["certificates"].as_array().unwrap())
        {
            assert_eq!(c["name"], b["name"]);
            let (v, w) = (c["value"].as_f64().unwrap(), b["value"].as_f64().unwrap());
            if c["name"]
                .as_str()
                .unwrap()
                .starts_with("die_spectral_radius")
            {
                line += &format!(" rho {:.1e}", (v - w).abs());
                assert!(
                    (v - w).abs() <= 1e-3,
                    "{kernel}: {} {v} against {w}",
                    c["name"]
                );
            }
        }
        let h = matrix(d, "H");
        let hb = matrix(base, "H");
        let worst = (0..9)
            .max_by(|&i, &j| (h[i] - hb[i]).abs().total_cmp(&(h[j] - hb[j]).abs()))
            .unwrap();
        line += &format!(
            " (H: largest change in H{}{})",
            worst / 3 + 1,
            worst % 3 + 1
        );
        eprintln!("{line}");
    }
}
