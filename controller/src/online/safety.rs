//! The barrier-certificate safety filter: a named addition to the paper (docs/src/guide/bodies.md, "Robots have
//! bodies"), applied after step 7's inverse map and actuator limits; off with
//! `[safety] filter = false`.
//!
//! Notation of Wang, Ames and Egerstedt, "Safety barrier certificates for collisions-free
//! multirobot systems" (IEEE T-RO 33(3), 2017), decentralised form (their Section IV):
//! - the unicycle is handled by the near-identity diffeomorphism xi_i = p_i + l [cos, sin]
//!   (`interfaces::body::point_ahead`), whose velocity u_i = v e(theta) + l w e_perp(theta)
//!   is a single integrator's;
//! - h_ij = ||xi_i - xi_j||^2 - D_s^2 with D_s = 2 r + margin + 2 l, so that the points'
//!   separation keeps the bodies `margin` apart;
//! - robot i takes half of each pair's condition, -2 (xi_i - xi_j)^T u_i <= k h_ij, for every
//!   robot within the sensing radius (poses from the camera's frame, not only neighbours);
//! - the QP: minimise ||u_i - u_hat_i||^2 subject to those and the base's limits
//!   |e^T u| <= v_max, |e_perp^T u| <= l w_max.
//!
//! CHOICE (discrete time): the linear class-K form with k = alpha / (2 T_s). For points that
//! move at a constant velocity over the sample (a zero-order hold),
//! h(k+1) = h + 2 T_s d^T (u_i - u_j) + T_s^2 ||u_i - u_j||^2 >= h + 2 T_s d^T (u_i - u_j), so
//! the two halves give h(k+1) >= (1 - alpha) h(k) exactly: the discrete barrier condition
//! of the spec. A unicycle's point turns with the heading over the sample (second order in
//! T_s); the tests check by simulation that bodies never touch.
//!
//! When every barrier condition holds at u_hat, the MPC's command is returned as it came, bit
//! for bit (the paper's results do not move). The QP is two-dimensional, so it is solved
//! exactly: its minimiser is u_hat, the projection onto one constraint's line, or the corner
//! of two, whichever of these is feasible and closest. When none is feasible the set is empty
//! and the robot stops.

use interfaces::body::{point_ahead, point_velocity, Barrier};
use interfaces::config::Scenario;
use interfaces::msg::{FramePose, SafetyAction};
use interfaces::RobotId;

/// One robot's filter, from the scenario.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyFilter {
    pub barrier: Barrier,
    /// Robots whose centre is farther than this are left out (m).
    pub sensing_radius: f64,
    pub v_max: f64,
    pub w_max: f64,
    /// The budget split: with `Motion` the driver passes the step before ([`Previous`]).
    pub budget: interfaces::config::Budget,
}

/// What the filter made of a command.
#[derive(Debug, Clone, PartialEq)]
pub struct Filtered {
    pub v: f64,
    pub w: f64,
    pub action: SafetyAction,
    /// The robots within the sensing radius, one barrier constraint each.
    pub around: Vec<FramePose>,
    /// The nearest robot and the separation of the two bodies (m), if any was around.
    pub nearest: Option<(RobotId, f64)>,
}

/// The step before's poses, for the budget split: this robot's pose and the robots that were
/// within its sensing radius then (as [`Filtered::around`] gave them), one sampling period ago.
#[derive(Debug, Clone, Copy)]
pub struct Previous<'a> {
    pub pose: [f64; 3],
    pub around: &'a [FramePose],
    pub ts: f64,
}

/// A half-plane a^T u <= b.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HalfPlane {
    pub a: [f64; 2],
    pub b: f64,
}

fn dot(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

impl HalfPlane {
    fn holds(&self, u: [f64; 2]) -> bool {
        // Candidates are computed, so a point on the line may miss it by rounding.
        let tol = 1e-12 * (1.0 + self.b.abs() + self.a[0].hypot(self.a[1]) * u[0].hypot(u[1]));
        dot(self.a, u) <= self.b + tol
    }
}

/// The minimiser of ||u - u_hat||^2 over the intersection of half-planes in R^2, exactly
/// (see the module's text); None when the intersection is empty.
pub fn closest_point(u_hat: [f64; 2], planes: &[HalfPlane]) -> Option<[f64; 2]> {
    let feasible = |u: [f64; 2]| planes.iter().all(|p| p.holds(u));
    if feasible(u_hat) {
        return Some(u_hat);
    }
    let mut best: Option<([f64; 2], f64)> = None;
    let mut offer = |u: [f64; 2]| {
        if u[0].is_finite() && u[1].is_finite() && feasible(u) {
            let d = (u[0] - u_hat[0]).powi(2) + (u[1] - u_hat[1]).powi(2);
            if best.is_none_or(|(_, e)| d < e) {
                best = Some((u, d));
            }
        }
    };
    for p in planes {
        let aa = dot(p.a, p.a);
        if aa > 0.0 {
            let t = (dot(p.a, u_hat) - p.b) / aa;
            offer([u_hat[0] - t * p.a[0], u_hat[1] - t * p.a[1]]);
        }
    }
    for (n, p) in planes.iter().enumerate() {
        for q in &planes[n + 1..] {
            let det = p.a[0] * q.a[1] - p.a[1] * q.a[0];
            let scale = dot(p.a, p.a).sqrt() * dot(q.a, q.a).sqrt();
            if det.abs() > 1e-12 * scale {
                offer([
                    (p.b * q.a[1] - q.b * p.a[1]) / det,
                    (p.a[0] * q.b - q.a[0] * p.b) / det,
                ]);
            }
        }
    }
    best.map(|(u, _)| u)
}

impl SafetyFilter {
    /// The scenario's filter, or None with `[safety] filter = false`.
    pub fn of(s: &Scenario) -> Option<SafetyFilter> {
        s.safety.filter.then(|| SafetyFilter {
            barrier: Barrier::of(s),
            sensing_radius: s.safety.sensing_radius.get(),
            v_max: s.limits.v_max.get(),
            w_max: s.limits.w_max.get(),
            budget: s.safety.budget,
        })
    }

    /// Robot i's share of the pair's barrier condition against every robot of the frame within
    /// the sensing radius (robot `own` itself, and poses that are not finite, left out).
    ///
    /// The pair's condition is A_i + A_j <= 2 k h_ij, with A_i = -2 d^T u_i, A_j = 2 d^T u_j and
    /// d = xi_i - xi_j. The even split (the default, Wang et al.'s): A_i <= k h_ij. A named
    /// variant, `[safety] budget = "motion"` (the driver then passes `previous`):
    /// A_i <= k h_ij + (Ahat_i - Ahat_j) / 2 and the mirror image for robot j, Ahat being the
    /// same contributions at the velocities both points had over the last sample (the camera's
    /// two frames). The two shares still add up to the pair's budget whatever the estimates are
    /// (both robots compute them from the same frames), and a robot that follows another moving
    /// away at its speed is not held back as if the other stood still. Without the step before
    /// (the first step, a robot just come within range) it is the even split. Measured (docs/src/guide/bodies.md,
    /// "Robots have bodies"): it acted twice as often as the even split in the paper's Monte
    /// Carlo, so it is not the default.
    pub fn barrier_planes(
        &self,
        own: RobotId,
        pose: [f64; 3],
        frame: &[FramePose],
        previous: Option<&Previous>,
    ) -> (Vec<HalfPlane>, Vec<FramePose>, Option<(RobotId, f64)>) {
        let b = &self.barrier;
        let xi = point_ahead(pose, b.l);
        let mut planes = Vec::new();
        let mut around = Vec::new();
        let mut nearest: Option<(RobotId, f64)> = None;
        for o in frame {
            if o.robot == own || !(o.x.is_finite() && o.y.is_finite() && o.theta.is_finite()) {
                continue;
            }
            // Squared first: most robots of a large fleet are far away.
            let (dx, dy) = (pose[0] - o.x, pose[1] - o.y);
            let d2 = dx * dx + dy * dy;
            if d2 > self.sensing_radius * self.sensing_radius {
                continue;
            }
            let centre = d2.sqrt();
            let sep = centre - 2.0 * b.radius;
            if nearest.is_none_or(|(_, s)| sep < s) {
                nearest = Some((o.robot, sep));
            }
            around.push(*o);
            let xj = point_ahead([o.x, o.y, o.theta], b.l);
            let d = [xi[0] - xj[0], xi[1] - xj[1]];
            let credit = previous
                .and_then(|p| {
                    let before = p.around.iter().find(|q| q.robot == o.robot)?;
                    let (xi0, xj0) = (
                        point_ahead(p.pose, b.l),
                        point_ahead([before.x, before.y, before.theta], b.l),
                    );
                    let ui = [(xi[0] - xi0[0]) / p.ts, (xi[1] - xi0[1]) / p.ts];
                    let uj = [(xj[0] - xj0[0]) / p.ts, (xj[1] - xj0[1]) / p.ts];
                    let (a_i, a_j) = (-2.0 * dot(d, ui), 2.0 * dot(d, uj));
                    let c = 0.5 * (a_i - a_j);
                    c.is_finite().then_some(c)
                })
                .unwrap_or(0.0);
            planes.push(HalfPlane {
                a: [-2.0 * d[0], -2.0 * d[1]],
                b: b.k * b.h(d) + credit,
            });
        }
        (planes, around, nearest)
    }

    /// The filtered command for the nominal (v, w) at `pose` among the robots of `frame`, with
    /// the even split of each pair's budget.
    pub fn filter(
        &self,
        own: RobotId,
        pose: [f64; 3],
        v: f64,
        w: f64,
        frame: &[FramePose],
    ) -> Filtered {
        self.filter_after(own, pose, v, w, frame, None)
    }

    /// [`Self::filter`] with the step before's poses for the budget split
    /// ([`Self::barrier_planes`]).
    pub fn filter_after(
        &self,
        own: RobotId,
        pose: [f64; 3],
        v: f64,
        w: f64,
        frame: &[FramePose],
        previous: Option<&Previous>,
    ) -> Filtered {
        let l = self.barrier.l;
        let (mut planes, around, nearest) = self.barrier_planes(own, pose, frame, previous);
        let u_hat = point_velocity(pose[2], v, w, l);
        if planes.iter().all(|p| dot(p.a, u_hat) <= p.b) {
            return Filtered {
                v,
                w,
                action: SafetyAction::Clear,
                around,
                nearest,
            };
        }
        let (s, c) = pose[2].sin_cos();
        let (e, n) = ([c, s], [-s, c]);
        for (a, b) in [
            (e, self.v_max),
            ([-e[0], -e[1]], self.v_max),
            (n, l * self.w_max),
            ([-n[0], -n[1]], l * self.w_max),
        ] {
            planes.push(HalfPlane { a, b });
        }
        match closest_point(u_hat, &planes) {
            Some(u) => Filtered {
                // Back through the diffeomorphism; clamped against rounding at the limits.
                v: dot(e, u).clamp(-self.v_max, self.v_max),
                w: (dot(n, u) / l).clamp(-self.w_max, self.w_max),
                action: SafetyAction::Adjusted,
                around,
                nearest,
            },
            None => Filtered {
                v: 0.0,
                w: 0.0,
                action: SafetyAction::Stopped,
                around,
                nearest,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use interfaces::rng::SplitMix64;

    // The paper's w_max is 3.14 rad/s as printed, not pi.
    #[allow(clippy::approx_constant)]
    const W_MAX: f64 = 3.14;

    fn filter() -> SafetyFilter {
        SafetyFilter {
            barrier: Barrier {
                radius: 0.177,
                l: 0.05,
                d_s: 2.0 * 0.177 + 0.05 + 0.1,
                k: 1.0 / (2.0 * 0.05),
                point_speed: 0.7f64.hypot(0.05 * W_MAX),
            },
            sensing_radius: 1.0,
            v_max: 0.7,
            w_max: W_MAX,
            budget: interfaces::config::Budget::Even,
        }
    }

    fn at(robot: u16, p: [f64; 3]) -> FramePose {
        FramePose {
            robot: RobotId(robot),
            x: p[0],
            y: p[1],
            theta: p[2],
        }
    }

    /// The closest feasible point on a fine grid around the answer, by brute force.
    fn brute(u_hat: [f64; 2], planes: &[HalfPlane], centre: [f64; 2]) -> Option<f64> {
        let mut best: Option<f64> = None;
        let n = 400;
        for i in 0..=n {
            for j in 0..=n {
                let u = [
                    centre[0] + (i as f64 / n as f64 - 0.5) * 0.02,
                    centre[1] + (j as f64 / n as f64 - 0.5) * 0.02,
                ];
                if planes.iter().all(|p| dot(p.a, u) <= p.b) {
                    let d = (u[0] - u_hat[0]).hypot(u[1] - u_hat[1]);
                    best = Some(best.map_or(d, |b: f64| b.min(d)));
                }
            }
        }
        best
    }

    #[test]
    fn the_exact_qp_is_the_closest_feasible_point() {
        let mut rng = SplitMix64::new(5);
        let mut checked = 0;
        for _ in 0..300 {
            let m = 1 + (rng.uniform() * 6.0) as usize;
            let planes: Vec<HalfPlane> = (0..m)
                .map(|_| HalfPlane {
                    a: [rng.uniform() * 2.0 - 1.0, rng.uniform() * 2.0 - 1.0],
                    b: rng.uniform() - 0.3,
                })
                .collect();
            let u_hat = [rng.uniform() * 4.0 - 2.0, rng.uniform() * 4.0 - 2.0];
            match closest_point(u_hat, &planes) {
                Some(u) => {
                    assert!(planes.iter().all(|p| p.holds(u)));
                    // No feasible point near it is closer (the grid is 5e-5 apart).
                    let d = (u[0] - u_hat[0]).hypot(u[1] - u_hat[1]);
                    let b = brute(u_hat, &planes, u).expect("the answer's neighbourhood");
                    // The problem is convex: no closer point nearby means none anywhere.
                    assert!(b >= d - 1e-9, "grid {b} closer than {d}");
                    checked += 1;
                }
                None => {
                    // Empty: a grid over a wide box finds nothing either.
                    let n = 200;
                    for i in 0..=n {
                        for j in 0..=n {
                            let u = [
                                (i as f64 / n as f64 - 0.5) * 40.0,
                                (j as f64 / n as f64 - 0.5) * 40.0,
                            ];
                            assert!(!planes.iter().all(|p| dot(p.a, u) < p.b - 1e-9), "{u:?}");
                        }
                    }
                }
            }
        }
        assert!(checked > 100, "{checked}");
    }

    #[test]
    fn the_exact_qp_agrees_with_clarabel() {
        use clarabel::algebra::CscMatrix;
        use clarabel::solver::{
            DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
        };
        let mut rng = SplitMix64::new(11);
        let mut solved = 0;
        for _ in 0..200 {
            let m = 2 + (rng.uniform() * 8.0) as usize;
            let planes: Vec<HalfPlane> = (0..m)
                .map(|_| HalfPlane {
                    a: [rng.uniform() * 2.0 - 1.0, rng.uniform() * 2.0 - 1.0],
                    b: rng.uniform() * 0.8 - 0.1,
                })
                .collect();
            let u_hat = [rng.uniform() * 4.0 - 2.0, rng.uniform() * 4.0 - 2.0];
            // min 1/2 u^T 2I u - 2 u_hat^T u  s.t.  A u + s = b, s >= 0.
            let p = CscMatrix::new(2, 2, vec![0, 1, 2], vec![0, 1], vec![2.0, 2.0]);
            let q = [-2.0 * u_hat[0], -2.0 * u_hat[1]];
            let mut colptr = vec![0];
            let (mut rows, mut vals) = (Vec::new(), Vec::new());
            for c in 0..2 {
                for (r, pl) in planes.iter().enumerate() {
                    rows.push(r);
                    vals.push(pl.a[c]);
                }
                colptr.push(rows.len());
            }
            let a = CscMatrix::new(m, 2, colptr, rows, vals);
            let b: Vec<f64> = planes.iter().map(|p| p.b).collect();
            let settings = DefaultSettings {
                verbose: false,
                tol_gap_abs: 1e-12,
                tol_gap_rel: 1e-12,
                tol_feas: 1e-12,
                ..DefaultSettings::default()
            };
            let cones = [NonnegativeConeT(m)];
            let mut solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings).unwrap();
            solver.solve();
            let exact = closest_point(u_hat, &planes);
            match solver.solution.status {
                SolverStatus::Solved | SolverStatus::AlmostSolved => {
                    let u = exact.expect("clarabel found a point: the set is not empty");
                    let x = &solver.solution.x;
                    let err = (u[0] - x[0]).hypot(u[1] - x[1]);
                    assert!(err < 1e-6, "exact {u:?}, clarabel {x:?}");
                    solved += 1;
                }
                SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                    assert_eq!(exact, None, "clarabel: infeasible");
                }
                other => panic!("clarabel: {other:?}"),
            }
        }
        assert!(solved > 50, "{solved}");
    }

    #[test]
    fn a_robot_passing_another_at_a_safe_distance_is_untouched_bit_for_bit() {
        let f = filter();
        // Side by side 0.8 m apart, both heading +x at full speed, turning a little.
        let (v, w) = (0.7, 0.123_456_789);
        let out = f.filter(
            RobotId(1),
            [0.0, 0.0, 0.0],
            v,
            w,
            &[at(1, [0.0, 0.0, 0.0]), at(2, [0.3, 0.8, 0.0])],
        );
        assert_eq!(out.action, SafetyAction::Clear);
        assert_eq!(
            (out.v.to_bits(), out.w.to_bits()),
            (v.to_bits(), w.to_bits())
        );
        assert_eq!(out.around.len(), 1);
        // A robot outside the sensing radius is not considered.
        let far = f.filter(RobotId(1), [0.0; 3], v, w, &[at(3, [1.01, 0.0, 0.0])]);
        assert_eq!((far.around.len(), far.action), (0, SafetyAction::Clear));
    }

    /// Two unicycles (2) driven head-on at full speed by their nominal command, each through
    /// its own filter, integrated finely over each zero-order-hold sample.
    fn head_on(f: &SafetyFilter, gap: f64, offset: f64) -> (f64, [[f64; 3]; 2]) {
        let ts = 0.05;
        let mut p = [[0.0, 0.0, 0.0], [gap, offset, std::f64::consts::PI]];
        let mut min_sep = f64::INFINITY;
        for _ in 0..400 {
            let frame = [at(1, p[0]), at(2, p[1])];
            let cmds: Vec<Filtered> = (0..2)
                .map(|i| f.filter(RobotId(i as u16 + 1), p[i], 0.7, 0.0, &frame))
                .collect();
            for (pi, c) in p.iter_mut().zip(&cmds) {
                assert_ne!(c.action, SafetyAction::Stopped, "{pi:?}");
                let sub = 100;
                for _ in 0..sub {
                    pi[0] += c.v * pi[2].cos() * ts / sub as f64;
                    pi[1] += c.v * pi[2].sin() * ts / sub as f64;
                    pi[2] += c.w * ts / sub as f64;
                }
            }
            let sep = (p[0][0] - p[1][0]).hypot(p[0][1] - p[1][1]) - 2.0 * f.barrier.radius;
            min_sep = min_sep.min(sep);
        }
        (min_sep, p)
    }

    #[test]
    fn two_robots_driven_head_on_stop_short_of_contact() {
        let f = filter();
        let margin = f.barrier.d_s - 2.0 * f.barrier.radius - 2.0 * f.barrier.l;
        for offset in [0.0, 0.05, 0.2] {
            let (min_sep, end) = head_on(&f, 3.0, offset);
            // Never in contact, and the margin kept (the points' distance bounds the bodies').
            assert!(min_sep >= margin - 1e-3, "offset {offset}: {min_sep}");
            // And they did drive towards each other: from 2.646 m apart to near the margin.
            assert!(min_sep < 0.5, "offset {offset}: {min_sep} {end:?}");
        }
        // Without the filter the same drive goes through: the oracle sees the contact.
        let mut p = [0.0f64, 3.0];
        let mut min_sep = f64::INFINITY;
        for _ in 0..400 {
            p[0] += 0.7 * 0.05;
            p[1] -= 0.7 * 0.05;
            min_sep = min_sep.min((p[1] - p[0]).abs() - 2.0 * 0.177);
        }
        assert!(min_sep < 0.0);
    }

    #[test]
    fn the_two_shares_of_a_pair_add_up_to_its_budget_and_a_follower_is_not_held_back() {
        let f = filter();
        let mut rng = SplitMix64::new(8);
        let r = |rng: &mut SplitMix64, s: f64| (2.0 * rng.uniform() - 1.0) * s;
        for _ in 0..200 {
            let now = [
                at(1, [r(&mut rng, 0.2), r(&mut rng, 0.2), r(&mut rng, 3.0)]),
                at(
                    2,
                    [0.5 + r(&mut rng, 0.2), r(&mut rng, 0.2), r(&mut rng, 3.0)],
                ),
            ];
            let before: Vec<FramePose> = now
                .iter()
                .map(|p| {
                    at(
                        p.robot.0,
                        [p.x - r(&mut rng, 0.04), p.y - r(&mut rng, 0.04), p.theta],
                    )
                })
                .collect();
            let pose = |p: &FramePose| [p.x, p.y, p.theta];
            let share = |i: usize, j: usize| {
                let prev = Previous {
                    pose: pose(&before[i]),
                    around: &before[j..=j],
                    ts: 0.05,
                };
                let (planes, _, _) =
                    f.barrier_planes(now[i].robot, pose(&now[i]), &now[j..=j], Some(&prev));
                planes[0]
            };
            let (a, b) = (share(0, 1), share(1, 0));
            let xi = point_ahead(pose(&now[0]), f.barrier.l);
            let xj = point_ahead(pose(&now[1]), f.barrier.l);
            let h = f.barrier.h([xi[0] - xj[0], xi[1] - xj[1]]);
            // Robot 1's share bounds -2 d^T u_1, robot 2's 2 d^T u_2 (its d is -d): together
            // the pair's -2 d^T (u_1 - u_2) <= 2 k h, whatever the frames said.
            assert!(
                (a.b + b.b - 2.0 * f.barrier.k * h).abs() < 1e-9,
                "{a:?} {b:?}"
            );
            assert_eq!(a.a, [-b.a[0], -b.a[1]]);
        }
        // Robot 2 follows robot 1 along +x, 0.55 m behind, both at 0.5 m/s over the last
        // sample: the even split slows the follower, the split by their motion does not.
        let (lead, follow) = ([0.55, 0.0, 0.0], [0.0, 0.0, 0.0]);
        let step = 0.5 * 0.05;
        let frame = [at(1, lead), at(2, follow)];
        let before = [at(1, [lead[0] - step, 0.0, 0.0])];
        let even = f.filter(RobotId(2), follow, 0.7, 0.0, &frame);
        assert_eq!(even.action, SafetyAction::Adjusted);
        let prev = Previous {
            pose: [follow[0] - step, 0.0, 0.0],
            around: &before,
            ts: 0.05,
        };
        let split = f.filter_after(RobotId(2), follow, 0.7, 0.0, &frame, Some(&prev));
        assert_eq!(split.action, SafetyAction::Clear);
    }

    #[test]
    fn a_boxed_in_robot_stops() {
        let f = filter();
        // Robot 1 between two robots, both already inside D_s of its point: moving away from
        // one means moving towards the other.
        let frame = [
            at(1, [0.0, 0.0, 0.0]),
            at(2, [0.40, 0.0, std::f64::consts::PI]),
            at(3, [-0.40, 0.0, 0.0]),
        ];
        let out = f.filter(RobotId(1), [0.0, 0.0, 0.0], 0.3, 0.0, &frame);
        assert_eq!(out.action, SafetyAction::Stopped);
        assert_eq!((out.v, out.w), (0.0, 0.0));
        assert_eq!(out.around.len(), 2);
        // Coincident points: no direction helps.
        let same = f.filter(RobotId(1), [0.0; 3], 0.3, 0.0, &[at(2, [0.0; 3])]);
        assert_eq!(same.action, SafetyAction::Stopped);
    }

    #[test]
    fn an_adjusted_command_keeps_its_half_and_the_limits() {
        let f = filter();
        let mut rng = SplitMix64::new(3);
        let mut adjusted = 0;
        for _ in 0..500 {
            let pose = [0.0, 0.0, rng.uniform() * 6.0 - 3.0];
            let other = [
                rng.uniform() * 1.4 - 0.7,
                rng.uniform() * 1.4 - 0.7,
                rng.uniform() * 6.0 - 3.0,
            ];
            let (v, w) = (
                rng.uniform() * 1.4 - 0.7,
                (2.0 * rng.uniform() - 1.0) * W_MAX,
            );
            let out = f.filter(RobotId(1), pose, v, w, &[at(2, other)]);
            if out.action == SafetyAction::Adjusted {
                adjusted += 1;
                assert!(out.v.abs() <= f.v_max && out.w.abs() <= f.w_max);
                let (planes, _, _) = f.barrier_planes(RobotId(1), pose, &[at(2, other)], None);
                let u = point_velocity(pose[2], out.v, out.w, f.barrier.l);
                assert!(planes.iter().all(|p| p.holds(u)), "{pose:?} {other:?}");
            }
        }
        assert!(adjusted > 20, "{adjusted}");
    }
}
