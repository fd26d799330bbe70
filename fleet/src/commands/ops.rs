//! The operator's commands: arm, disarm, e-stop, certificates, the doctor, the status view, the message schemas.

use anyhow::Context as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

#[derive(clap::Subcommand, Debug)]
pub enum Command {
    /// Arm the bases (every robot's, or --robot's): from now on they apply motion commands.
    /// Bases start disarmed; `fleet up` arms them after go/no-go. Waits until each bridge's
    /// heartbeat says armed; exit status 1 when one did not confirm within --timeout.
    Arm(ArmArgs),
    /// Disarm the bases (every robot's, or --robot's): they stop now and ignore motion
    /// commands until armed again.
    Disarm(ArmArgs),
    /// E-stop: every bridge stops its base now and latches (arming is refused) until
    /// `fleet estop --release`, which leaves the bases disarmed. Prints the time from the first
    /// publication to the last bridge's confirming heartbeat.
    Estop {
        /// Release the latch instead.
        #[arg(long)]
        release: bool,
        #[arg(long, default_value_t = 5.0)]
        timeout: f64,
        #[command(flatten)]
        net: interfaces::cli::NetArgs,
    },
    /// A lab CA and one certificate per component of a manifest, for its TLS with mutual
    /// authentication: ca.pem / ca.key, and <component>-<system>.pem / .key (controller-3,
    /// robot-bridge-3, camera-localizer-0, recorder-0, fleet-<host>), each naming its host's
    /// address. Keep ca.key off the robots: only the CA signs.
    Certs {
        /// The fleet manifest.
        #[arg(long)]
        manifest: PathBuf,
        /// Where to write the bundles (<out>/<host>/ and <out>/operator-<name>/); default the
        /// manifest's security.certs folder.
        #[arg(long)]
        out: Option<PathBuf>,
        /// The CA's folder (ca.pem, ca.key, revoked.toml): never among the bundles, never on
        /// a robot. Default `<certs>-ca/` beside the manifest's certificate folder.
        #[arg(long)]
        ca_dir: Option<PathBuf>,
        /// Days the certificates are valid.
        #[arg(long, default_value_t = 30)]
        days: u32,
        /// Replace a CA already there (every host then needs its new bundle).
        #[arg(long)]
        force: bool,
        /// New certificates for every identity, signed by the existing CA (the deny list and
        /// the MAVLink passphrase kept).
        #[arg(long, conflicts_with_all = ["force", "revoke"])]
        renew: bool,
        /// Revoke the certificate of this common name (e.g. robot-bridge-2, operator-alice):
        /// its serial goes to the deny list every bundle gets, which the router refuses at the
        /// handshake once restarted with it.
        #[arg(long, value_name = "NAME")]
        revoke: Option<String>,
    },
    /// From any host of a manifest: which endpoints answer, which components' liveliness
    /// tokens are visible, the clock offsets between hosts (from heartbeat stamps), whether the
    /// certificates here are valid and made for their component, and the first reason for a
    /// failure in words. Exit status 1 when something failed.
    Doctor {
        /// How long to listen for liveliness tokens and heartbeats (s).
        #[arg(long, default_value_t = 3.0)]
        window: f64,
        #[command(flatten)]
        net: interfaces::cli::NetArgs,
    },
    /// The ground-station view: one row per component (system, component, state and reason,
    /// heartbeat age, armed, key counters, link loss per stream), refreshed in place; rows
    /// are red when their heartbeat is older than 3 s. A robot's controller and bridge go
    /// together: when one is seen, a missing other is shown as `missing`.
    Status {
        /// Print one snapshot (after listening for --window seconds) and exit.
        #[arg(long)]
        once: bool,
        /// The snapshot as JSON (with every counter and link), for scripts.
        #[arg(long)]
        json: bool,
        /// Seconds a snapshot listens for heartbeats (they come at 1 Hz).
        #[arg(long, default_value_t = 1.5)]
        window: f64,
        #[command(flatten)]
        net: interfaces::cli::NetArgs,
    },
    /// Write the JSON Schema of every message type (the ones the recorder puts in MCAP files)
    /// to <OUT>/<type>.json.
    Schema {
        #[arg(long, default_value = "out/schema")]
        out: PathBuf,
    },
}

impl Command {
    /// The command's name, as typed.
    pub fn name(&self) -> &'static str {
        match self {
            Command::Arm { .. } => "arm",
            Command::Disarm { .. } => "disarm",
            Command::Estop { .. } => "estop",
            Command::Certs { .. } => "certs",
            Command::Doctor { .. } => "doctor",
            Command::Status { .. } => "status",
            Command::Schema { .. } => "schema",
        }
    }
}

pub fn run(command: Command) -> ExitCode {
    match command {
        Command::Arm(a) => order(
            ops::orders::Order::Arm(a.robot.map(interfaces::RobotId)),
            a.timeout,
            &a.net,
        ),
        Command::Disarm(a) => order(
            ops::orders::Order::Disarm(a.robot.map(interfaces::RobotId)),
            a.timeout,
            &a.net,
        ),
        Command::Estop {
            release,
            timeout,
            net,
        } => order(
            if release {
                ops::orders::Order::Release
            } else {
                ops::orders::Order::Estop
            },
            timeout,
            &net,
        ),
        Command::Certs {
            manifest,
            out,
            ca_dir,
            days,
            force,
            renew,
            revoke,
        } => {
            let run = || -> anyhow::Result<()> {
                let m = interfaces::manifest::Manifest::from_file(&manifest)?;
                let out = out.unwrap_or_else(|| m.security.certs.clone());
                let ca =
                    ops::certs::CaDir(ca_dir.unwrap_or_else(|| ops::certs::default_ca_dir(&m)));
                let now = interfaces::manifest::unix_now();
                if days == 0 {
                    anyhow::bail!("--days must be at least 1");
                }
                if let Some(name) = revoke {
                    let serials = ops::certs::revoke(&m, &out, &ca, &name, now)?.join(", ");
                    tracing::info!(
                        "{name} (serial(s) {serials}) revoked: the deny list in every bundle under {} names it; copy each host its bundle's revoked.pem and restart the router (`fleet up` on {}), which then refuses it at the handshake",
                        out.display(),
                        m.ground
                    );
                    return Ok(());
                }
                let action = if renew {
                    ops::certs::Action::Renew
                } else {
                    ops::certs::Action::Create { force }
                };
                let files = ops::certs::write_all(&m, &out, &ca, now, days, action)?;
                tracing::info!(
                    "{} files: a bundle per host in {}/<host>/ (valid {days} days){}; copy each host only its own bundle; the CA's key stays in {}",
                    files.len(),
                    out.display(),
                    if renew { ", signed by the existing CA" } else { "" },
                    ca.0.display()
                );
                Ok(())
            };
            match run() {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    tracing::error!("{e:#}");
                    ExitCode::from(2)
                }
            }
        }
        Command::Doctor { window, net } => {
            let run = || -> anyhow::Result<bool> {
                if !(window.is_finite() && window > 0.0 && window <= 600.0) {
                    anyhow::bail!(
                        "--window must be a positive number of seconds up to 600, not {window}"
                    );
                }
                let m = net
                    .manifest()
                    .map_err(anyhow::Error::msg)?
                    .context("fleet doctor needs --manifest")?;
                let o = ops::doctor::DoctorOptions {
                    host: net.host.clone().unwrap_or_else(|| m.ground.clone()),
                    one_machine: net.on_one_machine,
                    listen: std::time::Duration::from_secs_f64(window),
                    connect_timeout: std::time::Duration::from_secs(2),
                    now: interfaces::manifest::unix_now(),
                };
                let f = ops::doctor::run(&m, &o);
                node::out!("{}", ops::doctor::render(&f));
                Ok(f.iter().all(|x| x.level != ops::doctor::Level::Fail))
            };
            match run() {
                Ok(true) => ExitCode::SUCCESS,
                Ok(false) => ExitCode::FAILURE,
                Err(e) => {
                    tracing::error!("{e:#}");
                    ExitCode::from(2)
                }
            }
        }
        Command::Status {
            once,
            json,
            window,
            net,
        } => match status(once, json, window, &net) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                tracing::error!("{e:#}");
                ExitCode::from(2)
            }
        },
        Command::Schema { out } => match schema(&out) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                tracing::error!("{e:#}");
                ExitCode::from(1)
            }
        },
    }
}

/// Which bases `fleet arm` / `fleet disarm` address.
#[derive(clap::Args, Debug)]
pub struct ArmArgs {
    /// Only this robot's base.
    #[arg(long)]
    robot: Option<u16>,
    /// Seconds to wait for the bridges' confirmation.
    #[arg(long, default_value_t = 5.0)]
    timeout: f64,
    #[command(flatten)]
    net: interfaces::cli::NetArgs,
}

/// `fleet arm | disarm | estop`: exit 0 when every bridge confirmed, 1 otherwise, 2 for errors.
pub(crate) fn order(
    o: ops::orders::Order,
    timeout: f64,
    net: &interfaces::cli::NetArgs,
) -> ExitCode {
    if !(timeout.is_finite() && timeout > 0.0 && timeout <= 3600.0) {
        tracing::error!("--timeout must be a positive number of seconds up to 3600, not {timeout}");
        return ExitCode::from(2);
    }
    let run = || -> anyhow::Result<ops::orders::OrderOutcome> {
        let session = ops::orders::open(&net.fleet_settings().map_err(anyhow::Error::msg)?)?;
        let issuer = net.issuer().map_err(anyhow::Error::msg)?;
        let out = ops::orders::send(
            &session,
            &net.keys(),
            &issuer,
            o,
            &[],
            std::time::Duration::from_secs_f64(timeout),
        )?;
        let _ = zenoh::Wait::wait(session.close());
        Ok(out)
    };
    match run() {
        Ok(out) if out.missing.is_empty() && !out.confirmed.is_empty() => {
            node::outln!(
                "fleet: {}: confirmed by {} base(s) {:?} in {:.0} ms",
                o.describe(),
                out.confirmed.len(),
                out.confirmed,
                out.seconds * 1e3
            );
            ExitCode::SUCCESS
        }
        Ok(out) if out.confirmed.is_empty() && out.missing.is_empty() => {
            let which = match o {
                ops::orders::Order::Arm(Some(r)) | ops::orders::Order::Disarm(Some(r)) => {
                    format!("robot {r}'s bridge is not")
                }
                _ => "no bridge is".to_owned(),
            };
            tracing::info!(
                "{}: {which} up in namespace `{}` (no liveliness token seen)",
                o.describe(),
                net.namespace
            );
            ExitCode::from(1)
        }
        Ok(out) => {
            let still = if out.still_latched.is_empty() {
                String::new()
            } else {
                format!(
                    "; still latched by {} (engages this release had not seen: release again to undo them)",
                    out.still_latched
                        .iter()
                        .map(|r| r.to_string())
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            };
            tracing::info!(
                "{}: NOT confirmed by robot(s) {:?} within {timeout} s (confirmed: {:?}){still}; refused orders are named in the bridges' events (`fleet status`)",
                o.describe(),
                out.missing,
                out.confirmed
            );
            ExitCode::from(1)
        }
        Err(e) => {
            tracing::error!("{e:#}");
            ExitCode::from(2)
        }
    }
}

pub(crate) fn status(
    once: bool,
    json: bool,
    window: f64,
    net: &interfaces::cli::NetArgs,
) -> anyhow::Result<()> {
    use std::io::IsTerminal as _;
    use std::time::Duration;
    if json && !once {
        anyhow::bail!("--json prints one snapshot: use it with --once");
    }
    if !(window.is_finite() && window > 0.0 && window <= 3600.0) {
        anyhow::bail!("--window must be a positive number of seconds up to 3600, not {window}");
    }
    let session = ops::orders::open(&net.fleet_settings().map_err(anyhow::Error::msg)?)?;
    let (rx, _subs) = ops::status::subscribe(&session, &net.keys()).map_err(anyhow::Error::msg)?;
    let mut view = ops::status::View::default();
    let stop = node::stop_flag()?;
    let tty = std::io::stdout().is_terminal();
    let start = Instant::now();
    let mut last = None::<Instant>;
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        if let Ok(i) = rx.recv_timeout(Duration::from_millis(50)) {
            view.absorb(i, Instant::now());
        }
        while let Ok(i) = rx.try_recv() {
            view.absorb(i, Instant::now());
        }
        if once {
            if start.elapsed().as_secs_f64() >= window {
                let rows = view.rows(Instant::now());
                if json {
                    node::outln!(
                        "{}",
                        serde_json::to_string_pretty(
                            &serde_json::json!({ "components": rows, "mismatched": view.mismatched })
                        )?
                    );
                } else {
                    node::out!("{}", ops::status::render(&rows, tty));
                    if view.mismatched > 0 {
                        node::outln!(
                            "{} heartbeat(s) or status(es) not believed: their body disagrees with their key",
                            view.mismatched
                        );
                    }
                }
                break;
            }
        } else if last.is_none_or(|t| t.elapsed() >= Duration::from_millis(500)) {
            last = Some(Instant::now());
            let table = ops::status::render(&view.rows(Instant::now()), tty);
            if tty {
                // Home and clear: the table refreshes in place.
                node::out!("\x1b[H\x1b[2J{table}");
            } else {
                node::outln!("{table}");
            }
            use std::io::Write as _;
            let _ = std::io::stdout().flush();
        }
    }
    let _ = zenoh::Wait::wait(session.close());
    Ok(())
}

pub(crate) fn schema(out: &Path) -> anyhow::Result<()> {
    use interfaces::codec::{schema_name, schema_text};
    use interfaces::msg::*;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let all = [
        (schema_name::<Pose>(), schema_text::<Pose>()),
        (schema_name::<Command>(), schema_text::<Command>()),
        (schema_name::<Plan>(), schema_text::<Plan>()),
        (
            schema_name::<ControllerState>(),
            schema_text::<ControllerState>(),
        ),
        (schema_name::<Odom>(), schema_text::<Odom>()),
        (schema_name::<BridgeEvent>(), schema_text::<BridgeEvent>()),
        (
            schema_name::<ControllerEvent>(),
            schema_text::<ControllerEvent>(),
        ),
        (schema_name::<StepTrace>(), schema_text::<StepTrace>()),
    ];
    for (name, text) in &all {
        let p = out.join(format!("{name}.json"));
        std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))?;
    }
    node::outln!("wrote {} schemas to {}", all.len(), out.display());
    Ok(())
}
