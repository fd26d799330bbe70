//! `fleet doctor --manifest lab.toml`: from any host, what answers and what does not, in
//! words: the certificates, the endpoints, the liveliness tokens, the clock offsets between
//! hosts (from heartbeat stamps).

use interfaces::codec;
use interfaces::manifest::{Identity, Manifest, Topology};
use interfaces::telemetry::Heartbeat;
use interfaces::Component;
use std::collections::BTreeMap;
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// One finding.
#[derive(Debug, Clone, PartialEq)]
pub struct Finding {
    /// `ok`, `warn` or `FAIL`.
    pub level: Level,
    /// What was checked: certificate, endpoint, session, token, clock.
    pub check: &'static str,
    pub text: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    Ok,
    Warn,
    Fail,
}

impl Level {
    pub fn as_str(self) -> &'static str {
        match self {
            Level::Ok => "ok",
            Level::Warn => "warn",
            Level::Fail => "FAIL",
        }
    }
}

/// What the doctor was given.
#[derive(Debug, Clone)]
pub struct DoctorOptions {
    /// The host it runs on (its `fleet-<host>` certificate).
    pub host: String,
    pub one_machine: bool,
    /// How long it listens for tokens and heartbeats.
    pub listen: Duration,
    /// How long an endpoint may take to accept a TCP connection.
    pub connect_timeout: Duration,
    /// The system clock now (UNIX s), for certificate validity.
    pub now: i64,
}

fn log_hint(m: &Manifest, host: &str, name: &str) -> String {
    format!(
        "its log is {} on host {host}",
        m.out.join("logs").join(format!("{name}.log")).display()
    )
}

fn who_listens(m: &Manifest, id: &Identity) -> String {
    match (m.zenoh.topology, id.component) {
        (Topology::Router, _) => format!("the router (`fleet up` on host {})", m.ground),
        (_, Component::Fleet) => format!("the launcher (`fleet up` on host {})", m.ground),
        _ => id.describe(),
    }
}

/// Connects to a `proto/host:port` endpoint over TCP: None when it accepts, else why not, in
/// words.
pub fn probe(endpoint: &str, timeout: Duration) -> Option<String> {
    let Some((_, addr)) = endpoint.split_once('/') else {
        return Some(format!("`{endpoint}` is not an endpoint (proto/host:port)"));
    };
    let addrs: Vec<SocketAddr> = match addr.to_socket_addrs() {
        Ok(a) => a.collect(),
        Err(e) => return Some(format!("the address does not resolve: {e}")),
    };
    let Some(a) = addrs.first() else {
        return Some("the address does not resolve".into());
    };
    match TcpStream::connect_timeout(a, timeout) {
        Ok(_) => None,
        Err(e) => Some(match e.kind() {
            std::io::ErrorKind::ConnectionRefused => {
                "connection refused (the host answers, but nothing listens on that port)".into()
            }
            std::io::ErrorKind::TimedOut | std::io::ErrorKind::WouldBlock => format!(
                "no answer within {:.0} s (the host is down, the address is wrong, or a firewall drops it)",
                timeout.as_secs_f64()
            ),
            _ if e.raw_os_error() == Some(113) || e.raw_os_error() == Some(101) => {
                format!("no route to the host ({e})")
            }
            _ => e.to_string(),
        }),
    }
}

/// Files under the manifest's certificate folder that this host must not hold: the CA's key
/// anywhere, and (unless the whole fleet runs on this one machine) another host's private keys.
pub fn custody(m: &Manifest, host: &str, one_machine: bool) -> Vec<(std::path::PathBuf, String)> {
    let mine: Vec<String> = m
        .identities()
        .into_iter()
        .filter(|(_, h)| h.name == host)
        .map(|(i, _)| i.common_name())
        .chain(
            m.security
                .operators
                .iter()
                .map(|o| format!("{}{o}", interfaces::orders::OPERATOR_PREFIX)),
        )
        .collect();
    let mut out = Vec::new();
    let mut stack = vec![m.security.certs.clone()];
    while let Some(dir) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
            let name = e.file_name().to_string_lossy().into_owned();
            if name == "ca.key" {
                out.push((
                    p,
                    "the CA's private key: whoever holds it can make any certificate; keep it in the CA folder (`fleet certs --ca-dir`), off the hosts".into(),
                ));
            } else if let Some(cn) = name.strip_suffix(".key") {
                let ground_key = name == interfaces::manifest::MAVLINK_KEY_FILE && host == m.ground;
                if !one_machine && !ground_key && !mine.iter().any(|c| c == cn) {
                    out.push((
                        p,
                        format!("another identity's private key ({cn}), not one of host {host}'s: copy each host only its own bundle (<certs>/<host>/)"),
                    ));
                }
            }
        }
    }
    out.sort();
    out
}

/// Runs every check and returns the findings in order. The first `FAIL` is the first reason.
/// The findings so far.
#[derive(Debug, Default)]
struct Findings(Vec<Finding>);

impl Findings {
    fn add(&mut self, level: Level, check: &'static str, text: String) {
        self.0.push(Finding { level, check, text });
    }
}

/// What the doctor heard while it listened: the liveliness tokens present, each component's
/// clock offsets (ms) and last heartbeat reason, and heartbeats not believed.
#[derive(Debug, Default)]
struct Heard {
    alive: std::collections::BTreeSet<String>,
    offsets: BTreeMap<(u16, String), Vec<f64>>,
    reasons: BTreeMap<(u16, String), String>,
    mismatched: u64,
}

pub fn run(m: &Manifest, o: &DoctorOptions) -> Vec<Finding> {
    let mut f = Findings::default();
    let Some(me) = m.host(&o.host) else {
        f.add(
            Level::Fail,
            "manifest",
            format!(
                "no host `{}` in {} (hosts: {})",
                o.host,
                m.file.display(),
                m.host_names()
            ),
        );
        return f.0;
    };
    f.add(
        Level::Ok,
        "manifest",
        format!(
            "{}: {} hosts, {} components, {} topology, security {}; this is host {} ({})",
            m.file.display(),
            m.hosts.len(),
            m.components().len(),
            match m.zenoh.topology {
                Topology::Router => "router",
                Topology::Peers => "peers",
            },
            if m.security.enabled { "on" } else { "off" },
            me.name,
            me.address
        ),
    );
    if m.security.enabled {
        keys(m, me, o, &mut f);
        certificates(m, me, o, &mut f);
    }
    if endpoints(m, o, &mut f) {
        f.add(
            Level::Warn,
            "session",
            "not tried: without the router nothing can be joined, and no token or heartbeat seen"
                .into(),
        );
        return f.0;
    }
    let Some(heard) = listen(m, me, o, &mut f) else {
        return f.0;
    };
    tokens(m, o, &heard, &mut f);
    clocks(m, o, &heard, &mut f);
    f.0
}

/// What this host holds: never the CA's key, and (on a LAN) no other host's keys; the deny
/// list of revoked certificates.
fn keys(m: &Manifest, me: &interfaces::manifest::Host, o: &DoctorOptions, f: &mut Findings) {
    for (file, problem) in custody(m, &me.name, o.one_machine) {
        f.add(
            Level::Fail,
            "keys",
            format!("{}: {problem}", file.display()),
        );
    }
    // The CA's own folder: its key belongs on the machine that makes certificates (the
    // ground's, or one off the network), never on a robot computer.
    let ca_key = crate::certs::default_ca_dir(m).join("ca.key");
    if ca_key.exists() {
        let robot_host = me.name != m.ground && !o.one_machine;
        f.add(
            if robot_host { Level::Fail } else { Level::Warn },
            "keys",
            format!(
                "{}: the CA's private key is on this host{}",
                ca_key.display(),
                if robot_host {
                    ": whoever takes over a robot computer could make any certificate; keep it on the ground machine or offline"
                } else {
                    " (the machine that makes certificates: keep it offline when you can)"
                }
            ),
        );
    }
    let files = Manifest::files_in(&m.bundle_dir(&me.name), "");
    match (
        std::fs::read(&files.crl),
        std::fs::read(&files.ca),
    ) {
        (Ok(crl), Ok(ca)) => {
            match interfaces::manifest::revoked_serials(&files.crl, &crl, &ca) {
                Ok(v) => f.add(
                    Level::Ok,
                    "revocation",
                    format!(
                        "deny list {}: {} certificate(s) revoked{}",
                        files.crl.display(),
                        v.len(),
                        if v.is_empty() {
                            String::new()
                        } else {
                            format!(" (serials {})", v.join(", "))
                        }
                    ),
                ),
                Err(e) => f.add(Level::Fail, "revocation", e.to_string()),
            }
        }
        _ => f.add(
            Level::Warn,
            "revocation",
            format!(
                "no deny list at {}: the router refuses no revoked certificate (`fleet certs` writes one)",
                files.crl.display()
            ),
        ),
    }
}

/// Certificates: every one found here is checked; this host's own must be here. The good
/// ones are summed up in one line.
fn certificates(
    m: &Manifest,
    me: &interfaces::manifest::Host,
    o: &DoctorOptions,
    f: &mut Findings,
) {
    let mut good: Vec<i64> = Vec::new();
    for (id, host) in m.identities() {
        let files = m.tls_files(&id);
        let here = host.name == me.name;
        if !files.cert.exists() && !here {
            continue;
        }
        match m.check_certificate(&id, o.now) {
            Ok(info) => {
                let days = (info.not_after - o.now) / 86_400;
                if days < 30 {
                    f.add(
                        Level::Warn,
                        "certificate",
                        format!(
                            "{} ({}) expires in {days} days: make new ones with `fleet certs`",
                            files.cert.display(),
                            id.describe()
                        ),
                    );
                }
                good.push(days);
            }
            Err(e) => f.add(
                Level::Fail,
                "certificate",
                format!("{} cannot join: {e}", id.describe()),
            ),
        }
    }
    if let Some(min) = good.iter().min() {
        f.add(
            Level::Ok,
            "certificate",
            format!(
                "{} certificate(s) in {}: signed by the lab CA, made for their component, valid for {min} more days at least",
                good.len(),
                m.security.certs.display()
            ),
        );
    }
}

/// Endpoints: whether each answers a TCP connection. True when the router is down.
fn endpoints(m: &Manifest, o: &DoctorOptions, f: &mut Findings) -> bool {
    let mut router_down = false;
    for (id, e) in m.endpoints(o.one_machine) {
        let host = m
            .find(&id)
            .map(|(h, _)| h.name.clone())
            .unwrap_or_else(|| m.ground.clone());
        match probe(&e, o.connect_timeout) {
            None => f.add(
                Level::Ok,
                "endpoint",
                format!("{} answers at {e}", who_listens(m, &id)),
            ),
            Some(why) => {
                router_down |= m.zenoh.topology == Topology::Router;
                f.add(
                    Level::Fail,
                    "endpoint",
                    if o.one_machine {
                        format!(
                            "{} is not reachable at {e}: {why}; is `fleet up --manifest {}` running?",
                            who_listens(m, &id),
                            m.file.display()
                        )
                    } else {
                        format!(
                            "{} is not reachable at {e}: {why}; is `fleet up --manifest {} --host {host}` running there?",
                            who_listens(m, &id),
                            m.file.display()
                        )
                    },
                )
            }
        }
    }
    router_down
}

/// Joins the fleet's network as this host's fleet identity and listens for `o.listen` to the
/// liveliness tokens and the heartbeats (None when it could not join).
fn listen(
    m: &Manifest,
    me: &interfaces::manifest::Host,
    o: &DoctorOptions,
    f: &mut Findings,
) -> Option<Heard> {
    // The session, as this host's fleet identity.
    let settings = match m.net_settings(&Identity::fleet(&me.name), o.one_machine, o.now) {
        Ok(s) => s,
        Err(e) => {
            f.add(Level::Fail, "session", e);
            return None;
        }
    };
    let mut config = match node::config(&settings) {
        Ok(c) => c,
        Err(e) => {
            f.add(Level::Fail, "session", e.to_string());
            return None;
        }
    };
    // Only a short wait for the router here: the endpoint check above already said whether it
    // answers.
    if m.zenoh.topology == Topology::Router {
        let _ = config.insert_json5("connect/timeout_ms", "5000");
    }
    let session = match node::open_config(config) {
        Ok(s) => s,
        Err(e) => {
            f.add(
                Level::Fail,
                "session",
                format!(
                    "cannot join the fleet's network as fleet-{}: {e}{}",
                    me.name,
                    if m.security.enabled {
                        " (with security on: the router refused this host's certificate, or this host refused the router's; the router's log names the reason)"
                    } else {
                        ""
                    }
                ),
            );
            return None;
        }
    };
    f.add(
        Level::Ok,
        "session",
        format!("joined the fleet's network as fleet-{}", me.name),
    );
    let keys = m.keys();
    let (tx, rx) = std::sync::mpsc::channel::<(String, Option<Vec<u8>>, i64)>();
    let tx2 = tx.clone();
    let now_ns = || {
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as i64)
    };
    let tokens = session
        .liveliness()
        .declare_subscriber(keys.liveliness_all())
        .history(true)
        .callback(move |s| {
            if s.kind() == zenoh::sample::SampleKind::Put {
                let _ = tx.send((s.key_expr().as_str().to_owned(), None, now_ns()));
            }
        })
        .wait();
    let beats = session
        .declare_subscriber(keys.all_robots(interfaces::keys::Stream::Heartbeat))
        .callback(move |s| {
            let _ = tx2.send((
                s.key_expr().as_str().to_owned(),
                Some(s.payload().to_bytes().into_owned()),
                now_ns(),
            ));
        })
        .wait();
    if let Err(e) = tokens.as_ref().and(beats.as_ref()) {
        f.add(Level::Fail, "session", format!("cannot subscribe: {e}"));
        return None;
    }
    let until = Instant::now() + o.listen;
    let mut heard = Heard::default();
    while let Some(left) = until.checked_duration_since(Instant::now()) {
        let Ok((key, data, at)) = rx.recv_timeout(left) else {
            break;
        };
        match data {
            None => {
                heard.alive.insert(key);
            }
            Some(b) => {
                // A heartbeat counts only on its sender's own key.
                let origin = keys.parse_origin(&key);
                let Ok(hb) = codec::decode::<Heartbeat>(&b) else {
                    continue;
                };
                if !origin.is_some_and(|o| o.agrees(hb.header.sender, None)) {
                    heard.mismatched += 1;
                    continue;
                }
                let who = (
                    hb.header.sender.system,
                    hb.header.sender.component.as_str().to_owned(),
                );
                heard.reasons.insert(who.clone(), hb.reason.clone());
                // A stamp before 2001 is simulated time: the system clock is in `sent`.
                let wall = hb
                    .sent
                    .or((hb.header.stamp.0 > 1_000_000_000_000_000_000).then_some(hb.header.stamp));
                if let Some(w) = wall {
                    heard
                        .offsets
                        .entry(who)
                        .or_default()
                        .push((w.0 as i64 - at) as f64 * 1e-6);
                }
            }
        }
    }
    drop(tokens);
    drop(beats);
    let _ = session.close().wait();
    Some(heard)
}

/// Tokens: the launcher's, then every component's.
fn tokens(m: &Manifest, o: &DoctorOptions, heard: &Heard, f: &mut Findings) {
    let keys = m.keys();
    let launcher = keys.liveliness(0, Component::Fleet);
    if heard.alive.contains(&launcher) {
        f.add(
            Level::Ok,
            "token",
            format!("the launcher (`fleet up` on host {}) is up", m.ground),
        );
    } else {
        f.add(
            Level::Fail,
            "token",
            format!(
                "the launcher has no liveliness token: `fleet up --manifest {} --host {}` is not running{}",
                m.file.display(),
                m.ground,
                if m.zenoh.topology == Topology::Router {
                    " (nothing else works without it: it holds the router)"
                } else {
                    ""
                }
            ),
        );
    }
    for (h, c) in m.components() {
        let id = c.identity();
        let key = keys.liveliness(c.system(), c.component());
        if heard.alive.contains(&key) {
            let state = heard
                .reasons
                .get(&(c.system(), c.component().as_str().to_owned()))
                .map(|r| format!(": {r}"))
                .unwrap_or_default();
            f.add(
                Level::Ok,
                "token",
                format!("{} on host {} is up{state}", id.describe(), h.name),
            );
        } else {
            f.add(
                Level::Fail,
                "token",
                format!(
                    "{} on host {} has no liveliness token: it is not running, or it cannot reach {}; {}",
                    id.describe(),
                    h.name,
                    match m.zenoh.topology {
                        Topology::Router => format!("the router at {}", m.router_endpoint(o.one_machine)),
                        Topology::Peers => "its peers".to_owned(),
                    },
                    log_hint(m, &h.name, &c.process_name())
                ),
            );
        }
    }
}

/// Clock offsets, per host: the median over its components' heartbeats of (their clock at
/// sending - ours at receiving), which includes the one-way latency.
fn clocks(m: &Manifest, o: &DoctorOptions, heard: &Heard, f: &mut Findings) {
    let mut per_host: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let limit_ms = m.security.max_clock_offset * 1e3;
    if heard.mismatched > 0 {
        f.add(
            Level::Warn,
            "identity",
            format!("{} heartbeat(s) not believed: their body names another sender than their key (a forged or misconfigured component)", heard.mismatched),
        );
    }
    for ((system, comp), v) in &heard.offsets {
        let host = m
            .components()
            .into_iter()
            .find(|(_, c)| c.system() == *system && c.component().as_str() == comp)
            .map(|(h, _)| h.name.clone())
            .unwrap_or_else(|| m.ground.clone());
        per_host.entry(host).or_default().extend(v);
    }
    for h in &m.hosts {
        match per_host.get_mut(&h.name) {
            Some(v) if !v.is_empty() => {
                v.sort_by(f64::total_cmp);
                let med = v[v.len() / 2];
                f.add(
                    if med.abs() > limit_ms { Level::Warn } else { Level::Ok },
                    "clock",
                    format!(
                        "host {}'s clock is {med:+.1} ms from this host's (median of {} heartbeats, latency included){}",
                        h.name,
                        v.len(),
                        if med.abs() > limit_ms {
                            "; synchronise the hosts' clocks (chrony or systemd-timesyncd against one server): stamps compared across hosts are off by this much"
                        } else {
                            ""
                        }
                    ),
                );
            }
            _ => f.add(
                Level::Warn,
                "clock",
                format!(
                    "host {}: no heartbeat in {:.0} s, no clock reading",
                    h.name,
                    o.listen.as_secs_f64()
                ),
            ),
        }
    }
}

/// The findings as text: one line each, then the first failure's reason.
pub fn render(f: &[Finding]) -> String {
    let mut o = String::new();
    for x in f {
        o.push_str(&format!(
            "{:>4}  {:<11} {}\n",
            x.level.as_str(),
            x.check,
            x.text
        ));
    }
    match f.iter().find(|x| x.level == Level::Fail) {
        Some(x) => o.push_str(&format!("\nfirst failure: {}\n", x.text)),
        None => o.push_str("\nno failure\n"),
    }
    o
}
