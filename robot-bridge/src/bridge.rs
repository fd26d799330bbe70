//! The bridge's command handling, sans-IO: every command is checked (decodable, from this
//! robot's controller, finite, still valid and not valid too far ahead, a new sequence number
//! of its sender's session, within the limits), and the base is stopped when no valid command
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
    /// A command valid further than this ahead of the bridge's clock (s) is refused: the
    /// manifest's command horizon plus the clock offset it allows (1.1 s by default).
    pub max_ahead: f64,
}

/// The default of [`BridgeConfig::max_ahead`]: 1 s plus 0.1 s of clock offset.
pub const DEFAULT_MAX_AHEAD: f64 = 1.1;

/// What the bridge counted since it started (its status).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BridgeCounters {
    pub applied: u64,
    /// Of the refused: beyond the limits.
    pub out_of_range: u64,
    /// Refused: not decodable, for another robot, not finite, stale, valid too far ahead,
    /// replayed.
    pub refused: u64,
    /// Of the refused: a sequence number that did not increase for its sender's session, or
    /// an older session.
    pub replayed: u64,
    /// Of the refused: a body that disagrees with the key (another robot, another sender).
    pub mismatched: u64,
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
    /// The controller's session and the last sequence number taken from it.
    session: Option<(u64, u64)>,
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
            session: None,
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
        // The key is robot i's `cmd`, which only robot i's controller may publish: a body
        // that says otherwise is not believed.
        let controller = interfaces::Sender {
            system: self.cfg.robot.0,
            component: interfaces::Component::Controller,
        };
        if cmd.robot != self.cfg.robot || cmd.header.sender != controller {
            out.push((
                BridgeEventKind::RejectedMalformed,
                format!(
                    "command for robot {} from {}/{} on robot {}'s key",
                    cmd.robot,
                    cmd.header.sender.system,
                    cmd.header.sender.component.as_str(),
                    self.cfg.robot
                ),
            ));
            self.counters.refused += 1;
            self.counters.mismatched += 1;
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
        let ahead = cmd.valid_until.0.saturating_sub(now.0) as f64 * 1e-9;
        if ahead > self.cfg.max_ahead {
            out.push((
                BridgeEventKind::RejectedTooFarAhead,
                format!(
                    "command of step {} valid {ahead:.3} s ahead, more than the {} s allowed",
                    cmd.step, self.cfg.max_ahead
                ),
            ));
            self.counters.refused += 1;
            return out;
        }
        let (session, seq) = (cmd.session, cmd.header.seq);
        if let Some((current, last)) = self.session {
            if session < current || (session == current && seq <= last) {
                out.push((
                    BridgeEventKind::RejectedReplay,
                    if session < current {
                        format!("command of step {} from an older session ({session} < {current})", cmd.step)
                    } else {
                        format!(
                            "command of step {} numbered {seq}, not after the last one taken ({last})",
                            cmd.step
                        )
                    },
                ));
                self.counters.refused += 1;
                self.counters.replayed += 1;
                return out;
            }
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
        self.session = Some((session, seq));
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

#[cfg(test)]
mod tests {
    use super::*;
    use interfaces::{Component, Header, Sender};

    fn cmd(v: f64, w: f64, valid_until: u64, robot: u16) -> Vec<u8> {
        use std::sync::atomic::{AtomicU64, Ordering};
        // Each command its own number, as a controller's.
        static SEQ: AtomicU64 = AtomicU64::new(1);
        numbered(
            v,
            w,
            valid_until,
            robot,
            7,
            SEQ.fetch_add(1, Ordering::Relaxed),
        )
    }

    fn numbered(v: f64, w: f64, valid_until: u64, robot: u16, session: u64, seq: u64) -> Vec<u8> {
        codec::encode(&Command {
            header: Header {
                stamp: Stamp(0),
                seq,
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
            session,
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
            max_ahead: 2.0,
        })
    }

    #[test]
    fn replayed_forged_and_far_future_commands_do_not_move_the_base() {
        let mut b = core();
        let s = |ms: u64| Stamp(ms * 1_000_000);
        let go = numbered(0.3, 0.1, 1_000_000_000, 1, 100, 5);
        assert!(b.on_command(s(0), &go).is_empty());
        assert_eq!(b.tick(s(1)).0, (0.3, 0.1));
        b.arm(false);
        b.arm(true);
        // The same command again (a replay or a duplicate), an older number, an older
        // session: refused, the base stays stopped.
        for (session, seq) in [(100, 5), (100, 4), (99, 50)] {
            let r = b.on_command(s(2), &numbered(0.3, 0.1, 1_000_000_000, 1, session, seq));
            assert_eq!(r[0].0, BridgeEventKind::RejectedReplay, "{session} {seq}");
            assert_eq!(b.tick(s(3)).0, (0.0, 0.0));
        }
        // Valid until u64::MAX, or 2.5 s ahead with 2 s allowed: refused.
        for until in [u64::MAX, 2_500_000_000] {
            let r = b.on_command(s(0), &numbered(0.3, 0.1, until, 1, 100, 6));
            assert_eq!(r[0].0, BridgeEventKind::RejectedTooFarAhead);
            assert_eq!(b.tick(s(3)).0, (0.0, 0.0));
        }
        // Robot 1's key carrying another sender's body.
        let mut forged: Command =
            codec::decode(&numbered(0.3, 0.1, 1_000_000_000, 1, 100, 9)).unwrap();
        forged.header.sender.component = Component::Fleet;
        let r = b.on_command(s(4), &codec::encode(&forged).unwrap());
        assert_eq!(r[0].0, BridgeEventKind::RejectedMalformed);
        let c = b.counters();
        assert_eq!((c.refused, c.replayed, c.mismatched), (6, 3, 1));
        // A new number of the session, then a restarted controller (a newer session that
        // counts from 1): applied.
        assert!(b
            .on_command(s(5), &numbered(0.2, 0.0, 1_000_000_000, 1, 100, 6))
            .is_empty());
        assert_eq!(b.tick(s(6)).0, (0.2, 0.0));
        assert!(b
            .on_command(s(7), &numbered(0.1, 0.0, 1_000_000_000, 1, 200, 1))
            .is_empty());
        assert_eq!(b.tick(s(8)).0, (0.1, 0.0));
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
        // A new command each time (a repeated one is a replay).
        let go = || cmd(0.3, 0.1, 1_000_000_000, 1);
        assert!(b.on_command(s(0), &go()).is_empty());
        assert_eq!(b.tick(s(10)).0, (0.0, 0.0), "disarmed");
        assert_eq!(b.counters().disarmed, 1);
        assert_eq!(b.state().0, ComponentState::Standby);
        assert_eq!(b.arm(true).unwrap().0, BridgeEventKind::Armed);
        assert!(b.arm(true).is_none(), "arming twice is no event");
        // Armed but no command yet: waiting, not a watchdog stop.
        assert!(b.tick(s(20)).1.is_none());
        assert_eq!(b.state().0, ComponentState::Active);
        b.on_command(s(30), &go());
        assert_eq!(b.tick(s(40)).0, (0.3, 0.1));
        // The e-stop: zero at once, latched; arming is refused until the release.
        assert_eq!(b.estop(true).unwrap().0, BridgeEventKind::EstopStop);
        assert_eq!(b.tick(s(41)).0, (0.0, 0.0));
        b.on_command(s(42), &go());
        assert_eq!(b.tick(s(43)).0, (0.0, 0.0));
        assert_eq!(b.arm(true).unwrap().0, BridgeEventKind::ArmRefused);
        assert_eq!((b.state().0, b.armed()), (ComponentState::Emergency, false));
        assert_eq!(b.estop(false).unwrap().0, BridgeEventKind::EstopReleased);
        assert_eq!((b.state().0, b.armed()), (ComponentState::Standby, false));
        b.on_command(s(50), &go());
        assert_eq!(b.tick(s(51)).0, (0.0, 0.0), "released, still disarmed");
        // Re-armed, then commands stop: the watchdog makes the state critical.
        b.arm(true);
        b.on_command(s(60), &go());
        assert_eq!(b.tick(s(61)).0, (0.3, 0.1));
        assert_eq!(b.tick(s(400)).1.unwrap().0, BridgeEventKind::WatchdogStop);
        assert_eq!(b.state().0, ComponentState::Critical);
        // Disarming stops it too.
        b.on_command(s(410), &go());
        assert_eq!(b.arm(false).unwrap().0, BridgeEventKind::Disarmed);
        assert_eq!(b.tick(s(411)).0, (0.0, 0.0));
    }
}
