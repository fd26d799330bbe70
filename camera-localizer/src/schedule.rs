//! When the simulated camera takes its frames, sans-IO: the bases' true poses it holds, which
//! frame is due, whom a stepped frame waits for, the latency of what it publishes, and when its
//! loop wakes next. Time comes in as `now`; the driver (`camera-localizer sim`) owns the
//! session and the eye that turns true poses into measured ones.

use interfaces::clock::Clock;
use interfaces::RobotId;
use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

/// A stepped frame that waits this long for a base is reported (once per frame).
pub const TELL_AFTER: Duration = Duration::from_secs(10);

/// How often the loop wakes at least (the heartbeat, the stop flag).
pub const IDLE: Duration = Duration::from_millis(50);

/// What to do about the next frame at one instant.
#[derive(Debug, Clone, PartialEq)]
pub enum Next {
    /// Nothing yet (not started, every frame out, the first frame's listeners not all there,
    /// or not its time).
    Idle,
    /// The stepped frame waits for these robots' true poses; `tell` once it has waited
    /// [`TELL_AFTER`].
    Waiting { missing: Vec<RobotId>, tell: bool },
    /// Take frame `k` with these true poses (None: no pose of that robot).
    Take {
        k: u64,
        truths: Vec<(RobotId, Option<[f64; 3]>)>,
    },
}

/// The camera's schedule.
#[derive(Debug)]
pub struct Schedule<T> {
    clock: Clock,
    ts: f64,
    steps: u64,
    ids: Vec<RobotId>,
    latency: Duration,
    started: bool,
    k: u64,
    /// Real time: when frame 0 was taken.
    t0: Option<Instant>,
    /// Truths by robot: with the stepped clock every frame waiting; in real time the newest.
    truths: BTreeMap<RobotId, BTreeMap<u64, [f64; 3]>>,
    waiting_since: Option<Instant>,
    told: bool,
    delayed: VecDeque<(Instant, T)>,
}

impl<T> Schedule<T> {
    /// `steps` frames of `ids` every `ts` s; what is published waits `latency`; `started`
    /// unless the start signal is awaited.
    pub fn new(
        clock: Clock,
        ts: f64,
        steps: u64,
        ids: Vec<RobotId>,
        latency: Duration,
        started: bool,
    ) -> Schedule<T> {
        Schedule {
            clock,
            ts,
            steps,
            ids,
            latency,
            started,
            k: 0,
            t0: None,
            truths: BTreeMap::new(),
            waiting_since: None,
            told: false,
            delayed: VecDeque::new(),
        }
    }

    /// The start signal came.
    pub fn start(&mut self) {
        self.started = true;
    }

    pub fn started(&self) -> bool {
        self.started
    }

    /// The next frame's number (the frames taken so far).
    pub fn frame(&self) -> u64 {
        self.k
    }

    /// Whether every frame is out.
    pub fn done(&self) -> bool {
        self.k >= self.steps
    }

    /// A base's true pose of its frame (real time keeps only the newest).
    pub fn truth(&mut self, robot: RobotId, frame: u64, pose: [f64; 3]) {
        let frames = self.truths.entry(robot).or_default();
        if self.clock == Clock::Realtime {
            frames.clear();
        }
        frames.insert(frame, pose);
    }

    /// When the loop wakes next after `now`.
    pub fn wake(&self, now: Instant) -> Instant {
        let idle = now + IDLE;
        match (self.started, self.clock) {
            (false, _) | (true, Clock::Stepped) => idle,
            // Every frame is out: only the delayed messages and the heartbeat are left.
            (true, Clock::Realtime) if self.done() => {
                self.delayed.front().map_or(idle, |(t, _)| (*t).min(idle))
            }
            (true, Clock::Realtime) => {
                let next = self.t0.map_or(now, |t| t + self.frame_time(self.k));
                self.delayed.front().map_or(next, |(t, _)| (*t).min(next))
            }
        }
    }

    fn frame_time(&self, k: u64) -> Duration {
        Duration::from_secs_f64(k as f64 * self.ts)
    }

    /// The next frame at `now`; `listening` when every component frame 0 is published to is
    /// there (`--wait-for`).
    pub fn next(&mut self, now: Instant, listening: bool) -> Next {
        if !self.started || self.done() || (self.k == 0 && !listening) {
            return Next::Idle;
        }
        let k = self.k;
        match self.clock {
            Clock::Stepped => {
                let missing: Vec<RobotId> = self
                    .ids
                    .iter()
                    .copied()
                    .filter(|id| !self.truths.get(id).is_some_and(|f| f.contains_key(&k)))
                    .collect();
                if !missing.is_empty() {
                    let since = *self.waiting_since.get_or_insert(now);
                    let tell = !self.told && now.saturating_duration_since(since) > TELL_AFTER;
                    self.told |= tell;
                    return Next::Waiting { missing, tell };
                }
                self.waiting_since = None;
                self.told = false;
                let truths = self
                    .ids
                    .iter()
                    .map(|id| (*id, self.truths.get_mut(id).and_then(|f| f.remove(&k))))
                    .collect();
                Next::Take { k, truths }
            }
            Clock::Realtime => {
                let t0 = *self.t0.get_or_insert(now);
                if now < t0 + self.frame_time(k) {
                    return Next::Idle;
                }
                let truths = self
                    .ids
                    .iter()
                    .map(|id| {
                        let newest = self.truths.get(id).and_then(|f| f.values().next_back());
                        (*id, newest.copied())
                    })
                    .collect();
                Next::Take { k, truths }
            }
        }
    }

    /// Frame `k` was taken: the next one is due (stepped: the truths of frames up to it go).
    pub fn taken(&mut self) {
        if self.clock == Clock::Stepped {
            let k = self.k;
            for f in self.truths.values_mut() {
                f.retain(|frame, _| *frame > k);
            }
        }
        self.k += 1;
    }

    /// A message of the frame taken at `now`: out at once without latency (returned), else
    /// held until its time.
    pub fn publish(&mut self, now: Instant, m: T) -> Option<T> {
        if self.latency.is_zero() {
            Some(m)
        } else {
            self.delayed.push_back((now + self.latency, m));
            None
        }
    }

    /// The held messages whose time has come by `now`, in order.
    pub fn due(&mut self, now: Instant) -> Vec<T> {
        let mut out = Vec::new();
        while self.delayed.front().is_some_and(|(t, _)| *t <= now) {
            if let Some((_, m)) = self.delayed.pop_front() {
                out.push(m);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TS: f64 = 0.05;

    fn ids() -> Vec<RobotId> {
        vec![RobotId(1), RobotId(2)]
    }

    #[test]
    fn a_stepped_frame_waits_for_every_base_and_says_who_keeps_it_waiting_once() {
        let t0 = Instant::now();
        let mut s: Schedule<()> =
            Schedule::new(Clock::Stepped, TS, 2, ids(), Duration::ZERO, false);
        s.truth(RobotId(1), 0, [0.0, 0.0, 0.0]);
        s.truth(RobotId(2), 0, [1.0, 0.0, 0.0]);
        assert_eq!(s.next(t0, true), Next::Idle, "before the start signal");
        s.start();
        assert_eq!(
            s.next(t0, false),
            Next::Idle,
            "frame 0 waits for its listeners"
        );
        let Next::Take { k: 0, truths } = s.next(t0, true) else {
            panic!("frame 0");
        };
        assert_eq!(truths[1], (RobotId(2), Some([1.0, 0.0, 0.0])));
        s.taken();
        s.truth(RobotId(1), 1, [0.1, 0.0, 0.0]);
        let waiting = |tell| Next::Waiting {
            missing: vec![RobotId(2)],
            tell,
        };
        assert_eq!(s.next(t0, true), waiting(false));
        assert_eq!(s.next(t0 + TELL_AFTER, true), waiting(false));
        let late = t0 + TELL_AFTER + Duration::from_millis(1);
        assert_eq!(s.next(late, true), waiting(true), "told once");
        assert_eq!(s.next(late + TELL_AFTER, true), waiting(false));
        s.truth(RobotId(2), 1, [1.1, 0.0, 0.0]);
        assert!(matches!(s.next(late, true), Next::Take { k: 1, .. }));
        s.taken();
        assert!(s.done());
        assert_eq!(s.next(late, true), Next::Idle);
        // Stepped: the loop wakes at the idle period.
        assert_eq!(s.wake(late), late + IDLE);
    }

    #[test]
    fn real_time_frames_come_every_sample_from_the_first_with_the_newest_truth() {
        let t0 = Instant::now();
        let mut s: Schedule<u64> =
            Schedule::new(Clock::Realtime, TS, 3, ids(), Duration::ZERO, true);
        s.truth(RobotId(1), 5, [0.0, 0.0, 0.0]);
        s.truth(RobotId(1), 6, [0.5, 0.0, 0.0]);
        let Next::Take { k: 0, truths } = s.next(t0, true) else {
            panic!("frame 0 at once");
        };
        assert_eq!(
            truths,
            [(RobotId(1), Some([0.5, 0.0, 0.0])), (RobotId(2), None)]
        );
        s.taken();
        let ts = Duration::from_secs_f64(TS);
        assert_eq!(s.wake(t0), t0 + ts, "frame 1 at t0 + Ts");
        assert_eq!(s.next(t0 + ts - Duration::from_micros(1), true), Next::Idle);
        assert!(matches!(s.next(t0 + ts, true), Next::Take { k: 1, .. }));
        s.taken();
        // Late by two samples: frame 2 is taken at once (no catching up by skipping).
        assert!(matches!(s.next(t0 + 4 * ts, true), Next::Take { k: 2, .. }));
        s.taken();
        assert!(s.done());
        assert_eq!(s.wake(t0 + 4 * ts), t0 + 4 * ts + IDLE);
    }

    #[test]
    fn latency_holds_what_is_published_until_its_time_in_order() {
        let t0 = Instant::now();
        let lat = Duration::from_millis(30);
        let mut s: Schedule<u64> = Schedule::new(Clock::Realtime, TS, 10, ids(), lat, true);
        assert_eq!(s.publish(t0, 1), None);
        assert_eq!(s.publish(t0 + Duration::from_millis(10), 2), None);
        assert_eq!(s.wake(t0), t0, "frame 0 is due now");
        let _ = s.next(t0, true);
        s.taken();
        assert_eq!(
            s.wake(t0),
            t0 + lat,
            "the first held message before frame 1"
        );
        assert!(s.due(t0 + lat - Duration::from_millis(1)).is_empty());
        assert_eq!(s.due(t0 + lat), [1]);
        assert_eq!(s.due(t0 + Duration::from_millis(100)), [2]);
        let mut none: Schedule<u64> =
            Schedule::new(Clock::Realtime, TS, 1, ids(), Duration::ZERO, true);
        assert_eq!(none.publish(t0, 7), Some(7), "no latency: out at once");
    }
}
