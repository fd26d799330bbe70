//! Robots have bodies: the safety filter leaves the paper's runs bit for bit as they were, keeps
//! two robots that must pass each other out of contact (which they are not without it), and
//! the separation figures agree with a brute-force count over the recorded poses.

use interfaces::config::{Method, Scenario};
use interfaces::msg::SafetyAction;
use lab::metrics;
use lab::world::{run_method, Series};

fn scenario(name: &str) -> Scenario {
    Scenario::from_file(format!(
        "{}/../scenarios/{name}",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap()
}

fn without_filter(s: &Scenario) -> Scenario {
    s.with_setting("safety.filter", "false", "test").unwrap()
}

fn run(s: &Scenario, method: Method) -> Series {
    let d = design::run(s).unwrap().certified(s);
    run_method(s, &d, method, u64::from(s.steps), |_, _| {}).unwrap()
}

/// (smallest separation, robot-steps in contact), by brute force over every step and pair.
fn brute_separation(r: &Series, radius: f64) -> (f64, u64) {
    let steps = r.robots[0].x.len();
    let (mut min, mut contacts) = (f64::INFINITY, 0u64);
    for k in 0..steps {
        for (a, ra) in r.robots.iter().enumerate() {
            let mut touching = false;
            for (b, rb) in r.robots.iter().enumerate() {
                if a == b {
                    continue;
                }
                let d = ((ra.x[k] - rb.x[k]).powi(2) + (ra.y[k] - rb.y[k]).powi(2)).sqrt();
                min = min.min(d - 2.0 * radius);
                touching |= d < 2.0 * radius;
            }
            contacts += u64::from(touching);
        }
    }
    (min, contacts)
}

#[test]
fn the_filter_leaves_the_paper_runs_bit_for_bit() {
    let s = scenario("paper.toml");
    assert!(s.safety.filter, "on by default");
    let off = without_filter(&s);
    for method in [Method::Adrfc, Method::Cm2, Method::Cm5] {
        let (a, b) = (run(&s, method), run(&off, method));
        assert_eq!(a.bits(), b.bits(), "{method:?}");
        // Every step of every robot was filtered and left alone.
        assert!(a
            .robots
            .iter()
            .all(|r| r.safety.iter().all(|x| *x == SafetyAction::Clear)));
        assert!(b
            .robots
            .iter()
            .all(|r| r.safety.iter().all(|x| *x == SafetyAction::Off)));
    }
}

#[test]
fn two_robots_that_must_pass_each_other_touch_without_the_filter_and_not_with_it() {
    let s = scenario("swap.toml");
    let radius = s.robot_body.radius.get();
    let margin = s.robot_body.margin.get();
    let rule = metrics::Rule::of(&s);
    for method in [Method::Adrfc, Method::Cm4] {
        let off = run(&without_filter(&s), method);
        let (min_off, contacts_off) = brute_separation(&off, radius);
        assert!(
            min_off < 0.0 && contacts_off > 0,
            "{method:?}: {min_off} {contacts_off}"
        );
        let on = run(&s, method);
        let (min_on, contacts_on) = brute_separation(&on, radius);
        assert_eq!(contacts_on, 0, "{method:?}");
        // The points' barrier keeps the bodies the margin apart (up to what the points' model
        // leaves out: the turn over a sample).
        assert!(min_on > margin - 0.005, "{method:?}: {min_on}");
        let m = metrics::compute(&on, rule);
        assert!(m.converged, "{method:?}: {m:?}");
        assert!(m.filter_adjusted > 0);
        assert_eq!(m.filter_stops, 0);
        // The metrics say what the brute force says.
        assert_eq!(m.contact_robot_steps, 0);
        assert!((m.min_separation.unwrap() - min_on).abs() < 1e-12);
        let m_off = metrics::compute(&off, rule);
        assert_eq!(m_off.contact_robot_steps, contacts_off);
        assert!((m_off.min_separation.unwrap() - min_off).abs() < 1e-12);
    }
}

#[test]
fn a_generated_formation_of_32_robots_converges_with_the_filter_and_no_contact() {
    let text = lab::generate::circle(lab::generate::Circle {
        robots: 32,
        topology: lab::generate::Topology::Line,
        pinning: lab::generate::Pinning::All,
        seed: 1,
    })
    .unwrap();
    let s = Scenario::from_toml_str(&text, "circle-32.toml").unwrap();
    let r = run(&s, Method::Adrfc);
    let (min, contacts) = brute_separation(&r, s.robot_body.radius.get());
    assert_eq!(contacts, 0);
    assert!(min > 0.0);
    let m = metrics::compute(&r, metrics::Rule::of(&s));
    assert!(m.converged, "{m:?}");
}
