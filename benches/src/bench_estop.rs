//! `fleet bench-estop`: the time from `fleet estop` to every base at zero speed, with simulated
//! Kobuki firmwares on pseudo-terminals (`robot-bridge sim-kobuki`) behind real bridges
//! (`robot-bridge run --port`). Commands keep coming at 20 Hz, as from live controllers; each
//! repetition arms the bases, waits until every base moves, sends the e-stop and waits until every
//! base's odometry (from the firmware's encoders, as the bridge publishes it) shows zero speed,
//! then releases. The clock is this process's, the odometry timed on arrival. Even repetitions
//! send the e-stop from this process's open session (timed from the call, which publishes at
//! once), odd ones run `fleet estop` as an operator would (timed from the spawn of the process).

use interfaces::codec;
use interfaces::keys::{Keys, Stream};
use interfaces::msg::{Command, Odom};
use interfaces::{Component, Header, RobotId, Sender};
use ops::orders::{self, Order};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command as Process, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::channel;
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// The benchmark runs on one machine without a manifest: its orders are the ground's.
const LOCAL: &str = "fleet-local";

#[derive(Debug, Clone, Serialize)]
pub struct EstopReport {
    pub robots: u16,
    pub repetitions: usize,
    /// Open session: seconds from the e-stop order to the last base at zero speed.
    pub all_stopped: Vec<f64>,
    /// Open session: seconds to the last bridge's confirming heartbeat (None: not confirmed).
    pub confirmed: Vec<Option<f64>>,
    /// None where there was no e-stop of the kind (never NaN).
    pub p50: Option<f64>,
    pub max: Option<f64>,
    /// `fleet estop` processes: seconds from the spawn to the last base at zero speed.
    pub cli_stopped: Vec<f64>,
    pub cli_p50: Option<f64>,
    pub cli_max: Option<f64>,
}

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error("{0}")]
    Setup(String),
    #[error("{0}")]
    Ops(#[from] orders::OpsError),
}

struct Procs(Vec<Child>);

impl Drop for Procs {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = nix::sys::signal::kill(
                nix::unistd::Pid::from_raw(c.id() as i32),
                nix::sys::signal::Signal::SIGINT,
            );
        }
        for c in &mut self.0 {
            let end = Instant::now() + Duration::from_secs(3);
            while Instant::now() < end {
                if let Ok(Some(_)) = c.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn spawn(bin: &Path, args: &[String], log: &Path) -> Result<Child, BenchError> {
    let f = std::fs::File::create(log)
        .map_err(|e| BenchError::Setup(format!("{}: {e}", log.display())))?;
    Process::new(bin)
        .args(args)
        .stdout(Stdio::null())
        .stderr(f)
        .spawn()
        .map_err(|e| BenchError::Setup(format!("starting {}: {e}", bin.display())))
}

fn percentile(v: &[f64], q: f64) -> Option<f64> {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    crate::bench::quantile(&s, q)
}

fn largest(v: &[f64]) -> Option<f64> {
    v.iter().copied().reduce(f64::max)
}

/// Runs the benchmark: `robots` bases, `reps` e-stops. Progress on stderr.
pub fn run(
    robots: u16,
    reps: usize,
    dir: &Path,
    net: &interfaces::cli::NetArgs,
) -> Result<EstopReport, BenchError> {
    let bridge = launcher::bin_dir().join("robot-bridge");
    if !bridge.exists() {
        return Err(BenchError::Setup(format!(
            "{} not found; build the workspace first",
            bridge.display()
        )));
    }
    std::fs::create_dir_all(dir)
        .map_err(|e| BenchError::Setup(format!("{}: {e}", dir.display())))?;
    let _ = std::fs::remove_dir_all(dir.join("state"));
    let mut procs = Procs(Vec::new());
    let ids: Vec<u16> = (1..=robots).collect();
    for &id in &ids {
        let link: PathBuf = dir.join(format!("kobuki-{id}"));
        let _ = std::fs::remove_file(&link);
        procs.0.push(spawn(
            &bridge,
            &[
                "sim-kobuki".into(),
                "--link".into(),
                link.display().to_string(),
            ],
            &dir.join(format!("sim-kobuki-{id}.log")),
        )?);
        let end = Instant::now() + Duration::from_secs(10);
        while !link.exists() {
            if Instant::now() > end {
                return Err(BenchError::Setup(format!(
                    "sim-kobuki did not create {}",
                    link.display()
                )));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let mut args: Vec<String> = vec![
            "run".into(),
            "--port".into(),
            link.display().to_string(),
            "--robot".into(),
            id.to_string(),
            // The commands come from this process at 20 Hz; 0.5 s keeps a late one valid.
            "--cmd-timeout".into(),
            "0.5".into(),
            // Each benchmark's simulated firmwares are new bases: no latch of an earlier run.
            "--state-dir".into(),
            dir.join("state").display().to_string(),
        ];
        args.extend(net.to_args());
        procs.0.push(spawn(
            &bridge,
            &args,
            &dir.join(format!("robot-bridge-{id}.log")),
        )?);
    }
    let session = orders::open(&net.settings())?;
    let keys: Keys = net.keys();
    let (tx, rx) = channel::<(Instant, Odom)>();
    let odom = session
        .declare_subscriber(keys.all_robots(Stream::Odom))
        .callback(move |s| {
            if let Ok(o) = codec::decode::<Odom>(&s.payload().to_bytes()) {
                let _ = tx.send((Instant::now(), o));
            }
        })
        .wait()
        .map_err(|e| BenchError::Setup(e.to_string()))?;
    // The controllers' stand-in: forward at 0.2 m/s, every 50 ms, each valid for 0.5 s.
    let stop = Arc::new(AtomicBool::new(false));
    let publisher = {
        let (session, keys, ids, stop) = (
            session.clone(),
            keys.clone(),
            ids.clone(),
            Arc::clone(&stop),
        );
        std::thread::spawn(move || {
            let mut step = 0u64;
            while !stop.load(Ordering::Relaxed) {
                for &id in &ids {
                    let now = orders::now();
                    let c = Command {
                        header: Header {
                            stamp: now,
                            seq: step + 1,
                            sender: Sender {
                                system: id,
                                component: Component::Controller,
                            },
                        },
                        robot: RobotId(id),
                        step,
                        v: 0.2,
                        w: 0.0,
                        valid_until: interfaces::Stamp(now.0 + 500_000_000),
                        session: 1,
                    };
                    if let Ok(b) = codec::encode(&c) {
                        let _ = session.put(keys.robot(RobotId(id), Stream::Cmd), b).wait();
                    }
                }
                step += 1;
                std::thread::sleep(Duration::from_millis(50));
            }
        })
    };
    let moving = |o: &Odom| o.v.abs() > 0.05;
    let still = |o: &Odom| o.v.abs() < 1e-3 && o.w.abs() < 1e-3;
    let mut all_stopped = Vec::new();
    let mut confirmed = Vec::new();
    let mut cli_stopped = Vec::new();
    let result = (|| {
        for rep in 0..reps {
            let armed = orders::send(
                &session,
                &keys,
                LOCAL,
                Order::Arm(None),
                &ids,
                Duration::from_secs(10),
            )?;
            if !armed.missing.is_empty() {
                return Err(BenchError::Setup(format!(
                    "bases {:?} did not arm",
                    armed.missing
                )));
            }
            // Every base moving.
            let mut is_moving: BTreeMap<u16, bool> = BTreeMap::new();
            let end = Instant::now() + Duration::from_secs(10);
            while is_moving.values().filter(|m| **m).count() < ids.len() {
                if Instant::now() > end {
                    return Err(BenchError::Setup(format!(
                        "bases not moving after arming: {is_moving:?}"
                    )));
                }
                if let Ok((_, o)) = rx.recv_timeout(Duration::from_millis(100)) {
                    is_moving.insert(o.robot.0, moving(&o));
                }
            }
            while rx.try_recv().is_ok() {}
            // Odd repetitions: `fleet estop` as an operator runs it (timed from the spawn of the
            // process, session set-up included); even ones: an open session (timed from the
            // first publication).
            let cli = rep % 2 == 1;
            let (t0, confirm) = if cli {
                let t0 = Instant::now();
                let mut args = vec!["estop".to_owned()];
                args.extend(net.to_args());
                let o = Process::new(launcher::bin_dir().join("fleet"))
                    .args(&args)
                    .output()
                    .map_err(|e| BenchError::Setup(format!("fleet estop: {e}")))?;
                if !o.status.success() {
                    return Err(BenchError::Setup(format!(
                        "fleet estop failed: {}",
                        String::from_utf8_lossy(&o.stderr)
                    )));
                }
                (t0, None)
            } else {
                // From the call: `send` publishes at once (its repeats follow).
                let t0 = Instant::now();
                let out = orders::send(
                    &session,
                    &keys,
                    LOCAL,
                    Order::Estop,
                    &ids,
                    Duration::from_secs(5),
                )?;
                if out.first_put.is_none() {
                    return Err(BenchError::Setup("the e-stop was never published".into()));
                }
                (t0, Some(out.seconds))
            };
            // Odometry that arrived meanwhile is in the channel, stamped on arrival.
            let mut stopped_at: BTreeMap<u16, f64> = BTreeMap::new();
            let end = Instant::now() + Duration::from_secs(5);
            while stopped_at.len() < ids.len() && Instant::now() < end {
                if let Ok((at, o)) = rx.recv_timeout(Duration::from_millis(100)) {
                    if at >= t0 && still(&o) {
                        stopped_at
                            .entry(o.robot.0)
                            .or_insert(at.duration_since(t0).as_secs_f64());
                    }
                }
            }
            if stopped_at.len() < ids.len() {
                return Err(BenchError::Setup(format!(
                    "only bases {:?} stopped",
                    stopped_at.keys()
                )));
            }
            let worst = stopped_at.values().copied().fold(0.0, f64::max);
            match confirm {
                Some(c) => tracing::info!(
                    "e-stop {}/{reps} (open session): every base at zero speed {:.1} ms after the order (bridges confirmed {:.1} ms after its first publication)",
                    rep + 1,
                    worst * 1e3,
                    c * 1e3
                ),
                None => tracing::info!(
                    "e-stop {}/{reps} (`fleet estop`): every base at zero speed {:.1} ms after the process started",
                    rep + 1,
                    worst * 1e3
                ),
            }
            if cli {
                cli_stopped.push(worst);
            } else {
                confirmed.push(confirm);
                all_stopped.push(worst);
            }
            orders::send(
                &session,
                &keys,
                LOCAL,
                Order::Release,
                &ids,
                Duration::from_secs(5),
            )?;
        }
        Ok(())
    })();
    stop.store(true, Ordering::Relaxed);
    let _ = publisher.join();
    drop(odom);
    let _ = session.close().wait();
    drop(procs);
    result?;
    Ok(EstopReport {
        robots,
        repetitions: reps,
        p50: percentile(&all_stopped, 0.5),
        max: largest(&all_stopped),
        all_stopped,
        confirmed,
        cli_p50: percentile(&cli_stopped, 0.5),
        cli_max: largest(&cli_stopped),
        cli_stopped,
    })
}
