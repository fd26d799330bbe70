//! The supervisor of `fleet up`, sans-IO: which components are alive (their liveliness and
//! readiness tokens), go/no-go, what a component's exit means (an injected crash to restart
//! after its delay, one that stays down, or a death), when a restart is due, and which
//! component's token went away during the run. Time comes in as a value (`now`) and decisions
//! go out as values; the driver (`crate::run`) owns the processes and the session.

use interfaces::keys::Keys;
use interfaces::Component;
use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};

/// A controller's token can go a moment before its exit is seen, and the exit status says
/// whether it was an injected crash: it is lost after this long without either.
pub const CONTROLLER_GRACE: Duration = Duration::from_secs(1);

/// One supervised component, as the supervisor sees it.
#[derive(Debug, Clone)]
pub struct Member {
    pub name: String,
    /// The liveliness token it declares: (system, component).
    pub token: (u16, Component),
    /// The host that runs it, when it is not this one.
    pub remote: Option<String>,
    /// The restart delay of each of its injected crashes, in step order (None: it stays down).
    pub crashes: Vec<Option<Duration>>,
}

/// Why a component counts as dead.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Death {
    /// Its process exited, not by an injected crash (the exit status as text).
    Exited { member: usize, status: String },
    /// Its token went away during the run.
    TokenGone { member: usize },
    /// Its restart after an injected crash could not be made.
    RestartFailed { member: usize, why: String },
}

/// What an exit means.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExitVerdict {
    /// An injected crash: started again at this instant.
    RestartAt(Instant),
    /// An injected crash after which it stays down.
    StaysDown,
    /// A death (in [`Supervisor::deaths`]).
    Died,
}

/// The go/no-go decision at one instant.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum GoNoGo {
    /// Still waiting for tokens.
    Wait,
    /// Every component alive and every controller ready.
    Go,
    /// A component died before go.
    Died,
    /// The timeout passed (or the operator stopped) with these components missing (each
    /// name, and for a controller not yet ready why).
    Missing(Vec<(usize, String)>),
}

/// The supervisor's state.
#[derive(Debug)]
pub struct Supervisor {
    keys: Keys,
    members: Vec<Member>,
    alive: BTreeMap<String, bool>,
    go_start: Instant,
    go_timeout: Duration,
    restarts: Vec<u32>,
    pending: Vec<(Instant, usize)>,
    crashed: BTreeSet<usize>,
    gone_since: BTreeMap<usize, Instant>,
    reported: BTreeSet<usize>,
    deaths: Vec<Death>,
}

impl Supervisor {
    /// A supervisor of `members`, whose go/no-go started at `now` and gives up after
    /// `go_timeout`.
    pub fn new(keys: Keys, members: Vec<Member>, now: Instant, go_timeout: Duration) -> Self {
        let n = members.len();
        Supervisor {
            keys,
            members,
            alive: BTreeMap::new(),
            go_start: now,
            go_timeout,
            restarts: vec![0; n],
            pending: Vec::new(),
            crashed: BTreeSet::new(),
            gone_since: BTreeMap::new(),
            reported: BTreeSet::new(),
            deaths: Vec::new(),
        }
    }

    pub fn keys(&self) -> &Keys {
        &self.keys
    }

    pub fn members(&self) -> &[Member] {
        &self.members
    }

    /// The deaths so far, in the order they were seen.
    pub fn deaths(&self) -> &[Death] {
        &self.deaths
    }

    /// Seconds since go/no-go started.
    pub fn since_start(&self, now: Instant) -> f64 {
        now.saturating_duration_since(self.go_start).as_secs_f64()
    }

    /// A liveliness or readiness token at `key` appeared (`up`) or went away.
    pub fn token(&mut self, key: String, up: bool) {
        self.alive.insert(key, up);
    }

    fn liveliness(&self, i: usize) -> String {
        let (system, c) = self.members[i].token;
        self.keys.liveliness(system, c)
    }

    fn is_alive(&self, i: usize) -> Option<bool> {
        self.alive.get(&self.liveliness(i)).copied()
    }

    fn is_ready(&self, i: usize) -> bool {
        let (system, c) = self.members[i].token;
        c != Component::Controller || self.alive.get(&self.keys.ready(system, c)) == Some(&true)
    }

    /// Member `i`'s process exited at `now` with `code` (None: by a signal); `status` is the
    /// exit status as text.
    pub fn exited(
        &mut self,
        i: usize,
        code: Option<i32>,
        status: String,
        now: Instant,
    ) -> ExitVerdict {
        let m = &self.members[i];
        let injected = m.token.1 == Component::Controller
            && code == Some(i32::from(controller::service::CRASH_EXIT));
        // The n-th crash of a robot (in step order) is its n-th exit with the crash status.
        let plan = m.crashes.get(self.restarts[i] as usize).copied();
        match (injected, plan) {
            (true, Some(after)) => {
                self.crashed.insert(i);
                match after {
                    Some(wait) => {
                        self.pending.push((now + wait, i));
                        ExitVerdict::RestartAt(now + wait)
                    }
                    None => ExitVerdict::StaysDown,
                }
            }
            _ => {
                self.deaths.push(Death::Exited { member: i, status });
                ExitVerdict::Died
            }
        }
    }

    /// Go/no-go at `now`; `stopping` when the operator asked to stop.
    pub fn go_no_go(&self, now: Instant, stopping: bool) -> GoNoGo {
        if !self.deaths.is_empty() {
            return GoNoGo::Died;
        }
        let missing: Vec<(usize, String)> = (0..self.members.len())
            .filter_map(|i| {
                let name = &self.members[i].name;
                if self.is_alive(i) != Some(true) {
                    Some((i, name.clone()))
                } else if !self.is_ready(i) {
                    Some((
                        i,
                        format!(
                            "{name} (not ready: it does not see its base, neighbours and recorder yet)"
                        ),
                    ))
                } else {
                    None
                }
            })
            .collect();
        if missing.is_empty() {
            GoNoGo::Go
        } else if stopping || now.saturating_duration_since(self.go_start) > self.go_timeout {
            GoNoGo::Missing(missing)
        } else {
            GoNoGo::Wait
        }
    }

    /// The members whose restart is due at `now` (each counted as restarted).
    pub fn due_restarts(&mut self, now: Instant) -> Vec<usize> {
        let due: Vec<usize> = self
            .pending
            .iter()
            .filter(|(t, _)| *t <= now)
            .map(|&(_, i)| i)
            .collect();
        self.pending.retain(|(t, _)| *t > now);
        for &i in &due {
            self.restarts[i] += 1;
        }
        due
    }

    /// A restart that could not be made is a death.
    pub fn restart_failed(&mut self, i: usize, why: String) {
        self.deaths.push(Death::RestartFailed { member: i, why });
    }

    /// During the run: the members whose token went away by `now` (each reported once), a
    /// controller only after [`CONTROLLER_GRACE`] without its exit. A member whose injected
    /// crash was seen is not watched.
    pub fn lost(&mut self, now: Instant) -> Vec<usize> {
        let mut out = Vec::new();
        for i in 0..self.members.len() {
            if self.crashed.contains(&i) {
                continue;
            }
            if self.is_alive(i) != Some(false) {
                self.gone_since.remove(&i);
                continue;
            }
            let since = *self.gone_since.entry(i).or_insert(now);
            if self.members[i].token.1 == Component::Controller
                && now.saturating_duration_since(since) < CONTROLLER_GRACE
            {
                continue;
            }
            if self.reported.insert(i) {
                self.deaths.push(Death::TokenGone { member: i });
                out.push(i);
            }
        }
        out
    }

    /// The robots whose controller's token is up.
    pub fn live_controllers(&self) -> Vec<u16> {
        (0..self.members.len())
            .filter(|&i| {
                self.members[i].token.1 == Component::Controller && self.is_alive(i) == Some(true)
            })
            .map(|i| self.members[i].token.0)
            .collect()
    }
}

/// Why the run phase ends ([`RunEnd::check`]).
#[derive(Debug, Clone, PartialEq)]
pub enum Ending {
    /// Every live controller traced the last step, or real time is over.
    Finished,
    /// No controller is left (after the first seconds, in which they come up).
    NoController,
    /// A stepped run made no step for `seconds`, at `frame`.
    Stalled { seconds: f64, frame: u64 },
}

/// When the run phase of `fleet up` ends, sans-IO. Real time ends by the clock, a second after
/// the last frame was due (a dropped pose means no command for it). A stepped run has no pace
/// of its own (a rendered camera in a debug build takes a large part of a second a step): it
/// fails only when no step is made for longer than the controllers' default
/// `--stepped-timeout` (30 s), so that a silent neighbour is first reported by them.
#[derive(Debug, Clone)]
pub struct RunEnd {
    realtime: bool,
    started: Instant,
    /// Real time's length: the run's steps times Ts, plus a second.
    length: Duration,
    /// The last frame that moved, and when.
    progress: (u64, Instant),
}

impl RunEnd {
    /// No step for this long ends a stepped run.
    pub const STALL: Duration = Duration::from_secs(45);
    /// No controller left after this long ends a run.
    pub const NONE_LEFT: Duration = Duration::from_secs(2);

    /// A run of `steps` samples of `ts` seconds that starts at `now`.
    pub fn new(realtime: bool, steps: u64, ts: f64, now: Instant) -> RunEnd {
        RunEnd {
            realtime,
            started: now,
            length: Duration::from_secs_f64((steps as f64 * ts + 1.0).max(0.0)),
            progress: (0, now),
        }
    }

    /// At `now`, with the camera at `frame`, `live` controllers and whether they all traced
    /// the last step: why the run ends, if it does.
    pub fn check(&mut self, now: Instant, frame: u64, live: usize, traced: bool) -> Option<Ending> {
        let elapsed = now.saturating_duration_since(self.started);
        if live > 0 && (traced || (self.realtime && elapsed > self.length)) {
            return Some(Ending::Finished);
        }
        if live == 0 && elapsed > Self::NONE_LEFT {
            return Some(Ending::NoController);
        }
        if frame > self.progress.0 {
            self.progress = (frame, now);
        }
        if !self.realtime && now.saturating_duration_since(self.progress.1) > Self::STALL {
            return Some(Ending::Stalled {
                seconds: Self::STALL.as_secs_f64(),
                frame,
            });
        }
        None
    }
}

/// Whether a repeated order (the start signal, until the first pose) is due again at `now`:
/// at once, then every 500 ms.
pub fn resend_due(last: Option<Instant>, now: Instant) -> bool {
    last.is_none_or(|t| now.saturating_duration_since(t) > Duration::from_millis(500))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn member(name: &str, system: u16, c: Component, crashes: Vec<Option<Duration>>) -> Member {
        Member {
            name: name.into(),
            token: (system, c),
            remote: None,
            crashes,
        }
    }

    /// A bridge and a controller of robot 1, the recorder; the controller's one injected crash
    /// restarts after 0.5 s.
    fn fleet(t0: Instant) -> Supervisor {
        Supervisor::new(
            Keys::new("t"),
            vec![
                member("robot-bridge-1", 1, Component::RobotBridge, vec![]),
                member(
                    "controller-1",
                    1,
                    Component::Controller,
                    vec![Some(Duration::from_millis(500))],
                ),
                member("recorder", 0, Component::Recorder, vec![]),
            ],
            t0,
            Duration::from_secs(30),
        )
    }

    fn up_all(s: &mut Supervisor) {
        let k = Keys::new("t");
        s.token(k.liveliness(1, Component::RobotBridge), true);
        s.token(k.liveliness(1, Component::Controller), true);
        s.token(k.liveliness(0, Component::Recorder), true);
        s.token(k.ready(1, Component::Controller), true);
    }

    #[test]
    fn go_waits_for_every_token_and_the_controllers_readiness() {
        let t0 = Instant::now();
        let k = Keys::new("t");
        let mut s = fleet(t0);
        assert_eq!(s.go_no_go(t0, false), GoNoGo::Wait);
        s.token(k.liveliness(1, Component::RobotBridge), true);
        s.token(k.liveliness(1, Component::Controller), true);
        s.token(k.liveliness(0, Component::Recorder), true);
        // Alive but not ready: still no go, and at the timeout it is named as not ready.
        assert_eq!(
            s.go_no_go(t0 + Duration::from_secs(29), false),
            GoNoGo::Wait
        );
        match s.go_no_go(t0 + Duration::from_secs(31), false) {
            GoNoGo::Missing(m) => {
                assert_eq!(m.len(), 1);
                assert_eq!(m[0].0, 1);
                assert!(m[0].1.contains("not ready"), "{m:?}");
            }
            other => panic!("{other:?}"),
        }
        s.token(k.ready(1, Component::Controller), true);
        assert_eq!(s.go_no_go(t0 + Duration::from_secs(31), false), GoNoGo::Go);
    }

    #[test]
    fn go_no_go_times_out_naming_the_missing_and_stops_at_once_when_asked() {
        let t0 = Instant::now();
        let k = Keys::new("t");
        let mut s = fleet(t0);
        s.token(k.liveliness(0, Component::Recorder), true);
        assert_eq!(
            s.go_no_go(t0 + Duration::from_secs(30), false),
            GoNoGo::Wait
        );
        let GoNoGo::Missing(m) = s.go_no_go(t0 + Duration::from_millis(30_001), false) else {
            panic!("no timeout");
        };
        let names: Vec<&str> = m.iter().map(|(_, n)| n.as_str()).collect();
        assert_eq!(names, ["robot-bridge-1", "controller-1"]);
        // Ctrl-C during go/no-go: no-go at once.
        assert!(matches!(s.go_no_go(t0, true), GoNoGo::Missing(_)));
    }

    #[test]
    fn an_exit_before_go_is_no_go() {
        let t0 = Instant::now();
        let mut s = fleet(t0);
        up_all(&mut s);
        let v = s.exited(0, Some(1), "exit status: 1".into(), t0);
        assert_eq!(v, ExitVerdict::Died);
        assert_eq!(s.go_no_go(t0, false), GoNoGo::Died);
        assert_eq!(
            s.deaths(),
            [Death::Exited {
                member: 0,
                status: "exit status: 1".into()
            }]
        );
    }

    #[test]
    fn an_injected_crash_restarts_after_its_delay_and_a_second_one_is_a_death() {
        let t0 = Instant::now();
        let k = Keys::new("t");
        let mut s = fleet(t0);
        up_all(&mut s);
        assert_eq!(s.go_no_go(t0, false), GoNoGo::Go);
        let crash = i32::from(controller::service::CRASH_EXIT);
        let at = t0 + Duration::from_secs(3);
        // Its token goes first, then the exit with the crash status.
        s.token(k.liveliness(1, Component::Controller), false);
        assert!(s.lost(at).is_empty(), "lost within the grace");
        assert_eq!(
            s.exited(1, Some(crash), "crash".into(), at),
            ExitVerdict::RestartAt(at + Duration::from_millis(500))
        );
        assert!(
            s.lost(at + Duration::from_secs(5)).is_empty(),
            "a crash is not a loss"
        );
        assert!(s.due_restarts(at + Duration::from_millis(499)).is_empty());
        assert_eq!(s.due_restarts(at + Duration::from_millis(500)), [1]);
        assert!(
            s.due_restarts(at + Duration::from_secs(1)).is_empty(),
            "once"
        );
        assert!(s.deaths().is_empty());
        // Restarted, it comes back; a second crash has no plan: a death.
        s.token(k.liveliness(1, Component::Controller), true);
        assert_eq!(s.live_controllers(), [1]);
        assert_eq!(
            s.exited(1, Some(crash), "crash".into(), at + Duration::from_secs(2)),
            ExitVerdict::Died
        );
        assert_eq!(s.deaths().len(), 1);
    }

    #[test]
    fn a_crash_planned_to_stay_down_is_not_a_death() {
        let t0 = Instant::now();
        let mut s = Supervisor::new(
            Keys::new("t"),
            vec![member("controller-2", 2, Component::Controller, vec![None])],
            t0,
            Duration::from_secs(30),
        );
        let crash = i32::from(controller::service::CRASH_EXIT);
        assert_eq!(
            s.exited(0, Some(crash), "crash".into(), t0),
            ExitVerdict::StaysDown
        );
        assert!(s.deaths().is_empty());
        assert!(s.due_restarts(t0 + Duration::from_secs(60)).is_empty());
    }

    #[test]
    fn a_lost_token_is_reported_once_a_controllers_after_its_grace() {
        let t0 = Instant::now();
        let k = Keys::new("t");
        let mut s = fleet(t0);
        up_all(&mut s);
        s.token(k.liveliness(0, Component::Recorder), false);
        s.token(k.liveliness(1, Component::Controller), false);
        assert_eq!(s.lost(t0), [2], "the recorder at once");
        assert!(s.lost(t0 + Duration::from_millis(999)).is_empty());
        assert_eq!(s.lost(t0 + CONTROLLER_GRACE), [1]);
        assert!(
            s.lost(t0 + Duration::from_secs(5)).is_empty(),
            "reported once"
        );
        assert!(s.live_controllers().is_empty());
        assert_eq!(s.deaths().len(), 2);
    }

    #[test]
    fn a_token_back_within_the_grace_is_not_a_loss() {
        let t0 = Instant::now();
        let k = Keys::new("t");
        let mut s = fleet(t0);
        up_all(&mut s);
        s.token(k.liveliness(1, Component::Controller), false);
        assert!(s.lost(t0).is_empty());
        s.token(k.liveliness(1, Component::Controller), true);
        assert!(s.lost(t0 + Duration::from_millis(500)).is_empty());
        // Gone again later: its grace starts again.
        s.token(k.liveliness(1, Component::Controller), false);
        assert!(s.lost(t0 + Duration::from_millis(1200)).is_empty());
        assert_eq!(s.lost(t0 + Duration::from_millis(2200)), [1]);
    }

    #[test]
    fn the_run_ends_when_traced_by_the_clock_without_controllers_or_when_stalled() {
        let t0 = Instant::now();
        let s = Duration::from_secs;
        // Real time, 100 steps of 50 ms: over 6 s after the start.
        let mut rt = RunEnd::new(true, 100, 0.05, t0);
        assert_eq!(rt.check(t0 + s(1), 20, 4, false), None);
        assert_eq!(
            rt.check(t0 + s(6), 100, 4, false),
            None,
            "at the length: not yet"
        );
        let late = t0 + Duration::from_millis(6001);
        assert_eq!(rt.check(late, 100, 4, false), Some(Ending::Finished));
        assert_eq!(rt.check(t0 + s(3), 60, 4, true), Some(Ending::Finished));
        // No controller: a grace of 2 s for them to come up.
        assert_eq!(rt.check(t0 + s(1), 0, 0, false), None);
        assert_eq!(rt.check(t0 + s(3), 0, 0, false), Some(Ending::NoController));
        // Stepped: the clock never ends it; 45 s without a new frame does, counted from the
        // last frame that moved.
        let mut st = RunEnd::new(false, 100, 0.05, t0);
        assert_eq!(st.check(t0 + s(40), 10, 4, false), None);
        assert_eq!(
            st.check(t0 + s(80), 10, 4, false),
            None,
            "45 s after frame 10, not yet"
        );
        assert_eq!(
            st.check(t0 + s(86), 10, 4, false),
            Some(Ending::Stalled {
                seconds: 45.0,
                frame: 10
            })
        );
        assert_eq!(st.check(t0 + s(500), 100, 4, true), Some(Ending::Finished));
        // The start signal: at once, then every 500 ms.
        assert!(resend_due(None, t0));
        assert!(!resend_due(Some(t0), t0 + Duration::from_millis(500)));
        assert!(resend_due(Some(t0), t0 + Duration::from_millis(501)));
    }
}
