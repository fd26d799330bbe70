//! The command lines `fleet up` starts its components with, as typed options that the
//! components' own parsers take (`#[command(flatten)]`): one struct per subcommand it starts,
//! written back to arguments by `argv`, so the launcher and the binaries share one contract.
//! Each binary tests that `argv` parses back into the same value.

use crate::clock::Clock;
use crate::config::Method;
use std::path::PathBuf;

/// Pushes `--flag value` when there is a value.
fn opt(a: &mut Vec<String>, flag: &str, v: Option<impl ToString>) {
    if let Some(v) = v {
        a.push(flag.to_owned());
        a.push(v.to_string());
    }
}

/// Pushes `--flag` when set.
fn flag(a: &mut Vec<String>, flag: &str, on: bool) {
    if on {
        a.push(flag.to_owned());
    }
}

fn path(p: &Option<PathBuf>) -> Option<String> {
    p.as_ref().map(|p| p.display().to_string())
}

/// `controller run`: which robot, what it runs, and its deadline.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct ControllerRun {
    /// Robot id (as in the scenario's [[robots]]).
    #[arg(long)]
    pub robot: u16,
    /// Scenario file (TOML); default: the manifest's.
    #[arg(long, required_unless_present = "manifest")]
    pub scenario: Option<PathBuf>,
    /// The design.json that `design` wrote for this scenario; default: the manifest's.
    #[arg(long, required_unless_present = "manifest")]
    pub design: Option<PathBuf>,
    /// Method of Table I (ADRFC, CM1..CM6); default ADRFC, or the manifest's.
    #[arg(long, value_enum, ignore_case = true)]
    pub method: Option<Method>,
    /// stepped (simulated time: waits for every neighbour, deterministic) or realtime;
    /// default realtime, or the manifest's.
    #[arg(long)]
    pub clock: Option<Clock>,
    /// Real time: each step's deadline, as a fraction of Ts after its frame's stamp;
    /// default 0.8, or the manifest entry's `deadline`.
    #[arg(long)]
    pub deadline: Option<f64>,
}

impl ControllerRun {
    /// `run` and the options, as the controller parses them.
    pub fn argv(&self) -> Vec<String> {
        let mut a = vec![
            "run".to_owned(),
            "--robot".to_owned(),
            self.robot.to_string(),
        ];
        opt(&mut a, "--scenario", path(&self.scenario));
        opt(&mut a, "--design", path(&self.design));
        opt(&mut a, "--method", self.method.map(|m| m.name()));
        opt(&mut a, "--clock", self.clock);
        opt(&mut a, "--deadline", self.deadline);
        a
    }
}

/// `robot-bridge run`: which robot, which base (a serial port or the simulated plant), its
/// command timeout and where it keeps its e-stop latch.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct BridgeRun {
    /// Robot id.
    #[arg(long)]
    pub robot: u16,
    /// Serial device of the Kobuki (e.g. /dev/kobuki, or a sim-kobuki link). With
    /// --manifest and neither --port nor --sim: the entry's `serial`, or a simulated base
    /// in the manifest's scenario and clock.
    #[arg(long, conflicts_with = "sim", required_unless_present_any = ["sim", "manifest"])]
    pub port: Option<String>,
    /// Drive the simulated plant directly instead of a serial base.
    #[arg(long)]
    pub sim: bool,
    /// With --sim: the scenario the robot is in. The plant starts at its start pose, turns
    /// with its disturbance profile f_d(k) (k: the commanded step), and the limits come
    /// from the scenario.
    #[arg(long, requires = "sim")]
    pub scenario: Option<PathBuf>,
    /// With --sim: stepped (one sample of Ts per command, for `fleet up --clock stepped`)
    /// or realtime (the default).
    #[arg(long, requires = "sim")]
    pub clock: Option<Clock>,
    /// Stop the base when no valid command arrived for this long (s); default 0.2, or the
    /// manifest entry's `cmd_timeout`.
    #[arg(long)]
    pub cmd_timeout: Option<f64>,
    /// Where the bridge keeps its e-stop latch and the last order of each issuer
    /// (`<namespace>-robot-bridge-<id>.json`), written before a stop is confirmed, so that
    /// a restarted bridge comes back latched. Default $XDG_STATE_HOME/adrfc-stack (or
    /// ~/.local/state/adrfc-stack); `fleet up` gives simulated bases the run's folder.
    #[arg(long)]
    pub state_dir: Option<PathBuf>,
}

impl BridgeRun {
    /// `run` and the options, as the bridge parses them.
    pub fn argv(&self) -> Vec<String> {
        let mut a = vec![
            "run".to_owned(),
            "--robot".to_owned(),
            self.robot.to_string(),
        ];
        opt(&mut a, "--port", self.port.as_ref());
        flag(&mut a, "--sim", self.sim);
        opt(&mut a, "--scenario", path(&self.scenario));
        opt(&mut a, "--clock", self.clock);
        opt(&mut a, "--cmd-timeout", self.cmd_timeout);
        opt(&mut a, "--state-dir", path(&self.state_dir));
        a
    }
}

/// `camera-localizer sim`: the simulated camera of a scenario.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct CameraSim {
    /// Scenario file (TOML).
    #[arg(long)]
    pub scenario: PathBuf,
    /// stepped or realtime.
    #[arg(long, default_value = "realtime")]
    pub clock: Clock,
    /// Frames to publish (default: the scenario's steps); then the camera idles.
    #[arg(long)]
    pub steps: Option<u64>,
    /// Wait for the start signal on `<ns>/fleet/start` (what `fleet up` sends once every
    /// component is up) before frame 0.
    #[arg(long)]
    pub wait_start: bool,
    /// Render each frame of the true poses through this camera config ([mount], [look],
    /// the robots' tags) and localise it with the AprilTag pipeline instead of adding the
    /// scenario's [camera] noise. The camera is calibrated from a rendered frame of the
    /// bare floor first. Robot ids of the config must be the scenario's.
    #[arg(long, value_name = "CAMERA_TOML")]
    pub rendered: Option<PathBuf>,
}

impl CameraSim {
    /// `sim` and the options, as the camera parses them.
    pub fn argv(&self) -> Vec<String> {
        let mut a = vec![
            "sim".to_owned(),
            "--scenario".to_owned(),
            self.scenario.display().to_string(),
            "--clock".to_owned(),
            self.clock.to_string(),
        ];
        opt(&mut a, "--steps", self.steps);
        flag(&mut a, "--wait-start", self.wait_start);
        opt(&mut a, "--rendered", path(&self.rendered));
        a
    }
}

/// `camera-localizer run` on a V4L2 camera: its config and device (the camera parses the
/// device among its frame sources).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraDevice {
    pub config: PathBuf,
    pub device: PathBuf,
}

impl CameraDevice {
    /// `run` and the options, as the camera parses them.
    pub fn argv(&self) -> Vec<String> {
        vec![
            "run".to_owned(),
            "--config".to_owned(),
            self.config.display().to_string(),
            "--device".to_owned(),
            self.device.display().to_string(),
        ]
    }
}

/// `recorder record`: where the run is written and what it ran.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct RecorderRecord {
    /// Output file (with --split-*: <stem>-000.mcap, <stem>-001.mcap, ...).
    #[arg(long)]
    pub out: PathBuf,
    /// Also write a Rerun recording here.
    #[arg(long)]
    pub rrd: Option<PathBuf>,
    /// Also start a Rerun viewer (the `rerun` program on PATH) and stream to it.
    #[arg(long)]
    pub rerun_spawn: bool,
    /// Scenario (TOML) of the run: stored in the metadata; gives Rerun the formation edges,
    /// the input limits and f_d.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// design.json of `design`, stored in the metadata.
    #[arg(long)]
    pub design: Option<PathBuf>,
    /// The method of Table I the controllers run, stored in the metadata (so that
    /// `fleet resim` and `fleet report` need not be told).
    #[arg(long, value_enum, ignore_case = true)]
    pub method: Option<Method>,
    /// Publish the ROS 2 face on this ROS_DOMAIN_ID (0 to 232), as a node `adrfc` through
    /// rmw_zenoh's wire format; default: the manifest's `[ros2]`, else the scenario's, else
    /// off.
    #[arg(long, value_name = "DOMAIN", value_parser = clap::value_parser!(u32).range(0..=i64::from(crate::config::MAX_ROS2_DOMAIN)))]
    pub ros2: Option<u32>,
    /// With --ros2: robot i's topics are under /<PREFIX><i>.
    #[arg(long, value_name = "PREFIX", requires = "ros2")]
    pub ros2_prefix: Option<String>,
    #[command(flatten)]
    pub views: ViewArgs,
}

/// The recorder's browser views (`recorder record`, `recorder replay`, `fleet up`).
#[derive(Debug, Clone, Copy, Default, PartialEq, clap::Args)]
pub struct ViewArgs {
    /// Serve the Rerun web viewer here (HTTP; default 127.0.0.1:9090, 0.0.0.0:9090 for the
    /// LAN), with a live stream of the .rrd's entities and blueprint on --web-grpc-port: a
    /// read-only view for any browser that reaches the address.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = DEFAULT_WEB)]
    pub web: Option<std::net::SocketAddr>,
    /// With --web: the port of the viewer's gRPC stream (default 9876), on --web's address.
    #[arg(long, value_name = "PORT", requires = "web")]
    pub web_grpc_port: Option<u16>,
    /// With the web viewer served: the history its gRPC stream keeps for viewers that join
    /// late (MiB; default 64, at least 16, under a quarter of --web-viewer-memory-mb): the
    /// blueprint and the arena always, then the newest data that fits.
    #[arg(long, value_name = "MIB", value_parser = clap::value_parser!(u64).range(16..))]
    pub web_memory_mb: Option<u64>,
    /// With the web viewer served: each entity is sent at most this many times a second
    /// (default 10; 0: every message; the .rrd keeps all). A viewer that cannot keep up with
    /// the stream grows without bound: this is what bounds its input.
    #[arg(long, value_name = "HZ", value_parser = rate)]
    pub web_hz: Option<f64>,
    /// With the web viewer served: the most the page keeps before it drops its oldest data
    /// (MiB; default 1024), when the browser has no setting of its own. The page reloads
    /// itself once the viewer's heap passes four fifths of it.
    #[arg(long, value_name = "MIB", value_parser = clap::value_parser!(u64).range(64..))]
    pub web_viewer_memory_mb: Option<u64>,
    /// Serve the stream over the Foxglove WebSocket protocol here (default 127.0.0.1:8765):
    /// the MCAP file's channels and schemas, read-only.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = DEFAULT_FOXGLOVE)]
    pub foxglove: Option<std::net::SocketAddr>,
    /// With Foxglove served: messages queued per client (default 1024); a slow client's
    /// oldest are dropped, and counted.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    pub foxglove_backlog: Option<u64>,
    /// With Foxglove served: at most this many camera images per second per camera (default
    /// 2; 0: all).
    #[arg(long, value_name = "HZ", value_parser = rate)]
    pub foxglove_image_hz: Option<f64>,
}

/// The fields of `v` out of the ranges the command line allows: (field, why).
pub fn view_problems(v: &ViewArgs) -> Vec<(&'static str, String)> {
    let mut out = Vec::new();
    // Rerun keeps no history at all, not even the blueprint, with a limit of 0.
    if v.web_memory_mb.is_some_and(|m| m < 16) {
        out.push(("web_memory_mb", "at least 16 (MiB)".to_owned()));
    }
    if v.web_viewer_memory_mb.is_some_and(|m| m < 64) {
        out.push(("web_viewer_memory_mb", "at least 64 (MiB)".to_owned()));
    }
    if v.foxglove_backlog
        .is_some_and(|n| !(1..=1_000_000).contains(&n))
    {
        out.push(("foxglove_backlog", "1 to 1 000 000 messages".to_owned()));
    }
    if let Some(h) = v.foxglove_image_hz {
        if let Err(why) = rate(&h.to_string()) {
            out.push(("foxglove_image_hz", why));
        }
    }
    if let Some(h) = v.web_hz {
        if let Err(why) = rate(&h.to_string()) {
            out.push(("web_hz", why));
        }
    }
    out
}

/// A rate: finite, not negative.
fn rate(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(x) if x.is_finite() && x >= 0.0 => Ok(x),
        _ => Err(format!("{s:?} is not a rate (a number of Hz, 0 or more)")),
    }
}

/// The server-side history of the web viewer's stream without --web-memory-mb (MiB). A viewer
/// that joins (or a page that reloads) takes in the whole history at once, and decodes it to
/// several times its size: 256 MiB of it took a page to its 1 GiB limit within 15 s.
pub const DEFAULT_WEB_MEMORY_MB: u64 = 64;
/// What the page keeps without --web-viewer-memory-mb (MiB); the page reloads itself at four
/// fifths of it (`recorder::page::reload_at`).
pub const DEFAULT_WEB_VIEWER_MEMORY_MB: u64 = 1024;
/// Updates per second of each entity to the web viewer without --web-hz: half the camera's
/// 20 Hz, which a software-rendered viewer on a 2-core machine could not keep up with.
pub const DEFAULT_WEB_HZ: f64 = 10.0;
/// A Foxglove client's backlog without --foxglove-backlog (the crate's own default).
pub const DEFAULT_FOXGLOVE_BACKLOG: u64 = 1024;
/// Camera images per second per camera to Foxglove without --foxglove-image-hz.
pub const DEFAULT_FOXGLOVE_IMAGE_HZ: f64 = 2.0;

impl ViewArgs {
    /// The options, as the recorder parses them.
    pub fn argv(&self) -> Vec<String> {
        let mut a = Vec::new();
        opt(&mut a, "--web", self.web.map(|w| w.to_string()));
        opt(
            &mut a,
            "--web-grpc-port",
            self.web.and(self.web_grpc_port).map(|p| p.to_string()),
        );
        opt(
            &mut a,
            "--web-memory-mb",
            self.web_memory_mb.map(|m| m.to_string()),
        );
        opt(&mut a, "--web-hz", self.web_hz.map(|h| h.to_string()));
        opt(
            &mut a,
            "--web-viewer-memory-mb",
            self.web_viewer_memory_mb.map(|m| m.to_string()),
        );
        opt(&mut a, "--foxglove", self.foxglove.map(|w| w.to_string()));
        opt(
            &mut a,
            "--foxglove-backlog",
            self.foxglove_backlog.map(|n| n.to_string()),
        );
        opt(
            &mut a,
            "--foxglove-image-hz",
            self.foxglove_image_hz.map(|h| h.to_string()),
        );
        a
    }

    /// Each option of `self`, else `other`'s (the command line over the manifest).
    pub fn or(self, other: ViewArgs) -> ViewArgs {
        ViewArgs {
            web: self.web.or(other.web),
            web_grpc_port: self.web_grpc_port.or(other.web_grpc_port),
            web_memory_mb: self.web_memory_mb.or(other.web_memory_mb),
            web_hz: self.web_hz.or(other.web_hz),
            web_viewer_memory_mb: self.web_viewer_memory_mb.or(other.web_viewer_memory_mb),
            foxglove: self.foxglove.or(other.foxglove),
            foxglove_backlog: self.foxglove_backlog.or(other.foxglove_backlog),
            foxglove_image_hz: self.foxglove_image_hz.or(other.foxglove_image_hz),
        }
    }
}

/// The host a browser reaches a view bound to `addr` at: 127.0.0.1 for a loopback bind, this
/// machine's name for an unspecified one (`0.0.0.0`: any host on the LAN may look), else the
/// address (IPv6 in brackets).
pub fn view_host(addr: std::net::SocketAddr) -> String {
    let ip = addr.ip();
    if ip.is_loopback() {
        "127.0.0.1".into()
    } else if ip.is_unspecified() {
        std::fs::read_to_string("/proc/sys/kernel/hostname")
            .ok()
            .map(|h| h.trim().to_owned())
            .filter(|h| !h.is_empty())
            .unwrap_or_else(|| "127.0.0.1".into())
    } else if ip.is_ipv6() {
        format!("[{ip}]")
    } else {
        ip.to_string()
    }
}

/// The web viewer's URL: the page at `addr`, told where its gRPC stream is (`+` written
/// `%2B`, which the page would read as a space).
pub fn web_url(addr: std::net::SocketAddr, grpc_port: u16) -> String {
    let host = view_host(addr);
    format!(
        "http://{host}:{}/?url=rerun%2Bhttp://{host}:{grpc_port}/proxy",
        addr.port()
    )
}

/// `--web` without an address: loopback only.
pub const DEFAULT_WEB: &str = "127.0.0.1:9090";
/// The web viewer's gRPC stream, Rerun's default port.
pub const DEFAULT_WEB_GRPC_PORT: u16 = 9876;
/// `--foxglove` without an address: loopback only, Foxglove's default port.
pub const DEFAULT_FOXGLOVE: &str = "127.0.0.1:8765";

impl RecorderRecord {
    /// The ROS 2 face these options ask for: --ros2 (and --ros2-prefix), else `scenario`'s.
    pub fn ros2_face(
        &self,
        scenario: Option<&crate::config::Scenario>,
    ) -> Option<crate::config::Ros2Params> {
        match self.ros2 {
            Some(domain_id) => Some(crate::config::Ros2Params {
                domain_id,
                prefix: self
                    .ros2_prefix
                    .clone()
                    .unwrap_or_else(|| crate::config::DEFAULT_ROS2_PREFIX.into()),
            }),
            None => scenario.and_then(|s| s.ros2.clone()),
        }
    }

    /// `record` and the options, as the recorder parses them.
    pub fn argv(&self) -> Vec<String> {
        let mut a = vec![
            "record".to_owned(),
            "--out".to_owned(),
            self.out.display().to_string(),
        ];
        opt(&mut a, "--rrd", path(&self.rrd));
        flag(&mut a, "--rerun-spawn", self.rerun_spawn);
        opt(&mut a, "--scenario", path(&self.scenario));
        opt(&mut a, "--design", path(&self.design));
        opt(&mut a, "--method", self.method.map(|m| m.name()));
        opt(&mut a, "--ros2", self.ros2.map(|d| d.to_string()));
        opt(&mut a, "--ros2-prefix", self.ros2_prefix.clone());
        a.extend(self.views.argv());
        a
    }
}

#[cfg(test)]
mod view_tests {
    use super::*;

    #[test]
    fn view_urls_name_a_host_a_browser_can_reach() {
        let at = |s: &str| s.parse::<std::net::SocketAddr>().unwrap();
        assert_eq!(
            web_url(at("127.0.0.1:9090"), 9876),
            "http://127.0.0.1:9090/?url=rerun%2Bhttp://127.0.0.1:9876/proxy"
        );
        assert_eq!(view_host(at("192.168.50.1:9090")), "192.168.50.1");
        assert_eq!(view_host(at("[fd00::1]:9090")), "[fd00::1]");
        // An unspecified bind is reached by the machine's name, never as 0.0.0.0.
        let any = view_host(at("0.0.0.0:9090"));
        assert!(!any.is_empty() && any != "0.0.0.0", "{any}");
    }
}
