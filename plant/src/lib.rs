//! The plant: the unicycle (2), x' = v cos(theta), y' = v sin(theta), theta' = w + f_d,
//! integrated exactly over one sample with (v, w + f_d) held, and the virtual robot (1), the same
//! model without disturbance. The lockstep world and the simulated bases both step a
//! [`SimRobot`], so a stepped run over real processes integrates exactly what lockstep does.

use interfaces::angle::wrap;
use interfaces::config::{Disturbance, Scenario};
use interfaces::RobotId;

/// A planar pose (x, y, theta), theta in (-pi, pi].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose2 {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
}

/// One exact step of the unicycle with constant linear velocity `v` and turn rate `omega` over
/// `dt`: an arc of radius v / omega, or a straight segment when omega is (numerically) zero.
pub fn unicycle_step(p: Pose2, v: f64, omega: f64, dt: f64) -> Pose2 {
    let dth = omega * dt;
    let (x, y) = if dth.abs() < 1e-9 {
        // Second-order expansion of the arc, exact to rounding for |dth| < 1e-9.
        let mid = p.theta + 0.5 * dth;
        (p.x + v * dt * mid.cos(), p.y + v * dt * mid.sin())
    } else {
        let r = v / omega;
        (
            p.x + r * ((p.theta + dth).sin() - p.theta.sin()),
            p.y - r * ((p.theta + dth).cos() - p.theta.cos()),
        )
    };
    Pose2 {
        x,
        y,
        theta: wrap(p.theta + dth),
    }
}

/// A robot of (2): its pose, stepped with the commanded (v_a, w_a) and the disturbance f_d.
#[derive(Debug, Clone)]
pub struct Unicycle {
    pub pose: Pose2,
}

impl Unicycle {
    pub fn new(pose: Pose2) -> Unicycle {
        Unicycle { pose }
    }

    /// Eq. (2) over one sample: (v_a, w_a + f_d) held for `dt`.
    pub fn step(&mut self, v_a: f64, w_a: f64, f_d: f64, dt: f64) {
        self.pose = unicycle_step(self.pose, v_a, w_a + f_d, dt);
    }
}

/// A virtual robot (VMR) of (1), moving with constant (v_v, w_v).
#[derive(Debug, Clone)]
pub struct VirtualRobot {
    pub pose: Pose2,
    pub v: f64,
    pub w: f64,
}

impl VirtualRobot {
    /// Eq. (1) over one sample.
    pub fn step(&mut self, dt: f64) {
        self.pose = unicycle_step(self.pose, self.v, self.w, dt);
    }
}

impl VirtualRobot {
    /// Robot `index`'s VMR of a scenario at step 0: its `vmr_start`, moving with the reference
    /// velocities (v_v, w_v).
    pub fn of_scenario(s: &Scenario, index: usize) -> VirtualRobot {
        let (v, w) = s.reference.velocities();
        let [x, y, th] = s.robots[index].vmr_start.map(|x| x.get());
        VirtualRobot {
            pose: Pose2 {
                x,
                y,
                theta: wrap(th),
            },
            v,
            w,
        }
    }
}

/// Robot `index`'s start pose in a scenario: its VMR start plus its start offset.
pub fn start_pose(s: &Scenario, index: usize) -> Pose2 {
    let v = VirtualRobot::of_scenario(s, index).pose;
    let [dx, dy, dth] = s.robots[index].start_offset.map(|x| x.get());
    Pose2 {
        x: v.x + dx,
        y: v.y + dy,
        theta: wrap(v.theta + dth),
    }
}

/// A simulated robot of a scenario: the unicycle (2) from its start pose, stepped one sample at
/// a time with the scenario's disturbance f_d(k) on the turn rate.
#[derive(Debug, Clone)]
pub struct SimRobot {
    pub id: RobotId,
    pub body: Unicycle,
    disturbance: Disturbance,
    ts: f64,
}

impl SimRobot {
    pub fn new(id: RobotId, pose: Pose2, disturbance: Disturbance, ts: f64) -> SimRobot {
        SimRobot {
            id,
            body: Unicycle::new(pose),
            disturbance,
            ts,
        }
    }

    pub fn of_scenario(s: &Scenario, index: usize) -> SimRobot {
        SimRobot::new(
            s.robots[index].id,
            start_pose(s, index),
            s.robots[index].disturbance.clone(),
            s.sampling_period.get(),
        )
    }

    pub fn pose(&self) -> Pose2 {
        self.body.pose
    }

    pub fn ts(&self) -> f64 {
        self.ts
    }

    /// f_d(k) of the scenario.
    pub fn f_d(&self, k: u64) -> f64 {
        self.disturbance.at(k)
    }

    /// Sample k of (2): the command (v_a, w_a) held for Ts with the disturbance f_d(k).
    pub fn step(&mut self, k: u64, v_a: f64, w_a: f64) {
        let f_d = self.f_d(k);
        self.body.step(v_a, w_a, f_d, self.ts);
    }

    /// Continuous time (real-time bases): (v_a, w_a + f_d) held for `dt` seconds.
    pub fn advance(&mut self, dt: f64, v_a: f64, w_a: f64, f_d: f64) {
        self.body.step(v_a, w_a, f_d, dt);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn a_full_circle_comes_back() {
        // v = 4 pi / 25, w = 2 pi / 25: radius 2, period 25 s = 500 samples of 0.05 s.
        let start = Pose2 {
            x: 3.0,
            y: 1.0,
            theta: PI / 2.0,
        };
        let mut vmr = VirtualRobot {
            pose: start,
            v: 4.0 * PI / 25.0,
            w: 2.0 * PI / 25.0,
        };
        for k in 0..500 {
            vmr.step(0.05);
            let r = (vmr.pose.x - 1.0).hypot(vmr.pose.y - 1.0);
            assert!((r - 2.0).abs() < 1e-12, "radius {r} at step {k}");
        }
        assert!((vmr.pose.x - 3.0).abs() < 1e-10 && (vmr.pose.y - 1.0).abs() < 1e-10);
        assert!((wrap(vmr.pose.theta - PI / 2.0)).abs() < 1e-10);
    }

    #[test]
    fn straight_and_disturbed_motion() {
        let mut r = Unicycle::new(Pose2 {
            x: 0.0,
            y: 0.0,
            theta: 0.0,
        });
        r.step(0.5, 0.0, 0.0, 2.0);
        assert!((r.pose.x - 1.0).abs() < 1e-15 && r.pose.y.abs() < 1e-15);
        // A disturbance turns a robot commanded straight: w_a = 0, f_d = 0.2 for 1 s.
        let mut d = Unicycle::new(Pose2 {
            x: 0.0,
            y: 0.0,
            theta: 0.0,
        });
        d.step(0.5, 0.0, 0.2, 1.0);
        assert!((d.pose.theta - 0.2).abs() < 1e-15);
        assert!((d.pose.x - 0.5 / 0.2 * 0.2f64.sin()).abs() < 1e-15);
        // Tiny turn rates match the arc formula's limit.
        let a = unicycle_step(
            Pose2 {
                x: 0.0,
                y: 0.0,
                theta: 1.0,
            },
            1.0,
            1e-12,
            1.0,
        );
        assert!((a.x - 1f64.cos()).abs() < 1e-12 && (a.y - 1f64.sin()).abs() < 1e-12);
    }
}
