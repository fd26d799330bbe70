//! The live controller's timing decisions, sans-IO (time comes in as `now`, decisions go out as
//! values; `crate::service` is their driver):
//! - [`PoseWatch`]: the pose-timeout failsafe (no pose for `pose_timeout` samples: enter the
//!   failsafe once, then hold zero once per sample until a pose steps again);
//! - [`Neighbours`]: the neighbours' liveliness (lost and back, whom a step waits for);
//! - [`WaitEstimate`]: the adaptive deadline's estimate of how long a wait takes;
//! - [`step_deadline`] and [`LateNotice`]: a step's deadline and the throttle of the late-plan
//!   events.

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
}
