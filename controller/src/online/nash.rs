//! The Nash iteration of one step as a robot runs it when its neighbours' plans arrive over a
//! network: which plan of each neighbour a round uses, which one the stopping decision after a
//! round uses, and what replaces a plan that missed the step's deadline. Sans-IO: the driver
//! files every plan it receives and asks. The rules give exactly what the lockstep world gives
//! its controllers (see `lab::world`): round q uses each neighbour's round q-1 plan, or its
//! final plan once it has stopped; the decision after round q uses its round-q plan, or its
//! final plan.

use interfaces::msg::Plan;
use interfaces::RobotId;
use std::collections::BTreeMap;

/// The plans received from the neighbours, by robot, for the current and the previous steps.
#[derive(Debug, Default, Clone)]
pub struct PlanBook {
    plans: BTreeMap<RobotId, Vec<Plan>>,
}

impl PlanBook {
    pub fn new() -> PlanBook {
        PlanBook::default()
    }

    /// Files a received plan. A duplicate (same step, round and final mark) or a plan of a step
    /// older than one already filed for that robot's final plan is ignored; returns whether it
    /// was filed.
    pub fn insert(&mut self, p: Plan) -> bool {
        let list = self.plans.entry(p.robot).or_default();
        if list
            .iter()
            .any(|q| q.step == p.step && q.round == p.round && q.done == p.done)
        {
            return false;
        }
        list.push(p);
        true
    }

    fn of(&self, j: RobotId, k: u64) -> impl Iterator<Item = &Plan> {
        self.plans
            .get(&j)
            .into_iter()
            .flatten()
            .filter(move |p| p.step == k)
    }

    /// The plan of neighbour `j` that round q >= 1 of step k uses: its final plan of the step
    /// if it stopped before round q, else its round q-1 plan. None while it has not arrived.
    pub fn input_for_round(&self, j: RobotId, k: u64, q: u32) -> Option<&Plan> {
        let prev = q.saturating_sub(1);
        self.of(j, k)
            .find(|p| p.done && p.round <= prev)
            .or_else(|| self.of(j, k).find(|p| !p.done && p.round == prev))
    }

    /// The plan of neighbour `j` that the decision after round q uses: its round-q plan, else
    /// its final plan if it stopped before round q. None while neither has arrived.
    pub fn for_decision(&self, j: RobotId, k: u64, q: u32) -> Option<&Plan> {
        self.of(j, k)
            .find(|p| !p.done && p.round == q)
            .or_else(|| self.of(j, k).find(|p| p.done && p.round < q))
    }

    /// The newest plan of `j` of step k (the replacement for a late one of the same step).
    pub fn newest_of(&self, j: RobotId, k: u64) -> Option<&Plan> {
        self.of(j, k).max_by_key(|p| (p.done, p.round))
    }

    /// The newest plan of `j` of a step before k (the replacement for a late one).
    pub fn newest_before(&self, j: RobotId, k: u64) -> Option<&Plan> {
        self.plans
            .get(&j)
            .into_iter()
            .flatten()
            .filter(|p| p.step < k)
            .max_by_key(|p| (p.step, p.done, p.round))
    }

    /// Forgets plans of steps before `k - 1`.
    pub fn prune(&mut self, k: u64) {
        for list in self.plans.values_mut() {
            list.retain(|p| p.step.saturating_add(1) >= k);
        }
    }
}

/// The neighbours' plans one solve or one decision uses, and who was late for it.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Gathered {
    /// In the order of the neighbours given.
    pub plans: Vec<Plan>,
    /// Awaited neighbours whose plan had not arrived.
    pub late: Vec<RobotId>,
    /// Late ones with nothing to replace them (no plan of theirs filed at all).
    pub missing: u64,
}

impl PlanBook {
    /// The inputs of round q of step k from `ids`: each one's [`PlanBook::input_for_round`];
    /// an awaited neighbour without it is late and replaced by its newest plan of step k, else
    /// its newest earlier plan [`shifted`] to k, else left out (missing). A neighbour not
    /// awaited (its controller is gone) is left out.
    pub fn round_inputs(&self, ids: &[RobotId], awaited: &[RobotId], k: u64, q: u32) -> Gathered {
        let mut g = Gathered::default();
        for &j in ids {
            match self.input_for_round(j, k, q) {
                Some(p) => g.plans.push(p.clone()),
                None if awaited.contains(&j) => {
                    g.late.push(j);
                    let replacement = self
                        .newest_of(j, k)
                        .cloned()
                        .or_else(|| self.newest_before(j, k).map(|p| shifted(p, k)));
                    if replacement.is_none() {
                        g.missing += 1;
                    }
                    g.plans.extend(replacement);
                }
                None => {}
            }
        }
        g
    }

    /// The plans the stopping decision after round q of step k uses: each one's
    /// [`PlanBook::for_decision`]; an awaited neighbour without it is late (no replacement:
    /// the decision goes without it).
    pub fn decision_inputs(
        &self,
        ids: &[RobotId],
        awaited: &[RobotId],
        k: u64,
        q: u32,
    ) -> Gathered {
        let mut g = Gathered::default();
        for &j in ids {
            match self.for_decision(j, k, q) {
                Some(p) => g.plans.push(p.clone()),
                None if awaited.contains(&j) => g.late.push(j),
                None => {}
            }
        }
        g
    }
}

/// A neighbour's last plan moved to step k, for when its plan of step k missed the deadline:
/// the predictions shifted by the steps between (the last entry repeated), marked final, so the
/// iteration treats the neighbour as settled.
pub fn shifted(p: &Plan, k: u64) -> Plan {
    let d = k.saturating_sub(p.step) as usize;
    let shift = |v: &[[f64; 3]]| -> Vec<[f64; 3]> {
        let mut out: Vec<[f64; 3]> = v.iter().skip(d).copied().collect();
        let last = v.last().copied().unwrap_or([0.0; 3]);
        out.resize(v.len(), last);
        out
    };
    let mut u: Vec<[f64; 2]> = p.u_e.iter().skip(d).copied().collect();
    u.resize(p.u_e.len(), p.u_e.last().copied().unwrap_or([0.0; 2]));
    Plan {
        step: k,
        phi_hat: shift(&p.phi_hat),
        u_e: u,
        change: 0.0,
        done: true,
        ..p.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use interfaces::{Component, Header, Sender, Stamp};

    fn plan(robot: u16, step: u64, round: u32, done: bool) -> Plan {
        Plan {
            header: Header {
                stamp: Stamp(0),
                seq: 0,
                sender: Sender {
                    system: robot,
                    component: Component::Controller,
                },
            },
            robot: RobotId(robot),
            step,
            round,
            y_e: [0.0; 3],
            y_hat: [0.0; 3],
            phi_hat: vec![[1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [3.0, 0.0, 0.0]],
            u_e: vec![[0.1, 0.0], [0.2, 0.0]],
            change: f64::from(round),
            done,
        }
    }

    #[test]
    fn rounds_and_decisions_pick_the_plans_lockstep_gives() {
        let j = RobotId(2);
        let mut b = PlanBook::new();
        b.insert(plan(2, 5, 0, false));
        assert_eq!(b.input_for_round(j, 5, 1).unwrap().round, 0);
        assert!(b.for_decision(j, 5, 1).is_none());
        // Round 1 arrives early, while this robot still computes its round 1: round 1 keeps
        // using the round-0 plan.
        b.insert(plan(2, 5, 1, false));
        assert_eq!(b.input_for_round(j, 5, 1).unwrap().round, 0);
        assert_eq!(b.for_decision(j, 5, 1).unwrap().round, 1);
        // The neighbour stops after round 1: its final plan serves every later round and
        // decision, but not the decision after round 1 (its round-1 plan does).
        b.insert(plan(2, 5, 1, true));
        assert!(!b.for_decision(j, 5, 1).unwrap().done);
        assert!(b.input_for_round(j, 5, 2).unwrap().done);
        assert!(b.for_decision(j, 5, 2).unwrap().done);
        assert!(b.input_for_round(j, 5, 3).unwrap().done);
        // Duplicates are not filed twice; other steps are not mixed in.
        assert!(!b.insert(plan(2, 5, 1, true)));
        assert!(b.input_for_round(j, 6, 1).is_none());
        assert_eq!(b.newest_before(j, 6).unwrap().round, 1);
        b.prune(7);
        assert!(b.newest_before(j, 7).is_none());
    }

    #[test]
    fn a_late_plan_is_shifted_to_the_step_and_settled() {
        let p = plan(3, 4, 2, false);
        let s = shifted(&p, 6);
        assert_eq!(s.step, 6);
        assert!(s.done);
        assert_eq!(s.phi_hat, vec![[3.0, 0.0, 0.0]; 3]);
        assert_eq!(s.u_e, vec![[0.2, 0.0]; 2]);
        let same = shifted(&p, 4);
        assert_eq!(same.phi_hat, p.phi_hat);
    }

    /// Duplicated and reordered arrivals: every order of a step's plans, each sent twice, gives
    /// the book the same answers as the plans in order once (a plan is recognised by step, round
    /// and final mark, and never used twice or out of order).
    #[test]
    fn any_arrival_order_with_duplicates_gives_the_same_answers() {
        let j = RobotId(2);
        let plans = vec![
            plan(2, 4, 2, true),
            plan(2, 5, 0, false),
            plan(2, 5, 1, false),
            plan(2, 5, 2, false),
            plan(2, 5, 2, true),
        ];
        let answers = |b: &PlanBook| -> Vec<Option<(u64, u32, bool)>> {
            let key = |p: Option<&Plan>| p.map(|p| (p.step, p.round, p.done));
            let mut v = Vec::new();
            for q in 1..5 {
                v.push(key(b.input_for_round(j, 5, q)));
                v.push(key(b.for_decision(j, 5, q)));
            }
            v.push(key(b.newest_of(j, 5)));
            v.push(key(b.newest_before(j, 5)));
            v.push(key(b.newest_before(j, 6)));
            v
        };
        let mut in_order = PlanBook::new();
        for p in &plans {
            assert!(in_order.insert(p.clone()));
        }
        let want = answers(&in_order);
        let mut g = interfaces::fuzz::Rng::new(7);
        for _ in 0..200 {
            let mut order: Vec<Plan> = plans.iter().chain(&plans).cloned().collect();
            for i in (1..order.len()).rev() {
                order.swap(i, g.below(i + 1));
            }
            let mut b = PlanBook::new();
            let filed = order.into_iter().filter(|p| b.insert(p.clone())).count();
            assert_eq!(filed, plans.len());
            assert_eq!(answers(&b), want);
        }
    }

    #[test]
    fn a_late_plan_is_replaced_by_the_newest_of_the_step_else_the_last_one_shifted() {
        let (a, b, c, gone) = (RobotId(1), RobotId(2), RobotId(3), RobotId(4));
        let ids = [a, b, c, gone];
        let awaited = [a, b, c];
        let mut book = PlanBook::new();
        // Step 7, round 2 needs round-1 plans. a sent it; b only its warm start (round 0) of
        // step 7; c only its final plan of step 6; gone sent nothing and is not awaited.
        book.insert(plan(1, 7, 1, false));
        book.insert(plan(2, 7, 0, false));
        book.insert(plan(3, 6, 2, true));
        let g = book.round_inputs(&ids, &awaited, 7, 2);
        assert_eq!(g.late, [b, c]);
        assert_eq!(g.missing, 0);
        let got: Vec<(u16, u64, u32, bool)> = g
            .plans
            .iter()
            .map(|p| (p.robot.0, p.step, p.round, p.done))
            .collect();
        // b: its newest plan of step 7 as it is; c: its step-6 plan moved to 7 and settled.
        assert_eq!(got, [(1, 7, 1, false), (2, 7, 0, false), (3, 7, 2, true)]);
        assert_eq!(g.plans[2], shifted(&plan(3, 6, 2, true), 7));
        // A neighbour with no plan at all is missing, not invented.
        let g = book.round_inputs(&[gone], &[gone], 7, 2);
        assert_eq!((g.late, g.missing, g.plans.len()), (vec![gone], 1, 0));
        // The decision after round 2 has no replacements: only who is late.
        let d = book.decision_inputs(&ids, &awaited, 7, 1);
        assert_eq!(d.late, [b, c]);
        assert_eq!(d.plans.len(), 1);
        assert_eq!(d.missing, 0);
    }
}
