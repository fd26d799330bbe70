//! The crate's CDR and type hashes against an independent implementation: the `rosbags`
//! library's (Jazzy type store), whose bytes and hashes `tests/golden.py` prints. PoseStamped
//! and Twist's hashes are also the values rmw_zenoh's documentation and ROS 2 Jazzy publish, and
//! one message's bytes are worked out by hand from the CDR rules below.

use ros2::msg::*;
use ros2::types;

// `python3 ros2/tests/golden.py` (rosbags 0.11.9) printed these.
const POSE_STAMPED: &str = "000100000c000000f401000006000000776f726c6400000000000000000000000000f83f00000000000002c0000000000000000000000000000000000000000000000000000000000000e03f000000000000e83f";
const TWIST: &str = "00010000000000000000d03f0000000000000000000000000000000000000000000000000000000000000000000000000000e0bf";
const FLOAT64: &str = "00010000000000000000c03f";
const ODOMETRY: &str = "000100000300000007000000050000006f646f6d0000000011000000726f626f74312f626173655f6c696e6b0000000000000000000000000000e03f000000000000d03f0000000000000000000000000000000000000000000000000000000000000000000000000000f03f0000000000000000000000000000f03f000000000000004000000000000008400000000000001040000000000000144000000000000018400000000000001c40000000000000204000000000000022400000000000002440000000000000264000000000000028400000000000002a400000000000002c400000000000002e4000000000000030400000000000003140000000000000324000000000000033400000000000003440000000000000354000000000000036400000000000003740000000000000384000000000000039400000000000003a400000000000003b400000000000003c400000000000003d400000000000003e400000000000003f4000000000000040400000000000804040000000000000414000000000008041409a9999999999c93f00000000000000000000000000000000000000000000000000000000000000009a9999999999b93f000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000";
const PATH: &str = "00010000010000000200000006000000776f726c64000000020000000c000000f401000006000000776f726c6400000000000000000000000000f83f00000000000002c0000000000000000000000000000000000000000000000000000000000000e03f000000000000e83f0c000000f401000006000000776f726c6400000000000000000000000000f83f00000000000002c0000000000000000000000000000000000000000000000000000000000000e03f000000000000e83f";
const TF_MESSAGE: &str = "0001000001000000040000000500000006000000776f726c6400000011000000726f626f74322f626173655f6c696e6b00000000000000000000f03f0000000000000040000000000000000000000000000000000000000000000000000000000000e03f000000000000e83f";
const DIAGNOSTIC_ARRAY: &str = "000100000900000000000000010000000000000001000000020000000f000000726f626f742d6272696467652d31000015000000637269746963616c3a206e6f20636f6d6d616e640000000007000000726f626f74310000020000000800000062617474657279000500000031362e37000000000600000061726d65640000000600000066616c736500";
const COMPRESSED_IMAGE: &str =
    "0001000006000000010000000700000063616d657261000004000000706e67000500000089504e470d";

/// (type, RIHS01) from `rosbags`' `Typestore.hash_rihs01` of Jazzy.
const HASHES: [(&str, &str); 21] = [
    (
        "builtin_interfaces/msg/Time",
        "RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197",
    ),
    (
        "std_msgs/msg/Header",
        "RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01",
    ),
    (
        "std_msgs/msg/Float64",
        "RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a",
    ),
    (
        "std_msgs/msg/String",
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    ),
    (
        "geometry_msgs/msg/Point",
        "RIHS01_6963084842a9b04494d6b2941d11444708d892da2f4b09843b9c43f42a7f6881",
    ),
    (
        "geometry_msgs/msg/Vector3",
        "RIHS01_cc12fe83e4c02719f1ce8070bfd14aecd40f75a96696a67a2a1f37f7dbb0765d",
    ),
    (
        "geometry_msgs/msg/Quaternion",
        "RIHS01_8a765f66778c8ff7c8ab94afcc590a2ed5325a1d9a076ffff38fbce36f458684",
    ),
    (
        "geometry_msgs/msg/Pose",
        "RIHS01_d501954e9476cea2996984e812054b68026ae0bfae789d9a10b23daf35cc90fa",
    ),
    (
        "geometry_msgs/msg/PoseStamped",
        "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    ),
    (
        "geometry_msgs/msg/Twist",
        "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
    ),
    (
        "geometry_msgs/msg/PoseWithCovariance",
        "RIHS01_9a7c0fd234b7f45c6098745ecccd773ca1085670e64107135397aee31c02e1bb",
    ),
    (
        "geometry_msgs/msg/TwistWithCovariance",
        "RIHS01_49f574f033f095d8b6cd1beaca5ca7925e296e84af1716d16c89d38b059c8c18",
    ),
    (
        "nav_msgs/msg/Odometry",
        "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    ),
    (
        "nav_msgs/msg/Path",
        "RIHS01_1957a5bb3cee5da65c4e52e52b65a93df227efce4c20f8458b36e73066ca334b",
    ),
    (
        "geometry_msgs/msg/Transform",
        "RIHS01_beb83fbe698636351461f6f35d1abb20010c43d55374d81bd041f1ba2581fddc",
    ),
    (
        "geometry_msgs/msg/TransformStamped",
        "RIHS01_0a241f87d04668d94099cbb5ba11691d5ad32c2f29682e4eb5653424bd275206",
    ),
    (
        "tf2_msgs/msg/TFMessage",
        "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
    ),
    (
        "diagnostic_msgs/msg/KeyValue",
        "RIHS01_d68081eaa540288c5440753baecef0c4e16e81a5f78ad68902ded5100413bb42",
    ),
    (
        "diagnostic_msgs/msg/DiagnosticStatus",
        "RIHS01_b0e3e692ea2d54a8af2f4ef1930e81556a2db55216b771f8a7d2724ed47bf0e4",
    ),
    (
        "diagnostic_msgs/msg/DiagnosticArray",
        "RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e",
    ),
    (
        "sensor_msgs/msg/CompressedImage",
        "RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a",
    ),
];

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

fn header(sec: i32, nanosec: u32, frame: &str) -> Header {
    Header {
        stamp: Time { sec, nanosec },
        frame_id: frame.into(),
    }
}

fn quat(z: f64, w: f64) -> Quaternion {
    Quaternion {
        x: 0.0,
        y: 0.0,
        z,
        w,
    }
}

fn pose_stamped() -> PoseStamped {
    PoseStamped {
        header: header(12, 500, "world"),
        pose: Pose {
            position: Point {
                x: 1.5,
                y: -2.25,
                z: 0.0,
            },
            orientation: quat(0.5, 0.75),
        },
    }
}

#[test]
fn pose_stamped_bytes_follow_the_cdr_rules() {
    // Worked out by hand: offsets count from the end of the 4-byte encapsulation header.
    let mut want = vec![0x00, 0x01, 0x00, 0x00]; // CDR_LE
    want.extend(12i32.to_le_bytes()); // 0: stamp.sec
    want.extend(500u32.to_le_bytes()); // 4: stamp.nanosec
    want.extend(6u32.to_le_bytes()); // 8: frame_id's length, its NUL counted
    want.extend(b"world\0"); // 12..18
    want.extend([0; 6]); // 18..24: padding to the 8-byte alignment of a float64
    for x in [1.5f64, -2.25, 0.0, 0.0, 0.0, 0.5, 0.75] {
        want.extend(x.to_le_bytes()); // 24..80: position x y z, orientation x y z w
    }
    assert_eq!(pose_stamped().to_cdr(), want);
    assert_eq!(
        hex(&want),
        POSE_STAMPED,
        "the hand-worked bytes are rosbags' too"
    );
}

#[test]
fn every_message_type_serialises_as_rosbags_does() {
    let v = |x, y, z| Vector3 { x, y, z };
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("PoseStamped", pose_stamped().to_cdr(), POSE_STAMPED),
        ("Twist", Twist::unicycle(0.25, -0.5).to_cdr(), TWIST),
        ("Float64", Float64 { data: 0.125 }.to_cdr(), FLOAT64),
        (
            "Odometry",
            Odometry {
                header: header(3, 7, "odom"),
                child_frame_id: "robot1/base_link".into(),
                pose: Pose {
                    position: Point {
                        x: 0.5,
                        y: 0.25,
                        z: 0.0,
                    },
                    orientation: quat(0.0, 1.0),
                },
                pose_covariance: std::array::from_fn(|i| i as f64),
                twist: Twist::unicycle(0.2, 0.1),
                twist_covariance: [0.0; 36],
            }
            .to_cdr(),
            ODOMETRY,
        ),
        (
            "Path",
            Path {
                header: header(1, 2, "world"),
                poses: vec![pose_stamped(), pose_stamped()],
            }
            .to_cdr(),
            PATH,
        ),
        (
            "TFMessage",
            TfMessage {
                transforms: vec![TransformStamped {
                    header: header(4, 5, "world"),
                    child_frame_id: "robot2/base_link".into(),
                    translation: v(1.0, 2.0, 0.0),
                    rotation: quat(0.5, 0.75),
                }],
            }
            .to_cdr(),
            TF_MESSAGE,
        ),
        (
            "DiagnosticArray",
            DiagnosticArray {
                header: header(9, 0, ""),
                status: vec![DiagnosticStatus {
                    level: Level::Error,
                    name: "robot-bridge-1".into(),
                    message: "critical: no command".into(),
                    hardware_id: "robot1".into(),
                    values: vec![
                        ("battery".into(), "16.7".into()),
                        ("armed".into(), "false".into()),
                    ],
                }],
            }
            .to_cdr(),
            DIAGNOSTIC_ARRAY,
        ),
        (
            "CompressedImage",
            CompressedImage {
                header: header(6, 1, "camera"),
                format: "png".into(),
                data: vec![0x89, 0x50, 0x4e, 0x47, 0x0d],
            }
            .to_cdr(),
            COMPRESSED_IMAGE,
        ),
    ];
    for (name, got, want) in cases {
        assert_eq!(hex(&got), want, "{name}");
    }
}

#[test]
fn type_hashes_are_rep_2016s() {
    // Published (rmw_zenoh's docs, ROS 2 Jazzy).
    assert_eq!(
        types::POSE_STAMPED.hash(),
        "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
    );
    assert_eq!(
        types::TWIST.hash(),
        "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
    );
    for (name, want) in HASHES {
        let t = types::description(name).unwrap_or_else(|| panic!("{name} is not described"));
        assert_eq!(t.hash(), want, "{name}");
    }
    assert_eq!(
        HASHES.len(),
        types::ALL.len(),
        "every described type is checked"
    );
}
