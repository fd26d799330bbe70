//! rmw_zenoh's keys, tokens and attachments against its documented examples
//! (`docs/design.md`: a listener's node token and a talker's publisher token) and an
//! independent XXH3 (Python's `xxhash`).

use ros2::types;
use ros2::wire::{self, Node, Publisher, Qos};

const LISTENER: &str = "@ros2_lv/0/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener";
const TALKER_PUB: &str = "@ros2_lv/0/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,";

fn node(zid: &str, name: &str) -> Node {
    Node {
        domain: 0,
        zid: zid.into(),
        id: 0,
        enclave: "/".into(),
        namespace: "/".into(),
        name: name.into(),
    }
}

#[test]
fn tokens_are_rmw_zenohs_documented_ones() {
    assert_eq!(
        node("aac3178e146ba6f1fc6e6a4085e77f21", "listener").token(),
        LISTENER
    );
    let qos = Qos {
        depth: 7,
        ..Qos::default()
    };
    let talker = node("8b20917502ee955ac4476e0266340d5c", "talker");
    assert_eq!(
        talker.publisher_token(10, "/chatter", &types::STRING, qos),
        TALKER_PUB
    );
    // A namespaced topic: inner slashes mangled in the token, kept in the key.
    let p = Publisher::new(
        &talker,
        11,
        "/robot1/pose",
        &types::POSE_STAMPED,
        Qos::default(),
    );
    assert_eq!(
        p.key,
        "0/robot1/pose/geometry_msgs::msg::dds_::PoseStamped_/RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
    );
    assert!(p
        .token
        .contains("/talker/%robot1%pose/geometry_msgs::msg::dds_::PoseStamped_/"));
}

#[test]
fn qos_chunks_leave_the_defaults_empty() {
    // rclcpp's default publisher, a best-effort sensor stream, a latched /tf_static.
    assert_eq!(Qos::default().chunk(), "::,10:,:,:,,");
    let best_effort = Qos {
        reliable: false,
        transient_local: false,
        depth: 1,
    };
    assert_eq!(best_effort.chunk(), "2::,1:,:,:,,");
    let latched = Qos {
        reliable: true,
        transient_local: true,
        depth: 1,
    };
    assert_eq!(latched.chunk(), ":1:,1:,:,:,,");
    let depth_42 = Qos {
        depth: 42,
        ..Qos::default()
    };
    assert_eq!(depth_42.chunk(), "::,:,:,:,,");
}

#[test]
fn gids_are_the_xxh3_128_of_the_token_and_attachments_carry_them() {
    // python3 -c "import xxhash; print(xxhash.xxh3_128_intdigest(T.encode()).to_bytes(16, 'little').hex())"
    let hex = |b: &[u8]| b.iter().map(|x| format!("{x:02x}")).collect::<String>();
    assert_eq!(
        hex(&wire::gid(LISTENER)),
        "5bd72f4daf53c0bb00c7394e7fc19547"
    );
    assert_eq!(
        hex(&wire::gid(TALKER_PUB)),
        "eb85fa883b7846dc448a4501890ad062"
    );
    // Jazzy 0.2.4+'s layout: int64 sequence, int64 ns, the GID's length (16), the GID.
    let g = wire::gid(TALKER_PUB);
    let a = wire::attachment(3, 0x18e8_ac39_2df0_a5dc, &g);
    assert_eq!(
        hex(&a),
        format!("0300000000000000dca5f02d39ace81810{}", hex(&g))
    );
    // Sequence numbers start at 1, one more per sample.
    let talker = node("8b20917502ee955ac4476e0266340d5c", "talker");
    let mut p = Publisher::new(&talker, 10, "/chatter", &types::STRING, Qos::default());
    let first = p.next_attachment(5);
    let second = p.next_attachment(6);
    assert_eq!(first[..8], 1i64.to_le_bytes());
    assert_eq!(second[..8], 2i64.to_le_bytes());
    assert_eq!(first[17..], p.gid);
}

#[test]
fn names_are_mangled_and_data_keys_lose_their_outer_slashes() {
    assert_eq!(wire::mangle("/"), "%");
    assert_eq!(wire::mangle(""), "%");
    assert_eq!(wire::mangle("/robot1/pose"), "%robot1%pose");
    assert_eq!(
        wire::data_key(7, "/tf/", &types::TF_MESSAGE),
        format!(
            "7/tf/tf2_msgs::msg::dds_::TFMessage_/{}",
            types::TF_MESSAGE.hash()
        )
    );
}
