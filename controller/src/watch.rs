//! The live controller's timing decisions, sans-IO (time comes in as `now`, decisions go out as
//! values; `crate::service` is their driver):
//! - [`PoseWatch`]: the pose-timeout failsafe (no pose for `pose_timeout` samples: enter the
//!   failsafe once, then hold zero once per sample until a pose steps again);
//! - [`Neighbours`]: the neighbours' liveliness (lost and back, whom a step waits for);
//! - [`WaitEstimate`]: the adaptive deadline's estimate of how long a wait takes;
//! - [`Iteration`]: Algorithm 1's iteration of one step over the network, as what to do next
//!   (wait for the neighbours' inputs until a time, solve a round, decide, done);
//! - [`step_deadline`] and [`LateNotice`]: a step's deadline and the throttle of the late-plan
//!   events;
//! - [`latency_after`] and [`Delayed`]: the pose-to-command latency estimate, and the messages
//!   the injection layer delays.

use interfaces::clock::Clock;
use interfaces::{RobotId, Stamp};
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// What the failsafe does at one tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Failsafe {
    /// The failsafe starts now (once per outage: a state change and an event).
    pub enter: bool,
    /// Send the zero command now (at entry, then once per sample).
    pub hold_zero: bool,
}

/// The pose-timeout failsafe of real time.
#[derive(Debug, Clone)]
pub struct PoseWatch {
    limit: Duration,
    period: Duration,
    last_pose: Option<Instant>,
    /// In the failsafe, and when it last held zero.
    holding: Option<Option<Instant>>,
}

impl PoseWatch {
    /// A failsafe after `limit` without a pose, holding zero every `period`.
    pub fn new(limit: Duration, period: Duration) -> PoseWatch {
        PoseWatch {
            limit,
            period,
            last_pose: None,
            holding: None,
        }
    }

    /// A pose of this robot arrived at `now` (the watch starts with the first).
    pub fn pose(&mut self, now: Instant) {
        self.last_pose = Some(now);
    }

    /// A step ran on a fresh pose: the failsafe, if it held, is over (true then).
    pub fn stepped(&mut self) -> bool {
        self.holding.take().is_some()
    }

    /// Whether the failsafe holds.
    pub fn holding(&self) -> bool {
        self.holding.is_some()
    }

    /// What to do at `now`.
    pub fn tick(&mut self, now: Instant) -> Failsafe {
        let mut f = Failsafe::default();
        let silent = self
            .last_pose
            .is_some_and(|t| now.saturating_duration_since(t) > self.limit);
        if !silent {
            return f;
        }
        if self.holding.is_none() {
            self.holding = Some(None);
            f.enter = true;
        }
        if self
            .holding
            .is_some_and(|z| z.is_none_or(|t| now.saturating_duration_since(t) >= self.period))
        {
            self.holding = Some(Some(now));
            f.hold_zero = true;
        }
        f
    }
}

/// A neighbour's liveliness changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Change {
    /// Its controller's token went away: the iteration goes on without it.
    Lost(RobotId),
    /// It came back.
    Back(RobotId),
}

/// The neighbours' liveliness, as their controllers' tokens say.
#[derive(Debug, Clone)]
pub struct Neighbours {
    ids: Vec<RobotId>,
    /// Neighbour -> whether its token is present (absent until first seen).
    alive: BTreeMap<RobotId, bool>,
}

impl Neighbours {
    pub fn new(ids: Vec<RobotId>) -> Neighbours {
        Neighbours {
            ids,
            alive: BTreeMap::new(),
        }
    }

    pub fn ids(&self) -> &[RobotId] {
        &self.ids
    }

    pub fn contains(&self, id: RobotId) -> bool {
        self.ids.contains(&id)
    }

    /// Robot `id`'s controller token appeared (`up`) or went away: a change once it had been
    /// seen (a first sighting is no change; robots that are not neighbours are ignored).
    pub fn token(&mut self, id: RobotId, up: bool) -> Option<Change> {
        if !self.contains(id) {
            return None;
        }
        match (self.alive.insert(id, up), up) {
            (Some(true), false) => Some(Change::Lost(id)),
            (Some(false), true) => Some(Change::Back(id)),
            _ => None,
        }
    }

    /// The neighbours seen and then lost.
    pub fn lost(&self) -> Vec<RobotId> {
        self.alive
            .iter()
            .filter(|(_, up)| !**up)
            .map(|(&j, _)| j)
            .collect()
    }

    /// Whose plans a step waits for: with the stepped clock every neighbour not lost (one not
    /// yet seen too: lockstep waits for it); in real time those whose token is present.
    pub fn awaited(&self, clock: Clock) -> Vec<RobotId> {
        self.ids
            .iter()
            .copied()
            .filter(|j| match clock {
                Clock::Stepped => self.alive.get(j) != Some(&false),
                Clock::Realtime => self.alive.get(j) == Some(&true),
            })
            .collect()
    }
}

/// Adaptive deadline: a running average of how long a wait takes (s), none before the first.
#[derive(Debug, Default, Clone, Copy)]
pub struct WaitEstimate(Option<f64>);

impl WaitEstimate {
    /// Whether a wait from `from` would end after `deadline` by the estimate.
    pub fn ends_after(&self, from: Instant, deadline: Instant) -> bool {
        self.0
            .is_some_and(|e| from + Duration::from_secs_f64(e) > deadline)
    }

    /// Skips a wait from `from` that would end after `deadline`: each skip lowers the estimate
    /// by 5 %, so a link that recovers is tried again.
    pub fn skip(&mut self, from: Instant, deadline: Instant) -> bool {
        let skip = self.ends_after(from, deadline);
        if skip {
            self.0 = self.0.map(|e| 0.95 * e);
        }
        skip
    }

    /// A wait of `waited` s after `work` s of work; `complete` when everything came. A wait the
    /// deadline cut is only a lower bound of the time: twice it is taken, so that the next
    /// steps skip instead of waiting until the deadline again (named choice).
    pub fn record(&mut self, work: f64, waited: f64, complete: bool) {
        let t = work + if complete { waited } else { 2.0 * waited };
        self.0 = Some(self.0.map_or(t, |e| 0.8 * e + 0.2 * t));
    }

    /// The estimate (s), if any wait was recorded.
    pub fn seconds(&self) -> Option<f64> {
        self.0
    }
}

/// The deadline of a step whose frame is stamped `stamp`, as an `Instant`: in real time the
/// stamp plus `fraction` of Ts (`now_stamp` is the system clock at `now`; a frame already past
/// it gets `now`); with the stepped clock `stepped_timeout` from `now`.
pub fn step_deadline(
    clock: Clock,
    stamp: Stamp,
    fraction: f64,
    ts: f64,
    stepped_timeout: Duration,
    now: Instant,
    now_stamp: Stamp,
) -> Instant {
    match clock {
        Clock::Stepped => now + stepped_timeout,
        Clock::Realtime => {
            let due = stamp.0 as f64 * 1e-9 + fraction * ts;
            let left = due - now_stamp.as_secs();
            now + Duration::from_secs_f64(left.max(0.0))
        }
    }
}

/// How long after `deadline` a command went out at `now` (None when in time).
pub fn late_by(deadline: Instant, now: Instant) -> Option<Duration> {
    (now > deadline).then(|| now - deadline)
}

/// The late-plan events: one per neighbour and second at most (the counters count every late
/// plan).
#[derive(Debug, Default, Clone)]
pub struct LateNotice {
    told: BTreeMap<RobotId, Instant>,
}

impl LateNotice {
    /// Whether to tell that `j` was late at `now` (and remember it if so).
    pub fn tell(&mut self, j: RobotId, now: Instant) -> bool {
        let quiet = self
            .told
            .get(&j)
            .is_some_and(|t| now.saturating_duration_since(*t) < Duration::from_secs(1));
        if !quiet {
            self.told.insert(j, now);
        }
        !quiet
    }
}

/// What a step's iteration waits for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Awaiting {
    /// The awaited neighbours' inputs of round q (their warm starts for q = 1).
    Round(u32),
    /// The awaited neighbours' answers to round q, for the decision after it.
    Decision(u32),
}

/// What the driver of a step's iteration does next ([`Iteration`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Next {
    /// Take inputs until the awaited ones have come or `until`; then [`Iteration::waited`].
    Wait { what: Awaiting, until: Instant },
    /// Solve round q on the inputs there are (late ones replaced) and publish its plan; then
    /// [`Iteration::solved`].
    Solve(u32),
    /// Decide after round q on the answers there are (Algorithm 1's stop); then
    /// [`Iteration::decided`].
    Decide(u32),
    /// The step's iteration is over.
    Done,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Round,
    Decision,
    Over,
}

/// Algorithm 1's iteration of one step over the network, sans-IO: round q solves on the
/// neighbours' plans that came by the deadline, the decision after it waits for their answers,
/// up to q_max rounds. The deadline ends the iteration after its round (the round always
/// runs, so the step has its solve). With the adaptive deadline (real time), from the waits
/// measured so far ([`WaitEstimate`]): round 1 runs at once on the plans of the step before
/// when the warm starts would come after the deadline; a round is the last when its answers,
/// or the next round, would end after it. The estimates persist from step to step.
#[derive(Debug, Default, Clone)]
pub struct Iteration {
    /// The time a Nash round takes, the neighbours' answer and a solve.
    pub round_time: WaitEstimate,
    /// The time the neighbours' warm starts take to arrive after this robot's.
    pub warm_start_wait: WaitEstimate,
    /// Waits and rounds the adaptive deadline cut, over all steps.
    pub rounds_cut: u64,
    q: u32,
    q_max: u32,
    deadline: Option<Instant>,
    adaptive: bool,
    phase: Option<Phase>,
    started: Option<Instant>,
    /// Round 1's wait was cut (not a measurement of the warm starts' time).
    cut_warm: bool,
    /// The last wait's inputs all came.
    ready: bool,
    solve_started: Option<Instant>,
    published: Option<Instant>,
}

impl Iteration {
    /// Starts a step's iteration of at most `q_max` rounds at `now`.
    pub fn begin(&mut self, q_max: u32, deadline: Instant, adaptive: bool, now: Instant) -> Next {
        self.q = 1;
        self.q_max = q_max;
        self.deadline = Some(deadline);
        self.adaptive = adaptive;
        self.started = Some(now);
        self.ready = false;
        if q_max == 0 {
            self.phase = Some(Phase::Over);
            return Next::Done;
        }
        self.round_wait(now)
    }

    fn round_wait(&mut self, now: Instant) -> Next {
        let Some(deadline) = self.deadline else {
            return self.done();
        };
        self.phase = Some(Phase::Round);
        self.cut_warm = false;
        let mut until = deadline;
        if self.adaptive && self.q == 1 && self.warm_start_wait.skip(now, deadline) {
            self.rounds_cut += 1;
            self.cut_warm = true;
            until = now;
        }
        Next::Wait {
            what: Awaiting::Round(self.q),
            until,
        }
    }

    fn done(&mut self) -> Next {
        self.phase = Some(Phase::Over);
        Next::Done
    }

    /// The wait ended at `now`; `ready` when all awaited inputs came.
    pub fn waited(&mut self, ready: bool, now: Instant) -> Next {
        self.ready = ready;
        match self.phase {
            Some(Phase::Round) => {
                if self.adaptive && self.q == 1 && !self.cut_warm {
                    let from = self.started.unwrap_or(now);
                    let waited = now.saturating_duration_since(from).as_secs_f64();
                    self.warm_start_wait.record(0.0, waited, ready);
                }
                Next::Solve(self.q)
            }
            Some(Phase::Decision) => {
                let (t0, published) = (
                    self.solve_started.unwrap_or(now),
                    self.published.unwrap_or(now),
                );
                let work = published.saturating_duration_since(t0).as_secs_f64();
                let waited = now.saturating_duration_since(published).as_secs_f64();
                self.round_time.record(work, waited, ready);
                Next::Decide(self.q)
            }
            Some(Phase::Over) | None => Next::Done,
        }
    }

    /// Round q's solve started at `started` and its plan went out at `published`.
    pub fn solved(&mut self, started: Instant, published: Instant) -> Next {
        if self.phase != Some(Phase::Round) || !self.ready {
            return self.done();
        }
        let Some(deadline) = self.deadline else {
            return self.done();
        };
        self.solve_started = Some(started);
        self.published = Some(published);
        if self.adaptive && self.round_time.skip(published, deadline) {
            self.rounds_cut += 1;
            return self.done();
        }
        self.phase = Some(Phase::Decision);
        Next::Wait {
            what: Awaiting::Decision(self.q),
            until: deadline,
        }
    }

    /// The decision after round q at `now`: `stops` is Algorithm 1's stop on the answers there
    /// are (`RobotController::stops_after`).
    pub fn decided(&mut self, stops: bool, now: Instant) -> Next {
        if self.phase != Some(Phase::Decision) || !self.ready || stops {
            return self.done();
        }
        let Some(deadline) = self.deadline else {
            return self.done();
        };
        if self.adaptive && self.round_time.ends_after(now, deadline) {
            self.rounds_cut += 1;
            return self.done();
        }
        self.q += 1;
        if self.q > self.q_max {
            return self.done();
        }
        self.round_wait(now)
    }
}

/// The pose-to-command latency estimate (s): a running average of each command's time from
/// its frame's capture stamp (`frame`) to its leaving (`sent`, the system clock), 20 % of the
/// way per command. A latency of a second or more is no measurement (named choice: a stalled
/// machine must not steer the delay compensation); a frame stamped after the command left (a
/// camera's clock ahead of this one) counts as no latency.
pub fn latency_after(estimate: Option<f64>, frame: Stamp, sent: Stamp) -> Option<f64> {
    let l = sent.0.saturating_sub(frame.0) as f64 * 1e-9;
    if !(l.is_finite() && l < 1.0) {
        return estimate;
    }
    Some(estimate.map_or(l, |e| 0.8 * e + 0.2 * l))
}

/// Messages the injection layer delays (`[faults]`): each released once its time comes.
#[derive(Debug, Clone)]
pub struct Delayed<T> {
    held: Vec<(Instant, T)>,
}

impl<T> Default for Delayed<T> {
    fn default() -> Self {
        Delayed { held: Vec::new() }
    }
}

impl<T> Delayed<T> {
    /// Holds `x` until `at`.
    pub fn hold(&mut self, at: Instant, x: T) {
        self.held.push((at, x));
    }

    /// The messages due at `now`, in the order they were held.
    pub fn due(&mut self, now: Instant) -> Vec<T> {
        if self.held.is_empty() {
            return Vec::new();
        }
        let (due, later): (Vec<_>, Vec<_>) = std::mem::take(&mut self.held)
            .into_iter()
            .partition(|(t, _)| *t <= now);
        self.held = later;
        due.into_iter().map(|(_, x)| x).collect()
    }

    /// When the next one is due.
    pub fn next(&self) -> Option<Instant> {
        self.held.iter().map(|(t, _)| *t).min()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TS: Duration = Duration::from_millis(50);

    #[test]
    fn the_failsafe_enters_once_after_the_timeout_and_holds_zero_once_per_sample() {
        let t0 = Instant::now();
        // pose_timeout of 3 samples.
        let mut w = PoseWatch::new(3 * TS, TS);
        assert_eq!(
            w.tick(t0 + Duration::from_secs(9)),
            Failsafe::default(),
            "no pose yet"
        );
        w.pose(t0);
        assert_eq!(
            w.tick(t0 + 3 * TS),
            Failsafe::default(),
            "at the limit: not yet"
        );
        let at = t0 + 3 * TS + Duration::from_millis(1);
        assert_eq!(
            w.tick(at),
            Failsafe {
                enter: true,
                hold_zero: true
            }
        );
        assert!(w.holding());
        // Ticks every 10 ms: zero once per sample, entry never again.
        let mut zeros = 0;
        for i in 1..=20 {
            let f = w.tick(at + Duration::from_millis(10 * i));
            assert!(!f.enter);
            zeros += u32::from(f.hold_zero);
        }
        assert_eq!(
            zeros, 4,
            "200 ms of ticks after the entry: one zero per 50 ms"
        );
        // A pose arrives and a step runs on it: over, and a later outage enters again.
        let back = at + Duration::from_millis(300);
        w.pose(back);
        assert!(w.stepped());
        assert!(!w.stepped(), "once");
        assert_eq!(w.tick(back + TS), Failsafe::default());
        assert!(w.tick(back + 4 * TS).enter);
    }

    #[test]
    fn a_lost_and_a_returning_neighbour() {
        let (a, b, stranger) = (RobotId(2), RobotId(3), RobotId(9));
        let mut n = Neighbours::new(vec![a, b]);
        // Before any token: stepped waits for both, real time for none.
        assert_eq!(n.awaited(Clock::Stepped), [a, b]);
        assert!(n.awaited(Clock::Realtime).is_empty());
        assert_eq!(n.token(a, true), None, "a first sighting is no change");
        assert_eq!(n.token(b, true), None);
        assert_eq!(n.token(stranger, false), None, "not a neighbour");
        assert_eq!(n.awaited(Clock::Realtime), [a, b]);
        assert_eq!(n.token(b, false), Some(Change::Lost(b)));
        assert_eq!(n.token(b, false), None, "lost once");
        assert_eq!(n.lost(), [b]);
        assert_eq!(n.awaited(Clock::Realtime), [a]);
        assert_eq!(n.awaited(Clock::Stepped), [a]);
        assert_eq!(n.token(b, true), Some(Change::Back(b)));
        assert!(n.lost().is_empty());
        assert_eq!(n.awaited(Clock::Realtime), [a, b]);
    }

    #[test]
    fn the_adaptive_deadline_skips_a_wait_that_would_end_after_it_and_recovers() {
        let t0 = Instant::now();
        let deadline = t0 + Duration::from_millis(40);
        let mut e = WaitEstimate::default();
        assert!(!e.skip(t0, deadline), "no estimate: wait");
        // A wait cut by the deadline after 30 ms of it, 5 ms of work: taken as 5 + 2 * 30.
        e.record(0.005, 0.030, false);
        assert!((e.seconds().unwrap() - 0.065).abs() < 1e-12);
        assert!(
            e.skip(t0, deadline),
            "65 ms from now ends after a 40 ms deadline"
        );
        assert!((e.seconds().unwrap() - 0.95 * 0.065).abs() < 1e-12);
        // Each skip lowers it by 5 %: after enough skips it waits again.
        let mut skips = 1;
        while e.skip(t0, deadline) {
            skips += 1;
        }
        // 0.065 * 0.95^n <= 0.040 first at n = 10.
        assert_eq!(skips, 10);
        // Complete waits move the average 20 % of the way.
        let before = e.seconds().unwrap();
        e.record(0.005, 0.010, true);
        assert!((e.seconds().unwrap() - (0.8 * before + 0.2 * 0.015)).abs() < 1e-12);
    }

    #[test]
    fn the_deadline_is_a_fraction_of_ts_after_the_frame_or_the_stepped_timeout() {
        let now = Instant::now();
        let timeout = Duration::from_secs(2);
        // A frame stamped at 100.000 s, the clock at 100.010 s, 80 % of 50 ms: 30 ms left.
        let stamp = Stamp::from_secs(100.0);
        let at = Stamp::from_secs(100.010);
        let d = step_deadline(Clock::Realtime, stamp, 0.8, 0.05, timeout, now, at);
        assert!(((d - now).as_secs_f64() - 0.030).abs() < 1e-6);
        // A frame that arrives after its deadline: due now.
        let late = Stamp::from_secs(100.2);
        assert_eq!(
            step_deadline(Clock::Realtime, stamp, 0.8, 0.05, timeout, now, late),
            now
        );
        // The stepped clock ignores the stamps.
        assert_eq!(
            step_deadline(Clock::Stepped, stamp, 0.8, 0.05, timeout, now, late),
            now + timeout
        );
        // A command after it is late by the difference.
        assert_eq!(late_by(d, d), None);
        assert_eq!(
            late_by(d, d + Duration::from_millis(3)),
            Some(Duration::from_millis(3))
        );
    }

    #[test]
    fn a_late_neighbour_is_told_once_a_second() {
        let t0 = Instant::now();
        let (a, b) = (RobotId(1), RobotId(2));
        let mut n = LateNotice::default();
        assert!(n.tell(a, t0));
        assert!(n.tell(b, t0), "per neighbour");
        assert!(!n.tell(a, t0 + Duration::from_millis(999)));
        assert!(n.tell(a, t0 + Duration::from_secs(1)));
        assert!(!n.tell(a, t0 + Duration::from_millis(1500)));
    }

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    #[test]
    fn a_step_iterates_round_by_round_until_its_stop_or_q_max() {
        let t0 = Instant::now();
        let deadline = t0 + ms(40);
        let mut it = Iteration::default();
        // Every neighbour answers at once and nobody stops: q_max = 3 rounds.
        let mut next = it.begin(3, deadline, false, t0);
        let mut seen = Vec::new();
        let mut now = t0;
        while next != Next::Done {
            seen.push(next);
            now += ms(1);
            next = match next {
                Next::Wait { .. } => it.waited(true, now),
                Next::Solve(_) => it.solved(now - ms(1), now),
                Next::Decide(_) => it.decided(false, now),
                Next::Done => unreachable!(),
            };
        }
        let wait = |what| Next::Wait {
            what,
            until: deadline,
        };
        let mut want = Vec::new();
        for q in 1..=3 {
            want.extend([
                wait(Awaiting::Round(q)),
                Next::Solve(q),
                wait(Awaiting::Decision(q)),
                Next::Decide(q),
            ]);
        }
        assert_eq!(seen, want);
        assert_eq!(it.rounds_cut, 0);
        // Algorithm 1's stop after round 1 ends it there.
        let mut it = Iteration::default();
        it.begin(3, deadline, false, t0);
        it.waited(true, t0);
        it.solved(t0, t0);
        assert_eq!(it.waited(true, t0), Next::Decide(1));
        assert_eq!(it.decided(true, t0), Next::Done);
    }

    #[test]
    fn the_deadline_ends_a_step_after_the_round_it_cut() {
        let t0 = Instant::now();
        let deadline = t0 + ms(40);
        let mut it = Iteration::default();
        it.begin(5, deadline, false, t0);
        it.waited(true, t0 + ms(2));
        it.solved(t0 + ms(2), t0 + ms(7));
        it.waited(true, t0 + ms(10));
        it.decided(false, t0 + ms(10));
        // Round 2's plans do not come by the deadline: round 2 still solves (late ones
        // replaced), and the step ends after it without waiting for answers.
        assert_eq!(it.waited(false, deadline), Next::Solve(2));
        assert_eq!(it.solved(deadline, deadline + ms(5)), Next::Done);
        // Answers cut by the deadline: the decision is made on what came, then it ends.
        let mut it = Iteration::default();
        it.begin(5, deadline, false, t0);
        it.waited(true, t0);
        it.solved(t0, t0 + ms(5));
        assert_eq!(it.waited(false, deadline), Next::Decide(1));
        assert_eq!(it.decided(false, deadline), Next::Done);
    }

    #[test]
    fn the_adaptive_deadline_cuts_the_warm_start_wait_and_the_rounds_it_cannot_finish() {
        let t0 = Instant::now();
        let ts = ms(50);
        let mut it = Iteration::default();
        // Step 1: the warm starts do not come; the deadline (40 ms) cuts the wait after 40 ms,
        // taken as 80 ms.
        let d1 = t0 + ms(40);
        assert_eq!(
            it.begin(3, d1, true, t0),
            Next::Wait {
                what: Awaiting::Round(1),
                until: d1
            }
        );
        assert_eq!(it.waited(false, d1), Next::Solve(1));
        assert_eq!(it.solved(d1, d1 + ms(5)), Next::Done);
        assert!((it.warm_start_wait.seconds().unwrap() - 0.080).abs() < 1e-9);
        // Step 2: 80 ms ends after its deadline, so round 1 runs at once on the plans there
        // are, and the cut wait is no measurement.
        let t1 = t0 + ts;
        let d2 = t1 + ms(40);
        assert_eq!(
            it.begin(3, d2, true, t1),
            Next::Wait {
                what: Awaiting::Round(1),
                until: t1
            }
        );
        assert_eq!(it.rounds_cut, 1);
        let estimate = it.warm_start_wait.seconds().unwrap();
        assert_eq!(it.waited(false, t1), Next::Solve(1));
        assert_eq!(it.warm_start_wait.seconds().unwrap(), estimate);
        // A round that took 5 ms of solve and 30 ms for the answers: with 35 ms measured, a
        // further round from the decision at 35 ms would end after the 40 ms deadline.
        let mut it = Iteration::default();
        it.begin(3, d1, true, t0);
        it.waited(true, t0);
        it.solved(t0, t0 + ms(5));
        assert_eq!(it.waited(true, t0 + ms(35)), Next::Decide(1));
        assert_eq!(it.decided(false, t0 + ms(35)), Next::Done);
        assert_eq!(it.rounds_cut, 1);
        // With 35 ms measured, a round whose plan goes out at 10 ms does not wait for answers.
        it.begin(3, d1, true, t0);
        it.waited(true, t0 + ms(5));
        assert_eq!(it.solved(t0 + ms(5), t0 + ms(10)), Next::Done);
        assert_eq!(it.rounds_cut, 2);
        // Without the adaptive deadline the same estimates change nothing.
        it.begin(3, d1, false, t0);
        it.waited(true, t0 + ms(5));
        assert_eq!(
            it.solved(t0 + ms(5), t0 + ms(10)),
            Next::Wait {
                what: Awaiting::Decision(1),
                until: d1
            }
        );
    }

    #[test]
    fn the_latency_estimate_and_the_delayed_messages() {
        let at = |ms: u64| Stamp(1_000_000_000_000 + ms * 1_000_000);
        let e = latency_after(None, at(0), at(10));
        assert!(
            (e.unwrap() - 0.010).abs() < 1e-12,
            "the first measurement is the estimate"
        );
        let e = latency_after(e, at(100), at(120));
        assert!((e.unwrap() - (0.8 * 0.010 + 0.2 * 0.020)).abs() < 1e-12);
        assert_eq!(
            latency_after(e, at(100), at(1200)),
            e,
            "a second or more: ignored"
        );
        let ahead = latency_after(e, at(100), at(50)).unwrap();
        assert!(
            (ahead - 0.8 * e.unwrap()).abs() < 1e-12,
            "a frame from the future: 0"
        );
        let t0 = Instant::now();
        let mut d = Delayed::default();
        assert_eq!(d.next(), None);
        d.hold(t0 + ms(20), "b");
        d.hold(t0 + ms(10), "a");
        d.hold(t0 + ms(20), "c");
        assert_eq!(d.next(), Some(t0 + ms(10)));
        assert!(d.due(t0 + ms(9)).is_empty());
        assert_eq!(d.due(t0 + ms(10)), ["a"]);
        assert_eq!(d.due(t0 + ms(30)), ["b", "c"]);
        assert_eq!(d.next(), None);
    }
}
