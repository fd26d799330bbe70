//! The face's samples: keys, payloads, attachments and tokens for the stack's messages.

use interfaces::msg::{Command, Odom, Pose};
use interfaces::telemetry::{ComponentState, Heartbeat, Status};
use interfaces::{Component, Header, RobotId, Sender, Stamp};
use ros2::face::{predicted_poses, Face, FaceSettings};
use ros2::msg::{self, Message};
use ros2::types;

const ZID: &str = "1f2e3d4c5b6a79881726354453627180";

fn face() -> Face {
    Face::new(
        FaceSettings {
            domain: 3,
            prefix: "robot".into(),
            robots: vec![RobotId(1), RobotId(2)],
        },
        ZID,
    )
}

fn head(system: u16, component: Component, stamp: u64) -> Header {
    Header {
        stamp: Stamp(stamp),
        seq: 0,
        sender: Sender { system, component },
    }
}

#[test]
fn a_pose_goes_out_as_pose_stamped_and_tf() {
    let mut f = face();
    let p = Pose {
        header: head(0, Component::CameraLocalizer, 12_000_000_500),
        robot: RobotId(2),
        frame: 240,
        x: 1.5,
        y: -2.25,
        theta: 0.3,
        quality: 1.0,
    };
    let out = f.pose(&p, 99);
    assert_eq!(out.len(), 2);
    assert_eq!(
        out[0].key,
        format!(
            "3/robot2/pose/geometry_msgs::msg::dds_::PoseStamped_/{}",
            types::POSE_STAMPED.hash()
        )
    );
    let want = msg::PoseStamped {
        header: msg::Header {
            stamp: msg::Time {
                sec: 12,
                nanosec: 500,
            },
            frame_id: "world".into(),
        },
        pose: msg::Pose::planar(1.5, -2.25, 0.3),
    };
    assert_eq!(out[0].payload, want.to_cdr());
    assert!(out[1]
        .key
        .starts_with("3/tf/tf2_msgs::msg::dds_::TFMessage_/RIHS01_"));
    // The attachment: sequence 1 of each publisher, the time given, its own GID.
    for s in &out {
        assert_eq!(s.attachment[..8], 1i64.to_le_bytes());
        assert_eq!(s.attachment[8..16], 99i64.to_le_bytes());
    }
    assert_ne!(out[0].attachment[17..], out[1].attachment[17..]);
    assert_eq!(f.pose(&p, 100)[0].attachment[..8], 2i64.to_le_bytes());
    // A robot that is not of the fleet has no topic.
    let stray = Pose {
        robot: RobotId(9),
        ..p
    };
    assert!(f.pose(&stray, 101).is_empty());
}

#[test]
fn the_node_and_every_publisher_have_a_token() {
    let f = face();
    let t = f.tokens();
    // The node, 4 topics per robot, /tf, /formation_error, /diagnostics, the image.
    assert_eq!(t.len(), 1 + 2 * 4 + 4);
    assert_eq!(t[0], format!("@ros2_lv/3/{ZID}/0/0/NN/%/%/adrfc"));
    assert!(t.iter().any(|k| k.contains(
        "/MP/%/%/adrfc/%robot1%cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45bf16"
    )));
    // Entity ids are distinct.
    let ids: std::collections::BTreeSet<&str> = t[1..]
        .iter()
        .map(|k| k.split('/').nth(4).unwrap())
        .collect();
    assert_eq!(ids.len(), t.len() - 1);
    assert_eq!(f.keys().len(), t.len() - 1);
}

#[test]
fn odometry_commands_diagnostics_and_e_f() {
    let mut f = face();
    let o = Odom {
        header: head(1, Component::RobotBridge, 5),
        robot: RobotId(1),
        x: 0.5,
        y: 0.25,
        theta: 0.0,
        v: 0.2,
        w: 0.1,
        battery: 16.7,
        bumpers: 0,
        wheel_drops: 0,
        cliffs: 0,
    };
    let s = f.odom(&o, 1).unwrap();
    let want = msg::Odometry {
        header: msg::Header {
            stamp: msg::Time { sec: 0, nanosec: 5 },
            frame_id: "robot1/odom".into(),
        },
        child_frame_id: "robot1/base_link".into(),
        pose: msg::Pose::planar(0.5, 0.25, 0.0),
        pose_covariance: [0.0; 36],
        twist: msg::Twist::unicycle(0.2, 0.1),
        twist_covariance: [0.0; 36],
    };
    assert_eq!(s.payload, want.to_cdr());
    assert!(s
        .key
        .starts_with("3/robot1/odom/nav_msgs::msg::dds_::Odometry_/"));
    let c = Command {
        header: head(1, Component::Controller, 5),
        robot: RobotId(2),
        step: 3,
        v: 0.25,
        w: -0.5,
        valid_until: Stamp(9),
        session: 1,
    };
    let s = f.command(&c, 1).unwrap();
    assert_eq!(s.payload, msg::Twist::unicycle(0.25, -0.5).to_cdr());
    assert!(s.key.starts_with("3/robot2/cmd_vel/"));
    let e = f.formation_error(0.125, 1).unwrap();
    assert_eq!(e.payload, msg::Float64 { data: 0.125 }.to_cdr());
    // A heartbeat after a status: the counters become the status's values.
    f.status(&Status {
        header: head(1, Component::RobotBridge, 9),
        counters: [("latched".to_owned(), 1.0)].into_iter().collect(),
        links: Vec::new(),
    });
    let hb = Heartbeat {
        reason: "e-stop latched".into(),
        ..Heartbeat::new(
            Sender {
                system: 1,
                component: Component::RobotBridge,
            },
            ComponentState::Emergency,
        )
    };
    let d = f.heartbeat(&hb, 1).unwrap();
    let want = msg::DiagnosticArray {
        header: msg::Header::default(),
        status: vec![msg::DiagnosticStatus {
            level: msg::Level::Error,
            name: "robot-bridge-1".into(),
            message: "emergency: e-stop latched".into(),
            hardware_id: "robot1".into(),
            values: vec![
                ("armed".into(), "false".into()),
                ("uptime".into(), "0.0".into()),
                ("latched".into(), "1".into()),
            ],
        }],
    };
    assert_eq!(d.payload, want.to_cdr());
}

/// Eq. (3) forward, written out here: phi_e = R(theta_a) (V - A), theta_e = theta_v - theta_a
/// wrapped to (-pi, pi].
fn eq_3(vmr: [f64; 3], robot: [f64; 3]) -> [f64; 3] {
    let (dx, dy) = (vmr[0] - robot[0], vmr[1] - robot[1]);
    let (s, c) = robot[2].sin_cos();
    let mut th = (vmr[2] - robot[2]).rem_euclid(2.0 * std::f64::consts::PI);
    if th > std::f64::consts::PI {
        th -= 2.0 * std::f64::consts::PI;
    }
    [c * dx + s * dy, -s * dx + c * dy, th]
}

#[test]
fn predicted_poses_invert_eq_3() {
    let s = interfaces::config::Scenario::from_toml_str(
        include_str!("../../scenarios/paper.toml"),
        "paper.toml",
    )
    .unwrap();
    let ts = s.sampling_period.get();
    let vmr = plant::VirtualRobot::of_scenario(&s, 1);
    let phi_hat = [[0.1, -0.05, 0.2], [0.08, -0.04, 0.15], [0.0, 0.0, -3.0]];
    let poses = predicted_poses(vmr.clone(), ts, &phi_hat);
    let mut v = vmr;
    for (pose, phi) in poses.iter().zip(phi_hat) {
        let back = eq_3([v.pose.x, v.pose.y, v.pose.theta], *pose);
        for j in 0..3 {
            assert!((back[j] - phi[j]).abs() < 1e-12, "{back:?} vs {phi:?}");
        }
        v.step(ts);
    }
}
