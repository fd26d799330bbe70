//! Process tests: `robot-bridge sim-kobuki` on a pseudo-terminal and `robot-bridge drive`
//! against it, as separate processes talking over the device link.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_robot-bridge"))
}

fn link(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("adrfc-kobuki-{}-{name}", std::process::id()))
}

/// A child process that is killed and reaped when dropped.
struct Sim(Child);

impl Drop for Sim {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn start_sim(link: &Path, extra: &[&str]) -> Sim {
    let child = bin()
        .args(["sim-kobuki", "--link", link.to_str().unwrap()])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while !link.exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "sim-kobuki did not create {}",
            link.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    Sim(child)
}

fn last_odometry(stdout: &[u8]) -> serde_json::Value {
    let text = String::from_utf8_lossy(stdout);
    let line = text
        .lines()
        .rev()
        .find(|l| l.contains("\"x\""))
        .expect("no odometry printed");
    serde_json::from_str(line).unwrap()
}

/// Runs `robot-bridge drive` against a link and waits for it.
fn drive(link: &Path, v: &str, w: &str, secs: &str) -> std::process::Output {
    bin()
        .args(["drive", "--port", link.to_str().unwrap()])
        .args(["--v", v, "--w", w, "--for", secs])
        .output()
        .unwrap()
}

#[test]
fn driving_straight_moves_the_odometry_by_v_times_t() {
    let l = link("straight");
    let _sim = start_sim(&l, &[]);
    let o = drive(&l, "0.2", "0", "2");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.lines()
            .next()
            .unwrap()
            .contains("\"firmware\":\"1.2.0\""),
        "{text}"
    );
    let x = last_odometry(&o.stdout)["x"].as_f64().unwrap();
    assert!((x - 0.4).abs() <= 0.02 * 0.4, "x = {x}");
}

#[test]
fn a_pure_rotation_turns_w_times_t() {
    let l = link("rotate");
    let _sim = start_sim(&l, &[]);
    let o = drive(&l, "0", "1.0", "2");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let last = last_odometry(&o.stdout);
    let theta = last["theta"].as_f64().unwrap();
    assert!((theta - 2.0).abs() <= 0.02 * 2.0, "theta = {theta}");
    assert!(last["x"].as_f64().unwrap().abs() < 1e-3);
}

#[test]
fn a_refused_firmware_fails_drive() {
    let l = link("fw2");
    let _sim = start_sim(&l, &["--firmware", "2.0.0"]);
    let o = drive(&l, "0.2", "0", "1");
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("2.0.0"));
}

#[test]
fn killing_the_host_leaves_the_base_stopped_after_the_firmware_timeout() {
    let l = link("kill");
    let mut sim = start_sim(&l, &["--cmd-timeout", "0.3", "--status-every", "0.05"]);
    let mut host = Sim(bin()
        .args([
            "drive",
            "--port",
            l.to_str().unwrap(),
            "--v",
            "0.3",
            "--for",
            "30",
        ])
        .stdout(Stdio::null())
        .spawn()
        .unwrap());
    let lines = BufReader::new(sim.0.stdout.take().unwrap()).lines();
    let mut killed_at = None;
    let mut moving_seen = false;
    let t0 = Instant::now();
    for line in lines {
        let s: serde_json::Value = serde_json::from_str(&line.unwrap()).unwrap();
        let (t, v) = (s["t"].as_f64().unwrap(), s["v"].as_f64().unwrap());
        if v > 0.0 && killed_at.is_none() {
            moving_seen = true;
            if t > 1.0 {
                host.0.kill().unwrap();
                host.0.wait().unwrap();
                killed_at = Some(t);
            }
        }
        if let Some(k) = killed_at {
            if t > k + 0.3 + 0.2 {
                assert_eq!(v, 0.0, "still moving {} s after the host died", t - k);
                assert_eq!(s["timed_out"], true);
                break;
            }
        }
        assert!(t0.elapsed() < Duration::from_secs(20), "no conclusion");
    }
    assert!(moving_seen && killed_at.is_some());
}

#[test]
fn the_host_reopens_the_port_after_the_device_disappears() {
    let l = link("reopen");
    let mut first = start_sim(&l, &["--status-every", "0.1"]);
    let _host = Sim(bin()
        .args([
            "drive",
            "--port",
            l.to_str().unwrap(),
            "--v",
            "0.1",
            "--for",
            "8",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap());
    // The host drives the first base (its status says so) before the device disappears.
    let t0 = Instant::now();
    for line in BufReader::new(first.0.stdout.take().unwrap()).lines() {
        let s: serde_json::Value = serde_json::from_str(&line.unwrap()).unwrap();
        if s["commands"].as_u64().unwrap() > 10 && s["v"].as_f64().unwrap() > 0.0 {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "the host did not drive the first base: {s}"
        );
    }
    drop(first); // the device disappears
    let _ = std::fs::remove_file(&l);
    let mut second = start_sim(&l, &["--status-every", "0.1"]);
    let lines = BufReader::new(second.0.stdout.take().unwrap()).lines();
    let t0 = Instant::now();
    for line in lines {
        let s: serde_json::Value = serde_json::from_str(&line.unwrap()).unwrap();
        if s["commands"].as_u64().unwrap() > 10 && s["v"].as_f64().unwrap() > 0.0 {
            return;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "the host did not come back: {s}"
        );
    }
    panic!("the second base closed its status stream");
}
