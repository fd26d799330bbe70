//! Transport settings shared by every service, as Zenoh configuration keys and JSON5 values.
//! No I/O here: each service applies the pairs to its own Zenoh config.

/// How a service joins the Zenoh network.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NetSettings {
    /// `peer` (default) or `client`.
    pub mode: String,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447`.
    pub listen: Vec<String>,
    /// Endpoints to connect to, e.g. `tcp/192.168.1.10:7447`.
    pub connect: Vec<String>,
    /// Multicast scouting (off by default: unreliable in containers and across some LANs).
    pub multicast: bool,
    /// Further (key, JSON5 value) pairs: TLS files, the router's access control, timeouts
    /// (from a fleet manifest).
    pub extra: Vec<(String, String)>,
}

/// The default rendezvous on one machine.
pub const LOCAL_ENDPOINT: &str = "tcp/127.0.0.1:7447";
/// A port of the service's own on the loopback interface.
pub const OWN_ENDPOINT: &str = "tcp/127.0.0.1:0";

impl Default for NetSettings {
    /// Works on one machine with no configuration: every service tries to listen on
    /// 127.0.0.1:7447 (the first one gets it; a taken port is not an error) and connects to it.
    /// Each also listens on a port of its own (127.0.0.1:0), which Zenoh's gossip passes on
    /// through the rendezvous, so that every pair of peers connects directly (peers do not
    /// forward each other's messages).
    fn default() -> Self {
        NetSettings {
            mode: "peer".into(),
            listen: vec![LOCAL_ENDPOINT.into(), OWN_ENDPOINT.into()],
            connect: vec![LOCAL_ENDPOINT.into()],
            multicast: false,
            extra: Vec::new(),
        }
    }
}

fn json_list(v: &[String]) -> String {
    let items: Vec<String> = v
        .iter()
        .map(|s| format!("\"{}\"", s.replace('"', "")))
        .collect();
    format!("[{}]", items.join(","))
}

impl NetSettings {
    /// The defaults, with whatever endpoints a command line gave (an empty list keeps the
    /// default for that side).
    pub fn with_endpoints(listen: Vec<String>, connect: Vec<String>) -> NetSettings {
        let d = NetSettings::default();
        NetSettings {
            listen: if listen.is_empty() { d.listen } else { listen },
            connect: if connect.is_empty() {
                d.connect
            } else {
                connect
            },
            ..d
        }
    }

    /// (key, JSON5 value) pairs for `zenoh::Config::insert_json5`.
    pub fn config_pairs(&self) -> Vec<(String, String)> {
        let mut v = vec![
            ("mode".into(), format!("\"{}\"", self.mode.replace('"', ""))),
            ("listen/endpoints".into(), json_list(&self.listen)),
            ("listen/exit_on_failure".into(), "false".into()),
            ("connect/endpoints".into(), json_list(&self.connect)),
            (
                "scouting/multicast/enabled".into(),
                self.multicast.to_string(),
            ),
        ];
        v.extend(self.extra.iter().cloned());
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_pairs() {
        let p = NetSettings::default().config_pairs();
        assert!(p.contains(&("mode".into(), "\"peer\"".into())));
        assert!(p.contains(&(
            "listen/endpoints".into(),
            "[\"tcp/127.0.0.1:7447\",\"tcp/127.0.0.1:0\"]".into()
        )));
        assert!(p.contains(&("scouting/multicast/enabled".into(), "false".into())));
    }
}
