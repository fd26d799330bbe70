//! MAVLink v2 message signing for the gateway, sans-IO (time comes in as a value): the
//! signature of every frame in, each (link, system, component) stream's timestamps increasing
//! (replays refused), new streams no older than a minute, and signed frames out.
//!
//! The key is 32 bytes, the SHA-256 of a passphrase, as QGroundControl and MAVProxy derive it
//! (`signing setup <passphrase>`); pymavlink takes the 32 bytes themselves
//! (`mav.setup_signing(hashlib.sha256(passphrase.encode()).digest())`). `fleet certs` and
//! `fleet mavlink --keygen` write a random passphrase to a file only its owner reads.
//!
//! The signature (MAVLink's message-signing guide) is the first 48 bits of SHA-256(key, the
//! frame from its magic byte to its CRC, link id, 48-bit timestamp in 10 us units since
//! 2015-01-01), as the `mavlink` crate computes it (`calculate_signature`); the crate's own
//! checking reads the system clock, so the gateway keeps the stream timestamps itself.

use mavlink::{MAVLinkV2MessageRaw, MavHeader, Message};
pub use ops::signing_key::{key_of, read_key, write_new_key, KeyError};
use std::collections::BTreeMap;
use std::path::Path;

/// 2015-01-01T00:00:00Z in UNIX seconds: MAVLink's signing epoch.
const EPOCH_2015: u64 = 1_420_070_400;
/// A new stream's first timestamp may be this much older than now (10 us units: a minute).
const NEW_STREAM_AGE: u64 = 60 * 100_000;

/// A signing timestamp (10 us units since 2015) of a UNIX time in nanoseconds.
pub fn timestamp(unix_ns: u64) -> u64 {
    unix_ns.saturating_sub(EPOCH_2015 * 1_000_000_000) / 10_000
}

/// Why a frame from the ground station was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Refusal {
    /// A MAVLink 1 frame (it cannot be signed).
    V1,
    /// A MAVLink 2 frame without a signature.
    Unsigned,
    /// A signature that is not the key's.
    BadSignature,
    /// A timestamp not after the stream's last one (a replay).
    Replay,
    /// A new stream whose timestamp is more than a minute old (a replay of an old capture).
    Stale,
    /// A datagram from an address that is not the configured ground station's.
    Sender,
    /// A command the gateway's policy does not allow over MAVLink (release, arm).
    Denied,
    /// A Zenoh message whose body disagrees with its key.
    Mismatched,
}

impl Refusal {
    pub const ALL: [Refusal; 8] = [
        Refusal::V1,
        Refusal::Unsigned,
        Refusal::BadSignature,
        Refusal::Replay,
        Refusal::Stale,
        Refusal::Sender,
        Refusal::Denied,
        Refusal::Mismatched,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Refusal::V1 => "mavlink1",
            Refusal::Unsigned => "unsigned",
            Refusal::BadSignature => "bad_signature",
            Refusal::Replay => "replay",
            Refusal::Stale => "stale",
            Refusal::Sender => "sender",
            Refusal::Denied => "denied",
            Refusal::Mismatched => "mismatched",
        }
    }
}

/// The key, and what the gateway remembers of the streams it has heard.
#[derive(Debug, Clone)]
pub struct Signer {
    key: [u8; 32],
    link_id: u8,
    streams: BTreeMap<(u8, u8, u8), u64>,
    /// The last timestamp signed out (each frame a later one).
    out: u64,
}

impl Signer {
    pub fn new(key: [u8; 32], link_id: u8) -> Signer {
        Signer {
            key,
            link_id,
            streams: BTreeMap::new(),
            out: 0,
        }
    }

    /// Checks a frame's signature and timestamp at signing time `now`; the stream's
    /// timestamp moves on only for a frame that passes.
    pub fn verify(&mut self, raw: &MAVLinkV2MessageRaw, now: u64) -> Result<(), Refusal> {
        if raw.incompatibility_flags() & mavlink::consts::v2::IFLAG_SIGNED == 0 {
            return Err(Refusal::Unsigned);
        }
        let mut sig = [0u8; mavlink::consts::v2::SIGNATURE_VALUE_SIZE];
        raw.calculate_signature(&self.key, &mut sig);
        if sig[..] != raw.signature_value()[..] {
            return Err(Refusal::BadSignature);
        }
        let ts = raw.signature_timestamp();
        let stream = (
            raw.signature_link_id(),
            u8::try_from(raw.system_id()).unwrap_or(u8::MAX),
            raw.component_id(),
        );
        match self.streams.get(&stream) {
            Some(last) if ts <= *last => return Err(Refusal::Replay),
            None if ts.saturating_add(NEW_STREAM_AGE) < now => return Err(Refusal::Stale),
            _ => {}
        }
        self.streams.insert(stream, ts);
        Ok(())
    }

    /// The last timestamp of each (link id, system, component) stream heard, to save: a
    /// gateway that restarts with them still refuses replays of what it took before.
    pub fn streams(&self) -> Vec<Stream> {
        self.streams
            .iter()
            .map(|(&(link, system, component), &timestamp)| Stream {
                link,
                system,
                component,
                timestamp,
            })
            .collect()
    }

    /// Takes back saved streams (a later timestamp of a stream wins).
    pub fn restore(&mut self, streams: &[Stream]) {
        for s in streams {
            let t = self
                .streams
                .entry((s.link, s.system, s.component))
                .or_insert(0);
            *t = (*t).max(s.timestamp);
        }
    }

    /// `msg` as a signed MAVLink 2 frame with `header`, at signing time `now`.
    pub fn sign<M: Message>(&mut self, header: MavHeader, msg: &M, now: u64) -> Vec<u8> {
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message_for_signing(header, msg);
        self.out = now.max(self.out.saturating_add(1));
        let ts = self.out.to_le_bytes();
        raw.signature_timestamp_bytes_mut()
            .copy_from_slice(&ts[..mavlink::consts::v2::SIGNATURE_TIMESTAMP_SIZE]);
        *raw.signature_link_id_mut() = self.link_id;
        let mut sig = [0u8; mavlink::consts::v2::SIGNATURE_VALUE_SIZE];
        raw.calculate_signature(&self.key, &mut sig);
        raw.signature_value_mut().copy_from_slice(&sig);
        raw.raw_bytes().to_vec()
    }
}

/// A signing stream's last timestamp, as the gateway saves it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Stream {
    pub link: u8,
    pub system: u8,
    pub component: u8,
    pub timestamp: u64,
}

/// The saved streams in `file` (none when it does not exist).
pub fn load_streams(file: &Path) -> Result<Vec<Stream>, String> {
    match std::fs::read_to_string(file) {
        Ok(t) => serde_json::from_str(&t).map_err(|e| format!("{}: {e}", file.display())),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Vec::new()),
        Err(e) => Err(format!("{}: {e}", file.display())),
    }
}

/// Saves the streams to `file` (a temporary file, synced, renamed over it).
pub fn save_streams(file: &Path, streams: &[Stream]) -> Result<(), String> {
    use std::io::Write as _;
    if let Some(d) = file.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(d).map_err(|e| format!("{}: {e}", d.display()))?;
    }
    let tmp = file.with_extension("json.tmp");
    let text = serde_json::to_string(streams).map_err(|e| e.to_string())?;
    let mut f = std::fs::File::create(&tmp).map_err(|e| format!("{}: {e}", tmp.display()))?;
    f.write_all(text.as_bytes())
        .and_then(|_| f.sync_all())
        .map_err(|e| format!("{}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, file).map_err(|e| format!("{}: {e}", file.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{MavMessage, PARAM_REQUEST_LIST_DATA};

    fn read(frame: &[u8]) -> MAVLinkV2MessageRaw {
        let mut r = mavlink::MavlinkReader::new(frame);
        match r.read_any_raw_message::<MavMessage>() {
            Ok(mavlink::MAVLinkMessageRaw::V2(m)) => m,
            other => panic!("{:?}", other.is_ok()),
        }
    }

    #[test]
    fn signed_frames_verify_once_and_forged_ones_never() {
        let key = key_of("correct horse");
        let msg = MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
        });
        let h = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        };
        let now = timestamp(1_797_811_200_000_000_000);
        let mut gcs = Signer::new(key, 3);
        let mut gw = Signer::new(key, 0);
        let f1 = gcs.sign(h, &msg, now);
        let f2 = gcs.sign(h, &msg, now);
        assert_eq!(gw.verify(&read(&f1), now), Ok(()));
        assert_eq!(gw.verify(&read(&f1), now), Err(Refusal::Replay));
        assert_eq!(gw.verify(&read(&f2), now), Ok(()), "the next timestamp");
        // Another key, and a flipped signature byte.
        let mut other = Signer::new(key_of("wrong"), 3);
        let f3 = other.sign(h, &msg, now + 10);
        assert_eq!(gw.verify(&read(&f3), now), Err(Refusal::BadSignature));
        let mut f4 = gcs.sign(h, &msg, now + 20);
        let n = f4.len();
        f4[n - 1] ^= 1;
        assert_eq!(gw.verify(&read(&f4), now), Err(Refusal::BadSignature));
        // A gateway restarted with the saved streams still refuses the replay.
        let mut again = Signer::new(key, 0);
        again.restore(&gw.streams());
        assert_eq!(again.verify(&read(&f2), now), Err(Refusal::Replay));
        let mut forgetful = Signer::new(key, 0);
        assert_eq!(
            forgetful.verify(&read(&f2), now),
            Ok(()),
            "without them it would not"
        );
        // A new stream (another link id) from two minutes ago: a replay of an old capture.
        let mut old = Signer::new(key, 9);
        let f5 = old.sign(h, &msg, now - 2 * NEW_STREAM_AGE);
        assert_eq!(gw.verify(&read(&f5), now), Err(Refusal::Stale));
        // Unsigned.
        let mut plain = Vec::new();
        mavlink::write_v2_msg(&mut plain, h, &msg).unwrap();
        assert_eq!(gw.verify(&read(&plain), now), Err(Refusal::Unsigned));
    }

    /// The signature, computed from MAVLink's definition with the sha2 crate rather than the
    /// mavlink crate: SHA-256(key, frame up to its CRC, link id, timestamp), first 6 bytes.
    #[test]
    fn the_signature_is_mavlinks() {
        use sha2::Digest as _;
        let key = key_of("lab");
        let msg = MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 2,
            target_component: 1,
        });
        let h = MavHeader {
            system_id: 2,
            component_id: 1,
            sequence: 7,
        };
        let ts = 0x0102_0304_0506u64;
        let f = Signer::new(key, 5).sign(h, &msg, ts);
        assert_eq!(f[2] & 1, 1, "the signed flag");
        let len = usize::from(f[1]);
        let signed_part = 10 + len + 2;
        assert_eq!(f.len(), signed_part + 13);
        assert_eq!(f[signed_part], 5, "link id");
        assert_eq!(&f[signed_part + 1..signed_part + 7], &ts.to_le_bytes()[..6]);
        let mut hasher = sha2::Sha256::new();
        hasher.update(key);
        hasher.update(&f[..signed_part + 7]);
        assert_eq!(&f[signed_part + 7..], &hasher.finalize()[..6]);
        // QGroundControl's key of a passphrase is its SHA-256.
        assert_eq!(
            key_of(" lab\n"),
            <[u8; 32]>::from(sha2::Sha256::digest(b"lab"))
        );
    }

    #[test]
    fn a_new_key_file_is_private_and_reads_back() {
        use std::os::unix::fs::PermissionsExt as _;
        let dir = std::env::temp_dir().join(format!("mavkey-{}", std::process::id()));
        let p = dir.join("mavlink.key");
        let _ = std::fs::remove_dir_all(&dir);
        let pass = write_new_key(&p, false).unwrap();
        assert_eq!(pass.len(), 32);
        assert_eq!(read_key(&p).unwrap(), key_of(&pass));
        let mode = std::fs::metadata(&p).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600);
        assert!(matches!(write_new_key(&p, false), Err(KeyError::Exists(_))));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
