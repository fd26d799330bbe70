//! `fleet up --camera rendered`: the simulated bases' true poses rendered through the paper
//! arena's camera and localised by the AprilTag pipeline, over Zenoh with the real binaries.

use e2e_tests::{bin, scenario_path, tmp, Net};
use interfaces::keys::{Keys, Stream};
use interfaces::msg::{CameraImage, Pose};
use interfaces::RobotId;
use std::collections::BTreeMap;
use std::process::Command as Process;

#[test]
fn a_stepped_run_through_the_rendered_camera_localises_every_robot_within_a_centimetre() {
    let steps = 60u64;
    let net = Net::new("rendered");
    let out = tmp("rendered");
    let camera =
        std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scenarios/camera/paper.toml");
    let o = Process::new(bin("fleet"))
        .arg("up")
        .arg(scenario_path())
        .args([
            "--out",
            out.to_str().unwrap(),
            "--no-rrd",
            "--clock",
            "stepped",
        ])
        .args(["--steps", &steps.to_string(), "--camera", "rendered"])
        .args(["--camera-config", camera.to_str().unwrap()])
        .args(net.args())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    // A run of 60 steps does not converge: only the run itself must be complete.
    let (report, rec) = e2e_tests::load_run(&scenario_path(), &out);
    assert_eq!(report.complete_steps, steps, "{stderr}");
    let keys = Keys::new(&net.namespace);
    let mut truths: BTreeMap<(RobotId, u64), Pose> = BTreeMap::new();
    let mut poses: Vec<Pose> = Vec::new();
    for m in &rec.messages {
        match keys.parse_robot(&m.topic) {
            Some((_, Stream::Truth)) => {
                let t: Pose = interfaces::codec::decode(&m.data).unwrap();
                truths.insert((t.robot, t.frame), t);
            }
            Some((_, Stream::Pose)) => poses.push(interfaces::codec::decode(&m.data).unwrap()),
            _ => {}
        }
    }
    assert_eq!(
        poses.len() as u64,
        4 * steps,
        "every robot in every frame\n{stderr}"
    );
    let (mut worst_pos, mut worst_ang) = (0.0f64, 0.0f64);
    let mut worst = String::new();
    for p in &poses {
        let t = &truths[&(p.robot, p.frame)];
        worst_pos = worst_pos.max(((p.x - t.x).powi(2) + (p.y - t.y).powi(2)).sqrt());
        let ang = interfaces::angle::wrap(p.theta - t.theta).abs();
        if ang > worst_ang {
            worst = format!(
                "robot {} frame {}: pose {p:?}, truth {t:?}",
                p.robot, p.frame
            );
        }
        worst_ang = worst_ang.max(ang);
        // Detected, not passed through: the quality is the detection's.
        assert!(p.quality > 0.0 && p.quality < 1.0, "{p:?}");
    }
    // Measured 2026-12-15: 0.61 mm and 0.735 degree (robot 3 near the image's edge, where the
    // wide lens squeezes its 0.24 m tag to about 35 px). The 640 x 480 accuracy goal (1 cm,
    // 0.5 degree) is checked in camera-localizer's tests; here the bound is 1 degree.
    eprintln!(
        "worst position {:.2} mm, heading {:.3} deg",
        worst_pos * 1e3,
        worst_ang.to_degrees()
    );
    assert!(worst_pos < 0.01, "worst position error {worst_pos} m");
    assert!(
        worst_ang < 1.0f64.to_radians(),
        "worst heading error {} deg ({worst})",
        worst_ang.to_degrees()
    );
    // Images at 1 Hz of frame time (3 s of frames), recorded as foxglove.CompressedImage,
    // with the four robots' tags outlined.
    let topic = keys.camera_image(0);
    let images: Vec<_> = rec.topic(&topic).collect();
    assert_eq!(images.len(), 3, "{stderr}");
    assert_eq!(
        images[0].schema.as_deref(),
        Some("foxglove.CompressedImage")
    );
    let img: CameraImage = interfaces::codec::decode(&images[0].data).unwrap();
    assert_eq!(
        (img.format.as_str(), img.width, img.height),
        ("png", 320, 240)
    );
    assert!(img.image_bytes().unwrap().starts_with(b"\x89PNG"));
    let robots: Vec<u16> = img
        .tags
        .iter()
        .filter_map(|t| t.robot.map(|r| r.0))
        .collect();
    assert_eq!(robots.len(), 4, "{:?}", img.tags);
}
