//! The fault injector of a scenario's `[faults]` table, sans-IO. Every decision is a pure
//! function of the seed and of the message's identity (stream, link, step, round), not of the
//! order in which messages are seen: the lockstep world and the live drivers that apply it make
//! the same decision for the same message (lost, duplicated, its delay), and a run repeats
//! exactly. What follows differs by clock: lockstep counts a delay in whole steps (rounded up,
//! [`Injector::delay_steps`]), real time waits it out.

use crate::config::{FaultStream, Faults, Scenario};
use crate::ids::RobotId;
use crate::msg::FaultKind;

/// Why the live stack refuses a `[faults]` table with the stepped clock.
pub const STEPPED_REFUSAL: &str = "a [faults] table needs the real-time clock in the live stack: with the stepped clock every step waits for every message, so each lost one would hold the fleet for the stepped timeout (30 s by default) and the run would depend on it; the lockstep world (`fleet experiment`, `fleet sweep-faults`) runs the same table, deterministically";

/// Who a message goes from and to, and which message of the step it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MessageId {
    pub stream: FaultStream,
    /// The sending robot (the receiving robot for `pose` and `cmd`).
    pub from: RobotId,
    /// The receiving robot.
    pub to: RobotId,
    /// The step (camera frame) the message belongs to.
    pub step: u64,
    /// Which message of the step on this link: `2 round + done` for plans, 0 otherwise.
    pub tag: u64,
}

impl MessageId {
    /// A plan of robot `from` for robot `to`.
    pub fn plan(from: RobotId, to: RobotId, step: u64, round: u32, done: bool) -> MessageId {
        MessageId {
            stream: FaultStream::Plan,
            from,
            to,
            step,
            tag: 2 * u64::from(round) + u64::from(done),
        }
    }

    /// The pose of robot `robot` of camera frame `step`.
    pub fn pose(robot: RobotId, step: u64) -> MessageId {
        MessageId {
            stream: FaultStream::Pose,
            from: robot,
            to: robot,
            step,
            tag: 0,
        }
    }

    /// The command of robot `robot` of step `step`.
    pub fn cmd(robot: RobotId, step: u64) -> MessageId {
        MessageId {
            stream: FaultStream::Cmd,
            from: robot,
            to: robot,
            step,
            tag: 0,
        }
    }
}

/// What happens to one message.
#[derive(Debug, Clone, PartialEq)]
pub struct Delivery {
    /// The delay (s) of each copy that arrives: empty when the message is lost, one more entry
    /// for each rule that duplicates it.
    pub copies: Vec<f64>,
    /// Why it was lost: by a link rule or by a partition.
    pub lost: Option<FaultKind>,
    pub delayed: bool,
    pub duplicated: bool,
    pub reordered: bool,
}

impl Delivery {
    fn clean() -> Delivery {
        Delivery {
            copies: vec![0.0],
            lost: None,
            delayed: false,
            duplicated: false,
            reordered: false,
        }
    }

    /// Whether anything was done to the message.
    pub fn faulted(&self) -> bool {
        self.lost.is_some() || self.delayed || self.duplicated || self.reordered
    }

    /// The kinds of what was done, for events.
    pub fn kinds(&self) -> Vec<FaultKind> {
        let mut v = Vec::new();
        v.extend(self.lost);
        if self.delayed {
            v.push(FaultKind::Delayed);
        }
        if self.duplicated {
            v.push(FaultKind::Duplicated);
        }
        if self.reordered {
            v.push(FaultKind::Reordered);
        }
        v
    }
}

/// A scheduled fault that starts or ends at a step.
#[derive(Debug, Clone, PartialEq)]
pub struct Scheduled {
    /// The step it starts or ends at.
    pub step: u64,
    pub robot: RobotId,
    pub kind: FaultKind,
    pub detail: String,
}

/// The injector of one run.
#[derive(Debug, Clone, PartialEq)]
pub struct Injector {
    faults: Faults,
    seed: u64,
    ts: f64,
}

use crate::rng::mix;

impl Injector {
    /// The injector of a scenario (its `[faults]` table, seeded by `faults.seed` or the
    /// scenario's seed).
    pub fn of(s: &Scenario) -> Injector {
        Injector {
            seed: s.faults.seed.unwrap_or(s.seed),
            faults: s.faults.clone(),
            ts: s.sampling_period.get(),
        }
    }

    pub fn faults(&self) -> &Faults {
        &self.faults
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Whether the table injects nothing.
    pub fn is_empty(&self) -> bool {
        self.faults.is_empty()
    }

    /// A uniform number in [0, 1) for one decision about one message.
    fn uniform(&self, m: &MessageId, rule: usize, purpose: u64) -> f64 {
        let mut h = mix(self.seed ^ 0x6661_756c_7473);
        for x in [
            m.stream as u64,
            u64::from(m.from.0),
            u64::from(m.to.0),
            m.step,
            m.tag,
            rule as u64,
            purpose,
        ] {
            h = mix(h ^ x);
        }
        (h >> 11) as f64 / (1u64 << 53) as f64
    }

    /// What happens to message `m`: partitions first (plans only), then every link rule that
    /// matches it, each deciding on its own.
    pub fn deliver(&self, m: &MessageId) -> Delivery {
        let mut d = Delivery::clean();
        if m.stream == FaultStream::Plan && self.partitioned(m.from, m.to, m.step) {
            d.copies.clear();
            d.lost = Some(FaultKind::Partitioned);
            return d;
        }
        let mut delay = 0.0;
        let mut copies = 1;
        for (n, rule) in self.faults.links.iter().enumerate() {
            if rule.stream != m.stream
                || !rule.active_at(m.step)
                || rule.from.is_some_and(|f| f != m.from)
                || rule.to.is_some_and(|t| t != m.to)
            {
                continue;
            }
            if self.uniform(m, n, 0) < rule.loss.get() {
                d.copies.clear();
                d.lost = Some(FaultKind::Lost);
                return d;
            }
            let extra = rule.delay.get() + rule.jitter.get() * self.uniform(m, n, 1);
            if extra > 0.0 {
                delay += extra;
                d.delayed = true;
            }
            if self.uniform(m, n, 2) < rule.reorder.get() {
                delay += self.ts;
                d.reordered = true;
            }
            if self.uniform(m, n, 3) < rule.duplicate.get() {
                copies += 1;
                d.duplicated = true;
            }
        }
        d.copies = vec![delay; copies];
        d
    }

    /// Whether a partition separates robots a and b at step k.
    pub fn partitioned(&self, a: RobotId, b: RobotId, k: u64) -> bool {
        self.faults.partitions.iter().any(|p| p.separates(a, b, k))
    }

    /// Whether the camera misses robot `r` at frame k.
    pub fn camera_dropout(&self, r: RobotId, k: u64) -> bool {
        self.faults
            .camera_dropouts
            .iter()
            .any(|w| w.robot == r && w.active_at(k))
    }

    /// Whether robot `r`'s controller is down at step k.
    pub fn controller_down(&self, r: RobotId, k: u64) -> bool {
        self.faults
            .crashes
            .iter()
            .any(|c| c.robot == r && c.down_at(k))
    }

    /// Whether robot `r`'s controller comes back (a fresh start) at step k.
    pub fn restarts_at(&self, r: RobotId, k: u64) -> bool {
        self.faults
            .crashes
            .iter()
            .any(|c| c.robot == r && c.restart_step() == Some(k))
    }

    /// Whether robot `r`'s bridge has lost its base link at step k.
    pub fn base_link_down(&self, r: RobotId, k: u64) -> bool {
        self.faults
            .base_links
            .iter()
            .any(|w| w.robot == r && w.active_at(k))
    }

    /// A delay in whole steps, for the lockstep world: any delay that is not a multiple of Ts
    /// is rounded up (the rounds of a lockstep step take no time, so a message that is late at
    /// all misses the step it was sent in).
    pub fn delay_steps(&self, delay: f64) -> u64 {
        if delay <= 0.0 {
            0
        } else {
            ((delay / self.ts) - 1e-9).ceil().max(1.0) as u64
        }
    }

    /// The scheduled faults that start or end at step k (for events).
    pub fn scheduled_at(&self, k: u64) -> Vec<Scheduled> {
        self.scheduled_in(k, k)
    }

    /// The scheduled faults that start or end at a step of lo..=hi, in the order of the table
    /// (a live driver that skipped frames still announces what happened between).
    pub fn scheduled_in(&self, lo: u64, hi: u64) -> Vec<Scheduled> {
        let f = &self.faults;
        let mut v = Vec::new();
        // Files a fault of `robot` at `step` if the step is in the range.
        let mut mark = |step: u64, robot: RobotId, kind: FaultKind, detail: &dyn Fn() -> String| {
            if (lo..=hi).contains(&step) {
                v.push(Scheduled {
                    step,
                    robot,
                    kind,
                    detail: detail(),
                });
            }
        };
        for p in &f.partitions {
            let ids: Vec<String> = p.robots.iter().map(|r| r.to_string()).collect();
            let who = ids.join(", ");
            let end = p.from_step.saturating_add(p.steps);
            for &r in &p.robots {
                mark(p.from_step, r, FaultKind::PartitionStart, &|| {
                    format!(
                        "robot(s) {who} cut off from the others for {} steps",
                        p.steps
                    )
                });
                mark(end, r, FaultKind::PartitionEnd, &|| {
                    format!("partition of robot(s) {who} healed")
                });
            }
        }
        for w in &f.camera_dropouts {
            mark(w.from_step, w.robot, FaultKind::CameraDropoutStart, &|| {
                format!("camera misses robot {} for {} frames", w.robot, w.steps)
            });
            mark(
                w.from_step.saturating_add(w.steps),
                w.robot,
                FaultKind::CameraDropoutEnd,
                &|| format!("camera sees robot {} again", w.robot),
            );
        }
        for c in &f.crashes {
            mark(c.at_step, c.robot, FaultKind::Crash, &|| {
                let then = match c.restart_after {
                    Some(r) => format!("restarts after {r} steps"),
                    None => "stays down".into(),
                };
                format!("robot {}'s controller crashes ({then})", c.robot)
            });
            if let Some(r) = c.restart_step() {
                mark(r, c.robot, FaultKind::Restart, &|| {
                    format!(
                        "robot {}'s controller restarts: estimator from the scenario, \
                         neighbours' current plans",
                        c.robot
                    )
                });
            }
        }
        for w in &f.base_links {
            mark(w.from_step, w.robot, FaultKind::BaseLinkDown, &|| {
                format!(
                    "robot {}'s bridge loses its base link for {} steps",
                    w.robot, w.steps
                )
            });
            mark(
                w.from_step.saturating_add(w.steps),
                w.robot,
                FaultKind::BaseLinkUp,
                &|| format!("robot {}'s base link is back", w.robot),
            );
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Crash, LinkFault, Partition, Window};
    use crate::expr::Num;

    fn scenario(faults: Faults) -> Scenario {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenarios/paper.toml"
        ))
        .unwrap();
        let mut s = Scenario::from_toml_str(&text, "paper.toml").unwrap();
        s.faults = faults;
        s
    }

    #[test]
    fn loss_rate_matches_and_decisions_do_not_depend_on_order() {
        let mut l = LinkFault::new(FaultStream::Plan);
        l.loss = Num(0.2);
        let inj = Injector::of(&scenario(Faults {
            links: vec![l],
            ..Faults::default()
        }));
        let ids: Vec<MessageId> = (0..20_000u64)
            .map(|k| MessageId::plan(RobotId(1), RobotId(2), k, (k % 5) as u32, false))
            .collect();
        let lost: Vec<bool> = ids.iter().map(|m| inj.deliver(m).lost.is_some()).collect();
        let rate = lost.iter().filter(|x| **x).count() as f64 / ids.len() as f64;
        // Binomial(20 000, 0.2): standard deviation 0.0028; 5 sigma.
        assert!((rate - 0.2).abs() < 0.015, "{rate}");
        // Asked again in reverse order: the same answers.
        let again: Vec<bool> = ids
            .iter()
            .rev()
            .map(|m| inj.deliver(m).lost.is_some())
            .collect();
        assert!(lost.iter().eq(again.iter().rev()));
        // Another seed decides otherwise.
        let mut s = scenario(inj.faults().clone());
        s.faults.seed = Some(99);
        let other = Injector::of(&s);
        let differ = ids
            .iter()
            .zip(&lost)
            .filter(|(m, l)| other.deliver(m).lost.is_some() != **l)
            .count();
        assert!(differ > 1000, "{differ}");
    }

    #[test]
    fn rules_match_their_link_stream_and_window() {
        let mut l = LinkFault::new(FaultStream::Plan);
        l.from = Some(RobotId(2));
        l.to = Some(RobotId(3));
        l.delay = Num(0.05);
        l.from_step = 10;
        l.steps = Some(5);
        let inj = Injector::of(&scenario(Faults {
            links: vec![l],
            ..Faults::default()
        }));
        let d =
            |from, to, k| inj.deliver(&MessageId::plan(RobotId(from), RobotId(to), k, 1, false));
        assert_eq!(d(2, 3, 10).copies, vec![0.05]);
        assert_eq!(d(2, 3, 14).copies, vec![0.05]);
        assert!(!d(2, 3, 15).faulted());
        assert!(!d(2, 3, 9).faulted());
        assert!(!d(3, 2, 12).faulted());
        assert!(!inj.deliver(&MessageId::pose(RobotId(3), 12)).faulted());
        assert_eq!(inj.delay_steps(0.05), 1);
        assert_eq!(inj.delay_steps(0.02), 1);
        assert_eq!(inj.delay_steps(0.1), 2);
        assert_eq!(inj.delay_steps(0.0), 0);
    }

    #[test]
    fn duplicates_reorders_and_jitter() {
        let mut l = LinkFault::new(FaultStream::Cmd);
        l.duplicate = Num(1.0);
        l.reorder = Num(1.0);
        l.jitter = Num(0.01);
        let inj = Injector::of(&scenario(Faults {
            links: vec![l],
            ..Faults::default()
        }));
        for k in 0..100 {
            let d = inj.deliver(&MessageId::cmd(RobotId(1), k));
            assert_eq!(d.copies.len(), 2);
            assert!(d.duplicated && d.reordered && d.delayed);
            assert!(d.copies[0] >= 0.05 && d.copies[0] <= 0.06);
        }
    }

    #[test]
    fn scheduled_faults() {
        let inj = Injector::of(&scenario(Faults {
            partitions: vec![Partition {
                robots: vec![RobotId(4)],
                from_step: 100,
                steps: 40,
            }],
            camera_dropouts: vec![Window {
                robot: RobotId(2),
                from_step: 5,
                steps: 3,
            }],
            crashes: vec![Crash {
                robot: RobotId(3),
                at_step: 50,
                restart_after: Some(20),
            }],
            base_links: vec![Window {
                robot: RobotId(1),
                from_step: 7,
                steps: 1,
            }],
            ..Faults::default()
        }));
        let plan = |a, b, k| inj.deliver(&MessageId::plan(RobotId(a), RobotId(b), k, 0, false));
        assert_eq!(plan(3, 4, 100).lost, Some(FaultKind::Partitioned));
        assert_eq!(plan(4, 3, 139).lost, Some(FaultKind::Partitioned));
        assert!(!plan(4, 3, 140).faulted());
        assert!(!plan(2, 3, 120).faulted());
        assert!(inj.camera_dropout(RobotId(2), 7) && !inj.camera_dropout(RobotId(2), 8));
        assert!(inj.controller_down(RobotId(3), 50) && inj.controller_down(RobotId(3), 69));
        assert!(!inj.controller_down(RobotId(3), 70) && inj.restarts_at(RobotId(3), 70));
        assert!(inj.base_link_down(RobotId(1), 7) && !inj.base_link_down(RobotId(1), 8));
        let kinds = |k| -> Vec<FaultKind> { inj.scheduled_at(k).iter().map(|s| s.kind).collect() };
        assert_eq!(kinds(100), vec![FaultKind::PartitionStart]);
        assert_eq!(kinds(140), vec![FaultKind::PartitionEnd]);
        assert_eq!(kinds(50), vec![FaultKind::Crash]);
        assert_eq!(kinds(70), vec![FaultKind::Restart]);
        assert_eq!(kinds(7), vec![FaultKind::BaseLinkDown]);
        assert_eq!(
            kinds(8),
            vec![FaultKind::CameraDropoutEnd, FaultKind::BaseLinkUp]
        );
    }

    #[test]
    fn the_table_is_validated_with_errors_that_name_the_field() {
        let base = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenarios/paper.toml"
        ))
        .unwrap();
        let text = format!(
            "{base}\n[faults]\nseed = 3\n\
             [[faults.links]]\nstream = \"plan\"\nloss = 1.5\ndelay = -0.1\nfrom = 9\n\
             [[faults.links]]\nstream = \"pose\"\nfrom = 1\nsteps = 0\n\
             [[faults.partitions]]\nrobots = [1, 2, 3, 4]\nfrom_step = 0\nsteps = 0\n\
             [[faults.crashes]]\nrobot = 2\nat_step = 10\nrestart_after = 0\n\
             [[faults.crashes]]\nrobot = 2\nat_step = 12\n\
             [[faults.crashes]]\nrobot = 2\nat_step = 20\n\
             [[faults.base_links]]\nrobot = 7\nfrom_step = 1\nsteps = 1\n"
        );
        let e = Scenario::from_toml_str(&text, "faulty.toml").unwrap_err();
        let fields = e.fields();
        for f in [
            "faults.links[0].loss",
            "faults.links[0].delay",
            "faults.links[0].from",
            "faults.links[1].from",
            "faults.links[1].steps",
            "faults.partitions[0].robots",
            "faults.partitions[0].steps",
            "faults.crashes[0].restart_after",
            "faults.crashes[2].at_step",
            "faults.base_links[0].robot",
        ] {
            assert!(fields.contains(&f), "{f} not in {fields:?}");
        }
        assert!(e.to_string().contains("faulty.toml"));
        // An unknown key is refused by name too.
        let e = Scenario::from_toml_str(&format!("{base}\n[faults]\nlos = 0.1\n"), "x.toml")
            .unwrap_err();
        assert!(e.to_string().contains("los"), "{e}");
        // A valid table parses, and the design's digest ignores it.
        let ok = format!(
            "{base}\n[faults]\n[[faults.links]]\nstream = \"plan\"\nloss = 0.2\ndelay = \"1/20\"\n"
        );
        let s = Scenario::from_toml_str(&ok, "ok.toml").unwrap();
        assert_eq!(s.faults.links[0].delay.get(), 0.05);
        let plain = Scenario::from_toml_str(&base, "paper.toml").unwrap();
        assert_eq!(s.digest(), plain.digest());
    }
}
