//! Command-line options every service shares: how it joins the Zenoh network and which key
//! namespace it uses.

use crate::ids::Component;
use crate::keys::{Keys, DEFAULT_NAMESPACE};
use crate::manifest::{Identity, Manifest};
use crate::net::NetSettings;
use std::path::PathBuf;

/// Network options (`#[command(flatten)]` into a service's arguments). With none given a service
/// works on one machine: it listens on tcp/127.0.0.1:7447 (when free) and on a port of its own,
/// and connects to tcp/127.0.0.1:7447.
#[derive(Debug, Clone, clap::Args)]
pub struct NetArgs {
    /// Key namespace.
    #[arg(long, default_value = DEFAULT_NAMESPACE)]
    pub namespace: String,
    /// Zenoh mode: peer or client.
    #[arg(long, default_value = "peer")]
    pub mode: String,
    /// Zenoh endpoints to listen on (repeatable); default tcp/127.0.0.1:7447 and
    /// tcp/127.0.0.1:0 (a port of its own, which gossip passes on).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Zenoh endpoints to connect to (repeatable); default tcp/127.0.0.1:7447.
    #[arg(long)]
    pub connect: Vec<String>,
    /// Enable multicast scouting.
    #[arg(long)]
    pub multicast: bool,
    /// SYSTEM/COMPONENT (e.g. 3/controller, 0/recorder), repeatable: before its first step
    /// (controller) or frame (camera), the service waits until these components' liveliness
    /// tokens are visible to it, which means they are connected to it and receive what it
    /// publishes. `fleet up` passes each component the ones it publishes to.
    #[arg(long = "wait-for")]
    pub wait_for: Vec<String>,
    /// A fleet manifest (e.g. scenarios/lab.toml): the namespace, endpoints, TLS files and mode
    /// come from it, for the component's entry (--namespace, --mode, --listen, --connect and
    /// --multicast are then ignored).
    #[arg(long)]
    pub manifest: Option<PathBuf>,
    /// With --manifest: the whole fleet runs on this machine, every host's address is
    /// replaced by 127.0.0.1.
    #[arg(long, requires = "manifest")]
    pub on_one_machine: bool,
    /// With --manifest: the host this runs on, for fleet's own sessions (their certificate is
    /// `fleet-<host>`); default the manifest's ground host. Components know theirs from their
    /// entry.
    #[arg(long, requires = "manifest")]
    pub host: Option<String>,
    /// With --manifest: open fleet's session as operator NAME (its `operator-NAME`
    /// certificate, listed in the manifest's [security] operators) instead of `fleet-<host>`.
    /// Operators may give every order from any host.
    #[arg(long, requires = "manifest", conflicts_with = "host")]
    pub operator: Option<String>,
}

impl NetArgs {
    /// The manifest of --manifest, read and validated.
    pub fn manifest(&self) -> Result<Option<Manifest>, String> {
        self.manifest
            .as_ref()
            .map(|p| Manifest::from_file(p).map_err(|e| e.to_string()))
            .transpose()
    }

    /// The settings of the session of `component` of `system` (robot id, or 0): from the
    /// manifest when one is given (its certificate checked first), else from the flags.
    pub fn settings_as(&self, component: Component, system: u16) -> Result<NetSettings, String> {
        self.settings_for(&Identity {
            component,
            system: system.to_string(),
        })
    }

    /// As [`NetArgs::settings_as`], for any identity (`fleet-<host>`).
    pub fn settings_for(&self, id: &Identity) -> Result<NetSettings, String> {
        match self.manifest()? {
            Some(m) => m.net_settings(id, self.on_one_machine, crate::manifest::unix_now()),
            None => Ok(self.settings()),
        }
    }

    /// The settings of a `fleet` session (operator commands, host agents, the doctor): with a
    /// manifest, `fleet-<--host>` (default the ground host).
    pub fn fleet_settings(&self) -> Result<NetSettings, String> {
        match self.manifest()? {
            Some(m) if self.operator.is_some() => m.operator_settings(
                self.operator.as_deref().unwrap_or_default(),
                self.on_one_machine,
                crate::manifest::unix_now(),
            ),
            Some(m) => {
                let host = self.host.clone().unwrap_or_else(|| m.ground.clone());
                m.net_settings(
                    &Identity::fleet(&host),
                    self.on_one_machine,
                    crate::manifest::unix_now(),
                )
            }
            None => Ok(self.settings()),
        }
    }

    /// The name fleet's orders are issued under (their key, see `orders`): `operator-<name>`
    /// with --operator, `fleet-<host>` with a manifest (default its ground host), else
    /// `fleet-local` (one machine, no manifest).
    pub fn issuer(&self) -> Result<String, String> {
        if let Some(o) = &self.operator {
            return Ok(format!("{}{o}", crate::orders::OPERATOR_PREFIX));
        }
        Ok(match self.manifest()? {
            Some(m) => Identity::fleet(self.host.as_deref().unwrap_or(&m.ground)).common_name(),
            None => Identity::fleet(crate::orders::LOCAL_GROUND).common_name(),
        })
    }

    /// Who may give which order: the manifest's roles, or those of one machine.
    pub fn authority(&self) -> Result<crate::orders::Authority, String> {
        Ok(match self.manifest()? {
            Some(m) => m.authority(),
            None => crate::orders::Authority::local(),
        })
    }

    /// The settings of the flags alone (no manifest).
    pub fn settings(&self) -> NetSettings {
        NetSettings {
            mode: self.mode.clone(),
            multicast: self.multicast,
            ..NetSettings::with_endpoints(self.listen.clone(), self.connect.clone())
        }
    }

    /// The key namespace: the manifest's when one is given (and readable), else --namespace.
    pub fn keys(&self) -> Keys {
        match self.manifest() {
            Ok(Some(m)) => m.keys(),
            _ => Keys::new(self.namespace.clone()),
        }
    }

    /// The same options as command-line arguments, for a launcher passing them on.
    pub fn to_args(&self) -> Vec<String> {
        let mut a = vec![
            "--namespace".to_owned(),
            self.namespace.clone(),
            "--mode".to_owned(),
            self.mode.clone(),
        ];
        for l in &self.listen {
            a.extend(["--listen".to_owned(), l.clone()]);
        }
        for c in &self.connect {
            a.extend(["--connect".to_owned(), c.clone()]);
        }
        if self.multicast {
            a.push("--multicast".to_owned());
        }
        for w in &self.wait_for {
            a.extend(["--wait-for".to_owned(), w.clone()]);
        }
        if let Some(m) = &self.manifest {
            a.extend(["--manifest".to_owned(), m.display().to_string()]);
        }
        if self.on_one_machine {
            a.push("--on-one-machine".to_owned());
        }
        if let Some(h) = &self.host {
            a.extend(["--host".to_owned(), h.clone()]);
        }
        if let Some(o) = &self.operator {
            a.extend(["--operator".to_owned(), o.clone()]);
        }
        a
    }

    /// The liveliness keys of `--wait-for`, or the first entry that is not SYSTEM/COMPONENT.
    pub fn wait_for_keys(&self) -> Result<Vec<String>, String> {
        let keys = self.keys();
        self.wait_for
            .iter()
            .map(|w| {
                let (system, component) = w
                    .split_once('/')
                    .ok_or_else(|| format!("--wait-for `{w}`: expected SYSTEM/COMPONENT, e.g. 3/controller"))?;
                let system: u16 = system
                    .parse()
                    .map_err(|_| format!("--wait-for `{w}`: `{system}` is not a system id"))?;
                let c = crate::ids::Component::ALL
                    .into_iter()
                    .find(|c| c.as_str() == component)
                    .ok_or_else(|| format!("--wait-for `{w}`: unknown component `{component}` (known: camera-localizer, controller, robot-bridge, recorder, fleet)"))?;
                Ok(keys.liveliness(system, c))
            })
            .collect()
    }
}

impl Default for NetArgs {
    fn default() -> Self {
        NetArgs {
            namespace: DEFAULT_NAMESPACE.to_owned(),
            mode: "peer".to_owned(),
            listen: Vec::new(),
            connect: Vec::new(),
            multicast: false,
            wait_for: Vec::new(),
            manifest: None,
            on_one_machine: false,
            host: None,
            operator: None,
        }
    }
}

/// Where services keep state that must survive a restart (the bridges' e-stop latch, the
/// MAVLink gateway's signing streams): $XDG_STATE_HOME/adrfc-stack, or
/// ~/.local/state/adrfc-stack; None when neither variable is set.
pub fn default_state_dir() -> Option<PathBuf> {
    let base = std::env::var_os("XDG_STATE_HOME")
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
        .or_else(|| {
            std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local").join("state"))
        })?;
    Some(base.join("adrfc-stack"))
}
