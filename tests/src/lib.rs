//! Helpers of the end-to-end tests: where the binaries are, a network of one's own on loopback
//! (a rendezvous port and a namespace per test, so tests do not hear each other), and finding a
//! component's process.

pub mod gcs;

use std::net::TcpListener;
use std::path::{Path, PathBuf};

/// The folder of the workspace's binaries (the test runs from `<target>/<profile>/deps`).
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("the test's own path");
    exe.parent()
        .and_then(Path::parent)
        .expect("<target>/<profile>")
        .to_path_buf()
}

pub fn bin(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(
        p.exists(),
        "{} is not built: run the tests with `cargo test --workspace`",
        p.display()
    );
    p
}

/// A rendezvous and namespace of a test's own.
#[derive(Debug, Clone)]
pub struct Net {
    pub port: u16,
    pub namespace: String,
}

impl Net {
    pub fn new(name: &str) -> Net {
        // A port the system just handed out and nobody holds now.
        let port = TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .map(|a| a.port())
            .expect("a free port");
        Net {
            port,
            namespace: format!("e2e-{}-{name}", std::process::id()),
        }
    }

    /// The command-line options that put a service on this network.
    pub fn args(&self) -> Vec<String> {
        let rendezvous = format!("tcp/127.0.0.1:{}", self.port);
        vec![
            "--namespace".into(),
            self.namespace.clone(),
            "--listen".into(),
            rendezvous.clone(),
            "--listen".into(),
            "tcp/127.0.0.1:0".into(),
            "--connect".into(),
            rendezvous,
        ]
    }

    pub fn session(&self) -> zenoh::Session {
        use zenoh::Wait;
        let mut c = zenoh::Config::default();
        let rendezvous = format!("tcp/127.0.0.1:{}", self.port);
        c.insert_json5("mode", "\"peer\"").unwrap();
        c.insert_json5("listen/endpoints", "[\"tcp/127.0.0.1:0\"]")
            .unwrap();
        c.insert_json5("connect/endpoints", &format!("[\"{rendezvous}\"]"))
            .unwrap();
        c.insert_json5("scouting/multicast/enabled", "false")
            .unwrap();
        zenoh::open(c).wait().expect("a Zenoh session")
    }
}

/// The pids of processes whose command line holds every one of `parts` as an argument.
pub fn pids_with(parts: &[&str]) -> Vec<i32> {
    let mut out = Vec::new();
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return out;
    };
    for e in dir.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let Ok(raw) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<String> = raw
            .split(|b| *b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        if parts
            .iter()
            .all(|p| args.iter().any(|a| a == p || a.ends_with(&format!("/{p}"))))
        {
            out.push(pid);
        }
    }
    out
}

pub fn scenario_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper.toml")
}

pub fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("adrfc-e2e-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A run's recording `<out>/run.mcap`, and its report against `scenario`.
pub fn load_run(
    scenario: &Path,
    out: &Path,
) -> (lab::report::RunReport, recorder::read::Recording) {
    let rec = recorder::read::load(&out.join("run.mcap")).unwrap();
    let s = interfaces::config::Scenario::from_file(scenario).unwrap();
    (lab::report::of_recording(&s, &rec), rec)
}

/// Whether a real-time `fleet up` ran to its end: it succeeded, or it failed only because the
/// run did not converge by the rule. It stopped after its steps, and after that line it named
/// no failure (each is a `fleet up: ` line: a component that exited, went away or could not be
/// restarted, every controller gone; a warning, such as a recording cut short, is not one). A real-time run shorter than the rule's hold succeeds
/// only when E_f is below the threshold at its last step, which depends on the machine's
/// latency (docs/src/guide/live-stack.md, "Real time and latency"); what the run must show instead is
/// [`assert_gathers_and_holds`]. `ok` is its exit status, `output` its stdout and stderr.
pub fn ran_to_the_end(ok: bool, output: &str) -> bool {
    if ok {
        return true;
    }
    let mut after = output
        .lines()
        .skip_while(|l| !l.starts_with("fleet up: stopped after "));
    let stopped = after.next().is_some();
    stopped
        && output.contains("the run did not converge")
        && !after.any(|l| l.starts_with("fleet up: ") && !l.starts_with("fleet up: warning: "))
}

/// By this step a real-time run of the paper scenario has gathered: E_f has fallen below the
/// convergence threshold (lockstep: step 110). In 60 runs of the real-time test on 2026-12-21
/// and 2026-12-22 (with three variants of the simulated base's loop, docs/src/guide/live-stack.md) the first crossing
/// came at steps 64 to 120, whatever the machine's latency.
pub const REALTIME_GATHERED_BY: u64 = 300;
/// After its first crossing E_f stays below this: ten times the threshold, a quarter of the
/// transient peak (2.2). Calm runs stay below 0.035; with a pose-to-command latency of 7 to
/// 22 ms (median) two neighbours can lock into a period-2 cycle at the speed limit, and in those
/// 60 runs E_f then reached 0.33 (docs/src/guide/live-stack.md, "Real time and latency").
pub const REALTIME_HELD_BELOW: f64 = 0.5;
/// Over the last 100 steps the median E_f is below this many thresholds (measured: at most 1.3).
pub const REALTIME_TAIL_MEDIAN: f64 = 2.0;

/// What a real-time run must show on any machine: E_f below the convergence threshold (the
/// report's rule, the scenario's) for the first time by [`REALTIME_GATHERED_BY`], below
/// [`REALTIME_HELD_BELOW`] after that, and a median below [`REALTIME_TAIL_MEDIAN`] thresholds
/// over the last 100 steps. Whether E_f stays below the
/// threshold from a given step to the end depends on the machine's latency (docs/src/guide/live-stack.md, "Real time
/// and latency"). Returns the figures in words; `context` goes into a failure's message.
pub fn assert_gathers_and_holds(r: &lab::report::RunReport, context: &str) -> String {
    let threshold = r.metrics.rule.threshold;
    let e = &r.series.e_f;
    let first = e
        .iter()
        .position(|x| *x < threshold)
        .unwrap_or_else(|| panic!("E_f never below the threshold\n{context}"));
    let gathered = r.steps[first];
    let held = e[first..].iter().copied().fold(0.0, f64::max);
    let mut tail = e[e.len().saturating_sub(100)..].to_vec();
    tail.sort_by(f64::total_cmp);
    let median = tail[tail.len() / 2];
    assert!(
        gathered <= REALTIME_GATHERED_BY,
        "E_f below the threshold only from step {gathered}\n{context}"
    );
    assert!(
        held < REALTIME_HELD_BELOW,
        "E_f reached {held} after gathering at step {gathered}\n{context}"
    );
    assert!(
        median < REALTIME_TAIL_MEDIAN * threshold,
        "median E_f {median} over the last 100 steps\n{context}"
    );
    format!(
        "E_f below the threshold first at step {gathered}, at most {held:.3} after it, median \
         {median:.3} over the last 100 steps; below it to the end from step {:?}; {} complete \
         steps",
        r.below_from_at, r.complete_steps
    )
}

/// Hosts of a test LAN: one Linux network namespace per host, each joined by a veth pair to a
/// bridge that lives in a namespace of its own (nothing is added to the machine's own network).
/// Made as root with iproute2; removed on drop.
#[derive(Debug)]
pub struct Lan {
    prefix: String,
    hosts: Vec<(String, String)>,
}

/// Why a test LAN was not made.
#[derive(Debug)]
pub enum LanError {
    /// Namespaces cannot be made here at all: the test is skipped.
    Unavailable(String),
    /// They can, but a step failed: the test fails.
    Failed(String),
}

fn ip(args: &[&str]) -> Result<(), String> {
    let o = std::process::Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("ip {}: {e}", args.join(" ")))?;
    if o.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&o.stderr).trim()
        ))
    }
}

impl Lan {
    /// Namespaces `<prefix>-<host>` with the given addresses on one /24. `Unavailable` when the
    /// first namespace cannot be made (not root, no iproute2, no namespaces in this container);
    /// `Failed` when a later step fails (the namespaces made so far are removed).
    /// `tag` (a letter) tells apart the LANs of one test process.
    pub fn new(tag: &str, hosts: &[(&str, &str)]) -> Result<Lan, LanError> {
        let prefix = format!("adrfc{}{tag}", std::process::id());
        let mut lan = Lan {
            prefix: prefix.clone(),
            hosts: Vec::new(),
        };
        let br = format!("{prefix}-br");
        ip(&["netns", "add", &br]).map_err(LanError::Unavailable)?;
        lan.hosts.push(("br".into(), String::new()));
        ip(&["-n", &br, "link", "add", "br0", "type", "bridge"]).map_err(LanError::Failed)?;
        ip(&["-n", &br, "link", "set", "br0", "up"]).map_err(LanError::Failed)?;
        for (i, (name, addr)) in hosts.iter().enumerate() {
            let ns = lan.ns(name);
            ip(&["netns", "add", &ns]).map_err(LanError::Failed)?;
            lan.hosts.push(((*name).into(), (*addr).into()));
            let (v, b) = (
                format!("v{}{tag}{i}", std::process::id()),
                format!("b{}{tag}{i}", std::process::id()),
            );
            ip(&["link", "add", &v, "type", "veth", "peer", "name", &b])
                .map_err(LanError::Failed)?;
            ip(&["link", "set", &v, "netns", &ns]).map_err(LanError::Failed)?;
            ip(&["link", "set", &b, "netns", &br]).map_err(LanError::Failed)?;
            ip(&["-n", &br, "link", "set", &b, "master", "br0"]).map_err(LanError::Failed)?;
            ip(&["-n", &br, "link", "set", &b, "up"]).map_err(LanError::Failed)?;
            ip(&["-n", &ns, "addr", "add", &format!("{addr}/24"), "dev", &v])
                .map_err(LanError::Failed)?;
            ip(&["-n", &ns, "link", "set", &v, "up"]).map_err(LanError::Failed)?;
            ip(&["-n", &ns, "link", "set", "lo", "up"]).map_err(LanError::Failed)?;
        }
        Ok(lan)
    }

    /// The namespace of `host`.
    pub fn ns(&self, host: &str) -> String {
        format!("{}-{host}", self.prefix)
    }

    /// A command that runs `program` in `host`'s namespace.
    pub fn command(&self, host: &str, program: &Path) -> std::process::Command {
        let mut c = std::process::Command::new("ip");
        c.args(["netns", "exec", &self.ns(host)]).arg(program);
        c
    }
}

impl Drop for Lan {
    fn drop(&mut self) {
        for (h, _) in &self.hosts {
            let _ = ip(&["netns", "del", &self.ns(h)]);
        }
    }
}

/// A process of the test, stopped when the test ends early (an assertion failed): SIGINT
/// first, so that a `fleet up` stops what it started, then SIGKILL after 10 s.
#[derive(Debug)]
pub struct Proc(pub std::process::Child);

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = nix::sys::signal::kill(
                nix::unistd::Pid::from_raw(self.0.id() as i32),
                nix::sys::signal::Signal::SIGINT,
            );
            if wait_exit(&mut self.0, std::time::Duration::from_secs(10)).is_none() {
                let _ = self.0.kill();
            }
        }
        let _ = self.0.wait();
    }
}

impl std::ops::Deref for Proc {
    type Target = std::process::Child;
    fn deref(&self) -> &std::process::Child {
        &self.0
    }
}

impl std::ops::DerefMut for Proc {
    fn deref_mut(&mut self) -> &mut std::process::Child {
        &mut self.0
    }
}

/// The test LAN, or None (said) where namespaces cannot be made.
pub fn lan_or_skip(tag: &str, hosts: &[(&str, &str)]) -> Option<Lan> {
    match Lan::new(tag, hosts) {
        Ok(l) => Some(l),
        Err(LanError::Unavailable(e)) => {
            eprintln!("SKIPPED: network namespaces cannot be made here (the test needs root and iproute2): {e}");
            None
        }
        Err(LanError::Failed(e)) => panic!("making the test LAN: {e}"),
    }
}

/// Waits for `c` to exit, at most `within`.
pub fn wait_exit(
    c: &mut std::process::Child,
    within: std::time::Duration,
) -> Option<std::process::ExitStatus> {
    let until = std::time::Instant::now() + within;
    while std::time::Instant::now() < until {
        if let Ok(Some(st)) = c.try_wait() {
            return Some(st);
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    None
}

/// A file's text, empty when it cannot be read.
pub fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_default()
}

/// Runs `c`: whether it succeeded, and its stdout then stderr.
pub fn run_text(c: &mut std::process::Command) -> (bool, String) {
    let o = c.output().expect("the command starts");
    (
        o.status.success(),
        format!(
            "{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        ),
    )
}

/// The rows of a `fleet status --once --json` snapshot, by (system, component).
pub fn status_rows(
    v: &serde_json::Value,
) -> std::collections::BTreeMap<(u64, String), serde_json::Value> {
    v["components"]
        .as_array()
        .map(|a| a.as_slice())
        .unwrap_or_default()
        .iter()
        .filter_map(|r| {
            Some((
                (r["system"].as_u64()?, r["component"].as_str()?.to_owned()),
                r.clone(),
            ))
        })
        .collect()
}

/// Asserts that a live run's series is the lockstep run's bit for bit: x, y, theta, v and w of
/// every robot at every step, and E_f.
pub fn assert_bit_for_bit(live: &lab::world::Series, lockstep: &lab::world::Series) {
    assert_eq!(live.robots.len(), lockstep.robots.len());
    for (a, b) in live.robots.iter().zip(&lockstep.robots) {
        assert_eq!(a.id, b.id);
        for (name, x, y) in [
            ("x", &a.x, &b.x),
            ("y", &a.y, &b.y),
            ("theta", &a.theta, &b.theta),
            ("v", &a.v, &b.v),
            ("w", &a.w, &b.w),
        ] {
            assert_eq!(x.len(), y.len());
            if let Some(k) = (0..x.len()).find(|&k| x[k].to_bits() != y[k].to_bits()) {
                panic!(
                    "robot {} {name} differs at step {k}: live {} lockstep {}",
                    a.id, x[k], y[k]
                );
            }
        }
    }
    assert_eq!(live.e_f, lockstep.e_f);
}

#[cfg(test)]
mod tests {
    use super::ran_to_the_end;

    const STOPPED: &str = "fleet up: go after 0.7 s: 4 robots\n\
        fleet up: stopped after 250 complete steps (12.51 s from the start signal)\n";
    const UNCONVERGED: &str = "the run did not converge: E_f does not stay below 0.05\n";

    #[test]
    fn a_run_that_only_did_not_converge_ran_to_its_end() {
        assert!(ran_to_the_end(true, ""));
        assert!(ran_to_the_end(
            false,
            &format!("{STOPPED}table\n{UNCONVERGED}")
        ));
        // stdout before stderr, as the live test joins them.
        assert!(ran_to_the_end(
            false,
            &format!("table\n{UNCONVERGED}{STOPPED}")
        ));
    }

    #[test]
    fn a_named_failure_or_a_run_that_did_not_stop_did_not() {
        for failure in [
            "fleet up: controller-3 exited (exit status: 101); log x",
            "fleet up: every controller is gone",
            "fleet up: restarting controller-3: no such file",
        ] {
            let output = format!("{STOPPED}{failure}\n{UNCONVERGED}");
            assert!(!ran_to_the_end(false, &output), "{output}");
        }
        assert!(!ran_to_the_end(false, UNCONVERGED));
        assert!(!ran_to_the_end(false, STOPPED));
    }
}
