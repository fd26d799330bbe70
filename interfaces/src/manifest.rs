//! The fleet manifest (`scenarios/lab.toml`): which hosts run which components, how they reach
//! each other over Zenoh, and how the links are secured. From it every component derives its
//! own Zenoh settings (endpoints, TLS files, and for the router the access-control policy), so a
//! deployment is one file copied to every machine.
//!
//! Reading the file (and the scenario it names, and certificates on request) is the only I/O.

use crate::clock::Clock;
use crate::config::{ConfigError, FieldError, Method, Scenario};
use crate::ids::Component;
use crate::keys::Keys;
use crate::net::NetSettings;
use crate::orders::OrderKind;
use serde::Deserialize;
use std::collections::BTreeSet;
use std::net::IpAddr;
use std::path::{Path, PathBuf};

/// How the components reach each other.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Topology {
    /// One Zenoh router on the ground host (held by its `fleet up`); every component is a
    /// client of it. Every link ends at the router, so its access-control policy sees all
    /// traffic: the topology security needs.
    Router,
    /// Every component is a peer listening on an endpoint of its own and connecting to all the
    /// others (no router; unsecured only).
    Peers,
}

/// `[zenoh]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohSection {
    pub topology: Topology,
    /// The router's port (router topology), or the first of the consecutive ports the peers
    /// listen on (peers topology: the launcher on `port`, the n-th component on `port + n`).
    #[serde(default = "default_port")]
    pub port: u16,
    /// Multicast scouting. Off by default: with explicit endpoints nothing needs it, it does not
    /// cross routed networks, and peers that find each other by scouting bypass an
    /// access-control policy held elsewhere.
    #[serde(default)]
    pub scouting: bool,
    /// Seconds a client keeps trying to reach the router when it starts.
    #[serde(default = "default_connect_timeout")]
    pub connect_timeout: f64,
}

fn default_port() -> u16 {
    7447
}

fn default_connect_timeout() -> f64 {
    60.0
}

/// `[security]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Security {
    /// TLS with mutual authentication on every link, and the router's access-control policy.
    #[serde(default)]
    pub enabled: bool,
    /// The folder of the hosts' bundles (`fleet certs` makes them), relative to the manifest's
    /// folder: `<certs>/<host>/` holds `ca.pem`, the deny list `revoked.pem` and the
    /// certificates and keys of that host's identities only, so each host gets its own folder.
    #[serde(default = "default_certs")]
    pub certs: PathBuf,
    /// Operators: `operator-<name>` certificates (`fleet certs` makes one for each name listed),
    /// which may give every order (release, arm, start) from any host, as the ground host's
    /// identity may.
    #[serde(default)]
    pub operators: Vec<String>,
    /// The largest clock offset between hosts the fleet allows (s): `fleet doctor` warns
    /// above it, and bridges take commands valid up to `command_horizon` plus this ahead.
    #[serde(default = "default_clock_offset")]
    pub max_clock_offset: f64,
    /// How far ahead of a bridge's clock a command may be valid (s), before the clock
    /// offset: a command valid further ahead is refused (a replayed or forged one).
    #[serde(default = "default_command_horizon")]
    pub command_horizon: f64,
}

impl Default for Security {
    fn default() -> Self {
        Security {
            enabled: false,
            certs: default_certs(),
            operators: Vec::new(),
            max_clock_offset: default_clock_offset(),
            command_horizon: default_command_horizon(),
        }
    }
}

impl Security {
    /// The bound on a command's validity ahead of a bridge's clock (s).
    pub fn max_command_ahead(&self) -> f64 {
        self.command_horizon + self.max_clock_offset
    }
}

fn default_certs() -> PathBuf {
    PathBuf::from("certs")
}

fn default_clock_offset() -> f64 {
    0.1
}

fn default_command_horizon() -> f64 {
    1.0
}

/// `[mavlink]`: what `fleet mavlink --manifest` lets a ground station do.
#[derive(Debug, Clone, PartialEq, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct MavlinkSection {
    /// Whether a ground station may release the e-stop and arm bases. Off by default: over
    /// MAVLink it may engage the e-stop and disarm only.
    #[serde(default)]
    pub allow_release_and_arm: bool,
    /// The signing key's passphrase file (`fleet certs` makes it), relative to the manifest's
    /// folder; default `<certs>/<ground>/mavlink.key`.
    #[serde(default)]
    pub key: Option<PathBuf>,
}

/// Where the camera localiser's frames come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum CameraSource {
    /// The scenario's simulated camera (true poses plus `[camera]` noise).
    #[default]
    Sim,
    /// The true poses rendered through `config` and localised by the AprilTag pipeline.
    Rendered,
    /// A V4L2 camera (`device`) through `config`.
    Device,
}

/// One component on a host, with its options.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum ComponentSpec {
    RobotBridge {
        robot: u16,
        /// The Kobuki's serial port; none: a simulated base.
        #[serde(default)]
        serial: Option<String>,
        /// The watchdog (s): the base stops when no valid command came for this long.
        #[serde(default)]
        cmd_timeout: Option<f64>,
    },
    Controller {
        robot: u16,
        /// The step deadline as a fraction of Ts (real time).
        #[serde(default)]
        deadline: Option<f64>,
    },
    CameraLocalizer {
        #[serde(default)]
        source: CameraSource,
        /// The camera config (rendered, device), relative to the manifest's folder.
        #[serde(default)]
        config: Option<PathBuf>,
        /// The V4L2 device (device source).
        #[serde(default)]
        device: Option<String>,
    },
    Recorder {
        /// Also write a Rerun `.rrd` next to the MCAP file.
        #[serde(default = "yes")]
        rrd: bool,
        /// Serve the Rerun web viewer at this address (`"0.0.0.0:9090"`: any host on the LAN
        /// may look); none: not served.
        #[serde(default)]
        web: Option<std::net::SocketAddr>,
        /// The web viewer's gRPC stream port (default 9876).
        #[serde(default)]
        web_grpc_port: Option<u16>,
        /// The history the stream keeps for late viewers, MiB (default 64, at least 16).
        #[serde(default)]
        web_memory_mb: Option<u64>,
        /// What the page keeps, MiB (default 1024, at least 64).
        #[serde(default)]
        web_viewer_memory_mb: Option<u64>,
        /// Updates per second of each entity to the web viewer (default 10; 0: all).
        #[serde(default)]
        web_hz: Option<f64>,
        /// Serve the Foxglove WebSocket view at this address; none: not served.
        #[serde(default)]
        foxglove: Option<std::net::SocketAddr>,
        /// Messages queued per Foxglove client (default 1024, 1 to 1 000 000).
        #[serde(default)]
        foxglove_backlog: Option<u64>,
        /// Camera images per second per camera to Foxglove (default 2; 0: all).
        #[serde(default)]
        foxglove_image_hz: Option<f64>,
    },
}

fn yes() -> bool {
    true
}

impl ComponentSpec {
    /// A recorder entry's browser views (None for other components).
    pub fn recorder_views(&self) -> Option<crate::launch::ViewArgs> {
        match *self {
            ComponentSpec::Recorder {
                web,
                web_grpc_port,
                web_memory_mb,
                web_viewer_memory_mb,
                web_hz,
                foxglove,
                foxglove_backlog,
                foxglove_image_hz,
                ..
            } => Some(crate::launch::ViewArgs {
                web,
                web_grpc_port,
                web_memory_mb,
                web_hz,
                web_viewer_memory_mb,
                foxglove,
                foxglove_backlog,
                foxglove_image_hz,
            }),
            _ => None,
        }
    }

    pub fn component(&self) -> Component {
        match self {
            ComponentSpec::RobotBridge { .. } => Component::RobotBridge,
            ComponentSpec::Controller { .. } => Component::Controller,
            ComponentSpec::CameraLocalizer { .. } => Component::CameraLocalizer,
            ComponentSpec::Recorder { .. } => Component::Recorder,
        }
    }

    /// The system id of its liveliness token and telemetry: the robot, or 0.
    pub fn system(&self) -> u16 {
        match self {
            ComponentSpec::RobotBridge { robot, .. } | ComponentSpec::Controller { robot, .. } => {
                *robot
            }
            _ => 0,
        }
    }

    /// Its name in `fleet up`'s messages and log files: `controller-3`, `robot-bridge-3`,
    /// `camera-localizer`, `recorder`.
    pub fn process_name(&self) -> String {
        match self {
            ComponentSpec::RobotBridge { robot, .. } => format!("robot-bridge-{robot}"),
            ComponentSpec::Controller { robot, .. } => format!("controller-{robot}"),
            ComponentSpec::CameraLocalizer { .. } => "camera-localizer".into(),
            ComponentSpec::Recorder { .. } => "recorder".into(),
        }
    }

    pub fn identity(&self) -> Identity {
        Identity {
            component: self.component(),
            system: self.system().to_string(),
        }
    }
}

/// `[[hosts]]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Host {
    pub name: String,
    /// The address the others reach it at.
    pub address: IpAddr,
    #[serde(default)]
    pub components: Vec<ComponentSpec>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
struct ManifestFile {
    name: String,
    scenario: PathBuf,
    #[serde(default)]
    design: Option<PathBuf>,
    #[serde(default = "default_method")]
    method: String,
    #[serde(default = "default_clock")]
    clock: String,
    #[serde(default)]
    steps: Option<u64>,
    #[serde(default = "default_namespace")]
    namespace: String,
    ground: String,
    #[serde(default = "default_out")]
    out: PathBuf,
    zenoh: ZenohSection,
    #[serde(default)]
    security: Security,
    #[serde(default)]
    mavlink: MavlinkSection,
    /// The ROS 2 face; none: the scenario's `[ros2]`, if any.
    #[serde(default)]
    ros2: Option<crate::config::Ros2Params>,
    hosts: Vec<Host>,
}

fn default_method() -> String {
    "ADRFC".into()
}
fn default_clock() -> String {
    "realtime".into()
}
fn default_namespace() -> String {
    crate::keys::DEFAULT_NAMESPACE.into()
}
fn default_out() -> PathBuf {
    PathBuf::from("out/lab")
}

/// Who holds a session, and the common name of its certificate: `<component>-<system>`, where
/// the system is the robot id for controllers and bridges, 0 for the camera and the recorder,
/// and the host's name for `fleet` (the launcher, host agents, doctor and operator commands).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Identity {
    pub component: Component,
    pub system: String,
}

impl Identity {
    pub fn fleet(host: &str) -> Identity {
        Identity {
            component: Component::Fleet,
            system: host.to_owned(),
        }
    }

    pub fn common_name(&self) -> String {
        format!("{}-{}", self.component.as_str(), self.system)
    }

    /// In words, for messages: "robot 3's controller", "the recorder", "fleet on host ground".
    pub fn describe(&self) -> String {
        match self.component {
            Component::Controller => format!("robot {}'s controller", self.system),
            Component::RobotBridge => format!("robot {}'s bridge", self.system),
            Component::CameraLocalizer => "the camera localiser".into(),
            Component::Recorder => "the recorder".into(),
            Component::Fleet => format!("fleet on host {}", self.system),
        }
    }
}

/// A validated manifest, with the scenario it names.
#[derive(Debug, Clone)]
pub struct Manifest {
    pub file: PathBuf,
    pub name: String,
    pub scenario_file: PathBuf,
    pub scenario: Scenario,
    pub design: Option<PathBuf>,
    pub method: Method,
    pub clock: Clock,
    pub steps: Option<u64>,
    pub namespace: String,
    /// The host that runs the launcher (`fleet up --host <ground>`) and, with the router
    /// topology, the router.
    pub ground: String,
    pub out: PathBuf,
    pub zenoh: ZenohSection,
    pub security: Security,
    pub mavlink: MavlinkSection,
    /// The ROS 2 face (the manifest's `[ros2]`, else the scenario's): the recorder publishes
    /// it, and the access-control policy lets the recorder alone put on its keys.
    pub ros2: Option<crate::config::Ros2Params>,
    pub hosts: Vec<Host>,
}

/// The files of a TLS identity, in its host's bundle.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlsFiles {
    pub ca: PathBuf,
    pub cert: PathBuf,
    pub key: PathBuf,
    /// The deny list (a CRL signed by the CA) of revoked certificates.
    pub crl: PathBuf,
}

/// The endpoint setting (of the patched zenoh-link-tls, vendor/zenoh-link-tls) with which a
/// TLS listener refuses, at the handshake, client certificates revoked by a CRL file.
pub const TLS_REVOCATION_LIST: &str = "revocation_list_file";
/// The endpoint setting with which a TLS client refuses a server whose certificate's common
/// name is not this one (and trusts the given CA only).
pub const TLS_SERVER_COMMON_NAME: &str = "server_common_name";

/// The file name of the MAVLink signing key's passphrase in the ground host's bundle.
pub const MAVLINK_KEY_FILE: &str = "mavlink.key";

/// The file name of the deny list in a bundle.
pub const CRL_FILE: &str = "revoked.pem";

/// What a certificate check found wrong.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CertProblem {
    #[error("{0}: cannot read: {1}")]
    Unreadable(PathBuf, String),
    #[error("{0}: not a PEM certificate: {1}")]
    NotPem(PathBuf, String),
    #[error("{file}: its common name is `{found}`, but {who} needs `{expected}` (a certificate made for another component)")]
    WrongName {
        file: PathBuf,
        found: String,
        expected: String,
        who: String,
    },
    #[error("{file}: not signed by the lab's CA {ca} (issuer `{issuer}`)")]
    NotSigned {
        file: PathBuf,
        ca: PathBuf,
        issuer: String,
    },
    #[error("{file}: not valid now: valid from {from} to {to} (UNIX seconds; now {now})")]
    Expired {
        file: PathBuf,
        from: i64,
        to: i64,
        now: i64,
    },
    #[error("{file}: revoked (serial {serial} is in the deny list {crl}): make a new one with `fleet certs --renew`")]
    Revoked {
        file: PathBuf,
        serial: String,
        crl: PathBuf,
    },
    #[error("{crl}: not a deny list signed by the lab's CA: {why}")]
    BadCrl { crl: PathBuf, why: String },
}

/// A certificate that passed: its common name, when it expires (UNIX seconds) and its serial
/// (`aa:bb:...`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CertInfo {
    pub common_name: String,
    pub not_after: i64,
    pub serial: String,
}

fn field(field: impl Into<String>, message: impl Into<String>) -> FieldError {
    FieldError {
        field: field.into(),
        message: message.into(),
    }
}

impl Manifest {
    /// Reads and validates a manifest and the scenario it names.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Manifest, ConfigError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            file: path.to_owned(),
            source,
        })?;
        let raw: ManifestFile = toml::from_str(&text).map_err(|e| ConfigError::Parse {
            file: path.to_owned(),
            message: e.to_string().trim_end().to_owned(),
        })?;
        let dir = path.parent().unwrap_or(Path::new("."));
        let scenario_file = dir.join(&raw.scenario);
        let scenario = Scenario::from_file(&scenario_file)?;
        Manifest::from_parts(path, dir, raw, scenario_file, scenario)
    }

    fn from_parts(
        file: &Path,
        dir: &Path,
        raw: ManifestFile,
        scenario_file: PathBuf,
        scenario: Scenario,
    ) -> Result<Manifest, ConfigError> {
        let mut errors = Vec::new();
        let method = Method::ALL
            .into_iter()
            .find(|m| m.name().eq_ignore_ascii_case(&raw.method));
        if method.is_none() {
            errors.push(field(
                "method",
                format!("unknown method `{}` (known: ADRFC, CM1..CM6)", raw.method),
            ));
        }
        let clock = raw.clock.parse::<Clock>();
        if let Err(e) = &clock {
            errors.push(field("clock", e.clone()));
        }
        check_settings(&raw, &mut errors);
        if let Some(r) = &raw.ros2 {
            for (f, message) in r.problems() {
                errors.push(field(format!("ros2.{f}"), message));
            }
        }
        if let Some(why) = raw
            .ros2
            .as_ref()
            .or(scenario.ros2.as_ref())
            .and_then(|r| r.clash_with(&raw.namespace))
        {
            errors.push(field("namespace", why));
        }
        check_hosts(&raw, &scenario, &scenario_file, &mut errors);
        if !errors.is_empty() {
            return Err(ConfigError::Invalid {
                file: file.to_owned(),
                errors,
            });
        }
        let ros2 = raw.ros2.clone().or_else(|| scenario.ros2.clone());
        Ok(Manifest {
            file: file.to_owned(),
            name: raw.name,
            scenario_file,
            scenario,
            design: raw.design.map(|d| dir.join(d)),
            method: method.expect("checked above"),
            clock: clock.expect("checked above"),
            steps: raw.steps,
            namespace: raw.namespace,
            ground: raw.ground,
            out: raw.out,
            zenoh: raw.zenoh,
            security: Security {
                certs: dir.join(&raw.security.certs),
                ..raw.security
            },
            mavlink: MavlinkSection {
                key: raw.mavlink.key.map(|k| dir.join(k)),
                ..raw.mavlink
            },
            ros2,
            hosts: raw
                .hosts
                .into_iter()
                .map(|mut h| {
                    for c in &mut h.components {
                        if let ComponentSpec::CameraLocalizer {
                            config: Some(p), ..
                        } = c
                        {
                            *p = dir.join(&*p);
                        }
                    }
                    h
                })
                .collect(),
        })
    }

    pub fn keys(&self) -> Keys {
        Keys::new(self.namespace.clone())
    }

    /// Who may give which order: the ground host's identity and operators every order, robot
    /// hosts engage and disarm only (see `orders`).
    pub fn authority(&self) -> crate::orders::Authority {
        crate::orders::Authority::with_operators(&self.ground, &self.security.operators)
    }

    /// The MAVLink signing key's passphrase file: `[mavlink] key`, or the ground host's bundle's
    /// `mavlink.key`.
    pub fn mavlink_key(&self) -> PathBuf {
        self.mavlink
            .key
            .clone()
            .unwrap_or_else(|| self.bundle_dir(&self.ground).join(MAVLINK_KEY_FILE))
    }

    pub fn host(&self, name: &str) -> Option<&Host> {
        self.hosts.iter().find(|h| h.name == name)
    }

    pub fn host_names(&self) -> String {
        self.hosts
            .iter()
            .map(|h| h.name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// Every component with the host it runs on, in manifest order.
    pub fn components(&self) -> Vec<(&Host, &ComponentSpec)> {
        self.hosts
            .iter()
            .flat_map(|h| h.components.iter().map(move |c| (h, c)))
            .collect()
    }

    /// The component of `identity` and its host.
    pub fn find(&self, id: &Identity) -> Option<(&Host, &ComponentSpec)> {
        self.components()
            .into_iter()
            .find(|(_, c)| c.identity() == *id)
    }

    /// Every identity that needs a certificate: the components, and `fleet-<host>` per host.
    pub fn identities(&self) -> Vec<(Identity, &Host)> {
        let mut v: Vec<(Identity, &Host)> = self
            .hosts
            .iter()
            .map(|h| (Identity::fleet(&h.name), h))
            .collect();
        v.extend(
            self.components()
                .into_iter()
                .map(|(h, c)| (c.identity(), h)),
        );
        v
    }

    /// The address of `host`, or the loopback address when the whole fleet runs on one
    /// machine.
    fn address(&self, host: &Host, one_machine: bool) -> String {
        if one_machine {
            "127.0.0.1".into()
        } else {
            match host.address {
                IpAddr::V4(a) => a.to_string(),
                IpAddr::V6(a) => format!("[{a}]"),
            }
        }
    }

    fn proto(&self) -> &'static str {
        if self.security.enabled {
            "tls"
        } else {
            "tcp"
        }
    }

    fn ground_host(&self) -> &Host {
        self.host(&self.ground).expect("validated")
    }

    /// The router's endpoint (router topology), e.g. `tls/10.42.0.1:7447`.
    pub fn router_endpoint(&self, one_machine: bool) -> String {
        format!(
            "{}/{}:{}",
            self.proto(),
            self.address(self.ground_host(), one_machine),
            self.zenoh.port
        )
    }

    /// Where each listening session is reached, with who listens there: the router, or (peers
    /// topology) the launcher and every component.
    pub fn endpoints(&self, one_machine: bool) -> Vec<(Identity, String)> {
        match self.zenoh.topology {
            Topology::Router => vec![(
                Identity::fleet(&self.ground),
                self.router_endpoint(one_machine),
            )],
            Topology::Peers => {
                let mut v = vec![(
                    Identity::fleet(&self.ground),
                    format!(
                        "tcp/{}:{}",
                        self.address(self.ground_host(), one_machine),
                        self.zenoh.port
                    ),
                )];
                for (n, (h, c)) in self.components().into_iter().enumerate() {
                    let port = u32::from(self.zenoh.port) + 1 + n as u32;
                    v.push((
                        c.identity(),
                        format!("tcp/{}:{port}", self.address(h, one_machine)),
                    ));
                }
                v
            }
        }
    }

    /// The host `id` runs on (the ground host for an identity no host runs).
    pub fn host_of(&self, id: &Identity) -> &str {
        match id.component {
            Component::Fleet => self
                .host(&id.system)
                .map_or(self.ground.as_str(), |h| h.name.as_str()),
            _ => self
                .find(id)
                .map_or(self.ground.as_str(), |(h, _)| h.name.as_str()),
        }
    }

    /// The bundle folder of a host: `<certs>/<host>/`.
    pub fn bundle_dir(&self, host: &str) -> PathBuf {
        self.security.certs.join(host)
    }

    /// The bundle folder of an operator: `<certs>/operator-<name>/`.
    pub fn operator_dir(&self, name: &str) -> PathBuf {
        self.security
            .certs
            .join(format!("{}{name}", crate::orders::OPERATOR_PREFIX))
    }

    /// The files of common name `cn` in bundle `dir`.
    pub fn files_in(dir: &Path, cn: &str) -> TlsFiles {
        TlsFiles {
            ca: dir.join("ca.pem"),
            cert: dir.join(format!("{cn}.pem")),
            key: dir.join(format!("{cn}.key")),
            crl: dir.join(CRL_FILE),
        }
    }

    /// The certificate files of `id`, in its host's bundle.
    pub fn tls_files(&self, id: &Identity) -> TlsFiles {
        Manifest::files_in(&self.bundle_dir(self.host_of(id)), &id.common_name())
    }

    /// The certificate files of operator `name`.
    pub fn operator_files(&self, name: &str) -> TlsFiles {
        Manifest::files_in(
            &self.operator_dir(name),
            &format!("{}{name}", crate::orders::OPERATOR_PREFIX),
        )
    }

    /// Checks `id`'s certificate file: PEM, signed by the lab's CA, valid at `now` (UNIX
    /// seconds), made for `id` (its common name), and not in the bundle's deny list.
    pub fn check_certificate(&self, id: &Identity, now: i64) -> Result<CertInfo, CertProblem> {
        check_files(&self.tls_files(id), &id.common_name(), &id.describe(), now)
    }

    /// The Zenoh settings of the session `id` opens: its mode and endpoints, with security its
    /// TLS files (checked first: a certificate that is not `id`'s own is refused here), and for
    /// the launcher with the router topology the router's listener and access-control policy.
    /// `one_machine`: every host's address is replaced by 127.0.0.1.
    pub fn net_settings(
        &self,
        id: &Identity,
        one_machine: bool,
        now: i64,
    ) -> Result<NetSettings, String> {
        self.settings(id, false, one_machine, now)
    }

    /// The settings of the launcher (`fleet up` on the ground host): with the router topology
    /// its session is the router, with the access-control policy.
    pub fn launcher_settings(&self, one_machine: bool, now: i64) -> Result<NetSettings, String> {
        self.settings(&Identity::fleet(&self.ground), true, one_machine, now)
    }

    /// The settings of an operator's session (`fleet estop --operator NAME`): a client of the
    /// router with the `operator-<name>` certificate.
    pub fn operator_settings(
        &self,
        name: &str,
        one_machine: bool,
        now: i64,
    ) -> Result<NetSettings, String> {
        if !self.security.operators.iter().any(|o| o == name) {
            return Err(format!(
                "{}: no operator `{name}` in [security] operators ({})",
                self.file.display(),
                self.security.operators.join(", ")
            ));
        }
        let cn = format!("{}{name}", crate::orders::OPERATOR_PREFIX);
        let mut s = self.client_settings(one_machine);
        if self.security.enabled {
            let f = self.operator_files(name);
            check_files(&f, &cn, &format!("operator {name}"), now)
                .map_err(|e| format!("refusing to start operator {name}'s session: {e}"))?;
            self.tls(&mut s, &f, false, one_machine);
        }
        Ok(s)
    }

    /// A client of the router (router topology), or a peer connecting to every listener.
    fn client_settings(&self, one_machine: bool) -> NetSettings {
        let mut s = NetSettings {
            multicast: self.zenoh.scouting,
            ..NetSettings::default()
        };
        match self.zenoh.topology {
            Topology::Router => {
                s.mode = "client".into();
                s.listen = Vec::new();
                s.connect = vec![self.router_endpoint(one_machine)];
                s.extra.push((
                    "connect/timeout_ms".into(),
                    format!("{}", (self.zenoh.connect_timeout * 1e3).round() as i64),
                ));
            }
            Topology::Peers => {
                s.mode = "peer".into();
                s.listen = Vec::new();
                s.connect = self
                    .endpoints(one_machine)
                    .into_iter()
                    .map(|(_, e)| e)
                    .collect();
            }
        }
        s
    }

    fn settings(
        &self,
        id: &Identity,
        launcher: bool,
        one_machine: bool,
        now: i64,
    ) -> Result<NetSettings, String> {
        if id.component == Component::Fleet {
            if self.host(&id.system).is_none() {
                return Err(format!(
                    "{}: no host `{}` (hosts: {})",
                    self.file.display(),
                    id.system,
                    self.host_names()
                ));
            }
        } else if self.find(id).is_none() {
            return Err(format!(
                "{}: no host runs {} ({})",
                self.file.display(),
                id.describe(),
                id.common_name()
            ));
        }
        let endpoints = self.endpoints(one_machine);
        let mut s = self.client_settings(one_machine);
        match self.zenoh.topology {
            Topology::Router if launcher => {
                s.mode = "router".into();
                s.listen = vec![self.router_endpoint(one_machine)];
                s.connect = Vec::new();
                s.extra.clear();
            }
            Topology::Router => {}
            Topology::Peers => {
                // Fleet sessions other than the launcher (operator commands, host agents, the
                // doctor) only connect.
                s.listen = endpoints
                    .iter()
                    .filter(|(who, _)| who == id && (launcher || id.component != Component::Fleet))
                    .map(|(_, e)| e.clone())
                    .collect();
                s.connect = endpoints
                    .iter()
                    .filter(|(who, _)| {
                        !(who == id && (launcher || id.component != Component::Fleet))
                    })
                    .map(|(_, e)| e.clone())
                    .collect();
            }
        }
        if self.security.enabled {
            self.check_certificate(id, now)
                .map_err(|e| format!("refusing to start {}: {e}", id.describe()))?;
            let f = self.tls_files(id);
            self.tls(&mut s, &f, launcher, one_machine);
            if launcher {
                s.extra
                    .push(("access_control".into(), self.access_control().to_string()));
            }
        }
        Ok(s)
    }

    /// The TLS settings of a session with the files `f`: mutual TLS; the router lists its
    /// certificate and refuses the deny list's at the handshake; a client pins the router's
    /// common name (`fleet-<ground>`) besides its address, and trusts the lab's CA only.
    fn tls(&self, s: &mut NetSettings, f: &TlsFiles, launcher: bool, one_machine: bool) {
        let p = |k: &str, v: &Path| {
            (
                format!("transport/link/tls/{k}"),
                serde_json::Value::String(v.display().to_string()).to_string(),
            )
        };
        s.extra.push(p("root_ca_certificate", &f.ca));
        s.extra
            .push(("transport/link/tls/enable_mtls".into(), "true".into()));
        if launcher {
            s.extra.push(p("listen_certificate", &f.cert));
            s.extra.push(p("listen_private_key", &f.key));
            if f.crl.exists() {
                let ep = self.router_endpoint(one_machine);
                s.listen = vec![format!("{ep}#{}={}", TLS_REVOCATION_LIST, f.crl.display())];
            }
        } else {
            s.extra.push(p("connect_certificate", &f.cert));
            s.extra.push(p("connect_private_key", &f.key));
            if self.zenoh.topology == Topology::Router {
                let mut ep = format!(
                    "{}#{}={}",
                    self.router_endpoint(one_machine),
                    TLS_SERVER_COMMON_NAME,
                    Identity::fleet(&self.ground).common_name()
                );
                // A revoked router certificate is refused by its clients too.
                if f.crl.exists() {
                    ep.push_str(&format!(";{}={}", TLS_REVOCATION_LIST, f.crl.display()));
                }
                s.connect = vec![ep];
            }
        }
        // A link whose certificate expires is closed, not kept.
        s.extra.push((
            "transport/link/tls/close_link_on_expiration".into(),
            "true".into(),
        ));
    }

    /// The router's access-control policy (Zenoh's `access_control` section): everything is
    /// denied but what each certificate's role needs.
    ///
    /// - robot i's controller publishes robot i's `cmd`, `plan`, `state`, `trace`, its events
    ///   and its own telemetry (`.../telemetry/*/controller`), and reads robot i's `pose`, the
    ///   camera's frame of every pose (`robot/0/poses`, for its safety filter) and its
    ///   neighbours' `plan`;
    /// - robot i's bridge publishes robot i's `odom`, `truth`, events and its own telemetry,
    ///   and reads robot i's `cmd` and the fleet's orders;
    /// - the camera alone publishes `pose` and `poses` (and its events and images); the simulated camera
    ///   reads `truth` and the start signal;
    /// - the recorder reads everything and publishes its own telemetry;
    /// - `fleet-<ground>` (the launcher, operator commands, the MAVLink gateway on the ground
    ///   host) and `operator-<name>` publish every order under their own name
    ///   (`fleet/order/<cn>/*`), the launcher its telemetry; every other `fleet-<host>` (host
    ///   agents, the doctor, operator commands on a robot computer) may publish its own
    ///   `engage` and `disarm` only. All of them read telemetry, poses, odometry and events.
    ///
    /// - with `[ros2]`, the recorder alone puts on the ROS 2 domain's keys (`<domain>/**`) and
    ///   declares its tokens (`@ros2_lv/<domain>/**`); operators (ROS 2 tools on the LAN) read
    ///   them and watch the tokens, and declare none. No identity's grant reads a ROS 2 key
    ///   into the stack.
    ///
    /// Every identity may declare its own liveliness tokens and watch everyone's: declarations
    /// carry key names only, and the launcher's go/no-go and the controllers' `--wait-for` need
    /// them.
    pub fn access_control(&self) -> serde_json::Value {
        use serde_json::json;
        let mut p = Policy::new(self.keys().namespace());
        let ros2 = self.ros2.as_ref().map(|r| Ros2Keys::of(r.domain_id));
        for (id, _) in self.identities() {
            let mut g = self.grant(&id);
            // The ROS 2 face is the recorder's: it alone puts on the domain's keys.
            if let (Some(r), Component::Recorder) = (&ros2, id.component) {
                g.publish.push(r.data.clone());
                g.tokens.push(r.tokens.clone());
                g.watch = vec![r.data.clone(), r.tokens.clone()];
            }
            p.add(id.common_name(), g);
        }
        for o in &self.security.operators {
            let cn = format!("{}{o}", crate::orders::OPERATOR_PREFIX);
            let mut g = Grant {
                publish: vec![format!("{}/fleet/order/{cn}/*", p.ns)],
                read: self.fleet_reads(),
                tokens: Vec::new(),
                watch: Vec::new(),
            };
            // ROS 2 tools on the LAN hold an operator's certificate: they read the face and
            // its graph, and put nothing there. Their own nodes' tokens are refused too: the
            // policy cannot tell a token of their own from one posing as the face's node.
            if let Some(r) = &ros2 {
                g.read.push(r.data.clone());
                g.watch = vec![r.data.clone(), r.tokens.clone()];
            }
            p.add(cn, g);
        }
        json!({
            "enabled": true,
            "default_permission": "deny",
            "rules": p.rules,
            "subjects": p.subjects,
            "policies": p.policies,
        })
    }

    /// What the launcher, operators and host agents read.
    fn fleet_reads(&self) -> Vec<String> {
        let k = self.keys();
        ["telemetry/**", "pose", "odom", "event", "controller/event"]
            .iter()
            .map(|s| format!("{}/robot/*/{s}", k.namespace()))
            .collect()
    }

    /// What identity `id` may publish, read and declare as tokens (see
    /// [`Manifest::access_control`]).
    fn grant(&self, id: &Identity) -> Grant {
        let k = self.keys();
        let ns = k.namespace().to_owned();
        let r = |id: &str, s: &str| format!("{ns}/robot/{id}/{s}");
        let cn = id.common_name();
        let sys = id.system.clone();
        let own =
            |streams: &[&str]| -> Vec<String> { streams.iter().map(|s| r(&sys, s)).collect() };
        match id.component {
            Component::Controller => {
                let robot: u16 = sys.parse().unwrap_or(0);
                let mut publish = own(&[
                    "cmd",
                    "plan",
                    "state",
                    "trace",
                    "controller/event",
                    "fault/event",
                    "telemetry/*/controller",
                ]);
                publish.sort();
                let read = [r(&sys, "pose"), r("0", "poses")]
                    .into_iter()
                    .chain(
                        self.scenario
                            .neighbours(robot)
                            .into_iter()
                            .map(|j| r(&j.to_string(), "plan")),
                    )
                    .collect();
                Grant {
                    watch: Vec::new(),
                    publish,
                    read,
                    tokens: vec![
                        format!("{ns}/alive/{sys}/controller"),
                        format!("{ns}/ready/{sys}/controller"),
                    ],
                }
            }
            Component::RobotBridge => Grant {
                watch: Vec::new(),
                publish: own(&[
                    "odom",
                    "truth",
                    "event",
                    "fault/event",
                    "telemetry/*/robot-bridge",
                ]),
                read: vec![r(&sys, "cmd"), k.orders()],
                tokens: vec![format!("{ns}/alive/{sys}/robot-bridge")],
            },
            Component::CameraLocalizer => Grant {
                watch: Vec::new(),
                publish: vec![
                    r("*", "pose"),
                    r("0", "poses"),
                    r("*", "camera/event"),
                    r("*", "fault/event"),
                    format!("{ns}/camera/*/image"),
                    r("0", "telemetry/*/camera-localizer"),
                ],
                read: vec![r("*", "truth"), k.orders_of(OrderKind::Start)],
                tokens: vec![format!("{ns}/alive/0/camera-localizer")],
            },
            Component::Recorder => Grant {
                watch: Vec::new(),
                publish: vec![r("0", "telemetry/*/recorder")],
                read: vec![k.everything()],
                tokens: vec![format!("{ns}/alive/0/recorder")],
            },
            // The MAVLink gateway shows positions and events besides telemetry.
            Component::Fleet if sys == self.ground => Grant {
                watch: Vec::new(),
                publish: vec![
                    format!("{ns}/fleet/order/{cn}/*"),
                    r("0", "telemetry/*/fleet"),
                ],
                read: self.fleet_reads(),
                tokens: Vec::new(),
            },
            Component::Fleet => Grant {
                watch: Vec::new(),
                publish: [OrderKind::Engage, OrderKind::Disarm]
                    .iter()
                    .map(|o| k.order(&cn, *o))
                    .collect(),
                read: self.fleet_reads(),
                tokens: Vec::new(),
            },
        }
    }
}

/// One identity's part of the access-control policy.
struct Grant {
    publish: Vec<String>,
    read: Vec<String>,
    tokens: Vec<String>,
    /// Keys outside the namespace whose liveliness it watches and whose declarations it is
    /// told of (the ROS 2 face's).
    watch: Vec<String>,
}

/// The key expressions of rmw_zenoh's data and liveliness tokens in a ROS 2 domain.
struct Ros2Keys {
    data: String,
    tokens: String,
}

impl Ros2Keys {
    fn of(domain: u32) -> Ros2Keys {
        Ros2Keys {
            data: format!("{domain}/**"),
            tokens: format!("@ros2_lv/{domain}/**"),
        }
    }
}

/// The router's access-control policy being written: a subject per certificate name, its rules
/// and the policy that joins them.
struct Policy {
    ns: String,
    rules: Vec<serde_json::Value>,
    policies: Vec<serde_json::Value>,
    subjects: Vec<serde_json::Value>,
}

impl Policy {
    fn new(ns: &str) -> Policy {
        Policy {
            ns: ns.to_owned(),
            rules: Vec::new(),
            policies: Vec::new(),
            subjects: Vec::new(),
        }
    }

    /// The subject `cn` with its grant: its publications (ingress), its subscriptions (their
    /// declarations in, their data out), its tokens, everyone's liveliness to watch, and the
    /// declarations and replies it may be told of.
    fn add(&mut self, cn: String, g: Grant) {
        use serde_json::json;
        let ns = self.ns.clone();
        let n = self.subjects.len();
        self.subjects
            .push(json!({"id": format!("s{n}"), "cert_common_names": [cn]}));
        let mut ids = Vec::new();
        let mut rule = |messages: serde_json::Value,
                        flows: serde_json::Value,
                        keys: &[String],
                        tag: &str| {
            if keys.is_empty() {
                return;
            }
            let id = format!("r{n}{tag}");
            self.rules.push(json!({"id": id, "permission": "allow", "flows": flows, "messages": messages, "key_exprs": keys}));
            ids.push(id);
        };
        rule(
            json!(["put", "delete"]),
            json!(["ingress"]),
            &g.publish,
            "p",
        );
        rule(
            json!(["declare_subscriber"]),
            json!(["ingress"]),
            &g.read,
            "s",
        );
        rule(json!(["put", "delete"]), json!(["egress"]), &g.read, "r");
        rule(
            json!(["liveliness_token"]),
            json!(["ingress"]),
            &g.tokens,
            "t",
        );
        rule(
            json!(["declare_liveliness_subscriber", "liveliness_query"]),
            json!(["ingress"]),
            &[format!("{ns}/alive/**"), format!("{ns}/ready/**")]
                .into_iter()
                .chain(g.watch.iter().cloned())
                .collect::<Vec<_>>(),
            "l",
        );
        rule(
            json!([
                "liveliness_token",
                "declare_subscriber",
                "declare_queryable",
                "reply"
            ]),
            json!(["egress"]),
            &std::iter::once(format!("{ns}/**"))
                .chain(g.watch.iter().cloned())
                .collect::<Vec<_>>(),
            "d",
        );
        self.policies
            .push(json!({"rules": ids, "subjects": [format!("s{n}")]}));
    }
}

/// Checks a certificate (PEM) against the CA certificate (PEM): signed by it, valid at `now`
/// (UNIX seconds), with `id`'s common name. The file names are only used in messages.
pub fn check_certificate(
    ca_file: &Path,
    ca_pem: &[u8],
    file: &Path,
    pem: &[u8],
    id: &Identity,
    now: i64,
) -> Result<CertInfo, CertProblem> {
    check_named(
        ca_file,
        ca_pem,
        file,
        pem,
        &id.common_name(),
        &id.describe(),
        now,
    )
}

fn der_of(file: &Path, pem: &[u8]) -> Result<Vec<u8>, CertProblem> {
    let (_, p) = x509_parser::pem::parse_x509_pem(pem)
        .map_err(|e| CertProblem::NotPem(file.to_owned(), e.to_string()))?;
    Ok(p.contents)
}

/// As [`check_certificate`], for a common name `cn` (`who` names it in messages).
pub fn check_named(
    ca_file: &Path,
    ca_pem: &[u8],
    file: &Path,
    pem: &[u8],
    cn_expected: &str,
    who: &str,
    now: i64,
) -> Result<CertInfo, CertProblem> {
    use x509_parser::prelude::*;
    let ca_der = der_of(ca_file, ca_pem)?;
    let der = der_of(file, pem)?;
    let (_, ca) = parse_x509_certificate(&ca_der)
        .map_err(|e| CertProblem::NotPem(ca_file.to_owned(), e.to_string()))?;
    let (_, cert) = parse_x509_certificate(&der)
        .map_err(|e| CertProblem::NotPem(file.to_owned(), e.to_string()))?;
    let cn = cert
        .subject()
        .iter_common_name()
        .next()
        .and_then(|c| c.as_str().ok())
        .unwrap_or("")
        .to_owned();
    let signed =
        cert.issuer() == ca.subject() && cert.verify_signature(Some(ca.public_key())).is_ok();
    if !signed {
        return Err(CertProblem::NotSigned {
            file: file.to_owned(),
            ca: ca_file.to_owned(),
            issuer: cert.issuer().to_string(),
        });
    }
    let from = cert.validity().not_before.timestamp();
    let to = cert.validity().not_after.timestamp();
    if now < from || now > to {
        return Err(CertProblem::Expired {
            file: file.to_owned(),
            from,
            to,
            now,
        });
    }
    if cn != cn_expected {
        return Err(CertProblem::WrongName {
            file: file.to_owned(),
            found: cn,
            expected: cn_expected.to_owned(),
            who: who.to_owned(),
        });
    }
    Ok(CertInfo {
        common_name: cn,
        not_after: to,
        serial: cert.raw_serial_as_string(),
    })
}

/// The serials (`aa:bb:...`) a deny list (PEM CRL) revokes, once its signature by the CA is
/// checked.
pub fn revoked_serials(
    crl_file: &Path,
    crl_pem: &[u8],
    ca_pem: &[u8],
) -> Result<Vec<String>, CertProblem> {
    use x509_parser::prelude::*;
    let bad = |why: String| CertProblem::BadCrl {
        crl: crl_file.to_owned(),
        why,
    };
    let (_, p) = parse_x509_pem(crl_pem).map_err(|e| bad(e.to_string()))?;
    let (_, crl) = parse_x509_crl(&p.contents).map_err(|e| bad(e.to_string()))?;
    let ca_der = der_of(Path::new("ca.pem"), ca_pem).map_err(|e| bad(e.to_string()))?;
    let (_, ca) = parse_x509_certificate(&ca_der).map_err(|e| bad(e.to_string()))?;
    crl.verify_signature(ca.public_key())
        .map_err(|e| bad(format!("signature: {e}")))?;
    Ok(crl
        .iter_revoked_certificates()
        .map(|r| r.raw_serial_as_string())
        .collect())
}

/// Checks the files of a bundle: the certificate against the CA (as [`check_named`]) and,
/// when the bundle has one, against the deny list.
pub fn check_files(f: &TlsFiles, cn: &str, who: &str, now: i64) -> Result<CertInfo, CertProblem> {
    let read = |p: &Path| {
        std::fs::read(p).map_err(|e| CertProblem::Unreadable(p.to_owned(), e.to_string()))
    };
    let ca = read(&f.ca)?;
    let cert = read(&f.cert)?;
    let info = check_named(&f.ca, &ca, &f.cert, &cert, cn, who, now)?;
    if f.crl.exists() {
        let crl = read(&f.crl)?;
        if revoked_serials(&f.crl, &crl, &ca)?.contains(&info.serial) {
            return Err(CertProblem::Revoked {
                file: f.cert.clone(),
                serial: info.serial,
                crl: f.crl.clone(),
            });
        }
    }
    Ok(info)
}

/// The system clock in UNIX seconds (for drivers: certificate checks take `now` as a value).
pub fn unix_now() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs() as i64)
}

/// The manifest's settings outside its hosts: namespace, steps, Zenoh and security.
fn check_settings(raw: &ManifestFile, errors: &mut Vec<FieldError>) {
    if raw.namespace.trim_matches('/').is_empty() || raw.namespace.contains(['*', '$', '?', '#']) {
        errors.push(field(
            "namespace",
            "must be a plain key prefix (no wildcards), e.g. \"adrfc\"",
        ));
    }
    if raw.steps == Some(0) {
        errors.push(field("steps", "must be at least 1"));
    }
    if !(raw.zenoh.connect_timeout.is_finite() && raw.zenoh.connect_timeout > 0.0) {
        errors.push(field(
            "zenoh.connect_timeout",
            "must be a positive number of seconds",
        ));
    }
    let listeners = raw.hosts.iter().map(|h| h.components.len()).sum::<usize>();
    if raw.zenoh.port == 0 {
        errors.push(field("zenoh.port", "must be a port number, not 0"));
    } else if raw.zenoh.topology == Topology::Peers
        && usize::from(raw.zenoh.port) + listeners > usize::from(u16::MAX)
    {
        errors.push(field(
            "zenoh.port",
            format!("the peers listen on port to port + {listeners}, beyond 65535"),
        ));
    }
    if raw.security.enabled && raw.zenoh.scouting {
        errors.push(field("zenoh.scouting", "must be false with security on: a peer found by multicast scouting links to others directly, past the router's access-control policy (eclipse-zenoh/zenoh#2137), and scouting announces the fleet to the whole LAN"));
    }
    for (i, o) in raw.security.operators.iter().enumerate() {
        if !crate::orders::valid_issuer(&format!("operator-{o}")) {
            errors.push(field(
                format!("security.operators[{i}]"),
                format!("`{o}`: letters, digits, - and _ only (it names a certificate)"),
            ));
        }
    }
    if !(raw.security.max_clock_offset.is_finite() && raw.security.max_clock_offset >= 0.0) {
        errors.push(field(
            "security.max_clock_offset",
            "must be a number of seconds, 0 or more",
        ));
    }
    if !(raw.security.command_horizon.is_finite() && raw.security.command_horizon > 0.0) {
        errors.push(field(
            "security.command_horizon",
            "must be a positive number of seconds",
        ));
    }
    if raw.security.enabled && raw.zenoh.topology != Topology::Router {
        errors.push(field("security.enabled", "needs zenoh.topology = \"router\": the access-control policy is held by the router, which every link then ends at (with peers each would have to hold it, and a peer found by scouting bypasses it)"));
    }
}

/// The hosts and their components: names, robots of the scenario, each component's fields,
/// each identity once, and every robot's bridge and controller, the camera and the recorder
/// on some host.
fn check_hosts(
    raw: &ManifestFile,
    scenario: &Scenario,
    scenario_file: &Path,
    errors: &mut Vec<FieldError>,
) {
    let mut names = BTreeSet::new();
    let mut seen: Vec<(Identity, String)> = Vec::new();
    let robots: BTreeSet<u16> = scenario.robots.iter().map(|r| r.id.0).collect();
    let robot_list = robots
        .iter()
        .map(|r| r.to_string())
        .collect::<Vec<_>>()
        .join(", ");
    for (h, host) in raw.hosts.iter().enumerate() {
        let at = format!("hosts[{h}]");
        if host.name.is_empty()
            || !host
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            errors.push(field(
                format!("{at}.name"),
                format!(
                    "`{}`: letters, digits, - and _ only (it names certificates and logs)",
                    host.name
                ),
            ));
        }
        if !names.insert(host.name.clone()) {
            errors.push(field(
                format!("{at}.name"),
                format!("host `{}` is listed twice", host.name),
            ));
        }
        for (c, spec) in host.components.iter().enumerate() {
            let at = format!("{at}.components[{c}]");
            if let Some(v) = spec.recorder_views() {
                for (f, why) in crate::launch::view_problems(&v) {
                    errors.push(field(format!("{at}.{f}"), why));
                }
            }
            if let ComponentSpec::RobotBridge { robot, .. }
            | ComponentSpec::Controller { robot, .. } = spec
            {
                if !robots.contains(robot) {
                    errors.push(field(
                        format!("{at}.robot"),
                        format!(
                            "robot {robot} is not in the scenario {} (robots {robot_list})",
                            scenario_file.display()
                        ),
                    ));
                }
            }
            check_component(raw, host, spec, &at, errors);
            let id = spec.identity();
            if let Some((_, other)) = seen.iter().find(|(i, _)| *i == id) {
                errors.push(field(
                    at.clone(),
                    format!("{} is already on host `{other}`", id.describe()),
                ));
            }
            seen.push((id, host.name.clone()));
        }
    }
    if !names.contains(&raw.ground) {
        errors.push(field(
            "ground",
            format!("host `{}` is not among the hosts", raw.ground),
        ));
    }
    for r in &robots {
        for c in [Component::RobotBridge, Component::Controller] {
            let id = Identity {
                component: c,
                system: r.to_string(),
            };
            if !seen.iter().any(|(i, _)| *i == id) {
                errors.push(field("hosts", format!("no host runs {}", id.describe())));
            }
        }
    }
    for c in [Component::CameraLocalizer, Component::Recorder] {
        let id = Identity {
            component: c,
            system: "0".into(),
        };
        if !seen.iter().any(|(i, _)| *i == id) {
            errors.push(field("hosts", format!("no host runs {}", id.describe())));
        }
    }
}

/// One component's own fields, at `at` of `host`.
fn check_component(
    raw: &ManifestFile,
    host: &Host,
    spec: &ComponentSpec,
    at: &str,
    errors: &mut Vec<FieldError>,
) {
    let stepped = raw.clock == "stepped";
    match spec {
        ComponentSpec::RobotBridge {
            serial,
            cmd_timeout,
            ..
        } => {
            if cmd_timeout.is_some_and(|t| !(t.is_finite() && t > 0.0)) {
                errors.push(field(
                    format!("{at}.cmd_timeout"),
                    "must be a positive number of seconds",
                ));
            }
            if serial.is_some() && stepped {
                errors.push(field(
                    format!("{at}.serial"),
                    "a real base cannot run the stepped clock (it does not wait for the next command): use clock = \"realtime\", or a simulated base",
                ));
            }
        }
        ComponentSpec::Controller {
            deadline: Some(d), ..
        } if !(d.is_finite() && *d > 0.0) => errors.push(field(
            format!("{at}.deadline"),
            "must be a positive fraction of Ts",
        )),
        ComponentSpec::CameraLocalizer {
            source,
            config,
            device,
        } => {
            if *source != CameraSource::Sim && config.is_none() {
                errors.push(field(
                    format!("{at}.config"),
                    "a rendered or device camera needs its camera config (camera.toml)",
                ));
            }
            if (*source == CameraSource::Device) != device.is_some() {
                errors.push(field(
                    format!("{at}.device"),
                    "is given exactly when source = \"device\"",
                ));
            }
            if *source == CameraSource::Device && stepped {
                errors.push(field(
                    format!("{at}.source"),
                    "a real camera cannot run the stepped clock: use clock = \"realtime\", or source = \"sim\" or \"rendered\"",
                ));
            }
        }
        // (An unknown ground host is reported once, as `ground`.)
        ComponentSpec::Recorder { .. }
            if host.name != raw.ground && raw.hosts.iter().any(|h| h.name == raw.ground) =>
        {
            errors.push(field(
                at.to_owned(),
                format!(
                    "the recorder runs on the ground host `{}`: the launcher there reads its recording for the run's report",
                    raw.ground
                ),
            ))
        }
        _ => {}
    }
}
