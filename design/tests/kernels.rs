//! The design under several OpenBLAS kernels: Debian's OpenBLAS picks its kernels by CPU, so a
//! design made on another machine runs through other code. Each kernel is forced with
//! OPENBLAS_CORETYPE in a child process; verdicts, certificates and matrices must agree.

use controller::linalg::{inv, max_abs, sqrt_psd};
use design::evidence::distance_tolerance;
use design::sdp::SdpStatus;
use design::H_TOLERANCE;
use faer::Mat;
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
    let o = Command::new(env!("CARGO_BIN_EXE_design"))
        .args(["--quiet", "--out"])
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

fn matrix(v: &Value) -> Mat<f64> {
    let rows: Vec<Vec<f64>> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            r.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect()
        })
        .collect();
    Mat::from_fn(rows.len(), rows[0].len(), |i, j| rows[i][j])
}

/// |B^-1/2 (A - B) B^-1/2|_F: the distance of two positive definite matrices in the coordinates
/// balanced at B, where the solver's tolerances apply.
fn balanced_distance(a: &Mat<f64>, b: &Mat<f64>) -> f64 {
    let r = inv(&sqrt_psd(b));
    (&(&r * &(a - b)) * &r).norm_l2()
}

fn status(d: &Value, problem: &str) -> SdpStatus {
    let run = &d["selected"][problem]["runs"][0];
    assert_eq!(run["converged"], true, "{problem}: {run}");
    serde_json::from_value(run["status"].clone()).unwrap()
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
        // W3 and W4 are log-det optima: each answer lies within distance_tolerance of the
        // optimum in balanced coordinates, so two answers within the sum.
        for (keys, problem) in [
            (["W3", "P3"], "terminal_set_16"),
            (["W4", "P4"], "terminal_penalty_18"),
        ] {
            let tol =
                distance_tolerance(status(d, problem)) + distance_tolerance(status(base, problem));
            for key in keys {
                let dist = balanced_distance(&matrix(&d[key]), &matrix(&base[key]));
                line += &format!(" {key} {dist:.1e}");
                assert!(dist <= tol, "{kernel}: {key} moves by {dist:e} (> {tol:e})");
            }
        }
        // P1 is the optimum of (13), a log-det problem too; H = P1^-1 W is only partly
        // determined by it (W is not in the objective), and has a measured tolerance.
        let tol =
            distance_tolerance(status(d, "die_13")) + distance_tolerance(status(base, "die_13"));
        let p1 = balanced_distance(&matrix(&d["P1"]), &matrix(&base["P1"]));
        line += &format!(" P1 {p1:.1e}");
        assert!(p1 <= tol, "{kernel}: P1 moves by {p1:e} (> {tol:e})");
        let (h, hb) = (matrix(&d["H"]), matrix(&base["H"]));
        let dh = max_abs(&(&h - &hb)) / max_abs(&hb);
        line += &format!(" H {dh:.1e}");
        assert!(dh <= H_TOLERANCE, "{kernel}: H moves by {dh:e}");
        // What H is for: the DIE's error dynamics.
        for (c, b) in d["certificates"]
            .as_array()
            .unwrap()
            .iter()
            .zip(base["certificates"].as_array().unwrap())
        {
            assert_eq!(c["name"], b["name"]);
            if c["name"]
                .as_str()
                .unwrap()
                .starts_with("die_spectral_radius")
            {
                let (v, w) = (c["value"].as_f64().unwrap(), b["value"].as_f64().unwrap());
                line += &format!(" rho {:.1e}", (v - w).abs());
            }
        }
        eprintln!("{line}");
    }
}
