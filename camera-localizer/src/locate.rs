//! Robot poses from detections: each corner's ray meets the plane of the tag's height (the
//! height correction), the centre is the mean of the four floor points, the heading the tag's
//! +x axis in W, then the tag's mounting offset is removed. Sans-IO: detections and times in,
//! poses and findings out.

use crate::config::RobotTag;
use crate::detect::TagDetection;
use crate::model::{Extrinsics, Intrinsics};
use crate::tag;
use interfaces::angle::wrap;
use serde::Serialize;
use std::collections::BTreeMap;

/// A robot's pose from one frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobotPose {
    pub robot: u16,
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    /// In [0, 1]: the decision margin (100 and above count fully) times how square the mapped
    /// tag is (1 for a perfect square, 0 at the tolerance).
    pub quality: f64,
}

/// Something a frame says besides the poses.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Finding {
    /// The robot's tag is not in the frame.
    NotSeen { robot: u16, tag: u32 },
    /// The robot's tag is in the frame more than once: refused, no pose.
    Duplicate { robot: u16, tag: u32, count: usize },
    /// The tag's mapped sides deviate from its size by more than the tolerance: refused.
    NotSquare {
        robot: u16,
        tag: u32,
        deviation: f64,
    },
    /// The pose is further from the last believed one than the robot could have moved.
    Jump {
        robot: u16,
        distance: f64,
        allowed: f64,
    },
}

impl Finding {
    pub fn robot(&self) -> u16 {
        match self {
            Finding::NotSeen { robot, .. }
            | Finding::Duplicate { robot, .. }
            | Finding::NotSquare { robot, .. }
            | Finding::Jump { robot, .. } => *robot,
        }
    }

    pub fn describe(&self) -> String {
        match self {
            Finding::NotSeen { robot, tag } => format!("robot {robot} not seen (tag {tag})"),
            Finding::Duplicate { robot, tag, count } => {
                format!("tag {tag} of robot {robot} seen {count} times in one frame: refused")
            }
            Finding::NotSquare {
                robot,
                tag,
                deviation,
            } => format!(
                "tag {tag} of robot {robot} maps to a quad whose sides are off by {:.1} %: refused (wrong height or size, or a mis-decode)",
                deviation * 100.0
            ),
            Finding::Jump {
                robot,
                distance,
                allowed,
            } => format!(
                "robot {robot} jumped {distance:.3} m between frames (it can move {allowed:.3} m): held back until it repeats"
            ),
        }
    }
}

/// One frame's poses and findings.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Located {
    pub poses: Vec<RobotPose>,
    pub findings: Vec<Finding>,
}

/// The floor points (x, y) of a detection's corners on the plane z = `height`.
pub fn on_plane(
    k: &Intrinsics,
    e: &Extrinsics,
    d: &TagDetection,
    height: f64,
) -> Option<[[f64; 2]; 4]> {
    let mut q = [[0.0; 2]; 4];
    for (i, c) in d.corners.iter().enumerate() {
        q[i] = e.on_plane(k, *c, height)?;
    }
    Some(q)
}

/// Largest relative deviation of the quad's four sides and two diagonals from a square of
/// side `size`.
fn square_deviation(q: &[[f64; 2]; 4], size: f64) -> f64 {
    let d = |a: [f64; 2], b: [f64; 2]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
    let mut dev: f64 = 0.0;
    for i in 0..4 {
        dev = dev.max((d(q[i], q[(i + 1) % 4]) / size - 1.0).abs());
    }
    for i in 0..2 {
        dev = dev.max((d(q[i], q[i + 2]) / (size * std::f64::consts::SQRT_2) - 1.0).abs());
    }
    dev
}

/// The poses of the robots in `robots` from one frame's detections.
pub fn locate(
    k: &Intrinsics,
    e: &Extrinsics,
    robots: &[RobotTag],
    detections: &[TagDetection],
    square_tolerance: f64,
) -> Located {
    let mut out = Located::default();
    for r in robots {
        let mine: Vec<&TagDetection> = detections.iter().filter(|d| d.id == r.tag).collect();
        let d = match mine.as_slice() {
            [] => {
                out.findings.push(Finding::NotSeen {
                    robot: r.id,
                    tag: r.tag,
                });
                continue;
            }
            [d] => *d,
            many => {
                out.findings.push(Finding::Duplicate {
                    robot: r.id,
                    tag: r.tag,
                    count: many.len(),
                });
                continue;
            }
        };
        let Some(q) = on_plane(k, e, d, r.height) else {
            out.findings.push(Finding::NotSquare {
                robot: r.id,
                tag: r.tag,
                deviation: f64::INFINITY,
            });
            continue;
        };
        let deviation = square_deviation(&q, r.size);
        if deviation.is_nan() || deviation > square_tolerance {
            out.findings.push(Finding::NotSquare {
                robot: r.id,
                tag: r.tag,
                deviation,
            });
            continue;
        }
        let (c, heading) = tag::centre_and_heading(&q);
        let theta = wrap(heading - r.yaw);
        // The tag centre is at `offset` in the robot frame.
        let (s, co) = theta.sin_cos();
        let x = c[0] - (co * r.offset[0] - s * r.offset[1]);
        let y = c[1] - (s * r.offset[0] + co * r.offset[1]);
        let quality = (f64::from(d.margin) / 100.0).clamp(0.0, 1.0)
            * (1.0 - deviation / square_tolerance.max(1e-9)).clamp(0.0, 1.0);
        out.poses.push(RobotPose {
            robot: r.id,
            x,
            y,
            theta,
            quality,
        });
    }
    out
}

/// Holds back poses that jump further than a robot can move, until the new position repeats
/// `confirm` frames in a row (a robot picked up and put down elsewhere is believed then).
#[derive(Debug, Clone)]
pub struct JumpGate {
    max_speed: f64,
    confirm: u32,
    /// robot -> (time, x, y) of the last believed pose
    last: BTreeMap<u16, (f64, f64, f64)>,
    /// robot -> (time, x, y, count) of a jumped-to track
    pending: BTreeMap<u16, (f64, f64, f64, u32)>,
}

impl JumpGate {
    pub fn new(max_speed: f64, confirm: u32) -> JumpGate {
        JumpGate {
            max_speed,
            confirm,
            last: BTreeMap::new(),
            pending: BTreeMap::new(),
        }
    }

    /// Whether the pose at time `t` (s) is believed; a jump is returned as a finding.
    pub fn admit(&mut self, t: f64, p: &RobotPose) -> Result<(), Finding> {
        // Slack for the localiser's own noise and for stamps that jitter.
        const SLACK_M: f64 = 0.05;
        let dist = |x0: f64, y0: f64| ((p.x - x0).powi(2) + (p.y - y0).powi(2)).sqrt();
        let reach = |t0: f64| self.max_speed * (t - t0).max(0.0) + SLACK_M;
        let Some(&(t0, x0, y0)) = self.last.get(&p.robot) else {
            self.last.insert(p.robot, (t, p.x, p.y));
            return Ok(());
        };
        let distance = dist(x0, y0);
        let allowed = reach(t0);
        if distance <= allowed {
            self.pending.remove(&p.robot);
            self.last.insert(p.robot, (t, p.x, p.y));
            return Ok(());
        }
        // A jumped-to track that goes on consistently (as fast as a robot can) is believed
        // after `confirm` frames; one that does not starts again.
        let count = match self.pending.get(&p.robot) {
            Some(&(tp, xp, yp, n)) if dist(xp, yp) <= reach(tp) => n + 1,
            _ => 1,
        };
        if count >= self.confirm {
            self.pending.remove(&p.robot);
            self.last.insert(p.robot, (t, p.x, p.y));
            return Ok(());
        }
        self.pending.insert(p.robot, (t, p.x, p.y, count));
        Err(Finding::Jump {
            robot: p.robot,
            distance,
            allowed,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(x: f64) -> RobotPose {
        RobotPose {
            robot: 1,
            x,
            y: 0.0,
            theta: 0.0,
            quality: 1.0,
        }
    }

    #[test]
    fn a_jump_is_held_back_until_it_repeats() {
        let mut g = JumpGate::new(1.0, 3);
        assert!(g.admit(0.0, &pose(0.0)).is_ok());
        assert!(g.admit(0.1, &pose(0.1)).is_ok());
        assert!(matches!(
            g.admit(0.2, &pose(2.0)),
            Err(Finding::Jump { .. })
        ));
        // A single outlier does not move the believed pose.
        assert!(g.admit(0.3, &pose(0.2)).is_ok());
        for (i, t) in [0.4, 0.5].iter().enumerate() {
            assert!(g.admit(*t, &pose(3.0)).is_err(), "frame {i}");
        }
        assert!(g.admit(0.6, &pose(3.0)).is_ok());
        assert!(g.admit(0.7, &pose(3.05)).is_ok());
        // A robot carried away and moving on is believed after three frames too.
        for (i, x) in [6.0, 6.1, 6.2].iter().enumerate() {
            assert_eq!(
                g.admit(0.8 + 0.1 * i as f64, &pose(*x)).is_ok(),
                i == 2,
                "frame {i}"
            );
        }
    }
}
