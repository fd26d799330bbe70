//! Faults on purpose in the lockstep world: the same seed gives the same run, the formation
//! survives plan loss, a partition and a controller crash, and every injected fault is an event.

use controller::certified::Certified;
use controller::online::node::RobotController;
use interfaces::codec;
use interfaces::config::{
    Crash, FaultStream, Faults, LinkFault, Method, Partition, Scenario, Window,
};
use interfaces::expr::Num;
use interfaces::keys::Stream;
use interfaces::msg::{FaultEvent, FaultKind};
use interfaces::RobotId;
use lab::metrics;
use lab::world::{run_method, run_method_with, Series, Watch};
use std::sync::OnceLock;

fn design() -> &'static (Scenario, Certified) {
    static D: OnceLock<(Scenario, Certified)> = OnceLock::new();
    D.get_or_init(|| {
        let s = Scenario::from_file(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenarios/paper.toml"
        ))
        .unwrap();
        let d = design::run(&s).unwrap().certified(&s);
        (s, d)
    })
}

fn with(faults: Faults) -> Scenario {
    let mut s = design().0.clone();
    s.faults = faults;
    assert!(s.validate().is_empty(), "{:?}", s.validate());
    s
}

fn plan_rule(loss: f64, delay: f64) -> LinkFault {
    LinkFault {
        loss: Num(loss),
        delay: Num(delay),
        ..LinkFault::new(FaultStream::Plan)
    }
}

fn run(s: &Scenario, steps: u64) -> Series {
    run_method(s, &design().1, Method::Adrfc, steps, |_, _| {}).unwrap()
}

fn bits(r: &Series) -> Vec<u64> {
    let mut v: Vec<u64> = r.e_f.iter().map(|x| x.to_bits()).collect();
    for rb in &r.robots {
        v.extend(
            rb.x.iter()
                .chain(&rb.theta)
                .chain(&rb.f_hat)
                .map(|x| x.to_bits()),
        );
        v.extend(rb.late_plans.iter().map(|&x| u64::from(x)));
    }
    v
}

#[test]
fn the_same_seed_gives_the_same_faulted_run_and_another_seed_another() {
    let mut l = plan_rule(0.2, 0.0);
    l.jitter = Num(0.1);
    l.duplicate = Num(0.1);
    l.reorder = Num(0.1);
    let mut s = with(Faults {
        seed: Some(5),
        links: vec![l],
        ..Faults::default()
    });
    let a = run(&s, 200);
    let b = run(&s, 200);
    assert_eq!(bits(&a), bits(&b));
    let late: u32 = a.robots.iter().flat_map(|r| r.late_plans.iter()).sum();
    assert!(late > 50, "the faults did something: {late} late plans");
    s.faults.seed = Some(6);
    assert_ne!(bits(&a), bits(&run(&s, 200)));
}

#[test]
fn twenty_percent_plan_loss_still_converges() {
    let s = with(Faults {
        links: vec![plan_rule(0.2, 0.0)],
        ..Faults::default()
    });
    let r = run(&s, u64::from(s.steps));
    let late: u32 = r.robots.iter().flat_map(|r| r.late_plans.iter()).sum();
    assert!(late > 200, "{late} late plans");
    let m = metrics::compute(&r, metrics::Rule::of(&s));
    let c = m.convergence_step.expect("converges");
    assert!(c < 400, "{m:?}");
}

#[test]
fn a_partition_of_robot_4_cuts_its_plans_and_the_iteration_resumes_after_it() {
    let (from, len) = (200u64, 40u64);
    let s = with(Faults {
        partitions: vec![Partition {
            robots: vec![RobotId(4)],
            from_step: from,
            steps: len,
        }],
        ..Faults::default()
    });
    let r = run(&s, u64::from(s.steps));
    let late = |id: u16, k: u64| r.robots[usize::from(id) - 1].late_plans[k as usize];
    for k in from..from + len {
        // Robot 4's only neighbour is robot 3 (line 1-2-3-4): each misses the other.
        assert_eq!((late(3, k), late(4, k)), (1, 1), "step {k}");
        assert_eq!((late(1, k), late(2, k)), (0, 0), "step {k}");
    }
    for k in (from + len)..u64::from(s.steps) {
        assert!((1..=4).all(|id| late(id, k) == 0), "late plan at step {k}");
    }
    // The iteration resumes: more than one round again on some step after the heal.
    let rounds = &r.robots[3].nash_rounds[(from + len) as usize..];
    assert!(rounds.iter().any(|&q| q > 1));
    let m = metrics::compute(&r, metrics::Rule::of(&s));
    assert!(m.convergence_step.is_some(), "{m:?}");
}

#[test]
fn a_crashed_controller_restarts_fresh_and_rejoins_without_the_others_restarting() {
    let (at, after) = (250u64, 20u64);
    let s = with(Faults {
        crashes: vec![Crash {
            robot: RobotId(3),
            at_step: at,
            restart_after: Some(after),
        }],
        ..Faults::default()
    });
    let clean = run(&design().0, u64::from(s.steps));
    let r = run(&s, u64::from(s.steps));
    let r3 = &r.robots[2];
    for k in at..at + after {
        let k = k as usize;
        assert!(!r3.stepped[k]);
        // Its neighbours do not wait for it (its liveliness is gone): no late plans.
        assert_eq!(r.robots[1].late_plans[k], 0);
        assert_eq!(r.robots[3].late_plans[k], 0);
    }
    // The bridge holds the last command for its validity, then stops the base.
    assert!(r3.v[(at + 2) as usize..(at + after) as usize]
        .iter()
        .all(|&v| v == 0.0));
    // Back with the scenario's estimator start (the step reports the estimate it starts
    // from): f_hat = 0, where the run without the crash had learnt robot 3's disturbance.
    let k = (at + after) as usize;
    assert!(r3.stepped[k]);
    let fresh = RobotController::new(&s, &design().1, Method::Adrfc, 2).unwrap();
    assert_eq!(r3.f_hat[k], fresh.f_hat());
    assert!(clean.robots[2].f_hat[k].abs() > 0.1);
    let (again, clean_then) = (r3.f_hat[k + 40], clean.robots[2].f_hat[k + 40]);
    assert!(
        (again - clean_then).abs() < 0.03,
        "it learns it again: {again} against {clean_then}"
    );
    // The others never restarted: identical to the clean run before the crash, and they step
    // at every step, crash or not.
    assert_eq!(
        r.robots[0].x[..at as usize],
        clean.robots[0].x[..at as usize]
    );
    for id in [0, 1, 3] {
        assert!(
            r.robots[id].stepped.iter().all(|s| *s),
            "robot {} missed a step",
            id + 1
        );
    }
    let m = metrics::compute(&r, metrics::Rule::of(&s));
    assert!(m.convergence_step.is_some(), "{m:?}");
}

/// Collects the fault events of a run.
#[derive(Default)]
struct Events(Vec<FaultEvent>);

impl Watch for Events {
    fn wants_messages(&self) -> bool {
        true
    }
    fn message(&mut self, robot: RobotId, stream: Stream, payload: &[u8], time_ns: u64) {
        if stream == Stream::Fault {
            let e: FaultEvent = codec::decode(payload).unwrap();
            assert_eq!(e.robot, robot);
            assert_eq!(e.header.stamp.0, time_ns);
            self.0.push(e);
        }
    }
}

#[test]
fn every_injected_fault_is_an_event_at_its_step() {
    let mut loss = plan_rule(0.3, 0.0);
    loss.from = Some(RobotId(1));
    loss.to = Some(RobotId(2));
    loss.from_step = 10;
    loss.steps = Some(10);
    let s = with(Faults {
        links: vec![loss],
        camera_dropouts: vec![Window {
            robot: RobotId(2),
            from_step: 30,
            steps: 5,
        }],
        base_links: vec![Window {
            robot: RobotId(1),
            from_step: 40,
            steps: 3,
        }],
        ..Faults::default()
    });
    let mut ev = Events::default();
    let r = run_method_with(&s, &design().1, Method::Adrfc, 60, &mut ev).unwrap();
    let at = |kind: FaultKind| -> Vec<u64> {
        ev.0.iter()
            .filter(|e| e.kind == kind)
            .map(|e| e.step)
            .collect()
    };
    assert_eq!(at(FaultKind::CameraDropoutStart), vec![30]);
    assert_eq!(at(FaultKind::CameraDropoutEnd), vec![35]);
    assert_eq!(at(FaultKind::BaseLinkDown), vec![40]);
    assert_eq!(at(FaultKind::BaseLinkUp), vec![43]);
    let lost = at(FaultKind::Lost);
    assert!(!lost.is_empty() && lost.iter().all(|k| (10..20).contains(k)));
    assert!(ev
        .0
        .iter()
        .filter(|e| e.kind == FaultKind::Lost)
        .all(|e| e.robot == RobotId(2) && e.from == Some(RobotId(1))));
    // Robot 2 sees robot 1's plans late only on steps where one was lost (a lost plan it no
    // longer needed, such as a final plan after it stopped, is not late).
    let late2: Vec<u64> = (0..60)
        .filter(|&k| r.robots[1].late_plans[k as usize] > 0)
        .collect();
    assert!(!late2.is_empty());
    assert!(
        late2
            .iter()
            .all(|k| lost.contains(k) || (30..35).contains(k)),
        "{late2:?}"
    );
    // The camera dropout: robot 2 does not step, and its neighbours see its plans late.
    for k in 30..35usize {
        assert!(!r.robots[1].stepped[k]);
        assert_eq!(r.robots[0].late_plans[k], 1);
    }
    // Without its base link, robot 1's base keeps the wheel command it had.
    assert_eq!(r.robots[0].v[40..43], [r.robots[0].v[39]; 3]);
}

#[test]
fn the_sweep_covers_its_cases_and_says_when_a_run_does_not_converge() {
    use lab::faults::{self, Case, SweepPlan};
    let (s, d) = design();
    let plan = SweepPlan {
        methods: vec![Method::Adrfc],
        plan_loss: vec![0.0, 0.2],
        plan_delay: vec![0, 1],
        pose_loss: vec![0.5],
        steps: 150,
    };
    let r = faults::run(s, d, &plan, |_, _, _| {}).unwrap();
    assert_eq!(r.cases.len(), 5);
    let of = |c: Case| r.cases.iter().find(|x| x.case == c).unwrap();
    assert_eq!(
        of(Case::Plan {
            loss: 0.0,
            delay_ts: 0
        })
        .late_plans,
        0
    );
    // One Ts of delay: every plan of every round is late (3 edges, both ways, 150 steps).
    assert_eq!(
        of(Case::Plan {
            loss: 0.0,
            delay_ts: 1
        })
        .late_plans,
        6 * 150
    );
    let pose = of(Case::Pose { loss: 0.5 });
    assert!(pose.missed_steps > 200, "{}", pose.missed_steps);
    let table = faults::table(&r);
    let json = serde_json::to_string(&r).unwrap();
    for c in &r.cases {
        assert_eq!(c.converged, c.metrics.convergence_step.is_some());
    }
    assert!(r.cases.iter().any(|c| !c.converged));
    assert!(table.contains("not converged"), "{table}");
    assert!(!table.contains("NaN"), "{table}");
    assert!(faults::figure(&r).starts_with("<svg"));
    assert!(!json.is_empty());
}
