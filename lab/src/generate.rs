//! `fleet scenario circle`: paper-like scenarios of N robots, written as commented TOML.
//!
//! The VMRs sit evenly on a circle around (1, 1): the paper's reference circle of radius 2 m
//! while N robots fit on it, a larger one otherwise (neighbours [`spacing`] apart, travelled at
//! the paper's v_v, so w_v = v_v / radius). Robot 1 is at the angle 3 pi/4 of the paper's robot
//! 1 and the others follow clockwise, each with the counter-clockwise tangent heading;
//! theta^r_ij is the angle difference of the two VMRs, so the formation is the VMRs' own. The
//! limits, the design and online parameters and the disturbance profiles are the paper
//! scenario's; five choices differ, each commented in the file: the radius (bodies that fit),
//! the pinning gain (for dense graphs), the convergence threshold (scaled with the degrees),
//! the lower bound on u_e1 (a speed the base has) and the normalisation of (13).

use interfaces::angle::wrap;
use interfaces::config::{RobotBody, TURTLEBOT2_RADIUS};
use interfaces::rng::SplitMix64;
use std::f64::consts::PI;
use std::fmt::Write as _;

/// The communication graph of a generated scenario.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Topology {
    /// 1-2-...-N (the paper's).
    Line,
    /// The line closed by N-1.
    Ring,
    /// Robot 1 joined to every other robot.
    Star,
    /// Every pair joined.
    Complete,
}

/// Which robots hear the virtual leader (g_i = 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Pinning {
    /// Robot 1 only. M's smallest eigenvalue is then small: with the paper's model only 2 robots
    /// design (every larger formation has a spread above what (13) admits, and the design says
    /// so).
    First,
    /// Every robot: G = I (the paper's), or G = g I with g = N/7 where the graph's spread needs
    /// it (stars and complete graphs of more than 7 robots).
    All,
}

/// The options of `fleet scenario circle`.
#[derive(Debug, Clone, Copy)]
pub struct Circle {
    pub robots: usize,
    pub topology: Topology,
    pub pinning: Pinning,
    pub seed: u64,
}

/// Bounds of the seeded start offsets: the paper's offsets are 0.25 to 0.30 m and rad.
pub const MAX_OFFSET_M: f64 = 0.3;
pub const MAX_OFFSET_RAD: f64 = 0.3;
/// The most robots a scenario can have: robot ids are 1..=N and the live stack's MAVLink
/// system ids are one byte.
pub const MAX_ROBOTS: usize = 250;

/// The eigenvalue spread lambda_max / lambda_min of M = L + G that the generator keeps with
/// uniform pinning. Theorem 1's LMI (13) with the paper's model and design parameters is
/// feasible up to a spread of about 10 and infeasible from 11 on (measured, docs/src/guide/scale.md, "Scale"): one
/// gain H cannot serve modes whose innovation gains differ more.
pub const MAX_SPREAD: f64 = 8.0;

/// The paper's convergence threshold on E_f (4 robots on a line, sum_i d_i^2 = 10).
pub const PAPER_THRESHOLD: f64 = 0.05;

/// The convergence threshold of a generated scenario: CHOICE: the paper's 0.05 scaled by
/// sqrt(sum_i d_i^2 / 10), so that it means the same error on every edge as the paper's does
/// for its four robots (E_f sums |theta_i - theta_j - theta^r_ij| over each robot's edges,
/// then takes the root of the sum of squares over robots).
pub fn convergence_threshold(topology: Topology, n: usize) -> f64 {
    PAPER_THRESHOLD * (topology.sum_of_squared_degrees(n) / 10.0).sqrt()
}

/// The uniform pinning gain g (G = g I) that keeps the spread (g + lambda_max(L)) / g at most
/// [`MAX_SPREAD`]: 1 (the paper's G = I) where that suffices, larger for star and complete graphs
/// of more than 7 robots.
pub fn uniform_pinning_gain(topology: Topology, n: usize) -> f64 {
    (topology.laplacian_max_eigenvalue(n) / (MAX_SPREAD - 1.0)).max(1.0)
}

const CENTRE: [f64; 2] = [1.0, 1.0];
/// The paper's circle, kept while the formation fits on it.
const RADIUS: f64 = 2.0;
/// The TurtleBot 2's limits of the paper's Section IV (m/s, rad/s).
const V_MAX: f64 = 0.7;
// The paper's w_max is 3.14 rad/s as printed, not pi.
#[allow(clippy::approx_constant)]
const W_MAX: f64 = 3.14;
/// The paper's reference speeds v_v = 4 pi / 25 m/s, w_v = 2 pi / 25 rad/s (on 2 m).
const V_REF: f64 = 4.0 * PI / 25.0;

/// The safety filter's geometry with the scenario defaults (`[robot_body]`, `[safety]`, the
/// paper's T_s and limits): what a generated formation must leave room for.
pub fn barrier() -> interfaces::body::Barrier {
    let body = interfaces::config::RobotBody::default();
    let safety = interfaces::config::SafetyParams::default();
    interfaces::body::Barrier::new(
        [body.radius.get(), body.margin.get()],
        safety.projection.get(),
        safety.alpha.get(),
        0.05,
        [V_MAX, W_MAX],
    )
}

/// CHOICE: the distance between neighbouring VMRs of a generated formation: the distance from
/// which the safety filter leaves two robots at the reference speed alone, plus 10 cm of room
/// for their transients (docs/src/guide/bodies.md, "Robots have bodies"; with 5 cm the filter held a robot of 32
/// in the MPC's fallback for a whole run). With the defaults 0.66 m.
pub fn spacing() -> f64 {
    let b = barrier();
    // The point's speed on the largest circle the paper's w_v allows is the most it needs.
    let speed = V_REF.hypot(b.l * V_REF / RADIUS);
    ((b.reach_at(speed) + 0.10) * 100.0).ceil() / 100.0
}

/// The circle a formation of n robots fits on: the paper's 2 m while neighbours are at least
/// [`spacing`] apart on it, else the radius that puts them that far apart.
pub fn radius_for(n: usize) -> f64 {
    let needed = spacing() / (2.0 * (PI / n as f64).sin());
    if needed <= RADIUS {
        RADIUS
    } else {
        // Rounded up to the centimetre so the file reads easily.
        (needed * 100.0).ceil() / 100.0
    }
}

/// Why a scenario cannot be generated.
#[derive(Debug, thiserror::Error)]
pub enum GenerateError {
    #[error("--robots {0}: a formation needs between 2 and {MAX_ROBOTS} robots")]
    Robots(usize),
}

impl Topology {
    /// The edges (i, j), i < j, 1-based.
    pub fn edges(self, n: usize) -> Vec<(usize, usize)> {
        match self {
            Topology::Line => (1..n).map(|i| (i, i + 1)).collect(),
            Topology::Ring => {
                let mut e: Vec<(usize, usize)> = (1..n).map(|i| (i, i + 1)).collect();
                if n > 2 {
                    e.push((1, n));
                }
                e
            }
            Topology::Star => (2..=n).map(|j| (1, j)).collect(),
            Topology::Complete => (1..=n)
                .flat_map(|i| (i + 1..=n).map(move |j| (i, j)))
                .collect(),
        }
    }

    /// The largest eigenvalue of the graph's Laplacian L (closed forms; the smallest is 0).
    pub fn laplacian_max_eigenvalue(self, n: usize) -> f64 {
        let nf = n as f64;
        match self {
            Topology::Line => 2.0 - 2.0 * ((nf - 1.0) * PI / nf).cos(),
            Topology::Ring if n > 2 => (0..n)
                .map(|k| 2.0 - 2.0 * (2.0 * PI * k as f64 / nf).cos())
                .fold(0.0, f64::max),
            Topology::Ring => 2.0,
            Topology::Star | Topology::Complete => nf,
        }
    }

    /// sum_i d_i^2, d_i robot i's number of neighbours: E_f of Section IV-B grows with its
    /// square root when every edge has the same error.
    pub fn sum_of_squared_degrees(self, n: usize) -> f64 {
        let mut d = vec![0.0f64; n + 1];
        for (i, j) in self.edges(n) {
            d[i] += 1.0;
            d[j] += 1.0;
        }
        d.iter().map(|x| x * x).sum()
    }

    fn name(self) -> &'static str {
        match self {
            Topology::Line => "line",
            Topology::Ring => "ring",
            Topology::Star => "star",
            Topology::Complete => "complete",
        }
    }
}

/// The angle of robot i's VMR on the circle (1-based).
fn angle(i: usize, n: usize) -> f64 {
    3.0 * PI / 4.0 - (i - 1) as f64 * 2.0 * PI / n as f64
}

/// The scenario text: valid TOML that `Scenario::from_toml_str` accepts.
// A template: most of its length is the TOML text it writes, line by line.
pub fn circle(c: Circle) -> Result<String, GenerateError> {
    let n = c.robots;
    if !(2..=MAX_ROBOTS).contains(&n) {
        return Err(GenerateError::Robots(n));
    }
    let (topology, pinning) = (c.topology.name(), c.pinning);
    let gain = match pinning {
        Pinning::First => 1.0,
        Pinning::All => uniform_pinning_gain(c.topology, n),
    };
    let pin = match pinning {
        Pinning::First => "robot 1 pinned".to_owned(),
        Pinning::All if gain == 1.0 => "G = I".to_owned(),
        Pinning::All => format!("G = {gain:.4} I"),
    };
    let radius = radius_for(n);
    // v_v = w_v * radius with the paper's v_v: a larger circle is travelled more slowly.
    let w_ref = if radius == RADIUS {
        "2*pi/25".to_owned()
    } else {
        format!("4*pi/25 / {radius:?}")
    };
    let mut t = String::new();
    let w = &mut t;
    // Writing to a String cannot fail.
    let _ = writeln!(
        w,
        "# Generated by `fleet scenario circle --robots {n} --topology {topology} --pinning {} --seed {}`.\n\
         # {n} robots with VMRs evenly spaced on a circle of radius {radius} m around (1, 1), robot 1 at\n\
         # the angle 3*pi/4 of the paper's robot 1, the others clockwise every 2*pi/{n}; each VMR heads\n\
         # along the counter-clockwise tangent. Start offsets are seeded draws within +-{MAX_OFFSET_M} m and\n\
         # +-{MAX_OFFSET_RAD} rad (drawn again where two starts would be closer than {start_gap:.3} m); disturbances\n\
         # cycle through the paper's four profiles (robot i has robot ((i-1) mod 4)+1's). The rest is\n\
         # scenarios/paper.toml's, except five choices commented where they are made (radius,\n\
         # pinning, threshold, u_e1 bound, normalisation of (13)).\n\
         # CHOICE (radius): {radius_why}",
        match pinning {
            Pinning::First => "first",
            Pinning::All => "all",
        },
        c.seed,
        start_gap = barrier().d_s + 2.0 * barrier().l,
        radius_why = if radius == RADIUS {
            format!(
                "the paper's 2 m: its {n} VMRs are {:.3} m apart on it, at least the {:.2} m the bodies and\n\
                 # the safety filter need (docs/src/guide/bodies.md, \"Robots have bodies\").",
                2.0 * RADIUS * (PI / n as f64).sin(),
                spacing()
            )
        } else {
            format!(
                "not the paper's 2 m, on which {n} VMRs would be {:.3} m apart: {radius} m puts\n\
                 # them the {:.2} m apart the bodies and the safety filter need, at the paper's v_v = 4*pi/25\n\
                 # m/s (within the base's 0.7 m/s), so w_v = v_v / {radius} rad/s (docs/src/guide/bodies.md, \"Robots have bodies\").",
                2.0 * RADIUS * (PI / n as f64).sin(),
                spacing()
            )
        }
    );
    match pinning {
        Pinning::All if gain > 1.0 => {
            let _ = writeln!(
                w,
                "# Pinning: g = {gain:.6} for every robot, not 1: with G = I the spread lambda_max/lambda_min\n\
                 # of M = L + G would be {:.1}, beyond the {MAX_SPREAD} at which Theorem 1's LMI (13) still has a\n\
                 # solution (see docs/src/guide/scale.md, \"Scale\").",
                c.topology.laplacian_max_eigenvalue(n) + 1.0
            );
        }
        Pinning::First => {
            let _ = writeln!(
                w,
                "# Pinning: robot 1 alone hears the virtual leader; M = L + G then has a small smallest\n\
                 # eigenvalue, and Theorem 1's LMI (13) has no solution once lambda_max/lambda_min exceeds\n\
                 # about 10: with the paper's model only 2 robots design (the design refuses more and\n\
                 # names the spread; see docs/src/guide/scale.md, \"Scale\")."
            );
        }
        Pinning::All => {}
    }
    let _ = writeln!(w);
    let _ = writeln!(w, "name = \"circle-{n}-{topology}\"");
    let _ = writeln!(
        w,
        "description = \"{n} robots evenly spaced on the circle of radius {radius} m around (1, 1), Ts = 0.05 s, {topology} topology, {pin}\""
    );
    let _ = writeln!(
        w,
        "sampling_period = 0.05\n\
         # 60 s: the convergence rule needs 600 steps below the threshold after the convergence step.\n\
         steps = 1200\n\
         seed = {}\n",
        c.seed
    );
    let _ = writeln!(
        w,
        "# theta_r = theta_i - theta_j of the two VMRs (wrapped to (-pi, pi]).\n[fleet]\nedges = ["
    );
    for (i, j) in c.topology.edges(n) {
        let theta_r = wrap(angle(i, n) - angle(j, n));
        let _ = writeln!(w, "    {{ i = {i}, j = {j}, theta_r = {theta_r:?} }},");
    }
    let _ = writeln!(
        w,
        "]\n\n\
         [reference]\n\
         kind = \"circle\"\n\
         centre = [{:?}, {:?}]\n\
         radius = {radius:?}\n\
         v = \"4*pi/25\"\n\
         w = \"{w_ref}\"\n\n\
         [limits]\n\
         v_max = 0.7\n\
         w_max = 3.14\n\
         # CHOICE: u_e1 >= v_v - v_max = 4*pi/25 - 0.7, not the paper's -0.5487: u_e1 = v_v cos(theta_e) - v_a,\n\
         # so the paper's bound lets the MPC plan with v_a up to 1.05 m/s, which the base cannot give\n\
         # (the actuator limit clips it to 0.7). Planning with that speed holds robots in the fallback,\n\
         # circling with both inputs at their bounds, more often the larger the formation (docs/src/guide/scale.md,\n\
         # \"Scale\"). With this bound every u_e in U is a speed the base has.\n\
         u_e_min = [\"4*pi/25 - 0.7\", -0.4743]\n\
         u_e_max = [0.6513, 0.6257]\n",
        CENTRE[0], CENTRE[1]
    );
    let _ = writeln!(
        w,
        "# The robots' bodies and the safety filter: the defaults (a TurtleBot 2, radius {TURTLEBOT2_RADIUS} m; the\n\
         # filter on). `fleet scenario circle` spaced the VMRs {:.3} m apart, at least {:.2} m (the\n\
         # safety filter's clear distance at the reference speed plus 10 cm).\n\
         [robot_body]\n\
         radius = {TURTLEBOT2_RADIUS:?}\n\
         margin = {:?}\n\n\
         [safety]\n\
         filter = true\n",
        2.0 * radius * (PI / n as f64).sin(),
        spacing(),
        RobotBody::default().margin.get()
    );
    let profiles = [
        "{ kind = \"step\", amplitude = 0.2, after_step = 50 }",
        "{ kind = \"step\", amplitude = -0.3, after_step = 100 }",
        "{ kind = \"sine\", amplitude = 0.25, rad_per_step = \"pi/75\", after_step = 75 }",
        "{ kind = \"cosine\", amplitude = 0.3, rad_per_step = \"pi/100\", after_step = 150 }",
    ];
    let threshold = convergence_threshold(c.topology, n);
    let mut rng = SplitMix64::new(c.seed);
    let mut draw = |bound: f64| {
        // Rounded to the millimetre / milliradian so the file reads easily.
        ((2.0 * rng.uniform() - 1.0) * bound * 1000.0).round() / 1000.0
    };
    // CHOICE: starts this far apart (centres) have the filter's points outside D_s (the points
    // are within 2 l of the centres), so no robot starts inside another's barrier. The offsets
    // are drawn first; then, while two starts are closer than that, both robots' position
    // offsets are halved (the VMRs themselves are `spacing` apart, so this ends).
    let bar = barrier();
    let start_gap = bar.d_s + 2.0 * bar.l;
    let vmrs: Vec<[f64; 3]> = (1..=n)
        .map(|i| {
            let a = angle(i, n);
            [
                CENTRE[0] + radius * a.cos(),
                CENTRE[1] + radius * a.sin(),
                wrap(a + PI / 2.0),
            ]
        })
        .collect();
    let mut offsets: Vec<[f64; 3]> = (0..n)
        .map(|_| [draw(MAX_OFFSET_M), draw(MAX_OFFSET_M), draw(MAX_OFFSET_RAD)])
        .collect();
    loop {
        let start = |i: usize| [vmrs[i][0] + offsets[i][0], vmrs[i][1] + offsets[i][1]];
        let mut close = Vec::new();
        for b in 0..n {
            for a in 0..b {
                let (p, q) = (start(a), start(b));
                if (p[0] - q[0]).hypot(p[1] - q[1]) < start_gap {
                    close.push(a);
                    close.push(b);
                }
            }
        }
        if close.is_empty() {
            break;
        }
        close.sort_unstable();
        close.dedup();
        for i in close {
            for c in 0..2 {
                offsets[i][c] = (offsets[i][c] * 500.0).round() / 1000.0;
            }
        }
    }
    for i in 1..=n {
        let [x, y, theta] = vmrs[i - 1];
        let g = match pinning {
            Pinning::All => gain,
            Pinning::First if i == 1 => 1.0,
            Pinning::First => 0.0,
        };
        let off = offsets[i - 1];
        let _ = writeln!(
            w,
            "[[robots]]\n\
             id = {i}\n\
             pinning = {g:?}\n\
             vmr_start = [{x:?}, {y:?}, {theta:?}]\n\
             start_offset = [{:?}, {:?}, {:?}]\n\
             disturbance = {}\n\
             estimator_start = {{ phi_hat = [0.0, 0.0, 0.0], f_hat = 0.0 }}\n",
            off[0],
            off[1],
            off[2],
            profiles[(i - 1) % 4]
        );
    }
    let _ = write!(
        w,
        "# The paper's design parameters and corrections (see scenarios/paper.toml and docs/src/paper/design.md).\n\
         [design]\n\
         varpi = 70.0\n\
         horizon = 8\n\
         q = [5000.0, 5000.0, 100.0]\n\
         r = [20.0, 20.0]\n\
         h = 0.99\n\
         kappa = 0.01\n\
         eta = 1.0\n\
         mu = 0.5\n\
         q_max = 20\n\
         epsilon = 1.0\n\
         lmi_margin = 1e-6\n\n\
         [design.corrections]\n\
         {normalisation}\n\
         terminal_set_input_lmis = true\n\
         terminal_set_f_hat_margin = 0.3\n\
         terminal_set_estimation_lmi = \"drop\"\n\
         terminal_penalty_estimation_lmi = \"drop\"\n\n\
         [online]\n\
         eso_bandwidth = 5.0\n\
         mpc_form = \"quadratic\"\n\n\
         [experiment]\n\
         methods = [\"ADRFC\", \"CM1\", \"CM2\", \"CM3\", \"CM4\", \"CM5\", \"CM6\"]\n\
         # CHOICE: the paper's 0.05 scaled by sqrt(sum_i d_i^2 / 10) = {:.4}: the same error per edge\n\
         # as the paper's threshold for its four robots on a line.\n\
         convergence_threshold = {threshold:?}\n\
         convergence_hold = 600\n",
        threshold / PAPER_THRESHOLD,
        normalisation = if radius == RADIUS {
            "# P1 <= 1e8 I: inactive at the paper's spread (its optimum has P1 up to 6.4e7), and it keeps\n\
             # (13) solvable where the spread of M is small (2 and 3 robots), whose optimum is out of reach.\n\
             die_normalisation = { kind = \"p1_upper_bound\", c = 1e8 }"
        } else {
            "# CHOICE: P1 <= 1e6 I: on this larger circle w_v is below the paper's and (13)'s optimum with\n\
             # P1 <= 1e8 I is out of the solver's reach (measured with 64 robots: \"Undetermined\").\n\
             die_normalisation = { kind = \"p1_upper_bound\", c = 1e6 }"
        }
    );
    Ok(t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use interfaces::config::Scenario;

    fn parse(c: Circle) -> Scenario {
        let text = circle(c).unwrap();
        Scenario::from_toml_str(&text, "generated.toml").unwrap_or_else(|e| panic!("{e}\n{text}"))
    }

    #[test]
    fn every_generated_scenario_validates_with_its_topology() {
        for topology in [
            Topology::Line,
            Topology::Ring,
            Topology::Star,
            Topology::Complete,
        ] {
            for n in [2, 3, 4, 7, 16, 64] {
                for pinning in [Pinning::First, Pinning::All] {
                    let s = parse(Circle {
                        robots: n,
                        topology,
                        pinning,
                        seed: 3,
                    });
                    assert_eq!(s.n_robots(), n);
                    let expected = match topology {
                        Topology::Line => n - 1,
                        Topology::Ring if n > 2 => n,
                        Topology::Ring => 1,
                        Topology::Star => n - 1,
                        Topology::Complete => n * (n - 1) / 2,
                    };
                    assert_eq!(s.fleet.edges.len(), expected, "{topology:?} {n}");
                    let pinned = s.robots.iter().filter(|r| r.pinning.get() > 0.0).count();
                    assert_eq!(pinned, if pinning == Pinning::All { n } else { 1 });
                    // The closed-form spectrum against the numerical one.
                    let t = controller::graph::Topology::from_scenario(&s);
                    let l_max = *controller::linalg::sym_eigvals(&t.laplacian())
                        .last()
                        .unwrap();
                    let closed = topology.laplacian_max_eigenvalue(n);
                    assert!(
                        (l_max - closed).abs() < 1e-9,
                        "{topology:?} {n}: {l_max} vs {closed}"
                    );
                    if pinning == Pinning::All {
                        let m = t.eigenvalues_m();
                        let spread = m.last().unwrap() / m.first().unwrap();
                        assert!(spread <= MAX_SPREAD + 1e-9, "{topology:?} {n}: {spread}");
                        let gain = s.robots[0].pinning.get();
                        assert_eq!(gain == 1.0, (closed + 1.0) <= MAX_SPREAD);
                    }
                }
            }
        }
    }

    #[test]
    fn formations_of_2_to_250_robots_fit_their_bodies() {
        let r = TURTLEBOT2_RADIUS;
        for n in 2..=MAX_ROBOTS {
            // Parsing validates: bodies, starts and the filter's steady state.
            let s = parse(Circle {
                robots: n,
                topology: Topology::Ring,
                pinning: Pinning::All,
                seed: n as u64,
            });
            // Checked again here by brute force over the VMRs' and the starts' positions.
            let vmr: Vec<[f64; 2]> = s
                .robots
                .iter()
                .map(|b| [b.vmr_start[0].get(), b.vmr_start[1].get()])
                .collect();
            let start: Vec<[f64; 2]> = s
                .robots
                .iter()
                .zip(&vmr)
                .map(|(b, p)| {
                    [
                        p[0] + b.start_offset[0].get(),
                        p[1] + b.start_offset[1].get(),
                    ]
                })
                .collect();
            let min = |ps: &[[f64; 2]]| {
                let mut m = f64::INFINITY;
                for a in 0..ps.len() {
                    for b in 0..a {
                        m = m.min((ps[a][0] - ps[b][0]).hypot(ps[a][1] - ps[b][1]));
                    }
                }
                m
            };
            let steady = min(&vmr);
            assert!(steady >= spacing() - 1e-9, "{n}: {steady}");
            assert!(steady - 2.0 * r >= s.robot_body.margin.get(), "{n}");
            assert!(min(&start) - 2.0 * r > 0.0, "{n}");
            // The reference speed is the paper's, within the base's limit; the circle is the
            // paper's while it fits.
            let (v, w) = s.reference.velocities();
            let interfaces::config::Reference::Circle { radius, .. } = &s.reference;
            assert!((v - V_REF).abs() < 1e-12 && v <= s.limits.v_max.get());
            assert!((v / w - radius.get()).abs() < 1e-9 * radius.get());
            let fits = 2.0 * RADIUS * (PI / n as f64).sin() >= spacing();
            assert_eq!(radius.get() == RADIUS, fits, "{n}");
        }
    }

    #[test]
    fn the_formation_is_the_vmrs_own_and_the_offsets_are_bounded() {
        let s = parse(Circle {
            robots: 12,
            topology: Topology::Complete,
            pinning: Pinning::All,
            seed: 9,
        });
        let theta: Vec<f64> = s.robots.iter().map(|r| r.vmr_start[2].get()).collect();
        for e in &s.fleet.edges {
            let (i, j) = (e.i.0 as usize - 1, e.j.0 as usize - 1);
            assert!(wrap(theta[i] - theta[j] - e.theta_r.get()).abs() < 1e-12);
        }
        // Evenly spaced: neighbouring VMRs 30 degrees apart on the circle.
        let p = |r: &interfaces::config::RobotSpec| [r.vmr_start[0].get(), r.vmr_start[1].get()];
        for w in s.robots.windows(2) {
            let (a, b) = (p(&w[0]), p(&w[1]));
            let chord = (a[0] - b[0]).hypot(a[1] - b[1]);
            assert!((chord - 2.0 * RADIUS * (PI / 12.0).sin()).abs() < 1e-12);
        }
        for r in &s.robots {
            let o = r.start_offset.map(|x| x.get());
            assert!(o[0].abs() <= MAX_OFFSET_M && o[1].abs() <= MAX_OFFSET_M);
            assert!(o[2].abs() <= MAX_OFFSET_RAD);
        }
        // Seeded: the same seed gives the same file, another seed other offsets.
        let c = Circle {
            robots: 5,
            topology: Topology::Line,
            pinning: Pinning::All,
            seed: 1,
        };
        assert_eq!(circle(c).unwrap(), circle(c).unwrap());
        assert_ne!(circle(c).unwrap(), circle(Circle { seed: 2, ..c }).unwrap());
    }

    #[test]
    fn the_threshold_is_the_papers_for_its_four_robots_on_a_line() {
        let s = parse(Circle {
            robots: 4,
            topology: Topology::Line,
            pinning: Pinning::All,
            seed: 1,
        });
        assert_eq!(s.experiment.convergence_threshold.get(), PAPER_THRESHOLD);
        // Every u_e1 in U is a speed the base has: v_a = v_v cos(theta_e) - u_e1 <= v_max.
        let (v_v, _) = s.reference.velocities();
        let lowest = s.limits.u_e_min[0].get();
        assert!(
            (v_v - lowest - s.limits.v_max.get()).abs() < 1e-12,
            "{lowest}"
        );
        // A ring of 16: every robot has two neighbours, sum d_i^2 = 64.
        let t = convergence_threshold(Topology::Ring, 16);
        assert!((t - 0.05 * 6.4f64.sqrt()).abs() < 1e-15);
        // Complete graph of 5: d_i = 4, sum 80.
        assert!((convergence_threshold(Topology::Complete, 5) - 0.05 * 8f64.sqrt()).abs() < 1e-15);
    }

    #[test]
    fn too_few_or_too_many_robots_are_refused() {
        for n in [0, 1, MAX_ROBOTS + 1] {
            let c = Circle {
                robots: n,
                topology: Topology::Line,
                pinning: Pinning::All,
                seed: 1,
            };
            assert!(circle(c).unwrap_err().to_string().contains("--robots"));
        }
    }
}
