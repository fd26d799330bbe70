//! Command-line options every service shares: how it joins the Zenoh network and which key
//! namespace it uses.

use crate::keys::{Keys, DEFAULT_NAMESPACE};
use crate::net::NetSettings;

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
}

impl NetArgs {
    pub fn settings(&self) -> NetSettings {
        NetSettings {
            mode: self.mode.clone(),
            multicast: self.multicast,
            ..NetSettings::with_endpoints(self.listen.clone(), self.connect.clone())
        }
    }

    pub fn keys(&self) -> Keys {
        Keys::new(self.namespace.clone())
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
        }
    }
}
