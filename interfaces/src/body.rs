//! Robots have bodies: discs of `[robot_body] radius` around their poses. The separation of two
//! robots is their centre distance minus two radii (negative: the bodies overlap, a contact).
//! The lockstep lab, the report of a recording, the live table and the viewer all measure it
//! with [`Tally`], so that a figure means the same wherever it is shown.
//!
//! Also the geometry the safety filter and the validator share: the point a projection
//! distance l ahead of the axle (the near-identity diffeomorphism of Wang, Ames and Egerstedt
//! 2017), its velocity under (v, w), and where a barrier constraint on it can bind.

use crate::config::Scenario;

/// Centre distance minus two radii.
pub fn separation(a: [f64; 2], b: [f64; 2], radius: f64) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1]) - 2.0 * radius
}

/// The closest pair of one instant: (separation, index a, index b), a < b; None with fewer
/// than two robots. Also marks, per robot, whether its body touches another's.
pub fn closest(
    positions: &[[f64; 2]],
    radius: f64,
    contact: &mut Vec<bool>,
) -> Option<(f64, usize, usize)> {
    contact.clear();
    contact.resize(positions.len(), false);
    let mut best: Option<(f64, usize, usize)> = None;
    for a in 0..positions.len() {
        for b in a + 1..positions.len() {
            let s = separation(positions[a], positions[b], radius);
            if s < 0.0 {
                contact[a] = true;
                contact[b] = true;
            }
            if best.is_none_or(|(m, _, _)| s < m) {
                best = Some((s, a, b));
            }
        }
    }
    best
}

/// The separation figures of a run, gathered one instant at a time.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Separation {
    /// The smallest separation over the run (m); None with fewer than two robots or no step.
    pub min: Option<f64>,
    /// Where it was: (step index, robot index a, robot index b), in the order given.
    pub at: Option<(usize, usize, usize)>,
    /// Robot-steps in contact: summed over steps, the robots whose body overlaps another's.
    pub contact_robot_steps: u64,
    /// Steps with at least one contact.
    pub contact_steps: u64,
}

/// Accumulates [`Separation`] over the steps of a run.
#[derive(Debug, Clone)]
pub struct Tally {
    radius: f64,
    step: usize,
    sep: Separation,
    contact: Vec<bool>,
}

impl Tally {
    pub fn new(radius: f64) -> Tally {
        Tally {
            radius,
            step: 0,
            sep: Separation {
                min: None,
                at: None,
                contact_robot_steps: 0,
                contact_steps: 0,
            },
            contact: Vec::new(),
        }
    }

    /// One instant: every robot's position (x, y). Returns which robots are in contact.
    pub fn add(&mut self, positions: &[[f64; 2]]) -> &[bool] {
        if let Some((s, a, b)) = closest(positions, self.radius, &mut self.contact) {
            if self.sep.min.is_none_or(|m| s < m) {
                self.sep.min = Some(s);
                self.sep.at = Some((self.step, a, b));
            }
            let n = self.contact.iter().filter(|c| **c).count() as u64;
            self.sep.contact_robot_steps += n;
            self.sep.contact_steps += u64::from(n > 0);
        }
        self.step += 1;
        &self.contact
    }

    pub fn result(&self) -> Separation {
        self.sep
    }
}

/// Separation of per-robot series of positions (`xs[robot][step]`, `ys[robot][step]`, all of
/// one length).
pub fn of_series(xs: &[&[f64]], ys: &[&[f64]], radius: f64) -> Separation {
    let steps = xs.iter().map(|x| x.len()).min().unwrap_or(0);
    let mut t = Tally::new(radius);
    let mut p = vec![[0.0; 2]; xs.len()];
    for k in 0..steps {
        for (r, q) in p.iter_mut().enumerate() {
            *q = [xs[r][k], ys[r][k]];
        }
        t.add(&p);
    }
    t.result()
}

/// The point l ahead of the axle: xi = p + l [cos theta, sin theta].
pub fn point_ahead(pose: [f64; 3], l: f64) -> [f64; 2] {
    [pose[0] + l * pose[2].cos(), pose[1] + l * pose[2].sin()]
}

/// The point's velocity under (v, w): xi' = v [cos, sin] + l w [-sin, cos].
pub fn point_velocity(theta: f64, v: f64, w: f64, l: f64) -> [f64; 2] {
    let (s, c) = theta.sin_cos();
    [v * c - l * w * s, v * s + l * w * c]
}

/// The barrier's geometry of a scenario: D_s, the distance the filter keeps between two
/// points, and its rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Barrier {
    /// Body radius r (m).
    pub radius: f64,
    /// Projection distance l (m).
    pub l: f64,
    /// D_s = 2 r + margin + 2 l: points this far apart keep the bodies `margin` apart
    /// (||p_i - p_j|| >= ||xi_i - xi_j|| - 2 l).
    pub d_s: f64,
    /// The rate k = alpha / (2 T_s) of robot i's half of each pair's condition,
    /// -2 (xi_i - xi_j)^T u_i <= k h_ij.
    pub k: f64,
    /// The fastest the point moves within the base's limits: sqrt(v_max^2 + (l w_max)^2).
    pub point_speed: f64,
}

impl Barrier {
    pub fn of(s: &Scenario) -> Barrier {
        Barrier::new(
            [s.robot_body.radius.get(), s.robot_body.margin.get()],
            s.safety.projection.get(),
            s.safety.alpha.get(),
            s.sampling_period.get(),
            [s.limits.v_max.get(), s.limits.w_max.get()],
        )
    }

    /// From [radius, margin], l, alpha, T_s and [v_max, w_max].
    pub fn new(body: [f64; 2], l: f64, alpha: f64, ts: f64, limits: [f64; 2]) -> Barrier {
        Barrier {
            radius: body[0],
            l,
            d_s: 2.0 * body[0] + body[1] + 2.0 * l,
            k: alpha / (2.0 * ts),
            point_speed: limits[0].hypot(l * limits[1]),
        }
    }

    /// h_ij = ||xi_i - xi_j||^2 - D_s^2.
    pub fn h(&self, d: [f64; 2]) -> f64 {
        d[0] * d[0] + d[1] * d[1] - self.d_s * self.d_s
    }

    /// Whether robot i's half of the pair's condition holds at its point velocity u:
    /// -2 d^T u <= k h, d = xi_i - xi_j.
    pub fn holds(&self, d: [f64; 2], u: [f64; 2]) -> bool {
        -2.0 * (d[0] * u[0] + d[1] * u[1]) <= self.k * self.h(d)
    }

    /// The point distance beyond which the condition holds at any speed `speed`: the root of
    /// k (rho^2 - D_s^2) = 2 rho speed.
    pub fn reach_at(&self, speed: f64) -> f64 {
        (speed + (speed * speed + self.k * self.k * self.d_s * self.d_s).sqrt()) / self.k
    }

    /// The centre distance inside which a constraint can bind within the base's limits (the
    /// points are within 2 l of the centres): the sensing radius must be at least this.
    pub fn sensing_needed(&self) -> f64 {
        self.reach_at(self.point_speed) + 2.0 * self.l
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tally_counts_robot_steps_in_contact_and_finds_the_closest_pair() {
        let mut t = Tally::new(0.5);
        // Robots 0 and 1 touch (0.9 < 1.0), robot 2 is clear.
        t.add(&[[0.0, 0.0], [0.9, 0.0], [5.0, 0.0]]);
        // Nobody touches; 1 and 2 are 0.1 apart.
        t.add(&[[0.0, 0.0], [3.0, 0.0], [4.1, 0.0]]);
        let s = t.result();
        assert_eq!(s.contact_robot_steps, 2);
        assert_eq!(s.contact_steps, 1);
        assert!((s.min.unwrap() + 0.1).abs() < 1e-12);
        assert_eq!(s.at, Some((0, 0, 1)));
        // One robot: no pair, no figure.
        assert_eq!(of_series(&[&[0.0]], &[&[0.0]], 0.2).min, None);
    }

    #[test]
    fn the_reach_is_where_the_condition_starts_to_hold() {
        let b = Barrier {
            radius: 0.177,
            l: 0.05,
            d_s: 0.504,
            k: 10.0,
            point_speed: 0.7,
        };
        let rho = b.reach_at(0.7);
        // Heading straight at the other point at full speed: binding just inside, free outside.
        let at = |r: f64| b.holds([r, 0.0], [-0.7, 0.0]);
        assert!(at(rho + 1e-9) && !at(rho - 1e-9), "{rho}");
        assert!((b.k * (rho * rho - b.d_s * b.d_s) - 2.0 * rho * 0.7).abs() < 1e-12);
    }
}
