//! What the simulated camera takes from the network, checked against the keys it came on
//! (sans-IO): a true pose counts only for the robot its key names, from that robot's bridge
//! (the only one the policy lets publish there), and the start signal only from an issuer whose
//! role allows it, newer than the last one taken.

use interfaces::codec;
use interfaces::keys::Keys;
use interfaces::msg::Pose;
use interfaces::orders::{Authority, GateState, OrderGate, OrderKind, Verdict};
use interfaces::telemetry::Start;

#[derive(Debug)]
pub struct Guard {
    keys: Keys,
    gate: OrderGate,
    /// Truths whose body disagrees with their key, or that do not decode.
    pub mismatched: u64,
}

/// What a start order did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StartVerdict {
    Start,
    /// A repeat of the start already taken.
    Repeat,
    Refused(String),
}

impl Guard {
    pub fn new(keys: Keys, authority: Authority) -> Guard {
        Guard {
            keys,
            gate: OrderGate::new(authority, GateState::default()),
            mismatched: 0,
        }
    }

    /// A true pose on `key`: the pose, if its body agrees with the key.
    pub fn truth(&mut self, key: &str, payload: &[u8]) -> Option<Pose> {
        let origin = self.keys.parse_origin(key);
        match (origin, codec::decode::<Pose>(payload)) {
            (Some(o), Ok(p)) if o.agrees(p.header.sender, Some(p.robot)) => Some(p),
            _ => {
                self.mismatched += 1;
                None
            }
        }
    }

    /// A start order on `key`.
    pub fn start(&mut self, key: &str, payload: &[u8]) -> StartVerdict {
        let Some((issuer, OrderKind::Start)) = self.keys.parse_order(key) else {
            self.mismatched += 1;
            return StartVerdict::Refused(format!("`{key}` is not a start order"));
        };
        let Ok(s) = codec::decode::<Start>(payload) else {
            self.mismatched += 1;
            return StartVerdict::Refused(format!("the start order of {issuer} does not decode"));
        };
        match self.gate.admit(issuer, OrderKind::Start, s.header.seq, &[]) {
            Verdict::Apply => StartVerdict::Start,
            Verdict::Repeat => StartVerdict::Repeat,
            Verdict::Refused(why) => StartVerdict::Refused(why),
            Verdict::StillLatched(_) => StartVerdict::Repeat,
        }
    }

    /// Start orders refused (role, replay).
    pub fn refused(&self) -> u64 {
        self.gate.refused
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use interfaces::keys::Stream;
    use interfaces::{Component, Header, RobotId, Sender, Stamp};

    fn truth(robot: u16, from: u16) -> Vec<u8> {
        codec::encode(&Pose {
            header: Header {
                stamp: Stamp(1),
                seq: 1,
                sender: Sender {
                    system: from,
                    component: Component::RobotBridge,
                },
            },
            robot: RobotId(robot),
            frame: 3,
            x: 9.0,
            y: 9.0,
            theta: 0.0,
            quality: 1.0,
        })
        .unwrap()
    }

    #[test]
    fn a_truth_counts_for_its_key_only_and_the_start_for_the_ground_only() {
        let keys = Keys::new("t");
        let mut g = Guard::new(keys.clone(), Authority::new("ground"));
        let on2 = keys.robot(RobotId(2), Stream::Truth);
        assert!(g.truth(&on2, &truth(2, 2)).is_some());
        // Robot 2's bridge says robot 1 is at (9, 9): not believed.
        assert!(g.truth(&on2, &truth(1, 2)).is_none());
        assert!(g.truth(&on2, &truth(2, 1)).is_none());
        assert!(g.truth(&on2, b"{").is_none());
        assert_eq!(g.mismatched, 3);
        let start = |seq: u64| {
            codec::encode(&Start {
                header: interfaces::telemetry::order_header(Stamp(0), seq),
            })
            .unwrap()
        };
        let robot1 = keys.order("fleet-robot1", OrderKind::Start);
        assert!(matches!(
            g.start(&robot1, &start(5)),
            StartVerdict::Refused(_)
        ));
        let ground = keys.order("fleet-ground", OrderKind::Start);
        assert_eq!(g.start(&ground, &start(5)), StartVerdict::Start);
        assert_eq!(g.start(&ground, &start(5)), StartVerdict::Repeat);
        assert!(matches!(
            g.start(&ground, &start(4)),
            StartVerdict::Refused(_)
        ));
        assert_eq!(g.refused(), 2);
    }
}
