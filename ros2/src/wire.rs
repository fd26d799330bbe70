//! rmw_zenoh's wire format (Jazzy from 0.2.4 and Kilted; `rmw_zenoh_cpp/src/detail/`
//! `liveliness_utils.cpp`, `qos.cpp`, `attachment_helpers.cpp`):
//! - a topic's data key `<domain>/<topic without its outer slashes>/<DDS type>/<RIHS01 hash>`;
//! - the liveliness tokens of a node (`NN`) and of a publisher (`MP`) under `@ros2_lv`, every
//!   `/` inside a name mangled to `%`;
//! - the QoS chunk of a token, each field left empty where it is rmw_zenoh's default;
//! - the attachment every sample carries (without it a subscriber drops the sample): the
//!   sequence number and the source timestamp as little-endian int64, then the 16-byte GID as
//!   a Zenoh-serialised sequence (its length, 16, as one LEB128 byte).

use crate::types::TypeDescription;

/// The liveliness tokens' admin space.
pub const ADMIN_SPACE: &str = "@ros2_lv";

/// A name in a token: every `/` becomes `%` (an empty name, `/`, is `%`).
pub fn mangle(name: &str) -> String {
    if name.is_empty() {
        return "%".into();
    }
    name.replace('/', "%")
}

/// A fully qualified name without one leading and one trailing `/`.
fn strip_slashes(name: &str) -> &str {
    let s = name.strip_prefix('/').unwrap_or(name);
    s.strip_suffix('/').unwrap_or(s)
}

/// The data key of a topic (fully qualified, `/robot1/pose`) of type `t` in `domain`.
pub fn data_key(domain: u32, topic: &str, t: &'static TypeDescription) -> String {
    format!(
        "{domain}/{}/{}/{}",
        strip_slashes(topic),
        t.dds_name(),
        t.hash()
    )
}

/// A publisher's QoS: keep-last of `depth`, reliable or best effort, volatile or transient
/// local; deadline, lifespan and liveliness at their defaults (infinite, automatic).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    pub reliable: bool,
    pub transient_local: bool,
    pub depth: u32,
}

impl Default for Qos {
    /// rclcpp's default publisher: keep last 10, reliable, volatile.
    fn default() -> Self {
        Qos {
            reliable: true,
            transient_local: false,
            depth: 10,
        }
    }
}

/// rmw_zenoh's default depth: a depth equal to it is left empty in the QoS chunk.
const DEFAULT_DEPTH: u32 = 42;

impl Qos {
    /// The token's QoS chunk: `<reliability>:<durability>:<history>,<depth>:<deadline>:
    /// <lifespan>:<liveliness>,<lease>`, the rmw enum values where they differ from the
    /// defaults (best effort 2, transient local 1), empty where they do not.
    pub fn chunk(&self) -> String {
        let rel = if self.reliable { "" } else { "2" };
        let dur = if self.transient_local { "1" } else { "" };
        let depth = if self.depth == DEFAULT_DEPTH || self.depth == 0 {
            String::new()
        } else {
            self.depth.to_string()
        };
        format!("{rel}:{dur}:,{depth}:,:,:,,")
    }
}

/// A node: its domain, the session's Zenoh id (lowercase hex, as `ZenohId` displays it),
/// its id, enclave, namespace and name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Node {
    pub domain: u32,
    pub zid: String,
    pub id: u64,
    pub enclave: String,
    pub namespace: String,
    pub name: String,
}

impl Node {
    /// The node's token: `@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<ns>/<name>`.
    pub fn token(&self) -> String {
        format!(
            "{ADMIN_SPACE}/{}/{}/{}/{}/NN/{}/{}/{}",
            self.domain,
            self.zid,
            self.id,
            self.id,
            mangle(&self.enclave),
            mangle(&self.namespace),
            mangle(&self.name)
        )
    }

    /// A publisher's token, entity `id` of this node's session, on `topic` (fully qualified).
    pub fn publisher_token(
        &self,
        id: u64,
        topic: &str,
        t: &'static TypeDescription,
        qos: Qos,
    ) -> String {
        format!(
            "{ADMIN_SPACE}/{}/{}/{}/{id}/MP/{}/{}/{}/{}/{}/{}/{}",
            self.domain,
            self.zid,
            self.id,
            mangle(&self.enclave),
            mangle(&self.namespace),
            mangle(&self.name),
            mangle(topic),
            mangle(&t.dds_name()),
            t.hash(),
            qos.chunk()
        )
    }
}

/// An entity's GID: the XXH3-128 of its token, low 64 bits first, each little endian (as
/// rmw_zenoh copies `low64` then `high64` on a little-endian host).
pub fn gid(token: &str) -> [u8; 16] {
    let h = xxhash_rust::xxh3::xxh3_128(token.as_bytes());
    let mut g = [0u8; 16];
    g[..8].copy_from_slice(&(h as u64).to_le_bytes());
    g[8..].copy_from_slice(&((h >> 64) as u64).to_le_bytes());
    g
}

/// The attachment of a sample: `sequence` (from 1, one more per sample of the publisher),
/// the source time in ns since the epoch, the publisher's GID.
pub fn attachment(sequence: i64, source_ns: i64, gid: &[u8; 16]) -> [u8; 33] {
    let mut a = [0u8; 33];
    a[..8].copy_from_slice(&sequence.to_le_bytes());
    a[8..16].copy_from_slice(&source_ns.to_le_bytes());
    a[16] = 16;
    a[17..].copy_from_slice(gid);
    a
}

/// A publisher: its topic, data key, token, GID and sequence.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Publisher {
    pub topic: String,
    pub key: String,
    pub token: String,
    pub gid: [u8; 16],
    pub qos: Qos,
    sequence: i64,
}

impl Publisher {
    /// Entity `id` of `node`, publishing `t` on `topic`.
    pub fn new(node: &Node, id: u64, topic: &str, t: &'static TypeDescription, qos: Qos) -> Self {
        let token = node.publisher_token(id, topic, t, qos);
        Publisher {
            topic: topic.to_owned(),
            key: data_key(node.domain, topic, t),
            gid: gid(&token),
            token,
            qos,
            sequence: 0,
        }
    }

    /// The next sample's attachment, sent at `now_ns`.
    pub fn next_attachment(&mut self, now_ns: i64) -> [u8; 33] {
        self.sequence += 1;
        attachment(self.sequence, now_ns, &self.gid)
    }
}
