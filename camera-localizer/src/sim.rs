//! The simulated camera's core, sans-IO: what frame k shows of a robot's true pose. The noise is
//! drawn from a generator seeded by (scenario seed, robot, frame), so a frame looks the same
//! whatever order or time the truths arrive in.

use interfaces::angle::wrap;
use interfaces::config::{CameraParams, Scenario};
use interfaces::faults::{Injector, Scheduled};
use interfaces::msg::{FaultKind, Pose};
use interfaces::{Component, Header, RobotId, Sender, Stamp};

/// The generator of the noise (one for the whole stack, in `interfaces`).
pub use interfaces::rng::SplitMix64;

fn quantise(x: f64, q: f64) -> f64 {
    if q > 0.0 {
        (x / q).round() * q
    } else {
        x
    }
}

/// The simulated camera.
#[derive(Debug, Clone)]
pub struct SimCamera {
    params: CameraParams,
    seed: u64,
    seq: u64,
    /// The scenario's `[faults]`: its camera dropout bursts.
    faults: Injector,
}

impl SimCamera {
    pub fn new(s: &Scenario) -> SimCamera {
        SimCamera {
            params: s.camera.clone(),
            seed: s.seed,
            seq: 0,
            faults: Injector::of(s),
        }
    }

    /// The camera dropout bursts of `[faults]` that start or end at frame k, as events.
    pub fn fault_events(&self, k: u64) -> Vec<Scheduled> {
        self.faults
            .scheduled_at(k)
            .into_iter()
            .filter(|f| {
                matches!(
                    f.kind,
                    FaultKind::CameraDropoutStart | FaultKind::CameraDropoutEnd
                )
            })
            .collect()
    }

    /// Seconds between a frame's capture and its poses' publication (real time).
    pub fn latency(&self) -> f64 {
        self.params.latency.get()
    }

    /// What frame k, captured at `stamp`, shows of `robot` at its true pose (x, y, theta):
    /// None when the pose is lost (dropout, or a dropout burst of `[faults]`).
    pub fn observe(
        &mut self,
        robot: RobotId,
        frame: u64,
        stamp: Stamp,
        truth: [f64; 3],
    ) -> Option<Pose> {
        let p = &self.params;
        let mut g = SplitMix64::new(
            self.seed ^ (u64::from(robot.0) << 48) ^ frame.wrapping_mul(0x2545_f491_4f6c_dd1d),
        );
        let lost = g.uniform() < p.dropout.get();
        let (nx, ny, nt) = (g.normal(), g.normal(), g.normal());
        if lost || self.faults.camera_dropout(robot, frame) {
            return None;
        }
        self.seq += 1;
        let x = quantise(truth[0] + p.noise_xy.get() * nx, p.quantum_xy.get());
        let y = quantise(truth[1] + p.noise_xy.get() * ny, p.quantum_xy.get());
        let theta = wrap(quantise(
            truth[2] + p.noise_theta.get() * nt,
            p.quantum_theta.get(),
        ));
        Some(Pose {
            header: Header {
                stamp,
                seq: self.seq,
                sender: Sender {
                    system: 0,
                    component: Component::CameraLocalizer,
                },
            },
            robot,
            frame,
            x,
            y,
            theta,
            quality: 1.0,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario() -> Scenario {
        Scenario::from_file(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenarios/paper.toml"
        ))
        .unwrap()
    }

    #[test]
    fn the_default_camera_is_exact() {
        let mut c = SimCamera::new(&scenario());
        let p = c
            .observe(RobotId(1), 7, Stamp(5), [0.1, -0.2, 3.0])
            .unwrap();
        assert_eq!((p.x, p.y, p.theta, p.frame), (0.1, -0.2, 3.0, 7));
    }

    #[test]
    fn noise_is_seeded_per_robot_and_frame_and_has_its_spread() {
        let mut s = scenario();
        s.camera.noise_xy = 0.01.into();
        s.camera.noise_theta = 0.02.into();
        let mut a = SimCamera::new(&s);
        let mut b = SimCamera::new(&s);
        // The same frame gives the same noise in any order.
        let a2 = a.observe(RobotId(2), 3, Stamp(0), [0.0; 3]).unwrap();
        let _ = b.observe(RobotId(1), 9, Stamp(0), [0.0; 3]);
        let b2 = b.observe(RobotId(2), 3, Stamp(0), [0.0; 3]).unwrap();
        assert_eq!((a2.x, a2.y, a2.theta), (b2.x, b2.y, b2.theta));
        // Sample standard deviations over many frames match the settings (4 sigma of the
        // estimator's own spread, sqrt(2/n) relative, for n = 20 000).
        let n = 20_000u64;
        let (mut sx, mut st) = (0.0, 0.0);
        for k in 0..n {
            let p = a.observe(RobotId(1), k, Stamp(0), [0.0; 3]).unwrap();
            sx += p.x * p.x;
            st += p.theta * p.theta;
        }
        let (dx, dt) = ((sx / n as f64).sqrt(), (st / n as f64).sqrt());
        let tol = 4.0 * (2.0 / n as f64).sqrt();
        assert!((dx / 0.01 - 1.0).abs() < tol, "{dx}");
        assert!((dt / 0.02 - 1.0).abs() < tol, "{dt}");
    }

    #[test]
    fn quantisation_and_dropout() {
        let mut s = scenario();
        s.camera.quantum_xy = 0.005.into();
        s.camera.dropout = 0.25.into();
        let mut c = SimCamera::new(&s);
        let mut lost = 0;
        let n = 4000;
        for k in 0..n {
            match c.observe(RobotId(1), k, Stamp(0), [0.1234, 0.0, 0.0]) {
                Some(p) => assert!((p.x - 0.125).abs() < 1e-12, "{}", p.x),
                None => lost += 1,
            }
        }
        // Binomial(4000, 0.25): mean 1000, sd 27.4; 5 sd either side.
        assert!((lost as f64 - 1000.0).abs() < 137.0, "{lost}");
    }
}
