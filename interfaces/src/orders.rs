//! Fleet orders, sans-IO: who may give which order (roles), and the gate every receiver of
//! orders runs (the bridges for the e-stop and arming, the camera for the start signal).
//!
//! An order travels on `<ns>/fleet/order/<issuer>/<kind>` ([`crate::keys::Keys::order`]): the
//! issuer is the common name of the identity that sent it, and with security on the router's
//! access-control policy lets each identity publish under its own name and the kinds its role
//! allows only. The receiver checks the role again (so a wrong policy, or an unsecured run, is
//! not enough to release a base) and takes the issuer from the key, never from the body.
//!
//! Named choices:
//! - roles: `fleet-<ground>` (the launcher, operator commands and the MAVLink gateway on the
//!   ground host) and `operator-<name>` certificates may give every order; every other
//!   `fleet-<host>` (a robot computer) may engage the e-stop and disarm only; nobody else may
//!   give any;
//! - sequence numbers: each issuer numbers its orders with the microseconds of its clock at
//!   issue, at least one more than its previous ([`next_seq`]), so that one-shot commands
//!   (`fleet estop`) need no counter file. An order that can move a base (release, arm, start)
//!   must be newer than the issuer's last one the receiver remembers (replays are refused); a
//!   repeat of the last one (senders repeat until confirmed) is no news. Stopping orders
//!   (engage, disarm) are never refused for their number;
//! - the latch is the set of engages that hold it, each named by (issuer, sequence). A release
//!   names the engages it has seen (from the bridges' heartbeats) and undoes those only, so a
//!   later engage, or one the releaser has not seen, keeps the base stopped, whatever the
//!   releaser's clock says.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};

/// What an order asks.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum OrderKind {
    /// Engage the fleet's e-stop: every base stops and latches.
    Engage,
    /// Release the engages the order names.
    Release,
    /// Arm bases: they apply motion commands.
    Arm,
    /// Disarm bases: they stop and ignore motion commands.
    Disarm,
    /// The start signal of a run (`fleet up`): the camera's first frame.
    Start,
}

impl OrderKind {
    pub const ALL: [OrderKind; 5] = [
        OrderKind::Engage,
        OrderKind::Release,
        OrderKind::Arm,
        OrderKind::Disarm,
        OrderKind::Start,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            OrderKind::Engage => "engage",
            OrderKind::Release => "release",
            OrderKind::Arm => "arm",
            OrderKind::Disarm => "disarm",
            OrderKind::Start => "start",
        }
    }

    pub fn parse(s: &str) -> Option<OrderKind> {
        OrderKind::ALL.into_iter().find(|k| k.as_str() == s)
    }

    /// Orders that can make a base move (directly or by undoing a stop).
    pub fn moves(self) -> bool {
        matches!(self, OrderKind::Release | OrderKind::Arm | OrderKind::Start)
    }
}

/// An issuer's name as it may stand in a key: letters, digits, `-` and `_`, at most 64.
pub fn valid_issuer(s: &str) -> bool {
    !s.is_empty()
        && s.len() <= 64
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

/// The ground host's name when no manifest names one (everything on one machine): orders
/// from the command line are then issued as `fleet-local`.
pub const LOCAL_GROUND: &str = "local";

/// The prefix of operator certificates' common names (`operator-<name>`).
pub const OPERATOR_PREFIX: &str = "operator-";

/// What an issuer may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// `fleet-<ground>` or `operator-<name>`: every order.
    Ground,
    /// `fleet-<robot host>`: engage and disarm only.
    RobotHost,
    /// Anyone else: nothing.
    Unknown,
}

/// Who may give which order: the roles, from the ground host's name and the operators.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Authority {
    ground: String,
    operators: Vec<String>,
}

impl Authority {
    /// Roles of a fleet whose ground host is `ground_host`, without operators.
    pub fn new(ground_host: &str) -> Authority {
        Authority::with_operators(ground_host, &[])
    }

    /// Roles of a fleet whose ground host is `ground_host`, with the operators `names` (the
    /// manifest's `[security] operators`; their certificates are `operator-<name>`).
    pub fn with_operators(ground_host: &str, names: &[String]) -> Authority {
        Authority {
            ground: format!("fleet-{ground_host}"),
            operators: names
                .iter()
                .map(|n| format!("{OPERATOR_PREFIX}{n}"))
                .collect(),
        }
    }

    /// Roles of a fleet on one machine without a manifest ([`LOCAL_GROUND`], no operators).
    pub fn local() -> Authority {
        Authority::new(LOCAL_GROUND)
    }

    /// The ground identity's common name (`fleet-<ground>`).
    pub fn ground_issuer(&self) -> &str {
        &self.ground
    }

    pub fn role(&self, issuer: &str) -> Role {
        if issuer == self.ground || self.operators.iter().any(|o| o == issuer) {
            Role::Ground
        } else if issuer.strip_prefix("fleet-").is_some_and(|n| !n.is_empty()) {
            Role::RobotHost
        } else {
            Role::Unknown
        }
    }

    /// Whether `issuer` may give `kind`; the reason when not.
    pub fn allows(&self, issuer: &str, kind: OrderKind) -> Result<(), String> {
        match self.role(issuer) {
            Role::Ground => Ok(()),
            Role::RobotHost if !kind.moves() => Ok(()),
            Role::RobotHost => Err(format!(
                "{} from {issuer} refused: a robot host may engage the e-stop and disarm only ({} or an operator certificate may {})",
                kind.as_str(),
                self.ground,
                kind.as_str()
            )),
            Role::Unknown => Err(format!(
                "{} from {issuer} refused: not a fleet identity or an operator of the manifest",
                kind.as_str()
            )),
        }
    }
}

/// One engage of the e-stop: who issued it, and its sequence number.
#[derive(
    Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
pub struct LatchRef {
    pub issuer: String,
    pub seq: u64,
}

impl std::fmt::Display for LatchRef {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}#{}", self.issuer, self.seq)
    }
}

/// The last order a receiver took from an issuer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct LastOrder {
    pub seq: u64,
    pub kind: OrderKind,
}

/// What a gate remembers, and what a bridge persists (its state file) so that a restart
/// comes back latched and still refuses replays.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GateState {
    /// The engages that hold the e-stop latched (empty: released).
    #[serde(default)]
    pub latched_by: BTreeSet<LatchRef>,
    /// The newest order taken from each issuer.
    #[serde(default)]
    pub last: BTreeMap<String, LastOrder>,
}

/// What to do with an order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Verdict {
    /// Apply it.
    Apply,
    /// The issuer's last order again (a repeat until confirmed): nothing to do or say.
    Repeat,
    /// A release that undid the engages it named, while others still hold the latch.
    StillLatched(Vec<LatchRef>),
    /// Refused, with the reason.
    Refused(String),
}

/// The gate of a receiver of orders (see the module's named choices).
#[derive(Debug, Clone)]
pub struct OrderGate {
    authority: Authority,
    state: GateState,
    /// Orders refused (role, replay) since start; the copies of an order (senders repeat it
    /// until confirmed) count once.
    pub refused: u64,
    last_refused: Option<(String, OrderKind, u64)>,
}

impl OrderGate {
    pub fn new(authority: Authority, state: GateState) -> OrderGate {
        OrderGate {
            authority,
            state,
            refused: 0,
            last_refused: None,
        }
    }

    pub fn authority(&self) -> &Authority {
        &self.authority
    }

    pub fn state(&self) -> &GateState {
        &self.state
    }

    /// Whether some engage holds the latch.
    pub fn latched(&self) -> bool {
        !self.state.latched_by.is_empty()
    }

    /// The engages that hold the latch.
    pub fn latched_by(&self) -> Vec<LatchRef> {
        self.state.latched_by.iter().cloned().collect()
    }

    fn count_refused(&mut self, issuer: &str, kind: OrderKind, seq: u64) {
        let id = (issuer.to_owned(), kind, seq);
        if self.last_refused.as_ref() != Some(&id) {
            self.refused += 1;
            self.last_refused = Some(id);
        }
    }

    /// An order `kind` numbered `seq` from `issuer` (taken from its key); `releases` are the
    /// engages a release names.
    pub fn admit(
        &mut self,
        issuer: &str,
        kind: OrderKind,
        seq: u64,
        releases: &[LatchRef],
    ) -> Verdict {
        if let Err(why) = self.authority.allows(issuer, kind) {
            self.count_refused(issuer, kind, seq);
            return Verdict::Refused(why);
        }
        let last = self.state.last.get(issuer).copied();
        if last == Some(LastOrder { seq, kind }) {
            return Verdict::Repeat;
        }
        if let Some(l) = last.filter(|l| kind.moves() && seq <= l.seq) {
            self.count_refused(issuer, kind, seq);
            return Verdict::Refused(format!(
                "{} #{seq} from {issuer} refused: not newer than its last order #{} (a replay, or its clock went back)",
                kind.as_str(),
                l.seq
            ));
        }
        if last.is_none_or(|l| seq > l.seq) {
            self.state
                .last
                .insert(issuer.to_owned(), LastOrder { seq, kind });
            bound(&mut self.state.last, MAX_ISSUERS, |l| l.seq);
        }
        match kind {
            OrderKind::Engage => {
                // An issuer's newest engage stands for its older ones (a release that named an
                // older one does not undo it), so the latch holds one engage per issuer.
                let newer = self
                    .state
                    .latched_by
                    .iter()
                    .any(|r| r.issuer == issuer && r.seq >= seq);
                if !newer {
                    self.state.latched_by.retain(|r| r.issuer != issuer);
                    self.state.latched_by.insert(LatchRef {
                        issuer: issuer.to_owned(),
                        seq,
                    });
                }
                // Bounded (many issuers are only possible without security): dropping the
                // oldest engage of a full latch never releases it.
                while self.state.latched_by.len() > MAX_ISSUERS {
                    let oldest = self.state.latched_by.iter().min_by_key(|r| r.seq).cloned();
                    if let Some(o) = oldest {
                        self.state.latched_by.remove(&o);
                    }
                }
                Verdict::Apply
            }
            OrderKind::Release => {
                for r in releases {
                    self.state.latched_by.remove(r);
                }
                if self.latched() {
                    Verdict::StillLatched(self.latched_by())
                } else {
                    Verdict::Apply
                }
            }
            OrderKind::Arm | OrderKind::Disarm | OrderKind::Start => Verdict::Apply,
        }
    }
}

/// The most issuers a gate remembers (latch and last orders); beyond it the oldest is
/// forgotten. Far more than a lab has identities: only an unsecured network has more.
pub const MAX_ISSUERS: usize = 256;

/// Keeps at most `max` entries of `m`, dropping those of the smallest `key`.
fn bound<V>(m: &mut BTreeMap<String, V>, max: usize, key: impl Fn(&V) -> u64) {
    while m.len() > max {
        let oldest = m.iter().min_by_key(|(_, v)| key(v)).map(|(k, _)| k.clone());
        match oldest {
            Some(k) => {
                m.remove(&k);
            }
            None => break,
        }
    }
}

/// The sequence number of an issuer's next order at `now_ns` (its clock): the microseconds,
/// at least one more than `last`.
pub fn next_seq(now_ns: u64, last: Option<u64>) -> u64 {
    (now_ns / 1000).max(last.map_or(0, |l| l.saturating_add(1)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn r(issuer: &str, seq: u64) -> LatchRef {
        LatchRef {
            issuer: issuer.into(),
            seq,
        }
    }

    #[test]
    fn roles_allow_the_ground_everything_and_robot_hosts_to_stop_only() {
        let a = Authority::with_operators("ground", &["alice".to_owned()]);
        for k in OrderKind::ALL {
            assert!(a.allows("fleet-ground", k).is_ok());
            assert!(a.allows("operator-alice", k).is_ok());
            assert!(
                a.allows("operator-mallory", k).is_err(),
                "not an operator of the manifest"
            );
            assert_eq!(a.allows("fleet-robot1", k).is_ok(), !k.moves(), "{k:?}");
            assert!(a.allows("robot-bridge-2", k).is_err());
            assert!(a.allows("operator-", k).is_err());
            assert!(a.allows("fleet-", k).is_err());
        }
        assert_eq!(Authority::local().ground_issuer(), "fleet-local");
    }

    #[test]
    fn a_release_undoes_only_the_engages_it_names_and_replays_are_refused() {
        let mut g = OrderGate::new(Authority::new("ground"), GateState::default());
        assert_eq!(
            g.admit("fleet-robot1", OrderKind::Engage, 10, &[]),
            Verdict::Apply
        );
        assert_eq!(
            g.admit("fleet-robot1", OrderKind::Engage, 10, &[]),
            Verdict::Repeat
        );
        assert!(g.latched());
        // A robot host may not release, whatever it names (its copies count once).
        for _ in 0..3 {
            let v = g.admit(
                "fleet-robot1",
                OrderKind::Release,
                11,
                &[r("fleet-robot1", 10)],
            );
            assert!(matches!(v, Verdict::Refused(_)));
        }
        // The ground releases what it saw...
        let release = [r("fleet-robot1", 10)];
        assert_eq!(
            g.admit("fleet-ground", OrderKind::Release, 5, &release),
            Verdict::Apply
        );
        assert!(!g.latched());
        assert_eq!(
            g.admit("fleet-ground", OrderKind::Arm, 6, &[]),
            Verdict::Apply
        );
        // ...a new engage latches again, with an older number than the ground's clock...
        assert_eq!(
            g.admit("fleet-ground", OrderKind::Engage, 7, &[]),
            Verdict::Apply
        );
        assert_eq!(
            g.admit("fleet-robot2", OrderKind::Engage, 3, &[]),
            Verdict::Apply
        );
        // ...a replay of the earlier release is refused, and would undo nothing it names...
        assert!(matches!(
            g.admit("fleet-ground", OrderKind::Release, 5, &release),
            Verdict::Refused(_)
        ));
        assert!(matches!(
            g.admit("fleet-ground", OrderKind::Arm, 6, &[]),
            Verdict::Refused(_)
        ));
        assert_eq!(g.refused, 3);
        // ...and a release from a clock far ahead that has seen one engage of two leaves the
        // latch to the other.
        assert_eq!(
            g.admit(
                "fleet-ground",
                OrderKind::Release,
                u64::MAX,
                &[r("fleet-ground", 7)]
            ),
            Verdict::StillLatched(vec![r("fleet-robot2", 3)])
        );
        // Stopping orders are never refused for their number.
        assert_eq!(
            g.admit("fleet-ground", OrderKind::Disarm, 1, &[]),
            Verdict::Apply
        );
        assert_eq!(
            g.admit("fleet-ground", OrderKind::Engage, 2, &[]),
            Verdict::Apply
        );
        // What a restarted receiver reloads is what it had.
        let text = serde_json::to_string(g.state()).unwrap();
        let back: GateState = serde_json::from_str(&text).unwrap();
        assert_eq!(&back, g.state());
        assert_eq!(
            back.latched_by.iter().cloned().collect::<Vec<_>>(),
            [r("fleet-ground", 2), r("fleet-robot2", 3)]
        );
    }

    #[test]
    fn the_latch_holds_one_engage_per_issuer_and_stays_bounded() {
        let mut g = OrderGate::new(Authority::new("ground"), GateState::default());
        g.admit("fleet-robot1", OrderKind::Engage, 10, &[]);
        g.admit("fleet-robot1", OrderKind::Engage, 20, &[]);
        assert_eq!(g.latched_by(), [r("fleet-robot1", 20)]);
        // A release that saw the older engage only leaves the newer.
        assert_eq!(
            g.admit(
                "fleet-ground",
                OrderKind::Release,
                30,
                &[r("fleet-robot1", 10)]
            ),
            Verdict::StillLatched(vec![r("fleet-robot1", 20)])
        );
        // A replayed older engage does not replace the newer one.
        g.admit("fleet-robot1", OrderKind::Engage, 5, &[]);
        assert_eq!(g.latched_by(), [r("fleet-robot1", 20)]);
        // Thousands of issuers (an unsecured network): the gate stays bounded and latched.
        for i in 0..1000u64 {
            g.admit(&format!("fleet-h{i}"), OrderKind::Engage, 100 + i, &[]);
        }
        assert!(g.latched());
        assert_eq!(g.state().latched_by.len(), MAX_ISSUERS);
        assert!(g.state().last.len() <= MAX_ISSUERS);
        assert!(g.latched_by().contains(&r("fleet-h999", 1099)));
    }

    #[test]
    fn sequence_numbers_increase_even_when_the_clock_does_not() {
        assert_eq!(next_seq(5_000_000, None), 5_000);
        assert_eq!(next_seq(5_000_000, Some(5_000)), 5_001);
        assert_eq!(next_seq(1_000, Some(9)), 10);
        assert_eq!(next_seq(0, Some(u64::MAX)), u64::MAX);
    }
}
