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
use std::sync::mpsc::{channel, Receiver};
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

/// A simulated firmware and a real bridge for each of `ids`, in `dir`.
fn start_bases(
    bridge: &Path,
    ids: &[u16],
    dir: &Path,
    net: &interfaces::cli::NetArgs,
) -> Result<Procs, BenchError> {
    let mut procs = Procs(Vec::new());
    for &id in ids {
        let link: PathBuf = dir.join(format!("kobuki-{id}"));
        let _ = std::fs::remove_file(&link);
        procs.0.push(spawn(
            bridge,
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
        let mut args = interfaces::launch::BridgeRun {
            robot: id,
            port: Some(link.display().to_string()),
            sim: false,
            scenario: None,
            clock: None,
            // The commands come from this process at 20 Hz; 0.5 s keeps a late one valid.
            cmd_timeout: Some(0.5),
            // Each benchmark's simulated firmwares are new bases: no latch of an earlier run.
            state_dir: Some(dir.join("state")),
        }
        .argv();
        args.extend(net.to_args());
        procs.0.push(spawn(
            bridge,
            &args,
            &dir.join(format!("robot-bridge-{id}.log")),
        )?);
    }
    Ok(procs)
}

/// The controllers' stand-in: forward at 0.2 m/s, every 50 ms, each valid for 0.5 s, until
/// `stop`.
fn command_publisher(
    session: &zenoh::Session,
    keys: &Keys,
    ids: &[u16],
    stop: &Arc<AtomicBool>,
) -> std::thread::JoinHandle<()> {
    let (session, keys, ids, stop) = (
        session.clone(),
        keys.clone(),
        ids.to_vec(),
        Arc::clone(stop),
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
}

/// The bench's open session, its bases and their odometry (stamped on arrival).
struct Rig<'a> {
    session: zenoh::Session,
    keys: Keys,
    ids: Vec<u16>,
    net: &'a interfaces::cli::NetArgs,
    rx: Receiver<(Instant, Odom)>,
}

/// What one repetition measured.
struct Rep {
    /// Seconds from the order (or the process's start) to the last base at zero speed.
    worst: f64,
    /// Open session: the bridges' confirmation (s after the first publication).
    confirm: Option<f64>,
}

impl Rig<'_> {
    fn order(&self, o: Order, wait: Duration) -> Result<orders::OrderOutcome, BenchError> {
        Ok(orders::send(
            &self.session,
            &self.keys,
            LOCAL,
            o,
            &self.ids,
            wait,
        )?)
    }

    /// Arms every base and waits until each moves.
    fn arm_until_moving(&self) -> Result<(), BenchError> {
        let armed = self.order(Order::Arm(None), Duration::from_secs(10))?;
        if !armed.missing.is_empty() {
            return Err(BenchError::Setup(format!(
                "bases {:?} did not arm",
                armed.missing
            )));
        }
        let mut is_moving: BTreeMap<u16, bool> = BTreeMap::new();
        let end = Instant::now() + Duration::from_secs(10);
        while is_moving.values().filter(|m| **m).count() < self.ids.len() {
            if Instant::now() > end {
                return Err(BenchError::Setup(format!(
                    "bases not moving after arming: {is_moving:?}"
                )));
            }
            if let Ok((_, o)) = self.rx.recv_timeout(Duration::from_millis(100)) {
                is_moving.insert(o.robot.0, o.v.abs() > 0.05);
            }
        }
        while self.rx.try_recv().is_ok() {}
        Ok(())
    }

    /// One e-stop: by running `fleet estop` as an operator does (`cli`, timed from the spawn
    /// of the process, session set-up included) or from the open session (timed from the
    /// first publication: `send` publishes at once, its repeats follow).
    fn estop(&self, cli: bool) -> Result<(Instant, Option<f64>), BenchError> {
        let t0 = Instant::now();
        if !cli {
            let out = self.order(Order::Estop, Duration::from_secs(5))?;
            if out.first_put.is_none() {
                return Err(BenchError::Setup("the e-stop was never published".into()));
            }
            return Ok((t0, Some(out.seconds)));
        }
        let mut args = vec!["estop".to_owned()];
        args.extend(self.net.to_args());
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
        Ok((t0, None))
    }

    /// Seconds from `t0` until the last base's odometry shows zero speed (odometry that
    /// arrived meanwhile is in the channel, stamped on arrival).
    fn until_still(&self, t0: Instant) -> Result<f64, BenchError> {
        let still = |o: &Odom| o.v.abs() < 1e-3 && o.w.abs() < 1e-3;
        let mut stopped_at: BTreeMap<u16, f64> = BTreeMap::new();
        let end = Instant::now() + Duration::from_secs(5);
        while stopped_at.len() < self.ids.len() && Instant::now() < end {
            if let Ok((at, o)) = self.rx.recv_timeout(Duration::from_millis(100)) {
                if at >= t0 && still(&o) {
                    stopped_at
                        .entry(o.robot.0)
                        .or_insert(at.duration_since(t0).as_secs_f64());
                }
            }
        }
        if stopped_at.len() < self.ids.len() {
            return Err(BenchError::Setup(format!(
                "only bases {:?} stopped",
                stopped_at.keys()
            )));
        }
        Ok(stopped_at.values().copied().fold(0.0, f64::max))
    }

    /// Repetition `rep` of `reps`: arm, wait until every base moves, e-stop (odd ones by
    /// `fleet estop`), time until every base is still, release.
    fn repetition(&self, rep: usize, reps: usize) -> Result<Rep, BenchError> {
        self.arm_until_moving()?;
        let (t0, confirm) = self.estop(rep % 2 == 1)?;
        let worst = self.until_still(t0)?;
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
        self.order(Order::Release, Duration::from_secs(5))?;
        Ok(Rep { worst, confirm })
    }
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
    let ids: Vec<u16> = (1..=robots).collect();
    let procs = start_bases(&bridge, &ids, dir, net)?;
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
    let stop = Arc::new(AtomicBool::new(false));
    let publisher = command_publisher(&session, &keys, &ids, &stop);
    let rig = Rig {
        session,
        keys,
        ids,
        net,
        rx,
    };
    let mut all_stopped = Vec::new();
    let mut confirmed = Vec::new();
    let mut cli_stopped = Vec::new();
    let result = (0..reps).try_for_each(|rep| {
        let r = rig.repetition(rep, reps)?;
        if rep % 2 == 1 {
            cli_stopped.push(r.worst);
        } else {
            confirmed.push(r.confirm);
            all_stopped.push(r.worst);
        }
        Ok::<_, BenchError>(())
    });
    stop.store(true, Ordering::Relaxed);
    let _ = publisher.join();
    drop(odom);
    let _ = rig.session.close().wait();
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
