//! The bridge's command handling, sans-IO: every command is checked (decodable, for this robot,
//! finite, still valid, within the limits), and the base is stopped when no valid command
//! arrived within the timeout. Time comes in as nanoseconds on the bridge's clock.

use interfaces::codec;
use interfaces::msg::{BridgeEventKind, Command};
use interfaces::telemetry::ComponentState;
use interfaces::{RobotId, Stamp};

#[derive(Debug, Clone, Copy)]
pub struct BridgeConfig {
    pub robot: RobotId,
    pub v_max: f64,
    pub w_max: f64,
    /// Stop the base when no valid command arrived for this long (s).
    pub command_timeout: f64,
    /// Start armed (diagnostics; a fleet starts disarmed and is armed by `fleet arm`).
    pub start_armed: bool,
}

/// What the bridge counted since it started (its status).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BridgeCounters {
    pub applied: u64,
    /// Of the refused: beyond the limits.
    pub out_of_range: u64,
    /// Refused: not decodable, for another robot, not finite, stale.
    pub refused: u64,
    /// Valid commands that arrived while the base was disarmed or e-stopped.
    pub disarmed: u64,
    pub watchdog_stops: u64,
}

#[derive(Debug)]
pub struct BridgeCore {
    cfg: BridgeConfig,
    armed: bool,
    estop: bool,
    counters: BridgeCounters,
    last_valid: Option<Stamp>,
    /// The control step of the command being applied.
    step: Option<u64>,
    current: (f64, f64),
    watchdog_stopped: bool,
}

/// What the bridge reports.
pub type Report = (BridgeEventKind, String);

impl BridgeCore {
    pub fn new(cfg: BridgeConfig) -> BridgeCore {
        BridgeCore {
            armed: cfg.start_armed,
            estop: false,
            counters: BridgeCounters::default(),
            cfg,
            last_valid: None,
            step: None,
            current: (0.0, 0.0),
            watchdog_stopped: false,
        }
    }

    /// A `cmd` payload arrived at `now`.
    pub fn on_command(&mut self, now: Stamp, payload: &[u8]) -> Vec<Report> {
        let mut out = Vec::new();
        // Look at v and w before typed decoding: a NaN sent by a non-Rust client arrives as
        // null (or as a string), which must be reported as such, not as garbage.
        if let Ok(value) = serde_json::from_slice::<serde_json::Value>(payload) {
            for f in ["v", "w"] {
                if value.get(f).is_some_and(|x| !x.is_number()) {
                    out.push((
                        BridgeEventKind::RejectedNotFinite,
                        format!("command field `{f}` is {} (not a finite number)", value[f]),
                    ));
                    self.counters.refused += 1;
                    return out;
                }
            }
        }
        let cmd: Command = match codec::decode(payload) {
            Ok(c) => c,
            Err(e) => {
                out.push((BridgeEventKind::RejectedMalformed, e.to_string()));
                self.counters.refused += 1;
                return out;
            }
        };
        if cmd.robot != self.cfg.robot {
            out.push((
                BridgeEventKind::RejectedMalformed,
                format!(
                    "command for robot {} on robot {}'s key",
                    cmd.robot, self.cfg.robot
                ),
            ));
            self.counters.refused += 1;
            return out;
        }
        if !(cmd.v.is_finite() && cmd.w.is_finite()) {
            out.push((
                BridgeEventKind::RejectedNotFinite,
                format!("v = {}, w = {}", cmd.v, cmd.w),
            ));
            self.counters.refused += 1;
            return out;
        }
        if cmd.valid_until < now {
            out.push((
                BridgeEventKind::RejectedStale,
                format!(
                    "command of step {} expired {:.3} s ago",
                    cmd.step,
                    (now.0 - cmd.valid_until.0) as f64 * 1e-9
                ),
            ));
            self.counters.refused += 1;
            return out;
        }
        // Beyond the limits: refused, not clamped. The controllers never send such a command
        // (their inverse map applies the same limits), so one means a wrong sender.
        if cmd.v.abs() > self.cfg.v_max || cmd.w.abs() > self.cfg.w_max {
            out.push((
                BridgeEventKind::RejectedOutOfRange,
                format!(
                    "v = {}, w = {} beyond the limits |v| <= {}, |w| <= {}",
                    cmd.v, cmd.w, self.cfg.v_max, self.cfg.w_max
                ),
            ));
            self.counters.refused += 1;
            self.counters.out_of_range += 1;
            return out;
        }
        let (v, w) = (cmd.v, cmd.w);
        if !self.armed || self.estop {
            // Valid, but the base may not move: counted, and nothing is applied.
            self.counters.disarmed += 1;
            return out;
        }
        self.counters.applied += 1;
        self.current = (v, w);
        self.step = Some(cmd.step);
        self.last_valid = Some(now);
        self.watchdog_stopped = false;
        out
    }

    /// Arms (the base may move with the next valid command) or disarms (it stops now). Arming is
    /// refused while the e-stop is latched.
    pub fn arm(&mut self, armed: bool) -> Option<Report> {
        if armed && self.estop {
            return Some((
                BridgeEventKind::ArmRefused,
                "arm refused: the e-stop is latched (release it first)".into(),
            ));
        }
        if self.armed == armed {
            return None;
        }
        self.armed = armed;
        if !armed {
            self.halt();
        }
        Some((
            if armed {
                BridgeEventKind::Armed
            } else {
                BridgeEventKind::Disarmed
            },
            if armed {
                "armed"
            } else {
                "disarmed: base stopped"
            }
            .into(),
        ))
    }

    /// Engages (the base stops now and stays stopped) or releases the e-stop. A release leaves
    /// the base disarmed.
    pub fn estop(&mut self, engaged: bool) -> Option<Report> {
        if self.estop == engaged {
            return None;
        }
        self.estop = engaged;
        self.halt();
        if !engaged {
            self.armed = false;
        }
        Some(if engaged {
            (
                BridgeEventKind::EstopStop,
                "e-stop: base stopped, latched".into(),
            )
        } else {
            (
                BridgeEventKind::EstopReleased,
                "e-stop released: disarmed".into(),
            )
        })
    }

    fn halt(&mut self) {
        self.current = (0.0, 0.0);
        self.last_valid = None;
        self.watchdog_stopped = false;
    }

    pub fn armed(&self) -> bool {
        self.armed && !self.estop
    }

    pub fn counters(&self) -> BridgeCounters {
        self.counters
    }

    /// The bridge's state and why, for its heartbeat.
    pub fn state(&self) -> (ComponentState, String) {
        if self.estop {
            (ComponentState::Emergency, "e-stop latched".into())
        } else if !self.armed {
            (ComponentState::Standby, "disarmed".into())
        } else if self.watchdog_stopped {
            (
                ComponentState::Critical,
                format!(
                    "no valid command for {} s: base stopped",
                    self.cfg.command_timeout
                ),
            )
        } else {
            (
                ComponentState::Active,
                if self.last_valid.is_some() {
                    "armed, applying commands"
                } else {
                    "armed, waiting for a command"
                }
                .into(),
            )
        }
    }

    /// The control step of the last valid command (None before the first).
    pub fn step(&self) -> Option<u64> {
        self.step
    }

    /// The velocity to apply at `now`, and a report when the watchdog has just stopped the base.
    pub fn tick(&mut self, now: Stamp) -> ((f64, f64), Option<Report>) {
        if !self.armed || self.estop {
            return ((0.0, 0.0), None);
        }
        let fresh = self
            .last_valid
            .is_some_and(|t| now.0.saturating_sub(t.0) as f64 * 1e-9 <= self.cfg.command_timeout);
        if fresh {
            return (self.current, None);
        }
        let report = (!self.watchdog_stopped && self.last_valid.is_some()).then(|| {
            (
                BridgeEventKind::WatchdogStop,
                format!(
                    "no valid command for {} s: base stopped",
                    self.cfg.command_timeout
                ),
            )
        });
        if report.is_some() {
            self.counters.watchdog_stops += 1;
        }
        // A base armed a moment ago that has had no command yet is waiting, not failing.
        self.watchdog_stopped |= self.last_valid.is_some();
        self.current = (0.0, 0.0);
        ((0.0, 0.0), report)
    }

    /// Stops the base for shutdown.
    pub fn shutdown(&mut self) -> Report {
        self.current = (0.0, 0.0);
        (
            BridgeEventKind::ShutdownStop,
            "bridge shutting down: base stopped".into(),
        )
    }
}

/// A fleet order as the bridge sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FleetOrder {
    Estop(bool),
    Arm(bool),
}

/// Which fleet orders to apply. Senders repeat an order (with its first stamp) until it is
/// confirmed, so a repeat can arrive after a newer order. Stopping orders (e-stop engage,
/// disarm) are always applied; a release or an arm only when it was issued no earlier than the
/// last stopping order, so that a repeated release cannot undo a later e-stop. Named choice:
/// "issued" compares the senders' clocks; a release from a machine whose clock is behind the
/// one that stopped the base is refused (and said so), never an e-stop.
#[derive(Debug, Clone, Default)]
pub struct OrderGate {
    last_stop: Option<Stamp>,
}

impl OrderGate {
    pub fn admit(&mut self, stamp: Stamp, order: FleetOrder) -> bool {
        match order {
            FleetOrder::Estop(true) | FleetOrder::Arm(false) => {
                self.last_stop = Some(self.last_stop.map_or(stamp, |t| t.max(stamp)));
                true
            }
            FleetOrder::Estop(false) | FleetOrder::Arm(true) => {
                self.last_stop.is_none_or(|t| stamp >= t)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use interfaces::{Component, Header, Sender};

    fn cmd(v: f64, w: f64, valid_until: u64, robot: u16) -> Vec<u8> {
        codec::encode(&Command {
            header: Header {
                stamp: Stamp(0),
                seq: 1,
                sender: Sender {
                    system: robot,
                    component: Component::Controller,
                },
            },
            robot: RobotId(robot),
            step: 0,
            v,
            w,
            valid_until: Stamp(valid_until),
        })
        .unwrap()
    }

    fn core() -> BridgeCore {
        BridgeCore::new(BridgeConfig {
            robot: RobotId(1),
            v_max: 0.7,
            w_max: 3.0,
            command_timeout: 0.2,
            start_armed: true,
        })
    }

    #[test]
    fn accepts_clamps_refuses_and_stops() {
        let mut b = core();
        let s = |ms: u64| Stamp(ms * 1_000_000);
        assert!(b
            .on_command(s(0), &cmd(0.3, 0.1, 1_000_000_000, 1))
            .is_empty());
        assert_eq!(b.tick(s(100)).0, (0.3, 0.1));
        let r = b.on_command(s(100), &cmd(2.0, -9.0, 1_000_000_000, 1));
        assert_eq!(r[0].0, BridgeEventKind::RejectedOutOfRange);
        assert_eq!(b.tick(s(150)).0, (0.3, 0.1));
        let r = b.on_command(s(100), &cmd(0.7, -3.0, 1_000_000_000, 1));
        assert!(r.is_empty(), "at the limits exactly: applied");
        assert_eq!(b.tick(s(150)).0, (0.7, -3.0));
        assert_eq!((b.counters().refused, b.counters().out_of_range), (1, 1));
        assert_eq!(
            b.on_command(s(150), &cmd(0.1, 0.0, 10, 1))[0].0,
            BridgeEventKind::RejectedStale
        );
        assert_eq!(
            b.on_command(s(150), &cmd(0.1, 0.0, 1_000_000_000, 2))[0].0,
            BridgeEventKind::RejectedMalformed
        );
        let nan = br#"{"header":{"stamp":0,"seq":1,"sender":{"system":1,"component":"controller"}},"robot":1,"step":0,"v":null,"w":0.0,"valid_until":1000000000}"#;
        assert_eq!(
            b.on_command(s(150), nan)[0].0,
            BridgeEventKind::RejectedNotFinite
        );
        assert_eq!(
            b.on_command(s(150), b"\xff\x00garbage")[0].0,
            BridgeEventKind::RejectedMalformed
        );
        // Still the last valid command until the timeout; then a single watchdog report.
        assert_eq!(b.tick(s(290)).0, (0.7, -3.0));
        let (vw, r) = b.tick(s(400));
        assert_eq!(vw, (0.0, 0.0));
        assert_eq!(r.unwrap().0, BridgeEventKind::WatchdogStop);
        assert!(b.tick(s(500)).1.is_none());
    }

    #[test]
    fn never_moves_before_a_command() {
        let mut b = core();
        assert_eq!(b.tick(Stamp(5)), ((0.0, 0.0), None));
    }

    #[test]
    fn a_disarmed_or_estopped_base_never_moves_and_the_latch_holds() {
        let mut b = BridgeCore::new(BridgeConfig {
            start_armed: false,
            ..core().cfg
        });
        let s = |ms: u64| Stamp(ms * 1_000_000);
        let go = cmd(0.3, 0.1, 10_000_000_000, 1);
        assert!(b.on_command(s(0), &go).is_empty());
        assert_eq!(b.tick(s(10)).0, (0.0, 0.0), "disarmed");
        assert_eq!(b.counters().disarmed, 1);
        assert_eq!(b.state().0, ComponentState::Standby);
        assert_eq!(b.arm(true).unwrap().0, BridgeEventKind::Armed);
        assert!(b.arm(true).is_none(), "arming twice is no event");
        // Armed but no command yet: waiting, not a watchdog stop.
        assert!(b.tick(s(20)).1.is_none());
        assert_eq!(b.state().0, ComponentState::Active);
        b.on_command(s(30), &go);
        assert_eq!(b.tick(s(40)).0, (0.3, 0.1));
        // The e-stop: zero at once, latched; arming is refused until the release.
        assert_eq!(b.estop(true).unwrap().0, BridgeEventKind::EstopStop);
        assert_eq!(b.tick(s(41)).0, (0.0, 0.0));
        b.on_command(s(42), &go);
        assert_eq!(b.tick(s(43)).0, (0.0, 0.0));
        assert_eq!(b.arm(true).unwrap().0, BridgeEventKind::ArmRefused);
        assert_eq!((b.state().0, b.armed()), (ComponentState::Emergency, false));
        assert_eq!(b.estop(false).unwrap().0, BridgeEventKind::EstopReleased);
        assert_eq!((b.state().0, b.armed()), (ComponentState::Standby, false));
        b.on_command(s(50), &go);
        assert_eq!(b.tick(s(51)).0, (0.0, 0.0), "released, still disarmed");
        // Re-armed, then commands stop: the watchdog makes the state critical.
        b.arm(true);
        b.on_command(s(60), &go);
        assert_eq!(b.tick(s(61)).0, (0.3, 0.1));
        assert_eq!(b.tick(s(400)).1.unwrap().0, BridgeEventKind::WatchdogStop);
        assert_eq!(b.state().0, ComponentState::Critical);
        // Disarming stops it too.
        b.on_command(s(410), &go);
        assert_eq!(b.arm(false).unwrap().0, BridgeEventKind::Disarmed);
        assert_eq!(b.tick(s(411)).0, (0.0, 0.0));
    }

    #[test]
    fn stopping_orders_always_pass_and_older_releases_do_not() {
        let mut g = OrderGate::default();
        assert!(g.admit(Stamp(10), FleetOrder::Arm(true)));
        assert!(g.admit(Stamp(20), FleetOrder::Estop(true)));
        // A release issued before the e-stop (a repeat still in flight) is refused...
        assert!(!g.admit(Stamp(15), FleetOrder::Estop(false)));
        assert!(!g.admit(Stamp(10), FleetOrder::Arm(true)));
        // ...an e-stop or a disarm is never refused, however old its stamp...
        assert!(g.admit(Stamp(5), FleetOrder::Estop(true)));
        assert!(g.admit(Stamp(1), FleetOrder::Arm(false)));
        // ...and a later release passes.
        assert!(g.admit(Stamp(30), FleetOrder::Estop(false)));
        assert!(g.admit(Stamp(31), FleetOrder::Arm(true)));
    }
}
