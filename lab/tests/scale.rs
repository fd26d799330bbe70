//! Generated formations: the design holds for large N and every topology, and the parallel
//! lockstep run is the sequential one bit for bit.

use controller::certified::Certified;
use interfaces::config::{Crash, FaultStream, Faults, LinkFault, Method, Scenario, Window};
use interfaces::expr::Num;
use interfaces::keys::Stream;
use interfaces::RobotId;
use lab::generate::{circle, Circle, Pinning, Topology};
use lab::world::{run_method_on, NoWatch, Watch};

fn generated(robots: usize, topology: Topology) -> Scenario {
    let text = circle(Circle {
        robots,
        topology,
        pinning: Pinning::All,
        seed: 4,
    })
    .unwrap();
    Scenario::from_toml_str(&text, format!("circle-{robots}.toml")).unwrap()
}

fn certified(s: &Scenario) -> Certified {
    let d = design::run(s).unwrap_or_else(|e| panic!("{}: {e}", s.name));
    let failing: Vec<&str> = d
        .certificates
        .iter()
        .filter(|c| !c.passed)
        .map(|c| c.name.as_str())
        .collect();
    assert!(failing.is_empty(), "{}: {failing:?}", s.name);
    d.certified(s)
}

#[test]
fn sixteen_and_sixty_four_robots_design_and_certify_with_every_topology() {
    for n in [16, 64] {
        for topology in [
            Topology::Line,
            Topology::Ring,
            Topology::Star,
            Topology::Complete,
        ] {
            let s = generated(n, topology);
            let d = design::run(&s).unwrap_or_else(|e| panic!("{}: {e}", s.name));
            assert!(d.all_certificates_pass(), "{}", s.name);
            // The DIE is certified at every eigenvalue of M, not only at the two (13) is
            // imposed at: the reduction of (13) is checked, not assumed.
            let die = d
                .certificates
                .iter()
                .filter(|c| c.name.starts_with("die_spectral_radius"))
                .count();
            assert_eq!(die, n, "{}", s.name);
        }
    }
}

/// Every message the world shows, in order, as a recording would get them.
#[derive(Default)]
struct Messages(Vec<(RobotId, Stream, Vec<u8>, u64)>);

impl Watch for Messages {
    fn wants_messages(&self) -> bool {
        true
    }
    fn message(&mut self, robot: RobotId, stream: Stream, payload: &[u8], time_ns: u64) {
        // The controllers' measured solve times differ from run to run; everything else is
        // compared byte for byte.
        if stream != Stream::State && stream != Stream::Trace {
            self.0.push((robot, stream, payload.to_vec(), time_ns));
        }
    }
}

#[test]
fn parallel_runs_equal_sequential() {
    let mut s = generated(16, Topology::Ring);
    let d = certified(&s);
    let run = |s: &Scenario, threads| {
        run_method_on(s, &d, Method::Adrfc, 150, &mut NoWatch, threads).unwrap()
    };
    let one = run(&s, 1);
    assert_eq!(one.bits(), run(&s, 2).bits());
    assert_eq!(one.bits(), run(&s, 3).bits());
    let rounds: u32 = one.robots.iter().flat_map(|r| &r.nash_rounds).sum();
    assert!(rounds > 16 * 150, "the runs iterate: {rounds} rounds");
    // With plans lost and delayed (the late plans' replacements), a camera dropout and a
    // controller that crashes and restarts, and every message a recording would get.
    s.faults = Faults {
        seed: Some(3),
        links: vec![LinkFault {
            loss: Num(0.2),
            delay: Num(0.02),
            ..LinkFault::new(FaultStream::Plan)
        }],
        camera_dropouts: vec![Window {
            robot: RobotId(5),
            from_step: 40,
            steps: 10,
        }],
        crashes: vec![Crash {
            robot: RobotId(9),
            at_step: 60,
            restart_after: Some(20),
        }],
        ..Faults::default()
    };
    assert!(s.validate().is_empty(), "{:?}", s.validate());
    let one = run(&s, 1);
    let late: u32 = one.robots.iter().flat_map(|r| &r.late_plans).sum();
    assert!(late > 100, "the faults did something: {late} late plans");
    let missed = one
        .robots
        .iter()
        .flat_map(|r| &r.stepped)
        .filter(|x| !**x)
        .count();
    assert!(missed >= 30, "robots 5 and 9 missed steps: {missed}");
    assert_eq!(one.bits(), run(&s, 2).bits());
    let mut a = Messages::default();
    let mut b = Messages::default();
    let ra = run_method_on(&s, &d, Method::Adrfc, 100, &mut a, 1).unwrap();
    let rb = run_method_on(&s, &d, Method::Adrfc, 100, &mut b, 2).unwrap();
    assert_eq!(ra.bits(), rb.bits());
    assert!(a.0.len() > 16 * 100 * 3, "{} messages", a.0.len());
    assert!(a.0 == b.0, "the messages differ");
}

#[test]
fn a_formation_pinned_at_robot_one_alone_designs_only_while_its_spread_allows() {
    let first = |robots| {
        let text = circle(Circle {
            robots,
            topology: Topology::Line,
            pinning: Pinning::First,
            seed: 1,
        })
        .unwrap();
        Scenario::from_toml_str(&text, "first.toml").unwrap()
    };
    // Two robots: M = [2 -1; -1 1], spread 6.9.
    let d = design::run(&first(2)).unwrap();
    assert!(d.all_certificates_pass());
    // Four: spread 29, refused with the reason.
    let err = design::run(&first(4)).unwrap_err().to_string();
    assert!(err.contains("spread of 29"), "{err}");
}
