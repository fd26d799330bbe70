//! The AprilTag pipeline on rendered frames: calibration from floor tags, then robot tags at
//! several heights, headings all round and the arena's corners, localised within 1 cm and 0.5°.

use camera_localizer::calibrate::{calibrate, CalibrationError};
use camera_localizer::config::{Floor, FloorTag, RobotTag};
use camera_localizer::detect::{DetectorSettings, TagDetector};
use camera_localizer::frame::{Frame, FrameError, FrameSource, Gray, Raw};
use camera_localizer::locate::{locate, Finding};
use camera_localizer::model::{Extrinsics, Intrinsics};
use camera_localizer::render::{render, Look, Plate, Scene, TagObject};
use interfaces::angle::wrap;
use nalgebra::Vector3;

fn lens() -> Intrinsics {
    Intrinsics {
        width: 640,
        height: 480,
        fx: 420.0,
        fy: 421.5,
        cx: 319.2,
        cy: 241.3,
        dist: [-0.12, 0.03, 0.0005, -0.0004, 0.0],
    }
}

/// Slightly off the nadir and rolled, so no axis lines up with the pixels.
fn mount() -> Extrinsics {
    Extrinsics::look_at(
        Vector3::new(0.05, -0.03, 2.4),
        Vector3::new(0.0, 0.02, 0.0),
        Vector3::new(0.06, 1.0, 0.0),
    )
    .unwrap()
}

fn floor() -> Floor {
    let tags = [
        (100, -1.45, -1.05, 0.3),
        (101, 1.45, -1.05, 2.0),
        (102, 1.45, 1.0, -2.6),
        (103, -1.45, 1.0, -0.9),
        (104, 0.0, 1.1, 1.2),
    ]
    .map(|(id, x, y, yaw)| FloorTag {
        id,
        x,
        y,
        yaw,
        size: 0.14,
        height: 0.0,
    });
    Floor {
        tags: tags.to_vec(),
    }
}

fn floor_scene(f: &Floor) -> Scene {
    camera_localizer::rendered::scene(f, &[], &[])
}

fn detector() -> impl TagDetector {
    camera_localizer::detect::for_camera(&DetectorSettings::default(), &lens()).unwrap()
}

fn calibrated() -> Extrinsics {
    let k = lens();
    let f = floor();
    let g = render(
        &k,
        &mount(),
        &floor_scene(&f),
        &Look {
            noise: 1.0,
            ..Look::default()
        },
        7,
    )
    .unwrap();
    let dets = detector().detect(&g);
    calibrate(&k, &f, &[dets], 1.0)
        .expect("calibrates")
        .extrinsics()
}

fn robot(id: u16, height: f64) -> RobotTag {
    RobotTag {
        id,
        tag: u32::from(id),
        size: 0.14,
        height,
        offset: [0.0, 0.0],
        yaw: 0.0,
        plate_radius: 0.177,
    }
}

/// Renders the floor tags and one robot's plate and tag at (x, y, theta).
fn frame_with(r: &RobotTag, x: f64, y: f64, theta: f64, seed: u64) -> Gray {
    let mut s = floor_scene(&floor());
    let (sn, cs) = theta.sin_cos();
    let tx = x + cs * r.offset[0] - sn * r.offset[1];
    let ty = y + sn * r.offset[0] + cs * r.offset[1];
    s.plates.push(Plate {
        x,
        y,
        radius: r.plate_radius,
        height: r.height - 0.001,
    });
    s.tags.push(TagObject {
        id: r.tag,
        x: tx,
        y: ty,
        yaw: theta + r.yaw,
        size: r.size,
        height: r.height,
    });
    render(
        &lens(),
        &mount(),
        &s,
        &Look {
            noise: 1.5,
            ..Look::default()
        },
        seed,
    )
    .unwrap()
}

#[test]
fn calibration_recovers_the_mount() {
    let e = calibrated();
    let m = mount();
    assert!(
        (e.centre() - m.centre()).norm() < 0.01,
        "{:?} vs {:?}",
        e.centre(),
        m.centre()
    );
    let angle = nalgebra::Rotation3::from_matrix(&(e.rotation * m.rotation.transpose())).angle();
    assert!(angle < 0.2f64.to_radians(), "{angle}");
}

#[test]
fn robots_are_localised_within_a_centimetre_and_half_a_degree() {
    let k = lens();
    let e = calibrated();
    let mut d = detector();
    let (mut worst_pos, mut worst_ang, mut n) = (0.0f64, 0.0f64, 0);
    for (i, h) in [0.05, 0.25, 0.45].into_iter().enumerate() {
        let r = RobotTag {
            offset: [-0.03, 0.01],
            yaw: 0.2,
            ..robot(1 + i as u16, h)
        };
        for (x, y) in [
            (0.0, 0.0),
            (-1.05, -0.75),
            (1.05, -0.75),
            (1.05, 0.75),
            (-1.05, 0.75),
            (0.4, -0.2),
        ] {
            for j in 0..8 {
                let theta = wrap(-3.0 + j as f64 * std::f64::consts::TAU / 8.0 + 0.1 * i as f64);
                let g = frame_with(&r, x, y, theta, n);
                let dets = d.detect(&g);
                let out = locate(&k, &e, std::slice::from_ref(&r), &dets, 0.05);
                let p = out.poses.first().unwrap_or_else(|| {
                    panic!("robot at ({x}, {y}, {theta}) h {h}: {:?}", out.findings)
                });
                let pos = ((p.x - x).powi(2) + (p.y - y).powi(2)).sqrt();
                let ang = wrap(p.theta - theta).abs();
                worst_pos = worst_pos.max(pos);
                worst_ang = worst_ang.max(ang);
                n += 1;
            }
        }
    }
    eprintln!(
        "{n} poses: worst position {:.2} mm, worst heading {:.3} deg",
        worst_pos * 1e3,
        worst_ang.to_degrees()
    );
    assert!(worst_pos < 0.01, "{worst_pos}");
    assert!(
        worst_ang < 0.5f64.to_radians(),
        "{}",
        worst_ang.to_degrees()
    );
}

#[test]
fn the_height_correction_matters() {
    let k = lens();
    let e = calibrated();
    let r = robot(5, 0.45);
    let g = frame_with(&r, 1.05, 0.75, 0.4, 3);
    let dets = detector().detect(&g);
    let right = locate(&k, &e, std::slice::from_ref(&r), &dets, 0.05);
    let p = &right.poses[0];
    assert!(((p.x - 1.05).powi(2) + (p.y - 0.75).powi(2)).sqrt() < 0.01);
    // The same detection mapped to the floor (no correction) is off by r·h/(H − h), r the
    // distance from the camera's nadir, and its quad is too large: the square check refuses it.
    let flat = RobotTag {
        height: 0.0,
        ..r.clone()
    };
    let wrong = locate(&k, &e, std::slice::from_ref(&flat), &dets, 0.05);
    assert!(
        matches!(wrong.findings.as_slice(), [Finding::NotSquare { .. }]),
        "{wrong:?}"
    );
    let loose = locate(&k, &e, std::slice::from_ref(&flat), &dets, 1.0);
    let q = &loose.poses[0];
    let off = ((q.x - 1.05).powi(2) + (q.y - 0.75).powi(2)).sqrt();
    let c = mount().centre();
    let expected = ((1.05 - c.x).powi(2) + (0.75 - c.y).powi(2)).sqrt() * 0.45 / (c.z - 0.45);
    assert!(
        (off - expected).abs() < 0.01 && off > 0.25,
        "off {off}, expected {expected}"
    );
}

#[test]
fn a_counter_clockwise_turn_on_the_floor_increases_theta() {
    let k = lens();
    let e = calibrated();
    let r = robot(6, 0.25);
    let mut d = detector();
    let thetas: Vec<f64> = [0.0, 0.3, 0.6, 0.9]
        .iter()
        .map(|t| {
            locate(
                &k,
                &e,
                std::slice::from_ref(&r),
                &d.detect(&frame_with(&r, 0.3, 0.2, *t, 1)),
                0.05,
            )
            .poses[0]
                .theta
        })
        .collect();
    assert!(thetas.windows(2).all(|w| w[1] > w[0] + 0.25), "{thetas:?}");
}

#[test]
fn a_tag_mounted_turned_by_half_a_turn_is_corrected_by_its_yaw() {
    // A tag from a generator whose layout is turned by 180 degrees from AprilRobotics', fixed
    // with that generator's "right" edge forward: the detector sees the tag turned by π.
    let k = lens();
    let e = calibrated();
    let turned = RobotTag {
        yaw: std::f64::consts::PI,
        ..robot(8, 0.25)
    };
    let g = frame_with(&turned, 0.2, -0.3, 0.7, 4);
    let dets = detector().detect(&g);
    let as_is = locate(&k, &e, std::slice::from_ref(&robot(8, 0.25)), &dets, 0.05);
    assert!((wrap(as_is.poses[0].theta - 0.7).abs() - std::f64::consts::PI).abs() < 0.01);
    let fixed = locate(&k, &e, std::slice::from_ref(&turned), &dets, 0.05);
    assert!(
        wrap(fixed.poses[0].theta - 0.7).abs() < 0.5f64.to_radians(),
        "{fixed:?}"
    );
}

#[test]
fn a_tag_seen_twice_is_refused_and_reported() {
    let k = lens();
    let e = calibrated();
    let r = robot(7, 0.25);
    let mut s = floor_scene(&floor());
    for x in [-0.5, 0.5] {
        s.tags.push(TagObject {
            id: 7,
            x,
            y: 0.0,
            yaw: 0.0,
            size: 0.14,
            height: 0.25,
        });
    }
    let g = render(&k, &mount(), &s, &Look::default(), 2).unwrap();
    let out = locate(&k, &e, &[r], &detector().detect(&g), 0.05);
    assert!(out.poses.is_empty());
    assert_eq!(
        out.findings,
        vec![Finding::Duplicate {
            robot: 7,
            tag: 7,
            count: 2
        }]
    );
}

#[test]
fn blank_noisy_and_truncated_frames_give_no_detection_and_no_panic() {
    let mut d = detector();
    for level in [0u8, 128, 255] {
        assert!(d
            .detect(&Gray {
                width: 640,
                height: 480,
                data: vec![level; 640 * 480]
            })
            .is_empty());
    }
    let mut rng = interfaces::rng::SplitMix64::new(5);
    let noise: Vec<u8> = (0..640 * 480)
        .map(|_| (rng.next_u64() & 0xff) as u8)
        .collect();
    assert!(d
        .detect(&Gray {
            width: 640,
            height: 480,
            data: noise
        })
        .is_empty());
    // A buffer shorter than its size claims, and frames too small to hold a tag.
    assert!(d
        .detect(&Gray {
            width: 640,
            height: 480,
            data: vec![0; 1000]
        })
        .is_empty());
    assert!(d
        .detect(&Gray {
            width: 1,
            height: 1,
            data: vec![0]
        })
        .is_empty());
    assert!(d
        .detect(&Gray {
            width: 0,
            height: 0,
            data: vec![]
        })
        .is_empty());
    // A truncated raw frame is an error, not a frame.
    let g = frame_with(&robot(1, 0.2), 0.0, 0.0, 0.0, 1);
    let mut src = Raw::new(&g.data[..g.data.len() / 2], 640, 480);
    let r: Option<Result<Frame, FrameError>> = src.next_frame();
    assert!(matches!(r, Some(Err(FrameError::Truncated { .. }))));
}

#[test]
fn a_calibration_from_three_or_fewer_floor_tags_is_refused() {
    let k = lens();
    let mut f = floor();
    f.tags.truncate(3);
    let g = render(&k, &mount(), &floor_scene(&f), &Look::default(), 1).unwrap();
    let dets = detector().detect(&g);
    assert_eq!(dets.len(), 3);
    match calibrate(&k, &floor(), &[dets], 1.0) {
        Err(CalibrationError::TooFewTags { seen: 3, .. }) => {}
        other => panic!("{other:?}"),
    }
}

#[test]
fn floor_tags_of_a_turned_layout_are_recognised_as_such() {
    // Prints whose layout is turned by 180 degrees (as OpenCV's DICT_APRILTAG_36h11 markers
    // are, checked with independently rendered frames): the detector sees each tag turned.
    let k = lens();
    let mut printed = floor();
    for t in &mut printed.tags {
        t.yaw += std::f64::consts::PI;
    }
    let g = render(&k, &mount(), &floor_scene(&printed), &Look::default(), 1).unwrap();
    match calibrate(&k, &floor(), &[detector().detect(&g)], 1.0) {
        Err(e @ CalibrationError::TurnedLayout { .. }) => {
            assert!(e.to_string().contains("180 degrees"))
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_mis_surveyed_floor_tag_is_named() {
    let k = lens();
    let g = render(&k, &mount(), &floor_scene(&floor()), &Look::default(), 1).unwrap();
    let dets = detector().detect(&g);
    let mut f = floor();
    f.tags[2].x += 0.05;
    match calibrate(&k, &f, &[dets], 1.0) {
        Err(CalibrationError::Reprojection { id: 102, .. }) => {}
        other => panic!("{other:?}"),
    }
}
