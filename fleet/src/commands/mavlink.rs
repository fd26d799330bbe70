//! `fleet mavlink`: the gateway to MAVLink ground stations.

use anyhow::Context as _;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Subcommand, Debug)]
pub enum Command {
    /// MAVLink v2 gateway for QGroundControl, MAVProxy or pymavlink: each robot is a ground
    /// rover (system id = robot id, component 1, its own UDP socket and sequence) with
    /// HEARTBEAT, SYS_STATUS, BATTERY_STATUS, ATTITUDE, LOCAL_POSITION_NED and
    /// GLOBAL_POSITION_INT (from --lat/--lon/--heading), STATUSTEXT for events.
    /// COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM param1 = 0 disarms that robot's base;
    /// MAV_CMD_DO_FLIGHTTERMINATION (185) with param1 = 1 is the fleet e-stop. Arming and the
    /// release (param1 = 0) are DENIED unless the manifest's [mavlink] allow_release_and_arm
    /// (without a manifest: --allow-release-and-arm) says otherwise. Every command gets a COMMAND_ACK
    /// (UNSUPPORTED for the others). Every frame in must be MAVLink 2 signed with the lab's key
    /// (--key; the ground station takes the passphrase in the key file: QGroundControl and
    /// MAVProxy as it is, pymavlink its SHA-256) from the ground station's address; frames out
    /// are signed. --insecure runs unsigned, on loopback only.
    Mavlink(MavlinkArgs),
}

pub fn run(command: Command) -> ExitCode {
    match command {
        Command::Mavlink(a) => match mavlink(a) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                tracing::error!("{e:#}");
                ExitCode::from(2)
            }
        },
    }
}

/// The options of `fleet mavlink`.
#[derive(clap::Args, Debug)]
pub struct MavlinkArgs {
    /// Where the ground station listens (udpout:HOST:PORT; 14550 is QGroundControl's).
    #[arg(long, default_value = "udpout:127.0.0.1:14550")]
    url: String,
    /// The address the vehicle sockets bind; default this machine's address towards the
    /// ground station (127.0.0.1 for the default URL).
    #[arg(long)]
    bind: Option<std::net::IpAddr>,
    /// Ground-station address(es) frames are taken from (ADDR:PORT, repeatable); default
    /// the --url's.
    #[arg(long)]
    gcs: Vec<std::net::SocketAddr>,
    /// The signing passphrase file; default the manifest's [mavlink] key (the ground
    /// host's bundle's mavlink.key, made by `fleet certs`).
    #[arg(long)]
    key: Option<PathBuf>,
    /// Write a new random passphrase to this file (readable by its owner only), say how
    /// to give it to the ground stations, and exit.
    #[arg(long, value_name = "FILE")]
    keygen: Option<PathBuf>,
    /// With --keygen: replace an existing key file.
    #[arg(long, requires = "keygen")]
    force: bool,
    /// Run without signing: frames in need no signature and frames out carry none. Only on
    /// loopback (--bind 127.0.0.1).
    #[arg(long, conflicts_with = "key")]
    insecure: bool,
    /// Let the ground station release the e-stop and arm bases (without a manifest only;
    /// with one, its [mavlink] allow_release_and_arm decides).
    #[arg(long)]
    allow_release_and_arm: bool,
    /// The link id of the gateway's signatures.
    #[arg(long, default_value_t = 0)]
    link_id: u8,
    /// Where the gateway keeps the last signing timestamp of each ground-station stream
    /// (`<namespace>-mavlink.json`), so that after a restart it still refuses replays of
    /// the commands it took. Default $XDG_STATE_HOME/adrfc-stack.
    #[arg(long)]
    state_dir: Option<PathBuf>,
    /// Latitude of the floor's origin (degrees).
    #[arg(long, default_value_t = 47.397742, allow_hyphen_values = true)]
    lat: f64,
    /// Longitude of the floor's origin (degrees).
    #[arg(long, default_value_t = 8.545594, allow_hyphen_values = true)]
    lon: f64,
    /// Altitude of the floor above mean sea level (m).
    #[arg(long, default_value_t = 488.0, allow_hyphen_values = true)]
    alt: f64,
    /// Compass heading of the floor's x axis (degrees clockwise from north).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    heading: f64,
    #[command(flatten)]
    net: interfaces::cli::NetArgs,
}

pub(crate) fn mavlink(a: MavlinkArgs) -> anyhow::Result<()> {
    let net = &a.net;
    if let Some(file) = &a.keygen {
        let pass = mavlink_gateway::sign::write_new_key(file, a.force)?;
        node::outln!(
            "wrote a new signing passphrase to {} (mode 600).\n  QGroundControl: Application Settings > MAVLink > signing key: {pass}\n  MAVProxy: signing setup {pass}\n  pymavlink: mav.setup_signing(hashlib.sha256(b\"{pass}\").digest(), sign_outgoing=True)\n  the gateway: fleet mavlink --key {}",
            file.display(),
            file.display()
        );
        return Ok(());
    }
    let (lat, lon, alt, heading) = (a.lat, a.lon, a.alt, a.heading);
    if !(lat.abs() < 89.0 && lon.abs() <= 180.0 && alt.is_finite() && heading.is_finite()) {
        anyhow::bail!("--lat must be within (-89, 89) degrees and --lon within [-180, 180] (got {lat}, {lon}); --alt and --heading finite");
    }
    let target = mavlink_gateway::parse_url(&a.url)?;
    let manifest = net.manifest().map_err(anyhow::Error::msg)?;
    let key = if a.insecure {
        None
    } else {
        let file = a
            .key
            .clone()
            .or_else(|| manifest.as_ref().map(|m| m.mavlink_key()))
            .context("a signing key is needed: --key FILE (make one with `fleet mavlink --keygen FILE`, or `fleet certs` with a manifest), or --insecure to run unsigned on loopback")?;
        Some(
            mavlink_gateway::sign::read_key(&file)
                .with_context(|| format!("reading the signing key {}", file.display()))?,
        )
    };
    let bind = match a.bind {
        Some(b) => b,
        None => mavlink_gateway::local_address_towards(target)?,
    };
    let gcs = if a.gcs.is_empty() {
        vec![target]
    } else {
        a.gcs.clone()
    };
    if a.allow_release_and_arm && manifest.is_some() {
        anyhow::bail!("--allow-release-and-arm is for a gateway without a manifest: with --manifest, its [mavlink] allow_release_and_arm decides (every host reads the same file)");
    }
    let policy = mavlink_gateway::Policy {
        allow_release_and_arm: a.allow_release_and_arm
            || manifest
                .as_ref()
                .is_some_and(|m| m.mavlink.allow_release_and_arm),
    };
    let state_file = a
        .state_dir
        .clone()
        .or_else(interfaces::cli::default_state_dir)
        .map(|d| d.join(format!("{}-mavlink.json", net.keys().namespace())));
    let stop = node::stop_flag()?;
    let cfg = mavlink_gateway::GatewayConfig {
        url: a.url,
        bind,
        gcs,
        key,
        link_id: a.link_id,
        policy,
        origin: mavlink_gateway::GeoOrigin {
            lat_deg: lat,
            lon_deg: lon,
            alt_m: alt,
            heading_deg: heading,
        },
        keys: net.keys(),
        issuer: net.issuer().map_err(anyhow::Error::msg)?,
        state_file,
        net: net.fleet_settings().map_err(anyhow::Error::msg)?,
    };
    mavlink_gateway::check_config(&cfg)?;
    mavlink_gateway::run(&cfg, stop)?;
    Ok(())
}
